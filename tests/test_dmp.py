"""Tests of the DMP library (paper §II-C, eqs. (4)-(6); docs/architecture.md §4.1)."""

import json
from pathlib import Path

import numpy as np
import pytest

from mpic_drake.dmp import Dmp, MpDmps, PoseDmp, QuaternionDmp, TaskDmps
from mpic_drake.so3 import quat_multiply, rotvec_to_quat


def min_jerk(s):
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def irregular_phase(n=600, seed=0):
    rng = np.random.default_rng(seed)
    return np.sort(np.concatenate([[0.0, 1.0], rng.uniform(0.0, 1.0, n - 2)]))


def demo_3d(s):
    """Minimum-jerk point-to-point motion plus a sinusoid (m)."""
    y0 = np.array([0.30, -0.20, 0.50])
    g = np.array([0.60, 0.10, 0.30])
    wave = np.array([0.05, 0.03, -0.04]) * np.sin(2 * np.pi * s)[:, None]
    return y0 + (g - y0) * min_jerk(s)[:, None] + wave


def force_demo(s):
    """F_z of an insertion: 0 N -> -20 N peak -> a drop (snap) -> back to 0 N; other axes 0."""
    f = np.zeros((len(s), 6))
    f[:, 2] = np.sin(np.pi * s) ** 2 * (1.0 + 0.3 * np.sin(6 * np.pi * s))
    f[:, 2] *= -20.0 / np.max(np.abs(f[:, 2]))
    return f


def angle_between(a, b):
    return 2.0 * np.arccos(np.clip(np.abs(np.sum(a * b, axis=-1)), 0.0, 1.0))


def same_dmp_on_grid(dmp, n_grid):
    return Dmp(weights=dmp.weights, y0=dmp.y0, goal=dmp.goal, dy0=dmp.dy0,
               amplitude=dmp.amplitude, goal_scaled=dmp.goal_scaled, alpha=dmp.alpha,
               n_grid=n_grid)


def test_reproduces_min_jerk_plus_sinusoid_with_30_kernels():
    s = irregular_phase()
    y = demo_3d(s)
    dmp = Dmp.fit(s, y, n_basis=30)
    yr, dy = dmp.rollout(s)
    rng = np.ptp(y, axis=0)
    rmse = np.sqrt(np.mean((yr - y) ** 2, axis=0))
    assert yr.shape == dy.shape == (len(s), 3)
    assert np.all(rmse <= 0.01 * rng), rmse / rng
    assert np.all(np.abs(yr[0] - y[0]) <= 1e-6 * rng)
    assert np.all(np.abs(yr[-1] - y[-1]) <= 1e-6 * rng)
    assert np.all(dmp.goal_scaled)


def test_slope_is_the_derivative_of_the_value():
    s = irregular_phase()
    dmp = Dmp.fit(s, demo_3d(s), n_basis=30)
    grid, y, dy = dmp.table()
    fd = np.gradient(y, grid, axis=0)
    assert np.max(np.abs(fd - dy)[2:-2]) <= 1e-3 * np.max(np.abs(dy))
    # rollout at arbitrary points interpolates the table
    pts = np.array([0.0, 0.123, 0.5, 0.999, 1.0])
    yr, dyr = dmp.rollout(pts)
    for k in range(3):
        assert np.allclose(yr[:, k], np.interp(pts, grid, y[:, k]))
        assert np.allclose(dyr[:, k], np.interp(pts, grid, dy[:, k]))


def test_zero_start_and_end_force_uses_the_amplitude_rule():
    s = irregular_phase(800, seed=1)
    f = force_demo(s)
    dmp = Dmp.fit(s, f, n_basis=30)
    fr, dfr = dmp.rollout(np.linspace(0.0, 1.0, 2001))
    assert np.all(np.isfinite(fr)) and np.all(np.isfinite(dfr))
    assert not dmp.goal_scaled[2]  # y_g - y_0 = 0: scaled by the demonstration's amplitude
    assert dmp.amplitude[2] == pytest.approx(20.0, rel=1e-3)
    assert abs(np.max(np.abs(fr[:, 2])) - 20.0) <= 0.05 * 20.0
    assert np.max(np.abs(fr[:, [0, 1, 3, 4, 5]])) == 0.0  # constant axes stay exactly 0
    assert abs(fr[0, 2]) <= 1e-6 * 20 and abs(fr[-1, 2]) <= 1e-6 * 20
    # a noisy recording of the same force is still reproduced
    noisy = f + 0.2 * np.random.default_rng(2).standard_normal(f.shape)
    fn = Dmp.fit(s, noisy, n_basis=30).rollout(s)[0]
    assert np.sqrt(np.mean((fn[:, 2] - f[:, 2]) ** 2)) <= 0.02 * 20.0


