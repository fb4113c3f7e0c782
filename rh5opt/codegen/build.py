"""Turn casadi.Functions into compiled, cached shared libraries (or say why not).

``compile_functions`` works in three stages, because CasADi's code generator runs under
the GIL while the compiler is a separate process:

1. in the calling thread, each function is prepared (outputs densified), its C code is
   generated and hashed into a key, and its cache entry is located;
2. entries that are missing, stale or corrupt are compiled by a thread pool, one compiler
   process per function, as many at once as there are cores;
3. in the calling thread, each library is loaded with ``casadi.external``. A cached
   library that passes its checksum but still fails to load is rebuilt once.

**Tiers.** A caller that passes ``fast_flags`` (the knot structures do, with
:data:`~rh5opt.codegen.compiler.FAST_FLAGS`, ``-O0``) gets a *tiered* build: a function
whose optimized library (``flags``) is not cached is compiled with ``fast_flags`` at once
(code ~3x slower), by :func:`~rh5opt.codegen.compiler.find_fast_compiler` (tcc where it is
installed: ~100x less compile time than gcc -O0, the same bits; else the system compiler,
~3x less than at -O1) and used, while one background process
(:mod:`rh5opt.codegen.background`, niced, one compiler at a time) compiles the optimized
library from the same C code for later runs. Each tier is its own cache entry, keyed by its
flags like any other (a fast-tier library is never served for the optimized key, nor the
other way round); a later run loads the optimized library where it is complete and the
fast one while it is being built (it does not wait for the background's lock). The
background build installs its library as every build does: under the entry's lock, into a
temporary file moved into place, the sidecar last, so an interrupted or crashed build leaves
no half library and two processes never build one entry at once.
What it bought, ``rh5opt bench --cold --command W2 J2`` on the shared 2-core machine (load
4-9, so wall times are 2-4x a quiet machine's), optimized tier at once -> fast tier:
W2 compile 192.7 -> 91.5 s summed over the two parallel compilers, build wall 110.4 -> 62.1 s,
whole cold command 151.3 -> 68.6 s; J2 compile 455.9 -> 81.2 s, build 268.6 -> 61.4 s, command
294.0 -> 100.2 s. W2's 26 iterations are bit-identical on both tiers (costs too).
Both tiers compile :mod:`rh5opt.codegen.fastc`'s rewrite of the C code (:func:`compile_code`;
output checks hoisted, zeros cleared in runs: the same arithmetic and bits; W2's largest
derivative function at the optimized tier runs in 6.3 us instead of 10, compiled in about
half the CPU), keyed by that module's source; the entry's ``.c`` stays CasADi's code, from
which the background builds the optimized library and which the code twins are keyed by.
``$RH5OPT_COMPILE_TIER`` chooses: ``tiered`` (default), ``optimized`` (compile the
optimized library at once, as without ``fast_flags``) or ``fast`` (the fast tier and no
background build: throwaway caches, measurements of what a first run waits for).
"""

from __future__ import annotations

import os
import sys
import threading
import time
import warnings
import weakref
from collections.abc import Iterator, Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import casadi

from rh5opt.codegen.cache import (
    CACHE_FORMAT,
    CacheEntry,
    LockBusy,
    compute_key,
    file_sha256,
    library_dir,
    text_sha256,
    write_atomic,
)
from rh5opt.codegen import fastc
from rh5opt.codegen.compiler import (
    DEFAULT_FLAGS,
    REQUIRED_FLAGS,
    Compiler,
    find_compiler,
    FAST_CC_ENV,
    find_fast_compiler,
    machine_fields,
)
from rh5opt.util.fallbacks import FallbackWarning


class CodegenWarning(RuntimeWarning):
    """Base class of the warnings of rh5opt.codegen."""


class InterpreterFallbackWarning(CodegenWarning, FallbackWarning):
    """A function is evaluated by CasADi's interpreter because it could not be compiled."""


class CacheRebuildWarning(CodegenWarning, FallbackWarning):
    """A cached library was corrupt or stale and is being rebuilt."""


@dataclass(frozen=True)
class StageTime:
    """One timed step of turning a function into a loaded library (see :func:`stage_times`).

    ``stage``: ``"codegen"`` (CasADi's C code generation), ``"compile"`` (the compiler
    process, or the hard link of a library of the same code) or ``"load"``
    (``casadi.external``); ``library``: the file name of the cache entry's library, the
    same as ``library_path(f).name`` of the loaded function; ``seconds``: wall time.
    Compiles run in parallel threads, so their seconds add up to more than the wall time.
    """

    stage: str
    library: str
    seconds: float


_RECORDERS: list[list[StageTime]] = []
_RECORDERS_LOCK = threading.Lock()


