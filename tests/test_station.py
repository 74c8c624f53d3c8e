"""The station: StationConfig loading, the exported ports, kinematic outputs, Meshcat recording."""

import base64
import re

import numpy as np
import pytest
from pydrake.common.yaml import yaml_dump_typed
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import ExternallyAppliedSpatialForce
from pydrake.systems.analysis import Simulator

from mpic_drake.robot import panda_params as pp
from mpic_drake.robot.ik import solve_tcp_ik
from mpic_drake.robot.panda_params import Q0_ABOVE_BOARD
from mpic_drake.station.build import make_station
from mpic_drake.station.config import EstimatorConfig, StationConfig, load_station_config

STATION_YAML = """
plant_config:
  time_step: 0.001
  discrete_contact_approximation: sap
tool: rj45
board_pose:
  translation: [0.55, 0.05, 0.0]
  rpy_deg: [0.0, 0.0, 10.0]
controller:
  mode: position
estimator:
  kind: momentum_observer
  cutoff_hz: 40.0
random_seed: 3
"""

VECTOR_OUTPUTS = {"robot_state": 14, "wrench_estimate": 6, "ft_wrench": 6, "tcp_pose": 7,
                  "elbow_position": 3, "commanded_torque": 7, "insertion_depth": 1}


def test_builds_from_yaml_and_simulates_one_second(run_station):
    station = make_station(STATION_YAML)
    assert station.diagram.get_name() == "station"
    assert station.config.tool == "rj45" and station.config.estimator.kind == (
        "momentum_observer")
    for name, size in VECTOR_OUTPUTS.items():
        assert station.diagram.GetOutputPort(name).size() == size, name
    for name in ("contact_results", "query_object"):
        assert station.diagram.HasOutputPort(name)
    assert station.diagram.GetInputPort("desired_state").size() == 14
    assert station.diagram.HasInputPort("applied_spatial_force")
    names = {s.get_name() for s in station.diagram.GetSystems()}
    assert {"plant", "scene_graph", "pd_controller", "estimator", "snap_fit_rj45",
            "station_sensors", "applied_force_combiner"} <= names
    # Board pose from the StationConfig, feature frames follow it.
    X_WB = RigidTransform(station.X_WB)
    np.testing.assert_allclose(X_WB.translation(), [0.55, 0.05, 0.0])
    np.testing.assert_allclose(station.feature_pose("rj45").translation(),
                               X_WB @ np.array([0.0, 0.09, 0.04]), atol=1e-12)
    # applied_spatial_force is left unconnected: the station still simulates.
    context, logs = run_station(station, Q0_ABOVE_BOARD, 1.0, log_ports=["robot_state"])
    t, x = logs["robot_state"]
    assert t[-1] == pytest.approx(1.0, abs=1e-3)
    assert np.abs(x[:7, -1] - Q0_ABOVE_BOARD).max() < 1e-3


def test_tcp_pose_and_elbow_outputs_match_the_kinematics(peg_station):
    station = peg_station
    kin = station.kinematics()
    context = station.diagram.CreateDefaultContext()
    q = np.array(Q0_ABOVE_BOARD) + 0.1
    station.set_initial_state(context, q)
    tcp = station.diagram.GetOutputPort("tcp_pose").Eval(context)
    chain = kin.evaluate(q)
    np.testing.assert_allclose(tcp[:3], chain.p_tcp[0], atol=1e-9)
    R = RotationMatrix(np.array(chain.R_tcp[0]))
    quat = R.ToQuaternion().wxyz()
    assert abs(abs(quat @ tcp[3:]) - 1.0) < 1e-9
    np.testing.assert_allclose(station.diagram.GetOutputPort("elbow_position").Eval(context),
                               chain.p_elbow[0], atol=1e-9)
    np.testing.assert_allclose(station.X_FT[:3, 3], [0, 0, 0.09 + 0.0157 + 0.068], atol=1e-12)


def test_insertion_depth_inside_and_outside_the_hole(peg_station):
    station = peg_station
    kin = station.kinematics()
    context = station.diagram.CreateDefaultContext()
    port = station.diagram.GetOutputPort("insertion_depth")
    p_E = station.feature_pose("hole").translation()
    for offset, expected in (([0, 0, -0.012], 0.012), ([0, 0, 0.01], 0.0),
                             ([0.03, 0, -0.001], 0.0)):
        station.set_initial_state(context, solve_tcp_ik(kin, p_E + offset))
        assert port.Eval(context)[0] == pytest.approx(expected, abs=1e-6)
    with pytest.raises(ValueError, match="feature"):
        station.feature_pose("usb")
    assert station.feature == "hole"


