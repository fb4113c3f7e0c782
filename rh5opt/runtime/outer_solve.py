"""The augmented-Lagrangian outer loop of hard constraints in one call of the runtime
(``csrc/outer.c``).

:class:`NativeConstraints` describes the constraints the way the C loop reads them
(``rh5_outer_problem`` of ``csrc/rh5_runtime.h``): per knot structure of the
:class:`~rh5opt.runtime.whole_solve.NativeProblem`, the compiled constraint function of one
knot ``c(x, u, p, forces)`` and, per constraint term, its rows, the parameter slots of its
shifts and penalties and its initial penalty; the knots that carry constraints, in the
order of the outer loop's blocks. A constrained problem offers it with
``problem.native_constraints()`` (:class:`~rh5opt.compiled.constrained.ConstrainedProblem`,
bound by :func:`rh5opt.compiled.native.bind_constraints`).

:class:`NativeOuterSolver` holds one inner solver (:class:`~rh5opt.runtime.whole_solve.NativeSolver`)
and the outer loop's numpy-owned workspace (the C code allocates nothing) and runs
``rh5_outer_solve``: every inner box-FDDP solve, multiplier and penalty update, polish and
infeasibility test in one call. :class:`rh5opt.solvers.AugmentedLagrangian` (Python) stays
the reference it is tested against (tests/test_outer_native.py), and uses it as its
default where the problem offers it (``implementation``).
"""

from __future__ import annotations

import ctypes
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from rh5opt.runtime.arrays import address as _address
from rh5opt.runtime.rollout import CasadiSymbol
from rh5opt.runtime.whole_solve import STATUS, CFunction, Iteration, NativeProblem, NativeSolver

#: rh5_outer_solve's status codes and the names ConstrainedSolveResult uses
#: (``inner_failed``: an inner solve met a KKT matrix the C assembly cannot factor, or a
#: function error; the Python loop, which redoes such a solve in Python, then takes over).
OUTER_STATUS = {0: "converged", 1: "max_iter", 3: "nan", 6: "inner_failed", 7: "infeasible",
                8: "stopped", 9: "max_outer", -1: "bad_input"}
#: ``rh5_outer_iteration.update``.
UPDATES = {0: "none", 1: "multipliers", 2: "penalties", 3: "polish"}


@dataclass
class ConstraintSet:
    """The constraint terms of one knot structure (``rh5_constraints``)."""

    function: CasadiSymbol       # c(x, u, p, forces) -> the terms' rows, stacked
    rows: list[int]              # per term
    shift_at: list[int]          # per term: its shifts' offset in the parameter vector
    rho_at: list[int]            # per term: its penalties' offset
    rho0: list[float]            # per term: the initial penalty


@dataclass
class NativeConstraints:
    """``rh5_outer_problem`` without its settings: a :class:`ConstraintSet` (or None) per
    structure of the problem's native view, and the constrained knots in block order."""

    sets: list[ConstraintSet | None]
    knots: list[int]
    keep: list = field(default_factory=list)


class _Constraints(ctypes.Structure):
    _fields_ = [("fn", CFunction), ("n_terms", ctypes.c_int), ("rows", ctypes.c_void_p),
                ("shift_at", ctypes.c_void_p), ("rho_at", ctypes.c_void_p),
                ("rho0", ctypes.c_void_p)]


#: rh5_outer_settings, by field, in order (AugmentedLagrangian's argument names).
SETTINGS = ("th_viol", "th_stop", "th_stop_initial", "stop_factor", "rho_factor", "rho_max",
            "rho_stall", "stall_ratio")


class _Settings(ctypes.Structure):
    _fields_ = [(name, ctypes.c_double) for name in SETTINGS] + [
        ("stall_outer", ctypes.c_int), ("max_outer", ctypes.c_int)]


class _OuterProblem(ctypes.Structure):
    _fields_ = [("sets", ctypes.c_void_p), ("n_knots", ctypes.c_int), ("knots", ctypes.c_void_p),
                ("log_capacity", ctypes.c_int), ("settings", _Settings)]


class OuterIteration(ctypes.Structure):
    """``rh5_outer_iteration``: one outer iteration of the C loop (see OuterRecord)."""

    _fields_ = [(name, ctypes.c_double) for name in (
        "inner_tolerance", "stop", "cost", "objective", "max_violation", "primal_residual",
        "rho_max", "time")] + [(name, ctypes.c_int) for name in (
            "inner_iterations", "inner_status", "rho_increased", "update")]


