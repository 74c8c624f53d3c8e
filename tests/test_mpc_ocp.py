"""Tests of the MPIC-PF OCP (docs/architecture.md §4.3): model linearisation, cost derivatives, MP
switching
inside the horizon (eqs. (9)-(10)) and the RTI closed loop on the MPC's own model."""

import numpy as np
import pytest

from mpic_drake.dmp.tabulated import MpTable, TabulatedPathReference
from mpic_drake.messages import MpSpec, MpWindow
from mpic_drake.mpc.cost import tracking_cost
from mpic_drake.mpc.linearize import HorizonLinearizer, MpcProblem
from mpic_drake.mpc.model_plant import ModelStepper
from mpic_drake.mpc.ocp import (
    IA,
    IF,
    IQ,
    IQD,
    IS,
    ISD,
    IV,
    NU,
    NX,
    KnotData,
    MpicModel,
    Trajectory,
)
from mpic_drake.mpc.problems import line_table, single_line, tcp_pose
from mpic_drake.mpc.sqp import SqpSolver
from mpic_drake.robot import panda_params as pp
from mpic_drake.robot.kinematics import PandaKinematics
from mpic_drake.so3 import quat_multiply

X_FT = np.eye(4)
X_FT[2, 3] = 0.1


@pytest.fixture(scope="module")
def kin():
    return PandaKinematics(X_FT)


def _state(rng, F=None):
    z = np.zeros(NX)
    z[IQ] = pp.Q_HOME + 0.1 * rng.standard_normal(7)
    z[IQD] = z[IQ] + 0.01 * rng.standard_normal(7)
    z[IF] = np.zeros(6) if F is None else F
    z[IS], z[IS + 1] = 0.3, 0.2
    return z


def _fd_jacobians(model, z, w, S, K_e, active, eps=1e-6):
    A = np.zeros((NX, NX))
    B = np.zeros((NX, NU))
    for i in range(NX):
        d = np.zeros(NX)
        d[i] = eps
        A[:, i] = (model.step((z + d)[None], w[None], S, K_e, active)[0]
                   - model.step((z - d)[None], w[None], S, K_e, active)[0]) / (2 * eps)
    for j in range(NU):
        d = np.zeros(NU)
        d[j] = eps
        B[:, j] = (model.step(z[None], (w + d)[None], S, K_e, active)[0]
                   - model.step(z[None], (w - d)[None], S, K_e, active)[0]) / (2 * eps)
    return A, B


def test_linearised_dynamics_match_finite_differences_in_free_motion(kin):
    rng = np.random.default_rng(0)
    model = MpicModel(kin)
    S, K_e, act = np.zeros((1, 6)), np.full((1, 6), 1e4), np.zeros(1, bool)
    for _ in range(3):
        z = _state(rng)
        w = np.concatenate([0.2 * rng.standard_normal(7), [0.5]])
        A, B, z_next = model.linearize(z[None], w[None], S, K_e, act)
        A_fd, B_fd = _fd_jacobians(model, z, w, S, K_e, act)
        np.testing.assert_allclose(A[0], A_fd, atol=1e-8)
        np.testing.assert_allclose(B[0], B_fd, atol=1e-8)
        np.testing.assert_allclose(z_next[0], model.step(z[None], w[None], S, K_e, act)[0])