def test_amplitude_rule_survives_a_new_goal():
    s = irregular_phase(800, seed=1)
    dmp = Dmp.fit(s, force_demo(s), n_basis=30)
    goal = np.array([0.0, 0.0, -5.0, 0.0, 0.0, 0.0])
    moved = dmp.with_goal(goal)
    fr = moved.rollout(s)[0]
    assert moved is not dmp and np.all(np.isfinite(fr))
    assert np.allclose(fr[-1], goal, atol=1e-6 * 20)
    assert np.allclose(fr[0], 0.0)


def test_spatial_scaling_keeps_the_shape_and_reaches_the_goal():
    s = irregular_phase()
    y = demo_3d(s)
    dmp = Dmp.fit(s, y, n_basis=30)
    y0, g = dmp.y0, dmp.goal
    g_new = y0 + np.array([1.5, -0.7, 2.0]) * (g - y0)
    moved = dmp.with_goal(g_new)
    assert moved is not dmp
    assert np.array_equal(dmp.goal, g)  # the original is untouched
    s_eval = np.linspace(0.0, 1.0, 501)
    a = (dmp.rollout(s_eval)[0] - y0) / (g - y0)
    b = (moved.rollout(s_eval)[0] - y0) / (g_new - y0)
    for k in range(3):
        assert np.corrcoef(a[:, k], b[:, k])[0, 1] >= 0.99
    rng = np.ptp(y, axis=0)
    end = moved.rollout(np.ones(1))[0][0]
    assert np.all(np.abs(end - g_new) <= 1e-6 * rng)


def test_translation_moves_the_rollout_rigidly():
    s = irregular_phase()
    dmp = Dmp.fit(s, demo_3d(s), n_basis=30)
    d = np.array([0.1, -0.05, 0.02])
    moved = dmp.with_start_and_goal(dmp.y0 + d, dmp.goal + d)
    assert np.allclose(moved.rollout(s)[0], dmp.rollout(s)[0] + d, atol=1e-12)
    assert np.allclose(moved.rollout(s)[1], dmp.rollout(s)[1], atol=1e-9)


def test_halving_the_integration_step_barely_changes_the_rollout():
    s = irregular_phase()
    y = demo_3d(s)
    dmp = Dmp.fit(s, y, n_basis=30)
    fine = same_dmp_on_grid(dmp, 2 * dmp.n_grid - 1)
    assert np.max(np.abs(fine.rollout(s)[0] - dmp.rollout(s)[0]) / np.ptp(y, axis=0)) <= 1e-4
    f = force_demo(s)
    fdmp = Dmp.fit(s, f, n_basis=30)
    ffine = same_dmp_on_grid(fdmp, 2 * fdmp.n_grid - 1)
    assert np.max(np.abs(ffine.rollout(s)[0] - fdmp.rollout(s)[0])) <= 1e-4 * 20.0


def test_one_dimensional_input_is_accepted():
    s = np.linspace(0.0, 1.0, 200)
    dmp = Dmp.fit(s, np.sin(np.pi * s / 2), n_basis=20)
    y, dy = dmp.rollout(np.array([0.0, 1.0]))
    assert y.shape == (2, 1) and dy.shape == (2, 1)
    assert y[1, 0] == pytest.approx(1.0, abs=1e-9)


def test_repeated_time_stamps_are_averaged():
    s = np.repeat(np.linspace(0.0, 1.0, 100), 2)
    y = demo_3d(s) + np.where(np.arange(len(s)) % 2 == 0, 1e-3, -1e-3)[:, None]
    dmp = Dmp.fit(s, y, n_basis=20)
    assert np.allclose(dmp.rollout(np.zeros(1))[0][0], demo_3d(np.zeros(1))[0], atol=1e-12)


def hemisphere_crossing_demo(s):
    """Rotation about z from 150 deg to 210 deg (w crosses 0) with a wobble about x, written in
    the canonical form w >= 0, so the raw data flips sign at 180 deg."""
    theta = np.deg2rad(150.0 + 60.0 * min_jerk(s))
    qz = np.stack([np.cos(theta / 2), 0 * s, 0 * s, np.sin(theta / 2)], axis=1)
    qx = rotvec_to_quat(np.stack([0.3 * np.sin(np.pi * s), 0 * s, 0 * s], axis=1))
    q = quat_multiply(qz, qx)
    q[q[:, 0] < 0] *= -1.0
    return q


