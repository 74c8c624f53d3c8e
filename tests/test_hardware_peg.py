"""Peg-in-hole over LCM against the simulated driver, in process (``memq://``: the driver in
the run's Diagram, both sides on one clock), next to the direct run of the same trained task.

The link delays the loop by two 1 kHz ticks (a status reaches the MPC a tick after the driver
sent it, a command reaches the driver's PD a tick after the MPC's ramp had it), and its wrench
is Franka's kind of estimate (the momentum observer's external torque, a first-order filter
10 ms behind the contact) rather than the F/T sensor's (3.7 ms). Uncompensated, the slide's
force loop, already close to its stability limit, turns into a limit cycle with impacts (a
true peak of 33.6 N, over the slide's bound). The controller predicts its initial state over
the link's delay (``PandaLcmConfig.loop_delay_s``) and its wrench over the estimator's lag on
top (``wrench_delay_s``) with its own model and the commands it sent meanwhile
(``MpicPfController(measurement_delay, wrench_delay)``, docs/architecture.md §2.1); the run
over LCM then succeeds safely with the direct run's positions, insertion and forces.
"""

import pytest

from mpic_drake.execution.closed_loop import RunOptions
from mpic_drake.execution.showcases import execute_showcase, teach_and_train
from mpic_drake.station.build import StationConfig


@pytest.fixture(scope="module")
def peg():
    return teach_and_train("peg-in-hole")


@pytest.fixture(scope="module")
def runs(peg):
    direct, _, _ = execute_showcase(peg, RunOptions(progress_bar=False))
    over_lcm, log, loop = execute_showcase(peg, RunOptions(progress_bar=False, lcm="memq://"))
    return direct, over_lcm, loop.driver.statistics(loop.logger.context)


@pytest.fixture(scope="module")
def direct_observer(peg):
    """The direct run with the wrench over LCM's kind of estimate: the momentum observer."""
    config = StationConfig(tool=peg.spec.tool)
    config.estimator.kind = "momentum_observer"
    report, _, _ = execute_showcase(peg, RunOptions(progress_bar=False), config)
    return report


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


def test_peg_in_hole_over_lcm_succeeds_safely(runs):
    _, over_lcm, _ = runs
    assert over_lcm["success"] and over_lcm["safe"], over_lcm["force_bound_excess_N"]


def test_peg_in_hole_over_lcm_force_within_10_percent_of_the_direct_run(runs, direct_observer):
    direct, over_lcm, _ = runs
    # Like for like: the direct run with the same kind of wrench estimate (the link's delay is
    # what differs). Over LCM the true peak is the driver's simulated contact force.
    slide = _mp(over_lcm, "slide")["force_rmse_N"]
    assert slide <= 1.1 * _mp(direct_observer, "slide")["force_rmse_N"]
    assert over_lcm["max_contact_force_N"] <= 1.1 * direct_observer["max_contact_force_N"]
    # Next to the showcase's F/T estimate (a 3.7 ms filter, the observer's is 10 ms): the
    # true peak within 10 %, the slide's RMSE of the estimate within 20 % (docs §2.1).
    assert over_lcm["max_contact_force_N"] <= 1.1 * direct["max_contact_force_N"]
    assert slide <= 1.2 * _mp(direct, "slide")["force_rmse_N"]


def test_over_lcm_the_speed_guard_stays_off_the_position_only_link(runs):
    # A position-only driver turns the guard's per-millisecond q_d step into a velocity
    # (mpic_drake.execution.closed_loop.uses_speed_guard): the run over LCM has no guard.
    direct, over_lcm, _ = runs
    assert direct["speed_guard"]["on"] and not over_lcm["speed_guard"]["on"]
