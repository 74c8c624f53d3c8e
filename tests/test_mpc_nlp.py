"""The real-time QP path against the exact NLP (SNOPT through Drake) on a frozen problem."""

import numpy as np
import pytest
from pydrake.solvers import SnoptSolver

from mpic_drake.messages import INF
from mpic_drake.mpc.backends import make_solver
from mpic_drake.mpc.cost import plan_cost
from mpic_drake.mpc.linearize import MpcProblem
from mpic_drake.mpc.ocp import IS, NU, NX, MpicModel, Trajectory
from mpic_drake.mpc.osqp_workspace import OsqpQpSolver, OsqpSettings
from mpic_drake.mpc.problems import single_line
from mpic_drake.mpc.sqp import SqpSolver
from mpic_drake.robot import panda_params as pp
from mpic_drake.robot.kinematics import PandaKinematics


@pytest.fixture(scope="module")
def frozen_problem():
    """A problem 0.3 s into a line with an elbow bound and a TCP speed bound, psi frozen."""
    kin = PandaKinematics()
    q0 = pp.Q_HOME
    ref, win, _ = single_line(kin, q0, [0.0, 0.15, 0.05],
                              elbow_upper=np.array([INF, INF, 0.655]), tcp_speed_max=0.3)
    model = MpicModel(kin)
    rti = SqpSolver(model)
    z = np.zeros(NX)
    z[:7] = z[7:14] = q0
    guess = Trajectory(np.tile(z, (model.cfg.N + 1, 1)), np.zeros((model.cfg.N, NU)))
    state = None
    for step in range(30):
        res = rti.solve(MpcProblem(z.copy(), ref, win), guess, 5 if step == 0 else 1,
                        state=state)
        state = res.state
        z = res.traj.shifted(0.01, model.h).z[0]  # the model itself as the plant
        guess = res.traj.shifted(0.01, model.h, z)
    return model, MpcProblem(z.copy(), ref, win, guess.z[:, IS].copy()), guess


def test_rti_converged_and_snopt_agree_on_the_cost(frozen_problem):
    if not SnoptSolver().available():
        pytest.skip("SNOPT not in this Drake build")
    model, problem, guess = frozen_problem
    tight = SqpSolver(model, lambda qp: OsqpQpSolver(qp, OsqpSettings(
        eps_abs=1e-7, eps_rel=1e-7, max_iter=20000, polish=True)))
    r_rti = tight.solve(problem, guess, max_sqp_iter=10, tol=1e-6)
    r_nlp = make_solver("snopt", model).solve(problem, guess)
    assert r_rti.ok and r_nlp.ok
    cost = lambda traj: plan_cost(model.cfg, model, traj, problem.reference,  # noqa: E731
                                  problem.window, problem.mp_index_s)
    assert r_rti.cost == pytest.approx(r_nlp.cost, rel=0.02)
    assert cost(r_rti.traj) == pytest.approx(cost(r_nlp.traj), rel=0.02)
    # The elbow starts above its bound (soft constraint) at the top of its self-motion circle,
    # where it cannot drop fast without moving the TCP; both plans bring it down alike.
    el_rti = model.kin.evaluate(r_rti.traj.z[:, :7]).p_elbow[:, 2]
    el_nlp = model.kin.evaluate(r_nlp.traj.z[:, :7]).p_elbow[:, 2]
    assert el_rti[0] > 0.655
    np.testing.assert_allclose(el_rti, el_nlp, atol=1e-4)
    assert np.all(np.diff(el_rti) < 0)


def test_nlp_rejects_unknown_solver(frozen_problem):
    model = frozen_problem[0]
    with pytest.raises(ValueError, match="'cplex'"):
        make_solver("cplex", model)