def test_quaternion_dmp_crosses_the_hemisphere_boundary_without_flips():
    s = irregular_phase(500, seed=3)
    q = hemisphere_crossing_demo(s)
    assert np.min(np.sum(q[1:] * q[:-1], axis=1)) < 0  # the demonstration does flip
    dmp = QuaternionDmp.fit(s, q, n_basis=30)
    s_eval = np.linspace(0.0, 1.0, 2001)
    qr, omega = dmp.rollout(s_eval)
    assert qr.shape == (2001, 4) and omega.shape == (2001, 3)
    assert np.max(np.abs(np.linalg.norm(qr, axis=1) - 1.0)) <= 1e-9
    assert np.min(np.sum(qr[1:] * qr[:-1], axis=1)) > 0.99  # no sign flip anywhere
    assert angle_between(qr[-1], q[-1]) <= 1e-3
    assert angle_between(qr[0], q[0]) <= 1e-3
    assert np.max(angle_between(dmp.rollout(s)[0], q)) <= 0.02  # of a ~1.1 rad motion
    # omega is the angular rate of the path: dq/ds = 0.5 [0, omega] * q
    dq = np.gradient(qr, s_eval, axis=0)
    pred = 0.5 * quat_multiply(np.concatenate([np.zeros((len(omega), 1)), omega], 1), qr)
    assert np.max(np.abs(dq - pred)[2:-2]) <= 1e-3 * np.max(np.abs(pred))


def test_quaternion_dmp_reaches_a_new_goal():
    s = irregular_phase(500, seed=3)
    q = hemisphere_crossing_demo(s)
    dmp = QuaternionDmp.fit(s, q, n_basis=30)
    new_goal = quat_multiply(rotvec_to_quat(np.array([0.2, -0.1, 0.3])), q[-1])
    moved = dmp.with_goal(-new_goal)  # either sign names the same goal
    qr = moved.rollout(np.linspace(0.0, 1.0, 1001))[0]
    assert angle_between(qr[-1], new_goal) <= 1e-3
    assert angle_between(qr[0], q[0]) <= 1e-9
    assert np.min(np.sum(qr[1:] * qr[:-1], axis=1)) > 0.99
    assert np.max(np.abs(np.linalg.norm(qr, axis=1) - 1.0)) <= 1e-9


def test_pose_and_segment_fitting():
    t = np.linspace(2.0, 5.0, 300)  # a segment in the middle of a recording
    s = (t - t[0]) / (t[-1] - t[0])
    p = demo_3d(s)
    q = hemisphere_crossing_demo(s)
    joints = 0.2 * np.sin(np.outer(s, np.arange(1, 8)))
    mp = MpDmps.fit_segment(t, p=p, quat=q, wrench=force_demo(s), q=joints, n_basis=25,
                            name="slide")
    assert mp.joint.dim == 7 and mp.wrench.dim == 6 and isinstance(mp.pose, PoseDmp)
    pr, dpr, qr, wr = mp.pose.rollout(s)
    assert np.allclose(pr[[0, -1]], p[[0, -1]], atol=1e-9)
    assert np.sqrt(np.mean((pr - p) ** 2)) <= 0.01 * np.max(np.ptp(p, axis=0))
    with pytest.raises(ValueError, match="both p and quat"):
        MpDmps.fit_segment(t, p=p)
    with pytest.raises(ValueError, match="q must have shape"):
        MpDmps.fit_segment(t, q=joints[:, :6])


@pytest.mark.parametrize("make, match", [
    (lambda s, y: (s, np.where(np.arange(len(s))[:, None] == 7, np.nan, y)), "NaN"),
    (lambda s, y: (s[::-1], y), "monotonic"),
    (lambda s, y: (s[:10], y[:10]), "fewer distinct samples"),
    (lambda s, y: (s, y[:-1]), "shape"),
    (lambda s, y: (s, y[:, :, None]), "shape"),
    (lambda s, y: (s[:, None], y), "1-D"),
    (lambda s, y: (s * 2.0, y), r"\[0, 1\]"),
])
def test_bad_demonstrations_raise_value_errors_naming_the_problem(make, match):
    s = np.linspace(0.0, 1.0, 100)
    y = demo_3d(s)
    bad_s, bad_y = make(s, y)
    with pytest.raises(ValueError, match=match):
        Dmp.fit(bad_s, bad_y, n_basis=20)


