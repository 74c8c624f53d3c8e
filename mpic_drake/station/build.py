"""The simulated work cell: Panda + tool stack + task board, its low-level control and sensing.

:func:`make_station` builds one Drake Diagram named ``station`` (docs/architecture.md §2) from a
:class:`StationConfig` (loaded from YAML with ``yaml_load_typed``, :func:`load_station_config`):

* a discrete MultibodyPlant (1 ms, SAP, point contact) with the Panda welded at the world origin
  on a table (top at z = 0), the tool stack welded to the flange ``panda_link8`` (handle ->
  F/T sensor -> tool, the sensor-tool weld being the measured joint), and the task board welded
  at ``board_pose``; the contact properties (stiffness, SAP relaxation time, friction) are the
  models' own, written by ``models/sdf_writer.py`` (its comments give the reasons);
* :class:`~mpic_drake.station.pd_controller.PdGravityController` (1 kHz) on a separate controller plant;
* :class:`~mpic_drake.station.estimator.ContactForceEstimator` (F/T sensor or momentum observer);
* :class:`~mpic_drake.station.snap_fit.SnapFitSocket` for the connector that fits the tool;
* Meshcat visualisation when asked.

Exported ports (names are the contract with the controller, teacher and task code):

=========================  ======  ==========================================================
input ``desired_state``     14     q_d, qdot_d for the PD (ignored in teaching mode)
input ``applied_spatial_force``    list[ExternallyAppliedSpatialForce], optional
output ``robot_state``      14     q, v
output ``wrench_estimate``   6     selected estimate, docs/architecture.md §3 (robot on environment, TCP,
                                   world axes; pressing down reads f_z < 0)
output ``ft_wrench``         6     filtered F/T estimate, same convention
output ``tcp_pose``          7     [x, y, z, qw, qx, qy, qz] of the TCP in world
output ``elbow_position``    3     origin of panda_link4 in world
output ``commanded_torque``  7     the PD's torques
output ``contact_results``         the plant's ContactResults
output ``query_object``            the scene graph's QueryObject
output ``insertion_depth``   1     depth of the TCP below its feature's entrance (0 outside)
output ``snap_force``        2     the socket's [F (N), d (m)]: F along the socket's outward axis
                                   (> 0 pushes the plug out, < 0 the latch holds it; 0: peg)
output ``snap_latched``      1     1 while the socket's latch holds the plug, else 0
=========================  ======  ==========================================================
"""

# No `from __future__ import annotations` here: yaml_load_typed reads the dataclass field types,
# which must be real types rather than strings.
import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.common.yaml import yaml_load, yaml_load_typed
from pydrake.geometry import SceneGraph
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import (
    AddMultibodyPlant,
    ExternallyAppliedSpatialForce,
    MultibodyPlant,
    MultibodyPlantConfig,
)
from pydrake.multibody.tree import WeldJoint
from pydrake.systems.framework import Diagram, DiagramBuilder, LeafSystem
from pydrake.systems.primitives import ConstantVectorSource

from mpic_drake.messages import (
    PORT_DESIRED_STATE,
    PORT_ELBOW_POSITION,
    PORT_ROBOT_STATE,
    PORT_TCP_POSE,
    PORT_WRENCH_ESTIMATE,
)
from mpic_drake.robot import panda_params as pp
from mpic_drake.robot.kinematics import PandaKinematics
from mpic_drake.robot.panda_params import Q0_ABOVE_BOARD
from mpic_drake.station.estimator import KINDS as ESTIMATOR_KINDS
from mpic_drake.station.estimator import PORT_FT_WRENCH, ContactForceEstimator
from mpic_drake.station.pd_controller import MODES as CONTROLLER_MODES
from mpic_drake.station.pd_controller import PORT_COMMANDED_TORQUE, PdGravityController
from mpic_drake.station.resources import package_url, register_package
from mpic_drake.station.snap_fit import FEATURES, TOOL_FEATURE, SnapFitSocket, entrance_in_board
from mpic_drake.station.snap_fit import insertion_depth as _insertion_depth

