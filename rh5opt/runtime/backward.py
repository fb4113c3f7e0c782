"""The backward pass of DDP / FDDP / box-FDDP in one call of the runtime (``csrc/backward.c``).

:class:`NativeBackwardPass` belongs to one solver. It owns the value function and the
gains in stacked arrays (the solver's per-knot lists are views of them) and writes the
Q-function into the solver's per-knot buffers, so that after :meth:`run` the solver's
state is what its Python backward pass would have left, to rounding.

What a call costs besides the C: reading the data pointers of the ``3 (T + 1)``
derivative arrays. With Python's headers at hand the library does that through the
buffer protocol (~0.1 µs per array); otherwise it is done here (~1.5 µs per array).
Arrays may be C- or Fortran-ordered or any float64 view; anything else (other dtypes,
misaligned memory) is converted here, and an array of the wrong shape is rejected.
"""

from __future__ import annotations

import ctypes
from collections.abc import Sequence

import numpy as np

from rh5opt.runtime.arrays import PackedBounds, address as _address
from rh5opt.runtime.library import RuntimeLibrary, load_library

_FLOAT64 = np.dtype(np.float64)

#: Failure codes of rh5_backward_pass.
_FAILURES = {
    1: "Quu not positive definite",
    2: "box QP failed (free block of Quu not positive definite)",
    3: "non-finite value function",
}


