"""The real-time QP path against the exact NLP (SNOPT through Drake) on a frozen problem."""

import numpy as np
import pytest
from pydrake.solvers import SnoptSolver

from mpic_drake.messages import INF
from mpic_drake.mpc.backends import make_solver
from mpic_drake.mpc.cost import plan_cost
from mpic_drake.mpc.linearize import MpcProblem
from mpic_drake.mpc.nlp import NlpOptions
from mpic_drake.mpc.ocp import IS, NU, NX, MpicModel, OcpConfig, Trajectory
from mpic_drake.mpc.osqp_workspace import OsqpQpSolver, OsqpSettings
from mpic_drake.mpc.problems import single_line
from mpic_drake.mpc.qp import constraint_groups
from mpic_drake.mpc.sqp import SqpSolver
from mpic_drake.robot import panda_params as pp
from mpic_drake.robot.kinematics import PandaKinematics


def _frozen(config=None):
    """A problem 0.3 s into a line with an elbow bound and a TCP speed bound, psi frozen."""
    kin = PandaKinematics()
    q0 = pp.Q_HOME
    ref, win, _ = single_line(kin, q0, [0.0, 0.15, 0.05],
                              elbow_upper=np.array([INF, INF, 0.655]), tcp_speed_max=0.3)
    model = MpicModel(kin, config)
    rti = SqpSolver(model)
    z = np.zeros(NX)
    z[:7] = z[7:14] = q0
    guess = Trajectory(np.tile(z, (model.cfg.N + 1, 1)), np.zeros((model.cfg.N, NU)))
    state = None
    for step in range(30):
        res = rti.solve(MpcProblem(z.copy(), ref, win), guess, 5 if step == 0 else 1,
                        state=state)
        state = res.state
        z = res.traj.shifted(0.01, model.h).z[0]  # the model itself as the plant
        guess = res.traj.shifted(0.01, model.h, z)
    return model, MpcProblem(z.copy(), ref, win, guess.z[:, IS].copy()), guess


def _converged_rti(model, problem, guess):
    tight = SqpSolver(model, lambda qp: OsqpQpSolver(qp, OsqpSettings(
        eps_abs=1e-7, eps_rel=1e-7, max_iter=20000, polish=True)))
    return tight.solve(problem, guess, max_sqp_iter=10, tol=1e-6)


@pytest.fixture(scope="module")
def frozen_problem():
    return _frozen()


def test_rti_converged_and_snopt_agree_on_the_cost(frozen_problem):
    """SNOPT through the structured program reaches the KKT point of the frozen cycle: its
    cost is that of the RTI iterated to convergence, its plan feasible."""
    if not SnoptSolver().available():
        pytest.skip("SNOPT not in this Drake build")
    model, problem, guess = frozen_problem
    r_rti = _converged_rti(model, problem, guess)
    snopt = make_solver("snopt", model, tolerance=1e-6)
    r_nlp = snopt.solve(problem, guess)
    assert r_rti.ok and r_nlp.ok and r_nlp.converged, r_nlp.status
    assert snopt.last_violation < 1e-6
    cost = lambda traj: plan_cost(model.cfg, model, traj, problem.reference,  # noqa: E731
                                  problem.window, problem.mp_index_s)
    assert r_nlp.cost == pytest.approx(r_rti.cost, rel=0.005)
    assert cost(r_nlp.traj) == pytest.approx(cost(r_rti.traj), rel=0.005)
    # The elbow starts above its bound (soft constraint) at the top of its self-motion circle,
    # where it cannot drop fast without moving the TCP; both plans bring it down alike.
    el_rti = model.kin.evaluate(r_rti.traj.z[:, :7]).p_elbow[:, 2]
    el_nlp = model.kin.evaluate(r_nlp.traj.z[:, :7]).p_elbow[:, 2]
    assert el_rti[0] > 0.655
    np.testing.assert_allclose(el_rti, el_nlp, atol=1e-4)
    assert np.all(np.diff(el_rti) < 0)


