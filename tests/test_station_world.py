"""The simulated world's deviations from nominal (StationConfig.world, WorldConfig) in the built
station: the scaled contact properties in its scene graph, the scaled latch profile of its
socket, and what they change in the physics (a static press, a slide, a push through the latch).
Budget: ~15 s on 2 cores.
"""

import numpy as np
import pytest
from pydrake.geometry import SceneGraph
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import (
    AddMultibodyPlant,
    CalcContactFrictionFromSurfaceProperties,
    MultibodyPlant,
    MultibodyPlantConfig,
)
from pydrake.multibody.tree import FixedOffsetFrame, PrismaticJoint, SpatialInertia
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from mpic_drake.robot.ik import solve_tcp_ik
from mpic_drake.station.board import FEATURES
from mpic_drake.station.build import make_station
from mpic_drake.station.config import StationConfig, WorldConfig, load_station_config
from mpic_drake.station.resources import package_url, register_package
from mpic_drake.station.snap_fit import LatchState, SnapFitProfile, SnapFitSocket

MATERIAL = "material"
MODEL_FILES = ("task_board/task_board.sdf", "task_board/table.sdf", "tools/peg.sdf",
               "tools/tool_stack.sdf")


def _properties(scene_graph: SceneGraph) -> dict:
    """{geometry name: {property name: value}} of every geometry with a point-contact
    stiffness (the models' own contact geometry), the friction as (static, dynamic)."""
    inspector = scene_graph.model_inspector()
    out = {}
    for geometry in inspector.GetAllGeometryIds():
        props = inspector.GetProximityProperties(geometry)
        if props is None or not props.HasProperty(MATERIAL, "point_contact_stiffness"):
            continue
        values = {name: props.GetProperty(MATERIAL, name) for name in (
            "point_contact_stiffness", "relaxation_time", "hunt_crossley_dissipation")}
        mu = props.GetProperty(MATERIAL, "coulomb_friction")
        values["mu"] = (mu.static_friction(), mu.dynamic_friction())
        out[inspector.GetName(geometry)] = values
    return out


def _coulomb(scene_graph: SceneGraph, name: str):
    inspector = scene_graph.model_inspector()
    for geometry in inspector.GetAllGeometryIds():
        props = inspector.GetProximityProperties(geometry)
        if inspector.GetName(geometry) == name and props is not None:
            return props.GetProperty(MATERIAL, "coulomb_friction")
    raise KeyError(name)


@pytest.fixture(scope="module")
def model_properties() -> dict:
    """The contact properties as the shipped model files give them (parsed on their own)."""
    plant = MultibodyPlant(1e-3)
    scene_graph = SceneGraph()
    plant.RegisterAsSourceForSceneGraph(scene_graph)
    parser = Parser(plant)
    register_package(parser.package_map())
    for file in MODEL_FILES:
        parser.AddModels(url=package_url(file))
    return _properties(scene_graph)


def test_scales_of_one_keep_the_models_contact_properties(model_properties):
    station = make_station()
    assert station.config.world == WorldConfig()
    built = _properties(station.scene_graph)
    assert built == model_properties  # exactly, every geometry of the board, table and tools
    assert {name.split("::")[0] for name in built} == {"task_board", "table", "peg",
                                                       "tool_stack"}


