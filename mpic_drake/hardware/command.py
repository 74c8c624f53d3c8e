"""The controller's edge to the robot: position commands over LCM, with the safety rules.

:class:`SafePandaCommandSender` turns the controller's ``desired_state`` into
``lcmt_panda_command`` messages at 1 kHz and keeps these rules (issue 15):

* no command before a first valid status;
* the first command is the measured position;
* every command inside the joint limits (less a margin) and at most a velocity limit's step
  from the previous one, so a jump of ``q_d`` (a first ``q_d`` away from the robot, a new MP)
  becomes a ramp; a ``q_d`` that is not finite holds the last command;
* a status older than ``status_timeout_s`` (wall clock) stops commanding for good and raises
  ``status_fault``;
* :meth:`SafePandaCommandSender.hold_and_stop` (Ctrl-C, the end of a run) sends the last
  command a little longer, then stops.

Drake's ``PandaCommandSender`` writes ``utime = context time × 1e6``, which the driver drops as
expired unless the context's time is the wall clock; this sender stamps the wall clock itself,
so a run's context time can start at 0. It publishes directly on the ``DrakeLcm`` from a
periodic publish event (the event at ``t + h`` sends the command that the update at ``t``
computed), which lets it send nothing at all while it must not command. Since the command goes
out at ``t + h``, the update evaluates the controller's ramp there, ``q_d + h qdot_d``
(between its updates the MPC's ``q_d`` moves at ``qdot_d``, docs/architecture.md §2): the
robot then gets at ``t + h`` the ``q_d`` the simulated station's PD would have had.

The status's age is counted from when this system first saw it (its ``utime`` changed), on
the wall clock. A controller that was itself held up (a tick more than half the timeout after
the previous one: a long MPC solve in the same thread) does not count that gap against the
robot; it decides at the next tick, once the statuses queued meanwhile have been handled. That
grace covers one tick: after two held-up ticks in a row the age counts again.
"""

from __future__ import annotations

import time

import numpy as np
from drake import lcmt_panda_status
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem

from mpic_drake.hardware.config import PandaLcmConfig
from mpic_drake.hardware.franka import is_valid_status, position_command, wall_utime
from mpic_drake.messages import PORT_DESIRED_STATE
from mpic_drake.robot import panda_params as pp

PORT_PANDA_STATUS = "panda_status"
PORT_COMMANDING = "commanding"
PORT_STATUS_FAULT = "status_fault"
PORT_COMMANDED_POSITION = "commanded_position"

# The sender's modes (its ``mode`` state).
WAITING, COMMANDING, STATUS_FAULT, STOPPED = 0.0, 1.0, 2.0, 3.0


