"""Compiled knot functions keyed by the knot *structure*: one seen before is loaded, not rebuilt.

Building a structure's CasADi functions (:meth:`KnotModel.functions`: the symbolic dynamics,
costs and derivative blocks, then CasADi's common-subexpression elimination) takes seconds per
structure, and hashing generated C code to find the compiled library needs those functions
first. Here the key is computed from the structure's *description* instead:

* the robot model (Pinocchio's serialization of the ``pin.Model``: joints, inertias, frames),
* the knot's kind, time step, control size and integrator,
* its dynamics and costs: every field of the contacts, residuals, activations and costs,
  except those that reach the knot functions as knot parameters (positive weights, the
  weighted activations' weights, references, initial penalties: each object's
  ``parameter_fields()``, the same method that makes them parameters when it is built), so
  that a new weight or target loads the structure's libraries instead of rebuilding,
* the source of every module that turns a description into expressions and compiled code:
  the closure of the imports of :data:`SOURCE_ROOTS` and of the modules defining the
  description's classes (residuals, activations, dynamics; also those outside
  ``rh5opt/knots``, e.g. the MPC's cost-to-go), derived from the code by
  :func:`rh5opt.codegen.sources.source_closure`, so that changing how knots are built changes
  every key that could be affected (a conservative key: an edit of a numeric helper those
  modules import recompiles too),
* CasADi's version (and, inside :func:`rh5opt.codegen.load_cached`, compiler and flags).

A structure whose key has a *record* (``<cache dir>/structures/<key>.json``: the layout of its
parameter vector, its block, cost and force names, the signatures of its two functions, the
blocks' nonzero patterns that the C assembly reads by, checked on load) and
two valid libraries is loaded with ``casadi.external`` alone, and its parameter layout is
handed to the ``KnotModel`` (:meth:`KnotModel.use_compiled`) so that nothing asks it to build.
Any other structure is built, compiled under the structure key (the libraries of all new
structures in parallel, one compiler per core) and recorded. A record that is unreadable or
disagrees with its libraries is a miss: the structure is rebuilt and the record rewritten.
A description that cannot be keyed (a field of a type this module does not know) is built
as before, with a warning naming the field: nothing is cached wrongly.

Two or more new keyed structures are built by forked worker processes (one per core,
``$RH5OPT_BUILD_WORKERS``), each from its symbolic build to its libraries and record, then
loaded here like cached ones (:func:`_build_in_workers` says why and what a killed worker
leaves: nothing that loads).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import multiprocessing
import os
import sys
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

import casadi as ca
import numpy as np
import pinocchio as pin

from rh5opt.codegen import compile_functions
from rh5opt.codegen.build import (compile_tier, function_signature, library_path, load_cached,
                                  note_fast_compiler,
                                  one_background_build, record_stage, stage_times, tier_set)
from rh5opt.codegen.compiler import TUNE_FLAG, find_compiler, flags_error
from rh5opt.codegen.cache import (compute_key, file_lock, remove_temporaries, usable_cache_dir,
                             write_atomic)
from rh5opt.codegen.sources import module_file, source_digest
from rh5opt.util.fallbacks import FallbackWarning
from rh5opt.knots.context import ParamLayout
from rh5opt.knots.knot import KnotFunctions, KnotModel

#: Bumped when the record's layout or the key's fields change.
#: Compiler flags for knot functions. ``-O1`` compiles a 70k-instruction knot function in
#: ~8 s where ``-O2`` takes ~55 s, and ran as fast within the noise of this machine
#: (30–35 µs per W2 double-support derivative evaluation either way). ``-march=native``
#: (AVX2/AVX-512, FMA) makes the J2 solve ~10 % faster at the same compile time (0.95 vs
#: 1.06 s, same iterates to the last printed digit); its libraries are keyed by the CPU.
KNOT_FLAGS = ("-O1", TUNE_FLAG)
#: What :func:`knot_flags` falls back to where the compiler rejects ``-march=native``.
PORTABLE_KNOT_FLAGS = ("-O1",)


def knot_flags() -> tuple[str, ...]:
    """:data:`KNOT_FLAGS` if the compiler accepts them, else :data:`PORTABLE_KNOT_FLAGS`
    (with a warning, once, of what that costs)."""
    cc, _ = find_compiler()
    if cc is None:  # no compiling at all: the interpreter's own warning says so
        return KNOT_FLAGS
    error = flags_error(cc, KNOT_FLAGS)
    if error is None:
        return KNOT_FLAGS
    from rh5opt.runtime.library import warn_once

    warn_once("knot-march", f"rh5opt: knot functions are compiled without {TUNE_FLAG} "
              f"({cc.identity.split(' | ')[0]}: {error}); they run ~10 % slower")
    return PORTABLE_KNOT_FLAGS


RECORD_FORMAT = 2  # 2: the blocks' nonzero patterns (KnotFunctions.patterns)
_SUBDIR = "structures"

#: The modules whose import closures are hashed into every key: the knot model (which
#: writes dynamics, costs and derivative blocks through the symbolic layer) and this module
#: (records, and the code generation and compilation it calls). The modules of the
#: description's own classes are added per structure.
SOURCE_ROOTS = ("rh5opt.knots.knot", "rh5opt.knots.compiled")


class UnkeyableStructureWarning(FallbackWarning):
    """A knot structure could not be keyed by its description and is built every time."""


def _description_classes(description) -> set[str]:
    """The qualified names (``module.Class``) of the classes named in a rendered description."""
    found: set[str] = set()
    if isinstance(description, dict):
        cls = description.get("class")
        if isinstance(cls, str):
            found.add(cls)
        for value in description.values():
            found |= _description_classes(value)
    elif isinstance(description, list):
        for value in description:
            found |= _description_classes(value)
    return found


def _class_module(qualified: str) -> str | None:
    """The module of ``module.Qualified.Name``: the longest prefix that is an imported module."""
    parts = qualified.split(".")
    return next((".".join(parts[:n]) for n in range(len(parts) - 1, 0, -1)
                 if ".".join(parts[:n]) in sys.modules), None)


def structure_sources(described: dict) -> tuple[str, ...]:
    """The root modules of a rendered structure description (sorted): :data:`SOURCE_ROOTS`
    and the rh5opt modules defining its classes."""
    modules = {_class_module(c) for c in _description_classes(described)}
    return tuple(sorted(set(SOURCE_ROOTS) | {m for m in modules
                                             if m is not None and module_file(m) is not None}))


def _foreign_sources(described: dict) -> dict[str, str]:
    """The sha256 of the source file of each class from outside the package (a user's own
    residual, say), by module; raises TypeError for one without a source file (defined in an
    interactive session), which cannot be keyed."""
    out = {}
    for cls in sorted(_description_classes(described)):
        module = _class_module(cls)
        if module is not None and module_file(module) is not None:
            continue
        path = getattr(sys.modules.get(module or ""), "__file__", None)
        if not path or not Path(path).is_file():
            raise TypeError(f"class {cls} has no source file to key its compiled code by")
        out[module] = hashlib.sha256(Path(path).read_bytes()).hexdigest()  # type: ignore[index]
    return out


def _model_digest(model: pin.Model) -> str:
    return hashlib.sha256(model.saveToString().encode()).hexdigest()


def _describe(value, where: str):
    """A JSON-able, exact rendering of a description (floats by ``float.hex``)."""
    if value is None or isinstance(value, (bool, str)):
        return value
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value).hex()
    if isinstance(value, np.ndarray):
        return {"array": list(value.shape), "values": [float(v).hex() for v in value.ravel()]}
    if isinstance(value, pin.SE3):
        return {"SE3": _describe(np.asarray(value.homogeneous), where)}
    if isinstance(value, pin.Model):
        return {"model": _model_digest(value)}
    if isinstance(value, (list, tuple)):
        return [_describe(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, dict):
        return {str(k): _describe(v, f"{where}[{k!r}]") for k, v in sorted(value.items(), key=str)}
    cls = type(value)
    if hasattr(value, "__dict__") and cls.__module__.startswith("rh5opt."):
        fields = vars(value)  # every attribute, also those set outside a dataclass's fields
    elif dataclasses.is_dataclass(value):
        fields = {f.name: getattr(value, f.name) for f in dataclasses.fields(value)}
    else:
        raise TypeError(f"{where} is a {cls.__module__}.{cls.__qualname__}")
    # Fields the knot functions read as knot parameters (weights, references: the object's
    # own parameter_fields(), which also decides how it is built) are not in the code.
    parameters = set(value.parameter_fields()) if hasattr(value, "parameter_fields") else set()
    return {"class": f"{cls.__module__}.{cls.__qualname__}",
            **{k: _describe(v, f"{where}.{k}") for k, v in fields.items()
               if not k.startswith("_") and k not in parameters}}


def structure_key(structure: KnotModel) -> str:
    """The sha256 (hex) of everything the structure's compiled functions depend on (see the
    module docstring). Raises TypeError naming a field that cannot be described."""
    described = {"dynamics": _describe(structure.dynamics, "dynamics"),
                 "costs": _describe(structure.costs, "costs")}
    description = {
        "record_format": RECORD_FORMAT,
        "source": source_digest(structure_sources(described)),
        "foreign_sources": _foreign_sources(described),
        "casadi": ca.__version__,
        "model": _model_digest(structure.model),
        "kind": structure.kind,
        "dt": float(structure.dt).hex(),
        "nu": int(structure.nu),
        "integrator": structure.integrator,
        **described,
    }
    return compute_key({"knot_structure": description})


def _record_path(key: str) -> Path:
    return usable_cache_dir() / _SUBDIR / f"{key[:32]}.json"


def _function_key(key: str, which: str) -> str:
    return f"knot-structure:{key}:{which}"


def _read_record(key: str) -> dict | None:
    try:
        record = json.loads(_record_path(key).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(record, dict) or record.get("format") != RECORD_FORMAT or record.get("key") != key:
        return None
    return record


def _write_record(key: str, F: KnotFunctions, signatures: dict) -> None:
    path = _record_path(key)
    path.parent.mkdir(parents=True, exist_ok=True)
    record = {
        "format": RECORD_FORMAT, "key": key, "kind": F.kind, "nv": F.nv, "nu": F.nu, "dt": F.dt,
        "blocks": list(F.blocks), "cost_names": F.cost_names, "force_names": F.force_names,
        "force_dims": F.force_dims, "params": [[n, s, k] for n, (s, k) in F.params.slots.items()],
        "params_size": F.params.size, "functions": signatures,
        "patterns": None if F.patterns is None else {b: list(v) for b, v in F.patterns.items()},
    }
    # under the record's lock: the temporaries of a writer killed before it (kill -9) go
    with file_lock(path.with_suffix(".lock")):
        remove_temporaries(path)
        write_atomic(path, json.dumps(record, indent=1) + "\n")


def _from_record(record: dict, flags: Sequence[str], fast_flags: Sequence[str] | None = None,
                 verbose: bool = True) -> KnotFunctions | None:
    """The structure's functions from its record and cached libraries, or None."""
    try:
        loaded = {}
        for which in ("calc", "diff"):
            spec = record["functions"][which]
            f = load_cached(spec["name"], _function_key(record["key"], which), spec, flags=flags,
                            fast_flags=fast_flags, verbose=verbose)
            if f is None:
                return None
            loaded[which] = f
        layout = ParamLayout({n: (int(s), int(k)) for n, s, k in record["params"]},
                             int(record["params_size"]))
        patterns = record["patterns"]
        if patterns is not None:
            patterns = {str(b): tuple(int(k) for k in v) for b, v in patterns.items()}
            diff = loaded["diff"]
            if set(patterns) != set(record["blocks"]) or not all(
                    pattern_fits(patterns[diff.name_out(j)], *diff.size_out(j))
                    for j in range(diff.n_out())):
                return None  # disagrees with its library: a miss (the C reads by it)
        return KnotFunctions(loaded["calc"], loaded["diff"], tuple(record["blocks"]),
                             list(record["cost_names"]), list(record["force_names"]),
                             [int(d) for d in record["force_dims"]], layout, record["kind"],
                             int(record["nv"]), int(record["nu"]), float(record["dt"]),
                             patterns)
    except (KeyError, TypeError, ValueError):
        return None


