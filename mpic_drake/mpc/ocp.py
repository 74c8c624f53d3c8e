"""The optimal control problem of MPIC-PF (paper §II-A, §II-D; docs/architecture.md §4.3): the
layout of state and input, the OCP's constants, the per-knot MP data of eqs. (9)-(10) and the
§4.3 model of the PD-controlled arm (:class:`MpicModel`), vectorised over knots. The stage cost
(11) is in :mod:`~mpic_drake.mpc.cost`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mpic_drake.messages import NQ, MpWindow
from mpic_drake.robot import panda_params as pp
from mpic_drake.robot.kinematics import ChainKinematics, PandaKinematics

NF = 6  # wrench entries
# Slices of the state vector z = [q, q_d, F, s, sdot].
IQ = slice(0, NQ)
IQD = slice(NQ, 2 * NQ)
IF = slice(2 * NQ, 2 * NQ + NF)
IS = 2 * NQ + NF
ISD = IS + 1
NX = ISD + 1
# Slices of the input vector w = [qdot_d, sddot].
IV = slice(0, NQ)
IA = NQ
NU = NQ + 1

@dataclass
class OcpConfig:
    """Numbers of the OCP that do not change from one MP to the next.

    Attributes:
        N: number of shooting intervals.
        T: horizon length (s).
        kp, kd: low-level PD gains (the plant model of §4.3).
        s_final: progress at the end of the task (target of the Huber term).
        huber_delta: width of the quadratic zone of the Huber term on ``s - s_final``.
        pinv_damping: damping of the pseudo-inverse in ``K_c``.
        slack_penalty: per soft-constraint group (``q`` rad, ``progress`` 1, ``force`` N,
            ``elbow`` / ``tcp`` m, ``speed`` m/s) the exact (linear) and the quadratic penalty
            on its slack, in the group's units. The linear weight must exceed the constraint's
            multiplier for the bound to hold exactly; the quadratic one keeps the QP strictly
            convex and must stay moderate (a large one on a big excess, e.g. the force after
            an impact, keeps OSQP from converging).
        qd_reg: tiny weight on ``q_d`` (regularises the QP Hessian, no effect on the solution).
        sdot_brake: deceleration (1/s^2) of the braking profile that caps the path-speed
            reference near the end, ``sdot_ref_eff = min(sdot_ref, sqrt(2 a (s_f - s)))``;
            without it ``sdot_ref > 0`` and ``s <= 1`` conflict and ``s`` only creeps towards 1.
    """

    N: int = 40
    T: float = 0.5
    kp: np.ndarray = field(default_factory=lambda: pp.KP.copy())
    kd: np.ndarray = field(default_factory=lambda: pp.KD.copy())
    s_final: float = 1.0
    huber_delta: float = 0.05
    pinv_damping: float = 1e-2
    slack_penalty: dict = field(default_factory=lambda: {
        "q": (1e3, 1e3), "progress": (1e3, 1e3), "force": (1e2, 1e1),
        "elbow": (3e3, 1e4), "tcp": (3e3, 1e4), "speed": (1e3, 1e3)})
    qd_reg: float = 1e-8
    sdot_brake: float = 1.0

    def __post_init__(self):
        if self.N < 2 or not self.T > 0:
            raise ValueError(f"OcpConfig: need N >= 2 and T > 0, got N={self.N}, T={self.T}")
        self.kp = np.asarray(self.kp, dtype=float).reshape(NQ)
        self.kd = np.asarray(self.kd, dtype=float).reshape(NQ)

    @property
    def h(self) -> float:
        return self.T / self.N


# ------------------------------------------------------------------------------------------
# Small vectorised helpers
# ------------------------------------------------------------------------------------------

def force_gain(J: np.ndarray, kp: np.ndarray, K_e: np.ndarray, S: np.ndarray,
               damping: float) -> np.ndarray:
    """``S K_ges(q) J(q)`` of the force dynamics, for K knots at once.

    ``K_c = J^{T+} K_p J^{+}`` with the damped pseudo-inverse ``J^+ = J^T (J J^T + l^2 I)^-1``,
    ``K_ges = S (K_c + K_e)^-1 K_e K_c`` (series stiffness of controller and environment).

    Args:
        J: (K, 6, 7) TCP Jacobians. kp: (7,). K_e: (K, 6) environment stiffness.
        S: (K, 6) selection (1 on force-controlled axes).
        damping: pseudo-inverse damping ``l``.

    Returns:
        (K, 6, 7) the matrix multiplying ``qdot_d`` in ``Fdot``.
    """
    K_ges = _series_stiffness(J, kp, K_e, damping)[-1]
    return (S[:, :, None] * K_ges) @ J


def _series_stiffness(J: np.ndarray, kp: np.ndarray, K_e: np.ndarray, damping: float):
    """The parts of :func:`force_gain`: ``M = J J^T + l^2 I``, ``J^{T+} = M^-1 J`` (6x7),
    ``K_c = J^{T+} K_p J^{T+ T}``, ``N = K_c + K_e`` and ``K_ges = N^-1 K_e K_c``."""
    M = J @ np.swapaxes(J, 1, 2) + damping**2 * np.eye(6)
    Jtp = np.linalg.solve(M, J)
    K_c = (Jtp * kp) @ np.swapaxes(Jtp, 1, 2)
    N = K_c + K_e[:, :, None] * np.eye(6)
    K_ges = np.linalg.solve(N, K_e[:, :, None] * K_c)
    return M, Jtp, K_c, N, K_ges


def force_gain_derivative(J: np.ndarray, dJ: np.ndarray, kp: np.ndarray, K_e: np.ndarray,
                          S: np.ndarray, damping: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`force_gain` and its exact derivative along each joint angle.

    With ``M = J J^T + l^2 I``, ``J^{T+} = M^-1 J``, ``K_c = J^{T+} K_p J^{T+ T}``,
    ``N = K_c + K_e`` and ``K_ges = N^-1 K_e K_c``, along joint i (``dJ`` = dJ/dq_i)::

        dM      = dJ J^T + J dJ^T                 dJ^{T+} = M^-1 (dJ - dM J^{T+})
        dK_c    = dJ^{T+} K_p J^{T+ T} + J^{T+} K_p dJ^{T+ T}
        dK_ges  = N^-1 (K_e dK_c - dK_c K_ges)    d(S K_ges J) = S (dK_ges J + K_ges dJ)

    Args:
        J: (K, 6, 7) TCP Jacobians. dJ: (K, 7, 6, 7) their derivatives
            (:meth:`~mpic_drake.robot.kinematics.PandaKinematics.jacobian_derivative`).
        kp, K_e, S, damping: as in :func:`force_gain`.

    Returns:
        ``S K_ges J`` (K, 6, 7) and its derivative (K, 7, 6, 7), index 1 the joint.
    """
    M, Jtp, _, N, K_ges = _series_stiffness(J, kp, K_e, damping)
    dM = dJ @ np.swapaxes(J, 1, 2)[:, None] + J[:, None] @ np.swapaxes(dJ, 2, 3)
    dJtp = np.linalg.solve(M[:, None], dJ - dM @ Jtp[:, None])
    A = (dJtp * kp) @ np.swapaxes(Jtp, 1, 2)[:, None]
    dK_c = A + np.swapaxes(A, 2, 3)
    dK_ges = np.linalg.solve(N[:, None], K_e[:, None, :, None] * dK_c - dK_c @ K_ges[:, None])
    Sm = S[:, None, :, None]
    return (S[:, :, None] * K_ges) @ J, Sm * (dK_ges @ J[:, None] + K_ges[:, None] @ dJ)


