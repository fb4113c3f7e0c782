"""Each engine's robot against the plan's Pinocchio model, and the adapters' conventions.

Oracles: Pinocchio's ABA (masses, inertias, joint order and axes, torque and base-velocity
conventions in one number: the first step from rest of the robot in the air under joint
torques τ gives ``v₁ = dt·ABA(q, 0, τ)`` exactly under semi-implicit Euler; without
torques every link would just fall at g whatever its mass), ``pinocchio.integrate`` (the
position convention), and Newton's law for the ground forces of a robot standing still
(they carry its weight and cancel a steady push).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from rh5opt.sim import GainRule, simulate, standing_solution
from rh5opt.sim.controller import Gains
from rh5opt.sim.engines import ENGINES, engine_class
from rh5opt.sim.model import build_sim_model
from tests.sim_data import fixed_arms_robot

SPEC = {"name": "rh5", "variant": "fixed-arms"}
TALOS_LEGS = {"name": "talos_legs"}
DT = 1e-3
#: MuJoCo computes in double precision throughout (1e-13 measured); PyBullet agrees to
#: 1e-7–8e-6 (it diagonalizes the URDF's inertia tensors iteratively). Leaving RH5's 19
#: massless links at PyBullet's default 1 kg makes the error 100 %.
RELATIVE_ACCELERATION_TOLERANCE = {"mujoco": 1e-9, "pybullet": 1e-4}


def unactuated(model) -> Gains:
    zero = np.zeros(model.n_joints)
    return Gains(kp=zero, kd=zero, rule=GainRule())


def configurations(model, count: int, seed: int = 3) -> list[np.ndarray]:
    """Random joint positions inside the limits, the base 2 m up with a random tilt."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        q = model.robot.q0.copy()
        lower, upper = model.lower_position_limit, model.upper_position_limit
        q[7:] = lower + (upper - lower) * rng.uniform(0.2, 0.8, model.n_joints)
        q[:3] = [0.1, -0.2, 2.0]
        q[3:7] = pin.Quaternion(pin.exp3(rng.normal(0, 0.3, 3))).coeffs()
        out.append(q)
    return out


def first_step_errors(engine: str, model, pm: pin.Model) -> list[float]:
    """Relative errors of the engine's first step from rest (random postures, random
    torques) against Pinocchio's ABA on ``pm``."""
    sim = engine_class(engine)(model, unactuated(model), DT)
    data = pm.createData()
    zero = np.zeros(model.n_joints)
    rng = np.random.default_rng(11)
    errors = []
    try:
        for q in configurations(model, 3):
            torque = 0.1 * model.effort_limit * rng.uniform(-1.0, 1.0, model.n_joints)
            sim.reset(q, np.zeros(pm.nv))
            applied, _ = sim.step(zero, zero, torque, np.zeros(3))
            assert np.allclose(applied, torque, rtol=0, atol=1e-12)
            q1, v1 = sim.state()
            expected = pin.aba(pm, data, q, np.zeros(pm.nv), np.concatenate([np.zeros(6), torque]))
            acceleration = v1 / DT
            # The base's linear velocity is in the base frame of the step's end, the
            # acceleration in that of its start.
            turn = pin.Quaternion(q[6], *q[3:6]).toRotationMatrix().T @ pin.Quaternion(q1[6], *q1[3:6]).toRotationMatrix()
            acceleration[:3] = turn @ acceleration[:3]
            errors.append(np.abs(acceleration - expected).max() / np.abs(expected).max())
    finally:
        sim.close()
    return errors


@pytest.mark.parametrize("engine", ENGINES)
def test_first_step_from_rest_is_pinocchio_aba(engine: str) -> None:
    model = build_sim_model(SPEC, 0.7)
    assert max(first_step_errors(engine, model, model.model)) < RELATIVE_ACCELERATION_TOLERANCE[engine]


def test_talos_legs_simulates_the_planned_robot() -> None:
    """TALOS' legs of example-robot-data in MuJoCo. Its URDF names its meshes by
    ``package://`` URIs (neither engine resolves them), is the whole TALOS (the robot's
    model cuts torso, arms and head off the tree, their masses too) and its joints have
    rotor inertia (armature). The engine's URDF is the model's tree with absolute mesh
    paths; MuJoCo on it is Pinocchio on the same text (with the model's armature) to 1e-9.
    That text is the planned model but for 0.01 kg per sole: example-robot-data's
    ``TalosLegsLoader`` re-adds the sole frames with their inertia (``Model.addFrame``
    appends it), so its model counts the soles twice."""
    model = build_sim_model(TALOS_LEGS, 0.7)
    text = model.engine_urdf()
    assert "package://" not in text and "torso_1_link" not in text and "arm_left_1_joint" not in text
    urdf_model = pin.buildModelFromXML(text, pin.JointModelFreeFlyer())
    urdf_model.armature = model.model.armature
    assert list(urdf_model.names) == list(model.model.names)
    extra = pin.computeTotalMass(model.model) - pin.computeTotalMass(urdf_model)
    assert extra == pytest.approx(0.02, abs=1e-12)
    assert max(first_step_errors("mujoco", model, urdf_model)) < RELATIVE_ACCELERATION_TOLERANCE["mujoco"]


