"""Shared fixtures of the station tests: a built station and a closed-loop runner."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
from pydrake.systems.analysis import Simulator  # noqa: E402
from pydrake.systems.framework import DiagramBuilder  # noqa: E402
from pydrake.systems.primitives import LogVectorOutput  # noqa: E402


@pytest.fixture
def peg_station():
    """A fresh default station (peg, F/T estimator); a diagram can be embedded only once."""
    from mpic_drake.station.build import make_station

    return make_station()


@pytest.fixture
def run_station():
    """The function :func:`simulate_station` (a fixture, so that tests need not import it)."""
    return simulate_station


def simulate_station(station, q_d, duration, q_init=None, log_ports=(), applied=None):
    """Simulates ``station`` with a constant ``desired_state`` = [q_d, 0] for ``duration`` s.

    Args:
        station: a Station.
        q_d: (7,) desired joint positions (or (14,) desired state).
        duration: simulated time (s).
        q_init: initial configuration (default the station config's q0).
        log_ports: names of vector outputs to log at every step.
        applied: a list of ExternallyAppliedSpatialForce for ``applied_spatial_force``, or None.

    Returns:
        (context of the station diagram, {port name: (times, data (n, K))}).
    """
    builder = DiagramBuilder()
    diagram_station = builder.AddSystem(station.diagram)
    dt = station.config.plant_config.time_step
    loggers = {name: LogVectorOutput(diagram_station.GetOutputPort(name), builder, dt)
               for name in log_ports}
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    station_context = diagram_station.GetMyMutableContextFromRoot(context)
    station.set_initial_state(station_context, q_init)
    x_d = np.asarray(q_d, dtype=float)
    if x_d.shape == (7,):
        x_d = np.concatenate([x_d, np.zeros(7)])
    diagram_station.GetInputPort("desired_state").FixValue(station_context, x_d)
    if applied is not None:
        diagram_station.GetInputPort("applied_spatial_force").FixValue(station_context, applied)
    simulator = Simulator(diagram, context)
    simulator.AdvanceTo(duration)
    logs = {}
    for name, logger in loggers.items():
        log = logger.FindLog(context)
        logs[name] = (log.sample_times(), log.data())
    return station_context, logs
