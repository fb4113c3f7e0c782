"""Compile the native runtime (every ``csrc/*.c``) once into ONE library, cache it, load it.

The runtime is one shared library with one ABI (``csrc/rh5_runtime.h``,
``RH5_RUNTIME_ABI_VERSION``): the knot assembly, the backward pass with its box QP, the
line-search rollout, the whole box-FDDP solve and the hard-constraint outer loop around it. It lives in ``<rh5opt cache
dir>/runtime/`` (see :func:`rh5opt.codegen.cache.cache_dir`, which honours
``$RH5OPT_CACHE_DIR``) as a :class:`rh5opt.codegen.cache.CacheEntry`: the ``.so``, a JSON
sidecar with its checksum, the sources it was built from (concatenated, for the record)
and a lock file. The key hashes everything the binary depends on: the C sources, the
compiler (with its version banner), the flags, the Python ABI (``rh5_gather_arrays``
reads arrays through the buffer protocol when Python's headers are available) and,
because ``-march=native`` tunes the code to the CPU it is compiled on, the CPU model and
feature flags. Libraries are compiled to a temporary file and moved into place with
``os.replace``, under the entry's lock, so concurrent processes build once.

Flags, measured on the 2-core Xeon (Sapphire Rapids, gcc 12) this was written on: one
backward pass at T 113, ndx 42, nu 15 costs per knot (compile time in brackets)

=========================  ==============  ==========================================
``-O3 -march=native``      18.8 µs (2.3 s)  AVX-512 build: 8 x 2 register tiles
``-O3 -march=x86-64-v3``   19.6 µs (1.2 s)  AVX2: 4 x 2 tiles
``-O3``                    31.8 µs (1.0 s)  x86-64 baseline (SSE2): 2-double vectors
``-O2 -march=native``      34.9 µs (0.6 s)  -O2 does not unroll the tile loops
=========================  ==============  ==========================================

So ``-O3 -march=native`` it is, and ``-O3`` alone if the compiler rejects
``-march=native`` -- with a :class:`NativeFallbackWarning` naming the compiler's complaint
and the cost, because that build is ~1.7x slower. A build without Python's headers
(pointers then read in Python, ~1.5 µs per array instead of ~0.1 µs) also warns.

``RH5OPT_NO_COMPILE=1`` disables the runtime altogether, like the knot functions'
compilation (:mod:`rh5opt.codegen.compiler`).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import sys
import sysconfig
import tempfile
import threading
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from rh5opt.util import fallbacks
from rh5opt.codegen.cache import (CACHE_DIR_ENV, CacheEntry, build_library, compute_key,
                                  usable_cache_dir)
from rh5opt.codegen.compiler import (
    NO_COMPILE_ENV,
    REQUIRED_FLAGS,
    CompileError,
    Compiler,
    compile_disabled,
    find_compiler,
    machine_identity,
    run_compiler,
)

LIBRARY_NAME = "rh5opt_runtime"

#: Must equal RH5_RUNTIME_ABI_VERSION in csrc/rh5_runtime.h (checked when loading).
ABI_VERSION = 11

#: The runtime's C files, in link order, and its header, the ABI (all package data in csrc/;
#: the internal headers beside it are :func:`runtime_headers`).
SOURCES: tuple[str, ...] = ("assembly.c", "backward.c", "rollout.c", "solver.c", "outer.c")
HEADER = "rh5_runtime.h"

#: Flags tried in turn until one set compiles (see the module docstring).
FLAG_CHOICES: tuple[tuple[str, ...], ...] = (("-O3", "-march=native"), ("-O3",))

#: What a fallback build costs, for the warning (module docstring's measurements).
_FALLBACK_COSTS = {
    "march": "the backward pass is ~1.7x slower (31.8 vs 18.8 µs per knot at ndx 42, nu 15)",
    "python": "reading the derivative arrays costs ~1.5 µs instead of ~0.1 µs per array "
              "and backward pass",
}

_SUBDIR = "runtime"
#: RH5_THREADS: the whole solve may differentiate the knots in two threads (solver.c).
_LANGUAGE_FLAGS: tuple[str, ...] = ("-std=gnu99", "-DRH5_THREADS")


class NativeUnavailable(RuntimeError):
    """The native runtime cannot be used here; the message says why."""


class NativeFallbackWarning(fallbacks.FallbackWarning):
    """A slower path is used because the native runtime (or its fastest build) is
    unavailable; the message names the cause and the cost."""


def warn_once(key: str, message: str, stacklevel: int = 3) -> None:
    """Issue ``message`` as a :class:`NativeFallbackWarning` once per process and ``key``
    (:func:`rh5opt.util.fallbacks.warn_once`)."""
    fallbacks.warn_once(key, message, NativeFallbackWarning, stacklevel=stacklevel)


@dataclass(frozen=True)
class RuntimeLibrary:
    """The loaded runtime and how it was obtained.

    ``kernels`` is loaded with ``ctypes.CDLL`` (calls release the GIL); ``gather`` is
    ``rh5_gather_arrays`` through ``ctypes.PyDLL`` (it reads Python objects, so it keeps
    the GIL), or None when the library was built without Python's headers.
    """

    path: Path
    flags: tuple[str, ...]
    compiler: str
    kernels: ctypes.CDLL
    gather: Callable[..., int] | None
    compiled_seconds: float | None  # None: loaded from the cache


_lock = threading.Lock()
_loaded: RuntimeLibrary | None = None
_failures: dict[tuple, str] = {}


def source_dir():
    """The package directory holding the C sources (a Traversable)."""
    return resources.files(__package__).joinpath("csrc")


def runtime_headers() -> tuple[str, ...]:
    """The runtime's headers: :data:`HEADER` (the ABI) first, then every other ``csrc/*.h``
    (internal ones such as ``arena.h``), read from the directory so that a new header is in
    the cache key and in every export without a list to keep."""
    internal = sorted(f.name for f in source_dir().iterdir()
                      if f.name.endswith(".h") and f.name != HEADER)
    return (HEADER, *internal)


def source_files() -> dict[str, str]:
    """Name → text of every header and C source of the runtime."""
    d = source_dir()
    return {name: d.joinpath(name).read_text(encoding="utf-8")
            for name in (*runtime_headers(), *SOURCES)}


def source_text() -> str:
    """All sources concatenated, each after a ``/* ==== name */`` line (what the cache
    key hashes and the cache entry records)."""
    return "".join(f"/* ==== {name} */\n{text}" for name, text in source_files().items())


def load_library() -> RuntimeLibrary:
    """Return the runtime, compiling it on first use; raise NativeUnavailable if impossible.

    Thread-safe; the library is loaded once per process. ``RH5OPT_NO_COMPILE`` is honoured
    at every call, even after the library was loaded.
    """
    global _loaded
    if compile_disabled():
        raise NativeUnavailable(
            f"the native runtime is disabled by {NO_COMPILE_ENV}={os.environ[NO_COMPILE_ENV]}")
    with _lock:
        if _loaded is not None:
            return _loaded
        cc, reason = find_compiler()
        if cc is None:
            raise NativeUnavailable(reason)
        memo = (cc.identity, os.environ.get(CACHE_DIR_ENV, ""))  # failures are memoized
        if memo in _failures:
            raise NativeUnavailable(_failures[memo])
        try:
            _loaded = _build_and_load(cc)
        except NativeUnavailable as exc:
            _failures[memo] = str(exc)
            raise
        return _loaded


def native_available() -> tuple[bool, str]:
    """``(True, "")`` if the runtime loads here, else ``(False, why not)``."""
    try:
        load_library()
    except NativeUnavailable as exc:
        return False, str(exc)
    return True, ""


def compiler_present() -> bool:
    """Whether a C compiler is found and compiling is not disabled (then the runtime must
    build: the tests fail, rather than skip, if it does not)."""
    return find_compiler()[0] is not None


def _python_include_dirs() -> list[str] | None:
    """Directories holding Python.h and pyconfig.h, or None if the headers are missing."""
    paths = sysconfig.get_paths()
    dirs = [d for d in dict.fromkeys([paths.get("include"), paths.get("platinclude")]) if d]
    if not any(Path(d, "Python.h").is_file() for d in dirs):
        return None
    return dirs


def _python_abi() -> str:
    return f"{sys.implementation.cache_tag}|{sysconfig.get_config_var('EXT_SUFFIX')}|{sys.abiflags}"


@dataclass
class _Variant:
    flags: tuple[str, ...]
    with_python: bool
    entry: CacheEntry
    extra_flags: tuple[str, ...]
    fields: dict


def _variants(cc: Compiler, source: str, directory: Path) -> list[_Variant]:
    includes = _python_include_dirs()
    python_options = [True, False] if includes is not None else [False]
    variants = []
    for with_python in python_options:
        for flags in FLAG_CHOICES:
            extra: tuple[str, ...] = ()
            if with_python:
                extra = tuple(f"-I{d}" for d in includes) + ("-DRH5_WITH_PYTHON",)
                if sys.platform == "darwin":
                    extra += ("-undefined", "dynamic_lookup")
            fields: dict[str, object] = {
                "name": LIBRARY_NAME,
                "abi": ABI_VERSION,
                "source_sha256": hashlib.sha256(source.encode()).hexdigest(),
                "compiler": cc.identity,
                "flags": [*_LANGUAGE_FLAGS, *flags, *REQUIRED_FLAGS],
                "python": _python_abi() if with_python else None,
                "machine": machine_identity() if "-march=native" in flags else None,
            }
            entry = CacheEntry(name=LIBRARY_NAME, key=compute_key(fields), directory=directory)
            variants.append(_Variant(flags, with_python, entry, extra, fields))
    return variants


def _signature(variant: _Variant) -> dict:
    return {"abi": ABI_VERSION, "with_python": variant.with_python}


def _build_and_load(cc: Compiler) -> RuntimeLibrary:
    source = source_text()
    try:
        directory = usable_cache_dir() / _SUBDIR
        directory.mkdir(parents=True, exist_ok=True)
    except (OSError, ValueError) as exc:
        raise NativeUnavailable(f"no usable cache directory for the native runtime: {exc}") from exc
    errors: list[tuple[_Variant, str]] = []
    for variant in _variants(cc, source, directory):
        try:
            seconds = _ensure_built(variant, cc, source)
            lib = _load(variant, cc, seconds)
        except (CompileError, OSError, NativeUnavailable) as exc:
            errors.append((variant, str(exc)))
            continue
        _warn_about_fallback(variant, errors)
        return lib
    raise NativeUnavailable("could not build the native runtime:\n" + "\n".join(
        f"{' '.join(v.flags)}{' with Python headers' if v.with_python else ''}: {e}"
        for v, e in errors))


def _warn_about_fallback(chosen: _Variant, errors: list[tuple[_Variant, str]]) -> None:
    """Warn (once) if a faster variant than ``chosen`` failed, naming why and the cost."""
    def first_line(message: str) -> str:
        lines = [ln for ln in message.splitlines()[1:] if ln.strip()] or message.splitlines()
        return lines[0].strip()[:200] if lines else message

    if "-march=native" not in chosen.flags:
        failed = [e for v, e in errors if "-march=native" in v.flags]
        if failed:
            warn_once("march", "rh5opt: the native runtime was built without -march=native, "
                      f"which the compiler rejected ({first_line(failed[0])}); "
                      f"{_FALLBACK_COSTS['march']}.", stacklevel=5)
    if not chosen.with_python and _python_include_dirs() is not None:
        failed = [e for v, e in errors if v.with_python]
        if failed:
            warn_once("python", "rh5opt: the native runtime was built without Python's "
                      f"headers ({first_line(failed[0])}); {_FALLBACK_COSTS['python']}.",
                      stacklevel=5)


def _ensure_built(variant: _Variant, cc: Compiler, source: str,
                  force: bool = False) -> float | None:
    """Build the variant's library unless a valid one is cached; return the build time."""
    return build_library(
        variant.entry, source=source, force=force, signature=_signature(variant),
        metadata={**{k: v for k, v in variant.fields.items() if k != "name"}, "name": LIBRARY_NAME},
        build=lambda _src, out: compile_runtime(cc, out, [*variant.flags, *variant.extra_flags]))


