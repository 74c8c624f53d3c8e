"""TcpSpeedGuard: the law on single samples, the LeafSystem's ports, and a released push on the
station's arm that the guard keeps near the MP's TCP speed bound."""

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantValueSource, ConstantVectorSource, LogVectorOutput

from mpic_drake.messages import MpSpec, MpWindow
from mpic_drake.mpc.speed_guard import FORCE_ONSET, RAMP, TcpSpeedGuard, guarded_desired
from mpic_drake.robot import panda_params as pp
from mpic_drake.robot.kinematics import PandaKinematics
from mpic_drake.robot.panda_params import Q0_ABOVE_BOARD

Q0 = np.array(Q0_ABOVE_BOARD)
KP, KD = np.asarray(pp.KP, dtype=float), np.asarray(pp.KD, dtype=float)
Z_AXIS = np.array([False, False, True])
V_MAX = 0.03


@pytest.fixture(scope="module")
def kin():
    return PandaKinematics()


def _joint_offset(J, dx):
    """Joints that move the TCP by ``dx`` (3,) in world, orientation kept (first order)."""
    return np.linalg.lstsq(J, np.concatenate([dx, np.zeros(3)]), rcond=None)[0]


def _push(J, q, q_d, qdot_d):
    """The PD's drive as a TCP wrench against a rigid contact (6,): (J K_p^-1 J^T)^-1 J e."""
    e = (q_d - q) + KD / KP * qdot_d
    return np.linalg.solve((J / KP) @ J.T, J @ e)


def _state(J, push, speed):
    """A sample pressing down by ``push`` (m) and moving down at ``speed`` (m/s), and a small
    lateral offset, as a plug held against a socket's wall while it is pushed in."""
    q_d = Q0 + _joint_offset(J, np.array([0.001, 0.0, -push]))
    qdot = _joint_offset(J, np.array([0.0, 0.0, -speed]))
    return q_d, qdot


def test_below_the_bound_or_without_one_the_command_passes_unchanged(kin):
    J = kin.tcp_kinematics(Q0)[2][0]
    q_d, qdot = _state(J, 0.005, 0.5 * V_MAX)
    zero = np.zeros(7)
    for v_max, axes in ((V_MAX, Z_AXIS), (np.inf, Z_AXIS), (V_MAX, np.zeros(3, dtype=bool))):
        out, beta, _ = guarded_desired(Q0, qdot, q_d, zero, J, KP, KD, v_max, axes)
        assert out is q_d and beta == 0.0
    # Fast, but the drive brakes the motion (it points against it): nothing is taken back.
    q_up = Q0 + _joint_offset(J, np.array([0.0, 0.0, 0.005]))
    out, beta, speed = guarded_desired(Q0, 3 * qdot / 0.5, q_up, zero, J, KP, KD, V_MAX, Z_AXIS)
    assert out is q_up and beta == 0.0 and speed == pytest.approx(3 * V_MAX, rel=1e-6)


def test_far_over_the_bound_the_push_along_the_guarded_axis_is_taken_back(kin):
    J = kin.tcp_kinematics(Q0)[2][0]
    q_d, qdot = _state(J, 0.005, (1 + RAMP) * V_MAX * 1.2)
    qdot_d = _joint_offset(J, np.array([0.0, 0.0, -0.01]))
    out, beta, speed = guarded_desired(Q0, qdot, q_d, qdot_d, J, KP, KD, V_MAX, Z_AXIS)
    assert beta == 1.0
    assert speed == pytest.approx((1 + RAMP) * V_MAX * 1.2, rel=1e-6)
    before, after = _push(J, Q0, q_d, qdot_d), _push(J, Q0, out, qdot_d)
    assert before[2] < -10.0  # N, pressing down
    # No push left along z; the lateral forces (the plug held against a wall) and the torques
    # as they were.
    assert abs(after[2]) < 1e-9 * abs(before[2])
    np.testing.assert_allclose(after[[0, 1, 3, 4, 5]], before[[0, 1, 3, 4, 5]],
                               atol=1e-9 * abs(before[2]))


