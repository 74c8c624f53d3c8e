"""The Gauss-Newton linearisation of :mod:`~mpic_drake.mpc.linearize` compiled with numba
(issue 13: the hot path without interpreter overhead; docs/architecture.md §4.3).

:class:`CompiledLinearizer` has the interface of
:class:`~mpic_drake.mpc.linearize.HorizonLinearizer` and returns the same
:class:`~mpic_drake.mpc.linearize.HorizonQp` to rounding (``tests/test_mpc_compiled.py``: every
field within 1e-10 of the numpy one, relative to its scale). The numpy code stays the reference
implementation; this module computes the same formulas knot by knot in one compiled pass:

* the MP data of each knot (``psi`` of eq. (10), :meth:`KnotData.from_window`): one gather from
  a per-window table of all :class:`~mpic_drake.messages.MpSpec` numbers;
* the reference at each knot's ``s`` (eq. (12)) from the tables of a
  :class:`~mpic_drake.dmp.tabulated.TabulatedPathReference` (also under a
  :class:`~mpic_drake.sequencer.relocation.RelocatedPathReference`); any other
  :class:`~mpic_drake.messages.PathReference` is evaluated in Python and its sample copied in;
* kinematics (the chain of :class:`~mpic_drake.robot.kinematics.PandaKinematics`), the force
  blocks of the discrete model with ``S K_ges J`` and its two 6 x 6 solves
  (:meth:`MpicModel.force_terms`), the residuals of the stage cost (11) and their Jacobian
  (:func:`~mpic_drake.mpc.cost.tracking_cost`, quaternion error and Huber term included), the
  Gauss-Newton products and the speed rows of eq. (8b)
  (:func:`~mpic_drake.mpc.linearize.predicted_speed_terms`).

Buffers: the linearizer owns its output arrays and reuses them on every call, so the arrays of
the returned :class:`HorizonQp` (and of its ``kd``) are overwritten by the next
:meth:`~CompiledLinearizer.linearize`. The QP fill (:meth:`MultipleShootingQp.fill`) copies them
at once, which is all the SQP and the NLP backends do with them; pass ``reuse_buffers=False`` to
get fresh copies instead.

Compilation: every kernel is compiled with ``cache=True`` (a second process loads the machine
code from numba's cache) and :func:`warm_up` runs them once on a small dummy problem; the
constructor calls it, so no compilation happens inside a timed loop. All kernels live in this one
module on purpose: numba invalidates a cached function when its own file changes, not when an
njit function it calls from another module does (numba 0.68), so a kernel split across modules
could run stale code after an edit.
"""

from __future__ import annotations

import dataclasses
import time
from collections import OrderedDict

import numba
import numpy as np

from mpic_drake.dmp.reference import DmpPathReference
from mpic_drake.dmp.tabulated import MpTable, TabulatedPathReference
from mpic_drake.messages import MpSpec, MpWindow, PathReference
from mpic_drake.mpc.cost import N_F, N_Q, NR, NY, YS
from mpic_drake.mpc.linearize import HorizonQp, MpcProblem
from mpic_drake.mpc.ocp import (
    IF,
    IS,
    ISD,
    NF,
    NU,
    NX,
    KnotData,
    MpicModel,
    OcpConfig,
    Trajectory,
)
from mpic_drake.robot import panda_params as pp
from mpic_drake.robot.kinematics import PandaKinematics
from mpic_drake.sequencer.relocation import RelocatedPathReference

# ------------------------------------------------------------------------------------------
# Kinematics: the chain of PandaKinematics, one configuration at a time
# ------------------------------------------------------------------------------------------
#
# The same chain as :class:`~mpic_drake.robot.kinematics.PandaKinematics` (Craig's modified DH,
# base pose X_WB, TCP X_7T = X_7F X_FT, elbow = origin of panda_link4) as loops over one
# configuration. Only the 3 x 4 affine part of each pose is computed: the bottom row [0, 0, 0, 1]
# adds exact zeros (and one exact 1 times the translation) to numpy's 4 x 4 products.

_ELBOW = PandaKinematics.ELBOW_LINK - 1  # index of the elbow's frame in the chain (link 4)


