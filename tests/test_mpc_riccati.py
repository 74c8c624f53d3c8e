"""The Riccati-based ADMM (mpc/riccati.py) solves the multiple-shooting QP that the OSQP
workspace solves: the same optimum on cycles of the standard problem (free motion, the elbow
bound active, the approach, the force-controlled slide, a soft bound that cannot hold), duals
that satisfy the QP's KKT conditions in the QP's own layout, and the standard problem in closed
loop."""

import dataclasses

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from mpic_drake.cli.bench_mpc import ELBOW_Z_MAX, X_FT, run_backend, standard_loop
from mpic_drake.messages import MpWindow
from mpic_drake.mpc.linearize import HorizonLinearizer
from mpic_drake.mpc.ocp import IF, MpicModel
from mpic_drake.mpc.osqp_workspace import OsqpQpSolver, OsqpSettings
from mpic_drake.mpc.qp import (
    GROUP_ELBOW,
    GROUP_FORCE,
    GROUP_SPEED,
    MultipleShootingQp,
    constraint_groups,
)
from mpic_drake.mpc.riccati import AdmmSettings, RiccatiAdmmSolver
from mpic_drake.robot.kinematics import PandaKinematics

# Cycles of the standard problem's run with `rti`: free motion, the elbow bound active, the
# approach, the force-controlled slide.
CYCLES = (5, 200, 350, 500)


@pytest.fixture(scope="module")
def cycles():
    diagram, _, ctrl, _, _ = standard_loop("rti")
    sim = Simulator(diagram)
    sim.Initialize()
    cc = ctrl.GetMyContextFromRoot(sim.get_mutable_context())
    out = {}
    for k in range(max(CYCLES) + 1):
        sim.AdvanceTo((k + 1) * ctrl.period)
        if k in CYCLES:
            problem, guess, _ = ctrl.last_solve(cc)
            out[k] = (problem, guess.copy())
    return out


@pytest.fixture(scope="module")
def model():
    return MpicModel(PandaKinematics(X_FT))


def _filled_qp(model, problem, guess):
    qp = MultipleShootingQp(model, constraint_groups(problem.window))
    traj = guess.copy()
    traj.z[0] = problem.z_init
    hq = HorizonLinearizer(model).linearize(problem, traj)
    qp.fill(hq, problem.z_init)
    return qp, hq, qp.pack(traj)


def _violation(qp, x):
    Ax = qp.A @ x
    return float(np.max(np.maximum(Ax - qp.u, 0.0) + np.maximum(qp.l - Ax, 0.0)))


def _reference(qp, x0):
    """OSQP's workspace solved tightly and polished: the QP's optimum."""
    tight = OsqpSettings(eps_abs=1e-9, eps_rel=1e-9, max_iter=100000, polish=True)
    res = OsqpQpSolver(qp, tight, cold_max_iter=100000, retry_max_iter=0,
                       reuse_max=0).solve(x0, None, None)
    assert res.converged, res.status
    return res


def _tight():
    """Tolerances on the QP's own residuals, as OSQP's reference solve has them."""
    return AdmmSettings(eps_abs=1e-8, eps_rel=1e-8, cold_max_iter=40000, max_iter=40000,
                        max_refactorisations=100, termination="own")


def _compare(qp, hq, x0):
    ref = _reference(qp, x0)
    res = RiccatiAdmmSolver(qp, _tight()).solve(x0, None, None)
    assert res.ok and res.converged, res.status
    f_ref, f = qp.objective(ref.x, hq.const), qp.objective(res.x, hq.const)
    assert abs(f - f_ref) <= 1e-5 * abs(f_ref), (f, f_ref)
    assert _violation(qp, res.x) <= 1e-6
    return ref, res


@pytest.mark.parametrize("k", CYCLES)
def test_the_riccati_admm_reaches_the_qp_optimum_of_osqp(cycles, model, k):
    qp, hq, x0 = _filled_qp(model, *cycles[k])
    _, res = _compare(qp, hq, x0)
    # The iterates keep the dynamics exactly; the clip into the hard boxes moves the inputs
    # by less than the tolerance.
    dyn = qp.rows["dyn"].ravel()
    assert np.max(np.abs((qp.A @ res.x)[dyn])) <= 1e-9
    if k == 200:  # the elbow bound is active there
        assert GROUP_ELBOW in qp.groups
        rows = qp.soft_rows[GROUP_ELBOW].ravel()
        assert np.max((qp.A @ res.x)[rows] - qp.u[rows]) >= -1e-6