@pytest.mark.parametrize("engine", ENGINES)
def test_state_round_trip_and_position_integration(engine: str) -> None:
    """reset/state keep Pinocchio's (q, v); one step moves q by dt·v⁺ (pinocchio.integrate)."""
    model = build_sim_model(SPEC, 0.7, gravity=0.0)
    sim = engine_class(engine)(model, unactuated(model), DT)
    rng = np.random.default_rng(5)
    zero = np.zeros(model.n_joints)
    try:
        for q in configurations(model, 2):
            v = rng.normal(0.0, 0.1, model.model.nv)
            sim.reset(q, v)
            q_back, v_back = sim.state()
            assert np.abs(q_back - q).max() < 1e-8 and np.abs(v_back - v).max() < 1e-8
            sim.step(zero, zero, zero, np.zeros(3))
            q1, v1 = sim.state()
            assert np.abs(pin.difference(model.model, q, q1) - DT * v1).max() < 1e-7
    finally:
        sim.close()


@pytest.mark.parametrize("engine", ENGINES)
def test_ground_forces_carry_the_weight_and_cancel_a_push(engine: str) -> None:
    robot = fixed_arms_robot()
    push = (30.0, -20.0, 0.0)
    result = simulate(standing_solution(robot, duration=1.2), engine=engine, controller="pd-ff", hold=0.0,
                      pushes=[f"t=0.3,force={push[0]},{push[1]},{push[2]},duration=0.9"], write=False)
    log = result.log
    assert not result.fell
    total = np.zeros((log.t.shape[0] - 1, 3))
    np.add.at(total, log.contact_step, log.contact_force)
    weight = robot.mass * 9.81
    settled = (log.t[:-1] > 0.2) & (log.t[:-1] < 0.3)
    pushed = log.t[:-1] > 0.8
    assert total[settled].mean(axis=0) == pytest.approx([0.0, 0.0, weight], abs=0.005 * weight)
    assert total[pushed].mean(axis=0) == pytest.approx([-push[0], -push[1], weight], abs=0.005 * weight)
    assert np.all(log.contact_foot >= 0)  # only the feet touch


def test_pybullet_refuses_a_robot_with_rotor_inertia() -> None:
    """PyBullet has no joint armature: TALOS would not be the planned robot there."""
    model = build_sim_model(TALOS_LEGS, 0.7)
    with pytest.raises(ValueError, match=r"rotor inertia \(armature\) on 12 joints.*use engine 'mujoco'"):
        engine_class("pybullet")(model, unactuated(model), DT)


@pytest.mark.parametrize("engine", ENGINES)
def test_a_plan_on_a_platform_stands_on_the_platform_box(engine: str) -> None:
    """RH5 standing 0.10 m up, on a platform its plan declared (``info["surfaces"]``): the
    engine's world holds the platform as a box, the robot stays up on it, the world's
    forces carry its weight (0.5 %) through the feet alone, at points on the platform's top
    (z = 0.10 m to the contact softness, 2 mm). Without the box the same plan drops to the
    floor (every contact point below 2 mm)."""
    from dataclasses import replace

    robot = fixed_arms_robot()
    standing = standing_solution(robot, duration=0.4)
    xs = standing.xs.copy()
    xs[:, 2] += 0.10
    platform = {"height": 0.10, "normal": [0.0, 0.0, 1.0], "center": [0.0, 0.0],
                "extent": [0.8, 0.8]}
    on_platform = replace(standing, xs=xs, info={**standing.info, "surfaces": {"platform": platform}})
    result = simulate(on_platform, engine=engine, controller="pd-ff", hold=0.0, write=False)
    log = result.log
    assert not result.fell
    total = np.zeros((log.t.shape[0] - 1, 3))
    np.add.at(total, log.contact_step, log.contact_force)
    settled = log.t[:-1] > 0.2
    assert total[settled].mean(axis=0) == pytest.approx([0.0, 0.0, robot.mass * 9.81],
                                                       abs=0.005 * robot.mass * 9.81)
    assert np.all(log.contact_foot >= 0)
    assert np.all(np.abs(log.contact_position[:, 2] - 0.10) < 2e-3)
    # without the platform in the plan the robot drops 0.10 m and lands on the floor
    dropped = simulate(replace(standing, xs=xs), engine=engine, controller="pd-ff", hold=0.0,
                       write=False).log
    assert dropped.contact_position.size and np.all(dropped.contact_position[:, 2] < 2e-3)
