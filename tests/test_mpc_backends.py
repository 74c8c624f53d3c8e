"""The MPC backends behind one interface (docs/architecture.md §4.3: one interface, `backend`):
each solves the same problem, the Drake QP solvers match the OSQP workspace, and the OSQP
workspace's factorisation reuse keeps the solution."""

import numpy as np
import pytest

from mpic_drake.messages import INF, MpWindow
from mpic_drake.mpc.backends import BACKENDS, make_solver
from mpic_drake.mpc.cost import plan_cost
from mpic_drake.mpc.drake_qp import DrakeQpSolver
from mpic_drake.mpc.linearize import MpcProblem
from mpic_drake.mpc.ocp import (
    IQ,
    IQD,
    IS,
    IV,
    NU,
    NX,
    MpicModel,
    OcpConfig,
    Trajectory,
)
from mpic_drake.mpc.osqp_workspace import OsqpQpSolver, OsqpSettings, WorkspaceState
from mpic_drake.mpc.problems import hybrid_mp, single_line
from mpic_drake.mpc.sqp import SqpSolver, SqpState
from mpic_drake.robot import panda_params as pp
from mpic_drake.robot.kinematics import PandaKinematics

TIGHT = OsqpSettings(eps_abs=1e-9, eps_rel=1e-9, max_iter=50000, polish=True)


def _rest(q, N):
    """The state resting at ``q`` and a plan that stays there."""
    z = np.zeros(NX)
    z[IQ] = z[IQD] = q
    return z, Trajectory(np.tile(z, (N + 1, 1)), np.zeros((N, NU)))


@pytest.mark.parametrize("backend", BACKENDS)
def test_every_backend_plans_along_the_path_within_the_velocity_bound(backend):
    """From rest each backend plans progress along a line, starting at the measured state,
    with ``|qdot_d|`` within the MP's bound (binding for the exact NLPs) and a lower cost than
    standing still. Four knots keep the NLPs short (they stop at 20 iterations here)."""
    kin = PandaKinematics()
    v_max = 0.05
    ref, win, _ = single_line(kin, pp.Q_HOME, [0.0, 0.1, 0.0], qdot_d_max=np.full(7, v_max))
    model = MpicModel(kin, OcpConfig(N=4, T=0.2))
    z, guess = _rest(pp.Q_HOME, 4)
    options = {"max_iterations": 20} if backend in ("snopt", "ipopt") else {}
    try:
        solver = make_solver(backend, model, **options)
    except RuntimeError as err:  # an NLP solver missing from this Drake build
        pytest.skip(str(err))
    assert solver.name == backend
    res = solver.solve(MpcProblem(z, ref, win), guess)
    if backend not in ("snopt", "ipopt"):
        assert res.ok
    np.testing.assert_allclose(res.traj.z[0], z, atol=1e-6)
    assert np.all(np.diff(res.traj.z[:, IS]) >= -1e-6) and res.traj.z[-1, IS] > 5e-4
    assert np.max(np.abs(res.traj.w[:, IV])) <= v_max + 1e-6
    cost = lambda traj: plan_cost(model.cfg, model, traj, ref, win)  # noqa: E731
    assert cost(res.traj) < cost(guess)


def test_an_unknown_backend_is_refused():
    with pytest.raises(ValueError, match="'cplex'"):
        make_solver("cplex", MpicModel(PandaKinematics()))


@pytest.fixture(scope="module")
def line_qp():
    """The QP of one linearisation (elbow bound active on the way) and its tight solution."""
    kin = PandaKinematics()
    ref, win, _ = single_line(kin, pp.Q_HOME, [0.0, 0.1, 0.05],
                              elbow_upper=np.array([INF, INF, 0.7]))
    model = MpicModel(kin)
    z, guess = _rest(pp.Q_HOME, model.cfg.N)
    sqp = SqpSolver(model)
    qp = sqp.qp_for(win)
    qp.fill(sqp.linearizer.linearize(MpcProblem(z, ref, win), guess), z)
    x0 = qp.pack(guess)
    reference = OsqpQpSolver(qp, TIGHT).solve(x0, None)
    assert reference.ok and reference.converged
    return model, qp, x0, reference


