"""``mpic-drake bench mpc``: solve-time benchmark of the MPIC-PF backends (never run by tests).

The standard problem (:func:`mpic_drake.mpc.problems.standard_sequence`): from the Panda's home
pose a free Cartesian motion sideways, an approach to a horizontal plane and a hybrid slide on it
pressing with -5 N, with an elbow height bound that becomes active on the way. The plant is the
MPC's own §4.3 model (:class:`~mpic_drake.mpc.model_plant.ModelPlant`, contact plane of
1e4 N/m), so the figures measure the controller, not a MultibodyPlant. Each backend runs the
real :class:`~mpic_drake.mpc.controller.MpicPfController` in a Drake Diagram; ``solve_ms`` is the
controller's own measurement of its solve (linearisation, QP data, solver), per 10 ms step.

``--horizon N`` (repeatable) times the same problem with N shooting intervals over
T = N x 12.5 ms (the default N = 40, T = 0.5 s), to see how a backend's cost grows with N.

Every ``--check-every`` steps the cycle's problem is also solved to convergence (Gauss-Newton
SQP with a tight OSQP, ``psi`` frozen as in the cycle) and the backend's plan cost is compared
with the converged one: ``cost_gap`` = (cost - cost_converged) / cost_converged.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import sys
import time

import numpy as np
from pydrake.systems.analysis import Simulator

from mpic_drake.execution.run_log import percentile_summary
from mpic_drake.mpc import peer
from mpic_drake.mpc.backends import BACKENDS
from mpic_drake.mpc.controller import MpicPfController
from mpic_drake.mpc.cost import plan_cost
from mpic_drake.mpc.linearize import MpcProblem
from mpic_drake.mpc.model_plant import ModelPlant, PlaneContact, fixed_reference_loop
from mpic_drake.mpc.ocp import IS, OcpConfig
from mpic_drake.mpc.osqp_workspace import OsqpQpSolver, OsqpSettings
from mpic_drake.mpc.peer import NoisyModelPlant, PeerProblem
from mpic_drake.mpc.problems import standard_sequence, tcp_pose
from mpic_drake.mpc.sqp import SqpSolver
from mpic_drake.robot.kinematics import PandaKinematics

# TCP 10 cm beyond the flange, like a tool.
X_FT = np.eye(4)
X_FT[2, 3] = 0.10
# Start: TCP 0.6 m in front of the base, 0.21 m high, tool pointing down; elbow at 0.61 m.
Q_START = np.array([0.0, 0.3, 0.0, -2.0, 0.0, 2.3, np.pi / 4])
Z_PLANE_BELOW = 0.08  # the plane lies this far below the start TCP
ELBOW_Z_MAX = 0.63  # the free path lifts the elbow from 0.61 m to 0.637 m (measured)
KNOT_INTERVAL = 0.0125  # s: the default horizon's T / N (0.5 s / 40), kept for --horizon


def standard_loop(backend: str = "rti", **solver_options):
    """The benchmark's closed loop: the standard problem on the §4.3 model plant.

    Args:
        backend: the controller's backend.
        **solver_options: passed to :class:`~mpic_drake.mpc.controller.MpicPfController`.

    Returns:
        (diagram, plant, controller, reference, window), see
        :func:`~mpic_drake.mpc.model_plant.fixed_reference_loop`.
    """
    kin = PandaKinematics(X_FT)
    q0 = Q_START.copy()
    p0, _ = tcp_pose(kin, q0)
    z_plane = p0[2] - Z_PLANE_BELOW
    ref, win, _ = standard_sequence(kin, q0, z_plane, f_z=-5.0, elbow_z_max=ELBOW_Z_MAX)
    diagram, plant, ctrl = fixed_reference_loop(
        ModelPlant(kin, q0, PlaneContact(z_plane, 1e4)),
        MpicPfController(kin, backend=backend, **solver_options), ref, win)
    return diagram, plant, ctrl, ref, win


def peer_loop(backend: str = "rti", **solver_options):
    """The peer problem's closed loop (docs/peer_problem.md): the MPC on the noisy model plant.

    Returns:
        (diagram, plant, controller, problem).
    """
    problem = PeerProblem()
    options = {"config": problem.config, **solver_options}
    diagram, plant, ctrl = fixed_reference_loop(
        NoisyModelPlant(problem.kin, peer.Q0),
        MpicPfController(problem.kin, backend=backend, **options), problem.reference,
        problem.window)
    return diagram, plant, ctrl, problem


def run_peer(backend: str, cycles: int = peer.CYCLES, verbose: bool = True,
             **solver_options) -> dict:
    """Runs the peer problem for ``cycles`` controller cycles with ``backend``.

    Returns:
        Solve time per cycle (all cycles, the cold first one included, as the peers count
        it), the RMS of ``|p(q) - p_d(s)|`` over the sampling instants (mm), the time at which
        ``s`` first reaches 0.99 and the largest violation of each bound.
    """
    diagram, plant, ctrl, problem = peer_loop(backend, **solver_options)
    sim = Simulator(diagram)
    sim.Initialize()
    ctx = sim.get_mutable_context()
    cc = ctrl.GetMyContextFromRoot(ctx)
    pc = plant.GetMyContextFromRoot(ctx)
    solve_ms, statuses, q, prog, qdot_d = [], [], [], [], []
    t_wall = time.perf_counter()
    for k in range(cycles):
        # The sampling instant k * period: the state the cycle's solve starts from.
        q.append(np.asarray(plant.GetOutputPort("robot_state").Eval(pc))[:7].copy())
        prog.append(np.asarray(ctrl.get_progress_output_port().Eval(cc)).copy())
        sim.AdvanceTo(k * ctrl.period + 1e-9)  # runs cycle k's controller update
        st = ctrl.get_solver_stats_output_port().Eval(cc)
        solve_ms.append(st.solve_time_ms)
        statuses.append(st.status.value)
        qdot_d.append(np.asarray(ctrl.get_desired_state_output_port().Eval(cc))[7:].copy())
        if verbose and k % 100 == 99:
            print(f"  [{backend}] cycle {k + 1}/{cycles}  s = {prog[-1][0]:.3f}", flush=True)
        sim.AdvanceTo((k + 1) * ctrl.period)
    q, prog, qdot_d = np.array(q), np.array(prog), np.array(qdot_d)
    err = problem.tracking_error(q, prog[:, 0])
    reached = np.flatnonzero(prog[:, 0] >= 0.99)
    kin = problem.kin.evaluate(q)
    violation = {
        "q_box_rad": float(np.max(np.maximum(q - peer.Q_MAX, 0) + np.maximum(peer.Q_MIN - q, 0))),
        "elbow_z_m": float(max(np.max(kin.p_elbow[:, 2]) - problem.elbow_z_max, 0.0)),
        "s_above_1": float(max(np.max(prog[:, 0]) - 1.0, 0.0)),
        "sdot": float(max(np.max(np.abs(prog[:, 1])) - peer.SDOT_MAX, 0.0)),
        "qdot_d": float(max(np.max(np.abs(qdot_d)) - peer.QDOT_D_MAX, 0.0)),
    }
    return {"backend": backend, "cycles": cycles, "solve_ms": percentile_summary(solve_ms),
            "status_counts": {s: statuses.count(s) for s in sorted(set(statuses))},
            "rms_tracking_mm": float(1e3 * np.sqrt(np.mean(err ** 2))),
            "t_s_reaches_0_99": float(reached[0] * ctrl.period) if len(reached) else None,
            "final_s": float(prog[-1, 0]), "max_violation": violation,
            "wall_s": time.perf_counter() - t_wall}


def run_backend(backend: str, steps: int, check_every: int = 25, verbose: bool = True,
                **solver_options) -> dict:
    """Runs the standard problem for ``steps`` controller cycles with ``backend``.

    Returns:
        The figures of that backend (see the module docstring).
    """
    diagram, plant, ctrl, ref, win = standard_loop(backend, **solver_options)
    kin = ctrl.model.kin
    sim = Simulator(diagram)
    sim.Initialize()
    ctx = sim.get_mutable_context()
    cc = ctrl.GetMyContextFromRoot(ctx)
    pc = plant.GetMyContextFromRoot(ctx)
    check = _ConvergedCheck(ctrl, ref, win)
    log = {name: [] for name in ("solve_ms", "iters", "statuses", "gaps", "elbow", "fz", "s",
                                 "violation")}
    t_wall = time.perf_counter()
    for k in range(steps):
        sim.AdvanceTo((k + 1) * ctrl.period)
        st = ctrl.get_solver_stats_output_port().Eval(cc)
        if k > 0:  # the first cycle is the cold start (several SQP iterations), reported apart
            log["solve_ms"].append(st.solve_time_ms)
            log["iters"].append(st.iterations)
        log["statuses"].append(st.status.value)
        violation = getattr(ctrl.solver, "last_violation", None)  # the NLP backends
        if violation is not None:
            log["violation"].append(float(violation))
        x = plant.GetOutputPort("robot_state").Eval(pc)
        log["elbow"].append(float(kin.evaluate(np.asarray(x)[None, :7]).p_elbow[0, 2]))
        log["fz"].append(float(plant.GetOutputPort("wrench_estimate").Eval(pc)[2]))
        log["s"].append(float(ctrl.get_progress_output_port().Eval(cc)[0]))
        if check_every and k % check_every == check_every - 1 and ctrl.last_solve(cc):
            gap = check.gap(*ctrl.last_solve(cc))
            if gap is not None:
                log["gaps"].append(gap)
        if verbose and (k % 100 == 99 or (backend in ("snopt", "ipopt") and k % 10 == 9)):
            print(f"  [{backend}] step {k + 1}/{steps}  s = {log['s'][-1]:.3f}  "
                  f"median so far {np.median(log['solve_ms']):.2f} ms", flush=True)
    return _figures(backend, steps, log, time.perf_counter() - t_wall)


class _ConvergedCheck:
    """Solves a cycle's problem to convergence (``psi`` frozen as in the cycle) and compares."""

    def __init__(self, ctrl: MpicPfController, reference, window):
        self.ctrl, self.reference, self.window = ctrl, reference, window
        self.solver = SqpSolver(ctrl.model, lambda qp: OsqpQpSolver(qp, OsqpSettings(
            eps_abs=1e-7, eps_rel=1e-7, max_iter=20000, polish=True)), "converged")
        self.state = None  # the converged solver's own run, warm from check to check

    def gap(self, problem, guess, res) -> float | None:
        """``(cost - cost_converged) / cost_converged`` of the cycle's plan (None: no plan)."""
        if res is None or not res.ok:
            return None
        frozen = MpcProblem(problem.z_init, problem.reference, problem.window,
                            guess.z[:, IS].copy())
        rc = self.solver.solve(frozen, guess, max_sqp_iter=10, tol=1e-6, state=self.state)
        self.state = rc.state
        cfg, model = self.ctrl.cfg, self.ctrl.model
        c_b = plan_cost(cfg, model, res.traj, self.reference, self.window, frozen.mp_index_s)
        c_c = plan_cost(cfg, model, rc.traj, self.reference, self.window, frozen.mp_index_s)
        return (c_b - c_c) / max(abs(c_c), 1e-12)