def test_a_soft_bound_that_cannot_hold_is_relaxed_as_osqp_does(cycles, model):
    problem, guess = cycles[500]
    assert GROUP_FORCE in constraint_groups(problem.window)
    z = problem.z_init.copy()
    z[IF.start + 2] = -80.0  # pressing with 80 N against the slide's 50 N bound
    problem = type(problem)(z, problem.reference, problem.window, problem.mp_index_s)
    qp, hq, x0 = _filled_qp(model, problem, guess)
    ref, res = _compare(qp, hq, x0)
    assert np.max(qp.slacks(res.x)) > 1.0  # the force slack carries the excess
    assert np.max(qp.slacks(ref.x)) == pytest.approx(np.max(qp.slacks(res.x)), rel=1e-3)


def test_the_duals_satisfy_the_kkt_conditions_in_the_qps_layout(cycles, model):
    qp, hq, x0 = _filled_qp(model, *cycles[350])
    res = RiccatiAdmmSolver(qp, _tight()).solve(x0, None, None)
    P = qp.P + qp.P.T - np.diag(qp.P.diagonal())
    grad = P @ res.x + qp.qvec + qp.A.T @ res.y
    assert np.max(np.abs(grad)) <= 1e-5 * max(1.0, np.max(np.abs(qp.qvec)))
    # Complementarity: a row's dual pushes only against a bound the row sits on.
    Ax = qp.A @ res.x
    free = (Ax > qp.l + 1e-5) & (Ax < qp.u - 1e-5)
    assert np.max(np.abs(res.y[free])) <= 1e-4


def test_a_warm_start_from_the_solution_converges_at_once(cycles, model):
    qp, hq, x0 = _filled_qp(model, *cycles[200])
    solver = RiccatiAdmmSolver(qp, _tight())
    first = solver.solve(x0, None, None)
    again = solver.solve(first.x, first.y, first.state)
    # The split variable restarts at C x (as OSQP's warm start): a few checks, not thousands.
    assert first.iterations > 500
    assert again.converged and again.iterations <= 10 * solver.settings.check_every
    assert np.max(np.abs(again.x - first.x)) <= 1e-4


def test_the_standard_problem_in_closed_loop_with_rti_riccati():
    """As with `rti`: the task completes, the elbow bound holds, the slide presses -5 N."""
    fig = run_backend("rti-riccati", 600, check_every=0, verbose=False)
    assert fig["final_s"] >= 0.999
    assert set(fig["status_counts"]) <= {"solved", "max_iter"}, fig["status_counts"]
    # The elbow row is linearised at every knot (RTI), so the true elbow may pass the bound
    # by the linearisation's error, as with `rti` (0.3 mm on this problem).
    assert fig["elbow_z_max_m"] <= ELBOW_Z_MAX + 5e-4
    assert fig["force_rmse_N_in_slide"] <= 3.5  # rti: 3.18 N


def test_non_finite_qp_data_is_a_failed_solve_not_an_exception(cycles, model):
    qp, hq, x0 = _filled_qp(model, *cycles[5])
    qp.qvec[qp.y_cols[3, 0]] = np.nan  # a linearisation that went wrong
    for fallback in (False, True):  # OSQP, the fallback, fails on it too
        res = RiccatiAdmmSolver(qp, AdmmSettings(osqp_fallback=fallback)).solve(x0, None, None)
        assert not res.ok and not res.converged
    qp, hq, x0 = _filled_qp(model, *cycles[5])
    qp.Px[qp.P_pos["Hw"]] = -1.0  # an input Hessian that is not positive definite
    res = RiccatiAdmmSolver(qp, AdmmSettings(osqp_fallback=False)).solve(x0, None, None)
    assert not res.ok and res.status == "linear step not positive definite"


def _capped(**changes):
    """Settings under which every solve stops at a cap of 10 iterations, unusable."""
    return AdmmSettings(max_iter=10, cold_max_iter=10, retry_max_iter=0, check_every=5,
                        max_primal_residual=0.0, **changes)


