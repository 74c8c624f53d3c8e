"""Output files: checked before any long work, written atomically, valid JSON (no Infinity)."""

from __future__ import annotations

import json
import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from mpic_drake.cli.main import main
from mpic_drake.execution.closed_loop import RunOptions
from mpic_drake.execution.report import (
    force_bound_excess,
    force_bound_ratio_max,
    force_bound_ratio_peak,
    json_safe,
)
from mpic_drake.execution.run import check_output_paths
from mpic_drake.execution.run_log import RunLog
from mpic_drake.files import OutputPathError, atomic_write, check_writable
from mpic_drake.messages import MpWindow
from mpic_drake.task import skills
from mpic_drake.task.to_spec import to_window


def _no_constants(name):
    raise AssertionError(f"the JSON holds {name}")


def _a_file(tmp_path: Path) -> Path:
    path = tmp_path / "a_file"
    path.write_text("not a folder")
    return path


def test_a_path_under_a_file_is_not_writable_and_nothing_is_created(tmp_path):
    blocker = _a_file(tmp_path)
    for path, folder in ((blocker / "report.json", False), (blocker / "sub" / "r.json", False),
                         (blocker / "plots", True)):
        with pytest.raises(OutputPathError, match=f"--x {path}: cannot be written: .*a file"):
            check_writable(path, "--x", folder=folder)
    with pytest.raises(OutputPathError, match="it is a folder, not a file"):
        check_writable(tmp_path, "--report")
    with pytest.raises(OutputPathError, match="it is a file, not a folder"):
        check_writable(blocker, "--plots", folder=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]


def test_a_writable_path_passes_and_creates_nothing(tmp_path):
    check_writable(tmp_path / "new" / "deeper" / "report.json", "--report")
    check_writable(tmp_path / "plots", "--plots", folder=True)
    check_writable(tmp_path, "--plots", folder=True)
    assert list(tmp_path.iterdir()) == []


def test_a_read_only_place_is_not_writable(tmp_path):
    # /proc takes no new files, not even from root; a folder without write permission only
    # stops other users.
    with pytest.raises(OutputPathError, match="--html /proc/mpic/run.html: cannot be written"):
        check_writable("/proc/mpic/run.html", "--html")
    if os.geteuid() != 0:
        locked = tmp_path / "locked"
        locked.mkdir()
        locked.chmod(0o500)
        try:
            with pytest.raises(OutputPathError, match="cannot be written"):
                check_writable(locked / "report.json", "--report")
        finally:
            locked.chmod(0o700)


def test_run_options_are_checked_per_option(tmp_path):
    blocker = _a_file(tmp_path)
    check_output_paths(RunOptions(report=tmp_path / "r.json", plots_dir=tmp_path / "p",
                                  html=tmp_path / "h.html"))
    for field, what in (("report", "--report"), ("plots_dir", "--plots"), ("html", "--html")):
        with pytest.raises(ValueError, match=f"^{what} {blocker}/x: cannot be written"):
            check_output_paths(RunOptions(**{field: blocker / "x"}))


