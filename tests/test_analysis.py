"""Post-solve analysis: CoP, ZMP, support polygon, stability class, hardware limits.

Oracles: known answers built from point forces, Crocoddyl's CoPSupport (the CoP support
matrix the solver's CoP cost uses), Pinocchio's RNEA vs. its centroidal dynamics.
Geometric results are exact up to rounding: tolerance 1e-12 m unless stated.
"""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pinocchio as pin
import pytest

from rh5opt.analysis import analyze
from rh5opt.analysis.kinematics import compute_kinematics
from rh5opt.analysis.limits import (
    EXCEEDED,
    RESPECTED,
    SATURATED,
    JointLimits,
    check_limits,
    longest_saturation,
)
from rh5opt.analysis.stability import (
    DYNAMICALLY_BALANCED,
    STATICALLY_STABLE,
    UNBALANCED,
    analyze_stability,
    center_of_pressure,
    convex_hull,
    polygon_margin,
    rectangle_margin,
    zmp_from_contact_wrenches,
    zmp_from_dynamics,
)
from rh5opt.results.solution import Solution

URDF = Path(__file__).resolve().parents[1] / "robots" / "rh5" / "urdf" / "rh5.urdf"
SOLES = ("FL_SupportCenter", "FR_SupportCenter")
FOOT = (0.20, 0.08)
POSTURE = {
    "BodyPitch": 0.2,
    "LLHip3": -0.33,
    "LLKnee": 0.63,
    "LLAnklePitch": -0.30,
    "LRHip3": -0.33,
    "LRKnee": 0.63,
    "LRAnklePitch": -0.30,
}


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    return pin.exp3(rng.normal(size=3))


# ---------------------------------------------------------------------- RH5 fixture
@pytest.fixture(scope="module")
def rh5() -> SimpleNamespace:
    """RH5 with arms and head locked (the `fixed-arms` joint set), standing on z = 0."""
    full = pin.buildModelFromUrdf(str(URDF), pin.JointModelFreeFlyer())
    locked = [full.getJointId(n) for n in full.names[2:] if n.startswith(("AL", "AR", "Head"))]
    model = pin.buildReducedModel(full, locked, pin.neutral(full))
    q0 = pin.neutral(model)
    for name, value in POSTURE.items():
        q0[model.joints[model.getJointId(name)].idx_q] = value
    data = model.createData()
    pin.framesForwardKinematics(model, data, q0)
    q0[2] -= data.oMf[model.getFrameId(SOLES[0])].translation[2]
    return SimpleNamespace(model=model, q0=q0, joints=[model.names[j] for j in range(2, model.njoints)])


def standing_solution(rh5: SimpleNamespace, n: int = 10, dt: float = 0.01) -> Solution:
    """n intervals of standing still in double support, weight shared equally."""
    x0 = np.concatenate([rh5.q0, np.zeros(rh5.model.nv)])
    mass = pin.computeTotalMass(rh5.model)
    wrench = np.array([0.0, 0.0, mass * 9.81 / 2, 0.0, 0.0, 0.0])
    return Solution(
        case="standing",
        robot_spec={"name": "rh5", "variant": "fixed-arms"},
        times=np.arange(n + 1) * dt,
        xs=np.tile(x0, (n + 1, 1)),
        us=np.zeros((n, rh5.model.nv - 6)),
        knot_kinds=["contact"] * n + ["terminal"],
        contacts=np.ones((n + 1, 2), dtype=bool),
        wrenches=np.tile(wrench, (n + 1, 2, 1)),
        status="converged",
        converged=True,
        info={"sole_yaw": [[0.0, 0.0]] * (n + 1)},  # planned headings, as a straight plan has
    )


def sole_frame(rh5: SimpleNamespace, k_sole: int) -> pin.SE3:
    data = rh5.model.createData()
    pin.framesForwardKinematics(rh5.model, data, rh5.q0)
    return data.oMf[rh5.model.getFrameId(SOLES[k_sole])]


