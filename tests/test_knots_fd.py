"""Point (3D) contacts in every reference frame, and friction / CoP on an inclined surface.

Oracles and tolerances:

* central finite differences (ε = 1e-5, through Pinocchio's ``integrate``/``difference``) of
  the next state, the cost and the contact forces: ``Fx, Fu, Lx, Lu`` and ``dλ/dz`` within
  ``FD_TOL = 1e-7`` relative (measured: ≤ 1e-9; central differences are not exact);
* Crocoddyl 3.2.1 knots (``ContactModel3D/6D``, ``ImpulseModel3D``, ``FrictionCone(R, μ, nf,
  inner)``, ``CoPSupport(R, box)``): values and every derivative within ``TOL = 1e-8``
  relative (measured: ≤ 2e-13);
* synthetic wrenches with a known centre of pressure / force direction: exact up to rounding
  (1e-12).

Relative error of a quantity: ``max |a - b| / max(1, max |b|)``. The contacts use Baumgarte
gains with Kp and Kd both non-zero, with Kp references (the ``<contact>_ref`` parameters) a
little away from the soles.
"""

from __future__ import annotations

from rh5opt.knots import evaluate_knot

import numpy as np
import pytest

from rh5opt import load_robot
from rh5opt.knots import CoPResidual, FrictionConeResidual, cop_matrix, friction_cone_matrix

from .knot_checks import (central_differences, close, compare_with_crocoddyl, force_sensitivities,
                          knot_value_function, random_state)
from .peer_knots import contact_knot, surface_rotation

import crocoddyl  # the parity oracle: a test dependency (extra "test"), never skipped

TOL = 1e-8
FD_TOL = 1e-7
FD_EPS = 1e-5
N_PEER = 5
N_FD = 3
REFERENCES = ("local", "world", "local_world_aligned")
GAINS = (25.0, 10.0)
R_SURFACE = surface_rotation(20.0, 10.0)  # 20° about x, then 10° about y


@pytest.fixture(scope="module")
def robot():
    return load_robot("rh5", variant="fixed-arms")


def _check_finite_differences(robot, knot, params, seed):
    F = knot.functions()
    p = knot.parameter_vector(params)
    fun = knot_value_function(F, p)
    rng = np.random.default_rng(seed)
    for i in range(N_FD):
        x = random_state(robot, rng)
        u = rng.normal(scale=20.0, size=knot.nu)
        values, der = evaluate_knot(knot, x, u, p)
        Fz, Lz, dforces = central_differences(robot.model, fun, x, u, FD_EPS)
        close(der.Fx[0], Fz[:, :knot.ndx], f"sample {i}: Fx", FD_TOL)
        close(der.Lx[0], Lz[:knot.ndx], f"sample {i}: Lx", FD_TOL)
        if knot.nu:
            close(der.Fu[0], Fz[:, knot.ndx:], f"sample {i}: Fu", FD_TOL)
            close(der.Lu[0], Lz[knot.ndx:], f"sample {i}: Lu", FD_TOL)
        dlam = force_sensitivities(F, x, u, p, values.a, values.forces)
        close(dlam, dforces, f"sample {i}: dλ/dz", FD_TOL)


def _check_crocoddyl(robot, knot, params, seed):
    from rh5opt.peers.crocoddyl import action_model

    p = knot.parameter_vector(params)
    peer = action_model(knot, params)
    data = peer.createData()
    rng = np.random.default_rng(seed)
    for i in range(N_PEER):
        x = random_state(robot, rng)
        u = rng.normal(scale=20.0, size=knot.nu)
        values, der = evaluate_knot(knot, x, u, p)
        compare_with_crocoddyl(knot, values, der, peer, data, x, u, TOL, f"sample {i}")


# -- point contacts ------------------------------------------------------------------------
@pytest.mark.parametrize("reference", REFERENCES)
def test_point_contact_knot_matches_finite_differences(robot, reference):
    knot, params = contact_knot(robot, 3, reference, GAINS, surface=R_SURFACE, inner=True)
    assert all(c.dim == 3 and c.gains == GAINS for c in knot.contacts)
    assert {"lf_ref", "rf_ref"} <= set(knot.functions().params.slots)
    _check_finite_differences(robot, knot, params, seed=11)


