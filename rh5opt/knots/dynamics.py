"""Knot dynamics: contact dynamics, free flight and impulses, with their sensitivities.

Each model solves its equations for the knot's "motion" variable ``a`` (joint accelerations,
or the post-impact velocity for impulses) and the contact forces ``λ`` (impulses ``Λ``), and
exposes the residual whose root they are, for the derivatives by the implicit-function
theorem:

    r(z, a, λ) = 0   ⇒   d(a, λ)/dz = -K⁻¹ ∂r/∂z,   K = ∂r/∂(a, λ) = [[M, -Jᵀ], [J, 0]],

with ``z = (δq, v, u)``. ``r`` stacks the inverse-dynamics residual (RNEA with the contact
forces as external forces) and the contact constraint (the frame acceleration, or velocity
for impulses). Differentiating this residual instead of the symbolic KKT solve keeps the
graphs small (an AD Jacobian of the solve is ~1.75 M instructions for RH5 fixed-arms). The
symbolic graphs give ``∂r/∂z``, ``M`` and ``J``; the dense solve with ``K`` happens in
numbers, batched over knots with LAPACK (``rh5opt.knots.derivatives``), where vectorized
dense linear algebra beats scalar generated code.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from rh5opt.symbolic.derivatives import WorldMotions, rnea_derivatives, world_motions
from rh5opt.symbolic.dynamics import crba, rnea
from rh5opt.symbolic.linalg import cho_solve, cholesky
from rh5opt.knots.context import KnotContext
from rh5opt.knots.contacts import Contact


def actuation_matrix(nv: int, nu: int) -> ca.DM:
    """Floating-base actuation ``τ = S u``: the first ``nv - nu`` coordinates are unactuated."""
    S = np.zeros((nv, nu))
    S[nv - nu:, :] = np.eye(nu)
    return ca.DM(S)


@dataclass
class Solution:
    """Symbolic solution of a knot's dynamics (value only)."""

    a: ca.SX                    # accelerations (running) or post-impact velocity (impulse)
    forces: dict[str, ca.SX]    # per contact: force (N, N·m) or impulse (N·s, N·m·s)


class KKT:
    """Cholesky factorization of ``[[M, Jᵀ], [J, 0]]`` through ``M`` and ``J M⁻¹ Jᵀ``.

    ``M`` is factored with its degrees of freedom in reverse order, leaves of the kinematic
    tree first: there a dof's factor row holds only its ancestors, as ``M`` itself does
    (Featherstone's LTL factorization has no fill-in), while root first fills the blocks
    between branches (the two legs) and the solves with it become dense.
    """

    def __init__(self, M, J):
        n = M.shape[0]
        self._rev = list(range(n - 1, -1, -1))
        self.L = cholesky(M[self._rev, self._rev])
        self.J = J
        if J is not None and J.shape[0]:
            self.MinvJt = self._solve_M(J.T)
            self.Ls = cholesky(ca.mtimes(J, self.MinvJt))
        else:
            self.MinvJt = None

    def _solve_M(self, B):
        return cho_solve(self.L, B[self._rev, :])[self._rev, :]

    def solve(self, b1, b2=None):
        """``(x, y)`` with ``M x - Jᵀ y = b1`` and ``J x = b2``."""
        x1 = self._solve_M(b1)
        if self.MinvJt is None:
            return x1, None
        y = cho_solve(self.Ls, b2 - ca.mtimes(self.J, x1))
        return x1 + ca.mtimes(self.MinvJt, y), y


def _fext(ctx: KnotContext, q, contacts, forces):
    fext = [None] * ctx.model.njoints
    for c, f in zip(contacts, forces):
        joint, w = c.local_force_to_joint(ctx.model, q, f)
        fext[joint] = w if fext[joint] is None else fext[joint] + w
    return fext


