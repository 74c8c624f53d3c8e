"""Tests of the values the systems exchange (docs/architecture.md §4.4): the eq. (12) mapping,
MP windows and specs, the progress vector."""

import copy

import numpy as np
import pytest

from mpic_drake.messages import (
    MpSpec,
    MpWindow,
    PathReference,
    Progress,
    locate,
)

BOUNDARIES = np.array([0.0, 0.2, 0.5, 1.0])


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


def test_published_values_are_immutable_and_shared_by_copies():
    mps = [MpSpec("move", 0.0, 0.5, Q_p=np.ones(6)), MpSpec("insert", 0.5, 1.0)]
    w = MpWindow([0.0, 0.5, 1.0], mps)
    assert copy.deepcopy(w) is w  # Drake copies port values: a copy is the same object
    ref = PathReference()
    assert copy.deepcopy(ref) is ref
    with pytest.raises(ValueError, match="read-only"):
        w.boundaries[0] = 0.1
    gathered = w.stacked("Q_p", np.array([0, 1]))
    gathered[0, 0] = 5.0  # a gathered copy: writing to it leaves the window as it was
    assert w.stacked("Q_p", np.array([0]))[0, 0] == 1.0
    changed = w.with_changes(active=1, hold=True)
    assert (changed.active, changed.hold) == (1, True) and (w.active, w.hold) == (0, False)
    with pytest.raises(ValueError, match="read-only"):
        mps[0].Q_p[0] = 2.0
    bounded = mps[0].replace(elbow_lower=[-np.inf, -np.inf, 0.2])
    assert bounded.elbow_lower[2] == 0.2 and mps[0].elbow_lower[2] == -np.inf


def test_mp_window_rejects_boundaries_that_do_not_fit_the_mps():
    mps = [MpSpec("a", 0.0, 0.5), MpSpec("b", 0.5, 1.0)]
    with pytest.raises(ValueError, match="2 MPs need 3 increasing boundaries"):
        MpWindow([0.0, 1.0], mps)
    with pytest.raises(ValueError, match="increasing"):
        MpWindow([0.0, 0.7, 0.5], mps)


def test_progress_names_the_entries_of_the_progress_port():
    v = np.array([0.25, 0.1, -0.5])
    p = Progress(v)
    assert (p.s, p.sdot, p.sddot) == (0.25, 0.1, -0.5)
    p.sdot = 0.2  # a view: writes go to the vector
    assert v[1] == 0.2
    assert Progress.get_fields() == ("s", "sdot", "sddot")