def test_ipopt_reaches_the_converged_cost_on_a_short_horizon():
    """IPOPT (limited-memory Hessian through Drake) on the frozen cycle with N = 4, at a tight
    tolerance: a KKT point at the converged RTI's cost."""
    from pydrake.solvers import IpoptSolver

    if not IpoptSolver().available():
        pytest.skip("IPOPT not in this Drake build")
    model, problem, guess = _frozen(OcpConfig(N=4, T=0.05))
    r_rti = _converged_rti(model, problem, guess)
    ipopt = make_solver("ipopt", model, tolerance=1e-6, max_iterations=300)
    r_nlp = ipopt.solve(problem, guess)
    assert r_rti.ok and r_nlp.ok and r_nlp.converged, r_nlp.status
    assert ipopt.last_violation < 1e-6
    assert r_nlp.cost == pytest.approx(r_rti.cost, rel=0.005)


def test_ipopt_at_its_default_tolerance_converges_on_the_full_horizon(frozen_problem):
    """IPOPT with its own default tolerance (1e-2 on its scaled NLP error, the variables
    scaled in the program) on the frozen cycle, N = 40: converged, feasible to 1e-6, within
    0.5 % of the converged RTI's cost."""
    from pydrake.solvers import IpoptSolver

    if not IpoptSolver().available():
        pytest.skip("IPOPT not in this Drake build")
    model, problem, guess = frozen_problem
    r_rti = _converged_rti(model, problem, guess)
    ipopt = make_solver("ipopt", model)
    r_nlp = ipopt.solve(problem, guess)
    assert r_rti.ok and r_nlp.ok and r_nlp.converged, r_nlp.status
    assert ipopt.last_violation < 1e-6
    assert r_nlp.cost == pytest.approx(r_rti.cost, rel=0.005)
    assert ipopt.program_for(constraint_groups(problem.window)).var_scale.max() > 10.0


def test_nlp_rejects_unknown_solver(frozen_problem):
    model = frozen_problem[0]
    with pytest.raises(ValueError, match="'cplex'"):
        make_solver("cplex", model)


# --- the structured NLP's evaluators ----------------------------------------------------------


@pytest.fixture(scope="module")
def force_cycle():
    """A cycle of the standard problem (elbow bound, TCP box and speed bound added) with every
    knot in the force-controlled slide, at a random state near the path, ``psi`` frozen."""
    from mpic_drake.messages import MpWindow
    from mpic_drake.mpc.problems import hybrid_mp, standard_sequence, tcp_pose

    kin = PandaKinematics()
    q0 = np.array([0.0, 0.3, 0.0, -2.0, 0.0, 2.3, np.pi / 4])
    p0, _ = tcp_pose(kin, q0)
    ref, _, _ = standard_sequence(kin, q0, p0[2] - 0.08)
    slide = hybrid_mp("slide", 0.0, 1.0, K_e=5e4, elbow_upper=np.array([INF, INF, 0.6]),
                      tcp_lower=np.array([-INF, -INF, 0.0]), tcp_speed_max=0.2)
    window = MpWindow([0.0, 1.0], [slide])
    model = MpicModel(kin)
    rng = np.random.default_rng(3)
    N = model.cfg.N
    z = np.zeros((N + 1, NX))
    z[:, :7] = q0 + 0.05 * rng.standard_normal((N + 1, 7))
    z[:, 7:14] = z[:, :7] + 0.01 * rng.standard_normal((N + 1, 7))
    z[:, 14:20] = [0.0, 0.0, -5.0, 0.0, 0.0, 0.0] + rng.standard_normal((N + 1, 6))
    z[:, IS] = np.linspace(0.55, 0.7, N + 1)
    z[:, IS + 1] = 0.3
    w = 0.1 * rng.standard_normal((N, NU))
    guess = Trajectory(z, w)
    return model, MpcProblem(z[0].copy(), ref, window, z[:, IS].copy()), guess


def _finite_difference(f, v, eps=1e-6):
    cols = []
    for i in range(len(v)):
        dv = np.zeros_like(v)
        dv[i] = eps
        cols.append((np.atleast_1d(f(v + dv)) - np.atleast_1d(f(v - dv))) / (2 * eps))
    return np.stack(cols, axis=-1)


