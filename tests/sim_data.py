"""Shared inputs of the simulation tests: a short walk solved once per test session.

``tests/data/walk-short.toml`` (W2's first step shortened to 0.10 m, 0.63 s, RH5
``fixed-arms``) is solved by box-FDDP into a temporary result directory with its 1 kHz
trajectory file, as ``rh5opt solve`` writes it (figures and analysis are skipped).
"""

from __future__ import annotations

import functools
import tempfile
from pathlib import Path

DATA = Path(__file__).resolve().parent / "data"
WALK_SHORT = DATA / "walk-short.toml"


@functools.lru_cache(maxsize=1)
def walk_short_dir() -> Path:
    from rh5opt.results.trajectory import export_trajectory
    from rh5opt.report import robot_of
    from rh5opt.results.solution import Solution
    from rh5opt.pipeline import solve_case

    out = Path(tempfile.mkdtemp(prefix="rh5opt-walk-short-"))
    summary = solve_case(WALK_SHORT, out, verbose=False, outputs=False)
    assert summary["converged"], summary
    solution = Solution.load(out / "solution.npz")
    export_trajectory(solution, robot_of(solution), out)
    return out


@functools.lru_cache(maxsize=1)
def fixed_arms_robot():
    from rh5opt.robot import load_robot

    return load_robot("rh5", variant="fixed-arms")
