"""The sequencer's state in the Context: one immutable :class:`SequencerState` (a new one at
every change) and its :class:`Mode` (docs/architecture.md §4.2)."""

from __future__ import annotations

import dataclasses
import enum
from dataclasses import dataclass

import numpy as np

from mpic_drake.messages import MpWindow, PathReference, TaskStatus
from mpic_drake.sequencer.reactions import ActiveReaction
from mpic_drake.sequencer.relocation import RelocatedPathReference


class Mode(str, enum.Enum):
    """What the sequencer is doing."""

    NOMINAL = "nominal"  # an MP of the task is active
    REACTION = "reaction"  # a reaction motion (retreat_path, retreat_up, spiral) runs
    DONE = "done"  # succeeded or failed; nothing changes any more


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
        path_near: the reference point nearest the TCP on the active MP's path, where the
            next update's search for the TCP's progress starts (stuck detection,
            :func:`~mpic_drake.sequencer.conditions.tcp_path_progress`).
        jump_from, jump_to: a pending progress jump (``s_reset``) not yet made by the MPC.
        reaction: the reaction motion in progress, if any.
        retries: (M,) retries used per MP.
        met_since: per threshold of the active MP, since when it has been met (None: not met).
        violated: per error condition of the active MP, since when its force limit has been
            violated without a break (None: not violated; see
            :meth:`~mpic_drake.sequencer.conditions.MpConditions.violated_since`).
        fault_since: since when the inputs have been unusable (a non-finite wrench or pose;
            None: they are fine).
        goals: the last reference seen and the goal positions it gives the MPs with
            goal-relative thresholds (a memo: one evaluation per reference object; a moved goal
            is a new object, never a mutated one).
        contact_seen: the active MP has read contact (its ``no_contact`` conditions).
        relocated: the task's reference moved to where features were found (None: as the
            ``path_reference`` input has it; :mod:`~mpic_drake.sequencer.relocation`).
        near_end_since: since when ``s`` has stood within the stall window of the active
            MP's end without reaching it (None: not there).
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
    goals: tuple[PathReference, dict[int, np.ndarray]] | None = None
    violated: tuple[float | None, ...] = ()
    fault_since: float | None = None
    contact_seen: bool = False
    relocated: RelocatedPathReference | None = None
    path_near: float = 0.0
    near_end_since: float | None = None

    def __deepcopy__(self, memo):
        # Drake deep-copies abstract state values on every update. The state is immutable, so
        # sharing it is a valid copy (the window and the references share themselves too).
        return self

    def replace(self, **changes) -> SequencerState:
        return dataclasses.replace(self, **changes)


__all__ = ["SequencerState", "Mode"]
