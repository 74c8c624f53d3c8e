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

import numpy as np
import scipy.sparse as sp

from mpic_drake.messages import MpWindow
from mpic_drake.mpc.linearize import HorizonQp
from mpic_drake.mpc.ocp import IS, ISD, NQ, NU, NX, MpicModel, Trajectory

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
