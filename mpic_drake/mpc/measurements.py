"""The controller's check of its measurements: a non-finite or stale one is a fault, never a
number (docs/architecture.md §4.3, the safety of the MPIC-PF controller).

Each cycle :meth:`MeasurementMonitor.check` judges the robot state and the wrench estimate the
OCP's initial state ``z = [q, q_d, F, s, sdot]`` is built from. While it reports a fault the
controller holds (the last commanded ``q_d``, zero ``qdot_d``, progress frozen); it resumes once
the measurements have been valid for ``resume_s``. The monitor's memory is one immutable
:class:`MonitorState` the controller keeps in its Context.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: The stale time (s) of a live wrench estimate (the station's F/T sensor or momentum observer).
STALE_S = 0.05

#: Slack (s) on the monitor's times, so that n periods of 0.01 s count as n * 0.01 s.
TIME_SLACK = 1e-9

ROBOT_STATE_NOT_FINITE = "robot state not finite"
WRENCH_NOT_FINITE = "wrench estimate not finite"
WRENCH_STALE = "wrench estimate stale (bitwise unchanged while moving)"


@dataclass(frozen=True)
class MonitorState:
    """What the monitor remembers from one cycle to the next.

    Attributes:
        wrench: the last cycle's wrench estimate (None before the first).
        unchanged_since: since when the estimate has been bitwise unchanged while the arm was
            commanded to move (s).
        fault: the fault the controller holds on ("" when none).
        valid_since: during a fault, since when the measurements have been valid again (None:
            not valid now).
    """

    wrench: np.ndarray | None = None
    unchanged_since: float = 0.0
    fault: str = ""
    valid_since: float | None = None


@dataclass(frozen=True)
class MeasurementMonitor:
    """Judges the measurements of each controller cycle.

    Faults:

    * a non-finite entry of the robot state ``[q, v]`` or of the wrench estimate;
    * a stale wrench estimate: bitwise the same value over ``stale_s`` of cycles in which the
      arm was commanded to move (``max |qdot_d| > moving_speed``). A live estimate changes
      every cycle while the arm moves (the tool's dynamics and orientation enter the F/T
      reading and the momentum observer's residual, and a real sensor has noise), but a
      noise-free simulated estimate at rest in free air may settle to a constant; so a still
      arm never makes the estimate stale. Once stale, it is stale until the value changes.

    Args:
        resume_s: after a fault, how long the measurements must be valid again before the
            controller resumes (s; 0: at the first valid cycle).
        stale_s: how long an unchanged estimate may last while moving (s; None: never stale).
        moving_speed: the commanded joint speed (rad/s) above which the arm counts as moving.
    """

    resume_s: float = 0.03
    stale_s: float | None = STALE_S
    moving_speed: float = 1e-3

    def __post_init__(self):
        if not self.resume_s >= 0:
            raise ValueError(f"MpicPfController: resume_s must be >= 0, got "
                             f"{float(self.resume_s)}")
        if self.stale_s is not None and not self.stale_s > 0:
            raise ValueError(f"MpicPfController: stale_s must be > 0 or None, got "
                             f"{float(self.stale_s)}")

    def check(self, state: MonitorState, t: float, robot_state: np.ndarray,
              wrench: np.ndarray, moving: bool) -> tuple[MonitorState, str]:
        """One cycle's verdict.

        Args:
            state: the monitor's state after the last cycle.
            t: time (s).
            robot_state: (14,) measured ``[q, v]``.
            wrench: (6,) wrench estimate.
            moving: whether the last cycle commanded a motion (see ``moving_speed``).

        Returns:
            (the new state, the fault the controller must hold on: "" when none).
        """
        wrench = np.array(wrench, dtype=float)
        same = state.wrench is not None and np.array_equal(wrench, state.wrench)
        stale_now = state.fault == WRENCH_STALE
        since = state.unchanged_since if same and (moving or stale_now) else t
        if not np.all(np.isfinite(robot_state)):
            problem = ROBOT_STATE_NOT_FINITE
        elif not np.all(np.isfinite(wrench)):
            problem = WRENCH_NOT_FINITE
        elif (self.stale_s is not None and same
              and (stale_now or t - since >= self.stale_s - TIME_SLACK)):
            problem = WRENCH_STALE
        else:
            problem = ""
        if problem:
            return MonitorState(wrench, since, problem, None), problem
        if not state.fault:
            return MonitorState(wrench, since), ""
        valid_since = t if state.valid_since is None else state.valid_since
        if t - valid_since >= self.resume_s - TIME_SLACK:
            return MonitorState(wrench, since), ""
        return MonitorState(wrench, since, state.fault, valid_since), state.fault
