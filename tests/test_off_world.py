"""Closed loop off the demonstrated world (the controller is not told): a board moved by 3 mm,
whose hole the slide misses and the search finds, and a board lowered by 2 cm, under which the
force-controlled slide finds no surface. Both end safely: the moved board inserted, the lowered
one in a named error, never in a success."""

import numpy as np
import pytest

from mpic_drake.execution.closed_loop import RunOptions
from mpic_drake.execution.showcases import execute_showcase, teach_and_train
from mpic_drake.station.build import StationConfig
from mpic_drake.station.config import PoseConfig


@pytest.fixture(scope="module")
def peg():
    return teach_and_train("peg-in-hole")


def _reasons(report):
    return [e["reason"] for e in report["events"]]


@pytest.fixture(scope="module")
def moved_board_run(peg):
    report, log, _ = execute_showcase(peg, RunOptions(progress_bar=False,
                                                      board_offset=(0.0, 0.003, 0.0)))
    return report, log


def test_a_hole_3_mm_away_is_searched_found_and_the_peg_inserted_there(moved_board_run):
    report, log = moved_board_run
    reasons = _reasons(report)
    assert any("span ended without a threshold met -> spiral" in r for r in reasons), reasons
    found = next(r for r in reasons if "found (TCP dropped" in r)
    assert "MP 'insert' starts" in found and "MPs from 'insert' on moved by" in found
    # The search found the peg above the insertion's demonstrated start: the insertion starts
    # at the peg and joins its path (an entry blend), instead of stepping down into the edge.
    assert "MP 'insert' starts at the TCP" in found
    assert report["task_state"] == "succeeded" and report["commanded_finite"]
    assert report["insertion_depth_m"] >= report["insertion_target_m"]
    # The peg went in where the hole is: 3 mm from the demonstrated y, within the clearance.
    assert log.tcp_pose[-1, 1] == pytest.approx(0.003, abs=0.0005)
    # The report compares the insertion with the reference it followed, the relocated one
    # (against the demonstrated path its RMSE would be about 2.8 mm).
    insert = next(mp for mp in report["mps"] if mp["name"] == "insert")
    assert insert["pos_rmse_m"] < 0.001


def test_a_hole_3_mm_away_ends_in_a_safe_success(moved_board_run):
    report, _ = moved_board_run
    assert report["safe"] and report["force_bound_ratio_max"] <= 1.1
    assert report["success"], report["task_reason"]


def test_a_slide_without_its_surface_fails_with_a_named_error_and_never_succeeds(peg):
    lowered = StationConfig(tool="peg", board_pose=PoseConfig(translation=[0.6, 0.0, -0.02]))
    report, log, loop = execute_showcase(peg, RunOptions(progress_bar=False), lowered)
    assert not report["success"] and report["task_state"] == "failed"
    reasons = _reasons(report)
    fired = next(r for r in reasons if "no contact:" in r)
    assert fired.startswith("MP 'slide': no contact") and fired.endswith("-> retreat_up")
    assert "lifted by 0.03 m" in report["task_reason"]
    assert report["safe"] and report["commanded_finite"]
    # It stopped within the window, not 2 cm down through free air: the TCP never went more
    # than 5 mm (and a few mm of braking) below the lowest point of the slide's reference.
    slide = np.array([m == 2 for m in log.active_mp])
    reference = loop.reference.reference_for(loop.goal).evaluate(np.linspace(0.5, 0.7, 201))
    assert log.tcp_pose[slide, 2].min() > reference.p[:, 2].min() - 0.008