@pytest.mark.parametrize("source", ["text", "file"])
def test_friction_and_stiffness_scales_reach_the_built_scene_graph(model_properties, tmp_path,
                                                                   source):
    text = "world: {friction_scale: 2.0, stiffness_scale: 3.0}\n"
    if source == "file":
        (tmp_path / "station.yaml").write_text(text)
        text = str(tmp_path / "station.yaml")
    station = make_station(text)
    assert station.config.world == WorldConfig(friction_scale=2.0, stiffness_scale=3.0)
    built = _properties(station.scene_graph)
    assert built.keys() == model_properties.keys()
    for name, values in built.items():
        nominal = model_properties[name]
        owner = name.split("::")[0]
        mu_scale = 2.0 if owner in ("peg", "task_board", "table") else 1.0
        k_scale = 3.0 if owner in ("peg", "task_board") else 1.0
        assert values["mu"] == pytest.approx(tuple(mu_scale * m for m in nominal["mu"]),
                                             rel=1e-15), name
        assert values["point_contact_stiffness"] == pytest.approx(
            k_scale * nominal["point_contact_stiffness"], rel=1e-15), name
        # The dissipation stays nominal.
        assert values["relaxation_time"] == nominal["relaxation_time"], name
        assert values["hunt_crossley_dissipation"] == nominal["hunt_crossley_dissipation"], name

    # Drake's combined values of the pairs scale by the same factors: the friction
    # (CalcContactFrictionFromSurfaceProperties) and the stiffness in series.
    nominal_station = make_station()
    for tool, other in (("peg::peg_tip_core", "task_board::base"),
                        ("peg::peg_shank", "table::table_top")):
        combined = CalcContactFrictionFromSurfaceProperties(
            _coulomb(station.scene_graph, tool), _coulomb(station.scene_graph, other))
        nominal = CalcContactFrictionFromSurfaceProperties(
            _coulomb(nominal_station.scene_graph, tool),
            _coulomb(nominal_station.scene_graph, other))
        assert combined.dynamic_friction() == pytest.approx(2.0 * nominal.dynamic_friction())
        assert combined.static_friction() == pytest.approx(2.0 * nominal.static_friction())

    def series(a, b, props):
        ka, kb = (props[n]["point_contact_stiffness"] for n in (a, b))
        return ka * kb / (ka + kb)

    pair = ("peg::peg_tip_core", "task_board::base")
    assert series(*pair, built) == pytest.approx(3.0 * series(*pair, model_properties))


# -- the latch --------------------------------------------------------------------------------


@pytest.mark.parametrize("feature", ["rj45", "audio"])
@pytest.mark.parametrize("k", [0.5, 1.5, 2.0])
def test_scaled_profile_multiplies_the_force_curve_only(feature, k):
    nominal = FEATURES[feature].profile
    scaled = nominal.scaled(k)
    np.testing.assert_allclose(scaled.force, k * np.asarray(nominal.force), rtol=1e-15)
    assert scaled.peak_force == pytest.approx(k * nominal.peak_force)
    d = np.linspace(1e-4, nominal.d_full, 50)
    np.testing.assert_allclose(scaled.static_force(d), k * nominal.static_force(d), rtol=1e-12)
    # Depths, hard stop, damping, retention and seating friction stay nominal.
    for name in ("depth", "d_full", "k_stop", "c_v", "retention_force", "k_retention", "slip",
                 "k_friction", "latch_depth", "rearm_depth", "unlatch_depth", "friction",
                 "pull_out_force"):
        assert getattr(scaled, name) == getattr(nominal, name), name
    np.testing.assert_array_equal(scaled.retention(d), nominal.retention(d))
    past = nominal.d_full + 3e-4  # the hard stop, latched
    latched = LatchState.LATCHED
    assert (scaled.axial_force(past, 0.0, latched, past)
            == nominal.axial_force(past, 0.0, latched, past))


def test_scaled_profile_keeps_an_explicit_seat_friction_and_rejects_bad_scales():
    profile = SnapFitProfile(depth=(0.0, 0.005, 0.006), force=(1.0, 10.0, 2.0), d_full=0.006,
                             seat_friction=4.0)
    assert profile.scaled(3.0).friction == 4.0
    assert FEATURES["rj45"].profile.scaled(1.0) is FEATURES["rj45"].profile
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="peak_scale"):
            profile.scaled(bad)


