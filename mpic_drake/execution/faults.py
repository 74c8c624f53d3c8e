"""Faults and perturbations of a run, as options: reproducible on purpose.

A fault is written ``KIND:ARG[:ARG]`` (``mpic-drake demo|run --fault ...``, repeatable):

* ``ft-nan:S:DURATION``: the wrench estimate is NaN (all six components) for DURATION s from
  the moment the global progress ``s`` first reaches S.
* ``ft-spike:S:NEWTONS``: one sample (one controller period) of the estimate has NEWTONS added
  to its force along the force's own direction ``f / |f|`` (so ``|f|`` grows by NEWTONS), or
  along -z (pressing down, docs/architecture.md §3) when ``|f|`` is under 1 N.
* ``ft-stale:S:DURATION``: the estimate is frozen at its value of the moment ``s`` reached S,
  for DURATION s.
* ``solver-error:RATE``: each MPC solve raises :class:`InjectedSolverError` with probability
  RATE (an ``Exception`` that is neither RuntimeError nor ValueError).
* ``solver-delay:RATE:MS``: each MPC solve first sleeps MS ms with probability RATE.

The wrench faults are :class:`WrenchFaults`, a system between the station's
``wrench_estimate`` and all its consumers: controller, sequencer and the run's logger, so the
log and the report show what the controller saw (the faulty estimate). The solver faults are
:class:`FaultySolver`, a wrapper of the controller's solver whose random stream is seeded from
the run's seed. ``--board-offset DX DY DYAW`` moves the workpiece in the simulated world only
(:func:`offset_board_pose`): the task's goal stays where the demonstration had it.
"""

from __future__ import annotations

import copy
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from pydrake.systems.framework import BasicVector, LeafSystem

from mpic_drake.messages import PORT_PROGRESS, PORT_WRENCH_ESTIMATE

# The arguments of each kind, in order.
FAULT_FORMS = {
    "ft-nan": ("S", "DURATION"),
    "ft-spike": ("S", "NEWTONS"),
    "ft-stale": ("S", "DURATION"),
    "solver-error": ("RATE",),
    "solver-delay": ("RATE", "MS"),
}
WRENCH_KINDS = ("ft-nan", "ft-spike", "ft-stale")
SOLVER_KINDS = ("solver-error", "solver-delay")

# A spike adds along -z when the estimated force is smaller than this (N).
SPIKE_MIN_FORCE_N = 1.0


class InjectedSolverError(Exception):
    """The exception a ``solver-error`` fault raises in place of a solve."""


@dataclass(frozen=True)
class Fault:
    """One parsed ``--fault``.

    Attributes:
        kind: one of :data:`FAULT_FORMS`.
        values: its arguments, in the order of ``FAULT_FORMS[kind]``.
        text: the option as given.
    """

    kind: str
    values: tuple[float, ...]
    text: str

    def value(self, name: str) -> float:
        """The argument ``name`` (``"S"``, ``"DURATION"``, ...)."""
        return self.values[FAULT_FORMS[self.kind].index(name)]


def _number(kind: str, name: str, word: str) -> float:
    try:
        x = float(word)
    except ValueError:
        raise ValueError(f"{kind}: {name} must be a number, got '{word}'") from None
    if not math.isfinite(x):
        raise ValueError(f"{kind}: {name} must be finite, got '{word}'")
    return x


def _check_range(kind: str, name: str, x: float) -> None:
    """The ranges: S and RATE in [0, 1], DURATION and MS >= 0 (DURATION > 0)."""
    if name in ("S", "RATE") and not 0.0 <= x <= 1.0:
        raise ValueError(f"{kind}: {name} must be in [0, 1], got {x:g}")
    if name == "DURATION" and not x > 0.0:
        raise ValueError(f"{kind}: DURATION must be > 0 s, got {x:g}")
    if name == "MS" and not x >= 0.0:
        raise ValueError(f"{kind}: MS must be >= 0, got {x:g}")


def parse_fault(text: str) -> Fault:
    """Parses ``KIND:ARG[:ARG]`` (module docstring).

    Raises:
        ValueError: an unknown kind, a wrong number of arguments
            (``ft-nan needs S:DURATION, got '0.6'``), a value that is not a finite number or is
            out of range.
    """
    kind, _, rest = text.strip().partition(":")
    if kind not in FAULT_FORMS:
        raise ValueError(f"unknown fault '{kind}' in '{text}', valid: {', '.join(FAULT_FORMS)}")
    names = FAULT_FORMS[kind]
    words = rest.split(":") if rest else []
    if len(words) != len(names):
        raise ValueError(f"{kind} needs {':'.join(names)}, got '{rest}'")
    values = tuple(_number(kind, n, w) for n, w in zip(names, words, strict=True))
    for name, x in zip(names, values, strict=True):
        _check_range(kind, name, x)
    return Fault(kind=kind, values=values, text=text.strip())


