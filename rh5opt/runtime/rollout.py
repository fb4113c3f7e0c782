"""The line-search rollout (forward pass) of the solvers in one call of the runtime.

``csrc/rollout.c`` runs a whole trial: shooting states (FDDP keeps a fraction of the gaps),
feedback controls ``u = us - a k - K (x ⊖ xs)`` (clipped by box-FDDP), the knots' value
functions, the cost sum and the non-finite checks, exactly as ``DDP._forward_pass`` does
in Python. It is robot-agnostic: the knot functions and the state manifold's
``integrate``/``difference`` are CasADi-generated C functions (``casadi.external``
libraries) that the C code calls through their exported symbols, so a problem offers a
native rollout by handing over those functions (see :class:`CasadiSymbol`).

A compiled problem binds it (``CompiledProblem.native_rollout()``, in
:mod:`rh5opt.compiled.native`); the C whole solve runs the same code for its line search,
and the Python forward pass is the reference it is tested against
(tests/test_rollout_native.py).
"""

from __future__ import annotations

import ctypes
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import casadi
import numpy as np

from rh5opt.runtime.arrays import PackedBounds, address as _address
from rh5opt.runtime.library import NativeUnavailable, load_library


#: Failure codes of rh5_rollout.
FAILURES = {1: "cost not finite", 2: "state not finite", 3: "a compiled function failed"}

# --------------------------------------------------------------------------- symbols
@dataclass(frozen=True)
class CasadiSymbol:
    """The C entry point of a compiled (``casadi.external``) function and its work sizes.

    ``library`` keeps the shared object referenced (ctypes opens the file casadi already
    loaded, so the same code runs); ``address`` is the function pointer.
    """

    name: str
    library: ctypes.CDLL
    address: int
    n_in: int
    n_out: int
    sz_arg: int
    sz_res: int
    sz_iw: int
    sz_w: int

    @classmethod
    def of(cls, function: casadi.Function) -> CasadiSymbol:
        """Resolve ``function`` (an External from :func:`rh5opt.codegen.compile_function`).

        Raises NativeUnavailable if it is not a compiled library function (e.g. CasADi's
        interpreter was used as the fallback) or its library file is gone.
        """
        if function.class_name() != "External":
            raise NativeUnavailable(f"{function.name()!r} is not compiled ({function.class_name()})")
        path = _library_path(function)
        name = function.name()
        lib = ctypes.CDLL(str(path))
        try:
            entry = lib[name]
            work = lib[f"{name}_work"]
        except AttributeError as exc:
            raise NativeUnavailable(f"{path} does not export {name}: {exc}") from exc
        sizes = [ctypes.c_longlong() for _ in range(4)]
        work.restype = ctypes.c_int
        if work(*(ctypes.byref(s) for s in sizes)) != 0:
            raise NativeUnavailable(f"{name}_work failed in {path}")
        for suffix, expected in (("n_in", function.n_in()), ("n_out", function.n_out())):
            f = lib[f"{name}_{suffix}"]
            f.restype = ctypes.c_longlong
            if f() != expected:
                raise NativeUnavailable(f"{path}: {name}_{suffix} is not {expected}")
        address = ctypes.cast(entry, ctypes.c_void_p).value
        return cls(name, lib, int(address), function.n_in(), function.n_out(),
                   *(int(s.value) for s in sizes))


def _library_path(function: casadi.Function) -> Path:
    """The shared library an External was compiled into (recorded by ``rh5opt.codegen``)."""
    from rh5opt.codegen import library_path

    try:
        path = library_path(function)
    except ValueError as exc:
        raise NativeUnavailable(str(exc)) from exc
    if not path.is_file():
        raise NativeUnavailable(f"the library of {function.name()!r} ({path}) is gone")
    return path


# --------------------------------------------------------------------------- rollout
@dataclass(frozen=True)
class KnotBinding:
    """Knot ``t``'s compiled value function and where its results go.

    ``outputs`` are the five result arrays ``(xnext, cost, costs, forces, a)`` (None: not
    wanted), ``seen_x``/``seen_u`` where the evaluated point is recorded and ``seen_flag``
    a one-element bool array set when the knot was evaluated (the problem's rollout cache).
    All arrays must be C-contiguous float64 (the flag: bool) and stay alive.
    """

    symbol: CasadiSymbol
    params: np.ndarray
    outputs: tuple[np.ndarray | None, ...]
    seen_x: np.ndarray
    seen_u: np.ndarray
    seen_flag: np.ndarray


