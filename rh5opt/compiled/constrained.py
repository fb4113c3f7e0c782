"""A :class:`Problem` with its barrier terms as hard constraints, compiled for the
augmented-Lagrangian solver (:mod:`rh5opt.solvers.augmented_lagrangian`).

``augmented_lagrangian_problem(problem)`` replaces every constraint term of every knot (the
rule of the Ipopt transcription's hard mode: quadratic-barrier terms with a positive weight —
friction cone with unilaterality, CoP, joint position and velocity limits, on running,
impulse and terminal knots) by its augmented-Lagrangian term
(:mod:`rh5opt.knots.constraints`), whose shifts and penalties are knot parameters.

``ConstrainedProblem`` is the :class:`~rh5opt.compiled.problem.CompiledProblem` of that
problem (the solvers' ``KnotProblem``, native like any compiled problem) plus what the outer loop needs: the constraint blocks, their
values ``c(x, u) ≤ 0`` along a trajectory (one compiled function of one knot per knot
structure, ``c(x, u, p, forces)`` over the knot's whole parameter vector, mapped over the
structure's knots; evaluated at the contact forces the knots compute), and the setter of
shifts and penalties. :meth:`ConstrainedProblem.native_constraints` hands the same compiled
functions and the parameter slots of the shifts and penalties to the C outer loop
(``csrc/outer.c``), so that both loops evaluate the same code.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import casadi as ca
import numpy as np

from rh5opt.codegen import CompiledFunction, compile_functions
from rh5opt.codegen.compiler import FAST_FLAGS
from rh5opt.compiled.problem import CompiledProblem, knot_flags
from rh5opt.knots import Cost, KnotModel
from rh5opt.knots.constraints import (AugmentedLagrangianResidual, augmented_lagrangian_cost,
                                      is_constraint_term)
from rh5opt.knots.context import KnotContext
from rh5opt.problem import Problem
from rh5opt.solvers.augmented_lagrangian import ConstraintBlock


def _augmented_structure(structure: KnotModel) -> KnotModel:
    """``structure`` with its constraint terms replaced by their augmented-Lagrangian
    terms; a free-dt structure (:class:`~rh5opt.knots.free_dt.FreeDtKnotModel`) stays one,
    so its knots keep the time step as their ``time_step`` parameter."""
    costs = [augmented_lagrangian_cost(c) if is_constraint_term(c, structure.kind) else c
             for c in structure.costs]
    # type(structure): a free-dt structure's augmented twin is free-dt too (same class,
    # same nominal dt: the time step in use stays each knot's parameter)
    return type(structure)(structure.model, structure.dynamics, costs, dt=structure.dt,
                           kind=structure.kind, integrator=structure.integrator,
                           nu=structure.nu)


def augmented_lagrangian_problem(problem: Problem, structures: dict | None = None) -> Problem:
    """The same problem with each constraint term replaced by its augmented-Lagrangian term.

    Knots keep their parameters (references; a free-dt knot its ``time_step``); the new
    terms' shifts start at 0 and their penalties at the barrier weights, so that, before
    any update, the new problem's cost equals the original's.

    ``structures``: ``id(original) -> (original, augmented)`` of an earlier call, reused
    (and completed) so that problems differing only in knot parameters (a retimed problem,
    :func:`rh5opt.free_timing.with_time_steps`) get the same augmented structure objects,
    hence share compiled functions (the originals are held, so their ids stay theirs).
    """
    mapping = {} if structures is None else structures
    for s in problem.structures():
        if id(s) not in mapping or mapping[id(s)][0] is not s:
            mapping[id(s)] = (s, _augmented_structure(s))
    knots = [dataclasses.replace(k, structure=mapping[id(k.structure)][1]) for k in problem.knots]
    terminal = dataclasses.replace(problem.terminal,
                                   structure=mapping[id(problem.terminal.structure)][1])
    return dataclasses.replace(problem, knots=knots, terminal=terminal, info=dict(problem.info))


def constraint_terms(structure: KnotModel) -> list[Cost]:
    """The augmented-Lagrangian terms of a structure (of an augmented problem), in order."""
    return [c for c in structure.costs if isinstance(c.residual, AugmentedLagrangianResidual)]


def constraint_function(structure: KnotModel) -> ca.Function:
    """``c(x, u, p, λ)`` of all constraint terms of a structure, stacked in term order, with
    ``p`` the knot's whole parameter vector.

    ``λ`` are the contact forces (impulses) the knot computes. A constraint on the
    acceleration is rejected: the outer loop evaluates constraints at the knots' forces.
    """
    ctx = KnotContext(structure.model, structure.nu)
    forces = structure.dynamics.force_symbols(ctx) if structure.kind != "terminal" else []
    rows = []
    for cost in constraint_terms(structure):
        res = cost.residual
        rows.append(res.constraint(res.inner.expr(ctx, cost.name)))
    c = ca.substitute(ca.vertcat(*rows), ctx.dq, ca.SX.zeros(ctx.nv))
    lam = ca.vertcat(*forces) if forces else ca.SX(0, 1)
    if ca.depends_on(c, ctx.a):
        raise ValueError(f"a constraint of this {structure.kind} knot depends on the "
                         "acceleration; the augmented-Lagrangian solver supports constraints "
                         "on states, controls and contact forces")
    layout = structure.param_layout
    index = []
    for name in ctx.params.slots:
        start, n = layout.slots[name]
        index += range(start, start + n)
    p = ca.SX.sym("p", layout.size)
    c = ca.substitute(c, ctx.p, p[index] if index else ca.SX(0, 1))
    return ca.Function(f"{structure.kind}_constraints", [ctx.x, ctx.u, p, lam],
                       [ca.densify(c)], ["x", "u", "p", "forces"], ["c"], {"cse": True})


def constrained_knots(problem: Problem) -> list[list[int]]:
    """The knots of an augmented problem that carry constraint terms, per knot structure
    (structures in the order of their first knot, knots in order): the order of the outer
    loop's blocks (then by term), which the C loop and its export follow too."""
    by_structure: dict[int, list[int]] = {}
    for i, k in enumerate(problem.all_knots):
        if constraint_terms(k.structure):
            by_structure.setdefault(id(k.structure), []).append(i)
    return list(by_structure.values())


