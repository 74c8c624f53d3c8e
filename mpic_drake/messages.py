"""The values the systems exchange (docs/architecture.md §4.4) and the names of their ports.

Every LeafSystem of the controller diagram meets the others here:

* :class:`PathReference` travels on ``path_reference`` (DmpReference -> MpicPfController): for an
  array of global progress values ``s`` it answers the reference of the MP that contains each
  ``s`` and its derivative with respect to ``s`` (paper eq. (12) maps ``s`` to ``s_loc``). The
  tabulated implementations live with the DMPs (:mod:`mpic_drake.dmp.tabulated`).
* :class:`MpWindow` travels on ``mp_window`` (TaskSequencer -> MpicPfController): the MP
  boundaries ``s_i``, the MP index of predicted progress values (``psi`` of eq. (10)) and each MP's
  strategy ``Q`` and constraints ``B`` as numbers, stacked per knot without a Python loop.
* :class:`GoalOffset` travels on ``goal`` (into the DmpReference), :data:`Progress` on
  ``progress``, :class:`SolverStats` on ``solver_stats`` and :class:`TaskStatus` on
  ``task_status``.

All objects here are immutable: a producer publishes a new object when something changes (a
moved goal, an MP transition) and never mutates one it has published, so consumers may cache by
identity.

Conventions (docs/architecture.md §3): SI units, quaternions ``(w, x, y, z)``, wrenches are the
wrench the robot exerts on the environment, world-aligned axes, at the TCP, ``[f_x, f_y, f_z, m_x,
m_y, m_z]``.
"""

from __future__ import annotations

import dataclasses
import enum
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.containers import namedview

from mpic_drake.robot import panda_params

NQ = panda_params.NUM_JOINTS

# Port names shared by the systems and the station builder.
PORT_ROBOT_STATE = "robot_state"  # [q (7), v (7)]
PORT_DESIRED_STATE = "desired_state"  # [q_d (7), qdot_d (7)]
PORT_WRENCH_ESTIMATE = "wrench_estimate"  # (6,) docs/architecture.md §3 convention
PORT_PATH_REFERENCE = "path_reference"  # PathReference
PORT_MP_WINDOW = "mp_window"  # MpWindow
PORT_PROGRESS = "progress"  # [s, sdot, sddot]
PORT_SOLVER_STATS = "solver_stats"  # SolverStats
PORT_TASK_STATUS = "task_status"  # TaskStatus
PORT_GOAL = "goal"  # GoalOffset or None
PORT_TCP_POSE = "tcp_pose"  # [x, y, z, qw, qx, qy, qz] of the TCP in world
PORT_ELBOW_POSITION = "elbow_position"  # origin of panda_link4 in world

Progress = namedview("Progress", ["s", "sdot", "sddot"])
"""The ``progress`` vector: path progress ``s`` and its first two time derivatives (the path
dynamics of the MPIC-PF, docs/architecture.md §4.3); ``Progress(port.Eval(context)).s``."""


def _frozen_array(x, shape=None, dtype=float) -> np.ndarray:
    a = np.array(x, dtype=dtype)
    if shape is not None and a.shape != shape:
        raise ValueError(f"expected shape {shape}, got {a.shape}")
    a.setflags(write=False)
    return a


