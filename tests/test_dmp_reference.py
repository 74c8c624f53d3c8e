"""Tests of the DmpReference LeafSystem and the path_reference objects: the tabulated reference
and the DmpReference's faster one (docs/architecture.md §4.4)."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from mpic_drake.dmp import MpDmps, TaskDmps
from mpic_drake.dmp.reference import DmpPathReference, DmpReference
from mpic_drake.dmp.tabulated import MpTable, TabulatedPathReference
from mpic_drake.messages import (
    PORT_GOAL,
    PORT_PATH_REFERENCE,
    GoalOffset,
    PathReference,
    locate,
)

BOUNDARIES = np.array([0.0, 0.2, 0.5, 0.7, 1.0])


@pytest.fixture(scope="module")
def task():
    """Four MPs cut from one smooth demonstration: joint-only move, pose + joints, pose +
    wrench, pose + wrench (like the peg-in-hole task)."""
    t = np.linspace(0.0, 8.0, 801)
    p = np.stack([0.45 + 0.1 * np.sin(t / 3), 0.1 * np.cos(t / 2), 0.35 - 0.02 * t], axis=1)
    half = 0.15 * np.sin(t / 4)
    quat = np.stack([np.cos(half), np.sin(half), 0 * t, 0 * t], axis=1)
    q = 0.3 * np.sin(t[:, None] * np.arange(1, 8) / 10.0)
    wrench = np.zeros((len(t), 6))
    wrench[:, 2] = -8.0 * np.sin(np.pi * t / 8.0) ** 2
    cut = [0, 160, 400, 560, 800]
    kw = dict(n_basis=20, n_grid=1001)
    seg = [slice(cut[i], cut[i + 1] + 1) for i in range(4)]
    mps = [
        MpDmps.fit_segment(t[seg[0]], q=q[seg[0]], name="move", **kw),
        MpDmps.fit_segment(t[seg[1]], p=p[seg[1]], quat=quat[seg[1]], q=q[seg[1]],
                           name="approach", **kw),
        MpDmps.fit_segment(t[seg[2]], p=p[seg[2]], quat=quat[seg[2]], wrench=wrench[seg[2]],
                           name="slide", **kw),
        MpDmps.fit_segment(t[seg[3]], p=p[seg[3]], quat=quat[seg[3]], wrench=wrench[seg[3]],
                           name="insert", **kw),
    ]
    return TaskDmps(BOUNDARIES, mps)


@pytest.fixture()
def system(task):
    return DmpReference(task)


def test_ports_and_the_published_object(system):
    assert system.get_input_port(0).get_name() == PORT_GOAL
    assert system.get_output_port(0).get_name() == PORT_PATH_REFERENCE
    context = system.CreateDefaultContext()
    ref = system.get_path_reference_output_port().Eval(context)  # goal input not connected
    assert isinstance(ref, DmpPathReference) and isinstance(ref, PathReference)
    assert np.array_equal(ref.boundaries, BOUNDARIES)
    assert ref is system.reference_for(None)


def test_reference_is_the_dmps_of_the_mp_that_contains_s(system, task):
    ref = system.reference_for(None)
    s = np.linspace(0.0, 1.0, 41)
    out = ref.evaluate(s)
    _, idx, s_loc = locate(BOUNDARIES, s)
    assert np.array_equal(out.mp_index, idx) and np.allclose(out.s_loc, s_loc)
    span = np.diff(BOUNDARIES)[idx]
    for i, mp in enumerate(task.mps):
        k = idx == i
        assert np.all(out.has_q[k] == (mp.joint is not None))
        assert np.all(out.has_pose[k] == (mp.pose is not None))
        assert np.all(out.has_wrench[k] == (mp.wrench is not None))
        if mp.joint is not None:
            q, dq = mp.joint.rollout(s_loc[k])
            assert np.allclose(out.q[k], q, atol=1e-6)
            assert np.allclose(out.dq_ds[k], dq / span[k, None], atol=1e-5)
        if mp.pose is not None:
            p, dp, quat, omega = mp.pose.rollout(s_loc[k])
            assert np.allclose(out.p[k], p, atol=1e-6)
            assert np.allclose(out.dp_ds[k], dp / span[k, None], atol=1e-5)
            assert np.allclose(out.quat[k], quat, atol=1e-6)
            assert np.allclose(out.omega_s[k], omega / span[k, None], atol=1e-5)
        if mp.wrench is not None:
            w, dw = mp.wrench.rollout(s_loc[k])
            assert np.allclose(out.wrench[k], w, atol=1e-6)
            assert np.allclose(out.dwrench_ds[k], dw / span[k, None], atol=1e-4)
    assert np.allclose(np.linalg.norm(out.quat, axis=1), 1.0)


def test_same_semantics_as_the_tabulated_reference(system):
    ref = system.reference_for(GoalOffset((0.0, 0.05, 0.0), from_mp=2))
    base = TabulatedPathReference(ref.boundaries, ref.tables)
    s = np.concatenate([np.linspace(-0.1, 1.1, 57), BOUNDARIES])
    a, b = ref.evaluate(s), base.evaluate(s)
    for name in ("s", "mp_index", "s_loc", "q", "dq_ds", "p", "dp_ds", "quat", "omega_s",
                 "wrench", "dwrench_ds", "has_q", "has_pose", "has_wrench"):
        assert np.allclose(getattr(a, name), getattr(b, name), atol=1e-12, rtol=1e-12), name


def test_new_object_only_when_the_goal_changes(system):
    builder = DiagramBuilder()
    builder.AddNamedSystem("dmp_reference", system)
    builder.ExportInput(system.get_goal_input_port(), "goal")
    builder.ExportOutput(system.get_path_reference_output_port(), "path_reference")
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    goal_port = diagram.get_input_port(0)
    out = diagram.get_output_port(0)
    goal_port.FixValue(context, GoalOffset((0.0, 0.0, 0.0), from_mp=1))
    nominal = out.Eval(context)
    simulator.AdvanceTo(0.05)
    assert out.Eval(context) is nominal  # time passing publishes nothing new
    goal_port.FixValue(context, GoalOffset((0.0, 0.1, 0.0), from_mp=1))
    moved = out.Eval(context)
    assert moved is not nominal
    simulator.AdvanceTo(0.1)
    assert out.Eval(context) is moved
    goal_port.FixValue(context, GoalOffset((0.0, 0.1, 0.0), from_mp=1))  # same value again
    assert out.Eval(context) is moved
    goal_port.FixValue(context, GoalOffset((0.0, 0.1, 0.0), from_mp=2))
    other = out.Eval(context)
    assert other is not moved and other is not nominal
    goal_port.FixValue(context, None)
    assert out.Eval(context) is nominal


def test_goal_offset_translates_later_mps_and_scales_the_one_before(system, task):
    delta = np.array([0.0, 0.1, -0.02])
    nominal = system.reference_for(None)
    moved = system.reference_for(GoalOffset(tuple(delta), from_mp=2))
    s = np.linspace(0.0, 1.0, 201)
    a, b = nominal.evaluate(s), moved.evaluate(s)
    before = b.mp_index < 1
    scaled = b.mp_index == 1
    translated = b.mp_index >= 2
    # MP 0 has no pose: untouched, joints kept
    assert np.array_equal(b.q[before], a.q[before]) and np.all(b.has_q[before])
    # MPs >= from_mp: rigidly translated, orientation and wrench unchanged
    assert np.allclose(b.p[translated], a.p[translated] + delta, atol=1e-9)
    assert np.allclose(b.dp_ds[translated], a.dp_ds[translated], atol=1e-6)
    assert np.allclose(b.quat, a.quat) and np.allclose(b.wrench, a.wrench)
    # MP from_mp - 1 keeps its start and ends on the moved start of MP from_mp
    approach = task.mps[1].pose.position
    ends = moved.evaluate(np.array([0.2, 0.5 - 1e-12]))
    assert np.allclose(ends.p[0], approach.y0, atol=1e-9)
    assert np.allclose(ends.p[1], approach.goal + delta, atol=1e-6)
    assert np.allclose(moved.evaluate(np.array([0.5])).p[0],
                       task.mps[2].pose.position.y0 + delta, atol=1e-9)
    assert not np.allclose(b.p[scaled], a.p[scaled] + delta)  # scaled, not translated
    # joint objectives cannot follow a Cartesian shift: dropped where the pose moved
    assert not np.any(b.has_q[scaled | translated])
    assert np.all(a.has_q[scaled])


def test_bad_goal_values_raise(system):
    with pytest.raises(ValueError, match="from_mp = 7"):
        system.reference_for(GoalOffset((0.0, 0.1, 0.0), from_mp=7))
    with pytest.raises(ValueError, match="translation"):
        system.reference_for(GoalOffset((0.0, np.nan, 0.0), from_mp=1))
    with pytest.raises(ValueError, match="GoalOffset or None"):
        system.reference_for((0.0, 0.1, 0.0))
    with pytest.raises(ValueError, match="TaskDmps"):
        DmpReference([])


# ---- the tabulated reference ----------------------------------------------------------------

LINE_BOUNDARIES = np.array([0.0, 0.2, 0.5, 1.0])


def _line_table(p0, p1, grid=101, with_wrench=False):
    s = np.linspace(0, 1, grid)[:, None]
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    quat = np.tile([1.0, 0, 0, 0], (grid, 1))
    kw = {}
    if with_wrench:
        kw = {"wrench": np.tile([0, 0, -5.0, 0, 0, 0], (grid, 1)), "dwrench": np.zeros((grid, 6))}
    return MpTable(p=p0 + s * (p1 - p0), dp=np.tile(p1 - p0, (grid, 1)), quat=quat,
                   omega=np.zeros((grid, 3)), **kw)


def test_tabulated_reference_values_and_global_slopes():
    tables = [_line_table([0, 0, 0], [0.1, 0, 0]),
              _line_table([0.1, 0, 0], [0.1, 0.3, 0]),
              _line_table([0.1, 0.3, 0], [0.1, 0.3, -0.05], with_wrench=True)]
    ref = TabulatedPathReference(LINE_BOUNDARIES, tables)
    r = ref.evaluate(np.array([0.1, 0.35, 0.75]))
    np.testing.assert_allclose(r.p[0], [0.05, 0, 0], atol=1e-12)
    np.testing.assert_allclose(r.p[1], [0.1, 0.15, 0], atol=1e-12)
    # d/ds = d/ds_loc / span (eq. (12)).
    np.testing.assert_allclose(r.dp_ds[0], [0.1 / 0.2, 0, 0], atol=1e-12)
    np.testing.assert_allclose(r.dp_ds[2], [0, 0, -0.05 / 0.5], atol=1e-12)
    assert r.has_pose.all() and r.has_wrench.tolist() == [False, False, True]
    assert not r.has_q.any()
    np.testing.assert_allclose(np.linalg.norm(r.quat, axis=1), 1.0)


def test_tabulated_reference_rejects_bad_tables():
    good = _line_table([0, 0, 0], [1, 0, 0])
    with pytest.raises(ValueError, match="boundaries"):
        TabulatedPathReference([0.0, 0.6, 0.5, 1.0], [good, good, good])
    with pytest.raises(ValueError, match="3 MP tables need 4 boundaries"):
        TabulatedPathReference([0.0, 1.0], [good, good, good])
    bad = MpTable(p=np.full((5, 3), np.nan), dp=np.zeros((5, 3)),
                  quat=np.tile([1.0, 0, 0, 0], (5, 1)), omega=np.zeros((5, 3)))
    with pytest.raises(ValueError, match="NaN"):
        TabulatedPathReference([0.0, 1.0], [bad])
