"""Planning a trained task for one run: the moved workpiece, the elbow bound, the generated MPs.

Goal offsets (the workpiece moved, paper §III-B) move the task board in the station and enter
the DmpReference as a :class:`~mpic_drake.messages.GoalOffset` from the first demonstrated MP
on: every demonstrated MP is translated with the workpiece, and the generated first MP
(``to_next_start``) is planned from the robot's configuration to the (moved) start of the next
MP's reference, so the spatial adaptation happens in that free-space joint motion. The goal
scaling of eq. (5) is not applied to a demonstrated MP: an axis that the demonstration hardly
moves along (hand tremor only) would scale its forcing term by the shift over that tremor, and
the reference would swing far off its path (docs/architecture.md §8).

Generated MPs (``segment: null`` in the task file) get their DMPs here, for this robot and goal:
``to_next_start`` is a joint-space move whose TCP goes on a straight line to the next MP's start,
``lift`` a straight move up.
"""

from __future__ import annotations

import copy

import numpy as np

from mpic_drake.dmp import Dmp, MpDmps, PoseDmp, QuaternionDmp, TaskDmps
from mpic_drake.dmp.reference import DmpReference
from mpic_drake.messages import GoalOffset
from mpic_drake.robot.ik import elbow_down_ik, solve_tcp_ik, straight_tcp_joint_path
from mpic_drake.so3 import matrix_to_quat, quat_to_matrix
from mpic_drake.task.schema import CartesianBox, Task

_GENERATED_GRID = 200  # samples of a generated path fitted by a DMP
# With an elbow bound, the generated first MP ends with the elbow this far below it (m).
ELBOW_IK_MARGIN = 0.012


def with_elbow_bound(task: Task, z_max: float) -> Task:
    """A copy of ``task`` whose MPs bound the elbow's z from above (paper §III-B).

    Every MP but the generated moves to the next MP's start (``to_next_start``): such a move
    starts wherever the robot stands, possibly above the bound, and is planned to end with the
    elbow under it (:func:`complete_generated_mps`); bounded from its start, its reference would
    violate the bound at ``s = 0`` and the progress would never start.
    """
    task = copy.deepcopy(task)
    inf = float("inf")
    for mp in task.mps():
        if mp.objective.segment is None and mp.objective.generated == "to_next_start":
            continue
        mp.constraints.boxes.append(
            CartesianBox(frame="elbow", lower=[-inf, -inf, -inf], upper=[inf, inf, float(z_max)]))
    return task


def elbow_z_upper(mp) -> float | None:
    """The tightest upper bound on the elbow's z among the MP's Cartesian boxes, or None."""
    bounds = [float(b.upper[2]) for b in mp.constraints.boxes
              if b.frame == "elbow" and np.isfinite(b.upper[2])]
    return min(bounds) if bounds else None


def first_demonstrated_mp(task: Task) -> int:
    """Index of the first MP whose reference comes from a demonstration segment."""
    for i, mp in enumerate(task.mps()):
        if mp.objective.segment is not None:
            return i
    raise ValueError(f"task '{task.name}': no MP has a demonstration segment")


def goal_offset_for(task: Task, offset) -> GoalOffset | None:
    """The DmpReference goal for a moved workpiece (see the module docstring), None if 0.

    Args:
        task: the task (its first demonstrated MP is the first one translated).
        offset: (3,) the workpiece's shift in world (m).

    Returns:
        The GoalOffset translating every demonstrated MP, or None for a zero offset.

    Raises:
        ValueError: the offset is not 3 finite numbers.
    """
    offset = np.asarray(offset, dtype=float).reshape(-1)
    if offset.shape != (3,) or not np.all(np.isfinite(offset)):
        raise ValueError(f"goal offset must be 3 finite numbers (m), got {offset.tolist()}")
    if not np.any(offset):
        return None
    return GoalOffset(translation=tuple(offset.tolist()), from_mp=first_demonstrated_mp(task))


def _min_jerk(n: int) -> np.ndarray:
    """(n,) the minimum-jerk blend ``10 tau^3 - 15 tau^4 + 6 tau^5`` on ``n`` points of [0, 1]."""
    tau = np.linspace(0.0, 1.0, n)
    return 10 * tau**3 - 15 * tau**4 + 6 * tau**5


def joint_waypoint_dmps(path: np.ndarray, name: str) -> MpDmps:
    """A joint-space DMP through ``path`` (K, 7) (evenly spaced along it), timed minimum-jerk."""
    from scipy.interpolate import CubicSpline

    spline = CubicSpline(np.linspace(0.0, 1.0, len(path)), path, axis=0)
    s = np.linspace(0.0, 1.0, _GENERATED_GRID)
    return MpDmps(joint=Dmp.fit(s, spline(_min_jerk(_GENERATED_GRID))), name=name)


