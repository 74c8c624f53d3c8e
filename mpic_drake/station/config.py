"""The station's configuration: dataclasses loaded from YAML by Drake's ``yaml_load_typed``.

A :class:`StationConfig` says everything that defines a station (docs/architecture.md §3): the
plant's settings, the tool, the board's pose, the start configuration, the low-level controller
and the wrench estimator. :func:`load_station_config` reads one from YAML text or a file and
:func:`validate_station_config` checks its values; both raise ``ValueError`` naming the field.
"""

# No `from __future__ import annotations` here: yaml_load_typed reads the dataclass field types,
# which must be real types rather than strings.
import dataclasses
import typing
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_dump, yaml_load, yaml_load_typed
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.plant import MultibodyPlantConfig

from mpic_drake.robot import panda_params as pp
from mpic_drake.robot.panda_params import Q0_ABOVE_BOARD

# StationConfig tool name -> (model file under models/tools, body name).
TOOLS: dict[str, tuple[str, str]] = {
    "peg": ("tools/peg.sdf", "peg"),
    "rj45": ("tools/rj45_plug.sdf", "rj45_plug"),
    "audio": ("tools/audio_plug.sdf", "audio_plug"),
}
# The low-level controller's modes (mpic_drake.station.pd_controller).
CONTROLLER_MODES = ("position", "teaching")
# What the estimator's wrench_estimate carries (mpic_drake.station.estimator).
ESTIMATOR_KINDS = ("ft_sensor", "momentum_observer")

# Default task-board pose: 0.6 m in front of the base on the table. There the arm works with
# the tool pointing down, and a z <= 0.55 m elbow bound (docs/architecture.md §6) binds over
# the board's features but stays feasible (the arm can swing its elbow lower).
BOARD_TRANSLATION = [0.6, 0.0, 0.0]


def _default_plant_config() -> MultibodyPlantConfig:
    return MultibodyPlantConfig(time_step=1e-3, discrete_contact_approximation="sap",
                                contact_model="point")


@dataclass
class PoseConfig:
    """A pose in world: translation (m) and roll-pitch-yaw (degrees)."""

    translation: list[float] = field(default_factory=lambda: list(BOARD_TRANSLATION))
    rpy_deg: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])

    def to_rigid_transform(self) -> RigidTransform:
        return RigidTransform(RollPitchYaw(np.deg2rad(self.rpy_deg)), self.translation)


@dataclass
class ControllerConfig:
    """The low-level controller (docs/architecture.md §4.3).

    Attributes:
        mode: "position" (PD + gravity on desired_state) or "teaching" (g(q) - D qdot).
        kp, kd: (7,) PD gains; default the authors' gains.
        gravity_compensation: add g(q) (False: the real robot adds it itself).
        teaching_damping: (7,) D of the teaching mode (N m s/rad).
    """

    mode: str = "position"
    kp: list[float] = field(default_factory=lambda: pp.KP.tolist())
    kd: list[float] = field(default_factory=lambda: pp.KD.tolist())
    gravity_compensation: bool = True
    teaching_damping: list[float] = field(
        default_factory=lambda: [2.0, 2.0, 2.0, 2.0, 0.5, 0.5, 0.5])


@dataclass
class EstimatorConfig:
    """Contact-wrench estimation (see :mod:`mpic_drake.station.estimator`).

    Attributes:
        kind: "ft_sensor" or "momentum_observer" (what ``wrench_estimate`` carries).
        cutoff_hz: low-pass cutoff of the F/T estimate.
        noise_std_force, noise_std_torque: simulated F/T noise (N, N m), seeded by random_seed.
        bias: (6,) simulated F/T offset [f, m] in the sensor frame.
        remove_bias: subtract the calibrated ``bias`` again (a tared sensor).
        observer_gain: K_O of the momentum observer (1/s).
        pinv_damping: lambda of the observer's damped pseudo-inverse of J^T.
    """

    kind: str = "ft_sensor"
    cutoff_hz: float = 50.0
    noise_std_force: float = 0.0
    noise_std_torque: float = 0.0
    bias: list[float] = field(default_factory=lambda: [0.0] * 6)
    remove_bias: bool = True
    observer_gain: float = 100.0
    pinv_damping: float = 0.01


