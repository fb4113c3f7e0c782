"""Compile the solvers' C kernels (``backward.c``) once, cache the library, load it with ctypes.

The library lives in ``<rh5opt cache dir>/solvers/`` (see :func:`rh5opt.codegen.cache.cache_dir`,
which honours ``$RH5OPT_CACHE_DIR``), as a :class:`rh5opt.codegen.cache.CacheEntry`: the
``.so``, a JSON sidecar with its checksum, the C source it was built from and a lock
file. The key hashes everything the binary depends on: the C source, the compiler (with
its version banner), the flags, the Python ABI (the file reads arrays through the
buffer protocol) and, because ``-march=native`` tunes the code to the CPU it is compiled
on, the CPU model and feature flags. Libraries are compiled to a temporary file and moved
into place with ``os.replace``, under the entry's lock, so concurrent processes build once.

Flags, measured on the 2-core Xeon (Sapphire Rapids, gcc 12) this was written on: one
backward pass at T 113, ndx 42, nu 15 costs per knot (compile time in brackets)

=========================  ==============  ==========================================
``-O3 -march=native``      18.8 µs (2.3 s)  AVX-512 build: 8 x 2 register tiles
``-O3 -march=x86-64-v3``   19.6 µs (1.2 s)  AVX2: 4 x 2 tiles
``-O3``                    31.8 µs (1.0 s)  x86-64 baseline (SSE2): 2-double vectors
``-O2 -march=native``      34.9 µs (0.6 s)  -O2 does not unroll the tile loops
``-O2``                    75.6 µs (0.5 s)
=========================  ==============  ==========================================

(the numpy reference: 39 µs; Crocoddyl 3.2.1's backwardPass: 44 µs). So ``-O3
-march=native`` it is, and ``-O3`` alone if the compiler rejects ``-march=native``.

``RH5OPT_NO_COMPILE=1`` disables the native kernels altogether, like the knot functions'
compilation (:mod:`rh5opt.codegen.compiler`).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import sys
import sysconfig
import threading
from collections.abc import Callable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from rh5opt.codegen.cache import (
    CACHE_DIR_ENV,
    CacheEntry,
    cache_dir,
    compute_key,
    build_library,
)
from rh5opt.codegen.compiler import (
    NO_COMPILE_ENV,
    REQUIRED_FLAGS,
    CompileError,
    Compiler,
    compile_disabled,
    find_compiler,
)

SOURCE_NAME = "backward.c"
LIBRARY_NAME = "rh5opt_solver_kernels"

#: Must equal RH5_ABI_VERSION in backward.c (checked when the library is loaded).
ABI_VERSION = 1

#: Flags tried in turn until one set compiles (see the module docstring).
FLAG_CHOICES: tuple[tuple[str, ...], ...] = (("-O3", "-march=native"), ("-O3",))

_SUBDIR = "solvers"


class NativeUnavailable(RuntimeError):
    """The native kernels cannot be used here; the message says why."""


@dataclass(frozen=True)
class NativeLibrary:
    """The loaded kernels and how they were obtained.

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
_loaded: NativeLibrary | None = None
_failures: dict[tuple, str] = {}


def source_text() -> str:
    """The C source shipped with the package."""
    return resources.files(__package__).joinpath(SOURCE_NAME).read_text(encoding="utf-8")


def load_library() -> NativeLibrary:
    """Return the kernels, compiling them on first use; raise NativeUnavailable if impossible.

    Thread-safe; the library is loaded once per process. ``RH5OPT_NO_COMPILE`` is honoured
    at every call, even after the library was loaded.
    """
    global _loaded
    if compile_disabled():
        raise NativeUnavailable(
            f"native kernels are disabled by {NO_COMPILE_ENV}={os.environ[NO_COMPILE_ENV]}"
        )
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


def _python_include_dirs() -> list[str] | None:
    """Directories holding Python.h and pyconfig.h, or None if the headers are missing."""
    paths = sysconfig.get_paths()
    dirs = [d for d in dict.fromkeys([paths.get("include"), paths.get("platinclude")]) if d]
    if not any(Path(d, "Python.h").is_file() for d in dirs):
        return None
    return dirs