def check_board_offset(offset: Sequence[float]) -> tuple[float, float, float]:
    """``(DX, DY, DYAW)`` as floats (m, m, degrees); ValueError if not 3 finite numbers."""
    if len(offset) != 3:
        raise ValueError(f"board offset needs DX DY DYAW, got {len(offset)} values")
    values = tuple(float(x) for x in offset)
    if not all(math.isfinite(x) for x in values):
        raise ValueError(f"board offset must be finite, got {' '.join(f'{x:g}' for x in values)}")
    return values


def offset_board_pose(pose, offset: Sequence[float]):
    """A copy of the board's :class:`~mpic_drake.station.config.PoseConfig` moved by
    ``(DX, DY, DYAW)``: translated by (DX, DY) in world and turned by DYAW degrees about its
    own vertical axis (through the board frame's origin, so a hole away from it moves too)."""
    dx, dy, dyaw = check_board_offset(offset)
    pose = copy.deepcopy(pose)
    t = list(pose.translation)
    pose.translation = [float(t[0]) + dx, float(t[1]) + dy, float(t[2])]
    rpy = list(pose.rpy_deg)
    pose.rpy_deg = [float(rpy[0]), float(rpy[1]), float(rpy[2]) + dyaw]
    return pose


def perturbations_report(options, solver=None) -> dict:
    """The report's record of a run's perturbations: ``faults`` (the options as given),
    ``board_offset`` (``dx_m``, ``dy_m``, ``dyaw_deg``) and, with a :class:`FaultySolver`,
    ``injected_solver_errors`` and ``injected_solver_delays``."""
    dx, dy, dyaw = (float(x) for x in getattr(options, "board_offset", (0.0, 0.0, 0.0)))
    out = {"faults": [f.text for f in getattr(options, "faults", ())],
           "board_offset": {"dx_m": dx, "dy_m": dy, "dyaw_deg": dyaw}}
    if isinstance(solver, FaultySolver):
        out["injected_solver_errors"] = solver.errors
        out["injected_solver_delays"] = solver.delays
    return out


class FaultySolver:
    """The controller's solver with the ``solver-error`` and ``solver-delay`` faults.

    Each solve (``solve``, or ``sqp.solve`` for the first, cold one when the wrapped solver has
    an ``sqp``) draws uniforms from the wrapper's generator: for each ``solver-delay`` fault,
    with probability RATE it sleeps MS ms first; then with probability ``error_rate`` (the
    ``solver-error`` faults' rates added, at most 1) it raises :class:`InjectedSolverError`
    instead of solving. The generator is seeded from ``seed``
    (independently of the sensor noise); a closed loop builds its own wrapper, so each run
    draws the same stream (:meth:`reset` starts it again). Other attributes are the wrapped
    solver's.

    Args:
        inner: the solver (``solve(problem, guess, state=None)``).
        faults: the run's faults (others than the solver kinds are ignored).
        seed: the run's seed.
    """

    SALT = 0x5F1C  # separates this stream from the other uses of the run's seed

    def __init__(self, inner, faults: Sequence[Fault], seed: int = 0):
        self._inner = inner
        self.error_rate = sum(f.value("RATE") for f in faults if f.kind == "solver-error")
        self.delays_ms = [(f.value("RATE"), f.value("MS")) for f in faults
                          if f.kind == "solver-delay"]
        self.error_rate = min(self.error_rate, 1.0)
        self._seed = int(seed)
        self.reset()
        if hasattr(inner, "sqp"):
            self.sqp = _FaultyEntry(inner.sqp, self)

    def reset(self, seed: int | None = None) -> None:
        """Restarts the random stream (from ``seed`` if given) and the counters."""
        if seed is not None:
            self._seed = int(seed)
        self._rng = np.random.default_rng([self.SALT, self._seed])
        self.calls = self.errors = self.delays = 0

    def inject(self) -> None:
        """One solve's draw: maybe sleep, maybe raise :class:`InjectedSolverError`."""
        u = self._rng.random(1 + len(self.delays_ms))
        self.calls += 1
        for (rate, ms), u_delay in zip(self.delays_ms, u[1:], strict=True):
            if u_delay < rate:
                self.delays += 1
                time.sleep(1e-3 * ms)
        if u[0] < self.error_rate:
            self.errors += 1
            raise InjectedSolverError(f"injected solver error (solve {self.calls}, "
                                      f"rate {self.error_rate:g})")

    def solve(self, *args, **kwargs):
        self.inject()
        return self._inner.solve(*args, **kwargs)

    def __getattr__(self, name):
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self._inner, name)


class _FaultyEntry:
    """A wrapped solver's ``sqp`` whose ``solve`` draws from its :class:`FaultySolver`."""

    def __init__(self, inner, owner: FaultySolver):
        self._inner = inner
        self._owner = owner

    def solve(self, *args, **kwargs):
        self._owner.inject()
        return self._inner.solve(*args, **kwargs)

    def __getattr__(self, name):
        if name.startswith("_"):
            raise AttributeError(name)
        return getattr(self._inner, name)


