"""Kinesthetic teaching in simulation and the demonstrations it leaves (paper §III,
docs/architecture.md §5).

Modules:

* :mod:`~mpic_drake.teaching.recording` -- :class:`Demonstration`, the ``.npz`` format, the CSV
  import of real robot logs, validation, atomic writes.
* :mod:`~mpic_drake.teaching.teacher` -- the worker's scripted hand path (minimum-jerk moves,
  pressing forces, tremor, guards) and the :class:`KinestheticTeacher` LeafSystem.
* :mod:`~mpic_drake.teaching.worker_scripts` -- what the worker does in each scenario.
* :mod:`~mpic_drake.teaching.recorder` -- logging a run; the contact truth of the plant.
* :mod:`~mpic_drake.teaching.session` -- :func:`teach`: station in teaching mode + worker +
  recorder, run to the end.
* :mod:`~mpic_drake.teaching.segmentation` -- manual and automatic segmentation into MP pieces.
* :mod:`~mpic_drake.teaching.plotting` -- the demonstration plot.
* :mod:`~mpic_drake.cli.teach` -- ``mpic-drake teach`` and ``mpic-drake train``.

The light modules (file format, segmentation) import without Drake's simulation stack; import
the others explicitly.
"""

from mpic_drake.teaching.recording import (  # noqa: F401
    Demonstration,
    DemonstrationError,
    load,
    load_npz,
    read_csv,
    save_csv,
    save_npz,
)
from mpic_drake.teaching.segmentation import (  # noqa: F401
    DemoSegment,
    Event,
    detect_events,
    segment,
    spans_from_boundaries,
    suggest_boundaries,
)
