"""A simulated Panda driver: the simulated station served over LCM the way drake-franka-driver
serves a Panda (``mpic-drake sim-driver``; docs/architecture.md §2.1).

::

    LcmSubscriberSystem --lcmt_panda_command--> SimulatedCommandReceiver --desired_state-->
        station (PD with gravity compensation by the "robot", plant, estimator)
        --robot_state, commanded_torque, external_torque--> SimulatedStatusSender --> LCM

What it keeps of the driver (RobotLocomotion/drake-franka-driver, BSD-3):

* position mode only: a command whose ``control_mode_expected`` is not exactly position, that
  carries velocities or torques, or a position that is not finite, is refused (counted; the
  real driver stops);
* a command whose ``utime`` is further than ``expire_sec`` from the wall clock is dropped
  (counted), and the robot stays at the last command taken;
* statuses at 1 kHz on the status channel, ``utime`` on the wall clock, ``robot_utime`` the
  simulated time; ``joint_torque_external`` in Franka's sign
  (:func:`~mpic_drake.hardware.franka.external_torque_to_franka`) from the station's momentum
  observer, which therefore always runs here (``estimator.kind = momentum_observer``);
* without a command (before the first, or after commands stop) the robot holds where it was
  commanded last (at first, where it stands).

The position command goes to the station's PD as ``q_d``; ``qdot_d`` is the difference of two
commands on consecutive driver ticks over the tick (0 when a tick brings no new command), as
the controller ramps ``q_d`` with ``qdot_d`` between its updates. Franka's own rate limiter and
30 Hz low-pass of position commands are not modelled.

Optionally the station's filtered F/T estimate (``ft_wrench``, this project's wrench
convention) is published as ``lcmt_force_torque`` on ``config.ft_channel``.
"""

from __future__ import annotations

import copy
import math
import signal
import sys
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
from drake import lcmt_force_torque, lcmt_panda_command, lcmt_panda_status
from pydrake.common.value import AbstractValue
from pydrake.lcm import DrakeLcm
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.lcm import LcmInterfaceSystem, LcmSubscriberSystem

from mpic_drake.hardware.config import PandaLcmConfig
from mpic_drake.hardware.franka import (
    CONTROL_MODE_POSITION,
    command_error,
    external_torque_to_franka,
    wall_utime,
)
from mpic_drake.hardware.sensing import PORT_EXTERNAL_TORQUE
from mpic_drake.messages import PORT_DESIRED_STATE, PORT_ROBOT_STATE
from mpic_drake.robot import panda_params as pp
from mpic_drake.station.build import Station, StationConfig, make_station
from mpic_drake.station.estimator import PORT_FT_WRENCH
from mpic_drake.station.pd_controller import PORT_COMMANDED_TORQUE

#: drake-franka-driver's default ``--expire_sec``.
DEFAULT_EXPIRE_SEC = 0.1

PORT_PANDA_COMMAND = "panda_command"


