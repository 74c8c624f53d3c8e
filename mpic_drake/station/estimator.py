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
one selected by ``kind``. All its state is in the Context, the noise generator's too.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.math import SpatialForce
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.framework import BasicVector, LeafSystem

from mpic_drake.messages import PORT_ROBOT_STATE, PORT_WRENCH_ESTIMATE
from mpic_drake.robot import panda_params as pp
from mpic_drake.station.config import ESTIMATOR_KINDS as KINDS
from mpic_drake.station.config import EstimatorConfig

PORT_FT_WRENCH = "ft_wrench"
PORT_EXTERNAL_TORQUE = "external_torque"  # the observer's residual r (on the robot)


def _cross(a, b) -> list:
    """a x b for 3-vectors given as sequences of floats: the same products and differences as
    np.cross, without its per-call overhead, which is large on 3-vectors at 1 kHz."""
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def wrench_from_external_torque(J: np.ndarray, tau_ext: np.ndarray,
                                 pinv_damping2: float) -> np.ndarray:
    """The robot's wrench on the environment at the TCP from an external joint torque.

    ``tau_ext = J^T F_ext`` (Drake's sign: the environment's generalized force on the robot, the
    observer's residual ``r``) is mapped by the damped pseudo-inverse of ``J^T``,
    ``F_ext = (J J^T + lambda^2 I)^-1 J tau_ext``, and the estimate is ``-F_ext``
    (docs/architecture.md §3). The robot over LCM (``mpic_drake.hardware``) maps Franka's
    external torque through the same function.

    Args:
        J: (6, 7) TCP Jacobian, rows [v; omega], world axes.
        tau_ext: (7,) the external joint torque (N m), Drake's sign.
        pinv_damping2: lambda^2 of the damped pseudo-inverse.
    """
    F_ext = np.linalg.solve(J @ J.T + pinv_damping2 * np.eye(6), J @ tau_ext)
    return -F_ext


