"""The exact multiple-shooting NLP of MPIC-PF as a structured Drake ``MathematicalProgram``
(SNOPT / IPOPT; docs/architecture.md §4.3 and §8.6).

The same OCP as the real-time QP of :mod:`mpic_drake.mpc.sqp` (same variables, soft-constraint
groups, slack penalties and per-knot MP choice ``psi``), with the nonlinear model, kinematics
and references instead of their linearisation: the reference the RTI solution is checked
against, and a closed-loop backend of its own.

What Drake sees (:class:`StructuredNlp`, built once per constraint-group pattern and updated in
place every cycle):

* **Bounding boxes** (C++): ``z_0 = z_init``, the ``q_d`` box, the input box, ``sigma >= 0``;
  one ``BoundingBoxConstraint`` whose bounds are set per cycle.
* **Linear rows** (C++): the ``q_d``, ``s``, ``sdot`` rows of the dynamics (constant), and the
  soft rows that are linear in the variables (joint box, progress, force bound; coefficients
  constant, bounds per cycle).
* **Quadratic costs** (C++), one per knot: the inputs' weights ``R``, ``R_s`` of (11), the
  ``q_d`` regularisation and the slacks' quadratic and exact (L1) penalties.
* **Python evaluators per block of knots** (:class:`_DynamicsBlock`, :class:`_CostBlock`): the
  ``q`` and ``F`` rows of the dynamics (``J(q)`` in the force terms), the kinematic soft rows
  (elbow box, TCP box, predicted TCP speed) and the tracking cost (11), each over its own
  variables only, with exact analytic derivatives (the Jacobian's own derivative from
  :meth:`~mpic_drake.robot.kinematics.PandaKinematics.jacobian_derivative`) and a declared
  gradient sparsity. Drake hands each evaluator AutoDiffXd inputs seeded over the block's own
  variables; the evaluator reads the values, computes value and Jacobian with the compiled
  kernels of :mod:`mpic_drake.mpc.compiled` (``nlp_dynamics_kernel``, ``nlp_cost_kernel``;
  the numpy formulas stay as ``value_and_jacobian_numpy``, the reference they are tested
  against) and returns them as AutoDiffXd, chained through the seed. The seed is the diagonal
  of the variable scaling (SNOPT) or the identity (IPOPT): :class:`NlpSolver` declares it
  (:attr:`StructuredNlp.seed_diagonal`), so the n x n seed is not read back from the inputs.

``psi`` of eq. (10) and the speed reference's braking cap are frozen at the progress values of
the warm start (or ``problem.mp_index_s``): ``psi`` is a step in ``s`` and would make the NLP
non-smooth. The RTI freezes them at the same place.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from pydrake.autodiffutils import ExtractGradient, ExtractValue, InitializeAutoDiff
from pydrake.solvers import (
    IpoptSolver,
    MathematicalProgram,
    SnoptSolver,
    SolutionResult,
    SolverOptions,
)

from mpic_drake.mpc.compiled import (
    _NO_TABLES,
    KIN_ELBOW,
    KIN_SPEED,
    KIN_TCP,
    NREF,
    _IdentityCache,
    chain_constants,
    knot_table,
    nlp_cost_kernel,
    nlp_dynamics_kernel,
    reference_tables,
    sample_into,
    warm_up,
)
from mpic_drake.mpc.cost import N_F, N_Q, tracking_cost
from mpic_drake.mpc.linearize import HorizonLinearizer, MpcProblem
from mpic_drake.mpc.ocp import (
    IF,
    IQ,
    IQD,
    IS,
    ISD,
    NF,
    NQ,
    NX,
    KnotData,
    MpicModel,
    Trajectory,
    force_gain_derivative,
    slice_knots,
)
from mpic_drake.mpc.qp import (
    BIG,
    GROUP_ELBOW,
    GROUP_FORCE,
    GROUP_NAMES,
    GROUP_PROGRESS,
    GROUP_Q,
    GROUP_SPEED,
    GROUP_TCP,
    MultipleShootingQp,
    constraint_groups,
    inf_bounds,
    soft_bounds,
)
from mpic_drake.mpc.sqp import SolveResult

KINEMATIC_GROUPS = (GROUP_ELBOW, GROUP_TCP, GROUP_SPEED)
LINEAR_GROUPS = (GROUP_Q, GROUP_PROGRESS, GROUP_FORCE)
# Feasibility (max violation of any row, in the rows' own units) under which a plan that the
# solver stopped on at its iteration or time cap is still used.
FEASIBLE_TOL = 1e-5
# SNOPT's INFO codes of a solve stopped at a cap: iteration limit, major iteration limit
# (SNOPT 7 user's guide, "EXIT 30 -- resource limit error").
SNOPT_CAPPED = (31, 32)
# The optimality tolerance of each solver when NlpOptions.tolerance is None. SNOPT at 1e-5 and
# IPOPT at 1e-2 both kept the bench's plans within +0.5 % (median) of the converged cost; IPOPT's
# limited-memory Hessian leaves its dual infeasibility near 1e-2, so at 1e-5 it ran into its
# iteration cap in every cycle with the same plans (docs/architecture.md §8.6).
DEFAULT_TOLERANCE = {"snopt": 1e-5, "ipopt": 1e-2}
# IPOPT's ``spral_nemin``: the smallest supernode SPRAL keeps without merging it into its parent.
SPRAL_NEMIN = 4


@dataclass
class NlpOptions:
    """Options of the exact NLP backends.

    Attributes:
        tolerance: optimality tolerance (SNOPT ``Major optimality tolerance``, IPOPT ``tol``,
            on its scaled NLP error); None: the solver's :data:`DEFAULT_TOLERANCE`.
        feasibility: SNOPT ``Major feasibility tolerance`` (IPOPT: ``constr_viol_tol``).
        max_iterations: SNOPT major iterations / IPOPT iterations per solve (the cycle's cap).
        time_limit_s: IPOPT ``max_wall_time`` per solve (None: none). Drake's SNOPT (7.4)
            ignores a ``Time limit`` (0.05 s did not shorten a 1.4 s solve), so SNOPT's cycle
            is bounded by ``max_iterations`` alone.
        knots_per_block: knots per Python evaluator (1: one evaluator per knot).
        hessian: SNOPT ``Hessian limited memory`` (``"limited"``) or ``full memory``.
        hessian_updates: SNOPT ``Hessian updates`` (None: SNOPT's default, 10 with the
            limited-memory Hessian).
        scaling: scale each variable by ``1 / sqrt(H_ii)`` of the Gauss-Newton Hessian at the
            warm start, clipped to ``scaling_range`` (SNOPT: Drake's ``SetVariableScaling``;
            IPOPT: in the program's own variables, :class:`StructuredNlp`).
        qp_solver: SNOPT ``QPSolver``: ``"QN"`` (default), ``"Cholesky"`` or ``"CG"``. With
            ``"Cholesky"`` (SNOPT's default) every major iteration refactorises the reduced
            Hessian over its ~220 superbasic variables from the limited-memory pairs; ``"QN"``
            keeps a quasi-Newton factor of it across the iterations instead, which halved the
            bench's solve time (docs/architecture.md §8.6).
        linear_scaling: IPOPT ``spral_scaling``, the scaling of the KKT matrix by IPOPT's
            linear solver (SPRAL in Drake's build): ``"none"`` (default) or SPRAL's own
            ``"matching"``, ``"mc64"``, ``"auction"``. SPRAL's default matching-based scaling
            took 90 % of a solve's time, about 480 ms per factorisation of a 2400-row system
            (docs/architecture.md §8.6).
    """

    tolerance: float | None = None
    feasibility: float = 1e-7
    max_iterations: int = 100
    time_limit_s: float | None = None
    knots_per_block: int = 5
    hessian: str = "limited"
    scaling: bool = True
    scaling_range: tuple[float, float] = (1e-3, 1e2)
    hessian_updates: int | None = None
    qp_solver: str = "QN"
    linear_scaling: str = "none"

    def __post_init__(self):
        if self.qp_solver not in ("QN", "Cholesky", "CG"):
            raise ValueError("NlpOptions.qp_solver must be 'QN', 'Cholesky' or 'CG', "
                             f"got {self.qp_solver!r}")
        if self.linear_scaling not in ("none", "matching", "mc64", "auction"):
            raise ValueError("NlpOptions.linear_scaling must be 'none', 'matching', 'mc64' or "
                             f"'auction', got {self.linear_scaling!r}")


class NlpSolver:
    """Solves one cycle's NLP with SNOPT or IPOPT, warm-started from the shifted plan.

    Drake's SNOPT and IPOPT interfaces take a primal initial guess only: SNOPT starts cold
    (no basis or multipliers), and Drake's IPOPT asserts that it is not asked for initial
    multipliers (``warm_start_init_point`` cannot be used). IPOPT runs with a limited-memory
    Hessian: Drake gives it no Hessian of the Lagrangian. See docs/architecture.md §8.6.

    A solve that ends on the iteration or time cap with a feasible point (every row within
    :data:`FEASIBLE_TOL`) returns that plan as usable but not converged: the controller's next
    cycle continues from it, as the RTI does from its single step.

    Args:
        model: the §4.3 model.
        solver: ``"snopt"`` or ``"ipopt"``.
        options: :class:`NlpOptions` (default); keyword arguments override its fields.
    """

    def __init__(self, model: MpicModel, solver: str = "snopt",
                 options: NlpOptions | None = None, **overrides):
        if solver not in ("snopt", "ipopt"):
            raise ValueError(f"NlpSolver: solver must be 'snopt' or 'ipopt', got '{solver}'")
        self.model = model
        self.cfg = model.cfg
        self.name = solver
        self.nlp_options = NlpOptions(**{**(options or NlpOptions()).__dict__, **overrides})
        self._solver = SnoptSolver() if solver == "snopt" else IpoptSolver()
        if not self._solver.available():
            raise RuntimeError(f"NlpSolver: {solver} is not available in this Drake build")
        self.options = self._solver_options()
        self._programs: dict[tuple[int, ...], StructuredNlp] = {}
        self.last_result = None
        self.last_violation = float("nan")  # max constraint violation of the last solve

    def _solver_options(self) -> SolverOptions:
        """The solver's options (SNOPT spec-file names: misspellings pass silently)."""
        o, opts = self.nlp_options, SolverOptions()
        sid = self._solver.solver_id()
        tol = DEFAULT_TOLERANCE[self.name] if o.tolerance is None else float(o.tolerance)
        if self.name == "snopt":
            for name, value in (("Major optimality tolerance", tol),
                                ("Major feasibility tolerance", o.feasibility),
                                ("Minor feasibility tolerance", o.feasibility),
                                ("Major iterations limit", o.max_iterations),
                                ("Iterations limit", 100000),
                                ("Verify level", -1),
                                ("Scale option", 0)):
                opts.SetOption(sid, name, value)
            opts.SetOption(sid, "Hessian full memory" if o.hessian == "full"
                           else "Hessian limited memory", 1)
            if o.hessian_updates is not None:
                opts.SetOption(sid, "Hessian updates", int(o.hessian_updates))
            opts.SetOption(sid, "QPSolver", o.qp_solver)
        else:
            # IPOPT's own warm-start option (warm_start_init_point) needs initial multipliers,
            # which Drake does not pass; a smaller mu_init and bound_push measured worse
            # (docs/architecture.md §8.6). The "acceptable" stop ends the slow tail of its
            # limited-memory Hessian.
            for name, value in (("tol", tol), ("constr_viol_tol", o.feasibility),
                                ("acceptable_tol", 10.0 * tol), ("acceptable_iter", 3),
                                ("max_iter", o.max_iterations), ("print_level", 0),
                                ("mu_strategy", "adaptive"),
                                ("spral_scaling", o.linear_scaling),
                                # SPRAL's supernode amalgamation (default 32): smaller
                                # supernodes halved the factorisation of these sparse KKT
                                # systems, with the same iterates (docs/architecture.md §8.6).
                                ("spral_nemin", SPRAL_NEMIN)):
                opts.SetOption(sid, name, value)
            if o.time_limit_s is not None:
                opts.SetOption(sid, "max_wall_time", float(o.time_limit_s))
        return opts

    def program_for(self, groups: tuple[int, ...]) -> StructuredNlp:
        """The structured program of a constraint-group pattern, built on first use."""
        if groups not in self._programs:
            o = self.nlp_options
            self._programs[groups] = StructuredNlp(
                self.model, groups, o.knots_per_block,
                scaling_range=o.scaling_range if o.scaling else None,
                scaling_mode="drake" if self.name == "snopt" else "program")
        return self._programs[groups]

    def solve(self, problem: MpcProblem, guess: Trajectory, state=None) -> SolveResult:
        """Updates the program of ``problem`` in place and solves it from ``guess``
        (``state`` unused: Drake's NLP solvers take no dual or basis warm start)."""
        t0 = time.perf_counter()
        nlp = self.program_for(constraint_groups(problem.window))
        x0 = nlp.update(problem, guess)
        # Drake's SNOPT seeds each binding's variables with their scaling, its IPOPT with the
        # identity (solvers/snopt_solver.cc, ipopt_solver_internal.cc).
        nlp.seed_diagonal = nlp.scales.copy() if self.name == "snopt" else np.ones(nlp.qp.n)
        result = self._solver.Solve(nlp.prog, x0 / nlp.var_scale, self.options)
        self.last_result = result
        xs = result.GetSolution(nlp.x) * nlp.var_scale
        finite = bool(np.all(np.isfinite(xs)))
        violation = nlp.max_violation(xs) if finite else float("inf")
        self.last_violation = violation
        converged = bool(result.is_success()) and finite
        capped = result.get_solution_result() == SolutionResult.kIterationLimit or (
            self.name == "snopt" and result.get_solver_details().info in SNOPT_CAPPED)
        ok = finite and (converged or violation <= FEASIBLE_TOL)
        status = str(result.get_solution_result()).split(".")[-1]
        if not converged and ok:
            status += " (feasible)" if not capped else " (cap, feasible)"
        return SolveResult(traj=nlp.qp.unpack(xs), ok=ok, converged=converged,
                           qp_iterations=nlp.evaluations(),
                           sqp_iterations=1, cost=float(result.get_optimal_cost()),
                           solve_time_ms=1e3 * (time.perf_counter() - t0), status=status,
                           max_slack=float(np.max(xs[nlp.qp.nz + nlp.qp.nw:], initial=0.0)),
                           qp_converged=converged)


class StructuredNlp:
    """The NLP of one constraint-group pattern as a Drake program, built once, updated per
    cycle (see the module docstring for what is evaluated where).

    Variables: the layout of :class:`~mpic_drake.mpc.qp.MultipleShootingQp`,
    ``x = [z_0..z_N, w_0..w_{N-1}, sigma_1..sigma_N]``.

    Args:
        model: the §4.3 model.
        groups: the soft-constraint groups (:func:`~mpic_drake.mpc.qp.constraint_groups`).
        knots_per_block: knots per Python evaluator.
        scaling_range: the clip of the variable scaling (:meth:`_set_scaling`; None: none).
        scaling_mode: ``"drake"``: the scaling is Drake's ``SetVariableScaling`` (SNOPT);
            ``"program"``: the program's own variables are the scaled ones,
            ``x = var_scale * x_program``, with the scaling folded into the boxes, the linear
            rows, the quadratic costs and the evaluators (IPOPT, for which Drake implements no
            variable scaling).
    """

    def __init__(self, model: MpicModel, groups: tuple[int, ...], knots_per_block: int = 5,
                 scaling_range: tuple[float, float] | None = (1e-3, 1e2),
                 scaling_mode: str = "drake"):
        if knots_per_block < 1:
            raise ValueError(f"knots_per_block must be >= 1, got {knots_per_block}")
        if scaling_mode not in ("drake", "program"):
            raise ValueError(f"scaling_mode must be 'drake' or 'program', got {scaling_mode!r}")
        self.scaling_mode = scaling_mode
        self.model, self.cfg, self.groups = model, model.cfg, tuple(groups)
        self.qp = qp = MultipleShootingQp(model, self.groups)
        N = self.N = self.cfg.N
        self.prog = MathematicalProgram()
        self.x = self.prog.NewContinuousVariables(qp.n, "x")
        self.params: _CycleParameters | None = None
        self.scaling_range = scaling_range
        self._linearizer = HorizonLinearizer(model)
        self._ref_tables = _IdentityCache()
        # The diagonal of the seed Drake's solver gives the evaluators (x's derivatives): the
        # variable scaling for SNOPT, the identity for IPOPT (set by NlpSolver); None: unknown,
        # read from the inputs.
        self.seed_diagonal: np.ndarray | None = None
        warm_up()
        self.scales = np.ones(qp.n)
        self._ones = np.ones(qp.n)
        ng = len(self.groups)
        self.slack_of = {g: (qp.slack_cols[:, j], qp.slack_cols[:, ng + j])
                         for j, g in enumerate(self.groups)}
        self._box = self.prog.AddBoundingBoxConstraint(np.full(qp.n, -np.inf),
                                                       np.full(qp.n, np.inf), self.x)
        self._add_linear_dynamics()
        self._add_linear_soft_rows()
        self._add_quadratic_costs()
        edges = list(range(0, N, knots_per_block)) + [N]
        self.blocks = [_DynamicsBlock(self, k0, k1) for k0, k1 in zip(edges[:-1], edges[1:],
                                                                       strict=True)]
        self.cost_blocks = [_CostBlock(self, k0, k1) for k0, k1 in zip(edges[:-1], edges[1:],
                                                                        strict=True)]
        for b in self.blocks:
            binding = self.prog.AddConstraint(b.evaluate, np.zeros(b.m), np.zeros(b.m),
                                              self.x[b.cols])
            binding.evaluator().SetGradientSparsityPattern(b.sparsity())
            b.binding = binding
        for c in self.cost_blocks:
            self.prog.AddCost(c.evaluate, self.x[c.cols])

    @property
    def var_scale(self) -> np.ndarray:
        """``x = var_scale * (the program's variables)``: the variable scaling in
        ``scaling_mode`` ``"program"``, ones otherwise (Drake applies SNOPT's)."""
        return self.scales if self.scaling_mode == "program" else self._ones

    # Construction ------------------------------------------------------------------------------

    def _add_linear_dynamics(self) -> None:
        """``q_d+ = q_d + h qdot_d``, ``s+ = s + h sdot + h^2/2 sddot``, ``sdot+ = sdot + h sddot``:
        the dynamics rows with constant coefficients (the QP's, ocp.py)."""
        qp, h = self.qp, self.model.h
        rows, cols, vals = [], [], []
        r = 0
        for k in range(self.N):
            z0, z1, w = qp.z_cols[k], qp.z_cols[k + 1], qp.w_cols[k]
            for i in range(NQ):
                rows += [r, r, r]
                cols += [z1[7 + i], z0[7 + i], w[i]]
                vals += [1.0, -1.0, -h]
                r += 1
            rows += [r] * 4
            cols += [z1[IS], z0[IS], z0[ISD], w[NQ]]
            vals += [1.0, -1.0, -h, -0.5 * h * h]
            r += 1
            rows += [r] * 3
            cols += [z1[ISD], z0[ISD], w[NQ]]
            vals += [1.0, -1.0, -h]
            r += 1
        self._A_dyn = sp.csc_matrix((vals, (rows, cols)), shape=(r, qp.n))
        self._dyn = self.prog.AddLinearEqualityConstraint(self._A_dyn, np.zeros(r), self.x)

    def _add_linear_soft_rows(self) -> None:
        """``c - sigma^+ + sigma^- in [lower, upper]`` for the groups linear in the variables."""
        qp = self.qp
        self._lin_groups = [g for g in self.groups if g in LINEAR_GROUPS]
        rows, cols, vals = [], [], []
        r = 0
        self._lin_rows = {}
        for g in self._lin_groups:
            start = r
            for k in range(self.N):
                z1 = qp.z_cols[k + 1]
                bounded = (z1[IQ] if g == GROUP_Q else z1[IS:ISD + 1] if g == GROUP_PROGRESS
                           else z1[IF])  # the columns of the bounded quantity
                sp_, sm = self.slack_of[g][0][k], self.slack_of[g][1][k]
                for c in bounded:
                    rows += [r, r, r]
                    cols += [int(c), int(sp_), int(sm)]
                    vals += [1.0, -1.0, 1.0]
                    r += 1
            self._lin_rows[g] = np.arange(start, r).reshape(self.N, -1)
        self._lin = None
        if r:
            self._A_lin = sp.csc_matrix((vals, (rows, cols)), shape=(r, qp.n))
            self._lin = self.prog.AddLinearConstraint(self._A_lin, np.full(r, -np.inf),
                                                      np.full(r, np.inf), self.x)
        self._lin_m = r

    def _add_quadratic_costs(self) -> None:
        """Per knot k = 1..N: ``1/2 |w_{k-1}|^2_{R_w} + 1/2 qd_reg |q_d,k|^2`` and the slack
        penalties of knot k, with the inputs' weights set per cycle."""
        qp, cfg = self.qp, self.cfg
        lin = np.array([cfg.slack_penalty[GROUP_NAMES[g]][0] for g in self.groups] * 2)
        quad = np.array([cfg.slack_penalty[GROUP_NAMES[g]][1] for g in self.groups] * 2)
        self._qcosts, self._qcols = [], []
        for k in range(self.N):
            cols = np.concatenate([qp.z_cols[k + 1, IQD], qp.w_cols[k], qp.slack_cols[k]])
            self._qcols.append(cols)
            diag = np.concatenate([np.full(NQ, cfg.qd_reg), np.zeros(qp.w_cols.shape[1]), quad])
            b = np.concatenate([np.zeros(NQ + qp.w_cols.shape[1]), lin])
            self._qcosts.append(self.prog.AddQuadraticCost(np.diag(diag), b, self.x[cols],
                                                           is_convex=True))
        self._qdiag_base = [np.diag(c.evaluator().Q()).copy() for c in self._qcosts]
        self._qb = [c.evaluator().b().copy() for c in self._qcosts]

    # Every cycle -------------------------------------------------------------------------------

    def update(self, problem: MpcProblem, guess: Trajectory) -> np.ndarray:
        """Writes one cycle's parameters and bounds into the program; returns the initial
        guess (``guess`` with ``z_0`` the measured state, slacks at their feasible minimum)."""
        qp, N = self.qp, self.N
        guess = guess.copy()
        guess.z[0] = problem.z_init
        s_sel = (guess.z[:, IS].copy() if problem.mp_index_s is None
                 else np.asarray(problem.mp_index_s, dtype=float))
        kd = KnotData.from_window(problem.window, s_sel)
        kd0, kd1 = slice_knots(kd, slice(0, -1)), slice_knots(kd, slice(1, None))
        self.params = _CycleParameters(
            reference=problem.reference, kd=kd, s_sel=s_sel, kd0=kd0, kd1=kd1,
            S0=np.ascontiguousarray(kd0.S, dtype=float),
            K_e0=np.ascontiguousarray(kd0.K_e, dtype=float),
            a0=np.ascontiguousarray(kd0.active, dtype=float),
            kd1_table=knot_table(kd1), s_sel1=np.ascontiguousarray(s_sel[1:], dtype=float),
            ref_tables=self._ref_tables.get(problem.reference, reference_tables))
        self._set_model_constants()
        if self.scaling_range is not None:
            self._set_scaling(problem, guess, s_sel)
        d = self.var_scale
        now, nxt = slice(0, -1), slice(1, None)
        # Bounding boxes.
        lb = np.full(qp.n, -np.inf)
        ub = np.full(qp.n, np.inf)
        lb[qp.z_cols[0]] = ub[qp.z_cols[0]] = problem.z_init
        lb[qp.z_cols[1:, IQD]] = kd.q_min[nxt]
        ub[qp.z_cols[1:, IQD]] = kd.q_max[nxt]
        w_max = np.concatenate([kd.qdot_d_max[now], kd.sddot_max[now][:, None]], axis=1)
        lb[qp.w_cols], ub[qp.w_cols] = -w_max, w_max
        lb[qp.slack_cols] = 0.0
        self._box.evaluator().set_bounds(lb / d, ub / d)
        self._lb, self._ub = lb, ub
        # Linear soft rows.
        if self._lin is not None:
            lo, up = np.empty(self._lin_m), np.empty(self._lin_m)
            for g in self._lin_groups:
                lower, upper = soft_bounds(g, kd, N)
                lo[self._lin_rows[g]], up[self._lin_rows[g]] = lower, upper
            self._lin.evaluator().set_bounds(inf_bounds(np.maximum(lo, -BIG)),
                                             inf_bounds(np.minimum(up, BIG)))
        # Input weights.
        R_w = self.params.kd0.input_weights()
        for k, c in enumerate(self._qcosts):
            diag = self._qdiag_base[k].copy()
            diag[NQ:NQ + R_w.shape[1]] = R_w[k]
            dk = d[self._qcols[k]]
            c.evaluator().UpdateCoefficients(np.diag(diag * dk * dk), self._qb[k] * dk, 0.0,
                                             is_convex=True)
        # Nonlinear rows' bounds.
        for b in self.blocks:
            lower, upper = b.bounds(kd)
            b.binding.evaluator().set_bounds(lower, upper)
        for c in self.cost_blocks:
            c.gradient_calls = 0
        x0 = qp.pack(guess)
        x0[qp.slack_cols] = self._feasible_slacks(x0)
        return np.clip(x0, lb, ub)

    def _set_model_constants(self) -> None:
        """The numbers the compiled evaluators read from the model (read every cycle, as the
        numpy evaluators do: :meth:`MpicModel.set_step` may change ``h``)."""
        model, cfg = self.model, self.cfg
        self.chain = chain_constants(model.kin)
        self.dyn_par = np.array([model.h, cfg.pinv_damping], dtype=float)
        self.dyn_vec = np.ascontiguousarray(np.stack([
            np.broadcast_to(np.asarray(a, dtype=float), (NQ,))
            for a in (cfg.kp, model.gamma, model.D_inv, model.K_D, model.phi)]))
        self.cost_par = np.array([N_Q, N_F, cfg.s_final, cfg.huber_delta, cfg.sdot_brake],
                                 dtype=float)

    def _set_scaling(self, problem: MpcProblem, guess: Trajectory, s_sel: np.ndarray) -> None:
        """Scales each variable by ``1 / sqrt(H_ii)`` of the Gauss-Newton Hessian of the cost
        at the warm start (the RTI's QP, :mod:`~mpic_drake.mpc.qp`), clipped to
        ``scaling_range``: the quasi-Newton Hessian then starts near the problem's curvature,
        whose diagonal spans 1e-8 (``q_d``) to 1e4 (slacks). SNOPT converged a frozen cycle in
        26 evaluations with it and stopped at its 60-iteration cap without
        (docs/architecture.md §8.6)."""
        qp = self.qp
        frozen = MpcProblem(problem.z_init, problem.reference, problem.window, s_sel)
        qp.fill(self._linearizer.linearize(frozen, guess), problem.z_init)
        d = np.zeros(qp.n)
        d[qp.P_diag_cols] = qp.Px[qp.P_diag_pos]
        lo, hi = self.scaling_range
        scales = np.clip(1.0 / np.sqrt(np.maximum(d, 1e-300)), lo, hi)
        changed = np.flatnonzero(np.abs(np.log(scales / self.scales)) > np.log(1.5))
        self.scales[changed] = scales[changed]
        if self.scaling_mode == "drake":
            for i in changed:
                self.prog.SetVariableScaling(self.x[i], float(scales[i]))
        elif len(changed):
            # The linear rows in the program's variables: A diag(var_scale) (the boxes and
            # the quadratic costs are written with it every cycle).
            D = sp.diags(self.scales)
            self._dyn.evaluator().UpdateCoefficients(sp.csc_matrix(self._A_dyn @ D),
                                                     np.zeros(self._A_dyn.shape[0]))
            if self._lin is not None:
                m = self._A_lin.shape[0]
                self._lin.evaluator().UpdateCoefficients(sp.csc_matrix(self._A_lin @ D),
                                                         np.full(m, -np.inf), np.full(m, np.inf))

    def _feasible_slacks(self, x: np.ndarray) -> np.ndarray:
        """(N, n_g) the smallest slacks that make the soft rows of ``x`` hold."""
        out = np.zeros(self.qp.slack_cols.shape)
        p = self.params
        for j, g in enumerate(self.groups):
            val = self._group_values(g, x)
            lower, upper = soft_bounds(g, p.kd, self.N)
            out[:, j] = np.max(np.maximum(val - upper, 0.0), axis=1)
            out[:, len(self.groups) + j] = np.max(np.maximum(lower - val, 0.0), axis=1)
        return out

    def _group_values(self, g: int, x: np.ndarray) -> np.ndarray:
        """(N, rows) the bounded quantity of a soft group at ``x``, slacks excluded."""
        qp, model = self.qp, self.model
        z = x[qp.z_cols]
        if g == GROUP_Q:
            return z[1:, IQ]
        if g == GROUP_PROGRESS:
            return z[1:, IS:ISD + 1]
        if g == GROUP_FORCE:
            return z[1:, IF]
        if g in (GROUP_ELBOW, GROUP_TCP):
            kin = model.kin.evaluate(z[1:, IQ])
            return kin.p_elbow if g == GROUP_ELBOW else kin.p_tcp
        kin = model.kin.evaluate(z[:-1, IQ])
        return _predicted_speed(model, kin.J_tcp, z[:-1], x[qp.w_cols][:, :NQ],
                                self.params.kd0.active)

    def max_violation(self, x: np.ndarray) -> float:
        """The largest violation of any constraint at ``x``: dynamics, boxes, soft rows (with
        their slacks), in the rows' own units."""
        qp, model, p = self.qp, self.model, self.params
        z, w = x[qp.z_cols], x[qp.w_cols]
        kd0 = p.kd0
        dyn = np.abs(z[1:] - model.step(z[:-1], w, kd0.S, kd0.K_e, kd0.active))
        box = np.maximum(self._lb - x, 0.0) + np.maximum(x - self._ub, 0.0)
        worst = [float(dyn.max()), float(box.max())]
        slack = x[qp.slack_cols]
        ng = len(self.groups)
        for j, g in enumerate(self.groups):
            val = self._group_values(g, x) - slack[:, j:j + 1] + slack[:, ng + j:ng + j + 1]
            lower, upper = soft_bounds(g, p.kd, self.N)
            worst.append(float(np.max(np.maximum(val - upper, 0.0) + np.maximum(lower - val,
                                                                               0.0))))
        return max(worst)

    def evaluations(self) -> int:
        """Gradient evaluations of the NLP's functions in the last solve (Drake reports no
        iteration count for SNOPT or IPOPT)."""
        return self.cost_blocks[0].gradient_calls


@dataclass
class _CycleParameters:
    """What the evaluators read in one cycle: the reference and the MP of every knot."""

    reference: object
    kd: KnotData
    s_sel: np.ndarray
    kd0: KnotData
    kd1: KnotData
    S0: np.ndarray  # (N, 6) kd0.S, contiguous float (the compiled dynamics)
    K_e0: np.ndarray
    a0: np.ndarray  # (N,) kd0.active as float
    kd1_table: np.ndarray  # (N, NKD) kd1 as the compiled cost reads it
    s_sel1: np.ndarray  # (N,) s_sel of knots 1..N
    ref_tables: object  # compiled.reference_tables of the reference, or None


def _predicted_speed(model: MpicModel, J: np.ndarray, z: np.ndarray, qdot_d: np.ndarray,
                     active: np.ndarray) -> np.ndarray:
    """(K, 3) predicted TCP velocity ``J_v qdot`` with ``qdot`` of the model's joint equation
    (the QP's speed rows, :class:`~mpic_drake.mpc.qp.MultipleShootingQp`)."""
    JtF = np.einsum("kri,kr->ki", J, z[:, IF])
    qdot = _joint_rate(model, z[:, IQ], z[:, IQD], JtF, qdot_d, active)
    return np.einsum("kij,kj->ki", J[:, :3], qdot)


def _joint_rate(model: MpicModel, q, q_d, JtF, qdot_d, active) -> np.ndarray:
    """(K, 7) ``qdot = qdot_d + K_D (q_d - q) - a D^-1 J^T F`` of the §4.3 model."""
    return (qdot_d + model.K_D * (q_d - q)
            - np.asarray(active, dtype=float)[:, None] * model.D_inv * JtF)


def _chain(J: np.ndarray, seed: np.ndarray) -> np.ndarray:
    """``J @ seed``: the derivatives with respect to the variables Drake seeded. Drake seeds
    a binding's own variables with the identity, scaled by the program's variable scaling
    (a diagonal); both are applied without a matrix product."""
    n = J.shape[1]
    if seed.shape == (n, n):
        d = np.diagonal(seed)
        if np.count_nonzero(seed) == np.count_nonzero(d):
            return J * d
    return J @ seed


class _Evaluator:
    """A Python evaluator over its own variables ``cols``: Drake calls :meth:`evaluate` with
    floats (value only) or AutoDiffXd (value and derivatives)."""

    cols: np.ndarray
    gradient_calls: int = 0

    def evaluate(self, x):
        """The rows at the program's variables ``x`` (``var_scale`` times them are the
        natural ones, :class:`StructuredNlp`)."""
        scale = self.nlp.scales[self.cols] if self.nlp.scaling_mode == "program" else None
        if x.dtype == object:
            self.gradient_calls += 1
            v = ExtractValue(x).ravel()
            val, J = self._compute(v if scale is None else v * scale)
            if scale is not None:
                J = J * scale  # derivatives with respect to the program's variables
            d = self._seed_diagonal(x)
            J = J * d if d is not None else _chain(J, ExtractGradient(x))
            return self._output(InitializeAutoDiff(val.reshape(-1, 1), J).ravel())
        v = np.asarray(x, dtype=float)
        return self._output(self.value(v if scale is None else v * scale))

    def _seed_diagonal(self, x):
        """The diagonal of Drake's seed of ``x`` where the program knows it
        (:attr:`StructuredNlp.seed_diagonal`; checked on the first and the last entry's
        derivatives), else None (the seed is read with ``ExtractGradient``)."""
        diag = self.nlp.seed_diagonal
        if diag is None:
            return None
        d = diag[self.cols]
        n = len(d)
        for i in (0, n - 1):
            g = x[i].derivatives()
            if g.shape != (n,) or g[i] != d[i] or np.count_nonzero(g) != 1:
                return None
        return d

    @staticmethod
    def _output(y):
        return y

    def value(self, v: np.ndarray):
        return self._compute(v)[0].copy()

    def value_and_jacobian(self, v: np.ndarray):
        """Values and Jacobian at local values ``v`` (compiled; fresh arrays)."""
        val, J = self._compute(v)
        return val.copy(), J.copy()

    def _compute(self, v: np.ndarray):  # pragma: no cover - abstract
        """:meth:`value_and_jacobian` into the evaluator's buffers (overwritten by the next
        call)."""
        raise NotImplementedError


class _DynamicsBlock(_Evaluator):
    """Knots ``k0..k1-1``: the ``q`` and ``F`` rows of the dynamics ``z_{k+1} = F_h(z_k, w_k)``
    and the kinematic soft rows (elbow and TCP box at ``q_{k+1}``, predicted TCP speed at
    knot k), per knot ``[q (7), F (6), elbow (3), tcp (3), speed (3)]`` (present groups only).

    Local variables: ``q``, ``F`` of knots k0..k1, ``q_d``, ``qdot_d`` of knots k0..k1-1 and
    the kinematic groups' slacks of knots k0+1..k1.
    """

    def __init__(self, nlp: StructuredNlp, k0: int, k1: int):
        self.nlp, self.model, self.k0, self.k1 = nlp, nlp.model, k0, k1
        qp = nlp.qp
        self.B = B = k1 - k0
        self.kin_groups = [g for g in nlp.groups if g in KINEMATIC_GROUPS]
        zc, wc = qp.z_cols, qp.w_cols
        parts = {"q": zc[k0:k1 + 1, IQ], "F": zc[k0:k1 + 1, IF], "qd": zc[k0:k1, IQD],
                 "v": wc[k0:k1, :NQ]}
        for g in self.kin_groups:
            sp_, sm = nlp.slack_of[g]
            parts[f"s+{g}"] = sp_[k0:k1, None]
            parts[f"s-{g}"] = sm[k0:k1, None]
        self.cols = np.concatenate([a.ravel() for a in parts.values()])
        self.n = len(self.cols)
        self.loc, off = {}, 0
        for name, a in parts.items():
            self.loc[name] = np.arange(off, off + a.size).reshape(a.shape)
            off += a.size
        self.nr = 13 + 3 * len(self.kin_groups)
        self.m = B * self.nr
        self.binding = None
        kinds = {GROUP_ELBOW: KIN_ELBOW, GROUP_TCP: KIN_TCP, GROUP_SPEED: KIN_SPEED}
        G = len(self.kin_groups)

        def slack(sign):  # (B, G) positions of the kinematic groups' slacks
            if not G:
                return np.zeros((B, 0), dtype=np.int64)
            return np.stack([self.loc[f"{sign}{g}"][:, 0] for g in self.kin_groups], axis=1)

        self._idx = tuple(np.ascontiguousarray(a, dtype=np.int64) for a in (
            self.loc["q"], self.loc["F"], self.loc["qd"], self.loc["v"], slack("s+"),
            slack("s-"), [kinds[g] for g in self.kin_groups]))
        self._val = np.empty((B, self.nr))
        self._jac = np.empty((B, self.nr, self.n))

    def bounds(self, kd: KnotData) -> tuple[np.ndarray, np.ndarray]:
        lo = np.zeros((self.B, self.nr))
        up = np.zeros((self.B, self.nr))
        for j, g in enumerate(self.kin_groups):
            lower, upper = soft_bounds(g, kd, self.nlp.N)
            sl = slice(13 + 3 * j, 16 + 3 * j)
            lo[:, sl] = lower[self.k0:self.k1]
            up[:, sl] = upper[self.k0:self.k1]
        return inf_bounds(np.maximum(lo, -BIG)).ravel(), inf_bounds(np.minimum(up, BIG)).ravel()

    def sparsity(self) -> list[tuple[int, int]]:
        """The structural nonzeros of the block's Jacobian (dense within each pair of a row
        group and a variable group it depends on)."""
        loc, B = self.loc, self.B
        mask = np.zeros((B, self.nr, self.n), dtype=bool)
        b = np.arange(B)[:, None, None]

        def dense(rows, cols):  # rows (r,), cols (B, c)
            mask[b, np.asarray(rows)[None, :, None], cols[:, None, :]] = True

        def diagonal(rows, cols):  # row i with column i of each knot's group
            mask[b[:, :, 0], np.asarray(rows)[None, :], cols] = True

        rq, rF = np.arange(NQ), NQ + np.arange(NF)
        for name in ("qd", "v"):
            diagonal(rq, loc[name])
        diagonal(rq, loc["q"][1:])
        dense(rq, loc["q"][:-1])
        dense(rq, loc["F"][:-1])
        diagonal(rF, loc["F"][1:])
        diagonal(rF, loc["F"][:-1])
        dense(rF, loc["v"])
        dense(rF, loc["q"][:-1])
        for j, g in enumerate(self.kin_groups):
            r3 = 13 + 3 * j + np.arange(3)
            deps = ([loc["q"][1:]] if g in (GROUP_ELBOW, GROUP_TCP)
                    else [loc["v"], loc["qd"], loc["F"][:-1], loc["q"][:-1]])
            for cols in deps + [loc[f"s+{g}"], loc[f"s-{g}"]]:
                dense(r3, cols)
        r, c = np.nonzero(mask.reshape(self.m, self.n))
        return list(zip(r.tolist(), c.tolist(), strict=True))

    def _compute(self, v: np.ndarray):
        """Values (m,) and Jacobian (m, n) at local values ``v``
        (:func:`~mpic_drake.mpc.compiled.nlp_dynamics_kernel`), in the block's buffers."""
        p = self.nlp.params
        sl = slice(self.k0, self.k1)
        nlp_dynamics_kernel(np.ascontiguousarray(v, dtype=float), *self._idx,
                            p.S0[sl], p.K_e0[sl], p.a0[sl], *self.nlp.chain, self.nlp.dyn_par,
                            self.nlp.dyn_vec, self._val, self._jac)
        return self._val.reshape(self.m), self._jac.reshape(self.m, self.n)

    def value_and_jacobian_numpy(self, v: np.ndarray):
        """:meth:`value_and_jacobian` in numpy (the reference the compiled kernel is tested
        against)."""
        kd0 = self.nlp.params.kd0
        sl = slice(self.k0, self.k1)
        val, J = self._evaluate(v, kd0.S[sl], kd0.K_e[sl], kd0.active[sl].astype(float))
        return val.ravel(), J.reshape(self.m, self.n)

    def _evaluate(self, v, S, K_e, a):
        """Values (B, nr) and Jacobian (B, nr, n) of the block's rows at local values ``v``."""
        model, loc, B = self.model, self.loc, self.B
        h, phi = model.h, model.phi
        q, F = v[loc["q"]], v[loc["F"]]
        qd, u = v[loc["qd"]], v[loc["v"]]
        kin = model.kin.evaluate(q)
        J0 = kin.J_tcp[:-1]
        dJ0 = model.kin.jacobian_derivative(slice_knots(kin, slice(0, -1)))  # (B, 7, 6, 7)
        q0, F0, q1, F1 = q[:-1], F[:-1], q[1:], F[1:]
        JtF = np.einsum("kri,kr->ki", J0, F0)
        dJtF = np.einsum("kicr,kc->kri", dJ0, F0)  # (B, 7 rows, 7 joints): d(J^T F)/dq
        cg = model.gamma * model.D_inv  # (7,)
        val = np.empty((B, self.nr))
        Jac = np.zeros((B, self.nr, self.n))
        b = np.arange(B)
        rq = np.arange(NQ)
        # q rows: q_{k+1} - (q_d + h v + phi (q - q_d) - a gamma D^-1 J^T F).
        val[:, :NQ] = q1 - (qd + h * u + phi * (q0 - qd) - a[:, None] * cg * JtF)
        Jac[b[:, None], rq, loc["q"][1:]] = 1.0
        Jq0 = -np.eye(NQ) * phi + a[:, None, None] * cg[None, :, None] * dJtF
        Jac[b[:, None, None], rq[None, :, None], loc["q"][:-1][:, None, :]] = Jq0
        Jac[b[:, None], rq, loc["qd"]] = -(1.0 - phi)
        Jac[b[:, None], rq, loc["v"]] = -h
        JF0 = a[:, None, None] * cg[None, :, None] * np.swapaxes(J0, 1, 2)  # (B, 7, 6)
        Jac[b[:, None, None], rq[None, :, None], loc["F"][:-1][:, None, :]] = JF0
        # F rows: F_{k+1} - (F + h S K_ges(q) J(q) qdot_d).
        rF = NQ + np.arange(NF)
        Jac[b[:, None], rF, loc["F"][1:]] = 1.0
        Jac[b[:, None], rF, loc["F"][:-1]] = -1.0
        if np.any(S):
            KJ, dKJ = force_gain_derivative(J0, dJ0, model.cfg.kp, K_e, S,
                                            model.cfg.pinv_damping)
            KJ, dKJ = h * KJ, h * dKJ
            val[:, rF] = F1 - (F0 + np.einsum("krj,kj->kr", KJ, u))
            Jac[b[:, None, None], rF[None, :, None], loc["v"][:, None, :]] = -KJ
            Jac[b[:, None, None], rF[None, :, None], loc["q"][:-1][:, None, :]] = -np.einsum(
                "kirj,kj->kri", dKJ, u)
        else:
            val[:, rF] = F1 - F0
        # Kinematic soft rows: c - sigma^+ + sigma^-.
        for j, g in enumerate(self.kin_groups):
            r3 = 13 + 3 * j + np.arange(3)
            if g in (GROUP_ELBOW, GROUP_TCP):
                p = kin.p_elbow[1:] if g == GROUP_ELBOW else kin.p_tcp[1:]
                Jp = kin.J_elbow[1:] if g == GROUP_ELBOW else kin.J_tcp[1:, :3]
                val[:, r3] = p
                Jac[b[:, None, None], r3[None, :, None], loc["q"][1:][:, None, :]] = Jp
            else:
                Jv = J0[:, :3]
                qdot = _joint_rate(model, q0, qd, JtF, u, a)
                val[:, r3] = np.einsum("kij,kj->ki", Jv, qdot)
                JvDinv = Jv * model.D_inv  # (B, 3, 7)
                Jac[b[:, None, None], r3[None, :, None], loc["v"][:, None, :]] = Jv
                Jac[b[:, None, None], r3[None, :, None], loc["qd"][:, None, :]] = Jv * model.K_D
                Jac[b[:, None, None], r3[None, :, None], loc["F"][:-1][:, None, :]] = (
                    -a[:, None, None] * JvDinv @ np.swapaxes(J0, 1, 2))
                dq = (np.einsum("kirj,kj->kri", dJ0[:, :, :3], qdot) - Jv * model.K_D
                      - a[:, None, None] * JvDinv @ dJtF)
                Jac[b[:, None, None], r3[None, :, None], loc["q"][:-1][:, None, :]] = dq
            val[:, r3] += -v[loc[f"s+{g}"]] + v[loc[f"s-{g}"]]
            Jac[b[:, None], r3, loc[f"s+{g}"]] = -1.0
            Jac[b[:, None], r3, loc[f"s-{g}"]] = 1.0
        return val, Jac


class _CostBlock(_Evaluator):
    """The tracking cost (11) of knots ``k0+1..k1`` (the inputs' terms are quadratic costs of
    their own), over ``[q, F, s, sdot]`` of those knots, with its exact gradient."""

    @staticmethod
    def _output(y):
        return y[0]  # a cost is a scalar

    def __init__(self, nlp: StructuredNlp, k0: int, k1: int):
        self.nlp, self.model, self.k0, self.k1 = nlp, nlp.model, k0, k1
        zc = nlp.qp.z_cols[k0 + 1:k1 + 1]
        self.local = np.concatenate([np.arange(0, NQ), np.arange(2 * NQ, 2 * NQ + NF),
                                     [IS, ISD]])
        self.cols = zc[:, self.local].ravel()
        self.B = k1 - k0
        self._ref = np.empty((self.B, NREF))
        self._has = np.empty((self.B, 3))
        self._grad = np.empty((self.B, len(self.local)))

    def _compute(self, v: np.ndarray):
        """Value (1,) and gradient (1, n) (:func:`~mpic_drake.mpc.compiled.nlp_cost_kernel`),
        the gradient in the block's buffer."""
        p = self.nlp.params
        sl = slice(self.k0, self.k1)
        t = p.ref_tables
        if t is None:  # a reference without tables: sampled in Python at the knots' s
            s = np.asarray(v, dtype=float).reshape(self.B, -1)[:, NQ + NF]
            sample_into(p.reference, s, self._ref, self._has)
            t, mode = _NO_TABLES, 0
        else:
            mode = 1
        value = nlp_cost_kernel(np.ascontiguousarray(v, dtype=float), p.kd1_table[sl],
                                p.s_sel1[sl], mode, t.boundaries, t.rows, t.grid, t.inv_span,
                                t.has, t.offsets, self._ref, self._has, *self.nlp.chain,
                                self.nlp.cost_par, self._grad)
        return np.array([value]), self._grad.reshape(1, -1)

    def value_and_jacobian_numpy(self, v: np.ndarray):
        """:meth:`value_and_jacobian` in numpy (the reference of the compiled kernel)."""
        p, cfg = self.nlp.params, self.model.cfg
        B = self.B
        z = np.zeros((B, NX))  # full states, q_d unused
        z[:, self.local] = v.reshape(B, -1)
        sl = slice(self.k0, self.k1)
        kin = self.model.kin.evaluate(z[:, IQ])
        kd1 = slice_knots(p.kd1, sl)
        cd = tracking_cost(cfg, z, kin, p.reference, kd1, p.s_sel[1:][sl])
        gy = np.einsum("kri,kr->ki", cd.Jr, cd.W * cd.r)  # over y = [q, F, s]
        g = np.empty((B, len(self.local)))
        g[:, :NQ] = gy[:, :NQ]
        g[:, NQ:NQ + NF] = gy[:, NQ:NQ + NF]
        g[:, NQ + NF] = gy[:, NQ + NF] + cd.s_grad
        g[:, NQ + NF + 1] = cd.sd_w * (z[:, ISD] - cd.sd_ref)
        return np.array([cd.value.sum()]), g.reshape(1, -1)