def test_a_sideways_drag_that_pushes_down_through_the_arms_coupling_is_taken_back(kin):
    # A peg dragged against a hole's wall while it slides down the hole: the command's offset
    # is sideways only, but the joint PD's Cartesian stiffness couples the axes, so it pushes
    # down too (about 15 N for 10 mm at q0). Along z that push is taken back, the drag kept.
    J = kin.tcp_kinematics(Q0)[2][0]
    zero = np.zeros(7)
    q_d = Q0 + _joint_offset(J, np.array([0.01, 0.0, 0.0]))
    qdot = _joint_offset(J, np.array([0.0, 0.0, -3 * V_MAX]))
    assert abs((J[:3] @ (q_d - Q0))[2]) < 1e-12  # no offset along z
    before = _push(J, Q0, q_d, zero)
    assert before[2] < -10.0
    out, beta, _ = guarded_desired(Q0, qdot, q_d, zero, J, KP, KD, V_MAX, Z_AXIS)
    after = _push(J, Q0, out, zero)
    assert beta == 1.0 and abs(after[2]) < 1e-9 * abs(before[2])
    np.testing.assert_allclose(after[[0, 1, 3, 4, 5]], before[[0, 1, 3, 4, 5]],
                               atol=1e-9 * abs(before[0]))


def test_between_the_bound_and_the_ramps_end_part_of_the_push_is_taken_back(kin):
    J = kin.tcp_kinematics(Q0)[2][0]
    zero = np.zeros(7)
    q_d, qdot = _state(J, 0.004, (1 + 0.5 * RAMP) * V_MAX)
    out, beta, _ = guarded_desired(Q0, qdot, q_d, zero, J, KP, KD, V_MAX, Z_AXIS)
    assert beta == pytest.approx(0.5, rel=1e-6)
    assert _push(J, Q0, out, zero)[2] == pytest.approx(0.5 * _push(J, Q0, q_d, zero)[2],
                                                       rel=1e-9)


def test_a_contact_force_past_the_onset_takes_back_the_push_along_its_axis(kin):
    # A peg caught on a hole's rim while the search drags it sideways: the arm at rest (no
    # speed), the estimate pressing along +x against 25 N bounds. The push along x is taken
    # back in proportion from FORCE_ONSET to the bound, the press down (z) kept.
    J = kin.tcp_kinematics(Q0)[2][0]
    zero = np.zeros(7)
    q_d = Q0 + _joint_offset(J, np.array([0.004, 0.0, -0.003]))
    before = _push(J, Q0, q_d, zero)
    assert before[0] > 10.0 and before[2] < -10.0
    f_max = np.full(3, 25.0)
    for f_x, beta in ((0.5 * FORCE_ONSET * 25.0, 0.0), (0.5 * (1 + FORCE_ONSET) * 25.0, 0.5),
                      (30.0, 1.0)):
        out, b, _ = guarded_desired(Q0, zero, q_d, zero, J, KP, KD, np.inf, np.ones(3, bool),
                                    force=np.array([f_x, 0.0, -5.0]), f_max=f_max)
        assert b == pytest.approx(beta, abs=1e-9)
        after = _push(J, Q0, out, zero)
        assert after[0] == pytest.approx((1 - beta) * before[0], rel=1e-9)
        np.testing.assert_allclose(after[1:], before[1:], atol=1e-9 * before[0])
    # A force against the push (the contact pushes the tool where the PD pulls it away), or on
    # an axis without a bound: nothing to take back.
    for force, bound in ((np.array([-30.0, 0.0, 0.0]), f_max),
                         (np.array([30.0, 0.0, 0.0]), np.array([np.inf, 25.0, 25.0]))):
        out, b, _ = guarded_desired(Q0, zero, q_d, zero, J, KP, KD, np.inf, np.ones(3, bool),
                                    force=force, f_max=bound)
        assert b == 0.0
        np.testing.assert_array_equal(out, q_d)


