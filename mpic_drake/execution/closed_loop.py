"""Executing a trained task in closed loop: the full Diagram of docs/architecture.md §2, a run report and plots.

The execution Diagram wires every system of the product::

    DmpReference --path_reference--> MpicPfController --desired_state--> station (PD + plant)
    TaskSequencer --mp_window------>        ^   |                           |
         ^   ^                              |   +--progress--> TaskSequencer |
         |   +-- wrench_estimate, tcp_pose -+---- robot_state, wrench -------+

``run_trained`` builds it for a :class:`~mpic_drake.task.schema.Task` and its
:class:`~mpic_drake.dmp.dmp.TaskDmps`, simulates until the task succeeds or fails (or a time limit),
and returns the report of issue 7 (the keys external checks read). ``run_main`` is
``mpic-drake run TASK.yaml``.

Goal offsets (the workpiece moved, paper §III-B) move the task board in the station and enter
the DmpReference as a :class:`~mpic_drake.messages.GoalOffset` from the first demonstrated MP
on: every demonstrated MP is translated with the workpiece, and the generated first MP
(``to_next_start``) is planned from the robot's configuration to the (moved) start of the next
MP's reference, so the spatial adaptation happens in that free-space joint motion. The goal
scaling of eq. (5) is not applied to a demonstrated MP: a dimension that the demonstration hardly
moves along (the approach's sideways y: ``y_g - y_0`` = 0.1 mm of hand tremor) would scale its
forcing term by ``0.1 m / 0.1 mm`` = 1000 for a 10 cm shift, and the approach reference then
swung +-250 mm sideways.
"""

from __future__ import annotations

import copy
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource

from mpic_drake.dmp import Dmp, MpDmps, PoseDmp, QuaternionDmp, TaskDmps
from mpic_drake.dmp.reference import DmpReference
from mpic_drake.execution.run_log import RunLog, RunLogger, percentile_summary
from mpic_drake.files import atomic_write
from mpic_drake.messages import (
    PORT_DESIRED_STATE,
    PORT_ELBOW_POSITION,
    PORT_GOAL,
    PORT_MP_WINDOW,
    PORT_PATH_REFERENCE,
    PORT_PROGRESS,
    PORT_ROBOT_STATE,
    PORT_SOLVER_STATS,
    PORT_TASK_STATUS,
    PORT_TCP_POSE,
    PORT_WRENCH_ESTIMATE,
    GoalOffset,
    MpWindow,
    PathReference,
    TaskState,
)
from mpic_drake.mpc.controller import MpicPfController
from mpic_drake.robot.ik import elbow_down_ik, solve_tcp_ik, straight_tcp_joint_path
from mpic_drake.sequencer.system import TaskSequencer
from mpic_drake.so3 import matrix_to_quat, quat_to_matrix
from mpic_drake.station.build import Station, make_station
from mpic_drake.station.config import StationConfig
from mpic_drake.task.load import load_task
from mpic_drake.task.schema import CartesianBox, Task
from mpic_drake.task.to_spec import to_mp_specs, to_window

SOLVERS = ("rti", "drake-osqp", "snopt", "ipopt")
_GENERATED_GRID = 200  # samples of a generated path fitted by a DMP
# With an elbow bound, the generated first MP ends with the elbow this far below it (m).
ELBOW_IK_MARGIN = 0.012


@dataclass
class RunOptions:
    """How to execute a task.

    Attributes:
        solver: MPC backend (``rti`` real time, ``drake-osqp``, ``snopt``, ``ipopt``).
        goal_offset: (3,) the workpiece moved by this much in world (m); no new demonstration.
        elbow_z_max: an upper bound on the elbow's z added to the MPs (paper §III-B; see
            :func:`with_elbow_bound`), or None.
        meshcat: draw the run live in Meshcat.
        html: write a self-contained Meshcat recording here.
        plots_dir: write the run's plots (PNG) here.
        report: write the run report (JSON) here.
        seed: random seed (sensor noise).
        max_sim_time: stop the simulation after this long (s); None: from the nominal speeds.
        settle_time: simulated time after the task finished (s).
        progress_bar: print a progress bar on stderr.
        title: name of the run in plots and the report.
    """

    solver: str = "rti"
    goal_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    elbow_z_max: float | None = None
    meshcat: bool = False
    html: Path | None = None
    plots_dir: Path | None = None
    report: Path | None = None
    seed: int = 0
    max_sim_time: float | None = None
    settle_time: float = 0.3
    progress_bar: bool = True
    title: str = "task"


