"""Knots of the discretized optimal-control problem: contacts, dynamics, residuals, costs."""

from .contacts import Contact
from .costs import Cost, Quadratic, QuadraticBarrier, WeightedQuadratic
from .dynamics import ContactDynamics, ImpulseDynamics
from .knot import KnotFunctions, KnotModel
from .residuals import (CoMPositionResidual, ContactForceResidual, ControlResidual, CoPResidual,
                        FramePlacementResidual, FrameRotationResidual, FrameTranslationResidual,
                        FrameVelocityResidual, FrictionConeResidual, StateResidual,
                        cop_matrix, friction_cone_matrix)

__all__ = [
    "Contact", "Cost", "Quadratic", "QuadraticBarrier", "WeightedQuadratic", "ContactDynamics",
    "ImpulseDynamics", "KnotFunctions", "KnotModel", "CoMPositionResidual",
    "ContactForceResidual", "ControlResidual", "CoPResidual", "FramePlacementResidual",
    "FrameRotationResidual", "FrameTranslationResidual", "FrameVelocityResidual",
    "FrictionConeResidual", "StateResidual", "cop_matrix", "friction_cone_matrix",
]
