"""Tiered compilation (rh5opt.codegen.build, "Tiers"): a missing optimized library is stood
in for by a fast-tier (-O0) one at once while the optimized one builds in the background.

What is held: each tier is its own cache entry (never served for the other's key); the
background build installs the optimized library for the next call; a busy optimized entry
(someone building it) is not waited for; a background build killed mid-compile leaves no
library, only temporaries the next build removes; and on the tiny biped the fast tier and
the optimized libraries give the same iterations and costs (1e-12, relative).
"""

from __future__ import annotations

import json
import os
import signal
import stat
from pathlib import Path

import casadi
import numpy as np
import pytest

from rh5opt.case.schema import load_case
from rh5opt.codegen import compile_function, library_path
from rh5opt.codegen.build import (TIER_ENV, background_processes, load_cached,
                                  wait_for_background_builds)
from rh5opt.codegen.cache import CACHE_DIR_ENV, file_lock
from rh5opt.codegen.compiler import FAST_FLAGS
from rh5opt.compiled import CompiledProblem
from rh5opt.knots.compiled import knot_flags
from rh5opt.peers.bench import seed_runtime
from rh5opt.solvers import make_solver

TINY = os.path.join(os.path.dirname(__file__), "data", "tiny-biped.toml")
OPTIMIZED = ("-O1",)


