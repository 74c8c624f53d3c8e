"""``mpic-drake teach`` and ``mpic-drake train``: record a demonstration, train a task on it.

``mpic-drake teach SCENARIO --out demo.npz [--seed N] [--meshcat]`` runs the simulated worker of
a scenario (:mod:`mpic_drake.teaching.worker_scripts`) and writes the demonstration (``.npz``, or
CSV when the name ends in ``.csv``), optionally its plot.

``mpic-drake train DEMO --task TASK.yaml --out DIR`` cuts a demonstration (``.npz`` or ``.csv``)
into the segments that the task's MPs name (``objective.segment``), fits each MP's DMPs on its
segment (:class:`mpic_drake.dmp.dmp.MpDmps`, eqs. (4)-(6), ``s_loc`` = normalised time) and writes
into DIR:

* ``<task>.yaml`` -- the task, naming its demonstration and its DMP file (``mpic-drake run``);
* ``<task>_dmps.json`` -- the trained DMPs of every MP (:class:`mpic_drake.dmp.dmp.TaskDmps`);
* ``demonstration.npz`` -- the demonstration it was trained on;
* ``segments.json`` -- the demonstration segments used (times from the demonstration's start).

Segments, in order of precedence: ``--spans`` (times in s, as the paper cuts its demonstrations
manually), ``--fractions`` (of the duration), ``--auto`` (the automatic suggestion from contact
onset/loss and force peaks, :func:`~mpic_drake.teaching.segmentation.suggest_boundaries`; it must
yield as many segments as the task uses), else the segments recorded with a simulated
demonstration (its metadata). Generated MPs (``segment: null``) get a placeholder that the run
replaces by its planned path.

Exit status: 0 on success, 2 on bad input (the message names the file and field).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from mpic_drake.teaching.recording import Demonstration, DemonstrationError, load, save_npz
from mpic_drake.teaching.segmentation import (
    spans_from_boundaries,
)
from mpic_drake.training import choose_segments, num_segments, train_task


def _fail(command: str, message: str) -> int:
    print(f"mpic-drake {command}: {message}", file=sys.stderr)
    return 2


# ------------------------------------------------------------------------------------------------
# teach
# ------------------------------------------------------------------------------------------------


def teach_main(argv: list[str]) -> int:
    """``mpic-drake teach SCENARIO --out FILE [--seed N] [--meshcat] [--plot PNG]``."""
    from mpic_drake.teaching.worker_scripts import PLANS

    parser = argparse.ArgumentParser(
        prog="mpic-drake teach",
        description="Record a simulated kinesthetic demonstration: a virtual worker guides the "
                    "arm (teaching mode) by its handle through a scenario.",
        epilog="scenarios: " + "; ".join(f"{p.name}: {p.description}" for p in PLANS.values()))
    parser.add_argument("scenario", choices=sorted(PLANS))
    parser.add_argument("--out", type=Path, required=True,
                        help="demonstration file to write (.npz, or .csv)")
    parser.add_argument("--seed", type=int, default=0,
                        help="seeds the worker's variations and tremor (default 0)")
    parser.add_argument("--meshcat", action="store_true",
                        help="show the run live in Meshcat (in real time)")
    parser.add_argument("--rate", type=float, default=200.0, help="sample rate in Hz (>= 100)")
    parser.add_argument("--plot", type=Path, default=None, metavar="PNG",
                        help="also plot position and force over time")
    args = parser.parse_args(argv)
    if args.out.suffix.lower() not in (".npz", ".csv"):
        return _fail("teach", f"--out {args.out}: the file must end in .npz or .csv")
    if not args.rate >= 100.0:
        return _fail("teach", f"--rate {args.rate}: must be >= 100 Hz")

    from mpic_drake.teaching.csv_log import save_csv
    from mpic_drake.teaching.session import teach

    meshcat = None
    if args.meshcat:
        from mpic_drake.station.visualization import start_meshcat

        meshcat = start_meshcat()
        print(f"Meshcat: {meshcat.web_url()}", file=sys.stderr)
    demo = teach(args.scenario, seed=args.seed, meshcat=meshcat, rate_hz=args.rate,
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


def _print_demo(demo: Demonstration) -> None:
    m = demo.metadata
    print(f"{m.get('scenario')}: {demo.duration:.2f} s, {demo.num_samples} samples at "
          f"{m['sample_rate_hz']:.0f} Hz, seed {m.get('seed')}")
    if "insertion_depth" in demo.channels:
        print(f"  max insertion depth {1e3 * np.max(demo.channels['insertion_depth']):.1f} mm; "
              f"min f_z {demo.wrench[:, 2].min():.1f} N")
    for s in m.get("segments") or []:
        print(f"  segment {s['name']}: [{s['t_start']:.3f}, {s['t_end']:.3f}] s")


# ------------------------------------------------------------------------------------------------
# train
# ------------------------------------------------------------------------------------------------


def _parse_spans(text: str, option: str) -> list[tuple[float, float]]:
    """``"0:1.5,1.5:4"`` -> [(0, 1.5), (1.5, 4)]; a single list ``"0,1.5,4"`` of boundaries too."""
    try:
        if ":" in text:
            spans = []
            for part in text.split(","):
                a, b = part.split(":")
                spans.append((float(a), float(b)))
            return spans
        return spans_from_boundaries([float(x) for x in text.split(",")])
    except ValueError as e:
        raise ValueError(f"{option} {text!r}: expected 'a:b,b:c,...' or 'b0,b1,...' ({e})") \
            from None








def train_main(argv: list[str]) -> int:
    """``mpic-drake train DEMO --task TASK.yaml --out DIR [--spans ...|--fractions ...|--auto]``."""
    parser = argparse.ArgumentParser(
        prog="mpic-drake train",
        description="Train the DMPs of a task's MPs on a demonstration (.npz or .csv).")
    parser.add_argument("demo", type=Path, help="demonstration file (.npz or .csv)")
    parser.add_argument("--task", type=Path, required=True, help="task file (YAML)")
    parser.add_argument("--out", type=Path, required=True, help="output folder")
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--spans", default=None, metavar="A:B,B:C,...",
                       help="segments in seconds from the demonstration's start")
    group.add_argument("--fractions", default=None, metavar="A:B,B:C,...",
                       help="segments in fractions of the demonstration's duration")
    group.add_argument("--auto", action="store_true",
                       help="segment at detected contact onsets/losses and force peaks")
    parser.add_argument("--wrench-sign", type=float, default=1.0, choices=(1.0, -1.0),
                        help="CSV only: -1 if the file's wrench acts on the robot")
    parser.add_argument("--n-basis", type=int, default=None, help="DMP kernels per dimension")
    parser.add_argument("--alpha", type=float, default=None, help="DMP gain alpha of eq. (4)")
    args = parser.parse_args(argv)

    from mpic_drake.task.load import TaskFileError, load_task, save_task

    try:
        options = {"wrench_sign": args.wrench_sign} if args.demo.suffix.lower() == ".csv" else {}
        demo = load(args.demo, **options)
    except FileNotFoundError:
        return _fail("train", f"{args.demo}: no such file")
    except DemonstrationError as e:
        return _fail("train", str(e))
    try:
        task = load_task(args.task)
    except TaskFileError as e:
        return _fail("train", str(e))
    except (OSError, ValueError) as e:
        return _fail("train", f"{args.task}: {e}")
    try:
        n_segments = num_segments(task)
    except ValueError as e:
        return _fail("train", f"{args.task}: {e}")
    try:
        spans = None if args.spans is None else _parse_spans(args.spans, "--spans")
        fractions = None if args.fractions is None else _parse_spans(args.fractions,
                                                                     "--fractions")
        segments, how = choose_segments(demo, n_segments, spans, fractions, args.auto)
        dmps = train_task(demo, task, segments, args.n_basis, args.alpha)
    except ValueError as e:
        return _fail("train", f"{args.demo}: {e}")

    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    stem = task.name or args.task.stem
    dmp_name, task_name = f"{stem}_dmps.json", f"{stem}.yaml"
    demo_name = "demonstration.npz"
    save_npz(demo, out / demo_name)
    dmps.save(out / dmp_name)
    task.demonstration = demo_name
    task.dmp_file = dmp_name
    save_task(task, out / task_name)
    record = {"demonstration": demo_name, "source": str(args.demo), "how": how,
              "segments": [{"index": i, "name": s.name, "t_start": s.t_start, "t_end": s.t_end,
                            "samples": s.i_end - s.i_start} for i, s in enumerate(segments)],
              "mps": [{"name": mp.name, "span": list(mp.span), "segment": mp.objective.segment}
                      for mp in task.mps()]}
    (out / "segments.json").write_text(json.dumps(record, indent=2) + "\n")
    print(f"trained {task.num_mps()} MPs of '{stem}' on {args.demo} ({how}):")
    for mp in task.mps():
        k = mp.objective.segment
        src = "generated path" if k is None else (
            f"segment {k} '{segments[k].name}' [{segments[k].t_start:.3f}, "
            f"{segments[k].t_end:.3f}] s")
        objectives = [n for n in ("joint", "pose", "wrench") if getattr(mp.objective, n)]
        print(f"  MP {mp.name:<16} s {mp.span}: {src}; {', '.join(objectives)}")
    print(f"wrote {out / task_name}, {out / dmp_name}, {out / 'segments.json'}")
    return 0
