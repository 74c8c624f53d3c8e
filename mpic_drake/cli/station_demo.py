"""The station on its own (``mpic-drake demo station``): a press on the board, and its figures.

:func:`run_station_demo`: the arm under the 1 kHz PD + gravity compensation moves its tool from
above the board down onto the surface beside the feature and holds it there, pressing lightly (a
few newtons, read by the F/T estimator with docs/architecture.md §3's sign: f_z < 0); it can be
watched live in Meshcat and/or written to a self-contained HTML recording.

:func:`station_figures`: the station's accuracy and speed figures (``--figures``).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np


def _press_trajectory(station, press_depth: float, duration: float):
    """Hold above the board, a 1 s cubic move down to ``press_depth`` under its surface, hold.

    Returns:
        (the desired-state trajectory [q_d, qdot_d], q above, the board surface point).
    """
    from pydrake.trajectories import PiecewisePolynomial

    from mpic_drake.robot.ik import solve_tcp_ik

    kin = station.kinematics()
    p_E = station.feature_pose(station.feature).translation()
    beside = p_E + np.array([0.03, 0.0, 0.0])  # on the board surface, 3 cm beside the feature
    q_above = solve_tcp_ik(kin, beside + [0.0, 0.0, 0.05])
    q_press = solve_tcp_ik(kin, beside + [0.0, 0.0, -press_depth], q_seed=q_above)
    t_move = (0.2, 1.2)
    traj = PiecewisePolynomial.CubicWithContinuousSecondDerivatives(
        [0.0, t_move[0], t_move[1], duration],
        np.column_stack([q_above, q_above, q_press, q_press]), np.zeros(7), np.zeros(7))
    return traj, q_above, p_E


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

    from mpic_drake.station.build import load_station_config, make_station
    from mpic_drake.station.visualization import export_html, start_meshcat, start_recording

    if duration < 1.5:
        raise ValueError(f"--duration must be >= 1.5 s, got {duration}")
    meshcat = start_meshcat() if (live_meshcat or html) else None
    station = make_station(load_station_config(f"tool: {tool}"), meshcat=meshcat)
    traj, q_above, p_E = _press_trajectory(station, press_depth, duration)
    builder = DiagramBuilder()
    st = builder.AddNamedSystem("station", station.diagram)
    source = builder.AddNamedSystem("desired_trajectory",
                                    TrajectorySource(traj, output_derivative_order=1))
    builder.Connect(source.get_output_port(), st.GetInputPort("desired_state"))
    simulator = Simulator(builder.Build())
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


def _fk_error(station) -> float:
    """Largest distance (m) of the plant's link and TCP origins from the DH chain's, 200 q."""
    from mpic_drake.robot import panda_params as pp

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
    return err


def _hold(station, q_hold, T: float, q_init, applied=None):
    """Simulates ``station`` holding ``q_hold`` for ``T`` s from ``q_init`` in a new context.

    Returns:
        (the station's context at the end, the real-time factor).
    """
    from pydrake.systems.analysis import Simulator

    context = station.diagram.CreateDefaultContext()
    station.set_initial_state(context, q_init)
    station.diagram.GetInputPort("desired_state").FixValue(
        context, np.concatenate([q_hold, 0 * q_hold]))
    if applied is not None:
        station.diagram.GetInputPort("applied_spatial_force").FixValue(context, applied)
    sim = Simulator(station.diagram, context)
    sim.Initialize()
    wall = time.perf_counter()
    sim.AdvanceTo(T)
    return context, T / (time.perf_counter() - wall)


def _estimator_errors(kind: str, q0) -> dict:
    """Relative errors of an estimator's force and torque for a known wrench at the TCP (1 s)."""
    from pydrake.multibody.math import SpatialForce
    from pydrake.multibody.plant import ExternallyAppliedSpatialForce

    from mpic_drake.station.build import load_station_config, make_station

    F_env = np.array([3.0, -2.0, 8.0, 0.10, 0.20, -0.05])  # environment on tool, at the TCP
    st = make_station(load_station_config(f"estimator: {{kind: {kind}}}"))
    force = ExternallyAppliedSpatialForce()
    force.body_index = st.models.tool_body.index()
    force.p_BoBq_B = st.models.tcp_frame.GetFixedPoseInBodyFrame().translation()
    force.F_Bq_W = SpatialForce(F_env[3:], F_env[:3])
    context, _ = _hold(st, q0, 1.0, q0, [force])
    w = st.diagram.GetOutputPort("wrench_estimate").Eval(context)
    return {f"{kind}_force_rel_error":
            float(np.linalg.norm(w[:3] + F_env[:3]) / np.linalg.norm(F_env[:3])),
            f"{kind}_torque_rel_error":
            float(np.linalg.norm(w[3:] + F_env[3:]) / np.linalg.norm(F_env[3:]))}


def station_figures(seconds: float = 10.0) -> dict:
    """Measures the station's figures and returns them.

    * FK error: the plant's TCP / link poses against the numpy DH chain, 200 random q.
    * PD steady-state error: max joint error after holding Q0 for 5 s from a 5 mrad offset.
    * Estimator errors: relative error of the F/T and observer estimates of a known wrench
      applied at the TCP (1 s hold).
    * Real-time factor of ``seconds`` of the station with the PD alone (no visualisation), with
      the F/T estimator and with the momentum observer.
    """
    from mpic_drake.robot.panda_params import Q0_ABOVE_BOARD
    from mpic_drake.station.build import load_station_config, make_station

    station = make_station()
    out = {"fk_max_error_m": _fk_error(station)}
    q0 = np.array(Q0_ABOVE_BOARD)
    # _hold simulates from a new context each time, so the default station serves every run.
    context, _ = _hold(station, q0, 5.0, q0 + 0.005 * (-1.0) ** np.arange(7))
    q = station.diagram.GetOutputPort("robot_state").Eval(context)[:7]
    out["pd_steady_state_error_rad"] = float(np.abs(q - q0).max())
    for kind in ("ft_sensor", "momentum_observer"):
        out.update(_estimator_errors(kind, q0))
    _, out[f"real_time_factor_{seconds:g}s_ft_sensor"] = _hold(station, q0, seconds, q0)
    observer = make_station(load_station_config("estimator: {kind: momentum_observer}"))
    _, out[f"real_time_factor_{seconds:g}s_observer"] = _hold(observer, q0, seconds, q0)
    return out
