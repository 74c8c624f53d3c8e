"""Small helpers shared by the model generators (``tools/``, ``task_board/``): primitives with
their inertia, and SDFormat snippets with Drake's contact properties.

Only the generators import this file (it is not part of the ``mpic_drake`` API).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Contact properties for point contact with SAP at 1 ms (docs/architecture.md §2).
#
# Stiffness 5e4 N/m: a 5 N press penetrates 0.1 mm, a 20 N push 0.4 mm. It stands for the
# compliance of the tool flange, F/T sensor and board mount in series with the contact; it is
# still >= 13x the arm's Cartesian stiffness under the joint PD along z at the board (K_c =
# (J Kp^-1 J^T)^-1: 3.9e3 N/m; 1.7e3 N/m measured in a static press), so the series stiffness
# that force control sees, K_c K_e / (K_c + K_e), is within 8 % of a rigid board's. With the
# arm's apparent mass at the tip (~9 kg along z, (J M^-1 J^T)^-1) the arm-on-contact mode sits
# at ~12 Hz (24 Hz at 2e5 N/m, where the 10 ms MPC's 5 N hold bounced unless tau_d >= 5 ms).
#
# Dissipation: SAP models it as linear Kelvin-Voigt, f_n = k (phi + tau_d phi_dot) clamped at 0
# (drake:relaxation_time = tau_d; drake:hunt_crossley_dissipation is only read by the TAMSI,
# similar and lagged approximations). The clamp switches the contact off whenever the tip
# separates faster than phi / tau_d = f_n / (k tau_d). With the earlier tau_d = 10 ms at 2e5 N/m
# (damping 2000 N s/m) a 5 N press lifted off at 2.5 mm/s: the micro-vibrations that friction
# excites while sliding switched the contact on and off (1-5 N std of f_z, lift-off most of the
# time). tau_d = 5 ms at 5e4 N/m (damping 250 N s/m) lifts off only above 20 mm/s at 5 N and
# still damps the arm-on-contact mode (damping ratio 0.19 from the contact alone, the PD's
# joint damping adds to it): sliding at 5 N gives 0.02-0.15 N std of f_z (tests/test_contact.py).
POINT_STIFFNESS = 5.0e4
RELAXATION_TIME = 0.005
HUNT_CROSSLEY = 20.0
# Friction of machined aluminium / plastic on the anodised board, a typical dry value. A discrete
# MultibodyPlant uses the dynamic coefficient only (static = dynamic; Drake PR #16858 documents
# that mu_static is ignored), so both are written equal.
MU = 0.3


@dataclass(frozen=True)
class Primitive:
    """A box (size = (x, y, z)), a cylinder or a capsule (size = (radius, length), axis along
    z before ``rpy``) at a pose in its body.

    Attributes:
        name: geometry name (unique in the body).
        kind: "box", "cylinder" or "capsule" (contact-only: density 0).
        size: (x, y, z) of a box, (radius, length) of a cylinder or capsule (the length of
            its cylindrical part).
        xyz: position of its centre in the body frame.
        density: kg/m^3 (0 for geometry that adds no mass).
        rgba: colour of its visual.
        collide: whether it is contact geometry too.
        visible: whether it has a visual (contact-only shapes inside a visual have none).
        rpy: orientation (roll, pitch, yaw in rad) in the body frame.
    """

    name: str
    kind: str
    size: tuple
    xyz: tuple
    density: float = 0.0
    rgba: str = "0.7 0.7 0.7 1"
    collide: bool = True
    visible: bool = True
    rpy: tuple = (0.0, 0.0, 0.0)

    def __post_init__(self):
        if self.kind not in ("box", "cylinder", "capsule"):
            raise ValueError(f"Primitive '{self.name}': unknown kind '{self.kind}'")
        if self.kind == "capsule" and self.density != 0.0:
            raise ValueError(f"Primitive '{self.name}': a capsule is contact-only (density 0)")
        if self.density != 0.0 and any(self.rpy):
            raise ValueError(f"Primitive '{self.name}': only massless primitives may be rotated")

    @property
    def volume(self) -> float:
        if self.kind == "capsule":
            return 0.0  # contact-only
        if self.kind == "box":
            return float(np.prod(self.size))
        r, h = self.size
        return float(np.pi * r * r * h)

    @property
    def mass(self) -> float:
        return self.density * self.volume

    def inertia_about_centre(self) -> np.ndarray:
        """3x3 rotational inertia about the primitive's own centre, body axes."""
        m = self.mass
        if self.kind == "box":
            x, y, z = self.size
            return m / 12.0 * np.diag([y * y + z * z, x * x + z * z, x * x + y * y])
        r, h = self.size
        i_xy = m * (3 * r * r + h * h) / 12.0
        return np.diag([i_xy, i_xy, 0.5 * m * r * r])

    def geometry_xml(self) -> str:
        if self.kind == "box":
            return f"<box><size>{_f(self.size)}</size></box>"
        r, h = self.size
        if self.kind == "capsule":
            return f"<capsule><radius>{r:.6g}</radius><length>{h:.6g}</length></capsule>"
        return f"<cylinder><radius>{r:.6g}</radius><length>{h:.6g}</length></cylinder>"


