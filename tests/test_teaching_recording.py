"""Demonstration files (.npz and CSV logs): exact round trips, atomic writes, clear errors on bad
files."""

from __future__ import annotations

import json
import os
import re

import numpy as np
import pytest

from mpic_drake.teaching import recording
from mpic_drake.teaching.csv_log import CSV_COLUMNS, read_csv, save_csv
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