def test_linearised_dynamics_in_contact_neglect_only_the_frozen_jacobian_terms(kin):
    """With force control active the q-derivatives of J^T F and K_ges J qdot_d are dropped
    (module docstring of ocp.py); everything else is exact and the dropped terms are small."""
    rng = np.random.default_rng(1)
    model = MpicModel(kin)
    S = np.array([[0, 0, 1.0, 0, 0, 0]])
    K_e, act = np.full((1, 6), 1e4), np.ones(1, bool)
    z = _state(rng, F=np.array([1.0, -2.0, -10.0, 0.1, 0.0, 0.0]))
    w = np.concatenate([0.05 * rng.standard_normal(7), [0.0]])
    A, B, _ = model.linearize(z[None], w[None], S, K_e, act)
    A_fd, B_fd = _fd_jacobians(model, z, w, S, K_e, act)
    np.testing.assert_allclose(B[0], B_fd, atol=1e-7)
    exact = np.ones((NX, NX), bool)
    exact[0:7, 0:7] = False  # d q+ / d q: -gamma D^-1 d(J^T F)/dq dropped
    exact[14:20, 0:7] = False  # d F+ / d q: h d(S K_ges J qdot_d)/dq dropped
    np.testing.assert_allclose(A[0][exact], A_fd[exact], atol=1e-7)
    # The dropped terms are small next to the kept ones (phi ~ 0.7..0.95 on the diagonal).
    assert np.max(np.abs(A[0][0:7, 0:7] - A_fd[0:7, 0:7])) < 5e-3
    assert np.max(np.abs(A[0][14:20, 0:7] - A_fd[14:20, 0:7])) < 0.2
    # First order: the linear model predicts a small perturbation to second order.
    d = 1e-4 * rng.standard_normal(NX)
    d[IF] *= 100
    pred = model.step(z[None], w[None], S, K_e, act)[0] + A_fd @ d
    true = model.step((z + d)[None], w[None], S, K_e, act)[0]
    assert np.max(np.abs(pred - true)) < 1e-6


def test_discrete_model_matches_continuous_integration(kin):
    rng = np.random.default_rng(2)
    model = MpicModel(kin)
    S, K_e, act = np.array([[0, 0, 1.0, 0, 0, 0]]), np.full((1, 6), 1e4), np.ones(1, bool)
    z = _state(rng, F=np.array([0.0, 0.0, -5.0, 0, 0, 0]))
    w = np.concatenate([0.1 * rng.standard_normal(7), [0.3]])
    # RK4 of the continuous model with 100 substeps over one knot interval.
    x, n = z.copy(), 100
    dt = model.h / n
    for _ in range(n):
        k1 = model.f_continuous(x[None], w[None], S, K_e, act)[0]
        k2 = model.f_continuous((x + 0.5 * dt * k1)[None], w[None], S, K_e, act)[0]
        k3 = model.f_continuous((x + 0.5 * dt * k2)[None], w[None], S, K_e, act)[0]
        k4 = model.f_continuous((x + dt * k3)[None], w[None], S, K_e, act)[0]
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    z_next = model.step(z[None], w[None], S, K_e, act)[0]
    # Exact ZOH in the linear part; J and F held over the 12.5 ms step in the force term
    # (about 2e-5 rad here with 5 N and a pressing motion).
    assert np.max(np.abs(z_next[IQ] - x[IQ])) < 5e-5
    assert np.max(np.abs(z_next[7:14] - x[7:14])) < 1e-12
    # J frozen at the start of the step: about 1 % of the force change over the step.
    assert np.max(np.abs(z_next[IF] - x[IF])) < 0.02 * np.max(np.abs(x[IF] - z[IF]))
    assert np.max(np.abs(z_next[IS:] - x[IS:])) < 1e-12


