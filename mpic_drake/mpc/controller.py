"""``MpicPfController``: the MPIC-PF LeafSystem (paper §II-D, §II-E; docs/architecture.md §4.3,
§4.4), which every controller period solves the OCP over the horizon with the chosen backend
and commands the plan's first input to the PD loop.
"""

from __future__ import annotations

import contextlib
import copy
import gc
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem

from mpic_drake.messages import (
    NQ,
    PORT_DESIRED_STATE,
    PORT_MP_WINDOW,
    PORT_PATH_REFERENCE,
    PORT_PROGRESS,
    PORT_ROBOT_STATE,
    PORT_SOLVER_STATS,
    PORT_WRENCH_ESTIMATE,
    MpSpec,
    MpWindow,
    PathReference,
    SolverStats,
    SolverStatus,
)
from mpic_drake.mpc.backends import make_solver
from mpic_drake.mpc.linearize import MpcProblem
from mpic_drake.mpc.measurements import MeasurementMonitor, MonitorState
from mpic_drake.mpc.ocp import (
    IA,
    IF,
    IS,
    IV,
    NU,
    KnotData,
    MpicModel,
    OcpConfig,
    Trajectory,
    force_gain,
)
from mpic_drake.robot import panda_params
from mpic_drake.robot.kinematics import PandaKinematics

# Layout of the discrete state vector: [q_d, qdot_d, s, sdot, sddot, t_k, q_min, q_max].
_QD = slice(0, NQ)
_QDD = slice(NQ, 2 * NQ)
_S, _SD, _SDD, _T = range(2 * NQ, 2 * NQ + 4)  # t_k: time of the last update
_QMIN = slice(_T + 1, _T + 1 + NQ)  # joint box of the active MP (outputs are clipped to it)
_QMAX = slice(_T + 1 + NQ, _T + 1 + 2 * NQ)
_NXD = _T + 1 + 2 * NQ


@dataclass
class _Memory:
    """Abstract state: the plan and solver state the next solve starts from, the bookkeeping.

    Attributes:
        plan: the plan of the last update (warm start of the next, shifted by one period).
        solver_state: what the backend's next solve starts from (duals, factorisation; see
            :class:`~mpic_drake.mpc.sqp.SqpState`).
        epoch: the sequencer's epoch seen last.
        cycle: updates so far.
        consecutive_failures, total_failures: failed cycles in a row and in all.
        overruns: solves over the time budget.
        monitor: the measurement monitor's state; fault_cycles: cycles held on a fault.
        solver_error: the exception the solver raised in the last cycle ("" if none).
        stats: the value of the ``solver_stats`` port.
        last_solve: ``(problem, guess, result)`` of the latest solve (see
            :meth:`MpicPfController.last_solve`).
        commands: the joint-rate commands of the recent updates, ``((t_k, qdot_d_k), ...)``
            oldest first, as long back as the delay compensation needs
            (:func:`predict_over_delay`).
    """

    plan: Trajectory | None = None
    solver_state: object = None
    epoch: int | None = None
    cycle: int = 0
    consecutive_failures: int = 0
    total_failures: int = 0
    overruns: int = 0
    monitor: MonitorState = MonitorState()
    fault_cycles: int = 0
    solver_error: str = ""
    stats: SolverStats = SolverStats()
    last_solve: tuple | None = None
    commands: tuple = ()

    def __deepcopy__(self, memo):
        # Drake deep-copies abstract state on every update. ``_update`` never mutates a stored
        # plan (it shifts it into a new one) and the solver states are immutable, so a shallow
        # copy is a valid deep copy here and spares copying the plan's arrays twice per cycle.
        return copy.copy(self)