class SimulatedCommandReceiver(LeafSystem):
    """The driver's side of the commands: position commands in, the station's ``desired_state``
    out.

    Input ports:
        panda_command: ``lcmt_panda_command`` (Python-serialized subscriber's output).
        robot_state: (14,) the simulated robot's [q, v] (the hold position at the start).
    Output ports:
        desired_state: (14,) [q_d, qdot_d] for the station's PD.

    State (discrete, updated every ``period``): the command taken last (7), the last command's
    ``utime``, and the counts of commands taken, expired and refused, the sum and the maximum
    of the taken commands' latency (wall clock at the tick less their ``utime``, s).

    Timing. ``desired_state`` is a function of the message and the state: a command that
    arrived (the subscriber's update, at the start of a tick) drives the PD over that same tick,
    as the real driver hands a command to libfranka in the tick it polled it; the tick's update
    then records it. Without a new command the output is the last command with zero velocity.

    Args:
        expire_sec: a command older than this (wall clock, s) is dropped.
        period: the driver's tick (s).
    """

    def __init__(self, expire_sec: float = DEFAULT_EXPIRE_SEC, period: float = 1e-3):
        super().__init__()
        n = pp.NUM_JOINTS
        if not expire_sec > 0 or not period > 0:
            raise ValueError("SimulatedCommandReceiver: expire_sec and period must be > 0")
        self._expire_us = float(expire_sec) * 1e6
        self._h = float(period)
        self._command = self.DeclareAbstractInputPort(
            PORT_PANDA_COMMAND, AbstractValue.Make(lcmt_panda_command()))
        self._state = self.DeclareVectorInputPort(PORT_ROBOT_STATE, 2 * n)
        self._q_taken = self.DeclareDiscreteState(n)
        self._utime = self.DeclareDiscreteState(1)
        self._stats = self.DeclareDiscreteState(5)  # taken, expired, refused, latency sum, max
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
        self.DeclarePeriodicDiscreteUpdateEvent(self._h, 0.0, self._update)
        self.DeclareVectorOutputPort(PORT_DESIRED_STATE, 2 * n, self._calc_desired,
                                     prerequisites_of_calc={self.xd_ticket(),
                                                            self._command.ticket(),
                                                            self.time_ticket()})
        self.last_refusal: str | None = None  # a diagnostic of the object

    def statistics(self, context) -> dict:
        """The commands taken, expired and refused, and the taken ones' mean and maximum
        latency (ms), in ``context`` (this system's)."""
        taken, expired, refused, total, peak = context.get_discrete_state(self._stats).value()
        return {"taken": int(taken), "expired": int(expired), "refused": int(refused),
                "latency_mean_ms": 1e3 * total / taken if taken else None,
                "latency_max_ms": 1e3 * peak if taken else None}

    def _initialize(self, context, discrete_state):
        discrete_state.get_mutable_vector(self._q_taken).SetFromVector(
            self._state.Eval(context)[:pp.NUM_JOINTS])

    def _new_command(self, context):
        """(the message, its verdict: None without a new one, else "taken", "expired" or the
        reason it is refused, its latency in s)."""
        msg = self._command.Eval(context)
        if msg.utime == 0 or msg.utime == context.get_discrete_state(self._utime).value()[0]:
            return msg, None, 0.0
        latency_us = wall_utime() - msg.utime
        error = command_error(msg)
        if error is not None:
            return msg, error, 0.0
        if abs(latency_us) > self._expire_us:  # the driver's test, both ways
            return msg, "expired", 0.0
        return msg, "taken", 1e-6 * latency_us

    def _calc_desired(self, context, output):
        n = pp.NUM_JOINTS
        q_taken = context.get_discrete_state(self._q_taken).value()
        msg, verdict, _ = self._new_command(context)
        if verdict == "taken":
            q_new = np.asarray(msg.joint_position, dtype=float)
            output.SetFromVector(np.concatenate([q_new, (q_new - q_taken) / self._h]))
        else:  # no new command: hold the last one
            output.SetFromVector(np.concatenate([q_taken, np.zeros(n)]))

    def _update(self, context, discrete_state):
        msg, verdict, latency = self._new_command(context)
        if verdict is None:
            return
        discrete_state.get_mutable_vector(self._utime).SetFromVector([float(msg.utime)])
        stats = np.array(context.get_discrete_state(self._stats).value())
        if verdict == "taken":
            discrete_state.get_mutable_vector(self._q_taken).SetFromVector(msg.joint_position)
            stats[0] += 1
            stats[3] += latency
            stats[4] = max(stats[4], latency)
        elif verdict == "expired":
            stats[1] += 1
        else:
            stats[2] += 1
            self.last_refusal = verdict
        discrete_state.get_mutable_vector(self._stats).SetFromVector(stats)


