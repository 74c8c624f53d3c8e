"""Training: a demonstration and a task file in, a trained task out (paper §II-C, §III).

The demonstration is cut into the segments the task's MPs name (by hand, by fractions, or from
the automatic suggestions of :mod:`mpic_drake.teaching.segmentation`), each MP's DMPs are fitted
on its segment (:class:`mpic_drake.dmp.dmp.MpDmps`, eqs. (4)-(6), ``s_loc`` = normalised time),
and the trained task is written as files that ``mpic-drake run`` executes. Generated MPs
(``segment: null``) get a placeholder that the run replaces by its planned path.

Segments, in order of precedence: manual spans (times in s, as the paper cuts its demonstrations
by hand), fractions of the duration, the automatic suggestion from contact onset/loss and force
peaks (:func:`~mpic_drake.teaching.segmentation.suggest_boundaries`; it must yield as many
segments as the task uses), else the segments recorded with a simulated demonstration (its
metadata).
"""

from __future__ import annotations

import copy
import json
from dataclasses import dataclass
from pathlib import Path

from mpic_drake.files import atomic_write
from mpic_drake.task.load import save_task
from mpic_drake.teaching.recording import Demonstration, save_npz
from mpic_drake.teaching.segmentation import (
    DemoSegment,
    detect_events,
    segment,
    spans_from_boundaries,
    suggest_boundaries,
)


def num_segments(task) -> int:
    """The number of demonstration segments a task uses (its MPs' largest ``objective.segment``
    plus one).

    Args:
        task: the :class:`mpic_drake.task.schema.Task`.

    Returns:
        The segment count to cut its demonstration into.

    Raises:
        ValueError: no MP names a demonstration segment.
    """
    used = [mp.objective.segment for mp in task.mps() if mp.objective.segment is not None]
    if not used:
        raise ValueError("no MP names a demonstration segment")
    return max(used) + 1


def choose_segments(demo: Demonstration, n_segments: int, spans=None, fractions=None,
                    auto: bool = False) -> tuple[list[DemoSegment], str]:
    """Cuts ``demo`` into ``n_segments`` pieces (see the module docstring for the precedence).

    Returns:
        (segments, how they were chosen).

    Raises:
        ValueError: a count that does not match, spans outside the demonstration.
    """
    if spans is not None:
        chosen, unit, how = spans, "time", "manual spans (s)"
    elif fractions is not None:
        chosen, unit, how = fractions, "fraction", "manual spans (fractions)"
    elif auto:
        bounds = suggest_boundaries(demo, n_segments=n_segments)
        chosen, unit, how = spans_from_boundaries(bounds), "time", "automatic suggestion"
    elif demo.metadata.get("segments"):
        recorded = demo.metadata["segments"]
        chosen = [(s["t_start"], s["t_end"]) for s in recorded]
        unit, how = "time", "segments recorded with the demonstration"
        names = [s["name"] for s in recorded]
        if len(chosen) == n_segments:
            return segment(demo, chosen, unit=unit, names=names), how
    else:
        raise ValueError("the demonstration records no segments: give --spans, --fractions or "
                         "--auto")
    if len(chosen) != n_segments:
        events = ", ".join(f"{e.kind} at {e.t - demo.t[0]:.3f} s" for e in detect_events(demo))
        raise ValueError(f"{how} gives {len(chosen)} segment(s) but the task uses {n_segments}: "
                         f"{[tuple(round(x, 3) for x in s) for s in chosen]} (detected events: "
                         f"{events or 'none'}); give --spans")
    return segment(demo, chosen, unit=unit), how


def train_task(demo: Demonstration, task, segments: list[DemoSegment],
               n_basis: int | None = None, alpha: float | None = None):
    """Fits every MP's DMPs on its demonstration segment.

    Args:
        demo: the demonstration.
        task: the :class:`mpic_drake.task.schema.Task`.
        segments: the demonstration's segments; MP ``objective.segment`` indexes them.
        n_basis, alpha: DMP parameters (default: the DMP library's).

    Returns:
        The :class:`mpic_drake.dmp.dmp.TaskDmps` (generated MPs hold a placeholder joint DMP at the
        demonstration's first configuration; the run plans their path).
    """
    from mpic_drake.dmp import MpDmps, TaskDmps

    kw = {}
    if n_basis is not None:
        kw["n_basis"] = n_basis
    if alpha is not None:
        kw["alpha"] = alpha
    entries = []
    for mp in task.mps():
        o = mp.objective
        if o.segment is None:
            entries.append(MpDmps.holding(segments[0].demo.q[0], mp.name))
            continue
        piece = segments[o.segment].demo
        try:
            entries.append(MpDmps.fit_segment(
                piece.t, p=piece.position if o.pose else None,
                quat=piece.quaternion if o.pose else None,
                wrench=piece.wrench if o.wrench else None, q=piece.q if o.joint else None,
                name=mp.name, **kw))
        except ValueError as e:
            raise ValueError(f"MP '{mp.name}' (segment {o.segment}): {e}") from e
    return TaskDmps(task.boundaries(), entries)


@dataclass
class TrainedFiles:
    """What :func:`write_trained_task` wrote (paths).

    Attributes:
        task: ``<name>.yaml``, the task naming its demonstration and DMP file
            (``mpic-drake run`` reads it).
        dmps: ``<name>_dmps.json``, the trained DMPs of every MP.
        demonstration: ``demonstration.npz``, the demonstration they were trained on.
        segments: ``segments.json``, the demonstration segments used (times from its start).
    """

    task: Path
    dmps: Path
    demonstration: Path
    segments: Path


def segments_record(task, segments: list[DemoSegment], how: str, demonstration: str,
                    source: str) -> dict:
    """The content of ``segments.json``: which segment each MP was trained on, and how chosen."""
    return {"demonstration": demonstration, "source": source, "how": how,
            "segments": [{"index": i, "name": s.name, "t_start": s.t_start, "t_end": s.t_end,
                          "samples": s.i_end - s.i_start} for i, s in enumerate(segments)],
            "mps": [{"name": mp.name, "span": list(mp.span), "segment": mp.objective.segment}
                    for mp in task.mps()]}


def write_trained_task(out: Path, name: str, task, demo: Demonstration, dmps,
                       segments: list[DemoSegment], how: str, source: str = "") -> TrainedFiles:
    """Writes a trained task into the folder ``out`` (see :class:`TrainedFiles`).

    Args:
        out: the folder (created).
        name: the files' stem (the task's name).
        task: the task (not changed: the written copy names the demonstration and DMP file).
        demo: the demonstration.
        dmps: the trained :class:`~mpic_drake.dmp.dmp.TaskDmps` (:func:`train_task`).
        segments: the segments they were trained on.
        how: how the segments were chosen (:func:`choose_segments`).
        source: where the demonstration came from (recorded in ``segments.json``).

    Returns:
        The paths written.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files = TrainedFiles(task=out / f"{name}.yaml", dmps=out / f"{name}_dmps.json",
                         demonstration=out / "demonstration.npz",
                         segments=out / "segments.json")
    save_npz(demo, files.demonstration)
    dmps.save(files.dmps)
    trained = copy.deepcopy(task)
    trained.demonstration = files.demonstration.name
    trained.dmp_file = files.dmps.name
    save_task(trained, files.task)
    text = json.dumps(segments_record(task, segments, how, files.demonstration.name, source),
                      indent=2) + "\n"
    atomic_write(files.segments, lambda f: f.write(text.encode()))
    return files
