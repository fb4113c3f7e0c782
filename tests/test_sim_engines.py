"""Each engine's robot against the plan's Pinocchio model, and the adapters' conventions.

Oracles: Pinocchio's ABA (mass, inertia, gravity, joint order, base-velocity convention
in one number: the first step from rest of the unactuated robot in the air gives
``v₁ = dt·ABA(q, 0, 0)`` exactly under semi-implicit Euler), ``pinocchio.integrate`` (the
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
DT = 1e-3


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


@pytest.mark.parametrize("engine", ENGINES)
def test_first_step_from_rest_is_pinocchio_aba(engine: str) -> None:
    model = build_sim_model(SPEC, 0.7)
    sim = engine_class(engine)(model, unactuated(model), DT)
    pm, data = model.model, model.model.createData()
    zero = np.zeros(model.n_joints)
    try:
        for q in configurations(model, 3):
            sim.reset(q, np.zeros(pm.nv))
            sim.step(zero, zero, zero, np.zeros(3))
            _, v1 = sim.state()
            expected = pin.aba(pm, data, q, np.zeros(pm.nv), np.zeros(pm.nv))
            assert np.abs(v1 / DT - expected).max() < 1e-6 * max(1.0, np.abs(expected).max())
    finally:
        sim.close()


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
