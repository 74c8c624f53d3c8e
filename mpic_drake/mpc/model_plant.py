"""The MPC's own §4.3 model as a plant, for tests and the benchmark without a MultibodyPlant, and
the loop that closes a plant around the controller with a fixed reference and MP window.

``ModelPlant`` integrates the first-order model of the PD-controlled arm at 1 kHz,

    qdot = qdot_d + K_D (q_d - q) - D^-1 J(q)^T F(q),

with ``q_d, qdot_d`` from the controller's ``desired_state`` and a contact wrench ``F(q)`` from an
optional horizontal plane (a spring ``k_env`` in z and Coulomb-free tangential sliding), reported
on ``wrench_estimate`` in docs/architecture.md §3's convention (pressing down reads ``f_z < 0``).
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantValueSource

from mpic_drake.messages import (
    NQ,
    PORT_DESIRED_STATE,
    PORT_ROBOT_STATE,
    PORT_WRENCH_ESTIMATE,
    MpWindow,
    PathReference,
)
from mpic_drake.robot import panda_params as pp
from mpic_drake.robot.kinematics import PandaKinematics


class PlaneContact:
    """A horizontal plane at height ``z_plane`` with normal stiffness ``k_env`` (N/m)."""

    def __init__(self, z_plane: float | None = None, k_env: float = 1e4):
        self.z_plane = z_plane
        self.k_env = float(k_env)

    def wrench(self, p_tcp: np.ndarray) -> np.ndarray:
        """The wrench the tool exerts on the plane, (6,), f_z < 0 when pressing."""
        F = np.zeros(6)
        if self.z_plane is not None:
            depth = self.z_plane - p_tcp[2]
            if depth > 0:
                F[2] = -self.k_env * depth
        return F


class ModelStepper:
    """One 1 ms step of the model plant (plain numpy, used by the benchmark loop)."""

    def __init__(self, kinematics: PandaKinematics, contact: PlaneContact | None = None,
                 h: float = 1e-3, kp=pp.KP, kd=pp.KD):
        self.kin = kinematics
        self.contact = contact or PlaneContact()
        self.h = h
        self.K_D = np.asarray(kp) / np.asarray(kd)
        self.D_inv = 1.0 / np.asarray(kd)
        # Exact decay of the PD error over one step, the force term held.
        self._phi = np.exp(-self.K_D * self.h)
        self._gamma = (1 - self._phi) / self.K_D

    def wrench(self, q: np.ndarray) -> np.ndarray:
        return self.contact.wrench(self.kin.evaluate(q[None]).p_tcp[0])

    def step(self, q: np.ndarray, q_d: np.ndarray, qdot_d: np.ndarray) -> tuple[np.ndarray,
                                                                                 np.ndarray]:
        """Semi-implicit in the stiff PD term; returns (q+, qdot)."""
        kin = self.kin.evaluate(q[None])
        F = self.contact.wrench(kin.p_tcp[0])
        g = self.D_inv * (kin.J_tcp[0].T @ F)
        qdot = qdot_d + self.K_D * (q_d - q) - g
        e_new = self._phi * (q - q_d) - self._gamma * g
        q_new = q_d + self.h * qdot_d + e_new
        return q_new, qdot


class ModelPlant(LeafSystem):
    """The §4.3 model as a discrete (1 kHz) Drake system.

    Input ``desired_state`` (14); outputs ``robot_state`` (14) and ``wrench_estimate`` (6).

    Args:
        kinematics: the arm's kinematics with the tool's TCP.
        q0: initial joint positions.
        contact: optional contact plane.
    """

    def __init__(self, kinematics: PandaKinematics, q0: np.ndarray,
                 contact: PlaneContact | None = None, h: float = 1e-3):
        super().__init__()
        self._stepper = ModelStepper(kinematics, contact, h)
        self._desired = self.DeclareVectorInputPort(PORT_DESIRED_STATE, 2 * NQ)
        q0 = np.asarray(q0, dtype=float).reshape(NQ)
        self.DeclareDiscreteState(np.concatenate([q0, np.zeros(NQ)]))
        self.DeclarePeriodicDiscreteUpdateEvent(h, 0.0, self._step)
        self.DeclareVectorOutputPort(PORT_ROBOT_STATE, BasicVector(2 * NQ), self._calc_state,
                                     prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort(PORT_WRENCH_ESTIMATE, BasicVector(6), self._calc_wrench,
                                     prerequisites_of_calc={self.xd_ticket()})

    def _step(self, context, discrete_state):
        x = context.get_discrete_state(0).get_value()
        d = np.asarray(self._desired.Eval(context))
        q_new, qdot = self._stepper.step(x[:NQ], d[:NQ], d[NQ:])
        discrete_state.set_value(0, np.concatenate([q_new, qdot]))

    def _calc_state(self, context, output):
        output.SetFromVector(context.get_discrete_state(0).get_value())

    def _calc_wrench(self, context, output):
        q = context.get_discrete_state(0).get_value()[:NQ]
        output.SetFromVector(self._stepper.wrench(np.asarray(q)))


def fixed_reference_loop(plant, controller, reference: PathReference, window: MpWindow):
    """A Diagram of a plant and the controller driven by a fixed reference and MP window.

    The plant (a station diagram or :class:`ModelPlant`) must have
    the ports ``robot_state``, ``wrench_estimate`` (outputs) and ``desired_state`` (input). This is
    how the benchmark and the tests exercise the controller without a sequencer or DMPs.

    Args:
        plant: the plant system, added as "plant".
        controller: the :class:`~mpic_drake.mpc.controller.MpicPfController`, added as "mpc".
        reference: the constant ``path_reference``.
        window: the constant ``mp_window``.

    Returns:
        (diagram, plant, controller) with the systems as added.
    """
    b = DiagramBuilder()
    plant = b.AddNamedSystem("plant", plant)
    ctrl = b.AddNamedSystem("mpc", controller)
    b.Connect(plant.GetOutputPort(PORT_ROBOT_STATE), ctrl.get_robot_state_input_port())
    b.Connect(plant.GetOutputPort(PORT_WRENCH_ESTIMATE), ctrl.get_wrench_estimate_input_port())
    b.Connect(ctrl.get_desired_state_output_port(), plant.GetInputPort(PORT_DESIRED_STATE))
    rs = b.AddNamedSystem("path_reference", ConstantValueSource(AbstractValue.Make(reference)))
    ws = b.AddNamedSystem("mp_window", ConstantValueSource(AbstractValue.Make(window)))
    b.Connect(rs.get_output_port(), ctrl.get_path_reference_input_port())
    b.Connect(ws.get_output_port(), ctrl.get_mp_window_input_port())
    return b.Build(), plant, ctrl
