"""Mutated case files never crash: a clear ``rh5opt: error:`` (exit 2) or a normal run.

Property test (hypothesis): take the valid ``tests/data/tiny-biped.toml``, apply one to
three mutations (a key dropped, renamed or added; a value replaced by one of another type,
NaN, ±inf, zero, a negative, a huge or a tiny number, a string, an array, a table; phases
reordered, duplicated or removed), write it back as TOML and run ``rh5opt solve FILE
--max-iter 0 --no-outputs`` in process with ``RH5OPT_NO_COMPILE=1`` (CasADi's interpreter:
nothing is compiled into the cache for the mutants). Every outcome must be

* exit 2 with exactly one ``rh5opt: error: ...`` line, no traceback and no Python-internal
  wording (``[Errno``, ``NoneType``, ``has no attribute``, ...), or
* exit 0/1 with a finished ``summary.json`` (status neither running nor error);

and a mutant must not hang: an alarm fails the example after ``HANG_S`` seconds.

Fast and reproducible: derandomized, ``MAX_EXAMPLES`` examples, no deadline (a slow
machine cannot make it flaky), no example database.
"""

from __future__ import annotations

import copy
import json
import math
import signal
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rh5opt.cli import main

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

DATA = Path(__file__).parent / "data"
BASE = tomllib.loads((DATA / "tiny-biped.toml").read_text())
BASE["robot"]["name"] = str(DATA / "tiny_biped.urdf")  # the mutant is written elsewhere
MAX_EXAMPLES = 40
HANG_S = 120
RAW = ("Traceback", "[Errno", "NoneType", "has no attribute", "unsupported operand",
       "not subscriptable", "is not iterable", "could not convert", "unhashable",
       "takes no keyword", "unexpected keyword", "object is not callable")


