"""The report of one run: the figures external checks read (JSON keys), and its printed summary.

The report's keys: ``scenario``, ``success``, ``task_state``, ``task_reason``, ``sim_time_s``,
``wall_time_s``, ``realtime_factor``, ``interrupted``, ``goal_offset_m``, ``mpc``
(``solver``, ``steps``, ``solve_ms`` as median/p95/p99/max, ``failures``), ``mps`` (per-MP
tracking, see :func:`mp_tracking`), ``max_contact_force_N``, ``max_estimated_force_N``,
``contact_force_source``, ``force_bound_excess_N``, ``force_bound_ratio_max``,
``force_bound_ratio_at`` (:func:`force_bound_ratio_peak`), ``safe``,
``events`` (:func:`task_events`), ``joint_limit_margin_rad``, ``commanded_finite``,
``insertion_depth_m``,
``insertion_target_m``, ``elbow_z_max_m``, ``elbow_z_max_run_m``, ``elbow_z_limit_m``, the
perturbations (``faults``, ``board_offset``), ``speed_guard`` (:func:`speed_guard_figures`).

The contact force is judged on the truth where there is one: in simulation the plant's contact
forces and the snap-fit socket's force on the tool (the station's ``true_contact_wrench``, held at
its peak over every plant step), not the filtered estimate the controller sees, which smooths an
impact's peak away. ``contact_force_source`` says which it was (``plant`` or ``estimate``).
Every value is JSON: a figure that does not exist is null, never NaN or Infinity.
"""

from __future__ import annotations

import numpy as np

from mpic_drake.execution.faults import perturbations_report
from mpic_drake.execution.run_log import RunLog, percentile_summary
from mpic_drake.messages import MpWindow, PathReference, SolverStatus, TaskState
from mpic_drake.robot import panda_params as pp
from mpic_drake.task.to_spec import to_window


def _peak_in_span(wrench: np.ndarray, axes: np.ndarray) -> float:
    """The largest norm of ``wrench`` (K, 6) over the components ``axes``."""
    return float(np.max(np.linalg.norm(wrench[:, axes], axis=1)))


def _rmse(e: np.ndarray) -> float | None:
    """Root mean square of the error vectors' norms (rows of ``e``), over the finite rows (a
    measurement fault logs NaN: it is counted as a fault, not as an error of 0 or infinity);
    None without any finite row."""
    sq = np.sum(e**2, axis=1)
    sq = sq[np.isfinite(sq)]
    return float(np.sqrt(np.mean(sq))) if len(sq) else None


def _mp_figures(i: int, mp, log: RunLog, ref, idx: np.ndarray, nominal: np.ndarray,
                reference: PathReference, demo_trace) -> dict:
    """The tracking figures of MP ``i`` (see :func:`mp_tracking`)."""
    final_mp = int(log.active_mp[-1]) if len(log.active_mp) else 0
    final_state = log.task_state[-1] if log.task_state else "running"
    sel = (idx == i) & nominal
    item = {"name": mp.name, "s_range": [float(mp.s_start), float(mp.s_end)],
            "pos_rmse_m": None, "force_rmse_N": None,
            "succeeded": bool(final_mp > i or (final_mp == i and final_state == "succeeded"))}
    if np.any(sel & ref.has_pose):
        m = sel & ref.has_pose
        motion_axes = ~mp.force_axes[:3] & (mp.Q_p[:3] > 0)
        if np.any(motion_axes):
            item["pos_rmse_m"] = _rmse(log.tcp_pose[m][:, :3][:, motion_axes]
                                       - ref.p[m][:, motion_axes])
    if np.any(mp.force_axes) and np.any(sel & ref.has_wrench):
        m = sel & ref.has_wrench
        item["force_rmse_N"] = _rmse(log.wrench[m][:, mp.force_axes]
                                     - ref.wrench[m][:, mp.force_axes])
        item["reference_peak_force_N"] = _peak_in_span(
            reference.evaluate(np.linspace(mp.s_start, mp.s_end, 501)[:-1]).wrench,
            mp.force_axes)
        if demo_trace is not None:
            d = (demo_trace.s >= mp.s_start) & (demo_trace.s < mp.s_end)
            if np.any(d):
                item["demo_peak_force_N"] = _peak_in_span(demo_trace.wrench[d], mp.force_axes)
    return item


