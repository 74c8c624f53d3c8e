"""The compiled linearisation (issue 13, :mod:`mpic_drake.mpc.compiled`) against the numpy one
(:class:`~mpic_drake.mpc.linearize.HorizonLinearizer`, the reference implementation): every field
of the :class:`HorizonQp` within 1e-10 of its scale, on random guesses over the benchmark's
standard MP sequence, the peer problem and references with every objective and slope."""

import dataclasses

import numpy as np
import pytest

from mpic_drake.dmp.reference import DmpPathReference
from mpic_drake.dmp.tabulated import MpTable, TabulatedPathReference
from mpic_drake.messages import INF, MpSpec, MpWindow, PathReference
from mpic_drake.mpc.compiled import (
    CompiledLinearizer,
    chain_constants,
    chain_kinematics_into,
    copy_horizon_qp,
    reference_tables,
    warm_up,
)
from mpic_drake.mpc.linearize import HorizonLinearizer, HorizonQp, MpcProblem
from mpic_drake.mpc.ocp import IF, IQ, IQD, IS, ISD, NU, NX, MpicModel, OcpConfig, Trajectory
from mpic_drake.mpc.peer import PeerProblem
from mpic_drake.mpc.problems import single_line, standard_sequence, tcp_pose
from mpic_drake.mpc.sqp import SqpSolver
from mpic_drake.robot import panda_params as pp
from mpic_drake.robot.kinematics import PandaKinematics
from mpic_drake.sequencer.relocation import EntryBlend, RelocatedPathReference
from mpic_drake.so3 import exp_so3

RTOL = 1e-10


def _pose(rotvec, t):
    X = np.eye(4)
    X[:3, :3] = exp_so3(np.asarray(rotvec, float))
    X[:3, 3] = t
    return X


# A tool (10 cm along z) and a rotated, offset tool on a moved base.
KIN_TOOL = PandaKinematics(_pose([0, 0, 0], [0, 0, 0.10]))
KIN_MOVED = PandaKinematics(_pose([0.1, -0.2, 0.3], [0.01, 0.02, 0.12]),
                            _pose([0.0, 0.05, 0.4], [0.3, -0.2, 0.1]))


@pytest.fixture(scope="module", autouse=True)
def compiled():
    warm_up()


def assert_same(hc: HorizonQp, hn: HorizonQp):
    """Every field of two HorizonQp (``kd`` included) equal to RTOL of its scale."""
    for f in dataclasses.fields(HorizonQp):
        a, b = getattr(hc, f.name), getattr(hn, f.name)
        if f.name == "kd":
            for name, v in b.__dict__.items():
                u = getattr(a, name)
                assert np.shape(u) == np.shape(v), name
                np.testing.assert_array_equal(u, v, err_msg=f"kd.{name}")  # a gather: exact
            continue
        a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        assert a.shape == b.shape, f.name
        scale = max(float(np.max(np.abs(b), initial=0.0)), 1.0 if f.name == "const" else 1e-300)
        np.testing.assert_allclose(a, b, rtol=RTOL, atol=RTOL * scale, err_msg=f.name)


def random_guess(rng, N, q0, s_range=(-0.2, 1.2), F_scale=10.0):
    """A plan near ``q0`` whose ``s`` runs through ``s_range`` (also outside [0, 1])."""
    z = np.zeros((N + 1, NX))
    z[:, IQ] = q0 + 0.15 * rng.standard_normal(7) + 0.02 * rng.standard_normal((N + 1, 7))
    z[:, IQD] = z[:, IQ] + 0.01 * rng.standard_normal((N + 1, 7))
    z[:, IF] = F_scale * rng.standard_normal((N + 1, 6)) * [1, 1, 1, 0.1, 0.1, 0.1]
    s0, s1 = np.sort(rng.uniform(*s_range, 2))
    z[:, IS] = np.linspace(s0, s1, N + 1)
    z[:, ISD] = rng.uniform(-0.2, 0.8, N + 1)
    w = 0.1 * rng.standard_normal((N, NU))
    return Trajectory(z, w)