def test_teaching_mode_holds_still_and_follows_a_hand_on_the_handle(run_station):
    station = make_station(load_station_config("controller: {mode: teaching}"))
    q0 = np.array(Q0_ABOVE_BOARD)
    context, logs = run_station(station, q0, 1.0, log_ports=["tcp_pose"])
    p = logs["tcp_pose"][1][:3]
    assert np.abs(p - p[:, :1]).max() <= 1e-3  # gravity compensated, no drift
    push = ExternallyAppliedSpatialForce()
    push.body_index = station.plant.GetBodyByName("handle").index()
    push.p_BoBq_B = np.array([0.0, 0.0, 0.045])
    push.F_Bq_W = SpatialForce(np.zeros(3), [0.0, 10.0, 0.0])  # a hand pushing along +y
    station = make_station(load_station_config("controller: {mode: teaching}"))
    _, logs = run_station(station, q0, 0.5, log_ports=["tcp_pose"], applied=[push])
    p = logs["tcp_pose"][1][:3]
    assert p[1, -1] - p[1, 0] > 0.01


def test_meshcat_recording_exports_an_html_with_the_animation(tmp_path):
    from pydrake.geometry import Meshcat, MeshcatParams

    from mpic_drake.station.visualization import export_html, start_recording

    meshcat = Meshcat(MeshcatParams(host="localhost", port=0))
    station = make_station(meshcat=meshcat)
    context = station.diagram.CreateDefaultContext()
    station.set_initial_state(context)
    station.diagram.GetInputPort("desired_state").FixValue(
        context, np.concatenate([np.array(Q0_ABOVE_BOARD) + 0.2, np.zeros(7)]))
    start_recording(meshcat)
    simulator = Simulator(station.diagram, context)
    simulator.AdvanceTo(0.3)
    path = export_html(meshcat, tmp_path / "rec" / "station.html")
    text = path.read_text()
    assert text.startswith("<!DOCTYPE html>") or "<html" in text[:500]
    blobs = [base64.b64decode(b) for b in
             re.findall(r"data:application/octet-binary;base64,([A-Za-z0-9+/=]+)", text)]
    animations = [b for b in blobs if b"set_animation" in b]
    assert len(animations) == 1
    assert b"panda_link7" in animations[0]  # the arm's links are animated tracks


def test_station_config_defaults_and_file_loading(tmp_path):
    default = load_station_config()
    assert default.tool == "peg" and default.plant_config.time_step == 1e-3
    assert default.plant_config.discrete_contact_approximation == "sap"
    np.testing.assert_allclose(default.controller.kp, pp.KP)
    # Empty text or only a comment: every field at its default.
    for text in ("", "# nothing here\n"):
        assert yaml_dump_typed(load_station_config(text)) == yaml_dump_typed(StationConfig())
    # A file sets what it names; the rest, nested fields too, keeps the defaults.
    path = tmp_path / "station.yaml"
    path.write_text("tool: audio\nvisualize: false\ncontroller: {mode: teaching}\n")
    for source in (path, str(path)):
        config = load_station_config(source)
        assert config.tool == "audio" and config.controller.mode == "teaching"
        np.testing.assert_allclose(config.controller.kp, pp.KP)
        assert config.estimator.cutoff_hz == EstimatorConfig().cutoff_hz


@pytest.mark.parametrize("text, field", [
    ("tol: peg", "unknown field 'tol'"),
    ("controller: {mdoe: teaching}", "unknown field 'controller.mdoe'"),
    ("plant_config: {time_stepp: 0.001}", "unknown field 'plant_config.time_stepp'"),
    ("plant_config: {time_step: fast}", "plant_config.time_step"),
    ("controller: [1, 2]", "'controller' must be a mapping"),
    ("controller: {kp: 3}", "controller.kp"),
    ("q0: [true, 0, 0, -1, 0, 1, 0]", "q0"),
    ("random_seed: abc", "random_seed"),
    ("visualize: 3", "visualize"),
    ("estimator: {cutoff_hz: fast}", "estimator.cutoff_hz"),
    ("tool: usb", "tool"),
    ("controller: {mode: torque}", "controller.mode"),
    ("estimator: {kind: magic}", "estimator.kind"),
    ("q0: [0, 0, 0]", "q0"),
    ("q0: [0, 0, 0, 0, 0, 0, 0]", "q0"),  # joint 4 must be < -0.0698
    ("board_pose: {translation: [1, 2]}", "board_pose.translation"),
])
def test_bad_station_config_fails_naming_the_field(text, field):
    with pytest.raises(ValueError, match=re.escape(field)):
        load_station_config(text)


