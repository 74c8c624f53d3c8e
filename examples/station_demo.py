"""Build the station from a StationConfig YAML, drive it with a desired-state trajectory, watch it.

    python examples/station_demo.py [--html out/station.html]

What it shows (the library API the controllers and the teacher build on):

* ``load_station_config`` + ``make_station``: the Panda with a tool (here the RJ45 plug) above
  the task board, PD + gravity compensation at 1 kHz, the F/T estimator, the snap-fit socket.
* ``Station.feature_pose`` and ``solve_tcp_ik``: joint targets for TCP poses at a board feature.
* the exported ports: ``desired_state`` in; ``wrench_estimate``, ``tcp_pose``,
  ``insertion_depth`` out.
* a Meshcat recording exported to a self-contained HTML file.

The plug is pushed straight down into the RJ45 socket by a joint-space ramp; the F/T estimate
shows the latch's peak and the snap (docs/architecture.md §6). Pure position control, no MPC: the
joint PD's compliance lets the plug lag behind its target while the latch resists.
"""

import argparse

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from mpic_drake.robot.ik import solve_tcp_ik
from mpic_drake.station.build import make_station
from mpic_drake.station.config import load_station_config
from mpic_drake.station.visualization import export_html, start_meshcat, start_recording

STATION_CONFIG = """
tool: rj45
estimator: {kind: ft_sensor, cutoff_hz: 30.0, noise_std_force: 0.05}
random_seed: 1
"""


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--html", default=None, help="write the Meshcat recording here")
    args = parser.parse_args()

    meshcat = start_meshcat()
    station = make_station(load_station_config(STATION_CONFIG), meshcat=meshcat)
    kin = station.kinematics()
    p_E = station.feature_pose("rj45").translation()

    # TCP waypoints: 3 cm above the socket, the entrance, 20 mm deep (past the 16 mm stop).
    heights = [0.03, 0.0, -0.02]
    times = [0.0, 1.0, 3.0]
    qs, seed = [], None
    for h in heights:
        seed = solve_tcp_ik(kin, p_E + [0.0, 0.0, h], q_seed=seed)
        qs.append(seed)
    traj = PiecewisePolynomial.FirstOrderHold(times + [4.0], np.column_stack(qs + [qs[-1]]))

    builder = DiagramBuilder()
    st = builder.AddNamedSystem("station", station.diagram)
    source = builder.AddNamedSystem("ramp", TrajectorySource(traj, output_derivative_order=1))
    builder.Connect(source.get_output_port(), st.GetInputPort("desired_state"))
    wrench_log = LogVectorOutput(st.GetOutputPort("ft_wrench"), builder, 0.01)
    depth_log = LogVectorOutput(st.GetOutputPort("insertion_depth"), builder, 0.01)
    diagram = builder.Build()

    simulator = Simulator(diagram)
    station.set_initial_state(simulator.get_mutable_context(), qs[0])
    start_recording(meshcat)
    simulator.AdvanceTo(4.0)

    context = simulator.get_context()
    f_z = wrench_log.FindLog(context).data()[2]
    depth = depth_log.FindLog(context).data()[0]
    k = int(np.argmin(f_z))
    print(f"deepest insertion {depth.max() * 1e3:.1f} mm (full depth 16 mm)")
    print(f"largest push on the socket f_z = {f_z[k]:.1f} N at {depth[k] * 1e3:.1f} mm "
          "(latch peak, docs/architecture.md §3 sign: pushing down is negative)")
    if args.html:
        print(f"recording: {export_html(meshcat, args.html)}")


if __name__ == "__main__":
    main()
