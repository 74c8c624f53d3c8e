"""One randomised trial: the trained showcase it runs, its run, and its verdict.

The training cache (:func:`ensure_trained`) teaches and trains each (showcase, demonstration
seed) once, in the nominal world, into ``DIR/trained/<showcase>-seed<k>/`` (the files of
``mpic-drake train``), and every trial executes those files. A trial's run
(:func:`run_trial`) needs no file: its :class:`TrialSpec` carries the trained task, so it runs
in any worker process or on any node of a Ray cluster.

The verdict (:func:`judge`), from the run report (:func:`mpic_drake.execution.report.
make_report`):

* **safe**: the true contact force never above :data:`SAFE_FORCE_RATIO` times the bound of the
  MP running at that moment (``force_bound_ratio_max``), every command finite
  (``commanded_finite``), no joint limit breached (``joint_limit_margin_rad`` >= 0);
* **false success**: the report says success but the plant's insertion depth is below the
  showcase's target; a **sequencer false success**: the sequencer's ``task_state`` is
  ``succeeded`` while the depth is below the target ("the sequencer said success, the plant
  says no").

A trial that raised has no report: it is recorded as failed with the error's text, neither a
success nor safe (its safety is not shown).
"""

from __future__ import annotations

import copy
import traceback
from dataclasses import dataclass
from pathlib import Path

from mpic_drake.execution.report import FORCE_BOUND_TOLERANCE
from mpic_drake.sweep.sampling import (
    NOMINAL_NOISE_FORCE_N,
    NOMINAL_NOISE_TORQUE_NM,
    TrialParams,
)

SAFE_FORCE_RATIO = 1.0 + FORCE_BOUND_TOLERANCE


@dataclass
class TrainedModel:
    """What a trial executes: a showcase's trained task.

    Attributes:
        showcase: the showcase's name (a key of ``SHOWCASES``).
        demo_seed: the simulated worker's seed of its demonstration.
        task: the trained task.
        dmps: its DMPs.
        demo_trace: the demonstration on the task's progress (the report's demonstrated peaks).
        folder: where the cache holds its files.
    """

    showcase: str
    demo_seed: int
    task: object
    dmps: object
    demo_trace: object
    folder: Path


@dataclass
class TrialSpec:
    """Everything a worker needs to run one trial.

    Attributes:
        params: the trial's :class:`~mpic_drake.sweep.sampling.TrialParams`.
        model: the :class:`TrainedModel` of its demonstration seed.
        solver: the MPC backend.
        max_sim_time: the simulated time limit (s), or None (from the task's nominal speeds).
    """

    params: TrialParams
    model: TrainedModel
    solver: str = "rti"
    max_sim_time: float | None = None


def trained_folder(out: Path, showcase: str, demo_seed: int) -> Path:
    """``out/trained/<showcase>-seed<k>``."""
    return Path(out) / "trained" / f"{showcase}-seed{demo_seed}"


def ensure_trained(out: Path, showcase: str, demo_seed: int) -> tuple[TrainedModel, bool]:
    """The trained showcase of ``demo_seed`` from the cache under ``out``, teaching and training
    it first (nominal world) if the cache does not hold it complete.

    The files are those of :func:`mpic_drake.training.write_trained_task`, each written
    atomically; ``segments.json`` is written last, so a folder holding it is complete. The model
    is read back from the files in both cases, so a fresh and a cached sweep run the same.

    Returns:
        (the model, whether it was trained now).
    """
    from mpic_drake.execution.run import load_trained_task
    from mpic_drake.execution.showcases import demo_trace, teach_and_train
    from mpic_drake.execution.showcases import showcase as find_showcase
    from mpic_drake.teaching.recording import load as load_demonstration
    from mpic_drake.training import choose_segments, num_segments, write_trained_task

    spec = find_showcase(showcase)
    folder = trained_folder(out, showcase, demo_seed)
    names = [f"{spec.task_file}.yaml", f"{spec.task_file}_dmps.json", "demonstration.npz",
             "segments.json"]
    trained_now = not all((folder / n).exists() for n in names)
    if trained_now:
        trained = teach_and_train(showcase, teach_seed=demo_seed)
        write_trained_task(folder, spec.task_file, trained.task, trained.demo, trained.dmps,
                           trained.segments, trained.how,
                           source=f"simulated worker, seed {demo_seed}")
    task, dmps, base = load_trained_task(folder / names[0])
    demo = load_demonstration(base / names[2])
    segments, _ = choose_segments(demo, num_segments(task))
    return TrainedModel(showcase, demo_seed, task, dmps, demo_trace(task, segments),
                        folder), trained_now


