"""Knots of the discretized optimal-control problem: contacts, dynamics, residuals, costs."""

from rh5opt.knots.contacts import Contact
from rh5opt.knots.costs import Cost, Linear, Quadratic, QuadraticBarrier, WeightedQuadratic
from rh5opt.knots.dynamics import ContactDynamics, ImpulseDynamics
from rh5opt.knots.knot import KnotFunctions, KnotModel
from rh5opt.knots.derivatives import Derivatives, KnotValues, knot_derivatives, evaluate
from rh5opt.knots.evaluation import evaluate_knot
from rh5opt.knots.residuals import (CoMPositionResidual, ContactForceResidual, ControlResidual, CoPResidual,
                        FramePlacementResidual, FrameRotationResidual, FrameTranslationResidual,
                        FrameVelocityResidual, FrictionConeResidual, StateResidual,
                        TangentLinearResidual, WrenchConeResidual, cop_matrix, friction_cone_matrix, wrench_cone_matrix)

__all__ = [
    "Contact", "Cost", "Linear", "Quadratic", "QuadraticBarrier", "WeightedQuadratic", "ContactDynamics",
    "ImpulseDynamics", "KnotFunctions", "KnotModel", "Derivatives", "KnotValues", "knot_derivatives",
    "evaluate", "evaluate_knot", "CoMPositionResidual",
    "ContactForceResidual", "ControlResidual", "CoPResidual", "FramePlacementResidual",
    "FrameRotationResidual", "FrameTranslationResidual", "FrameVelocityResidual",
    "FrictionConeResidual", "StateResidual", "TangentLinearResidual", "WrenchConeResidual", "cop_matrix",
    "friction_cone_matrix", "wrench_cone_matrix",
]