# Exported port names not in interfaces.py.
PORT_APPLIED_SPATIAL_FORCE = "applied_spatial_force"
PORT_CONTACT_RESULTS = "contact_results"
PORT_QUERY_OBJECT = "query_object"
PORT_INSERTION_DEPTH = "insertion_depth"
PORT_SNAP_FORCE = "snap_force"  # [F (N) out of the socket, d (m)] of the SnapFitSocket
PORT_SNAP_LATCHED = "snap_latched"  # 1 while the socket's latch holds the plug

# StationConfig tool name -> (model file under models/tools, body name).
TOOLS: dict[str, tuple[str, str]] = {
    "peg": ("tools/peg.sdf", "peg"),
    "rj45": ("tools/rj45_plug.sdf", "rj45_plug"),
    "audio": ("tools/audio_plug.sdf", "audio_plug"),
}
SENSOR_JOINT_NAME = "ft_sensor_weld"
FLANGE_FRAME = "panda_link8"
ELBOW_BODY = "panda_link4"

# Default task-board pose: 0.6 m in front of the base on the table. There the arm works with
# the tool pointing down; the IK solutions nearest Q_HOME put the elbow (panda_link4) at
# z = 0.57-0.60 m over the board's features, and the arm's redundancy (swinging the elbow
# sideways) can bring it down to 0.29 m at the same TCP poses, so a z <= 0.55 m elbow bound
# (docs/architecture.md §6) binds but stays feasible.
BOARD_TRANSLATION = [0.6, 0.0, 0.0]