def rich_reference(kin, q0, rng, cls=TabulatedPathReference):
    """Three MPs with every objective, non-zero slopes (rotating, moving, changing wrench) and
    objectives missing in some MPs; grids of different sizes (resampled to one)."""
    p0, quat0 = tcp_pose(kin, q0)
    tables = []
    for i, (G, objectives) in enumerate([(51, "qpw"), (101, "p"), (31, "qw")]):
        sl = np.linspace(0, 1, G)[:, None]
        axis = rng.standard_normal(3)
        axis /= np.linalg.norm(axis)
        ang = 0.5 * sl[:, 0] + 0.1 * i
        dquat = np.concatenate([np.cos(ang / 2)[:, None], np.sin(ang / 2)[:, None] * axis], 1)
        quat = np.array([_quat_mul(d, quat0) for d in dquat])
        kw = {}
        if "q" in objectives:
            kw.update(q=q0 + sl * rng.standard_normal(7) * 0.1,
                      dq=np.tile(rng.standard_normal(7), (G, 1)))
        if "p" in objectives:
            dp = rng.standard_normal(3) * 0.1
            kw.update(p=p0 + sl * dp, dp=np.tile(dp, (G, 1)) + 0.01 * rng.standard_normal(
                (G, 3)), quat=quat, omega=np.tile(0.5 * axis, (G, 1)))
        if "w" in objectives:
            kw.update(wrench=rng.standard_normal(6) + sl * rng.standard_normal(6),
                      dwrench=rng.standard_normal((G, 6)))
        tables.append(MpTable(**kw))
    return cls([0.0, 0.25, 0.7, 1.0], tables)


def _quat_mul(a, b):
    w = a[0] * b[0] - a[1:] @ b[1:]
    v = a[0] * b[1:] + b[0] * a[1:] + np.cross(a[1:], b[1:])
    return np.concatenate([[w], v])


def rich_window(rng):
    """MPs with all weights, force control on varied axes and stiffnesses, bounds."""
    def mp(name, s0, s1, axes, K_e):
        return MpSpec(name, s0, s1, Q_q=rng.uniform(0, 10, 7), Q_p=rng.uniform(0, 1e4, 6),
                      Q_F=rng.uniform(0, 1e5, 6), R=rng.uniform(0.01, 1, 7),
                      Q_s=rng.uniform(1, 20), Q_sdot=rng.uniform(1, 20), R_s=0.01,
                      sdot_ref=rng.uniform(0.1, 1.0), K_e=K_e, force_axes=axes,
                      elbow_upper=np.array([INF, INF, 0.7]), F_max=np.full(6, 50.0))
    return MpWindow([0.0, 0.25, 0.7, 1.0], [
        mp("free", 0.0, 0.25, [0] * 6, np.full(6, 1e4)),
        mp("press", 0.25, 0.7, [0, 0, 1, 0, 0, 0], np.full(6, 5e3)),
        mp("hybrid", 0.7, 1.0, [1, 0, 1, 0, 0, 1], np.array([1e4, 2e4, 3e3, 50, 60, 70]))])


class OpaqueReference(PathReference):
    """A reference type the compiled path does not know (evaluated in Python)."""

    def __init__(self, base):
        self._base = base

    @property
    def boundaries(self):
        return self._base.boundaries

    def evaluate(self, s):
        return self._base.evaluate(s)


def check(model, problem, guess):
    hn = HorizonLinearizer(model).linearize(problem, guess)
    hc = CompiledLinearizer(model).linearize(problem, guess)
    assert_same(hc, hn)
    return hc, hn


def standard(kin):
    q0 = np.array([0.0, 0.3, 0.0, -2.0, 0.0, 2.3, np.pi / 4])
    p0, _ = tcp_pose(kin, q0)
    ref, win, _ = standard_sequence(kin, q0, p0[2] - 0.08, f_z=-5.0, elbow_z_max=0.63)
    return q0, ref, win


