"""``mpic-drake teach`` / ``mpic-drake train``: files written, segments chosen, errors exit 2."""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

from mpic_drake.cli.main import main
from mpic_drake.robot.kinematics import PandaKinematics
from mpic_drake.teaching import session
from mpic_drake.teaching.csv_log import save_csv
from mpic_drake.teaching.import_checks import pose_vectors, tool_in_flange
from mpic_drake.teaching.recording import Demonstration, load, load_npz, save_npz

TASKS = Path(str(resources.files("mpic_drake.task.tasks")))
SNAP_TASK = TASKS / "snap_ethernet.yaml"


def fk_poses(q, tool: str) -> np.ndarray:
    """(K, 7) TCP poses FK(q) of ``tool``."""
    return pose_vectors(PandaKinematics(tool_in_flange(tool)).tcp_pose(q))


def synthetic_demo(with_segments: bool = True) -> Demonstration:
    """A 4 s demonstration: a min-jerk joint move, then pressing with a ramped force from 2 s;
    its TCP pose is FK(q) of the RJ45 plug's TCP (train checks it)."""
    t = np.arange(0.0, 4.0, 0.005)
    tau = np.clip(t / 2.0, 0.0, 1.0)
    blend = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    wrench = np.zeros((len(t), 6))
    wrench[:, 2] = -np.clip(t - 2.0, 0.0, None) * 8.0
    q = np.outer(blend, np.linspace(0.1, 0.4, 7)) + np.array([0, 0.3, 0, -2.0, 0, 2.3, 0.8])
    meta = {"robot": "panda", "tool": "rj45", "scenario": "synthetic", "seed": 0}
    if with_segments:
        meta["segments"] = [{"name": "approach", "t_start": 0.0, "t_end": 2.0},
                            {"name": "insert", "t_start": 2.0, "t_end": float(t[-1])}]
    return Demonstration(t=t, q=q, v=np.gradient(q, t, axis=0),
                         tcp_pose=fk_poses(q, "rj45"), wrench=wrench, metadata=meta)


def test_teach_writes_npz_or_csv_and_a_plot(tmp_path, monkeypatch, capsys):
    calls = []

    def fake_teach(name, seed, meshcat, rate_hz, realtime_rate):
        calls.append((name, seed, rate_hz))
        return synthetic_demo()

    monkeypatch.setattr(session, "teach", fake_teach)
    out = tmp_path / "demo.npz"
    assert main(["teach", "snap-ethernet", "--out", str(out), "--seed", "7",
                           "--plot", str(tmp_path / "demo.png")]) == 0
    assert calls == [("snap-ethernet", 7, 200.0)]
    np.testing.assert_array_equal(load_npz(out).wrench, synthetic_demo().wrench)
    assert (tmp_path / "demo.png").stat().st_size > 10_000
    assert "segment insert: [2.000, 3.995] s" in capsys.readouterr().out
    assert main(["teach", "peg-in-hole", "--out", str(tmp_path / "demo.csv")]) == 0
    assert load(tmp_path / "demo.csv").num_samples == 800


def test_teach_rejects_bad_arguments(tmp_path, capsys):
    assert main(["teach", "peg-in-hole", "--out", str(tmp_path / "demo.txt")]) == 2
    assert "must end in .npz or .csv" in capsys.readouterr().err
    assert main(["teach", "peg-in-hole", "--out", str(tmp_path / "d.npz"), "--rate", "50"]) == 2
    assert main(["teach", "screw-in-bulb", "--out", str(tmp_path / "demo.npz")]) == 2
    assert "invalid choice: 'screw-in-bulb'" in capsys.readouterr().err