def test_the_system_reads_the_force_bound_and_a_finite_estimate_only(kin):
    guard = TcpSpeedGuard(kin)
    J = kin.tcp_kinematics(Q0)[2][0]
    zero = np.zeros(7)
    x_d = np.concatenate([Q0 + _joint_offset(J, np.array([0.004, 0.0, 0.0])), zero])
    spec = MpSpec("search", 0.0, 1.0, F_max=np.array([25.0, 25.0, 25.0, 5.0, 5.0, 5.0]))
    context = _guard_context(guard, Q0, zero, x_d, spec)
    # Unconnected: no force part.
    np.testing.assert_array_equal(guard.GetOutputPort("desired_state").Eval(context), x_d)
    port = guard.GetInputPort("wrench_estimate")
    port.FixValue(context, np.array([30.0, 0.0, 0.0, 0.0, 0.0, 0.0]))
    out = guard.GetOutputPort("desired_state").Eval(context)
    assert guard.GetOutputPort("guard").Eval(context)[0] == 1.0
    assert abs(_push(J, Q0, out[:7], zero)[0]) < 1e-9
    # A non-finite estimate is the controller's fault: no force part; nor without a bound, nor
    # with the force part off.
    port.FixValue(context, np.full(6, np.nan))
    np.testing.assert_array_equal(guard.GetOutputPort("desired_state").Eval(context), x_d)
    port.FixValue(context, np.array([30.0, 0.0, 0.0, 0.0, 0.0, 0.0]))
    guard.GetInputPort("mp_window").FixValue(context, MpWindow([0.0, 1.0], [MpSpec(
        "free", 0.0, 1.0)]))
    np.testing.assert_array_equal(guard.GetOutputPort("desired_state").Eval(context), x_d)
    off = TcpSpeedGuard(kin, force_guard=False)
    context = _guard_context(off, Q0, zero, x_d, spec)
    off.GetInputPort("wrench_estimate").FixValue(context, np.array([30.0, 0, 0, 0, 0, 0]))
    np.testing.assert_array_equal(off.GetOutputPort("desired_state").Eval(context), x_d)


def _guard_context(guard, q, qdot, x_d, spec):
    context = guard.CreateDefaultContext()
    guard.GetInputPort("robot_state").FixValue(context, np.concatenate([q, qdot]))
    guard.GetInputPort("desired_state").FixValue(context, x_d)
    guard.GetInputPort("mp_window").FixValue(context, MpWindow([0.0, 1.0], [spec]))
    return context


def test_the_system_keeps_the_smaller_of_the_active_mps_two_bounds_on_every_axis(kin):
    guard = TcpSpeedGuard(kin)
    J = kin.tcp_kinematics(Q0)[2][0]
    q_d, qdot = _state(J, 0.005, 3 * V_MAX)
    x_d = np.concatenate([q_d, np.zeros(7)])
    press = MpSpec("press", 0.0, 1.0, tcp_speed_max=V_MAX,
                   force_axes=np.array([False, False, True, False, False, False]))
    # The same bound on a motion-controlled MP, and as the guard's alone (no rows in the QP):
    # the push is a push whatever stored it (friction's sideways, a press's down).
    move = MpSpec("move", 0.0, 1.0, tcp_speed_max=V_MAX)
    guard_only = MpSpec("slide", 0.0, 1.0, guard_speed_max=V_MAX)
    both = MpSpec("slide", 0.0, 1.0, tcp_speed_max=10 * V_MAX, guard_speed_max=V_MAX)
    for spec in (press, move, guard_only, both):
        context = _guard_context(guard, Q0, qdot, x_d, spec)
        out = guard.GetOutputPort("desired_state").Eval(context)
        beta, speed = guard.GetOutputPort("guard").Eval(context)
        assert beta == 1.0 and speed == pytest.approx(3 * V_MAX, rel=1e-6), spec.name
        assert abs(_push(J, Q0, out[:7], out[7:])[2]) < 1e-9
        np.testing.assert_array_equal(out[7:], x_d[7:])  # qdot_d is never changed
    # An MP without a bound, or with bounds above the speed: unchanged.
    for spec in (MpSpec("free", 0.0, 1.0),
                 MpSpec("fast", 0.0, 1.0, tcp_speed_max=4 * V_MAX, guard_speed_max=5 * V_MAX)):
        context = _guard_context(guard, Q0, qdot, x_d, spec)
        np.testing.assert_array_equal(guard.GetOutputPort("desired_state").Eval(context), x_d)
        assert guard.GetOutputPort("guard").Eval(context)[0] == 0.0
    # A non-finite robot state is the controller's fault to handle: passed through as it is.
    context = _guard_context(guard, Q0, np.full(7, np.nan), x_d, press)
    np.testing.assert_array_equal(guard.GetOutputPort("desired_state").Eval(context), x_d)
    assert guard.GetOutputPort("guard").Eval(context)[0] == 0.0


