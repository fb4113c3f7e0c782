"""CasADi Functions → generated C → compiled, cached shared libraries → fast numpy calls.

The pipeline, one module per step:

- ``batch``: ``batched(f, n)`` maps a knot function over all ``n`` knots of a structure,
  so that one call (and one compiled library) evaluates them all;
- ``build``: ``compile_function(f)`` / ``compile_functions([f, g, ...])`` generate C with
  ``casadi.CodeGenerator``, compile it with the system compiler (several at once, in
  parallel) and load it with ``casadi.external``; without a compiler they warn and return
  the function for CasADi's interpreter;
- ``cache``: libraries live in ``$RH5OPT_CACHE_DIR`` (default ``$XDG_CACHE_HOME/rh5opt``
  or ``~/.cache/rh5opt``), keyed by the sha256 of the generated code, the compiler and
  its flags; corrupt or stale entries are detected and rebuilt;
- ``compiler``: finds ``$CC``/cc/gcc/clang; ``RH5OPT_NO_COMPILE=1`` disables compiling;
- ``buffers``: ``CompiledFunction`` evaluates on numpy arrays through CasADi's buffer API,
  writing into preallocated outputs.

Typical use::

    dyn = CompiledFunction(compile_function(batched(knot_dynamics, n_knots)), batch=n_knots)
    fx, fu = dyn(xs, us)          # views, overwritten by the next call

Measurements behind the defaults (2-core machine, gcc 12, CasADi 3.8.2): the compile and
run times that chose ``-O1`` are tabulated at ``compiler.DEFAULT_FLAGS``; the call
overhead that motivates ``CompiledFunction`` is in the ``buffers`` module docstring; the
cost of ``parallelization="thread"`` is in ``batch``.
"""

from rh5opt.codegen.batch import PARALLELIZATIONS, batched
from rh5opt.codegen.buffers import CompiledFunction
from rh5opt.codegen.build import (
    CacheRebuildWarning,
    CodegenWarning,
    InterpreterFallbackWarning,
    compile_function,
    compile_functions,
    library_path,
)
from rh5opt.codegen.cache import CACHE_DIR_ENV, cache_dir, library_dir
from rh5opt.codegen.compiler import (
    DEFAULT_FLAGS,
    NO_COMPILE_ENV,
    REQUIRED_FLAGS,
    CompileError,
    find_compiler,
)

__all__ = [
    "CACHE_DIR_ENV",
    "DEFAULT_FLAGS",
    "NO_COMPILE_ENV",
    "PARALLELIZATIONS",
    "REQUIRED_FLAGS",
    "CacheRebuildWarning",
    "CodegenWarning",
    "CompileError",
    "CompiledFunction",
    "InterpreterFallbackWarning",
    "batched",
    "cache_dir",
    "compile_function",
    "compile_functions",
    "find_compiler",
    "library_dir",
    "library_path",
]
