"""The Task-Skill-MP sequencer (paper §II-B, §II-E; docs/architecture.md §4.2).

* :mod:`~mpic_drake.sequencer.system` -- the :class:`TaskSequencer` LeafSystem and its state.
* :mod:`~mpic_drake.sequencer.conditions` -- the MP conditions C compiled to world-axis checks.
* :mod:`~mpic_drake.sequencer.reactions` -- the reaction MPs and their references.
"""
