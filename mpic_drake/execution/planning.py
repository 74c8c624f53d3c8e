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
``to_next_start`` is a joint-space move to the next MP's start (:func:`plan_start_move`): the TCP on
a straight line where that line is well-behaved in the joints, else joint space to a pose above the
start and straight down; ``lift`` is a straight move up.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numpy as np

from mpic_drake.dmp import Dmp, MpDmps, PoseDmp, QuaternionDmp, TaskDmps
from mpic_drake.dmp.reference import DmpReference
from mpic_drake.messages import GoalOffset
from mpic_drake.robot import panda_params as pp
from mpic_drake.robot.ik import (
    elbow_down_ik,
    lowest_elbow_z,
    solve_tcp_ik,
    straight_tcp_joint_path,
)
from mpic_drake.so3 import matrix_to_quat, quat_to_matrix
from mpic_drake.station.board import BOARD_SIZE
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


def joint_waypoint_dmps(path: np.ndarray, name: str, knots=None) -> MpDmps:
    """A joint-space DMP through ``path`` (K, 7), timed minimum-jerk.

    Args:
        path: (K, 7) the configurations passed through.
        name: the MP's name.
        knots: (K,) increasing path parameters of the points in [0, 1] (default: evenly
            spaced).
    """
    from scipy.interpolate import CubicSpline

    knots = np.linspace(0.0, 1.0, len(path)) if knots is None else np.asarray(knots, float)
    spline = CubicSpline(knots, path, axis=0)
    s = np.linspace(0.0, 1.0, _GENERATED_GRID)
    return MpDmps(joint=Dmp.fit(s, spline(_min_jerk(_GENERATED_GRID))), name=name)


def lift_path_dmps(p_start, quat, lift_m: float, name: str) -> MpDmps:
    """A pose DMP straight up (world +z) by ``lift_m`` from ``p_start``, orientation held."""
    s = np.linspace(0.0, 1.0, _GENERATED_GRID)
    p = np.asarray(p_start, float) + _min_jerk(_GENERATED_GRID)[:, None] * [0.0, 0.0, lift_m]
    quats = np.tile(np.asarray(quat, float), (_GENERATED_GRID, 1))
    return MpDmps(pose=PoseDmp(Dmp.fit(s, p), QuaternionDmp.fit(s, quats)), name=name)


# The generated move to the start (plan_start_move): the straight-TCP path is kept while its
# peak joint rate |dq/dtau| is at most STRAIGHT_RATE_RATIO times that of the joint-space line
# between the same ends (the least any path between them has) plus STRAIGHT_RATE_SLACK (rad).
STRAIGHT_RATE_RATIO = 2.0
STRAIGHT_RATE_SLACK = 0.1
# The joint-space alternative goes to a pose this far above the start (m; raised up to
# LIFT_MAX_M until the TCP clears the floor), then straight down.
LIFT_M = 0.05
LIFT_MAX_M = 0.30
# The TCP stays this far above the board's top surface (m) on a joint-space move.
FLOOR_MARGIN = 0.02
# A goal configuration closer than this to a joint limit (rad) is taken only if no other is.
LIMIT_MARGIN = 0.1


@dataclass
class StartMove:
    """A planned move to a start pose (:func:`plan_start_move`).

    Attributes:
        path: (K, 7) the configurations passed through, the first the start, the last q_goal.
        knots: (K,) their path parameters in [0, 1] (proportional to the joint distance).
        q_goal: (7,) the configuration at the start pose.
        kind: ``"straight"`` (the TCP on a straight line) or ``"lifted"`` (joint space to a
            pose above the start, then straight down).
    """

    path: np.ndarray
    knots: np.ndarray
    q_goal: np.ndarray
    kind: str


def peak_joint_rate(path: np.ndarray, knots=None) -> float:
    """The largest ``|dq/dtau|`` (rad per unit path parameter) between consecutive points."""
    knots = np.linspace(0.0, 1.0, len(path)) if knots is None else np.asarray(knots, float)
    return float(np.max(np.abs(np.diff(path, axis=0)) / np.diff(knots)[:, None]))


def _rate_bound(q_a, q_b) -> float:
    """The peak ``|dq/dtau|`` a well-behaved straight-TCP path from ``q_a`` to ``q_b`` keeps."""
    return STRAIGHT_RATE_RATIO * float(np.max(np.abs(np.asarray(q_b) - q_a))) + STRAIGHT_RATE_SLACK


def _arc_knots(path: np.ndarray) -> np.ndarray:
    """(K,) path parameters proportional to the joint-space distance along ``path``."""
    d = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))])
    return d / d[-1] if d[-1] > 0 else np.linspace(0.0, 1.0, len(path))


