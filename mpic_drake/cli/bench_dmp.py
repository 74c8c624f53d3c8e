"""``mpic-drake bench dmp``: DMP fit, rollout and reference-evaluation times (medians).

Prints, for 2-D handwriting-like demonstrations (1000 irregular, noisy samples, 50 kernels):
fit time, rollout (re-integration after a goal change) time, a 40-point ``rollout`` and the
reproduction RMSE; and for a synthetic 7-MP task (pose, wrench and joint objectives): the time to
build the ``DmpReference`` output for a moved goal and to evaluate 41 values of ``s`` (the MPC's
N + 1 knots), through the published :class:`DmpPathReference` and through the base
``TabulatedPathReference`` for comparison. Tests never time anything; this script does.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def handwriting_demo(rng: np.random.Generator, n: int = 1000, noise: float = 0.003):
    """A 2-D handwriting-like stroke: random smooth loops ending at the origin (as LASA shapes),
    sampled at irregular times with Gaussian noise of ``noise`` times its range.

    Returns:
        (s (n,), y_noisy (n, 2), y_clean (n, 2)).
    """
    s = np.sort(np.concatenate([[0.0, 1.0], rng.uniform(0.0, 1.0, n - 2)]))
    mj = 10 * s**3 - 15 * s**4 + 6 * s**5
    y = np.zeros((n, 2))
    start = rng.uniform(-40.0, 40.0, 2)
    for d in range(2):
        k = rng.integers(1, 4, 3)
        amp = rng.uniform(-12.0, 12.0, 3)
        wig = sum(a * np.sin(np.pi * kk * mj) for a, kk in zip(amp, k, strict=True))
        y[:, d] = start[d] * (1.0 - mj) + wig
    rng_y = np.max(np.ptp(y, axis=0))
    return s, y + noise * rng_y * rng.standard_normal(y.shape), y


def synthetic_task(n_mps: int = 7, n_basis: int = 30):
    """A 7-MP task on one smooth 10 s demonstration: pose in every MP, joints in the first four,
    a wrench in the last three.

    Returns:
        Its :class:`~mpic_drake.dmp.dmp.TaskDmps`.
    """
    from mpic_drake.dmp import MpDmps, TaskDmps

    t = np.linspace(0.0, 10.0, 2001)
    p = np.stack([0.45 + 0.1 * np.sin(t / 3), 0.1 * np.cos(t / 2), 0.35 - 0.01 * t], axis=1)
    half = 0.5 * (0.3 * np.sin(t / 4))
    quat = np.stack([np.cos(half), np.sin(half), 0 * t, 0 * t], axis=1)
    q = 0.3 * np.sin(t[:, None] * np.arange(1, 8) / 10.0)
    wrench = np.zeros((len(t), 6))
    wrench[:, 2] = -10.0 * np.sin(np.pi * t / 10.0) ** 2
    edges = np.linspace(0, len(t) - 1, n_mps + 1).astype(int)
    mps = []
    for i in range(n_mps):
        sl = slice(edges[i], edges[i + 1] + 1)
        mps.append(MpDmps.fit_segment(
            t[sl], p=p[sl], quat=quat[sl], q=q[sl] if i < 4 else None,
            wrench=wrench[sl] if i >= n_mps - 3 else None, n_basis=n_basis, name=f"mp{i}"))
    return TaskDmps(np.linspace(0.0, 1.0, n_mps + 1), mps)


def _median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of ``mpic-drake bench dmp``."""
    parser.add_argument("--repeats", type=int, default=200, help="repeats per timing")
    parser.add_argument("--demos", type=int, default=30, help="handwriting-like demos")
    parser.add_argument("--n-basis", type=int, default=50)


def _bench_fit_and_rollout(demos: int, n_basis: int, repeats: int) -> None:
    """Prints fit, rollout and reproduction figures of ``demos`` handwriting-like demos."""
    from mpic_drake.dmp import Dmp

    rng = np.random.default_rng(0)
    fit_ms, roll_ms, eval_us, rmse = [], [], [], []
    s40 = np.linspace(0.0, 1.0, 40)
    for _ in range(demos):
        s, y, y_clean = handwriting_demo(rng)
        dmp = Dmp.fit(s, y, n_basis=n_basis)
        fit_ms.append(1e3 * _median_time(lambda s=s, y=y: Dmp.fit(s, y, n_basis=n_basis),
                                         max(5, repeats // 10)))
        goal = dmp.goal + 1.0
        roll_ms.append(1e3 * _median_time(lambda d=dmp, g=goal: d.with_goal(g).table(),
                                          max(5, repeats // 10)))
        dmp.table()
        eval_us.append(1e6 * _median_time(lambda d=dmp: d.rollout(s40), repeats))
        err = dmp.rollout(s)[0] - y_clean
        rmse.append(np.sqrt(np.mean(np.sum(err**2, axis=1))) / np.max(np.ptp(y_clean, axis=0)))
    print(f"DMP, 2-D handwriting-like demos ({demos} shapes, 1000 irregular noisy samples, "
          f"{n_basis} kernels):")
    print(f"  fit                      median {np.median(fit_ms):8.3f} ms")
    print(f"  rollout (new goal)       median {np.median(roll_ms):8.3f} ms  "
          f"({dmp.n_grid}-point table)")
    print(f"  rollout(s), 40 points    median {np.median(eval_us):8.1f} us")
    print(f"  reproduction RMSE vs the noise-free shape: median {100 * np.median(rmse):.3f} % "
          f"of range, max {100 * np.max(rmse):.3f} %")


def _bench_reference(repeats: int) -> None:
    """Prints the DmpReference figures of the synthetic 7-MP task."""
    from mpic_drake.dmp.reference import DmpReference
    from mpic_drake.dmp.tabulated import TabulatedPathReference
    from mpic_drake.messages import GoalOffset

    t0 = time.perf_counter()
    task = synthetic_task()
    train_s = time.perf_counter() - t0
    system = DmpReference(task)
    context = system.CreateDefaultContext()
    port = system.get_path_reference_output_port()
    ref = port.Eval(context)
    s41 = np.linspace(0.0, 1.0, 41)
    base = TabulatedPathReference(ref.boundaries, ref.tables)
    goals = [GoalOffset((0.0, 0.01 * (i + 1), 0.0), from_mp=3) for i in range(20)]
    build_ms = 1e3 * np.median([_median_time(lambda g=g: system.reference_for(g), 1)
                                for g in goals])
    system.get_goal_input_port().FixValue(context, goals[0])
    port.Eval(context)
    cached_us = 1e6 * _median_time(lambda: port.Eval(context), repeats)
    print(f"DmpReference, 7-MP task (pose in all, joints in 4, wrench in 3; trained in "
          f"{train_s:.2f} s):")
    print(f"  new goal -> new reference median {build_ms:8.3f} ms")
    print(f"  output Eval, goal unchanged   median {cached_us:8.1f} us (cached, same object)")
    print(f"  evaluate 41 s values          median "
          f"{1e6 * _median_time(lambda: ref.evaluate(s41), repeats):8.1f} us "
          f"(DmpPathReference)")
    print(f"  evaluate 41 s values          median "
          f"{1e6 * _median_time(lambda: base.evaluate(s41), repeats):8.1f} us "
          f"(TabulatedPathReference, for comparison)")


def run(args) -> int:
    """Runs the benchmark and prints the figures.

    Returns:
        0.
    """
    _bench_fit_and_rollout(args.demos, args.n_basis, args.repeats)
    _bench_reference(args.repeats)
    return 0
