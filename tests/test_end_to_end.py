"""End to end: a paper scenario taught, trained and executed by the whole Diagram.

One short scenario, the peg-in-hole of paper §III-B: simulated kinesthetic teaching,
segmentation, DMP training, then the closed loop of station (PD + estimator + plant),
DmpReference, TaskSequencer and MPIC-PF through its four MPs (move, approach + contact, hybrid
slide pressing down, insertion). The assertions are the scenario's acceptance criteria, read from
the run report and log.
"""

import json

import numpy as np
import pytest

from mpic_drake.execution.closed_loop import RunOptions, end_time
from mpic_drake.execution.showcases import SHOWCASES, run_showcase
from mpic_drake.task.to_spec import to_window

REPORT_KEYS = {"scenario", "success", "sim_time_s", "wall_time_s", "realtime_factor",
               "interrupted", "goal_offset_m", "mpc", "mps", "max_contact_force_N",
               "max_estimated_force_N", "contact_force_source", "force_bound_excess_N",
               "insertion_depth_m", "elbow_z_max_m", "elbow_z_limit_m"}


def _no_constants(name):
    raise AssertionError(f"the report holds {name}, which JSON has not")


@pytest.fixture(scope="module")
def peg_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("peg_in_hole")
    options = RunOptions(report=out / "report.json", plots_dir=out / "plots", progress_bar=False)
    report, log, loop = run_showcase("peg-in-hole", options)
    return report, log, loop, out


def test_report_file_has_the_documented_keys(peg_run):
    report, _, _, out = peg_run
    on_disk = json.loads((out / "report.json").read_text(), parse_constant=_no_constants)
    assert REPORT_KEYS <= set(on_disk)
    assert set(on_disk["mpc"]) >= {"solver", "steps", "solve_ms", "failures"}
    assert set(on_disk["mpc"]["solve_ms"]) == {"median", "p95", "p99", "max"}
    for mp in on_disk["mps"]:
        assert set(mp) >= {"name", "s_range", "pos_rmse_m", "force_rmse_N", "succeeded"}
    assert on_disk["success"] == report["success"]
    assert sorted(p.name for p in (out / "plots").glob("*.png")) == [
        "elbow_z.png", "forces.png", "path_dynamics.png", "positions.png", "solve_time.png"]


def test_peg_is_inserted_to_90_percent_of_the_hole_depth(peg_run):
    report, log, _, _ = peg_run
    assert report["success"], report["task_reason"]
    assert report["insertion_depth_m"] >= SHOWCASES["peg-in-hole"].insertion_target()
    assert log.progress[-1, 0] >= 0.99
    assert all(mp["succeeded"] for mp in report["mps"])


def test_contact_force_stays_within_the_mp_bound(peg_run):
    report, log, loop, _ = peg_run
    assert report["force_bound_excess_N"] <= 0.0
    # The same from the log, axis by axis, against the bound of the MP that ran.
    window = to_window(loop.task)
    nominal = log.nominal()
    bound = window.stacked("F_max", window.index(log.progress[nominal, 0]))[:, :3]
    assert np.all(np.abs(log.wrench[nominal, :3]) <= bound)


def test_tracking_meets_the_acceptance(peg_run):
    # Force RMSE within 10 % of the MP's peak force: the demonstrated one and its DMP's.
    report, _, loop, _ = peg_run
    dmp_peak = max(abs(np.min(loop.dmps.mps[i].wrench.rollout(np.linspace(0, 1, 200))[0][:, 2]))
                   for i, mp in enumerate(loop.task.mps()) if mp.objective.wrench)
    force_mps = [mp for mp in report["mps"] if mp["force_rmse_N"] is not None]
    assert force_mps
    for mp in report["mps"]:
        if mp["pos_rmse_m"] is not None:
            assert mp["pos_rmse_m"] <= 2e-3, mp
    for mp in force_mps:
        assert mp["force_rmse_N"] <= 0.1 * dmp_peak, mp
        assert mp["force_rmse_N"] <= 0.1 * mp["demo_peak_force_N"], mp
        assert mp["reference_peak_force_N"] == pytest.approx(dmp_peak, rel=0.05)


def test_the_run_stops_its_settle_time_after_the_task_ended(peg_run):
    report, log, _, _ = peg_run
    ended = log.t[np.argmax(np.array(log.task_state) != "running")]
    assert log.task_state[-1] == "succeeded"
    # The settle time (0.3 s) counts from the first 0.1 s mark after the end.
    assert 0.3 - 0.011 <= report["sim_time_s"] - ended <= 0.4 + 1e-9
    assert log.t[-1] <= report["sim_time_s"] < log.t[-1] + 0.01


