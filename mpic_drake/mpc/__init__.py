"""MPIC-PF: model predictive interaction control for path following (paper §II-A, §II-D, §II-E).

* :mod:`~mpic_drake.mpc.ocp`: state layout, OCP constants, per-knot MP data (9)-(10), the §4.3
  model; :mod:`~mpic_drake.mpc.cost`: the stage cost (11).
* :mod:`~mpic_drake.mpc.linearize`: the Gauss-Newton blocks of one linearisation;
  :mod:`~mpic_drake.mpc.qp`: the fixed-pattern sparse QP they fill;
  :mod:`~mpic_drake.mpc.osqp_workspace`: OSQP on it; :mod:`~mpic_drake.mpc.sqp`: the SQP / RTI.
* :mod:`~mpic_drake.mpc.drake_qp`: the same QP through Drake's OsqpSolver / ClarabelSolver.
* :mod:`~mpic_drake.mpc.nlp`: the exact multiple-shooting NLP through SNOPT / IPOPT.
* :mod:`~mpic_drake.mpc.backends`: ``make_solver(backend, model)``, one interface for all.
* :mod:`~mpic_drake.mpc.controller`: the :class:`MpicPfController` LeafSystem.
* :mod:`~mpic_drake.mpc.model_plant`, :mod:`~mpic_drake.mpc.problems`: the model as a plant and
  hand-made MP sequences for tests and ``mpic-drake bench mpc`` (:mod:`~mpic_drake.cli.bench_mpc`).
"""

from mpic_drake.mpc.backends import BACKENDS, make_solver
from mpic_drake.mpc.controller import MpicPfController
from mpic_drake.mpc.ocp import MpicModel, OcpConfig, Trajectory

__all__ = ["BACKENDS", "MpicModel", "MpicPfController", "OcpConfig", "Trajectory",
           "make_solver"]