@pytest.mark.parametrize("option", ["--report", "--plots", "--html"])
def test_demo_with_an_unwritable_path_exits_2_before_teaching(tmp_path, capsys, option):
    bad = _a_file(tmp_path) / "out"
    assert main(["demo", "peg-in-hole", "--no-progress", option, str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "teaching" not in err, err
    assert err.startswith(f"mpic-drake demo peg-in-hole: error: {option} {bad}: cannot be "
                          f"written: {bad.parent} is a file, not a folder")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]


def test_an_interrupted_write_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "report.json"
    path.write_text('{"old": true}')

    def half_then_ctrl_c(f):
        f.write(b'{"new": ')
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        atomic_write(path, half_then_ctrl_c)
    assert path.read_text() == '{"old": true}'
    assert [p.name for p in tmp_path.iterdir()] == ["report.json"]
    atomic_write(path, lambda f: f.write(b"{}"))
    assert path.read_text() == "{}"
    mask = os.umask(0o022)
    os.umask(mask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~mask  # as open() makes it, not 0o600
    with pytest.raises(KeyboardInterrupt):
        atomic_write(tmp_path / "new.json", half_then_ctrl_c)
    assert [p.name for p in tmp_path.iterdir()] == ["report.json"]


def test_a_run_log_is_saved_atomically_under_its_npz_name(tmp_path):
    n = 3
    z = np.zeros((n, 7))
    log = RunLog(t=np.arange(n) * 0.01, q=z, v=z, tcp_pose=z, elbow=z[:, :3], wrench=z[:, :6],
                 progress=z[:, :3], insertion_depth=np.zeros(n), solve_ms=np.zeros(n),
                 iterations=np.zeros(n))
    log.save(tmp_path / "run")
    assert [p.name for p in tmp_path.iterdir()] == ["run.npz"]
    assert np.load(tmp_path / "run.npz")["t"].shape == (n,)


def _running_log(wrench: np.ndarray, true: np.ndarray | None) -> RunLog:
    n = len(wrench)
    z = np.zeros((n, 7))
    log = RunLog(t=np.arange(n) * 0.01, q=z, v=z, tcp_pose=z, elbow=z[:, :3], wrench=wrench,
                 progress=z[:, :3], insertion_depth=np.zeros(n), solve_ms=np.zeros(n),
                 iterations=np.zeros(n), active_mp=np.zeros(n, dtype=int),
                 task_state=["running"] * n)
    if true is not None:
        log.true_wrench = true
        log.true_force_peak = np.linalg.norm(true[:, :3], axis=1)
    return log


def _peg_window(f_max=None) -> MpWindow:
    """The peg-in-hole task's window with every MP's force bound ``f_max`` (3,) in world x, y,
    z (None: unbounded)."""
    task_window = to_window(skills.peg_in_hole_task())
    bound = np.full(6, np.inf)
    if f_max is not None:
        bound[:3] = f_max
    return MpWindow(task_window.boundaries, [replace(mp, F_max=bound)
                                             for mp in task_window.mps])


def test_the_bound_excess_is_per_axis_on_the_true_force_and_null_without_bounds():
    f_max = np.array([10.0, 12.0, 25.0])
    window = _peg_window(f_max)
    estimate = np.zeros((4, 6))
    true = np.zeros((4, 6))
    true[2, 2] = -(f_max[2] + 3.0)  # 3 N over on z; the estimate saw nothing
    true[1, :2] = 0.9 * f_max[:2]  # the norm of x and y is over, no axis is
    assert force_bound_excess(_running_log(estimate, true), window) == pytest.approx(3.0)
    # Without the truth (a log from hardware) the estimate is judged.
    assert force_bound_excess(_running_log(estimate, None), window) == pytest.approx(
        -float(np.min(f_max)))
    excess = force_bound_excess(_running_log(estimate, true), _peg_window())
    assert excess is None
    assert json.dumps({"force_bound_excess_N": excess}) == '{"force_bound_excess_N": null}'


def test_the_largest_ratio_is_located_in_time_axis_and_mp():
    window = _peg_window(np.array([10.0, 20.0, 25.0]))
    true = np.zeros((5, 6))
    true[1, 2] = -30.0  # 1.2 x on z
    true[3, 0] = 13.0  # 1.3 x on x, the largest ratio though not the largest force
    log = _running_log(np.zeros((5, 6)), true)
    log.active_mp = np.array([0, 1, 1, 2, 2])
    log.reaction = ["", "", "", "spiral", ""]
    log.progress[:, 0] = np.linspace(0.0, 0.4, 5)
    at = force_bound_ratio_peak(log, window)
    assert force_bound_ratio_max(log, window) == pytest.approx(1.3)
    assert at == {"t": pytest.approx(0.03), "axis": "x", "force_N": 13.0, "bound_N": 10.0,
                  "mp": window.mps[2].name, "reaction": "spiral", "s": pytest.approx(0.3)}
    assert force_bound_ratio_peak(log, _peg_window()) is None


def test_json_safe_turns_every_non_finite_figure_into_null():
    report = {"a": float("inf"), "b": [np.float64(-np.inf), np.nan, 1.5], "c": {"d": np.int64(3)}}
    text = json.dumps(json_safe(report), allow_nan=False)
    assert json.loads(text, parse_constant=_no_constants) == {"a": None, "b": [None, None, 1.5],
                                                             "c": {"d": 3}}


def test_the_summary_of_a_run_whose_force_figures_are_missing_prints(tmp_path, capsys):
    """A measurement fault logs NaN; the report writes the missing figures as null and the
    printed summary still comes out (it crashed on a None force RMSE)."""
    from mpic_drake.execution.report import print_summary

    report = json.loads(json.dumps(json_safe({
        "scenario": "x", "success": False, "task_state": "failed", "task_reason": "fault",
        "sim_time_s": 1.0, "wall_time_s": 1.0, "realtime_factor": 1.0, "interrupted": False,
        "goal_offset_m": [0.0, 0.0, 0.0],
        "mpc": {"solver": "rti", "steps": 1, "solve_ms": {"median": 1.0, "p95": 1.0, "p99": 1.0,
                                                          "max": 1.0}, "failures": 0},
        "mps": [{"name": "slide", "s_range": [0.5, 0.7], "pos_rmse_m": float("nan"),
                 "force_rmse_N": float("nan"), "demo_peak_force_N": 19.8,
                 "reference_peak_force_N": 11.3, "succeeded": False}],
        "max_contact_force_N": float("nan"), "max_estimated_force_N": None,
        "force_bound_excess_N": float("inf"), "insertion_depth_m": 0.0,
        "insertion_target_m": None, "elbow_z_max_m": 0.6, "elbow_z_max_run_m": 0.6,
        "elbow_z_limit_m": None}), allow_nan=False))
    print_summary(report)
    out = capsys.readouterr().out
    assert "MP slide" in out and "force RMSE -" in out
