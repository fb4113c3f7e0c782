"""Tests of rh5opt.codegen: compiled == interpreted, the cache, fallbacks, maps, buffers.

The oracle is CasADi's own interpreter (the SX virtual machine) evaluating the same
function; compiled code performs the same floating-point operations, so results agree to
1e-14 (absolute, on values of order 1). Every test uses its own cache directory.
"""

from __future__ import annotations

import io
import json
import multiprocessing
import os
import re
from contextlib import redirect_stderr
from pathlib import Path

import casadi
import numpy as np
import pytest

from rh5opt.codegen import (
    CacheRebuildWarning,
    CodegenWarning,
    CompiledFunction,
    CompileError,
    InterpreterFallbackWarning,
    batched,
    cache_dir,
    compile_function,
    compile_functions,
    library_dir,
)
from rh5opt.codegen import build as build_module
from rh5opt.codegen.cache import file_sha256

TOL = 1e-14


@pytest.fixture(autouse=True)
def cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A fresh cache directory per test, and compilation enabled."""
    path = tmp_path / "cache"
    monkeypatch.setenv("RH5OPT_CACHE_DIR", str(path))
    monkeypatch.delenv("RH5OPT_NO_COMPILE", raising=False)
    return path


def knot_function(name: str = "knot", links: int = 3) -> casadi.Function:
    """A small knot-like function: a chain of rotations, its (non-square) Jacobian, a
    vector output and a sparse (diagonal) output."""
    q = casadi.SX.sym("q", links)
    lengths = casadi.SX.sym("L", 2, links)
    p = casadi.SX.zeros(2)
    angle = 0
    for i in range(links):
        angle = angle + q[i]
        rot = casadi.vertcat(
            casadi.horzcat(casadi.cos(angle), -casadi.sin(angle)),
            casadi.horzcat(casadi.sin(angle), casadi.cos(angle)),
        )
        p = p + casadi.mtimes(rot, lengths[:, i])
    tip = casadi.vertcat(p, casadi.sin(angle) * p[0], casadi.exp(-(p[1] ** 2)))
    jac = casadi.jacobian(tip, q)  # 4 x links
    diag = casadi.diag(casadi.tanh(q))  # sparse: structural zeros off the diagonal
    return casadi.Function(name, [q, lengths], [jac, p, diag], ["q", "L"], ["J", "p", "D"])


def knot_inputs(f: casadi.Function, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [rng.uniform(-1.0, 1.0, f.size_in(i)) for i in range(f.n_in())]


def interpreted(f: casadi.Function, args: list[np.ndarray]) -> list[np.ndarray]:
    """Dense numpy results of CasADi's interpreter (structural zeros as 0)."""
    return [np.array(casadi.densify(out)) for out in f(*args)]


def assert_close(actual: np.ndarray, expected: np.ndarray, tol: float = TOL) -> None:
    actual, expected = np.asarray(actual), np.asarray(expected)
    assert actual.shape == expected.shape
    assert np.max(np.abs(actual - expected), initial=0.0) <= tol * max(
        1.0, np.max(np.abs(expected))
    )


def compile_quietly(f: casadi.Function, **kwargs) -> tuple[casadi.Function, str]:
    """compile_function, returning also what it printed to stderr."""
    err = io.StringIO()
    with redirect_stderr(err):
        g = compile_function(f, **kwargs)
    return g, err.getvalue()


def only_library(cache: Path) -> Path:
    libraries = sorted((cache / "codegen").glob("*.so"))
    assert len(libraries) == 1, libraries
    return libraries[0]


def is_mapped(path: Path) -> bool:
    """True if the shared library at ``path`` is loaded into this process."""
    return str(path) in Path("/proc/self/maps").read_text()


# --- compiled == interpreted ------------------------------------------------------------


def test_compiled_equals_interpreted_and_reports_progress():
    f = knot_function()
    g, err = compile_quietly(f)
    assert g.class_name() == "External"
    progress = re.search(
        r"rh5opt: compiling knot function 'knot' \((\d+) instructions\) \.\.\.", err
    )
    assert progress and int(progress[1]) >= f.n_instructions()  # densifying adds a few
    assert "rh5opt: compiled knot function 'knot' in " in err
    for seed in range(3):
        args = knot_inputs(f, seed)
        for got, want in zip(interpreted(g, args), interpreted(f, args), strict=True):
            assert_close(got, want)


