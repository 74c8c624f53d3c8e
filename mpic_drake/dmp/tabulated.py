"""Path references tabulated per MP on uniform ``s_loc`` grids (docs/architecture.md §4.4).

:class:`MpTable` is one MP's reference as a DMP rollout yields it (values and ``s_loc`` slopes on
a uniform grid); :class:`TabulatedPathReference` is the :class:`~mpic_drake.messages.PathReference`
that interpolates such tables. The DmpReference publishes a faster subclass
(:class:`mpic_drake.dmp.reference.DmpPathReference`); the sequencer's reaction paths and the
MPC's test problems build tables directly.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mpic_drake.messages import NQ, PathReference, ReferenceSample


@dataclass(frozen=True)
class MpTable:
    """One MP's reference tabulated on a uniform ``s_loc`` grid (what a DMP rollout yields).

    Slopes are with respect to ``s_loc``. Objectives the MP does not define are ``None``.

    Attributes:
        q, dq: (G, 7) joint reference and slope, or None.
        p, dp: (G, 3) TCP position and slope, or None.
        quat, omega: (G, 4) unit quaternions (w, x, y, z), (G, 3) angular rate per ``s_loc``
            (world axes), or None (both or neither).
        wrench, dwrench: (G, 6) wrench reference and slope, or None.
    """

    q: np.ndarray | None = None
    dq: np.ndarray | None = None
    p: np.ndarray | None = None
    dp: np.ndarray | None = None
    quat: np.ndarray | None = None
    omega: np.ndarray | None = None
    wrench: np.ndarray | None = None
    dwrench: np.ndarray | None = None

    def num_samples(self) -> int:
        for a in (self.q, self.p, self.quat, self.wrench):
            if a is not None:
                return len(a)
        raise ValueError("an MpTable needs at least one objective (q, pose or wrench)")


class TabulatedPathReference(PathReference):
    """A :class:`PathReference` that interpolates per-MP tables on uniform ``s_loc`` grids.

    Values are interpolated linearly between grid points, slopes likewise (they come from the
    integrator, not from differencing), quaternions are normalised after interpolation. All MPs
    are resampled to a common grid size so one fancy-indexing pass serves any mix of MPs.
    """

    def __init__(self, boundaries, tables: list[MpTable] | tuple[MpTable, ...]):
        b = np.asarray(boundaries, dtype=float).reshape(-1)
        if len(b) != len(tables) + 1:
            raise ValueError(f"{len(tables)} MP tables need {len(tables) + 1} boundaries, "
                             f"got {len(b)}")
        if not (abs(b[0]) < 1e-12 and abs(b[-1] - 1.0) < 1e-12 and np.all(np.diff(b) > 0)):
            raise ValueError(f"boundaries must increase from 0 to 1, got {b.tolist()}")
        self._b = b.copy()
        self._b.setflags(write=False)
        self._tables = tuple(tables)
        grid = max(t.num_samples() for t in tables)
        m = len(tables)

        def stack(getter, dim, default_row=None):
            out = np.zeros((m, grid, dim))
            has = np.zeros(m, dtype=bool)
            for i, t in enumerate(tables):
                a = getter(t)
                if a is None:
                    if default_row is not None:
                        out[i] = default_row
                    continue
                a = np.asarray(a, dtype=float)
                if a.ndim != 2 or a.shape[1] != dim:
                    raise ValueError(f"MP {i}: table of shape {a.shape}, expected (G, {dim})")
                if not np.all(np.isfinite(a)):
                    raise ValueError(f"MP {i}: table contains NaN or inf")
                out[i] = _resample_uniform(a, grid)
                has[i] = True
            return out, has

        self._q, self._has_q = stack(lambda t: t.q, NQ)
        self._dq, _ = stack(lambda t: t.dq if t.q is not None else None, NQ)
        self._p, self._has_pose = stack(lambda t: t.p, 3)
        self._dp, _ = stack(lambda t: t.dp if t.p is not None else None, 3)
        self._quat, _ = stack(lambda t: t.quat, 4, default_row=np.array([1.0, 0, 0, 0]))
        self._omega, _ = stack(lambda t: t.omega if t.quat is not None else None, 3)
        self._w, self._has_wrench = stack(lambda t: t.wrench, 6)
        self._dw, _ = stack(lambda t: t.dwrench if t.wrench is not None else None, 6)
        for i, t in enumerate(tables):
            if (t.p is None) != (t.quat is None):
                raise ValueError(f"MP {i}: a pose objective needs both position and quaternion")
        self._grid = grid
        self._span = np.diff(self._b)

    @property
    def boundaries(self) -> np.ndarray:
        return self._b

    @property
    def tables(self) -> tuple[MpTable, ...]:
        return self._tables

    def evaluate(self, s) -> ReferenceSample:
        s, idx, s_loc = self.locate(s)
        x = s_loc * (self._grid - 1)
        j = np.minimum(x.astype(int), self._grid - 2)
        a = (x - j)[:, None]
        inv_span = (1.0 / self._span[idx])[:, None]

        def interp(tab):
            return (1.0 - a) * tab[idx, j] + a * tab[idx, j + 1]

        quat = interp(self._quat)
        quat /= np.linalg.norm(quat, axis=1, keepdims=True)
        return ReferenceSample(
            s=s, mp_index=idx, s_loc=s_loc,
            q=interp(self._q), dq_ds=interp(self._dq) * inv_span,
            p=interp(self._p), dp_ds=interp(self._dp) * inv_span,
            quat=quat, omega_s=interp(self._omega) * inv_span,
            wrench=interp(self._w), dwrench_ds=interp(self._dw) * inv_span,
            has_q=self._has_q[idx], has_pose=self._has_pose[idx],
            has_wrench=self._has_wrench[idx],
        )


def _resample_uniform(a: np.ndarray, grid: int) -> np.ndarray:
    """Linearly resamples rows of ``a`` (uniform on [0, 1]) to ``grid`` uniform rows."""
    if len(a) == grid:
        return a
    if len(a) < 2:
        raise ValueError("a table needs at least two samples")
    src = np.linspace(0.0, 1.0, len(a))
    dst = np.linspace(0.0, 1.0, grid)
    return np.stack([np.interp(dst, src, a[:, k]) for k in range(a.shape[1])], axis=1)