# --------------------------------------------------------------------------------------------
# path_reference
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ReferenceSample:
    """A reference evaluated at K global progress values (one row per value).

    Derivatives are with respect to the *global* progress ``s`` (the MPC's state), i.e. the
    ``s_loc`` slope of the DMP divided by the MP's span ``s_{i+1} - s_i`` (eq. (12)).

    Attributes:
        s: (K,) the progress values asked for, clipped to [0, 1].
        mp_index: (K,) int, the MP that contains each value.
        s_loc: (K,) local progress of that MP, eq. (12).
        q, dq_ds: (K, 7) joint reference and slope (zeros where the MP has no joint objective).
        p, dp_ds: (K, 3) TCP position reference in world and slope.
        quat: (K, 4) TCP orientation reference, unit quaternion (w, x, y, z), world frame.
        omega_s: (K, 3) angular "velocity" of the orientation reference per unit ``s``, world
            axes (d quat / ds = 0.5 * [0, omega_s] * quat).
        wrench, dwrench_ds: (K, 6) wrench reference and slope (docs/architecture.md §3 convention).
        has_q, has_pose, has_wrench: (K,) bool, which objectives the MP defines (paper's P).
    """

    s: np.ndarray
    mp_index: np.ndarray
    s_loc: np.ndarray
    q: np.ndarray
    dq_ds: np.ndarray
    p: np.ndarray
    dp_ds: np.ndarray
    quat: np.ndarray
    omega_s: np.ndarray
    wrench: np.ndarray
    dwrench_ds: np.ndarray
    has_q: np.ndarray
    has_pose: np.ndarray
    has_wrench: np.ndarray


