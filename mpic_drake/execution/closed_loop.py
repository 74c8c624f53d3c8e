"""The execution Diagram of a trained task (docs/architecture.md §2), and its simulation.

The Diagram wires every system of the product::

    DmpReference --path_reference--> MpicPfController --desired_state--> TcpSpeedGuard
    TaskSequencer --mp_window------>        ^   |                              |
         ^   ^                              |   +--progress--> TaskSequencer   v
         |   |                              |                  station (PD + plant)
         |   +-- wrench_estimate, tcp_pose -+---- robot_state, wrench ---------+

(the guard reads the sequencer's ``mp_window`` and the ``robot_state`` too), plus a
ConstantValueSource of the goal offset and the run's recorders (:mod:`run_log`). With
wrench faults (:mod:`~mpic_drake.execution.faults`) a ``wrench_faults`` system sits between the
station's ``wrench_estimate`` and all its consumers (the recorders too).
:func:`build_closed_loop` builds it for a task and its DMPs on a station; :func:`simulate` runs it
until the task has succeeded or failed (plus a settle time) or a time limit.

With ``RunOptions.lcm`` the controller drives a robot over LCM instead
(:mod:`mpic_drake.hardware`, docs/architecture.md §2.1): the Diagram holds the robot's LCM
interface (named ``panda_lcm``, the station's ports) in the station's place, and, on an
in-process ``memq://`` URL, the simulated driver too (nothing outside the process can answer
there). The simulated station is still built, as the model of the cell (its TCP, its board) for
planning and the report. Such a run goes at real-time rate 1; commands carry the wall clock.
Against a robot the report has no true contact force (it judges the force bounds on the
estimate); with the in-process driver it has the driver's simulated one.
"""

from __future__ import annotations

import copy
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, EventStatus, LeafSystem
from pydrake.systems.primitives import ConstantValueSource

from mpic_drake.dmp import TaskDmps
from mpic_drake.dmp.reference import DmpReference
from mpic_drake.execution.faults import (
    Fault,
    FaultySolver,
    WrenchFaults,
    offset_board_pose,
    solver_faults,
    wrench_faults,
)
from mpic_drake.execution.planning import (
    complete_generated_mps,
    goal_offset_for,
    with_elbow_bound,
)
from mpic_drake.execution.run_log import RunLog, RunLogger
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
    PathReference,
    TaskState,
)
from mpic_drake.mpc.backends import BACKENDS
from mpic_drake.mpc.controller import MpicPfController
from mpic_drake.mpc.measurements import STALE_S
from mpic_drake.mpc.speed_guard import PORT_GUARD, TcpSpeedGuard
from mpic_drake.sequencer.relocation import rebased
from mpic_drake.sequencer.system import TaskSequencer
from mpic_drake.station.build import Station, StationConfig, make_station
from mpic_drake.task.schema import Task
from mpic_drake.task.to_spec import to_mp_specs

if TYPE_CHECKING:
    from mpic_drake.hardware.config import PandaLcmConfig


