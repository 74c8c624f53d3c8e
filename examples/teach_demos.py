"""Records one simulated kinesthetic demonstration per showcase and plots it.

    python examples/teach_demos.py [--seed N] [--out DIR] [--plots DIR] [SHOWCASE ...]

writes ``DIR/<showcase>.npz`` and ``docs/img/demo_<showcase>.png`` (TCP position and F/T force
over time, the demonstration segments shaded) and prints a few figures of each run.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from mpic_drake.teaching.plotting import plot_demonstration
from mpic_drake.teaching.recording import save_npz
from mpic_drake.teaching.session import teach
from mpic_drake.teaching.worker_scripts import PLANS, get_plan

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, default=Path("demos"))
    parser.add_argument("--plots", type=Path, default=ROOT / "docs" / "img")
    parser.add_argument("showcases", nargs="*", default=list(PLANS), metavar="SHOWCASE",
                        help=f"worker scripts to record (default: all of {', '.join(PLANS)})")
    args = parser.parse_args()
    for name in args.showcases:
        plan = get_plan(name)
        start = time.perf_counter()
        demo = teach(plan, seed=args.seed)
        wall = time.perf_counter() - start
        save_npz(demo, args.out / f"{name}.npz")
        png = plot_demonstration(demo, args.plots / f"demo_{name}.png")
        fz = demo.wrench[:, 2]
        depth = demo.channels["insertion_depth"]
        hand = demo.channels["hand_wrench"][:, :3]
        contact = demo.channels["contact_force"][:, :3]
        print(f"{name}: {demo.duration:.2f} s simulated in {wall:.1f} s wall, "
              f"{demo.num_samples} samples; completed={demo.metadata['completed']}, "
              f"guard timeouts={demo.metadata['guard_timeouts']}")
        print(f"  max insertion depth {depth.max() * 1e3:.2f} mm (target {plan.depth * 1e3:.1f})"
              f"; min F/T f_z {fz.min():.1f} N at t = {demo.t[np.argmin(fz)]:.2f} s; "
              f"max |hand force| {np.linalg.norm(hand, axis=1).max():.1f} N")
        err = np.linalg.norm(demo.wrench[:, :3] - contact, axis=1)
        print(f"  |F/T - contact truth| median {np.median(err):.2f} N; segments "
              + ", ".join(f"{s['name']} [{s['t_start']:.2f}, {s['t_end']:.2f}]"
                          for s in demo.metadata["segments"]))
        print(f"  -> {png}")


if __name__ == "__main__":
    main()
