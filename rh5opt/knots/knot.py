"""A knot of the discretized problem: dynamics + integrator + costs, as CasADi functions.

``KnotModel`` is the model (immutable description: structure, weights, bounds); the values
that differ between knots of one structure (references) are passed as a parameter vector, so
all such knots share one pair of compiled functions:

* ``calc(x, u, p) -> (xnext, cost, cost_terms, forces)``
* ``calc_diff(x, u, p) -> (xnext, cost, Fx, Fu, Lx, Lu, Lxx, Lxu, Luu, cost_terms, forces)``

with derivatives in the tangent space (``Fx`` is ``2nv × 2nv``), Gauss-Newton Hessians of the
costs, and the knot conventions of Crocoddyl (see ``shared/specs/thesis-cases.md``):

* running knot (symplectic Euler): ``v⁺ = v + a dt``, ``q⁺ = q ⊕ v⁺ dt``, cost ``dt · Σ``;
* impulse knot: ``q⁺ = q``, ``v⁺`` from the impact map, cost ``Σ`` (no dt);
* terminal knot: ``x`` alone, cost ``Σ``; residuals of controls or forces are zero there.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import pinocchio as pin

from ..symbolic.liegroup import d_integrate, integrate
from .context import KnotContext
from .costs import Cost
from .dynamics import ContactDynamics, ImpulseDynamics, Solved
from .residuals import StateResidual

KINDS = ("running", "impulse", "terminal")
INTEGRATORS = ("euler", "rk4")


@dataclass
class KnotFunctions:
    """The CasADi functions of one knot structure and how to read their outputs."""

    calc: ca.Function
    calc_diff: ca.Function
    cost_names: list[str]
    force_names: list[str]
    force_dims: list[int]
    params: object  # ParamLayout


@dataclass
class KnotModel:
    """Structure of a knot: which dynamics, which costs, which time step."""

    model: pin.Model
    dynamics: ContactDynamics | ImpulseDynamics | None
    costs: list[Cost]
    dt: float = 0.0
    kind: str = "running"
    integrator: str = "euler"
    nu: int = field(default=None)  # type: ignore[assignment]
    _functions: KnotFunctions | None = field(default=None, init=False, repr=False)

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"knot kind must be one of {KINDS}, not {self.kind!r}")
        if self.integrator not in INTEGRATORS:
            raise ValueError(f"integrator must be one of {INTEGRATORS}, not {self.integrator!r}")
        if not np.isfinite(self.dt) or self.dt < 0:
            raise ValueError(f"knot time step must be finite and ≥ 0, not {self.dt}")
        if self.kind == "running" and self.dt <= 0:
            raise ValueError(f"a running knot needs a positive time step, not dt = {self.dt}")
        if self.kind == "running" and not isinstance(self.dynamics, ContactDynamics):
            raise ValueError("a running knot needs contact (or free-flight) dynamics")
        if self.kind == "impulse" and not isinstance(self.dynamics, ImpulseDynamics):
            raise ValueError("an impulse knot needs impulse dynamics")
        if self.nu is None:
            self.nu = self.model.nv - 6
        if self.kind != "running":
            self.nu = 0
        names = [c.name for c in self.costs]
        if len(set(names)) != len(names):
            raise ValueError(f"cost names must be unique within a knot, got {names}")
        contacts = {c.name: c for c in (self.dynamics.contacts if self.dynamics else [])}
        for c in contacts.values():
            c.validate(self.model)
        for cost in self.costs:
            if self.kind == "terminal" and cost.residual.needs_controls:
                continue
            cost.residual.validate(self.model, contacts)

    @property
    def nx(self) -> int:
        return self.model.nq + self.model.nv

    @property
    def ndx(self) -> int:
        return 2 * self.model.nv

    @property
    def contacts(self):
        return self.dynamics.contacts if self.dynamics else []

    # -- symbolic construction ---------------------------------------------------------
    def functions(self) -> KnotFunctions:
        """Build (once) the CasADi functions of this knot structure."""
        if self._functions is None:
            self._functions = self._build()
        return self._functions

    def _build(self) -> KnotFunctions:
        model, nv = self.model, self.model.nv
        ctx = KnotContext(model, self.nu)
        z = ca.vertcat(ctx.dq, ctx.v, ctx.u)
        nz = z.shape[0]
        if self.kind == "terminal":
            solved = None
        else:
            solved = self.dynamics.solve(ctx)
        force_syms = [ctx.forces[c.name] for c in self.contacts] if solved else []
        ext = ca.vertcat(z, ctx.a, *force_syms) if solved else z
        # d(ext)/dz: identity on z, then the sensitivities of a and of each force.
        T = ca.vertcat(ca.SX.eye(nz), solved.da, *[solved.dforces[c.name] for c in self.contacts]) \
            if solved else ca.SX.eye(nz)

        scale = self.dt if self.kind == "running" else 1.0
        terms, g_ext, H_ext = [], ca.SX.zeros(ext.shape[0], 1), ca.SX(ext.shape[0], ext.shape[0])
        for cost in self.costs:
            if self.kind == "terminal" and cost.residual.needs_controls:
                terms.append(ca.SX(0))
                continue
            r = cost.residual.expr(ctx, cost.name)
            G = ca.jacobian(r, ext)
            w = cost.weight
            terms.append(w * cost.activation.value(r))
            g_ext = g_ext + w * ca.mtimes(G.T, cost.activation.gradient(r))
            h = cost.activation.hessian_diagonal(r)
            H_ext = H_ext + w * ca.mtimes(G.T, ca.mtimes(ca.diag(h), G))
        terms_v = ca.vertcat(*terms) if terms else ca.SX(0, 1)
        cost_value = scale * ca.sum1(terms_v) if terms else ca.SX(0)
        Lz = scale * ca.mtimes(T.T, g_ext)
        Lzz = scale * ca.mtimes(T.T, ca.mtimes(H_ext, T))

        xnext, Fx, Fu = self._transition(ctx, solved)
        forces = ca.vertcat(*[solved.forces[c.name] for c in self.contacts]) if solved and \
            self.contacts else ca.SX(0, 1)

        # Evaluate everything at δq = 0 and at the solution of the dynamics.
        sub_from = [ctx.dq]
        sub_to = [ca.SX.zeros(nv)]
        if solved:
            sub_from += [ctx.a] + force_syms
            sub_to += [solved.a] + [solved.forces[c.name] for c in self.contacts]
        sub_from, sub_to = ca.vertcat(*sub_from), ca.vertcat(*sub_to)
        nd = 2 * nv
        outs_diff = [xnext, cost_value, Fx, Fu, Lz[:nd], Lz[nd:], Lzz[:nd, :nd], Lzz[:nd, nd:],
                     Lzz[nd:, nd:], terms_v, forces]
        outs_diff = ca.substitute(outs_diff, [sub_from], [sub_to])
        outs_diff = [ca.densify(o) for o in outs_diff]
        outs_calc = [outs_diff[0], outs_diff[1], outs_diff[9], outs_diff[10]]
        inputs = [ctx.x, ctx.u, ctx.p]
        names_in = ["x", "u", "p"]
        opts = {"cse": True}
        tag = self.kind
        calc = ca.Function(f"{tag}_calc", inputs, outs_calc, names_in,
                           ["xnext", "cost", "costs", "forces"], opts)
        calc_diff = ca.Function(f"{tag}_calc_diff", inputs, outs_diff, names_in,
                                ["xnext", "cost", "Fx", "Fu", "Lx", "Lu", "Lxx", "Lxu", "Luu",
                                 "costs", "forces"], opts)
        return KnotFunctions(calc, calc_diff, [c.name for c in self.costs],
                             [c.name for c in self.contacts], [c.dim for c in self.contacts],
                             ctx.params)

    def _transition(self, ctx: KnotContext, solved: Solved | None):
        model, nv, nu = self.model, self.model.nv, self.nu
        I = ca.SX.eye(nv)
        if self.kind == "terminal":
            return ctx.x, ca.SX.eye(2 * nv), ca.SX(2 * nv, 0)
        da = solved.da
        da_q, da_v, da_u = da[:, :nv], da[:, nv:2 * nv], da[:, 2 * nv:]
        if self.kind == "impulse":
            xnext = ca.vertcat(ctx.q0, solved.a)
            Fx = ca.vertcat(ca.horzcat(I, ca.SX(nv, nv)), ca.horzcat(da_q, da_v))
            return xnext, Fx, ca.SX(2 * nv, 0)
        if self.integrator == "rk4":
            raise NotImplementedError("rk4 knots are built by rh5opt.knots.rk4")
        dt = self.dt
        dxq = (ctx.v + solved.a * dt) * dt
        xnext = ca.vertcat(integrate(model, ctx.q0, dxq), ctx.v + solved.a * dt)
        Jq = d_integrate(model, ctx.q0, dxq, "q")
        Jv = d_integrate(model, ctx.q0, dxq, "v")
        Fx = ca.vertcat(
            ca.horzcat(Jq + dt * dt * ca.mtimes(Jv, da_q), ca.mtimes(Jv, dt * I + dt * dt * da_v)),
            ca.horzcat(dt * da_q, I + dt * da_v),
        )
        Fu = ca.vertcat(dt * dt * ca.mtimes(Jv, da_u), dt * da_u)
        return xnext, Fx, Fu

    # -- numbers -----------------------------------------------------------------------
    def parameter_vector(self, overrides: dict[str, np.ndarray] | None = None) -> np.ndarray:
        """Parameter values of one knot: the residuals' references, then ``overrides``."""
        layout = self.functions().params
        values: dict[str, np.ndarray] = {}
        for cost in self.costs:
            values.update(cost.residual.parameters(cost.name))
        for name in list(values):
            if values[name] is None:  # default reference: zero (e.g. u_ref)
                values[name] = np.zeros(layout.slots[name][1]) if name in layout.slots else None
        values = {k: v for k, v in values.items() if k in layout.slots}
        if overrides:
            unknown = set(overrides) - set(layout.slots)
            if unknown:
                from ..errors import unknown_name_error

                raise unknown_name_error("knot parameter", sorted(unknown)[0], layout.slots)
            values.update(overrides)
        for name, (_, n) in layout.slots.items():
            if name not in values and name.endswith("_ref"):
                raise ValueError(f"knot parameter {name!r} (a Baumgarte reference) must be given")
        return layout.pack(values)

    def structure_key(self) -> str:
        """A hash of the generated expressions: equal keys ⇔ interchangeable functions."""
        f = self.functions().calc_diff
        return hashlib.sha256(f.serialize().encode() if hasattr(f, "serialize") else
                              str(f).encode()).hexdigest()[:16]
