"""The robot over LCM with the station's ports: the Diagram the controller drives instead of
the simulated station (docs/architecture.md §2.1).

:func:`make_panda_lcm_interface` builds a Diagram named ``panda_lcm`` whose exported ports are
those of the station that the controller, the sequencer and the run's recorders use:

=========================  ======  ==========================================================
input ``desired_state``     14     q_d, qdot_d of the controller (q_d is commanded)
output ``robot_state``      14     q, v of the latest status
output ``wrench_estimate``   6     docs/architecture.md §3 (robot on environment, TCP, world)
output ``tcp_pose``          7     by the kinematics of the measured q
output ``elbow_position``    3     idem
output ``insertion_depth``   1     below the modelled feature entrance
output ``external_torque``   7     of the status, Drake's sign (on the robot)
output ``commanding``        1     1 while commands are sent
output ``status_fault``      1     1 once a stale status stopped commanding
output ``commanded_position`` 7    the last command
=========================  ======  ==========================================================

Inside: Drake's ``LcmInterfaceSystem`` (it pumps the LCM subscriptions as the Simulator steps),
an ``LcmSubscriberSystem`` of ``lcmt_panda_status``, :class:`~mpic_drake.hardware.sensing.
PandaStatusDecoder`, :class:`~mpic_drake.hardware.sensing.JointSpaceSensors`, the wrench (from
the external torque, or an ``lcmt_force_torque`` channel), and
:class:`~mpic_drake.hardware.command.SafePandaCommandSender`. The subscribers use the Python
serializer: the systems here read the messages' fields (``utime`` for the safety rules), which
Drake's C++ ``PandaStatusReceiver`` does not expose.

There is no ``true_contact_wrench``: on a robot nothing measures the true contact force, and
the run's report judges the force bounds on the estimate (``contact_force_source``
``estimate``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from drake import lcmt_force_torque, lcmt_panda_status
from pydrake.lcm import DrakeLcm
from pydrake.systems.framework import Diagram, DiagramBuilder
from pydrake.systems.lcm import LcmInterfaceSystem, LcmSubscriberSystem

from mpic_drake.hardware.command import (
    PORT_COMMANDED_POSITION,
    PORT_COMMANDING,
    PORT_PANDA_STATUS,
    PORT_STATUS_FAULT,
    SafePandaCommandSender,
)
from mpic_drake.hardware.config import PandaLcmConfig
from mpic_drake.hardware.franka import is_valid_status
from mpic_drake.hardware.sensing import (
    PORT_EXTERNAL_TORQUE,
    PORT_FORCE_TORQUE,
    PORT_INSERTION_DEPTH,
    ExternalTorqueWrench,
    ForceTorqueDecoder,
    JointSpaceSensors,
    PandaStatusDecoder,
)
from mpic_drake.messages import (
    PORT_DESIRED_STATE,
    PORT_ELBOW_POSITION,
    PORT_ROBOT_STATE,
    PORT_TCP_POSE,
    PORT_WRENCH_ESTIMATE,
)
from mpic_drake.station.board import FEATURES


@dataclass
class PandaLcmInterface:
    """A built LCM interface to a Panda.

    Attributes:
        diagram: the Diagram named ``panda_lcm`` with the ports of the module docstring.
        lcm: the DrakeLcm it talks on.
        config: its configuration.
        sender: the command sender inside it (for :meth:`hold_and_stop`).
    """

    diagram: Diagram
    lcm: DrakeLcm
    config: PandaLcmConfig
    sender: SafePandaCommandSender

    def hold_and_stop(self, root_context) -> None:
        """Holds the last command for ``config.hold_s``, then stops commanding (Ctrl-C, the
        end of a run); ``root_context`` is the root Context of the Diagram that holds this one."""
        self.sender.hold_and_stop(self.sender.GetMyMutableContextFromRoot(root_context))

    def port(self, name: str):
        """The diagram's exported input or output port called ``name``."""
        if self.diagram.HasInputPort(name):
            return self.diagram.GetInputPort(name)
        return self.diagram.GetOutputPort(name)


