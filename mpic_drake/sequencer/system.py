"""The TaskSequencer LeafSystem: runs a task's MP sequence (paper §II-E) and its error reactions.

Ports (names from :mod:`mpic_drake.messages`):

* input ``progress`` (3): ``[s, sdot, sddot]`` from the MPC;
* input ``wrench_estimate`` (6): docs/architecture.md §3 (wrench the robot exerts, world axes;
pressing down
  reads ``f_z < 0``);
* input ``tcp_pose`` (7): ``[x, y, z, qw, qx, qy, qz]`` of the TCP in world. Only needed by
  position thresholds and by the reactions built from the current pose (``retreat_up``,
  ``spiral``); it may stay unconnected otherwise;
* input ``path_reference`` (abstract, :class:`~mpic_drake.messages.PathReference`): the task's
  reference (the DmpReference's output, the one the MPC tracks). Only needed by position
  thresholds in the ``goal`` frame, which compare the TCP position with the MP's goal: the
  reference's TCP position at the MP's end ``s_{i+1}`` (evaluated just inside the MP, so that
  a jump between two MPs' references at the boundary does not matter). The goals are cached
  per reference object: a moved goal is a new object (DmpReference), never a mutated one;
* output ``mp_window`` (:class:`~mpic_drake.messages.MpWindow`) and output ``task_status``
  (:class:`~mpic_drake.messages.TaskStatus`; ``time`` is the time of the last event).

The system is periodic at the MPC rate (10 ms by default); its abstract state holds the active
MP, its entry time, the status, the published window and the bookkeeping of the conditions.
Outputs are computed from the state (no direct feedthrough). A *new* :class:`MpWindow` object is
published only when something changes; otherwise the output is the very same object, so the MPC
may cache by identity.

How the MPC must read the window (the contract)
-----------------------------------------------
1. **Per knot.** For predicted progress values ``s_k``, ``i_k = window.index(s_k)`` is the MP of
   each knot (``psi`` of eq. (10)); ``window.stacked(name, i_k)`` gives that MP's weights and
   bounds. All per-axis numbers are world-aligned.
2. **Reference.** Track ``window.reference`` if it is not None, else the ``path_reference`` input.
   ``window.boundaries`` are the boundaries of the reference to track: the task's for the DMP
   path, ``[0, 1]`` for an override built by the sequencer. The end of the progress, ``s_f`` of
   the Huber term, is 1 in both cases.
3. **Epoch.** Keep the last epoch seen. When ``window.epoch`` differs from it, the window carries
   a discrete event to act on exactly once: if ``window.s_reset`` is not None, set the progress
   ``s := s_reset`` (keep ``sdot``, clipped to the new MP's ``[sdot_min, sdot_max]``; shift the
   warm start's predicted ``s`` by the same jump; ``q`` and ``q_d`` do not jump -- only the
   reference does), then remember the epoch. ``s_reset`` is ignored when the epoch is unchanged.
4. **Hold.** ``window.hold``: hold position -- ``q_d`` frozen, ``qdot_d = 0``, ``sdot = sddot = 0``
   -- until a window without ``hold`` arrives. Used by the ``hold`` reaction, at the end of a task
   (success) and whenever the task fails.
5. **Backwards.** ``sdot_min`` may be negative (``retreat_path``): the MPC must take its progress
   speed bounds from the window (not a fixed ``0 <= sdot``); such MPs have ``Q_s = 0`` (no pull
   towards ``s_f``) and ``sdot_ref < 0``.

Transitions
-----------
* **On progress** (the paper's rule): when ``s >= s_{i+1}`` the next MP becomes active. The MPC
  already blends the two MPs inside its horizon by ``psi``, so nothing jumps: the new window has
  the new ``active`` and the *same* epoch.
* **Early** (a threshold met, or the MP's ``duration_s`` over, before ``s`` reaches ``s_{i+1}``):
  the next MP becomes active and progress is kept consistent with eq. (12) by a jump: the window
  has ``epoch + 1`` and ``s_reset = s_{i+1}``, so the MPC continues at ``s_loc = 0`` of the next MP.
  The remaining reference of the finished MP is skipped (the reference jumps by what was left,
  e.g. the last millimetres of an approach that touched early; the next MP is usually force
  controlled along that axis). Until the MPC's ``s`` has made the jump (it is closer to the
  target than to where it jumped from), the sequencer evaluates its conditions at ``s_reset``.
* **Success**: the last MP's end (``s >= 1 - end_tolerance``) or its early transition: status
  ``succeeded``, window with ``hold``, ``epoch + 1`` (and ``s_reset = 1`` if early).

Reactions (error conditions fire in the order listed; each reaction is itself an MP)
-------------------------------------------------------------------------------------------
* ``hold``: ``hold = True``, ``epoch + 1``; the task fails.
* ``restart_mp``: ``s_reset = s_i`` (the MP's start), ``epoch + 1``; the MP starts again (its
  timers too). The reference jumps to the MP's start, which the MPC approaches within its bounds.
* ``restart_skill``: the same with the start of the skill's first MP.
* ``retreat_path``: back along the path: every MP of the window is replaced by a retreat MP
  (``sdot_ref = -speed``, ``sdot_min = -2 speed``, ``sdot_max = 0``, ``Q_s = 0``; weights, force
  axes and bounds unchanged, so force-controlled axes keep tracking the path's force reference
  rather than pressing towards a position), ``epoch + 1``. When ``s`` is back at ``s_i`` the MP
  restarts (``s_reset = s_i``, ``epoch + 1``).
* ``retreat_up``: a one-MP window over ``[0, 1]`` with ``reference`` = a straight line from the
  current TCP pose up (world +z) by ``distance``, orientation held, ``cartesian_motion`` weights,
  ``sdot_ref = 1 / duration_s``, ``s_reset = 0``, ``epoch + 1``. At its end: hold; the task fails.
* ``spiral``: a one-MP window over ``[0, 1]`` with ``reference`` = an Archimedean spiral in the
  world xy plane around the current TCP position (``spiral_pitch`` per turn up to
  ``spiral_radius``) with a wrench reference ``f_z = -spiral_force`` (pressing down), hybrid
  weights with force control on world z, ``s_reset = 0``, ``epoch + 1``. If the TCP drops by
  ``spiral_depth`` the search succeeded: the MP resumes where it stopped (``s_reset`` = the ``s``
  of the error, ``epoch + 1``); at the end of the spiral without success the task fails.
* The reactions that retry (``restart_mp``, ``restart_skill``, ``retreat_path``, ``spiral``) may
  fire at most ``max_retries`` times per MP; after that the task fails (hold). A reaction motion
  that has not finished after ``timeout_s`` fails the task (hold), and so does a
  ``force_exceeded`` condition of the MP during a ``spiral`` (which presses into the workpiece;
  the retreats move away from the contact that may have caused the error, so they are not
  interrupted by it).
"""