@contextmanager
def stage_times() -> Iterator[list[StageTime]]:
    """Record every code generation, compilation and load of this process inside the block
    (all threads) into the list it yields: what ``rh5opt bench --cold`` reports by stage."""
    events: list[StageTime] = []
    with _RECORDERS_LOCK:
        _RECORDERS.append(events)
    try:
        yield events
    finally:
        with _RECORDERS_LOCK:
            _RECORDERS.remove(events)


def _record(stage: str, entry: CacheEntry, start: float) -> None:
    record_stage(stage, entry.library.name, time.perf_counter() - start)


def record_stage(stage: str, library: str, seconds: float) -> None:
    """Record a stage timed elsewhere for every :func:`stage_times` block of this process:
    the ``"symbolic"`` build of a structure (by its ``calc`` library's file name), or the
    stages a worker process timed for this one (:mod:`rh5opt.knots.compiled`)."""
    with _RECORDERS_LOCK:
        for events in _RECORDERS:
            events.append(StageTime(stage, library, seconds))


TIER_ENV = "RH5OPT_COMPILE_TIER"
#: The values of ``$RH5OPT_COMPILE_TIER`` (see the module docstring), the first the default.
TIERS = ("tiered", "optimized", "fast")


def compile_tier() -> str:
    """``$RH5OPT_COMPILE_TIER`` (default ``tiered``); ValueError naming the valid values."""
    tier = os.environ.get(TIER_ENV, "").strip().lower() or TIERS[0]
    if tier not in TIERS:
        raise ValueError(f"{TIER_ENV}={os.environ[TIER_ENV]!r} is not one of {', '.join(TIERS)}")
    return tier


@contextmanager
def tier_set(tier: str) -> Iterator[None]:
    """Inside the block, ``$RH5OPT_COMPILE_TIER`` is ``tier`` (restored after). What times a
    solve (``rh5opt bench``) sets ``"optimized"``: a fast-tier (-O0) library would run the
    knot functions ~3x slower, so a missing optimized library is compiled at once, and a
    background build of it is waited for."""
    if tier not in TIERS:
        raise ValueError(f"tier {tier!r} is not one of {', '.join(TIERS)}")
    previous = os.environ.get(TIER_ENV)
    os.environ[TIER_ENV] = tier
    try:
        yield
    finally:
        if previous is None:
            os.environ.pop(TIER_ENV, None)
        else:
            os.environ[TIER_ENV] = previous


_FALLBACK_COST = (
    "CasADi's interpreter (the SX virtual machine) is used instead of compiled C, which "
    "makes every evaluation about 10x slower (measured on knot Jacobians of 10^4-10^5 "
    "instructions) and a whole solve correspondingly slower"
)


def compile_function(
    function: casadi.Function,
    *,
    flags: Sequence[str] | None = None,
    compiler: str | None = None,
    key: str | None = None,
    densify: bool = True,
    verbose: bool = True,
    fast_flags: Sequence[str] | None = None,
) -> casadi.Function:
    """Return a compiled equivalent of ``function``, built once and then read from the cache.

    Parameters
    ----------
    function:
        an SX or MX casadi.Function, e.g. a knot function or its ``batched`` map. It must
        not call functions that are already compiled (``casadi.external``); map or wrap the
        symbolic function and compile the result instead. An External is returned as is.
    flags:
        optimization flags for the compiler, default ``DEFAULT_FLAGS`` (``-O1``, chosen by
        measurement, see ``rh5opt.codegen.compiler``); the flags
        that make a shared library (``REQUIRED_FLAGS``) are always added. Flags are part of
        the cache key.
    compiler:
        compiler command, overriding ``$CC`` and the search for cc/gcc/clang on PATH.
    key:
        an optional caller-provided cache key that replaces the hash of the generated code,
        so that a cache hit needs no code generation at all. The caller must change the key
        whenever the function could change (e.g. hash the robot model and the rh5opt
        version into it); a wrong key silently returns the old function, only a changed
        input/output signature is detected.
    densify:
        make every output dense before generating code (structural zeros become stored
        zeros), so that results map one-to-one onto dense numpy arrays.
    verbose:
        print a line to stderr when a library is compiled (not on cache hits).
    fast_flags:
        flags of a fast first tier (see the module docstring): where the library of
        ``flags`` is not cached, one with these is compiled and returned at once and the
        one of ``flags`` built in the background. None: no tiers.

    Without a usable compiler, or with ``RH5OPT_NO_COMPILE=1``, this warns
    (InterpreterFallbackWarning) and returns the (densified) function itself, which
    CasADi then interprets.
    """
    return _compile_all([function], flags, compiler, [key], densify, verbose, None, fast_flags)[0]


