"""Hard contact-stability constraints on the DDP core: the augmented-Lagrangian solver.

Oracles and tolerances:
- before any update the augmented problem is the penalized one (each augmented-Lagrangian
  term with zero shift and penalty = barrier weight equals its barrier term): knot costs,
  gradients and Gauss-Newton Hessians of the two compiled problems agree to 1e-12 relative;
- with shifts and penalties set, every term equals ``½ Σ ρ max(c + s, 0)²`` formed here in
  numpy from the knots' contact forces and the residuals' own matrices and bounds (friction
  cone, CoP, joint limits of ``x ⊖ x_neutral``), to 1e-10 relative;
- small problems solved with hard constraints by the augmented-Lagrangian solver and by
  Ipopt's hard transcription (an independent method): a step (``tests/data/walk-short.toml``)
  and a hop with friction and CoP constraints on the touchdown impulse
  (``tests/data/jump-short.toml``): same cost to 1e-6 relative; every constraint holds to
  1e-6 in its units, re-evaluated from the solution in numpy (the residuals' matrices applied
  to the knots' contact forces, Pinocchio's ``difference`` for the limits); the trajectory is
  a rollout (gaps 0);
- constraints that cannot hold (the initial state 0.01 rad beyond a knee's upper limit,
  which no control changes): status ``infeasible``, not converged, the violation of knot 0's
  limit row is that 0.01 rad (computed here from ``x0`` and the limit: no formulation can
  change a fixed initial state, so the problem is provably infeasible);
  ``rh5opt solve --hard-constraints`` exits 1 and writes no balance verdict.

Run time (warm compile cache, 2 cores): about a minute.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from rh5opt.case.schema import load_case
from rh5opt.cli import main
from rh5opt.compiled.constrained import ConstrainedProblem, constraint_terms
from rh5opt.compiled import CompiledProblem
from rh5opt.knots import QuadraticBarrier
from rh5opt.knots.constraints import AugmentedLagrangianResidual
from rh5opt.solvers.augmented_lagrangian import AugmentedLagrangian
from rh5opt.transcription import solve_ipopt

DATA = Path(__file__).parent / "data"
WALK = DATA / "walk-short.toml"
JUMP = DATA / "jump-short.toml"
COST_RTOL = 1e-6
VIOLATION = 1e-6
KNEE = "LRKnee"


def guess(problem):
    xs = [problem.x0.copy() for _ in range(problem.T + 1)]
    return xs, problem.quasi_static_controls(xs)


def solve_hard(case_path, problem=None, max_iter=None):
    case = load_case(case_path)
    problem = problem or case.build()
    evaluator = ConstrainedProblem(problem, verbose=False)
    xs, us = guess(problem)
    solver = AugmentedLagrangian(evaluator, th_stop=case.solver.th_stop)
    return problem, evaluator, solver.solve(xs, us, max_iter=max_iter or case.solver.max_iter,
                                            init_reg=case.solver.init_reg)


@pytest.fixture(scope="module")
def walk():
    return solve_hard(WALK)


@pytest.fixture(scope="module")
def jump():
    return solve_hard(JUMP)


@pytest.fixture(scope="module")
def penalized():
    """The penalized problem's own evaluator (the oracle of the violations), built once."""
    cache: dict[int, CompiledProblem] = {}

    def get(problem):
        if id(problem) not in cache:
            cache[id(problem)] = CompiledProblem(problem, verbose=False)
        return cache[id(problem)]
    return get


def constraint_rows(evaluator, block, values, xs):
    """``c ≤ 0`` of one block formed here in numpy: the residual's own matrix applied to the
    contact force the knot computed (friction cone, CoP), or ``x ⊖ x_neutral`` with
    Pinocchio (joint limits), against the residual's bounds."""
    problem = evaluator.problem
    knot = problem.all_knots[block.knot]
    res: AugmentedLagrangianResidual = next(c.residual for c in knot.structure.costs
                                            if c.name == block.name)
    inner = res.inner
    if hasattr(inner, "A"):
        names = knot.structure.functions().force_names
        f = values["forces"][block.knot].reshape(len(names), -1)[names.index(inner.contact)]
        raw = inner.A @ (f[:3] if inner.A.shape[1] == 3 else f)
    else:
        nq, x, ref = problem.robot.nq, xs[block.knot], inner.x_ref
        raw = np.concatenate([pin.difference(problem.robot.model, ref[:nq], x[:nq]),
                              x[nq:] - ref[nq:]])
    lo, up = np.isfinite(res.lb), np.isfinite(res.ub)
    return type(inner).__name__, np.concatenate([res.lb[lo] - raw[lo], raw[up] - res.ub[up]])