@dataclass
class ClosedLoop:
    """The built execution Diagram and handles to its systems."""

    diagram: object
    station: Station
    reference: DmpReference
    sequencer: TaskSequencer
    controller: MpicPfController
    logger: RunLogger
    task: Task
    dmps: TaskDmps
    goal: GoalOffset | None
    q0: np.ndarray
    meshcat: object = None


# ---------------------------------------------------------------------------------------------
# Task preparation
# ---------------------------------------------------------------------------------------------


def with_elbow_bound(task: Task, z_max: float) -> Task:
    """A copy of ``task`` whose MPs bound the elbow's z from above (paper §III-B).

    Every MP but the generated moves to the next MP's start (``to_next_start``): such a move
    starts wherever the robot stands, possibly above the bound, and is planned to end with the
    elbow under it (:func:`complete_generated_mps`); bounded from its start, its reference would
    violate the bound at ``s = 0`` and the progress would never start (measured with 0.55 m:
    the first MP timed out at s = 0).
    """
    task = copy.deepcopy(task)
    inf = float("inf")
    for mp in task.mps():
        if mp.objective.segment is None and mp.objective.generated == "to_next_start":
            continue
        mp.constraints.boxes.append(
            CartesianBox(frame="elbow", lower=[-inf, -inf, -inf], upper=[inf, inf, float(z_max)]))
    return task


def first_demonstrated_mp(task: Task) -> int:
    """Index of the first MP whose reference comes from a demonstration segment."""
    for i, mp in enumerate(task.mps()):
        if mp.objective.segment is not None:
            return i
    raise ValueError(f"task '{task.name}': no MP has a demonstration segment")


def goal_offset_for(task: Task, offset) -> GoalOffset | None:
    """The DmpReference goal for a moved workpiece (see the module docstring), None if 0.

    Args:
        task: the task (its first demonstrated MP is the first one translated).
        offset: (3,) the workpiece's shift in world (m).

    Returns:
        The GoalOffset translating every demonstrated MP, or None for a zero offset.

    Raises:
        ValueError: the offset is not 3 finite numbers.
    """
    offset = np.asarray(offset, dtype=float).reshape(-1)
    if offset.shape != (3,) or not np.all(np.isfinite(offset)):
        raise ValueError(f"goal offset must be 3 finite numbers (m), got {offset.tolist()}")
    if not np.any(offset):
        return None
    return GoalOffset(translation=tuple(offset.tolist()), from_mp=first_demonstrated_mp(task))


def _min_jerk(n: int) -> np.ndarray:
    tau = np.linspace(0.0, 1.0, n)
    return 10 * tau**3 - 15 * tau**4 + 6 * tau**5






def joint_waypoint_dmps(path: np.ndarray, name: str) -> MpDmps:
    """A joint-space DMP through ``path`` (K, 7) (evenly spaced along it), timed minimum-jerk."""
    from scipy.interpolate import CubicSpline

    spline = CubicSpline(np.linspace(0.0, 1.0, len(path)), path, axis=0)
    s = np.linspace(0.0, 1.0, _GENERATED_GRID)
    return MpDmps(joint=Dmp.fit(s, spline(_min_jerk(_GENERATED_GRID))), name=name)


