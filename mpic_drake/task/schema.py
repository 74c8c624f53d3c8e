"""Task-Skill-MP data model (paper §II-B, §II-E; docs/architecture.md §4.2): YAML files,
validation, numbers.

A *task* is an ordered list of *skills*, a skill an ordered list of manipulation primitives, and
each primitive is the paper's ``MP = (P, Q, B, C)`` (eq. (3)):

* ``P`` -- :class:`Objective`: which demonstration segment the MP was trained from and which DMP
  objectives it tracks (joint positions, TCP pose, wrench). An MP without a segment follows a
  *generated* path (the paper's first MP, "move to the start of the demonstration").
* ``Q`` -- :class:`ControlStrategy`: the weights of the stage cost (11), path-dynamics weights,
  the nominal path speed, the environment stiffness and the force-controlled axes; a named preset
  (:data:`PRESETS`) plus per-field overrides.
* ``B`` -- :class:`Constraints`: joint box, Cartesian boxes on the TCP or the elbow, force
  bounds, TCP speed, progress speed and input bounds.
* ``C`` -- :class:`Conditions`: the MP ends when the progress reaches the end of its span (the
  paper's rule), earlier when a threshold on the TCP position or the wrench is met or after a
  set duration; error conditions (force exceeded, stuck, timeout, span ended without the
  expected threshold) trigger a :class:`Reaction`. :mod:`mpic_drake.sequencer.system` executes them.

Every MP owns a span ``[s_i, s_{i+1}]`` of the global progress ``s in [0, 1]``, eq. (12); the
spans of all MPs, in task order, must tile [0, 1] without gaps or overlaps.

Frames. The MPC's numbers (:class:`~mpic_drake.messages.MpSpec`) are world-aligned. A strategy
may state its per-axis values (``Q_p``, ``Q_F``, ``K_e``, ``force_axes``) in the ``tool`` frame
and constraints and conditions may state wrench or position axes in it; they are mapped to world
axes with the task's ``tool_axes``: the world axis that each tool axis points along while the
task runs (default ``[x, -y, -z]``: the tool points down, so tool z = -world z, as for the
Panda's tools over the board). The mapping must be a signed permutation, which maps diagonal
weights and axis selections exactly; signed quantities (thresholds) change sign with the axis.
The paper's hybrid insertion controls the force "in the end effector's z direction": the
``hybrid_force_motion`` preset is stated in the tool frame and lands on world z. A position
threshold may also be stated in the ``goal`` frame: relative to the MP's goal (the end of its
reference), so that it moves with the workpiece (:class:`Threshold`).

Files are loaded with ``pydrake.common.yaml.yaml_load_typed`` and saved with ``yaml_dump_typed``
(load, save, load gives an equal :class:`Task`). Before the typed load the raw YAML is checked
against the schema, so that every error -- unknown key, wrong type, wrong length, bad value, spans
that overlap or leave a gap -- is a :class:`TaskFileError` that names the file, the field path
(``skills[1].mps[0].strategy.Q_p[2]``) and the value.

Example (one MP)::

    name: demo
    skills:
    - name: approach
      mps:
      - name: move_to_start
        span: [0.0, 1.0]
        objective: {joint: true, pose: false}
        strategy: {preset: joint_motion, sdot_ref: 0.2}
        conditions:
          errors:
          - {kind: timeout, limit: 10.0, reaction: {kind: hold}}
"""

import dataclasses
import math
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_dump_typed, yaml_load, yaml_load_typed

from mpic_drake.messages import INF, NQ, MpSpec, MpWindow
from mpic_drake.robot import panda_params

# Axis names. Positions (Q_p's 6 entries are these, then rx, ry, rz: see ControlStrategy).
POSITION_AXES = ("x", "y", "z")
# Wrench entries, docs/architecture.md §3 order [f_x, f_y, f_z, m_x, m_y, m_z].
WRENCH_AXES = ("fx", "fy", "fz", "mx", "my", "mz")
FRAMES = ("world", "tool")
# A threshold may also be stated relative to the MP's goal (see Threshold).
THRESHOLD_FRAMES = FRAMES + ("goal",)
BOX_FRAMES = ("tcp", "elbow")
GENERATED_PATHS = ("to_next_start", "lift")
THRESHOLD_SIGNALS = ("wrench", "position")
ERROR_KINDS = ("force_exceeded", "stuck", "timeout", "missed")
FORCE_LIMIT_AXES = ("force", "torque") + WRENCH_AXES
REACTION_KINDS = ("hold", "retreat_path", "retreat_up", "restart_mp", "restart_skill", "spiral")

# Tolerance of the span tiling check (spans are written as decimals in files).
SPAN_TOLERANCE = 1e-9


# --------------------------------------------------------------------------------------------
# Presets of the control strategy Q
# --------------------------------------------------------------------------------------------

