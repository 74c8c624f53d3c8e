"""TCP pose DMPs: a 3-D position DMP and an orientation DMP on one phase (docs/architecture.md
§4.1)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mpic_drake.dmp.demonstration import goal_floor
from mpic_drake.dmp.dmp import (
    DEFAULT_ALPHA,
    DEFAULT_N_BASIS,
    POSITION_GOAL_FLOOR,
    ROLLOUT_GRID,
    ROTATION_GOAL_FLOOR,
    Dmp,
)
from mpic_drake.dmp.json_file import JsonFile
from mpic_drake.dmp.quaternion import QuaternionDmp


@dataclass(frozen=True, eq=False)
class PoseDmp(JsonFile):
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
                so a moved goal translates it instead of blowing its tremor up
                (the amplitude rule of :mod:`mpic_drake.dmp.dmp`).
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
        floor = goal_floor(min_goal_position, 3, "min_goal_position")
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
