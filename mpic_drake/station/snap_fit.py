"""The snap-fit model of the task board's connector sockets: force law, latch, socket system.

The board's features (:mod:`mpic_drake.station.board`) have real contact walls; what geometry
cannot give -- the latch of a connector -- is :class:`SnapFitSocket`: an axial force on the plug
from its insertion depth ``d``, its speed ``d_dot`` and the socket's latch state
(docs/architecture.md §6). ``F > 0`` pushes the plug out of the socket, ``F < 0`` pulls
it in.

The latch is a small state machine (:class:`LatchState`), held in the socket's discrete state
and updated at the plant's rate:

* ``FREE`` (before the snap): the insertion resistance

      F = max(f(d) + c_v d_dot, 0)

  with ``f`` piecewise linear through the profile's (depth, force) points: a small guidance
  force, a rise to the latch's peak, a drop when it snaps, then the hard stop of stiffness
  ``k_stop`` beyond full depth ``d_full``.
* ``FREE -> LATCHED`` when ``d`` reaches the latch point ``d_L`` (the end of the drop). Latched,

      F = F_fr + c_v d_dot + k_stop max(d - d_full, 0) - h(d_L - d)

  ``F_fr`` is the seating friction of the contact springs, an elasto-plastic slider
  (stiffness ``k_friction``, saturating at ``F_s``, the level after the drop): it resists motion
  both ways and is zero at rest, so a plug left alone stays where it was pushed (at the stop),
  and small disturbances (< ``F_s``) do not make it creep. ``h`` is the hook's retention: zero
  while ``d >= d_L``; on withdrawal a stiff spring ``k_retention (d_L - d)`` up to the retention
  limit ``F_R``, then falling linearly to zero over the ``slip`` travel (the hook or detent
  giving way). A static pull above ``F_R + F_s`` (:attr:`SnapFitProfile.pull_out_force`) pulls
  the plug out; one below is held at most ``F_R / k_retention`` behind the latch point.
* ``LATCHED -> RELEASED`` when the plug has gone past the slip travel (``h`` back to zero): the
  friction alone acts, so the force stays continuous through the pull-out. ``RELEASED -> FREE``
  (re-armed, the insertion curve acts again) once the plug is back at the start of the latch's
  ramp, ``RELEASED -> LATCHED`` if it is pushed past the latch point again; any state ``-> FREE``
  once the plug leaves the opening.

The force is continuous in ``d`` within each state, and the events are placed where the states
agree: latching while going in (the friction takes over saturated at the level after the drop),
unlatching once the retention is back at zero. The one step left is the re-arming of a
pulled-out plug on its way out (``F_s`` plus the speed term, which ``FREE`` clips at zero: a
few N at hand speeds). The speed term ``c_v d_dot`` damps every state. The state is reset by the
context's default (``FREE``), so runs from a new context are reproducible.

A station's world may have a tighter or looser latch than the board's nominal profile
(``WorldConfig.latch_peak_scale``): :meth:`SnapFitProfile.scaled` multiplies the insertion curve
``f`` and keeps the depths, the hard stop, the retention and the seating friction nominal.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.multibody.math import SpatialForce, SpatialVelocity
from pydrake.multibody.plant import ExternallyAppliedSpatialForce
from pydrake.systems.framework import BasicVector, LeafSystem, ValueProducer


class LatchState(enum.IntEnum):
    """State of a snap-fit socket's latch (the socket's discrete state ``[state, anchor]``)."""

    FREE = 0       #: not latched: the insertion curve f(d) acts
    LATCHED = 1    #: past the latch point: the plug is retained
    RELEASED = 2   #: pulled out over the retention limit: friction only until re-armed


@dataclass(frozen=True)
class SnapFitProfile:
    """Axial force law of a snap-fit socket: insertion curve, latch retention, seating friction.

    Attributes:
        depth: (n,) increasing insertion depths (m) of the profile points, from 0.
        force: (n,) resistance (N) at those depths; linear in between. The maximum (the latch's
            peak) must be followed by a drop (the snap); the end of the drop is the latch point.
        d_full: full insertion depth (m): beyond it the hard stop acts.
        k_stop: stiffness of the hard stop (N/m).
        c_v: viscous resistance against the insertion speed (N s/m), in every state.
        retention_force: retention limit F_R (N) of the latched hook / detent.
        k_retention: stiffness (N/m) of the latched hook against withdrawal.
        slip: travel (m) over which the retention falls from F_R to zero past the limit.
        seat_friction: sliding friction F_s (N) of a latched plug; None: the profile's force at
            the latch point (the level after the drop).
        k_friction: stiffness (N/m) of the friction's elastic (pre-sliding) range.
    """

    depth: tuple
    force: tuple
    d_full: float
    k_stop: float = 5.0e4
    c_v: float = 20.0
    retention_force: float = 20.0
    k_retention: float = 5.0e4
    slip: float = 0.5e-3
    seat_friction: float | None = None
    k_friction: float = 1.0e4

    def __post_init__(self):
        d, f = np.asarray(self.depth, float), np.asarray(self.force, float)
        if d.shape != f.shape or d.ndim != 1 or len(d) < 2:
            raise ValueError("SnapFitProfile: depth and force must be 1-D of equal length >= 2")
        if np.any(np.diff(d) <= 0) or d[0] != 0.0:
            raise ValueError(f"SnapFitProfile: depth must increase from 0, got {self.depth}")
        if self.d_full < d[-1]:
            raise ValueError(f"SnapFitProfile: d_full={self.d_full} before the last point")
        if int(np.argmax(f)) == len(f) - 1:
            raise ValueError(f"SnapFitProfile: force {self.force} must drop after its peak "
                             "(the snap)")
        for name in ("k_stop", "retention_force", "k_retention", "slip", "k_friction"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"SnapFitProfile: {name}={getattr(self, name)} must be > 0")
        if self.c_v < 0.0 or (self.seat_friction is not None and self.seat_friction < 0.0):
            raise ValueError(f"SnapFitProfile: c_v={self.c_v}, seat_friction="
                             f"{self.seat_friction} must be >= 0")

    def scaled(self, peak_scale: float) -> SnapFitProfile:
        """This profile with its insertion force curve scaled: a tighter or looser latch.

        Every point of :attr:`force` (the guidance, the rise, the latch's peak and the level
        after the drop) is multiplied by ``peak_scale``, so the shape of the curve, its depths
        and hence the latch point, the re-arm depth and the hard stop stay nominal. The latched
        plug's retention and its seating friction stay nominal too: a derived ``seat_friction``
        (None) is pinned at the nominal profile's :attr:`friction`, so only the force needed to
        push through the latch changes (``WorldConfig.latch_peak_scale``).

        The one place where the scaled curve and the nominal friction meet is the latching
        event: going in, the force steps from ``peak_scale`` times the level after the drop to
        the nominal friction (no step at ``peak_scale`` = 1).

        Args:
            peak_scale: the factor on the force curve, > 0.

        Returns:
            The scaled profile; this profile itself for ``peak_scale`` = 1.

        Raises:
            ValueError: if ``peak_scale`` is not a finite number > 0.
        """
        if not (np.isfinite(peak_scale) and peak_scale > 0.0):
            raise ValueError(f"SnapFitProfile.scaled: peak_scale={peak_scale} must be a finite "
                             "number > 0")
        if peak_scale == 1.0:
            return self
        return replace(self, force=tuple(float(peak_scale) * float(f) for f in self.force),
                       seat_friction=self.friction)

    # The derived figures below are fixed by the (frozen) fields; they are computed once, as the
    # latch's update reads them every step.

    @cached_property
    def peak_force(self) -> float:
        """The latch's peak insertion force (N)."""
        return float(np.max(self.force))

    @cached_property
    def latch_depth(self) -> float:
        """Latch point d_L (m): the end of the drop after the peak; FREE -> LATCHED here."""
        return float(self.depth[int(np.argmax(self.force)) + 1])

    @cached_property
    def rearm_depth(self) -> float:
        """Depth (m) at the start of the rise to the peak; a pulled-out plug is re-armed here."""
        return float(self.depth[max(int(np.argmax(self.force)) - 1, 0)])

    @cached_property
    def friction(self) -> float:
        """Sliding friction F_s (N) of a latched or released plug."""
        if self.seat_friction is not None:
            return float(self.seat_friction)
        return float(np.interp(self.latch_depth, self.depth, self.force))

    @cached_property
    def unlatch_depth(self) -> float:
        """Depth (m) below which a latched plug is released: past the limit and the slip."""
        return self.latch_depth - self.retention_force / self.k_retention - self.slip

    @cached_property
    def pull_out_force(self) -> float:
        """Smallest static pull (N) that pulls a latched plug out: retention + friction."""
        return self.retention_force + self.friction

    @cached_property
    def _profile_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(depth, force) as float arrays, for np.interp."""
        return np.asarray(self.depth, dtype=float), np.asarray(self.force, dtype=float)

    def static_force(self, d) -> np.ndarray:
        """f(d) in N (vectorised): 0 outside, the profile inside, the hard stop past d_full."""
        d = np.asarray(d, dtype=float)
        f = np.interp(d, self.depth, self.force, right=self.force[-1])
        f = f + self.k_stop * np.maximum(d - self.d_full, 0.0)
        return np.where(d > 0.0, f, 0.0)

    def force_at(self, d: float, d_dot: float) -> float:
        """F(d, d_dot) >= 0 before the snap (``FREE``), the resistance pushing the plug out (N)."""
        if d <= 0.0:
            return 0.0
        # static_force(d) for one d > 0, without the array round trip.
        depth, force = self._profile_arrays
        f = float(np.interp(d, depth, force, right=force[-1]))
        f = f + self.k_stop * max(d - self.d_full, 0.0)
        return max(f + self.c_v * d_dot, 0.0)

    def retention(self, d) -> np.ndarray:
        """h(d_L - d) >= 0 (vectorised): the latched hook's pull into the socket (N)."""
        delta = self.latch_depth - np.asarray(d, dtype=float)
        delta_max = self.retention_force / self.k_retention
        rising = self.k_retention * delta
        giving = self.retention_force * (1.0 - (delta - delta_max) / self.slip)
        h = np.where(delta <= delta_max, rising, giving)
        return np.clip(h, 0.0, None) * (delta > 0.0)

    def _retention_at(self, d: float) -> float:
        """:meth:`retention` for one depth (the same arithmetic on floats)."""
        delta = self.latch_depth - d
        if not delta > 0.0:
            return 0.0
        delta_max = self.retention_force / self.k_retention
        if delta <= delta_max:
            h = self.k_retention * delta
        else:
            h = self.retention_force * (1.0 - (delta - delta_max) / self.slip)
        return max(h, 0.0)

    def friction_force(self, d: float, anchor: float) -> float:
        """Elasto-plastic friction (N, > 0 resisting insertion) of the plug at ``d`` whose
        slider sits at ``anchor``: ``k_friction (d - anchor)`` saturated at +-F_s."""
        f_s = self.friction
        return min(max(self.k_friction * (d - anchor), -f_s), f_s)

    def slide_anchor(self, d: float, anchor: float) -> float:
        """The friction's slider after the plug reached ``d``: it follows where saturated."""
        reach = self.friction / self.k_friction
        return min(max(anchor, d - reach), d + reach)

    def axial_force(self, d: float, d_dot: float, state: LatchState, anchor: float = 0.0) -> float:
        """The socket's force on the plug (N, > 0 pushes it out) in latch state ``state``.

        Args:
            d: insertion depth (m); <= 0 is outside (no force).
            d_dot: insertion speed (m/s, > 0 going in).
            state: the latch state.
            anchor: the friction's slider position (m), used when not FREE.
        """
        if d <= 0.0:
            return 0.0
        if state == LatchState.FREE:
            return self.force_at(d, d_dot)
        f = (self.friction_force(d, anchor) + self.c_v * d_dot
             + self.k_stop * max(d - self.d_full, 0.0))
        if state == LatchState.LATCHED:
            f -= self._retention_at(d)
        return f

    def next_state(self, state: LatchState, d: float) -> LatchState:
        """The latch's transition at depth ``d`` (0: the plug is out of the opening)."""
        if d <= 0.0:
            return LatchState.FREE
        if state == LatchState.FREE:
            return LatchState.LATCHED if d >= self.latch_depth else LatchState.FREE
        if state == LatchState.LATCHED:
            return LatchState.RELEASED if d <= self.unlatch_depth else LatchState.LATCHED
        if d >= self.latch_depth:
            return LatchState.LATCHED
        return LatchState.FREE if d <= self.rearm_depth else LatchState.RELEASED


