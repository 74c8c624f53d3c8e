"""The paper's three scenarios as showcases (paper §III): teach -> segment -> train -> execute.

:func:`run_showcase` records a simulated kinesthetic demonstration (or loads a recorded one),
cuts it into the segments its task file names, trains every MP's DMPs on its segment and
executes the task with the full Diagram (PD + estimator + sequencer + DmpReference + MPIC-PF +
plant); ``mpic-drake demo peg-in-hole | snap-ethernet | snap-audio`` is its command line.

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


def run_showcase(name: str, options, demo_file: Path | None = None, teach_seed: int = 0):
    """Teaches (or loads), trains and executes one showcase.

    Args:
        name: a key of :data:`SHOWCASES`.
        options: :class:`mpic_drake.execution.closed_loop.RunOptions`.
        demo_file: a recorded demonstration to use instead of teaching one.
        teach_seed: seed of the simulated worker.

    Returns:
        (report, log, closed loop) of :func:`mpic_drake.execution.run.run_trained`.

    Raises:
        ValueError: an unknown name, a demonstration that does not fit the task.
    """
    from mpic_drake.execution.run import check_output_paths, run_trained
    from mpic_drake.station.build import StationConfig
    from mpic_drake.task.load import load_task
    from mpic_drake.task.skills import task_path
    from mpic_drake.teaching.recording import load as load_demonstration
    from mpic_drake.teaching.session import teach
    from mpic_drake.training import choose_segments, num_segments, train_task

    if name not in SHOWCASES:
        raise ValueError(f"unknown showcase '{name}', valid: {', '.join(SHOWCASES)}")
    spec = SHOWCASES[name]
    check_output_paths(options)  # before teaching and training: a bad path fails at once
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
    dmps = train_task(demo, task, segments)
    return run_trained(task, dmps, StationConfig(tool=spec.tool), options, run_name=name,
                       insertion_target_m=spec.insertion_target(),
                       demo_trace=demo_trace(task, segments))