def term_slots(structure: KnotModel) -> list[tuple[int, int, int, float]]:
    """Per constraint term of a structure, in order: its rows, the offsets of its shifts
    and of its penalties in the knot's parameter vector, its initial penalty."""
    layout = structure.param_layout.slots
    return [(layout[cost.name + ".shift"][1], layout[cost.name + ".shift"][0],
             layout[cost.name + ".rho"][0], float(cost.residual.rho))
            for cost in constraint_terms(structure)]


@dataclasses.dataclass
class _ConstraintGroup:
    structure: KnotModel
    knots: np.ndarray              # knot indices of the structure that carry constraints
    one: ca.Function               # the compiled function of one knot (what C calls)
    function: CompiledFunction     # it, mapped over the group's knots
    blocks: list[list[int]]        # per knot of the group: its block indices, in row order
    terms: list[tuple[int, int, int, float]]  # per term: rows, shift slot, rho slot, rho0


class ConstrainedProblem(CompiledProblem):
    """The compiled augmented-Lagrangian problem of ``problem`` (see the module docstring).

    ``problem`` is the original (penalized) problem; ``self.problem`` is its augmented
    version. ``shared``: a constrained problem of the same original structures (only knot
    parameters and times differ, a retimed problem of free timing): its augmented
    structures, compiled knot and constraint functions are reused (as
    :class:`~rh5opt.compiled.problem.CompiledProblem`'s ``shared``). Implements the solvers' ``KnotProblem`` protocol and
    :class:`~rh5opt.solvers.augmented_lagrangian.ConstrainedKnotProblem`.
    """

    def __init__(self, problem: Problem, *, threads: int = 1, verbose: bool = True,
                 shared: ConstrainedProblem | None = None):
        self.original = problem
        self._native_constraints = None  # NativeConstraints once bound, False if unavailable
        # the original structures' augmented twins, reused by the problems that share this one
        self.augmented_structures: dict = ({} if shared is None
                                           else shared.augmented_structures)
        super().__init__(augmented_lagrangian_problem(problem, self.augmented_structures),
                         threads=threads, verbose=verbose, shared=shared)
        knots = self.problem.all_knots
        self.constraint_blocks: list[ConstraintBlock] = []
        self._slots: list[tuple[int, slice, slice]] = []   # per block: knot, shift, rho
        symbolic, plans = [], []
        for ids in constrained_knots(self.problem):
            s = knots[ids[0]].structure
            layout = s.param_layout.slots
            if shared is None:
                symbolic.append(constraint_function(s))
            terms = term_slots(s)
            # the cost's factor on a running knot: the time step in use (a free-dt
            # structure's from its knots' rows, as the compiled functions have it)
            step = self.groups[self.knot_group(int(ids[0]))[0]].functions.dt
            per_knot = []
            for i in ids:
                blocks = []
                for cost in constraint_terms(s):
                    blocks.append(len(self.constraint_blocks))
                    start, n = layout[cost.name + ".shift"]
                    rho_start, _ = layout[cost.name + ".rho"]
                    self.constraint_blocks.append(ConstraintBlock(
                        knot=i, name=cost.name, size=n,
                        scale=step if s.kind == "running" else 1.0,
                        rho=cost.residual.rho, kind=s.kind))
                    self._slots.append((i, slice(start, start + n), slice(rho_start, rho_start + n)))
                per_knot.append(blocks)
            plans.append((s, np.array(ids), per_knot, terms))
        if shared is not None:  # the same structures and knots: their compiled functions
            self._constraint_groups = [
                _ConstraintGroup(s, ids, old.one, old.function, per_knot, terms)
                for (s, ids, per_knot, terms), old in zip(plans, shared._constraint_groups)]
            return
        # tiered like the knot functions (a first run waited ~0.5 s of gcc -O1 per function)
        compiled = (compile_functions(symbolic, flags=knot_flags(), verbose=verbose,
                                      fast_flags=FAST_FLAGS) if symbolic else [])
        self._constraint_groups = [
            _ConstraintGroup(s, ids, fn, CompiledFunction(fn.map(len(ids), "serial"), batch=len(ids)),
                             per_knot, terms)
            for (s, ids, per_knot, terms), fn in zip(plans, compiled)]

    def shift_constants(self) -> np.ndarray:
        """Per knot (``T + 1``): ``½ Σ ρ s²`` over its constraint terms' rows at their current
        shifts ``s`` and penalties ``ρ`` (unscaled by the time step).

        The inner cost's terms ``½ ρ max(c + s, 0)²`` omit the constant ``−½ ρ s²`` of the
        Powell–Hestenes–Rockafellar augmented Lagrangian ``(max(λ + ρc, 0)² − λ²) / 2ρ``; the
        minimizer does not see it, but a derivative of the cost in a knot's time step, which
        scales the knot's terms, does (:func:`rh5opt.free_timing.duration_gradient`): at a
        converged, complementary point the PHR term is 0 while the inner one is ``½ ρ s²``."""
        out = np.zeros(self.T + 1)
        for k, s_slot, r_slot in self._slots:
            group, row = self.knot_group(k)
            p = self.groups[group].params[row]
            out[k] += 0.5 * float(np.dot(p[r_slot], p[s_slot] ** 2))
        return out

    # -- the outer loop's protocol -------------------------------------------------------
    def constraint_values(self, xs: Sequence[np.ndarray], us: Sequence[np.ndarray]) -> list[np.ndarray]:
        """``c`` of every constraint block at ``(xs, us)`` (``≤ 0`` where it holds)."""
        values = self.evaluate_all(xs, us)
        out: list[np.ndarray] = [np.zeros(0)] * len(self.constraint_blocks)
        for g in self._constraint_groups:
            X = np.array([xs[i] for i in g.knots])
            U = np.array([us[i] if i < self.T else np.zeros(0) for i in g.knots]).reshape(
                len(g.knots), g.structure.nu)
            P = np.array([self.knot_parameters(int(i)) for i in g.knots]).reshape(
                len(g.knots), -1)
            L = np.array([values["forces"][i] for i in g.knots]).reshape(len(g.knots), -1)
            (C,) = g.function(X, U, P, L)
            C = np.asarray(C).reshape(len(g.knots), -1)
            for row, blocks in enumerate(g.blocks):
                start = 0
                for b in blocks:
                    n = self.constraint_blocks[b].size
                    out[b] = C[row, start:start + n].copy()
                    start += n
        return out

    def set_constraint_parameters(self, shifts: Sequence[np.ndarray], rhos: Sequence[np.ndarray]) -> None:
        """Set every block's shift ``s = λ/ρ`` and penalty ``ρ`` (in place, no recompilation)."""
        if len(shifts) != len(self._slots) or len(rhos) != len(self._slots):
            raise ValueError(f"need {len(self._slots)} shifts and penalties, got "
                             f"{len(shifts)} and {len(rhos)}")
        params: dict[int, np.ndarray] = {}
        for (k, s_slot, r_slot), s, r in zip(self._slots, shifts, rhos):
            p = params.setdefault(k, self.knot_parameters(k))
            p[s_slot] = s
            p[r_slot] = r
        for k, p in params.items():
            self.set_knot_parameters(k, p)

    def native_constraints(self):
        """The C outer loop's view of the constraints
        (:class:`~rh5opt.runtime.outer_solve.NativeConstraints`: per structure of
        :meth:`native`, its compiled constraint function and the parameter slots of its
        terms' shifts and penalties; the constrained knots in block order), or None where the
        native view is unavailable (the reason as a warning, once)."""
        if self.native() is None:
            return None
        if self._native_constraints is None:  # bound once (it loads the libraries' symbols)
            from rh5opt.compiled.native import bind_constraints

            self._native_constraints = bind_constraints(self, self._constraint_groups) or False
        return self._native_constraints or None
