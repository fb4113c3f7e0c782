"""Case files, problems from phases, and `rh5opt solve` end to end."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rh5opt.case.schema import CaseError, load_case, parse_case, shipped_cases
from rh5opt.cli import main
from rh5opt.phases import swing_reference

DATA = Path(__file__).parent / "data"
SHORT = DATA / "walk-short.toml"


def test_every_shipped_case_builds_as_specified():
    cases = shipped_cases()
    assert {"walk-static", "walk-dynamic", "walk-dynamic-half", "jump-vertical", "jump-forward",
            "jump-obstacles", "balance", "squats"} <= set(cases)
    expected_T = {"walk-dynamic": 113, "walk-dynamic-half": 113, "jump-forward": 99,
                  "jump-vertical": 99, "walk-static": 501}
    for name, path in cases.items():
        case = load_case(path)
        problem = case.build()
        if name in expected_T:
            assert problem.T == expected_T[name], name
    j2 = load_case("J2").build()
    assert sum(1 for k in j2.knots if k.kind == "running" and not k.contacts) == 29
    assert [k.contacts for k in j2.knots if k.kind == "impulse"] == [("left", "right")]
    j3 = load_case("J3")
    assert j3.count == 3
    assert sum(1 for k in j3.build().knots if not k.contacts) == 45  # h = 0.25 m
    w2_half = load_case("W2-half")
    assert w2_half.robot_spec["foot_size"] == (0.10, 0.04)


def test_swing_reference_follows_the_spec():
    p0 = np.array([0.1, -0.1, 0.0])
    n, L, h = 38, 0.4, 0.05
    refs = np.array([swing_reference(p0, k, n, L, h) for k in range(n)])
    assert np.allclose(refs[:, 0], p0[0] + L * (np.arange(n) + 1) / n)
    assert refs[19, 2] == pytest.approx(h)         # apex at k = m
    assert refs[0, 2] == pytest.approx(0.0)
    assert refs[-1, 2] == pytest.approx(h * (1 - 18 / 19))


def test_w2_knots_carry_the_spec_costs():
    problem = load_case("W2").build()
    double = problem.knots[0].structure
    names = [c.name for c in double.costs]
    assert names == ["state", "ctrl", "limits", "friction_left", "cop_left", "friction_right", "cop_right"]
    swing = problem.knots[12].structure
    assert "track_right" in [c.name for c in swing.costs]
    impulse = problem.knots[50]
    assert impulse.kind == "impulse" and impulse.contacts == ("right",)
    assert [c.name for c in impulse.structure.costs] == ["impulse_state", "land_right"]
    # landing target: the right sole moved forward by the step length
    target = impulse.params["land_right.ref"]
    start = problem.knots[12].params["track_right.ref"][9:]
    assert target[0] == pytest.approx(start[0] - 0.4 / 38 + 0.4)


def _case(**overrides):
    data = {
        "name": "t", "robot": {"name": "rh5", "variant": "fixed-arms"},
        "costs": {"state": 10.0, "ctrl": 0.1},
        "phases": [{"kind": "double", "knots": 3, "dt": 0.03}],
    }
    data.update(overrides)
    return data


def test_unknown_keys_list_the_allowed_ones():
    with pytest.raises(CaseError, match=r"unknown key 'colour'.*'costs'.*'phases'"):
        parse_case(_case(colour="red"))
    with pytest.raises(CaseError, match=r"unknown key 'knot'.*did you mean 'knots'"):
        parse_case(_case(phases=[{"kind": "double", "knot": 3, "dt": 0.03}]))
    with pytest.raises(CaseError, match=r"unknown key 'stat' of \[costs\]; did you mean 'state'"):
        parse_case(_case(costs={"stat": 1.0}))
    with pytest.raises(CaseError, match=r"unknown phase kind 'hop'"):
        parse_case(_case(phases=[{"kind": "hop"}]))


def test_bad_values_are_named():
    with pytest.raises(CaseError, match=r"phases\[0\].knots must be an integer in \[1, 1e\+09\], not 0"):
        parse_case(_case(phases=[{"kind": "double", "knots": 0, "dt": 0.03}])).build()
    with pytest.raises(CaseError, match=r"phases\[0\].dt must be a number in \(0, 1\] s, not -0.03"):
        parse_case(_case(phases=[{"kind": "double", "knots": 3, "dt": -0.03}])).build()
    with pytest.raises(CaseError, match="ends with an impulse"):
        parse_case(_case(phases=[{"kind": "double", "knots": 3, "dt": 0.03},
                                 {"kind": "impulse", "feet": ["left"]}])).build()
    with pytest.raises(ValueError, match="FL_Sole"):
        parse_case(_case(robot={"name": "rh5", "variant": "fixed-arms",
                                "soles": ["FL_Sole", "FR_SupportCenter"]})).build()
    with pytest.raises(CaseError, match="at least one"):
        parse_case(_case(phases=[]))


def test_cli_reports_a_bad_case_without_traceback(capsys, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "bad"\n[robot]\nname = "rh5"\n[[phases]]\nkind = "double"\nknots = 3\n'
                   'dt = 0.03\nspeed = 2\n')
    assert main(["solve", str(bad), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rh5opt: error:") and "unknown key 'speed'" in err
    assert not (tmp_path / "out" / "summary.json").exists()
    assert main(["solve", "walk-dynamc"]) == 2
    assert "did you mean 'walk-dynamic'" in capsys.readouterr().err


@pytest.fixture(scope="module")
def short_solve(tmp_path_factory):
    out = tmp_path_factory.mktemp("walk-short")
    code = main(["solve", str(SHORT), "--out", str(out), "--quiet"])
    return code, out


def test_short_walk_converges_and_writes_everything(short_solve):
    code, out = short_solve
    assert code == 0
    summary = json.loads((out / "summary.json").read_text())
    for key in ("case", "robot", "nv", "knots", "solver", "iterations", "converged", "status", "cost",
                "stop", "solve_time_s", "build_time_s", "max_cop_outside_m", "max_gap"):
        assert key in summary, key
    assert summary["converged"] is True and summary["status"] == "converged"
    assert summary["stop"] < 1e-7
    assert summary["max_gap"] < 1e-8
    assert summary["knots"] == 4 + 12 + 1 + 4
    for f in ("solution.npz", "analysis.json", "trajectory_1khz.csv", "trajectory_1khz.npz",
              "figures/stability_top_view.png", "figures/task_space.pdf"):
        assert (out / f).is_file(), f
    analysis = json.loads((out / "analysis.json").read_text())
    assert {"classification", "worst_cop_margin_per_foot_m", "limits_table"} <= set(analysis)


def test_control_bounds_hold_on_the_solution(short_solve):
    from rh5opt.results.solution import Solution

    _, out = short_solve
    sol = Solution.load(out / "solution.npz")
    effort = load_case(SHORT).robot().effort_limit[6:]
    us = sol.us[np.all(np.isfinite(sol.us), axis=1)]
    assert np.all(np.abs(us) <= effort + 1e-12)


def test_warm_start_from_a_solution_stops_at_once():
    from rh5opt.pipeline import solve_problem

    case = load_case(SHORT)
    problem = case.build()
    first = solve_problem(case, problem, max_iter=200, verbose=False)
    assert first.result.converged
    again = solve_problem(case, problem, max_iter=200, verbose=False,
                          warm=(first.result.xs, first.result.us))
    assert again.result.converged and again.result.iterations <= 1
    assert again.result.cost == pytest.approx(first.result.cost, rel=1e-9)


def test_iteration_limit_is_reported_and_exits_non_zero(tmp_path, capsys):
    code = main(["solve", str(SHORT), "--out", str(tmp_path), "--quiet", "--max-iter", "2",
                 "--no-outputs"])
    assert code == 1
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["converged"] is False and summary["status"] == "max_iter"
    assert "NOT converged" in capsys.readouterr().out


def test_solve_with_ipopt_hard_constraints_writes_the_same_outputs(tmp_path):
    code = main(["solve", str(SHORT), "--out", str(tmp_path), "--quiet", "--solver", "ipopt",
                 "--hard-constraints", "--no-outputs"])
    assert code == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["solver"] == "ipopt (hard constraints)"
    assert summary["converged"] is True and summary["ipopt_status"] == ["Solve_Succeeded"]
    assert summary["max_constraint_violation"] <= 1e-6
    assert summary["max_gap"] <= 1e-6
    assert (tmp_path / "solution.npz").is_file()


def test_ipopt_options_need_the_ipopt_solver(capsys, tmp_path):
    assert main(["solve", str(SHORT), "--out", str(tmp_path), "--warm-start-fddp"]) == 2
    assert "need --solver ipopt" in capsys.readouterr().err
    assert main(["solve", str(SHORT), "--out", str(tmp_path), "--hessian", "exact"]) == 2


@pytest.mark.parametrize("name", ["W1", "W2", "W2-half", "J1", "J2", "J3", "balance", "squats",
                                  "step-up-platform"])
def test_shipped_cases_hold_every_cop_inside_its_foot_by_default(name):
    """The motions whose thesis statement needs the CoPs inside the feet solve with hard
    constraints by default, and every running contact knot has a CoP term per foot in
    contact that the hard mode turns into a constraint (so "dynamically balanced" is what
    the solver holds, not what it may reach). The solves themselves are in the closing
    note: W2 ends "dynamically balanced", W1, balance and squats "statically stable"."""
    from rh5opt.knots.constraints import is_constraint_term

    case = load_case(name)
    assert case.solver.hard is True
    problem = case.build()
    checked = 0
    for knot in problem.knots:
        if knot.kind != "running" or not knot.contacts:
            continue
        cops = {c.name for c in knot.structure.costs if c.name.startswith("cop_")
                and is_constraint_term(c, knot.kind)}
        assert cops == {f"cop_{foot}" for foot in knot.contacts}, (knot, cops)
        checked += 1
    assert checked > 0
    # one flag away: the penalized problem (what `rh5opt bench` hands Crocoddyl)
    assert case.set("solver.hard", False).solver.hard is False


def test_the_solo12_jump_parses_and_builds_with_its_motors_torque():
    """problems/solo12-jump.toml (no solve: that is measured in its [expected]): example-robot-
    data's Solo12 on its four point feet, its controls bounded by the 2.7 N·m the case states
    (the URDF's 1000 N·m is a placeholder), 56 knots with dynamics (16 of them in flight, one
    landing impulse of all four feet 0.10 m ahead) and the terminal, the contacts'
    constraints hard."""
    case = load_case("solo12-jump")
    assert case.robot_spec["name"] == "solo12" and case.robot_spec["effort"] == 2.7
    assert case.solver.hard
    problem = case.build()
    robot = problem.robot
    assert robot.contact_names == ("FL_FOOT", "FR_FOOT", "HL_FOOT", "HR_FOOT")
    assert problem.T == 56 and len(problem.knots) == 56
    assert sum(1 for k in problem.knots if k.kind == "running" and not k.contacts) == 16
    impulses = [k for k in problem.knots if k.kind == "impulse"]
    assert len(impulses) == 1 and set(impulses[0].contacts) == set(robot.contact_names)
    lb, ub = problem.control_limits()
    assert all(np.array_equal(u, np.full(robot.nv - 6, 2.7)) for u in ub if u is not None)


@pytest.mark.parametrize("name", ["solo12-jump", "anymal-walk", "anymal-trot", "anymal-pace",
                                  "anymal-bound", "anymal-jump"])
def test_the_plan_a_quadrupeds_controller_follows_stands_on_the_simulators_floor(name):
    """The quadrupeds' URDF FOOT frames are the centres of round feet (Solo12: 16 mm radius;
    ANYmal: spheres of 31 mm centred 23.25 mm above the frames): the contact points of the
    plan their controller follows (solo12-jump's own; ANYmal's ``[mpc] plan``, the offline
    plan being Crocoddyl's example) are the feet's bottoms, so its start rests on MuJoCo's
    floor: the ground's force at the first state is below half the weight (the feet just
    touch: 3 N of 24.5 N measured on Solo12) and no point is 0.5 mm deep, where at the frames
    the ground pushed with 6x (Solo12: 151 N) and 6.7x the weight (ANYmal: 2.0 kN)."""
    from rh5opt.sim import GainRule
    from rh5opt.sim.controller import Gains
    from rh5opt.sim.engines import engine_class
    from rh5opt.sim.model import build_sim_model

    case = load_case(name).for_mpc()
    robot = case.robot()
    assert all("offset" in c for c in case.robot_spec["contacts"])
    model = build_sim_model(dict(case.robot_spec), 0.7)
    zero = np.zeros(model.n_joints)
    nq = robot.model.nq

    def contacts_at(x):
        sim = engine_class("mujoco")(model, Gains(kp=zero, kd=zero, rule=GainRule()), 1e-3)
        try:
            sim.reset(x[:nq], x[nq:])
            return sim.contacts()
        finally:
            sim.close()

    contacts = contacts_at(robot.x0)
    weight = sum(inertia.mass for inertia in robot.model.inertias) * 9.81
    assert 0.0 <= contacts.forces[:, 2].sum() < 0.5 * weight
    assert contacts.positions.size == 0 or np.all(contacts.positions[:, 2] > -0.5e-3)
    # and the feet do touch: 1 mm lower, every foot carries part of the weight
    low = robot.x0.copy()
    low[2] -= 1e-3
    touching = set(contacts_at(low).links)
    assert len(touching) >= 4, touching