def point_force_wrench(dx: float, dy: float, fz: float) -> np.ndarray:
    """The wrench (f, τ) at a sole's origin, world-aligned axes, of a vertical force ``fz``
    pressing on the floor at (dx, dy) m from that origin: ``τ = r × f``. Its CoP is
    (dx, dy) by definition, whatever the analysis computes."""
    force = np.array([0.0, 0.0, fz])
    return np.concatenate([force, np.cross([dx, dy, 0.0], force)])


# ---------------------------------------------------------------------- CoP
def test_the_cop_is_taken_on_the_floor_in_the_sole_heading(rh5: SimpleNamespace) -> None:
    """The surface the CoP constraints are written for: the floor, in axes turned by the
    sole's heading (without planned headings in the solution, the sole's own yaw); its
    small tilt is ignored. A point force at a world offset from a yawed, tilted sole has
    its CoP at that offset turned into the sole's heading."""
    solution = standing_solution(rh5)
    del solution.info["sole_yaw"]  # an old solution: the analysis falls back to the kinematics
    yaw, tilt = 0.003, 0.002
    rotation = pin.rpy.rpyToMatrix(tilt, 0.0, yaw)
    solution.xs[3, 3:7] = pin.Quaternion(rotation).coeffs()  # knot 3: the whole robot turned
    fz = solution.wrenches[3, 0, 2]
    solution.wrenches[3, 0] = point_force_wrench(0.05, 0.02, fz)
    solution.wrenches[3, 1] = point_force_wrench(-0.07, -0.03, fz)
    kin = compute_kinematics(rh5.model, solution.xs, SOLES)
    assert not np.allclose(kin.sole_rotations[3, 0], np.eye(3), atol=1e-3)  # really turned
    report = analyze_stability(solution, kin, FOOT)
    world = np.array([[0.05, 0.02], [-0.07, -0.03]])
    local = np.empty((2, 2))
    for i in range(2):  # each sole's heading: the angle of its x axis on the floor
        R = kin.sole_rotations[3, i]
        psi = np.arctan2(R[1, 0], R[0, 0])
        assert abs(psi - yaw) < 1e-4
        c, s = np.cos(psi), np.sin(psi)
        local[i] = np.array([[c, s], [-s, c]]) @ world[i]
    assert np.allclose(report.cop_local[3], local, rtol=0, atol=1e-12)
    assert np.allclose(report.cop_world[3, :, :2], kin.sole_positions[3, :, :2] + world,
                       rtol=0, atol=1e-12)
    margins = [min(0.10 - abs(x), 0.04 - abs(y)) for x, y in local]
    assert np.allclose(report.cop_margin[3], margins, rtol=0, atol=1e-12)
    assert np.allclose(report.normal_force[3], fz, rtol=1e-12)


def test_the_cop_is_taken_on_the_floor_turned_by_the_sole_heading() -> None:
    """The floor (normal e_z) turned by the sole's yaw; its tilt is ignored (issue 14)."""
    from rh5opt.analysis.stability import floor_contact_rotations

    yaw, tilt = 0.3, 0.002
    Rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    Rx = np.array([[1, 0, 0], [0, np.cos(tilt), -np.sin(tilt)], [0, np.sin(tilt), np.cos(tilt)]])
    assert np.allclose(floor_contact_rotations(np.stack([Rz @ Rx, Rz])), np.stack([Rz] * 2),
                       rtol=0, atol=1e-15)


def test_cop_of_a_point_force_on_an_inclined_sole_is_that_point() -> None:
    rng = np.random.default_rng(3)
    for _ in range(20):
        rotation = random_rotation(rng)
        normal = rotation[:, 2]
        cop = rng.uniform(-0.15, 0.15, size=2)
        offset = rotation[:, :2] @ cop  # the point, relative to the sole origin, world axes
        force = rng.normal(size=3) * 50.0
        force += (60.0 - force @ normal) * normal  # press with 60 N along the normal
        # A moment about the normal (friction torque) must not move the CoP.
        torque = np.cross(offset, force) + rng.normal() * 3.0 * normal
        local, world_offset, normal_force = center_of_pressure(np.concatenate([force, torque]), rotation)
        assert np.allclose(local, cop, rtol=0, atol=1e-12)
        assert np.allclose(world_offset, offset, rtol=0, atol=1e-12)
        assert normal_force == pytest.approx(60.0, rel=1e-12)


