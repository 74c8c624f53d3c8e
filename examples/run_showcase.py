"""Teach, train and execute a paper scenario from a script, then move the workpiece.

    python examples/run_showcase.py     # peg-in-hole, demonstrated goal and moved 10 cm (+y)
    python examples/run_showcase.py snap-audio

The same steps as ``mpic-drake demo``, spelled out with the library's pieces: a simulated
kinesthetic demonstration, its segments, the MPs' DMPs, and the closed-loop execution Diagram
(station + DmpReference + TaskSequencer + MpicPfController), once as demonstrated and once with
the workpiece moved (spatial scaling of the DMPs, paper §III-B; no new demonstration).
"""

import sys
from pathlib import Path

from mpic_drake.execution.closed_loop import RunOptions
from mpic_drake.execution.report import print_summary
from mpic_drake.execution.run import run_trained
from mpic_drake.execution.showcases import SHOWCASES, demo_trace
from mpic_drake.station.build import StationConfig
from mpic_drake.task.schema import load_task
from mpic_drake.task.skills import task_path
from mpic_drake.teaching.session import teach
from mpic_drake.training import choose_segments, num_segments, train_task


def main(name: str = "peg-in-hole") -> None:
    spec = SHOWCASES[name]
    task = load_task(task_path(spec.task_file))
    demo = teach(name, seed=0)  # the simulated worker; or teaching.demo_file.load("log.csv")
    segments, how = choose_segments(demo, num_segments(task))
    dmps = train_task(demo, task, segments)  # one MpDmps per MP, eqs. (4)-(6)
    print(f"{name}: {demo.duration:.1f} s demonstration, segments from {how}")
    for offset in ((0.0, 0.0, 0.0), (0.0, 0.1, 0.0)):
        out = Path("out") / f"{name}_{offset[1]:+.2f}"
        options = RunOptions(goal_offset=offset, plots_dir=out, report=out / "report.json",
                             title=name)
        report, log, loop = run_trained(task, dmps, StationConfig(tool=spec.tool), options,
                                        run_name=name,
                                        insertion_target_m=spec.insertion_target(),
                                        demo_trace=demo_trace(task, segments))
        print_summary(report)


if __name__ == "__main__":
    main(*sys.argv[1:2])