class SimulatedStatusSender(LeafSystem):
    """The driver's side of the status: ``lcmt_panda_status`` at every tick, on the wall clock.

    Input ports:
        robot_state: (14,) [q, v].
        desired_state: (14,) the command being tracked.
        commanded_torque: (7,) the joint torques (the PD's, gravity included).
        external_torque: (7,) the estimator's residual, Drake's sign (sent in Franka's).
        ft_wrench: (6,) optional: published on ``ft_channel`` when that is set.

    Args:
        lcm: the DrakeLcm to publish on.
        status_channel: the status channel.
        period: the tick (s).
        ft_channel: a channel for ``lcmt_force_torque``, or None.
    """

    def __init__(self, lcm, status_channel: str, period: float = 1e-3,
                 ft_channel: str | None = None):
        super().__init__()
        n = pp.NUM_JOINTS
        self._lcm = lcm
        self._channel = status_channel
        self._ft_channel = ft_channel
        self._state = self.DeclareVectorInputPort(PORT_ROBOT_STATE, 2 * n)
        self._desired = self.DeclareVectorInputPort(PORT_DESIRED_STATE, 2 * n)
        self._tau = self.DeclareVectorInputPort(PORT_COMMANDED_TORQUE, n)
        self._tau_ext = self.DeclareVectorInputPort(PORT_EXTERNAL_TORQUE, n)
        self._ft = self.DeclareVectorInputPort(PORT_FT_WRENCH, 6)
        self.DeclarePeriodicPublishEvent(period, 0.0, self._publish)

    def _publish(self, context):
        n = pp.NUM_JOINTS
        x = self._state.Eval(context)
        x_d = self._desired.Eval(context)
        tau = self._tau.Eval(context).tolist()
        msg = lcmt_panda_status()
        msg.utime = wall_utime()
        msg.num_joints = n
        msg.joint_position = x[:n].tolist()
        msg.joint_position_desired = x_d[:n].tolist()
        msg.joint_velocity = x[n:].tolist()
        msg.joint_velocity_desired = x_d[n:].tolist()
        msg.joint_acceleration_desired = [0.0] * n
        msg.joint_torque = tau
        msg.joint_torque_desired = tau
        msg.joint_torque_external = external_torque_to_franka(self._tau_ext.Eval(context))
        msg.control_command_success_rate = 1.0
        msg.robot_mode = lcmt_panda_status.kMove
        msg.robot_utime = int(round(context.get_time() * 1e6))
        msg.control_mode = CONTROL_MODE_POSITION
        self._lcm.Publish(self._channel, msg.encode())
        if self._ft_channel and self._ft.HasValue(context):
            w = self._ft.Eval(context)
            ft = lcmt_force_torque()
            ft.timestamp = msg.utime
            ft.fx, ft.fy, ft.fz, ft.tx, ft.ty, ft.tz = (float(v) for v in w)
            self._lcm.Publish(self._ft_channel, ft.encode())


@dataclass
class SimulatedDriver:
    """The simulated driver's systems in a Diagram.

    Attributes:
        station: the simulated station it serves.
        receiver: its command receiver (its :meth:`~SimulatedCommandReceiver.statistics`).
        sender: its status sender.
        station_system: the station's Diagram as added (named ``driver_station``).
    """

    station: Station
    receiver: SimulatedCommandReceiver
    sender: SimulatedStatusSender
    station_system: object

    def statistics(self, root_context) -> dict:
        """The receiver's statistics in the root Context of the Diagram holding the driver."""
        return self.receiver.statistics(self.receiver.GetMyContextFromRoot(root_context))


def driver_station_config(config: StationConfig) -> StationConfig:
    """``config`` with the momentum observer running (its residual is the status's external
    torque); the rest, the PD's gravity compensation included, as given."""
    config = copy.deepcopy(config)
    config.estimator.kind = "momentum_observer"
    config.visualize = False
    return config


