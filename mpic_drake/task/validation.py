"""The checks of a task's values (docs/architecture.md §4.2): names, spans tiling [0, 1]
(eq. (12)), and each MP's objective, strategy, constraints and conditions (eq. (3)).

Every error is a :class:`TaskFileError` naming the source, the field path, the MP and the value
(as a plain number). The types were checked before (:mod:`mpic_drake.task.load`), or by the
dataclasses' users in code.

Beyond the signs and shapes, two groups of values are bounded:

* **the Panda's own limits** ([Franka-Lim] in :mod:`mpic_drake.robot.panda_params`): a joint box
  ``q_min``/``q_max`` within ``Q_MIN``/``Q_MAX`` and an input bound ``qdot_d_max`` within
  ``V_MAX``; a task may only narrow them.
* **weights that make the QP of eq. (11) meaningless**: every cost weight must be finite, >= 0
  and give a Hessian entry of at most :data:`HESSIAN_WEIGHT_MAX` = 1e8 (the weight times the
  square of its normalisation, ``N_q = 1/pi`` for ``Q_q`` and ``N_F = 1/1370`` for ``Q_F``,
  docs/architecture.md §4.3), i.e. ``Q_p``, ``R``, ``Q_s``, ``Q_sdot``, ``R_s`` <= 1e8,
  ``Q_q`` <= 9.87e8 and ``Q_F`` <= 1.88e14. Why 1e8: the presets' largest Hessian entry is
  1e5 (``Q_p``); the QP's fixed parts do not scale with the weights (the soft bounds' slack
  penalties 1e1 to 1e4, the ``q_d`` regulariser 1e-8, OSQP's absolute tolerance 1e-4), so
  scaling a whole MP's weights changes the plan once they are far above those. Measured on
  the MPC's line problem (:func:`mpic_drake.mpc.problems.single_line`, one SQP solve from
  rest, 0.5 s horizon): the ``cartesian_motion`` weights x1 advance the progress by 0.21,
  x1e2 by 0.15, x1e4 (``Q_p`` = 1e9) by 0.0025 -- OSQP reports "solved" for a plan that
  stands still -- and x1e14 gives "solved inaccurate". 1e8 (x1e3) leaves a decade's margin
  below the meaningless plans. The environment stiffness ``K_e`` (not a weight, but a factor
  of the force dynamics) is bounded by :data:`STIFFNESS_MAX` = 1e9 N/m: stiffer than steel
  on steel, and the series stiffness ``(K_c + K_e)^-1 K_e K_c`` has long saturated at the
  controller's ``K_c`` there, while 1e300 overflows to NaN.
"""

import dataclasses
import math

import numpy as np

from mpic_drake.messages import MODEL_WRENCHES, NQ
from mpic_drake.robot import panda_params
from mpic_drake.task.presets import PRESETS
from mpic_drake.task.schema import (
    BOX_FRAMES,
    ERROR_KINDS,
    FORCE_ENTRIES,
    FORCE_LIMIT_AXES,
    FRAMES,
    GENERATED_PATHS,
    MP,
    POSITION_AXES,
    REACTION_KINDS,
    SPAN_TOLERANCE,
    THRESHOLD_FRAMES,
    THRESHOLD_SIGNALS,
    WRENCH_AXES,
    CartesianBox,
    Conditions,
    Constraints,
    ControlStrategy,
    ErrorCondition,
    Objective,
    Reaction,
    Task,
    Threshold,
)
from mpic_drake.task.to_spec import AxisMap, mp_to_spec, resolve_strategy

# Largest Hessian entry of one cost weight of eq. (11) (module doc: why 1e8).
HESSIAN_WEIGHT_MAX = 1e8
# Normalisations of the joint and wrench errors in (11) (mpic_drake.mpc.cost.N_Q, N_F; the
# task layer must not import the MPC's).
_NORMALISATION = {"Q_q": 1.0 / math.pi, "Q_F": 1.0 / 1370.0}
# Largest environment stiffness K_e (N/m, Nm/rad), module doc.
STIFFNESS_MAX = 1e9


