"""Bring your own demonstration: import a CSV log of a real robot, check it, segment it, train.

    python examples/teach_import_csv.py LOG.csv --task TASK.yaml --out DIR [--wrench-sign -1]
        [--tool rj45] [--logged-frame {tcp,flange,hand-tcp}]

The CSV needs one header row with the columns

    t, q1..q7, v1..v7, x, y, z, qw, qx, qy, qz, fx, fy, fz, mx, my, mz

(SI units, TCP pose in the robot's base frame, the wrench the robot exerts on the environment at
the TCP in base axes -- pressing down reads f_z < 0; pass ``--wrench-sign -1`` for a log of the
wrench acting on the robot). Lines starting with ``#`` before the header may carry metadata as
``# key: value``. Without a LOG argument the script writes a small synthetic log first, so it
runs as is.

The import checks (``mpic_drake.teaching.import_checks.check_recording``) compare the pose with
FK(q) of the tool's TCP, and the wrench's sign with the contact. A log of the flange's pose, or of
the Franka Hand's TCP (libfranka's ``O_T_EE``), is mapped to the tool's TCP first with
``--logged-frame flange`` or ``hand-tcp`` (``tcp_from_flange``).

It prints the events the automatic segmentation finds (contact onset/loss, force peaks), the
suggested boundaries, and then trains the task on the automatic segments and writes it, as
``mpic-drake train LOG.csv --task TASK.yaml --out DIR --auto`` does (``mpic-drake run`` executes
the result).
"""

from __future__ import annotations

import argparse
import tempfile
from importlib import resources
from pathlib import Path

import numpy as np

from mpic_drake.robot.kinematics import PandaKinematics
from mpic_drake.robot.panda_params import Q0_ABOVE_BOARD
from mpic_drake.task.load import load_task
from mpic_drake.teaching.csv_log import read_csv, save_csv
from mpic_drake.teaching.import_checks import (
    FRANKA_HAND_TCP,
    check_recording,
    pose_vectors,
    tcp_from_flange,
    tool_in_flange,
)
from mpic_drake.teaching.recording import Demonstration, DemonstrationError
from mpic_drake.teaching.segmentation import detect_events, suggest_boundaries
from mpic_drake.training import choose_segments, num_segments, train_task, write_trained_task


def synthetic_log(path: Path) -> Path:
    """Writes a 4 s log: a minimum-jerk joint move down towards the socket, then a push rising
    to 16 N; the pose is FK(q) of the RJ45 plug's TCP, as a robot's own log would have it."""
    t = np.arange(0.0, 4.0, 0.001)  # 1 kHz, as libfranka logs
    tau = np.clip(t / 2.0, 0.0, 1.0)
    blend = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
    q0 = np.array(Q0_ABOVE_BOARD)
    q = q0 + np.outer(blend, [0.15, 0.1, -0.1, 0.15, 0.05, -0.05, 0.2])
    X_WT = PandaKinematics(tool_in_flange("rj45")).tcp_pose(q)
    wrench = np.random.default_rng(0).normal(scale=0.1, size=(len(t), 6))
    wrench[:, 2] -= np.clip(t - 2.2, 0.0, None) * 9.0
    demo = Demonstration(t=t, q=q, v=np.gradient(q, t, axis=0), tcp_pose=pose_vectors(X_WT),
                         wrench=wrench, metadata={"robot": "panda", "tool": "rj45",
                                                  "scenario": "synthetic log", "seed": 0})
    return save_csv(demo, path)


def import_log(log: Path, wrench_sign: float, tool: str | None, logged_frame: str):
    """Reads the log, maps its pose to the tool's TCP, and runs the import checks (it exits
    with the checks' message on an error and prints their warnings)."""
    demo = read_csv(log, wrench_sign=wrench_sign, metadata={"tool": tool} if tool else None)
    if logged_frame != "tcp":
        X_FL = FRANKA_HAND_TCP if logged_frame == "hand-tcp" else None
        pose = tcp_from_flange(demo.tcp_pose, demo.metadata["tool"], X_FL=X_FL)
        demo = Demonstration(demo.t, demo.q, demo.v, pose, demo.wrench, demo.metadata,
                             demo.channels)
    try:
        for warning in check_recording(demo, source=str(log)):
            print(warning)
    except DemonstrationError as e:
        raise SystemExit(str(e)) from None
    return demo


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("log", type=Path, nargs="?", default=None, help="CSV log")
    parser.add_argument("--task", type=Path,
                        default=Path(str(resources.files("mpic_drake.task.tasks")))
                        / "snap_ethernet.yaml")
    parser.add_argument("--out", type=Path, default=Path("trained_from_csv"))
    parser.add_argument("--wrench-sign", type=float, default=1.0, choices=(1.0, -1.0))
    parser.add_argument("--tool", default=None, help="the tool (default: the log's '# tool:')")
    parser.add_argument("--logged-frame", choices=("tcp", "flange", "hand-tcp"), default="tcp",
                        help="the frame whose pose the log holds")
    args = parser.parse_args()
    log = args.log or synthetic_log(Path(tempfile.mkdtemp()) / "log.csv")
    demo = import_log(log, args.wrench_sign, args.tool, args.logged_frame)
    print(f"{log}: {demo.num_samples} samples over {demo.duration:.2f} s "
          f"({demo.metadata['sample_rate_hz']:.0f} Hz)")
    for e in detect_events(demo):
        print(f"  {e.kind:<14} at {e.t - demo.t[0]:.3f} s, |f| = {e.force:.1f} N")
    print(f"  suggested boundaries: {[round(b, 3) for b in suggest_boundaries(demo)]}")
    task = load_task(args.task)
    segments, how = choose_segments(demo, num_segments(task), auto=True)
    dmps = train_task(demo, task, segments)  # one MpDmps per MP, eqs. (4)-(6)
    files = write_trained_task(args.out, task.name or args.task.stem, task, demo, dmps,
                               segments, how, source=str(log))
    for i, s in enumerate(segments):
        print(f"  segment {i} '{s.name}': [{s.t_start:.3f}, {s.t_end:.3f}] s")
    print(f"trained {task.num_mps()} MPs ({how}); wrote {files.task}")


if __name__ == "__main__":
    main()
