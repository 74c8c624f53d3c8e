"""DmpReference: the task's DMPs as the ``path_reference`` object (docs/architecture.md §2, §4.4).

The system holds the DMPs of every MP of a task (:class:`~mpic_drake.dmp.task_dmps.TaskDmps`) and
publishes on the abstract output port ``path_reference`` an immutable :class:`DmpPathReference`:
for an array of global progress values ``s`` it finds the MP and ``s_loc`` by eq. (12) and
interpolates that MP's rollout tables (value and slope, slopes divided by the MP's span to be
d/ds).

The optional abstract input ``goal`` takes a :class:`mpic_drake.messages.GoalOffset` (or None,
or nothing connected: the demonstrated goals). A goal offset ``delta`` from MP ``k`` on means the
workpiece moved (spatial scaling, paper §III-B):

* MPs ``>= k`` are translated: their position DMPs get start and goal shifted by ``delta``;
* MP ``k - 1`` keeps its start and gets the shifted goal (the ``y_g - y_0`` scaling of eq. (5)),
  so the path stays continuous into the moved MPs;
* orientations and wrenches are unchanged (a translation of the workpiece);
* a joint objective cannot follow a Cartesian shift without inverse kinematics, so every MP whose
  pose moves drops its joint objective (``has_q`` False there); an MP without a pose objective
  keeps its joint objective unchanged.

A new reference object is published only when the goal value changes; the output is cached by
Drake on the ``goal`` input alone, and the objects are memoised on the goal value, so the same
goal always yields the same (identical) object.
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import LeafSystem

from mpic_drake.dmp.tabulated import MpTable, TabulatedPathReference
from mpic_drake.dmp.task_dmps import MpDmps, TaskDmps
from mpic_drake.messages import (
    NQ,
    PORT_GOAL,
    PORT_PATH_REFERENCE,
    GoalOffset,
    PathReference,
    ReferenceSample,
)

# Column layout of the stacked table of DmpPathReference: values, then slopes.
_COLUMNS = (("q", NQ), ("p", 3), ("quat", 4), ("wrench", 6),
            ("dq", NQ), ("dp", 3), ("omega", 3), ("dwrench", 6))
_SLICES = {}
_start = 0
for _name, _n in _COLUMNS:
    _SLICES[_name] = slice(_start, _start + _n)
    _start += _n
_NUM_COLUMNS = _start
_SLOPES = slice(_SLICES["dq"].start, _NUM_COLUMNS)


class DmpPathReference(TabulatedPathReference):
    """A :class:`TabulatedPathReference` whose evaluation is one interpolation pass.

    All MPs' tables are stacked into one (M * G, 39) array (columns q, p, quat, wrench, then
    their slopes), so :meth:`evaluate` does a single gather and blend for all objectives
    instead of one per objective. Semantics are those of the base class.
    """

    def __init__(self, boundaries, tables):
        super().__init__(boundaries, tables)
        stacked = np.concatenate([self._q, self._p, self._quat, self._w,
                                  self._dq, self._dp, self._omega, self._dw], axis=2)
        self._rows = stacked.reshape(-1, _NUM_COLUMNS)
        self._rows.setflags(write=False)
        self._inv_span = 1.0 / self._span
        self._has = np.stack([self._has_q, self._has_pose, self._has_wrench], axis=1)

    def evaluate(self, s) -> ReferenceSample:
        s, idx, s_loc = self.locate(s)
        x = s_loc * (self._grid - 1)
        j = np.minimum(x.astype(int), self._grid - 2)
        row = idx * self._grid + j
        a = (x - j)[:, None]
        out = (1.0 - a) * self._rows[row] + a * self._rows[row + 1]
        out[:, _SLOPES] *= self._inv_span[idx][:, None]  # d/ds_loc -> d/ds, eq. (12)
        quat = out[:, _SLICES["quat"]]
        quat /= np.linalg.norm(quat, axis=1, keepdims=True)
        has = self._has[idx]
        return ReferenceSample(
            s=s, mp_index=idx, s_loc=s_loc,
            q=out[:, _SLICES["q"]], dq_ds=out[:, _SLICES["dq"]],
            p=out[:, _SLICES["p"]], dp_ds=out[:, _SLICES["dp"]],
            quat=quat, omega_s=out[:, _SLICES["omega"]],
            wrench=out[:, _SLICES["wrench"]], dwrench_ds=out[:, _SLICES["dwrench"]],
            has_q=has[:, 0], has_pose=has[:, 1], has_wrench=has[:, 2],
        )


def mp_table(mp: MpDmps, include_joint: bool = True) -> MpTable:
    """An MP's rollout tables (uniform ``s_loc`` grid) as an :class:`MpTable`.

    Args:
        mp: the MP's DMPs.
        include_joint: False drops the joint objective (a moved pose, see module doc).

    Returns:
        The table; objectives the MP does not define are None.
    """
    kw = {}
    if include_joint and mp.joint is not None:
        _, kw["q"], kw["dq"] = mp.joint.table()
    if mp.pose is not None:
        _, kw["p"], kw["dp"] = mp.pose.position.table()
        _, kw["quat"], kw["omega"] = mp.pose.orientation.table()
    if mp.wrench is not None:
        _, kw["wrench"], kw["dwrench"] = mp.wrench.table()
    if not kw:
        raise ValueError(f"MP '{mp.name}' has no objective left to tabulate")
    return MpTable(**kw)


def _goal_key(goal) -> tuple | None:
    """Normalises the ``goal`` input value to a hashable key (None: demonstrated goals)."""
    if goal is None:
        return None
    if not isinstance(goal, GoalOffset):
        raise ValueError(f"the '{PORT_GOAL}' input must be a GoalOffset or None, "
                         f"got {type(goal).__name__}")
    t = np.asarray(goal.translation, dtype=float).reshape(-1)
    if t.shape != (3,) or not np.all(np.isfinite(t)):
        raise ValueError(f"GoalOffset.translation must be 3 finite numbers, "
                         f"got {goal.translation!r}")
    if not np.any(t):
        return None
    return tuple(float(v) for v in t), int(goal.from_mp)


class DmpReference(LeafSystem):
    """Publishes the task's DMP references on ``path_reference`` (docs/architecture.md §4.4).

    Input ports:
        goal (abstract, optional): :class:`GoalOffset` or None.

    Output ports:
        path_reference (abstract): a :class:`DmpPathReference` (a ``PathReference``).
    """

    _MEMO_SIZE = 16

    def __init__(self, task: TaskDmps):
        """Args:
            task: the DMPs of every MP and the MP boundaries.
        """
        super().__init__()
        if not isinstance(task, TaskDmps):
            raise ValueError(f"DmpReference needs a TaskDmps, got {type(task).__name__}")
        self._task = task
        self._memo: OrderedDict[tuple | None, DmpPathReference] = OrderedDict()
        self._nominal = self.reference_for(None)
        self._goal_port = self.DeclareAbstractInputPort(
            PORT_GOAL, AbstractValue.Make(GoalOffset()))
        self._reference_port = self.DeclareAbstractOutputPort(
            PORT_PATH_REFERENCE, lambda: AbstractValue.Make(PathReference()),
            self._calc_reference,
            prerequisites_of_calc={self._goal_port.ticket()})

    @property
    def task(self) -> TaskDmps:
        return self._task

    def get_goal_input_port(self):
        return self._goal_port

    def get_path_reference_output_port(self):
        return self._reference_port

    def _calc_reference(self, context, output) -> None:
        goal = self._goal_port.Eval(context) if self._goal_port.HasValue(context) else None
        output.set_value(self.reference_for(goal))

    def reference_for(self, goal: GoalOffset | None) -> DmpPathReference:
        """The reference for a goal value (memoised: equal goals give the identical object).

        Args:
            goal: a :class:`GoalOffset`, or None for the demonstrated goals.

        Returns:
            The :class:`DmpPathReference`.

        Raises:
            ValueError: a malformed goal or ``from_mp`` outside ``[0, M - 1]``.
        """
        key = _goal_key(goal)
        ref = self._memo.get(key)
        if ref is None:
            ref = self._build(key)
            self._memo[key] = ref
            if len(self._memo) > self._MEMO_SIZE:  # forget the oldest moved goal
                del self._memo[next(k for k in self._memo if k is not None)]
        else:
            self._memo.move_to_end(key)
        return ref

    def _build(self, key) -> DmpPathReference:
        mps = self._task.mps
        if key is None:
            return DmpPathReference(self._task.boundaries, [mp_table(mp) for mp in mps])
        delta, k = key
        if not 0 <= k < len(mps):
            raise ValueError(f"GoalOffset.from_mp = {k} is not an MP index of this task "
                             f"(0 .. {len(mps) - 1})")
        d = np.array(delta)
        tables = []
        for i, mp in enumerate(mps):
            if mp.pose is None or i < k - 1:
                tables.append(mp_table(mp))
                continue
            if i == k - 1:  # keeps its start, ends where the moved MP starts
                pose = mp.pose.with_goal(mp.pose.position.goal + d)
            else:
                pose = mp.pose.translated(d)
            moved = MpDmps(joint=mp.joint, pose=pose, wrench=mp.wrench, name=mp.name)
            tables.append(mp_table(moved, include_joint=False))
        return DmpPathReference(self._task.boundaries, tables)
