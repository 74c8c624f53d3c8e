"""Gauss-Newton linearisation of the MPIC-PF OCP over the horizon (docs/architecture.md §4.3).

:class:`HorizonLinearizer` turns one cycle's :class:`MpcProblem` and a guess into the blocks of
the Gauss-Newton QP (:class:`HorizonQp`), vectorised over the knots; :mod:`~mpic_drake.mpc.qp`
writes them into the sparse QP.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mpic_drake.messages import MpWindow, PathReference
from mpic_drake.mpc.cost import YS, CostData, tracking_cost
from mpic_drake.mpc.ocp import IF, IQ, IS, ISD, KnotData, MpicModel, Trajectory, slice_knots


@dataclass
class MpcProblem:
    """One cycle's problem: the measured initial state and the abstract inputs.

    Attributes:
        z_init: (22,) measured/propagated initial state.
        reference: the path reference to track.
        window: the MP window.
        mp_index_s: if given, (N + 1,) progress values at which ``psi`` is frozen (for a frozen
            problem, e.g. comparing solvers); by default the MPs follow the linearisation point.
    """

    z_init: np.ndarray
    reference: PathReference
    window: MpWindow
    mp_index_s: np.ndarray | None = None


@dataclass
class HorizonQp:
    """The Gauss-Newton QP of one linearisation, as per-knot blocks (backend independent).

    Knot arrays of the state cost run over k = 1..N, dynamics and inputs over k = 0..N-1.
    """

    kd: KnotData  # MP data at knots 0..N
    G: np.ndarray  # (N, 7, 6) coefficient of F_k in q_{k+1}
    KJ: np.ndarray  # (N, 6, 7) coefficient of qdot_d,k in F_{k+1}
    Hy: np.ndarray  # (N, 14, 14) state Hessian over [q, F, s], knots 1..N
    gy: np.ndarray  # (N, 14) its gradient
    H_sd: np.ndarray  # (N,) sdot curvature
    g_sd: np.ndarray  # (N,) sdot gradient
    R_w: np.ndarray  # (N, 8) input weights
    const: float  # constant term of the objective
    J_el: np.ndarray  # (N, 3, 7) elbow Jacobians at knots 1..N
    o_el: np.ndarray  # (N, 3) elbow offsets p_e - J_e q_bar
    J_tcp: np.ndarray  # (N, 3, 7) TCP translational Jacobians at knots 1..N
    o_tcp: np.ndarray  # (N, 3)
    J_v0: np.ndarray  # (N, 3, 7) TCP translational Jacobians at knots 0..N-1 (speed rows)
    J_vF0: np.ndarray  # (N, 3, 6) -a J_v D^-1 J^T at knots 0..N-1 (F-columns of the speed rows)


class HorizonLinearizer:
    """Linearises the OCP around a guess, vectorised over the horizon.

    Args:
        model: the §4.3 model (holds the kinematics and the OCP constants).
    """

    def __init__(self, model: MpicModel):
        self.model = model
        self.cfg = model.cfg

    def linearize(self, problem: MpcProblem, guess: Trajectory) -> HorizonQp:
        """Builds the Gauss-Newton QP blocks around ``guess`` (whose z_0 is the measured state)."""
        cfg, model = self.cfg, self.model
        z = guess.z
        s_sel = z[:, IS] if problem.mp_index_s is None else problem.mp_index_s
        kd = KnotData.from_window(problem.window, s_sel)
        kin = model.kin.evaluate(z[:, IQ])  # knots 0..N at once
        kd0 = slice_knots(kd, slice(0, -1))
        kd1 = slice_knots(kd, slice(1, None))
        # Dynamics blocks at knots 0..N-1.
        kin0 = slice_knots(kin, slice(0, -1))
        G, KJ = model.force_terms(kin0, kd0.S, kd0.K_e, kd0.active)
        # Stage cost at knots 1..N.
        kin1 = slice_knots(kin, slice(1, None))
        cd: CostData = tracking_cost(cfg, z[1:], kin1, problem.reference, kd1, s_sel[1:])
        y = np.concatenate([z[1:, IQ], z[1:, IF], z[1:, IS:IS + 1]], axis=1)
        d = cd.r - np.einsum("kri,ki->kr", cd.Jr, y)
        JW = cd.Jr * cd.W[:, :, None]
        Hy = np.swapaxes(JW, 1, 2) @ cd.Jr
        gy = np.einsum("kri,kr->ki", JW, d)
        const = 0.5 * np.einsum("kr,kr->", cd.W, d * d)
        s_bar = z[1:, IS]
        Hy[:, YS, YS] += cd.s_curv
        gy[:, YS] += cd.s_grad - cd.s_curv * s_bar
        hv = cd.value - 0.5 * np.einsum("kr,kr->k", cd.W, cd.r**2) \
            - 0.5 * cd.sd_w * (z[1:, ISD] - cd.sd_ref) ** 2  # Huber value at s_bar
        const += np.sum(hv - cd.s_grad * s_bar + 0.5 * cd.s_curv * s_bar**2)
        const += 0.5 * np.sum(cd.sd_w * cd.sd_ref**2)
        R_w = kd0.input_weights()
        J_el = kin1.J_elbow
        o_el = kin1.p_elbow - np.einsum("kij,kj->ki", J_el, z[1:, IQ])
        J_t = kin1.J_tcp[:, :3]
        o_t = kin1.p_tcp - np.einsum("kij,kj->ki", J_t, z[1:, IQ])
        J_v0, J_vF0 = predicted_speed_terms(model, kin0.J_tcp, kd0.active)
        return HorizonQp(kd=kd, G=G, KJ=KJ, Hy=Hy, gy=gy, H_sd=cd.sd_w,
                         g_sd=-cd.sd_w * cd.sd_ref, R_w=R_w, const=float(const), J_el=J_el,
                         o_el=o_el, J_tcp=J_t, o_tcp=o_t, J_v0=J_v0, J_vF0=J_vF0)


def predicted_speed_terms(model: MpicModel, J: np.ndarray,
                          active: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Coefficients of the predicted TCP velocity ``J_v qdot`` for frozen ``J`` (eq. (8b)).

    ``J_v qdot = J_v qdot_d + J_v K_D (q_d - q) + J_vF F`` with the joint equation of the model.

    Args:
        model: the §4.3 model (``K_D``, ``D^-1``).
        J: (K, 6, 7) TCP Jacobians at the knots.
        active: (K,) whether force control is active (``a`` of the model).

    Returns:
        (J_v (K, 3, 7), J_vF (K, 3, 6) = -a J_v D^-1 J^T).
    """
    J_v = J[:, :3]
    J_vF = -(J_v * model.D_inv) @ np.swapaxes(J, 1, 2)
    J_vF *= np.asarray(active, dtype=float)[:, None, None]
    return J_v, J_vF
