"""The randomised trials' parameters: what each factor varies, and the seeded draw of a trial.

A trial is drawn from the sweep's seed and its own index only, each factor from a random stream
of its own (``numpy.random.default_rng([SALT, seed, index, factor])``): trial ``k`` of seed
``S`` is the same whatever the number of trials, the order they run in, and the factors that
are switched off (switching one off sets it to nominal and leaves every other value as it was,
so a factor can be isolated).

The factors and their ranges:

=============  ============================================================================
``goal``       the workpiece moved, the task's goal told: x and y uniform in +-10 cm
``board``      the workpiece moved, the controller not told: x, y uniform in +-3 mm, yaw in
               +-2 degrees
``friction``   the tool-board Coulomb friction x 0.5-2 (log-uniform)
``stiffness``  the contact stiffness x 0.5-2 (log-uniform)
``latch``      the snap-fit latch's peak force x 0.7-1.3 (uniform)
``noise``      the F/T noise x 1-3 of :data:`NOMINAL_NOISE_FORCE_N` / ``..._TORQUE_NM``
               (off: none, as the nominal station)
``bias``       an untared F/T offset: each force component uniform in +-0.3 N, each torque
               component in +-0.005 N m (sensor frame), not removed
``demo``       the demonstration's seed (the simulated worker's), uniform in 0..K-1
``faults``     one fault of :mod:`mpic_drake.execution.faults` (off unless asked for)
=============  ============================================================================
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

FACTORS = ("goal", "board", "friction", "stiffness", "latch", "noise", "bias", "demo", "faults")
# The factors a sweep varies unless told otherwise (faults only when asked for).
DEFAULT_FACTORS = tuple(f for f in FACTORS if f != "faults")

GOAL_RANGE_M = 0.10
BOARD_SHIFT_M = 0.003
BOARD_YAW_DEG = 2.0
FRICTION_RANGE = (0.5, 2.0)
STIFFNESS_RANGE = (0.5, 2.0)
LATCH_RANGE = (0.7, 1.3)
NOISE_RANGE = (1.0, 3.0)
BIAS_FORCE_N = 0.3
BIAS_TORQUE_NM = 0.005
# The nominal F/T noise (standard deviation per sample of the 1 kHz reading, before the
# estimator's 50 Hz filter). Assumptions, not measurements: of the order of the resolution ATI
# gives for a Mini45 (1/16 N force, 1/752 N m torque, SI-145-5 calibration, ATI's Mini45
# datasheet), a sensor of the size mounted on Panda flanges.
NOMINAL_NOISE_FORCE_N = 0.06
NOMINAL_NOISE_TORQUE_NM = 0.0015

# The faults a trial may get, with the ranges of their parameters (S: global progress at which
# it starts; the rest as in mpic_drake.execution.faults).
FAULT_RANGES = {
    "ft-nan": {"S": (0.2, 0.9), "DURATION": (0.01, 0.05)},
    "ft-spike": {"S": (0.1, 0.9), "NEWTONS": (50.0, 200.0)},
    "ft-stale": {"S": (0.2, 0.9), "DURATION": (0.02, 0.1)},
    "solver-error": {"RATE": (0.001, 0.01)},
    "solver-delay": {"RATE": (0.005, 0.02), "MS": (5.0, 30.0)},
}

SALT = 0x5EE9  # separates the sweep's streams from the other uses of a seed


@dataclass(frozen=True)
class TrialParams:
    """One randomised trial (nominal values where a factor is off).

    Attributes:
        index: the trial's number in its sweep (from 0).
        seed: the sweep's seed.
        run_seed: the run's own seed (sensor noise, solver faults).
        goal_offset: (3,) m, ``RunOptions.goal_offset`` (z is 0).
        board_offset: (dx m, dy m, dyaw degrees), ``RunOptions.board_offset``.
        friction_scale, stiffness_scale, latch_peak_scale: ``WorldConfig``'s factors.
        noise_scale: factor on the nominal F/T noise (0: none, the station's default).
        bias: (6,) F/T bias [N, N m] in the sensor frame (not removed).
        demo_seed: the simulated worker's seed of the demonstration trained on.
        fault: the ``--fault`` text, or None.
    """

    index: int
    seed: int
    run_seed: int
    goal_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    board_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    friction_scale: float = 1.0
    stiffness_scale: float = 1.0
    latch_peak_scale: float = 1.0
    noise_scale: float = 0.0
    bias: tuple[float, ...] = field(default=(0.0,) * 6)
    demo_seed: int = 0
    fault: str | None = None

    def to_dict(self) -> dict:
        """The parameters as JSON values (tuples as lists)."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict) -> TrialParams:
        """The inverse of :meth:`to_dict`."""
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})

    def factor_values(self) -> dict:
        """The value each factor is binned by in the summary: numbers, or names for
        ``demo_seed`` and ``fault`` (the fault's kind, ``none`` without one)."""
        dx, dy, dyaw = self.board_offset
        return {
            "goal_offset_mm": 1e3 * math.hypot(self.goal_offset[0], self.goal_offset[1]),
            "board_shift_mm": 1e3 * math.hypot(dx, dy),
            "board_yaw_deg": abs(dyaw),
            "friction_scale": self.friction_scale,
            "stiffness_scale": self.stiffness_scale,
            "latch_peak_scale": self.latch_peak_scale,
            "noise_scale": self.noise_scale,
            "bias_force_N": math.sqrt(sum(b * b for b in self.bias[:3])),
            "demo_seed": str(self.demo_seed),
            "fault": self.fault.partition(":")[0] if self.fault else "none",
        }


