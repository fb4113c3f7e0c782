"""Solvers for chains of knots: DDP, feasibility-driven DDP and box-constrained FDDP.

They know nothing of robots, only of the :class:`~rh5opt.solvers.problem.KnotProblem`
protocol (knot values and derivatives, state manifold operations). They follow Crocoddyl
3.2's ``SolverDDP``, ``SolverFDDP`` and ``SolverBoxFDDP`` step for step, and
:class:`~rh5opt.solvers.crocoddyl_adapter.CrocoddylProblem` lets them solve any Crocoddyl
shooting problem (which is how they are tested against Crocoddyl).
:class:`~rh5opt.solvers.augmented_lagrangian.AugmentedLagrangian` adds hard inequality
constraints on top of any of them (an augmented-Lagrangian outer loop). They are the
reference implementation; :class:`~rh5opt.solvers.native.NativeFDDP` is the same FDDP /
box-FDDP solved in C on a problem that offers a native view, and :func:`make_solver`
chooses between them from one :class:`SolverSettings`.
"""

from rh5opt.solvers.box_qp import BoxQPSolution, solve_box_qp
from rh5opt.solvers.ddp import DDP, IterationRecord, SolveResult, VerboseCallback
from rh5opt.solvers.fddp import FDDP, BoxFDDP
from rh5opt.solvers.augmented_lagrangian import (AugmentedLagrangian, ConstrainedKnotProblem,
                                                 ConstrainedSolveResult, ConstraintBlock)
from rh5opt.solvers.factory import make_solver
from rh5opt.solvers.native import NativeFDDP
from rh5opt.solvers.problem import KnotDerivatives, KnotProblem, check_problem
from rh5opt.solvers.settings import SolverSettings

__all__ = [
    "AugmentedLagrangian",
    "ConstrainedKnotProblem",
    "ConstrainedSolveResult",
    "ConstraintBlock",
    "DDP",
    "FDDP",
    "BoxFDDP",
    "BoxQPSolution",
    "IterationRecord",
    "KnotDerivatives",
    "KnotProblem",
    "NativeFDDP",
    "SolverSettings",
    "SolveResult",
    "VerboseCallback",
    "check_problem",
    "make_solver",
    "solve_box_qp",
]
