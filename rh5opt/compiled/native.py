"""The one binding of a compiled problem to the native runtime.

Everything that hands rh5opt's compiled knots to the C runtime goes through here: the
whole solve of a :class:`~rh5opt.compiled.problem.CompiledProblem` (:func:`bind_problem`),
a receding horizon's window of it (:func:`bind_window`, the same structures plus the
window's terminal), the line-search rollout (:func:`bind_rollout`) and the hard
constraints of the C outer loop (:func:`bind_constraints`). The exported C
program (:mod:`rh5opt.export.c_solver`) reads the same
:class:`~rh5opt.compiled.description.ProblemDescription` and the same
:func:`manifold_functions`, generating C source where this module resolves symbols.

Each knot structure's value function ``calc(x, u, p) -> (xnext, cost, costs, forces, a)``
and derivative-block function are compiled libraries (``rh5opt.codegen``); the runtime
calls their C symbols (:class:`~rh5opt.runtime.rollout.CasadiSymbol`), which read and
write dense arrays: :func:`dense_symbol` is the one check of that. The
configuration-space ``integrate``/``difference`` (Pinocchio's, free-flyer SE(3) included)
are generated from :mod:`rh5opt.symbolic` and compiled once per robot model.
"""

from __future__ import annotations

import warnings
import casadi as ca
import numpy as np

from rh5opt import symbolic
from rh5opt.codegen import compile_functions
from rh5opt.codegen.compiler import FAST_FLAGS
from rh5opt.codegen.build import CodegenWarning
from rh5opt.knots import KnotFunctions
from rh5opt.runtime.library import NativeUnavailable, warn_once
from rh5opt.runtime.rollout import CasadiSymbol, KnotBinding, NativeRollout
from rh5opt.runtime.outer_solve import ConstraintSet, NativeConstraints
from rh5opt.runtime.whole_solve import NativeProblem, StructureBinding, param_row_addresses

#: The manifold functions are tiny (a few hundred operations): -O2 costs little (gcc: ~0.5 s
#: of CPU each, which a first run waited for before they were tiered like the knot functions:
#: the fast tier, tcc in ~0.01 s, at once, -O2 in the background).
MANIFOLD_FLAGS = ("-O2",)

#: Knot kinds the C runtime has (``rh5_structure.kind``).
NATIVE_KINDS = ("running", "impulse", "terminal")


def manifold_functions(model, nq: int, nv: int) -> tuple[ca.Function, ca.Function]:
    """``state_integrate(x, dx) = x ⊕ dx`` and ``state_difference(x0, x1) = x1 ⊖ x0`` on
    states ``x = (q, v)``: Pinocchio's configuration geometry on ``q``, plain on ``v``."""
    x, x1 = ca.SX.sym("x", nq + nv), ca.SX.sym("x1", nq + nv)
    dx = ca.SX.sym("dx", 2 * nv)
    plus = ca.vertcat(symbolic.integrate(model, x[:nq], dx[:nv]), x[nq:] + dx[nv:])
    minus = ca.vertcat(symbolic.difference(model, x[:nq], x1[:nq]), x1[nq:] - x[nq:])
    return (ca.Function("state_integrate", [x, dx], [plus], ["x", "dx"], ["xnext"]),
            ca.Function("state_difference", [x, x1], [minus], ["x0", "x1"], ["dx"]))


def dense_symbol(function: ca.Function, what: str = "") -> CasadiSymbol:
    """The C symbol of a compiled function whose outputs are all dense (what the runtime
    reads); NativeUnavailable otherwise (sparse output, interpreted function)."""
    for j in range(function.n_out()):
        if not function.sparsity_out(j).is_dense():
            raise NativeUnavailable(f"output {j} of {what}{function.name()!r} is sparse")
    return CasadiSymbol.of(function)


def structure_binding(F: KnotFunctions, n_params: int, what: str = "") -> StructureBinding:
    """One compiled knot structure as ``rh5_structure`` reads it."""
    if F.kind not in NATIVE_KINDS:
        raise NativeUnavailable(f"the C solver has no {F.kind!r} knots")
    return StructureBinding(
        calc=dense_symbol(F.calc, what), diff=dense_symbol(F.diff, what), kind=F.kind,
        nv=F.nv, nc=F.nc, nu=F.nu if F.kind == "running" else 0, dt=float(F.dt),
        n_params=int(n_params), blocks=tuple(F.blocks), patterns=F.patterns)