def compile_functions(
    functions: Sequence[casadi.Function],
    *,
    flags: Sequence[str] | None = None,
    compiler: str | None = None,
    keys: Sequence[str | None] | None = None,
    densify: bool = True,
    verbose: bool = True,
    max_workers: int | None = None,
    fast_flags: Sequence[str] | None = None,
) -> list[casadi.Function]:
    """``compile_function`` for several functions, running the compilers in parallel.

    ``keys``, if given, has one optional caller key per function. ``max_workers`` bounds
    the number of simultaneous compiler processes (default: the number of cores).
    ``fast_flags``: a fast first tier, as for :func:`compile_function`.
    Returns the compiled functions in the order given.
    """
    return _compile_all(functions, flags, compiler, keys, densify, verbose, max_workers,
                        fast_flags)


def _compile_all(
    functions: Sequence[casadi.Function],
    flags: Sequence[str] | None,
    compiler: str | None,
    keys: Sequence[str | None] | None,
    densify: bool,
    verbose: bool,
    max_workers: int | None,
    fast_flags: Sequence[str] | None = None,
) -> list[casadi.Function]:
    # Warnings use stacklevel=3 (here) or 5 (in _warn_rebuilt) to point at the user's call
    # of compile_function(s), both of which call this function directly.
    functions = list(functions)
    for i, f in enumerate(functions):
        if not isinstance(f, casadi.Function):
            raise TypeError(f"functions[{i}] is a {type(f).__name__}, not a casadi.Function")
    if keys is None:
        keys = [None] * len(functions)
    elif len(keys) != len(functions):
        raise ValueError(f"got {len(keys)} keys for {len(functions)} functions")
    opt_flags = _check_flags(DEFAULT_FLAGS if flags is None else flags)
    tier = "optimized" if fast_flags is None else compile_tier()
    fast = None if fast_flags is None else _check_flags(fast_flags)

    prepared = [f if _is_external(f) else _prepare(f, densify) for f in functions]
    todo = [i for i, f in enumerate(prepared) if not _is_external(f)]
    if not todo:
        return prepared

    cc, reason = find_compiler(compiler)
    if cc is None:
        for i in todo:
            warnings.warn(
                f"rh5opt: cannot compile {prepared[i].name()!r}: {reason}. {_FALLBACK_COST}. "
                "Install gcc or clang (or set CC) and unset RH5OPT_NO_COMPILE to compile.",
                InterpreterFallbackWarning,
                stacklevel=3,
            )
        return prepared

    directory = library_dir()
    unique: dict[str, _Job] = {}  # equal functions share one job
    jobs: dict[int, _Job] = {}
    for i in todo:
        job = _Job.plan(prepared[i], keys[i], cc, opt_flags, directory)
        jobs[i] = unique.setdefault(job.entry.key, job)
    later: list[tuple[_Job, _Job]] = []  # (optimized job, its fast stand-in) to build later
    if tier != "optimized" and opt_flags != fast:
        fast_cc = find_fast_compiler(cc)
        stand_in: dict[str, _Job] = {}
        for key, job in unique.items():
            state = job.peek()
            if state == "busy":
                # built in the background (a fast library stands in) or read by another
                # process for a moment (no fast library yet): then wait and look again
                fast_job = job.with_tier(fast_cc, fast)
                if fast_job.peek() is None:
                    stand_in[key] = fast_job
                    continue
                with job.entry.locked():
                    state = job.entry.problem(job.signature)
            if state is None:
                continue  # the optimized library is there
            if state == "" and job.user_key is not None and job.twin_built():
                job.record_codegen(job.entry)
                continue  # the same C code's optimized library: hard-linked, not compiled
            stand_in[key] = job.with_tier(fast_cc, fast)
            job.record_codegen(stand_in[key].entry)
            if tier == "tiered" and state != "busy":
                later.append((job, stand_in[key]))
        unique = {key: stand_in.get(key, job) for key, job in unique.items()}
        jobs = {i: stand_in.get(job.entry.key, job) for i, job in jobs.items()}
        if verbose and stand_in:
            note_fast_compiler(cc)
    _build_all(list(unique.values()), verbose, max_workers)

    results = list(prepared)
    for i, job in jobs.items():
        results[i] = job.load(verbose)
    if later:
        start_background_builds([(job, fast_job.source_code()) for job, fast_job in later],
                                verbose)
    return results


_SAID_TCC: list[bool] = []