def weight_max(name: str) -> float:
    """The largest value the cost weight ``name`` (``Q_q``, ``Q_p``, ``Q_F``, ``R``, ``Q_s``,
    ``Q_sdot``, ``R_s``) may take: :data:`HESSIAN_WEIGHT_MAX` over its normalisation squared."""
    return HESSIAN_WEIGHT_MAX / _NORMALISATION.get(name, 1.0) ** 2


def plain(value):
    """``value`` with numpy scalars and arrays as Python numbers and lists (for messages:
    ``4.0``, not ``np.float64(4.0)``)."""
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, list | tuple):
        return type(value)(plain(v) for v in value)
    return value


class TaskFileError(ValueError):
    """A bad task file or Task: names the source, the field path and the value.

    The message reads ``FILE: PATH (MP 'NAME'): PROBLEM (got VALUE)``, the MP part where the
    field belongs to one.

    Attributes:
        source: the file name (or ``<task>``).
        path: the field path, e.g. ``skills[1].mps[0].strategy.Q_p[2]`` (empty for the file).
        value: the offending value (numpy values as plain Python numbers and lists).
        problem: what is wrong.
        mp: the name of the MP the field belongs to, or None.
    """

    def __init__(self, source: str, path: str, problem: str, value=None, show_value=True,
                 mp: str | None = None):
        value = plain(value)
        self.source, self.path, self.problem, self.value, self.mp = (source, path, problem,
                                                                     value, mp)
        where = f"{source}: {path}" if path else source
        if mp:
            where += f" (MP '{mp}')"
        shown = f" (got {value!r})" if show_value else ""
        super().__init__(f"{where}: {problem}{shown}")


class _Checker:
    """Value checks with field paths; raises :class:`TaskFileError` at the first error."""

    def __init__(self, source: str):
        self.source = source
        self.mp = None  # the name of the MP being checked, for the messages

    def fail(self, path, problem, value=None, show_value=True):
        """Raises the error at ``path``."""
        raise TaskFileError(self.source, path, problem, value, show_value, mp=self.mp)

    def at_most(self, path, values, high, what: str):
        """Every entry of ``values`` (a number or a list; None passes) is <= ``high``."""
        if values is None:
            return
        if not isinstance(values, list | tuple | np.ndarray):
            if values > high:
                self.fail(path, f"must be <= {high:.3g} ({what})", values)
            return
        for i, v in enumerate(values):
            if v > high:
                self.fail(f"{path}[{i}]", f"must be <= {high:.3g} ({what})", v)

    def choice(self, path, value, allowed):
        """``value`` is one of the words ``allowed``."""
        if value not in allowed:
            self.fail(path, f"must be one of {', '.join(allowed)}", value)

    def number(self, path, value, *, low=None, strict=False, finite=True):
        """``value`` (None passes) is a number, finite unless not ``finite``, and >= ``low``
        (> if ``strict``)."""
        if value is None:
            return
        if math.isnan(value) or (finite and math.isinf(value)):
            self.fail(path, "must be a finite number", value)
        if low is not None and (value < low or (strict and value == low)):
            self.fail(path, f"must be {'>' if strict else '>='} {low}", value)

    def vector(self, path, values, n, *, low=None, strict=False, finite=True):
        """``values`` (None passes) has ``n`` entries, each a :meth:`number`."""
        if values is None:
            return
        if len(values) != n:
            self.fail(path, f"must have {n} entries, has {len(values)}", values)
        for i, v in enumerate(values):
            if low is not None and v < low and not math.isnan(v):
                self.fail(f"{path}[{i}]", f"must be >= {low}"
                          + (" (weights cannot be negative)" if low == 0 else ""), v)
            self.number(f"{path}[{i}]", v, low=low, strict=strict, finite=finite)

    def axes(self, path, names, allowed):
        """``names`` are distinct words from ``allowed``."""
        for i, name in enumerate(names):
            self.choice(f"{path}[{i}]", name, allowed)
        if len(set(names)) != len(names):
            self.fail(path, "names an axis twice", names)


