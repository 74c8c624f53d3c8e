"""The exact multiple-shooting NLP of MPIC-PF as a Drake ``MathematicalProgram`` (SNOPT / IPOPT).

The same OCP as the real-time QP of :mod:`mpic_drake.mpc.sqp` (same variables, soft-constraint
groups, slack penalties and per-knot MP choice), but with the nonlinear model, kinematics and
references instead of their linearisation: the reference the RTI solution is checked against.
"""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp
from pydrake.autodiffutils import AutoDiffXd, ExtractValue, InitializeAutoDiff
from pydrake.solvers import IpoptSolver, MathematicalProgram, SnoptSolver, SolverOptions

from mpic_drake.mpc.cost import tracking_cost
from mpic_drake.mpc.linearize import HorizonLinearizer, MpcProblem, predicted_speed_terms
from mpic_drake.mpc.ocp import (
    IF,
    IQ,
    IQD,
    IS,
    ISD,
    NQ,
    NU,
    NX,
    KnotData,
    MpicModel,
    Trajectory,
    slice_knots,
)
from mpic_drake.mpc.qp import (
    GROUP_ELBOW,
    GROUP_FORCE,
    GROUP_PROGRESS,
    GROUP_Q,
    GROUP_SPEED,
    GROUP_TCP,
    MultipleShootingQp,
    constraint_groups,
    inf_bounds,
)
from mpic_drake.mpc.sqp import SolveResult

_FD_EPS = 1e-6