def mp_tracking(log: RunLog, reference: PathReference, window: MpWindow,
                demo_trace=None) -> list[dict]:
    """Per-MP tracking figures of a run.

    Position RMSE over the MP's motion-controlled translational axes (a pose weight and no force
    control), force RMSE over its force-controlled axes, both on the samples where the MP itself
    ran (reaction motions and the hold after the end excluded). For force-controlled MPs also
    the peaks the RMSE is judged against (the acceptance: RMSE <= 10 % of the peak): the largest
    force norm over the force axes in the demonstration's samples of the MP
    (``demo_peak_force_N``, absent without a demonstration) and in its DMP reference
    (``reference_peak_force_N``).

    Args:
        log: the run's log.
        reference: the path reference the controller followed (goal applied).
        window: the task's MP window (strategies and constraints per MP).
        demo_trace: the demonstration on the task's progress
            (:class:`~mpic_drake.execution.plots.DemoTrace`), or None.

    Returns:
        One dict per MP: ``name``, ``s_range``, ``pos_rmse_m``, ``force_rmse_N``,
        ``succeeded`` and the peaks above.
    """
    s = log.progress[:, 0]
    ref = reference.evaluate(s)
    idx = window.index(s)
    nominal = log.nominal()
    return [_mp_figures(i, mp, log, ref, idx, nominal, reference, demo_trace)
            for i, mp in enumerate(window.mps)]


def _finite_max(x) -> float | None:
    """The largest finite value of ``x``, or None if it has none."""
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    return float(np.max(x)) if x.size else None


def _finite_min(x) -> float | None:
    """The smallest finite value of ``x``, or None if it has none."""
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    return float(np.min(x)) if x.size else None


def contact_force(log: RunLog) -> tuple[np.ndarray, str]:
    """The contact force the bounds are judged on: ((T, 3) per-axis force, its source).

    The true force (the per-sample peaks of :attr:`RunLog.true_wrench`) where it was recorded
    (simulation: ``"plant"``), else the estimate (``"estimate"``).
    """
    if log.has_true_force():
        return log.true_wrench[:, :3], "plant"
    return log.wrench[:, :3], "estimate"


def _force_against_bound(log: RunLog, window: MpWindow, where: bool = False):
    """(|F_i|, F_max_i) per running sample and bounded world axis (flat arrays), the samples of
    :func:`force_bound_excess`; None when the task never ran or no running MP bounds an axis.
    With ``where``, also each pair's sample index and axis (flat arrays)."""
    running = np.array([st == "running" for st in log.task_state], dtype=bool)
    if not np.any(running):
        return None
    force, _ = contact_force(log)
    previous = np.concatenate([log.active_mp[:1], log.active_mp[:-1]])
    bound = np.maximum(window.stacked("F_max", log.active_mp[running])[:, :3],
                       window.stacked("F_max", previous[running])[:, :3])
    bounded = np.isfinite(bound)
    if not np.any(bounded):
        return None
    pairs = np.abs(force[running])[bounded], bound[bounded]
    if not where:
        return pairs
    sample, axis = np.nonzero(bounded)
    return (*pairs, np.flatnonzero(running)[sample], axis)


#: The true contact force may exceed the running MP's bound by this fraction in a run that
#: succeeds, and no more: a safe run (issue-12 acceptance, docs/architecture.md §4.2). The bound
#: is a constraint on the MPC's predicted force; the plant's 10 ms peaks also carry impacts
#: (a peg dropping into its hole, a latch's release) that no 10 ms controller can brake.
FORCE_BOUND_TOLERANCE = 0.1


