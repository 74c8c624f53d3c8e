"""One execution of a trained task: build, simulate, report, write the files; and loading one.

:func:`run_trained` is what ``mpic-drake run`` and ``mpic-drake demo`` do after training;
:func:`load_trained_task` and :func:`station_config_for_task` read what ``mpic-drake train``
wrote.

The output files are checked before the run (:func:`check_output_paths`: a path that cannot be
written is an error before any simulation) and written atomically (:func:`mpic_drake.files.
atomic_write`). A Ctrl-C during the simulation ends it cleanly: the report (marked
``interrupted``), the plots and the recording of the run up to there are written.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from mpic_drake.dmp import TaskDmps
from mpic_drake.execution.closed_loop import ClosedLoop, RunOptions, build_closed_loop, simulate
from mpic_drake.execution.report import make_report
from mpic_drake.execution.run_log import RunLog
from mpic_drake.files import atomic_write_bytes, check_writable
from mpic_drake.station.build import StationConfig, load_station_config
from mpic_drake.task.load import check_trained_dmps, load_task
from mpic_drake.task.schema import Task
from mpic_drake.task.to_spec import to_window

# The station config a trained task's folder may hold (the first found is used).
STATION_FILES = ("station.yaml", "scenario.yaml")


def check_output_paths(options: RunOptions) -> None:
    """Raises :class:`~mpic_drake.files.OutputPathError` (a ValueError) for an output path of
    ``options`` (``--report``, ``--plots``, ``--html``) that cannot be written; creates nothing.

    Called before any long work (teaching, training, simulation), so that a bad path fails at
    once instead of after the run.
    """
    for what, path, folder in (("--report", options.report, False),
                               ("--plots", options.plots_dir, True),
                               ("--html", options.html, False)):
        if path is not None:
            check_writable(path, what, folder=folder)


def write_outputs(loop: ClosedLoop, log: RunLog, report: dict, options: RunOptions,
                  demo_trace=None) -> None:
    """Writes the report JSON, the plots and the HTML recording that ``options`` asks for, each
    file atomically."""
    if options.report is not None:
        atomic_write_bytes(options.report, json.dumps(report, indent=2, allow_nan=False).encode())
    if options.plots_dir is not None:
        from mpic_drake.execution.plots import plot_run

        plot_run(log, options.plots_dir, title=options.title,
                 reference=loop.tracked_reference(),
                 window=to_window(loop.task), demo=demo_trace,
                 elbow_z_limit=options.elbow_z_max)
    if options.html is not None and loop.meshcat is not None:
        from mpic_drake.station.visualization import export_html

        export_html(loop.meshcat, options.html)


def _meshcat_for(options: RunOptions):
    """A started Meshcat if the run draws live or records HTML, else None."""
    if not (options.meshcat or options.html is not None):
        return None
    from mpic_drake.station.visualization import frame_workcell, start_meshcat

    meshcat = start_meshcat()
    frame_workcell(meshcat)
    if options.meshcat:
        print(f"Meshcat: {meshcat.web_url()}", file=sys.stderr)
    return meshcat


def run_trained(task: Task, dmps: TaskDmps, station_config: StationConfig, options: RunOptions,
                run_name: str = "", insertion_target_m: float | None = None,
                demo_trace=None) -> tuple[dict, RunLog, ClosedLoop]:
    """Builds, simulates and reports one execution of a trained task.

    Args:
        task: the task.
        dmps: its trained DMPs (:func:`mpic_drake.training.train_task`).
        station_config: the station to run on.
        options: the run's options (solver, goal offset, elbow bound, output files).
        run_name: the report's name of the run (default: the task's name).
        insertion_target_m: the depth a successful run reaches (m), or None.
        demo_trace: the demonstration on the task's progress, for the report's demonstrated
            peaks and the plots (:func:`mpic_drake.execution.showcases.demo_trace`), or None.

    Returns:
        (report, log, closed loop).
    """
    check_output_paths(options)
    loop = build_closed_loop(task, dmps, station_config, options, meshcat=_meshcat_for(options))
    wall0 = time.perf_counter()
    try:
        log, timing = simulate(loop, options)
        interrupted = False
    except KeyboardInterrupt:
        log, timing = _interrupted_run(loop, time.perf_counter() - wall0)
        interrupted = True
    report = make_report(loop, log, timing, options, run_name or task.name,
                         insertion_target_m, demo_trace, interrupted=interrupted)
    write_outputs(loop, log, report, options, demo_trace)
    return report, log, loop


def _interrupted_run(loop: ClosedLoop, wall: float) -> tuple[RunLog, dict]:
    """The log and timing of a simulation that a KeyboardInterrupt ended, with a one-line
    message on stderr."""
    context = loop.logger.context
    sim_time = context.get_time()
    if sys.stderr.isatty():
        print(file=sys.stderr)  # ends the progress bar's line
    print(f"interrupted at t = {sim_time:.2f} s (Ctrl-C): writing what was recorded",
          file=sys.stderr)
    if loop.meshcat is not None:
        loop.meshcat.StopRecording()
        loop.meshcat.PublishRecording()
    return loop.logger.log(context, partial=True), {
        "sim_time_s": sim_time, "wall_time_s": wall,
        "realtime_factor": sim_time / wall if wall > 0 else 0.0}


def load_trained_task(path) -> tuple[Task, TaskDmps, Path]:
    """Loads a trained task file (spans + the DMPs it names, see ``mpic-drake train``).

    Returns:
        (task, its DMPs, the task file's folder).

    Raises:
        ValueError: the task names no DMP file, or that file does not exist.
    """
    path = Path(path)
    task = load_task(path)
    base = path.parent
    if task.dmp_file is None:
        raise ValueError(f"{path}: dmp_file: the task names no trained DMPs "
                         f"(train it first: mpic-drake train DEMO --task {path} --out DIR)")
    dmp_path = base / task.dmp_file
    if not dmp_path.exists():
        raise ValueError(f"{path}: dmp_file: {dmp_path} does not exist")
    dmps = TaskDmps.load(dmp_path)
    check_trained_dmps(task, dmps, path, dmp_path)
    return task, dmps, base


def station_config_for_task(task: Task, base: Path,
                            station_file: Path | None = None) -> StationConfig:
    """The station to execute a trained task on.

    ``station_file`` if given, else the first of :data:`STATION_FILES` beside the task, else the
    default station with the tool recorded in the task's demonstration.
    """
    from mpic_drake.teaching.recording import load as load_demonstration

    if station_file is not None:
        return load_station_config(station_file)
    for name in STATION_FILES:
        if (base / name).exists():
            return load_station_config(base / name)
    config = load_station_config(None)
    if task.demonstration is not None and (base / task.demonstration).exists():
        tool = load_demonstration(base / task.demonstration).metadata.get("tool")
        if tool:
            config.tool = str(tool)
    return config