def note_fast_compiler(cc: Compiler | None = None) -> None:
    """Once per process (and its forks), in the compile log: the fast tier compiles with the
    system compiler ``cc`` because no tcc is installed (and ``$RH5OPT_FAST_CC`` is unset), and
    what tcc would save. Nothing where tcc, another fast compiler or ``none`` is in use."""
    if _SAID_TCC or os.environ.get(FAST_CC_ENV, "").strip():
        return
    cc = cc or find_compiler()[0]
    if cc is None or find_fast_compiler(cc) != cc:
        return
    _SAID_TCC.append(True)
    print("rh5opt: the first tier compiles with the system compiler at -O0; with the Tiny C "
          "Compiler installed (apt-get install tcc) it compiles ~100x faster (W2: ~14 s of "
          f"compiler time -> ~0.4 s; ${FAST_CC_ENV} names another)", file=sys.stderr, flush=True)


def _check_flags(flags: Sequence[str]) -> tuple[str, ...]:
    if isinstance(flags, str):
        raise TypeError(
            f"flags must be a sequence of strings such as ['-O2'], not the string {flags!r}"
        )
    flags = tuple(flags)
    for flag in flags:
        if not isinstance(flag, str) or not flag.startswith("-"):
            raise ValueError(f"compiler flag {flag!r} does not start with '-'")
    return flags


def _is_external(f: casadi.Function) -> bool:
    return f.class_name() == "External"


def _prepare(f: casadi.Function, densify: bool) -> casadi.Function:
    """Reject functions that cannot be generated; densify sparse outputs if asked."""
    embedded = [g.name() for g in f.find_functions() if _is_external(g)]
    if embedded:
        raise ValueError(
            f"function {f.name()!r} calls already compiled functions {embedded}; "
            "generated code cannot call them. Map/wrap the symbolic function and compile that."
        )
    if not densify or all(f.sparsity_out(i).is_dense() for i in range(f.n_out())):
        return f
    symbols = f.sx_in() if f.is_a("SXFunction") else f.mx_in()
    outputs = [casadi.densify(out) for out in f.call(symbols)]
    return casadi.Function(f.name(), symbols, outputs, f.name_in(), f.name_out())


def _signature(f: casadi.Function) -> dict:
    """What a cached library must agree with: names and sparsity of inputs and outputs."""

    def describe(sp: casadi.Sparsity) -> list[int]:
        return [sp.size1(), sp.size2(), sp.nnz(), sp.hash()]

    return {
        "name": f.name(),
        "in": [[n, *describe(f.sparsity_in(i))] for i, n in enumerate(f.name_in())],
        "out": [[n, *describe(f.sparsity_out(i))] for i, n in enumerate(f.name_out())],
    }


def _describe_size(f: casadi.Function) -> str:
    """Size of the work inside ``f`` for the progress line: its SX instructions, or those
    of the SX functions it calls (maps and wrappers are MX functions of a few nodes)."""
    if f.is_a("SXFunction"):
        return _thousands(f.n_instructions()) + " instructions"
    inner = [g for g in f.find_functions() if g.is_a("SXFunction")]
    if not inner:
        return "no SX instructions"
    parts = ", ".join(f"{g.name()!r}: {_thousands(g.n_instructions())}" for g in inner[:3])
    more = ", ..." if len(inner) > 3 else ""
    return f"calls {parts}{more} instructions"


def _thousands(n: int) -> str:
    return f"{int(n):,}".replace(",", " ")


def _generate_c(f: casadi.Function) -> str:
    generator = casadi.CodeGenerator(f"rh5opt_{f.name()}", {"with_header": False})
    generator.add(f)
    return generator.dump()


def _entry(name: str, user_key: str | None, code: str | None, cc: Compiler,
           flags: tuple[str, ...], directory: Path) -> CacheEntry:
    """The cache entry of a function: keyed by the caller's key, else by its C code."""
    fields: dict[str, object] = {
        "name": name,
        "compiler": cc.identity,
        "flags": [*flags, *REQUIRED_FLAGS],
        "casadi": casadi.__version__,
        **machine_fields(flags),
        **fastc.key_fields(flags),
    }
    if user_key is None:
        fields["code_sha256"] = text_sha256(code or "")
    else:
        fields["user_key"] = str(user_key)
    return CacheEntry(name=name, key=compute_key(fields), directory=directory)


def compile_code(compiler: Compiler, source: Path, output: Path, flags: Sequence[str],
                 code: str) -> bool:
    """Compile ``code`` (CasADi's C, the text of the file ``source``) into the library
    ``output`` with ``flags``: from :func:`rh5opt.codegen.fastc.source_for`'s rewrite of it
    where there is one (written beside ``output``, a ``.part`` that the entry's leftovers
    cleanup removes if this is killed, and removed after), else from ``source``. Returns
    whether the rewrite was compiled (the sidecar's ``"fastc"``). The entry's ``.c`` stays
    CasADi's code: its key, its code twin and a later build at other flags read that."""
    rewritten = fastc.source_for(code, flags)
    if rewritten is None:
        compiler.build(source, output, flags)
        return False
    path = output.with_name(output.name + ".c.part")
    try:
        path.write_text(rewritten)
        compiler.build(path, output, (*flags, "-x", "c"))
    finally:
        path.unlink(missing_ok=True)
    return True


