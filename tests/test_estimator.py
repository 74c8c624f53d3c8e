"""ContactForceEstimator: F/T sensor and momentum observer, docs/architecture.md §3 sign
convention."""

import numpy as np
import pytest
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import ExternallyAppliedSpatialForce

from mpic_drake.robot.ik import solve_tcp_ik
from mpic_drake.robot.panda_params import Q0_ABOVE_BOARD
from mpic_drake.station.build import make_station
from mpic_drake.station.config import EstimatorConfig, load_station_config
from mpic_drake.station.estimator import ContactForceEstimator

Q0 = np.array(Q0_ABOVE_BOARD)
# The environment's wrench on the tool at the TCP, world axes: [f (N), m (N m)].
F_ENV = np.array([3.0, -2.0, 8.0, 0.10, 0.20, -0.05])


def _station(kind, extra=""):
    return make_station(load_station_config(f"estimator: {{kind: {kind}{extra}}}"))


def _wrench_on_tool(station, wrench):
    force = ExternallyAppliedSpatialForce()
    force.body_index = station.models.tool_body.index()
    force.p_BoBq_B = station.models.tcp_frame.GetFixedPoseInBodyFrame().translation()
    force.F_Bq_W = SpatialForce(wrench[3:], wrench[:3])
    return [force]


@pytest.mark.parametrize("kind, tolerance", [("ft_sensor", 0.02), ("momentum_observer", 0.10)])
def test_recovers_a_known_wrench_on_the_tool(kind, tolerance, run_station):
    station = _station(kind)
    context, _ = run_station(station, Q0, 1.0, q_init=Q0,
                             applied=_wrench_on_tool(station, F_ENV))
    estimate = station.diagram.GetOutputPort("wrench_estimate").Eval(context)
    expected = -F_ENV  # the robot's wrench on the environment
    assert np.linalg.norm(estimate[:3] - expected[:3]) <= tolerance * np.linalg.norm(expected[:3])
    assert np.linalg.norm(estimate[3:] - expected[3:]) <= tolerance * np.linalg.norm(expected[3:])
    # Per axis too (each component is at least 0.05 in magnitude).
    np.testing.assert_allclose(estimate, expected, rtol=tolerance, atol=tolerance * 0.05)


@pytest.mark.parametrize("kind", ["ft_sensor", "momentum_observer"])
def test_pressing_down_on_the_board_reads_negative_fz(kind, run_station):
    station = _station(kind)
    kin = station.kinematics()
    p_E = station.feature_pose("hole").translation()
    q_above = solve_tcp_ik(kin, p_E + [0.03, 0.0, 0.005])
    q_press = solve_tcp_ik(kin, p_E + [0.03, 0.0, -0.003])  # 3 mm into the board
    context, _ = run_station(station, q_press, 1.5, q_init=q_above)
    estimate = station.diagram.GetOutputPort("wrench_estimate").Eval(context)
    contacts = station.diagram.GetOutputPort("contact_results").Eval(context)
    assert contacts.num_point_pair_contacts() >= 1
    # The force the tool exerts on the board, from the plant's contact results.
    f_on_board = np.zeros(3)
    tool = station.models.tool_body.index()
    for i in range(contacts.num_point_pair_contacts()):
        info = contacts.point_pair_contact_info(i)
        f_B = info.contact_force()  # on body B
        f_on_board += -f_B if info.bodyB_index() == tool else f_B
    assert f_on_board[2] < -1.0
    assert estimate[2] < 0.0
    np.testing.assert_allclose(estimate[:3], f_on_board, rtol=0.02, atol=0.02)
    # Coulomb: the lateral part stays within mu = 0.3 of the normal force.
    assert np.hypot(*estimate[:2]) <= 0.3 * abs(estimate[2]) * 1.02