def test_the_built_socket_has_the_scaled_latch_and_the_board_keeps_the_nominal():
    station = make_station(load_station_config("tool: rj45\nworld: {latch_peak_scale: 1.5}\n"))
    profile = station.diagram.GetSubsystemByName("snap_fit_rj45").profile
    nominal = FEATURES["rj45"].profile
    assert profile.peak_force == pytest.approx(1.5 * nominal.peak_force)
    assert profile.latch_depth == nominal.latch_depth
    assert profile.pull_out_force == nominal.pull_out_force
    assert nominal.peak_force == 22.0  # the board's (controller's) FEATURES are untouched
    default = make_station(StationConfig(tool="rj45"))
    assert default.diagram.GetSubsystemByName("snap_fit_rj45").profile is nominal


def _push_latches(profile: SnapFitProfile, push: float) -> bool:
    """Whether a 0.5 kg plug (no gravity, no geometry) on a prismatic joint along the socket's
    axis, pushed in by a force ramped to ``push`` (N) over 0.5 s and held for 0.3 s, latches."""
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(time_step=1e-3), builder)
    plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, 0.0])
    plug = plant.AddRigidBody("plug", SpatialInertia.SolidSphereWithMass(0.5, 0.01))
    down = RotationMatrix.MakeXRotation(np.pi)  # the plug's z points into the socket
    start = plant.AddFrame(FixedOffsetFrame(
        "start", plant.world_frame(), RigidTransform(down, [0.0, 0.0, 0.001])))
    plant.AddJointActuator("push", plant.AddJoint(PrismaticJoint(
        "slide", start, plug.body_frame(), [0.0, 0.0, 1.0])))
    plant.Finalize()
    socket = builder.AddSystem(SnapFitSocket(plug, RigidTransform(), RigidTransform(),
                                             (0.012, 0.012), profile))
    builder.Connect(plant.get_body_poses_output_port(), socket.GetInputPort("body_poses"))
    builder.Connect(plant.get_body_spatial_velocities_output_port(),
                    socket.GetInputPort("body_spatial_velocities"))
    builder.Connect(socket.GetOutputPort("spatial_forces"),
                    plant.get_applied_spatial_force_input_port())
    force = builder.AddSystem(TrajectorySource(PiecewisePolynomial.FirstOrderHold(
        [0.0, 0.5, 0.8], [[0.0, push, push]])))
    builder.Connect(force.get_output_port(), plant.get_actuation_input_port())
    latched = LogVectorOutput(socket.GetOutputPort("snap_latched"), builder, 1e-3)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    Simulator(diagram, context).AdvanceTo(0.8)
    return bool(latched.FindLog(context).data().max() > 0.5)


def test_a_stronger_latch_needs_a_higher_push():
    nominal = FEATURES["rj45"].profile
    stronger = make_station(StationConfig(tool="rj45", world=WorldConfig(
        latch_peak_scale=2.0))).diagram.GetSubsystemByName("snap_fit_rj45").profile
    push = 1.25 * nominal.peak_force
    assert _push_latches(nominal, push)
    assert not _push_latches(stronger, push)
    assert _push_latches(stronger, 2.0 * push)


# -- the contact: a static press and a slide ---------------------------------------------------


