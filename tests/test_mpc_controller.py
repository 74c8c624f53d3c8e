"""Closed-loop tests of the MpicPfController LeafSystem: with the station's simulated Panda
(Cartesian line, elbow bound, force control on the board) and with the MPC's own model as the
plant (safety fallbacks, sequencer events)."""

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.systems.analysis import InitializeParams, Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem

from mpic_drake.dmp.tabulated import TabulatedPathReference
from mpic_drake.messages import (
    INF,
    PORT_DESIRED_STATE,
    PORT_ROBOT_STATE,
    PORT_WRENCH_ESTIMATE,
    MpWindow,
    SolverStatus,
)
from mpic_drake.mpc.backends import make_solver
from mpic_drake.mpc.controller import MpicPfController
from mpic_drake.mpc.measurements import MeasurementMonitor, MonitorState
from mpic_drake.mpc.model_plant import ModelPlant, PlaneContact, fixed_reference_loop
from mpic_drake.mpc.problems import hybrid_mp, line_table, single_line, tcp_pose
from mpic_drake.robot import panda_params as pp
from mpic_drake.robot.kinematics import PandaKinematics

# A configuration with the TCP above the board like the station's default q0, with the elbow
# turned 3 cm down its self-motion circle: from the default q0 the elbow sits at the top of
# that circle, where its height has no first-order null-space direction.
Q0_ELBOW_TURNED = [-0.8693, 0.5937, 0.9305, -1.9939, -0.6274, 2.2719, 0.407]


def _closed_loop(plant_diagram, controller, reference, window, meas):
    """Wires plant + controller + constant abstract inputs; returns (simulator, reader)."""
    diagram, plant, ctrl = fixed_reference_loop(plant_diagram, controller, reference, window)
    sim = Simulator(diagram)
    sim.Initialize()
    ctx = sim.get_mutable_context()

    def read():
        pc = plant.GetMyContextFromRoot(ctx)
        cc = ctrl.GetMyContextFromRoot(ctx)
        out = {name: np.array(plant.GetOutputPort(name).Eval(pc)) for name in meas}
        out["progress"] = np.array(ctrl.get_progress_output_port().Eval(cc))
        out["desired"] = np.array(ctrl.get_desired_state_output_port().Eval(cc))
        out["stats"] = ctrl.get_solver_stats_output_port().Eval(cc)
        return out

    return sim, read


def _run(sim, read, t_end, dt=0.01):
    rows = []
    for t in np.arange(dt, t_end + 1e-9, dt):
        sim.AdvanceTo(t)
        rows.append((t, read()))
    return rows


@pytest.fixture(scope="module")
def station_module():
    return pytest.importorskip("mpic_drake.station.build")


def _station(station_module, q0=None):
    sc = station_module.load_station_config()
    if q0 is not None:
        sc.q0 = list(q0)
    return station_module.make_station(sc)


def test_station_tracks_a_15cm_cartesian_line(station_module):
    st = _station(station_module)
    kin = st.kinematics()
    q0 = np.array(st.config.q0)
    ref, win, p_goal = single_line(kin, q0, [0.0, 0.15, 0.0])
    sim, read = _closed_loop(st.diagram, MpicPfController(kin), ref, win, ["tcp_pose"])
    rows = _run(sim, read, 3.0)
    s = np.array([r["progress"][0] for _, r in rows])
    sdot = np.array([r["progress"][1] for _, r in rows])
    p = np.array([r["tcp_pose"][:3] for _, r in rows])
    err = np.linalg.norm(p - ref.evaluate(s).p, axis=1)
    moving = sdot > 0.05
    assert moving.sum() > 100
    assert np.sqrt(np.mean(err[moving] ** 2)) <= 2e-3
    assert s[-1] >= 0.999
    assert np.linalg.norm(p[-1] - p_goal) < 2e-3
    assert all(r["stats"].status == SolverStatus.SOLVED for _, r in rows[1:])


