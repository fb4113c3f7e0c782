"""Configuration-space geometry: ``integrate``, ``difference`` and their Jacobians.

The configuration space is a product of one SE(3) (the free-flyer: position and unit
quaternion) and vector spaces (revolute and prismatic coordinates). Conventions follow
Pinocchio: ``integrate(q, v) = q ⊕ v`` applies the body-frame twist ``v`` with the SE(3)
exponential, ``difference(q0, q1) = q1 ⊖ q0 = log6(M0⁻¹ M1)``, and the Jacobians are those of
``pinocchio.dIntegrate`` / ``pinocchio.dDifference`` (right-trivialized, nv×nv).
"""

from __future__ import annotations

import casadi as ca
import pinocchio as pin

from rh5opt.symbolic._numeric import numeric_or_symbolic
from rh5opt.symbolic.joints import joint_integrate, joint_transform
from rh5opt.symbolic.model import model_info
from rh5opt.symbolic.spatial import SE3, exp6, jexp6, jlog6, log6


def _blocks(model: pin.Model, per_joint) -> ca.SX:
    """Block-diagonal nv×nv matrix from one block per joint."""
    infos = model_info(model)
    out = ca.DM.zeros(model.nv, model.nv)
    out = ca.SX(out) if any(isinstance(b, ca.SX) for b in per_joint) else out
    for J, block in zip(infos, per_joint):
        out[J.idx_v:J.idx_v + J.nv, J.idx_v:J.idx_v + J.nv] = block
    return out


@numeric_or_symbolic(2)
def integrate(model: pin.Model, q, v):
    """``q ⊕ v`` (Pinocchio's ``integrate``)."""
    parts = []
    for J in model_info(model):
        parts.append(joint_integrate(J.kind, q[J.idx_q:J.idx_q + J.nq], v[J.idx_v:J.idx_v + J.nv]))
    return ca.vertcat(*parts)


def _ff_placement(J, q) -> SE3:
    return joint_transform(J.kind, q[J.idx_q:J.idx_q + J.nq])


@numeric_or_symbolic(2)
def difference(model: pin.Model, q0, q1):
    """``q1 ⊖ q0`` (Pinocchio's ``difference``)."""
    parts = []
    for J in model_info(model):
        if J.kind.kind == "free_flyer":
            lin, ang = log6(_ff_placement(J, q0).inverse() * _ff_placement(J, q1))
            parts += [lin, ang]
        else:
            parts.append(q1[J.idx_q:J.idx_q + J.nq] - q0[J.idx_q:J.idx_q + J.nq])
    return ca.vertcat(*parts)


def _tangent_jacobian(model: pin.Model, argument: str, arguments: tuple[str, str], one_dof, free_flyer):
    """The block-diagonal Jacobian of a Lie-group operation with respect to ``argument`` (one
    of ``arguments``): ``one_dof(J)`` for each 1-dof joint's block, ``free_flyer(J)`` for a
    free flyer's."""
    if argument not in arguments:
        raise ValueError(f"argument must be {arguments[0]!r} or {arguments[1]!r}, not {argument!r}")
    return _blocks(model, [free_flyer(J) if J.kind.kind == "free_flyer" else one_dof(J)
                           for J in model_info(model)])


@numeric_or_symbolic(2)
def d_integrate(model: pin.Model, q, v, argument: str = "q"):
    """Jacobian of ``q ⊕ v`` with respect to ``q`` or ``v`` (tangent spaces), as
    ``pinocchio.dIntegrate(..., ARG0/ARG1)``."""

    def free_flyer(J):
        vl, wl = v[J.idx_v:J.idx_v + 3], v[J.idx_v + 3:J.idx_v + 6]
        return exp6(vl, wl).inverse().action() if argument == "q" else jexp6(vl, wl)

    return _tangent_jacobian(model, argument, ("q", "v"), lambda J: ca.DM.eye(J.nv), free_flyer)


@numeric_or_symbolic(2)
def d_difference(model: pin.Model, q0, q1, argument: str = "q0"):
    """Jacobian of ``q1 ⊖ q0`` with respect to ``q0`` or ``q1`` (tangent spaces), as
    ``pinocchio.dDifference(..., ARG0/ARG1)``."""

    def free_flyer(J):
        M = _ff_placement(J, q0).inverse() * _ff_placement(J, q1)
        Jl = jlog6(M)
        return Jl if argument == "q1" else -ca.mtimes(Jl, M.inverse().action())

    sign = 1 if argument == "q1" else -1
    return _tangent_jacobian(model, argument, ("q0", "q1"), lambda J: ca.DM.eye(J.nv) * sign,
                             free_flyer)
