"""The controller's compensation of a measurement delay (docs/architecture.md §2.1): the
prediction of a delayed ``q`` and ``F`` over the delay with the §4.3 model and the commands the
controller sent meanwhile (:func:`~mpic_drake.mpc.controller.predict_over_delay`), and the
controller that starts its OCP from it."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from mpic_drake.messages import MpWindow
from mpic_drake.mpc.controller import MpicPfController, predict_over_delay
from mpic_drake.mpc.model_plant import ModelPlant, PlaneContact, fixed_reference_loop
from mpic_drake.mpc.ocp import IF, IQ, IQD, IS, ISD, NX, MpicModel, OcpConfig
from mpic_drake.mpc.problems import hybrid_mp, single_line
from mpic_drake.robot import panda_params as pp
from mpic_drake.robot.kinematics import PandaKinematics

T_K = 17  # the controller's discrete state: [q_d, qdot_d, s, sdot, sddot, t_k, ...]
S = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
K_E = np.full(6, 5e4)


@pytest.fixture(scope="module")
def kin():
    return PandaKinematics()


def _model(kin, h):
    model = MpicModel(kin, OcpConfig())
    model.set_step(h)
    return model


def _z(q, q_d, F):
    z = np.zeros(NX)
    z[IQ], z[IQD], z[IF] = q, q_d, F
    z[IS], z[ISD] = 0.5, 0.05
    return z


def _step(kin, z, v, h, active=True):
    """The controller's own model, one step of ``h`` with ``qdot_d = v``."""
    w = np.concatenate([v, [0.0]])
    return _model(kin, h).step(z[None], w[None], S[None], K_E[None], np.array([active]))[0]


RNG = np.random.default_rng(0)
Q = pp.Q_HOME + 0.01 * RNG.standard_normal(7)
Q_D = pp.Q_HOME + 0.002 * RNG.standard_normal(7)
F = np.array([0.5, -0.3, -8.0, 0.01, 0.02, 0.0])
V1 = 0.05 * RNG.standard_normal(7)
V2 = 0.05 * RNG.standard_normal(7)


def test_no_delay_is_the_measurement(kin):
    q, F_hat = predict_over_delay(_model(kin, 0.0125), Q, F, Q_D, 1.0, [(0.99, V1)], 0.0, 0.0,
                                  S, K_E, True)
    np.testing.assert_array_equal(q, Q)
    np.testing.assert_array_equal(F_hat, F)


@pytest.mark.parametrize("delay", [1e-3, 3e-3, 0.0125])
def test_one_command_equals_the_models_step_over_the_delay(kin, delay):
    t = 2.0
    commands = [(t - 0.02, V1)]  # an update 20 ms ago commanded V1 since
    q_d_then = Q_D - delay * V1  # the ramp q_d(t - delay)
    q, F_hat = predict_over_delay(_model(kin, 0.0125), Q, F, Q_D, t, commands, delay, delay,
                                  S, K_E, True)
    z = _step(kin, _z(Q, q_d_then, F), V1, delay)
    np.testing.assert_allclose(q, z[IQ], rtol=0, atol=1e-12)
    np.testing.assert_allclose(F_hat, z[IF], rtol=0, atol=1e-10)
    np.testing.assert_allclose(z[IQD], Q_D, atol=1e-12)  # the ramp ends at today's q_d
    assert np.abs(F_hat - F).max() > 1e-3  # the force moved with the commanded motion


def test_an_update_inside_the_delay_splits_the_propagation(kin):
    t, delay = 3.0, 0.015  # longer than the 10 ms period: two commands
    commands = [(t - 0.03, 0 * V1), (t - 0.02, V1), (t - 0.01, V2)]
    q, F_hat = predict_over_delay(_model(kin, 0.0125), Q, F, Q_D, t, commands, delay, delay,
                                  S, K_E, True)
    z = _z(Q, Q_D - 0.01 * V2 - 0.005 * V1, F)
    z = _step(kin, z, V1, 0.005)
    z = _step(kin, _z(z[IQ], z[IQD], z[IF]), V2, 0.01)
    # The model's step freezes J at each step's start; the prediction at the measured q.
    np.testing.assert_allclose(q, z[IQ], atol=1e-6)
    np.testing.assert_allclose(F_hat, z[IF], atol=1e-3)
    np.testing.assert_allclose(z[IQD], Q_D, atol=1e-12)


