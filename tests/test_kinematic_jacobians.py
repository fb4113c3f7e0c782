"""The chain-rule Jacobians of the configuration residuals (rh5opt.knots.kinematic_jacobians)
against automatic differentiation of the same residual through the forward kinematics.

Oracle: ``ca.jacobian`` of ``Residual.expr`` (the route the knots took before) at ``δq = 0``,
on random configurations and references; and for the centre of mass Pinocchio's
``jacobianCenterOfMass`` (world axes; its free-flyer columns are converted to the tangent
space of ``q0 ⊕ δq`` by the base rotation). Tolerance 1e-10 absolute: both are exact up to
rounding (measured ≤ 4e-15).
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from rh5opt import load_robot
from rh5opt.knots.context import KnotContext, placement_parameter
from rh5opt.knots.residuals import (CoMPositionResidual, FramePlacementResidual,
                                    FrameRotationResidual, FrameTranslationResidual)

TOL = 1e-10
N_SAMPLES = 3


@pytest.fixture(scope="module", params=["rh5", "tiny"])
def robot(request):
    if request.param == "rh5":
        return load_robot("rh5", variant="fixed-arms")
    from pathlib import Path

    return load_robot(Path(__file__).parent / "data" / "tiny_biped.urdf")


def _frames(robot):
    names = [f.name for f in robot.model.frames]
    picks = list(robot.soles or ()) + [names[len(names) // 2]]
    return picks


def _residuals(robot, rng):
    out = []
    for frame in _frames(robot):
        M = pin.SE3(pin.exp3(rng.normal(size=3)), rng.normal(size=3))
        out += [FramePlacementResidual(frame, M), FrameTranslationResidual(frame, M.translation),
                FrameRotationResidual(frame, M.rotation)]
    out.append(CoMPositionResidual(rng.normal(size=3)))
    return out


def _jacobians(robot, residual):
    """``(analytic, AD)`` Jacobians with respect to ``(δq, v)`` as functions of ``(q0, p)``."""
    nv = robot.model.nv
    ctx = KnotContext(robot.model, 0)
    ext = ca.vertcat(ctx.dq, ctx.v)
    r, G = residual.expr_and_jacobian(ctx, "r", ext)
    G_ad = ca.jacobian(r, ext)
    at0 = [ca.substitute(e, ctx.dq, ca.DM.zeros(nv)) for e in (G, G_ad)]
    return ca.Function("jacobians", [ctx.q0, ctx.p], at0), residual.parameters("r")["r.ref"]


def test_frame_and_com_jacobians_equal_automatic_differentiation(robot):
    rng = np.random.default_rng(3)
    m = robot.model
    for residual in _residuals(robot, rng):
        f, p = _jacobians(robot, residual)
        for _ in range(N_SAMPLES):
            q = pin.integrate(m, robot.q0, rng.normal(scale=0.3, size=m.nv))
            G, G_ad = (np.array(x) for x in f(q, p))
            assert np.abs(G - G_ad).max() < TOL, (type(residual).__name__, np.abs(G - G_ad).max())
            assert np.abs(G[:, m.nv:]).max() == 0.0  # a residual of q has no v columns


def test_com_jacobian_equals_pinocchio(robot):
    rng = np.random.default_rng(5)
    m, d = robot.model, robot.model.createData()
    f, p = _jacobians(robot, CoMPositionResidual(np.zeros(3)))
    for _ in range(N_SAMPLES):
        q = pin.integrate(m, robot.q0, rng.normal(scale=0.3, size=m.nv))
        G = np.array(f(q, p)[0])[:, :m.nv]
        Jc = pin.jacobianCenterOfMass(m, d, q)  # free-flyer columns: local twist, as δq
        assert np.abs(G - Jc).max() < TOL


def test_placement_parameter_round_trip_is_the_reference():
    """The placement residual is zero at its own reference (the jacobian test's premise)."""
    robot = load_robot("rh5", variant="fixed-arms")
    frame = robot.soles[0]
    d = robot.model.createData()
    pin.framesForwardKinematics(robot.model, d, robot.q0)
    M = d.oMf[robot.model.getFrameId(frame)]
    ctx = KnotContext(robot.model, 0)
    res = FramePlacementResidual(frame, M)
    r = ca.substitute(res.expr(ctx, "r"), ctx.dq, ca.DM.zeros(robot.model.nv))
    f = ca.Function("r", [ctx.q0, ctx.p], [r])
    assert np.abs(np.array(f(robot.q0, placement_parameter(M.rotation, M.translation)))).max() < 1e-12
