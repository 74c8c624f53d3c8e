"""The ``mpic-drake`` command line: one entry point, one module per subcommand.

Each subcommand is implemented by a ``main(argv) -> int`` function in its own module, imported
only when that subcommand runs (so ``mpic-drake validate`` does not pay for building a plant).
"""

from __future__ import annotations

import importlib
import sys

# subcommand -> ("module:function", one-line help)
SUBCOMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("mpic_drake.cli.demo:main", "run a demonstration scenario end to end"),
    "validate": ("mpic_drake.cli.validate:validate_main", "check a task YAML file and summarise it"),
    "bench": ("mpic_drake.cli.bench:main", "benchmarks: `bench dmp`, `bench mpc`"),
    "teach": ("mpic_drake.cli.teach:teach_main", "record a simulated kinesthetic demonstration"),
    "train": ("mpic_drake.cli.teach:train_main", "train a task's DMPs from a demonstration"),
    "run": ("mpic_drake.cli.run:run_main", "execute a trained task file"),
}


def _usage() -> str:
    lines = ["usage: mpic-drake <command> [options]", "", "commands:"]
    lines += [f"  {name:<10} {text}" for name, (_, text) in SUBCOMMANDS.items()]
    lines += ["", "`mpic-drake <command> --help` describes a command's options."]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in SUBCOMMANDS:
        print(f"mpic-drake: unknown command '{name}'\n\n{_usage()}", file=sys.stderr)
        return 2
    module_name, func_name = SUBCOMMANDS[name][0].split(":")
    try:
        module = importlib.import_module(module_name)
        func = getattr(module, func_name)
    except (ImportError, AttributeError) as e:
        print(f"mpic-drake {name}: not available in this build ({e})", file=sys.stderr)
        return 2
    return int(func(rest) or 0)


if __name__ == "__main__":
    sys.exit(main())
