"""One knot evaluated numerically, for any integrator: values and derivatives at a point.

The inspection path (tests, analysis), not the solvers' batched compiled one: Euler,
impulse and terminal knots go through :func:`rh5opt.knots.derivatives.evaluate`, Runge-Kutta
knots through :func:`rh5opt.knots.rk4.evaluate`.
"""

from __future__ import annotations

from rh5opt.knots.derivatives import Derivatives, KnotValues, evaluate
from rh5opt.knots.knot import KnotModel
from rh5opt.knots.rk4 import evaluate as rk4_evaluate


def evaluate_knot(structure: KnotModel, x, u, p) -> tuple[KnotValues, Derivatives]:
    """``(KnotValues, Derivatives)`` of one knot of ``structure`` at ``(x, u, p)``."""
    if structure.kind == "running" and structure.integrator == "rk4":
        return rk4_evaluate(structure, x, u, p)
    return evaluate(structure.functions(), x, u, p)