class _OuterResult(ctypes.Structure):
    _fields_ = [(name, ctypes.c_int) for name in (
        "status", "outer_iterations", "iterations", "inner_status")] + [
        (name, ctypes.c_double) for name in ("cost", "objective", "max_violation",
                                            "primal_residual")] + [
        ("worst_block", ctypes.c_int), ("worst_row", ctypes.c_int)] + [
        (name, ctypes.c_double) for name in ("residual_before", "residual_now", "rho_then",
                                            "rho_now")]


@dataclass
class NativeOuterOutcome:
    """What one ``rh5_outer_solve`` returned (arrays are copies; per-row arrays in block
    order)."""

    status: str
    outer_iterations: int
    iterations: int
    inner_status: str
    cost: float
    objective: float
    max_violation: float
    primal_residual: float
    worst_block: int
    worst_row: int
    residual_before: float
    residual_now: float
    rho_then: float
    rho_now: float
    outer: list[dict]
    log: list[dict]
    constraints: np.ndarray
    multipliers: np.ndarray
    penalties: np.ndarray
    xs: np.ndarray
    us: np.ndarray
    inner_is_feasible: bool
    inner_stop: float
    inner_gap_norm: float
    params: dict[int, np.ndarray]   # the constrained knots' parameter rows at the end
    failed_knot: int