@pytest.mark.parametrize("text, message", [
    ("estimator:\n  kind: ft_sensor\n  cuttof_hz: 30.0\n",
     "unknown field 'estimator.cuttof_hz' (valid fields of 'estimator': "),
    ("estimator:\n  cutoff_hz: [30.0]\n", "field 'estimator.cutoff_hz' = [30.0] is not of type "
     "float"),
])
def test_a_bad_file_fails_naming_the_file_and_the_field(tmp_path, text, message):
    path = tmp_path / "station.yaml"
    path.write_text(text)
    with pytest.raises(ValueError) as error:
        load_station_config(path)
    assert str(error.value).startswith(f"{path}: StationConfig: {message}")


def test_unknown_tool_lists_the_valid_names():
    with pytest.raises(ValueError, match=r"audio.*peg.*rj45"):
        load_station_config("tool: hdmi")
    with pytest.raises(ValueError, match="not found"):
        load_station_config("missing_file.yaml")


def test_station_demo_presses_on_the_board_and_writes_its_recording(tmp_path):
    from mpic_drake.cli.demo import main

    path = tmp_path / "station.html"
    assert main(["station", "--duration", "1.5", "--html", str(path)]) == 0
    assert path.stat().st_size > 100_000
    from mpic_drake.cli.station_demo import run_station_demo

    figures = run_station_demo(duration=1.5)
    assert figures["wrench_estimate"][2] < -0.5  # pressing down reads f_z < 0
    assert figures["tcp_position"][2] == pytest.approx(figures["board_surface_z"], abs=5e-4)


# -- the true contact wrench ------------------------------------------------------------------


def test_true_contact_wrench_is_the_static_press_and_peaks_over_the_estimate_at_impact(
        peg_station, run_station):
    # The peg comes down 4 mm above the board beside the hole onto it, the PD's target 3 mm
    # under the surface: an impact, then a static press.
    kin = peg_station.kinematics()
    beside = peg_station.feature_pose("hole").translation() + [0.03, 0.0, 0.0]
    q_start = solve_tcp_ik(kin, beside + [0.0, 0.0, 0.004])
    q_press = solve_tcp_ik(kin, beside + [0.0, 0.0, -0.003], q_seed=q_start)
    _, logs = run_station(peg_station, q_press, 0.5, q_init=q_start,
                          log_ports=("true_contact_wrench", "wrench_estimate"))
    true, estimate = logs["true_contact_wrench"][1], logs["wrench_estimate"][1]
    # Pressing down reads f_z < 0 in both; settled, the filtered estimate is the truth.
    assert true[2, -1] < -2.0
    np.testing.assert_allclose(estimate[:, -1], true[:, -1], atol=0.05)
    # The impact's peak lasts a few plant steps: the 50 Hz filter smooths it away.
    assert np.min(true[2]) < np.min(estimate[2]) - 1.0
    assert np.min(true[2]) < 2.0 * true[2, -1]


def test_true_contact_wrench_holds_the_sockets_force_at_the_tcp():
    # The snap-fit socket's force is an applied force on the plug, not a contact: it counts,
    # the plug's reaction on the socket, shifted to the TCP.
    from pydrake.multibody.plant import ContactResults

    station = make_station(StationConfig(tool="rj45"))
    truth = station.diagram.GetSubsystemByName("true_contact_wrench")
    plant = station.plant
    plant_context = plant.CreateDefaultContext()
    body = station.models.tool_body
    X_BT = station.models.tcp_frame.GetFixedPoseInBodyFrame()
    out_of_socket = ExternallyAppliedSpatialForce()
    out_of_socket.body_index = body.index()
    out_of_socket.p_BoBq_B = X_BT.translation() + [0.01, 0.0, 0.0]  # 1 cm off the TCP
    out_of_socket.F_Bq_W = SpatialForce(np.zeros(3), [0.0, 0.0, 12.0])  # pushes the plug up
    context = truth.CreateDefaultContext()
    truth.GetInputPort("contact_results").FixValue(context, ContactResults())
    poses = plant.get_body_poses_output_port().Eval(plant_context)
    truth.GetInputPort("body_poses").FixValue(context, poses)
    truth.GetInputPort("socket_forces").FixValue(context, [out_of_socket])
    w = truth.GetOutputPort("true_contact_wrench").Eval(context)
    r = (poses[int(body.index())] @ out_of_socket.p_BoBq_B
         - (poses[int(body.index())] @ X_BT).translation())
    np.testing.assert_allclose(w[:3], [0.0, 0.0, -12.0], atol=1e-12)
    np.testing.assert_allclose(w[3:], np.cross(r, [0.0, 0.0, -12.0]), atol=1e-12)
    assert np.linalg.norm(w[3:]) > 0.05
