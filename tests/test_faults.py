"""Tests of the faults and perturbations as options: parsing, the WrenchFaults
system's outputs through FixValue inputs, the solver wrapper's seeded rates, the board offset in
the built station, and the CLI's errors."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from mpic_drake.cli.main import main as mpic_drake
from mpic_drake.dmp import MpDmps, TaskDmps
from mpic_drake.execution.closed_loop import RunOptions, build_closed_loop, simulate
from mpic_drake.execution.faults import (
    FaultySolver,
    InjectedSolverError,
    WrenchFaults,
    offset_board_pose,
    parse_fault,
    perturbations_report,
    spike_direction,
)
from mpic_drake.messages import PORT_PROGRESS, PORT_WRENCH_ESTIMATE
from mpic_drake.station.build import StationConfig
from mpic_drake.station.config import PoseConfig
from mpic_drake.task.schema import MP, ControlStrategy, Objective, Skill, Task
from mpic_drake.task.validation import validate_task

PERIOD = 0.01
PRESS = np.array([0.0, 0.0, -5.0, 0.1, 0.2, 0.0])  # pressing down (docs/architecture.md §3)


# Parsing -------------------------------------------------------------------------------------


def test_parse_fault_reads_every_kind():
    f = parse_fault("ft-nan:0.6:0.05")
    assert (f.kind, f.values, f.text) == ("ft-nan", (0.6, 0.05), "ft-nan:0.6:0.05")
    assert f.value("S") == 0.6 and f.value("DURATION") == 0.05
    assert parse_fault("ft-spike:0.5:200").value("NEWTONS") == 200.0
    assert parse_fault("ft-stale:0.2:0.1").value("DURATION") == 0.1
    assert parse_fault("solver-error:0.01").value("RATE") == 0.01
    d = parse_fault("solver-delay:0.1:50")
    assert (d.value("RATE"), d.value("MS")) == (0.1, 50.0)


@pytest.mark.parametrize("text, message", [
    ("ft-nan:0.6", "ft-nan needs S:DURATION, got '0.6'"),
    ("ft-nan", "ft-nan needs S:DURATION, got ''"),
    ("ft-spike:0.5:200:3", "ft-spike needs S:NEWTONS, got '0.5:200:3'"),
    ("solver-delay:0.1", "solver-delay needs RATE:MS, got '0.1'"),
    ("ft-nan:abc:0.05", "ft-nan: S must be a number, got 'abc'"),
    ("ft-nan:1.5:0.05", r"ft-nan: S must be in \[0, 1\], got 1.5"),
    ("ft-stale:0.5:0", "ft-stale: DURATION must be > 0 s, got 0"),
    ("ft-spike:0.5:nan", "ft-spike: NEWTONS must be finite, got 'nan'"),
    ("solver-error:2", r"solver-error: RATE must be in \[0, 1\], got 2"),
    ("solver-delay:0.5:-1", "solver-delay: MS must be >= 0, got -1"),
    ("ft-glitch:0.5", "unknown fault 'ft-glitch' in 'ft-glitch:0.5', valid: ft-nan, "),
])
def test_parse_fault_rejects_bad_strings_with_clear_messages(text, message):
    with pytest.raises(ValueError, match=message):
        parse_fault(text)


def test_cli_exits_2_on_a_bad_fault_and_a_bad_board_offset(capsys):
    assert mpic_drake(["demo", "peg-in-hole", "--fault", "ft-nan:0.6"]) == 2
    assert "ft-nan needs S:DURATION, got '0.6'" in capsys.readouterr().err
    assert mpic_drake(["run", "task.yaml", "--board-offset", "0.005", "inf", "0"]) == 2
    assert "not a finite number: 'inf'" in capsys.readouterr().err


def test_perturbations_report_records_faults_and_board_offset():
    options = RunOptions(faults=(parse_fault("ft-nan:0.6:0.05"), parse_fault("solver-error:0")),
                         board_offset=(0.005, 0.0, 2.0))
    assert perturbations_report(options) == {
        "faults": ["ft-nan:0.6:0.05", "solver-error:0"],
        "board_offset": {"dx_m": 0.005, "dy_m": 0.0, "dyaw_deg": 2.0}}
    wrapped = FaultySolver(_CountingSolver(), options.faults)
    assert perturbations_report(options, wrapped)["injected_solver_errors"] == 0


# WrenchFaults ----------------------------------------------------------------------------------


class _FaultRig:
    """A WrenchFaults with fixed inputs, advanced by a Simulator."""

    def __init__(self, *texts):
        self.system = WrenchFaults([parse_fault(t) for t in texts], PERIOD)
        self.sim = Simulator(self.system)
        self.ctx = self.sim.get_mutable_context()
        self.set(PRESS, 0.0)
        self.sim.Initialize()

    def set(self, wrench, s):
        self.system.GetInputPort(PORT_WRENCH_ESTIMATE).FixValue(self.ctx, np.asarray(wrench))
        self.system.GetInputPort(PORT_PROGRESS).FixValue(self.ctx, [s, 0.1, 0.0])

    def at(self, k) -> np.ndarray:
        """The output at the k-th period (advanced to it). Inputs set after ``at(k)`` are those
        at the k-th period: its update runs when the simulator goes on."""
        self.sim.AdvanceTo(k * PERIOD)
        return np.array(self.system.GetOutputPort(PORT_WRENCH_ESTIMATE).Eval(self.ctx))


def test_ft_nan_window_starts_when_s_reaches_S_and_lasts_its_duration():
    rig = _FaultRig("ft-nan:0.5:0.05")
    assert np.array_equal(rig.at(3), PRESS)  # s < S: untouched
    rig.set(PRESS, 0.5)  # s reaches S at t = 0.03
    outputs = [rig.at(k) for k in range(3, 12)]
    assert all(np.all(np.isnan(w)) for w in outputs[:5])  # t = 0.03 ... 0.07: 5 samples
    assert all(np.array_equal(w, PRESS) for w in outputs[5:])  # ends at 0.08, never again
    rig.set(PRESS, 0.2)  # s going back does not matter
    assert np.array_equal(rig.at(15), PRESS)


def test_ft_spike_adds_newtons_along_the_force_for_one_sample():
    rig = _FaultRig("ft-spike:0.3:200")
    assert np.array_equal(rig.at(1), PRESS)
    rig.set(PRESS, 0.3)
    first, second = rig.at(1), rig.at(2)
    assert np.allclose(first[:3], [0.0, 0.0, -205.0]) and np.array_equal(first[3:], PRESS[3:])
    assert np.array_equal(second, PRESS)
    assert np.array_equal(spike_direction(np.array([0.1, 0.0, 0.2])), [0.0, 0.0, -1.0])
    assert np.allclose(spike_direction(np.array([3.0, 4.0, 0.0])), [0.6, 0.8, 0.0])


def test_ft_stale_holds_the_value_of_the_start_for_its_duration():
    rig = _FaultRig("ft-stale:0.4:0.03")
    assert np.array_equal(rig.at(1), PRESS)
    rig.set(PRESS, 0.4)
    assert np.array_equal(rig.at(1), PRESS)  # starts at t = 0.01 with the value then
    changed = PRESS + [1.0, 2.0, -3.0, 0.0, 0.0, 0.5]
    assert np.array_equal(rig.at(2), PRESS)
    rig.set(changed, 0.45)
    assert np.array_equal(rig.at(2), PRESS) and np.array_equal(rig.at(3), PRESS)
    assert np.array_equal(rig.at(4), changed)  # 0.03 s after the start


def test_wrench_faults_apply_in_order_and_restart_with_a_fresh_context():
    rig = _FaultRig("ft-stale:0.0:0.05", "ft-spike:0.0:10")
    first = rig.at(0)
    assert np.allclose(first[:3], PRESS[:3] * 3.0)  # |f| 5 N + 10 N along f, on the held value
    assert np.array_equal(rig.at(1), PRESS)  # the spike is over
    rig.set(PRESS * 2, 0.5)
    assert np.array_equal(rig.at(2), PRESS)  # the held value
    fresh = rig.system.CreateDefaultContext()
    rig.system.GetInputPort(PORT_WRENCH_ESTIMATE).FixValue(fresh, PRESS * 2)
    rig.system.GetInputPort(PORT_PROGRESS).FixValue(fresh, [0.0, 0.0, 0.0])
    fresh.SetTime(0.02)  # a new run: its own start, its own held value (not the old PRESS)
    out = rig.system.GetOutputPort(PORT_WRENCH_ESTIMATE).Eval(fresh)
    assert np.allclose(out[:3], PRESS[:3] * 4.0) and np.array_equal(out[3:], PRESS[3:] * 2)


# FaultySolver ----------------------------------------------------------------------------------


class _CountingSolver:
    name = "counting"

    def __init__(self):
        self.solves = 0
        self.sqp = self

    def solve(self, *args, **kwargs):
        self.solves += 1
        return "result"


def _errors(solver, n) -> list[bool]:
    out = []
    for _ in range(n):
        try:
            solver.solve(None, None, state=None)
            out.append(False)
        except InjectedSolverError:
            out.append(True)
    return out


def test_solver_error_raises_at_its_rate_repeatably_per_seed():
    inner = _CountingSolver()
    solver = FaultySolver(inner, [parse_fault("solver-error:0.2")], seed=3)
    first = _errors(solver, 2000)
    assert 0.17 < np.mean(first) < 0.23
    assert inner.solves == first.count(False) and solver.errors == sum(first)
    solver.reset()
    assert _errors(solver, 2000) == first
    other = FaultySolver(_CountingSolver(), [parse_fault("solver-error:0.2")], seed=4)
    assert _errors(other, 2000) != first
    assert not issubclass(InjectedSolverError, (RuntimeError, ValueError))
    never = FaultySolver(_CountingSolver(), [parse_fault("solver-error:0")], seed=3)
    assert not any(_errors(never, 100))


def test_solver_delay_sleeps_at_its_rate_and_the_sqp_entry_draws_too(monkeypatch):
    sleeps = []
    monkeypatch.setattr("mpic_drake.execution.faults.time.sleep", sleeps.append)
    inner = _CountingSolver()
    solver = FaultySolver(inner, [parse_fault("solver-delay:0.25:50")], seed=0)
    for k in range(1000):
        (solver.sqp if k % 2 else solver).solve(None, None)
    assert inner.solves == 1000 and solver.calls == 1000
    assert len(sleeps) == solver.delays and 0.21 < solver.delays / 1000 < 0.29
    assert set(sleeps) == {0.05}
    assert solver.name == "counting"  # other attributes are the wrapped solver's
    assert not hasattr(FaultySolver(object(), []), "sqp")
    sleeps.clear()
    both = FaultySolver(_CountingSolver(), [parse_fault("solver-delay:1:5"),
                                            parse_fault("solver-delay:1:7")])
    both.solve(None, None)
    assert sleeps == [0.005, 0.007]  # repeated delay faults each sleep


# In the closed loop ----------------------------------------------------------------------------


def _small_task() -> tuple[Task, TaskDmps]:
    """Two pose-controlled MPs near the start pose, their DMPs fitted on a short line."""
    t = np.linspace(0.0, 1.0, 30)
    p = np.stack([0.6 + 0.0 * t, 0.0 * t, 0.2 - 0.02 * t], axis=1)
    quat = np.tile([0.0, 1.0, 0.0, 0.0], (len(t), 1))
    mps = [MP(name=name, span=span, objective=Objective(segment=k, pose=True),
              strategy=ControlStrategy(preset="cartesian_motion"))
           for k, (name, span) in enumerate((("a", [0.0, 0.5]), ("b", [0.5, 1.0])))]
    task = validate_task(Task(name="small", skills=[Skill(name="s", mps=mps)]))
    dmps = TaskDmps([0.0, 0.5, 1.0], [MpDmps.fit_segment(t, p=p, quat=quat, n_basis=5, name=n)
                                      for n in ("a", "b")])
    return task, dmps


def test_board_offset_moves_the_board_in_the_station_and_not_the_goal():
    task, dmps = _small_task()
    config = StationConfig()
    loop = build_closed_loop(task, dmps, config, RunOptions(board_offset=(0.005, -0.002, 10.0)))
    base = np.asarray(config.board_pose.translation)
    X_WB = np.asarray(loop.station.X_WB)
    assert np.allclose(X_WB[:3, 3], base + [0.005, -0.002, 0.0])
    yaw = np.deg2rad(10.0)
    assert np.allclose(X_WB[:2, 0], [np.cos(yaw), np.sin(yaw)])
    assert loop.goal is None  # the task's goal stays where the demonstration had it
    assert build_closed_loop(task, dmps, config, RunOptions(goal_offset=(0.005, 0.0, 0.0))).goal
    moved = offset_board_pose(PoseConfig(), (0.01, 0.0, -5.0))
    assert moved.rpy_deg[2] == -5.0 and PoseConfig().translation[0] + 0.01 == moved.translation[0]


def test_closed_loop_logs_the_faulty_estimate_and_lets_the_injected_error_escape():
    task, dmps = _small_task()
    options = RunOptions(faults=(parse_fault("ft-nan:0:0.03"),), max_sim_time=0.06,
                         progress_bar=False)
    loop = build_closed_loop(task, dmps, StationConfig(), options)
    log, _ = simulate(loop, options)
    nan = np.all(np.isnan(log.wrench), axis=1)
    assert nan[:3].all() and not nan[3:].any()  # t = 0, 0.01, 0.02
    options = RunOptions(faults=(parse_fault("solver-error:1"),), max_sim_time=0.03,
                         progress_bar=False)
    loop = build_closed_loop(task, dmps, StationConfig(), options)
    try:  # escapes the simulation today (the row); a failed solve once caught
        log, _ = simulate(loop, options)
        assert log.total_failures[-1] >= 1
    except InjectedSolverError:
        pass
    assert loop.controller.solver.errors >= 1