# The presets live here and only here, so they are easy to retune. Values: those the MPC's own
# closed-loop tests and benchmark problems use (mpic_drake/mpc/problems.py: Cartesian motion and
# hybrid force/motion weights, path weights), extended consistently to the other presets. Scale
# (docs/architecture.md §4.3, stage cost (11) with N_q = I/pi, N_F = I/1370): 1 mm of TCP error
# costs 0.5 * 1e5 * 1e-6 = 0.05; 1.5 mrad per joint (about 1 mm at the TCP) costs about as much with
# Q_q = 4e5 through N_q; 1 N of force error costs 0.5 * 2e6 / 1370^2 = 0.53 (force tracking is
# stiffer than position, as force errors matter more in contact); rotations get a tenth of the
# position weight; R = 0.1 on qdot_d. Per-axis vectors are in the preset's ``frame``.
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
    # hard stop (k_stop = 5e4 N/m, mpic_drake/station/snap_fit.py). The force loop's gain is
    # inversely proportional to the model's K_e: with the generic 1e4 the MPC underestimates the
    # stop five times, and once the latch gives the plug chatters on the stop (measured: force
    # swinging between +5 and -37 N at about 16 Hz, peaks over the 40 N bound). Stated for the
    # stop, the loop is slower on the latch's soft ramp (about 4e3 N/m), which the path-following
    # progress absorbs (s waits for the force).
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


# --------------------------------------------------------------------------------------------
# Schema (dataclasses for yaml_load_typed / yaml_dump_typed)
# --------------------------------------------------------------------------------------------
# No `from __future__ import annotations` in this module: Drake's YAML loader reads the field
# types from the dataclass fields, which must be real types rather than strings.


@dataclass
class Objective:
    """The control objective P of an MP: what it tracks and where that comes from.

    Attributes:
        segment: index of the demonstration segment whose DMPs give the MP's reference, or None
            for a generated path (see ``generated``).
        generated: for ``segment: null`` only: ``to_next_start`` -- from the robot's
            configuration at MP entry to the start of the next MP's reference (the paper's first
            MP); ``lift`` -- straight up (world +z) by ``lift_m`` from the pose at MP entry.
        lift_m: lift distance of a ``lift`` path (m).
        joint, pose, wrench: which DMP objectives the MP tracks (q*, p*, F* of eq. (3)).
        dmp_file: trained DMPs of this MP (relative to the task file), if not the task's file.
    """

    segment: int | None = None
    generated: str = "to_next_start"
    lift_m: float = 0.05
    joint: bool = False
    pose: bool = True
    wrench: bool = False
    dmp_file: str | None = None


@dataclass
class ControlStrategy:
    """The control strategy Q of an MP: a preset from :data:`PRESETS` and overrides.

    Every field left out (None) takes the preset's value. The per-axis overrides ``Q_p``,
    ``Q_F``, ``K_e`` and ``force_axes`` are stated in ``frame`` (``world`` or ``tool``).

    Attributes:
        preset: ``joint_motion``, ``cartesian_motion``, ``hybrid_force_motion``, ``snap_insert``,
            ``pure_force``.
        frame: frame of the per-axis overrides.
        Q_q (7), Q_p (6: x, y, z, rx, ry, rz), Q_F (6), R (7): diagonals of the weights of (11).
        Q_s, Q_sdot, R_s: path-dynamics weights of (11).
        sdot_ref: nominal path speed (1/s of global progress).
        K_e (6): environment stiffness (N/m, Nm/rad) of the force dynamics.
        force_axes: force-controlled axes, names from ``fx fy fz mx my mz``.
    """

    preset: str = "cartesian_motion"
    frame: str = "world"
    Q_q: list[float] | None = None
    Q_p: list[float] | None = None
    Q_F: list[float] | None = None
    R: list[float] | None = None
    Q_s: float | None = None
    Q_sdot: float | None = None
    R_s: float | None = None
    sdot_ref: float | None = None
    K_e: list[float] | None = None
    force_axes: list[str] | None = None


@dataclass
class CartesianBox:
    """A box on the world position of a named frame (``tcp`` or ``elbow``), paper §III-B."""

    frame: str = "tcp"
    lower: list[float] = field(default_factory=lambda: [-INF] * 3)
    upper: list[float] = field(default_factory=lambda: [INF] * 3)


@dataclass
class Constraints:
    """The constraints B of an MP. Fields left out keep the MPC's defaults (MpSpec).

    Attributes:
        q_min, q_max (7): joint box (rad); defaults are the Panda's limits.
        boxes: Cartesian boxes on the TCP or the elbow (several on one frame intersect).
        F_max (6): bound on ``|F|`` per axis (N, Nm), stated in ``force_frame``.
        force_frame: ``world`` or ``tool``.
        tcp_speed_max: bound on the TCP speed (m/s).
        sdot_min, sdot_max: path speed bounds (1/s).
        qdot_d_max (7): input bound ``|qdot_d|`` (rad/s).
        sddot_max: input bound ``|sddot|`` (1/s^2).
    """

    q_min: list[float] | None = None
    q_max: list[float] | None = None
    boxes: list[CartesianBox] = field(default_factory=list)
    F_max: list[float] | None = None
    force_frame: str = "world"
    tcp_speed_max: float | None = None
    sdot_min: float | None = None
    sdot_max: float | None = None
    qdot_d_max: list[float] | None = None
    sddot_max: float | None = None


