"""mpic_drake: DMP-based path planning for model predictive interaction control, on Drake.

Build the system of Gold et al., "DMP-based Path Planning for Model Predictive Interaction
Control": demonstrations are learned as DMPs, organised as Task -> Skill -> MP sequences and
executed by a model predictive path-following interaction controller (MPIC-PF) whose path
progress ``s`` drives the DMP phase. See README.md and docs/architecture.md.
"""

__version__ = "0.1.0"
