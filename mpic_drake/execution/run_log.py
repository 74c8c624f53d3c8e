"""Recording a closed-loop run: the recorders (``RunLogger``) and the ``RunLog`` they produce.

The recorders sample the signals that the paper plots (Figs. 3-8) and that the run report needs
at the MPC rate: robot state, TCP pose, elbow position, wrench estimate, progress
``(s, sdot, sddot)``, the controller's desired state (Drake's VectorLogSink), the solver
statistics and the task status (:class:`StatusLogger`). The true contact wrench changes within
a period (an impact lasts a few plant steps), so it is not sampled but held: :class:`PeakHold`
keeps its peak over every simulator step of each period, and that peak is what is logged. Every
sample lives in the Context, so one Diagram runs any number of Contexts, one after the other or
interleaved, each with its own log.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.common.value import Value
from pydrake.systems.framework import LeafSystem
from pydrake.systems.primitives import VectorLogSink

from mpic_drake.files import atomic_write
from mpic_drake.messages import (
    NQ,
    PORT_DESIRED_STATE,
    PORT_ELBOW_POSITION,
    PORT_PROGRESS,
    PORT_ROBOT_STATE,
    PORT_SOLVER_STATS,
    PORT_TASK_STATUS,
    PORT_TCP_POSE,
    PORT_WRENCH_ESTIMATE,
    SolverStats,
    TaskStatus,
)
from mpic_drake.station.sensors import PORT_TRUE_CONTACT_WRENCH


@dataclass
class RunLog:
    """Time series of one run, sampled at the logger's period (arrays share the first axis).

    Attributes:
        t: (T,) sample times (s).
        q, v: (T, 7) joint positions and velocities.
        tcp_pose: (T, 7) TCP position and quaternion (w, x, y, z) in world.
        elbow: (T, 3) elbow position in world.
        wrench: (T, 6) wrench estimate (docs/architecture.md §3 convention).
        progress: (T, 3) ``s, sdot, sddot``.
        insertion_depth: (T,) depth of the tool tip below its board feature's entrance (m).
        solve_ms, iterations, solver_status, cost, total_failures: per-sample solver
            statistics (``total_failures``: failed solves so far, fallbacks and holds).
        active_mp, task_state, task_reason, reaction: per-sample task status.
        true_wrench: (T, 6) the true contact wrench (the station's ``true_contact_wrench``),
            per component the value of largest magnitude over the simulator steps since the
            previous sample (:class:`PeakHold`); empty or NaN where not recorded.
        true_force_peak: (T,) the largest norm of its force over the same steps (N).
        desired_state: (T, 14) the command ``[q_d, qdot_d]`` sent to the station (through
            the speed guard, if any); empty or NaN where not recorded.
        speed_guard: (T, 2) the speed guard's ``[beta, speed]`` (its ``guard`` output,
            :mod:`~mpic_drake.mpc.speed_guard`); empty or NaN where not recorded.
    """

    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    tcp_pose: np.ndarray
    elbow: np.ndarray
    wrench: np.ndarray
    progress: np.ndarray
    insertion_depth: np.ndarray
    solve_ms: np.ndarray
    iterations: np.ndarray
    solver_status: list[str] = field(default_factory=list)
    cost: np.ndarray = field(default_factory=lambda: np.zeros(0))
    total_failures: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    active_mp: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    task_state: list[str] = field(default_factory=list)
    task_reason: list[str] = field(default_factory=list)
    reaction: list[str] = field(default_factory=list)
    true_wrench: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))
    true_force_peak: np.ndarray = field(default_factory=lambda: np.zeros(0))
    desired_state: np.ndarray = field(default_factory=lambda: np.zeros((0, 2 * NQ)))
    speed_guard: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))

    def has_true_force(self) -> bool:
        """Whether the true contact force was recorded (finite in every sample)."""
        return (len(self.true_force_peak) == len(self.t) > 0
                and bool(np.all(np.isfinite(self.true_force_peak))))

    def nominal(self) -> np.ndarray:
        """(T,) True where the task's own MPs ran (no reaction motion, task not finished).

        The sample in which a reaction ends is excluded too: the MPC takes up a sequencer event
        in its next cycle (the window's epoch, docs/architecture.md §4.2), so that sample still
        carries the reaction path's progress.
        """
        if not self.reaction:
            return np.ones(len(self.t), dtype=bool)
        in_reaction = np.array([r != "" for r in self.reaction])
        running = np.array([st == "running" for st in self.task_state])
        after = np.concatenate([[False], in_reaction[:-1]])
        return running & ~in_reaction & ~after

    def save(self, path) -> None:
        """Writes the log to an ``.npz`` file (atomically: never a half-written file)."""
        path = Path(path)
        if path.suffix != ".npz":  # as np.savez names it
            path = path.with_name(path.name + ".npz")
        arrays = {k: np.asarray(v) for k, v in self.__dict__.items()}
        atomic_write(path, lambda f: np.savez_compressed(f, **arrays))


class _Samples:
    """An immutable sequence of ``(t, SolverStats, TaskStatus)`` samples: the logger's state.

    Its items never change, so a copy of the Context (or of its State, which Drake makes for
    every unrestricted update) shares them instead of copying the whole history each time.
    """

    __slots__ = ("items",)

    def __init__(self, items: tuple = ()):
        self.items = items

    def __copy__(self):
        return self

    def __deepcopy__(self, memo):
        return self

    def appended(self, item) -> _Samples:
        return _Samples(self.items + (item,))


class StatusLogger(LeafSystem):
    """Samples the solver statistics and the task status (abstract values) every ``period`` s.

    The samples are an abstract state of the Context, appended by a periodic unrestricted update
    (so two Contexts of one Diagram keep two logs). An update at time ``t`` reads its inputs as
    a publish at ``t`` does (before any update at ``t``); the sample at the Context's own time,
    whose update is still pending when a simulation stops there, is read from the inputs by
    :meth:`samples`. Unconnected inputs record default values.

    Args:
        period: sampling period (s).
    """

    def __init__(self, period: float):
        super().__init__()
        self._stats_port = self.DeclareAbstractInputPort(PORT_SOLVER_STATS, Value(SolverStats()))
        self._status_port = self.DeclareAbstractInputPort(PORT_TASK_STATUS, Value(TaskStatus()))
        self._period = float(period)
        self._index = self.DeclareAbstractState(Value(_Samples()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(self._period, 0.0, self._record)

    def _sample(self, context) -> tuple[float, SolverStats, TaskStatus]:
        stats = (self._stats_port.Eval(context) if self._stats_port.HasValue(context)
                 else SolverStats())
        status = (self._status_port.Eval(context) if self._status_port.HasValue(context)
                  else TaskStatus())
        return context.get_time(), stats, status

    def _record(self, context, state) -> None:
        samples = context.get_abstract_state(self._index).get_value()
        state.get_mutable_abstract_state(self._index).set_value(
            samples.appended(self._sample(context)))

    def clear(self, context) -> None:
        """Drops the samples in ``context`` (this system's)."""
        context.SetAbstractState(self._index, _Samples())

    def samples(self, context, up_to: float) -> list[tuple[float, SolverStats, TaskStatus]]:
        """The samples in ``context`` (this system's), with the one at ``up_to`` if pending.

        Args:
            context: this system's context.
            up_to: the last sample time wanted (the vector logs' last time).
        """
        items = list(context.get_abstract_state(self._index).get_value().items)
        if (not items or items[-1][0] < up_to) and context.get_time() == up_to:
            items.append(self._sample(context))
        return items


class PeakHold(LeafSystem):
    """Holds the peak of a wrench over each logging period, so that sampling it misses nothing.

    A discrete update at the start of every simulator step (every plant step at least) folds
    the input into the held peak: per component the value of largest magnitude (its sign
    kept), and the largest norm of the force ``u[:3]``. At each multiple of ``period`` the hold
    restarts. The output is the held peak folded with the present input, so a logger sampling
    it every ``period`` s sees the peak over every step since its previous sample, each step in
    exactly one sample.

    Input ports:
        u: (6,) the wrench (the station's ``true_contact_wrench``).
    Output ports:
        peak: (7,) [per-component peak (6), peak force norm (1)].

    Args:
        period: the logging period (s).
    """

    def __init__(self, period: float):
        super().__init__()
        self._period = float(period)
        self._u = self.DeclareVectorInputPort("u", 6)
        self._held = self.DeclareDiscreteState(7)
        self.DeclarePerStepDiscreteUpdateEvent(self._fold)
        self.DeclareVectorOutputPort("peak", 7, self._calc)

    @staticmethod
    def folded(held, u) -> list[float]:
        """``held`` (7,) with the wrench ``u`` (6,) folded in (on floats: it runs every step)."""
        out = [float(x) for x in held]
        u = [float(x) for x in u]
        for i in range(6):
            if abs(u[i]) > abs(out[i]):
                out[i] = u[i]
        out[6] = max(out[6], math.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2]))
        return out

    def _fold(self, context, discrete_state) -> None:
        k = context.get_time() / self._period
        if abs(k - round(k)) < 1e-6:  # a sample was taken at this time: the hold restarts
            discrete_state.set_value([0.0] * 7)
            return
        discrete_state.set_value(self.folded(context.get_discrete_state_vector().value(),
                                             self._u.Eval(context)))

    def _calc(self, context, output) -> None:
        output.SetFromVector(self.folded(context.get_discrete_state_vector().value(),
                                         self._u.Eval(context)))


