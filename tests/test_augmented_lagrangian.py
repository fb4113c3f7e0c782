"""The augmented-Lagrangian solver on a problem with a known answer: a constrained LQ.

A time-varying linear-quadratic problem (written here against the solver protocols only)
with linear inequalities ``G_k z_k ≤ g_k`` on states and controls. It is a convex QP, so a
point that satisfies its KKT conditions is the optimum. Oracle: the equality-constrained QP
of the active set the solver found (dynamics + active rows), solved here with one dense
KKT system in numpy; the solver's trajectory equals its solution to 1e-7, the solver's
multipliers (``scale · λ``) equal its multipliers to 1e-5 relative and are ≥ 0, the inactive
rows hold strictly — i.e. the solver's point is the QP's optimum. Also: with the penalties
capped at their initial value the multiplier updates alone reach that optimum (1e-7);
infeasible constraints (``u ≤ -1`` and ``u ≥ 1``) are reported as such, with the stall of
the residual while its penalty grew 1e3-fold as evidence, and as "stopped" (not infeasible) when the outer limit comes
first; bad settings raise.
"""

from __future__ import annotations

import numpy as np
import pytest

from rh5opt.solvers import (DDP, AugmentedLagrangian, ConstrainedKnotProblem, ConstraintBlock,
                            KnotDerivatives)
from rh5opt.solvers.augmented_lagrangian import SCHEDULES


class ConstrainedLQ:
    """``x⁺ = A x + B u + c``, cost ``½ zᵀHz + hᵀz`` (terminal ``½ xᵀH x + hᵀx``) plus, per
    running knot, the shifted penalty ``½ Σ ρ max(G z − g + s, 0)²`` of ``G z ≤ g``."""

    def __init__(self, T=10, nx=4, nu=2, seed=0, infeasible=False):
        rng = np.random.default_rng(seed)
        self.T, self.nx, self.ndx, self.nus = T, nx, nx, [nu] * T
        self.u_lb = self.u_ub = None
        self.x0 = rng.standard_normal(nx)
        self.x0[0] = -abs(self.x0[0])          # the initial state meets x_0 ≤ 0.2
        self.A = [np.eye(nx) + 0.1 * rng.standard_normal((nx, nx)) for _ in range(T)]
        self.B = [rng.standard_normal((nx, nu)) for _ in range(T)]
        self.c = [0.1 * rng.standard_normal(nx) for _ in range(T)]
        self.H, self.h = [], []
        for n in self.nus + [0]:
            M = rng.standard_normal((nx + n, nx + n))
            self.H.append(M @ M.T / (nx + n) + 0.5 * np.eye(nx + n))
            self.h.append(2.0 * rng.standard_normal(nx + n))
        # |u_i| ≤ 0.4 and x_0 ≤ 0.2 at every running knot (z = (x, u))
        G = np.zeros((2 * nu + 1, nx + nu))
        G[:nu, nx:] = np.eye(nu)
        G[nu:2 * nu, nx:] = -np.eye(nu)
        G[2 * nu, 0] = 1.0
        g = np.concatenate([np.full(2 * nu, 0.4), [0.2]])
        if infeasible:   # u_0 ≤ -1 and -u_0 ≤ -1
            G = np.zeros((2, nx + nu))
            G[0, nx], G[1, nx] = 1.0, -1.0
            g = np.array([-1.0, -1.0])
        self.G, self.g = G, g
        self.constraint_blocks = [ConstraintBlock(k, "box", len(g), 1.0, 10.0) for k in range(T)]
        self.shift = [np.zeros(len(g)) for _ in range(T)]
        self.rho = [np.full(len(g), 10.0) for _ in range(T)]

    # state manifold: R^nx
    def integrate(self, x, dx):
        return x + dx

    def difference(self, x0, x1):
        return x1 - x0

    def _knot(self, k, x, u):
        if k == self.T:
            return None, 0.5 * x @ self.H[k] @ x + self.h[k] @ x, self.h[k] + self.H[k] @ x, self.H[k]
        z = np.concatenate([x, u])
        e = self.G @ z - self.g + self.shift[k]
        active = e >= 0
        cost = 0.5 * z @ self.H[k] @ z + self.h[k] @ z + 0.5 * np.sum(self.rho[k] * np.maximum(e, 0) ** 2)
        grad = self.H[k] @ z + self.h[k] + self.G.T @ (self.rho[k] * np.maximum(e, 0))
        hess = self.H[k] + self.G.T @ np.diag(self.rho[k] * active) @ self.G
        return self.A[k] @ x + self.B[k] @ u + self.c[k], cost, grad, hess

    def calc_knot(self, k, x, u):
        xn, cost, _, _ = self._knot(k, x, u)
        return xn, cost

    def calc_all(self, xs, us):
        out = [self._knot(k, xs[k], us[k]) for k in range(self.T)]
        costs = [o[1] for o in out] + [self._knot(self.T, xs[self.T], None)[1]]
        return [o[0] for o in out], np.array(costs)

    def calc_diff_all(self, xs, us):
        out = [self._knot(k, xs[k], us[k] if k < self.T else None) for k in range(self.T + 1)]
        return KnotDerivatives(xnext=[o[0] for o in out[:-1]], cost=np.array([o[1] for o in out]),
                               Fz=[np.hstack([self.A[k], self.B[k]]) for k in range(self.T)],
                               Lz=[o[2] for o in out], Lzz=[o[3] for o in out])

    def constraint_values(self, xs, us):
        return [self.G @ np.concatenate([xs[k], us[k]]) - self.g for k in range(self.T)]

    def set_constraint_parameters(self, shifts, rhos):
        self.shift = [np.array(s, dtype=float) for s in shifts]
        self.rho = [np.array(r, dtype=float) for r in rhos]