def test_station_respects_an_elbow_bound_3cm_below_the_free_path(station_module):
    st = _station(station_module, Q0_ELBOW_TURNED)
    kin = st.kinematics()
    q0 = np.array(st.config.q0)
    delta = [-0.05, 0.1, 0.15]
    ref, win, p_goal = single_line(kin, q0, delta)
    sim, read = _closed_loop(st.diagram, MpicPfController(kin), ref, win,
                             ["tcp_pose", "elbow_position"])
    free = _run(sim, read, 2.6)
    z_free = max(r["elbow_position"][2] for _, r in free)
    bound = z_free - 0.03
    assert bound > free[0][1]["elbow_position"][2]  # the bound binds on the way, not at start
    st = _station(station_module, Q0_ELBOW_TURNED)
    ref, win, p_goal = single_line(kin, q0, delta, elbow_upper=np.array([INF, INF, bound]))
    sim, read = _closed_loop(st.diagram, MpicPfController(kin), ref, win,
                             ["tcp_pose", "elbow_position"])
    rows = _run(sim, read, 2.6)
    z_el = np.array([r["elbow_position"][2] for _, r in rows])
    assert np.max(z_el) - bound <= 1e-3
    assert np.linalg.norm(rows[-1][1]["tcp_pose"][:3] - p_goal) <= 5e-3


def _ik(kin, q, p_goal, R_goal, iters=30):
    for _ in range(iters):
        k = kin.evaluate(q[None])
        E = k.R_tcp[0] @ R_goal.T
        e_rot = -0.5 * np.array([E[2, 1] - E[1, 2], E[0, 2] - E[2, 0], E[1, 0] - E[0, 1]])
        e = np.concatenate([p_goal - k.p_tcp[0], e_rot])
        J = k.J_tcp[0]
        q = q + J.T @ np.linalg.solve(J @ J.T + 1e-8 * np.eye(6), e)
    return q


def _force_setup(station_module, slide):
    """The peg's TCP on the board top beside the hole, q_d preloaded 2.5 mm into the board."""
    st0 = _station(station_module)
    kin = st0.kinematics()
    q_def = np.array(st0.config.q0)
    R0 = kin.evaluate(q_def[None]).R_tcp[0]
    top = st0.feature_pose("hole").translation()
    p_start = np.array([top[0] - 0.06, top[1], top[2]])
    q_s = _ik(kin, q_def.copy(), p_start, R0)
    q_d0 = _ik(kin, q_s.copy(), p_start - [0, 0, 0.0025], R0)
    st = _station(station_module, q_s)
    p0, quat = tcp_pose(kin, q_s)
    ref = TabulatedPathReference([0.0, 1.0], [line_table(
        p0, p0 + np.array([0.0, slide, 0.0]), quat, wrench=[0, 0, -5.0, 0, 0, 0])])
    win = MpWindow([0.0, 1.0], [hybrid_mp("slide", 0.0, 1.0, K_e=2e5, sdot_ref=0.3,
                                          Q_F=np.array([0, 0, 2e5, 0, 0, 0]),
                                          R=np.full(7, 1e-2),
                                          Q_p=np.array([1e4, 1e4, 0, 1e3, 1e3, 1e3]))])
    return st, kin, q_d0, ref, win


def test_station_holds_a_5N_force_on_the_board(station_module):
    st, kin, q_d0, ref, win = _force_setup(station_module, slide=0.0)
    sim, read = _closed_loop(st.diagram, MpicPfController(kin, q_d0=q_d0), ref, win,
                             ["wrench_estimate"])
    rows = _run(sim, read, 1.5)
    fz = np.array([r["wrench_estimate"][2] for t, r in rows if t > 0.5])
    assert np.sqrt(np.mean((fz + 5.0) ** 2)) <= 0.5


def test_station_tracks_5N_while_sliding_on_the_board(station_module):
    st, kin, q_d0, ref, win = _force_setup(station_module, slide=0.05)
    sim, read = _closed_loop(st.diagram, MpicPfController(kin, q_d0=q_d0), ref, win,
                             ["wrench_estimate", "tcp_pose"])
    rows = _run(sim, read, 1.5)
    fz = np.array([r["wrench_estimate"][2] for t, r in rows if t > 0.5])
    y = np.array([r["tcp_pose"][1] for t, r in rows if t > 0.5])
    assert y[-1] - y[0] > 0.01  # it slides (about 16 mm/s) while the force is measured
    assert np.sqrt(np.mean((fz + 5.0) ** 2)) <= 0.5


def _model_loop(controller=None, q0=pp.Q_HOME, delta=(0.0, 0.1, 0.0), contact=None,
                window=None, reference=None):
    kin = PandaKinematics()
    ref, win, p_goal = single_line(kin, q0, delta)
    ctrl = controller(kin) if controller else MpicPfController(kin)
    plant = ModelPlant(kin, q0, contact)
    return _closed_loop(plant, ctrl, reference or ref, window or win, ["robot_state"]), kin