def link_library(source: CacheEntry, target: CacheEntry, changes: dict) -> bool:
    """Hard-link ``source``'s library into ``target`` (atomically) with ``source``'s sidecar,
    re-keyed; False if the file system refuses (then the caller compiles)."""
    meta = source.read_metadata() or {}
    temporary = target.new_temporary_library()
    try:
        temporary.unlink()
        os.link(source.library, temporary)
        os.replace(temporary, target.library)
    except OSError:
        temporary.unlink(missing_ok=True)
        return False
    target.write_metadata({**meta, **changes, "key": target.key, "linked_from": source.stem})
    return True


def load_cached(name: str, user_key: str, signature: dict, *,
                flags: Sequence[str] | None = None,
                compiler: str | None = None,
                fast_flags: Sequence[str] | None = None,
                verbose: bool = True) -> casadi.Function | None:
    """The library that ``compile_function(f, key=user_key, flags=flags)`` built for a
    function ``f`` named ``name``, loaded without ``f`` itself; None if there is no valid
    one (none yet, no compiler, corrupt, stale, or it does not load).

    ``signature`` is the ``f``'s signature as recorded when it was compiled (the sidecar's
    ``"signature"``; see :func:`function_signature`); the loaded library must agree with it.
    This is how a caller that keys its functions itself (e.g. by the description they are
    built from) skips building them: a None means build ``f`` and call ``compile_function``.

    With ``fast_flags`` (tiers, see the module docstring; ``compile_function`` takes the same
    ones), a missing or busy optimized library is stood in for by the fast tier's, if that
    one is cached (a busy optimized entry without a fast stand-in is waited for: another
    process reading it holds its lock for a moment); then, unless the optimized library is
    being built already, its build starts in the background from the fast tier's C code
    (``verbose``: a line on stderr).
    """
    cc, _ = find_compiler(compiler)
    if cc is None:
        return None
    opt_flags = _check_flags(DEFAULT_FLAGS if flags is None else flags)
    tier = "optimized" if fast_flags is None else compile_tier()
    entry = _entry(name, user_key, None, cc, opt_flags, library_dir())
    if tier == "optimized":
        return _load_entry(entry, name, signature)
    try:
        with entry.locked(wait=False):
            if entry.problem(signature) is None:
                return _load_entry(entry, name, signature, locked=True)
        busy = False
    except LockBusy:
        busy = True
    fast = _check_flags(fast_flags)
    stand_in = _entry(name, user_key, None, find_fast_compiler(cc), fast, library_dir())
    loaded = _load_entry(stand_in, name, signature)
    if loaded is None and busy:  # no stand-in: wait for whoever holds the optimized entry
        return _load_entry(entry, name, signature)
    if loaded is not None and tier == "tiered" and not busy:
        job = _Job(loaded, entry, cc, opt_flags, user_key, None, signature)
        try:
            code = stand_in.source.read_text()
        except OSError:
            code = None  # no C code kept: the next miss of the structure rebuilds it
        if code is not None:
            start_background_builds([(job, code)], verbose)
    return loaded


def _load_entry(entry: CacheEntry, name: str, signature: dict, *,
                locked: bool = False) -> casadi.Function | None:
    """``casadi.external`` of a valid cached library of ``entry`` (checked under its lock
    unless the caller holds it), or None."""
    if not locked:
        with entry.locked():
            return _load_entry(entry, name, signature, locked=True)
    if entry.problem(signature) is not None:
        return None
    start = time.perf_counter()
    try:
        loaded = casadi.external(name, str(entry.library))
    except RuntimeError:
        return None
    _record("load", entry, start)
    if _signature(loaded) != signature:
        return None
    _LOADED[id(loaded)] = (weakref.ref(loaded), entry.library)
    return loaded


def function_signature(f: casadi.Function) -> dict:
    """What a cached library of ``f`` must agree with (names and sparsity of inputs and
    outputs), as :func:`load_cached` takes it; JSON-serializable."""
    return _signature(f)


