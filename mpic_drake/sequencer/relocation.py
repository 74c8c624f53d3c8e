"""Relocation: the task's MPs moved to where a feature was found, not where it was demonstrated.

A workpiece is never exactly where it was demonstrated. When an MP locates its feature -- the
peg drops into the hole at the end of a slide, a search finds the opening -- the TCP's position
says where the feature is; the sequencer then moves the pose references of the MPs that follow
by the offset found (docs/architecture.md §4.2). It is the goal offset of the paper's spatial
scaling (§III-B) with the offset measured by the task itself.

:class:`RelocatedPathReference` applies per-MP translations to a reference; the sequencer
publishes it in the ``mp_window`` (:attr:`~mpic_drake.messages.MpWindow.reference`), so the MPC
and the sequencer's own goal checks follow the same moved path. The axes a relocation does not
move (a peg found 1 mm down in a hole whose insertion was demonstrated from 3.4 mm down) keep a
transient offset, :class:`EntryBlend`: the next MP starts at the TCP and joins its demonstrated
path within :data:`ENTRY_BLEND_S` at its nominal path speed, instead of stepping to it.

The same blend carries a force-controlled MP's wrench reference from the contact force measured
at its entry to the demonstrated one (``EntryBlend.wrench``; the sequencer's bumpless entry,
docs/architecture.md §4.2): a slide that starts from an approach's 2 N of contact, or from none,
is not asked for the demonstrated 8.8 N at once.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mpic_drake.messages import PathReference, ReferenceSample
from mpic_drake.task.schema import POSITION_AXES

# Duration (s, at the MP's sdot_ref) over which an MP that starts at a relocation joins its
# demonstrated path from the TCP (EntryBlend). Without it a peg that a search found 1 mm into
# the hole had an insertion reference 2.3 mm below it and was driven into the hole's edge with
# 82 N (peg-in-hole; docs/architecture.md §8.5, "An MP that starts at a relocation").
ENTRY_BLEND_S = 0.3


@dataclasses.dataclass(frozen=True)
class EntryBlend:
    """A transient translation of MP ``mp``'s TCP position: ``delta`` at ``s0``, fading to 0
    at ``s1`` (a smoothstep in ``s``), so that an MP that starts where the TCP is not (the
    axes a relocation does not move) starts at the TCP instead of with a step.

    Attributes:
        mp: the MP.
        s0, s1: the global progress over which it fades (``s0 < s1``).
        delta: (3,) the translation at ``s0`` in world (m).
        wrench: (6,) the offset of the wrench reference at ``s0`` (docs/architecture.md §3
            convention), fading with the same weight (zeros: none).
    """

    mp: int
    s0: float
    s1: float
    delta: tuple[float, float, float]
    wrench: tuple[float, ...] = (0.0,) * 6

    def __post_init__(self):
        d = np.asarray(self.delta, dtype=float)
        w = np.asarray(self.wrench, dtype=float)
        if (d.shape != (3,) or w.shape != (6,) or not np.all(np.isfinite(d))
                or not np.all(np.isfinite(w)) or not self.s1 > self.s0):
            raise ValueError(f"EntryBlend: delta must be 3 and wrench 6 finite numbers and "
                             f"s1 > s0, got delta {d.tolist()}, wrench {w.tolist()}, "
                             f"s0 {self.s0}, s1 {self.s1}")

    def weights(self, s: np.ndarray, mp_index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(K,) the blend's weight ``w`` (1 at ``s0``, 0 from ``s1`` on, 0 outside MP ``mp``)
        and its slope ``dw/ds``."""
        span = self.s1 - self.s0
        tau = np.clip((np.asarray(s, dtype=float) - self.s0) / span, 0.0, 1.0)
        on = mp_index == self.mp
        w = np.where(on, 1.0 - tau * tau * (3.0 - 2.0 * tau), 0.0)
        dw = np.where(on, -6.0 * tau * (1.0 - tau) / span, 0.0)
        return w, dw