# ---------------------------------------------------------------------------------------------
# StationConfig
# ---------------------------------------------------------------------------------------------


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
        bias: (6,) simulated F/T offset [f, m] in the sensor frame, removed by calibration.
        observer_gain: K_O of the momentum observer (1/s).
    """

    kind: str = "ft_sensor"
    cutoff_hz: float = 50.0
    noise_std_force: float = 0.0
    noise_std_torque: float = 0.0
    bias: list[float] = field(default_factory=lambda: [0.0] * 6)
    observer_gain: float = 100.0


@dataclass
class StationConfig:
    """Everything that defines a station (docs/architecture.md §3: dataclasses loaded by yaml_load_typed).

    Attributes:
        plant_config: Drake's MultibodyPlantConfig (default 1 ms, SAP, point contact).
        tool: "peg", "rj45" or "audio".
        board_pose: pose of the task board frame (on the table, z up) in world.
        q0: (7,) initial joint configuration (default: above the board's hole, tool down).
        controller: the low-level controller.
        estimator: the wrench estimator.
        visualize: add Meshcat visualisation (a Meshcat is started if none is given).
        random_seed: seed of the sensor noise.
    """

    plant_config: MultibodyPlantConfig = field(default_factory=_default_plant_config)
    tool: str = "peg"
    board_pose: PoseConfig = field(default_factory=PoseConfig)
    q0: list[float] = field(default_factory=lambda: list(Q0_ABOVE_BOARD))
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    estimator: EstimatorConfig = field(default_factory=EstimatorConfig)
    visualize: bool = False
    random_seed: int = 0


def _check_yaml_tree(data: Any, schema, path: str) -> None:
    """Names the offending field for unknown fields and wrong types before yaml_load_typed."""
    if not isinstance(data, dict):
        raise ValueError(f"StationConfig: '{path or 'scenario'}' must be a mapping, got {data!r}")
    if not dataclasses.is_dataclass(schema):
        return
    fields = {f.name: f for f in dataclasses.fields(schema)}
    defaults = schema()
    for key, value in data.items():
        name = f"{path}.{key}" if path else str(key)
        if key not in fields:
            raise ValueError(f"StationConfig: unknown field '{name}' (valid fields of "
                             f"'{path or 'scenario'}': {sorted(fields)})")
        default = getattr(defaults, key)
        if dataclasses.is_dataclass(default):
            _check_yaml_tree(value, type(default), name)
        elif isinstance(default, MultibodyPlantConfig):
            try:
                yaml_load_typed(schema=MultibodyPlantConfig, data=_dump(value))
            except Exception as e:  # Drake raises RuntimeError/TypeError/ValueError
                raise ValueError(f"StationConfig: field '{name}': {e}") from e
        elif isinstance(default, bool):
            if not isinstance(value, bool):
                raise ValueError(f"StationConfig: field '{name}' must be true/false, got {value!r}")
        elif isinstance(default, int):
            if isinstance(value, bool) or not isinstance(value, int):
                raise ValueError(f"StationConfig: field '{name}' must be an integer, got {value!r}")
        elif isinstance(default, float):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"StationConfig: field '{name}' must be a number, got {value!r}")
        elif isinstance(default, str):
            if not isinstance(value, str):
                raise ValueError(f"StationConfig: field '{name}' must be a string, got {value!r}")
        elif isinstance(default, list):
            if not isinstance(value, list) or not all(
                    isinstance(v, (int, float)) and not isinstance(v, bool) for v in value):
                raise ValueError(f"StationConfig: field '{name}' must be a list of numbers, "
                                 f"got {value!r}")


def _dump(value) -> str:
    from pydrake.common.yaml import yaml_dump
    return yaml_dump(value)


def _check_length(name: str, value, n: int) -> None:
    if len(value) != n:
        raise ValueError(f"StationConfig: field '{name}' must have {n} entries, got {len(value)}")


def validate_station_config(scenario: StationConfig) -> StationConfig:
    """Checks the values of a StationConfig; raises ValueError naming the field."""
    if scenario.tool not in TOOLS:
        raise ValueError(f"StationConfig: field 'tool' is '{scenario.tool}', valid tools: "
                         f"{sorted(TOOLS)}")
    _check_length("q0", scenario.q0, pp.NUM_JOINTS)
    q0 = np.asarray(scenario.q0)
    outside = np.flatnonzero((q0 < pp.Q_MIN) | (q0 > pp.Q_MAX))
    if outside.size:
        j = int(outside[0])
        raise ValueError(f"StationConfig: field 'q0' = {scenario.q0}: joint {j + 1} value {q0[j]} "
                         f"is outside its limits [{pp.Q_MIN[j]}, {pp.Q_MAX[j]}]")
    _check_length("board_pose.translation", scenario.board_pose.translation, 3)
    _check_length("board_pose.rpy_deg", scenario.board_pose.rpy_deg, 3)
    c = scenario.controller
    if c.mode not in CONTROLLER_MODES:
        raise ValueError(f"StationConfig: field 'controller.mode' is '{c.mode}', valid: "
                         f"{list(CONTROLLER_MODES)}")
    for name in ("kp", "kd", "teaching_damping"):
        _check_length(f"controller.{name}", getattr(c, name), pp.NUM_JOINTS)
        if np.any(np.asarray(getattr(c, name)) < 0):
            raise ValueError(f"StationConfig: field 'controller.{name}' must be >= 0")
    e = scenario.estimator
    if e.kind not in ESTIMATOR_KINDS:
        raise ValueError(f"StationConfig: field 'estimator.kind' is '{e.kind}', valid: "
                         f"{list(ESTIMATOR_KINDS)}")
    _check_length("estimator.bias", e.bias, 6)
    for name in ("cutoff_hz", "observer_gain"):
        if getattr(e, name) <= 0:
            raise ValueError(f"StationConfig: field 'estimator.{name}' must be > 0")
    for name in ("noise_std_force", "noise_std_torque"):
        if getattr(e, name) < 0:
            raise ValueError(f"StationConfig: field 'estimator.{name}' must be >= 0")
    if scenario.plant_config.time_step <= 0:
        raise ValueError("StationConfig: field 'plant_config.time_step' must be > 0 (discrete plant)")
    return scenario


def load_station_config(source: str | Path | None = None) -> StationConfig:
    """Loads a StationConfig from YAML text or a YAML file path (None: the defaults).

    Raises:
        ValueError: naming the field, for unknown fields, wrong types or invalid values.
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
    prefix = f"{origin}: " if origin else ""
    try:
        data = yaml_load(data=text) if text.strip() else {}
    except Exception as e:  # the YAML parser's own error types
        raise ValueError(f"{prefix}StationConfig is not valid YAML: {e}") from e
    data = data or {}
    try:
        _check_yaml_tree(data, StationConfig, "")
        scenario = yaml_load_typed(schema=StationConfig, data=text) if data else StationConfig()
        return validate_station_config(scenario)
    except ValueError as e:
        raise ValueError(f"{prefix}{e}") from e
    except Exception as e:  # yaml_load_typed raises RuntimeError / TypeError
        raise ValueError(f"{prefix}StationConfig: {e}") from e


# ---------------------------------------------------------------------------------------------
# Models
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class ArmModels:
    """Model instances and key elements of the arm + tool stack in one plant."""

    panda: Any
    tool_stack: Any
    tool: Any
    tool_body: Any
    tcp_frame: Any
    sensor_joint: Any


def add_arm_and_tool(plant: MultibodyPlant, tool: str) -> ArmModels:
    """Adds the Panda (welded at the world origin), the tool stack and a tool to ``plant``.

    Args:
        plant: an unfinalized MultibodyPlant (registered with a SceneGraph or not).
        tool: a StationConfig tool name ("peg", "rj45", "audio").

    Returns:
        The model instances, the tool body, its TCP frame and the sensor weld joint.
    """
    if tool not in TOOLS:
        raise ValueError(f"unknown tool '{tool}', valid tools: {sorted(TOOLS)}")
    parser = Parser(plant)
    register_package(parser.package_map())
    (panda,) = parser.AddModels(url=package_url("panda/panda.urdf"))
    (stack,) = parser.AddModels(url=package_url("tools/tool_stack.sdf"))
    file, body_name = TOOLS[tool]
    (tool_instance,) = parser.AddModels(url=package_url(file))
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("panda_link0", panda))
    plant.WeldFrames(plant.GetFrameByName(FLANGE_FRAME, panda),
                     plant.GetFrameByName("handle", stack))
    tool_body = plant.GetBodyByName(body_name, tool_instance)
    joint = plant.AddJoint(WeldJoint(SENSOR_JOINT_NAME,
                                     plant.GetFrameByName("tool_mount", stack),
                                     tool_body.body_frame(), RigidTransform()))
    return ArmModels(panda=panda, tool_stack=stack, tool=tool_instance, tool_body=tool_body,
                     tcp_frame=plant.GetFrameByName("tcp", tool_instance), sensor_joint=joint)


