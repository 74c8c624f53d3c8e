"""Inverse kinematics on the DH chain of :mod:`mpic_drake.robot.kinematics`: a TCP pose, a TCP pose
with the elbow's height, the lowest elbow a TCP pose allows, and a joint path along which the TCP
moves on a straight line.

Hand-written least squares (scipy) on the numpy chain rather than Drake's ``InverseKinematics``,
which solves the same TCP pose problem about 50x faster (docs/architecture.md §8.1): the planned
paths, hence every showcase figure, are these solutions, and another solver lands on another
point of the arm's self-motion manifold (~1e-3 rad away). Switching is a separate change with
the figures re-verified.
"""

from __future__ import annotations

import numpy as np

from mpic_drake.robot import panda_params as pp
from mpic_drake.robot.kinematics import PandaKinematics


def solve_tcp_ik(kinematics: PandaKinematics, p_WT, R_WT=None, q_seed=None,
                 q_nominal=None, nominal_weight: float = 1e-3) -> np.ndarray:
    """Joint configuration that puts the TCP at ``p_WT`` with orientation ``R_WT``.

    Two Gauss-Newton stages on the DH chain (scipy least squares within the joint limits): the
    pose task plus a small pull towards ``q_nominal`` (resolves the redundancy), then the pose
    task alone from there.

    Args:
        kinematics: the station's PandaKinematics (with its X_FT).
        p_WT: (3,) TCP position in world.
        R_WT: (3, 3) TCP orientation (default: tool pointing down, x along world x).
        q_seed: start (default ``panda_params.Q0_ABOVE_BOARD``).
        q_nominal: redundancy preference (default q_seed).
        nominal_weight: weight of that preference in the first stage.

    Returns:
        (7,) joint positions.

    Raises:
        ValueError: if the pose is not reached within 0.1 mm / 1 mrad.
    """
    from scipy.optimize import least_squares

    p_d = np.asarray(p_WT, dtype=float)
    R_d = np.diag([1.0, -1.0, -1.0]) if R_WT is None else np.asarray(R_WT, dtype=float)
    q_seed = np.asarray(pp.Q0_ABOVE_BOARD if q_seed is None else q_seed, dtype=float)
    q_nom = q_seed if q_nominal is None else np.asarray(q_nominal, dtype=float)
    lo, hi = pp.Q_MIN + 1e-3, pp.Q_MAX - 1e-3

    def pose_residual(q):
        X = kinematics.tcp_pose(q)[0]
        return np.concatenate([X[:3, 3] - p_d, 0.1 * (X[:3, :3] - R_d).ravel()])

    tol = dict(xtol=1e-15, ftol=1e-15, gtol=1e-15)
    q = least_squares(lambda q: np.concatenate([pose_residual(q), nominal_weight * (q - q_nom)]),
                      np.clip(q_seed, lo, hi), bounds=(lo, hi), **tol).x
    q = least_squares(pose_residual, q, bounds=(lo, hi), **tol).x
    X = kinematics.tcp_pose(q)[0]
    e_p = np.linalg.norm(X[:3, 3] - p_d)
    e_R = np.linalg.norm(X[:3, :3] - R_d)
    if e_p > 1e-4 or e_R > 1e-3:
        raise ValueError(f"solve_tcp_ik: pose {p_d} not reached (error {e_p:.2e} m, {e_R:.2e})")
    return q


def straight_tcp_joint_path(kin, q_start, q_goal, n: int = 41,
                            max_rate: float | None = None) -> np.ndarray | None:
    """Joint configurations from ``q_start`` to ``q_goal`` along which the TCP moves on a straight
    line (orientation slerped) and the elbow's height is drawn linearly towards its goal (from
    the top of its self-motion circle it follows late: it hardly moves there).

    Why not interpolate the joints: the move to the demonstration's start with the elbow turned
    down under a bound (:func:`elbow_down_ik`) changes the joints by up to ~1 rad, and the
    straight joint-space line between the two configurations swings the TCP down onto the
    board (docs/architecture.md §8.1). Here each point is the inverse kinematics of its TCP pose
    and elbow height, seeded by the previous point and drawn towards ``q_goal`` increasingly
    (``tau^2``), so the path is continuous and ends on ``q_goal`` itself, not on another point
    of the self-motion manifold (that pull bends the TCP's line slightly).

    Args:
        kin: the station's kinematics.
        q_start, q_goal: (7,) end configurations.
        n: number of points on the path.
        max_rate: if given, give up (return None) as soon as a step changes a joint by more
            than ``max_rate / (n - 1)`` rad (a peak ``|dq/dtau|`` over ``max_rate``).

    Returns:
        (n, 7) configurations, the first ``q_start`` and the last ``q_goal``; or None.
    """
    from scipy.spatial.transform import Rotation, Slerp

    q_start, q_goal = np.asarray(q_start, float), np.asarray(q_goal, float)
    c = kin.evaluate(np.stack([q_start, q_goal]))
    slerp = Slerp([0.0, 1.0], Rotation.from_matrix(c.R_tcp))
    path = [q_start]
    for tau in np.linspace(0.0, 1.0, n)[1:-1]:
        p_d = c.p_tcp[0] + tau * (c.p_tcp[1] - c.p_tcp[0])
        R_d = slerp([tau]).as_matrix()[0]
        z_d = c.p_elbow[0, 2] + tau * (c.p_elbow[1, 2] - c.p_elbow[0, 2])

        def pull(x, w=0.1 * tau**2, q_prev=path[-1]):
            return np.concatenate([1e-3 * (x - q_prev), w * (x - q_goal)])

        path.append(tcp_elbow_ik(kin, p_d, R_d, z_d, path[-1], pull))
        if max_rate is not None and np.max(np.abs(path[-1] - path[-2])) * (n - 1) > max_rate:
            return None
    path.append(q_goal)
    if max_rate is not None and np.max(np.abs(path[-1] - path[-2])) * (n - 1) > max_rate:
        return None
    return np.array(path)