class NativeOuterSolver:
    """One C outer loop over one C inner solver, for ``problem`` and ``constraints``.

    Args:
        problem, constraints: the native views (:class:`NativeProblem`,
            :class:`NativeConstraints`).
        settings: the inner solver's ``rh5_settings`` by field name (as
            :class:`~rh5opt.runtime.whole_solve.NativeSolver`).
        outer: the outer loop's settings by :data:`SETTINGS` name plus ``stall_outer`` and
            ``max_outer`` (missing ones: ``rh5_outer_settings_default``).
        log_capacity: inner iterations of one hard solve (a longer one re-creates it).
    """

    def __init__(self, problem: NativeProblem, constraints: NativeConstraints, settings: dict,
                 outer: dict, *, box: bool = True, log_capacity: int = 1000) -> None:
        self.inner = NativeSolver(problem, settings, box=box, log_capacity=log_capacity)
        self.lib = self.inner.lib
        self.problem = problem
        self.constraints = constraints
        self._outer_settings = dict(outer)
        self._workspace: np.ndarray | None = None
        self._build(log_capacity)

    def _build(self, log_capacity: int) -> None:
        self.inner.reserve(log_capacity)
        c = self.constraints
        keep: list = []
        sets = (_Constraints * len(self.problem.structures))()
        for i, cs in enumerate(c.sets):
            if cs is None:
                continue
            arrays = [np.ascontiguousarray(cs.rows, dtype=np.intc),
                      np.ascontiguousarray(cs.shift_at, dtype=np.intc),
                      np.ascontiguousarray(cs.rho_at, dtype=np.intc),
                      np.ascontiguousarray(cs.rho0, dtype=float)]
            keep += arrays
            sets[i] = _Constraints(CFunction.of(cs.function), len(cs.rows),
                                   *(_address(a) for a in arrays))
        knots = np.ascontiguousarray(c.knots, dtype=np.intc)
        settings = _Settings()
        self.lib.rh5_outer_settings_default(ctypes.byref(settings))
        for name, value in self._outer_settings.items():
            setattr(settings, name, value)
        op = _OuterProblem(ctypes.addressof(sets), len(knots), _address(knots) if knots.size else 0,
                           int(log_capacity), settings)
        keep += [sets, knots, op]
        cp = self.inner.c_problem
        blocks = ctypes.c_int64()
        rows = self.lib.rh5_outer_rows(ctypes.byref(cp), ctypes.byref(op), ctypes.byref(blocks))
        size = self.lib.rh5_outer_workspace_size(ctypes.byref(cp), ctypes.byref(op))
        if rows < 0 or size < 0:
            raise ValueError("the C outer loop rejects this constraint description or its "
                             "settings")
        if self._workspace is None or self._workspace.nbytes < size + 8:
            self._workspace = np.zeros(size // 8 + 1)
        handle = ctypes.c_void_p()
        code = self.lib.rh5_outer_init(_address(self._workspace), self._workspace.nbytes,
                                       ctypes.byref(cp), ctypes.byref(op),
                                       ctypes.c_void_p(self.inner.handle), ctypes.byref(handle))
        if code != 0:
            raise ValueError(f"rh5_outer_init failed: {STATUS.get(code, code)}")
        self._handle = handle.value
        self._keep = keep
        self.rows = int(rows)
        self.log_capacity = int(log_capacity)

    def solve(self, xs: Sequence[np.ndarray], us: Sequence[np.ndarray], *, is_feasible: bool,
              max_iter: int, init_reg: float) -> NativeOuterOutcome:
        """One hard solve from ``(xs, us)``; ``init_reg < 0``: the inner ``reg_min``."""
        if max_iter > self.log_capacity:
            self._build(max_iter)
        inner, lib, h, p = self.inner, self.lib, self._handle, self.problem
        for t, row in enumerate(p.params):  # the problem's parameters may have changed
            if lib.rh5_solver_set_params(inner.handle, t,
                                         _address(np.ascontiguousarray(row, dtype=float))):
                raise ValueError(f"knot {t}: non-finite parameters")
        x0 = np.ascontiguousarray(p.x0, dtype=float)
        if lib.rh5_solver_set_x0(inner.handle, _address(x0)):
            raise ValueError("x0 holds non-finite values")
        X = np.ascontiguousarray(np.concatenate([np.asarray(x, dtype=float).ravel() for x in xs]))
        if X.size != (p.T + 1) * p.nx:
            raise ValueError(f"xs holds {X.size} values, expected {(p.T + 1) * p.nx}")
        U = np.zeros(max(inner.nu_total, 1))
        if inner.nu_total:
            U[:inner.nu_total] = np.concatenate([np.asarray(u, dtype=float).ravel() for u in us])
        code = lib.rh5_outer_solve(h, _address(X), _address(U), int(bool(is_feasible)),
                                   int(max_iter), float(init_reg))
        if code == -1:
            raise ValueError("the hard solve's inputs hold non-finite values or max_iter < 1")
        r = _OuterResult()
        lib.rh5_outer_result_get(h, ctypes.byref(r))
        outer_ptr = ctypes.cast(lib.rh5_outer_log(h), ctypes.POINTER(OuterIteration))
        outer = [{name: getattr(outer_ptr[i], name) for name, _ in OuterIteration._fields_}
                 for i in range(r.outer_iterations)]
        log_ptr = ctypes.cast(lib.rh5_outer_inner_log(h), ctypes.POINTER(Iteration))
        log = [{name: getattr(log_ptr[i], name) for name, _ in Iteration._fields_}
               for i in range(r.iterations)]

        def rows(getter) -> np.ndarray:
            if not self.rows:
                return np.zeros(0)
            ptr = ctypes.cast(getter(h), ctypes.POINTER(ctypes.c_double))
            return np.ctypeslib.as_array(ptr, shape=(self.rows,)).copy()

        ir = inner.last_result()
        xs_out = inner.read(lib.rh5_solver_xs, (p.T + 1) * p.nx).reshape(p.T + 1, p.nx)
        us_out = inner.read(lib.rh5_solver_us, inner.nu_total) if inner.nu_total else np.zeros(0)
        params = {}
        for t in self.constraints.knots:
            n = p.structures[int(p.structure_of[t])].n_params
            ptr = ctypes.cast(lib.rh5_solver_params(inner.handle, int(t)),
                              ctypes.POINTER(ctypes.c_double))
            params[int(t)] = np.ctypeslib.as_array(ptr, shape=(n,)).copy()
        return NativeOuterOutcome(
            status=OUTER_STATUS.get(code, str(code)), outer_iterations=int(r.outer_iterations),
            iterations=int(r.iterations), inner_status=STATUS.get(r.inner_status, str(r.inner_status)),
            cost=float(r.cost), objective=float(r.objective), max_violation=float(r.max_violation),
            primal_residual=float(r.primal_residual), worst_block=int(r.worst_block),
            worst_row=int(r.worst_row), residual_before=float(r.residual_before),
            residual_now=float(r.residual_now), rho_then=float(r.rho_then),
            rho_now=float(r.rho_now), outer=outer, log=log,
            constraints=rows(lib.rh5_outer_constraints), multipliers=rows(lib.rh5_outer_multipliers),
            penalties=rows(lib.rh5_outer_penalties), xs=xs_out, us=us_out,
            inner_is_feasible=bool(ir.is_feasible), inner_stop=float(ir.stop),
            inner_gap_norm=float(ir.gap_norm), params=params,
            failed_knot=int(ir.failed_knot))
