"""The Task -> Skill -> MP data model (paper §II-B, eq. (3)), its YAML files and the skill
library (docs/architecture.md §4.2).

Modules: :mod:`~mpic_drake.task.schema` (the dataclasses), :mod:`~mpic_drake.task.presets`
(the control strategies' presets), :mod:`~mpic_drake.task.to_spec` (the MPC's numbers),
:mod:`~mpic_drake.task.load` (files) and :mod:`~mpic_drake.task.validation` (value checks),
:mod:`~mpic_drake.task.summary` (in words), :mod:`~mpic_drake.task.skills` (the skill library
and the paper's tasks).
"""
