"""Teach, train and execute a paper scenario from a script, then move the workpiece.

    python examples/run_showcase.py     # peg-in-hole, demonstrated goal and moved 10 cm (+y)
    python examples/run_showcase.py snap-audio [--max-time S] [--out DIR]

The same steps as ``mpic-drake demo``, spelled out with the library's pieces: a simulated
kinesthetic demonstration, its segments, the MPs' DMPs, and the closed-loop execution Diagram
(station + DmpReference + TaskSequencer + MpicPfController), once as demonstrated and once with
the workpiece moved (spatial scaling of the DMPs, paper §III-B; no new demonstration).
"""

import argparse
from pathlib import Path

from mpic_drake.execution.closed_loop import RunOptions
from mpic_drake.execution.report import print_summary
from mpic_drake.execution.run import run_trained
from mpic_drake.execution.showcases import SHOWCASES, demo_trace
from mpic_drake.station.config import StationConfig
from mpic_drake.task.load import load_task
from mpic_drake.task.skills import task_path
from mpic_drake.teaching.session import teach
from mpic_drake.training import choose_segments, num_segments, train_task


def main(name: str = "peg-in-hole", max_time: float | None = None, out_dir: str = "out") -> None:
    spec = SHOWCASES[name]
    task = load_task(task_path(spec.task_file))
    demo = teach(name, seed=0)  # the simulated worker; or teaching.recording.load("log.csv")
    segments, how = choose_segments(demo, num_segments(task))
    dmps = train_task(demo, task, segments)  # one MpDmps per MP, eqs. (4)-(6)
    print(f"{name}: {demo.duration:.1f} s demonstration, segments from {how}")
    for offset in ((0.0, 0.0, 0.0), (0.0, 0.1, 0.0)):
        out = Path(out_dir) / f"{name}_{offset[1]:+.2f}"
        options = RunOptions(goal_offset=offset, plots_dir=out, report=out / "report.json",
                             title=name, max_sim_time=max_time)
        report, log, loop = run_trained(task, dmps, StationConfig(tool=spec.tool), options,
                                        run_name=name,
                                        insertion_target_m=spec.insertion_target(),
                                        demo_trace=demo_trace(task, segments))
        print_summary(report)


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("name", nargs="?", default="peg-in-hole", choices=list(SHOWCASES))
    parser.add_argument("--max-time", type=float, default=None,
                        help="simulated time limit per run (s; default: the task's)")
    parser.add_argument("--out", default="out", help="folder of the plots and reports")
    args = parser.parse_args()
    main(args.name, args.max_time, args.out)