def lift_path_dmps(p_start, quat, lift_m: float, name: str) -> MpDmps:
    """A pose DMP straight up (world +z) by ``lift_m`` from ``p_start``, orientation held."""
    s = np.linspace(0.0, 1.0, _GENERATED_GRID)
    p = np.asarray(p_start, float) + _min_jerk(_GENERATED_GRID)[:, None] * [0.0, 0.0, lift_m]
    quats = np.tile(np.asarray(quat, float), (_GENERATED_GRID, 1))
    return MpDmps(pose=PoseDmp(Dmp.fit(s, p), QuaternionDmp.fit(s, quats)), name=name)


def complete_generated_mps(task: Task, dmps: TaskDmps, station: Station, q0,
                           goal: GoalOffset | None) -> TaskDmps:
    """Plans the task's generated MPs (``segment: null``) for this robot and goal.

    ``to_next_start`` goes in joint space from the configuration where the MP begins to the
    inverse kinematics of the next MP's reference start; ``lift`` goes straight up from where the
    previous MP's reference ends. Generated MPs are planned in order, so a chain of them works.

    Args:
        task: the task.
        dmps: its DMPs; entries of generated MPs are replaced (whatever they hold).
        station: the station (kinematics for the inverse kinematics).
        q0: (7,) the robot's configuration at the start of the task.
        goal: the goal offset the DmpReference will receive.

    Returns:
        The completed TaskDmps.
    """
    mps = task.mps()
    kin = station.kinematics()
    entries = list(dmps.mps)
    q_entry = np.asarray(q0, float)
    placeholder = MpDmps.holding(q_entry, "placeholder")
    for i, mp in enumerate(mps):
        if mp.objective.segment is not None:
            continue
        # Evaluate the neighbours through the very reference the controller will see.
        trial = [e if mps[k].objective.segment is not None or k < i else placeholder
                 for k, e in enumerate(entries)]
        ref = DmpReference(TaskDmps(dmps.boundaries, trial)).reference_for(goal)
        b = dmps.boundaries
        if mp.objective.generated == "to_next_start":
            if i + 1 >= len(mps):
                raise ValueError(f"MP '{mp.name}': to_next_start needs a next MP")
            nxt = ref.evaluate(np.array([b[i + 1]]))
            if not nxt.has_pose[0]:
                raise ValueError(f"MP '{mp.name}': the next MP has no pose to move to")
            R = quat_to_matrix(nxt.quat[0])
            q_goal = solve_tcp_ik(kin, nxt.p[0], R, q_seed=q_entry)
            z_max = elbow_z_upper(mps[i + 1])
            if z_max is not None:
                q_goal = elbow_down_ik(kin, nxt.p[0], R, q_goal, z_max - ELBOW_IK_MARGIN)
            entries[i] = joint_waypoint_dmps(straight_tcp_joint_path(kin, q_entry, q_goal),
                                             mp.name)
            q_entry = q_goal
        elif mp.objective.generated == "lift":
            prev = ref.evaluate(np.array([b[i] - 1e-9]))
            if i == 0 or not prev.has_pose[0]:
                X = kin.tcp_pose(q_entry)[0]
                p0, quat0 = X[:3, 3], matrix_to_quat(X[:3, :3])
            else:
                p0, quat0 = prev.p[0], prev.quat[0]
            entries[i] = lift_path_dmps(p0, quat0, mp.objective.lift_m, mp.name)
        else:
            raise ValueError(f"MP '{mp.name}': unknown generated path "
                             f"'{mp.objective.generated}'")
    return TaskDmps(dmps.boundaries, entries)


def elbow_z_upper(mp) -> float | None:
    """The tightest upper bound on the elbow's z among the MP's Cartesian boxes, or None."""
    bounds = [float(b.upper[2]) for b in mp.constraints.boxes
              if b.frame == "elbow" and np.isfinite(b.upper[2])]
    return min(bounds) if bounds else None








# ---------------------------------------------------------------------------------------------
# The execution Diagram
# ---------------------------------------------------------------------------------------------