def active_set_qp(p: ConstrainedLQ, active: list[np.ndarray]):
    """The QP with the dynamics and the ``active`` rows as equalities, solved exactly:
    returns ``(xs, us, μ_dynamics, μ_active)`` (one KKT solve over w = (x_0..x_T, u_0..u_{T-1}))."""
    T, nx, nu = p.T, p.nx, p.nus[0]
    n = (T + 1) * nx + T * nu
    xi = lambda k: slice(k * nx, (k + 1) * nx)                       # noqa: E731
    ui = lambda k: slice((T + 1) * nx + k * nu, (T + 1) * nx + (k + 1) * nu)  # noqa: E731
    Hw, hw = np.zeros((n, n)), np.zeros(n)
    for k in range(T):
        idx = np.r_[np.arange(n)[xi(k)], np.arange(n)[ui(k)]]
        Hw[np.ix_(idx, idx)] += p.H[k]
        hw[idx] += p.h[k]
    Hw[xi(T), xi(T)] += p.H[T]
    hw[xi(T)] += p.h[T]
    rows, rhs = [], []
    first = np.zeros((nx, n))
    first[:, xi(0)] = np.eye(nx)
    rows.append(first)
    rhs.append(p.x0)
    for k in range(T):
        E = np.zeros((nx, n))
        E[:, xi(k + 1)] = np.eye(nx)
        E[:, xi(k)] = -p.A[k]
        E[:, ui(k)] = -p.B[k]
        rows.append(E)
        rhs.append(p.c[k])
    n_eq = len(rows) * nx
    for k, act in enumerate(active):
        for i in np.flatnonzero(act):
            r = np.zeros((1, n))
            r[0, xi(k)] = p.G[i, :nx]
            r[0, ui(k)] = p.G[i, nx:]
            rows.append(r)
            rhs.append(p.g[i:i + 1])
    C, d = np.vstack(rows), np.concatenate(rhs)
    K = np.block([[Hw, C.T], [C, np.zeros((C.shape[0], C.shape[0]))]])
    sol = np.linalg.solve(K, np.concatenate([-hw, d]))
    w, mu = sol[:n], sol[n:]
    return ([w[xi(k)] for k in range(T + 1)], [w[ui(k)] for k in range(T)], mu[:n_eq], mu[n_eq:])


