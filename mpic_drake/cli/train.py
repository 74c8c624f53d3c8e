"""``mpic-drake train DEMO --task TASK.yaml --out DIR``: train a task's DMPs on a demonstration.

Cuts the demonstration (``.npz`` or ``.csv``) into the segments that the task's MPs name
(``objective.segment``), fits each MP's DMPs on its segment and writes into DIR:

* ``<task>.yaml`` -- the task, naming its demonstration and its DMP file (``mpic-drake run``);
* ``<task>_dmps.json`` -- the trained DMPs of every MP;
* ``demonstration.npz`` -- the demonstration it was trained on;
* ``segments.json`` -- the demonstration segments used (times from the demonstration's start).

Segments: ``--spans`` (seconds), ``--fractions`` (of the duration), ``--auto`` (contact onset/loss
and force peaks), else those recorded with a simulated demonstration (:mod:`mpic_drake.training`).

Before training, the demonstration's meaning is checked (:mod:`mpic_drake.teaching.import_checks`):
a TCP pose that does not match FK(q) of the recording's tool is bad input, a wrench whose sign
contradicts the contact is a warning on stderr.

Exit status: 0 on success, 2 on bad input (the message names the file and field).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from mpic_drake.cli.arguments import fail


class _BadInput(Exception):
    """A message for the user: the input named in it is wrong (exit status 2)."""


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The arguments of ``mpic-drake train``."""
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


def parse_spans(text: str, option: str) -> list[tuple[float, float]]:
    """``"0:1.5,1.5:4"`` -> [(0, 1.5), (1.5, 4)]; a list ``"0,1.5,4"`` of boundaries too.

    Raises:
        ValueError: naming ``option`` and the text.
    """
    from mpic_drake.teaching.segmentation import spans_from_boundaries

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


def _load_demonstration(path: Path, wrench_sign: float):
    from mpic_drake.teaching.recording import DemonstrationError, load

    try:
        return load(path, **({"wrench_sign": wrench_sign} if path.suffix.lower() == ".csv"
                             else {}))
    except FileNotFoundError:
        raise _BadInput(f"{path}: no such file") from None
    except DemonstrationError as e:
        raise _BadInput(str(e)) from None


def _check_demonstration(path: Path, demo) -> list[str]:
    """What the demonstration means (pose against FK(q), wrench sign): warnings, or bad input."""
    from mpic_drake.teaching.import_checks import check_recording
    from mpic_drake.teaching.recording import DemonstrationError

    try:
        return check_recording(demo, source=str(path))
    except DemonstrationError as e:
        raise _BadInput(str(e)) from None


def _load_task(path: Path):
    """The task and the number of demonstration segments it uses."""
    from mpic_drake.task.load import TaskFileError, load_task
    from mpic_drake.training import num_segments

    try:
        task = load_task(path)
    except TaskFileError as e:
        raise _BadInput(str(e)) from None
    except (OSError, ValueError) as e:
        raise _BadInput(f"{path}: {e}") from None
    try:
        return task, num_segments(task)
    except ValueError as e:
        raise _BadInput(f"{path}: {e}") from None


def _train(args, demo, task, n_segments: int):
    """(segments, how they were chosen, the trained DMPs)."""
    from mpic_drake.training import choose_segments, train_task

    try:
        spans = None if args.spans is None else parse_spans(args.spans, "--spans")
        fractions = (None if args.fractions is None
                     else parse_spans(args.fractions, "--fractions"))
        segments, how = choose_segments(demo, n_segments, spans, fractions, args.auto)
        return segments, how, train_task(demo, task, segments, args.n_basis, args.alpha)
    except ValueError as e:
        raise _BadInput(f"{args.demo}: {e}") from None


def _print_training(task, name: str, source: Path, segments, how: str, files) -> None:
    print(f"trained {task.num_mps()} MPs of '{name}' on {source} ({how}):")
    for mp in task.mps():
        k = mp.objective.segment
        src = "generated path" if k is None else (
            f"segment {k} '{segments[k].name}' [{segments[k].t_start:.3f}, "
            f"{segments[k].t_end:.3f}] s")
        objectives = [n for n in ("joint", "pose", "wrench") if getattr(mp.objective, n)]
        print(f"  MP {mp.name:<16} s {mp.span}: {src}; {', '.join(objectives)}")
    print(f"wrote {files.task}, {files.dmps}, {files.segments}")


def run(args) -> int:
    """Loads, segments, trains, writes the trained task and prints what it did."""
    from mpic_drake.training import write_trained_task

    try:
        demo = _load_demonstration(args.demo, args.wrench_sign)
        for warning in _check_demonstration(args.demo, demo):
            print(f"mpic-drake train: {warning}", file=sys.stderr)
        task, n_segments = _load_task(args.task)
        segments, how, dmps = _train(args, demo, task, n_segments)
    except _BadInput as e:
        return fail("train", str(e))
    name = task.name or args.task.stem
    files = write_trained_task(args.out, name, task, demo, dmps, segments, how, str(args.demo))
    _print_training(task, name, args.demo, segments, how, files)
    return 0
