"""The sequencer's logic, pure: a :class:`SequencerState` and the inputs in, a new state out.

:class:`SequencerLogic` is what :class:`~mpic_drake.sequencer.system.TaskSequencer` runs at every
update: the transitions (on progress, early, success), the error conditions and their reactions,
faults, the contact checks, the searches and the relocation (docs/architecture.md §4.2). It
holds only what the task defines; everything that changes during a run is the immutable
:class:`SequencerState`, which the LeafSystem keeps in its Context.
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np

from mpic_drake.messages import MpWindow, PathReference, TaskState, TaskStatus
from mpic_drake.sequencer.conditions import (
    DWELL_SLACK,
    PATH_PROGRESS_SAMPLES_PER_STEP,
    MpConditions,
    error_fired,
    input_fault,
    mp_goals,
    no_reference_error,
    plan_ahead,
    require_pose,
    tcp_path_progress,
)
from mpic_drake.sequencer.reactions import (
    ActiveReaction,
    gated_window,
    reaction_window,
)
from mpic_drake.sequencer.relocation import (
    ENTRY_BLEND_S,
    EntryBlend,
    RelocatedPathReference,
    axes_mask,
    format_mm,
    offsets_of,
    rebased,
    relocate,
    without_entry,
)
from mpic_drake.sequencer.state import Mode, SequencerState
from mpic_drake.task.schema import ControlStrategy, ErrorCondition, Task
from mpic_drake.task.to_spec import resolve_strategy, to_mp_specs, tool_map
from mpic_drake.task.validation import validate_task

#: An MP whose ``s`` stands within this of its end (global progress) for :data:`STALL_S`
#: without reaching it ends as if it had, ``s`` jumping to the end (eq. (12)). The MPC can
#: stall there: where the next MP controls a force its reference starts at the demonstrated
#: force, but the model's force state changes only in force-controlled knots, so every knot
#: that crosses the boundary brings a force error at once, and each cycle's plan crosses it
#: later (measured: an approach that met the board at 1.3 N, under its 3 N threshold, stood at
#: s = 0.4988 for 20 s, then lunged; docs/architecture.md §8.5).
STALL_WINDOW = 2e-3
#: How long ``s`` must stand in :data:`STALL_WINDOW` (s): over ten MPC cycles, and long after an
#: MP moving at its nominal speed has crossed it.
STALL_S = 0.5


class SequencerLogic:
    """The step function of the sequencer (docs/architecture.md §4.2); the arguments as
    :class:`~mpic_drake.sequencer.system.TaskSequencer`'s.

    Args:
        task: the task (validated here, and copied: later edits of the caller's do not leak in).
        end_tolerance: ``s`` within this of the end of the task (or of a reaction's path, or of
            the MP start a ``retreat_path`` goes back to) counts as reached.
        boundary_tolerance: ``s >= s_{i+1} - boundary_tolerance`` ends MP ``i`` on progress.
        fault_timeout_s: how long unusable inputs may last before the task fails, holding.
        stall_window, stall_s: an MP whose ``s`` has stood within ``stall_window`` of its end
            for ``stall_s`` without reaching it ends as if it had, with a jump to the end
            (:data:`STALL_WINDOW`, :data:`STALL_S`).
    """

    def __init__(self, task: Task, end_tolerance: float = 1e-3,
                 boundary_tolerance: float = 1e-9, fault_timeout_s: float = 0.5,
                 stall_window: float = STALL_WINDOW, stall_s: float = STALL_S):
        if not fault_timeout_s > 0:
            raise ValueError(f"TaskSequencer: fault_timeout_s must be > 0, got "
                             f"{float(fault_timeout_s)}")
        self._fault_timeout = float(fault_timeout_s)
        task = validate_task(copy.deepcopy(task))
        self._task = task
        self._end_tol = float(end_tolerance)
        self._boundary_tol = float(boundary_tolerance)
        self._stall_window = float(stall_window)
        self._stall_s = float(stall_s)
        self._axes = tool_map(task)
        mps = task.mps()
        self._names = [mp.name for mp in mps]
        self._last = len(mps) - 1
        self._specs = to_mp_specs(task)
        self._b = task.boundaries()
        self._base = MpWindow(self._b, self._specs)
        self._skill_first = [task.skill_first_mp(i) for i in range(len(mps))]
        self._conditions = [MpConditions.compile(mp, self._axes) for mp in mps]
        self._cartesian = resolve_strategy(ControlStrategy(preset="cartesian_motion"), self._axes)
        self._goal_mps = [i for i, c in enumerate(self._conditions) if c.goal_relative]
        self._gated = {i: gated_window(self._b, self._specs, i)
                       for i, c in enumerate(self._conditions)
                       if c.missed is not None and i < self._last}

    @property
    def task(self) -> Task:
        return self._task

    @property
    def base_window(self) -> MpWindow:
        """The task's window as published before the first update."""
        return self._base

    def initial(self, t: float) -> SequencerState:
        """The state at the start of a run at time ``t``."""
        status = TaskStatus(TaskState.RUNNING, 0, self._names[0], "start", t)
        return SequencerState(Mode.NOMINAL, 0, t, self._gated.get(0, self._base), status,
                              float(self._b[0]), t, None, None, None, (0,) * len(self._names))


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
        if old.jump_to is not None:  # a pending jump: made once s is closer to its target
            if abs(s - old.jump_to) < abs(s - old.jump_from) or old.jump_from == old.jump_to:
                state = old.replace(jump_from=None, jump_to=None)
            else:
                s = old.jump_to
        violated = self._conditions[state.active].violated_since(state.violated, t, wrench,
                                                                 self._axes)
        if violated != state.violated:
            state = state.replace(violated=violated)
        fault = input_fault(wrench, pose)
        if fault:
            return self._step_fault(t, state, fault)
        if state.fault_since is not None:
            state = state.replace(fault_since=None,
                                  status=dataclasses.replace(state.status, fault=""))
        if state.relocated is not None and reference is not None:
            moved = rebased(state.relocated, reference)  # a new goal input: the same offsets
            if moved is not state.relocated:
                window = (state.window.with_changes(reference=moved)
                          if state.window.reference is state.relocated else state.window)
                state = state.replace(relocated=moved, window=window)
        entry = getattr(state.relocated, "entry", None)
        if entry is not None and s >= entry.s1:
            # Passed: the blend weighs nothing from here on, and a reference without one is
            # interpolated in the MPC's compiled linearisation (not sampled in Python).
            plain = without_entry(state.relocated)
            if not np.any(plain.offsets):  # nothing moved: the task's own reference again
                plain = None
            window = (state.window.with_changes(reference=plain)
                      if state.window.reference is state.relocated else state.window)
            state = state.replace(relocated=plain, window=window)
        if state.mode == Mode.REACTION:
            return self._step_reaction(t, state, s, wrench, pose, reference)
        return self._step_nominal(t, state, s, wrench, pose, reference)

    def _step_fault(self, t, state, fault: str) -> SequencerState:
        """Unusable inputs: nothing moves the task on (a threshold's dwell restarts); after
        ``fault_timeout_s`` the task fails, holding."""
        since = t if state.fault_since is None else state.fault_since
        if t - since >= self._fault_timeout - DWELL_SLACK:
            return self._fail(t, state, f"MP '{state.status.active_mp_name}': {fault} for "
                              f"{t - since:.2f} s (fault timeout {self._fault_timeout:g} s) "
                              "-> hold")
        if state.fault_since is None:
            return state.replace(fault_since=t, met_since=(),
                                 status=dataclasses.replace(state.status, fault=fault))
        return state

    def _fired(self, k: int, err: ErrorCondition, t, state, wrench, s=None,
               path_s=None) -> str:
        return error_fired(err, self._axes, t, wrench, entry_time=state.entry_time,
                           anchor_t=state.anchor_t, anchor_s=state.anchor_s,
                           violated_since=state.violated[k], s=s, path_s=path_s,
                           lead_max=self._lead_max(state.active, err))

    def _lead_max(self, i: int, err: ErrorCondition) -> float:
        """How far the plan's ``s`` may run ahead of the TCP in MP ``i`` before ``err``, a
        ``stuck`` condition, fires: the progress of ``err.limit`` seconds at the MP's path
        speed."""
        return abs(self._specs[i].sdot_ref) * err.limit

    def _track_path(self, state, s, pose, reference, min_progress: float):
        """The TCP's own progress along the active MP's path (stuck detection,
        :func:`~mpic_drake.sequencer.conditions.tcp_path_progress`): the state with its
        nearest reference point, and how far it has reached (None without a TCP pose or a
        reference to measure it on)."""
        if pose is None or reference is None:
            return state, None
        near, reached = tcp_path_progress(
            self._task_reference(state, reference, state.active), min(state.path_near, s), s,
            np.asarray(pose)[:3], min_progress / PATH_PROGRESS_SAMPLES_PER_STEP)
        return state.replace(path_near=near), reached

    def _task_reference(self, state, reference, i: int) -> PathReference:
        """The reference MP ``i``'s conditions read: the input, relocated if features were
        found; an error if the input is not connected."""
        if reference is None:
            raise no_reference_error(self._names[i])
        return state.relocated if state.relocated is not None else reference

    def _task_window(self, state, active: int, **changes) -> MpWindow:
        """The task's window for MP ``active`` with ``changes``, on the relocated reference if
        any (gated while MP ``active`` has a ``missed`` condition:
        :func:`~mpic_drake.sequencer.reactions.gated_window`)."""
        base = self._gated.get(active, self._base)
        return base.with_changes(reference=state.relocated, active=active, **changes)

    def _contact_fired(self, k: int, cond: MpConditions, state, s, wrench, pose,
                       reference) -> str:
        """``no_contact`` condition ``k``: the TCP past the reference without contact."""
        sample = self._task_reference(state, reference, state.active).evaluate(np.array([s]))
        if not sample.has_pose[0]:
            return ""
        position = require_pose(pose, f"the no_contact condition of MP '{cond.name}'")[:3]
        return cond.contact[k].fired(wrench, position, sample.p[0])

    def _step_nominal(self, t, state, s, wrench, pose, reference):
        i = state.active
        cond = self._conditions[i]
        # Stuck bookkeeping: the last time s advanced by min_progress, and the TCP's own
        # progress along the path (which the plan's s must not leave too far behind).
        path_s = None
        if cond.min_progress is not None:
            if s - state.anchor_s >= cond.min_progress:
                state = state.replace(anchor_s=s, anchor_t=t)
            state, path_s = self._track_path(state, s, pose, reference, cond.min_progress)
        if cond.expects_contact and not state.contact_seen and cond.in_contact(wrench):
            state = state.replace(contact_seen=True)
        state, goal = self._goal(state, reference, i)
        for k, err in enumerate(cond.errors):
            if not cond.applies(k, wrench, pose, goal):
                continue
            if cond.contact and cond.contact[k] is not None:
                why = self._contact_fired(k, cond, state, s, wrench, pose, reference)
            else:
                why = self._fired(k, err, t, state, wrench, s, path_s)
            if why:
                ahead = err.kind == "stuck" and plan_ahead(s, path_s, self._lead_max(i, err))
                return self._react(t, state, s, err, f"MP '{cond.name}': {why}", pose,
                                   s_path=path_s if ahead else None, wrench=wrench)
        since = cond.met_since(state.met_since, t, wrench, pose, goal)
        if cond.expects_contact and not state.contact_seen:
            since = (None,) * len(since)  # contact expected: a threshold counts once touched
        if since != state.met_since:
            state = state.replace(met_since=since)
        met = cond.met(since, t)
        end = float(self._b[i + 1])
        reached = (s >= 1.0 - self._end_tol) if i == self._last else (
            s >= end - self._boundary_tol)
        state, stalled = self._stall(t, state, s, end, reached)
        # A threshold met in the step where s also reaches the boundary is an ordinary transition
        # on progress: there is nothing to skip, so no jump (a jump from s >= end back to end
        # would never be seen as made, and would hold the conditions at the boundary).
        if not reached and (met or not stalled):  # a met threshold beats a stall as a reason
            return self._early_end(t, state, s, met, pose, reference, wrench)
        if cond.missed is not None and not met:
            return self._react(t, state, s, cond.missed,
                               f"MP '{cond.name}': span ended without a threshold met", pose,
                               wrench=wrench)
        if cond.expects_contact and not state.contact_seen:
            k = next(k for k, c in enumerate(cond.contact) if c is not None)
            return self._react(t, state, s, cond.errors[k], f"MP '{cond.name}': no contact: "
                               f"the span ended without |f| >= {cond.contact[k].contact_force:g}"
                               " N", pose, wrench=wrench)
        if stalled:
            why = (f"MP '{cond.name}': progress stalled at s = {s:.4f}, {end - s:.4f} before "
                   f"its end, for {self._stall_s:g} s")
            if i == self._last:
                return self._finish(t, state, why, s_reset=1.0)
            state = self._bumpless(state, reference, i + 1, end, wrench)
            window = self._task_window(state, active=i + 1, epoch=state.window.epoch + 1,
                                       s_reset=end)
            return self._enter(t, state, i + 1, f"{why}: s jumps to {end:g}", window,
                               jump=(s, end))
        if i == self._last:
            return self._finish(t, state, f"MP '{cond.name}': progress reached s = {s:.4f}")
        state = self._bumpless(state, reference, i + 1, end, wrench)
        window = self._task_window(state, active=i + 1, epoch=state.window.epoch)
        return self._enter(t, state, i + 1, f"MP '{cond.name}': progress reached s_{i + 1} = "
                           f"{end:g}", window)

    def _stall(self, t, state, s: float, end: float, reached: bool):
        """``(state, stalled)``: the stall bookkeeping of :data:`STALL_WINDOW` updated, and
        whether ``s`` has now stood in it for :data:`STALL_S`."""
        if reached or s < end - self._stall_window:
            return (state if state.near_end_since is None
                    else state.replace(near_end_since=None)), False
        if state.near_end_since is None:
            return state.replace(near_end_since=t), False
        return state, t - state.near_end_since >= self._stall_s

    def _relocated(self, state, reference, origin: int, i: int, s: float, mask: np.ndarray,
                   pose) -> tuple[SequencerState | None, str]:
        """``state`` with the MPs from ``i`` on moved along the world axes of ``mask`` so that
        the task's reference at ``s`` (MP ``i`` goes on there) lies at the TCP: the feature
        is where the TCP found it (:mod:`~mpic_drake.sequencer.relocation`). Also the text
        that says so. None (and why) for an offset beyond MP ``origin``'s ``relocate_max``:
        what was found is not the feature.

        In the other axes MP ``i`` starts at the TCP too, joining its own path over
        :data:`~mpic_drake.sequencer.relocation.ENTRY_BLEND_S` at its ``sdot_ref``
        (:class:`~mpic_drake.sequencer.relocation.EntryBlend`)."""
        current = without_entry(self._task_reference(state, reference, i))
        sample = current.evaluate(np.array([s]))
        tcp = require_pose(pose, "relocate")[:3]
        delta = mask * (tcp - sample.p[0])
        limit = self._task.mps()[origin].conditions.relocate_max
        if np.linalg.norm(delta) > limit:
            return None, (f"not relocated: the TCP is {1e3 * np.linalg.norm(delta):.1f} mm from "
                          f"where MP '{self._names[i]}' goes on (relocate_max "
                          f"{1e3 * limit:g} mm) -> hold")
        rest = (1.0 - mask) * (tcp - sample.p[0]) + 0.0  # + 0.0: no -0.0 in the text
        entry = None
        s1 = self._entry_end(i, s)
        if sample.has_pose[0] and np.any(rest != 0.0) and s1 > s:
            entry = EntryBlend(i, float(s), s1, tuple(float(v) for v in rest))
        moved = relocate(reference, state.relocated, i, delta, entry)
        text = f", MPs from '{self._names[i]}' on moved by {format_mm(delta)}"
        if entry is not None:
            text += f", MP '{self._names[i]}' starts at the TCP, {format_mm(rest)} off its path"
        return state.replace(relocated=moved), text

    def _entry_end(self, i: int, s0: float) -> float:
        """Where an entry blend of MP ``i`` that starts at ``s0`` ends: after
        :data:`~mpic_drake.sequencer.relocation.ENTRY_BLEND_S` at its ``sdot_ref``, at most at
        the MP's end."""
        return min(float(s0) + ENTRY_BLEND_S * self._specs[i].sdot_ref, float(self._b[i + 1]))

    def _bumpless(self, state, reference, i: int, s0: float, wrench) -> SequencerState:
        """``state`` with MP ``i``'s wrench reference blended, on its force-controlled axes,
        from the contact force measured as it starts at ``s0`` to the demonstrated one over
        :data:`~mpic_drake.sequencer.relocation.ENTRY_BLEND_S` at its ``sdot_ref`` (the
        entry's :class:`~mpic_drake.sequencer.relocation.EntryBlend`, joined to a position
        blend of the same MP; docs/architecture.md §4.2), if its strategy asks for it
        (``force_entry: blend``). ``state`` itself for another MP, an MP without force control,
        without a finite estimate or without a reference."""
        spec = self._specs[i]
        axes = np.asarray(spec.force_axes, dtype=bool)
        if (self._task.mps()[i].strategy.force_entry != "blend" or reference is None
                or not axes.any() or wrench is None
                or not np.all(np.isfinite(wrench))):
            return state
        current = self._task_reference(state, reference, i)
        sample = current.evaluate(np.array([s0]))
        if not sample.has_wrench[0]:
            return state
        s1 = self._entry_end(i, s0)
        if not s1 > s0:
            return state
        dW = np.where(axes, np.asarray(wrench, dtype=float) - sample.wrench[0], 0.0) + 0.0
        old = current.entry if isinstance(current, RelocatedPathReference) else None
        if old is not None and old.mp == i:
            entry = dataclasses.replace(old, wrench=tuple(float(v) for v in dW))
        else:
            entry = EntryBlend(i, float(s0), s1, (0.0, 0.0, 0.0), tuple(float(v) for v in dW))
        base = current.base if isinstance(current, RelocatedPathReference) else current
        moved = RelocatedPathReference(base, offsets_of(current, base.num_mps), entry)
        return state.replace(relocated=moved)

    def _goal(self, state, reference, i: int) -> tuple[SequencerState, np.ndarray | None]:
        """MP ``i``'s goal position, if a threshold of it needs one (else None), from the task's
        reference (relocated, if so), and ``state`` with the goal memo of that reference."""
        if i not in self._goal_mps:
            return state, None
        current = self._task_reference(state, reference, i)
        if state.goals is None or state.goals[0] is not current:
            state = state.replace(goals=(current, mp_goals(current, self._b, self._goal_mps,
                                                           self._names)))
        return state, state.goals[1][i]

    def _early_end(self, t, state, s, met: list[str], pose, reference, wrench=None
                   ) -> SequencerState:
        """Before the MP's end: the next MP early (a threshold met, or the MP's duration over),
        with a progress jump to its start (eq. (12)); else ``state``. A threshold's end
        relocates the MPs after it so that the next one starts at the TCP (``relocate``)."""
        i = state.active
        cond = self._conditions[i]
        duration = cond.duration_s
        if not (met or (duration is not None and t - state.entry_time >= duration)):
            return state
        why = f"threshold {met[0]} met" if met else f"duration {duration:g} s over"
        if i == self._last:
            return self._finish(t, state, f"MP '{cond.name}': {why} at s = {s:.4f} (early)",
                                s_reset=1.0)
        end = float(self._b[i + 1])
        if met and cond.relocate is not None:
            moved, text = self._relocated(state, reference, i, i + 1, end, cond.relocate, pose)
            if moved is None:
                return self._fail(t, state, f"MP '{cond.name}': {why} at s = {s:.4f}, {text}")
            state, why = moved, why + text
        state = self._bumpless(state, reference, i + 1, end, wrench)
        window = self._task_window(state, active=i + 1, epoch=state.window.epoch + 1,
                                   s_reset=end)
        return self._enter(t, state, i + 1, f"MP '{cond.name}': {why} at s = {s:.4f}: early "
                           f"transition, s jumps to {end:g}", window, jump=(s, end))

    def _step_reaction(self, t, state, s, wrench, pose, reference):
        r = state.reaction
        spec = r.reaction
        origin = self._conditions[r.origin]
        label = f"{spec.kind} after MP '{origin.name}'"
        if t - r.start_time > spec.timeout_s:
            return self._fail(t, state, f"{label}: not finished after {spec.timeout_s:g} s")
        if spec.kind in ("spiral", "probe"):  # into the workpiece: the MP's force limits hold
            state, goal = self._goal(state, reference, r.origin)
            for k, err in enumerate(origin.errors):
                if err.kind == "force_exceeded" and origin.applies(k, wrench, pose, goal):
                    why = self._fired(k, err, t, state, wrench)
                    if why:
                        return self._fail(t, state, f"{label}: {why}")
            if spec.kind == "probe":
                return self._step_probe(t, state, s, wrench, pose, reference, label)
            return self._step_spiral(t, state, s, wrench, pose, reference, label)
        if spec.kind == "retreat_path":
            start = float(self._b[r.origin])
            if s <= start + self._end_tol:
                return self._restart(t, state, r.origin, f"{label}: back at s = {start:g}, "
                                     "MP restarts", s)
            return state
        # retreat_up
        if s >= 1.0 - self._end_tol:
            return self._fail(t, state, f"{label}: lifted by {spec.distance:g} m, holding")
        return state

    def _step_probe(self, t, state, s, wrench, pose, reference, label: str) -> SequencerState:
        """The probe for a contact the MP missed: the MP's thresholds met (for their dwell)
        start the next MP at its start; the probe's end without one fails the task (the MP's
        force limits are checked by :meth:`_step_reaction`)."""
        r = state.reaction
        origin = self._conditions[r.origin]
        state, goal = self._goal(state, reference, r.origin)
        since = origin.met_since(state.met_since, t, wrench, pose, goal)
        if since != state.met_since:
            state = state.replace(met_since=since)
        met = origin.met(since, t)
        if met and r.origin == self._last:
            return self._finish(t, state, f"{label}: threshold {met[0]} met", s_reset=1.0)
        if met:
            i, end = r.origin + 1, float(self._b[r.origin + 1])
            window = self._task_window(state, active=i, epoch=state.window.epoch + 1,
                                       s_reset=end)
            return self._enter(t, state, i, f"{label}: threshold {met[0]} met, MP "
                               f"'{self._names[i]}' starts", window, jump=(s, end))
        if s >= 1.0 - self._end_tol:
            return self._fail(t, state, f"{label}: no contact within {r.reaction.distance:g} m, "
                              "holding")
        return state

    def _step_spiral(self, t, state, s, wrench, pose, reference, label: str) -> SequencerState:
        """The spiral search: found when the TCP drops by ``spiral_depth``; the MP resumes at
        the ``s`` of the error, or the next MP starts if that was the MP's end (a ``missed``
        condition); with ``relocate`` the MPs from there on move by the search's offset.
        Failed at the spiral's end.

        During the press at the centre the drop is measured from the highest z at which the
        tool pressed on a surface (``ActiveReaction.z_contact``); before such a contact, and
        without one, from where the tool is at the press's end.

        A press-through started because the plan's ``s`` had run ahead of the TCP
        (``ActiveReaction.s_path``) is found once the TCP has advanced ``spiral_depth`` along
        its path beyond where it stood: a plug that the falling force reference had let the
        latch push back, and that the press brings down onto the latch again, has dropped
        but not passed it. It resumes where the TCP is on its path; a relocating search (the
        feature found elsewhere) resumes where the TCP stood on its path when the search began,
        not at the plan's ``s``, whose reference would lie deeper and whose force reference
        further on (a 3.5 mm plug resumed 5.2 mm behind its reference was driven into the
        socket with 1.41 times its bound)."""
        r = state.reaction
        spec = r.reaction
        p = require_pose(pose, "the spiral search")[:3]
        z = float(p[2])
        if t - r.start_time < spec.spiral_press_s - DWELL_SLACK:  # pressing at the centre
            f_down = -float(wrench[2]) if np.all(np.isfinite(wrench)) else 0.0
            if f_down >= 0.5 * spec.spiral_force and (
                    r.z_contact is None or z > r.z_contact - spec.spiral_depth):
                top = z if r.z_contact is None else max(r.z_contact, z)
                r = dataclasses.replace(r, z_contact=top, z_start=top)
            elif r.z_contact is None:
                r = dataclasses.replace(r, z_start=z)
            state = state.replace(reaction=r)
            if r.z_contact is None:
                return state
        advanced = None
        if r.s_path is not None and reference is not None:
            along = self._task_reference(state, reference, r.origin)
            _, advanced = tcp_path_progress(along, r.s_path, r.s_error, p, 1e-4)
            ends = along.evaluate(np.array([r.s_path, advanced])).p
            moved = float(np.linalg.norm(ends[1] - ends[0]))
        else:
            moved = r.z_start - z
        dropped = moved >= spec.spiral_depth
        since = (t if r.dropped_since is None else r.dropped_since) if dropped else None
        if since != r.dropped_since:
            state = state.replace(reaction=dataclasses.replace(r, dropped_since=since))
        if dropped and t - since >= spec.spiral_found_dwell_s - DWELL_SLACK:
            end = float(self._b[r.origin + 1])
            after = r.s_error >= end - self._boundary_tol  # the MP had ended: the next one
            i, s_to = (r.origin + 1, end) if after else (r.origin, r.s_error)
            where = ""
            if advanced is None:
                found = f"{label}: found (TCP dropped {moved:.4f} m)"
            else:  # the plan had run ahead of the TCP: resume where the TCP is on its path
                found = f"{label}: found (the TCP advanced {moved:.4f} m along its path)"
                if not after and not spec.relocate:
                    s_to = advanced
                    where = f", where the TCP is on its path (the error at s = {r.s_error:.4f})"
                elif not after:  # found elsewhere: from where the TCP stood on its path
                    s_to = r.s_path
                    where = f", where the TCP stood on its path (the error at s = {r.s_error:.4f})"
            if after and r.origin == self._last:
                return self._finish(t, state, f"{found}, task done", s_reset=1.0)
            if spec.relocate:
                moved, text = self._relocated(state, reference, r.origin, i, s_to,
                                              axes_mask("xy"), pose)
                if moved is None:
                    return self._fail(t, state, f"{found}, {text}")
                state, found = moved, found + text
            window = self._task_window(state, active=i, epoch=state.window.epoch + 1,
                                       s_reset=s_to)
            goes_on = (f"MP '{self._names[i]}' starts" if after else
                       f"MP resumes at s = {s_to:.4f}{where}")
            return self._enter(t, state, i, f"{found}, {goes_on}", window, jump=(s, s_to))
        if s >= 1.0 - self._end_tol:
            return self._fail(t, state, f"{label}: nothing found within "
                              f"{spec.spiral_radius:g} m")
        return state

    # -- transitions -----------------------------------------------------------------------

    def _enter(self, t, state, i, reason, window, jump=None, mode=Mode.NOMINAL,
               reaction=None, name=None) -> SequencerState:
        s_anchor = max(jump[1] if jump is not None else float(self._b[i]), float(self._b[i]))
        status = TaskStatus(TaskState.RUNNING, i, name or self._names[i], reason, t,
                            reaction="" if reaction is None else reaction.reaction.kind)
        return state.replace(
            mode=mode, active=i, entry_time=t, window=window, status=status,
            anchor_s=s_anchor, anchor_t=t, path_near=s_anchor,
            jump_from=None if jump is None else jump[0],
            jump_to=None if jump is None else jump[1],
            reaction=reaction, met_since=(), violated=(), contact_seen=False,
            near_end_since=None)

    def _finish(self, t, state, reason, s_reset=None) -> SequencerState:
        last = self._last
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
        window = self._task_window(state, active=i, epoch=state.window.epoch + 1,
                                   s_reset=start)
        return self._enter(t, state, i, reason, window, jump=(s, start))

    def _react(self, t, state, s, err: ErrorCondition, why: str, pose,
               s_path: float | None = None, wrench=None) -> SequencerState:
        """Error condition ``err`` fired in the active MP: its reaction starts (or the task
        fails: ``hold``, or no retries left). ``s_path``: the TCP's progress along its path
        when the plan's ``s`` had run ahead of it (:class:`ActiveReaction`); ``wrench``: the
        wrench estimate now (a spiral's force ramp starts from it)."""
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
        z, p, jump = 0.0, None, None  # retreat_path: back along the path, no jump
        if r.kind != "retreat_path":  # retreat_up, spiral: from the current pose, s = 0
            pose = require_pose(pose, f"the reaction '{r.kind}'")
            z, p, jump = float(pose[2]), tuple(float(v) for v in pose[:3]), (s, 0.0)
        window = reaction_window(r, i, self._b, self._specs, state.window.epoch + 1, pose,
                                 self._cartesian, task_reference=state.relocated,
                                 wrench=wrench)
        active = ActiveReaction(r, i, t, s, z, p, s_path=s_path)
        return self._enter(t, state, i, reason, window, jump=jump, mode=Mode.REACTION,
                           reaction=active, name=f"{self._names[i]}/{r.kind}")


__all__ = ["SequencerLogic"]
