"""The reaction motions of the sequencer: each reaction to an error condition is itself an MP.

``retreat_path`` runs the task's own MPs backwards; ``retreat_up`` and ``spiral`` are one-MP
windows over ``s in [0, 1]`` whose references are built here from the current TCP pose
(docs/architecture.md §4.2).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mpic_drake.dmp.tabulated import MpTable, TabulatedPathReference
from mpic_drake.messages import MpSpec, MpWindow
from mpic_drake.task.presets import PRESETS
from mpic_drake.task.schema import Reaction

#: The reactions that move (the others restart an MP or hold).
MOTIONS = ("retreat_path", "retreat_up", "spiral", "probe")


@dataclass(frozen=True)
class ActiveReaction:
    """A reaction motion in progress.

    Attributes:
        reaction: its definition.
        origin: the MP whose error condition fired.
        start_time: when it started (s).
        s_error: the task's progress when the error fired.
        z_start: the TCP's world z the spiral's drop is measured from: its z when the
            reaction started, or at the end of its press at the centre (``spiral_press_s``:
            the tool settled on the surface under the spiral's own force; one that was lifted
            or hopping when the reaction started is not "dropped" when it comes to rest).
        z_contact: the highest TCP z at which the spiral pressed on a surface during its
            press at the centre (world f_z at least half ``spiral_force`` downwards; None: no
            such contact yet). A tool that then drops ``spiral_depth`` below it has found the
            feature during the press: a peg that falls into the hole at the centre is found
            there, not pressed sideways into the hole's wall until the press ends.
        dropped_since: since when the TCP has been ``spiral_depth`` below ``z_start`` without
            a break (None: not now); found after ``spiral_found_dwell_s``.
        p_start: the TCP's world position when it started (spiral, retreat_up; None for
            retreat_path).
        s_path: the TCP's progress along its path when a ``stuck`` error fired because the
            plan's ``s`` had run ahead of it
            (:func:`~mpic_drake.sequencer.conditions.error_fired`; None: not so). A spiral
            that resumes the MP then resumes where the TCP is on the path, searched from here
            up to ``s_error``, not where the plan had run.
    """

    reaction: Reaction
    origin: int
    start_time: float
    s_error: float
    z_start: float
    p_start: tuple[float, float, float] | None = None
    dropped_since: float | None = None
    z_contact: float | None = None
    s_path: float | None = None


def _pose_parts(pose) -> tuple[np.ndarray, np.ndarray]:
    pose = np.asarray(pose, dtype=float).reshape(-1)
    if pose.shape != (7,) or not np.all(np.isfinite(pose)):
        raise ValueError(f"a TCP pose is 7 finite numbers [x, y, z, qw, qx, qy, qz], got {pose}")
    quat = pose[3:] / np.linalg.norm(pose[3:])
    return pose[:3], quat


def lift_reference(pose, distance: float, grid: int = 21) -> TabulatedPathReference:
    """A straight line from ``pose`` up (world +z) by ``distance``, orientation held.

    Args:
        pose: (7,) TCP pose ``[x, y, z, qw, qx, qy, qz]``.
        distance: the lift (m).
        grid: samples of the table.

    Returns:
        A one-MP :class:`TabulatedPathReference` over ``s in [0, 1]`` (pose objective only).
    """
    p0, quat = _pose_parts(pose)
    s = np.linspace(0.0, 1.0, grid)
    up = np.array([0.0, 0.0, distance])
    table = MpTable(p=p0 + s[:, None] * up, dp=np.tile(up, (grid, 1)),
                    quat=np.tile(quat, (grid, 1)), omega=np.zeros((grid, 3)))
    return TabulatedPathReference([0.0, 1.0], [table])


def spiral_reference(pose, reaction: Reaction, f_start: float = 0.0) -> TabulatedPathReference:
    """An Archimedean spiral search around the TCP position at constant speed, pressing down.

    ``r = a theta`` with ``a = pitch / (2 pi)`` up to ``r = spiral_radius`` in the world xy
    plane at the current height (world z is force controlled), parametrised by arc length so
    that the TCP moves at one speed (its length over the reaction's duration) from the centre
    out: the likeliest places, near the centre, are searched first and no faster than the
    rest. Orientation held; wrench reference ``f_z = -spiral_force`` (docs/architecture.md §3),
    reached from ``-f_start`` linearly within ``spiral_force_ramp_s`` (in ``s_loc``, at the
    reaction's nominal pace ``1 / duration_s``).
    Arc length: ``L(theta) = a/2 (theta sqrt(1 + theta^2) + asinh theta)``.

    Args:
        pose: (7,) TCP pose at the start.
        reaction: the ``spiral`` reaction (radius, pitch, force, force ramp).
        f_start: the downward force (N) the ramp starts from (clipped to ``[0, spiral_force]``).

    Returns:
        A one-MP :class:`TabulatedPathReference` over ``s in [0, 1]`` (pose and wrench).
    """
    p0, quat = _pose_parts(pose)
    # The press at the centre: the first ``spiral_press_s`` of the duration.
    f = min(reaction.spiral_press_s / reaction.duration_s, 0.5)
    a = reaction.spiral_pitch / (2.0 * np.pi)
    theta_max = reaction.spiral_radius / a
    fine = np.linspace(0.0, theta_max, 64 * int(np.ceil(theta_max)) + 2)
    arc = 0.5 * a * (fine * np.sqrt(1.0 + fine**2) + np.arcsinh(fine))
    length = float(arc[-1])
    # Samples a quarter pitch apart along the path (and at least 21).
    grid = max(int(np.ceil(4.0 * length / reaction.spiral_pitch)) + 1, 21)
    theta = np.interp(np.linspace(0.0, length, grid), arc, fine)
    c, sn = np.cos(theta), np.sin(theta)
    r = a * theta
    p = p0 + np.stack([r * c, r * sn, np.zeros(grid)], axis=1)
    # dp/ds_loc = dp/dtheta * dtheta/ds_loc, |dp/dtheta| = a sqrt(1 + theta^2): |dp/ds_loc| = L
    # over the spiral's part of s_loc, (1 - f).
    dtheta = length / (1.0 - f) / (a * np.sqrt(1.0 + theta**2))
    dp = dtheta[:, None] * np.stack([a * c - r * sn, a * sn + r * c, np.zeros(grid)], axis=1)
    s_loc = f + (1.0 - f) * np.linspace(0.0, 1.0, grid)
    if f > 0.0:  # the press: at the centre, not moving
        s_loc = np.concatenate([[0.0], s_loc])
        p, dp = np.vstack([p[:1], p]), np.vstack([np.zeros((1, 3)), dp])
        dp[1] = 0.0  # at rest until the press ends (the slope ramps in over one sample)
    # The table is on a uniform s_loc grid: resample.
    n = max(len(s_loc), int(np.ceil(len(s_loc) / (1.0 - f))))
    if reaction.spiral_force_ramp_s > 0.0:  # at least 8 samples in the force ramp
        n = max(n, int(np.ceil(8.0 * reaction.duration_s / reaction.spiral_force_ramp_s)) + 1)
    uniform = np.linspace(0.0, 1.0, n)
    p = np.stack([np.interp(uniform, s_loc, p[:, k]) for k in range(3)], axis=1)
    dp = np.stack([np.interp(uniform, s_loc, dp[:, k]) for k in range(3)], axis=1)
    n = len(uniform)
    wrench, dwrench = np.zeros((n, 6)), np.zeros((n, 6))
    force = reaction.spiral_force
    ramp = reaction.spiral_force_ramp_s / reaction.duration_s  # in s_loc
    if ramp > 0.0:
        f0 = min(max(float(f_start), 0.0), force)
        wrench[:, 2] = -(f0 + (force - f0) * np.minimum(uniform / ramp, 1.0))
        dwrench[:, 2] = np.where(uniform < ramp, -(force - f0) / ramp, 0.0)
    else:
        wrench[:, 2] = -force
    table = MpTable(p=p, dp=dp, quat=np.tile(quat, (n, 1)), omega=np.zeros((n, 3)),
                    wrench=wrench, dwrench=dwrench)
    return TabulatedPathReference([0.0, 1.0], [table])


def retreat_spec(spec: MpSpec, speed: float) -> MpSpec:
    """MP ``spec`` run backwards at ``speed`` (``retreat_path``): no pull towards ``s_f``.

    The MP's own strategy is kept: on force-controlled axes the force reference stays tracked
    while backing off (motion control there would press towards a position reference that may
    lie inside the surface).
    """
    return spec.replace(name=f"{spec.name}/retreat_path", Q_s=0.0, sdot_ref=-speed,
                        sdot_min=-2.0 * speed, sdot_max=0.0)


def lift_spec(spec: MpSpec, r: Reaction, cartesian: dict) -> MpSpec:
    """The ``retreat_up`` MP after MP ``spec``: motion control (``cartesian``'s weights).

    The lift's own path speed bounds the motion away from the contact; the MP's TCP speed bounds
    (an insertion's braking bound on the predicted speed, the guard's) are not inherited: with
    force control off they fight the release of the stored PD deflection.
    """
    c = cartesian
    return spec.replace(name=f"{spec.name}/retreat_up", s_start=0.0, s_end=1.0,
                        Q_q=np.zeros(7), Q_p=c["Q_p"], Q_F=np.zeros(6),
                        force_axes=np.zeros(6, dtype=bool), Q_s=c["Q_s"],
                        sdot_ref=1.0 / r.duration_s, sdot_min=0.0,
                        sdot_max=max(spec.sdot_max, 2.0 / r.duration_s),
                        tcp_speed_max=float("inf"), guard_speed_max=float("inf"),
                        guard_axis_speed_max=np.full(3, np.inf))


def spiral_spec(spec: MpSpec, r: Reaction) -> MpSpec:
    """The ``spiral`` MP after MP ``spec``: the hybrid preset's numbers taken as world axes,
    force control along world z (the spiral presses along world -z), the path in x and y
    tracked with ``r.spiral_lateral_weight``, the speed guard's bound ``r.spiral_speed_max``
    (or the MP's own ``guard_speed_max``; the MP's ``guard_axis_speed_max`` is kept), and the
    MP's force bound, lowered in x and y to ``r.spiral_lateral_force_max`` if given.

    ``spiral_speed_max`` binds the guard alone, not the plan: rows on the predicted speed,
    where the peg starts the search caught on a hole's rim (the model holds no contact
    sideways, so it predicts the stored lateral push as speed), made OSQP take thousands of
    iterations in the first cycles and command the joint speed bound (docs/architecture.md
    §8.5). So a spiral with its own ``spiral_speed_max`` (a search) also drops the MP's
    ``tcp_speed_max`` rows, which the guard keeps instead (the smaller of the two bounds it):
    an insertion's braking bound, inherited by the socket search of a plug stuck on the
    board's face, gave the search's first, cold QP an optimum with every joint at its speed
    bound, and the plug was thrown about the socket with 30 N (§8.4). A spiral without one
    (a press-through) keeps the MP's rows, which brake the latch's release."""
    h = PRESETS["hybrid_force_motion"]
    Q_p = np.array(h["Q_p"], dtype=float)
    Q_p[:2] = r.spiral_lateral_weight
    if r.spiral_speed_max is None:
        guard, tcp_speed_max = spec.guard_speed_max, spec.tcp_speed_max
    else:
        guard = min(float(r.spiral_speed_max), spec.tcp_speed_max)
        tcp_speed_max = float("inf")
    F_max = np.array(spec.F_max, dtype=float)
    if r.spiral_lateral_force_max is not None:
        F_max[:2] = np.minimum(F_max[:2], float(r.spiral_lateral_force_max))
    return spec.replace(name=f"{spec.name}/spiral", s_start=0.0, s_end=1.0, F_max=F_max,
                        Q_q=np.zeros(7), Q_p=Q_p, Q_F=np.array(h["Q_F"]),
                        force_axes=np.array([False, False, True, False, False, False]),
                        Q_s=h["Q_s"], sdot_ref=1.0 / r.duration_s, sdot_min=0.0,
                        sdot_max=max(spec.sdot_max, 2.0 / r.duration_s),
                        tcp_speed_max=tcp_speed_max, guard_speed_max=guard)


def reaction_window(r: Reaction, i: int, boundaries, specs: list[MpSpec], epoch: int,
                    pose: np.ndarray | None, cartesian: dict,
                    task_reference=None, wrench: np.ndarray | None = None) -> MpWindow:
    """The window of the reaction motion ``r`` (one of :data:`MOTIONS`) for MP ``i``.

    Args:
        r: the reaction.
        i: the MP whose error condition fired.
        boundaries: (M + 1,) the task's MP boundaries.
        specs: the task's M MP specs.
        epoch: the window's epoch.
        pose: (7,) the current TCP pose (``retreat_up``, ``spiral``).
        cartesian: the ``cartesian_motion`` weights in world axes (``retreat_up``).
        task_reference: the task's reference as relocated by the sequencer (``retreat_path``
            goes back along it), or None for the ``path_reference`` input.
        wrench: (6,) the wrench estimate now (``spiral``: its force ramp starts from its
            world -z force; None or non-finite: from 0).

    Returns:
        For ``retreat_path`` the task's window with every MP running backwards; else a one-MP
        window over ``[0, 1]`` with its own reference and ``s_reset = 0``.
    """
    if r.kind == "retreat_path":
        return MpWindow(boundaries, [retreat_spec(spec, r.speed) for spec in specs],
                        active=i, epoch=epoch, reference=task_reference)
    if r.kind == "retreat_up":
        reference, spec = lift_reference(pose, r.distance), lift_spec(specs[i], r, cartesian)
    elif r.kind == "probe":  # down, world -z: contact expected within the window
        reference = lift_reference(pose, -r.distance)
        spec = lift_spec(specs[i], r, cartesian).replace(name=f"{specs[i].name}/probe")
    elif r.kind == "spiral":
        f_start = (-float(wrench[2]) if wrench is not None and np.all(np.isfinite(wrench))
                   else 0.0)
        reference, spec = spiral_reference(pose, r, f_start), spiral_spec(specs[i], r)
    else:
        raise ValueError(f"'{r.kind}' is not a reaction motion; those are {', '.join(MOTIONS)}")
    return MpWindow([0.0, 1.0], [spec], epoch=epoch, s_reset=0.0, reference=reference)


def gated_window(boundaries, specs: list[MpSpec], i: int) -> MpWindow:
    """The window while MP ``i``, whose ``missed`` condition guards its end, is active: the MPs
    after it carry MP ``i``'s Q and B (over their own spans), so the MPC's prediction does not
    act on them before the gate opens. Otherwise a horizon that reaches past the end previews,
    e.g., an insertion's descent into a hole that is not there and presses the tool into the
    surface before the search starts (docs/architecture.md §4.2)."""
    specs = list(specs)
    for j in range(i + 1, len(specs)):
        specs[j] = specs[i].replace(name=f"{specs[j].name} (gated)", s_start=specs[j].s_start,
                                    s_end=specs[j].s_end)
    return MpWindow(boundaries, specs)
