"""RK4 running knots (``KnotModel(..., integrator="rk4")``) against Crocoddyl and finite differences.

Knots: the W2 double-support knot (RH5 fixed-arms) and the J2 flight knot (RH5 jump) of
``tests/peer_knots.py``, integrated with RK4.

* Crocoddyl 3.2.1's ``IntegratedActionModelRK(dam, RKType.four, dt)`` at 5 random ``(x, u)``
  per knot: ``xnext``, cost, stage-averaged cost terms, forces and ``Fx, Fu, Lx, Lu, Lxx,
  Lxu, Luu`` within 1e-8 relative (measured ≤ 2e-13), with ``match_crocoddyl=True``.
  Crocoddyl approximates one stage-1 Jacobian (see :mod:`rh5opt.knots.rk4`); the exact
  derivatives equal it in everything that approximation does not touch (values, ``Fu, Lu,
  Luu``, 1e-8) and differ in ``Fx, Lx, Lxx, Lxu`` by up to ~3e-6 relative on the
  double-support knot.
* Central finite differences (ε = 1e-5) of ``xnext`` and the cost: the exact ``Fx, Fu, Lx,
  Lu`` within 1e-7 relative (measured ≤ 6e-10). Crocoddyl's derivatives miss them on the
  double-support knot by ~3e-6, which the test also confirms, to show why the exact
  derivative is the default.

Relative error of a quantity: ``max |a - b| / max(1, max |b|)``.
"""

from __future__ import annotations

from rh5opt.knots import evaluate_knot

import dataclasses

import numpy as np
import pytest

from rh5opt import load_robot
from rh5opt.knots import rk4

from .knot_checks import central_differences, close, random_state, rel_err
from .peer_knots import rh5opt_knot

import crocoddyl  # the parity oracle: a test dependency (extra "test"), never skipped

TOL = 1e-8
FD_TOL = 1e-7
N_PEER = 5
N_FD = 2
#: (variant, knot kind, rh5opt_knot arguments) as in tests/test_knot_parity.py
KNOTS = {"W2-double": ("fixed-arms", "double", (10.0, (0.0, 40.0), 1e2, 0.03, True)),
         "J2-flight": ("jump", "flight", (50.0, (0.0, 100.0), 1e3, 0.01, False))}


@pytest.fixture(scope="module")
def knots():
    out = {}
    for name, (variant, kind, args) in KNOTS.items():
        robot = load_robot("rh5", variant=variant)
        knot = dataclasses.replace(rh5opt_knot(robot, kind, *args), integrator="rk4")
        out[name] = (robot, knot)
    return out


@pytest.mark.parametrize("name", list(KNOTS))
def test_rk4_knot_equals_crocoddyl(knots, name):
    from rh5opt.peers.crocoddyl import action_model

    robot, knot = knots[name]
    p = knot.parameter_vector()
    peer = action_model(knot)
    assert isinstance(peer, crocoddyl.IntegratedActionModelRK) and peer.ni == 4
    data = peer.createData()
    rng = np.random.default_rng(51)
    for i in range(N_PEER):
        x = random_state(robot, rng)
        u = rng.normal(scale=20.0, size=knot.nu)
        peer.calc(data, x, u)
        peer.calcDiff(data, x, u)
        what = f"{name} sample {i}"
        values, der = rk4.evaluate(knot, x, u, p, match_crocoddyl=True)
        exact_values, exact = evaluate_knot(knot, x, u, p)
        for label, a, b in (("xnext", values.xnext, data.xnext), ("cost", values.cost, data.cost),
                            ("Fx", der.Fx[0], data.Fx), ("Fu", der.Fu[0], data.Fu),
                            ("Lx", der.Lx[0], data.Lx), ("Lu", der.Lu[0], data.Lu),
                            ("Lxx", der.Lxx[0], data.Lxx), ("Lxu", der.Lxu[0], data.Lxu),
                            ("Luu", der.Luu[0], data.Luu),
                            ("exact xnext", exact_values.xnext, data.xnext),
                            ("exact cost", exact_values.cost, data.cost),
                            ("exact Fu", exact.Fu[0], data.Fu), ("exact Lu", exact.Lu[0], data.Lu),
                            ("exact Luu", exact.Luu[0], data.Luu)):
            close(a, b, f"{what}: {label}", TOL)
        # the terms: Σ βᵢ/6 · wⱼ·(stage i term j), and the forces of stage 0 (at x)
        for j, cost in enumerate(knot.costs):
            stages = [data.differential[s].costs.costs[cost.name].cost for s in range(4)]
            expected = cost.weight * np.dot(rk4.WEIGHTS, stages) / 6.0
            close(values.costs[j], expected, f"{what}: cost {cost.name}", TOL)
        assert values.cost == pytest.approx(knot.dt * values.costs.sum(), rel=1e-14)
        k = 0
        for c in knot.contacts:
            close(values.forces[k:k + c.dim],
                  data.differential[0].multibody.contacts.contacts[c.name].f.vector,
                  f"{what}: force {c.name}", TOL)
            k += c.dim


@pytest.mark.parametrize("name", list(KNOTS))
def test_rk4_derivatives_match_finite_differences(knots, name):
    robot, knot = knots[name]
    p = knot.parameter_vector()

    def fun(x, u):
        values = rk4.calc(knot, x, u, p).values
        return values.xnext, values.cost, values.forces

    rng = np.random.default_rng(52)
    for i in range(N_FD):
        x = random_state(robot, rng)
        u = rng.normal(scale=20.0, size=knot.nu)
        _, der = evaluate_knot(knot, x, u, p)
        Fz, Lz, _ = central_differences(robot.model, fun, x, u, 1e-5)
        what = f"{name} sample {i}"
        close(der.Fx[0], Fz[:, :knot.ndx], f"{what}: Fx", FD_TOL)
        close(der.Fu[0], Fz[:, knot.ndx:], f"{what}: Fu", FD_TOL)
        close(der.Lx[0], Lz[:knot.ndx], f"{what}: Lx", FD_TOL)
        close(der.Lu[0], Lz[knot.ndx:], f"{what}: Lu", FD_TOL)
        if name == "W2-double":  # Crocoddyl's stage-1 shortcut is visible against FD here
            _, croc = rk4.evaluate(knot, x, u, p, match_crocoddyl=True)
            assert rel_err(croc.Fx[0], Fz[:, :knot.ndx]) > 10 * FD_TOL

