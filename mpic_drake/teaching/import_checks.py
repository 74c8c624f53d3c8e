"""What an imported recording means, checked: its pose against FK(q), its quaternion order, the
sign of its wrench; and the helpers that bring a log into the project's frames.

A recording made elsewhere can be well formed (:mod:`mpic_drake.teaching.recording` checks
shapes, time, finite values, unit quaternions) and still mean something else than the project
reads into it (docs/architecture.md §3, §5): the pose of the flange or of the Franka Hand's TCP
instead of the tool's TCP, quaternions in ``(x, y, z, w)`` order, the wrench acting on the robot
instead of the one it exerts. :func:`check_recording` finds these:

* errors (:class:`~mpic_drake.teaching.recording.DemonstrationError`): joint positions outside
  the Panda's range; a TCP pose that differs from ``FK(q)`` of the named tool by more than
  :data:`POSITION_TOL_M` or :data:`ANGLE_TOL_RAD` at its worst row, with the frame or the
  quaternion order that would match it;
* warnings (returned): a wrench whose ``f_z`` is positive while the tool rests on or descends
  onto a surface (pressing down reads ``f_z < 0``).

Rows are counted from 1 (the CSV data row, the sample index + 1 of an ``.npz``).

Helpers: :func:`tcp_from_flange` maps a pose log of the flange or of another frame fixed to it
(:data:`FRANKA_HAND_TCP`, libfranka's default ``O_T_EE``) to the tool's TCP; :func:`q_from_poses`
computes ``q`` by inverse kinematics for a log of poses only, and
:func:`demonstration_from_poses` builds the whole demonstration from one.
"""

from __future__ import annotations

import functools

import numpy as np

from mpic_drake import so3
from mpic_drake.robot import panda_params as pp
from mpic_drake.robot.kinematics import PandaKinematics
from mpic_drake.teaching.recording import Demonstration, DemonstrationError

#: Worst-row position mismatch (m) accepted between the recorded TCP pose and FK(q).
POSITION_TOL_M = 5e-3
#: Worst-row orientation mismatch (rad) accepted between the recorded TCP pose and FK(q).
ANGLE_TOL_RAD = 0.05
#: Joint positions may exceed the Panda's range by this much (rad) before they are an error.
JOINT_RANGE_MARGIN = 0.02

#: Pose of the Franka Hand's TCP in the flange ``panda_link8``: 0.1034 m along the flange's z,
#: turned by -45 deg about it; libfranka's ``O_T_EE`` with the default end effector is this frame.
FRANKA_HAND_TCP = np.array([[np.sqrt(0.5), np.sqrt(0.5), 0.0, 0.0],
                            [-np.sqrt(0.5), np.sqrt(0.5), 0.0, 0.0],
                            [0.0, 0.0, 1.0, 0.1034],
                            [0.0, 0.0, 0.0, 1.0]])


@functools.cache
def _tool_in_flange(tool: str) -> tuple[tuple[float, ...], ...]:
    from mpic_drake.station.build import FLANGE_FRAME, make_controller_plant

    plant, _ = make_controller_plant(tool)
    X = plant.CalcRelativeTransform(plant.CreateDefaultContext(),
                                    plant.GetFrameByName(FLANGE_FRAME),
                                    plant.GetFrameByName("tcp")).GetAsMatrix4()
    return tuple(map(tuple, X))


def tool_in_flange(tool: str) -> np.ndarray:
    """``X_FT`` (4, 4) of a station tool: its TCP in the flange, from the tool models.

    The same value as ``Station.X_FT`` of a station with that tool; it builds the arm and tool
    plant once per tool (no station).

    Raises:
        ValueError: an unknown tool, naming the valid ones.
    """
    from mpic_drake.station.config import TOOLS

    if tool not in TOOLS:
        raise ValueError(f"unknown tool {tool!r}, valid tools: {', '.join(sorted(TOOLS))}")
    return np.array(_tool_in_flange(tool))


def _tools() -> list[str]:
    from mpic_drake.station.config import TOOLS

    return sorted(TOOLS)


# ------------------------------------------------------------------------------------------------
# Poses
# ------------------------------------------------------------------------------------------------


