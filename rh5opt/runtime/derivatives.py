"""The runtime's knot derivatives: :func:`rh5opt.knots.derivatives.knot_derivatives` in C (Euler running,
impulse, terminal knots).

``csrc/assembly.c`` computes, knot after knot of one structure, what
the numpy reference in :mod:`rh5opt.knots.derivatives` computes with batched LAPACK: the KKT
sensitivities ``D`` (by a sparsity-preserving ``M = LᵀL`` factorization and the Schur
complement in factored form), the chain rule for the cost and the transition Jacobian.
Every product skips exact zeros of its left factor, so the zeros of the mass matrix's
factor, the contact Jacobian, the integrator Jacobians and the cost Hessians cost
nothing, wherever they are; the results equal the dense formulas to rounding (tested to
1e-12 relative in tests/test_derivatives_native.py).

:func:`knot_derivatives` uses it by default when it is available (``backend=None``), else the
numpy path, with one warning per process; ``backend="native"`` forces it (raising
NativeUnavailable if it cannot be built), ``backend="numpy"`` forces the reference.
A knot the kernel cannot factor (``M`` or the Schur complement not positive definite) is
recomputed by numpy's general inverses, with one warning per process and structure.
``RH5OPT_NO_COMPILE=1`` disables it. Measured (2-core Sapphire Rapids Xeon, gcc 12,
``-O3 -march=native``, under load; CPU time per knot of one ``knot_derivatives`` call):

==========================  ==========  ==========
structure                   numpy       native
==========================  ==========  ==========
W2 running, 12 / 6 forces   34-42 µs    16-17 µs
J2 running, 12 forces       63-111 µs   24 µs
J2 running, flight          38 µs       15 µs
==========================  ==========  ==========

Single-knot groups (impulse, terminal) are dominated by the ~17 µs of Python around the
call. Compiling takes ~1 s once per machine.
"""

from __future__ import annotations

import numpy as np

from typing import NamedTuple

from rh5opt.runtime.abi import BLOCKS, KINDS as _KINDS
from rh5opt.runtime.library import NativeUnavailable, RuntimeLibrary, load_library, native_available
_FLOAT64 = np.dtype(np.float64)

#: Failure codes of rh5_assemble.
FAILURES = {1: "mass matrix not positive definite",
            2: "J M⁻¹ Jᵀ not positive definite (contact Jacobian rank deficient)"}


class AssembledDerivatives(NamedTuple):
    """The C-ordered stacks of ``n`` knots: ``Fz`` (n, ndx, nz), ``Lz`` (n, nz), ``Lzz``."""

    Fz: np.ndarray
    Lz: np.ndarray
    Lzz: np.ndarray


class AssemblyFailure(ArithmeticError):
    """A factorization in the native kernel failed at a knot (the numpy path may still
    succeed, with its general inverses)."""


def _expected_shapes(F, n: int) -> dict[str, tuple[int, ...]]:
    nv, nc = F.nv, F.nc
    nd = nv + nc
    nz = 2 * nv + (F.nu if F.kind == "running" else 0)
    return {"M": (n, nv, nv), "J": (n, nc, nv), "dr": (n, nd, nz), "Jq_int": (n, nv, nv),
            "Jv_int": (n, nv, nv), "g_z": (n, nz), "g_d": (n, nd), "H_zz": (n, nz, nz),
            "H_zd": (n, nz, nd), "H_dd": (n, nd, nd)}


class _Workspace:
    """Work buffers of one structure's sizes, reused across calls."""

    def __init__(self, lib: RuntimeLibrary, nv: int, nc: int, nu: int) -> None:
        k = lib.kernels
        self.work = np.zeros(k.rh5_assembly_work_size(nv, nc, nu))
        self.iwork = np.zeros(k.rh5_assembly_iwork_size(nv, nc, nu), dtype=np.intc)
        self.pointers = np.zeros(len(BLOCKS), dtype=np.uintp)
        self.strides = np.zeros((len(BLOCKS), 3), dtype=np.int64)
        self.failed = np.zeros(1, dtype=np.intc)
        self.addresses = tuple(a.ctypes.data for a in (self.pointers, self.strides, self.work,
                                                        self.iwork, self.failed))


