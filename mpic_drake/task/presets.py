"""The presets of the control strategy Q (paper §II-B, stage cost (11); docs/architecture.md
§4.3): named weight sets that a :class:`~mpic_drake.task.schema.ControlStrategy` starts from.

The presets live here and only here, so they are easy to retune. Values: those the MPC's own
closed-loop tests and benchmark problems use (mpic_drake/mpc/problems.py: Cartesian motion and
hybrid force/motion weights, path weights), extended consistently to the other presets. Scale
(stage cost (11) with N_q = I/pi, N_F = I/1370): 1 mm of TCP error costs 0.5 * 1e5 * 1e-6 =
0.05; 1.5 mrad per joint (about 1 mm at the TCP) costs about as much with Q_q = 4e5 through N_q;
1 N of force error costs 0.5 * 2e6 / 1370^2 = 0.53 (force tracking is stiffer than position, as
force errors matter more in contact); rotations get a tenth of the position weight; R = 0.1 on
qdot_d. Per-axis vectors are in the preset's ``frame``.
"""

from mpic_drake.messages import NQ

_COMMON_PRESET = {
    "Q_q": [0.0] * NQ,
    "Q_p": [0.0] * 6,
    "Q_F": [0.0] * 6,
    "R": [0.1] * NQ,
    "Q_s": 10.0,
    "Q_sdot": 10.0,
    "R_s": 1e-2,
    "sdot_ref": 0.1,
    # Environment stiffness for the force dynamics (docs/architecture.md §4.3): 1e4 N/m, 1e2 Nm/rad.
    "K_e": [1e4, 1e4, 1e4, 1e2, 1e2, 1e2],
    "force_axes": [],
    "frame": "world",
}
PRESETS: dict[str, dict] = {
    # Joint-space motion: track q*(s_loc) (the paper's generated "move to start" path).
    "joint_motion": {**_COMMON_PRESET, "Q_q": [4e5] * NQ},
    # Cartesian motion control (paper §III-A, second MP): track the TCP pose.
    "cartesian_motion": {**_COMMON_PRESET, "Q_p": [1e5, 1e5, 1e5, 1e4, 1e4, 1e4]},
    # Hybrid force/motion (paper §III-A, third MP): force along the tool's z axis, motion in the
    # complementary directions.
    "hybrid_force_motion": {**_COMMON_PRESET, "frame": "tool",
                            "Q_p": [1e5, 1e5, 0.0, 1e4, 1e4, 1e4],
                            "Q_F": [0.0, 0.0, 2e6, 0.0, 0.0, 0.0],
                            "force_axes": ["fz"], "sdot_ref": 0.05},
    # Snap-fit insertion (paper §III-A, third MP): the hybrid preset with the environment
    # stiffness along the tool's z axis set to the stiffest thing the plug meets, the socket's
    # hard stop (k_stop = 5e4 N/m, mpic_drake/station/snap_fit.py): the force loop's gain is
    # inversely proportional to the model's K_e (why: docs/architecture.md §8.4).
    "snap_insert": {**_COMMON_PRESET, "frame": "tool",
                    "Q_p": [1e5, 1e5, 0.0, 1e4, 1e4, 1e4],
                    "Q_F": [0.0, 0.0, 2e6, 0.0, 0.0, 0.0],
                    "K_e": [1e4, 1e4, 5e4, 1e2, 1e2, 1e2],
                    "force_axes": ["fz"], "sdot_ref": 0.05},
    # Pure force control of the three forces; the orientation stays motion-controlled.
    "pure_force": {**_COMMON_PRESET, "frame": "tool",
                   "Q_p": [0.0, 0.0, 0.0, 1e4, 1e4, 1e4],
                   "Q_F": [2e6, 2e6, 2e6, 0.0, 0.0, 0.0],
                   "force_axes": ["fx", "fy", "fz"], "sdot_ref": 0.05},
}