def validate_task(task: Task, source: str = "<task>") -> Task:
    """Checks a task's values: names, spans tiling [0, 1] (eq. (12)), then each MP's parts.

    Args:
        task: the task (loaded, or built in code as :mod:`mpic_drake.task.skills` does).
        source: the file name the errors name.

    Returns:
        The same task, for chaining.

    Raises:
        TaskFileError: at the first bad value.
    """
    ck = _Checker(source)
    if not task.name:
        ck.fail("name", "a task needs a name", task.name)
    try:
        axes = AxisMap.from_names(task.tool_axes)
    except ValueError as e:
        ck.fail("tool_axes", f"must map tool x, y, z to distinct world axes: {e}", task.tool_axes)
    if not task.skills:
        ck.fail("skills", "a task needs at least one skill", task.skills)
    names = {}
    previous_end, previous_path = 0.0, None
    for k, skill in enumerate(task.skills):
        sp = f"skills[{k}]"
        if not skill.name:
            ck.fail(f"{sp}.name", "a skill needs a name", skill.name)
        if not skill.mps:
            ck.fail(f"{sp}.mps", "a skill needs at least one MP", skill.mps)
        for j, mp in enumerate(skill.mps):
            mpath = f"{sp}.mps[{j}]"
            ck.mp = mp.name or None
            if not mp.name:
                ck.fail(f"{mpath}.name", "an MP needs a name", mp.name)
            if mp.name in names:
                ck.fail(f"{mpath}.name", f"the name is already used by {names[mp.name]}",
                        mp.name)
            names[mp.name] = mpath
            _validate_span(ck, mp.span, mpath, previous_end, previous_path)
            previous_end, previous_path = mp.span[1], mpath
            _validate_mp(ck, mp, mpath, axes)
    if abs(previous_end - 1.0) > SPAN_TOLERANCE:
        ck.fail(f"{previous_path}.span[1]", "the last MP must end at s = 1", previous_end)
    return task


def _validate_span(ck: _Checker, span: list[float], path: str, previous_end: float,
                   previous_path: str | None) -> None:
    """The MP's span is non-empty and starts where the previous MP's ends (eq. (12))."""
    if len(span) != 2:
        ck.fail(f"{path}.span", "must be [start, end]", span)
    start, end = span
    ck.number(f"{path}.span[0]", start)
    ck.number(f"{path}.span[1]", end)
    if not start < end:
        ck.fail(f"{path}.span", "is empty: start must be below end", span)
    if abs(start - previous_end) > SPAN_TOLERANCE:
        if previous_path is None:
            ck.fail(f"{path}.span[0]", "the first MP must start at s = 0", start)
        kind = "overlaps" if start < previous_end else "leaves a gap after"
        ck.fail(f"{path}.span[0]",
                f"{kind} the span of {previous_path} which ends at {previous_end}", start)


def _validate_mp(ck: _Checker, mp: MP, path: str, axes: AxisMap) -> None:
    """The parts ``(P, Q, B, C)`` of one MP (eq. (3)), in that order."""
    _validate_objective(ck, mp.objective, f"{path}.objective")
    _validate_strategy(ck, mp.strategy, mp.objective, f"{path}.strategy", axes)
    _validate_constraints(ck, mp.constraints, f"{path}.constraints")
    _validate_resolved_bounds(ck, mp, path, axes)
    _validate_conditions(ck, mp.conditions, mp.objective, f"{path}.conditions")


def _validate_objective(ck: _Checker, o: Objective, path: str) -> None:
    """P: a segment or a known generated path, and at least one objective tracked."""
    if o.segment is not None and o.segment < 0:
        ck.fail(f"{path}.segment", "must be >= 0", o.segment)
    ck.choice(f"{path}.generated", o.generated, GENERATED_PATHS)
    ck.number(f"{path}.lift_m", o.lift_m, low=0.0, strict=True)
    if not (o.joint or o.pose or o.wrench):
        ck.fail(path, "tracks nothing: set joint, pose or wrench", dataclasses.asdict(o))
    if o.segment is None and o.wrench:
        ck.fail(f"{path}.wrench", "a generated path (segment: null) has no wrench objective",
                o.wrench)


