"""The bundled model's MultibodyPlant against the numpy DH chain of mpic_drake.robot.kinematics."""

import numpy as np
import pytest
from pydrake.multibody.tree import JacobianWrtVariable

from mpic_drake.robot import panda_params as pp
from mpic_drake.robot.ik import solve_tcp_ik
from mpic_drake.robot.kinematics import PandaKinematics
from mpic_drake.station.build import make_controller_plant
from mpic_drake.station.config import TOOLS

RNG = np.random.default_rng(20190401)
Q_RANDOM = RNG.uniform(pp.Q_MIN, pp.Q_MAX, size=(25, 7))


@pytest.fixture(scope="module", params=sorted(TOOLS))
def arm(request):
    plant, models = make_controller_plant(request.param)
    context = plant.CreateDefaultContext()
    X_FT = plant.CalcRelativeTransform(context, plant.GetFrameByName("panda_link8"),
                                       models.tcp_frame).GetAsMatrix4()
    return plant, models, context, PandaKinematics(X_FT)


def test_link_poses_match_the_dh_chain(arm):
    plant, _, context, kin = arm
    X_links = kin.link_poses(Q_RANDOM)
    worst = 0.0
    for k, q in enumerate(Q_RANDOM):
        plant.SetPositions(context, q)
        for i in range(1, 9):
            X = plant.CalcRelativeTransform(context, plant.world_frame(),
                                            plant.GetFrameByName(f"panda_link{i}"))
            err = np.abs(X.GetAsMatrix4() - X_links[k, i - 1]).max()
            worst = max(worst, err)
    assert worst <= 1e-9


def test_tcp_pose_elbow_and_jacobians_match_the_plant(arm):
    plant, models, context, kin = arm
    chain = kin.evaluate(Q_RANDOM)
    world = plant.world_frame()
    elbow = plant.GetFrameByName("panda_link4")
    for k, q in enumerate(Q_RANDOM):
        plant.SetPositions(context, q)
        X_WT = plant.CalcRelativeTransform(context, world, models.tcp_frame)
        np.testing.assert_allclose(chain.p_tcp[k], X_WT.translation(), atol=1e-9)
        np.testing.assert_allclose(chain.R_tcp[k], X_WT.rotation().matrix(), atol=1e-9)
        J = plant.CalcJacobianSpatialVelocity(context, JacobianWrtVariable.kV, models.tcp_frame,
                                              np.zeros(3), world, world)
        np.testing.assert_allclose(chain.J_tcp[k], np.vstack([J[3:], J[:3]]), atol=1e-9)
        p_elbow = plant.CalcRelativeTransform(context, world, elbow).translation()
        np.testing.assert_allclose(chain.p_elbow[k], p_elbow, atol=1e-9)
        J_e = plant.CalcJacobianTranslationalVelocity(context, JacobianWrtVariable.kV, elbow,
                                                      np.zeros(3), world, world)
        np.testing.assert_allclose(chain.J_elbow[k], J_e, atol=1e-9)


def test_tcp_ik_reaches_a_pose_with_the_tool_down(arm):
    _, _, _, kin = arm
    target = np.array([0.55, 0.08, 0.06])
    q = solve_tcp_ik(kin, target)
    X = kin.tcp_pose(q)[0]
    np.testing.assert_allclose(X[:3, 3], target, atol=1e-6)
    np.testing.assert_allclose(X[:3, 2], [0, 0, -1], atol=1e-6)
    assert np.all(q >= pp.Q_MIN) and np.all(q <= pp.Q_MAX)
    with pytest.raises(ValueError, match="not reached"):
        solve_tcp_ik(kin, [2.0, 0.0, 0.5])
