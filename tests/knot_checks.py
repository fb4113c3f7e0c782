"""Shared checks for knot tests: error measure, random states, tangent-space finite differences,
and the comparison of one knot evaluation with a Crocoddyl action model."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pinocchio as pin

from rh5opt.knots.derivatives import stage_derivatives


def rel_err(a, b) -> float:
    """``max |a - b| / max(1, max |b|)``: the per-quantity relative error of the parity tests."""
    a, b = np.asarray(a, float), np.asarray(b, float).reshape(np.shape(a))
    return float(np.max(np.abs(a - b)) / max(1.0, np.max(np.abs(b)))) if a.size else 0.0


def close(a, b, what: str, tol: float) -> float:
    err = rel_err(a, b)
    assert err <= tol, f"{what}: relative error {err:.2e} > {tol:.0e}"
    return err


def random_state(robot, rng) -> np.ndarray:
    m = robot.model
    q = pin.integrate(m, robot.q0, rng.normal(scale=0.1, size=m.nv))
    return np.concatenate([q, rng.normal(scale=0.5, size=m.nv)])


def state_plus(m: pin.Model, x: np.ndarray, dx: np.ndarray) -> np.ndarray:
    return np.concatenate([pin.integrate(m, x[:m.nq], dx[:m.nv]), x[m.nq:] + dx[m.nv:]])


def state_minus(m: pin.Model, x0: np.ndarray, x1: np.ndarray) -> np.ndarray:
    """``x1 ⊖ x0`` in the tangent space at ``x0``."""
    return np.concatenate([pin.difference(m, x0[:m.nq], x1[:m.nq]), x1[m.nq:] - x0[m.nq:]])


def central_differences(m: pin.Model, fun: Callable, x: np.ndarray, u: np.ndarray,
                        eps: float = 1e-5):
    """Central differences over ``z = (δx, u)`` of ``fun(x, u) -> (xnext, cost, forces)``.

    ``x ⊕ ±ε eⱼ`` through Pinocchio (the oracle); both perturbed next states are differenced
    in the tangent space at the unperturbed one. Returns ``(Fz, Lz, dforces/dz)``.
    """
    ndx = 2 * m.nv
    nz = ndx + u.size
    xn0, _, f0 = fun(x, u)
    Fz, Lz, dF = np.zeros((ndx, nz)), np.zeros(nz), np.zeros((np.size(f0), nz))
    for j in range(nz):
        out = []
        for sign in (1.0, -1.0):
            dz = np.zeros(nz)
            dz[j] = sign * eps
            xn, cost, f = fun(state_plus(m, x, dz[:ndx]), u + dz[ndx:])
            out.append((state_minus(m, xn0, xn), cost, np.asarray(f, float).ravel()))
        Fz[:, j] = (out[0][0] - out[1][0]) / (2 * eps)
        Lz[j] = (out[0][1] - out[1][1]) / (2 * eps)
        dF[:, j] = (out[0][2] - out[1][2]) / (2 * eps)
    return Fz, Lz, dF


def knot_value_function(F, p) -> Callable:
    """``(x, u) -> (xnext, cost, forces)`` of a knot's (Euler or impulse) ``calc`` at ``p``."""
    def fun(x, u):
        out = F.calc(x, u, p)
        return (np.asarray(out[0], float).ravel(), float(out[1]), np.asarray(out[3], float).ravel())
    return fun


def force_sensitivities(F, x, u, p, a, forces) -> np.ndarray:
    """``dλ/dz`` of a knot from its ``diff`` blocks by the implicit-function theorem."""
    d = np.concatenate([a, forces])
    blocks = {name: np.asarray(b, dtype=float)[None] for name, b in zip(F.blocks, F.diff(x, u, p, d))}
    D, _, _ = stage_derivatives(F, blocks)
    return D[0, F.nv:, :]


def compare_with_crocoddyl(knot, values, der, peer, data, x, u, tol: float, what: str) -> dict:
    """Assert that one rh5opt knot evaluation equals Crocoddyl's; return the errors."""
    impulse = knot.kind == "impulse"
    peer.calc(data, x, u)
    peer.calcDiff(data, x, u)
    errs = {}
    pairs = [("xnext", values.xnext, data.xnext), ("cost", values.cost, data.cost),
             ("Fx", der.Fx[0], data.Fx), ("Lx", der.Lx[0], data.Lx), ("Lxx", der.Lxx[0], data.Lxx)]
    if not impulse:
        pairs += [("Fu", der.Fu[0], data.Fu), ("Lu", der.Lu[0], data.Lu),
                  ("Lxu", der.Lxu[0], data.Lxu), ("Luu", der.Luu[0], data.Luu)]
    if impulse:
        multibody = data.multibody.impulses.impulses
    else:
        differential = data.differential
        if not hasattr(differential, "multibody"):
            differential = differential[0]  # RK: stage 0 holds the forces at x
        multibody = differential.multibody.contacts.contacts
    F = knot.stage_functions() if knot.integrator != "euler" else knot.functions()
    k = 0
    for name, dim in zip(F.force_names, F.force_dims):
        f = multibody[name].f
        pairs.append((f"force {name}", values.forces[k:k + dim],
                      f.vector if dim == 6 else f.linear))
        k += dim
    if knot.integrator == "euler":  # per-term values (RK terms are stage averages: see test_rk4)
        costs = data.costs.costs if impulse else data.differential.costs.costs
        for i, cost in enumerate(knot.costs):
            pairs.append((f"cost {cost.name}", values.costs[i], cost.weight * costs[cost.name].cost))
    for name, a, b in pairs:
        errs[name] = close(a, b, f"{what}: {name}", tol)
    return errs
