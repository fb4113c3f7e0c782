"""Whole solves of J1 and J2 against Crocoddyl 3.2.1: rh5opt's iterates are the corrected peer's.

Crocoddyl's box-FDDP evaluates knots without controls (impulse knots) in its line search
with the x-only ``calc(data, x)``, which for ``ActionModelImpulseFwdDynamics`` does not
solve the impact; ``rh5opt.peers.crocoddyl`` can wrap those models so that the x-only calc
is the full one (``evaluation="corrected"``). With it, Crocoddyl and rh5opt take the same
iterates: same number of completed iterations, same step lengths, the same cost and
stopping quantity after every iteration to rounding, both converged. As shipped, Crocoddyl
leaves them after a few iterations (J1: 239 iterations instead of 53).

Tolerances, stated once: the cost after each iteration to ``COST_RTOL`` (seen: ≤ 3.3e-9 on
J1 after 53 iterations of a cost whose terms reach 1e8-weighted landing errors); the stopping
quantity (an expected decrease, computed from differences of those costs) to ``STOP_RTOL``
relative plus ``STOP_ATOL_PER_COST · |cost|`` absolute (seen: 7e-6 relative on a stop of
4e-9 at a cost of 1.5e3, i.e. 2e-17 of the cost); the final costs to ``FINAL_RTOL``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402

crocoddyl = pytest.importorskip("crocoddyl")

from rh5opt.case.schema import load_case  # noqa: E402
from rh5opt.compiled import CompiledProblem  # noqa: E402
from rh5opt.peers.crocoddyl import (action_model, full_impulse_model,  # noqa: E402
                                    shooting_problem)
from rh5opt.solvers import BoxFDDP  # noqa: E402

COST_RTOL = 1e-8
STOP_RTOL = 1e-5
STOP_ATOL_PER_COST = 1e-14
FINAL_RTOL = 1e-9

DATA = os.path.join(os.path.dirname(__file__), "data")


class _Recorder(crocoddyl.CallbackAbstract):
    def __init__(self) -> None:
        crocoddyl.CallbackAbstract.__init__(self)
        self.costs, self.stops, self.steps = [], [], []

    def __call__(self, solver) -> None:
        self.costs.append(solver.cost)
        self.stops.append(solver.stop)
        self.steps.append(solver.stepLength)


def _peer_solve(problem, case, xs, us, evaluation, max_iter=None):
    solver = crocoddyl.SolverBoxFDDP(shooting_problem(problem, 1, evaluation))
    solver.th_stop = case.solver.th_stop
    recorder = _Recorder()
    solver.setCallbacks([recorder])
    converged = solver.solve(xs, us, max_iter or case.solver.max_iter, False, case.solver.init_reg)
    return solver, recorder, converged


@pytest.fixture(scope="module", params=["jump-vertical", "jump-forward",
                                        os.path.join(DATA, "jump-short.toml")],
                ids=["J1", "J2", "J2-short"])
def jump(request):
    """A jump (J1, J2, or J2's knot structures on a short hop) solved by rh5opt from the
    quasi-static guess. The three share their five knot structures, built once."""
    case = load_case(request.param)
    problem = case.build()
    evaluator = CompiledProblem(problem, verbose=False)
    xs = [problem.x0.copy() for _ in range(problem.T + 1)]
    us = problem.quasi_static_controls(xs)
    result = BoxFDDP(evaluator, th_stop=case.solver.th_stop).solve(
        xs, us, max_iter=case.solver.max_iter, init_reg=case.solver.init_reg)
    return case, problem, xs, us, result


def test_rh5opt_takes_the_corrected_peers_iterates(jump):
    case, problem, xs, us, result = jump
    solver, rec, converged = _peer_solve(problem, case, xs, us, "corrected")
    assert result.converged and converged
    # completed iterations: rh5opt's count = Crocoddyl's callback calls = its iter + 1
    assert result.iterations == len(rec.costs) == solver.iter + 1
    assert [r.steplength for r in result.log] == rec.steps
    np.testing.assert_allclose([r.cost for r in result.log], rec.costs, rtol=COST_RTOL, atol=0)
    ours_stop = np.array([r.stop for r in result.log])
    atol = STOP_ATOL_PER_COST * np.abs(rec.costs)
    assert np.all(np.abs(ours_stop - rec.stops) <= STOP_RTOL * np.abs(rec.stops) + atol), \
        np.max(np.abs(ours_stop - rec.stops) / np.abs(rec.stops))
    assert result.stop < case.solver.th_stop and solver.stop < case.solver.th_stop
    assert abs(result.cost - solver.cost) <= FINAL_RTOL * abs(solver.cost)


def test_shipped_peer_leaves_the_iterates_within_a_few_iterations(jump):
    """The correction is what makes the iterates agree: as shipped they part early."""
    case, problem, xs, us, result = jump
    _, rec, _ = _peer_solve(problem, case, xs, us, "shipped", max_iter=8)
    ours = np.array([r.cost for r in result.log[:len(rec.costs)]])
    assert np.max(np.abs(ours - rec.costs) / np.abs(rec.costs)) > 1e-3


def test_wrapped_impulse_x_only_calc_is_the_full_calc():
    """The corrected impulse knot: calc(data, x) = calc(data, x, []) of the shipped model,
    values and derivatives; the shipped x-only calc is not (its impulses are not solved)."""
    problem = load_case(os.path.join(DATA, "jump-short.toml")).build()
    knot = next(k for k in problem.all_knots if k.structure.kind == "impulse")
    shipped = action_model(knot.structure, knot.params)
    corrected = action_model(knot.structure, knot.params, "corrected")
    rng = np.random.default_rng(3)
    x = problem.x0.copy()
    x[problem.robot.nq:] = rng.normal(scale=0.5, size=problem.robot.nv)
    full, xonly, wrapped = shipped.createData(), shipped.createData(), corrected.createData()
    shipped.calc(full, x, np.zeros(0))
    shipped.calcDiff(full, x, np.zeros(0))
    shipped.calc(xonly, x)
    corrected.calc(wrapped, x)
    corrected.calcDiff(wrapped, x)
    assert wrapped.cost == full.cost
    np.testing.assert_array_equal(wrapped.xnext, full.xnext)
    np.testing.assert_array_equal(wrapped.Lx, full.Lx)
    np.testing.assert_array_equal(wrapped.Lxx, full.Lxx)
    np.testing.assert_array_equal(wrapped.Fx, full.Fx)
    assert abs(xonly.cost - full.cost) > 1e-6 * abs(full.cost)
    with pytest.raises(ValueError, match="without controls"):
        full_impulse_model(action_model(problem.knots[0].structure, problem.knots[0].params))
    with pytest.raises(ValueError, match="Crocoddyl evaluation"):
        shooting_problem(problem, 1, "fixed")
