"""``CompiledProblem.set_knot_parameters``: new references take effect at once on every path.

Oracle: a second evaluator built from a problem whose knot carries the new reference from
the start (its own compiled call). Costs and derivatives must agree to 1e-12 relative:
the same compiled function evaluated at the same numbers.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rh5opt.case.schema import load_case
from rh5opt.compiled import CompiledProblem

SHORT = Path(__file__).parent / "data" / "walk-short.toml"


@pytest.fixture(scope="module")
def case():
    return load_case(SHORT)


def _swing_knot(problem) -> int:
    return next(i for i, k in enumerate(problem.knots) if "track_right.ref" in k.params)


def test_set_knot_parameters_equals_a_problem_built_with_them(case):
    problem = case.build()
    k = _swing_knot(problem)
    ev = CompiledProblem(problem, verbose=False)
    xs = [problem.x0.copy() for _ in range(problem.T + 1)]
    us = problem.quasi_static_controls(xs)
    _, before = ev.calc_knot(k, xs[k], us[k])

    layout = problem.knots[k].structure.functions().params
    start, n = layout.slots["track_right.ref"]
    p = ev.knot_parameters(k)
    p[start + 9:start + 12] += [0.03, -0.02, 0.05]  # move the swing target
    ev.set_knot_parameters(k, p)
    np.testing.assert_array_equal(ev.knot_parameters(k), p)

    other = case.build()
    ref = other.knots[k].params["track_right.ref"].copy()
    ref[9:12] += [0.03, -0.02, 0.05]
    other.knots[k].params["track_right.ref"] = ref
    oracle = CompiledProblem(other, verbose=False)

    _, after = ev.calc_knot(k, xs[k], us[k])
    _, expected = oracle.calc_knot(k, xs[k], us[k])
    assert after != pytest.approx(before, rel=1e-6)  # the change is visible...
    assert after == pytest.approx(expected, rel=1e-12)  # ...and is the oracle's
    _, costs = ev.calc_all(xs, us)
    _, costs_oracle = oracle.calc_all(xs, us)
    np.testing.assert_allclose(costs, costs_oracle, rtol=1e-12)
    D, Do = ev.calc_diff_all(xs, us), oracle.calc_diff_all(xs, us)
    np.testing.assert_allclose(D.Lz[k], Do.Lz[k], rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(D.Lzz[k], Do.Lzz[k], rtol=1e-12, atol=1e-9)


def test_set_knot_parameters_rejects_bad_input(case):
    ev = CompiledProblem(case.build(), verbose=False)
    k = _swing_knot(ev.problem)
    p = ev.knot_parameters(k)
    with pytest.raises(ValueError, match="takes"):
        ev.set_knot_parameters(k, p[:-1])
    bad = p.copy()
    bad[0] = np.nan
    with pytest.raises(ValueError, match="not finite"):
        ev.set_knot_parameters(k, bad)
    with pytest.raises(ValueError, match="knot index"):
        ev.set_knot_parameters(ev.T + 1, p)
    np.testing.assert_array_equal(ev.knot_parameters(k), p)  # nothing was changed