def test_an_older_wrench_is_propagated_over_its_own_delay_first(kin):
    t, delay_q, delay_F = 1.0, 1e-3, 4e-3
    commands = [(t - 0.01, V1)]
    q, F_hat = predict_over_delay(_model(kin, 0.0125), Q, F, Q_D, t, commands, delay_q,
                                  delay_F, S, K_E, True)
    # F alone over [t - 4 ms, t - 1 ms], then q and F together over the last 1 ms.
    F_mid = _step(kin, _z(Q, Q_D - delay_F * V1, F), V1, delay_F - delay_q)[IF]
    z = _step(kin, _z(Q, Q_D - delay_q * V1, F_mid), V1, delay_q)
    np.testing.assert_allclose(q, z[IQ], atol=1e-12)
    np.testing.assert_allclose(F_hat, z[IF], atol=1e-10)


def test_before_the_first_command_the_arm_was_at_rest(kin):
    t = 0.002
    q, F_hat = predict_over_delay(_model(kin, 0.0125), Q, F, Q_D, t, [(0.0, V1)], 0.003,
                                  0.003, S, K_E, True)
    z = _step(kin, _z(Q, Q_D - 0.002 * V1, F), np.zeros(7), 0.001)
    z = _step(kin, _z(z[IQ], z[IQD], z[IF]), V1, 0.002)
    # J frozen at the measured q (the model's second step takes it 1 ms later).
    np.testing.assert_allclose(q, z[IQ], atol=1e-7)
    np.testing.assert_allclose(F_hat, z[IF], atol=1e-4)


def test_a_wrench_younger_than_the_state_is_refused(kin):
    with pytest.raises(ValueError):
        predict_over_delay(_model(kin, 0.0125), Q, F, Q_D, 1.0, [], 2e-3, 1e-3, S, K_E, True)


def test_negative_delays_are_refused(kin):
    with pytest.raises(ValueError, match="measurement_delay"):
        MpicPfController(kin, measurement_delay=-1e-3)
    with pytest.raises(ValueError, match="wrench_delay"):
        MpicPfController(kin, wrench_delay=float("nan"))


def _hybrid_loop(kin, **controller_kw):
    """The MPC's own model as the plant, pressing a plane of 5e4 N/m (a hybrid MP)."""
    q0 = pp.Q_HOME
    ref, _, _ = single_line(kin, q0, (0.0, 0.05, 0.0))
    z_plane = kin.evaluate(q0[None]).p_tcp[0, 2] + 1e-3  # 1 mm in contact at the start
    win = MpWindow([0.0, 1.0], [hybrid_mp("slide", 0.0, 1.0, K_e=5e4, sdot_ref=0.3)])
    ctrl = MpicPfController(kin, **controller_kw)
    plant = ModelPlant(kin, q0, PlaneContact(z_plane, 5e4))
    diagram, plant, ctrl = fixed_reference_loop(plant, ctrl, ref, win)
    sim = Simulator(diagram)
    sim.Initialize()
    return sim, ctrl


def test_the_controller_starts_its_ocp_from_the_prediction(kin):
    delay, wrench_delay = 2e-3, 3e-3
    sim, ctrl = _hybrid_loop(kin, measurement_delay=delay, wrench_delay=wrench_delay)
    context = sim.get_context()
    cc = ctrl.GetMyContextFromRoot(context)
    for k in range(1, 6):
        t = 0.01 * k
        sim.AdvanceTo(t - 1e-4)  # just before the update at t: what it will read
        mem = cc.get_abstract_state(0).get_value()
        assert mem.plan is not None  # solved at 0 s already
        xd = np.array(cc.get_discrete_state(0).get_value())
        x = np.array(ctrl.get_robot_state_input_port().Eval(cc))
        F_meas = np.array(ctrl.get_wrench_estimate_input_port().Eval(cc))
        q_d = xd[:7] + (t - xd[T_K]) * xd[7:14]  # the ramp's q_d at the update
        q_hat, F_hat = predict_over_delay(ctrl.model, x[:7], F_meas, q_d, t, mem.commands,
                                          delay, delay + wrench_delay, S, np.full(6, 5e4), True)
        sim.AdvanceTo(t + 1e-4)  # just after it
        problem, _, _ = ctrl.last_solve(cc)
        np.testing.assert_allclose(problem.z_init[IQ], q_hat, atol=1e-12)
        np.testing.assert_allclose(problem.z_init[IQD], q_d, atol=1e-12)
        assert np.abs(q_hat - x[:7]).max() > 0.0 or k == 1
        # The force observer blends the predicted F with the plan's (force_gain L).
        F_pred = mem.plan.shifted(t - xd[T_K], ctrl.model.h).z[0, IF]
        np.testing.assert_allclose(problem.z_init[IF],
                                   F_pred + ctrl.force_gain * (F_hat - F_pred), atol=1e-9)
    # The controller keeps the commands the longest delay needs, and the latest.
    mem = cc.get_abstract_state(0).get_value()
    assert len(mem.commands) >= 1 and mem.commands[-1][0] == pytest.approx(0.05)
    assert mem.commands[0][0] <= 0.05 - delay - wrench_delay + 1e-12


