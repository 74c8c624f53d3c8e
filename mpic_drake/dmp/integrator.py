"""The rollout integrator of eq. (4): the exact discretisation of its linear part.

(4) is linear with a double pole at ``-alpha / 2``; it is integrated on a uniform ``s_loc`` grid
by the exact discretisation of the linear part with the forcing term held first-order (piecewise
linear) between grid points, run as an IIR filter (``scipy.signal.lfilter``), so a rollout costs
microseconds and barely depends on the grid.
"""

from __future__ import annotations

import functools

import numpy as np
import scipy.linalg
import scipy.signal


class CriticallyDampedFilter:
    """Exact discretisation of ``e'' = -omega^2 e - 2 omega e' + f`` (eq. (4), ``e = y - y_g``,
    ``omega = alpha / 2``) on a uniform grid, with ``f`` piecewise linear (first-order hold).

    The recurrence ``x_{k+1} = Phi x_k + G1 f_k + G2 f_{k+1}`` (``x = [e, e']``) is run as two
    second-order IIR filters (outputs ``e`` and ``e'``) from zero state plus the analytic free
    response, so a rollout is two ``lfilter`` calls.

    Attributes:
        alpha: gain of (4).
        omega: ``alpha / 2``, the double pole.
        n_grid: number of grid points on [0, 1].
        s: (G,) the grid.
    """

    def __init__(self, alpha: float, n_grid: int):
        self.alpha = float(alpha)
        self.omega = 0.5 * self.alpha
        self.n_grid = int(n_grid)
        self.s = np.linspace(0.0, 1.0, self.n_grid)
        step = 1.0 / (self.n_grid - 1)
        w = self.omega
        a_c = np.array([[0.0, 1.0], [-w * w, -2.0 * w]])
        aug = np.zeros((4, 4))
        aug[:2, :2] = a_c * step
        aug[1, 2] = step  # B = [0, 1]
        aug[2, 3] = 1.0
        z = scipy.linalg.expm(aug)
        phi = z[:2, :2]
        self._g2 = z[:2, 3].copy()
        g1 = z[:2, 2] - self._g2
        tr = np.trace(phi)
        p = phi - tr * np.eye(2)
        self._a = np.array([1.0, -tr, np.linalg.det(phi)])
        self._b = [
            np.array([c @ self._g2, c @ (g1 + p @ self._g2), c @ (p @ g1)])
            for c in (np.array([1.0, 0.0]), np.array([0.0, 1.0]))
        ]

    def free(self, e0: np.ndarray, v0: np.ndarray, s: np.ndarray | None = None
             ) -> tuple[np.ndarray, np.ndarray]:
        """Free response ``exp(A s) [e0; v0]`` on the grid (or at ``s``), each (G, D)."""
        w = self.omega
        s = (self.s if s is None else np.asarray(s, dtype=float))[:, None]
        decay = np.exp(-w * s)
        k = v0[None, :] + w * e0[None, :]
        return (e0[None, :] + k * s) * decay, (v0[None, :] - w * k * s) * decay

    def end_weights(self) -> np.ndarray:
        """``c`` (G,) with ``e(1) = c @ f`` for the zero-state response to the forcing ``f``.

        By time invariance the end value due to a unit sample at grid point ``j >= 1`` is the
        filter's impulse response at lag ``G - 1 - j``; ``j = 0`` also carries the start
        correction of :meth:`forced`.
        """
        impulse = np.zeros(self.n_grid)
        impulse[0] = 1.0
        c = scipy.signal.lfilter(self._b[0], self._a, impulse)[::-1].copy()
        c[0] += self.free(-self._g2[:1], -self._g2[1:], np.ones(1))[0][0, 0]
        return c

    def forced(self, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Zero-state response ``(e, e')`` to the forcing ``f`` sampled on the grid, (G, D)."""
        e = scipy.signal.lfilter(self._b[0], self._a, f, axis=0)
        v = scipy.signal.lfilter(self._b[1], self._a, f, axis=0)
        # The filter's z-transform starts from the state -G2 f_0; remove its free response.
        ce, cv = self.free(-self._g2[0] * f[0], -self._g2[1] * f[0])
        return e + ce, v + cv


@functools.lru_cache(maxsize=16)
def damped_filter(alpha: float, n_grid: int) -> CriticallyDampedFilter:
    """The (shared, cached) filter of gain ``alpha`` on ``n_grid`` points."""
    return CriticallyDampedFilter(alpha, n_grid)
