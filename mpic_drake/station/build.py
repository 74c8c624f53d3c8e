"""The simulated work cell: Panda + tool stack + task board, its low-level control and sensing.

:func:`make_station` builds one Drake Diagram named ``station`` (docs/architecture.md §2) from a
:class:`~mpic_drake.station.config.StationConfig`:

* a discrete MultibodyPlant (1 ms, SAP, point contact) with the Panda welded at the world origin
  on a table (top at z = 0), the tool stack welded to the flange ``panda_link8`` (handle ->
  F/T sensor -> tool, the sensor-tool weld being the measured joint), and the task board welded
  at ``board_pose``; the contact properties (stiffness, SAP relaxation time, friction) are the
  models' own, written by ``models/sdf_writer.py`` (its comments give the reasons), scaled at
  build time by ``config.world`` (:class:`~mpic_drake.station.config.WorldConfig`, below);
* :class:`~mpic_drake.station.pd_controller.PdGravityController` (1 kHz) on a separate
  controller plant;
* :class:`~mpic_drake.station.estimator.ContactForceEstimator` (F/T sensor or momentum
  observer);
* :class:`~mpic_drake.station.snap_fit.SnapFitSocket` for the connector that fits the tool;
* :class:`~mpic_drake.station.sensors.StationSensors` and Meshcat visualisation when asked.

The world's deviations from nominal (``config.world``, unknown to the controller, which keeps
the nominal models) are applied here, without touching the model files:

* ``friction_scale`` multiplies the Coulomb friction (static and dynamic) of every collision
  geometry of the tool, the task board and the table. Drake combines the friction of two
  geometries as ``mu = 2 mu_A mu_B / (mu_A + mu_B)`` (its documentation of
  ``CalcContactFrictionFromSurfaceProperties``), so the combined friction of the tool on the
  board or the table scales by the same factor (a pair with one unscaled side, e.g. an arm link
  on the board, changes by less).
* ``stiffness_scale`` multiplies the point-contact stiffness of every collision geometry of the
  tool and the board. Drake combines two point-contact stiffnesses in series, ``k = k_A k_B /
  (k_A + k_B)`` (its documentation of MultibodyPlant's compliant point contact), so the
  combined stiffness of the tool on the board scales by the same factor; the SAP relaxation
  time (and the Hunt-Crossley dissipation) stay nominal, so the contact's damping ``k tau_d``
  scales with its stiffness.
* ``latch_peak_scale`` multiplies the connector socket's insertion force curve
  (:meth:`~mpic_drake.station.snap_fit.SnapFitProfile.scaled`); depths, hard stop, retention
  and seating friction stay nominal.

A scale of 1 leaves its properties untouched: the default station is the nominal one, bit for
bit.

Exported ports (names are the contract with the controller, teacher and task code):

=========================  ======  ==========================================================
input ``desired_state``     14     q_d, qdot_d for the PD (ignored in teaching mode)
input ``applied_spatial_force``    list[ExternallyAppliedSpatialForce], optional
output ``robot_state``      14     q, v
output ``wrench_estimate``   6     selected estimate, docs/architecture.md §3 (robot on
                                   environment, TCP, world axes; pressing down reads f_z < 0)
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
output ``true_contact_wrench``  6  the tool's true wrench on the environment, from the plant's
                                   contacts and the socket's force (simulation's ground truth;
                                   same convention as ``wrench_estimate``, unfiltered)
output ``external_torque``   7     the momentum observer's residual (joint torques on the
                                   robot, Drake's sign; zero unless the observer runs)
=========================  ======  ==========================================================
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from pydrake.geometry import ProximityProperties, RoleAssign, SceneGraph
from pydrake.math import RigidTransform
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import AddMultibodyPlant, CoulombFriction, MultibodyPlant
from pydrake.multibody.tree import WeldJoint
from pydrake.systems.framework import Diagram, DiagramBuilder, OutputPort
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
from mpic_drake.station.board import FEATURES, TOOL_FEATURE, BoardFeature, entrance_in_board
from mpic_drake.station.config import (
    TOOLS,
    StationConfig,
    WorldConfig,
    load_station_config,
    validate_station_config,
)
from mpic_drake.station.estimator import (
    PORT_EXTERNAL_TORQUE,
    PORT_FT_WRENCH,
    ContactForceEstimator,
)
from mpic_drake.station.pd_controller import PORT_COMMANDED_TORQUE, PdGravityController
from mpic_drake.station.resources import package_url, register_package
from mpic_drake.station.sensors import (
    PORT_INSERTION_DEPTH,
    PORT_TRUE_CONTACT_WRENCH,
    AppliedForceCombiner,
    StationSensors,
    TrueContactWrench,
)
from mpic_drake.station.snap_fit import SnapFitSocket

# Exported port names not in messages.py.
PORT_APPLIED_SPATIAL_FORCE = "applied_spatial_force"
PORT_CONTACT_RESULTS = "contact_results"
PORT_QUERY_OBJECT = "query_object"
PORT_SNAP_FORCE = "snap_force"  # [F (N) out of the socket, d (m)] of the SnapFitSocket
PORT_SNAP_LATCHED = "snap_latched"  # 1 while the socket's latch holds the plug

SENSOR_JOINT_NAME = "ft_sensor_weld"
FLANGE_FRAME = "panda_link8"
ELBOW_BODY = "panda_link4"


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
        """Sets the arm's configuration (default config.q0) and velocity (default 0).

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


