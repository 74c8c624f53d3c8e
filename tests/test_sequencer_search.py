"""Tests of the sequencer off the demonstrated world: contact expected and verified
(``no_contact``), relocation of the MPs to a feature where it was found (``relocate``), and the
search for a missed feature (a ``missed`` condition whose spiral starts the next MP)."""

import numpy as np
import pytest

from mpic_drake.dmp.tabulated import MpTable, TabulatedPathReference
from mpic_drake.messages import TaskState
from mpic_drake.sequencer.reactions import spiral_reference
from mpic_drake.sequencer.relocation import ENTRY_BLEND_S, EntryBlend, RelocatedPathReference
from mpic_drake.task import skills
from mpic_drake.task.schema import ErrorCondition, Reaction, Threshold
from tests.test_sequencer import (
    POSE,
    PRESS,
    Rig,
    _at_z,
    _goal_reference,
    _mp,
    _task,
    line_reference,
)

# Tool pointing down (POSE): tool z is world -z, so tool-frame fz is the press into the board.
NO_CONTACT = ErrorCondition(kind="no_contact", limit=0.005, axis="fz", frame="tool",
                            contact_force=1.0, reaction=Reaction(kind="retreat_up"))


def _slide_task(errors=(NO_CONTACT,)):
    """A hybrid MP 'slide' on [0, 0.5] whose reference stays at POSE, then a motion MP."""
    return _task([_mp("slide", (0.0, 0.5), errors=list(errors), preset="hybrid_force_motion"),
                  _mp("b", (0.5, 1.0))])


def _flat_reference():
    p = POSE[:3]
    return line_reference([0.0, 0.5, 1.0], [p, p], [p, p])


def _below(dz):
    return np.concatenate([POSE[:2], [POSE[2] - dz], POSE[3:]])


def test_no_contact_fires_past_the_window_without_force_only():
    rig = Rig(_slide_task(), reference=_flat_reference())
    rig.run(s=0.1, pose=_below(0.004), wrench=np.zeros(6))  # 4 mm past, inside the window
    assert rig.status.state == TaskState.RUNNING and rig.status.reaction == ""
    rig.run(s=0.1, pose=_below(0.008), wrench=PRESS)  # 8 mm past, but pressing: contact
    assert rig.status.reaction == ""
    rig.run(s=0.1, pose=_below(0.006), wrench=[0.0, 0.0, -0.5, 0, 0, 0])  # 0.5 N: no contact
    assert rig.status.reaction == "retreat_up"
    assert "no contact: 6.0 mm past the reference (window 5 mm)" in rig.status.reason


def test_no_contact_above_the_reference_is_not_free_air_motion():
    rig = Rig(_slide_task(), reference=_flat_reference())
    rig.run(s=0.1, pose=_below(-0.02), wrench=np.zeros(6))  # 2 cm above: lifted, not through
    assert rig.status.reaction == ""


def test_a_span_without_contact_is_an_error_and_never_a_success():
    rig = Rig(_slide_task(), reference=_flat_reference())
    rig.run(s=0.5, pose=POSE, wrench=np.zeros(6))
    assert rig.status.reaction == "retreat_up"
    assert "the span ended without |f| >= 1 N" in rig.status.reason
    # Once contact was read in the MP, its end on progress is a plain transition.
    rig = Rig(_slide_task(), reference=_flat_reference())
    rig.run(s=0.2, wrench=PRESS)
    rig.run(s=0.5, wrench=np.zeros(6))
    assert rig.window.active == 1 and rig.status.reaction == ""
    assert "progress reached" in rig.status.reason


def _relocating_task(errors=()):
    """MP 'a' ends when the TCP is < 2 mm above its goal and relocates 'b' in x, y."""
    task = _task([_mp("a", (0.0, 0.5), thresholds=[Threshold(
        signal="position", axis="z", frame="goal", smaller=0.002)], errors=list(errors)),
        _mp("b", (0.5, 1.0))])
    task.mps()[0].conditions.relocate = ["x", "y"]
    return task


