"""A turning step: the support rectangle and friction cone follow the sole's planned heading.

Oracles and tolerances:
- the CoP rows of a sole turned by ψ, ``cop_matrix(X, Y, Rz(ψ))``: wrenches built here from a
  point force at a known point of the turned rectangle (``τ = p × f``) give rows ≥ 0, exactly
  zero on the two edges through a corner (1e-12), and a point inside the world-aligned
  rectangle but outside the turned one violates a row;
- the turned knot against Crocoddyl 3.2.1 (``CoPSupport`` and ``FrictionCone`` with the same
  rotation): cost, every named cost and the derivatives to 1e-8 relative (the parity
  measure of ``tests/test_knot_parity.py``);
- the plan: the step's swing reference turns linearly to ψ (the placement parameters hold
  ``Rz(ψ (k+1)/n)``), every knot records the headings, knots after the landing put the
  right sole's CoP rectangle and cone at ψ (their ``.yaw`` knot parameters);
- the hard solve (augmented Lagrangian) converges and the right sole's CoP, recomputed here
  from the stored wrenches in the turned rectangle, stays inside to 1e-7 m; the analysis
  judges on the planned headings (``thresholds.heading == "plan"``), finds the motion
  balanced, and the landed sole's kinematic yaw is ψ to 0.02 rad.

Run time (warm compile cache): ~20 s.
"""

from __future__ import annotations

from rh5opt.knots import evaluate_knot

from pathlib import Path

import numpy as np
import pytest

from rh5opt.analysis import analyze
from rh5opt.case.schema import load_case
from rh5opt.knots import CoPResidual, FrictionConeResidual, cop_matrix
from rh5opt.knots.context import placement_from_parameter
from rh5opt.phases import yaw_rotation
from rh5opt.pipeline import solve_problem, to_solution

from .knot_checks import close, random_state

import crocoddyl  # the parity oracle: a test dependency, never skipped

WALK = Path(__file__).parent / "data" / "walk-short.toml"
YAW = 0.3
X, Y = 0.10, 0.04


@pytest.fixture(scope="module")
def turning_case(tmp_path_factory):
    text = WALK.read_text().replace('swing = "right"', f'swing = "right"\nyaw = {YAW}')
    path = tmp_path_factory.mktemp("turning") / "walk-short-turning.toml"
    path.write_text(text.replace('name = "walk-short"', 'name = "walk-short-turning"'))
    return load_case(path)


@pytest.fixture(scope="module")
def problem(turning_case):
    return turning_case.build()


def point_wrench(point: np.ndarray, force: np.ndarray) -> np.ndarray:
    return np.concatenate([force, np.cross(point, force)])


def test_cop_rows_of_a_turned_sole():
    R = yaw_rotation(YAW)
    A = cop_matrix(X, Y, R)
    f = np.array([0.0, 0.0, 300.0])
    for corner in ([X, Y], [-X, Y], [-X, -Y], [X, -Y]):
        rows = A @ point_wrench(R @ np.array([*corner, 0.0]), f)
        assert np.all(rows >= -1e-12) and np.sum(np.abs(rows) < 1e-12) == 2
    inside_aligned = np.array([X - 0.001, Y - 0.001, 0.0])   # the aligned corner
    local = R.T @ inside_aligned
    assert abs(local[0]) > X or abs(local[1]) > Y                # ... is outside the turned sole
    assert np.min(A @ point_wrench(inside_aligned, f)) < 0


def test_the_plan_turns_the_swinging_sole(problem):
    step = [k for k in problem.knots if k.phase == "right step"]
    n = len(step)
    for i, knot in enumerate(step):
        R, _ = placement_from_parameter(knot.params["track_right.ref"])
        assert np.allclose(R, yaw_rotation(YAW * (i + 1) / n), atol=1e-15)
        assert knot.headings == {"left": 0.0, "right": pytest.approx(YAW * (i + 1) / n)}
        assert knot.params["cop_left.yaw"] == 0.0              # the stance sole: heading 0
        assert knot.params["friction_left.yaw"] == 0.0
    after = problem.all_knots[-1]
    assert after.headings == {"left": 0.0, "right": YAW}
    landed = [k for k in problem.knots if k.kind == "running" and "right" in k.contacts
              and k.time > step[-1].time]
    assert landed
    for knot in landed:   # the headings are knot parameters of the shared structures
        for c in knot.structure.costs:
            if c.name in ("cop_right", "friction_right"):
                assert c.residual.yaw_parameter and c.residual.rotation is None
                assert knot.params[c.name + ".yaw"] == pytest.approx(YAW, abs=1e-15)
            if c.name in ("cop_left", "friction_left"):
                assert knot.params[c.name + ".yaw"] == 0.0


def test_the_turned_knot_equals_crocoddyl(problem):
    from rh5opt.peers.crocoddyl import action_model

    knot = next(k for k in problem.knots if k.kind == "running" and "right" in k.contacts
                and k.headings["right"] == YAW)
    structure, robot = knot.structure, problem.robot
    assert any(isinstance(c.residual, (CoPResidual, FrictionConeResidual))
               and knot.params[c.name + ".yaw"] == pytest.approx(YAW) for c in structure.costs)
    peer = action_model(structure, knot.params)
    data = peer.createData()
    p = knot.parameter_vector()
    rng = np.random.default_rng(7)
    weights = {c.name: c.weight for c in structure.costs}
    for _ in range(4):
        x = random_state(robot, rng)
        u = rng.normal(scale=20.0, size=structure.nu)
        val, der = evaluate_knot(structure, x, u, p)
        peer.calc(data, x, u)
        peer.calcDiff(data, x, u)
        close(val.cost, data.cost, "cost", 1e-8)
        costs = data.differential.costs.costs
        for i, name in enumerate(structure.functions().cost_names):
            close(val.costs[i], weights[name] * costs[name].cost, f"cost {name}", 1e-8)
        close(der.Lx[0], data.Lx, "Lx", 1e-8)
        close(der.Lu[0], data.Lu, "Lu", 1e-8)
        close(der.Lxx[0], data.Lxx, "Lxx", 1e-8)


def test_hard_turning_step_keeps_the_cop_in_the_turned_sole(turning_case, problem):
    part = solve_problem(turning_case, problem, max_iter=300, verbose=False, hard=True)
    assert part.result.converged, part.result.message
    assert part.result.max_violation <= 1e-6
    solution = to_solution(turning_case, [part])
    R = yaw_rotation(YAW)
    right = 1
    checked = 0
    for k, knot in enumerate(problem.all_knots):
        if knot.kind != "running" or "right" not in knot.contacts or knot.headings["right"] != YAW:
            continue
        f, tau = solution.wrenches[k, right, :3], solution.wrenches[k, right, 3:]
        if f[2] <= 1.0:
            continue
        cop = R.T @ (np.cross([0.0, 0.0, 1.0], tau) / f[2])    # in the turned sole's axes
        assert abs(cop[0]) <= X + 1e-7 and abs(cop[1]) <= Y + 1e-7, (k, cop)
        checked += 1
    assert checked >= 3
    robot = turning_case.robot()
    stability = analyze(solution, robot).stability
    assert stability.thresholds["heading"] == "plan"
    assert stability.classification in ("dynamically balanced", "statically stable")
    assert stability.max_cop_outside_m <= stability.thresholds["cop_tolerance_m"]
    assert stability.max_heading_error_rad < 0.02
