"""New knot structures built by forked worker processes (rh5opt.knots.compiled,
``$RH5OPT_BUILD_WORKERS``), on the tiny biped at the fast tier (no background builds).

What is held: the workers build every structure (the libraries' sidecars name a process
other than this one) into the same C code and libraries as a build in this process, whose
evaluations agree to the bit; a worker killed after leaving a corrupt library and no record
is made up for in this process, which rebuilds the corrupt library (warning) and never
loads it.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import signal

import numpy as np
import pytest

from rh5opt.case.schema import load_case
from rh5opt.codegen import CacheRebuildWarning, library_path
from rh5opt.codegen.build import TIER_ENV, wait_for_background_builds
from rh5opt.codegen.cache import CACHE_DIR_ENV, file_sha256
from rh5opt.compiled import CompiledProblem
from rh5opt.knots import compiled as structure_cache
from rh5opt.peers.bench import seed_runtime

TINY = os.path.join(os.path.dirname(__file__), "data", "tiny-biped.toml")


def cold(tmp_path, monkeypatch, name: str, workers: int) -> CompiledProblem:
    cache = tmp_path / name
    seed_runtime(cache)
    monkeypatch.setenv(CACHE_DIR_ENV, str(cache))
    monkeypatch.setenv(TIER_ENV, "fast")
    monkeypatch.setenv(structure_cache.WORKERS_ENV, str(workers))
    return CompiledProblem(load_case(TINY).build(), verbose=False)


def sidecar(f) -> dict:
    return json.loads(library_path(f).with_suffix(".json").read_text())


def evaluate(ev: CompiledProblem):
    xs = [ev.problem.x0.copy() for _ in range(ev.problem.T + 1)]
    us = ev.problem.quasi_static_controls(xs)
    d = ev.calc_diff_all(xs, us)
    return [d.cost, *d.Lzz, *d.Fz]


@pytest.fixture(autouse=True)
def no_background(tmp_path):
    yield
    assert wait_for_background_builds(tmp_path) == []  # the fast tier starts none


def test_workers_build_the_same_libraries_as_this_process(tmp_path, monkeypatch):
    waits = []  # live worker processes whenever the work given to while_building ran

    def work():
        waits.append(len(multiprocessing.active_children()))

    with structure_cache.while_building(work):
        here = cold(tmp_path, monkeypatch, "here", workers=1)
    assert waits == []  # built in this process: no wait, the work is not done
    with structure_cache.while_building(work):
        forked = cold(tmp_path, monkeypatch, "forked", workers=2)
        CompiledProblem(load_case(TINY).build(), verbose=False)  # loaded: no second run
    assert waits == [2]  # once, while both workers were alive
    assert len(forked.groups) >= 3
    for a, b in zip(here.groups, forked.groups):
        for f, g in ((a.calc, b.calc), (a.diff, b.diff)):
            mine, theirs = sidecar(f), sidecar(g)
            assert mine["built_by_pid"] == os.getpid()
            assert theirs["built_by_pid"] != os.getpid()  # a worker compiled it
            assert mine["code_sha256"] == theirs["code_sha256"]
            assert mine["user_key"] == theirs["user_key"]
            assert theirs["flags"][0] == "-O0"
    for x, y in zip(evaluate(here), evaluate(forked)):
        np.testing.assert_array_equal(x, y)


def test_a_killed_worker_leaves_nothing_that_loads(tmp_path, monkeypatch):
    reference = evaluate(cold(tmp_path, monkeypatch, "reference", workers=1))
    parent, real = os.getpid(), structure_cache.compile_functions
    victims = []

    def compile_then_die(functions, **options):
        compiled = real(functions, **options)
        if os.getpid() != parent and functions[0].name().startswith("running"):
            # a worker: damage the derivative library it just built, then die before the
            # structure's record is written
            path = library_path(compiled[1])
            path.write_bytes(path.read_bytes()[:200])
            os.kill(os.getpid(), signal.SIGKILL)
        victims.append(functions[0].name())
        return compiled

    monkeypatch.setattr(structure_cache, "compile_functions", compile_then_die)
    with pytest.warns(CacheRebuildWarning, match="corrupt or stale"):
        ev = cold(tmp_path, monkeypatch, "killed", workers=2)
    assert victims  # the structures the dead pool left were built in this process
    for g in ev.groups:
        for f in (g.calc, g.diff):  # every library whole: none is the truncated one
            assert file_sha256(library_path(f)) == sidecar(f)["library_sha256"]
    for x, y in zip(reference, evaluate(ev)):
        np.testing.assert_array_equal(x, y)
