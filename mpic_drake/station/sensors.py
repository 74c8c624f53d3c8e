"""The station's small helper systems: its kinematic outputs, the true contact wrench and the
applied-force combiner.

:class:`StationSensors` turns the plant's body poses into the TCP pose, the elbow position and
the TCP's insertion depth; :class:`TrueContactWrench` reads the wrench the tool exerts on its
environment from the plant's contact results and the snap-fit socket's force (the ground truth
of the estimate); :class:`AppliedForceCombiner` joins the externally applied forces of the
station's user and of its snap-fit socket into the plant's one input.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.multibody.plant import ContactResults, ExternallyAppliedSpatialForce
from pydrake.multibody.tree import BodyIndex
from pydrake.systems.framework import LeafSystem

from mpic_drake.messages import PORT_ELBOW_POSITION, PORT_TCP_POSE
from mpic_drake.station.board import insertion_depth

PORT_INSERTION_DEPTH = "insertion_depth"


class AppliedForceCombiner(LeafSystem):
    """Concatenates lists of ExternallyAppliedSpatialForce; inputs without a value are skipped,
    so every input is optional.

    Drake's ``ExternallyAppliedSpatialForceMultiplexer`` does the concatenation but evaluates
    every input, and an unconnected one throws; the station's exported
    ``applied_spatial_force`` input is optional (most users leave it unconnected), and a plain
    hole has no socket to connect to the second input.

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

    Args:
        tool_body: the tool's Body in the plant.
        X_BT: the TCP in the tool body's frame.
        elbow_body: the elbow's Body (panda_link4).
        X_WE: the entrance of the tool's board feature in world.
        opening: (width x, width y) of that feature's opening (m).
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
        output.SetFromVector([insertion_depth(self._X_WE, self._opening, p)])


PORT_TRUE_CONTACT_WRENCH = "true_contact_wrench"


def _shifted(f, m_Q, p_WQ, p_WT) -> np.ndarray:
    """The moment about T of a force ``f`` applied at Q with moment ``m_Q`` (world axes; on
    floats, as np.cross costs more than the sum on 3-vectors, and this runs every plant step)."""
    fx, fy, fz = (float(x) for x in f)
    rx, ry, rz = (float(a) - float(b) for a, b in zip(p_WQ, p_WT, strict=True))
    return np.asarray(m_Q, dtype=float) + [ry * fz - rz * fy, rz * fx - rx * fz,
                                          rx * fy - ry * fx]


class TrueContactWrench(LeafSystem):
    """The wrench the tool exerts on its environment, from the plant's physics (simulation).

    The ground truth the estimator approximates, in the same convention (docs/architecture.md
    §3: robot on environment, at the TCP, world axes, ``[f_x, f_y, f_z, m_x, m_y, m_z]``;
    pressing down reads ``f_z < 0``), with neither filter, noise nor bias. It sums

    * the plant's contact forces between a tool body and a body outside the robot (arm, tool
      stack, tool): point contacts at their contact points, hydroelastic ones at their
      surfaces' centroids; for a discrete plant these are the forces of its last step;
    * the snap-fit socket's force on the plug, which the plant gets as an externally applied
      spatial force, not as a contact (``socket_forces``, optional: a plain hole has none).

    Input ports:
        contact_results: the plant's ContactResults.
        body_poses: the plant's body poses (list of RigidTransform).
        socket_forces: list[ExternallyAppliedSpatialForce] the socket applies (optional).
    Output ports:
        true_contact_wrench: (6,) the wrench above.

    Args:
        plant: the finalized simulation plant.
        tool_instance: the tool's model instance (its bodies are "the tool").
        robot_instances: model instances whose bodies are not environment (arm, tool stack,
            tool).
        tool_body: the body the TCP is fixed in.
        X_BT: the TCP in ``tool_body``'s frame.
    """

    def __init__(self, plant, tool_instance, robot_instances, tool_body, X_BT: RigidTransform):
        super().__init__()
        self._tool = {int(i) for i in plant.GetBodyIndices(tool_instance)}
        self._robot = {int(i) for inst in robot_instances for i in plant.GetBodyIndices(inst)}
        self._tool_index = int(tool_body.index())
        self._X_BT = RigidTransform(X_BT)
        self._geometry_body = {  # GeometryId -> body index, for hydroelastic contacts
            g: b for b in range(plant.num_bodies())
            for g in plant.GetCollisionGeometriesForBody(plant.get_body(BodyIndex(b)))}
        self._contacts = self.DeclareAbstractInputPort("contact_results",
                                                       AbstractValue.Make(ContactResults()))
        self._poses = self.DeclareAbstractInputPort("body_poses",
                                                    AbstractValue.Make([RigidTransform()]))
        self._socket = self.DeclareAbstractInputPort(
            "socket_forces", AbstractValue.Make([ExternallyAppliedSpatialForce()]))
        self.DeclareVectorOutputPort(PORT_TRUE_CONTACT_WRENCH, 6, self._calc)

    def _side(self, a: int, b: int) -> float:
        """The sign that turns the force on body ``b`` into the force on the environment: +1
        when ``a`` is a tool body and ``b`` environment, -1 the other way round, else 0 (a
        contact the tool is not in, or one with the robot itself)."""
        if a in self._tool and b not in self._robot:
            return 1.0
        if b in self._tool and a not in self._robot:
            return -1.0
        return 0.0

    def _calc(self, context, output):
        poses = self._poses.Eval(context)
        X_WB = poses[self._tool_index]
        p_WT = (X_WB @ self._X_BT).translation()
        f, m = np.zeros(3), np.zeros(3)
        results = self._contacts.Eval(context)
        for i in range(results.num_point_pair_contacts()):
            info = results.point_pair_contact_info(i)
            # contact_force is the force on body B at the contact point: on the environment
            # it is itself when A is the tool, its opposite when B is.
            sign = self._side(int(info.bodyA_index()), int(info.bodyB_index()))
            if sign:
                f_env = sign * info.contact_force()
                f += f_env
                m += _shifted(f_env, (0.0, 0.0, 0.0), info.contact_point(), p_WT)
        for i in range(results.num_hydroelastic_contacts()):
            info = results.hydroelastic_contact_info(i)
            surface = info.contact_surface()
            a = self._geometry_body.get(surface.id_M(), -1)
            b = self._geometry_body.get(surface.id_N(), -1)
            sign = self._side(a, b)  # F_Ac_W acts on A (M's body): on B it is its opposite
            if sign:
                F = info.F_Ac_W()
                f_env = -sign * F.translational()
                f += f_env
                m += _shifted(f_env, -sign * F.rotational(), surface.centroid(), p_WT)
        if self._socket.HasValue(context):
            for applied in self._socket.Eval(context):
                if int(applied.body_index) not in self._tool:
                    continue
                # The socket's force acts on the plug at Bq: the plug's on the socket is minus.
                X = poses[int(applied.body_index)]
                p_WQ = X @ np.asarray(applied.p_BoBq_B)
                F = applied.F_Bq_W
                f += -F.translational()
                m += _shifted(-F.translational(), -F.rotational(), p_WQ, p_WT)
        output.SetFromVector(np.concatenate([f, m]))
