"""Tests of the TaskSequencer LeafSystem: transitions on progress, early transitions, error
conditions and every reaction kind, driven through FixValue inputs and Simulator.AdvanceTo."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from mpic_drake.dmp.tabulated import MpTable, TabulatedPathReference
from mpic_drake.messages import (
    PORT_MP_WINDOW,
    PORT_PATH_REFERENCE,
    PORT_PROGRESS,
    PORT_TASK_STATUS,
    PORT_TCP_POSE,
    PORT_WRENCH_ESTIMATE,
    MpWindow,
    TaskState,
)
from mpic_drake.sequencer.conditions import tcp_path_progress
from mpic_drake.sequencer.system import TaskSequencer
from mpic_drake.task import skills
from mpic_drake.task.schema import (
    MP,
    Conditions,
    ControlStrategy,
    ErrorCondition,
    Objective,
    Reaction,
    Skill,
    Task,
    Threshold,
)
from mpic_drake.task.to_spec import to_mp_specs
from mpic_drake.task.validation import validate_task

POSE = np.array([0.5, 0.1, 0.2, 0.0, 1.0, 0.0, 0.0])  # tool pointing down
# Pressing down on the board (docs/architecture.md §3).
PRESS = np.array([0.0, 0.0, -5.0, 0.0, 0.0, 0.0])


def line_reference(boundaries, starts, ends, grid: int = 11) -> TabulatedPathReference:
    """A reference whose MP ``i`` runs straight from ``starts[i]`` to ``ends[i]`` (tool down)."""
    tables = []
    for p0, p1 in zip(starts, ends, strict=True):
        p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
        s_loc = np.linspace(0.0, 1.0, grid)[:, None]
        tables.append(MpTable(p=p0 + s_loc * (p1 - p0), dp=np.tile(p1 - p0, (grid, 1)),
                              quat=np.tile(POSE[3:], (grid, 1)), omega=np.zeros((grid, 3))))
    return TabulatedPathReference(boundaries, tables)


def board_reference(task: Task) -> TabulatedPathReference:
    """A reference for ``task`` whose MP goals lie 0.2 m below POSE (no goal threshold met)."""
    b = task.boundaries()
    below = [POSE[:3] - [0.0, 0.0, 0.2]] * (len(b) - 1)
    return line_reference(b, below, below)


class Rig:
    """A TaskSequencer in a Simulator with fixed inputs (``seq``: a Context of that one)."""

    def __init__(self, task: Task, connect_pose: bool = True, reference="board",
                 seq: TaskSequencer | None = None):
        self.seq = seq or TaskSequencer(task)
        self.sim = Simulator(self.seq, self.seq.CreateDefaultContext())
        self.ctx = self.sim.get_mutable_context()
        self.connect_pose = connect_pose
        self.set(s=0.0, wrench=np.zeros(6), pose=POSE,
                 reference=board_reference(task) if reference == "board" else reference)
        self.sim.Initialize()

    def set(self, s=None, wrench=None, pose=None, reference=None):
        if s is not None:
            self.seq.get_input_port(0).FixValue(self.ctx, [s, 0.0, 0.0])
        if wrench is not None:
            self.seq.get_wrench_input_port().FixValue(self.ctx, np.asarray(wrench, float))
        if pose is not None and self.connect_pose:
            self.seq.get_tcp_pose_input_port().FixValue(self.ctx, np.asarray(pose, float))
        if reference is not None:
            self.seq.get_path_reference_input_port().FixValue(self.ctx, reference)

    def run(self, dt=0.02, **inputs):
        self.set(**inputs)
        self.sim.AdvanceTo(self.ctx.get_time() + dt)

    @property
    def window(self) -> MpWindow:
        return self.seq.get_mp_window_output_port().Eval(self.ctx)

    @property
    def status(self):
        return self.seq.get_task_status_output_port().Eval(self.ctx)

    @property
    def state(self):
        return self.seq.get_state(self.ctx)


def _mp(name, span, *, errors=(), thresholds=(), duration_s=None, preset="cartesian_motion"):
    wrench = preset == "hybrid_force_motion"
    return MP(name=name, span=list(span), objective=Objective(segment=0, pose=True, wrench=wrench),
              strategy=ControlStrategy(preset=preset),
              conditions=Conditions(errors=list(errors), thresholds=list(thresholds),
                                    duration_s=duration_s))


def _task(*mps_by_skill) -> Task:
    return validate_task(Task(name="t", skills=[Skill(name=f"skill{k}", mps=list(mps))
                                                for k, mps in enumerate(mps_by_skill)]))


def _error(kind, limit=0.05, reaction="hold", **reaction_args):
    return ErrorCondition(kind=kind, limit=limit, reaction=Reaction(kind=reaction,
                                                                    **reaction_args))


def test_ports_use_the_shared_names():
    seq = TaskSequencer(skills.snap_assembly_task("ethernet"))
    assert [seq.get_input_port(i).get_name() for i in range(4)] == [
        PORT_PROGRESS, PORT_WRENCH_ESTIMATE, PORT_TCP_POSE, PORT_PATH_REFERENCE]
    assert [seq.get_output_port(i).get_name() for i in range(2)] == [
        PORT_MP_WINDOW, PORT_TASK_STATUS]


def _plain_peg_task() -> Task:
    """The peg-in-hole task without the approach's and the slide's contact and drop checks,
    whose spans end on progress like the others (the checks have tests of their own)."""
    task = skills.peg_in_hole_task()
    for mp in task.mps()[1:3]:
        mp.conditions.errors = [e for e in mp.conditions.errors
                                if e.kind not in ("missed", "no_contact")]
        mp.conditions.relocate = []
    return validate_task(task)


def test_transition_on_progress_at_below_and_above_every_boundary():
    rig = Rig(_plain_peg_task())
    first = rig.window
    assert first.active == 0 and first.epoch == 0 and first.s_reset is None
    b = rig.window.boundaries
    for i in range(1, len(b) - 1):
        rig.run(s=b[i] - 1e-6)
        assert rig.window.active == i - 1 and rig.status.state == TaskState.RUNNING
        # The MP index of predicted progress values, psi of eq. (10).
        assert rig.window.index([b[i] - 1e-9, b[i], b[i] + 1e-9]).tolist() == [i - 1, i, i]
        rig.run(s=b[i])
        w = rig.window
        assert w.active == i and rig.status.active_mp == i
        assert w.epoch == 0 and w.s_reset is None and not w.hold  # nothing for the MPC to do
        assert rig.status.active_mp_name == rig.seq.task.mps()[i].name
        assert "progress reached" in rig.status.reason
        rig.run(s=b[i] + 1e-6)
        assert rig.window.active == i
    rig.run(s=0.9995)
    assert rig.status.state == TaskState.SUCCEEDED
    assert rig.window.hold and rig.window.epoch == 1


def test_window_object_is_republished_only_on_change():
    rig = Rig(skills.snap_assembly_task("audio"))
    rig.run(s=0.05)
    a = rig.window
    rig.run(s=0.1)
    assert rig.window is a
    # A copy of the Context (Drake deep-copies the state) publishes the same object.
    assert rig.seq.get_mp_window_output_port().Eval(rig.ctx.Clone()) is a
    rig.run(s=0.25)
    assert rig.window is not a and rig.window.active == 1


def test_early_transition_on_a_wrench_threshold_keeps_progress_consistent():
    rig = Rig(skills.peg_in_hole_task())
    rig.run(s=0.3)
    assert rig.window.active == 1  # approach, contact threshold tool f_z > 3 N
    rig.run(s=0.31, wrench=-PRESS)  # pulling up: world f_z > 0 is no contact
    assert rig.window.active == 1
    rig.run(s=0.32, wrench=PRESS)
    w = rig.window
    assert w.active == 2 and w.epoch == 1 and w.s_reset == pytest.approx(0.5)
    assert "early transition" in rig.status.reason and "fz (tool) > 3" in rig.status.reason
    # Until the MPC has jumped, the sequencer evaluates the new MP at s_reset: nothing changes.
    rig.run(s=0.32, wrench=np.zeros(6))
    assert rig.window is w and rig.state.jump_to == pytest.approx(0.5)
    rig.run(s=0.501)
    assert rig.state.jump_to is None and rig.window.active == 2


def test_progress_stalled_just_before_a_boundary_ends_the_mp_with_a_jump():
    from mpic_drake.sequencer.logic import STALL_S, STALL_WINDOW

    # The peg's approach touched the board too lightly for its 3 N threshold, and the MPC
    # stands 1.2e-3 before the slide: after STALL_S the slide starts, s jumping to 0.5.
    rig = Rig(skills.peg_in_hole_task())
    rig.run(s=0.3)
    stall = 0.5 - 0.6 * STALL_WINDOW
    rig.run(s=stall)
    rig.run(STALL_S - 0.05, s=stall)
    assert rig.window.active == 1 and rig.status.state == TaskState.RUNNING
    rig.run(0.1, s=stall)
    w = rig.window
    assert w.active == 2 and w.epoch == 1 and w.s_reset == pytest.approx(0.5)
    assert "progress stalled at s = 0.4988" in rig.status.reason
    assert "s jumps to 0.5" in rig.status.reason
    # Standing before the window, or crossing it within STALL_S (here at a tenth of the
    # approach's nominal path speed), is no stall.
    rig = Rig(skills.peg_in_hole_task())
    rig.run(s=0.3)
    rig.run(2 * STALL_S, s=0.5 - 2 * STALL_WINDOW)
    for k in range(1, 10):
        rig.run(s=0.5 - STALL_WINDOW + k * STALL_WINDOW / 10)
    assert rig.window.active == 1
    rig.run(s=0.5)
    assert rig.window.active == 2 and "progress reached" in rig.status.reason


def test_early_transition_on_a_position_threshold_and_on_duration():
    task = _task([_mp("a", (0.0, 0.5), thresholds=[Threshold(
        signal="position", axis="z", frame="tool", greater=-0.15)]),
        _mp("b", (0.5, 1.0), duration_s=0.05)])
    rig = Rig(task)
    rig.run(s=0.1)
    assert rig.window.active == 0  # tool z = -world z: -0.2 is not > -0.15
    rig.run(s=0.1, pose=POSE - [0, 0, 0.06, 0, 0, 0, 0])  # world z 0.14 -> tool -0.14
    assert rig.window.active == 1 and rig.window.s_reset == 0.5
    rig.run(0.03, s=0.5)
    assert rig.status.state == TaskState.RUNNING
    rig.run(0.05, s=0.52)
    assert rig.status.state == TaskState.SUCCEEDED and "duration" in rig.status.reason
    assert rig.window.s_reset == 1.0 and rig.window.hold


def _goal_task(smaller=0.002):
    """MP 'a' on [0, 0.5] ends when the TCP is less than ``smaller`` above its goal."""
    return _task([_mp("a", (0.0, 0.5), thresholds=[Threshold(
        signal="position", axis="z", frame="goal", smaller=smaller)]), _mp("b", (0.5, 1.0))])


def _goal_reference(dz=0.0) -> TabulatedPathReference:
    """MP 'a' descends to its goal at z = 0.1 + dz; MP 'b' starts elsewhere (z = dz, a jump)."""
    x, y = POSE[:2]
    return line_reference([0.0, 0.5, 1.0], [[x, y, 0.3 + dz], [x, y, dz]],
                          [[x, y, 0.1 + dz], [x, y, dz - 0.1]])


def _at_z(z):
    return np.concatenate([POSE[:2], [z], POSE[3:]])


def test_goal_threshold_compares_the_tcp_with_the_reference_at_the_mps_end():
    rig = Rig(_goal_task(), reference=_goal_reference())
    rig.run(s=0.2, pose=_at_z(0.103))  # 3 mm above the goal: not met
    assert rig.window.active == 0
    # 1 mm above MP a's goal (z = 0.1), not that of MP b's start at s = 0.5 (z = 0): met.
    rig.run(s=0.2, pose=_at_z(0.101))
    assert rig.window.active == 1 and rig.window.s_reset == 0.5
    assert "position z - goal z < 0.002" in rig.status.reason
    # Below the goal counts too (no lower bound given).
    rig = Rig(_goal_task(), reference=_goal_reference())
    rig.run(s=0.2, pose=_at_z(0.05))
    assert rig.window.active == 1


def test_goal_threshold_follows_a_moved_reference():
    moved_down, moved_up = _goal_reference(dz=-0.02), _goal_reference(dz=0.02)
    rig = Rig(_goal_task(), reference=moved_down)  # goal z = 0.08
    rig.run(s=0.2, pose=_at_z(0.101))  # met for the demonstrated goal, 21 mm above this one
    assert rig.window.active == 0
    rig.run(s=0.2, pose=_at_z(0.081))
    assert rig.window.active == 1
    rig = Rig(_goal_task(), reference=_goal_reference())
    rig.run(s=0.2, pose=_at_z(0.115))  # 15 mm above the demonstrated goal
    assert rig.window.active == 0
    rig.run(s=0.25, reference=moved_up)  # the workpiece moved up 2 cm: 5 mm below its goal
    assert rig.window.active == 1


def test_goals_are_evaluated_once_per_reference_object_and_context():
    class Counting(TabulatedPathReference):
        calls = 0

        def evaluate(self, s):
            type(self).calls += 1
            return super().evaluate(s)

    base = _goal_reference()
    counting = Counting(base.boundaries, base.tables)
    rig = Rig(_goal_task(), reference=counting)
    for k in range(5):
        rig.run(s=0.1 + 0.01 * k, pose=_at_z(0.2))
    assert rig.window.active == 0 and Counting.calls == 1
    rig.run(s=0.2, reference=Counting(base.boundaries, base.tables))  # a new (moved) object
    assert Counting.calls == 2
    # The goals are kept in the Context: a new Context evaluates its reference again.
    again = Rig(_goal_task(), reference=counting, seq=rig.seq)
    again.run(s=0.1, pose=_at_z(0.2))
    assert Counting.calls == 3


def test_a_goal_threshold_names_the_missing_reference_input():
    rig = Rig(_goal_task(), reference=None)
    with pytest.raises(ValueError, match=f"MP 'a'.*'{PORT_PATH_REFERENCE}' input.*not connected"):
        rig.run(s=0.2)
    # A reference of another task (other boundaries) is an error too.
    x, y, z = POSE[:3]
    other = line_reference([0.0, 0.3, 1.0], [[x, y, z]] * 2, [[x, y, z]] * 2)
    rig = Rig(_goal_task(), reference=other)
    with pytest.raises(ValueError, match="boundaries"):
        rig.run(s=0.2)


def test_timeout_triggers_the_error_reaction():
    task = _task([_mp("a", (0.0, 0.5), errors=[_error("timeout", 0.1, "hold")]),
                  _mp("b", (0.5, 1.0))])
    rig = Rig(task)
    rig.run(0.05, s=0.1)
    assert rig.status.state == TaskState.RUNNING
    rig.run(0.1, s=0.2)
    assert rig.status.state == TaskState.FAILED and "timeout" in rig.status.reason
    w = rig.window
    assert w.hold and w.epoch == 1 and w.active == 0
    rig.run(0.1, s=0.6)
    assert rig.window is w  # a failed task stays failed


def test_stuck_when_the_plan_runs_ahead_of_a_standing_tcp():
    """A plan whose s runs on while the TCP stands (an exact path-following plan keeps s
    moving where the force-controlled axis has no position error to hold it back) is stuck
    once s is further ahead of the TCP's own progress along the path than the MP's path speed
    makes in the condition's limit; a TCP that follows its path behind s is not."""
    task = _task([_mp("a", (0.0, 1.0), errors=[ErrorCondition(
        kind="stuck", limit=0.5, min_progress=0.01, reaction=Reaction(kind="hold"))])])
    lead_max = 0.1 * 0.5  # the preset's sdot_ref 0.1 /s for 0.5 s
    top, bottom = POSE[:3], POSE[:3] - [0.0, 0.0, 0.1]
    ref = line_reference(task.boundaries(), [top], [bottom])
    rig = Rig(task, reference=ref)
    at = lambda s: np.concatenate([top + s * (bottom - top), POSE[3:]])  # noqa: E731
    for k in range(20):  # the TCP 0.03 behind s: moving, never stuck
        s = 0.1 + 0.01 * k
        rig.run(0.05, s=s, pose=at(s - 0.03))
    assert rig.status.state == TaskState.RUNNING
    assert rig.state.path_near == pytest.approx(0.26, abs=0.005)
    stand = at(0.27)
    for s in (0.29, 0.31):  # s goes on, the TCP stands: s - path_s under lead_max
        rig.run(0.05, s=s, pose=stand)
    assert rig.status.state == TaskState.RUNNING
    rig.run(0.05, s=0.27 + lead_max + 0.01, pose=stand)
    assert rig.status.state == TaskState.FAILED
    reason = rig.status.reason
    assert "stuck: the TCP is at s = 0.27" in reason and "more than 0.05 ahead" in reason, \
        reason
    rig = Rig(task, reference=ref, connect_pose=False)  # no TCP pose: s alone counts
    for k in range(20):
        rig.run(0.05, s=0.2 + 0.02 * k)
    assert rig.status.state == TaskState.RUNNING


