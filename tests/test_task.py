"""Tests of the Task-Skill-MP data model: YAML files, validation, conversion to MpSpec, the
shipped task files and ``mpic-drake validate``."""

import copy
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pydrake.common.yaml import yaml_load_typed

from mpic_drake.cli import main as cli
from mpic_drake.robot import panda_params
from mpic_drake.task import skills
from mpic_drake.task.load import (
    TaskFileError,
    check_trained_dmps,
    load_task,
    loads_task,
    save_task,
    validate_task,
)
from mpic_drake.task.schema import MP, CartesianBox, ControlStrategy, Objective, Skill, Task
from mpic_drake.task.summary import summarize
from mpic_drake.task.to_spec import AxisMap, to_mp_specs, to_window
from mpic_drake.task.validation import HESSIAN_WEIGHT_MAX, weight_max

SHIPPED = {
    "snap_ethernet": skills.snap_assembly_task("ethernet"),
    "snap_audio": skills.snap_assembly_task("audio"),
    "peg_in_hole": skills.peg_in_hole_task(),
}

GOOD = """
name: t
skills:
- name: a
  mps:
  - name: m0
    span: [0.0, 0.4]
    objective: {joint: true, pose: false}
    strategy: {preset: joint_motion}
  - name: m1
    span: [0.4, 1.0]
    objective: {segment: 0, pose: true, wrench: true}
    strategy: {preset: hybrid_force_motion}
"""


def _error(text: str) -> TaskFileError:
    with pytest.raises(TaskFileError) as info:
        loads_task(text, "bad.yaml")
    return info.value


# -- shipped files -------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_task_files_validate_and_match_the_skill_library(name):
    task = load_task(skills.task_path(name))
    assert task == SHIPPED[name]
    assert cli.main(["validate", str(skills.task_path(name))]) == 0


def test_shipped_snap_tasks_have_the_papers_spans_strategies_and_force_bounds():
    for connector, peak in (("ethernet", 30.0), ("audio", 20.0)):
        task = load_task(skills.task_path(f"snap-{connector}"))
        np.testing.assert_allclose(task.boundaries(), [0.0, 0.2, 0.5, 1.0])
        move, approach, insert = to_mp_specs(task)
        assert np.all(move.Q_q > 0) and np.all(move.Q_p == 0)
        assert np.all(approach.Q_p > 0) and not np.any(approach.force_axes)
        # Force along tool z = world z (tool points down); motion in the other directions.
        assert insert.force_axes.tolist() == [False, False, True, False, False, False]
        assert insert.Q_F[2] > 0 and insert.Q_p[2] == 0 and np.all(insert.Q_p[[0, 1]] > 0)
        # The bound sits above the connector's peak insertion force.
        assert peak < insert.F_max[2] < np.inf
        assert task.mps()[0].objective.segment is None


def test_shipped_peg_in_hole_has_the_papers_spans_and_strategies():
    task = load_task(skills.task_path("peg_in_hole"))
    np.testing.assert_allclose(task.boundaries(), [0.0, 0.2, 0.5, 0.7, 1.0])
    specs = to_mp_specs(task)
    assert [s.force_axes[2] for s in specs] == [False, False, True, False]
    assert [mp.objective.segment for mp in task.mps()] == [None, 0, 1, 2]
    kinds = [[e.reaction.kind for e in mp.conditions.errors] for mp in task.mps()]
    assert "spiral" in kinds[3]


def test_task_path_rejects_an_unknown_name():
    with pytest.raises(ValueError, match="peg_in_hole"):
        skills.task_path("nope")


# -- round trip and conversion ---------------------------------------------------------------


def test_yaml_round_trip_is_exact(tmp_path):
    task = skills.peg_in_hole_task(elbow_z_max=0.55)
    task.mps()[1].strategy = ControlStrategy(preset="cartesian_motion", frame="tool",
                                             Q_p=[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], Q_s=0.5)
    task.dmp_file = "dmps.npz"
    validate_task(task)
    path = tmp_path / "t.yaml"
    save_task(task, path)
    first = load_task(path)
    assert first == task
    save_task(first, tmp_path / "u.yaml")
    assert load_task(tmp_path / "u.yaml") == first
    assert (tmp_path / "u.yaml").read_text() == path.read_text()
    # Infinite bounds survive.
    assert first.mps()[1].constraints.boxes[0].lower[0] == -np.inf


