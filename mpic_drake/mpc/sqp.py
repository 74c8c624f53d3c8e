"""Gauss-Newton real-time iteration (RTI) on a persistent sparse multiple-shooting QP
(docs/architecture.md §4.3).

Each cycle the OCP of :mod:`mpic_drake.mpc.ocp` is linearised around the previous plan shifted by
one controller period; one sparse QP is solved, warm-started, and its solution is the new plan.
The QP's sparsity pattern is fixed when the solver is built: every cycle only the numbers change,
written into the fixed CSC data vectors by precomputed fancy indices (no per-knot Python loop), and
OSQP's workspace is updated in place (``update`` + ``warm_start``).

QP variables (absolute values, not deltas)::

    x = [z_0 .. z_N (22 each), w_0 .. w_{N-1} (8 each), sigma_1 .. sigma_N (n_g each)]

Constraints::

    A_k z_k + B_k w_k - z_{k+1} = 0                    linearised dynamics, k = 0..N-1
    z_0 = z_init;  q_min <= q_d,k <= q_max;  |w| <= w_max;  sigma >= 0          (hard)
    lower <= c(x) - sigma_g^+ + sigma_g^- <= upper      soft groups, one row per bounded quantity
        and two slacks (above, below) per group and knot: q box, progress (0 <= s <= 1, sdot
        bounds), |F| <= F_max, elbow box, TCP box, TCP speed (infinity-norm polytope on
        the predicted TCP velocity J_v(q_k) qdot_k, see below)

TCP speed (a state constraint of (8c), docs/architecture.md §4.3). The bound acts on the TCP
velocity the model *predicts*, i.e. on the right-hand side of the joint equation of the state
equation (8b),

    qdot_k = qdot_d,k + K_D (q_d,k - q_k) - a D^-1 J(q_k)^T F_k,

not on the commanded ``J_v qdot_d`` alone: the PD stores ``q_d - q`` (under force control
about F / K_c, ~9 mm at 22 N) and releases it as speed when the contact gives way (a snap-fit
latch); only a bound on the predicted speed lets the plan pull ``q_d`` back and brake. With ``J``
frozen, as in the dynamics' linearisation, the row is linear in ``[q_k, q_d,k, F_k, qdot_d,k]``::

    -J_v K_D q_k + J_v K_D q_d,k - a J_v D^-1 J^T F_k + J_v qdot_d,k   (rows of knot k = 0..N-1,
                                                                         slacks of knot k + 1)

The slacks carry an exact L1 penalty plus a small quadratic one, so the QP always has a solution
while the bounds hold whenever they can.

The dynamics rows have no offset: with ``J`` frozen in the force terms, the discrete model of
:mod:`~mpic_drake.mpc.ocp` is linear in ``(z_k, w_k)``, so ``F_h(z_bar, w_bar) = A z_bar + B w_bar``
exactly and the linearisation's offset ``F_h - A z_bar - B w_bar`` vanishes.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from mpic_drake.messages import MpWindow, PathReference
from mpic_drake.mpc.ocp import (
    IF,
    IQ,
    IS,
    ISD,
    NQ,
    NU,
    NX,
    CostData,
    KnotData,
    MpicModel,
    Trajectory,
    _slice_knots,
    tracking_cost,
)

BIG = 1e20  # stands for infinity in the QP bounds (OSQP clips at its own OSQP_INFTY)


def inf_bounds(a: np.ndarray) -> np.ndarray:
    """QP bounds with the ``+-BIG`` stand-ins (anything beyond 1e19) as ``+-inf``, for Drake."""
    return np.where(a >= 1e19, np.inf, np.where(a <= -1e19, -np.inf, a))

# Soft-constraint groups, each with one slack per knot.
GROUP_Q, GROUP_PROGRESS, GROUP_FORCE, GROUP_ELBOW, GROUP_TCP, GROUP_SPEED = range(6)
GROUP_NAMES = ("q", "progress", "force", "elbow", "tcp", "speed")


def constraint_groups(window: MpWindow) -> tuple[int, ...]:
    """The soft-constraint groups that some MP of ``window`` bounds (q and progress always)."""
    groups = [GROUP_Q, GROUP_PROGRESS]
    mps = window.mps
    if any(np.isfinite(mp.F_max).any() for mp in mps):
        groups.append(GROUP_FORCE)
    if any(np.isfinite(mp.elbow_lower).any() or np.isfinite(mp.elbow_upper).any() for mp in mps):
        groups.append(GROUP_ELBOW)
    if any(np.isfinite(mp.tcp_lower).any() or np.isfinite(mp.tcp_upper).any() for mp in mps):
        groups.append(GROUP_TCP)
    if any(np.isfinite(mp.tcp_speed_max) for mp in mps):
        groups.append(GROUP_SPEED)
    return tuple(groups)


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
        kd0 = _slice_knots(kd, slice(0, -1))
        kd1 = _slice_knots(kd, slice(1, None))
        # Dynamics blocks at knots 0..N-1.
        kin0 = _slice_knots(kin, slice(0, -1))
        G, KJ = model.force_terms(kin0, kd0.S, kd0.K_e, kd0.active)
        # Stage cost at knots 1..N.
        kin1 = _slice_knots(kin, slice(1, None))
        cd: CostData = tracking_cost(cfg, z[1:], kin1, problem.reference, kd1, s_sel[1:])
        y = np.concatenate([z[1:, IQ], z[1:, IF], z[1:, IS:IS + 1]], axis=1)
        d = cd.r - np.einsum("kri,ki->kr", cd.Jr, y)
        JW = cd.Jr * cd.W[:, :, None]
        Hy = np.swapaxes(JW, 1, 2) @ cd.Jr
        gy = np.einsum("kri,kr->ki", JW, d)
        const = 0.5 * np.einsum("kr,kr->", cd.W, d * d)
        s_bar = z[1:, IS]
        Hy[:, 13, 13] += cd.s_curv
        gy[:, 13] += cd.s_grad - cd.s_curv * s_bar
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


# ------------------------------------------------------------------------------------------
# The fixed sparsity pattern
# ------------------------------------------------------------------------------------------


class _Pattern:
    """Collects the nonzeros of a sparse matrix block by block and maps them into CSC order."""

    def __init__(self, shape):
        self.shape = shape
        self._rows, self._cols, self._names, self._shapes = [], [], [], []

    def add(self, name: str, rows, cols) -> None:
        rows, cols = np.broadcast_arrays(np.asarray(rows), np.asarray(cols))
        self._rows.append(rows.ravel())
        self._cols.append(cols.ravel())
        self._names.append(name)
        self._shapes.append(rows.shape)

    def finalize(self) -> tuple[sp.csc_matrix, dict[str, np.ndarray]]:
        rows = np.concatenate(self._rows)
        cols = np.concatenate(self._cols)
        ids = np.arange(1, len(rows) + 1, dtype=float)
        M = sp.coo_matrix((ids, (rows, cols)), shape=self.shape).tocsc()
        M.sort_indices()
        if M.nnz != len(rows):
            raise RuntimeError("duplicate entries in a QP sparsity pattern")
        pos = np.empty(len(rows), dtype=np.int64)
        pos[M.data.astype(np.int64) - 1] = np.arange(M.nnz)
        out, off = {}, 0
        for name, shape in zip(self._names, self._shapes, strict=True):
            n = int(np.prod(shape))
            out[name] = pos[off:off + n].reshape(shape)
            off += n
        M.data[:] = 0.0
        return M, out


class _RowBlocks:
    """Allocates constraint rows block by block."""

    def __init__(self):
        self.m = 0
        self.blocks = {}

    def add(self, name: str, shape) -> np.ndarray:
        n = int(np.prod(shape))
        idx = np.arange(self.m, self.m + n).reshape(shape)
        self.m += n
        self.blocks[name] = idx
        return idx


class MultipleShootingQp:
    """The multiple-shooting QP with a fixed pattern; fills its CSC data from a :class:`HorizonQp`.

    Args:
        model: the §4.3 model (for the constant coefficients).
        groups: the soft-constraint groups to include (see :func:`constraint_groups`).
    """

    # The blocks of A that :meth:`fill` rewrites (the others are constant).
    VARYING_A = frozenset({"G", "KJ", "elbow", "tcp", "speed", "speed_q", "speed_qd",
                           "speed_F"})

    def __init__(self, model: MpicModel, groups: tuple[int, ...]):
        cfg = model.cfg
        N = cfg.N
        self.N, self.model, self.cfg = N, model, cfg
        self.groups = tuple(groups)
        ng = 2 * len(self.groups)  # slacks above and below per group
        self.ng = ng
        self.nz = (N + 1) * NX
        self.nw = N * NU
        self.n = self.nz + self.nw + N * ng
        kk = np.arange(N)
        Z = (np.arange(N + 1)[:, None] * NX + np.arange(NX)[None, :])  # (N+1, 22)
        W = self.nz + kk[:, None] * NU + np.arange(NU)[None, :]  # (N, 8)
        # Slacks of knot k + 1: [sigma^+ of each group, sigma^- of each group].
        SG = self.nz + self.nw + kk[:, None] * ng + np.arange(ng)[None, :]  # (N, ng)
        self.Zi, self.Wi, self.SGi = Z, W, SG
        iq = np.arange(NQ)
        i6 = np.arange(6)

        # ---- rows -------------------------------------------------------------------------
        rb = _RowBlocks()
        dyn = rb.add("dyn", (N, NX))
        fix0 = rb.add("fix0", (NX,))
        qd_box = rb.add("qd_box", (N, NQ))
        w_box = rb.add("w_box", (N, NU))
        s_pos = rb.add("slack_pos", (N, ng))
        soft = {}
        for g in self.groups:
            nrow = {GROUP_Q: NQ, GROUP_PROGRESS: 2, GROUP_FORCE: 6, GROUP_ELBOW: 3,
                    GROUP_TCP: 3, GROUP_SPEED: 3}[g]
            soft[g] = rb.add(GROUP_NAMES[g], (N, nrow))
        self.m = rb.m
        self.rows = rb.blocks
        self.soft_rows = soft
        # Row permutation of :meth:`shift_dual`: row j of knot k reads row j of knot k + 1.
        self._shift_rows = np.arange(self.m)
        src = np.minimum(kk + 1, N - 1)
        for idx in self.rows.values():
            if idx.ndim >= 2 and idx.shape[0] == N:
                self._shift_rows[idx] = idx[src]

        # ---- A pattern ----------------------------------------------------------------------
        pa = _Pattern((self.m, self.n))
        pa.add("next", dyn, Z[1:])
        pa.add("phi", dyn[:, iq], Z[:-1, iq])
        pa.add("qd_q", dyn[:, iq], Z[:-1, 7 + iq])
        pa.add("v_q", dyn[:, iq], W[:, iq])
        pa.add("G", dyn[:, iq][:, :, None], Z[:-1, 14 + i6][:, None, :])
        pa.add("qd_qd", dyn[:, 7 + iq], Z[:-1, 7 + iq])
        pa.add("v_qd", dyn[:, 7 + iq], W[:, iq])
        pa.add("F_F", dyn[:, 14 + i6], Z[:-1, 14 + i6])
        pa.add("KJ", dyn[:, 14 + i6][:, :, None], W[:, iq][:, None, :])
        pa.add("s_s", dyn[:, IS], Z[:-1, IS])
        pa.add("sd_s", dyn[:, IS], Z[:-1, ISD])
        pa.add("a_s", dyn[:, IS], W[:, 7])
        pa.add("sd_sd", dyn[:, ISD], Z[:-1, ISD])
        pa.add("a_sd", dyn[:, ISD], W[:, 7])
        pa.add("fix0", fix0, Z[0])
        pa.add("qd_box", qd_box, Z[1:, 7 + iq])
        pa.add("w_box", w_box, W)
        pa.add("slack_pos", s_pos, SG)
        ngr = len(self.groups)
        for j, g in enumerate(self.groups):
            rows, nm = soft[g], GROUP_NAMES[g]
            if g == GROUP_Q:
                pa.add(nm, rows, Z[1:, iq])
            elif g == GROUP_PROGRESS:
                pa.add(nm, rows, Z[1:, IS:ISD + 1])
            elif g == GROUP_FORCE:
                pa.add(nm, rows, Z[1:, 14 + i6])
            elif g in (GROUP_ELBOW, GROUP_TCP):
                pa.add(nm, rows[:, :, None], Z[1:, iq][:, None, :])
            else:  # speed: J_v(q_k) qdot_k of knot k (state and input) with slacks of k + 1
                pa.add(nm, rows[:, :, None], W[:, iq][:, None, :])
                pa.add(nm + "_q", rows[:, :, None], Z[:-1, iq][:, None, :])
                pa.add(nm + "_qd", rows[:, :, None], Z[:-1, 7 + iq][:, None, :])
                pa.add(nm + "_F", rows[:, :, None], Z[:-1, 14 + i6][:, None, :])
            pa.add(nm + "_above", rows, SG[:, j:j + 1])
            pa.add(nm + "_below", rows, SG[:, ngr + j:ngr + j + 1])
        self.A, self.apos = pa.finalize()
        self.Ax = self.A.data  # the one data vector updated each cycle
        ap = self.apos
        h = model.h
        Ax = self.Ax
        Ax[ap["next"]] = -1.0
        Ax[ap["phi"]] = model.phi
        Ax[ap["qd_q"]] = 1.0 - model.phi
        Ax[ap["v_q"]] = h
        Ax[ap["qd_qd"]] = 1.0
        Ax[ap["v_qd"]] = h
        Ax[ap["F_F"]] = 1.0
        Ax[ap["s_s"]] = 1.0
        Ax[ap["sd_s"]] = h
        Ax[ap["a_s"]] = 0.5 * h * h
        Ax[ap["sd_sd"]] = 1.0
        Ax[ap["a_sd"]] = h
        for nm in ("fix0", "qd_box", "w_box", "slack_pos"):
            Ax[ap[nm]] = 1.0
        for g in self.groups:
            nm = GROUP_NAMES[g]
            Ax[ap[nm + "_above"]] = -1.0
            Ax[ap[nm + "_below"]] = 1.0
            if g in (GROUP_Q, GROUP_PROGRESS, GROUP_FORCE):
                Ax[ap[nm]] = 1.0

        # ---- P pattern (upper triangle) -----------------------------------------------------
        # Local y = [q (7), F (6), s] at knots 1..N; structural pairs a <= b.
        pairs = [(a, b) for a in range(7) for b in range(a, 7)]
        pairs += [(a, 13) for a in range(7)] + [(7 + j, 7 + j) for j in range(6)]
        pairs += [(7 + j, 13) for j in range(6)] + [(13, 13)]
        self._pa = np.array([p[0] for p in pairs])
        self._pb = np.array([p[1] for p in pairs])
        ycols = np.concatenate([Z[1:, iq], Z[1:, 14 + i6], Z[1:, IS:IS + 1]], axis=1)  # (N, 14)
        self.ycols = ycols
        pp_ = _Pattern((self.n, self.n))
        pp_.add("Hy", ycols[:, self._pa], ycols[:, self._pb])
        pp_.add("Hsd", Z[1:, ISD], Z[1:, ISD])
        pp_.add("Hqd", Z[1:, 7 + iq], Z[1:, 7 + iq])
        pp_.add("Hw", W, W)
        pp_.add("Hsl", SG, SG)
        self.P, self.ppos = pp_.finalize()
        self.Px = self.P.data
        P_cols = np.repeat(np.arange(self.n), np.diff(self.P.indptr))
        self.P_diag_pos = np.flatnonzero(self.P.indices == P_cols)  # diagonal's places in Px
        self.P_diag_cols = P_cols[self.P_diag_pos]
        self.Px[self.ppos["Hqd"]] = cfg.qd_reg
        l1 = np.array([cfg.slack_penalty[GROUP_NAMES[g]][0] for g in self.groups] * 2)
        l2 = np.array([cfg.slack_penalty[GROUP_NAMES[g]][1] for g in self.groups] * 2)
        self.Px[self.ppos["Hsl"]] = np.broadcast_to(l2, SG.shape)
        self.qvec = np.zeros(self.n)
        self.qvec[SG] = l1
        self.l = np.full(self.m, -BIG)
        self.u = np.full(self.m, BIG)
        self.l[s_pos.ravel()] = 0.0
        self.l[dyn.ravel()] = 0.0  # dynamics rows: no offset (see the module docstring)
        self.u[dyn.ravel()] = 0.0

    # ------------------------------------------------------------------------------------------

    def fill(self, qp: HorizonQp, z_init: np.ndarray) -> None:
        """Writes one linearisation into ``Px``, ``qvec``, ``Ax``, ``l``, ``u`` in place."""
        ap, Ax, lo_, up_ = self.apos, self.Ax, self.l, self.u
        Ax[ap["G"]] = qp.G
        Ax[ap["KJ"]] = qp.KJ
        r0 = self.rows["fix0"]
        lo_[r0] = z_init
        up_[r0] = z_init
        kd = qp.kd
        kd0 = slice(0, -1)
        kd1 = slice(1, None)
        rq = self.rows["qd_box"]
        lo_[rq] = kd.q_min[kd1]
        up_[rq] = kd.q_max[kd1]
        rw = self.rows["w_box"]
        wmax = np.concatenate([kd.qdot_d_max[kd0], kd.sddot_max[kd0][:, None]], axis=1)
        lo_[rw] = -wmax
        up_[rw] = wmax
        for g in self.groups:
            rows, nm = self.soft_rows[g], GROUP_NAMES[g]
            if g == GROUP_Q:
                ub, lb = kd.q_max[kd1], kd.q_min[kd1]
            elif g == GROUP_PROGRESS:
                ub = np.stack([np.ones(self.N), kd.sdot_max[kd1]], axis=1)
                lb = np.stack([np.zeros(self.N), kd.sdot_min[kd1]], axis=1)
            elif g == GROUP_FORCE:
                ub, lb = kd.F_max[kd1], -kd.F_max[kd1]
            elif g == GROUP_ELBOW:
                Ax[ap[nm]] = qp.J_el
                ub, lb = kd.elbow_upper[kd1] - qp.o_el, kd.elbow_lower[kd1] - qp.o_el
            elif g == GROUP_TCP:
                Ax[ap[nm]] = qp.J_tcp
                ub, lb = kd.tcp_upper[kd1] - qp.o_tcp, kd.tcp_lower[kd1] - qp.o_tcp
            else:
                JvKD = qp.J_v0 * self.model.K_D
                Ax[ap[nm]] = qp.J_v0
                Ax[ap[nm + "_q"]] = -JvKD
                Ax[ap[nm + "_qd"]] = JvKD
                Ax[ap[nm + "_F"]] = qp.J_vF0
                vmax = np.repeat(kd.tcp_speed_max[kd0][:, None], 3, axis=1)
                ub, lb = vmax, -vmax
            up_[rows] = np.minimum(ub, BIG)
            lo_[rows] = np.maximum(lb, -BIG)
        pp, Px, qv = self.ppos, self.Px, self.qvec
        Px[pp["Hy"]] = qp.Hy[:, self._pa, self._pb]
        Px[pp["Hsd"]] = qp.H_sd
        Px[pp["Hw"]] = qp.R_w
        qv[self.ycols] = qp.gy
        qv[self.Zi[1:, ISD]] = qp.g_sd

    def pack(self, traj: Trajectory) -> np.ndarray:
        """Primal vector of a plan (slacks zero)."""
        x = np.zeros(self.n)
        x[: self.nz] = traj.z.ravel()
        x[self.nz: self.nz + self.nw] = traj.w.ravel()
        return x

    def unpack(self, x: np.ndarray) -> Trajectory:
        return Trajectory(x[: self.nz].reshape(self.N + 1, NX).copy(),
                          x[self.nz: self.nz + self.nw].reshape(self.N, NU).copy())

    def slacks(self, x: np.ndarray) -> np.ndarray:
        return x[self.nz + self.nw:].reshape(self.N, self.ng)

    def objective(self, x: np.ndarray, const: float) -> float:
        """``1/2 x' P x + q' x + const`` with ``P`` stored as its upper triangle."""
        xd = x[self.P_diag_cols]
        quad = 2.0 * (x @ (self.P @ x)) - self.Px[self.P_diag_pos] @ (xd * xd)
        return float(0.5 * quad + self.qvec @ x + const)

    def shift_dual(self, y: np.ndarray) -> np.ndarray:
        """Dual vector shifted by one knot (row blocks are knot-major), last knot repeated."""
        return y[self._shift_rows]


# ------------------------------------------------------------------------------------------
# Solvers
# ------------------------------------------------------------------------------------------


@dataclass
class QpResult:
    x: np.ndarray
    y: np.ndarray | None
    ok: bool
    iterations: int
    status: str
    converged: bool = True


@dataclass
class OsqpSettings:
    """OSQP settings of the real-time QP (tuned in ``mpic-drake bench mpc``)."""

    eps_abs: float = 1e-4
    eps_rel: float = 1e-4
    max_iter: int = 200
    polish: bool = False
    rho: float = 0.1
    adaptive_rho: bool = True
    adaptive_rho_interval: int = 25
    check_termination: int = 10
    scaling: int = 10
    extra: dict = field(default_factory=dict)

    def as_kwargs(self) -> dict:
        kw = dict(eps_abs=self.eps_abs, eps_rel=self.eps_rel, max_iter=self.max_iter,
                  polishing=self.polish, rho=self.rho, adaptive_rho=self.adaptive_rho,
                  adaptive_rho_interval=self.adaptive_rho_interval,
                  check_termination=self.check_termination, scaling=self.scaling,
                  verbose=False, warm_starting=True)
        kw.update(self.extra)
        return kw


class OsqpQpSolver:
    """The persistent OSQP workspace: ``setup`` once, then ``update`` + ``warm_start`` per cycle.

    Args:
        qp: the multiple-shooting QP whose data vectors are read on every solve.
        settings: OSQP settings.
        max_primal_residual: an unconverged (iteration-capped) solution is used only if its
            constraint violation is below this (in the QP's units).
        cold_max_iter: iteration cap when no duals are available to warm-start from.
        retry_max_iter: if a warm-started solve stops at the iteration cap with an unusable
            iterate, it continues once from there with this cap (0: no retry). The predicted
            TCP-speed rows (difference of the PD's ``K_D (q_d - q)`` and the force term, which
            nearly cancel in steady contact) occasionally need ~300 iterations.
        reuse_max: at most this many cycles in a row solve on the matrices OSQP has already
            factorised, with exactly corrected vectors (:meth:`_corrected_vectors`, when
            :meth:`_can_reuse` allows it); 0: refactorise every cycle. Each reuse spares
            OSQP's rescaling and KKT refactorisation, ~1.5 ms of a ~4.5 ms cycle.
        reuse_rtol: relative change of a knot's matrix entries that forces a refactorisation.

    On the benchmark's motion problem (``mpic-drake bench mpc``) reuse cut the median cycle
    from 4.4 to 3.3 ms with the same cost gap to the converged solution (+5.64 %).
    """

    name = "rti"

    def __init__(self, qp: MultipleShootingQp, settings: OsqpSettings | None = None,
                 max_primal_residual: float = 1e-3, cold_max_iter: int = 4000,
                 retry_max_iter: int = 800, reuse_max: int = 5, reuse_rtol: float = 0.05):
        import osqp

        self.reuse_max = int(reuse_max)
        self.reuse_rtol = float(reuse_rtol)
        self.reused = 0  # cycles solved on the factorised matrices (statistics)
        self._Pf = self._Af = None  # the matrices OSQP has factorised (data vectors)
        self._age = 0  # cycles since the last factorisation
        self._last_ok = False
        # Blocks the linearisation rewrites each cycle, as (N, entries per knot) positions.
        self._varying = ([(True, qp.ppos[name].reshape(qp.N, -1)) for name in ("Hy", "Hsd", "Hw")]
                         + [(False, qp.apos[name].reshape(qp.N, -1)) for name in qp.apos
                            if name in qp.VARYING_A])
        self._force_pos = np.concatenate([qp.apos["G"].ravel(), qp.apos["KJ"].ravel()])
        self.retry_max_iter = int(retry_max_iter)
        self.max_primal_residual = max_primal_residual
        # Without duals to warm-start from (first solve, new pattern) OSQP needs far more
        # iterations; this only happens once per task.
        self.cold_max_iter = cold_max_iter
        self._osqp = osqp
        self.qp = qp
        self.settings = settings or OsqpSettings()
        self._solver = None
        self._solved_codes = {osqp.SolverStatus.OSQP_SOLVED}
        self._usable_codes = {osqp.SolverStatus.OSQP_SOLVED,
                              osqp.SolverStatus.OSQP_SOLVED_INACCURATE,
                              osqp.SolverStatus.OSQP_MAX_ITER_REACHED}

    def solve(self, x0: np.ndarray, y0: np.ndarray | None) -> QpResult:
        qp = self.qp
        y0 = np.zeros(qp.m) if y0 is None else y0
        cold = not np.any(y0)
        if self._solver is None:
            self._solver = self._osqp.OSQP()
            self._solver.setup(sp.csc_matrix((qp.Px, qp.P.indices, qp.P.indptr), shape=qp.P.shape),
                               qp.qvec, sp.csc_matrix((qp.Ax, qp.A.indices, qp.A.indptr),
                                                      shape=qp.A.shape), qp.l, qp.u,
                               **self.settings.as_kwargs())
            self._Pf, self._Af, self._age = qp.Px.copy(), qp.Ax.copy(), 0
        elif self._can_reuse(cold):
            q, lo, up = self._corrected_vectors(x0, y0)
            self._solver.update(q=q, l=lo, u=up)
            self._age += 1
            self.reused += 1
        else:
            self._solver.update(q=qp.qvec, l=qp.l, u=qp.u, Px=qp.Px, Ax=qp.Ax)
            self._Pf, self._Af, self._age = qp.Px.copy(), qp.Ax.copy(), 0
        self._solver.warm_start(x=x0, y=y0)
        if cold:
            self._solver.update_settings(max_iter=self.cold_max_iter)
        res = self._solver.solve(raise_error=False)
        if cold:
            self._solver.update_settings(max_iter=self.settings.max_iter)
        iterations = int(res.info.iter)
        x, y, code, converged, ok = self._result(res)
        if not ok and self.retry_max_iter > 0 and not cold \
                and code == self._osqp.SolverStatus.OSQP_MAX_ITER_REACHED:
            # Iteration cap hit far from feasibility: continue once from the last iterate.
            res = self._resolve(res.x, res.y, self.retry_max_iter)
            iterations += int(res.info.iter)
            x, y, code, converged, ok = self._result(res)
        self._last_ok = ok and converged
        return QpResult(x=x, y=y, ok=ok, iterations=iterations,
                        status=str(res.info.status), converged=converged)

    def _resolve(self, x: np.ndarray, y: np.ndarray, max_iter: int):
        """Solves the current QP again from ``(x, y)`` with the iteration cap ``max_iter``."""
        self._solver.warm_start(x=x, y=y)
        self._solver.update_settings(max_iter=max_iter)
        res = self._solver.solve(raise_error=False)
        self._solver.update_settings(max_iter=self.settings.max_iter)
        return res

    def _can_reuse(self, cold: bool) -> bool:
        """Whether this cycle may keep OSQP's factorised matrices (see ``_corrected_vectors``).

        Not on a cold start, not after an unconverged or failed solve, at most ``reuse_max``
        cycles in a row, and only while, in every block of the matrices that the linearisation
        writes and at every knot, no entry moved by more than ``reuse_rtol`` of that knot's
        largest entry (floored at 1e-3 of the block's largest): Jacobians drift by ~0.2 % per
        cycle, while an MP switching inside the horizon changes weights and force-model blocks
        at a knot by orders of magnitude and so always refactorises. Only horizons without
        force control reuse (see the comment below).
        """
        if cold or not self._last_ok or self._age >= self.reuse_max:
            return False
        qp = self.qp
        if np.any(qp.Ax[self._force_pos]) or np.any(self._Af[self._force_pos]):
            # Force control somewhere in the horizon: refactorise every cycle. Measured on the
            # RJ45 insertion, the inexact matrices took more OSQP iterations and braked the
            # latch's release worse (impact 37 N instead of 31 N).
            return False
        for in_P, pos in self._varying:
            new, old = (self.qp.Px, self._Pf) if in_P else (self.qp.Ax, self._Af)
            d = np.abs(new[pos] - old[pos]).max(axis=1)
            o = np.abs(old[pos]).max(axis=1)
            if np.any(d > self.reuse_rtol * np.maximum(o, 1e-3 * o.max())):
                return False
        return True

    def _corrected_vectors(self, x0: np.ndarray, y0: np.ndarray):
        """``(q, l, u)`` of the QP on the factorised matrices ``P_f, A_f`` with the exact
        linearisation's gradient, constraint values and (adjoint) Lagrangian gradient at the
        linearisation point ``x0`` (dual estimate ``y0``): an inexact-Jacobian SQP step whose
        fixed point is the exact one (the adjoint-based, "level C" iteration of the multi-level
        iteration schemes; Kirches, Wirsching, Bock, Schlöder, J. Process Control 22 (2012)).
        With OSQP's KKT ``P x + q + A' y = 0``:

            q_f = q + (P - P_f) x0 + (A - A_f)' y0,    l_f, u_f = l, u + (A_f - A) x0.

        No matrix changes, so OSQP skips its rescaling and KKT refactorisation (~1.5 ms)."""
        qp = self.qp
        dP = sp.csc_matrix((qp.Px - self._Pf, qp.P.indices, qp.P.indptr), shape=qp.P.shape)
        dA = sp.csc_matrix((qp.Ax - self._Af, qp.A.indices, qp.A.indptr), shape=qp.A.shape)
        d_diag = dP.data[qp.P_diag_pos]
        gP = dP @ x0 + dP.T @ x0
        gP[qp.P_diag_cols] -= d_diag * x0[qp.P_diag_cols]
        q = qp.qvec + gP + dA.T @ y0
        shift = -(dA @ x0)
        lo = np.where(qp.l > -BIG, qp.l + shift, qp.l)
        up = np.where(qp.u < BIG, qp.u + shift, qp.u)
        return q, lo, up

    def _result(self, res):
        """(x, y, status code, converged, usable) of an OSQP result."""
        qp = self.qp
        code = res.info.status_val
        x = np.array(res.x)
        y = np.array(res.y)
        converged = code in self._solved_codes
        ok = code in self._usable_codes and bool(np.all(np.isfinite(x)))
        if ok and not converged:
            # An unconverged iterate is used only if it (nearly) satisfies the constraints.
            Axv = qp.A @ x
            viol = np.max(np.maximum(Axv - qp.u, 0.0) + np.maximum(qp.l - Axv, 0.0))
            ok = viol <= self.max_primal_residual
        return x, y, code, converged, ok


@dataclass
class SolveResult:
    """What one MPC solve returns."""

    traj: Trajectory
    ok: bool
    converged: bool
    qp_iterations: int
    sqp_iterations: int
    cost: float
    solve_time_ms: float
    status: str
    max_slack: float = 0.0
    qp_converged: bool = True


class SqpSolver:
    """Gauss-Newton SQP on the multiple-shooting QP; one iteration per cycle is the RTI.

    Args:
        model: the §4.3 model.
        qp_factory: ``callable(MultipleShootingQp) -> QP solver`` with ``solve(x0, y0)``
            (default: the persistent OSQP workspace).
        name: backend name reported in the statistics.
    """

    def __init__(self, model: MpicModel, qp_factory=None, name: str = "rti"):
        self.model = model
        self.cfg = model.cfg
        self.linearizer = HorizonLinearizer(model)
        self._factory = qp_factory or (lambda qp: OsqpQpSolver(qp))
        self.name = name
        self._qp: MultipleShootingQp | None = None
        self._qp_solver = None
        self._groups = None
        self._y = None
        self._mps = None  # the MP sequence of the last window seen

    def _ensure_qp(self, window: MpWindow) -> None:
        groups = constraint_groups(window)
        if self._qp is None or groups != self._groups:
            # A new constraint kind appeared: a new pattern (rare; happens at most per task).
            self._groups = groups
            self._qp = MultipleShootingQp(self.model, groups)
            self._qp_solver = self._factory(self._qp)
            self._y = None
        if window.mps is not self._mps:
            # A reaction MP (with its own path) replaced the task's: the duals belong to another
            # problem, so the solve starts cold. Warm-started from the insertion's duals, the
            # 3.5 mm plug's press-through spiral failed 5 times in a row and the controller
            # held for good. Back to the task's MPs the duals stay warm (measured: cold there,
            # the RJ45's run to its stop after the press-through hit it with 45 N, not 31 N).
            if self._mps is not None and window.reference is not None:
                self._y = None
            self._mps = window.mps

    @property
    def qp(self) -> MultipleShootingQp | None:
        return self._qp

    def solve(self, problem: MpcProblem, guess: Trajectory, max_sqp_iter: int = 1,
              tol: float = 1e-6, shift_duals: bool = True) -> SolveResult:
        """Runs up to ``max_sqp_iter`` Gauss-Newton iterations from ``guess``.

        Args:
            problem: the cycle's problem.
            guess: the linearisation point (its z_0 is replaced by ``problem.z_init``).
            max_sqp_iter: 1 for the real-time iteration; more to converge.
            tol: convergence threshold on the step's infinity norm.
            shift_duals: shift the stored duals by one knot before the first QP (a new cycle).

        Returns:
            The :class:`SolveResult`; ``traj`` is the last accepted plan (``ok`` is False only
            if the first QP fails).
        """
        t0 = time.perf_counter()
        self._ensure_qp(problem.window)
        qp, qps = self._qp, self._qp_solver
        traj = guess.copy()
        traj.z[0] = problem.z_init
        y = self._y
        if y is not None and shift_duals:
            y = qp.shift_dual(y)
        total_it, ok, converged, status, n_sqp = 0, True, False, "solved", 0
        qp_converged = True
        cost = float("nan")
        max_slack = 0.0
        for _ in range(max_sqp_iter):
            n_sqp += 1
            hq = self.linearizer.linearize(problem, traj)
            qp.fill(hq, problem.z_init)
            x0 = qp.pack(traj)
            res = qps.solve(x0, y)
            total_it += res.iterations
            qp_converged = qp_converged and res.converged
            if not res.ok:
                if n_sqp > 1:
                    # A later iteration failed: keep the plan of the last accepted one.
                    qp_converged, status = False, f"partial ({res.status})"
                else:
                    ok, status = False, res.status
                break
            new = qp.unpack(res.x)
            step = max(np.max(np.abs(new.z - traj.z)), np.max(np.abs(new.w - traj.w)))
            traj = new
            y = res.y
            xs = res.x.copy()
            xs[qp.nz + qp.nw:] = np.maximum(xs[qp.nz + qp.nw:], 0.0)
            cost = qp.objective(xs, hq.const)
            max_slack = float(np.max(qp.slacks(res.x))) if qp.ng else 0.0
            status = res.status
            if step < tol:
                converged = True
                break
        if ok:
            self._y = y
        return SolveResult(traj=traj, ok=ok, converged=converged, qp_iterations=total_it,
                           sqp_iterations=n_sqp, cost=cost,
                           solve_time_ms=1e3 * (time.perf_counter() - t0), status=status,
                           max_slack=max_slack, qp_converged=qp_converged)