def _manifold_symbols(cp) -> tuple[CasadiSymbol, CasadiSymbol]:
    cache = getattr(cp, "manifold_cache", None)  # CompiledProblem's, shared by retimed copies
    if cache is not None and "symbols" in cache:
        return cache["symbols"]
    symbols = _compile_manifold(cp)
    if cache is not None:
        cache["symbols"] = symbols
    return symbols


def _compile_manifold(cp) -> tuple[CasadiSymbol, CasadiSymbol]:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CodegenWarning)  # interpreted: detected below
        compiled = compile_functions(list(manifold_functions(cp.model, cp.nq, cp.model.nv)),
                                     flags=MANIFOLD_FLAGS, verbose=cp.verbose,
                                     fast_flags=FAST_FLAGS)
    return CasadiSymbol.of(compiled[0]), CasadiSymbol.of(compiled[1])


def _unavailable(key: str, exc: NativeUnavailable, what: str, cost: str) -> None:
    warn_once(f"{key}:{exc}", f"rh5opt: {what} is unavailable ({exc}); {cost}", stacklevel=5)


# ---------------------------------------------------------------------- whole problem
def bind_problem(cp) -> NativeProblem | None:
    """The :class:`~rh5opt.runtime.whole_solve.NativeProblem` of ``cp`` (its parameter rows are
    views of ``cp``'s storage), or None (with the reason as a warning, once)."""
    try:
        integrate, difference = _manifold_symbols(cp)
        structures = [structure_binding(g.functions, g.params.shape[1]) for g in cp.groups]
    except NativeUnavailable as exc:
        _unavailable("whole-solve", exc, "the native whole solve",
                     "the solvers run the Python reference, ~2.6-2.8x slower per solve (W2, J2)")
        return None
    d = cp.description  # its parameter rows are the groups' storage
    rows = d.rows_by_knot()  # written in place by set_knot_parameters, never moved
    return NativeProblem(T=cp.T, nx=cp.nx, ndx=cp.ndx, x0=cp.x0, structures=structures,
                         structure_of=np.array(d.structure_of, dtype=np.intc),
                         params=rows, param_addresses=param_row_addresses(rows),
                         integrate=integrate, difference=difference, threads=cp.threads,
                         nus=list(cp.nus), bounded=list(cp.bounded), u_lb=list(cp.u_lb),
                         u_ub=list(cp.u_ub))


# ------------------------------------------------------------------------- windows
class WindowBinding:
    """The C runtime's view of one receding-horizon window: the whole problem's structures
    plus the window terminal's, bound once; :meth:`problem` gives the
    :class:`~rh5opt.runtime.whole_solve.NativeProblem` of the window's current position (a new
    object when the window's sequence of structures changed, the same one with fresh
    parameter rows otherwise)."""

    def __init__(self, whole: NativeProblem, terminal: KnotFunctions, n_params: int) -> None:
        self.whole = whole
        self.structures = [*whole.structures,
                           structure_binding(terminal, n_params, "the window terminal's ")]
        self._current: NativeProblem | None = None
        self._key: tuple | None = None

    def problem(self, window) -> NativeProblem:
        w = window
        # views of the parent's parameter storage (written in place by its
        # set_knot_parameters) and of the window's terminal parameters: the solver copies
        # them into its workspace before every solve, so none is copied here
        rows = self.whole.params
        params = [rows[r] for r in w.rows]
        terminal = w.terminal_parameters
        params.append(terminal)
        addresses = np.empty(w.T + 1, dtype=np.uintp)  # the whole's, not read row by row
        whole = self.whole.param_addresses
        if whole is None:
            whole = self.whole.param_addresses = param_row_addresses(rows)
        addresses[:w.T] = whole[w.rows]
        addresses[w.T:] = param_row_addresses([terminal])
        key = (w.threads, *w.structure_of)
        if key == self._key and self._current is not None:
            self._current.params = params
            self._current.param_addresses = addresses
            self._current.x0 = w.x0
            return self._current
        structure_of = np.array([*w.structure_of, len(self.structures) - 1], dtype=np.intc)
        self._current = NativeProblem(
            T=w.T, nx=w.nx, ndx=w.ndx, x0=w.x0, structures=self.structures,
            structure_of=structure_of, params=params, param_addresses=addresses,
            integrate=self.whole.integrate,
            difference=self.whole.difference, threads=w.threads, nus=list(w.nus),
            bounded=list(w.bounded), u_lb=list(w.u_lb), u_ub=list(w.u_ub))
        self._key = key
        return self._current


