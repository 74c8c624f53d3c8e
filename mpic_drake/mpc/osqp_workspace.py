"""The OSQP workspace of the real-time QP (docs/architecture.md §4.3).

:class:`OsqpQpSolver` sets OSQP up once per run, then per cycle updates it in place and
warm-starts it; a cycle may keep the factorised matrices and correct only the vectors. What a run
carries from one cycle to the next is a :class:`WorkspaceState` value that the caller keeps (the
controller: in its Context); the OSQP workspaces themselves are only a cache of it.
"""

from __future__ import annotations

import itertools
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from mpic_drake.mpc.qp import BIG, MultipleShootingQp

# Every solve leaves its workspace under a new stamp, unique in the process.
_STAMPS = itertools.count(1)


@dataclass
class QpResult:
    """What one QP solve returns.

    Attributes:
        x, y: primal and dual solution (``y`` None for solvers without duals).
        ok: whether ``x`` is usable (finite and, if unconverged, nearly feasible).
        iterations: solver iterations.
        status: the solver's status text.
        converged: whether the solver met its tolerances.
        factorised: whether this solve factorised the KKT matrix anew (False: it kept the
            matrices factorised before and corrected the vectors).
        state: the solver's state after the solve, for the next one (None: the solver keeps
            none).
    """

    x: np.ndarray
    y: np.ndarray | None
    ok: bool
    iterations: int
    status: str
    converged: bool = True
    factorised: bool = True
    state: WorkspaceState | None = None


@dataclass
class OsqpSettings:
    """OSQP settings of the real-time QP (tuned in ``mpic-drake bench mpc``)."""

    eps_abs: float = 1e-4
    eps_rel: float = 1e-4
    max_iter: int = 200
    polish: bool = False
    rho: float = 0.1
    adaptive_rho: bool = True
    adaptive_rho_interval: int = 25
    check_termination: int = 10
    scaling: int = 10
    extra: dict = field(default_factory=dict)

    def as_kwargs(self) -> dict:
        kw = dict(eps_abs=self.eps_abs, eps_rel=self.eps_rel, max_iter=self.max_iter,
                  polishing=self.polish, rho=self.rho, adaptive_rho=self.adaptive_rho,
                  adaptive_rho_interval=self.adaptive_rho_interval,
                  check_termination=self.check_termination, scaling=self.scaling,
                  verbose=False, warm_starting=True)
        kw.update(self.extra)
        return kw


@dataclass(frozen=True)
class WorkspaceState:
    """A run's OSQP workspace as a value: what the next cycle's reuse decision is judged on.

    Attributes:
        P_factorised, A_factorised: the data vectors of ``P`` and ``A`` that OSQP factorised.
        age: cycles solved on them since (0: factorised by the last solve).
        converged: whether the last solve converged (only then may the next keep the matrices).
        rho: OSQP's ADMM step size after the last solve (adaptive rho moves it).
        reused: cycles of this run solved on factorised matrices (statistics).
        stamp: names the workspace this state was left in (see :class:`OsqpQpSolver`).
        unfinished: the last solve started cold (or continued such a solve) and stopped at its
            iteration cap with an unusable iterate; the next solve on the same workspace
            continues OSQP's own iterate.
    """

    P_factorised: np.ndarray
    A_factorised: np.ndarray
    age: int
    converged: bool
    rho: float
    reused: int
    stamp: int
    unfinished: bool = False


