"""Bad knot input gets a clear ValueError: it names the bad value and, for names, close valid ones."""

from __future__ import annotations

from rh5opt.knots import evaluate_knot

import dataclasses
import re

import numpy as np
import pytest

from rh5opt import load_robot
from rh5opt.knots import (Contact, ContactDynamics, ControlResidual, CoPResidual, Cost,
                          FrictionConeResidual, ImpulseDynamics, KnotModel, Quadratic,
                          QuadraticBarrier, StateResidual, WrenchConeResidual)
from rh5opt.knots import rk4
from rh5opt.knots.derivatives import evaluate


@pytest.fixture(scope="module")
def robot():
    return load_robot("rh5", variant="fixed-arms")


def _running(robot, contacts, costs=(), dt=0.03, **kw):
    return KnotModel(robot.model, ContactDynamics(contacts, robot.model.nv - 6), list(costs),
                     dt=dt, **kw)


def _feet(robot, dim=6):
    lf, rf = robot.soles
    return [Contact("lf", lf, dim), Contact("rf", rf, dim)]


def test_contact_on_a_missing_frame(robot):
    with pytest.raises(ValueError) as err:
        _running(robot, [Contact("lf", "FL_SupportCentre")])
    msg = str(err.value)
    assert "contact 'lf'" in msg
    assert "unknown frame 'FL_SupportCentre'" in msg
    assert "did you mean 'FL_SupportCenter'" in msg


@pytest.mark.parametrize("residual,what", [(CoPResidual, "CoP residual"),
                                           (WrenchConeResidual, "wrench cone residual")])
def test_surface_residual_on_a_point_contact(robot, residual, what):
    with pytest.raises(ValueError) as err:
        _running(robot, _feet(robot, dim=3), [Cost("lf_cop", residual("lf"), Quadratic())])
    msg = str(err.value)
    assert "cost 'lf_cop'" in msg and f"{what} on contact 'lf'" in msg
    assert "needs a 6D (surface) contact" in msg and "3D" in msg


@pytest.mark.parametrize("dt", [-0.01, 0.0, float("nan"), float("inf")])
def test_running_knot_needs_a_positive_time_step(robot, dt):
    with pytest.raises(ValueError, match=re.escape(f"a running knot needs a finite, positive time "
                                                   f"step, not dt = {dt}")):
        _running(robot, _feet(robot), dt=dt)


def test_other_knots_need_a_non_negative_time_step(robot):
    lf, _ = robot.soles
    with pytest.raises(ValueError, match=re.escape("must be finite and ≥ 0, not dt = -1.0")):
        KnotModel(robot.model, ImpulseDynamics([Contact("lf", lf)]), [], dt=-1.0, kind="impulse")


def test_cost_on_a_contact_not_in_the_knot(robot):
    fr = FrictionConeResidual("lff")
    with pytest.raises(ValueError) as err:
        _running(robot, _feet(robot), [Cost("lf_friction", fr, QuadraticBarrier(fr.lb, fr.ub))])
    msg = str(err.value)
    assert "cost 'lf_friction'" in msg and "unknown contact 'lff'" in msg
    assert "did you mean 'lf'" in msg and "'rf'" in msg


def test_unknown_knot_kind(robot):
    with pytest.raises(ValueError) as err:
        KnotModel(robot.model, None, [], kind="termnal")
    msg = str(err.value)
    assert "unknown knot kind 'termnal'" in msg and "did you mean 'terminal'" in msg
    assert "'running'" in msg and "'impulse'" in msg


def test_unknown_integrator(robot):
    with pytest.raises(ValueError) as err:
        _running(robot, _feet(robot), integrator="rk5")
    msg = str(err.value)
    assert "unknown integrator 'rk5'" in msg and "did you mean 'rk4'" in msg and "'euler'" in msg


def test_integrator_on_a_knot_without_time_step(robot):
    lf, _ = robot.soles
    with pytest.raises(ValueError, match="integrator 'rk4' is for running knots; impulse knots"):
        KnotModel(robot.model, ImpulseDynamics([Contact("lf", lf)]), [], kind="impulse",
                  integrator="rk4")


def test_rk4_knot_has_no_euler_functions(robot):
    knot = _running(robot, _feet(robot), [Cost("u", ControlResidual(), Quadratic())],
                    integrator="rk4")
    with pytest.raises(ValueError, match=r"integrates with 'rk4'.*evaluate_knot"):
        knot.functions()
    with pytest.raises(ValueError, match="symplectic-Euler knots only, not integrator 'rk4'"):
        knot.nlp_functions()
    euler = dataclasses.replace(knot, integrator="euler")
    with pytest.raises(ValueError, match="running knots with integrator='rk4', not a running "
                                         "knot with integrator 'euler'"):
        rk4.calc(euler, robot.x0, np.zeros(knot.nu), np.zeros(0))


@pytest.fixture(scope="module")
def euler_knot(robot):
    costs = [Cost("state", StateResidual(robot.x0), Quadratic()),
             Cost("ctrl", ControlResidual(), Quadratic())]
    knot = _running(robot, _feet(robot), costs)
    return knot, knot.functions(), knot.parameter_vector()


def test_evaluate_names_non_finite_entries(robot, euler_knot):
    knot, F, p = euler_knot
    nq = robot.model.nq
    x, u = robot.x0.copy(), np.zeros(knot.nu)
    bad_x = x.copy()
    bad_x[3], bad_x[nq + 2] = np.nan, np.inf
    with pytest.raises(ValueError) as err:
        evaluate(F, bad_x, u, p)
    msg = str(err.value)
    assert "x has 2 non-finite entries" in msg and "q[3] = nan" in msg and "v[2] = inf" in msg
    bad_u = u.copy()
    bad_u[4] = np.nan
    with pytest.raises(ValueError, match=re.escape("u has 1 non-finite entry: u[4] = nan")):
        evaluate(F, x, bad_u, p)
    bad_p = p.copy()
    start, _ = F.params.slots["ctrl.ref"]
    bad_p[start + 1] = np.nan
    with pytest.raises(ValueError) as err:
        evaluate(F, x, u, bad_p)
    msg = str(err.value)
    assert "p has 1 non-finite entry" in msg and f"p[{start + 1}] ('ctrl.ref'[1]) = nan" in msg
    # the same check guards KnotModel.evaluate, also for RK4 knots
    with pytest.raises(ValueError, match=re.escape("u[4] = nan")):
        evaluate_knot(knot, x, bad_u, p)
    with pytest.raises(ValueError, match=re.escape("u[4] = nan")):
        evaluate_knot(dataclasses.replace(knot, integrator="rk4"), x, bad_u, p)


def test_evaluate_names_wrong_sizes(robot, euler_knot):
    knot, F, p = euler_knot
    with pytest.raises(ValueError, match=f"u needs {knot.nu} values, got 3"):
        evaluate(F, robot.x0, np.zeros(3), p)
    with pytest.raises(ValueError, match=f"x needs {knot.nx} values, got {knot.nx - 1}"):
        evaluate(F, robot.x0[:-1], np.zeros(knot.nu), p)
