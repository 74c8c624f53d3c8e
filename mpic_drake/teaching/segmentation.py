"""Cutting a demonstration into the pieces that the MPs learn from (paper §III,
docs/architecture.md §5).

The paper divides each demonstration manually into intervals that need different control
strategies and makes each interval one MP (:func:`segment`); automating this is named as ongoing
work, which :func:`detect_events` / :func:`suggest_boundaries` offer from the F/T wrench.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.signal import find_peaks

from mpic_drake.teaching.recording import Demonstration


@dataclass(frozen=True)
class DemoSegment:
    """One MP's piece of a demonstration.

    Attributes:
        name: the MP's name.
        t_start, t_end: the span in demonstration time (s).
        i_start, i_end: sample indices, ``demo.t[i_start:i_end]``.
        demo: the samples of the span (absolute times kept).
        s_loc: (K,) local phase, 0 at ``t_start`` and 1 at ``t_end`` (linear in time).
    """

    name: str
    t_start: float
    t_end: float
    i_start: int
    i_end: int
    demo: Demonstration
    s_loc: np.ndarray

    @property
    def duration(self) -> float:
        return self.t_end - self.t_start


@dataclass(frozen=True)
class Event:
    """A boundary suggested by :func:`detect_events`.

    Attributes:
        t: time (s).
        index: sample index.
        kind: ``"contact_onset"``, ``"contact_loss"`` or ``"force_peak"``.
        force: force magnitude at the event (N).
    """

    t: float
    index: int
    kind: str
    force: float


def spans_from_boundaries(boundaries: Sequence[float]) -> list[tuple[float, float]]:
    """Turns increasing boundaries ``b_0 < b_1 < ... < b_M`` into M consecutive spans."""
    b = [float(x) for x in boundaries]
    if len(b) < 2:
        raise ValueError(f"need at least two boundaries, got {b}")
    if any(b1 <= b0 for b0, b1 in zip(b, b[1:], strict=False)):
        raise ValueError(f"boundaries must increase strictly, got {b}")
    return list(zip(b[:-1], b[1:], strict=True))


def segment(demo: Demonstration, spans: Sequence[tuple[float, float]], *, unit: str = "time",
            names: Sequence[str] | None = None) -> list[DemoSegment]:
    """Cuts ``demo`` into the given spans (manual segmentation, as in the paper).

    Each piece carries its local phase ``s_loc`` in [0, 1] (eq. (12) on the demonstration's time
    axis), which is what the DMPs of that MP are fitted to (eqs. (4)-(6)).
    Spans may leave gaps or overlap (an MP such as "move to the demonstration's start" has no
    demonstration of its own and is simply not listed).

    Args:
        demo: the demonstration.
        spans: ``(start, end)`` per MP, in seconds of demonstration time (``unit="time"``,
            measured from ``demo.t[0]``) or in fractions of its duration (``unit="fraction"``).
        unit: ``"time"`` or ``"fraction"``.
        names: one name per span (default ``mp0``, ``mp1``, ...).

    Returns:
        One :class:`DemoSegment` per span, in the given order.

    Raises:
        ValueError: an empty or reversed span, a span outside the demonstration, fewer than two
            samples in a span, a name count that does not match.
    """
    if unit not in ("time", "fraction"):
        raise ValueError(f"unit must be 'time' or 'fraction', got {unit!r}")
    names = [f"mp{i}" for i in range(len(spans))] if names is None else list(names)
    if len(names) != len(spans):
        raise ValueError(f"{len(spans)} spans but {len(names)} names")
    t = demo.t
    t0, duration = float(t[0]), demo.duration
    scale = duration if unit == "fraction" else 1.0
    limit = 1.0 if unit == "fraction" else duration
    tol = 1e-9 * max(1.0, limit)
    out = []
    for name, (a, b) in zip(names, spans, strict=True):
        a, b = float(a), float(b)
        if not (np.isfinite(a) and np.isfinite(b)) or b <= a:
            raise ValueError(f"span of MP '{name}': ({a}, {b}) must have start < end")
        if a < -tol or b > limit + tol:
            raise ValueError(f"span of MP '{name}': ({a}, {b}) {unit} lies outside the "
                             f"demonstration [0, {limit:g}]")
        ta, tb = t0 + max(a, 0.0) * scale, t0 + min(b, limit) * scale
        i0 = int(np.searchsorted(t, ta - 1e-12, side="left"))
        i1 = int(np.searchsorted(t, tb + 1e-12, side="right"))
        if i1 - i0 < 2:
            raise ValueError(f"span of MP '{name}': ({a}, {b}) {unit} holds {i1 - i0} "
                             "sample(s), need at least 2")
        piece = demo.slice(i0, i1)
        s_loc = np.clip((piece.t - ta) / (tb - ta), 0.0, 1.0)
        out.append(DemoSegment(name=name, t_start=ta - t0, t_end=tb - t0, i_start=i0, i_end=i1,
                               demo=piece, s_loc=s_loc))
    return out


def _moving_average(x: np.ndarray, n: int) -> np.ndarray:
    if n <= 1:
        return x.copy()
    kernel = np.ones(n) / n
    pad = n // 2
    xp = np.pad(x, (pad, n - 1 - pad), mode="edge")
    return np.convolve(xp, kernel, mode="valid")


def detect_events(demo: Demonstration, *, contact_threshold: float = 1.5,
                  release_threshold: float | None = None, confirm_window: float = 0.3,
                  confirm_samples: int = 3, release_time: float = 0.15,
                  noise_sigmas: float = 4.0, min_noise: float = 0.05,
                  peak_prominence: float = 5.0, peak_drop_fraction: float = 0.2,
                  smoothing: float = 0.1) -> list[Event]:
    """Finds contact onsets and losses and marked force peaks in the F/T force magnitude.

    A first touch is often a few light bounces, so contact starts at the first sample where
    ``|f|`` exceeds ``contact_threshold`` that is followed by at least ``confirm_samples``
    samples above it within ``confirm_window`` (a lone noise spike is not a contact). The onset
    is then moved back to the last sample where ``|f|`` was still inside the free-motion band
    ``median + noise_sigmas * sigma`` of the preceding free span (sigma from the median absolute
    deviation, at least ``min_noise``). Contact ends once ``|f|`` has stayed below
    ``release_threshold`` for ``release_time``; the loss time is the first sample back in the
    free band. Inside each contact phase, a peak of the smoothed ``|f|`` with a prominence of at
    least ``peak_prominence`` N that is followed by a drop of at least ``peak_drop_fraction`` of
    its value is reported as ``"force_peak"``.

    Args:
        demo: the demonstration (its ``wrench``, docs/architecture.md §3).
        contact_threshold: force magnitude (N) that means contact.
        release_threshold: force magnitude (N) that means free again (default half of
            ``contact_threshold``).
        confirm_window: window (s) in which an onset must be confirmed.
        confirm_samples: samples above the threshold needed in that window (the first counts).
        release_time: how long (s) the force must stay low to end a contact.
        noise_sigmas: width of the free-motion band in noise standard deviations.
        min_noise: lower bound (N) of the noise standard deviation.
        peak_prominence: minimum prominence (N) of a force peak.
        peak_drop_fraction: minimum relative drop after a peak.
        smoothing: moving-average window (s) for the peak search.

    Returns:
        Events sorted by time.
    """
    t = demo.t
    f = np.linalg.norm(demo.wrench[:, :3], axis=1)
    dt = float(np.median(np.diff(t)))
    release = 0.5 * contact_threshold if release_threshold is None else release_threshold
    if not 0 < release <= contact_threshold:
        raise ValueError(f"release_threshold {release} must lie in (0, contact_threshold]")
    if confirm_samples < 1:
        raise ValueError(f"confirm_samples must be >= 1, got {confirm_samples}")
    contacts = _ContactRule(
        contact=contact_threshold, release=release, window=max(1, int(round(confirm_window / dt))),
        confirm=confirm_samples, hold=max(1, int(round(release_time / dt))),
        noise_sigmas=noise_sigmas, min_noise=min_noise)
    events, phases = contacts.find(t, f)
    w = max(1, int(round(smoothing / dt)))
    events += _force_peaks(t, f, phases, w, peak_prominence, peak_drop_fraction)
    return sorted(events, key=lambda e: e.t)


@dataclass(frozen=True)
class _ContactRule:
    """Contact onset and loss on ``|f|`` (thresholds in N, windows in samples)."""

    contact: float
    release: float
    window: int
    confirm: int
    hold: int
    noise_sigmas: float
    min_noise: float

    def free_band(self, free: np.ndarray) -> float:
        """Upper edge (N) of the free-motion noise band of the free span ``free``."""
        if len(free) < 5:
            return min(self.contact, self.noise_sigmas * self.min_noise)
        med = float(np.median(free))
        sigma = max(self.min_noise, 1.4826 * float(np.median(np.abs(free - med))))
        return min(med + self.noise_sigmas * sigma, self.contact)

    def find(self, t: np.ndarray, f: np.ndarray) -> tuple[list[Event], list[tuple[int, int]]]:
        """The onset and loss events and the contact phases ``(onset, end)`` as sample ranges."""
        n = len(f)
        above, below = f > self.contact, f < self.release
        events: list[Event] = []
        phases = []
        in_contact, i, free_start, onset = False, 0, 0, 0
        band = self.contact
        while i < n:
            if not in_contact:
                if above[i] and int(np.count_nonzero(above[i:i + self.window])) >= self.confirm:
                    band = self.free_band(f[free_start:i])
                    j = i
                    while j > free_start and f[j - 1] > band:
                        j -= 1
                    events.append(Event(float(t[j]), j, "contact_onset", float(f[j])))
                    in_contact, onset = True, j
                i += 1
                continue
            if below[i] and i + self.hold <= n and bool(np.all(below[i:i + self.hold])):
                j = i
                while j > onset and f[j - 1] < band:
                    j -= 1
                events.append(Event(float(t[j]), j, "contact_loss", float(f[j])))
                phases.append((onset, j))
                in_contact, free_start = False, j
                i += self.hold
                continue
            i += 1
        if in_contact:
            phases.append((onset, n))
        return events, phases


def _force_peaks(t: np.ndarray, f: np.ndarray, phases: list[tuple[int, int]], w: int,
                 prominence: float, drop_fraction: float) -> list[Event]:
    """The marked peaks of ``|f|`` (moving average over ``w`` samples) inside contact phases."""
    fs = _moving_average(f, w)
    events = []
    for a, b in phases:
        seg = fs[a:b]
        if len(seg) < 3:
            continue
        peaks, _ = find_peaks(seg, prominence=prominence)
        for p in peaks:
            if seg[p:].min() <= (1.0 - drop_fraction) * seg[p]:
                # Smoothing moves a skewed peak (slow rise, sudden drop): the event is the raw
                # maximum within one window of the smoothed one.
                lo, hi = max(a, a + int(p) - w), min(b, a + int(p) + w + 1)
                k = lo + int(np.argmax(f[lo:hi]))
                events.append(Event(float(t[k]), k, "force_peak", float(f[k])))
    return events


def suggest_boundaries(demo: Demonstration, *, n_segments: int | None = None,
                       kinds: Sequence[str] = ("contact_onset", "contact_loss", "force_peak"),
                       min_separation: float = 0.3, **detect_options) -> list[float]:
    """Suggests MP boundaries (times from the demonstration's start) from detected events.

    Without ``n_segments`` every detected event of the given kinds becomes a boundary. With it,
    the ``n_segments - 1`` most salient ones are kept: contact onsets and losses first (in time
    order), then force peaks by their force. This is a suggestion to start from -- the paper
    segments manually and names automating it as ongoing work; a demonstration whose pieces
    differ by motion only (no force change) needs manual spans.

    Args:
        demo: the demonstration.
        n_segments: the number of segments wanted (None: as many as detected).
        kinds: which event kinds become boundaries.
        min_separation: events closer than this (s) to a kept one or to either end are dropped.
        **detect_options: passed to :func:`detect_events`.

    Returns:
        ``[0, b_1, ..., duration]``, usable with :func:`spans_from_boundaries` and
        :func:`segment`.

    Raises:
        ValueError: fewer suitable events than ``n_segments - 1``.
    """
    t0, duration = float(demo.t[0]), demo.duration
    events = [e for e in detect_events(demo, **detect_options) if e.kind in kinds]
    if n_segments is not None:
        if n_segments < 1:
            raise ValueError(f"n_segments must be >= 1, got {n_segments}")
        contacts = [e for e in events if e.kind != "force_peak"]
        peaks = sorted((e for e in events if e.kind == "force_peak"), key=lambda e: -e.force)
        events = contacts + peaks
    kept: list[float] = []
    for e in events:
        tb = e.t - t0
        if n_segments is not None and len(kept) == n_segments - 1:
            break
        if min(tb, duration - tb) < min_separation or any(
                abs(tb - k) < min_separation for k in kept):
            continue
        kept.append(tb)
    if n_segments is not None and len(kept) < n_segments - 1:
        raise ValueError(f"found {len(kept)} suitable event(s) for {n_segments} segments "
                         f"(boundaries {[round(k, 3) for k in sorted(kept)]}); give the spans "
                         "manually")
    return [0.0] + sorted(kept) + [duration]
