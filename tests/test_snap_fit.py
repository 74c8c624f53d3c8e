"""SnapFitSocket: the force-depth curve (peak, drop, hard stop), its activation, a pushed plug,
the latch (engages at the snap, holds a released plug, pulls out above its limit, resets)."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RotationMatrix
from pydrake.multibody.math import SpatialVelocity
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig
from pydrake.multibody.tree import (
    BodyIndex,
    FixedOffsetFrame,
    PdControllerGains,
    PrismaticJoint,
    SpatialInertia,
)
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from mpic_drake.station.board import AUDIO_PROFILE, FEATURES, RJ45_PROFILE, entrance_in_board
from mpic_drake.station.resources import package_url, register_package
from mpic_drake.station.snap_fit import LatchState, SnapFitProfile, SnapFitSocket

R_DOWN = RotationMatrix.MakeXRotation(np.pi)  # tool z pointing into the socket
X_WBOARD = RigidTransform([0.6, 0.0, 0.0])


def test_profiles_stay_within_the_vendor_figures():
    assert RJ45_PROFILE.peak_force <= 30.0  # IEC 60512-13-1 vendor figures, docs/architecture.md §6
    assert AUDIO_PROFILE.peak_force <= 20.0
    for profile in (RJ45_PROFILE, AUDIO_PROFILE):
        depth, force = np.array(profile.depth), np.array(profile.force)
        k = int(np.argmax(force))
        assert 0 < k < len(force) - 1
        assert force[k + 1] < 0.5 * force[k]  # the drop when the latch snaps
        np.testing.assert_allclose(profile.static_force(depth[1:]), force[1:])
        # Hard stop: stiff beyond full depth.
        f_full = profile.static_force(profile.d_full)
        assert profile.static_force(profile.d_full + 1e-3) - f_full == pytest.approx(
            profile.k_stop * 1e-3)
        assert profile.static_force(-1e-3) == 0.0
        assert profile.force_at(0.005, -10.0) == 0.0  # never pulls the plug in


def test_bad_profile_is_rejected():
    with pytest.raises(ValueError, match="depth"):
        SnapFitProfile(depth=(0.0, 0.01, 0.005), force=(0, 1, 2), d_full=0.02)
    with pytest.raises(ValueError, match="d_full"):
        SnapFitProfile(depth=(0.0, 0.01), force=(0, 1), d_full=0.005)


class _FakeBody:
    def __init__(self, index):
        self._index = BodyIndex(index)

    def index(self):
        return self._index


def _socket_output(X_WB, V_WB, feature="rj45"):
    f = FEATURES[feature]
    X_BT = RigidTransform([0, 0, 0.049])
    socket = SnapFitSocket(_FakeBody(1), X_BT, X_WBOARD @ entrance_in_board(f), f.opening,
                           f.profile)
    context = socket.CreateDefaultContext()
    socket.GetInputPort("body_poses").FixValue(context, [RigidTransform(), X_WB])
    socket.GetInputPort("body_spatial_velocities").FixValue(
        context, [SpatialVelocity.Zero(), V_WB])
    forces = socket.GetOutputPort("spatial_forces").Eval(context)
    return forces, socket.GetOutputPort("snap_force").Eval(context), X_BT


def _plug_pose(depth, lateral=(0.0, 0.0), tilt=0.0, feature="rj45"):
    X_WE = X_WBOARD @ entrance_in_board(FEATURES[feature])
    R = R_DOWN @ RotationMatrix.MakeYRotation(tilt)
    X_WT = RigidTransform(R, X_WE.translation() + [lateral[0], lateral[1], -depth])
    return X_WT @ RigidTransform([0, 0, 0.049]).inverse()


def test_force_follows_the_profile_at_the_tcp_along_the_socket_axis():
    speed = 0.02
    V = SpatialVelocity(np.zeros(3), [0.0, 0.0, -speed])  # moving into the socket
    for depth in (0.003, 0.011, 0.0125, 0.0165):
        forces, (F, d), X_BT = _socket_output(_plug_pose(depth), V)
        expected = float(RJ45_PROFILE.static_force(depth)) + RJ45_PROFILE.c_v * speed
        assert d == pytest.approx(depth, abs=1e-12)
        assert F == pytest.approx(expected, rel=1e-9)
        assert len(forces) == 1 and int(forces[0].body_index) == 1
        np.testing.assert_allclose(forces[0].p_BoBq_B, X_BT.translation())
        np.testing.assert_allclose(forces[0].F_Bq_W.translational(), [0, 0, expected], atol=1e-9)
        np.testing.assert_allclose(forces[0].F_Bq_W.rotational(), 0.0)


@pytest.mark.parametrize("pose", [
    dict(depth=-0.002),                       # above the entrance
    dict(depth=0.01, lateral=(0.01, 0.0)),    # beside the opening (on the board)
    dict(depth=0.01, tilt=0.4),               # tilted by 23 deg
])
def test_inactive_unless_aligned_inside_the_opening(pose):
    forces, (F, _), _ = _socket_output(_plug_pose(**pose), SpatialVelocity.Zero())
    assert forces == [] and F == 0.0


@pytest.mark.parametrize("feature", ["rj45", "audio"])
def test_constant_speed_push_reproduces_the_force_depth_curve(feature):
    """A plug on a prismatic joint, pushed into its socket at 20 mm/s by a stiff (implicit)
    position controller: the pushing force equals the configured curve."""
    f = FEATURES[feature]
    profile = f.profile
    file, body_name = {"rj45": ("tools/rj45_plug.sdf", "rj45_plug"),
                       "audio": ("tools/audio_plug.sdf", "audio_plug")}[feature]
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(
        time_step=1e-3, discrete_contact_approximation="sap", contact_model="point"), builder)
    parser = Parser(plant)
    register_package(parser.package_map())
    (board,) = parser.AddModels(url=package_url("task_board/task_board.sdf"))
    (plug,) = parser.AddModels(url=package_url(file))
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("task_board", board), X_WBOARD)
    body = plant.GetBodyByName(body_name, plug)
    X_BT = plant.GetFrameByName("tcp", plug).GetFixedPoseInBodyFrame()
    X_WE = X_WBOARD @ entrance_in_board(f)
    z_start = 0.004  # TCP 4 mm above the entrance at joint position 0
    X_WJ = RigidTransform(R_DOWN, X_WE.translation() + [0, 0, z_start]) @ X_BT.inverse()
    origin = plant.AddFrame(FixedOffsetFrame("push_origin", plant.world_frame(), X_WJ))
    # The joint axis is the plug's z, pointing down into the socket: q is the travel.
    joint = plant.AddJoint(PrismaticJoint("push", origin, body.body_frame(), [0, 0, 1]))
    actuator = plant.AddJointActuator("push_motor", joint)
    actuator.set_controller_gains(PdControllerGains(p=2.0e6, d=2.0e3))
    plant.Finalize()
    socket = builder.AddSystem(SnapFitSocket(body, X_BT, X_WE, f.opening, profile))
    builder.Connect(plant.get_body_poses_output_port(), socket.GetInputPort("body_poses"))
    builder.Connect(plant.get_body_spatial_velocities_output_port(),
                    socket.GetInputPort("body_spatial_velocities"))
    builder.Connect(socket.GetOutputPort("spatial_forces"),
                    plant.get_applied_spatial_force_input_port())
    speed = 0.02
    travel = z_start + profile.d_full + 0.0003  # ends 0.3 mm into the hard stop
    T = travel / speed
    ramp = builder.AddSystem(TrajectorySource(PiecewisePolynomial.FirstOrderHold(
        [0.0, T, T + 0.3], [[0.0, travel, travel], [speed, speed, 0.0]])))
    builder.Connect(ramp.get_output_port(), plant.get_desired_state_input_port(plug))
    snap_log = LogVectorOutput(socket.GetOutputPort("snap_force"), builder, 1e-3)
    push_log = LogVectorOutput(plant.get_net_actuation_output_port(), builder, 1e-3)
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    Simulator(diagram, context).AdvanceTo(T + 0.3)

    t = snap_log.FindLog(context).sample_times()
    F, d = snap_log.FindLog(context).data()
    # The socket's force is computed from the state at the start of a step and the sampled
    # actuation reports the step that ended at the sample: align the push with the step's start.
    push = push_log.FindLog(context).data()[0]
    t, F, d, push = t[:-1], F[:-1], d[:-1], push[1:]
    weight = body.default_mass() * 9.81
    moving = (t > 0.05) & (t < T - 0.01) & (d > 0.0)
    # The force needed to push at constant speed is the configured curve (no wall contact,
    # gravity helps by the plug's weight).
    expected = profile.static_force(d[moving]) + profile.c_v * speed
    np.testing.assert_allclose(push[moving] + weight, expected, rtol=0.03, atol=0.15)
    # The depth advances at the commanded speed through the latch (stiff drive).
    np.testing.assert_allclose(np.gradient(d[moving], t[moving]).mean(), speed, rtol=0.02)
    # Peak at the configured depth and force, then the drop.
    k_peak = int(np.argmax(profile.force))
    assert push[moving].max() + weight == pytest.approx(
        profile.peak_force + profile.c_v * speed, rel=0.03)
    assert d[np.argmax(np.where(moving, push, -np.inf))] == pytest.approx(
        profile.depth[k_peak], abs=3e-4)
    after = moving & (d > profile.depth[k_peak + 1] + 2e-4) & (d < profile.d_full)
    assert push[after].max() + weight < 0.3 * profile.peak_force
    # Hard stop: held 0.3 mm past full depth, the socket pushes back with k_stop * 0.3 mm.
    assert d[-1] == pytest.approx(profile.d_full + 0.0003, abs=2e-5)
    assert F[-1] == pytest.approx(profile.force[-1] + profile.k_stop * 0.0003, rel=0.05)


# --- The latch -----------------------------------------------------------------------------


def test_retention_rises_to_its_limit_then_gives_way_over_the_slip():
    for profile in (RJ45_PROFILE, AUDIO_PROFILE):
        d_L, F_R = profile.latch_depth, profile.retention_force
        delta_max = F_R / profile.k_retention
        assert d_L == profile.depth[int(np.argmax(profile.force)) + 1]  # end of the drop
        assert profile.retention(d_L + 1e-4) == 0.0  # no pull while at or past the latch
        assert profile.retention(d_L - 0.5 * delta_max) == pytest.approx(0.5 * F_R)
        assert profile.retention(d_L - delta_max) == pytest.approx(F_R)
        assert profile.retention(d_L - delta_max - 0.5 * profile.slip) == pytest.approx(0.5 * F_R)
        assert profile.retention(profile.unlatch_depth) == pytest.approx(0.0, abs=1e-9)
        assert profile.retention(profile.unlatch_depth - 1e-4) == 0.0
        assert profile.pull_out_force == pytest.approx(F_R + profile.friction)
    # RJ45's hook holds the 50 N of IEC 60603-7; the jack's detent holds less.
    assert RJ45_PROFILE.retention_force >= 50.0
    assert AUDIO_PROFILE.retention_force < RJ45_PROFILE.retention_force


def test_latch_transitions():
    p, S = RJ45_PROFILE, LatchState
    assert p.next_state(S.FREE, p.latch_depth - 1e-5) == S.FREE
    assert p.next_state(S.FREE, p.latch_depth) == S.LATCHED
    assert p.next_state(S.LATCHED, p.unlatch_depth + 1e-5) == S.LATCHED
    assert p.next_state(S.LATCHED, p.unlatch_depth - 1e-5) == S.RELEASED
    assert p.next_state(S.RELEASED, p.rearm_depth + 1e-5) == S.RELEASED
    assert p.next_state(S.RELEASED, p.rearm_depth - 1e-5) == S.FREE
    assert p.next_state(S.RELEASED, p.latch_depth) == S.LATCHED
    for state in S:
        assert p.next_state(state, 0.0) == S.FREE  # out of the opening


@pytest.mark.parametrize("profile", [RJ45_PROFILE, AUDIO_PROFILE])
def test_forces_agree_across_the_latch_and_unlatch_events(profile):
    v = 0.02
    d_L, S = profile.latch_depth, LatchState
    # Latching while going in: the friction takes over saturated, at the level after the drop.
    anchor = d_L - profile.friction / profile.k_friction
    assert profile.axial_force(d_L, v, S.LATCHED, anchor) == pytest.approx(
        profile.axial_force(d_L, v, S.FREE))
    # Unlatching while going out: the retention is back at zero, the friction continues.
    d_u = profile.unlatch_depth
    anchor = d_u + profile.friction / profile.k_friction
    assert profile.axial_force(d_u, -v, S.LATCHED, anchor) == pytest.approx(
        profile.axial_force(d_u, -v, S.RELEASED, anchor))
    # At rest, latched between the latch point and the stop: no force at all.
    d = 0.5 * (d_L + profile.d_full)
    assert profile.axial_force(d, 0.0, S.LATCHED, anchor=d) == 0.0
    assert profile.axial_force(d, 0.0, S.FREE) > 0.5 * profile.friction  # the old push-out


def test_bad_retention_is_rejected():
    with pytest.raises(ValueError, match="retention_force"):
        SnapFitProfile(depth=(0.0, 0.01, 0.012), force=(0, 5, 1), d_full=0.014,
                       retention_force=0.0)
    with pytest.raises(ValueError, match="drop after its peak"):
        SnapFitProfile(depth=(0.0, 0.01), force=(0, 1), d_full=0.012)


def _latch_rig(profile, knots):
    """A 0.5 kg plug (no geometry, no gravity) on a prismatic joint along the socket's axis,
    driven by the axial force u(t) (> 0 into the socket) through ``knots`` [(t, u)]; the TCP
    starts 1 mm above the entrance. Returns (diagram, socket, loggers, T)."""
    builder = DiagramBuilder()
    plant, _ = AddMultibodyPlant(MultibodyPlantConfig(
        time_step=1e-3, discrete_contact_approximation="sap"), builder)
    plant.mutable_gravity_field().set_gravity_vector([0.0, 0.0, 0.0])
    body = plant.AddRigidBody("plug", SpatialInertia.SolidSphereWithMass(0.5, 0.01))
    X_WE = RigidTransform()
    X_WJ = RigidTransform(R_DOWN, [0.0, 0.0, 0.001])
    origin = plant.AddFrame(FixedOffsetFrame("push_origin", plant.world_frame(), X_WJ))
    joint = plant.AddJoint(PrismaticJoint("push", origin, body.body_frame(), [0, 0, 1]))
    plant.AddJointActuator("push_motor", joint)
    plant.Finalize()
    socket = builder.AddSystem(SnapFitSocket(body, RigidTransform(), X_WE, (0.012, 0.012),
                                             profile))
    builder.Connect(plant.get_body_poses_output_port(), socket.GetInputPort("body_poses"))
    builder.Connect(plant.get_body_spatial_velocities_output_port(),
                    socket.GetInputPort("body_spatial_velocities"))
    builder.Connect(socket.GetOutputPort("spatial_forces"),
                    plant.get_applied_spatial_force_input_port())
    t, u = np.array(knots, dtype=float).T
    drive = builder.AddSystem(TrajectorySource(PiecewisePolynomial.FirstOrderHold(t, u[None])))
    builder.Connect(drive.get_output_port(), plant.get_actuation_input_port())
    logs = (LogVectorOutput(socket.GetOutputPort("snap_force"), builder, 1e-3),
            LogVectorOutput(socket.GetOutputPort("snap_latched"), builder, 1e-3),
            LogVectorOutput(drive.get_output_port(), builder, 1e-3))
    return builder.Build(), socket, logs, float(t[-1])


def _run(diagram, logs, context, T):
    Simulator(diagram, context).AdvanceTo(T)
    (F, d), (latched,), (u,) = (log.FindLog(context).data() for log in logs)
    return logs[0].FindLog(context).sample_times(), F, d, latched, u


T_RELEASE = 1.1  # the push is gone from here on


def _push_release_pull(profile):
    """Push through the latch (1.25 x the peak), release, then 2 s left alone; then pull
    (outwards) to 0.9 x the pull-out force and back, then to 1.15 x it."""
    push, pull = 1.25 * profile.peak_force, -profile.pull_out_force
    return [(0.0, 0.0), (0.6, push), (0.9, push), (T_RELEASE, 0.0), (T_RELEASE + 2.0, 0.0),
            (3.6, 0.9 * pull), (4.1, 0.9 * pull), (4.3, 0.0), (4.5, 0.0), (5.5, 1.15 * pull),
            (6.0, 1.15 * pull)]


@pytest.mark.parametrize("feature", ["rj45", "audio"])
def test_latch_engages_holds_a_released_plug_and_pulls_out_above_its_limit(feature):
    profile = FEATURES[feature].profile
    diagram, socket, logs, T = _latch_rig(profile, _push_release_pull(profile))
    context = diagram.CreateDefaultContext()
    t, F, d, latched, u = _run(diagram, logs, context, T)
    d_L = profile.latch_depth
    # The latch engages at the snap point: the first latched sample is the first one that
    # reached the latch point, and the force does not kick there (the curve's own steps
    # through the drop are 2-3 N per ms at this speed).
    k = int(np.argmax(latched > 0.5))
    assert k > 0 and d[k] >= d_L and d[:k].max() < d_L
    assert abs(F[k] - F[k - 1]) < 1.0
    # Pushed to the stop, released, left alone for 2 s: latched, within 1 mm of full depth.
    alone = (t >= T_RELEASE) & (t <= T_RELEASE + 2.0)
    assert np.all(latched[alone] == 1.0)
    assert np.max(np.abs(d[alone] - profile.d_full)) <= 1e-3
    assert abs(d[alone][-1] - profile.d_full) <= 0.5e-3
    # A pull below the limit (0.9 x) is held, behind the latch point by the hook's give.
    held = (t >= 3.6) & (t <= 4.5)
    assert np.all(latched[held] == 1.0)
    assert d[held].min() >= d_L - profile.retention_force / profile.k_retention
    assert d[held].min() < d_L  # the hook, not friction alone, held it
    # A pull above it pulls the plug out: the hook gives way at the pull-out force (the plug
    # passes the retention's maximum), unlatches after the slip, and the plug comes out.
    pulling = t > 4.5
    k_give = int(np.flatnonzero(pulling & (d < d_L - profile.retention_force
                                          / profile.k_retention))[0])
    assert -u[k_give] == pytest.approx(profile.pull_out_force, rel=0.02)
    k_out = int(np.flatnonzero(pulling & (latched == 0.0))[0])
    assert d[k_out] <= profile.unlatch_depth and d[k_out - 1] > profile.unlatch_depth
    assert abs(F[k_out] - F[k_out - 1]) < 0.5 * profile.retention_force
    assert d[-1] == 0.0 and latched[-1] == 0.0
    assert socket.latch_state(socket.GetMyContextFromRoot(context)) == LatchState.FREE


def test_latch_state_is_reset_by_a_new_context_and_runs_reproduce():
    profile = RJ45_PROFILE
    diagram, socket, logs, _ = _latch_rig(profile, _push_release_pull(profile)[:5])
    T = T_RELEASE + 0.5
    first = diagram.CreateDefaultContext()
    run_1 = _run(diagram, logs, first, T)
    assert run_1[3][-1] == 1.0  # latched at the end
    fresh = diagram.CreateDefaultContext()
    assert socket.GetOutputPort("snap_latched").Eval(
        socket.GetMyContextFromRoot(fresh))[0] == 0.0
    run_2 = _run(diagram, logs, fresh, T)
    for a, b in zip(run_1, run_2, strict=True):
        np.testing.assert_array_equal(a, b)
    # Resetting a used context to the defaults unlatches it too.
    diagram.SetDefaultContext(first)
    assert socket.latch_state(socket.GetMyContextFromRoot(first)) == LatchState.FREE


@pytest.mark.parametrize("tool", ["rj45", "peg"])
def test_station_exports_the_socket_force_and_latch(tool):
    from mpic_drake.station.build import make_station
    from mpic_drake.station.config import StationConfig

    station = make_station(StationConfig(tool=tool))
    context = station.diagram.CreateDefaultContext()
    station.set_initial_state(context)
    force, latched = station.port("snap_force"), station.port("snap_latched")
    assert force.size() == 2 and latched.size() == 1
    # At the initial pose the plug is far from its socket (the peg has none): nothing acts.
    np.testing.assert_array_equal(force.Eval(context), [0.0, 0.0])
    assert latched.Eval(context)[0] == 0.0
    if tool == "rj45":
        socket = station.diagram.GetSubsystemByName("snap_fit_rj45")
        socket.set_latch_state(socket.GetMyMutableContextFromRoot(context), LatchState.LATCHED)
        assert latched.Eval(context)[0] == 1.0


def test_plug_kinematics_follow_the_inputs_of_each_context_not_the_time():
    # The plug's depth and speed are computed once per plant state and shared by the outputs
    # and the latch's update; a time step alone keeps them, new inputs or another context do not.
    f = FEATURES["rj45"]
    socket = SnapFitSocket(_FakeBody(1), RigidTransform([0, 0, 0.049]),
                           X_WBOARD @ entrance_in_board(f), f.opening, f.profile)
    poses, velocities = socket.GetInputPort("body_poses"), socket.GetInputPort(
        "body_spatial_velocities")
    V = SpatialVelocity(np.zeros(3), [0.0, 0.0, -0.02])
    contexts = []
    for depth in (0.003, 0.011):
        context = socket.CreateDefaultContext()
        poses.FixValue(context, [RigidTransform(), _plug_pose(depth)])
        velocities.FixValue(context, [SpatialVelocity.Zero(), V])
        contexts.append(context)
    forces = socket.GetOutputPort("snap_force")
    F_1, d_1 = forces.Eval(contexts[0]).copy()
    F_2, d_2 = forces.Eval(contexts[1])
    assert d_1 == pytest.approx(0.003, abs=1e-12) and d_2 == pytest.approx(0.011, abs=1e-12)
    assert F_2 == pytest.approx(float(RJ45_PROFILE.static_force(0.011)) + 20.0 * 0.02, rel=1e-9)
    context = contexts[0]
    context.SetTime(0.001)
    assert not forces.cache_entry().is_out_of_date(context)
    velocities.FixValue(context, [SpatialVelocity.Zero(), SpatialVelocity.Zero()])
    assert forces.cache_entry().is_out_of_date(context)
    assert forces.Eval(context)[0] == pytest.approx(F_1 - RJ45_PROFILE.c_v * 0.02, rel=1e-9)
    # A new latch state changes the force at the same kinematics: 1 mm behind the latch point
    # the hook pulls the plug in with its full retention (the friction adds F_s going in).
    context = contexts[1]
    socket.set_latch_state(context, LatchState.LATCHED, anchor=0.0)
    assert forces.cache_entry().is_out_of_date(context)
    expected = RJ45_PROFILE.friction + 20.0 * 0.02 - RJ45_PROFILE.retention_force
    assert forces.Eval(context)[0] == pytest.approx(expected, rel=1e-9)
