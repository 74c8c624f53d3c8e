"""What drake-franka-driver's messages mean, in one place: modes, the external torque's sign, the
wall-clock ``utime``, and a well-formed status or command.

Facts from RobotLocomotion/drake-franka-driver (BSD-3) and Drake's manipulation README:

* ``lcmt_panda_command.control_mode_expected`` must be exactly position (Drake's
  ``PandaControlMode.kPosition``, 1) for a position command, with no velocity field
  (``num_joint_velocity = 0``): position | velocity makes the driver throw.
* ``utime`` is wall-clock time in microseconds; the driver drops a command older than its
  ``--expire_sec`` (0.1 s).
* ``lcmt_panda_status.joint_torque_external`` is Franka's ``tau_ext_hat_filtered``, with the
  opposite sign to Drake's generalized forces.

**The sign convention.** This project's ``external_torque`` (the estimator's residual,
docs/architecture.md §3) is Drake's: the joint torques the environment applies *to the robot*.
Franka's ``joint_torque_external`` is the opposite. :data:`FRANKA_EXTERNAL_TORQUE_SIGN` is the
one factor between them; :func:`external_torque_from_franka` (the controller's side) and
:func:`external_torque_to_franka` (the simulated driver's side) are its only users.
"""

from __future__ import annotations

import math
import time

import numpy as np
from drake import lcmt_panda_command, lcmt_panda_status

from mpic_drake.robot import panda_params as pp

#: ``lcmt_panda_command.control_mode_expected`` / ``lcmt_panda_status.control_mode`` of
#: position control (Drake's ``PandaControlMode.kPosition``).
CONTROL_MODE_POSITION = 1

#: Franka's ``joint_torque_external`` = this factor times Drake's external generalized force.
FRANKA_EXTERNAL_TORQUE_SIGN = -1.0


def external_torque_from_franka(joint_torque_external) -> np.ndarray:
    """Franka's ``joint_torque_external`` as Drake's external generalized force (on the robot)."""
    return FRANKA_EXTERNAL_TORQUE_SIGN * np.asarray(joint_torque_external, dtype=float)


def external_torque_to_franka(tau_external) -> list[float]:
    """Drake's external generalized force (on the robot) as Franka's ``joint_torque_external``."""
    return (FRANKA_EXTERNAL_TORQUE_SIGN * np.asarray(tau_external, dtype=float)).tolist()


def wall_utime() -> int:
    """The wall clock in microseconds since the epoch, the driver's ``utime``."""
    return time.time_ns() // 1000


def is_valid_status(msg: lcmt_panda_status) -> bool:
    """Whether ``msg`` is a status of a 7-joint Panda with finite positions and velocities (the
    subscriber's default message, before the first status, is not)."""
    n = pp.NUM_JOINTS
    return (msg.num_joints == n and len(msg.joint_position) == n
            and len(msg.joint_velocity) == n
            and all(math.isfinite(x) for x in msg.joint_position)
            and all(math.isfinite(x) for x in msg.joint_velocity))


def position_command(q, utime: int) -> lcmt_panda_command:
    """A position-mode command to ``q`` (7) stamped ``utime`` (no velocity or torque field)."""
    msg = lcmt_panda_command()
    msg.utime = int(utime)
    msg.num_joint_position = pp.NUM_JOINTS
    msg.joint_position = [float(x) for x in q]
    msg.num_joint_velocity = 0
    msg.joint_velocity = []
    msg.num_joint_torque = 0
    msg.joint_torque = []
    msg.control_mode_expected = CONTROL_MODE_POSITION
    return msg


def command_error(msg: lcmt_panda_command) -> str | None:
    """Why the driver would refuse ``msg`` in position mode, or None for a good command."""
    if msg.control_mode_expected != CONTROL_MODE_POSITION:
        return f"control_mode_expected {msg.control_mode_expected} is not position"
    if msg.num_joint_velocity != 0 or msg.num_joint_torque != 0:
        return "a position command carries no velocity or torque"
    if msg.num_joint_position != pp.NUM_JOINTS or len(msg.joint_position) != pp.NUM_JOINTS:
        return f"{msg.num_joint_position} joint positions, not {pp.NUM_JOINTS}"
    if not all(math.isfinite(x) for x in msg.joint_position):
        return "a joint position is not finite"
    return None
