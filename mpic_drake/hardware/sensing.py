"""The station's measurements from a robot's status: joint state, TCP pose, wrench.

On the simulated station these come from the plant (``robot_state``), its body poses
(``tcp_pose``, ``elbow_position``, ``insertion_depth``) and the estimator (``wrench_estimate``).
From a robot over LCM:

* :class:`PandaStatusDecoder`: ``lcmt_panda_status`` -> ``robot_state`` and ``external_torque``
  (Drake's sign, through :func:`~mpic_drake.hardware.franka.external_torque_from_franka`);
* :class:`JointSpaceSensors`: ``robot_state`` -> ``tcp_pose``, ``elbow_position`` and
  ``insertion_depth`` by the DH kinematics (robot/kinematics.py, the MPC's model) with the
  station's TCP, and the board feature's modelled entrance;
* :class:`ExternalTorqueWrench`: ``external_torque`` -> ``wrench_estimate`` through the
  estimator's residual path
  (:func:`~mpic_drake.station.estimator.wrench_from_external_torque`); Franka filters its
  estimate itself, so nothing is filtered here;
* :class:`ForceTorqueDecoder`: ``lcmt_force_torque`` -> ``wrench_estimate``, when the
  configuration names an F/T channel.
"""

from __future__ import annotations

import numpy as np
from drake import lcmt_force_torque, lcmt_panda_status
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import LeafSystem

from mpic_drake.hardware.franka import external_torque_from_franka, is_valid_status
from mpic_drake.messages import (
    PORT_ELBOW_POSITION,
    PORT_ROBOT_STATE,
    PORT_TCP_POSE,
    PORT_WRENCH_ESTIMATE,
)
from mpic_drake.robot import panda_params as pp
from mpic_drake.robot.kinematics import PandaKinematics
from mpic_drake.so3 import rot_to_quat
from mpic_drake.station.board import insertion_depth
from mpic_drake.station.estimator import PORT_EXTERNAL_TORQUE, wrench_from_external_torque
from mpic_drake.station.sensors import PORT_INSERTION_DEPTH

PORT_FORCE_TORQUE = "force_torque"


class PandaStatusDecoder(LeafSystem):
    """The joint state and the external torque of the latest ``lcmt_panda_status``.

    Input ports:
        panda_status: ``lcmt_panda_status`` (a Python-serialized LcmSubscriberSystem's output).
    Output ports:
        robot_state: (14,) [q, v] measured; before the first valid status ``[q_initial, 0]``
            (Drake's ``PandaStatusReceiver`` reads zeros there, which the controller would
            take for a measurement; nothing is commanded from it either way, see
            :class:`~mpic_drake.hardware.command.SafePandaCommandSender`).
        external_torque: (7,) the external joint torque in Drake's sign (on the robot); zero
            before the first valid status.

    Args:
        q_initial: (7,) where the robot is known to stand before its first status arrives in
            the Context (the position of a status waited for before the run, or the simulated
            driver's initial one); default zeros.
    """

    def __init__(self, q_initial=None):
        super().__init__()
        n = pp.NUM_JOINTS
        self._x_initial = np.zeros(2 * n)
        if q_initial is not None:
            self._x_initial[:n] = np.asarray(q_initial, dtype=float).reshape(n)
        self._status = self.DeclareAbstractInputPort(
            "panda_status", AbstractValue.Make(lcmt_panda_status()))
        self.DeclareVectorOutputPort(PORT_ROBOT_STATE, 2 * n, self._calc_state)
        self.DeclareVectorOutputPort(PORT_EXTERNAL_TORQUE, n, self._calc_torque)

    def _calc_state(self, context, output):
        msg = self._status.Eval(context)
        if not is_valid_status(msg):
            output.SetFromVector(self._x_initial)
            return
        output.SetFromVector(np.concatenate([msg.joint_position, msg.joint_velocity]))

    def _calc_torque(self, context, output):
        msg = self._status.Eval(context)
        if not is_valid_status(msg) or len(msg.joint_torque_external) != pp.NUM_JOINTS:
            output.SetFromVector(np.zeros(pp.NUM_JOINTS))
            return
        output.SetFromVector(external_torque_from_franka(msg.joint_torque_external))


