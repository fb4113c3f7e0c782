"""Shared by the native-runtime tests: the runtime must build where a compiler exists (a
broken kernel fails the tests, it does not skip them), and the shortened W2 problem
(tests/data/walk-short.toml) with effort bounds and without bounds."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from rh5opt.case.schema import load_case
from rh5opt.compiled import CompiledProblem
from rh5opt.runtime.library import load_library

SHORT = Path(__file__).parent / "data" / "walk-short.toml"


@pytest.fixture(autouse=True, scope="module")
def _runtime_builds():
    """Fail (not skip) every test of the importing module if the runtime does not build."""
    load_library()


def short_walk_evaluator(control_bounds: str) -> CompiledProblem:
    case = load_case(SHORT)
    case = dataclasses.replace(case, solver=dataclasses.replace(case.solver,
                                                                control_bounds=control_bounds))
    return CompiledProblem(case.build(), verbose=False)


@pytest.fixture(scope="module")
def effort() -> CompiledProblem:
    return short_walk_evaluator("effort")


@pytest.fixture(scope="module")
def unbounded() -> CompiledProblem:
    return short_walk_evaluator("none")