def test_an_unusable_iterate_is_solved_again_by_osqp(cycles, model):
    """``osqp_fallback``: what the capped ADMM leaves unusable, the OSQP workspace solves on
    the same QP; its duals then warm-start the next ADMM solve."""
    qp, hq, x0 = _filled_qp(model, *cycles[500])
    res = RiccatiAdmmSolver(qp, _capped(osqp_fallback=True)).solve(x0, None, None)
    assert res.ok and "then OSQP: solved" in res.status, res.status
    # It is the `rti` backend's OSQP solve, warm from the duals the ADMM stopped with.
    stopped = RiccatiAdmmSolver(qp, _capped(osqp_fallback=False)).solve(x0, None, None)
    assert not stopped.ok and stopped.state.resume is not None
    direct = OsqpQpSolver(qp).solve(x0, stopped.state.resume, None)
    assert np.array_equal(res.x, direct.x) and direct.converged
    assert _violation(qp, res.x) <= 1e-3
    assert res.state.resume is None and res.state.fallback is not None
    warm = RiccatiAdmmSolver(qp).solve(x0, res.y, res.state)
    assert warm.converged and warm.iterations <= 50, (warm.status, warm.iterations)


def test_an_unfinished_solve_continues_in_the_next_cycle(cycles, model):
    """Without the fallback, a solve stopped at its cap hands its duals on: the next solve
    that has no duals of its own (the SQP keeps only accepted ones) continues from them
    (shifted by one knot, as for a new cycle), and the iterations add up to a solution
    instead of restarting from zero each cycle."""
    qp, hq, x0 = _filled_qp(model, *cycles[500])
    capped = AdmmSettings(max_iter=25, cold_max_iter=25, retry_max_iter=0,
                          osqp_fallback=False)  # a cold solve of this cycle takes 30
    solver = RiccatiAdmmSolver(qp, capped)
    state, runs = None, []
    for _ in range(30):
        res = solver.solve(x0, None, state)
        state = res.state
        runs.append(res.ok)
        if res.ok:
            break
    assert not runs[0] and runs[-1], runs
    assert state.resume is None
    fresh = RiccatiAdmmSolver(qp, capped)
    assert not fresh.solve(x0, None, None).ok  # each on its own: cold and capped again


def test_the_tcp_speed_rows_of_knot_k_with_the_slacks_of_knot_k_plus_1(cycles, model):
    """The speed group's rows (knot k's state and input, knot k + 1's slacks) live in stage k
    of the layout; with a bound that binds, the optimum is OSQP's."""
    problem, guess = cycles[200]
    win = problem.window
    slow = MpWindow(win.boundaries, [dataclasses.replace(mp, tcp_speed_max=0.02)
                                     for mp in win.mps], win.active, win.epoch)
    problem = type(problem)(problem.z_init, problem.reference, slow, problem.mp_index_s)
    assert GROUP_SPEED in constraint_groups(slow)
    qp, hq, x0 = _filled_qp(model, problem, guess)
    _, res = _compare(qp, hq, x0)
    rows = qp.soft_rows[GROUP_SPEED].ravel()
    assert np.max(np.abs(qp.A @ res.x)[rows]) >= 0.02 - 1e-6  # the bound is active


def test_the_iteration_runs_over_the_nonzeros_of_the_dynamics(cycles, model):
    """The rollout over each knot's nonzeros of [A_k B_k] (riccati._compact) is the dense
    product; free motion has fewer of them than the force-controlled slide (the force model's
    blocks are zero there)."""
    from mpic_drake.mpc import riccati

    counts = {}
    for k in (5, 500):
        qp, _, _ = _filled_qp(model, *cycles[k])
        solver = RiccatiAdmmSolver(qp)
        lay = solver.layout
        lay.gather(qp, solver._data)
        ABv = solver._data["ABv"]
        N, n_ab = ABv.shape
        ab = (np.empty((N, n_ab)), np.empty((N, n_ab), dtype=np.int64),
              np.empty((N, n_ab), dtype=np.int64), np.empty(N, dtype=np.int64),
              np.empty(N, dtype=np.int64))
        riccati._compact(ABv, lay.ab_row, lay.ab_col, lay.n_a, ab)
        counts[k] = int(ab[4][0])
        dense = np.zeros((N, riccati.NX, riccati.NV))
        dense[:, lay.ab_row, lay.ab_col] = ABv
        xi = np.random.default_rng(k).standard_normal((N + 1, lay.nxi))
        for j in range(N):
            expected = dense[j] @ xi[j, :riccati.NV]
            riccati._rollout_step(ab, xi, j)
            np.testing.assert_allclose(xi[j + 1, :riccati.NX], expected, rtol=1e-13,
                                       atol=1e-13)
        val, row, col, cnt_a, cnt = ab
        for j in range(N):  # A_k's entries first, then B_k's, all nonzero
            assert np.all(col[j, :cnt_a[j]] < riccati.NX)
            assert np.all(col[j, cnt_a[j]:cnt[j]] >= riccati.NX)
            assert np.all(val[j, :cnt[j]] != 0.0)
    assert counts[5] < counts[500]
