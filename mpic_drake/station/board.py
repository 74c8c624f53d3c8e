"""The task board: its features (a peg hole and two connector sockets) and their frames.

The board (``models/task_board/task_board.sdf``, written by its generator from :data:`FEATURES`)
is welded on the table at the station's ``board_pose``; its frame B has its origin on the table,
z up. Each feature is a rectangular opening in the top surface with real contact walls; the
connector sockets add the latch of :mod:`mpic_drake.station.snap_fit`, with the profiles
:data:`RJ45_PROFILE` and :data:`AUDIO_PROFILE`.

Force figures: vendors specify the engaging force of their connectors measured per IEC 60512-13-1
(engaging and separating forces); RJ45 (IEC 60603-7) modular jacks are specified at <= 30 N
insertion force, 3.5 mm audio jacks at about 5-20 N. The profiles here stay within those bounds
(RJ45 peak 22 N, 3.5 mm peak 12 N); depths follow the plugs' geometry. Retention: the RJ45 latch
holds 50 N, the load of IEC 60603-7's "effectiveness of the connector coupling device" test (IEC
60512-15-6). Small jacks' data sheets give withdrawal forces of a few N to about 25 N (e.g. 0.3-2.5
kgf for Tensility's 3.5 mm DC jack 50-00045): the audio jack's detent holds 10 N here, an
assumption inside that range. The latch point lies where the profile's drop ends, so a latched plug
has the axial play from there to the stop (RJ45 4 mm, audio 1.5 mm; more than a real connector's, a
consequence of the profiles' depths).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from pydrake.math import RigidTransform

from mpic_drake.station.snap_fit import SnapFitProfile, depth_in_opening

# RJ45: guidance up to the latch's ramp at 6 mm, peak 22 N at 11 mm, snap to 3 N at 12 mm (the
# latch point), full depth 16 mm. The latch holds 50 N (IEC 60603-7) on a 5e4 N/m hook (1 mm
# of elastic give), then gives way over 0.5 mm.
RJ45_PROFILE = SnapFitProfile(depth=(0.0, 0.006, 0.011, 0.012, 0.016),
                              force=(0.5, 1.0, 22.0, 3.0, 3.0), d_full=0.016,
                              retention_force=50.0, k_retention=5.0e4, slip=0.5e-3)
# 3.5 mm jack: the contact springs grip the pin from 8 mm, peak 12 N at 11.5 mm (the tip's
# detent), snap to 2 N at 12.5 mm, full depth 14 mm. A detent, not a hook: the tip's groove in
# the spring contact holds 10 N on a compliant 1e4 N/m (1 mm of give) and rides out over 1 mm.
AUDIO_PROFILE = SnapFitProfile(depth=(0.0, 0.008, 0.0115, 0.0125, 0.014),
                               force=(0.3, 0.5, 12.0, 2.0, 2.0), d_full=0.014,
                               retention_force=10.0, k_retention=1.0e4, slip=1.0e-3)


@dataclass(frozen=True)
class BoardFeature:
    """One feature of the task board, in the board frame B (origin on the table, z up).

    Attributes:
        name: "hole", "rj45" or "audio".
        tool: the StationConfig tool that fits it.
        position: (x, y) of the opening's centre in B.
        opening: (width along B's x, width along B's y) of the square/rectangular opening (m).
        depth: depth of the cavity below the top surface (m).
        profile: the snap-fit profile, None for a plain hole.
    """

    name: str
    tool: str
    position: tuple
    opening: tuple
    depth: float
    profile: SnapFitProfile | None = field(default=None)


BOARD_SIZE = (0.16, 0.30, 0.04)  # x, y, height of the top surface above the table (m)
# Openings: peg 12 mm in 12.6 mm (docs/architecture.md §6), RJ45 plug 11.7 x 8.0 mm in 11.9 x 8.2
# mm, 3.5 mm pin in a 3.7 mm square. The cavities end 0.5 mm past the snap-fit's full depth so that
# the modelled hard stop, not the floor, ends the insertion.
FEATURES: dict[str, BoardFeature] = {
    "hole": BoardFeature("hole", "peg", (0.0, 0.0), (0.0126, 0.0126), 0.030),
    "rj45": BoardFeature("rj45", "rj45", (0.0, 0.09), (0.0119, 0.0082),
                         RJ45_PROFILE.d_full + 0.0005, RJ45_PROFILE),
    "audio": BoardFeature("audio", "audio", (0.0, -0.09), (0.0037, 0.0037),
                          AUDIO_PROFILE.d_full + 0.0005, AUDIO_PROFILE),
}
TOOL_FEATURE = {f.tool: f.name for f in FEATURES.values()}


def entrance_in_board(feature: BoardFeature) -> RigidTransform:
    """Pose of a feature's entrance frame E in the board frame B: centre of the opening on the
    top surface, axes of B (z up, out of the socket)."""
    return RigidTransform([feature.position[0], feature.position[1], BOARD_SIZE[2]])


def insertion_depth(X_WE: RigidTransform, opening: tuple, p_WT: np.ndarray,
                    margin: float = 0.0) -> float:
    """Depth of the point T below the entrance E while T is inside the opening, else 0.

    Args:
        X_WE: entrance pose in world.
        opening: (width x, width y) of the opening (E axes).
        p_WT: (3,) the tool tip in world.
        margin: extra lateral tolerance on each side (m).
    """
    return depth_in_opening(X_WE.inverse(), opening, p_WT, margin)
