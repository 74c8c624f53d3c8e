"""Vectorised forward kinematics and Jacobians of the Panda's modified-DH chain.

The MPC evaluates the TCP pose, the elbow position and their Jacobians at every knot of its
horizon each cycle. A numpy chain over a batch of configurations does this in one pass
(docs/architecture.md §4.3); ``tests/test_kinematics.py`` checks it against the MultibodyPlant
of the bundled model.

Frames (docs/architecture.md §3): ``W`` world = robot base (``panda_link0``), link ``i`` frame
after joint i (Craig's modified DH, :mod:`mpic_drake.robot.panda_params`), ``F`` flange
(``panda_link8``), ``T`` TCP given by a fixed ``X_FT``, elbow = origin of ``panda_link4``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mpic_drake.robot import panda_params as pp


@dataclass(frozen=True)
class ChainKinematics:
    """Result of :meth:`PandaKinematics.evaluate` for a batch of K configurations.

    Attributes:
        p_tcp: (K, 3) TCP position in W.
        R_tcp: (K, 3, 3) TCP orientation in W.
        J_tcp: (K, 6, 7) TCP Jacobian, rows [v (3); omega (3)] in world axes.
        p_elbow: (K, 3) elbow position in W.
        J_elbow: (K, 3, 7) elbow translational Jacobian.
        X_links: (K, 8, 4, 4) poses of links 1..7 and the flange in W.
    """

    p_tcp: np.ndarray
    R_tcp: np.ndarray
    J_tcp: np.ndarray
    p_elbow: np.ndarray
    J_elbow: np.ndarray
    X_links: np.ndarray


class PandaKinematics:
    """Forward kinematics of the Panda from its DH table, vectorised over configurations.

    Args:
        X_FT: (4, 4) pose of the TCP in the flange frame (default: identity, the flange).
        X_WB: (4, 4) pose of the robot base in world (default: identity).
    """

    ELBOW_LINK = 4  # the elbow is the origin of panda_link4

    def __init__(self, X_FT: np.ndarray | None = None, X_WB: np.ndarray | None = None):
        self.X_FT = np.eye(4) if X_FT is None else np.asarray(X_FT, dtype=float)
        self.X_WB = np.eye(4) if X_WB is None else np.asarray(X_WB, dtype=float)
        # Each joint's RotX(alpha) TransX(a) RotZ(q) TransZ(d):
        #   [[c, -s, 0, a], [ca s, ca c, -sa, -sa d], [sa s, sa c, ca, ca d], [0, 0, 0, 1]]
        # with c, s of q and ca, sa of alpha; its entries that do not depend on q, per joint.
        self._ca, self._sa = np.cos(pp.DH_ALPHA), np.sin(pp.DH_ALPHA)
        self._M_const = np.zeros((7, 4, 4))
        self._M_const[:, 0, 3] = pp.DH_A
        self._M_const[:, 1, 2] = -self._sa
        self._M_const[:, 1, 3] = -self._sa * pp.DH_D
        self._M_const[:, 2, 2] = self._ca
        self._M_const[:, 2, 3] = self._ca * pp.DH_D
        self._M_const[:, 3, 3] = 1.0
        X_7F = np.eye(4)
        X_7F[2, 3] = pp.FLANGE_D
        self._X_7T = X_7F @ self.X_FT
        self._X_7F = X_7F

    def link_poses(self, q: np.ndarray) -> np.ndarray:
        """Poses of links 1..7 and the flange in W, shape (K, 8, 4, 4), for q of shape (K, 7)."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        k = q.shape[0]
        c, s = np.cos(q), np.sin(q)
        # The joint transforms (see the constructor), all joints and knots at once.
        ca, sa = self._ca, self._sa
        M = np.empty((k, 7, 4, 4))
        M[:] = self._M_const
        M[..., 0, 0] = c
        M[..., 0, 1] = -s
        M[..., 1, 0] = ca * s
        M[..., 1, 1] = ca * c
        M[..., 2, 0] = sa * s
        M[..., 2, 1] = sa * c
        out = np.empty((k, 8, 4, 4))
        X = np.broadcast_to(self.X_WB, (k, 4, 4))
        for i in range(7):
            X = X @ M[:, i]
            out[:, i] = X
        out[:, 7] = out[:, 6] @ self._X_7F
        return out

    def evaluate(self, q: np.ndarray) -> ChainKinematics:
        """TCP pose, elbow position and their Jacobians for q of shape (K, 7) or (7,)."""
        X = self.link_poses(q)
        p_tcp, R_tcp, J = self._tcp_from_links(X)
        z = X[:, :7, :3, 2]  # (K, 7, 3) joint axes in W
        o = X[:, :7, :3, 3]  # (K, 7, 3) joint origins in W
        e = self.ELBOW_LINK - 1
        p_elbow = o[:, e]
        J_elbow = np.zeros((X.shape[0], 3, 7))
        _cross_into(J_elbow[:, :, :e], z[:, :e], p_elbow[:, None, :] - o[:, :e])
        return ChainKinematics(p_tcp=p_tcp, R_tcp=R_tcp, J_tcp=J, p_elbow=p_elbow,
                               J_elbow=J_elbow, X_links=X)

    def tcp_kinematics(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`evaluate`'s TCP part alone (no elbow): position (K, 3), orientation
        (K, 3, 3) and Jacobian (K, 6, 7), rows [v; omega] in world axes, for q (K, 7) or (7,)."""
        return self._tcp_from_links(self.link_poses(q))

    def _tcp_from_links(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        X_T = X[:, 6] @ self._X_7T
        p_tcp = X_T[:, :3, 3]
        z = X[:, :7, :3, 2]  # (K, 7, 3) joint axes in W
        o = X[:, :7, :3, 3]  # (K, 7, 3) joint origins in W
        J = np.empty((X.shape[0], 6, 7))
        _cross_into(J[:, :3, :], z, p_tcp[:, None, :] - o)
        J[:, 3:, :] = z.transpose(0, 2, 1)
        return p_tcp, X_T[:, :3, :3], J

    @staticmethod
    def jacobian_derivative(kin: ChainKinematics) -> np.ndarray:
        """Exact derivative of the TCP Jacobian with respect to the joint angles.

        For the geometric Jacobian of a chain of revolute joints (axis ``z_j``, translational
        column ``J_v,j = z_j x (p - o_j)``, rotational column ``z_j``), differentiating along
        joint ``i`` gives (Jacobi's identity)::

            dJ_v,j / dq_i = z_i x J_v,j  (i < j),      z_j x J_v,i  (i >= j)
            dJ_w,j / dq_i = z_i x z_j    (i < j),      0            (i >= j)

        Args:
            kin: the kinematics of K configurations (:meth:`evaluate`).

        Returns:
            (K, 7, 6, 7) ``dJ[k, i, :, j] = d J_tcp[k, :, j] / d q_i``.
        """
        z = kin.X_links[:, :7, :3, 2]  # (K, 7, 3) joint axes in W
        Jv = np.swapaxes(kin.J_tcp[:, :3], 1, 2)  # (K, 7, 3) translational columns
        K = z.shape[0]
        zi = np.broadcast_to(z[:, :, None, :], (K, 7, 7, 3))  # [k, i, j] = z_i
        zj = np.broadcast_to(z[:, None, :, :], (K, 7, 7, 3))  # [k, i, j] = z_j
        vi = np.broadcast_to(Jv[:, :, None, :], (K, 7, 7, 3))  # J_v,i
        vj = np.broadcast_to(Jv[:, None, :, :], (K, 7, 7, 3))  # J_v,j
        before = (np.arange(7)[:, None] < np.arange(7)[None, :])[None, :, :, None]  # i < j
        dv = np.where(before, _cross(zi, vj), _cross(zj, vi))
        dw = np.where(before, _cross(zi, zj), 0.0)
        out = np.empty((K, 7, 6, 7))
        out[:, :, :3, :] = np.swapaxes(dv, 2, 3)
        out[:, :, 3:, :] = np.swapaxes(dw, 2, 3)
        return out

    def tcp_pose(self, q: np.ndarray) -> np.ndarray:
        """(K, 4, 4) TCP poses in W."""
        return self.link_poses(q)[:, 6] @ self._X_7T


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a x b`` over the last axis of two arrays of 3-vectors of the same shape."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def _cross_into(out: np.ndarray, a: np.ndarray, b: np.ndarray) -> None:
    """``out[k, :, j] = a[k, j] x b[k, j]`` for (K, J, 3) arrays (np.cross is slow on 3-vectors)."""
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    out[:, 0] = ay * bz - az * by
    out[:, 1] = az * bx - ax * bz
    out[:, 2] = ax * by - ay * bx
