"""rh5opt.mpc.footholds: the capture-point rule that moves the upcoming touchdown after a push.

On the tiny biped's one step (two swing knots, an impulse). The closed loop is tested in
tests/test_mpc.py (the short walk pushed toward its swinging foot falls with the plan's
footholds and stays up with the rule); W2's push margins are measured in the README.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from rh5opt.mpc.footholds import FootholdAdaptation, FootholdRule, plan_steps
from tests.mpc_data import TINY, tiny_plan


@pytest.fixture(scope="module")
def tiny():
    t = tiny_plan()
    return t.plan, t.evaluator


@pytest.fixture
def adaptation(tiny):
    plan, evaluator = tiny
    original = [evaluator.knot_parameters(k) for k in range(plan.T)]
    made = []

    def make(**rule):
        a = FootholdAdaptation(evaluator, plan, FootholdRule(**rule))
        made.append(a)
        return a

    yield make
    for k, p in enumerate(original):  # the evaluator is the module's: leave it as found
        evaluator.set_knot_parameters(k, p)


def _slot(knot, name):
    start, n = knot.structure.param_layout.slots[name]
    return slice(start, start + n)


def _sideways_push(plan, k, speed):
    """The plan's state at knot ``k`` with the whole robot also moving sideways (world y)
    at ``speed``: the base's linear velocity (in its own axes) changed by ``Rᵀ (0, speed, 0)``
    moves every body, and so the CoM, by that much."""
    import pinocchio as pin

    x = plan.xs[k].copy()
    nq = plan.problem.robot.model.nq
    R = pin.Quaternion(*np.roll(x[3:7], 1)).toRotationMatrix()  # (x, y, z, w) -> w first
    x[nq:nq + 3] += R.T @ np.array([0.0, speed, 0.0])
    return x


def test_the_plans_steps_are_its_swings_beside_a_stance_foot(tiny) -> None:
    plan, _ = tiny
    steps = plan_steps(plan)
    assert len(steps) == 1
    step = steps[0]
    knots = plan.problem.knots
    assert step.foot == "right" and knots[step.impulse].kind == "impulse"
    assert step.swing == [k for k, kn in enumerate(knots) if kn.phase.startswith("right step")] == [2, 3]
    assert step.t_lift == pytest.approx(plan.times[2]) and step.t_touchdown == pytest.approx(plan.times[4])


def test_without_a_push_the_plans_references_stay(tiny, adaptation) -> None:
    plan, evaluator = tiny
    before = [evaluator.knot_parameters(k) for k in range(plan.T)]
    a = adaptation(freeze_s=0.0)
    for k in (2, 3):
        a.update(float(plan.times[k]), plan.xs[k], k, 3)
    assert not a.steps[0].shift.any()
    for k in range(plan.T):
        assert np.array_equal(evaluator.knot_parameters(k), before[k])


def test_a_push_outward_moves_the_touchdown_by_the_capture_point_rule(tiny, adaptation) -> None:
    plan, evaluator = tiny
    knots = plan.problem.knots
    before = [evaluator.knot_parameters(k) for k in range(plan.T)]
    a = adaptation(freeze_s=0.0)
    step = a.steps[0]
    k = 2
    t = float(plan.times[k])
    x = _sideways_push(plan, k, -0.3)  # toward the right (swinging) foot's side
    dxi, omega = a.capture_point_error(t, x)
    margin = 0.25 * np.array(plan.problem.robot.foot_size)
    assert dxi[0] == pytest.approx(0.0, abs=1e-9)
    assert dxi[1] == pytest.approx(-0.3 / omega, rel=1e-9)
    a.update(t, x, k, 3)
    expected = -(0.3 / omega - margin[1]) * math.exp(omega * (step.t_touchdown - t))
    assert -0.2 < expected < -0.01  # inside the clip: the rule itself is checked
    assert step.shift[1] == pytest.approx(expected, rel=1e-9)
    assert step.shift[0] == 0.0 and step.shift[2] == 0.0
    # the landing target moves by the whole shift, the swing by the smoothstep of its progress
    land = _slot(knots[4], "land_right.ref")
    p4 = evaluator.knot_parameters(4)
    assert p4[land][1] - before[4][land][1] == pytest.approx(expected, rel=1e-12)
    assert np.array_equal(p4[land][[0, 2]], before[4][land][[0, 2]])
    for j, s in ((2, 0.5), (3, 1.0)):  # knot ends at 1/2 and 2/2 of the swing
        track = _slot(knots[j], "track_right.ref")
        d = evaluator.knot_parameters(j)[track] - before[j][track]
        assert np.allclose(d[:9], 0.0) and np.allclose(d[9:], [0.0, s * s * (3 - 2 * s) * expected, 0.0])
    for j in (0, 1, 5, 6):  # no other reference of the plan moves
        assert np.array_equal(evaluator.knot_parameters(j), before[j])


def test_a_step_never_narrows_the_stance_and_is_clipped(tiny, adaptation) -> None:
    plan, _ = tiny
    t, k = float(plan.times[2]), 2
    inward = adaptation(freeze_s=0.0)
    inward.update(t, _sideways_push(plan, k, +0.3), k, 3)  # toward the stance foot
    assert inward.steps[0].shift[1] == pytest.approx(0.0, abs=1e-12)
    allowed = adaptation(freeze_s=0.0, min_width=0.0)
    allowed.update(t, _sideways_push(plan, k, +0.3), k, 3)
    assert allowed.steps[0].shift[1] > 0.01
    far = adaptation(freeze_s=0.0, max_shift=0.05)
    far.update(t, _sideways_push(plan, k, -3.0), k, 3)
    assert far.steps[0].shift[1] == pytest.approx(-0.05)


def test_the_shift_is_frozen_before_touchdown_and_kept_after(tiny, adaptation) -> None:
    plan, evaluator = tiny
    a = adaptation(freeze_s=0.035)  # knot 3 starts 0.03 s before touchdown: frozen
    a.update(float(plan.times[2]), _sideways_push(plan, 2, -0.3), 2, 3)
    shift = a.steps[0].shift.copy()
    assert shift[1] < 0
    a.update(float(plan.times[3]), _sideways_push(plan, 3, -1.0), 3, 3)
    assert np.array_equal(a.steps[0].shift, shift)
    a.update(float(plan.times[5]), plan.xs[5], 5, 2)  # landed: kept, and so is the landed foot's place
    assert a.steps[0].landed and np.array_equal(a.steps[0].shift, shift)


@pytest.mark.parametrize("rule, message", [
    (dict(gain=-1.0), "gain"), (dict(max_shift=float("nan")), "max_shift"),
    (dict(cop_margin=(0.1,)), "cop_margin"), (dict(min_width=-0.1), "min_width"),
])
def test_a_bad_rule_is_refused(rule, message) -> None:
    with pytest.raises(ValueError, match=message):
        FootholdRule(**rule)


def test_an_unknown_foothold_mode_is_refused(tmp_path: Path, capsys) -> None:
    from rh5opt.cli import main
    from rh5opt.mpc.run import foothold_setting

    with pytest.raises(ValueError, match="capture-point, plan"):
        foothold_setting("raibert")
    out = tmp_path / "out"
    assert main(["mpc", str(TINY), "--footholds", "raibert", "--out", str(out)]) == 2
    assert not out.exists()
    assert "--footholds" in capsys.readouterr().err


def _short_anymal(case: str, horizon_s: float, hold_s: float):
    """A shipped ANYmal case with 4-knot steps (the structures of
    tests/test_quadruped_parity.py and test_point_contact_balance.py), solved and continued
    for ``horizon_s`` and ``hold_s``: ``(plan, evaluator)``."""
    pytest.importorskip("example_robot_data")
    import tempfile

    from rh5opt.case.schema import load_case, shipped_cases
    from rh5opt.compiled import CompiledProblem
    from rh5opt.mpc.horizon import extend_plan
    from rh5opt.pipeline import solve_problem

    text = shipped_cases()[case].read_text()
    text = text.replace("step_knots = 25", "step_knots = 4")  # ends on a support knot: held
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / f"short-{case}.toml"
        path.write_text(text)
        loaded = load_case(path)
    problem = loaded.build(loaded.robot(), index=0)
    part = solve_problem(loaded, problem, max_iter=100, verbose=False)
    assert part.result.converged, part.result.status
    plan = extend_plan(problem, part.result.xs, part.result.us, horizon_s=horizon_s, hold_s=hold_s)
    return plan, CompiledProblem(plan.problem, verbose=False)


@pytest.fixture(scope="module")
def trot():
    """The short ANYmal trot, continued for a 0.03 s horizon and a 0.02 s hold."""
    return _short_anymal("anymal-trot", 0.03, 0.02)


def test_a_quadrupeds_diagonal_pair_steps_together_after_a_push(trot) -> None:
    """Over four point contacts: each foot of a trot's diagonal pair is a step landing at the
    pair's impulse; an unpushed run keeps every reference; a sideways push during the second
    swing that the four feet's polygon absorbs moves nothing (a dead band of 2 cm alone moved
    the pair by the per-axis excess before); a larger one moves both landings of the pair by
    one Δp, toward the push, the shortest along the polygon's outward normal that brings the
    predicted capture point POINT_CONTACT_MARGIN_M inside the polygon of the four feet after
    touchdown (computed here from the plan's placements: within the bisection's 0.1 mm), and
    no width rule holds. Before the rule knew the contacts by name it found no step (it
    looked for 'left'/'right') and refused the robot for its missing foot size."""
    import pinocchio as pin

    from rh5opt.analysis.stability import convex_hull, polygon_margin
    from rh5opt.mpc.footholds import (POINT_CONTACT_MARGIN_M, POINT_CONTACT_MAX_SHIFT_M,
                                      POLYGON_SHIFT_TOLERANCE_M)

    plan, evaluator = trot
    original = [evaluator.knot_parameters(k) for k in range(plan.T)]
    try:
        steps = plan_steps(plan)
        assert sorted((s.foot, s.impulse) for s in steps) == sorted(
            [("RF_FOOT", steps[0].impulse), ("LH_FOOT", steps[0].impulse),
             ("LF_FOOT", steps[-1].impulse), ("RH_FOOT", steps[-1].impulse)])
        rule = FootholdRule(freeze_s=0.0)  # the 0.04 s swings are shorter than the default freeze
        a = FootholdAdaptation(evaluator, plan, rule)
        np.testing.assert_array_equal(a.margin, [POINT_CONTACT_MARGIN_M] * 2)
        assert a.polygon_rule and a.max_shift == POINT_CONTACT_MAX_SHIFT_M
        k = a.steps[-1].swing[1]
        t = float(plan.times[k])
        a.update(t, plan.xs[k], k, 3)
        assert all(not s.shift.any() for s in a.steps)  # the plan itself: nothing moves
        for j in range(plan.T):
            np.testing.assert_array_equal(evaluator.knot_parameters(j), original[j])
        a.update(t, _sideways_push(plan, k, 0.3), k, 3)   # inside the four feet's polygon
        assert all(not s.shift.any() for s in a.steps)
        x = _sideways_push(plan, k, 0.8)
        dxi, omega = a.capture_point_error(t, x)
        a.update(t, x, k, 3)
        pair = [s for s in a.steps if s.impulse == a.steps[-1].impulse]
        assert sorted(s.foot for s in pair) == ["LF_FOOT", "RH_FOOT"]
        shift = pair[0].shift
        assert shift[1] > 0.0 and abs(shift[0]) < shift[1] and shift[2] == 0.0
        assert np.all(np.abs(shift) < POINT_CONTACT_MAX_SHIFT_M)   # the rule's value, not its clip
        # the oracle: the plan's placements at the touchdown, the pair moved by the shift
        model = plan.problem.robot.model
        data = model.createData()
        imp = pair[0].impulse
        q, v = plan.xs[imp][:model.nq], plan.xs[imp][model.nq:]
        c = pin.centerOfMass(model, data, q, v)
        xi = c[:2] + data.vcom[0][:2] / omega + dxi * math.exp(omega * (pair[0].t_touchdown - t))
        pin.framesForwardKinematics(model, data, q)
        frames = {cf.name: cf.frame for cf in plan.problem.robot.contact_frames}

        def margin(d):
            points = [data.oMf[model.getFrameId(frames[n])].translation[:2]
                      + (d[:2] if n in ("LF_FOOT", "RH_FOOT") else 0.0) for n in sorted(frames)]
            return polygon_margin(xi, convex_hull(np.array(points)))

        assert margin(np.zeros(3)) < POINT_CONTACT_MARGIN_M
        assert POINT_CONTACT_MARGIN_M - 1e-12 <= margin(shift) <= POINT_CONTACT_MARGIN_M + POLYGON_SHIFT_TOLERANCE_M
        shorter = shift * (1.0 - 2.0 * POLYGON_SHIFT_TOLERANCE_M / np.linalg.norm(shift))
        assert margin(shorter) < POINT_CONTACT_MARGIN_M   # the shortest along its direction
        for s in pair:
            np.testing.assert_array_equal(s.shift, shift)
            land = _slot(plan.problem.knots[s.impulse], f"land_{s.foot}.ref")
            moved = evaluator.knot_parameters(s.impulse)[land] - original[s.impulse][land]
            np.testing.assert_allclose(moved[-3:], s.shift, rtol=0, atol=1e-12)
    finally:
        for j, p in enumerate(original):
            evaluator.set_knot_parameters(j, p)


@pytest.fixture(scope="module")
def walk():
    """The short ANYmal walk (one foot swings at a time, three stand), continued for a 0.03 s
    horizon and a 0.02 s hold."""
    return _short_anymal("anymal-walk", 0.03, 0.02)


def test_a_walks_stance_that_holds_the_capture_point_moves_no_foot(walk) -> None:
    """Three stance feet span a triangle that takes a deviation by their forces, as a
    sole's CoP: a sideways deviation whose measured capture point the stance triangle holds
    by the margin moves no touchdown, though its capture point predicted at the touchdown
    lies outside the feet after it, so that the rule without the stance check moved the foot
    (the shipped walk under MPC shifted its hind feet by up to 0.3 m unpushed and fell at
    delays of 5-20 ms). A deviation the stance does not hold moves it. (The short walk's
    0.04 s swings leave the pendulum's exp(ω τ) small; a gain of 5 stands in for the
    shipped walk's 0.25 s ones. A trot's two stance feet span no triangle:
    test_a_quadrupeds_diagonal_pair_steps_together_after_a_push.) Planting a stance check
    that always holds fails the second case, one that never holds the first."""
    plan, evaluator = walk
    original = [evaluator.knot_parameters(k) for k in range(plan.T)]
    try:
        a = FootholdAdaptation(evaluator, plan, FootholdRule(freeze_s=0.0, gain=5.0))
        step = a.steps[3]
        k = step.swing[1]
        t = float(plan.times[k])
        assert len(plan.problem.knots[k].contacts) == 3 and step.foot == "LF_FOOT"
        for speed, holds in ((0.2, True), (0.5, False)):
            x = _sideways_push(plan, k, speed)
            dxi, omega = a.capture_point_error(t, x)
            assert a.stance_holds(t, x, omega) is holds, speed
            assert a.polygon_shift(step, t, dxi, omega).any()  # the touchdown rule alone moves it
            a.update(t, x, k, 3)
            if holds:
                assert all(not s.shift.any() for s in a.steps)
                for j in range(plan.T):
                    np.testing.assert_array_equal(evaluator.knot_parameters(j), original[j])
            else:
                assert step.shift.any() and step.shift[1] > 0.0
    finally:
        for j, p in enumerate(original):
            evaluator.set_knot_parameters(j, p)


def test_a_touchdown_that_cannot_help_does_not_move(walk) -> None:
    """The plan's own states move no foot (the margin asked for is the plan's own where
    that is smaller than the rule's: planting the rule's alone fails here with a
    margin of 5 cm, where the plan lands its first step with 3.2). Where no shift of the landing foot within the
    clip brings the predicted capture point inside (it lies beyond an edge of the stance
    feet alone), the foot stays: the rule sent it to the clip (0.3 m), which makes nothing
    better."""
    plan, evaluator = walk
    for margin in (None, (0.05, 0.05)):  # the rule's 2 cm, and more than the plan has at RH (3.2 cm)
        a = FootholdAdaptation(evaluator, plan, FootholdRule(freeze_s=0.0, cop_margin=margin))
        for step in a.steps:
            k = step.swing[1]
            t = float(plan.times[k])
            dxi, omega = a.capture_point_error(t, plan.xs[k])
            np.testing.assert_array_equal(a.polygon_shift(step, t, dxi, omega), 0.0)
    a = FootholdAdaptation(evaluator, plan, FootholdRule(freeze_s=0.0))
    step = a.steps[0]
    k = step.swing[1]
    t = float(plan.times[k])
    support = a.support_after(step, np.zeros(2))
    moved = np.flatnonzero(np.any(a.support_after(step, np.array([0.1, 0.0])) != support, axis=1))
    assert moved.size == 1  # the landing foot's point
    others = np.delete(support, moved, axis=0)
    centre = support.mean(axis=0)
    far = others.mean(axis=0) + 5.0 * (others.mean(axis=0) - centre)  # beyond the stance edge
    _, omega = a.capture_point_error(t, plan.xs[k])
    import pinocchio as pin

    model = plan.problem.robot.model
    data = model.createData()
    c_ref = pin.centerOfMass(model, data, plan.xs[step.impulse][:model.nq], plan.xs[step.impulse][model.nq:])
    xi_plan = c_ref[:2] + data.vcom[0][:2] / omega
    dxi = (far - xi_plan) / (a.rule.gain * math.exp(omega * (step.t_touchdown - t)))
    np.testing.assert_array_equal(a.polygon_shift(step, t, dxi, omega), 0.0)
