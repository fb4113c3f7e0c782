"""The robot side of the runtime: bind a :class:`ProblemEvaluator`'s compiled knot
functions and its state manifold to the native rollout (:class:`NativeRollout`) and to
the whole-solve (:class:`~rh5opt.runtime.solver.NativeProblem`).

Each knot structure's value function ``calc(x, u, p) -> (xnext, cost, costs, forces, a)``
is already a compiled library (``rh5opt.codegen``); the rollout calls its C symbol
directly and writes the results into the evaluator's rollout cache (``seen_*`` of the
knot's group), which is what :meth:`ProblemEvaluator.calc_knot` would have recorded. The
configuration-space ``integrate``/``difference`` (Pinocchio's, free-flyer SE(3) included)
are generated from :mod:`rh5opt.symbolic` and compiled once per robot model.
"""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from rh5opt import symbolic
from rh5opt.codegen import compile_functions
from rh5opt.codegen.build import CodegenWarning
from rh5opt.runtime.library import NativeUnavailable, warn_once
from rh5opt.runtime.rollout import CasadiSymbol, KnotBinding, NativeRollout

if TYPE_CHECKING:
    from rh5opt.evaluator import ProblemEvaluator

#: The manifold functions are tiny (a few hundred operations): -O2 costs nothing.
MANIFOLD_FLAGS = ("-O2",)


def manifold_functions(model, nq: int, nv: int) -> tuple[ca.Function, ca.Function]:
    """``state_integrate(x, dx) = x ⊕ dx`` and ``state_difference(x0, x1) = x1 ⊖ x0`` on
    states ``x = (q, v)``: Pinocchio's configuration geometry on ``q``, plain on ``v``."""
    x, x1 = ca.SX.sym("x", nq + nv), ca.SX.sym("x1", nq + nv)
    dx = ca.SX.sym("dx", 2 * nv)
    plus = ca.vertcat(symbolic.integrate(model, x[:nq], dx[:nv]), x[nq:] + dx[nv:])
    minus = ca.vertcat(symbolic.difference(model, x[:nq], x1[:nq]), x1[nq:] - x[nq:])
    return (ca.Function("state_integrate", [x, dx], [plus], ["x", "dx"], ["xnext"]),
            ca.Function("state_difference", [x, x1], [minus], ["x0", "x1"], ["dx"]))


def build_native_rollout(ev: ProblemEvaluator) -> NativeRollout | None:
    """The native rollout of ``ev``, or None (with the reason as a warning) if unavailable."""
    try:
        return _build(ev)
    except NativeUnavailable as exc:
        warn_once(f"rollout:{exc}", f"rh5opt: the native rollout is unavailable ({exc}); "
                  "the solvers use the Python forward pass, ~32 instead of ~13 µs per knot and "
                  "line-search trial on W2", stacklevel=4)
        return None


def _manifold_symbols(ev: ProblemEvaluator) -> tuple[CasadiSymbol, CasadiSymbol]:
    nq, nv = ev.nq, ev.model.nv
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CodegenWarning)  # interpreted: detected below
        compiled = compile_functions(list(manifold_functions(ev.model, nq, nv)),
                                     flags=MANIFOLD_FLAGS, verbose=ev.verbose)
    return CasadiSymbol.of(compiled[0]), CasadiSymbol.of(compiled[1])


def build_native_problem(ev: ProblemEvaluator):
    """The :class:`~rh5opt.runtime.solver.NativeProblem` of ``ev``, or None (with the
    reason as a warning, once) if unavailable."""
    try:
        return _build_problem(ev)
    except NativeUnavailable as exc:
        warn_once(f"whole-solve:{exc}", f"rh5opt: the native whole solve is unavailable "
                  f"({exc}); FDDP runs its Python loop over the native kernels, ~1.4-1.7x "
                  "slower per solve (W2, J2)", stacklevel=4)
        return None


def _build_problem(ev: ProblemEvaluator):
    from rh5opt.runtime.solver import NativeProblem, StructureBinding

    integrate, difference = _manifold_symbols(ev)
    structures = []
    structure_of = np.zeros(ev.T + 1, dtype=np.intc)
    params: list = [None] * (ev.T + 1)
    for i, g in enumerate(ev.groups):
        F = g.functions  # compiled, with the structure's layout (no symbolic build)
        if F.kind not in ("running", "impulse", "terminal"):
            raise NativeUnavailable(f"the C solver has no {F.kind!r} knots")
        for function in (g.calc_one.function, g.diff_one):
            for j in range(function.n_out()):
                if not function.sparsity_out(j).is_dense():
                    raise NativeUnavailable(f"output {j} of {function.name()!r} is sparse")
        calc, diff = CasadiSymbol.of(g.calc_one.function), CasadiSymbol.of(g.diff_one)
        structures.append(StructureBinding(
            calc=calc, diff=diff, kind=F.kind, nv=F.nv, nc=F.nc,
            nu=F.nu if F.kind == "running" else 0, dt=float(F.dt),
            n_params=int(g.params.shape[1]), blocks=tuple(F.blocks)))
        for row, t in enumerate(g.indices):
            structure_of[int(t)] = i
            params[int(t)] = g.params[row]
    return NativeProblem(T=ev.T, nx=ev.nx, ndx=ev.ndx, x0=ev.x0, structures=structures,
                         structure_of=structure_of, params=params, integrate=integrate,
                         difference=difference, threads=ev.threads)


def _build(ev: ProblemEvaluator) -> NativeRollout:
    integrate, difference = _manifold_symbols(ev)
    bindings: list[KnotBinding | None] = [None] * (ev.T + 1)
    params_keep = []
    for g in ev.groups:
        function = g.calc_one.function
        for i in range(function.n_out()):
            if not function.sparsity_out(i).is_dense():
                raise NativeUnavailable(f"output {i} of {function.name()!r} is sparse")
        symbol = CasadiSymbol.of(function)
        params = np.ascontiguousarray(g.params, dtype=float)
        params_keep.append(params)
        sizes = [function.sparsity_out(i).nnz() for i in range(5)]
        n_a = g.seen_d.shape[1] - sizes[3]
        if sizes[0] != ev.nx or sizes[1] != 1 or sizes[4] != n_a:
            raise NativeUnavailable(f"{function.name()!r} has unexpected output sizes {sizes}")
        for row, t in enumerate(g.indices):
            outputs = (g.seen_xnext[row], g.seen_cost[row:row + 1], None,
                       g.seen_d[row, n_a:], g.seen_d[row, :n_a])
            bindings[int(t)] = KnotBinding(symbol, params[row], outputs, g.seen_x[row],
                                           g.seen_u[row], g.seen[row:row + 1])
    # the parameter rows must outlive the rollout
    return NativeRollout(ev.x0, ev.ndx, ev.nus, bindings, integrate, difference,
                         keep_alive=params_keep)