def build_closed_loop(task: Task, dmps: TaskDmps, scenario: StationConfig,
                      options: RunOptions | None = None, meshcat=None) -> ClosedLoop:
    """Builds the execution Diagram (docs/architecture.md §2) for a trained task.

    Args:
        task: the task (its MP spans must match ``dmps.boundaries``).
        dmps: the DMPs of every MP (generated MPs are planned here).
        scenario: the station; its board is moved by ``options.goal_offset``.
        options: run options (solver, goal offset, elbow bound).
        meshcat: a Meshcat to draw into (None: none unless the scenario asks).

    Returns:
        The ClosedLoop with the built diagram.
    """
    options = options or RunOptions()
    if options.solver not in SOLVERS:
        raise ValueError(f"unknown solver '{options.solver}', valid: {', '.join(SOLVERS)}")
    if not np.allclose(task.boundaries(), dmps.boundaries, atol=1e-9):
        raise ValueError(f"task '{task.name}': MP spans {task.boundaries().tolist()} differ from "
                         f"the DMPs' boundaries {dmps.boundaries.tolist()}")
    if options.elbow_z_max is not None:
        task = with_elbow_bound(task, options.elbow_z_max)
    scenario = copy.deepcopy(scenario)
    offset = np.asarray(options.goal_offset, dtype=float)
    scenario.board_pose.translation = (np.asarray(scenario.board_pose.translation)
                                       + offset).tolist()
    scenario.random_seed = int(options.seed)
    station = make_station(scenario, meshcat=meshcat)
    q0 = np.asarray(scenario.q0, dtype=float)
    goal = goal_offset_for(task, offset)
    dmps = complete_generated_mps(task, dmps, station, q0, goal)

    builder = DiagramBuilder()
    st = builder.AddNamedSystem("station", station.diagram)
    reference = builder.AddNamedSystem("dmp_reference", DmpReference(dmps))
    sequencer = builder.AddNamedSystem("task_sequencer", TaskSequencer(task))
    controller = builder.AddNamedSystem(
        "mpic_pf", MpicPfController(station.kinematics(), backend=options.solver, q_d0=q0))
    logger = builder.AddNamedSystem("run_logger", RunLogger(period=controller.period))
    goal_source = builder.AddNamedSystem("goal", ConstantValueSource(AbstractValue.Make(goal)))

    c = builder.Connect
    c(goal_source.get_output_port(), reference.GetInputPort(PORT_GOAL))
    c(reference.GetOutputPort(PORT_PATH_REFERENCE), controller.GetInputPort(PORT_PATH_REFERENCE))
    c(reference.GetOutputPort(PORT_PATH_REFERENCE), sequencer.GetInputPort(PORT_PATH_REFERENCE))
    c(sequencer.GetOutputPort(PORT_MP_WINDOW), controller.GetInputPort(PORT_MP_WINDOW))
    c(st.GetOutputPort(PORT_ROBOT_STATE), controller.GetInputPort(PORT_ROBOT_STATE))
    c(st.GetOutputPort(PORT_WRENCH_ESTIMATE), controller.GetInputPort(PORT_WRENCH_ESTIMATE))
    c(controller.GetOutputPort(PORT_DESIRED_STATE), st.GetInputPort(PORT_DESIRED_STATE))
    c(controller.GetOutputPort(PORT_PROGRESS), sequencer.GetInputPort(PORT_PROGRESS))
    c(st.GetOutputPort(PORT_WRENCH_ESTIMATE), sequencer.GetInputPort(PORT_WRENCH_ESTIMATE))
    c(st.GetOutputPort(PORT_TCP_POSE), sequencer.GetInputPort(PORT_TCP_POSE))
    for name in (PORT_ROBOT_STATE, PORT_TCP_POSE, PORT_ELBOW_POSITION, PORT_WRENCH_ESTIMATE,
                 "insertion_depth"):
        c(st.GetOutputPort(name), logger.GetInputPort(name))
    c(controller.GetOutputPort(PORT_PROGRESS), logger.GetInputPort(PORT_PROGRESS))
    c(controller.GetOutputPort(PORT_SOLVER_STATS), logger.GetInputPort(PORT_SOLVER_STATS))
    c(sequencer.GetOutputPort(PORT_TASK_STATUS), logger.GetInputPort(PORT_TASK_STATUS))
    diagram = builder.Build()
    diagram.set_name("mpic_drake_execution")
    return ClosedLoop(diagram=diagram, station=station, reference=reference,
                      sequencer=sequencer, controller=controller, logger=logger, task=task,
                      dmps=dmps, goal=goal, q0=q0, meshcat=meshcat)