from __future__ import annotations

import copy
import dataclasses
import enum
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from mpic_drake.dmp.tabulated import MpTable, TabulatedPathReference
from mpic_drake.messages import (
    PORT_MP_WINDOW,
    PORT_PATH_REFERENCE,
    PORT_PROGRESS,
    PORT_TASK_STATUS,
    PORT_TCP_POSE,
    PORT_WRENCH_ESTIMATE,
    MpSpec,
    MpWindow,
    PathReference,
    TaskState,
    TaskStatus,
)
from mpic_drake.task.presets import PRESETS
from mpic_drake.task.schema import (
    POSITION_AXES,
    SPAN_TOLERANCE,
    WRENCH_AXES,
    ControlStrategy,
    ErrorCondition,
    Reaction,
    Task,
    Threshold,
)
from mpic_drake.task.summary import describe_threshold
from mpic_drake.task.to_spec import resolve_strategy, to_mp_specs, tool_map
from mpic_drake.task.validation import validate_task


class Mode(str, enum.Enum):
    NOMINAL = "nominal"  # an MP of the task is active
    REACTION = "reaction"  # a reaction motion (retreat_path, retreat_up, spiral) runs
    DONE = "done"  # succeeded or failed; nothing changes any more


@dataclass(frozen=True)
class ActiveReaction:
    """A reaction motion in progress.

    Attributes:
        reaction: its definition.
        origin: the MP whose error condition fired.
        start_time: when it started (s).
        s_error: the task's progress when the error fired.
        z_start: the TCP's world z when it started (spiral).
    """

    reaction: Reaction
    origin: int
    start_time: float
    s_error: float
    z_start: float