def pattern_fits(pattern: Sequence[int], rows: int, cols: int) -> bool:
    """Whether ``pattern`` is a compressed-column pattern of a ``rows × cols`` block
    (:func:`rh5opt.knots.knot.block_patterns`): ``colind`` from 0, non-decreasing, then as
    many rows as it counts, each in range and ascending within its column."""
    if len(pattern) < cols + 1:
        return False
    colind, row = pattern[:cols + 1], pattern[cols + 1:]
    if colind[0] != 0 or colind[-1] != len(row):
        return False
    for j in range(cols):
        if colind[j + 1] < colind[j]:
            return False
        column = row[colind[j]:colind[j + 1]]
        if any(not 0 <= i < rows for i in column) or any(a >= b for a, b in zip(column, column[1:])):
            return False
    return True


#: ``$RH5OPT_BUILD_WORKERS``: how many forked worker processes build new structures (see
#: :func:`compile_structures`); default one per core, ``1`` builds them in this process.
WORKERS_ENV = "RH5OPT_BUILD_WORKERS"


def build_workers(n_structures: int) -> int:
    """How many worker processes build ``n_structures`` new structures: ``$RH5OPT_BUILD_WORKERS``
    (a positive integer; ValueError otherwise), else one per core; never more than the
    structures, and 1 where processes cannot be forked."""
    raw = os.environ.get(WORKERS_ENV, "").strip()
    if raw:
        try:
            wanted = int(raw)
        except ValueError:
            wanted = 0
        if wanted < 1:
            raise ValueError(f"{WORKERS_ENV}={raw!r} is not a positive integer")
    else:
        wanted = os.cpu_count() or 1
    if "fork" not in multiprocessing.get_all_start_methods():
        return 1
    return max(1, min(wanted, n_structures))


