"""The bundled models: the Panda against its cited facts, the tool stack, the task board."""

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest
from pydrake.geometry import SceneGraph
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import RevoluteJoint

from mpic_drake.robot import panda_params as pp
from mpic_drake.station.board import BOARD_SIZE, FEATURES
from mpic_drake.station.build import make_controller_plant
from mpic_drake.station.config import TOOLS
from mpic_drake.station.resources import models_dir, package_url, register_package


def _load_generator(relative: str):
    path = models_dir() / relative
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(path.parent.parent))
    try:
        spec.loader.exec_module(module)
    finally:
        sys.path.pop(0)
    return module


@pytest.fixture(scope="module")
def panda():
    plant = MultibodyPlant(1e-3)
    scene_graph = SceneGraph()
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    parser = Parser(plant)
    register_package(parser.package_map())
    (instance,) = parser.AddModels(url=package_url("panda/panda.urdf"))
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("panda_link0"))
    plant.Finalize()
    return plant, instance


def test_generated_files_are_up_to_date():
    urdf = _load_generator("panda/generate_panda_urdf.py")
    assert (models_dir() / "panda" / "panda.urdf").read_text() == urdf.generate()
    tools = _load_generator("tools/generate_tools.py")
    for name, make in tools.FILES.items():
        assert (models_dir() / "tools" / name).read_text() == make(), name
    board = _load_generator("task_board/generate_task_board.py")
    assert (models_dir() / "task_board" / "task_board.sdf").read_text() == board.task_board()


def test_link_masses_and_inertias_match_gaz2019(panda):
    plant, instance = panda
    for i in range(1, 8):
        body = plant.GetBodyByName(f"panda_link{i}", instance)
        assert body.default_mass() == pytest.approx(pp.LINK_MASS[i - 1], rel=1e-9)
        np.testing.assert_allclose(body.default_com(), pp.LINK_COM[i - 1], atol=1e-12)
        ixx, iyy, izz, ixy, ixz, iyz = pp.LINK_INERTIA[i - 1]
        expected = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
        inertia_com = body.default_spatial_inertia().Shift(body.default_com())
        np.testing.assert_allclose(inertia_com.CalcRotationalInertia().CopyToFullMatrix3(),
                                   expected, atol=1e-10)
    total = sum(plant.GetBodyByName(f"panda_link{i}").default_mass() for i in range(1, 8))
    assert total == pytest.approx(pp.LINK_MASS.sum())


def test_seven_actuated_joints_with_documented_limits(panda):
    plant, instance = panda
    assert plant.num_positions() == 7 and plant.num_actuators() == 7
    for i in range(7):
        joint = plant.GetJointByName(f"panda_joint{i + 1}", instance)
        assert isinstance(joint, RevoluteJoint)
        np.testing.assert_allclose(joint.revolute_axis(), [0, 0, 1])
        assert joint.position_lower_limits()[0] == pytest.approx(pp.Q_MIN[i])
        assert joint.position_upper_limits()[0] == pytest.approx(pp.Q_MAX[i])
        assert joint.velocity_upper_limits()[0] == pytest.approx(pp.V_MAX[i])
        assert joint.velocity_lower_limits()[0] == pytest.approx(-pp.V_MAX[i])
        assert 0.0 < joint.default_damping() <= 1.0
        actuator = plant.get_joint_actuator(plant.GetJointActuatorIndices(instance)[i])
        assert actuator.joint().name() == joint.name()
        assert actuator.effort_limit() == pytest.approx(pp.TAU_MAX[i])
    assert plant.HasFrameNamed("panda_link8")
    X_78 = plant.CalcRelativeTransform(plant.CreateDefaultContext(),
                                       plant.GetFrameByName("panda_link7"),
                                       plant.GetFrameByName("panda_link8"))
    np.testing.assert_allclose(X_78.translation(), [0, 0, pp.FLANGE_D], atol=1e-15)


def test_arm_has_primitive_collision_geometry_and_cites_its_sources(panda):
    plant, _ = panda
    for i in range(8):
        assert len(plant.GetCollisionGeometriesForBody(plant.GetBodyByName(f"panda_link{i}")))
    text = (models_dir() / "panda" / "panda.urdf").read_text()
    assert "<mesh" not in text and text.count("<transmission") == 7
    assert "drake:collision_filter_group" in text
    for source in ("Gaz", "Denavit-Hartenberg", "Limits for Panda"):
        assert source in text