def make_controller_plant(tool: str) -> tuple[MultibodyPlant, ArmModels]:
    """A finalized plant of the arm + tool stack + tool only, for model-based control."""
    plant = MultibodyPlant(0.0)
    models = add_arm_and_tool(plant, tool)
    plant.Finalize()
    return plant, models


# ---------------------------------------------------------------------------------------------
# Helper systems
# ---------------------------------------------------------------------------------------------


class AppliedForceCombiner(LeafSystem):
    """Concatenates lists of ExternallyAppliedSpatialForce; inputs without a value are skipped,
    so every input is optional.

    Args:
        num_inputs: number of list-valued input ports ``forces_0`` ... ``forces_{n-1}``.
    """

    def __init__(self, num_inputs: int):
        super().__init__()
        model = AbstractValue.Make([ExternallyAppliedSpatialForce()])
        self._inputs = [self.DeclareAbstractInputPort(f"forces_{i}", model)
                        for i in range(num_inputs)]
        self.DeclareAbstractOutputPort(
            "forces", lambda: AbstractValue.Make([ExternallyAppliedSpatialForce()]),
            self._calc)

    def _calc(self, context, output):
        forces = []
        for port in self._inputs:
            if port.HasValue(context):
                forces.extend(port.Eval(context))
        output.set_value(forces)