@pytest.mark.parametrize("schedule", SCHEDULES)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_solution_is_the_kkt_point_of_the_constrained_qp(seed, schedule):
    p = ConstrainedLQ(seed=seed)
    assert isinstance(p, ConstrainedKnotProblem)
    r = AugmentedLagrangian(p, inner=DDP, th_stop=1e-14, th_viol=1e-9,
                            schedule=schedule).solve(max_iter=400)
    assert r.converged, r.message
    c = p.constraint_values(r.xs, r.us)
    mu = [b.scale * lam for b, lam in zip(p.constraint_blocks, r.multipliers)]
    active = [m > 0 for m in mu]
    assert sum(a.sum() for a in active) >= 3            # the constraints matter here
    xs, us, _, mu_active = active_set_qp(p, active)
    for k in range(p.T + 1):
        assert np.allclose(r.xs[k], xs[k], atol=1e-7)
    for k in range(p.T):
        assert np.allclose(r.us[k], us[k], atol=1e-7)
    expected = np.concatenate([m[a] for m, a in zip(mu, active)])
    assert np.allclose(mu_active, expected, rtol=1e-5, atol=1e-7)
    assert np.all(mu_active > 0)                         # dual feasible: it is the optimum
    assert max(np.max(cb[~a], initial=-np.inf) for cb, a in zip(c, active)) < 0
    assert r.max_violation <= 1e-9


def test_constraints_that_contradict_each_other_are_infeasible():
    p = ConstrainedLQ(infeasible=True)
    r = AugmentedLagrangian(p, inner=DDP, th_stop=1e-12).solve(max_iter=400)
    assert r.status == "infeasible" and not r.converged
    # u_0 = 0 is the least violation; at the final penalty (≥ 1e4) the iterate is O(1/ρ) off it
    assert r.max_violation == pytest.approx(1.0, rel=1e-4)
    assert r.outer[-1].rho_max >= 1e3 * 10.0      # the penalties grew 1e3-fold in vain


@pytest.mark.parametrize("schedule", SCHEDULES)
@pytest.mark.parametrize("seed", [0, 1])
def test_penalties_at_their_cap_still_converge_by_the_multipliers(seed, schedule):
    """The penalty cap at the initial penalty (ρ = 10 throughout): BCL's multiplier updates
    alone reach the constrained optimum (the earlier schedule called any violated row at
    the cap "infeasible" after the first solve); same optimum as without a cap, to 1e-7."""
    free = AugmentedLagrangian(ConstrainedLQ(seed=seed), inner=DDP, th_stop=1e-14,
                               th_viol=1e-9).solve(max_iter=800)
    r = AugmentedLagrangian(ConstrainedLQ(seed=seed), inner=DDP, th_stop=1e-14, th_viol=1e-9,
                            rho_max=10.0, max_outer=200, schedule=schedule).solve(max_iter=2000)
    assert r.converged, r.message
    assert r.max_violation <= 1e-9 and r.evidence == ""
    assert max(float(np.max(rho)) for rho in r.penalties) == 10.0
    assert all(o.update in ("multipliers", "polish", "none") for o in r.outer)
    for a, b in zip(r.xs, free.xs):
        assert np.allclose(a, b, atol=1e-7)


@pytest.mark.parametrize("schedule", SCHEDULES)
def test_infeasible_only_with_the_evidence_and_stopped_otherwise(schedule):
    r = AugmentedLagrangian(ConstrainedLQ(infeasible=True), inner=DDP, th_stop=1e-12,
                            schedule=schedule).solve(max_iter=400)
    assert r.status == "infeasible"
    assert "stalled over 3 outer iterations" in r.evidence and r.evidence in r.message
    assert "box, knot" in r.evidence                          # it names the row
    stalled = r.outer[-4:]                                    # the window of the evidence
    assert stalled[-1].primal_residual > 0.5 * stalled[0].primal_residual
    assert stalled[-1].rho_max >= 1e3 * stalled[0].rho_max or stalled[-1].rho_max == 1e9
    # the same problem stopped early by its outer limit: no evidence, so not "infeasible"
    s = AugmentedLagrangian(ConstrainedLQ(infeasible=True), inner=DDP, th_stop=1e-12,
                            max_outer=3, schedule=schedule).solve(max_iter=400)
    assert s.status == "stopped" and not s.converged and s.evidence == ""
    assert f"violation reached {s.max_violation:.3e}" in s.message and s.max_violation > 1.0


def test_bad_settings_raise():
    p = ConstrainedLQ()
    with pytest.raises(ValueError, match="rho_factor"):
        AugmentedLagrangian(p, rho_factor=1.0)
    with pytest.raises(ValueError, match="th_viol"):
        AugmentedLagrangian(p, th_viol=0.0)
    with pytest.raises(ValueError, match="schedule"):
        AugmentedLagrangian(p, schedule="newton")
    with pytest.raises(ValueError, match="lacks constraint_blocks"):
        AugmentedLagrangian(object())
