"""The sparse multiple-shooting QP of one Gauss-Newton step, with a sparsity pattern fixed at
construction (docs/architecture.md §4.3).

:class:`MultipleShootingQp` lays out the variables and rows once; every cycle its
:meth:`~MultipleShootingQp.fill` writes the numbers of a
:class:`~mpic_drake.mpc.linearize.HorizonQp` into its CSC data vectors by precomputed fancy
indices (no per-knot Python loop). The soft constraints come in groups (:data:`GROUP_NAMES`), one
slack pair per group and knot.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from mpic_drake.messages import MpWindow
from mpic_drake.mpc.linearize import HorizonQp
from mpic_drake.mpc.ocp import IA, IF, IQD, IS, ISD, IV, NF, NQ, NU, NX, MpicModel, Trajectory

BIG = 1e20  # stands for infinity in the QP bounds (OSQP clips at its own OSQP_INFTY)


def inf_bounds(a: np.ndarray) -> np.ndarray:
    """QP bounds with the ``+-BIG`` stand-ins (anything beyond 1e19) as ``+-inf``, for Drake."""
    return np.where(a >= 1e19, np.inf, np.where(a <= -1e19, -np.inf, a))


# Soft-constraint groups, each with one slack pair per knot.
GROUP_Q, GROUP_PROGRESS, GROUP_FORCE, GROUP_ELBOW, GROUP_TCP, GROUP_SPEED = range(6)
GROUP_NAMES = ("q", "progress", "force", "elbow", "tcp", "speed")
# Rows per knot of each group: joints, [s, sdot], wrench, elbow and TCP position, TCP velocity.
GROUP_ROWS = {GROUP_Q: NQ, GROUP_PROGRESS: 2, GROUP_FORCE: NF, GROUP_ELBOW: 3, GROUP_TCP: 3,
              GROUP_SPEED: 3}


# The last MP sequence constraint_groups saw and its groups: the sequencer publishes a new
# sequence object when its MPs change (windows are compared by identity too, sqp.SqpState).
_LAST_GROUPS: list = [None, ()]


def constraint_groups(window: MpWindow) -> tuple[int, ...]:
    """The soft-constraint groups that some MP of ``window`` bounds (q and progress always)."""
    mps = window.mps
    if mps is _LAST_GROUPS[0]:
        return _LAST_GROUPS[1]
    groups = [GROUP_Q, GROUP_PROGRESS]
    if any(np.isfinite(mp.F_max).any() for mp in mps):
        groups.append(GROUP_FORCE)
    if any(np.isfinite(mp.elbow_lower).any() or np.isfinite(mp.elbow_upper).any() for mp in mps):
        groups.append(GROUP_ELBOW)
    if any(np.isfinite(mp.tcp_lower).any() or np.isfinite(mp.tcp_upper).any() for mp in mps):
        groups.append(GROUP_TCP)
    if any(np.isfinite(mp.tcp_speed_max) for mp in mps):
        groups.append(GROUP_SPEED)
    _LAST_GROUPS[:] = [mps, tuple(groups)]
    return _LAST_GROUPS[1]


def soft_bounds(g: int, kd, N: int) -> tuple[np.ndarray, np.ndarray]:
    """(N, rows) lower and upper bounds of soft group ``g``'s bounded quantity (knots 1..N;
    the speed rows' bound is that of knot k = 0..N-1, whose velocity they bound, and none at
    knot 0).

    Args:
        g: the group. kd: the MP data (``KnotData``) of knots 0..N. N: shooting intervals.
    """
    nxt, now = slice(1, None), slice(0, -1)
    if g == GROUP_Q:
        return kd.q_min[nxt], kd.q_max[nxt]
    if g == GROUP_PROGRESS:  # rows [s, sdot]: 0 <= s <= 1 and the MP's sdot bounds
        lower, upper = np.empty((N, 2)), np.empty((N, 2))
        lower[:, 0], upper[:, 0] = 0.0, 1.0
        lower[:, 1], upper[:, 1] = kd.sdot_min[nxt], kd.sdot_max[nxt]
        return lower, upper
    if g == GROUP_FORCE:
        return -kd.F_max[nxt], kd.F_max[nxt]
    if g == GROUP_ELBOW:
        return kd.elbow_lower[nxt], kd.elbow_upper[nxt]
    if g == GROUP_TCP:
        return kd.tcp_lower[nxt], kd.tcp_upper[nxt]
    up = np.repeat(kd.tcp_speed_max[now][:, None], 3, axis=1)
    # Not at knot 0: its speed is the measured state's (the PD's stored deflection against the
    # contact force) plus qdot_d_0, which cannot undo a large one within its box; bounded, the
    # plan put every joint at its speed bound for several knots to shrink the slack (a plug
    # dropping into its socket with 8 mm of lateral deflection, 0.5 m/s predicted). The plan
    # bounds the speed from knot 1 on; the speed guard keeps the present one at 1 kHz.
    up[0] = np.inf
    return -up, up


# Index arrays of the parts of a state z and an input w.
_Q = np.arange(NQ)
_QD = np.arange(NX)[IQD]
_F = np.arange(NX)[IF]
_QDOT_D = np.arange(NU)[IV]  # qdot_d in w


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
        """The all-zero CSC matrix and, per block, the positions of its entries in the data."""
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

    Variables (absolute values, not deltas)::

        x = [z_0 .. z_N (22 each), w_0 .. w_{N-1} (8 each), sigma_1 .. sigma_N (n_g each)]

    Constraints::

        A_k z_k + B_k w_k - z_{k+1} = 0                    linearised dynamics, k = 0..N-1
        z_0 = z_init;  q_min <= q_d,k <= q_max;  |w| <= w_max;  sigma >= 0          (hard)
        lower <= c(x) - sigma_g^+ + sigma_g^- <= upper      soft groups, one row per bounded
            quantity and two slacks (above, below) per group and knot: q box, progress
            (0 <= s <= 1, sdot bounds), |F| <= F_max, elbow box, TCP box, TCP speed

    The dynamics rows have no offset: with ``J`` frozen in the force terms the discrete model of
    :mod:`~mpic_drake.mpc.ocp` is linear in ``(z_k, w_k)``, so ``F_h(z_bar, w_bar) = A z_bar +
    B w_bar`` exactly and the linearisation's offset vanishes. The slacks carry an exact L1
    penalty plus a small quadratic one, so the QP always has a solution while the bounds hold
    whenever they can.

    TCP speed (a state constraint of (8c)): the bound acts on the TCP velocity the model
    *predicts*, the right-hand side of the joint equation of (8b),
    ``qdot_k = qdot_d,k + K_D (q_d,k - q_k) - a D^-1 J(q_k)^T F_k``, not on the commanded
    ``J_v qdot_d`` alone: under force control the PD stores ``q_d - q`` (about ``F / K_c``) and
    releases it as speed when the contact gives way (a snap-fit latch); only a bound on the
    predicted speed lets the plan pull ``q_d`` back and brake. With ``J`` frozen the row of knot
    k (slacks of knot k + 1) is linear::

        -J_v K_D q_k + J_v K_D q_d,k - a J_v D^-1 J^T F_k + J_v qdot_d,k

    Attributes:
        z_cols, w_cols, slack_cols: (N + 1, 22), (N, 8), (N, n_g) columns of the variables;
            the slacks of knot k + 1 are ``[sigma^+ of each group, sigma^- of each group]``.
        rows, soft_rows: row indices of each hard block (by name) and soft group.
        A, P: the constraint matrix and the Hessian's upper triangle (CSC, fixed pattern),
            with data vectors ``Ax``, ``Px``; ``qvec``, ``l``, ``u`` the vectors.
        A_pos, P_pos: per named block the positions of its entries in ``Ax`` / ``Px``.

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
        self.ng = 2 * len(self.groups)  # slacks above and below per group
        self.nz = (N + 1) * NX
        self.nw = N * NU
        self.n = self.nz + self.nw + N * self.ng
        knots = np.arange(N)
        self.z_cols = np.arange(N + 1)[:, None] * NX + np.arange(NX)[None, :]
        self.w_cols = self.nz + knots[:, None] * NU + np.arange(NU)[None, :]
        self.slack_cols = self.nz + self.nw + knots[:, None] * self.ng + np.arange(self.ng)
        self._allocate_rows()
        self.A, self.A_pos = self._constraint_pattern()
        self.Ax = self.A.data  # the one data vector updated each cycle
        self._set_constant_constraints()
        self.P, self.P_pos = self._cost_pattern()
        self.Px = self.P.data
        P_cols = np.repeat(np.arange(self.n), np.diff(self.P.indptr))
        self.P_diag_pos = np.flatnonzero(self.P.indices == P_cols)  # diagonal's places in Px
        self.P_diag_cols = P_cols[self.P_diag_pos]
        self._set_constant_cost_and_bounds()
        # The hard boxes' variables (q_d of knots 1..N, the inputs) and their rows.
        self._box_cols = np.concatenate([self.z_cols[1:, IQD].ravel(), self.w_cols.ravel()])
        self._box_rows = np.concatenate([self.rows["qd_box"].ravel(), self.rows["w_box"].ravel()])

    # Construction ------------------------------------------------------------------------------

    def _allocate_rows(self) -> None:
        """Rows: dynamics, z_0, q_d box, input box, slacks >= 0, then one block per soft group."""
        N = self.N
        blocks = _RowBlocks()
        blocks.add("dyn", (N, NX))
        blocks.add("fix0", (NX,))
        blocks.add("qd_box", (N, NQ))
        blocks.add("w_box", (N, NU))
        blocks.add("slack_pos", (N, self.ng))
        self.soft_rows = {g: blocks.add(GROUP_NAMES[g], (N, GROUP_ROWS[g])) for g in self.groups}
        self.m = blocks.m
        self.rows = blocks.blocks
        # Row permutation of :meth:`shift_dual`: row j of knot k reads row j of knot k + 1.
        self._shift_rows = np.arange(self.m)
        next_knot = np.minimum(np.arange(N) + 1, N - 1)
        for idx in self.rows.values():
            if idx.ndim >= 2 and idx.shape[0] == N:
                self._shift_rows[idx] = idx[next_knot]

    def _constraint_pattern(self) -> tuple[sp.csc_matrix, dict[str, np.ndarray]]:
        """The pattern of A; block names say ``<row quantity>_<column quantity>``."""
        z, w, slack = self.z_cols, self.w_cols, self.slack_cols
        dyn = self.rows["dyn"]
        z_now, z_next = z[:-1], z[1:]
        pattern = _Pattern((self.m, self.n))
        # Dynamics A_k z_k + B_k w_k - z_{k+1} = 0 (the model's discrete step, ocp.py).
        pattern.add("next", dyn, z_next)
        pattern.add("phi", dyn[:, _Q], z_now[:, _Q])
        pattern.add("qd_q", dyn[:, _Q], z_now[:, _QD])
        pattern.add("v_q", dyn[:, _Q], w[:, _QDOT_D])
        pattern.add("G", dyn[:, _Q][:, :, None], z_now[:, _F][:, None, :])
        pattern.add("qd_qd", dyn[:, _QD], z_now[:, _QD])
        pattern.add("v_qd", dyn[:, _QD], w[:, _QDOT_D])
        pattern.add("F_F", dyn[:, _F], z_now[:, _F])
        pattern.add("KJ", dyn[:, _F][:, :, None], w[:, _QDOT_D][:, None, :])
        pattern.add("s_s", dyn[:, IS], z_now[:, IS])
        pattern.add("sd_s", dyn[:, IS], z_now[:, ISD])
        pattern.add("a_s", dyn[:, IS], w[:, IA])
        pattern.add("sd_sd", dyn[:, ISD], z_now[:, ISD])
        pattern.add("a_sd", dyn[:, ISD], w[:, IA])
        # Hard identity rows.
        pattern.add("fix0", self.rows["fix0"], z[0])
        pattern.add("qd_box", self.rows["qd_box"], z_next[:, _QD])
        pattern.add("w_box", self.rows["w_box"], w)
        pattern.add("slack_pos", self.rows["slack_pos"], slack)
        n_groups = len(self.groups)
        for j, g in enumerate(self.groups):
            rows, name = self.soft_rows[g], GROUP_NAMES[g]
            if g == GROUP_Q:
                pattern.add(name, rows, z_next[:, _Q])
            elif g == GROUP_PROGRESS:
                pattern.add(name, rows, z_next[:, IS:ISD + 1])
            elif g == GROUP_FORCE:
                pattern.add(name, rows, z_next[:, _F])
            elif g in (GROUP_ELBOW, GROUP_TCP):
                pattern.add(name, rows[:, :, None], z_next[:, _Q][:, None, :])
            else:  # speed: J_v(q_k) qdot_k of knot k (state and input) with slacks of k + 1
                pattern.add(name, rows[:, :, None], w[:, _QDOT_D][:, None, :])
                pattern.add(name + "_q", rows[:, :, None], z_now[:, _Q][:, None, :])
                pattern.add(name + "_qd", rows[:, :, None], z_now[:, _QD][:, None, :])
                pattern.add(name + "_F", rows[:, :, None], z_now[:, _F][:, None, :])
            pattern.add(name + "_above", rows, slack[:, j:j + 1])
            pattern.add(name + "_below", rows, slack[:, n_groups + j:n_groups + j + 1])
        return pattern.finalize()

    def _set_constant_constraints(self) -> None:
        """The entries of A that no linearisation changes (the model's constant coefficients)."""
        model, Ax, pos = self.model, self.Ax, self.A_pos
        h = model.h
        for name, value in (("next", -1.0), ("phi", model.phi), ("qd_q", 1.0 - model.phi),
                            ("v_q", h), ("qd_qd", 1.0), ("v_qd", h), ("F_F", 1.0),
                            ("s_s", 1.0), ("sd_s", h), ("a_s", 0.5 * h * h), ("sd_sd", 1.0),
                            ("a_sd", h), ("fix0", 1.0), ("qd_box", 1.0), ("w_box", 1.0),
                            ("slack_pos", 1.0)):
            Ax[pos[name]] = value
        for g in self.groups:
            name = GROUP_NAMES[g]
            Ax[pos[name + "_above"]] = -1.0
            Ax[pos[name + "_below"]] = 1.0
            if g in (GROUP_Q, GROUP_PROGRESS, GROUP_FORCE):
                Ax[pos[name]] = 1.0

    def _cost_pattern(self) -> tuple[sp.csc_matrix, dict[str, np.ndarray]]:
        """The pattern of P's upper triangle: the state Hessian over y = [q, F, s] per knot
        1..N, the ``sdot``, ``q_d`` (regularisation), input and slack diagonals."""
        # Structural pairs (a <= b) of the local y = [q (7), F (6), s] at one knot.
        s = NQ + NF
        pairs = [(a, b) for a in range(NQ) for b in range(a, NQ)]
        pairs += [(a, s) for a in range(NQ)] + [(NQ + j, NQ + j) for j in range(NF)]
        pairs += [(NQ + j, s) for j in range(NF)] + [(s, s)]
        self._hy_rows = np.array([p[0] for p in pairs])
        self._hy_cols = np.array([p[1] for p in pairs])
        z_next = self.z_cols[1:]
        self.y_cols = np.concatenate([z_next[:, _Q], z_next[:, _F], z_next[:, IS:IS + 1]],
                                     axis=1)  # (N, 14)
        pattern = _Pattern((self.n, self.n))
        pattern.add("Hy", self.y_cols[:, self._hy_rows], self.y_cols[:, self._hy_cols])
        pattern.add("Hsd", z_next[:, ISD], z_next[:, ISD])
        pattern.add("Hqd", z_next[:, _QD], z_next[:, _QD])
        pattern.add("Hw", self.w_cols, self.w_cols)
        pattern.add("Hsl", self.slack_cols, self.slack_cols)
        return pattern.finalize()

    def _set_constant_cost_and_bounds(self) -> None:
        """Regularisation and slack penalties; the constant bounds (slacks, dynamics)."""
        cfg = self.cfg
        self.Px[self.P_pos["Hqd"]] = cfg.qd_reg
        linear = np.array([cfg.slack_penalty[GROUP_NAMES[g]][0] for g in self.groups] * 2)
        quadratic = np.array([cfg.slack_penalty[GROUP_NAMES[g]][1] for g in self.groups] * 2)
        self.Px[self.P_pos["Hsl"]] = np.broadcast_to(quadratic, self.slack_cols.shape)
        self.qvec = np.zeros(self.n)
        self.qvec[self.slack_cols] = linear
        self.l = np.full(self.m, -BIG)
        self.u = np.full(self.m, BIG)
        self.l[self.rows["slack_pos"].ravel()] = 0.0
        dyn = self.rows["dyn"].ravel()
        self.l[dyn] = 0.0  # dynamics rows: no offset (see the class docstring)
        self.u[dyn] = 0.0

    # Every cycle -------------------------------------------------------------------------------

    def fill(self, qp: HorizonQp, z_init: np.ndarray) -> None:
        """Writes one linearisation into ``Px``, ``qvec``, ``Ax``, ``l``, ``u`` in place."""
        pos, Ax, lo, up = self.A_pos, self.Ax, self.l, self.u
        Ax[pos["G"]] = qp.G
        Ax[pos["KJ"]] = qp.KJ
        lo[self.rows["fix0"]] = z_init
        up[self.rows["fix0"]] = z_init
        kd = qp.kd
        now, nxt = slice(0, -1), slice(1, None)
        lo[self.rows["qd_box"]] = kd.q_min[nxt]
        up[self.rows["qd_box"]] = kd.q_max[nxt]
        w_max = np.concatenate([kd.qdot_d_max[now], kd.sddot_max[now][:, None]], axis=1)
        lo[self.rows["w_box"]] = -w_max
        up[self.rows["w_box"]] = w_max
        for g in self.groups:
            name = GROUP_NAMES[g]
            lower, upper = soft_bounds(g, kd, self.N)
            if g == GROUP_ELBOW:
                Ax[pos[name]] = qp.J_el
                upper, lower = upper - qp.o_el, lower - qp.o_el
            elif g == GROUP_TCP:
                Ax[pos[name]] = qp.J_tcp
                upper, lower = upper - qp.o_tcp, lower - qp.o_tcp
            elif g == GROUP_SPEED:
                JvKD = qp.J_v0 * self.model.K_D
                Ax[pos[name]] = qp.J_v0
                Ax[pos[name + "_q"]] = -JvKD
                Ax[pos[name + "_qd"]] = JvKD
                Ax[pos[name + "_F"]] = qp.J_vF0
            up[self.soft_rows[g]] = np.minimum(upper, BIG)
            lo[self.soft_rows[g]] = np.maximum(lower, -BIG)
        P_pos, Px = self.P_pos, self.Px
        Px[P_pos["Hy"]] = qp.Hy[:, self._hy_rows, self._hy_cols]
        Px[P_pos["Hsd"]] = qp.H_sd
        Px[P_pos["Hw"]] = qp.R_w
        self.qvec[self.y_cols] = qp.gy
        self.qvec[self.z_cols[1:, ISD]] = qp.g_sd

    def pack(self, traj: Trajectory) -> np.ndarray:
        """Primal vector of a plan (slacks zero)."""
        x = np.zeros(self.n)
        x[: self.nz] = traj.z.ravel()
        x[self.nz: self.nz + self.nw] = traj.w.ravel()
        return x

    def unpack(self, x: np.ndarray) -> Trajectory:
        """The plan of a primal vector."""
        return Trajectory(x[: self.nz].reshape(self.N + 1, NX).copy(),
                          x[self.nz: self.nz + self.nw].reshape(self.N, NU).copy())

    def into_hard_boxes(self, x: np.ndarray) -> np.ndarray:
        """``x`` with the variables of the hard boxes (``q_d``, the inputs) clipped into them.
        ADMM meets a bound only to its tolerance, and a plan outside the MP's limits is not to
        be commanded; the shift is within the solver's own accuracy."""
        x = x.copy()
        rows = self._box_rows
        x[self._box_cols] = np.clip(x[self._box_cols], self.l[rows], self.u[rows])
        return x

    def slacks(self, x: np.ndarray) -> np.ndarray:
        """(N, n_g) slacks of a primal vector."""
        return x[self.nz + self.nw:].reshape(self.N, self.ng)

    def objective(self, x: np.ndarray, const: float) -> float:
        """``1/2 x' P x + q' x + const`` with ``P`` stored as its upper triangle."""
        xd = x[self.P_diag_cols]
        quad = 2.0 * (x @ (self.P @ x)) - self.Px[self.P_diag_pos] @ (xd * xd)
        return float(0.5 * quad + self.qvec @ x + const)

    def shift_dual(self, y: np.ndarray) -> np.ndarray:
        """Dual vector shifted by one knot (row blocks are knot-major), last knot repeated."""
        return y[self._shift_rows]