def test_observer_reads_nothing_during_free_motion(run_station):
    station = _station("momentum_observer")
    step = np.array([0.3, -0.1, 0.2, 0.1, 0.2, -0.2, 0.3])
    _, logs = run_station(station, Q0 + step, 1.0, q_init=Q0,
                          log_ports=["wrench_estimate", "robot_state"])
    _, w = logs["wrench_estimate"]
    _, x = logs["robot_state"]
    assert np.abs(x[7:]).max() > 0.3  # it did move fast
    assert np.abs(w[:3]).max() < 0.5 and np.abs(w[3:]).max() < 0.05


def test_ft_noise_is_seeded_and_filtered_and_bias_is_calibrated_out(run_station):
    yaml = (", noise_std_force: 0.5, noise_std_torque: 0.01, cutoff_hz: 20.0, "
            "bias: [1.0, -2.0, 3.0, 0.1, 0.0, -0.1]")
    runs = []
    for seed in (7, 7, 8):
        station = make_station(load_station_config(
            f"random_seed: {seed}\nestimator: {{kind: ft_sensor{yaml}}}"))
        _, logs = run_station(station, Q0, 0.6, q_init=Q0, log_ports=["ft_wrench"])
        runs.append(logs["ft_wrench"][1][:, 100:])
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])
    w = runs[0]
    # Unbiased (the offset is removed), and the filter cuts the 0.5 N white noise well down.
    assert np.abs(w[:3].mean(axis=1)).max() < 0.1
    assert 0.01 < w[:3].std(axis=1).max() < 0.25


def test_ft_raw_removes_the_tool_weight():
    station = make_station()
    plant = station.controller_plant
    estimator = station.diagram.GetSubsystemByName("estimator")
    tool = plant.GetBodyByName("peg")
    m = tool.default_mass()
    # A tool hanging still: the sensor holds its weight, so the wrench on the environment is 0.
    context = plant.CreateDefaultContext()
    plant.SetPositions(context, Q0)
    X_WB = plant.EvalBodyPoseInWorld(context, tool)
    f_W = np.array([0.0, 0.0, 9.81 * m])
    p_cm_W = X_WB.rotation() @ tool.default_com()
    m_W = np.cross(p_cm_W, f_W)
    R_BW = X_WB.rotation().inverse()
    F_S_B = SpatialForce(R_BW @ m_W, R_BW @ f_W)
    raw = estimator.ft_raw(Q0, F_S_B, np.zeros(6))
    np.testing.assert_allclose(raw, 0.0, atol=1e-4)


def test_bad_kind_is_rejected():
    station = make_station()
    with pytest.raises(ValueError, match="kind"):
        ContactForceEstimator(station.controller_plant, station.models.sensor_joint.index(),
                              EstimatorConfig(kind="magic"))



def test_ft_sensor_alone_needs_no_commanded_torque():
    # Only the observer uses the commanded torque: the F/T estimator updates with that input
    # unconnected (so in the station it leaves the PD's output unevaluated), the observer not.
    from pydrake.systems.analysis import Simulator

    station = make_station()
    plant = station.controller_plant
    for kind in ("ft_sensor", "momentum_observer"):
        estimator = ContactForceEstimator(plant, station.models.sensor_joint.index(),
                                          EstimatorConfig(kind=kind))
        context = estimator.CreateDefaultContext()
        estimator.GetInputPort("robot_state").FixValue(context, np.concatenate([Q0, np.zeros(7)]))
        estimator.GetInputPort("reaction_forces").FixValue(
            context, [SpatialForce.Zero()] * station.plant.num_joints())
        simulator = Simulator(estimator, context)
        if kind == "momentum_observer":
            with pytest.raises(RuntimeError, match="commanded_torque"):
                simulator.AdvanceTo(0.002)
            continue
        simulator.AdvanceTo(0.002)
        # The sensor reads nothing, so the tool's weight is what the tool puts on its support.
        weight = plant.GetBodyByName("peg").default_mass() * plant.gravity_field().gravity_vector()
        np.testing.assert_allclose(estimator.GetOutputPort("ft_wrench").Eval(context)[:3], weight,
                                   rtol=1e-12)