def test_cop_inside_agrees_with_crocoddyl_cop_support() -> None:
    import crocoddyl
    rng = np.random.default_rng(5)
    for _ in range(400):
        rotation = random_rotation(rng)
        wrench = rng.normal(size=6) * np.array([30, 30, 30, 5, 5, 5])
        wrench[:3] += 200.0 * rotation[:, 2]  # keep it pressing on the sole
        local, _, normal_force = center_of_pressure(wrench, rotation)
        assert normal_force > 0
        margin = rectangle_margin(local, FOOT[0] / 2, FOOT[1] / 2)
        # Crocoddyl's rows are A·w ≤ 0 with A·w = (f·n)·(±c − half size): compare values.
        a_w = crocoddyl.CoPSupport(rotation, np.array(FOOT)).A @ wrench
        expected = (
            -np.array(
                [
                    FOOT[1] / 2 - local[1],
                    FOOT[1] / 2 + local[1],
                    FOOT[0] / 2 + local[0],
                    FOOT[0] / 2 - local[0],
                ]
            )
            * normal_force
        )
        assert np.allclose(a_w, expected, rtol=1e-10, atol=1e-9)
        assert (margin >= 0) == bool(np.all(a_w <= 0))


def test_rectangle_margin_is_a_signed_distance() -> None:
    points = np.array([[0.0, 0.0], [0.09, 0.0], [0.0, -0.035], [0.13, 0.0], [0.13, 0.08], [-0.1, 0.04]])
    expected = [0.04, 0.01, 0.005, -0.03, -np.hypot(0.03, 0.04), 0.0]
    assert np.allclose(rectangle_margin(points, 0.10, 0.04), expected, rtol=0, atol=1e-15)


def test_support_polygon_of_two_feet_and_its_margin() -> None:
    left = np.array([[0.1, 0.14], [-0.1, 0.14], [-0.1, 0.06], [0.1, 0.06]])
    right = left - [0.0, 0.2]
    hull = convex_hull(np.vstack([left, right]))
    assert len(hull) == 4
    assert sorted(map(tuple, hull.round(12))) == sorted(
        [(0.1, 0.14), (-0.1, 0.14), (-0.1, -0.14), (0.1, -0.14)]
    )
    assert polygon_margin([0.0, 0.0], hull) == pytest.approx(0.1, abs=1e-15)
    assert polygon_margin([0.05, 0.13], hull) == pytest.approx(0.01, abs=1e-15)
    assert polygon_margin([0.13, 0.18], hull) == pytest.approx(-0.05, abs=1e-15)
    # A step: feet displaced in x make a hexagon; the midpoint of the inner edge between
    # the two heels' corners lies on the hull boundary.
    hull = convex_hull(np.vstack([left + [0.3, 0.0], right]))
    assert len(hull) == 6
    assert polygon_margin([0.0, 0.0], hull) > 0


# ---------------------------------------------------------------------- ZMP
def test_zmp_of_point_forces_on_the_floor_known_answer() -> None:
    soles = np.array([[0.0, 0.1, 0.0], [0.0, -0.1, 0.0]])
    points = np.array([[0.02, 0.1, 0.0], [-0.01, -0.1, 0.0]])
    forces = np.array([[10.0, -4.0, 300.0], [-3.0, 2.0, 100.0]])
    wrenches = np.hstack([forces, np.cross(points - soles, forces)])
    zmp, normal = zmp_from_contact_wrenches(soles, wrenches)
    assert normal == pytest.approx(400.0)
    assert np.allclose(zmp, [(300 * 0.02 - 100 * 0.01) / 400, (300 * 0.1 - 100 * 0.1) / 400, 0.0], atol=1e-15)


