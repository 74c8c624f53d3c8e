"""The generated move to the demonstration's start from far starting configurations, and the
elbow bound's check against the start pose (paper §III-B).

Budget: about 25 s (20 planned paths of about 0.5 s each, one 2.5 s closed loop).
"""

import numpy as np
import pytest

from mpic_drake.dmp import MpDmps, TaskDmps
from mpic_drake.execution.closed_loop import RunOptions, build_closed_loop, simulate
from mpic_drake.execution.planning import (
    FLOOR_MARGIN,
    complete_generated_mps,
    joint_waypoint_dmps,
    peak_joint_rate,
    plan_start_move,
    with_elbow_bound,
)
from mpic_drake.execution.showcases import SHOWCASES
from mpic_drake.robot import panda_params as pp
from mpic_drake.robot.ik import elbow_down_ik, lowest_elbow_z, solve_tcp_ik
from mpic_drake.station.board import BOARD_SIZE
from mpic_drake.station.build import make_station
from mpic_drake.station.config import StationConfig
from mpic_drake.task import skills

TOOL = SHOWCASES["peg-in-hole"].tool
# The peg-in-hole start (5 cm above the hole, tool down): the TCP pose of the station's q0.
Q0 = np.asarray(pp.Q0_ABOVE_BOARD)
BOARD_TOP = BOARD_SIZE[2]  # the board stands on the table (z = 0)
# A start far from q0 (joint 7 0.85 rad, joint 4 0.6 rad away from the IK of the start seeded
# there): the straight-TCP line slides along the self-motion, peak |dq/dtau| 10.0 rad against
# the joint-space line's 0.85 rad.
FAR_Q0 = np.array([0.9, 0.2, -0.7, -1.4, 0.5, 2.2, 0.6])
# |dq/ds_loc| of a generated move (rad per unit of the MP's phase): a minimum-jerk joint-space
# line peaks at 1.875 times its largest joint change; the random starts change a joint by up to
# ~2 rad.
MAX_RATE = 6.0


@pytest.fixture(scope="module")
def station():
    return make_station(StationConfig(tool=TOOL))


@pytest.fixture(scope="module")
def kin(station):
    return station.kinematics()


@pytest.fixture(scope="module")
def start_pose(kin):
    X = kin.tcp_pose(Q0)[0]
    return X[:3, 3], X[:3, :3]


def random_starts(kin, n: int, seed: int = 0) -> list[np.ndarray]:
    """``n`` configurations in the middle half of each joint's range, TCP above 0.15 m, the TCP
    Jacobian's smallest singular value above 0.05 (away from singularities)."""
    rng = np.random.default_rng(seed)
    lo = pp.Q_MIN + 0.25 * (pp.Q_MAX - pp.Q_MIN)
    hi = pp.Q_MAX - 0.25 * (pp.Q_MAX - pp.Q_MIN)
    starts = []
    while len(starts) < n:
        q = rng.uniform(lo, hi)
        c = kin.evaluate(q[None])
        if c.p_tcp[0, 2] > 0.15 and np.linalg.svd(c.J_tcp[0], compute_uv=False)[-1] > 0.05:
            starts.append(q)
    return starts


def check_move(kin, move, q_start, p, R):
    """The planned move as the controller gets it (the fitted DMP): smooth, on its ends, the
    TCP above the board."""
    dmp = joint_waypoint_dmps(move.path, "move", move.knots).joint
    q, dq = dmp.rollout(np.linspace(0.0, 1.0, 1001))
    assert np.max(np.abs(dq)) < MAX_RATE
    assert np.max(np.abs(np.diff(q, axis=0))) < MAX_RATE / 1000  # continuous, no jump
    np.testing.assert_allclose(q[0], q_start, atol=1e-6)
    c = kin.evaluate(q)
    np.testing.assert_allclose(c.p_tcp[-1], p, atol=1e-3)
    np.testing.assert_allclose(c.R_tcp[-1], R, atol=1e-2)
    assert np.min(c.p_tcp[:, 2]) > BOARD_TOP + FLOOR_MARGIN / 2
    assert np.all((q >= pp.Q_MIN) & (q <= pp.Q_MAX))


@pytest.mark.parametrize("k", range(20))
def test_move_to_the_start_from_a_random_start_is_smooth_and_above_the_board(kin, start_pose, k):
    q_start = random_starts(kin, 20)[k]
    check_move(kin, plan_start_move(kin, q_start, *start_pose), q_start, *start_pose)