def test_a_threshold_end_relocates_the_next_mps_by_the_tcps_offset_from_the_goal():
    base = _goal_reference()
    rig = Rig(_relocating_task(), reference=base)
    found = _at_z(0.101) + np.array([0.003, -0.002, 0, 0, 0, 0, 0])  # goal at z = 0.1
    rig.run(s=0.2, pose=found)
    w = rig.window
    assert w.active == 1 and isinstance(w.reference, RelocatedPathReference)
    np.testing.assert_allclose(w.reference.offsets, [[0, 0, 0], [0.003, -0.002, 0.0]],
                               atol=1e-12)
    s = np.array([0.25, 0.5, 0.75])
    moved, plain = w.reference.evaluate(s), base.evaluate(s)
    # 'b' starts at the TCP: relocated in x, y, and in z from the TCP 101 mm above its
    # demonstrated start, which it joins over ENTRY_BLEND_S at its sdot_ref.
    np.testing.assert_allclose(moved.p - plain.p, [[0, 0, 0], [0.003, -0.002, 0.101],
                                                   [0.003, -0.002, 0]], atol=1e-12)
    np.testing.assert_allclose(moved.p[1], found[:3], atol=1e-12)
    assert w.reference.entry.s1 == pytest.approx(0.5 + ENTRY_BLEND_S * 0.1)
    np.testing.assert_array_equal(moved.quat, plain.quat)
    assert "moved by (3.0, -2.0, 0.0) mm" in rig.status.reason
    assert "MP 'b' starts at the TCP, (0.0, 0.0, 101.0) mm off its path" in rig.status.reason
    # Later windows of the task keep the relocation (here: the task's end).
    rig.run(s=1.0, pose=found)
    assert rig.status.state == TaskState.SUCCEEDED


def _search(**changes):
    values = dict(kind="spiral", spiral_radius=0.005, spiral_pitch=0.0005, spiral_force=5.0,
                  spiral_depth=0.001, duration_s=16.0, timeout_s=20.0, spiral_press_s=0.1,
                  spiral_found_dwell_s=0.03, relocate=True)
    values.update(changes)
    return Reaction(**values)


def test_a_missed_drop_searches_and_the_next_mp_starts_where_the_search_found_it():
    base = _goal_reference()
    missed = ErrorCondition(kind="missed", reaction=_search())
    rig = Rig(_relocating_task([missed]), reference=base)
    on_top = _at_z(0.105)  # 5 mm above the goal: the drop was not seen
    rig.run(s=0.5, pose=on_top)
    w = rig.window
    assert rig.status.reaction == "spiral" and w.s_reset == 0.0 and w.active == 0
    rig.run(0.12, s=0.0, pose=on_top)  # the MPC jumped to the spiral's start; settled
    assert rig.status.reaction == "spiral"
    # The spiral moved the TCP by (-2, 1) mm and it dropped 1.5 mm for 0.04 s: found.
    dropped = on_top + np.array([-0.002, 0.001, -0.0015, 0, 0, 0, 0])
    rig.run(0.04, s=0.3, pose=dropped)
    w = rig.window
    assert rig.status.reaction == "" and rig.status.state == TaskState.RUNNING
    assert w.active == 1 and w.s_reset == pytest.approx(0.5) and "MP 'b' starts" in \
        rig.status.reason
    np.testing.assert_allclose(w.reference.offsets[1], [-0.002, 0.001, 0.0], atol=1e-12)
    np.testing.assert_allclose(w.reference.offsets[0], 0.0)


def test_a_search_that_finds_nothing_fails_the_task_holding():
    missed = ErrorCondition(kind="missed", reaction=_search())
    rig = Rig(_relocating_task([missed]), reference=_goal_reference())
    rig.run(s=0.5, pose=_at_z(0.105))
    rig.run(0.12, s=0.0)
    rig.run(s=1.0)
    assert rig.status.state == TaskState.FAILED and "nothing found within 0.005 m" in \
        rig.status.reason
    assert rig.window.hold


