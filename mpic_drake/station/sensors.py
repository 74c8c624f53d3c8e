"""The station's small helper systems: its kinematic outputs and the applied-force combiner.

:class:`StationSensors` turns the plant's body poses into the TCP pose, the elbow position and
the TCP's insertion depth; :class:`AppliedForceCombiner` joins the externally applied forces of
the station's user and of its snap-fit socket into the plant's one input.
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.multibody.plant import ExternallyAppliedSpatialForce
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
