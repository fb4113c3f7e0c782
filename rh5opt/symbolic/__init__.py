"""Symbolic rigid-body algorithms on CasADi, named and defined as Pinocchio's.

Every function takes a ``pinocchio.Model`` and either CasADi expressions (returning
expressions) or numbers (returning numpy arrays). Frames are given by name or index,
reference frames as ``"local"``, ``"world"`` or ``"local_world_aligned"``.
"""

from .derivatives import rnea_derivatives
from .dynamics import (aba, center_of_mass, centroidal_momentum, crba, generalized_gravity,
                       nonlinear_effects, rnea)
from .kinematics import (forward_kinematics, frame_acceleration, frame_jacobian,
                         frame_placement, frame_velocity)
from .liegroup import d_difference, d_integrate, difference, integrate

__all__ = [
    "aba", "center_of_mass", "centroidal_momentum", "crba", "d_difference", "d_integrate",
    "difference", "forward_kinematics", "frame_acceleration", "frame_jacobian",
    "frame_placement", "frame_velocity", "generalized_gravity", "integrate",
    "nonlinear_effects", "rnea", "rnea_derivatives",
]