def test_tracking_residual_jacobian_matches_finite_differences(kin):
    """Position, orientation (error quaternion) and wrench residuals with the reference's
    s-slopes: the path-following coupling."""
    rng = np.random.default_rng(3)
    q0 = pp.Q_HOME
    p0, quat0 = tcp_pose(kin, q0)
    # A reference that moves in position, rotates and changes its wrench along s.
    G = 201
    sl = np.linspace(0, 1, G)
    ang = 0.4 * sl
    axis = np.array([0.0, 0.6, 0.8])
    dq = np.concatenate([np.cos(ang / 2)[:, None], np.sin(ang / 2)[:, None] * axis], axis=1)
    quat = quat_multiply(dq, quat0)
    tab = MpTable(q=np.tile(q0, (G, 1)) + sl[:, None] * 0.2, dq=np.full((G, 7), 0.2),
                  p=p0 + sl[:, None] * [0.1, 0.05, -0.1], dp=np.tile([0.1, 0.05, -0.1], (G, 1)),
                  quat=quat, omega=np.tile(0.4 * axis, (G, 1)),
                  wrench=sl[:, None] * [0, 0, -10.0, 0, 0, 1.0],
                  dwrench=np.tile([0, 0, -10.0, 0, 0, 1.0], (G, 1)))
    ref = TabulatedPathReference([0.0, 1.0], [tab])
    win = MpWindow([0.0, 1.0], [MpSpec("all", 0.0, 1.0, Q_q=np.ones(7), Q_p=np.ones(6),
                                       Q_F=np.ones(6))])
    model = MpicModel(kin)
    z = _state(rng, F=np.array([0.0, 1.0, -4.0, 0.0, 0.2, 0.0]))
    z[IS] = 0.4037  # between table points, so the linear interpolation is smooth here
    kd = KnotData.from_window(win, np.array([z[IS]]))

    def residual(y):
        zz = z.copy()
        zz[IQ], zz[IF], zz[IS] = y[:7], y[7:13], y[13]
        k = kin.evaluate(zz[None, IQ])
        return tracking_cost(model.cfg, zz[None], k, ref, kd, np.array([z[IS]])).r[0]

    y0 = np.concatenate([z[IQ], z[IF], [z[IS]]])
    cd = tracking_cost(model.cfg, z[None], kin.evaluate(z[None, IQ]), ref, kd,
                       np.array([z[IS]]))
    J_fd = np.zeros((19, 14))
    eps = 1e-6
    for i in range(14):
        d = np.zeros(14)
        d[i] = eps
        J_fd[:, i] = (residual(y0 + d) - residual(y0 - d)) / (2 * eps)
    np.testing.assert_allclose(cd.Jr[0], J_fd, atol=1e-6)


def test_weight_change_at_mp_boundary_switches_the_cost_at_the_right_knot(kin):
    """psi of eq. (10): knots whose predicted s lies beyond s_1 take the next MP's weights."""
    q0 = pp.Q_HOME
    p0, quat = tcp_pose(kin, q0)
    ref = TabulatedPathReference([0.0, 0.5, 1.0], [
        line_table(p0, p0 + [0, 0.05, 0], quat),
        line_table(p0 + [0, 0.05, 0], p0 + [0, 0.1, 0], quat, wrench=[0, 0, -5.0, 0, 0, 0])])
    mps = [MpSpec("motion", 0.0, 0.5, Q_p=np.full(6, 1e4)),
           MpSpec("force", 0.5, 1.0, Q_F=np.array([0, 0, 1e5, 0, 0, 0]),
                  force_axes=[0, 0, 1, 0, 0, 0])]
    win = MpWindow([0.0, 0.5, 1.0], mps)
    model = MpicModel(kin)
    N = model.cfg.N
    z = np.zeros(NX)
    z[IQ] = z[IQD] = q0
    traj = Trajectory(np.tile(z, (N + 1, 1)), np.zeros((N, NU)))
    traj.z[:, IS] = np.linspace(0.45, 0.55, N + 1)  # predicted s crosses 0.5 at knot 20
    hq = HorizonLinearizer(model).linearize(MpcProblem(z, ref, win), traj)
    first = int(np.argmax(traj.z[:, IS] >= 0.5))
    assert first == 20
    np.testing.assert_array_equal(hq.kd.mp_index, (np.arange(N + 1) >= first).astype(int))
    # State cost blocks run over knots 1..N: row k - 1 is knot k.
    pos_block = np.abs(hq.Hy[:, :7, :7]).sum(axis=(1, 2))
    force_zz = hq.Hy[:, 7 + 2, 7 + 2]
    before, after = slice(0, first - 1), slice(first - 1, N)
    assert np.all(pos_block[before] > 0) and np.all(pos_block[after] == 0)
    assert np.all(force_zz[before] == 0) and np.all(force_zz[after] > 0)
    # The force dynamics switch on with the force MP too.
    assert np.all(hq.KJ[: first] == 0) and np.all(np.abs(hq.KJ[first:, 2]).sum(axis=1) > 0)


