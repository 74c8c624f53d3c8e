"""The run's recorders and their RunLog: samples kept per Context, which belong to the task's own
MPs."""

import numpy as np
from pydrake.common.value import Value
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem

from mpic_drake.execution.run_log import RunLog, RunLogger
from mpic_drake.messages import (
    PORT_PROGRESS,
    PORT_SOLVER_STATS,
    PORT_TASK_STATUS,
    SolverStats,
    TaskState,
    TaskStatus,
)


def _log(reaction, task_state):
    n = len(reaction)
    z = np.zeros((n, 7))
    return RunLog(t=0.01 * np.arange(n), q=z, v=z, tcp_pose=z, elbow=z[:, :3], wrench=z[:, :6],
                  progress=z[:, :3], insertion_depth=np.zeros(n), solve_ms=np.zeros(n),
                  iterations=np.zeros(n), reaction=list(reaction), task_state=list(task_state))


def test_nominal_excludes_reactions_the_sample_after_them_and_the_end():
    log = _log(["", "", "spiral", "spiral", "", "", ""],
               ["running"] * 6 + ["succeeded"])
    # Sample 4 still carries the reaction's progress (the MPC takes the event up a cycle
    # later); sample 6 is after the task ended.
    np.testing.assert_array_equal(log.nominal(), [1, 1, 0, 0, 0, 1, 0])


def test_nominal_without_task_status_is_every_sample():
    log = _log([], [])
    log.t = np.arange(3.0)
    assert log.nominal().tolist() == [True, True, True]


# -- the recorders keep their samples in the Context ----------------------------------------


class _Counter(LeafSystem):
    """A test source: a count rising by its ``rate`` parameter every 4 ms, on a progress-like
    vector port and as solver statistics and task status (succeeded from a count of 50)."""

    def __init__(self):
        super().__init__()
        self._rate = self.DeclareNumericParameter(BasicVector([1.0]))
        self._x = self.DeclareDiscreteState(3)
        self.DeclarePeriodicDiscreteUpdateEvent(0.004, 0.0, self._step)
        self.DeclareStateOutputPort(PORT_PROGRESS, self._x)
        self.DeclareAbstractOutputPort(PORT_SOLVER_STATS, lambda: Value(SolverStats()),
                                       self._stats)
        self.DeclareAbstractOutputPort(PORT_TASK_STATUS, lambda: Value(TaskStatus()),
                                       self._status)

    def _count(self, context) -> float:
        return float(context.get_discrete_state(self._x).GetAtIndex(0))

    def _step(self, context, state):
        rate = context.get_numeric_parameter(self._rate).GetAtIndex(0)
        x = self._count(context) + rate
        state.get_mutable_vector(self._x).SetFromVector([x, 2 * x, -x])

    def _stats(self, context, output):
        output.set_value(SolverStats(iterations=int(self._count(context)),
                                     total_failures=int(self._count(context)) // 7))

    def _status(self, context, output):
        x = self._count(context)
        state = TaskState.SUCCEEDED if x >= 50 else TaskState.RUNNING
        output.set_value(TaskStatus(state, active_mp=int(x) // 10, reason=f"count {x:g}"))


def _recorded_diagram():
    builder = DiagramBuilder()
    source = builder.AddNamedSystem("counter", _Counter())
    logger = RunLogger(builder, 0.01, {PORT_PROGRESS: source.GetOutputPort(PORT_PROGRESS)},
                       solver_stats=source.GetOutputPort(PORT_SOLVER_STATS),
                       task_status=source.GetOutputPort(PORT_TASK_STATUS))
    return builder.Build(), source, logger


def _context(diagram, source, rate):
    context = diagram.CreateDefaultContext()
    source.GetMyMutableContextFromRoot(context).get_mutable_numeric_parameter(0).SetAtIndex(
        0, rate)
    return context


def _assert_same_log(a, b):
    for name, value in vars(a).items():
        other = getattr(b, name)
        if isinstance(value, np.ndarray):
            np.testing.assert_array_equal(value, other, err_msg=name)
        else:
            assert value == other, name


def test_each_context_keeps_its_own_log_when_two_run_interleaved():
    diagram, source, logger = _recorded_diagram()
    alone = []
    for rate in (1.0, 3.0):
        simulator = Simulator(diagram, _context(diagram, source, rate))
        simulator.AdvanceTo(0.5)
        alone.append(logger.log(simulator.get_context()))
    assert alone[0].progress[-1, 0] != alone[1].progress[-1, 0]
    simulators = [Simulator(diagram, _context(diagram, source, rate)) for rate in (1.0, 3.0)]
    for t in np.arange(1, 51) * 0.01 + 0.0005:
        for simulator in simulators:
            simulator.AdvanceTo(min(t, 0.5))
    for simulator, expected in zip(simulators, alone, strict=True):
        _assert_same_log(logger.log(simulator.get_context()), expected)


def test_a_reset_context_records_the_same_run_again():
    diagram, source, logger = _recorded_diagram()
    simulator = Simulator(diagram, _context(diagram, source, 2.0))
    simulator.AdvanceTo(0.3)
    first = logger.log(simulator.get_context())
    context = simulator.get_mutable_context()
    diagram.SetDefaultContext(context)
    logger.clear(context)
    source.GetMyMutableContextFromRoot(context).get_mutable_numeric_parameter(0).SetAtIndex(
        0, 2.0)
    context.SetTime(0.0)
    simulator.Initialize()
    simulator.AdvanceTo(0.3)
    _assert_same_log(logger.log(context), first)


def test_every_sample_holds_the_vector_and_abstract_signals_of_one_instant():
    # A run stopping on a sample time (0.3 s) ends with that sample, of every signal.
    diagram, source, logger = _recorded_diagram()
    simulator = Simulator(diagram, _context(diagram, source, 1.0))
    simulator.AdvanceTo(0.3)
    log = logger.log(simulator.get_context())
    np.testing.assert_allclose(log.t, 0.01 * np.arange(31), atol=1e-12)
    count = log.progress[:, 0]
    np.testing.assert_array_equal(count, np.ceil(log.t / 0.004 - 1e-9))
    np.testing.assert_array_equal(log.iterations, count.astype(int))
    np.testing.assert_array_equal(log.total_failures, count.astype(int) // 7)
    np.testing.assert_array_equal(log.active_mp, count.astype(int) // 10)
    assert log.task_reason == [f"count {x:g}" for x in count]
    assert log.task_state == ["running" if x < 50 else "succeeded" for x in count]
    assert log.task_state[-1] == "succeeded"
    assert np.all(np.isnan(log.q)) and np.all(np.isnan(log.insertion_depth))
