"""A task in words: the summary ``mpic-drake validate`` prints and the descriptions of
thresholds that the sequencer's status reasons use."""

import numpy as np

from mpic_drake.task.schema import MP, WRENCH_AXES, ErrorCondition, Task, Threshold
from mpic_drake.task.to_spec import AxisMap, mp_to_spec, tool_map


def _fmt(v) -> str:
    """A vector as ``[1, 2e+06, inf]`` (``%g`` entries)."""
    a = np.asarray(v, dtype=float)
    return "[" + ", ".join(f"{x:g}" for x in a.reshape(-1)) + "]"


def summarize(task: Task) -> str:
    """A human-readable summary: skills, MPs, spans, strategies, constraints, conditions."""
    axes = tool_map(task)
    mps = task.mps()
    lines = [f"task '{task.name}': {len(task.skills)} skills, {len(mps)} MPs, "
             f"tool axes {task.tool_axes}"]
    if task.description:
        lines.append(f"  {task.description}")
    index = 0
    for skill in task.skills:
        lines.append(f"  skill '{skill.name}'")
        for mp in skill.mps:
            lines += _describe_mp(index, mp, axes)
            index += 1
    return "\n".join(lines)


def _describe_mp(index: int, mp: MP, axes: AxisMap) -> list[str]:
    """The summary's lines of one MP: span and objective, strategy, constraints, conditions."""
    spec = mp_to_spec(mp, axes)
    o = mp.objective
    tracks = [n for n in ("joint", "pose", "wrench") if getattr(o, n)]
    src = (f"segment {o.segment}" if o.segment is not None
           else f"generated path '{o.generated}'")
    lines = [f"    MP {index} '{mp.name}'  s in [{mp.span[0]:g}, {mp.span[1]:g}]  "
             f"tracks {'+'.join(tracks)} from {src}"]
    force = [WRENCH_AXES[i] for i in np.flatnonzero(spec.force_axes)]
    lines.append(f"      strategy {mp.strategy.preset}: Q_q {_fmt(spec.Q_q)} Q_p "
                 f"{_fmt(spec.Q_p)} Q_F {_fmt(spec.Q_F)} sdot_ref {spec.sdot_ref:g}"
                 f"  force axes (world) {force or 'none'}")
    b = []
    c = mp.constraints
    if c.F_max is not None:
        b.append(f"|F| <= {_fmt(spec.F_max)}")
    for box in c.boxes:
        b.append(f"{box.frame} in {_fmt(box.lower)}..{_fmt(box.upper)}")
    if c.tcp_speed_max is not None:
        b.append(f"tcp speed <= {spec.tcp_speed_max:g}")
    if c.guard_speed_max is not None:
        b.append(f"tcp speed guarded <= {spec.guard_speed_max:g}")
    if c.guard_axis_speed_max is not None:
        b.append(f"tcp speed guarded <= {_fmt(spec.guard_axis_speed_max)} along world x, y, z")
    b.append(f"sdot in [{spec.sdot_min:g}, {spec.sdot_max:g}]")
    lines.append(f"      constraints: {'; '.join(b)}")
    cond = mp.conditions
    ends = ["progress reaches " + f"{mp.span[1]:g}"]
    for th in cond.thresholds:
        ends.append(describe_threshold(th))
    if cond.duration_s is not None:
        ends.append(f"{cond.duration_s:g} s elapsed")
    lines.append(f"      ends when: {' | '.join(ends)}")
    for err in cond.errors:
        where = f" while {describe_threshold(err.when)}" if err.when is not None else ""
        lines.append(f"      on {_describe_error(err)}{where} -> "
                     f"{_describe_reaction(err.reaction)}")
    if cond.relocate:
        lines.append(f"      a threshold's end moves the MPs after it to the TCP along "
                     f"{', '.join(cond.relocate)} (at most {1e3 * cond.relocate_max:g} mm)")
    return lines


def describe_threshold(th: Threshold) -> str:
    """A threshold in words, e.g. ``wrench fz (tool) > 3`` or ``position z - goal z < 0.0005``.

    Args:
        th: the threshold.

    Returns:
        The description (used by ``mpic-drake validate`` and the sequencer's status reasons).
    """
    rel = " and ".join(([f"> {th.greater:g}"] if th.greater is not None else [])
                       + ([f"< {th.smaller:g}"] if th.smaller is not None else []))
    dwell = f" for {th.dwell_s:g} s" if th.dwell_s > 0 else ""
    value = (f"{th.axis} - goal {th.axis}" if th.frame == "goal"
             else f"{th.axis} ({th.frame})")
    return f"{th.signal} {value} {rel}{dwell}"


def _describe_error(err: ErrorCondition) -> str:
    """An error condition in words, e.g. ``|force| > 50 (world)``."""
    if err.kind == "force_exceeded":
        return f"|{err.axis}| > {err.limit:g} ({err.frame})"
    if err.kind == "stuck":
        return f"stuck (s advances < {err.min_progress:g} in {err.limit:g} s)"
    if err.kind == "timeout":
        return f"timeout after {err.limit:g} s"
    if err.kind == "no_contact":
        return (f"no contact (|{err.axis}| ({err.frame}) < {err.contact_force:g} N while "
                f"{1e3 * err.limit:g} mm past the reference, or never in the span)")
    return "span ended without a threshold met"


def _describe_reaction(r) -> str:
    """A reaction in words: its kind, and a spiral's size (e.g. ``spiral (5 mm, 0.5 mm apart,
    15.7 s, relocates)``)."""
    if r.kind != "spiral":
        return r.kind
    moves = ", relocates" if r.relocate else ""
    return (f"spiral ({1e3 * r.spiral_radius:g} mm, {1e3 * r.spiral_pitch:g} mm apart, "
            f"{r.duration_s:g} s, {r.spiral_force:g} N{moves})")