def depth_in_opening(X_EW: RigidTransform, opening: tuple, p_WT: np.ndarray,
                     margin: float = 0.0) -> float:
    """Depth of the point T below an opening's entrance E while T is inside the opening, else 0.

    Args:
        X_EW: the world's pose in the entrance frame E (z out of the socket), the inverse of
            the entrance pose (which a system keeps).
        opening: (width x, width y) of the opening (E axes).
        p_WT: (3,) the point in world.
        margin: extra lateral tolerance on each side (m).
    """
    x, y, z = (X_EW @ np.asarray(p_WT, dtype=float)).tolist()
    inside = abs(x) <= opening[0] / 2 + margin and abs(y) <= opening[1] / 2 + margin
    return max(-z, 0.0) if inside else 0.0


class SnapFitSocket(LeafSystem):
    """Applies a socket's snap-fit force to the plug as an externally applied spatial force.

    The force acts at the plug's TCP along the socket's outward axis, only while the TCP is inside
    the opening (lateral tolerance ``margin``), deeper than the entrance and the plug's axis (its
    TCP z, pointing into the socket) is within ``max_tilt`` of the socket's inward axis. Its law
    is :meth:`SnapFitProfile.axial_force` in the latch state held by the system (module docstring).

    State:
        discrete ``[latch state, friction anchor (m)]``, updated every ``time_step`` from the
        plug's depth (:meth:`SnapFitProfile.next_state`, :meth:`SnapFitProfile.slide_anchor`);
        default ``[FREE, 0]``, so a new (or default-reset) context starts unlatched.
    Input ports:
        body_poses: the plant's body poses (list of RigidTransform).
        body_spatial_velocities: the plant's body spatial velocities (list of SpatialVelocity).
    Output ports:
        spatial_forces: list[ExternallyAppliedSpatialForce] (empty while inactive).
        snap_force: (2,) [F (N), d (m)]: the force along the socket's outward axis (> 0 pushes
            the plug out, < 0 the latch holds it in) and the insertion depth.
        snap_latched: (1,) 1 while the latch holds the plug (``LATCHED``), else 0.

    Args:
        plug_body: the plug's Body in the plant.
        X_BT: RigidTransform of the TCP in the plug body's frame.
        X_WE: RigidTransform of the socket entrance in world (z out of the socket).
        opening: (width x, width y) of the opening in E's axes (m).
        profile: the socket's SnapFitProfile.
        margin: extra lateral tolerance (m).
        max_tilt: largest angle (rad) between the plug axis and the socket's inward axis.
        time_step: period (s) of the latch's update: the plant's time step.
    """

    def __init__(self, plug_body, X_BT: RigidTransform, X_WE: RigidTransform, opening: tuple,
                 profile: SnapFitProfile, margin: float = 0.5e-3, max_tilt: float = 0.26,
                 time_step: float = 1e-3):
        super().__init__()
        if not time_step > 0.0:
            raise ValueError(f"SnapFitSocket: time_step={time_step} must be > 0")
        self._body_index = plug_body.index()
        self._X_BT = RigidTransform(X_BT)
        self._p_BT = self._X_BT.translation().copy()
        self._X_WE = RigidTransform(X_WE)
        self._X_EW = self._X_WE.inverse()
        self._z_E = self._X_WE.rotation().matrix()[:, 2].copy()
        self._opening = tuple(opening)
        self._profile = profile
        self._margin = margin
        self._cos_tilt = float(np.cos(max_tilt))
        self._poses_port = self.DeclareAbstractInputPort(
            "body_poses", AbstractValue.Make([RigidTransform()]))
        self._velocities_port = self.DeclareAbstractInputPort(
            "body_spatial_velocities", AbstractValue.Make([SpatialVelocity()]))
        self._state_index = self.DeclareDiscreteState(
            BasicVector([float(LatchState.FREE), 0.0]))
        # The plug's kinematics (d, d_dot, aligned) depend on the plant's state only. They are
        # computed once per plant step and shared by the force outputs (the plant's step) and
        # the latch's update (which follows it): the simulator's time advance in between does
        # not invalidate them.
        self._plug_cache = self.DeclareCacheEntry(
            "plug_kinematics", ValueProducer(
                allocate=lambda: AbstractValue.Make((0.0, 0.0, False)), calc=self._calc_plug),
            prerequisites_of_calc={self._poses_port.ticket(), self._velocities_port.ticket()})
        # [F, d]: the axial force in the latch state, for both force outputs.
        self._force_cache = self.DeclareCacheEntry(
            "axial_force", ValueProducer(
                allocate=lambda: AbstractValue.Make((0.0, 0.0)), calc=self._calc_axial_force),
            prerequisites_of_calc={self._plug_cache.ticket(),
                                   self.discrete_state_ticket(self._state_index)})
        self.DeclarePeriodicDiscreteUpdateEvent(time_step, 0.0, self._update_latch)
        force_ticket = {self._force_cache.ticket()}
        self.DeclareAbstractOutputPort(
            "spatial_forces", lambda: AbstractValue.Make([ExternallyAppliedSpatialForce()]),
            self._calc_forces, prerequisites_of_calc=force_ticket)
        self.DeclareVectorOutputPort("snap_force", 2, self._calc_snap_force,
                                     prerequisites_of_calc=force_ticket)
        self.DeclareVectorOutputPort(
            "snap_latched", 1, self._calc_latched,
            prerequisites_of_calc={self.discrete_state_ticket(self._state_index)})

    @property
    def profile(self) -> SnapFitProfile:
        return self._profile

    def latch_state(self, context) -> LatchState:
        """The latch state held in ``context`` (this system's context)."""
        return self._latch(context)[0]

    def _latch(self, context) -> tuple[LatchState, float]:
        """(latch state, friction anchor (m)) held in ``context``'s discrete state."""
        x = context.get_discrete_state(self._state_index).value()
        return LatchState(int(round(x[0]))), float(x[1])

    def set_latch_state(self, context, state: LatchState, anchor: float | None = None) -> None:
        """Sets the latch state in ``context`` (this system's context) and, if given, the
        friction's anchor (m; the depth at which the seating friction is zero)."""
        anchor = self._latch(context)[1] if anchor is None else float(anchor)
        context.SetDiscreteState(self._state_index, [float(LatchState(state)), anchor])

    def _plug(self, context) -> tuple[float, float, bool]:
        """(depth d (m), speed d_dot (m/s), aligned) of the plug at the context's plant state;
        d is 0 while the TCP is outside the opening or above the entrance."""
        return self._plug_cache.Eval(context)

    def _calc_plug(self, context, value: AbstractValue) -> None:
        X_WB = self._poses_port.Eval(context)[self._body_index]
        X_WT = X_WB @ self._X_BT
        M_WT = X_WT.GetAsMatrix34()
        p_WT = M_WT[:, 3]
        d = depth_in_opening(self._X_EW, self._opening, p_WT, self._margin)
        if d <= 0.0:
            value.set_value((0.0, 0.0, False))
            return
        # The plug's axis (TCP z) must point into the socket (along -z_E).
        aligned = bool(-M_WT[:, 2] @ self._z_E >= self._cos_tilt)
        # v_WT = v_WB + w_WB x p_BT_W, on floats (np.cross's per-call overhead is large on
        # 3-vectors at 1 kHz).
        V_WB = self._velocities_port.Eval(context)[self._body_index]
        vx, vy, vz = V_WB.translational().tolist()
        wx, wy, wz = V_WB.rotational().tolist()
        rx, ry, rz = (p_WT - X_WB.translation()).tolist()
        v_WT = np.array([vx + (wy * rz - wz * ry), vy + (wz * rx - wx * rz),
                         vz + (wx * ry - wy * rx)])
        value.set_value((d, -float(self._z_E @ v_WT), aligned))

    def _calc_axial_force(self, context, value: AbstractValue) -> None:
        d, d_dot, aligned = self._plug(context)
        f = 0.0
        if aligned:
            f = self._profile.axial_force(d, d_dot, *self._latch(context))
        value.set_value((f, d))

    def _update_latch(self, context, discrete_state):
        d, _, aligned = self._plug(context)
        state, anchor = self._latch(context)
        # A misaligned plug (the force is off) keeps its state; out of the opening resets it.
        if aligned or d <= 0.0:
            state = self._profile.next_state(state, d)
        if state == LatchState.FREE:
            # Ready to take over saturated when the plug latches while going in.
            anchor = d - self._profile.friction / self._profile.k_friction
        else:
            anchor = self._profile.slide_anchor(d, anchor)
        discrete_state.get_mutable_vector(self._state_index).SetFromVector(
            [float(state), anchor])

    def _calc_forces(self, context, output):
        f, _ = self._force_cache.Eval(context)
        forces = []
        if f != 0.0:
            applied = ExternallyAppliedSpatialForce()
            applied.body_index = self._body_index
            applied.p_BoBq_B = self._p_BT
            applied.F_Bq_W = SpatialForce(np.zeros(3), f * self._z_E)
            forces.append(applied)
        output.set_value(forces)

    def _calc_snap_force(self, context, output):
        output.SetFromVector(self._force_cache.Eval(context))

    def _calc_latched(self, context, output):
        output.SetFromVector([float(self.latch_state(context) == LatchState.LATCHED)])