def test_tcp_path_progress_passes_a_pause_of_the_path_at_once():
    """Where the reference stands still (the worker paused), a TCP at that point has reached
    the pause's end; beyond it, the nearest reference point (within the tolerance) counts."""
    grid = 101
    s_loc = np.linspace(0.0, 1.0, grid)
    z = 0.2 - 0.1 * np.clip((s_loc - np.where(s_loc > 0.6, 0.3, 0.0)) / 0.7, 0.0, None)
    z[(s_loc >= 0.3) & (s_loc <= 0.6)] = 0.2 - 0.1 * 0.3 / 0.7
    p = np.stack([np.full(grid, 0.5), np.full(grid, 0.1), z], axis=1)
    ref = TabulatedPathReference(np.array([0.0, 1.0]), [MpTable(
        p=p, dp=np.gradient(p, s_loc, axis=0), quat=np.tile(POSE[3:], (grid, 1)),
        omega=np.zeros((grid, 3)))])
    pause = p[45]
    assert tcp_path_progress(ref, 0.0, 0.9, pause, 0.0025)[1] == pytest.approx(0.6, abs=0.01)
    assert tcp_path_progress(ref, 0.0, 0.25, pause, 0.0025)[1] == pytest.approx(0.25)
    beyond = p[80] + [0.002, 0.0, 0.0]  # 2 mm beside the path
    near, reached = tcp_path_progress(ref, 0.0, 1.0, beyond, 0.0025)
    assert near == pytest.approx(0.8, abs=0.003)
    assert reached == pytest.approx(0.8, abs=0.02) and reached >= near
    assert tcp_path_progress(ref, 0.5, 0.5, beyond, 0.0025) == (0.5, 0.5)  # an empty interval
    assert tcp_path_progress(ref, 0.0, 1.0, np.full(3, np.nan), 0.0025) == (1.0, 1.0)
    # Searched on from the nearest point in small steps, the tolerance does not add up: a TCP
    # that stands at s = 0.8 is not carried along by an s that creeps on.
    near, s = 0.8, 0.8
    for _ in range(200):
        s += 0.001
        near, reached = tcp_path_progress(ref, near, s, p[80], 0.0025)
    assert near == pytest.approx(0.8, abs=0.003) and reached < 0.81