def _fext_motion_term(ctx: KnotContext, w, contacts, forces) -> ca.SX:
    """``∂τ/∂δq`` from the contact forces' dependence on ``q`` through the frame they are
    given in (the analytic RNEA derivatives hold ``fext`` fixed in the joint frames)."""
    out = ca.DM.zeros(ctx.model.nv, ctx.model.nv)
    for c, f in zip(contacts, forces):
        out = out + c.force_rotation_jacobian(ctx.model, w, f)
    return out


def _split(contacts, stacked) -> dict[str, ca.SX]:
    out, k = {}, 0
    for c in contacts:
        out[c.name] = stacked[k:k + c.dim, :]
        k += c.dim
    return out


class _Dynamics:
    contacts: list[Contact]

    @property
    def nc(self) -> int:
        return sum(c.dim for c in self.contacts)

    def force_symbols(self, ctx: KnotContext) -> list[ca.SX]:
        return [ctx.force_symbol(c.name, c.dim) for c in self.contacts]

    def kkt_blocks(self, ctx: KnotContext, M=None, motions=None):
        """``M(q0)`` (``crba`` unless given) and the stacked constraint Jacobian ``J(q0)``
        (``None`` without contacts; from ``motions``, the world motions at ``q0``, if given)."""
        M = crba(ctx.model, ctx.q0) if M is None else M
        if not self.contacts:
            return M, None
        if motions is None:
            return M, ca.vertcat(*[c.jacobian(ctx.model, ctx.q0) for c in self.contacts])
        return M, ca.vertcat(*[c.jacobian_from_motions(ctx.model, motions)
                               for c in self.contacts])


class ContactDynamics(_Dynamics):
    """Forward dynamics under rigid contacts (free flight when ``contacts`` is empty)."""

    kind = "contact"

    def __init__(self, contacts: list[Contact], nu: int):
        names = [c.name for c in contacts]
        if len(set(names)) != len(names):
            raise ValueError(f"contact names must be unique, got {names}")
        self.contacts = list(contacts)
        self.nu = nu

    def solve(self, ctx: KnotContext) -> Solution:
        """``a``, ``λ`` from the KKT system at ``(q0, v, u)``."""
        model, q0, v, u = ctx.model, ctx.q0, ctx.v, ctx.u
        S = actuation_matrix(model.nv, self.nu)
        M, J = self.kkt_blocks(ctx)
        b = rnea(model, q0, v, ca.DM.zeros(model.nv, 1))
        a0 = ca.vertcat(*[c.drift(ctx, q0, v) for c in self.contacts]) if self.contacts else None
        a, lam = KKT(M, J).solve(ca.mtimes(S, u) - b, -a0 if a0 is not None else None)
        return Solution(a, _split(self.contacts, lam) if self.contacts else {})

    def residual(self, ctx: KnotContext) -> ca.SX:
        """``[RNEA(q, v, a, fext(λ)) - S u;  J a + a0]`` at the chart point ``q = q0 ⊕ δq``."""
        model, q, v = ctx.model, ctx.q, ctx.v
        forces = self.force_symbols(ctx)
        r1 = rnea(model, q, v, ctx.a, _fext(ctx, q, self.contacts, forces)) \
            - ca.mtimes(actuation_matrix(model.nv, self.nu), ctx.u)
        r2 = [c.constraint_acceleration(ctx, q, v, ctx.a) for c in self.contacts]
        return ca.vertcat(r1, *r2)

    def residual_jacobian(self, ctx: KnotContext) -> tuple[ca.SX, ca.SX, WorldMotions]:
        """``(∂r/∂z, M, w)`` at ``δq = 0``, ``z = (δq, v, u)`` (``w``: the world motions the
        derivatives were built from, for :meth:`kkt_blocks`): the inverse-dynamics rows from the
        analytic RNEA derivatives, the contact rows by the chain rule through the analytic
        derivatives of the contact joints' motions."""
        model, q0, v = ctx.model, ctx.q0, ctx.v
        forces = self.force_symbols(ctx)
        dtau_dq, dtau_dv, M = rnea_derivatives(model, q0, v, ctx.a,
                                               _fext(ctx, q0, self.contacts, forces))
        w = ctx.motions  # (q0, v, a): the same graph as in rnea_derivatives
        if self.contacts:
            dtau_dq = dtau_dq + _fext_motion_term(ctx, w, self.contacts, forces)
        rows = [ca.horzcat(dtau_dq, dtau_dv, -actuation_matrix(model.nv, self.nu))]
        if self.contacts:
            zero_u = ca.DM.zeros(1, self.nu)
            for c in self.contacts:
                rows.append(ca.horzcat(c.constraint_acceleration_jacobian(ctx, w),
                                       ca.repmat(zero_u, c.dim, 1)))
        return ca.vertcat(*rows), M, w


