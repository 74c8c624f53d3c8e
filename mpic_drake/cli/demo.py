"""``mpic-drake demo NAME``: the showcases.

``peg-in-hole``, ``snap-ethernet``, ``snap-audio``: the paper's scenarios end to end -- teach in
simulation (or ``--demo FILE``), segment, train the DMPs, execute with MPIC-PF, report
(:mod:`mpic_drake.execution.showcases`). Exit status 0 when the run succeeded, 1 when not.

``station``: the station on its own, pressing on the board (:mod:`mpic_drake.cli.station_demo`).

Exit status 2 on bad input, 130 on Ctrl-C during the run.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mpic_drake.cli.arguments import fail
from mpic_drake.cli.run import add_run_arguments, options_from_args, print_perturbations
from mpic_drake.execution.showcases import SHOWCASES

STATION_HELP = "the station alone: hold a pose pressing on the board"


def _add_station_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--html", help="write a self-contained Meshcat recording (HTML) here")
    parser.add_argument("--duration", type=float, default=3.0, help="simulated seconds (3)")
    parser.add_argument("--meshcat", action="store_true", help="show the run live in Meshcat")
    parser.add_argument("--tool", default="peg", choices=["peg", "rj45", "audio"])
    parser.add_argument("--figures", action="store_true",
                        help="instead, measure and print the station's figures (FK error, PD "
                             "steady-state error, estimator errors, real-time factor)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """A subcommand per showcase, and ``station``."""
    names = parser.add_subparsers(dest="name", required=True, metavar="NAME")
    for name, showcase in SHOWCASES.items():
        sub = names.add_parser(
            name, help=showcase.summary,
            description=f"{showcase.summary}, end to end: teach in simulation (or --demo), "
                        "train DMPs, execute with MPIC-PF, report.")
        sub.add_argument("--demo", type=Path, default=None, metavar="FILE",
                         help="a recorded demonstration (.npz or .csv) instead of teaching one")
        add_run_arguments(sub)
    station = names.add_parser(
        "station", help=STATION_HELP,
        description="The arm holds its tool pressing lightly on the task board (PD + gravity "
                    "compensation at 1 kHz); optional Meshcat recording to HTML.")
    _add_station_arguments(station)


def run(args) -> int:
    """Runs the showcase ``args.name``."""
    return _run_station(args) if args.name == "station" else _run_showcase(args)


def _run_showcase(args) -> int:
    from mpic_drake.execution.report import exit_status, print_summary
    from mpic_drake.execution.showcases import run_showcase

    options = options_from_args(args, args.name)
    try:
        report, _, _ = run_showcase(args.name, options, args.demo, teach_seed=args.seed)
    except (ValueError, FileNotFoundError, TimeoutError) as e:
        return fail(f"demo {args.name}", f"error: {e}")
    print_summary(report)
    print_perturbations(report)
    for what, path in (("report", options.report), ("plots", options.plots_dir),
                       ("recording", options.html)):
        if path is not None:
            print(f"  {what}: {path}")
    return exit_status(report)


def _run_station(args) -> int:
    from mpic_drake.cli.station_demo import run_station_demo, station_figures

    if args.figures:
        for name, value in station_figures().items():
            print(f"{name:<36} {value:.3g}")
        return 0
    try:
        fig = run_station_demo(args.duration, args.html, args.meshcat, args.tool)
    except ValueError as e:
        return fail("demo station", str(e))
    w = fig["wrench_estimate"]
    print(f"tool {fig['tool']}: TCP at z = {fig['tcp_position'][2]:.4f} m "
          f"(board surface {fig['board_surface_z']:.4f} m)")
    print(f"wrench estimate [N, N m]: f = ({w[0]:.2f}, {w[1]:.2f}, {w[2]:.2f}), "
          f"m = ({w[3]:.3f}, {w[4]:.3f}, {w[5]:.3f})  (pressing down: f_z < 0)")
    print(f"real-time factor {fig['real_time_factor']:.2f}")
    if fig["html"]:
        print(f"recording written to {fig['html']}")
    if args.meshcat and sys.stdin.isatty():
        input("The recording is published in Meshcat; press Enter to quit. ")
    return 0


def main(argv: list[str]) -> int:
    """``mpic-drake demo ARGV`` (kept for scripts that called the old entry point)."""
    from mpic_drake.cli.main import main as mpic_drake

    return mpic_drake(["demo", *argv])

