"""The ``mpic-drake`` command line: one argparse parser, a subcommand per module.

Every command module provides ``add_arguments(parser)`` and ``run(args) -> int`` and imports
Drake only inside ``run``, so building the parser (``mpic-drake --help``) stays fast. A command
with a parser of its own (``bench mpc``, whose module imports Drake at the top) is handed its
arguments unparsed.

Exit status: that of the command (0 success, 1 a run that did not succeed), 2 on bad input,
130 when interrupted (Ctrl-C).
"""

from __future__ import annotations

import argparse
import importlib
import sys

from mpic_drake.cli.arguments import run_forwarded

#: The exit status after Ctrl-C (128 + SIGINT, the shell's convention).
INTERRUPTED = 130

# command -> (module, one-line help); the module provides add_arguments(parser) and run(args).
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("mpic_drake.cli.demo", "run a showcase end to end, or the station alone"),
    "teach": ("mpic_drake.cli.teach", "record a simulated kinesthetic demonstration"),
    "train": ("mpic_drake.cli.train", "train a task's DMPs on a demonstration"),
    "run": ("mpic_drake.cli.run", "execute a trained task file"),
    "sweep": ("mpic_drake.cli.sweep", "randomised closed-loop trials of a showcase"),
    "validate": ("mpic_drake.cli.validate", "check a task YAML file and summarise it"),
    "bench": ("mpic_drake.cli.bench", "benchmarks: bench dmp, bench mpc"),
    "sim-driver": ("mpic_drake.cli.sim_driver",
                   "serve the simulated station over LCM like drake-franka-driver"),
}


def build_parser() -> argparse.ArgumentParser:
    """The parser of every command (imports the command modules, not Drake)."""
    parser = argparse.ArgumentParser(
        prog="mpic-drake",
        description="DMP-based path planning for model predictive interaction control, on "
                    "Drake. `mpic-drake COMMAND --help` describes a command's options.")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, (module_name, text) in COMMANDS.items():
        module = importlib.import_module(module_name)
        sub = commands.add_parser(name, help=text, description=module.__doc__,
                                  formatter_class=argparse.RawDescriptionHelpFormatter)
        module.add_arguments(sub)
        sub.set_defaults(handler=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Runs ``mpic-drake ARGV`` and returns its exit status.

    Args:
        argv: the arguments (default: the process's).

    Returns:
        The exit status (argparse's 2 on bad usage, 0 after ``--help``).
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    try:
        args, extra = parser.parse_known_args(argv)
        forward = getattr(args, "forward", None)
        if forward is not None:
            return run_forwarded(forward, argv)
        if extra:
            parser.error(f"unrecognized arguments: {' '.join(extra)}")
        return int(args.handler(args) or 0)
    except SystemExit as e:
        if e.code is None or isinstance(e.code, int):
            return int(e.code or 0)
        raise
    except KeyboardInterrupt:
        # A run keeps what it recorded (execution/run.py); anywhere else (teaching, training,
        # a benchmark) Ctrl-C ends the command with one line. Files are written atomically, so
        # none is left half-written.
        print(f"\nmpic-drake {argv[0] if argv else ''}: interrupted (Ctrl-C)", file=sys.stderr)
        return INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