class MpicPfController(LeafSystem):
    """Model predictive interaction control for path following, as a Drake LeafSystem.

    Every ``period`` (10 ms) the controller measures ``z = [q, q_d, F, s, sdot]`` (``q`` and
    ``F`` from its inputs, ``q_d``, ``s``, ``sdot`` from its own state), solves the OCP over the
    horizon with the chosen backend, warm-started from its previous plan shifted by one period,
    and applies the plan's first input ``w_0 = [qdot_d, sddot]``. Between updates the outputs
    are computed from the state and the time elapsed since the last update, so the 1 kHz PD
    loop sees ``q_d`` advance smoothly with ``qdot_d`` rather than a 10 ms staircase::

        q_d(t) = q_d,k + (t - t_k) qdot_d,k
        s(t) = s_k + (t - t_k) sdot_k + (t - t_k)^2 / 2 sddot_k

    Safety: when the solver fails (it raises any ``Exception``, or returns a non-finite or
    infeasible plan) or overruns ``overrun_ms``, the previous plan shifted by one period is
    applied instead; after ``max_consecutive_failures`` such cycles in a row the controller holds
    position (``qdot_d = 0``, ``sdot = 0``) and reports :attr:`SolverStatus.HOLD` until a solve
    succeeds again. A non-finite robot state or wrench estimate, or a stale estimate, is a fault
    (:mod:`~mpic_drake.mpc.measurements`), never a number: the controller holds the last
    commanded ``q_d`` with ``qdot_d = 0`` and the progress frozen, without solving, reports
    :attr:`SolverStatus.FAULT` with the reason in ``SolverStats.fault``, and resumes (from a
    cold start) once the measurements have been valid for ``resume_s``. Every solve is timed
    against ``budget_ms`` (the period): ``SolverStats.overrun`` and ``overruns``. ``q_d`` is
    always clipped to the active MP's joint box and ``qdot_d`` to its velocity bound, and no
    output is ever NaN.

    A link to a robot delays the loop (docs/architecture.md §2.1): with ``measurement_delay``
    (and ``wrench_delay`` for an estimator's lag) the measured ``q`` and ``F`` are predicted to
    the update's time over their delays with the §4.3 model and the ``qdot_d`` the controller
    commanded meanwhile (:func:`predict_over_delay`) before the OCP starts from them.

    The ``mp_window`` carries the sequencer's discrete events: on a new ``epoch`` with
    ``s_reset`` set, ``s`` jumps to ``s_reset`` (the plan's progress moves with it); a
    ``reference`` replaces the ``path_reference`` input while it is set; ``hold`` holds position
    without solving.

    All of a run's state is in the Context: ``q_d``, ``s`` and the active MP's joint box in the
    discrete state; the plan, the solver's warm start (duals, factorisation:
    :class:`~mpic_drake.mpc.sqp.SqpState`) and the failure counters in the abstract state. The
    solver object only caches (QP patterns, OSQP workspaces), so Contexts of one Diagram run
    independently and a re-initialised Context repeats its run.

    Inputs: ``robot_state`` (14: q, v), ``wrench_estimate`` (6, docs/architecture.md §3),
    ``path_reference`` (abstract :class:`PathReference`), ``mp_window`` (abstract
    :class:`MpWindow`). Outputs: ``desired_state`` (14: q_d, qdot_d), ``progress`` (3: s, sdot,
    sddot), ``solver_stats`` (abstract :class:`SolverStats`).

    Args:
        kinematics: vectorised kinematics of the arm with the tool's TCP
            (``station.kinematics()``).
        backend: solver backend, see :mod:`mpic_drake.mpc.backends`: a name, or a callable
            ``model -> solver`` (a custom backend).
        config: OCP constants (N, T, PD gains, penalties).
        period: controller period (s).
        q_d0: initial ``q_d``; default: the measured ``q`` at initialisation.
        s0: initial progress.
        max_consecutive_failures: failed cycles in a row before holding position.
        overrun_ms: a solve slower than this counts as a failure (``None``: never; wall-clock
            overruns in a simulation depend on the machine's load, so this is off by default).
        budget_ms: a solve slower than this is an overrun, counted and flagged in the
            statistics (default: the period).
        resume_s: after a measurement fault, how long the measurements must be valid before
            the controller resumes (s).
        stale_s: a wrench estimate bitwise unchanged this long while the arm is commanded to
            move is stale (s; None: never), see
            :class:`~mpic_drake.mpc.measurements.MeasurementMonitor`. Off by default: an ideal
            estimator (the §4.3 model plant in free air) reads exactly 0 N while moving; the
            closed loop on the station, whose estimate is live, sets it to
            :data:`~mpic_drake.mpc.measurements.STALE_S`.
        fault_injector: ``callable(cycle) -> bool``; True makes that cycle's solve count as a
            failure (for tests of the safety logic).
        first_sqp_iterations: Gauss-Newton iterations of the first (cold) solve.
        force_gain: gain ``L`` of the observer that initialises the wrench state,
            ``F_0 = F_pred + L (F_meas - F_pred)`` (1: the raw measurement). The §4.3 model
            has no inertia and no ``K_d qdot_d`` feedthrough into the contact force, so
            re-initialising ``F`` from every raw sample over-reacts to a stiff contact.
        measurement_delay: the age ``delta_q`` (s) of the robot state when it reaches the
            controller, counted up to when the controller's command takes effect (the loop's
            delay: a link's status delay plus its command delay). 0 (the default): none. With
            a delay the OCP starts from the state predicted over it
            (:func:`predict_over_delay`), a Smith predictor with the controller's own §4.3
            model and the ``qdot_d`` it commanded meanwhile.
        wrench_delay: how much older (s) the wrench estimate is than the robot state: the
            group delay of the estimator's low-pass (``1 / K_O`` of the momentum observer,
            ``1 / (2 pi f_c)`` of the filtered F/T sensor; docs/architecture.md §2.1). The
            wrench is predicted over ``measurement_delay + wrench_delay``. 0: none.
        **backend_options: passed to :func:`~mpic_drake.mpc.backends.make_solver`.
    """

    def __init__(self, kinematics: PandaKinematics, backend: str = "rti",
                 config: OcpConfig | None = None, period: float = 0.01,
                 q_d0: np.ndarray | None = None, s0: float = 0.0,
                 max_consecutive_failures: int = 5, overrun_ms: float | None = None,
                 fault_injector: Callable[[int], bool] | None = None,
                 first_sqp_iterations: int = 5, force_gain: float = 0.3,
                 budget_ms: float | None = None, resume_s: float = 0.03,
                 stale_s: float | None = None, measurement_delay: float = 0.0,
                 wrench_delay: float = 0.0, **backend_options):
        super().__init__()
        if not period > 0:
            raise ValueError(f"MpicPfController: period must be > 0, got {period}")
        if max_consecutive_failures < 1:
            raise ValueError("MpicPfController: max_consecutive_failures must be >= 1, got "
                             f"{max_consecutive_failures}")
        self.cfg = config or OcpConfig()
        self.model = MpicModel(kinematics, self.cfg)
        self.solver = make_solver(backend, self.model, **backend_options)
        self.backend = backend if isinstance(backend, str) else getattr(self.solver, "name",
                                                                        "custom")
        self.period = float(period)
        self.max_consecutive_failures = int(max_consecutive_failures)
        self.overrun_ms = overrun_ms
        self.budget_ms = 1e3 * self.period if budget_ms is None else float(budget_ms)
        if not self.budget_ms > 0:
            raise ValueError(f"MpicPfController: budget_ms must be > 0, got {self.budget_ms}")
        self.monitor = MeasurementMonitor(resume_s=float(resume_s), stale_s=stale_s)
        self.fault_injector = fault_injector
        self.first_sqp_iterations = int(first_sqp_iterations)
        if not 0.0 < force_gain <= 1.0:
            raise ValueError(f"MpicPfController: force_gain must be in (0, 1], got {force_gain}")
        self.force_gain = float(force_gain)
        for name, value in (("measurement_delay", measurement_delay),
                            ("wrench_delay", wrench_delay)):
            if not (np.isfinite(value) and value >= 0.0):
                raise ValueError(f"MpicPfController: {name} must be >= 0, got {value}")
        self.measurement_delay = float(measurement_delay)
        self.wrench_delay = float(wrench_delay)
        self._q_d0 = None if q_d0 is None else np.asarray(q_d0, dtype=float).reshape(NQ)
        self._s0 = float(s0)

        self._state_port = self.DeclareVectorInputPort(PORT_ROBOT_STATE, 2 * NQ)
        self._wrench_port = self.DeclareVectorInputPort(PORT_WRENCH_ESTIMATE, 6)
        self._reference_port = self.DeclareAbstractInputPort(
            PORT_PATH_REFERENCE, AbstractValue.Make(PathReference()))
        self._window_port = self.DeclareAbstractInputPort(
            PORT_MP_WINDOW, AbstractValue.Make(_placeholder_window()))

        x0 = np.zeros(_NXD)
        x0[_S] = self._s0
        x0[_QMIN] = panda_params.Q_MIN
        x0[_QMAX] = panda_params.Q_MAX
        self._xd = self.DeclareDiscreteState(x0)
        self._mem = self.DeclareAbstractState(AbstractValue.Make(_Memory()))
        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.period, 0.0, self._update)

        self._desired_port = self.DeclareVectorOutputPort(
            PORT_DESIRED_STATE, BasicVector(2 * NQ), self._calc_desired,
            prerequisites_of_calc={self.time_ticket(), self.xd_ticket()})
        self._progress_port = self.DeclareVectorOutputPort(
            PORT_PROGRESS, BasicVector(3), self._calc_progress,
            prerequisites_of_calc={self.time_ticket(), self.xd_ticket()})
        self._stats_port = self.DeclareAbstractOutputPort(
            PORT_SOLVER_STATS, lambda: AbstractValue.Make(SolverStats()), self._calc_stats,
            prerequisites_of_calc={self.abstract_state_ticket(self._mem)})

    # Ports -----------------------------------------------------------------------------------

    def get_robot_state_input_port(self):
        return self._state_port

    def get_wrench_estimate_input_port(self):
        return self._wrench_port

    def get_path_reference_input_port(self):
        return self._reference_port

    def get_mp_window_input_port(self):
        return self._window_port

    def get_desired_state_output_port(self):
        return self._desired_port

    def get_progress_output_port(self):
        return self._progress_port

    def get_solver_stats_output_port(self):
        return self._stats_port

    # Events ------------------------------------------------------------------------------------

    def _initialize(self, context, state):
        xd = state.get_mutable_discrete_state().get_mutable_value(0)
        if self._q_d0 is not None:
            xd[_QD] = self._q_d0
        else:
            xd[_QD] = np.asarray(self._state_port.Eval(context))[:NQ]
        xd[_QDD] = 0.0
        xd[_S] = self._s0
        xd[_SD] = xd[_SDD] = 0.0
        xd[_T] = context.get_time()
        xd[_QMIN] = panda_params.Q_MIN
        xd[_QMAX] = panda_params.Q_MAX
        state.get_mutable_abstract_state(0).set_value(_Memory())

    def _update(self, context, state):
        """One controller cycle: propagate, apply the sequencer's events, solve, write.

        Python's cyclic garbage collector is paused for the cycle (:func:`gc_paused`): a
        collection that falls due meanwhile runs after it, not inside the timed solve.
        """
        with gc_paused():
            self._cycle(context, state)

    def _cycle(self, context, state):
        """The body of :meth:`_update`."""
        t = context.get_time()
        xd_old = np.array(context.get_discrete_state(0).get_value())
        mem: _Memory = copy.copy(context.get_abstract_state(0).get_value())
        window: MpWindow = self._window_port.Eval(context)
        reference: PathReference = window.reference or self._reference_port.Eval(context)

        # Propagate the own states to now (the outputs did the same in between).
        dt = t - xd_old[_T]
        q_d = xd_old[_QD] + dt * xd_old[_QDD]
        s = xd_old[_S] + dt * xd_old[_SD] + 0.5 * dt * dt * xd_old[_SDD]
        sdot = xd_old[_SD] + dt * xd_old[_SDD]
        plan = None if mem.plan is None else mem.plan.shifted(dt, self.model.h)
        s = float(np.clip(self._sequencer_event(mem, window, s, plan), 0.0, 1.0))
        limits = _MpLimits.at(window, s)
        sdot = float(np.clip(sdot, limits.sdot_min, limits.sdot_max))
        q_d = np.clip(q_d, limits.q_min, limits.q_max)
        x = np.asarray(self._state_port.Eval(context))
        F = np.asarray(self._wrench_port.Eval(context))
        moving = bool(np.max(np.abs(xd_old[_QDD])) > self.monitor.moving_speed)
        mem.monitor, fault = self.monitor.check(mem.monitor, t, x, F, moving)
        mem.cycle += 1
        mem.solver_error = ""
        if fault:  # hold without solving; the next solve starts cold
            plan, status, solve_ms, iterations, cost = None, SolverStatus.FAULT, 0.0, 0, np.nan
            mem.fault_cycles += 1
        else:
            q, F = self._compensated(x[:NQ], F, q_d, t, s, window, mem.commands)
            F = self._modelled_wrench(F, limits.mp)
            z_init = self._initial_state(q, F, q_d, s, sdot, plan)
            plan, status, solve_ms, iterations, cost = self._plan(mem, plan, z_init, reference,
                                                                  window)
        overrun = solve_ms > self.budget_ms
        mem.overruns += overrun
        w0 = None if plan is None else plan.w[0]
        if w0 is None or not np.all(np.isfinite(w0)):
            w0 = np.zeros(NU)
            sdot = 0.0
        xd = state.get_mutable_discrete_state().get_mutable_value(0)
        xd[_QD] = q_d
        xd[_QDD] = np.clip(w0[IV], -limits.v_max, limits.v_max)
        xd[_S] = s
        xd[_SD] = sdot
        xd[_SDD] = float(np.clip(w0[IA], -limits.a_max, limits.a_max))
        xd[_T] = t
        xd[_QMIN] = limits.q_min
        xd[_QMAX] = limits.q_max
        mem.plan = plan
        mem.commands = self._recent_commands(mem.commands, t, xd[_QDD])
        mem.stats = SolverStats(solve_time_ms=solve_ms, iterations=int(iterations),
                                status=status, cost=float(cost),
                                consecutive_failures=mem.consecutive_failures,
                                total_failures=mem.total_failures, backend=self.backend,
                                overrun=bool(overrun), overruns=mem.overruns,
                                budget_ms=self.budget_ms, fault=fault,
                                fault_cycles=mem.fault_cycles, error=mem.solver_error)
        state.get_mutable_abstract_state(0).set_value(mem)

    @staticmethod
    def _sequencer_event(mem: _Memory, window: MpWindow, s: float,
                         plan: Trajectory | None) -> float:
        """Applies a new epoch of the sequencer (docs/architecture.md §4.2): ``s_reset`` moves
        ``s`` and the plan's progress with it. Returns the new ``s``."""
        if mem.epoch is None or window.epoch != mem.epoch:
            if mem.epoch is not None and window.s_reset is not None:
                ds = float(window.s_reset) - s
                s = float(window.s_reset)
                if plan is not None:
                    plan.z[:, IS] += ds
            mem.epoch = window.epoch
        return s

    def _compensated(self, q: np.ndarray, F: np.ndarray, q_d: np.ndarray, t: float, s: float,
                     window: MpWindow, commands: tuple) -> tuple[np.ndarray, np.ndarray]:
        """The measured ``q`` and ``F`` predicted over their delays (:func:`predict_over_delay`),
        or as measured without a delay (or should a prediction not be finite)."""
        if self.measurement_delay == 0.0 and self.wrench_delay == 0.0:
            return q, F
        knot = KnotData.from_window(window, np.array([s]))
        q_hat, F_hat = predict_over_delay(self.model, q, F, q_d, t, commands,
                                          self.measurement_delay,
                                          self.measurement_delay + self.wrench_delay,
                                          knot.S[0], knot.K_e[0], bool(knot.active[0]))
        if not (np.all(np.isfinite(q_hat)) and np.all(np.isfinite(F_hat))):
            return q, F
        return q_hat, F_hat

    def _recent_commands(self, commands: tuple, t: float, qdot_d: np.ndarray) -> tuple:
        """``commands`` with the update at ``t`` appended, less those older than the longest
        delay needs (the one in force at ``t - delay`` is kept)."""
        if self.measurement_delay == 0.0 and self.wrench_delay == 0.0:
            return ()
        commands = commands + ((float(t), np.array(qdot_d, dtype=float)),)
        horizon = t - self.measurement_delay - self.wrench_delay
        first = 0
        while first + 1 < len(commands) and commands[first + 1][0] <= horizon:
            first += 1
        return commands[first:]

    @staticmethod
    def _modelled_wrench(F: np.ndarray, mp: MpSpec) -> np.ndarray:
        """The wrench the OCP starts from: the measured ``F``, or for an MP ``mp`` (the one at
        the current progress) whose ``model_wrench`` is ``force_axes`` its components on the
        MP's force axes only (:class:`~mpic_drake.messages.MpSpec`)."""
        if mp.model_wrench == "force_axes":
            return np.where(mp.force_axes, F, 0.0)
        return F

    def _initial_state(self, q: np.ndarray, F: np.ndarray, q_d: np.ndarray, s: float,
                       sdot: float, plan: Trajectory | None) -> np.ndarray:
        """The OCP's initial state ``z = [q, q_d, F, s, sdot]`` from the (finite) measurements.

        ``F`` passes the observer ``F_pred + L (F_meas - F_pred)`` with the plan's prediction.
        """
        if plan is not None and self.force_gain < 1.0:
            F_pred = plan.z[0, IF]
            F = F_pred + self.force_gain * (F - F_pred)
        return np.concatenate([q, q_d, F, [s, sdot]])

    def _plan(self, mem: _Memory, plan: Trajectory | None, z_init: np.ndarray,
              reference: PathReference, window: MpWindow):
        """The cycle's plan: solved, or the shifted previous one, or None (hold).

        Updates the failure counters, the solver state and ``last_solve`` in ``mem``.

        Returns:
            (plan or None, status, solve time (ms), QP iterations, cost).
        """
        if window.hold:
            return None, SolverStatus.HOLD, 0.0, 0, float("nan")
        guess = plan if plan is not None else _rest_plan(z_init, self.cfg.N)
        guess.z[0] = z_init
        res, solve_ms = None, 0.0
        ok = False
        if self.fault_injector is None or not self.fault_injector(mem.cycle):
            res, solve_ms = self._solve(mem, MpcProblem(z_init, reference, window), guess,
                                        first=mem.plan is None)
            ok = res is not None and (
                res.ok and np.all(np.isfinite(res.traj.z)) and np.all(np.isfinite(res.traj.w))
                and (self.overrun_ms is None or solve_ms <= self.overrun_ms))
        iterations, cost = (0, float("nan")) if res is None else (res.qp_iterations, res.cost)
        if ok:
            mem.consecutive_failures = 0
            status = SolverStatus.SOLVED if res.qp_converged else SolverStatus.MAX_ITER
            return res.traj, status, solve_ms, iterations, cost
        mem.consecutive_failures += 1
        mem.total_failures += 1
        if mem.consecutive_failures >= self.max_consecutive_failures or plan is None:
            return None, SolverStatus.HOLD, solve_ms, iterations, cost
        plan.z[0] = z_init  # shifted previous plan, from the measured state
        return plan, SolverStatus.FALLBACK, solve_ms, iterations, cost

    def _solve(self, mem: _Memory, problem: MpcProblem, guess: Trajectory, first: bool):
        """Solves from the run's solver state in ``mem`` and stores the next one there.

        Returns:
            (the :class:`~mpic_drake.mpc.sqp.SolveResult` or None if the solver raised, the
            wall time in ms).
        """
        t0 = time.perf_counter()
        try:
            if first and hasattr(self.solver, "sqp"):
                res = self.solver.sqp.solve(problem, guess, max_sqp_iter=self.first_sqp_iterations,
                                            state=mem.solver_state)
            else:
                res = self.solver.solve(problem, guess, state=mem.solver_state)  # copies guess
        except Exception as exc:  # any error is a failed solve (KeyboardInterrupt still stops)
            res = None
            mem.solver_error = f"{type(exc).__name__}: {exc}"
        solve_ms = 1e3 * (time.perf_counter() - t0)
        if res is not None:
            mem.solver_state = res.state
        mem.last_solve = (problem, guess, res)
        return res, solve_ms

    # Outputs -----------------------------------------------------------------------------------

    def _calc_desired(self, context, output):
        xd = context.get_discrete_state(0).get_value()
        dt = context.get_time() - xd[_T]
        q_d = xd[_QD] + dt * xd[_QDD]
        qdot_d = xd[_QDD]
        q_d = np.clip(q_d, xd[_QMIN], xd[_QMAX])
        output.SetFromVector(np.concatenate([q_d, qdot_d]))

    def _calc_progress(self, context, output):
        xd = context.get_discrete_state(0).get_value()
        dt = context.get_time() - xd[_T]
        s = xd[_S] + dt * xd[_SD] + 0.5 * dt * dt * xd[_SDD]
        output.SetFromVector([s, xd[_SD] + dt * xd[_SDD], xd[_SDD]])

    def _calc_stats(self, context, output):
        output.set_value(context.get_abstract_state(0).get_value().stats)

    # Introspection -----------------------------------------------------------------------------

    def plan(self, context) -> Trajectory | None:
        """The plan of the last update (knots from the update's time on), or None."""
        return context.get_abstract_state(0).get_value().plan

    def last_solve(self, context) -> tuple | None:
        """``(problem, guess, result)`` of the latest solve in ``context`` (for benchmarks and
        debugging: the :class:`~mpic_drake.mpc.linearize.MpcProblem`, the linearisation point
        and the :class:`~mpic_drake.mpc.sqp.SolveResult`, None if the solver raised), or None
        before the first."""
        return context.get_abstract_state(0).get_value().last_solve