def nominal_duration(task: Task) -> float:
    """Time the task takes at its MPs' nominal path speeds (s)."""
    total = 0.0
    for spec in to_mp_specs(task):
        total += (spec.s_end - spec.s_start) / max(spec.sdot_ref, 1e-3)
    return total


def simulate(loop: ClosedLoop, options: RunOptions) -> tuple[RunLog, dict]:
    """Simulates the closed loop until the task ends (plus ``settle_time``) or the time limit.

    Returns:
        (the run log, timing figures: ``sim_time_s``, ``wall_time_s``, ``realtime_factor``).
    """
    simulator = Simulator(loop.diagram)
    context = simulator.get_mutable_context()
    loop.station.set_initial_state(context, loop.q0)
    status_port = loop.sequencer.GetOutputPort(PORT_TASK_STATUS)
    seq_context = loop.sequencer.GetMyContextFromRoot(context)
    progress_port = loop.controller.GetOutputPort(PORT_PROGRESS)
    controller_context = loop.controller.GetMyContextFromRoot(context)
    t_max = options.max_sim_time or (2.0 * nominal_duration(loop.task) + 5.0)
    if loop.meshcat is not None:
        loop.meshcat.StartRecording()
    simulator.Initialize()
    chunk = 0.1
    bar = _ProgressBar() if options.progress_bar else None
    t_end_task = None
    wall0 = time.perf_counter()
    t = 0.0
    while t < t_max:
        t = min(t + chunk, t_max)
        simulator.AdvanceTo(t)
        status = status_port.Eval(seq_context)
        if bar is not None:
            bar.update(progress_port.Eval(controller_context)[0], t, status)
        if status.state != TaskState.RUNNING and t_end_task is None:
            t_end_task = t
        if t_end_task is not None and t >= t_end_task + options.settle_time:
            break
    wall = time.perf_counter() - wall0
    if bar is not None:
        bar.close()
    if loop.meshcat is not None:
        loop.meshcat.StopRecording()
        loop.meshcat.PublishRecording()
    sim_time = context.get_time()
    return loop.logger.log(), {"sim_time_s": sim_time, "wall_time_s": wall,
                               "realtime_factor": sim_time / wall if wall > 0 else float("inf")}


class _ProgressBar:
    """A one-line progress bar on a terminal; on a pipe or a log file, a line per 10 % of s."""

    WIDTH = 30

    def __init__(self, stream=None):
        self._stream = stream or sys.stderr
        self._tty = self._stream.isatty()
        self._last_decile = None

    def update(self, s: float, t: float, status) -> None:
        s = min(max(float(s), 0.0), 1.0)
        n = int(round(self.WIDTH * s))
        line = (f"[{'#' * n}{'.' * (self.WIDTH - n)}] s={s:5.3f} t={t:5.1f}s "
                f"MP {status.active_mp} {status.active_mp_name:<18.18} {status.state.value:<9}")
        if self._tty:
            print("\r" + line, end="", file=self._stream, flush=True)
        elif int(10 * s) != self._last_decile:
            self._last_decile = int(10 * s)
            print(line, file=self._stream, flush=True)

    def close(self) -> None:
        if self._tty:
            print(file=self._stream)


# ---------------------------------------------------------------------------------------------
# Report
# ---------------------------------------------------------------------------------------------


