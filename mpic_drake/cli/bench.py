"""``mpic-drake bench dmp | mpc``: the benchmarks (they print figures; tests never time anything).

``dmp``: DMP fit, rollout and reference-evaluation times (:mod:`mpic_drake.cli.bench_dmp`).
``mpc``: solve times of the MPIC-PF backends (:mod:`mpic_drake.cli.bench_mpc`).
"""

from __future__ import annotations

import argparse

from mpic_drake.cli import bench_dmp
from mpic_drake.cli.arguments import add_forwarded_command


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """``dmp`` (parsed here) and ``mpc`` (parses its own options)."""
    names = parser.add_subparsers(dest="benchmark", required=True, metavar="BENCHMARK")
    dmp = names.add_parser("dmp", help="DMP fit, rollout and reference evaluation times",
                           description=bench_dmp.__doc__,
                           formatter_class=argparse.RawDescriptionHelpFormatter)
    bench_dmp.add_arguments(dmp)
    add_forwarded_command(names, "mpc", "mpic_drake.cli.bench_mpc:main", 2,
                          "solve times of the MPIC-PF backends")


def run(args) -> int:
    """Runs the benchmark ``args.benchmark`` (``mpc`` is forwarded before it gets here)."""
    return bench_dmp.run(args)