def _size_guess(structure: KnotModel) -> tuple:
    """What orders the structures for the workers, largest first (so that the last to
    finish is a small one): running before impulse before terminal knots, more contacts and
    costs first (W2's sizes: running 55-65k instructions, impulse 33k, terminal 4k)."""
    return (("running", "impulse", "terminal").index(structure.kind),
            -len(structure.contacts), -len(structure.costs))


#: What the forked workers read (set before the fork, so they inherit it).
_WORK: dict = {}
#: What this process does while it waits for its build workers (:func:`while_building`).
_WHILE_WAITING: list[Callable[[], None]] = []


@contextmanager
def while_building(work: Callable[[], None]) -> Iterator[None]:
    """Inside the block, ``work()`` runs once in this process while forked build workers
    (:func:`_build_in_workers`) build new structures, after they have all been forked (no
    fork happens while it runs); never where nothing is built by workers (a warm cache).

    Why: this process only waits for the workers (W2: ~5 s of its cold build), then loads
    what they built; work needed later and independent of the build (``rh5opt solve``
    imports its figures' and 1 kHz file's libraries there,
    :func:`rh5opt.report.prepare_outputs`: ~1.4 s of CPU that otherwise lies between the
    solve and the first figure) is done in that wait instead. ``work`` must not fork, start
    threads or touch the structures; an exception in it is dropped, since the same work
    runs again where it is needed and reports its own errors there.
    """
    _WHILE_WAITING.append(work)
    try:
        yield
    finally:
        if work in _WHILE_WAITING:
            _WHILE_WAITING.remove(work)