def test_train_fits_every_mp_and_writes_a_runnable_task(tmp_path, capsys):
    demo_path = save_npz(synthetic_demo(), tmp_path / "demo.npz")
    out = tmp_path / "trained"
    assert main(["train", str(demo_path), "--task", str(SNAP_TASK), "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "segments recorded with the demonstration" in text
    assert "segment 1 'insert' [2.000, 3.995] s; pose, wrench" in text
    from mpic_drake.dmp import TaskDmps
    from mpic_drake.task.load import load_task

    task = load_task(out / "snap_ethernet.yaml")
    assert task.dmp_file == "snap_ethernet_dmps.json"
    assert task.demonstration == "demonstration.npz"
    dmps = TaskDmps.load(out / task.dmp_file)
    assert dmps.num_mps == task.num_mps() == 3
    np.testing.assert_allclose(dmps.boundaries, [0.0, 0.2, 0.5, 1.0])
    # The insert MP reproduces its segment: pose from 2 s on, the force ramp to -16 N.
    insert = dmps.mps[2]
    s = np.linspace(0.0, 1.0, 5)
    p, _, _, _ = insert.pose.rollout(s)
    np.testing.assert_allclose(p[0], synthetic_demo().position[400], atol=1e-6)
    w, _ = insert.wrench.rollout(s)
    assert w[-1, 2] == pytest.approx(-16.0, abs=0.2)
    assert dmps.mps[1].wrench is None and dmps.mps[1].pose is not None
    record = json.loads((out / "segments.json").read_text())
    assert [s["name"] for s in record["segments"]] == ["approach", "insert"]
    assert load_npz(out / "demonstration.npz").num_samples == 800


def test_train_with_manual_spans_fractions_and_auto(tmp_path, capsys):
    demo_path = save_csv(synthetic_demo(with_segments=False), tmp_path / "demo.csv")
    args = ["train", str(demo_path), "--task", str(SNAP_TASK), "--out", str(tmp_path / "o")]
    assert main(args + ["--spans", "0:1.5,1.5:3.9"]) == 0
    assert "segment 1 'mp1' [1.500, 3.900] s" in capsys.readouterr().out
    assert main(args + ["--fractions", "0,0.5,1"]) == 0
    assert "manual spans (fractions)" in capsys.readouterr().out
    # Automatic: the contact onset (force above 1.5 N from ~2.19 s) splits approach / insert.
    assert main(args + ["--auto"]) == 0
    out = capsys.readouterr().out
    onset = float(out.split("segment 1 'mp1' [")[1].split(",")[0])
    assert 2.0 <= onset <= 2.2
    # Without recorded segments and without options there is nothing to go by.
    assert main(args) == 2
    assert "give --spans, --fractions or --auto" in capsys.readouterr().err


def test_train_fails_clearly_on_bad_input(tmp_path, capsys):
    demo_path = save_npz(synthetic_demo(), tmp_path / "demo.npz")
    out = str(tmp_path / "o")
    assert main(["train", str(tmp_path / "none.npz"), "--task", str(SNAP_TASK),
                           "--out", out]) == 2
    assert "no such file" in capsys.readouterr().err
    bad = tmp_path / "bad.csv"
    bad.write_text("t,q1\n0,1\n")
    assert main(["train", str(bad), "--task", str(SNAP_TASK), "--out", out]) == 2
    assert "missing column(s) q2" in capsys.readouterr().err
    bad_task = tmp_path / "task.yaml"
    bad_task.write_text("name: x\nskills: 3\n")
    assert main(["train", str(demo_path), "--task", str(bad_task), "--out", out]) == 2
    assert "task.yaml" in capsys.readouterr().err
    assert main(["train", str(demo_path), "--task", str(SNAP_TASK), "--out", out,
                           "--spans", "0:1"]) == 2
    assert "gives 1 segment(s) but the task uses 2" in capsys.readouterr().err
    assert main(["train", str(demo_path), "--task", str(SNAP_TASK), "--out", out,
                           "--spans", "0:x"]) == 2
    assert "--spans '0:x'" in capsys.readouterr().err


def test_train_rejects_a_flange_pose_log_and_warns_on_a_flipped_wrench(tmp_path, capsys):
    demo = synthetic_demo(with_segments=False)
    out = str(tmp_path / "o")
    flange = Demonstration(demo.t, demo.q, demo.v, fk_poses_of_flange(demo.q), demo.wrench,
                           demo.metadata)
    path = save_csv(flange, tmp_path / "flange.csv")
    assert main(["train", str(path), "--task", str(SNAP_TASK), "--out", out, "--auto"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"mpic-drake train: {path}: tcp_pose does not match FK(q) of the TCP "
                          "of tool 'rj45': 154.7 mm at row ")
    assert "did you log the flange instead of the TCP? use tcp_from_flange(poses, 'rj45')" in err
    assert not (tmp_path / "o").exists()
    # The wrench acting on the robot: trained, with a warning naming the option that fixes it.
    path = save_csv(demo, tmp_path / "demo.csv")
    assert main(["train", str(path), "--task", str(SNAP_TASK), "--out", out, "--auto",
                 "--wrench-sign", "-1"]) == 0
    err = capsys.readouterr().err
    assert err.startswith(f"mpic-drake train: {path}: warning: f_z is positive")
    assert "--wrench-sign -1" in err
    assert main(["train", str(path), "--task", str(SNAP_TASK), "--out", out, "--auto"]) == 0
    assert "warning" not in capsys.readouterr().err


def fk_poses_of_flange(q) -> np.ndarray:
    return pose_vectors(PandaKinematics().tcp_pose(q))
