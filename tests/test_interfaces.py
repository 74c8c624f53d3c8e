"""Tests of the shared interface types (docs/architecture.md §4.4): eq. (12) mapping, tabulated
references,
MP windows."""

import numpy as np
import pytest

from mpic_drake.messages import (
    MpSpec,
    MpTable,
    MpWindow,
    TabulatedPathReference,
    locate,
)

BOUNDARIES = np.array([0.0, 0.2, 0.5, 1.0])


def _line_table(p0, p1, grid=101, with_wrench=False):
    s = np.linspace(0, 1, grid)[:, None]
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    quat = np.tile([1.0, 0, 0, 0], (grid, 1))
    kw = {}
    if with_wrench:
        kw = {"wrench": np.tile([0, 0, -5.0, 0, 0, 0], (grid, 1)), "dwrench": np.zeros((grid, 6))}
    return MpTable(p=p0 + s * (p1 - p0), dp=np.tile(p1 - p0, (grid, 1)), quat=quat,
                   omega=np.zeros((grid, 3)), **kw)


def test_locate_at_below_and_above_every_boundary():
    eps = 1e-9
    for i, b in enumerate(BOUNDARIES[1:-1], start=1):
        _, idx, s_loc = locate(BOUNDARIES, [b - eps, b, b + eps])
        assert idx.tolist() == [i - 1, i, i]
        assert s_loc[0] == pytest.approx(1.0, abs=1e-6)
        assert s_loc[1] == pytest.approx(0.0, abs=1e-12)
    s, idx, s_loc = locate(BOUNDARIES, [-0.5, 0.0, 1.0, 1.5])
    assert s.tolist() == [0.0, 0.0, 1.0, 1.0]
    assert idx.tolist() == [0, 0, 2, 2]
    assert s_loc.tolist() == [0.0, 0.0, 1.0, 1.0]


def test_tabulated_reference_values_and_global_slopes():
    tables = [_line_table([0, 0, 0], [0.1, 0, 0]),
              _line_table([0.1, 0, 0], [0.1, 0.3, 0]),
              _line_table([0.1, 0.3, 0], [0.1, 0.3, -0.05], with_wrench=True)]
    ref = TabulatedPathReference(BOUNDARIES, tables)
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


def test_mp_window_stacks_per_knot():
    mps = [MpSpec("move", 0.0, 0.2, Q_p=np.ones(6)),
           MpSpec("approach", 0.2, 0.5, Q_p=2 * np.ones(6)),
           MpSpec("insert", 0.5, 1.0, Q_F=np.ones(6), force_axes=[0, 0, 1, 0, 0, 0])]
    w = MpWindow(BOUNDARIES, mps)
    idx = w.index(np.array([0.1, 0.2, 0.49, 0.5, 1.0]))
    assert idx.tolist() == [0, 1, 1, 2, 2]
    qp = w.stacked("Q_p", idx)
    assert qp.shape == (5, 6) and qp[:, 0].tolist() == [1, 2, 2, 0, 0]
    assert w.stacked("force_axes", idx)[:, 2].tolist() == [False, False, False, True, True]
    assert w.with_changes(epoch=3).epoch == 3 and w.epoch == 0


def test_mp_spec_validates():
    with pytest.raises(ValueError, match="Q_p must be 6 numbers"):
        MpSpec("bad", 0.0, 1.0, Q_p=[1, 2])
    with pytest.raises(ValueError, match="negative"):
        MpSpec("bad", 0.0, 1.0, R=-np.ones(7))
    with pytest.raises(ValueError, match="empty"):
        MpSpec("bad", 0.5, 0.5)
