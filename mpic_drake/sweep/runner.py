"""A sweep: sample the trials, train once per demonstration seed, run the trials, summarise.

:func:`run_sweep` writes into the sweep's folder ``DIR``:

* ``trained/<showcase>-seed<k>/``: the trained task of each demonstration seed
  (:func:`~mpic_drake.sweep.trial.ensure_trained`);
* ``trials/trial-0007.json``: per finished trial its parameters, run report and verdict
  (:func:`~mpic_drake.sweep.trial.guarded_trial`), written atomically as it finishes;
* ``summary.json`` and ``success_by_factor.png`` (:mod:`~mpic_drake.sweep.summary`).

It is resumable: a trial whose file exists is not run again (its record is summarised with the
others), so a sweep that was interrupted, or one run again with more trials, only runs what is
missing. A trial file of another sweep (other seed, factors or showcase) is an error. A Ctrl-C
stops the trials (the executor's workers too) and still writes the summary of the finished ones.
"""

from __future__ import annotations

import functools
import json
import sys
from dataclasses import dataclass
from pathlib import Path

from mpic_drake.files import atomic_write_bytes, check_writable
from mpic_drake.sweep.sampling import (
    DEFAULT_FACTORS,
    NOMINAL_NOISE_FORCE_N,
    NOMINAL_NOISE_TORQUE_NM,
    TrialParams,
    sample_trial,
)
from mpic_drake.sweep.summary import format_table, plot_success_by_factor, summarize
from mpic_drake.sweep.trial import (
    SAFE_FORCE_RATIO,
    TrialSpec,
    ensure_trained,
    guarded_trial,
    run_trial,
    trial_record,
)


class SweepError(ValueError):
    """A sweep that cannot run as asked (a ValueError: the command line's bad input)."""


@dataclass
class SweepSettings:
    """What a sweep runs.

    Attributes:
        showcase: the showcase (a key of ``SHOWCASES``).
        trials: the number of trials (trials 0..trials-1).
        out: the sweep's folder.
        seed: the sweep's seed.
        factors: the factors varied (:data:`~mpic_drake.sweep.sampling.FACTORS`).
        demo_seeds: the pool of demonstration seeds (0..demo_seeds-1).
        solver: the MPC backend.
        max_sim_time: each trial's simulated time limit (s), or None.
    """

    showcase: str
    trials: int
    out: Path
    seed: int = 0
    factors: tuple[str, ...] = DEFAULT_FACTORS
    demo_seeds: int = 3
    solver: str = "rti"
    max_sim_time: float | None = None

    def meta(self, executor: str) -> dict:
        """The settings as the summary's ``meta``."""
        return {"showcase": self.showcase, "trials": self.trials, "seed": self.seed,
                "factors": list(self.factors), "demo_seeds": self.demo_seeds,
                "solver": self.solver, "max_sim_time_s": self.max_sim_time,
                "executor": executor, "safe_force_ratio": SAFE_FORCE_RATIO,
                "nominal_noise_force_N": NOMINAL_NOISE_FORCE_N,
                "nominal_noise_torque_Nm": NOMINAL_NOISE_TORQUE_NM}


def trial_path(out: Path, index: int) -> Path:
    """``out/trials/trial-0007.json``."""
    return Path(out) / "trials" / f"trial-{index:04d}.json"


def _write_json(path: Path, value: dict) -> None:
    atomic_write_bytes(path, (json.dumps(value, indent=2, allow_nan=False) + "\n").encode())


def _finished(settings: SweepSettings, params: list[TrialParams]) -> dict[int, dict]:
    """The records of the trials whose file exists; SweepError for one of another sweep."""
    done = {}
    for p in params:
        path = trial_path(settings.out, p.index)
        if not path.exists():
            continue
        try:
            record = json.loads(path.read_text())
        except (OSError, ValueError) as e:
            raise SweepError(f"{path}: not a trial record ({e}): remove it to run it again") \
                from None
        if record.get("showcase") != settings.showcase or record.get("params") != p.to_dict():
            raise SweepError(f"{path}: a trial of another sweep (showcase, seed or factors "
                             f"differ): use another --out")
        done[p.index] = record
    return done


