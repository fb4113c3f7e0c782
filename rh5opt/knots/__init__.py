"""Knots of the discretized optimal-control problem: contacts, dynamics, residuals, costs."""

from .contacts import Contact
from .costs import Cost, Linear, Quadratic, QuadraticBarrier, WeightedQuadratic
from .dynamics import ContactDynamics, ImpulseDynamics
from .knot import KnotFunctions, KnotModel
from .assembly import Derivatives, KnotValues, assemble, evaluate
from .evaluation import evaluate_knot
from .residuals import (CoMPositionResidual, ContactForceResidual, ControlResidual, CoPResidual,
                        FramePlacementResidual, FrameRotationResidual, FrameTranslationResidual,
                        FrameVelocityResidual, FrictionConeResidual, StateResidual,
                        TangentLinearResidual, WrenchConeResidual, cop_matrix, friction_cone_matrix, wrench_cone_matrix)

__all__ = [
    "Contact", "Cost", "Linear", "Quadratic", "QuadraticBarrier", "WeightedQuadratic", "ContactDynamics",
    "ImpulseDynamics", "KnotFunctions", "KnotModel", "Derivatives", "KnotValues", "assemble",
    "evaluate", "evaluate_knot", "CoMPositionResidual",
    "ContactForceResidual", "ControlResidual", "CoPResidual", "FramePlacementResidual",
    "FrameRotationResidual", "FrameTranslationResidual", "FrameVelocityResidual",
    "FrictionConeResidual", "StateResidual", "TangentLinearResidual", "WrenchConeResidual", "cop_matrix",
    "friction_cone_matrix", "wrench_cone_matrix",
]
