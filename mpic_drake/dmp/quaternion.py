"""Orientation DMPs on unit quaternions through the log map (docs/architecture.md §4.1).

Following Ude et al. 2014 and Abu-Dakka et al. 2015, the rotation vector
``r(s_loc) = 2 log(q(s_loc) * q_g^-1)`` (world axes) follows a 3-D :class:`~mpic_drake.dmp.dmp.Dmp`
(eqs. (4)-(6)) with goal 0, and ``q = exp(r / 2) * q_g``. This is the log-space form of Koutras &
Doulgeri (2019), whose attractor is exactly linear, so it integrates like (4); the quaternion
stays unit norm by construction and the angular rate per ``s_loc`` follows from the left
Jacobian of SO(3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mpic_drake.dmp.demonstration import as_1d_phase, goal_floor
from mpic_drake.dmp.dmp import DEFAULT_ALPHA, DEFAULT_N_BASIS, ROLLOUT_GRID, Dmp
from mpic_drake.dmp.json_file import JsonFile
from mpic_drake.so3 import (
    check_quats,
    make_sign_continuous,
    quat_conjugate,
    quat_multiply,
    quat_to_rotvec,
    rotvec_to_quat,
    so3_left_jacobian_apply,
)


@dataclass(frozen=True, eq=False, kw_only=True)
class QuaternionDmp(JsonFile):
    """Orientation DMP on unit quaternions (Ude et al. 2014, Abu-Dakka et al. 2015).

    The rotation vector ``r = 2 log(q * q_g^-1)`` (world axes) of the orientation relative to the
    goal follows a 3-D :class:`Dmp` (eqs. (4)-(6)) from ``r_0`` to 0 on the shared phase; the
    orientation is ``q = exp(r / 2) * q_g``, unit norm by construction, and its angular rate per
    ``s_loc`` is ``omega = J_l(r) r'`` (world axes, ``dq/ds = 0.5 [0, omega] * q``).

    The fields are keyword-only; their order is the key order of the JSON record.

    Attributes:
        goal: (4,) goal orientation ``q_g`` (w, x, y, z).
        dmp: the 3-D DMP of ``r`` (its goal is 0).
    """

    goal: np.ndarray
    dmp: Dmp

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
        s = as_1d_phase(s)
        if len(s) != len(q):
            raise ValueError(f"quats_wxyz has {len(q)} samples but s has {len(s)}")
        q = make_sign_continuous(q)
        goal = q[-1]
        r = quat_to_rotvec(quat_multiply(q, quat_conjugate(goal)[None, :]))
        r[-1] = 0.0  # exactly the goal
        floor = goal_floor(min_goal_angle, 3, "min_goal_angle")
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
