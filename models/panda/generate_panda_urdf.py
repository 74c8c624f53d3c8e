"""Writes ``panda.urdf`` next to this script from :mod:`mpic_drake.robot.panda_params`.

The Panda model of mpic_drake is authored from published facts only (docs/architecture.md §3), and
every number it contains comes from ``mpic_drake/robot/panda_params.py`` or from the nominal values
below, so the URDF, the numpy kinematics of ``mpic_drake.robot.kinematics`` and the controllers'
limits cannot disagree. Run it after changing ``panda_params.py`` and commit both files:

    python models/panda/generate_panda_urdf.py

Construction (Craig's modified DH, [Franka-DH]): the pose of link i in link i-1 is
``RotX(alpha_{i-1}) TransX(a_{i-1}) RotZ(q_i) TransZ(d_i)``. A rotation about z and a translation
along z commute, so ``RotZ(q_i) TransZ(d_i) = TransZ(d_i) RotZ(q_i)`` and the joint origin is the
constant part ``RotX(alpha) TransX(a) TransZ(d)`` -- an exact construction, with the revolute
axis along the joint frame's z. The link frames are then exactly the DH frames, in which [Gaz2019]
gives the inertial parameters.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from mpic_drake.robot import panda_params as pp  # noqa: E402

OUT = Path(__file__).resolve().parent / "panda.urdf"

# Link 0 is welded to the world, so its inertia never enters the dynamics; [Gaz2019] does not
# identify it. Nominal value: the base's mass of about 2.8 kg in common Panda descriptions, with
# the centre of mass a little behind the first joint.
LINK0_MASS = 2.8
LINK0_COM = (-0.025, 0.0, 0.05)
LINK0_INERTIA = (0.012, 0.015, 0.013, 0.0, 0.0, 0.0)

# Nominal joint damping (N m s/rad): Franka publishes no joint friction; a small viscous term keeps
# the hand-guided arm (teaching mode) from drifting without masking the controllers.
JOINT_DAMPING = 0.5

# Reflected motor inertia (kg m^2, at the joint) as drake:rotor_inertia with gear ratio 1. Franka
# publishes no rotor data; 0.1 kg m^2 per joint is the armature of the MuJoCo Menagerie Panda
# (franka_emika_panda/panda.xml). It matters for the 1 kHz PD of [Gold2022]: without it the wrist's
# link inertia about joint 7 is ~5e-3 kg m^2 and the explicit damping K_d dt / I = 2 is at the
# stability limit of a 1 ms sampled controller.
ROTOR_INERTIA = 0.1

# Primitive collision/visual geometry per link, in the DH link frames: (kind, params, xyz, rpy).
# Capsules and cylinders are along their local z; rpy orients them. Sizes follow the outline of
# the Panda (link radii about 6 cm upper arm, 5 cm forearm/wrist).
_HALF_PI = np.pi / 2
GEOMETRY: dict[int, list[tuple]] = {
    0: [("cylinder", (0.075, 0.14), (-0.02, 0.0, 0.07), (0, 0, 0))],
    1: [("capsule", (0.065, 0.16), (0.0, 0.0, -0.12), (0, 0, 0))],
    2: [("capsule", (0.065, 0.17), (0.0, -0.1, 0.0), (_HALF_PI, 0, 0))],
    3: [("capsule", (0.06, 0.1), (0.0, 0.0, -0.07), (0, 0, 0)),
        ("cylinder", (0.055, 0.1), (0.0825, 0.0, 0.0), (0, 0, 0))],
    4: [("cylinder", (0.055, 0.11), (0.0, 0.0, 0.0), (0, 0, 0)),
        ("capsule", (0.055, 0.09), (-0.0825, 0.08, 0.0), (_HALF_PI, 0, 0))],
    5: [("capsule", (0.05, 0.18), (0.0, 0.04, -0.22), (0, 0, 0)),
        ("cylinder", (0.055, 0.12), (0.0, 0.0, -0.05), (0, 0, 0))],
    6: [("cylinder", (0.05, 0.1), (0.0, 0.0, 0.0), (0, 0, 0)),
        ("capsule", (0.045, 0.06), (0.06, 0.0, 0.0), (0, _HALF_PI, 0))],
    7: [("cylinder", (0.045, 0.09), (0.0, 0.0, 0.045), (0, 0, 0))],
}
COLORS = {0: "0.9 0.9 0.9 1", 1: "0.95 0.95 0.95 1", 2: "0.95 0.95 0.95 1",
          3: "0.95 0.95 0.95 1", 4: "0.95 0.95 0.95 1", 5: "0.95 0.95 0.95 1",
          6: "0.95 0.95 0.95 1", 7: "0.3 0.3 0.3 1"}

# Links whose primitives overlap near a joint: collisions among each group are ignored
# (drake:collision_filter_group). Parent/child pairs are filtered by Drake anyway; these groups
# also cover the next-but-one links that share a joint housing.
FILTER_GROUPS = {
    "shoulder": (0, 1, 2, 3),
    "upper_arm": (2, 3, 4),
    "elbow": (3, 4, 5),
    "wrist": (5, 6, 7),
}


def _fmt(v) -> str:
    return " ".join(f"{float(x):.10g}" for x in v)


def _geometry(kind: str, params: tuple) -> str:
    if kind == "cylinder":
        return f'<cylinder radius="{params[0]:g}" length="{params[1]:g}"/>'
    if kind == "capsule":
        return f'<capsule radius="{params[0]:g}" length="{params[1]:g}"/>'
    if kind == "sphere":
        return f'<sphere radius="{params[0]:g}"/>'
    raise ValueError(f"unknown primitive kind '{kind}'")


def _link(i: int) -> str:
    if i == 0:
        mass, com, inertia = LINK0_MASS, LINK0_COM, LINK0_INERTIA
    else:
        mass, com, inertia = pp.LINK_MASS[i - 1], pp.LINK_COM[i - 1], pp.LINK_INERTIA[i - 1]
    ixx, iyy, izz, ixy, ixz, iyz = inertia
    lines = [f'  <link name="panda_link{i}">',
             "    <inertial>",
             f'      <origin xyz="{_fmt(com)}" rpy="0 0 0"/>',
             f'      <mass value="{mass:.10g}"/>',
             f'      <inertia ixx="{ixx:.10g}" ixy="{ixy:.10g}" ixz="{ixz:.10g}" '
             f'iyy="{iyy:.10g}" iyz="{iyz:.10g}" izz="{izz:.10g}"/>',
             "    </inertial>"]
    for k, (kind, params, xyz, rpy) in enumerate(GEOMETRY[i]):
        origin = f'<origin xyz="{_fmt(xyz)}" rpy="{_fmt(rpy)}"/>'
        geom = _geometry(kind, params)
        lines += [f'    <visual name="panda_link{i}_visual{k}">', f"      {origin}",
                  f"      <geometry>{geom}</geometry>",
                  f'      <material><color rgba="{COLORS[i]}"/></material>', "    </visual>",
                  f'    <collision name="panda_link{i}_collision{k}">', f"      {origin}",
                  f"      <geometry>{geom}</geometry>", "    </collision>"]
    lines.append("  </link>")
    return "\n".join(lines)


def _joint(i: int) -> str:
    """Joint i (1..7) between panda_link{i-1} and panda_link{i}."""
    a, d, alpha = pp.DH_A[i - 1], pp.DH_D[i - 1], pp.DH_ALPHA[i - 1]
    # RotX(alpha) TransX(a) TransZ(d): translation a x + d * (RotX(alpha) z), rotation RotX(alpha).
    xyz = (a, -d * np.sin(alpha), d * np.cos(alpha))
    j = i - 1
    return "\n".join([
        f'  <joint name="panda_joint{i}" type="revolute">',
        f'    <parent link="panda_link{i - 1}"/>',
        f'    <child link="panda_link{i}"/>',
        f'    <origin xyz="{_fmt(xyz)}" rpy="{alpha:.17g} 0 0"/>',
        '    <axis xyz="0 0 1"/>',
        f'    <limit lower="{pp.Q_MIN[j]:.10g}" upper="{pp.Q_MAX[j]:.10g}" '
        f'velocity="{pp.V_MAX[j]:.10g}" effort="{pp.TAU_MAX[j]:.10g}"/>',
        f'    <dynamics damping="{JOINT_DAMPING:g}" friction="0"/>',
        "  </joint>",
        f'  <transmission name="panda_transmission{i}">',
        "    <type>transmission_interface/SimpleTransmission</type>",
        f'    <joint name="panda_joint{i}">',
        "      <hardwareInterface>hardware_interface/EffortJointInterface</hardwareInterface>",
        "    </joint>",
        f'    <actuator name="panda_motor{i}">',
        "      <mechanicalReduction>1</mechanicalReduction>",
        f'      <drake:rotor_inertia value="{ROTOR_INERTIA:g}"/>',
        '      <drake:gear_ratio value="1"/>',
        "    </actuator>",
        "  </transmission>",
    ])


HEADER = """<?xml version="1.0"?>
<!--
  Franka Emika Panda arm (no hand) for mpic_drake. GENERATED by generate_panda_urdf.py from
  mpic_drake/robot/panda_params.py: do not edit by hand.

  Sources:
    [Franka-DH]  Franka Control Interface documentation, "Robot and interface specifications":
                 modified (Craig) Denavit-Hartenberg parameters and the flange offset
                 d = 0.107 m (panda_link8).
    [Franka-Lim] Same documentation, "Limits for Panda": joint position, velocity and
                 torque (effort) limits.
    [Gaz2019]    C. Gaz, M. Cognetti, A. Oliva, P. Robuffo Giordano, A. De Luca, "Dynamic
                 Identification of the Franka Emika Panda Robot With Retrieval of Feasible
                 Parameters Using Penalty-Based Optimization", IEEE RA-L 4(4), 2019: masses,
                 centres of mass and inertias (about the centre of mass) of links 1..7 in the
                 DH link frames.
  Link frames are exactly the DH frames: joint i's origin is RotX(alpha_{{i-1}}) TransX(a_{{i-1}})
  TransZ(d_i) (RotZ(q) and TransZ(d) commute), revolute about z.
  Link 0 inertia is nominal (welded to the world, not identified by [Gaz2019]): mass {m0} kg.
  Joint damping {damp} N m s/rad and reflected rotor inertia {rot} kg m^2 per joint are nominal
  (Franka publishes neither; the rotor value is the MuJoCo Menagerie Panda's armature).
  Geometry: primitives only (capsules, cylinders), visual = collision.
-->
"""


def generate() -> str:
    """Returns the URDF text."""
    parts = [HEADER.format(m0=LINK0_MASS, damp=JOINT_DAMPING, rot=ROTOR_INERTIA),
             '<robot name="panda" xmlns:drake="http://drake.mit.edu">']
    for i in range(8):
        parts.append(_link(i))
    for i in range(1, 8):
        parts.append(_joint(i))
    parts += ['  <link name="panda_link8"/>',
              '  <joint name="panda_joint8" type="fixed">',
              '    <parent link="panda_link7"/>',
              '    <child link="panda_link8"/>',
              f'    <origin xyz="0 0 {pp.FLANGE_D:g}" rpy="0 0 0"/>',
              "  </joint>"]
    for name, links in FILTER_GROUPS.items():
        parts.append(f'  <drake:collision_filter_group name="{name}">')
        parts += [f'    <drake:member link="panda_link{i}"/>' for i in links]
        parts.append(f'    <drake:ignored_collision_filter_group name="{name}"/>')
        parts.append("  </drake:collision_filter_group>")
    parts.append("</robot>\n")
    return "\n".join(parts)


def main() -> None:
    OUT.write_text(generate())
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