@pytest.mark.parametrize("which", ["osqp", "clarabel"])
def test_drake_solvers_match_the_osqp_workspace(line_qp, which):
    model, qp, x0, reference = line_qp
    res = DrakeQpSolver(qp, which, TIGHT).solve(x0, None)
    assert res.ok
    # Same optimum; the arm's null space is flat up to R, so compare the objective and the
    # TCP path rather than the joint values.
    assert qp.objective(res.x, 0.0) == pytest.approx(qp.objective(reference.x, 0.0), rel=1e-8)
    kin = model.kin
    p = kin.evaluate(qp.unpack(res.x).z[:, IQ]).p_tcp
    p_ref = kin.evaluate(qp.unpack(reference.x).z[:, IQ]).p_tcp
    np.testing.assert_allclose(p, p_ref, atol=2e-5)
    np.testing.assert_allclose(qp.unpack(res.x).z[:, IS:], qp.unpack(reference.x).z[:, IS:],
                               atol=1e-4)


def test_a_capped_unusable_solve_is_continued_by_the_next_one():
    """A QP that needs more iterations than one solve's caps is solved over several calls:
    each continues OSQP's own iterate (the state says the last one is unfinished) instead of
    restarting from the same warm start, which would stay unusable at every call. The QP: the
    PD stores a deflection that drives the TCP at 21 mm/s against a 10 mm/s speed bound (a
    reaction entered at speed); from cold, OSQP needs about 900 iterations."""
    kin = PandaKinematics()
    model = MpicModel(kin)
    ref, win, _ = single_line(kin, pp.Q_HOME, [0.0, 0.05, 0.0], tcp_speed_max=0.01)
    J_v = kin.evaluate(pp.Q_HOME[None]).J_tcp[0, :3]
    z, guess = _rest(pp.Q_HOME, model.cfg.N)
    z[IQD] += np.linalg.pinv(J_v) @ np.array([0.0, 0.0, -0.001])
    guess.z[:] = z
    sqp = SqpSolver(model)
    qp = sqp.qp_for(win)
    qp.fill(sqp.linearizer.linearize(MpcProblem(z, ref, win), guess), z)
    x0 = qp.pack(guess)
    reference = OsqpQpSolver(qp, TIGHT).solve(x0, None)
    capped = OsqpSettings(max_iter=200)

    def solver():
        return OsqpQpSolver(qp, capped, cold_max_iter=200, retry_max_iter=0)

    first = solver().solve(x0, None)
    assert not first.ok and first.state.unfinished and first.iterations == 200
    continued, state, calls = solver(), None, 0
    while calls < 10:
        res = continued.solve(x0, None, state)
        calls += 1
        if res.ok:
            break
        assert res.state.unfinished and res.iterations == 200
        state = res.state
    assert res.ok and not res.state.unfinished and calls > 1
    assert qp.objective(res.x, 0.0) == pytest.approx(qp.objective(reference.x, 0.0), rel=1e-3)


def _full(P):
    """The symmetric matrix of an upper-triangular CSC ``P``."""
    U = P.toarray()
    return U + U.T - np.diag(np.diag(U))


def _linearised_at(model, ref, win, q):
    """A fresh QP filled with the linearisation around a plan resting at ``q``."""
    z, guess = _rest(q, model.cfg.N)
    sqp = SqpSolver(model)
    qp = sqp.qp_for(win)
    qp.fill(sqp.linearizer.linearize(MpcProblem(z, ref, win), guess), z)
    return qp, qp.pack(guess)


def _factorised(qp, age=0, converged=True):
    """A workspace state that factorised ``qp``'s current matrices."""
    return WorkspaceState(P_factorised=qp.Px.copy(), A_factorised=qp.Ax.copy(), age=age,
                          converged=converged, rho=0.1, reused=0, stamp=0)


