"""The TaskSequencer LeafSystem: runs a task's MP sequence (paper §II-E) and its error reactions.

Inputs ``progress``, ``wrench_estimate``, ``tcp_pose`` and ``path_reference``, outputs
``mp_window`` and ``task_status`` (names from :mod:`mpic_drake.messages`). How the MPC reads the
window, the transitions (on progress, early, success) and the reactions: docs/architecture.md
§4.2 and §4.4. All per-run state is one immutable :class:`SequencerState` in the Context; the
step from one state to the next is :class:`~mpic_drake.sequencer.logic.SequencerLogic`.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from mpic_drake.messages import (
    PORT_MP_WINDOW,
    PORT_PATH_REFERENCE,
    PORT_PROGRESS,
    PORT_TASK_STATUS,
    PORT_TCP_POSE,
    PORT_WRENCH_ESTIMATE,
    PathReference,
    TaskStatus,
)
from mpic_drake.sequencer.logic import STALL_S, STALL_WINDOW, SequencerLogic
from mpic_drake.sequencer.state import Mode, SequencerState
from mpic_drake.task.schema import Task


class TaskSequencer(LeafSystem):
    """Sequences a :class:`~mpic_drake.task.schema.Task` for the MPC (docs/architecture.md §4.2).

    Input ports:
        progress (3): ``[s, sdot, sddot]`` from the MPC.
        wrench_estimate (6): the wrench the robot exerts, world axes (docs/architecture.md §3;
            pressing down reads ``f_z < 0``).
        tcp_pose (7): ``[x, y, z, qw, qx, qy, qz]`` of the TCP in world; needed only by
            position thresholds and by the reactions built from the current pose
            (``retreat_up``, ``spiral``).
        path_reference (abstract, :class:`~mpic_drake.messages.PathReference`): the task's
            reference, the one the MPC tracks; needed only by thresholds in the ``goal`` frame.

    Output ports:
        mp_window (:class:`~mpic_drake.messages.MpWindow`): a new object only when something
            changed, otherwise the very same one (the MPC may cache by identity).
        task_status (:class:`~mpic_drake.messages.TaskStatus`): ``time`` is that of the last
            event.

    Periodic at the MPC's rate; the outputs are computed from the state (no direct
    feedthrough).

    Args:
        task: the validated task.
        period: update period (s), the MPC's cycle.
        end_tolerance: ``s`` within this of the end of the task (or of a reaction's path, or of
            the MP start a ``retreat_path`` goes back to) counts as reached.
        boundary_tolerance: ``s >= s_{i+1} - boundary_tolerance`` ends MP ``i`` on progress.
        fault_timeout_s: how long a non-finite wrench estimate (or TCP pose) may last before
            the task fails, holding. While it lasts nothing moves the task on: no threshold is
            met, no transition or reaction starts, and the task never succeeds; the force
            limits of the error conditions count it as violated (docs/architecture.md §4.2).
            The controller holds position meanwhile
            (:class:`~mpic_drake.mpc.controller.MpicPfController`).
        stall_window, stall_s: an MP whose ``s`` has stood within ``stall_window`` of its end
            for ``stall_s`` without reaching it ends as if it had, with a jump to the end
            (:data:`~mpic_drake.sequencer.logic.STALL_WINDOW`, ``STALL_S``).
    """

    def __init__(self, task: Task, period: float = 0.01, end_tolerance: float = 1e-3,
                 boundary_tolerance: float = 1e-9, fault_timeout_s: float = 0.5,
                 stall_window: float = STALL_WINDOW, stall_s: float = STALL_S):
        super().__init__()
        self._logic = SequencerLogic(task, end_tolerance, boundary_tolerance, fault_timeout_s,
                                     stall_window, stall_s)
        self._declare_ports(float(period))

    def _declare_ports(self, period: float) -> None:
        self._progress_port = self.DeclareVectorInputPort(PORT_PROGRESS, 3)
        self._wrench_port = self.DeclareVectorInputPort(PORT_WRENCH_ESTIMATE, 6)
        self._pose_port = self.DeclareVectorInputPort(PORT_TCP_POSE, 7)
        self._reference_port = self.DeclareAbstractInputPort(
            PORT_PATH_REFERENCE, AbstractValue.Make(PathReference()))
        self._state_index = self.DeclareAbstractState(AbstractValue.Make(self._initial(0.0)))
        ticket = {self.abstract_state_ticket(self._state_index)}
        self._window_port = self.DeclareAbstractOutputPort(
            PORT_MP_WINDOW, lambda: AbstractValue.Make(self._logic.base_window), self._calc_window,
            prerequisites_of_calc=ticket)
        self._status_port = self.DeclareAbstractOutputPort(
            PORT_TASK_STATUS, lambda: AbstractValue.Make(TaskStatus()), self._calc_status,
            prerequisites_of_calc=ticket)
        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(period, 0.0, self._update)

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
        return self._logic.task

    def get_state(self, context) -> SequencerState:
        """The sequencer's state in ``context`` (for logs and tests)."""
        return context.get_abstract_state(self._state_index).get_value()

    # -- framework callbacks --------------------------------------------------------------

    def _initial(self, t: float) -> SequencerState:
        return self._logic.initial(t)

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
        new = self._logic.step(context.get_time(), old, s, wrench, pose, reference)
        if new is not old:
            state.get_mutable_abstract_state(self._state_index).set_value(new)

    def step(self, t: float, old: SequencerState, s: float, wrench: np.ndarray,
             pose: np.ndarray | None, reference: PathReference | None = None
             ) -> SequencerState:
        """One update, pure (:meth:`SequencerLogic.step`): the new state from the old one."""
        return self._logic.step(t, old, s, wrench, pose, reference)



__all__ = ["TaskSequencer", "SequencerState", "Mode"]