def make_station(config: StationConfig | str | None = None, meshcat=None) -> Station:
    """Builds the station Diagram from a StationConfig (or YAML text / path).

    Args:
        config: a StationConfig, YAML text or a YAML path (None: defaults).
        meshcat: a Meshcat to draw into; if None and ``config.visualize``, one is started.

    Returns:
        The Station.
    """
    # load_station_config validates what it loads; a StationConfig object is validated here.
    config = (validate_station_config(config) if isinstance(config, StationConfig)
              else load_station_config(config))
    builder = DiagramBuilder()
    plant, scene_graph, models, board, X_WB = _add_plant(builder, config)
    controller_plant, _ = make_controller_plant(config.tool)
    pd = _add_controller(builder, plant, models, controller_plant, config)
    estimator = _add_estimator(builder, plant, models, pd, controller_plant, config)
    feature = FEATURES[TOOL_FEATURE[config.tool]]
    X_WE = X_WB @ entrance_in_board(feature)
    X_BT = models.tcp_frame.GetFixedPoseInBodyFrame()
    snap_force, snap_latched, socket_forces = _add_applied_forces(
        builder, plant, models, feature, X_WE, X_BT, config.plant_config.time_step,
        config.world.latch_peak_scale)
    sensors = builder.AddNamedSystem("station_sensors", StationSensors(
        models.tool_body, X_BT, plant.GetBodyByName(ELBOW_BODY, models.panda), X_WE,
        feature.opening))
    builder.Connect(plant.get_body_poses_output_port(), sensors.GetInputPort("body_poses"))
    true_wrench = _add_true_contact_wrench(builder, plant, models, X_BT, socket_forces)

    outputs = {  # in this order: the diagram's output port indices
        PORT_SNAP_FORCE: snap_force,
        PORT_SNAP_LATCHED: snap_latched,
        PORT_ROBOT_STATE: plant.get_state_output_port(models.panda),
        PORT_WRENCH_ESTIMATE: estimator.GetOutputPort(PORT_WRENCH_ESTIMATE),
        PORT_FT_WRENCH: estimator.GetOutputPort(PORT_FT_WRENCH),
        PORT_TCP_POSE: sensors.GetOutputPort(PORT_TCP_POSE),
        PORT_ELBOW_POSITION: sensors.GetOutputPort(PORT_ELBOW_POSITION),
        PORT_INSERTION_DEPTH: sensors.GetOutputPort(PORT_INSERTION_DEPTH),
        PORT_COMMANDED_TORQUE: pd.GetOutputPort(PORT_COMMANDED_TORQUE),
        PORT_CONTACT_RESULTS: plant.get_contact_results_output_port(),
        PORT_QUERY_OBJECT: scene_graph.get_query_output_port(),
        PORT_TRUE_CONTACT_WRENCH: true_wrench,
        PORT_EXTERNAL_TORQUE: estimator.GetOutputPort(PORT_EXTERNAL_TORQUE),
    }
    for name, port in outputs.items():
        builder.ExportOutput(port, name)

    meshcat = _add_visualization(builder, meshcat, config.visualize)
    diagram = builder.Build()
    diagram.set_name("station")
    return Station(diagram=diagram, plant=plant, scene_graph=scene_graph,
                   controller_plant=controller_plant, meshcat=meshcat,
                   X_FT=_tcp_in_flange(controller_plant), config=config,
                   X_WB=X_WB.GetAsMatrix4(), models=models, board=board)