def make_panda_lcm_interface(station, config: PandaLcmConfig | None = None,
                             lcm: DrakeLcm | None = None,
                             lcm_interface: bool = True,
                             q_initial=None, wait_s: float = 0.0) -> PandaLcmInterface:
    """Builds the robot's LCM interface with the station's ports (module docstring).

    Args:
        station: the :class:`~mpic_drake.station.build.Station` that models the cell: its TCP,
            its board feature's entrance, the estimator's ``pinv_damping``; its simulation is
            not part of this Diagram.
        config: the LCM configuration (default ``PandaLcmConfig()``).
        lcm: the DrakeLcm to use (default: one on ``config.lcm_url``).
        lcm_interface: add Drake's ``LcmInterfaceSystem`` (exactly one per DrakeLcm in a
            Diagram: False when another part of the same Diagram adds it).
        q_initial: (7,) the robot's position known before its first status reaches the
            Diagram (:class:`~mpic_drake.hardware.sensing.PandaStatusDecoder`), or None.
        wait_s: the Simulator's initialization waits this long (wall clock, s) for a status,
            so that the run starts on one (0: it does not wait; a driver in the same Diagram
            cannot answer before the run).
    """
    config = config or PandaLcmConfig()
    lcm = lcm or DrakeLcm(config.lcm_url)
    builder = DiagramBuilder()
    if lcm_interface:
        builder.AddNamedSystem("lcm_interface", LcmInterfaceSystem(lcm))
    status = builder.AddNamedSystem("status_subscriber", LcmSubscriberSystem.Make(
        config.status_channel, lcmt_panda_status, lcm,
        wait_for_message_on_initialization_timeout=float(wait_s)))
    decoder = builder.AddNamedSystem("status_decoder", PandaStatusDecoder(q_initial))
    builder.Connect(status.get_output_port(), decoder.GetInputPort(PORT_PANDA_STATUS))
    kinematics = station.kinematics()
    feature = station.feature_pose(station.feature)
    sensors = builder.AddNamedSystem("joint_space_sensors", JointSpaceSensors(
        kinematics, feature, FEATURES[station.feature].opening))
    builder.Connect(decoder.GetOutputPort(PORT_ROBOT_STATE), sensors.GetInputPort(PORT_ROBOT_STATE))
    wrench = _add_wrench(builder, config, lcm, station, kinematics, decoder)
    sender = builder.AddNamedSystem("command_sender", SafePandaCommandSender(lcm, config))
    builder.Connect(status.get_output_port(), sender.GetInputPort(PORT_PANDA_STATUS))

    builder.ExportInput(sender.GetInputPort(PORT_DESIRED_STATE), PORT_DESIRED_STATE)
    outputs = {
        PORT_ROBOT_STATE: decoder.GetOutputPort(PORT_ROBOT_STATE),
        PORT_WRENCH_ESTIMATE: wrench,
        PORT_TCP_POSE: sensors.GetOutputPort(PORT_TCP_POSE),
        PORT_ELBOW_POSITION: sensors.GetOutputPort(PORT_ELBOW_POSITION),
        PORT_INSERTION_DEPTH: sensors.GetOutputPort(PORT_INSERTION_DEPTH),
        PORT_EXTERNAL_TORQUE: decoder.GetOutputPort(PORT_EXTERNAL_TORQUE),
        PORT_COMMANDING: sender.GetOutputPort(PORT_COMMANDING),
        PORT_STATUS_FAULT: sender.GetOutputPort(PORT_STATUS_FAULT),
        PORT_COMMANDED_POSITION: sender.GetOutputPort(PORT_COMMANDED_POSITION),
    }
    for name, port in outputs.items():
        builder.ExportOutput(port, name)
    diagram = builder.Build()
    diagram.set_name("panda_lcm")
    return PandaLcmInterface(diagram=diagram, lcm=lcm, config=config, sender=sender)


def _add_wrench(builder, config: PandaLcmConfig, lcm, station, kinematics, decoder):
    """The wrench estimate's source: the F/T channel if configured, else the external torque
    through the estimator's residual path."""
    if config.ft_channel:
        ft = builder.AddNamedSystem("ft_subscriber", LcmSubscriberSystem.Make(
            config.ft_channel, lcmt_force_torque, lcm))
        decode = builder.AddNamedSystem("ft_decoder", ForceTorqueDecoder())
        builder.Connect(ft.get_output_port(), decode.GetInputPort(PORT_FORCE_TORQUE))
        return decode.GetOutputPort(PORT_WRENCH_ESTIMATE)
    wrench = builder.AddNamedSystem("external_torque_wrench", ExternalTorqueWrench(
        kinematics, station.config.estimator.pinv_damping))
    builder.Connect(decoder.GetOutputPort(PORT_ROBOT_STATE), wrench.GetInputPort(PORT_ROBOT_STATE))
    builder.Connect(decoder.GetOutputPort(PORT_EXTERNAL_TORQUE),
                    wrench.GetInputPort(PORT_EXTERNAL_TORQUE))
    return wrench.GetOutputPort(PORT_WRENCH_ESTIMATE)


def wait_for_first_status(lcm: DrakeLcm, config: PandaLcmConfig,
                          timeout_s: float | None = None) -> np.ndarray:
    """Waits for a valid ``lcmt_panda_status`` and returns its joint positions (7).

    The run plans its first MP from where the robot is, not from the station config's ``q0``.

    Raises:
        TimeoutError: no valid status within ``timeout_s`` (default
            ``config.first_status_timeout_s``), naming the channel and URL.
    """
    timeout_s = config.first_status_timeout_s if timeout_s is None else float(timeout_s)
    received: list[lcmt_panda_status] = []

    def handle(data: bytes) -> None:
        if received:  # a DrakeLcm that cannot unsubscribe (memq) keeps calling
            return
        msg = lcmt_panda_status.decode(data)
        if is_valid_status(msg):
            received.append(msg)

    subscription = lcm.Subscribe(config.status_channel, handle)
    if subscription is not None:
        subscription.set_unsubscribe_on_delete(True)
    end = time.monotonic() + timeout_s
    while not received and time.monotonic() < end:
        lcm.HandleSubscriptions(10)
    del subscription  # unsubscribes
    if not received:
        raise TimeoutError(f"no lcmt_panda_status on '{config.status_channel}' at "
                           f"{config.lcm_url} within {timeout_s:g} s: is the driver running "
                           "(mpic-drake sim-driver, or drake-franka-driver)?")
    return np.asarray(received[-1].joint_position, dtype=float)