def _progress(record: dict, done: int, total: int, successes: int, finished: int) -> str:
    """One finished trial's line."""
    v = record["verdict"]
    if record["error"] is not None:
        what = f"ERROR {record['error']}"
    else:
        r = record["report"]
        what = (f"{'success' if v['success'] else 'failure'} ({r['task_state']}"
                f"{': ' + r['task_reason'] if r['task_reason'] else ''})"
                f"{'' if v['safe'] else ', UNSAFE: ' + '; '.join(v['unsafe'])}"
                f"{', FALSE SUCCESS' if v['false_success'] else ''}"
                f"{', sequencer false success' if v['sequencer_false_success'] else ''}, "
                f"{r['wall_time_s']:.0f} s")
    return (f"trial {record['trial']:4d} [{done}/{total}] {what}; success so far "
            f"{successes}/{finished} ({100 * successes / finished:.0f} %)")


def _train(settings: SweepSettings, todo: list[TrialParams], trainer, say) -> dict:
    """The trained model of each demonstration seed the trials to run use."""
    models = {}
    for k in sorted({p.demo_seed for p in todo}):
        model, now = trainer(settings.out, settings.showcase, k)
        say(f"{settings.showcase}: demonstration seed {k}: "
            f"{'trained into' if now else 'reusing'} {model.folder}")
        models[k] = model
    return models


def run_sweep(settings: SweepSettings, executor, runner=run_trial, say=None,
              trainer=ensure_trained) -> dict:
    """Runs a sweep (module docstring) and returns its summary.

    Args:
        settings: the :class:`SweepSettings`.
        executor: where the trials run (:mod:`~mpic_drake.sweep.executors`); closed here.
        runner: ``TrialSpec -> report``, one trial's run (the tests inject fakes; with the
            process and Ray executors it must be importable by the workers).
        say: prints a progress line (default: on stderr).
        trainer: ``(out, showcase, demo seed) -> (TrainedModel, trained now)``, the training
            cache (:func:`~mpic_drake.sweep.trial.ensure_trained`; the tests inject fakes).

    Returns:
        The summary (:func:`~mpic_drake.sweep.summary.summarize`), ``meta.interrupted`` True
        after a Ctrl-C.

    Raises:
        OutputPathError: ``settings.out`` cannot be written (before any work).
        SweepError: a trial file of another sweep in ``settings.out``.
    """
    say = say or (lambda line: print(line, file=sys.stderr, flush=True))
    try:
        return _sweep(settings, executor, runner, trainer, say)
    finally:
        executor.close()


def _sweep(settings: SweepSettings, executor, runner, trainer, say) -> dict:
    """:func:`run_sweep` without closing the executor."""
    check_writable(settings.out, "--out", folder=True)
    params = [sample_trial(settings.seed, k, settings.factors, settings.demo_seeds)
              for k in range(settings.trials)]
    records = _finished(settings, params)
    todo = [p for p in params if p.index not in records]
    if records:
        say(f"resuming: {len(records)} of {settings.trials} trials already in "
            f"{Path(settings.out) / 'trials'}, skipped; {len(todo)} to run")
    interrupted = False
    try:
        models = _train(settings, todo, trainer, say) if todo else {}
        specs = [TrialSpec(p, models[p.demo_seed], settings.solver, settings.max_sim_time)
                 for p in todo]
        successes = sum(r["verdict"]["success"] for r in records.values())

        def lost(spec, error):
            return trial_record(spec, None, f"{type(error).__name__}: {error}")

        for i, record in enumerate(executor.run(functools.partial(guarded_trial, runner),
                                                specs, lost), start=1):
            if (record["report"] or {}).get("interrupted"):
                raise KeyboardInterrupt  # the sequential executor's run caught a Ctrl-C
            _write_json(trial_path(settings.out, record["trial"]), record)
            records[record["trial"]] = record
            successes += record["verdict"]["success"]
            say(_progress(record, i, len(specs), successes, len(records)))
    except KeyboardInterrupt:
        interrupted = True
        executor.cancel()
        say(f"interrupted (Ctrl-C): {len(records)} of {settings.trials} trials finished; "
            f"writing their summary")
    meta = settings.meta(executor.name) | {"interrupted": interrupted}
    summary = summarize(list(records.values()), meta)
    _write_json(Path(settings.out) / "summary.json", summary)
    if records:
        plot_success_by_factor(list(records.values()),
                               Path(settings.out) / "success_by_factor.png",
                               title=f"{settings.showcase}: success against each factor "
                                     f"({len(records)} trial{'s' * (len(records) != 1)}, "
                                     f"seed {settings.seed})")
    return summary


def print_summary(summary: dict, out: Path) -> None:
    """Prints the summary's table and where the files are."""
    print(format_table(summary))
    print(f"trials: {Path(out) / 'trials'}; summary: {Path(out) / 'summary.json'}; "
          f"plot: {Path(out) / 'success_by_factor.png'}")
