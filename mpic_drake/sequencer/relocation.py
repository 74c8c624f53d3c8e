"""Relocation: the task's MPs moved to where a feature was found, not where it was demonstrated.

A workpiece is never exactly where it was demonstrated. When an MP locates its feature -- the
peg drops into the hole at the end of a slide, a search finds the opening -- the TCP's position
says where the feature is; the sequencer then moves the pose references of the MPs that follow
by the offset found (docs/architecture.md §4.2). It is the goal offset of the paper's spatial
scaling (§III-B) with the offset measured by the task itself.

:class:`RelocatedPathReference` applies per-MP translations to a reference; the sequencer
publishes it in the ``mp_window`` (:attr:`~mpic_drake.messages.MpWindow.reference`), so the MPC
and the sequencer's own goal checks follow the same moved path.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from mpic_drake.messages import PathReference, ReferenceSample
from mpic_drake.task.schema import POSITION_AXES


class RelocatedPathReference(PathReference):
    """``base`` with the TCP position of MP ``i`` translated by ``offsets[i]``.

    Orientation, wrench and joint references stay as they are (a feature found elsewhere is
    reached by translation; a joint reference has no TCP position to move). Immutable: a new
    relocation is a new object.

    Args:
        base: the task's path reference.
        offsets: (M, 3) translation per MP in world (m).
    """

    def __init__(self, base: PathReference, offsets):
        offsets = np.array(offsets, dtype=float)
        if offsets.shape != (base.num_mps, 3) or not np.all(np.isfinite(offsets)):
            raise ValueError(f"RelocatedPathReference: offsets must be ({base.num_mps}, 3) "
                             f"finite numbers, got shape {offsets.shape}")
        offsets.setflags(write=False)
        self._base = base
        self._offsets = offsets

    @property
    def base(self) -> PathReference:
        return self._base

    @property
    def offsets(self) -> np.ndarray:
        """(M, 3) the translation of each MP (m)."""
        return self._offsets

    @property
    def boundaries(self) -> np.ndarray:
        return self._base.boundaries

    def evaluate(self, s) -> ReferenceSample:
        sample = self._base.evaluate(s)
        shift = np.where(sample.has_pose[:, None], self._offsets[sample.mp_index], 0.0)
        return dataclasses.replace(sample, p=sample.p + shift)


def offsets_of(reference: PathReference | None, num_mps: int) -> np.ndarray:
    """(M, 3) the translations ``reference`` applies (zeros for a plain reference)."""
    if isinstance(reference, RelocatedPathReference):
        return np.array(reference.offsets)
    return np.zeros((num_mps, 3))


def relocate(base: PathReference, current: PathReference | None, from_mp: int,
             delta) -> RelocatedPathReference:
    """``base`` with the translations of ``current`` and ``delta`` added from MP ``from_mp`` on.

    Args:
        base: the task's path reference (the ``path_reference`` input).
        current: the reference published so far (a :class:`RelocatedPathReference`, or None).
        from_mp: the first MP that moves.
        delta: (3,) the offset found (m).
    """
    offsets = offsets_of(current, base.num_mps)
    offsets[from_mp:] += np.asarray(delta, dtype=float).reshape(3)
    return RelocatedPathReference(base, offsets)


def axes_mask(axes) -> np.ndarray:
    """(3,) 1.0 on the world axes named in ``axes`` (``x``, ``y``, ``z``), else 0.0."""
    return np.array([1.0 if a in axes else 0.0 for a in POSITION_AXES])


def rebased(reference: PathReference | None, base: PathReference) -> PathReference | None:
    """``reference`` (a relocation, or None) on a new ``base``: the same translations on the
    task's current reference (after a new goal input), or None if it was not relocated."""
    if not isinstance(reference, RelocatedPathReference) or reference.base is base:
        return reference
    return RelocatedPathReference(base, reference.offsets)


def format_mm(delta) -> str:
    """A translation as ``(x, y, z) mm``."""
    return "(" + ", ".join(f"{1e3 * v:.1f}" for v in delta) + ") mm"