def test_bad_quaternions_and_goals_raise():
    s = np.linspace(0.0, 1.0, 100)
    q = hemisphere_crossing_demo(s)
    with pytest.raises(ValueError, match=r"\(K, 4\)"):
        QuaternionDmp.fit(s, q[:, :3])
    with pytest.raises(ValueError, match="NaN"):
        QuaternionDmp.fit(s, np.where(np.arange(100)[:, None] == 3, np.nan, q))
    dmp = Dmp.fit(s, demo_3d(s), n_basis=20)
    with pytest.raises(ValueError, match="y_g must have 3 entries"):
        dmp.with_goal([1.0, 2.0])
    with pytest.raises(ValueError, match="n_basis"):
        Dmp.fit(s, demo_3d(s), n_basis=1)


def test_save_load_round_trip_is_exact(tmp_path):
    s = irregular_phase(400, seed=4)
    dmp = Dmp.fit(s, demo_3d(s), n_basis=30)
    dmp.save(tmp_path / "dmp.json")
    back = Dmp.load(tmp_path / "dmp.json")
    for name in ("weights", "y0", "goal", "dy0", "amplitude", "goal_scaled"):
        assert np.array_equal(getattr(back, name), getattr(dmp, name))
    assert (back.alpha, back.n_grid) == (dmp.alpha, dmp.n_grid)
    assert np.array_equal(back.rollout(s)[0], dmp.rollout(s)[0])

    qd = QuaternionDmp.fit(s, hemisphere_crossing_demo(s), n_basis=30)
    qd.save(tmp_path / "q.json")
    assert np.array_equal(QuaternionDmp.load(tmp_path / "q.json").rollout(s)[0],
                          qd.rollout(s)[0])

    mp = MpDmps.fit_segment(s, p=demo_3d(s), quat=hemisphere_crossing_demo(s),
                            wrench=force_demo(s), n_basis=20, name="insert")
    task = TaskDmps([0.0, 0.4, 1.0], [mp, MpDmps(joint=Dmp.fit(
        s, np.outer(s, np.ones(7)), n_basis=20), name="move")])
    mp.save(tmp_path / "mp.json")
    assert np.array_equal(MpDmps.load(tmp_path / "mp.json").pose.rollout(s)[0],
                          mp.pose.rollout(s)[0])
    task.save(tmp_path / "task.json")
    back = TaskDmps.load(tmp_path / "task.json")
    assert np.array_equal(back.boundaries, task.boundaries)
    assert [m.name for m in back.mps] == ["insert", "move"]
    assert back.mps[1].pose is None and back.mps[1].wrench is None
    assert np.array_equal(back.mps[0].wrench.rollout(s)[0], mp.wrench.rollout(s)[0])
    assert np.array_equal(back.mps[0].pose.rollout(s)[2], mp.pose.rollout(s)[2])


def test_load_rejects_malformed_files(tmp_path):
    path = tmp_path / "bad.json"
    path.write_text("{not json")
    with pytest.raises(ValueError, match="not a valid JSON"):
        Dmp.load(path)
    path.write_text(json.dumps({"type": "QuaternionDmp", "version": 1}))
    with pytest.raises(ValueError, match="type 'Dmp'"):
        Dmp.load(path)
    s = np.linspace(0.0, 1.0, 50)
    dmp = Dmp.fit(s, demo_3d(s), n_basis=10)
    for field in ("weights", "alpha", "n_grid"):
        d = dmp.to_dict()
        del d[field]
        path.write_text(json.dumps(d))
        with pytest.raises(ValueError, match=f"Dmp record lacks the field '{field}'"):
            Dmp.load(path)
    d = dmp.to_dict()
    d["version"] = 2
    with pytest.raises(ValueError, match="format version 2"):
        Dmp.from_dict(d)
    # a nested record is checked against the field's class
    quat = QuaternionDmp.fit(s, hemisphere_crossing_demo(s), n_basis=10).to_dict()
    quat["dmp"] = {**quat["dmp"], "type": "TaskDmps"}
    with pytest.raises(ValueError, match="expected a record of type 'Dmp', got 'TaskDmps'"):
        QuaternionDmp.from_dict(quat)
    with pytest.raises(ValueError, match="QuaternionDmp record lacks the field 'goal'"):
        QuaternionDmp.from_dict({"type": "QuaternionDmp", "version": 1, "dmp": dmp.to_dict()})
    # an MP's objectives and name may be absent (None, ""); it still needs one objective
    mp = MpDmps.from_dict({"type": "MpDmps", "version": 1, "wrench": Dmp.fit(
        s, force_demo(s), n_basis=10).to_dict()})
    assert mp.name == "" and mp.joint is None and mp.pose is None and mp.wrench.dim == 6
    with pytest.raises(ValueError, match="needs at least one of joint, pose, wrench"):
        MpDmps.from_dict({"type": "MpDmps", "version": 1, "name": "x", "joint": None})


