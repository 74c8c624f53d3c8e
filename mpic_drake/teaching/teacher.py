"""The KinestheticTeacher LeafSystem: the virtual worker's hand on the robot's handle.

The paper's demonstrations are given by a worker who grabs the handle bar above the F/T sensor
and guides the robot through the task (paper §III, Fig. 2). In simulation the robot runs in
teaching mode (gravity compensation, light joint damping, no position control) and
:class:`KinestheticTeacher` turns the worker's :class:`~mpic_drake.teaching.hand_path.HandPath`
into the hand's wrench on the ``handle`` body, upstream of the F/T sensor, so the sensor measures
the task wrench only (docs/architecture.md §5). The hand wrench is the one the hand exerts on
the robot, at the TCP, world axes, ``[f (3); τ (3)]`` (docs/architecture.md §3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.plant import ExternallyAppliedSpatialForce
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem, ValueProducer

from mpic_drake.robot.kinematics import PandaKinematics
from mpic_drake.so3 import log_so3, quat_wxyz
from mpic_drake.teaching.hand_path import HandPath, PathState


@dataclass(frozen=True)
class HandImpedance:
    """The hand's 6-D spring-damper at the TCP and the limits of a human arm.

    Attributes:
        K_t, D_t: translational stiffness (N/m) and damping (N s/m), each a number or one per
            world axis (a human arm's impedance is anisotropic: it braces along the push).
        K_r, D_r: rotational stiffness (N m/rad) and damping (N m s/rad).
        f_max, tau_max: saturation of the hand's force (N) and torque (N m).
    """

    K_t: float | tuple[float, float, float] = 1000.0
    D_t: float | tuple[float, float, float] = 60.0
    K_r: float = 25.0
    D_r: float = 1.0
    f_max: float = 80.0
    tau_max: float = 8.0


class KinestheticTeacher(LeafSystem):
    """A virtual worker who guides the robot by its handle along a :class:`HandPath`.

    Hand wrench at the TCP, world axes (the spring-damper of :class:`HandImpedance`):

        f = K_t (p* − p) + D_t (v* − v) + f_press(t),
        τ = K_r Log(R* Rᵀ) + D_r (ω* − ω),

    saturated to ``f_max`` / ``tau_max``, with ``p, R, v, ω`` of the TCP from the robot state
    (the TCP twist as ``J(q) v``). It is applied to the ``handle`` body at the point that
    coincides with the TCP, which makes it the same wrench as at the handle's grip, shifted.

    Input ports:
        robot_state (14): ``[q, v]`` of the Panda.

    Output ports:
        applied_spatial_force: ``list[ExternallyAppliedSpatialForce]`` for the plant.
        hand_wrench (6): ``[f; τ]`` the hand exerts on the robot, at the TCP, world axes.
        target_pose (7): the hand's target of the TCP, ``[x, y, z, qw, qx, qy, qz]``.
        segment (1): index of the current segment (−1 once the path is done).

    The script position (abstract state) advances at ``update_period`` (guards are checked
    there: the worker's reaction time).

    Args:
        path: the worker's path.
        X_FT: (4, 4) TCP in the flange frame (``station.X_FT``).
        handle_body_index: BodyIndex of the handle in the simulation plant.
        p_HT: TCP position in the handle's body frame.
        impedance: the hand's spring-damper.
        update_period: period (s) of the script update.
    """

    def __init__(self, path: HandPath, X_FT, handle_body_index, p_HT,
                 impedance: HandImpedance = HandImpedance(), update_period: float = 0.005):
        super().__init__()
        self.set_name("kinesthetic_teacher")
        self.path = path
        self.impedance = impedance
        X_FT = X_FT.GetAsMatrix4() if isinstance(X_FT, RigidTransform) else X_FT
        self._kin = PandaKinematics(np.asarray(X_FT, dtype=float))
        self._K_t = np.broadcast_to(np.asarray(impedance.K_t, dtype=float), (3,)).copy()
        self._D_t = np.broadcast_to(np.asarray(impedance.D_t, dtype=float), (3,)).copy()
        self._handle = handle_body_index
        self._p_HT = np.asarray(p_HT, dtype=float).reshape(3)
        self._state_port = self.DeclareVectorInputPort("robot_state", 14)
        self._path_state = self.DeclareAbstractState(AbstractValue.Make(path.initial_state()))
        self.DeclarePeriodicUnrestrictedUpdateEvent(update_period, 0.0, self._advance)
        # The wrench from the robot state, the script position and the time, computed once for
        # both outputs that carry it.
        wrench_sources = {self._state_port.ticket(), self.abstract_state_ticket(self._path_state),
                          self.time_ticket()}
        self._wrench_cache = self.DeclareCacheEntry(
            "hand_wrench", ValueProducer(allocate=lambda: AbstractValue.Make(np.zeros(6)),
                                         calc=self._calc_wrench),
            prerequisites_of_calc=wrench_sources)
        wrench_ticket = {self._wrench_cache.ticket()}
        self.DeclareAbstractOutputPort(
            "applied_spatial_force",
            lambda: AbstractValue.Make([ExternallyAppliedSpatialForce()]),
            self._calc_applied_force, prerequisites_of_calc=wrench_ticket)
        self.DeclareVectorOutputPort("hand_wrench", 6, self._calc_hand_wrench,
                                     prerequisites_of_calc=wrench_ticket)
        self.DeclareVectorOutputPort("target_pose", 7, self._calc_target_pose,
                                     prerequisites_of_calc={self.abstract_state_ticket(
                                         self._path_state), self.time_ticket()})
        self.DeclareVectorOutputPort("segment", 1, self._calc_segment,
                                     prerequisites_of_calc={self.abstract_state_ticket(
                                         self._path_state)})

    # -- script ------------------------------------------------------------------------------

    def path_state(self, context) -> PathState:
        """The script position stored in ``context``."""
        return context.get_abstract_state(self._path_state).get_value()

    def is_done(self, context) -> bool:
        return self.path_state(context).done

    def _advance(self, context, state):
        q_v = self._state_port.Eval(context)
        p_WT = self.tcp_kinematics(q_v[:7])[0]
        old = self.path_state(context)
        new = self.path.advance(old, context.get_time(), p_WT)
        if new is not old:
            state.get_mutable_abstract_state(self._path_state).set_value(new)
        return EventStatus.Succeeded()

    # -- the hand's wrench -------------------------------------------------------------------

    def tcp_kinematics(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """TCP position (3,), orientation (3, 3) and Jacobian (6, 7), rows [v; omega] in world
        axes, at ``q`` (7,) (:meth:`PandaKinematics.tcp_kinematics`: no elbow Jacobian)."""
        p, R, J = self._kin.tcp_kinematics(q)
        return p[0], R[0], J[0]

    def hand_wrench(self, context) -> np.ndarray:
        """``[f; τ]`` (6,) the hand exerts on the robot, at the TCP, world axes."""
        return self._wrench_cache.Eval(context).copy()

    def _calc_wrench(self, context, value: AbstractValue) -> None:
        x = self._state_port.Eval(context)
        q, v = x[:7], x[7:]
        p, R, J = self.tcp_kinematics(q)
        twist = J @ v
        tgt = self.path.target(self.path_state(context), context.get_time())
        imp = self.impedance
        f = self._K_t * (tgt.p - p) + self._D_t * (tgt.v - twist[:3]) + tgt.f_press
        tau = imp.K_r * log_so3(tgt.R @ R.T) + imp.D_r * (tgt.w - twist[3:])
        nf, nt = np.linalg.norm(f), np.linalg.norm(tau)
        if nf > imp.f_max:
            f *= imp.f_max / nf
        if nt > imp.tau_max:
            tau *= imp.tau_max / nt
        value.set_value(np.concatenate([f, tau]))

    def _calc_hand_wrench(self, context, output: BasicVector):
        output.SetFromVector(self._wrench_cache.Eval(context))

    def _calc_applied_force(self, context, output):
        w = self._wrench_cache.Eval(context)
        force = ExternallyAppliedSpatialForce()
        force.body_index = self._handle
        force.p_BoBq_B = self._p_HT
        force.F_Bq_W = SpatialForce(tau=w[3:], f=w[:3])
        output.set_value([force])

    def _calc_target_pose(self, context, output: BasicVector):
        tgt = self.path.target(self.path_state(context), context.get_time())
        output.SetFromVector(np.concatenate([tgt.p, quat_wxyz(tgt.R)]))

    def _calc_segment(self, context, output: BasicVector):
        st = self.path_state(context)
        output.SetFromVector([float(st.k)])
