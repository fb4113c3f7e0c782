"""Compiled C for the solvers' inner loops: the backward pass (box QP included).

``backward.c`` (shipped as package data) holds the kernels; :mod:`.library` compiles it
once per machine, compiler and flags into rh5opt's cache and loads it with ctypes;
:class:`.backward.NativeBackwardPass` runs one backward pass of a solver in one call
(plus FDDP's expected-improvement sums). The solvers choose it with ``backend="native"``
(the default when it is available) and keep their numpy implementation as
``backend="python"``, the reference the native code is tested against (same iterates to
rounding, see tests/test_solvers_native.py).

Measured (``python -m rh5opt.solvers.native.benchmark``; 2-core Sapphire Rapids Xeon,
gcc 12, ``-O3 -march=native``), microseconds per knot of one backward pass, T = 113:

=====================  ==================  ==========  ==========  ==================
ndx / nu               case                python      native      Crocoddyl 3.2.1
=====================  ==================  ==========  ==========  ==================
42 / 15 (RH5 walking)  FDDP                39          19.5        44 (LQR model)
42 / 15                box-FDDP, 11-81 %   107-159     20-21
                       of controls clamped
12 / 6                 FDDP                15.6        1.7         2.3
54 / 26                FDDP                72          37          110
=====================  ==================  ==========  ==========  ==================

On the RH5 W2 walking case (T 113, box-FDDP, 26 iterations) the backward pass fell from
~15 ms to ~3 ms per iteration; compiling takes ~2-3 s once per machine.
"""

from __future__ import annotations

import warnings

from rh5opt.errors import unknown_name_error
from rh5opt.solvers.native.backward import NativeBackwardPass, solve_box_qp_native
from rh5opt.solvers.native.library import NativeLibrary, NativeUnavailable, load_library

#: Values of the solvers' ``backend`` setting.
BACKENDS = ("native", "python")


class NativeFallbackWarning(RuntimeWarning):
    """The default native backend is unavailable; the solver uses the numpy reference."""


def native_available() -> tuple[bool, str]:
    """``(True, "")`` if the native kernels load here, else ``(False, why not)``."""
    try:
        load_library()
    except NativeUnavailable as exc:
        return False, str(exc)
    return True, ""


def resolve_backend(backend: str | None) -> str:
    """The backend a solver uses: ``backend`` itself, or for None "native" if available.

    Raises ValueError for an unknown name and NativeUnavailable if "native" is asked for
    explicitly but cannot be had; the default falls back to "python" with a warning.
    """
    if backend is None:
        ok, reason = native_available()
        if ok:
            return "native"
        warnings.warn(
            f"rh5opt: the solvers' compiled backward pass is unavailable ({reason}); using "
            "the numpy implementation, which is several times slower per iteration. Pass "
            "backend='python' to choose it explicitly.",
            NativeFallbackWarning,
            stacklevel=3,
        )
        return "python"
    if backend not in BACKENDS:
        raise unknown_name_error("solver backend", backend, BACKENDS)
    if backend == "native":
        load_library()
    return backend


__all__ = [
    "BACKENDS",
    "NativeBackwardPass",
    "NativeFallbackWarning",
    "NativeLibrary",
    "NativeUnavailable",
    "load_library",
    "native_available",
    "resolve_backend",
    "solve_box_qp_native",
]
