"""Kinesthetic teaching in simulation and the demonstrations it leaves (paper §III,
docs/architecture.md §5).

Modules:

* :mod:`~mpic_drake.teaching.recording` -- :class:`Demonstration`, its validation and the
  ``.npz`` format.
* :mod:`~mpic_drake.teaching.csv_log` -- CSV logs (a real robot's) as demonstrations.
* :mod:`~mpic_drake.teaching.segmentation` -- manual and automatic segmentation into MP pieces.
* :mod:`~mpic_drake.teaching.hand_path` -- the worker's scripted hand path (minimum-jerk moves,
  pressing forces, tremor, guards).
* :mod:`~mpic_drake.teaching.teacher` -- the :class:`KinestheticTeacher` LeafSystem.
* :mod:`~mpic_drake.teaching.worker_scripts` -- what the worker does in each showcase.
* :mod:`~mpic_drake.teaching.recorder` -- logging a run; the contact truth of the plant.
* :mod:`~mpic_drake.teaching.session` -- :func:`teach`: station in teaching mode + worker +
  recorder, run to the end.
* :mod:`~mpic_drake.teaching.plotting` -- the demonstration plot.

Re-exported here are the names of the light modules (files and segmentation), which import
without Drake; import the others from their modules.
"""

from mpic_drake.teaching.csv_log import read_csv, save_csv
from mpic_drake.teaching.recording import (
    Demonstration,
    DemonstrationError,
    load,
    load_npz,
    save_npz,
)
from mpic_drake.teaching.segmentation import (
    DemoSegment,
    Event,
    detect_events,
    segment,
    spans_from_boundaries,
    suggest_boundaries,
)

__all__ = ["Demonstration", "DemonstrationError", "load", "load_npz", "save_npz", "read_csv",
           "save_csv", "DemoSegment", "Event", "detect_events", "segment",
           "spans_from_boundaries", "suggest_boundaries"]
