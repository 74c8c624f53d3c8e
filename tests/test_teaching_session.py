"""Teaching in simulation: teaching mode, the three scenarios taught end to end, the F/T reading
against the contact truth, automatic contact-onset detection against the plant's contacts."""

from __future__ import annotations

import numpy as np
import pytest
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import ExternallyAppliedSpatialForce
from pydrake.systems.analysis import Simulator

from mpic_drake.station.board import FEATURES
from mpic_drake.station.build import make_station
from mpic_drake.teaching.recording import load_npz, save_npz
from mpic_drake.teaching.segmentation import detect_events
from mpic_drake.teaching.session import (
    build_teaching_diagram,
    run_teaching,
    teaching_station_config,
)
from mpic_drake.teaching.worker_scripts import get_plan


@pytest.fixture(scope="module")
def peg_run():
    setup = build_teaching_diagram("peg-in-hole", seed=0)
    return setup, run_teaching(setup)


@pytest.fixture(scope="module", params=["snap-ethernet", "snap-audio"])
def snap_run(request):
    setup = build_teaching_diagram(request.param, seed=1)
    return setup, run_teaching(setup)


def move_samples(setup, demo, name):
    """Sample mask of the worker's move called ``name``."""
    k = [s.name for s in setup.path.segments].index(name)
    return demo.channels["segment"] == k


def test_teaching_mode_holds_still_and_yields_to_a_small_force():
    station = make_station(teaching_station_config(get_plan("peg-in-hole")))
    sim = Simulator(station.diagram)
    ctx = sim.get_mutable_context()
    station.set_initial_state(ctx)
    tcp = station.port("tcp_pose")
    p0 = tcp.Eval(ctx)[:3].copy()
    sim.AdvanceTo(2.0)
    drift = np.linalg.norm(tcp.Eval(ctx)[:3] - p0)
    assert drift <= 1e-3, f"drift {drift * 1e3:.3f} mm in 2 s without a hand force"
    # A 5 N push on the handle sideways moves the arm (no position control holds it).
    push = ExternallyAppliedSpatialForce()
    push.body_index = station.plant.GetBodyByName("handle").index()
    push.F_Bq_W = SpatialForce(np.zeros(3), [0.0, 5.0, 0.0])
    station.port("applied_spatial_force").FixValue(ctx, [push])
    p1 = tcp.Eval(ctx)[:3].copy()
    sim.AdvanceTo(2.5)
    moved = tcp.Eval(ctx)[:3] - p1
    assert moved[1] > 5e-3, f"moved only {moved * 1e3} mm under 5 N"


def test_peg_in_hole_is_taught_to_the_bottom_with_documented_force_signs(peg_run):
    setup, demo = peg_run
    assert demo.metadata["completed"] and demo.metadata["guard_timeouts"] == []
    depth = demo.channels["insertion_depth"]
    assert depth.max() >= 0.9 * FEATURES["hole"].depth
    assert depth[-1] >= 0.9 * FEATURES["hole"].depth
    # Pressing on the board while sliding: the robot pushes down, f_z < 0 (docs/architecture.md §3).
    press = move_samples(setup, demo, "press") | move_samples(setup, demo, "slide")
    press &= depth < 1e-3
    assert np.median(demo.wrench[press, 2]) < -0.5 * setup.plan.press_force
    # Free motion: no contact, the F/T reads ~0 although the hand pushes the arm around.
    free = move_samples(setup, demo, "approach")
    assert np.all(demo.channels["contact_force"][free, 3] == 0)
    assert np.max(np.abs(demo.wrench[free, :3])) < 0.5
    assert np.max(np.linalg.norm(demo.channels["hand_wrench"][free, :3], axis=1)) > 1.5
    # The demonstration segments tile the recording in order.
    spans = demo.metadata["segments"]
    assert [s["name"] for s in spans] == list(setup.plan.demo_segments)
    assert spans[0]["t_start"] == 0.0 and spans[-1]["t_end"] == pytest.approx(demo.duration)
    assert all(a["t_end"] == b["t_start"] for a, b in zip(spans, spans[1:], strict=False))