def test_stuck_and_force_exceeded_trigger_their_reactions():
    task = _task([_mp("a", (0.0, 1.0), errors=[
        _error("force_exceeded", 10.0, "hold"), ErrorCondition(
            kind="stuck", limit=0.1, min_progress=0.01, reaction=Reaction(kind="hold"))])])
    rig = Rig(task)
    for k in range(10):  # moving by 0.01 per 0.05 s: never stuck
        rig.run(0.05, s=0.1 + 0.01 * k)
    assert rig.status.state == TaskState.RUNNING
    rig.run(0.15)
    assert rig.status.state == TaskState.FAILED and "stuck" in rig.status.reason
    rig = Rig(task)
    rig.run(s=0.1, wrench=[6.0, 0.0, -7.0, 0, 0, 0])
    assert rig.status.state == TaskState.RUNNING
    rig.run(0.03, s=0.1, wrench=[6.0, 0.0, -9.0, 0, 0, 0])  # |f| = 10.8 N for 3 samples
    assert rig.status.state == TaskState.FAILED and "exceeds 10" in rig.status.reason


def test_missed_threshold_at_the_end_of_the_span_is_an_error():
    task = _task([_mp("a", (0.0, 0.5), thresholds=[Threshold(axis="fz", smaller=-3.0)],
                      errors=[ErrorCondition(kind="missed", reaction=Reaction(kind="hold"))]),
                  _mp("b", (0.5, 1.0))])
    rig = Rig(task)
    rig.run(s=0.5)
    assert rig.status.state == TaskState.FAILED and "without a threshold" in rig.status.reason