class NlpSolver:
    """Solves the full NLP of one cycle with SNOPT or IPOPT, warm-started from ``guess``.

    * Decision variables ``x = [z_0..z_N, w_0..w_{N-1}, sigma_1..sigma_N]`` (the QP's
      layout).
    * Cost: the stage cost (11) at knots 1..N and inputs at 0..N-1, one vectorised Python cost
      with its exact gradient (``AutoDiffXd(f, grad)``; Drake seeds the inputs with the
      identity), plus the linear and quadratic slack penalties as Drake costs.
    * Dynamics ``z_{k+1} = F_h(z_k, w_k)`` (the discrete model of :mod:`~mpic_drake.mpc.ocp`)
      and the nonlinear soft rows (elbow box, TCP box, TCP speed ``J_v(q) qdot`` with the
      model's predicted joint velocity ``qdot``, as in the QP) in one vectorised Python
      constraint; its Jacobian is analytic except for the ``q``-columns of the force terms and
      of ``J_v(q) qdot``, which come from central differences over all knots in one batch
      (error ~1e-9). The gradient sparsity is declared.
    * Linear soft rows (joint box, progress, force bound) as one sparse ``LinearConstraint``;
      z_0, the ``q_d`` box, the input box and ``sigma >= 0`` as bounding boxes.
    * ``psi`` of eq. (10) and the speed reference's braking cap are frozen at the progress
      values of the warm start (or ``problem.mp_index_s``): ``psi`` is a step in ``s`` and
      would make the NLP non-smooth. The RTI freezes them at the same place.

    Args:
        model: the §4.3 model.
        solver: ``"snopt"`` or ``"ipopt"``.
        tolerance: optimality tolerance (SNOPT ``Major optimality tolerance``, IPOPT ``tol``).
        max_iterations: major iterations (SNOPT, default 500) / iterations (IPOPT, default
            100: its iterations are slow through Drake's dense AutoDiff gradients).
    """

    def __init__(self, model: MpicModel, solver: str = "snopt", tolerance: float = 1e-5,
                 max_iterations: int | None = None):
        if solver not in ("snopt", "ipopt"):
            raise ValueError(f"NlpSolver: solver must be 'snopt' or 'ipopt', got '{solver}'")
        self.model = model
        self.cfg = model.cfg
        self.name = solver
        self._solver = SnoptSolver() if solver == "snopt" else IpoptSolver()
        if not self._solver.available():
            raise RuntimeError(f"NlpSolver: {solver} is not available in this Drake build")
        self.options = SolverOptions()
        sid = self._solver.solver_id()
        if max_iterations is None:
            max_iterations = 500 if solver == "snopt" else 100
        if solver == "snopt":
            # Spec-file names (misspellings pass silently, docs/architecture.md §4.3).
            self.options.SetOption(sid, "Major optimality tolerance", tolerance)
            self.options.SetOption(sid, "Major feasibility tolerance", 1e-7)
            self.options.SetOption(sid, "Major iterations limit", max_iterations)
            self.options.SetOption(sid, "Iterations limit", 100000)
        else:
            self.options.SetOption(sid, "tol", tolerance)
            self.options.SetOption(sid, "max_iter", max_iterations)
            self.options.SetOption(sid, "print_level", 0)
        self.linearizer = HorizonLinearizer(model)
        self.last_result = None

    # ---------------------------------------------------------------------------------------

    def solve(self, problem: MpcProblem, guess: Trajectory, state=None) -> SolveResult:
        """Builds and solves the NLP of ``problem`` from ``guess`` (``state`` unused: each solve
        builds its program anew, warm-started from ``guess`` only)."""
        t0 = time.perf_counter()
        model = self.model
        guess = guess.copy()
        guess.z[0] = problem.z_init
        s_sel = guess.z[:, IS].copy() if problem.mp_index_s is None else problem.mp_index_s
        frozen = MpcProblem(problem.z_init, problem.reference, problem.window, s_sel)
        groups = constraint_groups(problem.window)
        qp = MultipleShootingQp(model, groups)
        qp.fill(self.linearizer.linearize(frozen, guess), problem.z_init)
        kd = KnotData.from_window(problem.window, s_sel)
        ev = _Evaluator(model, qp, problem.reference, kd, s_sel)

        prog = MathematicalProgram()
        x = prog.NewContinuousVariables(qp.n, "x")
        nzw = qp.nz + qp.nw
        prog.AddCost(ev.cost, x[:nzw])
        sig = x[nzw:]
        l1 = qp.qvec[nzw:]
        l2 = qp.Px[qp.P_pos["Hsl"]].ravel()
        prog.AddLinearCost(l1, 0.0, sig)
        prog.AddQuadraticCost(np.diag(l2), np.zeros(len(sig)), sig, is_convex=True)
        # Bounding boxes: z_0, q_d box, input box, slacks >= 0 (identity rows of the QP).
        lb = np.full(qp.n, -np.inf)
        ub = np.full(qp.n, np.inf)
        for name, cols in (("fix0", qp.z_cols[0]), ("qd_box", qp.z_cols[1:, 7:14]),
                           ("w_box", qp.w_cols), ("slack_pos", qp.slack_cols)):
            rows = qp.rows[name]
            lb[cols.ravel()] = qp.l[rows.ravel()]
            ub[cols.ravel()] = np.minimum(qp.u[rows.ravel()], np.inf)
        ub[qp.slack_cols.ravel()] = np.inf
        prog.AddBoundingBoxConstraint(lb, ub, x)
        # Linear soft rows.
        lin_rows = np.concatenate([qp.soft_rows[g].ravel() for g in groups
                                   if g in (GROUP_Q, GROUP_PROGRESS, GROUP_FORCE)])
        A_lin = qp.A[lin_rows]
        prog.AddLinearConstraint(sp.csc_matrix(A_lin), inf_bounds(qp.l[lin_rows]),
                                 inf_bounds(qp.u[lin_rows]), x)
        # Nonlinear rows: dynamics and the kinematic soft rows.
        c_lb, c_ub = ev.bounds()
        binding = prog.AddConstraint(ev.constraints, c_lb, c_ub, x)
        binding.evaluator().SetGradientSparsityPattern(ev.sparsity())
        x0 = qp.pack(guess)
        prog.SetInitialGuess(x, x0)

        result = self._solver.Solve(prog, x0, self.options)
        self.last_result = result
        xs = result.GetSolution(x)
        ok = bool(result.is_success()) and bool(np.all(np.isfinite(xs)))
        traj = qp.unpack(xs)
        return SolveResult(traj=traj, ok=ok, converged=ok, qp_iterations=0, sqp_iterations=1,
                           cost=float(result.get_optimal_cost()),
                           solve_time_ms=1e3 * (time.perf_counter() - t0),
                           status=str(result.get_solution_result()),
                           max_slack=float(np.max(xs[nzw:], initial=0.0)),
                           qp_converged=ok)


def _predicted_speed(model: MpicModel, J: np.ndarray, z: np.ndarray, w: np.ndarray,
                     active: np.ndarray) -> np.ndarray:
    """(K, 3) predicted TCP velocity ``J_v qdot`` with ``qdot`` of the model's joint equation.

    Args:
        model: the §4.3 model. J: (K, 6, 7) TCP Jacobians at ``z[:, q]``.
        z: (K, 22) states. w: (K, 8) inputs. active: (K,) force control active (``a``).
    """
    JtF = np.einsum("kri,kr->ki", J, z[:, IF])
    qdot = (w[:, :NQ] + model.K_D * (z[:, IQD] - z[:, IQ])
            - np.asarray(active, dtype=float)[:, None] * model.D_inv * JtF)
    return np.einsum("kij,kj->ki", J[:, :3], qdot)