def pose_matrices(poses) -> np.ndarray:
    """(K, 7) poses ``[x, y, z, qw, qx, qy, qz]`` -> (K, 4, 4) homogeneous transforms."""
    poses = np.atleast_2d(np.asarray(poses, dtype=float))
    if poses.ndim != 2 or poses.shape[1] != 7:
        raise ValueError(f"poses must have shape (K, 7) [x, y, z, qw, qx, qy, qz], got "
                         f"{poses.shape}")
    X = np.zeros((len(poses), 4, 4))
    X[:, :3, :3] = so3.quat_to_rot(so3.check_quats(poses[:, 3:], "pose quaternions"))
    X[:, :3, 3] = poses[:, :3]
    X[:, 3, 3] = 1.0
    return X


def pose_vectors(X: np.ndarray, like=None) -> np.ndarray:
    """(K, 4, 4) transforms -> (K, 7) poses; quaternion signs follow ``like`` where given
    (else kept continuous from row to row)."""
    quat = so3.rot_to_quat(X[:, :3, :3])
    if like is None:
        quat = so3.make_sign_continuous(quat)
    else:
        quat *= np.where(np.sum(quat * np.asarray(like)[:, 3:], axis=1) < 0, -1.0, 1.0)[:, None]
    return np.column_stack([X[:, :3, 3], quat])


def swap_quaternion_order(poses) -> np.ndarray:
    """Poses whose quaternion columns hold ``(x, y, z, w)``, reordered to ``(w, x, y, z)``."""
    poses = np.asarray(poses, dtype=float)
    return np.column_stack([poses[:, :3], poses[:, 6], poses[:, 3:6]])


def tcp_from_flange(poses, tool: str, X_FL=None) -> np.ndarray:
    """The project's TCP poses from a log of the flange (or of a frame ``L`` fixed to it).

    ``X_WT = X_WL X_FL^-1 X_FT``, with ``X_FT`` the tool's TCP in the flange
    (:func:`tool_in_flange`, docs/architecture.md §3).

    Args:
        poses: (K, 7) logged poses ``[x, y, z, qw, qx, qy, qz]`` of frame ``L`` in the base frame.
        tool: the station tool ("peg", "rj45", "audio").
        X_FL: (4, 4) pose of the logged frame in the flange ``panda_link8``; default identity
            (a flange log); :data:`FRANKA_HAND_TCP` for libfranka's default ``O_T_EE``.

    Returns:
        (K, 7) TCP poses, quaternion signs as in ``poses``.
    """
    X_FL = np.eye(4) if X_FL is None else np.asarray(X_FL, dtype=float)
    X_LT = np.linalg.inv(X_FL) @ tool_in_flange(tool)
    poses = np.atleast_2d(np.asarray(poses, dtype=float))
    return pose_vectors(pose_matrices(poses) @ X_LT, like=poses)