def _press_and_slide():
    """A hybrid slide 2.5 mm into a plane of 1e4 N/m at -5 N, from rest at the surface."""
    kin = PandaKinematics()
    q_home = pp.Q_HOME
    p_home, _ = tcp_pose(kin, q_home)
    z_plane = p_home[2]
    R0 = kin.evaluate(q_home[None]).R_tcp[0]
    q_d0 = _ik(kin, q_home.copy(), p_home - [0, 0, 0.0025], R0)
    p0, quat = tcp_pose(kin, q_home)
    ref = TabulatedPathReference([0.0, 1.0], [line_table(
        p0, p0 + np.array([0.0, 0.05, 0.0]), quat, wrench=[0, 0, -5.0, 0, 0, 0])])
    win = MpWindow([0.0, 1.0], [hybrid_mp("slide", 0.0, 1.0, K_e=1e4, sdot_ref=0.3)])
    return kin, q_home, q_d0, p0, z_plane, ref, win


def test_model_plant_force_tracking_while_sliding():
    kin, q_home, q_d0, p0, z_plane, ref, win = _press_and_slide()
    plant = ModelPlant(kin, q_home, PlaneContact(z_plane, 1e4))
    sim, read = _closed_loop(plant, MpicPfController(kin, q_d0=q_d0), ref, win,
                             ["robot_state", "wrench_estimate"])
    rows = _run(sim, read, 1.5)
    fz = np.array([r["wrench_estimate"][2] for t, r in rows if t > 0.5])
    q_end = rows[-1][1]["robot_state"][:7]
    assert kin.evaluate(q_end[None]).p_tcp[0, 1] - p0[1] > 0.02  # it slid
    assert np.sqrt(np.mean((fz + 5.0) ** 2)) <= 0.5


def test_snopt_in_the_loop_reaches_contact_and_tracks_the_force():
    """The exact NLP (SNOPT through Drake) as the controller's backend, 0.6 s of the slide:
    every cycle solved, the contact found and the force tracked."""
    from pydrake.solvers import SnoptSolver

    if not SnoptSolver().available():
        pytest.skip("SNOPT not in this Drake build")
    kin, q_home, q_d0, p0, z_plane, ref, win = _press_and_slide()
    plant = ModelPlant(kin, q_home, PlaneContact(z_plane, 1e4))
    ctrl = MpicPfController(kin, backend="snopt", q_d0=q_d0, tolerance=1e-4)
    sim, read = _closed_loop(plant, ctrl, ref, win, ["robot_state", "wrench_estimate"])
    rows = _run(sim, read, 0.6)
    statuses = [r["stats"].status for _, r in rows]
    assert statuses.count(SolverStatus.SOLVED) == len(statuses), statuses
    fz = np.array([r["wrench_estimate"][2] for t, r in rows])
    assert fz.min() < -4.0  # in contact
    assert np.sqrt(np.mean((fz[30:] + 5.0) ** 2)) <= 0.5
    q_end = rows[-1][1]["robot_state"][:7]
    assert kin.evaluate(q_end[None]).p_tcp[0, 1] - p0[1] > 0.005  # it slides


def test_injected_failures_fall_back_then_hold_and_flag():
    failing = set(range(20, 23)) | set(range(60, 200))  # 3 isolated failures, then for good

    def make(kin):
        return MpicPfController(kin, max_consecutive_failures=5,
                                fault_injector=lambda cycle: cycle in failing)

    (sim, read), kin = _model_loop(make)
    rows = _run(sim, read, 1.2)
    stats = [r["stats"] for _, r in rows]
    desired = np.array([r["desired"] for _, r in rows])
    assert np.all(np.isfinite(desired))
    assert np.all(desired[:, :7] >= pp.Q_MIN) and np.all(desired[:, :7] <= pp.Q_MAX)
    assert np.all(np.abs(desired[:, 7:]) <= 0.5 + 1e-12)
    by_cycle = {i + 1: st for i, st in enumerate(stats)}
    assert [by_cycle[c].status for c in (20, 21, 22)] == [SolverStatus.FALLBACK] * 3
    assert by_cycle[23].status == SolverStatus.SOLVED and by_cycle[23].consecutive_failures == 0
    # During the isolated failures the shifted previous plan keeps the arm moving.
    assert np.linalg.norm(desired[20, 7:]) > 1e-3
    assert [by_cycle[c].status for c in range(60, 64)] == [SolverStatus.FALLBACK] * 4
    assert all(by_cycle[c].status == SolverStatus.HOLD for c in range(64, 120))
    assert by_cycle[119].consecutive_failures == 60 and by_cycle[119].total_failures == 63
    # Holding: q_d frozen, zero velocity, progress frozen.
    np.testing.assert_array_equal(desired[70:, 7:], 0.0)
    assert np.max(np.abs(desired[70:, :7] - desired[70, :7])) < 1e-12
    s = np.array([r["progress"] for _, r in rows])
    assert np.all(s[70:, 1] == 0.0) and np.ptp(s[70:, 0]) == 0.0