def test_retreat_path_goes_back_along_the_relocated_path():
    task = _relocating_task()
    task.mps()[1].conditions.errors = [ErrorCondition(
        kind="timeout", limit=0.05, reaction=Reaction(kind="retreat_path", speed=0.1))]
    rig = Rig(task, reference=_goal_reference())
    rig.run(s=0.2, pose=_at_z(0.101) + np.array([0.003, 0, 0, 0, 0, 0, 0]))
    relocated = rig.window.reference
    rig.run(0.1, s=0.6)
    w = rig.window
    # The relocated path (its entry blend, passed at s = 0.6, dropped: it weighs nothing there).
    assert rig.status.reaction == "retreat_path" and w.reference is rig.state.relocated
    np.testing.assert_array_equal(w.reference.offsets, relocated.offsets)
    assert relocated.entry is not None and w.reference.entry is None


def test_the_mps_behind_a_missed_gate_carry_the_gates_weights_until_it_opens():
    missed = ErrorCondition(kind="missed", reaction=_search())
    task = _relocating_task([missed])
    task.mps()[1].strategy.Q_p = [7.0] * 6  # MP b's own weights differ from a's
    rig = Rig(task, reference=_goal_reference())
    w = rig.window
    a, b = w.mps
    assert b.name == "b (gated)" and (b.s_start, b.s_end) == (0.5, 1.0)
    np.testing.assert_array_equal(b.Q_p, a.Q_p)
    assert not np.array_equal(b.Q_p, [7.0] * 6)
    rig.run(s=0.2, pose=_at_z(0.101))  # the drop: the gate opens
    assert rig.window.active == 1 and rig.window.mps[1].name == "b"
    np.testing.assert_array_equal(rig.window.mps[1].Q_p, [7.0] * 6)


def test_in_an_mp_that_expects_contact_a_threshold_counts_only_once_touched():
    task = _relocating_task([NO_CONTACT])
    rig = Rig(task, reference=_goal_reference())
    # Near MP a's end (its reference at z = 0.1008): "dropped", but never touched.
    rig.run(s=0.498, pose=_at_z(0.101), wrench=np.zeros(6))
    assert rig.window.active == 0 and rig.status.reaction == ""
    rig.run(s=0.498, pose=_at_z(0.103), wrench=PRESS)  # on the surface: contact
    rig.run(s=0.499, pose=_at_z(0.101), wrench=np.zeros(6))  # then the drop
    assert rig.window.active == 1 and "threshold position z - goal z" in rig.status.reason


def test_a_relocation_beyond_relocate_max_is_not_the_feature_and_fails_holding():
    task = _relocating_task()
    task.mps()[0].conditions.relocate_max = 0.005
    rig = Rig(task, reference=_goal_reference())
    rig.run(s=0.2, pose=_at_z(0.101) + np.array([0.006, 0, 0, 0, 0, 0, 0]))
    assert rig.status.state == TaskState.FAILED and rig.window.hold
    assert "not relocated: the TCP is 6.0 mm from where MP 'b' goes on (relocate_max 5 mm)" \
        in rig.status.reason


def test_a_search_presses_at_its_centre_first_and_measures_its_drop_from_there():
    reference = spiral_reference(POSE, _search(spiral_press_s=1.0))
    s = np.linspace(0.0, 1.0, 1601)
    sample = reference.evaluate(s)
    radius = np.linalg.norm(sample.p[:, :2] - POSE[:2], axis=1)
    pressing = s <= 0.95 / 16.0  # the slope ramps in over the last table sample
    assert radius[pressing].max() < 1e-5 and np.all(sample.dp_ds[pressing] == 0.0)
    assert radius[-1] == pytest.approx(0.005, rel=1e-6)
    assert np.all(sample.wrench[:, 2] == -5.0)