def _press(world: WorldConfig, slide: float = 0.0, t_end: float = 0.4, sample=()):
    """The peg 0.5 mm above the board top beside the hole, the PD's target 3 mm under it (a
    ~4 N press); with ``slide`` the target moves that far along x from 0.3 s to 0.9 s.

    Returns:
        (n, 4): (f_n, f_t, depth, slip speed) of the peg's contact with the board at the times
        ``sample`` (the end of the run if empty), zeros where the peg has lifted off.
    """
    station = make_station(StationConfig(world=world))
    kin = station.kinematics()
    beside = station.feature_pose("hole").translation() + [0.03, 0.0, 0.0]
    q_start = solve_tcp_ik(kin, beside + [0.0, 0.0, 0.0005])
    q_press = solve_tcp_ik(kin, beside + [0.0, 0.0, -0.003], q_seed=q_start)
    # The slide: a smoothstep in x from 0.3 s to 0.9 s (no jolt to make the peg hop).
    times = np.concatenate([[0.0], np.linspace(0.3, 0.9, 13), [1.0]])
    x = np.clip((times - 0.3) / 0.6, 0.0, 1.0)
    x = slide * x**3 * (10.0 - 15.0 * x + 6.0 * x * x)
    qs = [q_press]
    for x_t in x[1:]:
        qs.append(solve_tcp_ik(kin, beside + [x_t, 0.0, -0.003], q_seed=qs[-1]))
    builder = DiagramBuilder()
    st = builder.AddSystem(station.diagram)
    target = builder.AddSystem(TrajectorySource(PiecewisePolynomial.CubicShapePreserving(
        times, np.array(qs).T, zero_end_point_derivatives=True), output_derivative_order=1))
    builder.Connect(target.get_output_port(), st.GetInputPort("desired_state"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    station_context = st.GetMyMutableContextFromRoot(simulator.get_mutable_context())
    station.set_initial_state(station_context, q_start)
    plant_context = station.plant_context(station_context)
    inspector = station.scene_graph.model_inspector()
    out = []
    for t in (sample or (t_end,)):
        simulator.AdvanceTo(t)
        results = station.plant.get_contact_results_output_port().Eval(plant_context)
        pairs = [results.point_pair_contact_info(i)
                 for i in range(results.num_point_pair_contacts())]
        names = [{inspector.GetName(p.point_pair().id_A), inspector.GetName(p.point_pair().id_B)}
                 for p in pairs]
        assert len(pairs) <= 1 and all("peg::peg_tip_core" in n for n in names), names
        if not pairs:  # lifted off
            out.append((0.0, 0.0, 0.0, 0.0))
            continue
        info = pairs[0]
        n, f = info.point_pair().nhat_BA_W, info.contact_force()
        fn = abs(f @ n)
        out.append((fn, np.linalg.norm(f - (f @ n) * n), info.point_pair().depth,
                    info.slip_speed()))
    return np.array(out)


def test_a_stiffer_contact_penetrates_less_under_the_same_press(model_properties):
    k = model_properties["peg::peg_tip_core"]["point_contact_stiffness"]
    k_board = model_properties["task_board::side_xpos"]["point_contact_stiffness"]
    k_nominal = k * k_board / (k + k_board)  # in series
    (fn_1, _, depth_1, _), = _press(WorldConfig())
    (fn_2, _, depth_2, _), = _press(WorldConfig(stiffness_scale=2.0))
    # The same press (the PD's Cartesian stiffness is far softer than the contact) ...
    assert fn_1 > 3.0 and fn_2 == pytest.approx(fn_1, rel=0.05)
    # ... the combined stiffness at rest, f_n / depth, doubles: the penetration halves.
    assert fn_1 / depth_1 == pytest.approx(k_nominal, rel=0.05)
    assert fn_2 / depth_2 == pytest.approx(2.0 * k_nominal, rel=0.05)
    assert (fn_2 / depth_2) / (fn_1 / depth_1) == pytest.approx(2.0, rel=0.04)
    assert depth_2 < 0.55 * depth_1


def test_a_higher_friction_scale_drags_harder_while_sliding(model_properties):
    mu = model_properties["peg::peg_tip_core"]["mu"][1]
    assert mu == model_properties["task_board::side_xpos"]["mu"][1]  # combined: mu itself
    times = tuple(np.arange(0.36, 0.85, 0.02))
    for scale in (1.0, 2.0):
        fn, ft, _, slip = _press(WorldConfig(friction_scale=scale), slide=0.01,
                                 sample=times).T
        # Sliding in contact (the stronger friction's stick-slip makes the peg hop at times).
        sliding = slip > 0.005
        assert sliding.sum() >= 12 and np.all(fn[sliding] > 2.0)
        # Sliding, the tangential force is the combined Coulomb friction times the normal.
        np.testing.assert_allclose(ft[sliding] / fn[sliding], scale * mu, rtol=0.01)