# ------------------------------------------------------------------------------------------
# Per-knot MP data (eq. (9)-(10)) and references
# ------------------------------------------------------------------------------------------


@dataclass
class KnotData:
    """Weights and bounds of the MP that owns each knot (``psi`` of eq. (10)), shape (K, ...)."""

    mp_index: np.ndarray
    Q_q: np.ndarray
    Q_p: np.ndarray
    Q_F: np.ndarray
    R: np.ndarray
    Q_s: np.ndarray
    Q_sdot: np.ndarray
    R_s: np.ndarray
    sdot_ref: np.ndarray
    K_e: np.ndarray
    S: np.ndarray
    active: np.ndarray
    q_min: np.ndarray
    q_max: np.ndarray
    tcp_lower: np.ndarray
    tcp_upper: np.ndarray
    elbow_lower: np.ndarray
    elbow_upper: np.ndarray
    F_max: np.ndarray
    tcp_speed_max: np.ndarray
    sdot_min: np.ndarray
    sdot_max: np.ndarray
    qdot_d_max: np.ndarray
    sddot_max: np.ndarray

    @staticmethod
    def from_window(window: MpWindow, s: np.ndarray) -> KnotData:
        """Stacks the MP of each predicted progress value ``s`` (eq. (10))."""
        idx = window.index(s)
        g = window.stacked
        S = g("force_axes", idx).astype(float)
        return KnotData(
            mp_index=idx, Q_q=g("Q_q", idx), Q_p=g("Q_p", idx), Q_F=g("Q_F", idx),
            R=g("R", idx), Q_s=g("Q_s", idx), Q_sdot=g("Q_sdot", idx), R_s=g("R_s", idx),
            sdot_ref=g("sdot_ref", idx), K_e=g("K_e", idx), S=S, active=S.any(axis=1),
            q_min=g("q_min", idx), q_max=g("q_max", idx), tcp_lower=g("tcp_lower", idx),
            tcp_upper=g("tcp_upper", idx), elbow_lower=g("elbow_lower", idx),
            elbow_upper=g("elbow_upper", idx), F_max=g("F_max", idx),
            tcp_speed_max=g("tcp_speed_max", idx), sdot_min=g("sdot_min", idx),
            sdot_max=g("sdot_max", idx), qdot_d_max=g("qdot_d_max", idx),
            sddot_max=g("sddot_max", idx))

    def input_weights(self) -> np.ndarray:
        """(K, 8) weights of the inputs ``w = [qdot_d, sddot]`` in eq. (11): ``[R, R_s]``."""
        return np.concatenate([self.R, self.R_s[:, None]], axis=1)