@dataclass
class Threshold:
    """A per-axis threshold that ends an MP early (e.g. contact detected).

    Met when every bound given holds: ``value > greater`` and/or ``value < smaller`` (both
    given: inside the band). Wrench values follow docs/architecture.md §3 (pressing down reads
    ``f_z < 0`` in world); positions are the TCP's world position, or its components along the
    tool's axes.

    A position threshold in the ``goal`` frame compares the TCP position minus the MP's goal,
    along world axes: the goal is the TCP position of the path reference at the MP's end
    (``s = span[1]``, the MP's own reference, eq. (12)). It moves with the reference when the
    workpiece moves (a goal offset, paper §III-B), where a ``world`` height would stay behind;
    e.g. ``{signal: position, axis: z, frame: goal, smaller: 0.0005}``: the TCP is less than
    0.5 mm above the MP's demonstrated end height (or anywhere below it). It needs the MP's pose
    objective and, in the sequencer, the ``path_reference`` input. Wrench thresholds have no
    goal frame.

    Attributes:
        signal: ``wrench`` or ``position``.
        axis: ``fx fy fz mx my mz`` for a wrench, ``x y z`` for a position.
        frame: ``world`` or ``tool``; ``goal`` for a position (world axes, relative to the
            MP's goal).
        greater, smaller: the bounds (N, Nm or m).
        dwell_s: the bounds must hold this long without a break (s), against noise on the
            wrench estimate; 0 means at once.
    """

    signal: str = "wrench"
    axis: str = "fz"
    frame: str = "world"
    greater: float | None = None
    smaller: float | None = None
    dwell_s: float = 0.0


@dataclass
class Reaction:
    """What the sequencer does when an error condition fires (itself an MP, see sequencer).

    Attributes:
        kind: ``hold`` (hold position; the task fails), ``retreat_path`` (go back along the
            path to the MP's start at ``speed``, then restart the MP), ``retreat_up`` (straight
            up by ``distance`` from the current TCP pose in ``duration_s``, then hold; the task
            fails), ``restart_mp`` (progress jumps back to the MP's start), ``restart_skill``
            (back to the start of the skill's first MP), ``spiral`` (an Archimedean spiral
            search in the world xy plane around the current TCP position, pressing down with
            ``spiral_force``; it succeeds when the TCP drops by ``spiral_depth`` and the MP
            resumes where it stopped; otherwise the task fails).
        distance: lift of ``retreat_up`` (m).
        speed: progress speed of ``retreat_path`` (1/s, positive).
        duration_s: duration of the ``retreat_up`` and ``spiral`` motions (s).
        timeout_s: a reaction motion that has not finished after this long fails the task.
        max_retries: how often the reactions that retry (``retreat_path``, ``restart_mp``,
            ``restart_skill``, ``spiral``) may fire for this MP before the task fails.
        spiral_radius: final radius of the spiral (m).
        spiral_pitch: radial growth per turn (m).
        spiral_force: pressing force of the spiral (N, world -z).
        spiral_depth: drop of the TCP that ends the search successfully (m).
    """

    kind: str = "hold"
    distance: float = 0.03
    speed: float = 0.1
    duration_s: float = 3.0
    timeout_s: float = 15.0
    max_retries: int = 1
    spiral_radius: float = 0.004
    spiral_pitch: float = 0.001
    spiral_force: float = 5.0
    spiral_depth: float = 0.002


@dataclass
class ErrorCondition:
    """An error condition of an MP and its reaction.

    Attributes:
        kind: ``force_exceeded`` (``|value of axis| > limit``), ``stuck`` (progress advanced by
            less than ``min_progress`` during the last ``limit`` seconds), ``timeout`` (more than
            ``limit`` seconds in the MP) or ``missed`` (the span ended and none of the MP's
            thresholds was met, e.g. no contact where contact was expected).
        limit: N or Nm for ``force_exceeded``, seconds for ``stuck`` and ``timeout``; unused
            for ``missed``.
        axis: ``force_exceeded`` only: ``force`` (norm of f), ``torque`` (norm of m) or one of
            ``fx fy fz mx my mz`` in ``frame``.
        frame: ``world`` or ``tool``.
        min_progress: ``stuck`` only: the advance of ``s`` that counts as progress.
        reaction: the reaction.
    """

    kind: str = "timeout"
    limit: float = 0.0
    axis: str = "force"
    frame: str = "world"
    min_progress: float = 1e-3
    reaction: Reaction = field(default_factory=Reaction)


@dataclass
class Conditions:
    """The transition and error conditions C of an MP.

    The MP ends when ``s`` reaches the end of its span (always), earlier when any threshold is
    met or after ``duration_s`` in the MP (an *early transition*, see sequencer).

    Attributes:
        thresholds: any one met ends the MP early.
        duration_s: the MP ends after this time in it, if given.
        errors: error conditions with their reactions, checked in order.
    """

    thresholds: list[Threshold] = field(default_factory=list)
    duration_s: float | None = None
    errors: list[ErrorCondition] = field(default_factory=list)


@dataclass
class MP:
    """A manipulation primitive ``(P, Q, B, C)``, eq. (3), and its span of global progress."""

    name: str = ""
    span: list[float] = field(default_factory=lambda: [0.0, 1.0])
    objective: Objective = field(default_factory=Objective)
    strategy: ControlStrategy = field(default_factory=ControlStrategy)
    constraints: Constraints = field(default_factory=Constraints)
    conditions: Conditions = field(default_factory=Conditions)


@dataclass
class Skill:
    """A reusable sequence of MPs (peg-in-hole, snap-insert, ...)."""

    name: str = ""
    mps: list[MP] = field(default_factory=list)


