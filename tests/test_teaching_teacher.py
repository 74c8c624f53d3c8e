"""The scripted hand path and the KinestheticTeacher's spring-damper law (FixValue inputs)."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.tree import BodyIndex, JacobianWrtVariable

from mpic_drake.robot import panda_params
from mpic_drake.robot.kinematics import PandaKinematics
from mpic_drake.so3 import exp_so3, log_so3, quat_wxyz
from mpic_drake.station.build import make_controller_plant
from mpic_drake.teaching.hand_path import (
    RETURN_HOLD,
    Guard,
    HandPath,
    HandSegment,
    Tremor,
    min_jerk,
)
from mpic_drake.teaching.teacher import HandImpedance, KinestheticTeacher

X_FT = np.eye(4)
X_FT[2, 3] = 0.1


def start_pose() -> RigidTransform:
    return RigidTransform(PandaKinematics(X_FT).tcp_pose(panda_params.Q_HOME)[0])


def two_segment_path(seed=0, tremor=None, jitter=0.0):
    X0 = start_pose()
    X1 = RigidTransform(RotationMatrix(RollPitchYaw(0.0, 0.0, 0.3)) @ X0.rotation(),
                        X0.translation() + [0.05, -0.02, -0.1])
    X2 = RigidTransform(X1.rotation(), X1.translation() + [0.0, 0.0, -0.01])
    segs = [HandSegment("move", X1, duration=1.0, hold=0.2),
            HandSegment("press", X2, duration=0.5, press_force=10.0, contact=True)]
    return HandPath(X0, segs, seed=seed, duration_jitter=jitter, force_jitter=jitter,
                    tremor=tremor), X0, X1, X2


def test_so3_helpers_and_min_jerk():
    rng = np.random.default_rng(0)
    for _ in range(20):
        w = rng.normal(size=3)
        w *= rng.uniform(0, 3.0) / np.linalg.norm(w)
        np.testing.assert_allclose(log_so3(exp_so3(w)), w, atol=1e-9)
    w = np.array([0.0, np.pi - 1e-6, 0.0])
    np.testing.assert_allclose(log_so3(exp_so3(w)), w, atol=1e-5)
    assert min_jerk(0.0) == (0.0, 0.0) and min_jerk(1.0) == (1.0, 0.0)
    assert min_jerk(-0.2) == (0.0, 0.0) and min_jerk(1.3) == (1.0, 0.0)  # clipped
    assert min_jerk(0.5)[0] == pytest.approx(0.5) and min_jerk(0.5)[1] == pytest.approx(1.875)
    # dσ/dτ is the derivative of σ; σ is symmetric about the middle: σ(1 - τ) = 1 - σ(τ).
    h = 1e-6
    for tau in (0.1, 0.37, 0.8):
        fd = (min_jerk(tau + h)[0] - min_jerk(tau - h)[0]) / (2 * h)
        assert min_jerk(tau)[1] == pytest.approx(fd, rel=1e-8)
        assert min_jerk(1.0 - tau)[0] == pytest.approx(1.0 - min_jerk(tau)[0], abs=1e-15)
    q = quat_wxyz(exp_so3(np.array([0.0, 0.0, 0.5])))
    np.testing.assert_allclose(q, [np.cos(0.25), 0, 0, np.sin(0.25)], atol=1e-12)


def test_path_is_minimum_jerk_between_waypoints_and_never_jumps():
    path, X0, X1, X2 = two_segment_path()
    st = path.initial_state()
    tgt = path.target(st, 0.0)
    np.testing.assert_allclose(tgt.p, X0.translation(), atol=1e-12)
    np.testing.assert_allclose(tgt.v, 0.0, atol=1e-12)
    mid = path.target(st, 0.5)
    np.testing.assert_allclose(mid.p, 0.5 * (X0.translation() + X1.translation()), atol=1e-12)
    # Velocity is the analytic derivative of the position.
    h = 1e-6
    dp = (path.target(st, 0.3 + h).p - path.target(st, 0.3 - h).p) / (2 * h)
    np.testing.assert_allclose(path.target(st, 0.3).v, dp, atol=1e-6)
    dR = (path.target(st, 0.3 + h).R @ path.target(st, 0.3 - h).R.T)
    np.testing.assert_allclose(path.target(st, 0.3).w, log_so3(dR) / (2 * h), atol=1e-5)
    end = path.target(st, 1.0)
    np.testing.assert_allclose(end.p, X1.translation(), atol=1e-12)
    np.testing.assert_allclose(end.R, X1.rotation().matrix(), atol=1e-12)
    # The clock ends the first segment after duration + hold, not before.
    p1 = X1.translation()
    assert path.advance(st, 1.19, p1) is st
    st2 = path.advance(st, 1.2, p1)
    assert st2.k == 1 and st2.t0 == 1.2
    np.testing.assert_allclose(path.target(st2, 1.2).p, p1, atol=1e-12)
    assert np.allclose(path.target(st2, 1.2).f_press, 0.0)
    press = path.target(st2, 1.7)
    np.testing.assert_allclose(press.f_press, [0, 0, -10.0], atol=1e-12)
    st3 = path.advance(st2, 1.7, p1)
    assert st3.done and path.target(st3, 5.0).segment == 1


def test_guard_ends_a_segment_early_and_times_out():
    X0 = start_pose()
    X1 = RigidTransform(X0.rotation(), X0.translation() + [0, 0, -0.05])
    guard = Guard(axis=2, below=X0.translation()[2] - 0.02, timeout=0.5)
    path = HandPath(X0, [HandSegment("down", X1, 1.0, guard=guard),
                         HandSegment("up", X0, 1.0)], tremor=None, duration_jitter=0.0)
    st = path.initial_state()
    assert path.advance(st, 0.4, X0.translation()) is st
    fired = path.advance(st, 0.4, X0.translation() + [0, 0, -0.03])
    assert fired.k == 1 and fired.t0 == 0.4
    # The next segment starts where the target was when the guard fired: no jump.
    np.testing.assert_allclose(fired.p0, path.target(st, 0.4).p, atol=1e-12)
    assert path.advance(st, 1.49, X0.translation()) is st
    late = path.advance(st, 1.5, X0.translation())
    assert late.k == 1 and late.guard_timeouts == ("down",)


def test_same_seed_same_path_other_seed_other_path():
    a, *_ = two_segment_path(seed=4, tremor=Tremor(), jitter=0.15)
    b, *_ = two_segment_path(seed=4, tremor=Tremor(), jitter=0.15)
    c, *_ = two_segment_path(seed=5, tremor=Tremor(), jitter=0.15)
    times = np.linspace(0.0, 1.0, 200)
    pa = np.array([a.target(a.initial_state(), t).p for t in times])
    pb = np.array([b.target(b.initial_state(), t).p for t in times])
    pc = np.array([c.target(c.initial_state(), t).p for t in times])
    np.testing.assert_array_equal(pa, pb)
    assert np.max(np.abs(pa - pc)) > 1e-4
    assert [s.duration for s in a.segments] != [s.duration for s in c.segments]
    # Tremor: small, band-limited, about the configured RMS around the nominal path.
    steady, *_ = two_segment_path(seed=4, tremor=None, jitter=0.15)
    dev = pa - np.array([steady.target(steady.initial_state(), t).p for t in times])
    rms = np.sqrt(np.mean(dev**2))
    assert 1e-4 < rms < 1e-3


def make_teacher(path, impedance=None):
    teacher = KinestheticTeacher(path, X_FT, BodyIndex(5), p_HT=[0.0, 0.0, 0.08],
                                 impedance=impedance or HandImpedance())
    ctx = teacher.CreateDefaultContext()
    return teacher, ctx


def test_spring_damper_law_and_applied_force():
    path, X0, X1, _ = two_segment_path()
    imp = HandImpedance(K_t=1000.0, D_t=50.0, K_r=20.0, D_r=1.0, f_max=1e3, tau_max=1e3)
    teacher, ctx = make_teacher(path, imp)
    kin = PandaKinematics(X_FT)
    q = panda_params.Q_HOME.copy()
    q[0] += 0.02  # TCP moved away from the target
    v = np.zeros(7)
    v[1] = 0.1
    teacher.get_input_port(0).FixValue(ctx, np.concatenate([q, v]))
    ctx.SetTime(0.0)
    k = kin.evaluate(q)
    twist = k.J_tcp[0] @ v
    f_expected = imp.K_t * (X0.translation() - k.p_tcp[0]) - imp.D_t * twist[:3]
    tau_expected = imp.K_r * log_so3(X0.rotation().matrix() @ k.R_tcp[0].T) - imp.D_r * twist[3:]
    w = teacher.GetOutputPort("hand_wrench").Eval(ctx)
    np.testing.assert_allclose(w[:3], f_expected, atol=1e-9)
    np.testing.assert_allclose(w[3:], tau_expected, atol=1e-9)
    # 0.02 rad about joint 1 moves the TCP by about 1 cm: the spring pulls with about 10 N.
    assert 5.0 < np.linalg.norm(w[:3]) < 20.0
    forces = teacher.GetOutputPort("applied_spatial_force").Eval(ctx)
    assert len(forces) == 1 and int(forces[0].body_index) == 5
    np.testing.assert_allclose(forces[0].p_BoBq_B, [0, 0, 0.08])
    np.testing.assert_allclose(forces[0].F_Bq_W.translational(), w[:3])
    np.testing.assert_allclose(forces[0].F_Bq_W.rotational(), w[3:])
    pose = teacher.GetOutputPort("target_pose").Eval(ctx)
    np.testing.assert_allclose(pose[:3], X0.translation(), atol=1e-12)


def test_the_hand_sees_the_tcp_of_the_plant_it_pushes():
    """The teacher's TCP pose and Jacobian (its spring-damper's p, R and twist J v) are those of
    the station's MultibodyPlant with the tool's TCP frame."""
    plant, models = make_controller_plant("peg")
    context = plant.CreateDefaultContext()
    world = plant.world_frame()
    X_FT = plant.CalcRelativeTransform(context, plant.GetFrameByName("panda_link8"),
                                       models.tcp_frame)
    path, *_ = two_segment_path()
    teacher = KinestheticTeacher(path, X_FT, BodyIndex(5), p_HT=[0.0, 0.0, 0.08])
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = panda_params.Q_HOME + rng.uniform(-0.5, 0.5, 7)
        p, R, J = teacher.tcp_kinematics(q)
        plant.SetPositions(context, q)
        X_WT = plant.CalcRelativeTransform(context, world, models.tcp_frame)
        np.testing.assert_allclose(p, X_WT.translation(), atol=1e-9)
        np.testing.assert_allclose(R, X_WT.rotation().matrix(), atol=1e-9)
        J_plant = plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV,
                                                    models.tcp_frame, np.zeros(3), world, world)
        np.testing.assert_allclose(J, np.vstack([J_plant[3:], J_plant[:3]]), atol=1e-9)


def test_the_wrench_follows_time_and_state():
    path, X0, X1, _ = two_segment_path(tremor=Tremor())
    teacher, ctx = make_teacher(path, HandImpedance())
    # Both outputs carry the one wrench; it moves on with the time (the target and the
    # tremor) and with the robot's state.
    teacher.get_input_port(0).FixValue(ctx, np.concatenate([panda_params.Q_HOME, np.zeros(7)]))
    ctx.SetTime(0.5)
    w = teacher.GetOutputPort("hand_wrench").Eval(ctx).copy()
    forces = teacher.GetOutputPort("applied_spatial_force").Eval(ctx)
    np.testing.assert_array_equal(forces[0].F_Bq_W.translational(), w[:3])
    np.testing.assert_array_equal(teacher.hand_wrench(ctx), w)
    ctx.SetTime(0.6)
    w_later = teacher.GetOutputPort("hand_wrench").Eval(ctx).copy()
    assert np.linalg.norm(w_later[:3] - w[:3]) > 1.0  # the target moved on by centimetres
    teacher.get_input_port(0).FixValue(
        ctx, np.concatenate([panda_params.Q_HOME, np.full(7, 0.05)]))
    assert not np.array_equal(teacher.GetOutputPort("hand_wrench").Eval(ctx), w_later)


def test_hand_force_saturates_like_a_human_arm():
    path, *_ = two_segment_path()
    teacher, ctx = make_teacher(path, HandImpedance(f_max=30.0, tau_max=2.0))
    q = panda_params.Q_HOME + 0.3
    teacher.get_input_port(0).FixValue(ctx, np.concatenate([q, np.zeros(7)]))
    w = teacher.GetOutputPort("hand_wrench").Eval(ctx)
    assert np.linalg.norm(w[:3]) == pytest.approx(30.0)
    assert np.linalg.norm(w[3:]) == pytest.approx(2.0)


def test_script_advances_in_simulation():
    from pydrake.systems.analysis import Simulator

    path, X0, X1, _ = two_segment_path()
    teacher, _ = make_teacher(path)
    sim = Simulator(teacher)
    ctx = sim.get_mutable_context()
    teacher.get_input_port(0).FixValue(ctx, np.concatenate([panda_params.Q_HOME, np.zeros(7)]))
    segment = teacher.GetOutputPort("segment")
    sim.AdvanceTo(1.0)
    assert segment.Eval(ctx)[0] == 0.0
    sim.AdvanceTo(1.25)
    assert segment.Eval(ctx)[0] == 1.0
    sim.AdvanceTo(1.8)
    assert teacher.is_done(ctx) and segment.Eval(ctx)[0] == -1.0


def test_after_the_last_move_the_hand_stays_where_the_script_ended():
    X0 = start_pose()
    X1 = RigidTransform(X0.rotation(), X0.translation() + [0, 0, -0.05])
    guard = Guard(axis=2, below=X0.translation()[2] - 0.02)
    path = HandPath(X0, [HandSegment("down", X1, 1.0, press_force=6.0, guard=guard)],
                    tremor=None, duration_jitter=0.0, force_jitter=0.0)
    st = path.initial_state()
    before = path.target(st, 0.5)
    done = path.advance(st, 0.5, X0.translation() + [0, 0, -0.03])
    assert done.done
    after = path.target(done, 0.7)
    np.testing.assert_allclose(after.p, before.p, atol=1e-12)
    np.testing.assert_allclose(after.f_press, before.f_press, atol=1e-12)
    np.testing.assert_allclose(after.v, 0.0)


def test_a_timed_out_guard_retries_from_an_earlier_move():
    X0 = start_pose()
    X1 = RigidTransform(X0.rotation(), X0.translation() + [0, 0, -0.02])
    X2 = RigidTransform(X0.rotation(), X0.translation() + [0, 0, -0.05])
    guard = Guard(axis=2, below=X0.translation()[2] - 0.04, timeout=0.5, retry_from="enter",
                  max_retries=2, retry_time=0.4)
    path = HandPath(X0, [HandSegment("align", X1, 1.0),
                         HandSegment("enter", X2, 1.0, press_force=5.0),
                         HandSegment("push", X2, 1.0, press_force=20.0, guard=guard),
                         HandSegment("release", X2, 0.5)], tremor=None, duration_jitter=0.0,
                    force_jitter=0.0)
    stuck = X1.translation()  # the TCP never gets below the guard's plane
    st = path.advance(path.advance(path.initial_state(), 1.0, stuck), 2.0, stuck)
    assert st.k == 2
    st = path.advance(st, 3.5, stuck)  # 1 s + 0.5 s timeout: back to the start of "enter"
    assert st.k == 1 and st.returning and st.retried == ("push",)
    back = path.target(st, 3.5 + 0.4)
    np.testing.assert_allclose(back.p, X1.translation(), atol=1e-12)
    np.testing.assert_allclose(back.f_press, 0.0, atol=1e-12)
    assert path.advance(st, 3.5 + 0.4, stuck) is st  # pausing there
    st = path.advance(st, 3.5 + 0.4 + RETURN_HOLD, stuck)
    assert st.k == 1 and not st.returning
    # Second failure: retry again; third: carry on and report the timeout.
    t, moves = st.t0, []
    while st.k != 3 and t < 20.0:
        t += 0.005
        st = path.advance(st, t, stuck)
        if not moves or moves[-1] != (st.k, st.returning):
            moves.append((st.k, st.returning))
    assert moves == [(1, False), (2, False), (1, True), (1, False), (2, False), (3, False)]
    assert st.retried == ("push", "push") and st.guard_timeouts == ("push",)
    assert path.max_duration > path.nominal_duration + 2 * (0.4 + RETURN_HOLD + 2.5)
    with pytest.raises(ValueError, match="retry_from 'nowhere' names no earlier move"):
        HandPath(X0, [HandSegment("a", X1, 1.0, guard=Guard(retry_from="nowhere"))])
