"""Activations and costs: ``cost = weight · activation(residual)`` (Crocoddyl's composition).

An activation gives its value, gradient and the diagonal of its Gauss-Newton Hessian with
respect to the residual; a knot's cost derivatives are then ``Lz = w Rzᵀ ∂a/∂r`` and
``Lzz = w Rzᵀ diag(∂²a/∂r²) Rz``, exactly as Crocoddyl forms them.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from rh5opt.knots.residuals import Residual


class Activation:
    """``a(r)`` with gradient and (diagonal) Hessian.

    An activation whose numbers are knot parameters (e.g. :class:`WeightedQuadratic`'s
    weights) names those fields in :meth:`parameter_fields`, gives their values in
    :meth:`parameters` and returns the symbolic twin the knot functions use from
    :meth:`with_parameters`; the structure key leaves those fields out (see
    :meth:`Cost.parameter_fields`).
    """

    def parameter_fields(self) -> tuple[str, ...]:
        return ()

    def parameters(self, name: str) -> dict[str, np.ndarray]:
        return {}

    def with_parameters(self, ctx, name: str) -> Activation:
        return self

    def value(self, r):
        raise NotImplementedError

    def gradient(self, r):
        raise NotImplementedError

    def hessian_diagonal(self, r):
        raise NotImplementedError


class Quadratic(Activation):
    """``½‖r‖²``."""

    def value(self, r):
        return 0.5 * ca.dot(r, r)

    def gradient(self, r):
        return r

    def hessian_diagonal(self, r):
        return ca.DM.ones(r.shape[0], 1)


class Linear(Activation):
    """``Σ rᵢ``: a linear term (gradient ones, Hessian zero), e.g. ``g·d`` as a residual of
    one row."""

    def value(self, r):
        return ca.sum1(r)

    def gradient(self, r):
        return ca.DM.ones(r.shape[0], 1)

    def hessian_diagonal(self, r):
        return ca.DM.zeros(r.shape[0], 1)


@dataclass
class WeightedQuadratic(Activation):
    """``½ Σ wᵢ rᵢ²`` (``weights`` are the ``wᵢ``, i.e. already squared ω)."""

    weights: np.ndarray

    def __post_init__(self):
        self.weights = np.asarray(self.weights, dtype=float).ravel()
        if np.any(self.weights < 0) or not np.all(np.isfinite(self.weights)):
            raise ValueError("activation weights must be finite and non-negative")
        #: Which weights are not zero: the code's structure (a zero weight stays a constant
        #: zero, so its rows fold away as before weights were parameters: 4 % fewer
        #: instructions in J2's derivatives); the values of the others are the parameter.
        self.support = tuple(bool(w != 0.0) for w in self.weights)

    def _w(self, r):
        if self.weights.size != r.shape[0]:
            raise ValueError(f"weighted quadratic activation has {self.weights.size} weights "
                             f"for a residual of size {r.shape[0]}")
        return ca.DM(self.weights)

    def parameter_fields(self):
        return ("weights",)

    def parameters(self, name):
        return {name + ".activation": self.weights[np.array(self.support, dtype=bool)]}

    def with_parameters(self, ctx, name):
        p = ctx.param(name + ".activation", sum(self.support))
        entries, k = [], 0
        for nonzero in self.support:
            entries.append(p[k] if nonzero else ca.SX.zeros(1, 1))
            k += nonzero
        return _SymbolicWeightedQuadratic(ca.vertcat(*entries) if entries else ca.SX(0, 1))

    def value(self, r):
        return 0.5 * ca.dot(self._w(r), r * r)

    def gradient(self, r):
        return self._w(r) * r

    def hessian_diagonal(self, r):
        return self._w(r)


class _SymbolicWeightedQuadratic(WeightedQuadratic):
    """:class:`WeightedQuadratic` with its weights a knot parameter (a CasADi symbol)."""

    def __init__(self, weights: ca.SX):
        self.weights = weights

    def _w(self, r):
        if self.weights.shape[0] != r.shape[0]:
            raise ValueError(f"weighted quadratic activation has {self.weights.shape[0]} weights "
                             f"for a residual of size {r.shape[0]}")
        return self.weights


@dataclass
class QuadraticBarrier(Activation):
    """``½‖r - clip(r, lb, ub)‖²``: zero inside the bounds, quadratic outside."""

    lb: np.ndarray
    ub: np.ndarray

    def __post_init__(self):
        self.lb = np.asarray(self.lb, dtype=float).ravel()
        self.ub = np.asarray(self.ub, dtype=float).ravel()
        if self.lb.shape != self.ub.shape or np.any(self.lb > self.ub):
            raise ValueError("barrier bounds must have equal sizes and lb ≤ ub")

    def _excess(self, r):
        if self.lb.size != r.shape[0]:
            raise ValueError(f"barrier has {self.lb.size} bounds for a residual of size {r.shape[0]}")
        parts = []
        for i in range(r.shape[0]):
            e = 0
            if np.isfinite(self.lb[i]):
                e = e + ca.fmin(r[i] - self.lb[i], 0)
            if np.isfinite(self.ub[i]):
                e = e + ca.fmax(r[i] - self.ub[i], 0)
            parts.append(e)
        return ca.vertcat(*parts)

    def value(self, r):
        e = self._excess(r)
        return 0.5 * ca.dot(e, e)

    def gradient(self, r):
        return self._excess(r)

    def hessian_diagonal(self, r):
        """1 where the residual is outside *or on* a bound, else 0.

        On the bound the curvature is a matter of convention; Crocoddyl counts it as active
        (``≤`` / ``≥``), and so do we: an impulse at rest gives residuals exactly on their
        bounds, where the two conventions would send the solvers down different paths.
        """
        parts = []
        for i in range(r.shape[0]):
            h = 0
            if np.isfinite(self.lb[i]) and np.isfinite(self.ub[i]) and self.lb[i] == self.ub[i]:
                h = 1
            else:
                if np.isfinite(self.lb[i]):
                    h = h + ca.if_else(r[i] <= self.lb[i], 1, 0)
                if np.isfinite(self.ub[i]):
                    h = h + ca.if_else(r[i] >= self.ub[i], 1, 0)
            parts.append(h)
        return ca.vertcat(*parts)


@dataclass
class Cost:
    """A named cost term: ``weight · activation(residual)``."""

    name: str
    residual: Residual
    activation: Activation
    weight: float = 1.0

    def __post_init__(self):
        if not np.isfinite(self.weight) or self.weight < 0:
            raise ValueError(f"cost {self.name!r}: weight must be finite and ≥ 0, not {self.weight}")

    def parameter_fields(self) -> tuple[str, ...]:
        """The fields that reach the knot functions as knot parameters, not as constants: a
        positive weight (``<name>.weight``; a zero weight stays a constant, so that the term
        vanishes from the compiled code). :func:`rh5opt.knots.compiled.structure_key` leaves
        these fields out, of this object and likewise of its residual and activation, so that a
        new weight or reference is a new parameter vector, never a rebuild; the same answer
        decides :meth:`symbols`, and tests/test_knot_parameters.py checks, for every term of
        the test robot's structures, that changing such a field changes neither the key nor
        the generated functions."""
        return ("weight",) if self.weight > 0 else ()

    def parameters(self) -> dict[str, np.ndarray]:
        """Default values of every knot parameter this term declares (its residual's
        references, its activation's numbers, its weight)."""
        out = dict(self.residual.parameters(self.name))
        out.update(self.activation.parameters(self.name))
        if "weight" in self.parameter_fields():
            out[self.name + ".weight"] = np.array([float(self.weight)])
        return out

    def symbols(self, ctx) -> tuple[Activation, ca.SX | float]:
        """The activation and weight as a knot's functions read them (declaring their
        parameters in ``ctx``; call after the residual's expression, the layout's order)."""
        act = self.activation.with_parameters(ctx, self.name)
        if "weight" in self.parameter_fields():
            return act, ctx.param(self.name + ".weight", 1)
        return act, self.weight