def test_zmp_equals_the_force_weighted_cops_when_the_soles_share_the_floor_plane() -> None:
    rng = np.random.default_rng(11)
    for _ in range(20):
        positions, rotations, wrenches = [], [], []
        for _foot in range(2):
            yaw = pin.exp3(np.array([0.0, 0.0, rng.uniform(-1, 1)]))
            positions.append(np.array([*rng.uniform(-0.5, 0.5, size=2), 0.0]))
            rotations.append(yaw)
            wrench = rng.normal(size=6) * [20, 20, 0, 8, 8, 3]
            wrench[2] = rng.uniform(50, 500)
            wrenches.append(wrench)
        positions, rotations, wrenches = map(np.array, (positions, rotations, wrenches))
        _, offsets, normals = center_of_pressure(wrenches, rotations)
        cops = positions + offsets
        zmp, _ = zmp_from_contact_wrenches(positions, wrenches)
        weighted = (normals[:, None] * cops).sum(axis=0) / normals.sum()
        assert np.allclose(zmp, weighted, rtol=0, atol=1e-12)
        # Single support: the ZMP is that sole's CoP.
        single, _ = zmp_from_contact_wrenches(positions[:1], wrenches[:1])
        assert np.allclose(single, cops[0], rtol=0, atol=1e-12)


def test_zmp_from_the_gravito_inertial_wrench_equals_the_contact_wrench_zmp(rh5: SimpleNamespace) -> None:
    """Eq. 2.5: the contact wrench that RNEA needs at the free base is the opposite of the
    gravito-inertial wrench that centroidal dynamics give."""
    model = rh5.model
    data = model.createData()
    rng = np.random.default_rng(2)
    for _ in range(5):
        q = pin.randomConfiguration(model, -np.ones(model.nq), np.ones(model.nq))
        q[3:7] = pin.Quaternion(pin.exp3(0.3 * rng.normal(size=3))).coeffs()
        v, a = rng.normal(size=model.nv), rng.normal(size=model.nv)
        tau = pin.rnea(model, data, q, v, a)
        base = pin.Force(tau[:3], tau[3:6])  # wrench at the base, base axes
        pin.forwardKinematics(model, data, q)  # rnea does not fill data.oMi
        world = data.oMi[1].act(base)  # same wrench, world axes, about the world origin
        contact = np.concatenate([world.linear, world.angular])
        from_contacts, _ = zmp_from_contact_wrenches(np.zeros((1, 3)), contact[None])
        from_dynamics = zmp_from_dynamics(model, q, v, a)
        assert np.allclose(from_contacts, from_dynamics, rtol=1e-10, atol=1e-10)


# ---------------------------------------------------------------------- classification
def test_standing_still_is_statically_stable(rh5: SimpleNamespace) -> None:
    solution = standing_solution(rh5)
    kin = compute_kinematics(rh5.model, solution.xs, SOLES)
    report = analyze_stability(solution, kin, FOOT, model=rh5.model)
    assert report.classification == STATICALLY_STABLE
    assert report.max_cop_outside_m == 0.0
    # CoPs at the sole origins: the margin is half the foot width.
    assert report.worst_cop.margin_m == pytest.approx(0.04, abs=1e-12)
    for foot in SOLES:
        assert report.worst_cop_per_foot[foot].margin_m == pytest.approx(0.04, abs=1e-12)
    # FCoM between the feet: inside the hull of both rectangles by a known margin.
    left, right = sole_frame(rh5, 0).translation, sole_frame(rh5, 1).translation
    com = pin.centerOfMass(rh5.model, rh5.model.createData(), rh5.q0)
    expected = min(
        left[0] + 0.1 - com[0], com[0] - (left[0] - 0.1), left[1] + 0.04 - com[1], com[1] - (right[1] - 0.04)
    )
    assert report.worst_fcom.margin_m == pytest.approx(expected, abs=1e-5)  # soles tilted by ~1e-5 rad
    assert report.fcom_always_inside
    # Standing still: zero acceleration, and the ZMP from the stored forces (weight shared
    # equally at the sole origins) is the soles' midpoint; the dynamics put it under the
    # CoM. They differ, which is what the mismatch reports.
    mid = 0.5 * (left + right)
    assert np.allclose(report.zmp[0, :2], mid[:2], atol=1e-12)
    assert np.allclose(report.zmp_dynamics[0, :2], com[:2], atol=1e-9)
    assert report.zmp_dynamics_mismatch_m == pytest.approx(np.linalg.norm(mid[:2] - com[:2]), abs=1e-9)


