"""Randomised closed-loop trials of a showcase (``mpic-drake sweep``).

:mod:`~mpic_drake.sweep.sampling` draws each trial's parameters (seeded, per trial),
:mod:`~mpic_drake.sweep.trial` trains the showcase once per demonstration seed and runs and
judges one trial, :mod:`~mpic_drake.sweep.executors` runs the trials (in this process, a local
process pool or Ray), :mod:`~mpic_drake.sweep.summary` summarises them and
:mod:`~mpic_drake.sweep.runner` puts it together. The package sits above
:mod:`mpic_drake.execution` (docs/architecture.md); importing it imports neither Drake nor Ray.
"""