@pytest.fixture
def cache(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    path = tmp_path / "cache"
    monkeypatch.setenv(CACHE_DIR_ENV, str(path))
    monkeypatch.delenv("RH5OPT_NO_COMPILE", raising=False)
    monkeypatch.delenv(TIER_ENV, raising=False)
    yield path  # each test counts the builds into its own cache (not earlier tests')
    wait_for_background_builds(path)  # none outlives its test's directory


def small_function(name: str = "tiered") -> casadi.Function:
    q = casadi.SX.sym("q", 3)
    out = casadi.vertcat(casadi.sin(q[0]) * q[1], casadi.exp(-q[2] ** 2), q[0] * q[1] * q[2])
    return casadi.Function(name, [q], [out, casadi.jacobian(out, q)], ["q"], ["y", "J"])


def built_with(f: casadi.Function) -> list[str]:
    """The flags the library ``f`` was loaded from was built with (its sidecar)."""
    meta = json.loads(library_path(f).with_suffix(".json").read_text())
    return [flag for flag in meta["flags"] if flag.startswith(("-O", "-m"))]


def evaluate(f: casadi.Function) -> list[np.ndarray]:
    return [np.array(v) for v in f(np.array([0.3, -0.7, 1.1]))]


def test_fast_tier_now_optimized_library_later_each_under_its_own_key(cache):
    f = small_function()
    first = compile_function(f, flags=OPTIMIZED, fast_flags=FAST_FLAGS, key="k1", verbose=False)
    assert built_with(first) == ["-O0"]
    assert background_processes(cache.parent / "elsewhere") == []  # builds by directory
    assert wait_for_background_builds(cache) == [0]
    second = compile_function(f, flags=OPTIMIZED, fast_flags=FAST_FLAGS, key="k1", verbose=False)
    assert built_with(second) == ["-O1"]
    assert sidecar(second)["fastc"] is True  # the background compiled fastc's rewrite too
    assert library_path(second) != library_path(first)
    for a, b in zip(evaluate(first), evaluate(second)):
        assert np.array_equal(a, b)  # -O0 and -O1 without -march: the same IEEE operations
    # the loader of keyed structures finds the optimized one too, and starts nothing
    signature = json.loads(library_path(second).with_suffix(".json").read_text())["signature"]
    again = load_cached(f.name(), "k1", signature, flags=OPTIMIZED, fast_flags=FAST_FLAGS)
    assert built_with(again) == ["-O1"] and background_processes(cache) == []
    # a new caller key of the same C code (a structure key after a source edit) links the
    # background's optimized library at once: no fast tier, no second compile
    renamed = compile_function(f, flags=OPTIMIZED, fast_flags=FAST_FLAGS, key="k2", verbose=False)
    assert built_with(renamed) == ["-O1"] and background_processes(cache) == []
    assert library_path(renamed).samefile(library_path(second))


def test_a_corrupt_optimized_library_is_not_served_and_is_rebuilt_behind(cache):
    f = small_function()
    compile_function(f, flags=OPTIMIZED, verbose=False)  # the optimized tier at once
    (library,) = [p for p in (cache / "codegen").glob("*.so")]
    library.write_bytes(library.read_bytes()[:100])  # truncated: its sidecar disagrees
    stand_in = compile_function(f, flags=OPTIMIZED, fast_flags=FAST_FLAGS, verbose=False)
    assert built_with(stand_in) == ["-O0"]
    assert wait_for_background_builds(cache) == [0]
    rebuilt = compile_function(f, flags=OPTIMIZED, fast_flags=FAST_FLAGS, verbose=False)
    assert built_with(rebuilt) == ["-O1"] and library_path(rebuilt) == library


def test_an_optimized_library_being_built_is_not_waited_for(cache, monkeypatch):
    f = small_function()
    with monkeypatch.context() as fast_only:  # the fast tier is cached (its own compiler)
        fast_only.setenv(TIER_ENV, "fast")
        compile_function(f, flags=OPTIMIZED, fast_flags=FAST_FLAGS, verbose=False)
    optimized = library_path(compile_function(f, flags=OPTIMIZED, verbose=False))
    optimized.unlink()
    # the optimized entry's lock, held as a background build holds it while compiling
    with file_lock(optimized.with_suffix(".lock")):
        stand_in = compile_function(f, flags=OPTIMIZED, fast_flags=FAST_FLAGS, verbose=False)
    assert built_with(stand_in) == ["-O0"]
    assert background_processes(cache) == []  # someone builds it already: nothing started


def test_a_background_build_killed_mid_compile_leaves_no_library(cache, tmp_path, monkeypatch):
    started, gate = tmp_path / "started", tmp_path / "gate"
    os.mkfifo(gate)
    script = tmp_path / "cc"
    # a compiler that, the first time it compiles the optimized tier, says it started and
    # then blocks on a FIFO nobody writes: the test kills it there (a handshake, no timing)
    script.write_text("#!/bin/sh\n"
                      f"case \" $* \" in *\" -O1 \"*) if [ ! -e {started} ]; then : > {started}; "
                      f"read x < {gate}; fi;; esac\n"
                      "exec gcc \"$@\"\n")
    script.chmod(script.stat().st_mode | stat.S_IXUSR)
    monkeypatch.setenv("CC", str(script))
    f = small_function()
    stand_in = compile_function(f, flags=OPTIMIZED, fast_flags=FAST_FLAGS, verbose=False)
    assert built_with(stand_in) == ["-O0"]
    (process,) = background_processes(cache)
    while not started.exists():  # handshake: the optimized compile has begun
        if process.poll() is not None:
            pytest.fail(f"the background build ended ({process.returncode}) before compiling")
    try:
        # it yields the cores: nice 19, and so is its session's autogroup, where the kernel
        # has them (a nice value alone weighs nothing against other sessions' processes)
        assert os.getpriority(os.PRIO_PROCESS, process.pid) == 19
        autogroup = Path(f"/proc/{process.pid}/autogroup")
        if autogroup.exists():
            assert autogroup.read_text().split()[-1] == "19", autogroup.read_text()
    finally:
        os.killpg(process.pid, signal.SIGKILL)
    assert wait_for_background_builds(cache) == [-signal.SIGKILL]
    libraries = sorted(p.name for p in (cache / "codegen").glob("*.so"))
    assert len(libraries) == 1  # the fast tier's; no optimized library, whole or half
    assert list((cache / "codegen").glob(".*.part"))  # the killed compile's temporary
    monkeypatch.setenv(TIER_ENV, "optimized")  # the next build of the entry, at once
    g = compile_function(f, flags=OPTIMIZED, fast_flags=FAST_FLAGS, verbose=False)
    assert built_with(g) == ["-O1"]
    assert not list((cache / "codegen").glob(".*.part"))  # removed under the entry's lock


def solve_log(evaluator: CompiledProblem, case) -> tuple[int, np.ndarray]:
    problem = evaluator.problem
    xs = [problem.x0.copy() for _ in range(problem.T + 1)]
    us = problem.quasi_static_controls(xs)
    r = make_solver(evaluator, case.solver.settings()).solve(
        xs, us, max_iter=case.solver.max_iter, init_reg=case.solver.init_reg)
    return r.iterations, np.array([rec.cost for rec in r.log])


def test_fast_tier_and_optimized_libraries_solve_alike(tmp_path, monkeypatch):
    """The tiny biped: fast-tier libraries (a fresh cache, no background build) against the
    optimized ones of the usual cache (built there if missing): same iterations, costs to
    1e-12 relative after every iteration."""
    monkeypatch.setenv(TIER_ENV, "optimized")
    case = load_case(TINY)
    optimized = CompiledProblem(case.build(), verbose=False)  # the usual cache
    assert {" ".join(built_with(g.calc)) for g in optimized.groups} == {" ".join(knot_flags())}
    seed_runtime(tmp_path / "fresh")
    monkeypatch.setenv(CACHE_DIR_ENV, str(tmp_path / "fresh"))
    monkeypatch.setenv(TIER_ENV, "fast")
    fast = CompiledProblem(case.build(), verbose=False)
    assert {" ".join(built_with(g.diff)) for g in fast.groups} == {"-O0"}
    assert background_processes(tmp_path / "fresh") == []
    n_fast, costs_fast = solve_log(fast, case)
    n_opt, costs_opt = solve_log(optimized, case)
    assert n_fast == n_opt and n_fast > 3
    np.testing.assert_allclose(costs_fast, costs_opt, rtol=1e-12, atol=0)
    # a first run compiles nothing at the optimized flags: not the knot functions, the C
    # solve's manifold functions or a hard case's constraint functions either
    from rh5opt.compiled.constrained import ConstrainedProblem

    ConstrainedProblem(case.build(), verbose=False).native()
    built = {}
    for sidecar in (tmp_path / "fresh" / "codegen").glob("*.json"):
        meta = json.loads(sidecar.read_text())
        built.setdefault(meta["name"], set()).add(
            " ".join(f for f in meta["flags"] if f.startswith("-O")))
    assert {"state_integrate", "state_difference", "running_constraints"} <= set(built)
    assert set().union(*built.values()) == {"-O0"}, built


def sidecar(f: casadi.Function) -> dict:
    return json.loads(library_path(f).with_suffix(".json").read_text())


@pytest.mark.parametrize("tier", ["fast", "optimized"])
def test_both_tiers_compile_the_rewritten_code_and_compute_casadis_bits(cache, tmp_path, tier):
    """Both tiers compile CasADi's code rewritten (rh5opt.codegen.fastc: checks hoisted,
    zeros cleared in runs, cuts): against a build of CasADi's own code (the entry's .c) at
    the same flags, the tiny biped's running derivative function gives the same bits, also
    with outputs not asked for (NULL buffers). The optimized tier is the knots' own flags
    (-O1 -march=native here), where gcc could fuse across the larger blocks if it fused."""
    import ctypes
    import subprocess

    from rh5opt.codegen import fastc

    flags = FAST_FLAGS if tier == "fast" else knot_flags()
    f = tiny_running_diff()
    built = compile_function(f, flags=flags, verbose=False)
    assert sidecar(built)["fastc"] is True
    library = library_path(built)
    code = library.with_suffix(".c").read_text()
    rewritten = fastc.rewrite(code)
    assert "if (res[" in code and rewritten is not None  # kept as CasADi wrote it
    assert "if (res[" not in rewritten and "memset(" in rewritten and "RH5_CUT;" in rewritten
    plain = tmp_path / "plain.so"
    subprocess.run(["gcc", *flags, "-fPIC", "-shared", "-o", str(plain),
                    str(library.with_suffix(".c")), "-lm"], check=True)
    rng = np.random.default_rng(3)
    args = [rng.standard_normal(f.sparsity_in(i).nnz()) for i in range(f.n_in())]

    def call(path: Path, wanted: set[int], mem: int = 0) -> list[np.ndarray | None]:
        lib = ctypes.CDLL(str(path))
        sizes = [ctypes.c_longlong() for _ in range(4)]
        getattr(lib, f"{f.name()}_work")(*[ctypes.byref(s) for s in sizes])
        dp = ctypes.POINTER(ctypes.c_double)
        arg = (dp * max(1, sizes[0].value))(*[a.ctypes.data_as(dp) for a in args])
        outs = [np.full(f.sparsity_out(i).nnz(), np.nan) if i in wanted else None
                for i in range(f.n_out())]
        res = (dp * max(1, sizes[1].value))(*[dp() if o is None else o.ctypes.data_as(dp)
                                               for o in outs])
        iw = (ctypes.c_longlong * max(1, sizes[2].value))()
        w = (ctypes.c_double * max(1, sizes[3].value))()
        assert getattr(lib, f.name())(arg, res, iw, w, mem) == 0
        return outs

    everything = set(range(f.n_out()))
    some = {i for i in everything if i % 2}
    for wanted in (everything, some):
        for a, b in zip(call(library, wanted), call(plain, wanted)):
            if a is None:
                assert b is None
            else:  # bit for bit (NaN buffers: an entry left unwritten would show)
                assert a.tobytes() == b.tobytes() and np.isfinite(a).all()
    # With RH5_ZEROS_KEPT in mem (the buffers already hold the zeros: rh5opt/runtime's lanes)
    # the constant zeros are left as they were (NaN here) and every other entry is written
    # with the same bits; CasADi's own code ignores the bit.
    header = Path(fastc.__file__).parents[1] / "runtime" / "csrc" / "rh5_runtime.h"
    assert f"#define RH5_ZEROS_KEPT {fastc.ZEROS_KEPT:#x}" in header.read_text()
    assert f"#define RH5_ZEROS_KEPT {fastc.ZEROS_KEPT:#x} " in rewritten
    kept = call(library, everything, mem=fastc.ZEROS_KEPT)
    left = 0
    for a, b in zip(kept, call(plain, everything, mem=fastc.ZEROS_KEPT)):
        assert np.isfinite(b).all()
        unwritten = np.isnan(a)
        assert np.all(b[unwritten] == 0.0) and a[~unwritten].tobytes() == b[~unwritten].tobytes()
        left += int(unwritten.sum())
    assert left > 100  # the clearing skipped (the tiny biped's running diff: many zeros)


def test_the_tiers_are_keyed_by_the_rewriting_code(cache, tmp_path, monkeypatch):
    """An edit of rh5opt/codegen/fastc.py changes the keys of the libraries built from its
    rewrite (-O0, -O1: both tiers), not of the others (-O2)."""
    from rh5opt.codegen import fastc

    f = small_function()
    flag_sets = (FAST_FLAGS, OPTIMIZED, knot_flags(), ("-O2",))
    before = [library_path(compile_function(f, flags=s, verbose=False)).name for s in flag_sets]
    edited = tmp_path / "fastc.py"
    edited.write_text(Path(fastc.__file__).read_text() + "\n# an edit\n")
    with monkeypatch.context() as edit:
        edit.setattr(fastc, "__file__", str(edited))
        after = [library_path(compile_function(f, flags=s, verbose=False)).name
                 for s in flag_sets]
    assert [a != b for a, b in zip(after, before)] == [True, True, True, False]


def test_the_rewrite_keeps_what_it_cannot_prove_and_refuses_other_shapes():
    """A variable assigned 0. and then something else is written, not cleared; a write of
    an entry twice, or a line of another shape, leaves the code as CasADi wrote it."""
    from rh5opt.codegen import fastc

    head = ("static int casadi_f0(const casadi_real** arg, casadi_real** res, "
            "casadi_int* iw, casadi_real* w, int mem) {\n")
    body = ("  casadi_real a0, a1;\n"
            "  a0=0.;\n"
            "  if (res[0]!=0) res[0][0]=a0;\n"
            "  a1=arg[0]? arg[0][0] : 0;\n"
            "  if (res[0]!=0) res[0][1]=a1;\n"
            "  a0=(a1*a1);\n"
            "  if (res[0]!=0) res[0][2]=a0;\n"
            "  if (res[1]!=0) res[1][0]=0.;\n")
    tail = "  return 0;\n}\n"
    out = fastc.rewrite(head + body + tail)
    assert out is not None
    # a0 is assigned twice: neither of its writes is taken for a zero
    assert "rh5_r0[0]=a0;" in out and "rh5_r0[2]=a0;" in out and "rh5_r0[1]=a1;" in out
    assert "rh5_r1[0]=0.;" in out.split(head)[1].split("  casadi_real a0")[0]  # cleared at the top
    twice = body + "  if (res[0]!=0) res[0][1]=a0;\n"
    assert fastc.rewrite(head + twice + tail) is None
    other = body + "  for (i=0; i<3; ++i) w[i]=a0;\n"
    assert fastc.rewrite(head + other + tail) is None
    assert fastc.rewrite(head + "  casadi_real a0;\n  a0=1.;\n" + tail) is None  # no write


#: Set by .ci/run, which installs tcc: the tcc test fails instead of skipping without it.
REQUIRE_TCC_ENV = "RH5OPT_REQUIRE_TCC"
#: The one line the test run prints when the tcc test is skipped (tests/conftest.py).
TCC_SKIP_REASON = ("tcc is not installed: the fast tier's tcc build was not tested "
                   "(`apt-get install tcc` runs it; .ci/run installs it)")


def built_by(f: casadi.Function) -> str:
    """The compiler identity in the sidecar of the library ``f`` was loaded from."""
    return json.loads(library_path(f).with_suffix(".json").read_text())["compiler"]


def tiny_running_diff() -> casadi.Function:
    structure = next(k.structure for k in load_case(TINY).build().all_knots
                     if k.structure.kind == "running")
    return structure.functions().diff


def test_the_fast_tier_is_built_by_tcc_and_computes_gcc_O0s_bits(cache, monkeypatch):
    """Where tcc is installed it builds the fast tier (its own cache entries, keyed by its
    identity) and the tiny biped's running derivative function gives the same bits as the
    system compiler's -O0 build (RH5OPT_FAST_CC=none) on random inputs; the optimized
    library is built in the background by the system compiler as before."""
    import shutil

    from rh5opt.codegen.compiler import FAST_CC_ENV

    if shutil.which("tcc") is None:
        if os.environ.get(REQUIRE_TCC_ENV):
            pytest.fail(f"{REQUIRE_TCC_ENV} is set but no tcc is on PATH")
        pytest.skip(TCC_SKIP_REASON)
    monkeypatch.delenv(FAST_CC_ENV, raising=False)
    monkeypatch.setenv(TIER_ENV, "fast")
    f = tiny_running_diff()
    by_tcc = compile_function(f, flags=OPTIMIZED, fast_flags=FAST_FLAGS, key="tcc", verbose=False)
    assert "tcc" in built_by(by_tcc) and built_with(by_tcc) == ["-O0"]
    monkeypatch.setenv(FAST_CC_ENV, "none")
    by_cc = compile_function(f, flags=OPTIMIZED, fast_flags=FAST_FLAGS, key="tcc", verbose=False)
    assert "tcc" not in built_by(by_cc) and built_with(by_cc) == ["-O0"]
    assert library_path(by_cc) != library_path(by_tcc)
    rng = np.random.default_rng(5)
    for _ in range(3):
        args = [rng.standard_normal(f.sparsity_in(i).shape) for i in range(f.n_in())]
        for a, b in zip(by_tcc(*args), by_cc(*args)):
            a, b = np.array(a), np.array(b)
            assert np.array_equal(a, b) and np.isfinite(a).all()
    monkeypatch.setenv(TIER_ENV, "tiered")
    monkeypatch.delenv(FAST_CC_ENV)
    compile_function(f, flags=OPTIMIZED, fast_flags=FAST_FLAGS, key="tcc-bg", verbose=False)
    assert wait_for_background_builds(cache) == [0]
    optimized = compile_function(f, flags=OPTIMIZED, fast_flags=FAST_FLAGS, key="tcc-bg",
                                 verbose=False)
    assert built_with(optimized) == ["-O1"] and "tcc" not in built_by(optimized)


def test_a_fast_compiler_that_is_missing_or_broken_is_a_clear_error(cache, tmp_path, monkeypatch):
    from rh5opt.codegen.compiler import FAST_CC_ENV

    f = small_function("fast_cc")
    monkeypatch.setenv(FAST_CC_ENV, str(tmp_path / "no-such-cc"))
    with pytest.raises(ValueError, match="RH5OPT_FAST_CC=.*no-such-cc.*was not found"):
        compile_function(f, flags=OPTIMIZED, fast_flags=FAST_FLAGS, verbose=False)
    broken = tmp_path / "broken-cc"
    broken.write_text("#!/bin/sh\necho 'broken-cc: cannot write libraries' >&2\nexit 3\n")
    broken.chmod(broken.stat().st_mode | stat.S_IXUSR)
    monkeypatch.setenv(FAST_CC_ENV, str(broken))
    with pytest.raises(ValueError, match="does not build a working shared library.*broken-cc: "
                                         "cannot write libraries"):
        compile_function(f, flags=OPTIMIZED, fast_flags=FAST_FLAGS, verbose=False)
    assert not list((cache / "codegen").glob("*.so"))  # nothing built, nothing half-built


_NOTE_CHECK = """
import sys, casadi
import rh5opt.codegen.compiler as compiler
if sys.argv[1] == "no-tcc":
    compiler.FAST_CANDIDATES = ()  # as on a machine without tcc
from rh5opt.codegen import compile_function
q = casadi.SX.sym("q", 2)
for name in ("first", "second"):
    compile_function(casadi.Function(name, [q], [casadi.sin(q)]), flags=("-O1",),
                     fast_flags=compiler.FAST_FLAGS, verbose=True)
"""


@pytest.mark.parametrize("setting", ["no-tcc", "no-tcc, none", "default"])
def test_the_compile_log_says_once_what_tcc_would_save_where_the_system_compiler_stands_in(
        cache, setting):
    """Without tcc (and $RH5OPT_FAST_CC unset) a verbose build says once per process that the
    first tier compiles with the system compiler and what tcc saves; nothing when the user
    chose the system compiler (none) or where tcc builds it."""
    import shutil
    import subprocess
    import sys

    from rh5opt.codegen.compiler import FAST_CC_ENV

    env = {**os.environ, TIER_ENV: "fast"}
    env.pop(FAST_CC_ENV, None)
    if "none" in setting:
        env[FAST_CC_ENV] = "none"
    run = subprocess.run([sys.executable, "-c", _NOTE_CHECK, setting.split(",")[0]], env=env,
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    notes = [line for line in run.stderr.splitlines() if "apt-get install tcc" in line]
    compiled = [line for line in run.stderr.splitlines() if line.startswith("rh5opt: compiled")]
    assert len(compiled) == 2, run.stderr
    if setting == "no-tcc":
        assert len(notes) == 1 and "the first tier compiles with the system compiler" in notes[0]
        assert all(line.endswith("(cc -O0)") for line in compiled), compiled
    else:
        assert notes == []
        if setting == "default" and shutil.which("tcc"):
            assert all(line.endswith("(tcc -O0)") for line in compiled), compiled