class SafePandaCommandSender(LeafSystem):
    """Position commands at 1 kHz from ``desired_state``, inside the limits, only on fresh status.

    Input ports:
        desired_state: (14,) [q_d, qdot_d] of the controller (only q_d is sent).
        panda_status: the latest ``lcmt_panda_status`` (a Python-serialized
            LcmSubscriberSystem's output).
    Output ports:
        commanding: (1,) 1 while commands are sent.
        status_fault: (1,) 1 once a stale status has stopped commanding.
        commanded_position: (7,) the last command (the measured position before the first).

    State (discrete, updated every ``config.command_period_s``): the command (7), the mode
    (waiting, commanding, status fault, stopped), the last status's ``utime`` and the wall time
    it was seen (s), the wall time of the previous tick (s) and whether it was held up. The
    number of commands
    published (:attr:`commands_published`) is a diagnostic of the object, not of a Context.

    Args:
        lcm: the DrakeLcm to publish on.
        config: channels, period, timeout and limits.
        q_min, q_max, v_max: (7,) limits (default robot/panda_params.py).
    """

    def __init__(self, lcm, config: PandaLcmConfig, q_min=None, q_max=None, v_max=None):
        super().__init__()
        n = pp.NUM_JOINTS
        self._lcm = lcm
        self._config = config
        self._h = float(config.command_period_s)
        margin = float(config.joint_limit_margin_rad)
        self._q_lo = np.asarray(pp.Q_MIN if q_min is None else q_min, dtype=float) + margin
        self._q_hi = np.asarray(pp.Q_MAX if q_max is None else q_max, dtype=float) - margin
        if np.any(self._q_lo >= self._q_hi):
            raise ValueError("SafePandaCommandSender: the joint limit margin leaves no range")
        v = np.asarray(pp.V_MAX if v_max is None else v_max, dtype=float)
        self._dq_max = config.velocity_scale * v * self._h
        self._timeout = float(config.status_timeout_s)

        self._desired = self.DeclareVectorInputPort(PORT_DESIRED_STATE, 2 * n)
        self._status = self.DeclareAbstractInputPort(
            PORT_PANDA_STATUS, AbstractValue.Make(lcmt_panda_status()))
        self._q_cmd = self.DeclareDiscreteState(n)
        self._mode = self.DeclareDiscreteState(BasicVector([WAITING]))
        self._seen = self.DeclareDiscreteState(2)  # [status utime, wall time it was seen]
        # [wall time of the previous tick (0: none), 1 if that tick was held up]
        self._tick = self.DeclareDiscreteState(2)
        self.commands_published = 0
        self.DeclarePeriodicDiscreteUpdateEvent(self._h, 0.0, self._update)
        self.DeclarePeriodicPublishEvent(self._h, 0.0, self._publish)
        self.DeclareVectorOutputPort(PORT_COMMANDING, 1, self._calc_commanding,
                                     prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort(PORT_STATUS_FAULT, 1, self._calc_fault,
                                     prerequisites_of_calc={self.xd_ticket()})
        self.DeclareStateOutputPort(PORT_COMMANDED_POSITION, self._q_cmd)

    # -- reading the Context ---------------------------------------------------------------------

    def mode(self, context) -> float:
        """The mode in ``context`` (this system's): WAITING, COMMANDING, STATUS_FAULT, STOPPED."""
        return float(context.get_discrete_state(self._mode).value()[0])

    def _calc_commanding(self, context, output):
        output.SetFromVector([1.0 if self.mode(context) == COMMANDING else 0.0])

    def _calc_fault(self, context, output):
        output.SetFromVector([1.0 if self.mode(context) == STATUS_FAULT else 0.0])

    # -- the rules -------------------------------------------------------------------------------

    def limited_step(self, q_cmd: np.ndarray, q_d: np.ndarray) -> np.ndarray:
        """The next command from ``q_cmd`` towards ``q_d``: ``q_d`` clipped into the joint
        limits, then the step clipped to the velocity limit; ``q_cmd`` itself for a ``q_d``
        that is not finite."""
        if not np.all(np.isfinite(q_d)):
            return q_cmd
        target = np.clip(q_d, self._q_lo, self._q_hi)
        return np.clip(q_cmd + np.clip(target - q_cmd, -self._dq_max, self._dq_max),
                       self._q_lo, self._q_hi)

    def _update(self, context, discrete_state):
        now = time.time()
        mode = self.mode(context)
        utime_seen, wall_seen = context.get_discrete_state(self._seen).value()
        previous_tick, previous_held_up = context.get_discrete_state(self._tick).value()
        held_up = previous_tick > 0 and now - previous_tick > 0.5 * self._timeout
        discrete_state.get_mutable_vector(self._tick).SetFromVector([now, float(held_up)])
        if mode in (STATUS_FAULT, STOPPED):
            return
        msg = self._status.Eval(context)
        fresh = is_valid_status(msg) and msg.utime != utime_seen
        if fresh:
            utime_seen, wall_seen = float(msg.utime), now
            discrete_state.get_mutable_vector(self._seen).SetFromVector([utime_seen, wall_seen])
        if mode == WAITING:
            if fresh:  # the first command is the measured position (inside the limits)
                q = np.clip(np.asarray(msg.joint_position, dtype=float), self._q_lo, self._q_hi)
                discrete_state.get_mutable_vector(self._q_cmd).SetFromVector(q)
                discrete_state.get_mutable_vector(self._mode).SetFromVector([COMMANDING])
            return
        grace = held_up and previous_held_up < 0.5
        if not fresh and not grace and now - wall_seen > self._timeout:
            discrete_state.get_mutable_vector(self._mode).SetFromVector([STATUS_FAULT])
            return
        q_cmd = context.get_discrete_state(self._q_cmd).value()
        # The command goes out at t + h: the controller's ramp q_d + h qdot_d at that time.
        x_d = self._desired.Eval(context)
        q_d = x_d[:pp.NUM_JOINTS] + self._h * x_d[pp.NUM_JOINTS:]
        discrete_state.get_mutable_vector(self._q_cmd).SetFromVector(
            self.limited_step(q_cmd, q_d))

    def _publish(self, context):
        if self.mode(context) != COMMANDING:
            return
        self._send(context.get_discrete_state(self._q_cmd).value())

    def _send(self, q: np.ndarray) -> None:
        self._lcm.Publish(self._config.command_channel,
                          position_command(q, wall_utime()).encode())
        self.commands_published += 1

    # -- stopping --------------------------------------------------------------------------------

    def hold_and_stop(self, context, hold_s: float | None = None) -> None:
        """Sends the last command for ``hold_s`` (default ``config.hold_s``) at the command rate
        if commanding, then stops commanding in ``context`` (this system's, mutable) for good.

        Called on Ctrl-C and at the end of a run: the robot holds where it was commanded last,
        and the driver, without new commands, ends its motion (drake-franka-driver drops the
        last command once it has expired).
        """
        hold_s = self._config.hold_s if hold_s is None else float(hold_s)
        if self.mode(context) == COMMANDING:
            q = np.array(context.get_discrete_state(self._q_cmd).value())
            end = time.monotonic() + hold_s
            while time.monotonic() < end:
                self._send(q)
                time.sleep(self._h)
        context.SetDiscreteState(int(self._mode), [STOPPED])