def test_a_search_measures_its_drop_from_where_the_tool_settled():
    missed = ErrorCondition(kind="missed", reaction=_search())
    rig = Rig(_relocating_task([missed]), reference=_goal_reference())
    hopping = _at_z(0.107)  # 2 mm up when the search starts (a hop, or a harder press)
    rig.run(s=0.5, pose=hopping)
    assert rig.status.reaction == "spiral"
    rig.run(0.12, s=0.0, pose=_at_z(0.105))  # settles on the surface
    rig.run(0.1, s=0.1, pose=_at_z(0.105))
    assert rig.status.reaction == "spiral"  # 2 mm below the hop, but not below the surface
    rig.run(0.02, s=0.2, pose=_at_z(0.1035))  # 1.5 mm down: dropped, for less than 0.03 s
    assert rig.status.reaction == "spiral"
    rig.run(0.02, s=0.2, pose=_at_z(0.105))  # back up: the dwell restarts
    rig.run(0.02, s=0.2, pose=_at_z(0.1035))
    assert rig.status.reaction == "spiral"
    rig.run(0.04, s=0.2, pose=_at_z(0.1035))
    assert rig.status.reaction == "" and "found (TCP dropped 0.0015 m)" in rig.status.reason


def test_a_tool_that_drops_while_pressing_at_the_centre_has_found_the_feature_there():
    """A peg lifted at the slide's end, pressed down at the centre, falls into the hole during
    the press: found then, not pressed sideways until the press ends; a tool that only comes
    to rest on the surface (no press before) is not found."""
    missed = ErrorCondition(kind="missed", reaction=_search(spiral_press_s=1.0))
    rig = Rig(_relocating_task([missed]), reference=_goal_reference())
    lifted = _at_z(0.106)  # 1 mm above the surface, no force: the slide's end
    rig.run(s=0.5, pose=lifted, wrench=np.zeros(6))
    assert rig.status.reaction == "spiral"
    rig.run(0.1, s=0.0, pose=_at_z(0.105))  # comes to rest on the surface, not yet pressing
    assert rig.status.reaction == "spiral"
    rig.run(0.1, s=0.0, pose=_at_z(0.105), wrench=PRESS)  # pressing on the surface
    rig.run(0.02, s=0.0, pose=_at_z(0.1012), wrench=np.zeros(6))  # falls 3.8 mm, 0.22 s in
    assert rig.status.reaction == "spiral"
    rig.run(0.04, s=0.0, pose=_at_z(0.1012), wrench=PRESS)  # in the hole for 0.04 s
    assert rig.status.reaction == "" and "found (TCP dropped 0.0038 m)" in rig.status.reason
    assert "MP 'b' starts" in rig.status.reason


def _approach_task():
    """MP 'approach' on [0, 0.5] ends on contact (tool fz > 3 N) or probes for it; then 'b'."""
    probe = Reaction(kind="probe", distance=0.005, duration_s=2.5, timeout_s=4.0)
    return _task([_mp("approach", (0.0, 0.5),
                      thresholds=[Threshold(signal="wrench", axis="fz", frame="tool",
                                            greater=3.0)],
                      errors=[ErrorCondition(kind="missed", reaction=probe)]),
                  _mp("b", (0.5, 1.0))])


def test_a_missed_contact_is_probed_for_straight_down_and_the_next_mp_starts_on_it():
    rig = Rig(_approach_task(), reference=_flat_reference())
    rig.run(s=0.5, wrench=np.zeros(6))  # the span is over without contact
    w = rig.window
    assert rig.status.reaction == "probe" and w.s_reset == 0.0 and w.active == 0
    path = w.reference.evaluate(np.array([0.0, 1.0])).p
    np.testing.assert_allclose(path - POSE[:3], [[0, 0, 0], [0, 0, -0.005]], atol=1e-12)
    assert w.mps[0].sdot_ref == pytest.approx(1.0 / 2.5) and not np.any(w.mps[0].force_axes)
    rig.run(s=0.3, wrench=PRESS)  # pressing 5 N: contact
    w = rig.window
    assert rig.status.reaction == "" and w.active == 1 and w.s_reset == pytest.approx(0.5)
    assert "probe after MP 'approach': threshold wrench fz (tool) > 3 met, MP 'b' starts" in \
        rig.status.reason