@dataclass(frozen=True)
class SequencerState:
    """The sequencer's abstract state (immutable; a new one at every change).

    Attributes:
        mode: see :class:`Mode`.
        active: the active MP (during a reaction: the MP it serves).
        entry_time: when the active MP was entered (s).
        window: the published :class:`MpWindow`.
        status: the published :class:`TaskStatus`.
        anchor_s, anchor_t: the last time ``s`` advanced by ``min_progress`` (stuck detection).
        jump_from, jump_to: a pending progress jump (``s_reset``) not yet made by the MPC.
        reaction: the reaction motion in progress, if any.
        retries: (M,) retries used per MP.
        met_since: per threshold of the active MP, since when it has been met (None: not met).
    """

    mode: Mode
    active: int
    entry_time: float
    window: MpWindow
    status: TaskStatus
    anchor_s: float
    anchor_t: float
    jump_from: float | None
    jump_to: float | None
    reaction: ActiveReaction | None
    retries: tuple[int, ...]
    met_since: tuple[float | None, ...] = ()

    def __deepcopy__(self, memo):
        # Drake deep-copies abstract state values on every update. The state is immutable, so
        # sharing it is a valid copy, and it keeps the published window's identity (the MPC
        # may cache by identity, interfaces.py).
        return self

    def replace(self, **changes) -> SequencerState:
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class _CompiledThreshold:
    signal: str  # "wrench" | "position"
    dwell_s: float
    index: int  # world component (0..5 for a wrench, 0..2 for a position)
    sign: float  # value in the threshold's frame = sign * world value
    greater: float | None
    smaller: float | None
    text: str
    relative: bool = False  # a position relative to the MP's goal (frame "goal")

    def met(self, wrench: np.ndarray, position: np.ndarray | None,
            goal: np.ndarray | None = None) -> bool:
        """Whether the bounds hold.

        Args:
            wrench: (6,) wrench estimate.
            position: (3,) TCP position in world (position thresholds).
            goal: (3,) the MP's goal position in world (``relative`` thresholds).
        """
        if self.signal == "wrench":
            v = self.sign * wrench[self.index]
        else:
            v = self.sign * (position[self.index] - (goal[self.index] if self.relative else 0.0))
        return ((self.greater is None or v > self.greater)
                and (self.smaller is None or v < self.smaller))