def fixture_task():
    """The task written to tests/data/task_dmps_e9e4f58.json by the code before the DMP package
    was split (commit e9e4f58): all five record types, nested."""
    t = np.linspace(0.0, 1.0, 60)
    mj = min_jerk(t)
    p = np.stack([0.4 + 0.1 * mj, 0.1 * np.sin(np.pi * t), 0.3 - 0.05 * mj], axis=1)
    half = 0.25 * mj
    quat = np.stack([np.cos(half), 0 * t, 0 * t, np.sin(half)], axis=1)
    wrench = np.zeros((len(t), 6))
    wrench[:, 2] = -8.0 * np.sin(np.pi * t) ** 2
    insert = MpDmps.fit_segment(t, p=p, quat=quat, wrench=wrench, n_basis=6, name="insert")
    move = MpDmps(joint=Dmp.fit(t, np.outer(mj, np.linspace(0.1, 0.7, 7)), n_basis=6),
                  name="move")
    return TaskDmps([0.0, 0.4, 1.0], [insert, move])


OLD_FILE = Path(__file__).parent / "data" / "task_dmps_e9e4f58.json"


def test_a_file_written_by_the_earlier_code_loads_and_saves_unchanged(tmp_path):
    old = TaskDmps.load(OLD_FILE)
    assert [m.name for m in old.mps] == ["insert", "move"]
    old.save(tmp_path / "again.json")
    assert (tmp_path / "again.json").read_bytes() == OLD_FILE.read_bytes()
    # and it is the DMPs of that demonstration
    now = fixture_task()
    s = np.linspace(0.0, 1.0, 101)
    a, b = old.mps[0], now.mps[0]
    for x, y in zip(a.pose.rollout(s), b.pose.rollout(s), strict=True):
        np.testing.assert_allclose(x, y, rtol=0, atol=1e-9)
    np.testing.assert_allclose(a.wrench.rollout(s)[0], b.wrench.rollout(s)[0], atol=1e-9)
    np.testing.assert_allclose(old.mps[1].joint.rollout(s)[0], now.mps[1].joint.rollout(s)[0],
                               atol=1e-9)
    assert list(a.wrench.goal_scaled) == list(b.wrench.goal_scaled)


def test_save_replaces_a_file_whole_or_not_at_all(tmp_path, monkeypatch):
    import mpic_drake.files

    s = np.linspace(0.0, 1.0, 50)
    path = tmp_path / "dmp.json"
    first = Dmp.fit(s, demo_3d(s), n_basis=10)
    first.save(path)
    before = path.read_bytes()

    def crash(fd):
        raise OSError("disk full")

    monkeypatch.setattr(mpic_drake.files.os, "fsync", crash)
    with pytest.raises(OSError, match="disk full"):
        Dmp.fit(s, 2.0 * demo_3d(s), n_basis=10).save(path)
    assert path.read_bytes() == before  # the old file, intact
    assert [f.name for f in tmp_path.iterdir()] == ["dmp.json"]  # no temporary file left


def test_the_released_import_path_still_works():
    """``from mpic_drake.dmp import ...`` named the single DMP module before the package split;
    the package re-exports the same classes."""
    import mpic_drake.dmp as package
    from mpic_drake.dmp.task_dmps import MpDmps

    assert package.TaskDmps is TaskDmps and package.MpDmps is MpDmps
    assert {"Dmp", "QuaternionDmp", "PoseDmp", "MpDmps", "TaskDmps"} <= set(dir(package))


# ---- absolute floor of the amplitude rule (near-still dimensions) -----------------------------

TREMOR_M = 1e-4  # peak amplitude of the synthetic tremor (m)


def approach_with_tremor(s):
    """A hand-guided approach (m): x and z move (30 mm, -50 mm, minimum jerk) while y only
    trembles (two tremor sinusoids, 0.1 mm peak together, and a drift): range 0.25 mm, start-goal
    distance 0.08 mm, so the ratio test alone calls y goal-scaled."""
    p0 = np.array([0.45, 0.10, 0.30])
    move = np.array([0.03, 0.0, -0.05])
    tremor = TREMOR_M * (0.6 * np.sin(2 * np.pi * 7.0 * s)
                         + 0.4 * (np.sin(2 * np.pi * 11.3 * s + 1.0) - np.sin(1.0)) + s)
    return p0 + move * min_jerk(s)[:, None] + np.outer(tremor, [0.0, 1.0, 0.0])


