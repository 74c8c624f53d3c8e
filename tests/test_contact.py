"""Contact between the tool and the task board (models/sdf_writer.py contact properties, the
board's convex decomposition in models/task_board/generate_task_board.py).

Open-loop PD runs of the station (no force controller): the peg pressed ~5 N onto the board top
beside the hole slides 3 cm at 2 cm/s (the paper's hybrid slide MP of peg-in-hole: press 5-10 N,
slide 2-5 cm at 1-3 cm/s) with a smooth f_z and no lift-off; and the peg slid onto the hole drops
in and inserts under a plain PD push. Budget: ~25 s on 2 cores.
"""

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.multibody.plant import ContactResults
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, LeafSystem
from pydrake.systems.primitives import LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from mpic_drake.robot.ik import solve_tcp_ik
from mpic_drake.station.build import make_station

PRESS_DEPTH = 0.0033  # q_d below the board top: ~5 N through the PD's Cartesian stiffness
SLIDE, SPEED = 0.03, 0.02  # 3 cm at 2 cm/s
T_PRESS, T_BLEND = 0.5, 0.1  # settle on the board; velocity blends at the slide's ends


class ContactForceSum(LeafSystem):
    """Total contact force on the tool bodies (world axes), from the plant's ContactResults, and
    the number of contact pairs."""

    def __init__(self, tool_body_index):
        super().__init__()
        self._tool = tool_body_index
        self._results = self.DeclareAbstractInputPort("contact_results",
                                                      AbstractValue.Make(ContactResults()))
        self.DeclareVectorOutputPort("force_and_count", 4, self._calc)

    def _calc(self, context, output):
        results = self._results.Eval(context)
        f = np.zeros(3)
        n = 0
        for i in range(results.num_point_pair_contacts()):
            info = results.point_pair_contact_info(i)
            # contact_force() acts on body B; the tool is one of the two bodies.
            sign = 1.0 if info.bodyB_index() == self._tool else -1.0
            if self._tool in (info.bodyA_index(), info.bodyB_index()):
                f += sign * info.contact_force()
                n += 1
        output.SetFromVector(np.concatenate([f, [n]]))


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x**3 * (10.0 - 15.0 * x + 6.0 * x * x)


def _slide_distance(t, duration, blend):
    """Distance fraction (times speed) of a 0 -> 1 -> 0 velocity profile with smooth blends."""
    if t <= 0.0:
        return 0.0
    ts = np.linspace(0.0, min(t, duration + blend), 400)
    v = _smoothstep(ts / blend) * (1.0 - _smoothstep((ts - duration + blend) / blend))
    return float(np.trapezoid(v, ts))


def _simulate(waypoints, t_end, p_start):
    """Runs the default peg station from the TCP at ``p_start`` (tool down) on a smooth q_d
    through ``waypoints(t) -> TCP position``; returns (times, wrench (6, n), contact (4, n),
    tcp (7, n), depth (n,), station)."""
    station = make_station()
    kin = station.kinematics()
    q_start = solve_tcp_ik(kin, p_start, q_seed=station.config.q0)  # set as the initial state
    times = np.arange(0.0, t_end + 1e-9, 0.01)
    q, qs = q_start, []
    for t in times:
        q = solve_tcp_ik(kin, waypoints(t), q_seed=q)
        qs.append(q)
    q_d = PiecewisePolynomial.CubicShapePreserving(times, np.array(qs).T,
                                                   zero_end_point_derivatives=True)
    builder = DiagramBuilder()
    st = builder.AddSystem(station.diagram)
    source = builder.AddSystem(TrajectorySource(q_d, output_derivative_order=1))
    builder.Connect(source.get_output_port(), st.GetInputPort("desired_state"))
    contact = builder.AddSystem(ContactForceSum(station.models.tool_body.index()))
    builder.Connect(st.GetOutputPort("contact_results"), contact.get_input_port())
    dt = 1e-3
    logs = [LogVectorOutput(port, builder, dt) for port in (
        st.GetOutputPort("wrench_estimate"), contact.get_output_port(),
        st.GetOutputPort("tcp_pose"), st.GetOutputPort("insertion_depth"))]
    diagram = builder.Build()
    simulator = Simulator(diagram)
    context = simulator.get_mutable_context()
    station.set_initial_state(st.GetMyMutableContextFromRoot(context), q_start)
    simulator.AdvanceTo(t_end)
    data = [log.FindLog(context) for log in logs]
    return (data[0].sample_times(), data[0].data(), data[1].data(), data[2].data(),
            data[3].data()[0], station)