def _figures(backend: str, steps: int, log: dict, wall: float) -> dict:
    """The benchmark's figures of one backend from its per-cycle log."""
    iters, statuses, gaps = log["iters"], log["statuses"], log["gaps"]
    slide = np.array(log["s"]) > 0.6
    fz = np.array(log["fz"])
    return {
        "backend": backend,
        "steps": steps,
        "solve_ms": percentile_summary(log["solve_ms"]),
        "iterations": {"median": float(np.median(iters)) if iters else None,
                       "max": int(np.max(iters)) if iters else None},
        "status_counts": {s: statuses.count(s) for s in sorted(set(statuses))},
        "cost_gap_vs_converged": {"checks": len(gaps),
                                  "median": float(np.median(gaps)) if gaps else None,
                                  "max": float(np.max(gaps)) if gaps else None},
        "max_constraint_violation": (float(np.nanmax(log["violation"])) if log["violation"]
                                     else None),
        "final_s": log["s"][-1],
        "elbow_z_max_m": float(np.max(log["elbow"])),
        "elbow_z_limit_m": ELBOW_Z_MAX,
        "force_rmse_N_in_slide": (float(np.sqrt(np.mean((fz[slide] + 5.0) ** 2)))
                                  if slide.any() else None),
        "wall_s": wall,
    }


