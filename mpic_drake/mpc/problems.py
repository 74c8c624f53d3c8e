"""Hand-made MP sequences for the MPC's tests and benchmark (no DMPs, no sequencer needed).

Straight Cartesian lines with a constant orientation and, optionally, a constant wrench
reference; weights for Cartesian motion control and hybrid force/motion control (force along
world z, motion in x, y and the orientation), as the paper's MPs use them (§III).
"""

from __future__ import annotations

import numpy as np

from mpic_drake.dmp.tabulated import MpTable, TabulatedPathReference
from mpic_drake.messages import INF, MpSpec, MpWindow
from mpic_drake.robot.kinematics import PandaKinematics
from mpic_drake.so3 import rot_to_quat

# Weights of a Cartesian motion MP: position (m), rotation (vector part of the error quaternion).
Q_P_MOTION = np.array([1e5, 1e5, 1e5, 1e4, 1e4, 1e4])
R_MOTION = np.full(7, 0.1)
# Hybrid force/motion: z position free, force along world z.
Q_P_HYBRID = np.array([1e5, 1e5, 0.0, 1e4, 1e4, 1e4])
Q_F_HYBRID = np.array([0.0, 0.0, 2e6, 0.0, 0.0, 0.0])


def tcp_pose(kin: PandaKinematics, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """TCP position (3,) and quaternion (4,) at ``q``."""
    k = kin.evaluate(np.asarray(q, dtype=float)[None])
    return k.p_tcp[0], rot_to_quat(k.R_tcp)[0]


def line_table(p0, p1, quat, wrench=None, grid: int = 101) -> MpTable:
    """A straight line from ``p0`` to ``p1`` at constant orientation (slopes per ``s_loc``)."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    sl = np.linspace(0.0, 1.0, grid)[:, None]
    kw = {}
    if wrench is not None:
        kw = dict(wrench=np.tile(np.asarray(wrench, float), (grid, 1)),
                  dwrench=np.zeros((grid, 6)))
    return MpTable(p=p0 + sl * (p1 - p0), dp=np.tile(p1 - p0, (grid, 1)),
                   quat=np.tile(np.asarray(quat, float), (grid, 1)), omega=np.zeros((grid, 3)),
                   **kw)


def motion_mp(name: str, s0: float, s1: float, **kw) -> MpSpec:
    """A Cartesian motion MP."""
    base = dict(Q_p=Q_P_MOTION, R=R_MOTION, Q_s=10.0, Q_sdot=10.0, R_s=1e-2, sdot_ref=0.5,
                qdot_d_max=np.full(7, 0.5))
    base.update(kw)
    return MpSpec(name, s0, s1, **base)


def hybrid_mp(name: str, s0: float, s1: float, K_e: float = 1e4, **kw) -> MpSpec:
    """A hybrid force/motion MP: force along world z, motion in the rest."""
    base = dict(Q_p=Q_P_HYBRID, Q_F=Q_F_HYBRID, R=R_MOTION, Q_s=10.0, Q_sdot=10.0, R_s=1e-2,
                sdot_ref=0.5, K_e=np.full(6, K_e), force_axes=[0, 0, 1, 0, 0, 0],
                qdot_d_max=np.full(7, 0.5), F_max=np.array([INF, INF, 50.0, INF, INF, INF]))
    base.update(kw)
    return MpSpec(name, s0, s1, **base)


def single_line(kin: PandaKinematics, q0: np.ndarray, delta, **mp_kw):
    """One motion MP along ``p(q0) + s * delta``; returns (reference, window, p_goal)."""
    p0, quat = tcp_pose(kin, q0)
    p1 = p0 + np.asarray(delta, float)
    ref = TabulatedPathReference([0.0, 1.0], [line_table(p0, p1, quat)])
    win = MpWindow([0.0, 1.0], [motion_mp("line", 0.0, 1.0, **mp_kw)])
    return ref, win, p1


def standard_sequence(kin: PandaKinematics, q0: np.ndarray, z_plane: float,
                      f_z: float = -5.0, elbow_z_max: float | None = None):
    """The benchmark's task: move, descend to a plane, slide on it pressing with ``f_z``.

    MPs: ``[0, 0.3]`` free Cartesian motion sideways, back and up (the elbow rises),
    ``[0.3, 0.5]`` approach to 5 mm above the plane, ``[0.5, 1]`` hybrid slide with force
    control along z (the reference position keeps
    the tool 3 mm inside the plane's surface so that contact is kept).

    Returns:
        (reference, window, waypoints)
    """
    p0, quat = tcp_pose(kin, q0)
    a = p0 + np.array([-0.05, 0.10, 0.05])
    b = np.array([a[0], a[1], z_plane + 0.005])
    c = b + np.array([0.08, 0.0, -0.008])
    wrench = np.array([0.0, 0.0, f_z, 0.0, 0.0, 0.0])
    tables = [line_table(p0, a, quat), line_table(a, b, quat), line_table(b, c, quat, wrench)]
    bounds = [0.0, 0.3, 0.5, 1.0]
    extra = {}
    if elbow_z_max is not None:
        extra = dict(elbow_upper=np.array([INF, INF, elbow_z_max]))
    mps = [motion_mp("move", 0.0, 0.3, **extra), motion_mp("approach", 0.3, 0.5, **extra),
           hybrid_mp("slide", 0.5, 1.0, **extra)]
    return TabulatedPathReference(bounds, tables), MpWindow(bounds, mps), (p0, a, b, c)