def test_elbow_bound_reaches_the_mp_spec():
    specs = to_mp_specs(skills.peg_in_hole_task(elbow_z_max=0.55))
    assert np.isinf(specs[0].elbow_upper[2])
    for spec in specs[1:]:
        assert spec.elbow_upper[2] == 0.55 and spec.elbow_lower[2] == 0.1
        assert np.isinf(spec.tcp_upper).all()


def test_tool_frame_values_are_mapped_to_world_axes():
    axes = AxisMap.from_names(["y", "-x", "-z"])  # tool x -> world y, tool y -> -world x
    np.testing.assert_array_equal(axes.weights_to_world([1, 2, 3, 4, 5, 6], "tool"),
                                  [2, 1, 3, 5, 4, 6])
    assert axes.axis_to_world(0, "tool") == (1, 1.0)
    assert axes.axis_to_world(2, "tool") == (2, -1.0)
    assert axes.axis_to_world(5, "tool") == (5, -1.0)
    task = loads_task(GOOD.replace("name: t\n", "name: t\ntool_axes: [y, -x, -z]\n").replace(
        "{preset: hybrid_force_motion}",
        "{preset: hybrid_force_motion, frame: tool, Q_p: [1, 2, 0, 4, 5, 6], force_axes: [fx]}"))
    spec = to_mp_specs(task)[1]
    np.testing.assert_array_equal(spec.Q_p, [2, 1, 0, 5, 4, 6])
    assert spec.force_axes.tolist() == [False, True, False, False, False, False]
    # Q_F not overridden: the preset's tool z lands on world z.
    assert spec.Q_F[2] > 0 and spec.Q_F.sum() == spec.Q_F[2]


def test_window_maps_progress_at_below_and_above_every_boundary():
    task = load_task(skills.task_path("peg_in_hole"))
    window = to_window(task)
    b = task.boundaries()
    for i in range(1, len(b) - 1):
        assert window.index([b[i] - 1e-9, b[i], b[i] + 1e-9]).tolist() == [i - 1, i, i]
    assert window.index([0.0, 1.0]).tolist() == [0, len(b) - 2]
    assert window.stacked("Q_F", window.index([0.6]))[0, 2] > 0


# -- malformed files -------------------------------------------------------------------------


