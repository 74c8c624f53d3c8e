"""All QP backends solve the same multiple-shooting QP (docs/architecture.md §4.3: one interface,
`backend`)."""

import numpy as np
import pytest

from mpic_drake.messages import INF, MpWindow
from mpic_drake.mpc.backends import BACKENDS, make_solver
from mpic_drake.mpc.drake_qp import DrakeQpSolver
from mpic_drake.mpc.linearize import MpcProblem
from mpic_drake.mpc.ocp import NU, NX, MpicModel, Trajectory
from mpic_drake.mpc.osqp_workspace import OsqpQpSolver, OsqpSettings
from mpic_drake.mpc.problems import single_line
from mpic_drake.mpc.sqp import SqpSolver
from mpic_drake.robot import panda_params as pp
from mpic_drake.robot.kinematics import PandaKinematics

TIGHT = OsqpSettings(eps_abs=1e-9, eps_rel=1e-9, max_iter=50000, polish=True)


@pytest.fixture(scope="module")
def qp_case():
    kin = PandaKinematics()
    q0 = pp.Q_HOME
    ref, win, _ = single_line(kin, q0, [0.0, 0.1, 0.05], elbow_upper=np.array([INF, INF, 0.7]))
    model = MpicModel(kin)
    z = np.zeros(NX)
    z[:7] = z[7:14] = q0
    guess = Trajectory(np.tile(z, (model.cfg.N + 1, 1)), np.zeros((model.cfg.N, NU)))
    sqp = SqpSolver(model, lambda qp: OsqpQpSolver(qp, TIGHT))
    ref_res = sqp.solve(MpcProblem(z, ref, win), guess, max_sqp_iter=1)
    return sqp, ref_res, sqp.qp.pack(guess)


@pytest.mark.parametrize("which", ["osqp", "clarabel"])
def test_drake_solvers_match_the_osqp_workspace(qp_case, which):
    sqp, ref_res, x0 = qp_case
    settings = OsqpSettings(eps_abs=1e-9, eps_rel=1e-9, max_iter=50000, polish=True)
    res = DrakeQpSolver(sqp.qp, which, settings).solve(x0, None)
    assert res.ok
    qp = sqp.qp
    x_ref = qp.pack(ref_res.traj)
    x_ref[qp.nz + qp.nw:] = qp.slacks(sqp._qp_solver._solver.solve(raise_error=False).x).ravel()
    f_ref = qp.objective(x_ref, 0.0)
    # Same optimum; the arm's null space is flat up to R, so compare the objective and the
    # TCP path rather than the joint values.
    assert qp.objective(res.x, 0.0) == pytest.approx(f_ref, rel=1e-8)
    kin = sqp.model.kin
    p = kin.evaluate(qp.unpack(res.x).z[:, :7]).p_tcp
    p_ref = kin.evaluate(ref_res.traj.z[:, :7]).p_tcp
    np.testing.assert_allclose(p, p_ref, atol=2e-5)
    np.testing.assert_allclose(qp.unpack(res.x).z[:, 20:], ref_res.traj.z[:, 20:], atol=1e-4)


def test_every_backend_name_builds():
    model = MpicModel(PandaKinematics())
    for name in BACKENDS:
        assert make_solver(name, model).name == name


def _full(P):
    """The symmetric matrix of an upper-triangular CSC ``P``."""
    U = P.toarray()
    return U + U.T - np.diag(np.diag(U))


def _linearised_at(model, ref, win, q):
    """A fresh QP workspace filled with the linearisation around a plan resting at ``q``."""
    z = np.zeros(NX)
    z[:7] = z[7:14] = q
    guess = Trajectory(np.tile(z, (model.cfg.N + 1, 1)), np.zeros((model.cfg.N, NU)))
    sqp = SqpSolver(model)
    problem = MpcProblem(z, ref, win)
    sqp._ensure_qp(win)
    sqp.qp.fill(sqp.linearizer.linearize(problem, guess), z)
    return sqp.qp, sqp.qp.pack(guess)