class _QPerturbed:
    """The knots' states with each joint angle moved by +-``_FD_EPS``, as one batch of
    ``2 NQ N`` knots (all + perturbations, then all -), for central differences in ``q``."""

    def __init__(self, zk: np.ndarray, wk: np.ndarray, kd0: KnotData, kin):
        self.N = zk.shape[0]
        eye = np.eye(NQ) * _FD_EPS
        zp = np.repeat(zk[None], NQ, axis=0).copy()  # (7, N, 22)
        zm = zp.copy()
        zp[:, :, IQ] += eye[:, None, :]
        zm[:, :, IQ] -= eye[:, None, :]

        def both(a):
            tiled = np.tile(a, (NQ,) + (1,) * (a.ndim - 1))
            return np.concatenate([tiled, tiled])

        self.z = np.concatenate([zp.reshape(-1, NX), zm.reshape(-1, NX)])
        self.w = both(wk)
        self.S, self.K_e, self.active = both(kd0.S), both(kd0.K_e), both(kd0.active)
        self.kin = kin.evaluate(self.z[:, IQ])

    def derivative(self, f: np.ndarray) -> np.ndarray:
        """(N, width, NQ) central difference of ``f`` (2 NQ N, width) evaluated on the batch."""
        half = NQ * self.N
        return np.transpose(((f[:half] - f[half:]) / (2 * _FD_EPS)).reshape(NQ, self.N, -1),
                            (1, 2, 0))