@pytest.mark.parametrize("old, new, path, value", [
    # unknown key
    ("    strategy: {preset: joint_motion}", "    strategy: {preset: joint_motion, Qp: 1}",
     "skills[0].mps[0].strategy.Qp", "Qp"),
    ("name: t\n", "name: t\ncolour: red\n", "colour", "colour"),
    # wrong types
    ("span: [0.0, 0.4]", "span: 0.4", "skills[0].mps[0].span", 0.4),
    ("span: [0.0, 0.4]", "span: [0.0, abc]", "skills[0].mps[0].span[1]", "abc"),
    ("{joint: true, pose: false}", "{joint: 1, pose: false}",
     "skills[0].mps[0].objective.joint", 1),
    ("{segment: 0, pose", "{segment: 0.5, pose", "skills[0].mps[1].objective.segment", 0.5),
    # wrong types that yaml_load_typed alone would convert or report without a path
    ("name: t\n", "name: t\ntool_axes: xyz\n", "tool_axes", "xyz"),
    ("{preset: hybrid_force_motion}", "{preset: hybrid_force_motion, force_axes: fz}",
     "skills[0].mps[1].strategy.force_axes", "fz"),
    ("{preset: joint_motion}", '{preset: joint_motion, Q_s: "2.5"}',
     "skills[0].mps[0].strategy.Q_s", "2.5"),
    ("{joint: true, pose: false}", '{joint: "true", pose: false}',
     "skills[0].mps[0].objective.joint", "true"),
    ("    strategy: {preset: joint_motion}", "    strategy: 3", "skills[0].mps[0].strategy", 3),
    ("    strategy: {preset: joint_motion}", "    strategy:", "skills[0].mps[0].strategy", None),
    ("{preset: joint_motion}",
     "{preset: joint_motion}\n    conditions: {errors: [{kind: stuck, limit: 1.0, "
     "reaction: {kind: hold, retries: 2}}]}",
     "skills[0].mps[0].conditions.errors[0].reaction.retries", "retries"),
    # missing required fields (the dataclasses' defaults are empty)
    ("name: t\n", "", "name", ""),
    ("  - name: m0\n    span", "  - span", "skills[0].mps[0].name", ""),
    # a misspelled required field: the unknown key is named, not the missing MPs
    ("  mps:\n  - name: m0", "  mpses:\n  - name: m0", "skills[0].mpses", "mpses"),
    # overlapping and gapped spans, tiling of [0, 1]
    ("span: [0.4, 1.0]", "span: [0.3, 1.0]", "skills[0].mps[1].span[0]", 0.3),
    ("span: [0.4, 1.0]", "span: [0.5, 1.0]", "skills[0].mps[1].span[0]", 0.5),
    ("span: [0.0, 0.4]", "span: [0.1, 0.4]", "skills[0].mps[0].span[0]", 0.1),
    ("span: [0.4, 1.0]", "span: [0.4, 0.9]", "skills[0].mps[1].span[1]", 0.9),
    ("span: [0.4, 1.0]", "span: [0.4, 0.4]", "skills[0].mps[1].span", [0.4, 0.4]),
    # negative weights, bad lengths
    ("{preset: hybrid_force_motion}",
     "{preset: hybrid_force_motion, Q_p: [1, 1, -1, 1, 1, 1]}",
     "skills[0].mps[1].strategy.Q_p[2]", -1.0),
    ("{preset: joint_motion}", "{preset: joint_motion, R: [1, 1, 1]}",
     "skills[0].mps[0].strategy.R", [1.0, 1.0, 1.0]),
    ("{preset: joint_motion}", "{preset: joint_motion, Q_sdot: -2}",
     "skills[0].mps[0].strategy.Q_sdot", -2.0),
    # unknown frames and names
    ("{preset: joint_motion}", "{preset: joint_motion}\n    constraints: {boxes: [{frame: wrist}]}",
     "skills[0].mps[0].constraints.boxes[0].frame", "wrist"),
    ("{preset: hybrid_force_motion}", "{preset: hybrid_force_motion, frame: base}",
     "skills[0].mps[1].strategy.frame", "base"),
    ("{preset: joint_motion}", "{preset: joint_fast}", "skills[0].mps[0].strategy.preset",
     "joint_fast"),
    ("{preset: hybrid_force_motion}", "{preset: hybrid_force_motion, force_axes: [z]}",
     "skills[0].mps[1].strategy.force_axes[0]", "z"),
    ("name: t\n", "name: t\ntool_axes: [x, x, -z]\n", "tool_axes", ["x", "x", "-z"]),
    # objective and strategy disagree
    ("{segment: 0, pose: true, wrench: true}", "{segment: 0, pose: true}",
     "skills[0].mps[1].strategy.Q_F", None),
    # bad conditions
    ("{preset: joint_motion}",
     "{preset: joint_motion}\n    conditions: {thresholds: [{signal: wrench, axis: z, "
     "smaller: -3}]}", "skills[0].mps[0].conditions.thresholds[0].axis", "z"),
    ("{preset: joint_motion}",
     "{preset: joint_motion}\n    conditions: {errors: [{kind: stuck, limit: 1.0, "
     "reaction: {kind: jump}}]}", "skills[0].mps[0].conditions.errors[0].reaction.kind", "jump"),
    ("{preset: joint_motion}",
     "{preset: joint_motion}\n    conditions: {errors: [{kind: timeout, limit: -1.0}]}",
     "skills[0].mps[0].conditions.errors[0].limit", -1.0),
    ("{preset: joint_motion}",
     "{preset: joint_motion}\n    conditions: {errors: [{kind: stuck, limit: 1.0, "
     "reaction: {kind: spiral, duration_s: 2.0, spiral_force_ramp_s: 2.5}}]}",
     "skills[0].mps[0].conditions.errors[0].reaction.spiral_force_ramp_s", 2.5),
    ("{preset: joint_motion}",
     "{preset: joint_motion}\n    conditions: {errors: [{kind: stuck, limit: 1.0, "
     "reaction: {kind: spiral, spiral_speed_max: -0.01}}]}",
     "skills[0].mps[0].conditions.errors[0].reaction.spiral_speed_max", -0.01),
    ("{preset: joint_motion}",
     "{preset: joint_motion}\n    conditions: {errors: [{kind: stuck, limit: 1.0, "
     "reaction: {kind: spiral, spiral_lateral_force_max: 0.0}}]}",
     "skills[0].mps[0].conditions.errors[0].reaction.spiral_lateral_force_max", 0.0),
    ("{preset: joint_motion}", "{preset: joint_motion, force_entry: ramp}",
     "skills[0].mps[0].strategy.force_entry", "ramp"),
    ("{preset: joint_motion}", "{preset: joint_motion, model_wrench: lateral}",
     "skills[0].mps[0].strategy.model_wrench", "lateral"),
    ("{preset: joint_motion}",
     "{preset: joint_motion}\n    constraints: {guard_speed_max: 0.0}",
     "skills[0].mps[0].constraints.guard_speed_max", 0.0),
    ("{preset: joint_motion}",
     "{preset: joint_motion}\n    constraints: {guard_axis_speed_max: [.inf, .inf, -0.01]}",
     "skills[0].mps[0].constraints.guard_axis_speed_max[2]", -0.01),
    ("{preset: joint_motion}",
     "{preset: joint_motion}\n    constraints: {guard_axis_speed_max: [0.01, 0.01]}",
     "skills[0].mps[0].constraints.guard_axis_speed_max", [0.01, 0.01]),
    ("{preset: joint_motion}",
     "{preset: joint_motion}\n    conditions: {errors: [{kind: missed}]}",
     "skills[0].mps[0].conditions.errors[0].kind", "missed"),
    ("{preset: joint_motion}",
     "{preset: joint_motion}\n    constraints: {sdot_min: 0.5, sdot_max: 0.2}",
     "skills[0].mps[0].constraints.sdot_min", 0.5),
    ("  - name: m1\n", "  - name: m0\n", "skills[0].mps[1].name", "m0"),
    # thresholds relative to the MP's goal: positions of an MP with a pose objective only
    ("{preset: hybrid_force_motion}",
     "{preset: hybrid_force_motion}\n    conditions: {thresholds: [{signal: wrench, axis: fz, "
     "frame: goal, smaller: -3}]}", "skills[0].mps[1].conditions.thresholds[0].frame", "goal"),
    ("{preset: joint_motion}",
     "{preset: joint_motion}\n    conditions: {thresholds: [{signal: position, axis: z, "
     "frame: goal, smaller: 0.001}]}", "skills[0].mps[0].conditions.thresholds[0].frame",
     "goal"),
    ("{preset: hybrid_force_motion}",
     "{preset: hybrid_force_motion}\n    conditions: {thresholds: [{signal: position, axis: z, "
     "frame: target, smaller: 0.001}]}", "skills[0].mps[1].conditions.thresholds[0].frame",
     "target"),
])
def test_malformed_files_name_the_field_and_the_value(old, new, path, value):
    assert old in GOOD
    err = _error(GOOD.replace(old, new, 1))
    assert err.source == "bad.yaml"
    assert err.path == path
    if value is not None:
        assert err.value == value
        assert repr(value) in str(err)
    # A field of an MP names the MP too (GOOD's MPs are m0 and m1; a renamed one its new name).
    mp = re.search(r"mps\[(\d)\]", path)
    where = path
    if mp is not None:
        if not path.endswith(".name"):
            assert err.mp == f"m{mp.group(1)}"
        if err.mp is not None:
            where += f" (MP '{err.mp}')"
    assert str(err).startswith(f"bad.yaml: {where}: ")