@dataclass
class RunOptions:
    """How to execute a task.

    Attributes:
        solver: MPC backend, one of :data:`mpic_drake.mpc.backends.BACKENDS` (``rti``: real
            time).
        goal_offset: (3,) the workpiece moved by this much in world (m); no new demonstration.
        elbow_z_max: an upper bound on the elbow's z added to the MPs (paper §III-B; see
            :func:`~mpic_drake.execution.planning.with_elbow_bound`), or None.
        meshcat: draw the run live in Meshcat.
        html: write a self-contained Meshcat recording here.
        plots_dir: write the run's plots (PNG) here.
        report: write the run report (JSON) here.
        seed: random seed (sensor noise).
        max_sim_time: stop the simulation after this long (s); None: from the nominal speeds.
        settle_time: simulated time after the task finished (s).
        progress_bar: print a progress bar on stderr.
        title: name of the run in plots and the report.
        faults: faults to inject (:mod:`~mpic_drake.execution.faults`; parsed ``--fault``).
        board_offset: (DX m, DY m, DYAW degrees) the workpiece moved in the simulated world
            only: unlike ``goal_offset``, the controller and the task's goal are not told.
        lcm: drive a robot over LCM at this URL (:mod:`mpic_drake.hardware`) instead of the
            simulated station; ``memq://`` serves the simulated driver in this process.
        lcm_config: the LCM link's settings (channels, timeouts; default
            :class:`~mpic_drake.hardware.config.PandaLcmConfig`), its URL replaced by ``lcm``.
        command_delay_s: an experiment on the direct run: the station's PD receives the
            controller's ``desired_state`` this late (s, a whole number of the plant's 1 ms
            steps; 0: none), as a link to a robot delays its commands.
        measurement_delay_s: an experiment on the direct run: the controller receives the
            station's ``robot_state`` and ``wrench_estimate`` this late (s, whole 1 ms steps;
            0: none), as a link delays a robot's status (docs/architecture.md §2.1).
        delay_compensation_s: the loop delay the controller compensates by predicting its
            initial state over it (``MpicPfController(measurement_delay=...)``); None: the
            run's known one (over LCM ``PandaLcmConfig.loop_delay_s``, else
            ``command_delay_s + measurement_delay_s``: 0 by default).
        wrench_delay_s: the estimator's lag the controller compensates on top, for the wrench
            only (``MpicPfController(wrench_delay=...)``); None: over LCM
            ``PandaLcmConfig.wrench_delay_s`` (by default the modelled estimator's), directly 0.
        speed_guard: put the :class:`~mpic_drake.mpc.speed_guard.TcpSpeedGuard` on the
            command (the running MP's TCP speed and force bounds kept at the PD's rate);
            False: the controller's command goes to the PD as it is (experiments). Never over
            LCM (:func:`uses_speed_guard`).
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
    faults: tuple[Fault, ...] = ()
    board_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    lcm: str | None = None
    lcm_config: PandaLcmConfig | None = None
    command_delay_s: float = 0.0
    measurement_delay_s: float = 0.0
    delay_compensation_s: float | None = None
    wrench_delay_s: float | None = None
    speed_guard: bool = True


def uses_speed_guard(options: RunOptions) -> bool:
    """Whether the run has the speed guard: ``options.speed_guard``, and not over LCM.

    The guard's correction is a change of ``q_d`` that the PD must apply in the same
    millisecond. A position-only link (Franka's position mode, the simulated driver) turns a
    commanded ``q_d`` step into a velocity, the step over the driver's tick: over the
    in-process link the guard's first action at the peg's slide start, a 20 mm step of ``q_d``,
    became 20 m/s of feedforward and a 115 N impact (13.2 N without the guard). On a robot the
    guard belongs in the driver's 1 kHz loop (docs/architecture.md §4.3).
    """
    return bool(options.speed_guard) and options.lcm is None


@dataclass
class ClosedLoop:
    """The built execution Diagram and handles to its systems.

    Attributes:
        diagram: the Diagram (subsystems ``station``, ``dmp_reference``, ``task_sequencer``,
            ``mpic_pf``, ``tcp_speed_guard`` (unless ``RunOptions.speed_guard`` is False),
            ``goal``, the recorders and, with wrench faults, ``wrench_faults``).
        station: the station (plant, PD, estimator) inside it.
        reference, sequencer, controller: the systems of docs/architecture.md §2.
        logger: the run's recorders; ``logger.log(context)`` is the :class:`RunLog`.
        task: the task as run (with the elbow bound, if any).
        dmps: the DMPs as run (generated MPs planned).
        goal: the goal offset fed to the reference (None: as demonstrated).
        q0: (7,) the robot's initial configuration (over LCM: the first status's).
        meshcat: the Meshcat drawn into, or None.
        hardware: over LCM, the robot's interface (:class:`~mpic_drake.hardware.interface.
            PandaLcmInterface`) in the station's place; else None.
        driver: on ``memq://``, the in-process simulated driver; else None.
        guard: the :class:`~mpic_drake.mpc.speed_guard.TcpSpeedGuard` on the command, or None
            (:func:`uses_speed_guard`).
    """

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
    hardware: object = None
    driver: object = None
    guard: object = None

    def tracked_reference(self) -> PathReference:
        """The task's reference as the run tracked it: the DMP reference for the run's goal,
        with the relocations the sequencer made (:mod:`~mpic_drake.sequencer.relocation`) once
        the run has been simulated. A relocation moves only the MPs from the one that goes on
        where the feature was found, so the report and the plots compare every MP with what it
        followed (an MP resumed after a search that relocated it: its part before the search
        too)."""
        base = self.reference.reference_for(self.goal)
        context = self.logger.context
        if context is None:
            return base
        state = self.sequencer.get_state(self.sequencer.GetMyContextFromRoot(context))
        return base if state.relocated is None else rebased(state.relocated, base)


def _check(task: Task, dmps: TaskDmps, options: RunOptions) -> None:
    """Raises ValueError for an unknown solver or MP spans that differ from the DMPs'."""
    if options.solver not in BACKENDS:
        raise ValueError(f"unknown solver '{options.solver}', valid: {', '.join(BACKENDS)}")
    if not np.allclose(task.boundaries(), dmps.boundaries, atol=1e-9):
        raise ValueError(f"task '{task.name}': MP spans {task.boundaries().tolist()} differ from "
                         f"the DMPs' boundaries {dmps.boundaries.tolist()}")


def _moved_station_config(config: StationConfig, options: RunOptions) -> StationConfig:
    """A copy of ``config`` with the board moved by the goal offset (which the task's goal
    follows) and the board offset (which it does not), and the run's seed."""
    config = copy.deepcopy(config)
    offset = np.asarray(options.goal_offset, dtype=float)
    config.board_pose.translation = (np.asarray(config.board_pose.translation)
                                     + offset).tolist()
    if any(options.board_offset):
        config.board_pose = offset_board_pose(config.board_pose, options.board_offset)
    config.random_seed = int(options.seed)
    return config


#: The step (s) of the delays of ``RunOptions.command_delay_s`` / ``measurement_delay_s``: the
#: plant's and the PD's 1 kHz tick.
DELAY_TICK_S = 1e-3


class TickDelay(LeafSystem):
    """A vector signal delayed by a whole number of ticks: the output at tick ``k`` is the
    input sampled at tick ``k - n`` (held in between). The buffer starts full of the input's
    value at initialization, so the delayed signal starts where the signal does (never a
    zero a PD would jump to).

    Args:
        size: the signal's length.
        ticks: the delay in ticks (>= 1).
        tick_s: the tick (s).
    """

    def __init__(self, size: int, ticks: int, tick_s: float = DELAY_TICK_S):
        super().__init__()
        if ticks < 1:
            raise ValueError(f"TickDelay: ticks must be >= 1, got {ticks}")
        self.size, self.ticks = int(size), int(ticks)
        self._u = self.DeclareVectorInputPort("u", size)
        self._buffer = self.DeclareDiscreteState(self.size * self.ticks)  # oldest first
        self.DeclareInitializationDiscreteUpdateEvent(self._fill)
        self.DeclarePeriodicDiscreteUpdateEvent(float(tick_s), 0.0, self._push)
        self.DeclareVectorOutputPort("y", BasicVector(self.size), self._calc,
                                     prerequisites_of_calc={self.xd_ticket()})

    def _fill(self, context, discrete_state):
        u = np.asarray(self._u.Eval(context), dtype=float)
        discrete_state.get_mutable_vector(0).SetFromVector(np.tile(u, self.ticks))

    def _push(self, context, discrete_state):
        old = context.get_discrete_state(0).get_value()
        u = np.asarray(self._u.Eval(context), dtype=float)
        discrete_state.get_mutable_vector(0).SetFromVector(
            np.concatenate([old[self.size:], u]))

    def _calc(self, context, output):
        output.SetFromVector(context.get_discrete_state(0).get_value()[:self.size])


def delay_ticks(delay_s: float, tick_s: float = DELAY_TICK_S) -> int:
    """``delay_s`` in whole ticks; ValueError for a negative delay or one off the tick grid."""
    n = int(round(float(delay_s) / tick_s))
    if delay_s < 0 or abs(n * tick_s - delay_s) > 1e-9:
        raise ValueError(f"a delay must be a whole number of {tick_s * 1e3:g} ms ticks >= 0, "
                         f"got {delay_s} s")
    return n


def _delayed(builder: DiagramBuilder, port, delay_s: float, name: str):
    """``port``'s signal through a :class:`TickDelay` of ``delay_s`` (the port itself for 0)."""
    n = delay_ticks(delay_s)
    if n == 0:
        return port
    delay = builder.AddNamedSystem(name, TickDelay(port.size(), n))
    builder.Connect(port, delay.get_input_port())
    return delay.get_output_port()


def _connect(builder: DiagramBuilder, st, goal_source, reference, sequencer, controller,
             guard, wrench, options: RunOptions | None = None) -> None:
    """The wires of docs/architecture.md §2 between the station and the control systems;
    ``wrench`` is the wrench estimate's source (the station's, or the faults'), ``guard`` the
    :class:`TcpSpeedGuard` on the command (None: none). The options' command and measurement
    delays (experiments) sit on the controller's side of the wires."""
    options = options or RunOptions()
    c = builder.Connect
    c(goal_source.get_output_port(), reference.GetInputPort(PORT_GOAL))
    c(reference.GetOutputPort(PORT_PATH_REFERENCE), controller.GetInputPort(PORT_PATH_REFERENCE))
    c(reference.GetOutputPort(PORT_PATH_REFERENCE), sequencer.GetInputPort(PORT_PATH_REFERENCE))
    c(sequencer.GetOutputPort(PORT_MP_WINDOW), controller.GetInputPort(PORT_MP_WINDOW))
    robot_state = _delayed(builder, st.GetOutputPort(PORT_ROBOT_STATE),
                           options.measurement_delay_s, "robot_state_delay")
    c(robot_state, controller.GetInputPort(PORT_ROBOT_STATE))
    measured_wrench = _delayed(builder, wrench, options.measurement_delay_s, "wrench_delay")
    c(measured_wrench, controller.GetInputPort(PORT_WRENCH_ESTIMATE))
    command = controller.GetOutputPort(PORT_DESIRED_STATE)
    if guard is not None:
        c(robot_state, guard.GetInputPort(PORT_ROBOT_STATE))
        c(sequencer.GetOutputPort(PORT_MP_WINDOW), guard.GetInputPort(PORT_MP_WINDOW))
        c(measured_wrench, guard.GetInputPort(PORT_WRENCH_ESTIMATE))
        c(command, guard.GetInputPort(PORT_DESIRED_STATE))
        command = guard.GetOutputPort(PORT_DESIRED_STATE)
    c(_delayed(builder, command, options.command_delay_s, "command_delay"),
      st.GetInputPort(PORT_DESIRED_STATE))
    c(controller.GetOutputPort(PORT_PROGRESS), sequencer.GetInputPort(PORT_PROGRESS))
    c(wrench, sequencer.GetInputPort(PORT_WRENCH_ESTIMATE))
    c(st.GetOutputPort(PORT_TCP_POSE), sequencer.GetInputPort(PORT_TCP_POSE))


def _add_logger(builder: DiagramBuilder, st, sequencer, controller, wrench,
                truth=None, guard=None) -> RunLogger:
    """The run's recorders, sampling at the MPC's period; the wrench logged is ``wrench``,
    what the controller saw (with the faults, if any); the command logged is the one sent to
    the station, ``guard``'s ``desired_state`` (or the controller's without a guard); the true
    contact wrench is the station's, or ``truth`` (the in-process simulated driver's over
    LCM), or none (a robot)."""
    vectors = {name: st.GetOutputPort(name) for name in (
        PORT_ROBOT_STATE, PORT_TCP_POSE, PORT_ELBOW_POSITION, "insertion_depth",
        "true_contact_wrench") if st.HasOutputPort(name)}
    if truth is not None:
        vectors["true_contact_wrench"] = truth
    vectors[PORT_WRENCH_ESTIMATE] = wrench
    vectors[PORT_PROGRESS] = controller.GetOutputPort(PORT_PROGRESS)
    vectors[PORT_DESIRED_STATE] = (guard or controller).GetOutputPort(PORT_DESIRED_STATE)
    if guard is not None:
        vectors["speed_guard"] = guard.GetOutputPort(PORT_GUARD)
    return RunLogger(builder, controller.period, vectors,
                     solver_stats=controller.GetOutputPort(PORT_SOLVER_STATS),
                     task_status=sequencer.GetOutputPort(PORT_TASK_STATUS))


def _add_faults(builder: DiagramBuilder, st, controller: MpicPfController,
                options: RunOptions):
    """Adds the run's faults: ``wrench_faults`` (a :class:`WrenchFaults` on the station's
    estimate, driven by the controller's progress) and the controller's solver wrapped in a
    :class:`FaultySolver` seeded from the run's seed. Returns the wrench estimate's source."""
    if solver_faults(options.faults):
        controller.solver = FaultySolver(controller.solver, solver_faults(options.faults),
                                         seed=options.seed)
    if not wrench_faults(options.faults):
        return st.GetOutputPort(PORT_WRENCH_ESTIMATE)
    faults = builder.AddNamedSystem("wrench_faults", WrenchFaults(options.faults,
                                                                  controller.period))
    builder.Connect(st.GetOutputPort(PORT_WRENCH_ESTIMATE),
                    faults.GetInputPort(PORT_WRENCH_ESTIMATE))
    builder.Connect(controller.GetOutputPort(PORT_PROGRESS), faults.GetInputPort(PORT_PROGRESS))
    return faults.GetOutputPort(PORT_WRENCH_ESTIMATE)


def estimator_lag_s(config: StationConfig, kind: str | None = None) -> float:
    """The group delay (s) at low frequencies of a station estimator's first-order filter
    ``r+ = r + alpha (x - r)`` on the plant's step ``h`` (station/estimator.py): ``h / alpha``,
    ``alpha = K_O h`` for the momentum observer, ``1 - exp(-2 pi f_c h)`` for the F/T low-pass.

    Args:
        config: the station (its estimator and time step).
        kind: ``ft_sensor`` or ``momentum_observer`` (default the config's).
    """
    est = config.estimator
    h = config.plant_config.time_step
    kind = kind or est.kind
    alpha = (min(est.observer_gain * h, 1.0) if kind == "momentum_observer"
             else 1.0 - np.exp(-2.0 * np.pi * est.cutoff_hz * h))
    return float(h / alpha)


def compensated_delays(options: RunOptions, hardware, config: StationConfig):
    """``(loop delay, wrench delay)`` (s) the run's controller compensates: the options' or,
    where None, the run's known ones (see :class:`RunOptions`)."""
    if hardware is None:
        loop = options.command_delay_s + options.measurement_delay_s
        wrench = 0.0
    else:
        link = hardware.config
        loop = link.loop_delay_s
        wrench = link.wrench_delay_s
        if wrench is None:
            wrench = estimator_lag_s(config, "ft_sensor" if link.ft_channel
                                     else "momentum_observer")
    if options.delay_compensation_s is not None:
        loop = options.delay_compensation_s
    if options.wrench_delay_s is not None:
        wrench = options.wrench_delay_s
    return float(loop), float(wrench)


def build_closed_loop(task: Task, dmps: TaskDmps, station_config: StationConfig,
                      options: RunOptions | None = None, meshcat=None) -> ClosedLoop:
    """Builds the execution Diagram (docs/architecture.md §2) for a trained task.

    Args:
        task: the task (its MP spans must match ``dmps.boundaries``).
        dmps: the DMPs of every MP (generated MPs are planned here).
        station_config: the station; its board is moved by ``options.goal_offset`` and
            ``options.board_offset``.
        options: run options (solver, goal offset, elbow bound, faults, board offset).
        meshcat: a Meshcat to draw into (None: none unless the station config asks).

    Returns:
        The ClosedLoop with the built diagram.

    Raises:
        ValueError: an unknown solver, spans that differ from the DMPs', an unplannable MP.
    """
    options = options or RunOptions()
    _check(task, dmps, options)
    if options.elbow_z_max is not None:
        task = with_elbow_bound(task, options.elbow_z_max)
    config = _moved_station_config(station_config, options)
    station = make_station(config, meshcat=meshcat)
    builder = DiagramBuilder()
    if options.lcm is None:
        st, hardware, driver = builder.AddNamedSystem("station", station.diagram), None, None
        q0 = np.asarray(config.q0, dtype=float)
    else:
        from mpic_drake.hardware.run import add_robot_over_lcm

        st, hardware, driver, q0 = add_robot_over_lcm(builder, station, options.lcm,
                                                      options.lcm_config)
    goal = goal_offset_for(task, options.goal_offset)
    dmps = complete_generated_mps(task, dmps, station, q0, goal)

    reference = builder.AddNamedSystem("dmp_reference", DmpReference(dmps))
    sequencer = builder.AddNamedSystem("task_sequencer", TaskSequencer(task))
    loop_delay, wrench_delay = compensated_delays(options, hardware, config)
    controller = builder.AddNamedSystem(
        "mpic_pf", MpicPfController(station.kinematics(), backend=options.solver, q_d0=q0,
                                    stale_s=STALE_S, measurement_delay=loop_delay,
                                    wrench_delay=wrench_delay))
    pd = config.controller  # the guard reads the push with the station PD's own gains
    guard = (builder.AddNamedSystem("tcp_speed_guard", TcpSpeedGuard(
        station.kinematics(), kp=pd.kp, kd=pd.kd)) if uses_speed_guard(options) else None)
    goal_source = builder.AddNamedSystem("goal", ConstantValueSource(AbstractValue.Make(goal)))
    wrench = _add_faults(builder, st, controller, options)
    _connect(builder, st, goal_source, reference, sequencer, controller, guard, wrench, options)
    truth = None if driver is None else driver.station_system.GetOutputPort("true_contact_wrench")
    logger = _add_logger(builder, st, sequencer, controller, wrench, truth, guard)
    diagram = builder.Build()
    diagram.set_name("mpic_drake_execution")
    return ClosedLoop(diagram=diagram, station=station, reference=reference,
                      sequencer=sequencer, controller=controller, logger=logger, task=task,
                      dmps=dmps, goal=goal, q0=q0, meshcat=meshcat, hardware=hardware,
                      driver=driver, guard=guard)


def nominal_duration(task: Task) -> float:
    """Time the task takes at its MPs' nominal path speeds (s)."""
    total = 0.0
    for spec in to_mp_specs(task):
        total += (spec.s_end - spec.s_start) / max(spec.sdot_ref, 1e-3)
    return total


def time_limit(task: Task) -> float:
    """The default simulated time limit of a run (s): twice the nominal duration and 5 s,
    and the time limit of the task's longest search or probe (``spiral``, ``probe``), which
    a run off the demonstrated world may need on top."""
    searches = [err.reaction.timeout_s for mp in task.mps() for err in mp.conditions.errors
                if err.reaction.kind in ("spiral", "probe")]
    return 2.0 * nominal_duration(task) + 5.0 + max(searches, default=0.0)


# The run's end is counted on a grid of this step from t = 0 (a running sum, as the report has
# always counted it): the settle time starts at the first grid time after the task ended.
_END_GRID_STEP = 0.1


def end_time(t_task_end: float, settle_time: float, t_max: float) -> float:
    """When a run whose task ended at ``t_task_end`` stops (s).

    The first time of the grid ``t_k = min(t_(k-1) + 0.1, t_max)`` that lies ``settle_time`` or
    more after the first grid time past ``t_task_end``, and ``t_max`` at the latest.

    Args:
        t_task_end: the time of the sequencer update that ended the task (s).
        settle_time: how long to go on after that (s).
        t_max: the run's time limit (s).
    """
    t, first = 0.0, None
    while t < t_max:
        t = min(t + _END_GRID_STEP, t_max)
        if first is None and t > t_task_end:
            first = t
        if first is not None and t >= first + settle_time:
            break
    return t


class _TaskEndMonitor:
    """The simulator's monitor: ends ``AdvanceTo`` once the task has succeeded or failed.

    Called after every simulator step with the root context. A step's updates come at its
    start, so the sequencer update that ended the task came at the start of the step after
    which the status first reads terminal: :attr:`task_end` is that time.

    Args:
        loop: the closed loop.
        context: the root context the simulator advances (the monitor reads its status).
        bar: the progress bar to update, or None.
    """

    def __init__(self, loop: ClosedLoop, context, bar: _ProgressBar | None):
        self._status = (loop.sequencer.get_task_status_output_port(),
                        loop.sequencer.GetMyContextFromRoot(context))
        self._progress = (loop.controller.get_progress_output_port(),
                          loop.controller.GetMyContextFromRoot(context))
        self._period = loop.controller.period
        self._sequencer = loop.sequencer
        self._step_start = context.get_time()
        self._bar = bar
        self.task_end: float | None = None
        self._fault = None
        if loop.hardware is not None:  # a stale robot status stopped commanding: end the run
            self._fault = (loop.hardware.port("status_fault"),
                           loop.diagram.GetSubsystemContext(loop.hardware.diagram, context))
        self.status_fault = False

    def __call__(self, context):
        t = context.get_time()
        port, sub = self._status
        status = port.Eval(sub)
        if self._bar is not None and self._bar.due(t):
            port, sub = self._progress
            self._bar.update(port.Eval(sub)[0], t, status, t / self._period)
        if self.task_end is None and status.state != TaskState.RUNNING:
            self.task_end = self._step_start
            return EventStatus.ReachedTermination(self._sequencer, "the task has ended")
        if self._fault is not None and self._fault[0].Eval(self._fault[1])[0] > 0.5:
            self.status_fault = True
            return EventStatus.ReachedTermination(self._sequencer, "the robot's status is stale")
        self._step_start = t
        return EventStatus.DidNothing()


def simulate(loop: ClosedLoop, options: RunOptions) -> tuple[RunLog, dict]:
    """Simulates the closed loop until the task ends (plus ``settle_time``) or the time limit.

    The simulator's monitor ends the simulation when the sequencer's status turns terminal;
    it then goes on to :func:`end_time`.

    Over LCM (``loop.hardware``) the simulator runs at real-time rate 1, a stale status ends
    the run at once (timing ``status_fault``), and at the end, or on Ctrl-C, the robot holds
    its last command briefly before commanding stops.

    Returns:
        (the run log, timing figures: ``sim_time_s``, ``wall_time_s``, ``realtime_factor``,
        and over LCM ``status_fault``).
    """
    simulator = Simulator(loop.diagram)
    context = simulator.get_mutable_context()
    loop.logger.track(context)  # readable after an interrupt (execution/run.py)
    if loop.hardware is None:
        loop.station.set_initial_state(context, loop.q0)
    else:
        simulator.set_target_realtime_rate(1.0)
        if loop.driver is not None:
            loop.driver.station.set_initial_state(context, loop.q0)
    t_max = options.max_sim_time or time_limit(loop.task)
    if loop.meshcat is not None:
        loop.meshcat.StartRecording()
    bar = _ProgressBar() if options.progress_bar else None
    monitor = _TaskEndMonitor(loop, context, bar)
    simulator.set_monitor(monitor)
    simulator.Initialize()
    wall0 = time.perf_counter()
    try:
        simulator.AdvanceTo(t_max)
        if monitor.task_end is not None and not monitor.status_fault:
            t_stop = end_time(monitor.task_end, options.settle_time, t_max)
            simulator.AdvanceTo(max(t_stop, context.get_time()))
    finally:
        if loop.hardware is not None:
            loop.hardware.hold_and_stop(context)
    wall = time.perf_counter() - wall0
    if bar is not None:
        bar.close()
    if loop.meshcat is not None:
        loop.meshcat.StopRecording()
        loop.meshcat.PublishRecording()
    sim_time = context.get_time()
    timing = {"sim_time_s": sim_time, "wall_time_s": wall,
              "realtime_factor": sim_time / wall if wall > 0 else float("inf")}
    if loop.hardware is not None:
        timing["status_fault"] = monitor.status_fault
        if monitor.status_fault:
            print(f"the robot's status was older than "
                  f"{loop.hardware.config.status_timeout_s:g} s at t = {sim_time:.2f} s: "
                  "commanding stopped, the run ended", file=sys.stderr)
    return loop.logger.log(context), timing


class _ProgressBar:
    """A one-line progress bar on a terminal, every 0.1 s of simulated time; on a pipe or a log
    file, a line per 10 % of s. It shows the MPC's solves per second of wall time."""

    WIDTH = 30
    EVERY = 0.1  # simulated s between updates

    def __init__(self, stream=None):
        self._stream = stream or sys.stderr
        self._tty = self._stream.isatty()
        self._last_decile = None
        self._next = 0.0
        self._wall0 = time.perf_counter()

    def due(self, t: float) -> bool:
        """Whether an update is due at simulated time ``t``."""
        return t >= self._next

    def update(self, s: float, t: float, status, solves: float) -> None:
        """Shows progress ``s`` at time ``t`` with the task status, ``solves`` MPC solves so far."""
        self._next = t + self.EVERY
        s = min(max(float(s), 0.0), 1.0)
        n = int(round(self.WIDTH * s))
        wall = time.perf_counter() - self._wall0
        rate = ""
        if wall > 0:  # the NLP backends solve a few times per second, the QPs ~100 times
            per_s = solves / wall
            rate = f"{per_s:4.0f} solves/s" if per_s >= 10 else f"{per_s:4.1f} solves/s"
        line = (f"[{'#' * n}{'.' * (self.WIDTH - n)}] s={s:5.3f} t={t:5.1f}s {rate} "
                f"MP {status.active_mp} {status.active_mp_name:<18.18} {status.state.value:<9}")
        if self._tty:
            print("\r" + line, end="", file=self._stream, flush=True)
        elif int(10 * s) != self._last_decile:
            self._last_decile = int(10 * s)
            print(line, file=self._stream, flush=True)

    def close(self) -> None:
        if self._tty:
            print(file=self._stream)
