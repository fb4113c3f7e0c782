"""Balance verdicts: tolerance, load threshold, impacts apart, flight, headings, worst point.

Oracles: synthetic wrenches of a point force at a chosen point of the floor, ``w = (f, p × f)``
(plus a yaw moment, which moves no CoP), so each CoP, its distance to the sole's rectangle
and its load are known here before the analysis sees them; the robot's weight is Pinocchio's
total mass × 9.81. Distances to 1e-12 m, fractions to 1e-12.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from rh5opt import load_robot
from rh5opt.analysis import analyze
from rh5opt.analysis.kinematics import compute_kinematics
from rh5opt.analysis.stability import (COP_TOLERANCE, DYNAMICALLY_BALANCED, MIN_LOAD_FRACTION,
                                       NOT_JUDGED, STATICALLY_STABLE, UNBALANCED,
                                       analyze_stability)
from rh5opt.phases import yaw_rotation
from rh5opt.results.solution import Solution

FOOT = (0.20, 0.08)
X, Y = 0.10, 0.04
N = 10


@pytest.fixture(scope="module")
def robot():
    return load_robot("rh5", variant="fixed-arms")


@pytest.fixture(scope="module")
def weight(robot):
    return pin.computeTotalMass(robot.model) * 9.81


def sole_positions(robot):
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, robot.q0)
    return [data.oMf[robot.model.getFrameId(s)].translation.copy() for s in robot.soles]


def wrench_at(point_local, fz, yaw=0.0, moment_z=3.0):
    """The wrench at a sole's origin of a vertical force ``fz`` at ``point_local`` of the
    sole's rectangle (axes turned by ``yaw``), plus a yaw moment."""
    p = yaw_rotation(yaw) @ np.array([point_local[0], point_local[1], 0.0])
    f = np.array([0.0, 0.0, fz])
    return np.concatenate([f, np.cross(p, f) + np.array([0.0, 0.0, moment_z])])


def standing(robot, weight, kinds=None):
    kinds = kinds or ["contact"] * N + ["terminal"]
    times = np.cumsum([0.0] + [0.0 if k == "impulse" else 0.01 for k in kinds[:-1]])
    wrenches = np.tile(wrench_at([0.0, 0.0], weight / 2), (len(kinds), 2, 1))
    flight = np.array([k == "flight" for k in kinds])
    contacts = np.ones((len(kinds), 2), dtype=bool)
    contacts[flight] = False
    wrenches[flight] = np.nan
    us = np.zeros((len(kinds) - 1, robot.nu))
    us[[k == "impulse" for k in kinds[:-1]]] = np.nan
    return Solution(case="standing", robot_spec={"name": "rh5", "variant": "fixed-arms"},
                    times=times, xs=np.tile(robot.x0, (len(kinds), 1)),
                    us=us, knot_kinds=list(kinds), contacts=contacts, wrenches=wrenches,
                    status="converged", converged=True,
                    info={"sole_yaw": [[0.0, 0.0]] * len(kinds)})   # as planned: facing +x


def judge(robot, solution):
    return analyze(solution, robot).stability


def test_an_excursion_within_the_tolerance_is_not_a_violation(robot, weight):
    solution = standing(robot, weight)
    fz = 0.9 * weight
    solution.wrenches[4, 1] = wrench_at([0.03, -(Y + 50e-6)], fz)   # 50 µm outside
    report = judge(robot, solution)
    assert report.classification == STATICALLY_STABLE
    assert report.max_cop_outside_m == pytest.approx(50e-6, abs=1e-12)
    assert report.worst_cop.knot == 4 and report.worst_cop.foot == robot.soles[1]
    assert "within the 0.1 mm tolerance" in report.verdict
    solution.wrenches[4, 1] = wrench_at([0.03, -(Y + 150e-6)], fz)  # 150 µm outside
    report = judge(robot, solution)
    assert report.classification == UNBALANCED and report.cops_outside == 1
    worst = report.worst_cop
    assert worst.margin_m == pytest.approx(-150e-6, abs=1e-12)
    assert worst.normal_force == pytest.approx(fz, rel=1e-12)
    assert worst.load_fraction == pytest.approx(0.9, rel=1e-12)
    for text in ("unbalanced", robot.soles[1], "knot 4", "0.15 mm outside", f"{fz:.4g} N", "90 %"):
        assert text in report.verdict, text


def test_the_cop_of_a_lightly_loaded_sole_is_not_judged(robot, weight):
    solution = standing(robot, weight)
    solution.wrenches[3, 0] = wrench_at([X + 0.005, 0.0], 0.005 * weight)   # 0.5 %: lifting off
    report = judge(robot, solution)
    assert report.classification == STATICALLY_STABLE
    assert not report.judged[3, 0]
    assert report.cop_margin[3, 0] == pytest.approx(-0.005, abs=1e-12)    # measured, not judged
    solution.wrenches[3, 0] = wrench_at([X + 0.005, 0.0], 0.02 * weight)    # 2 %: judged
    report = judge(robot, solution)
    assert report.classification == UNBALANCED and report.judged[3, 0]
    assert report.worst_cop.load_fraction == pytest.approx(0.02, rel=1e-12)
    th = report.thresholds
    assert th["min_load_fraction"] == MIN_LOAD_FRACTION
    assert th["robot_weight_N"] == pytest.approx(weight, rel=1e-12)
    assert th["min_normal_force_N"] == pytest.approx(MIN_LOAD_FRACTION * weight, rel=1e-12)
    assert th["cop_tolerance_m"] == COP_TOLERANCE == 1e-4


