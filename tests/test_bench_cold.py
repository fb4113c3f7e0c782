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


def test_the_cold_table_keeps_a_long_case_name_apart_from_its_columns() -> None:
    """A case on another variant ("walk-dynamic (full)", 19 characters) ran into the
    structure column ("walk-dynamic (full)total"); the case column is as wide as the longest."""
    from rh5opt.peers.bench import COLD_STAGES, ColdBench, ColdStructure, format_cold_table

    structure = ColdStructure("running left", 38, 55780, {s: 1.0 for s in COLD_STAGES})
    rows = [ColdBench("walk-dynamic (full)", [structure], 3.5, None, {"a.so": "tcc -O0"}),
            ColdBench("W2", [structure], 2.0, 4.0, {"b.so": "tcc -O0"})]
    lines = format_cold_table(rows).splitlines()
    total = next(line for line in lines if line.startswith("walk-dynamic (full)") and "total" in line)
    assert total.split()[:3] == ["walk-dynamic", "(full)", "total"]
    columns = {line.index("running left") for line in lines if "running left" in line}
    assert len(columns) == 1 and lines[0].index("structure") in columns  # one column for all


def test_the_cold_bench_keeps_the_best_of_its_rounds() -> None:
    """The stages of the fastest build, the fastest command of any round; one case only."""
    import pytest

    from rh5opt.peers.bench import COLD_STAGES, ColdBench, ColdStructure, best_cold, format_cold_table

    def bench(case, build, command, seconds):
        return ColdBench(case, [ColdStructure("running left", 38, 55780,
                                              {s: seconds for s in COLD_STAGES})],
                         build, command, {"a.so": "tcc -O0"})

    best = best_cold([bench("W2", 6.1, 9.5, 2.0), bench("W2", 3.6, 12.0, 1.0),
                      bench("W2", 4.0, None, 1.5)])
    assert (best.build_s, best.command_s, best.rounds) == (3.6, 9.5, 3)
    assert best.structures[0].seconds[COLD_STAGES[0]] == 1.0  # the 3.6 s round's stages
    assert "best of 3 rounds" in format_cold_table([best])
    with pytest.raises(ValueError, match="one case"):
        best_cold([bench("W2", 1.0, None, 1.0), bench("J2", 1.0, None, 1.0)])
