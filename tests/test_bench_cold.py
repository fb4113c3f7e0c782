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


def test_cold_bench_builds_every_structure_from_an_empty_cache(capsys):
    CompiledProblem(load_case(TINY).build(), verbose=False)  # the usual cache holds the case
    before = os.environ.get(CACHE_DIR_ENV)
    assert main(["bench", TINY, "--cold"]) == 0
    out = capsys.readouterr().out.splitlines()
    head = out[0].split()
    assert head[:4] == ["case", "structure", "knots", "SX"]
    stage_columns = [head.index(stage) - 1 for stage in COLD_STAGES]  # "SX instr" is 2 words
    rows = [line.split() for line in out[1:] if line.startswith("tiny-biped")]
    structures = [r for r in rows if r[1] != "total"]
    assert len(structures) >= 3  # running knots of two contact sets, impulse, terminal
    for r in structures:
        # label words vary ("running left+right"), so index the numbers from the right
        numbers = [float(v) for v in r[-(2 + len(COLD_STAGES)):]]
        knots, instructions, seconds = int(numbers[0]), numbers[1], numbers[2:]
        assert knots >= 1 and instructions > 0
        assert all(s >= 0 for s in seconds)
        symbolic, codegen, compile_s, _ = seconds
        assert symbolic > 0 and codegen > 0 and compile_s > 0, r  # nothing came from a cache
    (total,) = [r for r in rows if r[1] == "total"]
    assert int(total[2]) == sum(int(r[-(2 + len(COLD_STAGES))]) for r in structures)
    assert any("libraries built with: -O" in line for line in out)
    assert stage_columns == sorted(stage_columns)
    assert os.environ.get(CACHE_DIR_ENV) == before