def numpy_violations(evaluator, xs, us) -> dict[str, float]:
    """The largest violation per constraint term, from :func:`constraint_rows`."""
    values = evaluator.evaluate_all(xs, us)
    out: dict[str, float] = {}
    for b in evaluator.constraint_blocks:
        _, c = constraint_rows(evaluator, b, values, xs)
        out[b.name] = max(out.get(b.name, 0.0), float(np.max(c, initial=0.0)))
    return out


# ------------------------------------------------------------ the augmented problem
def test_augmented_problem_before_any_update_is_the_penalized_problem(walk, penalized):
    problem, evaluator, _ = walk
    rng = np.random.default_rng(0)
    xs, us = guess(problem)
    xs = [evaluator.integrate(x, 0.02 * rng.standard_normal(evaluator.ndx)) for x in xs]
    us = [u + rng.standard_normal(u.size) for u in us]
    blocks = evaluator.constraint_blocks     # back to shifts 0, penalties = barrier weights
    evaluator.set_constraint_parameters([np.zeros(b.size) for b in blocks],
                                        [np.full(b.size, b.rho) for b in blocks])
    a, b = evaluator.calc_diff_all(xs, us), penalized(problem).calc_diff_all(xs, us)
    assert np.allclose(a.cost, b.cost, rtol=1e-12, atol=0)
    for k in range(problem.T + 1):
        assert np.allclose(a.Lz[k], b.Lz[k], rtol=1e-12, atol=1e-12 * np.abs(b.Lz[k]).max())
        assert np.allclose(a.Lzz[k], b.Lzz[k], rtol=1e-12, atol=1e-12 * np.abs(b.Lzz[k]).max())


def test_each_term_is_the_shifted_penalty_of_its_constraint_rows(walk):
    problem, evaluator, _ = walk
    rng = np.random.default_rng(1)
    xs, us = guess(problem)
    xs = [evaluator.integrate(x, 0.05 * rng.standard_normal(evaluator.ndx)) for x in xs]
    us = [u + 5 * rng.standard_normal(u.size) for u in us]
    blocks = evaluator.constraint_blocks
    shifts = [rng.uniform(-0.5, 0.5, b.size) for b in blocks]
    rhos = [rng.uniform(1.0, 1e3, b.size) for b in blocks]
    evaluator.set_constraint_parameters(shifts, rhos)
    values = evaluator.evaluate_all(xs, us)
    checked = set()
    constraint_values = evaluator.constraint_values(xs, us)
    for i, (b, s, r) in enumerate(zip(blocks, shifts, rhos)):
        kind, c = constraint_rows(evaluator, b, values, xs)
        expected = 0.5 * np.sum(r * np.maximum(c + s, 0.0) ** 2)
        assert values["terms"][b.knot][b.name] == pytest.approx(expected, rel=1e-10, abs=1e-12)
        assert np.allclose(constraint_values[i], c, rtol=1e-10, atol=1e-9)
        checked.add(kind)
    assert checked == {"FrictionConeResidual", "CoPResidual", "StateResidual"}


# ------------------------------------------------------------ solves against Ipopt
@pytest.mark.parametrize("which", ["walk", "jump"])
def test_hard_solve_equals_ipopt_and_every_constraint_holds(which, request):
    problem, evaluator, result = request.getfixturevalue(which)
    assert result.converged, result.message
    assert result.max_violation <= VIOLATION
    assert result.stop < load_case(WALK if which == "walk" else JUMP).solver.th_stop
    checked = numpy_violations(evaluator, result.xs, result.us)
    terms = {c.name for s in problem.structures() for c in s.costs
             if isinstance(c.activation, QuadraticBarrier)}
    assert set(checked) == terms
    assert max(checked.values()) <= VIOLATION, checked
    ipopt = solve_ipopt(problem, hard_constraints=True, verbose=False)
    assert ipopt.converged, ipopt.return_status
    assert result.cost == pytest.approx(ipopt.cost, rel=COST_RTOL)
    assert result.objective == pytest.approx(ipopt.objective, rel=COST_RTOL)
    assert result.gap_norm == 0.0
    if which == "jump":   # the touchdown impulse carries friction and CoP constraints
        impulse = [b for b in evaluator.constraint_blocks if b.kind == "impulse"]
        assert {b.name for b in impulse} == {"friction_left", "friction_right", "cop_left",
                                             "cop_right"}