def _validate_strategy(ck: _Checker, s: ControlStrategy, o: Objective, path: str,
                       axes: AxisMap) -> None:
    """Q: a known preset and frame, non-negative weights, and weights only on the objectives
    the MP tracks (checked on the resolved, world-aligned numbers)."""
    ck.choice(f"{path}.preset", s.preset, tuple(PRESETS))
    ck.choice(f"{path}.frame", s.frame, FRAMES)
    ck.choice(f"{path}.force_entry", s.force_entry, FORCE_ENTRIES)
    ck.choice(f"{path}.model_wrench", s.model_wrench, MODEL_WRENCHES)
    too_large = "larger weights make the QP ill-conditioned, see mpic_drake.task.validation"
    for name, n in (("Q_q", NQ), ("Q_p", 6), ("Q_F", 6), ("R", NQ)):
        ck.vector(f"{path}.{name}", getattr(s, name), n, low=0.0)
        ck.at_most(f"{path}.{name}", getattr(s, name), weight_max(name), too_large)
    ck.vector(f"{path}.K_e", s.K_e, 6, low=0.0, strict=True)
    ck.at_most(f"{path}.K_e", s.K_e, STIFFNESS_MAX, "stiffer than any contact the model needs")
    for name in ("Q_s", "Q_sdot", "R_s", "sdot_ref"):
        ck.number(f"{path}.{name}", getattr(s, name), low=0.0)
    for name in ("Q_s", "Q_sdot", "R_s"):
        ck.at_most(f"{path}.{name}", getattr(s, name), weight_max(name), too_large)
    if s.force_axes is not None:
        ck.axes(f"{path}.force_axes", s.force_axes, WRENCH_AXES)
    q = resolve_strategy(s, axes)
    if np.any(q["Q_q"] > 0) and not o.joint:
        ck.fail(f"{path}.Q_q", "weights a joint objective the MP does not track "
                "(objective.joint is false)", q["Q_q"].tolist())
    if np.any(q["Q_p"] > 0) and not o.pose:
        ck.fail(f"{path}.Q_p", "weights a pose objective the MP does not track "
                "(objective.pose is false)", q["Q_p"].tolist())
    if (np.any(q["Q_F"] > 0) or np.any(q["force_axes"])) and not o.wrench:
        ck.fail(f"{path}.Q_F", "force control needs a wrench objective "
                "(objective.wrench is false)", q["Q_F"].tolist())


def _validate_constraints(ck: _Checker, c: Constraints, path: str) -> None:
    """B, field by field: lengths, signs, frames, and non-empty joint and Cartesian boxes."""
    for name in ("q_min", "q_max"):
        ck.vector(f"{path}.{name}", getattr(c, name), NQ)
    _validate_panda_limits(ck, c, path)
    q_min = panda_params.Q_MIN if c.q_min is None else np.asarray(c.q_min)
    q_max = panda_params.Q_MAX if c.q_max is None else np.asarray(c.q_max)
    for i in range(NQ):
        if not q_min[i] < q_max[i]:
            ck.fail(f"{path}.q_max[{i}]", f"must be above q_min[{i}] = {q_min[i]}",
                    float(q_max[i]))
    for b, box in enumerate(c.boxes):
        _validate_box(ck, box, f"{path}.boxes[{b}]")
    ck.vector(f"{path}.F_max", c.F_max, 6, low=0.0, strict=True, finite=False)
    ck.choice(f"{path}.force_frame", c.force_frame, FRAMES)
    ck.number(f"{path}.tcp_speed_max", c.tcp_speed_max, low=0.0, strict=True, finite=False)
    ck.number(f"{path}.guard_speed_max", c.guard_speed_max, low=0.0, strict=True, finite=False)
    ck.vector(f"{path}.guard_axis_speed_max", c.guard_axis_speed_max, 3, low=0.0, strict=True,
              finite=False)
    ck.number(f"{path}.sdot_min", c.sdot_min, low=0.0)
    ck.number(f"{path}.sdot_max", c.sdot_max, low=0.0, strict=True)
    ck.vector(f"{path}.qdot_d_max", c.qdot_d_max, NQ, low=0.0, strict=True)
    ck.number(f"{path}.sddot_max", c.sddot_max, low=0.0, strict=True)