def parse_factors(text: str) -> tuple[str, ...]:
    """``"goal,board"`` -> ("goal", "board"); ValueError naming the valid factors."""
    names = tuple(w.strip() for w in text.split(",") if w.strip())
    unknown = [n for n in names if n not in FACTORS]
    if unknown:
        raise ValueError(f"unknown factor(s) {', '.join(unknown)}, valid: {', '.join(FACTORS)}")
    return names


def _stream(seed: int, index: int, factor: str) -> np.random.Generator:
    return np.random.default_rng([SALT, int(seed), int(index), FACTORS.index(factor)])


def _log_uniform(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def sample_fault(rng: np.random.Generator) -> str:
    """A random fault's ``--fault`` text (kind uniform over :data:`FAULT_RANGES`)."""
    kinds = list(FAULT_RANGES)
    kind = kinds[int(rng.integers(len(kinds)))]
    words = [f"{rng.uniform(lo, hi):.4g}" for lo, hi in FAULT_RANGES[kind].values()]
    return ":".join([kind, *words])


def sample_trial(seed: int, index: int, factors=DEFAULT_FACTORS,
                 demo_seeds: int = 3) -> TrialParams:
    """Trial ``index`` of the sweep seeded ``seed`` (module docstring).

    Args:
        seed: the sweep's seed.
        index: the trial's number (>= 0).
        factors: the factors varied (names of :data:`FACTORS`); the others stay nominal.
        demo_seeds: the pool of demonstration seeds, 0..demo_seeds-1 (>= 1).

    Returns:
        The :class:`TrialParams`.
    """
    if demo_seeds < 1:
        raise ValueError(f"demo_seeds must be >= 1, got {demo_seeds}")
    on = set(parse_factors(",".join(factors)))
    run_seed = int(np.random.default_rng([SALT, int(seed), int(index), 99]).integers(2**31))
    kw: dict = {}
    if "goal" in on:
        dx, dy = _stream(seed, index, "goal").uniform(-GOAL_RANGE_M, GOAL_RANGE_M, 2)
        kw["goal_offset"] = (float(dx), float(dy), 0.0)
    if "board" in on:
        rng = _stream(seed, index, "board")
        dx, dy = rng.uniform(-BOARD_SHIFT_M, BOARD_SHIFT_M, 2)
        kw["board_offset"] = (float(dx), float(dy),
                              float(rng.uniform(-BOARD_YAW_DEG, BOARD_YAW_DEG)))
    if "friction" in on:
        kw["friction_scale"] = _log_uniform(_stream(seed, index, "friction"), *FRICTION_RANGE)
    if "stiffness" in on:
        kw["stiffness_scale"] = _log_uniform(_stream(seed, index, "stiffness"),
                                             *STIFFNESS_RANGE)
    if "latch" in on:
        kw["latch_peak_scale"] = float(_stream(seed, index, "latch").uniform(*LATCH_RANGE))
    if "noise" in on:
        kw["noise_scale"] = float(_stream(seed, index, "noise").uniform(*NOISE_RANGE))
    if "bias" in on:
        rng = _stream(seed, index, "bias")
        kw["bias"] = tuple(float(x) for x in np.concatenate(
            [rng.uniform(-BIAS_FORCE_N, BIAS_FORCE_N, 3),
             rng.uniform(-BIAS_TORQUE_NM, BIAS_TORQUE_NM, 3)]))
    if "demo" in on:
        kw["demo_seed"] = int(_stream(seed, index, "demo").integers(demo_seeds))
    if "faults" in on:
        kw["fault"] = sample_fault(_stream(seed, index, "faults"))
    return TrialParams(index=int(index), seed=int(seed), run_seed=run_seed, **kw)