def main(argv: list[str]) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if args.steps < 1:
        parser.error(f"--steps must be >= 1, got {args.steps}")
    backends = args.backend or ["rti", "drake-osqp"]
    if args.problem == "peer":
        if args.horizon:
            parser.error("--horizon applies to the standard problem only")
        return _main_peer(args, backends)
    horizons = args.horizon or [40]
    for n in horizons:
        if n < 2:
            parser.error(f"--horizon must be >= 2, got {n}")
    report = {"machine": _machine(),
              "problem": "free motion 10 cm, approach, hybrid slide at -5 N, elbow z <= "
                         f"{ELBOW_Z_MAX} m; N = {', '.join(map(str, horizons))}, "
                         f"T = N x {1e3 * KNOT_INTERVAL:g} ms, 10 ms cycle; plant: §4.3 model",
              "backends": {}}
    settings = _osqp_settings(args)
    report["settings"] = {"osqp": dataclasses.asdict(settings), "reuse_max": args.reuse_max,
                          "sqp_iterations": args.sqp_iterations,
                          "nlp_tolerance": args.nlp_tolerance}
    for n in horizons:
        for be in backends:
            name = be if horizons == [40] else f"{be} N={n}"
            res = _run_one(be, n, args, settings)
            report["backends"][name] = res
            _print_figures(name, res)
    _write_json(args.json, report)
    return 0