def chain_constants(kin: PandaKinematics) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The numbers the compiled chain reads from a :class:`PandaKinematics`.

    Returns:
        ``dh`` (4, 7): rows ``a``, ``d``, ``cos(alpha)``, ``sin(alpha)`` per joint; ``X_WB``
        (4, 4) and ``X_7T`` (4, 4), contiguous float copies of the kinematics' own.
    """
    dh = np.ascontiguousarray(np.stack([pp.DH_A, pp.DH_D, kin._ca, kin._sa]), dtype=float)
    return (dh, np.ascontiguousarray(kin.X_WB, dtype=float),
            np.ascontiguousarray(kin._X_7T, dtype=float))


@numba.njit(cache=True)
def _compose(X, M, out):
    """``out = X M`` for two affine poses stored as (3, 4) arrays (rotation | translation)."""
    for i in range(3):
        for j in range(3):
            out[i, j] = X[i, 0] * M[0, j] + X[i, 1] * M[1, j] + X[i, 2] * M[2, j]
        out[i, 3] = X[i, 0] * M[0, 3] + X[i, 1] * M[1, 3] + X[i, 2] * M[2, 3] + X[i, 3]


@numba.njit(cache=True)
def knot_kinematics(q, dh, X_WB, X_7T, links, M, p_tcp, R_tcp, J_tcp, p_el, J_el):
    """TCP pose, elbow position and their Jacobians of one configuration (written in place).

    Args:
        q: (7,) joint angles. dh, X_WB, X_7T: :func:`chain_constants`.
        links: (7, 3, 4) scratch, filled with the poses of links 1..7 in W.
        M: (3, 4) scratch (one joint's transform).
        p_tcp (3,), R_tcp (3, 3), J_tcp (6, 7) rows [v; omega] in world axes, p_el (3,),
        J_el (3, 7): outputs, as in :class:`~mpic_drake.robot.kinematics.ChainKinematics`.
    """
    # Link i in link i-1: RotX(alpha) TransX(a) RotZ(q) TransZ(d) =
    #   [[c, -s, 0, a], [ca s, ca c, -sa, -sa d], [sa s, sa c, ca, ca d]].
    for i in range(7):
        c, s = np.cos(q[i]), np.sin(q[i])
        ca, sa, a, d = dh[2, i], dh[3, i], dh[0, i], dh[1, i]
        M[0, 0], M[0, 1], M[0, 2], M[0, 3] = c, -s, 0.0, a
        M[1, 0], M[1, 1], M[1, 2], M[1, 3] = ca * s, ca * c, -sa, -sa * d
        M[2, 0], M[2, 1], M[2, 2], M[2, 3] = sa * s, sa * c, ca, ca * d
        if i == 0:
            _compose(X_WB, M, links[0])
        else:
            _compose(links[i - 1], M, links[i])
    X6 = links[6]
    for r in range(3):
        for j in range(3):
            R_tcp[r, j] = X6[r, 0] * X_7T[0, j] + X6[r, 1] * X_7T[1, j] + X6[r, 2] * X_7T[2, j]
        p_tcp[r] = (X6[r, 0] * X_7T[0, 3] + X6[r, 1] * X_7T[1, 3] + X6[r, 2] * X_7T[2, 3]
                    + X6[r, 3])
    _position_jacobian_into(links, p_tcp, 7, J_tcp)
    for j in range(7):
        J_tcp[3, j], J_tcp[4, j], J_tcp[5, j] = links[j, 0, 2], links[j, 1, 2], links[j, 2, 2]
    for r in range(3):
        p_el[r] = links[_ELBOW, r, 3]
    _position_jacobian_into(links, p_el, _ELBOW, J_el)


@numba.njit(cache=True)
def _position_jacobian_into(links, p, n, J):
    """Rows 0..2 of the Jacobian of the point ``p`` carried by link ``n``: the columns
    ``z_j x (p - o_j)`` (axis ``z_j`` and origin ``o_j`` of joint j in W) for the joints
    j < n that move it, zero for the others."""
    for j in range(7):
        if j < n:
            zx, zy, zz = links[j, 0, 2], links[j, 1, 2], links[j, 2, 2]
            bx = p[0] - links[j, 0, 3]
            by = p[1] - links[j, 1, 3]
            bz = p[2] - links[j, 2, 3]
            J[0, j] = zy * bz - zz * by
            J[1, j] = zz * bx - zx * bz
            J[2, j] = zx * by - zy * bx
        else:
            J[0, j] = J[1, j] = J[2, j] = 0.0


@numba.njit(cache=True)
def chain_kinematics_into(q, dh, X_WB, X_7T, p_tcp, R_tcp, J_tcp, p_el, J_el):
    """:func:`knot_kinematics` for K configurations ``q`` (K, 7); outputs (K, ...) arrays."""
    links = np.empty((7, 3, 4))
    M = np.empty((3, 4))
    for k in range(q.shape[0]):
        knot_kinematics(q[k], dh, X_WB, X_7T, links, M, p_tcp[k], R_tcp[k], J_tcp[k], p_el[k],
                        J_el[k])


# ------------------------------------------------------------------------------------------
# Per-knot MP data: one table row per MP, the columns of KnotData
# ------------------------------------------------------------------------------------------

# KnotData's float fields (force_axes gives S) and their widths, in the order of its columns.
_KNOT_FIELDS = (("Q_q", 7), ("Q_p", 6), ("Q_F", 6), ("R", 7), ("Q_s", 0), ("Q_sdot", 0),
                ("R_s", 0), ("sdot_ref", 0), ("K_e", 6), ("S", 6), ("q_min", 7), ("q_max", 7),
                ("tcp_lower", 3), ("tcp_upper", 3), ("elbow_lower", 3), ("elbow_upper", 3),
                ("F_max", 6), ("tcp_speed_max", 0), ("sdot_min", 0), ("sdot_max", 0),
                ("qdot_d_max", 7), ("sddot_max", 0))
_KNOT_COLS: dict[str, int | slice] = {}
_col = 0
for _name, _n in _KNOT_FIELDS:
    _KNOT_COLS[_name] = _col if _n == 0 else slice(_col, _col + _n)
    _col += max(_n, 1)
NKD = _col  # columns of the knot table
# Columns the kernel reads (start of each block).
_C_QQ, _C_QP, _C_QF, _C_R = (_KNOT_COLS[n].start for n in ("Q_q", "Q_p", "Q_F", "R"))
_C_QS, _C_QSD, _C_RS, _C_SDREF = (_KNOT_COLS[n] for n in ("Q_s", "Q_sdot", "R_s", "sdot_ref"))
_C_KE, _C_S = _KNOT_COLS["K_e"].start, _KNOT_COLS["S"].start
_IF0 = IF.start  # first wrench entry of the state


def window_table(window: MpWindow) -> np.ndarray:
    """(M, NKD) the numbers of each MP of ``window`` in the column layout of the knot buffer."""
    rows = []
    for name, n in _KNOT_FIELDS:
        a = window.stacked("force_axes" if name == "S" else name, np.arange(window.num_mps))
        rows.append(np.asarray(a, dtype=float).reshape(window.num_mps, max(n, 1)))
    return np.ascontiguousarray(np.concatenate(rows, axis=1))


# ------------------------------------------------------------------------------------------
# Reference tables: the 39 columns of one reference sample
# ------------------------------------------------------------------------------------------

# Column layout of a reference sample (values, then their slopes d/ds).
_REF_FIELDS = (("q", 7), ("p", 3), ("quat", 4), ("wrench", 6),
               ("dq_ds", 7), ("dp_ds", 3), ("omega_s", 3), ("dwrench_ds", 6))
_REF_COLS: dict[str, slice] = {}
_col = 0
for _name, _n in _REF_FIELDS:
    _REF_COLS[_name] = slice(_col, _col + _n)
    _col += _n
NREF = _col
_R_Q, _R_P, _R_QUAT, _R_W = (_REF_COLS[n].start for n in ("q", "p", "quat", "wrench"))
_R_DQ, _R_DP, _R_OM, _R_DW = (_REF_COLS[n].start for n in ("dq_ds", "dp_ds", "omega_s",
                                                            "dwrench_ds"))
_R_SLOPES = _R_DQ  # first slope column


@dataclasses.dataclass(frozen=True)
class _RefTables:
    """A tabulated reference as the kernel reads it (see :func:`reference_tables`)."""

    boundaries: np.ndarray  # (M + 1,)
    rows: np.ndarray  # (M * G, NREF) table rows, MP-major
    grid: int  # G
    inv_span: np.ndarray  # (M,) 1 / (s_{i+1} - s_i)
    has: np.ndarray  # (M, 3) has_q, has_pose, has_wrench as 0/1
    offsets: np.ndarray  # (M, 3) translation of each MP's TCP position (a relocation)


def reference_tables(reference: PathReference) -> _RefTables | None:
    """The tables of ``reference`` for the compiled interpolation, or None if it has none.

    A :class:`TabulatedPathReference` (or :class:`DmpPathReference`, same semantics) whose
    ``evaluate`` is the base class's qualifies, and so does a :class:`RelocatedPathReference`
    of one (its per-MP translations of the position, where the MP has a pose objective)
    without an entry blend (that one is evaluated in Python).
    """
    offsets = None
    while isinstance(reference, RelocatedPathReference) \
            and type(reference).evaluate is RelocatedPathReference.evaluate \
            and reference.entry is None:
        o = np.asarray(reference.offsets, dtype=float)
        offsets = o if offsets is None else offsets + o
        reference = reference.base
    if not isinstance(reference, TabulatedPathReference) or type(reference).evaluate not in (
            TabulatedPathReference.evaluate, DmpPathReference.evaluate):
        return None
    r = reference
    m, g = r._q.shape[0], r._grid
    tab = np.concatenate([r._q, r._p, r._quat, r._w, r._dq, r._dp, r._omega, r._dw], axis=2)
    has = np.stack([r._has_q, r._has_pose, r._has_wrench], axis=1).astype(float)
    # Fresh writable copies: numba compiles a read-only array as another type, so a
    # reference whose boundaries are frozen would compile the kernel again inside a cycle.
    return _RefTables(boundaries=np.array(r.boundaries, dtype=float),
                      rows=np.ascontiguousarray(tab.reshape(m * g, NREF)), grid=int(g),
                      inv_span=np.ascontiguousarray(1.0 / r._span),
                      has=np.ascontiguousarray(has),
                      offsets=np.zeros((m, 3)) if offsets is None else offsets.copy())


def sample_into(reference: PathReference, s: np.ndarray, out: np.ndarray,
                has: np.ndarray) -> None:
    """Evaluates any ``reference`` at ``clip(s, 0, 1)`` in Python into the kernel's layout.

    Args:
        out: (K, NREF) the sample's columns (:data:`_REF_FIELDS`).
        has: (K, 3) has_q, has_pose, has_wrench as 0/1.
    """
    ref = reference.evaluate(np.clip(s, 0.0, 1.0))
    for name, _ in _REF_FIELDS:
        out[:, _REF_COLS[name]] = getattr(ref, name)
    has[:, 0] = ref.has_q
    has[:, 1] = ref.has_pose
    has[:, 2] = ref.has_wrench


# ------------------------------------------------------------------------------------------
# Kernels
# ------------------------------------------------------------------------------------------


@numba.njit(cache=True)
def _locate(b, s):
    """MP index of the progress value ``s`` among boundaries ``b`` (eq. (12), as
    :func:`mpic_drake.messages.locate`: clipped to [b_0, b_M], the last MP owns ``s_M``)."""
    m = b.shape[0] - 1
    if s != s:  # NaN: searchsorted puts it past the end
        return m - 1
    s = min(max(s, b[0]), b[m])
    i = 0
    while i < m + 1 and b[i] <= s:
        i += 1
    return min(max(i - 1, 0), m - 1)


@numba.njit(cache=True)
def _interpolate_reference(s, b, rows, grid, inv_span, has_tab, offsets, out, has):
    """``TabulatedPathReference.evaluate(clip(s, 0, 1))`` for one ``s`` into ``out`` (NREF,).

    Linear interpolation between the two grid rows around ``s_loc * (G - 1)``, slopes divided
    by the MP's span (d/ds_loc -> d/ds, eq. (12)), the quaternion normalised; positions moved
    by the MP's offset where it has a pose objective (a relocation).
    """
    s = min(max(s, 0.0), 1.0)
    m = b.shape[0] - 1
    s = min(max(s, b[0]), b[m])
    i = _locate(b, s)
    s_loc = (s - b[i]) / (b[i + 1] - b[i])
    s_loc = min(max(s_loc, 0.0), 1.0)
    x = s_loc * (grid - 1)
    j = min(int(x), grid - 2)
    a = x - j
    r0, r1 = i * grid + j, i * grid + j + 1
    for c in range(out.shape[0]):
        out[c] = (1.0 - a) * rows[r0, c] + a * rows[r1, c]
    for c in range(_R_SLOPES, out.shape[0]):
        out[c] *= inv_span[i]
    nq = np.sqrt(out[_R_QUAT] ** 2 + out[_R_QUAT + 1] ** 2 + out[_R_QUAT + 2] ** 2
                 + out[_R_QUAT + 3] ** 2)
    for c in range(4):
        out[_R_QUAT + c] /= nq
    for c in range(3):
        has[c] = has_tab[i, c]
    if has_tab[i, 1] != 0.0:
        for c in range(3):
            out[_R_P + c] += offsets[i, c]


@numba.njit(cache=True)
def _lu_solve6(A, B):
    """Solves ``A X = B`` for a 6 x 6 ``A`` in place (``B`` (6, m) becomes X, ``A`` its LU
    factors), with partial pivoting (as LAPACK's ``gesv`` behind ``np.linalg.solve``)."""
    m = B.shape[1]
    for c in range(6):
        p, amax = c, abs(A[c, c])
        for r in range(c + 1, 6):
            if abs(A[r, c]) > amax:
                p, amax = r, abs(A[r, c])
        if p != c:
            for j in range(6):
                A[c, j], A[p, j] = A[p, j], A[c, j]
            for j in range(m):
                B[c, j], B[p, j] = B[p, j], B[c, j]
        inv = 1.0 / A[c, c]
        for r in range(c + 1, 6):
            f = A[r, c] * inv
            A[r, c] = f
            for j in range(c + 1, 6):
                A[r, j] -= f * A[c, j]
            for j in range(m):
                B[r, j] -= f * B[c, j]
    for c in range(5, -1, -1):
        d = A[c, c]
        for j in range(m):
            v = B[c, j]
            for r in range(c + 1, 6):
                v -= A[c, r] * B[r, j]
            B[c, j] = v / d


@numba.njit(cache=True)
def _damped_gram_into(J, damping, M, Jtp):
    """``M = J J^T + l^2 I`` (6, 6) and ``Jtp = J`` (6, 7), the right-hand side that a solve
    with ``M`` turns into ``J^{T+}`` (:func:`_force_gain`)."""
    for i in range(6):
        for j in range(i, 6):
            v = 0.0
            for c in range(7):
                v += J[i, c] * J[j, c]
            M[i, j] = v
            M[j, i] = v
        M[i, i] += damping * damping
        for c in range(7):
            Jtp[i, c] = J[i, c]


@numba.njit(cache=True)
def _cartesian_stiffness_into(Jtp, kp, K_c):
    """``K_c = J^{T+} K_p J^{T+ T}`` (6, 6) from ``Jtp = J^{T+}`` (:func:`_force_gain`)."""
    for i in range(6):
        for j in range(i, 6):
            v = 0.0
            for c in range(7):
                v += Jtp[i, c] * kp[c] * Jtp[j, c]
            K_c[i, j] = v
            K_c[j, i] = v


@numba.njit(cache=True)
def _force_gain(J, kp, K_e, S, damping, h, KJ, M, Jtp, K_c, Nm):
    """``h S K_ges J`` of one knot into ``KJ`` (6, 7) (:func:`~mpic_drake.mpc.ocp.force_gain`).

    ``M = J J^T + l^2 I``, ``J^{T+} = M^-1 J``, ``K_c = J^{T+} K_p J^{T+ T}``,
    ``K_ges = (K_c + K_e)^-1 K_e K_c``; rows of unselected axes (``S_i = 0``) are zero.
    """
    _damped_gram_into(J, damping, M, Jtp)
    _lu_solve6(M, Jtp)
    _cartesian_stiffness_into(Jtp, kp, K_c)
    for i in range(6):
        for j in range(6):
            Nm[i, j] = K_c[i, j]
        Nm[i, i] += K_e[i]
        for j in range(6):
            K_c[i, j] *= K_e[i]  # right-hand side K_e K_c, becomes K_ges
    _lu_solve6(Nm, K_c)
    for i in range(6):
        si = S[i]
        for c in range(7):
            if si == 0.0:
                KJ[i, c] = 0.0
                continue
            v = 0.0
            for j in range(6):
                v += (si * K_c[i, j]) * J[j, c]
            KJ[i, c] = h * v


@numba.njit(cache=True)
def _quat_error(R, quat, Rr, Re, qe):
    """``rot_to_quat(R quat_to_rot(quat)^T)`` into ``qe`` (4,), scalar part >= 0 (Shepperd)."""
    w, x, y, z = quat[0], quat[1], quat[2], quat[3]
    Rr[0, 0] = 1 - 2 * (y * y + z * z)
    Rr[0, 1] = 2 * (x * y - w * z)
    Rr[0, 2] = 2 * (x * z + w * y)
    Rr[1, 0] = 2 * (x * y + w * z)
    Rr[1, 1] = 1 - 2 * (x * x + z * z)
    Rr[1, 2] = 2 * (y * z - w * x)
    Rr[2, 0] = 2 * (x * z - w * y)
    Rr[2, 1] = 2 * (y * z + w * x)
    Rr[2, 2] = 1 - 2 * (x * x + y * y)
    for i in range(3):
        for j in range(3):
            Re[i, j] = R[i, 0] * Rr[j, 0] + R[i, 1] * Rr[j, 1] + R[i, 2] * Rr[j, 2]
    tr = Re[0, 0] + Re[1, 1] + Re[2, 2]
    best, top = 0, tr
    for b in range(3):
        if Re[b, b] > top:
            best, top = b + 1, Re[b, b]
    if best == 0:
        r = np.sqrt(1 + tr)
        qe[0] = 0.5 * r
        qe[1] = (Re[2, 1] - Re[1, 2]) / (2 * r)
        qe[2] = (Re[0, 2] - Re[2, 0]) / (2 * r)
        qe[3] = (Re[1, 0] - Re[0, 1]) / (2 * r)
    else:
        i = best - 1
        j, k = (i + 1) % 3, (i + 2) % 3
        r = np.sqrt(max(1 + Re[i, i] - Re[j, j] - Re[k, k], 1e-300))
        qe[0] = (Re[k, j] - Re[j, k]) / (2 * r)
        qe[1 + i] = 0.5 * r
        qe[1 + j] = (Re[j, i] + Re[i, j]) / (2 * r)
        qe[1 + k] = (Re[k, i] + Re[i, k]) / (2 * r)
    if qe[0] < 0:
        for c in range(4):
            qe[c] = -qe[c]


@numba.njit(cache=True)
def _linearize_kernel(z, s_sel, wb, wtab, kd, mp_index, active, ref_mode, rb, rrows, rgrid,
                      rinv_span, rhas, roffsets, ref, has, dh, X_WB, X_7T, par, vec,
                      p_tcp, R_tcp, J_tcp, p_el, J_el,
                      G, KJ, Hy, gy, g_sd, R_w, o_el, o_tcp, J_vF0):
    """One linearisation of the OCP (the formulas of :class:`HorizonLinearizer`); returns
    ``const``.

    Args:
        z: (K, NX) the guess, K = N + 1. s_sel: (K,) progress values choosing the MPs.
        wb, wtab: the window's boundaries and :func:`window_table`.
        kd, mp_index, active: (K, NKD), (K,), (K,) outputs: the knots' MP data.
        ref_mode: 1 to interpolate the reference from ``rb``, ``rrows``, ``rgrid``,
            ``rinv_span``, ``rhas``, ``roffsets`` (:func:`reference_tables`) into ``ref``
            (N, NREF) and ``has`` (N, 3); 0 if they hold the sample already.
        dh, X_WB, X_7T: :func:`chain_constants`.
        par: [N_Q, N_F, s_final, huber_delta, sdot_brake, pinv_damping, h].
        vec: (3, 7) rows kp, gamma, D_inv.
        p_tcp ... J_el: (K, ...) kinematics outputs.
        G ... J_vF0: the :class:`HorizonQp` arrays (N, ...) (``g_sd`` (N,), ``R_w`` (N, 8)).
    """
    K = z.shape[0]
    N = K - 1
    nq, nf, s_final, delta, brake, damping, h = par[0], par[1], par[2], par[3], par[4], \
        par[5], par[6]
    kp, gamma, D_inv = vec[0], vec[1], vec[2]
    # Scratch, once per call.
    links = np.empty((7, 3, 4))
    Mj = np.empty((3, 4))
    M6 = np.empty((6, 6))
    Jtp = np.empty((6, 7))
    K_c = np.empty((6, 6))
    Nm = np.empty((6, 6))
    Rr = np.empty((3, 3))
    Re = np.empty((3, 3))
    qe = np.empty(4)
    r = np.empty(NR)
    W = np.empty(NR)
    Jr = np.zeros((NR, NY))
    y = np.empty(NY)
    A = np.empty((3, 3))
    # MP data of all knots (eq. (10)).
    for k in range(K):
        i = _locate(wb, s_sel[k])
        mp_index[k] = i
        act = False
        for c in range(wtab.shape[1]):
            kd[k, c] = wtab[i, c]
        for c in range(6):
            if kd[k, _C_S + c] != 0.0:
                act = True
        active[k] = act
    # Kinematics of knots 0..N.
    for k in range(K):
        knot_kinematics(z[k, 0:7], dh, X_WB, X_7T, links, Mj, p_tcp[k], R_tcp[k], J_tcp[k],
                        p_el[k], J_el[k])
    # Dynamics blocks and speed rows at knots 0..N-1 (eq. (8b), §4.3's discrete model).
    for k in range(N):
        a = 1.0 if active[k] else 0.0
        J = J_tcp[k]
        for i in range(7):
            cg = -(gamma[i] * D_inv[i])
            for j in range(6):
                G[k, i, j] = J[j, i] * cg * a
        if active[k]:  # else S = 0: no force dynamics
            _force_gain(J, kp, kd[k, _C_KE:_C_KE + 6], kd[k, _C_S:_C_S + 6], damping, h, KJ[k],
                        M6, Jtp, K_c, Nm)
        else:
            KJ[k] = 0.0
        for i in range(3):
            for j in range(6):
                v = 0.0
                for c in range(7):
                    v += J[i, c] * D_inv[c] * J[j, c]
                J_vF0[k, i, j] = -v * a
        for c in range(7):
            R_w[k, c] = kd[k, _C_R + c]
        R_w[k, 7] = kd[k, _C_RS]
    # Stage cost (11) at knots 1..N, row n = k - 1.
    const = 0.0
    for n in range(N):
        k = n + 1
        zk = z[k]
        s = zk[IS]
        if ref_mode == 1:
            _interpolate_reference(s, rb, rrows, rgrid, rinv_span, rhas, roffsets, ref[n],
                                   has[n])
        rf = ref[n]
        Jk = J_tcp[k]
        _stage_residuals(zk, s, rf, has[n], kd[k], p_tcp[k], R_tcp[k], Jk, nq, nf, Rr, Re, qe,
                         A, r, Jr, W)
        # Huber term on s - s_f and the path-speed term.
        x = s - s_final
        ax = abs(x)
        if ax <= delta:
            hv, hg, hc = 0.5 * x * x, x, 1.0
        else:
            hv, hg, hc = delta * (ax - 0.5 * delta), delta * np.sign(x), 0.0
        Q_s, Q_sd = kd[k, _C_QS], kd[k, _C_QSD]
        sd_ref = min(kd[k, _C_SDREF], np.sqrt(2.0 * brake * max(s_final - s_sel[k], 0.0)))
        sd_err = zk[ISD] - sd_ref
        wr2 = 0.0
        for i in range(NR):
            wr2 += W[i] * (r[i] * r[i])
        value = 0.5 * wr2 + Q_s * hv + 0.5 * Q_sd * sd_err ** 2
        s_grad, s_curv = Q_s * hg, Q_s * hc
        # Gauss-Newton products over y = [q, F, s]: Hy = Jr' W Jr, gy = Jr' W (r - Jr y).
        for i in range(7):
            y[i] = zk[i]
        for i in range(6):
            y[7 + i] = zk[_IF0 + i]
        y[YS] = s
        for i in range(NY):
            gy[n, i] = 0.0
            for j in range(NY):
                Hy[n, i, j] = 0.0
        wd2 = 0.0
        for q in range(NR):
            wq = W[q]
            if q < 7 or q >= 13:
                # Joint and wrench rows: their own variable (q_i or F_i) and s.
                c0 = q if q < 7 else q - 6
                a0, a_s = Jr[q, c0], Jr[q, YS]
                v = r[q] - (a0 * y[c0] + a_s * y[YS])
                wd2 += wq * (v * v)
                if wq == 0.0:
                    continue
                w0, w_s = a0 * wq, a_s * wq
                gy[n, c0] += w0 * v
                gy[n, YS] += w_s * v
                Hy[n, c0, c0] += w0 * a0
                Hy[n, c0, YS] += w0 * a_s
                Hy[n, YS, c0] += w_s * a0
                Hy[n, YS, YS] += w_s * a_s
            else:
                # Pose rows: the seven joints and s.
                v = r[q]
                for c in range(7):
                    v -= Jr[q, c] * y[c]
                v -= Jr[q, YS] * y[YS]
                wd2 += wq * (v * v)
                if wq == 0.0:
                    continue
                for ii in range(8):
                    i = ii if ii < 7 else YS
                    wi = Jr[q, i] * wq
                    gy[n, i] += wi * v
                    for jj in range(8):
                        j = jj if jj < 7 else YS
                        Hy[n, i, j] += wi * Jr[q, j]
        Hy[n, YS, YS] += s_curv
        gy[n, YS] += s_grad - s_curv * s
        hk = value - 0.5 * wr2 - 0.5 * Q_sd * (zk[ISD] - sd_ref) ** 2  # Huber value at s_bar
        const += 0.5 * wd2 + (hk - s_grad * s + 0.5 * s_curv * s * s) + 0.5 * Q_sd * sd_ref ** 2
        g_sd[n] = -Q_sd * sd_ref
        # Affine offsets of the elbow and TCP bounds.
        for i in range(3):
            v1 = p_el[k, i]
            v2 = p_tcp[k, i]
            for c in range(7):
                v1 -= J_el[k, i, c] * zk[c]
                v2 -= Jk[i, c] * zk[c]
            o_el[n, i] = v1
            o_tcp[n, i] = v2
    return const


# ------------------------------------------------------------------------------------------
# The linearizer
# ------------------------------------------------------------------------------------------


class _Buffers:
    """The arrays one linearisation writes, for K = N + 1 knots (reused from call to call)."""

    def __init__(self, K: int):
        N = K - 1
        self.K = K
        self.kd = np.empty((K, NKD))
        self.mp_index = np.empty(K, dtype=np.int64)
        self.active = np.empty(K, dtype=np.bool_)
        self.ref = np.empty((N, NREF))
        self.has = np.empty((N, 3))
        self.p_tcp, self.R_tcp = np.empty((K, 3)), np.empty((K, 3, 3))
        self.J_tcp = np.empty((K, 6, 7))
        self.p_el, self.J_el = np.empty((K, 3)), np.empty((K, 3, 7))
        self.G, self.KJ = np.empty((N, 7, NF)), np.empty((N, NF, 7))
        self.Hy, self.gy = np.empty((N, NY, NY)), np.empty((N, NY))
        self.g_sd, self.R_w = np.empty(N), np.empty((N, NU))
        self.o_el, self.o_tcp = np.empty((N, 3)), np.empty((N, 3))
        self.J_vF0 = np.empty((N, 3, NF))
        # The views the results are made of (built once: a view of a buffer stays valid).
        self._kd_fields = {name: self.kd[:, col] for name, col in _KNOT_COLS.items()}
        self.H_sd = self._kd_fields["Q_sdot"][1:]
        self.J_el1, self.J_tcp1 = self.J_el[1:], self.J_tcp[1:, :3]
        self.J_v0 = self.J_tcp[:-1, :3]

    def knot_data(self) -> KnotData:
        """The :class:`KnotData` of the last call, as views of the buffers."""
        return KnotData(mp_index=self.mp_index, active=self.active, **self._kd_fields)


# Placeholder tables of the kernel's reference arguments when the sample is evaluated in Python.
_NO_TABLES = _RefTables(boundaries=np.array([0.0, 1.0]), rows=np.zeros((2, NREF)), grid=2,
                        inv_span=np.ones(1), has=np.zeros((1, 3)), offsets=np.zeros((1, 3)))


class _IdentityCache:
    """A few values computed from immutable objects, keyed by the objects' identity."""

    def __init__(self, size: int = 4):
        self._items: OrderedDict[int, tuple[object, object]] = OrderedDict()
        self._size = size

    def get(self, obj, build):
        item = self._items.get(id(obj))
        if item is not None and item[0] is obj:
            return item[1]
        value = build(obj)
        self._items[id(obj)] = (obj, value)  # keeps obj alive, so its id stays unique
        while len(self._items) > self._size:
            self._items.popitem(last=False)
        return value


class CompiledLinearizer:
    """:class:`~mpic_drake.mpc.linearize.HorizonLinearizer` compiled with numba (module doc).

    Args:
        model: the §4.3 model; its kinematics must be a
            :class:`~mpic_drake.robot.kinematics.PandaKinematics` (the compiled chain). Its
            step (``h``, ``gamma``) is read on every call, like the numpy linearizer does.
        reuse_buffers: True (default): the returned arrays are the linearizer's own buffers,
            overwritten by the next call; False: each call returns fresh copies.
        warm: compile (or load from numba's cache) now, see :func:`warm_up`.
    """

    def __init__(self, model: MpicModel, reuse_buffers: bool = True, warm: bool = True):
        if not isinstance(model.kin, PandaKinematics):
            raise TypeError(f"CompiledLinearizer needs PandaKinematics, got "
                            f"{type(model.kin).__name__}")
        self.model = model
        self.cfg = model.cfg
        self.reuse_buffers = reuse_buffers
        self._buf: _Buffers | None = None
        self._windows = _IdentityCache()
        self._references = _IdentityCache()
        self._chain_key = self._vec_key = None
        if warm:
            warm_up()

    def linearize(self, problem: MpcProblem, guess: Trajectory) -> HorizonQp:
        """Builds the Gauss-Newton QP blocks around ``guess`` (whose z_0 is the measured state)."""
        cfg, model = self.cfg, self.model
        z = _writable(guess.z)
        K = z.shape[0]
        if self._buf is None or self._buf.K != K:
            self._buf = _Buffers(K)
        b = self._buf
        s_sel = z[:, IS] if problem.mp_index_s is None else problem.mp_index_s
        s_sel = _writable(s_sel)
        window = problem.window
        wb, wtab = self._windows.get(window, _window_arrays)
        tables = self._references.get(problem.reference, reference_tables)
        if tables is None:
            sample_into(problem.reference, z[1:, IS], b.ref, b.has)
            tables, mode = _NO_TABLES, 0
        else:
            mode = 1
        dh, X_WB, X_7T = self._chain()
        par = np.array([N_Q, N_F, cfg.s_final, cfg.huber_delta, cfg.sdot_brake,
                        cfg.pinv_damping, model.h])
        vec = self._model_vectors()
        const = _linearize_kernel(
            z, s_sel, wb, wtab, b.kd, b.mp_index, b.active, mode,
            tables.boundaries, tables.rows, tables.grid, tables.inv_span, tables.has,
            tables.offsets, b.ref, b.has, dh, X_WB, X_7T, par, vec,
            b.p_tcp, b.R_tcp, b.J_tcp, b.p_el, b.J_el,
            b.G, b.KJ, b.Hy, b.gy, b.g_sd, b.R_w, b.o_el, b.o_tcp, b.J_vF0)
        kd = b.knot_data()
        hq = HorizonQp(kd=kd, G=b.G, KJ=b.KJ, Hy=b.Hy, gy=b.gy, H_sd=b.H_sd, g_sd=b.g_sd,
                       R_w=b.R_w, const=float(const), J_el=b.J_el1, o_el=b.o_el,
                       J_tcp=b.J_tcp1, o_tcp=b.o_tcp, J_v0=b.J_v0, J_vF0=b.J_vF0)
        return hq if self.reuse_buffers else copy_horizon_qp(hq)

    def _chain(self):
        """:func:`chain_constants` of the model's kinematics (rebuilt if its ``X_WB`` object
        changes; ``X_7T`` is fixed at its construction, as for the numpy chain)."""
        kin = self.model.kin
        key = (kin.X_WB, kin._X_7T)
        if not _same_objects(key, self._chain_key):
            self._chain_key, self._chain_value = key, chain_constants(kin)
        return self._chain_value

    def _model_vectors(self) -> np.ndarray:
        """(3, 7) rows ``kp``, ``gamma``, ``D_inv`` (rebuilt when one of them is replaced, e.g.
        by :meth:`MpicModel.set_step`)."""
        key = (self.cfg.kp, self.model.gamma, self.model.D_inv)
        if not _same_objects(key, self._vec_key):
            self._vec_key = key
            self._vec_value = np.stack([np.asarray(a, dtype=float) for a in key])
        return self._vec_value


def _same_objects(a: tuple, b: tuple | None) -> bool:
    """Whether ``b`` holds the very objects of ``a`` (not merely equal ones)."""
    return b is not None and all(x is y for x, y in zip(a, b, strict=True))


def _writable(a) -> np.ndarray:
    """``a`` as a writable C-contiguous float array (copied only if it is not one already), so
    that read-only inputs (frozen message arrays) do not compile a second kernel signature."""
    a = np.asarray(a)
    if a.dtype == np.float64 and a.flags.c_contiguous and a.flags.writeable:
        return a
    return np.array(a, dtype=float, order="C")


def _window_arrays(window: MpWindow) -> tuple[np.ndarray, np.ndarray]:
    """The window's boundaries (writable copy) and :func:`window_table`."""
    return np.array(window.boundaries, dtype=float), window_table(window)


def copy_horizon_qp(hq: HorizonQp) -> HorizonQp:
    """A :class:`HorizonQp` whose arrays (and ``kd``'s) are copies (keeps a result past the
    next call of a :class:`CompiledLinearizer`)."""
    kd = KnotData(**{k: np.array(v) for k, v in hq.kd.__dict__.items()})
    return dataclasses.replace(hq, kd=kd, **{
        f.name: np.array(getattr(hq, f.name)) for f in dataclasses.fields(hq)
        if f.name not in ("kd", "const")})


_WARM = False


def warm_up() -> float:
    """Compiles the kernels (or loads them from numba's cache) on a tiny dummy problem.

    Returns:
        The seconds it took (0 if already done in this process).
    """
    global _WARM
    if _WARM:
        return 0.0
    t0 = time.perf_counter()
    model = MpicModel(PandaKinematics(), OcpConfig(N=2))
    ref = TabulatedPathReference([0.0, 1.0], [MpTable(
        p=np.zeros((2, 3)), dp=np.zeros((2, 3)), quat=np.tile([1.0, 0, 0, 0], (2, 1)),
        omega=np.zeros((2, 3)))])
    win = MpWindow([0.0, 1.0], [MpSpec("warm-up", 0.0, 1.0, force_axes=[0, 0, 1, 0, 0, 0])])
    z = np.zeros((3, NX))
    lin = CompiledLinearizer(model, warm=False)
    lin.linearize(MpcProblem(z[0], ref, win), Trajectory(z, np.zeros((2, NU))))
    _warm_up_nlp(model)
    _WARM = True
    return time.perf_counter() - t0


# ------------------------------------------------------------------------------------------
# The exact NLP's evaluators (mpc/nlp.py: _DynamicsBlock, _CostBlock)
# ------------------------------------------------------------------------------------------
#
# Values and exact Jacobians of the NLP's nonlinear rows and of the tracking cost (11), the
# formulas of the numpy evaluators in mpc/nlp.py knot by knot. Unlike the RTI's linearisation
# above, the dynamics rows keep every q-derivative: d(J^T F)/dq in the joint rows and
# d(S K_ges J)/dq qdot_d in the force rows (ocp.py drops both in the RTI).

# Kinematic soft rows of a dynamics block, in the order of the program's groups.
KIN_ELBOW, KIN_TCP, KIN_SPEED = 0, 1, 2


@numba.njit(cache=True)
def _jacobian_derivative_into(links, J, dJ):
    """``dJ[i, :, j] = d J[:, j] / d q_i`` of the TCP Jacobian ``J`` (6, 7) of one
    configuration (:meth:`PandaKinematics.jacobian_derivative`): ``z_i x J_v,j`` and
    ``z_i x z_j`` for i < j, ``z_j x J_v,i`` and 0 for i >= j (joint axes ``z`` from
    ``links`` of :func:`knot_kinematics`)."""
    for i in range(7):
        zi0, zi1, zi2 = links[i, 0, 2], links[i, 1, 2], links[i, 2, 2]
        for j in range(7):
            if i < j:
                v0, v1, v2 = J[0, j], J[1, j], J[2, j]
                dJ[i, 0, j] = zi1 * v2 - zi2 * v1
                dJ[i, 1, j] = zi2 * v0 - zi0 * v2
                dJ[i, 2, j] = zi0 * v1 - zi1 * v0
                w0, w1, w2 = J[3, j], J[4, j], J[5, j]
                dJ[i, 3, j] = zi1 * w2 - zi2 * w1
                dJ[i, 4, j] = zi2 * w0 - zi0 * w2
                dJ[i, 5, j] = zi0 * w1 - zi1 * w0
            else:
                zj0, zj1, zj2 = links[j, 0, 2], links[j, 1, 2], links[j, 2, 2]
                v0, v1, v2 = J[0, i], J[1, i], J[2, i]
                dJ[i, 0, j] = zj1 * v2 - zj2 * v1
                dJ[i, 1, j] = zj2 * v0 - zj0 * v2
                dJ[i, 2, j] = zj0 * v1 - zj1 * v0
                dJ[i, 3, j] = dJ[i, 4, j] = dJ[i, 5, j] = 0.0


@numba.njit(cache=True)
def _lu6(A, piv):
    """LU factors of a 6 x 6 ``A`` in place with partial pivoting (row swaps in ``piv``)."""
    for c in range(6):
        p, amax = c, abs(A[c, c])
        for r in range(c + 1, 6):
            if abs(A[r, c]) > amax:
                p, amax = r, abs(A[r, c])
        piv[c] = p
        if p != c:
            for j in range(6):
                A[c, j], A[p, j] = A[p, j], A[c, j]
        inv = 1.0 / A[c, c]
        for r in range(c + 1, 6):
            A[r, c] *= inv
            f = A[r, c]
            for j in range(c + 1, 6):
                A[r, j] -= f * A[c, j]


@numba.njit(cache=True)
def _lu6_solve(LU, piv, B):
    """Solves ``A X = B`` in place (``B`` (6, m)) with the factors of :func:`_lu6`."""
    m = B.shape[1]
    for c in range(6):  # B <- P B (the factors' rows were swapped whole)
        p = piv[c]
        if p != c:
            for j in range(m):
                B[c, j], B[p, j] = B[p, j], B[c, j]
    for c in range(6):
        for r in range(c + 1, 6):
            f = LU[r, c]
            if f != 0.0:
                for j in range(m):
                    B[r, j] -= f * B[c, j]
    for c in range(5, -1, -1):
        d = 1.0 / LU[c, c]
        for j in range(m):
            v = B[c, j]
            for r in range(c + 1, 6):
                v -= LU[c, r] * B[r, j]
            B[c, j] = v * d


@numba.njit(cache=True)
def _force_gain_and_derivative(J, dJ, kp, K_e, S, damping, h, KJ, dKJ):
    """``h S K_ges J`` (6, 7) into ``KJ`` and its derivative along each joint into ``dKJ``
    (7, 6, 7), index 0 the joint (:func:`~mpic_drake.mpc.ocp.force_gain_derivative`)::

        dM = dJ J^T + J dJ^T,  dJ^{T+} = M^-1 (dJ - dM J^{T+}),
        dK_c = dJ^{T+} K_p J^{T+ T} + J^{T+} K_p dJ^{T+ T},
        dK_ges = N^-1 (K_e dK_c - dK_c K_ges),  d(S K_ges J) = S (dK_ges J + K_ges dJ).
    """
    M = np.empty((6, 6))
    Nm = np.empty((6, 6))
    Jtp = np.empty((6, 7))
    K_c = np.empty((6, 6))
    K_g = np.empty((6, 6))
    piv_m = np.empty(6, dtype=np.int64)
    piv_n = np.empty(6, dtype=np.int64)
    T = np.empty((6, 7))
    Ad = np.empty((6, 6))
    R = np.empty((6, 6))
    _damped_gram_into(J, damping, M, Jtp)
    _lu6(M, piv_m)
    _lu6_solve(M, piv_m, Jtp)
    _cartesian_stiffness_into(Jtp, kp, K_c)
    for i in range(6):
        for j in range(6):
            Nm[i, j] = K_c[i, j]
            K_g[i, j] = K_e[i] * K_c[i, j]
        Nm[i, i] += K_e[i]
    _lu6(Nm, piv_n)
    _lu6_solve(Nm, piv_n, K_g)  # K_ges
    for i in range(6):
        for c in range(7):
            v = 0.0
            for j in range(6):
                v += K_g[i, j] * J[j, c]
            KJ[i, c] = h * S[i] * v
    for d in range(7):
        dJd = dJ[d]
        # dM = dJ J^T + J dJ^T (symmetric), T = dJ - dM J^{T+}, dJ^{T+} = M^-1 T.
        for i in range(6):
            for j in range(i, 6):
                v = 0.0
                for c in range(7):
                    v += dJd[i, c] * J[j, c] + J[i, c] * dJd[j, c]
                Ad[i, j] = v
                Ad[j, i] = v
        for i in range(6):
            for c in range(7):
                v = dJd[i, c]
                for j in range(6):
                    v -= Ad[i, j] * Jtp[j, c]
                T[i, c] = v
        _lu6_solve(M, piv_m, T)
        # dK_c = A + A^T with A = dJ^{T+} K_p J^{T+ T}; R = K_e dK_c - dK_c K_ges.
        for i in range(6):
            for j in range(6):
                v = 0.0
                for c in range(7):
                    v += T[i, c] * kp[c] * Jtp[j, c]
                Ad[i, j] = v
        for i in range(6):
            for j in range(i, 6):
                v = Ad[i, j] + Ad[j, i]
                Ad[i, j] = v
                Ad[j, i] = v
        for i in range(6):
            for j in range(6):
                v = K_e[i] * Ad[i, j]
                for c in range(6):
                    v -= Ad[i, c] * K_g[c, j]
                R[i, j] = v
        _lu6_solve(Nm, piv_n, R)  # dK_ges
        for i in range(6):
            si = h * S[i]
            for c in range(7):
                if si == 0.0:
                    dKJ[d, i, c] = 0.0
                    continue
                v = 0.0
                for j in range(6):
                    v += R[i, j] * J[j, c] + K_g[i, j] * dJd[j, c]
                dKJ[d, i, c] = si * v


@numba.njit(cache=True)
def nlp_dynamics_kernel(v, lq, lF, lqd, lv, lsp, lsm, kinds, S, K_e, act, dh, X_WB, X_7T,
                        par, vec, val, Jac):
    """Values and Jacobian of a dynamics block of the NLP (``nlp._DynamicsBlock``).

    Per knot b of the block, rows ``[q (7), F (6), kinematic groups (3 each)]``::

        q:     q_{b+1} - (q_d + h qdot_d + phi (q_b - q_d) - a gamma D^-1 J(q_b)^T F_b)
        F:     F_{b+1} - (F_b + h S K_ges(q_b) J(q_b) qdot_d)
        elbow: p_elbow(q_{b+1}) - sigma^+ + sigma^-        tcp: p_tcp(q_{b+1}) - ...
        speed: J_v(q_b) (qdot_d + K_D (q_d - q_b) - a D^-1 J(q_b)^T F_b) - ...

    Args:
        v: (n,) the block's variables. lq, lF: (B + 1, 7), (B + 1, 6) positions of q, F of
            knots k0..k1 in ``v``; lqd, lv: (B, 7) of q_d, qdot_d of knots k0..k1-1; lsp, lsm:
            (B, G) of the kinematic groups' slacks. kinds: (G,) :data:`KIN_ELBOW`,
            :data:`KIN_TCP` or :data:`KIN_SPEED` per group.
        S, K_e: (B, 6); act: (B,) 1.0 where the force model is active.
        par: [h, pinv_damping]; vec: (5, 7) rows kp, gamma, D_inv, K_D, phi.
        val: (B, 13 + 3 G) output; Jac: (B, 13 + 3 G, n) output (fully written).
    """
    B = lqd.shape[0]
    G = kinds.shape[0]
    h, damping = par[0], par[1]
    kp, gamma, D_inv, K_D, phi = vec[0], vec[1], vec[2], vec[3], vec[4]
    links = np.empty((7, 3, 4))
    Mj = np.empty((3, 4))
    p0, R0, J0 = np.empty(3), np.empty((3, 3)), np.empty((6, 7))
    pe0, Je0 = np.empty(3), np.empty((3, 7))
    p1, R1, J1 = np.empty(3), np.empty((3, 3)), np.empty((6, 7))
    pe1, Je1 = np.empty(3), np.empty((3, 7))
    dJ = np.empty((7, 6, 7))
    KJ = np.empty((6, 7))
    dKJ = np.empty((7, 6, 7))
    JtF = np.empty(7)
    dJtF = np.empty((7, 7))  # [row i, joint d] = d (J^T F)_i / d q_d
    qdot = np.empty(7)
    Jac[:] = 0.0
    for b in range(B):
        a = act[b]
        q0 = np.empty(7)
        for i in range(7):
            q0[i] = v[lq[b, i]]
        knot_kinematics(q0, dh, X_WB, X_7T, links, Mj, p0, R0, J0, pe0, Je0)
        _jacobian_derivative_into(links, J0, dJ)
        for i in range(7):
            s = 0.0
            for r in range(6):
                s += J0[r, i] * v[lF[b, r]]
            JtF[i] = s
            for d in range(7):
                s = 0.0
                for r in range(6):
                    s += dJ[d, r, i] * v[lF[b, r]]
                dJtF[i, d] = s
        # Joint rows.
        for i in range(7):
            cg = a * gamma[i] * D_inv[i]
            qd_i, u_i = v[lqd[b, i]], v[lv[b, i]]
            val[b, i] = v[lq[b + 1, i]] - (qd_i + h * u_i + phi[i] * (q0[i] - qd_i)
                                           - cg * JtF[i])
            Jac[b, i, lq[b + 1, i]] = 1.0
            for d in range(7):
                Jac[b, i, lq[b, d]] = cg * dJtF[i, d]
            Jac[b, i, lq[b, i]] -= phi[i]
            Jac[b, i, lqd[b, i]] = -(1.0 - phi[i])
            Jac[b, i, lv[b, i]] = -h
            for r in range(6):
                Jac[b, i, lF[b, r]] = cg * J0[r, i]
        # Force rows.
        forced = False
        if a != 0.0:
            for r in range(6):
                if S[b, r] != 0.0:
                    forced = True
        if forced:
            _force_gain_and_derivative(J0, dJ, kp, K_e[b], S[b], damping, h, KJ, dKJ)
        for r in range(6):
            row = 7 + r
            s = v[lF[b + 1, r]] - v[lF[b, r]]
            Jac[b, row, lF[b + 1, r]] = 1.0
            Jac[b, row, lF[b, r]] = -1.0
            if forced:
                for c in range(7):
                    s -= KJ[r, c] * v[lv[b, c]]
                    Jac[b, row, lv[b, c]] = -KJ[r, c]
                for d in range(7):
                    t = 0.0
                    for c in range(7):
                        t += dKJ[d, r, c] * v[lv[b, c]]
                    Jac[b, row, lq[b, d]] = -t
            val[b, row] = s
        # Kinematic soft rows.
        have_next = False
        for g in range(G):
            if kinds[g] != KIN_SPEED:
                have_next = True
        if have_next:
            q1 = np.empty(7)
            for i in range(7):
                q1[i] = v[lq[b + 1, i]]
            knot_kinematics(q1, dh, X_WB, X_7T, links, Mj, p1, R1, J1, pe1, Je1)
        for g in range(G):
            r0 = 13 + 3 * g
            if kinds[g] == KIN_ELBOW or kinds[g] == KIN_TCP:
                for i in range(3):
                    if kinds[g] == KIN_ELBOW:
                        val[b, r0 + i] = pe1[i]
                        for c in range(7):
                            Jac[b, r0 + i, lq[b + 1, c]] = Je1[i, c]
                    else:
                        val[b, r0 + i] = p1[i]
                        for c in range(7):
                            Jac[b, r0 + i, lq[b + 1, c]] = J1[i, c]
            else:
                for c in range(7):
                    qdot[c] = (v[lv[b, c]] + K_D[c] * (v[lqd[b, c]] - q0[c])
                               - a * D_inv[c] * JtF[c])
                for i in range(3):
                    s = 0.0
                    for c in range(7):
                        s += J0[i, c] * qdot[c]
                        Jac[b, r0 + i, lv[b, c]] = J0[i, c]
                        Jac[b, r0 + i, lqd[b, c]] = J0[i, c] * K_D[c]
                    val[b, r0 + i] = s
                    for r in range(6):
                        t = 0.0
                        for c in range(7):
                            t += J0[i, c] * D_inv[c] * J0[r, c]
                        Jac[b, r0 + i, lF[b, r]] = -a * t
                    for d in range(7):
                        t = -J0[i, d] * K_D[d]
                        for c in range(7):
                            t += dJ[d, i, c] * qdot[c] - a * J0[i, c] * D_inv[c] * dJtF[c, d]
                        Jac[b, r0 + i, lq[b, d]] = t
            for i in range(3):
                val[b, r0 + i] += -v[lsp[b, g]] + v[lsm[b, g]]
                Jac[b, r0 + i, lsp[b, g]] = -1.0
                Jac[b, r0 + i, lsm[b, g]] = 1.0


@numba.njit(cache=True)
def _stage_residuals(zk, s, rf, hs, kdk, p, R, Jk, nq, nf, Rr, Re, qe, A, r, Jr, W):
    """The residuals ``r`` (NR,) of the stage cost (11) at one knot, their Jacobian ``Jr``
    (NR, NY) over ``y = [q, F, s]`` (entries outside the pattern untouched) and weights ``W``
    (:func:`~mpic_drake.mpc.cost.tracking_cost`; the reference sample ``rf`` taken at ``s``,
    ``hs`` its has-flags, ``kdk`` the knot's table row, ``p``, ``R``, ``Jk`` its TCP pose and
    Jacobian)."""
    inside = 1.0 if (s >= 0.0 and s <= 1.0) else 0.0
    for i in range(7):
        r[i] = nq * (zk[i] - rf[_R_Q + i])
        Jr[i, i] = nq
        Jr[i, 13] = -nq * rf[_R_DQ + i] * inside
        W[i] = kdk[_C_QQ + i] * hs[0]
    for i in range(3):
        r[7 + i] = p[i] - rf[_R_P + i]
        for c in range(7):
            Jr[7 + i, c] = Jk[i, c]
        Jr[7 + i, 13] = -rf[_R_DP + i] * inside
        W[7 + i] = kdk[_C_QP + i] * hs[1]
    _quat_error(R, rf[_R_QUAT:_R_QUAT + 4], Rr, Re, qe)
    eta, ex, ey, ez = qe[0], qe[1], qe[2], qe[3]
    A[0, 0], A[0, 1], A[0, 2] = eta, ez, -ey
    A[1, 0], A[1, 1], A[1, 2] = -ez, eta, ex
    A[2, 0], A[2, 1], A[2, 2] = ey, -ex, eta
    om = rf[_R_OM:_R_OM + 3]
    for i in range(3):
        r[10 + i] = qe[1 + i]
        for c in range(7):
            Jr[10 + i, c] = (0.5 * A[i, 0]) * Jk[3, c] + (0.5 * A[i, 1]) * Jk[4, c] \
                + (0.5 * A[i, 2]) * Jk[5, c]
        v = (eta if i == 0 else -A[i, 0]) * om[0] + (eta if i == 1 else -A[i, 1]) * om[1] \
            + (eta if i == 2 else -A[i, 2]) * om[2]
        Jr[10 + i, 13] = -0.5 * v * inside
        W[10 + i] = kdk[_C_QP + 3 + i] * hs[1]
    for i in range(6):
        r[13 + i] = nf * (zk[_IF0 + i] - rf[_R_W + i])
        Jr[13 + i, 7 + i] = nf
        Jr[13 + i, 13] = -nf * rf[_R_DW + i] * inside
        W[13 + i] = kdk[_C_QF + i] * hs[2]


@numba.njit(cache=True)
def nlp_cost_kernel(v, kd, s_sel, ref_mode, rb, rrows, rgrid, rinv_span, rhas, roffsets, ref,
                    has, dh, X_WB, X_7T, par, grad):
    """The tracking cost (11) of a block of knots and its exact gradient (``nlp._CostBlock``);
    returns the value.

    Args:
        v: (B * 15,) per knot ``[q (7), F (6), s, sdot]``.
        kd: (B, NKD) the knots' MP data (:func:`knot_table`); s_sel: (B,) the progress values
            that chose them (the braking cap of the speed reference).
        ref_mode, rb ... roffsets, ref, has: as in :func:`_linearize_kernel` (``ref`` (B, NREF),
            ``has`` (B, 3)), the reference taken at each knot's ``s``.
        par: [N_Q, N_F, s_final, huber_delta, sdot_brake].
        grad: (B, 15) output.
    """
    B = kd.shape[0]
    nq, nf, s_final, delta, brake = par[0], par[1], par[2], par[3], par[4]
    links = np.empty((7, 3, 4))
    Mj = np.empty((3, 4))
    p, R, Jk = np.empty(3), np.empty((3, 3)), np.empty((6, 7))
    pe, Je = np.empty(3), np.empty((3, 7))
    Rr, Re, qe, A = np.empty((3, 3)), np.empty((3, 3)), np.empty(4), np.empty((3, 3))
    r, W = np.empty(NR), np.empty(NR)
    Jr = np.zeros((NR, NY))
    zk = np.zeros(NX)
    total = 0.0
    for b in range(B):
        o = 15 * b
        for i in range(7):
            zk[i] = v[o + i]
        for i in range(6):
            zk[_IF0 + i] = v[o + 7 + i]
        s, sd = v[o + 13], v[o + 14]
        zk[IS], zk[ISD] = s, sd
        if ref_mode == 1:
            _interpolate_reference(s, rb, rrows, rgrid, rinv_span, rhas, roffsets, ref[b],
                                   has[b])
        knot_kinematics(zk[0:7], dh, X_WB, X_7T, links, Mj, p, R, Jk, pe, Je)
        _stage_residuals(zk, s, ref[b], has[b], kd[b], p, R, Jk, nq, nf, Rr, Re, qe, A, r, Jr,
                         W)
        x = s - s_final
        ax = abs(x)
        if ax <= delta:
            hv, hg = 0.5 * x * x, x
        else:
            hv, hg = delta * (ax - 0.5 * delta), delta * np.sign(x)
        Q_s, Q_sd = kd[b, _C_QS], kd[b, _C_QSD]
        sd_ref = min(kd[b, _C_SDREF], np.sqrt(2.0 * brake * max(s_final - s_sel[b], 0.0)))
        sd_err = sd - sd_ref
        wr2 = 0.0
        for i in range(15):
            grad[b, i] = 0.0
        for q in range(NR):
            wr = W[q] * r[q]
            wr2 += wr * r[q]
            if wr == 0.0:
                continue
            if q < 7 or q >= 13:
                c0 = q if q < 7 else q - 6
                grad[b, c0] += Jr[q, c0] * wr
            else:
                for c in range(7):
                    grad[b, c] += Jr[q, c] * wr
            grad[b, 13] += Jr[q, YS] * wr
        grad[b, 13] += Q_s * hg
        grad[b, 14] = Q_sd * sd_err
        total += 0.5 * wr2 + Q_s * hv + 0.5 * Q_sd * sd_err * sd_err
    return total


def knot_table(kd: KnotData) -> np.ndarray:
    """(K, NKD) the columns of a :class:`KnotData` in the layout of :func:`window_table`."""
    K = kd.Q_q.shape[0]
    out = np.empty((K, NKD))
    for name, n in _KNOT_FIELDS:
        out[:, _KNOT_COLS[name]] = np.asarray(getattr(kd, name), dtype=float).reshape(
            K, n) if n else np.asarray(getattr(kd, name), dtype=float)
    return out


def _warm_up_nlp(model: MpicModel) -> None:
    """Runs the NLP's kernels once on dummy data of the types ``mpc/nlp.py`` passes."""
    dh, X_WB, X_7T = chain_constants(model.kin)
    lq, lF = np.arange(14).reshape(2, 7), 14 + np.arange(12).reshape(2, 6)
    lqd, lv = 26 + np.arange(7).reshape(1, 7), 33 + np.arange(7).reshape(1, 7)
    lsp, lsm = np.array([[40, 41, 42]]), np.array([[43, 44, 45]])
    kinds = np.array([KIN_ELBOW, KIN_TCP, KIN_SPEED])
    v = np.zeros(46)
    v[:14] = np.tile(pp.Q_HOME, 2)
    vec = np.ones((5, 7))
    nlp_dynamics_kernel(v, lq, lF, lqd, lv, lsp, lsm, kinds, np.ones((1, 6)),
                        np.full((1, 6), 1e4), np.ones(1), dh, X_WB, X_7T, np.array([0.01, 0.05]),
                        vec, np.empty((1, 22)), np.empty((1, 22, 46)))
    kd = np.zeros((1, NKD))
    ref, has = np.zeros((1, NREF)), np.zeros((1, 3))
    ref[0, _R_QUAT] = 1.0
    t = _NO_TABLES
    nlp_cost_kernel(np.concatenate([pp.Q_HOME, np.zeros(8)]), kd, np.zeros(1), 0,
                    t.boundaries, t.rows, t.grid, t.inv_span, t.has, t.offsets, ref, has,
                    dh, X_WB, X_7T, np.ones(5), np.empty((1, 15)))
