"""A sweep's summary: rates per showcase and per factor, the printed table and the plot.

Per showcase: the trials, their success and safe rates, the false successes (both kinds, see
:mod:`mpic_drake.sweep.trial`), the failed trials (errors), the largest ratio of the true
contact force to the running MP's bound, where the unsafe trials' force peaked (the MP or
reaction running, :func:`unsafe_peaks`), and the simulated and wall time. Per factor (the
values of :meth:`~mpic_drake.sweep.sampling.TrialParams.factor_values`): the success rate in
bins, the quartiles of the sampled values for a number (one bin when it did not vary), one
bin per value for a name (the demonstration's seed, the fault's kind).
"""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np

from mpic_drake.files import atomic_write_bytes
from mpic_drake.sweep.sampling import TrialParams

# Factors binned by name, not by value.
CATEGORICAL = ("demo_seed", "fault")
QUARTILES = 4


def _rate(flags: list[bool]) -> float | None:
    return float(np.mean(flags)) if flags else None


def _max(values) -> float | None:
    values = [v for v in values if v is not None and math.isfinite(v)]
    return float(max(values)) if values else None


def showcase_summary(records: list[dict]) -> dict:
    """The figures of one showcase's trials (module docstring)."""
    verdicts = [r["verdict"] for r in records]
    reports = [r["report"] for r in records if r["report"] is not None]
    return {
        "trials": len(records),
        "errors": sum(r["error"] is not None for r in records),
        "success_rate": _rate([v["success"] for v in verdicts]),
        "safe_rate": _rate([v["safe"] for v in verdicts]),
        "successes": sum(v["success"] for v in verdicts),
        "safe": sum(v["safe"] for v in verdicts),
        "false_successes": sum(v["false_success"] for v in verdicts),
        "sequencer_false_successes": sum(v["sequencer_false_success"] for v in verdicts),
        "max_true_force_ratio": _max(r.get("force_bound_ratio_max") for r in reports),
        "max_force_bound_excess_N": _max(r.get("force_bound_excess_N") for r in reports),
        "sim_time_s": float(sum(r["sim_time_s"] for r in reports)),
        "wall_time_s": float(sum(r["wall_time_s"] for r in reports)),
        "unsafe_trials": [r["trial"] for r in records if not r["verdict"]["safe"]],
        "unsafe_peaks": unsafe_peaks(records),
        "failed_trials": [r["trial"] for r in records if not r["verdict"]["success"]],
    }


def _peak_place(report: dict | None) -> str:
    """Where a run's largest force ratio was: its MP, or the reaction and the MP it reacts
    for (``force_bound_ratio_at``); ``unknown`` without one (a report from before it, or no
    report)."""
    at = (report or {}).get("force_bound_ratio_at")
    if not at:
        return "unknown"
    return f"{at['reaction']} ({at['mp']})" if at.get("reaction") else at["mp"]


def unsafe_peaks(records: list[dict]) -> dict[str, list[int]]:
    """The unsafe trials by where their largest force ratio was (:func:`_peak_place`), the
    places with most trials first."""
    places: dict[str, list[int]] = {}
    for r in records:
        if not r["verdict"]["safe"]:
            places.setdefault(_peak_place(r["report"]), []).append(r["trial"])
    return dict(sorted(places.items(), key=lambda kv: (-len(kv[1]), kv[0])))


def factor_bins(values: list, successes: list[bool], categorical: bool = False) -> list[dict]:
    """The success rate of the trials in bins of one factor's values.

    Args:
        values: the factor's value in each trial.
        successes: each trial's success.
        categorical: one bin per value (sorted), else quartiles of the values (their edges
            ``lo``, ``hi``; a value on an inner edge goes to the upper bin, the largest to the
            last one).

    Returns:
        Per bin ``value`` (categorical) or ``lo``/``hi``, ``trials`` and ``success_rate``.
    """
    ok = np.asarray(successes, dtype=bool)
    if categorical:
        names = [str(v) for v in values]
        return [{"value": name, "trials": int(sum(n == name for n in names)),
                 "success_rate": _rate([bool(s) for n, s in zip(names, ok, strict=True)
                                        if n == name])}
                for name in sorted(set(names))]
    x = np.asarray(values, dtype=float)
    if x.size == 0:
        return []
    if np.ptp(x) == 0:
        return [{"lo": float(x[0]), "hi": float(x[0]), "trials": int(x.size),
                 "success_rate": _rate(ok.tolist())}]
    edges = np.quantile(x, np.linspace(0.0, 1.0, QUARTILES + 1))
    which = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, QUARTILES - 1)
    return [{"lo": float(edges[i]), "hi": float(edges[i + 1]),
             "trials": int(np.sum(which == i)),
             "success_rate": _rate(ok[which == i].tolist())} for i in range(QUARTILES)]


