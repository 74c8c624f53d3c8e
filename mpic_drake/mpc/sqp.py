"""Gauss-Newton SQP on the multiple-shooting QP; one iteration per cycle is the real-time
iteration (RTI, docs/architecture.md §4.3).

Each cycle the OCP of :mod:`mpic_drake.mpc.ocp` is linearised around the previous plan shifted by
one controller period (:mod:`~mpic_drake.mpc.linearize`), written into the fixed-pattern QP
(:mod:`~mpic_drake.mpc.qp`) and solved warm-started (:mod:`~mpic_drake.mpc.osqp_workspace`); its
solution is the new plan. What a run carries between cycles is an :class:`SqpState` value.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np

from mpic_drake.messages import MpWindow
from mpic_drake.mpc.linearize import HorizonLinearizer, MpcProblem
from mpic_drake.mpc.ocp import MpicModel, Trajectory
from mpic_drake.mpc.osqp_workspace import OsqpQpSolver
from mpic_drake.mpc.qp import MultipleShootingQp, constraint_groups


@dataclass(frozen=True)
class SqpState:
    """What a run of the SQP carries from one cycle to the next (the controller keeps it in its
    Context).

    Attributes:
        groups: the soft-constraint groups of the QP pattern that ``duals`` belong to.
        mps: the MP sequence of the last window (compared by identity, like the window's own
            caching: the sequencer publishes a new sequence for a reaction MP).
        duals: the QP's duals of the last accepted solve (None: the next solve starts cold).
        qp_state: the QP solver's own state (:class:`~mpic_drake.mpc.osqp_workspace.
            WorkspaceState` for OSQP, None for solvers that keep none).
    """

    groups: tuple[int, ...] = ()
    mps: object = None
    duals: np.ndarray | None = None
    qp_state: object = None

    def entering(self, window: MpWindow) -> SqpState:
        """The state as a cycle on ``window`` starts from it.

        A new QP pattern (a new constraint kind appeared, at most a few times per task) starts
        a fresh QP solver state without duals. When a reaction MP with its own path
        (``window.reference``) replaces the task's MPs the duals belong to another problem and
        are dropped, so that solve starts cold; a new epoch on the same MPs and the return to
        the task's MPs keep them (see docs/architecture.md §4.3).
        """
        groups = constraint_groups(window)
        if groups != self.groups:
            return SqpState(groups, window.mps, None, None)
        duals = self.duals
        if window.mps is not self.mps and self.mps is not None and window.reference is not None:
            duals = None
        return SqpState(groups, window.mps, duals, self.qp_state)


@dataclass
class SolveResult:
    """What one MPC solve returns.

    Attributes:
        traj: the new plan. ok: whether it is usable. converged: the SQP's step met ``tol``.
        qp_iterations, sqp_iterations: iterations of the QP solver (summed) and of the SQP.
        cost: the QP objective of the plan. solve_time_ms: wall time of the solve.
        status: the solver's status text. max_slack: the largest soft-constraint slack.
        qp_converged: whether every QP met its tolerances.
        state: what the next solve of the run starts from (None for stateless solvers).
    """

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
    state: SqpState | None = None


class SqpSolver:
    """Gauss-Newton SQP on the multiple-shooting QP; one iteration per cycle is the RTI.

    The solver keeps no run's state: :meth:`solve` takes an :class:`SqpState` and returns the
    next in its result. It caches one QP (and QP solver) per constraint pattern.

    Args:
        model: the §4.3 model.
        qp_factory: ``callable(MultipleShootingQp) -> QP solver`` with
            ``solve(x0, y0, state) -> QpResult`` (default: the OSQP workspace).
        name: backend name reported in the statistics.
        linearizer: what builds each iteration's :class:`~mpic_drake.mpc.linearize.HorizonQp`,
            ``linearize(problem, guess)`` (default: the numpy
            :class:`~mpic_drake.mpc.linearize.HorizonLinearizer`; the compiled one of issue 13 is
            :class:`~mpic_drake.mpc.compiled.CompiledLinearizer`, whose result is only valid
            until its next call, which suits the solve: each QP is filled at once).
    """

    def __init__(self, model: MpicModel, qp_factory=None, name: str = "rti", linearizer=None):
        self.model = model
        self.cfg = model.cfg
        self.linearizer = linearizer if linearizer is not None else HorizonLinearizer(model)
        self._factory = qp_factory or (lambda qp: OsqpQpSolver(qp))
        self.name = name
        self._patterns: dict[tuple[int, ...], tuple[MultipleShootingQp, object]] = {}

    def _pattern(self, groups: tuple[int, ...]) -> tuple[MultipleShootingQp, object]:
        """The QP of a constraint pattern and its QP solver, built on first use."""
        if groups not in self._patterns:
            qp = MultipleShootingQp(self.model, groups)
            self._patterns[groups] = (qp, self._factory(qp))
        return self._patterns[groups]

    def qp_for(self, window: MpWindow) -> MultipleShootingQp:
        """The QP that solves ``window``'s problems (its data: the last fill)."""
        return self._pattern(constraint_groups(window))[0]

    def solve(self, problem: MpcProblem, guess: Trajectory, max_sqp_iter: int = 1,
              tol: float = 1e-6, shift_duals: bool = True,
              state: SqpState | None = None) -> SolveResult:
        """Runs up to ``max_sqp_iter`` Gauss-Newton iterations from ``guess``.

        Args:
            problem: the cycle's problem.
            guess: the linearisation point (its z_0 is replaced by ``problem.z_init``).
            max_sqp_iter: 1 for the real-time iteration; more to converge.
            tol: convergence threshold on the step's infinity norm.
            shift_duals: shift the run's duals by one knot before the first QP (a new cycle).
            state: the run's state after its previous solve (None: a new run, cold).

        Returns:
            The :class:`SolveResult`; ``traj`` is the last accepted plan (``ok`` is False only
            if the first QP fails), ``state`` continues the run.
        """
        t0 = time.perf_counter()
        state = (state or SqpState()).entering(problem.window)
        qp, qp_solver = self._pattern(state.groups)
        traj = guess.copy()
        traj.z[0] = problem.z_init
        y = state.duals
        if y is not None and shift_duals:
            y = qp.shift_dual(y)
        out = _Iterations(traj)
        qp_state = state.qp_state
        for _ in range(max_sqp_iter):
            out.n_sqp += 1
            hq = self.linearizer.linearize(problem, out.traj)
            qp.fill(hq, problem.z_init)
            res = qp_solver.solve(qp.pack(out.traj), y, qp_state)
            qp_state = res.state
            if not out.accept(qp, res, hq.const):
                break
            y = res.y
            if out.step < tol:
                out.converged = True
                break
        duals = y if out.ok else state.duals
        return SolveResult(traj=out.traj, ok=out.ok, converged=out.converged,
                           qp_iterations=out.qp_iterations, sqp_iterations=out.n_sqp,
                           cost=out.cost, solve_time_ms=1e3 * (time.perf_counter() - t0),
                           status=out.status, max_slack=out.max_slack,
                           qp_converged=out.qp_converged,
                           state=dataclasses.replace(state, duals=duals, qp_state=qp_state))


class _Iterations:
    """The running result of the SQP iterations of one solve."""

    def __init__(self, traj: Trajectory):
        self.traj = traj
        self.n_sqp = self.qp_iterations = 0
        self.ok, self.converged, self.qp_converged = True, False, True
        self.status, self.cost, self.max_slack, self.step = "solved", float("nan"), 0.0, 0.0

    def accept(self, qp: MultipleShootingQp, res, const: float) -> bool:
        """Takes one QP's solution as the new plan; False (and the plan kept) if unusable."""
        self.qp_iterations += res.iterations
        self.qp_converged = self.qp_converged and res.converged
        if not res.ok:
            if self.n_sqp > 1:
                # A later iteration failed: keep the plan of the last accepted one.
                self.qp_converged, self.status = False, f"partial ({res.status})"
            else:
                self.ok, self.status = False, res.status
            return False
        new = qp.unpack(res.x)
        self.step = max(np.max(np.abs(new.z - self.traj.z)), np.max(np.abs(new.w - self.traj.w)))
        self.traj = new
        slacks = res.x.copy()
        slacks[qp.nz + qp.nw:] = np.maximum(slacks[qp.nz + qp.nw:], 0.0)
        self.cost = qp.objective(slacks, const)
        self.max_slack = float(np.max(qp.slacks(res.x))) if qp.ng else 0.0
        self.status = res.status
        return True