def wrench_faults(faults: Sequence[Fault]) -> list[Fault]:
    """The faults of ``faults`` that :class:`WrenchFaults` applies."""
    return [f for f in faults if f.kind in WRENCH_KINDS]


def solver_faults(faults: Sequence[Fault]) -> list[Fault]:
    """The faults of ``faults`` that :class:`FaultySolver` applies."""
    return [f for f in faults if f.kind in SOLVER_KINDS]



# Per wrench fault in the discrete state: the start time (NaN: not yet) and the held estimate.
_PER_FAULT = 7


class WrenchFaults(LeafSystem):
    """The wrench faults between the station's ``wrench_estimate`` and its consumers.

    The faults start on the grid ``t_k = k * period`` (the controller's and sequencer's
    updates): a fault starts at the first ``t_k`` at which the ``progress`` input's ``s`` is at
    least its S. A periodic update latches that time (and, for ``ft-stale``, the estimate then)
    into the discrete state; at ``t_k`` itself the output already applies the fault (it checks
    the progress input as the latch does), so every consumer updating at ``t_k`` sees it. A
    fault is active for ``t_0 <= t < t_0 + DURATION`` (``ft-spike``: one period). Several faults
    apply in the order given. All of a run's state is in the Context.

    Inputs: ``wrench_estimate`` (6), ``progress`` (3: s, sdot, sddot). Output:
    ``wrench_estimate`` (6), the estimate with the faults.

    Args:
        faults: the run's faults (others than :data:`WRENCH_KINDS` are ignored).
        period: the grid's step (s), the controller's period.
    """

    def __init__(self, faults: Sequence[Fault], period: float = 0.01):
        super().__init__()
        if not period > 0:
            raise ValueError(f"WrenchFaults: period must be > 0, got {period}")
        self.faults = wrench_faults(faults)
        self.period = float(period)
        self._wrench = self.DeclareVectorInputPort(PORT_WRENCH_ESTIMATE, 6)
        self._progress = self.DeclareVectorInputPort(PORT_PROGRESS, 3)
        x0 = np.zeros(_PER_FAULT * max(len(self.faults), 1))
        x0[::_PER_FAULT] = np.nan
        self.DeclareDiscreteState(x0)
        self.DeclarePeriodicDiscreteUpdateEvent(self.period, 0.0, self._latch)
        self.DeclareVectorOutputPort(PORT_WRENCH_ESTIMATE, BasicVector(6), self._calc)

    def _on_grid(self, t: float) -> bool:
        k = round(t / self.period)
        return abs(t - k * self.period) <= 1e-9 * max(1.0, abs(t))

    def _starts(self, context) -> list[tuple[float, np.ndarray]]:
        """Each fault's (start time or NaN, held estimate), the start at this time included."""
        x = context.get_discrete_state(0).get_value()
        t = context.get_time()
        s = float(self._progress.Eval(context)[0])
        on_grid = self._on_grid(t)
        out = []
        for i, f in enumerate(self.faults):
            t0, held = float(x[_PER_FAULT * i]), x[_PER_FAULT * i + 1:_PER_FAULT * (i + 1)]
            if math.isnan(t0) and on_grid and s >= f.value("S"):
                t0, held = t, np.array(self._wrench.Eval(context))
            out.append((t0, np.array(held)))
        return out

    def _latch(self, context, discrete_state):
        x = discrete_state.get_mutable_vector(0).get_mutable_value()
        for i, (t0, held) in enumerate(self._starts(context)):
            x[_PER_FAULT * i] = t0
            x[_PER_FAULT * i + 1:_PER_FAULT * (i + 1)] = held

    def _calc(self, context, output):
        w = np.array(self._wrench.Eval(context), dtype=float)
        t = context.get_time()
        for f, (t0, held) in zip(self.faults, self._starts(context), strict=True):
            duration = self.period if f.kind == "ft-spike" else f.value("DURATION")
            if math.isnan(t0) or not t0 <= t < t0 + duration - 1e-9 * self.period:
                continue
            if f.kind == "ft-nan":
                w[:] = np.nan
            elif f.kind == "ft-stale":
                w = held.copy()
            else:
                w[:3] += f.value("NEWTONS") * spike_direction(w[:3])
        output.SetFromVector(w)


def spike_direction(force: np.ndarray) -> np.ndarray:
    """The unit direction of an ``ft-spike``: ``f / |f|``, or -z when ``|f|`` is under
    :data:`SPIKE_MIN_FORCE_N` (or not finite)."""
    norm = float(np.linalg.norm(force))
    if not (math.isfinite(norm) and norm >= SPIKE_MIN_FORCE_N):
        return np.array([0.0, 0.0, -1.0])
    return np.asarray(force, dtype=float) / norm