def force_bound_excess(log: RunLog, window: MpWindow) -> float | None:
    """Largest excess (N) of the contact force over the force bound ``F_max`` of the MP running
    at that moment; <= 0 when every bound held, None when no running MP bounds any axis.

    The bounds are per world axis (``F_max`` is a box, paper eq. (2)), so each axis's force
    ``|F_i|`` is compared with its own bound, never the norm. The force is the true one in
    simulation (:func:`contact_force`: per axis the peak over the plant steps of each sample's
    period), the estimate otherwise. A sample's period may straddle an MP switch, so it is held
    to the looser bound of the MPs at its two ends. Every sample while the task runs counts,
    its reaction motions included: a reaction keeps the bounds of the MP it reacts for (the
    sequencer's reaction MPs), and a press-through spiral is where a connector's release is
    most likely to hit its stop.
    """
    pairs = _force_against_bound(log, window)
    return None if pairs is None else _finite_max(pairs[0] - pairs[1])


def _largest_ratio(log: RunLog, window: MpWindow) -> tuple[float, int, int, float] | None:
    """The largest finite ``|F_i| / F_max_i`` over the samples and axes of
    :func:`force_bound_excess` whose bound is > 0, with its sample index, axis and bound; None
    when there is none."""
    pairs = _force_against_bound(log, window, where=True)
    if pairs is None:
        return None
    force, bound, sample, axis = pairs
    positive = bound > 0
    ratio = np.where(positive, force / np.where(positive, bound, 1.0), -np.inf)
    ratio = np.where(np.isfinite(ratio), ratio, -np.inf)
    if not np.any(ratio > -np.inf):
        return None
    j = int(np.argmax(ratio))
    return float(ratio[j]), int(sample[j]), int(axis[j]), float(bound[j])


def force_bound_ratio_max(log: RunLog, window: MpWindow) -> float | None:
    """Largest ratio ``|F_i| / F_max_i`` of the contact force to the bound of the MP running at
    that moment, over the samples and axes of :func:`force_bound_excess` whose bound is > 0;
    <= 1 when every bound held, None when nothing is bounded. A run is safe only if it stays
    at or under ``1 +`` :data:`FORCE_BOUND_TOLERANCE`."""
    largest = _largest_ratio(log, window)
    return None if largest is None else largest[0]


def force_bound_ratio_peak(log: RunLog, window: MpWindow) -> dict | None:
    """Where :func:`force_bound_ratio_max` was reached: ``t`` (s, the sample's time; the peak
    lies in the period before it), ``axis`` (``x``, ``y``, ``z``, world), ``force_N`` (signed),
    ``bound_N``, ``mp`` (the MP running), ``reaction`` (the sequencer's reaction running, or
    null) and ``s``; None where the ratio is."""
    largest = _largest_ratio(log, window)
    if largest is None:
        return None
    _, i, a, bound = largest
    signed, _ = contact_force(log)
    reaction = log.reaction[i] if i < len(log.reaction) else ""
    return {"t": float(log.t[i]), "axis": "xyz"[a], "force_N": float(signed[i, a]),
            "bound_N": bound, "mp": window.mps[int(log.active_mp[i])].name,
            "reaction": reaction or None, "s": float(log.progress[i, 0])}


def joint_limit_margin(log: RunLog) -> float | None:
    """The smallest distance (rad) of a logged joint position to its limit (the Panda's
    ``Q_MIN``/``Q_MAX``, :mod:`mpic_drake.robot.panda_params`) over the whole run; negative when
    a limit was breached, None without a finite sample."""
    if len(log.q) == 0:
        return None
    q = np.asarray(log.q, dtype=float)
    return _finite_min(np.minimum(q - pp.Q_MIN, pp.Q_MAX - q))