class NormalStream:
    """numpy's default generator (PCG64) with its whole state in 10 floats, for a Context.

    The state holds the 128-bit PCG64 state and increment as 32-bit words (exact in a double),
    then the generator's buffered 32-bit word and its flag. :meth:`normal` restores a state,
    draws and returns the state after the draw, so the draws of one seed are those of
    ``np.random.default_rng(seed).normal(...)`` called again and again.
    """

    SIZE = 10

    def __init__(self):
        # A workspace only: every draw first overwrites its state (not thread-safe).
        self._generator = np.random.Generator(np.random.PCG64(0))

    @staticmethod
    def seeded(seed: int) -> list[float]:
        """The state of ``np.random.default_rng(seed)``."""
        return NormalStream.encode(np.random.default_rng(seed).bit_generator.state)

    @staticmethod
    def encode(state: dict) -> list[float]:
        words = []
        for value in (state["state"]["state"], state["state"]["inc"]):
            words += [float((value >> (32 * i)) & 0xFFFFFFFF) for i in range(4)]
        return words + [float(state["has_uint32"]), float(state["uinteger"])]

    @staticmethod
    def decode(x) -> dict:
        w = [int(v) for v in x]
        state = sum(w[i] << (32 * i) for i in range(4))
        inc = sum(w[4 + i] << (32 * i) for i in range(4))
        return {"bit_generator": "PCG64", "state": {"state": state, "inc": inc},
                "has_uint32": w[8], "uinteger": w[9]}

    def normal(self, x, size: int) -> tuple[np.ndarray, list[float]]:
        """(``size`` standard normal draws from state ``x``, the state after them)."""
        bit_generator = self._generator.bit_generator
        bit_generator.state = self.decode(x)
        draws = self._generator.normal(0.0, 1.0, size)
        return draws, self.encode(bit_generator.state)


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

    State (discrete, one group each, updated every ``time_step``): the filtered F/T estimate,
    the observer's wrench, its residual ``r``, the previous step's ``q``, ``v`` and torque (zero
    while the observer does not run), an "initialized" flag, and the noise generator's state
    (:class:`NormalStream`; the default is seeded by ``seed``, :meth:`set_noise_seed` seeds one
    Context). A new or reset Context starts the noise stream from its seed.

    Args:
        controller_plant: finalized plant of the arm + tool stack + tool (7 dofs), with the same
            body names as the simulation plant; used for kinematics, M, C, g (own context).
        sensor_joint_index: JointIndex, in the *simulation* plant, of the weld between the
            F/T sensor (parent) and the tool (child).
        config: the estimator's settings (default EstimatorConfig()).
        time_step: update period h (s), the plant's step.
        seed: seed of the default noise stream.
        tool_body_name: the tool's body (the weld's child).
        tcp_frame_name: the TCP frame on the tool.
        run_observer: also run the observer when ``kind`` is "ft_sensor" (default: only when
            selected; ``external_torque`` then stays zero).
    """

    def __init__(self, controller_plant, sensor_joint_index, config: EstimatorConfig | None = None,
                 *, time_step: float = 1e-3, seed: int = 0, tool_body_name: str = "peg",
                 tcp_frame_name: str = "tcp", run_observer: bool | None = None):
        super().__init__()
        config = EstimatorConfig() if config is None else config
        if config.kind not in KINDS:
            raise ValueError(f"ContactForceEstimator: kind '{config.kind}' is not one of {KINDS}")
        if time_step <= 0 or config.cutoff_hz <= 0 or config.observer_gain <= 0:
            raise ValueError("ContactForceEstimator: time_step, cutoff_hz and observer_gain must "
                             "be positive")
        n = pp.NUM_JOINTS
        self._kind = config.kind
        self._h = float(time_step)
        self._plant = controller_plant
        self._ctx = controller_plant.CreateDefaultContext()  # a workspace for M, C, g, J
        self._tool = controller_plant.GetBodyByName(tool_body_name)
        self._tcp = controller_plant.GetFrameByName(tcp_frame_name, self._tool.model_instance())
        self._X_BT = self._tcp.GetFixedPoseInBodyFrame()
        self._joint_index = sensor_joint_index
        self._alpha_ft = 1.0 - np.exp(-2.0 * np.pi * config.cutoff_hz * self._h)
        self._alpha_obs = min(config.observer_gain * self._h, 1.0)
        self._noise_std = np.repeat([float(config.noise_std_force),
                                     float(config.noise_std_torque)], 3)
        self._bias = np.asarray(config.bias, dtype=float).reshape(6)
        self._remove_bias = bool(config.remove_bias)
        self._lambda2 = float(config.pinv_damping) ** 2
        self._stream = NormalStream()
        self._run_observer = (self._kind == "momentum_observer") if run_observer is None else (
            bool(run_observer))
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
        self._ft = self.DeclareDiscreteState(6)
        self._w_obs = self.DeclareDiscreteState(6)
        self._r = self.DeclareDiscreteState(n)
        self._q_prev = self.DeclareDiscreteState(n)
        self._v_prev = self.DeclareDiscreteState(n)
        self._tau_prev = self.DeclareDiscreteState(n)
        self._initialized = self.DeclareDiscreteState(1)
        self._noise = self.DeclareDiscreteState(BasicVector(NormalStream.seeded(seed)))
        self.DeclarePeriodicDiscreteUpdateEvent(self._h, 0.0, self._update)
        self.DeclareStateOutputPort(PORT_WRENCH_ESTIMATE,
                                    self._ft if self._kind == "ft_sensor" else self._w_obs)
        self.DeclareStateOutputPort(PORT_FT_WRENCH, self._ft)
        self.DeclareStateOutputPort(PORT_EXTERNAL_TORQUE, self._r)

    @property
    def kind(self) -> str:
        return self._kind

    def set_noise_seed(self, context, seed: int) -> None:
        """Starts the noise stream of ``context`` (this system's) from ``seed``."""
        context.SetDiscreteState(self._noise, NormalStream.seeded(seed))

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
        return wrench_from_external_torque(self.tcp_jacobian(q), r, self._lambda2)

    # -- events and outputs --------------------------------------------------------------------

    def _update(self, context, discrete_state):
        n = pp.NUM_JOINTS
        x = self._state_port.Eval(context)
        q, v = x[:n], x[n:]
        initialized = context.get_discrete_state(self._initialized).value()[0] > 0.5
        ft = context.get_discrete_state(self._ft).value()

        if self._reaction_port.HasValue(context):
            F_S_B = self._reaction_port.Eval(context)[int(self._joint_index)]
            raw = self.ft_raw(q, F_S_B, self._draw_noise(context, discrete_state))
            ft = raw if not initialized else ft + self._alpha_ft * (raw - ft)
            discrete_state.get_mutable_vector(self._ft).SetFromVector(ft)

        if initialized and self._run_observer:
            q_prev = context.get_discrete_state(self._q_prev).value()
            v_prev = context.get_discrete_state(self._v_prev).value()
            self._plant.SetPositions(self._ctx, q_prev)
            self._plant.SetVelocities(self._ctx, v_prev)
            M = self._plant.CalcMassMatrix(self._ctx)
            Cv = self._plant.CalcBiasTerm(self._ctx)
            tau_g = self._plant.CalcGravityGeneralizedForces(self._ctx)
            tau_prev = context.get_discrete_state(self._tau_prev).value()
            known = tau_prev + tau_g - Cv - self._damping * v
            tau_ext = (M @ (v - v_prev)) / self._h - known
            r = context.get_discrete_state(self._r).value()
            r = r + self._alpha_obs * (tau_ext - r)
            discrete_state.get_mutable_vector(self._r).SetFromVector(r)
            discrete_state.get_mutable_vector(self._w_obs).SetFromVector(
                self.wrench_from_residual(q, r))

        discrete_state.get_mutable_vector(self._q_prev).SetFromVector(q)
        discrete_state.get_mutable_vector(self._v_prev).SetFromVector(v)
        discrete_state.get_mutable_vector(self._initialized).SetFromVector([1.0])
        if self._run_observer:
            # Only the observer needs the torque of the coming step (so the F/T estimate alone
            # leaves the PD's output unevaluated here).
            discrete_state.get_mutable_vector(self._tau_prev).SetFromVector(
                self._tau_port.Eval(context))

    def _draw_noise(self, context, discrete_state) -> np.ndarray:
        """The sensor noise of this step, [f (3), m (3)], from the Context's stream (advanced in
        ``discrete_state``); without noise nothing is drawn (adding the zeros a draw would be
        scaled to changes no reading)."""
        if not self._noise_std.any():
            return np.zeros(6)
        draws, after = self._stream.normal(context.get_discrete_state(self._noise).value(), 6)
        discrete_state.get_mutable_vector(self._noise).SetFromVector(after)
        return draws * self._noise_std
