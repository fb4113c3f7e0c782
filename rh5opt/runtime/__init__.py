"""The native runtime: rh5opt's compiled solver code, one library with one ABI.

``csrc/`` holds the C (``rh5_runtime.h`` declares every exported function):
``assembly.c`` (KKT/chain-rule assembly of the knot derivatives), ``backward.c`` (the
DDP / FDDP / box-FDDP backward pass with the box QP), ``rollout.c`` (the line-search
trial) and ``solver.c`` (the whole FDDP / box-FDDP solve on those, in caller memory). :mod:`.library` compiles them together once per machine, compiler and flags into
rh5opt's cache and loads the result with ctypes; the modules here drive it:

- :mod:`.assembly` -- :func:`rh5opt.knots.assembly.assemble` in C;
- :mod:`.backward` -- :class:`NativeBackwardPass`, one backward pass of a solver per call;
- :mod:`.rollout` -- :class:`~.rollout.NativeRollout`, one line-search trial per call,
  calling the CasADi-generated knot functions through their C symbols;
- :mod:`.solver` -- :class:`~.solver.NativeSolver`, a whole solve per call;
- :mod:`.abi` -- the names the ABI numbers (derivative blocks, knot kinds).

What binds a problem to them is :mod:`rh5opt.compiled.native`, the one binding.

The solvers choose the runtime with ``backend="native"`` (the default when it is
available) and keep their numpy implementation as ``backend="python"``, the reference
the native code is tested against (same iterates to rounding, tests/test_solvers_native.py).
Every fallback to a slower path warns once (:class:`NativeFallbackWarning`) naming the
cause and the cost.

Measured (``python -m rh5opt.peers.kernel_benchmark``; 2-core Sapphire Rapids Xeon, gcc 12,
``-O3 -march=native``), microseconds per knot of one backward pass, T = 113:

=====================  ==================  ==========  ==========  ==================
ndx / nu               case                python      native      Crocoddyl 3.2.1
=====================  ==================  ==========  ==========  ==================
42 / 15 (RH5 walking)  FDDP                39          19.5        44 (LQR model)
42 / 15                box-FDDP, 11-81 %   107-159     20-21
                       of controls clamped
12 / 6                 FDDP                15.6        1.7         2.3
54 / 26                FDDP                72          37          110
=====================  ==================  ==========  ==========  ==================
"""

from __future__ import annotations

from rh5opt.util.errors import unknown_name_error
from rh5opt.runtime.library import (
    NativeFallbackWarning,
    NativeUnavailable,
    RuntimeLibrary,
    compiler_present,
    load_library,
    native_available,
    warn_once,
)

#: Values of the solvers' ``backend`` setting.
BACKENDS = ("native", "python")


def resolve_backend(backend: str | None) -> str:
    """The backend a solver uses: ``backend`` itself, or for None "native" if available.

    Raises ValueError for an unknown name and NativeUnavailable if "native" is asked for
    explicitly but cannot be had; the default falls back to "python" with a warning.
    """
    if backend is None:
        ok, reason = native_available()
        if ok:
            return "native"
        warn_once(f"solver:{reason}",
                  f"rh5opt: the native runtime is unavailable ({reason}); the solvers use "
                  "the numpy implementation, which is several times slower per iteration "
                  "(the backward pass 2-9x, a whole W2 solve ~2.4x). Pass backend='python' "
                  "to choose it explicitly.", stacklevel=4)
        return "python"
    if backend not in BACKENDS:
        raise unknown_name_error("solver backend", backend, BACKENDS)
    if backend == "native":
        load_library()
    return backend


def __getattr__(name: str):
    # NativeBackwardPass and friends import numpy-heavy modules: loaded on first use.
    if name == "NativeBackwardPass":
        from rh5opt.runtime import backward

        return getattr(backward, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "BACKENDS",
    "NativeBackwardPass",
    "NativeFallbackWarning",
    "NativeUnavailable",
    "RuntimeLibrary",
    "compiler_present",
    "load_library",
    "native_available",
    "resolve_backend",
    "warn_once",
]
