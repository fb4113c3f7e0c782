"""The whole FDDP / box-FDDP solve in one call of the runtime (``csrc/solver.c``).

:class:`NativeProblem` describes a problem the way the C solver reads it (mirroring
``rh5_problem`` of ``csrc/rh5_runtime.h``): every knot structure's compiled ``calc`` and
``diff`` (CasADi-generated C, reached through their symbols, see
:class:`~rh5opt.runtime.rollout.CasadiSymbol`), each knot's structure and parameter row,
the state manifold's ``integrate``/``difference``, the bounds. A problem offers it with
the optional protocol method ``problem.native()`` (rh5opt's compiled problems and their
windows do, bound by ``rh5opt.compiled.native``). :class:`NativeSolver` holds one solver in a numpy-owned workspace (the C code
allocates nothing) and runs ``rh5_solver_solve``; the numpy solvers of
:mod:`rh5opt.solvers` stay the reference it is tested against
(tests/test_solver_whole.py); :class:`rh5opt.solvers.NativeFDDP` is the solver class on it.
"""

from __future__ import annotations

import ctypes
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from rh5opt.runtime.abi import BLOCKS, KINDS as _KINDS, block_mask
from rh5opt.runtime.arrays import address as _address, pack_bounds
from rh5opt.runtime.library import RuntimeLibrary, load_library
from rh5opt.runtime.rollout import CasadiSymbol

#: rh5_solver_solve's status codes and the names rh5opt.solvers.SolveResult uses.
STATUS = {0: "converged", 1: "max_iter", 2: "regularization_limit", 3: "nan",
          4: "assembly_failure", 5: "function_failure", -1: "bad_input",
          -2: "workspace", -3: "unsupported_problem"}

MAX_ALPHAS = 32


class _Function(ctypes.Structure):
    _fields_ = [("fn", ctypes.c_void_p), ("sz_arg", ctypes.c_longlong),
                ("sz_res", ctypes.c_longlong), ("sz_iw", ctypes.c_longlong),
                ("sz_w", ctypes.c_longlong)]

    @classmethod
    def of(cls, symbol: CasadiSymbol) -> _Function:
        return cls(symbol.address, symbol.sz_arg, symbol.sz_res, symbol.sz_iw, symbol.sz_w)


#: ``rh5_function`` (for the other bindings of the runtime's structures).
CFunction = _Function


class _Structure(ctypes.Structure):
    _fields_ = [("calc", _Function), ("diff", _Function), ("kind", ctypes.c_int),
                ("nv", ctypes.c_int), ("nc", ctypes.c_int), ("nu", ctypes.c_int),
                ("dt", ctypes.c_double), ("n_params", ctypes.c_int),
                ("blocks", ctypes.c_uint), ("pattern", ctypes.c_void_p * len(BLOCKS))]


class _Problem(ctypes.Structure):
    _fields_ = [("T", ctypes.c_int), ("nx", ctypes.c_int), ("ndx", ctypes.c_int),
                ("n_structures", ctypes.c_int), ("structures", ctypes.c_void_p),
                ("structure_of", ctypes.c_void_p), ("params", ctypes.c_void_p),
                ("integrate", _Function), ("difference", _Function), ("x0", ctypes.c_void_p),
                ("bounded", ctypes.c_void_p), ("u_lb", ctypes.c_void_p),
                ("u_ub", ctypes.c_void_p), ("log_capacity", ctypes.c_int),
                ("threads", ctypes.c_int)]


class _Settings(ctypes.Structure):
    _fields_ = [(name, ctypes.c_double) for name in (
        "th_stop", "th_grad", "th_acceptstep", "th_acceptnegstep", "th_stepdec", "th_stepinc",
        "reg_incfactor", "reg_decfactor", "reg_min", "reg_max")] + [
        ("n_alphas", ctypes.c_int), ("alphas", ctypes.c_double * MAX_ALPHAS),
        ("qp_max_iter", ctypes.c_int), ("qp_th_acceptstep", ctypes.c_double),
        ("qp_th_grad", ctypes.c_double), ("qp_reg", ctypes.c_double),
        ("qp_n_alphas", ctypes.c_int), ("qp_alphas", ctypes.c_double * MAX_ALPHAS),
        ("box_qp_while_infeasible", ctypes.c_int), ("line_search", ctypes.c_int)]


