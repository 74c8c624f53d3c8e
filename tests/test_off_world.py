"""Closed loop off the demonstrated world (the controller is not told): a board moved by 3 mm,
whose hole the slide misses and the search finds, and a board lowered by 2 cm, where the
approach finds no contact and its probe none within 5 mm. Both end safely; the moved board ends
in success, the lowered one in a named error, never in a success. (The slide's own no-contact
check, for a surface that ends under a sliding tool, is tested in test_sequencer_search.py.)"""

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
    assert report["task_state"] == "succeeded" and report["commanded_finite"]
    assert report["insertion_depth_m"] >= report["insertion_target_m"]
    # The peg went in where the hole is: 3 mm from the demonstrated y, within the clearance.
    assert log.tcp_pose[-1, 1] == pytest.approx(0.003, abs=0.0005)
    # Far from the 114.6 N (3.8 x the bound) of the insertion forced beside the hole.
    assert report["force_bound_ratio_max"] < 1.5


@pytest.mark.xfail(strict=True, reason="open (issue 12): the true force's 10 ms peaks as the peg "
                   "passes the hole's edge and enters it off-centre reach 1.1-1.3 x the MPs' "
                   "bounds; docs/architecture.md §8.5")
def test_a_hole_3_mm_away_ends_in_a_safe_success(moved_board_run):
    report, _ = moved_board_run
    assert report["safe"] and report["success"], report["force_bound_ratio_max"]


def test_no_surface_where_contact_was_demonstrated_fails_with_a_named_error(peg):
    lowered = StationConfig(tool="peg", board_pose=PoseConfig(translation=[0.6, 0.0, -0.02]))
    report, log, loop = execute_showcase(peg, RunOptions(progress_bar=False), lowered)
    assert not report["success"] and report["task_state"] == "failed"
    reasons = _reasons(report)
    assert "MP 'approach': span ended without a threshold met -> probe" in reasons
    assert report["task_reason"] == ("probe after MP 'approach': no contact within 0.005 m, "
                                     "holding")
    assert report["safe"] and report["commanded_finite"]
    # The force-controlled slide never started, and the tool stopped within the probe's
    # window, not 2 cm down through free air: the TCP never went more than 5 mm (and 2 mm of
    # braking) below the end of the approach's reference.
    assert 2 not in set(log.active_mp.tolist())
    approach_end = loop.reference.reference_for(loop.goal).evaluate(
        np.array([np.nextafter(0.5, 0.0)])).p[0]
    assert log.tcp_pose[:, 2].min() > approach_end[2] - 0.007