def test_reused_factorisation_keeps_the_exact_gradient_and_constraint_values():
    """Adjoint correction: on the old matrices P_f, A_f the corrected QP has the exact
    Lagrangian gradient and constraint values at the linearisation point."""
    kin = PandaKinematics()
    model = MpicModel(kin)
    ref, win, _ = single_line(kin, pp.Q_HOME, [0.0, 0.1, 0.05],
                              elbow_upper=np.array([INF, INF, 0.7]))
    qp, _ = _linearised_at(model, ref, win, pp.Q_HOME)
    state = _factorised(qp)
    P_f, A_f = _full(qp.P), qp.A.toarray()
    # The next cycle linearises around a configuration 5 mrad away.
    qp2, x0 = _linearised_at(model, ref, win, pp.Q_HOME + 5e-3)
    assert not np.allclose(qp2.Ax, state.A_factorised)  # the elbow rows moved
    y0 = np.random.default_rng(0).normal(size=qp2.m)
    q_f, l_f, u_f = OsqpQpSolver(qp2).corrected_vectors(state, x0, y0)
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
    state = _factorised(qp)
    qp.Px[qp.P_pos["Hy"]] *= 1.001  # a Jacobian's drift over a cycle
    assert solver.keeps_factorisation(state, cold=False)
    assert not solver.keeps_factorisation(state, cold=True)
    assert not solver.keeps_factorisation(_factorised(qp, converged=False), cold=False)
    assert not solver.keeps_factorisation(_factorised(qp, age=5), cold=False)  # reuse_max
    hy = qp.P_pos["Hy"]
    qp.Px[hy[7]] *= 10.0  # a heavier MP's weights reach knot 8
    assert not solver.keeps_factorisation(state, cold=False)
    qp.Px[hy[7]] /= 10.0
    qp.Ax[qp.A_pos["G"][30]] = 1e-4  # force control at a late knot
    assert not solver.keeps_factorisation(state, cold=False)


def _model_run(model, ref, win, cycles, **osqp_options):
    """``cycles`` RTI cycles with the model itself as the plant; returns the plans, states."""
    sqp = SqpSolver(model, lambda qp: OsqpQpSolver(qp, **osqp_options))
    z, guess = _rest(pp.Q_HOME, model.cfg.N)
    state, plans, states = None, [], []
    for step in range(cycles):
        res = sqp.solve(MpcProblem(z.copy(), ref, win), guess, 5 if step == 0 else 1,
                        state=state)
        assert res.ok
        state = res.state
        plans.append(res.traj)
        states.append(state.qp_state)
        z = res.traj.shifted(0.01, model.h).z[0]
        guess = res.traj.shifted(0.01, model.h, z)
    return plans, states


def test_reusing_the_factorisation_keeps_the_plan_and_skips_it_under_force_control():
    kin = PandaKinematics()
    model = MpicModel(kin)
    ref, win, _ = single_line(kin, pp.Q_HOME, [0.0, 0.1, 0.05],
                              elbow_upper=np.array([INF, INF, 0.7]))
    reused, states = _model_run(model, ref, win, 30, reuse_max=5)
    fresh, fresh_states = _model_run(model, ref, win, 30, reuse_max=0)
    assert states[-1].reused >= 10 and fresh_states[-1].reused == 0
    assert max(st.age for st in states) == 5
    for a, b in zip(reused, fresh, strict=True):
        assert np.max(np.abs(a.z[:, IS] - b.z[:, IS])) < 1e-3
        p_a = kin.evaluate(a.z[:, IQ]).p_tcp
        p_b = kin.evaluate(b.z[:, IQ]).p_tcp
        assert np.max(np.abs(p_a - p_b)) < 1e-3
    force_win = MpWindow([0.0, 1.0], [hybrid_mp("press", 0.0, 1.0)])
    _, force_states = _model_run(model, ref, force_win, 10, reuse_max=5)
    assert all(st.reused == 0 and st.age == 0 for st in force_states)


def test_a_reaction_window_starts_cold_and_the_tasks_own_events_stay_warm():
    """The duals of the task's MPs are no warm start for a reaction MP with its own path; the
    sequencer's own events (a new epoch on the same MP tuple) and the return to the task keep
    them."""
    kin = PandaKinematics()
    model = MpicModel(kin)
    ref, win, _ = single_line(kin, pp.Q_HOME, [0.0, 0.1, 0.05])
    z, guess = _rest(pp.Q_HOME, model.cfg.N)
    sqp = SqpSolver(model)
    res = sqp.solve(MpcProblem(z, ref, win), guess)
    assert res.ok and res.state.duals is not None
    assert res.state.entering(win.with_changes(epoch=win.epoch + 1)).duals is not None
    reaction = MpWindow(win.boundaries, list(win.mps), reference=ref)  # its own MPs and path
    assert res.state.entering(reaction).duals is None
    res = sqp.solve(MpcProblem(z, ref, reaction), guess, state=res.state)
    assert res.ok and res.state.duals is not None
    assert res.state.entering(win).duals is not None  # back to the task's MPs
    # A new constraint kind is a new QP: no duals, a new workspace.
    _, bounded, _ = single_line(kin, pp.Q_HOME, [0.0, 0.1, 0.05], tcp_speed_max=0.1)
    entered = res.state.entering(bounded)
    assert entered.duals is None and entered.qp_state is None
    assert SqpState().entering(win).duals is None