class TaskSequencer(LeafSystem):
    """Sequences a :class:`~mpic_drake.task.schema.Task` for the MPC (see the module docstring).

    Args:
        task: the validated task.
        period: update period (s), the MPC's cycle.
        end_tolerance: ``s`` within this of the end of the task (or of a reaction's path, or of
            the MP start a ``retreat_path`` goes back to) counts as reached.
        boundary_tolerance: ``s >= s_{i+1} - boundary_tolerance`` ends MP ``i`` on progress.
    """

    def __init__(self, task: Task, period: float = 0.01, end_tolerance: float = 1e-3,
                 boundary_tolerance: float = 1e-9):
        super().__init__()
        task = validate_task(copy.deepcopy(task))  # later edits of the caller's task do not leak in
        self._task = task
        self._period = float(period)
        self._end_tol = float(end_tolerance)
        self._boundary_tol = float(boundary_tolerance)
        self._axes = tool_map(task)
        self._mps = task.mps()
        self._names = [mp.name for mp in self._mps]
        self._specs = to_mp_specs(task)
        self._b = task.boundaries()
        self._base = MpWindow(self._b, self._specs)
        self._skill_first = [task.skill_first_mp(i) for i in range(len(self._mps))]
        self._thresholds = [[self._compile_threshold(th) for th in mp.conditions.thresholds]
                            for mp in self._mps]
        # Per MP: the smallest min_progress of its stuck conditions (None: no stuck condition).
        self._min_progress = [min((e.min_progress for e in mp.conditions.errors
                                   if e.kind == "stuck"), default=None) for mp in self._mps]
        self._cartesian = resolve_strategy(ControlStrategy(preset="cartesian_motion"), self._axes)
        # MPs with goal-relative thresholds, and the goals of the last reference object seen
        # (a memo of a pure function of that object, not state: see _goal).
        self._goal_mps = [i for i, compiled in enumerate(self._thresholds)
                          if any(c.relative for c in compiled)]
        self._goal_cache: tuple[PathReference, dict[int, np.ndarray]] | None = None

        self._progress_port = self.DeclareVectorInputPort(PORT_PROGRESS, 3)
        self._wrench_port = self.DeclareVectorInputPort(PORT_WRENCH_ESTIMATE, 6)
        self._pose_port = self.DeclareVectorInputPort(PORT_TCP_POSE, 7)
        self._reference_port = self.DeclareAbstractInputPort(
            PORT_PATH_REFERENCE, AbstractValue.Make(PathReference()))
        self._state_index = self.DeclareAbstractState(AbstractValue.Make(self._initial(0.0)))
        ticket = {self.abstract_state_ticket(self._state_index)}
        self._window_port = self.DeclareAbstractOutputPort(
            PORT_MP_WINDOW, lambda: AbstractValue.Make(self._base), self._calc_window,
            prerequisites_of_calc=ticket)
        self._status_port = self.DeclareAbstractOutputPort(
            PORT_TASK_STATUS, lambda: AbstractValue.Make(TaskStatus()), self._calc_status,
            prerequisites_of_calc=ticket)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._period, 0.0, self._update)

    # -- ports and accessors -------------------------------------------------------------

    def get_progress_input_port(self):
        return self._progress_port

    def get_wrench_input_port(self):
        return self._wrench_port

    def get_tcp_pose_input_port(self):
        return self._pose_port

    def get_path_reference_input_port(self):
        return self._reference_port

    def get_mp_window_output_port(self):
        return self._window_port

    def get_task_status_output_port(self):
        return self._status_port

    @property
    def task(self) -> Task:
        return self._task

    def get_state(self, context) -> SequencerState:
        """The sequencer's state in ``context`` (for logs and tests)."""
        return context.get_abstract_state(self._state_index).get_value()

    # -- framework callbacks --------------------------------------------------------------

    def _initial(self, t: float) -> SequencerState:
        status = TaskStatus(TaskState.RUNNING, 0, self._names[0], "start", t)
        return SequencerState(Mode.NOMINAL, 0, t, self._base, status, float(self._b[0]), t,
                              None, None, None, (0,) * len(self._mps))

    def _initialize(self, context, state):
        state.get_mutable_abstract_state(self._state_index).set_value(
            self._initial(context.get_time()))

    def _calc_window(self, context, output):
        output.set_value(self.get_state(context).window)

    def _calc_status(self, context, output):
        output.set_value(self.get_state(context).status)

    def _update(self, context, state):
        old = self.get_state(context)
        if old.mode == Mode.DONE:
            return
        s = float(self._progress_port.Eval(context)[0])
        wrench = np.asarray(self._wrench_port.Eval(context), dtype=float)
        pose = (np.asarray(self._pose_port.Eval(context), dtype=float)
                if self._pose_port.HasValue(context) else None)
        reference = (self._reference_port.Eval(context)
                     if self._reference_port.HasValue(context) else None)
        new = self.step(context.get_time(), old, s, wrench, pose, reference)
        if new is not old:
            state.get_mutable_abstract_state(self._state_index).set_value(new)

    # -- the logic (pure: state in, state out) ----------------------------------------------

    def step(self, t: float, old: SequencerState, s: float, wrench: np.ndarray,
             pose: np.ndarray | None, reference: PathReference | None = None
             ) -> SequencerState:
        """One update: the new state from the old one and the inputs.

        Args:
            t: time (s).
            old: the state before the update.
            s: the MPC's progress.
            wrench: (6,) wrench estimate, docs/architecture.md §3.
            pose: (7,) TCP pose, or None if the port is not connected.
            reference: the task's path reference, or None if the port is not connected.

        Returns:
            ``old`` itself if nothing changed, else a new state.
        """
        if old.mode == Mode.DONE:
            return old
        state = old
        if old.jump_to is not None:
            if abs(s - old.jump_to) < abs(s - old.jump_from) or old.jump_from == old.jump_to:
                state = old.replace(jump_from=None, jump_to=None)
            else:
                s = old.jump_to
        if state.mode == Mode.REACTION:
            return self._step_reaction(t, state, s, wrench, pose)
        return self._step_nominal(t, state, s, wrench, pose, reference)

    def _step_nominal(self, t, state, s, wrench, pose, reference):
        i = state.active
        mp = self._mps[i]
        # Stuck bookkeeping: the last time s advanced by min_progress.
        min_progress = self._min_progress[i]
        if min_progress is not None and s - state.anchor_s >= min_progress:
            state = state.replace(anchor_s=s, anchor_t=t)
        for err in mp.conditions.errors:
            why = self._error_fired(err, t, state, wrench)
            if why:
                return self._react(t, state, s, err, f"MP '{mp.name}': {why}", pose)
        goal = self._goal(reference, i) if i in self._goal_mps else None
        flags = [c.met(wrench, self._position(pose, c), goal) for c in self._thresholds[i]]
        previous = state.met_since or (None,) * len(flags)
        since = tuple((t if prev is None else prev) if flag else None
                      for flag, prev in zip(flags, previous, strict=True))
        if since != state.met_since:
            state = state.replace(met_since=since)
        met = [c.text for c, m in zip(self._thresholds[i], since, strict=True)
               if m is not None and t - m >= c.dwell_s - 1e-9]
        duration = mp.conditions.duration_s
        last = i == len(self._mps) - 1
        end = float(self._b[i + 1])
        reached = (s >= 1.0 - self._end_tol) if last else (s >= end - self._boundary_tol)
        # A threshold met in the step where s also reaches the boundary is an ordinary transition
        # on progress: there is nothing to skip, so no jump (a jump from s >= end back to end
        # would never be seen as made, and would hold the conditions at the boundary).
        if not reached and (met or (duration is not None
                                    and t - state.entry_time >= duration)):
            why = f"threshold {met[0]} met" if met else f"duration {duration:g} s over"
            if last:
                return self._finish(t, state, f"MP '{mp.name}': {why} at s = {s:.4f} (early)",
                                    s_reset=1.0)
            return self._enter(t, state, i + 1,
                               f"MP '{mp.name}': {why} at s = {s:.4f}: early transition, "
                               f"s jumps to {end:g}",
                               self._base.with_changes(active=i + 1,
                                                       epoch=state.window.epoch + 1,
                                                       s_reset=end),
                               jump=(s, end))
        if not reached:
            return state
        missed = [e for e in mp.conditions.errors if e.kind == "missed"]
        if missed and not met:
            return self._react(t, state, s, missed[0],
                               f"MP '{mp.name}': span ended without a threshold met", pose)
        if last:
            return self._finish(t, state, f"MP '{mp.name}': progress reached s = {s:.4f}")
        window = self._base.with_changes(active=i + 1, epoch=state.window.epoch)
        return self._enter(t, state, i + 1, f"MP '{mp.name}': progress reached s_{i + 1} = "
                           f"{end:g}", window)

    def _step_reaction(self, t, state, s, wrench, pose):
        r = state.reaction
        spec = r.reaction
        origin = self._mps[r.origin]
        label = f"{spec.kind} after MP '{origin.name}'"
        if t - r.start_time > spec.timeout_s:
            return self._fail(t, state, f"{label}: not finished after {spec.timeout_s:g} s")
        if spec.kind == "spiral":  # it presses into the workpiece: the MP's force limits hold
            for err in origin.conditions.errors:
                if err.kind == "force_exceeded":
                    why = self._error_fired(err, t, state, wrench)
                    if why:
                        return self._fail(t, state, f"{label}: {why}")
        if spec.kind == "retreat_path":
            start = float(self._b[r.origin])
            if s <= start + self._end_tol:
                return self._restart(t, state, r.origin, f"{label}: back at s = {start:g}, "
                                     "MP restarts", s)
            return state
        if spec.kind == "retreat_up":
            if s >= 1.0 - self._end_tol:
                return self._fail(t, state, f"{label}: lifted by {spec.distance:g} m, holding")
            return state
        # spiral
        z = self._require_pose(pose, "the spiral search")[2]
        if z <= r.z_start - spec.spiral_depth:
            window = self._base.with_changes(active=r.origin, epoch=state.window.epoch + 1,
                                             s_reset=r.s_error)
            return self._enter(t, state, r.origin, f"{label}: found (TCP dropped "
                               f"{r.z_start - z:.4f} m), MP resumes at s = {r.s_error:.4f}",
                               window, jump=(s, r.s_error))
        if s >= 1.0 - self._end_tol:
            return self._fail(t, state, f"{label}: nothing found within "
                              f"{spec.spiral_radius:g} m")
        return state

    # -- conditions ------------------------------------------------------------------------

    def _compile_threshold(self, th: Threshold) -> _CompiledThreshold:
        if th.signal == "wrench":
            index, sign = self._axes.axis_to_world(WRENCH_AXES.index(th.axis), th.frame)
        else:  # a position relative to the MP's goal is along world axes
            frame = "world" if th.frame == "goal" else th.frame
            index, sign = self._axes.axis_to_world(POSITION_AXES.index(th.axis), frame)
        return _CompiledThreshold(th.signal, th.dwell_s, index, sign, th.greater, th.smaller,
                                  describe_threshold(th), relative=th.frame == "goal")

    def _position(self, pose, c: _CompiledThreshold):
        if c.signal != "position":
            return None
        return self._require_pose(pose, f"the threshold '{c.text}'")[:3]

    def _goal(self, reference: PathReference | None, i: int) -> np.ndarray:
        """The goal position of MP ``i`` (which has a goal-relative threshold) in ``reference``.

        The goal of MP ``i`` is the reference's TCP position at the MP's end ``s_{i+1}``, taken
        just below it: ``locate`` (eq. (12)) gives ``s_{i+1}`` itself to MP ``i + 1``, whose
        reference may start elsewhere (e.g. after a goal offset that moves MPs from ``i + 1``
        on). One vectorised evaluation per reference object gives the goals of all MPs with
        goal-relative thresholds; a moved goal is a new object.

        Args:
            reference: the ``path_reference`` input, or None if not connected.
            i: the MP.

        Returns:
            (3,) the goal position in world.

        Raises:
            ValueError: the input is not connected, its boundaries differ from the task's, or
                an MP's reference has no pose at its end.
        """
        if self._goal_cache is not None and self._goal_cache[0] is reference:
            return self._goal_cache[1][i]
        if reference is None:
            raise ValueError(f"TaskSequencer: MP '{self._names[i]}' has a threshold relative to "
                             f"its goal, which needs the '{PORT_PATH_REFERENCE}' input; it is not "
                             "connected")
        b = np.asarray(reference.boundaries, dtype=float)
        if b.shape != self._b.shape or np.max(np.abs(b - self._b)) > SPAN_TOLERANCE:
            raise ValueError(f"TaskSequencer: the '{PORT_PATH_REFERENCE}' input has MP "
                             f"boundaries {b.tolist()}, the task {self._b.tolist()}")
        ends = np.nextafter(self._b[np.array(self._goal_mps) + 1], -np.inf)
        sample = reference.evaluate(ends)
        for k, j in enumerate(self._goal_mps):
            if sample.mp_index[k] != j or not sample.has_pose[k]:
                raise ValueError(f"TaskSequencer: MP '{self._names[j]}' has a threshold relative "
                                 f"to its goal, but the '{PORT_PATH_REFERENCE}' input has no "
                                 "TCP position at the MP's end")
        goals = {j: np.array(sample.p[k], dtype=float) for k, j in enumerate(self._goal_mps)}
        self._goal_cache = (reference, goals)
        return goals[i]

    def _require_pose(self, pose, what: str) -> np.ndarray:
        if pose is None:
            raise ValueError(f"TaskSequencer: {what} needs the '{PORT_TCP_POSE}' input, which "
                             "is not connected")
        return pose

    def _error_fired(self, err: ErrorCondition, t, state, wrench) -> str:
        """A description if ``err`` fires now, else ''. (``missed`` is checked at the end.)"""
        if err.kind == "force_exceeded":
            if err.axis == "force":
                value = float(np.linalg.norm(wrench[:3]))
            elif err.axis == "torque":
                value = float(np.linalg.norm(wrench[3:]))
            else:
                index, _ = self._axes.axis_to_world(WRENCH_AXES.index(err.axis), err.frame)
                value = abs(float(wrench[index]))
            if value > err.limit:
                return f"|{err.axis}| = {value:.2f} exceeds {err.limit:g}"
        elif err.kind == "stuck":
            if t - state.anchor_t > err.limit:
                return (f"stuck: s advanced < {err.min_progress:g} in {t - state.anchor_t:.2f} "
                        f"s at s = {state.anchor_s:.4f}")
        elif err.kind == "timeout":
            if t - state.entry_time > err.limit:
                return f"timeout: {t - state.entry_time:.2f} s in the MP (limit {err.limit:g} s)"
        return ""

    # -- transitions -----------------------------------------------------------------------

    def _enter(self, t, state, i, reason, window, jump=None, mode=Mode.NOMINAL,
               reaction=None, name=None) -> SequencerState:
        s_anchor = jump[1] if jump is not None else float(self._b[i])
        status = TaskStatus(TaskState.RUNNING, i, name or self._names[i], reason, t,
                            reaction="" if reaction is None else reaction.reaction.kind)
        return state.replace(
            mode=mode, active=i, entry_time=t, window=window, status=status,
            anchor_s=max(s_anchor, float(self._b[i])), anchor_t=t,
            jump_from=None if jump is None else jump[0],
            jump_to=None if jump is None else jump[1],
            reaction=reaction, met_since=())

    def _finish(self, t, state, reason, s_reset=None) -> SequencerState:
        last = len(self._mps) - 1
        window = state.window.with_changes(active=last, epoch=state.window.epoch + 1,
                                           s_reset=s_reset, hold=True)
        status = TaskStatus(TaskState.SUCCEEDED, last, self._names[last], reason, t)
        return state.replace(mode=Mode.DONE, window=window, status=status, reaction=None)

    def _fail(self, t, state, reason) -> SequencerState:
        window = state.window.with_changes(epoch=state.window.epoch + 1, s_reset=None,
                                           hold=True)
        status = TaskStatus(TaskState.FAILED, state.active, state.status.active_mp_name,
                            reason, t, reaction=state.status.reaction)
        return state.replace(mode=Mode.DONE, window=window, status=status)

    def _restart(self, t, state, i, reason, s) -> SequencerState:
        start = float(self._b[i])
        window = self._base.with_changes(active=i, epoch=state.window.epoch + 1, s_reset=start)
        return self._enter(t, state, i, reason, window, jump=(s, start))

    def _react(self, t, state, s, err: ErrorCondition, why: str, pose) -> SequencerState:
        r = err.reaction
        i = state.active
        reason = f"{why} -> {r.kind}"
        if r.kind == "hold":
            return self._fail(t, state, reason)
        if state.retries[i] >= r.max_retries:
            return self._fail(t, state, f"{why} -> {r.kind} not retried: {r.max_retries} "
                              f"retries used, holding")
        retries = tuple(n + (k == i) for k, n in enumerate(state.retries))
        state = state.replace(retries=retries)
        if r.kind == "restart_mp":
            return self._restart(t, state, i, reason, s)
        if r.kind == "restart_skill":
            return self._restart(t, state, self._skill_first[i], reason, s)
        z = 0.0
        epoch = state.window.epoch + 1
        if r.kind == "retreat_path":
            window = MpWindow(self._b, [self._retreat_spec(spec, r.speed)
                                        for spec in self._specs], active=i, epoch=epoch)
            jump = None
        else:
            pose = self._require_pose(pose, f"the reaction '{r.kind}'")
            z = float(pose[2])
            if r.kind == "retreat_up":
                reference, spec = lift_reference(pose, r.distance), self._lift_spec(i, r)
            else:
                reference, spec = spiral_reference(pose, r), self._spiral_spec(i, r)
            window = MpWindow([0.0, 1.0], [spec], epoch=epoch, s_reset=0.0, reference=reference)
            jump = (s, 0.0)
        active = ActiveReaction(r, i, t, s, z)
        return self._enter(t, state, i, reason, window, jump=jump, mode=Mode.REACTION,
                           reaction=active, name=f"{self._names[i]}/{r.kind}")

    # -- reaction MPs ----------------------------------------------------------------------

    @staticmethod
    def _retreat_spec(spec: MpSpec, speed: float) -> MpSpec:
        # The MP's own strategy is kept: on force-controlled axes the force reference stays
        # tracked while backing off (motion control there would press towards a position
        # reference that may lie inside the surface).
        return spec.replace(name=f"{spec.name}/retreat_path", Q_s=0.0, sdot_ref=-speed,
                            sdot_min=-2.0 * speed, sdot_max=0.0)

    def _lift_spec(self, i: int, r: Reaction) -> MpSpec:
        c = self._cartesian
        spec = self._specs[i]
        # The lift's own path speed bounds the motion away from the contact; the MP's TCP speed
        # bound (an insertion's braking bound on the predicted speed) is not inherited: with
        # force control off it fights the release of the stored PD deflection.
        return spec.replace(name=f"{spec.name}/retreat_up", s_start=0.0, s_end=1.0,
                            Q_q=np.zeros(7), Q_p=c["Q_p"], Q_F=np.zeros(6),
                            force_axes=np.zeros(6, dtype=bool), Q_s=c["Q_s"],
                            sdot_ref=1.0 / r.duration_s, sdot_min=0.0,
                            sdot_max=max(spec.sdot_max, 2.0 / r.duration_s),
                            tcp_speed_max=float("inf"))

    def _spiral_spec(self, i: int, r: Reaction) -> MpSpec:
        # The hybrid preset's numbers taken as world axes: the spiral presses along world -z.
        h = PRESETS["hybrid_force_motion"]
        spec = self._specs[i]
        return spec.replace(name=f"{spec.name}/spiral", s_start=0.0, s_end=1.0,
                            Q_q=np.zeros(7), Q_p=np.array(h["Q_p"]), Q_F=np.array(h["Q_F"]),
                            force_axes=np.array([False, False, True, False, False, False]),
                            Q_s=h["Q_s"], sdot_ref=1.0 / r.duration_s, sdot_min=0.0,
                            sdot_max=max(spec.sdot_max, 2.0 / r.duration_s))