@pytest.mark.parametrize("reference", REFERENCES)
def test_point_contact_knot_equals_crocoddyl(robot, reference):
    knot, params = contact_knot(robot, 3, reference, GAINS, surface=R_SURFACE, inner=True)
    _check_crocoddyl(robot, knot, params, seed=12)


@pytest.mark.parametrize("reference", REFERENCES)
def test_point_impulse_knot_equals_crocoddyl_and_finite_differences(robot, reference):
    knot, params = contact_knot(robot, 3, reference, kind="impulse", surface=R_SURFACE)
    _check_crocoddyl(robot, knot, params, seed=13)
    _check_finite_differences(robot, knot, params, seed=14)


def test_baumgarte_reference_changes_the_point_contact_forces(robot):
    """The Kp term is live: moving the ``lf_ref`` parameter changes the forces."""
    knot, params = contact_knot(robot, 3, "local_world_aligned", GAINS)
    rng = np.random.default_rng(15)
    x, u = random_state(robot, rng), rng.normal(scale=20.0, size=knot.nu)
    f0 = evaluate_knot(knot, x, u, knot.parameter_vector(params))[0].forces
    moved = dict(params, lf_ref=params["lf_ref"] + np.array([0.0, 0.0, 0.02]))
    f1 = evaluate_knot(knot, x, u, knot.parameter_vector(moved))[0].forces
    assert np.abs(f1 - f0).max() > 1.0


# -- surface contacts on an inclined sole ----------------------------------------------------
@pytest.mark.parametrize("reference", REFERENCES)
def test_inclined_surface_knot_equals_crocoddyl(robot, reference):
    knot, params = contact_knot(robot, 6, reference, GAINS, surface=R_SURFACE, inner=True)
    assert any(isinstance(c.residual, CoPResidual) for c in knot.costs)
    _check_crocoddyl(robot, knot, params, seed=21)


def test_inclined_surface_knot_matches_finite_differences(robot):
    knot, params = contact_knot(robot, 6, "local_world_aligned", GAINS, surface=R_SURFACE,
                                inner=True)
    _check_finite_differences(robot, knot, params, seed=22)


def test_inclined_surface_impulse_knot_equals_crocoddyl(robot):
    knot, params = contact_knot(robot, 6, "local_world_aligned", kind="impulse",
                                surface=R_SURFACE, inner=True)
    _check_crocoddyl(robot, knot, params, seed=23)


# -- the CoP rows on an inclined sole, with synthetic wrenches -------------------------------
def _point_force_wrench(R, point_2d, force_surface):
    """Wrench at the sole origin of a point force on the sole (both given in sole coordinates),
    expressed in the frame where the sole has rotation ``R``."""
    c = R @ np.array([point_2d[0], point_2d[1], 0.0])
    f = R @ np.asarray(force_surface, dtype=float)
    return np.concatenate([f, np.cross(c, f)])


def test_cop_rows_are_signed_edge_distances_times_normal_force():
    X, Y = 0.1, 0.04
    A = cop_matrix(X, Y, R_SURFACE)
    rng = np.random.default_rng(31)
    points = [(0.0, 0.0), (X, Y), (-X, 0.3 * Y), (0.5 * X, -Y), (1.2 * X, 0.0), (0.0, -1.5 * Y),
              (-1.01 * X, 1.01 * Y)] + [tuple(rng.uniform(-1.5, 1.5) * np.array([X, Y]))
                                         for _ in range(20)]
    for cx, cy in points:
        fn = rng.uniform(50.0, 500.0)
        force = np.array([rng.normal(scale=30.0), rng.normal(scale=30.0), fn])  # shear is irrelevant
        r = A @ _point_force_wrench(R_SURFACE, (cx, cy), force)
        expected = fn * np.array([X + cx, X - cx, Y + cy, Y - cy])  # rows (X, X, Y, Y)
        np.testing.assert_allclose(r, expected, rtol=0, atol=1e-12 * fn)
        inside = abs(cx) <= X and abs(cy) <= Y
        assert bool(np.all(r >= -1e-12 * fn)) == inside, (cx, cy)