def lift_path_dmps(p_start, quat, lift_m: float, name: str) -> MpDmps:
    """A pose DMP straight up (world +z) by ``lift_m`` from ``p_start``, orientation held."""
    s = np.linspace(0.0, 1.0, _GENERATED_GRID)
    p = np.asarray(p_start, float) + _min_jerk(_GENERATED_GRID)[:, None] * [0.0, 0.0, lift_m]
    quats = np.tile(np.asarray(quat, float), (_GENERATED_GRID, 1))
    return MpDmps(pose=PoseDmp(Dmp.fit(s, p), QuaternionDmp.fit(s, quats)), name=name)


def _to_next_start(task: Task, i: int, ref, boundaries, kin, q_entry: np.ndarray):
    """MP ``i``'s joint move from ``q_entry`` to the IK of the next MP's reference start.

    With an elbow bound on the next MP, the goal configuration brings the elbow
    :data:`ELBOW_IK_MARGIN` under it (same TCP pose, another point of the self-motion).

    Returns:
        (the MP's DMPs, the goal configuration).
    """
    mps = task.mps()
    mp = mps[i]
    if i + 1 >= len(mps):
        raise ValueError(f"MP '{mp.name}': to_next_start needs a next MP")
    nxt = ref.evaluate(np.array([boundaries[i + 1]]))
    if not nxt.has_pose[0]:
        raise ValueError(f"MP '{mp.name}': the next MP has no pose to move to")
    R = quat_to_matrix(nxt.quat[0])
    q_goal = solve_tcp_ik(kin, nxt.p[0], R, q_seed=q_entry)
    z_max = elbow_z_upper(mps[i + 1])
    if z_max is not None:
        q_goal = elbow_down_ik(kin, nxt.p[0], R, q_goal, z_max - ELBOW_IK_MARGIN)
    return joint_waypoint_dmps(straight_tcp_joint_path(kin, q_entry, q_goal), mp.name), q_goal


def _lift(task: Task, i: int, ref, boundaries, kin, q_entry: np.ndarray) -> MpDmps:
    """MP ``i``'s straight lift from where the previous MP's reference ends (or the robot is)."""
    mp = task.mps()[i]
    prev = ref.evaluate(np.array([boundaries[i] - 1e-9]))
    if i == 0 or not prev.has_pose[0]:
        X = kin.tcp_pose(q_entry)[0]
        p0, quat0 = X[:3, 3], matrix_to_quat(X[:3, :3])
    else:
        p0, quat0 = prev.p[0], prev.quat[0]
    return lift_path_dmps(p0, quat0, mp.objective.lift_m, mp.name)


def complete_generated_mps(task: Task, dmps: TaskDmps, station, q0,
                           goal: GoalOffset | None) -> TaskDmps:
    """Plans the task's generated MPs (``segment: null``) for this robot and goal.

    ``to_next_start`` goes in joint space from the configuration where the MP begins to the
    inverse kinematics of the next MP's reference start; ``lift`` goes straight up from where the
    previous MP's reference ends. Generated MPs are planned in order, so a chain of them works.

    Args:
        task: the task.
        dmps: its DMPs; entries of generated MPs are replaced (whatever they hold).
        station: the :class:`~mpic_drake.station.build.Station` (kinematics for the IK).
        q0: (7,) the robot's configuration at the start of the task.
        goal: the goal offset the DmpReference will receive.

    Returns:
        The completed TaskDmps.
    """
    mps = task.mps()
    kin = station.kinematics()
    entries = list(dmps.mps)
    q_entry = np.asarray(q0, float)
    placeholder = MpDmps.holding(q_entry, "placeholder")
    for i, mp in enumerate(mps):
        if mp.objective.segment is not None:
            continue
        # Evaluate the neighbours through the very reference the controller will see.
        trial = [e if mps[k].objective.segment is not None or k < i else placeholder
                 for k, e in enumerate(entries)]
        ref = DmpReference(TaskDmps(dmps.boundaries, trial)).reference_for(goal)
        if mp.objective.generated == "to_next_start":
            entries[i], q_entry = _to_next_start(task, i, ref, dmps.boundaries, kin, q_entry)
        elif mp.objective.generated == "lift":
            entries[i] = _lift(task, i, ref, dmps.boundaries, kin, q_entry)
        else:
            raise ValueError(f"MP '{mp.name}': unknown generated path "
                             f"'{mp.objective.generated}'")
    return TaskDmps(dmps.boundaries, entries)