def _pose_errors(X_a: np.ndarray, X_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row: position distance (m) and rotation angle (rad) between two pose batches."""
    dp = np.linalg.norm(X_a[:, :3, 3] - X_b[:, :3, 3], axis=1)
    c = 0.5 * (np.einsum("kij,kij->k", X_a[:, :3, :3], X_b[:, :3, :3]) - 1.0)
    return dp, np.arccos(np.clip(c, -1.0, 1.0))


# ------------------------------------------------------------------------------------------------
# Checks
# ------------------------------------------------------------------------------------------------


def check_recording(demo: Demonstration, tool: str | None = None, source: str | None = None,
                    position_tol: float = POSITION_TOL_M,
                    angle_tol: float = ANGLE_TOL_RAD) -> list[str]:
    """Checks what a recording means (module docstring); raises on errors, returns warnings.

    Args:
        demo: the demonstration.
        tool: the tool whose TCP ``tcp_pose`` is (default: ``demo.metadata["tool"]``).
        source: the file, for the messages (default the metadata's ``source``).
        position_tol, angle_tol: the worst-row mismatch (m, rad) accepted against FK(q).

    Returns:
        Warnings, one line each, naming the source.

    Raises:
        DemonstrationError: joint positions outside the Panda's range, a pose that does not
            match FK(q); the message says by how much, at which row, and what would match.
    """
    source = str(source or demo.metadata.get("source") or "demonstration")
    tool = tool if tool is not None else demo.metadata.get("tool")
    if tool is not None and tool not in _tools():
        raise DemonstrationError(f"{source}: metadata 'tool' = {tool!r} is not a station tool "
                                 f"({', '.join(_tools())})")
    check_joint_range(demo.q, source)
    warnings = check_pose_against_fk(demo, tool, source, position_tol, angle_tol)
    return warnings + check_wrench_sign(demo, source)


def check_joint_range(q, source: str) -> None:
    """Joint positions within the Panda's range (by :data:`JOINT_RANGE_MARGIN`).

    Raises:
        DemonstrationError: naming the joint, the row and the value (and degrees, if they look
            like degrees).
    """
    q = np.asarray(q, dtype=float)
    excess = np.maximum(pp.Q_MIN - q, q - pp.Q_MAX)
    if np.max(excess) <= JOINT_RANGE_MARGIN:
        return
    row, j = (int(i) for i in np.unravel_index(np.argmax(excess), excess.shape))
    hint = (" (are the joint positions in degrees? the project's unit is rad)"
            if np.max(np.abs(q)) > 2.0 * np.pi else "")
    raise DemonstrationError(
        f"{source}: q{j + 1} = {float(q[row, j]):.4g} rad at row {row + 1} is outside the "
        f"Panda's range [{float(pp.Q_MIN[j]):.4g}, {float(pp.Q_MAX[j]):.4g}]{hint}")


def _frames(tool: str | None) -> list[tuple[str, np.ndarray, str]]:
    """Frames a pose log may hold: (name, X_F-frame, what to do about it)."""
    use = f"tcp_from_flange(poses, '{tool or 'TOOL'}'"
    frames = [("the flange (panda_link8)", np.eye(4),
               f"did you log the flange instead of the TCP? use {use})"),
              ("the Franka Hand's TCP (libfranka's O_T_EE)", FRANKA_HAND_TCP,
               f"did you log the hand's TCP instead of the tool's? use {use}, "
               "X_FL=FRANKA_HAND_TCP)")]
    frames += [(f"the TCP of tool '{other}'", tool_in_flange(other),
                f"is the recording's tool '{other}'? (metadata 'tool')")
               for other in _tools() if other != tool]
    return frames


def _match(X_WF, X_FL, readings, position_tol, angle_tol):
    """The closest reading ``(name, X)`` within tolerance of ``FK(q) X_FL``: (name, mm, deg)."""
    X_fk = X_WF @ X_FL
    hits = []
    for name, X in readings:
        dp, da = _pose_errors(X_fk, X)
        if dp.max() <= position_tol and da.max() <= angle_tol:
            hits.append((name, 1e3 * float(dp.max()), float(np.degrees(da.max()))))
    return min(hits, key=lambda h: (h[1], h[2])) if hits else None


def check_pose_against_fk(demo: Demonstration, tool: str | None, source: str,
                          position_tol: float = POSITION_TOL_M,
                          angle_tol: float = ANGLE_TOL_RAD) -> list[str]:
    """The recorded TCP pose against ``FK(q)`` of ``tool``'s TCP (module docstring).

    Without a tool, the pose must match one tool's TCP (a warning names it).

    Returns:
        Warnings.

    Raises:
        DemonstrationError: the worst position and angle mismatch with their rows, and the frame
            or quaternion order that matches, if one does.
    """
    X_WF = PandaKinematics().tcp_pose(demo.q)
    readings = [("", pose_matrices(demo.tcp_pose)),
                ("as (x, y, z, w)", pose_matrices(swap_quaternion_order(demo.tcp_pose)))]
    if tool is None:
        hits = [(hit[1], other) for other in _tools()
                if (hit := _match(X_WF, tool_in_flange(other), readings[:1], position_tol,
                                  angle_tol))]
        if hits:
            return [f"{source}: warning: metadata names no 'tool'; tcp_pose matches FK(q) of "
                    f"the TCP of tool '{min(hits)[1]}' (give it as metadata 'tool')"]
        what = "any tool's TCP (metadata names no 'tool')"
    else:
        dp, da = _pose_errors(X_WF @ tool_in_flange(tool), readings[0][1])
        if dp.max() <= position_tol and da.max() <= angle_tol:
            return []
        what = f"the TCP of tool '{tool}': {_mismatch(dp, da, position_tol, angle_tol)}"
    raise DemonstrationError(f"{source}: tcp_pose does not match FK(q) of {what}; "
                             f"{_diagnosis(X_WF, tool, readings, position_tol, angle_tol)}")


def _mismatch(dp, da, position_tol, angle_tol) -> str:
    """``12.3 mm at row 4 and 5.0 deg at row 9 at worst (tolerance 5 mm, 2.9 deg)``."""
    i, j = int(np.argmax(dp)), int(np.argmax(da))
    parts = []
    if dp[i] > position_tol:
        parts.append(f"{1e3 * float(dp[i]):.1f} mm at row {i + 1}")
    if da[j] > angle_tol:
        parts.append(f"{float(np.degrees(da[j])):.1f} deg at row {j + 1}")
    return (f"{' and '.join(parts)} at worst (tolerance {1e3 * position_tol:g} mm, "
            f"{float(np.degrees(angle_tol)):.1f} deg)")


def _diagnosis(X_WF, tool, readings, position_tol, angle_tol) -> str:
    """What the recorded pose matches instead: a quaternion order, a frame, or neither."""
    if tool is not None:
        hit = _match(X_WF, tool_in_flange(tool), readings[1:], position_tol, angle_tol)
        if hit:
            return (f"the quaternions match FK when read as (x, y, z, w) (to {hit[1]:.1f} mm, "
                    f"{hit[2]:.1f} deg): reorder the columns to (qw, qx, qy, qz)")
    hits = [(hit, name, advice) for name, X_FL, advice in _frames(tool)
            if (hit := _match(X_WF, X_FL, readings, position_tol, angle_tol))]
    if hits:
        hit, name, advice = min(hits, key=lambda h: (h[0][1], h[0][2]))
        order = (" with its quaternions read as (x, y, z, w) (reorder the columns to "
                 "(qw, qx, qy, qz))" if hit[0] else "")
        return f"the pose matches {name}{order} to {hit[1]:.1f} mm, {hit[2]:.1f} deg: {advice}"
    X_T = X_WF @ tool_in_flange(tool or _tools()[0])
    offset = readings[0][1][:, :3, 3] - X_T[:, :3, 3]
    _, da = _pose_errors(X_T, readings[0][1])
    if np.ptp(offset, axis=0).max() <= 2 * position_tol and da.max() <= angle_tol:
        d = ", ".join(f"{1e3 * float(x) + 0.0:.1f}" for x in np.median(offset, axis=0))
        return (f"the position is off by a constant ({d}) mm: is the pose in the robot's base "
                "frame (panda_link0)?")
    ratio = np.median(np.linalg.norm(readings[0][1][:, :3, 3], axis=1)
                      / np.maximum(np.linalg.norm(X_T[:, :3, 3], axis=1), 1e-9))
    if 300.0 < ratio < 3000.0:
        return f"the positions are {float(ratio):.0f} times FK's: are they in mm? the unit is m"
    return ("neither the flange, the Franka Hand's TCP, another tool's TCP nor the (x, y, z, w) "
            "quaternion order matches: check that q and tcp_pose are sampled together, in the "
            "robot's base frame, as [x, y, z, qw, qx, qy, qz] in m")


def check_quaternion_order(poses, source: str = "poses") -> None:
    """Detects ``(x, y, z, w)`` quaternions in a pose log without ``q``, by their signature.

    Over the board the project's tool points down (tool z = -world z, docs/architecture.md §3):
    its quaternion ``(w, x, y, z)`` has ``w`` near 0. Logged in ``(x, y, z, w)`` order and read
    as ``(w, x, y, z)``, the tool would point up or sideways at every row while the reordered
    reading points down. With ``q``, :func:`check_pose_against_fk` decides instead.

    Raises:
        DemonstrationError: the tool's z axis in both readings at the median row.
    """
    poses = np.atleast_2d(np.asarray(poses, dtype=float))
    z_read = np.median(pose_matrices(poses)[:, 2, 2])
    z_swap = np.median(pose_matrices(swap_quaternion_order(poses))[:, 2, 2])
    if z_swap < -0.9 and z_read > -0.5:
        raise DemonstrationError(
            f"{source}: the quaternions look like (x, y, z, w) order: read as (w, x, y, z) the "
            f"tool's z axis points {'up' if z_read > 0.5 else 'sideways'} (world z component "
            f"{float(z_read):.2f} at the median row), read as (x, y, z, w) it points down "
            f"({float(z_swap):.2f}) as over the board; reorder the columns to (qw, qx, qy, qz)")


def check_wrench_sign(demo: Demonstration, source: str, contact_force: float = 2.0,
                      rising_speed: float = 0.005, min_duration: float = 0.05) -> list[str]:
    """Warns when ``f_z > 0`` where the tool rests on or descends onto a surface.

    Contact: ``|f|`` above ``contact_force`` and a fifth of its peak. There the robot presses
    down, which reads ``f_z < 0`` (docs/architecture.md §3); mostly positive ``f_z`` at such rows
    means the log holds the wrench acting on the robot (import it with ``wrench_sign=-1``).

    Args:
        demo: the demonstration.
        source: the file, for the message.
        contact_force: least contact force (N).
        rising_speed: the TCP rises faster than this (m/s) when pulling, not pressing.
        min_duration: least time (s) in such contact for a verdict.

    Returns:
        A one-line warning, or nothing.
    """
    f = demo.wrench[:, :3]
    fmag = np.linalg.norm(f, axis=1)
    if fmag.max() <= contact_force:
        return []
    vz = np.gradient(demo.position[:, 2], demo.t)
    pressing = (fmag > max(contact_force, 0.2 * fmag.max())) & (vz <= rising_speed)
    dt = float(np.median(np.diff(demo.t)))
    if pressing.sum() * dt < min_duration:
        return []
    fz = f[pressing, 2]
    if np.mean(fz > 0) <= 0.5 or np.median(fz) <= 0:
        return []
    rows = np.flatnonzero(pressing)
    worst = rows[int(np.argmax(fz))]
    return [f"{source}: warning: f_z is positive (median {float(np.median(fz)):.1f} N, "
            f"{float(f[worst, 2]):.1f} N at row {worst + 1}) in {len(rows)} rows (rows "
            f"{rows[0] + 1} to {rows[-1] + 1}) where the tool is in contact and not rising; "
            "the project's wrench is the one the robot exerts on the environment, pressing "
            "down reads f_z < 0 (docs/architecture.md §3): if the log holds the wrench acting "
            "on the robot, import it with wrench_sign=-1 (mpic-drake train --wrench-sign -1)"]


# ------------------------------------------------------------------------------------------------
# Pose-only logs
# ------------------------------------------------------------------------------------------------


def q_from_poses(poses, tool: str, q_seed=None, source: str = "poses") -> np.ndarray:
    """Joint positions by inverse kinematics for a log of TCP poses only.

    Each row is solved by :func:`mpic_drake.robot.ik.solve_tcp_ik` on the tool's chain, seeded
    by (and pulled towards) the previous row's solution, so the path stays on one branch of the
    arm's self-motion. A row takes some milliseconds: subsample long logs first.

    Args:
        poses: (K, 7) TCP poses ``[x, y, z, qw, qx, qy, qz]`` in the base frame (map a flange
            log with :func:`tcp_from_flange` first).
        tool: the station tool.
        q_seed: (7,) configuration near the first pose (default the station's default q0).
        source: the file, for the messages.

    Returns:
        (K, 7) joint positions.

    Raises:
        DemonstrationError: quaternions in (x, y, z, w) order (:func:`check_quaternion_order`),
            or a row the IK does not reach (named from 1).
    """
    from mpic_drake.robot.ik import solve_tcp_ik

    X = pose_matrices(poses)
    check_quaternion_order(poses, source)
    kin = PandaKinematics(tool_in_flange(tool))
    q_prev = np.asarray(pp.Q0_ABOVE_BOARD if q_seed is None else q_seed, dtype=float)
    out = np.empty((len(X), pp.NUM_JOINTS))
    for k, X_k in enumerate(X):
        try:
            q_prev = solve_tcp_ik(kin, X_k[:3, 3], X_k[:3, :3], q_seed=q_prev)
        except ValueError:
            x, y, z = (float(c) for c in X_k[:3, 3])
            raise DemonstrationError(
                f"{source}: row {k + 1}: inverse kinematics does not reach the TCP pose at "
                f"x = {x:.4g}, y = {y:.4g}, z = {z:.4g} m from the previous row's q (tool "
                f"'{tool}')") from None
        out[k] = q_prev
    return out


def demonstration_from_poses(t, poses, wrench, tool: str, q_seed=None,
                             metadata: dict | None = None, source: str = "poses"):
    """A :class:`Demonstration` from a log of time, TCP poses and wrench (no joint positions).

    ``q`` by :func:`q_from_poses`, ``v`` its time derivative (``numpy.gradient``).
    """
    t = np.asarray(t, dtype=float)
    q = q_from_poses(poses, tool, q_seed, source)
    meta = {"robot": "panda", "tool": tool, "q_source": "inverse kinematics of tcp_pose"}
    meta.update(metadata or {})
    return Demonstration(t=t, q=q, v=np.gradient(q, t, axis=0), tcp_pose=np.asarray(poses, float),
                         wrench=np.asarray(wrench, dtype=float), metadata=meta)
