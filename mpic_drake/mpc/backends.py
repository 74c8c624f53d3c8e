"""The solvers of the MPIC-PF problem behind one interface, chosen by a ``backend`` string.

Every backend has ``solve(problem: MpcProblem, guess: Trajectory, state=None) -> SolveResult``
and a ``name``; the result's ``state`` is what the run's next solve starts from (the controller
keeps it in its Context):

* ``rti`` (default): one Gauss-Newton SQP step per cycle on the OSQP workspace
  (:mod:`mpic_drake.mpc.sqp`).
* ``rti-riccati`` (experimental, issue 13): the same real-time iteration with the compiled
  linearisation (:mod:`mpic_drake.mpc.compiled`) and OSQP's ADMM iteration solved stage by
  stage by a compiled Riccati recursion (:mod:`mpic_drake.mpc.riccati`).
* ``drake-osqp``, ``drake-clarabel``: the same QP as a Drake ``MathematicalProgram``, updated in
  place and solved by Drake's OsqpSolver / ClarabelSolver (:mod:`mpic_drake.mpc.drake_qp`).
* ``snopt``, ``ipopt``: the full multiple-shooting NLP through Drake (:mod:`mpic_drake.mpc.nlp`),
  warm-started; the exact reference, far too slow for the 10 ms loop.
"""

from __future__ import annotations

from mpic_drake.mpc.ocp import MpicModel

BACKENDS = ("rti", "rti-riccati", "drake-osqp", "drake-clarabel", "snopt", "ipopt")


class RtiBackend:
    """Adapter: a :class:`~mpic_drake.mpc.sqp.SqpSolver` with a fixed number of SQP steps."""

    def __init__(self, sqp, sqp_iterations: int = 1):
        self.sqp = sqp
        self.sqp_iterations = int(sqp_iterations)
        self.name = sqp.name

    def solve(self, problem, guess, state=None):
        return self.sqp.solve(problem, guess, max_sqp_iter=self.sqp_iterations, state=state)


def make_solver(backend: str, model: MpicModel, sqp_iterations: int = 1, **options):
    """Builds the solver named ``backend`` for ``model``.

    Args:
        backend: one of :data:`BACKENDS`, or a custom backend: a callable
            ``backend(model, **options)`` that returns the solver (e.g. a wrapper that injects
            solver errors, or another QP solver).
        model: the §4.3 model (with the arm's kinematics and the OCP constants).
        sqp_iterations: Gauss-Newton steps per cycle for the QP backends (1 = RTI).
        **options: passed to the backend (``osqp_settings``, ``reuse_max``, ``reuse_rtol``
            for ``rti``; solver options for the NLP backends).

    Returns:
        An object with ``solve(problem, guess, state=None) -> SolveResult`` and ``name``.

    Raises:
        ValueError: for an unknown backend name.
    """
    if callable(backend):
        return backend(model, **options)
    from mpic_drake.mpc.osqp_workspace import OsqpQpSolver
    from mpic_drake.mpc.sqp import SqpSolver

    if backend == "rti":
        settings = options.get("osqp_settings")
        reuse = {k: options[k] for k in ("reuse_max", "reuse_rtol") if k in options}
        return RtiBackend(SqpSolver(model, lambda qp: OsqpQpSolver(qp, settings, **reuse), "rti"),
                          sqp_iterations)
    if backend == "rti-riccati":
        from mpic_drake.mpc.compiled import CompiledLinearizer
        from mpic_drake.mpc.riccati import AdmmSettings, RiccatiAdmmSolver, warm_up

        warm_up(model)
        settings = options.get("admm_settings") or AdmmSettings()
        return RtiBackend(SqpSolver(model, lambda qp: RiccatiAdmmSolver(qp, settings),
                                    "rti-riccati", linearizer=CompiledLinearizer(model)),
                          sqp_iterations)
    if backend in ("drake-osqp", "drake-clarabel"):
        from mpic_drake.mpc.drake_qp import DrakeQpSolver

        which = backend.split("-")[1]
        return RtiBackend(SqpSolver(model, lambda qp: DrakeQpSolver(qp, which), backend),
                          sqp_iterations)
    if backend in ("snopt", "ipopt"):
        from mpic_drake.mpc.nlp import NlpSolver

        return NlpSolver(model, backend, **options)
    raise ValueError(f"unknown MPC backend '{backend}'; expected one of {', '.join(BACKENDS)}")
