"""The conditions C of an MP, compiled for the sequencer: thresholds and error conditions.

A task states its thresholds and error conditions per MP in the MP's frames (tool, world, goal;
:mod:`mpic_drake.task.schema`); here they become world-axis checks on the wrench estimate and the
TCP pose (paper §II-E, docs/architecture.md §4.2). Everything here is a pure function of the
inputs and of values the caller keeps in the Context.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mpic_drake.messages import PORT_PATH_REFERENCE, PORT_TCP_POSE, PathReference
from mpic_drake.sequencer.relocation import axes_mask
from mpic_drake.task.schema import (
    MP,
    POSITION_AXES,
    SPAN_TOLERANCE,
    WRENCH_AXES,
    ErrorCondition,
    Threshold,
)
from mpic_drake.task.summary import describe_threshold

#: Slack (s) on a threshold's dwell time, so that a dwell of n update periods is met after n.
DWELL_SLACK = 1e-9

#: The TCP's progress along its path (``stuck``): the reference is sampled at this many points
#: per ``min_progress`` (at most :data:`PATH_PROGRESS_MAX_SAMPLES` per update), and reference
#: points within :data:`PATH_REACHED_TOLERANCE_M` of the distance of the nearest count as
#: reached (a pause of the demonstration, where the reference stands still, is passed at once).
PATH_PROGRESS_SAMPLES_PER_STEP = 4
PATH_PROGRESS_MAX_SAMPLES = 256
PATH_REACHED_TOLERANCE_M = 2e-4


def tcp_path_progress(reference: PathReference, lo: float, hi: float, position: np.ndarray,
                      resolution: float) -> tuple[float, float]:
    """How far along its path the TCP is, searched in ``[lo, hi]`` of the global progress.

    Returns ``(nearest, reached)``: the first ``s`` in ``[lo, hi]`` whose reference position is
    nearest the TCP, and the largest ``s`` whose reference position is within
    :data:`PATH_REACHED_TOLERANCE_M` as near: where the plug or peg itself has got to, whatever
    the plan's ``s`` says (``stuck``: :func:`error_fired`). A caller that searches on from
    ``nearest`` (not from ``reached``) does not let the tolerance add up from update to update.
    ``(hi, hi)`` where the reference has no pose there.
    """
    if not hi > lo or not np.all(np.isfinite(position)):
        return hi, hi
    n = int(min(max(np.ceil((hi - lo) / resolution) + 1, 2), PATH_PROGRESS_MAX_SAMPLES))
    grid = np.linspace(lo, hi, n)
    sample = reference.evaluate(grid)
    if not np.any(sample.has_pose):
        return hi, hi
    d = np.where(sample.has_pose, np.linalg.norm(sample.p - position, axis=1), np.inf)
    reached = np.flatnonzero(d <= d.min() + PATH_REACHED_TOLERANCE_M)
    return float(grid[int(np.argmin(d))]), float(grid[reached[-1]])


def plan_ahead(s: float | None, path_s: float | None, lead_max: float | None) -> bool:
    """Whether the plan's progress ``s`` has run more than ``lead_max`` ahead of the TCP's
    own progress ``path_s`` along its path (``stuck``; False where one is not known)."""
    return (s is not None and path_s is not None and lead_max is not None
            and s - path_s > lead_max)


@dataclass(frozen=True)
class CompiledThreshold:
    """A threshold as one bounded world component of the wrench or the TCP position.

    Attributes:
        signal: ``"wrench"`` or ``"position"``.
        dwell_s: how long (s) it must hold without a break.
        index: the world component (0..5 of a wrench, 0..2 of a position).
        sign: the value in the threshold's frame is ``sign`` times the world value.
        greater, smaller: the bounds (None: no bound).
        text: the threshold as the task states it (for the status reason).
        relative: a position relative to the MP's goal (frame ``goal``).
    """

    signal: str
    dwell_s: float
    index: int
    sign: float
    greater: float | None
    smaller: float | None
    text: str
    relative: bool = False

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
        if not np.isfinite(v):  # an unknown value meets no bound
            return False
        return ((self.greater is None or v > self.greater)
                and (self.smaller is None or v < self.smaller))

    def holds(self, wrench: np.ndarray, pose: np.ndarray | None,
              goal: np.ndarray | None, what: str) -> bool:
        """:meth:`met` on a TCP pose (7,) that a position threshold requires (an error naming
        ``what`` if the pose input is not connected)."""
        position = require_pose(pose, what)[:3] if self.signal == "position" else None
        return self.met(wrench, position, goal)


def compile_threshold(th: Threshold, axes) -> CompiledThreshold:
    """``th`` as a world-axis check.

    Args:
        th: the threshold of the task.
        axes: the task's tool map (:meth:`~mpic_drake.task.schema.Task.tool_map`).
    """
    if th.signal == "wrench":
        index, sign = axes.axis_to_world(WRENCH_AXES.index(th.axis), th.frame)
    else:  # a position relative to the MP's goal is along world axes
        frame = "world" if th.frame == "goal" else th.frame
        index, sign = axes.axis_to_world(POSITION_AXES.index(th.axis), frame)
    return CompiledThreshold(th.signal, th.dwell_s, index, sign, th.greater, th.smaller,
                             describe_threshold(th), relative=th.frame == "goal")


def require_pose(pose: np.ndarray | None, what: str) -> np.ndarray:
    """``pose`` itself; an error naming ``what`` needs it if the input is not connected."""
    if pose is None:
        raise ValueError(f"TaskSequencer: {what} needs the '{PORT_TCP_POSE}' input, which "
                         "is not connected")
    return pose


@dataclass(frozen=True)
class MpConditions:
    """The compiled conditions of one MP.

    Attributes:
        name: the MP's name.
        thresholds: its thresholds, in the task's order.
        errors: its error conditions, in the order they fire.
        min_progress: the smallest ``min_progress`` of its ``stuck`` conditions (None: none).
        duration_s: its ``duration_s`` (None: none).
        missed: its first ``missed`` condition (None: none).
        contact: per error condition, its :class:`ContactCheck` (``no_contact``) or None.
        when: per error condition, its compiled ``when`` threshold or None (fires always).
        relocate: (3,) 1.0 on the world axes that a threshold's end relocates (``relocate``).
    """

    name: str
    thresholds: tuple[CompiledThreshold, ...]
    errors: tuple[ErrorCondition, ...]
    min_progress: float | None
    duration_s: float | None
    missed: ErrorCondition | None
    contact: tuple[ContactCheck | None, ...] = ()
    relocate: np.ndarray | None = None
    when: tuple[CompiledThreshold | None, ...] = ()

    @classmethod
    def compile(cls, mp: MP, axes) -> MpConditions:
        """The conditions of ``mp`` with the task's tool map ``axes``."""
        errors = tuple(mp.conditions.errors)
        return cls(
            name=mp.name,
            thresholds=tuple(compile_threshold(th, axes) for th in mp.conditions.thresholds),
            errors=errors,
            min_progress=min((e.min_progress for e in errors if e.kind == "stuck"),
                             default=None),
            duration_s=mp.conditions.duration_s,
            missed=next((e for e in errors if e.kind == "missed"), None),
            contact=tuple(ContactCheck.compile(e, axes) if e.kind == "no_contact" else None
                          for e in errors),
            relocate=axes_mask(mp.conditions.relocate) if mp.conditions.relocate else None,
            when=tuple(None if e.when is None else compile_threshold(e.when, axes)
                       for e in errors))

    @property
    def goal_relative(self) -> bool:
        """Whether a threshold (or an error condition's ``when``) compares the TCP with the
        MP's goal."""
        return any(c.relative for c in self.thresholds) or any(
            w is not None and w.relative for w in self.when)

    def applies(self, k: int, wrench: np.ndarray, pose: np.ndarray | None,
                goal: np.ndarray | None) -> bool:
        """Whether error condition ``k`` may fire now: its ``when`` holds (or it has none)."""
        w = self.when[k] if self.when else None
        return w is None or w.holds(wrench, pose, goal, f"the condition 'when {w.text}'")

    @property
    def expects_contact(self) -> bool:
        """Whether the MP has a ``no_contact`` condition (it needs the path reference)."""
        return any(c is not None for c in self.contact)

    def in_contact(self, wrench: np.ndarray) -> bool:
        """Whether any ``no_contact`` condition of the MP reads contact in ``wrench``."""
        return any(c is not None and c.touching(wrench) for c in self.contact)

    def met_since(self, previous: tuple[float | None, ...], t: float, wrench: np.ndarray,
                  pose: np.ndarray | None, goal: np.ndarray | None
                  ) -> tuple[float | None, ...]:
        """Per threshold, since when it has been met without a break (None: not met now).

        Args:
            previous: the same tuple of the last update (``()`` on entering the MP).
            t: time (s).
            wrench: (6,) wrench estimate.
            pose: (7,) TCP pose, or None if the input is not connected.
            goal: (3,) the MP's goal position (goal-relative thresholds), else None.
        """
        previous = previous or (None,) * len(self.thresholds)
        since = []
        for c, prev in zip(self.thresholds, previous, strict=True):
            met = c.holds(wrench, pose, goal, f"the threshold '{c.text}'")
            since.append((t if prev is None else prev) if met else None)
        return tuple(since)

    def met(self, since: tuple[float | None, ...], t: float) -> list[str]:
        """The thresholds met for their dwell time at ``t`` (their texts, in order)."""
        return [c.text for c, m in zip(self.thresholds, since, strict=True)
                if m is not None and t - m >= c.dwell_s - DWELL_SLACK]

    def violated_since(self, previous: tuple[float | None, ...], t: float,
                       wrench: np.ndarray, axes) -> tuple[float | None, ...]:
        """Per error condition, since when its force limit has been violated without a break
        (None: not violated now, or not a ``force_exceeded`` condition).

        A non-finite wrench violates every force limit (:func:`force_violated`).

        Args:
            previous: the same tuple of the last update (``()`` on entering the MP).
            t: time (s).
            wrench: (6,) wrench estimate.
            axes: the task's tool map.
        """
        previous = previous or (None,) * len(self.errors)
        return tuple((t if prev is None else prev) if force_violated(err, axes, wrench) else None
                     for err, prev in zip(self.errors, previous, strict=True))


