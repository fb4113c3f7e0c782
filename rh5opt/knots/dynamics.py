"""Knot dynamics: contact dynamics, free flight and impulses, with their sensitivities.

Each model solves its equations for the knot's "motion" variable ``a`` (joint accelerations,
or the post-impact velocity for impulses) and the contact forces ``λ`` (impulses ``Λ``), and
gives their derivatives with respect to ``z = (δq, v, u)`` by the implicit-function theorem:

    r(z, a, λ) = 0   ⇒   d(a, λ)/dz = -K⁻¹ ∂r/∂z,   K = ∂r/∂(a, λ) = [[M, -Jᵀ], [J, 0]].

``r`` stacks the inverse-dynamics residual (RNEA with the contact forces as external forces)
and the contact constraint. Differentiating this residual instead of the symbolic KKT solve
keeps the graphs small (an AD Jacobian of the solve is ~1.75 M instructions for RH5
fixed-arms); the KKT matrix is factorized once per knot (Cholesky of ``M`` and of the Schur
complement ``J M⁻¹ Jᵀ``) and reused for the solve and every sensitivity.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..symbolic.dynamics import crba, rnea
from ..symbolic.linalg import cho_solve, cholesky
from .context import KnotContext
from .contacts import Contact


def actuation_matrix(nv: int, nu: int) -> ca.DM:
    """Floating-base actuation ``τ = S u``: the first ``nv - nu`` coordinates are unactuated."""
    S = np.zeros((nv, nu))
    S[nv - nu:, :] = np.eye(nu)
    return ca.DM(S)


@dataclass
class Solved:
    """Solution of a knot's dynamics and its sensitivities with respect to (δq, v, u)."""

    a: ca.SX
    forces: dict[str, ca.SX]
    da: ca.SX                    # nv × (2nv + nu)
    dforces: dict[str, ca.SX]    # each dim × (2nv + nu)
    extra: dict = field(default_factory=dict)


class KKT:
    """Cholesky factorization of ``[[M, Jᵀ], [J, 0]]`` through ``M`` and ``J M⁻¹ Jᵀ``."""

    def __init__(self, M, J):
        self.L = cholesky(M)
        self.J = J
        if J is not None and J.shape[0]:
            self.MinvJt = cho_solve(self.L, J.T)
            self.Ls = cholesky(ca.mtimes(J, self.MinvJt))
        else:
            self.MinvJt = None

    def solve(self, b1, b2=None):
        """``(x, y)`` with ``M x - Jᵀ y = b1`` and ``J x = b2``."""
        x1 = cho_solve(self.L, b1)
        if self.MinvJt is None:
            return x1, None
        y = cho_solve(self.Ls, b2 - ca.mtimes(self.J, x1))
        return x1 + ca.mtimes(self.MinvJt, y), y


def _stack_forces(ctx: KnotContext, contacts: list[Contact]):
    syms = [ctx.force_symbol(c.name, c.dim) for c in contacts]
    return syms, (ca.vertcat(*syms) if syms else ca.SX(0, 1))


def _fext(ctx: KnotContext, q, contacts, forces):
    fext = [None] * ctx.model.njoints
    for c, f in zip(contacts, forces):
        joint, w = c.local_force_to_joint(ctx.model, q, f)
        fext[joint] = w if fext[joint] is None else fext[joint] + w
    return fext


def _split(contacts, stacked):
    out, k = {}, 0
    for c in contacts:
        out[c.name] = stacked[k:k + c.dim, :]
        k += c.dim
    return out