def test_outputs_stay_in_the_limits_of_the_mp():
    """q_d is clipped to the MP's joint box even when the reference pulls outside it."""
    kin = PandaKinematics()
    q0 = pp.Q_HOME.copy()
    q_max = pp.Q_MAX.copy()
    q_max[0] = q0[0] + 0.02  # joint 1 may turn only 20 mrad more
    ref, win, _ = single_line(kin, q0, [0.0, 0.15, 0.0], q_max=q_max)
    plant = ModelPlant(kin, q0)
    sim, read = _closed_loop(plant, MpicPfController(kin), ref, win, ["robot_state"])
    rows = _run(sim, read, 1.5)
    desired = np.array([r["desired"] for _, r in rows])
    assert np.all(desired[:, 0] <= q_max[0] + 1e-12)
    q = np.array([r["robot_state"][:7] for _, r in rows])
    assert np.max(q[:, 0]) <= q_max[0] + 1e-3


def test_sequencer_events_reset_progress_and_hold():
    kin = PandaKinematics()
    q0 = pp.Q_HOME
    ref, win, _ = single_line(kin, q0, [0.0, 0.1, 0.0])
    b = DiagramBuilder()
    plant = b.AddNamedSystem("plant", ModelPlant(kin, q0))
    ctrl = b.AddNamedSystem("mpc", MpicPfController(kin))
    b.Connect(plant.GetOutputPort("robot_state"), ctrl.get_robot_state_input_port())
    b.Connect(plant.GetOutputPort("wrench_estimate"), ctrl.get_wrench_estimate_input_port())
    b.Connect(ctrl.get_desired_state_output_port(), plant.GetInputPort("desired_state"))
    b.ExportInput(ctrl.get_path_reference_input_port(), "ref")
    b.ExportInput(ctrl.get_mp_window_input_port(), "win")
    d = b.Build()
    sim = Simulator(d)
    ctx = sim.get_mutable_context()
    d.GetInputPort("ref").FixValue(ctx, AbstractValue.Make(ref))
    d.GetInputPort("win").FixValue(ctx, AbstractValue.Make(win))
    sim.Initialize()
    cc = ctrl.GetMyContextFromRoot(ctx)
    sim.AdvanceTo(0.3)
    s_before = ctrl.get_progress_output_port().Eval(cc)[0]
    assert 0.0 < s_before < 0.5
    d.GetInputPort("win").FixValue(ctx, AbstractValue.Make(win.with_changes(epoch=1,
                                                                            s_reset=0.6)))
    sim.AdvanceTo(0.305)
    assert ctrl.get_progress_output_port().Eval(cc)[0] >= 0.6
    sim.AdvanceTo(0.5)
    held = win.with_changes(epoch=2, hold=True)
    d.GetInputPort("win").FixValue(ctx, AbstractValue.Make(held))
    sim.AdvanceTo(0.505)
    s_hold = ctrl.get_progress_output_port().Eval(cc)
    q_hold = ctrl.get_desired_state_output_port().Eval(cc)
    sim.AdvanceTo(0.7)
    np.testing.assert_allclose(ctrl.get_progress_output_port().Eval(cc)[0], s_hold[0])
    np.testing.assert_allclose(ctrl.get_desired_state_output_port().Eval(cc), q_hold)
    assert np.all(np.asarray(q_hold)[7:] == 0.0)


def test_desired_state_ramps_between_updates():
    (sim, read), _ = _model_loop()
    sim.AdvanceTo(0.502)  # after the update at 0.5 s
    a = read()["desired"]
    sim.AdvanceTo(0.507)
    b = read()["desired"]
    assert np.linalg.norm(a[7:]) > 1e-2
    np.testing.assert_allclose(b[7:], a[7:])
    np.testing.assert_allclose(b[:7], a[:7] + 0.005 * a[7:], atol=1e-12)


