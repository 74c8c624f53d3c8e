"""Reproduces the peg-in-hole figures of paper §III-B: spatial scaling (Fig. 6) and the elbow
constraint (Fig. 8), from one simulated demonstration.

    python examples/paper_figures.py [OUT_DIR] [ELBOW_Z_MAX]

Runs the peg-in-hole task four times on the same demonstration: as demonstrated, with the hole
moved 10 cm to either side (no new demonstration: the DMPs are translated), and moved +10 cm with
the paper's upper bound on the elbow's z (0.55 m by default) in every demonstrated MP (the
generated move to the demonstration's start brings the elbow under it). Writes
``fig6_scaling.png`` (TCP x-y path and y over progress of the three unconstrained runs, with the
demonstration) and ``fig8_elbow.png`` (the elbow's z of the moved run with and without the
bound), and prints each run's summary.
"""

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from mpic_drake.execution.closed_loop import RunOptions
from mpic_drake.execution.planning import first_demonstrated_mp
from mpic_drake.execution.report import print_summary
from mpic_drake.execution.run import run_trained
from mpic_drake.execution.showcases import SHOWCASES, demo_trace
from mpic_drake.station.config import StationConfig
from mpic_drake.task.load import load_task
from mpic_drake.task.skills import task_path
from mpic_drake.teaching.session import teach
from mpic_drake.training import choose_segments, num_segments, train_task


def _finish(fig, axes, path: Path) -> None:
    """Grid and legend on every axis, then the figure written to ``path`` and closed."""
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(out_dir: str = "out/paper_figures", elbow_z_max: float = 0.55) -> None:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    spec = SHOWCASES["peg-in-hole"]
    task = load_task(task_path(spec.task_file))
    demo = teach("peg-in-hole", seed=0)
    segments, _ = choose_segments(demo, num_segments(task))
    dmps = train_task(demo, task, segments)
    trace = demo_trace(task, segments)
    runs = {}
    for label, offset, bound in (("demonstrated goal", (0, 0, 0), None),
                                 ("moved +10 cm (y)", (0, 0.1, 0), None),
                                 ("moved -10 cm (y)", (0, -0.1, 0), None),
                                 ("moved +10 cm, elbow bound", (0, 0.1, 0), elbow_z_max)):
        options = RunOptions(goal_offset=offset, elbow_z_max=bound, progress_bar=False,
                             title=f"peg-in-hole, {label}")
        report, log, _ = run_trained(task, dmps, StationConfig(tool=spec.tool), options,
                                     run_name="peg-in-hole",
                                     insertion_target_m=spec.insertion_target(),
                                     demo_trace=trace)
        print(f"--- {label}")
        print_summary(report)
        runs[label] = (report, log)

    # Fig. 6: the scaled paths.
    fig, (ax_xy, ax_y) = plt.subplots(1, 2, figsize=(11, 4.2))
    ax_xy.plot(trace.p[:, 1], trace.p[:, 0], color="tab:red", lw=2, label="demonstration")
    for (label, (_, log)), color in zip(list(runs.items())[:3],
                                        ("navy", "tab:blue", "tab:cyan"), strict=True):
        nominal = log.nominal()
        ax_xy.plot(log.tcp_pose[nominal, 1], log.tcp_pose[nominal, 0], color=color, label=label)
        ax_y.plot(log.progress[nominal, 0], log.tcp_pose[nominal, 1], color=color, label=label)
    ax_y.plot(trace.s, trace.p[:, 1], color="tab:red", lw=2, label="demonstration")
    ax_xy.set_xlabel("$t_y$ [m]")
    ax_xy.set_ylabel("$t_x$ [m]")
    ax_xy.set_aspect("equal", adjustable="datalim")
    ax_y.set_xlabel("progress $s$")
    ax_y.set_ylabel("$t_y$ [m]")
    fig.suptitle("peg-in-hole: spatial scaling without a new demonstration (cf. paper Fig. 6)")
    _finish(fig, (ax_xy, ax_y), out / "fig6_scaling.png")

    # Fig. 8: the elbow with and without its bound.
    fig, ax = plt.subplots(figsize=(7, 3.8))
    for label, style in (("moved +10 cm (y)", {"color": "0.5"}),
                         ("moved +10 cm, elbow bound", {"color": "tab:green", "ls": "--"})):
        _, log = runs[label]
        ax.plot(log.t, log.elbow[:, 2], label=label, **style)
    ax.axhline(elbow_z_max, color="k", ls="--", lw=1, label=f"bound {elbow_z_max} m")
    # The bound applies from the first demonstrated MP on (the generated move to its start
    # brings the elbow under it).
    _, log = runs["moved +10 cm, elbow bound"]
    t_bound = log.t[np.argmax(log.active_mp >= first_demonstrated_mp(task))]
    ax.axvspan(0.0, t_bound, color="0.9", label="move to the start (no bound)")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("elbow $t_{z,e}$ [m]")
    ax.set_title("peg-in-hole: elbow height with its MP constraint (cf. paper Fig. 8)")
    _finish(fig, (ax,), out / "fig8_elbow.png")
    print(f"wrote {out / 'fig6_scaling.png'}, {out / 'fig8_elbow.png'}")


if __name__ == "__main__":
    args = sys.argv[1:]
    main(*(args[:1] or []), *([float(args[1])] if len(args) > 1 else []))