def _validate_panda_limits(ck: _Checker, c: Constraints, path: str) -> None:
    """The joint box and the input bound lie within the Panda's own limits ([Franka-Lim])."""
    for i in range(NQ):
        if c.q_min is not None and c.q_min[i] < panda_params.Q_MIN[i]:
            ck.fail(f"{path}.q_min[{i}]", f"is below the Panda's limit of joint {i + 1}, "
                    f"{float(panda_params.Q_MIN[i])} rad", c.q_min[i])
        if c.q_max is not None and c.q_max[i] > panda_params.Q_MAX[i]:
            ck.fail(f"{path}.q_max[{i}]", f"is above the Panda's limit of joint {i + 1}, "
                    f"{float(panda_params.Q_MAX[i])} rad", c.q_max[i])
        if c.qdot_d_max is not None and c.qdot_d_max[i] > panda_params.V_MAX[i]:
            ck.fail(f"{path}.qdot_d_max[{i}]", f"is above the Panda's velocity limit of joint "
                    f"{i + 1}, {float(panda_params.V_MAX[i])} rad/s", c.qdot_d_max[i])


def _validate_box(ck: _Checker, box: CartesianBox, path: str) -> None:
    """One Cartesian box: a known frame, 3 bounds each, lower below upper."""
    ck.choice(f"{path}.frame", box.frame, BOX_FRAMES)
    ck.vector(f"{path}.lower", box.lower, 3, finite=False)
    ck.vector(f"{path}.upper", box.upper, 3, finite=False)
    for i in range(3):
        if not box.lower[i] < box.upper[i]:
            ck.fail(f"{path}.upper[{i}]", f"must be above lower[{i}] = {box.lower[i]}",
                    box.upper[i])


def _validate_resolved_bounds(ck: _Checker, mp: MP, path: str, axes: AxisMap) -> None:
    """Q and B together, on the MP's :class:`MpSpec` (MPC defaults filled in): the path speed
    bounds hold the nominal speed, the boxes on each frame intersect."""
    spec = mp_to_spec(mp, axes)
    bp = f"{path}.constraints"
    if spec.sdot_min > spec.sdot_max:
        ck.fail(f"{bp}.sdot_min", f"must not exceed sdot_max = {spec.sdot_max}", spec.sdot_min)
    if not spec.sdot_min <= spec.sdot_ref <= spec.sdot_max:
        ck.fail(f"{path}.strategy.sdot_ref", f"must lie in [sdot_min, sdot_max] = "
                f"[{spec.sdot_min}, {spec.sdot_max}]", spec.sdot_ref)
    for frame in BOX_FRAMES:
        lo, hi = getattr(spec, f"{frame}_lower"), getattr(spec, f"{frame}_upper")
        if np.any(lo >= hi):
            ck.fail(f"{bp}.boxes", f"the boxes on '{frame}' do not intersect",
                    [lo.tolist(), hi.tolist()])


def _validate_conditions(ck: _Checker, cond: Conditions, o: Objective, path: str) -> None:
    """C: the thresholds, the duration, the error conditions and their reactions."""
    for t, th in enumerate(cond.thresholds):
        _validate_threshold(ck, th, o, f"{path}.thresholds[{t}]")
    ck.number(f"{path}.duration_s", cond.duration_s, low=0.0, strict=True)
    for e, err in enumerate(cond.errors):
        _validate_error(ck, err, cond, f"{path}.errors[{e}]")
        if err.when is not None:
            _validate_threshold(ck, err.when, o, f"{path}.errors[{e}].when")
    for a, axis in enumerate(cond.relocate):
        ck.choice(f"{path}.relocate[{a}]", axis, POSITION_AXES)
    ck.number(f"{path}.relocate_max", cond.relocate_max, low=0.0, strict=True)
    if cond.relocate and not cond.thresholds:
        ck.fail(f"{path}.relocate", "needs a threshold in conditions.thresholds (it acts when "
                "a threshold ends the MP)", cond.relocate)
    if cond.relocate and not o.pose:
        ck.fail(f"{path}.relocate", "needs the MP's pose objective, whose end is the goal "
                "(objective.pose is false)", cond.relocate)