def _main_peer(args, backends: list[str]) -> int:
    """``--problem peer``: each backend on the peer problem, 400 cycles."""
    report = {"machine": _machine(),
              "problem": "peer (docs/peer_problem.md)", "backends": {}}
    settings = _osqp_settings(args)
    for be in backends:
        print(f"{be}: peer problem, {peer.CYCLES} cycles", flush=True)
        res = run_peer(be, **_backend_options(be, args, settings))
        report["backends"][be] = res
        sm = res["solve_ms"]
        print(f"{be}: solve_ms median {sm['median']:.2f}  p95 {sm['p95']:.2f}  p99 "
              f"{sm['p99']:.2f}  max {sm['max']:.2f}  | status {res['status_counts']}")
        print(f"{be}: RMS tracking {res['rms_tracking_mm']:.3f} mm  t(s >= 0.99) "
              f"{res['t_s_reaches_0_99']} s  final s {res['final_s']:.4f}  largest "
              f"violations {res['max_violation']}  wall {res['wall_s']:.1f} s", flush=True)
    _write_json(args.json, report)
    return 0


def _machine() -> dict:
    return {"platform": platform.platform(), "python": sys.version.split()[0],
            "processor": platform.processor() or platform.machine()}


def _write_json(path: str | None, report: dict) -> None:
    if path:
        with open(path, "w") as f:
            json.dump(report, f, indent=2)
        print(f"wrote {path}")


def _backend_options(be: str, args, settings: OsqpSettings) -> dict:
    """The controller's options for backend ``be`` from the command line."""
    if be in ("snopt", "ipopt"):
        return {} if args.nlp_tolerance is None else {"tolerance": args.nlp_tolerance}
    opts = {"sqp_iterations": args.sqp_iterations}
    if be == "rti":
        opts["osqp_settings"] = settings
        if args.reuse_max is not None:
            opts["reuse_max"] = args.reuse_max
        if args.reuse_rtol is not None:
            opts["reuse_rtol"] = args.reuse_rtol
    return opts