def test_a_trembling_axis_is_carried_to_a_moved_goal_not_blown_up():
    s = irregular_phase(1500, seed=5)
    p = approach_with_tremor(s)
    d = np.array([0.0, 0.10, 0.0])  # the goal 10 cm away along the trembling axis
    s_eval = np.linspace(0.0, 1.0, 2001)
    tremor_range = np.ptp(p[:, 1])
    # The ratio test alone goal-scales y and a 10 cm goal blows the tremor up ~1000 times.
    plain = Dmp.fit(s, p, n_basis=50)
    assert plain.goal_scaled[1]
    blown = plain.with_goal(plain.goal + d).rollout(s_eval)[0][:, 1]
    assert np.ptp(blown) > 2.0 * np.linalg.norm(d)
    # With the 5 mm floor y is amplitude-scaled: a shift from the start to the new goal with the
    # tremor at its size on top, no excursion.
    dmp = Dmp.fit(s, p, n_basis=50, min_goal_distance=5e-3)
    assert list(dmp.goal_scaled) == [True, False, True]
    assert dmp.amplitude[1] == pytest.approx(tremor_range, rel=1e-2)
    base = dmp.rollout(s_eval)[0]
    moved_dmp = dmp.with_goal(dmp.goal + d)
    moved = moved_dmp.rollout(s_eval)[0]
    assert np.max(np.abs(moved[-1] - (dmp.goal + d))) <= 1e-9
    lo, hi = base[:, 1].min(), base[:, 1].max() + d[1]
    assert moved[:, 1].min() >= lo - 1e-9 and moved[:, 1].max() <= hi + 1e-9
    shift = moved[:, 1] - base[:, 1]  # what the new goal added: a monotone carry from 0 to d
    assert np.all(np.diff(shift) >= -1e-12) and shift[0] == 0.0
    # once the attractor has carried the shift, the rollout minus the goal shift is the
    # demonstrated tremor again
    late = s >= 0.6
    yl = moved_dmp.rollout(s[late])[0][:, 1]
    assert np.max(np.abs(yl - d[1] - p[late, 1])) <= TREMOR_M
    # the moving axes are goal-scaled exactly as without the floor
    for k in (0, 2):
        assert np.array_equal(dmp.weights[:, k], plain.weights[:, k])
        assert dmp.amplitude[k] == plain.amplitude[k]
    assert np.array_equal(moved[:, [0, 2]], base[:, [0, 2]])
    # same goal: the rule does not change the rollout (the weights follow the amplitude)
    assert np.allclose(base, plain.rollout(s_eval)[0], rtol=0, atol=1e-12)


def test_an_axis_moving_more_than_the_floor_is_still_goal_scaled():
    s = irregular_phase()
    y = demo_3d(s)  # every axis moves >= 0.2 m
    plain = Dmp.fit(s, y, n_basis=30)
    floored = Dmp.fit(s, y, n_basis=30, min_goal_distance=[5e-3, 5e-3, 0.199])
    assert np.all(floored.goal_scaled)
    for name in ("weights", "y0", "goal", "dy0", "amplitude"):
        assert np.array_equal(getattr(floored, name), getattr(plain, name))
    g = plain.y0 + 1.5 * (plain.goal - plain.y0)
    assert np.array_equal(floored.with_goal(g).rollout(s)[0], plain.with_goal(g).rollout(s)[0])
    # a floor just above an axis's start-goal distance switches that axis only
    above = Dmp.fit(s, y, n_basis=30, min_goal_distance=[0.0, 0.0, 0.21])
    assert list(above.goal_scaled) == [True, True, False]