#: The ``rh5_settings`` fields of C type int (the others are doubles, and the step-length
#: arrays with their counts): what a generated settings function writes as integers.
INT_SETTINGS = tuple(name for name, kind in _Settings._fields_
                     if kind is ctypes.c_int and not name.endswith("n_alphas"))


class Iteration(ctypes.Structure):
    """``rh5_iteration``: one iteration of the C solve (see ddp.IterationRecord)."""

    _fields_ = [(name, ctypes.c_double) for name in (
        "cost", "stop", "steplength", "preg", "dreg", "gap_norm", "d0", "d1", "dV",
        "dV_expected", "t_calc_diff", "t_backward", "t_forward")] + [(name, ctypes.c_int) for name in (
            "accepted", "is_feasible", "n_backward", "n_forward")]


class _Result(ctypes.Structure):
    _fields_ = [("status", ctypes.c_int), ("iterations", ctypes.c_int),
                ("is_feasible", ctypes.c_int), ("failed_knot", ctypes.c_int),
                ("cost", ctypes.c_double), ("stop", ctypes.c_double),
                ("gap_norm", ctypes.c_double)]


@dataclass
class StructureBinding:
    """One knot structure: its compiled functions and sizes (``rh5_structure``)."""

    calc: CasadiSymbol
    diff: CasadiSymbol
    kind: str
    nv: int
    nc: int
    nu: int
    dt: float
    n_params: int
    blocks: tuple[str, ...]
    #: Per block name, the compressed-column pattern of its entries that may be nonzero
    #: (``rh5_structure.pattern``, :func:`rh5opt.knots.knot.block_patterns`), checked by
    #: the caller against the block's shape; None, or a block left out: read whole.
    patterns: dict[str, tuple[int, ...]] | None = None


@dataclass
class NativeProblem:
    """A problem as ``rh5_solver_init`` reads it; see the module docstring.

    ``params[t]`` is knot ``t``'s parameter row (a view of the problem's storage, copied
    into the solver before every solve). ``keep`` holds whatever must stay alive.
    """

    T: int
    nx: int
    ndx: int
    x0: np.ndarray
    structures: list[StructureBinding]
    structure_of: np.ndarray
    params: list[np.ndarray]
    integrate: CasadiSymbol
    difference: CasadiSymbol
    threads: int = 1  # knots differentiated in parallel (1 or 2)
    nus: list[int] = field(default_factory=list)      # controls per running knot
    bounded: list[bool] = field(default_factory=list)  # box-FDDP's rule, per running knot
    u_lb: list = field(default_factory=list)           # bounds per running knot (or None)
    u_ub: list = field(default_factory=list)
    keep: list = field(default_factory=list)
    #: The data addresses of the ``params`` rows (``uintp``, ``T + 1``), where the binding
    #: knows them (rows of storage that is written in place, never moved; C-contiguous
    #: float64); it must then replace them together with ``params``. None: read from the
    #: rows at each solve (~5 µs a row).
    param_addresses: np.ndarray | None = None


def param_row_addresses(rows: Sequence[np.ndarray]) -> np.ndarray:
    """The data addresses of parameter rows the C solver reads in place (C-contiguous
    float64 each, else ValueError)."""
    for t, r in enumerate(rows):
        if not (isinstance(r, np.ndarray) and r.dtype == np.float64 and r.flags.c_contiguous):
            raise ValueError(f"knot {t}: parameter rows must be C-contiguous float64 arrays")
    return np.array([_address(r) for r in rows], dtype=np.uintp)