def test_a_far_start_goes_in_joint_space_via_a_pose_above_the_start(kin, start_pose):
    p, R = start_pose
    move = plan_start_move(kin, FAR_Q0, p, R)
    assert move.kind == "lifted"
    check_move(kin, move, FAR_Q0, p, R)
    # What it replaces: the straight TCP line to the IK seeded from the start.
    from mpic_drake.robot.ik import straight_tcp_joint_path

    q_goal = solve_tcp_ik(kin, p, R, q_seed=FAR_Q0)
    old = straight_tcp_joint_path(kin, FAR_Q0, q_goal)
    assert peak_joint_rate(old) > 5 * np.max(np.abs(q_goal - FAR_Q0))


def test_a_near_start_keeps_the_straight_tcp_line(kin, start_pose):
    # The workpiece moved 10 cm aside (--goal-offset 0 0.1 0): the line is well-behaved.
    p, R = start_pose[0] + [0.0, 0.1, 0.0], start_pose[1]
    move = plan_start_move(kin, Q0, p, R)
    assert move.kind == "straight"
    c = kin.evaluate(move.path)
    assert np.max(np.abs(c.p_tcp[:, 2] - p[2])) < 1e-3  # on the line, at the start's height
    check_move(kin, move, Q0, p, R)


def test_lowest_elbow_is_where_the_elbow_circle_ends(kin, start_pose):
    p, R = start_pose
    z_low = lowest_elbow_z(kin, p, R, Q0)
    assert z_low < kin.evaluate(Q0[None]).p_elbow[0, 2] - 0.1
    # Aiming lower than that gets no lower (within 1 mm); aiming above it gets there.
    below = elbow_down_ik(kin, p, R, Q0, z_low - 0.05)
    assert kin.evaluate(below[None]).p_elbow[0, 2] > z_low - 1e-3
    above = elbow_down_ik(kin, p, R, Q0, z_low + 0.02)
    assert kin.evaluate(above[None]).p_elbow[0, 2] == pytest.approx(z_low + 0.02, abs=1e-3)


def synthetic_dmps(task, p, quat) -> TaskDmps:
    """Stand-in demonstrated MPs (free air above the start, no teaching): enough for the
    generated move and the first moments of the approach."""
    t = np.linspace(0.0, 1.0, 50)
    entries = []
    for mp in task.mps():
        if mp.objective.segment is None:
            entries.append(MpDmps.holding(Q0, mp.name))
            continue
        path = p + np.outer(t, [0.0, 0.0, -0.01])
        wrench = np.zeros((len(t), 6)) if mp.objective.wrench else None
        entries.append(MpDmps.fit_segment(t, p=path, quat=np.tile(quat, (len(t), 1)),
                                          wrench=wrench, name=mp.name))
    return TaskDmps(task.boundaries(), entries)


def test_an_elbow_bound_under_the_lowest_elbow_of_the_start_is_an_error(station, kin,
                                                                         start_pose):
    from mpic_drake.so3 import matrix_to_quat

    p, R = start_pose
    task = skills.peg_in_hole_task()
    dmps = synthetic_dmps(task, p, matrix_to_quat(R))
    z_low = lowest_elbow_z(kin, p, R, Q0)
    with pytest.raises(ValueError, match=r"MP 'approach': elbow bound z <= 0\.2500 m .*"
                                         r"the lowest elbow there is z = 0\.2"):
        complete_generated_mps(with_elbow_bound(task, 0.25), dmps, station, Q0, None)
    # A bound the start allows plans (the elbow ends under it).
    done = complete_generated_mps(with_elbow_bound(task, z_low + 0.03), dmps, station, Q0, None)
    q_end = done.mps[0].joint.rollout(np.array([1.0]))[0][0]
    assert kin.evaluate(q_end[None]).p_elbow[0, 2] < z_low + 0.03


def test_closed_loop_from_a_far_start_gets_through_the_generated_move(kin, start_pose):
    from mpic_drake.so3 import matrix_to_quat

    p, R = start_pose
    task = skills.peg_in_hole_task()
    dmps = synthetic_dmps(task, p, matrix_to_quat(R))
    config = StationConfig(tool=TOOL, q0=FAR_Q0.tolist())
    options = RunOptions(max_sim_time=4.7, progress_bar=False, settle_time=0.0)
    log, _ = simulate(build_closed_loop(task, dmps, config, options), options)
    s = log.progress[:, 0]
    assert s[-1] > task.boundaries()[1]  # the generated MP [0, 0.2] is done
    assert np.all(np.diff(s) >= -1e-9)
    assert np.min(log.tcp_pose[:, 2]) > BOARD_TOP + FLOOR_MARGIN / 2
