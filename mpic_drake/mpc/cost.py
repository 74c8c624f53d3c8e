"""The stage cost of MPIC-PF (paper eq. (11); docs/architecture.md §4.3) and its Gauss-Newton
data, vectorised over knots, and the total cost of a plan.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mpic_drake.messages import NQ, MpWindow, PathReference
from mpic_drake.mpc.ocp import (
    IF,
    IQ,
    IQD,
    IS,
    ISD,
    NF,
    KnotData,
    MpicModel,
    OcpConfig,
    Trajectory,
    slice_knots,
)
from mpic_drake.robot.kinematics import ChainKinematics
from mpic_drake.so3 import quat_to_rot, rot_to_quat, skew

N_Q = 1.0 / np.pi  # normalisation of the joint error (authors' value)
N_F = 1.0 / 1370.0  # normalisation of the wrench error (authors' value)


def orientation_error(R: np.ndarray, R_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Error quaternion ``quat(R) * conj(quat(R_ref))`` (world axes), scalar part >= 0.

    Returns:
        (eta (K,), eps (K, 3)): its scalar and vector parts; ``eps`` is the residual of e_p.
    """
    qe = rot_to_quat(R @ np.swapaxes(R_ref, 1, 2))
    return qe[:, 0], qe[:, 1:]