def test_a_cop_outside_its_foot_makes_the_motion_unbalanced(rh5: SimpleNamespace) -> None:
    solution = standing_solution(rh5)
    fz = solution.wrenches[4, 1, 2]
    # Right CoP at y = +0.05 in the sole: 1 cm outside; left CoP at x = +0.105: 5 mm outside.
    solution.wrenches[4, 1] = point_force_wrench(0.0, 0.05, fz)
    solution.wrenches[6, 0] = point_force_wrench(0.105, 0.0, fz)
    report = analyze_stability(solution, compute_kinematics(rh5.model, solution.xs, SOLES), FOOT)
    assert report.classification == UNBALANCED
    assert report.max_cop_outside_m == pytest.approx(0.01, abs=1e-12)
    worst = report.worst_cop
    assert (worst.knot, worst.time_s, worst.foot) == (4, pytest.approx(0.04), SOLES[1])
    assert report.worst_cop_per_foot[SOLES[0]].margin_m == pytest.approx(-0.005, abs=1e-12)
    assert report.worst_cop_per_foot[SOLES[0]].knot == 6
    assert np.allclose(report.cop_local[4, 1], [0.0, 0.05], atol=1e-12)


def test_single_support_with_the_com_between_the_feet_is_dynamically_balanced(rh5: SimpleNamespace) -> None:
    solution = standing_solution(rh5)
    solution.contacts[3:6, 0] = False  # left foot lifted for 3 knots
    solution.wrenches[3:6, 0] = np.nan
    solution.wrenches[3:6, 1, 2] *= 2
    report = analyze_stability(solution, compute_kinematics(rh5.model, solution.xs, SOLES), FOOT)
    assert report.classification == DYNAMICALLY_BALANCED
    com = pin.centerOfMass(rh5.model, rh5.model.createData(), rh5.q0)
    right = sole_frame(rh5, 1).translation
    assert report.worst_fcom.margin_m == pytest.approx(-(com[1] - right[1] - 0.04), abs=1e-5)
    assert report.worst_fcom.knot == 3
    assert np.isnan(report.cop_margin[3:6, 0]).all()


def test_unloaded_contacts_and_impulses(rh5: SimpleNamespace) -> None:
    """A sole in contact with ~0 N is skipped; an impulse has its own CoP; a pulling
    contact makes the motion unbalanced."""
    solution = standing_solution(rh5)
    solution.wrenches[2, 0] = [0.0, 0.0, 0.5, 0.3, 0.0, 0.0]  # 0.5 N < 1 N: unloaded
    kinds = list(solution.knot_kinds)
    kinds[5] = "impulse"
    times = np.concatenate([solution.times[:6], solution.times[5:-1]])  # the impulse knot has no duration
    wrenches = solution.wrenches.copy()
    wrenches[5] = [point_force_wrench(0.02, 0.0, 20.0)] * 2  # 20 N·s at x = +0.02
    solution = Solution(
        **{
            **solution.__dict__,
            "knot_kinds": kinds,
            "times": times,
            "wrenches": wrenches,
            "us": np.where(np.arange(10)[:, None] == 5, np.nan, solution.us),
        }
    )
    report = analyze_stability(solution, compute_kinematics(rh5.model, solution.xs, SOLES), FOOT)
    assert np.isnan(report.cop_margin[2, 0])
    assert np.allclose(report.cop_local[5, 0], [0.02, 0.0], atol=1e-12)
    assert report.classification == STATICALLY_STABLE
    assert np.isnan(report.fcom_margin[5])  # impulse knots: FCoM checked at the next knot
    solution.wrenches[7, 1] = [0.0, 0.0, -5.0, 0.0, 0.0, 0.0]
    report = analyze_stability(solution, compute_kinematics(rh5.model, solution.xs, SOLES), FOOT)
    assert report.classification == UNBALANCED
    assert report.tensile == [(7, SOLES[1])]


