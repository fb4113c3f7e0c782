"""`rh5opt bench --cold`: a case's knot functions built from an empty cache, by stage.

The tiny biped (tests/data/tiny-biped.toml) keeps the build short. The usual cache is warmed
with the case first (a hit where other tests built it), so a bench that read it instead of an
empty one would show no compilation at all; the bench must leave ``$RH5OPT_CACHE_DIR`` as it
was.
"""

from __future__ import annotations

import os

from rh5opt.case.schema import load_case
from rh5opt.cli import main
from rh5opt.codegen.cache import CACHE_DIR_ENV
from rh5opt.compiled import CompiledProblem
from rh5opt.peers.bench import COLD_STAGES

TINY = os.path.join(os.path.dirname(__file__), "data", "tiny-biped.toml")


def test_cold_bench_builds_every_structure_from_an_empty_cache(capsys, monkeypatch):
    """The stage times are checked as measured (a small function generates its C in a few
    milliseconds, which the table rounds to 0.00), the table as the CLI prints them."""
    from rh5opt.peers import bench

    CompiledProblem(load_case(TINY).build(), verbose=False)  # the usual cache holds the case
    before = os.environ.get(CACHE_DIR_ENV)
    measured = bench.bench_cold(TINY)
    assert os.environ.get(CACHE_DIR_ENV) == before
    assert len(measured.structures) >= 3  # running knots of two contact sets, impulse, terminal
    for s in measured.structures:
        assert s.knots >= 1 and s.instructions > 0
        assert set(s.seconds) == set(COLD_STAGES)
        assert all(s.seconds[stage] > 0 for stage in COLD_STAGES[:3]), s  # nothing from a cache
    monkeypatch.setattr(bench, "bench_cold", lambda case, **options: measured)
    assert main(["bench", TINY, "--cold"]) == 0
    out = capsys.readouterr().out.splitlines()
    head = out[0].split()
    assert head[:4] == ["case", "structure", "knots", "SX"]
    stage_columns = [head.index(stage) - 1 for stage in COLD_STAGES]  # "SX instr" is 2 words
    assert stage_columns == sorted(stage_columns)
    rows = [line.split() for line in out[1:] if line.startswith("tiny-biped")]
    structures = [r for r in rows if r[1] != "total"]
    assert len(structures) == len(measured.structures)
    (total,) = [r for r in rows if r[1] == "total"]
    assert int(total[2]) == sum(s.knots for s in measured.structures)
    import shutil

    fast = "tcc -O0" if shutil.which("tcc") else "cc -O0"  # the first tier's compiler named
    assert any(f"libraries built with: {fast}" in line for line in out), out