def _python_abi() -> str:
    return f"{sys.implementation.cache_tag}|{sysconfig.get_config_var('EXT_SUFFIX')}|{sys.abiflags}"


def _machine_identity() -> str:
    """CPU model and feature flags: what ``-march=native`` compiles for."""
    parts = [platform.machine(), platform.processor()]
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as fh:
            wanted = {"model name", "flags", "Features", "CPU part", "CPU implementer"}
            seen: set[str] = set()
            for line in fh:
                name, _, value = line.partition(":")
                name = name.strip()
                if name in wanted and name not in seen:
                    seen.add(name)
                    parts.append(f"{name}={value.strip()}")
                if not line.strip() and seen:  # first processor block only
                    break
    except OSError:
        parts.append(platform.platform())
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()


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
                "flags": [*flags, *REQUIRED_FLAGS],
                "python": _python_abi() if with_python else None,
                "machine": _machine_identity() if "-march=native" in flags else None,
            }
            entry = CacheEntry(name=LIBRARY_NAME, key=compute_key(fields), directory=directory)
            variants.append(_Variant(flags, with_python, entry, extra, fields))
    return variants


def _signature(variant: _Variant) -> dict:
    return {"abi": ABI_VERSION, "with_python": variant.with_python}


def _build_and_load(cc: Compiler) -> NativeLibrary:
    source = source_text()
    try:
        directory = cache_dir() / _SUBDIR
        directory.mkdir(parents=True, exist_ok=True)
    except (OSError, ValueError) as exc:
        raise NativeUnavailable(f"no usable cache directory for the native kernels: {exc}") from exc
    errors = []
    for variant in _variants(cc, source, directory):
        try:
            seconds = _ensure_built(variant, cc, source)
            return _load(variant, cc, seconds)
        except (CompileError, OSError, NativeUnavailable) as exc:
            errors.append(f"{' '.join(variant.flags)}"
                          f"{' with Python headers' if variant.with_python else ''}: {exc}")
    raise NativeUnavailable("could not build the native kernels:\n" + "\n".join(errors))


def _ensure_built(
    variant: _Variant, cc: Compiler, source: str, force: bool = False
) -> float | None:
    """Build the variant's library unless a valid one is cached; return the build time."""
    return build_library(
        variant.entry, source=source, force=force, signature=_signature(variant),
        metadata={**{k: v for k, v in variant.fields.items() if k != "name"}, "name": LIBRARY_NAME},
        build=lambda src, out: cc.build(src, out, [*variant.flags, *variant.extra_flags]))


def _load(variant: _Variant, cc: Compiler, seconds: float | None) -> NativeLibrary:
    """Load and check the library; a cached one that does not load is rebuilt once."""
    try:
        return _open(variant, cc, seconds)
    except (OSError, NativeUnavailable):
        if seconds is not None:  # freshly built: rebuilding would not help
            raise
    seconds = _ensure_built(variant, cc, source_text(), force=True)
    return _open(variant, cc, seconds)


def _open(variant: _Variant, cc: Compiler, seconds: float | None) -> NativeLibrary:
    path = variant.entry.library
    kernels = ctypes.CDLL(str(path))
    kernels.rh5_abi_version.restype = ctypes.c_int
    abi = kernels.rh5_abi_version()
    if abi != ABI_VERSION:
        raise NativeUnavailable(f"{path} has ABI version {abi}, expected {ABI_VERSION}")
    _declare(kernels)
    gather = None
    if variant.with_python:
        gather = ctypes.PyDLL(str(path)).rh5_gather_arrays
        gather.restype = ctypes.c_ssize_t
        gather.argtypes = [ctypes.py_object, ctypes.c_ssize_t, ctypes.c_ssize_t, ctypes.c_int,
                           ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
    return NativeLibrary(path=path, flags=variant.flags, compiler=cc.identity, kernels=kernels,
                         gather=gather, compiled_seconds=seconds)


def _declare(lib: ctypes.CDLL) -> None:
    """Argument and result types of the exported kernels (see backward.c)."""
    p, i, d = ctypes.c_void_p, ctypes.c_int, ctypes.c_double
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