def test_flight_is_never_statically_stable(rh5: SimpleNamespace) -> None:
    solution = standing_solution(rh5)
    kinds = list(solution.knot_kinds)
    kinds[4:6] = ["flight", "flight"]
    solution.contacts[4:6] = False
    solution.wrenches[4:6] = np.nan
    solution = Solution(**{**solution.__dict__, "knot_kinds": kinds})
    report = analyze_stability(solution, compute_kinematics(rh5.model, solution.xs, SOLES), FOOT)
    assert report.classification == DYNAMICALLY_BALANCED
    assert report.unsupported_knots == [4, 5]
    assert report.worst_fcom.margin_m > 0  # where there is support, the FCoM is inside


# ---------------------------------------------------------------------- limits
def limits_for(rh5: SimpleNamespace) -> JointLimits:
    n = len(rh5.joints)
    return JointLimits.from_model(
        rh5.model,
        rh5.joints,
        lower_position=np.full(n, -1.0),
        upper_position=np.full(n, 1.0),
        velocity=np.full(n, 2.0),
        effort=np.full(n, 100.0),
    )


def trajectory_solution(
    rh5: SimpleNamespace, us: np.ndarray, qs_joints: np.ndarray | None = None, dt: float = 0.01
) -> Solution:
    n = us.shape[0]
    solution = standing_solution(rh5, n=n, dt=dt)
    xs = solution.xs.copy()
    if qs_joints is not None:
        xs[:, 7 : rh5.model.nq] = qs_joints
    return Solution(**{**solution.__dict__, "us": us, "xs": xs})


@pytest.mark.parametrize(("saturated_knots", "expected"), [(6, SATURATED), (4, RESPECTED), (5, RESPECTED)])
def test_torque_saturation_longer_than_50ms_is_bracketed(rh5, saturated_knots, expected) -> None:
    """dt = 10 ms: 6 saturated knots = 60 ms → "(✓)"; 4 → 40 ms and 5 → 50 ms → "✓"."""
    us = np.zeros((20, len(rh5.joints)))
    us[3 : 3 + saturated_knots, 4] = -100.0 * (1 - 5e-4)  # within the 1e-3 saturation band
    us[3 + saturated_knots, 4] = -90.0
    us[10:14, 7] = 100.0  # 40 ms on another joint never adds to the first
    report = check_limits(trajectory_solution(rh5, us), rh5.model, limits_for(rh5))
    assert report.table()["torque"] == expected
    joint = report.joints[4]
    assert joint.longest_saturation_s == pytest.approx(saturated_knots * 0.01, abs=1e-12)
    assert not joint.torque.exceeded
    assert report.table()["position"] == RESPECTED and report.table()["velocity"] == RESPECTED


def test_position_excess_is_counted_with_its_size(rh5: SimpleNamespace) -> None:
    us = np.zeros((8, len(rh5.joints)))
    q = np.tile(rh5.q0[7:], (9, 1)) * 0.0
    q[3, 2] = 1.25  # 0.25 rad above the upper limit 1.0
    q[5, 9] = -1.1  # 0.1 rad below the lower limit -1.0
    q[:, 11] = 1.0  # exactly on the limit: respected
    report = check_limits(trajectory_solution(rh5, us, q), rh5.model, limits_for(rh5))
    assert report.table()["position"] == f"{EXCEEDED} 2"
    assert report.exceeding("position") == [rh5.joints[2], rh5.joints[9]]
    check = report.joints[2].position
    assert check.max_excess == pytest.approx(0.25, abs=1e-15)
    assert check.max_excess_rel == pytest.approx(0.125, abs=1e-15)  # of the 2 rad range
    assert (check.knot, check.time_s) == (3, pytest.approx(0.03))
    assert report.joints[9].position.max_excess == pytest.approx(0.1, abs=1e-15)
    assert not report.joints[11].position.exceeded