# ---------------------------------------------------------------------- a TOML writer
def toml_value(value) -> str:
    """``value`` as an inline TOML value (every table inline, so one writer serves all)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value).replace("\x7f", "\\u007f")  # JSON's escapes are TOML's
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {toml_value(v)}" for k, v in value.items()) + "}"
    raise TypeError(type(value))


def to_toml(data: dict) -> str:
    return "".join(f"{json.dumps(str(k))} = {toml_value(v)}\n" for k, v in data.items())


def test_the_writer_round_trips() -> None:
    odd = {**BASE, "x": [1, -2.5, "a\"b\n", True, {"k": [float("inf")]}]}
    assert tomllib.loads(to_toml(odd)) == odd


# ---------------------------------------------------------------------- mutations
def paths(node, prefix=()) -> list[tuple]:
    """Every key path of a parsed case (table keys and array indices)."""
    out = []
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else []
    for key, child in items:
        out.append((*prefix, key))
        out += paths(child, (*prefix, key))
    return out


def tables(node, prefix=()) -> list[tuple]:
    out = [prefix] if isinstance(node, dict) else []
    items = node.items() if isinstance(node, dict) else enumerate(node) if isinstance(node, list) else []
    for key, child in items:
        out += tables(child, (*prefix, key))
    return out


def parent_of(data, path):
    node = data
    for key in path[:-1]:
        node = node[key]
    return node


def resolve(data, path):
    node = data
    for key in path:
        node = node[key]
    return node


NUMBERS = st.sampled_from([0, -1, 1, 2, 3, 10**9, 2**62, -(2**62), 0.0, -0.0, -0.03, 1e-300,
                           1e300, -1e300, float("nan"), float("inf"), float("-inf"), 0.5])
SCALARS = st.one_of(NUMBERS, st.booleans(), st.integers(-(2**63), 2**63 - 1),
                    st.floats(allow_nan=True, allow_infinity=True),
                    st.sampled_from(["", "left", "right", "both", "auto", "rh5", "double",
                                     "impulse", "box-fddp", "none", "x.urdf", "ü"]),
                    st.text(max_size=6))
VALUES = st.one_of(SCALARS, st.lists(SCALARS, max_size=4),
                   st.dictionaries(st.sampled_from(["state", "kind", "knots", "x"]), SCALARS,
                                   max_size=2))
NAMES = st.sampled_from(["knots", "dt", "kind", "swing", "feet", "state", "name", "count",
                         "limits", "sequence", "costs", "gains", "mu", "extra", "Knots", "dt "])


@st.composite
def mutation(draw, data: dict) -> str:
    """Apply one random mutation to ``data`` in place; return what it did."""
    choice = draw(st.sampled_from(["drop", "rename", "value", "value", "add", "phases"]))
    if choice in ("drop", "rename", "value"):
        candidates = paths(data)
        if not candidates:
            return "nothing to mutate"
        path = draw(st.sampled_from(candidates))
        parent, key = parent_of(data, path), path[-1]
        if choice == "drop":
            del parent[key]
            return f"drop {path}"
        if choice == "rename" and isinstance(parent, dict):
            new = draw(st.sampled_from([f"{key}s", str(key)[:-1] or "k", str(key).upper(), f"_{key}"]))
            parent[new] = parent.pop(key)
            return f"rename {path} -> {new!r}"
        parent[key] = draw(VALUES)
        return f"set {path} = {parent[key]!r}"
    if choice == "add":
        table = draw(st.sampled_from(tables(data)))
        key, value = draw(NAMES), draw(VALUES)
        resolve(data, table)[key] = value
        return f"add {table}.{key} = {value!r}"
    phases = data.get("phases")
    if not isinstance(phases, list) or not phases:
        return "no phases"
    how = draw(st.sampled_from(["reorder", "duplicate", "remove"]))
    if how == "reorder":
        data["phases"] = draw(st.permutations(phases))
    elif how == "duplicate":
        i = draw(st.integers(0, len(phases) - 1))
        phases.insert(i, copy.deepcopy(phases[i]))
    else:
        del phases[draw(st.integers(0, len(phases) - 1))]
    return f"phases {how}"


@st.composite
def mutants(draw) -> tuple[dict, list[str]]:
    data = copy.deepcopy(BASE)
    done = [draw(mutation(data)) for _ in range(draw(st.integers(1, 3)))]
    return data, done


class Hang(Exception):
    pass


def _alarm(signum, frame):
    raise Hang(f"a mutant ran longer than {HANG_S} s")


@pytest.fixture
def no_compile(monkeypatch):
    monkeypatch.setenv("RH5OPT_NO_COMPILE", "1")


@settings(max_examples=MAX_EXAMPLES, derandomize=True, deadline=None, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(mutants())
def test_a_mutated_case_is_a_clear_error_or_a_normal_run(no_compile, tmp_path_factory, capsys,
                                                         mutant) -> None:
    data, done = mutant
    folder = tmp_path_factory.mktemp("mutant")
    case = folder / "mutant.toml"
    case.write_text(to_toml(data))
    out = folder / "out"
    previous = signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(HANG_S)
    try:
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # the interpreter fallback
            code = main(["solve", str(case), "--out", str(out), "--max-iter", "0",
                         "--no-outputs", "--quiet"])
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)
    captured = capsys.readouterr()
    what = f"mutations {done}: exit {code}\n{captured.err[-2000:]}"
    assert code in (0, 1, 2), what
    if code == 2:
        errors = [line for line in captured.err.splitlines() if line.startswith("rh5opt: error: ")]
        assert len(errors) == 1, what
        assert not any(raw in captured.err for raw in RAW), what
    else:
        summary = json.loads((out / "summary.json").read_text())
        assert summary["status"] not in ("running", "error", "interrupted"), what
        assert summary["converged"] is False or code == 0, what


# ---------------------------------------------------------------------- what it found
def test_a_baumgarte_position_gain_holds_each_sole_where_it_stands(no_compile) -> None:
    """Found by the property test: ``gains = [Kp, Kd]`` with Kp > 0 failed with "knot
    parameter 'left_ref' must be given"; the builder now gives each contact knot the sole's
    current placement as the reference (and the terminal knot, without dynamics, none)."""
    import warnings

    import numpy as np
    import pinocchio as pin

    from rh5opt.case.schema import parse_case
    from rh5opt.knots.context import placement_parameter
    from rh5opt.pipeline import solve_problem

    case = parse_case({**copy.deepcopy(BASE), "contacts": {"gains": [10.0, 40.0]}})
    robot = case.robot()
    problem = case.build(robot)
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, robot.q0)
    left = data.oMf[robot.model.getFrameId("left_sole")].translation
    assert np.array_equal(problem.knots[0].params["left_ref"], placement_parameter(np.eye(3), left))
    assert "right_ref" not in problem.knots[2].params  # right foot swinging
    assert not any(k.endswith("_ref") for k in problem.terminal.params)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        part = solve_problem(case, problem, max_iter=50, verbose=False)
    assert part.result.converged and part.max_gap < 1e-9