class StationSensors(LeafSystem):
    """Kinematic outputs of the station from the plant's body poses.

    Input ports:
        body_poses: list of RigidTransform (plant).
    Output ports:
        tcp_pose: (7,) [x, y, z, qw, qx, qy, qz] of the TCP in world.
        elbow_position: (3,) origin of panda_link4 in world.
        insertion_depth: (1,) depth of the TCP below its feature's entrance (0 outside).
    """

    def __init__(self, tool_body, X_BT: RigidTransform, elbow_body, X_WE: RigidTransform,
                 opening: tuple):
        super().__init__()
        self._tool_index = tool_body.index()
        self._elbow_index = elbow_body.index()
        self._X_BT = RigidTransform(X_BT)
        self._X_WE = RigidTransform(X_WE)
        self._opening = tuple(opening)
        self._poses = self.DeclareAbstractInputPort("body_poses",
                                                    AbstractValue.Make([RigidTransform()]))
        self.DeclareVectorOutputPort(PORT_TCP_POSE, 7, self._calc_tcp)
        self.DeclareVectorOutputPort(PORT_ELBOW_POSITION, 3, self._calc_elbow)
        self.DeclareVectorOutputPort(PORT_INSERTION_DEPTH, 1, self._calc_depth)

    def _X_WT(self, context) -> RigidTransform:
        return self._poses.Eval(context)[self._tool_index] @ self._X_BT

    def _calc_tcp(self, context, output):
        X = self._X_WT(context)
        output.SetFromVector(np.concatenate([X.translation(),
                                             X.rotation().ToQuaternion().wxyz()]))

    def _calc_elbow(self, context, output):
        output.SetFromVector(self._poses.Eval(context)[self._elbow_index].translation())

    def _calc_depth(self, context, output):
        p = self._X_WT(context).translation()
        output.SetFromVector([_insertion_depth(self._X_WE, self._opening, p)])


# ---------------------------------------------------------------------------------------------
# Station
# ---------------------------------------------------------------------------------------------


def _is_context_of(system, context) -> bool:
    """Whether ``context`` was created for ``system`` (Drake's ValidateContext, as a bool)."""
    try:
        system.ValidateContext(context)
    except RuntimeError:
        return False
    return True


@dataclass
class Station:
    """A built station: the diagram and what model-based code needs to talk to it.

    Attributes:
        diagram: the Diagram named "station" with the exported ports of the module docstring.
        plant: the simulation plant (do not use its context for control).
        scene_graph: the SceneGraph.
        controller_plant: a separate finalized plant of arm + tool stack + tool.
        meshcat: the Meshcat instance, or None.
        X_FT: (4, 4) pose of the TCP in the flange frame panda_link8.
        config: the StationConfig it was built from.
        X_WB: (4, 4) pose of the task board frame in world.
        models: the model instances of the arm, tool stack and tool in ``plant``.
        board: the task board's model instance.
    """

    diagram: Diagram
    plant: MultibodyPlant
    scene_graph: SceneGraph
    controller_plant: MultibodyPlant
    meshcat: Any
    X_FT: np.ndarray
    config: StationConfig
    X_WB: np.ndarray
    models: ArmModels
    board: Any

    def kinematics(self) -> PandaKinematics:
        """The numpy DH kinematics of this arm with its TCP."""
        return PandaKinematics(self.X_FT)

    def feature_pose(self, name: str) -> RigidTransform:
        """Entrance frame of a board feature ("hole", "rj45", "audio") in world: the centre of
        the opening on the board's top surface, z up (out of the socket), x and y along the
        board's. A tool enters aligned when its TCP frame is ``X_WE @ RotX(pi)`` (tool z down,
        its x along the opening's x)."""
        if name not in FEATURES:
            raise ValueError(f"unknown board feature '{name}', valid: {sorted(FEATURES)}")
        return RigidTransform(self.X_WB) @ entrance_in_board(FEATURES[name])

    @property
    def feature(self) -> str:
        """The board feature that fits this station's tool."""
        return TOOL_FEATURE[self.config.tool]

    def set_initial_state(self, context, q=None, v=None) -> None:
        """Sets the arm's configuration (default scenario.q0) and velocity (default 0).

        Args:
            context: a context of the station diagram (root or embedded), of the plant, or the
                root context of a diagram that contains the station.
            q, v: (7,) joint positions and velocities.
        """
        q = np.asarray(self.config.q0 if q is None else q, dtype=float)
        v = np.zeros(pp.NUM_JOINTS) if v is None else np.asarray(v, dtype=float)
        plant_context = self.plant_context(context)
        self.plant.SetPositions(plant_context, self.models.panda, q)
        self.plant.SetVelocities(plant_context, self.models.panda, v)

    def plant_context(self, context):
        """The plant's (mutable) context inside ``context``: a context of the plant itself, of
        the station diagram (root or embedded), or the root context of an enclosing diagram."""
        if _is_context_of(self.plant, context):
            return context
        if _is_context_of(self.diagram, context):
            return self.diagram.GetMutableSubsystemContext(self.plant, context)
        return self.plant.GetMyMutableContextFromRoot(context)

    def port(self, name: str):
        """The diagram's exported input or output port called ``name``."""
        if self.diagram.HasInputPort(name):
            return self.diagram.GetInputPort(name)
        return self.diagram.GetOutputPort(name)