# --------------------------------------------------------------------------------------------
# References of the reaction MPs (built from the current TCP pose)
# --------------------------------------------------------------------------------------------


def _pose_parts(pose) -> tuple[np.ndarray, np.ndarray]:
    pose = np.asarray(pose, dtype=float).reshape(-1)
    if pose.shape != (7,) or not np.all(np.isfinite(pose)):
        raise ValueError(f"a TCP pose is 7 finite numbers [x, y, z, qw, qx, qy, qz], got {pose}")
    quat = pose[3:] / np.linalg.norm(pose[3:])
    return pose[:3], quat


def lift_reference(pose, distance: float, grid: int = 21) -> TabulatedPathReference:
    """A straight line from ``pose`` up (world +z) by ``distance``, orientation held.

    Args:
        pose: (7,) TCP pose ``[x, y, z, qw, qx, qy, qz]``.
        distance: the lift (m).
        grid: samples of the table.

    Returns:
        A one-MP :class:`TabulatedPathReference` over ``s in [0, 1]`` (pose objective only).
    """
    p0, quat = _pose_parts(pose)
    s = np.linspace(0.0, 1.0, grid)
    up = np.array([0.0, 0.0, distance])
    table = MpTable(p=p0 + s[:, None] * up, dp=np.tile(up, (grid, 1)),
                    quat=np.tile(quat, (grid, 1)), omega=np.zeros((grid, 3)))
    return TabulatedPathReference([0.0, 1.0], [table])


