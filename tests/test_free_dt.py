"""Free phase durations (issue 26) on the tiny test robot: the case syntax, the knots whose
time step is an input, and the fixed-dt knots unchanged.

Oracles and tolerances:

* a free-dt knot at ``dt`` against the fixed-dt knot of that ``dt`` (same costs, dynamics):
  every output of ``calc`` and ``diff`` equal within 1e-12 (relative to max(1, |value|));
  the solver derivatives (Fx, Fu, Lx, Lu, Lxx, ...) too;
* the time-step sensitivities (:func:`rh5opt.knots.free_dt.time_step_sensitivities`)
  against central differences in the ``time_step`` parameter (ε = 1e-6, next states
  differenced in the tangent space by Pinocchio): within 1e-7 relative (central
  differences of smooth functions at this ε are good to ~1e-9).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rh5opt.case.schema import load_case
from rh5opt.compiled.problem import CompiledProblem
from rh5opt.free_timing import duration_gradient, solve_free_timing, with_time_steps
from rh5opt.knots import KnotModel, evaluate
from rh5opt.knots.free_dt import TIME_STEP, FreeDtKnotModel, time_step_sensitivities
from rh5opt.solvers import make_solver
from rh5opt.solvers.settings import SolverSettings
from rh5opt.transcription.free_timing import solve_free_timing_ipopt

from .knot_checks import random_state, state_minus

DATA = Path(__file__).parent / "data"
EQUAL = 1e-12
FD_TOL = 1e-7


def _rel(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b)) / max(1.0, float(np.max(np.abs(b), initial=0.0)))) if a.size else 0.0


@pytest.fixture(scope="module")
def case():
    return load_case(DATA / "tiny-free-timing.toml")


@pytest.fixture(scope="module")
def problem(case):
    return case.build()


def test_free_steps_are_grouped_tied_and_timed(case, problem) -> None:
    info = problem.info["time_steps"]
    assert list(info) == ["sway", "swing"]
    sway, swing = info["sway"], info["swing"]
    assert (sway["min"], sway["max"], sway["value"], sway["nominal"]) == (0.01, 0.2, 0.05, 0.05)
    assert sway["phases"] == ["sway", "sway back"] and sway["knots"] == list(range(10))
    # the swing's three knots, the impulse (13), the fixed hold (14, 15; 16 the terminal)
    assert swing["knots"] == [10, 11, 12] and swing["value"] == 0.02
    free = [k for k in problem.knots if isinstance(k.structure, FreeDtKnotModel)]
    assert len(free) == 13 and [k.dt for k in free] == [0.05] * 10 + [0.02] * 3
    faster = case.build(time_steps={"sway": 0.03})
    assert faster.info["time_steps"]["sway"]["value"] == 0.03
    np.testing.assert_allclose(faster.duration, 10 * 0.03 + 3 * 0.02 + 2 * 0.03, rtol=0, atol=1e-15)
    # the structures are compiled under the nominal step, whatever the value
    assert {k.structure.dt for k in faster.knots if isinstance(k.structure, FreeDtKnotModel)} \
        == {0.05, 0.02}
    same = with_time_steps(problem, {"sway": 0.03})
    assert [k.time for k in same.all_knots] == [k.time for k in faster.all_knots]
    assert [s is t for s, t in zip(same.structures(), problem.structures())] == [True] * 5


def test_fixed_cases_build_no_free_knots() -> None:
    fixed = load_case(DATA / "tiny-biped.toml").build()
    assert "time_steps" not in fixed.info
    assert not any(isinstance(s, FreeDtKnotModel) for s in fixed.structures())


def _pair(problem, kind_name: str):
    """A free-dt structure of ``problem`` and the fixed-dt twin at ``dt``."""
    knot = next(k for k in problem.knots if isinstance(k.structure, FreeDtKnotModel)
                and k.phase == kind_name)
    s = knot.structure
    twin = KnotModel(s.model, s.dynamics, list(s.costs), dt=knot.dt, kind="running")
    return knot, twin


@pytest.mark.parametrize("phase", ["sway back", "swing"])
def test_free_dt_functions_equal_the_fixed_ones_at_the_same_step(problem, phase) -> None:
    knot, twin = _pair(problem, phase)
    F, G = knot.structure.functions(), twin.functions()
    p = knot.parameter_vector()
    params = {k: v for k, v in knot.params.items() if k != TIME_STEP}
    q = twin.parameter_vector(params)
    rng = np.random.default_rng(3)
    robot = problem.robot
    for _ in range(3):
        x = random_state(robot, rng)
        u = rng.normal(scale=2.0, size=twin.nu)
        for a, b in zip(F.calc(x, u, p), G.calc(x, u, q)):
            assert _rel(a, b) <= EQUAL
        va, da = evaluate(F, x, u, p)
        vb, db = evaluate(G, x, u, q)
        assert F.dt == G.dt  # the compiled problem sets F.dt from the rows (functions_at)
        for name in ("Fz", "Lz", "Lzz"):
            assert _rel(getattr(da, name), getattr(db, name)) <= EQUAL, name


@pytest.mark.parametrize("phase", ["sway back", "swing"])
def test_time_step_sensitivities_match_finite_differences(problem, phase) -> None:
    knot, _ = _pair(problem, phase)
    F = knot.structure.functions()
    p = knot.parameter_vector()
    slot = F.params.slots[TIME_STEP][0]
    model = problem.robot.model
    rng = np.random.default_rng(5)
    eps = 1e-6
    for _ in range(3):
        x = random_state(problem.robot, rng)
        u = rng.normal(scale=2.0, size=knot.structure.nu)
        for dt in (0.02, 0.037):
            p[slot] = dt
            fdt, ldt = time_step_sensitivities(F, x, u, p)
            x0 = np.asarray(F.calc(x, u, p)[0], float).ravel()
            out = []
            for sign in (1.0, -1.0):
                pp = p.copy()
                pp[slot] = dt + sign * eps
                res = F.calc(x, u, pp)
                out.append((state_minus(model, x0, np.asarray(res[0], float).ravel()),
                            float(res[1])))
            assert _rel(fdt, (out[0][0] - out[1][0]) / (2 * eps)) <= FD_TOL
            assert _rel(ldt, (out[0][1] - out[1][1]) / (2 * eps)) <= FD_TOL


def test_impulse_knots_refuse_a_free_step(problem) -> None:
    impulse = next(k.structure for k in problem.knots if k.kind == "impulse")
    with pytest.raises(ValueError, match="an impulse has no duration"):
        FreeDtKnotModel(impulse.model, impulse.dynamics, list(impulse.costs), kind="impulse")


# -- the optimum over durations: DDP outer loop and Ipopt -------------------------------

INNER = SolverSettings(kind="box-fddp", th_stop=1e-12)


def _optimum(problem, steps, warm):
    """J* at ``steps`` (the inner box-FDDP optimum) and the trajectory."""
    candidate = with_time_steps(problem, steps)
    compiled = CompiledProblem(candidate, verbose=False)
    result = make_solver(compiled, INNER).solve(warm[0], warm[1], max_iter=300)
    assert result.converged, result.message
    return result, compiled


def test_envelope_gradient_is_the_derivative_of_the_optimal_cost(problem) -> None:
    """dJ*/d dt from the costates (duration_gradient) against central differences of the
    inner optimum itself (h = 1e-5 s, each solve to th_stop 1e-12): within 1e-5 relative
    (measured 2e-7)."""
    xs = [problem.x0.copy() for _ in range(problem.T + 1)]
    warm = (xs, problem.quasi_static_controls(xs))
    steps = {"sway": 0.05, "swing": 0.03}
    result, compiled = _optimum(problem, steps, warm)
    grad = duration_gradient(compiled, result.xs, result.us)
    h = 1e-5
    for name in steps:
        values = []
        for sign in (1.0, -1.0):
            r, _ = _optimum(problem, {**steps, name: steps[name] + sign * h}, (result.xs, result.us))
            values.append(r.cost)
        fd = (values[0] - values[1]) / (2 * h)
        assert abs(grad[name] - fd) <= 1e-5 * abs(fd), (name, grad[name], fd)


@pytest.fixture(scope="module")
def free_optimum(problem):
    return solve_free_timing(problem, SolverSettings(kind="box-fddp", th_stop=1e-12))


def test_ddp_over_durations_agrees_with_ipopt(problem, free_optimum) -> None:
    """The DDP outer loop and the Ipopt transcription with the time steps as variables
    (started from the DDP's initial timing and trajectory, not its answer): durations
    within 1e-4 s, objective within 1e-6 relative; both below the fixed-timing optimum."""
    ddp = free_optimum
    assert ddp.converged, ddp.message
    fixed = ddp.log[0]  # the inner optimum at the case's initial time steps
    assert fixed.time_steps == {"sway": 0.05, "swing": 0.02}
    assert ddp.objective < fixed.objective
    ipopt = solve_free_timing_ipopt(problem, fixed_trajectory(problem, fixed.time_steps))
    assert ipopt.converged, ipopt.status
    for name, value in ddp.time_steps.items():
        assert abs(ipopt.time_steps[name] - value) <= 1e-4, (name, value, ipopt.time_steps)
    assert abs(ipopt.cost - ddp.objective) <= 1e-6 * abs(ddp.objective)
    summary = ddp.summary()
    assert set(summary["groups"]) == {"sway", "swing"}
    for name, group in summary["groups"].items():
        assert group["dt"] == ddp.time_steps[name]
        assert group["active_bound"] in (None, "min", "max")


def fixed_trajectory(problem, steps):
    """The box-FDDP optimum at ``steps`` from the quasi-static guess (Ipopt's start)."""
    xs = [problem.x0.copy() for _ in range(problem.T + 1)]
    result, _ = _optimum(problem, steps, (xs, problem.quasi_static_controls(xs)))
    return result


def test_solve_writes_the_chosen_durations_and_the_optimized_grid(tmp_path) -> None:
    """``rh5opt solve`` of a free-timing case: summary.json holds the chosen time steps,
    their bounds' activity and the outer log; the solution's knot times and the 1 kHz file
    are on the optimized grid (to 1e-12 s)."""
    import json

    from rh5opt.cli import main

    out = tmp_path / "run"
    assert main(["solve", str(DATA / "tiny-free-timing.toml"), "--out", str(out), "--quiet"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["converged"]
    [timing] = summary["free_timing"]
    steps = {name: g["dt"] for name, g in timing["groups"].items()}
    assert timing["log"][0]["time_steps"] == {"sway": 0.05, "swing": 0.02}
    assert timing["log"][-1]["objective"] >= timing["objective"]
    assert all(g["active_bound"] in (None, "min", "max") for g in timing["groups"].values())
    expected = np.concatenate([[0.0], np.cumsum([steps["sway"]] * 10 + [steps["swing"]] * 3
                                                + [0.0] + [0.03] * 2)])
    solution = np.load(out / "solution.npz", allow_pickle=True)
    np.testing.assert_allclose(solution["times"], expected, rtol=0, atol=1e-12)
    fine = np.load(out / "trajectory_1khz.npz", allow_pickle=True)
    assert abs(float(fine["t"][-1]) - expected[-1]) <= 1e-12
    assert abs(timing["duration_s"] - expected[-1]) <= 1e-12


# -- hard constraints with free time steps ------------------------------------------------

HARD_VIOL = 1e-9


def _hard_optimum(problem, steps, warm, shared=None):
    """The hard optimum at ``steps`` (augmented Lagrangian over box-FDDP, th_stop 1e-12,
    th_viol 1e-9) and its constrained problem."""
    from rh5opt.compiled.constrained import ConstrainedProblem
    from rh5opt.solvers import AugmentedLagrangian

    compiled = ConstrainedProblem(with_time_steps(problem, steps), verbose=False, shared=shared)
    al = AugmentedLagrangian(compiled, inner=INNER, th_stop=1e-12, th_viol=HARD_VIOL)
    result = al.solve(warm[0], warm[1], max_iter=500)
    assert result.converged, result.message
    return result, compiled


def test_augmented_problem_keeps_the_free_time_steps(problem) -> None:
    """The hard problem of a free-timing case (it was refused): its free-dt structures stay
    free-dt (the time step a parameter), a retimed problem shares them and their compiled
    functions, and each running constraint block's cost factor is its knot's time step in
    use (0.03 s), not the structure's nominal one (0.05 s)."""
    from rh5opt.compiled.constrained import (
        ConstrainedProblem,
        augmented_lagrangian_problem,
    )

    augmented = augmented_lagrangian_problem(problem)
    free = [s for s in augmented.structures() if isinstance(s, FreeDtKnotModel)]
    assert len(free) == 2 and all(TIME_STEP in s.param_layout.slots for s in free)
    first = ConstrainedProblem(problem, verbose=False)
    retimed = ConstrainedProblem(with_time_steps(problem, {"sway": 0.03}), verbose=False,
                                 shared=first)
    assert [g.structure for g in retimed.groups] == [g.structure for g in first.groups]
    assert all(a.functions.calc is b.functions.calc for a, b in zip(first.groups, retimed.groups))
    sway = set(problem.info["time_steps"]["sway"]["knots"])
    scales = {b.scale for b in retimed.constraint_blocks if b.knot in sway}
    assert scales == {0.03}, scales
    assert {b.scale for b in first.constraint_blocks if b.knot in sway} == {0.05}


def test_hard_envelope_gradient_is_the_derivative_of_the_hard_optimum(problem) -> None:
    """dJ_h*/d dt of the hard optimum (duration_gradient on the final augmented-Lagrangian
    inner problem, its gains, less the PHR constants ½ρs²) against central differences of
    the hard optimum's objective (h = 1e-4 s for the sway, 1e-5 s for the swing: each the
    step where truncation and the solves' noise balance): within 1e-5 relative (measured
    2.6e-7 and 1.0e-7). The gradient of the AL inner cost without the constants is 3.1e-4
    and 2.0e-4 off; the penalized problem's (the un-augmented cost) 7e-2 off in the swing."""
    from rh5opt.free_timing import final_gains

    xs = [problem.x0.copy() for _ in range(problem.T + 1)]
    steps = {"sway": 0.05, "swing": 0.03}
    result, compiled = _hard_optimum(problem, steps, (xs, problem.quasi_static_controls(xs)))
    assert max(float(np.max(m, initial=0.0)) for m in result.multipliers) > 100.0  # active
    gains = final_gains(compiled, INNER, result)
    grad = duration_gradient(compiled, result.xs, result.us, gains=gains)
    penalized = duration_gradient(CompiledProblem(with_time_steps(problem, steps), verbose=False),
                                  result.xs, result.us, gains=gains)
    assert abs(penalized["swing"] - grad["swing"]) > 1e-2 * abs(grad["swing"])
    for name, h in (("sway", 1e-4), ("swing", 1e-5)):
        values = []
        for sign in (1.0, -1.0):
            r, _ = _hard_optimum(problem, {**steps, name: steps[name] + sign * h},
                                 (result.xs, result.us), shared=compiled)
            values.append(r.objective)
        fd = (values[0] - values[1]) / (2 * h)
        assert abs(grad[name] - fd) <= 1e-5 * abs(fd), (name, grad[name], fd)


def test_solve_with_hard_constraints_optimizes_the_durations(tmp_path) -> None:
    """``rh5opt solve --hard-constraints`` of a free-timing case (it was refused, exit 2):
    converges, summary.json records the hard solve over the durations (label, violations
    within the case's constraint tolerance 1e-6, the chosen steps: both on their lower
    bounds, 0.01 s, as the hard Ipopt optimum has them to 1e-9 s)."""
    import json

    from rh5opt.cli import main

    out = tmp_path / "run"
    assert main(["solve", str(DATA / "tiny-free-timing.toml"), "--hard-constraints",
                 "--out", str(out), "--quiet", "--no-outputs"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["converged"], summary.get("message")
    assert summary["hard_constraints"] and "augmented Lagrangian" in summary["solver"]
    assert summary["max_constraint_violation"] <= 1e-6
    assert all(v <= 1e-6 for v in summary["constraint_violations"].values())
    [timing] = summary["free_timing"]
    assert {name: g["active_bound"] for name, g in timing["groups"].items()} == \
        {"sway": "min", "swing": "min"}
    assert abs(timing["objective"] - summary["objective"]) <= 1e-12 * abs(timing["objective"])


def test_sparse_ipopt_optimizes_the_time_steps_as_ddp(problem, free_optimum) -> None:
    """The sparse Ipopt transcription (rh5opt.transcription.ipopt, compiled stage functions)
    with one variable per time-step group, from the default guess: the DDP outer loop's
    optimum (both steps on their lower bounds) to 1e-9 s and 1e-9 relative in the objective
    (measured 5e-13 s, 5e-13); its result's problem is on the chosen grid."""
    from rh5opt.transcription import solve_ipopt

    ipopt = solve_ipopt(problem, tol=1e-10, verbose=False)
    assert ipopt.converged, ipopt.return_status
    assert set(ipopt.time_steps) == set(free_optimum.time_steps)
    for name, value in free_optimum.time_steps.items():
        assert abs(ipopt.time_steps[name] - value) <= 1e-9, (name, value, ipopt.time_steps)
    assert abs(ipopt.cost - free_optimum.objective) <= 1e-9 * abs(free_optimum.objective)
    assert ipopt.max_constraint_violation <= 1e-9
    times = [k.time for k in ipopt.problem.all_knots]
    expected = [k.time for k in free_optimum.problem.all_knots]
    np.testing.assert_allclose(times, expected, rtol=0, atol=1e-8)


def test_interior_time_step_ddp_and_ipopt_agree(case) -> None:
    """A swing step strictly inside its bounds (a heavy landing cost against cheap torques:
    shorter swings miss the landing target, longer ones pay the running costs): the DDP
    outer loop and the sparse Ipopt transcription (exact Hessian) agree on the step to
    1e-4 s and on the objective to 1e-6 relative (measured: 9.3411 ms, 3e-10 s apart, and
    3e-13 relative), the step at least 1 ms from either bound. Before the sparse
    transcription took the steps as variables, Ipopt kept the initial step."""
    from rh5opt.transcription import solve_ipopt

    interior = case.with_overrides({"phases[2].dt": {"min": 0.001, "max": 0.1, "init": 0.01},
                                    "costs.ctrl": 1e-4, "costs.land": 1e7, "costs.state": 0.01})
    p = interior.build()
    # the inner solves after the first to 1e-9 of the cost, as `rh5opt solve` runs them
    ddp = solve_free_timing(p, SolverSettings(kind="box-fddp", th_stop=1e-12), inner_rtol=1e-9)
    ipopt = solve_ipopt(p, tol=1e-10, hessian="exact", verbose=False)
    assert ddp.converged, ddp.message
    assert ipopt.converged, ipopt.return_status
    swing = ipopt.time_steps["swing"]
    assert 0.002 <= swing <= 0.099, swing
    for name, value in ddp.time_steps.items():
        assert abs(ipopt.time_steps[name] - value) <= 1e-4, (name, value, ipopt.time_steps)
    assert abs(ipopt.cost - ddp.objective) <= 1e-6 * abs(ddp.objective)


def test_hard_free_timing_ddp_and_ipopt_agree(case) -> None:
    """Hard constraints and free steps (the interior-swing case above, friction and CoP as
    hard constraints, active: multipliers up to ~150): the DDP outer loop over the
    augmented-Lagrangian solves (th_viol 1e-7, inner solves after the first to 1e-9 of the
    cost) and the sparse Ipopt transcription with the time steps as variables and the hard
    constraints (exact Hessian, tol 1e-9) agree on the steps to 1e-6 s and on the objective
    to 1e-6 relative (measured: swing 9.34909 ms, 6e-9 s apart; 7e-10 relative). The hard
    swing differs from the penalized problem's (9.34107 ms) by more than that tolerance."""
    from rh5opt.transcription import solve_ipopt

    interior = case.with_overrides({"phases[2].dt": {"min": 0.001, "max": 0.1, "init": 0.01},
                                    "costs.ctrl": 1e-4, "costs.land": 1e7, "costs.state": 0.01})
    p = interior.build()
    ddp = solve_free_timing(p, SolverSettings(kind="box-fddp", th_stop=1e-12), inner_rtol=1e-9,
                            hard=True, th_viol=1e-7)
    ipopt = solve_ipopt(p, hard_constraints=True, tol=1e-9, hessian="exact", verbose=False)
    assert ddp.converged, ddp.message
    assert ipopt.converged, ipopt.return_status
    assert max(float(np.max(m, initial=0.0)) for m in ddp.result.multipliers) > 10.0
    assert ddp.result.max_violation <= 1e-7
    swing = ipopt.time_steps["swing"]
    assert 0.002 <= swing <= 0.099 and abs(swing - 0.00934107) > 5e-6, swing
    for name, value in ddp.time_steps.items():
        assert abs(ipopt.time_steps[name] - value) <= 1e-6, (name, value, ipopt.time_steps)
    assert abs(ipopt.cost - ddp.objective) <= 1e-6 * abs(ddp.objective)


def test_solve_with_ipopt_writes_the_chosen_durations(tmp_path) -> None:
    """``rh5opt solve --solver ipopt`` of a free-timing case (it was refused): converges,
    summary.json's free_timing holds the chosen steps (on their lower bounds, 0.01 s, to
    1e-9) and the solution's times are on that grid (1e-9 s)."""
    import json

    from rh5opt.cli import main

    out = tmp_path / "run"
    assert main(["solve", str(DATA / "tiny-free-timing.toml"), "--solver", "ipopt",
                 "--out", str(out), "--quiet", "--no-outputs"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["converged"], summary["status"]
    [timing] = summary["free_timing"]
    steps = {name: g["dt"] for name, g in timing["groups"].items()}
    assert all(abs(v - 0.01) <= 1e-9 for v in steps.values()), steps
    assert all(g["active_bound"] in (None, "min") for g in timing["groups"].values())
    expected = np.concatenate([[0.0], np.cumsum([steps["sway"]] * 10 + [steps["swing"]] * 3
                                                + [0.0] + [0.03] * 2)])
    solution = np.load(out / "solution.npz", allow_pickle=True)
    np.testing.assert_allclose(solution["times"], expected, rtol=0, atol=1e-9)


def test_bench_refuses_free_time_steps(tmp_path, capsys) -> None:
    """``rh5opt bench`` of a free-timing case: Crocoddyl's problem has fixed steps, so it is
    refused before anything is built (exit 2, the phases named); before, the bench ran
    (exit status not 2)."""
    from rh5opt.cli import main

    assert main(["bench", str(DATA / "tiny-free-timing.toml")]) == 2
    err = capsys.readouterr().err
    assert "rh5opt: error:" in err and "free phase durations (phases[0], phases[1], phases[2])" in err


def test_outer_loop_checks_a_gradient_that_leaves_a_bound_by_the_values(problem, free_optimum,
                                                                          monkeypatch) -> None:
    """An envelope gradient with the wrong sign on an active bound (J2's take-off step on its
    upper bound: from an ill-conditioned inner valley, the costates' gradient flips sign
    between neighbours 2 µs apart while the optimal values fall towards the bound) is
    planted here: every component whose step lies on a bound is negated. The outer loop
    takes a step off a bound only on the word of one-sided value differences, so it still
    ends at the unplanted optimum (both steps on their lower bounds): steps within 1e-9 s,
    objective within 1e-9 relative. L-BFGS-B, the outer loop before, trusted the planted
    gradient (failed before: its line search ended ABNORMAL, not converged)."""
    import rh5opt.free_timing as ft

    true_gradient = ft.duration_gradient

    def planted(compiled, xs, us, gains=None):
        out = true_gradient(compiled, xs, us, gains=gains)
        for name, g in compiled.problem.info["time_steps"].items():
            if min(g["value"] - g["min"], g["max"] - g["value"]) <= 1e-12:
                out[name] = -out[name]
        return out

    monkeypatch.setattr(ft, "duration_gradient", planted)
    ddp = ft.solve_free_timing(problem, SolverSettings(kind="box-fddp", th_stop=1e-12))
    assert ddp.converged, ddp.message
    for name, value in free_optimum.time_steps.items():
        assert abs(ddp.time_steps[name] - value) <= 1e-9, (name, value, ddp.time_steps)
    assert abs(ddp.objective - free_optimum.objective) <= 1e-9 * abs(free_optimum.objective)
    assert any(e.role == "check" for e in ddp.log)


def test_a_retimed_problem_shares_the_compiled_functions(problem, monkeypatch) -> None:
    """``CompiledProblem(retimed, shared=first)``: the same values and derivatives as a
    fresh compile at those steps (bit for bit: the same compiled code, the steps read from
    the parameter rows); a problem of other structures is refused; the outer loop loads
    the structures once, not once per evaluation (failed before: 4 loads for 4
    evaluations)."""
    import rh5opt.compiled.problem as cp_module
    from rh5opt.free_timing import solve_free_timing as solve

    first = CompiledProblem(problem, verbose=False)
    retimed = with_time_steps(problem, {"sway": 0.03, "swing": 0.015})
    shared = CompiledProblem(retimed, verbose=False, shared=first)
    fresh = CompiledProblem(retimed, verbose=False)
    rng = np.random.default_rng(3)
    xs = [random_state(problem.robot, rng) for _ in range(problem.T + 1)]
    us = [rng.standard_normal(n) for n in first.nus]
    a, b = shared.calc_diff_all(xs, us), fresh.calc_diff_all(xs, us)
    for name in ("xnext", "Fz", "Lz", "Lzz"):
        for k, (p, q) in enumerate(zip(getattr(a, name), getattr(b, name))):
            assert np.array_equal(np.asarray(p), np.asarray(q)), (name, k)
    assert np.array_equal(a.cost, b.cost)
    assert [g.functions.dt for g in shared.groups] == [g.functions.dt for g in fresh.groups]
    other = load_case(DATA / "tiny-biped.toml").build()
    with pytest.raises(ValueError, match="other knot structures"):
        CompiledProblem(other, verbose=False, shared=first)

    loads = []
    real = cp_module.compile_structures

    def counting(*args, **kwargs):
        loads.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(cp_module, "compile_structures", counting)
    result = solve(problem, SolverSettings(kind="box-fddp", th_stop=1e-12))
    assert result.converged and len(result.log) > 1
    assert len(loads) == 1, (len(loads), len(result.log))


def _policy_cost(problem, steps, xs, us, gains, shared) -> float:
    """The knot costs of the rollout from ``x0`` at ``steps`` under ``u_k = ū_k − K_k (x_k ⊖
    x̄_k)`` (``gains`` None: the controls held); ``shared``'s compiled functions."""
    compiled = CompiledProblem(with_time_steps(problem, steps), verbose=False, shared=shared)
    x, total = np.array(problem.x0), 0.0
    for k in range(problem.T):
        u = us[k]
        if gains is not None and u.size:
            u = u - np.asarray(gains[k]) @ compiled.difference(xs[k], x)
        x, cost = compiled.calc_knot(k, x, u)
        total += cost
    return total + compiled.calc_knot(problem.T, x, None)[1]


def test_closed_loop_duration_gradient_is_the_derivative_along_the_policy(problem) -> None:
    """Away from an optimum, ``duration_gradient(..., gains=K)`` is the derivative in the
    time step of the cost of the inner solve's closed-loop policy (``δu = −K δx``), and
    without gains that of the held controls: against central differences of those
    rollouts' costs (h = 1e-6 s), within 1e-6 relative, on a feasible iterate 10 box-FDDP
    iterations from the guess (not converged: the two differ there, by 1.5e-3 in the swing). The outer loop uses
    the closed-loop one: W2's open-loop costates grow ×2 per knot backwards (1e36 at the
    first knot) and amplify any leftover control gradient; before, no gains were taken
    (failed before: TypeError)."""
    steps = {"sway": 0.05, "swing": 0.03}
    retimed = with_time_steps(problem, steps)
    compiled = CompiledProblem(retimed, verbose=False)
    solver = make_solver(compiled, SolverSettings(kind="box-fddp", th_stop=1e-12))
    xs = [problem.x0.copy() for _ in range(problem.T + 1)]
    result = solver.solve(xs, problem.quasi_static_controls(xs), max_iter=10)
    assert not result.converged and result.is_feasible and result.gap_norm == 0.0
    gains = [np.array(K) for K in solver.K]
    closed = duration_gradient(compiled, result.xs, result.us, gains=gains)
    held = duration_gradient(compiled, result.xs, result.us)
    h = 1e-6
    for name in steps:
        for grad, K in ((closed, gains), (held, None)):
            up, down = (_policy_cost(problem, {**steps, name: steps[name] + sign * h},
                                     result.xs, result.us, K, compiled)
                        for sign in (1.0, -1.0))
            fd = (up - down) / (2 * h)
            assert abs(grad[name] - fd) <= 1e-6 * max(1.0, abs(fd)), (name, K is None, grad[name], fd)
    # the swing's controls are not optimal yet: there the two derivatives differ
    assert abs(closed["swing"] - held["swing"]) > 1e-3 * abs(held["swing"]), (closed, held)
