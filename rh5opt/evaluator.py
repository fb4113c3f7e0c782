"""A :class:`Problem` as the solvers see it: compiled, batched knot evaluation.

``ProblemEvaluator`` implements :class:`rh5opt.solvers.problem.KnotProblem`. For every knot
structure of the problem it compiles (once; cached on disk by ``rh5opt.codegen``) the value
function and the derivative-block function of one knot. The value function serves the
sequential rollout of the line search; both are mapped over all knots of the structure
(CasADi ``map`` of the compiled function: a loop in C++, as fast as compiling the map, and
the libraries do not depend on the number of knots), so that ``calc_diff_all`` costs one
call per structure, followed by the batched KKT/chain-rule assembly of
:mod:`rh5opt.knots.assembly`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from .codegen import CompiledFunction
from .codegen.compiler import TUNE_FLAG, find_compiler, flags_error
from .knots import KnotFunctions, KnotModel, assemble
from .knots.compiled import compile_structures
from .problem import Problem
from .solvers.problem import KnotDerivatives

#: Compiler flags for knot functions. ``-O1`` compiles a 70k-instruction knot function in
#: ~8 s where ``-O2`` takes ~55 s, and ran as fast within the noise of this machine
#: (30–35 µs per W2 double-support derivative evaluation either way). ``-march=native``
#: (AVX2/AVX-512, FMA) makes the J2 solve ~10 % faster at the same compile time (0.95 vs
#: 1.06 s, same iterates to the last printed digit); its libraries are keyed by the CPU.
KNOT_FLAGS = ("-O1", TUNE_FLAG)
#: What :func:`knot_flags` falls back to where the compiler rejects ``-march=native``.
PORTABLE_KNOT_FLAGS = ("-O1",)


def knot_flags() -> tuple[str, ...]:
    """:data:`KNOT_FLAGS` if the compiler accepts them, else :data:`PORTABLE_KNOT_FLAGS`
    (with a warning, once, of what that costs)."""
    cc, _ = find_compiler()
    if cc is None:  # no compiling at all: the interpreter's own warning says so
        return KNOT_FLAGS
    error = flags_error(cc, KNOT_FLAGS)
    if error is None:
        return KNOT_FLAGS
    from .runtime.library import warn_once

    warn_once("knot-march", f"rh5opt: knot functions are compiled without {TUNE_FLAG} "
              f"({cc.identity.split(' | ')[0]}: {error}); they run ~10 % slower")
    return PORTABLE_KNOT_FLAGS


@dataclass
class _Group:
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
    # The compiled one-knot functions the maps above are made of (calc, diff), for
    # evaluators of sub-chains of the problem (rh5opt.mpc.horizon), which map them anew.
    base: tuple | None = None

    @property
    def diff_one(self):
        """The compiled diff of one knot (casadi External)."""
        return self.base[1]

    def allocate(self, nx: int) -> None:
        n, F = len(self.indices), self.functions
        self.seen_x = np.zeros((n, nx))
        self.seen_u = np.zeros((n, self.structure.nu))
        self.seen_xnext = np.zeros((n, nx))
        self.seen_cost = np.zeros(n)
        self.seen_d = np.zeros((n, self.structure.model.nv * (self.structure.kind != "terminal")
                                + F.nc))
        self.seen = np.zeros(n, dtype=bool)


class ProblemEvaluator:
    """Compiled evaluation of a problem's knots (the solver protocol ``KnotProblem``)."""

    def __init__(self, problem: Problem, *, threads: int = 1, verbose: bool = True):
        if threads not in (1, 2):
            raise ValueError(f"threads must be 1 or 2, not {threads}")
        self.problem = problem
        robot = problem.robot
        self.model = robot.model
        self.x0 = problem.x0.copy()
        self.threads = threads
        self.T = problem.T
        self.nx = robot.nq + robot.nv
        self.ndx = 2 * robot.nv
        self.nus = [k.structure.nu for k in problem.knots]
        self.u_lb, self.u_ub = problem.control_limits()
        t0 = time.perf_counter()
        knots = problem.all_knots
        by_structure: dict[int, list[int]] = {}
        for i, k in enumerate(knots):
            by_structure.setdefault(id(k.structure), []).append(i)
        structures = [knots[ids[0]].structure for ids in by_structure.values()]
        # a structure seen before is loaded by its description's key, without a build
        compiled = compile_structures(structures, flags=knot_flags(), verbose=verbose)
        plans = [(s, np.array(ids), np.array([knots[i].parameter_vector() for i in ids]))
                 for s, ids in zip(structures, by_structure.values())]
        self.groups: list[_Group] = []
        self._group_of = np.zeros(len(knots), dtype=int)
        self._row_of = np.zeros(len(knots), dtype=int)
        for g, (s, ids, params) in enumerate(plans):
            F = compiled[g]
            calc, diff = F.calc, F.diff
            n = len(ids)
            mode = ("thread", threads) if threads == 2 and n > 1 else ("serial",)
            self.groups.append(_Group(s, ids, params, CompiledFunction(calc),
                                      CompiledFunction(calc.map(n, *mode), batch=n),
                                      CompiledFunction(diff.map(n, *mode), batch=n), F,
                                      base=(calc, diff)))
            self.groups[-1].allocate(self.nx)
            self._group_of[ids] = g
            self._row_of[ids] = np.arange(len(ids))
        self.build_time = time.perf_counter() - t0
        nq = robot.nq
        self.nq = nq
        self._empty = np.zeros(0)
        self.verbose = verbose
        self._rollout: object = None  # NativeRollout once built, False if unavailable
        self._native_problem: object = None  # NativeProblem once built, False if unavailable

    def native_rollout(self):
        """The compiled line-search rollout (:class:`~rh5opt.runtime.rollout.NativeRollout`),
        or None where it cannot be had (no compiler, interpreted knot functions).

        Optional solver protocol method. The rollout calls each structure's compiled value
        function and records its results in the same rollout cache as :meth:`calc_knot`.
        Built on first use; the state manifold's integrate/difference are compiled then.
        """
        if self._rollout is None:
            # imported lazily: it loads the native kernels, which most uses never need
            from .runtime.robot_rollout import build_native_rollout

            self._rollout = build_native_rollout(self) or False
        return self._rollout or None

    def native_problem(self):
        """The problem as the runtime's whole-solve sees it
        (:class:`~rh5opt.runtime.solver.NativeProblem`: every structure's compiled calc
        and diff, the knots' parameter rows, the state manifold), or None where it cannot
        be had (no compiler, interpreted knot functions; a warning says why).

        Optional solver protocol method: FDDP and box-FDDP then make one C call per solve.
        The parameters are read from this evaluator's storage at every solve, so
        :meth:`set_knot_parameters` applies to the next solve.
        """
        if self._native_problem is None:
            from .runtime.robot_rollout import build_native_problem

            self._native_problem = build_native_problem(self) or False
        return self._native_problem or None

    def knot_group(self, k: int) -> tuple[int, int]:
        """``(group, row)``: knot ``k``'s structure group (index into ``groups``, the order of
        :meth:`native_problem`'s structures) and its row in that group's parameters."""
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

    def _stack(self, g: _Group, xs, us):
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
        xnext: list = [None] * T
        cost = np.zeros(T + 1)
        Fz: list = [None] * T
        Lz: list = [None] * (T + 1)
        Lzz: list = [None] * (T + 1)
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
            der = assemble(F, blocks)
            for row, i in enumerate(g.indices):
                cost[i] = c[row]
                if i < T:
                    xnext[i] = xn[row].copy()
                    Fz[i], Lz[i], Lzz[i] = der.Fz[row], der.Lz[row], der.Lzz[row]
                else:
                    Lz[i], Lzz[i] = der.Lz[row], der.Lzz[row]
        return KnotDerivatives(xnext=xnext, cost=cost, Fz=Fz, Lz=Lz, Lzz=Lzz)