def _validate_threshold(ck: _Checker, th: Threshold, o: Objective, path: str) -> None:
    """One threshold: signal, axis and frame known and consistent, a non-empty band."""
    ck.choice(f"{path}.signal", th.signal, THRESHOLD_SIGNALS)
    ck.choice(f"{path}.axis", th.axis, WRENCH_AXES if th.signal == "wrench" else POSITION_AXES)
    ck.choice(f"{path}.frame", th.frame, THRESHOLD_FRAMES)
    if th.frame == "goal" and th.signal != "position":
        ck.fail(f"{path}.frame", "'goal' is for position thresholds only (a wrench threshold "
                "is stated in world or tool)", th.frame)
    if th.frame == "goal" and not o.pose:
        ck.fail(f"{path}.frame", "'goal' needs the MP's pose objective, whose end is the goal "
                "(objective.pose is false)", th.frame)
    if th.greater is None and th.smaller is None:
        ck.fail(path, "needs 'greater' or 'smaller'", dataclasses.asdict(th))
    ck.number(f"{path}.dwell_s", th.dwell_s, low=0.0)
    ck.number(f"{path}.greater", th.greater)
    ck.number(f"{path}.smaller", th.smaller)
    if th.greater is not None and th.smaller is not None and th.greater >= th.smaller:
        ck.fail(f"{path}.smaller", f"the band is empty: must be above greater = {th.greater}",
                th.smaller)


def _validate_error(ck: _Checker, err: ErrorCondition, cond: Conditions, path: str) -> None:
    """One error condition: a known kind, axis and frame, a positive limit, its reaction."""
    ck.choice(f"{path}.kind", err.kind, ERROR_KINDS)
    if err.kind != "missed":
        ck.number(f"{path}.limit", err.limit, low=0.0, strict=True)
    if err.kind == "missed" and not cond.thresholds:
        ck.fail(f"{path}.kind", "'missed' needs at least one threshold in "
                "conditions.thresholds", err.kind)
    ck.choice(f"{path}.axis", err.axis, FORCE_LIMIT_AXES)
    if err.kind == "no_contact":
        ck.choice(f"{path}.axis", err.axis, WRENCH_AXES[:3])
        ck.number(f"{path}.contact_force", err.contact_force, low=0.0, strict=True)
    ck.choice(f"{path}.frame", err.frame, FRAMES)
    ck.number(f"{path}.min_progress", err.min_progress, low=0.0, strict=True)
    ck.number(f"{path}.dwell_s", err.dwell_s, low=0.0)
    if err.reaction.kind == "probe" and err.kind != "missed":
        ck.fail(f"{path}.reaction.kind", "'probe' reacts to a 'missed' condition only (it goes "
                "on to the next MP once a threshold is met)", err.reaction.kind)
    _validate_reaction(ck, err.reaction, f"{path}.reaction")


def _validate_reaction(ck: _Checker, r: Reaction, path: str) -> None:
    """One reaction: a known kind, positive sizes, a spiral that grows within its radius."""
    ck.choice(f"{path}.kind", r.kind, REACTION_KINDS)
    for name in ("distance", "speed", "duration_s", "timeout_s", "spiral_radius",
                 "spiral_pitch", "spiral_force", "spiral_depth", "spiral_lateral_weight"):
        ck.number(f"{path}.{name}", getattr(r, name), low=0.0, strict=True)
    for name in ("spiral_press_s", "spiral_found_dwell_s", "spiral_force_ramp_s"):
        ck.number(f"{path}.{name}", getattr(r, name), low=0.0)
    for name in ("spiral_speed_max", "spiral_lateral_force_max"):
        if getattr(r, name) is not None:
            ck.number(f"{path}.{name}", getattr(r, name), low=0.0, strict=True)
    if r.spiral_force_ramp_s >= r.duration_s:
        ck.fail(f"{path}.spiral_force_ramp_s", f"must be under the duration_s = "
                f"{r.duration_s}", r.spiral_force_ramp_s)
    if r.spiral_press_s >= 0.5 * r.duration_s:
        ck.fail(f"{path}.spiral_press_s", f"must be under half the duration_s = "
                f"{r.duration_s}", r.spiral_press_s)
    if r.max_retries < 0:
        ck.fail(f"{path}.max_retries", "must be >= 0", r.max_retries)
    if r.relocate and r.kind != "spiral":
        ck.fail(f"{path}.relocate", "is for a 'spiral' reaction only", r.kind)
    if r.kind == "spiral" and r.spiral_pitch > r.spiral_radius:
        ck.fail(f"{path}.spiral_pitch", f"must not exceed spiral_radius = {r.spiral_radius}",
                r.spiral_pitch)