def commanded_finite(log: RunLog) -> bool | None:
    """Whether every logged command sent to the station (``desired_state``) was finite;
    None when the log has no commands."""
    if len(log.desired_state) != len(log.t) or len(log.t) == 0:
        return None
    return bool(np.all(np.isfinite(log.desired_state)))


def elbow_z_max(log: RunLog, window: MpWindow) -> float | None:
    """The elbow's highest z while MPs that bound it ran (the task's own MPs; None if none ran).

    The generated move to the demonstration's start carries no bound
    (:func:`~mpic_drake.execution.planning.with_elbow_bound`), so its samples, which start
    wherever the robot stood, are not counted.
    """
    nominal = log.nominal()
    if not np.any(nominal):
        return None
    idx = window.index(log.progress[nominal, 0])
    bounded = np.isfinite(window.stacked("elbow_upper", idx)[:, 2])
    return float(np.max(log.elbow[nominal, 2][bounded])) if np.any(bounded) else None


def mpc_figures(log: RunLog, solver: str, budget_ms: float) -> dict:
    """The report's ``mpc`` section.

    Keys: ``solver``; ``steps`` (cycles that solved); ``solve_ms`` (median/p95/p99/max);
    ``failures`` (failed solves as the controller counts them; a hold ordered by the sequencer
    is none); ``overruns`` (solves slower than ``overrun_budget_ms``, the controller period by
    default) and ``overrun_max_ms`` (the slowest of them, None when none); ``fault_cycles``
    (cycles the controller held on a non-finite or stale measurement).
    """
    solved = log.solve_ms[log.solve_ms > 0]
    over = solved[solved > budget_ms]
    return {"solver": solver, "steps": int(len(solved)),
            "solve_ms": percentile_summary(solved),
            "failures": int(log.total_failures[-1]) if len(log.total_failures) else 0,
            "overruns": int(len(over)), "overrun_budget_ms": float(budget_ms),
            "overrun_max_ms": float(np.max(over)) if len(over) else None,
            "fault_cycles": int(sum(st == SolverStatus.FAULT.value
                                    for st in log.solver_status))}