def test_restart_mp_jumps_back_and_gives_up_after_max_retries():
    task = _task([_mp("a", (0.0, 0.4))],
                 [_mp("b", (0.4, 1.0), errors=[_error("timeout", 0.1, "restart_mp",
                                                      max_retries=1)])])
    rig = Rig(task)
    rig.run(s=0.45)
    rig.run(0.1, s=0.6)
    w = rig.window
    assert w.active == 1 and w.epoch == 1 and w.s_reset == pytest.approx(0.4) and not w.hold
    assert rig.status.state == TaskState.RUNNING and "restart_mp" in rig.status.reason
    assert rig.state.retries == (0, 1)
    rig.run(0.05, s=0.4)  # the MPC jumped; the MP runs again with a fresh timer
    assert rig.status.state == TaskState.RUNNING
    rig.run(0.1, s=0.5)
    assert rig.status.state == TaskState.FAILED and "retries used" in rig.status.reason
    assert rig.window.hold


def test_restart_skill_goes_back_to_the_skills_first_mp():
    task = _task([_mp("a", (0.0, 0.3))],
                 [_mp("b", (0.3, 0.6)),
                  _mp("c", (0.6, 1.0), errors=[_error("timeout", 0.05, "restart_skill")])])
    rig = Rig(task)
    rig.run(s=0.35)
    rig.run(s=0.7)
    assert rig.window.active == 2
    rig.run(0.1, s=0.72)
    w = rig.window
    assert w.active == 1 and w.s_reset == pytest.approx(0.3) and w.epoch == 1
    assert rig.status.active_mp_name == "b"


def test_retreat_path_runs_backwards_then_restarts_the_mp():
    task = _task([_mp("a", (0.0, 0.5))],
                 [_mp("b", (0.5, 1.0), preset="hybrid_force_motion",
                      errors=[_error("stuck", 0.1, "retreat_path", speed=0.2)])])
    rig = Rig(task)
    rig.run(s=0.6)
    rig.run(0.15, s=0.6)
    w = rig.window
    assert rig.status.reaction == "retreat_path" and w.epoch == 1 and w.s_reset is None
    assert w.reference is None  # back along the task's own path
    for spec in w.mps:
        assert spec.sdot_ref == -0.2 and spec.sdot_min < 0 and spec.sdot_max == 0
        assert spec.Q_s == 0
    # The hybrid MP keeps its strategy: force control along z while backing off.
    base = to_mp_specs(rig.seq.task)[1]
    assert w.mps[1].force_axes[2] and np.array_equal(w.mps[1].Q_F, base.Q_F)
    assert np.array_equal(w.mps[1].Q_p, base.Q_p) and np.array_equal(w.mps[1].F_max, base.F_max)
    rig.run(s=0.55)
    assert rig.window is w
    rig.run(s=0.5)
    w2 = rig.window
    assert rig.status.reaction == "" and w2.epoch == 2 and w2.s_reset == 0.5
    assert w2.mps[1].force_axes[2] and w2.mps[1].sdot_ref > 0
    assert rig.status.state == TaskState.RUNNING and "MP restarts" in rig.status.reason


def test_retreat_up_lifts_from_the_current_pose_then_holds():
    task = _task([_mp("a", (0.0, 1.0), preset="hybrid_force_motion",
                      errors=[_error("force_exceeded", 20.0, "retreat_up", distance=0.04,
                                     duration_s=2.0)])])
    rig = Rig(task)
    rig.run(s=0.7, wrench=[0, 0, -25.0, 0, 0, 0])
    rig.run(s=0.7)  # the force stays high until the robot lifts: the retreat goes on
    w = rig.window
    assert rig.status.reaction == "retreat_up" and w.epoch == 1 and w.s_reset == 0.0
    assert isinstance(w.reference, TabulatedPathReference)
    assert w.num_mps == 1 and w.boundaries.tolist() == [0.0, 1.0]
    ref = w.reference.evaluate(np.array([0.0, 0.5, 1.0]))
    np.testing.assert_allclose(ref.p, [POSE[:3], POSE[:3] + [0, 0, 0.02], POSE[:3] + [0, 0, 0.04]])
    np.testing.assert_allclose(ref.quat, np.tile(POSE[3:], (3, 1)))
    spec = w.mps[0]
    assert not spec.force_axes.any() and spec.sdot_ref == pytest.approx(0.5)
    rig.run(s=0.0, wrench=np.zeros(6))  # the MPC made the jump to s_reset
    rig.run(s=0.5)
    assert rig.status.state == TaskState.RUNNING and rig.state.jump_to is None
    rig.run(s=1.0)
    assert rig.status.state == TaskState.FAILED and rig.window.hold
    assert rig.window.reference is w.reference  # holds at the top of the lift


