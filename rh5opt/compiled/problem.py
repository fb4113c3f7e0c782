"""A :class:`~rh5opt.problem.Problem` compiled: the one problem every solver runs.

:class:`CompiledProblem` implements :class:`rh5opt.solvers.problem.KnotProblem`. It reads
the problem's :func:`~rh5opt.compiled.description.describe` (structures, which knot has
which, parameter rows, bounds by the one rule) and compiles, for every knot structure, the
value function and the derivative-block function of one knot (once; cached on disk by
``rh5opt.codegen``). The value function serves the sequential rollout of the line search;
both are mapped over all knots of the structure (CasADi ``map`` of the compiled function:
a loop in C++, as fast as compiling the map, and the libraries do not depend on the number
of knots), so that ``calc_diff_all`` costs one call per structure, followed by the batched
KKT/chain-rule derivatives of :mod:`rh5opt.knots.derivatives`.

It owns what the solvers and their C runtime need: the parameter rows (changed in place by
:meth:`~CompiledProblem.set_knot_parameters`, read by every evaluation), the control bounds,
the state manifold, and its one binding to the runtime, :meth:`~CompiledProblem.native`
(:mod:`rh5opt.compiled.native`). :meth:`~CompiledProblem.window` is a receding horizon's
view of it (:class:`~rh5opt.compiled.window.CompiledWindow`, also a ``KnotProblem``, also
native); :class:`~rh5opt.compiled.constrained.ConstrainedProblem` is its variant with the
barrier terms as hard constraints.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from rh5opt.codegen import CompiledFunction
from rh5opt.codegen.compiler import FAST_FLAGS
from rh5opt.compiled.description import ProblemDescription, describe, distinct_structures
from rh5opt.knots import KnotFunctions, KnotModel, knot_derivatives
from rh5opt.knots.compiled import compile_structures, knot_flags
from rh5opt.problem import Problem
from rh5opt.solvers.problem import KnotDerivatives

@dataclass
class StructureGroup:
    """One knot structure of a compiled problem: its knots, their parameter rows (the
    storage every evaluation reads), its compiled functions, and what the rollout last
    computed for each of its knots."""

    structure: KnotModel
    indices: np.ndarray          # knot indices (0..T, T = terminal)
    params: np.ndarray           # (n, n_params)
    calc_one: CompiledFunction
    calc_all: CompiledFunction
    diff_all: CompiledFunction
    functions: KnotFunctions     # the structure's compiled functions and their layout
    # What the rollout (calc_knot) last computed for each knot of the group, so that the
    # derivatives at an accepted trial point need no second value evaluation.
    seen_x: np.ndarray | None = None
    seen_u: np.ndarray | None = None
    seen_xnext: np.ndarray | None = None
    seen_cost: np.ndarray | None = None
    seen_d: np.ndarray | None = None
    seen: np.ndarray | None = None    # which rows hold a value

    @property
    def calc(self):
        """The compiled value function of one knot (casadi External)."""
        return self.functions.calc

    @property
    def diff(self):
        """The compiled derivative-block function of one knot (casadi External)."""
        return self.functions.diff

    def allocate(self, nx: int) -> None:
        n, F = len(self.indices), self.functions
        self.seen_x = np.zeros((n, nx))
        self.seen_u = np.zeros((n, self.structure.nu))
        self.seen_xnext = np.zeros((n, nx))
        self.seen_cost = np.zeros(n)
        self.seen_d = np.zeros((n, self.structure.model.nv * (self.structure.kind != "terminal")
                                + F.nc))
        self.seen = np.zeros(n, dtype=bool)


class CompiledProblem:
    """A problem's compiled knots (the solver protocol ``KnotProblem``); see the module
    docstring. ``threads`` (1 or 2): lanes that evaluate the knots of a structure.

    ``shared``: a compiled problem whose knot structures are this problem's (the same
    objects, in the same order of first use, on the same knots; only knot parameters and
    times differ, as :func:`rh5opt.free_timing.with_time_steps` makes them): its compiled
    and mapped functions and its state-manifold symbols are reused instead of loaded
    again (ValueError if the structures differ). A free-dt structure's time step is read
    from this problem's parameter rows either way.
    """

    def __init__(self, problem: Problem, *, threads: int = 1, verbose: bool = True,
                 shared: CompiledProblem | None = None):
        if threads not in (1, 2):
            raise ValueError(f"threads must be 1 or 2, not {threads}")
        self.problem = problem
        robot = problem.robot
        self.model = robot.model
        t0 = time.perf_counter()
        structures, knots_of = distinct_structures(problem)
        if shared is not None:
            mine = [g.structure for g in shared.groups]
            if (threads != shared.threads or len(structures) != len(mine)
                    or any(a is not b for a, b in zip(structures, mine))
                    or any(not np.array_equal(ids, g.indices)
                           for ids, g in zip(knots_of, shared.groups))):
                raise ValueError("shared: that compiled problem has other knot structures "
                                 "(or threads); only knot parameters may differ")
            compiled = [g.functions for g in shared.groups]
        else:
            # a structure seen before is loaded by its description's key, without a build
            # a structure not built before runs at the fast tier (-O0) while its optimized
            # libraries build in the background (rh5opt.codegen.build: "Tiers")
            compiled = compile_structures(structures, flags=knot_flags(), verbose=verbose,
                                          fast_flags=FAST_FLAGS)
        #: the state manifold's compiled symbols once bound (rh5opt.compiled.native),
        #: shared with the problems that share this one's functions
        self.manifold_cache: dict = shared.manifold_cache if shared is not None else {}
        self.description: ProblemDescription = describe(problem)
        d = self.description
        self.x0 = d.x0.copy()
        self.threads = threads
        self.T = d.T
        self.nq = d.nq
        self.nx, self.ndx = d.nx, d.ndx
        self.nus = list(d.nus)
        self.u_lb, self.u_ub = d.u_lb, d.u_ub
        self.bounded = d.bounded
        self.groups: list[StructureGroup] = []
        self._row_of = np.zeros(self.T + 1, dtype=int)
        for i, (s, ids, params, F) in enumerate(zip(d.structures, d.knots_of, d.params,
                                                    compiled)):
            if getattr(s, "free_dt", False):  # the time step in use, from the knots' rows
                F = s.functions_at(F, params)
            n = len(ids)
            mode = ("thread", threads) if threads == 2 and n > 1 else ("serial",)
            if shared is not None:  # the same compiled functions: their maps too
                old = shared.groups[i]
                group = StructureGroup(s, ids, params, old.calc_one, old.calc_all,
                                       old.diff_all, F)
            else:
                group = StructureGroup(s, ids, params, CompiledFunction(F.calc),
                                       CompiledFunction(F.calc.map(n, *mode), batch=n),
                                       CompiledFunction(F.diff.map(n, *mode), batch=n), F)
            group.allocate(self.nx)
            self.groups.append(group)
            self._row_of[ids] = np.arange(n)
        self._group_of = d.structure_of
        self.build_time = time.perf_counter() - t0
        self._empty = np.zeros(0)
        self.verbose = verbose
        self._rollout: object = None  # NativeRollout once built, False if unavailable
        self._native: object = None   # NativeProblem once built, False if unavailable
        self._window_maps: dict = {}  # (group, rows) -> mapped functions, for windows

    def native_rollout(self):
        """The runtime's line-search rollout kernel bound to this problem
        (:class:`~rh5opt.runtime.rollout.NativeRollout`), or None where it cannot be had (no
        compiler, interpreted knot functions). It calls each structure's compiled value
        function and records its results in the same rollout cache as :meth:`calc_knot`;
        the C solve runs the same kernel, and tests/test_rollout_native.py holds it to the
        Python forward pass. Built on first use.
        """
        if self._rollout is None:
            # imported lazily: it loads the native kernels, which most uses never need
            from rh5opt.compiled.native import bind_rollout

            self._rollout = bind_rollout(self) or False
        return self._rollout or None

    def native(self):
        """The problem as the runtime's whole solve reads it
        (:class:`~rh5opt.runtime.whole_solve.NativeProblem`: every structure's compiled calc
        and diff, the knots' parameter rows, the state manifold, the bounds), or None where
        it cannot be had (no compiler, interpreted knot functions; a warning says why).

        Optional solver protocol method: :func:`rh5opt.solvers.make_solver` then gives the
        C solver (:class:`~rh5opt.solvers.native.NativeFDDP`). The parameter rows are this
        problem's storage, read at every solve, so :meth:`set_knot_parameters` applies to
        the next solve.
        """
        if self._native is None:
            from rh5opt.compiled.native import bind_problem

            self._native = bind_problem(self) or False
        return self._native or None

    def window(self, first_knot: int, n: int, terminal: KnotModel):
        """A receding horizon's view (:class:`~rh5opt.compiled.window.CompiledWindow`):
        knots ``first_knot .. first_knot + n - 1`` of this problem ended by a terminal knot
        of structure ``terminal`` (its parameters set with the window's
        :meth:`~rh5opt.compiled.window.CompiledWindow.move`)."""
        from rh5opt.compiled.window import CompiledWindow

        window = CompiledWindow(self, terminal)
        window.move(first_knot, n, self.x0, None)
        return window

    def mapped(self, g: int, b: int) -> tuple[CompiledFunction, CompiledFunction]:
        """Structure group ``g``'s one-knot value and derivative functions mapped over
        ``b`` knots (serial), built on first use and kept: what a window evaluates its
        knots of that structure with."""
        key = (g, b)
        if key not in self._window_maps:
            group = self.groups[g]
            self._window_maps[key] = (CompiledFunction(group.calc.map(b, "serial"), batch=b),
                                      CompiledFunction(group.diff.map(b, "serial"), batch=b))
        return self._window_maps[key]

    def knot_group(self, k: int) -> tuple[int, int]:
        """``(group, row)``: knot ``k``'s structure group (index into ``groups``, the order of
        :meth:`native`'s structures) and its row in that group's parameters."""
        self._check_knot_index(k)
        return int(self._group_of[k]), int(self._row_of[k])

    # -- knot parameters ----------------------------------------------------------------
    def knot_parameters(self, k: int) -> np.ndarray:
        """A copy of knot ``k``'s parameter vector (its references; ``k == T``: terminal).

        The layout is the knot structure's ``functions().params`` (named slices).
        """
        self._check_knot_index(k)
        return self.groups[self._group_of[k]].params[self._row_of[k]].copy()

    def set_knot_parameters(self, k: int, p: np.ndarray) -> None:
        """Replace knot ``k``'s parameter vector (e.g. shifted references, multipliers).

        Written in place into the evaluator's parameter storage, which every evaluation
        path (batched calls, the native rollout) reads at each call: the next evaluation
        sees the new values, nothing is recompiled. The problem's :class:`Knot` objects are
        not changed. Raises ValueError for a wrong size or non-finite values.
        """
        self._check_knot_index(k)
        g = self.groups[self._group_of[k]]
        p = np.asarray(p, dtype=float).reshape(-1)
        if p.shape != (g.params.shape[1],):
            raise ValueError(f"knot {k} takes {g.params.shape[1]} parameters, got {p.size}")
        if not np.all(np.isfinite(p)):
            bad = np.flatnonzero(~np.isfinite(p)).tolist()
            raise ValueError(f"knot {k}: parameters {bad} are not finite")
        row = self._row_of[k]
        g.params[row] = p
        g.seen[row] = False  # a value cached for the old parameters is stale

    def shift_constants(self) -> np.ndarray:
        """Per knot (``T + 1``): the constant an augmented-Lagrangian cost omits from each
        knot's terms (:meth:`rh5opt.compiled.constrained.ConstrainedProblem.shift_constants`);
        a problem without constraint rows omits none: zeros."""
        return np.zeros(self.T + 1)

    def _check_knot_index(self, k: int) -> None:
        if not (isinstance(k, (int, np.integer)) and 0 <= k <= self.T):
            raise ValueError(f"knot index must be an integer in 0..{self.T}, not {k!r}")

    # -- state manifold ---------------------------------------------------------------
    def integrate(self, x: np.ndarray, dx: np.ndarray) -> np.ndarray:
        nq, nv = self.nq, self.model.nv
        return np.concatenate([pin.integrate(self.model, x[:nq], dx[:nv]), x[nq:] + dx[nv:]])

    def difference(self, x0: np.ndarray, x1: np.ndarray) -> np.ndarray:
        nq = self.nq
        return np.concatenate([pin.difference(self.model, x0[:nq], x1[:nq]), x1[nq:] - x0[nq:]])

    # -- evaluation ---------------------------------------------------------------------
    def calc_knot(self, k: int, x: np.ndarray, u: np.ndarray | None):
        g = self.groups[self._group_of[k]]
        row = self._row_of[k]
        u = self._empty if u is None else u
        out = g.calc_one(x, u, g.params[row])
        cost = float(out[1][0])
        g.seen_x[row] = x
        g.seen_u[row] = u
        g.seen_xnext[row] = out[0]
        g.seen_cost[row] = cost
        nv = g.seen_d.shape[1] - out[3].size
        g.seen_d[row, :nv] = out[4]
        g.seen_d[row, nv:] = out[3]
        g.seen[row] = True
        return (None if k == self.T else out[0]), cost

    def _stack(self, g: StructureGroup, xs, us):
        X = np.array([xs[i] for i in g.indices])
        nu = g.structure.nu
        U = np.array([us[i] if i < self.T else self._empty for i in g.indices]).reshape(len(g.indices), nu)
        return X, U

    def calc_all(self, xs, us):
        xnexts: list = [None] * self.T
        costs = np.zeros(self.T + 1)
        for g in self.groups:
            X, U = self._stack(g, xs, us)
            out = g.calc_all(X, U, g.params)
            costs[g.indices] = out[1].reshape(-1)
            for row, i in enumerate(g.indices):
                if i < self.T:
                    xnexts[i] = out[0][row].copy()
        return xnexts, costs

    def evaluate_all(self, xs, us) -> dict:
        """Values of every knot: next states, costs, weighted cost terms and contact forces."""
        out: dict = {"xnext": [None] * self.T, "cost": np.zeros(self.T + 1),
                     "terms": [None] * (self.T + 1), "forces": [None] * (self.T + 1)}
        for g in self.groups:
            X, U = self._stack(g, xs, us)
            res = g.calc_all(X, U, g.params)
            for row, i in enumerate(g.indices):
                if i < self.T:
                    out["xnext"][i] = res[0][row].copy()
                out["cost"][i] = res[1][row, 0] if res[1].ndim == 2 else res[1][row]
                out["terms"][i] = dict(zip(g.functions.cost_names,
                                           np.array(res[2][row]).reshape(-1)))
                out["forces"][i] = np.array(res[3][row]).reshape(-1)
        return out

    def calc_diff_all(self, xs, us) -> KnotDerivatives:
        T = self.T
        out = KnotDerivatives.empty(T)
        xnext, cost, Fz, Lz, Lzz = out.xnext, out.cost, out.Fz, out.Lz, out.Lzz
        for g in self.groups:
            X, U = self._stack(g, xs, us)
            n = len(g.indices)
            if g.seen.all() and np.array_equal(X, g.seen_x) and np.array_equal(U, g.seen_u):
                xn, c, D = g.seen_xnext, g.seen_cost, g.seen_d
            else:
                val = g.calc_all(X, U, g.params)
                xn, c = val[0], val[1].reshape(-1)
                D = np.hstack([val[4].reshape(n, -1), val[3].reshape(n, -1)])
            F = g.functions
            blocks = dict(zip(F.blocks, g.diff_all(X, U, g.params, D)))
            der = knot_derivatives(F, blocks)
            for row, i in enumerate(g.indices):
                cost[i] = c[row]
                if i < T:
                    xnext[i] = xn[row].copy()
                    Fz[i], Lz[i], Lzz[i] = der.Fz[row], der.Lz[row], der.Lzz[row]
                else:
                    Lz[i], Lzz[i] = der.Lz[row], der.Lzz[row]
        return out