def test_without_a_delay_the_controller_keeps_no_history(kin):
    sim, ctrl = _hybrid_loop(kin)
    cc = ctrl.GetMyContextFromRoot(sim.get_context())
    sim.AdvanceTo(0.05 - 1e-4)
    x = np.array(ctrl.get_robot_state_input_port().Eval(cc))
    sim.AdvanceTo(0.05 + 1e-4)
    assert cc.get_abstract_state(0).get_value().commands == ()
    problem, _, _ = ctrl.last_solve(cc)
    np.testing.assert_array_equal(problem.z_init[IQ], x[:7])


def test_tick_delay_starts_at_the_signal_and_delays_it_by_whole_ticks():
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import LogVectorOutput, Sine

    from mpic_drake.execution.closed_loop import TickDelay, delay_ticks

    builder = DiagramBuilder()
    source = builder.AddSystem(Sine(np.ones(2), np.full(2, 5.0), np.array([1.0, 2.0])))
    delay = builder.AddSystem(TickDelay(2, delay_ticks(3e-3)))
    builder.Connect(source.get_output_port(0), delay.get_input_port())
    log_u = LogVectorOutput(source.get_output_port(0), builder, 1e-3)
    log_y = LogVectorOutput(delay.get_output_port(), builder, 1e-3)
    sim = Simulator(builder.Build())
    sim.AdvanceTo(0.05)
    u = log_u.FindLog(sim.get_context()).data().T
    y = log_y.FindLog(sim.get_context()).data().T
    np.testing.assert_allclose(y[:3], np.tile(u[0], (3, 1)))  # full of the initial value
    np.testing.assert_allclose(y[3:], u[:-3], atol=1e-12)
    with pytest.raises(ValueError):
        delay_ticks(1.5e-3)
    with pytest.raises(ValueError):
        delay_ticks(-1e-3)


def test_the_run_compensates_its_known_delays():
    from types import SimpleNamespace

    from mpic_drake.execution.closed_loop import (
        RunOptions,
        compensated_delays,
        estimator_lag_s,
    )
    from mpic_drake.hardware.config import PandaLcmConfig
    from mpic_drake.station.build import StationConfig

    config = StationConfig()
    assert estimator_lag_s(config, "momentum_observer") == pytest.approx(0.01)  # 1 / K_O
    assert estimator_lag_s(config, "ft_sensor") == pytest.approx(
        1e-3 / (1 - np.exp(-2 * np.pi * 50 * 1e-3)))
    # Directly: nothing by default, the injected delays in an experiment.
    assert compensated_delays(RunOptions(), None, config) == (0.0, 0.0)
    assert compensated_delays(RunOptions(command_delay_s=3e-3), None, config) == (3e-3, 0.0)
    assert compensated_delays(RunOptions(command_delay_s=3e-3, delay_compensation_s=0.0),
                              None, config) == (0.0, 0.0)
    # Over LCM: the link's delay and the lag of the estimator behind the wrench.
    link = SimpleNamespace(config=PandaLcmConfig())
    assert compensated_delays(RunOptions(lcm="memq://"), link, config) == pytest.approx(
        (2e-3, 0.01))
    link = SimpleNamespace(config=PandaLcmConfig(ft_channel="FT", wrench_delay_s=None,
                                                 loop_delay_s=5e-3))
    assert compensated_delays(RunOptions(lcm="memq://"), link, config) == pytest.approx(
        (5e-3, estimator_lag_s(config, "ft_sensor")))
    assert compensated_delays(RunOptions(lcm="memq://", wrench_delay_s=0.0), link,
                              config) == pytest.approx((5e-3, 0.0))
    with pytest.raises(ValueError):
        PandaLcmConfig(loop_delay_s=-1e-3)
