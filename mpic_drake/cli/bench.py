"""``mpic-drake bench {dmp, mpc}``: the benchmark scripts (they print figures; tests never time)."""

from __future__ import annotations

import importlib
import sys

BENCHMARKS = {
    "dmp": "mpic_drake.cli.bench_dmp:main",
    "mpc": "mpic_drake.cli.bench_mpc:main",
}


def main(argv: list[str]) -> int:
    if not argv or argv[0] not in BENCHMARKS:
        print(f"usage: mpic-drake bench {{{', '.join(BENCHMARKS)}}} [options]", file=sys.stderr)
        return 2
    module_name, func_name = BENCHMARKS[argv[0]].split(":")
    return int(getattr(importlib.import_module(module_name), func_name)(argv[1:]) or 0)