def test_sparse_outputs_are_densified_before_codegen():
    f = knot_function()
    assert not f.sparsity_out(2).is_dense()
    g = compile_function(f, verbose=False)
    assert all(g.sparsity_out(i).is_dense() for i in range(g.n_out()))
    kept = compile_function(f, densify=False, verbose=False)
    assert kept.sparsity_out(2) == f.sparsity_out(2)
    args = knot_inputs(f)
    assert_close(interpreted(kept, args)[2], interpreted(f, args)[2])


def test_library_lives_in_the_cache_dir_not_the_repo(cache: Path):
    g = compile_function(knot_function(), verbose=False)
    del g
    library = only_library(cache)
    assert library.parent == library_dir() == cache / "codegen"
    meta = json.loads(library.with_suffix(".json").read_text())
    assert meta["name"] == "knot" and meta["flags"][0] == "-O1"


def test_cache_dir_defaults_and_refuses_the_repository(monkeypatch, tmp_path):
    monkeypatch.delenv("RH5OPT_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_dir() == (tmp_path / "xdg" / "rh5opt").resolve()
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert cache_dir() == (tmp_path / "home" / ".cache" / "rh5opt").resolve()
    repo = Path(build_module.__file__).resolve().parents[2]
    monkeypatch.setenv("RH5OPT_CACHE_DIR", str(repo / "build" / "cache"))
    with pytest.raises(ValueError, match="inside the rh5opt repository"):
        cache_dir()


# --- the cache ----------------------------------------------------------------------------


def test_cache_hit_does_not_recompile(cache: Path, recwarn):
    _, err = compile_quietly(knot_function())
    assert "compiling" in err
    library = only_library(cache)
    before = library.stat()
    # A new, equal function (built again from scratch) must hit the same entry.
    h, err = compile_quietly(knot_function())
    assert err == ""
    after = library.stat()
    assert (after.st_ino, after.st_mtime_ns) == (before.st_ino, before.st_mtime_ns)
    assert only_library(cache) == library
    assert not [w for w in recwarn if issubclass(w.category, CodegenWarning)]
    args = knot_inputs(knot_function())
    for got, want in zip(interpreted(h, args), interpreted(knot_function(), args)):
        assert_close(got, want)


def _truncate(library: Path) -> None:
    with open(library, "r+b") as fh:
        fh.truncate(library.stat().st_size // 3)


def _garbage(library: Path) -> None:
    library.write_bytes(b"\x7fELF but not really a shared library" * 10)


def _stale_metadata(library: Path) -> None:
    meta_path = library.with_suffix(".json")
    meta = json.loads(meta_path.read_text())
    meta["key"] = "0" * 64
    meta_path.write_text(json.dumps(meta))


def _delete_metadata(library: Path) -> None:
    library.with_suffix(".json").unlink()


@pytest.mark.filterwarnings("default::rh5opt.codegen.build.CacheRebuildWarning")
@pytest.mark.parametrize("corrupt", [_truncate, _garbage, _stale_metadata, _delete_metadata])
def test_corrupt_or_stale_library_is_rebuilt_with_warning(cache: Path, corrupt):
    f = knot_function()
    g = compile_function(f, verbose=False)
    del g  # unload it, so that corrupting the file cannot hurt this process
    library = only_library(cache)
    assert not is_mapped(library)
    corrupt(library)
    with pytest.warns(CacheRebuildWarning, match="corrupt or stale"):
        g, err = compile_quietly(f)
    assert "rebuilding knot function 'knot'" in err
    meta = json.loads(library.with_suffix(".json").read_text())
    assert meta["library_bytes"] == library.stat().st_size
    args = knot_inputs(f)
    for got, want in zip(interpreted(g, args), interpreted(f, args)):
        assert_close(got, want)


@pytest.mark.filterwarnings("default::rh5opt.codegen.build.CacheRebuildWarning")
def test_library_that_matches_its_metadata_but_does_not_load_is_rebuilt(cache: Path):
    f = knot_function()
    g = compile_function(f, verbose=False)
    del g
    library = only_library(cache)
    assert not is_mapped(library)
    _garbage(library)
    # Make the sidecar agree with the garbage: only loading can find the problem now.
    meta_path = library.with_suffix(".json")
    meta = json.loads(meta_path.read_text())
    meta["library_bytes"] = library.stat().st_size
    meta["library_sha256"] = file_sha256(library)
    meta_path.write_text(json.dumps(meta))
    with pytest.warns(CacheRebuildWarning, match="loading it failed"):
        g = compile_function(f, verbose=False)
    args = knot_inputs(f)
    assert_close(interpreted(g, args)[0], interpreted(f, args)[0])


def test_different_flags_give_different_keys(cache: Path):
    f = knot_function()
    g1 = compile_function(f, flags=["-O1"], verbose=False)
    g2 = compile_function(f, flags=["-O2"], verbose=False)
    g3 = compile_function(f, flags=["-O2", "-fno-fast-math"], verbose=False)
    libraries = sorted((cache / "codegen").glob("*.so"))
    assert len(libraries) == 3
    flags = {tuple(json.loads(p.with_suffix(".json").read_text())["flags"]) for p in libraries}
    assert {fl[:2] for fl in flags} == {
        ("-O1", "-fPIC"),
        ("-O2", "-fPIC"),
        ("-O2", "-fno-fast-math"),
    }
    args = knot_inputs(f)
    for g in (g1, g2, g3):
        assert_close(interpreted(g, args)[0], interpreted(f, args)[0])


@pytest.mark.filterwarnings("default::rh5opt.codegen.build.CacheRebuildWarning")
def test_caller_key_skips_code_generation_on_hit(cache: Path, monkeypatch):
    calls = []
    real = build_module._generate_c
    monkeypatch.setattr(build_module, "_generate_c", lambda f: calls.append(f.name()) or real(f))
    f = knot_function()
    compile_function(f, key="robot-v1", verbose=False)
    assert calls == ["knot"]  # a miss generates the code, once
    g = compile_function(knot_function(), key="robot-v1", verbose=False)
    assert calls == ["knot"]  # a hit does not
    args = knot_inputs(f)
    assert_close(interpreted(g, args)[0], interpreted(f, args)[0])
    # A different key is a different entry; of the same code it is a hard link to the one
    # library, which is also entered under its code's key (3 entries, 1 file, 1 compile).
    # A changed signature under the same key is stale.
    compile_function(f, key="robot-v2", verbose=False)
    libraries = list((cache / "codegen").glob("*.so"))
    assert len(libraries) == 3 and len({p.stat().st_ino for p in libraries}) == 1
    with pytest.warns(CacheRebuildWarning, match="do not match the function"):
        g = compile_function(knot_function(links=4), key="robot-v1", verbose=False)
    assert g.size_in(0) == (4, 1)


# --- no compiler ------------------------------------------------------------------------


@pytest.mark.parametrize(
    "setup, reason",
    [
        (lambda mp, tmp: mp.setenv("RH5OPT_NO_COMPILE", "1"), "disabled by RH5OPT_NO_COMPILE=1"),
        (lambda mp, tmp: mp.setenv("CC", str(tmp / "no-such-cc")), "was not found"),
        (
            lambda mp, tmp: (mp.delenv("CC", raising=False), mp.setenv("PATH", str(tmp / "empty"))),
            "no C compiler was found",
        ),
    ],
    ids=["env-var", "bad-CC", "empty-PATH"],
)
@pytest.mark.filterwarnings("default::rh5opt.codegen.build.InterpreterFallbackWarning")
def test_without_compiler_falls_back_to_interpreter_with_warning(
    cache, monkeypatch, tmp_path, setup, reason
):
    setup(monkeypatch, tmp_path)
    f = knot_function()
    with pytest.warns(InterpreterFallbackWarning, match=reason) as record:
        g = compile_function(f)
    message = str(record[0].message)
    assert "interpreter" in message and "slower" in message
    assert g.class_name() == "SXFunction"
    assert not list(cache.glob("**/*.so"))
    args = knot_inputs(f)
    for got, want in zip(interpreted(g, args), interpreted(f, args)):
        assert_close(got, want, tol=0.0)
    # The buffer wrapper works on the interpreted function too.
    cf = CompiledFunction(g)
    assert_close(cf(*args)[0], interpreted(f, args)[0], tol=0.0)


# --- maps -------------------------------------------------------------------------------


@pytest.mark.parametrize("n, threads", [(6, 2), (5, 2), (1, 2), (4, 3)])
def test_batched_map_equals_knot_by_knot_and_threads_equal_serial(n, threads):
    f = knot_function()
    serial = batched(f, n)
    threaded = batched(f, n, "thread", threads)
    assert serial.name() == f"knot_x{n}" and threaded.name() == f"knot_x{n}_t{threads}"
    assert serial.name_in() == f.name_in() and threaded.name_out() == f.name_out()
    compiled_serial, compiled_threaded = compile_functions([serial, threaded], verbose=False)
    assert compiled_serial.class_name() == compiled_threaded.class_name() == "External"

    rng = np.random.default_rng(n)
    knots = [[rng.uniform(-1, 1, f.size_in(i)) for i in range(f.n_in())] for _ in range(n)]
    stacked = [np.hstack([k[i] for k in knots]) for i in range(f.n_in())]
    out_serial = interpreted(compiled_serial, stacked)
    out_threaded = interpreted(compiled_threaded, stacked)
    for i in range(f.n_out()):
        cols = f.size2_out(i)
        for k, args in enumerate(knots):
            assert_close(out_serial[i][:, k * cols : (k + 1) * cols], interpreted(f, args)[i])
        np.testing.assert_array_equal(out_threaded[i], out_serial[i])
    # The thread map also agrees when interpreted (CasADi's own threads).
    for got, want in zip(interpreted(threaded, stacked), out_serial):
        assert_close(got, want)


def test_batched_rejects_bad_arguments():
    f = knot_function()
    with pytest.raises(
        ValueError, match="unknown parallelization 'threads'.*did you mean 'thread'"
    ):
        batched(f, 4, "threads")
    with pytest.raises(ValueError, match="n=0"):
        batched(f, 0)
    with pytest.raises(ValueError, match="threads=0"):
        batched(f, 4, "thread", 0)


def test_mapping_a_compiled_function_cannot_be_compiled_again():
    g = compile_function(knot_function(), verbose=False)
    assert compile_function(g) is g  # already compiled: returned as is
    with pytest.raises(ValueError, match="calls already compiled functions"):
        compile_function(batched(g, 3))


def test_compile_functions_builds_in_parallel_and_dedups(cache: Path):
    f, h = knot_function("f_a"), knot_function("f_b", links=4)
    err = io.StringIO()
    with redirect_stderr(err):
        out = compile_functions([f, h, knot_function("f_a")])
    assert err.getvalue().count("rh5opt: compiling knot function") == 2
    assert [g.name() for g in out] == ["f_a", "f_b", "f_a"]
    for g, ref in zip(out, [f, h, f]):
        args = knot_inputs(ref)
        assert_close(interpreted(g, args)[0], interpreted(ref, args)[0])


def test_bad_flags_and_compiler_errors_are_reported():
    f = knot_function()
    with pytest.raises(TypeError, match="not the string '-O2'"):
        compile_function(f, flags="-O2")
    with pytest.raises(ValueError, match="'O2' does not start with '-'"):
        compile_function(f, flags=["O2"])
    with pytest.raises(CompileError, match="-fno-such-flag"):
        compile_function(f, flags=["-fno-such-flag"], verbose=False)


# --- buffer wrapper ---------------------------------------------------------------------


def test_buffer_wrapper_matches_function_for_non_square_outputs():
    f = knot_function(links=3)
    g = compile_function(f, densify=False, verbose=False)  # keeps D sparse: scattered
    cf = CompiledFunction(g)
    assert cf.shapes_in == ((3,), (2, 3))
    assert cf.shapes_out == ((4, 3), (2,), (3, 3))
    args = knot_inputs(f)
    results = cf(*args)
    for got, want in zip(results, interpreted(f, args), strict=True):
        assert_close(got, want.reshape(got.shape))
    # C-ordered, float32 or (3, 1)-shaped inputs give the same results (copied in).
    q, lengths = args
    q32 = q.astype(np.float32)
    again = cf(q32.reshape(3, 1), np.ascontiguousarray(lengths))
    assert again[0] is results[0]  # the same buffers, overwritten
    assert_close(again[0], interpreted(f, [q32.astype(np.float64), lengths])[0])
    # Outputs are overwritten by the next call.
    first = results[0].copy()
    cf(-q, lengths)
    assert not np.allclose(results[0], first)
    assert_close(results[0], interpreted(f, [-q, lengths])[0])


def test_buffer_wrapper_batched_layout_is_knot_major():
    f = knot_function(links=3)
    n = 4
    g = compile_function(batched(f, n), verbose=False)
    cf = CompiledFunction(g, batch=n)
    assert cf.shapes_in == ((n, 3), (n, 2, 3))
    assert cf.shapes_out == ((n, 4, 3), (n, 2), (n, 3, 3))
    rng = np.random.default_rng(7)
    qs = rng.uniform(-1, 1, (n, 3))
    lengths = rng.uniform(-1, 1, (n, 2, 3))
    jac, tip, diag = cf(qs, lengths)
    for k in range(n):
        ref = interpreted(f, [qs[k], lengths[k]])
        assert_close(jac[k], ref[0])
        assert_close(tip[k], ref[1][:, 0])
        assert_close(diag[k], ref[2])
    # An input already in CasADi's layout is read in place and gives the same results.
    lengths_f = np.ascontiguousarray(lengths.transpose(0, 2, 1)).transpose(0, 2, 1)
    assert lengths_f.strides == cf._inputs[1].strides
    assert_close(cf(qs, lengths_f)[0], jac.copy())


@pytest.mark.parametrize("batch", [None, 4])
def test_buffer_wrapper_fed_its_own_output_reads_a_copy(batch):
    f = _reversed_cos()
    compiled = compile_function(f if batch is None else batched(f, batch), verbose=False)
    reverse = CompiledFunction(compiled, batch=batch)
    q = np.random.default_rng(3).uniform(-1, 1, (3,) if batch is None else (batch, 3))
    (out,) = reverse(q)
    expected = np.cos(q[..., ::-1])
    assert_close(out, expected)
    # In place (output memory = input memory) the first output would overwrite the last
    # input before it is read.
    assert_close(reverse(out)[0], np.cos(expected[..., ::-1]))


def _reversed_cos() -> casadi.Function:
    """y = cos(q) in reverse order: its first output is written before its last input is
    read, so evaluating it in place (output memory = input memory) would go wrong."""
    q = casadi.SX.sym("q", 3)
    return casadi.Function("reversed_cos", [q], [casadi.cos(q[::-1])], ["q"], ["y"])


def test_buffer_wrapper_rejects_bad_calls():
    f = knot_function()
    cf = CompiledFunction(compile_function(f, verbose=False))
    q, lengths = knot_inputs(f)
    with pytest.raises(TypeError, match=r"takes 2 inputs \['q', 'L'\], got 1"):
        cf(q)
    with pytest.raises(
        ValueError, match=r"input 'L' of 'knot' must have shape \(2, 3\), got \(3, 2\)"
    ):
        cf(q, lengths.T.copy())
    with pytest.raises(ValueError, match="not a multiple of batch=4"):
        CompiledFunction(compile_function(batched(f, 3), verbose=False), batch=4)
    with pytest.raises(TypeError, match="input 'L' of 'knot' has dtype complex128"):
        cf(q, lengths.astype(complex))


# --- concurrency ------------------------------------------------------------------------


def _compile_in_child(cache: str, barrier, results) -> None:
    """Child process: compile the same function as its sibling at the same moment."""
    os.environ["RH5OPT_CACHE_DIR"] = cache
    f = knot_function("raced", links=6)
    err = io.StringIO()
    barrier.wait(timeout=60)
    with redirect_stderr(err):
        g = compile_function(f)
    args = knot_inputs(f)
    values = [np.array(out) for out in g(*args)]
    results.put((os.getpid(), "compiling knot function 'raced'" in err.getvalue(), values))


def test_two_processes_compiling_the_same_function_build_it_once(cache: Path):
    ctx = multiprocessing.get_context("spawn")
    barrier = ctx.Barrier(2)
    results = ctx.Queue()
    children = [
        ctx.Process(target=_compile_in_child, args=(str(cache), barrier, results)) for _ in range(2)
    ]
    for child in children:
        child.start()
    outcomes = [results.get(timeout=120) for _ in children]
    for child in children:
        child.join(timeout=60)
        assert child.exitcode == 0
    builders = [pid for pid, built, _ in outcomes if built]
    assert len(builders) == 1
    library = only_library(cache)
    assert json.loads(library.with_suffix(".json").read_text())["built_by_pid"] == builders[0]
    f = knot_function("raced", links=6)
    reference = interpreted(f, knot_inputs(f))
    for _, _, values in outcomes:
        for got, want in zip(values, reference):
            assert_close(got, want)
    assert not list(library.parent.glob(".*.part"))
