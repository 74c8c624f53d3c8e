"""PdGravityController: the control law, its clamp and modes, and the closed loop on the station."""

import numpy as np
import pytest

from mpic_drake.robot import panda_params as pp
from mpic_drake.robot.panda_params import Q0_ABOVE_BOARD
from mpic_drake.station.build import make_controller_plant
from mpic_drake.station.pd_controller import PdGravityController

Q0 = np.array(Q0_ABOVE_BOARD)


@pytest.fixture(scope="module")
def controller_plant():
    return make_controller_plant("peg")[0]


def _output(system, x, x_d=None):
    context = system.CreateDefaultContext()
    system.GetInputPort("robot_state").FixValue(context, x)
    if x_d is not None:
        system.GetInputPort("desired_state").FixValue(context, x_d)
    return system.GetOutputPort("commanded_torque").Eval(context)


def _acceleration(plant, q, v, tau):
    """The arm's joint accelerations under ``tau``: the plant's forward dynamics."""
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, q)
    plant.SetVelocities(context, v)
    plant.get_actuation_input_port().FixValue(context, tau)
    return plant.EvalTimeDerivatives(context).CopyToVector()[7:]


ZERO = np.zeros(7)
POSES = (Q0, Q0 + np.array([0.3, -0.2, 0.4, 0.3, -0.5, 0.2, 0.1]))


def test_at_zero_error_gravity_compensation_holds_the_arm(controller_plant):
    # The torque at zero error is what holds the arm and its tool: no acceleration, while the
    # unpowered arm falls. Without compensation (the real robot adds g itself) it is zero.
    pd = PdGravityController(controller_plant)
    pd_no_g = PdGravityController(controller_plant, gravity_compensation=False)
    for q in POSES:
        x = np.concatenate([q, ZERO])
        tau = _output(pd, x, x)
        np.testing.assert_allclose(_acceleration(controller_plant, q, ZERO, tau), 0.0, atol=1e-9)
        assert np.abs(_acceleration(controller_plant, q, ZERO, ZERO)).max() > 1.0
        np.testing.assert_array_equal(_output(pd_no_g, x, x), ZERO)


def test_errors_give_the_torques_of_the_authors_gains(controller_plant):
    # The paper's low-level gains [Gold2022]: K_p = diag(600, 600, 600, 600, 250, 150, 50)
    # N m/rad, K_d = diag(50, 50, 50, 20, 20, 20, 10) N m s/rad.
    x = np.concatenate([Q0, ZERO])
    behind = np.concatenate([Q0 + 1e-3, ZERO])  # 1 mrad behind on every joint
    slow = np.concatenate([Q0, np.full(7, 0.01)])  # 0.01 rad/s too slow on every joint
    pd_no_g = PdGravityController(controller_plant, gravity_compensation=False)
    np.testing.assert_allclose(_output(pd_no_g, x, behind),
                               [0.6, 0.6, 0.6, 0.6, 0.25, 0.15, 0.05], rtol=1e-9)
    np.testing.assert_allclose(_output(pd_no_g, x, slow), [0.5, 0.5, 0.5, 0.2, 0.2, 0.2, 0.1],
                               rtol=1e-9)
    # With compensation the PD's part adds to the holding torque.
    pd = PdGravityController(controller_plant)
    np.testing.assert_allclose(_output(pd, x, behind) - _output(pd, x, x),
                               [0.6, 0.6, 0.6, 0.6, 0.25, 0.15, 0.05], rtol=1e-9)


def test_torques_are_clamped_to_the_panda_limits(controller_plant):
    pd = PdGravityController(controller_plant)
    x = np.concatenate([Q0, np.zeros(7)])
    for sign in (1.0, -1.0):
        tau = _output(pd, x, np.concatenate([Q0 + sign * 1.0, np.zeros(7)]))
        np.testing.assert_allclose(np.abs(tau), pp.TAU_MAX)
        assert np.all(np.sign(tau) == sign)


def test_teaching_mode_floats_the_arm_and_damps_the_hand_guided_motion(controller_plant):
    damping = np.array([3.0, 3.0, 3.0, 3.0, 1.0, 1.0, 1.0])
    pd = PdGravityController(controller_plant, mode="teaching", teaching_damping=damping)
    # desired_state is left unconnected: teaching mode never reads it.
    for q in POSES:
        tau_rest = _output(pd, np.concatenate([q, ZERO]))
        np.testing.assert_allclose(_acceleration(controller_plant, q, ZERO, tau_rest), 0.0,
                                   atol=1e-9)
    # Moving, the torque adds D's damping against the motion (it takes energy out).
    v = np.linspace(-0.2, 0.2, 7)
    extra = _output(pd, np.concatenate([q, v])) - tau_rest
    np.testing.assert_allclose(extra, [0.6, 0.4, 0.2, 0.0, -0.2 / 3, -0.4 / 3, -0.2], atol=1e-12)
    assert extra @ v < 0.0