def huber(x: np.ndarray, delta: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Huber function, its slope and curvature (curvature 0 on the linear branches)."""
    ax = np.abs(x)
    quad = ax <= delta
    val = np.where(quad, 0.5 * x * x, delta * (ax - 0.5 * delta))
    grad = np.where(quad, x, delta * np.sign(x))
    return val, grad, quad.astype(float)


# Local variables of the tracking residuals at one knot: y = [q (7), F (6), s].
YQ = slice(0, NQ)
YF = slice(NQ, NQ + NF)
YS = NQ + NF
NY = YS + 1
NR = 19  # residuals: r_q (7), r_t (3), r_o (3), r_F (6)


@dataclass
class CostData:
    """Gauss-Newton data of the stage cost at the knots (one row per knot).

    Attributes:
        r: (K, 19) tracking residuals [r_q, r_t, r_o, r_F].
        Jr: (K, 19, 14) their Jacobian w.r.t. y = [q, F, s].
        W: (K, 19) their weights (MP weights times the objective masks).
        s_grad, s_curv: (K,) slope and curvature of the Huber term in s.
        sd_w, sd_ref: (K,) weight and reference of the path-speed term.
        value: (K,) stage cost at the linearisation point (inputs excluded).
    """

    r: np.ndarray
    Jr: np.ndarray
    W: np.ndarray
    s_grad: np.ndarray
    s_curv: np.ndarray
    sd_w: np.ndarray
    sd_ref: np.ndarray
    value: np.ndarray


def sdot_reference(cfg: OcpConfig, sdot_ref: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Path-speed reference capped by a braking profile towards ``s_f`` (see ``OcpConfig``)."""
    return np.minimum(sdot_ref, np.sqrt(2.0 * cfg.sdot_brake * np.maximum(cfg.s_final - s, 0.0)))


def tracking_cost(cfg: OcpConfig, z: np.ndarray, kin: ChainKinematics, reference: PathReference,
                  kd: KnotData, s_sel: np.ndarray | None = None) -> CostData:
    """Residuals of eq. (11) at K knots, with the references at each knot's predicted ``s``.

    The stage cost of one MP, per knot with the MP chosen by ``psi`` of eq. (10)::

        l = 1/2 |N_q (q - q*(s))|^2_Qq + 1/2 |e_p|^2_Qp + 1/2 |N_F (F - F*(s))|^2_QF
            + 1/2 |qdot_d|^2_R + Q_s huber(s - s_f) + 1/2 Q_sdot (sdot - sdot_ref)^2
            + 1/2 R_s sddot^2

    with ``N_q = I / pi``, ``N_F = I / 1370`` (the authors' normalisation) and ``e_p = [t - t*;
    vector part of the error quaternion quat(q) * conj(quat*)]`` in world axes. The references
    enter the linearisation with their ``s``-slopes (the path-following coupling). The input
    terms are :func:`input_cost`.

    Args:
        cfg: OCP constants.
        z: (K, 22) states at the knots.
        kin: kinematics at ``z[:, q]``.
        reference: the path reference (``s``-derivatives enter the Jacobian).
        kd: the MP data of the knots.
        s_sel: progress values at which the MPs and the speed reference are chosen (frozen
            in the linearisation like ``psi``); default ``z[:, s]``.

    Returns:
        The :class:`CostData`.
    """
    K = z.shape[0]
    s = z[:, IS]
    ref = reference.evaluate(np.clip(s, 0.0, 1.0))
    # Outside [0, 1] the reference is clipped, so its slope vanishes there.
    inside = ((s >= 0.0) & (s <= 1.0)).astype(float)[:, None]
    r = np.empty((K, NR))
    Jr = np.zeros((K, NR, NY))
    iq = np.arange(7)
    # Joint objective.
    r[:, 0:7] = N_Q * (z[:, IQ] - ref.q)
    Jr[:, iq, iq] = N_Q
    Jr[:, 0:7, 13] = -N_Q * ref.dq_ds * inside
    # Position objective.
    r[:, 7:10] = kin.p_tcp - ref.p
    Jr[:, 7:10, 0:7] = kin.J_tcp[:, :3]
    Jr[:, 7:10, 13] = -ref.dp_ds * inside
    # Orientation objective: vector part of quat(q) * conj(quat*), world axes.
    eta, eps = orientation_error(kin.R_tcp, quat_to_rot(ref.quat))
    r[:, 10:13] = eps
    Sx = skew(eps)
    eI = eta[:, None, None] * np.eye(3)
    Jr[:, 10:13, 0:7] = 0.5 * (eI - Sx) @ kin.J_tcp[:, 3:]
    Jr[:, 10:13, 13] = -0.5 * np.einsum("kij,kj->ki", eI + Sx, ref.omega_s) * inside
    # Wrench objective.
    r[:, 13:19] = N_F * (z[:, IF] - ref.wrench)
    Jr[:, 13 + np.arange(6), 7 + np.arange(6)] = N_F
    Jr[:, 13:19, 13] = -N_F * ref.dwrench_ds * inside
    W = np.concatenate([kd.Q_q * ref.has_q[:, None], kd.Q_p * ref.has_pose[:, None],
                        kd.Q_F * ref.has_wrench[:, None]], axis=1)
    hv, hg, hc = huber(s - cfg.s_final, cfg.huber_delta)
    sd_ref = sdot_reference(cfg, kd.sdot_ref, s if s_sel is None else s_sel)
    sd_err = z[:, ISD] - sd_ref
    value = (0.5 * np.einsum("kr,kr->k", W, r * r) + kd.Q_s * hv
             + 0.5 * kd.Q_sdot * sd_err**2)
    return CostData(r=r, Jr=Jr, W=W, s_grad=kd.Q_s * hg, s_curv=kd.Q_s * hc, sd_w=kd.Q_sdot,
                    sd_ref=sd_ref, value=value)


def input_cost(w: np.ndarray, R_w: np.ndarray) -> np.ndarray:
    """``1/2 |qdot_d|^2_R + 1/2 R_s sddot^2`` per knot."""
    return 0.5 * np.einsum("ku,ku->k", R_w, w * w)


def plan_cost(cfg: OcpConfig, model: MpicModel, traj: Trajectory, reference: PathReference,
              window: MpWindow, mp_index_s: np.ndarray | None = None) -> float:
    """Total cost of a plan (tracking at knots 1..N, inputs at 0..N-1), soft terms excluded.

    Args:
        mp_index_s: progress values at which the MPs are chosen (``psi`` frozen there);
            default: the plan's own ``s``.
    """
    z, w = traj.z, traj.w
    s_sel = z[:, IS] if mp_index_s is None else mp_index_s
    kd = KnotData.from_window(window, s_sel)
    kin = model.kin.evaluate(z[1:, IQ])
    kd1 = slice_knots(kd, slice(1, None))
    cd = tracking_cost(cfg, z[1:], kin, reference, kd1, s_sel[1:])
    R_w = slice_knots(kd, slice(0, -1)).input_weights()
    return float(cd.value.sum() + input_cost(w, R_w).sum()
                 + 0.5 * cfg.qd_reg * np.sum(z[1:, IQD] ** 2))