def test_pose_and_segment_builders_floor_the_trembling_axes():
    t = np.linspace(0.0, 2.0, 1500)
    s = t / t[-1]
    p = approach_with_tremor(s)
    # orientation: 0.5 rad about z, a trembling x (2 mrad peak, 1 mrad start-goal)
    rv = np.stack([2e-3 * np.sin(2 * np.pi * 6 * s) + 1e-3 * s, 0 * s, 0.5 * min_jerk(s)], 1)
    quat = rotvec_to_quat(rv)
    wrench = force_demo(s)
    wrench[:, 0] = 2.0 * np.sin(np.pi * s) + 0.5 * s  # F_x: 2 N bump, 0.5 N start-goal change
    wrench[:, 3] = 0.05 * np.sin(np.pi * s) + 0.05 * s  # tau_x: 0.05 Nm start-goal change
    mp = MpDmps.fit_segment(t, p=p, quat=quat, wrench=wrench, name="approach")
    assert list(mp.pose.position.goal_scaled) == [True, False, True]
    assert list(mp.pose.orientation.dmp.goal_scaled) == [False, False, True]
    assert list(mp.wrench.goal_scaled) == [False, False, False, False, False, False]
    bare = MpDmps.fit_segment(t, p=p, quat=quat, wrench=wrench, name="approach",
                              min_goal_position=0.0, min_goal_angle=0.0, min_goal_wrench=0.0)
    assert bare.pose.position.goal_scaled[1] and bare.pose.orientation.dmp.goal_scaled[0]
    assert bare.wrench.goal_scaled[0] and bare.wrench.goal_scaled[3]
    assert np.array_equal(PoseDmp.fit(s, p, quat).position.goal_scaled,
                          mp.pose.position.goal_scaled)
    # the orientation analogue: a goal 0.1 rad about x turns the path by about 0.1 rad, where
    # the ratio test alone multiplies the x tremor by ~100 (the path turns by > 0.2 rad)
    s_eval = np.linspace(0.0, 1.0, 1001)
    turn = rotvec_to_quat(np.array([0.1, 0.0, 0.0]))
    for pose, worst in ((mp.pose, 0.1 + 4e-3), (bare.pose, None)):
        o = pose.orientation
        moved = o.with_goal(quat_multiply(turn, o.goal)).rollout(s_eval)[0]
        ang = angle_between(moved, o.rollout(s_eval)[0])
        if worst is None:
            assert ang.max() > 0.2
        else:
            assert ang.max() <= worst
    # for the demonstrated goal the floors change nothing
    assert np.allclose(mp.pose.rollout(s)[0], bare.pose.rollout(s)[0], rtol=0, atol=1e-12)
    assert np.allclose(mp.wrench.rollout(s)[0], bare.wrench.rollout(s)[0], rtol=0, atol=1e-9)


@pytest.mark.parametrize("floor, match", [
    (-1e-3, r"min_goal_distance must be >= 0"),
    ([5e-3, -1.0, 0.0], r"min_goal_distance must be >= 0"),
    (np.nan, r"min_goal_distance must be finite"),
    ([5e-3, np.inf, 0.0], r"min_goal_distance must be finite"),
    ([5e-3, 5e-3], r"min_goal_distance must be a scalar or have 3 entries"),
    (np.zeros((3, 1)), r"min_goal_distance must be a scalar or have 3 entries"),
    ("5 mm", r"min_goal_distance must be a number"),
])
def test_bad_goal_floors_raise_value_errors(floor, match):
    s = np.linspace(0.0, 1.0, 100)
    with pytest.raises(ValueError, match=match):
        Dmp.fit(s, demo_3d(s), n_basis=20, min_goal_distance=floor)