def _add_plant(builder: DiagramBuilder, config: StationConfig):
    """The simulation plant and scene graph: arm, tool stack, tool, the board at its pose and
    the table; finalized, the arm's default positions ``config.q0``.

    Returns:
        (plant, scene_graph, ArmModels, the board's model instance, X_WB).
    """
    plant, scene_graph = AddMultibodyPlant(config.plant_config, builder)
    models = add_arm_and_tool(plant, config.tool)
    parser = Parser(plant)
    register_package(parser.package_map())
    (board,) = parser.AddModels(url=package_url("task_board/task_board.sdf"))
    (table,) = parser.AddModels(url=package_url("task_board/table.sdf"))
    X_WB = config.board_pose.to_rigid_transform()
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("task_board", board), X_WB)
    plant.WeldFrames(plant.world_frame(), plant.GetFrameByName("table", table))
    apply_world_contact_scales(plant, scene_graph, config.world,
                               friction_instances=(models.tool, board, table),
                               stiffness_instances=(models.tool, board))
    plant.Finalize()
    plant.SetDefaultPositions(models.panda, np.asarray(config.q0, dtype=float))
    return plant, scene_graph, models, board, X_WB


# Proximity properties that WorldConfig scales (Drake's names, group "material").
_MATERIAL = "material"
_FRICTION = "coulomb_friction"
_STIFFNESS = "point_contact_stiffness"


def apply_world_contact_scales(plant: MultibodyPlant, scene_graph: SceneGraph,
                               world: WorldConfig, friction_instances,
                               stiffness_instances) -> None:
    """Scales the contact properties of some model instances' collision geometries in
    ``scene_graph``'s model (the module docstring says what each scale means).

    Each geometry's ProximityProperties are read from the scene graph's model inspector, copied
    with the scaled values and put back with ``SceneGraph.AssignRole(..., RoleAssign.kReplace)``
    before any context exists, so every context of the diagram sees them. A scale of 1 leaves
    its property untouched; a geometry without the property is skipped.

    Args:
        plant: the simulation plant, registered with ``scene_graph``.
        scene_graph: its SceneGraph.
        world: the scales (``friction_scale``, ``stiffness_scale``).
        friction_instances: model instances whose Coulomb friction (static and dynamic) is
            multiplied by ``world.friction_scale``.
        stiffness_instances: model instances whose point-contact stiffness is multiplied by
            ``world.stiffness_scale``.
    """
    scales: dict = {}  # GeometryId -> {property name: factor}
    for name, factor, instances in ((_FRICTION, world.friction_scale, friction_instances),
                                    (_STIFFNESS, world.stiffness_scale, stiffness_instances)):
        if factor == 1.0:
            continue
        for instance in instances:
            for body_index in plant.GetBodyIndices(instance):
                for geometry in plant.GetCollisionGeometriesForBody(plant.get_body(body_index)):
                    scales.setdefault(geometry, {})[name] = float(factor)
    inspector = scene_graph.model_inspector()
    for geometry, factors in scales.items():
        old = inspector.GetProximityProperties(geometry)
        if old is None:
            continue
        props = ProximityProperties(old)
        changed = False
        if _FRICTION in factors and props.HasProperty(_MATERIAL, _FRICTION):
            mu = props.GetProperty(_MATERIAL, _FRICTION)
            k = factors[_FRICTION]
            props.UpdateProperty(_MATERIAL, _FRICTION, CoulombFriction(
                k * mu.static_friction(), k * mu.dynamic_friction()))
            changed = True
        if _STIFFNESS in factors and props.HasProperty(_MATERIAL, _STIFFNESS):
            stiffness = props.GetProperty(_MATERIAL, _STIFFNESS)
            props.UpdateProperty(_MATERIAL, _STIFFNESS, factors[_STIFFNESS] * stiffness)
            changed = True
        if changed:
            scene_graph.AssignRole(plant.get_source_id(), geometry, props, RoleAssign.kReplace)


def _add_controller(builder, plant, models: ArmModels, controller_plant,
                    config: StationConfig) -> PdGravityController:
    """The PD on the arm's state, driving its actuation; exports ``desired_state``."""
    ctrl = config.controller
    pd = builder.AddNamedSystem("pd_controller", PdGravityController(
        controller_plant, mode=ctrl.mode, kp=ctrl.kp, kd=ctrl.kd,
        gravity_compensation=ctrl.gravity_compensation, teaching_damping=ctrl.teaching_damping))
    builder.Connect(plant.get_state_output_port(models.panda), pd.GetInputPort(PORT_ROBOT_STATE))
    builder.Connect(pd.GetOutputPort(PORT_COMMANDED_TORQUE),
                    plant.get_actuation_input_port(models.panda))
    builder.ExportInput(pd.GetInputPort(PORT_DESIRED_STATE), PORT_DESIRED_STATE)
    return pd


