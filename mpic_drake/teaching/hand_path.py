"""The virtual worker's intention: a scripted, human-like hand-guiding path.

:class:`HandPath` is a sequence of :class:`HandSegment` s, each a minimum-jerk move of the TCP to a
target pose (Flash & Hogan 1985: ``x(τ) = x_0 + (x_1 - x_0) (10τ³ - 15τ⁴ + 6τ⁵)``, the classic
model of human point-to-point reaching), with a pressing force that ramps in and out with the same
profile. Segment durations and forces vary from a seed (no two demonstrations are alike), and the
hand trembles (:class:`Tremor`). A segment may end on a :class:`Guard` instead of its clock (the
worker feels the peg drop into the hole), as a human reacts to what the hand feels
(docs/architecture.md §5). World axes, poses of the TCP ``T`` in world ``W`` (§3).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
from pydrake.math import RigidTransform

from mpic_drake.so3 import exp_so3, log_so3


def min_jerk(tau: float) -> tuple[float, float]:
    """Minimum-jerk blend ``σ(τ) = 10τ³ − 15τ⁴ + 6τ⁵`` and ``dσ/dτ`` for τ clipped to [0, 1]."""
    tau = min(max(tau, 0.0), 1.0)
    return (tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2),
            30.0 * tau**2 * (1.0 - tau) ** 2)


#: Pause (s) at the start pose of a retried move before doing it again.
RETURN_HOLD = 0.3


@dataclass(frozen=True)
class Guard:
    """Ends a segment early when the TCP crosses a plane (what the worker feels).

    Attributes:
        axis: world axis (0 x, 1 y, 2 z) of the TCP position that is watched.
        below: fires when ``p_WT[axis] < below`` (or None).
        above: fires when ``p_WT[axis] > above`` (or None).
        timeout: extra time (s) after ``duration + hold`` that the worker waits for it before
            carrying on regardless (or retrying).
        retry_from: on a timeout, go back to the start of this (earlier) move and do it again
            -- what a worker does when a plug sits on the socket's rim: lift, realign, retry.
            None carries on with the next move.
        max_retries: how often to retry before carrying on.
        retry_time: duration (s) of the minimum-jerk move back to the retried move's start.
    """

    axis: int = 2
    below: float | None = None
    above: float | None = None
    timeout: float = 2.0
    retry_from: str | None = None
    max_retries: int = 0
    retry_time: float = 1.0

    def fired(self, p_WT: np.ndarray) -> bool:
        x = float(p_WT[self.axis])
        return ((self.below is not None and x < self.below)
                or (self.above is not None and x > self.above))


@dataclass(frozen=True)
class HandSegment:
    """One move of the worker's hand.

    Attributes:
        name: what the worker does (for logs and plots), e.g. ``"slide"``.
        X_WT: target pose of the TCP at the end of the move.
        duration: nominal duration (s) of the minimum-jerk move.
        press_force: pressing force (N) at the end of the move, along ``press_direction``;
            it ramps from the previous segment's value with the minimum-jerk profile.
        press_direction: world direction of the pressing force the hand exerts on the robot.
        hold: time (s) the hand stays at the target before the next segment.
        guard: optional :class:`Guard` that ends the segment as soon as it fires.
        contact: True for a phase in which the worker expects the tool to touch (a label).
        demo_segment: the demonstration segment (the MPs' pieces) the move belongs to.
        steadiness: tremor scale at the end of the move (1 normal, < 1 a steadied hand, as when
            aligning a plug with its socket); it blends from the previous move's like the force.
    """

    name: str
    X_WT: RigidTransform
    duration: float
    press_force: float = 0.0
    press_direction: tuple[float, float, float] = (0.0, 0.0, -1.0)
    hold: float = 0.0
    guard: Guard | None = None
    contact: bool = False
    demo_segment: int = 0
    steadiness: float = 1.0

    def __post_init__(self):
        if not self.duration > 0 or self.hold < 0:
            raise ValueError(f"segment '{self.name}': duration must be > 0 and hold >= 0, got "
                             f"{self.duration}, {self.hold}")
        d = np.asarray(self.press_direction, dtype=float)
        if d.shape != (3,) or not np.isclose(np.linalg.norm(d), 1.0, atol=1e-6):
            raise ValueError(f"segment '{self.name}': press_direction must be a unit 3-vector")
        if self.steadiness < 0:
            raise ValueError(f"segment '{self.name}': steadiness must be >= 0")


@dataclass(frozen=True)
class Tremor:
    """Band-limited hand tremor, a sum of sinusoids with random frequencies and phases.

    Attributes:
        rms_position: RMS (m) of the physiological tremor per axis.
        band_hz: frequency band of the tremor.
        rms_wobble: RMS (m) of the slower wobble of the arm per axis.
        wobble_band_hz: its band.
        rms_rotation: RMS (rad) of the rotational tremor per axis.
        components: sinusoids per axis and band.
    """

    rms_position: float = 2e-4
    band_hz: tuple[float, float] = (6.0, 12.0)
    rms_wobble: float = 3e-4
    wobble_band_hz: tuple[float, float] = (0.5, 2.0)
    rms_rotation: float = 1.5e-3
    components: int = 4


class _SineSum:
    """``x(t) = Σ a_i sin(2π f_i t + φ_i)`` per axis, and its time derivative."""

    def __init__(self, rng: np.random.Generator, rms: float, band: tuple[float, float], n: int,
                 dims: int = 3):
        self.f = rng.uniform(band[0], band[1], size=(dims, n))
        self.phi = rng.uniform(0.0, 2.0 * np.pi, size=(dims, n))
        # Equal amplitudes whose summed power gives the RMS: n a^2 / 2 = rms^2.
        self.a = np.full((dims, n), rms * np.sqrt(2.0 / n))

    def __call__(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        w = 2.0 * np.pi * self.f
        arg = w * t + self.phi
        return (self.a * np.sin(arg)).sum(axis=1), (self.a * w * np.cos(arg)).sum(axis=1)


@dataclass(frozen=True)
class PathTarget:
    """The hand's target at one instant: pose, velocity and pressing force (world axes)."""

    p: np.ndarray
    R: np.ndarray
    v: np.ndarray
    w: np.ndarray
    f_press: np.ndarray
    segment: int


@dataclass(frozen=True)
class PathState:
    """Where the worker is in the script: move ``k`` began at ``t0`` from this target.

    While ``returning`` the hand moves back (for ``retry_time`` s) to the start of move ``k``
    before doing it again.
    """

    k: int
    t0: float
    p0: np.ndarray
    R0: np.ndarray
    f0: float
    a0: float = 1.0
    guard_timeouts: tuple[str, ...] = field(default_factory=tuple)
    retried: tuple[str, ...] = field(default_factory=tuple)
    returning: bool = False
    return_time: float = 0.0

    @property
    def done(self) -> bool:
        return self.k < 0


class HandPath:
    """A worker's scripted hand-guiding path, made human-like and reproducible from a seed.

    Args:
        X_WT_start: the TCP pose at the start (the robot's initial pose).
        segments: the moves, in order.
        seed: seeds the variations (durations, forces) and the tremor.
        duration_jitter: relative spread of the segment durations (uniform ±).
        force_jitter: relative spread of the pressing forces (uniform ±).
        tremor: the hand tremor, or None for a steady hand.
    """

    def __init__(self, X_WT_start: RigidTransform, segments: list[HandSegment], seed: int = 0,
                 duration_jitter: float = 0.15, force_jitter: float = 0.08,
                 tremor: Tremor | None = Tremor()):
        if not segments:
            raise ValueError("a hand path needs at least one segment")
        rng = np.random.default_rng(seed)
        self.seed = int(seed)
        self.segments = []
        for s in segments:
            u, g = rng.uniform(-1.0, 1.0, size=2)
            self.segments.append(replace(
                s, duration=s.duration * (1.0 + duration_jitter * u),
                press_force=s.press_force * (1.0 + force_jitter * g)))
        for i, s in enumerate(self.segments):
            g = s.guard
            if g is not None and g.retry_from is not None and not any(
                    m.name == g.retry_from for m in self.segments[:i + 1]):
                raise ValueError(f"segment '{s.name}': retry_from '{g.retry_from}' names no "
                                 "earlier move")
        self.X_WT_start = RigidTransform(X_WT_start)
        self._targets = [(np.array(s.X_WT.translation()), np.array(s.X_WT.rotation().matrix()))
                         for s in self.segments]
        self._dirs = [np.asarray(s.press_direction, dtype=float) for s in self.segments]
        self.tremor = tremor
        if tremor is not None:
            n = tremor.components
            self._tremor = _SineSum(rng, tremor.rms_position, tremor.band_hz, n)
            self._wobble = _SineSum(rng, tremor.rms_wobble, tremor.wobble_band_hz, n)
            self._tremor_rot = _SineSum(rng, tremor.rms_rotation, tremor.band_hz, n)

    @property
    def nominal_duration(self) -> float:
        """Sum of the (jittered) durations and holds, without guard waits."""
        return float(sum(s.duration + s.hold for s in self.segments))

    @property
    def max_duration(self) -> float:
        """Upper bound of the path's duration, guard timeouts included."""
        total = self.nominal_duration
        for i, s in enumerate(self.segments):
            g = s.guard
            if g is None:
                continue
            total += g.timeout
            if g.retry_from is not None:
                j = self._index(g.retry_from)
                redo = sum(m.duration + m.hold for m in self.segments[j:i + 1]) + g.timeout
                total += g.max_retries * (g.retry_time + RETURN_HOLD + redo)
        return float(total)

    def _index(self, name: str) -> int:
        for j, s in enumerate(self.segments):
            if s.name == name:
                return j
        raise ValueError(f"no move named '{name}' in the path")

    def _start_of(self, k: int):
        """Nominal target pose, force and tremor scale at the start of move ``k``."""
        if k == 0:
            return (np.array(self.X_WT_start.translation()),
                    np.array(self.X_WT_start.rotation().matrix()), 0.0, 1.0)
        prev = self.segments[k - 1]
        p, R = self._targets[k - 1]
        return p, R, prev.press_force, prev.steadiness

    def initial_state(self) -> PathState:
        """The script position at t = 0: the first move begins at the start pose."""
        return PathState(0, 0.0, np.array(self.X_WT_start.translation()),
                         np.array(self.X_WT_start.rotation().matrix()), 0.0)

    def _nominal(self, state: PathState, t: float):
        """Target pose, velocity, press force, press direction and tremor scale (no tremor) in
        move ``state.k``; once done, the hand stays where the script ended."""
        if state.done:
            return (state.p0, state.R0, np.zeros(3), np.zeros(3), state.f0, self._dirs[-1],
                    state.a0)
        s = self.segments[state.k]
        if state.returning:
            p1, R1, f1, a1 = self._start_of(state.k)
            duration = state.return_time
        else:
            p1, R1 = self._targets[state.k]
            f1, a1, duration = s.press_force, s.steadiness, s.duration
        sig, dsig = min_jerk((t - state.t0) / duration)
        rate = dsig / duration if t - state.t0 < duration else 0.0
        phi = log_so3(state.R0.T @ R1)  # body-frame rotation vector of the move
        p = state.p0 + sig * (p1 - state.p0)
        R = state.R0 @ exp_so3(sig * phi)
        v = rate * (p1 - state.p0)
        w = rate * (state.R0 @ phi)  # R0 Exp(σφ) φ = R0 φ: the world rate is constant in axis
        f = state.f0 + sig * (f1 - state.f0)
        a = state.a0 + sig * (a1 - state.a0)
        return p, R, v, w, f, self._dirs[state.k], a

    def target(self, state: PathState, t: float) -> PathTarget:
        """The hand's target at time ``t`` in the script position ``state``.

        Args:
            state: the script position (from :meth:`advance`).
            t: time (s).

        Returns:
            The :class:`PathTarget`, tremor included.
        """
        p, R, v, w, f, d, scale = self._nominal(state, t)
        if self.tremor is not None and scale > 0:
            # The scale blends slowly (min-jerk over a move); its own rate is left out of v.
            a, da = self._tremor(t)
            b, db = self._wobble(t)
            r, dr = self._tremor_rot(t)
            p, v = p + scale * (a + b), v + scale * (da + db)
            R, w = R @ exp_so3(scale * r), w + scale * (R @ dr)
        k = len(self.segments) - 1 if state.done else state.k
        return PathTarget(p=p, R=R, v=v, w=w, f_press=f * d, segment=k)

    def advance(self, state: PathState, t: float, p_WT: np.ndarray) -> PathState:
        """Moves the script on when the current segment is over (clock or guard).

        The next segment starts from the current nominal target, so the target never jumps.

        Args:
            state: the current script position.
            t: time (s).
            p_WT: the measured TCP position (for the guards).

        Returns:
            The (possibly) new script position; ``done`` after the last segment.
        """
        if state.done:
            return state
        s = self.segments[state.k]
        elapsed = t - state.t0
        p, R, _, _, f, _, a = self._nominal(state, t)
        if state.returning:
            if elapsed < state.return_time + RETURN_HOLD:
                return state
            return replace(state, t0=t, p0=p, R0=R, f0=f, a0=a, returning=False)
        end = s.duration + s.hold
        timeouts = state.guard_timeouts
        g = s.guard
        if g is not None:
            if g.fired(p_WT):
                finished = True
            elif elapsed >= end + g.timeout:
                retries = state.retried.count(s.name)
                if g.retry_from is not None and retries < g.max_retries:
                    return replace(state, k=self._index(g.retry_from), t0=t, p0=p, R0=R, f0=f,
                                   a0=a, retried=state.retried + (s.name,), returning=True,
                                   return_time=g.retry_time)
                finished, timeouts = True, timeouts + (s.name,)
            else:
                finished = False
        else:
            finished = elapsed >= end
        if not finished:
            return state
        k = state.k + 1 if state.k + 1 < len(self.segments) else -1
        return replace(state, k=k, t0=t, p0=p, R0=R, f0=f, a0=a, guard_timeouts=timeouts)