def test_structured_evaluators_derivatives_match_finite_differences(force_cycle):
    from mpic_drake.mpc.nlp import StructuredNlp
    from mpic_drake.mpc.qp import GROUP_ELBOW, GROUP_SPEED, GROUP_TCP, constraint_groups

    model, problem, guess = force_cycle
    groups = constraint_groups(problem.window)
    assert {GROUP_ELBOW, GROUP_TCP, GROUP_SPEED} <= set(groups)
    nlp = StructuredNlp(model, groups, knots_per_block=3)
    x = nlp.qp.pack(guess)
    x[nlp.qp.slack_cols] = np.random.default_rng(0).uniform(0, 0.1, nlp.qp.slack_cols.shape)
    nlp.update(problem, guess)
    assert nlp.params.kd.active.all()
    for block in (nlp.blocks[0], nlp.blocks[5], nlp.cost_blocks[0], nlp.cost_blocks[-1]):
        v = x[block.cols]
        _, J = block.value_and_jacobian(v)
        fd = _finite_difference(block.value, v)
        scale = max(1.0, np.abs(J).max())
        np.testing.assert_allclose(J, fd.reshape(J.shape), atol=2e-6 * scale)
        assert np.abs(J).max() > 0
    # The declared sparsity covers every nonzero of the Jacobian.
    block = nlp.blocks[2]
    _, J = block.value_and_jacobian(x[block.cols])
    declared = np.zeros(J.shape, dtype=bool)
    for r, c in block.sparsity():
        declared[r, c] = True
    assert not np.any((J != 0) & ~declared)


@pytest.mark.parametrize("knots_per_block", [1, 3])
def test_compiled_evaluators_equal_the_numpy_ones(force_cycle, knots_per_block):
    """The compiled evaluators (mpc/compiled.py) compute the numpy formulas of every block:
    the dynamics rows with their exact q-derivatives (d(J^T F)/dq, d(S K_ges J)/dq) and the
    tracking cost's gradient, with the force model active at every knot."""
    from mpic_drake.mpc.nlp import StructuredNlp
    from mpic_drake.mpc.qp import constraint_groups

    model, problem, guess = force_cycle
    nlp = StructuredNlp(model, constraint_groups(problem.window), knots_per_block)
    x = nlp.qp.pack(guess)
    x[nlp.qp.slack_cols] = np.random.default_rng(1).uniform(0, 0.1, nlp.qp.slack_cols.shape)
    nlp.update(problem, guess)
    for block in nlp.blocks + nlp.cost_blocks:
        v = x[block.cols]
        val, J = block.value_and_jacobian(v)
        val_np, J_np = block.value_and_jacobian_numpy(v)
        np.testing.assert_allclose(val, val_np, rtol=1e-10, atol=1e-10 * np.abs(val_np).max())
        np.testing.assert_allclose(J, J_np, rtol=0, atol=1e-10 * max(1.0, np.abs(J_np).max()))


def test_evaluators_known_seed_equals_the_read_seed(force_cycle):
    """With the seed's diagonal known (SNOPT: the variable scaling), an evaluator returns the
    derivatives it returns when it reads the seed from its AutoDiffXd inputs; a seed other
    than the declared one is read, not assumed."""
    from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff

    from mpic_drake.mpc.nlp import StructuredNlp
    from mpic_drake.mpc.qp import constraint_groups

    model, problem, guess = force_cycle
    nlp = StructuredNlp(model, constraint_groups(problem.window), knots_per_block=2)
    x = nlp.update(problem, guess)
    scales = np.random.default_rng(2).uniform(0.1, 10.0, nlp.qp.n)
    for block in (nlp.blocks[1], nlp.cost_blocks[1]):
        d = scales[block.cols]
        xa = InitializeAutoDiff(x[block.cols] / d, np.diag(d)).ravel()
        nlp.seed_diagonal = None
        read = np.atleast_1d(block.evaluate(xa))
        for declared in (scales, np.ones(nlp.qp.n)):  # the right one, a wrong one
            nlp.seed_diagonal = declared
            known = np.atleast_1d(block.evaluate(xa))
            np.testing.assert_array_equal(ExtractValue(known), ExtractValue(read))
            np.testing.assert_allclose(ExtractGradient(known), ExtractGradient(read),
                                       rtol=1e-14, atol=0)