@dataclass
class NativeSolveOutcome:
    """What one ``rh5_solver_solve`` returned (arrays are copies)."""

    status: str
    code: int
    iterations: int
    is_feasible: bool
    failed_knot: int
    cost: float
    stop: float
    gap_norm: float
    xs: np.ndarray
    us: np.ndarray
    log: list[dict]
    #: Knots whose values the solve's first values pass took from the solve before (same
    #: function and inputs, bit for bit: ``rh5_solver_retarget``'s memo in solver.c).
    values_reused: int = 0
    #: Knots whose derivatives the solve's first derivative pass took from the preparation
    #: (:meth:`NativeSolver.prepare`: same inputs bit for bit).
    derivatives_reused: int = 0
    #: Whether the solve's first backward pass took the tail the preparation computed (knot 0
    #: alone computed then: :meth:`NativeSolver.prepare`).
    backward_reused: bool = False


class NativeSolver:
    """One C solver for ``problem``: box-FDDP on the problem's control bounds (``box``), else
    FDDP.

    Args:
        problem: the :class:`NativeProblem` (its ``nus``, ``bounded``, ``u_lb``, ``u_ub``
            say the controls and bounds per running knot).
        settings: the solver's settings by ``rh5_settings`` field name (``alphas`` a
            sequence); missing ones take Crocoddyl's defaults (``rh5_settings_default``).
        box: whether the bounds are used (box-FDDP); False: FDDP, the bounds ignored.
        log_capacity: iterations recorded; a solve with more re-creates the solver.
    """

    def __init__(self, problem: NativeProblem, settings: dict, *, box: bool = True,
                 log_capacity: int = 1000, library: RuntimeLibrary | None = None) -> None:
        self.library = library if library is not None else load_library()
        self.lib = self.library.kernels
        self._settings_dict = dict(settings)
        self.box = bool(box)
        self._workspace: np.ndarray | None = None
        self._handle: int | None = None
        # made once and kept across retargets: the C array of the structures (for the list
        # of bindings it was made from, held) and the settings
        self._structs: tuple | None = None
        self._c_settings: _Settings | None = None
        #: How many problems this solver was initialized for (1 + the retargets).
        self.initializations = 0
        self.retarget(problem, log_capacity=log_capacity)

    def retarget(self, problem: NativeProblem, *, log_capacity: int | None = None) -> None:
        """Make this solver one of another ``problem`` (same settings), in the same
        workspace where it is large enough (grown otherwise, with a quarter to spare): a receding horizon moves from
        window to window without allocating. In the same workspace it is
        ``rh5_solver_retarget``, which keeps the values of the last solve for the next one
        (its knots with the same function and inputs are not evaluated again) and zeroes
        none of the blocks every solve writes first."""
        self.problem = problem
        self.nus = [int(n) for n in problem.nus]
        self.offsets = np.concatenate([[0], np.cumsum(self.nus)]).astype(int)
        self.nu_total = int(self.offsets[-1])
        self.initializations += 1
        self._build(self.log_capacity if log_capacity is None else log_capacity,
                    keep_values=log_capacity is None)

    # ------------------------------------------------------------------ setup
    def _build(self, log_capacity: int, keep_values: bool = False) -> None:
        """(Re-)initialize the C solver for ``self.problem``; ``keep_values``: by
        ``rh5_solver_retarget`` where the workspace holds a solver and is large enough."""
        p = self.problem
        keep: list = []
        structs = self._structures_array(p.structures)
        structure_of = np.ascontiguousarray(p.structure_of, dtype=np.intc)
        params = [np.ascontiguousarray(r, dtype=float) for r in p.params]
        param_ptrs = (p.param_addresses if p.param_addresses is not None
                      else param_row_addresses(params))
        x0 = np.ascontiguousarray(p.x0, dtype=float)
        packed = pack_bounds(self.nus, p.bounded, p.u_lb, p.u_ub) if self.box else None
        keep += [structs, structure_of, params, param_ptrs, x0, packed]
        cp = _Problem(p.T, p.nx, p.ndx, len(p.structures), ctypes.addressof(structs),
                      _address(structure_of), _address(param_ptrs), _Function.of(p.integrate),
                      _Function.of(p.difference), _address(x0),
                      *((0, 0, 0) if packed is None else packed.addresses),
                      int(log_capacity), int(p.threads))
        keep.append(cp)
        settings = self._settings()
        size = self.lib.rh5_solver_workspace_size(ctypes.byref(cp))
        if size < 0:
            raise ValueError("the native solver rejects this problem description")
        code = -2
        if (keep_values and self._workspace is not None and self._workspace.nbytes >= size + 8
                and self._handle):
            code = self.lib.rh5_solver_retarget(self._handle, ctypes.byref(cp))
        if code != 0:  # a fresh solver (its memo empty): first, grown, or a failed retarget
            if self._workspace is None or self._workspace.nbytes < size + 8:
                # A retarget to a larger problem grows the workspace with a quarter to
                # spare: a receding horizon's windows grow by a few hundred bytes at a time
                # (J2: 60 of its 77 retargets each needed a little more), and a workspace
                # grown to the exact size each time was a fresh solver each time (its kept
                # values lost, ~8 MB of new memory to fault in). The first is exact.
                grown = size + size // 4 if self._workspace is not None else size
                self._workspace = np.zeros(grown // 8 + 1)  # float64: 8-byte aligned
            handle = ctypes.c_void_p()
            code = self.lib.rh5_solver_init(_address(self._workspace), self._workspace.nbytes,
                                            ctypes.byref(cp), ctypes.byref(settings),
                                            ctypes.byref(handle))
            if code != 0:
                self._handle = None
                raise ValueError(f"rh5_solver_init failed: {STATUS.get(code, code)}")
            self._handle = handle.value
        self._params = params
        self._keep = keep
        self._c_problem = cp
        self.log_capacity = int(log_capacity)
        self.workspace_bytes = int(size)

    def _structures_array(self, structures: list[StructureBinding]) -> ctypes.Array:
        """The ``rh5_structure`` array of ``structures``, made once for a list of bindings
        (a receding horizon retargets between windows of one list: 0.1-0.2 ms per retarget
        saved on J2) and again for another list or one whose bindings changed."""
        key = tuple(structures)  # the bindings themselves, held: compared by value
        if self._structs is None or self._structs[0] != key:
            structs = (_Structure * len(structures))()
            held = []  # the patterns' int32 arrays, alive as long as the array of structures
            for i, s in enumerate(structures):
                mask = block_mask(s.blocks)
                patterns = (ctypes.c_void_p * len(BLOCKS))()
                for b, name in enumerate(BLOCKS):
                    if s.patterns and name in s.patterns:
                        held.append(np.array(s.patterns[name], dtype=np.int32))
                        patterns[b] = held[-1].ctypes.data
                structs[i] = _Structure(_Function.of(s.calc), _Function.of(s.diff),
                                        _KINDS[s.kind], s.nv, s.nc, s.nu, float(s.dt),
                                        s.n_params, mask, patterns)
            self._structs = (key, structs, held)
        return self._structs[1]

    def _settings(self) -> _Settings:
        """``rh5_settings`` of the settings this solver was made with (made once: they do
        not change)."""
        if self._c_settings is not None:
            return self._c_settings
        settings = _Settings()
        self.lib.rh5_settings_default(ctypes.byref(settings))
        for name, value in self._settings_dict.items():
            if name in ("alphas", "qp_alphas"):
                alphas = [float(a) for a in value]
                if not 1 <= len(alphas) <= MAX_ALPHAS:
                    raise ValueError(f"the native solver takes 1 to {MAX_ALPHAS} {name}, "
                                     f"got {len(alphas)}")
                setattr(settings, name.replace("alphas", "n_alphas"), len(alphas))
                target = getattr(settings, name)
                for i, a in enumerate(alphas):
                    target[i] = a
            else:
                setattr(settings, name, value)
        self._c_settings = settings
        return settings

    # ------------------------------------------------- for the other bindings (outer loop)
    @property
    def handle(self) -> int:
        """The ``rh5_solver *`` (valid until the next re-initialization)."""
        return self._handle

    @property
    def c_problem(self) -> ctypes.Structure:
        """The ``rh5_problem`` the solver was initialized with (kept alive by it)."""
        return self._c_problem

    def reinitialize(self) -> None:
        """The solver as ``rh5_solver_init`` makes it, in its workspace: every block zeroed
        (the policy's ``K``, ``k`` too) and no values kept from the solves before."""
        self._build(self.log_capacity)

    def reserve(self, log_capacity: int) -> None:
        """Re-initialize for a log of at least ``log_capacity`` iterations if it is shorter."""
        if self.log_capacity < log_capacity:
            self._build(log_capacity)

    def last_result(self) -> _Result:
        """``rh5_result`` of the last solve."""
        res = _Result()
        self.lib.rh5_solver_result(self._handle, ctypes.byref(res))
        return res

    def read(self, getter, size: int) -> np.ndarray:
        """A copy of the ``size`` doubles ``getter(handle)`` points at."""
        return self._array(getter, size)

    # ------------------------------------------------------------------ solve
    def solve(self, xs: Sequence[np.ndarray], us: Sequence[np.ndarray], *, is_feasible: bool,
              max_iter: int, init_reg: float, x0: np.ndarray | None = None) -> NativeSolveOutcome:
        """One whole solve from the guess ``(xs, us)`` (and ``x0``, default the problem's);
        returns its outcome. Raises ValueError for non-finite inputs (the C code's
        RH5_SOLVER_EINPUT)."""
        if max_iter > self.log_capacity:
            self._build(max_iter)
        self._load(xs, us, is_feasible, x0)
        p, lib, h = self.problem, self.lib, self._handle
        code = lib.rh5_solver_solve(h, int(max_iter), float(init_reg))
        res = _Result()
        lib.rh5_solver_result(h, ctypes.byref(res))
        xs_out = np.ctypeslib.as_array(ctypes.cast(lib.rh5_solver_xs(h), ctypes.POINTER(
            ctypes.c_double)), shape=((p.T + 1) * p.nx,)).reshape(p.T + 1, p.nx).copy()
        us_out = np.zeros(0)
        if self.nu_total:
            us_out = np.ctypeslib.as_array(ctypes.cast(lib.rh5_solver_us(h), ctypes.POINTER(
                ctypes.c_double)), shape=(self.nu_total,)).copy()
        log_ptr = ctypes.cast(lib.rh5_solver_log(h), ctypes.POINTER(Iteration))
        log = [{name: getattr(log_ptr[i], name) for name, _ in Iteration._fields_}
               for i in range(res.iterations)]
        return NativeSolveOutcome(
            status=STATUS.get(code, str(code)), code=int(code), iterations=int(res.iterations),
            is_feasible=bool(res.is_feasible), failed_knot=int(res.failed_knot),
            cost=float(res.cost), stop=float(res.stop), gap_norm=float(res.gap_norm),
            xs=xs_out, us=us_out, log=log, values_reused=int(lib.rh5_solver_values_reused(h)),
            derivatives_reused=int(lib.rh5_solver_derivatives_reused(h)),
            backward_reused=bool(lib.rh5_solver_backward_reused(h)))

    def prepare(self, xs: Sequence[np.ndarray], us: Sequence[np.ndarray], *,
                init_reg: float, x0: np.ndarray | None = None) -> None:
        """The preparation phase of a real-time iteration (``rh5_solver_prepare``): the
        problem's parameters, ``x0`` and the warm start ``(xs, us)`` copied in as
        :meth:`solve` would, then knots 1..T differentiated there, so that the next solve
        from the same warm start but for its first state (an MPC's measured state) skips
        their derivatives (:attr:`NativeSolveOutcome.derivatives_reused` counts them; the
        iterates are the same bits). ValueError for non-finite inputs or a knot whose
        functions fail (nothing is then kept)."""
        self._load(xs, us, False, x0)
        code = self.lib.rh5_solver_prepare(self._handle, float(init_reg))
        if code:
            raise ValueError(f"the preparation failed ({STATUS.get(code, code)})")

    def _load(self, xs, us, is_feasible: bool, x0) -> None:
        """Copy the problem's parameters (they may have changed since the last solve), ``x0``
        (default the problem's) and the warm start into the C solver."""
        p, lib, h = self.problem, self.lib, self._handle
        set_params = lib.rh5_solver_set_params
        if p.param_addresses is not None:
            rows, addresses = None, p.param_addresses.tolist()
        else:
            rows = [np.ascontiguousarray(r, dtype=float) for r in p.params]
            addresses = [_address(r) for r in rows]
        for t in range(len(addresses)):
            if set_params(h, t, addresses[t]):
                raise ValueError(f"knot {t}: non-finite parameters")
        del rows
        x0 = np.ascontiguousarray(p.x0 if x0 is None else x0, dtype=float)
        if lib.rh5_solver_set_x0(h, _address(x0)):
            raise ValueError("x0 holds non-finite values")
        X = np.ascontiguousarray(np.concatenate([np.asarray(x, dtype=float).ravel()
                                                 for x in xs]))
        U = np.zeros(max(self.nu_total, 1))
        if self.nu_total:
            U[:self.nu_total] = np.concatenate([np.asarray(u, dtype=float).ravel() for u in us])
        if X.size != (p.T + 1) * p.nx:
            raise ValueError(f"xs holds {X.size} values, expected {(p.T + 1) * p.nx}")
        if lib.rh5_solver_warm_start(h, _address(X), _address(U), int(bool(is_feasible))):
            raise ValueError("the warm start holds non-finite values")

    def forces(self, t: int, nc: int) -> np.ndarray:
        """Knot ``t``'s contact forces (``nc`` values) at the last returned trajectory."""
        ptr = self.lib.rh5_solver_forces(self._handle, int(t))
        if not ptr or nc == 0:
            return np.zeros(0)
        return np.ctypeslib.as_array(ctypes.cast(ptr, ctypes.POINTER(ctypes.c_double)),
                                     shape=(nc,)).copy()

    def _array(self, getter, size: int) -> np.ndarray:
        ptr = ctypes.cast(getter(self._handle), ctypes.POINTER(ctypes.c_double))
        return np.ctypeslib.as_array(ptr, shape=(size,)).copy()

    def policy(self) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
        """``(Vx, Vxx, K, k)`` of the last backward pass (at the returned trajectory when the solve
        converged, else before its last step, as in the Python loop), per knot,
        as :class:`rh5opt.solvers.DDP` holds them (``du = k + K (x ⊖ x_t)`` in its convention)."""
        p, lib, ndx = self.problem, self.lib, self.problem.ndx
        Vx = self._array(lib.rh5_solver_Vx, (p.T + 1) * ndx).reshape(p.T + 1, ndx)
        Vxx = self._array(lib.rh5_solver_Vxx, (p.T + 1) * ndx * ndx).reshape(p.T + 1, ndx, ndx)
        k_all = self._array(lib.rh5_solver_k, max(self.nu_total, 1))
        o = self.offsets
        k = [k_all[o[t]:o[t + 1]] for t in range(len(self.nus))]
        return list(Vx), list(Vxx), self.gains(), k

    def gains(self) -> list[np.ndarray]:
        """The feedback gains ``K`` of :meth:`policy` alone (without copying the value
        function: what an MPC applies)."""
        ndx = self.problem.ndx
        K_all = self._array(self.lib.rh5_solver_K, max(self.nu_total, 1) * ndx)
        o = self.offsets
        return [K_all[o[t] * ndx:o[t + 1] * ndx].reshape(-1, ndx) for t in range(len(self.nus))]

    def controls(self, us: np.ndarray) -> list[np.ndarray]:
        """The packed controls ``us`` per knot: views of it (an outcome's ``us`` is its own
        copy, so the rows are the caller's; 60 copies were ~30 µs of an MPC update)."""
        o = self.offsets.tolist()
        return [us[o[t]:o[t + 1]] for t in range(len(self.nus))]