class ImpulseDynamics(_Dynamics):
    """Impact map at touchdown: ``M (v⁺ - v) = Jᵀ Λ``, ``J v⁺ = -e J v``; ``q`` unchanged."""

    kind = "impulse"

    def __init__(self, contacts: list[Contact], restitution: float = 0.0):
        if not contacts:
            raise ValueError("an impulse knot needs at least one contact")
        if not 0.0 <= restitution <= 1.0:
            raise ValueError(f"restitution must lie in [0, 1], not {restitution}")
        self.contacts = list(contacts)
        self.restitution = float(restitution)
        self.nu = 0

    def solve(self, ctx: KnotContext) -> Solution:
        model, v, e = ctx.model, ctx.v, self.restitution
        M, J = self.kkt_blocks(ctx)
        # unknowns (v⁺ - v, Λ): M Δ - Jᵀ Λ = 0, J Δ = -(1 + e) J v
        dv, lam = KKT(M, J).solve(ca.DM.zeros(model.nv, 1), -(1 + e) * ca.mtimes(J, v))
        return Solution(v + dv, _split(self.contacts, lam))

    def residual(self, ctx: KnotContext) -> ca.SX:
        """``[M(q)(v⁺ - v) - Jᵀ Λ;  J v⁺ + e J v]`` with ``ctx.a`` standing for ``v⁺``."""
        model, q, v, e = ctx.model, ctx.q, ctx.v, self.restitution
        forces = self.force_symbols(ctx)
        zero = ca.DM.zeros(model.nv, 1)
        r1 = rnea(model, q, zero, ctx.a - v, _fext(ctx, q, self.contacts, forces), gravity=False)
        r2 = [c.constraint_velocity(model, q, ctx.a) + e * c.constraint_velocity(model, q, v)
              for c in self.contacts]
        return ca.vertcat(r1, *r2)

    def residual_jacobian(self, ctx: KnotContext) -> tuple[ca.SX, ca.SX, WorldMotions]:
        """``(∂r/∂z, M, w)`` at ``δq = 0``, ``z = (δq, v)``: the impact rows from the analytic
        RNEA derivatives (``∂/∂v = -M``), the velocity-constraint rows by automatic
        differentiation."""
        model, q0, v, e = ctx.model, ctx.q0, ctx.v, self.restitution
        forces = self.force_symbols(ctx)
        zero = ca.DM.zeros(model.nv, 1)
        dtau_dq, _, M = rnea_derivatives(model, q0, zero, ctx.a - v,
                                         _fext(ctx, q0, self.contacts, forces), gravity=False)
        w = world_motions(model, q0, zero, ctx.a - v, gravity=False)  # as in rnea_derivatives
        dtau_dq = dtau_dq + _fext_motion_term(ctx, w, self.contacts, forces)
        z = ca.vertcat(ctx.dq, v, ctx.u)
        r2 = ca.vertcat(*[c.constraint_velocity(model, ctx.q, ctx.a)
                          + e * c.constraint_velocity(model, ctx.q, v) for c in self.contacts])
        return ca.vertcat(ca.horzcat(dtau_dq, -M, ca.SX(model.nv, ctx.u.shape[0])),
                          ca.jacobian(r2, z)), M, w
