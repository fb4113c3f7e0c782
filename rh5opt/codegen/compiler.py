"""The system C compiler: finding it, naming it for cache keys, and running it.

The compiler is ``$CC`` if set (it may carry arguments, e.g. ``"ccache gcc"``), else the
first of ``cc``/``gcc``/``clang`` on ``PATH``. Setting ``RH5OPT_NO_COMPILE=1`` disables
compilation altogether (the caller then falls back to CasADi's interpreter).

The fast first tier of a tiered build (:data:`FAST_FLAGS`, see :mod:`rh5opt.codegen.build`)
is compiled by :func:`find_fast_compiler`: the Tiny C Compiler where it is installed
(``apt-get install tcc``), which turns W2's largest derivative function (2.2 MB of C) into a
library in 0.07 s of CPU against gcc -O0's 10 s, code that runs as fast as gcc -O0's and
computes the same bits (each is the same IEEE operations in the source's order; tcc has no
optimizer to contract or reorder them: ``tests/test_compile_tiers.py``). ``$RH5OPT_FAST_CC``
names another command for it, or ``none`` for the system compiler at -O0 as without tcc.
"""

from __future__ import annotations

import errno
import functools
import hashlib
import os
import platform
import shlex
import shutil
import subprocess
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from rh5opt.util.errors import disk_full_error

NO_COMPILE_ENV = "RH5OPT_NO_COMPILE"
#: The fast tier's compiler (:func:`find_fast_compiler`): a command, or ``none``.
FAST_CC_ENV = "RH5OPT_FAST_CC"
#: Looked for on PATH where ``$RH5OPT_FAST_CC`` is unset.
FAST_CANDIDATES = ("tcc",)

#: Optimization flags used when the caller gives none. Measured with gcc 12 on CasADi
#: Jacobians of rotation chains (compile time / run time per call):
#:
#: ============  ===================  ====================
#: flags         56 100 instructions  127 370 instructions
#: ============  ===================  ====================
#: -O0           1.8 s / 42.8 us      -
#: -O1           4.0 s / 14.7 us      16 s / 36.0 us
#: -O2           56 s / 13.7 us       416 s / 33.7 us
#: -O3           63 s / 13.5 us       -
#: ============  ===================  ====================
#:
#: (-O2 -fno-strict-aliasing: 7.2 s / 14.5 us and 48 s / 35.5 us; the interpreter: 140 us
#: and 314 us.) At -O2, gcc spends 3/4 of its time in value numbering under strict
#: aliasing (-ftime-report: "tree PRE"), which grows faster than the code: -O2/-O3 buy 7 %
#: of run time for 14-26x the compile time (17 % on a store-heavy 113-knot map of outer products: 750 vs 900 us).
#: -O1 it is; pass ``flags=["-O2"]`` for long-lived production libraries of moderate size.
#: ``-march=native`` gains another ~15 % but makes libraries that may crash on other CPUs
#: sharing the cache; pass it explicitly if wanted.
DEFAULT_FLAGS: tuple[str, ...] = ("-O1",)

#: The fast first tier of a tiered build (see ``rh5opt.codegen.build``): a library that is
#: needed now and missing is compiled with these flags at once, and the optimized one builds
#: in the background for later runs. Measured with gcc 12 on a W2 impulse knot's derivative
#: function (18 117 instructions; user CPU seconds, the 2-core machine shared):
#:
#: ======================  =======  =====================================================
#: flags                   compile
#: ======================  =======  =====================================================
#: -O0                     1.63 s   3.0x cheaper than the knots' -O1 -march=native
#: -O0 -fno-asynchronous-  1.76 s   (within the noise: the unwind tables cost nothing)
#: unwind-tables
#: -Og                     2.54 s
#: -O1 -march=native       4.86 s   the knots' optimized tier
#: ======================  =======  =====================================================
#:
#: (the largest W2 function, 38 993 instructions: 3.5 s at -O0, 8.2 s at -O1 -march=native.)
#: -O0 runs the knots ~3x slower (the table at DEFAULT_FLAGS), which a first solve of a few
#: hundred milliseconds pays once. No -march here: the fast tier never outlives its optimized
#: twin, and portable code keeps its key independent of the CPU.
FAST_FLAGS: tuple[str, ...] = ("-O0",)

