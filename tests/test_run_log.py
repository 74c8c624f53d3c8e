"""RunLog: which samples belong to the task's own MPs."""

import numpy as np

from mpic_drake.execution.run_log import RunLog


def _log(reaction, task_state):
    n = len(reaction)
    z = np.zeros((n, 7))
    return RunLog(t=0.01 * np.arange(n), q=z, v=z, tcp_pose=z, elbow=z[:, :3], wrench=z[:, :6],
                  progress=z[:, :3], insertion_depth=np.zeros(n), solve_ms=np.zeros(n),
                  iterations=np.zeros(n), reaction=list(reaction), task_state=list(task_state))


def test_nominal_excludes_reactions_the_sample_after_them_and_the_end():
    log = _log(["", "", "spiral", "spiral", "", "", ""],
               ["running"] * 6 + ["succeeded"])
    # Sample 4 still carries the reaction's progress (the MPC takes the event up a cycle
    # later); sample 6 is after the task ended.
    np.testing.assert_array_equal(log.nominal(), [1, 1, 0, 0, 0, 1, 0])


def test_nominal_without_task_status_is_every_sample():
    log = _log([], [])
    log.t = np.arange(3.0)
    assert log.nominal().tolist() == [True, True, True]