def _goal_ik(kin, q_start, p, R, elbow_z: float | None) -> np.ndarray:
    """The IK of the start pose for a joint-space move from ``q_start``.

    Seeded from ``q_start`` and from the configuration above the board
    (``panda_params.Q0_ABOVE_BOARD``, where the tasks are demonstrated): a seed far from the
    pose may end on a joint limit or fail. Of the solutions, the one nearest ``q_start`` (the
    largest joint change) that keeps :data:`LIMIT_MARGIN` from the limits.
    """
    found = []
    for seed in (q_start, np.asarray(pp.Q0_ABOVE_BOARD)):
        try:
            q = solve_tcp_ik(kin, p, R, q_seed=seed)
        except ValueError:
            continue
        if elbow_z is not None:
            q = elbow_down_ik(kin, p, R, q, elbow_z)
        near_limit = np.min(np.minimum(q - pp.Q_MIN, pp.Q_MAX - q)) < LIMIT_MARGIN
        found.append((near_limit, float(np.max(np.abs(q - q_start))), len(found), q))
    if not found:
        raise ValueError(f"the start pose p = {np.round(p, 4).tolist()} m is out of reach "
                         "(no inverse kinematics)")
    return min(found)[-1]


def _joint_line(q_a, q_b, n: int = 41) -> np.ndarray:
    """(n, 7) the straight joint-space line from ``q_a`` to ``q_b``."""
    return q_a + np.linspace(0.0, 1.0, n)[:, None] * (q_b - q_a)


def _lifted_move(kin, q_start, q_goal, p, R, floor_z: float) -> StartMove | None:
    """Joint space from ``q_start`` to the start pose lifted, then straight down (or None).

    The lift grows from :data:`LIFT_M` to :data:`LIFT_MAX_M` until the TCP on the joint-space
    line stays above ``floor_z`` (or the start's own height, if that is lower) and the descent is
    well-behaved; if no lift is enough, the move first goes straight up from ``q_start`` by the
    same lift.
    """
    X0 = kin.tcp_pose(q_start)[0]
    floor = min(floor_z, float(X0[2, 3]) - 1e-3)
    for rise_first in (False, True):
        lift = LIFT_M
        while lift <= LIFT_MAX_M + 1e-9:
            head = [q_start[None]]
            if rise_first:
                head = _straight_piece(kin, q_start, X0[:3, 3] + [0.0, 0.0, lift], X0[:3, :3])
            move = None if head is None else _via_above(kin, head, q_goal, p, R, lift, floor)
            if move is not None:
                return move
            lift *= 2.0
    return None


def _straight_piece(kin, q_a, p_b, R_b) -> list | None:
    """[the straight-TCP path from ``q_a`` to the pose ``(p_b, R_b)``], None if ill-behaved."""
    try:
        q_b = solve_tcp_ik(kin, p_b, R_b, q_seed=q_a)
    except ValueError:
        return None
    piece = straight_tcp_joint_path(kin, q_a, q_b, n=11, max_rate=_rate_bound(q_a, q_b))
    return None if piece is None else [piece]


def _via_above(kin, head: list, q_goal, p, R, lift: float, floor: float) -> StartMove | None:
    """``head``, then joint space to the start pose ``lift`` above, then straight down."""
    down = _straight_piece(kin, q_goal, np.asarray(p) + [0.0, 0.0, lift], R)
    if down is None:
        return None
    down = down[0][::-1]
    line = _joint_line(head[-1][-1], down[0])
    if np.min(kin.evaluate(line).p_tcp[:, 2]) < floor:
        return None
    path = np.concatenate([*head, line[1:], down[1:]])
    return StartMove(path, _arc_knots(path), q_goal, "lifted")


def plan_start_move(kin, q_start, p, R, elbow_z: float | None = None,
                    floor_z: float | None = None) -> StartMove:
    """Plans the generated move from ``q_start`` to the TCP pose ``(p, R)``.

    First the straight TCP line (:func:`~mpic_drake.robot.ik.straight_tcp_joint_path`, to the
    IK seeded from ``q_start``): a joint-space line can swing the TCP down onto the board near
    the workpiece. It is kept while well-behaved: its peak joint rate is at most
    :data:`STRAIGHT_RATE_RATIO` times the joint-space line's (plus :data:`STRAIGHT_RATE_SLACK`).
    From a configuration far from the start the sequential IK of the line slides along the
    arm's self-motion (joints 1 and 3 out and back) and the rate is many times that: then the
    move goes in joint space to a pose above the start, IK seeded sensibly
    (:func:`_goal_ik`), with the TCP kept above the floor, and straight down from there.

    Args:
        kin: the station's kinematics.
        q_start: (7,) where the move begins.
        p, R: (3,), (3, 3) the start pose of the TCP.
        elbow_z: the elbow's height at the goal (m; lowered there by
            :func:`~mpic_drake.robot.ik.elbow_down_ik`), or None.
        floor_z: the lowest TCP height on a joint-space move (m); default the board's top
            surface on the table plus :data:`FLOOR_MARGIN`.

    Returns:
        The StartMove.

    Raises:
        ValueError: the pose is out of reach, or no move keeps the TCP above the floor.
    """
    q_start = np.asarray(q_start, float)
    floor_z = BOARD_SIZE[2] + FLOOR_MARGIN if floor_z is None else float(floor_z)
    q_goal = None
    try:
        q_goal = solve_tcp_ik(kin, p, R, q_seed=q_start)
        if elbow_z is not None:
            q_goal = elbow_down_ik(kin, p, R, q_goal, elbow_z)
        path = straight_tcp_joint_path(kin, q_start, q_goal,
                                       max_rate=_rate_bound(q_start, q_goal))
        if path is not None:
            return StartMove(path, np.linspace(0.0, 1.0, len(path)), q_goal, "straight")
    except ValueError:
        pass
    q_goal = _goal_ik(kin, q_start, p, R, elbow_z)
    move = _lifted_move(kin, q_start, q_goal, p, R, floor_z)
    if move is None:
        raise ValueError(f"no move from q = {np.round(q_start, 4).tolist()} to the start pose "
                         f"p = {np.round(p, 4).tolist()} m keeps the TCP above "
                         f"z = {floor_z:.3f} m")
    return move


