"""The peer problem (docs/peer_problem.md): its numbers, its noisy plant and a short run."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from mpic_drake.cli.bench_mpc import run_peer
from mpic_drake.mpc import peer
from mpic_drake.mpc.peer import NoisyModelPlant, PeerProblem, path, sampled_path


def test_the_peer_problems_numbers():
    problem = PeerProblem()
    assert problem.elbow_z_max == pytest.approx(0.67927, abs=1e-5)  # as the peer states it
    grid = np.linspace(0, 1, peer.PATH_SAMPLES)
    np.testing.assert_allclose(sampled_path(grid, problem.p0), path(grid, problem.p0))
    mid = 0.5 * (grid[3] + grid[4])
    np.testing.assert_allclose(sampled_path(mid, problem.p0),
                               0.5 * (path(grid[3], problem.p0) + path(grid[4], problem.p0)))
    # The reference the MPC tracks is that interpolant. Its slopes are the segments' slopes
    # interpolated between grid points (TabulatedPathReference), so inside a segment they are
    # within a fraction of a percent of the interpolant's own.
    s = np.array([0.0, 0.013, 0.5, 0.777, 1.0])
    ref = problem.reference.evaluate(s)
    np.testing.assert_allclose(ref.p, sampled_path(s, problem.p0), atol=1e-12)
    eps = 1e-6
    slope = (sampled_path(0.013 + eps, problem.p0) - sampled_path(0.013 - eps, problem.p0)) / (
        2 * eps)
    np.testing.assert_allclose(ref.dp_ds[1], slope, rtol=5e-3)


def test_the_noisy_plant_adds_the_peers_noise_sequence():
    """With ``q_d = q0`` held, the error obeys ``e+ = phi e + n_k``, n_k the k-th noise row."""
    problem = PeerProblem()
    b = DiagramBuilder()
    plant = b.AddSystem(NoisyModelPlant(problem.kin, peer.Q0))
    src = b.AddSystem(ConstantVectorSource(np.concatenate([peer.Q0, np.zeros(7)])))
    b.Connect(src.get_output_port(), plant.GetInputPort("desired_state"))
    diagram = b.Build()
    sim = Simulator(diagram)
    sim.AdvanceTo(0.0055)  # steps at 0, 1, ..., 5 ms
    q = plant.GetOutputPort("robot_state").Eval(plant.GetMyContextFromRoot(
        sim.get_context()))[:7]
    noise = np.random.default_rng(0).normal(0, 1e-5, (20000, 7))
    phi = np.exp(-np.asarray(plant._stepper.K_D) * 1e-3)
    e = np.zeros(7)
    for k in range(6):
        e = phi * e + noise[k]
    np.testing.assert_allclose(q - peer.Q0, e, atol=1e-15)


def test_a_short_peer_run_moves_along_the_path_within_every_bound():
    res = run_peer("rti", cycles=60, verbose=False)
    assert res["final_s"] > 0.05
    assert res["rms_tracking_mm"] < 2.0
    assert all(v == 0.0 for v in res["max_violation"].values()), res["max_violation"]
