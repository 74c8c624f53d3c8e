"""A library of reusable skills (paper §II-B) and the paper's tasks built from them (§III).

Each function returns a :class:`~mpic_drake.task.schema.Skill` for a given span of the global
progress; compose them into a :class:`~mpic_drake.task.schema.Task` whose spans tile [0, 1]::

    task = validate_task(Task(name="my_task", skills=[
        move_to((0.0, 0.2)),
        approach_until_contact((0.2, 0.5), segment=0),
        insert((0.5, 1.0), segment=1),
    ]))
    save_task(task, "my_task.yaml")

The shipped task files (``mpic_drake/task/tasks/*.yaml``) are :func:`snap_assembly_task` and
:func:`peg_in_hole_task` written out; :func:`task_path` finds them.

Signs and frames: contact and force limits are stated along the tool's z axis (``frame: tool``),
which points into the workpiece; the robot pushing the tool onto the board reads a positive
tool-frame ``f_z`` (world ``f_z < 0``, docs/architecture.md §3).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mpic_drake.messages import INF
from mpic_drake.task.schema import (
    MP,
    CartesianBox,
    Conditions,
    Constraints,
    ControlStrategy,
    ErrorCondition,
    Objective,
    Reaction,
    Skill,
    Task,
    Threshold,
)
from mpic_drake.task.validation import validate_task

TASK_DIR = Path(__file__).resolve().parent / "tasks"

# Peak axial insertion forces of the connectors (vendor figures citing IEC 60512-13-1; the
# snap-fit socket model, mpic_drake/station/snap_fit.py, uses the same bounds): RJ45 <= 30 N,
# 3.5 mm audio <= 20 N. Snap MPs bound the force above the peak so the latch can be pushed
# through.
CONNECTOR_PEAK_FORCE_N = {"ethernet": 30.0, "audio": 20.0}


def _span(span) -> list[float]:
    a, b = (float(x) for x in span)
    return [a, b]


def _tool_force_bound(limit: float) -> Constraints:
    """|F| bounded by ``limit`` on all forces (tool frame; isotropic, so any frame)."""
    return Constraints(F_max=[limit, limit, limit, 5.0, 5.0, 5.0], force_frame="tool")


def _retreat_up_above(limit: float) -> ErrorCondition:
    """|f| (norm of the force) above ``limit``: lift 3 cm straight up, then hold (task fails)."""
    return ErrorCondition(kind="force_exceeded", limit=limit, axis="force",
                          reaction=Reaction(kind="retreat_up", distance=0.03))


def _no_contact(window: float, contact_force: float = 1.0) -> ErrorCondition:
    """Contact expected (docs/architecture.md §4.2): the tool more than ``window`` (m) past the
    reference along tool z (into the workpiece) without ``contact_force`` (N) along it, or the
    span over without contact: lift 3 cm, then hold (task fails). A force-controlled MP
    otherwise drives the tool on through free air looking for its force."""
    return ErrorCondition(kind="no_contact", limit=window, axis="fz", frame="tool",
                          contact_force=contact_force,
                          reaction=Reaction(kind="retreat_up", distance=0.03))


def move_to(span, *, name: str = "move_to_start", segment: int | None = None,
            sdot_ref: float = 0.1, timeout_s: float | None = 15.0) -> Skill:
    """Free motion: to the start of the demonstration (generated) or along a segment.

    With ``segment=None`` the MP follows a generated joint-space path from the robot's
    configuration to the start of the next MP's reference (the paper's first MP, §III-A), in
    joint motion control; with a segment it tracks the demonstrated TCP pose in Cartesian motion
    control (the paper's second MP of the snap assembly).

    Args:
        span: (start, end) of the global progress.
        name: the MP's name.
        segment: demonstration segment, or None for the generated path.
        sdot_ref: nominal path speed (1/s).
        timeout_s: the task fails (hold) after this long in the MP; None for no timeout.

    Returns:
        A one-MP skill.
    """
    if segment is None:
        objective = Objective(segment=None, generated="to_next_start", joint=True, pose=False)
        strategy = ControlStrategy(preset="joint_motion", sdot_ref=sdot_ref)
    else:
        objective = Objective(segment=segment, pose=True)
        strategy = ControlStrategy(preset="cartesian_motion", sdot_ref=sdot_ref)
    errors = ([] if timeout_s is None else
              [ErrorCondition(kind="timeout", limit=timeout_s, reaction=Reaction(kind="hold"))])
    mp = MP(name=name, span=_span(span), objective=objective, strategy=strategy,
            constraints=Constraints(), conditions=Conditions(errors=errors))
    return Skill(name=name, mps=[mp])


def approach_until_contact(span, *, segment: int, name: str = "approach",
                           contact_force: float = 3.0, force_limit: float = 20.0,
                           require_contact: bool = False, sdot_ref: float = 0.1) -> Skill:
    """Cartesian approach along a segment that ends early when contact is felt.

    Contact: tool-frame ``f_z > contact_force`` (the tool pushes into the workpiece). The MP
    then ends at once (early transition). Too much force: retreat up. With
    ``require_contact``, reaching the end of the span without contact is an error: a probe on
    down by 5 mm at 2 mm/s finds the contact (and the next MP starts) or fails the task; the
    MPC does not preview the next MP meanwhile (the gate of a ``missed`` condition).

    Args:
        span: (start, end) of the global progress.
        segment: demonstration segment.
        name: the MP's name.
        contact_force: contact threshold (N).
        force_limit: force bound of the MP and the error threshold (N).
        require_contact: whether a missed contact is probed for (else the next MP starts).
        sdot_ref: nominal path speed (1/s).

    Returns:
        A one-MP skill.
    """
    errors = [_retreat_up_above(force_limit)]
    if require_contact:
        errors.append(ErrorCondition(kind="missed", reaction=Reaction(
            kind="probe", distance=0.005, duration_s=2.5, timeout_s=4.0)))
    mp = MP(name=name, span=_span(span),
            objective=Objective(segment=segment, pose=True),
            strategy=ControlStrategy(preset="cartesian_motion", sdot_ref=sdot_ref),
            constraints=_tool_force_bound(force_limit),
            conditions=Conditions(
                thresholds=[Threshold(signal="wrench", axis="fz", frame="tool",
                                      greater=contact_force)],
                errors=errors))
    return Skill(name=name, mps=[mp])


def hybrid_slide(span, *, segment: int, name: str = "slide", force_limit: float = 25.0,
                 stuck_s: float = 3.0, sdot_ref: float = 0.05,
                 contact_window: float = 0.005) -> Skill:
    """Hybrid force/motion: slide along a surface, pressing along the tool's z (§III-B).

    The demonstrated force is tracked along tool z; the motion in the other directions.
    Too much force: retreat up; no progress for ``stuck_s``: hold; no surface where the
    demonstration had one (the tool ``contact_window`` past the reference without contact):
    retreat up.

    Args:
        span: (start, end) of the global progress.
        segment: demonstration segment.
        name: the MP's name.
        force_limit: force bound (N); the error fires at 1.25 times it.
        stuck_s: stuck time (s).
        sdot_ref: nominal path speed (1/s).
        contact_window: how far past the reference the tool may go without contact (m).

    Returns:
        A one-MP skill.
    """
    mp = MP(name=name, span=_span(span),
            objective=Objective(segment=segment, pose=True, wrench=True),
            strategy=ControlStrategy(preset="hybrid_force_motion", sdot_ref=sdot_ref),
            constraints=_tool_force_bound(force_limit),
            conditions=Conditions(errors=[
                _retreat_up_above(1.25 * force_limit),
                ErrorCondition(kind="stuck", limit=stuck_s, reaction=Reaction(kind="hold")),
                _no_contact(contact_window),
            ]))
    return Skill(name=name, mps=[mp])


def hole_search(radius: float = 0.0045, pitch: float = 0.0005, speed: float = 0.006,
                force: float = 5.0, depth: float = 0.001, lateral_weight: float = 1e4,
                speed_max: float = 0.01, lateral_force_max: float = 10.0) -> Reaction:
    """A search for a hole that is not where it was demonstrated (docs/architecture.md §4.2).

    First 1 s of pressing at the centre (the slide that missed may have left the tool lifted:
    its demonstrated force falls to 0 where the demonstrator's peg dropped), then an
    Archimedean spiral at ``speed`` (m/s) out to ``radius``, ``pitch`` apart (less than
    twice the clearance of the fit, so that some pass lies within it), pressing with ``force``
    (N); found when the TCP drops by ``depth`` (m). The path is tracked with the soft
    ``lateral_weight`` (``Q_p`` x, y; the hybrid preset's is 1e5): a tool that dips into the
    hole is not dragged across its wall (measured: docs/architecture.md §8.4). The speed guard
    bounds the TCP speed at ``speed_max`` (m/s), so that a peg that finds the hole drops into
    it braked (§8.5), and its force part the lateral push over 0.8 x ``lateral_force_max``
    (N): a peg whose tip dips into the hole's rim is not dragged over it (§8.5). The MPs that
    follow move to where it was found (``relocate``). Once.
    """
    length = np.pi * radius**2 / pitch  # the spiral's length, nearly (m)
    duration = round(float(length / speed) + 1.0, 1)
    return Reaction(kind="spiral", spiral_radius=radius, spiral_pitch=pitch, spiral_force=force,
                    spiral_depth=depth, duration_s=duration, timeout_s=duration + 5.0,
                    max_retries=1, spiral_press_s=1.0, spiral_found_dwell_s=0.03,
                    spiral_lateral_weight=lateral_weight, spiral_speed_max=speed_max,
                    spiral_lateral_force_max=lateral_force_max, relocate=True)


def insert(span, *, segment: int, name: str = "insert", force_limit: float = 30.0,
           stuck_s: float = 2.0, spiral_search: bool = True, sdot_ref: float = 0.05) -> Skill:
    """Peg insertion in Cartesian motion control (the paper's last peg-in-hole MP, §III-B).

    Stuck (the peg jams on the rim): a spiral search around the current position, pressing
    down, its lateral push taken back over 8 N (``spiral_lateral_force_max`` 10 N: a peg
    jammed in the hole is not dragged across its wall), once; then hold. Too much force:
    retreat up.

    Args:
        span: (start, end) of the global progress.
        segment: demonstration segment.
        name: the MP's name.
        force_limit: force bound (N); the error fires at 1.25 times it.
        stuck_s: stuck time (s).
        spiral_search: react to stuck with a spiral search (else hold).
        sdot_ref: nominal path speed (1/s).

    Returns:
        A one-MP skill.
    """
    stuck = (Reaction(kind="spiral", max_retries=1, duration_s=8.0, timeout_s=12.0,
                      spiral_lateral_force_max=10.0)
             if spiral_search else Reaction(kind="hold"))
    mp = MP(name=name, span=_span(span),
            objective=Objective(segment=segment, pose=True),
            strategy=ControlStrategy(preset="cartesian_motion", sdot_ref=sdot_ref),
            constraints=_tool_force_bound(force_limit),
            conditions=Conditions(errors=[
                _retreat_up_above(1.25 * force_limit),
                ErrorCondition(kind="stuck", limit=stuck_s, reaction=stuck),
            ]))
    return Skill(name=name, mps=[mp])


# A plug counts as seated within 0.5 mm of the demonstrated seated height (snap_insert).
SNAP_SEATED_TOLERANCE = 5e-4
# A plug stuck more than this above its seated height has not entered its socket (snap_insert's
# socket search): the 3.5 mm socket is 14 mm deep, so a plug on the board's face stands 14 mm
# above the seat; one that has entered by 1 mm or more is pressed through instead (measured:
# a plug that the search dropped 2 mm into a moved socket stuck there, and the press-through
# pushed it home; docs/architecture.md §8.4).
SOCKET_SEARCH_ABOVE_GOAL = 0.013


def snap_insert(span, *, segment: int, connector: str = "ethernet", name: str = "snap_insert",
                stuck_s: float = 2.5, sdot_ref: float = 0.05, tcp_speed_max: float = 0.03,
                seated_tolerance: float | None = None,
                socket_search: Reaction | None = None, model_wrench: str = "all") -> Skill:
    """Snap-fit insertion in hybrid force/motion control, force along tool z (§III-A).

    The MP keeps the paper's strategy (``snap_insert`` preset: the hybrid weights, ``K_e``
    along z stated for the socket's hard stop) and adds what a worker does when a connector
    does not give. Tracking the demonstrated force alone stalls the plug just before the latch:
    while the worker pushes quasi-statically the F/T sensor measures the latch's resistance, so
    the demonstrated force peak equals the latch's peak, and the DMP smooths that peak lower.
    Hence:

    * an error condition *stuck before the latch* (``s`` advanced by less than 0.006 in
      ``stuck_s``; nominal progress along the latch's ramp is >= 0.007/s; or ``s`` more than
      ``stuck_s`` of nominal progress ahead of the plug's own progress along its path, as an
      exact plan runs) whose reaction presses through (:func:`_press_through`), bounded by
      the MP's ``F_max``;
    * a TCP speed bound (on the speed the MPC's model predicts, stored PD deflection included,
      :mod:`mpic_drake.mpc.sqp`) that brakes the plug's run to the stop once the latch gives;
      the impact may still exceed ``F_max`` for a few ms (the PD's stored deflection drives the
      plug over the free travel behind the latch faster than the 10 ms MPC can brake);
    * a seated threshold (:func:`_seated`) that ends the MP once the plug sits at its stop,
      and the span's end without it an error (:func:`_unseated`: the task fails, holding);
    * with ``socket_search``: the plug stuck while still more than
      :data:`SOCKET_SEARCH_ABOVE_GOAL` above the seated height, that is on the board's face
      beside a socket that is not where it was demonstrated, searches for the socket with that
      reaction (a ``stuck`` condition with a ``when``, before the press-through's).

    The force bound sits 10 N above the connector's rated peak (:data:`CONNECTOR_PEAK_FORCE_N`);
    the error fires at 1.25 times it (retreat up). Measured reasons: docs/architecture.md §8.4.

    Args:
        span: (start, end) of the global progress.
        segment: demonstration segment.
        connector: ``ethernet`` (RJ45) or ``audio`` (3.5 mm).
        name: the MP's name.
        stuck_s: stuck time (s).
        sdot_ref: nominal path speed (1/s).
        tcp_speed_max: TCP speed bound (m/s).
        seated_tolerance: the plug counts as seated with the TCP less than this above the
            MP's goal (the demonstrated seated height) (m); default
            :data:`SNAP_SEATED_TOLERANCE`; 0 for no seated threshold.
        socket_search: the reaction to a plug stuck on the board's face (None: none).
        model_wrench: the strategy's ``model_wrench`` (``force_axes``: the MPC does not push
            against a contact force on the lateral axes, the socket's walls).

    Returns:
        A one-MP skill.
    """
    if connector not in CONNECTOR_PEAK_FORCE_N:
        raise ValueError(f"connector must be one of {sorted(CONNECTOR_PEAK_FORCE_N)}, "
                         f"got {connector!r}")
    from mpic_drake.station.board import AUDIO_PROFILE, RJ45_PROFILE

    latch_peak = {"ethernet": RJ45_PROFILE, "audio": AUDIO_PROFILE}[connector].peak_force

    def stuck(reaction: Reaction, when: Threshold | None = None) -> ErrorCondition:
        return ErrorCondition(kind="stuck", limit=stuck_s, min_progress=0.006,
                              reaction=reaction, when=when)

    bound = CONNECTOR_PEAK_FORCE_N[connector] + 10.0
    constraints = _tool_force_bound(bound)
    constraints.tcp_speed_max = tcp_speed_max
    if seated_tolerance is None:
        seated_tolerance = SNAP_SEATED_TOLERANCE
    mp = MP(name=name, span=_span(span),
            objective=Objective(segment=segment, pose=True, wrench=True),
            strategy=ControlStrategy(preset="snap_insert", sdot_ref=sdot_ref,
                                     model_wrench=model_wrench),
            constraints=constraints,
            conditions=Conditions(thresholds=_seated(seated_tolerance), errors=[
                _retreat_up_above(1.25 * bound)] + ([] if socket_search is None else [
                stuck(socket_search, when=Threshold(signal="position", axis="z", frame="goal",
                                                    greater=SOCKET_SEARCH_ABOVE_GOAL))]) + [
                stuck(_press_through(latch_peak))] + _unseated(seated_tolerance)))
    return Skill(name=name, mps=[mp])


def _unseated(tolerance: float) -> list[ErrorCondition]:
    """The span over and the plug not seated: hold, the task fails (the seated threshold is
    the task's own test of its outcome, the one a real robot has; without it a plug left on
    the board's face beside a moved socket ended "succeeded" on progress). None without a
    seated threshold."""
    if tolerance == 0:
        return []
    return [ErrorCondition(kind="missed", reaction=Reaction(kind="hold"))]


# The press-through's force rises to its full value within this long (s), from the force
# measured when it starts: the latch then gives at its own peak (RJ45, seed 0: seat impact
# 35.2 N with the step to the full force, 25.6 N ramped; docs/architecture.md §8.4).
PRESS_THROUGH_RAMP_S = 1.0


def _press_through(latch_peak: float) -> Reaction:
    """A plug stuck before the latch: press through, as a worker does.

    The sequencer's ``spiral`` reaction with a 0.5 mm wiggle, pressing with 1.1 times the
    latch's peak (the worker's own push, mpic_drake/teaching/worker_scripts.py), reached
    within :data:`PRESS_THROUGH_RAMP_S` from the force measured when it starts. It ends when
    the plug drops 1.5 mm (the latch gave; after a plan that had run ahead of the plug: when
    the plug has advanced 1.5 mm along its path) and the MP resumes where it stopped; the same
    press-and-wiggle frees a plug sitting on the socket's rim. Its progress speed (1 / 20 s =
    0.05, as the MP's) is what the resumed MP starts with. Twice at most.
    """
    return Reaction(kind="spiral", spiral_force=round(1.1 * latch_peak, 2),
                    spiral_radius=5e-4, spiral_pitch=2.5e-4, spiral_depth=1.5e-3,
                    spiral_force_ramp_s=PRESS_THROUGH_RAMP_S,
                    duration_s=20.0, timeout_s=25.0, max_retries=2)


def _seated(tolerance: float) -> list[Threshold]:
    """The plug at its stop: the TCP within ``tolerance`` above the MP's goal height for 50 ms.

    A ``goal``-frame threshold: the MP's goal is the end of the demonstrated insertion, the plug
    seated at the stop, so the threshold moves with the workpiece. Without it the rest of the
    demonstrated reference, recorded while the worker eased off at the stop, would hold the
    progress back and fire the press-through against the stop. No threshold for ``tolerance`` 0.
    """
    if tolerance == 0:
        return []
    return [Threshold(signal="position", axis="z", frame="goal", smaller=tolerance,
                      dwell_s=0.05)]


def retreat(span, *, name: str = "retreat", distance: float = 0.05,
            sdot_ref: float = 0.1) -> Skill:
    """Lift the tool straight up by ``distance`` (a generated path, Cartesian motion).

    Args:
        span: (start, end) of the global progress.
        name: the MP's name.
        distance: lift (m).
        sdot_ref: nominal path speed (1/s).

    Returns:
        A one-MP skill.
    """
    mp = MP(name=name, span=_span(span),
            objective=Objective(segment=None, generated="lift", lift_m=distance, pose=True),
            strategy=ControlStrategy(preset="cartesian_motion", sdot_ref=sdot_ref),
            conditions=Conditions(errors=[
                ErrorCondition(kind="timeout", limit=10.0, reaction=Reaction(kind="hold"))]))
    return Skill(name=name, mps=[mp])


# --------------------------------------------------------------------------------------------
# The paper's tasks (§III, docs/architecture.md §6)
# --------------------------------------------------------------------------------------------


# Per connector (see snap_insert): the 3.5 mm detent gives way at a lower force into a short
def socket_search() -> Reaction:
    """The search for a 3.5 mm socket the board moved: a spiral of :func:`hole_search` out to
    7 mm (the board's +-3 mm and +-2 deg at the socket's 90 mm from the board's centre),
    2 mm apart, at 4 mm/s, pressing with 8 N: the pin's edge catches the 3.7 mm opening when
    it passes over it slowly enough (at 8 mm/s and 5 N the spiral passed 1.2 mm from the
    socket and the pin dipped 0.4 mm without dropping in). Found on a 2 mm drop; the insertion
    then goes on where the socket was found, from where the plug stood on its path
    (docs/architecture.md §8.4)."""
    return hole_search(radius=0.007, pitch=0.002, speed=0.004, force=8.0, depth=0.002)


# Per connector (see snap_insert): the 3.5 mm detent gives way at a lower force into a short
# free travel, so its plug is braked at 10 mm/s (the RJ45's at snap_insert's 30 mm/s); its
# socket, with 0.1 mm of clearance around a round pin, is searched for when the board moved,
# and the MPC's model leaves the socket walls' lateral force to the PD (model_wrench).
# Both plugs count as seated within SNAP_SEATED_TOLERANCE of the demonstrated seated height,
# the insertion MP's goal. Measured reasons: docs/architecture.md §8.4.
_SNAP_SETTINGS = {"ethernet": {}, "audio": {"tcp_speed_max": 0.010,
                                            "socket_search": socket_search(),
                                            "model_wrench": "force_axes"}}


def snap_assembly_task(connector: str = "ethernet") -> Task:
    """The snap assembly of §III-A: MPs [0, 0.2] move to the demonstration's start (joint
    motion, generated path), [0.2, 0.5] Cartesian motion, [0.5, 1] hybrid force/motion
    insertion with the force along tool z.

    Args:
        connector: ``ethernet`` (RJ45) or ``audio`` (3.5 mm).

    Returns:
        The validated task.
    """
    plug = {"ethernet": "an RJ45 plug", "audio": "a 3.5 mm audio plug"}.get(connector)
    if plug is None:
        raise ValueError(f"connector must be ethernet or audio, got {connector!r}")
    task = Task(
        name=f"snap_{connector}",
        description=f"Snap assembly of {plug} into its socket on the task board (paper §III-A).",
        skills=[
            move_to((0.0, 0.2), name="move_to_start"),
            move_to((0.2, 0.5), name="approach", segment=0),
            snap_insert((0.5, 1.0), segment=1, connector=connector, name="insert",
                        **_SNAP_SETTINGS[connector]),
        ])
    return validate_task(task)


# Peg-in-hole tuning (paper §III-B on the station's board, docs/architecture.md §6), see
# peg_in_hole_task; the measured reasons: docs/architecture.md §8.4. The slide's goal (the end
# of its demonstrated reference) is the peg just dropped into the hole: the worker stops sliding
# once the peg has dropped 3 mm (the teacher's guard, mpic_drake/teaching/worker_scripts.py).
PEG_SLIDE_GOAL_DEPTH = 0.0034  # the slide's goal below the hole's entrance (m), demonstrated
# The TCP this far below the entrance: the peg has dropped in (m); from there the insertion
# takes over and the hole's walls guide the peg (soft lateral weights).
PEG_DROP_DEPTH = 0.001
PEG_BOARD_STIFFNESS = 5e4  # N/m, the board's point contact stiffness (models/sdf_writer.py)
PEG_PROGRESS_WEIGHT = 1e3  # Q_sdot of the approach and the slide
PEG_INSERT_LATERAL_WEIGHT = 1e3  # Q_p on x, y while the hole guides the peg
# The speed guard's bound (m/s) in the slide and the insertion (no rows in the MPC's QP).
PEG_GUARD_SPEED = 0.02


def peg_in_hole_task(elbow_z_max: float | None = None) -> Task:
    """The peg-in-hole of §III-B: MPs [0, 0.2] move to the demonstration's start, [0.2, 0.5]
    approach and contact (Cartesian motion), [0.5, 0.7] hybrid slide towards the hole with the
    force along tool z, [0.7, 1] insertion as Cartesian motion.

    Tuned against the closed loop on the station (measured reasons: docs/architecture.md §8.4):

    * approach and slide insist on progress (``Q_sdot`` = :data:`PEG_PROGRESS_WEIGHT` instead of
      the preset's 10): knots of the horizon that reach a force-controlled span see a force
      error that the prediction removes only later, and the demonstrated force falls to 0 over
      the last 1 % of the slide (the demonstrator's peg tipped in);
    * the slide's force model uses the board's stiffness (``K_e`` z =
      :data:`PEG_BOARD_STIFFNESS`);
    * the slide ends early when the peg has dropped in (TCP :data:`PEG_DROP_DEPTH` below the
      entrance for 20 ms): the insertion's reference then starts over the hole, instead of the
      slide's reference pulling the peg back against the hole's wall. The threshold is stated
      relative to the slide's goal (``frame: goal``), the demonstrated peg dropped
      :data:`PEG_SLIDE_GOAL_DEPTH` into the hole: TCP less than ``PEG_SLIDE_GOAL_DEPTH -
      PEG_DROP_DEPTH`` above it, so it moves with the workpiece;
    * the insertion tracks x, y softly (:data:`PEG_INSERT_LATERAL_WEIGHT`): the hole guides the
      peg, and stiff tracking of a demonstrated path beside the centre presses it into the wall;
    * the hole is where the peg dropped in, not where it was demonstrated: the slide's end on
      the drop moves the insertion's reference by the TCP's x, y offset from the slide's goal
      (``relocate``), and a slide that ends without the drop searches for the hole
      (:func:`hole_search`, then the same relocation) instead of starting the insertion;
    * the slide and the insertion bound the TCP speed at :data:`PEG_GUARD_SPEED` through the
      1 kHz speed guard alone (``guard_speed_max``): a peg that sticks on the board and slips,
      or drops into the hole, releases the PD's stored push as a lunge that the 10 ms MPC
      cannot catch, and rows on the predicted speed in the QP made OSQP stall where the peg
      touches the hole's rim (docs/architecture.md §8.5).

    Args:
        elbow_z_max: if given, the paper's elbow constraint ``z_elbow in [0.1, elbow_z_max]``
            on every MP after the first (0.55 m in the paper).

    Returns:
        The validated task.
    """
    approach = approach_until_contact((0.2, 0.5), segment=0, name="approach")
    approach.mps[0].strategy.Q_sdot = PEG_PROGRESS_WEIGHT
    slide = hybrid_slide((0.5, 0.7), segment=1, name="slide")
    slide.mps[0].strategy.Q_sdot = PEG_PROGRESS_WEIGHT
    slide.mps[0].strategy.K_e = [1e4, 1e4, PEG_BOARD_STIFFNESS, 1e2, 1e2, 1e2]
    slide.mps[0].strategy.force_entry = "blend"
    slide.mps[0].conditions.thresholds.append(Threshold(
        signal="position", axis="z", frame="goal",
        smaller=round(PEG_SLIDE_GOAL_DEPTH - PEG_DROP_DEPTH, 6)))
    slide.mps[0].conditions.relocate = ["x", "y"]
    slide.mps[0].conditions.errors.append(ErrorCondition(kind="missed", reaction=hole_search()))
    slide.mps[0].constraints.guard_speed_max = PEG_GUARD_SPEED
    peg_insert = insert((0.7, 1.0), segment=2, name="insert")
    lateral = PEG_INSERT_LATERAL_WEIGHT
    peg_insert.mps[0].strategy.Q_p = [lateral, lateral, 1e5, 1e4, 1e4, 1e4]
    peg_insert.mps[0].constraints.guard_speed_max = PEG_GUARD_SPEED
    task = Task(
        name="peg_in_hole",
        description="Square peg into a square hole after sliding on the board (paper §III-B).",
        skills=[move_to((0.0, 0.2), name="move_to_start"), approach, slide, peg_insert])
    if elbow_z_max is not None:
        for mp in task.mps()[1:]:
            mp.constraints.boxes.append(CartesianBox(frame="elbow", lower=[-INF, -INF, 0.1],
                                                     upper=[INF, INF, float(elbow_z_max)]))
    return validate_task(task)


def task_path(name: str) -> Path:
    """The shipped task file of a showcase (``snap_ethernet``, ``snap_audio``, ``peg_in_hole``;
    dashes are accepted for underscores).

    Raises:
        ValueError: unknown task (the message lists the shipped ones).
    """
    path = TASK_DIR / f"{name.replace('-', '_')}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in TASK_DIR.glob("*.yaml"))
        raise ValueError(f"unknown task {name!r}; shipped: {', '.join(known)}")
    return path
