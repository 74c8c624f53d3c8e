"""The Task-Skill-MP data model (paper §II-B, §II-E; docs/architecture.md §4.2): the
dataclasses that ``yaml_load_typed`` fills from a task file, and the words their fields take.

A *task* is an ordered list of *skills*, a skill an ordered list of manipulation primitives, and
each primitive is the paper's ``MP = (P, Q, B, C)`` (eq. (3)):

* ``P`` -- :class:`Objective`: which demonstration segment the MP was trained from and which DMP
  objectives it tracks (joint positions, TCP pose, wrench). An MP without a segment follows a
  *generated* path (the paper's first MP, "move to the start of the demonstration").
* ``Q`` -- :class:`ControlStrategy`: the weights of the stage cost (11), path-dynamics weights,
  the nominal path speed, the environment stiffness and the force-controlled axes; a named preset
  (:data:`mpic_drake.task.presets.PRESETS`) plus per-field overrides.
* ``B`` -- :class:`Constraints`: joint box, Cartesian boxes on the TCP or the elbow, force
  bounds, TCP speed, progress speed and input bounds.
* ``C`` -- :class:`Conditions`: the MP ends when the progress reaches the end of its span (the
  paper's rule), earlier when a threshold on the TCP position or the wrench is met or after a
  set duration; error conditions (force exceeded, stuck, timeout, span ended without the
  expected threshold) trigger a :class:`Reaction`. :mod:`mpic_drake.sequencer.system` executes them.

Every MP owns a span ``[s_i, s_{i+1}]`` of the global progress ``s in [0, 1]``, eq. (12); the
spans of all MPs, in task order, must tile [0, 1] without gaps or overlaps.

Per-axis values may be stated in the ``tool`` frame, mapped to world axes with the task's
``tool_axes`` (:mod:`mpic_drake.task.to_spec`, which also makes the MPC's numbers). Files:
:mod:`mpic_drake.task.load` (loading, validation, saving); :mod:`mpic_drake.task.summary`.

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

# No `from __future__ import annotations` in this module: Drake's YAML loader reads the field
# types from the dataclass fields, which must be real types rather than strings.

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mpic_drake.messages import INF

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
ERROR_KINDS = ("force_exceeded", "stuck", "timeout", "missed", "no_contact")
FORCE_LIMIT_AXES = ("force", "torque") + WRENCH_AXES
FORCE_ENTRIES = ("step", "blend")
REACTION_KINDS = ("hold", "retreat_path", "retreat_up", "restart_mp", "restart_skill", "spiral",
                  "probe")

# Tolerance of the span tiling check (spans are written as decimals in files).
SPAN_TOLERANCE = 1e-9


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
    """The control strategy Q of an MP: a preset from :data:`~mpic_drake.task.presets.PRESETS`
    and overrides.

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
        force_entry: how the MP's wrench reference starts when the sequencer enters it from
            the MP before: ``step`` (the demonstrated wrench at once) or ``blend`` (on its
            force-controlled axes from the contact force measured then, joining the
            demonstrated one over the entry blend; docs/architecture.md §4.2, "Bumpless
            entry").
        model_wrench: which components of the measured contact wrench the MPC's model
            carries (the force state of eq. (8b), docs/architecture.md §4.3): ``all`` or
            ``force_axes`` (only the MP's force-controlled axes; on its motion axes a contact
            force is left to the PD's stiffness). With ``all`` the plan pushes harder each
            cycle against a contact force on a motion axis, which is right for friction along
            a slide and winds up against a wall: a plug held against its socket's side (0.1 mm
            of clearance) was pushed with 5 N, then 17 N within 1.5 s, and popped out.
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
    force_entry: str = "step"
    model_wrench: str = "all"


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
        tcp_speed_max: bound on the TCP speed (m/s): in the MPC's plan (rows of its QP) and
            kept at 1 kHz by the speed guard.
        guard_speed_max: bound on the TCP speed (m/s) kept by the 1 kHz speed guard alone, with
            no rows in the MPC's QP (docs/architecture.md §4.3): it brakes a stored push that
            a contact releases (stick-slip, a peg that drops) without changing the plan.
        guard_axis_speed_max (3): the same per world axis x, y, z (m/s; ``.inf``: none), on
            top of ``guard_speed_max`` (the smallest acts on each axis), e.g. a bound along z
            alone.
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
    guard_speed_max: float | None = None
    guard_axis_speed_max: list[float] | None = None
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
            ``spiral_force`` at a constant speed; it succeeds when the TCP drops by
            ``spiral_depth`` and the MP resumes where it stopped -- after a ``missed``
            condition, at its span's end, the next MP starts; otherwise the task fails),
            ``probe`` (after a ``missed`` condition: on straight down, world -z, by
            ``distance`` in ``duration_s`` in Cartesian motion, until one of the MP's
            thresholds is met -- contact found within the window -- and the next MP starts;
            without it the task fails).
        distance: lift of ``retreat_up``, or depth of ``probe`` (m).
        speed: progress speed of ``retreat_path`` (1/s, positive).
        duration_s: duration of the ``retreat_up``, ``probe`` and ``spiral`` motions (s).
        timeout_s: a reaction motion that has not finished after this long fails the task.
        max_retries: how often the reactions that retry (``retreat_path``, ``restart_mp``,
            ``restart_skill``, ``spiral``) may fire for this MP before the task fails.
        spiral_radius: final radius of the spiral (m).
        spiral_pitch: radial growth per turn (m).
        spiral_force: pressing force of the spiral (N, world -z).
        spiral_depth: drop of the TCP that ends the search successfully (m).
        spiral_press_s: the spiral first presses at its centre for this long (s; part of
            ``duration_s``), and measures its drop from where the tool has settled then (a
            tool that a previous MP left lifted off the surface is not "dropped" when it lands).
        spiral_found_dwell_s: the drop must last this long (s) to count as found.
        spiral_force_ramp_s: the spiral's force rises linearly from the force measured when
            it starts (world -z, 0 if none) to ``spiral_force`` within this long (s; 0: at
            once). A press-through started from a plug that the latch had pushed back, with a
            few N left, hits the latch with the step to the full force; ramped, the latch gives
            at its own peak.
        spiral_lateral_weight: ``Q_p`` of the spiral's path in world x and y (the
            ``hybrid_force_motion`` preset's 1e5 by default); a search tracks it softer, so
            that a tool that dips into the feature is not dragged across its wall.
        spiral_speed_max: the spiral's TCP speed bound, kept by the 1 kHz speed guard (m/s;
            None: the MP's own ``guard_speed_max``; docs/architecture.md §4.3). A search that
            finds the hole drops into it: bounded, the drop is braked. It adds no rows to the
            MPC's QP (``Constraints.guard_speed_max``).
        spiral_lateral_force_max: the spiral's bound on the contact force in world x and y
            (N; None: the MP's own ``F_max``). The 1 kHz speed guard's force part takes back
            the lateral push beyond 0.8 times it (docs/architecture.md §4.3), so that a tool
            that dips into the feature's rim is not dragged over it; the MP's own bound is
            still the one the run is judged on and the force errors read.
        relocate: ``spiral`` only: once found, the MPs from the one that goes on move in world
            x and y so that its reference, where it goes on, lies at the TCP (the feature is
            where it was found, not where it was demonstrated; docs/architecture.md §4.2).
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
    spiral_press_s: float = 0.0
    spiral_found_dwell_s: float = 0.0
    spiral_force_ramp_s: float = 0.0
    spiral_lateral_weight: float = 1e5
    spiral_speed_max: float | None = None
    spiral_lateral_force_max: float | None = None
    relocate: bool = False


@dataclass
class ErrorCondition:
    """An error condition of an MP and its reaction.

    Attributes:
        kind: ``force_exceeded`` (``|value of axis| > limit``), ``stuck`` (progress advanced by
            less than ``min_progress`` during the last ``limit`` seconds), ``timeout`` (more than
            ``limit`` seconds in the MP), ``missed`` (the span ended and none of the MP's
            thresholds was met, e.g. no contact where contact was expected) or ``no_contact``
            (contact expected, none found: ``|axis| < contact_force`` while the TCP is more
            than ``limit`` beyond the MP's reference along ``axis``, the direction the tool
            presses in; or the MP's span ended without ``|axis| >= contact_force`` once). In
            an MP with a ``no_contact`` condition a threshold counts only once it has read
            contact (a peg drops into a hole from a surface, not through free air).
        limit: N or Nm for ``force_exceeded``, seconds for ``stuck`` and ``timeout``, m for
            ``no_contact``; unused for ``missed``.
        axis: ``force_exceeded``: ``force`` (norm of f), ``torque`` (norm of m) or one of
            ``fx fy fz mx my mz`` in ``frame``; ``no_contact``: one of ``fx fy fz`` in
            ``frame``, the direction of the contact (e.g. ``fz`` in ``tool``, into the
            workpiece).
        contact_force: ``no_contact`` only: ``|axis|`` at least this counts as contact (N).
        frame: ``world`` or ``tool``.
        min_progress: ``stuck`` only: the advance of ``s`` that counts as progress.
        reaction: the reaction.
        dwell_s: ``force_exceeded`` only: it fires once the limit has been exceeded (or the
            wrench estimate non-finite) without a break for this long (s), so that one bad
            sample does not end a task; 0.02 s is three 10 ms samples, a reaction within 20 ms.
        when: a :class:`Threshold` that must also hold (at once; its ``dwell_s`` unused) for
            the condition to fire, None: always. Two conditions of one kind can so react by
            where the tool is, e.g. a plug stuck on the board's face beside its socket,
            ``{signal: position, axis: z, frame: goal, greater: 0.013}``, searches for the
            socket, and one stuck in the socket before its latch presses through.
    """

    kind: str = "timeout"
    limit: float = 0.0
    axis: str = "force"
    frame: str = "world"
    min_progress: float = 1e-3
    reaction: Reaction = field(default_factory=Reaction)
    dwell_s: float = 0.02
    contact_force: float = 1.0
    when: Threshold | None = None


@dataclass
class Conditions:
    """The transition and error conditions C of an MP.

    The MP ends when ``s`` reaches the end of its span (always), earlier when any threshold is
    met or after ``duration_s`` in the MP (an *early transition*, see sequencer).

    Attributes:
        thresholds: any one met ends the MP early.
        duration_s: the MP ends after this time in it, if given.
        errors: error conditions with their reactions, checked in order.
        relocate: world axes (``x y z``): when a threshold ends the MP, the MPs after it move
            along these axes so that the next MP's reference starts at the TCP (a located
            feature, e.g. the peg dropped into the hole, is where it was found;
            docs/architecture.md §4.2).
        relocate_max: the largest relocation (m) this MP's threshold or its search reaction
            may make; a larger offset is not the feature: the task fails, holding.
    """

    thresholds: list[Threshold] = field(default_factory=list)
    duration_s: float | None = None
    errors: list[ErrorCondition] = field(default_factory=list)
    relocate: list[str] = field(default_factory=list)
    relocate_max: float = 0.01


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

    The task's numbers for the MPC: :func:`mpic_drake.task.to_spec.to_mp_specs`; its checks and
    files: :func:`mpic_drake.task.load.validate_task`, ``load_task``, ``save_task``.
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
        """The number of MPs of the task (all skills)."""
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