def tcp_elbow_ik(kin, p_d, R_d, z_d: float, q_init, extra=None) -> np.ndarray:
    """Bounded least squares (within the joint limits, less 1 mrad) on the TCP pose
    ``(p_d, R_d)`` and the elbow's height ``z_d``, orientation and elbow weighted 0.1 against the
    position (m), from ``q_init``.

    Args:
        kin: the station's kinematics.
        p_d, R_d: (3,), (3, 3) the TCP pose.
        z_d: the elbow's height (m).
        q_init: (7,) the start (clipped into the bounds).
        extra: a function ``q -> residuals`` appended to the task's (regularisation), or None.

    Returns:
        (7,) joint positions.
    """
    from scipy.optimize import least_squares

    def residual(q):
        k = kin.evaluate(q[None])
        r = [k.p_tcp[0] - p_d, 0.1 * (k.R_tcp[0] - R_d).ravel(), [0.1 * (k.p_elbow[0, 2] - z_d)]]
        return np.concatenate(r if extra is None else [*r, extra(q)])

    lo, hi = pp.Q_MIN + 1e-3, pp.Q_MAX - 1e-3
    return least_squares(residual, np.clip(q_init, lo, hi), bounds=(lo, hi),
                         xtol=1e-12, ftol=1e-12, gtol=1e-12).x


def elbow_down_ik(kin, p_WT, R_WT, q_init, z_target: float) -> np.ndarray:
    """The TCP pose of ``q_init`` with the elbow turned down its self-motion circle to
    ``z_target`` (or kept where it is if it is lower already).

    Why (paper §III-B, the elbow bound): from the station's start the Panda's elbow sits at the
    top of its self-motion circle, where the elbow's z hardly changes along the null space of the
    TCP Jacobian. The Gauss-Newton linearisation of the MPC then sees no redundancy to lower the
    elbow with and trades TCP accuracy for the bound instead (docs/architecture.md §8.1).
    Starting the demonstrated MPs with the elbow a margin below the bound puts it on the
    circle's flank, where the null space moves it.

    Args:
        kin: the station's kinematics.
        p_WT, R_WT: the TCP pose to keep (the next MP's reference start).
        q_init: (7,) an IK solution of that pose.
        z_target: wanted elbow height (m).

    Returns:
        (7,) joint positions with the TCP at the pose (solve_tcp_ik's tolerance) and the elbow
        at ``z_target`` where the circle reaches that low.
    """
    q_init = np.asarray(q_init, float)
    if kin.evaluate(q_init[None]).p_elbow[0, 2] <= z_target:
        return q_init
    p_d, R_d = np.asarray(p_WT, float), np.asarray(R_WT, float)
    q = tcp_elbow_ik(kin, p_d, R_d, z_target, q_init)
    return solve_tcp_ik(kin, p_d, R_d, q_seed=q, q_nominal=q)


def lowest_elbow_z(kin, p_WT, R_WT, q_init, floor: float = -1.0) -> float:
    """The lowest elbow height (m) among the IK solutions of a TCP pose near ``q_init``.

    With the TCP pose fixed the 7-joint arm keeps one degree of freedom, the self-motion that
    turns the elbow on its circle around the shoulder-wrist line; this walks the elbow down that
    circle (:func:`elbow_down_ik` towards ``floor``) until it stops: at the circle's lowest
    point or where a joint limit ends the circle. The solution is polished to the pose, so the
    height returned is that of a configuration the arm can take.

    Args:
        kin: the station's kinematics.
        p_WT, R_WT: (3,), (3, 3) the TCP pose.
        q_init: (7,) an IK solution of that pose (the branch of the circle walked).
        floor: the height aimed at (m), below any the circle can reach.

    Returns:
        The elbow's z (m) at the lowest configuration found.
    """
    q = np.asarray(q_init, float)
    z = float(kin.evaluate(q[None]).p_elbow[0, 2])
    for _ in range(4):  # a few steps: the least squares trades the pose against a far target
        q_new = elbow_down_ik(kin, p_WT, R_WT, q, max(floor, z - 0.25))
        z_new = float(kin.evaluate(q_new[None]).p_elbow[0, 2])
        if z_new > z - 1e-4:
            break
        q, z = q_new, z_new
    return z
