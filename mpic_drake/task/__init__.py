"""The Task -> Skill -> MP data model (paper §II-B, eq. (3)), its YAML files and the skill
library.
"""