@dataclass
class Task:
    """A task: skills in order, whose MPs tile the global progress [0, 1] (eq. (12)).

    Attributes:
        name: the task's name.
        description: free text.
        tool_axes: the world axis each tool axis (x, y, z) points along while the task runs,
            e.g. ``[x, -y, -z]`` (tool pointing down); maps ``tool``-frame values to world.
        demonstration: the demonstration file the MPs' segments come from (relative to the task
            file), if any.
        dmp_file: the trained DMPs of the task (relative to the task file), if any.
        skills: the skills in order.
    """

    name: str = ""
    description: str = ""
    tool_axes: list[str] = field(default_factory=lambda: ["x", "-y", "-z"])
    demonstration: str | None = None
    dmp_file: str | None = None
    skills: list[Skill] = field(default_factory=list)

    # -- structure -----------------------------------------------------------------------

    def mps(self) -> list[MP]:
        """All MPs of the task in execution order."""
        return [mp for skill in self.skills for mp in skill.mps]

    def num_mps(self) -> int:
        return sum(len(skill.mps) for skill in self.skills)

    def boundaries(self) -> np.ndarray:
        """(M + 1,) MP boundaries ``s_0 = 0 < s_1 < ... < s_M = 1`` (eq. (12))."""
        mps = self.mps()
        return np.array([mps[0].span[0]] + [mp.span[1] for mp in mps], dtype=float)

    def skill_index(self) -> np.ndarray:
        """(M,) the skill each MP belongs to."""
        return np.array([k for k, skill in enumerate(self.skills) for _ in skill.mps], dtype=int)

    def skill_first_mp(self, mp_index: int) -> int:
        """Index of the first MP of the skill that MP ``mp_index`` belongs to."""
        skills = self.skill_index()
        return int(np.flatnonzero(skills == skills[mp_index])[0])

    def dmp_path(self, mp_index: int, base_dir: str | Path = ".") -> Path | None:
        """The DMP file of an MP (its own, else the task's), resolved against ``base_dir``."""
        name = self.mps()[mp_index].objective.dmp_file or self.dmp_file
        return None if name is None else Path(base_dir) / name

    # -- numbers for the MPC -------------------------------------------------------------

    def tool_map(self) -> "AxisMap":
        return AxisMap.from_names(self.tool_axes)

    def to_mp_specs(self) -> list[MpSpec]:
        """The MPs as the MPC's numbers (world-aligned), one :class:`MpSpec` each."""
        axes = self.tool_map()
        return [mp_to_spec(mp, axes) for mp in self.mps()]

    def to_window(self) -> MpWindow:
        """The initial :class:`MpWindow` of the task: MP 0 active, epoch 0."""
        return MpWindow(self.boundaries(), self.to_mp_specs())

    # -- files ---------------------------------------------------------------------------

    def validate(self, source: str = "<task>") -> "Task":
        """Checks the values (spans, weights, frames, ...); raises :class:`TaskFileError`."""
        _validate_task(self, source)
        return self

    def dumps(self) -> str:
        """The task as YAML text (``yaml_dump_typed``)."""
        return yaml_dump_typed(self)

    def save(self, path: str | Path) -> None:
        """Writes the task as YAML (``yaml_dump_typed``); ``load_task`` reads it back equal."""
        self.validate(str(path))
        Path(path).write_text(self.dumps())


