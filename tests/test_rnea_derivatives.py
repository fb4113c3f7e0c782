"""Analytic RNEA derivatives against Pinocchio's ``computeRNEADerivatives``.

Random states (configurations away from the neutral one, velocities, accelerations, external
forces on every joint) on RH5 fixed-arms and full; numbers and the SX graph evaluated by
CasADi's virtual machine must both agree to 1e-9 relative (max |a - b| / max(1, max |b|)).
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from rh5opt import load_robot
from rh5opt.symbolic import rnea
from rh5opt.symbolic.derivatives import rnea_derivatives

TOL = 1e-9


def close(a, b, what):
    a, b = np.asarray(a, float), np.asarray(b, float)
    err = np.max(np.abs(a - b)) / max(1.0, np.max(np.abs(b)))
    assert err <= TOL, f"{what}: relative error {err:.2e} > {TOL:.0e}"


def pinocchio_derivatives(model, q, v, a, fext=None):
    data = model.createData()
    if fext is None:
        out = pin.computeRNEADerivatives(model, data, q, v, a)
    else:
        out = pin.computeRNEADerivatives(model, data, q, v, a, [pin.Force(f) for f in fext])
    dq, dv, M = (np.array(x) for x in out)
    return dq, dv, np.triu(M) + np.triu(M, 1).T  # Pinocchio fills M's upper triangle


def random_state(model, q0, rng):
    q = pin.integrate(model, q0, rng.normal(scale=0.8, size=model.nv))
    return q, rng.normal(size=model.nv), rng.normal(size=model.nv)


@pytest.fixture(scope="module", params=["fixed-arms", "full"])
def robot(request):
    return load_robot("rh5", variant=request.param)


@pytest.mark.parametrize("with_fext", [False, True], ids=["no-fext", "fext"])
def test_numbers_equal_pinocchio(robot, with_fext):
    m = robot.model
    rng = np.random.default_rng(7)
    for sample in range(3):
        q, v, a = random_state(m, robot.q0, rng)
        fext = [rng.normal(scale=50.0, size=6) for _ in range(m.njoints)] if with_fext else None
        ours = rnea_derivatives(m, q, v, a, fext)
        ref = pinocchio_derivatives(m, q, v, a, fext)
        for name, x, y in zip(("dtau_dq", "dtau_dv", "dtau_da"), ours, ref):
            close(x, y, f"{name} (sample {sample})")


def test_symbolic_graph_equals_pinocchio(robot):
    m = robot.model
    q, v, a = ca.SX.sym("q", m.nq), ca.SX.sym("v", m.nv), ca.SX.sym("a", m.nv)
    f = ca.SX.sym("f", 6)
    foot = m.frames[m.getFrameId(robot.soles[0])].parentJoint
    fn = ca.Function("d", [q, v, a, f], list(rnea_derivatives(m, q, v, a, {foot: f})))
    rng = np.random.default_rng(11)
    qn, vn, an = random_state(m, robot.q0, rng)
    fn_val = rng.normal(scale=100.0, size=6)
    fext = [np.zeros(6)] * m.njoints
    fext[foot] = fn_val
    ref = pinocchio_derivatives(m, qn, vn, an, fext)
    for name, x, y in zip(("dtau_dq", "dtau_dv", "dtau_da"), fn(qn, vn, an, fn_val), ref):
        close(np.array(x), y, f"SX {name}")


def test_without_gravity_equals_pinocchio_with_zero_gravity():
    robot = load_robot("rh5", variant="fixed-arms")
    m = robot.model.copy()
    rng = np.random.default_rng(5)
    q, v, a = random_state(m, robot.q0, rng)
    ours = rnea_derivatives(m, q, v, a, gravity=False)
    m.gravity = pin.Motion.Zero()
    for name, x, y in zip(("dtau_dq", "dtau_dv", "dtau_da"), ours, pinocchio_derivatives(m, q, v, a)):
        close(x, y, f"no gravity: {name}")


def test_armature_is_on_the_mass_matrix():
    robot = load_robot("rh5", variant="fixed-arms")
    m = robot.model.copy()
    m.armature = np.linspace(0.0, 0.3, m.nv)
    rng = np.random.default_rng(2)
    q, v, a = random_state(m, robot.q0, rng)
    ours = rnea_derivatives(m, q, v, a)
    for name, x, y in zip(("dtau_dq", "dtau_dv", "dtau_da"), ours, pinocchio_derivatives(m, q, v, a)):
        close(x, y, f"armature: {name}")
    # and consistent with rnea itself, which adds armature · a
    e = np.zeros(m.nv)
    e[-1] = 1.0
    close(rnea(m, q, v, a + e) - rnea(m, q, v, a), ours[2][:, -1], "armature column of M")


def test_joint_acceleration_derivatives_equal_pinocchio(robot):
    from rh5opt.symbolic.derivatives import joint_acceleration_derivatives

    m = robot.model
    data = m.createData()
    rng = np.random.default_rng(13)
    q, v, a = random_state(m, robot.q0, rng)
    pin.computeForwardKinematicsDerivatives(m, data, q, v, a)
    for joint in (1, m.frames[m.getFrameId(robot.soles[1])].parentJoint, m.njoints - 1):
        ref = pin.getJointAccelerationDerivatives(m, data, joint, pin.WORLD)
        ours = joint_acceleration_derivatives(m, q, v, a, joint)
        for name, x, y in zip(("dv_dq", "da_dq", "da_dv", "da_da"), ours, ref):
            close(x, y, f"joint {joint}: {name}")
