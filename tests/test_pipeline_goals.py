"""Goal offsets and the elbow-aware start posture of a run's planning (paper §III-B).

Budget: about 2 s (inverse kinematics on the station's kinematics, no simulation).
"""

import numpy as np
import pytest

from mpic_drake.execution.planning import (
    ELBOW_IK_MARGIN,
    elbow_z_upper,
    first_demonstrated_mp,
    goal_offset_for,
    with_elbow_bound,
)
from mpic_drake.execution.showcases import SHOWCASES
from mpic_drake.robot.ik import elbow_down_ik, solve_tcp_ik, straight_tcp_joint_path
from mpic_drake.station.build import make_station
from mpic_drake.station.config import StationConfig
from mpic_drake.task import skills


@pytest.fixture(scope="module")
def kin():
    return make_station(StationConfig(tool=SHOWCASES["peg-in-hole"].tool)).kinematics()


def test_goal_offset_translates_every_demonstrated_mp():
    task = skills.peg_in_hole_task()
    goal = goal_offset_for(task, [0.0, 0.1, 0.0])
    assert goal.from_mp == first_demonstrated_mp(task) == 1
    assert goal.translation == (0.0, 0.1, 0.0)
    assert goal_offset_for(task, [0.0, 0.0, 0.0]) is None
    with pytest.raises(ValueError, match="3 finite numbers"):
        goal_offset_for(task, [0.0, np.nan, 0.0])


def test_elbow_bound_is_added_to_every_mp_but_the_generated_move_to_the_start():
    # The move to the demonstration's start begins wherever the robot stands (maybe above the
    # bound) and is planned to end under it; bounded, its progress would never start.
    task = with_elbow_bound(skills.peg_in_hole_task(), 0.58)
    assert task.mps()[0].objective.generated == "to_next_start"
    assert [elbow_z_upper(mp) for mp in task.mps()] == [None] + [0.58] * 3
    assert elbow_z_upper(skills.peg_in_hole_task().mps()[1]) is None


def test_elbow_down_ik_keeps_the_tcp_pose_and_lowers_the_elbow(kin):
    p = np.array([0.6, 0.1, 0.09])
    R = np.diag([1.0, -1.0, -1.0])
    q_top = solve_tcp_ik(kin, p, R, q_seed=np.asarray(StationConfig().q0))
    z_top = kin.evaluate(q_top[None]).p_elbow[0, 2]
    z_target = z_top - ELBOW_IK_MARGIN
    q = elbow_down_ik(kin, p, R, q_top, z_target)
    c = kin.evaluate(q[None])
    np.testing.assert_allclose(c.p_tcp[0], p, atol=1e-4)
    np.testing.assert_allclose(c.R_tcp[0], R, atol=1e-3)
    assert c.p_elbow[0, 2] == pytest.approx(z_target, abs=1e-3)
    # Off the top of the self-motion circle the null space moves the elbow's z.
    def null_slope(c):
        n = np.linalg.svd(c.J_tcp[0])[2][-1]
        return abs(c.J_elbow[0][2] @ n)
    assert null_slope(c) > 2.0 * null_slope(kin.evaluate(q_top[None]))
    # Already low enough: unchanged.
    np.testing.assert_array_equal(elbow_down_ik(kin, p, R, q_top, z_top + 0.01), q_top)


def test_generated_move_keeps_the_tcp_on_a_straight_line_to_an_elbow_down_goal(kin):
    """The move to the demonstration's start under an elbow bound: from the station's start to
    a pose 10 cm aside with the elbow 5 cm lower; joint interpolation swung the TCP 5 cm down."""
    q0 = np.asarray(StationConfig().q0)
    p, R = np.array([0.6, 0.1, 0.09]), np.diag([1.0, -1.0, -1.0])
    q_goal = elbow_down_ik(kin, p, R, solve_tcp_ik(kin, p, R, q_seed=q0), 0.54)
    path = straight_tcp_joint_path(kin, q0, q_goal)
    np.testing.assert_array_equal(path[0], q0)
    np.testing.assert_array_equal(path[-1], q_goal)
    c = kin.evaluate(path)
    a, b = c.p_tcp[0], c.p_tcp[-1]
    tau = (c.p_tcp - a) @ (b - a) / ((b - a) @ (b - a))
    off_line = np.linalg.norm(c.p_tcp - (a + tau[:, None] * (b - a)), axis=1)
    assert np.max(off_line) < 1e-3  # the pull towards q_goal bends the line a little
    assert np.all(np.diff(tau) > 0)  # monotonic along the line
    assert np.all(np.diff(c.p_elbow[:, 2]) < 1e-4)  # the elbow goes down all the way
    assert c.p_elbow[-1, 2] == pytest.approx(0.54, abs=1e-3)
    assert np.max(np.abs(np.diff(path, axis=0))) < 0.25  # continuous, no branch jump
    # What it replaces: straight in joint space, the TCP leaves the line by centimetres.
    lin = kin.evaluate(q0 + np.linspace(0, 1, 41)[:, None] * (q_goal - q0)).p_tcp
    t_lin = (lin - a) @ (b - a) / ((b - a) @ (b - a))
    assert np.max(np.linalg.norm(lin - (a + t_lin[:, None] * (b - a)), axis=1)) > 0.01
