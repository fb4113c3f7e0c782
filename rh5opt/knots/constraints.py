"""Bounded residuals as hard constraints: the augmented-Lagrangian terms of a knot.

A barrier cost ``w · ½‖r − clip(r, lb, ub)‖²`` (:class:`~rh5opt.knots.costs.QuadraticBarrier`)
states the constraint ``lb ≤ r ≤ ub`` softly. For a constrained solver each finite bound
becomes a one-sided row of ``c(r) ≤ 0``,

    c = (lb_i − r_i for the rows with a finite lower bound,  r_j − ub_j for those with a
         finite upper bound)

(rows with two infinite bounds are dropped), and the knot carries the augmented-Lagrangian
term of Powell–Hestenes–Rockafellar for ``c ≤ 0``,

    ½ Σ ρ_i · max(c_i + s_i, 0)²,     s = λ / ρ,

as a quadratic barrier (bounds ``(−∞, 0]``) on the residual ``√ρ ⊙ (c + s)``. The shift
``s`` and the penalty ``ρ`` are knot parameters (``<term>.shift``, ``<term>.rho``), so a
solver updates multipliers and penalties with ``set_knot_parameters`` and nothing is
recompiled. With ``s = 0`` and ``ρ = w`` the term equals the barrier cost it replaces
(for ``lb < ub``), which is how the constrained solver starts. The constant ``−½ Σ ρ s²``
of the PHR function is left out: it does not change the minimizer.

The multiplier that this term stands for is ``λ⁺ = ρ max(c + s, 0)`` (the gradient of the
term with respect to ``c``); on running knots the knot's cost is ``dt · Σ``, so the
multiplier of the constraint in the Lagrangian ``Σ dt·l + μᵀ c`` is ``μ = dt · λ⁺``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from rh5opt.knots.costs import Cost, QuadraticBarrier
from rh5opt.knots.residuals import Residual


def one_sided_rows(lb: np.ndarray, ub: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the rows with a finite lower bound and of those with a finite upper bound."""
    lb, ub = np.asarray(lb, dtype=float).ravel(), np.asarray(ub, dtype=float).ravel()
    return np.flatnonzero(np.isfinite(lb)), np.flatnonzero(np.isfinite(ub))


@dataclass
class AugmentedLagrangianResidual(Residual):
    """``√ρ ⊙ (c(r) + s)`` of the one-sided rows ``c ≤ 0`` of ``lb ≤ r ≤ ub`` (module docstring).

    ``inner`` is the bounded residual (friction cone, CoP, ``x ⊖ x_neutral`` of the joint
    limits, ...); its own parameters keep their names. ``rho`` is the initial penalty of
    every row (the parameter default), ``> 0``.
    """

    inner: Residual
    lb: np.ndarray
    ub: np.ndarray
    rho: float = 1.0
    lower: np.ndarray = field(init=False, repr=False)
    upper: np.ndarray = field(init=False, repr=False)

    def __post_init__(self):
        self.lb = np.asarray(self.lb, dtype=float).ravel()
        self.ub = np.asarray(self.ub, dtype=float).ravel()
        if self.lb.shape != self.ub.shape or np.any(self.lb > self.ub):
            raise ValueError("constraint bounds must have equal sizes and lb ≤ ub")
        if not (np.isfinite(self.rho) and self.rho > 0):
            raise ValueError(f"the initial penalty must be a positive number, not {self.rho!r}")
        self.lower, self.upper = one_sided_rows(self.lb, self.ub)
        self.nr = int(self.lower.size + self.upper.size)
        if self.nr == 0:
            raise ValueError("a constraint needs at least one finite bound")
        self.needs_controls = self.inner.needs_controls

    def validate(self, model, contacts):
        self.inner.validate(model, contacts)

    def constraint(self, r: ca.SX) -> ca.SX:
        """``c(r)``: the one-sided rows, lower-bound rows first."""
        lo, up = self.lower.tolist(), self.upper.tolist()
        parts = []
        if lo:
            parts.append(ca.DM(self.lb[self.lower]) - r[lo])
        if up:
            parts.append(r[up] - ca.DM(self.ub[self.upper]))
        return ca.vertcat(*parts)

    def expr(self, ctx, name):
        c = self.constraint(self.inner.expr(ctx, name))
        shift = ctx.param(name + ".shift", self.nr)
        rho = ctx.param(name + ".rho", self.nr)
        return ca.sqrt(rho) * (c + shift)

    def parameter_fields(self):
        return ("rho",)

    def parameters(self, name):
        return {**self.inner.parameters(name), name + ".shift": np.zeros(self.nr),
                name + ".rho": np.full(self.nr, float(self.rho))}


def is_constraint_term(cost: Cost, kind: str) -> bool:
    """Whether a cost term of a knot of ``kind`` is a constraint in hard mode.

    The rule of the Ipopt transcription's hard mode: a quadratic-barrier term with a
    positive weight and at least one finite bound; terms that read controls or forces are
    empty (zero) on terminal knots and are left alone there.
    """
    if not isinstance(cost.activation, QuadraticBarrier) or cost.weight <= 0:
        return False
    if kind == "terminal" and cost.residual.needs_controls:
        return False
    lo, up = one_sided_rows(cost.activation.lb, cost.activation.ub)
    return bool(lo.size + up.size)


def augmented_lagrangian_cost(cost: Cost) -> Cost:
    """The augmented-Lagrangian term replacing a barrier cost term (same name).

    Its initial penalty is the barrier's weight, so that with zero shifts it is that term.
    """
    res = AugmentedLagrangianResidual(cost.residual, cost.activation.lb, cost.activation.ub,
                                      rho=cost.weight)
    return Cost(cost.name, res, QuadraticBarrier(np.full(res.nr, -np.inf), np.zeros(res.nr)), 1.0)
