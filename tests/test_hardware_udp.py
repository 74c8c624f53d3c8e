"""Two processes over UDP multicast on the loopback: ``mpic-drake sim-driver`` in one, the
controller over LCM in this one (``RunOptions.lcm``). Skipped, never failed, where loopback
multicast is unavailable (probed first with a publish and a subscribe)."""

import os
import signal
import subprocess
import sys
import time

import pytest
from pydrake.lcm import DrakeLcm

from mpic_drake.execution.closed_loop import RunOptions
from mpic_drake.execution.showcases import execute_showcase, teach_and_train

# A port of its own, so that the test never talks to a driver someone runs on LCM's default.
URL = "udpm://239.255.76.67:7613?ttl=0"


def _multicast_works() -> bool:
    """Whether a message published on URL comes back to a subscriber in this process."""
    try:
        lcm = DrakeLcm(URL)
    except Exception:  # no multicast route, no loopback multicast: DrakeLcm throws
        return False
    got = []
    lcm.Subscribe("MPIC_DRAKE_PROBE", got.append)
    for _ in range(20):
        lcm.Publish("MPIC_DRAKE_PROBE", b"probe")
        lcm.HandleSubscriptions(50)
        if got:
            return True
    return False


pytestmark = pytest.mark.skipif(not _multicast_works(),
                                reason=f"UDP multicast on the loopback ({URL}) is unavailable")


@pytest.fixture(scope="module")
def peg():
    return teach_and_train("peg-in-hole")


def test_sim_driver_and_the_controller_in_two_processes_complete_the_first_mp(peg):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    driver = subprocess.Popen(
        [sys.executable, "-m", "mpic_drake.cli", "sim-driver", "--lcm", URL,
         "--showcase", "peg-in-hole", "--duration", "60"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env)
    try:
        # The controller waits for the driver's first status (up to 5 s, PandaLcmConfig).
        time.sleep(1.0)
        report, log, loop = execute_showcase(
            peg, RunOptions(progress_bar=False, lcm=URL, max_sim_time=3.0))
    finally:
        driver.send_signal(signal.SIGINT)
        out, _ = driver.communicate(timeout=30)
    print(out)
    assert driver.returncode == 0, out
    assert "commands taken" in out and ", expired 0, refused 0" in out, out
    assert not report["interrupted"] and report["commanded_finite"]
    assert report["contact_force_source"] == "estimate"  # no truth from a robot
    first = report["mps"][0]
    assert first["name"] == "move_to_start" and first["succeeded"], report["events"]
    assert report["joint_limit_margin_rad"] > 0.0
