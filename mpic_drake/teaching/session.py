"""A teaching session: the station in teaching mode, the virtual worker, the recorder
(docs/architecture.md §5).

:func:`build_teaching_diagram` wires a station whose low-level controller runs in teaching mode
(``tau = g(q) - D qdot``: gravity compensation and light joint damping, no position control,
like a Panda in hand-guiding mode) with a :class:`~mpic_drake.teaching.teacher.KinestheticTeacher`
pushing its handle and a recorder; :func:`teach` runs a showcase's :class:`TeachingPlan` to the
end and returns the :class:`~mpic_drake.teaching.recording.Demonstration` (its channels:
:func:`run_teaching`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus

from mpic_drake.station import build as station_module
from mpic_drake.teaching.hand_path import HandPath
from mpic_drake.teaching.recorder import (
    DEFAULT_RATE_HZ,
    DemonstrationRecorder,
    ToolContactForce,
    add_recorder,
    bodies_beyond,
)
from mpic_drake.teaching.recording import Demonstration
from mpic_drake.teaching.teacher import KinestheticTeacher
from mpic_drake.teaching.worker_scripts import TeachingPlan, get_plan

#: Time the simulation goes on after the worker's last move (s).
SETTLE_TIME = 0.2


@dataclass
class TeachingSetup:
    """The built teaching diagram and its parts.

    Attributes:
        diagram: the Diagram (station + teacher + contact truth + logs).
        station: the Station inside it.
        teacher: the KinestheticTeacher.
        recorder: the DemonstrationRecorder.
        plan: the showcase's TeachingPlan.
        path: the worker's HandPath (seeded).
        seed: the seed.
    """

    diagram: Any
    station: Any
    teacher: KinestheticTeacher
    recorder: DemonstrationRecorder
    plan: TeachingPlan
    path: HandPath
    seed: int


def teaching_station_config(plan: TeachingPlan, seed: int = 0, visualize: bool = False):
    """The station config of a teaching run: the plan's tool, teaching-mode controller."""
    config = station_module.StationConfig(tool=plan.tool, visualize=visualize, random_seed=seed)
    config.controller.mode = "teaching"
    return config


def handle_grip(station) -> tuple[Any, np.ndarray]:
    """(BodyIndex of the ``handle``, TCP position in the handle's body frame)."""
    plant = station.plant
    handle = plant.GetBodyByName("handle")
    ctx = plant.CreateDefaultContext()
    X_HT = plant.CalcRelativeTransform(ctx, handle.body_frame(), station.models.tcp_frame)
    return handle.index(), np.array(X_HT.translation())


def build_teaching_diagram(plan: TeachingPlan | str, seed: int = 0, meshcat=None,
                           rate_hz: float = DEFAULT_RATE_HZ, station_config=None) -> TeachingSetup:
    """Builds station (teaching mode) + KinestheticTeacher + recorder for a plan.

    Args:
        plan: a TeachingPlan or its name.
        seed: seeds the worker's variations and tremor (and the station's sensor noise).
        meshcat: draw into this Meshcat (None: no visualisation).
        rate_hz: recording rate (>= 100 Hz).
        station_config: a StationConfig to use instead of :func:`teaching_station_config`
            (its controller must be in teaching mode).

    Returns:
        The :class:`TeachingSetup`.
    """
    plan = get_plan(plan) if isinstance(plan, str) else plan
    config = teaching_station_config(plan, seed) if station_config is None else station_config
    if config.controller.mode != "teaching":
        raise ValueError("a teaching run needs the station's controller in 'teaching' mode, got "
                         f"{config.controller.mode!r}")
    builder = DiagramBuilder()
    station = station_module.make_station(config, meshcat=meshcat)
    builder.AddNamedSystem("station", station.diagram)
    kin = station.kinematics()
    X_WT0 = RigidTransform(kin.tcp_pose(np.asarray(config.q0))[0])
    X_WE = station.feature_pose(plan.feature)
    path = HandPath(X_WT0, plan.segments(X_WT0, X_WE), seed=seed, tremor=plan.tremor)
    handle, p_HT = handle_grip(station)
    teacher = builder.AddSystem(KinestheticTeacher(path, station.X_FT, handle, p_HT,
                                                   impedance=plan.impedance))
    builder.Connect(station.port("robot_state"), teacher.GetInputPort("robot_state"))
    builder.Connect(teacher.GetOutputPort("applied_spatial_force"),
                    station.port("applied_spatial_force"))
    truth = builder.AddSystem(ToolContactForce(station.plant, bodies_beyond(station.plant)))
    builder.Connect(station.port("contact_results"), truth.GetInputPort("contact_results"))
    recorder = add_recorder(
        builder, station.port("robot_state"), station.port("tcp_pose"),
        station.port("ft_wrench"), rate_hz=rate_hz,
        channels={"hand_wrench": teacher.GetOutputPort("hand_wrench"),
                  "contact_force": truth.GetOutputPort("contact_force"),
                  "insertion_depth": station.port("insertion_depth"),
                  "target_pose": teacher.GetOutputPort("target_pose"),
                  "segment": teacher.GetOutputPort("segment")})
    builder.ExportInput(station.port("desired_state"), "desired_state")
    diagram = builder.Build()
    diagram.set_name("teaching")
    return TeachingSetup(diagram, station, teacher, recorder, plan, path, int(seed))