def test_reused_factorisation_keeps_the_exact_gradient_and_constraint_values():
    """Adjoint correction: on the old matrices P_f, A_f the corrected QP has the exact
    Lagrangian gradient and constraint values at the linearisation point."""
    kin = PandaKinematics()
    model = MpicModel(kin)
    ref, win, _ = single_line(kin, pp.Q_HOME, [0.0, 0.1, 0.05],
                              elbow_upper=np.array([INF, INF, 0.7]))
    qp, _ = _linearised_at(model, ref, win, pp.Q_HOME)
    solver = OsqpQpSolver(qp)
    solver._Pf, solver._Af = qp.Px.copy(), qp.Ax.copy()
    P_f, A_f = _full(qp.P), qp.A.toarray()
    # The next cycle linearises around a configuration 5 mrad away.
    qp2, x0 = _linearised_at(model, ref, win, pp.Q_HOME + 5e-3)
    solver.qp = qp2
    assert not np.allclose(qp2.Ax, solver._Af)  # the elbow rows moved
    y0 = np.random.default_rng(0).normal(size=qp2.m)
    q_f, l_f, u_f = solver._corrected_vectors(x0, y0)
    P, A = _full(qp2.P), qp2.A.toarray()
    np.testing.assert_allclose(P_f @ x0 + q_f + A_f.T @ y0, P @ x0 + qp2.qvec + A.T @ y0,
                               rtol=1e-9, atol=1e-9)
    fin_l, fin_u = qp2.l > -1e19, qp2.u < 1e19
    np.testing.assert_allclose((A_f @ x0 - l_f)[fin_l], (A @ x0 - qp2.l)[fin_l], atol=1e-10)
    np.testing.assert_allclose((A_f @ x0 - u_f)[fin_u], (A @ x0 - qp2.u)[fin_u], atol=1e-10)


def test_reuse_only_for_small_drift_without_force_control():
    kin = PandaKinematics()
    model = MpicModel(kin)
    ref, win, _ = single_line(kin, pp.Q_HOME, [0.0, 0.1, 0.05],
                              elbow_upper=np.array([INF, INF, 0.7]))
    qp, _ = _linearised_at(model, ref, win, pp.Q_HOME)
    solver = OsqpQpSolver(qp, reuse_max=5)
    solver._Pf, solver._Af, solver._last_ok = qp.Px.copy(), qp.Ax.copy(), True
    qp.Px[qp.P_pos["Hy"]] *= 1.001  # a Jacobian's drift over a cycle
    assert solver._can_reuse(cold=False)
    assert not solver._can_reuse(cold=True)
    solver._age = 5
    assert not solver._can_reuse(cold=False)  # reuse_max reached
    solver._age = 0
    hy = qp.P_pos["Hy"]
    qp.Px[hy[7]] *= 10.0  # a heavier MP's weights reach knot 8
    assert not solver._can_reuse(cold=False)
    qp.Px[hy[7]] /= 10.0
    qp.Ax[qp.A_pos["G"][30]] = 1e-4  # force control at a late knot
    assert not solver._can_reuse(cold=False)


def test_a_reaction_window_starts_cold_and_the_tasks_own_events_stay_warm():
    """The duals of the task's MPs are no warm start for a reaction MP with its own path (the
    3.5 mm plug's press-through spiral failed from them); the sequencer's own events (a new
    epoch on the same MP tuple) and the return to the task keep them."""
    kin = PandaKinematics()
    model = MpicModel(kin)
    ref, win, _ = single_line(kin, pp.Q_HOME, [0.0, 0.1, 0.05])
    z = np.zeros(NX)
    z[:7] = z[7:14] = pp.Q_HOME
    guess = Trajectory(np.tile(z, (model.cfg.N + 1, 1)), np.zeros((model.cfg.N, NU)))
    sqp = SqpSolver(model)
    assert sqp.solve(MpcProblem(z, ref, win), guess).ok
    assert sqp._y is not None
    sqp._ensure_qp(win.with_changes(epoch=win.epoch + 1))  # an early transition
    assert sqp._y is not None
    reaction = MpWindow(win.boundaries, list(win.mps), reference=ref)  # its own MPs and path
    sqp._ensure_qp(reaction)
    assert sqp._y is None
    assert sqp.solve(MpcProblem(z, ref, reaction), guess).ok
    sqp._ensure_qp(win)  # back to the task's MPs
    assert sqp._y is not None
