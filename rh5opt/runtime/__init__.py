"""The native runtime: rh5opt's compiled solver code, one library with one ABI.

``csrc/`` holds the C (``rh5_runtime.h`` declares every exported function):
``assembly.c`` (KKT/chain-rule assembly of the knot derivatives), ``backward.c`` (the
DDP / FDDP / box-FDDP backward pass with the box QP), ``rollout.c`` (the line-search
trial) and ``solver.c`` (the whole FDDP / box-FDDP solve on those, in caller memory). :mod:`.library` compiles them together once per machine, compiler and flags into
rh5opt's cache and loads the result with ctypes; the modules here drive it:

- :mod:`.derivatives` -- :func:`rh5opt.knots.derivatives.knot_derivatives` in C;
- :mod:`.backward` -- :class:`NativeBackwardPass`, one backward pass of a solver per call;
- :mod:`.rollout` -- :class:`~.rollout.NativeRollout`, one line-search trial per call,
  calling the CasADi-generated knot functions through their C symbols;
- :mod:`.whole_solve` -- :class:`~.whole_solve.NativeSolver`, a whole solve per call;
- :mod:`.abi` -- the names the ABI numbers (derivative blocks, knot kinds).

What binds a problem to them is :mod:`rh5opt.compiled.native`, the one binding.

The C solve is the solver class :class:`rh5opt.solvers.NativeFDDP`; the numpy solvers of
:mod:`rh5opt.solvers` are the reference the C is tested against, pass by pass (the kernels
driven here, tests/test_solvers_native.py, tests/test_rollout_native.py) and solve by solve
(tests/test_solver_whole.py).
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

from rh5opt.runtime.library import (
    NativeFallbackWarning,
    NativeUnavailable,
    RuntimeLibrary,
    compiler_present,
    load_library,
    native_available,
    warn_once,
)

def __getattr__(name: str):
    # NativeBackwardPass and friends import numpy-heavy modules: loaded on first use.
    if name == "NativeBackwardPass":
        from rh5opt.runtime import backward

        return getattr(backward, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "NativeBackwardPass",
    "NativeFallbackWarning",
    "NativeUnavailable",
    "RuntimeLibrary",
    "compiler_present",
    "load_library",
    "native_available",
    "warn_once",
]