@pytest.mark.parametrize("text, path, problem", [
    ("name: t\n", "skills", "a task needs at least one skill"),
    ("name: t\nskills:\n- name: a\n", "skills[0].mps", "a skill needs at least one MP"),
    ("name: t\nskills:\n- mps: []\n", "skills[0].name", "a skill needs a name"),
    ("name: t\nskills:\n- name: a\n  mps:\n  - {span: [0.0, 1.0]}\n", "skills[0].mps[0].name",
     "an MP needs a name"),
])
def test_missing_required_fields_are_named(text, path, problem):
    err = _error(text)
    assert err.path == path and problem in str(err)
    assert str(err).startswith(f"bad.yaml: {path}: {problem}")


def test_the_schema_check_catches_what_yaml_load_typed_converts_silently():
    """yaml_load_typed alone would load these files (a string as the list of its characters, a
    quoted number as a number); the task loader rejects them with the field's path."""
    for old, new, path in (("name: t\n", "name: t\ntool_axes: xyz\n", "tool_axes"),
                           ("{preset: joint_motion}", '{preset: joint_motion, Q_s: "2.5"}',
                            "skills[0].mps[0].strategy.Q_s")):
        text = GOOD.replace(old, new, 1)
        typed = yaml_load_typed(schema=Task, data=text)
        assert typed.tool_axes == ["x", "y", "z"] or typed.skills[0].mps[0].strategy.Q_s == 2.5
        assert _error(text).path == path