def test_velocity_and_torque_excess(rh5: SimpleNamespace) -> None:
    us = np.zeros((8, len(rh5.joints)))
    us[2, 0] = 150.0  # 50 % above the effort limit
    solution = trajectory_solution(rh5, us)
    xs = solution.xs.copy()
    nq = rh5.model.nq
    xs[4, nq + 6 + 3] = -8.0  # joint 3: 4× its velocity limit
    xs[5, nq + 6 + 6] = 2.5
    report = check_limits(Solution(**{**solution.__dict__, "xs": xs}), rh5.model, limits_for(rh5))
    assert report.table() == {"position": RESPECTED, "torque": f"{EXCEEDED} 1", "velocity": f"{EXCEEDED} 2"}
    assert report.joints[0].torque.max_excess_rel == pytest.approx(0.5)
    assert report.joints[3].velocity.peak == pytest.approx(8.0)
    assert report.joints[3].velocity.max_excess_rel == pytest.approx(3.0)


def test_a_hard_constrained_plan_on_its_limits_passes_within_its_tolerance(rh5: SimpleNamespace) -> None:
    """A plan solved with hard constraints holds its joint-limit rows to their tolerance
    (``info["constraint_tolerance"]``, th_viol): positions and velocities that far past a limit
    are on it, not beyond it; further, or without the tolerance, they exceed it. Torques are
    box bounds and keep the float-noise tolerance."""
    us = np.zeros((8, len(rh5.joints)))
    us[2, 0] = 100.0 + 5e-7  # past the effort limit by 5e-7: a torque box is held exactly
    solution = trajectory_solution(rh5, us)
    xs = solution.xs.copy()
    nq = rh5.model.nq
    xs[:, 7:nq] = 0.0
    xs[4, nq + 6 + 3] = -(2.0 + 5e-7)     # velocity limits 2 rad/s (limits_for): within 1e-6
    xs[5, nq + 6 + 6] = 2.0 + 2e-6        # beyond it
    xs[3, 7 + 2] = 1.0 + 8e-7             # a position past its limit 1 rad, within it
    plain = Solution(**{**solution.__dict__, "xs": xs})
    held = Solution(**{**plain.__dict__, "info": {**plain.info, "constraint_tolerance": 1e-6}})
    assert check_limits(plain, rh5.model, limits_for(rh5)).table() == {
        "position": f"{EXCEEDED} 1", "torque": f"{EXCEEDED} 1", "velocity": f"{EXCEEDED} 2"}
    report = check_limits(held, rh5.model, limits_for(rh5))
    assert report.table() == {"position": RESPECTED, "torque": f"{EXCEEDED} 1",
                              "velocity": f"{EXCEEDED} 1"}
    assert report.exceeding("velocity") == [rh5.joints[6]]
    assert report.joints[6].velocity.max_excess == pytest.approx(2e-6, rel=1e-6)


def test_saturation_time_uses_knot_durations_and_skips_impulses() -> None:
    times = np.array([0.0, 0.03, 0.05, 0.05, 0.08, 0.1])  # knot 2 is an impulse (dt = 0)
    tau = np.array([10.0, 10.0, np.nan, 10.0, 3.0])
    assert longest_saturation(times, tau, 10.0) == pytest.approx(0.08)
    assert longest_saturation(times, -tau, 10.0) == pytest.approx(0.08)
    tau[1] = -10.0  # a change of sign starts a new run
    assert longest_saturation(times, tau, 10.0) == pytest.approx(0.03)