@dataclass(frozen=True)
class ContactCheck:
    """A ``no_contact`` condition as world-axis numbers (contact expected, docs/architecture.md
    §4.2).

    Attributes:
        index: the world axis of the contact direction (0..2).
        sign: the component along the condition's axis is ``sign`` times the world one.
        distance: how far (m) the TCP may go beyond the reference along it without contact.
        contact_force: ``|f|`` along the axis that counts as contact (N).
    """

    index: int
    sign: float
    distance: float
    contact_force: float

    @classmethod
    def compile(cls, err: ErrorCondition, axes) -> ContactCheck:
        index, sign = axes.axis_to_world(WRENCH_AXES.index(err.axis), err.frame)
        return cls(index, float(sign), float(err.limit), float(err.contact_force))

    def touching(self, wrench: np.ndarray) -> bool:
        """Whether ``wrench`` (finite) reads contact along the axis."""
        return abs(float(wrench[self.index])) >= self.contact_force

    def beyond(self, position: np.ndarray, reference_position: np.ndarray) -> float:
        """How far (m) the TCP is past the reference along the contact direction."""
        return self.sign * float(position[self.index] - reference_position[self.index])

    def fired(self, wrench: np.ndarray, position: np.ndarray,
              reference_position: np.ndarray) -> str:
        """A description if the TCP is more than ``distance`` past the reference without
        contact, else ''."""
        if self.touching(wrench):
            return ""
        beyond = self.beyond(position, reference_position)
        if beyond <= self.distance:
            return ""
        return (f"no contact: {1e3 * beyond:.1f} mm past the reference (window "
                f"{1e3 * self.distance:g} mm) with |f| = {abs(float(wrench[self.index])):.2f} "
                f"< {self.contact_force:g} N")


