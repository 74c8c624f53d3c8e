"""Meshcat: start it, draw a station into it, record a run and export it to a self-contained HTML.

Typical use::

    meshcat = start_meshcat()                 # headless-safe, any free port
    station = make_station(config, meshcat)   # adds the visualizers
    start_recording(meshcat)
    simulator.AdvanceTo(T)
    export_html(meshcat, "out/run.html")      # stops, publishes and writes the recording

The HTML file is ``meshcat.StaticHtml()``: three.js and the recorded animation inlined, it plays
offline in any browser.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pydrake.geometry import (
    Meshcat,
    MeshcatParams,
    MeshcatVisualizer,
    MeshcatVisualizerParams,
    Role,
)
from pydrake.multibody.meshcat import ContactVisualizer, ContactVisualizerParams

from mpic_drake.files import atomic_write_bytes

# Animation frame rate of recordings and live drawing (Hz).
PUBLISH_RATE = 32.0


def start_meshcat(port: int | None = None) -> Meshcat:
    """Starts a Meshcat server on localhost (``port`` None or 0: any free port) and prints its
    URL."""
    meshcat = Meshcat(MeshcatParams(host="localhost", port=port or 0))
    print(f"Meshcat: {meshcat.web_url()}", flush=True)
    return meshcat


def add_visualization(builder, meshcat: Meshcat, plant_name: str = "plant",
                      scene_graph_name: str = "scene_graph", contacts: bool = True) -> None:
    """Adds illustration and (hidden) proximity geometry and contact forces to ``builder``.

    Args:
        builder: a DiagramBuilder holding a MultibodyPlant and SceneGraph under these names.
        meshcat: where to draw.
        plant_name, scene_graph_name: the systems' names in the builder.
        contacts: draw contact forces.
    """
    plant = builder.GetSubsystemByName(plant_name)
    scene_graph = builder.GetSubsystemByName(scene_graph_name)
    period = 1.0 / PUBLISH_RATE
    MeshcatVisualizer.AddToBuilder(
        builder, scene_graph, meshcat,
        MeshcatVisualizerParams(role=Role.kIllustration, publish_period=period,
                                prefix="illustration"))
    MeshcatVisualizer.AddToBuilder(
        builder, scene_graph, meshcat,
        MeshcatVisualizerParams(role=Role.kProximity, publish_period=period,
                                prefix="proximity", visible_by_default=False))
    if contacts:
        ContactVisualizer.AddToBuilder(
            builder, plant, meshcat,
            ContactVisualizerParams(publish_period=period, newtons_per_meter=100.0))


def frame_workcell(meshcat: Meshcat, target=(0.45, 0.0, 0.2), camera=(1.5, -1.1, 0.9)) -> None:
    """Points Meshcat's camera at the work cell (robot and task board) from the front left."""
    meshcat.SetCameraPose(np.asarray(camera, dtype=float), np.asarray(target, dtype=float))


def start_recording(meshcat: Meshcat) -> None:
    """Starts recording every frame the visualizers publish (at their publish rate)."""
    meshcat.StartRecording(frames_per_second=PUBLISH_RATE, set_visualizations_while_recording=True)


def export_html(meshcat: Meshcat, path: str | Path) -> Path:
    """Stops a recording (if any), publishes it and writes the self-contained HTML to ``path``
    (atomically: a file beside it, then renamed).

    Returns:
        The path written.
    """
    path = Path(path)
    meshcat.StopRecording()
    meshcat.PublishRecording()
    atomic_write_bytes(path, meshcat.StaticHtml().encode("utf-8"))
    return path
