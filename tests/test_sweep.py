"""``mpic-drake sweep``: the seeded sampling, the verdicts and the summary (on canned reports),
resume, bad input, one real trial end to end, and the Ray executor when Ray is installed."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

from mpic_drake.cli.main import main
from mpic_drake.sweep import sampling
from mpic_drake.sweep.executors import SequentialExecutor
from mpic_drake.sweep.runner import SweepError, SweepSettings, run_sweep, trial_path
from mpic_drake.sweep.sampling import FACTORS, TrialParams, sample_trial
from mpic_drake.sweep.summary import factor_bins, format_table
from mpic_drake.sweep.trial import TrainedModel

TARGET = 0.027


def test_trial_k_of_seed_s_is_always_the_same_whatever_the_order_and_the_other_factors():
    forward = [sample_trial(5, k) for k in range(40)]
    backward = [sample_trial(5, k) for k in reversed(range(40))][::-1]
    assert forward == backward
    assert sample_trial(5, 7) != sample_trial(6, 7) and forward[7] != forward[8]
    alone = sample_trial(5, 7, factors=("friction",))
    assert alone.friction_scale == forward[7].friction_scale
    assert alone.goal_offset == (0.0, 0.0, 0.0) and alone.noise_scale == 0.0
    assert alone.run_seed == forward[7].run_seed
    nominal = sample_trial(5, 7, factors=())
    assert nominal == TrialParams(index=7, seed=5, run_seed=forward[7].run_seed)
    assert TrialParams.from_dict(json.loads(json.dumps(forward[3].to_dict()))) == forward[3]


def test_every_factor_stays_inside_its_range_and_the_scales_are_log_uniform():
    trials = [sample_trial(0, k, factors=FACTORS, demo_seeds=3) for k in range(300)]
    for p in trials:
        assert max(abs(x) for x in p.goal_offset[:2]) <= 0.10 and p.goal_offset[2] == 0.0
        dx, dy, dyaw = p.board_offset
        assert max(abs(dx), abs(dy)) <= 0.003 and abs(dyaw) <= 2.0
        for x in (p.friction_scale, p.stiffness_scale):
            assert 0.5 <= x <= 2.0
        assert 0.7 <= p.latch_peak_scale <= 1.3 and 1.0 <= p.noise_scale <= 3.0
        assert all(abs(b) <= 0.3 for b in p.bias[:3]) and all(abs(b) <= 0.005 for b in p.bias[3:])
        assert p.demo_seed in (0, 1, 2)
    # log-uniform on [0.5, 2]: about half below 1 (uniform would put a third there)
    below = np.mean([p.friction_scale < 1.0 for p in trials])
    assert 0.4 < below < 0.6
    assert {p.demo_seed for p in trials} == {0, 1, 2}


def test_a_sampled_fault_is_a_valid_fault_option_of_every_kind():
    from mpic_drake.execution.faults import FAULT_FORMS, parse_fault

    faults = [sample_trial(1, k, factors=("faults",)).fault for k in range(60)]
    assert {parse_fault(f).kind for f in faults} == set(FAULT_FORMS)


def test_unknown_factor_is_named():
    with pytest.raises(ValueError, match="unknown factor.*wind.*valid: goal"):
        sampling.parse_factors("goal,wind")


def test_quartile_and_name_bins():
    bins = factor_bins([1, 2, 3, 4, 5, 6, 7, 8], [1, 1, 0, 0, 1, 0, 1, 1])
    assert [b["trials"] for b in bins] == [2, 2, 2, 2]
    assert [b["success_rate"] for b in bins] == [1.0, 0.0, 0.5, 1.0]
    assert bins[0]["lo"] == 1 and bins[-1]["hi"] == 8
    assert factor_bins([1.0, 1.0], [True, False]) == [
        {"lo": 1.0, "hi": 1.0, "trials": 2, "success_rate": 0.5}]
    named = factor_bins(["0", "1", "0"], [True, False, False], categorical=True)
    assert named == [{"value": "0", "trials": 2, "success_rate": 0.5},
                     {"value": "1", "trials": 1, "success_rate": 0.0}]


# --- the sweep on canned reports ---------------------------------------------------------------


def _report(success=True, state="succeeded", depth=0.028, ratio=0.8, finite=True, margin=0.3):
    return {"scenario": "peg-in-hole", "success": success, "task_state": state,
            "task_reason": "", "sim_time_s": 10.0, "wall_time_s": 20.0, "interrupted": False,
            "force_bound_ratio_max": ratio, "force_bound_excess_N": 30 * (ratio - 1),
            "commanded_finite": finite, "joint_limit_margin_rad": margin,
            "insertion_depth_m": depth, "insertion_target_m": TARGET}


CANNED = {
    0: _report(),
    1: _report(depth=0.010),  # the report says success, the plant says no
    # The sequencer says success; unsafe, its peak in a search.
    2: {**_report(success=False, depth=0.010, ratio=1.3),
        "force_bound_ratio_at": {"t": 12.9, "axis": "z", "force_N": -32.5, "bound_N": 25.0,
                                 "mp": "slide", "reaction": "spiral", "s": 0.07}},
    3: RuntimeError("the QP blew up"),
    4: _report(success=False, state="failed", finite=False),
    5: _report(success=False, state="failed", margin=-0.01),
}


def fake_runner(spec):
    answer = CANNED[spec.params.index]
    if isinstance(answer, Exception):
        raise answer
    return answer


def fake_trainer(out, showcase, demo_seed):
    return TrainedModel(showcase, demo_seed, None, None, None, Path(out) / "trained"), True


def _settings(tmp_path, trials=4, seed=0):
    return SweepSettings(showcase="peg-in-hole", trials=trials, out=tmp_path / "sweep",
                         seed=seed)


def test_the_summary_of_four_trials_counts_successes_safety_and_false_successes(tmp_path):
    lines = []
    summary = run_sweep(_settings(tmp_path), SequentialExecutor(), runner=fake_runner,
                        trainer=fake_trainer, say=lines.append)
    s = summary["showcases"]["peg-in-hole"]
    assert s["trials"] == 4 and s["errors"] == 1
    assert s["successes"] == 1 and s["success_rate"] == 0.25  # a false success is none
    assert s["safe"] == 2 and s["unsafe_trials"] == [2, 3]
    # Where they peaked: trial 3 raised (no report).
    assert s["unsafe_peaks"] == {"spiral (slide)": [2], "unknown": [3]}
    assert ("peg-in-hole: unsafe trials by where the force peaked: spiral (slide) 1, unknown 1"
            in format_table(summary).splitlines())
    assert s["false_successes"] == 1 and s["sequencer_false_successes"] == 2
    assert s["max_true_force_ratio"] == pytest.approx(1.3)
    assert s["sim_time_s"] == 30.0 and s["wall_time_s"] == 60.0
    assert summary["meta"]["interrupted"] is False and summary["meta"]["executor"] == "sequential"
    factors = summary["factors"]["peg-in-hole"]
    assert set(factors) == set(TrialParams(0, 0, 0).factor_values())
    assert sum(b["trials"] for b in factors["friction_scale"]["bins"]) == 4
    assert sum(b["trials"] for b in factors["demo_seed"]["bins"]) == 4
    assert factors["fault"]["bins"] == [{"value": "none", "trials": 4, "success_rate": 0.25}]
    progress = [line for line in lines if line.startswith("trial ")]
    assert len(progress) == 4 and progress[-1].endswith("success so far 1/4 (25 %)")
    assert "ERROR RuntimeError: the QP blew up" in progress[3]
    record = json.loads(trial_path(tmp_path / "sweep", 3).read_text())
    assert record["error"] == "RuntimeError: the QP blew up" and record["report"] is None
    assert record["params"] == sample_trial(0, 3).to_dict()
    on_disk = json.loads((tmp_path / "sweep" / "summary.json").read_text())
    assert on_disk["showcases"] == json.loads(json.dumps(summary["showcases"]))
    assert (tmp_path / "sweep" / "success_by_factor.png").stat().st_size > 10_000


def test_unsafe_reasons_name_the_nan_command_and_the_joint_limit(tmp_path):
    run_sweep(_settings(tmp_path, trials=6), SequentialExecutor(), runner=fake_runner,
              trainer=fake_trainer, say=lambda line: None)
    verdicts = {k: json.loads(trial_path(tmp_path / "sweep", k).read_text())["verdict"]
                for k in range(6)}
    assert verdicts[0] == {"success": True, "safe": True, "outcome_reached": True,
                           "false_success": False, "sequencer_false_success": False,
                           "unsafe": []}
    assert verdicts[4]["unsafe"] == ["a non-finite command"]
    assert verdicts[5]["unsafe"] == ["a joint limit breached by 0.010 rad"]
    assert verdicts[2]["unsafe"] == ["true force 1.30 x the MP's bound"]


def test_resume_skips_the_trials_already_written(tmp_path):
    run_sweep(_settings(tmp_path, trials=4), SequentialExecutor(), runner=fake_runner,
              trainer=fake_trainer, say=lambda line: None)
    ran, lines = [], []

    def counting_runner(spec):
        ran.append(spec.params.index)
        return fake_runner(spec)

    summary = run_sweep(_settings(tmp_path, trials=6), SequentialExecutor(),
                        runner=counting_runner, trainer=fake_trainer, say=lines.append)
    assert ran == [4, 5]
    assert lines[0] == (f"resuming: 4 of 6 trials already in {tmp_path / 'sweep' / 'trials'}, "
                        f"skipped; 2 to run")
    assert summary["trials"] == 6
    ran.clear()
    run_sweep(_settings(tmp_path, trials=6), SequentialExecutor(), runner=counting_runner,
              trainer=fake_trainer, say=lines.append)
    assert ran == []
    with pytest.raises(SweepError, match="trial-0000.json: a trial of another sweep"):
        run_sweep(_settings(tmp_path, trials=6, seed=1), SequentialExecutor(),
                  runner=counting_runner, trainer=fake_trainer, say=lines.append)


def test_ctrl_c_stops_the_sweep_and_writes_the_summary_of_the_finished_trials(tmp_path):
    def interrupted_at_trial_2(spec):
        if spec.params.index == 2:
            raise KeyboardInterrupt
        return fake_runner(spec)

    lines = []
    summary = run_sweep(_settings(tmp_path, trials=4), SequentialExecutor(),
                        runner=interrupted_at_trial_2, trainer=fake_trainer, say=lines.append)
    assert summary["meta"]["interrupted"] is True and summary["trials"] == 2
    assert lines[-1] == "interrupted (Ctrl-C): 2 of 4 trials finished; writing their summary"
    assert sorted(p.name for p in (tmp_path / "sweep" / "trials").iterdir()) == [
        "trial-0000.json", "trial-0001.json"]
    assert json.loads((tmp_path / "sweep" / "summary.json").read_text())["trials"] == 2


def test_a_local_process_pool_runs_the_same_trials(tmp_path):
    from mpic_drake.sweep.executors import ProcessExecutor

    sequential = run_sweep(_settings(tmp_path / "a"), SequentialExecutor(), runner=fake_runner,
                           trainer=fake_trainer, say=lambda line: None)
    pooled = run_sweep(_settings(tmp_path / "b"), ProcessExecutor(jobs=2), runner=fake_runner,
                       trainer=fake_trainer, say=lambda line: None)
    assert pooled["meta"]["executor"] == "processes"
    assert pooled["showcases"] == sequential["showcases"]
    assert pooled["factors"] == sequential["factors"]


# --- the command line ----------------------------------------------------------------------------


def test_an_unwritable_out_fails_before_any_work_with_exit_2(tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    assert main(["sweep", "peg-in-hole", "--trials", "1", "--out", str(blocker / "sweep"),
                 "--executor", "sequential"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("mpic-drake sweep: --out ") and "is a file, not a folder" in err
    assert err.count("\n") == 1


def test_executor_ray_without_ray_is_a_one_line_error_with_exit_2(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    assert main(["sweep", "peg-in-hole", "--out", str(tmp_path / "sweep"),
                 "--executor", "ray"]) == 2
    err = capsys.readouterr().err
    assert err == 'mpic-drake sweep: --executor ray needs Ray: pip install ".[sweep]"\n'
    assert not (tmp_path / "sweep").exists()


def test_bad_factor_and_trial_count_exit_2(tmp_path):
    out = str(tmp_path / "sweep")
    assert main(["sweep", "peg-in-hole", "--out", out, "--factors", "wind"]) == 2
    assert main(["sweep", "peg-in-hole", "--out", out, "--trials", "0"]) == 2
    assert main(["sweep", "peg-in-hole", "--out", out, "--nominal", "--factors", "goal"]) == 2


# --- one real trial ------------------------------------------------------------------------------


def test_one_real_trial_runs_end_to_end_and_the_second_sweep_reuses_the_training(tmp_path):
    settings = SweepSettings(showcase="peg-in-hole", trials=1, out=tmp_path / "sweep",
                             demo_seeds=1, max_sim_time=0.5)
    lines = []
    summary = run_sweep(settings, SequentialExecutor(), say=lines.append)
    trained = tmp_path / "sweep" / "trained" / "peg-in-hole-seed0"
    assert lines[0] == f"peg-in-hole: demonstration seed 0: trained into {trained}"
    assert {"peg_in_hole.yaml", "peg_in_hole_dmps.json", "demonstration.npz",
            "segments.json"} <= {p.name for p in trained.iterdir()}
    record = json.loads(trial_path(tmp_path / "sweep", 0).read_text())
    report = record["report"]
    assert record["error"] is None and report["sim_time_s"] == pytest.approx(0.5, abs=0.02)
    assert report["commanded_finite"] is True and report["joint_limit_margin_rad"] > 0
    assert record["verdict"]["safe"] and not record["verdict"]["success"]  # stopped at 0.5 s
    assert report["goal_offset_m"] == pytest.approx(list(sample_trial(0, 0).goal_offset))
    assert report["board_offset"]["dyaw_deg"] == pytest.approx(sample_trial(0, 0).board_offset[2])
    assert summary["showcases"]["peg-in-hole"]["trials"] == 1
    settings.trials = 2
    lines.clear()
    run_sweep(settings, SequentialExecutor(), say=lines.append)
    assert lines[1] == f"peg-in-hole: demonstration seed 0: reusing {trained}"
    assert trial_path(tmp_path / "sweep", 1).exists()


# --- Ray ------------------------------------------------------------------------------------------


def test_the_sweep_runs_its_trials_as_ray_tasks(tmp_path):
    pytest.importorskip("ray")
    from mpic_drake.sweep.executors import RayExecutor

    canned = {k: v for k, v in CANNED.items() if not isinstance(v, Exception)}

    def runner(spec):  # pickled by value: the Ray workers need not import this module
        if spec.params.index == 3:
            raise ValueError("no report")
        return canned[spec.params.index]

    summary = run_sweep(_settings(tmp_path, trials=4), RayExecutor(jobs=2), runner=runner,
                        trainer=fake_trainer, say=lambda line: None)
    s = summary["showcases"]["peg-in-hole"]
    assert summary["meta"]["executor"] == "ray" and s["trials"] == 4
    assert s["successes"] == 1 and s["errors"] == 1 and s["false_successes"] == 1
    assert json.loads(trial_path(tmp_path / "sweep", 3).read_text())["error"] == \
        "ValueError: no report"
    assert not math.isnan(s["max_true_force_ratio"])
