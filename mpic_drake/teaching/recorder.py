"""Recording a demonstration from a running Diagram, and the contact truth to judge it by.

:func:`add_recorder` logs the station's outputs and further vector ports with Drake's
``VectorLogSink``; :class:`ToolContactForce` (LeafSystem) sums the plant's contact forces on the
tool, the simulation's ground truth of what the F/T sensor should measure (docs/architecture.md
§3, §5).
"""

from __future__ import annotations

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.multibody.plant import ContactResults
from pydrake.multibody.tree import JointIndex
from pydrake.systems.framework import BasicVector, LeafSystem
from pydrake.systems.primitives import LogVectorOutput

from mpic_drake.teaching.recording import Demonstration

DEFAULT_RATE_HZ = 200.0
MIN_RATE_HZ = 100.0


def bodies_beyond(plant, body_name: str = "ft_sensor") -> list:
    """The bodies welded downstream of ``body_name`` (the tool that the F/T sensor carries).

    Args:
        plant: a finalized MultibodyPlant.
        body_name: the sensor body.

    Returns:
        BodyIndex list of the bodies whose path to the world passes through ``body_name``.
    """
    parent = plant.GetBodyByName(body_name).index()
    children: dict = {}
    for j in range(plant.num_joints()):
        joint = plant.get_joint(JointIndex(j))
        children.setdefault(joint.parent_body().index(), []).append(joint.child_body().index())
    out, stack = [], list(children.get(parent, []))
    while stack:
        b = stack.pop()
        out.append(b)
        stack.extend(children.get(b, []))
    if not out:
        raise ValueError(f"no body is attached below '{body_name}'")
    return out


class ToolContactForce(LeafSystem):
    """Sums the contact forces on the tool: the force the robot exerts on the environment.

    The tool's bodies are those beyond the F/T sensor (:func:`bodies_beyond`). This is the
    simulation's ground truth: what the F/T sensor should measure, and when contact really
    begins.

    Point-pair and hydroelastic contacts are both read. The output is in docs/architecture.md §3's
    convention (world axes; pressing down on the board gives ``f_z < 0``). Forces applied outside
    contact (the snap-fit latch model) are not contacts and are not included.

    Input ports:
        contact_results: the plant's ContactResults.

    Output ports:
        contact_force (4): ``[f_x, f_y, f_z, n]``, the summed force (N) and the number of
            contacts involving the tool.

    Args:
        plant: the simulation plant (finalized, with its scene graph registered).
        tool_bodies: BodyIndex list of the tool (see :func:`bodies_beyond`).
    """

    def __init__(self, plant, tool_bodies):
        super().__init__()
        self.set_name("tool_contact_force")
        self._tool = {int(b) for b in tool_bodies}
        self._geometries = set()
        for b in tool_bodies:
            for g in plant.GetCollisionGeometriesForBody(plant.get_body(b)):
                self._geometries.add(g)
        self._results_port = self.DeclareAbstractInputPort(
            "contact_results", AbstractValue.Make(ContactResults()))
        self.DeclareVectorOutputPort("contact_force", 4, self._calc)

    def force_on_environment(self, results: ContactResults) -> tuple[np.ndarray, int]:
        """(force (3,) the tool exerts on everything it touches, number of tool contacts)."""
        f = np.zeros(3)
        n = 0
        for i in range(results.num_point_pair_contacts()):
            info = results.point_pair_contact_info(i)
            a, b = int(info.bodyA_index()), int(info.bodyB_index())
            if (a in self._tool) == (b in self._tool):
                continue
            # contact_force() acts on body B; the tool exerts -(force on tool) on the other body.
            force_on_b = np.asarray(info.contact_force())
            f += force_on_b if a in self._tool else -force_on_b
            n += 1
        for i in range(results.num_hydroelastic_contacts()):
            info = results.hydroelastic_contact_info(i)
            surface = info.contact_surface()
            m_tool = surface.id_M() in self._geometries
            if m_tool == (surface.id_N() in self._geometries):
                continue
            force_on_a = np.asarray(info.F_Ac_W().translational())  # A owns geometry M
            f += -force_on_a if m_tool else force_on_a
            n += 1
        return f, n

    def _calc(self, context, output: BasicVector):
        f, n = self.force_on_environment(self._results_port.Eval(context))
        output.SetFromVector(np.append(f, float(n)))


class DemonstrationRecorder:
    """Vector logs of a teaching run, turned into a :class:`Demonstration` afterwards.

    Use :func:`add_recorder` to build one.
    """

    def __init__(self, sinks: dict, rate_hz: float):
        self._sinks = sinks
        self.rate_hz = rate_hz

    def demonstration(self, root_context, metadata: dict | None = None) -> Demonstration:
        """The recorded samples as a validated :class:`Demonstration`.

        Args:
            root_context: the simulator's (root) context.
            metadata: robot, tool, scenario, seed, ... (sample rate and format are added).

        Returns:
            The demonstration; channels hold the extra ports logged.
        """
        logs = {name: sink.FindLog(root_context) for name, sink in self._sinks.items()}
        times = logs["robot_state"].sample_times()
        # Keep strictly increasing times (an initialization publish may repeat t = 0).
        keep = np.concatenate([[True], np.diff(times) > 0])
        k = int(min(len(log.sample_times()) for log in logs.values()))
        keep = keep[:k]
        data = {name: log.data()[:, :k].T[keep] for name, log in logs.items()}
        t = times[:k][keep]
        x = data.pop("robot_state")
        meta = dict(metadata or {})
        meta["sample_rate_hz"] = float(self.rate_hz)
        return Demonstration(t=t, q=x[:, :7], v=x[:, 7:14], tcp_pose=data.pop("tcp_pose"),
                             wrench=data.pop("ft_wrench"), metadata=meta,
                             channels={n: (a[:, 0] if a.shape[1] == 1 else a)
                                       for n, a in data.items()})


def add_recorder(builder, robot_state, tcp_pose, ft_wrench, channels: dict | None = None,
                 rate_hz: float = DEFAULT_RATE_HZ) -> DemonstrationRecorder:
    """Logs a demonstration's signals at ``rate_hz`` (periodic ``VectorLogSink`` s).

    Args:
        builder: the DiagramBuilder.
        robot_state: output port ``[q, v]`` (14).
        tcp_pose: output port ``[x, y, z, qw, qx, qy, qz]`` (7).
        ft_wrench: output port of the F/T wrench (6, docs/architecture.md §3).
        channels: further vector output ports to log, by channel name.
        rate_hz: sample rate (>= 100 Hz).

    Returns:
        The :class:`DemonstrationRecorder`.
    """
    if not rate_hz >= MIN_RATE_HZ:
        raise ValueError(f"rate_hz must be >= {MIN_RATE_HZ} Hz, got {rate_hz}")
    period = 1.0 / rate_hz
    ports = {"robot_state": robot_state, "tcp_pose": tcp_pose, "ft_wrench": ft_wrench}
    ports.update(channels or {})
    sinks = {}
    for name, port in ports.items():
        sink = LogVectorOutput(port, builder, period)
        sink.set_name(f"log_{name}")
        sinks[name] = sink
    return DemonstrationRecorder(sinks, rate_hz)