def _add_estimator(builder, plant, models: ArmModels, pd, controller_plant,
                   config: StationConfig) -> ContactForceEstimator:
    """The wrench estimator on the arm's state, the PD's torque and the F/T weld's reaction."""
    estimator = builder.AddNamedSystem("estimator", ContactForceEstimator(
        controller_plant, models.sensor_joint.index(), config.estimator,
        time_step=config.plant_config.time_step, seed=config.random_seed,
        tool_body_name=TOOLS[config.tool][1]))
    builder.Connect(plant.get_state_output_port(models.panda),
                    estimator.GetInputPort(PORT_ROBOT_STATE))
    builder.Connect(pd.GetOutputPort(PORT_COMMANDED_TORQUE),
                    estimator.GetInputPort("commanded_torque"))
    builder.Connect(plant.get_reaction_forces_output_port(),
                    estimator.GetInputPort("reaction_forces"))
    return estimator


def _add_applied_forces(builder, plant, models: ArmModels, feature: BoardFeature,
                        X_WE: RigidTransform, X_BT: RigidTransform,
                        time_step: float, latch_peak_scale: float = 1.0,
                        ) -> tuple[OutputPort, OutputPort, OutputPort | None]:
    """The plant's applied forces: the exported ``applied_spatial_force`` and, for a connector,
    its snap-fit socket's force on the plug (its profile's force curve scaled by
    ``latch_peak_scale``, :meth:`~mpic_drake.station.snap_fit.SnapFitProfile.scaled`).

    Returns:
        The ports to export as ``snap_force`` and ``snap_latched`` (zero sources for a hole),
        and the socket's ``spatial_forces`` (None for a hole).
    """
    combiner = builder.AddNamedSystem("applied_force_combiner", AppliedForceCombiner(2))
    builder.ExportInput(combiner.GetInputPort("forces_0"), PORT_APPLIED_SPATIAL_FORCE)
    builder.Connect(combiner.GetOutputPort("forces"), plant.get_applied_spatial_force_input_port())
    if feature.profile is None:  # a plain hole: no latch, the same ports read zero
        snap_force = builder.AddNamedSystem(
            "snap_fit_none", ConstantVectorSource(np.zeros(2))).get_output_port()
        snap_latched = builder.AddNamedSystem(
            "snap_latched_none", ConstantVectorSource(np.zeros(1))).get_output_port()
        return snap_force, snap_latched, None
    # The world's latch (WorldConfig.latch_peak_scale); the board's FEATURES keep the nominal.
    profile = feature.profile.scaled(latch_peak_scale)
    snap = builder.AddNamedSystem(f"snap_fit_{feature.name}", SnapFitSocket(
        models.tool_body, X_BT, X_WE, feature.opening, profile, time_step=time_step))
    builder.Connect(plant.get_body_poses_output_port(), snap.GetInputPort("body_poses"))
    builder.Connect(plant.get_body_spatial_velocities_output_port(),
                    snap.GetInputPort("body_spatial_velocities"))
    builder.Connect(snap.GetOutputPort("spatial_forces"), combiner.GetInputPort("forces_1"))
    return (snap.GetOutputPort(PORT_SNAP_FORCE), snap.GetOutputPort(PORT_SNAP_LATCHED),
            snap.GetOutputPort("spatial_forces"))


def _add_true_contact_wrench(builder, plant, models: ArmModels, X_BT: RigidTransform,
                             socket_forces: OutputPort | None) -> OutputPort:
    """The tool's true wrench on the environment, from the plant's contacts and the socket's
    force (:class:`~mpic_drake.station.sensors.TrueContactWrench`); returns its output."""
    truth = builder.AddNamedSystem("true_contact_wrench", TrueContactWrench(
        plant, models.tool, (models.panda, models.tool_stack, models.tool), models.tool_body,
        X_BT))
    builder.Connect(plant.get_contact_results_output_port(),
                    truth.GetInputPort("contact_results"))
    builder.Connect(plant.get_body_poses_output_port(), truth.GetInputPort("body_poses"))
    if socket_forces is not None:
        builder.Connect(socket_forces, truth.GetInputPort("socket_forces"))
    return truth.GetOutputPort(PORT_TRUE_CONTACT_WRENCH)


def _add_visualization(builder, meshcat, visualize: bool):
    """Draws into ``meshcat`` (started here if None and ``visualize``); returns it or None."""
    if meshcat is None and visualize:
        from mpic_drake.station.visualization import start_meshcat
        meshcat = start_meshcat()
    if meshcat is not None:
        from mpic_drake.station.visualization import add_visualization
        add_visualization(builder, meshcat)
    return meshcat


def _tcp_in_flange(controller_plant) -> np.ndarray:
    """(4, 4) X_FT: the TCP in the flange, along the welded chain flange -> handle -> sensor ->
    tool."""
    context = controller_plant.CreateDefaultContext()
    return controller_plant.CalcRelativeTransform(
        context, controller_plant.GetFrameByName(FLANGE_FRAME),
        controller_plant.GetFrameByName("tcp")).GetAsMatrix4()
