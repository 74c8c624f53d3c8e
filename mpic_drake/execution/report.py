"""The report of one run: the figures external checks read (JSON keys), and its printed summary.

The report's keys: ``scenario``, ``success``, ``task_state``, ``task_reason``, ``sim_time_s``,
``wall_time_s``, ``realtime_factor``, ``goal_offset_m``, ``mpc`` (``solver``, ``steps``,
``solve_ms`` as median/p95/p99/max, ``failures``), ``mps`` (per-MP tracking, see
:func:`mp_tracking`), ``max_contact_force_N``, ``force_bound_excess_N``, ``insertion_depth_m``,
``insertion_target_m``, ``elbow_z_max_m``, ``elbow_z_max_run_m``, ``elbow_z_limit_m``.
"""

from __future__ import annotations

import numpy as np

from mpic_drake.execution.faults import perturbations_report
from mpic_drake.execution.run_log import RunLog, percentile_summary
from mpic_drake.messages import MpWindow, PathReference, TaskState
from mpic_drake.task.to_spec import to_window


def _peak_in_span(wrench: np.ndarray, axes: np.ndarray) -> float:
    """The largest norm of ``wrench`` (K, 6) over the components ``axes``."""
    return float(np.max(np.linalg.norm(wrench[:, axes], axis=1)))


def _rmse(e: np.ndarray) -> float:
    """Root mean square of the error vectors' norms (rows of ``e``)."""
    return float(np.sqrt(np.mean(np.sum(e**2, axis=1))))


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


def force_bound_excess(log: RunLog, window: MpWindow) -> float:
    """Largest excess (N) of a measured contact force over the force bound ``F_max`` of the MP
    running at that moment (per world axis); <= 0 when every bound held.

    Every sample while the task runs counts, its reaction motions included: a reaction keeps
    the bounds of the MP it reacts for (the sequencer's reaction MPs), and a press-through
    spiral is where a connector's release is most likely to hit its stop.
    """
    running = np.array([st == "running" for st in log.task_state], dtype=bool)
    if not np.any(running):
        return 0.0
    bound = window.stacked("F_max", log.active_mp[running])[:, :3]
    return float(np.max(np.abs(log.wrench[running, :3]) - bound))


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


def make_report(loop, log: RunLog, timing: dict, options, run_name: str,
                insertion_target_m: float | None = None, demo_trace=None) -> dict:
    """The run report (the keys of the module docstring).

    Args:
        loop: the :class:`~mpic_drake.execution.closed_loop.ClosedLoop` that ran.
        log: its log.
        timing: ``sim_time_s``, ``wall_time_s``, ``realtime_factor`` of the simulation.
        options: the :class:`~mpic_drake.execution.closed_loop.RunOptions` of the run.
        run_name: the report's ``scenario`` (the showcase's or the task's name).
        insertion_target_m: the depth a successful run reaches (m), or None.
        demo_trace: the demonstration on the task's progress, or None.

    Returns:
        The report. ``success`` is the sequencer's verdict, no force bound exceeded and the
        insertion target (if any) reached.
    """
    window = to_window(loop.task)
    reference = loop.reference.reference_for(loop.goal)
    solved = log.solve_ms[log.solve_ms > 0]
    # Failed solves as the controller counts them (a hold ordered by the sequencer is none).
    failures = int(log.total_failures[-1]) if len(log.total_failures) else 0
    task_ok = bool(log.task_state) and log.task_state[-1] == TaskState.SUCCEEDED.value
    depth = float(log.insertion_depth[-1]) if len(log.insertion_depth) else 0.0
    force_norm = np.linalg.norm(log.wrench[:, :3], axis=1) if len(log.t) else np.zeros(1)
    excess = force_bound_excess(log, window)
    run_elbow_max = float(np.max(log.elbow[:, 2])) if len(log.t) else None
    success = (task_ok and excess <= 0.0
               and (insertion_target_m is None or depth >= insertion_target_m))
    return {
        "scenario": run_name,
        "success": bool(success),
        "task_state": log.task_state[-1] if log.task_state else "running",
        "task_reason": log.task_reason[-1] if log.task_reason else "",
        "sim_time_s": float(timing["sim_time_s"]),
        "wall_time_s": float(timing["wall_time_s"]),
        "realtime_factor": float(timing["realtime_factor"]),
        "goal_offset_m": [float(x) for x in options.goal_offset],
        "mpc": {"solver": options.solver, "steps": int(len(solved)),
                "solve_ms": percentile_summary(solved), "failures": failures},
        "mps": mp_tracking(log, reference, window, demo_trace),
        "max_contact_force_N": float(np.max(force_norm)),
        "force_bound_excess_N": float(excess),
        "insertion_depth_m": depth,
        "insertion_target_m": insertion_target_m,
        "elbow_z_max_m": elbow_z_max(log, window) if options.elbow_z_max is not None
        else run_elbow_max,
        "elbow_z_max_run_m": run_elbow_max,
        "elbow_z_limit_m": None if options.elbow_z_max is None else float(options.elbow_z_max),
        **perturbations_report(options, getattr(loop.controller, "solver", None)),  # issue 12
    }


def _mp_line(mp: dict) -> str:
    """One MP's line of the summary."""
    pos = "-" if mp["pos_rmse_m"] is None else f"{1e3 * mp['pos_rmse_m']:.2f} mm"
    frc = "-" if mp["force_rmse_N"] is None else f"{mp['force_rmse_N']:.2f} N"
    peaks = [f"{100 * mp['force_rmse_N'] / mp[k]:.1f} % of the {what} peak {mp[k]:.1f} N"
             for k, what in (("demo_peak_force_N", "demonstrated"),
                             ("reference_peak_force_N", "DMP"))
             if mp.get(k)]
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
          f"(real-time factor {report['realtime_factor']:.2f})")
    if sm["median"] is not None:
        print(f"  MPC {m['solver']}: {m['steps']} steps, solve ms median {sm['median']:.2f} "
              f"p95 {sm['p95']:.2f} p99 {sm['p99']:.2f} max {sm['max']:.2f}, "
              f"failures {m['failures']}")
    for mp in report["mps"]:
        print(_mp_line(mp))
    if report["force_bound_excess_N"] > 0:
        print(f"  force bound exceeded by {report['force_bound_excess_N']:.1f} N")
    elbow = ("-" if report["elbow_z_max_m"] is None else f"{report['elbow_z_max_m']:.4f} m")
    if report["elbow_z_limit_m"] is not None:
        elbow += (f" under the bound {report['elbow_z_limit_m']} m (whole run, the move to the "
                  f"start included: {report['elbow_z_max_run_m']:.4f} m)")
    print(f"  max contact force {report['max_contact_force_N']:.1f} N, insertion depth "
          f"{1e3 * report['insertion_depth_m']:.1f} mm, elbow z max {elbow}")
