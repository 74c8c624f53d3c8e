"""``mpic-drake run TRAINED_TASK.yaml``: execute a trained task in closed loop and report.

The task file is one that ``mpic-drake train`` wrote (it names its DMP file). The station is
``--station FILE``, else ``station.yaml`` (or ``scenario.yaml``) beside the task, else the default
station with the tool recorded in the task's demonstration.

Exit status: 0 when the run succeeded, 1 when it did not, 2 on bad input, 130 on Ctrl-C.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

from mpic_drake.cli.arguments import LazyChoices, fail

SOLVERS = LazyChoices("mpic_drake.mpc.backends", "BACKENDS")

# = mpic_drake.hardware.config.DEFAULT_LCM_URL (not imported: the parser imports no Drake).
LCM_DEFAULT_URL = "udpm://239.255.76.67:7667?ttl=0"

FAULT_HELP = ("inject a fault (repeatable): ft-nan:S:DURATION, ft-spike:S:NEWTONS, "
              "ft-stale:S:DURATION (from the progress S on; DURATION s), solver-error:RATE, "
              "solver-delay:RATE:MS (per solve, seeded by --seed)")


def fault_argument(text: str):
    """argparse's ``type`` of ``--fault``: the parsed fault, or a clear error (exit 2)."""
    from mpic_drake.execution.faults import parse_fault

    try:
        return parse_fault(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def finite_float(text: str) -> float:
    """argparse's ``type`` of a finite number."""
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: '{text}'") from None
    if not math.isfinite(x):
        raise argparse.ArgumentTypeError(f"not a finite number: '{text}'")
    return x


def add_run_arguments(parser: argparse.ArgumentParser) -> None:
    """The options shared by ``mpic-drake run`` and ``mpic-drake demo``."""
    parser.add_argument("--goal-offset", nargs=3, type=float, default=(0.0, 0.0, 0.0),
                        metavar=("DX", "DY", "DZ"), help="move the workpiece (m)")
    parser.add_argument("--elbow-z-max", type=float, default=None, metavar="Z",
                        help="upper bound on the elbow's z in every MP (m)")
    parser.add_argument("--solver", choices=SOLVERS, default="rti", metavar="SOLVER",
                        help="MPC backend: %(choices)s (default %(default)s)")
    parser.add_argument("--meshcat", action="store_true", help="draw the run live in Meshcat")
    parser.add_argument("--html", type=Path, default=None, help="write a Meshcat recording")
    parser.add_argument("--plots", type=Path, default=None, metavar="DIR", help="PNG plots")
    parser.add_argument("--report", type=Path, default=None, metavar="FILE", help="JSON report")
    parser.add_argument("--seed", type=int, default=0,
                        help="random seed (sensor noise; the simulated worker in demo)")
    parser.add_argument("--max-time", type=float, default=None, help="simulated time limit (s)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--fault", action="append", type=fault_argument, default=[],
                        metavar="KIND:ARGS", help=FAULT_HELP)
    parser.add_argument("--board-offset", nargs=3, type=finite_float, default=(0.0, 0.0, 0.0),
                        metavar=("DX", "DY", "DYAW"),
                        help="move the workpiece in the simulated world only (m, m, degrees): "
                             "the controller and the task are not told")
    parser.add_argument("--no-speed-guard", action="store_true",
                        help="send the MPC's command to the PD without the 1 kHz TCP speed "
                             "guard (an experiment; docs/architecture.md §4.3)")
    parser.add_argument("--lcm", nargs="?", const=LCM_DEFAULT_URL, default=None, metavar="URL",
                        help="drive a robot over LCM (drake-franka-driver, or mpic-drake "
                             f"sim-driver) at URL (default {LCM_DEFAULT_URL}) instead of the "
                             "simulation; memq:// serves the simulated driver in this process")


def options_from_args(args, title: str):
    """The :class:`~mpic_drake.execution.closed_loop.RunOptions` of the parsed options."""
    from mpic_drake.execution.closed_loop import RunOptions

    return RunOptions(solver=args.solver, goal_offset=tuple(args.goal_offset),
                      elbow_z_max=args.elbow_z_max, meshcat=args.meshcat, html=args.html,
                      plots_dir=args.plots, report=args.report, seed=args.seed,
                      max_sim_time=args.max_time, progress_bar=not args.no_progress,
                      title=title, faults=tuple(args.fault),
                      board_offset=tuple(args.board_offset), lcm=args.lcm,
                      speed_guard=not args.no_speed_guard)


def print_perturbations(report: dict) -> None:
    """A line of the faults and the board offset the run had, if any."""
    faults = report.get("faults") or []
    b = report.get("board_offset") or {}
    parts = [f"faults {', '.join(faults)}"] if faults else []
    if any(b.values()):
        parts.append(f"board offset {1e3 * b['dx_m']:g} mm, {1e3 * b['dy_m']:g} mm, "
                     f"{b['dyaw_deg']:g} deg (controller not told)")
    for key, what in (("injected_solver_errors", "solver errors"),
                      ("injected_solver_delays", "solver delays")):
        if key in report:
            parts.append(f"{report[key]} injected {what}")
    if parts:
        print(f"  perturbed: {'; '.join(parts)}")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The arguments of ``mpic-drake run``."""
    parser.add_argument("task", type=Path, help="trained task file (from mpic-drake train)")
    parser.add_argument("--station", "--scenario", dest="station", type=Path, default=None,
                        metavar="FILE", help="station config YAML (see above)")
    add_run_arguments(parser)


def run(args) -> int:
    """Executes the trained task and prints the report's summary."""
    from mpic_drake.execution.report import exit_status, print_summary
    from mpic_drake.execution.run import load_trained_task, run_trained, station_config_for_task

    try:
        task, dmps, base = load_trained_task(args.task)
        config = station_config_for_task(task, base, args.station)
        report, _, _ = run_trained(task, dmps, config, options_from_args(args, task.name))
    except (ValueError, FileNotFoundError, TimeoutError) as e:
        return fail("run", f"error: {e}")
    print_summary(report)
    print_perturbations(report)
    return exit_status(report)