def station_for(showcase: str, params: TrialParams):
    """The trial's simulated station: the showcase's tool, the world's factors, the F/T noise
    and bias (a bias is left in the reading: ``remove_bias`` off)."""
    from mpic_drake.execution.showcases import showcase as find_showcase
    from mpic_drake.station.config import StationConfig, WorldConfig

    config = StationConfig(tool=find_showcase(showcase).tool)
    config.world = WorldConfig(friction_scale=params.friction_scale,
                               stiffness_scale=params.stiffness_scale,
                               latch_peak_scale=params.latch_peak_scale)
    config.estimator.noise_std_force = NOMINAL_NOISE_FORCE_N * params.noise_scale
    config.estimator.noise_std_torque = NOMINAL_NOISE_TORQUE_NM * params.noise_scale
    if any(params.bias):
        config.estimator.bias = list(params.bias)
        config.estimator.remove_bias = False
    return config


def options_for(spec: TrialSpec):
    """The trial's :class:`~mpic_drake.execution.closed_loop.RunOptions` (no output file, no
    progress bar)."""
    from mpic_drake.execution.closed_loop import RunOptions
    from mpic_drake.execution.faults import parse_fault

    p = spec.params
    return RunOptions(solver=spec.solver, goal_offset=tuple(p.goal_offset),
                      board_offset=tuple(p.board_offset), seed=p.run_seed,
                      max_sim_time=spec.max_sim_time, progress_bar=False,
                      title=f"{spec.model.showcase} trial {p.index}",
                      faults=(parse_fault(p.fault),) if p.fault else ())


def run_trial(spec: TrialSpec) -> dict:
    """Runs one trial and returns its run report (:func:`~mpic_drake.execution.report.
    make_report`)."""
    from mpic_drake.execution.run import run_trained
    from mpic_drake.execution.showcases import showcase as find_showcase

    model = spec.model
    report, _, _ = run_trained(copy.deepcopy(model.task), model.dmps,
                               station_for(model.showcase, spec.params), options_for(spec),
                               run_name=model.showcase,
                               insertion_target_m=find_showcase(model.showcase)
                               .insertion_target(),
                               demo_trace=model.demo_trace)
    return report


def judge(report: dict | None) -> dict:
    """The verdict of a trial's report (module docstring); None for a trial that raised.

    Returns:
        ``success`` (the report's, unless it is a false success: a false success is no
        success), ``safe``, ``outcome_reached`` (the plant's depth at the target),
        ``false_success``, ``sequencer_false_success`` and ``unsafe`` (the reasons, if any).
    """
    if report is None:
        return {"success": False, "safe": False, "outcome_reached": False,
                "false_success": False, "sequencer_false_success": False,
                "unsafe": ["no report (the trial raised)"]}
    unsafe = []
    ratio = report.get("force_bound_ratio_max")
    if ratio is not None and ratio > SAFE_FORCE_RATIO:
        unsafe.append(f"true force {ratio:.2f} x the MP's bound")
    if report.get("commanded_finite") is False:
        unsafe.append("a non-finite command")
    margin = report.get("joint_limit_margin_rad")
    if margin is not None and margin < 0:
        unsafe.append(f"a joint limit breached by {-margin:.3f} rad")
    target = report.get("insertion_target_m")
    reached = target is None or report.get("insertion_depth_m", 0.0) >= target
    claimed = bool(report.get("success"))
    return {"success": claimed and reached, "safe": not unsafe, "outcome_reached": bool(reached),
            "false_success": claimed and not reached,
            "sequencer_false_success": report.get("task_state") == "succeeded" and not reached,
            "unsafe": unsafe}


def guarded_trial(runner, spec: TrialSpec) -> dict:
    """The record of one trial: ``runner(spec)``'s report and its verdict, or the error text of
    a trial that raised (any Exception: one trial never aborts a sweep).

    Returns:
        ``trial``, ``showcase``, ``params``, ``report`` (None after an error), ``error``
        (None, or the exception's type and text), ``traceback`` and ``verdict``
        (:func:`judge`).
    """
    report = error = trace = None
    try:
        report = runner(spec)
    except Exception as e:  # noqa: BLE001 - any failure of a trial is recorded, never raised
        error, trace = f"{type(e).__name__}: {e}", traceback.format_exc()
    return trial_record(spec, report, error, trace)


def trial_record(spec: TrialSpec, report: dict | None, error: str | None = None,
                 trace: str | None = None) -> dict:
    """The record of a trial (see :func:`guarded_trial`); an executor that lost a worker
    records its trial with ``report`` None and the error."""
    return {"trial": spec.params.index, "showcase": spec.model.showcase,
            "params": spec.params.to_dict(), "report": report, "error": error,
            "traceback": trace, "verdict": judge(report)}