@dataclass
class _Job:
    """One function on its way to a loaded library."""

    function: casadi.Function
    entry: CacheEntry
    compiler: Compiler
    flags: tuple[str, ...]
    user_key: str | None
    code: str | None  # generated lazily when a caller key is used
    signature: dict
    built: bool = False  # compiled by this job
    replaced: bool = False  # ... replacing a corrupt or stale library
    loaded: casadi.Function | None = None
    codegen_seconds: float | None = None  # code generated by twin_built, not yet recorded

    @classmethod
    def plan(
        cls,
        f: casadi.Function,
        user_key: str | None,
        cc: Compiler,
        flags: tuple[str, ...],
        directory: Path,
    ) -> _Job:
        start = time.perf_counter()
        code = None if user_key is not None else _generate_c(f)
        entry = _entry(f.name(), user_key, code, cc, flags, directory)
        if code is not None:
            _record("codegen", entry, start)
        return cls(f, entry, cc, flags, user_key, code, _signature(f))

    def with_code(self, code: str) -> _Job:
        """This job with its C code known."""
        return _Job(self.function, self.entry, self.compiler, self.flags, self.user_key, code,
                    self.signature)

    def with_tier(self, compiler: Compiler, flags: tuple[str, ...]) -> _Job:
        """The same function and C code, as another tier's job (its own cache entry, keyed
        by that tier's compiler and flags)."""
        entry = _entry(self.function.name(), self.user_key, self.code, compiler, flags,
                       self.entry.directory)
        return _Job(self.function, entry, compiler, flags, self.user_key, self.code,
                    self.signature)

    def peek(self) -> str | None:
        """Without waiting: None if a valid library is cached, ``"busy"`` if someone holds
        the entry's lock (building it), else why there is none ("" for not yet)."""
        try:
            with self.entry.locked(wait=False):
                return self.entry.problem(self.signature)
        except LockBusy:
            return "busy"

    def twin_built(self) -> bool:
        """Whether the code-keyed cache holds a valid library of this job's C code (generated
        here if need be) and flags, which :meth:`ensure_built` then links (a new caller key
        of known code, e.g. after an edit of a source the structure key hashes)."""
        if self.code is None:
            start = time.perf_counter()
            self.code = _generate_c(self.function)
            self.codegen_seconds = time.perf_counter() - start  # recorded for the tier used
        return self._twin().problem(self.signature) is None

    def record_codegen(self, entry: CacheEntry) -> None:
        """Record the code generation :meth:`twin_built` did as ``entry``'s (the tier used)."""
        if self.codegen_seconds is not None:
            _record("codegen", entry, time.perf_counter() - self.codegen_seconds)
            self.codegen_seconds = None

    def source_code(self) -> str | None:
        """This job's C code: generated (or built) here, else the cached entry's copy."""
        if self.code is None:
            try:
                self.code = self.entry.source.read_text()
            except OSError:
                return None
        return self.code

    def ensure_built(self, verbose: bool, force: bool = False) -> str | None:
        """Under the entry's lock, build unless a valid library is already cached.

        Returns why a cached library had to be replaced (for a warning the caller emits in
        its own thread), or None if there was a valid one or none at all.
        """
        with self.entry.locked():
            problem = "loading it failed" if force else self.entry.problem(self.signature)
            if problem is None:
                return None
            self._build(verbose, rebuilding=bool(problem))
            self.replaced = bool(problem)
            return problem or None

    def _build(self, verbose: bool, rebuilding: bool) -> None:
        entry = self.entry
        entry.remove_leftovers()
        if self.code is None:
            start = time.perf_counter()
            self.code = _generate_c(self.function)
            _record("codegen", entry, start)
        write_atomic(entry.source, self.code)
        name = self.function.name()
        start = time.perf_counter()
        if self.user_key is not None and not rebuilding and self._reuse_same_code():
            _record("compile", entry, start)
            return
        if verbose:
            verb = "rebuilding" if rebuilding else "compiling"
            print(
                f"rh5opt: {verb} knot function {name!r} ({_describe_size(self.function)}) ...",
                file=sys.stderr,
                flush=True,
            )
        start = time.perf_counter()
        temporary = entry.new_temporary_library()
        try:
            rewritten = compile_code(self.compiler, entry.source, temporary, self.flags,
                                     self.code)
            os.replace(temporary, entry.library)
        except BaseException:
            temporary.unlink(missing_ok=True)
            raise
        seconds = time.perf_counter() - start
        _record("compile", entry, start)
        entry.write_metadata(
            {
                "format": CACHE_FORMAT,
                "key": entry.key,
                **self.build_fields(self.code),
                "fastc": rewritten,
                "signature": self.signature,
                "library_bytes": entry.library.stat().st_size,
                "library_sha256": file_sha256(entry.library),
                "build_seconds": round(seconds, 3),
                "built_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
                "built_by_pid": os.getpid(),
            }
        )
        self.built = True
        if self.user_key is not None:
            self._publish_code_twin()
        if verbose:
            print(
                f"rh5opt: compiled knot function {name!r} in {seconds:.1f} s "
                f"({Path(self.compiler.command[0]).name} {' '.join(self.flags) or 'no flags'})",
                file=sys.stderr,
                flush=True,
            )

    def build_fields(self, code: str) -> dict:
        """What the sidecar records of how the library is built from ``code``."""
        return {"name": self.function.name(), "user_key": self.user_key,
                "code_sha256": text_sha256(code), "compiler": self.compiler.identity,
                "flags": [*self.flags, *REQUIRED_FLAGS], "casadi": casadi.__version__}

    def _twin(self) -> CacheEntry:
        """The code-keyed entry of this job's C code (the same as ``entry`` without a
        caller key)."""
        return _entry(self.function.name(), None, self.code, self.compiler, self.flags,
                      self.entry.directory)

    def _reuse_same_code(self) -> bool:
        """Under a caller key, take the library of the same C code if the code-keyed cache
        holds a valid one (hard-linked, not compiled again): a new caller key (e.g. a knot
        structure keyed by its description for the first time) then costs a code
        generation, not a compilation. Returns whether it did."""
        twin = self._twin()
        if twin.problem(self.signature) is not None:
            return False
        if not link_library(twin, self.entry, {"user_key": self.user_key}):
            return False
        self.built = True
        return True

    def _publish_code_twin(self) -> None:
        """After compiling under a caller key, also enter the library under its code's key
        (a hard link), where :meth:`_reuse_same_code` of later caller keys finds it."""
        twin = self._twin()
        with twin.locked():
            if twin.problem(self.signature) is not None:
                link_library(self.entry, twin, {"user_key": None})

    def load(self, verbose: bool) -> casadi.Function:
        """Load the library (once per job); a cached one that fails to load is rebuilt once."""
        if self.loaded is None:
            self._load(verbose)
            _LOADED[id(self.loaded)] = (weakref.ref(self.loaded), self.entry.library)
        return self.loaded

    def _load(self, verbose: bool) -> None:
        if self.loaded is None:
            try:
                self.loaded = self._load_checked(fresh_path=self.replaced)
            except RuntimeError as exc:
                if self.built:
                    raise RuntimeError(
                        f"freshly compiled library {self.entry.library} does not load: {exc}"
                    ) from exc
                _warn_rebuilt(self, self.ensure_built(verbose, force=True))
                self.loaded = self._load_checked(fresh_path=True)

    def _load_checked(self, fresh_path: bool) -> casadi.Function:
        """``casadi.external`` on the library, checking its signature.

        The dynamic loader hands out an already loaded library again when asked for the
        same path, even if the file has since been replaced. So after replacing a library
        that this process may have loaded, load it through a new hard link of the new file.
        """
        start = time.perf_counter()
        loaded = self._external(fresh_path)
        _record("load", self.entry, start)
        return loaded

    def _external(self, fresh_path: bool) -> casadi.Function:
        library = self.entry.library
        if not fresh_path:
            loaded = casadi.external(self.function.name(), str(library))
        else:
            link = self.entry.new_temporary_library()
            link.unlink()
            os.link(library, link)
            try:
                loaded = casadi.external(self.function.name(), str(link))
            finally:
                link.unlink(missing_ok=True)
        if _signature(loaded) != self.signature:
            raise RuntimeError(f"library {library} has a different signature")
        return loaded


