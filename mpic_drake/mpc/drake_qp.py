"""The RTI's QP as a Drake ``MathematicalProgram``, solved by Drake's OsqpSolver or ClarabelSolver
(the ``drake-osqp`` and ``drake-clarabel`` backends).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from pydrake.solvers import (
    ClarabelSolver,
    MathematicalProgram,
    OsqpSolver,
    SolutionResult,
    SolverOptions,
)

from mpic_drake.mpc.osqp_workspace import OsqpSettings, QpResult
from mpic_drake.mpc.qp import MultipleShootingQp, inf_bounds

COLD_EPS = 1e-5  # OSQP's tolerance without a dual warm start, polished (see DrakeQpSolver)


class DrakeQpSolver:
    """Solves the RTI's QP with a Drake solver; same ``solve(x0, y0, state)`` as the OSQP
    workspace.

    The same multiple-shooting QP as :class:`~mpic_drake.mpc.qp.MultipleShootingQp`, built once
    and updated in place every cycle: one sparse ``LinearConstraint`` (``UpdateCoefficients``
    with the new CSC matrix and bounds) and one ``QuadraticCost`` per knot on that knot's state,
    input and slack variables (the Hessian is block diagonal per knot, so the blocks add up to
    the full QP objective), each updated with ``UpdateCoefficients``. No extra dependency, but
    Drake's solvers re-run their setup on every ``Solve`` (OSQP: factorisation from scratch, no
    workspace reuse), which is why this is not the default.

    Drake's solvers take no dual warm start, so every OSQP solve starts its ADMM from zero
    duals. At the real-time path's tolerance (1e-4, fine for the warm-started workspace) it then
    stops on a plan that makes too little progress along the flat progress direction near an
    active elbow bound: on ``bench mpc`` the run was at s = 0.60 after 600 cycles where ``rti``
    had finished. The default here is 1e-5 with OSQP's polishing (s = 1.0 after 600 cycles, the
    slide's force RMSE 2.7 N against ``rti``'s 3.2 N; docs/architecture.md §8.6), with the cold
    iteration cap of the workspace (``max_iter``). An iterate that stops at the cap is used
    when it nearly satisfies the constraints, the workspace's rule, and the plan's ``q_d`` and
    inputs are clipped into their hard boxes (:meth:`_into_boxes`).

    Args:
        qp: the multiple-shooting QP (its ``Px``, ``qvec``, ``Ax``, ``l``, ``u`` are read on
            every solve).
        which: ``"osqp"`` or ``"clarabel"``.
        settings: OSQP tolerances (also used for Clarabel's tolerances); default
            :data:`COLD_EPS`.
        max_iter: OSQP's iteration cap (the workspace's cold cap).
        max_primal_residual: the largest constraint violation of a usable unconverged iterate.
    """

    def __init__(self, qp: MultipleShootingQp, which: str = "osqp",
                 settings: OsqpSettings | None = None, max_iter: int = 4000,
                 max_primal_residual: float = 1e-3):
        if which not in ("osqp", "clarabel"):
            raise ValueError(f"DrakeQpSolver: which must be 'osqp' or 'clarabel', got '{which}'")
        self.qp = qp
        self.which = which
        self.settings = settings or OsqpSettings(eps_abs=COLD_EPS, eps_rel=COLD_EPS,
                                                 polish=True)
        self.max_primal_residual = float(max_primal_residual)
        self._solver = OsqpSolver() if which == "osqp" else ClarabelSolver()
        self.options = SolverOptions()
        sid = self._solver.solver_id()
        st = self.settings
        if which == "osqp":
            for name, value in (("eps_abs", st.eps_abs), ("eps_rel", st.eps_rel),
                                ("max_iter", int(max_iter)), ("polishing", int(st.polish)),
                                ("rho", st.rho), ("adaptive_rho", int(st.adaptive_rho))):
                self.options.SetOption(sid, name, value)
        else:
            self.options.SetOption(sid, "tol_gap_abs", st.eps_abs)
            self.options.SetOption(sid, "tol_gap_rel", st.eps_rel)
            self.options.SetOption(sid, "tol_feas", st.eps_abs)
        self.prog = MathematicalProgram()
        self.x = self.prog.NewContinuousVariables(qp.n, "x")
        self._lin = self.prog.AddLinearConstraint(self._A(), inf_bounds(qp.l), inf_bounds(qp.u),
                                                  self.x)
        # Per-knot variable blocks: z_k, w_{k-1}, sigma_k (k = 1..N); z_0 carries no cost.
        N = qp.N
        blocks = np.concatenate([qp.z_cols[1:], qp.w_cols, qp.slack_cols], axis=1)  # (N, nl)
        self._blocks = blocks
        nl = blocks.shape[1]
        # Positions of each block's entries in the upper-triangular CSC data of P (or -1);
        # tocoo keeps CSC order, so coo index i is data index i.
        P = qp.P.tocoo()
        lookup = {(int(r), int(c)): i for i, (r, c) in enumerate(zip(P.row, P.col,
                                                                       strict=True))}
        pos = np.full((N, nl, nl), -1, dtype=np.int64)
        for k in range(N):  # setup only
            for a in range(nl):
                for b in range(nl):
                    r, c = blocks[k, a], blocks[k, b]
                    pos[k, a, b] = lookup.get((min(r, c), max(r, c)), -1)
        self._pos = pos
        self._costs = []
        Q, b = self._cost_blocks()
        for k in range(N):
            self._costs.append(self.prog.AddQuadraticCost(Q[k], b[k], self.x[blocks[k]],
                                                          is_convex=True))

    def _A(self):
        qp = self.qp
        return sp.csc_matrix((qp.Ax.copy(), qp.A.indices, qp.A.indptr), shape=qp.A.shape)

    def _cost_blocks(self):
        Px = np.append(self.qp.Px, 0.0)  # index -1 reads the appended zero
        Q = Px[self._pos]
        return Q, self.qp.qvec[self._blocks]

    def _into_boxes(self, x: np.ndarray) -> np.ndarray:
        """``x`` clipped into the hard boxes (:meth:`~mpic_drake.mpc.qp.MultipleShootingQp.
        into_hard_boxes`; a 0.05 rad/s joint-speed bound came back 5e-5 over at 1e-5 when the
        polish did not take)."""
        return self.qp.into_hard_boxes(x)

    def solve(self, x0: np.ndarray, y0: np.ndarray | None, state=None) -> QpResult:
        """Solves the QP in its current data from ``x0`` (``y0`` and ``state`` unused: Drake
        sets its solver up anew on every ``Solve``)."""
        qp = self.qp
        self._lin.evaluator().UpdateCoefficients(self._A(), inf_bounds(qp.l), inf_bounds(qp.u))
        Q, b = self._cost_blocks()
        for k, c in enumerate(self._costs):
            c.evaluator().UpdateCoefficients(Q[k], b[k], 0.0, is_convex=True)
        self.prog.SetInitialGuess(self.x, x0)
        result = self._solver.Solve(self.prog, x0, self.options)
        x = result.GetSolution(self.x)
        details = result.get_solver_details()
        if self.which == "osqp" and np.all(np.isfinite(x)):
            x = self._into_boxes(x)
        iters = int(details.iter if self.which == "osqp" else details.iterations)
        converged = bool(result.is_success()) and bool(np.all(np.isfinite(x)))
        ok = converged
        if (not ok and result.get_solution_result() == SolutionResult.kIterationLimit
                and np.all(np.isfinite(x))):
            Ax = qp.A @ x
            ok = bool(np.max(np.maximum(Ax - qp.u, 0.0) + np.maximum(qp.l - Ax, 0.0))
                      <= self.max_primal_residual)
        return QpResult(x=x, y=None, ok=ok, iterations=iters,
                        status=str(result.get_solution_result()), converged=converged)
