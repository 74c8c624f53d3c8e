"""Rotation maths in one place: unit quaternions ``(w, x, y, z)``, rotation vectors and matrices.

Quaternions follow docs/architecture.md §3 (Hamilton product, ``(w, x, y, z)``).

Which function to use:

* Quaternion algebra, batched over the leading axes (the DMPs' rollout tables, the MPC's 41
  knots): :func:`quat_multiply`, :func:`quat_conjugate`, :func:`quat_to_rotvec` (``2 log q``),
  :func:`rotvec_to_quat` (``exp(r / 2)``), :func:`so3_left_jacobian_apply`,
  :func:`make_sign_continuous`, :func:`check_quats`.
* Matrices, batched ``(K, 3, 3)`` in numpy: :func:`quat_to_rot`, :func:`rot_to_quat`
  (``w >= 0``), :func:`skew`.
* Matrices, one at a time: :func:`exp_so3` and :func:`log_so3` (Rodrigues' formula and its
  inverse, for rotation vectors); through Drake's ``RotationMatrix``: :func:`quat_to_matrix`
  (normalises the quaternion first), :func:`matrix_to_quat`, and :func:`quat_wxyz`, which first
  projects the matrix onto SO(3) (for a matrix that may have drifted, e.g. an integrated one)
  and returns ``w >= 0``.

The numpy and the Drake forms of one conversion agree to rounding but not bitwise
(:func:`quat_to_rot` and :func:`quat_to_matrix` differ by up to ~1e-15, :func:`rot_to_quat`,
:func:`quat_wxyz` and :func:`matrix_to_quat` by ~4e-16), so each caller keeps the one its
published figures were computed with: batched numpy in loops over knots or table rows, Drake
for single poses.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.eigen_geometry import Quaternion
from pydrake.math import RotationMatrix


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` of (..., 4) quaternions (w, x, y, z)."""
    aw, av = a[..., :1], a[..., 1:]
    bw, bv = b[..., :1], b[..., 1:]
    w = aw * bw - np.sum(av * bv, axis=-1, keepdims=True)
    v = aw * bv + bw * av + np.cross(av, bv)
    return np.concatenate([w, v], axis=-1)


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    """Conjugate (the inverse of a unit quaternion), (..., 4)."""
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def quat_to_rotvec(q: np.ndarray) -> np.ndarray:
    """``2 log(q)``: rotation vector (axis * angle) of (..., 4) unit quaternions.

    The angle is ``2 atan2(|v|, w)`` in [0, 2 pi]: no sign canonicalisation, so a
    sign-continuous quaternion sequence gives a continuous rotation-vector sequence.
    """
    w = q[..., :1]
    v = q[..., 1:]
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(n, w)
    # angle / n -> 2 / w as n -> 0 (w -> +-1); the series keeps it smooth near the identity.
    small = n < 1e-8
    scale = np.where(small, 2.0 / np.where(np.abs(w) > 0.5, w, 1.0),
                     angle / np.where(small, 1.0, n))
    return scale * v


def rotvec_to_quat(r: np.ndarray) -> np.ndarray:
    """``exp(r / 2)``: unit quaternion of (..., 3) rotation vectors."""
    theta = np.linalg.norm(r, axis=-1, keepdims=True)
    half = 0.5 * theta
    # sin(theta / 2) / theta with its series below 1e-4 rad.
    sinc = np.where(theta < 1e-4, 0.5 - theta ** 2 / 48.0,
                    np.sin(half) / np.where(theta < 1e-4, 1.0, theta))
    return np.concatenate([np.cos(half), sinc * r], axis=-1)


def so3_left_jacobian_apply(r: np.ndarray, dr: np.ndarray) -> np.ndarray:
    """``J_l(r) dr``: the angular velocity (world axes) of ``exp(r / 2) * q_g`` when ``r``
    changes by ``dr``, for (K, 3) arrays (``J_l = I + (1 - cos t)/t^2 [r]x + (t - sin t)/t^3
    [r]x^2``, t = |r|)."""
    t = np.linalg.norm(r, axis=-1, keepdims=True)
    small = t < 1e-4
    ts = np.where(small, 1.0, t)
    c1 = np.where(small, 0.5 - t ** 2 / 24.0, (1.0 - np.cos(t)) / ts ** 2)
    c2 = np.where(small, 1.0 / 6.0 - t ** 2 / 120.0, (t - np.sin(t)) / ts ** 3)
    rxd = np.cross(r, dr)
    return dr + c1 * rxd + c2 * np.cross(r, rxd)


def make_sign_continuous(quats: np.ndarray) -> np.ndarray:
    """Flips quaternion signs so consecutive rows have a non-negative dot product (q and -q are
    the same rotation; a demonstration must stay on one branch of the double cover)."""
    q = np.array(quats, dtype=float)
    dots = np.sum(q[1:] * q[:-1], axis=1)
    flips = np.concatenate([[0], np.cumsum(dots < 0)]) % 2
    q[flips == 1] *= -1.0
    return q


def check_quats(q, name: str) -> np.ndarray:
    """``q`` as (K, 4) unit quaternions (normalised here).

    Raises:
        ValueError: naming ``name``, for a wrong shape, NaN/inf or a zero quaternion.
    """
    q = np.asarray(q, dtype=float)
    if q.ndim != 2 or q.shape[1] != 4:
        raise ValueError(f"{name} must have shape (K, 4) (w, x, y, z), got {q.shape}")
    if not np.all(np.isfinite(q)):
        bad = np.argwhere(~np.isfinite(q))[0]
        raise ValueError(f"{name} contains NaN or inf (first at sample {bad[0]})")
    n = np.linalg.norm(q, axis=1)
    if np.any(n < 1e-6):
        raise ValueError(f"{name} has a zero quaternion at sample {int(np.argmin(n))}")
    return q / n[:, None]