def predict_over_delay(model: MpicModel, q: np.ndarray, F: np.ndarray, q_d: np.ndarray,
                       t: float, commands, delay_q: float, delay_F: float, S: np.ndarray,
                       K_e: np.ndarray, active: bool) -> tuple[np.ndarray, np.ndarray]:
    """Predicts a delayed measurement to now with the §4.3 model and the commands sent since.

    A measured ``q`` is ``delay_q`` old and a measured ``F`` is ``delay_F`` old; the controller
    knows what it commanded meanwhile: ``q_d`` now and the piecewise constant ``qdot_d`` of
    its updates (between updates ``q_d`` ramps at ``qdot_d``, docs/architecture.md §2). Over
    each piece ``[t_a, t_b]`` of duration ``d`` with ``v = qdot_d`` the model's exact step
    (``MpicModel``, with ``d`` in place of ``h``) is applied::

        q+   = q_d + d v + phi_d (q - q_d) - gamma_d a D^-1 J^T F,   phi_d = exp(-K_D d),
                                                                  gamma_d = (1 - phi_d) / K_D
        q_d+ = q_d + d v
        F+   = F + d S K_ges J v

    from ``q_d(t - delay) = q_d - sum d v``: ``F`` over the pieces of ``[t - delay_F, t]``,
    ``q`` over those of ``[t - delay_q, t]`` (``J`` at the measured ``q``, frozen as in the
    model's step; ``F`` in the ``q`` step: the predicted ``F`` at the piece's start, the
    measured one before ``t - delay_F``). Before the first command the arm was at rest.

    Args:
        model: the controller's model (its gains ``K_D``, ``D^-1``, ``K_p``, damping).
        q: (7,) measured joint positions, ``delay_q`` old.
        F: (6,) measured wrench, ``delay_F`` old.
        q_d: (7,) the commanded ``q_d`` now.
        t: now (s).
        commands: ``((t_k, qdot_d_k), ...)`` oldest first: ``qdot_d_k`` was commanded from
            ``t_k`` to the next ``t_k`` (the last until ``t``).
        delay_q, delay_F: the delays (s, >= 0).
        S, K_e: (6,) force selection and environment stiffness of the active MP.
        active: whether force control is active (``a`` of the model).

    Returns:
        (q, F) predicted at ``t``.
    """
    if not 0.0 <= delay_q <= delay_F:
        raise ValueError(f"predict_over_delay: need 0 <= delay_q <= delay_F, got {delay_q}, "
                         f"{delay_F}")
    q = np.array(q, dtype=float)
    F = np.array(F, dtype=float)
    if delay_F == 0.0:
        return q, F
    t_q = t - delay_q
    pieces = _pieces(commands, t - delay_F, t, t_q)
    q_d = np.array(q_d, dtype=float) - sum(d * v for _, d, v in pieces)  # at t - delay_F
    J = model.kin.evaluate(q[None]).J_tcp
    KJ = (force_gain(J, model.cfg.kp, K_e[None], S[None], model.cfg.pinv_damping)[0]
          if np.any(S) else np.zeros((6, NQ)))
    a_D_inv_JT = float(active) * model.D_inv[:, None] * J[0].T
    for start, d, v in pieces:
        if start >= t_q:  # q is known from t - delay_q on
            phi = np.exp(-model.K_D * d)
            gamma = (1.0 - phi) / model.K_D
            q = q_d + d * v + phi * (q - q_d) - gamma * (a_D_inv_JT @ F)
        F = F + d * (KJ @ v)
        q_d = q_d + d * v
    return q, F