def bind_window(window) -> WindowBinding | None:
    """The :class:`WindowBinding` of ``window``, or None (the reason as a warning, once)."""
    whole = window.parent.native()
    if whole is None:
        return None
    try:
        return WindowBinding(whole, window.terminal_functions,
                             window.terminal_structure.param_layout.size)
    except NativeUnavailable as exc:
        _unavailable("window", exc, "the C solve of the horizon window",
                     "the MPC runs the Python reference, ~1.6x slower per update (W2 median)")
        return None


# ------------------------------------------------------------------------- rollout
def bind_rollout(cp) -> NativeRollout | None:
    """The native line-search rollout of ``cp``, or None (the reason as a warning, once).

    The rollout writes each knot's results into ``cp``'s rollout cache (``seen_*`` of the
    knot's group), which is what :meth:`CompiledProblem.calc_knot` would have recorded."""
    try:
        return _bind_rollout(cp)
    except NativeUnavailable as exc:
        _unavailable("rollout", exc, "the native rollout",
                     "the solvers use the Python forward pass, ~32 instead of ~13 µs per "
                     "knot and line-search trial on W2")
        return None


def _bind_rollout(cp) -> NativeRollout:
    integrate, difference = _manifold_symbols(cp)
    bindings: list[KnotBinding | None] = [None] * (cp.T + 1)
    params_keep = []
    for g in cp.groups:
        function = g.calc
        symbol = dense_symbol(function)
        params = np.ascontiguousarray(g.params, dtype=float)
        params_keep.append(params)
        sizes = [function.sparsity_out(i).nnz() for i in range(5)]
        n_a = g.seen_d.shape[1] - sizes[3]
        if sizes[0] != cp.nx or sizes[1] != 1 or sizes[4] != n_a:
            raise NativeUnavailable(f"{function.name()!r} has unexpected output sizes {sizes}")
        for row, t in enumerate(g.indices):
            outputs = (g.seen_xnext[row], g.seen_cost[row:row + 1], None,
                       g.seen_d[row, n_a:], g.seen_d[row, :n_a])
            bindings[int(t)] = KnotBinding(symbol, params[row], outputs, g.seen_x[row],
                                           g.seen_u[row], g.seen[row:row + 1])
    # the parameter rows must outlive the rollout
    return NativeRollout(cp.x0, cp.ndx, cp.nus, bindings, integrate, difference,
                         keep_alive=params_keep)


# ------------------------------------------------------------------ hard constraints
def bind_constraints(cp, groups) -> NativeConstraints | None:
    """The :class:`~rh5opt.runtime.outer_solve.NativeConstraints` of a
    :class:`~rh5opt.compiled.constrained.ConstrainedProblem` ``cp`` (its constraint
    ``groups``: per knot structure the compiled function of one knot and its terms), or
    None (the reason as a warning, once)."""
    try:
        return _bind_constraints(cp, groups)
    except NativeUnavailable as exc:
        _unavailable("outer-loop", exc, "the C outer loop of hard constraints",
                     "the augmented-Lagrangian loop runs in Python around the C inner solves")
        return None


def _bind_constraints(cp, groups) -> NativeConstraints:
    index_of = {id(g.structure): i for i, g in enumerate(cp.groups)}
    sets: list[ConstraintSet | None] = [None] * len(cp.groups)
    for g in groups:
        i = index_of[id(g.structure)]
        s = g.structure
        f = g.one
        nu = s.nu if s.kind == "running" else 0
        nc = cp.groups[i].functions.nc
        sizes = [f.sparsity_in(j).nnz() for j in range(4)]
        if sizes != [cp.nx, nu, s.param_layout.size, nc]:
            raise NativeUnavailable(f"{f.name()!r} has inputs of sizes {sizes}, expected "
                                    f"{[cp.nx, nu, s.param_layout.size, nc]}")
        rows = [t[0] for t in g.terms]
        if f.sparsity_out(0).nnz() != sum(rows):
            raise NativeUnavailable(f"{f.name()!r} has {f.sparsity_out(0).nnz()} rows, its "
                                    f"terms {sum(rows)}")
        sets[i] = ConstraintSet(function=dense_symbol(f), rows=rows,
                                shift_at=[t[1] for t in g.terms], rho_at=[t[2] for t in g.terms],
                                rho0=[t[3] for t in g.terms])
    knots = list(dict.fromkeys(b.knot for b in cp.constraint_blocks))
    return NativeConstraints(sets=sets, knots=knots)