@dataclass
class RolloutResult:
    """One trial: ``ok``, its ``cost`` and, on failure, the knot and what went wrong."""

    ok: bool
    cost: float
    failed_knot: int
    status: int

    @property
    def message(self) -> str:
        what = FAILURES.get(self.status, f"failure code {self.status}")
        return f"{what} at knot {self.failed_knot}"


def _check_array(a: np.ndarray, what: str, dtype=np.float64) -> None:
    if not (isinstance(a, np.ndarray) and a.dtype == dtype and a.flags.c_contiguous):
        raise ValueError(f"{what} must be a C-contiguous {np.dtype(dtype)} array")


class NativeRollout:
    """Runs the solvers' line-search trials in C; one object per problem.

    Args:
        x0: the initial state ``(nx,)``.
        ndx: tangent-space dimension.
        nus: controls per running knot (``T`` entries).
        knots: ``T + 1`` :class:`KnotBinding` (the last is the terminal knot, ``u`` empty).
        integrate, difference: the state manifold's ``(x, dx) -> x ⊕ dx`` and
            ``(x0, x1) -> x1 ⊖ x0``.

    After :meth:`run`, ``xs_try`` ``(T + 1, nx)``, ``us_try`` (stacked controls; see
    :meth:`controls`) and, if asked for, ``dxs`` ``(T + 1, ndx)`` hold the trial.
    """

    def __init__(
        self,
        x0: np.ndarray,
        ndx: int,
        nus: Sequence[int],
        knots: Sequence[KnotBinding],
        integrate: CasadiSymbol,
        difference: CasadiSymbol,
        keep_alive: Sequence[object] = (),
    ) -> None:
        #: objects whose memory the bindings point into (the parameter rows), kept alive
        self.keep_alive = list(keep_alive)
        self.lib = load_library().kernels
        self.T = T = len(nus)
        self.nx, self.ndx = int(np.size(x0)), int(ndx)
        self.nus = [int(n) for n in nus]
        if len(knots) != T + 1:
            raise ValueError(f"need T + 1 = {T + 1} knot bindings, got {len(knots)}")
        self._x0 = np.array(x0, dtype=float).reshape(-1)
        self._nus = np.array(self.nus, dtype=np.intc)
        self.offsets = np.concatenate([[0], np.cumsum(self.nus)]).astype(int)
        nu_total = int(self.offsets[-1])
        self._knots = list(knots)  # keeps every buffer alive
        self._symbols = [integrate, difference] + [b.symbol for b in knots]
        self._fn = np.array([b.symbol.address for b in knots], dtype=np.uintp)
        self._params = np.zeros(T + 1, dtype=np.uintp)
        self._res = np.zeros(5 * (T + 1), dtype=np.uintp)
        self._seen = np.zeros((3, T + 1), dtype=np.uintp)
        for t, b in enumerate(knots):
            nu = self.nus[t] if t < T else 0
            _check_array(b.params, f"params of knot {t}")
            _check_array(b.seen_x, f"seen_x of knot {t}")
            _check_array(b.seen_u, f"seen_u of knot {t}")
            _check_array(b.seen_flag, f"seen_flag of knot {t}", np.bool_)
            if b.seen_x.size != self.nx or b.seen_u.size != nu or b.seen_flag.size != 1:
                raise ValueError(f"knot {t}: the rollout cache rows have the wrong size")
            if len(b.outputs) != 5 or b.outputs[0] is None or b.outputs[1] is None:
                raise ValueError(f"knot {t}: need five outputs, xnext and cost among them")
            if b.symbol.n_in != 3 or b.symbol.n_out != 5:
                raise ValueError(f"knot {t}: {b.symbol.name} is not (x, u, p) -> 5 outputs")
            self._params[t] = _address(b.params)
            for i, out in enumerate(b.outputs):
                if out is not None:
                    _check_array(out, f"output {i} of knot {t}")
                    self._res[5 * t + i] = _address(out)
            self._seen[:, t] = (_address(b.seen_x), _address(b.seen_u), _address(b.seen_flag))
        sz_arg = max(s.sz_arg for s in self._symbols)
        sz_res = max(s.sz_res for s in self._symbols)
        self._arg = np.zeros(max(sz_arg, 3), dtype=np.uintp)
        self._resw = np.zeros(max(sz_res, 5), dtype=np.uintp)
        self._iw = np.zeros(max(max(s.sz_iw for s in self._symbols), 1), dtype=np.int64)
        self._w = np.zeros(max(max(s.sz_w for s in self._symbols), 1))
        self._scratch = np.zeros(2 * self.ndx + max(self.nus, default=0) + 1)
        self.xs_try = np.zeros((T + 1, self.nx))
        self.us_try = np.zeros(max(nu_total, 1))
        self.dxs = np.zeros((T + 1, self.ndx))
        self._xs = np.zeros((T + 1, self.nx))
        self._us = np.zeros(max(nu_total, 1))
        self._cost = np.zeros(1)
        self._failed = np.zeros(1, dtype=np.intc)
        self._nu_total = nu_total
        self._bounded_addr = self._lb_addr = self._ub_addr = 0
        self._bounds: PackedBounds | None = None
        a = _address
        self._fixed = (a(self._nus), a(self._x0), a(self._xs), a(self._us))
        self._tables = (a(self._fn), a(self._params), a(self._res), a(self._seen[0]),
                        a(self._seen[1]), a(self._seen[2]), integrate.address,
                        difference.address, a(self.xs_try), a(self.us_try))
        self._work = (a(self._arg), a(self._resw), a(self._iw), a(self._w), a(self._scratch),
                      a(self._cost), a(self._failed))

    def set_bounds(self, bounds: PackedBounds) -> None:
        """Clip the trial controls of each flagged knot into its bounds
        (:func:`~rh5opt.runtime.arrays.pack_bounds` of this chain's ``nus``)."""
        self._bounds = bounds
        self._bounded_addr, self._lb_addr, self._ub_addr = bounds.addresses

    def run(
        self,
        xs: Sequence[np.ndarray],
        us: Sequence[np.ndarray],
        k: np.ndarray,
        K: np.ndarray,
        fs: np.ndarray | None,
        alpha: float,
        *,
        keep_gaps: bool,
        clip: bool,
        gap_dxs: bool,
    ) -> RolloutResult:
        """One trial of step length ``alpha`` from ``(xs, us)`` with gains ``k``, ``K``.

        ``k``, ``K`` and ``fs`` are stacked (``sum nus``, ``sum nus * ndx`` with ``K_t``
        row-major, ``(T + 1) ndx``), as the native backward pass keeps them. ``keep_gaps``:
        FDDP's shooting states with the gaps ``fs``; ``clip``: clip into the bounds of
        :meth:`set_bounds`; ``gap_dxs``: also compute ``dxs[t] = xs[t] ⊖ xs_try[t]``.
        """
        T, ndx = self.T, self.ndx
        np.concatenate(xs, out=self._xs.reshape(-1))
        if self._nu_total:
            np.concatenate(us, out=self._us[: self._nu_total])
        for name, a, n in (("k", k, self._nu_total), ("K", K, self._nu_total * ndx)):
            _check_array(a, name)
            if a.size != n:
                raise ValueError(f"{name} has {a.size} entries, expected {n}")
        fs_addr = 0
        if keep_gaps:
            if fs is None or fs.size != (T + 1) * ndx:
                raise ValueError(f"keep_gaps needs the {(T + 1) * ndx} stacked gaps")
            _check_array(fs, "fs")
            fs_addr = _address(fs)
        if clip and self._bounds is None:
            raise RuntimeError("set_bounds() must be called before clipping")
        bounded = self._bounded_addr if clip else 0
        status = self.lib.rh5_rollout(
            T, self.nx, ndx, *self._fixed, _address(k), _address(K),
            fs_addr, float(alpha), int(bool(keep_gaps)), bounded, self._lb_addr, self._ub_addr,
            *self._tables, _address(self.dxs) if gap_dxs else 0, *self._work,
        )
        return RolloutResult(ok=status == 0, cost=float(self._cost[0]),
                             failed_knot=int(self._failed[0]), status=int(status))

    def controls(self) -> list[np.ndarray]:
        """Copies of the trial controls, one array per running knot."""
        U = self.us_try[: self._nu_total].copy()
        o = self.offsets
        return [U[o[t]:o[t + 1]] for t in range(self.T)]

    def states(self) -> list[np.ndarray]:
        """Copies of the trial states, one array per knot."""
        return list(self.xs_try.copy())