def _pieces(commands, t_a: float, t_b: float, t_split: float):
    """``[(start, duration, qdot_d), ...]`` of ``commands`` (see :func:`predict_over_delay`)
    covering ``[t_a, t_b]``, split also at ``t_split``; before the first command: at rest."""
    starts = [c[0] for c in commands]
    rates = [np.asarray(c[1], dtype=float) for c in commands]
    if not starts or starts[0] > t_a:
        starts, rates = [t_a] + starts, [np.zeros(NQ)] + rates
    bounds = sorted({t_a, t_b, t_split, *(x for x in starts if t_a < x < t_b)})
    bounds = [x for x in bounds if t_a <= x <= t_b]
    out = []
    for lo, hi in zip(bounds[:-1], bounds[1:], strict=True):
        if hi > lo:
            k = max(i for i, x in enumerate(starts) if x <= lo)
            out.append((lo, hi - lo, rates[k]))
    return out


@contextlib.contextmanager
def gc_paused():
    """Pauses Python's automatic cyclic garbage collection for the ``with`` block (restoring
    it if it was on). Collections fall due by allocation counts, wherever the allocations
    happen: in a showcase run 9 of them (3 ms in all) ran inside the controller's solves
    (docs/architecture.md §8.6)."""
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


@dataclass(frozen=True)
class _MpLimits:
    """The MP that contains the current progress and its bounds (outputs are clipped to them)."""

    mp: MpSpec
    q_min: np.ndarray
    q_max: np.ndarray
    v_max: np.ndarray
    a_max: float
    sdot_min: float
    sdot_max: float

    @staticmethod
    def at(window: MpWindow, s: float) -> _MpLimits:
        idx = window.index(np.array([s]))
        names = ("q_min", "q_max", "qdot_d_max", "sddot_max", "sdot_min", "sdot_max")
        return _MpLimits(window.mps[int(idx[0])],
                         *(window.stacked(name, idx)[0] for name in names))


def _rest_plan(z: np.ndarray, N: int) -> Trajectory:
    """A plan that stays at ``z`` (the cold-start linearisation point)."""
    return Trajectory(np.tile(z, (N + 1, 1)), np.zeros((N, NU)))


def _placeholder_window() -> MpWindow:
    return MpWindow([0.0, 1.0], [MpSpec("unset", 0.0, 1.0)])
