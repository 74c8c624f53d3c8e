"""Peg-in-hole over LCM against the simulated driver, in process (``memq://``: the driver in
the run's Diagram, both sides on one clock), next to the direct run of the same trained task.

The link adds a tick of delay to the measurements (a status reaches the MPC a tick after the
driver sent it; the command side is compensated by sending the MPC's ramp for the time the
command goes out), and its wrench is Franka's kind of estimate (the momentum observer's
external torque) rather than the F/T sensor's. The task completes and the positions and the
insertion match the direct run; the force-controlled slide does not. The direct run with one
tick of delay in its command path alone doubles the slide's force RMSE (0.9 -> 1.9 N) and its
true peak (13.6 -> 26.4 N); over LCM the true peak exceeds the slide's bound (docs/
architecture.md §2.1), so the safe success and the force comparison are expected failures
until the controller accounts for the link's delay.
"""

import pytest

from mpic_drake.execution.closed_loop import RunOptions
from mpic_drake.execution.showcases import execute_showcase, teach_and_train


@pytest.fixture(scope="module")
def runs():
    peg = teach_and_train("peg-in-hole")
    direct, _, _ = execute_showcase(peg, RunOptions(progress_bar=False))
    over_lcm, log, loop = execute_showcase(peg, RunOptions(progress_bar=False, lcm="memq://"))
    return direct, over_lcm, loop.driver.statistics(loop.logger.context)


def _mp(report, name):
    return next(mp for mp in report["mps"] if mp["name"] == name)


def test_peg_in_hole_over_lcm_completes_the_task(runs):
    direct, over_lcm, stats = runs
    assert direct["success"], direct["task_reason"]
    assert over_lcm["task_state"] == "succeeded", (over_lcm["task_reason"], over_lcm["events"])
    assert over_lcm["insertion_depth_m"] >= over_lcm["insertion_target_m"]
    # The in-process driver's simulated world gives the report its true contact force.
    assert over_lcm["contact_force_source"] == "plant"
    assert over_lcm["commanded_finite"] and over_lcm["joint_limit_margin_rad"] > 0.0
    assert stats["expired"] == 0 and stats["refused"] == 0
    assert stats["taken"] >= 0.99 * over_lcm["sim_time_s"] * 1000  # a command every tick


def test_peg_in_hole_over_lcm_positions_within_10_percent_of_the_direct_run(runs):
    direct, over_lcm, _ = runs
    assert over_lcm["insertion_depth_m"] == pytest.approx(direct["insertion_depth_m"], rel=0.1)
    for name in ("approach", "slide", "insert"):
        # No worse than the direct run by more than 10 % (or 0.1 mm: the figures are
        # sub-millimetre, 0.2-0.5 mm).
        ours, theirs = _mp(over_lcm, name)["pos_rmse_m"], _mp(direct, name)["pos_rmse_m"]
        assert ours <= max(1.1 * theirs, theirs + 1e-4), (name, ours, theirs)


@pytest.mark.xfail(strict=True, reason="the force loop does not tolerate the link's tick of "
                                       "delay (module docstring)")
def test_peg_in_hole_over_lcm_succeeds_safely(runs):
    _, over_lcm, _ = runs
    assert over_lcm["success"] and over_lcm["safe"], over_lcm["force_bound_excess_N"]


@pytest.mark.xfail(strict=True, reason="the force loop does not tolerate the link's tick of "
                                       "delay (module docstring)")
def test_peg_in_hole_over_lcm_force_within_10_percent_of_the_direct_run(runs):
    direct, over_lcm, _ = runs
    assert _mp(over_lcm, "slide")["force_rmse_N"] <= 1.1 * _mp(direct, "slide")["force_rmse_N"]
    assert over_lcm["max_contact_force_N"] <= 1.1 * direct["max_contact_force_N"]