_workspaces: dict[tuple, _Workspace] = {}


def knot_derivatives_native(F, blocks: dict[str, np.ndarray],
                    library: RuntimeLibrary | None = None) -> AssembledDerivatives:
    """:func:`rh5opt.knots.derivatives.knot_derivatives` computed by the C kernel.

    ``F`` is the structure's layout (``kind``, ``nv``, ``nc``, ``nu``, ``dt``: a
    :class:`rh5opt.knots.KnotFunctions`), ``blocks`` its stacked ``diff`` outputs. Raises ValueError for an unsupported knot kind or a block of the wrong shape,
    NativeUnavailable if the kernel cannot be had and AssemblyFailure if ``M`` or the Schur
    complement is not positive definite at some knot. Not thread-safe per structure size
    (the work buffers are shared).
    """
    if F.kind not in _KINDS:
        raise ValueError(f"native assembly handles running, impulse and terminal knots, "
                         f"not {F.kind!r}")
    lib = library if library is not None else load_library()
    nv, nc = F.nv, F.nc
    nu = F.nu if F.kind == "running" else 0
    ndx = 2 * nv
    nz = ndx + nu
    n = blocks["H_zz"].shape[0]
    shapes = _expected_shapes(F, n)
    key = (id(lib), nv, nc, nu)
    ws = _workspaces.get(key)
    if ws is None:
        ws = _workspaces[key] = _Workspace(lib, nv, nc, nu)
    required = {"g_z", "H_zz"}
    if F.kind != "terminal":
        required |= {"M", "dr"} | ({"J"} if nc else set())
    if F.kind == "running":
        required |= {"Jq_int", "Jv_int"}
    keep = []  # converted copies stay alive until the kernel returns
    ws.pointers[:] = 0
    ws.strides[:] = 0
    for b, name in enumerate(BLOCKS):
        a = blocks.get(name)
        if a is None or (name == "J" and nc == 0) or (F.kind == "terminal" and name not in required):
            if name in required:
                raise ValueError(f"{F.kind} knot: block {name!r} is missing")
            continue
        if name not in required and name not in ("g_d", "H_zd", "H_dd"):
            continue  # e.g. integrator blocks of an impulse knot are not used
        a = np.asarray(a)
        want = shapes[name]
        if a.ndim == 3 and len(want) == 2 and a.shape[2] == 1:
            a = a[:, :, 0]
        if a.shape != want:
            raise ValueError(f"{F.kind} knot: block {name!r} has shape {a.shape}, "
                             f"expected {want}")
        if a.dtype != _FLOAT64 or not a.flags.aligned or any(
                s % 8 for s, d in zip(a.strides, a.shape) if d > 1):
            a = np.ascontiguousarray(a, dtype=_FLOAT64)
        keep.append(a)
        ws.pointers[b] = a.ctypes.data
        ws.strides[b, :a.ndim] = [s // 8 if d > 1 else 0 for s, d in zip(a.strides, a.shape)]
    Fz = np.empty((n, ndx, nz))
    Lz = np.empty((n, nz))
    Lzz = np.empty((n, nz, nz))
    pp, sp, wp, ip, fp = ws.addresses
    status = lib.kernels.rh5_assemble(n, _KINDS[F.kind], nv, nc, nu, float(F.dt), pp, sp,
                                      Fz.ctypes.data, Lz.ctypes.data, Lzz.ctypes.data,
                                      wp, ip, fp)
    del keep
    if status != 0:
        raise AssemblyFailure(f"{FAILURES.get(status, status)} at knot {int(ws.failed[0])} "
                              f"of the {F.kind} structure")
    return AssembledDerivatives(Fz, Lz, Lzz)


__all__ = ["AssemblyFailure", "NativeUnavailable", "RuntimeLibrary", "knot_derivatives_native",
           "load_library", "native_available"]
