"""``mpic-drake sweep SHOWCASE --trials N --seed S --out DIR``: randomised closed-loop trials.

Runs N trials of a showcase, each in a world drawn at random (:mod:`mpic_drake.sweep.sampling`):
the workpiece moved (told: ``goal``; not told: ``board``), friction, contact stiffness, latch
peak, F/T noise and bias, the demonstration's seed and, with ``--faults``, one fault per trial.
Each (showcase, demonstration seed) is taught and trained once, in the nominal world, into
DIR/trained/. Writes DIR/trials/trial-NNNN.json per trial, DIR/summary.json and
DIR/success_by_factor.png, prints a line per finished trial and the summary's table. Trials
whose file exists are skipped (resume). ``--factors goal,board`` varies only those; ``--nominal``
none.

Executors: ``ray`` (default when installed; ``--address`` for an existing cluster, else Ray on
this machine), ``processes`` (a local pool of ``--jobs`` workers) or ``sequential``.

Exit status: 0 when every trial ran (whatever their outcome), 2 on bad input (an unwritable
DIR, Ray asked for and not installed), 130 on Ctrl-C (the summary of the finished trials is
written).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from mpic_drake.cli.arguments import LazyChoices, fail
from mpic_drake.execution.showcases import SHOWCASES
from mpic_drake.sweep.executors import EXECUTORS
from mpic_drake.sweep.sampling import DEFAULT_FACTORS, FACTORS, parse_factors

SOLVERS = LazyChoices("mpic_drake.mpc.backends", "BACKENDS")


def _positive_int(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: '{text}'") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {n}")
    return n


def _positive_float(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: '{text}'") from None
    if not (math.isfinite(x) and x > 0):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got '{text}'")
    return x


def _factors(text: str) -> tuple[str, ...]:
    try:
        return parse_factors(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The arguments of ``mpic-drake sweep``."""
    parser.add_argument("showcase", choices=list(SHOWCASES), help="the showcase")
    parser.add_argument("--trials", type=_positive_int, default=10, metavar="N",
                        help="number of trials (default %(default)s)")
    parser.add_argument("--seed", type=int, default=0, metavar="S",
                        help="the sweep's seed: trial k of seed S is always the same")
    parser.add_argument("--out", type=Path, required=True, metavar="DIR",
                        help="the sweep's folder (trained tasks, trials, summary)")
    parser.add_argument("--executor", choices=EXECUTORS, default=None,
                        help="where the trials run (default: ray if installed, else processes)")
    parser.add_argument("--jobs", type=_positive_int, default=None, metavar="J",
                        help="worker processes (processes; Ray on this machine: its CPUs); "
                             "default: the CPU cores")
    parser.add_argument("--address", default=None, metavar="ADDR",
                        help="an existing Ray cluster's address (default: start Ray here)")
    parser.add_argument("--demo-seeds", type=_positive_int, default=3, metavar="K",
                        help="demonstrations of seeds 0..K-1 to draw from (default 3)")
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--factors", type=_factors, default=None, metavar="LIST",
                       help=f"vary only these, comma-separated, of {','.join(FACTORS)} "
                            f"(default: all but faults)")
    group.add_argument("--nominal", action="store_true", help="vary no factor")
    parser.add_argument("--faults", action="store_true",
                        help="one random fault per trial (ft-nan, ft-spike, ft-stale, "
                             "solver-error, solver-delay)")
    parser.add_argument("--solver", choices=SOLVERS, default="rti", metavar="SOLVER",
                        help="MPC backend: %(choices)s (default %(default)s)")
    parser.add_argument("--max-time", type=_positive_float, default=None, metavar="T",
                        help="each trial's simulated time limit (s)")


def _factors_of(args) -> tuple[str, ...]:
    if args.nominal:
        factors: tuple[str, ...] = ()
    elif args.factors is not None:
        factors = args.factors
    else:
        factors = DEFAULT_FACTORS
    if args.faults and "faults" not in factors:
        factors = (*factors, "faults")
    return factors


def run(args) -> int:
    """Runs the sweep and prints its summary."""
    from mpic_drake.files import OutputPathError, check_writable
    from mpic_drake.sweep.executors import RayMissing, make_executor
    from mpic_drake.sweep.runner import SweepSettings, print_summary, run_sweep

    if args.address and args.executor not in (None, "ray"):
        return fail("sweep", "--address is for --executor ray")
    try:
        check_writable(args.out, "--out", folder=True)
        executor = make_executor(args.executor, args.jobs, args.address)
    except (OutputPathError, RayMissing) as e:
        return fail("sweep", str(e))
    settings = SweepSettings(showcase=args.showcase, trials=args.trials, out=args.out,
                             seed=args.seed, factors=_factors_of(args),
                             demo_seeds=args.demo_seeds, solver=args.solver,
                             max_sim_time=args.max_time)
    try:
        summary = run_sweep(settings, executor)
    except (ValueError, FileNotFoundError) as e:  # SweepError, OutputPathError, a bad demo
        return fail("sweep", str(e))
    print_summary(summary, args.out)
    return 130 if summary["meta"].get("interrupted") else 0