def force_value(err: ErrorCondition, axes, wrench: np.ndarray) -> float:
    """The value a ``force_exceeded`` condition compares with its limit (NaN stays NaN)."""
    if err.axis == "force":
        return float(np.linalg.norm(wrench[:3]))
    if err.axis == "torque":
        return float(np.linalg.norm(wrench[3:]))
    index, _ = axes.axis_to_world(WRENCH_AXES.index(err.axis), err.frame)
    return abs(float(wrench[index]))


def force_violated(err: ErrorCondition, axes, wrench: np.ndarray) -> bool:
    """Whether ``err`` is a ``force_exceeded`` condition whose limit ``wrench`` violates; a
    non-finite value (an unknown force) violates it."""
    if err.kind != "force_exceeded":
        return False
    value = force_value(err, axes, wrench)
    return not np.isfinite(value) or value > err.limit


def error_fired(err: ErrorCondition, axes, t: float, wrench: np.ndarray, *, entry_time: float,
                anchor_t: float, anchor_s: float, violated_since: float | None = None,
                s: float | None = None, path_s: float | None = None,
                lead_max: float | None = None) -> str:
    """A description if ``err`` fires now, else ''. (``missed`` is checked at the span's end.)

    Args:
        err: the error condition.
        axes: the task's tool map.
        t: time (s).
        wrench: (6,) wrench estimate.
        entry_time: when the MP was entered (``timeout``).
        anchor_t, anchor_s: the last time ``s`` advanced by ``min_progress``, and that ``s``
            (``stuck``).
        violated_since: ``force_exceeded``: since when its limit has been violated without a
            break (:meth:`MpConditions.violated_since`; None: not violated now). It fires
            after ``err.dwell_s``.
        s, path_s, lead_max: the global progress now, the TCP's progress along its path, and
            how far ``s`` may run ahead of it (``stuck``: the progress the MP's nominal path
            speed makes in the condition's ``limit``). A plan that leaves a blocked TCP that
            far behind (an exact path-following plan keeps ``s`` moving at a latch, where the
            force-controlled axis has no position error to hold it back) has not stalled, but
            the TCP has.
    """
    if err.kind == "force_exceeded":
        if violated_since is None or t - violated_since < err.dwell_s - DWELL_SLACK:
            return ""
        value = force_value(err, axes, wrench)
        dwell = f" for {t - violated_since:.2f} s" if err.dwell_s > 0 else ""
        if not np.isfinite(value):
            return f"|{err.axis}| is not finite ({value}): the wrench estimate is unusable"
        return f"|{err.axis}| = {value:.2f} exceeds {err.limit:g}{dwell}"
    if err.kind == "stuck":
        if t - anchor_t > err.limit:
            return (f"stuck: s advanced < {err.min_progress:g} in {t - anchor_t:.2f} "
                    f"s at s = {anchor_s:.4f}")
        if plan_ahead(s, path_s, lead_max):
            return (f"stuck: the TCP is at s = {path_s:.4f} on its path, the plan's s = "
                    f"{s:.4f} more than {lead_max:.4g} ahead ({err.limit:g} s of the MP's "
                    "path speed)")
    elif err.kind == "timeout":
        if t - entry_time > err.limit:
            return f"timeout: {t - entry_time:.2f} s in the MP (limit {err.limit:g} s)"
    return ""