def test_spiral_search_resumes_the_mp_when_the_tcp_drops():
    spiral = dict(duration_s=4.0, spiral_radius=0.004, spiral_pitch=0.001, spiral_force=6.0,
                  spiral_depth=0.002)
    task = _task([_mp("a", (0.0, 0.6))],
                 [_mp("insert", (0.6, 1.0), errors=[_error("stuck", 0.1, "spiral", **spiral)])])
    rig = Rig(task)
    rig.run(s=0.8)
    rig.run(0.15, s=0.8)
    w = rig.window
    assert rig.status.reaction == "spiral" and w.s_reset == 0.0 and w.epoch == 1
    ref = w.reference.evaluate(np.linspace(0.0, 1.0, 201))
    radius = np.linalg.norm(ref.p[:, :2] - POSE[:2], axis=1)
    assert radius[0] == pytest.approx(0.0, abs=1e-12)
    assert radius[-1] == pytest.approx(0.004, rel=1e-6) and radius.max() <= 0.004 + 1e-9
    np.testing.assert_allclose(ref.p[:, 2], POSE[2])
    assert np.all(ref.has_wrench) and np.all(ref.wrench[:, 2] == -6.0)
    spec = w.mps[0]
    assert spec.force_axes.tolist() == [False, False, True, False, False, False]
    assert spec.Q_F[2] > 0 and spec.Q_p[2] == 0 and spec.sdot_ref == pytest.approx(0.25)
    # The slope of the table integrates to the path (to 0.1 mm over four turns).
    s = np.linspace(0.0, 1.0, 4001)
    fine = w.reference.evaluate(s)
    integral = np.concatenate([np.zeros((1, 3)), np.cumsum(
        0.5 * (fine.dp_ds[1:] + fine.dp_ds[:-1]) * np.diff(s)[:, None], axis=0)])
    np.testing.assert_allclose(integral, fine.p - POSE[:3], atol=1e-4)
    rig.run(s=0.3, pose=POSE - [0, 0, 0.001, 0, 0, 0, 0])
    assert rig.status.reaction == "spiral"
    rig.run(s=0.35, pose=POSE - [0, 0, 0.0025, 0, 0, 0, 0])
    w2 = rig.window
    assert rig.status.reaction == "" and w2.reference is None
    assert w2.active == 1 and w2.s_reset == pytest.approx(0.8) and w2.epoch == 2
    assert "found" in rig.status.reason


def test_the_spirals_speed_bound_is_the_guards_and_a_lift_drops_both_bounds():
    from mpic_drake.messages import MpSpec
    from mpic_drake.sequencer.reactions import lift_spec, spiral_spec
    from mpic_drake.task.presets import PRESETS
    from mpic_drake.task.schema import Reaction

    slide = MpSpec("slide", 0.5, 0.7, tcp_speed_max=0.05, guard_speed_max=0.02)
    bounded = spiral_spec(slide, Reaction(kind="spiral", spiral_speed_max=0.01))
    # The search's bound binds the guard, not the plan: no rows in the MPC's QP, and the MP's
    # own rows go to the guard as well (it keeps the smaller bound).
    assert bounded.guard_speed_max == 0.01 and bounded.tcp_speed_max == np.inf
    braking = MpSpec("insert", 0.5, 1.0, tcp_speed_max=0.008)
    searched = spiral_spec(braking, Reaction(kind="spiral", spiral_speed_max=0.01))
    assert searched.guard_speed_max == 0.008 and searched.tcp_speed_max == np.inf
    # A spiral without its own bound (a press-through) keeps the MP's rows and guard bound.
    pressing = spiral_spec(slide, Reaction(kind="spiral"))
    assert pressing.guard_speed_max == 0.02 and pressing.tcp_speed_max == 0.05
    # Its lateral force bound lowers the MP's in world x and y only (the guard's force part
    # reads it); without one the MP's own holds.
    pressed = slide.replace(F_max=np.array([25.0, 25.0, 25.0, 5.0, 5.0, 5.0]))
    soft = spiral_spec(pressed, Reaction(kind="spiral", spiral_lateral_force_max=10.0))
    np.testing.assert_array_equal(soft.F_max, [10.0, 10.0, 25.0, 5.0, 5.0, 5.0])
    np.testing.assert_array_equal(spiral_spec(pressed, Reaction(kind="spiral")).F_max,
                                  pressed.F_max)
    cartesian = {"Q_p": np.array(PRESETS["cartesian_motion"]["Q_p"]), "Q_s": 10.0}
    lift = lift_spec(slide, Reaction(kind="retreat_up"), cartesian)
    assert lift.tcp_speed_max == np.inf and lift.guard_speed_max == np.inf