def mp_tracking(log: RunLog, reference: PathReference, window: MpWindow,
                demo_trace=None) -> list[dict]:
    """Per-MP tracking figures of a run.

    Position RMSE over the MP's motion-controlled translational axes (a pose weight and no force
    control), force RMSE over its force-controlled axes, both on the samples where the MP itself
    ran (reaction motions and the hold after the end excluded). For force-controlled MPs also
    the peaks the RMSE is judged against (issue 7: RMSE <= 10 % of the demonstrated peak): the
    largest force norm over the force axes in the demonstration's samples of the MP
    (``demo_peak_force_N``, None without a demonstration) and in its DMP reference
    (``reference_peak_force_N``).
    """
    s = log.progress[:, 0]
    ref = reference.evaluate(s)
    idx = window.index(s)
    nominal = log.nominal()
    out = []
    final_mp = int(log.active_mp[-1]) if len(log.active_mp) else 0
    final_state = log.task_state[-1] if log.task_state else "running"
    for i, mp in enumerate(window.mps):
        sel = (idx == i) & nominal
        item = {"name": mp.name, "s_range": [float(mp.s_start), float(mp.s_end)],
                "pos_rmse_m": None, "force_rmse_N": None,
                "succeeded": bool(final_mp > i or (final_mp == i and final_state == "succeeded"))}
        if np.any(sel & ref.has_pose):
            m = sel & ref.has_pose
            motion_axes = ~mp.force_axes[:3] & (mp.Q_p[:3] > 0)
            if np.any(motion_axes):
                e = log.tcp_pose[m][:, :3][:, motion_axes] - ref.p[m][:, motion_axes]
                item["pos_rmse_m"] = float(np.sqrt(np.mean(np.sum(e**2, axis=1))))
        if np.any(mp.force_axes) and np.any(sel & ref.has_wrench):
            m = sel & ref.has_wrench
            e = log.wrench[m][:, mp.force_axes] - ref.wrench[m][:, mp.force_axes]
            item["force_rmse_N"] = float(np.sqrt(np.mean(np.sum(e**2, axis=1))))
            item["reference_peak_force_N"] = _peak_in_span(
                reference.evaluate(np.linspace(mp.s_start, mp.s_end, 501)[:-1]).wrench,
                mp.force_axes)
            if demo_trace is not None:
                d = (demo_trace.s >= mp.s_start) & (demo_trace.s < mp.s_end)
                if np.any(d):
                    item["demo_peak_force_N"] = _peak_in_span(demo_trace.wrench[d],
                                                              mp.force_axes)
        out.append(item)
    return out


def _peak_in_span(wrench: np.ndarray, axes: np.ndarray) -> float:
    return float(np.max(np.linalg.norm(wrench[:, axes], axis=1)))


def force_bound_excess(log: RunLog, window: MpWindow) -> float:
    """Largest excess (N) of a measured contact force over the force bound ``F_max`` of the MP
    running at that moment (per world axis); <= 0 when every bound held.

    Every sample while the task runs counts, its reaction motions included: a reaction keeps
    the bounds of the MP it reacts for (the sequencer's reaction MPs), and a press-through
    spiral is where a connector's release is most likely to hit its stop.
    """
    running = np.array([st == "running" for st in log.task_state], dtype=bool)
    if not np.any(running):
        return 0.0
    bound = window.stacked("F_max", log.active_mp[running])[:, :3]
    return float(np.max(np.abs(log.wrench[running, :3]) - bound))


def elbow_z_max(log: RunLog, window: MpWindow) -> float | None:
    """The elbow's highest z while MPs that bound it ran (the task's own MPs; None if none ran).

    The generated move to the demonstration's start carries no bound (:func:`with_elbow_bound`),
    so its samples, which start wherever the robot stood, are not counted.
    """
    nominal = log.nominal()
    if not np.any(nominal):
        return None
    idx = window.index(log.progress[nominal, 0])
    bounded = np.isfinite(window.stacked("elbow_upper", idx)[:, 2])
    return float(np.max(log.elbow[nominal, 2][bounded])) if np.any(bounded) else None