def test_a_guard_only_bound_adds_no_rows_to_the_mpcs_qp():
    from mpic_drake.mpc.qp import GROUP_SPEED, constraint_groups

    assert GROUP_SPEED not in constraint_groups(
        MpWindow([0.0, 1.0], [MpSpec("slide", 0.0, 1.0, guard_speed_max=V_MAX)]))
    assert GROUP_SPEED in constraint_groups(
        MpWindow([0.0, 1.0], [MpSpec("slide", 0.0, 1.0, tcp_speed_max=V_MAX)]))


def test_a_sideways_lunge_is_braked_along_its_own_axis(kin):
    # A peg that stuck on the board while the plan slid on, and slips: the stored push is
    # sideways (x), and the TCP runs along it. The guard takes back the x push, not the press.
    guard = TcpSpeedGuard(kin)
    J = kin.tcp_kinematics(Q0)[2][0]
    q_d = Q0 + _joint_offset(J, np.array([0.004, 0.0, -0.003]))
    qdot = _joint_offset(J, np.array([3 * V_MAX, 0.0, 0.0]))
    x_d = np.concatenate([q_d, np.zeros(7)])
    context = _guard_context(guard, Q0, qdot, x_d, MpSpec("slide", 0.0, 1.0,
                                                          guard_speed_max=V_MAX))
    out = guard.GetOutputPort("desired_state").Eval(context)
    before, after = _push(J, Q0, q_d, np.zeros(7)), _push(J, Q0, out[:7], np.zeros(7))
    assert before[0] > 10.0
    assert abs(after[0]) < 1e-9 * before[0]
    np.testing.assert_allclose(after[1:], before[1:], atol=1e-9 * before[0])


def test_a_bound_on_one_world_axis_brakes_that_axis_alone(kin):
    # guard_axis_speed_max [inf, inf, V_MAX]: a drop along z is braked, the same speed
    # sideways is not (a slide's lateral motion), and the smallest bound acts on each axis.
    guard = TcpSpeedGuard(kin)
    J = kin.tcp_kinematics(Q0)[2][0]
    q_d, qdot_down = _state(J, 0.005, 3 * V_MAX)
    q_side = Q0 + _joint_offset(J, np.array([0.004, 0.0, -0.003]))
    qdot_side = _joint_offset(J, np.array([3 * V_MAX, 0.0, 0.0]))
    z_only = MpSpec("slide", 0.0, 1.0, guard_axis_speed_max=[np.inf, np.inf, V_MAX])
    x_d = np.concatenate([q_d, np.zeros(7)])
    context = _guard_context(guard, Q0, qdot_down, x_d, z_only)
    out = guard.GetOutputPort("desired_state").Eval(context)
    beta, speed = guard.GetOutputPort("guard").Eval(context)
    assert beta == 1.0 and speed == pytest.approx(3 * V_MAX, rel=1e-6)
    assert abs(_push(J, Q0, out[:7], out[7:])[2]) < 1e-9
    x_side = np.concatenate([q_side, np.zeros(7)])
    context = _guard_context(guard, Q0, qdot_side, x_side, z_only)
    np.testing.assert_array_equal(guard.GetOutputPort("desired_state").Eval(context), x_side)
    assert guard.GetOutputPort("guard").Eval(context)[0] == 0.0
    # With a looser bound on all axes too, z keeps its own; x is braked by the common one.
    both = z_only.replace(guard_speed_max=2 * V_MAX)
    context = _guard_context(guard, Q0, qdot_side, x_side, both)
    assert guard.GetOutputPort("guard").Eval(context)[0] == pytest.approx(
        (3 * V_MAX - 2 * V_MAX) / (RAMP * 2 * V_MAX), rel=1e-6)
    with pytest.raises(ValueError, match="guard_axis_speed_max must be 3"):
        MpSpec("bad", 0.0, 1.0, guard_axis_speed_max=[V_MAX, V_MAX])


