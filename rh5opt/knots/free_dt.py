"""Running knots whose time step is an input: the knots of a phase with a free duration.

A phase whose ``dt`` is a decision variable (``dt = { min = ..., max = ... }`` in a case)
gets knots of :class:`FreeDtKnotModel`: the same dynamics, costs and symplectic-Euler
integrator as :class:`~rh5opt.knots.KnotModel`, but the time step is the knot parameter
``time_step`` (:data:`TIME_STEP`, one number) instead of a constant folded into the code:

* ``v⁺ = v + a dt``, ``q⁺ = q ⊕ (v + a dt) dt``, cost ``dt · Σ wᵢ aᵢ(rᵢ)``;
* the swing and CoM references are knot parameters set from the knot's index in its
  phase (phase progress ``(k+1)/n``, :func:`rh5opt.phases.swing_reference`), so they do not
  depend on absolute time and need no derivative in ``dt``;
* the sensitivities of a knot with respect to its time step, at a solved point
  (:func:`time_step_sensitivities`, from the outputs the compiled ``calc`` and ``diff``
  already give, so nothing else is compiled):

      ∂v⁺/∂dt = a,   ∂q⁺/∂dt = J_int · (v + 2 a dt)   (in the tangent space at ``q⁺``;
      J_int = ∂(q ⊕ w)/∂w at w = (v + a dt) dt, the ``Jv_int`` block),
      ∂l/∂dt = Σ wᵢ aᵢ(rᵢ)                              (the knot's unscaled cost terms),

  since ``a`` and the contact forces do not depend on ``dt`` (the Baumgarte gains are
  constants).

The structure's ``dt`` field is its *nominal* time step (the phase's initial one): the key
of its compiled code (:mod:`rh5opt.knots.compiled`) and nothing else. The value in use is
each knot's ``time_step`` parameter; the solvers' derivative assembly reads the time step of
:class:`~rh5opt.knots.KnotFunctions` (``F.dt``), which :meth:`FreeDtKnotModel.functions_at`
sets from the knots' parameters (all knots of one structure share one time step: the
builder makes one structure per tied group of phases).

The knot is marked in its description (what the compile cache keys) by its dynamics,
:class:`FreeDtContactDynamics` (a :class:`~rh5opt.knots.ContactDynamics` that behaves the
same): its key differs from a fixed-dt knot's and hashes this module's source, while every
fixed-dt structure keeps its code, key and bits (this module is imported by none of them).

Measured on the tiny test robot (nv 12): building a free-dt structure's functions takes
the time of the fixed one (the same expressions with one more symbol).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import casadi as ca
import numpy as np

from rh5opt.knots.context import KnotContext
from rh5opt.knots.dynamics import ContactDynamics
from rh5opt.knots.knot import (BLOCKS, KnotFunctions, KnotModel, KnotNLPFunctions, gauss_newton_terms,
                               weighted_residuals)
from rh5opt.symbolic.liegroup import d_integrate, integrate

#: The knot parameter that holds the time step (s) of a free-dt knot.
TIME_STEP = "time_step"


class FreeDtContactDynamics(ContactDynamics):
    """:class:`ContactDynamics` of a knot whose time step is a parameter (a marker: the
    dynamics are the same; see the module docstring)."""

    time_step_parameter = TIME_STEP

    @classmethod
    def of(cls, dynamics: ContactDynamics) -> FreeDtContactDynamics:
        if isinstance(dynamics, cls):
            return dynamics
        return cls(list(dynamics.contacts), dynamics.nu)


@dataclass
class FreeDtKnotModel(KnotModel):
    """A running knot whose time step is the parameter :data:`TIME_STEP` (see the module
    docstring); ``dt`` is the nominal step (the compile key's)."""

    #: Read by the builder and the compiled problem (``getattr(s, "free_dt", False)``).
    free_dt = True

    def __post_init__(self):
        if self.kind != "running":
            raise ValueError(f"a free time step is for running knots, not {self.kind} knots "
                             "(an impulse has no duration)")
        if self.integrator != "euler":
            raise ValueError("a free time step is implemented for symplectic-Euler knots only")
        if isinstance(self.dynamics, ContactDynamics):
            self.dynamics = FreeDtContactDynamics.of(self.dynamics)
        super().__post_init__()

    def functions_at(self, functions: KnotFunctions, params: np.ndarray) -> KnotFunctions:
        """``functions`` with ``dt`` the time step of the knots whose parameter rows are
        ``params`` (one structure: one time step; ValueError if the rows disagree)."""
        start, _ = functions.params.slots[TIME_STEP]
        steps = np.asarray(params, dtype=float).reshape(-1, functions.params.size)[:, start]
        if steps.size == 0:
            return functions
        if not np.all(steps == steps[0]):
            raise ValueError(f"the knots of one free-dt structure must share their time step, "
                             f"got {sorted(set(steps.tolist()))}")
        if not (np.isfinite(steps[0]) and steps[0] > 0):
            raise ValueError(f"time step must be finite and > 0, not {steps[0]}")
        return dataclasses.replace(functions, dt=float(steps[0]))

    def _build(self) -> KnotFunctions:
        # KnotModel._build with the time step a parameter (tests/test_free_dt.py holds the
        # two equal at the same dt, to 1e-12)
        model, nv = self.model, self.model.nv
        ctx = KnotContext(model, self.nu)
        dt = ctx.param(TIME_STEP, 1)
        z = ca.vertcat(ctx.dq, ctx.v, ctx.u)
        contacts = self.contacts
        solution = self.dynamics.solve(ctx)
        force_syms = self.dynamics.force_symbols(ctx)
        d = ca.vertcat(ctx.a, *force_syms)
        ext = ca.vertcat(z, d)
        terms, g_ext, H_ext = gauss_newton_terms(ctx, self.costs, self.kind, ext)
        terms_v = ca.vertcat(*terms) if terms else ca.SX(0, 1)
        cost_value = dt * ca.sum1(terms_v) if terms else ca.SX(0)
        nz = z.shape[0]
        blocks: dict[str, ca.SX] = {}
        dr, M, motions = self.dynamics.residual_jacobian(ctx)
        M, J = self.dynamics.kkt_blocks(ctx, M, motions)
        blocks["M"] = M
        if J is not None:
            blocks["J"] = J
        blocks["dr"] = dr
        dxq = (ctx.v + ctx.a * dt) * dt
        blocks["Jq_int"] = d_integrate(model, ctx.q0, dxq, "q")
        blocks["Jv_int"] = d_integrate(model, ctx.q0, dxq, "v")
        blocks["g_z"] = g_ext[:nz]
        blocks["H_zz"] = H_ext[:nz, :nz]
        for name, block in (("g_d", g_ext[nz:]), ("H_zd", H_ext[:nz, nz:]),
                            ("H_dd", H_ext[nz:, nz:])):
            if block.nnz():
                blocks[name] = block
        dyn_values = [solution.a] + [solution.forces[c.name] for c in contacts]
        forces = ca.vertcat(*dyn_values[1:]) if contacts else ca.SX(0, 1)
        dxq = (ctx.v + solution.a * dt) * dt
        xnext = ca.vertcat(integrate(model, ctx.q0, dxq), ctx.v + solution.a * dt)
        value_from = ca.vertcat(ctx.dq, d)
        value_to = ca.vertcat(ca.SX.zeros(nv), *dyn_values)
        calc_out = ca.substitute([xnext, cost_value, terms_v, forces, solution.a],
                                 [value_from], [value_to])
        calc_out = [ca.densify(o) for o in calc_out]
        block_names = tuple(b for b in BLOCKS if b in blocks)
        diff_out = ca.substitute([blocks[b] for b in block_names], [ctx.dq], [ca.SX.zeros(nv)])
        diff_out = [ca.densify(o) for o in diff_out]
        opts = {"cse": True}
        calc = ca.Function("running_calc", [ctx.x, ctx.u, ctx.p], calc_out,
                           ["x", "u", "p"], ["xnext", "cost", "costs", "forces", "a"], opts)
        diff = ca.Function("running_diff", [ctx.x, ctx.u, ctx.p, d], diff_out,
                           ["x", "u", "p", "d"], list(block_names), opts)
        return KnotFunctions(calc, diff, block_names, [c.name for c in self.costs],
                             [c.name for c in contacts], [c.dim for c in contacts], ctx.params,
                             self.kind, nv, self.nu, self.dt)

    def nlp_functions(self) -> KnotNLPFunctions:
        """:meth:`KnotModel.nlp_functions` with the time step the parameter :data:`TIME_STEP`
        (``scale`` is then the nominal step; the ``cost`` function applies the parameter)."""
        model, nv = self.model, self.model.nv
        ctx = KnotContext(model, self.nu)
        dt = ctx.param(TIME_STEP, 1)
        dyn_r = self.dynamics.residual(ctx)
        force_syms = self.dynamics.force_symbols(ctx)
        d = ca.vertcat(ctx.a, *force_syms)
        residuals, terms = weighted_residuals(ctx, self.costs, self.kind)
        dxq = (ctx.v + ctx.a * dt) * dt
        xnext = ca.vertcat(integrate(model, ctx.q0, dxq), ctx.v + ctx.a * dt)
        at0 = lambda e: ca.substitute(e, ctx.dq, ca.SX.zeros(nv))  # noqa: E731
        ins, names = [ctx.x, ctx.u, ctx.p, d], ["x", "u", "p", "d"]
        opts = {"cse": True}
        return KnotNLPFunctions(
            dynamics=ca.Function("running_dynamics", ins, [at0(dyn_r)], names, ["r"], opts),
            next_state=ca.Function("running_next", ins, [xnext], names, ["xnext"], opts),
            residuals=[ca.Function(f"running_r{i}", ins, [at0(r)], names, ["r"], opts)
                       for i, r in enumerate(residuals)],
            costs=list(self.costs),
            cost=ca.Function("running_cost", ins, [dt * at0(ca.sum1(ca.vertcat(*terms)))
                                                   if terms else ca.SX(0)], names, ["cost"], opts),
            scale=self.dt,
            nd=d.shape[0],
        )


def time_step_sensitivities(F: KnotFunctions, x, u, p) -> tuple[np.ndarray, float]:
    """``(∂x⁺/∂dt, ∂l/∂dt)`` of one free-dt knot at ``(x, u, p)`` (the dynamics solved):
    the first in the tangent space at ``x⁺`` (``2 nv``), see the module docstring. ``F``:
    the structure's (compiled or symbolic) functions; its time step is read from ``p``."""
    nv = F.nv
    p = np.asarray(p, dtype=float).ravel()
    dt = float(p[F.params.slots[TIME_STEP][0]])
    x = np.asarray(x, dtype=float).ravel()
    out = F.calc(x, u, p)
    costs, forces, a = (np.asarray(out[i], dtype=float).ravel() for i in (2, 3, 4))
    blocks = dict(zip(F.blocks, F.diff(x, u, p, np.concatenate([a, forces]))))
    Jv = np.asarray(blocks["Jv_int"], dtype=float)
    v = x[x.size - nv:]
    return np.concatenate([Jv @ (v + 2.0 * a * dt), a]), float(costs.sum())