def test_a_press_through_after_the_plan_ran_ahead_resumes_where_the_tcp_is():
    """A stuck plug whose plan's s had run ahead is pressed through. It is through once it
    has advanced spiral_depth along its path beyond where it stood (not when the press brings
    a pushed-back plug down again), and the MP then resumes at the plug's own progress along
    the path (where the force reference is the one the demonstration had there), not where
    the plan had run to."""
    spiral = dict(duration_s=4.0, spiral_radius=0.0005, spiral_pitch=0.00025,
                  spiral_force=6.0, spiral_depth=0.002)
    task = _task([_mp("a", (0.0, 0.6))], [_mp("insert", (0.6, 1.0), errors=[ErrorCondition(
        kind="stuck", limit=0.5, min_progress=0.01, reaction=Reaction(kind="spiral", **spiral))])])
    top, bottom = POSE[:3], POSE[:3] - [0.0, 0.0, 0.1]
    b = task.boundaries()
    ref = line_reference(b, [top, top], [top, bottom])
    at = lambda s: np.concatenate([top + (s - 0.6) / 0.4 * (bottom - top), POSE[3:]])  # noqa
    rig = Rig(task, reference=ref)
    rig.run(s=0.6, pose=at(0.6))
    rig.run(0.05, s=0.61, pose=at(0.61))
    stand = at(0.64)
    lifted = stand + [0, 0, 0.003, 0, 0, 0, 0]  # the latch pushes the plug back up 3 mm
    for s, pose in ((0.64, stand), (0.66, stand), (0.68, lifted), (0.70, lifted)):
        rig.run(0.05, s=s, pose=pose)  # lead_max: sdot_ref 0.1 /s x 0.5 s = 0.05
    assert rig.status.reaction == "spiral", rig.status.reason
    assert "the TCP is at s = 0.64" in rig.status.reason
    rig.run(0.05, s=0.1, pose=stand)  # pressed down 3 mm onto the latch again: not through
    assert rig.status.reaction == "spiral", rig.status.reason
    dropped = stand - [0, 0, 0.0025, 0, 0, 0, 0]  # through the latch: 2.5 mm along the path
    rig.run(0.05, s=0.3, pose=dropped)
    w = rig.window
    assert rig.status.reaction == "" and w.active == 1
    expected = 0.64 + 0.0025 / 0.25  # the path descends 0.25 m per unit s
    assert w.s_reset == pytest.approx(expected, abs=0.002), rig.status.reason
    assert "the TCP advanced 0.002" in rig.status.reason
    assert "where the TCP is on its path (the error at s = 0.70" in rig.status.reason


def test_a_ramped_press_starts_from_the_measured_force():
    """``spiral_force_ramp_s``: the spiral's force reference rises from the force measured when
    it starts to ``spiral_force`` within the ramp (its slope in ``dwrench``), so a press that
    starts from a plug with a few N left does not hit with the step to the full force."""
    ramp = dict(duration_s=20.0, spiral_radius=0.0005, spiral_pitch=0.00025, spiral_force=24.0,
                spiral_depth=0.0015, spiral_force_ramp_s=1.0)
    task = _task([_mp("a", (0.0, 0.6))],
                 [_mp("insert", (0.6, 1.0), errors=[_error("stuck", 0.1, "spiral", **ramp)])])
    rig = Rig(task)
    rig.run(s=0.8, wrench=[0.0, 0.0, -4.0, 0, 0, 0])
    rig.run(0.15, s=0.8)
    w = rig.window
    assert rig.status.reaction == "spiral"
    s_loc = np.linspace(0.0, 0.1, 401)  # the ramp: 1 s of 20 s, s_loc 0.05
    ref = w.reference.evaluate(s_loc)
    f = -ref.wrench[:, 2]
    assert f[0] == pytest.approx(4.0) and f[-1] == pytest.approx(24.0)
    np.testing.assert_allclose(f, 4.0 + 20.0 * np.minimum(s_loc / 0.05, 1.0), atol=1e-9)
    # The slope, up to the table sample before the ramp's end (8 samples in the ramp: 7/160).
    inside = s_loc <= 7.0 / 160.0
    np.testing.assert_allclose(-ref.dwrench_ds[inside, 2], 20.0 / 0.05, rtol=1e-9)
    assert np.all(ref.dwrench_ds[s_loc >= 0.05, 2] == 0.0)
    flat = dict(ramp, spiral_force_ramp_s=0.0)  # no ramp: the full force at once
    task = _task([_mp("a", (0.0, 0.6))],
                 [_mp("insert", (0.6, 1.0), errors=[_error("stuck", 0.1, "spiral", **flat)])])
    rig = Rig(task)
    rig.run(s=0.8, wrench=[0.0, 0.0, -4.0, 0, 0, 0])
    rig.run(0.15, s=0.8)
    np.testing.assert_allclose(rig.window.reference.evaluate(s_loc).wrench[:, 2], -24.0,
                               rtol=1e-12)


def test_spiral_without_success_fails_the_task():
    task = _task([_mp("insert", (0.0, 1.0), errors=[_error("stuck", 0.1, "spiral")])])
    rig = Rig(task)
    rig.run(0.15, s=0.5)
    assert rig.status.reaction == "spiral"
    rig.run(s=1.0)  # not yet acknowledged: the MPC has not jumped to s_reset = 0
    assert rig.status.reaction == "spiral"
    rig.run(s=0.0)
    rig.run(s=1.0)
    assert rig.status.state == TaskState.FAILED and "nothing found" in rig.status.reason


def test_reaction_timeout_and_force_during_a_spiral_fail_the_task():
    task = _task([_mp("a", (0.0, 1.0), errors=[
        _error("force_exceeded", 20.0, "hold"),
        _error("stuck", 0.1, "retreat_up", timeout_s=0.2)])])
    rig = Rig(task)
    rig.run(0.15, s=0.5)
    assert rig.status.reaction == "retreat_up"
    rig.run(s=0.1, wrench=[0, 0, -30.0, 0, 0, 0])  # a retreat is not interrupted by force
    assert rig.status.reaction == "retreat_up"
    rig.run(0.3, s=0.2)
    assert rig.status.state == TaskState.FAILED and "not finished" in rig.status.reason
    task.mps()[0].conditions.errors[1].reaction.kind = "spiral"
    rig = Rig(task)
    rig.run(0.15, s=0.5)
    assert rig.status.reaction == "spiral"
    rig.run(0.03, s=0.1, wrench=[0, 0, -30.0, 0, 0, 0])
    assert rig.status.state == TaskState.FAILED and "exceeds 20" in rig.status.reason


def test_hold_reaction_sets_hold_and_fails():
    task = _task([_mp("a", (0.0, 1.0), errors=[_error("timeout", 0.05, "hold")])])
    rig = Rig(task)
    rig.run(0.1, s=0.3)
    w = rig.window
    assert w.hold and w.epoch == 1 and w.s_reset is None and w.reference is None
    assert rig.status.state == TaskState.FAILED


def test_a_reaction_that_needs_the_pose_names_the_missing_input():
    task = _task([_mp("a", (0.0, 1.0), errors=[_error("timeout", 0.01, "retreat_up")])])
    rig = Rig(task, connect_pose=False)
    with pytest.raises(ValueError, match=PORT_TCP_POSE):
        rig.run(0.1, s=0.3)