def make_report(loop: ClosedLoop, log: RunLog, timing: dict, options: RunOptions,
                scenario_name: str, insertion_target_m: float | None = None,
                demo_trace=None) -> dict:
    """The run report (issue 7's keys; external checks read them)."""
    window = to_window(loop.task)
    reference = loop.reference.reference_for(loop.goal)
    solved = log.solve_ms[log.solve_ms > 0]
    # Failed solves as the controller counts them (a hold ordered by the sequencer is none).
    failures = int(log.total_failures[-1]) if len(log.total_failures) else 0
    task_ok = bool(log.task_state) and log.task_state[-1] == TaskState.SUCCEEDED.value
    depth = float(log.insertion_depth[-1]) if len(log.insertion_depth) else 0.0
    force_norm = np.linalg.norm(log.wrench[:, :3], axis=1) if len(log.t) else np.zeros(1)
    excess = force_bound_excess(log, window)
    run_elbow_max = float(np.max(log.elbow[:, 2])) if len(log.t) else None
    success = (task_ok and excess <= 0.0
               and (insertion_target_m is None or depth >= insertion_target_m))
    return {
        "scenario": scenario_name,
        "success": bool(success),
        "task_state": log.task_state[-1] if log.task_state else "running",
        "task_reason": log.task_reason[-1] if log.task_reason else "",
        "sim_time_s": float(timing["sim_time_s"]),
        "wall_time_s": float(timing["wall_time_s"]),
        "realtime_factor": float(timing["realtime_factor"]),
        "goal_offset_m": [float(x) for x in options.goal_offset],
        "mpc": {"solver": options.solver, "steps": int(len(solved)),
                "solve_ms": percentile_summary(solved), "failures": failures},
        "mps": mp_tracking(log, reference, window, demo_trace),
        "max_contact_force_N": float(np.max(force_norm)),
        "force_bound_excess_N": float(excess),
        "insertion_depth_m": depth,
        "insertion_target_m": insertion_target_m,
        "elbow_z_max_m": elbow_z_max(log, window) if options.elbow_z_max is not None
        else run_elbow_max,
        "elbow_z_max_run_m": run_elbow_max,
        "elbow_z_limit_m": None if options.elbow_z_max is None else float(options.elbow_z_max),
    }


def write_outputs(loop: ClosedLoop, log: RunLog, report: dict, options: RunOptions,
                  demo_trace=None) -> None:
    """Writes the report JSON, the plots and the HTML recording that ``options`` asks for."""
    if options.report is not None:
        text = json.dumps(report, indent=2).encode()
        atomic_write(options.report, lambda f: f.write(text))
    if options.plots_dir is not None:
        from mpic_drake.execution.plots import plot_run

        plot_run(log, options.plots_dir, title=options.title,
                 reference=loop.reference.reference_for(loop.goal),
                 window=to_window(loop.task), demo=demo_trace,
                 elbow_z_limit=options.elbow_z_max)
    if options.html is not None and loop.meshcat is not None:
        from mpic_drake.station.visualization import export_html

        export_html(loop.meshcat, options.html)


def run_trained(task: Task, dmps: TaskDmps, scenario: StationConfig, options: RunOptions,
                scenario_name: str = "", insertion_target_m: float | None = None,
                demo_trace=None) -> tuple[dict, RunLog, ClosedLoop]:
    """Builds, simulates and reports one execution of a trained task.

    Returns:
        (report, log, closed loop).
    """
    meshcat = None
    if options.meshcat or options.html is not None:
        from mpic_drake.station.visualization import frame_workcell, start_meshcat

        meshcat = start_meshcat()
        frame_workcell(meshcat)
        if options.meshcat:
            print(f"Meshcat: {meshcat.web_url()}", file=sys.stderr)
    loop = build_closed_loop(task, dmps, scenario, options, meshcat=meshcat)
    log, timing = simulate(loop, options)
    report = make_report(loop, log, timing, options, scenario_name or task.name,
                         insertion_target_m, demo_trace)
    write_outputs(loop, log, report, options, demo_trace)
    return report, log, loop


