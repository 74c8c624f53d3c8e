"""Contact-wrench estimation at the TCP: the F/T sensor and a generalized-momentum observer.

Both estimate the wrench the robot exerts on the environment at the TCP, world axes,
``[f_x, f_y, f_z, m_x, m_y, m_z]`` (docs/architecture.md §3: pressing down on the board reads ``f_z
< 0``).

(a) F/T sensor. The tool hangs below the sensor on a weld (paper §III: handle -> sensor -> tool,
    so the sensor sees only the task wrench). The plant's reaction wrench of that weld is the
    force the sensor exerts on the tool, ``F_S``. With the tool quasi-static,
    ``F_S + F_g + F_env = 0`` (tool weight ``F_g``, environment on tool ``F_env``), so the wrench
    on the environment is ``-F_env = F_S + F_g``: the reading with the tool weight removed. A
    simulated sensor bias and white noise (seeded) are added to the reading in the sensor frame,
    the calibrated bias is removed, the result is shifted to the TCP, rotated to world axes and
    low-pass filtered (first order, cutoff ``f_c``).

(b) Generalized-momentum observer (De Luca and Mattone, ICRA 2005) in the discrete form that
    matches the plant's time stepping: the momentum balance of one step,

        M(q_k) (v_{k+1} - v_k) = h (tau_k + tau_g(q_k) - C(q_k, v_k) v_k - D v_{k+1} + tau_ext),

    gives the residual ``r`` as a first-order filter of ``tau_ext`` with gain ``K_O``
    (``r_{k+1} = r_k + K_O h (tau_ext,k - r_k)``). It is mapped to the TCP by the damped
    pseudo-inverse of ``J^T``: ``F_ext = (J J^T + lambda^2 I)^-1 J r`` (the environment's wrench
    on the robot), and the estimate is ``-F_ext``. It needs no sensor, but sees every external
    force (also a human's hand on the handle).

The system always computes the F/T estimate (output ``ft_wrench``); ``wrench_estimate`` is the
one selected by ``kind``.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import LeafSystem

from mpic_drake.messages import PORT_ROBOT_STATE, PORT_WRENCH_ESTIMATE
from mpic_drake.robot import panda_params as pp
from mpic_drake.station.config import ESTIMATOR_KINDS as KINDS

PORT_FT_WRENCH = "ft_wrench"


def _cross(a, b) -> list:
    """a x b for 3-vectors given as sequences of floats (np.cross costs ~30 us a call, too much
    at 1 kHz; the same products and differences as np.cross)."""
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


class ContactForceEstimator(LeafSystem):
    """Estimates the TCP wrench from the F/T weld's reaction or from a momentum observer.

    Input ports:
        robot_state: (14,) [q, v].
        commanded_torque: (7,) the torques applied to the arm over the coming step.
        reaction_forces: the plant's joint reaction forces (list of SpatialForce).
    Output ports:
        wrench_estimate: (6,) the selected estimate (docs/architecture.md §3 convention).
        ft_wrench: (6,) the filtered F/T estimate.
        external_torque: (7,) the observer's residual ``r`` (estimate of tau_ext).

    Args:
        controller_plant: finalized plant of the arm + tool stack + tool (7 dofs), with the same
            body names as the simulation plant; used for kinematics, M, C, g (own context).
        sensor_joint_index: JointIndex, in the *simulation* plant, of the weld between the
            F/T sensor (parent) and the tool (child).
        tool_body_name: the tool's body (the weld's child).
        tcp_frame_name: the TCP frame on the tool.
        kind: "ft_sensor" or "momentum_observer".
        time_step: update period h (s), the plant's step.
        cutoff_hz: first-order low-pass cutoff of the F/T estimate (Hz).
        noise_std: (force N, torque N m) standard deviations of the simulated sensor noise.
        bias: (6,) simulated sensor offset [f, m] in the sensor frame.
        remove_bias: subtract the calibrated ``bias`` again (a tared sensor).
        observer_gain: K_O (1/s) of the momentum observer.
        pinv_damping: lambda of the damped pseudo-inverse.
        seed: seed of the noise generator (the stream lives in the system, so a second
            simulation with the same system continues it rather than repeating it).
        run_observer: also run the observer when ``kind`` is "ft_sensor" (default: only when
            selected; ``external_torque`` then stays zero).
    """

    def __init__(self, controller_plant, sensor_joint_index, tool_body_name: str = "peg",
                 tcp_frame_name: str = "tcp", kind: str = "ft_sensor", time_step: float = 1e-3,
                 cutoff_hz: float = 50.0, noise_std=(0.0, 0.0), bias=None,
                 remove_bias: bool = True, observer_gain: float = 100.0,
                 pinv_damping: float = 0.01, seed: int = 0, run_observer: bool | None = None):
        super().__init__()
        if kind not in KINDS:
            raise ValueError(f"ContactForceEstimator: kind '{kind}' is not one of {KINDS}")
        if time_step <= 0 or cutoff_hz <= 0 or observer_gain <= 0:
            raise ValueError("ContactForceEstimator: time_step, cutoff_hz and observer_gain must "
                             "be positive")
        n = pp.NUM_JOINTS
        self._kind = kind
        self._h = float(time_step)
        self._plant = controller_plant
        self._ctx = controller_plant.CreateDefaultContext()
        self._tool = controller_plant.GetBodyByName(tool_body_name)
        self._tcp = controller_plant.GetFrameByName(tcp_frame_name, self._tool.model_instance())
        self._X_BT = self._tcp.GetFixedPoseInBodyFrame()
        self._joint_index = sensor_joint_index
        self._alpha_ft = 1.0 - np.exp(-2.0 * np.pi * cutoff_hz * self._h)
        self._alpha_obs = min(observer_gain * self._h, 1.0)
        self._noise_std = np.repeat(np.asarray(noise_std, dtype=float).reshape(2), 3)
        self._bias = np.zeros(6) if bias is None else np.asarray(bias, dtype=float).reshape(6)
        self._remove_bias = bool(remove_bias)
        self._lambda2 = float(pinv_damping) ** 2
        self._rng = np.random.default_rng(seed)
        self._run_observer = (kind == "momentum_observer") if run_observer is None else bool(
            run_observer)
        # Tool weight: mass and centre of mass in the tool frame (the sensor's load).
        self._p_Bcm = self._tool.default_com()
        g = np.asarray(controller_plant.gravity_field().gravity_vector(), dtype=float)
        self._f_g = (self._tool.default_mass() * g).tolist()  # the tool's weight (N)
        self._damping = np.array([controller_plant.get_joint(j).default_damping()
                                  for j in controller_plant.GetJointIndices()
                                  if controller_plant.get_joint(j).num_velocities() == 1])
        if self._damping.shape != (n,):
            raise ValueError("ContactForceEstimator: the controller plant must have 7 joints")

        self._state_port = self.DeclareVectorInputPort(PORT_ROBOT_STATE, 2 * n)
        self._tau_port = self.DeclareVectorInputPort("commanded_torque", n)
        self._reaction_port = self.DeclareAbstractInputPort(
            "reaction_forces", AbstractValue.Make([SpatialForce()]))
        # State: [ft (6), observer wrench (6), r (7), q_prev (7), v_prev (7), tau_prev (7), init];
        # tau_prev stays zero while the observer does not run.
        self._n_state = 6 + 6 + 4 * n + 1
        self._xd = self.DeclareDiscreteState(self._n_state)
        self.DeclarePeriodicDiscreteUpdateEvent(self._h, 0.0, self._update)
        self.DeclareVectorOutputPort(PORT_WRENCH_ESTIMATE, 6, self._calc_estimate,
                                     prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort(PORT_FT_WRENCH, 6, self._calc_ft,
                                     prerequisites_of_calc={self.xd_ticket()})
        self.DeclareVectorOutputPort("external_torque", n, self._calc_residual,
                                     prerequisites_of_calc={self.xd_ticket()})

    @property
    def kind(self) -> str:
        return self._kind

    # -- the two estimates ---------------------------------------------------------------------

    def _tool_poses(self, q):
        self._plant.SetPositions(self._ctx, q)
        X_WB = self._plant.EvalBodyPoseInWorld(self._ctx, self._tool)
        return X_WB, X_WB @ self._X_BT

    def ft_raw(self, q: np.ndarray, F_S_B: SpatialForce, noise: np.ndarray) -> np.ndarray:
        """Unfiltered F/T estimate at the TCP, world axes, from the sensor's force on the tool
        ``F_S_B`` (at the tool frame's origin, tool axes)."""
        reading = np.concatenate([F_S_B.translational(), F_S_B.rotational()])
        reading = reading + self._bias + noise
        if self._remove_bias:
            reading = reading - self._bias
        X_WB, X_WT = self._tool_poses(q)
        M_WB = X_WB.GetAsMatrix34()
        R_WB = M_WB[:, :3]
        f_W = (R_WB @ reading[:3]).tolist()
        m_W = (R_WB @ reading[3:]).tolist()
        p_WB, p_WT = M_WB[:, 3].tolist(), X_WT.translation().tolist()
        # Shift the sensor's wrench from the tool origin to the TCP: m_T = m_B + (p_B - p_T) x f.
        m_T = _cross([p_WB[i] - p_WT[i] for i in range(3)], f_W)
        # Add the tool weight at the TCP: the wrench on the environment is F_S + F_g.
        f_g = self._f_g
        p_Wcm = (X_WB @ self._p_Bcm).tolist()
        m_g = _cross([p_Wcm[i] - p_WT[i] for i in range(3)], f_g)
        return np.array([f_W[0] + f_g[0], f_W[1] + f_g[1], f_W[2] + f_g[2],
                         (m_W[0] + m_T[0]) + m_g[0], (m_W[1] + m_T[1]) + m_g[1],
                         (m_W[2] + m_T[2]) + m_g[2]])

    def tcp_jacobian(self, q: np.ndarray) -> np.ndarray:
        """(6, 7) TCP Jacobian, rows [v; omega], world axes, from the controller plant."""
        self._plant.SetPositions(self._ctx, q)
        J = self._plant.CalcJacobianSpatialVelocity(
            self._ctx, JacobianWrtVariable.kV, self._tcp, np.zeros(3),
            self._plant.world_frame(), self._plant.world_frame())
        return np.vstack([J[3:], J[:3]])

    def wrench_from_residual(self, q: np.ndarray, r: np.ndarray) -> np.ndarray:
        """The robot's wrench on the environment from the residual r = J^T F_ext."""
        J = self.tcp_jacobian(q)
        F_ext = np.linalg.solve(J @ J.T + self._lambda2 * np.eye(6), J @ r)
        return -F_ext

    # -- events and outputs --------------------------------------------------------------------

    def _update(self, context, discrete_state):
        n = pp.NUM_JOINTS
        xd = context.get_discrete_state(self._xd).get_value().copy()
        x = self._state_port.Eval(context)
        q, v = x[:n], x[n:]
        ft, w_obs, r = xd[:6], xd[6:12], xd[12:19]
        q_prev, v_prev, tau_prev = xd[19:26], xd[26:33], xd[33:40]
        initialized = xd[40] > 0.5

        if self._reaction_port.HasValue(context):
            F_S_B = self._reaction_port.Eval(context)[int(self._joint_index)]
            noise = self._rng.normal(0.0, 1.0, 6) * self._noise_std
            raw = self.ft_raw(q, F_S_B, noise)
            ft = raw if not initialized else ft + self._alpha_ft * (raw - ft)

        if initialized and self._run_observer:
            self._plant.SetPositions(self._ctx, q_prev)
            self._plant.SetVelocities(self._ctx, v_prev)
            M = self._plant.CalcMassMatrix(self._ctx)
            Cv = self._plant.CalcBiasTerm(self._ctx)
            tau_g = self._plant.CalcGravityGeneralizedForces(self._ctx)
            known = tau_prev + tau_g - Cv - self._damping * v
            tau_ext = (M @ (v - v_prev)) / self._h - known
            r = r + self._alpha_obs * (tau_ext - r)
            w_obs = self.wrench_from_residual(q, r)

        xd[:6], xd[6:12], xd[12:19] = ft, w_obs, r
        xd[19:26], xd[26:33], xd[40] = q, v, 1.0
        if self._run_observer:
            # Only the observer needs the torque of the coming step (so the F/T estimate alone
            # leaves the PD's output unevaluated here).
            xd[33:40] = self._tau_port.Eval(context)
        discrete_state.get_mutable_vector(self._xd).SetFromVector(xd)

    def _calc_estimate(self, context, output):
        xd = context.get_discrete_state(self._xd).get_value()
        output.SetFromVector(xd[:6] if self._kind == "ft_sensor" else xd[6:12])

    def _calc_ft(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._xd).get_value()[:6])

    def _calc_residual(self, context, output):
        output.SetFromVector(context.get_discrete_state(self._xd).get_value()[12:19])
