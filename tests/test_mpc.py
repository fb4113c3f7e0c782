"""rh5opt.mpc: the receding horizon over the plan's knots, the feedback law, the delay, the
command and one short closed loop in MuJoCo.

The horizon tests run on the tiny biped (four knot structures, an impulse, seconds to
build); the closed loop runs the shortened W2 of ``tests/sim_data.py`` in MuJoCo.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from tests.mpc_data import TINY, tiny_plan

DATA = TINY.parent

from rh5opt.mpc.policy import DelayRule, Policy, next_tick



@pytest.fixture(scope="module")
def tiny():
    return tiny_plan()


def _near(ev, xs, scale, seed):
    rng = np.random.default_rng(seed)
    return [ev.integrate(x, scale * rng.standard_normal(ev.ndx)) for x in xs]


def test_the_continued_plan_is_the_plans_knots_then_copies_of_its_last(tiny) -> None:
    problem, extended = tiny.problem, tiny.plan.problem
    assert extended.knots[:problem.T] == problem.knots  # the same Knot objects
    assert {id(s) for s in extended.structures()} == {id(s) for s in problem.structures()}
    last = problem.knots[-1]
    for knot in extended.knots[problem.T:]:
        assert knot.structure is last.structure and knot.phase == "hold"
        assert all(np.array_equal(knot.params[k], last.params[k]) for k in last.params)
    assert np.allclose(np.diff(extended.times[problem.T:]), last.dt)


@pytest.mark.parametrize("k0", [0, 2, "last"])
def test_a_horizon_evaluates_the_plans_knots(tiny, k0) -> None:
    """Values and derivatives of a window equal the plan evaluator's at the same knots
    (the window across the impulse, and the last one, in the hold)."""
    from rh5opt.mpc.horizon import HorizonProblem

    plan, ev = tiny.plan, tiny.evaluator
    horizon = HorizonProblem(ev, plan)
    horizon.prepare(8)
    if k0 == "last":
        k0 = next(k for k in range(plan.T, -1, -1) if k + plan.knots_for(0, 0.09) <= plan.T)
    n = plan.knots_for(k0, 0.09)
    xs_full = _near(ev, plan.xs, 1e-3, seed=k0)
    us_full = [u + 0.1 * np.sin(np.arange(u.size) + k) for k, u in enumerate(plan.us)]
    horizon.set_window(k0, n, xs_full[k0])
    xs, us = xs_full[k0:k0 + n + 1], us_full[k0:k0 + n]
    assert horizon.nus == [int(ev.nus[k0 + i]) for i in range(n)]
    assert any(horizon.nus) and (k0 != 2 or 0 in horizon.nus)  # k0 = 2 holds the impulse
    D = horizon.calc_diff_all(xs, us)
    F = ev.calc_diff_all(xs_full, us_full)
    xnext, costs = horizon.calc_all(xs, us)
    for i in range(n):
        k = k0 + i
        assert ev.knot_parameters(k).tolist() == plan.problem.knots[k].parameter_vector().tolist()
        for name in ("Fz", "Lz", "Lzz"):
            np.testing.assert_allclose(getattr(D, name)[i], getattr(F, name)[k], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(D.xnext[i], F.xnext[k], rtol=0, atol=1e-12)
        np.testing.assert_allclose([D.cost[i], costs[i]], F.cost[k], rtol=1e-12)
        np.testing.assert_allclose(xnext[i], F.xnext[k], rtol=0, atol=1e-12)
        x1, c1 = horizon.calc_knot(i, xs[i], us[i])
        np.testing.assert_allclose(x1, F.xnext[k], rtol=0, atol=1e-12)
        assert c1 == pytest.approx(F.cost[k], rel=1e-12)


def test_the_horizon_ends_with_the_plans_cost_to_go(tiny) -> None:
    """Terminal cost Vx·d + ½ dᵀVxx d (d = x ⊖ x*) by hand; its gradient by central
    differences along the tangent space."""
    from rh5opt.mpc.horizon import HorizonProblem

    plan, ev = tiny.plan, tiny.evaluator
    horizon = HorizonProblem(ev, plan)
    n = plan.knots_for(1, 0.09)
    horizon.set_window(1, n, plan.xs[1])
    e = 1 + n
    x = _near(ev, [plan.xs[e]], 1e-2, seed=7)[0]
    d = ev.difference(plan.xs[e], x)
    expected = plan.Vx[e] @ d + 0.5 * d @ plan.Vxx[e] @ d
    assert horizon.calc_knot(n, x, None)[1] == pytest.approx(expected, rel=1e-12)
    cost, grad, hess = horizon.cost_to_go.derivatives(x)
    h = 1e-6
    fd = np.array([(horizon.cost_to_go.cost(ev.integrate(x, h * z)) - horizon.cost_to_go.cost(ev.integrate(x, -h * z)))
                   / (2 * h) for z in np.eye(ev.ndx)])
    np.testing.assert_allclose(grad, fd, rtol=1e-5, atol=1e-6 * np.abs(fd).max())
    assert np.abs(plan.Vxx[e]).max() > 0 and np.abs(hess - hess.T).max() < 1e-9 * np.abs(hess).max()


def test_from_the_reference_state_the_horizon_keeps_the_reference(tiny) -> None:
    """With the cost-to-go as terminal, the horizon's optimum from the reference state is
    the reference itself (a plain terminal would pull it off the plan)."""
    from rh5opt.mpc.horizon import HorizonProblem
    from rh5opt.solvers import BoxFDDP

    plan, ev = tiny.plan, tiny.evaluator
    horizon = HorizonProblem(ev, plan)
    for k0 in (0, 3):
        n = plan.knots_for(k0, 0.09)
        horizon.set_window(k0, n, plan.xs[k0])
        xs, us = horizon.guess(None)
        result = BoxFDDP(horizon, th_stop=1e-12).solve(xs, us, max_iter=50, init_reg=1e-9)
        assert result.converged, result.status
        worst = max(np.abs(ev.difference(plan.xs[k0 + i], result.xs[i])).max() for i in range(n + 1))
        assert worst < 1e-5, (k0, worst)


def test_the_warm_start_is_the_last_solution_shifted_by_plan_knot(tiny) -> None:
    from rh5opt.mpc.horizon import HorizonProblem

    plan, ev = tiny.plan, tiny.evaluator
    horizon = HorizonProblem(ev, plan)
    n = plan.knots_for(3, 0.09)
    x_measured = _near(ev, [plan.xs[3]], 1e-2, seed=3)[0]
    horizon.set_window(3, n, x_measured)
    previous_xs = [np.full(ev.nx, 100.0 + j) for j in range(n + 1)]
    previous_us = [np.full(ev.nus[1 + j], 200.0 + j) for j in range(n)]
    xs, us = horizon.guess((1, previous_xs, previous_us))
    assert np.array_equal(xs[0], x_measured)
    for i in range(1, n + 1):
        j = i + 2
        want = previous_xs[j] if j <= n else plan.xs[3 + i]
        assert np.array_equal(xs[i], want), i
    for i in range(n):
        j = i + 2
        assert np.array_equal(us[i], previous_us[j] if j < n else plan.us[3 + i]), i


def _euclid():
    return (lambda x, dx: x + dx), (lambda x0, x1: x1 - x0)


def test_the_feedback_law_by_hand() -> None:
    """Knots: running [0, 0.03), running [0.03, 0.06), impulse at 0.06, running
    [0.06, 0.09), terminal at 0.09."""
    integrate, difference = _euclid()
    xs = [np.array([0.0, 1.0]), np.array([1.0, 3.0]), np.array([2.0, 2.0]), np.array([5.0, 0.0]),
          np.array([6.0, -1.0])]
    us = [np.array([1.0]), np.array([2.0]), np.zeros(0), np.array([4.0])]
    K = [np.array([[1.0, 2.0]]), np.array([[3.0, -1.0]]), np.zeros((0, 2)), np.array([[0.5, 0.25]])]
    policy = Policy(7, [0.0, 0.03, 0.06, 0.06, 0.09], [0.03, 0.03, 0.0, 0.03], xs, us, K, 0.0)
    x = np.array([1.7, 2.9])
    # t = 0.045: knot 1, halfway between x*_1 and x*_2
    ref = xs[1] + 0.5 * (xs[2] - xs[1])
    assert policy.control(x, 0.045, integrate, difference) == pytest.approx(2.0 - K[1] @ (x - ref))
    # t = 0.06: the impulse is never applied; the running knot after it, toward x*_3
    assert policy.knot_at(0.06) == 3
    assert policy.control(x, 0.06, integrate, difference) == pytest.approx(4.0 - K[3] @ (x - xs[3]))
    # past the end: the last running knot toward the terminal state
    assert policy.control(x, 0.2, integrate, difference) == pytest.approx(4.0 - K[3] @ (x - xs[4]))
    # before the first knot: the first running knot at its start
    assert policy.control(x, -0.01, integrate, difference) == pytest.approx(1.0 - K[0] @ (x - xs[0]))


def test_the_pd_feedback_law_by_hand() -> None:
    """``[mpc] feedback = "pd"``: u*_i − kp dq − kd dv on the joints' entries of x ⊖ x*,
    the base's (the first entries of each half) not fed back; sizes that do not fit are an
    error, not a silently wrong torque."""
    xs = [np.zeros(6), np.zeros(6)]
    us = [np.array([1.0, -2.0])]
    policy = Policy(0, [0.0, 0.01], [0.01], xs, us, [np.zeros((2, 6))], 0.0)
    dx = np.array([9.0, 0.1, -0.2, 7.0, 0.5, 3.0])  # (base, 2 joints) of q, then of v
    kp, kd = np.array([100.0, 200.0]), np.array([1.0, 2.0])
    u = policy.pd_control(0, dx, kp, kd)
    assert u == pytest.approx([1.0 - 100.0 * 0.1 - 1.0 * 0.5, -2.0 + 200.0 * 0.2 - 2.0 * 3.0])
    with pytest.raises(ValueError, match="PD feedback of 3 joints"):
        policy.pd_control(0, dx, np.ones(3), np.ones(3))
    with pytest.raises(ValueError, match="pd_gains"):
        from rh5opt.mpc.controller import MPCSettings

        MPCSettings(0.6, 33.3, 1, feedback="pd")
    with pytest.raises(ValueError, match="feedback must be"):
        MPCSettings(0.6, 33.3, 1, feedback="lqr")


def test_the_gains_are_the_sensitivity_of_the_optimal_control(tiny) -> None:
    """The law's sign convention is the solver's: re-solving from x0 ⊕ δ gives the first
    control u*₀ − K₀ δ to first order. (To 10 % here, not exactly: the gains are those of
    the Gauss-Newton model of the knots; the opposite sign is off by 200 %.)"""
    from rh5opt.mpc.horizon import HorizonProblem
    from rh5opt.solvers import BoxFDDP

    plan, ev = tiny.plan, tiny.evaluator
    horizon = HorizonProblem(ev, plan)
    n = plan.knots_for(0, 0.09)
    x0 = _near(ev, [plan.xs[0]], 2e-3, seed=11)[0]

    def solve(x):
        horizon.set_window(0, n, x)
        solver = BoxFDDP(horizon, th_stop=1e-14)
        xs, us = horizon.guess(None)
        r = solver.solve(xs, us, max_iter=100, init_reg=1e-9)
        assert r.converged, r.status
        return r, [K.copy() for K in solver.K]

    base, K = solve(x0)
    policy = Policy(0, plan.times[:n + 1], plan.dts()[:n], base.xs, base.us, K, 0.0)
    delta = 1e-4 * np.random.default_rng(5).standard_normal(ev.ndx)
    x1 = ev.integrate(x0, delta)
    moved, _ = solve(x1)
    predicted = policy.control(x1, 0.0, ev.integrate, ev.difference)
    change = moved.us[0] - base.us[0]
    assert np.linalg.norm(change) > 1e-3
    assert np.linalg.norm(predicted - moved.us[0]) < 0.2 * np.linalg.norm(change)
    flipped = 2 * base.us[0] - predicted
    assert np.linalg.norm(flipped - moved.us[0]) > 1.5 * np.linalg.norm(change)


def test_the_delay_rule() -> None:
    measured = DelayRule("measured", 1e-3)
    assert measured.effective(0.1, 0.0042) == pytest.approx(0.105)
    assert measured.effective(0.1, 0.0) == pytest.approx(0.101)  # never at once
    assert DelayRule(0.0, 1e-3).effective(0.2, 5.0) == pytest.approx(0.201)
    assert DelayRule(0.01, 1e-3).effective(0.2, 5.0) == pytest.approx(0.21)
    assert next_tick(0.205, 100.0) == pytest.approx(0.21) and next_tick(0.21, 100.0) == pytest.approx(0.21)
    for bad in (-0.01, float("nan"), "later"):
        with pytest.raises(ValueError, match="delay"):
            DelayRule(bad, 1e-3)


@pytest.mark.parametrize("delay, rate, updates_at", [
    (0.005, 100.0, [0.01, 0.02, 0.03, 0.04]),     # each in force 5 ms after its measurement
    (0.015, 100.0, [0.01, 0.03]),                 # longer than 1/rate: the next tick after it
    (0.0, 200.0, [0.005, 0.01, 0.015, 0.02, 0.025, 0.03, 0.035, 0.04, 0.045]),
])
def test_an_update_takes_effect_after_its_delay(tiny, delay, rate, updates_at) -> None:
    from rh5opt.mpc.controller import MPCController, MPCSettings

    plan, ev = tiny.plan, tiny.evaluator
    nq, nv = plan.problem.robot.model.nq, plan.problem.robot.model.nv
    joints = np.arange(nv - 6)
    controller = MPCController(ev, plan, MPCSettings(0.09, rate, 1, delay), joints, joints, joints,
                               nv - 6, 1e-3)
    controller.start(0.0, plan.xs[0])
    in_force = []
    for k in range(50):
        t = k * 1e-3
        x = plan.xs[plan.nearest_knot(t)]
        controller.torques(k, t, x[:nq], x[nq:], np.zeros(nv - 6))
        in_force.append(controller.policy)
    measured = [u.measured_at for u in controller.updates[1:]]
    assert measured == pytest.approx(updates_at)
    assert [u.solver for u in controller.updates] == ["c"] * len(controller.updates)
    effective = max(delay, 1e-3)
    for update in controller.updates[1:]:
        assert update.active_from == pytest.approx(update.measured_at + effective)
        first = int(round(update.active_from * 1e3))
        if first < 50:
            assert in_force[first].active_from == pytest.approx(update.active_from)
            assert in_force[first - 1] is not in_force[first]


@pytest.mark.parametrize("arguments, message", [
    (["--rate", "0"], "update rate must lie in (0, 1000] Hz"),
    (["--rate", "1001"], "update rate must lie in (0, 1000] Hz"),
    (["--horizon", "30"], "longer than the motion"),
    (["--max-iter", "0"], "max_iter must be a positive integer"),
    (["--engine", "gazebo"], "gazebo"),
    (["--damping", "-1"], "damping must be"),
    (["--set", "solver.nope=1"], "unknown key 'solver.nope'"),
    (["--set", "solver.max_iter=-3"], "[solver].max_iter"),
    (["--threads", "2", "--exported", "nowhere"], "the exported library solves in one thread"),
    (["--feedback", "lqr"], "invalid choice: 'lqr'"),
    (["--set", "mpc.feedback='lqr'"], "[mpc].feedback must be one of 'riccati', 'pd'"),
])
def test_bad_input_exits_2_and_writes_nothing(tmp_path: Path, capsys, arguments, message) -> None:
    from rh5opt.cli import main

    out = tmp_path / "out"
    assert main(["mpc", str(TINY), "--out", str(out), *arguments]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rh5opt: error:") and message in err, err
    assert not out.exists()


def test_set_edits_the_case_the_mpc_plans(tmp_path: Path, capsys) -> None:
    """``--set`` reaches the plan: one iteration (``solver.max_iter=1``) does not converge, so
    the MPC refuses it (without ``--set`` reaching the planner the tiny case converges)."""
    from rh5opt.cli import main

    out = tmp_path / "out"
    assert main(["mpc", str(TINY), "--set", "solver.max_iter=1", "--out", str(out),
                 "--horizon", "0.06"]) == 2
    err = capsys.readouterr().err
    assert "did not converge" in err and "MPC follows converged plans only" in err, err
    assert not out.exists()


def test_a_motion_shorter_than_the_default_horizon_is_one_window(tmp_path: Path) -> None:
    """Without --horizon a motion shorter than the default 0.6 s (the tiny case: 0.15 s; the
    ANYmal trot: 0.54 s) is followed with windows of the whole motion; it was an error ("the
    horizon is longer than the motion") that made every short motion need --horizon."""
    from rh5opt.cli import main
    from rh5opt.mpc.run import DEFAULT_HORIZON_S, window_horizon

    assert window_horizon(None, DEFAULT_HORIZON_S, 0.54) == 0.54
    assert window_horizon(None, DEFAULT_HORIZON_S, 2.0) == DEFAULT_HORIZON_S
    assert window_horizon(0.8, 0.8, 0.54) == 0.8   # asked for: the caller refuses it
    out = tmp_path / "out"
    # followed, not refused (exit 2); whether the tiny biped stays up is not asked (it falls
    # with any horizon: its plan is not made to be tracked)
    assert main(["mpc", str(TINY), "--out", str(out), "--no-figures", "--no-pd", "--hold", "0.05",
                 "--quiet"]) in (0, 1)
    summary = json.loads((out / "mpc.json").read_text())
    assert summary["settings"]["horizon_s"] == pytest.approx(0.15, abs=1e-12)


def test_a_free_timing_plan_is_followed_on_its_optimized_time_grid(tmp_path: Path) -> None:
    """The MPC keeps the durations a free-timing solve chose (issue 26): `--plan` of a
    free-timing result is followed on that result's knot times (it was refused: "does not
    have the knots of the case"), and planned anew it is planned as `rh5opt solve` plans it,
    trajectory and durations (it was solved at the initial steps)."""
    from rh5opt.cli import main
    from rh5opt.mpc import mpc
    from rh5opt.results.solution import Solution

    case = DATA / "tiny-free-timing.toml"
    out = tmp_path / "plan"
    assert main(["solve", str(case), "--out", str(out), "--no-outputs", "--quiet"]) == 0
    solved = Solution.load(out / "solution.npz")
    initial = 0.05 * 10 + 0.05 * 1  # the sway groups' init (5 + 5 knots), not what was chosen
    assert abs(solved.times[10] - initial + 0.05) > 1e-3
    followed = mpc(case, plan=out, hold=0.05, pd_baseline=False, write=False, horizon=0.06)
    assert followed.summary["plan"]["duration_s"] == pytest.approx(solved.times[-1], abs=1e-12)
    anew = mpc(case, hold=0.05, pd_baseline=False, write=False, horizon=0.06)
    assert anew.summary["plan"]["duration_s"] == pytest.approx(solved.times[-1], abs=1e-9)
    assert anew.summary["plan"]["cost"] == pytest.approx(solved.cost, rel=1e-9)
    # the default update rate is one per optimized first step (it was the initial 50 ms's)
    for run in (followed, anew):
        assert run.summary["settings"]["rate_hz"] == pytest.approx(1 / solved.dts[0], rel=1e-9)
    assert abs(1 / solved.dts[0] - 1 / 0.05) > 1.0


def test_the_hold_of_a_free_timing_plan_takes_its_last_phase_s_nominal_step(tmp_path: Path) -> None:
    """A free-timing plan whose last phase chose a step shorter than its nominal one is held
    at the nominal step (J1 with free timing: its recovery took 5 ms, and a window of the hold
    held 120 knots): the hold knots have a structure of their own (the knots of one free-dt
    structure share one time step) with the same compiled functions (its key), and the
    compiled continued problem integrates them over that step. A step at or above the
    nominal one is kept, on the plan's own structure."""
    from rh5opt.case.schema import load_case
    from rh5opt.compiled import CompiledProblem
    from rh5opt.knots.compiled import structure_key
    from rh5opt.knots.free_dt import TIME_STEP
    from rh5opt.mpc.horizon import HOLD_PHASE, extend_plan

    text = (DATA / "tiny-free-timing.toml").read_text()
    assert text.rstrip().endswith("dt = 0.03")
    case_file = tmp_path / "tiny-free-hold.toml"
    text = text.rstrip()[: -len("dt = 0.03")] + "dt = { min = 0.005, max = 0.1, init = 0.03 }\n"
    case_file.write_text(text.replace('name = "tiny_biped.urdf"', f'name = "{DATA / "tiny_biped.urdf"}"'))
    case = load_case(case_file)
    problem = case.build()
    last = problem.knots[-1].structure
    assert getattr(last, "free_dt", False) and last.dt == pytest.approx(0.03)
    for step, copied in ((0.01, True), (0.03, False), (0.05, False)):
        for knot in problem.knots:  # as if the solve had chosen `step` for the last phase
            if knot.structure is last:
                knot.params[TIME_STEP] = np.array([step])
        xs = [problem.x0.copy() for _ in range(problem.T + 1)]
        us = problem.quasi_static_controls(xs)
        plan = extend_plan(problem, xs, us, horizon_s=0.09, hold_s=0.06)
        hold = plan.problem.knots[len(problem.knots):]  # (the case calls its last phase "hold" too)
        assert {k.phase for k in hold} == {HOLD_PHASE}
        held = max(step, 0.03)
        assert np.allclose([k.dt for k in hold], held, rtol=0, atol=1e-15)
        assert len(hold) == int(np.ceil(0.15 / held - 1e-9)) + 1
        assert (hold[0].structure is not last) == copied
        assert structure_key(hold[0].structure) == structure_key(last)
        assert np.allclose(np.diff(plan.times[problem.T:]), held)
    # the compiled continued problem integrates the hold over 30 ms, the last phase over 10
    for knot in problem.knots:
        if knot.structure is last:
            knot.params[TIME_STEP] = np.array([0.01])
    plan = extend_plan(problem, xs, us, horizon_s=0.09, hold_s=0.06)
    ev = CompiledProblem(plan.problem, verbose=False)
    nv = problem.robot.nv
    x = problem.x0.copy()
    x[-nv:] = 0.1 * np.random.default_rng(3).standard_normal(nv)
    u = plan.us[problem.T - 1]
    dv = {}
    for k, dt in ((problem.T - 1, 0.01), (problem.T, 0.03)):
        x_next, _ = ev.calc_knot(k, x, u)
        dv[dt] = (np.asarray(x_next)[-nv:] - x[-nv:]) / dt  # the acceleration, whatever dt
    assert np.allclose(dv[0.01], dv[0.03], rtol=1e-9, atol=1e-9)
    assert np.abs(dv[0.01]).max() > 1.0  # not at rest: the check above compares something


def test_torques_over_the_effort_limits_are_reported_per_joint() -> None:
    """What the mpc summary says of a plan solved without torque bounds (J3 as the thesis
    solved it): the largest excess per joint over its limit, impulse rows (NaN) skipped."""
    from rh5opt.mpc.run import torque_over_limit

    us = np.array([[10.0, -5.0, 1.0], [np.nan, np.nan, np.nan], [-12.5, 3.0, 0.5]])
    effort = np.array([11.0, 6.0, 1.0])
    assert torque_over_limit(us, effort, ["a", "b", "c"]) == {"a": 1.5}
    assert torque_over_limit(us, effort + 2.0, ["a", "b", "c"]) == {}
    assert torque_over_limit(np.zeros((0, 3)), effort, ["a", "b", "c"]) == {}


@pytest.mark.parametrize("solver, hint", [("fddp", "--set solver.name=box-fddp"),
                                          ("box-fddp", "--set solver.control_bounds=effort")])
def test_the_summary_says_how_to_plan_within_the_torque_limits(solver, hint) -> None:
    """FDDP plans without torque bounds (ANYmal's Crocoddyl examples): the summary's hint for
    a plan over the limits names box-FDDP there, the effort bounds elsewhere (J3)."""
    from rh5opt.cli.mpc import format_summary

    summary = {"case": "c", "engine": "mujoco", "fell": False, "simulated_s": 1.0,
               "real_time_factor": 2.0, "updates": 3,
               "settings": {"horizon_s": 0.6, "rate_hz": 100.0, "max_iter": 1},
               "solve_time_ms": {"median": 1.0, "p95": 1.0, "max": 1.0},
               "solve_cpu_ms": {"median": 1.0, "p95": 1.0},
               "iterations_per_update": {"median": 1, "max": 1},
               "base_position_error_max_m": [0.0, 0.0, 0.0],
               "plan": {"torque_over_limit_Nm": {"LF_HFE": 59.4}, "solver": solver,
                        "edits": {}}}
    text = format_summary(summary)
    assert f"plan within the limits with {hint}" in text, text


def test_a_plan_that_does_not_converge_is_refused(tmp_path: Path, capsys) -> None:
    from rh5opt.cli import main

    text = TINY.read_text().replace("max_iter = 20", "max_iter = 1")
    assert "max_iter = 1\n" in text
    case = tmp_path / "tiny-one-iteration.toml"
    case.write_text(text.replace("../data/", str(DATA) + "/").replace(
        'name = "tiny_biped.urdf"', f'name = "{DATA / "tiny_biped.urdf"}"'))
    out = tmp_path / "out"
    assert main(["mpc", str(case), "--out", str(out), "--horizon", "0.06"]) == 2
    err = capsys.readouterr().err
    assert "did not converge" in err and "MPC follows converged plans only" in err, err
    assert not out.exists()


def test_a_short_walk_under_mpc_in_mujoco(tmp_path: Path, capsys) -> None:
    pytest.importorskip("mujoco")
    from rh5opt.cli import main
    from rh5opt.mpc.run import MPC_KEYS
    from tests.sim_data import WALK_SHORT, walk_short_dir

    out = tmp_path / "mpc"
    status = main(["mpc", str(WALK_SHORT), "--plan", str(walk_short_dir()), "--horizon", "0.15",
                   "--hold", "0.2", "--delay", "0.01", "--out", str(out), "--quiet", "--no-figures"])
    printed = capsys.readouterr().out
    assert status == 0, printed
    summary = json.loads((out / "mpc.json").read_text())
    assert set(MPC_KEYS) <= set(summary)
    assert summary["fell"] is False and summary["fall_time_s"] is None
    simulated = summary["simulated_s"]
    assert simulated == pytest.approx(0.57 + 0.2, abs=1e-9)
    # one update per 30 ms tick (the first before the clock starts), each 10 ms late
    assert summary["updates"] == 1 + int(simulated / 0.03 + 1e-9)
    assert all(u["active_from"] == pytest.approx(u["t"] + 0.01) for u in summary["update_log"][1:])
    assert set(summary["solve_time_ms"]) == set(summary["solve_cpu_ms"]) == {"median", "p95", "p99", "max"}
    assert summary["iterations_per_update"]["max"] == 1
    assert summary["failed_updates"] == 0
    # within 15 mm of the plan (measured: 11, 4, 5 mm), and nearer to it than PD tracking in
    # the walking direction, where PD lags (15 mm)
    mpc_error, pd_error = summary["base_position_error_max_m"], summary["pd"]["base_position_error_max_m"]
    assert max(mpc_error) < 0.015 and mpc_error[0] < pd_error[0], (mpc_error, pd_error)
    for name in ("mpc_log.npz", "pd_log.npz", "mpc_updates.csv", "solution.npz"):
        assert (out / name).is_file()
    header, *rows = (out / "mpc_updates.csv").read_text().splitlines()
    assert header.split(",")[-2:] == ["solver", "accepted"] and len(rows) == summary["updates"]
    # with one iteration, an update accepted a step (1) or rejected every step (0)
    assert {row.split(",")[-1] for row in rows} <= {"0", "1"}
    assert summary["rejecting_updates"]["of"] == summary["updates"]
    assert summary["rejecting_updates"]["count"] == sum(row.endswith(",0") for row in rows)
    assert [row.split(",")[-2] for row in rows] == ["c"] * len(rows)  # every update in C
    assert "stayed up" in printed


def test_a_push_toward_the_swing_side_is_caught_by_moving_the_touchdown(tmp_path: Path) -> None:
    """The short walk pushed sideways toward its swinging foot (600 N for 0.1 s from
    0.22 s, mid swing): with the plan's footholds it falls after touchdown (measured at
    0.90–0.98 s for 550–700 N); with the capture-point rule the right foot lands wider and
    it stays up (up to 700 N; 900 N falls either way)."""
    pytest.importorskip("mujoco")
    import rh5opt
    from tests.sim_data import WALK_SHORT, walk_short_dir

    push = ["t=0.22,force=0,-600,0,duration=0.1"]
    runs = {mode: rh5opt.mpc(WALK_SHORT, plan=walk_short_dir(), pushes=push, pd_baseline=False,
                             write=False, figures=False, delay=0.01, footholds=mode, hold=0.6,
                             horizon=0.15)
            for mode in ("capture-point", "plan")}
    assert runs["plan"].fell and runs["plan"].summary["foothold_shifts"] == []
    for run in runs.values():  # every update of both runs solved in C
        assert {u["solver"] for u in run.summary["update_log"]} == {"c"}
    caught = runs["capture-point"]
    assert not caught.fell, caught.summary["fall_reason"]
    (shift,) = caught.summary["foothold_shifts"]
    assert shift["foot"] == "right" and shift["shift_m"][1] < -0.1 and shift["shift_m"][0] == 0.0
    # the foot landed outward by at least half the shift (measured 0.115 m of 0.2 m: the
    # robot leans toward it, so it meets the ground before the end of its swing)
    log = caught.log
    k = int(round(0.55 / (log.t[1] - log.t[0])))
    moved = log.sole_position[k, 1, 1] - log.sole_position_ref[k, 1, 1]
    assert moved < 0.5 * shift["shift_m"][1], moved
    assert caught.summary["settings"]["footholds"]["mode"] == "capture-point"


def test_solo12_jump_lands_under_mpc_with_joint_pd_feedback() -> None:
    """At solo12-jump's landing the window gains reach 12 770 N m/rad for 2.7 N m motors
    (docs/guide/mpc.md) and under them the robot falls at 0.42 s; its ``[mpc] feedback =
    "pd"`` (joint PD around each update's reference) lands and stays up, on a fixed delay so
    that the run does not depend on the machine's speed. A sign error in the PD law (planted)
    falls at once."""
    from rh5opt.mpc.run import mpc

    r = mpc("solo12-jump", "mujoco", pd_baseline=False, write=False, figures=False, delay=0.003)
    s = r.summary
    assert s["settings"]["feedback"] == "pd" and s["settings"]["pd_gains"]["kp"][0] == 135.0
    assert not r.fell, s.get("fall_reason")
    assert s["base_position_error_max_m"][2] < 0.04, s["base_position_error_max_m"]


def test_the_cli_offers_the_feedback_laws_the_schema_has() -> None:
    """``rh5opt mpc --feedback`` spells its choices (its parser imports no case module);
    they are the schema's ``MPC_FEEDBACK``."""
    import argparse

    from rh5opt.case.schema import MPC_FEEDBACK
    from rh5opt.cli.mpc import add_arguments

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    for law in MPC_FEEDBACK:  # each is taken (another is refused: test_bad_input_exits_2...)
        assert parser.parse_args(["W2", "--feedback", law]).feedback == law
