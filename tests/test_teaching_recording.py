"""Demonstration files (.npz and CSV logs): exact round trips, atomic writes, clear errors on bad
files."""

from __future__ import annotations

import json
import os
import re

import numpy as np
import pytest

from mpic_drake.robot import panda_params
from mpic_drake.robot.kinematics import PandaKinematics
from mpic_drake.teaching import import_checks, recording
from mpic_drake.teaching.csv_log import CSV_COLUMNS, read_csv, save_csv
from mpic_drake.teaching.import_checks import check_recording
from mpic_drake.teaching.recording import (
    Demonstration,
    DemonstrationError,
    load,
    load_npz,
    save_npz,
)


def make_demo(k: int = 50, seed: int = 3) -> Demonstration:
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.004, 0.006, size=k))
    quat = rng.normal(size=(k, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    pose = np.column_stack([rng.normal(size=(k, 3)), quat])
    return Demonstration(
        t=t, q=rng.normal(size=(k, 7)), v=rng.normal(size=(k, 7)), tcp_pose=pose,
        wrench=rng.normal(size=(k, 6)),
        metadata={"robot": "panda", "tool": "peg", "scenario": "peg-in-hole", "seed": seed,
                  "sample_rate_hz": 200.0},
        channels={"contact_force": rng.uniform(size=k), "hand_wrench": rng.normal(size=(k, 6))})


def assert_same(a: Demonstration, b: Demonstration, channels=None):
    for name in ("t", "q", "v", "tcp_pose", "wrench"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert a.metadata == b.metadata
    for name in channels if channels is not None else a.channels:
        np.testing.assert_array_equal(a.channels[name], b.channels[name], err_msg=name)


def test_npz_round_trip_is_exact(tmp_path):
    demo = make_demo()
    path = save_npz(demo, tmp_path / "demo.npz")
    back = load_npz(path)
    assert_same(demo, back)
    assert set(back.channels) == {"contact_force", "hand_wrench"}
    for key in ("format", "robot", "tool", "frames", "units", "sample_rate_hz", "scenario",
                "seed"):
        assert key in back.metadata
    assert back.metadata["units"]["wrench"] == "N, Nm"


def test_csv_round_trip_is_exact(tmp_path):
    demo = make_demo()
    path = save_csv(demo, tmp_path / "demo.csv")
    back = load(path)
    meta = dict(back.metadata)
    meta.pop("source")
    assert meta == demo.metadata
    assert_same(demo, Demonstration(back.t, back.q, back.v, back.tcp_pose, back.wrench,
                                    demo.metadata, back.channels), channels=["contact_force"])


def test_npz_without_extension_is_written_where_asked(tmp_path):
    path = save_npz(make_demo(), tmp_path / "recording")
    assert path.exists() and not (tmp_path / "recording.npz").exists()
    assert load_npz(path).num_samples == 50


def test_failed_write_leaves_no_partial_file(tmp_path, monkeypatch):
    target = tmp_path / "demo.npz"
    save_npz(make_demo(seed=1), target)
    before = target.read_bytes()

    def broken_savez(f, **arrays):
        f.write(b"half")
        raise OSError("disk full")

    monkeypatch.setattr(recording.np, "savez", broken_savez)
    with pytest.raises(OSError, match="disk full"):
        save_npz(make_demo(seed=2), target)
    assert target.read_bytes() == before
    assert os.listdir(tmp_path) == ["demo.npz"]


def write_npz(path, **overrides):
    demo = make_demo()
    arrays = {"t": demo.t, "q": demo.q, "v": demo.v, "tcp_pose": demo.tcp_pose,
              "wrench": demo.wrench, "metadata": np.array(json.dumps(demo.metadata))}
    arrays.update(overrides)
    arrays = {k: v for k, v in arrays.items() if v is not None}
    np.savez(path, **arrays)
    return path


@pytest.mark.parametrize("override, message", [
    ({"q": np.zeros((50, 6))}, r"field 'q' must have shape \(50, 7\), got \(50, 6\)"),
    ({"t": np.zeros((50, 1))}, r"field 't' must have shape \(K,\)"),
    ({"wrench": None}, r"missing field\(s\) wrench"),
    ({"metadata": np.array("{not json")}, r"field 'metadata' is not JSON"),
    ({"metadata": np.array(json.dumps({"format": "other"}))}, r"metadata 'format' is 'other'"),
])
def test_bad_npz_fails_naming_the_field(tmp_path, override, message):
    path = write_npz(tmp_path / "bad.npz", **override)
    with pytest.raises(DemonstrationError, match=message):
        load_npz(path)


def test_nan_non_monotonic_and_non_unit_quaternion_are_rejected(tmp_path):
    demo = make_demo()
    v = demo.v.copy()
    v[7, 3] = np.nan
    # Rows from 1 (sample 7 is row 8), columns by their CSV names, plain numbers.
    with pytest.raises(DemonstrationError, match=re.escape(
            "field 'v' (column v4) has a non-finite value (nan) at row 8")):
        load_npz(write_npz(tmp_path / "nan.npz", v=v))
    t = demo.t.copy()
    t[10] = t[9]
    with pytest.raises(DemonstrationError, match=re.escape(
            f"field 't' must increase strictly; row 11 has {float(t[10])!r} after "
            f"{float(t[9])!r} in row 10")):
        load_npz(write_npz(tmp_path / "time.npz", t=t))
    pose = demo.tcp_pose.copy()
    pose[4, 3:] *= 1.1
    with pytest.raises(DemonstrationError, match=r"unit quaternion; row 5 has norm 1.1"):
        load_npz(write_npz(tmp_path / "quat.npz", tcp_pose=pose))


def test_not_an_npz_fails_clearly(tmp_path):
    path = tmp_path / "junk.npz"
    path.write_text("hello")
    with pytest.raises(DemonstrationError, match="not a readable .npz"):
        load_npz(path)
    with pytest.raises(DemonstrationError, match="unknown demonstration file type '.txt'"):
        load(tmp_path / "x.txt")


def csv_text(columns, rows):
    return "\n".join([",".join(columns)] + [",".join(str(x) for x in r) for r in rows]) + "\n"


def good_rows(k=5):
    rows = []
    for i in range(k):
        rows.append([0.01 * i] + [0.1] * 14 + [0.5, 0.0, 0.3, 1.0, 0.0, 0.0, 0.0]
                    + [0.0, 0.0, -2.0, 0.0, 0.0, 0.0])
    return rows


def test_csv_with_mapped_columns_and_sign_of_a_real_log(tmp_path):
    names = list(CSV_COLUMNS)
    names[22:28] = [f"O_F_ext_hat_K_{i}" for i in range(6)]
    path = tmp_path / "panda_log.csv"
    path.write_text("# robot: panda\n# tool: rj45\n# sample_rate_hz: 100\n"
                    + csv_text(names + ["gripper_width"], [r + [0.08] for r in good_rows()]))
    demo = read_csv(path, columns={c: f"O_F_ext_hat_K_{i}" for i, c in
                                   enumerate(["fx", "fy", "fz", "mx", "my", "mz"])},
                    wrench_sign=-1, metadata={"scenario": "snap-ethernet"})
    np.testing.assert_allclose(demo.wrench[:, 2], 2.0)
    assert demo.metadata["robot"] == "panda" and demo.metadata["sample_rate_hz"] == 100
    assert demo.metadata["scenario"] == "snap-ethernet"
    np.testing.assert_allclose(demo.channels["gripper_width"], 0.08)


def test_bad_csv_fails_naming_the_column(tmp_path):
    cols = list(CSV_COLUMNS)
    path = tmp_path / "bad.csv"
    path.write_text(csv_text([c for c in cols if c != "qz"], [r[:-7] + r[-6:]
                                                                for r in good_rows()]))
    with pytest.raises(DemonstrationError, match=r"missing column\(s\) qz"):
        read_csv(path)
    rows = good_rows()
    rows[2][cols.index("fy")] = "nan"
    path.write_text(csv_text(cols, rows))
    with pytest.raises(DemonstrationError, match=r"column 'fy' row 3: non-finite value 'nan'"):
        read_csv(path)
    rows = good_rows()
    rows[1][cols.index("q4")] = "abc"
    path.write_text(csv_text(cols, rows))
    with pytest.raises(DemonstrationError, match=r"column 'q4' row 2: 'abc' is not a number"):
        read_csv(path)
    rows = good_rows()
    rows[3][cols.index("qw")] = 0.5
    path.write_text(csv_text(cols, rows))
    with pytest.raises(DemonstrationError, match=r"columns qw, qx, qy, qz must form a unit "
                                                 r"quaternion; row 4 has norm 0.5"):
        read_csv(path)
    rows = good_rows()
    rows[3][0] = 0.0
    path.write_text(csv_text(cols, rows))
    # Data rows from 1 (the fourth row is the one that goes back), plain numbers.
    with pytest.raises(DemonstrationError, match=r"column 't' must increase strictly; row 4 has "
                                                 r"0\.0 after 0\.02 in row 3$"):
        read_csv(path)
    path.write_text(csv_text(["time"] + cols[1:], rows))
    with pytest.raises(DemonstrationError, match=r"column 'time' must increase strictly; row 4"):
        read_csv(path, columns={"t": "time"})
    path.write_text(csv_text(cols, good_rows())[:-1] + ",1\n")
    with pytest.raises(DemonstrationError, match=r"line 6 has 29 values"):
        read_csv(path)


# ------------------------------------------------------------------------------------------------
# What a recording means: the import checks and the frame helpers
# ------------------------------------------------------------------------------------------------

Q_START = np.array(panda_params.Q0_ABOVE_BOARD)
Q_END = Q_START + np.array([0.15, 0.1, -0.1, 0.15, 0.05, -0.05, 0.2])


def fk_recording(tool: str = "peg", k: int = 60) -> Demonstration:
    """A recording made of FK: 0.6 s of a min-jerk joint move, then 0.6 s at rest pressing
    down with f_z = -10 N (docs/architecture.md §3)."""
    t = np.linspace(0.0, 1.2, k)
    tau = np.clip(t / 0.6, 0.0, 1.0)
    q = Q_START + np.outer(10 * tau**3 - 15 * tau**4 + 6 * tau**5, Q_END - Q_START)
    wrench = np.zeros((k, 6))
    wrench[t >= 0.6, 2] = -10.0
    return Demonstration(t=t, q=q, v=np.gradient(q, t, axis=0), tcp_pose=fk_poses(q, tool),
                         wrench=wrench, metadata={"robot": "panda", "tool": tool,
                                                  "scenario": "synthetic", "seed": 0})


def fk_poses(q, tool: str | None, X_FL=None) -> np.ndarray:
    """FK(q) poses of the TCP of ``tool`` (None: of ``X_FL`` in the flange)."""
    X = X_FL if tool is None else import_checks.tool_in_flange(tool)
    return import_checks.pose_vectors(PandaKinematics(X).tcp_pose(q))


def replaced(demo: Demonstration, **fields) -> Demonstration:
    arrays = {k: getattr(demo, k) for k in ("t", "q", "v", "tcp_pose", "wrench")}
    arrays.update(fields)
    return Demonstration(metadata=demo.metadata, **arrays)


def test_a_recording_that_matches_fk_passes_the_import_checks(tmp_path):
    demo = load(save_csv(fk_recording(), tmp_path / "good.csv"))
    assert check_recording(demo) == []
    # Without a tool in the metadata the pose names it.
    meta = dict(demo.metadata, tool=None)
    (warning,) = check_recording(Demonstration(demo.t, demo.q, demo.v, demo.tcp_pose,
                                               demo.wrench, meta))
    assert "metadata names no 'tool'" in warning and "tool 'peg'" in warning


def test_quaternion_swapped_file_is_rejected(tmp_path):
    demo = fk_recording()
    swapped = demo.tcp_pose[:, [0, 1, 2, 4, 5, 6, 3]]  # (x, y, z, w) in the qw..qz columns
    path = save_csv(replaced(demo, tcp_pose=swapped), tmp_path / "swapped.csv")
    with pytest.raises(DemonstrationError) as e:
        check_recording(load(path))
    message = str(e.value)
    assert message.startswith(f"{path}: tcp_pose does not match FK(q) of the TCP of tool 'peg'")
    assert re.search(r": 1\d\d\.\d deg at row \d+ at worst", message)  # no position error
    assert "the quaternions match FK when read as (x, y, z, w)" in message
    assert "reorder the columns to (qw, qx, qy, qz)" in message
    # Without q, by its signature: the tool would point up, read in the other order down.
    with pytest.raises(DemonstrationError, match=r"look like \(x, y, z, w\) order: read as "
                                                 r"\(w, x, y, z\) the tool's z axis points up"):
        import_checks.check_quaternion_order(swapped, "log.csv")
    import_checks.check_quaternion_order(demo.tcp_pose, "log.csv")


def test_flange_pose_file_is_rejected_and_tcp_from_flange_repairs_it(tmp_path):
    demo = fk_recording()
    flange = fk_poses(demo.q, None, np.eye(4))
    path = save_npz(replaced(demo, tcp_pose=flange), tmp_path / "flange.npz")
    with pytest.raises(DemonstrationError, match=re.escape(
            f"{path}: tcp_pose does not match FK(q) of the TCP of tool 'peg': 173.7 mm at row ")
            + r"\d+ at worst \(tolerance 5 mm, 2\.9 deg\); the pose matches the flange "
            r"\(panda_link8\) to 0\.0 mm, 0\.0 deg: did you log the flange instead of the TCP\? "
            r"use tcp_from_flange\(poses, 'peg'\)$"):
        check_recording(load_npz(path), source=str(path))
    repaired = import_checks.tcp_from_flange(flange, "peg")
    np.testing.assert_allclose(repaired, demo.tcp_pose, atol=1e-12)
    assert check_recording(replaced(demo, tcp_pose=repaired)) == []


def test_hand_tcp_log_and_wrong_tool_are_named():
    demo = fk_recording()
    hand = fk_poses(demo.q, None, import_checks.FRANKA_HAND_TCP)
    with pytest.raises(DemonstrationError, match=r"45\.0 deg at row \d+ at worst .* matches the "
                                                 r"Franka Hand's TCP .*X_FL=FRANKA_HAND_TCP\)"):
        check_recording(replaced(demo, tcp_pose=hand))
    np.testing.assert_allclose(import_checks.tcp_from_flange(
        hand, "peg", X_FL=import_checks.FRANKA_HAND_TCP), demo.tcp_pose, atol=1e-12)
    with pytest.raises(DemonstrationError, match=r"19\.0 mm at row .* matches the TCP of tool "
                                                 r"'rj45' .*is the recording's tool 'rj45'"):
        check_recording(replaced(demo, tcp_pose=fk_poses(demo.q, "rj45")))
    shifted = demo.tcp_pose + [0.01, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    with pytest.raises(DemonstrationError, match=r"off by a constant \(10\.0, 0\.0, 0\.0\) mm"):
        check_recording(replaced(demo, tcp_pose=shifted))
    with pytest.raises(DemonstrationError, match=r"'tool' = 'gripper' is not a station tool"):
        check_recording(demo, tool="gripper")


def test_joint_positions_in_degrees_are_rejected():
    demo = fk_recording()
    with pytest.raises(DemonstrationError, match=r"q6 = 137\.4 rad at row 1 is outside the "
                                                 r"Panda's range \[-0\.0175, 3\.752\] \(are the "
                                                 r"joint positions in degrees\?"):
        check_recording(replaced(demo, q=np.degrees(demo.q)))


def test_wrench_sign_warning_fires_on_a_flipped_recording(tmp_path):
    demo = fk_recording()
    assert import_checks.check_wrench_sign(demo, "log.csv") == []
    flipped = read_csv(save_csv(demo, tmp_path / "log.csv"), wrench_sign=-1)
    (warning,) = check_recording(flipped)
    assert warning.startswith(f"{tmp_path / 'log.csv'}: warning: f_z is positive (median 10.0 N")
    assert "rows 31 to 60" in warning and "wrench_sign=-1" in warning


def test_object_array_npz_is_a_one_line_error_naming_the_file(tmp_path):
    demo = make_demo()
    path = write_npz(tmp_path / "objects.npz", t=np.array(list(demo.t), dtype=object))
    with pytest.raises(DemonstrationError) as e:
        load_npz(path)
    assert str(e.value).startswith(f"{path}: field 't' is an array of Python objects")
    assert "\n" not in str(e.value)
    path = write_npz(tmp_path / "text.npz", q=np.full((50, 7), "a"))
    with pytest.raises(DemonstrationError, match=r"field 'q' is not numeric \(dtype <U1\)"):
        load_npz(path)


def test_q_from_poses_round_trips_a_pose_only_log():
    demo = fk_recording(k=12)
    q = import_checks.q_from_poses(demo.tcp_pose, "peg", q_seed=Q_START)
    np.testing.assert_allclose(q[0], Q_START, atol=1e-4)
    np.testing.assert_allclose(fk_poses(q, "peg"), demo.tcp_pose, atol=1e-5)
    assert np.abs(np.diff(q, axis=0)).max() < 0.1  # one branch, seeded row by row
    rebuilt = import_checks.demonstration_from_poses(demo.t, demo.tcp_pose, demo.wrench, "peg",
                                                     q_seed=Q_START)
    assert check_recording(rebuilt) == []
    far = demo.tcp_pose.copy()
    far[5, 0] = 2.0  # out of reach
    with pytest.raises(DemonstrationError, match=r"poses: row 6: inverse kinematics does not "
                                                 r"reach the TCP pose at x = 2, "):
        import_checks.q_from_poses(far, "peg", q_seed=Q_START)
