"""Running knots integrated with the classic four-stage Runge-Kutta method (RK4).

The step follows Crocoddyl's ``IntegratedActionModelRK`` (``RKType.four``) on the state
manifold, with the control held constant over the step. With ``x ⊕ δx = (q ⊕ δq, v + δv)``,
stage states ``yᵢ``, stage derivatives ``kᵢ = (vᵢ, aᵢ)`` (``aᵢ`` from the contact dynamics at
``(yᵢ, u)``) and stage costs ``lᵢ = Σ wⱼ aⱼ(rⱼ)`` at ``(yᵢ, u)``:

    y₀ = x,   yᵢ = x ⊕ (cᵢ dt kᵢ₋₁)   with c = (0, ½, ½, 1),
    x⁺ = x ⊕ Δx,   Δx = dt/6 (k₀ + 2k₁ + 2k₂ + k₃),
    cost = dt/6 (l₀ + 2l₁ + 2l₂ + l₃).

Derivatives over ``z = (δx, u)`` chain the stage sensitivities instead of differentiating a
symbolic KKT solve: each stage's ``d(a, λ)/d(δyᵢ, u)`` and the gradient / Gauss-Newton
Hessian of ``lᵢ`` come from the implicit-function theorem exactly as for Euler knots
(:func:`rh5opt.knots.derivatives.stage_derivatives` on the knot's
:meth:`~rh5opt.knots.knot.KnotModel.stage_functions`), and with the Jacobians ``J₁, J₂`` of
``integrate`` with respect to its point and its increment (``d_integrate``):

    Yᵢ = dyᵢ/dz = J₁(x, cᵢ dt kᵢ₋₁) [I 0] + J₂(x, cᵢ dt kᵢ₋₁) cᵢ dt Kᵢ₋₁,    Y₀ = [I 0],
    Kᵢ = dkᵢ/dz = [dvᵢ/dz;  (daᵢ/d(δyᵢ, u)) Tᵢ],    Tᵢ = [Yᵢ; 0 I],
    [Fx Fu] = J₁(x, Δx) [I 0] + J₂(x, Δx) dt/6 (K₀ + 2K₁ + 2K₂ + K₃),
    Lz = dt/6 Σ βᵢ Tᵢᵀ ∇lᵢ,    Lzz = dt/6 Σ βᵢ Tᵢᵀ ∇²lᵢ Tᵢ    (β = 1, 2, 2, 1),

where ``Lzz`` is Gauss-Newton in the stages' (second derivatives of ``yᵢ`` dropped), as
Crocoddyl forms it. ``Fx, Fu, Lx, Lu`` are exact.

One difference from Crocoddyl 3.2.1: in stage 1 it takes ``dq₁/dv`` as ``dt/2 · I`` when it
forms ``dk₁/dv``, leaving out the free-flyer block of ``J₂(x, dt/2 k₀)`` (the exact value is
``dt/2 · J₂``, which differs from ``dt/2 · I`` in proportion to the base velocity). That
changes its ``Fx``, ``Lx``, ``Lxx``, ``Lxu`` (by up to 3e-6 relative on the RH5 double-support
knot, 2e-8 in flight), so that they no longer match finite differences. ``match_crocoddyl=True`` reproduces this shortcut so that the two
libraries can be compared entry for entry; the default is the exact derivative.

The chaining is numeric (numpy, one knot at a time): RK4 knots are not part of the shipped
cases, and this path has no compiled, batched counterpart.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rh5opt.symbolic.liegroup import d_integrate, integrate
from rh5opt.knots.derivatives import Derivatives, KnotValues, check_inputs, stage_derivatives
from rh5opt.knots.knot import KnotModel

#: Stage nodes ``cᵢ`` and quadrature weights ``βᵢ`` (the weights sum to 6).
NODES = (0.0, 0.5, 0.5, 1.0)
WEIGHTS = (1.0, 2.0, 2.0, 1.0)


@dataclass
class Stage:
    """One Runge-Kutta stage: its state, increment from ``x``, and dynamics/cost values."""

    y: np.ndarray          # stage state (nq + nv)
    dx: np.ndarray         # cᵢ dt kᵢ₋₁: the tangent increment with yᵢ = x ⊕ dx (2nv)
    a: np.ndarray          # accelerations at (yᵢ, u)
    forces: np.ndarray     # contact forces at (yᵢ, u)
    costs: np.ndarray      # weighted cost terms wⱼ aⱼ(rⱼ) at (yᵢ, u), without dt

    @property
    def k(self) -> np.ndarray:
        """The stage derivative ``kᵢ = (vᵢ, aᵢ)``."""
        nv = self.a.size
        return np.concatenate([self.y[-nv:], self.a])


@dataclass
class RK4Data:
    """The result of :func:`calc`: inputs, stages and the knot's values.

    ``values.costs`` holds each term averaged over the stages with the RK weights,
    ``Σ βᵢ/6 · wⱼ aⱼ(rⱼ(yᵢ))``, so that ``values.cost = dt · Σ values.costs`` as on Euler
    knots; ``values.forces`` and ``values.a`` are those of stage 0 (at ``x``), as in
    Crocoddyl's ``data.differential[0]``.
    """

    x: np.ndarray
    u: np.ndarray
    p: np.ndarray
    stages: list[Stage]
    dx: np.ndarray
    values: KnotValues


def _split(model, x):
    return x[:model.nq], x[model.nq:]


def state_integrate(model, x: np.ndarray, dx: np.ndarray) -> np.ndarray:
    """``x ⊕ dx = (q ⊕ dx_q, v + dx_v)`` (Crocoddyl's ``StateMultibody.integrate``)."""
    q, v = _split(model, x)
    nv = model.nv
    return np.concatenate([integrate(model, q, dx[:nv]), v + dx[nv:]])


def state_integrate_jacobians(model, x: np.ndarray, dx: np.ndarray):
    """``(J₁, J₂)``: Jacobians of ``x ⊕ dx`` with respect to ``x`` and ``dx`` (2nv × 2nv)."""
    q = x[:model.nq]
    nv = model.nv
    J1, J2 = np.eye(2 * nv), np.eye(2 * nv)
    J1[:nv, :nv] = d_integrate(model, q, dx[:nv], "q")
    J2[:nv, :nv] = d_integrate(model, q, dx[:nv], "v")
    return J1, J2


def _require_rk4(knot: KnotModel) -> None:
    if knot.kind != "running" or knot.integrator != "rk4":
        raise ValueError(f"rh5opt.knots.rk4 evaluates running knots with integrator='rk4', not "
                         f"a {knot.kind} knot with integrator {knot.integrator!r}")


def calc(knot: KnotModel, x, u, p) -> RK4Data:
    """Next state and cost of an RK4 knot at ``(x, u, p)``, with the stages for :func:`calc_diff`."""
    _require_rk4(knot)
    F = knot.stage_functions()
    x, u, p = check_inputs(F, x, u, p)
    model, dt = knot.model, knot.dt
    ndx = 2 * model.nv
    stages: list[Stage] = []
    for c in NODES:
        inc = np.zeros(ndx) if not stages else c * dt * stages[-1].k
        y = x if not stages else state_integrate(model, x, inc)
        out = F.calc(y, u, p)
        terms, forces, a = (np.asarray(o, dtype=float).ravel() for o in out[2:5])
        stages.append(Stage(y, inc, a, forces, terms))
    dx = dt / 6.0 * sum(b * s.k for b, s in zip(WEIGHTS, stages))
    costs = sum(b / 6.0 * s.costs for b, s in zip(WEIGHTS, stages))
    costs = np.asarray(costs, dtype=float).reshape(-1)
    values = KnotValues(state_integrate(model, x, dx), float(dt * costs.sum()), costs,
                        stages[0].forces, stages[0].a)
    return RK4Data(x, u, p, stages, dx, values)


def calc_diff(knot: KnotModel, data: RK4Data, match_crocoddyl: bool = False) -> Derivatives:
    """Tangent-space ``Fx, Fu, Lx, Lu`` and Gauss-Newton ``Lxx, Lxu, Luu`` of an RK4 knot.

    ``data`` is the result of :func:`calc` at the point. ``match_crocoddyl`` reproduces
    Crocoddyl 3.2.1's stage-1 shortcut (see the module docstring) instead of the exact
    derivative.
    """
    _require_rk4(knot)
    F = knot.stage_functions()
    model, dt = knot.model, knot.dt
    nv, nu = model.nv, knot.nu
    ndx, nz = 2 * nv, 2 * nv + nu
    x, u, p = data.x, data.u, data.p
    unit_x = np.eye(ndx, nz)                       # d(δx)/dz = [I 0]
    unit_u = np.zeros((nu, nz))
    unit_u[:, ndx:] = np.eye(nu)                   # du/dz = [0 I]
    K_sum = np.zeros((ndx, nz))
    Lz = np.zeros(nz)
    Lzz = np.zeros((nz, nz))
    K_prev = None
    for i, (c, b, s) in enumerate(zip(NODES, WEIGHTS, data.stages)):
        d = np.concatenate([s.a, s.forces])
        blocks = {name: np.asarray(v, dtype=float)[None]
                  for name, v in zip(F.blocks, F.diff(s.y, u, p, d))}
        D, lz, lzz = (arr[0] for arr in stage_derivatives(F, blocks))
        if K_prev is None:
            Y = unit_x
        else:
            J1, J2 = state_integrate_jacobians(model, x, s.dx)
            Y = J1 @ unit_x + c * dt * (J2 @ K_prev)
        T = np.vstack([Y, unit_u])                 # d(δyᵢ, u)/dz
        T_dyn = T
        if match_crocoddyl and i == 1:
            T_dyn = T.copy()
            T_dyn[:nv, nv:ndx] = c * dt * np.eye(nv)
        K = np.vstack([Y[nv:], D[:nv] @ T_dyn])    # dkᵢ/dz
        K_sum += b * K
        Lz += b * (T.T @ lz)
        Lzz += b * (T.T @ lzz @ T)
        K_prev = K
    J1, J2 = state_integrate_jacobians(model, x, data.dx)
    Fz = J1 @ unit_x + dt / 6.0 * (J2 @ K_sum)
    scale = dt / 6.0
    return Derivatives(Fz[None], scale * Lz[None], scale * Lzz[None])


def evaluate(knot: KnotModel, x, u, p, match_crocoddyl: bool = False
             ) -> tuple[KnotValues, Derivatives]:
    """Value and derivatives of one RK4 knot (as :func:`rh5opt.knots.derivatives.evaluate`)."""
    data = calc(knot, x, u, p)
    return data.values, calc_diff(knot, data, match_crocoddyl)
