"""The TCP speed guard: the running MP's TCP speed bound kept at 1 kHz, between the MPC's
cycles (docs/architecture.md §4.3, "The speed guard").

The MPC bounds the TCP speed its model *predicts* (``MpSpec.tcp_speed_max``). When the model is
wrong for a moment the measured speed can run far past it before the next cycle sees it: when a
snap-fit latch gives, the force the plug pushed against vanishes within a few milliseconds, and
the PD's stored deflection (``K_p (q_d - q)``, the push) drives the plug into its stop. The
model's force state still holds the lagging wrench estimate and predicts a slow plug.

The guard sits on the ``desired_state`` wire between the controller and the PD. On each world
axis ``j`` the active MP controls a force on, while the measured TCP speed along the PD's push,
``a_j = v_j sign(W_j)`` with ``v = J_v(q) qdot``, exceeds the MP's bound ``v_max``, it takes back
that axis's push:

    e     = (q_d - q) + K_d K_p^-1 qdot_d           the PD's drive less its damping, as a
                                                    joint deflection (torque K_p e)
    W     = (J K_p^-1 J^T)^-1 J e                   its TCP wrench against a rigid contact
    beta_j = clip((a_j - v_max) / (RAMP v_max), 0, 1)
    q_d'  = q_d - K_p^-1 J^T [beta o W_f; 0]

``J`` is the TCP's 6 x 7 Jacobian, ``W_f`` the wrench's force. The correction is the smallest
change of ``q_d`` (in the ``K_p``-weighted norm) that removes ``beta_j W_j`` from the push along
axis ``j`` and leaves the drive's other force components and its torques as they were: a plug
held against a socket's wall stays held. At ``a_j >= (1 + RAMP) v_max`` the PD only damps
along the axis. The push is judged as a force, not as the TCP offset ``J_v e``: the joint PD's
Cartesian stiffness couples the axes, so a sideways offset (the plan dragging a peg against a
hole's wall) pushes down too (docs/architecture.md §8.6).

Below the bound, on motion-controlled axes (where the deflection is tracking lag, which the
MPC's own speed rows bound) and in an MP without a bound, ``desired_state`` passes through
unchanged. ``qdot_d`` is never changed, nor is the MPC's own ``q_d``: once the speed is back
under the bound the PD tracks the plan again.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

from mpic_drake.messages import (
    PORT_DESIRED_STATE,
    PORT_MP_WINDOW,
    PORT_ROBOT_STATE,
    MpSpec,
    MpWindow,
)
from mpic_drake.mpc.compiled import chain_constants, chain_kinematics_into
from mpic_drake.robot import panda_params as pp

#: The speed above the bound, as a fraction of it, at which the whole push along the motion is
#: taken back (the guard's ramp; 0.5: from ``v_max`` to ``1.5 v_max``).
RAMP = 0.5

#: Output ``guard`` (2): ``[beta, speed]``, the largest fraction of a push taken back and the
#: largest measured TCP speed over the guarded axes (m/s; 0 in an MP without a speed bound or
#: force-controlled axes, where it is not computed).
PORT_GUARD = "guard"

NQ = pp.NUM_JOINTS


def guarded_desired(q, qdot, q_d, qdot_d, J, kp, kd, v_max: float, axes,
                    ramp: float = RAMP) -> tuple[np.ndarray, float, float]:
    """The guard's law (module docstring) for one sample.

    Args:
        q, qdot: (7,) the measured joint state.
        q_d, qdot_d: (7,) the controller's command.
        J: (6, 7) the TCP Jacobian at ``q``, rows ``[v; omega]``.
        kp, kd: (7,) the PD's gains.
        v_max: the TCP speed bound (m/s; ``inf``: none).
        axes: (3,) bool, the world axes guarded (the MP's force-controlled ones).
        ramp: see :data:`RAMP`.

    Returns:
        ``(q_d', beta, speed)``: the guarded ``q_d`` (``q_d`` itself when nothing is taken
        back); the largest fraction of an axis's push taken back; the largest TCP speed over
        the guarded axes, ``max_j |v_j|`` (m/s; 0 when nothing is guarded). Where ``J K_p^-1
        J^T`` cannot be solved (a singular arm) the command passes unchanged.
    """
    axes = np.asarray(axes, dtype=bool)
    if not np.isfinite(v_max) or not axes.any():
        return q_d, 0.0, 0.0
    v = J[:3] @ qdot
    speed = float(np.abs(v[axes]).max())
    if speed <= v_max:  # no axis can be over the bound along its push
        return q_d, 0.0, speed
    e = (q_d - q) + kd / kp * qdot_d
    JC = J / kp  # J K_p^-1
    try:  # the drive's force against a rigid contact
        W = np.linalg.solve(JC @ J.T, J @ e)[:3]
    except np.linalg.LinAlgError:
        return q_d, 0.0, speed
    # Per guarded axis, the speed in the direction in which the drive pushes.
    ahead = np.where(axes, v * np.sign(W), -np.inf)
    beta = np.where(axes, np.clip((ahead - v_max) / (ramp * v_max), 0.0, 1.0), 0.0)
    if not beta.any():
        return q_d, 0.0, speed
    return q_d - JC.T @ np.concatenate([beta * W, np.zeros(3)]), float(beta.max()), speed


class TcpSpeedGuard(LeafSystem):
    """The running MP's TCP speed bound at the PD's rate (module docstring).

    Input ports:
        desired_state: (14,) ``[q_d, qdot_d]``, the controller's command.
        robot_state: (14,) ``[q, qdot]`` measured.
        mp_window: the sequencer's :class:`~mpic_drake.messages.MpWindow` (its active MP's
            ``tcp_speed_max`` and ``force_axes``).
    Output ports:
        desired_state: (14,) the command for the PD.
        guard: (2,) ``[beta, speed]`` (:data:`PORT_GUARD`).

    Stateless, so at the plant's 1 kHz step it acts in the step after the speed crossed the
    bound. A non-finite robot state passes the command through unchanged (the controller
    holds on it; the guard makes nothing worse).

    Args:
        kinematics: the robot's :class:`~mpic_drake.robot.kinematics.PandaKinematics`, tool
            included (``station.kinematics()``).
        kp, kd: (7,) the PD's gains (default: the station PD's, ``panda_params.KP / KD``).
        ramp: see :data:`RAMP`.
    """

    def __init__(self, kinematics, kp=None, kd=None, ramp: float = RAMP):
        super().__init__()
        if not ramp > 0:
            raise ValueError(f"TcpSpeedGuard: ramp must be > 0, got {ramp}")
        self._chain = chain_constants(kinematics)
        self._J = np.empty((1, 6, 7))  # the compiled chain's outputs for one configuration
        self._scratch = (np.empty((1, 3)), np.empty((1, 3, 3)), np.empty((1, 3)),
                         np.empty((1, 3, 7)))
        self._kp = np.asarray(pp.KP if kp is None else kp, dtype=float).reshape(NQ)
        self._kd = np.asarray(pp.KD if kd is None else kd, dtype=float).reshape(NQ)
        if np.any(self._kp <= 0):
            raise ValueError(f"TcpSpeedGuard: kp must be positive, got {self._kp}")
        self._ramp = float(ramp)
        self._desired = self.DeclareVectorInputPort(PORT_DESIRED_STATE, 2 * NQ)
        self._state = self.DeclareVectorInputPort(PORT_ROBOT_STATE, 2 * NQ)
        unset = MpWindow([0.0, 1.0], [MpSpec("unset", 0.0, 1.0)])
        self._window = self.DeclareAbstractInputPort(PORT_MP_WINDOW, AbstractValue.Make(unset))
        # Both outputs read one evaluation of the law, a function of the inputs alone (no
        # time, state or parameters): the PD's 1 kHz read and the recorders' 100 Hz one
        # share it.
        inputs = {p.ticket() for p in (self._desired, self._state, self._window)}
        self._cache = self.DeclareCacheEntry(
            "guarded_command", ValueProducer(
                allocate=lambda: AbstractValue.Make((np.zeros(2 * NQ), 0.0, 0.0)),
                calc=lambda context, value: value.set_value(self._guard(context))),
            prerequisites_of_calc=inputs)
        ticket = {self._cache.ticket()}
        self.DeclareVectorOutputPort(PORT_DESIRED_STATE, BasicVector(2 * NQ), self._calc_desired,
                                     prerequisites_of_calc=ticket)
        self.DeclareVectorOutputPort(PORT_GUARD, BasicVector(2), self._calc_guard,
                                     prerequisites_of_calc=ticket)

    def _guard(self, context) -> tuple[np.ndarray, float, float]:
        x_d = np.asarray(self._desired.Eval(context))
        window = self._window.Eval(context)
        mp = window.mps[window.active]
        v_max, axes = float(mp.tcp_speed_max), mp.force_axes[:3]
        if not np.isfinite(v_max) or not axes.any():
            return x_d, 0.0, 0.0
        x = np.asarray(self._state.Eval(context))
        if not np.all(np.isfinite(x)):
            return x_d, 0.0, float("nan")
        q, qdot = x[:NQ], x[NQ:]
        p, R, p_el, J_el = self._scratch
        chain_kinematics_into(q[None], *self._chain, p, R, self._J, p_el, J_el)
        J = self._J[0]
        q_d, beta, speed = guarded_desired(q, qdot, x_d[:NQ], x_d[NQ:], J, self._kp,
                                           self._kd, v_max, axes, self._ramp)
        if beta == 0.0:
            return x_d, 0.0, speed
        return np.concatenate([q_d, x_d[NQ:]]), beta, speed

    def _calc_desired(self, context, output: BasicVector):
        output.SetFromVector(self._cache.Eval(context)[0])

    def _calc_guard(self, context, output: BasicVector):
        _, beta, speed = self._cache.Eval(context)
        output.SetFromVector([beta, speed])