def test_a_probe_without_contact_fails_the_task_holding():
    rig = Rig(_approach_task(), reference=_flat_reference())
    rig.run(s=0.5, wrench=np.zeros(6))
    rig.run(s=0.0)
    rig.run(s=1.0)
    assert rig.status.state == TaskState.FAILED and rig.window.hold
    assert "no contact within 0.005 m" in rig.status.reason


def test_the_mp_before_a_probe_is_gated_and_a_probe_needs_a_missed_condition():
    w = Rig(_approach_task(), reference=_flat_reference()).window
    assert w.mps[1].name == "b (gated)"
    task = _approach_task()
    task.mps()[0].conditions.errors[0].kind = "timeout"
    task.mps()[0].conditions.errors[0].limit = 1.0
    with pytest.raises(ValueError, match="'probe' reacts to a 'missed' condition only"):
        _task(*[s.mps for s in task.skills])


def test_a_plug_not_seated_at_the_insertions_end_fails_the_snap_task():
    rig = Rig(skills.snap_assembly_task("ethernet"))  # goals 0.2 m below the TCP: not seated
    for s in (0.2, 0.5, 1.0):
        rig.run(s=s, wrench=PRESS)
    assert rig.status.state == TaskState.FAILED and rig.window.hold
    assert rig.status.reason == ("MP 'insert': span ended without a threshold met -> hold")


def test_an_entry_blend_fades_smoothly_within_its_mp_only():
    """EntryBlend: the full offset at s0, none from s1 on or in other MPs, continuous with a
    slope that is the derivative of the position (finite differences)."""
    base = _goal_reference()
    entry = EntryBlend(1, 0.5, 0.6, (0.0, 0.001, 0.002))
    ref = RelocatedPathReference(base, np.zeros((base.num_mps, 3)), entry)
    s = np.array([0.3, 0.5, 0.55, 0.6, 0.8])
    d = ref.evaluate(s).p - base.evaluate(s).p
    np.testing.assert_allclose(d[[0, 3, 4]], 0.0, atol=1e-15)
    np.testing.assert_allclose(d[1], [0.0, 0.001, 0.002], atol=1e-15)
    np.testing.assert_allclose(d[2], [0.0, 0.0005, 0.001], atol=1e-15)  # half way: half
    grid = np.linspace(0.501, 0.599, 50)
    eps = 1e-7
    fd = (ref.evaluate(grid + eps).p - ref.evaluate(grid - eps).p) / (2 * eps)
    np.testing.assert_allclose(ref.evaluate(grid).dp_ds, fd, atol=1e-5)
    with pytest.raises(ValueError, match="s1 > s0"):
        EntryBlend(1, 0.5, 0.5, (0.0, 0.0, 0.0))


def _approach_and_slide(slide_press=-8.8, force_entry="blend"):
    """An approach on [0, 0.5] (contact at tool f_z > 3 N) and a hybrid slide on [0.5, 1]
    whose wrench reference presses ``slide_press`` N along world z, tool down at POSE."""
    approach = _mp("approach", (0.0, 0.5), thresholds=[Threshold(
        signal="wrench", axis="fz", frame="tool", greater=3.0)])
    slide = _mp("slide", (0.5, 1.0), preset="hybrid_force_motion")
    slide.strategy.force_entry = force_entry
    task = _task([approach, slide])
    p, g = POSE[:3], 11
    wrench = np.tile([0.0, 0.0, slide_press, 0.0, 0.0, 0.0], (g, 1))
    tables = [MpTable(p=np.tile(p, (g, 1)), dp=np.zeros((g, 3)), quat=np.tile(POSE[3:], (g, 1)),
                      omega=np.zeros((g, 3))),
              MpTable(p=np.tile(p, (g, 1)), dp=np.zeros((g, 3)), quat=np.tile(POSE[3:], (g, 1)),
                      omega=np.zeros((g, 3)), wrench=wrench, dwrench=np.zeros((g, 6)))]
    return task, TabulatedPathReference([0.0, 0.5, 1.0], tables)