def test_task_status_time_is_the_time_of_the_last_event():
    rig = Rig(skills.snap_assembly_task("ethernet"))
    rig.run(0.1, s=0.1)
    assert rig.status.time == 0.0
    changed = rig.ctx.get_time()
    rig.run(0.05, s=0.3)  # the first update after the change is at t = changed
    assert rig.status.time == pytest.approx(changed)


def test_a_threshold_with_dwell_must_hold_without_a_break():
    task = _task([_mp("a", (0.0, 0.5), thresholds=[Threshold(axis="fz", smaller=-3.0,
                                                            dwell_s=0.05)]),
                  _mp("b", (0.5, 1.0))])
    rig = Rig(task)
    rig.run(0.03, s=0.1, wrench=PRESS)  # met at t = 0, 0.01, 0.02
    rig.run(0.01, wrench=np.zeros(6))  # a break
    rig.run(0.04, wrench=PRESS)
    assert rig.window.active == 0
    rig.run(0.03)
    assert rig.window.active == 1 and "for 0.05 s" in rig.status.reason


def test_threshold_met_in_the_step_that_reaches_the_boundary_is_a_plain_transition():
    """No progress jump when the threshold fires as s crosses the boundary, so the slide's stuck
    detection sees the real progress (a jump back to the boundary would hold it there)."""
    rig = Rig(skills.peg_in_hole_task())
    rig.run(s=0.3)
    rig.run(s=0.5004, wrench=PRESS)
    assert rig.window.active == 2 and rig.window.s_reset is None
    assert rig.state.jump_to is None
    for s in np.linspace(0.51, 0.69, 20):  # 4 s of steady progress through the slide
        rig.run(dt=0.2, s=s, wrench=PRESS)
    assert rig.status.state == TaskState.RUNNING, rig.status.reason
    assert rig.window.active == 2


def _outputs(rig: Rig) -> tuple:
    """Everything the two output ports publish (the reaction's reference by its samples)."""
    st, w = rig.status, rig.window
    ref = None if w.reference is None else w.reference.evaluate(np.array([0.0, 1.0])).p.tolist()
    return (rig.ctx.get_time(), st.state, st.active_mp, st.active_mp_name, st.reason, st.time,
            st.reaction, w.active, w.epoch, w.s_reset, w.hold, ref,
            [(m.name, m.sdot_ref) for m in w.mps])


# Two runs of the goal task with a timeout that lifts the TCP (20 ms steps): A descends to its
# goal and succeeds; B's workpiece moved 2 cm down, so the goal is not met, the MP times out, the
# TCP lifts from where it is, and the task fails at the top.
_GUARDED = _task([_mp("a", (0.0, 0.5), errors=[_error("timeout", 0.15, "retreat_up",
                                                      distance=0.04, duration_s=1.0)],
                      thresholds=[Threshold(signal="position", axis="z", frame="goal",
                                            smaller=0.002)]),
                  _mp("b", (0.5, 1.0))])
_SCRIPTS = {
    "A": (_goal_reference(), [dict(s=0.1, pose=_at_z(0.2)), dict(s=0.2), dict(s=0.3),
                              dict(s=0.3, pose=_at_z(0.101)), dict(s=0.5), dict(s=0.8),
                              dict(s=1.0)]),
    "B": (_goal_reference(dz=-0.02), [dict(s=0.1, pose=_at_z(0.2)), dict(s=0.2),
                                      dict(s=0.3, pose=_at_z(0.101)), dict(s=0.3), dict(s=0.3),
                                      dict(s=0.3), dict(s=0.3), dict(s=0.3), dict(s=0.3),
                                      dict(s=0.0), dict(s=0.5), dict(s=1.0), dict(s=1.0)]),
}


def _run_alone(seq: TaskSequencer, name: str) -> list[tuple]:
    reference, script = _SCRIPTS[name]
    rig = Rig(_GUARDED, reference=reference, seq=seq)
    out = []
    for inputs in script:
        rig.run(**inputs)
        out.append(_outputs(rig))
    return out


def test_two_contexts_of_one_sequencer_advanced_interleaved_match_each_alone():
    alone = {name: _run_alone(TaskSequencer(_GUARDED), name) for name in _SCRIPTS}
    assert alone["A"][-1][1] == TaskState.SUCCEEDED and "goal" in alone["A"][3][4]
    assert alone["B"][-1][1] == TaskState.FAILED and "lifted" in alone["B"][-1][4]
    seq = TaskSequencer(_GUARDED)
    rigs = {name: Rig(_GUARDED, reference=_SCRIPTS[name][0], seq=seq) for name in _SCRIPTS}
    interleaved = {name: [] for name in _SCRIPTS}
    for k in range(max(len(script) for _, script in _SCRIPTS.values())):
        for name, rig in rigs.items():
            script = _SCRIPTS[name][1]
            if k < len(script):
                rig.run(**script[k])
                interleaved[name].append(_outputs(rig))
    assert interleaved == alone
    # And a new Context of the sequencer that ran both reproduces a run.
    assert _run_alone(seq, "B") == alone["B"]


SPIKE = np.array([0.0, 0.0, -200.0, 0.0, 0.0, 0.0])


def test_one_force_spike_does_not_end_the_task_three_samples_in_a_row_do():
    """``force_exceeded`` fires after its dwell (default 0.02 s: the third 10 ms sample over
    the limit), so one bad sample of the estimate does not end the task."""
    task = _task([_mp("a", (0.0, 1.0), errors=[_error("force_exceeded", 50.0, "hold")])])
    rig = Rig(task)
    rig.run(0.02, s=0.1, wrench=PRESS)
    for n in (1, 2):  # one, then two samples over the limit, each followed by a good one
        rig.run(0.01 * n, wrench=SPIKE)
        rig.run(0.01, wrench=PRESS)
        assert rig.status.state == TaskState.RUNNING
    rig.run(0.03, wrench=SPIKE)
    assert rig.status.state == TaskState.FAILED
    assert "|force| = 200.00 exceeds 50 for 0.02 s" in rig.status.reason
    task.mps()[0].conditions.errors[0].dwell_s = 0.0  # no dwell: the first sample fires
    rig = Rig(task)
    rig.run(0.02, s=0.1, wrench=PRESS)
    rig.run(0.01, wrench=SPIKE)
    assert rig.status.state == TaskState.FAILED


