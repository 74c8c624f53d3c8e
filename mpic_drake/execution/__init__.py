"""A trained task in closed loop: the controller Diagram, the run log, the report and plots.
"""