def _record(ctrl, plant, context):
    """The controller's outputs and the plant's state in ``context`` (one sample)."""
    cc = ctrl.GetMyContextFromRoot(context)
    st = ctrl.get_solver_stats_output_port().Eval(cc)
    return (np.array(ctrl.get_desired_state_output_port().Eval(cc)),
            np.array(ctrl.get_progress_output_port().Eval(cc)),
            np.array(plant.GetOutputPort("robot_state").Eval(
                plant.GetMyContextFromRoot(context))),
            (st.iterations, st.status, st.cost, st.total_failures))


def _assert_same_run(a, b):
    assert len(a) == len(b)
    for ra, rb in zip(a, b, strict=True):
        for xa, xb in zip(ra[:3], rb[:3], strict=True):
            np.testing.assert_array_equal(xa, xb)
        assert ra[3][:2] == rb[3][:2]
        np.testing.assert_array_equal(ra[3][2:], rb[3][2:])


def _start(diagram, plant, dq0=0.0):
    """A simulator on a new Context of ``diagram``, the arm's joint 1 turned by ``dq0``."""
    context = diagram.CreateDefaultContext()
    pc = plant.GetMyMutableContextFromRoot(context)
    x0 = np.array(pc.get_discrete_state(0).get_value())
    x0[0] += dq0
    pc.SetDiscreteState(0, x0)
    sim = Simulator(diagram, context)
    sim.Initialize()
    return sim


CYCLES = 40  # 0.4 s of the benchmark's free motion: warm starts and factorisation reuse


@pytest.fixture(scope="module")
def bench_loop():
    from mpic_drake.cli.bench_mpc import standard_loop

    diagram, plant, ctrl, _, _ = standard_loop()
    return diagram, plant, ctrl


def _advance(sim, ctrl, plant, k):
    sim.AdvanceTo((k + 1) * ctrl.period)
    return _record(ctrl, plant, sim.get_context())


def test_two_contexts_advanced_interleaved_run_as_each_alone(bench_loop):
    """The solver's warm start (duals, factorisation) lives in each Context: two runs of one
    Diagram from different starts, advanced in turns, reproduce each run alone bitwise."""
    diagram, plant, ctrl = bench_loop
    alone = []
    for dq0 in (0.0, 0.05):
        sim = _start(diagram, plant, dq0)
        alone.append([_advance(sim, ctrl, plant, k) for k in range(CYCLES)])
    assert np.max(np.abs(alone[0][-1][0] - alone[1][-1][0])) > 0.01  # two different runs
    _, _, last = ctrl.last_solve(ctrl.GetMyContextFromRoot(sim.get_context()))
    assert last.state.qp_state.reused > 0  # the runs reuse factorisations
    sims = [_start(diagram, plant, dq0) for dq0 in (0.0, 0.05)]
    together = [[], []]
    for k in range(CYCLES):
        for i, sim in enumerate(sims):
            together[i].append(_advance(sim, ctrl, plant, k))
    for a, b in zip(alone, together, strict=True):
        _assert_same_run(a, b)


def test_reinitialising_a_context_reproduces_the_run(bench_loop):
    diagram, plant, ctrl = bench_loop
    sim = _start(diagram, plant)
    first = [_advance(sim, ctrl, plant, k) for k in range(CYCLES)]
    context = sim.get_mutable_context()
    context.SetTimeStateAndParametersFrom(diagram.CreateDefaultContext())
    sim.Initialize()
    second = [_advance(sim, ctrl, plant, k) for k in range(CYCLES)]
    _assert_same_run(first, second)


