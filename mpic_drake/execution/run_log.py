"""Recording a closed-loop run: the ``RunLogger`` LeafSystem and the ``RunLog`` it produces.

The logger samples the signals that the paper plots (Figs. 3-8) and that the run report needs at
the MPC rate: robot state, TCP pose, elbow position, wrench estimate, progress ``(s, sdot, sddot)``,
the solver statistics and the task status. Abstract inputs are optional so the logger can sit in
any diagram; unconnected inputs are simply not recorded.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import Value
from pydrake.systems.framework import LeafSystem

from mpic_drake.messages import (
    NQ,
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
        """Writes the log to an ``.npz`` file."""
        np.savez_compressed(path, **{k: np.asarray(v) for k, v in self.__dict__.items()})


class RunLogger(LeafSystem):
    """Samples the run's signals every ``period`` seconds into a :class:`RunLog`.

    Args:
        period: sampling period (s); the MPC period by default.
    """

    _VECTOR_INPUTS = {PORT_ROBOT_STATE: 2 * NQ, PORT_TCP_POSE: 7, PORT_ELBOW_POSITION: 3,
                      PORT_WRENCH_ESTIMATE: 6, PORT_PROGRESS: 3, "insertion_depth": 1}

    def __init__(self, period: float = 0.01):
        super().__init__()
        self._vector_ports = {
            name: self.DeclareVectorInputPort(name, size)
            for name, size in self._VECTOR_INPUTS.items()
        }
        self._stats_port = self.DeclareAbstractInputPort(PORT_SOLVER_STATS, Value(SolverStats()))
        self._status_port = self.DeclareAbstractInputPort(PORT_TASK_STATUS, Value(TaskStatus()))
        self.DeclarePeriodicPublishEvent(period, 0.0, self._record)
        self.clear()

    def clear(self) -> None:
        """Drops everything recorded so far."""
        self._rows: dict[str, list] = {name: [] for name in
                                       ["t", *self._VECTOR_INPUTS, "stats", "status"]}

    def _record(self, context) -> None:
        rows = self._rows
        rows["t"].append(context.get_time())
        for name, port in self._vector_ports.items():
            # A vector port's Eval already returns a fresh array (a copy of the cached value).
            rows[name].append(port.Eval(context) if port.HasValue(context)
                              else np.full(self._VECTOR_INPUTS[name], np.nan))
        rows["stats"].append(self._stats_port.Eval(context)
                             if self._stats_port.HasValue(context) else SolverStats())
        rows["status"].append(self._status_port.Eval(context)
                              if self._status_port.HasValue(context) else TaskStatus())

    def log(self) -> RunLog:
        """Returns the samples recorded so far as a :class:`RunLog`."""
        rows = self._rows
        n = len(rows["t"])

        def arr(name):
            size = self._VECTOR_INPUTS[name]
            return np.array(rows[name]).reshape(n, size)

        state = arr(PORT_ROBOT_STATE)
        stats: list[SolverStats] = rows["stats"]
        status: list[TaskStatus] = rows["status"]
        return RunLog(
            t=np.array(rows["t"]), q=state[:, :NQ], v=state[:, NQ:], tcp_pose=arr(PORT_TCP_POSE),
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
        )


def percentile_summary(x) -> dict:
    """``{median, p95, p99, max}`` of a sample (all None when it is empty): the solve-time
    statistics of the run report (issue 7's keys) and of ``mpic-drake bench mpc``."""
    x = np.asarray(x, dtype=float)
    if x.size == 0:
        return {"median": None, "p95": None, "p99": None, "max": None}
    return {"median": float(np.median(x)), "p95": float(np.percentile(x, 95)),
            "p99": float(np.percentile(x, 99)), "max": float(np.max(x))}
