"""The TCP speed guard: the running MP's TCP speed bound, and its force bound, kept at 1 kHz
between the MPC's cycles (docs/architecture.md §4.3, "The speed guard").

The MPC bounds the TCP speed its model *predicts* (``MpSpec.tcp_speed_max``). When the model is
wrong for a moment the measured speed can run far past it before the next cycle sees it: when a
snap-fit latch gives, the force the plug pushed against vanishes within a few milliseconds, and
the PD's stored deflection (``K_p (q_d - q)``, the push) drives the plug into its stop. The
model's force state still holds the lagging wrench estimate and predicts a slow plug. Friction
does the same sideways: a peg that sticks on a surface while the plan slides on stores a
lateral push, which it releases as a lunge when it slips. An MP may also state a bound that
only the guard keeps (``MpSpec.guard_speed_max``), with no rows in the MPC's QP.

The guard sits on the ``desired_state`` wire between the controller and the PD. On each world
axis ``j``, while the measured TCP speed along the PD's push, ``a_j = v_j sign(W_j)`` with
``v = J_v(q) qdot``, exceeds the MP's bound ``v_max`` (the smallest of ``tcp_speed_max``,
``guard_speed_max`` and the axis's ``guard_axis_speed_max``), it takes back that axis's push:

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

The force part does the same for a contact force the MPC's model cannot see building up (a
peg caught on a hole's rim and dragged sideways by a search; the model's force state changes
only along force-controlled axes): on each axis with a force bound, while the estimated contact
force along the push, ``f_j = F_j sign(W_j)``, exceeds ``FORCE_ONSET F_max,j``, it takes back
``clip((f_j - FORCE_ONSET F_max,j) / ((1 - FORCE_ONSET) F_max,j), 0, 1)`` of that axis's push
(the larger of the two fractions acts). It needs the ``wrench_estimate`` input and is off while
that is non-finite. It acts on what builds up over tens of milliseconds, not on an impact.

Below the bounds and in an MP without bounds ``desired_state`` passes through unchanged, so a
plan that keeps the bound is tracked as planned. ``qdot_d`` is never changed, nor is the MPC's
own ``q_d``: once the speed is back under the bound the PD tracks the plan again.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer

from mpic_drake.messages import (
    PORT_DESIRED_STATE,
    PORT_MP_WINDOW,
    PORT_ROBOT_STATE,
    PORT_WRENCH_ESTIMATE,
    MpSpec,
    MpWindow,
)
from mpic_drake.mpc.compiled import chain_constants, chain_kinematics_into
from mpic_drake.robot import panda_params as pp

#: The speed above the bound, as a fraction of it, at which the whole push along the motion is
#: taken back (the guard's ramp; 0.5: from ``v_max`` to ``1.5 v_max``).
RAMP = 0.5

#: The fraction of an axis's force bound above which the guard takes back the push along it,
#: all of it at the bound (0.8: from 0.8 to 1.0 times ``F_max``).
FORCE_ONSET = 0.8

#: Output ``guard`` (2): ``[beta, speed]``, the largest fraction of a push taken back and the
#: largest measured TCP speed over the world axes (m/s; 0 in an MP without a speed bound, where
#: it is not computed).
PORT_GUARD = "guard"

NQ = pp.NUM_JOINTS

# The world axes the system guards: all three (a push stored along a motion-controlled axis,
# friction's, is released as speed as a force axis's is).
_ALL_AXES = np.ones(3, dtype=bool)


def over_onset(force, f_max, f_onset: float = FORCE_ONSET) -> bool:
    """Whether a contact force component exceeds ``f_onset`` times its bound (either sign;
    ``inf`` bounds never): the force part may act."""
    return bool(np.any(np.abs(force) > f_onset * np.asarray(f_max, dtype=float)))


def guarded_desired(q, qdot, q_d, qdot_d, J, kp, kd, v_max, axes,
                    ramp: float = RAMP, force=None, f_max=None,
                    f_onset: float = FORCE_ONSET) -> tuple[np.ndarray, float, float]:
    """The guard's law (module docstring) for one sample: the speed part, and the force part
    where ``force`` and ``f_max`` are given.

    Args:
        q, qdot: (7,) the measured joint state.
        q_d, qdot_d: (7,) the controller's command.
        J: (6, 7) the TCP Jacobian at ``q``, rows ``[v; omega]``.
        kp, kd: (7,) the PD's gains.
        v_max: the TCP speed bound (m/s; ``inf``: none), one for all axes or (3,) per world
            axis.
        axes: (3,) bool, the world axes guarded.
        ramp: see :data:`RAMP`.
        force: (3,) the contact force estimate (the robot's on the environment, world axes),
            or None (no force part).
        f_max: (3,) the MP's force bound per world axis (``inf``: none), or None.
        f_onset: see :data:`FORCE_ONSET`.

    Returns:
        ``(q_d', beta, speed)``: the guarded ``q_d`` (``q_d`` itself when nothing is taken
        back); the largest fraction of an axis's push taken back; the largest TCP speed over
        the guarded axes (those with a finite bound), ``max_j |v_j|`` (m/s; 0 when nothing is
        guarded). Where ``J K_p^-1 J^T`` cannot be solved (a singular arm) the command passes
        unchanged.
    """
    axes = np.asarray(axes, dtype=bool)
    v_max = np.broadcast_to(np.asarray(v_max, dtype=float), (3,))
    axes = axes & np.isfinite(v_max)
    timed = bool(axes.any())
    v = J[:3] @ qdot if timed else None
    speed = float(np.abs(v)[axes].max()) if timed else 0.0
    # Else no axis can be over its bound along its push.
    fast = timed and bool(np.any(np.abs(v)[axes] > v_max[axes]))
    pressed = force is not None and f_max is not None and over_onset(force, f_max, f_onset)
    if not (fast or pressed):
        return q_d, 0.0, speed
    e = (q_d - q) + kd / kp * qdot_d
    JC = J / kp  # J K_p^-1
    try:  # the drive's force against a rigid contact
        W = np.linalg.solve(JC @ J.T, J @ e)[:3]
    except np.linalg.LinAlgError:
        return q_d, 0.0, speed
    sign = np.sign(W)
    beta = np.zeros(3)
    if fast:  # per guarded axis, the speed in the direction in which the drive pushes
        bound = np.where(axes, v_max, 1.0)
        ahead = np.where(axes, v * sign, -np.inf)
        beta = np.where(axes, np.clip((ahead - bound) / (ramp * bound), 0.0, 1.0), 0.0)
    if pressed:  # per bounded axis, the contact force in the direction of the push
        force, f_max = np.asarray(force, dtype=float), np.asarray(f_max, dtype=float)
        limit = f_onset * f_max
        bounded = np.isfinite(f_max)
        over = np.where(bounded, force * sign - limit, 0.0) / np.where(
            bounded, (1.0 - f_onset) * f_max, 1.0)
        beta = np.maximum(beta, np.clip(over, 0.0, 1.0))
    if not beta.any():
        return q_d, 0.0, speed
    return q_d - JC.T @ np.concatenate([beta * W, np.zeros(3)]), float(beta.max()), speed


class TcpSpeedGuard(LeafSystem):
    """The running MP's TCP speed and force bounds at the PD's rate (module docstring).

    Input ports:
        desired_state: (14,) ``[q_d, qdot_d]``, the controller's command.
        robot_state: (14,) ``[q, qdot]`` measured.
        mp_window: the sequencer's :class:`~mpic_drake.messages.MpWindow` (its active MP's
            ``tcp_speed_max``, ``guard_speed_max``, ``guard_axis_speed_max`` and ``F_max``).
        wrench_estimate: (6,) the contact wrench estimate (docs/architecture.md §3
            convention), for the force part; unconnected or non-finite: no force part (a
            non-finite estimate is the controller's fault to hold on).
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
        force_guard: whether the force part acts (:data:`FORCE_ONSET`).
    """

    def __init__(self, kinematics, kp=None, kd=None, ramp: float = RAMP,
                 force_guard: bool = True):
        super().__init__()
        if not ramp > 0:
            raise ValueError(f"TcpSpeedGuard: ramp must be > 0, got {ramp}")
        self._chain = chain_constants(kinematics)
        self._J = np.empty((1, 6, 7))  # the compiled chain's outputs for one configuration
        self._scratch = (np.empty((1, 3)), np.empty((1, 3, 3)), np.empty((1, 3)),
                         np.empty((1, 3, 7)))
        # Compiled (or loaded from numba's cache) here, not in the first guarded 1 kHz step.
        chain_kinematics_into(np.zeros((1, NQ)), *self._chain, *self._scratch[:2], self._J,
                              *self._scratch[2:])
        self._kp = np.asarray(pp.KP if kp is None else kp, dtype=float).reshape(NQ)
        self._kd = np.asarray(pp.KD if kd is None else kd, dtype=float).reshape(NQ)
        if np.any(self._kp <= 0):
            raise ValueError(f"TcpSpeedGuard: kp must be positive, got {self._kp}")
        self._ramp = float(ramp)
        self._force_guard = bool(force_guard)
        self._bounds = (None, np.full(3, np.inf))  # (MpSpec, its per-axis v_max), see _v_max
        self._desired = self.DeclareVectorInputPort(PORT_DESIRED_STATE, 2 * NQ)
        self._state = self.DeclareVectorInputPort(PORT_ROBOT_STATE, 2 * NQ)
        unset = MpWindow([0.0, 1.0], [MpSpec("unset", 0.0, 1.0)])
        self._window = self.DeclareAbstractInputPort(PORT_MP_WINDOW, AbstractValue.Make(unset))
        self._wrench = self.DeclareVectorInputPort(PORT_WRENCH_ESTIMATE, 6)
        # Both outputs read one evaluation of the law, a function of the inputs alone (no
        # time, state or parameters): the PD's 1 kHz read and the recorders' 100 Hz one
        # share it.
        inputs = {p.ticket() for p in (self._desired, self._state, self._window, self._wrench)}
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
        v_max = self._v_max(mp)
        f_max = mp.F_max[:3]
        force = None
        if (self._force_guard and np.isfinite(f_max).any()
                and self._wrench.HasValue(context)):
            force = np.asarray(self._wrench.Eval(context))[:3]
            # Non-finite, or under the onset: no force part, and (without a speed bound) no
            # kinematics in this 1 kHz step.
            if not (np.all(np.isfinite(force)) and over_onset(force, f_max)):
                force = None
        if not np.isfinite(v_max).any() and force is None:
            return x_d, 0.0, 0.0
        x = np.asarray(self._state.Eval(context))
        if not np.all(np.isfinite(x)):
            return x_d, 0.0, float("nan")
        q, qdot = x[:NQ], x[NQ:]
        p, R, p_el, J_el = self._scratch
        chain_kinematics_into(q[None], *self._chain, p, R, self._J, p_el, J_el)
        J = self._J[0]
        q_d, beta, speed = guarded_desired(q, qdot, x_d[:NQ], x_d[NQ:], J, self._kp,
                                           self._kd, v_max, _ALL_AXES, self._ramp, force, f_max)
        if beta == 0.0:
            return x_d, 0.0, speed
        return np.concatenate([q_d, x_d[NQ:]]), beta, speed

    def _v_max(self, mp: MpSpec) -> np.ndarray:
        """(3,) the bound on each world axis: the smallest of ``mp``'s ``tcp_speed_max``,
        ``guard_speed_max`` and ``guard_axis_speed_max``. Computed when the running MP's spec
        changes, not in every 1 kHz step (an MpSpec is immutable: its identity is the key)."""
        spec, v_max = self._bounds
        if spec is not mp:
            v_max = np.minimum(min(float(mp.tcp_speed_max), float(mp.guard_speed_max)),
                               mp.guard_axis_speed_max)
            self._bounds = (mp, v_max)
        return v_max

    def _calc_desired(self, context, output: BasicVector):
        output.SetFromVector(self._cache.Eval(context)[0])

    def _calc_guard(self, context, output: BasicVector):
        _, beta, speed = self._cache.Eval(context)
        output.SetFromVector([beta, speed])