def make_station(scenario: StationConfig | str | None = None, meshcat=None) -> Station:
    """Builds the station Diagram from a StationConfig (or YAML text / path).

    Args:
        scenario: a StationConfig, YAML text or a YAML path (None: defaults).
        meshcat: a Meshcat to draw into; if None and ``scenario.visualize``, one is started.

    Returns:
        The Station.
    """
    # load_station_config validates what it loads; a StationConfig object is validated here.
    scenario = (validate_station_config(scenario) if isinstance(scenario, StationConfig)
                else load_station_config(scenario))
    builder = DiagramBuilder()
    plant, scene_graph = AddMultibodyPlant(scenario.plant_config, builder)
    models = add_arm_and_tool(plant, scenario.tool)
    parser = Parser(plant)
    register_package(parser.package_map())
    (board,) = parser.AddModels(url=package_url("task_board/task_board.sdf"))
    (table,) = parser.AddModels(url=package_url("task_board/table.sdf"))
    X_WB = scenario.board_pose.to_rigid_transform()
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("task_board", board), X_WB)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("table", table))
    plant.Finalize()
    plant.SetDefaultPositions(models.panda, np.asarray(scenario.q0, dtype=float))

    controller_plant, _ = make_controller_plant(scenario.tool)
    ctrl = scenario.controller
    pd = builder.AddNamedSystem("pd_controller", PdGravityController(
        controller_plant, mode=ctrl.mode, kp=ctrl.kp, kd=ctrl.kd,
        gravity_compensation=ctrl.gravity_compensation, teaching_damping=ctrl.teaching_damping))
    builder.Connect(plant.get_state_output_port(models.panda), pd.GetInputPort(PORT_ROBOT_STATE))
    builder.Connect(pd.GetOutputPort(PORT_COMMANDED_TORQUE),
                    plant.get_actuation_input_port(models.panda))
    builder.ExportInput(pd.GetInputPort(PORT_DESIRED_STATE), PORT_DESIRED_STATE)

    tool_name = TOOLS[scenario.tool][1]
    est = scenario.estimator
    estimator = builder.AddNamedSystem("estimator", ContactForceEstimator(
        controller_plant, models.sensor_joint.index(), tool_body_name=tool_name,
        kind=est.kind, time_step=scenario.plant_config.time_step, cutoff_hz=est.cutoff_hz,
        noise_std=(est.noise_std_force, est.noise_std_torque), bias=est.bias,
        observer_gain=est.observer_gain, seed=scenario.random_seed))
    builder.Connect(plant.get_state_output_port(models.panda),
                    estimator.GetInputPort(PORT_ROBOT_STATE))
    builder.Connect(pd.GetOutputPort(PORT_COMMANDED_TORQUE),
                    estimator.GetInputPort("commanded_torque"))
    builder.Connect(plant.get_reaction_forces_output_port(),
                    estimator.GetInputPort("reaction_forces"))

    feature = FEATURES[TOOL_FEATURE[scenario.tool]]
    X_WE = X_WB @ entrance_in_board(feature)
    X_BT = models.tcp_frame.GetFixedPoseInBodyFrame()
    combiner = builder.AddNamedSystem("applied_force_combiner", AppliedForceCombiner(2))
    builder.ExportInput(combiner.GetInputPort("forces_0"), PORT_APPLIED_SPATIAL_FORCE)
    if feature.profile is not None:
        snap = builder.AddNamedSystem(f"snap_fit_{feature.name}", SnapFitSocket(
            models.tool_body, X_BT, X_WE, feature.opening, feature.profile,
            time_step=scenario.plant_config.time_step))
        builder.Connect(plant.get_body_poses_output_port(), snap.GetInputPort("body_poses"))
        builder.Connect(plant.get_body_spatial_velocities_output_port(),
                        snap.GetInputPort("body_spatial_velocities"))
        builder.Connect(snap.GetOutputPort("spatial_forces"), combiner.GetInputPort("forces_1"))
        snap_force, snap_latched = snap.GetOutputPort(PORT_SNAP_FORCE), snap.GetOutputPort(
            PORT_SNAP_LATCHED)
    else:  # a plain hole: no latch, the same ports read zero
        snap_force = builder.AddNamedSystem(
            "snap_fit_none", ConstantVectorSource(np.zeros(2))).get_output_port()
        snap_latched = builder.AddNamedSystem(
            "snap_latched_none", ConstantVectorSource(np.zeros(1))).get_output_port()
    builder.ExportOutput(snap_force, PORT_SNAP_FORCE)
    builder.ExportOutput(snap_latched, PORT_SNAP_LATCHED)
    builder.Connect(combiner.GetOutputPort("forces"), plant.get_applied_spatial_force_input_port())

    sensors = builder.AddNamedSystem("station_sensors", StationSensors(
        models.tool_body, X_BT, plant.GetBodyByName(ELBOW_BODY, models.panda), X_WE,
        feature.opening))
    builder.Connect(plant.get_body_poses_output_port(), sensors.GetInputPort("body_poses"))

    builder.ExportOutput(plant.get_state_output_port(models.panda), PORT_ROBOT_STATE)
    builder.ExportOutput(estimator.GetOutputPort(PORT_WRENCH_ESTIMATE), PORT_WRENCH_ESTIMATE)
    builder.ExportOutput(estimator.GetOutputPort(PORT_FT_WRENCH), PORT_FT_WRENCH)
    builder.ExportOutput(sensors.GetOutputPort(PORT_TCP_POSE), PORT_TCP_POSE)
    builder.ExportOutput(sensors.GetOutputPort(PORT_ELBOW_POSITION), PORT_ELBOW_POSITION)
    builder.ExportOutput(sensors.GetOutputPort(PORT_INSERTION_DEPTH), PORT_INSERTION_DEPTH)
    builder.ExportOutput(pd.GetOutputPort(PORT_COMMANDED_TORQUE), PORT_COMMANDED_TORQUE)
    builder.ExportOutput(plant.get_contact_results_output_port(), PORT_CONTACT_RESULTS)
    builder.ExportOutput(scene_graph.get_query_output_port(), PORT_QUERY_OBJECT)

    if meshcat is None and scenario.visualize:
        from mpic_drake.station.visualization import start_meshcat
        meshcat = start_meshcat()
    if meshcat is not None:
        from mpic_drake.station.visualization import add_visualization
        add_visualization(builder, meshcat)

    diagram = builder.Build()
    diagram.set_name("station")
    # The TCP in the flange: the welded chain flange -> handle -> sensor -> tool.
    ctx = controller_plant.CreateDefaultContext()
    X_FT = controller_plant.CalcRelativeTransform(
        ctx, controller_plant.GetFrameByName(FLANGE_FRAME),
        controller_plant.GetFrameByName("tcp")).GetAsMatrix4()
    return Station(diagram=diagram, plant=plant, scene_graph=scene_graph,
                   controller_plant=controller_plant, meshcat=meshcat, X_FT=X_FT,
                   config=scenario, X_WB=X_WB.GetAsMatrix4(), models=models, board=board)