def _factor_table(records: list[dict]) -> dict:
    """Per factor name: its values and bins over ``records``."""
    values = [TrialParams.from_dict(r["params"]).factor_values() for r in records]
    successes = [r["verdict"]["success"] for r in records]
    out = {}
    for name in (values[0] if values else {}):
        column = [v[name] for v in values]
        out[name] = {"values": column,
                     "bins": factor_bins(column, successes, name in CATEGORICAL)}
    return out


def summarize(records: list[dict], meta: dict | None = None) -> dict:
    """The sweep's summary of its finished trials' records.

    Returns:
        ``meta`` (the sweep's settings), ``trials`` (finished), ``showcases`` (per showcase,
        :func:`showcase_summary`) and ``factors`` (per showcase and factor, its bins).
    """
    records = sorted(records, key=lambda r: (r["showcase"], r["trial"]))
    by_showcase: dict[str, list[dict]] = {}
    for r in records:
        by_showcase.setdefault(r["showcase"], []).append(r)
    factors = {}
    for name, rs in by_showcase.items():
        factors[name] = {f: {"bins": t["bins"]} for f, t in _factor_table(rs).items()}
    return {"meta": meta or {}, "trials": len(records),
            "showcases": {name: showcase_summary(rs) for name, rs in by_showcase.items()},
            "factors": factors}


def _percent(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.0f} %"


def _bin_label(b: dict) -> str:
    if "value" in b:
        return str(b["value"])
    return f"{b['lo']:.3g}" if b["lo"] == b["hi"] else f"{b['lo']:.3g}-{b['hi']:.3g}"


def format_table(summary: dict) -> str:
    """The summary as text: a line per showcase, then per factor its bins' success rates."""
    lines = [f"{'showcase':<14} {'trials':>6} {'success':>8} {'safe':>6} {'false succ.':>11} "
             f"{'seq. false':>10} {'errors':>6} {'max F/bound':>11} {'sim s':>8} {'wall s':>8}"]
    for name, s in summary["showcases"].items():
        ratio = "-" if s["max_true_force_ratio"] is None else f"{s['max_true_force_ratio']:.2f}"
        lines.append(f"{name:<14} {s['trials']:>6} {_percent(s['success_rate']):>8} "
                     f"{_percent(s['safe_rate']):>6} {s['false_successes']:>11} "
                     f"{s['sequencer_false_successes']:>10} {s['errors']:>6} {ratio:>11} "
                     f"{s['sim_time_s']:>8.1f} {s['wall_time_s']:>8.1f}")
    for name, s in summary["showcases"].items():
        if s.get("unsafe_peaks"):
            places = ", ".join(f"{place} {len(trials)}"
                               for place, trials in s["unsafe_peaks"].items())
            lines.append(f"{name}: unsafe trials by where the force peaked: {places}")
    for name, factors in summary["factors"].items():
        lines.append(f"{name}: success rate per factor bin (trials)")
        for factor, table in factors.items():
            bins = ", ".join(f"{_bin_label(b)}: {_percent(b['success_rate'])} ({b['trials']})"
                             for b in table["bins"])
            lines.append(f"  {factor:<17} {bins}")
    return "\n".join(lines)


def plot_success_by_factor(records: list[dict], path: Path, title: str = "") -> Path:
    """Writes ``success_by_factor.png``: per factor the trials' success (0/1, jittered) against
    the sampled value with the binned success rate, or a bar per name; atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    table = _factor_table(records)
    successes = np.array([r["verdict"]["success"] for r in records], dtype=float)
    cols = 4
    rows = max(1, math.ceil(len(table) / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 3 * rows), squeeze=False)
    jitter = np.random.default_rng(0).uniform(-0.05, 0.05, len(records))
    for ax, (name, t) in zip(axes.flat, table.items(), strict=False):
        if name in CATEGORICAL:
            bins = t["bins"]
            ax.bar([b["value"] for b in bins], [b["success_rate"] or 0.0 for b in bins],
                   color="tab:blue")
            for i, b in enumerate(bins):
                ax.text(i, 0.02, f"n={b['trials']}", ha="center", fontsize=8)
            ax.tick_params(axis="x", labelrotation=25, labelsize=8)
        else:
            x = np.asarray(t["values"], dtype=float)
            ax.scatter(x, successes + jitter, s=10, alpha=0.6, color="tab:gray",
                       label="trial (1 success, 0 failure)")
            for b in t["bins"]:
                rate = b["success_rate"] or 0.0
                ax.plot([b["lo"], b["hi"]], [rate, rate], color="tab:blue", lw=2.5,
                        marker="|", markersize=10)
            ax.plot([], [], color="tab:blue", lw=2.5, label="success rate per quartile")
        ax.set_title(name, fontsize=10)
        ax.set_ylim(-0.1, 1.1)
        ax.set_ylabel("success", fontsize=8)
        ax.grid(alpha=0.3)
    for ax in axes.flat[len(table):]:
        ax.axis("off")
    if table:
        axes.flat[0].legend(fontsize=7, loc="lower left")
    fig.suptitle(title or "success against each factor")
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=100)
    plt.close(fig)
    atomic_write_bytes(path, buffer.getvalue())
    return Path(path)