def test_limits_from_robot_accept_per_joint_and_per_coordinate_arrays(rh5: SimpleNamespace) -> None:
    model = rh5.model
    per_coordinate = SimpleNamespace(
        model=model,
        actuated_joints=rh5.joints,
        lower_position_limit=np.arange(model.nq) * -1.0,
        upper_position_limit=np.arange(model.nq) * 1.0,
        velocity_limit=np.arange(model.nv) + 0.5,
        effort_limit=np.arange(model.nv) + 100.0,
    )
    limits = JointLimits.from_robot(per_coordinate)
    assert np.array_equal(limits.upper_position, np.arange(7, model.nq))
    assert np.array_equal(limits.effort, np.arange(6, model.nv) + 100.0)
    per_joint = SimpleNamespace(
        **{**per_coordinate.__dict__, "velocity_limit": np.full(len(rh5.joints), 3.0)}
    )
    assert np.array_equal(JointLimits.from_robot(per_joint).velocity, np.full(len(rh5.joints), 3.0))
    bad = SimpleNamespace(**{**per_coordinate.__dict__, "effort_limit": np.ones(5)})
    with pytest.raises(ValueError, match="effort limits have 5 entries"):
        JointLimits.from_robot(bad)
    with pytest.raises(ValueError, match="did you mean 'LLKnee'"):
        JointLimits.from_model(model, ["LLKnea"])


def test_analyze_with_a_robot_object(rh5: SimpleNamespace) -> None:
    robot = SimpleNamespace(
        model=rh5.model,
        soles=SOLES,
        foot_size=FOOT,
        actuated_joints=rh5.joints,
        lower_position_limit=rh5.model.lowerPositionLimit,
        upper_position_limit=rh5.model.upperPositionLimit,
        velocity_limit=rh5.model.velocityLimit,
        effort_limit=rh5.model.effortLimit,
    )
    result = analyze(standing_solution(rh5), robot).to_dict()
    assert result["stability"]["classification"] == STATICALLY_STABLE
    assert result["limits"]["table"] == {"position": RESPECTED, "torque": RESPECTED, "velocity": RESPECTED}
    wrong = SimpleNamespace(**{**robot.__dict__, "soles": SOLES[:1]})
    with pytest.raises(ValueError, match="soles"):
        analyze(standing_solution(rh5), wrong)


def test_zmp_of_stored_wrenches_matches_the_dynamics_of_a_consistent_knot(rh5: SimpleNamespace) -> None:
    """Contact forces from the constrained dynamics M a + b = Sᵀu + Jᵀλ, J a = 0 (both soles,
    LOCAL_WORLD_ALIGNED Jacobians: λ_i is the wrench at sole i's origin in world axes, the
    Solution convention). Stored as wrenches, they give the same ZMP as the centroidal
    dynamics of the knot's finite-difference acceleration (to rounding)."""
    model, data = rh5.model, rh5.model.createData()
    q, v = rh5.q0, np.zeros(model.nv)
    u = np.random.default_rng(4).normal(size=model.nv - 6) * 20.0
    mass_matrix = pin.crba(model, data, q)
    mass_matrix = np.triu(mass_matrix) + np.triu(mass_matrix, 1).T
    bias = pin.nonLinearEffects(model, data, q, v)
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    jac = np.vstack(
        [pin.getFrameJacobian(model, data, model.getFrameId(s), pin.LOCAL_WORLD_ALIGNED) for s in SOLES]
    )
    kkt = np.block([[mass_matrix, -jac.T], [jac, np.zeros((12, 12))]])
    rhs = np.concatenate([np.concatenate([np.zeros(6), u]) - bias, np.zeros(12)])  # v = 0: no drift
    solution_vector = np.linalg.solve(kkt, rhs)
    a, forces = solution_vector[: model.nv], solution_vector[model.nv :]
    dt = 0.01
    v1 = a * dt
    x0, x1 = np.concatenate([q, v]), np.concatenate([pin.integrate(model, q, v1 * dt), v1])
    solution = Solution(
        case="consistent",
        robot_spec={},
        times=[0.0, dt],
        xs=[x0, x1],
        us=[u],
        knot_kinds=["contact", "terminal"],
        contacts=np.ones((2, 2), dtype=bool),
        wrenches=np.stack([forces.reshape(2, 6)] * 2),
    )
    report = analyze_stability(solution, compute_kinematics(model, solution.xs, SOLES), FOOT, model=model)
    assert np.isfinite(report.zmp_dynamics[0]).all()
    assert report.zmp_dynamics_mismatch_m < 1e-9
