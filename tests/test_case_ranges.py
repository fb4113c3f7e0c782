"""Every numeric case key has a range (rh5opt.case.schema.RANGES), checked in the one schema.

A value that means no motion — a swing apex a metre under the floor, a zero time step, a
friction coefficient of 100 — is refused with the key as written and the range, by a case
file, a key-path edit and the CLI alike; the range table covers every numeric value the
shipped cases hold (so a new key cannot slip in unchecked).
"""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from rh5opt.case.schema import RANGES, CaseError, key_range, load_case, shipped_cases
from rh5opt.cli import main

SHORT = Path(__file__).parent / "data" / "walk-short.toml"


def _numeric_leaves(value, path: str):
    """(schema path, value) of every number in a case's data (phases by kind)."""
    if isinstance(value, bool) or isinstance(value, str):
        return
    if isinstance(value, (int, float)):
        yield path, value
    elif isinstance(value, list):
        for v in value:
            yield from _numeric_leaves(v, f"{path}[]")
    elif isinstance(value, dict):
        for k, v in value.items():
            yield from _numeric_leaves(v, f"{path}.{k}" if path else k)


def _schema_leaves(data: dict, phases: list):
    """Every number of the case's tables and of its phases (those a [gait] expands into too)."""
    for key, table in data.items():
        if key in ("phases", "expected"):
            continue
        if key == "mpc" and "plan" in table:
            # [mpc].plan's values are edits of other keys, in those keys' ranges (the plan's
            # case is parsed as a whole: tests/test_mpc_case_plan.py)
            yield from _numeric_leaves({k: v for k, v in table.items() if k != "plan"}, key)
            for path, value in table["plan"].items():
                if isinstance(value, (int, float)) and not isinstance(value, bool) \
                        and not path.startswith("phases"):
                    yield path, value
            continue
        yield from _numeric_leaves(table, key)
    for phase in phases:
        yield from ((p.replace("phases.", f"phases.{phase['kind']}.", 1), v)
                    for p, v in _numeric_leaves({k: v for k, v in phase.items() if k != "kind"},
                                                "phases"))


def test_every_numeric_value_of_the_shipped_cases_has_a_range():
    names = [str(p) for p in shipped_cases().values()] + [str(SHORT)]
    seen = 0
    for name in names:
        case = load_case(name)
        for path, value in _schema_leaves(case.data, case.phases):
            allowed = key_range(path)   # KeyError: a numeric key without a range
            assert allowed.holds(value), (name, path, value)
            seen += 1
    assert seen > 100


@pytest.mark.parametrize("key,bad", [
    ("phases[1].height", -1.0),          # the swing target a metre under the floor
    ("phases[1].height", 3.0),
    ("phases[1].length", 5.0),
    ("phases[1].yaw", 4.0),
    ("phases[0].dt", 0.0),
    ("phases[0].dt", 2.0),
    ("phases[0].knots", 0),
    ("phases[0].knots", 2.5),
    ("phases[0].com", [0.0, 0.0, 50.0]),
    ("contacts.mu", 0.0),
    ("contacts.mu", 100.0),
    ("contacts.restitution", 1.5),
    ("costs.state", -1.0),
    ("costs.state", math.inf),
    ("robot.foot_size[0]", 0.0),
    ("solver.th_stop", 0.0),
    ("solver.max_iter", -1),
    ("solver.init_reg", 1e12),
])
def test_a_value_out_of_range_is_refused_naming_key_and_range(key, bad):
    case = load_case(SHORT)
    with pytest.raises(CaseError) as err:
        case.set(key, bad)
    message = str(err.value)
    leaf = key.rsplit(".", 1)[-1].split("[")[0]
    shown = bad[-1] if isinstance(bad, list) else bad
    assert leaf in message and repr(shown) in message and " in " in message, message


def test_the_range_bounds_themselves_are_accepted():
    case = load_case(SHORT)
    assert case.set("phases[1].height", 0.0).get("phases[1].height") == 0.0
    assert case.set("phases[1].height", RANGES["phases.step.height"].maximum)
    assert case.set("contacts.restitution", 1.0)


def test_the_cli_refuses_a_swing_under_the_floor_and_writes_nothing(tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["solve", str(SHORT), "--set", "phases[1].height=-1", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "phases[1].height must be a number in [0, 2] m, not -1" in err, err
    assert not out.exists()