def test_a_nan_wrench_violates_every_force_limit_and_meets_no_threshold():
    from mpic_drake.sequencer.conditions import (
        CompiledThreshold,
        error_fired,
        force_violated,
    )
    from mpic_drake.task.to_spec import tool_map

    task = _task([_mp("a", (0.0, 1.0))])
    axes = tool_map(task)
    nan = np.array([np.nan, 0.0, 0.0, 0.0, 0.0, 0.0])
    for axis in ("force", "fx", "torque"):
        err = ErrorCondition(kind="force_exceeded", limit=10.0, axis=axis, dwell_s=0.0)
        wrench = nan if axis != "torque" else np.roll(nan, 3)
        assert force_violated(err, axes, wrench)
        why = error_fired(err, axes, 1.0, wrench, entry_time=0.0, anchor_t=0.0, anchor_s=0.0,
                          violated_since=1.0)
        assert "not finite" in why
        assert not force_violated(err, axes, np.zeros(6))
    for greater, smaller in ((None, -3.0), (3.0, None), (-1e9, 1e9)):
        th = CompiledThreshold("wrench", 0.0, 0, 1.0, greater, smaller, "t")
        assert not th.met(nan, None)
    th = CompiledThreshold("position", 0.0, 2, 1.0, None, 1.0, "p")
    assert th.met(np.zeros(6), np.zeros(3)) and not th.met(np.zeros(6), np.full(3, np.nan))


def test_a_nan_wrench_holds_the_task_and_fails_it_after_the_fault_timeout():
    """While the estimate is NaN no threshold, transition or success happens (the controller
    holds); a short NaN window is ridden out, a long one fails the task, holding."""
    task = _task([_mp("a", (0.0, 0.5), thresholds=[Threshold(axis="fz", smaller=-3.0)]),
                  _mp("b", (0.5, 1.0), errors=[_error("force_exceeded", 50.0, "retreat_up")])])
    rig = Rig(task, seq=TaskSequencer(task, fault_timeout_s=0.2))
    nan = np.full(6, np.nan)
    rig.run(0.02, s=0.1, wrench=nan)
    assert rig.status.state == TaskState.RUNNING and rig.window.active == 0
    assert rig.status.fault == "wrench estimate not finite"
    rig.run(0.05, s=0.5)  # the MP's end reached, but the wrench is unknown: no transition
    assert rig.window.active == 0 and rig.status.state == TaskState.RUNNING
    rig.run(0.01, wrench=PRESS)
    assert rig.window.active == 1 and rig.status.fault == ""
    rig.run(0.05, s=1.0, wrench=nan)  # the task's end, the estimate NaN: never a success
    assert rig.status.state == TaskState.RUNNING and rig.status.reaction == ""
    rig.run(0.15)  # NaN at t = 0.08 ... 0.27 s: 0.19 s
    assert rig.status.state == TaskState.RUNNING
    rig.run(0.01)
    assert rig.status.state == TaskState.FAILED and rig.window.hold
    assert "wrench estimate not finite for 0.20 s" in rig.status.reason
    # A NaN sample counts as over the force limit: an overload right after it fires at once.
    rig = Rig(task, seq=TaskSequencer(task, fault_timeout_s=0.2))
    rig.run(0.02, s=0.6, wrench=PRESS)
    assert rig.window.active == 1
    rig.run(0.03, wrench=nan)
    rig.run(0.01, wrench=SPIKE)
    assert rig.status.reaction == "retreat_up" and "exceeds 50" in rig.status.reason
    rig = Rig(task)
    rig.run(0.02, s=0.3, wrench=PRESS, pose=np.full(7, np.nan))
    assert rig.status.fault == "TCP pose not finite" and rig.window.active == 0


def test_a_negative_error_dwell_is_rejected_with_its_path():
    task = skills.peg_in_hole_task()
    err = next(e for mp in task.mps() for e in mp.conditions.errors
               if e.kind == "force_exceeded")
    assert err.dwell_s == 0.02  # the default: a reaction on the third sample over the limit
    err.dwell_s = -1.0
    message = r"errors\[0\]\.dwell_s \(MP 'approach'\): must be >= 0.0 \(got -1.0\)"
    with pytest.raises(ValueError, match=message):
        TaskSequencer(task)


def test_an_error_conditions_when_chooses_between_two_stuck_reactions():
    """Two ``stuck`` conditions of one MP: the first only while the TCP is more than 6 mm above
    the MP's goal (a plug on the board's face: search), the second otherwise (a plug in its
    socket: press through). The first applies while its ``when`` holds, else the second."""
    search = ErrorCondition(kind="stuck", limit=0.1, min_progress=0.01,
                            reaction=Reaction(kind="restart_mp", max_retries=1),
                            when=Threshold(signal="position", axis="z", frame="goal",
                                           greater=0.006))
    press = ErrorCondition(kind="stuck", limit=0.1, min_progress=0.01,
                           reaction=Reaction(kind="hold"))
    task = _task([_mp("a", (0.0, 0.5), errors=[search, press]), _mp("b", (0.5, 1.0))])
    # On the face: 20 mm above MP a's goal (z = 0.1): the search condition fires (a restart).
    rig = Rig(task, reference=_goal_reference())
    rig.run(s=0.2, pose=_at_z(0.12))
    rig.run(0.15, s=0.2, pose=_at_z(0.12))
    assert rig.status.state == TaskState.RUNNING and rig.window.epoch == 1
    assert rig.window.s_reset == pytest.approx(0.0)
    # In the socket, 3 mm above the goal: the press-through's condition (here: hold, failed).
    rig = Rig(task, reference=_goal_reference())
    rig.run(s=0.2, pose=_at_z(0.103))
    rig.run(0.15, s=0.2, pose=_at_z(0.103))
    assert rig.status.state == TaskState.FAILED and "stuck" in rig.status.reason
    # The validator names a bad `when` by its path.
    bad = ErrorCondition(kind="stuck", limit=0.1, when=Threshold(signal="position", axis="w",
                                                                 frame="goal", greater=0.0))
    with pytest.raises(ValueError, match=r"errors\[0\]\.when\.axis"):
        _task([_mp("a", (0.0, 1.0), errors=[bad])])
