"""Segmentation of demonstrations into MP pieces: manual spans and automatic suggestions."""

from __future__ import annotations

import numpy as np
import pytest

from mpic_drake.teaching.recording import Demonstration
from mpic_drake.teaching.segmentation import (
    detect_events,
    segment,
    spans_from_boundaries,
    suggest_boundaries,
)

RATE = 200.0
ONSET, PEAK, LOSS = 1.2345, 2.0, 3.0


def synthetic_demo(seed: int = 0) -> Demonstration:
    """Free motion, contact at ONSET (force ramps to 8 N in 60 ms), a snap-like peak of 20 N at
    PEAK dropping to 4 N, release at LOSS; F/T noise 0.05 N."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, 4.0, 1.0 / RATE)
    fz = np.zeros_like(t)
    ramp = (t >= ONSET) & (t < ONSET + 0.06)
    fz[ramp] = -8.0 * (t[ramp] - ONSET) / 0.06
    fz[(t >= ONSET + 0.06) & (t < LOSS)] = -8.0
    rise = (t >= 1.6) & (t < PEAK)
    fz[rise] = -8.0 - 12.0 * (t[rise] - 1.6) / (PEAK - 1.6)
    fall = (t >= PEAK) & (t < PEAK + 0.02)
    fz[fall] = -20.0 + 16.0 * (t[fall] - PEAK) / 0.02
    fz[(t >= PEAK + 0.02) & (t < LOSS)] = -4.0
    wrench = rng.normal(scale=0.05, size=(len(t), 6))
    wrench[:, 2] += fz
    pose = np.zeros((len(t), 7))
    pose[:, 0] = t * 0.01
    pose[:, 3] = 1.0
    return Demonstration(t=t + 10.0, q=np.zeros((len(t), 7)), v=np.zeros((len(t), 7)),
                         tcp_pose=pose, wrench=wrench)


def test_manual_spans_in_time_and_fraction_give_the_same_pieces():
    demo = synthetic_demo()
    by_time = segment(demo, [(0.0, 1.2), (1.2, 4.0 - 1 / RATE)], names=["approach", "insert"])
    d = demo.duration
    by_fraction = segment(demo, [(0.0, 1.2 / d), (1.2 / d, 1.0)], unit="fraction")
    for a, b in zip(by_time, by_fraction, strict=True):
        assert (a.i_start, a.i_end) == (b.i_start, b.i_end)
        np.testing.assert_array_equal(a.demo.wrench, b.demo.wrench)
    first, second = by_time
    assert (first.name, second.name) == ("approach", "insert")
    assert first.s_loc[0] == 0.0 and first.s_loc[-1] == 1.0 and np.all(np.diff(first.s_loc) > 0)
    assert first.demo.t[0] == demo.t[0] and abs(first.demo.t[-1] - (demo.t[0] + 1.2)) < 1e-9
    # The boundary sample belongs to both neighbours (each MP's DMP needs its end point).
    assert first.i_end - 1 == second.i_start
    assert second.demo.t[-1] == demo.t[-1]


def test_spans_may_leave_gaps_and_bad_spans_fail_clearly():
    demo = synthetic_demo()
    pieces = segment(demo, [(0.5, 1.0), (2.0, 3.0)])
    assert [p.name for p in pieces] == ["mp0", "mp1"]
    with pytest.raises(ValueError, match=r"span of MP 'b': \(2.0, 1.0\) must have start < end"):
        segment(demo, [(0.0, 1.0), (2.0, 1.0)], names=["a", "b"])
    with pytest.raises(ValueError, match=r"lies outside the demonstration \[0, 1\]"):
        segment(demo, [(0.5, 1.5)], unit="fraction")
    with pytest.raises(ValueError, match=r"holds 1 sample"):
        segment(demo, [(1.0, 1.0 + 0.1 / RATE)])
    with pytest.raises(ValueError, match="2 spans but 1 names"):
        segment(demo, [(0.0, 1.0), (1.0, 2.0)], names=["a"])
    with pytest.raises(ValueError, match="unit must be"):
        segment(demo, [(0.0, 1.0)], unit="percent")
    assert spans_from_boundaries([0, 0.2, 1]) == [(0.0, 0.2), (0.2, 1.0)]
    with pytest.raises(ValueError, match="increase strictly"):
        spans_from_boundaries([0, 0.5, 0.5])


def test_automatic_events_find_onset_peak_and_loss():
    demo = synthetic_demo()
    events = detect_events(demo)
    kinds = [e.kind for e in events]
    assert kinds == ["contact_onset", "force_peak", "contact_loss"], events
    onset, peak, loss = events
    assert abs(onset.t - 10.0 - ONSET) <= 0.01
    assert abs(peak.t - 10.0 - PEAK) <= 0.02 and peak.force > 15.0
    assert abs(loss.t - 10.0 - LOSS) <= 0.01
    bounds = suggest_boundaries(demo)
    assert len(bounds) == 5 and bounds[0] == 0.0 and bounds[-1] == pytest.approx(demo.duration)
    pieces = segment(demo, spans_from_boundaries(bounds))
    assert len(pieces) == 4
    # The piece between onset and peak is in contact all along: f_z < 0 once the ramp is over.
    assert np.all(pieces[1].demo.wrench[15:, 2] < -4.0)


def test_free_motion_only_gives_no_events():
    demo = synthetic_demo()
    noise = np.random.default_rng(1).normal(scale=0.05, size=demo.wrench.shape)
    free = Demonstration(demo.t, demo.q, demo.v, demo.tcp_pose, noise)
    assert detect_events(free) == []
    assert suggest_boundaries(free) == [0.0, pytest.approx(free.duration)]