def _run_one(be: str, horizon: int, args, settings: OsqpSettings) -> dict:
    """The figures of backend ``be`` on the standard problem with ``horizon`` knots."""
    nlp = be in ("snopt", "ipopt")
    steps = args.nlp_steps if nlp else args.steps
    print(f"{be}: {steps} steps, N = {horizon}", flush=True)
    opts = _backend_options(be, args, settings)
    if horizon != 40:
        opts["config"] = OcpConfig(N=horizon, T=horizon * KNOT_INTERVAL)
    # An NLP cycle costs far more than the converged check: check every one of them.
    return run_backend(be, steps, min(args.check_every, 1) if nlp else args.check_every,
                       **opts)


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mpic-drake bench mpc", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--backend", action="append", choices=BACKENDS,
                        help="backend to run (repeatable; default: rti, drake-osqp)")
    parser.add_argument("--steps", type=int, default=600,
                        help="controller cycles per backend (default 600 = 6 s)")
    parser.add_argument("--nlp-steps", type=int, default=20,
                        help="cycles for snopt/ipopt, which need seconds per solve (default 20)")
    parser.add_argument("--problem", choices=("standard", "peer"), default="standard",
                        help="standard: the module docstring's problem; peer: the peer "
                             "problem of docs/peer_problem.md (400 cycles)")
    parser.add_argument("--horizon", type=int, action="append",
                        help="shooting intervals N of the horizon, T = N x 12.5 ms (repeatable, "
                             "e.g. 20, 40, 80, 160; default 40)")
    parser.add_argument("--nlp-tolerance", type=float, default=None,
                        help="optimality tolerance of snopt/ipopt (default: NlpOptions)")
    parser.add_argument("--check-every", type=int, default=25,
                        help="compare with the converged solution every N steps (0: never)")
    parser.add_argument("--json", help="write the figures to this file")
    parser.add_argument("--eps", type=float, default=None,
                        help="OSQP eps_abs = eps_rel for rti (default: OsqpSettings)")
    parser.add_argument("--max-iter", type=int, default=None, help="OSQP max_iter for rti")
    parser.add_argument("--check-termination", type=int, default=None,
                        help="OSQP check_termination for rti")
    parser.add_argument("--scaling", type=int, default=None,
                        help="OSQP Ruiz scaling iterations for rti")
    parser.add_argument("--sqp-iterations", type=int, default=1,
                        help="Gauss-Newton iterations per cycle for the QP backends (1 = RTI)")
    parser.add_argument("--reuse-max", type=int, default=None,
                        help="rti: cycles in a row on OSQP's factorised matrices")
    parser.add_argument("--reuse-rtol", type=float, default=None,
                        help="rti: relative matrix change that forces a refactorisation")
    return parser


def _osqp_settings(args) -> OsqpSettings:
    """The rti backend's OSQP settings with the command line's changes."""
    settings = OsqpSettings()
    if args.eps is not None:
        settings.eps_abs = settings.eps_rel = args.eps
    if args.max_iter is not None:
        settings.max_iter = args.max_iter
    if args.check_termination is not None:
        settings.check_termination = args.check_termination
    if args.scaling is not None:
        settings.scaling = args.scaling
    return settings


def _print_figures(be: str, res: dict) -> None:
    sm = res["solve_ms"]
    print(f"{be}: solve_ms median {sm['median']:.2f}  p95 {sm['p95']:.2f}  "
          f"p99 {sm['p99']:.2f}  max {sm['max']:.2f}  | iterations median "
          f"{res['iterations']['median']}  max {res['iterations']['max']}  | status "
          f"{res['status_counts']}")
    gap = res["cost_gap_vs_converged"]
    if gap["checks"]:
        print(f"{be}: cost vs converged over {gap['checks']} checks: median "
              f"{100 * gap['median']:+.3f} %  max {100 * gap['max']:+.3f} %")
    if res["max_constraint_violation"] is not None:
        print(f"{be}: largest constraint violation of a plan "
              f"{res['max_constraint_violation']:.2e}")
    print(f"{be}: final s {res['final_s']:.4f}  elbow z max {res['elbow_z_max_m']:.4f} "
          f"(limit {ELBOW_Z_MAX})  f_z RMSE in the slide "
          f"{res['force_rmse_N_in_slide']}  wall {res['wall_s']:.1f} s", flush=True)
