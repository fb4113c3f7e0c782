"""Every W2/J2 knot type against Crocoddyl 3.2.1 on random (x, u).

Next state, cost, each named cost, contact forces and every derivative must agree to 1e-8
relative, measured per quantity: max |a - b| / max(1, max |b|). (Entry-wise relative error is
no fair measure for matrices such as Lxx of a 1e8-weighted cost, whose small entries are sums
of products of size 1e8 and carry rounding of that size.)
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from rh5opt import load_robot
from rh5opt.knots.derivatives import evaluate

from .peer_knots import crocoddyl_knot, rh5opt_knot

import crocoddyl  # the parity oracle: a test dependency (extra "test"), never skipped

N_SAMPLES = 10
TOL = 1e-8
W2 = ("double", "single_left", "impulse_right", "terminal")
J2 = ("double", "flight", "impulse_both", "terminal")


def close(a, b, what, tol=TOL):
    a, b = np.asarray(a, float), np.asarray(b, float).reshape(np.shape(a))
    err = np.max(np.abs(a - b)) / max(1.0, np.max(np.abs(b))) if a.size else 0.0
    assert err <= tol, f"{what}: relative error {err:.2e} > {tol:.0e}"


def random_state(robot, rng):
    m = robot.model
    dq = rng.normal(scale=0.1, size=m.nv)
    q = pin.integrate(m, robot.q0, dq)
    return np.concatenate([q, rng.normal(scale=0.5, size=m.nv)])


CASES = [("fixed-arms", k, 10.0, (0.0, 40.0), 1e2, 0.03, True) for k in W2] + \
        [("jump", k, 50.0, (0.0, 100.0), 1e3, 0.01, False) for k in J2]


@pytest.fixture(scope="module")
def robots():
    return {v: load_robot("rh5", variant=v) for v in ("fixed-arms", "jump")}


@pytest.mark.parametrize("variant,kind,torso,gains,cop_w,dt,limits", CASES,
                         ids=[f"{c[0]}-{c[1]}" for c in CASES])
def test_knot_equals_crocoddyl(robots, variant, kind, torso, gains, cop_w, dt, limits):
    robot = robots[variant]
    knot = rh5opt_knot(robot, kind, torso, gains, cop_w, dt, limits)
    F = knot.functions()
    p = knot.parameter_vector()
    peer = crocoddyl_knot(robot, knot)
    data = peer.createData()
    rng = np.random.default_rng(3)
    for _ in range(N_SAMPLES):
        x = random_state(robot, rng)
        u = rng.normal(scale=20.0, size=knot.nu)
        val, der = evaluate(F, x, u, p)
        xnext, cost, terms, forces = val.xnext, val.cost, val.costs, val.forces
        Fx, Fu, Lx, Lu, Lxx, Lxu, Luu = (a[0] for a in (der.Fx, der.Fu, der.Lx, der.Lu, der.Lxx,
                                                        der.Lxu, der.Luu))
        if knot.kind == "terminal":
            peer.calc(data, x)
            peer.calcDiff(data, x)
        else:
            peer.calc(data, x, u)
            peer.calcDiff(data, x, u)
        close(cost, data.cost, f"{kind}: cost")
        costs = data.differential.costs.costs if hasattr(data, "differential") else data.costs.costs
        weights = {c.name: c.weight for c in knot.costs}
        for i, name in enumerate(F.cost_names):  # rh5opt reports weighted terms
            close(terms[i], weights[name] * costs[name].cost, f"{kind}: cost {name}")
        close(Lx, data.Lx, f"{kind}: Lx")
        close(Lxx, data.Lxx, f"{kind}: Lxx")
        if knot.kind == "terminal":
            continue
        close(xnext, data.xnext, f"{kind}: xnext")
        close(Fx, data.Fx, f"{kind}: Fx")
        close(Lu, data.Lu, f"{kind}: Lu")
        close(Lxu, data.Lxu, f"{kind}: Lxu")
        close(Luu, data.Luu, f"{kind}: Luu")
        if knot.nu:
            close(Fu, data.Fu, f"{kind}: Fu")
        multibody = data.differential.multibody.contacts.contacts if hasattr(data, "differential") \
            else data.multibody.impulses.impulses
        k = 0
        for name, dim in zip(F.force_names, F.force_dims):
            close(forces[k:k + dim].ravel(), multibody[name].f.vector, f"{kind}: force {name}")
            k += dim