def test_hand_force_does_not_show_in_the_ft_reading(peg_run):
    _, demo = peg_run
    ft = demo.wrench[:, :3]
    truth = demo.channels["contact_force"][:, :3]
    hand = demo.channels["hand_wrench"][:, :3]
    err = np.linalg.norm(ft - truth, axis=1)
    # The F/T follows the contact force (low-pass filtered, so the spikes of the chattering
    # point contact blur), not the hand's force ...
    assert np.median(err) < 0.2
    assert np.median(err) < 0.1 * np.median(np.linalg.norm(hand, axis=1))
    # ... which differs from it wherever the hand accelerates the arm rather than pressing:
    # before the first contact the hand pushes with up to several N and the F/T reads ~0.
    free = np.arange(len(ft)) < np.argmax(demo.channels["contact_force"][:, 3] > 0)
    hand_rms = np.sqrt(np.mean(np.sum(hand[free] ** 2, axis=1)))
    ft_rms = np.sqrt(np.mean(np.sum(ft[free] ** 2, axis=1)))
    assert hand_rms > 1.0 and ft_rms < 0.1 * hand_rms, (hand_rms, ft_rms)


def test_automatic_segmentation_finds_contact_onset_of_the_plant(peg_run):
    _, demo = peg_run
    # Truth: the first sample at which the plant's contacts carry force (SAP also reports
    # touching pairs that carry none).
    force = np.linalg.norm(demo.channels["contact_force"][:, :3], axis=1)
    truth = demo.t[np.argmax(force > 0.1)]
    onsets = [e for e in detect_events(demo) if e.kind == "contact_onset"]
    assert onsets, "no contact onset detected"
    assert abs(onsets[0].t - truth) <= 0.02, (onsets[0].t, truth)


def test_snap_connector_passes_the_latch_with_a_peak_then_a_drop(snap_run):
    setup, demo = snap_run
    plan = setup.plan
    profile = FEATURES[plan.feature].profile
    assert demo.metadata["completed"] and demo.metadata["guard_timeouts"] == []
    depth = demo.channels["insertion_depth"]
    assert depth.max() >= plan.latch_depth
    seated = move_samples(setup, demo, "seat")
    assert depth[np.flatnonzero(seated)[-1]] >= profile.d_full - 1e-3
    fz = demo.wrench[:, 2]
    push = move_samples(setup, demo, "push")
    before = push & (depth < plan.latch_depth - 1e-3)
    i_peak = np.flatnonzero(before)[np.argmin(fz[before])]
    f_peak = fz[i_peak]
    assert f_peak < -0.8 * profile.peak_force  # pushing into the socket: f_z < 0
    # The drop: past the peak, before the stop, the resistance falls below half the peak.
    after = (np.arange(len(fz)) > i_peak) & (depth > depth[i_peak]) & \
        (depth < profile.d_full - 1e-3)
    assert np.any(after) and np.max(fz[after]) > 0.5 * f_peak


def test_recorded_demonstration_round_trips(peg_run, tmp_path):
    _, demo = peg_run
    back = load_npz(save_npz(demo, tmp_path / "peg.npz"))
    for name in ("t", "q", "v", "tcp_pose", "wrench"):
        np.testing.assert_array_equal(getattr(back, name), getattr(demo, name))
    assert back.metadata == demo.metadata
    assert back.metadata["sample_rate_hz"] >= 100.0
    assert np.all(np.diff(back.t) == pytest.approx(1.0 / back.metadata["sample_rate_hz"]))
    for name, a in demo.channels.items():
        np.testing.assert_array_equal(back.channels[name], a)


def test_same_seed_reproduces_the_demonstration(peg_run):
    _, demo = peg_run
    again = run_teaching(build_teaching_diagram("peg-in-hole", seed=0))
    assert again.num_samples == demo.num_samples
    np.testing.assert_array_equal(again.q, demo.q)
    np.testing.assert_array_equal(again.wrench, demo.wrench)
