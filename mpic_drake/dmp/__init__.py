"""Dynamic movement primitives on the path phase ``s_loc`` (paper §II-C, eqs. (4)-(6)) and
the :class:`~mpic_drake.dmp.reference.DmpReference` LeafSystem that serves them.

Modules: :mod:`~mpic_drake.dmp.dmp` (the 1-D DMP), :mod:`~mpic_drake.dmp.quaternion`,
:mod:`~mpic_drake.dmp.pose`, :mod:`~mpic_drake.dmp.task_dmps` (an MP's and a task's DMPs),
:mod:`~mpic_drake.dmp.json_file` (their file format), :mod:`~mpic_drake.dmp.reference` (the
LeafSystem); the fit's helpers :mod:`~mpic_drake.dmp.demonstration` and
:mod:`~mpic_drake.dmp.integrator`.
"""

from mpic_drake.dmp.dmp import Dmp
from mpic_drake.dmp.pose import PoseDmp
from mpic_drake.dmp.quaternion import QuaternionDmp
from mpic_drake.dmp.task_dmps import MpDmps, TaskDmps

__all__ = ["Dmp", "MpDmps", "PoseDmp", "QuaternionDmp", "TaskDmps"]
