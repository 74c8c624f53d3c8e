"""Gauss-Newton SQP on the multiple-shooting QP; one iteration per cycle is the real-time
iteration (RTI, docs/architecture.md §4.3).

Each cycle the OCP of :mod:`mpic_drake.mpc.ocp` is linearised around the previous plan shifted by
one controller period (:mod:`~mpic_drake.mpc.linearize`), written into the fixed-pattern QP
(:mod:`~mpic_drake.mpc.qp`) and solved warm-started (:mod:`~mpic_drake.mpc.osqp_workspace`); its
solution is the new plan.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from mpic_drake.messages import MpWindow
from mpic_drake.mpc.linearize import HorizonLinearizer, MpcProblem
from mpic_drake.mpc.ocp import MpicModel, Trajectory
from mpic_drake.mpc.osqp_workspace import OsqpQpSolver
from mpic_drake.mpc.qp import MultipleShootingQp, constraint_groups


@dataclass
class SolveResult:
    """What one MPC solve returns."""

    traj: Trajectory
    ok: bool
    converged: bool
    qp_iterations: int
    sqp_iterations: int
    cost: float
    solve_time_ms: float
    status: str
    max_slack: float = 0.0
    qp_converged: bool = True


class SqpSolver:
    """Gauss-Newton SQP on the multiple-shooting QP; one iteration per cycle is the RTI.

    Args:
        model: the §4.3 model.
        qp_factory: ``callable(MultipleShootingQp) -> QP solver`` with ``solve(x0, y0)``
            (default: the persistent OSQP workspace).
        name: backend name reported in the statistics.
    """

    def __init__(self, model: MpicModel, qp_factory=None, name: str = "rti"):
        self.model = model
        self.cfg = model.cfg
        self.linearizer = HorizonLinearizer(model)
        self._factory = qp_factory or (lambda qp: OsqpQpSolver(qp))
        self.name = name
        self._qp: MultipleShootingQp | None = None
        self._qp_solver = None
        self._groups = None
        self._y = None
        self._mps = None  # the MP sequence of the last window seen

    def _ensure_qp(self, window: MpWindow) -> None:
        groups = constraint_groups(window)
        if self._qp is None or groups != self._groups:
            # A new constraint kind appeared: a new pattern (rare; happens at most per task).
            self._groups = groups
            self._qp = MultipleShootingQp(self.model, groups)
            self._qp_solver = self._factory(self._qp)
            self._y = None
        if window.mps is not self._mps:
            # A reaction MP (with its own path) replaced the task's: the duals belong to another
            # problem, so the solve starts cold. Warm-started from the insertion's duals, the
            # 3.5 mm plug's press-through spiral failed 5 times in a row and the controller
            # held for good. Back to the task's MPs the duals stay warm (measured: cold there,
            # the RJ45's run to its stop after the press-through hit it with 45 N, not 31 N).
            if self._mps is not None and window.reference is not None:
                self._y = None
            self._mps = window.mps

    @property
    def qp(self) -> MultipleShootingQp | None:
        return self._qp

    def solve(self, problem: MpcProblem, guess: Trajectory, max_sqp_iter: int = 1,
              tol: float = 1e-6, shift_duals: bool = True) -> SolveResult:
        """Runs up to ``max_sqp_iter`` Gauss-Newton iterations from ``guess``.

        Args:
            problem: the cycle's problem.
            guess: the linearisation point (its z_0 is replaced by ``problem.z_init``).
            max_sqp_iter: 1 for the real-time iteration; more to converge.
            tol: convergence threshold on the step's infinity norm.
            shift_duals: shift the stored duals by one knot before the first QP (a new cycle).

        Returns:
            The :class:`SolveResult`; ``traj`` is the last accepted plan (``ok`` is False only
            if the first QP fails).
        """
        t0 = time.perf_counter()
        self._ensure_qp(problem.window)
        qp, qps = self._qp, self._qp_solver
        traj = guess.copy()
        traj.z[0] = problem.z_init
        y = self._y
        if y is not None and shift_duals:
            y = qp.shift_dual(y)
        total_it, ok, converged, status, n_sqp = 0, True, False, "solved", 0
        qp_converged = True
        cost = float("nan")
        max_slack = 0.0
        for _ in range(max_sqp_iter):
            n_sqp += 1
            hq = self.linearizer.linearize(problem, traj)
            qp.fill(hq, problem.z_init)
            x0 = qp.pack(traj)
            res = qps.solve(x0, y)
            total_it += res.iterations
            qp_converged = qp_converged and res.converged
            if not res.ok:
                if n_sqp > 1:
                    # A later iteration failed: keep the plan of the last accepted one.
                    qp_converged, status = False, f"partial ({res.status})"
                else:
                    ok, status = False, res.status
                break
            new = qp.unpack(res.x)
            step = max(np.max(np.abs(new.z - traj.z)), np.max(np.abs(new.w - traj.w)))
            traj = new
            y = res.y
            xs = res.x.copy()
            xs[qp.nz + qp.nw:] = np.maximum(xs[qp.nz + qp.nw:], 0.0)
            cost = qp.objective(xs, hq.const)
            max_slack = float(np.max(qp.slacks(res.x))) if qp.ng else 0.0
            status = res.status
            if step < tol:
                converged = True
                break
        if ok:
            self._y = y
        return SolveResult(traj=traj, ok=ok, converged=converged, qp_iterations=total_it,
                           sqp_iterations=n_sqp, cost=cost,
                           solve_time_ms=1e3 * (time.perf_counter() - t0), status=status,
                           max_slack=max_slack, qp_converged=qp_converged)
