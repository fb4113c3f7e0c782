"""A knot of the discretized problem: dynamics + integrator + costs, as CasADi functions.

``KnotModel`` is the model (immutable description: structure, weights, bounds); the values
that differ between knots of one structure (references) are passed as a parameter vector, so
all such knots share one pair of compiled functions:

* ``calc(x, u, p) -> (xnext, cost, costs, forces, a)`` — the value (used by rollouts);
* ``diff(x, u, p, a, forces) -> blocks`` — the partial derivatives at a solved point, which
  :mod:`rh5opt.knots.derivatives` turns into ``Fx, Fu, Lx, Lu, Lxx, Lxu, Luu`` with one dense
  KKT solve per knot (batched LAPACK).

Derivatives are in the tangent space (``Fx`` is ``2nv × 2nv``) with Gauss-Newton Hessians of
the costs, and the knot conventions are Crocoddyl's (see ``shared/specs/thesis-cases.md``):

* running knot (symplectic Euler): ``v⁺ = v + a dt``, ``q⁺ = q ⊕ v⁺ dt``, cost ``dt · Σ``;
* running knot with ``integrator="rk4"``: classic Runge-Kutta 4 on the state manifold with
  the control held over the step and cost ``dt/6 · (l₀ + 2l₁ + 2l₂ + l₃)`` (Crocoddyl's
  ``IntegratedActionModelRK``); evaluated numerically by :mod:`rh5opt.knots.rk4` through
  :meth:`KnotModel.evaluate`, not by ``functions()`` (no compiled, batched path);
* impulse knot: ``q⁺ = q``, ``v⁺`` from the impact map, cost ``Σ`` (no dt);
* terminal knot: ``x`` alone, cost ``Σ``; residuals of controls or forces are zero there.

``costs`` holds each term ``wᵢ·aᵢ(rᵢ)`` (weighted, before the ``dt`` of running knots).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import pinocchio as pin

from rh5opt.runtime.abi import BLOCKS as ABI_BLOCKS
from rh5opt.symbolic.liegroup import d_integrate, integrate
from rh5opt.knots.context import KnotContext, ParamLayout
from rh5opt.knots.costs import Cost
from rh5opt.knots.dynamics import ContactDynamics, ImpulseDynamics

KINDS = ("running", "impulse", "terminal")
INTEGRATORS = ("euler", "rk4")

#: Blocks that ``diff`` may output, in the runtime ABI's order; ``KnotFunctions.blocks``
#: names those present.
BLOCKS = ABI_BLOCKS


def gauss_newton_terms(ctx: KnotContext, costs: list[Cost], kind: str,
                       ext: ca.SX) -> tuple[list[ca.SX], ca.SX, ca.SX]:
    """Each cost term's value ``wᵢ aᵢ(rᵢ)`` and the sums of their gradients and Gauss-Newton
    Hessians ``wᵢ Gᵢᵀ ∂a/∂r`` and ``wᵢ Gᵢᵀ diag(∂²a/∂r²) Gᵢ`` in ``ext`` (``Gᵢ = ∂rᵢ/∂ext``),
    the Hessian's upper triangle mirrored from the lower one (whose sums alone are computed).
    Weights and references are the knot parameters the terms declare (see
    :meth:`Cost.symbols <rh5opt.knots.costs.Cost.symbols>`). Terms that read controls or
    forces are zero on a terminal knot."""
    terms, g_ext, H_ext = [], None, None
    for cost in costs:
        if kind == "terminal" and cost.residual.needs_controls:
            terms.append(ca.SX(0))
            continue
        r, G = cost.residual.expr_and_jacobian(ctx, cost.name, ext)
        act, w = cost.symbols(ctx)
        terms.append(w * act.value(r))
        g = w * ca.mtimes(G.T, act.gradient(r))
        H = w * ca.mtimes(G.T, ca.mtimes(ca.diag(act.hessian_diagonal(r)), G))
        g_ext = g if g_ext is None else g_ext + g
        H_ext = H if H_ext is None else H_ext + H
    n_ext = ext.shape[0]
    if g_ext is None:
        return terms, ca.SX(n_ext, 1), ca.SX(n_ext, n_ext)
    return terms, g_ext, ca.tril(H_ext) + ca.tril(H_ext, False).T


def weighted_residuals(ctx: KnotContext, costs: list[Cost], kind: str) -> tuple[list[ca.SX], list[ca.SX]]:
    """Each term's residual and value ``wᵢ aᵢ(rᵢ)``, declaring the same knot parameters in
    the same order as :func:`gauss_newton_terms` (a direct transcription's view)."""
    residuals, terms = [], []
    for cost in costs:
        if kind == "terminal" and cost.residual.needs_controls:
            residuals.append(ca.SX(0, 1))
            terms.append(ca.SX(0))
            continue
        r = cost.residual.expr(ctx, cost.name)
        act, w = cost.symbols(ctx)
        residuals.append(r)
        terms.append(w * act.value(r) if r.shape[0] else ca.SX(0))
    return residuals, terms


@dataclass
class KnotFunctions:
    """The CasADi functions of one knot structure and how to read their outputs."""

    calc: ca.Function
    diff: ca.Function
    blocks: tuple[str, ...]
    cost_names: list[str]
    force_names: list[str]
    force_dims: list[int]
    params: ParamLayout
    kind: str
    nv: int
    nu: int
    dt: float
    #: Per block of ``diff`` (by name), the compressed-column pattern of its entries that
    #: may be nonzero (:func:`block_patterns`); None where not known (read whole).
    patterns: dict[str, tuple[int, ...]] | None = None

    @property
    def nc(self) -> int:
        return sum(self.force_dims)


def block_patterns(diff: ca.Function) -> dict[str, tuple[int, ...]]:
    """The entries of each (dense) output of the symbolic ``diff`` that may be nonzero: per
    output name, ``colind[cols + 1]`` then the rows (ascending in each column) of the entries
    that are not the constant zero, column-major as ``diff`` writes them. Every other entry
    is written as an exact zero at every evaluation, so the C runtime's assembly reads only
    these (``rh5_structure.pattern``; W2's double-support knot: 1 892 of 7 884 entries)."""
    out = {}
    for i, expr in enumerate(diff.call(diff.sx_in())):  # the expressions (sx_out: symbols)
        colind, row = ca.sparsify(expr).sparsity().get_ccs()
        out[diff.name_out(i)] = tuple(int(k) for k in (*colind, *row))
    return out


@dataclass
class KnotNLPFunctions:
    """A knot in the form a direct transcription needs, with ``d = (a, λ)`` as variables.

    * ``dynamics(x, u, p, d) -> r``: the dynamics residual (inverse dynamics and contact
      constraint), zero exactly when ``d`` solves the knot's dynamics;
    * ``next_state(x, u, p, d) -> x⁺``: the integrator given ``d`` (running: symplectic
      Euler with ``a``; impulse: ``(q, v⁺)``; terminal: ``x``);
    * ``residuals[i](x, u, p, d) -> rᵢ`` and ``costs[i]`` (name, activation, weight): each
      cost term, so that a transcription may turn barrier terms into constraints;
    * ``cost(x, u, p, d) -> scale · Σ wᵢ aᵢ(rᵢ)`` (``scale`` = dt on running knots).
    """

    dynamics: ca.Function | None
    next_state: ca.Function
    residuals: list[ca.Function]
    costs: list[Cost]
    cost: ca.Function
    scale: float
    nd: int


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
    _compiled: KnotFunctions | None = field(default=None, init=False, repr=False)

    def __post_init__(self):
        from rh5opt.util.errors import unknown_name_error

        if self.kind not in KINDS:
            raise unknown_name_error("knot kind", self.kind, KINDS)
        if self.integrator not in INTEGRATORS:
            raise unknown_name_error("integrator", self.integrator, INTEGRATORS)
        if self.kind != "running" and self.integrator != "euler":
            raise ValueError(f"integrator {self.integrator!r} is for running knots; {self.kind} "
                             "knots integrate nothing (leave integrator='euler')")
        if self.kind == "running" and not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"a running knot needs a finite, positive time step, not dt = {self.dt}")
        if not np.isfinite(self.dt) or self.dt < 0:
            raise ValueError(f"knot time step must be finite and ≥ 0, not dt = {self.dt}")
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
        contacts = {c.name: c for c in self.contacts}
        for c in contacts.values():
            c.validate(self.model)
        for cost in self.costs:
            if self.kind == "terminal" and cost.residual.needs_controls:
                continue
            try:
                cost.residual.validate(self.model, contacts)
            except ValueError as exc:
                raise ValueError(f"cost {cost.name!r}: {exc}") from exc

    @property
    def nx(self) -> int:
        return self.model.nq + self.model.nv

    @property
    def ndx(self) -> int:
        return 2 * self.model.nv

    @property
    def contacts(self):
        return self.dynamics.contacts if (self.dynamics and self.kind != "terminal") else []

    # -- symbolic construction ---------------------------------------------------------
    def functions(self) -> KnotFunctions:
        """Build (once) the CasADi functions of this knot structure (symplectic Euler)."""
        if self.kind == "running" and self.integrator != "euler":
            raise ValueError(
                f"KnotModel.functions() builds symplectic-Euler knots; this knot integrates with "
                f"{self.integrator!r}: evaluate it with rh5opt.knots.evaluate_knot(structure, x, u, p) (numeric, "
                "rh5opt.knots.rk4), whose stage functions are KnotModel.stage_functions()")
        return self._built()

    def stage_functions(self) -> KnotFunctions:
        """The functions of one integrator stage of a running knot.

        These are the Euler knot's functions: their ``a``, forces, cost terms and ``diff``
        blocks at a state are the continuous-time quantities (Crocoddyl's differential action
        model) that multi-stage integrators evaluate at each stage state and chain; their
        ``xnext``, ``cost`` and integrator blocks (``Jq_int``, ``Jv_int``) are Euler's and
        unused by those integrators.
        """
        if self.kind != "running":
            raise ValueError(f"a {self.kind} knot has no integrator stages")
        return self._built()

    def use_compiled(self, functions: KnotFunctions) -> None:
        """Adopt compiled functions loaded for this structure (by
        :func:`rh5opt.knots.compiled.compile_structures`), so that its parameter layout is
        known without building the symbolic functions; ``functions()`` still builds them."""
        self._compiled = functions

    @property
    def param_layout(self) -> ParamLayout:
        """The named slices of this structure's parameter vector (no build if compiled
        functions were adopted, see :meth:`use_compiled`)."""
        if self._functions is None and self._compiled is not None:
            return self._compiled.params
        return self._built().params

    def _built(self) -> KnotFunctions:
        if self._functions is None:
            self._functions = self._build()
        return self._functions

    def _build(self) -> KnotFunctions:
        model, nv = self.model, self.model.nv
        ctx = KnotContext(model, self.nu)
        z = ca.vertcat(ctx.dq, ctx.v, ctx.u)
        contacts = self.contacts
        dynamic = self.kind != "terminal"
        solution = self.dynamics.solve(ctx) if dynamic else None
        force_syms = self.dynamics.force_symbols(ctx) if dynamic else []
        d = ca.vertcat(ctx.a, *force_syms) if dynamic else ca.SX(0, 1)

        scale = self.dt if self.kind == "running" else 1.0
        ext = ca.vertcat(z, d)
        terms, g_ext, H_ext = gauss_newton_terms(ctx, self.costs, self.kind, ext)
        terms_v = ca.vertcat(*terms) if terms else ca.SX(0, 1)
        cost_value = scale * ca.sum1(terms_v) if terms else ca.SX(0)

        nz = z.shape[0]
        blocks: dict[str, ca.SX] = {}
        if dynamic:
            dr, M, motions = self.dynamics.residual_jacobian(ctx)
            M, J = self.dynamics.kkt_blocks(ctx, M, motions)
            blocks["M"] = M
            if J is not None:
                blocks["J"] = J
            blocks["dr"] = dr
        if self.kind == "running":
            dxq = (ctx.v + ctx.a * self.dt) * self.dt
            blocks["Jq_int"] = d_integrate(model, ctx.q0, dxq, "q")
            blocks["Jv_int"] = d_integrate(model, ctx.q0, dxq, "v")
        blocks["g_z"] = g_ext[:nz]
        blocks["H_zz"] = H_ext[:nz, :nz]
        if dynamic:
            for name, block in (("g_d", g_ext[nz:]), ("H_zd", H_ext[:nz, nz:]),
                                ("H_dd", H_ext[nz:, nz:])):
                if block.nnz():  # structurally non-zero only: most knots have no H_zd
                    blocks[name] = block

        # Value: evaluate at δq = 0 and the solved dynamics.
        if dynamic:
            dyn_values = [solution.a] + [solution.forces[c.name] for c in contacts]
            motion = solution.a
            forces = ca.vertcat(*dyn_values[1:]) if contacts else ca.SX(0, 1)
            if self.kind == "running":
                dxq = (ctx.v + solution.a * self.dt) * self.dt
                xnext = ca.vertcat(integrate(model, ctx.q0, dxq), ctx.v + solution.a * self.dt)
            else:
                xnext = ca.vertcat(ctx.q0, solution.a)
        else:
            dyn_values, motion, forces, xnext = [], ca.SX(0, 1), ca.SX(0, 1), ctx.x
        value_from = ca.vertcat(ctx.dq, d)
        value_to = ca.vertcat(ca.SX.zeros(nv), *dyn_values)
        calc_out = ca.substitute([xnext, cost_value, terms_v, forces, motion],
                                 [value_from], [value_to])
        calc_out = [ca.densify(o) for o in calc_out]
        # Derivative blocks: at δq = 0, with (a, λ) as inputs (the solved values).
        block_names = tuple(b for b in BLOCKS if b in blocks)
        diff_out = ca.substitute([blocks[b] for b in block_names], [ctx.dq], [ca.SX.zeros(nv)])
        diff_out = [ca.densify(o) for o in diff_out]
        opts = {"cse": True}
        calc = ca.Function(f"{self.kind}_calc", [ctx.x, ctx.u, ctx.p], calc_out,
                           ["x", "u", "p"], ["xnext", "cost", "costs", "forces", "a"], opts)
        diff = ca.Function(f"{self.kind}_diff", [ctx.x, ctx.u, ctx.p, d], diff_out,
                           ["x", "u", "p", "d"], list(block_names), opts)
        return KnotFunctions(calc, diff, block_names, [c.name for c in self.costs],
                             [c.name for c in contacts], [c.dim for c in contacts], ctx.params,
                             self.kind, nv, self.nu, self.dt, block_patterns(diff))

    def nlp_functions(self) -> KnotNLPFunctions:
        """The knot's residuals, dynamics and integrator with ``d = (a, λ)`` as inputs."""
        if self.kind == "running" and self.integrator != "euler":
            raise ValueError(f"direct transcription supports symplectic-Euler knots only, not "
                             f"integrator {self.integrator!r}")
        model, nv = self.model, self.model.nv
        ctx = KnotContext(model, self.nu)
        dynamic = self.kind != "terminal"
        dyn_r = self.dynamics.residual(ctx) if dynamic else None
        force_syms = self.dynamics.force_symbols(ctx) if dynamic else []
        d = ca.vertcat(ctx.a, *force_syms) if dynamic else ca.SX(0, 1)
        residuals, terms = weighted_residuals(ctx, self.costs, self.kind)
        if self.kind == "running":
            dxq = (ctx.v + ctx.a * self.dt) * self.dt
            xnext = ca.vertcat(integrate(model, ctx.q0, dxq), ctx.v + ctx.a * self.dt)
        elif self.kind == "impulse":
            xnext = ca.vertcat(ctx.q0, ctx.a)
        else:
            xnext = ctx.x
        scale = self.dt if self.kind == "running" else 1.0
        at0 = lambda e: ca.substitute(e, ctx.dq, ca.SX.zeros(nv))  # noqa: E731
        ins, names = [ctx.x, ctx.u, ctx.p, d], ["x", "u", "p", "d"]
        opts = {"cse": True}
        tag = self.kind
        return KnotNLPFunctions(
            dynamics=ca.Function(f"{tag}_dynamics", ins, [at0(dyn_r)], names, ["r"], opts) if dynamic else None,
            next_state=ca.Function(f"{tag}_next", ins, [xnext], names, ["xnext"], opts),
            residuals=[ca.Function(f"{tag}_r{i}", ins, [at0(r)], names, ["r"], opts)
                       for i, r in enumerate(residuals)],
            costs=list(self.costs),
            cost=ca.Function(f"{tag}_cost", ins, [scale * at0(ca.sum1(ca.vertcat(*terms)))
                                                   if terms else ca.SX(0)], names, ["cost"], opts),
            scale=scale,
            nd=d.shape[0],
        )

    # -- numbers -----------------------------------------------------------------------
    def parameter_vector(self, overrides: dict[str, np.ndarray] | None = None) -> np.ndarray:
        """Parameter values of one knot: the residuals' references, then ``overrides``."""
        layout = self.param_layout
        values: dict[str, np.ndarray] = {}
        for cost in self.costs:
            for name, value in cost.parameters().items():
                if name in layout.slots:
                    values[name] = np.zeros(layout.slots[name][1]) if value is None else value
        if overrides:
            unknown = set(overrides) - set(layout.slots)
            if unknown:
                from rh5opt.util.errors import unknown_name_error

                raise unknown_name_error("knot parameter", sorted(unknown)[0], layout.slots)
            values.update(overrides)
        for name in layout.slots:
            if name not in values and name.endswith("_ref"):
                raise ValueError(f"knot parameter {name!r} (a Baumgarte reference) must be given")
        return layout.pack(values)
