"""``mpic-drake run TRAINED_TASK.yaml``: execute a trained task in closed loop and report."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mpic_drake.execution.closed_loop import RunOptions
from mpic_drake.execution.report import print_summary
from mpic_drake.execution.run import load_trained_task, run_trained, station_config_for_task
from mpic_drake.mpc.backends import BACKENDS as SOLVERS


def add_run_arguments(parser: argparse.ArgumentParser) -> None:
    """The options shared by ``mpic-drake run`` and ``mpic-drake demo``."""
    parser.add_argument("--goal-offset", nargs=3, type=float, default=(0.0, 0.0, 0.0),
                        metavar=("DX", "DY", "DZ"), help="move the workpiece (m)")
    parser.add_argument("--elbow-z-max", type=float, default=None, metavar="Z",
                        help="upper bound on the elbow's z in every MP (m)")
    parser.add_argument("--solver", choices=SOLVERS, default="rti")
    parser.add_argument("--meshcat", action="store_true", help="draw the run live in Meshcat")
    parser.add_argument("--html", type=Path, default=None, help="write a Meshcat recording")
    parser.add_argument("--plots", type=Path, default=None, metavar="DIR", help="PNG plots")
    parser.add_argument("--report", type=Path, default=None, metavar="FILE", help="JSON report")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-time", type=float, default=None, help="simulated time limit (s)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def options_from_args(args, title: str) -> RunOptions:
    return RunOptions(solver=args.solver, goal_offset=tuple(args.goal_offset),
                      elbow_z_max=args.elbow_z_max, meshcat=args.meshcat, html=args.html,
                      plots_dir=args.plots, report=args.report, seed=args.seed,
                      max_sim_time=args.max_time, progress_bar=not args.no_progress,
                      title=title)


def run_main(argv: list[str]) -> int:
    """``mpic-drake run TASK.yaml``: execute a trained task."""
    parser = argparse.ArgumentParser(prog="mpic-drake run", description=run_main.__doc__)
    parser.add_argument("task", type=Path, help="trained task file (from mpic-drake train)")
    parser.add_argument("--scenario", type=Path, default=None,
                        help="station StationConfig YAML (default: scenario.yaml beside the task, "
                             "else the default station with the demonstration's tool)")
    add_run_arguments(parser)
    args = parser.parse_args(argv)
    try:
        task, dmps, base = load_trained_task(args.task)
        scenario = station_config_for_task(task, base, args.scenario)
        report, _, _ = run_trained(task, dmps, scenario, options_from_args(args, task.name))
    except (ValueError, FileNotFoundError) as e:
        print(f"mpic-drake run: error: {e}", file=sys.stderr)
        return 2
    print_summary(report)
    return 0 if report["success"] else 1
