"""Tangent-space Jacobians ``∂r/∂δq`` of residuals of the configuration alone, at ``δq = 0``.

Automatic differentiation of a frame residual through the forward kinematics (``q0 ⊕ δq``
down the chain, then ``log6``) builds a derivative graph several times the size of the
residual, and for a swing foot's placement it was the largest cost block of a knot. Here the
chain rule goes through the frame's parent joint instead, as the contact rows of the dynamics
do (:meth:`rh5opt.knots.contacts.Contact.constraint_acceleration_jacobian`):

* a world twist ``ε`` (in the axes of the knot's :class:`~rh5opt.symbolic.derivatives.WorldMotions`,
  the free-flyer's frame at ``q0``) displaces the joint, ``M(ε) = (I + [ε]) M``; the residual of
  the displaced frame is differentiated automatically with respect to the six entries of ``ε``
  (a small graph), giving ``P = ∂r/∂ε``;
* the joint's Jacobian columns in those axes, ``J`` (unit vectors for the free-flyer), map
  ``δq`` to ``ε``; so ``∂r/∂δq = P J``.

The centre of mass uses Pinocchio's ``jacobianCenterOfMass`` recursion: the column of a joint
degree of freedom ``s = (s_v, s_ω)`` is ``(m_sub / m)(s_v + s_ω × c_sub)`` with the mass and
centre of mass of the subtree it carries.
"""

from __future__ import annotations

from collections.abc import Callable

import casadi as ca
import pinocchio as pin

from rh5opt.symbolic.derivatives import WorldMotions, joint_jacobian
from rh5opt.symbolic.model import frame_parent_and_placement
from rh5opt.symbolic.spatial import SE3, skew

__all__ = ["com_tangent_jacobian", "frame_tangent_jacobian"]


def frame_tangent_jacobian(model: pin.Model, w: WorldMotions, frame: str,
                           of_placement: Callable[[ca.SX, ca.SX], ca.SX]) -> ca.SX:
    """``∂r/∂δq`` (nr × nv) of ``r = of_placement(R, p)``, a function of the frame's world
    placement, at the configuration of ``w``."""
    joint, iMf = frame_parent_and_placement(model, frame)
    if joint == 0:  # a frame of the universe does not move
        n_rows = of_placement(ca.DM.eye(3), ca.DM.zeros(3, 1)).shape[0]
        return ca.SX(n_rows, model.nv)
    bMi = w.M[joint]
    eps = ca.SX.sym("eps", 6)
    moved = w.base * SE3(bMi.R + ca.mtimes(skew(eps[3:6]), bMi.R),
                         bMi.p + eps[0:3] + ca.cross(eps[3:6], bMi.p)) * iMf
    P = ca.substitute(ca.jacobian(of_placement(moved.R, moved.p), eps), eps, ca.DM.zeros(6))
    return ca.mtimes(P, joint_jacobian(model, w, joint))


def com_tangent_jacobian(model: pin.Model, w: WorldMotions) -> ca.SX:
    """``∂c/∂δq`` (3 × nv) of the centre of mass in world axes at the configuration of ``w``."""
    n = model.njoints
    mass = [0.0] * n
    moment: list = [ca.DM.zeros(3, 1)] * n  # Σ m_i c_i of each subtree, in the axes of w
    for J in reversed(w.kin.joints):  # children before parents
        i = J.index
        m = float(J.inertia.mass)
        mass[i] += m
        if m:
            moment[i] = moment[i] + m * w.M[i].act_point(J.inertia.c)
        if J.parent > 0:
            mass[J.parent] += mass[i]
            moment[J.parent] = moment[J.parent] + moment[i]
    total = sum(float(J.inertia.mass) for J in w.kin.joints)
    cols = [ca.DM.zeros(3, 1)] * model.nv
    for J in w.kin.joints:
        i = J.index
        if mass[i] == 0.0:
            continue
        c_sub = moment[i] / mass[i]
        for c in range(J.nv):
            s = w.J[i][:, c]
            cols[J.idx_v + c] = (mass[i] / total) * (s[0:3] + ca.cross(s[3:6], c_sub))
    return ca.mtimes(w.base.R, ca.horzcat(*cols))