def test_structured_nlp_values_are_the_models(force_cycle):
    """The dynamics rows vanish on a trajectory of the model itself; the violation measure
    sees a wrong knot."""
    from mpic_drake.mpc.nlp import StructuredNlp
    from mpic_drake.mpc.qp import constraint_groups

    model, problem, guess = force_cycle
    nlp = StructuredNlp(model, constraint_groups(problem.window))
    nlp.update(problem, guess)
    kd0 = nlp.params.kd0
    z = guess.z.copy()
    for k in range(model.cfg.N):
        z[k + 1] = model.step(z[k][None], guess.w[k][None], kd0.S[k:k + 1], kd0.K_e[k:k + 1],
                              kd0.active[k:k + 1])[0]
    x = nlp.qp.pack(Trajectory(z, guess.w))
    for block in nlp.blocks:
        assert np.abs(block.value(x[block.cols]).reshape(block.B, -1)[:, :13]).max() < 1e-12
    x[nlp.qp.slack_cols] = nlp._feasible_slacks(x)
    box = np.clip(x, nlp._lb, nlp._ub)
    assert nlp.max_violation(box) < 1e-9
    box[nlp.qp.z_cols[7, 2]] += 1e-3
    assert nlp.max_violation(box) == pytest.approx(1e-3, rel=1e-6)


@pytest.mark.parametrize("field, value", [("qp_solver", "LU"), ("linear_scaling", "mc77")])
def test_nlp_options_reject_unknown_solver_settings(field, value):
    with pytest.raises(ValueError, match=f"NlpOptions.{field} .*{value}"):
        NlpOptions(**{field: value})


def test_program_scaled_nlp_is_the_natural_one_in_scaled_variables(force_cycle):
    """IPOPT's program (scaling_mode "program", x = var_scale * x_program) evaluates every cost
    and constraint row at x / var_scale as the unscaled program does at x, with gradients
    chained by var_scale."""
    from pydrake.autodiffutils import ExtractGradient, InitializeAutoDiff

    from mpic_drake.mpc.nlp import StructuredNlp

    model, problem, guess = force_cycle
    groups = constraint_groups(problem.window)
    natural = StructuredNlp(model, groups, scaling_range=None)
    scaled = StructuredNlp(model, groups, scaling_mode="program")
    x = natural.update(problem, guess)
    np.testing.assert_array_equal(scaled.update(problem, guess), x)
    d = scaled.var_scale
    assert d.min() < 0.1 and d.max() > 10.0  # the scaling is not the identity
    rng = np.random.default_rng(4)
    x = x + 1e-3 * rng.standard_normal(x.shape)  # off the guess: slacks and rows nonzero
    xt = x / d

    def rows(nlp, bindings, v):
        return [np.atleast_1d(nlp.prog.EvalBinding(b, v)) for b in bindings]

    for get in ("GetAllCosts", "GetAllConstraints"):
        a, b = getattr(natural.prog, get)(), getattr(scaled.prog, get)()
        assert len(a) == len(b) > 0
        for ra, rb, ba in zip(rows(natural, a, x), rows(scaled, b, xt), a, strict=True):
            if ba in natural.prog.bounding_box_constraints():
                continue  # the box's values are the variables themselves
            np.testing.assert_allclose(rb, ra, rtol=1e-9, atol=1e-9)
    lb, ub = scaled._box.evaluator().lower_bound(), scaled._box.evaluator().upper_bound()
    np.testing.assert_allclose(lb * d, natural._box.evaluator().lower_bound(), rtol=1e-12)
    np.testing.assert_allclose(ub * d, natural._box.evaluator().upper_bound(), rtol=1e-12)
    # Gradients of a dynamics block and a cost block: J_scaled = J_natural diag(var_scale).
    scaled.seed_diagonal = natural.seed_diagonal = None
    for bn, bs in ((natural.blocks[2], scaled.blocks[2]),
                   (natural.cost_blocks[1], scaled.cost_blocks[1])):
        ga = ExtractGradient(np.atleast_1d(bn.evaluate(InitializeAutoDiff(x[bn.cols]).ravel())))
        gb = ExtractGradient(np.atleast_1d(bs.evaluate(InitializeAutoDiff(xt[bs.cols]).ravel())))
        np.testing.assert_allclose(gb, ga * d[bs.cols], rtol=1e-9, atol=1e-12)