def add_simulated_driver(builder: DiagramBuilder, station_config: StationConfig, lcm,
                         config: PandaLcmConfig | None = None,
                         expire_sec: float = DEFAULT_EXPIRE_SEC) -> SimulatedDriver:
    """Adds the simulated driver (module docstring) to ``builder``, without an
    ``LcmInterfaceSystem`` (the Diagram needs exactly one per DrakeLcm).

    Args:
        builder: the DiagramBuilder.
        station_config: the station to serve (its momentum observer is switched on).
        lcm: the DrakeLcm to talk on.
        config: channels and period (default ``PandaLcmConfig()``).
        expire_sec: commands older than this are dropped (s).
    """
    config = config or PandaLcmConfig()
    station = make_station(driver_station_config(station_config))
    st = builder.AddNamedSystem("driver_station", station.diagram)
    subscriber = builder.AddNamedSystem("driver_command_subscriber", LcmSubscriberSystem.Make(
        config.command_channel, lcmt_panda_command, lcm))
    period = config.command_period_s
    receiver = builder.AddNamedSystem("driver_command_receiver",
                                      SimulatedCommandReceiver(expire_sec, period))
    sender = builder.AddNamedSystem("driver_status_sender", SimulatedStatusSender(
        lcm, config.status_channel, period, config.ft_channel))
    c = builder.Connect
    c(subscriber.get_output_port(), receiver.GetInputPort(PORT_PANDA_COMMAND))
    c(st.GetOutputPort(PORT_ROBOT_STATE), receiver.GetInputPort(PORT_ROBOT_STATE))
    c(receiver.GetOutputPort(PORT_DESIRED_STATE), st.GetInputPort(PORT_DESIRED_STATE))
    c(st.GetOutputPort(PORT_ROBOT_STATE), sender.GetInputPort(PORT_ROBOT_STATE))
    c(receiver.GetOutputPort(PORT_DESIRED_STATE), sender.GetInputPort(PORT_DESIRED_STATE))
    c(st.GetOutputPort(PORT_COMMANDED_TORQUE), sender.GetInputPort(PORT_COMMANDED_TORQUE))
    c(st.GetOutputPort(PORT_EXTERNAL_TORQUE), sender.GetInputPort(PORT_EXTERNAL_TORQUE))
    c(st.GetOutputPort(PORT_FT_WRENCH), sender.GetInputPort(PORT_FT_WRENCH))
    return SimulatedDriver(station=station, receiver=receiver, sender=sender, station_system=st)


def make_simulated_driver(station_config: StationConfig, config: PandaLcmConfig | None = None,
                          expire_sec: float = DEFAULT_EXPIRE_SEC,
                          lcm: DrakeLcm | None = None):
    """The simulated driver as a Diagram of its own, with its ``LcmInterfaceSystem``.

    Returns:
        (the Diagram, the :class:`SimulatedDriver`, the DrakeLcm).
    """
    config = config or PandaLcmConfig()
    lcm = lcm or DrakeLcm(config.lcm_url)
    builder = DiagramBuilder()
    builder.AddNamedSystem("lcm_interface", LcmInterfaceSystem(lcm))
    driver = add_simulated_driver(builder, station_config, lcm, config, expire_sec)
    diagram = builder.Build()
    diagram.set_name("simulated_panda_driver")
    return diagram, driver, lcm


def _stop(signum, frame):
    raise KeyboardInterrupt


@contextmanager
def _stopped_by_signals():
    """SIGINT and SIGTERM stop the driver (as KeyboardInterrupt), also where it was started
    in the background with SIGINT ignored; the handlers are restored afterwards. Only the main
    thread can set them; elsewhere nothing changes."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


def serve(station_config: StationConfig, config: PandaLcmConfig | None = None,
          expire_sec: float = DEFAULT_EXPIRE_SEC, duration: float | None = None,
          stream=None) -> dict:
    """Runs the simulated driver at real-time rate 1 until Ctrl-C or SIGTERM (or ``duration``
    simulated s).

    Returns:
        The command statistics (:meth:`SimulatedCommandReceiver.statistics`), with the
        simulated and wall time (s).
    """
    stream = stream or sys.stderr
    config = config or PandaLcmConfig()
    diagram, driver, _ = make_simulated_driver(station_config, config, expire_sec)
    simulator = Simulator(diagram)
    simulator.set_target_realtime_rate(1.0)
    context = simulator.get_mutable_context()
    driver.station.set_initial_state(
        diagram.GetMutableSubsystemContext(driver.station_system, context))
    print(f"sim-driver: serving the simulated {station_config.tool} station on "
          f"{config.lcm_url} ({config.status_channel} out, {config.command_channel} in, "
          f"expire {expire_sec:g} s); Ctrl-C stops", file=stream, flush=True)
    simulator.Initialize()
    wall0 = time.perf_counter()
    end = math.inf if duration is None else float(duration)
    with _stopped_by_signals():
        try:
            while context.get_time() < end:
                simulator.AdvanceTo(min(context.get_time() + 1.0, end))
        except KeyboardInterrupt:
            pass
    stats = driver.statistics(context)
    stats.update(sim_time_s=context.get_time(), wall_time_s=time.perf_counter() - wall0)
    return stats