def test_a_position_threshold_relative_to_the_goal_loads_round_trips_and_is_summarized(tmp_path):
    text = GOOD.replace("{preset: hybrid_force_motion}", (
        "{preset: hybrid_force_motion}\n    conditions: {thresholds: [{signal: position, "
        "axis: z, frame: goal, smaller: 0.0005, dwell_s: 0.05}]}"), 1)
    task = loads_task(text, "goal.yaml")
    (th,) = task.mps()[1].conditions.thresholds
    assert (th.signal, th.axis, th.frame, th.smaller, th.greater) == (
        "position", "z", "goal", 0.0005, None)
    save_task(task, tmp_path / "goal.yaml")
    assert load_task(tmp_path / "goal.yaml") == task
    assert "position z - goal z < 0.0005 for 0.05 s" in summarize(task)


def test_shipped_position_thresholds_are_relative_to_the_mp_goal():
    """A moved workpiece (goal offset) moves the MP's goal: no shipped threshold is a world
    height of the default board any more."""
    for name in sorted(SHIPPED):
        for mp in load_task(skills.task_path(name)).mps():
            for th in mp.conditions.thresholds:
                assert th.signal != "position" or th.frame == "goal", (name, mp.name, th)
    (slide_drop,) = SHIPPED["peg_in_hole"].mps()[2].conditions.thresholds
    assert slide_drop.smaller == pytest.approx(skills.PEG_SLIDE_GOAL_DEPTH - skills.PEG_DROP_DEPTH)
    for name in ("snap_audio", "snap_ethernet"):
        (seated,) = SHIPPED[name].mps()[2].conditions.thresholds
        assert seated.smaller == skills.SNAP_SEATED_TOLERANCE


def test_unreadable_files_are_errors(tmp_path):
    for text, problem in (("", "empty"), ("  \n# only a comment\n", "no YAML document"),
                          ("skills: [1,\n", "not valid YAML"), ("- 1\n- 2\n", "mapping")):
        err = _error(text)
        assert problem in str(err) and str(err).startswith("bad.yaml")
    with pytest.raises(TaskFileError, match="no such file"):
        load_task(tmp_path / "missing.yaml")


def test_task_objects_are_validated_too():
    task = Task(name="t", skills=[Skill(name="a", mps=[
        MP(name="m", span=[0.0, 1.0], objective=Objective(segment=0, pose=True),
           strategy=ControlStrategy(preset="cartesian_motion"))])])
    validate_task(task)
    task.mps()[0].constraints.boxes.append(CartesianBox(frame="knee"))
    with pytest.raises(TaskFileError, match=r"skills\[0\]\.mps\[0\]\.constraints\.boxes\[0\]"):
        validate_task(task)
    with pytest.raises(ValueError, match="connector"):
        skills.snap_assembly_task("usb")


# -- mpic-drake validate ---------------------------------------------------------------------


def test_validate_prints_a_summary(capsys):
    path = skills.task_path("snap_ethernet")
    assert cli.main(["validate", str(path)]) == 0
    out = capsys.readouterr().out
    for text in ("3 skills, 3 MPs", "MP 2 'insert'", "[0.5, 1]", "snap_insert",
                 "force axes (world) ['fz']", "|F| <= [40, 40, 40", "-> spiral", "OK"):
        assert text in out


