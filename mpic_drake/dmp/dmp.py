"""Dynamic movement primitives on the MPC's progress variable (paper §II-C, docs/architecture.md §4.1).

One 1-D DMP per dimension, all sharing the increasing phase ``s_loc`` in [0, 1] and with no
temporal factor tau (the path dynamics of the MPIC-PF give the timing, paper §II-C):

    y'' = alpha (beta (y_g - y) - y') + f(s_loc)                                          (4)
    f(s_loc) = sum_i w_i Psi_i / sum_i Psi_i * (1 - s_loc) * a                              (5)
    Psi_i = exp(-h_i ((1 - s_loc) - c_i)^2)                                                 (6)

with ``beta = alpha / 4`` (critical damping) and primes meaning d/ds_loc. The paper's amplitude
factor is ``a = y_g - y_0``. **Amplitude rule** (docs/architecture.md §4.1 pitfall): where the demonstration's
start-goal distance is tiny — a force that starts and ends at 0 N, an axis that does not move —
``y_g - y_0`` would make (5) vanish and the regression divide by ~0, and a new goal would
multiply whatever the dimension did by ``(y_g' - y_0) / (y_g - y_0)``. A dimension is therefore
goal-scaled only if

    |y_g - y_0| >= max(GOAL_RATIO_MIN * range, min_goal_distance)   (and > 0),

where ``range`` is the demonstration's peak-to-peak value and ``min_goal_distance`` an absolute
floor in the dimension's units (:meth:`Dmp.fit`; 0, i.e. off, by default, since a bare ``Dmp``
does not know its units). The ratio test alone catches a force that returns to its start; the
floor catches a near-still dimension, where the ratio test passes because the start-goal distance
and the range are both tiny: a hand-guided axis that only trembles (range 0.1 mm, start-goal
distance 0.1 mm) would be goal-scaled, and a goal 10 cm away would blow its tremor up by ~1000
to decimetres. Every other dimension is amplitude-scaled: its forcing term is scaled by the
demonstration's range (a fixed amplitude in the dimension's units, never ~0). The choice is made
once per dimension at fit time, stored (``goal_scaled``, ``amplitude``) and kept by
:meth:`Dmp.with_goal`: a goal-scaled dimension scales its forcing term with the new
``y_g - y_0`` (spatial scaling keeps the shape, paper §III-B), an amplitude-scaled one keeps its
forcing term and the attractor carries it to the new goal (the demonstrated detail is kept at its
size, not stretched). For the demonstration's own start and goal both rules give the same rollout
(the weights are fitted against the amplitude used). The carry is the critically damped step
response of (4), ``1 - (1 + alpha s / 2) exp(-alpha s / 2)`` of the goal change: monotone, no
overshoot, and fast (about 99 % by ``s_loc = 0.2`` with the default alpha), so it runs ahead of
the demonstrated timing of the goal-scaled axes.

The builders of physical DMPs pass physical floors (:data:`POSITION_GOAL_FLOOR`,
:data:`ROTATION_GOAL_FLOOR`, :data:`WRENCH_GOAL_FLOOR`, :data:`JOINT_GOAL_FLOOR`; see
:meth:`PoseDmp.fit` and :meth:`MpDmps.fit_segment`): a start-goal change smaller than these is
what a hand-guiding worker does without intending to (tremor, drift, the spread of the pressing
force), not a motion to be stretched onto a new goal.

Kernels: centres ``c_i`` evenly spaced on the phase ``1 - s_loc`` over [0, 1] (the phase is linear
in ``s_loc``, so even spacing gives every part of the motion the same resolution), widths so that
neighbours overlap at ``exp(-KERNEL_OVERLAP)``.

Weights: locally weighted regression (Schaal et al.; paper ref. [22]) of the target forcing term
``f_t = y'' - alpha (beta (y_g - y) - y')`` of the demonstration resampled on a uniform ``s_loc``
grid, one weighted least-squares problem per kernel with the regressor ``(1 - s_loc) a`` and a small
ridge term. The derivatives come from Savitzky-Golay filters over 1.5 kernel spacings, so noisy,
irregularly sampled human demonstrations do not feed amplified noise into the regression.

The rollout of a finite basis does not end exactly on ``y_g`` at ``s_loc = 1`` (the phase
reaches 0 there, the attractor has not settled); the weights are therefore corrected by the
smallest change (in the least-squares sense) that makes the integrated rollout end exactly on the
goal. The rollout is linear in the weights, so the correction is exact and it survives spatial
scaling (the normalised solution ``(y - y_0) / a`` does not depend on the goal).

Known limit of (5): the forcing term vanishes at ``s_loc = 1``, so near the goal the attractor
alone acts and the rollout arrives at rest-like speed; a segment cut from the middle of a motion
(non-zero demonstrated end slope) is reproduced in value, but its slope is lower than the
demonstration's over the last kernel spacing or so. The start slope ``y'(0)`` is taken from the
demonstration (a local quadratic fit), so an MP continues with the speed the previous one had.

Rollout: (4) is linear with a double pole at ``-alpha / 2``; it is integrated on a uniform grid by
the exact discretisation of the linear part with the forcing term held first-order (piecewise
linear) between grid points, run as an IIR filter (``scipy.signal.lfilter``), so a rollout costs
microseconds and barely depends on the grid. Values and slopes ``dy/ds_loc`` at any ``s_loc`` are
linear interpolations of the kept table.

:class:`QuaternionDmp` represents orientation on unit quaternions through the log map
(Ude et al. 2014; Abu-Dakka et al. 2015): ``r(s_loc) = 2 log(q(s_loc) * q_g^-1)`` (world axes)
follows a 3-D :class:`Dmp` with goal 0, ``q = exp(r / 2) * q_g``. This is the log-space form of
Koutras & Doulgeri (2019), whose attractor is exactly linear, so it integrates like (4); the
quaternion stays unit norm by construction and the angular rate per ``s_loc`` follows from the
left Jacobian of SO(3).
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.linalg
import scipy.signal

from mpic_drake.so3 import (
    check_quats,
    make_sign_continuous,
    quat_conjugate,
    quat_multiply,
    quat_to_rotvec,
    rotvec_to_quat,
    so3_left_jacobian_apply,
)

# Defaults (chosen on the LASA handwriting set against movement_primitives; see dmp_bench).
DEFAULT_N_BASIS = 50
DEFAULT_ALPHA = 64.0
ROLLOUT_GRID = 2001  # rollout table size on s_loc in [0, 1]
FIT_GRID = 2000  # demonstrations are resampled on max(FIT_GRID, 10 N_w) uniform points
GOAL_RATIO_MIN = 0.05  # |y_g - y_0| below this fraction of the range: amplitude rule

# Absolute floors of the amplitude rule for demonstrations guided by hand (module doc). The
# simulated worker's steady hand trembles with 0.2 mm RMS (6-12 Hz) plus a 0.3 mm RMS wobble
# (teaching/scenarios.py), and an axis the worker holds still drifts by about 1 mm over a
# segment (peg-in-hole demonstration: 0.6-1.4 mm peak-to-peak, start-goal 0.1-0.3 mm on its
# still axes), while the shortest deliberate move of the scenarios is 15 mm (the audio plug's
# insertion). 5 mm sits well above the first and well below the second: a hand-guided axis whose
# start and goal differ by less is tremor, drift or compliance (the 3 mm the pressed peg sinks
# while sliding), not a motion to stretch onto a new goal.
POSITION_GOAL_FLOOR = 5e-3  # m
# The worker guides at the grip of the handle, about 0.13 m from the peg's TCP (45 mm of handle,
# 15.7 mm ATI Mini45, 68 mm peg; models/tools): the 5 mm floor at that lever is 0.04 rad (2.3 deg)
# of tool rotation (the demonstration's still rotation axes move 1-17 mrad).
ROTATION_GOAL_FLOOR = 0.04  # rad, per rotation-vector component (QuaternionDmp)
# A force that ends within 1 N of where it started has returned to it: the worker's pressing
# forces spread by +-8 % (0.6 N of the 8 N press, teaching/teacher.py) and a hand does not hold
# a contact force steadier; torques: 1 N at a 0.1 m lever.
WRENCH_GOAL_FLOOR = (1.0, 1.0, 1.0, 0.1, 0.1, 0.1)  # N, N, N, Nm, Nm, Nm (docs/architecture.md §3 order)
# Joints: the 5 mm floor at the Panda's ~0.5 m lever from a proximal joint to the TCP.
JOINT_GOAL_FLOOR = 0.01  # rad
KERNEL_OVERLAP = 0.5  # neighbouring kernels cross at exp(-KERNEL_OVERLAP)
RIDGE = 1e-10  # ridge term of the LWR, relative to the kernel's weighted regressor energy
SAVGOL_WINDOW = 1.5  # Savitzky-Golay window for the derivatives, in kernel spacings
FORMAT_VERSION = 1


def _as_1d_phase(s, name: str = "s") -> np.ndarray:
    s = np.asarray(s, dtype=float)
    if s.ndim != 1:
        raise ValueError(f"{name} must be a 1-D array of phase values, got shape {s.shape}")
    if not np.all(np.isfinite(s)):
        raise ValueError(f"{name} contains NaN or inf")
    return s


def kernel_parameters(n_basis: int) -> tuple[np.ndarray, np.ndarray]:
    """Centres ``c_i`` and widths ``h_i`` of eq. (6) on the phase ``1 - s_loc``.

    Args:
        n_basis: number of kernels N_w (>= 2).

    Returns:
        (c (N,), h (N,)): centres evenly spaced on [0, 1], widths such that neighbouring kernels
        cross at ``exp(-KERNEL_OVERLAP)``.
    """
    if int(n_basis) != n_basis or n_basis < 2:
        raise ValueError(f"n_basis must be an integer >= 2, got {n_basis!r}")
    c = np.linspace(0.0, 1.0, int(n_basis))
    spacing = 1.0 / (n_basis - 1)
    h = np.full(int(n_basis), KERNEL_OVERLAP / (0.5 * spacing) ** 2)
    return c, h


def normalised_basis(s_loc: np.ndarray, c: np.ndarray, h: np.ndarray) -> np.ndarray:
    """``Psi_i / sum_j Psi_j`` of eqs. (5)-(6) at the phase values ``s_loc``, shape (K, N)."""
    x = 1.0 - np.asarray(s_loc, dtype=float)[:, None]
    # Subtract the largest exponent per row: the normalised basis is unchanged and never 0/0.
    z = -h[None, :] * (x - c[None, :]) ** 2
    z -= z.max(axis=1, keepdims=True)
    psi = np.exp(z)
    return psi / psi.sum(axis=1, keepdims=True)


# --------------------------------------------------------------------------------------------
# Exact discretisation of the linear part of (4)
# --------------------------------------------------------------------------------------------


class _CriticallyDampedFilter:
    """Exact discretisation of ``e'' = -omega^2 e - 2 omega e' + f`` (eq. (4), ``e = y - y_g``,
    ``omega = alpha / 2``) on a uniform grid, with ``f`` piecewise linear (first-order hold).

    The recurrence ``x_{k+1} = Phi x_k + G1 f_k + G2 f_{k+1}`` (``x = [e, e']``) is run as two
    second-order IIR filters (outputs ``e`` and ``e'``) from zero state plus the analytic free
    response, so a rollout is two ``lfilter`` calls.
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
def _filter(alpha: float, n_grid: int) -> _CriticallyDampedFilter:
    return _CriticallyDampedFilter(alpha, n_grid)


@functools.lru_cache(maxsize=64)
def _end_response(alpha: float, n_basis: int, n_grid: int) -> np.ndarray:
    """``e(1)`` of the rollout for unit weight on each kernel (unit amplitude), (N,)."""
    r = _filter(alpha, n_grid).end_weights() @ _grid_basis(n_basis, n_grid)
    r.setflags(write=False)
    return r


@functools.lru_cache(maxsize=64)
def _fit_kernels(n_basis: int, n_fit: int) -> np.ndarray:
    """Unnormalised kernels Psi_i (6) on the uniform fit grid, (G_fit, N), read-only."""
    c, h = kernel_parameters(n_basis)
    x = 1.0 - np.linspace(0.0, 1.0, n_fit)
    psi = np.exp(-h[None, :] * (x[:, None] - c[None, :]) ** 2)
    psi.setflags(write=False)
    return psi


@functools.lru_cache(maxsize=16)
def _grid_basis(n_basis: int, n_grid: int) -> np.ndarray:
    """Normalised basis times the phase ``(1 - s_loc)`` on the rollout grid, (G, N), read-only."""
    c, h = kernel_parameters(n_basis)
    s = np.linspace(0.0, 1.0, n_grid)
    phi = normalised_basis(s, c, h) * (1.0 - s)[:, None]
    phi.setflags(write=False)
    return phi


def _interp_rows(table: np.ndarray, s_loc: np.ndarray) -> np.ndarray:
    """Linear interpolation of a uniform table (G, D) on [0, 1] at ``s_loc`` (K,), vectorised."""
    g = len(table)
    x = np.clip(s_loc, 0.0, 1.0) * (g - 1)
    j = np.minimum(x.astype(int), g - 2)
    a = (x - j)[:, None]
    return (1.0 - a) * table[j] + a * table[j + 1]


# --------------------------------------------------------------------------------------------
# Demonstration preprocessing
# --------------------------------------------------------------------------------------------


def _check_demo(s, y, n_basis: int, name: str = "y") -> tuple[np.ndarray, np.ndarray]:
    """Validates a demonstration and returns (s normalised to [0, 1], y as (K, D))."""
    s = _as_1d_phase(s)
    y = np.asarray(y, dtype=float)
    if y.ndim == 1:
        y = y[:, None]
    if y.ndim != 2 or y.shape[0] != s.shape[0]:
        raise ValueError(f"{name} must have shape (K, D) with K = len(s) = {len(s)}, "
                         f"got {y.shape}")
    if y.shape[1] < 1:
        raise ValueError(f"{name} has no dimension (shape {y.shape})")
    if not np.all(np.isfinite(y)):
        bad = np.argwhere(~np.isfinite(y))[0]
        raise ValueError(f"{name} contains NaN or inf (first at sample {bad[0]}, "
                         f"dimension {bad[1]})")
    if np.any(s < -1e-9) or np.any(s > 1.0 + 1e-9):
        raise ValueError(f"s must lie in [0, 1], got values in [{s.min()}, {s.max()}]")
    ds = np.diff(s)
    if np.any(ds < 0):
        k = int(np.argmax(ds < 0))
        raise ValueError(f"s must be non-decreasing (monotonic), but s[{k + 1}] = {s[k + 1]} "
                         f"< s[{k}] = {s[k]}")
    if np.any(ds == 0):  # repeated time stamps: average the samples that share one
        keep = np.concatenate([[True], ds > 0])
        groups = np.cumsum(keep) - 1
        counts = np.bincount(groups)
        y = np.stack([np.bincount(groups, weights=y[:, d]) / counts
                      for d in range(y.shape[1])], axis=1)
        s = s[keep]
    if len(s) < n_basis:
        raise ValueError(f"fewer distinct samples ({len(s)}) than kernels (n_basis = {n_basis})")
    if s[-1] - s[0] <= 0:
        raise ValueError("s spans no interval")
    # The demonstration defines the MP from its first to its last sample.
    s = (s - s[0]) / (s[-1] - s[0])
    return s, y


def _resample(s: np.ndarray, y: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    grid = np.linspace(0.0, 1.0, n)
    if len(s) == n and np.allclose(s, grid, atol=1e-12, rtol=0):
        return grid, y
    return grid, np.stack([np.interp(grid, s, y[:, d]) for d in range(y.shape[1])], axis=1)


class _JsonFile:
    """``save``/``load`` of a record class through its ``to_dict``/``from_dict`` (JSON file)."""

    def save(self, path) -> None:
        """Writes the object to a JSON file (exact round trip with :meth:`load`)."""
        _write_json(path, self.to_dict())

    @classmethod
    def load(cls, path):
        """Reads an object written by :meth:`save` (ValueError naming a bad file or field)."""
        return cls.from_dict(_read_json(path))


# --------------------------------------------------------------------------------------------
# Dmp
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Dmp(_JsonFile):
    """D one-dimensional DMPs (eqs. (4)-(6)) sharing the phase ``s_loc``.

    Build one with :meth:`fit`; objects are immutable (``with_goal`` returns a new one).

    Attributes:
        weights: (N, D) kernel weights ``w_i`` of (5).
        y0: (D,) start ``y(0)``.
        goal: (D,) goal ``y_g``.
        dy0: (D,) initial slope ``y'(0)`` (taken from the demonstration).
        amplitude: (D,) the forcing amplitude ``a`` used at fit time.
        goal_scaled: (D,) bool; True where ``a = y_g - y_0`` (eq. (5)), False where the
            amplitude rule applies (``a`` fixed to the demonstration's range): the start-goal
            distance was below ``GOAL_RATIO_MIN`` of the range or below the fit's
            ``min_goal_distance`` (module doc).
        alpha: gain of (4); ``beta = alpha / 4``.
        n_grid: size of the rollout table.
    """

    weights: np.ndarray
    y0: np.ndarray
    goal: np.ndarray
    dy0: np.ndarray
    amplitude: np.ndarray
    goal_scaled: np.ndarray
    alpha: float = DEFAULT_ALPHA
    n_grid: int = ROLLOUT_GRID

    def __post_init__(self):
        w = np.array(self.weights, dtype=float)
        if w.ndim != 2 or w.shape[0] < 2:
            raise ValueError(f"weights must have shape (N >= 2, D), got {w.shape}")
        d = w.shape[1]
        fields = {"weights": w}
        for name in ("y0", "goal", "dy0", "amplitude"):
            a = np.array(getattr(self, name), dtype=float).reshape(-1)
            if a.shape != (d,) or not np.all(np.isfinite(a)):
                raise ValueError(f"{name} must be {d} finite numbers, got {getattr(self, name)!r}")
            fields[name] = a
        fields["goal_scaled"] = np.array(self.goal_scaled, dtype=bool).reshape(-1)
        if fields["goal_scaled"].shape != (d,):
            raise ValueError(f"goal_scaled must be {d} booleans")
        if not np.all(np.isfinite(w)):
            raise ValueError("weights contain NaN or inf")
        if not (np.isfinite(self.alpha) and self.alpha > 0):
            raise ValueError(f"alpha must be positive, got {self.alpha}")
        if int(self.n_grid) != self.n_grid or self.n_grid < 3:
            raise ValueError(f"n_grid must be an integer >= 3, got {self.n_grid}")
        for name, a in fields.items():
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        object.__setattr__(self, "alpha", float(self.alpha))
        object.__setattr__(self, "n_grid", int(self.n_grid))
        object.__setattr__(self, "_table", None)

    # ---- properties -------------------------------------------------------------------------

    @property
    def n_basis(self) -> int:
        return self.weights.shape[0]

    @property
    def dim(self) -> int:
        return self.weights.shape[1]

    @property
    def beta(self) -> float:
        return self.alpha / 4.0

    def forcing_amplitude(self) -> np.ndarray:
        """``a`` of eq. (5) for the current start and goal, (D,) (see the amplitude rule)."""
        return np.where(self.goal_scaled, self.goal - self.y0, self.amplitude)

    # ---- fitting ----------------------------------------------------------------------------

    @classmethod
    def fit(cls, s, y, n_basis: int = DEFAULT_N_BASIS, alpha: float = DEFAULT_ALPHA,
            n_grid: int = ROLLOUT_GRID, min_goal_distance=0.0) -> Dmp:
        """Fits the DMP to a demonstration (LWR on the target forcing term, see module doc).

        Args:
            s: (K,) phase values ``s_loc`` of the samples, non-decreasing in [0, 1], any spacing
                (repeated values are averaged; the span is renormalised to [0, 1]).
            y: (K, D) samples (or (K,) for D = 1).
            n_basis: number of kernels N_w.
            alpha: gain of (4) (``beta = alpha / 4``).
            n_grid: size of the rollout table.
            min_goal_distance: absolute floor of the amplitude rule in the units of ``y``, a
                scalar for every dimension or (D,): a dimension is goal-scaled only if
                ``|y_g - y_0| >= max(GOAL_RATIO_MIN * range, min_goal_distance)``. 0 (the
                default) leaves the ratio test alone; physical builders pass
                :data:`POSITION_GOAL_FLOOR` etc.

        Returns:
            The fitted :class:`Dmp`; it starts on ``y[0]`` and ends on ``y[-1]``.

        Raises:
            ValueError: NaN/inf, non-monotonic or out-of-range ``s``, wrong shapes, fewer
                samples than kernels; a negative, non-finite or wrongly shaped
                ``min_goal_distance``.
        """
        if int(n_basis) != n_basis or n_basis < 2:
            raise ValueError(f"n_basis must be an integer >= 2, got {n_basis!r}")
        n_basis = int(n_basis)
        if not (np.isfinite(alpha) and alpha > 0):
            raise ValueError(f"alpha must be positive, got {alpha}")
        s, y = _check_demo(s, y, n_basis)
        floor = _goal_floor(min_goal_distance, y.shape[1])
        n_fit = max(FIT_GRID, 10 * n_basis)
        grid, yg = _resample(s, y, n_fit)
        step = grid[1] - grid[0]
        dy, ddy = _derivatives(yg, step, n_basis)
        y0, goal = yg[0], yg[-1]
        rng = yg.max(axis=0) - yg.min(axis=0)
        distance = np.abs(goal - y0)
        goal_scaled = (distance >= GOAL_RATIO_MIN * rng) & (distance >= floor) & (distance > 0)
        amplitude = np.where(goal_scaled, goal - y0, np.where(rng > 0, rng, 1.0))
        beta = alpha / 4.0
        f_target = ddy - alpha * (beta * (goal - yg) - dy)  # eq. (4) solved for f
        # LWR per kernel: w_i = sum Psi_i xi f / sum Psi_i xi^2, xi = (1 - s) a (eq. (5)).
        x = 1.0 - grid
        psi = _fit_kernels(n_basis, n_fit)  # (G_fit, N)
        num = psi.T @ (x[:, None] * f_target)  # (N, D)
        den = psi.T @ (x * x)  # (N,)
        den = den + RIDGE * den.max()
        weights = num / (den[:, None] * amplitude[None, :])
        dy0 = _initial_slope(s, y)
        dmp = cls(weights=weights, y0=y0, goal=goal, dy0=dy0, amplitude=amplitude,
                  goal_scaled=goal_scaled, alpha=alpha, n_grid=n_grid)
        return dmp._with_end_on_goal()

    def _with_end_on_goal(self) -> Dmp:
        """The smallest weight change that makes the integrated rollout end on ``y_g``."""
        flt = _filter(self.alpha, self.n_grid)
        a = self.forcing_amplitude()
        # End value of e = y - y_g: free response plus sum_i w_i a r_i(1) (rollout is linear).
        r_end = _end_response(self.alpha, self.n_basis, self.n_grid)  # (N,)
        e_free = flt.free(self.y0 - self.goal, self.dy0, np.ones(1))[0][-1]
        e_end = e_free + (r_end @ self.weights) * a
        dw = -np.outer(r_end, e_end / a) / (r_end @ r_end)
        return Dmp(weights=self.weights + dw, y0=self.y0, goal=self.goal, dy0=self.dy0,
                   amplitude=self.amplitude, goal_scaled=self.goal_scaled, alpha=self.alpha,
                   n_grid=self.n_grid)

    # ---- rollout ----------------------------------------------------------------------------

    def table(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The rollout table: (s_loc (G,), y (G, D), dy/ds_loc (G, D)), integrated once."""
        if self._table is None:
            flt = _filter(self.alpha, self.n_grid)
            f = _grid_basis(self.n_basis, self.n_grid) @ (self.weights * self.forcing_amplitude())
            e_f, v_f = flt.forced(f)
            e_0, v_0 = flt.free(self.y0 - self.goal, self.dy0)
            y = self.goal + e_0 + e_f
            dy = v_0 + v_f
            y.setflags(write=False)
            dy.setflags(write=False)
            object.__setattr__(self, "_table", (flt.s, y, dy))
        return self._table

    def rollout(self, s) -> tuple[np.ndarray, np.ndarray]:
        """Value and slope of the DMP at phase values ``s_loc`` (clipped to [0, 1]).

        Args:
            s: (K,) phase values (a scalar gives K = 1).

        Returns:
            (y (K, D), dy/ds_loc (K, D)), linearly interpolated from the rollout table.
        """
        s = _as_1d_phase(np.atleast_1d(s))
        _, y, dy = self.table()
        return _interp_rows(y, s), _interp_rows(dy, s)

    # ---- spatial scaling --------------------------------------------------------------------

    def with_goal(self, y_g) -> Dmp:
        """The same DMP with a new goal (spatial scaling, eq. (5)); start unchanged.

        Goal-scaled dimensions scale their forcing term by the new ``y_g - y_0`` (the shape is
        kept, stretched); amplitude-rule dimensions (a start-goal distance below the ratio or the
        absolute floor of the fit, module doc) keep their forcing term, and the attractor of (4)
        carries them to the new goal without stretching what they did.
        """
        return self.with_start_and_goal(self.y0, y_g)

    def with_start_and_goal(self, y0, y_g) -> Dmp:
        """The same DMP between a new start and a new goal (re-integrated on first use).

        The initial slope of a goal-scaled dimension scales with ``(y_g - y_0)`` so the normalised
        solution ``(y - y_0) / (y_g - y_0)`` is unchanged and the goal is still met exactly; a pure
        translation (start and goal shifted alike) translates the rollout.
        """
        y0 = self._vector(y0, "y0")
        y_g = self._vector(y_g, "y_g")
        old = self.goal - self.y0
        new = y_g - y0
        ratio = np.where(self.goal_scaled & (old != 0), new / np.where(old != 0, old, 1.0), 1.0)
        return Dmp(weights=self.weights, y0=y0, goal=y_g, dy0=self.dy0 * ratio,
                   amplitude=self.amplitude, goal_scaled=self.goal_scaled, alpha=self.alpha,
                   n_grid=self.n_grid)

    def _vector(self, v, name: str) -> np.ndarray:
        v = np.asarray(v, dtype=float).reshape(-1)
        if v.shape != (self.dim,):
            raise ValueError(f"{name} must have {self.dim} entries, got shape {v.shape}")
        if not np.all(np.isfinite(v)):
            raise ValueError(f"{name} contains NaN or inf")
        return v

    # ---- files ------------------------------------------------------------------------------

    def to_dict(self) -> dict:
        """A JSON-ready dict (floats are written with 17 digits: the round trip is exact)."""
        return {"type": "Dmp", "version": FORMAT_VERSION, "alpha": self.alpha,
                "n_grid": self.n_grid, "weights": self.weights.tolist(),
                "y0": self.y0.tolist(), "goal": self.goal.tolist(), "dy0": self.dy0.tolist(),
                "amplitude": self.amplitude.tolist(),
                "goal_scaled": self.goal_scaled.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> Dmp:
        """Inverse of :meth:`to_dict` (raises ValueError naming a missing or bad field)."""
        _check_type(d, "Dmp")
        try:
            return cls(weights=np.array(d["weights"], dtype=float), y0=d["y0"], goal=d["goal"],
                       dy0=d["dy0"], amplitude=d["amplitude"], goal_scaled=d["goal_scaled"],
                       alpha=d["alpha"], n_grid=d["n_grid"])
        except KeyError as e:
            raise ValueError(f"Dmp record lacks the field {e}") from None


def _goal_floor(value, dim: int, name: str = "min_goal_distance") -> np.ndarray:
    """An amplitude-rule floor (``min_goal_distance`` of :meth:`Dmp.fit`) as (D,) finite,
    non-negative floats; a scalar is broadcast. ValueError naming ``name`` otherwise."""
    try:
        floor = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number or {dim} numbers, got {value!r}") from None
    if floor.ndim == 0:
        floor = np.full(dim, float(floor))
    if floor.shape != (dim,):
        raise ValueError(f"{name} must be a scalar or have {dim} entries (one per dimension), "
                         f"got shape {floor.shape}")
    if not np.all(np.isfinite(floor)):
        raise ValueError(f"{name} must be finite, got {floor.tolist()}")
    if np.any(floor < 0):
        raise ValueError(f"{name} must be >= 0, got {floor.tolist()}")
    return floor


def _derivatives(y: np.ndarray, step: float, n_basis: int) -> tuple[np.ndarray, np.ndarray]:
    """``y'`` and ``y''`` of a uniformly resampled demonstration by Savitzky-Golay filters.

    Local cubic fits over SAVGOL_WINDOW kernel spacings keep what the kernels can represent
    (they cannot resolve finer detail anyway), while sample noise, which plain double
    differencing would amplify by ``1 / step^2``, is averaged out before the regression.

    Args:
        y: (G, D) samples on a uniform grid of spacing ``step``.
        step: grid spacing in ``s_loc``.
        n_basis: number of kernels (sets the window).

    Returns:
        (dy (G, D), ddy (G, D)).
    """
    n = len(y)
    win = max(5, int(SAVGOL_WINDOW * (n - 1) / (n_basis - 1)) | 1)
    win = min(win, (n // 4) | 1)  # odd, and never most of the demonstration
    dy = scipy.signal.savgol_filter(y, win, 3, deriv=1, delta=step, axis=0, mode="interp")
    ddy = scipy.signal.savgol_filter(y, win, 3, deriv=2, delta=step, axis=0, mode="interp")
    return dy, ddy


def _initial_slope(s: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Robust ``y'(0)``: slope of a least-squares quadratic over the first 2 % of the phase
    (at least 5 samples), so noise in the first samples is not amplified."""
    n = max(5, int(np.searchsorted(s, 0.02, side="right")))
    n = min(n, len(s))
    ss, yy = s[:n], y[:n]
    v = np.vander(ss, 3, increasing=True)  # [1, s, s^2]
    coef, *_ = np.linalg.lstsq(v, yy - yy[0], rcond=None)
    return coef[1]


def _check_type(d, expected: str) -> None:
    if not isinstance(d, dict):
        raise ValueError(f"expected a {expected} record (a JSON object), got {type(d).__name__}")
    if d.get("type") != expected:
        raise ValueError(f"expected a record of type {expected!r}, got {d.get('type')!r}")
    if d.get("version") != FORMAT_VERSION:
        raise ValueError(f"{expected} record has format version {d.get('version')!r}, "
                         f"this library reads {FORMAT_VERSION}")


def _write_json(path, d: dict) -> None:
    Path(path).write_text(json.dumps(d, indent=1))


def _read_json(path) -> dict:
    p = Path(path)
    try:
        return json.loads(p.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{p}: not a valid JSON DMP file ({e})") from None


# --------------------------------------------------------------------------------------------
# Quaternions (w, x, y, z), vectorised over rows
# --------------------------------------------------------------------------------------------
















# --------------------------------------------------------------------------------------------
# QuaternionDmp
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class QuaternionDmp(_JsonFile):
    """Orientation DMP on unit quaternions (Ude et al. 2014, Abu-Dakka et al. 2015 style).

    The rotation vector ``r = 2 log(q * q_g^-1)`` (world axes) of the orientation relative to the
    goal follows a 3-D :class:`Dmp` (eqs. (4)-(6)) from ``r_0`` to 0 on the shared phase; the
    orientation is ``q = exp(r / 2) * q_g``, unit norm by construction, and its angular rate per
    ``s_loc`` is ``omega = J_l(r) r'`` (world axes, ``dq/ds = 0.5 [0, omega] * q``).

    Attributes:
        dmp: the 3-D DMP of ``r`` (its goal is 0).
        goal: (4,) goal orientation ``q_g`` (w, x, y, z).
    """

    dmp: Dmp
    goal: np.ndarray

    def __post_init__(self):
        if not isinstance(self.dmp, Dmp) or self.dmp.dim != 3:
            raise ValueError("QuaternionDmp needs a 3-D Dmp of the rotation vector")
        g = check_quats(np.reshape(self.goal, (1, -1)), "goal")[0]
        g.setflags(write=False)
        object.__setattr__(self, "goal", g)
        object.__setattr__(self, "_table", None)

    @property
    def start(self) -> np.ndarray:
        """(4,) the start orientation ``q(0)``."""
        return quat_multiply(rotvec_to_quat(self.dmp.y0), self.goal)

    @classmethod
    def fit(cls, s, quats_wxyz, n_basis: int = DEFAULT_N_BASIS, alpha: float = DEFAULT_ALPHA,
            n_grid: int = ROLLOUT_GRID, min_goal_angle=0.0) -> QuaternionDmp:
        """Fits the orientation DMP to a demonstration.

        The demonstration is first made sign-continuous (hemisphere-consistent), so a path that
        crosses ``w = 0`` is not read as a jump; its last sample becomes the goal.

        :meth:`with_goal` moves the start ``r_0`` of the rotation-vector DMP, whose goal-scaled
        components scale by ``r_0' / r_0``: the amplitude rule applies per component, as for
        positions. A component that only trembles (``|r_0|`` and its range a few mrad) would
        otherwise blow its tremor up by the ratio; ``min_goal_angle`` is its absolute floor.

        Args:
            s: (K,) phase values, as for :meth:`Dmp.fit`.
            quats_wxyz: (K, 4) orientations (w, x, y, z); normalised here.
            n_basis, alpha, n_grid: as for :meth:`Dmp.fit`.
            min_goal_angle: ``min_goal_distance`` (rad) of the rotation-vector DMP, scalar or
                (3,) (world axes); 0 (the default) is off, :data:`ROTATION_GOAL_FLOOR` suits
                hand-guided demonstrations.

        Returns:
            The fitted :class:`QuaternionDmp`.

        Raises:
            ValueError: bad quaternions or phase (as for :meth:`Dmp.fit`), a bad
                ``min_goal_angle``.
        """
        q = check_quats(quats_wxyz, "quats_wxyz")
        s = _as_1d_phase(s)
        if len(s) != len(q):
            raise ValueError(f"quats_wxyz has {len(q)} samples but s has {len(s)}")
        q = make_sign_continuous(q)
        goal = q[-1]
        r = quat_to_rotvec(quat_multiply(q, quat_conjugate(goal)[None, :]))
        r[-1] = 0.0  # exactly the goal
        floor = _goal_floor(min_goal_angle, 3, "min_goal_angle")
        return cls(dmp=Dmp.fit(s, r, n_basis=n_basis, alpha=alpha, n_grid=n_grid,
                               min_goal_distance=floor), goal=goal)

    def rollout(self, s) -> tuple[np.ndarray, np.ndarray]:
        """Orientation and angular rate at phase values ``s_loc``.

        Args:
            s: (K,) phase values.

        Returns:
            (quats_wxyz (K, 4) unit, omega_per_s (K, 3) world axes, rad per unit ``s_loc``).
        """
        r, dr = self.dmp.rollout(s)
        return self._quats(r), so3_left_jacobian_apply(r, dr)

    def _quats(self, r: np.ndarray) -> np.ndarray:
        q = quat_multiply(rotvec_to_quat(r), self.goal[None, :])
        return q / np.linalg.norm(q, axis=1, keepdims=True)

    def table(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(s_loc (G,), quats (G, 4), omega (G, 3)) on the rollout grid, computed once."""
        if self._table is None:
            s, r, dr = self.dmp.table()
            q, w = self._quats(r), so3_left_jacobian_apply(r, dr)
            q.setflags(write=False)
            w.setflags(write=False)
            object.__setattr__(self, "_table", (s, q, w))
        return self._table

    def with_goal(self, q_g) -> QuaternionDmp:
        """The same DMP from the same start to a new goal orientation (re-integrated).

        Of the two rotation vectors that represent ``q_0 * q_g^-1`` (the double cover) the one
        nearer the old ``r_0`` is kept, so a small goal change is a small change of the path.
        """
        g = check_quats(np.reshape(q_g, (1, -1)), "q_g")[0]
        rel = quat_multiply(self.start, quat_conjugate(g))
        candidates = quat_to_rotvec(np.stack([rel, -rel]))
        r0 = candidates[np.argmin(np.linalg.norm(candidates - self.dmp.y0, axis=1))]
        return QuaternionDmp(dmp=self.dmp.with_start_and_goal(r0, np.zeros(3)), goal=g)

    def to_dict(self) -> dict:
        return {"type": "QuaternionDmp", "version": FORMAT_VERSION,
                "goal": self.goal.tolist(), "dmp": self.dmp.to_dict()}

    @classmethod
    def from_dict(cls, d: dict) -> QuaternionDmp:
        _check_type(d, "QuaternionDmp")
        try:
            return cls(dmp=Dmp.from_dict(d["dmp"]), goal=np.array(d["goal"], dtype=float))
        except KeyError as e:
            raise ValueError(f"QuaternionDmp record lacks the field {e}") from None


# --------------------------------------------------------------------------------------------
# Pose DMP, an MP's DMPs, a task's DMPs
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class PoseDmp(_JsonFile):
    """TCP pose DMP: a 3-D position :class:`Dmp` and a :class:`QuaternionDmp` on one phase."""

    position: Dmp
    orientation: QuaternionDmp

    def __post_init__(self):
        if not isinstance(self.position, Dmp) or self.position.dim != 3:
            raise ValueError("PoseDmp.position must be a 3-D Dmp")
        if not isinstance(self.orientation, QuaternionDmp):
            raise ValueError("PoseDmp.orientation must be a QuaternionDmp")

    @classmethod
    def fit(cls, s, p, quats_wxyz, n_basis: int = DEFAULT_N_BASIS,
            alpha: float = DEFAULT_ALPHA, n_grid: int = ROLLOUT_GRID,
            min_goal_position=POSITION_GOAL_FLOOR,
            min_goal_angle=ROTATION_GOAL_FLOOR) -> PoseDmp:
        """Fits a TCP pose demonstration with the amplitude-rule floors of hand guiding.

        Args:
            s: (K,) phase values, as for :meth:`Dmp.fit`.
            p: (K, 3) positions (m).
            quats_wxyz: (K, 4) orientations (w, x, y, z).
            n_basis, alpha, n_grid: as for :meth:`Dmp.fit`.
            min_goal_position: ``min_goal_distance`` (m) of the position DMP, scalar or (3,):
                an axis whose start and goal differ by less (tremor, drift) is amplitude-scaled,
                so a moved goal translates it instead of blowing its tremor up (module doc).
            min_goal_angle: the same (rad) for the orientation (:meth:`QuaternionDmp.fit`).
                Pass 0 for either to keep the ratio test alone.

        Returns:
            The fitted :class:`PoseDmp`.

        Raises:
            ValueError: bad samples or floors (named).
        """
        p = np.asarray(p, dtype=float)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"p must have shape (K, 3), got {p.shape}")
        floor = _goal_floor(min_goal_position, 3, "min_goal_position")
        return cls(position=Dmp.fit(s, p, n_basis=n_basis, alpha=alpha, n_grid=n_grid,
                                    min_goal_distance=floor),
                   orientation=QuaternionDmp.fit(s, quats_wxyz, n_basis=n_basis, alpha=alpha,
                                                 n_grid=n_grid, min_goal_angle=min_goal_angle))

    def rollout(self, s) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(p (K, 3), dp/ds_loc (K, 3), quats (K, 4), omega per s_loc (K, 3)) at ``s``."""
        p, dp = self.position.rollout(s)
        q, w = self.orientation.rollout(s)
        return p, dp, q, w

    def translated(self, delta) -> PoseDmp:
        """Start and goal positions shifted by ``delta`` (3,): the path moves rigidly."""
        d = self.position._vector(delta, "translation")
        return PoseDmp(self.position.with_start_and_goal(self.position.y0 + d,
                                                         self.position.goal + d),
                       self.orientation)

    def with_goal(self, p_g, q_g=None) -> PoseDmp:
        """Same start, new goal position (and orientation if given): spatial scaling (5)."""
        ori = self.orientation if q_g is None else self.orientation.with_goal(q_g)
        return PoseDmp(self.position.with_goal(p_g), ori)

    def to_dict(self) -> dict:
        return {"type": "PoseDmp", "version": FORMAT_VERSION,
                "position": self.position.to_dict(), "orientation": self.orientation.to_dict()}

    @classmethod
    def from_dict(cls, d: dict) -> PoseDmp:
        _check_type(d, "PoseDmp")
        try:
            return cls(Dmp.from_dict(d["position"]), QuaternionDmp.from_dict(d["orientation"]))
        except KeyError as e:
            raise ValueError(f"PoseDmp record lacks the field {e}") from None


def _segment_phase(t, n: int, name: str) -> np.ndarray:
    t = _as_1d_phase(t, "t")
    if len(t) != n:
        raise ValueError(f"{name} has {n} samples but t has {len(t)}")
    if len(t) < 2 or t[-1] <= t[0]:
        raise ValueError(f"t must increase over the segment, got [{t[0]}, {t[-1]}]")
    return (t - t[0]) / (t[-1] - t[0])


@dataclass(frozen=True, eq=False)
class MpDmps(_JsonFile):
    """The DMPs of one MP (its control objective P, paper §II-B): any of joint (7-D Dmp),
    pose (:class:`PoseDmp`) and wrench (6-D Dmp, docs/architecture.md §3 convention)."""

    joint: Dmp | None = None
    pose: PoseDmp | None = None
    wrench: Dmp | None = None
    name: str = ""

    def __post_init__(self):
        if self.joint is None and self.pose is None and self.wrench is None:
            raise ValueError(f"MP '{self.name}': needs at least one of joint, pose, wrench")
        if self.joint is not None and (not isinstance(self.joint, Dmp) or self.joint.dim != 7):
            raise ValueError(f"MP '{self.name}': joint must be a 7-D Dmp")
        if self.pose is not None and not isinstance(self.pose, PoseDmp):
            raise ValueError(f"MP '{self.name}': pose must be a PoseDmp")
        if self.wrench is not None and (not isinstance(self.wrench, Dmp)
                                        or self.wrench.dim != 6):
            raise ValueError(f"MP '{self.name}': wrench must be a 6-D Dmp")

    @classmethod
    def holding(cls, q, name: str = "") -> MpDmps:
        """A joint DMP that holds the configuration ``q`` (7,): what a generated MP
        (``segment: null``) carries until a run plans its path
        (:func:`mpic_drake.execution.closed_loop.complete_generated_mps`)."""
        s = np.linspace(0.0, 1.0, 200)
        return cls(joint=Dmp.fit(s, np.tile(np.asarray(q, float), (len(s), 1))), name=name)

    @classmethod
    def fit_segment(cls, t, p=None, quat=None, wrench=None, q=None,
                    n_basis: int = DEFAULT_N_BASIS, alpha: float = DEFAULT_ALPHA,
                    n_grid: int = ROLLOUT_GRID, name: str = "",
                    min_goal_position=POSITION_GOAL_FLOOR, min_goal_angle=ROTATION_GOAL_FLOOR,
                    min_goal_wrench=WRENCH_GOAL_FLOOR, min_goal_joint=JOINT_GOAL_FLOOR
                    ) -> MpDmps:
        """Trains an MP's DMPs on its piece of a demonstration, ``s_loc`` = normalised time.

        The amplitude rule gets the absolute floors of a hand-guided demonstration (module doc):
        a dimension whose start and goal differ by less than its floor is amplitude-scaled, so
        a moved goal (:class:`mpic_drake.messages.GoalOffset`) carries it over by the
        attractor and never stretches its tremor. For the demonstrated goal the floors change
        nothing in the rollout.

        Args:
            t: (K,) sample times of the segment (increasing; repeated stamps are averaged).
            p: (K, 3) TCP positions (world) or None; needs ``quat`` too (a pose objective).
            quat: (K, 4) TCP orientations (w, x, y, z) or None.
            wrench: (K, 6) wrench (docs/architecture.md §3 convention) or None.
            q: (K, 7) joint positions or None.
            n_basis, alpha, n_grid: as for :meth:`Dmp.fit`.
            name: the MP's name (for messages).
            min_goal_position: floor (m) of the position DMP, scalar or (3,)
                (default :data:`POSITION_GOAL_FLOOR`, 5 mm).
            min_goal_angle: floor (rad) of the orientation's rotation vector, scalar or (3,)
                (default :data:`ROTATION_GOAL_FLOOR`, 0.04 rad).
            min_goal_wrench: floor (N, Nm) of the wrench DMP, scalar or (6,)
                (default :data:`WRENCH_GOAL_FLOOR`, 1 N and 0.1 Nm).
            min_goal_joint: floor (rad) of the joint DMP, scalar or (7,)
                (default :data:`JOINT_GOAL_FLOOR`, 0.01 rad). 0 turns any floor off.

        Returns:
            The MP's DMPs for the objectives given.

        Raises:
            ValueError: bad samples, shapes or floors (naming the MP and the argument).
        """
        if (p is None) != (quat is None):
            raise ValueError(f"MP '{name}': a pose objective needs both p and quat")
        floors = {arg: _goal_floor(value, dim, f"MP '{name}': {arg}") for arg, value, dim in (
            ("min_goal_position", min_goal_position, 3), ("min_goal_angle", min_goal_angle, 3),
            ("min_goal_wrench", min_goal_wrench, 6), ("min_goal_joint", min_goal_joint, 7))}
        kw = dict(n_basis=n_basis, alpha=alpha, n_grid=n_grid)
        joint = pose = wr = None
        if q is not None:
            q = np.asarray(q, dtype=float)
            if q.ndim != 2 or q.shape[1] != 7:
                raise ValueError(f"MP '{name}': q must have shape (K, 7), got {q.shape}")
            joint = Dmp.fit(_segment_phase(t, len(q), "q"), q,
                            min_goal_distance=floors["min_goal_joint"], **kw)
        if p is not None:
            pose = PoseDmp.fit(_segment_phase(t, len(np.asarray(p)), "p"), p, quat,
                               min_goal_position=floors["min_goal_position"],
                               min_goal_angle=floors["min_goal_angle"], **kw)
        if wrench is not None:
            wrench = np.asarray(wrench, dtype=float)
            if wrench.ndim != 2 or wrench.shape[1] != 6:
                raise ValueError(f"MP '{name}': wrench must have shape (K, 6), "
                                 f"got {wrench.shape}")
            wr = Dmp.fit(_segment_phase(t, len(wrench), "wrench"), wrench,
                         min_goal_distance=floors["min_goal_wrench"], **kw)
        return cls(joint=joint, pose=pose, wrench=wr, name=name)

    def to_dict(self) -> dict:
        return {"type": "MpDmps", "version": FORMAT_VERSION, "name": self.name,
                "joint": None if self.joint is None else self.joint.to_dict(),
                "pose": None if self.pose is None else self.pose.to_dict(),
                "wrench": None if self.wrench is None else self.wrench.to_dict()}

    @classmethod
    def from_dict(cls, d: dict) -> MpDmps:
        _check_type(d, "MpDmps")
        return cls(joint=None if d.get("joint") is None else Dmp.from_dict(d["joint"]),
                   pose=None if d.get("pose") is None else PoseDmp.from_dict(d["pose"]),
                   wrench=None if d.get("wrench") is None else Dmp.from_dict(d["wrench"]),
                   name=str(d.get("name", "")))


@dataclass(frozen=True, eq=False)
class TaskDmps(_JsonFile):
    """The DMPs of every MP of a task and the MP boundaries ``s_0 = 0 < ... < s_M = 1`` (12)."""

    boundaries: np.ndarray
    mps: tuple[MpDmps, ...]

    def __post_init__(self):
        b = np.array(self.boundaries, dtype=float).reshape(-1)
        mps = tuple(self.mps)
        if len(b) != len(mps) + 1:
            raise ValueError(f"{len(mps)} MPs need {len(mps) + 1} boundaries, got {len(b)}")
        if not (abs(b[0]) < 1e-12 and abs(b[-1] - 1.0) < 1e-12 and np.all(np.diff(b) > 0)):
            raise ValueError(f"boundaries must increase from 0 to 1, got {b.tolist()}")
        if not all(isinstance(m, MpDmps) for m in mps):
            raise ValueError("mps must be MpDmps objects")
        b.setflags(write=False)
        object.__setattr__(self, "boundaries", b)
        object.__setattr__(self, "mps", mps)

    @property
    def num_mps(self) -> int:
        return len(self.mps)

    def to_dict(self) -> dict:
        return {"type": "TaskDmps", "version": FORMAT_VERSION,
                "boundaries": self.boundaries.tolist(), "mps": [m.to_dict() for m in self.mps]}

    @classmethod
    def from_dict(cls, d: dict) -> TaskDmps:
        _check_type(d, "TaskDmps")
        try:
            return cls(boundaries=d["boundaries"], mps=[MpDmps.from_dict(m) for m in d["mps"]])
        except KeyError as e:
            raise ValueError(f"TaskDmps record lacks the field {e}") from None