class RelocatedPathReference(PathReference):
    """``base`` with the TCP position of MP ``i`` translated by ``offsets[i]``, and optionally
    the entry of one MP blended from where the TCP was, and from the force it met
    (``entry``, an :class:`EntryBlend`).

    Orientation, wrench (but for the entry's blend) and joint references stay as they are (a
    feature found elsewhere is reached by translation; a joint reference has no TCP position to
    move). Immutable: a new relocation is a new object.

    Args:
        base: the task's path reference.
        offsets: (M, 3) translation per MP in world (m).
        entry: the entry blend of the MP that starts at the relocation, or None.
    """

    def __init__(self, base: PathReference, offsets, entry: EntryBlend | None = None):
        offsets = np.array(offsets, dtype=float)
        if offsets.shape != (base.num_mps, 3) or not np.all(np.isfinite(offsets)):
            raise ValueError(f"RelocatedPathReference: offsets must be ({base.num_mps}, 3) "
                             f"finite numbers, got shape {offsets.shape}")
        offsets.setflags(write=False)
        self._base = base
        self._offsets = offsets
        self._entry = entry

    @property
    def base(self) -> PathReference:
        return self._base

    @property
    def offsets(self) -> np.ndarray:
        """(M, 3) the translation of each MP (m)."""
        return self._offsets

    @property
    def entry(self) -> EntryBlend | None:
        """The entry blend, or None."""
        return self._entry

    @property
    def boundaries(self) -> np.ndarray:
        return self._base.boundaries

    def evaluate(self, s) -> ReferenceSample:
        sample = self._base.evaluate(s)
        shift = np.where(sample.has_pose[:, None], self._offsets[sample.mp_index], 0.0)
        if self._entry is None:
            return dataclasses.replace(sample, p=sample.p + shift)
        w, dw = self._entry.weights(sample.s, sample.mp_index)
        pose = sample.has_pose[:, None]
        delta = np.asarray(self._entry.delta)
        force = sample.has_wrench[:, None]
        dW = np.asarray(self._entry.wrench)
        return dataclasses.replace(
            sample, p=sample.p + shift + np.where(pose, w[:, None] * delta, 0.0),
            dp_ds=sample.dp_ds + np.where(pose, dw[:, None] * delta, 0.0),
            wrench=sample.wrench + np.where(force, w[:, None] * dW, 0.0),
            dwrench_ds=sample.dwrench_ds + np.where(force, dw[:, None] * dW, 0.0))


def offsets_of(reference: PathReference | None, num_mps: int) -> np.ndarray:
    """(M, 3) the translations ``reference`` applies (zeros for a plain reference)."""
    if isinstance(reference, RelocatedPathReference):
        return np.array(reference.offsets)
    return np.zeros((num_mps, 3))


def relocate(base: PathReference, current: PathReference | None, from_mp: int,
             delta, entry: EntryBlend | None = None) -> RelocatedPathReference:
    """``base`` with the translations of ``current`` and ``delta`` added from MP ``from_mp`` on
    (an entry blend of ``current`` is dropped; ``entry`` is the new one, if any).

    Args:
        base: the task's path reference (the ``path_reference`` input).
        current: the reference published so far (a :class:`RelocatedPathReference`, or None).
        from_mp: the first MP that moves.
        delta: (3,) the offset found (m).
        entry: the entry blend of MP ``from_mp``, or None.
    """
    offsets = offsets_of(current, base.num_mps)
    offsets[from_mp:] += np.asarray(delta, dtype=float).reshape(3)
    return RelocatedPathReference(base, offsets, entry)


def without_entry(reference: PathReference) -> PathReference:
    """``reference`` without its entry blend (the same object if it has none)."""
    if isinstance(reference, RelocatedPathReference) and reference.entry is not None:
        return RelocatedPathReference(reference.base, reference.offsets)
    return reference


def axes_mask(axes) -> np.ndarray:
    """(3,) 1.0 on the world axes named in ``axes`` (``x``, ``y``, ``z``), else 0.0."""
    return np.array([1.0 if a in axes else 0.0 for a in POSITION_AXES])


def rebased(reference: PathReference | None, base: PathReference) -> PathReference | None:
    """``reference`` (a relocation, or None) on a new ``base``: the same translations on the
    task's current reference (after a new goal input), or None if it was not relocated."""
    if not isinstance(reference, RelocatedPathReference) or reference.base is base:
        return reference
    return RelocatedPathReference(base, reference.offsets, reference.entry)


def format_mm(delta) -> str:
    """A translation as ``(x, y, z) mm``."""
    return "(" + ", ".join(f"{1e3 * v:.1f}" for v in delta) + ") mm"