def test_a_cloned_context_continues_like_its_original(bench_loop):
    """A clone shares its original's solver state; the one that solves second finds the OSQP
    workspace moved on and sets up a new one from its own state (rho, duals), so both continue
    the same plan up to the QP tolerance."""
    diagram, plant, ctrl = bench_loop
    sim = _start(diagram, plant)
    for k in range(CYCLES // 2):
        _advance(sim, ctrl, plant, k)
    clone = Simulator(diagram, sim.get_context().Clone())
    clone.Initialize(InitializeParams(suppress_initialization_events=True))
    for k in range(CYCLES // 2, CYCLES):
        a, b = _advance(sim, ctrl, plant, k), _advance(clone, ctrl, plant, k)
        np.testing.assert_allclose(b[0][:7], a[0][:7], atol=1e-4)  # q_d
        np.testing.assert_allclose(b[0][7:], a[0][7:], atol=1e-3)  # qdot_d, up to 0.2 rad/s
        np.testing.assert_allclose(b[1], a[1], atol=1e-3)  # s, sdot, sddot (~1 1/s^2)


# -- measurement faults, solver errors, overruns ------------------------------------------------


class _WrenchTap(LeafSystem):
    """Passes the plant's wrench estimate through ``change(t, wrench)`` (a faulty sensor)."""

    def __init__(self, change):
        super().__init__()
        self._change = change
        self._in = self.DeclareVectorInputPort("wrench_in", 6)
        self.DeclareVectorOutputPort(PORT_WRENCH_ESTIMATE, 6, self._calc)

    def _calc(self, context, output):
        w = np.array(self._in.Eval(context))
        output.SetFromVector(self._change(context.get_time(), w))


def _faulty_plant(kin, q0, change):
    """The model plant with its wrench estimate through a :class:`_WrenchTap`, as one Diagram
    with the ports a plant has."""
    b = DiagramBuilder()
    plant = b.AddNamedSystem("model", ModelPlant(kin, q0))
    tap = b.AddNamedSystem("tap", _WrenchTap(change))
    b.Connect(plant.GetOutputPort(PORT_WRENCH_ESTIMATE), tap.get_input_port())
    b.ExportOutput(plant.GetOutputPort(PORT_ROBOT_STATE), PORT_ROBOT_STATE)
    b.ExportOutput(tap.get_output_port(), PORT_WRENCH_ESTIMATE)
    b.ExportInput(plant.GetInputPort(PORT_DESIRED_STATE), PORT_DESIRED_STATE)
    return b.Build()


def _live(t, w):
    """A live estimate: the model's (0 N in free air) plus a small drift, new every cycle."""
    return w + np.array([1e-3 * t, 0.0, 0.0, 0.0, 0.0, 0.0])


def _fault_run(change, t_end=1.0, **options):
    kin = PandaKinematics()
    q0 = pp.Q_HOME
    ref, win, _ = single_line(kin, q0, [0.0, 0.1, 0.0])
    ctrl = MpicPfController(kin, **options)
    sim, read = _closed_loop(_faulty_plant(kin, q0, change), ctrl, ref, win, ["robot_state"])
    rows = []
    for k in range(round(t_end / 0.01)):  # row k: after the update at k * 0.01 s
        sim.AdvanceTo((k + 0.5) * 0.01)
        rows.append(((k + 0.5) * 0.01, read()))
    return rows


def _fault_rows(rows):
    return [k for k, (_, r) in enumerate(rows) if r["stats"].status == SolverStatus.FAULT]


def test_a_nan_wrench_window_holds_never_commands_nan_and_resumes_after():
    def nan_window(t, w):  # NaN in the updates at 0.30 ... 0.34 s
        return np.full(6, np.nan) if 0.295 < t < 0.345 else _live(t, w)

    rows = _fault_run(nan_window, resume_s=0.03)
    desired = np.array([r["desired"] for _, r in rows])
    progress = np.array([r["progress"] for _, r in rows])
    assert np.all(np.isfinite(desired)) and np.all(np.isfinite(progress))
    held = _fault_rows(rows)
    # 5 NaN cycles, then 3 cycles (resume_s = 0.03) of valid estimates before resuming.
    assert len(held) == 8 and held == list(range(held[0], held[0] + 8))
    assert all(rows[k][1]["stats"].fault == "wrench estimate not finite" for k in held)
    assert rows[-1][1]["stats"].fault_cycles == 8 and rows[-1][1]["stats"].fault == ""
    a, b = held[0], held[-1]
    # Holding: the last commanded q_d (no jump), zero qdot_d, the progress frozen.
    assert np.max(np.abs(desired[a, :7] - desired[a - 1, :7])) < 0.01 * 0.5 + 1e-12
    np.testing.assert_array_equal(desired[a:b + 1, 7:], 0.0)
    assert np.ptp(desired[a:b + 1, :7], axis=0).max() == 0.0
    assert np.ptp(progress[a:b + 1, 0]) == 0.0 and np.all(progress[a:b + 1, 1] == 0.0)
    # Resumed: solving again, the arm moves on and reaches the end.
    assert rows[b + 1][1]["stats"].status in (SolverStatus.SOLVED, SolverStatus.MAX_ITER)
    assert progress[b + 5, 0] > progress[b, 0] and progress[-1, 0] > progress[b, 0] + 0.1
    assert rows[-1][1]["stats"].total_failures == 0


def test_a_stale_wrench_is_a_fault_until_it_changes():
    frozen = np.array([0.5, -0.2, -3.0, 0.0, 0.0, 0.0])

    def stuck_sensor(t, w):  # the same value from the update at 0.30 s on, live from 0.50 s
        return frozen.copy() if 0.295 < t < 0.495 else _live(t, w)

    rows = _fault_run(stuck_sensor, stale_s=0.05, resume_s=0.03)
    held = _fault_rows(rows)
    # Unchanged at 0.31 ... 0.35 s: stale at 0.35 s, held until 0.50 s + resume_s.
    assert len(held) == 18 and held == list(range(held[0], held[0] + 18))
    assert "stale" in rows[held[0]][1]["stats"].fault
    desired = np.array([r["desired"] for _, r in rows])
    np.testing.assert_array_equal(desired[held[1]:held[-1] + 1, 7:], 0.0)
    assert rows[-1][1]["progress"][0] > rows[held[-1]][1]["progress"][0] + 0.1
    # Off by default: the model plant's ideal estimate is exactly 0 N in free air.
    rows = _fault_run(lambda t, w: w, t_end=0.5)
    assert not _fault_rows(rows)


def test_the_monitor_judges_staleness_only_while_the_arm_moves():
    mon = MeasurementMonitor(resume_s=0.0, stale_s=0.05)
    x, w = np.zeros(14), np.ones(6)
    st, fault = MonitorState(), ""
    for k in range(20):  # a still arm may read a constant estimate
        st, fault = mon.check(st, 0.01 * k, x, w, moving=False)
        assert fault == ""
    faults = []
    for k in range(20, 30):
        st, fault = mon.check(st, 0.01 * k, x, w, moving=True)
        faults.append(fault)
    # Unchanged over 0.19 ... 0.24 s of motion (0.05 s): stale from the fifth moving cycle.
    assert faults[:4] == [""] * 4 and all("stale" in f for f in faults[4:])
    st, fault = mon.check(st, 0.30, x, w, moving=False)  # held: still stale
    assert "stale" in fault
    st, fault = mon.check(st, 0.31, x, 2 * w, moving=False)  # it changed: resumes (resume_s 0)
    assert fault == ""
    bad = x.copy()
    bad[3] = np.inf
    assert mon.check(st, 0.32, bad, w, moving=False)[1] == "robot state not finite"
    assert MeasurementMonitor(stale_s=None).check(st, 9.0, x, 2 * w, moving=True)[1] == ""


class _RaisingSolver:
    """A custom backend: the rti solver, raising ``errors[call]`` on some calls."""

    def __init__(self, model, errors):
        self.inner = make_solver("rti", model)
        self.name = "raising"
        self.errors = errors
        self.calls = 0

    def solve(self, problem, guess, state=None):
        self.calls += 1
        if self.calls in self.errors:
            raise self.errors[self.calls]
        return self.inner.solve(problem, guess, state=state)


class OddSolverError(Exception):
    """An exception type no solver is known for."""


def test_an_exception_of_any_type_in_the_solver_is_a_failed_solve():
    import osqp

    errors = {20: osqp.OSQPException("injected"), 21: ArithmeticError("injected"),
              22: OddSolverError("injected"), 40: ZeroDivisionError("injected")}
    errors.update({k: LookupError("injected") for k in range(60, 200)})
    rows = _fault_run(_live, t_end=1.0, max_consecutive_failures=5,
                      backend=lambda model: _RaisingSolver(model, errors))
    status = [r["stats"].status for _, r in rows]
    assert rows[0][1]["stats"].backend == "raising"
    assert status[19:22] == [SolverStatus.FALLBACK] * 3 and status[39] == SolverStatus.FALLBACK
    assert status[22] == SolverStatus.SOLVED
    assert [rows[k][1]["stats"].error for k in (19, 20, 21, 22)] == [
        "OSQPException: injected", "ArithmeticError: injected", "OddSolverError: injected", ""]
    assert status[59:63] == [SolverStatus.FALLBACK] * 4
    assert all(st == SolverStatus.HOLD for st in status[64:])
    assert rows[-1][1]["stats"].total_failures == 4 + 41  # calls 60 ... 100 of 100
    desired = np.array([r["desired"] for _, r in rows])
    assert np.all(np.isfinite(desired))
    np.testing.assert_array_equal(desired[65:, 7:], 0.0)


def test_keyboard_interrupt_in_the_solver_still_stops_the_run():
    with pytest.raises(KeyboardInterrupt):
        _fault_run(_live, t_end=0.2,
                   backend=lambda model: _RaisingSolver(model, {5: KeyboardInterrupt()}))


def test_every_solve_is_timed_against_the_period():
    kin = PandaKinematics()
    assert MpicPfController(kin).budget_ms == 10.0
    # A budget no solve can meet: every solve is an overrun, counted, and still applied.
    rows = _fault_run(_live, t_end=0.2, budget_ms=1e-9)
    stats = [r["stats"] for _, r in rows]
    assert all(st.overrun and st.budget_ms == 1e-9 for st in stats)
    assert [st.overruns for st in stats] == list(range(1, len(stats) + 1))
    assert all(st.status in (SolverStatus.SOLVED, SolverStatus.MAX_ITER) for st in stats)
    assert stats[-1].total_failures == 0


def test_the_cycle_runs_with_the_garbage_collector_paused():
    """Python's cyclic collector is off while the controller updates (a collection falling due
    then runs after the cycle, not inside the timed solve) and on again after it, also when
    the cycle raises."""
    import gc

    from mpic_drake.mpc.controller import gc_paused

    seen = []

    def make(kin):
        return MpicPfController(kin, fault_injector=lambda cycle: seen.append(gc.isenabled()))

    assert gc.isenabled()
    (sim, read), kin = _model_loop(make)
    _run(sim, read, 0.1)
    assert len(seen) >= 10 and not any(seen)
    assert gc.isenabled()
    with pytest.raises(RuntimeError), gc_paused():
        assert not gc.isenabled()
        raise RuntimeError("a failing cycle")
    assert gc.isenabled()
    gc.disable()
    try:  # a caller that turned it off keeps it off
        with gc_paused():
            pass
        assert not gc.isenabled()
    finally:
        gc.enable()


def _bare_controller(window, wrench):
    """A controller alone, its inputs fixed: at rest at Q_HOME on a line's reference, reading
    ``wrench``; the controller and its Simulator."""
    kin = PandaKinematics()
    ref, _, _ = single_line(kin, pp.Q_HOME, [0.0, 0.05, 0.0])
    ctrl = MpicPfController(kin)
    context = ctrl.CreateDefaultContext()
    ctrl.get_robot_state_input_port().FixValue(context, np.concatenate([pp.Q_HOME, np.zeros(7)]))
    ctrl.get_wrench_estimate_input_port().FixValue(context, np.asarray(wrench, dtype=float))
    ctrl.get_path_reference_input_port().FixValue(context, AbstractValue.Make(ref))
    ctrl.get_mp_window_input_port().FixValue(context, AbstractValue.Make(window))
    sim = Simulator(ctrl, context)
    sim.Initialize()
    return ctrl, sim


@pytest.mark.parametrize("model_wrench", ["all", "force_axes"])
def test_the_model_carries_the_wrench_on_the_mps_force_axes_only_when_asked(model_wrench):
    """``model_wrench: force_axes``: the OCP starts from the measured force along the MP's
    force axes only; a contact force on a motion axis (a socket's wall) is not in the model,
    which would push harder against it every cycle."""
    window = MpWindow([0.0, 1.0], [hybrid_mp("insert", 0.0, 1.0, model_wrench=model_wrench)])
    wrench = np.array([6.0, -4.0, -8.0, 0.0, 0.0, 0.0])
    ctrl, sim = _bare_controller(window, wrench)
    sim.AdvanceTo(0.05)
    problem = ctrl.last_solve(sim.get_context())[0]
    F0 = problem.z_init[14:17]
    assert F0[2] == pytest.approx(-8.0, abs=0.05)  # measured, through the force observer
    if model_wrench == "all":
        np.testing.assert_allclose(F0[:2], [6.0, -4.0], atol=0.05)
    else:
        np.testing.assert_allclose(F0[:2], [0.0, 0.0], atol=1e-5)  # the last plan's, inexact