def test_impact_cops_are_reported_apart(robot, weight):
    kinds = ["contact"] * 5 + ["impulse"] + ["contact"] * 4 + ["terminal"]
    solution = standing(robot, weight, kinds)
    solution.wrenches[5] = [wrench_at([0.0, 0.0], 10.0), wrench_at([-(X + 0.005), 0.0], 20.0)]
    report = judge(robot, solution)
    assert report.classification == STATICALLY_STABLE             # judged on the contact knots
    assert report.worst_cop.kind != "impulse"
    impacts = report.to_dict()["impacts"]
    assert impacts["inside"] is False and impacts["evaluated_cops"] == 2
    assert impacts["worst_cop"]["knot"] == 5 and impacts["worst_cop"]["margin_m"] == pytest.approx(-0.005, abs=1e-12)
    assert impacts["worst_cop"]["normal_force"] == pytest.approx(20.0)
    assert "impacts reported apart: outside" in report.verdict


def test_flight_is_not_unbalanced(robot, weight):
    kinds = ["contact"] * 3 + ["flight"] * 4 + ["impulse"] + ["contact"] * 2 + ["terminal"]
    solution = standing(robot, weight, kinds)
    report = judge(robot, solution)
    assert report.classification == DYNAMICALLY_BALANCED
    assert "4 flight knot(s) (not judged)" in report.verdict


def test_a_micrometre_at_the_first_knot_is_not_unbalanced(robot, weight):
    solution = standing(robot, weight)
    solution.wrenches[0, 0] = wrench_at([0.0, Y + 1.5e-6], weight / 2)     # J1's knot 0
    report = judge(robot, solution)
    assert report.classification != UNBALANCED
    assert report.max_cop_outside_m == pytest.approx(1.5e-6, abs=1e-12)


def test_the_rectangle_follows_the_planned_heading(robot, weight):
    yaw = 0.3
    solution = standing(robot, weight)
    solution.info["sole_yaw"] = [[0.0, yaw]] * (N + 1)
    R = yaw_rotation(yaw)
    # inside the turned right sole, 2 mm from its lateral edge, but outside the aligned one
    inside_turned = np.array([X - 0.001, Y - 0.002])
    aligned = (R @ np.array([*inside_turned, 0.0]))[:2]
    assert abs(aligned[1]) > Y
    solution.wrenches[2, 1] = wrench_at(inside_turned, weight / 2, yaw)
    report = judge(robot, solution)
    assert report.thresholds["heading"] == "plan"
    assert report.classification != UNBALANCED
    assert report.cop_margin[2, 1] == pytest.approx(0.001, abs=1e-12)
    assert report.max_heading_error_rad == pytest.approx(yaw, abs=1e-3)   # the sole stands at ~0
    # the same point judged in the sole's kinematic (unturned) rectangle is outside
    del solution.info["sole_yaw"]
    report = judge(robot, solution)
    assert report.thresholds["heading"] == "sole kinematics"
    assert report.classification == UNBALANCED
    assert report.cop_margin[2, 1] == pytest.approx(-(abs(aligned[1]) - Y), abs=2e-6)


def test_a_solution_whose_solve_failed_is_not_judged(robot, weight):
    solution = standing(robot, weight)
    solution = Solution(**{**solution.__dict__, "status": "infeasible", "converged": False})
    report = judge(robot, solution)
    assert report.classification == NOT_JUDGED
    assert report.verdict.startswith("not judged: the solve did not converge (infeasible)")
    assert "balanced" not in report.verdict


def test_every_threshold_is_in_the_analysis(robot, weight):
    d = judge(robot, standing(robot, weight)).to_dict()
    assert set(d["thresholds"]) == {"cop_tolerance_m", "min_load_fraction", "robot_weight_N",
                                    "min_normal_force_N", "tensile_tolerance_N",
                                    "min_normal_impulse_Ns", "impulse_load_time_s", "heading"}
    assert {"verdict", "worst_cop", "impacts", "judged_cops", "max_sole_tilt_rad"} <= set(d)
    kin = compute_kinematics(robot.model, standing(robot, weight).xs, robot.soles)
    custom = analyze_stability(standing(robot, weight), kin, FOOT, cop_tolerance=1e-3,
                               min_load_fraction=0.2)
    assert custom.thresholds["cop_tolerance_m"] == 1e-3
    assert custom.thresholds["min_normal_force_N"] == pytest.approx(0.2 * weight, rel=1e-12)
