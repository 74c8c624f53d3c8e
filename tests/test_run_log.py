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


# -- the true contact wrench is held at its peak, never sampled past -------------------------


class _Spikes(LeafSystem):
    """A wrench that is zero but in three 1 ms steps, like a discrete plant's sampled output:
    the value at ``t`` is that of the step ending at ``t``."""

    SPIKES = {13: (2, -7.0), 20: (0, 5.0), 21: (1, 3.0)}  # step (ms) -> (component, value)

    def __init__(self):
        super().__init__()
        self._w = self.DeclareDiscreteState(6)
        self.DeclarePeriodicDiscreteUpdateEvent(0.001, 0.0, self._step)
        self.DeclareStateOutputPort("wrench", self._w)

    def _step(self, context, state):
        w = np.zeros(6)
        k = int(round(context.get_time() * 1000)) + 1  # the step this update computes
        if k in self.SPIKES:
            w[self.SPIKES[k][0]] = self.SPIKES[k][1]
        state.get_mutable_vector(self._w).SetFromVector(w)


def test_the_true_wrench_is_logged_as_its_peak_over_each_period():
    builder = DiagramBuilder()
    source = builder.AddNamedSystem("spikes", _Spikes())
    logger = RunLogger(builder, 0.01, {"true_contact_wrench": source.get_output_port(),
                                       "wrench_estimate": source.get_output_port()})
    simulator = Simulator(builder.Build())
    simulator.AdvanceTo(0.04)
    log = logger.log(simulator.get_context())
    np.testing.assert_allclose(log.t, [0.0, 0.01, 0.02, 0.03, 0.04], atol=1e-12)
    # Sampled, two of the three spikes are missed (13 and 21 ms lie between samples).
    assert np.abs(log.wrench).sum() == 5.0
    # Held, each step's value is in exactly one sample: (10, 20] ms and (20, 30] ms.
    expected = np.zeros((5, 6))
    expected[2, [0, 2]] = [5.0, -7.0]
    expected[3, 1] = 3.0
    np.testing.assert_array_equal(log.true_wrench, expected)
    np.testing.assert_array_equal(log.true_force_peak, [0.0, 0.0, 7.0, 3.0, 0.0])
    assert log.has_true_force()


def test_an_interrupted_run_keeps_the_samples_every_recorder_took():
    diagram, source, logger = _recorded_diagram()
    simulator = Simulator(diagram, _context(diagram, source, 1.0))
    simulator.AdvanceTo(0.3)
    logger.track(simulator.get_mutable_context())
    full = logger.log(logger.context)
    partial = logger.log(logger.context, partial=True)
    # The sample at 0.3 s, whose status update is pending, is not read from the inputs.
    assert len(partial.t) == len(full.t) - 1
    np.testing.assert_array_equal(partial.progress, full.progress[:-1])
    assert partial.task_state == full.task_state[:-1]
    assert not partial.has_true_force()