def skew(v: np.ndarray) -> np.ndarray:
    """(..., 3) -> (..., 3, 3) cross-product matrices (``skew(a) @ b == cross(a, b)``)."""
    S = np.zeros(v.shape[:-1] + (3, 3))
    S[..., 0, 1], S[..., 0, 2] = -v[..., 2], v[..., 1]
    S[..., 1, 0], S[..., 1, 2] = v[..., 2], -v[..., 0]
    S[..., 2, 0], S[..., 2, 1] = -v[..., 1], v[..., 0]
    return S


def quat_to_rot(quat: np.ndarray) -> np.ndarray:
    """(K, 4) unit quaternions (w, x, y, z) -> (K, 3, 3) rotation matrices."""
    w, x, y, z = quat[:, 0], quat[:, 1], quat[:, 2], quat[:, 3]
    R = np.empty((len(quat), 3, 3))
    R[:, 0, 0] = 1 - 2 * (y * y + z * z)
    R[:, 0, 1] = 2 * (x * y - w * z)
    R[:, 0, 2] = 2 * (x * z + w * y)
    R[:, 1, 0] = 2 * (x * y + w * z)
    R[:, 1, 1] = 1 - 2 * (x * x + z * z)
    R[:, 1, 2] = 2 * (y * z - w * x)
    R[:, 2, 0] = 2 * (x * z - w * y)
    R[:, 2, 1] = 2 * (y * z + w * x)
    R[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return R


def rot_to_quat(R: np.ndarray) -> np.ndarray:
    """(K, 3, 3) rotations -> (K, 4) quaternions (w, x, y, z) with w >= 0 (Shepperd's method)."""
    K = R.shape[0]
    tr = R[:, 0, 0] + R[:, 1, 1] + R[:, 2, 2]
    cand = np.stack([tr, R[:, 0, 0], R[:, 1, 1], R[:, 2, 2]], axis=1)
    best = np.argmax(cand, axis=1)
    q = np.empty((K, 4))
    # Each branch divides by its largest component, which is >= 1/2.
    for b in range(4):
        m = best == b
        if not np.any(m):
            continue
        Rm = R[m]
        if b == 0:
            r = np.sqrt(1 + tr[m])
            q[m] = np.stack([0.5 * r, (Rm[:, 2, 1] - Rm[:, 1, 2]) / (2 * r),
                             (Rm[:, 0, 2] - Rm[:, 2, 0]) / (2 * r),
                             (Rm[:, 1, 0] - Rm[:, 0, 1]) / (2 * r)], axis=1)
        else:
            i = b - 1
            j, k = (i + 1) % 3, (i + 2) % 3
            r = np.sqrt(np.maximum(1 + Rm[:, i, i] - Rm[:, j, j] - Rm[:, k, k], 1e-300))
            qq = np.empty((m.sum(), 4))
            qq[:, 0] = (Rm[:, k, j] - Rm[:, j, k]) / (2 * r)
            qq[:, 1 + i] = 0.5 * r
            qq[:, 1 + j] = (Rm[:, j, i] + Rm[:, i, j]) / (2 * r)
            qq[:, 1 + k] = (Rm[:, k, i] + Rm[:, i, k]) / (2 * r)
            q[m] = qq
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    return q


def exp_so3(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of the rotation vector ``w`` (Rodrigues' formula)."""
    th = float(np.linalg.norm(w))
    K = skew(np.asarray(w, dtype=float))
    if th < 1e-9:
        return np.eye(3) + K
    return np.eye(3) + np.sin(th) / th * K + (1.0 - np.cos(th)) / th**2 * K @ K


def log_so3(R: np.ndarray) -> np.ndarray:
    """Rotation vector of the rotation matrix ``R`` (inverse of :func:`exp_so3`).

    The angle is in [0, pi]. Within 1e-4 rad of a half turn the axis is taken from the
    symmetric part of ``R``, accurate to about ``2 (pi - angle)`` rad.
    """
    c = np.clip(0.5 * (np.trace(R) - 1.0), -1.0, 1.0)
    th = float(np.arccos(c))
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if th < 1e-6:
        return 0.5 * v
    if np.pi - th < 1e-4:
        # Near pi: axis from the largest diagonal entry of (R + I) / 2.
        B = 0.5 * (R + np.eye(3))
        axis = np.sqrt(np.clip(np.diag(B), 0.0, None))
        i = int(np.argmax(axis))
        axis = B[i] / max(axis[i], 1e-12)
        axis /= np.linalg.norm(axis)
        if axis @ v < 0:
            axis = -axis
        return th * axis
    return th / (2.0 * np.sin(th)) * v


def quat_wxyz(R: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(w, x, y, z)`` of a rotation matrix, with ``w >= 0``."""
    q = RotationMatrix(RotationMatrix.ProjectToRotationMatrix(R)).ToQuaternion().wxyz()
    return q if q[0] >= 0 else -q


def quat_to_matrix(q) -> np.ndarray:
    """(4,) quaternion (normalised here) -> (3, 3) rotation matrix, through Drake."""
    q = np.asarray(q, float)
    return RotationMatrix(Quaternion(q / np.linalg.norm(q))).matrix()


def matrix_to_quat(R) -> np.ndarray:
    """(3, 3) rotation matrix -> (4,) quaternion ``(w, x, y, z)``, through Drake."""
    return RotationMatrix(np.asarray(R, float)).ToQuaternion().wxyz()
