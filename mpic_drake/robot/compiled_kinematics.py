"""The Panda's forward kinematics and Jacobians compiled with numba, one knot at a time.

The same chain as :class:`~mpic_drake.robot.kinematics.PandaKinematics` (Craig's modified DH,
base pose ``X_WB``, TCP ``X_7T = X_7F X_FT``, elbow = origin of ``panda_link4``), written as
loops over one configuration for the compiled hot path of the MPC (issue 13,
:mod:`mpic_drake.mpc.compiled`): no temporaries, results written into the caller's arrays.
``PandaKinematics`` stays the reference implementation; ``tests/test_mpc_compiled.py`` checks
that both agree to rounding.

Only the 3 x 4 affine part of each pose is computed: the bottom row ``[0, 0, 0, 1]`` adds exact
zeros (and one exact 1 times the translation) to numpy's 4 x 4 products.
"""

from __future__ import annotations

import numba
import numpy as np

from mpic_drake.robot import panda_params as pp
from mpic_drake.robot.kinematics import PandaKinematics

ELBOW = PandaKinematics.ELBOW_LINK - 1  # index of the elbow's link frame in the chain (link 4)


def chain_constants(kin: PandaKinematics) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The numbers the compiled chain reads from a :class:`PandaKinematics`.

    Returns:
        ``dh`` (4, 7): rows ``a``, ``d``, ``cos(alpha)``, ``sin(alpha)`` per joint; ``X_WB``
        (4, 4) and ``X_7T`` (4, 4), contiguous float copies of the kinematics' own.
    """
    dh = np.ascontiguousarray(np.stack([pp.DH_A, pp.DH_D, kin._ca, kin._sa]), dtype=float)
    return (dh, np.ascontiguousarray(kin.X_WB, dtype=float),
            np.ascontiguousarray(kin._X_7T, dtype=float))


@numba.njit(cache=True)
def _compose(X, M, out):
    """``out = X M`` for two affine poses stored as (3, 4) arrays (rotation | translation)."""
    for i in range(3):
        for j in range(3):
            out[i, j] = X[i, 0] * M[0, j] + X[i, 1] * M[1, j] + X[i, 2] * M[2, j]
        out[i, 3] = X[i, 0] * M[0, 3] + X[i, 1] * M[1, 3] + X[i, 2] * M[2, 3] + X[i, 3]


@numba.njit(cache=True)
def knot_kinematics(q, dh, X_WB, X_7T, links, M, p_tcp, R_tcp, J_tcp, p_el, J_el):
    """TCP pose, elbow position and their Jacobians of one configuration (written in place).

    Args:
        q: (7,) joint angles. dh, X_WB, X_7T: :func:`chain_constants`.
        links: (7, 3, 4) scratch, filled with the poses of links 1..7 in W.
        M: (3, 4) scratch (one joint's transform).
        p_tcp (3,), R_tcp (3, 3), J_tcp (6, 7) rows [v; omega] in world axes, p_el (3,),
        J_el (3, 7): outputs, as in :class:`~mpic_drake.robot.kinematics.ChainKinematics`.
    """
    # Link i in link i-1: RotX(alpha) TransX(a) RotZ(q) TransZ(d) =
    #   [[c, -s, 0, a], [ca s, ca c, -sa, -sa d], [sa s, sa c, ca, ca d]].
    for i in range(7):
        c, s = np.cos(q[i]), np.sin(q[i])
        ca, sa, a, d = dh[2, i], dh[3, i], dh[0, i], dh[1, i]
        M[0, 0], M[0, 1], M[0, 2], M[0, 3] = c, -s, 0.0, a
        M[1, 0], M[1, 1], M[1, 2], M[1, 3] = ca * s, ca * c, -sa, -sa * d
        M[2, 0], M[2, 1], M[2, 2], M[2, 3] = sa * s, sa * c, ca, ca * d
        if i == 0:
            _compose(X_WB, M, links[0])
        else:
            _compose(links[i - 1], M, links[i])
    X6 = links[6]
    for r in range(3):
        for j in range(3):
            R_tcp[r, j] = X6[r, 0] * X_7T[0, j] + X6[r, 1] * X_7T[1, j] + X6[r, 2] * X_7T[2, j]
        p_tcp[r] = (X6[r, 0] * X_7T[0, 3] + X6[r, 1] * X_7T[1, 3] + X6[r, 2] * X_7T[2, 3]
                    + X6[r, 3])
    # Columns z_j x (p - o_j) and z_j (axis z_j and origin o_j of joint j in W).
    for j in range(7):
        zx, zy, zz = links[j, 0, 2], links[j, 1, 2], links[j, 2, 2]
        bx = p_tcp[0] - links[j, 0, 3]
        by = p_tcp[1] - links[j, 1, 3]
        bz = p_tcp[2] - links[j, 2, 3]
        J_tcp[0, j] = zy * bz - zz * by
        J_tcp[1, j] = zz * bx - zx * bz
        J_tcp[2, j] = zx * by - zy * bx
        J_tcp[3, j], J_tcp[4, j], J_tcp[5, j] = zx, zy, zz
    for r in range(3):
        p_el[r] = links[ELBOW, r, 3]
    for j in range(7):
        if j < ELBOW:
            zx, zy, zz = links[j, 0, 2], links[j, 1, 2], links[j, 2, 2]
            bx = p_el[0] - links[j, 0, 3]
            by = p_el[1] - links[j, 1, 3]
            bz = p_el[2] - links[j, 2, 3]
            J_el[0, j] = zy * bz - zz * by
            J_el[1, j] = zz * bx - zx * bz
            J_el[2, j] = zx * by - zy * bx
        else:
            J_el[0, j] = J_el[1, j] = J_el[2, j] = 0.0


@numba.njit(cache=True)
def chain_kinematics_into(q, dh, X_WB, X_7T, p_tcp, R_tcp, J_tcp, p_el, J_el):
    """:func:`knot_kinematics` for K configurations ``q`` (K, 7); outputs (K, ...) arrays."""
    links = np.empty((7, 3, 4))
    M = np.empty((3, 4))
    for k in range(q.shape[0]):
        knot_kinematics(q[k], dh, X_WB, X_7T, links, M, p_tcp[k], R_tcp[k], J_tcp[k], p_el[k],
                        J_el[k])