class _ArrayTable:
    """Data pointers and element strides of one per-knot list of arrays (Fz, Lz or Lzz)."""

    def __init__(
        self, library: RuntimeLibrary, name: str, shapes: Sequence[tuple[int, ...]]
    ) -> None:
        self.name = name
        self.n = len(shapes)
        self.ndim = len(shapes[0])
        self.shapes = np.array(shapes, dtype=np.int64).reshape(self.n, self.ndim)
        self._shape_tuples = [tuple(int(s) for s in shape) for shape in shapes]
        self.pointers = np.zeros(self.n, dtype=np.uintp)
        self.strides = np.zeros((self.n, self.ndim), dtype=np.int64)
        self._converted: list[np.ndarray] = []  # keeps converted copies alive during a run
        self._gather = library.gather
        self._gather_args = (self.ndim, _address(self.shapes), _address(self.pointers),
                             _address(self.strides))
        self.address = _address(self.pointers)
        self.strides_address = _address(self.strides)

    def fill(self, arrays: Sequence[np.ndarray]) -> None:
        """Point the table at ``arrays`` (which must stay alive until the kernel returns)."""
        self._converted.clear()
        if len(arrays) != self.n:
            raise ValueError(f"the derivatives hold {len(arrays)} {self.name} arrays, "
                             f"expected {self.n}")
        if self._gather is None:
            for i in range(self.n):
                self._set(i, arrays[i])
            return
        if not isinstance(arrays, (list, tuple)):
            arrays = list(arrays)
        start = 0
        while start < self.n:
            bad = self._gather(arrays, start, self.n, *self._gather_args)
            if bad == -1:
                return
            if bad < 0:  # not a list/tuple of n items: cannot happen after the checks above
                raise RuntimeError(f"rh5_gather_arrays failed on {self.name} ({bad})")
            self._set(bad, arrays[bad])
            start = bad + 1

    def _set(self, i: int, a) -> None:
        """Fill entry ``i`` in Python, converting ``a`` to an aligned float64 array if needed."""
        if not (isinstance(a, np.ndarray) and a.dtype == _FLOAT64 and a.flags.aligned):
            a = np.asarray(a, dtype=_FLOAT64)
            if not a.flags.aligned:
                a = a.copy()
            self._converted.append(a)
        if a.shape != self._shape_tuples[i]:
            raise ValueError(f"{self.name}[{i}] has shape {a.shape}, expected "
                             f"{self._shape_tuples[i]} (see rh5opt.solvers.problem."
                             "KnotDerivatives)")
        if any(s % 8 for s, n in zip(a.strides, a.shape) if n > 1):
            a = np.ascontiguousarray(a)
            self._converted.append(a)
        self.pointers[i] = a.ctypes.data
        self.strides[i] = [s // 8 if n > 1 else 0 for s, n in zip(a.strides, a.shape)]


class NativeBackwardPass:
    """Backward pass of one solver in compiled C; see the module docstring.

    Args:
        T, ndx, nus: the problem's sizes.
        Q, q: the solver's per-knot Q-function buffers (C-contiguous float64, shapes
            ``(nz, nz)`` and ``(nz,)`` with ``nz = ndx + nus[t]``), written by :meth:`run`.
        library: the loaded kernels (default: :func:`load_library`, which may raise
            :class:`~rh5opt.runtime.library.NativeUnavailable`).

    Attributes (views stay valid for the object's lifetime):
        Vx, Vxx: ``T + 1`` views of shapes ``(ndx,)`` and ``(ndx, ndx)``.
        K, k, Quuk: ``T`` views of shapes ``(nu, ndx)``, ``(nu,)``, ``(nu,)``. ``k`` is
            also read by :meth:`run`: it warm-starts the box QP, as in Crocoddyl.
        d: after a successful :meth:`run`, the expected-improvement sums ``(dg, dq)``.
        failed_knot: after a failed :meth:`run`, the knot (``T``: terminal).
    """

    def __init__(
        self,
        T: int,
        ndx: int,
        nus: Sequence[int],
        Q: Sequence[np.ndarray],
        q: Sequence[np.ndarray],
        library: RuntimeLibrary | None = None,
    ) -> None:
        self.library = library if library is not None else load_library()
        lib = self.library.kernels
        self.T, self.ndx = int(T), int(ndx)
        self.nus = [int(n) for n in nus]
        if len(self.nus) != T or len(Q) != T or len(q) != T:
            raise ValueError(f"need T = {T} entries in nus, Q and q")
        nzs = [ndx + n for n in self.nus]
        for t, (Qt, qt, nz) in enumerate(zip(Q, q, nzs)):
            for name, a, shape in (("Q", Qt, (nz, nz)), ("q", qt, (nz,))):
                if a.dtype != _FLOAT64 or a.shape != shape or not a.flags.c_contiguous:
                    raise ValueError(f"{name}[{t}] must be a C-contiguous float64 array of shape "
                                     f"{shape}, got {a.dtype} {a.shape}")
        self._Q, self._q = list(Q), list(q)  # keep the buffers alive
        self._Q_ptrs = np.array([_address(a) for a in Q], dtype=np.uintp)
        self._q_ptrs = np.array([_address(a) for a in q], dtype=np.uintp)

        offsets = np.concatenate([[0], np.cumsum(self.nus)]).astype(int)
        nu_total = int(offsets[-1])
        self._nus = np.array(self.nus, dtype=np.intc)
        self._Vx = np.zeros((T + 1, ndx))
        self._Vxx = np.zeros((T + 1, ndx, ndx))
        self._K = np.zeros(nu_total * ndx)
        self._k = np.zeros(nu_total)
        self._Quuk = np.zeros(nu_total)
        self.Vx = list(self._Vx)
        self.Vxx = list(self._Vxx)
        self.K = [self._K[o * ndx:(o + n) * ndx].reshape(n, ndx) for o, n in zip(offsets, self.nus)]
        self.k = [self._k[o:o + n] for o, n in zip(offsets, self.nus)]
        self.Quuk = [self._Quuk[o:o + n] for o, n in zip(offsets, self.nus)]
        self._fs = np.zeros((T + 1) * ndx)
        self._dx = np.zeros((T + 1) * ndx)
        self._us = np.zeros(max(nu_total, 1))
        self._nu_total = nu_total

        self._Fz = _ArrayTable(self.library, "Fz", [(ndx, nz) for nz in nzs])
        self._Lz = _ArrayTable(self.library, "Lz", [(nz,) for nz in nzs] + [(ndx,)])
        self._Lzz = _ArrayTable(self.library, "Lzz", [(nz, nz) for nz in nzs] + [(ndx, ndx)])

        n_double, n_int = ctypes.c_int64(), ctypes.c_int64()
        lib.rh5_backward_work_size(T, ndx, max(self.nus), ctypes.byref(n_double),
                                   ctypes.byref(n_int))
        self._work = np.zeros(n_double.value)
        self._iwork = np.zeros(n_int.value, dtype=np.intc)
        self._d = np.zeros(2)
        self._failed = np.zeros(1, dtype=np.intc)
        self._kernel = lib.rh5_backward_pass
        self._gap_kernel = lib.rh5_gap_model

        self._bounds: PackedBounds | None = None
        self._alphas = np.zeros(1)
        self._alphas_source: object = None
        self._alphas_address = 0
        # Addresses of the buffers, fixed for the object's lifetime (a.ctypes.data is slow).
        self._addresses = {
            "nus": _address(self._nus), "Fz": self._Fz.address, "Fz_st": self._Fz.strides_address,
            "Lz": self._Lz.address, "Lz_st": self._Lz.strides_address, "Lzz": self._Lzz.address,
            "Lzz_st": self._Lzz.strides_address, "fs": _address(self._fs), "dx": _address(self._dx),
            "Vx": _address(self._Vx), "Vxx": _address(self._Vxx), "Q": _address(self._Q_ptrs),
            "q": _address(self._q_ptrs), "K": _address(self._K), "k": _address(self._k),
            "Quuk": _address(self._Quuk), "us": _address(self._us), "work": _address(self._work),
            "iwork": _address(self._iwork), "d": _address(self._d),
            "failed": _address(self._failed),
        }
        self.d = (0.0, 0.0)
        self.failed_knot = -1
        self.status = 0

    def set_bounds(self, bounds: PackedBounds) -> None:
        """Control bounds for the box-QP gains (:func:`~rh5opt.runtime.arrays.pack_bounds`
        of this chain's ``nus``); knot ``t`` uses them iff it is flagged."""
        self._bounds = bounds
        flags, lb, ub = bounds.addresses
        self._addresses.update(bounded=flags, u_lb=lb, u_ub=ub)

    @property
    def packed_k(self) -> np.ndarray:
        """The feedforward terms of every knot, packed in knot order (``[sum nu]``, the
        memory ``k`` views; what the native rollout reads)."""
        return self._k

    @property
    def packed_K(self) -> np.ndarray:
        """The feedback gains, packed per knot (row-major ``nu_t x ndx`` blocks)."""
        return self._K

    @property
    def packed_gaps(self) -> np.ndarray:
        """The gaps ``fs`` of the last :meth:`run`, packed (``[(T + 1) ndx]``)."""
        return self._fs

    def run(
        self,
        derivs,
        fs: Sequence[np.ndarray],
        us: Sequence[np.ndarray],
        preg: float,
        infeasible: bool,
        gap_terms: bool,
        box: dict | None = None,
    ) -> bool:
        """One backward pass; True on success (then ``d`` holds the model's sums).

        ``derivs`` is the :class:`~rh5opt.solvers.problem.KnotDerivatives` of the current
        trajectory, ``fs`` its ``T + 1`` gaps, ``us`` its controls (read only for the box
        QP). ``box``, if given (only after :meth:`set_bounds`), holds the QP settings
        ``max_iter``, ``th_acceptstep``, ``th_grad``, ``reg`` and ``alphas``; it is used
        only while the iterate is feasible, as by box-FDDP. On failure (False) the gains
        of the knots processed before the failing one are updated, as in Python.
        """
        self._Fz.fill(derivs.Fz)
        self._Lz.fill(derivs.Lz)
        self._Lzz.fill(derivs.Lzz)
        np.concatenate(fs, out=self._fs)
        bounded = u_lb = u_ub = us_ptr = alphas = 0
        max_iter, th_acc, th_grad, reg, n_alphas = 0, 0.0, 0.0, 0.0, 0
        if box is not None and not infeasible:
            if self._bounds is None:
                raise RuntimeError("set_bounds() must be called before a run with box settings")
            if self._nu_total:
                np.concatenate(us, out=self._us[: self._nu_total])
            if box["alphas"] is not self._alphas_source:
                self._alphas = np.array(box["alphas"], dtype=float)
                self._alphas_source = box["alphas"]
                self._alphas_address = _address(self._alphas)
            a = self._addresses
            bounded, u_lb, u_ub, us_ptr = a["bounded"], a["u_lb"], a["u_ub"], a["us"]
            alphas, n_alphas = self._alphas_address, len(self._alphas)
            max_iter, th_acc = int(box["max_iter"]), float(box["th_acceptstep"])
            th_grad, reg = float(box["th_grad"]), float(box["reg"])
        a = self._addresses
        status = self._kernel(
            self.T, self.ndx, a["nus"],
            a["Fz"], a["Fz_st"], a["Lz"], a["Lz_st"], a["Lzz"], a["Lzz_st"],
            a["fs"], int(bool(infeasible)), float(preg),
            a["Vx"], a["Vxx"], a["Q"], a["q"], a["K"], a["k"], a["Quuk"],
            bounded, u_lb, u_ub, us_ptr,
            max_iter, th_acc, th_grad, reg, alphas, n_alphas,
            int(bool(gap_terms)), a["work"], a["iwork"], a["d"], a["failed"],
        )
        self.status = int(status)
        if status == 0:
            self.d = (float(self._d[0]), float(self._d[1]))
            self.failed_knot = -1
            return True
        self.failed_knot = int(self._failed[0])
        return False

    def gap_model(self, dxs: Sequence[np.ndarray]) -> float:
        """FDDP's trial-dependent model term ``dv = -sum_t fs[t]' Vxx[t] dxs[t]``.

        ``dxs`` holds the ``T + 1`` deviations ``xs_try[t] ⊖ xs[t]`` of a trial; ``fs`` and
        ``Vxx`` are those of the last successful :meth:`run`.
        """
        np.concatenate(dxs, out=self._dx)
        a = self._addresses
        return float(self._gap_kernel(self.T, self.ndx, a["fs"], a["Vxx"], a["dx"], a["work"]))

    @property
    def failure_message(self) -> str:
        """What the last failed :meth:`run` ran into, and where."""
        what = _FAILURES.get(self.status, f"failure code {self.status}")
        where = "the terminal knot" if self.failed_knot == self.T else f"knot {self.failed_knot}"
        return f"{what} at {where}"