class PathReference:
    """Base class of the object on the ``path_reference`` port.

    Subclasses implement :meth:`evaluate`; it must be vectorised (no per-point Python loop),
    because the MPC asks for N + 1 = 41 points every 10 ms.
    """

    @property
    def boundaries(self) -> np.ndarray:
        """(M + 1,) increasing MP boundaries ``s_0 = 0 < s_1 < ... < s_M = 1``."""
        raise NotImplementedError

    @property
    def num_mps(self) -> int:
        return len(self.boundaries) - 1

    def evaluate(self, s) -> ReferenceSample:
        """Returns the reference at the global progress values ``s`` (shape (K,))."""
        raise NotImplementedError

    def locate(self, s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Maps global ``s`` to (clipped s, MP index, ``s_loc``) by eq. (12)."""
        return locate(self.boundaries, s)

    def __deepcopy__(self, memo):
        # Drake copies abstract port values and state (deepcopy for Python objects) on every
        # evaluation. A reference is immutable by contract (a moved goal publishes a new
        # object), so sharing it is a valid copy and keeps its identity for caches.
        return self


def locate(boundaries: np.ndarray, s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Maps global progress to the MP that contains it and its local progress, eq. (12).

    An MP ``i`` owns ``[s_i, s_{i+1})``; the last MP also owns ``s = 1``. Values outside [0, 1]
    are clipped.

    Args:
        boundaries: (M + 1,) increasing boundaries from 0 to 1.
        s: (K,) global progress values.

    Returns:
        (s_clipped (K,), mp_index (K,) int, s_loc (K,)).
    """
    b = np.asarray(boundaries, dtype=float)
    s = np.clip(np.asarray(s, dtype=float).reshape(-1), b[0], b[-1])
    idx = np.searchsorted(b, s, side="right") - 1
    idx = np.clip(idx, 0, len(b) - 2)
    s_loc = (s - b[idx]) / (b[idx + 1] - b[idx])
    return s, idx, np.clip(s_loc, 0.0, 1.0)


@dataclass(frozen=True)
class GoalOffset:
    """The value of the DmpReference ``goal`` input: the workpiece moved.

    Attributes:
        translation: (3,) shift of the workpiece in world (m). Every pose goal from the MP
            named in ``from_mp`` on is shifted by it (spatial scaling, paper §III-B).
        from_mp: index of the first MP whose goal moves (earlier MPs keep theirs; the MP
            before it ends where the moved one starts).
    """

    translation: tuple[float, float, float] = (0.0, 0.0, 0.0)
    from_mp: int = 0


# --------------------------------------------------------------------------------------------
# mp_window
# --------------------------------------------------------------------------------------------

INF = float("inf")


#: The choices of ``MpSpec.model_wrench`` (and of a task's ``strategy.model_wrench``).
MODEL_WRENCHES = ("all", "force_axes")


@dataclass(frozen=True)
class MpSpec:
    """One MP as the MPC needs it: strategy Q and constraints B as numbers (paper eq. (3)).

    Weights are the diagonal entries of the matrices of the stage cost (11) (docs/architecture.md
    §4.3); a zero weight switches a term off. Bounds use +-inf where absent.

    Attributes:
        name: the MP's name (for logs and plots).
        s_start, s_end: the MP's span of global progress.
        Q_q (7), Q_p (6: position xyz, rotation xyz), Q_F (6), R (7): cost weights.
        Q_s: weight of the Huber term pulling ``s`` to ``s_f`` (the end of the task).
        Q_sdot: weight of ``(sdot - sdot_ref)^2``.
        R_s: weight of ``sddot^2``.
        sdot_ref: nominal path speed (1/s).
        K_e (6): environment stiffness per world axis (N/m, Nm/rad) for the force dynamics.
        force_axes (6, bool): force-controlled axes, world-aligned (selection S of §4.3).
        q_min, q_max (7): joint box on q and q_d.
        tcp_lower, tcp_upper (3): box on the TCP position (world).
        elbow_lower, elbow_upper (3): box on the elbow (origin of panda_link4, world).
        F_max (6): bound on |F| per axis.
        tcp_speed_max: bound on the TCP speed (m/s), in the MPC's plan (rows of the QP on the
            predicted speed) and kept at 1 kHz by the speed guard (docs/architecture.md §4.3).
        guard_speed_max: bound on the measured TCP speed (m/s) that only the speed guard keeps:
            no rows in the MPC's QP. The guard keeps the smaller of the two.
        guard_axis_speed_max (3): bounds of the speed guard alone per world axis (m/s), on top
            of the two above (the smallest acts on each axis).
        sdot_min, sdot_max: path speed bounds.
        qdot_d_max (7): input bound |qdot_d|.
        sddot_max: input bound |sddot|.
        model_wrench: ``all``: the MPC's model starts from the whole measured contact
            wrench; ``force_axes``: from its components on ``force_axes`` only, zero on the
            motion axes (the task's ``strategy.model_wrench``).
    """

    name: str
    s_start: float
    s_end: float
    Q_q: np.ndarray = field(default_factory=lambda: np.zeros(NQ))
    Q_p: np.ndarray = field(default_factory=lambda: np.zeros(6))
    Q_F: np.ndarray = field(default_factory=lambda: np.zeros(6))
    R: np.ndarray = field(default_factory=lambda: np.full(NQ, 1e-2))
    Q_s: float = 1.0
    Q_sdot: float = 1.0
    R_s: float = 1e-3
    sdot_ref: float = 0.2
    K_e: np.ndarray = field(default_factory=lambda: np.full(6, 1e4))
    force_axes: np.ndarray = field(default_factory=lambda: np.zeros(6, dtype=bool))
    q_min: np.ndarray = field(default_factory=lambda: panda_params.Q_MIN.copy())
    q_max: np.ndarray = field(default_factory=lambda: panda_params.Q_MAX.copy())
    tcp_lower: np.ndarray = field(default_factory=lambda: np.full(3, -INF))
    tcp_upper: np.ndarray = field(default_factory=lambda: np.full(3, INF))
    elbow_lower: np.ndarray = field(default_factory=lambda: np.full(3, -INF))
    elbow_upper: np.ndarray = field(default_factory=lambda: np.full(3, INF))
    F_max: np.ndarray = field(default_factory=lambda: np.full(6, INF))
    tcp_speed_max: float = INF
    guard_speed_max: float = INF
    guard_axis_speed_max: np.ndarray = field(default_factory=lambda: np.full(3, INF))
    sdot_min: float = 0.0
    sdot_max: float = 1.0
    qdot_d_max: np.ndarray = field(default_factory=lambda: np.full(NQ, 0.5))
    sddot_max: float = 5.0
    model_wrench: str = "all"

    _VECTORS = {"Q_q": NQ, "Q_p": 6, "Q_F": 6, "R": NQ, "K_e": 6, "q_min": NQ, "q_max": NQ,
                "tcp_lower": 3, "tcp_upper": 3, "elbow_lower": 3, "elbow_upper": 3,
                "F_max": 6, "qdot_d_max": NQ, "guard_axis_speed_max": 3}

    def __post_init__(self):
        for name, n in self._VECTORS.items():
            value = getattr(self, name)
            a = np.array(value, dtype=float).reshape(-1)
            if a.shape != (n,) or np.any(np.isnan(a)):
                raise ValueError(f"MP '{self.name}': {name} must be {n} numbers, got {value!r}")
            a.setflags(write=False)
            object.__setattr__(self, name, a)
        fa = np.array(self.force_axes, dtype=bool).reshape(-1)
        if fa.shape != (6,):
            raise ValueError(f"MP '{self.name}': force_axes must be 6 booleans")
        fa.setflags(write=False)
        object.__setattr__(self, "force_axes", fa)
        for name in ("Q_q", "Q_p", "Q_F", "R"):
            if np.any(getattr(self, name) < 0):
                raise ValueError(f"MP '{self.name}': {name} has a negative weight")
        if not self.s_start < self.s_end:
            raise ValueError(f"MP '{self.name}': span [{self.s_start}, {self.s_end}] is empty")
        if self.model_wrench not in MODEL_WRENCHES:
            raise ValueError(f"MP '{self.name}': model_wrench must be one of {MODEL_WRENCHES}, "
                             f"got {self.model_wrench!r}")

    def replace(self, **changes) -> MpSpec:
        """Returns a copy with some fields changed (e.g. an added elbow bound)."""
        return dataclasses.replace(self, **changes)


class MpWindow:
    """The value of the ``mp_window`` port: the MP sequence as the MPC needs it.

    Per-knot quantities come from :meth:`index` (eq. (10): the MP that owns each predicted
    ``s``) and :meth:`stacked` (the chosen MPs' weights and bounds as (K, ...) arrays).

    Attributes:
        boundaries: (M + 1,) MP boundaries.
        mps: the M :class:`MpSpec`.
        active: the MP the sequencer considers active now.
        epoch: increases at every discrete event the MPC must act on once (an early
            transition, a reaction). Compare with the last epoch seen.
        s_reset: if not None, the progress the MPC must jump to when it first sees this epoch
            (an early transition sets it to the next boundary; docs/architecture.md §4.2).
        reference: if not None, the reference to track instead of the ``path_reference`` input
            (a reaction MP such as a retreat, whose path is built by the sequencer).
        hold: if True the MPC must hold position (zero path speed, q_d held).
    """

    def __init__(self, boundaries, mps, active: int = 0, epoch: int = 0,
                 s_reset: float | None = None, reference: PathReference | None = None,
                 hold: bool = False):
        b = np.asarray(boundaries, dtype=float).reshape(-1)
        mps = tuple(mps)
        if len(b) != len(mps) + 1 or not np.all(np.diff(b) > 0):
            raise ValueError(f"{len(mps)} MPs need {len(mps) + 1} increasing boundaries, "
                             f"got {b.tolist()}")
        self.boundaries = _frozen_array(b)
        self.mps = mps
        self.active = int(active)
        self.epoch = int(epoch)
        self.s_reset = s_reset
        self.reference = reference
        self.hold = bool(hold)
        self._stack = {
            name: _frozen_array(np.stack([np.asarray(getattr(mp, name)) for mp in mps]), dtype=None)
            for name in [f.name for f in dataclasses.fields(MpSpec)]
            if name not in ("name", "model_wrench")
        }

    def __deepcopy__(self, memo):
        # Immutable (see PathReference.__deepcopy__): sharing is a valid copy.
        return self

    @property
    def num_mps(self) -> int:
        return len(self.mps)

    def index(self, s) -> np.ndarray:
        """MP index for an array of predicted progress values (``psi`` of eq. (10))."""
        return locate(self.boundaries, s)[1]

    def stacked(self, name: str, idx: np.ndarray) -> np.ndarray:
        """``MpSpec.<name>`` of MP ``idx[k]`` for each knot k, shape (K, ...)."""
        return self._stack[name][idx]

    def with_changes(self, **changes) -> MpWindow:
        """A new window with some attributes changed (the object itself stays immutable)."""
        kw = dict(boundaries=self.boundaries, mps=self.mps, active=self.active,
                  epoch=self.epoch, s_reset=self.s_reset, reference=self.reference,
                  hold=self.hold)
        kw.update(changes)
        return MpWindow(**kw)


# --------------------------------------------------------------------------------------------
# solver_stats, task_status
# --------------------------------------------------------------------------------------------


class SolverStatus(str, enum.Enum):
    """What the MPC did in a cycle (:attr:`SolverStats.status`)."""

    SOLVED = "solved"  # converged, or the RTI step was accepted
    MAX_ITER = "max_iter"  # iteration cap hit, solution used
    FALLBACK = "fallback"  # failure or overrun: the shifted previous plan was applied
    HOLD = "hold"  # repeated failures: holding position
    FAULT = "fault"  # a non-finite or stale measurement: holding position, no solve
    NOT_RUN = "not_run"  # before the first solve


@dataclass(frozen=True)
class SolverStats:
    """The value of the ``solver_stats`` port (one MPC cycle).

    Attributes:
        solve_time_ms: wall time of the cycle's solve (0 when none ran).
        iterations: QP iterations of the solve.
        status: what the MPC did (:class:`SolverStatus`).
        cost: the QP objective of the plan (NaN without one).
        consecutive_failures, total_failures: failed solves in a row and in all.
        backend: the solver backend's name.
        overrun: the solve took longer than ``budget_ms``.
        overruns: solves over the budget so far.
        budget_ms: the time a solve may take (the controller period by default).
        fault: why the controller holds on its measurements (status ``fault``), e.g.
            ``"wrench estimate not finite"``; "" when there is no fault.
        fault_cycles: cycles held on a measurement fault so far.
        error: the exception the solver raised in the cycle (``"OSQPException: ..."``; a
            failed solve), "" when none.
    """

    solve_time_ms: float = 0.0
    iterations: int = 0
    status: SolverStatus = SolverStatus.NOT_RUN
    cost: float = float("nan")
    consecutive_failures: int = 0
    total_failures: int = 0
    backend: str = ""
    overrun: bool = False
    overruns: int = 0
    budget_ms: float = 0.0
    fault: str = ""
    fault_cycles: int = 0
    error: str = ""


class TaskState(str, enum.Enum):
    """Whether the task runs, succeeded or failed (:attr:`TaskStatus.state`)."""

    RUNNING = "running"
    SUCCEEDED = "succeeded"
    FAILED = "failed"


@dataclass(frozen=True)
class TaskStatus:
    """The value of the ``task_status`` port.

    Attributes:
        state: running, succeeded or failed.
        active_mp: the active MP (during a reaction: the MP it serves).
        active_mp_name: its name (``<mp>/<reaction>`` during a reaction).
        reason: why the last transition happened.
        time: when it happened (s).
        reaction: the kind of the reaction motion in progress ("" when none).
        fault: what is wrong with the inputs now ("" when nothing), e.g. a non-finite wrench
            estimate: no transition happens while it lasts, and the task fails if it lasts
            longer than the sequencer's fault timeout.
    """

    state: TaskState = TaskState.RUNNING
    active_mp: int = 0
    active_mp_name: str = ""
    reason: str = ""
    time: float = 0.0
    reaction: str = ""
    fault: str = ""