def test_a_force_controlled_mp_starts_from_the_force_it_meets():
    """Bumpless entry: the slide's wrench reference starts at the contact force measured when
    it starts (on its force-controlled axes) and joins the demonstrated one over
    ENTRY_BLEND_S at its sdot_ref; the pose and the other axes are the task's."""
    task, base = _approach_and_slide()
    rig = Rig(task, reference=base)
    met = np.array([0.4, -0.3, -3.5, 0.01, 0.0, 0.0])  # 3.5 N down, some friction
    rig.run(s=0.3, wrench=met)
    w = rig.window
    assert w.active == 1 and isinstance(w.reference, RelocatedPathReference)
    entry = w.reference.entry
    sdot_ref = rig.seq._logic._specs[1].sdot_ref
    assert entry.mp == 1 and entry.s0 == 0.5
    assert entry.s1 == pytest.approx(0.5 + ENTRY_BLEND_S * sdot_ref)
    s = np.array([0.5, 0.5 * (entry.s0 + entry.s1), entry.s1, 0.9])
    blended, plain = w.reference.evaluate(s), base.evaluate(s)
    axes = rig.seq._logic._specs[1].force_axes
    np.testing.assert_allclose(blended.wrench[0][axes], met[axes], atol=1e-12)
    np.testing.assert_allclose(blended.wrench[0][~axes], plain.wrench[0][~axes], atol=1e-12)
    np.testing.assert_allclose(blended.wrench[1], 0.5 * (blended.wrench[0] + plain.wrench[1]),
                               atol=1e-12)
    np.testing.assert_allclose(blended.wrench[2:], plain.wrench[2:], atol=1e-12)
    np.testing.assert_allclose(blended.p, plain.p, atol=1e-15)
    np.testing.assert_allclose(w.reference.offsets, 0.0)
    # Its slope is the blended wrench's derivative (finite differences).
    grid = np.linspace(entry.s0 + 1e-4, entry.s1 - 1e-4, 20)
    eps = 1e-7
    fd = (w.reference.evaluate(grid + eps).wrench - w.reference.evaluate(grid - eps).wrench) / (
        2 * eps)
    np.testing.assert_allclose(w.reference.evaluate(grid).dwrench_ds, fd, atol=1e-4)
    # Passed, the blend is dropped (the MPC's compiled linearisation interpolates the rest).
    rig.run(s=entry.s1 + 1e-3, wrench=met)
    # Nothing was moved: the window is on the task's own reference again (the controller
    # keeps its duals as on any window of the task's, docs/architecture.md §4.3).
    assert rig.window.active == 1 and rig.window.reference is None


def test_an_entry_without_contact_blends_from_zero_and_a_motion_mp_is_not_blended():
    task, base = _approach_and_slide()
    rig = Rig(task, reference=base)
    rig.run(s=0.5, wrench=np.zeros(6))  # the approach's span ended in the air: from 0 N
    assert rig.window.active == 1
    np.testing.assert_allclose(rig.window.reference.evaluate(np.array([0.5])).wrench[0, 2], 0.0,
                               atol=1e-12)
    # Nor with the strategy's default, force_entry: step (the demonstrated force at once).
    task, base = _approach_and_slide(force_entry="step")
    rig = Rig(task, reference=base)
    rig.run(s=0.3, wrench=np.array([0.0, 0.0, -3.5, 0.0, 0.0, 0.0]))
    assert rig.window.active == 1 and rig.window.reference is None
    # Into a motion MP nothing is blended (the peg task's insert after its slide, here 'b').
    rig = Rig(_task([_mp("a", (0.0, 0.5)), _mp("b", (0.5, 1.0))]), reference=base)
    rig.run(s=0.5, wrench=PRESS)
    assert rig.window.active == 1 and rig.window.reference is None
    with pytest.raises(ValueError, match="wrench 6"):
        EntryBlend(1, 0.5, 0.6, (0.0, 0.0, 0.0), (0.0, 1.0))