class _Evaluator:
    """Vectorised cost and constraint functions of the NLP with their derivatives."""

    def __init__(self, model: MpicModel, qp: MultipleShootingQp, reference, kd: KnotData,
                 s_sel: np.ndarray):
        self.model, self.qp, self.ref, self.kd, self.s_sel = model, qp, reference, kd, s_sel
        self.cfg = model.cfg
        self.N = self.cfg.N
        self.kd0 = slice_knots(kd, slice(0, -1))
        self.kd1 = slice_knots(kd, slice(1, None))
        self.R_w = self.kd0.input_weights()
        self.kin_groups = [g for g in qp.groups if g in (GROUP_ELBOW, GROUP_TCP, GROUP_SPEED)]
        ngr = len(qp.groups)
        self.slack_col = {g: (qp.slack_cols[:, j], qp.slack_cols[:, ngr + j])
                          for j, g in enumerate(qp.groups)}
        self.m_dyn = self.N * NX
        self.m = self.m_dyn + 3 * self.N * len(self.kin_groups)

    # Cost ------------------------------------------------------------------------------------

    def _split(self, v):
        qp = self.qp
        return (v[: qp.nz].reshape(self.N + 1, NX), v[qp.nz: qp.nz + qp.nw].reshape(self.N, NU))

    def cost_value_grad(self, v):
        cfg, z_w = self.cfg, self._split(v)
        z, w = z_w
        kin = self.model.kin.evaluate(z[1:, IQ])
        cd = tracking_cost(cfg, z[1:], kin, self.ref, self.kd1, self.s_sel[1:])
        f = (cd.value.sum() + 0.5 * np.sum(self.R_w * w * w)
             + 0.5 * cfg.qd_reg * np.sum(z[1:, IQD] ** 2))
        gz = np.zeros_like(z)
        gy = np.einsum("kri,kr->ki", cd.Jr, cd.W * cd.r)
        gz[1:, IQ] = gy[:, :7]
        gz[1:, IF] = gy[:, 7:13]
        gz[1:, IS] = gy[:, 13] + cd.s_grad
        gz[1:, ISD] = cd.sd_w * (z[1:, ISD] - cd.sd_ref)
        gz[1:, IQD] = cfg.qd_reg * z[1:, IQD]
        gw = self.R_w * w
        return float(f), np.concatenate([gz.ravel(), gw.ravel()])

    def cost(self, x):
        if x.dtype == object:
            f, g = self.cost_value_grad(ExtractValue(x).ravel())
            return AutoDiffXd(f, g)
        return self.cost_value_grad(np.asarray(x, dtype=float))[0]

    # Constraints -----------------------------------------------------------------------------

    def bounds(self):
        kd1, kd0 = self.kd1, self.kd0
        lb = [np.zeros(self.m_dyn)]
        ub = [np.zeros(self.m_dyn)]
        for g in self.kin_groups:
            if g == GROUP_ELBOW:
                up, lo = kd1.elbow_upper, kd1.elbow_lower
            elif g == GROUP_TCP:
                up, lo = kd1.tcp_upper, kd1.tcp_lower
            else:
                up = np.repeat(kd0.tcp_speed_max[:, None], 3, axis=1)
                lo = -up
            lb.append(lo.ravel())
            ub.append(up.ravel())
        return np.concatenate(lb), np.concatenate(ub)

    def _rows(self, v):
        """Constraint values (m,) and dense Jacobian (m, n)."""
        model, qp, N, kd0 = self.model, self.qp, self.N, self.kd0
        z, w = self._split(v)
        zk, wk = z[:-1], w
        A, B, z_next = model.linearize(zk, wk, kd0.S, kd0.K_e, kd0.active)
        # Exact q-columns of the model step (force terms) by central differences, one batch.
        fd = _QPerturbed(zk, wk, kd0, model.kin)
        A[:, :, IQ] = fd.derivative(model.step(fd.z, fd.w, fd.S, fd.K_e, fd.active, kin=fd.kin))
        J = np.zeros((self.m, qp.n))
        rows_dyn = (np.arange(N)[:, None] * NX + np.arange(NX)[None, :])  # (N, 22)
        vals = [(z[1:] - z_next).ravel()]
        # d/dz_{k+1} = I, d/dz_k = -A_k, d/dw_k = -B_k.
        J[rows_dyn.ravel(), qp.z_cols[1:].ravel()] = 1.0
        J[rows_dyn[:, :, None], qp.z_cols[:-1][:, None, :]] = -A
        J[rows_dyn[:, :, None], qp.w_cols[:, None, :]] = -B
        off = self.m_dyn
        kin = model.kin.evaluate(z[:, IQ]) if self.kin_groups else None
        for g in self.kin_groups:
            sc = self.slack_col[g]
            val, derivatives = self._kinematic_row(g, kin, zk, wk, fd)
            # One row per bounded quantity: c - sigma^+ + sigma^- in [lower, upper].
            rows = off + np.arange(3 * N).reshape(N, 3)
            vals.append((val - v[sc[0]][:, None] + v[sc[1]][:, None]).ravel())
            for cols, dval in derivatives:
                J[rows[:, :, None], cols[:, None, :]] = dval
            J[rows, sc[0][:, None]] = -1.0
            J[rows, sc[1][:, None]] = 1.0
            off += 3 * N
        return np.concatenate(vals), J

    def _kinematic_row(self, g: int, kin, zk, wk, fd: _QPerturbed):
        """Values (N, 3) of a kinematic soft group and its derivatives as (columns, values)."""
        model, qp, kd0 = self.model, self.qp, self.kd0
        if g in (GROUP_ELBOW, GROUP_TCP):
            p = kin.p_elbow[1:] if g == GROUP_ELBOW else kin.p_tcp[1:]
            Jp = kin.J_elbow[1:] if g == GROUP_ELBOW else kin.J_tcp[1:, :3]
            return p, [(qp.z_cols[1:, :7], Jp)]
        # Predicted TCP velocity J_v(q_k) qdot_k of the model (see MultipleShootingQp).
        Jv, JvF = predicted_speed_terms(model, kin.J_tcp[:-1], kd0.active)
        val = _predicted_speed(model, kin.J_tcp[:-1], zk, wk, kd0.active)
        cols_extra = np.concatenate([qp.w_cols[:, :NQ], qp.z_cols[:-1, IQD],
                                     qp.z_cols[:-1, IF]], axis=1)
        dval_extra = np.concatenate([Jv, Jv * model.K_D, JvF], axis=2)
        # Its q-derivative by central differences (the TCP Jacobian of the FD batch).
        dval_q = fd.derivative(_predicted_speed(model, fd.kin.J_tcp, fd.z, fd.w, fd.active))
        return val, [(qp.z_cols[:-1, :7], dval_q), (cols_extra, dval_extra)]

    def constraints(self, x):
        if x.dtype == object:
            val, J = self._rows(ExtractValue(x).ravel())
            return InitializeAutoDiff(val[:, None], J).ravel()
        return self._rows(np.asarray(x, dtype=float))[0]

    def sparsity(self):
        """Structural nonzeros of the constraint Jacobian."""
        v = np.random.default_rng(0).standard_normal(self.qp.n)
        # Structural pattern: evaluate with every knot in force control and generic values.
        saved = self.kd0
        S = np.ones_like(saved.S)
        self.kd0 = type(saved)(**{**saved.__dict__, "S": S,
                                  "active": np.ones_like(saved.active)})
        try:
            _, J = self._rows(v)
        finally:
            self.kd0 = saved
        r, c = np.nonzero(J)
        return list(zip(r.tolist(), c.tolist(), strict=True))