def test_periodic_variant_holds_the_torque_between_updates(controller_plant):
    from pydrake.systems.analysis import Simulator

    pd = PdGravityController(controller_plant, period=0.01)
    context = pd.CreateDefaultContext()
    pd.GetInputPort("robot_state").FixValue(context, np.concatenate([Q0, np.zeros(7)]))
    pd.GetInputPort("desired_state").FixValue(context, np.concatenate([Q0 + 0.01, np.zeros(7)]))
    simulator = Simulator(pd, context)
    simulator.AdvanceTo(0.005)
    tau = pd.GetOutputPort("commanded_torque").Eval(context).copy()
    assert np.abs(tau).max() > 1.0
    pd.GetInputPort("desired_state").FixValue(context, np.concatenate([Q0, np.zeros(7)]))
    simulator.AdvanceTo(0.009)
    np.testing.assert_allclose(pd.GetOutputPort("commanded_torque").Eval(context), tau)


def test_bad_arguments_are_rejected(controller_plant):
    with pytest.raises(ValueError, match="mode"):
        PdGravityController(controller_plant, mode="torque")
    with pytest.raises(ValueError, match="kp"):
        PdGravityController(controller_plant, kp=[1.0, 2.0])


def test_holds_a_pose_for_five_seconds(peg_station, run_station):
    # Start 5 mrad off the pose: the loop pulls the arm in and holds it there.
    q_init = Q0 + 0.005 * np.array([1, -1, 1, -1, 1, -1, 1])
    _, logs = run_station(peg_station, Q0, 5.0, q_init=q_init, log_ports=["robot_state"])
    t, x = logs["robot_state"]
    error = np.abs(x[:7] - Q0[:, None])
    assert error[:, t >= 0.5].max() <= 1e-3
    assert error[:, -1].max() <= 1e-4


def test_without_gravity_compensation_the_pose_sags(run_station):
    # The counter-check of the hold test: g(q) is what keeps the steady-state error small.
    from mpic_drake.station.build import make_station
    from mpic_drake.station.config import load_station_config

    station = make_station(load_station_config("controller: {gravity_compensation: false}"))
    _, logs = run_station(station, Q0, 1.0, q_init=Q0, log_ports=["robot_state"])
    _, x = logs["robot_state"]
    assert np.abs(x[:7, -1] - Q0).max() > 1e-2


def test_tracks_a_joint_step_without_exceeding_torque_limits(peg_station, run_station):
    step = np.array([0.4, -0.15, 0.2, 0.15, 0.3, -0.2, 0.5])
    q_d = Q0 + step
    _, logs = run_station(peg_station, q_d, 2.0, q_init=Q0,
                          log_ports=["robot_state", "commanded_torque"])
    t, x = logs["robot_state"]
    _, tau = logs["commanded_torque"]
    assert np.all(np.abs(tau) <= pp.TAU_MAX[:, None] + 1e-9)
    # The step saturates some joints at first (the clamp is exercised) ...
    assert np.any(np.isclose(np.abs(tau), pp.TAU_MAX[:, None]))
    # ... and the arm settles on the new pose.
    assert np.abs(x[:7, -1] - q_d).max() <= 1e-3
    halfway = np.abs(x[:7, t >= 1.0] - q_d[:, None]).max()
    assert halfway <= 0.02


@pytest.mark.parametrize("mode", ["position", "teaching"])
def test_torque_is_recomputed_when_the_inputs_change_not_the_time(controller_plant, mode):
    # The law has no time, state or parameters: a time step alone (as between the plant's
    # step and the next) keeps the cached torque; a new input value recomputes it.
    pd = PdGravityController(controller_plant, mode=mode)
    context = pd.CreateDefaultContext()
    port = pd.GetOutputPort("commanded_torque")
    x_d = np.concatenate([Q0 + 0.01, np.zeros(7)])
    pd.GetInputPort("robot_state").FixValue(context, np.concatenate([Q0, np.zeros(7)]))
    pd.GetInputPort("desired_state").FixValue(context, x_d)
    tau = port.Eval(context).copy()
    context.SetTime(0.001)
    assert not port.cache_entry().is_out_of_date(context)
    pd.GetInputPort("robot_state").FixValue(context, np.concatenate([Q0, np.full(7, 0.1)]))
    assert port.cache_entry().is_out_of_date(context)
    assert not np.array_equal(port.Eval(context), tau)
    pd.GetInputPort("desired_state").FixValue(context, x_d + 0.01)
    assert port.cache_entry().is_out_of_date(context) == (mode == "position")