def test_bad_goal_floors_of_the_builders_name_the_argument():
    t = np.linspace(0.0, 1.0, 100)
    p, q = demo_3d(t), hemisphere_crossing_demo(t)
    with pytest.raises(ValueError, match="min_goal_angle must be >= 0"):
        QuaternionDmp.fit(t, q, n_basis=20, min_goal_angle=-0.1)
    with pytest.raises(ValueError, match="min_goal_position must be finite"):
        PoseDmp.fit(t, p, q, n_basis=20, min_goal_position=np.nan)
    with pytest.raises(ValueError, match=r"MP 'insert': min_goal_wrench must be a scalar or "
                                         r"have 6 entries"):
        MpDmps.fit_segment(t, wrench=force_demo(t), n_basis=20, name="insert",
                           min_goal_wrench=[1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="MP 'move': min_goal_joint must be >= 0"):
        MpDmps.fit_segment(t, q=np.outer(t, np.ones(7)), n_basis=20, name="move",
                           min_goal_joint=-0.01)


def test_floored_dmps_round_trip_exactly(tmp_path):
    t = np.linspace(0.0, 2.0, 800)
    s = t / t[-1]
    p = approach_with_tremor(s)
    mp = MpDmps.fit_segment(t, p=p, quat=hemisphere_crossing_demo(s), wrench=force_demo(s),
                            n_basis=30, name="approach")
    assert not mp.pose.position.goal_scaled[1]
    mp.save(tmp_path / "mp.json")
    back = MpDmps.load(tmp_path / "mp.json")
    for a, b in ((back.pose.position, mp.pose.position), (back.wrench, mp.wrench),
                 (back.pose.orientation.dmp, mp.pose.orientation.dmp)):
        for name in ("weights", "y0", "goal", "dy0", "amplitude", "goal_scaled"):
            assert np.array_equal(getattr(a, name), getattr(b, name))
    g = mp.pose.position.goal + [0.0, 0.1, 0.0]
    assert np.array_equal(back.pose.with_goal(g).rollout(s)[0], mp.pose.with_goal(g).rollout(s)[0])


# ---- sizes that cannot be allocated or make no sense (checked before any allocation) ---------


@pytest.mark.parametrize("n_grid, shown", [
    (2, "2"), (2.5, "2.5"), ("2001", "'2001'"), (True, "True"), (None, "None"),
    (float("nan"), "nan"), (float("inf"), "inf"), (10**12, "1000000000000"),
    (np.float64(1e7), "10000000.0")])
def test_a_bad_n_grid_in_fit_is_rejected_naming_it(n_grid, shown):
    s = np.linspace(0.0, 1.0, 50)
    with pytest.raises(ValueError) as info:
        Dmp.fit(s, demo_3d(s), n_basis=10, n_grid=n_grid)
    assert str(info.value) == f"n_grid must be a whole number in [3, 100001], got {shown}"


@pytest.mark.parametrize("n_basis", [1, 3.5, 10**9, "50", -4])
def test_a_bad_n_basis_in_fit_is_rejected_naming_it(n_basis):
    s = np.linspace(0.0, 1.0, 50)
    # 10**9 kernels would ask for a 1e19-number kernel table before any sample check.
    with pytest.raises(ValueError, match=r"n_basis must be a whole number in \[2, 1000\]"):
        Dmp.fit(s, demo_3d(s), n_basis=n_basis)


def test_the_basis_table_of_n_grid_times_n_basis_is_bounded_and_whole_floats_pass():
    s = np.linspace(0.0, 1.0, 2000)
    with pytest.raises(ValueError, match=r"n_grid x n_basis = 100001 x 1000 = 100001000 exceeds "
                                         r"10000000"):
        Dmp.fit(s, demo_3d(s), n_basis=1000, n_grid=100_001)
    dmp = Dmp.fit(s, demo_3d(s), n_basis=10.0, n_grid=501.0)  # e.g. a count read from JSON
    assert (dmp.n_basis, dmp.n_grid) == (10, 501) and isinstance(dmp.n_grid, int)


def test_the_builders_name_the_mp_for_a_bad_size():
    s = np.linspace(0.0, 1.0, 60)
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (60, 1))
    with pytest.raises(ValueError, match=r"^MP 'insert': n_grid must be a whole number in "
                                         r"\[3, 100001\], got 1$"):
        MpDmps.fit_segment(s, p=demo_3d(s), quat=quat, n_grid=1, name="insert")
    with pytest.raises(ValueError, match=r"^MP 'insert': alpha must be a positive number"):
        MpDmps.fit_segment(s, p=demo_3d(s), quat=quat, alpha=float("nan"), name="insert")
    with pytest.raises(ValueError, match="n_basis must be a whole number"):
        PoseDmp.fit(s, demo_3d(s), quat, n_basis=0)


@pytest.mark.parametrize("where, value, message", [
    (("mps", 0, "pose", "position", "n_grid"), 1e12,
     "mps[0].pose.position: n_grid must be a whole number in [3, 100001], got 1000000000000.0"),
    (("mps", 0, "pose", "orientation", "dmp", "n_grid"), 1,
     "mps[0].pose.orientation.dmp: n_grid must be a whole number in [3, 100001], got 1"),
    (("mps", 1, "wrench", "n_grid"), "big",
     "mps[1].wrench: n_grid must be a whole number in [3, 100001], got 'big'"),
    (("mps", 1, "wrench", "alpha"), None, "mps[1].wrench: alpha must be a positive number, "
     "got None"),
    (("mps", 1, "wrench", "weights"), [[1.0] * 6] * 1001,
     "mps[1].wrench: n_basis must be a whole number in [2, 1000], got 1001"),
    (("mps",), {"a": 1}, "mps: expected a list, got dict"),
])
def test_a_dmp_file_with_a_bad_size_names_the_file_and_the_field(tmp_path, where, value,
                                                                 message):
    s = np.linspace(0.0, 1.0, 60)
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (60, 1))
    task = TaskDmps([0.0, 0.5, 1.0], [
        MpDmps.fit_segment(s, p=demo_3d(s), quat=quat, n_basis=10, name="approach"),
        MpDmps.fit_segment(s, wrench=force_demo(s), n_basis=10, name="insert")])
    d = task.to_dict()
    record = d
    for key in where[:-1]:
        record = record[key]
    record[where[-1]] = value
    path = tmp_path / "task_dmps.json"
    path.write_text(json.dumps(d))
    with pytest.raises(ValueError) as info:
        TaskDmps.load(path)
    assert str(info.value) == f"{path}: {message}"