class OsqpQpSolver:
    """OSQP on a :class:`~mpic_drake.mpc.qp.MultipleShootingQp`: ``setup`` once per run, then
    ``update`` + ``warm_start`` per cycle.

    :meth:`solve` takes the run's :class:`WorkspaceState` and returns the next one. The OSQP
    workspaces are a cache of up to ``max_workspaces`` runs (Contexts), looked up by the state's
    stamp: a run whose workspace was left by its own last solve continues on it; any other (a
    new run, a reset, a cloned Context, one whose workspace was dropped) gets a fresh ``setup``
    on the current matrices with the state's ``rho`` and duals, so what one run computes never
    depends on what another ran before.

    Args:
        qp: the multiple-shooting QP whose data vectors are read on every solve.
        settings: OSQP settings.
        max_primal_residual: an unconverged (iteration-capped) solution is used only if its
            constraint violation is below this (in the QP's units).
        cold_max_iter: iteration cap when no duals are available to warm-start from (first
            solve, new pattern); OSQP needs far more iterations then.
        retry_max_iter: if a warm-started solve stops at the iteration cap with an unusable
            iterate, it continues once from there with this cap (0: no retry). The predicted
            TCP-speed rows (difference of the PD's ``K_D (q_d - q)`` and the force term, which
            nearly cancel in steady contact) occasionally need several hundred iterations.
            A cold solve that ends unusable leaves OSQP's iterate for the next cycle, which
            continues it (on that cycle's data) instead of starting cold again: a QP that needs
            more iterations than the cold cap (a reaction's cold start against an active
            TCP-speed bound took 5310) is then solved over a few cycles of fallback, not
            retried from the same start at every cycle of a hold. A warm solve that fails is
            not continued: the next starts from the shifted plan and duals as usual (continuing
            the failed iterate of a latch's release, where the state jumps, cost the 3.5 mm
            plug's nominal run its safety: 1.26 x its bound instead of 0.40 x).
        reuse_max: at most this many cycles in a row solve on the matrices OSQP has already
            factorised, with exactly corrected vectors (:meth:`corrected_vectors`, when
            :meth:`keeps_factorisation` allows it); 0: refactorise every cycle. A reuse spares
            OSQP's rescaling and KKT refactorisation.
        reuse_rtol: relative change of a knot's matrix entries that forces a refactorisation.
        max_workspaces: OSQP workspaces kept (one per run in progress).
    """

    name = "rti"

    def __init__(self, qp: MultipleShootingQp, settings: OsqpSettings | None = None,
                 max_primal_residual: float = 1e-3, cold_max_iter: int = 4000,
                 retry_max_iter: int = 800, reuse_max: int = 5, reuse_rtol: float = 0.05,
                 max_workspaces: int = 4):
        import osqp

        self._osqp = osqp
        self.qp = qp
        self.settings = settings or OsqpSettings()
        self.max_primal_residual = max_primal_residual
        self.cold_max_iter = cold_max_iter
        self.retry_max_iter = int(retry_max_iter)
        self.reuse_max = int(reuse_max)
        self.reuse_rtol = float(reuse_rtol)
        if max_workspaces < 1:
            raise ValueError(f"OsqpQpSolver: max_workspaces must be >= 1, got {max_workspaces}")
        self.max_workspaces = int(max_workspaces)
        self._workspaces: OrderedDict[int, object] = OrderedDict()  # stamp -> osqp.OSQP
        # Blocks the linearisation rewrites each cycle, as (N, entries per knot) positions.
        self._varying = ([(True, qp.P_pos[name].reshape(qp.N, -1)) for name in ("Hy", "Hsd", "Hw")]
                         + [(False, qp.A_pos[name].reshape(qp.N, -1)) for name in qp.A_pos
                            if name in qp.VARYING_A])
        self._force_pos = np.concatenate([qp.A_pos["G"].ravel(), qp.A_pos["KJ"].ravel()])
        self._solved_codes = {osqp.SolverStatus.OSQP_SOLVED}
        self._usable_codes = {osqp.SolverStatus.OSQP_SOLVED,
                              osqp.SolverStatus.OSQP_SOLVED_INACCURATE,
                              osqp.SolverStatus.OSQP_MAX_ITER_REACHED}

    def solve(self, x0: np.ndarray, y0: np.ndarray | None,
              state: WorkspaceState | None = None) -> QpResult:
        """Solves the QP in its current data, warm-started from ``(x0, y0)``.

        Args:
            x0: primal warm start (the linearisation point).
            y0: dual warm start; None or all zero: a cold start.
            state: the run's state after its previous solve (None: a new run).

        Returns:
            The :class:`QpResult`; its ``state`` continues the run.
        """
        qp = self.qp
        y0 = np.zeros(qp.m) if y0 is None else y0
        cold = not np.any(y0)
        # Taken out of the cache while it changes: an exception leaves no stale entry.
        solver = None if state is None else self._workspaces.pop(state.stamp, None)
        reused = 0 if state is None else state.reused
        continuing = solver is not None and state.unfinished
        if solver is None:
            solver = self._osqp.OSQP()
            kwargs = self.settings.as_kwargs()
            if state is not None:
                kwargs["rho"] = state.rho
            solver.setup(sp.csc_matrix((qp.Px, qp.P.indices, qp.P.indptr), shape=qp.P.shape),
                         qp.qvec, sp.csc_matrix((qp.Ax, qp.A.indices, qp.A.indptr),
                                                shape=qp.A.shape), qp.l, qp.u, **kwargs)
            P_f, A_f, age = qp.Px.copy(), qp.Ax.copy(), 0
        elif self.keeps_factorisation(state, cold):
            q, lo, up = self.corrected_vectors(state, x0, y0)
            solver.update(q=q, l=lo, u=up)
            P_f, A_f, age = state.P_factorised, state.A_factorised, state.age + 1
            reused += 1
        else:
            solver.update(q=qp.qvec, l=qp.l, u=qp.u, Px=qp.Px, Ax=qp.Ax)
            P_f, A_f, age = qp.Px.copy(), qp.Ax.copy(), 0
        res, iterations, (x, y, code, converged, ok) = self._run(solver, x0, y0, cold,
                                                                 continuing)
        new_state = WorkspaceState(P_factorised=P_f, A_factorised=A_f, age=age,
                                   converged=ok and converged, rho=self._rho(solver),
                                   reused=reused, stamp=next(_STAMPS),
                                   unfinished=not ok and (cold or continuing))
        self._keep(new_state.stamp, solver)
        return QpResult(x=x, y=y, ok=ok, iterations=iterations, status=str(res.info.status),
                        converged=converged, factorised=age == 0, state=new_state)

    def _run(self, solver, x0: np.ndarray, y0: np.ndarray, cold: bool, continuing: bool):
        """Warm-starts (or, ``continuing``, goes on from the workspace's own iterate with the
        warm caps) and solves; retries once from an unusable iterate at the cap."""
        if continuing:
            cold = False
        else:
            solver.warm_start(x=x0, y=y0)
        if cold:
            solver.update_settings(max_iter=self.cold_max_iter)
        res = solver.solve(raise_error=False)
        if cold:
            solver.update_settings(max_iter=self.settings.max_iter)
        iterations = int(res.info.iter)
        out = self._result(res)
        _, _, code, _, ok = out
        if not ok and self.retry_max_iter > 0 and not cold \
                and code == self._osqp.SolverStatus.OSQP_MAX_ITER_REACHED:
            # Iteration cap hit far from feasibility: continue once from the last iterate.
            solver.warm_start(x=res.x, y=res.y)
            solver.update_settings(max_iter=self.retry_max_iter)
            res = solver.solve(raise_error=False)
            solver.update_settings(max_iter=self.settings.max_iter)
            iterations += int(res.info.iter)
            out = self._result(res)
        return res, iterations, out

    def _keep(self, stamp: int, solver) -> None:
        """Caches a workspace under its new stamp, dropping the least recently used."""
        self._workspaces[stamp] = solver
        while len(self._workspaces) > self.max_workspaces:
            self._workspaces.popitem(last=False)

    @staticmethod
    def _rho(solver) -> float:
        """OSQP's current ADMM step size (the Python wrapper keeps only the initial one)."""
        return float(solver._solver.get_settings().rho)

    def keeps_factorisation(self, state: WorkspaceState, cold: bool) -> bool:
        """Whether a solve after ``state`` may keep OSQP's factorised matrices (see
        :meth:`corrected_vectors`) for the QP's current data.

        Not on a cold start, not after an unconverged or failed solve, at most ``reuse_max``
        cycles in a row, and only while, in every block of the matrices that the linearisation
        writes and at every knot, no entry moved by more than ``reuse_rtol`` of that knot's
        largest entry (floored at 1e-3 of the block's largest): Jacobians drift slowly from one
        cycle to the next, while an MP switching inside the horizon changes weights and
        force-model blocks at a knot by orders of magnitude and so always refactorises. Never
        while force control is active somewhere in the horizon (then the inexact matrices cost
        OSQP iterations and brake a snap-fit latch's release worse).
        """
        if cold or not state.converged or state.age >= self.reuse_max:
            return False
        qp = self.qp
        if np.any(qp.Ax[self._force_pos]) or np.any(state.A_factorised[self._force_pos]):
            return False
        for in_P, pos in self._varying:
            new, old = (qp.Px, state.P_factorised) if in_P else (qp.Ax, state.A_factorised)
            d = np.abs(new[pos] - old[pos]).max(axis=1)
            o = np.abs(old[pos]).max(axis=1)
            if np.any(d > self.reuse_rtol * np.maximum(o, 1e-3 * o.max())):
                return False
        return True

    def corrected_vectors(self, state: WorkspaceState, x0: np.ndarray, y0: np.ndarray):
        """``(q, l, u)`` of the QP on the factorised matrices ``P_f, A_f`` of ``state``.

        The vectors carry the exact linearisation's gradient, constraint values and (adjoint)
        Lagrangian gradient at the linearisation point ``x0`` (dual estimate ``y0``): an
        inexact-Jacobian SQP step whose fixed point is the exact one (the adjoint-based, "level
        C" iteration of the multi-level iteration schemes; Kirches, Wirsching, Bock, Schlöder,
        J. Process Control 22 (2012)). With OSQP's KKT ``P x + q + A' y = 0``::

            q_f = q + (P - P_f) x0 + (A - A_f)' y0,    l_f, u_f = l, u + (A_f - A) x0.

        No matrix changes, so OSQP skips its rescaling and KKT refactorisation.
        """
        qp = self.qp
        dP = sp.csc_matrix((qp.Px - state.P_factorised, qp.P.indices, qp.P.indptr),
                           shape=qp.P.shape)
        dA = sp.csc_matrix((qp.Ax - state.A_factorised, qp.A.indices, qp.A.indptr),
                           shape=qp.A.shape)
        d_diag = dP.data[qp.P_diag_pos]
        gP = dP @ x0 + dP.T @ x0
        gP[qp.P_diag_cols] -= d_diag * x0[qp.P_diag_cols]
        q = qp.qvec + gP + dA.T @ y0
        shift = -(dA @ x0)
        lo = np.where(qp.l > -BIG, qp.l + shift, qp.l)
        up = np.where(qp.u < BIG, qp.u + shift, qp.u)
        return q, lo, up

    def _result(self, res):
        """(x, y, status code, converged, usable) of an OSQP result."""
        qp = self.qp
        code = res.info.status_val
        x = np.array(res.x)
        y = np.array(res.y)
        converged = code in self._solved_codes
        ok = code in self._usable_codes and bool(np.all(np.isfinite(x)))
        if ok and not converged:
            # An unconverged iterate is used only if it (nearly) satisfies the constraints.
            Axv = qp.A @ x
            viol = np.max(np.maximum(Axv - qp.u, 0.0) + np.maximum(qp.l - Axv, 0.0))
            ok = viol <= self.max_primal_residual
        return x, y, code, converged, ok
