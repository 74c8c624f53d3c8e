"""The paper's kinds of plots for one run (Figs. 3-8), written as PNG files.

* positions over progress with the demonstration, the DMP reference and the measurement
  (Figs. 3 and 6);
* forces over progress with the force-controlled spans shaded (Figs. 4 and 7), the estimate
  the controller saw and, in simulation, the plant's true contact force (its 10 ms peaks);
* path dynamics ``s, sdot, sddot`` over time (Fig. 5);
* the elbow's z over time with its bound (Fig. 8);
* the MPC's solve time per step.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from mpic_drake.execution.run_log import RunLog
from mpic_drake.files import atomic_write_bytes
from mpic_drake.messages import MpWindow, PathReference

_DEMO = dict(color="tab:red", lw=1.2, label="demonstration")
_REF = dict(color="tab:blue", ls="--", lw=1.2, label="reference (DMP)")
_MEAS = dict(color="navy", lw=1.4, label="measured")
_TRUE = dict(color="tab:orange", lw=0.8, alpha=0.8, label="true (plant, 10 ms peaks)")


@dataclass
class DemoTrace:
    """A demonstration mapped onto the task's global progress (for plotting).

    Attributes:
        s: (K,) global progress of each sample.
        p: (K, 3) TCP position.
        wrench: (K, 6) wrench (docs/architecture.md §3 convention).
    """

    s: np.ndarray
    p: np.ndarray
    wrench: np.ndarray


def _shade_force_spans(ax, window: MpWindow | None, axis: int) -> None:
    if window is None:
        return
    for mp in window.mps:
        if mp.force_axes[axis]:
            ax.axvspan(mp.s_start, mp.s_end, color="0.85", zorder=0)


def _mp_boundaries(ax, window: MpWindow | None) -> None:
    if window is None:
        return
    for b in window.boundaries[1:-1]:
        ax.axvline(b, color="0.6", lw=0.6, ls=":")


def plot_run(log: RunLog, out_dir, *, title: str, reference: PathReference | None = None,
             window: MpWindow | None = None, demo: DemoTrace | None = None,
             elbow_z_limit: float | None = None) -> list[Path]:
    """Writes the run's plots into ``out_dir`` and returns their paths.

    Args:
        log: the recorded run.
        out_dir: folder for the PNG files (created).
        title: figure title prefix (the run's name).
        reference: the path reference the run tracked (drawn over progress).
        window: the MP window (spans, force-controlled axes).
        demo: the demonstration on the global progress axis.
        elbow_z_limit: the elbow bound, if one was active.

    Returns:
        The list of files written.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = []
    # Over progress, only the samples of the task's own MPs (a reaction has its own progress).
    s_meas = np.where(log.nominal(), log.progress[:, 0], np.nan)
    s_grid = np.linspace(0.0, 1.0, 600)
    ref = reference.evaluate(s_grid) if reference is not None else None

    # Positions over progress (Figs. 3, 6) and forces over progress (Figs. 4, 7).
    demo_p = demo_w = ref_p = ref_w = None
    if demo is not None:
        demo_p, demo_w = (demo.s, demo.p), (demo.s, demo.wrench)
    if ref is not None:
        ref_p = (np.where(ref.has_pose, s_grid, np.nan), ref.p)
        ref_w = (np.where(ref.has_wrench, s_grid, np.nan), ref.wrench)
    files.append(_over_progress(
        out / "positions.png", f"{title}: TCP position", "$t_{}$ [m]", "progress $s$",
        (s_meas, log.tcp_pose), ref_p, demo_p, window, shade_force=False))
    files.append(_over_progress(
        out / "forces.png", f"{title}: interaction force", "$F_{}$ [N]",
        "progress $s$ (grey: force-controlled)", (s_meas, log.wrench), ref_w, demo_w, window,
        shade_force=True, truth=(s_meas, log.true_wrench) if log.has_true_force() else None))

    # Path dynamics (Fig. 5), elbow height (Fig. 8), solve time per step: over time.
    ok = log.solve_ms > 0
    files.append(_over_time(
        out / "path_dynamics.png", f"{title}: path dynamics", None,
        [(log.t, log.progress[:, 0], {"color": "tab:blue", "label": "$s$"}),
         (log.t, log.progress[:, 1], {"color": "tab:red", "label": r"$\dot s$ [1/s]"}),
         (log.t, log.progress[:, 2], {"color": "tab:green", "label": r"$\ddot s$ [1/s$^2$]"})]))
    files.append(_over_time(
        out / "elbow_z.png", f"{title}: elbow height", "[m]",
        [(log.t, log.elbow[:, 2], {"color": "tab:green", "ls": "--",
                                   "label": "elbow $t_{z,e}$"})],
        hline=None if elbow_z_limit is None else (elbow_z_limit, "bound")))
    files.append(_over_time(
        out / "solve_time.png", f"{title}: MPC solve time per step", "solve time [ms]",
        [(log.t[ok], log.solve_ms[ok], {"ls": "none", "marker": ".", "ms": 2,
                                        "color": "tab:purple"})],
        hline=(10.0, "10 ms cycle"), height=3.0))
    return files


def _over_time(path: Path, title: str, ylabel: str | None, series, hline=None,
               height: float = 3.5) -> Path:
    """One panel over time; ``series`` are (t, y, plot kwargs), ``hline`` (value, label)."""
    fig, ax = plt.subplots(figsize=(7, height))
    for t, y, style in series:
        ax.plot(t, y, **style)
    if hline is not None:
        ax.axhline(hline[0], color="k", ls="--", lw=1, label=hline[1])
    ax.set_xlabel("time [s]")
    if ylabel:
        ax.set_ylabel(ylabel)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    ax.set_title(title)
    fig.tight_layout()
    return _save(fig, path)


def _over_progress(path: Path, title: str, ylabel: str, xlabel: str, measured, reference,
                   demo, window: MpWindow | None, shade_force: bool, truth=None) -> Path:
    """Three stacked x, y, z panels over progress; each series is (s (K,), values (K, >=3))."""
    fig, axes = plt.subplots(3, 1, figsize=(7, 7), sharex=True)
    for k, name in enumerate("xyz"):
        ax = axes[k]
        if shade_force:
            _shade_force_spans(ax, window, k)
        for series, style in ((demo, _DEMO), (reference, _REF), (truth, _TRUE),
                              (measured, _MEAS)):
            if series is not None:
                ax.plot(series[0], series[1][:, k], **style)
        _mp_boundaries(ax, window)
        ax.set_ylabel(ylabel.format(name))
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    axes[-1].set_xlabel(xlabel)
    fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)


def _save(fig, path: Path) -> Path:
    """Writes ``fig`` as a PNG to ``path`` atomically (rendered to memory, then written beside
    the target and renamed) and closes it."""
    buffer = io.BytesIO()
    try:
        fig.savefig(buffer, format="png", dpi=110)
    finally:
        plt.close(fig)
    atomic_write_bytes(path, buffer.getvalue())
    return path