def input_fault(wrench: np.ndarray, pose: np.ndarray | None) -> str:
    """What makes the inputs unusable ("" when nothing): a non-finite wrench estimate or TCP
    pose is an unknown value, never a number to compare (nor 0)."""
    if not np.all(np.isfinite(wrench)):
        return "wrench estimate not finite"
    if pose is not None and not np.all(np.isfinite(pose)):
        return "TCP pose not finite"
    return ""


def no_reference_error(name: str) -> ValueError:
    """The error for MP ``name``'s goal-relative threshold when ``path_reference`` is missing."""
    return ValueError(f"TaskSequencer: MP '{name}' has a threshold relative to its goal, which "
                      f"needs the '{PORT_PATH_REFERENCE}' input; it is not connected")


def mp_goals(reference: PathReference, boundaries: np.ndarray, goal_mps: list[int],
             names: list[str]) -> dict[int, np.ndarray]:
    """The goal positions of the MPs ``goal_mps`` (those with a goal-relative threshold).

    The goal of MP ``i`` is the reference's TCP position at the MP's end ``s_{i+1}``, taken
    just below it: ``locate`` (eq. (12)) gives ``s_{i+1}`` itself to MP ``i + 1``, whose
    reference may start elsewhere (e.g. after a goal offset that moves MPs from ``i + 1`` on).
    One vectorised evaluation gives them all.

    Args:
        reference: the ``path_reference`` input.
        boundaries: (M + 1,) the task's MP boundaries.
        goal_mps: the MPs whose goals are wanted.
        names: the names of all MPs (for the messages).

    Returns:
        MP index -> (3,) goal position in world.

    Raises:
        ValueError: the reference's boundaries differ from the task's, or an MP's reference
            has no pose at its end.
    """
    b = np.asarray(reference.boundaries, dtype=float)
    if b.shape != boundaries.shape or np.max(np.abs(b - boundaries)) > SPAN_TOLERANCE:
        raise ValueError(f"TaskSequencer: the '{PORT_PATH_REFERENCE}' input has MP "
                         f"boundaries {b.tolist()}, the task {boundaries.tolist()}")
    ends = np.nextafter(boundaries[np.array(goal_mps) + 1], -np.inf)
    sample = reference.evaluate(ends)
    for k, j in enumerate(goal_mps):
        if sample.mp_index[k] != j or not sample.has_pose[k]:
            raise ValueError(f"TaskSequencer: MP '{names[j]}' has a threshold relative "
                             f"to its goal, but the '{PORT_PATH_REFERENCE}' input has no "
                             "TCP position at the MP's end")
    return {j: np.array(sample.p[k], dtype=float) for k, j in enumerate(goal_mps)}
