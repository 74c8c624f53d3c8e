"""The paper's three scenarios as showcases (paper §III): teach -> segment -> train -> execute.

:func:`run_showcase` records a simulated kinesthetic demonstration (or loads a recorded one),
cuts it into the segments its task file names, trains every MP's DMPs on its segment
(:func:`teach_and_train`) and executes the task with the full Diagram (PD + estimator +
sequencer + DmpReference + MPIC-PF + plant; :func:`execute_showcase`);
``mpic-drake demo peg-in-hole | snap-ethernet | snap-audio`` is its command line.

Success of a run is the sequencer's verdict *and* the physical outcome: the peg inserted to at
least 90 % of the hole's depth, a connector through its latch to within 1 mm of its stop, and no
measured contact force above the force bound of the MP running at that moment.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class Showcase:
    """What defines one of the paper's scenarios.

    Attributes:
        name: CLI name (also the name of the simulated worker's script).
        task_file: the task file shipped in ``mpic_drake/task/tasks`` (without ``.yaml``).
        tool: the station's tool.
        feature: the board feature it goes into.
        summary: one line on what it shows.
    """

    name: str
    task_file: str
    tool: str
    feature: str
    summary: str = ""

    def insertion_target(self) -> float:
        """Depth the run must reach: 90 % of the hole, or the connector's stop less 1 mm."""
        from mpic_drake.station.board import AUDIO_PROFILE, FEATURES, RJ45_PROFILE

        if self.feature == "hole":
            return 0.9 * FEATURES["hole"].depth
        profile = {"rj45": RJ45_PROFILE, "audio": AUDIO_PROFILE}[self.feature]
        return profile.d_full - 1e-3


SHOWCASES = {
    "peg-in-hole": Showcase(
        "peg-in-hole", "peg_in_hole", "peg", "hole",
        "peg-in-hole with spatial scaling and an elbow bound (paper §III-B)"),
    "snap-ethernet": Showcase(
        "snap-ethernet", "snap_ethernet", "rj45", "rj45",
        "snap assembly of an RJ45 plug (paper §III-A)"),
    "snap-audio": Showcase(
        "snap-audio", "snap_audio", "audio", "audio",
        "snap assembly of a 3.5 mm audio plug (paper §III-A)"),
}


def demo_trace(task, segments):
    """The demonstration's segments on the task's global progress (for the report and plots).

    Returns:
        The :class:`~mpic_drake.execution.plots.DemoTrace`.
    """
    from mpic_drake.execution.plots import DemoTrace

    s, p, w = [], [], []
    for mp in task.mps():
        k = mp.objective.segment
        if k is None:
            continue
        piece = segments[k].demo
        tau = (piece.t - piece.t[0]) / (piece.t[-1] - piece.t[0])
        s.append(mp.span[0] + tau * (mp.span[1] - mp.span[0]))
        p.append(piece.position)
        w.append(piece.wrench)
    return DemoTrace(np.concatenate(s), np.concatenate(p), np.concatenate(w))


@dataclass
class TrainedShowcase:
    """A showcase taught (or loaded) and trained, ready to execute.

    Attributes:
        spec: the :class:`Showcase`.
        task: its task (:class:`~mpic_drake.task.schema.Task`).
        dmps: the trained :class:`~mpic_drake.dmp.TaskDmps`.
        demo: the demonstration they were trained on.
        segments: its segments (MP ``objective.segment`` indexes them).
        how: how the segments were chosen (:func:`~mpic_drake.training.choose_segments`).
    """

    spec: Showcase
    task: object
    dmps: object
    demo: object
    segments: list
    how: str

    def demo_trace(self):
        """The demonstration on the task's progress (:func:`demo_trace`)."""
        return demo_trace(self.task, self.segments)


def showcase(name: str) -> Showcase:
    """The showcase ``name``; ValueError naming the valid ones for an unknown name."""
    if name not in SHOWCASES:
        raise ValueError(f"unknown showcase '{name}', valid: {', '.join(SHOWCASES)}")
    return SHOWCASES[name]


def teach_and_train(name: str, demo_file: Path | None = None,
                    teach_seed: int = 0) -> TrainedShowcase:
    """Teaches (or loads) a showcase's demonstration, segments it and trains the task's DMPs.

    Teaching runs the simulated worker on the nominal station (paper §III: the worker
    demonstrates once, on the workpiece as it is).

    Args:
        name: a key of :data:`SHOWCASES`.
        demo_file: a recorded demonstration to use instead of teaching one.
        teach_seed: seed of the simulated worker.

    Raises:
        ValueError: an unknown name, a demonstration that does not fit the task.
    """
    from mpic_drake.task.load import load_task
    from mpic_drake.task.skills import task_path
    from mpic_drake.teaching.recording import load as load_demonstration
    from mpic_drake.teaching.session import teach
    from mpic_drake.training import choose_segments, num_segments, train_task

    spec = showcase(name)
    task = load_task(task_path(spec.task_file))
    if demo_file is not None:
        demo = load_demonstration(demo_file)
    else:
        print(f"{name}: teaching (simulated kinesthetic demonstration, seed {teach_seed}) ...",
              file=sys.stderr)
        demo = teach(name, seed=teach_seed)
    segments, how = choose_segments(demo, num_segments(task))
    print(f"{name}: {demo.num_samples} samples, {demo.duration:.2f} s; segments from {how}",
          file=sys.stderr)
    return TrainedShowcase(spec, task, train_task(demo, task, segments), demo, segments, how)


def execute_showcase(trained: TrainedShowcase, options, station_config=None):
    """Executes a trained showcase (:func:`mpic_drake.execution.run.run_trained`).

    Args:
        trained: the :class:`TrainedShowcase`.
        options: :class:`mpic_drake.execution.closed_loop.RunOptions`.
        station_config: the station to run on (default: the nominal one with the showcase's
            tool).

    Returns:
        (report, log, closed loop).
    """
    from mpic_drake.execution.run import run_trained
    from mpic_drake.station.build import StationConfig

    spec = trained.spec
    config = StationConfig(tool=spec.tool) if station_config is None else station_config
    return run_trained(trained.task, trained.dmps, config, options, run_name=spec.name,
                       insertion_target_m=spec.insertion_target(),
                       demo_trace=trained.demo_trace())


def run_showcase(name: str, options, demo_file: Path | None = None, teach_seed: int = 0,
                 station_config=None):
    """Teaches (or loads), trains and executes one showcase.

    Args:
        name: a key of :data:`SHOWCASES`.
        options: :class:`mpic_drake.execution.closed_loop.RunOptions`.
        demo_file: a recorded demonstration to use instead of teaching one.
        teach_seed: seed of the simulated worker.
        station_config: the station to execute on (default: the nominal one with the
            showcase's tool); teaching always uses the nominal one.

    Returns:
        (report, log, closed loop) of :func:`mpic_drake.execution.run.run_trained`.

    Raises:
        ValueError: an unknown name, a demonstration that does not fit the task.
    """
    from mpic_drake.execution.run import check_output_paths

    showcase(name)
    check_output_paths(options)  # before teaching and training: a bad path fails at once
    trained = teach_and_train(name, demo_file, teach_seed)
    return execute_showcase(trained, options, station_config)
