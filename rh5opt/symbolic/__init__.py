"""Symbolic rigid-body algorithms on CasADi, named and defined as Pinocchio's.

Every function takes a ``pinocchio.Model`` and either CasADi expressions (returning
expressions) or numbers (returning numpy arrays). Frames are given by name or index,
reference frames as ``"local"``, ``"world"`` or ``"local_world_aligned"``.
"""

from rh5opt.symbolic.derivatives import rnea_derivatives
from rh5opt.symbolic.dynamics import (aba, center_of_mass, centroidal_momentum, crba, generalized_gravity,
                       nonlinear_effects, rnea)
from rh5opt.symbolic.kinematics import (forward_kinematics, frame_acceleration, frame_jacobian,
                         frame_placement, frame_velocity)
from rh5opt.symbolic.liegroup import d_difference, d_integrate, difference, integrate

__all__ = [
    "aba", "center_of_mass", "centroidal_momentum", "crba", "d_difference", "d_integrate",
    "difference", "forward_kinematics", "frame_acceleration", "frame_jacobian",
    "frame_placement", "frame_velocity", "generalized_gravity", "integrate",
    "nonlinear_effects", "rnea", "rnea_derivatives",
]