def _run_while_waiting() -> None:
    """Run (and forget) the work registered by :func:`while_building`."""
    while _WHILE_WAITING:
        work = _WHILE_WAITING.pop(0)
        try:
            work()
        except Exception:  # an optimization only: its real use reports the error
            pass


def _build_one(i: int) -> list[tuple[str, str, float]]:
    """In a worker: build structure ``i`` of :data:`_WORK` symbolically, generate and compile
    its two functions into the cache under its key, and write its record; return the stages
    it timed (``(stage, library, seconds)``, its loads left out: the parent loads again)."""
    work = _WORK
    structure, key = work["structures"][i], work["keys"][i]
    with tier_set(work["tier"]), stage_times() as events:
        start = time.perf_counter()
        F = structure.functions()
        symbolic = time.perf_counter() - start
        calc, diff = compile_functions([F.calc, F.diff], flags=work["flags"],
                                       keys=[_function_key(key, "calc"), _function_key(key, "diff")],
                                       verbose=work["verbose"], fast_flags=work["fast_flags"],
                                       max_workers=1)
        if calc.class_name() != "External" or diff.class_name() != "External":
            return []  # not compiled: the parent builds it itself (and warns why)
        _write_record(key, F, {"calc": function_signature(calc), "diff": function_signature(diff)})
    return ([("symbolic", library_path(calc).name, symbolic)]
            + [(e.stage, e.library, e.seconds) for e in events if e.stage != "load"])


def _build_in_workers(structures: Sequence[KnotModel], todo: list[int], keys: list,
                      flags: Sequence[str], fast_flags: Sequence[str] | None, verbose: bool,
                      workers: int) -> set[int]:
    """Build the structures ``todo`` (all keyed) in ``workers`` forked processes, each one
    structure at a time from symbolic build to compiled, cached libraries and record
    (:func:`_build_one`); return those whose records a worker wrote.

    Why: the symbolic build and CasADi's code generation are Python and CasADi under one
    GIL (W2: 6 structures, 5.9 s summed, a third of its cold build's wall time before this,
    in series before the first compiler started); in forked workers they run on both cores
    and overlap the other worker's compiler. A structure a worker did not finish (killed,
    failed, not compiled) is not in the returned set: the caller builds it in this process,
    from whatever the cache holds (every library and record is installed atomically under
    its lock, so a killed worker leaves nothing that loads; see :mod:`rh5opt.codegen.cache`).
    Under the tiered default the workers build the fast tier only; the caller's loads start
    the optimized builds, as one background process.
    """
    from concurrent.futures import ProcessPoolExecutor

    tier = compile_tier() if fast_flags is not None else "optimized"
    if verbose and tier != "optimized":
        note_fast_compiler()  # said here, before the fork, once for every worker
    _WORK.update(structures=structures, keys=keys, flags=tuple(flags), verbose=verbose,
                 fast_flags=None if fast_flags is None else tuple(fast_flags),
                 tier="fast" if tier == "tiered" else tier)
    done: set[int] = set()
    order = sorted(todo, key=lambda i: _size_guess(structures[i]))
    try:
        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("fork")) as pool:
            futures = {i: pool.submit(_build_one, i) for i in order}
            # a fork-context pool forks all its workers at the first submit, so no fork
            # follows: this process's wait can be used
            _run_while_waiting()
            for i, future in futures.items():
                try:
                    events = future.result()
                except Exception:  # a worker killed or failed: built here instead
                    continue
                if events:
                    done.add(i)
                    for stage, library, seconds in events:
                        record_stage(stage, library, seconds)
    finally:
        _WORK.clear()
    return done


