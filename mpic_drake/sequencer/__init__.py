"""The Task-Skill-MP sequencer LeafSystem: conditions C, transitions and reactions
(paper §II-B, §II-E).
"""
