"""Compile the knot-assembly kernel (``assembly.c``) once, cache the library, load it with ctypes.

The same scheme as the solvers' kernels (:mod:`rh5opt.solvers.native.library`, whose
module docstring explains the cache key and the choice of flags): the library lives in
``<rh5opt cache dir>/knots/`` as a :class:`rh5opt.codegen.cache.CacheEntry`, keyed by the
C source, the compiler, the flags and, for ``-march=native``, the CPU; it is built into a
temporary file and moved into place under the entry's lock. ``-O3 -march=native`` is tried
first, then ``-O3``. The kernel reads raw pointers only (no Python headers needed).

``RH5OPT_NO_COMPILE=1`` disables it, like every compiled part of rh5opt.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import threading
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
from rh5opt.solvers.native.library import NativeUnavailable, _machine_identity

SOURCE_NAME = "assembly.c"
LIBRARY_NAME = "rh5opt_assembly_kernels"

#: Must equal RH5_ASSEMBLY_ABI_VERSION in assembly.c (checked when the library is loaded).
ABI_VERSION = 1

FLAG_CHOICES: tuple[tuple[str, ...], ...] = (("-O3", "-march=native"), ("-O3",))

_SUBDIR = "knots"


@dataclass(frozen=True)
class AssemblyLibrary:
    """The loaded kernel (``ctypes.CDLL``: calls release the GIL) and how it was obtained."""

    path: Path
    flags: tuple[str, ...]
    compiler: str
    kernels: ctypes.CDLL
    compiled_seconds: float | None  # None: loaded from the cache


_lock = threading.Lock()
_loaded: AssemblyLibrary | None = None
_failures: dict[tuple, str] = {}


def source_text() -> str:
    """The C source shipped with the package."""
    return resources.files(__package__).joinpath(SOURCE_NAME).read_text(encoding="utf-8")


def load_library() -> AssemblyLibrary:
    """Return the kernel, compiling it on first use; raise NativeUnavailable if impossible.

    Thread-safe, loaded once per process; ``RH5OPT_NO_COMPILE`` is honoured at every call.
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
        memo = (cc.identity, os.environ.get(CACHE_DIR_ENV, ""))
        if memo in _failures:
            raise NativeUnavailable(_failures[memo])
        try:
            _loaded = _build_and_load(cc)
        except NativeUnavailable as exc:
            _failures[memo] = str(exc)
            raise
        return _loaded


def _entry(cc: Compiler, source: str, flags: tuple[str, ...], directory: Path):
    fields: dict[str, object] = {
        "name": LIBRARY_NAME,
        "abi": ABI_VERSION,
        "source_sha256": hashlib.sha256(source.encode()).hexdigest(),
        "compiler": cc.identity,
        "flags": [*flags, *REQUIRED_FLAGS],
        "machine": _machine_identity() if "-march=native" in flags else None,
    }
    return CacheEntry(name=LIBRARY_NAME, key=compute_key(fields), directory=directory), fields


def _build_and_load(cc: Compiler) -> AssemblyLibrary:
    source = source_text()
    try:
        directory = cache_dir() / _SUBDIR
        directory.mkdir(parents=True, exist_ok=True)
    except (OSError, ValueError) as exc:
        raise NativeUnavailable(f"no usable cache directory for the assembly kernel: {exc}") from exc
    errors = []
    for flags in FLAG_CHOICES:
        entry, fields = _entry(cc, source, flags, directory)
        try:
            seconds = _ensure_built(entry, fields, cc, source, flags)
            try:
                return _open(entry, flags, cc, seconds)
            except (OSError, NativeUnavailable):
                if seconds is not None:  # freshly built: rebuilding would not help
                    raise
            seconds = _ensure_built(entry, fields, cc, source, flags, force=True)
            return _open(entry, flags, cc, seconds)
        except (CompileError, OSError, NativeUnavailable) as exc:
            errors.append(f"{' '.join(flags)}: {exc}")
    raise NativeUnavailable("could not build the assembly kernel:\n" + "\n".join(errors))


def _ensure_built(entry: CacheEntry, fields: dict, cc: Compiler, source: str,
                  flags: tuple[str, ...], force: bool = False) -> float | None:
    """Build the library unless a valid one is cached; return the build time."""
    return build_library(entry, source=source, force=force, signature={"abi": ABI_VERSION},
                         metadata=fields, build=lambda src, out: cc.build(src, out, list(flags)))


def _open(entry: CacheEntry, flags: tuple[str, ...], cc: Compiler,
          seconds: float | None) -> AssemblyLibrary:
    path = entry.library
    lib = ctypes.CDLL(str(path))
    lib.rh5_assembly_abi_version.restype = ctypes.c_int
    abi = lib.rh5_assembly_abi_version()
    if abi != ABI_VERSION:
        raise NativeUnavailable(f"{path} has ABI version {abi}, expected {ABI_VERSION}")
    p, i, d, i64 = ctypes.c_void_p, ctypes.c_int, ctypes.c_double, ctypes.c_int64
    lib.rh5_assembly_work_size.restype = i64
    lib.rh5_assembly_work_size.argtypes = [i, i, i]
    lib.rh5_assembly_iwork_size.restype = i64
    lib.rh5_assembly_iwork_size.argtypes = [i, i, i]
    lib.rh5_assemble.restype = i
    lib.rh5_assemble.argtypes = [i, i, i, i, i, d, p, p, p, p, p, p, p, p]
    return AssemblyLibrary(path=path, flags=flags, compiler=cc.identity, kernels=lib,
                           compiled_seconds=seconds)