def compile_runtime(cc: Compiler, output: Path, flags: list[str]) -> None:
    """Compile every runtime source together into the shared library ``output``.

    The sources are copied from the package into a temporary directory first (the package
    may be read-only or zipped). Raises CompileError with the compiler's complaint.
    """
    with tempfile.TemporaryDirectory(prefix="rh5opt-runtime-") as tmp:
        paths = []
        for name, text in source_files().items():
            path = Path(tmp, name)
            path.write_text(text, encoding="utf-8")
            if name.endswith(".c"):
                paths.append(str(path))
        cmd = [*cc.command, *_LANGUAGE_FLAGS, *flags, *REQUIRED_FLAGS, f"-I{tmp}", "-o",
               str(output), *paths, "-lm"]
        run_compiler(cmd, output, "the native runtime")


def _load(variant: _Variant, cc: Compiler, seconds: float | None) -> RuntimeLibrary:
    """Load and check the library; a cached one that does not load is rebuilt once."""
    try:
        return _open(variant, cc, seconds)
    except (OSError, NativeUnavailable):
        if seconds is not None:  # freshly built: rebuilding would not help
            raise
    seconds = _ensure_built(variant, cc, source_text(), force=True)
    return _open(variant, cc, seconds)


def _open(variant: _Variant, cc: Compiler, seconds: float | None) -> RuntimeLibrary:
    path = variant.entry.library
    kernels = ctypes.CDLL(str(path))
    kernels.rh5_runtime_abi_version.restype = ctypes.c_int
    abi = kernels.rh5_runtime_abi_version()
    if abi != ABI_VERSION:
        raise NativeUnavailable(f"{path} has ABI version {abi}, expected {ABI_VERSION}")
    _declare(kernels)
    gather = None
    if variant.with_python:
        gather = ctypes.PyDLL(str(path)).rh5_gather_arrays
        gather.restype = ctypes.c_ssize_t
        gather.argtypes = [ctypes.py_object, ctypes.c_ssize_t, ctypes.c_ssize_t, ctypes.c_int,
                           ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
    return RuntimeLibrary(path=path, flags=variant.flags, compiler=cc.identity, kernels=kernels,
                          gather=gather, compiled_seconds=seconds)


def _declare(lib: ctypes.CDLL) -> None:
    """Argument and result types of the exported functions (see csrc/rh5_runtime.h)."""
    p, i, d, i64 = ctypes.c_void_p, ctypes.c_int, ctypes.c_double, ctypes.c_int64
    # assembly.c
    lib.rh5_assembly_work_size.restype = i64
    lib.rh5_assembly_work_size.argtypes = [i, i, i]
    lib.rh5_assembly_iwork_size.restype = i64
    lib.rh5_assembly_iwork_size.argtypes = [i, i, i]
    lib.rh5_assemble.restype = i
    lib.rh5_assemble.argtypes = [i, i, i, i, i, d, p, p, p, p, p, p, p, p]
    # backward.c
    lib.rh5_backward_work_size.restype = None
    lib.rh5_backward_work_size.argtypes = [i, i, i, p, p]
    lib.rh5_box_qp.restype = i
    lib.rh5_box_qp.argtypes = [i, p, p, p, p, p, i, d, d, d, p, i, p, p, p, p, p, p, p]
    lib.rh5_gap_model.restype = d
    lib.rh5_gap_model.argtypes = [i, i, p, p, p, p]
    lib.rh5_backward_pass.restype = i
    lib.rh5_backward_pass.argtypes = [
        i, i, p,            # T, ndx, nus
        p, p, p, p, p, p,   # Fz, Fz strides, Lz, Lz strides, Lzz, Lzz strides
        p, i, d,            # fs, infeasible, preg
        p, p, p, p,         # Vx, Vxx, Q pointers, q pointers
        p, p, p,            # K, k, Quuk
        p, p, p, p,         # bounded, u_lb, u_ub, us
        i, d, d, d, p, i,   # box-QP settings and alphas
        i, p, p, p, p,      # gap_terms, work, iwork, d, failed_knot
    ]
    lib.rh5_backward_pass_factored.restype = i
    lib.rh5_backward_pass_factored.argtypes = [
        i, i, p, p,         # T, ndx, nus, transitions (rh5_transition[T])
        p, p, p, p,         # Lz, Lz strides, Lzz, Lzz strides
        p, i, d,            # fs, infeasible, preg
        p, p, p, p,         # Vx, Vxx, Q pointers, q pointers
        p, p, p,            # K, k, Quuk
        p, p, p, p,         # bounded, u_lb, u_ub, us
        i, d, d, d, p, i,   # box-QP settings and alphas
        i, p, p, p, p,      # gap_terms, work, iwork, d, failed_knot
    ]
    # rollout.c
    lib.rh5_rollout.restype = i
    lib.rh5_rollout.argtypes = [
        i, i, i, p,             # T, nx, ndx, nus
        p, p, p, p, p,          # x0, xs, us, k, K
        p, d, i,                # fs, alpha, keep_gaps
        p, p, p,                # bounded, lb, ub
        p, p, p,                # fn, params, res
        p, p, p,                # seen_x, seen_u, seen_flag
        p, p,                   # integrate, difference
        p, p, p,                # xs_try, us_try, dxs
        p, p, p, p,             # arg, resw, iw, w
        p, p, p,                # scratch, cost, failed_knot
    ]
    # solver.c (the structures are declared in rh5opt.runtime.whole_solve)
    lib.rh5_solver_workspace_size.restype = i64
    lib.rh5_solver_workspace_size.argtypes = [p]
    lib.rh5_solver_init.restype = i
    lib.rh5_solver_init.argtypes = [p, i64, p, p, p]
    lib.rh5_solver_retarget.restype = i
    lib.rh5_solver_retarget.argtypes = [p, p]
    lib.rh5_solver_values_reused.restype = i
    lib.rh5_solver_values_reused.argtypes = [p]
    lib.rh5_solver_prepare.restype = i
    lib.rh5_solver_prepare.argtypes = [p, ctypes.c_double]
    lib.rh5_solver_backward_reused.restype = i
    lib.rh5_solver_backward_reused.argtypes = [p]
    lib.rh5_solver_derivatives_reused.restype = i
    lib.rh5_solver_derivatives_reused.argtypes = [p]
    lib.rh5_solver_set_x0.restype = i
    lib.rh5_solver_set_x0.argtypes = [p, p]
    lib.rh5_solver_set_params.restype = i
    lib.rh5_solver_set_params.argtypes = [p, i, p]
    lib.rh5_solver_warm_start.restype = i
    lib.rh5_solver_warm_start.argtypes = [p, p, p, i]
    lib.rh5_solver_solve.restype = i
    lib.rh5_solver_solve.argtypes = [p, i, d]
    lib.rh5_solver_result.restype = None
    lib.rh5_solver_result.argtypes = [p, p]
    for name in ("rh5_solver_xs", "rh5_solver_us", "rh5_solver_log", "rh5_solver_Vx",
                 "rh5_solver_Vxx", "rh5_solver_K", "rh5_solver_k"):
        getattr(lib, name).restype = p
        getattr(lib, name).argtypes = [p]
    lib.rh5_solver_forces.restype = p
    lib.rh5_solver_forces.argtypes = [p, i]
    lib.rh5_settings_default.restype = None
    lib.rh5_settings_default.argtypes = [p]
    lib.rh5_solver_params.restype = p
    lib.rh5_solver_params.argtypes = [p, i]
    lib.rh5_solver_set_stop.restype = i
    lib.rh5_solver_set_stop.argtypes = [p, d]
    lib.rh5_solver_clear_policy.restype = None
    lib.rh5_solver_clear_policy.argtypes = [p]
    # outer.c (the structures are declared in rh5opt.runtime.outer_solve)
    lib.rh5_outer_settings_default.restype = None
    lib.rh5_outer_settings_default.argtypes = [p]
    lib.rh5_outer_rows.restype = i64
    lib.rh5_outer_rows.argtypes = [p, p, p]
    lib.rh5_outer_workspace_size.restype = i64
    lib.rh5_outer_workspace_size.argtypes = [p, p]
    lib.rh5_outer_init.restype = i
    lib.rh5_outer_init.argtypes = [p, i64, p, p, p, p]
    lib.rh5_outer_solve.restype = i
    lib.rh5_outer_solve.argtypes = [p, p, p, i, i, d]
    lib.rh5_outer_result_get.restype = None
    lib.rh5_outer_result_get.argtypes = [p, p]
    for name in ("rh5_outer_log", "rh5_outer_inner_log", "rh5_outer_constraints",
                 "rh5_outer_multipliers", "rh5_outer_penalties"):
        getattr(lib, name).restype = p
        getattr(lib, name).argtypes = [p]