NOISY = ("random_seed: 7\nestimator: {kind: momentum_observer, noise_std_force: 0.5, "
         "noise_std_torque: 0.01}")


class _LoggedStation:
    """One station diagram with its estimates logged; each run is one Context of it."""

    PORTS = ("ft_wrench", "wrench_estimate", "robot_state")

    def __init__(self):
        from pydrake.systems.framework import DiagramBuilder
        from pydrake.systems.primitives import LogVectorOutput

        self.station = make_station(load_station_config(NOISY))
        builder = DiagramBuilder()
        self.inner = builder.AddSystem(self.station.diagram)
        self.loggers = [LogVectorOutput(self.inner.GetOutputPort(name), builder, 1e-3)
                        for name in self.PORTS]
        self.diagram = builder.Build()
        self.estimator = self.station.diagram.GetSubsystemByName("estimator")

    def start(self, q_init, noise_seed=None, context=None):
        """A Simulator on a new Context (or on ``context``, reset to its defaults)."""
        from pydrake.systems.analysis import Simulator

        if context is None:
            context = self.diagram.CreateDefaultContext()
        else:
            self.diagram.SetDefaultContext(context)
            context.SetTime(0.0)
            for logger in self.loggers:
                logger.FindMutableLog(context).Clear()
        inner = self.inner.GetMyMutableContextFromRoot(context)
        self.station.set_initial_state(inner, q_init)
        self.inner.GetInputPort("desired_state").FixValue(
            inner, np.concatenate([Q0 + 0.05, np.zeros(7)]))
        if noise_seed is not None:
            self.estimator.set_noise_seed(self.estimator.GetMyMutableContextFromRoot(context),
                                          noise_seed)
        simulator = Simulator(self.diagram, context)
        simulator.Initialize()
        return simulator

    def logs(self, simulator):
        context = simulator.get_context()
        return [logger.FindLog(context).data().copy() for logger in self.loggers]


def test_two_contexts_advanced_interleaved_match_each_run_alone():
    # All the estimator's state (the noise stream too) lives in the Context: two runs of one
    # diagram do not leak into each other, in whatever order they are advanced.
    logged = _LoggedStation()
    setups = [dict(q_init=Q0), dict(q_init=Q0 - 0.02, noise_seed=11)]
    alone = []
    for setup in setups:
        simulator = logged.start(**setup)
        simulator.AdvanceTo(0.2)
        alone.append(logged.logs(simulator))
    simulators = [logged.start(**setup) for setup in setups]
    for t in np.arange(0.01, 0.2 + 1e-9, 0.01):
        for simulator in simulators:
            simulator.AdvanceTo(t)
    for simulator, expected in zip(simulators, alone, strict=True):
        for log, log_alone in zip(logged.logs(simulator), expected, strict=True):
            np.testing.assert_array_equal(log, log_alone)
    # The two streams differ (the test would not see a shared one otherwise), and are noisy.
    assert not np.array_equal(alone[0][0], alone[1][0])
    assert np.abs(np.diff(alone[0][0][:3, 50:], axis=1)).max() > 0.01


def test_resetting_a_context_reproduces_its_run_bitwise():
    logged = _LoggedStation()
    simulator = logged.start(Q0)
    simulator.AdvanceTo(0.2)
    first = logged.logs(simulator)
    simulator = logged.start(Q0, context=simulator.get_mutable_context())
    simulator.AdvanceTo(0.2)
    for log, log_first in zip(logged.logs(simulator), first, strict=True):
        np.testing.assert_array_equal(log, log_first)
    # A second seed set on one Context moves that Context's noise only.
    simulator = logged.start(Q0, noise_seed=8)
    simulator.AdvanceTo(0.2)
    assert not np.array_equal(logged.logs(simulator)[0], first[0])
