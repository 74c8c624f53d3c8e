"""A trained task in closed loop: planning a run, the execution Diagram and its simulation, the
run log, the report and plots, and the paper's showcases.

* :mod:`~mpic_drake.execution.planning`: generated MPs, goal offsets, the elbow bound.
* :mod:`~mpic_drake.execution.closed_loop`: ``RunOptions``, ``build_closed_loop``, ``simulate``.
* :mod:`~mpic_drake.execution.run_log`: the recorders (in the Context) and the ``RunLog``.
* :mod:`~mpic_drake.execution.report`: the run report and its summary.
* :mod:`~mpic_drake.execution.run`: ``run_trained``; loading a trained task.
* :mod:`~mpic_drake.execution.plots`, :mod:`~mpic_drake.execution.showcases`.
"""
