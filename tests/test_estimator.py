"""ContactForceEstimator: F/T sensor and momentum observer, docs/architecture.md §3 sign
convention."""

import numpy as np
import pytest
from conftest import run_station
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import ExternallyAppliedSpatialForce

from mpic_drake.robot.ik import solve_tcp_ik
from mpic_drake.robot.panda_params import Q0_ABOVE_BOARD
from mpic_drake.station.build import make_station
from mpic_drake.station.config import load_station_config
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
def test_recovers_a_known_wrench_on_the_tool(kind, tolerance):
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
def test_pressing_down_on_the_board_reads_negative_fz(kind):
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


def test_observer_reads_nothing_during_free_motion():
    station = _station("momentum_observer")
    step = np.array([0.3, -0.1, 0.2, 0.1, 0.2, -0.2, 0.3])
    _, logs = run_station(station, Q0 + step, 1.0, q_init=Q0,
                          log_ports=["wrench_estimate", "robot_state"])
    _, w = logs["wrench_estimate"]
    _, x = logs["robot_state"]
    assert np.abs(x[7:]).max() > 0.3  # it did move fast
    assert np.abs(w[:3]).max() < 0.5 and np.abs(w[3:]).max() < 0.05


def test_ft_noise_is_seeded_and_filtered_and_bias_is_calibrated_out():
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
                              kind="magic")



def test_ft_sensor_alone_needs_no_commanded_torque():
    # Only the observer uses the commanded torque: the F/T estimator updates with that input
    # unconnected (so in the station it leaves the PD's output unevaluated), the observer not.
    from pydrake.systems.analysis import Simulator

    station = make_station()
    plant = station.controller_plant
    for kind in ("ft_sensor", "momentum_observer"):
        estimator = ContactForceEstimator(plant, station.models.sensor_joint.index(), kind=kind)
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