def _f(v) -> str:
    return " ".join(f"{float(x):.6g}" for x in v)


def composite_inertial(parts: list[Primitive], extra_mass: float = 0.0,
                       extra_xyz: tuple = (0.0, 0.0, 0.0)) -> tuple[float, np.ndarray, np.ndarray]:
    """Mass, centre of mass and inertia about it of a set of primitives (plus a point mass).

    Returns:
        (mass, com (3,), inertia (3, 3) about the com, body axes).
    """
    masses = [p.mass for p in parts] + [extra_mass]
    centres = [np.array(p.xyz, float) for p in parts] + [np.array(extra_xyz, float)]
    m = float(sum(masses))
    com = sum(mi * ci for mi, ci in zip(masses, centres, strict=True)) / m
    inertia = np.zeros((3, 3))
    for p, c in zip(parts, centres[:-1], strict=True):
        r = c - com
        inertia += p.inertia_about_centre() + p.mass * (r @ r * np.eye(3) - np.outer(r, r))
    r = centres[-1] - com
    inertia += extra_mass * (r @ r * np.eye(3) - np.outer(r, r))
    return m, com, inertia


def contact_properties_xml(indent: str = "          ") -> str:
    return "\n".join([
        f"{indent}<drake:proximity_properties>",
        f"{indent}  <drake:point_contact_stiffness>{POINT_STIFFNESS:g}"
        "</drake:point_contact_stiffness>",
        f"{indent}  <drake:hunt_crossley_dissipation>{HUNT_CROSSLEY:g}"
        "</drake:hunt_crossley_dissipation>",
        f"{indent}  <drake:relaxation_time>{RELAXATION_TIME:g}</drake:relaxation_time>",
        f"{indent}  <drake:mu_dynamic>{MU:g}</drake:mu_dynamic>",
        f"{indent}  <drake:mu_static>{MU:g}</drake:mu_static>",
        f"{indent}</drake:proximity_properties>",
    ])


def link_xml(name: str, parts: list[Primitive], pose: str = "0 0 0 0 0 0",
             mass: float | None = None, com=None, inertia=None, frames=()) -> str:
    """An SDFormat <link> with visuals and collisions of ``parts`` and its inertial.

    Args:
        name: link name.
        parts: its primitives.
        pose: the link pose in the model frame (SDFormat "x y z r p y").
        mass, com, inertia: inertial (default: the composite of ``parts``); mass 0 for a link
            welded to the world where no inertia is needed.
        frames: (frame name, "x y z r p y" in the link) pairs, written after the link.
    """
    if mass is None:
        mass, com, inertia = composite_inertial(parts)
    lines = [f'    <link name="{name}">', f"      <pose>{pose}</pose>"]
    if mass > 0:
        lines += ["      <inertial>",
                  f"        <pose>{_f(com)} 0 0 0</pose>",
                  f"        <mass>{mass:.6g}</mass>",
                  "        <inertia>",
                  f"          <ixx>{inertia[0, 0]:.6g}</ixx><ixy>{inertia[0, 1]:.6g}</ixy>"
                  f"<ixz>{inertia[0, 2]:.6g}</ixz>",
                  f"          <iyy>{inertia[1, 1]:.6g}</iyy><iyz>{inertia[1, 2]:.6g}</iyz>"
                  f"<izz>{inertia[2, 2]:.6g}</izz>",
                  "        </inertia>",
                  "      </inertial>"]
    for p in parts:
        pose = f"{_f(p.xyz)} {_f(p.rpy)}"
        if p.visible:
            lines += [f'      <visual name="{p.name}">',
                      f"        <pose>{pose}</pose>",
                      f"        <geometry>{p.geometry_xml()}</geometry>",
                      f"        <material><diffuse>{p.rgba}</diffuse></material>",
                      "      </visual>"]
        if p.collide:
            lines += [f'      <collision name="{p.name}">',
                      f"        <pose>{pose}</pose>",
                      f"        <geometry>{p.geometry_xml()}</geometry>",
                      contact_properties_xml("        "),
                      "      </collision>"]
    lines.append("    </link>")
    for fname, fpose in frames:
        lines += [f'    <frame name="{fname}" attached_to="{name}">',
                  f"      <pose relative_to=\"{name}\">{fpose}</pose>", "    </frame>"]
    return "\n".join(lines)


def model_xml(model_name: str, body: str, comment: str) -> str:
    return "\n".join([
        '<?xml version="1.0"?>',
        "<!--",
        comment.rstrip(),
        "-->",
        '<sdf version="1.9" xmlns:drake="http://drake.mit.edu">',
        f'  <model name="{model_name}">',
        body,
        "  </model>",
        "</sdf>",
        "",
    ])
