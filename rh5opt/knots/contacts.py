"""Rigid contacts of a frame with the environment, as kinematic constraints.

A contact ``c`` constrains the frame's acceleration (``J_c a + a0_c = 0``) during contact
phases, or its velocity after an impact (``J_c v⁺ = -e J_c v⁻``) at impulse knots. The
constraint is written in the contact's reference frame, which is also the frame of its
force: ``"local"``, ``"world"`` or ``"local_world_aligned"`` (Crocoddyl's ``type``).

Drift with Baumgarte stabilization (Crocoddyl's ``ContactModel6D/3D``):

* 6D: ``a0 = a_f + Kp·log6(M_ref⁻¹ M_f) + Kd·v_f`` with the frame's *spatial* local
  acceleration ``a_f`` and velocity ``v_f``;
* 3D: ``a0 = a_f^classical + Kp·R_f(p_f - p_ref)·…`` (see :meth:`Contact.drift`),

rotated into world-aligned axes for the non-local types.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import pinocchio as pin

from rh5opt.symbolic.derivatives import WorldMotions, joint_jacobian, joint_motion_partials
from rh5opt.symbolic.kinematics import KinematicsData, forward_pass, jacobian_columns, reference_name
from rh5opt.symbolic.model import frame_index, frame_parent_and_placement
from rh5opt.symbolic.spatial import SE3, log6, skew
from rh5opt.knots.context import PLACEMENT_SIZE, KnotContext, placement_from_parameter, placement_parameter


def _cross_columns(a, B) -> ca.SX:
    """``a × bⱼ`` for every column ``bⱼ`` of the 3 × n matrix ``B``."""
    return ca.horzcat(*[ca.cross(a, B[:, j]) for j in range(B.shape[1])])


@dataclass(frozen=True)
class Contact:
    """A 6D (placement) or 3D (point) contact on ``frame``.

    ``gains = (Kp, Kd)`` are the Baumgarte gains; the reference placement for ``Kp`` is a
    knot parameter named ``<name>_ref`` (only declared when ``Kp != 0``).
    """

    name: str
    frame: str
    dim: int = 6
    reference: str = "local_world_aligned"
    gains: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self):
        if self.dim not in (3, 6):
            raise ValueError(f"contact {self.name!r}: dim must be 3 or 6, not {self.dim}")
        object.__setattr__(self, "reference", reference_name(self.reference))

    def validate(self, model: pin.Model) -> None:
        """Raise a ``ValueError`` naming this contact when its frame is not in ``model``."""
        try:
            frame_index(model, self.frame)
        except ValueError as exc:
            raise ValueError(f"contact {self.name!r}: {exc}") from exc

    def _frame(self, model, kin):
        joint, iMf = frame_parent_and_placement(model, self.frame)
        return joint, iMf, kin.oMi[joint] * iMf

    def _rotate(self, oMf: SE3, vec6_or_3):
        """Express a local-frame constraint quantity in the contact's reference."""
        if self.reference == "local":
            return vec6_or_3
        R = oMf.R
        if self.dim == 3:
            return ca.mtimes(R, vec6_or_3)
        return ca.vertcat(ca.mtimes(R, vec6_or_3[0:3]), ca.mtimes(R, vec6_or_3[3:6]))

    def jacobian(self, model: pin.Model, q) -> ca.SX:
        """Constraint Jacobian ``J_c`` (dim × nv) in the contact's reference."""
        kin = forward_pass(model, q)
        joint, _, oMf = self._frame(model, kin)
        J = jacobian_columns(model, kin, joint, oMf, "local")
        J = J if self.dim == 6 else J[0:3, :]
        if self.reference == "local":
            return J
        R = oMf.R
        if self.dim == 3:
            return ca.mtimes(R, J)
        return ca.vertcat(ca.mtimes(R, J[0:3, :]), ca.mtimes(R, J[3:6, :]))

    def point_jacobian(self, model: pin.Model, w: WorldMotions) -> tuple[ca.SX, ca.SX]:
        """Linear (of the frame origin) and angular rows of the frame's Jacobian, in the axes
        of ``w`` (3 × nv each)."""
        joint, iMf = frame_parent_and_placement(model, self.frame)
        J = joint_jacobian(model, w, joint)
        J_ang = J[3:6, :]
        return J[0:3, :] - _cross_columns((w.M[joint] * iMf).p, J_ang), J_ang

    def jacobian_from_motions(self, model: pin.Model, w: WorldMotions) -> ca.SX:
        """:meth:`jacobian` from the Jacobian columns of ``w`` (equal; shorter when ``w`` is
        in the free-flyer's frame, whose columns are unit vectors there)."""
        J_lin, J_ang = self.point_jacobian(model, w)
        if self.reference == "local":
            joint, iMf = frame_parent_and_placement(model, self.frame)
            R = (w.M[joint] * iMf).R.T
        else:
            R = w.base.R
        if self.dim == 3:
            return ca.mtimes(R, J_lin)
        return ca.vertcat(ca.mtimes(R, J_lin), ca.mtimes(R, J_ang))

    def force_rotation_jacobian(self, model: pin.Model, w: WorldMotions, force) -> ca.SX:
        """``∂τ/∂δq`` (nv × nv) from the turning of this contact's force with the joint frame.

        RNEA's analytic derivatives hold an external force fixed in its joint's frame. A force
        given in world-aligned axes (``reference`` ``"world"`` or ``"local_world_aligned"``)
        does not turn when a joint below it turns by ``ω``: relative to the body-fixed force,
        it gains ``(λ × ω, n × ω)`` at the frame origin, so ``τ = -Jᵀ fext`` gains
        ``-(J_linᵀ [λ]× + J_angᵀ [n]×) J_ang`` with the frame's point Jacobian. The product is
        the same in any axes; it is formed in those of ``w`` (where the free-flyer's columns
        are unit vectors). Zero for ``"local"`` forces."""
        if self.reference == "local":
            return ca.DM.zeros(model.nv, model.nv)
        J_lin, J_ang = self.point_jacobian(model, w)
        Rt = w.base.R.T
        out = -ca.mtimes(J_lin.T, _cross_columns(ca.mtimes(Rt, force[0:3]), J_ang))
        if self.dim == 6:
            out = out - ca.mtimes(J_ang.T, _cross_columns(ca.mtimes(Rt, force[3:6]), J_ang))
        return out

    def drift(self, ctx: KnotContext, q, v, kin=None, frame: SE3 | None = None) -> ca.SX:
        """The acceleration drift ``a0`` with Baumgarte terms, in the contact's reference.

        ``frame``: the world placement of the frame the placements of ``kin`` are expressed
        in (default: the world itself); the Baumgarte references are moved into it, and
        world-aligned results come out in its axes."""
        model = ctx.model
        if kin is None:
            kin = forward_pass(model, q, v, ca.DM.zeros(model.nv, 1))
        joint, iMf, oMf = self._frame(model, kin)
        vl, wl = iMf.act_inv_motion(*kin.v[joint])
        al, bl = iMf.act_inv_motion(*kin.a[joint])
        Kp, Kd = self.gains
        if self.dim == 6:
            a0 = ca.vertcat(al, bl)
            if Kp:
                ref = self._reference_placement(ctx)
                if frame is not None:
                    ref = frame.inverse() * ref
                lv, lw = log6(ref.inverse() * oMf)
                a0 = a0 + Kp * ca.vertcat(lv, lw)
            if Kd:
                a0 = a0 + Kd * ca.vertcat(vl, wl)
        else:
            a0 = al + ca.cross(wl, vl)  # classical acceleration of the frame origin
            if Kp:
                ref_p = self._reference_point(ctx)
                if frame is not None:
                    ref_p = frame.inverse().act_point(ref_p)
                a0 = a0 + Kp * ca.mtimes(oMf.R.T, oMf.p - ref_p)
            if Kd:
                a0 = a0 + Kd * vl
        return self._rotate(oMf, a0)

    def constraint_acceleration(self, ctx: KnotContext, q, v, a) -> ca.SX:
        """``J_c(q) a + a0_c(q, v)`` through one forward pass with the acceleration ``a``.

        Equal to :meth:`jacobian` times ``a`` plus :meth:`drift`, but as the frame's
        acceleration it needs no Jacobian matrix, so its derivatives are much cheaper.
        """
        kin = forward_pass(ctx.model, q, v, a)
        return self.drift(ctx, q, v, kin)

    def constraint_acceleration_jacobian(self, ctx: KnotContext, w: WorldMotions) -> ca.SX:
        """``∂(J_c a + a0_c)/∂(δq, v)`` (dim × 2nv) at the state of the world motions ``w``
        (from :func:`rh5opt.symbolic.derivatives.world_motions` at ``(q0, v, a)``).

        By the chain rule through the parent joint's world placement, velocity and
        acceleration: :meth:`drift` is differentiated (automatically, a small graph) with
        respect to a world twist ``ε`` displacing the joint and changes ``δv``, ``δa`` of its
        world velocity and acceleration; their analytic derivatives with respect to the state
        (:func:`~rh5opt.symbolic.derivatives.joint_motion_partials`) complete it."""
        model = ctx.model
        joint, _ = frame_parent_and_placement(model, self.frame)
        # Everything in the frame of w (ε, δv, δa too), where the drift map is sparse; rows
        # in world-aligned axes are rotated back at the end.
        bMi = w.M[joint]
        eps, dv, da = ca.SX.sym("eps", 6), ca.SX.sym("dv", 6), ca.SX.sym("da", 6)
        moved = SE3(bMi.R + ca.mtimes(skew(eps[3:6]), bMi.R),
                    bMi.p + eps[0:3] + ca.cross(eps[3:6], bMi.p))
        ov = w.v[joint] + dv
        oa = w.a[joint] - w.a[0] + da  # without gravity, as constraint_acceleration
        n = model.njoints
        kin = KinematicsData(w.kin.joints, [None] * n, [None] * n, [None] * n, [None] * n)
        kin.oMi[joint] = moved
        kin.v[joint] = moved.act_inv_motion(ov[0:3], ov[3:6])
        kin.a[joint] = moved.act_inv_motion(oa[0:3], oa[3:6])
        pert = ca.vertcat(eps, dv, da)
        Phi = ca.substitute(ca.jacobian(self.drift(ctx, None, None, kin, frame=w.base), pert),
                            pert, ca.DM.zeros(18))
        if self.reference != "local":  # world-aligned rows: rotate the 18 columns of Phi,
            R = w.base.R                  # fewer than the 2 nv columns of the product
            Phi = ca.vertcat(*[ca.mtimes(R, Phi[r:r + 3, :]) for r in range(0, self.dim, 3)])
        P_eps, P_v, P_a = Phi[:, 0:6], Phi[:, 6:12], Phi[:, 12:18]
        Jw = joint_jacobian(model, w, joint)
        Vq, Aq, Av = joint_motion_partials(model, w, joint)
        return ca.horzcat(ca.mtimes(P_eps, Jw) + ca.mtimes(P_v, Vq) + ca.mtimes(P_a, Aq),
                          ca.mtimes(P_v, Jw) + ca.mtimes(P_a, Av))

    def constraint_velocity(self, model: pin.Model, q, v) -> ca.SX:
        """``J_c(q) v``: the frame velocity in the contact's reference (impulse constraint)."""
        kin = forward_pass(model, q, v)
        joint, iMf, oMf = self._frame(model, kin)
        vl, wl = iMf.act_inv_motion(*kin.v[joint])
        return self._rotate(oMf, ca.vertcat(vl, wl) if self.dim == 6 else vl)

    def _reference_placement(self, ctx: KnotContext) -> SE3:
        key = self.name + "_ref"
        if key not in ctx.params.slots:
            ctx.param(key, PLACEMENT_SIZE)
        start, _ = ctx.params.slots[key]
        return SE3(*placement_from_parameter(ctx.p[start:start + PLACEMENT_SIZE]))

    def _reference_point(self, ctx: KnotContext):
        key = self.name + "_ref"
        if key not in ctx.params.slots:
            ctx.param(key, 3)
        start, _ = ctx.params.slots[key]
        return ctx.p[start:start + 3]

    def reference_values(self, oMf: pin.SE3) -> dict:
        """Parameter values for the Baumgarte reference from a placement."""
        import numpy as np

        if not self.gains[0]:
            return {}
        if self.dim == 6:
            return {self.name + "_ref": placement_parameter(oMf.rotation, oMf.translation)}
        return {self.name + "_ref": np.asarray(oMf.translation)}

    def local_force_to_joint(self, model: pin.Model, q, force):
        """The contact force as an external force on its parent joint, in that joint's frame
        (Pinocchio's ``fext`` convention)."""
        kin = forward_pass(model, q)
        joint, iMf, oMf = self._frame(model, kin)
        if self.dim == 3:
            f_local = force if self.reference == "local" else ca.mtimes(oMf.R.T, force)
            n_local = ca.DM.zeros(3, 1)
        else:
            f_local, n_local = force[0:3], force[3:6]
            if self.reference != "local":
                f_local, n_local = ca.mtimes(oMf.R.T, f_local), ca.mtimes(oMf.R.T, n_local)
        f, n = iMf.act_force(f_local, n_local)
        return joint, ca.vertcat(f, n)