#: Always appended: what makes the output a loadable shared library. -pthread because
#: CasADi generates POSIX-thread code for maps with parallelization="thread".
REQUIRED_FLAGS: tuple[str, ...] = ("-fPIC", "-shared", "-pthread")
_LIBRARIES: tuple[str, ...] = ("-lm",)

_CANDIDATES = ("cc", "gcc", "clang")


class CompileError(RuntimeError):
    """The C compiler ran but failed; the message holds the command and its stderr."""


@dataclass(frozen=True)
class Compiler:
    """A resolved compiler command and the identity string that goes into cache keys."""

    command: tuple[str, ...]
    identity: str

    def build(self, source: Path, output: Path, flags: Sequence[str]) -> None:
        """Compile ``source`` into the shared library ``output``; raise CompileError on failure."""
        cmd = [*self.command, *flags, *REQUIRED_FLAGS, "-o", str(output), str(source), *_LIBRARIES]
        run_compiler(cmd, output, "a library")


def run_compiler(cmd: Sequence[str], output: Path, what: str) -> None:
    """Run the compiler command ``cmd`` that writes ``output`` (``what`` it is, for the
    message). A failure for lack of room raises :class:`~rh5opt.util.errors.DiskFullError` naming
    the folder, like any other failed write; any other failure CompileError with the command
    and the last 30 lines of the compiler's complaint."""
    proc = subprocess.run(list(cmd), check=False, capture_output=True, text=True)
    if proc.returncode == 0:
        return
    code = no_space_reported(proc.stderr)
    if code is not None:
        raise disk_full_error(OSError(code, os.strerror(code)), output.parent,
                              f"{what} into", doing="compiling") from None
    tail = "\n".join(proc.stderr.strip().splitlines()[-30:])
    raise CompileError(f"C compiler failed (exit {proc.returncode}): {shlex.join(cmd)}\n{tail}")


#: What compilers and linkers print when a write fails for lack of room, by errno.
_NO_SPACE_MESSAGES = {
    "No space left on device": errno.ENOSPC,
    "Disk quota exceeded": getattr(errno, "EDQUOT", errno.ENOSPC),
    "File too large": errno.EFBIG,
    "File size limit exceeded": errno.EFBIG,  # a tool killed by SIGXFSZ (ulimit -f)
}


def no_space_reported(stderr: str) -> int | None:
    """The errno of a lack of room that a failed compiler reported on ``stderr``, or None."""
    for text, code in _NO_SPACE_MESSAGES.items():
        if text in stderr:
            return code
    return None


def compile_disabled() -> bool:
    """True if the user asked, via RH5OPT_NO_COMPILE, never to compile."""
    return os.environ.get(NO_COMPILE_ENV, "").strip().lower() not in ("", "0", "false", "no")


def find_compiler(requested: str | None = None) -> tuple[Compiler | None, str]:
    """Resolve the compiler to use.

    ``requested`` (a command such as ``"gcc-12"``) wins over ``$CC``, which wins over the
    usual names on PATH. Returns ``(compiler, "")`` on success and ``(None, reason)`` when
    there is none, the reason being fit for a warning.
    """
    if compile_disabled():
        return None, f"compilation is disabled by {NO_COMPILE_ENV}={os.environ[NO_COMPILE_ENV]}"
    source = "the compiler argument" if requested else "$CC"
    spec = requested or os.environ.get("CC", "").strip()
    if spec:
        command = _on_path(spec)
        if command is None:
            return None, f"the C compiler {shlex.split(spec)[0]!r} given by {source} was not found"
        return _identify(command), ""
    for name in _CANDIDATES:
        command = _on_path(name)
        if command is not None:
            return _identify(command), ""
    return None, "no C compiler was found ($CC is unset and none of cc, gcc, clang is on PATH)"


