"""The persistent OSQP workspace of the real-time QP (docs/architecture.md §4.3).

``setup`` once, then per cycle ``update`` + ``warm_start``; a cycle may keep the factorised
matrices and correct only the vectors (an adjoint-corrected inexact-Jacobian step).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from mpic_drake.mpc.qp import BIG, MultipleShootingQp


@dataclass
class QpResult:
    x: np.ndarray
    y: np.ndarray | None
    ok: bool
    iterations: int
    status: str
    converged: bool = True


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


class OsqpQpSolver:
    """The persistent OSQP workspace: ``setup`` once, then ``update`` + ``warm_start`` per cycle.

    Args:
        qp: the multiple-shooting QP whose data vectors are read on every solve.
        settings: OSQP settings.
        max_primal_residual: an unconverged (iteration-capped) solution is used only if its
            constraint violation is below this (in the QP's units).
        cold_max_iter: iteration cap when no duals are available to warm-start from.
        retry_max_iter: if a warm-started solve stops at the iteration cap with an unusable
            iterate, it continues once from there with this cap (0: no retry). The predicted
            TCP-speed rows (difference of the PD's ``K_D (q_d - q)`` and the force term, which
            nearly cancel in steady contact) occasionally need ~300 iterations.
        reuse_max: at most this many cycles in a row solve on the matrices OSQP has already
            factorised, with exactly corrected vectors (:meth:`_corrected_vectors`, when
            :meth:`_can_reuse` allows it); 0: refactorise every cycle. Each reuse spares
            OSQP's rescaling and KKT refactorisation, ~1.5 ms of a ~4.5 ms cycle.
        reuse_rtol: relative change of a knot's matrix entries that forces a refactorisation.

    On the benchmark's motion problem (``mpic-drake bench mpc``) reuse cut the median cycle
    from 4.4 to 3.3 ms with the same cost gap to the converged solution (+5.64 %).
    """

    name = "rti"

    def __init__(self, qp: MultipleShootingQp, settings: OsqpSettings | None = None,
                 max_primal_residual: float = 1e-3, cold_max_iter: int = 4000,
                 retry_max_iter: int = 800, reuse_max: int = 5, reuse_rtol: float = 0.05):
        import osqp

        self.reuse_max = int(reuse_max)
        self.reuse_rtol = float(reuse_rtol)
        self.reused = 0  # cycles solved on the factorised matrices (statistics)
        self._Pf = self._Af = None  # the matrices OSQP has factorised (data vectors)
        self._age = 0  # cycles since the last factorisation
        self._last_ok = False
        # Blocks the linearisation rewrites each cycle, as (N, entries per knot) positions.
        self._varying = ([(True, qp.P_pos[name].reshape(qp.N, -1)) for name in ("Hy", "Hsd", "Hw")]
                         + [(False, qp.A_pos[name].reshape(qp.N, -1)) for name in qp.A_pos
                            if name in qp.VARYING_A])
        self._force_pos = np.concatenate([qp.A_pos["G"].ravel(), qp.A_pos["KJ"].ravel()])
        self.retry_max_iter = int(retry_max_iter)
        self.max_primal_residual = max_primal_residual
        # Without duals to warm-start from (first solve, new pattern) OSQP needs far more
        # iterations; this only happens once per task.
        self.cold_max_iter = cold_max_iter
        self._osqp = osqp
        self.qp = qp
        self.settings = settings or OsqpSettings()
        self._solver = None
        self._solved_codes = {osqp.SolverStatus.OSQP_SOLVED}
        self._usable_codes = {osqp.SolverStatus.OSQP_SOLVED,
                              osqp.SolverStatus.OSQP_SOLVED_INACCURATE,
                              osqp.SolverStatus.OSQP_MAX_ITER_REACHED}

    def solve(self, x0: np.ndarray, y0: np.ndarray | None) -> QpResult:
        qp = self.qp
        y0 = np.zeros(qp.m) if y0 is None else y0
        cold = not np.any(y0)
        if self._solver is None:
            self._solver = self._osqp.OSQP()
            self._solver.setup(sp.csc_matrix((qp.Px, qp.P.indices, qp.P.indptr), shape=qp.P.shape),
                               qp.qvec, sp.csc_matrix((qp.Ax, qp.A.indices, qp.A.indptr),
                                                      shape=qp.A.shape), qp.l, qp.u,
                               **self.settings.as_kwargs())
            self._Pf, self._Af, self._age = qp.Px.copy(), qp.Ax.copy(), 0
        elif self._can_reuse(cold):
            q, lo, up = self._corrected_vectors(x0, y0)
            self._solver.update(q=q, l=lo, u=up)
            self._age += 1
            self.reused += 1
        else:
            self._solver.update(q=qp.qvec, l=qp.l, u=qp.u, Px=qp.Px, Ax=qp.Ax)
            self._Pf, self._Af, self._age = qp.Px.copy(), qp.Ax.copy(), 0
        self._solver.warm_start(x=x0, y=y0)
        if cold:
            self._solver.update_settings(max_iter=self.cold_max_iter)
        res = self._solver.solve(raise_error=False)
        if cold:
            self._solver.update_settings(max_iter=self.settings.max_iter)
        iterations = int(res.info.iter)
        x, y, code, converged, ok = self._result(res)
        if not ok and self.retry_max_iter > 0 and not cold \
                and code == self._osqp.SolverStatus.OSQP_MAX_ITER_REACHED:
            # Iteration cap hit far from feasibility: continue once from the last iterate.
            res = self._resolve(res.x, res.y, self.retry_max_iter)
            iterations += int(res.info.iter)
            x, y, code, converged, ok = self._result(res)
        self._last_ok = ok and converged
        return QpResult(x=x, y=y, ok=ok, iterations=iterations,
                        status=str(res.info.status), converged=converged)

    def _resolve(self, x: np.ndarray, y: np.ndarray, max_iter: int):
        """Solves the current QP again from ``(x, y)`` with the iteration cap ``max_iter``."""
        self._solver.warm_start(x=x, y=y)
        self._solver.update_settings(max_iter=max_iter)
        res = self._solver.solve(raise_error=False)
        self._solver.update_settings(max_iter=self.settings.max_iter)
        return res

    def _can_reuse(self, cold: bool) -> bool:
        """Whether this cycle may keep OSQP's factorised matrices (see ``_corrected_vectors``).

        Not on a cold start, not after an unconverged or failed solve, at most ``reuse_max``
        cycles in a row, and only while, in every block of the matrices that the linearisation
        writes and at every knot, no entry moved by more than ``reuse_rtol`` of that knot's
        largest entry (floored at 1e-3 of the block's largest): Jacobians drift by ~0.2 % per
        cycle, while an MP switching inside the horizon changes weights and force-model blocks
        at a knot by orders of magnitude and so always refactorises. Only horizons without
        force control reuse (see the comment below).
        """
        if cold or not self._last_ok or self._age >= self.reuse_max:
            return False
        qp = self.qp
        if np.any(qp.Ax[self._force_pos]) or np.any(self._Af[self._force_pos]):
            # Force control somewhere in the horizon: refactorise every cycle. Measured on the
            # RJ45 insertion, the inexact matrices took more OSQP iterations and braked the
            # latch's release worse (impact 37 N instead of 31 N).
            return False
        for in_P, pos in self._varying:
            new, old = (self.qp.Px, self._Pf) if in_P else (self.qp.Ax, self._Af)
            d = np.abs(new[pos] - old[pos]).max(axis=1)
            o = np.abs(old[pos]).max(axis=1)
            if np.any(d > self.reuse_rtol * np.maximum(o, 1e-3 * o.max())):
                return False
        return True

    def _corrected_vectors(self, x0: np.ndarray, y0: np.ndarray):
        """``(q, l, u)`` of the QP on the factorised matrices ``P_f, A_f`` with the exact
        linearisation's gradient, constraint values and (adjoint) Lagrangian gradient at the
        linearisation point ``x0`` (dual estimate ``y0``): an inexact-Jacobian SQP step whose
        fixed point is the exact one (the adjoint-based, "level C" iteration of the multi-level
        iteration schemes; Kirches, Wirsching, Bock, Schlöder, J. Process Control 22 (2012)).
        With OSQP's KKT ``P x + q + A' y = 0``:

            q_f = q + (P - P_f) x0 + (A - A_f)' y0,    l_f, u_f = l, u + (A_f - A) x0.

        No matrix changes, so OSQP skips its rescaling and KKT refactorisation (~1.5 ms)."""
        qp = self.qp
        dP = sp.csc_matrix((qp.Px - self._Pf, qp.P.indices, qp.P.indptr), shape=qp.P.shape)
        dA = sp.csc_matrix((qp.Ax - self._Af, qp.A.indices, qp.A.indptr), shape=qp.A.shape)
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
