"""The peer problem: one fixed MPIC-PF motion problem that outside solvers are timed on too
(docs/peer_problem.md), in this project's OCP and controller.

A 7-joint motion along a curved path with the §4.3 model's force control inactive, the stage
cost (11) with the peer's weights, a joint box, an elbow height bound and input and path-speed
bounds; the plant is the model itself at 1 kHz with a fixed sequence of joint noise. How the
peer's definition maps onto the project's OCP (the cost's ``dt`` factor, the orientation term,
the Huber scaling, the braking cap switched off, the discretisation) is in
docs/peer_problem.md.
"""

from __future__ import annotations

import numpy as np

from mpic_drake.dmp.tabulated import MpTable, TabulatedPathReference
from mpic_drake.messages import INF, NQ, MpSpec, MpWindow
from mpic_drake.mpc.model_plant import ModelPlant
from mpic_drake.mpc.ocp import OcpConfig
from mpic_drake.robot.kinematics import PandaKinematics
from mpic_drake.so3 import rot_to_quat

# The peer's numbers (docs/peer_problem.md).
Q0 = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785])
Q_MIN = np.array([-2.7, -1.6, -2.7, -2.9, -2.7, 0.0, -2.7])
Q_MAX = np.array([2.7, 1.6, 2.7, -0.2, 2.7, 3.6, 2.7])
N, T = 40, 0.5
DT = T / N
PATH_SAMPLES = 51
ELBOW_MARGIN = 0.02  # m above the elbow's height at q0
F_MAX, SDOT_MAX, QDOT_D_MAX, SDDOT_MAX = 15.0, 0.75, 0.25, 5.0
W_POSITION, W_ORIENTATION = 100.0, 50.0
R_QDOT_D, R_SDDOT, W_S, W_SDOT, SDOT_REF, HUBER_DELTA = 0.1, 0.1, 1.0, 2.0, 0.4, 0.001
CYCLES = 400
NOISE_STD = 1e-5  # rad, added to q after every 1 ms plant step
NOISE_SEED = 0


def path(s: np.ndarray, p0: np.ndarray) -> np.ndarray:
    """The peer's curve ``p0 + [0.12 s, 0.04 sin(pi s), -0.05 s]`` (before sampling)."""
    s = np.asarray(s, dtype=float)[..., None]
    return p0 + np.concatenate([0.12 * s, 0.04 * np.sin(np.pi * s), -0.05 * s], axis=-1)


def sampled_path(s: np.ndarray, p0: np.ndarray) -> np.ndarray:
    """``p_d(s)``: the curve sampled at 51 points and interpolated linearly (what is tracked)."""
    grid = np.linspace(0.0, 1.0, PATH_SAMPLES)
    samples = path(grid, p0)
    s = np.clip(np.asarray(s, dtype=float), 0.0, 1.0)
    return np.stack([np.interp(s, grid, samples[:, i]) for i in range(3)], axis=-1)


class PeerProblem:
    """The peer problem's kinematics, reference, MP window, OCP constants and plant.

    The peer sums ``DT * l``. The objective here is ``l`` itself (``weight_scale`` 1): the same
    minimiser, with weights of the magnitude that the soft constraints' penalties and OSQP's
    tolerances are set for. With ``weight_scale = DT`` the real-time QP stopped at its iteration
    cap in 85 of 400 cycles (p95 245 ms), with 1 in 5 (docs/peer_problem.md).

    Attributes:
        kin: the Panda's kinematics with the peer's point (the flange, 0.107 m along joint 7's
            axis from frame 7).
        p0: (3,) the point at ``Q0``. elbow_z_max: the elbow bound (m).
        reference, window: the path reference and the one MP.
        config: the OCP constants (N = 40, T = 0.5 s, the peer's Huber width, no braking cap).
    """

    def __init__(self, weight_scale: float = 1.0):
        self.weight_scale = float(weight_scale)
        self.kin = PandaKinematics()
        k0 = self.kin.evaluate(Q0[None])
        self.p0 = k0.p_tcp[0]
        self.elbow_z_max = float(k0.p_elbow[0, 2] + ELBOW_MARGIN)
        grid = np.linspace(0.0, 1.0, PATH_SAMPLES)
        p = path(grid, self.p0)
        # Slopes per segment (the interpolant's own), the last one repeated at the end.
        seg = np.diff(p, axis=0) / np.diff(grid)[:, None]
        dp = np.vstack([seg, seg[-1:]])
        quat = np.tile(rot_to_quat(k0.R_tcp)[0], (PATH_SAMPLES, 1))
        table = MpTable(p=p, dp=dp, quat=quat, omega=np.zeros((PATH_SAMPLES, 3)))
        self.reference = TabulatedPathReference([0.0, 1.0], [table])
        self.window = MpWindow([0.0, 1.0], [self.mp()])
        # Its Huber term is huber / delta; no braking cap on the path-speed reference.
        self.config = OcpConfig(N=N, T=T, huber_delta=HUBER_DELTA, sdot_brake=1e12)

    def mp(self) -> MpSpec:
        """The one MP: the peer's weights (times ``weight_scale``) and bounds."""
        w = self.weight_scale
        return MpSpec(
            "peer", 0.0, 1.0, Q_q=np.zeros(NQ),
            Q_p=w * np.array([W_POSITION] * 3 + [W_ORIENTATION] * 3), Q_F=np.zeros(6),
            R=np.full(NQ, w * R_QDOT_D), Q_s=w * W_S / HUBER_DELTA, Q_sdot=w * W_SDOT,
            R_s=w * R_SDDOT, sdot_ref=SDOT_REF, q_min=Q_MIN.copy(), q_max=Q_MAX.copy(),
            elbow_upper=np.array([INF, INF, self.elbow_z_max]),
            F_max=np.array([F_MAX] * 3 + [INF] * 3), sdot_min=-SDOT_MAX, sdot_max=SDOT_MAX,
            qdot_d_max=np.full(NQ, QDOT_D_MAX), sddot_max=SDDOT_MAX)

    def tracking_error(self, q: np.ndarray, s: np.ndarray) -> np.ndarray:
        """``|p(q) - p_d(s)|`` (m) for K configurations and progress values."""
        return np.linalg.norm(self.kin.evaluate(np.atleast_2d(q)).p_tcp
                              - sampled_path(s, self.p0), axis=-1)


class NoisyModelPlant(ModelPlant):
    """The model plant with the peer's process noise: row k of
    ``default_rng(0).normal(0, 1e-5, (20000, 7))`` is added to ``q`` after the k-th 1 ms
    step."""

    def __init__(self, kinematics: PandaKinematics, q0: np.ndarray, h: float = 1e-3):
        super().__init__(kinematics, q0, None, h)
        self._noise = np.random.default_rng(NOISE_SEED).normal(0.0, NOISE_STD, (20000, NQ))

    def _step(self, context, discrete_state):
        super()._step(context, discrete_state)
        k = int(round(context.get_time() / self._stepper.h))
        x = discrete_state.get_mutable_vector(0)
        value = x.get_value().copy()
        value[:NQ] += self._noise[k % len(self._noise)]
        x.SetFromVector(value)