def load_trained_task(path) -> tuple[Task, TaskDmps, Path]:
    """Loads a trained task file (spans + the DMPs it names, see ``mpic-drake train``).

    Returns:
        (task, its DMPs, the task file's folder).
    """
    path = Path(path)
    task = load_task(path)
    base = path.parent
    if task.dmp_file is None:
        raise ValueError(f"{path}: dmp_file: the task names no trained DMPs "
                         f"(train it first: mpic-drake train DEMO --task {path} --out DIR)")
    dmp_path = base / task.dmp_file
    if not dmp_path.exists():
        raise ValueError(f"{path}: dmp_file: {dmp_path} does not exist")
    return task, TaskDmps.load(dmp_path), base


def station_config_for_task(task: Task, base: Path, scenario_file: Path | None = None) -> StationConfig:
    """The station to execute a trained task on.

    ``scenario_file`` if given, else ``scenario.yaml`` beside the task, else the default station
    with the tool recorded in the task's demonstration.
    """
    from mpic_drake.station.config import load_station_config
    from mpic_drake.teaching.recording import load as load_demonstration

    if scenario_file is not None:
        return load_station_config(scenario_file)
    if (base / "scenario.yaml").exists():
        return load_station_config(base / "scenario.yaml")
    scenario = load_station_config(None)
    if task.demonstration is not None and (base / task.demonstration).exists():
        tool = load_demonstration(base / task.demonstration).metadata.get("tool")
        if tool:
            scenario.tool = str(tool)
    return scenario






def print_summary(report: dict) -> None:
    m = report["mpc"]
    sm = m["solve_ms"]
    print(f"{report['scenario']}: success={report['success']} ({report['task_state']}"
          f"{': ' + report['task_reason'] if report['task_reason'] else ''})")
    print(f"  simulated {report['sim_time_s']:.2f} s in {report['wall_time_s']:.2f} s "
          f"(real-time factor {report['realtime_factor']:.2f})")
    if sm["median"] is not None:
        print(f"  MPC {m['solver']}: {m['steps']} steps, solve ms median {sm['median']:.2f} "
              f"p95 {sm['p95']:.2f} p99 {sm['p99']:.2f} max {sm['max']:.2f}, "
              f"failures {m['failures']}")
    for mp in report["mps"]:
        pos = "-" if mp["pos_rmse_m"] is None else f"{1e3 * mp['pos_rmse_m']:.2f} mm"
        frc = "-" if mp["force_rmse_N"] is None else f"{mp['force_rmse_N']:.2f} N"
        peaks = [f"{100 * mp['force_rmse_N'] / mp[k]:.1f} % of the {what} peak {mp[k]:.1f} N"
                 for k, what in (("demo_peak_force_N", "demonstrated"),
                                 ("reference_peak_force_N", "DMP"))
                 if mp.get(k)]
        if peaks:
            frc += f" ({', '.join(peaks)})"
        print(f"  MP {mp['name']:<16} s {mp['s_range']}: pos RMSE {pos}, force RMSE {frc}, "
              f"succeeded {mp['succeeded']}")
    if report["force_bound_excess_N"] > 0:
        print(f"  force bound exceeded by {report['force_bound_excess_N']:.1f} N")
    elbow = ("-" if report["elbow_z_max_m"] is None else f"{report['elbow_z_max_m']:.4f} m")
    if report["elbow_z_limit_m"] is not None:
        elbow += (f" under the bound {report['elbow_z_limit_m']} m (whole run, the move to the "
                  f"start included: {report['elbow_z_max_run_m']:.4f} m)")
    print(f"  max contact force {report['max_contact_force_N']:.1f} N, insertion depth "
          f"{1e3 * report['insertion_depth_m']:.1f} mm, elbow z max {elbow}")


