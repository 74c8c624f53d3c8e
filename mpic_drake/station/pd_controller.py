"""Joint PD with gravity compensation, the Panda's 1 kHz low-level loop (docs/architecture.md §4.3).

Position mode (the loop under the MPIC-PF controller):

    tau = K_p (q_d - q) + K_d (qdot_d - qdot) + g(q)

Teaching mode (kinesthetic teaching, docs/architecture.md §5): gravity compensation with light
damping,

    tau = g(q) - D qdot,

so that the arm is hand-guidable. ``g(q)`` comes from the controller's own plant (arm + tool
stack, never the simulation plant's context) and can be left out, as on the real robot where
Franka's controller adds it itself. Torques are clamped to the Panda's limits ``TAU_MAX``.

Timing: by default the system has no state and its output is a direct function of its inputs;
driving a discrete MultibodyPlant with a 1 ms step, the plant samples it once per step from the
state at the start of the step and holds it over the step -- a 1 kHz loop without the extra
step of delay a zero-order-hold state would add. With ``period`` set, the torque is instead held
in a discrete state updated every ``period`` seconds (for a continuous plant or a slower loop).
"""

from __future__ import annotations

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from mpic_drake.messages import PORT_DESIRED_STATE, PORT_ROBOT_STATE
from mpic_drake.robot import panda_params as pp
from mpic_drake.station.config import CONTROLLER_MODES as MODES

PORT_COMMANDED_TORQUE = "commanded_torque"


class PdGravityController(LeafSystem):
    """``tau = K_p (q_d - q) + K_d (qdot_d - qdot) + g(q)`` (or the teaching law), clamped.

    Input ports:
        robot_state: (14,) [q, qdot] measured.
        desired_state: (14,) [q_d, qdot_d] (not evaluated in teaching mode).
    Output ports:
        commanded_torque: (7,) joint torques (N m).

    Args:
        controller_plant: a finalized MultibodyPlant of the arm (+ tool) with 7 positions, used
            only for g(q) through a context of its own.
        mode: "position" or "teaching".
        kp, kd: (7,) gains (default: the authors' gains, panda_params.KP / KD).
        gravity_compensation: add g(q) (False when the robot adds it itself).
        teaching_damping: (7,) joint damping D of the teaching mode (N m s/rad).
        tau_max: (7,) symmetric torque limits (default panda_params.TAU_MAX).
        period: None for the sampled, stateless form (see the module docstring), else the
            update period (s) of a zero-order-hold torque state.
    """

    def __init__(self, controller_plant, mode: str = "position", kp=None, kd=None,
                 gravity_compensation: bool = True, teaching_damping=None, tau_max=None,
                 period: float | None = None):
        super().__init__()
        if mode not in MODES:
            raise ValueError(f"PdGravityController: mode '{mode}' is not one of {MODES}")
        n = pp.NUM_JOINTS
        if controller_plant.num_positions() != n or controller_plant.num_velocities() != n:
            raise ValueError("PdGravityController: the controller plant must have 7 positions "
                             f"and velocities, has {controller_plant.num_positions()}")
        self._plant = controller_plant
        self._plant_context = controller_plant.CreateDefaultContext()
        self._mode = mode
        self._kp = self._vec("kp", pp.KP if kp is None else kp)
        self._kd = self._vec("kd", pp.KD if kd is None else kd)
        self._damping = self._vec(
            "teaching_damping", np.full(n, 1.0) if teaching_damping is None else teaching_damping)
        self._tau_max = self._vec("tau_max", pp.TAU_MAX if tau_max is None else tau_max)
        if np.any(self._tau_max <= 0):
            raise ValueError(f"PdGravityController: tau_max must be positive, got {self._tau_max}")
        self._tau_min = -self._tau_max
        self._gravity = bool(gravity_compensation)

        self._state_port = self.DeclareVectorInputPort(PORT_ROBOT_STATE, 2 * n)
        self._desired_port = self.DeclareVectorInputPort(PORT_DESIRED_STATE, 2 * n)
        if period is None:
            # The law is a function of the inputs alone (no time, state or parameters): the
            # torque is not recomputed when only the time moves on.
            inputs = {self._state_port.ticket()}
            if mode != "teaching":
                inputs.add(self._desired_port.ticket())
            self.DeclareVectorOutputPort(PORT_COMMANDED_TORQUE, n, self._calc_output,
                                         prerequisites_of_calc=inputs)
        else:
            if period <= 0:
                raise ValueError(f"PdGravityController: period must be > 0, got {period}")
            self._tau_state = self.DeclareDiscreteState(n)
            self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
            self.DeclareStateOutputPort(PORT_COMMANDED_TORQUE, self._tau_state)

    @staticmethod
    def _vec(name: str, value) -> np.ndarray:
        v = np.asarray(value, dtype=float).reshape(-1)
        if v.shape != (pp.NUM_JOINTS,):
            raise ValueError(f"PdGravityController: {name} must have 7 entries, got {v.shape[0]}")
        return v

    @property
    def mode(self) -> str:
        return self._mode

    def gravity_torque(self, q: np.ndarray) -> np.ndarray:
        """g(q): the joint torques that hold the arm (+ tool) against gravity."""
        self._plant.SetPositions(self._plant_context, q)
        return -self._plant.CalcGravityGeneralizedForces(self._plant_context)

    def compute_torque(self, x: np.ndarray, x_d: np.ndarray | None) -> np.ndarray:
        """The clamped control law for state ``x`` = [q, qdot] and desired ``x_d``."""
        n = pp.NUM_JOINTS
        q, v = x[:n], x[n:]
        if self._mode == "teaching":
            tau = -self._damping * v
        else:
            tau = self._kp * (x_d[:n] - q) + self._kd * (x_d[n:] - v)
        if self._gravity:
            tau = tau + self.gravity_torque(q)
        return np.clip(tau, self._tau_min, self._tau_max)

    def _torque(self, context) -> np.ndarray:
        x = self._state_port.Eval(context)
        x_d = None if self._mode == "teaching" else self._desired_port.Eval(context)
        return self.compute_torque(x, x_d)

    def _calc_output(self, context, output: BasicVector):
        output.SetFromVector(self._torque(context))

    def _update(self, context, discrete_state):
        discrete_state.set_value(self._tau_state, self._torque(context))
