"""``mpic-drake demo <name>``: demonstration scenarios.

``peg-in-hole``, ``snap-ethernet``, ``snap-audio``: the paper's scenarios end to end (teach,
train, execute; :mod:`mpic_drake.execution.showcases`).

``station``: the station on its own -- the arm under the 1 kHz PD + gravity compensation moves
its peg from above the board down onto the surface beside the hole and holds it there, pressing
lightly (a few newtons, read by the F/T estimator with docs/architecture.md §3's sign: f_z < 0). The run can be
watched live in Meshcat and/or written to a self-contained HTML recording.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np


def run_station_demo(duration: float = 3.0, html: str | Path | None = None,
                     live_meshcat: bool = False, tool: str = "peg",
                     press_depth: float = 0.003) -> dict:
    """Runs the station demo and returns its figures.

    Args:
        duration: simulated time (s), at least 1.5.
        html: write a self-contained Meshcat recording here (None: no file).
        live_meshcat: start Meshcat and print its URL (the run is drawn live).
        tool: "peg", "rj45" or "audio".
        press_depth: how far below the board surface the PD's target puts the TCP (m); the
            contact stops it on the surface, so the arm presses with about K * depth.

    Returns:
        Figures: final wrench estimate, F/T wrench, TCP position, real-time factor, html path.
    """
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import TrajectorySource
    from pydrake.trajectories import PiecewisePolynomial

    from mpic_drake.robot.ik import solve_tcp_ik
    from mpic_drake.station.build import load_station_config, make_station
    from mpic_drake.station.visualization import export_html, start_meshcat, start_recording

    if duration < 1.5:
        raise ValueError(f"--duration must be >= 1.5 s, got {duration}")
    meshcat = start_meshcat() if (live_meshcat or html) else None
    station = make_station(load_station_config(f"tool: {tool}"), meshcat=meshcat)
    kin = station.kinematics()
    p_E = station.feature_pose(station.feature).translation()
    beside = p_E + np.array([0.03, 0.0, 0.0])  # on the board surface, 3 cm beside the feature
    q_above = solve_tcp_ik(kin, beside + [0.0, 0.0, 0.05])
    q_press = solve_tcp_ik(kin, beside + [0.0, 0.0, -press_depth], q_seed=q_above)
    # Desired state [q_d, qdot_d]: hold, a 1 s cubic move down, hold.
    t_move = (0.2, 1.2)
    traj = PiecewisePolynomial.CubicWithContinuousSecondDerivatives(
        [0.0, t_move[0], t_move[1], duration], np.column_stack([q_above, q_above, q_press,
                                                                q_press]),
        np.zeros(7), np.zeros(7))
    builder = DiagramBuilder()
    st = builder.AddNamedSystem("station", station.diagram)
    source = builder.AddNamedSystem("desired_trajectory",
                                    TrajectorySource(traj, output_derivative_order=1))
    builder.Connect(source.get_output_port(), st.GetInputPort("desired_state"))
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    station.set_initial_state(context, q_above)
    if meshcat is not None:
        start_recording(meshcat)
    if live_meshcat:
        simulator.set_target_realtime_rate(1.0)  # watchable live
    simulator.Initialize()
    wall = time.perf_counter()
    simulator.AdvanceTo(duration)
    wall = time.perf_counter() - wall
    sc = st.GetMyContextFromRoot(context)
    figures = {
        "tool": tool,
        "wrench_estimate": st.GetOutputPort("wrench_estimate").Eval(sc).tolist(),
        "ft_wrench": st.GetOutputPort("ft_wrench").Eval(sc).tolist(),
        "tcp_position": st.GetOutputPort("tcp_pose").Eval(sc)[:3].tolist(),
        "board_surface_z": float(p_E[2]),
        "real_time_factor": duration / wall,
        "html": None,
    }
    if html:
        figures["html"] = str(export_html(meshcat, html))
    elif live_meshcat:
        meshcat.StopRecording()
        meshcat.PublishRecording()  # replayable from the Meshcat page's animation controls
    return figures


def station_figures(seconds: float = 10.0) -> dict:
    """Measures the station's figures (issue 2's closing note) and returns them.

    * FK error: the plant's TCP / link poses against the numpy DH chain, 200 random q.
    * PD steady-state error: max joint error after holding Q0 for 5 s from a 5 mrad offset.
    * Estimator errors: relative error of the F/T and observer estimates of a known wrench
      applied at the TCP (1 s hold).
    * Real-time factor of ``seconds`` of the station with the PD alone (no visualisation), with
      the F/T estimator and with the momentum observer.
    """
    from pydrake.multibody.math import SpatialForce
    from pydrake.multibody.plant import ExternallyAppliedSpatialForce
    from pydrake.systems.analysis import Simulator

    from mpic_drake.robot import panda_params as pp
    from mpic_drake.robot.panda_params import Q0_ABOVE_BOARD
    from mpic_drake.station.build import load_station_config, make_station

    out = {}
    station = make_station()
    plant, kin = station.controller_plant, station.kinematics()
    ctx = plant.CreateDefaultContext()
    qs = np.random.default_rng(0).uniform(pp.Q_MIN, pp.Q_MAX, size=(200, 7))
    X_links, X_tcp = kin.link_poses(qs), kin.tcp_pose(qs)
    err = 0.0
    for k, q in enumerate(qs):
        plant.SetPositions(ctx, q)
        for i in range(1, 9):
            X = plant.CalcRelativeTransform(ctx, plant.world_frame(),
                                            plant.GetFrameByName(f"panda_link{i}"))
            err = max(err, np.abs(X.translation() - X_links[k, i - 1, :3, 3]).max())
        X = plant.CalcRelativeTransform(ctx, plant.world_frame(), station.models.tcp_frame)
        err = max(err, np.abs(X.translation() - X_tcp[k, :3, 3]).max())
    out["fk_max_error_m"] = err

    q0 = np.array(Q0_ABOVE_BOARD)

    def run(st, T, q_init, applied=None):
        context = st.diagram.CreateDefaultContext()
        st.set_initial_state(context, q_init)
        st.diagram.GetInputPort("desired_state").FixValue(context, np.concatenate([q0, 0 * q0]))
        if applied is not None:
            st.diagram.GetInputPort("applied_spatial_force").FixValue(context, applied)
        sim = Simulator(st.diagram, context)
        sim.Initialize()
        wall = time.perf_counter()
        sim.AdvanceTo(T)
        return context, T / (time.perf_counter() - wall)

    # run() simulates from a new context each time, so the default station serves every run.
    context, _ = run(station, 5.0, q0 + 0.005 * (-1.0) ** np.arange(7))
    q = station.diagram.GetOutputPort("robot_state").Eval(context)[:7]
    out["pd_steady_state_error_rad"] = float(np.abs(q - q0).max())

    F_env = np.array([3.0, -2.0, 8.0, 0.10, 0.20, -0.05])  # environment on tool, at the TCP
    for kind in ("ft_sensor", "momentum_observer"):
        st = make_station(load_station_config(f"estimator: {{kind: {kind}}}"))
        force = ExternallyAppliedSpatialForce()
        force.body_index = st.models.tool_body.index()
        force.p_BoBq_B = st.models.tcp_frame.GetFixedPoseInBodyFrame().translation()
        force.F_Bq_W = SpatialForce(F_env[3:], F_env[:3])
        context, _ = run(st, 1.0, q0, [force])
        w = st.diagram.GetOutputPort("wrench_estimate").Eval(context)
        out[f"{kind}_force_rel_error"] = float(
            np.linalg.norm(w[:3] + F_env[:3]) / np.linalg.norm(F_env[:3]))
        out[f"{kind}_torque_rel_error"] = float(
            np.linalg.norm(w[3:] + F_env[3:]) / np.linalg.norm(F_env[3:]))

    _, rtf = run(station, seconds, q0)
    out[f"real_time_factor_{seconds:g}s_ft_sensor"] = rtf
    _, rtf = run(make_station(load_station_config("estimator: {kind: momentum_observer}")), seconds, q0)
    out[f"real_time_factor_{seconds:g}s_observer"] = rtf
    return out


def _station_main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(
        prog="mpic-drake demo station",
        description="The arm holds its tool pressing lightly on the task board (PD + gravity "
                    "compensation at 1 kHz); optional Meshcat recording to HTML.")
    parser.add_argument("--html", help="write a self-contained Meshcat recording (HTML) here")
    parser.add_argument("--duration", type=float, default=3.0, help="simulated seconds (3)")
    parser.add_argument("--meshcat", action="store_true", help="show the run live in Meshcat")
    parser.add_argument("--tool", default="peg", choices=["peg", "rj45", "audio"])
    parser.add_argument("--figures", action="store_true",
                        help="instead, measure and print the station's figures (FK error, PD "
                             "steady-state error, estimator errors, real-time factor)")
    args = parser.parse_args(argv)
    if args.figures:
        for name, value in station_figures().items():
            print(f"{name:<36} {value:.3g}")
        return 0
    try:
        fig = run_station_demo(args.duration, args.html, args.meshcat, args.tool)
    except ValueError as e:
        print(f"mpic-drake demo station: {e}")
        return 2
    w = fig["wrench_estimate"]
    print(f"tool {fig['tool']}: TCP at z = {fig['tcp_position'][2]:.4f} m "
          f"(board surface {fig['board_surface_z']:.4f} m)")
    print(f"wrench estimate [N, N m]: f = ({w[0]:.2f}, {w[1]:.2f}, {w[2]:.2f}), "
          f"m = ({w[3]:.3f}, {w[4]:.3f}, {w[5]:.3f})  (pressing down: f_z < 0)")
    print(f"real-time factor {fig['real_time_factor']:.2f}")
    if fig["html"]:
        print(f"recording written to {fig['html']}")
    if args.meshcat and sys.stdin.isatty():
        input("The recording is published in Meshcat; press Enter to quit. ")
    return 0


def showcase_main(name: str, argv: list[str]) -> int:
    """``mpic-drake demo <showcase> [options]``."""
    from mpic_drake.cli.run import add_run_arguments, options_from_args
    from mpic_drake.execution.report import print_summary
    from mpic_drake.execution.showcases import run_showcase

    parser = argparse.ArgumentParser(
        prog=f"mpic-drake demo {name}",
        description=f"The paper's {name} scenario end to end: teach in simulation (or --demo), "
                    "train DMPs, execute with MPIC-PF, report.")
    parser.add_argument("--demo", type=Path, default=None, metavar="FILE",
                        help="a recorded demonstration (.npz or .csv) instead of teaching one")
    add_run_arguments(parser)
    args = parser.parse_args(argv)
    options = options_from_args(args, name)
    try:
        report, _, _ = run_showcase(name, options, args.demo, teach_seed=args.seed)
    except (ValueError, FileNotFoundError) as e:
        print(f"mpic-drake demo {name}: error: {e}", file=sys.stderr)
        return 2
    print_summary(report)
    for what, path in (("report", options.report), ("plots", options.plots_dir),
                       ("recording", options.html)):
        if path is not None:
            print(f"  {what}: {path}")
    return 0 if report["success"] else 1


def _scenario(name: str):
    def run(argv: list[str]) -> int:
        return showcase_main(name, argv)

    return run


DEMOS = {
    "peg-in-hole": (_scenario("peg-in-hole"),
                    "peg-in-hole with spatial scaling and an elbow bound (paper §III-B)"),
    "snap-ethernet": (_scenario("snap-ethernet"), "snap assembly of an RJ45 plug (§III-A)"),
    "snap-audio": (_scenario("snap-audio"), "snap assembly of a 3.5 mm audio plug (§III-A)"),
    "station": (_station_main, "the station alone: hold a pose pressing on the board"),
}


def main(argv: list[str]) -> int:
    """Entry point of ``mpic-drake demo``."""
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in DEMOS:
        print("usage: mpic-drake demo <name> [options]\n\ndemos:")
        for name, (_, text) in DEMOS.items():
            print(f"  {name:<14} {text}")
        return 0 if argv and argv[0] in ("-h", "--help") else 2
    return DEMOS[argv[0]][0](argv[1:])