@dataclass
class WorldConfig:
    """The simulated world away from its nominal values, unknown to the controller (for
    randomised trials, ``mpic-drake sweep``); every scale is a factor on the nominal value.

    Attributes:
        friction_scale: on the Coulomb friction (static and dynamic) of the tool's, the
            board's and the table's geometries, hence of every contact of the tool with the
            board or the table.
        stiffness_scale: on the board's and the tool's point-contact stiffness (and so on
            their combined stiffness in series); the dissipation stays nominal.
        latch_peak_scale: on the snap-fit socket's insertion force curve (guidance, rise and
            the latch's peak), at the nominal depths; the retention and the seating friction
            stay nominal (:meth:`~mpic_drake.station.snap_fit.SnapFitProfile.scaled`).

    ``mpic_drake.station.build`` applies them to the simulated station only.
    """

    friction_scale: float = 1.0
    stiffness_scale: float = 1.0
    latch_peak_scale: float = 1.0


@dataclass
class StationConfig:
    """Everything that defines a station (docs/architecture.md §3).

    Attributes:
        plant_config: Drake's MultibodyPlantConfig (default 1 ms, SAP, point contact).
        tool: "peg", "rj45" or "audio".
        board_pose: pose of the task board frame (on the table, z up) in world.
        q0: (7,) initial joint configuration (default: above the board's hole, tool down).
        controller: the low-level controller.
        estimator: the wrench estimator.
        visualize: add Meshcat visualisation (a Meshcat is started if none is given).
        random_seed: seed of the sensor noise.
        world: the simulated world's deviations from nominal (friction, stiffness, latch).
    """

    plant_config: MultibodyPlantConfig = field(default_factory=_default_plant_config)
    tool: str = "peg"
    board_pose: PoseConfig = field(default_factory=PoseConfig)
    q0: list[float] = field(default_factory=lambda: list(Q0_ABOVE_BOARD))
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    visualize: bool = False
    random_seed: int = 0
    world: WorldConfig = field(default_factory=WorldConfig)


# ---------------------------------------------------------------------------------------------
# Loading
# ---------------------------------------------------------------------------------------------


def load_station_config(source: str | Path | None = None) -> StationConfig:
    """Loads a StationConfig from YAML text or a YAML file path (None: the defaults).

    Fields not given keep their defaults (``yaml_load_typed(defaults=StationConfig())``).

    Raises:
        ValueError: naming the field (and the file, for a file), for unknown fields, wrong
            types or invalid values.
    """
    if source is None:
        return validate_station_config(StationConfig())
    text = str(source)
    origin = None  # YAML text: the messages name the field; a file adds its path
    if isinstance(source, Path) or ("\n" not in text and text.endswith((".yaml", ".yml"))):
        path = Path(source)
        if not path.exists():
            raise ValueError(f"StationConfig file not found: {path}")
        text, origin = path.read_text(), str(path)
    try:
        return validate_station_config(_load_typed(text))
    except ValueError as e:
        raise ValueError(f"{origin}: {e}" if origin else str(e)) from e


def _load_typed(text: str) -> StationConfig:
    """``yaml_load_typed`` of ``text``; its errors are raised as a ValueError naming the field."""
    if not text.strip():
        return StationConfig()
    try:
        return yaml_load_typed(schema=StationConfig, data=text, defaults=StationConfig())
    except Exception as e:  # Drake raises RuntimeError, TypeError, ValueError, AssertionError
        error = e
    try:
        document = yaml_load(data=text)
    except Exception as e:  # the YAML parser's own error types
        raise ValueError(f"StationConfig is not valid YAML: {e}") from e
    if document is None:  # empty, or only comments: the defaults
        return StationConfig()
    reason = _rejected_field(StationConfig, document, "")
    raise ValueError(f"StationConfig: {reason}") from error