def check_elbow_bound(kin, p, R, q_goal, z_max: float, where: str) -> None:
    """Raises ValueError if the elbow bound ``z_max`` is under the lowest elbow the start pose
    ``(p, R)`` allows (:func:`~mpic_drake.robot.ik.lowest_elbow_z`, on the elbow circle of
    ``q_goal``'s branch): the bounded MPs would start violating it (paper §III-B).

    Args:
        kin: the station's kinematics.
        p, R: the start pose of the bounded MP.
        q_goal: (7,) the planned configuration there (its elbow lowered as far as planned).
        z_max: the bound (m).
        where: the MP named in the message.
    """
    if kin.evaluate(np.asarray(q_goal, float)[None]).p_elbow[0, 2] <= z_max:
        return
    z_low = lowest_elbow_z(kin, p, R, q_goal)
    if z_low > z_max:
        raise ValueError(f"{where}: elbow bound z <= {float(z_max):.4f} m (--elbow-z-max or an "
                         f"elbow box of the task) is below what its start pose "
                         f"p = {np.round(p, 4).tolist()} m allows: "
                         f"the lowest elbow there is z = {z_low:.4f} m")


def board_floor_z(station) -> float:
    """The lowest TCP height of a generated joint-space move: the board's top surface in
    world (its pose's height plus :data:`~mpic_drake.station.board.BOARD_SIZE`) plus
    :data:`FLOOR_MARGIN` (m)."""
    return float(station.config.board_pose.translation[2]) + BOARD_SIZE[2] + FLOOR_MARGIN


def _to_next_start(task: Task, i: int, ref, boundaries, kin, q_entry: np.ndarray,
                   floor_z: float | None = None):
    """MP ``i``'s joint move from ``q_entry`` to the IK of the next MP's reference start.

    With an elbow bound on the next MP, the goal configuration brings the elbow
    :data:`ELBOW_IK_MARGIN` under it (same TCP pose, another point of the self-motion); a bound
    under the lowest elbow the start pose allows is an error (:func:`check_elbow_bound`).

    Returns:
        (the MP's DMPs, the goal configuration).

    Raises:
        ValueError: no next MP, no pose to move to, an unreachable start or elbow bound.
    """
    mps = task.mps()
    mp = mps[i]
    if i + 1 >= len(mps):
        raise ValueError(f"MP '{mp.name}': to_next_start needs a next MP")
    nxt = ref.evaluate(np.array([boundaries[i + 1]]))
    if not nxt.has_pose[0]:
        raise ValueError(f"MP '{mp.name}': the next MP has no pose to move to")
    p, R = nxt.p[0], quat_to_matrix(nxt.quat[0])
    z_max = elbow_z_upper(mps[i + 1])
    if z_max is not None:
        q_low = elbow_down_ik(kin, p, R, _goal_ik(kin, q_entry, p, R, None),
                              z_max - ELBOW_IK_MARGIN)
        check_elbow_bound(kin, p, R, q_low, z_max, f"MP '{mps[i + 1].name}'")
    move = plan_start_move(kin, q_entry, p, R,
                           None if z_max is None else z_max - ELBOW_IK_MARGIN, floor_z)
    return joint_waypoint_dmps(move.path, mp.name, move.knots), move.q_goal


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
            entries[i], q_entry = _to_next_start(task, i, ref, dmps.boundaries, kin, q_entry,
                                                 board_floor_z(station))
        elif mp.objective.generated == "lift":
            entries[i] = _lift(task, i, ref, dmps.boundaries, kin, q_entry)
        else:
            raise ValueError(f"MP '{mp.name}': unknown generated path "
                             f"'{mp.objective.generated}'")
    return TaskDmps(dmps.boundaries, entries)