def test_the_outer_loop_is_logged_and_stops_on_its_stated_tolerances(walk):
    _, _, result = walk
    outer = result.outer
    assert len(outer) >= 2 and sum(o.inner_iterations for o in outer) == result.iterations
    assert outer[0].max_violation > 1e-3            # the penalized start violates
    assert outer[-1].primal_residual <= VIOLATION and outer[-1].stop < 1e-7
    assert all(np.all(lam >= 0) for lam in result.multipliers)


# ------------------------------------------------------------ infeasible constraints
def knee_beyond_its_limit(excess: float = 0.01):
    case = load_case(WALK)
    robot = case.robot()
    x0 = robot.x0.copy()
    iq = robot.model.joints[robot.model.getJointId(KNEE)].idx_q
    x0[iq] = robot.upper_position_limit[iq] + excess
    return case, robot, x0


def test_constraints_that_cannot_hold_are_reported_infeasible():
    case, robot, x0 = knee_beyond_its_limit(0.01)
    problem = case.build(robot, x0=x0)
    _, evaluator, result = solve_hard(WALK, problem, max_iter=400)
    assert result.status == "infeasible" and not result.converged
    assert "cannot all hold" in result.message
    values = evaluator.constraint_values(result.xs, result.us)
    knot0 = [v for b, v in zip(evaluator.constraint_blocks, values)
             if b.knot == 0 and b.name == "limits"]
    assert len(knot0) == 1 and knot0[0].max() == pytest.approx(0.01, rel=1e-9)
    assert result.max_violation >= 0.01 and result.violations["limits"] >= 0.01


def test_cli_reports_an_infeasible_case_without_a_verdict(tmp_path, monkeypatch, capsys):
    from rh5opt.case import schema as cases

    _, _, x0 = knee_beyond_its_limit(0.01)
    build = cases.Case.build
    monkeypatch.setattr(cases.Case, "build", lambda self, robot=None, x0=None, index=0, _x0=x0:
                        build(self, robot, x0=_x0, index=index))
    code = main(["solve", str(WALK), "--hard-constraints", "--out", str(tmp_path), "--quiet",
                 "--no-outputs", "--max-iter", "400"])
    assert code == 1
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["converged"] is False and summary["status"] == "infeasible"
    assert summary["classification"] == "not judged"
    assert "balanced" not in summary["verdict"] and "not judged" in summary["verdict"]
    assert summary["max_constraint_violation"] >= 0.01
    assert summary["constraint_violations"]["limits"] >= 0.01
    assert "NOT converged (infeasible)" in capsys.readouterr().out


def test_case_key_hard_and_its_summary(tmp_path):
    text = WALK.read_text().replace('control_bounds = "effort"',
                                    'control_bounds = "effort"\nhard = true')
    path = tmp_path / "walk-short-hard.toml"
    path.write_text(text)
    assert load_case(path).solver.hard is True
    code = main(["solve", str(path), "--out", str(tmp_path / "out"), "--quiet", "--no-outputs"])
    assert code == 0
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["hard_constraints"] is True and summary["converged"] is True
    assert summary["max_constraint_violation"] <= VIOLATION
    assert set(summary["constraint_violations"]) == {"cop", "friction", "limits"}
    assert summary["outer_iterations"] >= 2 and summary["constraint_tolerance"] == 1e-6
    assert summary["classification"] in ("dynamically balanced", "statically stable")
    # --no-hard-constraints overrides the case (one iteration is enough to tell)
    code = main(["solve", str(path), "--out", str(tmp_path / "soft"), "--quiet", "--no-outputs",
                 "--no-hard-constraints", "--max-iter", "1"])
    soft = json.loads((tmp_path / "soft" / "summary.json").read_text())
    assert code == 1 and soft["hard_constraints"] is False and "max_constraint_violation" not in soft
    assert soft["classification"] == "not judged"
