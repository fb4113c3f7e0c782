"""`rh5opt bench` on a case file: rh5opt, Crocoddyl as shipped and corrected, one table.

The tiny biped (tests/data/tiny-biped.toml: a step and its impulse) keeps the build short;
what is checked is the table: every solver's row, iterations counted the same way (the
corrected peer, whose iterates are rh5opt's, shows rh5opt's count), the note saying how they
are counted, and bad input as a usage error before any solve.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys

import pytest

pytest.importorskip("crocoddyl")

from rh5opt.cli import main  # noqa: E402

TINY = os.path.join(os.path.dirname(__file__), "data", "tiny-biped.toml")


def _row(text: str, solver: str) -> list[str]:
    line = next(line for line in text.splitlines() if re.search(rf"\b{solver}\b", line)
                and not line.startswith("("))
    return line.split()


def test_bench_of_a_case_file_shows_both_peers_with_iterations_counted_alike(capsys):
    assert main(["bench", TINY, "--repeats", "1"]) == 0
    out = capsys.readouterr().out
    ours = _row(out, "rh5opt")
    shipped, corrected = _row(out, "shipped"), _row(out, "corrected")
    head = out.splitlines()[0].split()
    assert head[:3] == ["case", "solver", "nv"]
    # rh5opt row: case solver nv knots thr iters cost time build
    assert ours[:2] == ["tiny-biped", "rh5opt"] and ours[4] == "1"
    iterations = int(ours[5])
    # peer rows: crocoddyl <evaluation> thr iters cost Δcost Δiterates time ratio
    assert corrected[:2] == ["crocoddyl", "corrected"]
    assert int(corrected[3]) == iterations
    assert float(corrected[6]) < 1e-8                 # same iterates
    assert shipped[:2] == ["crocoddyl", "shipped"] and int(shipped[3]) >= 1
    assert "completed iterations, counted the same way" in out
    assert "solver.iter + 1" in out


@pytest.mark.parametrize("args, message", [
    (["--variant", "nosuch"], "variant"),
    (["--threads", "3"], "--threads"),
    (["--peer", "patched"], "--peer"),
])
def test_bench_bad_input_is_a_usage_error(capsys, args, message):
    assert main(["bench", TINY, *args]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rh5opt: error:") and message in err


def test_bench_at_two_threads_says_which_peer_ran_on_one():
    # a fresh process: once a Python action model exists in a process, Crocoddyl runs every
    # later problem on one thread (and says so), which the column would then show
    proc = subprocess.run([sys.executable, "-c", "import sys; from rh5opt.cli import main; "
                           "sys.exit(main(sys.argv[1:]))", "bench", TINY, "--repeats", "1",
                           "--threads", "2"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    assert _row(out, "rh5opt")[4] == "2"
    assert _row(out, "shipped")[2] == "2"
    assert _row(out, "corrected")[2] == "1"   # the Python impulse wrapper cannot be cloned
    assert "cannot be cloned" in out