class ContactDynamics:
    """Forward dynamics under rigid contacts (free flight when ``contacts`` is empty)."""

    kind = "contact"

    def __init__(self, contacts: list[Contact], nu: int):
        names = [c.name for c in contacts]
        if len(set(names)) != len(names):
            raise ValueError(f"contact names must be unique, got {names}")
        self.contacts = list(contacts)
        self.nu = nu

    @property
    def nc(self) -> int:
        return sum(c.dim for c in self.contacts)

    def solve(self, ctx: KnotContext) -> Solved:
        model, q0, v, u = ctx.model, ctx.q0, ctx.v, ctx.u
        nv = model.nv
        S = actuation_matrix(nv, self.nu)
        zero = ca.DM.zeros(nv, 1)
        # Value: a, λ from the KKT system at (q0, v, u).
        M = crba(model, q0)
        b = rnea(model, q0, v, zero)
        tau = ca.mtimes(S, u)
        J = ca.vertcat(*[c.jacobian(model, q0) for c in self.contacts]) if self.contacts else None
        a0 = ca.vertcat(*[c.drift(ctx, q0, v) for c in self.contacts]) if self.contacts else None
        kkt = KKT(M, J)
        a, lam = kkt.solve(tau - b, -a0 if a0 is not None else None)
        # Sensitivities from the residual r(δq, v, u, A, Λ) = 0.
        syms, Lam = _stack_forces(ctx, self.contacts)
        q = ctx.q
        fext = _fext(ctx, q, self.contacts, syms)
        r1 = rnea(model, q, v, ctx.a, fext) - ca.mtimes(S, u)
        z = ca.vertcat(ctx.dq, v, u)
        dr1 = ca.jacobian(r1, z)
        if self.contacts:
            Jq = ca.vertcat(*[c.jacobian(model, q) for c in self.contacts])
            a0q = ca.vertcat(*[c.drift(ctx, q, v) for c in self.contacts])
            r2 = ca.mtimes(Jq, ctx.a) + a0q
            dr2 = ca.jacobian(r2, z)
        else:
            dr2 = None
        sub_from = [ctx.dq, ctx.a] + ([Lam] if self.contacts else [])
        sub_to = [ca.DM.zeros(nv), a] + ([lam] if self.contacts else [])
        dr1 = ca.substitute(dr1, ca.vertcat(*sub_from), ca.vertcat(*sub_to))
        if dr2 is not None:
            dr2 = ca.substitute(dr2, ca.vertcat(*sub_from), ca.vertcat(*sub_to))
        # K [da; dλ] = -[dr1; dr2] with K = [[M, -Jᵀ], [J, 0]] → solve(b1=-dr1, b2=-dr2)
        da, dlam = kkt.solve(-dr1, -dr2 if dr2 is not None else None)
        forces = _split(self.contacts, lam) if self.contacts else {}
        dforces = _split(self.contacts, dlam) if self.contacts else {}
        return Solved(a, forces, da, dforces, {"tau": tau})


class ImpulseDynamics:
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

    @property
    def nc(self) -> int:
        return sum(c.dim for c in self.contacts)

    def solve(self, ctx: KnotContext) -> Solved:
        model, q0, v = ctx.model, ctx.q0, ctx.v
        nv, e = model.nv, self.restitution
        M = crba(model, q0)
        J = ca.vertcat(*[c.jacobian(model, q0) for c in self.contacts])
        kkt = KKT(M, J)
        # unknowns (v⁺ - v, Λ): M Δ - Jᵀ Λ = 0, J Δ = -(1 + e) J v
        dv, lam = kkt.solve(ca.DM.zeros(nv, 1), -(1 + e) * ca.mtimes(J, v))
        vplus = v + dv
        syms, Lam = _stack_forces(ctx, self.contacts)
        q = ctx.q
        fext = _fext(ctx, q, self.contacts, syms)
        r1 = rnea(model, q, ca.DM.zeros(nv, 1), ctx.a - v, fext, gravity=False)
        Jq = ca.vertcat(*[c.jacobian(model, q) for c in self.contacts])
        r2 = ca.mtimes(Jq, ctx.a) + e * ca.mtimes(Jq, v)
        z = ca.vertcat(ctx.dq, v, ctx.u)
        sub_from = ca.vertcat(ctx.dq, ctx.a, Lam)
        sub_to = ca.vertcat(ca.DM.zeros(nv), vplus, lam)
        dr1 = ca.substitute(ca.jacobian(r1, z), sub_from, sub_to)
        dr2 = ca.substitute(ca.jacobian(r2, z), sub_from, sub_to)
        dvp, dlam = kkt.solve(-dr1, -dr2)
        return Solved(vplus, _split(self.contacts, lam), dvp, _split(self.contacts, dlam))