class JointSpaceSensors(LeafSystem):
    """TCP pose, elbow position and insertion depth from the measured joint positions.

    Input ports:
        robot_state: (14,) [q, v].
    Output ports:
        tcp_pose: (7,) [x, y, z, qw, qx, qy, qz] of the TCP in world (w >= 0).
        elbow_position: (3,) origin of panda_link4 in world.
        insertion_depth: (1,) depth of the TCP below its feature's modelled entrance (0
            outside the opening; on a robot, as good as the workpiece's pose in the config).

    Args:
        kinematics: the arm's kinematics with the tool's TCP.
        X_WE: the entrance of the tool's board feature in world.
        opening: (width x, width y) of that feature's opening (m).
    """

    def __init__(self, kinematics: PandaKinematics, X_WE: RigidTransform, opening: tuple):
        super().__init__()
        self._kin = kinematics
        self._X_WE = RigidTransform(X_WE)
        self._opening = tuple(opening)
        self._state = self.DeclareVectorInputPort(PORT_ROBOT_STATE, 2 * pp.NUM_JOINTS)
        self.DeclareVectorOutputPort(PORT_TCP_POSE, 7, self._calc_tcp)
        self.DeclareVectorOutputPort(PORT_ELBOW_POSITION, 3, self._calc_elbow)
        self.DeclareVectorOutputPort(PORT_INSERTION_DEPTH, 1, self._calc_depth)

    def _q(self, context) -> np.ndarray:
        return self._state.Eval(context)[:pp.NUM_JOINTS]

    def _calc_tcp(self, context, output):
        p, R, _ = self._kin.tcp_kinematics(self._q(context))
        output.SetFromVector(np.concatenate([p[0], rot_to_quat(R)[0]]))

    def _calc_elbow(self, context, output):
        X = self._kin.link_poses(self._q(context))
        output.SetFromVector(X[0, PandaKinematics.ELBOW_LINK - 1, :3, 3])

    def _calc_depth(self, context, output):
        p, _, _ = self._kin.tcp_kinematics(self._q(context))
        output.SetFromVector([insertion_depth(self._X_WE, self._opening, p[0])])


class ExternalTorqueWrench(LeafSystem):
    """The wrench estimate (docs/architecture.md §3) from the robot's external joint torque.

    Input ports:
        robot_state: (14,) [q, v].
        external_torque: (7,) Drake's sign (on the robot), e.g. :class:`PandaStatusDecoder`'s.
    Output ports:
        wrench_estimate: (6,) the robot's wrench on the environment at the TCP, world axes.

    Args:
        kinematics: the arm's kinematics with the tool's TCP (its Jacobian).
        pinv_damping: lambda of the damped pseudo-inverse (the estimator's ``pinv_damping``).
    """

    def __init__(self, kinematics: PandaKinematics, pinv_damping: float):
        super().__init__()
        self._kin = kinematics
        self._lambda2 = float(pinv_damping) ** 2
        self._state = self.DeclareVectorInputPort(PORT_ROBOT_STATE, 2 * pp.NUM_JOINTS)
        self._tau = self.DeclareVectorInputPort(PORT_EXTERNAL_TORQUE, pp.NUM_JOINTS)
        self.DeclareVectorOutputPort(PORT_WRENCH_ESTIMATE, 6, self._calc)

    def _calc(self, context, output):
        _, _, J = self._kin.tcp_kinematics(self._state.Eval(context)[:pp.NUM_JOINTS])
        output.SetFromVector(wrench_from_external_torque(J[0], self._tau.Eval(context),
                                                         self._lambda2))


class ForceTorqueDecoder(LeafSystem):
    """The wrench estimate from an ``lcmt_force_torque`` channel.

    The message must carry the wrench in this project's convention (docs/architecture.md §3:
    the robot's wrench on the environment, at the TCP, world axes, the tool's weight removed),
    as the simulated driver publishes the station's ``ft_wrench``; a sensor's own driver, which
    reports in the sensor's frame, needs that transformation in front of this system.

    Input ports:
        force_torque: ``lcmt_force_torque`` (Python-serialized subscriber).
    Output ports:
        wrench_estimate: (6,) ``[fx, fy, fz, tx, ty, tz]`` of the message (zeros before one).
    """

    def __init__(self):
        super().__init__()
        self._msg = self.DeclareAbstractInputPort(PORT_FORCE_TORQUE,
                                                  AbstractValue.Make(lcmt_force_torque()))
        self.DeclareVectorOutputPort(PORT_WRENCH_ESTIMATE, 6, self._calc)

    def _calc(self, context, output):
        m = self._msg.Eval(context)
        w = np.array([m.fx, m.fy, m.fz, m.tx, m.ty, m.tz], dtype=float)
        output.SetFromVector(w if np.all(np.isfinite(w)) else np.full(6, np.nan))