# --------------------------------------------------------------------------------------------
# Frames
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class AxisMap:
    """A signed permutation from tool axes to world axes (see the module docstring).

    Attributes:
        perm: (3,) the world axis index each tool axis points along.
        sign: (3,) +1 or -1.
    """

    perm: tuple[int, int, int] = (0, 1, 2)
    sign: tuple[float, float, float] = (1.0, 1.0, 1.0)

    @staticmethod
    def from_names(names) -> "AxisMap":
        """Parses e.g. ``["x", "-y", "-z"]``; raises ValueError if not a signed permutation."""
        if len(names) != 3:
            raise ValueError("needs 3 axis names")
        perm, sign = [], []
        for name in names:
            n = str(name).strip()
            s = -1.0 if n.startswith("-") else 1.0
            n = n.lstrip("+-")
            if n not in POSITION_AXES:
                raise ValueError(f"'{name}' is not one of x, y, z, -x, -y, -z")
            perm.append(POSITION_AXES.index(n))
            sign.append(s)
        if sorted(perm) != [0, 1, 2]:
            raise ValueError("each world axis must appear once")
        return AxisMap(tuple(perm), tuple(sign))

    def weights_to_world(self, v, frame: str) -> np.ndarray:
        """Maps a 6-vector of per-axis magnitudes (weights, stiffness, bounds) to world axes."""
        v = np.asarray(v, dtype=float)
        if frame == "world":
            return v.copy()
        out = np.empty(6)
        for i in range(3):
            out[self.perm[i]] = v[i]
            out[3 + self.perm[i]] = v[3 + i]
        return out

    def axis_to_world(self, axis: int, frame: str) -> tuple[int, float]:
        """World index (0..5) and sign of the component ``axis`` (0..5) of ``frame``."""
        if frame == "world":
            return axis, 1.0
        return (axis // 3) * 3 + self.perm[axis % 3], self.sign[axis % 3]


# --------------------------------------------------------------------------------------------
# Conversion to MpSpec
# --------------------------------------------------------------------------------------------


def resolve_strategy(strategy: ControlStrategy, axes: AxisMap) -> dict:
    """The strategy's numbers in world axes: the preset, then the overrides.

    Args:
        strategy: the (validated) strategy.
        axes: the task's tool-to-world map.

    Returns:
        A dict with Q_q, Q_p, Q_F, R, K_e (arrays), Q_s, Q_sdot, R_s, sdot_ref (floats) and
        force_axes ((6,) bool), world-aligned.
    """
    preset = PRESETS[strategy.preset]
    out = {}
    for name in ("Q_q", "R"):
        v = getattr(strategy, name)
        out[name] = np.array(preset[name] if v is None else v, dtype=float)
    for name in ("Q_p", "Q_F", "K_e"):
        v = getattr(strategy, name)
        out[name] = (axes.weights_to_world(preset[name], preset["frame"]) if v is None
                     else axes.weights_to_world(v, strategy.frame))
    for name in ("Q_s", "Q_sdot", "R_s", "sdot_ref"):
        v = getattr(strategy, name)
        out[name] = float(preset[name] if v is None else v)
    names, frame = ((preset["force_axes"], preset["frame"]) if strategy.force_axes is None
                    else (strategy.force_axes, strategy.frame))
    selection = np.zeros(6)
    selection[[WRENCH_AXES.index(a) for a in names]] = 1.0
    out["force_axes"] = axes.weights_to_world(selection, frame) > 0.5
    return out


def mp_to_spec(mp: MP, axes: AxisMap) -> MpSpec:
    """One MP as the MPC's :class:`MpSpec` (world-aligned weights and bounds).

    Args:
        mp: the (validated) MP.
        axes: the task's tool-to-world map.

    Returns:
        The MpSpec; constraints left out keep MpSpec's defaults.
    """
    q = resolve_strategy(mp.strategy, axes)
    c = mp.constraints
    kw = dict(name=mp.name, s_start=float(mp.span[0]), s_end=float(mp.span[1]), **q)
    for name in ("q_min", "q_max", "qdot_d_max"):
        if getattr(c, name) is not None:
            kw[name] = np.array(getattr(c, name), dtype=float)
    for name in ("tcp_speed_max", "sdot_min", "sdot_max", "sddot_max"):
        if getattr(c, name) is not None:
            kw[name] = float(getattr(c, name))
    if c.F_max is not None:
        kw["F_max"] = axes.weights_to_world(c.F_max, c.force_frame)
    for frame in BOX_FRAMES:
        boxes = [b for b in c.boxes if b.frame == frame]
        if boxes:
            kw[f"{frame}_lower"] = np.max([b.lower for b in boxes], axis=0).astype(float)
            kw[f"{frame}_upper"] = np.min([b.upper for b in boxes], axis=0).astype(float)
    return MpSpec(**kw)


# --------------------------------------------------------------------------------------------
# Loading, schema check and validation
# --------------------------------------------------------------------------------------------


class TaskFileError(ValueError):
    """A bad task file or Task: names the source, the field path and the value.

    Attributes:
        source: the file name (or ``<task>``).
        path: the field path, e.g. ``skills[1].mps[0].strategy.Q_p[2]`` (empty for the file).
        value: the offending value.
        problem: what is wrong.
    """

    def __init__(self, source: str, path: str, problem: str, value=None, show_value=True):
        self.source, self.path, self.problem, self.value = source, path, problem, value
        where = f"{source}: {path}" if path else source
        shown = f" (got {value!r})" if show_value else ""
        super().__init__(f"{where}: {problem}{shown}")


def load_task(path: str | Path) -> Task:
    """Loads and validates a task file.

    Args:
        path: the YAML file.

    Returns:
        The validated :class:`Task`.

    Raises:
        TaskFileError: missing, empty or non-YAML file, schema or value error.
    """
    source = str(path)
    try:
        text = Path(path).read_text()
    except FileNotFoundError:
        raise TaskFileError(source, "", "no such file", show_value=False) from None
    except (OSError, UnicodeDecodeError) as e:
        raise TaskFileError(source, "", f"cannot read the file: {e}", show_value=False) from None
    return loads_task(text, source)


def loads_task(text: str, source: str = "<string>") -> Task:
    """Loads and validates a task from YAML text (see :func:`load_task`)."""
    if not text.strip():
        raise TaskFileError(source, "", "the file is empty", show_value=False)
    try:
        raw = yaml_load(data=text)
    except Exception as e:  # the YAML parser's errors: no common base class to name
        first = [line.strip() for line in str(e).strip().splitlines() if line.strip()]
        raise TaskFileError(source, "", "not valid YAML: " + " ".join(first[:4]),
                            show_value=False) from None
    if raw is None:
        raise TaskFileError(source, "", "the file holds no YAML document", show_value=False)
    _check_schema(raw, Task, "", source)
    try:
        task = yaml_load_typed(schema=Task, data=text)
    except Exception as e:  # pragma: no cover - the schema check above accepts only loadable
        raise TaskFileError(source, "", f"cannot load: {e}", show_value=False) from None
    return task.validate(source)


def _unwrap_optional(tp):
    """Returns (inner type, True) for ``X | None``, else (tp, False)."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0], True
    return tp, False


def _check_schema(value, tp, path: str, source: str) -> None:
    """Checks raw YAML data against a schema type, raising path-named TaskFileErrors."""
    tp, optional = _unwrap_optional(tp)
    if value is None:
        if optional:
            return
        raise TaskFileError(source, path or "<root>", "must not be empty (null)", value)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise TaskFileError(source, path or "<root>",
                                f"expected a mapping of {tp.__name__} fields", value)
        hints = typing.get_type_hints(tp)
        known = [f.name for f in dataclasses.fields(tp)]
        for key, item in value.items():
            sub = f"{path}.{key}" if path else str(key)
            if key not in known:
                raise TaskFileError(source, sub, f"unknown key for {tp.__name__} (known keys: "
                                    f"{', '.join(known)})", key)
            _check_schema(item, hints[key], sub, source)
        return
    if typing.get_origin(tp) is list:
        if not isinstance(value, list):
            raise TaskFileError(source, path, "expected a list", value)
        (item_tp,) = typing.get_args(tp)
        for i, item in enumerate(value):
            _check_schema(item, item_tp, f"{path}[{i}]", source)
        return
    if tp is bool:
        ok = isinstance(value, bool)
    elif tp is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif tp is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    elif tp is str:
        ok = isinstance(value, str)
    else:  # pragma: no cover - the schema uses only the types above
        raise TypeError(f"unsupported schema type {tp}")
    if not ok:
        raise TaskFileError(source, path, f"expected {tp.__name__}", value)


class _Checker:
    """Value checks with field paths; raises :class:`TaskFileError` at the first error."""

    def __init__(self, source: str):
        self.source = source

    def fail(self, path, problem, value=None, show_value=True):
        raise TaskFileError(self.source, path, problem, value, show_value)

    def choice(self, path, value, allowed):
        if value not in allowed:
            self.fail(path, f"must be one of {', '.join(allowed)}", value)

    def number(self, path, value, *, low=None, strict=False, finite=True):
        if value is None:
            return
        if math.isnan(value) or (finite and math.isinf(value)):
            self.fail(path, "must be a finite number", value)
        if low is not None and (value < low or (strict and value == low)):
            self.fail(path, f"must be {'>' if strict else '>='} {low}", value)

    def vector(self, path, values, n, *, low=None, strict=False, finite=True):
        if values is None:
            return
        if len(values) != n:
            self.fail(path, f"must have {n} entries, has {len(values)}", values)
        for i, v in enumerate(values):
            if low is not None and v < low and not math.isnan(v):
                self.fail(f"{path}[{i}]", f"must be >= {low}"
                          + (" (weights cannot be negative)" if low == 0 else ""), v)
            self.number(f"{path}[{i}]", v, low=low, strict=strict, finite=finite)

    def axes(self, path, names, allowed):
        for i, name in enumerate(names):
            self.choice(f"{path}[{i}]", name, allowed)
        if len(set(names)) != len(names):
            self.fail(path, "names an axis twice", names)


def _validate_task(task: Task, source: str) -> None:
    ck = _Checker(source)
    if not task.name:
        ck.fail("name", "a task needs a name", task.name)
    try:
        axes = AxisMap.from_names(task.tool_axes)
    except ValueError as e:
        ck.fail("tool_axes", f"must map tool x, y, z to distinct world axes: {e}", task.tool_axes)
    if not task.skills:
        ck.fail("skills", "a task needs at least one skill", task.skills)
    names = {}
    previous_end, previous_path = 0.0, None
    for k, skill in enumerate(task.skills):
        sp = f"skills[{k}]"
        if not skill.name:
            ck.fail(f"{sp}.name", "a skill needs a name", skill.name)
        if not skill.mps:
            ck.fail(f"{sp}.mps", "a skill needs at least one MP", skill.mps)
        for j, mp in enumerate(skill.mps):
            mpath = f"{sp}.mps[{j}]"
            if not mp.name:
                ck.fail(f"{mpath}.name", "an MP needs a name", mp.name)
            if mp.name in names:
                ck.fail(f"{mpath}.name", f"the name is already used by {names[mp.name]}",
                        mp.name)
            names[mp.name] = mpath
            # Spans tile [0, 1], eq. (12).
            if len(mp.span) != 2:
                ck.fail(f"{mpath}.span", "must be [start, end]", mp.span)
            start, end = mp.span
            ck.number(f"{mpath}.span[0]", start)
            ck.number(f"{mpath}.span[1]", end)
            if not start < end:
                ck.fail(f"{mpath}.span", "is empty: start must be below end", mp.span)
            if abs(start - previous_end) > SPAN_TOLERANCE:
                if previous_path is None:
                    ck.fail(f"{mpath}.span[0]", "the first MP must start at s = 0", start)
                kind = "overlaps" if start < previous_end else "leaves a gap after"
                ck.fail(f"{mpath}.span[0]",
                        f"{kind} the span of {previous_path} which ends at {previous_end}", start)
            previous_end, previous_path = end, mpath
            _validate_mp(ck, mp, mpath, axes)
    if abs(previous_end - 1.0) > SPAN_TOLERANCE:
        ck.fail(f"{previous_path}.span[1]", "the last MP must end at s = 1", previous_end)


def _validate_mp(ck: _Checker, mp: MP, path: str, axes: AxisMap) -> None:
    o = mp.objective
    op = f"{path}.objective"
    if o.segment is not None and o.segment < 0:
        ck.fail(f"{op}.segment", "must be >= 0", o.segment)
    ck.choice(f"{op}.generated", o.generated, GENERATED_PATHS)
    ck.number(f"{op}.lift_m", o.lift_m, low=0.0, strict=True)
    if not (o.joint or o.pose or o.wrench):
        ck.fail(op, "tracks nothing: set joint, pose or wrench", dataclasses.asdict(o))
    if o.segment is None and o.wrench:
        ck.fail(f"{op}.wrench", "a generated path (segment: null) has no wrench objective",
                o.wrench)

    s = mp.strategy
    qp = f"{path}.strategy"
    ck.choice(f"{qp}.preset", s.preset, tuple(PRESETS))
    ck.choice(f"{qp}.frame", s.frame, FRAMES)
    for name, n in (("Q_q", NQ), ("Q_p", 6), ("Q_F", 6), ("R", NQ)):
        ck.vector(f"{qp}.{name}", getattr(s, name), n, low=0.0)
    ck.vector(f"{qp}.K_e", s.K_e, 6, low=0.0, strict=True)
    for name in ("Q_s", "Q_sdot", "R_s", "sdot_ref"):
        ck.number(f"{qp}.{name}", getattr(s, name), low=0.0)
    if s.force_axes is not None:
        ck.axes(f"{qp}.force_axes", s.force_axes, WRENCH_AXES)
    q = resolve_strategy(s, axes)
    if np.any(q["Q_q"] > 0) and not o.joint:
        ck.fail(f"{qp}.Q_q", "weights a joint objective the MP does not track "
                "(objective.joint is false)", q["Q_q"].tolist())
    if np.any(q["Q_p"] > 0) and not o.pose:
        ck.fail(f"{qp}.Q_p", "weights a pose objective the MP does not track "
                "(objective.pose is false)", q["Q_p"].tolist())
    if (np.any(q["Q_F"] > 0) or np.any(q["force_axes"])) and not o.wrench:
        ck.fail(f"{qp}.Q_F", "force control needs a wrench objective "
                "(objective.wrench is false)", q["Q_F"].tolist())

    c = mp.constraints
    bp = f"{path}.constraints"
    for name in ("q_min", "q_max"):
        ck.vector(f"{bp}.{name}", getattr(c, name), NQ)
    q_min = panda_params.Q_MIN if c.q_min is None else np.asarray(c.q_min)
    q_max = panda_params.Q_MAX if c.q_max is None else np.asarray(c.q_max)
    for i in range(NQ):
        if not q_min[i] < q_max[i]:
            ck.fail(f"{bp}.q_max[{i}]", f"must be above q_min[{i}] = {q_min[i]}", q_max[i])
    for b, box in enumerate(c.boxes):
        xp = f"{bp}.boxes[{b}]"
        ck.choice(f"{xp}.frame", box.frame, BOX_FRAMES)
        ck.vector(f"{xp}.lower", box.lower, 3, finite=False)
        ck.vector(f"{xp}.upper", box.upper, 3, finite=False)
        for i in range(3):
            if not box.lower[i] < box.upper[i]:
                ck.fail(f"{xp}.upper[{i}]", f"must be above lower[{i}] = {box.lower[i]}",
                        box.upper[i])
    ck.vector(f"{bp}.F_max", c.F_max, 6, low=0.0, strict=True, finite=False)
    ck.choice(f"{bp}.force_frame", c.force_frame, FRAMES)
    ck.number(f"{bp}.tcp_speed_max", c.tcp_speed_max, low=0.0, strict=True, finite=False)
    ck.number(f"{bp}.sdot_min", c.sdot_min, low=0.0)
    ck.number(f"{bp}.sdot_max", c.sdot_max, low=0.0, strict=True)
    ck.vector(f"{bp}.qdot_d_max", c.qdot_d_max, NQ, low=0.0, strict=True)
    ck.number(f"{bp}.sddot_max", c.sddot_max, low=0.0, strict=True)
    spec = mp_to_spec(mp, axes)
    if spec.sdot_min > spec.sdot_max:
        ck.fail(f"{bp}.sdot_min", f"must not exceed sdot_max = {spec.sdot_max}", spec.sdot_min)
    if not spec.sdot_min <= spec.sdot_ref <= spec.sdot_max:
        ck.fail(f"{qp}.sdot_ref", f"must lie in [sdot_min, sdot_max] = [{spec.sdot_min}, "
                f"{spec.sdot_max}]", spec.sdot_ref)
    for frame in BOX_FRAMES:
        lo, hi = getattr(spec, f"{frame}_lower"), getattr(spec, f"{frame}_upper")
        if np.any(lo >= hi):
            ck.fail(f"{bp}.boxes", f"the boxes on '{frame}' do not intersect",
                    [lo.tolist(), hi.tolist()])

    cond = mp.conditions
    cp = f"{path}.conditions"
    for t, th in enumerate(cond.thresholds):
        tp = f"{cp}.thresholds[{t}]"
        ck.choice(f"{tp}.signal", th.signal, THRESHOLD_SIGNALS)
        ck.choice(f"{tp}.axis", th.axis,
                  WRENCH_AXES if th.signal == "wrench" else POSITION_AXES)
        ck.choice(f"{tp}.frame", th.frame, THRESHOLD_FRAMES)
        if th.frame == "goal" and th.signal != "position":
            ck.fail(f"{tp}.frame", "'goal' is for position thresholds only (a wrench threshold "
                    "is stated in world or tool)", th.frame)
        if th.frame == "goal" and not o.pose:
            ck.fail(f"{tp}.frame", "'goal' needs the MP's pose objective, whose end is the goal "
                    "(objective.pose is false)", th.frame)
        if th.greater is None and th.smaller is None:
            ck.fail(tp, "needs 'greater' or 'smaller'", dataclasses.asdict(th))
        ck.number(f"{tp}.dwell_s", th.dwell_s, low=0.0)
        ck.number(f"{tp}.greater", th.greater)
        ck.number(f"{tp}.smaller", th.smaller)
        if th.greater is not None and th.smaller is not None and th.greater >= th.smaller:
            ck.fail(f"{tp}.smaller", f"the band is empty: must be above greater = {th.greater}",
                    th.smaller)
    ck.number(f"{cp}.duration_s", cond.duration_s, low=0.0, strict=True)
    for e, err in enumerate(cond.errors):
        ep = f"{cp}.errors[{e}]"
        ck.choice(f"{ep}.kind", err.kind, ERROR_KINDS)
        if err.kind != "missed":
            ck.number(f"{ep}.limit", err.limit, low=0.0, strict=True)
        if err.kind == "missed" and not cond.thresholds:
            ck.fail(f"{ep}.kind", "'missed' needs at least one threshold in "
                    "conditions.thresholds", err.kind)
        ck.choice(f"{ep}.axis", err.axis, FORCE_LIMIT_AXES)
        ck.choice(f"{ep}.frame", err.frame, FRAMES)
        ck.number(f"{ep}.min_progress", err.min_progress, low=0.0, strict=True)
        r, rp = err.reaction, f"{ep}.reaction"
        ck.choice(f"{rp}.kind", r.kind, REACTION_KINDS)
        for name in ("distance", "speed", "duration_s", "timeout_s", "spiral_radius",
                     "spiral_pitch", "spiral_force", "spiral_depth"):
            ck.number(f"{rp}.{name}", getattr(r, name), low=0.0, strict=True)
        if r.max_retries < 0:
            ck.fail(f"{rp}.max_retries", "must be >= 0", r.max_retries)
        if r.kind == "spiral" and r.spiral_pitch > r.spiral_radius:
            ck.fail(f"{rp}.spiral_pitch", f"must not exceed spiral_radius = {r.spiral_radius}",
                    r.spiral_pitch)


# --------------------------------------------------------------------------------------------
# mpic-drake validate
# --------------------------------------------------------------------------------------------


def _fmt(v) -> str:
    a = np.asarray(v, dtype=float)
    return "[" + ", ".join(f"{x:g}" for x in a.reshape(-1)) + "]"


def summarize(task: Task) -> str:
    """A human-readable summary: skills, MPs, spans, strategies, constraints, conditions."""
    axes = task.tool_map()
    mps = task.mps()
    lines = [f"task '{task.name}': {len(task.skills)} skills, {len(mps)} MPs, "
             f"tool axes {task.tool_axes}"]
    if task.description:
        lines.append(f"  {task.description}")
    index = 0
    for skill in task.skills:
        lines.append(f"  skill '{skill.name}'")
        for mp in skill.mps:
            spec = mp_to_spec(mp, axes)
            o = mp.objective
            tracks = [n for n in ("joint", "pose", "wrench") if getattr(o, n)]
            src = (f"segment {o.segment}" if o.segment is not None
                   else f"generated path '{o.generated}'")
            lines.append(f"    MP {index} '{mp.name}'  s in [{mp.span[0]:g}, {mp.span[1]:g}]  "
                         f"tracks {'+'.join(tracks)} from {src}")
            force = [WRENCH_AXES[i] for i in np.flatnonzero(spec.force_axes)]
            lines.append(f"      strategy {mp.strategy.preset}: Q_q {_fmt(spec.Q_q)} Q_p "
                         f"{_fmt(spec.Q_p)} Q_F {_fmt(spec.Q_F)} sdot_ref {spec.sdot_ref:g}"
                         f"  force axes (world) {force or 'none'}")
            b = []
            c = mp.constraints
            if c.F_max is not None:
                b.append(f"|F| <= {_fmt(spec.F_max)}")
            for box in c.boxes:
                b.append(f"{box.frame} in {_fmt(box.lower)}..{_fmt(box.upper)}")
            if c.tcp_speed_max is not None:
                b.append(f"tcp speed <= {spec.tcp_speed_max:g}")
            b.append(f"sdot in [{spec.sdot_min:g}, {spec.sdot_max:g}]")
            lines.append(f"      constraints: {'; '.join(b)}")
            cond = mp.conditions
            ends = ["progress reaches " + f"{mp.span[1]:g}"]
            for th in cond.thresholds:
                ends.append(describe_threshold(th))
            if cond.duration_s is not None:
                ends.append(f"{cond.duration_s:g} s elapsed")
            lines.append(f"      ends when: {' | '.join(ends)}")
            for err in cond.errors:
                lines.append(f"      on {_describe_error(err)} -> {err.reaction.kind}")
            index += 1
    return "\n".join(lines)


def describe_threshold(th: Threshold) -> str:
    """A threshold in words, e.g. ``wrench fz (tool) > 3`` or ``position z - goal z < 0.0005``.

    Args:
        th: the threshold.

    Returns:
        The description (used by ``mpic-drake validate`` and the sequencer's status reasons).
    """
    rel = " and ".join(([f"> {th.greater:g}"] if th.greater is not None else [])
                       + ([f"< {th.smaller:g}"] if th.smaller is not None else []))
    dwell = f" for {th.dwell_s:g} s" if th.dwell_s > 0 else ""
    value = (f"{th.axis} - goal {th.axis}" if th.frame == "goal"
             else f"{th.axis} ({th.frame})")
    return f"{th.signal} {value} {rel}{dwell}"


def _describe_error(err: ErrorCondition) -> str:
    if err.kind == "force_exceeded":
        return f"|{err.axis}| > {err.limit:g} ({err.frame})"
    if err.kind == "stuck":
        return f"stuck (s advances < {err.min_progress:g} in {err.limit:g} s)"
    if err.kind == "timeout":
        return f"timeout after {err.limit:g} s"
    return "span ended without a threshold met"


