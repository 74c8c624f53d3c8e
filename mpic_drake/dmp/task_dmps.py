"""The DMPs of an MP and of a task (docs/architecture.md §4.1, §4.2).

:class:`MpDmps` holds what one MP's control objective P needs (paper §II-B): any of a joint DMP,
a TCP pose DMP and a wrench DMP, trained on the MP's piece of a demonstration with
``s_loc`` = normalised time. :class:`TaskDmps` holds every MP's DMPs and the MP boundaries
``s_0 = 0 < ... < s_M = 1`` of eq. (12).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mpic_drake.dmp.demonstration import as_1d_phase, goal_floor
from mpic_drake.dmp.dmp import (
    DEFAULT_ALPHA,
    DEFAULT_N_BASIS,
    JOINT_GOAL_FLOOR,
    POSITION_GOAL_FLOOR,
    ROLLOUT_GRID,
    ROTATION_GOAL_FLOOR,
    WRENCH_GOAL_FLOOR,
    Dmp,
    check_alpha,
    check_sizes,
)
from mpic_drake.dmp.json_file import JsonFile
from mpic_drake.dmp.pose import PoseDmp


def _segment_phase(t, n: int, name: str) -> np.ndarray:
    t = as_1d_phase(t, "t")
    if len(t) != n:
        raise ValueError(f"{name} has {n} samples but t has {len(t)}")
    if len(t) < 2 or t[-1] <= t[0]:
        raise ValueError(f"t must increase over the segment, got [{t[0]}, {t[-1]}]")
    return (t - t[0]) / (t[-1] - t[0])


@dataclass(frozen=True, eq=False, kw_only=True)
class MpDmps(JsonFile):
    """The DMPs of one MP (its control objective P, paper §II-B).

    The fields are keyword-only; their order is the key order of the JSON record.

    Attributes:
        name: the MP's name (for messages).
        joint: a 7-D :class:`~mpic_drake.dmp.dmp.Dmp` of the joint positions, or None.
        pose: a :class:`~mpic_drake.dmp.pose.PoseDmp` of the TCP, or None.
        wrench: a 6-D Dmp of the wrench (docs/architecture.md §3 convention), or None.
    """

    name: str = ""
    joint: Dmp | None = None
    pose: PoseDmp | None = None
    wrench: Dmp | None = None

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

        The amplitude rule (:mod:`mpic_drake.dmp.dmp`) gets the absolute floors of a
        hand-guided demonstration: a dimension whose start and goal differ by less than its floor
        is amplitude-scaled, so a moved goal (:class:`mpic_drake.messages.GoalOffset`) carries
        it over by the attractor and never stretches its tremor. For the demonstrated goal the
        floors change nothing in the rollout.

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
            ValueError: bad samples, shapes or floors, or ``n_basis``, ``n_grid``, ``alpha``
                out of bounds (:func:`~mpic_drake.dmp.dmp.check_sizes`; checked first), naming
                the MP and the argument.
        """
        try:  # before anything is fitted or allocated
            n_basis, n_grid = check_sizes(n_basis, n_grid)
            check_alpha(alpha)
        except ValueError as e:
            raise ValueError(f"MP '{name}': {e}") from None
        if (p is None) != (quat is None):
            raise ValueError(f"MP '{name}': a pose objective needs both p and quat")
        floors = {arg: goal_floor(value, dim, f"MP '{name}': {arg}") for arg, value, dim in (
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


@dataclass(frozen=True, eq=False)
class TaskDmps(JsonFile):
    """The DMPs of every MP of a task and the MP boundaries ``s_0 = 0 < ... < s_M = 1`` (12).

    Attributes:
        boundaries: (M + 1,) increasing MP boundaries from 0 to 1.
        mps: the M :class:`MpDmps`, in task order.
    """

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