def find_fast_compiler(cc: Compiler) -> Compiler:
    """The compiler of the fast tier: ``$RH5OPT_FAST_CC`` (a command; ``none``: ``cc``), else
    ``tcc`` on PATH where it builds a working shared library, else ``cc`` (the system
    compiler, at -O0). A ``$RH5OPT_FAST_CC`` that is not found or cannot build a library is
    a ValueError saying so; a ``tcc`` on PATH that cannot is passed over."""
    spec = os.environ.get(FAST_CC_ENV, "").strip()
    if spec.lower() == "none":
        return cc
    if spec:
        command = _on_path(spec)
        if command is None:
            raise ValueError(f"{FAST_CC_ENV}={spec!r}: the command {shlex.split(spec)[0]!r} was "
                             "not found (unset it, or 'none' to compile the fast tier with the "
                             "system compiler)")
        fast = _identify(command)
        error = library_error(fast)
        if error is not None:
            raise ValueError(f"{FAST_CC_ENV}={spec!r} does not build a working shared library "
                             f"({error})")
        return fast
    for name in FAST_CANDIDATES:
        command = _on_path(name)
        if command is not None and library_error(_identify(command)) is None:
            return _identify(command)
    return cc


def _on_path(spec: str) -> tuple[str, ...] | None:
    """The command line ``spec`` (e.g. ``"gcc-12 -m64"``) with its program resolved on PATH,
    or None where the program is not found."""
    parts = shlex.split(spec)
    exe = shutil.which(parts[0])
    return None if exe is None else (exe, *parts[1:])


@functools.cache
def library_error(compiler: Compiler) -> str | None:
    """Why ``compiler`` cannot build a shared library this process loads and calls (a probe
    of one function, built with :data:`FAST_FLAGS` and :data:`REQUIRED_FLAGS` and called
    through ctypes), or None when it can."""
    import ctypes
    import tempfile

    with tempfile.TemporaryDirectory(prefix="rh5opt-probe-") as tmp:
        source, output = Path(tmp) / "probe.c", Path(tmp) / "probe.so"
        source.write_text("#include <math.h>\n"
                          "double rh5_probe(double x) { return sqrt(x) * 2.0; }\n")
        try:
            compiler.build(source, output, FAST_FLAGS)
            probe = ctypes.CDLL(str(output)).rh5_probe
        except (OSError, CompileError, subprocess.SubprocessError) as exc:
            return str(exc).strip().splitlines()[-1] if str(exc).strip() else type(exc).__name__
        probe.restype, probe.argtypes = ctypes.c_double, [ctypes.c_double]
        value = probe(2.25)
    return None if value == 3.0 else f"its probe returned {value!r} for sqrt(2.25) * 2"


@functools.cache
def _identify(command: tuple[str, ...]) -> Compiler:
    """Pair the command with its ``--version`` banner, so that upgrading the compiler
    changes every cache key."""
    try:
        proc = subprocess.run(
            [*command, "--version"], check=False, capture_output=True, text=True, timeout=30
        )
        banner = proc.stdout.strip().splitlines()[0] if proc.stdout.strip() else ""
    except (OSError, subprocess.SubprocessError):
        banner = ""
    return Compiler(command=command, identity=f"{shlex.join(command)} | {banner}")


@functools.cache
def machine_identity() -> str:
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


#: The flag that tunes code to this machine's CPU; libraries built with it are keyed by
#: :func:`machine_identity` as well, so that a cache shared by other CPUs never loads them.
TUNE_FLAG = "-march=native"


def machine_fields(flags: Sequence[str]) -> dict[str, str]:
    """The cache-key fields that flags add beyond themselves: the CPU for ``-march=native``."""
    return {"machine": machine_identity()} if TUNE_FLAG in flags else {}


@functools.cache
def flags_error(compiler: Compiler, flags: tuple[str, ...]) -> str | None:
    """Why ``compiler`` rejects ``flags`` (its last error line), or None when it compiles a
    one-line C file with them."""
    import tempfile

    with tempfile.TemporaryDirectory(prefix="rh5opt-flags-") as tmp:
        source, output = Path(tmp) / "probe.c", Path(tmp) / "probe.o"
        source.write_text("double rh5_probe(double x) { return 2.0 * x; }\n")
        try:
            proc = subprocess.run([*compiler.command, *flags, "-c", "-o", str(output), str(source)],
                                  check=False, capture_output=True, text=True, timeout=60)
        except (OSError, subprocess.SubprocessError) as exc:
            return str(exc)
    if proc.returncode == 0:
        return None
    lines = proc.stderr.strip().splitlines()
    return lines[-1] if lines else f"exit status {proc.returncode}"