@pytest.mark.parametrize("q", [pp.Q_HOME, None, np.zeros(7)])
def test_no_contact_at_rest_configurations(peg_station, q):
    station = peg_station
    context = station.diagram.CreateDefaultContext()
    station.set_initial_state(context, q)
    query = station.diagram.GetOutputPort("query_object").Eval(context)
    pairs = query.ComputePointPairPenetration()
    names = [(query.inspector().GetName(p.id_A), query.inspector().GetName(p.id_B))
             for p in pairs]
    assert not names


@pytest.mark.parametrize("tool", sorted(TOOLS))
def test_tool_stack_order_and_tcp(tool):
    plant, models = make_controller_plant(tool)
    context = plant.CreateDefaultContext()
    flange = plant.GetFrameByName("panda_link8")
    z = {name: plant.CalcRelativeTransform(context, flange, plant.GetFrameByName(name))
         .translation() for name in ("handle", "ft_sensor", TOOLS[tool][1], "tcp")}
    # flange -> handle -> F/T sensor -> tool -> its tip, all along the flange z.
    assert 0.0 == z["handle"][2] < z["ft_sensor"][2] < z[TOOLS[tool][1]][2] < z["tcp"][2]
    for p in z.values():
        np.testing.assert_allclose(p[:2], 0.0, atol=1e-12)
    mass = models.tool_body.default_mass()
    assert 0.005 < mass < 0.2
    assert plant.GetBodyByName("ft_sensor").default_mass() == pytest.approx(0.0917)
    assert models.sensor_joint.parent_body().name() == "ft_sensor"
    assert models.sensor_joint.child_body().name() == TOOLS[tool][1]


def test_peg_fits_its_hole_with_clearance():
    tools = _load_generator("tools/generate_tools.py")
    hole = FEATURES["hole"]
    assert tools.PEG_SIDE == pytest.approx(0.012) and hole.opening == (0.0126, 0.0126)
    assert hole.depth >= 0.025 and tools.PEG_LENGTH > hole.depth
    rj45, audio = FEATURES["rj45"], FEATURES["audio"]
    assert 0 < rj45.opening[0] - tools.RJ45_W < 1e-3 and 0 < rj45.opening[1] - tools.RJ45_H < 1e-3
    assert 0 < audio.opening[0] - tools.AUDIO_PIN_D < 1e-3
    assert tools.RJ45_L > rj45.profile.d_full and tools.AUDIO_PIN_L > audio.profile.d_full


def test_board_cavities_are_open_to_their_depth_and_closed_below(peg_station):
    station = peg_station
    context = station.diagram.CreateDefaultContext()
    query = station.diagram.GetOutputPort("query_object").Eval(context)
    inspector = query.inspector()
    board_geometries = set(station.plant.GetCollisionGeometriesForBody(
        station.plant.GetBodyByName("task_board")))

    def board_distance(p):
        results = query.ComputeSignedDistanceToPoint(np.asarray(p, float), threshold=0.05)
        return min(r.distance for r in results if r.id_G in board_geometries)

    for name, feature in FEATURES.items():
        X_WE = station.feature_pose(name)
        # The entrance frame of the SDF agrees with the Python table.
        frame = station.plant.GetFrameByName(f"{name}_entrance")
        np.testing.assert_allclose(
            frame.CalcPoseInWorld(station.plant.GetMyContextFromRoot(context)).GetAsMatrix4(),
            X_WE.GetAsMatrix4(), atol=1e-12)
        half = min(feature.opening) / 2
        for depth in (0.002, feature.depth / 2, feature.depth - 0.0003):
            d = board_distance(X_WE @ np.array([0, 0, -depth]))
            assert d == pytest.approx(min(half, feature.depth - depth), abs=1e-6), (name, depth)
        assert board_distance(X_WE @ np.array([0, 0, -feature.depth - 0.001])) < 0
        # Walls: just outside the opening, below the surface, is inside the board.
        assert board_distance(X_WE @ np.array([feature.opening[0] / 2 + 0.001, 0, -0.001])) < 0
    assert inspector.num_geometries() > 0
    top = station.X_WB[:3, 3] + [0.05, 0.0, BOARD_SIZE[2]]
    assert board_distance(top + [0, 0, 0.01]) == pytest.approx(0.01, abs=1e-9)


def test_models_ship_in_the_package_data():
    root = Path(models_dir())
    for rel in ["package.xml", "panda/panda.urdf", "tools/tool_stack.sdf", "tools/peg.sdf",
                "tools/rj45_plug.sdf", "tools/audio_plug.sdf", "task_board/task_board.sdf",
                "task_board/table.sdf"]:
        assert (root / rel).is_file(), rel