def make_report(loop, log: RunLog, timing: dict, options, run_name: str,
                insertion_target_m: float | None = None, demo_trace=None,
                interrupted: bool = False) -> dict:
    """The run report (the keys of the module docstring).

    Args:
        loop: the :class:`~mpic_drake.execution.closed_loop.ClosedLoop` that ran.
        log: its log.
        timing: ``sim_time_s``, ``wall_time_s``, ``realtime_factor`` of the simulation.
        options: the :class:`~mpic_drake.execution.closed_loop.RunOptions` of the run.
        run_name: the report's ``scenario`` (the showcase's or the task's name).
        insertion_target_m: the depth a successful run reaches (m), or None.
        demo_trace: the demonstration on the task's progress, or None.
        interrupted: the simulation was interrupted (Ctrl-C): the log ends early.

    Returns:
        The report. ``success`` is the sequencer's verdict, the run safe (the true force in
        simulation at most ``1 +`` :data:`FORCE_BOUND_TOLERANCE` times the bound,
        :func:`force_bound_ratio_max`; every command finite; no joint limit breached), the
        insertion target (if any) reached, and the run not interrupted.
        ``force_bound_excess_N`` reports any excess over the bound itself.
    """
    window = to_window(loop.task)
    reference = loop.tracked_reference()
    task_ok = bool(log.task_state) and log.task_state[-1] == TaskState.SUCCEEDED.value
    depth = float(log.insertion_depth[-1]) if len(log.insertion_depth) else 0.0
    estimated = _finite_max(np.linalg.norm(log.wrench[:, :3], axis=1)) if len(log.t) else None
    _, source = contact_force(log)
    true_peak = _finite_max(log.true_force_peak) if source == "plant" else None
    excess = force_bound_excess(log, window)
    run_elbow_max = _finite_max(log.elbow[:, 2]) if len(log.t) else None
    ratio = force_bound_ratio_max(log, window)
    margin = joint_limit_margin(log)
    safe = ((ratio is None or ratio <= 1.0 + FORCE_BOUND_TOLERANCE)
            and commanded_finite(log) is not False and (margin is None or margin >= 0.0))
    success = (task_ok and not interrupted and safe
               and (insertion_target_m is None or depth >= insertion_target_m))
    return json_safe({
        "scenario": run_name,
        "success": bool(success),
        "task_state": log.task_state[-1] if log.task_state else "running",
        "task_reason": log.task_reason[-1] if log.task_reason else "",
        "sim_time_s": float(timing["sim_time_s"]),
        "wall_time_s": float(timing["wall_time_s"]),
        "realtime_factor": float(timing["realtime_factor"]),
        "interrupted": bool(interrupted),
        "goal_offset_m": [float(x) for x in options.goal_offset],
        "mpc": mpc_figures(log, options.solver, getattr(loop.controller, "budget_ms", 10.0)),
        "mps": mp_tracking(log, reference, window, demo_trace),
        "max_contact_force_N": true_peak if source == "plant" else estimated,
        "max_estimated_force_N": estimated,
        "contact_force_source": source,
        "force_bound_excess_N": excess,
        "force_bound_ratio_max": ratio,
        "force_bound_ratio_at": force_bound_ratio_peak(log, window),
        "safe": bool(safe),
        "events": task_events(log),
        "joint_limit_margin_rad": margin,
        "commanded_finite": commanded_finite(log),
        "insertion_depth_m": depth,
        "insertion_target_m": insertion_target_m,
        "elbow_z_max_m": elbow_z_max(log, window) if options.elbow_z_max is not None
        else run_elbow_max,
        "elbow_z_max_run_m": run_elbow_max,
        "elbow_z_limit_m": None if options.elbow_z_max is None else float(options.elbow_z_max),
        **perturbations_report(options, getattr(loop.controller, "solver", None)),
        "speed_guard": speed_guard_figures(log, getattr(loop, "guard", None) is not None),
    })


def speed_guard_figures(log: RunLog, on: bool) -> dict:
    """The speed guard's part of the report: ``on`` (whether it was on the command),
    ``active_samples`` (the logged samples, every 10 ms, in which it took back part of a
    push), ``beta_max`` (the largest fraction taken back) and ``speed_max_m_s`` (the largest
    TCP speed on a guarded axis); the figures are None when nothing was recorded."""
    g = np.asarray(log.speed_guard, dtype=float).reshape(-1, 2)
    if not on or len(g) != len(log.t) or not np.any(np.isfinite(g)):
        return {"on": on, "active_samples": None, "beta_max": None, "speed_max_m_s": None}
    beta = np.nan_to_num(g[:, 0], nan=0.0)
    return {"on": on, "active_samples": int(np.count_nonzero(beta > 0.0)),
            "beta_max": _finite_max(g[:, 0]), "speed_max_m_s": _finite_max(g[:, 1])}


def task_events(log: RunLog) -> list[dict]:
    """What the sequencer did, in order: ``t`` (s), ``s`` and the status ``reason`` at each
    change of it (MP transitions, reactions, a search found, faults)."""
    events, last = [], None
    for k, reason in enumerate(log.task_reason):
        if reason != last:
            events.append({"t": float(log.t[k]), "s": float(log.progress[k, 0]),
                           "reason": reason})
            last = reason
    return events


def json_safe(value):
    """``value`` with every non-finite float (NaN, +-Infinity, which JSON has not) as None, and
    numpy scalars as Python numbers, in nested dicts and lists."""
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


