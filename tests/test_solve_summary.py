"""What summary.json says about times, stages and the stopping quantity.

The time accounting is checked with delays planted in the pieces (a sleep of known length
in the solver's construction and in the post-solve evaluation): each must show up under
its name and in solve_time_s. These are lower bounds of a sleep, not speed assertions.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from rh5opt.cli import main

SHORT = Path(__file__).parent / "data" / "walk-short.toml"
DELAY = 0.3


def test_solve_time_counts_solver_construction_and_the_evaluation(tmp_path: Path, monkeypatch,
                                                                   capsys) -> None:
    import rh5opt.pipeline as solve
    from rh5opt.compiled import CompiledProblem

    make_solver, evaluate_all = solve._solver, CompiledProblem.evaluate_all

    def slow_solver(*args, **kwargs):
        time.sleep(DELAY)
        return make_solver(*args, **kwargs)

    def slow_evaluation(self, xs, us):
        time.sleep(DELAY)
        return evaluate_all(self, xs, us)

    monkeypatch.setattr(solve, "_solver", slow_solver)
    monkeypatch.setattr(CompiledProblem, "evaluate_all", slow_evaluation)
    assert main(["solve", str(SHORT), "--out", str(tmp_path), "--quiet", "--no-outputs"]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    times = summary["times_s"]
    assert times["solver_setup"] >= DELAY and times["evaluation"] >= DELAY
    assert summary["solve_time_s"] == pytest.approx(
        times["solver_setup"] + times["iterations"] + times["evaluation"], rel=1e-12)
    assert summary["solve_time_s"] >= 2 * DELAY
    assert summary["build_time_s"] == times["build"] > 0
    assert summary["wall_time_s"] >= summary["solve_time_s"] + summary["build_time_s"]
    [stage] = summary["stages"]
    assert stage["solver"] == "box-fddp" and stage["iterations"] == summary["iterations"] > 0
    assert stage["time_s"] == pytest.approx(summary["solve_time_s"], rel=1e-12)
    assert summary["stop"] == stage["stop"] < 1e-7
    assert summary["stop_quantity"].startswith("|d1 + d2/2|")
    assert f"solve {summary['solve_time_s']:.2f} s" in capsys.readouterr().out


def test_ipopt_warm_started_by_fddp_reports_both_stages(tmp_path: Path, capsys) -> None:
    assert main(["solve", str(SHORT), "--out", str(tmp_path), "--quiet", "--solver", "ipopt",
                 "--warm-start-fddp", "--no-outputs"]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    fddp, ipopt = summary["stages"]
    assert fddp["solver"] == "box-fddp" and fddp["converged"] and fddp["iterations"] > 0
    assert ipopt["solver"] == "ipopt" and ipopt["converged"]
    assert summary["iterations"] == ipopt["iterations"]
    assert summary["solve_time_s"] == pytest.approx(fddp["time_s"] + ipopt["time_s"], rel=1e-12)
    assert fddp["time_s"] > 0 and fddp["times_s"]["solver_setup"] > 0
    assert summary["build_time_s"] == pytest.approx(
        fddp["times_s"]["build"] + ipopt["times_s"]["build"], rel=1e-12)
    # "stop" is Ipopt's own stopping quantity, not the constraint violation renamed
    assert summary["stop_quantity"].startswith("inf_du")
    assert summary["stop"] == ipopt["stop"] != summary["max_constraint_violation"]
    assert 0 <= summary["stop"] < 1e-6
    out = capsys.readouterr().out
    assert f"after {fddp['iterations']} box-fddp + {ipopt['iterations']} ipopt iterations" in out


def test_a_first_run_counts_building_the_native_runtime_as_build_time(tmp_path: Path) -> None:
    """On a machine's first run the native runtime library is compiled (seconds): that is
    build time, not solver setup. A cache holding this case's knot functions but no runtime
    library makes the subprocess's run such a first run; the library's own record says how
    long its compilation took, which must be inside ``build`` and not in ``solver_setup``
    (whose own work is milliseconds)."""
    import os
    import shutil
    import subprocess
    import sys

    from rh5opt.codegen import CACHE_DIR_ENV
    from rh5opt.codegen.cache import cache_dir

    # this process compiles SHORT's knot functions into the usual cache (if not there yet)
    assert main(["solve", str(SHORT), "--out", str(tmp_path / "warm"), "--quiet",
                 "--no-outputs"]) == 0
    cache = tmp_path / "cache"
    for part in ("codegen", "structures"):
        # the session's cache is live (earlier tests' background builds install libraries
        # through temporary .part files that vanish mid-copy): leave those out
        shutil.copytree(cache_dir() / part, cache / part,
                        ignore=shutil.ignore_patterns("*.part"))
    env = {**os.environ, CACHE_DIR_ENV: str(cache)}
    out = tmp_path / "first"
    subprocess.run([sys.executable, "-m", "rh5opt.cli", "solve", str(SHORT), "--out", str(out),
                    "--quiet", "--no-outputs"], env=env, check=True)
    [record] = list((cache / "runtime").glob("*.json"))
    compiled = json.loads(record.read_text())["build_seconds"]
    times = json.loads((out / "summary.json").read_text())["times_s"]
    assert compiled > 0
    assert times["build"] >= compiled
    assert times["solver_setup"] < compiled
