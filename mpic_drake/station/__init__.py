"""The simulated work cell: Panda + tool stack + task board, its PD controller, F/T
estimator, snap-fit sockets and visualisation, built from a station config.
"""