#: Every function this process loaded from a compiled library, with that library's path;
#: weak references, so that recording a function does not keep its library mapped.
_LOADED: dict[int, tuple[weakref.ref, Path]] = {}


def library_path(function: casadi.Function) -> Path:
    """The shared library a function returned by :func:`compile_function` was loaded from.

    Native code (e.g. the solvers' rollout) calls the generated C symbol directly from it.
    Raises ``ValueError`` for a function that was not compiled by this process (such as the
    interpreter fallback).
    """
    hit = _LOADED.get(id(function))
    if hit is None or hit[0]() is not function:
        raise ValueError(f"{function.name()!r} was not loaded from a library compiled by rh5opt.codegen")
    return hit[1]


def _warn_rebuilt(job: _Job, problem: str | None) -> None:
    if problem:
        warnings.warn(
            f"rh5opt: cached library {job.entry.library} was corrupt or stale ({problem}); "
            "rebuilt it.",
            CacheRebuildWarning,
            stacklevel=5,
        )


def _build_all(jobs: list[_Job], verbose: bool, max_workers: int | None) -> None:
    """Run ``ensure_built`` for all jobs, in parallel, then warn about replaced libraries."""
    workers = max(1, min(len(jobs), max_workers or os.cpu_count() or 1))
    if workers == 1:
        problems = [job.ensure_built(verbose) for job in jobs]
    else:
        pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="rh5opt-cc")
        try:
            futures = [pool.submit(job.ensure_built, verbose) for job in jobs]
            problems = [future.result() for future in futures]
        except BaseException:
            # Interrupted (SIGINT/SIGTERM) or failed: the compilers already running finish
            # their entry, the queued ones never start, so the interruption is not delayed
            # by the whole remaining build.
            pool.shutdown(wait=True, cancel_futures=True)
            raise
        pool.shutdown()
    for job, problem in zip(jobs, problems):
        _warn_rebuilt(job, problem)