@pytest.mark.parametrize("axis", [0, 1], ids=["along_x", "along_y"])
def test_sliding_at_5N_on_the_board_top_is_smooth(axis):
    station_probe = make_station()
    top = station_probe.feature_pose("hole").translation()
    p_start = top + np.array([-0.06, 0.0, 0.0])  # beside the hole on the board top
    direction = np.eye(3)[axis]
    duration = SLIDE / SPEED

    def waypoint(t):
        press = -PRESS_DEPTH * _smoothstep(t / 0.2)
        return (p_start + [0.0, 0.0, press]
                + direction * SPEED * _slide_distance(t - T_PRESS, duration, T_BLEND))

    t_end = T_PRESS + duration + 0.2
    t, wrench, contact, tcp, _, _ = _simulate(waypoint, t_end, p_start)
    # While sliding at full speed (blends and the slip onset excluded).
    sliding = (t > T_PRESS + 0.15) & (t < T_PRESS + duration - 0.05)
    f_z = wrench[2, sliding]
    assert -6.5 < f_z.mean() < -3.5  # pressing ~5 N (robot on board reads f_z < 0)
    assert f_z.std() <= 0.2
    # What remains is a slow drift (the PD's Cartesian stiffness and the friction moment change
    # along the path), not chatter: about its 0.1 s moving average f_z varies by <= 0.05 N.
    k = 101
    f_avg = np.convolve(f_z, np.ones(k) / k, mode="valid")
    assert np.std(f_z[k // 2:k // 2 + f_avg.size] - f_avg) <= 0.05
    # No lift-off: the tool touches the board at every step and the board pushes it up.
    assert np.all(contact[3, sliding] >= 1)
    assert np.min(contact[2, sliding]) > 2.0
    # The plant's contact force agrees with the estimate (no chatter hidden by the filter).
    assert np.std(contact[2, sliding]) <= 0.25
    assert (tcp[:3, -1] - tcp[:3, 0]) @ direction > 0.025  # it slid


@pytest.mark.parametrize("miss", [0.0, 0.0005], ids=["aligned", "0.5mm_off"])
def test_peg_slid_onto_the_hole_drops_in_and_inserts_under_a_pd_push(miss):
    """The peg slides 2 cm along x onto the hole and is pushed down; ``miss`` aims it beside
    the hole's axis along y by more than the 0.3 mm clearance: resting on the rim, the peg is
    steered in against the PD's lateral stiffness."""
    station_probe = make_station()
    top = station_probe.feature_pose("hole").translation()
    p_start = top + np.array([-0.02, miss, 0.0])
    t_slide = 0.02 / SPEED
    t_down = T_PRESS + t_slide + 0.3

    def waypoint(t):
        press = -PRESS_DEPTH * _smoothstep(t / 0.2)
        push = -0.032 * _smoothstep((t - t_down) / 1.0)  # to 2 mm below the hole's floor
        return (p_start + [0.0, 0.0, press + push]
                + [SPEED * _slide_distance(t - T_PRESS, t_slide, T_BLEND), 0.0, 0.0])

    t, wrench, contact, tcp, depth, _ = _simulate(waypoint, t_down + 1.3, p_start)
    # The slide pressed on the board top until the peg met the hole.
    on_top = (t > T_PRESS) & (t < T_PRESS + 0.5)
    assert np.all(wrench[2, on_top] < -2.0)
    # Over the hole the PD's preload drops the peg in before the push starts ...
    assert depth[np.searchsorted(t, t_down)] > 0.001
    # ... and the push inserts it >= 25 mm, inside the 12.6 mm hole (0.3 mm clearance).
    assert depth[-1] >= 0.025
    assert np.all(np.abs(tcp[:2, -1] - top[:2]) <= 0.0003 + 1e-4)