def test_rti_tracks_a_line_on_its_own_model(kin):
    q0 = pp.Q_HOME
    ref, win, p_goal = single_line(kin, q0, [0.0, 0.15, 0.0])
    model = MpicModel(kin)
    solver = SqpSolver(model)
    plant = ModelStepper(kin)
    z = np.zeros(NX)
    z[IQ] = z[IQD] = q0
    guess = Trajectory(np.tile(z, (model.cfg.N + 1, 1)), np.zeros((model.cfg.N, NU)))
    errors = []
    q = q0.copy()
    state = None
    for step in range(260):
        res = solver.solve(MpcProblem(z.copy(), ref, win), guess,
                           max_sqp_iter=5 if step == 0 else 1, state=state)
        assert res.ok
        state = res.state
        w = res.traj.w[0]
        for _ in range(10):  # 10 ms of the 1 kHz plant, q_d advancing with qdot_d
            z[IQD] += 1e-3 * w[IV]
            q, _ = plant.step(q, z[IQD] - 1e-3 * w[IV], w[IV])
        z[IQ] = q
        z[IS] += 0.01 * z[ISD] + 0.5e-4 * w[IA]
        z[ISD] += 0.01 * w[IA]
        guess = res.traj.shifted(0.01, model.h, z)
        p = kin.evaluate(q[None]).p_tcp[0]
        errors.append(np.linalg.norm(p - ref.evaluate(np.array([z[IS]])).p[0]))
    assert np.sqrt(np.mean(np.square(errors))) < 2e-4
    assert z[IS] > 0.999
    assert np.linalg.norm(kin.evaluate(q[None]).p_tcp[0] - p_goal) < 1e-3


def _predicted_tcp_velocity(model, kin, traj):
    """(N, 3) TCP velocity J_v(q_k) qdot_k the model predicts at knots 0..N-1 (F = 0)."""
    z, w = traj.z[:-1], traj.w
    qdot = w[:, :7] + model.K_D * (z[:, 7:14] - z[:, IQ])
    return np.einsum("kij,kj->ki", kin.evaluate(z[:, IQ]).J_tcp[:, :3], qdot)


@pytest.mark.parametrize("vmax", [np.inf, 0.03])
def test_speed_bound_acts_on_the_predicted_tcp_speed_of_a_stored_deflection(kin, vmax):
    # The PD stores 9 mm of q_d - q (as force control does before a snap-fit latch gives
    # way); with F = 0 it would drive the TCP at ~0.1 m/s. The TCP-speed bound (8c) acts on
    # the model's predicted qdot, so the plan must pull q_d back to brake that motion. The
    # position along z is free (as on a force-controlled axis): only the bound brakes.
    q0 = pp.Q_HOME
    model = MpicModel(kin)
    ref, win, _ = single_line(kin, q0, [0.0, 0.0, 0.0], tcp_speed_max=vmax,
                              Q_p=np.array([1e5, 1e5, 0.0, 1e4, 1e4, 1e4]))
    J_v = kin.evaluate(q0[None]).J_tcp[0, :3]
    dx = np.array([0.0, 0.0, -0.009])
    z = np.zeros(NX)
    z[IQ] = q0
    z[IQD] = q0 + np.linalg.pinv(J_v) @ dx
    v_stored = J_v @ (model.K_D * (z[IQD] - q0))
    assert np.max(np.abs(v_stored)) > 0.08
    guess = Trajectory(np.tile(z, (model.cfg.N + 1, 1)), np.zeros((model.cfg.N, NU)))
    res = SqpSolver(model).solve(MpcProblem(z, ref, win), guess, max_sqp_iter=10)
    assert res.ok
    v_pred = _predicted_tcp_velocity(model, kin, res.traj)
    if np.isfinite(vmax):
        # From knot 1 on: knot 0's speed is mostly the measured state's (qp.soft_bounds),
        # though the pull-back already brakes it there.
        assert np.max(np.abs(v_pred[1:])) < vmax + 1e-3
        assert np.max(np.abs(v_pred[0])) < 0.8 * np.max(np.abs(v_stored))
        assert res.max_slack < 1e-3
        # q_d is pulled back against the stored deflection from the first knot on.
        assert (J_v @ res.traj.w[0, :7]) @ dx < -0.5 * (np.abs(v_stored).max() - vmax) * 0.009
    else:
        # Without the bound the plan lets the deflection run (the case the bound must catch).
        assert np.max(np.abs(v_pred)) > 0.05  # well above the 0.03 m/s bound
