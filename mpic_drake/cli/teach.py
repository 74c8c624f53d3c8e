"""``mpic-drake teach SHOWCASE --out FILE``: record a simulated kinesthetic demonstration.

A virtual worker guides the arm (teaching mode) by its handle through the showcase's script
(:mod:`mpic_drake.teaching.worker_scripts`); the demonstration is written as ``.npz``, or CSV
when the name ends in ``.csv``, optionally with its plot.

Exit status: 0 on success, 2 on bad input.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mpic_drake.cli.arguments import LazyChoices, fail

PLANS = LazyChoices("mpic_drake.teaching.worker_scripts", "PLANS")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The arguments of ``mpic-drake teach``."""
    parser.add_argument("plan", choices=PLANS, metavar="SHOWCASE",
                        help="the worker's script: %(choices)s")
    parser.add_argument("--out", type=Path, required=True,
                        help="demonstration file to write (.npz, or .csv)")
    parser.add_argument("--seed", type=int, default=0,
                        help="seeds the worker's variations and tremor (default 0)")
    parser.add_argument("--meshcat", action="store_true",
                        help="show the run live in Meshcat (in real time)")
    parser.add_argument("--rate", type=float, default=200.0, help="sample rate in Hz (>= 100)")
    parser.add_argument("--plot", type=Path, default=None, metavar="PNG",
                        help="also plot position and force over time")


def run(args) -> int:
    """Teaches, writes the demonstration (and its plot) and prints a summary."""
    if args.out.suffix.lower() not in (".npz", ".csv"):
        return fail("teach", f"--out {args.out}: the file must end in .npz or .csv")
    if not args.rate >= 100.0:
        return fail("teach", f"--rate {args.rate}: must be >= 100 Hz")

    from mpic_drake.teaching.csv_log import save_csv
    from mpic_drake.teaching.recording import save_npz
    from mpic_drake.teaching.session import teach

    meshcat = None
    if args.meshcat:
        from mpic_drake.station.visualization import start_meshcat

        meshcat = start_meshcat()
        print(f"Meshcat: {meshcat.web_url()}", file=sys.stderr)
    demo = teach(args.plan, seed=args.seed, meshcat=meshcat, rate_hz=args.rate,
                 realtime_rate=1.0 if args.meshcat else 0.0)
    (save_csv if args.out.suffix.lower() == ".csv" else save_npz)(demo, args.out)
    _print_demo(demo)
    print(f"wrote {args.out}")
    if args.plot is not None:
        from mpic_drake.teaching.plotting import plot_demonstration

        print(f"wrote {plot_demonstration(demo, args.plot)}")
    if not demo.metadata.get("completed", False):
        print("warning: the worker did not finish the script in time", file=sys.stderr)
    return 0


def _print_demo(demo) -> None:
    m = demo.metadata
    print(f"{m.get('scenario')}: {demo.duration:.2f} s, {demo.num_samples} samples at "
          f"{m['sample_rate_hz']:.0f} Hz, seed {m.get('seed')}")
    if "insertion_depth" in demo.channels:
        print(f"  max insertion depth {1e3 * demo.channels['insertion_depth'].max():.1f} mm; "
              f"min f_z {demo.wrench[:, 2].min():.1f} N")
    for s in m.get("segments") or []:
        print(f"  segment {s['name']}: [{s['t_start']:.3f}, {s['t_end']:.3f}] s")