#: The background builds this process started (:func:`start_background_builds`).
_BACKGROUND: list[tuple] = []  # (subprocess.Popen, the cache directory it builds into)
#: Inside :func:`one_background_build`: the work its block asked for, not yet started.
_DEFERRED: list[list] = []


@contextmanager
def one_background_build(verbose: bool = True) -> Iterator[None]:
    """Inside the block, the background builds asked for (e.g. by :func:`load_cached` of
    each function of several structures) are collected and started at its end as one
    process, one compiler at a time, instead of one niced process per function."""
    work: list = []
    _DEFERRED.append(work)
    try:
        yield
    finally:
        _DEFERRED.remove(work)
        if work:
            start_background_builds(work, verbose)


def start_background_builds(work: Sequence[tuple[_Job, str | None]], verbose: bool) -> None:
    """Compile each ``(job, C code)`` into the job's cache entry in one background process
    (:mod:`rh5opt.codegen.background`: niced, one compiler at a time, each entry under its
    lock and installed atomically), which outlives this one if it has to; its output goes to
    ``background.log`` in the cache directory. Jobs without code are skipped. Inside
    :func:`one_background_build`, the work waits for the end of its block."""
    import json
    import subprocess

    if _DEFERRED:
        _DEFERRED[-1].extend(work)
        return

    specs = []
    for job, code in work:
        if code is None:
            continue
        twin = None if job.user_key is None else job.with_code(code)._twin()
        specs.append({"name": job.entry.name, "key": job.entry.key,
                      "twin_key": None if twin is None else twin.key,
                      "directory": str(job.entry.directory), "code": code,
                      "command": list(job.compiler.command), "identity": job.compiler.identity,
                      "flags": list(job.flags), "signature": job.signature,
                      "metadata": {**job.build_fields(code), "tier": "background"}})
    if not specs:
        return
    directory = Path(specs[0]["directory"])
    log_path = directory / "background.log"
    with open(log_path, "ab") as log:
        process = subprocess.Popen(
            [sys.executable, "-m", "rh5opt.codegen.background"], stdin=subprocess.PIPE,
            stdout=log, stderr=log, start_new_session=True)  # a Ctrl-C here does not stop it
    _BACKGROUND.append((process, directory))
    assert process.stdin is not None
    try:
        process.stdin.write(json.dumps({"jobs": specs}).encode())
    finally:
        process.stdin.close()
    if verbose:
        flags = " ".join(specs[0]["flags"])
        print(f"rh5opt: {len(specs)} knot function(s) run at the fast tier for now; their "
              f"optimized libraries ({flags}) build in the background (pid {process.pid}, log "
              f"{log_path}) for later runs", file=sys.stderr, flush=True)


def _builds_into(directory: str | os.PathLike | None) -> list[tuple]:
    """The entries of :data:`_BACKGROUND` that build into ``directory`` or below it (all of
    them for None)."""
    if directory is None:
        return list(_BACKGROUND)
    root = Path(directory).resolve()
    return [b for b in _BACKGROUND if b[1].resolve().is_relative_to(root)]


def background_processes(directory: str | os.PathLike | None = None) -> list:
    """The background builds this process started and has not waited for
    (``subprocess.Popen`` objects); with ``directory``, only those that build into that
    directory (a cache directory, say) or below it."""
    return [process for process, _ in _builds_into(directory)]


def wait_for_background_builds(directory: str | os.PathLike | None = None) -> list[int]:
    """Wait for the background builds this process started (with ``directory``: only
    those building into it or below it, see :func:`background_processes`); their exit
    codes (0: every library built or found built). For tests and benchmarks: a run never
    has to wait. Why the filter: a test with a cache of its own counts its own builds
    without first waiting for every build the session's earlier tests started (51 s once
    in CI)."""
    chosen = _builds_into(directory)
    codes = [process.wait() for process, _ in chosen]
    for b in chosen:
        _BACKGROUND.remove(b)
    return codes
