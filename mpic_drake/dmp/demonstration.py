"""A demonstration as the DMP fit reads it: checked, resampled and differentiated.

The fit of :meth:`mpic_drake.dmp.dmp.Dmp.fit` takes irregular, noisy samples of a human
demonstration: the phase values are checked and normalised to [0, 1], repeated stamps averaged,
the samples resampled on a uniform grid, and the derivatives taken by Savitzky-Golay filters over
:data:`SAVGOL_WINDOW` kernel spacings, so sample noise does not feed amplified into the
regression. Also here: the amplitude-rule floors as arguments (:func:`goal_floor`).
"""

from __future__ import annotations

import numpy as np
import scipy.signal

SAVGOL_WINDOW = 1.5  # Savitzky-Golay window for the derivatives, in kernel spacings


def as_1d_phase(s, name: str = "s") -> np.ndarray:
    """``s`` as a 1-D float array of finite phase values (ValueError naming ``name``)."""
    s = np.asarray(s, dtype=float)
    if s.ndim != 1:
        raise ValueError(f"{name} must be a 1-D array of phase values, got shape {s.shape}")
    if not np.all(np.isfinite(s)):
        raise ValueError(f"{name} contains NaN or inf")
    return s


def check_demo(s, y, n_basis: int, name: str = "y") -> tuple[np.ndarray, np.ndarray]:
    """Validates a demonstration and returns (s normalised to [0, 1], y as (K, D)).

    Samples that share a phase value are averaged.

    Raises:
        ValueError: NaN/inf, wrong shapes, ``s`` outside [0, 1] or decreasing, fewer distinct
            samples than ``n_basis``.
    """
    s = as_1d_phase(s)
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


def resample(s: np.ndarray, y: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """``y`` (K, D) sampled at ``s`` linearly resampled on ``n`` uniform points of [0, 1]."""
    grid = np.linspace(0.0, 1.0, n)
    if len(s) == n and np.allclose(s, grid, atol=1e-12, rtol=0):
        return grid, y
    return grid, np.stack([np.interp(grid, s, y[:, d]) for d in range(y.shape[1])], axis=1)


def goal_floor(value, dim: int, name: str = "min_goal_distance") -> np.ndarray:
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


def derivatives(y: np.ndarray, step: float, n_basis: int) -> tuple[np.ndarray, np.ndarray]:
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


def initial_slope(s: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Robust ``y'(0)``: slope of a least-squares quadratic over the first 2 % of the phase
    (at least 5 samples), so noise in the first samples is not amplified."""
    n = max(5, int(np.searchsorted(s, 0.02, side="right")))
    n = min(n, len(s))
    ss, yy = s[:n], y[:n]
    v = np.vander(ss, 3, increasing=True)  # [1, s, s^2]
    coef, *_ = np.linalg.lstsq(v, yy - yy[0], rcond=None)
    return coef[1]
