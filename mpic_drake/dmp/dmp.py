"""The 1-D DMPs of eqs. (4)-(6) on the MPC's progress variable (docs/architecture.md §4.1).

One 1-D DMP per dimension, all sharing the increasing phase ``s_loc`` in [0, 1] and with no
temporal factor tau (the path dynamics of the MPIC-PF give the timing, paper §II-C):

    y'' = alpha (beta (y_g - y) - y') + f(s_loc)                                          (4)
    f(s_loc) = sum_i w_i Psi_i / sum_i Psi_i * (1 - s_loc) * a                              (5)
    Psi_i = exp(-h_i ((1 - s_loc) - c_i)^2)                                                 (6)

with ``beta = alpha / 4`` (critical damping) and primes meaning d/ds_loc. The paper's amplitude
factor is ``a = y_g - y_0``. **Amplitude rule** (docs/architecture.md §4.1): where the
demonstration's start-goal distance is tiny -- a force that starts and ends at 0 N, an axis that
does not move -- ``y_g - y_0`` would make (5) vanish and the regression divide by ~0, and a new
goal would multiply whatever the dimension did by ``(y_g' - y_0) / (y_g - y_0)``. A dimension is
therefore goal-scaled only if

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

The builders of physical DMPs (:meth:`mpic_drake.dmp.pose.PoseDmp.fit`,
:meth:`mpic_drake.dmp.task_dmps.MpDmps.fit_segment`) pass the floors :data:`POSITION_GOAL_FLOOR`,
:data:`ROTATION_GOAL_FLOOR`, :data:`WRENCH_GOAL_FLOOR` and :data:`JOINT_GOAL_FLOOR`: a start-goal
change smaller than these is what a hand-guiding worker does without intending to (tremor,
drift, the spread of the pressing force), not a motion to be stretched onto a new goal.

Kernels: centres ``c_i`` evenly spaced on the phase ``1 - s_loc`` over [0, 1] (the phase is linear
in ``s_loc``, so even spacing gives every part of the motion the same resolution), widths so that
neighbours overlap at ``exp(-KERNEL_OVERLAP)``.

Weights: locally weighted regression (Schaal et al.; paper ref. [22]) of the target forcing term
``f_t = y'' - alpha (beta (y_g - y) - y')`` of the demonstration resampled on a uniform ``s_loc``
grid (derivatives: :mod:`mpic_drake.dmp.demonstration`), one weighted least-squares problem per
kernel with the regressor ``(1 - s_loc) a`` and a small ridge term.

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

Rollout: (4) is integrated once per DMP into a table on a uniform grid
(:mod:`mpic_drake.dmp.integrator`); values and slopes ``dy/ds_loc`` at any ``s_loc`` are linear
interpolations of the table. Orientations: :mod:`mpic_drake.dmp.quaternion`.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from mpic_drake.dmp.demonstration import (
    as_1d_phase,
    check_demo,
    derivatives,
    goal_floor,
    initial_slope,
    resample,
)
from mpic_drake.dmp.integrator import damped_filter
from mpic_drake.dmp.json_file import JsonFile

DEFAULT_N_BASIS = 50
DEFAULT_ALPHA = 64.0
ROLLOUT_GRID = 2001  # rollout table size on s_loc in [0, 1]
FIT_GRID = 2000  # demonstrations are resampled on max(FIT_GRID, 10 N_w) uniform points
GOAL_RATIO_MIN = 0.05  # |y_g - y_0| below this fraction of the range: amplitude rule
KERNEL_OVERLAP = 0.5  # neighbouring kernels cross at exp(-KERNEL_OVERLAP)
RIDGE = 1e-10  # ridge term of the LWR, relative to the kernel's weighted regressor energy

# Absolute floors of the amplitude rule for demonstrations guided by hand (module doc): above a
# hand's tremor, drift and force spread, below the shortest deliberate move of the showcases
# (docs/architecture.md §8.3 gives the figures they were chosen on).
POSITION_GOAL_FLOOR = 5e-3  # m
ROTATION_GOAL_FLOOR = 0.04  # rad, per rotation-vector component: 5 mm at the handle's lever
WRENCH_GOAL_FLOOR = (1.0, 1.0, 1.0, 0.1, 0.1, 0.1)  # N, Nm (docs/architecture.md §3 order)
JOINT_GOAL_FLOOR = 0.01  # rad: 5 mm at a ~0.5 m lever

# Sizes a DMP may have (checked before anything is allocated, in files and in fit's arguments).
# The rollout is the exact discretisation of (4) (mpic_drake.dmp.integrator), so the default
# 2001-point table is converged; 100001 points (a phase step of 1e-5) is 50 times finer than
# that. 1000 kernels is 20 times the default and finer than any hand-guided demonstration
# resolves. The basis table of the rollout holds n_grid x n_basis numbers: at most 1e7 (80 MB).
N_GRID_MIN, N_GRID_MAX = 3, 100_001
N_BASIS_MIN, N_BASIS_MAX = 2, 1000
GRID_BASIS_MAX = 10_000_000


def check_count(value, name: str, low: int, high: int) -> int:
    """``value`` as an int if it is a whole number in ``[low, high]``.

    Args:
        value: the count (an int, or a float with no fraction; not a bool or a string).
        name: the field's or the argument's name, for the message.
        low, high: the bounds.

    Raises:
        ValueError: naming ``name`` and the value, e.g.
            ``n_grid must be a whole number in [3, 100001], got 2.5``.
    """
    number = isinstance(value, int | float | np.integer | np.floating) and not isinstance(
        value, bool | np.bool_)
    if not (number and np.isfinite(value) and float(value).is_integer()
            and low <= value <= high):
        shown = value.item() if isinstance(value, np.generic) else value
        raise ValueError(f"{name} must be a whole number in [{low}, {high}], got {shown!r}")
    return int(value)


def check_alpha(alpha) -> float:
    """``alpha`` of (4) as a float if it is a finite positive number (ValueError otherwise)."""
    if (not isinstance(alpha, int | float | np.integer | np.floating) or isinstance(alpha, bool)
            or not (np.isfinite(alpha) and alpha > 0)):
        shown = alpha.item() if isinstance(alpha, np.generic) else alpha
        raise ValueError(f"alpha must be a positive number, got {shown!r}")
    return float(alpha)


def check_sizes(n_basis, n_grid) -> tuple[int, int]:
    """``(n_basis, n_grid)`` as ints, each within its bounds and their product (the rollout's
    basis table) at most :data:`GRID_BASIS_MAX` (ValueError naming the field otherwise)."""
    n_basis = check_count(n_basis, "n_basis", N_BASIS_MIN, N_BASIS_MAX)
    n_grid = check_count(n_grid, "n_grid", N_GRID_MIN, N_GRID_MAX)
    if n_basis * n_grid > GRID_BASIS_MAX:
        raise ValueError(f"n_grid x n_basis = {n_grid} x {n_basis} = {n_grid * n_basis} exceeds "
                         f"{GRID_BASIS_MAX} (the rollout's basis table); lower n_grid")
    return n_basis, n_grid


def kernel_parameters(n_basis: int) -> tuple[np.ndarray, np.ndarray]:
    """Centres ``c_i`` and widths ``h_i`` of eq. (6) on the phase ``1 - s_loc``.

    Args:
        n_basis: number of kernels N_w (>= 2).

    Returns:
        (c (N,), h (N,)): centres evenly spaced on [0, 1], widths such that neighbouring kernels
        cross at ``exp(-KERNEL_OVERLAP)``.
    """
    n_basis = check_count(n_basis, "n_basis", N_BASIS_MIN, N_BASIS_MAX)
    c = np.linspace(0.0, 1.0, n_basis)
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



@functools.lru_cache(maxsize=64)
def _end_response(alpha: float, n_basis: int, n_grid: int) -> np.ndarray:
    """``e(1)`` of the rollout for unit weight on each kernel (unit amplitude), (N,)."""
    r = damped_filter(alpha, n_grid).end_weights() @ _grid_basis(n_basis, n_grid)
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


@dataclass(frozen=True, eq=False, kw_only=True)
class Dmp(JsonFile):
    """D one-dimensional DMPs (eqs. (4)-(6)) sharing the phase ``s_loc``.

    Build one with :meth:`fit`; objects are immutable (``with_goal`` returns a new one).
    The fields are keyword-only; their order is the key order of the JSON record.

    Attributes:
        alpha: gain of (4); ``beta = alpha / 4``.
        n_grid: size of the rollout table.
        weights: (N, D) kernel weights ``w_i`` of (5).
        y0: (D,) start ``y(0)``.
        goal: (D,) goal ``y_g``.
        dy0: (D,) initial slope ``y'(0)`` (taken from the demonstration).
        amplitude: (D,) the forcing amplitude ``a`` used at fit time.
        goal_scaled: (D,) bool; True where ``a = y_g - y_0`` (eq. (5)), False where the
            amplitude rule applies (``a`` fixed to the demonstration's range): the start-goal
            distance was below ``GOAL_RATIO_MIN`` of the range or below the fit's
            ``min_goal_distance`` (module doc).
    """

    alpha: float
    n_grid: int
    weights: np.ndarray
    y0: np.ndarray
    goal: np.ndarray
    dy0: np.ndarray
    amplitude: np.ndarray
    goal_scaled: np.ndarray

    def __post_init__(self):
        n_grid = check_count(self.n_grid, "n_grid", N_GRID_MIN, N_GRID_MAX)
        check_alpha(self.alpha)
        try:
            w = np.array(self.weights, dtype=float)
        except (TypeError, ValueError):
            raise ValueError("weights must be an (N, D) table of numbers") from None
        if w.ndim != 2 or w.shape[0] < 2:
            raise ValueError(f"weights must have shape (N >= 2, D), got {w.shape}")
        check_sizes(w.shape[0], n_grid)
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
        for name, a in fields.items():
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        object.__setattr__(self, "alpha", float(self.alpha))
        object.__setattr__(self, "n_grid", n_grid)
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
                ``min_goal_distance``; ``n_basis`` or ``n_grid`` not a whole number within
                :data:`N_BASIS_MAX`, :data:`N_GRID_MAX`, :data:`GRID_BASIS_MAX` (checked
                before anything is allocated).
        """
        n_basis, n_grid = check_sizes(n_basis, n_grid)
        check_alpha(alpha)
        s, y = check_demo(s, y, n_basis)
        floor = goal_floor(min_goal_distance, y.shape[1])
        n_fit = max(FIT_GRID, 10 * n_basis)
        grid, yg = resample(s, y, n_fit)
        step = grid[1] - grid[0]
        dy, ddy = derivatives(yg, step, n_basis)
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
        dy0 = initial_slope(s, y)
        dmp = cls(weights=weights, y0=y0, goal=goal, dy0=dy0, amplitude=amplitude,
                  goal_scaled=goal_scaled, alpha=alpha, n_grid=n_grid)
        return dmp._with_end_on_goal()

    def _with_end_on_goal(self) -> Dmp:
        """The smallest weight change that makes the integrated rollout end on ``y_g``."""
        flt = damped_filter(self.alpha, self.n_grid)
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
            flt = damped_filter(self.alpha, self.n_grid)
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
        s = as_1d_phase(np.atleast_1d(s))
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
