"""End to end: the 3.5 mm snap assembly of paper §III-A taught, trained and executed.

The plug's run to its stop after the detent gives is sensitive to the contact's details: with a
rounded pin tip the nominal run at the earlier 15 mm/s bound met its stop with 1.54 times the
force bound (docs/architecture.md §8.4, "The 3.5 mm plug at 10 mm/s"). This run checks the
outcome a user of ``mpic-drake demo snap-audio`` is promised: the plug seated, safely.
"""

import pytest

from mpic_drake.execution.closed_loop import RunOptions
from mpic_drake.execution.showcases import run_showcase


@pytest.fixture(scope="module")
def audio_run():
    report, _, _ = run_showcase("snap-audio", RunOptions(progress_bar=False))
    return report


def test_the_audio_plug_is_seated(audio_run):
    assert audio_run["success"], audio_run["task_reason"]
    assert "threshold position z - goal z" in audio_run["task_reason"]  # seated, not timed out
    assert audio_run["insertion_depth_m"] >= 0.0135  # of the 14 mm to the stop


def test_the_audio_plug_stays_within_its_force_bound(audio_run):
    """Judged on the plant's true contact force, per world axis against the running MP's
    bound: at most 1.1 times (the sweep's safety criterion)."""
    assert audio_run["contact_force_source"] == "plant"
    assert audio_run["safe"]
    assert audio_run["force_bound_ratio_max"] <= 1.1, audio_run["force_bound_ratio_at"]
    assert audio_run["commanded_finite"]


def test_a_socket_moved_with_the_board_is_searched_for_and_the_plug_seated():
    """The board 2 mm off in -x and +y, the controller not told: the plug stands on the board's
    face, the socket search finds the socket and relocates the insertion, and the plug is
    seated within its force bound (docs/architecture.md §8.4)."""
    report, _, _ = run_showcase("snap-audio", RunOptions(progress_bar=False,
                                                         board_offset=(-0.002, 0.002, 0.0)))
    reasons = [e["reason"] for e in report["events"]]
    assert any("spiral after MP 'insert': found" in r and "moved by" in r for r in reasons), \
        reasons
    assert report["success"] and report["safe"], report["task_reason"]
    assert report["insertion_depth_m"] >= 0.0135
    assert report["force_bound_ratio_max"] <= 1.1