@pytest.mark.parametrize("kin", [KIN_TOOL, KIN_MOVED], ids=["tool", "moved-base"])
@pytest.mark.parametrize("frozen", [False, True], ids=["psi-follows", "psi-frozen"])
def test_standard_sequence_matches_numpy(kin, frozen):
    """Free motion, approach, force-controlled slide (S != 0) with the elbow bound, from guesses
    whose s runs in and outside [0, 1] and across the MP boundaries."""
    rng = np.random.default_rng(1 + frozen)
    q0, ref, win = standard(kin)
    model = MpicModel(kin)
    N = model.cfg.N
    force = []
    for s_range in [(-0.2, 0.35), (0.25, 0.6), (0.45, 1.0), (0.9, 1.3), (-0.1, 1.1)]:
        guess = random_guess(rng, N, q0, s_range)
        s_sel = np.sort(rng.uniform(*s_range, N + 1)) if frozen else None
        hc, _ = check(model, MpcProblem(guess.z[0], ref, win, s_sel), guess)
        force.append(np.any(hc.KJ != 0.0) and np.any(hc.J_vF0 != 0.0))
    assert any(force) and not all(force)  # the slide's force control, and free motion


def test_peer_problem_matches_numpy():
    peer = PeerProblem()
    model = MpicModel(peer.kin, peer.config)
    rng = np.random.default_rng(3)
    from mpic_drake.mpc.peer import Q0
    for s_range in [(-0.05, 0.3), (0.3, 0.8), (0.7, 1.1)]:
        guess = random_guess(rng, model.cfg.N, Q0, s_range, F_scale=0.0)
        check(model, MpcProblem(guess.z[0], peer.reference, peer.window), guess)


@pytest.mark.parametrize("cls", [TabulatedPathReference, DmpPathReference])
def test_rich_references_and_windows_match_numpy(cls):
    """Joint, pose and wrench objectives with non-zero s-slopes, missing objectives, three
    force-control patterns; q anywhere in the joint range."""
    rng = np.random.default_rng(4)
    for trial in range(4):
        q0 = rng.uniform(pp.Q_MIN + 0.3, pp.Q_MAX - 0.3) if trial else pp.Q_HOME
        kin = KIN_MOVED if trial % 2 else KIN_TOOL
        ref = rich_reference(kin, q0, rng, cls)
        assert reference_tables(ref) is not None  # the compiled interpolation
        win = rich_window(rng)
        model = MpicModel(kin)
        guess = random_guess(rng, model.cfg.N, q0)
        s_sel = None if trial < 2 else np.sort(rng.uniform(-0.1, 1.1, model.cfg.N + 1))
        check(model, MpcProblem(guess.z[0], ref, win, s_sel), guess)


def test_relocated_and_unknown_references_match_numpy():
    """A relocation of a table is interpolated in the kernel (offsets where there is a pose
    objective); any other PathReference is evaluated in Python and copied in."""
    rng = np.random.default_rng(5)
    q0 = pp.Q_HOME
    base = rich_reference(KIN_TOOL, q0, rng, DmpPathReference)
    moved = RelocatedPathReference(base, rng.normal(0, 0.01, (3, 3)))
    twice = RelocatedPathReference(moved, rng.normal(0, 0.01, (3, 3)))
    opaque = OpaqueReference(moved)
    entering = RelocatedPathReference(base, rng.normal(0, 0.01, (3, 3)),
                                      EntryBlend(1, 0.4, 0.5, (0.0, 0.0, 0.002)))
    assert reference_tables(twice) is not None and reference_tables(opaque) is None
    assert reference_tables(entering) is None  # an entry blend is evaluated in Python
    model = MpicModel(KIN_TOOL)
    win = rich_window(rng)
    for ref in (moved, twice, opaque, entering):
        guess = random_guess(rng, model.cfg.N, q0)
        check(model, MpcProblem(guess.z[0], ref, win), guess)