def test_cop_matrix_equals_crocoddyl_cop_support():
    for R in (np.eye(3), R_SURFACE, surface_rotation(-35.0, 5.0)):
        for size in ((0.2, 0.08), (0.25, 0.12)):
            ours = cop_matrix(size[0] / 2, size[1] / 2, R)
            theirs = crocoddyl.CoPSupport(R, np.array(size)).A
            # Crocoddyl: A w ≤ 0 with rows (Y, Y, X, X); ours: A w ≥ 0 with rows (X, X, Y, Y)
            np.testing.assert_allclose(ours, -theirs[[2, 3, 1, 0]], rtol=0, atol=1e-15)
            res = CoPResidual("lf", size, R)
            np.testing.assert_array_equal(res.A, ours)


# -- the friction cone on an inclined surface -----------------------------------------------
@pytest.mark.parametrize("n_facets", [4, 6, 8])
@pytest.mark.parametrize("inner", [False, True])
def test_friction_cone_rows_on_synthetic_forces(n_facets, inner):
    mu = 0.7
    A, lb, ub = friction_cone_matrix(mu, n_facets, inner, R_SURFACE)
    mu_eff = mu * np.cos(np.pi / n_facets) if inner else mu
    theta = 2 * np.pi / n_facets
    normals = [theta * i + (0 if s > 0 else np.pi) for i in range(n_facets // 2) for s in (1, -1)]
    rng = np.random.default_rng(32)
    for _ in range(30):
        fn, rho, phi = rng.uniform(10, 300), rng.uniform(0, 1.2 * mu), rng.uniform(0, 2 * np.pi)
        f_surface = np.array([rho * fn * np.cos(phi), rho * fn * np.sin(phi), fn])
        r = A @ (R_SURFACE @ f_surface)
        expected = [rho * fn * np.cos(phi - a) - mu_eff * fn for a in normals] + [fn]
        np.testing.assert_allclose(r, expected, rtol=0, atol=1e-12 * fn)
    # Forces on the true cone (|f_t| = μ f_n): towards a polygon vertex the facets give
    # μ cos(θ/2) - μ', towards a facet normal μ - μ'. With inner=True the vertices lie on the
    # cone (0) and the facet normals outside the polygon (> 0); with inner=False the facets
    # touch the cone (0) and the vertices lie outside it (< 0 inside the polygon).
    for k in range(n_facets):
        for angle, expected in ((theta * k + theta / 2, mu * np.cos(theta / 2) - mu_eff),
                                (theta * k, mu - mu_eff)):
            r = A @ (R_SURFACE @ np.array([mu * np.cos(angle), mu * np.sin(angle), 1.0]))
            assert np.max(r[:-1]) == pytest.approx(expected, abs=1e-12)
    assert np.all(lb[:-1] == -np.inf) and np.all(ub[:-1] == 0) and lb[-1] == 0 and ub[-1] == np.inf


@pytest.mark.parametrize("n_facets", [4, 6, 8])
@pytest.mark.parametrize("inner", [False, True])
def test_friction_cone_equals_crocoddyl(n_facets, inner):
    for R in (np.eye(3), R_SURFACE):
        A, lb, ub = friction_cone_matrix(0.6, n_facets, inner, R)
        cone = crocoddyl.FrictionCone(R, 0.6, n_facets, inner, 0.0, np.inf)
        np.testing.assert_allclose(A, cone.A, rtol=0, atol=1e-15)
        np.testing.assert_array_equal(lb, cone.lb)
        np.testing.assert_array_equal(ub, cone.ub)
        res = FrictionConeResidual("lf", 0.6, n_facets, inner, R)
        np.testing.assert_array_equal(res.A, A)