def compile_structures(structures: Sequence[KnotModel], *, flags: Sequence[str],
                       verbose: bool = True,
                       fast_flags: Sequence[str] | None = None) -> list[KnotFunctions]:
    """Compiled functions of each structure, loaded by structure key where seen before.

    Returns one :class:`KnotFunctions` per structure whose ``calc``/``diff`` are compiled
    (or, without a compiler, CasADi's interpreter with the usual warning). A structure
    loaded from the cache gets its parameter layout (:meth:`KnotModel.use_compiled`) and is
    never built; the others are built, compiled together and recorded. ``fast_flags``: a
    fast first tier (:mod:`rh5opt.codegen.build`), used where the libraries of ``flags`` are
    not built yet. Two or more new keyed structures are built by forked worker processes
    (:func:`_build_in_workers`, ``$RH5OPT_BUILD_WORKERS``) and then loaded like cached ones.
    """
    with one_background_build(verbose):
        return _compile_structures(structures, flags, verbose, fast_flags)


def _compile_structures(structures: Sequence[KnotModel], flags: Sequence[str], verbose: bool,
                        fast_flags: Sequence[str] | None) -> list[KnotFunctions]:
    out: list[KnotFunctions | None] = [None] * len(structures)
    keys: list[str | None] = [None] * len(structures)
    for i, s in enumerate(structures):
        try:
            keys[i] = structure_key(s)
        except TypeError as exc:
            warnings.warn(f"rh5opt: a {s.kind} knot structure cannot be keyed by its description "
                          f"({exc}); its functions are built symbolically on every run (seconds "
                          "per structure)", UnkeyableStructureWarning, stacklevel=3)
            continue
        record = _read_record(keys[i])
        if record is not None:
            F = _from_record(record, flags, fast_flags, verbose)
            if F is not None:
                s.use_compiled(F)
                out[i] = F
    keyed = [i for i in range(len(structures)) if out[i] is None and keys[i] is not None]
    workers = build_workers(len(keyed)) if len(keyed) > 1 else 1
    if workers > 1 and find_compiler()[0] is not None:
        for i in _build_in_workers(structures, keyed, keys, flags, fast_flags, verbose, workers):
            record = _read_record(keys[i])
            F = None if record is None else _from_record(record, flags, fast_flags, verbose)
            if F is not None:
                structures[i].use_compiled(F)
                out[i] = F
    todo = [i for i in range(len(structures)) if out[i] is None]
    if not todo:
        return out  # type: ignore[return-value]
    symbolic = []
    for i in todo:
        start = time.perf_counter()
        symbolic.append((structures[i].functions(), time.perf_counter() - start))
    functions, fkeys = [], []
    for i, (F, _) in zip(todo, symbolic):
        functions += [F.calc, F.diff]
        fkeys += [None, None] if keys[i] is None else [_function_key(keys[i], "calc"),
                                                        _function_key(keys[i], "diff")]
    compiled = compile_functions(functions, flags=flags, keys=fkeys, verbose=verbose,
                                 fast_flags=fast_flags)
    for j, (i, (F, seconds)) in enumerate(zip(todo, symbolic)):
        calc, diff = compiled[2 * j:2 * j + 2]
        out[i] = dataclasses.replace(F, calc=calc, diff=diff)
        if calc.class_name() == "External":
            record_stage("symbolic", library_path(calc).name, seconds)
            if keys[i] is not None:
                _write_record(keys[i], F, {"calc": function_signature(calc),
                                           "diff": function_signature(diff)})
    return out  # type: ignore[return-value]