# ------------------------------------------------------------------------------------------
# The model
# ------------------------------------------------------------------------------------------


class MpicModel:
    """The §4.3 model of the PD-controlled Panda, its contact force and the path dynamics.

    State and input (paper eqs. (1), (2))::

        z = [q (7), q_d (7), F (6), s, sdot]  (NX = 22)      w = [qdot_d (7), sddot]  (NU = 8)

    Continuous model (the authors' model, docs/architecture.md §4.3)::

        qdot   = qdot_d + K_D (q_d - q) - a D^-1 J(q)^T F     K_D = K_p / K_d, D = diag(K_d),
                                                             a = 1 while force control is active
        qdot_d = w_q
        Fdot   = K_ges(q) J(q) qdot_d                         K_ges = S (K_c + K_e)^+ K_e K_c,
                                                             K_c = J^{T+} K_p J^{+}
        sddot  = w_s

    Discrete model (step ``h = T / N``, input held over the step). With ``e = q - q_d`` the
    joint equation reads ``edot = -K_D e - a D^-1 J^T F``, which is linear once ``J(q)`` and
    ``F`` are frozen over one step; its exact solution gives::

        q+   = q_d + h qdot_d + phi (q - q_d) - gamma a D^-1 J(q)^T F,  phi = exp(-K_D h),
                                                                       gamma = (1 - phi) / K_D
        q_d+ = q_d + h qdot_d
        F+   = F + h S K_ges(q) J(q) qdot_d
        s+   = s + h sdot + h^2 / 2 sddot,   sdot+ = sdot + h sddot          (exact)

    The Gauss-Newton linearisation treats ``J(q)`` as frozen in the two force terms (their
    ``q``-derivatives are dropped): ``gamma D^-1 d(J^T F)/dq`` is about ``h |F| L / K_d`` ~ 1e-3
    next to ``phi`` ~ 0.7..0.9, and ``h d(K_ges J qdot_d)/dq`` scales with ``|qdot_d|`` and
    vanishes at rest. All other derivatives are exact (tested against finite differences in
    ``tests/test_mpc_ocp.py``).

    Args:
        kinematics: the arm's vectorised kinematics (with the tool's TCP).
        config: the OCP's constant numbers.
    """

    def __init__(self, kinematics: PandaKinematics, config: OcpConfig | None = None):
        self.kin = kinematics
        self.cfg = config or OcpConfig()
        c = self.cfg
        self.K_D = c.kp / c.kd
        self.D_inv = 1.0 / c.kd
        self.set_step(c.h)

    def set_step(self, h: float) -> None:
        """Sets the discretisation step and its exact ZOH coefficients."""
        self.h = float(h)
        self.phi = np.exp(-self.K_D * self.h)
        self.gamma = (1.0 - self.phi) / self.K_D

    # Continuous time -----------------------------------------------------------------------

    def f_continuous(self, z: np.ndarray, w: np.ndarray, S: np.ndarray, K_e: np.ndarray,
                     active: np.ndarray) -> np.ndarray:
        """``zdot = f(z, w)`` for K states at once (eq. (8b) with §4.3's model)."""
        z = np.atleast_2d(z)
        w = np.atleast_2d(w)
        kin = self.kin.evaluate(z[:, IQ])
        J = kin.J_tcp
        zd = np.zeros_like(z)
        v = w[:, IV]
        JtF = np.einsum("kri,kr->ki", J, z[:, IF])
        zd[:, IQ] = v + self.K_D * (z[:, IQD] - z[:, IQ]) - active[:, None] * self.D_inv * JtF
        zd[:, IQD] = v
        KJ = force_gain(J, self.cfg.kp, K_e, S, self.cfg.pinv_damping)
        zd[:, IF] = np.einsum("kri,ki->kr", KJ, v)
        zd[:, IS] = z[:, ISD]
        zd[:, ISD] = w[:, IA]
        return zd

    # Discrete time -------------------------------------------------------------------------

    def force_terms(self, kin: ChainKinematics, S: np.ndarray, K_e: np.ndarray,
                    active: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The two force blocks of the discrete model at the knots' configurations.

        Returns:
            G (K, 7, 6) = -gamma a D^-1 J^T (coefficient of F in q+) and
            KJ (K, 6, 7) = h S K_ges J (coefficient of qdot_d in F+).
        """
        J = kin.J_tcp
        K = J.shape[0]
        G = np.swapaxes(J, 1, 2) * (-(self.gamma * self.D_inv))[None, :, None]
        G *= active[:, None, None]
        if np.any(S):
            KJ = self.h * force_gain(J, self.cfg.kp, K_e, S, self.cfg.pinv_damping)
        else:
            KJ = np.zeros((K, 6, NQ))
        return G, KJ

    def step(self, z: np.ndarray, w: np.ndarray, S: np.ndarray, K_e: np.ndarray,
             active: np.ndarray, kin: ChainKinematics | None = None) -> np.ndarray:
        """The discrete model ``z+ = F_h(z, w)`` for K knots at once (see the module docstring)."""
        z = np.atleast_2d(z)
        w = np.atleast_2d(w)
        if kin is None:
            kin = self.kin.evaluate(z[:, IQ])
        G, KJ = self.force_terms(kin, S, K_e, active)
        return self._step_from_terms(z, w, G, KJ)

    def _step_from_terms(self, z, w, G, KJ):
        h = self.h
        v = w[:, IV]
        out = np.empty_like(z)
        qd = z[:, IQD]
        out[:, IQ] = qd + h * v + self.phi * (z[:, IQ] - qd) + np.einsum("kij,kj->ki", G,
                                                                         z[:, IF])
        out[:, IQD] = qd + h * v
        out[:, IF] = z[:, IF] + np.einsum("kij,kj->ki", KJ, v)
        out[:, IS] = z[:, IS] + h * z[:, ISD] + 0.5 * h * h * w[:, IA]
        out[:, ISD] = z[:, ISD] + h * w[:, IA]
        return out

    def linearize(self, z: np.ndarray, w: np.ndarray, S: np.ndarray, K_e: np.ndarray,
                  active: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Dense Gauss-Newton Jacobians of the discrete model (J frozen in the force terms).

        Returns:
            (A (K, 22, 22), B (K, 22, 8), z+ (K, 22)).
        """
        z = np.atleast_2d(z)
        w = np.atleast_2d(w)
        kin = self.kin.evaluate(z[:, IQ])
        G, KJ = self.force_terms(kin, S, K_e, active)
        K = z.shape[0]
        h = self.h
        A = np.zeros((K, NX, NX))
        B = np.zeros((K, NX, NU))
        iq = np.arange(7)
        A[:, iq, iq] = self.phi
        A[:, iq, 7 + iq] = 1.0 - self.phi
        A[:, IQ, IF] = G
        A[:, 7 + iq, 7 + iq] = 1.0
        A[:, 14 + np.arange(6), 14 + np.arange(6)] = 1.0
        A[:, IS, IS] = 1.0
        A[:, IS, ISD] = h
        A[:, ISD, ISD] = 1.0
        B[:, iq, iq] = h
        B[:, 7 + iq, iq] = h
        B[:, IF, IV] = KJ
        B[:, IS, IA] = 0.5 * h * h
        B[:, ISD, IA] = h
        return A, B, self._step_from_terms(z, w, G, KJ)


@dataclass
class Trajectory:
    """A plan over the horizon: states at the N + 1 knots, inputs on the N intervals."""

    z: np.ndarray  # (N + 1, 22)
    w: np.ndarray  # (N, 8)

    def copy(self) -> Trajectory:
        return Trajectory(self.z.copy(), self.w.copy())

    def shifted(self, dt: float, h: float, z0: np.ndarray | None = None) -> Trajectory:
        """The plan advanced by ``dt`` seconds (linear interpolation, last knot held).

        Args:
            dt: shift in seconds (the controller period).
            h: the knot spacing.
            z0: if given, replaces the first state (the measured state).
        """
        N = self.w.shape[0]
        t = np.arange(N + 1) + dt / h
        i0 = np.minimum(np.floor(t).astype(int), N)
        i1 = np.minimum(i0 + 1, N)
        a = (t - i0)[:, None]
        a[i0 == N] = 0.0
        z = (1 - a) * self.z[i0] + a * self.z[i1]
        tw = np.arange(N) + dt / h
        j = np.minimum(np.round(tw).astype(int), N - 1)
        w = self.w[j].copy()
        if z0 is not None:
            z[0] = z0
        return Trajectory(z, w)


def slice_knots(kd, sl: slice):
    """Knots ``sl`` of a dataclass of per-knot arrays (:class:`KnotData`, ``ChainKinematics``)."""
    return type(kd)(**{k: v[sl] for k, v in kd.__dict__.items()})