def _released_push(station, guarded: bool, push: float = 0.008, duration: float = 0.6):
    """The arm at rest at q0 commanded ``push`` below itself along z (a press whose resistance
    has vanished), through the guard or not. Returns (times, TCP positions (K, 3))."""
    kin = station.kinematics()
    J = kin.tcp_kinematics(Q0)[2][0]
    x_d = np.concatenate([Q0 + _joint_offset(J, np.array([0.0, 0.0, -push])), np.zeros(7)])
    builder = DiagramBuilder()
    st = builder.AddSystem(station.diagram)
    command = builder.AddSystem(ConstantVectorSource(x_d)).get_output_port()
    if guarded:
        spec = MpSpec("press", 0.0, 1.0, tcp_speed_max=V_MAX,
                      force_axes=np.array([False, False, True, False, False, False]))
        window = builder.AddSystem(ConstantValueSource(AbstractValue.Make(
            MpWindow([0.0, 1.0], [spec]))))
        guard = builder.AddSystem(TcpSpeedGuard(kin))
        builder.Connect(command, guard.GetInputPort("desired_state"))
        builder.Connect(st.GetOutputPort("robot_state"), guard.GetInputPort("robot_state"))
        builder.Connect(window.get_output_port(), guard.GetInputPort("mp_window"))
        command = guard.GetOutputPort("desired_state")
    builder.Connect(command, st.GetInputPort("desired_state"))
    logger = LogVectorOutput(st.GetOutputPort("tcp_pose"), builder, 0.001)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    station.set_initial_state(st.GetMyMutableContextFromRoot(context), Q0)
    Simulator(diagram, context).AdvanceTo(duration)
    log = logger.FindLog(context)
    return log.sample_times(), log.data()[:3].T


def test_a_released_push_runs_near_the_bound_instead_of_away(peg_station):
    # An 8 mm push let go in free air: the PD alone runs the TCP at over twice the bound;
    # through the guard it stays under the ramp's end, still arrives, and no less straight
    # (a joint PD's step is not a straight line in Cartesian space).
    from mpic_drake.station.build import make_station

    runs = {guarded: _released_push(station, guarded)
            for guarded, station in ((True, peg_station), (False, make_station()))}
    peak = {g: -(np.diff(p[:, 2]) / np.diff(t)).min() for g, (t, p) in runs.items()}
    aside = {g: np.abs(p[:, :2] - p[0, :2]).max() for g, (t, p) in runs.items()}
    assert peak[False] > 2 * V_MAX
    assert peak[True] < (1 + RAMP) * V_MAX
    assert aside[True] <= aside[False]
    t, p = runs[True]
    assert p[-1, 2] - p[0, 2] == pytest.approx(-0.008, abs=0.0005)


def test_the_report_counts_the_samples_in_which_the_guard_acted():
    from mpic_drake.execution.report import speed_guard_figures
    from mpic_drake.execution.run_log import RunLog

    t = np.arange(5) * 0.01
    z = np.zeros((5, 7))
    log = RunLog(t=t, q=z, v=z, tcp_pose=z, elbow=z[:, :3], wrench=z[:, :6], progress=z[:, :3],
                 insertion_depth=t, solve_ms=t, iterations=t,
                 speed_guard=np.array([[0, 0.01], [0.4, 0.035], [1.0, 0.05], [0, 0.02],
                                       [0, 0.0]]))
    assert speed_guard_figures(log, True) == {"on": True, "active_samples": 2, "beta_max": 1.0,
                                              "speed_max_m_s": 0.05}
    off = speed_guard_figures(RunLog(t=t, q=z, v=z, tcp_pose=z, elbow=z[:, :3], wrench=z[:, :6],
                                     progress=z[:, :3], insertion_depth=t, solve_ms=t,
                                     iterations=t), False)
    assert off == {"on": False, "active_samples": None, "beta_max": None, "speed_max_m_s": None}


def test_the_rj45_plug_that_the_latch_lets_go_is_braked_to_a_safe_stop():
    # With the converged real-time solver the model's lagging force state predicts a slow plug
    # when the latch gives; without the guard the plug ran into its stop at 65-82 mm/s, 1.48
    # times the force bound (docs/architecture.md §8.6). Through the guard it stays safe.
    from mpic_drake.execution.closed_loop import RunOptions
    from mpic_drake.execution.showcases import run_showcase

    report, log, _ = run_showcase("snap-ethernet", RunOptions(solver="rti-riccati",
                                                              progress_bar=False))
    guard = report["speed_guard"]
    assert guard["on"] and guard["active_samples"] > 0 and guard["beta_max"] > 0.5
    assert report["safe"] and report["force_bound_ratio_max"] <= 1.0
    assert report["success"]
