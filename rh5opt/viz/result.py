"""A solved result as the visualizations take it: a Solution (or where to load it from) and its robot."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rh5opt.solution import Solution

SOLUTION_FILE = "solution.npz"


@dataclass(frozen=True)
class LoadedResult:
    """A solution, the directory it came from (None for an in-memory Solution) and its robot."""

    solution: Solution
    directory: Path | None
    robot: Any


def load_result(source: Solution | str | os.PathLike[str], robot: Any = None) -> LoadedResult:
    """A Solution, a result directory holding ``solution.npz``, or a solution file.

    The robot is rebuilt from the solution's ``robot_spec`` unless given.
    """
    if isinstance(source, Solution):
        solution, directory = source, None
    else:
        path = Path(source)
        if path.is_dir():
            directory, file = path, path / SOLUTION_FILE
            if not file.is_file():
                raise ValueError(f"{path} holds no {SOLUTION_FILE}: not a result directory (run `rh5opt solve` first)")
        elif path.is_file():
            directory, file = path.parent, path
        else:
            raise ValueError(f"no result directory or solution file at {path}")
        solution = Solution.load(file)
    if robot is None:
        from rh5opt.report import robot_of

        robot = robot_of(solution)
    from rh5opt.analysis import check_robot_matches

    check_robot_matches(solution, robot)
    return LoadedResult(solution, directory, robot)