def spiral_reference(pose, reaction: Reaction, samples_per_turn: int = 48
                     ) -> TabulatedPathReference:
    """An Archimedean spiral search around the TCP position, pressing down.

    ``r = a theta`` with ``a = pitch / (2 pi)`` and ``theta = theta_max s_loc`` up to
    ``r = spiral_radius`` in the world xy plane at the current height (world z is force
    controlled); orientation held; wrench reference ``f_z = -spiral_force`` (docs/architecture.md
    §3).

    Args:
        pose: (7,) TCP pose at the start.
        reaction: the ``spiral`` reaction (radius, pitch, force).
        samples_per_turn: table resolution.

    Returns:
        A one-MP :class:`TabulatedPathReference` over ``s in [0, 1]`` (pose and wrench).
    """
    p0, quat = _pose_parts(pose)
    a = reaction.spiral_pitch / (2.0 * np.pi)
    theta_max = reaction.spiral_radius / a
    turns = theta_max / (2.0 * np.pi)
    grid = max(int(np.ceil(turns * samples_per_turn)) + 1, 21)
    theta = np.linspace(0.0, theta_max, grid)
    c, sn = np.cos(theta), np.sin(theta)
    r = a * theta
    p = p0 + np.stack([r * c, r * sn, np.zeros(grid)], axis=1)
    # dp/ds_loc = dp/dtheta * theta_max.
    dp = theta_max * np.stack([a * c - r * sn, a * sn + r * c, np.zeros(grid)], axis=1)
    wrench = np.zeros((grid, 6))
    wrench[:, 2] = -reaction.spiral_force
    table = MpTable(p=p, dp=dp, quat=np.tile(quat, (grid, 1)), omega=np.zeros((grid, 3)),
                    wrench=wrench, dwrench=np.zeros((grid, 6)))
    return TabulatedPathReference([0.0, 1.0], [table])


__all__ = ["PORT_TCP_POSE", "TaskSequencer", "SequencerState", "ActiveReaction", "Mode",
           "lift_reference", "spiral_reference"]