def test_end_time_counts_the_settle_time_on_the_grid():
    assert end_time(1.234, 0.3, 100.0) == pytest.approx(1.6)
    # On a grid time (to rounding), the settle time may take one grid step more.
    assert 1.5 - 1e-9 <= end_time(1.2, 0.3, 100.0) <= 1.6 + 1e-9
    assert end_time(1.234, 0.3, 1.4) == 1.4  # the time limit first
    assert end_time(1.234, 0.0, 100.0) == pytest.approx(1.3)


def test_controller_outputs_stay_finite_and_the_solver_healthy(peg_run):
    report, log, _, _ = peg_run
    assert np.all(np.isfinite(log.q)) and np.all(np.isfinite(log.progress))
    assert report["mpc"]["steps"] > 0
    assert report["mpc"]["failures"] <= 0.05 * report["mpc"]["steps"]


def test_the_speed_guard_is_on_the_command_and_keeps_the_pegs_drop_under_its_bound(peg_run):
    # The peg's slide and insertion bound the TCP speed for the guard alone (20 mm/s): it acts
    # in a few samples (the peg's drop into the hole, 64 mm/s without it in a randomised
    # trial) and the measured speed stays under the end of its ramp.
    from mpic_drake.mpc.speed_guard import RAMP
    from mpic_drake.task.skills import PEG_GUARD_SPEED

    report, log, loop, _ = peg_run
    assert "tcp_speed_guard" in {s.get_name() for s in loop.diagram.GetSystems()}
    guard = report["speed_guard"]
    assert guard["on"] and 0 < guard["active_samples"] < 0.1 * len(log.t)
    assert 0.0 < guard["beta_max"] <= 1.0
    assert guard["speed_max_m_s"] < (1 + RAMP) * PEG_GUARD_SPEED



def test_the_force_is_judged_on_the_plants_truth_which_peaks_over_the_estimate(peg_run):
    report, log, loop, _ = peg_run
    assert report["contact_force_source"] == "plant" and log.has_true_force()
    assert report["max_contact_force_N"] == pytest.approx(float(np.max(log.true_force_peak)))
    assert report["max_estimated_force_N"] == pytest.approx(
        float(np.max(np.linalg.norm(log.wrench[:, :3], axis=1))))
    # The filtered estimate smooths the contacts' peaks: the truth is larger.
    assert report["max_contact_force_N"] > report["max_estimated_force_N"]
    # The excess is per axis on the true per-period peaks, against the running MP's bound.
    window = to_window(loop.task)
    running = np.array([st == "running" for st in log.task_state])
    bound = window.stacked("F_max", log.active_mp[running])[:, :3]
    finite = np.isfinite(bound)
    direct = np.max((np.abs(log.true_wrench[running, :3]) - bound)[finite])
    assert report["force_bound_excess_N"] >= direct - 1e-9


def test_ctrl_c_ends_the_run_cleanly_with_a_report_of_what_was_recorded(peg_run, tmp_path,
                                                                         monkeypatch, capsys):
    from mpic_drake.execution import closed_loop
    from mpic_drake.execution.report import exit_status
    from mpic_drake.execution.run import run_trained
    from mpic_drake.station.config import StationConfig

    _, _, loop, _ = peg_run
    monitor = closed_loop._TaskEndMonitor.__call__

    def ctrl_c_at_a_quarter_second(self, context):
        if context.get_time() >= 0.25:
            raise KeyboardInterrupt
        return monitor(self, context)

    monkeypatch.setattr(closed_loop._TaskEndMonitor, "__call__", ctrl_c_at_a_quarter_second)
    options = RunOptions(report=tmp_path / "report.json", plots_dir=tmp_path / "plots",
                         progress_bar=False, max_sim_time=2.0)
    report, log, _ = run_trained(loop.task, loop.dmps, StationConfig(tool="peg"), options)
    err = capsys.readouterr().err
    assert err.strip().count("\n") == 0 and "interrupted at t = 0.25 s (Ctrl-C)" in err, err
    assert report["interrupted"] and not report["success"] and exit_status(report) == 130
    assert report["sim_time_s"] == pytest.approx(0.25, abs=2e-3)
    assert 24 <= len(log.t) <= 26 and log.has_true_force()
    on_disk = json.loads((tmp_path / "report.json").read_text(), parse_constant=_no_constants)
    assert on_disk["interrupted"] is True and on_disk["task_state"] == "running"
    assert len(list((tmp_path / "plots").glob("*.png"))) == 5
    assert not [p for p in tmp_path.rglob(".*") if p.is_file()]  # no temporary file left