def test_consecutive_calls_give_independent_results():
    """The buffers are reused: each call's result is complete (nothing left from the last),
    a kept copy survives the next call, ``reuse_buffers=False`` returns fresh arrays, and a
    change of horizon length or of the model's step is picked up."""
    rng = np.random.default_rng(6)
    q0, ref, win = standard(KIN_TOOL)
    model = MpicModel(KIN_TOOL)
    numpy_lin, lin = HorizonLinearizer(model), CompiledLinearizer(model)
    fresh = CompiledLinearizer(model, reuse_buffers=False)
    rich, rwin = rich_reference(KIN_TOOL, q0, rng), rich_window(rng)
    problems = []
    for s_range, (r, w) in [((0.5, 1.0), (ref, win)), ((-0.1, 0.3), (rich, rwin)),
                            ((0.6, 1.2), (OpaqueReference(rich), rwin)),
                            ((0.0, 0.4), (ref, win))]:
        guess = random_guess(rng, model.cfg.N, q0, s_range)
        problems.append((MpcProblem(guess.z[0], r, w), guess))
    kept, kept_fresh = [], []
    for problem, guess in problems:
        hc = lin.linearize(problem, guess)
        assert_same(hc, numpy_lin.linearize(problem, guess))
        kept.append(copy_horizon_qp(hc))
        kept_fresh.append(fresh.linearize(problem, guess))
    assert kept[-1].Hy is not lin.linearize(*problems[0]).Hy  # a copy, not the buffer
    for (problem, guess), hk, hf in zip(problems, kept, kept_fresh, strict=True):
        hn = numpy_lin.linearize(problem, guess)
        assert_same(hk, hn)
        assert_same(hf, hn)
    # Another horizon length, then the model's step changed (set_step).
    short = Trajectory(problems[0][1].z[:11].copy(), problems[0][1].w[:10].copy())
    p_short = MpcProblem(short.z[0], ref, win)
    assert_same(lin.linearize(p_short, short), numpy_lin.linearize(p_short, short))
    model.set_step(0.02)
    assert_same(lin.linearize(*problems[0]), numpy_lin.linearize(*problems[0]))
    model.set_step(model.cfg.h)


def test_other_ocp_constants_match_numpy():
    """A short horizon with another Huber width, braking, damping and PD gains."""
    rng = np.random.default_rng(7)
    q0, ref, win = standard(KIN_TOOL)
    cfg = OcpConfig(N=12, T=0.3, huber_delta=0.2, sdot_brake=3.0, pinv_damping=0.1,
                    kp=pp.KP * 0.5, kd=pp.KD * 2.0, s_final=0.9)
    model = MpicModel(KIN_TOOL, cfg)
    for s_range in [(0.4, 1.0), (0.8, 1.2)]:
        guess = random_guess(rng, cfg.N, q0, s_range)
        check(model, MpcProblem(guess.z[0], ref, win), guess)


def test_compiled_kinematics_matches_the_numpy_chain():
    rng = np.random.default_rng(8)
    q = rng.uniform(pp.Q_MIN, pp.Q_MAX, (25, 7))
    for kin in (PandaKinematics(), KIN_MOVED):
        K = len(q)
        out = [np.empty((K, 3)), np.empty((K, 3, 3)), np.empty((K, 6, 7)), np.empty((K, 3)),
               np.empty((K, 3, 7))]
        chain_kinematics_into(q, *chain_constants(kin), *out)
        ref = kin.evaluate(q)
        expected = (ref.p_tcp, ref.R_tcp, ref.J_tcp, ref.p_elbow, ref.J_elbow)
        for a, b in zip(out, expected, strict=True):
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-14)


def test_the_sqp_with_the_compiled_linearizer_gives_the_same_plan():
    kin = PandaKinematics()
    ref, win, _ = single_line(kin, pp.Q_HOME, [0.0, 0.1, 0.05],
                              elbow_upper=np.array([INF, INF, 0.7]))
    model = MpicModel(kin)
    z = np.zeros(NX)
    z[IQ] = z[IQD] = pp.Q_HOME
    N = model.cfg.N
    guess = Trajectory(np.tile(z, (N + 1, 1)), np.zeros((N, NU)))
    problem = MpcProblem(z, ref, win)
    a = SqpSolver(model).solve(problem, guess, max_sqp_iter=3)
    b = SqpSolver(model, linearizer=CompiledLinearizer(model)).solve(problem, guess,
                                                                       max_sqp_iter=3)
    assert a.ok and b.ok and a.sqp_iterations == b.sqp_iterations
    np.testing.assert_allclose(b.traj.z, a.traj.z, rtol=0, atol=1e-7)
    assert b.cost == pytest.approx(a.cost, rel=1e-8)