def _rejected_field(schema, data, path: str) -> str:
    """Names the entry of ``data`` (YAML for ``schema``) that ``yaml_load_typed`` rejects.

    Drake's loader rejects unknown fields and wrong types, but its messages name neither a
    nested field's path ("The fields ['mdoe'] were unknown to the schema") nor, for some wrong
    types, the field at all ("'int' object is not iterable"). So each entry is loaded alone
    against its schema; a rejected nested struct is searched the same way.
    """
    where = path or "StationConfig"
    if not isinstance(data, dict):
        return f"'{where}' must be a mapping, got {data!r}"
    types = _field_types(schema)
    for key, value in data.items():
        name = f"{path}.{key}" if path else str(key)
        if key not in types:
            return f"unknown field '{name}' (valid fields of '{where}': {sorted(types)})"
        try:
            yaml_load_typed(schema=schema, data=yaml_dump({key: value}))
        except Exception as e:  # as in _load_typed
            if _is_struct(types[key]):
                return _rejected_field(types[key], value, name)
            return f"field '{name}' = {value!r} is not of type {_type_name(types[key])} ({e})"
    return f"'{where}' was rejected"


def _is_struct(schema) -> bool:
    """A dataclass or a Drake struct bound with ``__fields__`` (as MultibodyPlantConfig)."""
    return dataclasses.is_dataclass(schema) or hasattr(schema, "__fields__")


def _field_types(schema) -> dict:
    if dataclasses.is_dataclass(schema):
        hints = typing.get_type_hints(schema)
        return {f.name: hints[f.name] for f in dataclasses.fields(schema)}
    return {f.name: f.type for f in schema.__fields__}


def _type_name(t) -> str:
    return t.__name__ if isinstance(t, type) else str(t)


# ---------------------------------------------------------------------------------------------
# Validation
# ---------------------------------------------------------------------------------------------


def _check_length(name: str, value, n: int) -> None:
    if len(value) != n:
        raise ValueError(f"StationConfig: field '{name}' must have {n} entries, got {len(value)}")


def validate_station_config(config: StationConfig) -> StationConfig:
    """Checks the values of a StationConfig; raises ValueError naming the field."""
    if config.tool not in TOOLS:
        raise ValueError(f"StationConfig: field 'tool' is '{config.tool}', valid tools: "
                         f"{sorted(TOOLS)}")
    _check_length("q0", config.q0, pp.NUM_JOINTS)
    q0 = np.asarray(config.q0)
    outside = np.flatnonzero((q0 < pp.Q_MIN) | (q0 > pp.Q_MAX))
    if outside.size:
        j = int(outside[0])
        raise ValueError(f"StationConfig: field 'q0' = {config.q0}: joint {j + 1} value {q0[j]} "
                         f"is outside its limits [{pp.Q_MIN[j]}, {pp.Q_MAX[j]}]")
    _check_length("board_pose.translation", config.board_pose.translation, 3)
    _check_length("board_pose.rpy_deg", config.board_pose.rpy_deg, 3)
    c = config.controller
    if c.mode not in CONTROLLER_MODES:
        raise ValueError(f"StationConfig: field 'controller.mode' is '{c.mode}', valid: "
                         f"{list(CONTROLLER_MODES)}")
    for name in ("kp", "kd", "teaching_damping"):
        _check_length(f"controller.{name}", getattr(c, name), pp.NUM_JOINTS)
        if np.any(np.asarray(getattr(c, name)) < 0):
            raise ValueError(f"StationConfig: field 'controller.{name}' must be >= 0")
    e = config.estimator
    if e.kind not in ESTIMATOR_KINDS:
        raise ValueError(f"StationConfig: field 'estimator.kind' is '{e.kind}', valid: "
                         f"{list(ESTIMATOR_KINDS)}")
    _check_length("estimator.bias", e.bias, 6)
    for name in ("cutoff_hz", "observer_gain"):
        if getattr(e, name) <= 0:
            raise ValueError(f"StationConfig: field 'estimator.{name}' must be > 0")
    for name in ("noise_std_force", "noise_std_torque", "pinv_damping"):
        if getattr(e, name) < 0:
            raise ValueError(f"StationConfig: field 'estimator.{name}' must be >= 0")
    for name in ("friction_scale", "stiffness_scale", "latch_peak_scale"):
        value = getattr(config.world, name)
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"StationConfig: field 'world.{name}' must be a finite number > 0, "
                             f"got {value}")
    if config.plant_config.time_step <= 0:
        raise ValueError("StationConfig: field 'plant_config.time_step' must be > 0 "
                         "(a discrete plant)")
    return config