class RunLogger:
    """The recorders of one run in a Diagram, sampling every ``period`` s into the Context.

    A :class:`~pydrake.systems.primitives.VectorLogSink` per vector signal (robot state, TCP
    pose, elbow position, wrench estimate, progress, insertion depth, desired state; the true
    contact wrench through a :class:`PeakHold`) and a :class:`StatusLogger` for the solver
    statistics and the task status. Signals not given are recorded as NaN (vectors) or default
    values.

    Args:
        builder: the DiagramBuilder of the Diagram to record.
        period: sampling period (s); the MPC's period in a closed loop.
        vector_sources: output ports by signal name (keys of ``VECTOR_SIGNALS``, at least one:
            the vector logs give the sample times).
        solver_stats: the ``solver_stats`` output port, or None.
        task_status: the ``task_status`` output port, or None.
    """

    VECTOR_SIGNALS = {PORT_ROBOT_STATE: 2 * NQ, PORT_TCP_POSE: 7, PORT_ELBOW_POSITION: 3,
                      PORT_WRENCH_ESTIMATE: 6, PORT_PROGRESS: 3, "insertion_depth": 1,
                      PORT_TRUE_CONTACT_WRENCH: 6, PORT_DESIRED_STATE: 2 * NQ,
                      "speed_guard": 2}

    def __init__(self, builder, period: float, vector_sources: dict, solver_stats=None,
                 task_status=None):
        unknown = set(vector_sources) - set(self.VECTOR_SIGNALS)
        if not vector_sources or unknown:
            raise ValueError(f"RunLogger: vector signals {sorted(vector_sources)}: give at least "
                             f"one, from {', '.join(self.VECTOR_SIGNALS)}")
        self.sinks = {}
        for name, port in vector_sources.items():
            if name == PORT_TRUE_CONTACT_WRENCH:
                hold = builder.AddNamedSystem(f"peak_{name}", PeakHold(period))
                builder.Connect(port, hold.get_input_port())
                port = hold.get_output_port()
            sink = builder.AddNamedSystem(f"log_{name}", VectorLogSink(port.size(), period))
            builder.Connect(port, sink.get_input_port())
            self.sinks[name] = sink
        self.context = None
        self.status_logger = builder.AddNamedSystem("log_status", StatusLogger(period))
        for port, source in ((PORT_SOLVER_STATS, solver_stats), (PORT_TASK_STATUS, task_status)):
            if source is not None:
                builder.Connect(source, self.status_logger.GetInputPort(port))

    def clear(self, context) -> None:
        """Drops every sample recorded in ``context`` (the Diagram's root context).

        A VectorLogSink keeps its log beside the Context's state, so resetting the state
        (``SetDefaultContext``) does not empty it; a new Context starts empty.
        """
        for sink in self.sinks.values():
            sink.FindMutableLog(context).Clear()
        self.status_logger.clear(self.status_logger.GetMyMutableContextFromRoot(context))

    def track(self, context) -> None:
        """Remembers ``context`` (the root context a simulation advances) as :attr:`context`, so
        that a caller whose simulation was interrupted can still read what was recorded."""
        self.context = context

    def log(self, context, partial: bool = False) -> RunLog:
        """The samples recorded so far in ``context`` (the Diagram's root context).

        Args:
            context: the root context.
            partial: the simulation was interrupted (an exception inside a step): the samples
                every recorder has taken, no pending one read from the inputs.
        """
        vectors = {name: sink.FindLog(context) for name, sink in self.sinks.items()}
        t = np.array(next(iter(vectors.values())).sample_times())
        rows = self.status_logger.samples(self.status_logger.GetMyContextFromRoot(context),
                                          t[-1] if len(t) and not partial else -np.inf)
        n = len(t)
        if partial:
            n = min([len(rows)] + [v.num_samples() for v in vectors.values()])
            t, rows = t[:n], rows[:n]
        if len(rows) != n:
            raise RuntimeError(f"RunLogger: {n} vector samples but {len(rows)} status samples")

        def arr(name):
            width = 7 if name == PORT_TRUE_CONTACT_WRENCH else self.VECTOR_SIGNALS[name]
            if name not in vectors:
                return np.full((n, width), np.nan)
            return np.ascontiguousarray(vectors[name].data()[:, :n].T).reshape(n, -1)

        state, true = arr(PORT_ROBOT_STATE), arr(PORT_TRUE_CONTACT_WRENCH)
        stats: list[SolverStats] = [r[1] for r in rows]
        status: list[TaskStatus] = [r[2] for r in rows]
        return RunLog(
            t=t, q=state[:, :NQ], v=state[:, NQ:], tcp_pose=arr(PORT_TCP_POSE),
            elbow=arr(PORT_ELBOW_POSITION), wrench=arr(PORT_WRENCH_ESTIMATE),
            progress=arr(PORT_PROGRESS),
            insertion_depth=arr("insertion_depth")[:, 0],
            solve_ms=np.array([x.solve_time_ms for x in stats]),
            iterations=np.array([x.iterations for x in stats]),
            solver_status=[str(getattr(x.status, "value", x.status)) for x in stats],
            cost=np.array([x.cost for x in stats]),
            total_failures=np.array([x.total_failures for x in stats], dtype=int),
            active_mp=np.array([x.active_mp for x in status], dtype=int),
            task_state=[str(getattr(x.state, "value", x.state)) for x in status],
            task_reason=[x.reason for x in status],
            reaction=[x.reaction for x in status],
            true_wrench=true[:, :6], true_force_peak=true[:, 6],
            desired_state=arr(PORT_DESIRED_STATE), speed_guard=arr("speed_guard"),
        )


def percentile_summary(x) -> dict:
    """``{median, p95, p99, max}`` of a sample (all None when it is empty): the solve-time
    statistics of the run report and of ``mpic-drake bench mpc``."""
    x = np.asarray(x, dtype=float)
    if x.size == 0:
        return {"median": None, "p95": None, "p99": None, "max": None}
    return {"median": float(np.median(x)), "p95": float(np.percentile(x, 95)),
            "p99": float(np.percentile(x, 99)), "max": float(np.max(x))}