def test_validate_exits_2_and_names_file_field_and_value(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text(GOOD.replace("span: [0.4, 1.0]", "span: [0.45, 1.0]"))
    assert cli.main(["validate", str(bad)]) == 2
    err = capsys.readouterr().err
    assert str(bad) in err and "skills[0].mps[1].span[0]" in err and "0.45" in err
    for path in (tmp_path / "missing.yaml", tmp_path / "empty.yaml"):
        if path.name == "empty.yaml":
            path.write_text("")
        assert cli.main(["validate", str(path)]) == 2
        assert str(path) in capsys.readouterr().err
    assert cli.main(["validate"]) == 2


def test_installed_script_validates(tmp_path):
    script = Path(sys.executable).parent / "mpic-drake"
    if not script.exists():
        pytest.skip("the mpic-drake script is not installed next to this Python")
    bad = tmp_path / "bad.yaml"
    bad.write_text(GOOD.replace("{preset: joint_motion}", "{preset: joint_motion, Q_q: [-1]}"))
    result = subprocess.run([str(script), "validate", str(bad)], capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 2
    assert "skills[0].mps[0].strategy.Q_q" in result.stderr and str(bad) in result.stderr
    assert result.stdout == ""


# -- limits beyond the Panda's own, weights that make the QP meaningless ----------------------

JOINT = "{preset: joint_motion}"
HYBRID = "{preset: hybrid_force_motion}"


def _constraints(text: str) -> str:
    return f"{JOINT}\n    constraints: {text}"


@pytest.mark.parametrize("old, new, path, message", [
    (JOINT, _constraints("{q_min: [-2.9, -1.7, -2.8, -3.0, -2.8, 0.0, -2.8]}"),
     "skills[0].mps[0].constraints.q_min[0]",
     "is below the Panda's limit of joint 1, -2.8973 rad (got -2.9)"),
    (JOINT, _constraints("{q_max: [2.8, 1.7, 2.8, 0.0, 2.8, 3.7, 2.8]}"),
     "skills[0].mps[0].constraints.q_max[3]",
     "is above the Panda's limit of joint 4, -0.0698 rad (got 0.0)"),
    (JOINT, _constraints("{qdot_d_max: [0.5, 0.5, 0.5, 0.5, 3.0, 0.5, 0.5]}"),
     "skills[0].mps[0].constraints.qdot_d_max[4]",
     "is above the Panda's velocity limit of joint 5, 2.61 rad/s (got 3.0)"),
    (HYBRID, "{preset: hybrid_force_motion, Q_p: [1e5, 1e5, 0, 1e300, 1e4, 1e4]}",
     "skills[0].mps[1].strategy.Q_p[3]", "must be <= 1e+08 (larger weights make the QP "
     "ill-conditioned, see mpic_drake.task.validation) (got 1e+300)"),
    (HYBRID, "{preset: hybrid_force_motion, Q_sdot: 1e9}", "skills[0].mps[1].strategy.Q_sdot",
     "must be <= 1e+08"),
    (HYBRID, "{preset: hybrid_force_motion, frame: tool, Q_F: [0, 0, 1e15, 0, 0, 0]}",
     "skills[0].mps[1].strategy.Q_F[2]", "must be <= 1.88e+14"),
    (JOINT, "{preset: joint_motion, Q_q: [1e9, 1, 1, 1, 1, 1, 1]}",
     "skills[0].mps[0].strategy.Q_q[0]", "must be <= 9.87e+08"),
    (JOINT, "{preset: joint_motion, R: [0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 2e8]}",
     "skills[0].mps[0].strategy.R[6]", "must be <= 1e+08"),
    (HYBRID, "{preset: hybrid_force_motion, K_e: [1e4, 1e4, 1e12, 1e2, 1e2, 1e2]}",
     "skills[0].mps[1].strategy.K_e[2]", "must be <= 1e+09 (stiffer than any contact"),
    (HYBRID, "{preset: hybrid_force_motion, Q_s: .nan}", "skills[0].mps[1].strategy.Q_s",
     "must be a finite number (got nan)"),
    (HYBRID, "{preset: hybrid_force_motion, R_s: .inf}", "skills[0].mps[1].strategy.R_s",
     "must be a finite number (got inf)"),
    (HYBRID, "{preset: hybrid_force_motion, Q_p: [1, 1, 0, 1, -1e-3, 1]}",
     "skills[0].mps[1].strategy.Q_p[4]",
     "must be >= 0.0 (weights cannot be negative) (got -0.001)"),
])
def test_limits_beyond_the_panda_and_meaningless_weights_are_rejected(old, new, path, message):
    err = _error(GOOD.replace(old, new, 1))
    mp = "m0" if ".mps[0]." in path else "m1"
    assert err.path == path and err.mp == mp
    assert str(err).startswith(f"bad.yaml: {path} (MP '{mp}'): {message}")
    assert "np.float64" not in str(err)


def test_limits_within_the_panda_and_weights_up_to_the_bounds_pass():
    within = _constraints("{q_min: [-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, "
                          "-2.8973], q_max: [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, "
                          "2.8973], qdot_d_max: [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61]}")
    task = loads_task(GOOD.replace(JOINT, within, 1), "good.yaml")
    np.testing.assert_array_equal(to_mp_specs(task)[0].q_max, panda_params.Q_MAX)
    # A thousand times the presets' weights is still a meaningful QP; scientific notation
    # without a point (YAML 1.2, as yaml_load_typed reads it) is a number.
    big = "{preset: hybrid_force_motion, Q_p: [1e8, 1e8, 0, 1e7, 1e7, 1e7], Q_F: [0, 0, 2e9, " \
          "0, 0, 0], Q_sdot: 1E4, K_e: [1e4, 1e4, 1e9, 1e2, 1e2, 1e2]}"
    spec = to_mp_specs(loads_task(GOOD.replace(HYBRID, big, 1), "good.yaml"))[1]
    assert spec.Q_p[0] == 1e8 and spec.Q_F[2] == 2e9 and spec.Q_sdot == 1e4
    assert weight_max("Q_p") == HESSIAN_WEIGHT_MAX == 1e8
    assert weight_max("Q_F") == pytest.approx(1e8 * 1370.0**2)
    assert weight_max("Q_q") == pytest.approx(1e8 * np.pi**2)
    # A quoted number is still a string.
    assert _error(GOOD.replace(HYBRID, '{preset: hybrid_force_motion, Q_s: "1e3"}', 1)).path \
        == "skills[0].mps[1].strategy.Q_s"


def test_errors_show_plain_numbers_and_tasks_built_in_code_are_bounded_too():
    err = TaskFileError("t.yaml", "x", "bad", np.float64(4.0))
    assert str(err) == "t.yaml: x: bad (got 4.0)" and type(err.value) is float
    assert TaskFileError("t.yaml", "x", "bad", np.array([1.0, 2.0])).value == [1.0, 2.0]
    task = skills.peg_in_hole_task()
    task.mps()[1].constraints.qdot_d_max = [3.0] * 7
    with pytest.raises(TaskFileError, match=r"skills\[1\]\.mps\[0\]\.constraints\.qdot_d_max"
                                            r"\[0\] \(MP 'approach'\): is above the Panda's "
                                            r"velocity limit of joint 1, 2.175 rad/s"):
        validate_task(task, "peg.yaml")


@pytest.mark.parametrize("name", sorted(SHIPPED))
def test_shipped_tasks_and_showcase_tasks_are_within_every_bound(name):
    """The shipped files and the showcases' tasks (the skill library's, with the showcases'
    elbow bound) validate with the Panda's limits and the weight bounds."""
    validate_task(load_task(skills.task_path(name)))
    validate_task(SHIPPED[name])
    if name == "peg_in_hole":
        validate_task(skills.peg_in_hole_task(elbow_z_max=0.55))


# -- a trained task's DMP file against the task ---------------------------------------------


def _demonstration():
    """A 2 s demonstration on the snap task's two segments: a min-jerk descent, then pressing
    with a ramped force."""
    from mpic_drake.robot.kinematics import PandaKinematics
    from mpic_drake.teaching.import_checks import pose_vectors, tool_in_flange
    from mpic_drake.teaching.recording import Demonstration

    t = np.arange(0.0, 2.0, 0.01)
    tau = np.clip(t, 0.0, 1.0)
    blend = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    wrench = np.zeros((len(t), 6))
    wrench[:, 2] = -8.0 * np.clip(t - 1.0, 0.0, None)
    q = np.outer(blend, np.linspace(0.1, 0.4, 7)) + np.array(panda_params.Q0_ABOVE_BOARD)
    meta = {"robot": "panda", "tool": "rj45", "segments": [
        {"name": "approach", "t_start": 0.0, "t_end": 1.0},
        {"name": "insert", "t_start": 1.0, "t_end": float(t[-1])}]}
    # train checks the recorded pose against FK(q) of the tool: the TCP pose is FK(q) of the plug.
    tcp_pose = pose_vectors(PandaKinematics(tool_in_flange("rj45")).tcp_pose(q))
    return Demonstration(t=t, q=q, v=np.gradient(q, t, axis=0), tcp_pose=tcp_pose,
                         wrench=wrench, metadata=meta)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """The shipped snap task trained by ``mpic-drake train``: (task file, task, DMPs)."""
    from mpic_drake.dmp import TaskDmps
    from mpic_drake.teaching.recording import save_npz

    out = tmp_path_factory.mktemp("trained")
    demo = save_npz(_demonstration(), out / "demo.npz")
    assert cli.main(["train", str(demo), "--task", str(skills.task_path("snap_ethernet")),
                     "--out", str(out), "--n-basis", "10"]) == 0
    path = out / "snap_ethernet.yaml"
    task = load_task(path)
    return path, task, TaskDmps.load(path.parent / task.dmp_file)


def test_a_good_trained_task_passes(trained):
    from mpic_drake.execution.run import load_trained_task

    path, task, dmps = trained
    check_trained_dmps(task, dmps, path, path.parent / task.dmp_file)
    loaded, loaded_dmps, _ = load_trained_task(path)
    check_trained_dmps(loaded, loaded_dmps, path, "dmps.json")


def _without(dmps, i, channel):
    from mpic_drake.dmp import MpDmps, TaskDmps

    entries = list(dmps.mps)
    kept = {c: getattr(entries[i], c) for c in ("joint", "pose", "wrench") if c != channel}
    entries[i] = MpDmps(name=entries[i].name, **kept)
    return TaskDmps(dmps.boundaries, entries)


def test_a_dmp_file_missing_a_channel_the_task_uses_is_rejected(trained):
    path, task, dmps = trained
    with pytest.raises(TaskFileError) as info:
        check_trained_dmps(task, _without(dmps, 2, "wrench"), path, "snap_dmps.json")
    assert str(info.value) == (
        f"{path}: skills[2].mps[0].objective.wrench (MP 'insert'): the MP tracks its wrench but "
        "snap_dmps.json has no wrench DMP for it (retrain the task: mpic-drake train) (got True)")
    # The approach MP trained on its pose only, the task (edited after training) tracks joints.
    edited = copy.deepcopy(task)
    edited.mps()[1].objective.joint = True
    with pytest.raises(TaskFileError, match=r"skills\[1\]\.mps\[0\]\.objective\.joint \(MP "
                                            r"'approach'\): the MP tracks its joint but d.json"):
        check_trained_dmps(edited, dmps, path, "d.json")
    # A generated MP (segment: null) carries a placeholder the run replaces: not checked.
    assert task.mps()[0].objective.segment is None


def test_a_dmp_file_of_another_task_is_rejected(trained):
    from mpic_drake.dmp import MpDmps, TaskDmps

    path, task, dmps = trained
    fewer = TaskDmps([0.0, 0.5, 1.0], list(dmps.mps[1:]))
    with pytest.raises(TaskFileError, match=r": dmp_file: d.json holds the DMPs of 2 MP\(s\), "
                                            r"the task has 3 \(got 'd.json'\)$"):
        check_trained_dmps(task, fewer, path, "d.json")
    moved = TaskDmps([0.0, 0.25, 0.5, 1.0], list(dmps.mps))
    with pytest.raises(TaskFileError, match=r"skills\[0\]\.mps\[0\]\.span\[1\] \(MP "
                                            r"'move_to_start'\): the MP ends at s = 0.25 in "
                                            r"d.json \(got 0.2\)"):
        check_trained_dmps(task, moved, path, "d.json")
    renamed = list(dmps.mps)
    renamed[2] = MpDmps(name="press", pose=renamed[2].pose, wrench=renamed[2].wrench)
    with pytest.raises(TaskFileError, match="d.json holds MP 3's DMPs under the name 'press'"):
        check_trained_dmps(task, TaskDmps(dmps.boundaries, renamed), path, "d.json")