def _mp_line(mp: dict) -> str:
    """One MP's line of the summary."""
    pos = "-" if mp["pos_rmse_m"] is None else f"{1e3 * mp['pos_rmse_m']:.2f} mm"
    frc = "-" if mp["force_rmse_N"] is None else f"{mp['force_rmse_N']:.2f} N"
    peaks = [f"{100 * mp['force_rmse_N'] / mp[k]:.1f} % of the {what} peak {mp[k]:.1f} N"
             for k, what in (("demo_peak_force_N", "demonstrated"),
                             ("reference_peak_force_N", "DMP"))
             if mp.get(k) and mp["force_rmse_N"] is not None]
    if peaks:
        frc += f" ({', '.join(peaks)})"
    return (f"  MP {mp['name']:<16} s {mp['s_range']}: pos RMSE {pos}, force RMSE {frc}, "
            f"succeeded {mp['succeeded']}")


def print_summary(report: dict) -> None:
    """Prints the report as a few lines (outcome, timing, MPC, each MP, forces, elbow)."""
    m = report["mpc"]
    sm = m["solve_ms"]
    print(f"{report['scenario']}: success={report['success']} ({report['task_state']}"
          f"{': ' + report['task_reason'] if report['task_reason'] else ''})")
    print(f"  simulated {report['sim_time_s']:.2f} s in {report['wall_time_s']:.2f} s "
          f"(real-time factor {report['realtime_factor'] or 0.0:.2f})")
    if sm["median"] is not None:
        print(f"  MPC {m['solver']}: {m['steps']} steps, solve ms median {sm['median']:.2f} "
              f"p95 {sm['p95']:.2f} p99 {sm['p99']:.2f} max {sm['max']:.2f}, "
              f"failures {m['failures']}, overruns {m.get('overruns', 0)} (> "
              f"{m.get('overrun_budget_ms', 10.0):g} ms), measurement-fault cycles "
              f"{m.get('fault_cycles', 0)}")
    for mp in report["mps"]:
        print(_mp_line(mp))
    if report.get("interrupted"):
        print(f"  interrupted at t = {report['sim_time_s']:.2f} s: the report holds the run "
              f"up to there")
    guard = report.get("speed_guard") or {}
    if guard.get("active_samples"):
        print(f"  speed guard took back a push in {guard['active_samples']} of the 10 ms "
              f"samples (at most {100 * guard['beta_max']:.0f} %; TCP speed on a guarded axis "
              f"up to {1e3 * guard['speed_max_m_s']:.0f} mm/s)")
    elif guard.get("on") is False:
        print("  speed guard off")
    excess = report["force_bound_excess_N"]
    if excess is not None and excess > 0:
        at = report.get("force_bound_ratio_at") or {}
        where = (f", at most {report['force_bound_ratio_max']:.2f} x on {at['axis']} "
                 f"({at['force_N']:.1f} N against {at['bound_N']:.1f} N) at t = {at['t']:.2f} s "
                 f"in MP '{at['mp']}'" + (f" ({at['reaction']})" if at.get("reaction") else "")
                 if at else "")
        print(f"  force bound exceeded by {excess:.1f} N "
              f"({report.get('contact_force_source', 'estimate')} force{where})")
    elbow = ("-" if report["elbow_z_max_m"] is None else f"{report['elbow_z_max_m']:.4f} m")
    if report["elbow_z_limit_m"] is not None and report["elbow_z_max_run_m"] is not None:
        elbow += (f" under the bound {report['elbow_z_limit_m']} m (whole run, the move to the "
                  f"start included: {report['elbow_z_max_run_m']:.4f} m)")
    print(f"  max contact force {_newtons(report['max_contact_force_N'])} "
          f"({report.get('contact_force_source', 'estimate')}; estimated "
          f"{_newtons(report.get('max_estimated_force_N'))}), insertion depth "
          f"{1e3 * report['insertion_depth_m']:.1f} mm, elbow z max {elbow}")


def _newtons(x: float | None) -> str:
    return "-" if x is None else f"{x:.1f} N"


def exit_status(report: dict) -> int:
    """The command line's exit status of a run: 0 succeeded, 1 did not, 130 interrupted (the
    shell's status of a Ctrl-C)."""
    if report.get("interrupted"):
        return 130
    return 0 if report["success"] else 1
