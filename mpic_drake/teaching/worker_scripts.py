"""What the virtual worker does in each showcase (paper §III, docs/architecture.md §5, §6).

A :class:`TeachingPlan` turns the board feature's entrance frame ``E`` and the robot's initial TCP
pose into the worker's :class:`~mpic_drake.teaching.hand_path.HandSegment` s. Every segment names
the demonstration segment it belongs to: the pieces the task's MPs train on (the paper's manual
segmentation, which the simulated worker knows exactly).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydrake.math import RigidTransform, RotationMatrix

from mpic_drake.station.board import FEATURES
from mpic_drake.station.snap_fit import SnapFitProfile
from mpic_drake.teaching.hand_path import Guard, HandSegment, Tremor
from mpic_drake.teaching.teacher import HandImpedance


@dataclass(frozen=True)
class TeachingPlan:
    """A showcase's teaching parameters.

    Attributes:
        name: CLI name (``peg-in-hole``, ``snap-ethernet``, ``snap-audio``).
        tool: the station's tool (``peg``, ``rj45``, ``audio``).
        feature: the board feature (``hole``, ``rj45``, ``audio``).
        demo_segments: names of the demonstration segments (the MPs' pieces), in order.
        impedance: the worker's hand impedance.
        tremor: the worker's tremor.
        press_force: the pressing force (N) while sliding / seating.
        push_force: the largest push (N) against a snap-fit latch (0 for a plain hole).
        depth: insertion depth (m) of the TCP below the entrance that the worker aims at.
        latch_depth: depth (m) past which the plug has passed the latch (None: no latch).
        description: one line for the CLI.
        seat_force: the push (N) with which the worker holds a snapped plug at its stop before
            letting go; None: ``press_force`` (a light push).
    """

    name: str
    tool: str
    feature: str
    demo_segments: tuple[str, ...]
    impedance: HandImpedance
    tremor: Tremor
    press_force: float
    push_force: float
    depth: float
    latch_depth: float | None
    description: str
    seat_force: float | None = None

    def segments(self, X_WT0: RigidTransform, X_WE: RigidTransform) -> list[HandSegment]:
        """The worker's moves from the start pose ``X_WT0`` for the feature at ``X_WE``.

        ``E`` is the centre of the opening on the board's top surface, z out of the socket
        (``Station.feature_pose``); every segment's ``demo_segment`` indexes
        :attr:`demo_segments`.
        """
        if self.feature == "hole":
            return _peg_in_hole(self, X_WT0, X_WE)
        return _snap(self, X_WT0, X_WE)


def insertion_rotation(X_WE: RigidTransform) -> RotationMatrix:
    """TCP orientation for inserting into the feature at ``X_WE``: ``R_WT = R_WE RotX(π)``, the
    tool's z axis into the socket (``-z_E``), its x axis along the opening's x."""
    return X_WE.rotation() @ RotationMatrix.MakeXRotation(np.pi)


def _at(X_WE: RigidTransform, R_WT: RotationMatrix, p_E) -> RigidTransform:
    return RigidTransform(R_WT, X_WE @ np.asarray(p_E, dtype=float))


def _down_guard(X_WE: RigidTransform, depth: float, timeout: float,
                retry_from: str | None = None) -> Guard:
    """Fires when the TCP is ``depth`` below the entrance (E's z is world z on a flat board).
    With ``retry_from``, a timeout sends the worker back to that move (twice at most): a plug
    stuck on the socket's rim is lifted, realigned and pushed again."""
    return Guard(axis=2, below=float(X_WE.translation()[2]) - depth, timeout=timeout,
                 retry_from=retry_from, max_retries=0 if retry_from is None else 2,
                 retry_time=1.0)


def _peg_in_hole(plan: TeachingPlan, X_WT0: RigidTransform, X_WE: RigidTransform):
    """Move above the board beside the hole, touch the board, slide towards the hole pressing
    down until the peg drops in (a guard: the worker feels it), insert to the bottom, let go.
    The paper's MPs use the demonstration from "approach and contact" on (§III-B)."""
    R = insertion_rotation(X_WE)
    side = -0.03  # touch down 30 mm beside the hole (along -x_E), slide along +x_E
    f = plan.press_force
    return [
        HandSegment("approach", _at(X_WE, R, [side, 0.0, 0.04]), duration=2.0, hold=0.2,
                    demo_segment=0),
        HandSegment("descend", _at(X_WE, R, [side, 0.0, 0.006]), duration=1.2, demo_segment=0),
        # Touch down gently, then press (a worker presses only once the peg sits on the board).
        HandSegment("touch", _at(X_WE, R, [side, 0.0, -0.001]), duration=1.2, hold=0.2,
                    contact=True, demo_segment=0),
        HandSegment("press", _at(X_WE, R, [side, 0.0, -0.002]), duration=0.6, press_force=f,
                    hold=0.2, contact=True, demo_segment=0),
        # Slide past the centre by the friction lag: the hand leads, the peg follows and drops
        # in when it is over the hole; the worker feels that and stops sliding (the guard).
        HandSegment("slide", _at(X_WE, R, [0.006, 0.0, -0.002]), duration=3.0, press_force=f,
                    hold=0.5, contact=True, guard=_down_guard(X_WE, 0.003, 1.5),
                    demo_segment=1),
        HandSegment("insert", _at(X_WE, R, [0.0, 0.0, -plan.depth]), duration=1.6,
                    press_force=0.5 * f, hold=0.3, contact=True, demo_segment=2),
        HandSegment("release", _at(X_WE, R, [0.0, 0.0, -plan.depth]), duration=0.5,
                    press_force=0.0, contact=True, demo_segment=2),
    ]


def _snap(plan: TeachingPlan, X_WT0: RigidTransform, X_WE: RigidTransform):
    """Approach above the socket, align the plug with it, push with a rising force until the
    latch gives way (a guard: the plug passes the latch), seat it at the stop, let go
    (§III-A). A plug that lands on the socket's rim does not get past the latch in time: the
    worker lifts it back to the aligned pose and enters again (up to twice; the metadata's
    ``retried`` lists it)."""
    R = insertion_rotation(X_WE)
    seat = plan.press_force if plan.seat_force is None else plan.seat_force
    return [
        HandSegment("approach", _at(X_WE, R, [0.0, 0.0, 0.05]), duration=2.0, hold=0.2,
                    demo_segment=0),
        # Line the plug up just above the opening and let the arm settle there.
        HandSegment("align", _at(X_WE, R, [0.0, 0.0, 0.001]), duration=1.8, hold=0.5,
                    steadiness=0.15, demo_segment=0),
        # Enter the socket (its walls guide the plug), then push with a rising force until the
        # latch gives way (the plug passes it: the guard) and ease off at once, seating the plug
        # at its stop with a light push.
        HandSegment("enter", _at(X_WE, R, [0.0, 0.0, -0.003]), duration=1.2, contact=True,
                    press_force=plan.press_force, steadiness=0.15, demo_segment=1),
        HandSegment("push", _at(X_WE, R, [0.0, 0.0, -plan.depth - 0.002]), duration=2.5,
                    press_force=plan.push_force, hold=0.5, contact=True, steadiness=0.5,
                    guard=_down_guard(X_WE, plan.latch_depth, 1.5, retry_from="enter"),
                    demo_segment=1),
        HandSegment("seat", _at(X_WE, R, [0.0, 0.0, -plan.depth]), duration=0.2,
                    press_force=seat, hold=0.6, contact=True, demo_segment=1),
        HandSegment("release", _at(X_WE, R, [0.0, 0.0, -plan.depth]), duration=0.5,
                    press_force=0.0, contact=True, demo_segment=1),
    ]


def _past_latch(profile: SnapFitProfile) -> float:
    """Depth 0.5 mm past the end of the drop that follows the profile's peak (the snap)."""
    k = int(np.argmax(profile.force))
    return float(profile.depth[min(k + 1, len(profile.depth) - 1)]) + 0.0005


# A worker's hand on a handle: stiff enough to guide, lightly damped sideways (more damping
# makes the explicit damper chatter against stiff contacts), braced along the push when pushing
# a connector (it brakes the plug when the latch gives way). Tremor of a steady hand.
_HAND_SLIDE = HandImpedance(K_t=1000.0, D_t=60.0, K_r=30.0, D_r=1.0)
_HAND_PUSH = HandImpedance(K_t=1000.0, D_t=(60.0, 60.0, 300.0), K_r=30.0, D_r=1.0)
_TREMOR = Tremor(rms_position=2e-4, rms_wobble=3e-4, rms_rotation=5e-4)
# Aim 0.5 mm above the floor of the hole; a plug at its full depth (the hard stop).
_HOLE_DEPTH = FEATURES["hole"].depth - 0.0005
_AUDIO = FEATURES["audio"].profile


def _snap_plan(name: str, tool: str, press_force: float, description: str,
               seat_force: float | None = None) -> TeachingPlan:
    """A snap-fit plan: the worker pushes up to 10 % over the latch's peak force, aims at the
    connector's stop and feels the snap 0.5 mm past the drop after the peak (the feature is
    the tool's socket)."""
    profile = FEATURES[tool].profile
    return TeachingPlan(
        name=name, tool=tool, feature=tool, demo_segments=("approach", "insert"),
        impedance=_HAND_PUSH, tremor=_TREMOR, press_force=press_force,
        push_force=1.1 * profile.peak_force, depth=profile.d_full,
        latch_depth=_past_latch(profile), description=description, seat_force=seat_force)


#: The teaching plans of the showcases, by the showcase's CLI name.
PLANS: dict[str, TeachingPlan] = {
    "peg-in-hole": TeachingPlan(
        name="peg-in-hole", tool="peg", feature="hole",
        demo_segments=("approach_contact", "slide", "insert"), impedance=_HAND_SLIDE,
        tremor=_TREMOR,
        press_force=8.0, push_force=0.0, depth=_HOLE_DEPTH, latch_depth=None,
        description="touch beside the hole, slide to it pressing down, drop in, insert"),
    "snap-ethernet": _snap_plan(
        "snap-ethernet", "rj45", press_force=5.0,
        description="approach, align, push the RJ45 plug through its latch to the stop"),
    "snap-audio": _snap_plan(
        "snap-audio", "audio", press_force=4.0,
        description="approach, align, push the 3.5 mm plug through its detent to the stop",
        # Pressed home and held with the push that went through the detent. The F/T sensor
        # sees the detent's resistance while pushing (its peak, smoothed lower by the DMP, is
        # no force that gets a plug through), then this push at the stop: the demonstrated
        # force after the snap stays above the detent's peak, so the robot tracking it pushes
        # through as the worker did. With a light seat (4 N) the force reference drops below
        # the resistance right after the smoothed peak and the robot's plug stays in front
        # of the detent.
        seat_force=1.1 * _AUDIO.peak_force),
}


def get_plan(name: str) -> TeachingPlan:
    """The :class:`TeachingPlan` of a showcase; ValueError naming the known ones otherwise."""
    try:
        return PLANS[name]
    except KeyError:
        raise ValueError(f"no teaching plan for {name!r}; known: "
                         f"{', '.join(PLANS)}") from None
