"""A structure-exploiting ADMM for the multiple-shooting QP: OSQP's iteration with its linear
system solved stage by stage by a Riccati recursion, compiled with numba (issue 13;
docs/architecture.md §4.3).

:class:`RiccatiAdmmSolver` solves exactly the QP of a
:class:`~mpic_drake.mpc.qp.MultipleShootingQp` (same variables, rows and bounds, read from its
filled data vectors) and returns its solution in that QP's layout, so it plugs into
:class:`~mpic_drake.mpc.sqp.SqpSolver` in place of the OSQP workspace.

The problem, regrouped by stage k = 0..N with the stage variables ``xi_k = [x_k, u_k, sigma_k]``
(the knot's state ``z_k`` (22), its input ``w_k`` (8) and the slacks whose rows live at the
stage)::

    min  sum_k 1/2 xi_k' P_k xi_k + q_k' xi_k
    s.t. x_{k+1} = A_k x_k + B_k u_k,   x_0 = z_init          (dynamics: exact)
         l_k <= C_k xi_k <= u_k                                (every other row: split)

Every row of the QP other than the dynamics and ``z_0 = z_init`` touches the variables of one
stage only (the soft rows of knot k its state and its group's slacks; the speed rows of knot k
its state, input and the slacks of knot k + 1). ADMM (the iteration of OSQP: Stellato et al.,
"OSQP: an operator splitting solver for quadratic programs", Math. Prog. Comp. 12 (2020),
Algorithm 1) splits those rows, ``C xi = c``, and keeps the dynamics exact. Its linear step,
``min 1/2 xi'(P + sigma I + C' rho C) xi + h' xi`` subject to the dynamics, is a
linear-quadratic control problem: the slacks are eliminated per stage (a Schur complement of
their block), the rest is a Riccati recursion, factorised once per step size ``rho`` and then
solved with one backward and one forward pass per iteration, O(N) in the horizon.

Differences from OSQP, all deliberate:

* The dynamics and ``z_0`` hold exactly at every iterate (OSQP relaxes them with a large
  ``rho``), so the iterate is always a dynamically consistent plan.
* No Ruiz equilibration: the state directions, where the Hessian is badly scaled (``q_d``
  carries a 1e-8 regularisation only), are eliminated by the recursion; each split row's step
  size is ``rho / |c_i|^2`` (rows of unit norm).
* The termination test uses the exact dual residual: the Lagrangian's gradient in the inputs
  and slacks after an adjoint pass (the dynamics' multipliers are its costates).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from mpic_drake.mpc.ocp import NU, NX
from mpic_drake.mpc.osqp_workspace import QpResult
from mpic_drake.mpc.qp import BIG, GROUP_SPEED, MultipleShootingQp

NV = NX + NU  # state and input of a stage
RHO_MIN, RHO_MAX = 1e-6, 1e6

# Status codes of the compiled iteration.
SOLVED, MAX_ITER, NON_FINITE, NOT_CONVEX = 1, 2, 3, 4
_STATUS = {SOLVED: "solved", MAX_ITER: "maximum iterations reached", NON_FINITE: "non-finite",
           NOT_CONVEX: "linear step not positive definite"}
_TERMINATION = {"own": 0, "scaled": 1, "both": 2}


@dataclass
class AdmmSettings:
    """Settings of :class:`RiccatiAdmmSolver` (names and meaning as OSQP's where shared).

    Attributes:
        eps_abs, eps_rel: termination tolerances of the primal and dual residuals (in the
            equilibrated problem's units with ``termination="scaled"``).
        max_iter: iteration cap of a warm-started solve; ``cold_max_iter`` without duals.
        rho: initial ADMM step size (a run continues with its last one).
        sigma: proximal weight on the variables.
        alpha: over-relaxation.
        check_every: iterations between termination tests.
        termination: which residuals the termination test reads: ``"scaled"`` those of the
            equilibrated problem (scaled by ``D`` and ``E``), ``"own"`` the QP's own (as OSQP
            by default), ``"both"`` both. The QP's own residuals are dominated by the
            position-tracking gradients (weights 1e5), so a relative test on them passes while
            the weakly weighted progress directions have not converged, or takes hundreds of
            iterations. One `bench mpc` run: ``"scaled"`` at 3e-4 gave p99 5.4 ms, at most 45
            iterations, cost gap -0.02 %, peer tracking 1.04 mm; ``"own"`` at 1e-4 gave p99
            19-36 ms, the 200-iteration cap, 1.41 mm. In the snap-audio showcase ``"own"`` and
            ``"both"`` at 1e-4 succeed where ``"scaled"`` presses the latch too hard (README).
        adaptive_rho_interval: iterations between step-size adaptations (0: fixed ``rho``);
            ``rho`` changes (and the recursion is refactorised) only when the residual
            balance asks for a factor of more than ``adaptive_rho_tolerance``.
        max_refactorisations: step-size changes allowed in one solve.
        retry_max_iter: if a warm-started solve stops at the cap with an unusable iterate, it
            continues once from there with this cap (0: no retry), as the OSQP workspace.
        max_primal_residual: an iteration-capped iterate is used only if no row is violated
            by more than this.
        osqp_fallback: a solve whose iterate is unusable is solved again by the OSQP
            workspace (:class:`~mpic_drake.mpc.osqp_workspace.OsqpQpSolver`, the ``rti``
            backend's solver) on the same QP, warm from the same duals. ADMM without OSQP's
            relaxed dynamics needs thousands of iterations on some cold starts with active TCP
            speed rows (a reaction's new path: docs/architecture.md §4.3); the run then does
            what ``rti`` does there instead of holding.
    """

    eps_abs: float = 3e-4
    eps_rel: float = 3e-4
    max_iter: int = 200
    cold_max_iter: int = 4000
    rho: float = 0.1
    sigma: float = 1e-6
    alpha: float = 1.6
    check_every: int = 5
    termination: str = "scaled"
    adaptive_rho_interval: int = 25
    adaptive_rho_tolerance: float = 5.0
    max_refactorisations: int = 3
    retry_max_iter: int = 800
    max_primal_residual: float = 1e-3
    osqp_fallback: bool = True


@dataclass(frozen=True)
class AdmmState:
    """What a run carries from one solve to the next besides the duals (which travel in the
    QP's layout through the SQP state): the step size, and the duals of a solve that stopped
    at its iteration cap without a usable iterate.

    Attributes:
        rho: the step size the run continues with.
        resume: the QP-layout duals of the previous cycle's unfinished solve (None: it
            finished). A next solve that would start cold (the SQP keeps only accepted duals,
            so after a failure it has none) continues from them instead, shifted by one knot:
            a hard cold start (a reaction's new path) then converges over a few cycles, each
            bounded by the iteration cap, instead of starting from zero again every cycle.
        fallback: the OSQP workspace's state after the last fallback solve (``osqp_fallback``).
    """

    rho: float
    resume: np.ndarray | None = None
    fallback: object = None


class _StageLayout:
    """The map between a :class:`MultipleShootingQp`'s columns and rows and the stage layout.

    Built once per QP pattern; :meth:`gather` reads one fill's numbers into the stage arrays.
    """

    def __init__(self, qp: MultipleShootingQp):
        N, ng = qp.N, qp.ng
        self.nxi = NV + ng
        n = qp.n
        col_stage = np.full(n, -1, dtype=np.int64)
        col_local = np.full(n, -1, dtype=np.int64)
        col_stage[qp.z_cols] = np.arange(N + 1)[:, None]
        col_local[qp.z_cols] = np.arange(NX)[None, :]
        col_stage[qp.w_cols] = np.arange(N)[:, None]
        col_local[qp.w_cols] = NX + np.arange(NU)[None, :]
        n_groups = len(qp.groups)
        speed = np.array([qp.groups[j % n_groups] == GROUP_SPEED for j in range(ng)])
        # Slacks of knot k + 1 (slack_cols row k): the speed group's rows are those of knot k.
        col_stage[qp.slack_cols] = np.arange(1, N + 1)[:, None] - speed[None, :]
        col_local[qp.slack_cols] = NV + np.arange(ng)[None, :]
        self.col_stage, self.col_local = col_stage, col_local
        # Stage variables that the QP does not have (w_N, the slacks of no row): pinned at 0.
        exists = np.zeros((N + 1, self.nxi), dtype=bool)
        exists[col_stage, col_local] = True
        self.dummy = ~exists
        # Cost: P's upper triangle (CSC data order), every entry inside one stage.
        p_row = qp.P.indices
        p_col = np.repeat(np.arange(n), np.diff(qp.P.indptr))
        if np.any(col_stage[p_row] != col_stage[p_col]):
            raise ValueError("RiccatiAdmmSolver: the QP's cost couples stages")
        self.p_stage = col_stage[p_col]
        self.p_a, self.p_b = col_local[p_row], col_local[p_col]
        # P's entries grouped by stage: those of stage k are p_order[p_start[k]:p_start[k + 1]].
        self.p_order = np.argsort(self.p_stage, kind="stable")
        self.p_start = np.searchsorted(self.p_stage[self.p_order], np.arange(N + 2))
        # Dynamics rows: A_k on z_k, B_k on w_k, -1 on z_{k+1}.
        dyn = qp.rows["dyn"]
        fix0 = set(qp.rows["fix0"].tolist())
        dyn_rows = set(dyn.ravel().tolist())
        Acsc = qp.A
        a_col = np.repeat(np.arange(n), np.diff(Acsc.indptr))
        a_row = Acsc.indices  # entry e of A's data sits at row a_row[e], column a_col[e]
        row_knot = np.full(qp.m, -1, dtype=np.int64)
        row_knot[dyn] = np.arange(N)[:, None]
        row_local = np.full(qp.m, -1, dtype=np.int64)
        row_local[dyn] = np.arange(NX)[None, :]
        is_dyn = row_knot[a_row] >= 0
        k, cs = row_knot[a_row], col_stage[a_col]
        own = is_dyn & (cs == k)
        nxt = is_dyn & (cs == k + 1) & (col_local[a_col] < NX)
        if not np.all(own | nxt | ~is_dyn):
            raise ValueError("RiccatiAdmmSolver: a dynamics row reaches beyond its knots")
        vals = qp.Ax[nxt]
        if not np.all((vals == -1.0) & (col_local[a_col[nxt]] == row_local[a_row[nxt]])):
            raise ValueError("RiccatiAdmmSolver: dynamics rows must read z_{k+1} = ...")
        self.d_pos = np.flatnonzero(own)
        self.d_knot = k[own]
        self.d_row = row_local[a_row[own]]
        self.d_col = col_local[a_col[own]]  # < NX: A_k, else B_k column NX + j
        # The structural nonzeros of [A_k B_k] (the same at every knot), by column: those of
        # A_k first (``n_a`` of them), then those of B_k. ``d_e``: each entry's slot there.
        ab, self.d_e = np.unique(np.stack([self.d_col, self.d_row], axis=1), axis=0,
                                 return_inverse=True)
        self.d_e = self.d_e.ravel()
        self.ab_col, self.ab_row = ab[:, 0].copy(), ab[:, 1].copy()
        self.n_a = int(np.sum(self.ab_col < NX))
        self.fix0_rows = qp.rows["fix0"]
        # Stage rows: every other row, all of whose entries lie in one stage.
        others = np.array([r for r in range(qp.m) if r not in fix0 and r not in dyn_rows])
        row_stage = np.full(qp.m, -1, dtype=np.int64)
        row_slot = np.full(qp.m, -1, dtype=np.int64)
        ent_stage = col_stage[a_col]
        counts = np.zeros(N + 1, dtype=np.int64)
        nnz = np.zeros(qp.m, dtype=np.int64)
        np.add.at(nnz, a_row, 1)
        first_stage = np.full(qp.m, -1, dtype=np.int64)
        first_stage[a_row[::-1]] = ent_stage[::-1]
        mixed = np.zeros(qp.m, dtype=bool)
        mixed[a_row] = ent_stage != first_stage[a_row]
        if np.any(mixed[others]):
            raise ValueError("RiccatiAdmmSolver: a constraint row couples stages")
        for r in others:
            s = first_stage[r]
            row_stage[r] = s
            row_slot[r] = counts[s]
            counts[s] += 1
        self.m = int(counts.max())
        self.nz = int(nnz[others].max())
        self.r_rows = others
        self.r_stage, self.r_slot = row_stage[others], row_slot[others]
        sel = row_stage[a_row] >= 0
        e_rows = a_row[sel]
        # Slot of each entry inside its row (CSC order: entries of a row in column order).
        order = np.lexsort((a_col[sel], e_rows))
        e_rows_sorted = e_rows[order]
        starts = np.searchsorted(e_rows_sorted, e_rows_sorted, side="left")
        e_slot = np.empty(len(order), dtype=np.int64)
        e_slot[order] = np.arange(len(order)) - starts
        self.e_pos = np.flatnonzero(sel)
        self.e_stage = row_stage[e_rows]
        self.e_slot_row = row_slot[e_rows]
        self.e_slot = e_slot
        self.c_idx = np.zeros((N + 1, self.m, self.nz), dtype=np.int64)
        self.c_nnz = np.zeros((N + 1, self.m), dtype=np.int64)
        self.c_idx[self.e_stage, self.e_slot_row, self.e_slot] = col_local[a_col[sel]]
        np.add.at(self.c_nnz, (self.e_stage, self.e_slot_row), 1)
        # Dual layout: the dynamics rows' multipliers are the costates of knots 1..N.
        self.dyn_rows = dyn

    def gather(self, qp: MultipleShootingQp, out: dict) -> None:
        """Writes the QP's current numbers into the stage arrays of ``out``."""
        _gather(qp.qvec, qp.Ax, qp.l, qp.u, self.col_stage, self.col_local, self.d_pos,
                self.d_knot, self.d_e, self.e_pos, self.e_stage, self.e_slot_row, self.e_slot,
                self.r_rows, self.r_stage, self.r_slot, self.fix0_rows, out["q"], out["ABv"],
                out["c_val"], out["lo"], out["up"], out["z_init"])

    def to_stages(self, x: np.ndarray, xi: np.ndarray) -> None:
        """A primal vector of the QP into the stage layout ``xi`` (zero where the QP has no
        variable)."""
        _to_stages(x, self.col_stage, self.col_local, xi)

    def from_stages(self, xi: np.ndarray) -> np.ndarray:
        """The QP's primal vector of a stage-layout iterate."""
        x = np.empty(len(self.col_stage))
        _from_stages(xi, self.col_stage, self.col_local, x)
        return x

    def rows_to_stages(self, y: np.ndarray, ys: np.ndarray) -> None:
        """The split rows' duals of a QP dual vector into the stage layout ``ys``."""
        _rows_to_stages(y, self.r_rows, self.r_stage, self.r_slot, ys)

    def duals_from_stages(self, ys: np.ndarray, lam: np.ndarray, m: int) -> np.ndarray:
        """The QP's duals: the split rows', the costates as the dynamics rows' (``lam[0]``:
        the multiplier of ``z_0 = z_init``)."""
        y = np.zeros(m)
        _duals_from_stages(ys, lam, self.r_rows, self.r_stage, self.r_slot, self.dyn_rows,
                           self.fix0_rows, y)
        return y


class RiccatiAdmmSolver:
    """ADMM with a Riccati linear solve on a :class:`MultipleShootingQp` (module docstring).

    Same interface as :class:`~mpic_drake.mpc.osqp_workspace.OsqpQpSolver`:
    ``solve(x0, y0, state) -> QpResult`` on the QP's current data, warm-started from the primal
    ``x0`` (only its inputs are used: the states follow from ``z_init`` and the dynamics) and
    the duals ``y0`` (its stage rows), both in the QP's layout.

    Args:
        qp: the multiple-shooting QP whose data vectors are read on every solve.
        settings: the iteration's settings.
    """

    name = "rti"

    def __init__(self, qp: MultipleShootingQp, settings: AdmmSettings | None = None):
        self.qp = qp
        self.settings = settings or AdmmSettings()
        if self.settings.termination not in _TERMINATION:
            raise ValueError(f"AdmmSettings.termination must be one of {sorted(_TERMINATION)}, "
                             f"got {self.settings.termination!r}")
        self.layout = lay = _StageLayout(qp)
        N1, m, nz, nxi = qp.N + 1, lay.m, lay.nz, lay.nxi
        self._data = dict(q=np.zeros((N1, nxi)),
                          ABv=np.zeros((qp.N, len(lay.ab_row))), c_val=np.zeros((N1, m, nz)),
                          lo=np.zeros((N1, m)), up=np.zeros((N1, m)), z_init=np.zeros(NX))
        self._xi = np.zeros((N1, nxi))
        self._ys = np.zeros((N1, m))
        self._cs = np.zeros((N1, m))
        self._lam = np.zeros((N1, NX))
        self._scale = None
        self._osqp = None  # the fallback's workspace, built on its first use

    def _scaling(self) -> tuple[np.ndarray, np.ndarray]:
        """The equilibration of the QP in the stage layout, computed on the first solve's
        data (as OSQP scales on its setup): ``D`` (N + 1, nxi) of the variables, ``E``
        (N + 1, m) of the split rows. A row's step size is ``rho E_i^2``; the step-size
        adaptation balances the residuals in the scaled variables."""
        if self._scale is None:
            D, E = ruiz_scaling(self.qp)
            lay = self.layout
            Ds = np.ones((self.qp.N + 1, lay.nxi))
            Ds[lay.col_stage, lay.col_local] = D
            Es = np.ones((self.qp.N + 1, lay.m))
            Es[lay.r_stage, lay.r_slot] = E[lay.r_rows]
            self._scale = (Ds, Es)
        return self._scale

    def solve(self, x0: np.ndarray, y0: np.ndarray | None,
              state: AdmmState | None = None) -> QpResult:
        """Solves the QP in its current data, warm-started from ``(x0, y0)``.

        Args:
            x0: primal warm start in the QP's layout (its inputs are used).
            y0: dual warm start in the QP's layout; None or all zero: a cold start.
            state: the run's state after its previous solve (None: a new run).

        Returns:
            The :class:`~mpic_drake.mpc.osqp_workspace.QpResult` in the QP's layout; its
            ``state`` continues the run.
        """
        qp, lay, st = self.qp, self.layout, self.settings
        lay.gather(qp, self._data)
        cold = y0 is None or not np.any(y0)
        if cold and state is not None and state.resume is not None and len(state.resume) == qp.m:
            y0, cold = qp.shift_dual(state.resume), False  # continue the unfinished solve
        lay.to_stages(x0, self._xi)
        if cold:
            self._ys[:] = 0.0
        else:
            lay.rows_to_stages(y0, self._ys)
        rho = st.rho if state is None else state.rho
        code, iterations, rho = self._run(rho, st.cold_max_iter if cold else st.max_iter)
        x, ok = self._usable(code)
        if not ok and code == MAX_ITER and not cold and st.retry_max_iter > 0:
            # Iteration cap hit far from feasibility: continue once from the last iterate.
            code, more, rho = self._run(rho, st.retry_max_iter)
            iterations += more
            x, ok = self._usable(code)
        y = lay.duals_from_stages(self._ys, self._lam, qp.m)
        finite = bool(np.all(np.isfinite(y)))
        ok = ok and finite
        if ok:
            return QpResult(x=x, y=y, ok=True, iterations=iterations, status=_STATUS[code],
                            converged=code == SOLVED, factorised=True, state=AdmmState(rho=rho))
        resume = y if code == MAX_ITER and finite else None
        if st.osqp_fallback:
            return self._fallback(x0, resume if resume is not None else y0, state, rho, code,
                                  iterations)
        after = AdmmState(rho=rho, resume=resume) if resume is not None else state
        return QpResult(x=x, y=y, ok=False, iterations=iterations, status=_STATUS[code],
                        converged=False, factorised=True, state=after)

    def _fallback(self, x0, y0, state, rho, code, iterations) -> QpResult:
        """The QP solved by the OSQP workspace after an unusable ADMM iterate
        (``osqp_fallback``); its duals warm-start the next ADMM solve when it succeeds."""
        from mpic_drake.mpc.osqp_workspace import OsqpQpSolver

        if self._osqp is None:
            # Its warm start is the ADMM's unfinished iterate, so it may continue as long as a
            # cold start: once it has converged, its duals bring the ADMM back (docs §4.3).
            self._osqp = OsqpQpSolver(self.qp, retry_max_iter=4000)
        res = self._osqp.solve(x0, y0, None if state is None else state.fallback)
        resume = None if res.ok or res.y is None or not np.all(np.isfinite(res.y)) else res.y
        return QpResult(x=res.x, y=res.y, ok=res.ok, iterations=iterations + res.iterations,
                        status=f"{_STATUS[code]}, then OSQP: {res.status}",
                        converged=res.converged, factorised=True,
                        state=AdmmState(rho=rho, resume=resume, fallback=res.state))

    def _run(self, rho: float, max_iter: int) -> tuple[int, int, float]:
        """The compiled iteration from the current stage iterate; (status, iterations, rho)."""
        d, lay, st, qp = self._data, self.layout, self.settings, self.qp
        info = np.zeros(6)
        _admm(qp.Px, lay.p_order, lay.p_start, lay.p_stage, lay.p_a, lay.p_b, d["q"], d["ABv"],
              lay.n_a, lay.ab_row, lay.ab_col, lay.c_idx, d["c_val"], lay.c_nnz, d["lo"],
              d["up"], d["z_init"], lay.dummy, *self._scaling(), self._xi, self._ys, self._cs,
              self._lam, info, rho, st.sigma, st.alpha, st.eps_abs, st.eps_rel, max_iter,
              st.check_every, _TERMINATION[st.termination], st.adaptive_rho_interval,
              st.adaptive_rho_tolerance, st.max_refactorisations)
        return int(info[0]), int(info[1]), float(info[2])

    def _usable(self, code: int) -> tuple[np.ndarray, bool]:
        """The primal solution in the QP's layout, clipped into the hard boxes (which ADMM
        meets to its tolerance only), and whether it may be used: converged, or
        iteration-capped while no row is violated by more than ``max_primal_residual``."""
        qp = self.qp
        x = qp.into_hard_boxes(self.layout.from_stages(self._xi))
        if not np.all(np.isfinite(x)) or code in (NON_FINITE, NOT_CONVEX):
            return x, False
        if code == SOLVED:
            return x, True
        Ax = qp.A @ x
        viol = np.max(np.maximum(Ax - qp.u, 0.0) + np.maximum(qp.l - Ax, 0.0))
        return x, bool(viol <= self.settings.max_primal_residual)


def warm_up(model) -> None:
    """Compiles the kernels (or loads them from numba's cache) on a two-knot QP, so that no
    compilation happens inside a controller's timed cycle."""
    from mpic_drake.mpc.ocp import MpicModel, OcpConfig
    from mpic_drake.mpc.qp import GROUP_PROGRESS, GROUP_Q

    tiny = MpicModel(model.kin, OcpConfig(N=2, T=0.025))
    qp = MultipleShootingQp(tiny, (GROUP_Q, GROUP_PROGRESS))
    qp.Px[qp.P_pos["Hw"]] = 1.0
    solver = RiccatiAdmmSolver(qp, AdmmSettings(max_iter=5, cold_max_iter=5))
    res = solver.solve(np.zeros(qp.n), None, None)
    # A warm-started solve too: it reads the duals into the stages (a cold one does not).
    solver.solve(res.x, np.ones(qp.m), res.state)


def ruiz_scaling(qp: MultipleShootingQp, iterations: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """The variable and row scalings ``(D, E)`` of a modified Ruiz equilibration of the QP's
    KKT matrix ``[[P, A'], [A, 0]]`` (OSQP's data scaling, Stellato et al. 2020, §5.1): each
    pass divides every row and column by the square root of its infinity norm."""
    import scipy.sparse as sp

    P = sp.csc_matrix((qp.Px, qp.P.indices, qp.P.indptr), shape=qp.P.shape)
    P = P + sp.triu(P, 1).T
    A = sp.csc_matrix((qp.Ax, qp.A.indices, qp.A.indptr), shape=qp.A.shape)
    D = np.ones(qp.n)
    E = np.ones(qp.m)
    for _ in range(iterations):
        col = np.maximum(abs(P).max(axis=0).toarray().ravel(),
                         abs(A).max(axis=0).toarray().ravel())
        row = abs(A).max(axis=1).toarray().ravel()
        d = 1.0 / np.sqrt(np.clip(col, 1e-4, 1e4))
        e = 1.0 / np.sqrt(np.clip(row, 1e-4, 1e4))
        Dd, De = sp.diags(d), sp.diags(e)
        P = Dd @ P @ Dd
        A = De @ A @ Dd
        D *= d
        E *= e
    return D, E


# ------------------------------------------------------------------------------------------
# Compiled kernels
# ------------------------------------------------------------------------------------------


@numba.njit(cache=True)
def _to_stages(x, col_stage, col_local, xi):
    xi[:] = 0.0
    for c in range(len(x)):
        xi[col_stage[c], col_local[c]] = x[c]


@numba.njit(cache=True)
def _from_stages(xi, col_stage, col_local, x):
    for c in range(len(x)):
        x[c] = xi[col_stage[c], col_local[c]]


@numba.njit(cache=True)
def _rows_to_stages(y, r_rows, r_stage, r_slot, ys):
    ys[:] = 0.0
    for i in range(len(r_rows)):
        ys[r_stage[i], r_slot[i]] = y[r_rows[i]]


@numba.njit(cache=True)
def _duals_from_stages(ys, lam, r_rows, r_stage, r_slot, dyn_rows, fix0_rows, y):
    for i in range(len(r_rows)):
        y[r_rows[i]] = ys[r_stage[i], r_slot[i]]
    for k in range(dyn_rows.shape[0]):
        for a in range(dyn_rows.shape[1]):
            y[dyn_rows[k, a]] = lam[k + 1, a]
    for a in range(len(fix0_rows)):
        y[fix0_rows[a]] = lam[0, a]


@numba.njit(cache=True)
def _gather(qvec, Ax, low, upp, col_stage, col_local, d_pos, d_knot, d_e, e_pos, e_stage,
            e_slot_row, e_slot, r_rows, r_stage, r_slot, fix0_rows, q, ABv, c_val, lo, up, z_init):
    """The QP's data vectors into the stage arrays (see :class:`_StageLayout`; the cost's
    entries are read from ``Px`` where they are used). Every call writes the same positions of
    ``q``, ``ABv`` and ``c_val`` (the pattern's), so the others keep the zeros they were
    allocated with; ``lo`` and ``up`` are rewritten whole."""
    for c in range(len(qvec)):
        q[col_stage[c], col_local[c]] = qvec[c]
    for e in range(len(d_pos)):
        ABv[d_knot[e], d_e[e]] = Ax[d_pos[e]]
    for e in range(len(e_pos)):
        c_val[e_stage[e], e_slot_row[e], e_slot[e]] = Ax[e_pos[e]]
    lo[:] = -BIG
    up[:] = BIG
    for i in range(len(r_rows)):
        lo[r_stage[i], r_slot[i]] = low[r_rows[i]]
        up[r_stage[i], r_slot[i]] = upp[r_rows[i]]
    for a in range(len(fix0_rows)):
        z_init[a] = low[fix0_rows[a]]


@numba.njit(cache=True)
def _cholesky(M, n, L, dinv):
    """Lower Cholesky factor of the leading n x n block of M into L, the reciprocals of its
    diagonal into ``dinv`` (False if not positive definite)."""
    for j in range(n):
        s = M[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:
            return False
        d = np.sqrt(s)
        L[j, j] = d
        dinv[j] = 1.0 / d
        for i in range(j + 1, n):
            t = M[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t * dinv[j]
        for i in range(j):
            L[i, j] = 0.0
    return True


@numba.njit(cache=True)
def _forward_solve(L, dinv, n, b):
    """Solves ``L x = b`` in place (L lower triangular, ``dinv`` its diagonal's reciprocals)."""
    for i in range(n):
        t = b[i]
        for k in range(i):
            t -= L[i, k] * b[k]
        b[i] = t * dinv[i]


@numba.njit(cache=True)
def _backward_solve(L, dinv, n, b):
    """Solves ``L' x = b`` in place."""
    for i in range(n - 1, -1, -1):
        t = b[i]
        for k in range(i + 1, n):
            t -= L[k, i] * b[k]
        b[i] = t * dinv[i]


@numba.njit(cache=True)
def _forward_solve_rows(L, dinv, n, B, ncol, X):
    """Solves ``L X = B`` (n x ncol) row by row into X."""
    for i in range(n):
        for j in range(ncol):
            X[i, j] = B[i, j]
        for k in range(i):
            f = L[i, k]
            for j in range(ncol):
                X[i, j] -= f * X[k, j]
        for j in range(ncol):
            X[i, j] *= dinv[i]


@numba.njit(cache=True)
def _backward_solve_rows(L, dinv, n, B, ncol, X):
    """Solves ``L' X = B`` (n x ncol) row by row into X."""
    for i in range(n - 1, -1, -1):
        for j in range(ncol):
            X[i, j] = B[i, j]
        for k in range(i + 1, n):
            f = L[k, i]
            for j in range(ncol):
                X[i, j] -= f * X[k, j]
        for j in range(ncol):
            X[i, j] *= dinv[i]


@numba.njit(cache=True)
def _stage_hessian(pc, k, c_idx, c_val, c_nnz, rho_row, sigma, Hk):
    """``Hk = P_k + sigma I + C_k' diag(rho_k) C_k``, the linear step's Hessian of stage k;
    ``pc = (Px, p_order, p_start, p_a, p_b, dummy)``: the cost's entries by stage, the stage
    variables that the QP does not have (their cost is ``1/2 xi^2``, pinning them at 0)."""
    Px, p_order, p_start, p_a, p_b, dummy = pc
    nxi = Hk.shape[0]
    Hk[:] = 0.0
    for i in range(p_start[k], p_start[k + 1]):
        e = p_order[i]
        a, b = p_a[e], p_b[e]
        Hk[a, b] = Px[e]
        Hk[b, a] = Px[e]
    for a in range(nxi):
        if dummy[k, a]:
            Hk[a, a] = 1.0
        Hk[a, a] += sigma
    for i in range(c_idx.shape[1]):
        r = rho_row[k, i]
        nn = c_nnz[k, i]
        for p in range(nn):
            ia = c_idx[k, i, p]
            va = r * c_val[k, i, p]
            for q in range(nn):
                Hk[ia, c_idx[k, i, q]] += va * c_val[k, i, q]


@numba.njit(cache=True)
def _factor(pc, ABv, ab_row, ab_col, c_idx, c_val, c_nnz, rho_row, sigma, f):
    """Factorises the linear step into the arrays ``f = (Ls, Lsd, Ys, cpl, ncpl, Lr, Lrd, Yr,
    K)`` (``Lsd``, ``Lrd``: the reciprocals of ``Ls``'s and ``Lr``'s diagonals), stage by stage
    from the last.

    Per stage k the slacks are eliminated: ``Ls`` is the Cholesky factor of their block ``S``
    and ``Ys = Ls^-1 H_sc``, where ``H_sc`` is the slack-to-[x, u] block on the ``ncpl[k]``
    columns ``cpl[k]`` that some slack row touches; the reduced Hessian of ``[x, u]`` is
    ``Hbar = H_vv - Ys' Ys``. The Riccati recursion then gives, with
    ``M = Hbar + [A B]' Pv [A B]``: ``Lr`` = chol of ``M_uu``, ``Yr = Lr^-1 M_ux``, the feedback
    ``K = -Lr^-T Yr`` and the cost-to-go ``Pv <- M_xx - Yr' Yr``. Returns False if a block is
    not positive definite."""
    Ls, Lsd, Ys, cpl, ncpl, Lr, Lrd, Yr, K = f
    N1, nxi = pc[5].shape
    N = N1 - 1
    ns = nxi - NV
    Hk = np.empty((nxi, nxi))
    S = np.empty((ns, ns))
    Hs = np.empty((ns, NV))
    Hbar = np.empty((NV, NV))
    Pv = np.empty((NX, NX))
    Q = np.empty((NV, NX))
    PAB = np.empty((NX, NV))
    M = np.empty((NV, NV))
    Ruu = np.empty((NU, NU))
    n_ab = len(ab_row)
    for k in range(N, -1, -1):
        _stage_hessian(pc, k, c_idx, c_val, c_nnz, rho_row, sigma, Hk)
        for a in range(ns):
            for b in range(ns):
                S[a, b] = Hk[NV + a, NV + b]
        if not _cholesky(S, ns, Ls[k], Lsd[k]):
            return False
        nc = 0
        for j in range(NV):
            for a in range(ns):
                if Hk[NV + a, j] != 0.0:
                    cpl[k, nc] = j
                    nc += 1
                    break
        ncpl[k] = nc
        for a in range(ns):
            for jj in range(nc):
                Hs[a, jj] = Hk[NV + a, cpl[k, jj]]
        _forward_solve_rows(Ls[k], Lsd[k], ns, Hs, nc, Ys[k])
        for a in range(NV):
            for b in range(NV):
                Hbar[a, b] = Hk[a, b]
        for aa in range(nc):
            a = cpl[k, aa]
            for bb in range(nc):
                t = 0.0
                for j in range(ns):
                    t += Ys[k, j, aa] * Ys[k, j, bb]
                Hbar[a, cpl[k, bb]] -= t
        if k == N:
            for a in range(NX):
                for b in range(NX):
                    Pv[a, b] = Hbar[a, b]
            continue
        # Q = [A B]' Pv, its transpose Pv [A B], and M = Hbar + [A B]' Pv [A B], over the
        # nonzeros of [A B] (in free motion the force model's 84 of its 130 are zero).
        Q[:] = 0.0
        for e in range(n_ab):
            v = ABv[k, e]
            if v == 0.0:
                continue
            row, j = ab_row[e], ab_col[e]
            for a in range(NX):
                Q[j, a] += v * Pv[row, a]
        for a in range(NX):
            for j in range(NV):
                PAB[a, j] = Q[j, a]
        for i in range(NV):
            for j in range(NV):
                M[i, j] = Hbar[i, j]
        for e in range(n_ab):
            v = ABv[k, e]
            if v == 0.0:
                continue
            row, i = ab_row[e], ab_col[e]
            for j in range(NV):
                M[i, j] += v * PAB[row, j]
        for i in range(NU):
            for j in range(NU):
                Ruu[i, j] = M[NX + i, NX + j]
        if not _cholesky(Ruu, NU, Lr[k], Lrd[k]):
            return False
        _forward_solve_rows(Lr[k], Lrd[k], NU, M[NX:, :NX], NX, Yr[k])
        _backward_solve_rows(Lr[k], Lrd[k], NU, Yr[k], NX, K[k])
        for i in range(NU):
            for a in range(NX):
                K[k, i, a] = -K[k, i, a]
        for a in range(NX):
            for b in range(a, NX):
                t = 0.5 * (M[a, b] + M[b, a])
                for i in range(NU):
                    t -= Yr[k, i, a] * Yr[k, i, b]
                Pv[a, b] = t
                Pv[b, a] = t
    return True


@numba.njit(cache=True)
def _compact(ABv, ab_row, ab_col, n_a, ab):
    """Each knot's nonzero entries of ``[A_k B_k]`` (those of A_k first) into
    ``ab = (val, row, col, count_a, count)``: in free motion the force model's entries are
    zero, about two thirds of them."""
    val, row, col, cnt_a, cnt = ab
    for k in range(ABv.shape[0]):
        c = 0
        for e in range(len(ab_row)):
            if e == n_a:
                cnt_a[k] = c
            v = ABv[k, e]
            if v != 0.0:
                val[k, c], row[k, c], col[k, c] = v, ab_row[e], ab_col[e]
                c += 1
        if n_a == len(ab_row):
            cnt_a[k] = c
        cnt[k] = c


@numba.njit(cache=True)
def _rollout_step(ab, xi, k):
    """``x_{k+1} = A_k x_k + B_k u_k`` over the nonzeros of ``[A_k B_k]`` (:func:`_compact`)."""
    val, row, col, cnt_a, cnt = ab
    for a in range(NX):
        xi[k + 1, a] = 0.0
    for e in range(cnt[k]):
        xi[k + 1, row[k, e]] += val[k, e] * xi[k, col[k, e]]


@numba.njit(cache=True)
def _linear_step(h, ab, f, z_init, xi_out, hbar, ts, p, r):
    """Solves the factorised linear step (:func:`_factor`) for the linear term ``h``
    (N + 1, nxi) into ``xi_out``: slack elimination, Riccati backward pass (the feedforward
    ``-Lr^-T Lr^-1 r`` into the input slots of ``xi_out``), forward pass, slack recovery.
    ``ab``: the nonzeros of ``[A_k B_k]`` (:func:`_compact`); ``hbar``, ``ts``, ``p``, ``r``
    are work arrays."""
    Ls, Lsd, Ys, cpl, ncpl, Lr, Lrd, Yr, K = f
    val, row, col, cnt_a, cnt = ab
    N1, nxi = h.shape[0], h.shape[1]
    N = N1 - 1
    ns = nxi - NV
    for k in range(N1):
        for a in range(ns):
            ts[k, a] = h[k, NV + a]
        _forward_solve(Ls[k], Lsd[k], ns, ts[k])
        for j in range(NV):
            hbar[k, j] = h[k, j]
        for a in range(ns):
            t = ts[k, a]
            for jj in range(ncpl[k]):
                hbar[k, cpl[k, jj]] -= Ys[k, a, jj] * t
    for a in range(NX):
        p[a] = hbar[N, a]
    for k in range(N - 1, -1, -1):
        # r = hbar_u + B'p; p <- hbar_x + A'p - Yr' Lr^-1 r; feedforward -Lr^-T Lr^-1 r.
        for i in range(NU):
            r[i] = hbar[k, NX + i]
        for e in range(cnt_a[k]):
            hbar[k, col[k, e]] += val[k, e] * p[row[k, e]]
        for e in range(cnt_a[k], cnt[k]):
            r[col[k, e] - NX] += val[k, e] * p[row[k, e]]
        _forward_solve(Lr[k], Lrd[k], NU, r)
        for a in range(NX):
            p[a] = hbar[k, a]
        for i in range(NU):
            ri = r[i]
            for a in range(NX):
                p[a] -= Yr[k, i, a] * ri
        _backward_solve(Lr[k], Lrd[k], NU, r)
        for i in range(NU):
            xi_out[k, NX + i] = -r[i]
    for a in range(NX):
        xi_out[0, a] = z_init[a]
    for k in range(N):
        for i in range(NU):
            t = xi_out[k, NX + i]
            for a in range(NX):
                t += K[k, i, a] * xi_out[k, a]
            xi_out[k, NX + i] = t
        _rollout_step(ab, xi_out, k)
    for i in range(NU):
        xi_out[N, NX + i] = 0.0
    for k in range(N1):
        for a in range(ns):
            t = -ts[k, a]
            for jj in range(ncpl[k]):
                t -= Ys[k, a, jj] * xi_out[k, cpl[k, jj]]
            ts[k, a] = t
        _backward_solve(Ls[k], Lsd[k], ns, ts[k])
        for a in range(ns):
            xi_out[k, NV + a] = ts[k, a]


@numba.njit(cache=True)
def _row_values(xi, c_idx, c_val, c_nnz, out):
    N1, m = c_idx.shape[0], c_idx.shape[1]
    for k in range(N1):
        for i in range(m):
            t = 0.0
            for p in range(c_nnz[k, i]):
                t += c_val[k, i, p] * xi[k, c_idx[k, i, p]]
            out[k, i] = t


@numba.njit(cache=True)
def _residuals(Px, p_stage, p_a, p_b, q, ab, c_idx, c_val, c_nnz, xi, ys, cs,
               dummy, var_D, row_E, lam, out):
    """The costates ``lam`` (the dynamics' multipliers) from the adjoint pass, and into
    ``out`` the primal and dual residuals (inf-norms) and the norms of their relative tests,
    unscaled (``out[0:4]``, the termination test) and scaled by ``E`` and ``D`` (``out[4:8]``,
    the step-size adaptation)."""
    val, row, col, cnt_a, cnt = ab
    N1, nxi = xi.shape[0], xi.shape[1]
    N = N1 - 1
    m = c_idx.shape[1]
    px = np.zeros((N1, nxi))
    for e in range(len(Px)):
        k, a, b = p_stage[e], p_a[e], p_b[e]
        px[k, a] += Px[e] * xi[k, b]
        if a != b:
            px[k, b] += Px[e] * xi[k, a]
    grad = np.empty((N1, nxi))
    aty = np.empty(nxi)
    # Norms in scalars (unscaled 0, scaled 1): primal residual, dual residual, and the norms of
    # their relative tests, max(|C xi|, |c|) and max(|P xi|, |C'y|, |q|).
    prim0 = prim1 = dual0 = dual1 = nprim0 = nprim1 = ndual0 = ndual1 = 0.0
    for k in range(N1):
        aty[:] = 0.0
        for i in range(m):
            t = 0.0
            y = ys[k, i]
            for pp in range(c_nnz[k, i]):
                j = c_idx[k, i, pp]
                aty[j] += c_val[k, i, pp] * y
                t += c_val[k, i, pp] * xi[k, j]
            e = row_E[k, i]
            r = abs(t - cs[k, i])
            nr = max(abs(t), abs(cs[k, i]))
            prim0 = max(prim0, r)
            prim1 = max(prim1, e * r)
            nprim0 = max(nprim0, nr)
            nprim1 = max(nprim1, e * nr)
        for a in range(nxi):
            grad[k, a] = px[k, a] + q[k, a] + aty[a]
            if not dummy[k, a]:
                nd = max(abs(px[k, a]), abs(q[k, a]), abs(aty[a]))
                ndual0 = max(ndual0, nd)
                ndual1 = max(ndual1, var_D[k, a] * nd)
                if a >= NV:
                    dual0 = max(dual0, abs(grad[k, a]))
                    dual1 = max(dual1, var_D[k, a] * abs(grad[k, a]))
    for a in range(NX):
        lam[N, a] = grad[N, a]
    g = np.empty(NV)
    for k in range(N - 1, -1, -1):
        for j in range(NV):
            g[j] = grad[k, j]
        for e in range(cnt[k]):
            g[col[k, e]] += val[k, e] * lam[k + 1, row[k, e]]
        for i in range(NU):
            if not dummy[k, NX + i]:
                dual0 = max(dual0, abs(g[NX + i]))
                dual1 = max(dual1, var_D[k, NX + i] * abs(g[NX + i]))
        for a in range(NX):
            lam[k, a] = g[a]
    for a in range(NX):
        lam[0, a] = -lam[0, a]  # the multiplier of z_0 = z_init
    out[0], out[1], out[2], out[3] = prim0, dual0, nprim0, ndual0
    out[4], out[5], out[6], out[7] = prim1, dual1, nprim1, ndual1


@numba.njit(cache=True)
def _set_rho(rho, row_scale, c_nnz, lo, up, rho_row, rho_inv):
    """Step size of each split row (and its reciprocal): ``rho`` times the row's scale; 1e3 x
    that on equality rows, the minimum on free rows (as OSQP)."""
    N1, m = c_nnz.shape[0], c_nnz.shape[1]
    for k in range(N1):
        for i in range(m):
            if c_nnz[k, i] == 0 or (lo[k, i] <= -BIG and up[k, i] >= BIG):
                rho_row[k, i] = RHO_MIN
            elif lo[k, i] == up[k, i]:
                rho_row[k, i] = min(1e3 * rho * row_scale[k, i], RHO_MAX)
            else:
                rho_row[k, i] = max(min(rho * row_scale[k, i], RHO_MAX), RHO_MIN)
            rho_inv[k, i] = 1.0 / rho_row[k, i]


@numba.njit(cache=True)
def _admm(Px, p_order, p_start, p_stage, p_a, p_b, q, ABv, n_a, ab_row, ab_col, c_idx, c_val,
          c_nnz, lo, up, z_init, dummy, var_D, row_E, xi, ys, cs, lam, info, rho, sigma, alpha,
          eps_abs, eps_rel, max_iter, check_every, termination, adapt_interval, adapt_tol,
          max_refactor):
    """OSQP's ADMM iteration with the Riccati linear step (module docstring).

    In/out: ``xi`` (primal, stage layout; its inputs warm-start), ``ys`` (duals of the split
    rows). ``termination``: 0 tests the QP's own residuals, 1 the equilibrated ones, 2 both.
    Out: ``cs`` (split variable), ``lam`` (costates;
    ``lam[0]``: the multiplier of ``z_0 = z_init``), ``info = [status, iterations, rho,
    primal residual, dual residual, factorisations]``.
    """
    N1, nxi = q.shape[0], q.shape[1]
    pc = (Px, p_order, p_start, p_a, p_b, dummy)
    N = N1 - 1
    ns = nxi - NV
    m = c_idx.shape[1]
    rho_row = np.empty((N1, m))
    rho_inv = np.empty((N1, m))
    row_scale = row_E * row_E
    _set_rho(rho, row_scale, c_nnz, lo, up, rho_row, rho_inv)
    f = (np.zeros((N1, ns, ns)), np.empty((N1, ns)), np.empty((N1, ns, NV)),
         np.empty((N1, NV), dtype=np.int64), np.empty(N1, dtype=np.int64),
         np.zeros((N, NU, NU)), np.empty((N, NU)), np.empty((N, NU, NX)), np.empty((N, NU, NX)))
    n_ab = len(ab_row)
    ab = (np.empty((N, n_ab)), np.empty((N, n_ab), dtype=np.int64),
          np.empty((N, n_ab), dtype=np.int64), np.empty(N, dtype=np.int64),
          np.empty(N, dtype=np.int64))
    _compact(ABv, ab_row, ab_col, n_a, ab)
    info[5] = 1
    if not _factor(pc, ABv, ab_row, ab_col, c_idx, c_val, c_nnz, rho_row, sigma, f):
        info[0] = NOT_CONVEX
        return
    # A dynamically consistent start: the warm start's inputs rolled out from z_init.
    for a in range(NX):
        xi[0, a] = z_init[a]
    for k in range(N):
        _rollout_step(ab, xi, k)
    for k in range(N1):
        for a in range(nxi):
            if dummy[k, a]:
                xi[k, a] = 0.0
    _row_values(xi, c_idx, c_val, c_nnz, cs)  # the split variable starts at C xi (as OSQP)
    h = np.empty((N1, nxi))
    xt = np.empty((N1, nxi))
    ct = np.empty((N1, m))
    hbar = np.empty((N1, NV))
    ts = np.empty((N1, ns))
    p = np.empty(NX)
    r_u = np.empty(NU)
    status = MAX_ITER
    prim = dual = np.inf
    res = np.zeros(8)
    refactors = 0
    it = 0
    checked = False  # res, lam belong to the current iterate
    while it < max_iter:
        it += 1
        # Linear step: min 1/2 xi'(P + sigma + C' rho C) xi + (q - sigma xi - C'(rho c - y))' xi
        for k in range(N1):
            for a in range(nxi):
                h[k, a] = q[k, a] - sigma * xi[k, a]
            for i in range(m):
                t = rho_row[k, i] * cs[k, i] - ys[k, i]
                for pp in range(c_nnz[k, i]):
                    h[k, c_idx[k, i, pp]] -= c_val[k, i, pp] * t
        _linear_step(h, ab, f, z_init, xt, hbar, ts, p, r_u)
        _row_values(xt, c_idx, c_val, c_nnz, ct)
        # Relaxation, projection, dual update.
        for k in range(N1):
            for a in range(nxi):
                xi[k, a] = alpha * xt[k, a] + (1.0 - alpha) * xi[k, a]
            for i in range(m):
                r = rho_row[k, i]
                v = alpha * ct[k, i] + (1.0 - alpha) * cs[k, i]
                cn = min(max(v + ys[k, i] * rho_inv[k, i], lo[k, i]), up[k, i])
                ys[k, i] += r * (v - cn)
                cs[k, i] = cn
        checked = it % check_every == 0 or it == max_iter
        if checked:
            _residuals(Px, p_stage, p_a, p_b, q, ab, c_idx, c_val, c_nnz, xi,
                       ys, cs, dummy, var_D, row_E, lam, res)
            prim, dual = res[0], res[1]
            if not (np.isfinite(prim) and np.isfinite(dual)):
                status = NON_FINITE
                break
            own = res[0] <= eps_abs + eps_rel * res[2] and res[1] <= eps_abs + eps_rel * res[3]
            scaled = res[4] <= eps_abs + eps_rel * res[6] and res[5] <= eps_abs + eps_rel * res[7]
            if (scaled or termination == 0) and (own or termination == 1):
                status = SOLVED
                break
            if adapt_interval > 0 and it % adapt_interval == 0 and refactors < max_refactor:
                ratio = (res[4] / (res[6] + 1e-10)) / (res[5] / (res[7] + 1e-10) + 1e-30)
                new_rho = min(max(rho * np.sqrt(ratio), RHO_MIN), RHO_MAX)
                if new_rho > adapt_tol * rho or new_rho < rho / adapt_tol:
                    rho = new_rho
                    _set_rho(rho, row_scale, c_nnz, lo, up, rho_row, rho_inv)
                    refactors += 1
                    info[5] += 1
                    if not _factor(pc, ABv, ab_row, ab_col, c_idx, c_val, c_nnz, rho_row, sigma,
                                   f):
                        status = NOT_CONVEX
                        break
    if not checked:
        _residuals(Px, p_stage, p_a, p_b, q, ab, c_idx, c_val, c_nnz, xi, ys,
                   cs, dummy, var_D, row_E, lam, res)
    prim, dual = res[0], res[1]
    info[0] = status
    info[1] = it
    info[2] = rho
    info[3] = prim
    info[4] = dual