def demo_segment_spans(setup: TeachingSetup, demo: Demonstration) -> list[dict]:
    """The demonstration segments (the MPs' pieces) from the worker's recorded move index.

    Returns:
        ``[{"name", "t_start", "t_end"}, ...]`` in demonstration time from its first sample, one
        per name of ``plan.demo_segments``; consecutive segments share their boundary.
    """
    moves = np.asarray(demo.channels["segment"]).astype(int)
    n_moves = len(setup.path.segments)
    moves = np.where(moves < 0, n_moves - 1, moves)
    labels = np.array([setup.path.segments[k].demo_segment for k in moves])
    t = demo.t - demo.t[0]
    out = []
    for i, name in enumerate(setup.plan.demo_segments):
        idx = np.flatnonzero(labels == i)
        if len(idx) == 0:
            raise RuntimeError(f"teaching run: demonstration segment '{name}' was never reached")
        out.append({"name": name, "t_start": float(t[idx[0]]), "t_end": float(t[idx[-1]])})
    for a, b in zip(out, out[1:], strict=False):
        a["t_end"] = b["t_start"]
    out[-1]["t_end"] = float(t[-1])
    return out


def run_teaching(setup: TeachingSetup, realtime_rate: float = 0.0,
                 max_time: float | None = None) -> Demonstration:
    """Simulates a built teaching diagram until the worker is done and returns the recording.

    Args:
        setup: from :func:`build_teaching_diagram`.
        realtime_rate: Simulator target realtime rate (0: as fast as possible; 1 to watch).
        max_time: stop here at the latest (default: the path's longest possible duration).

    Returns:
        The :class:`Demonstration` with metadata and, besides its fields, the channels of the
        simulation truth (for tests and plots): ``hand_wrench`` (6, the worker's wrench at the
        TCP), ``contact_force`` (4, the contact force the tool exerts on the board and the
        number of contacts, from the plant's contact results), ``insertion_depth`` (1),
        ``target_pose`` (7, the worker's target) and ``segment`` (the worker's move index).
    """
    station = setup.station
    sim = Simulator(setup.diagram)
    root = sim.get_mutable_context()
    q0 = np.asarray(station.config.q0, dtype=float)
    setup.diagram.GetInputPort("desired_state").FixValue(root, np.concatenate([q0, np.zeros(7)]))
    station.set_initial_state(root)
    teacher, done_at = setup.teacher, []
    teacher_ctx = teacher.GetMyContextFromRoot(root)

    def monitor(context):
        if teacher.is_done(teacher_ctx):
            if not done_at:
                done_at.append(context.get_time())
            elif context.get_time() >= done_at[0] + SETTLE_TIME:
                return EventStatus.ReachedTermination(teacher, "the worker is done")
        return EventStatus.DidNothing()

    sim.set_monitor(monitor)
    sim.set_target_realtime_rate(realtime_rate)
    sim.Initialize()
    end = setup.path.max_duration + SETTLE_TIME if max_time is None else max_time
    sim.AdvanceTo(end)
    plan = setup.plan
    meta = {
        "robot": "franka_panda (mpic_drake model)",
        "tool": plan.tool,
        "scenario": plan.name,  # the showcase (the file format's key)
        "seed": setup.seed,
        "source": "mpic_drake simulated kinesthetic teaching",
        "feature": plan.feature,
        "feature_pose": _pose7(station.feature_pose(plan.feature)),
        "X_FT": np.asarray(station.X_FT).tolist(),
        "moves": [{"name": s.name, "contact": s.contact, "demo_segment": s.demo_segment}
                  for s in setup.path.segments],
        "guard_timeouts": list(teacher.path_state(teacher_ctx).guard_timeouts),
        "retried": list(teacher.path_state(teacher_ctx).retried),
        "completed": bool(teacher.is_done(teacher_ctx)),
    }
    demo = setup.recorder.demonstration(root, meta)
    meta["segments"] = demo_segment_spans(setup, demo)
    return Demonstration(demo.t, demo.q, demo.v, demo.tcp_pose, demo.wrench, meta,
                         demo.channels)


def _pose7(X: RigidTransform) -> list[float]:
    return np.concatenate([X.translation(), X.rotation().ToQuaternion().wxyz()]).tolist()


def teach(plan: TeachingPlan | str, seed: int = 0, meshcat=None,
          rate_hz: float = DEFAULT_RATE_HZ, realtime_rate: float = 0.0) -> Demonstration:
    """Records one simulated kinesthetic demonstration for a showcase.

    Args:
        plan: ``"peg-in-hole"``, ``"snap-ethernet"``, ``"snap-audio"`` or a TeachingPlan.
        seed: seeds the worker's variations and tremor.
        meshcat: show it live in this Meshcat (None: headless).
        rate_hz: recording rate (>= 100 Hz).
        realtime_rate: 0 as fast as possible, 1 to watch in real time.

    Returns:
        The :class:`Demonstration`.
    """
    setup = build_teaching_diagram(plan, seed=seed, meshcat=meshcat, rate_hz=rate_hz)
    return run_teaching(setup, realtime_rate=realtime_rate)
