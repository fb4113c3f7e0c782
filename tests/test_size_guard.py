"""The size guard (rh5opt.case.size): estimates before building, refusals with figures.

Oracles: the problems the builder makes (knot and structure counts, exact), the
instruction counts of the generated functions (within the stated 10 % for running knots).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from rh5opt.case.schema import load_case, parse_case, shipped_cases
from rh5opt.cli import main
from rh5opt.case.size import SizeLimits, check_case_size, structure_instructions

SHORT = Path(__file__).parent / "data" / "walk-short.toml"


@pytest.mark.parametrize("name", sorted(shipped_cases()))
def test_knots_and_structures_are_those_the_builder_makes(name: str) -> None:
    case = load_case(name)
    robot = case.robot()
    estimate = check_case_size(case, robot)  # every shipped case passes the defaults
    problem = case.build(robot)
    assert estimate.knots_per_problem == problem.T + 1
    assert estimate.knots == case.count * (problem.T + 1)
    assert estimate.structures == len(problem.structures())
    assert estimate.compile_seconds < 5 * 60 and estimate.memory_bytes < 1e9


def test_instruction_estimate_of_w2_running_knots_is_within_ten_percent() -> None:
    problem = load_case("W2").build()
    for s in problem.structures():
        if s.kind != "running":
            continue
        F = s.functions()
        actual = F.calc.n_instructions() + F.diff.n_instructions()
        contacts = len(s.dynamics.contacts)
        estimate = structure_instructions("running", problem.robot.nv, contacts, len(s.costs))
        assert abs(estimate - actual) <= 0.10 * actual, (contacts, [c.name for c in s.costs])


def _short(**changes) -> dict:
    import tomllib

    data = tomllib.loads(SHORT.read_text())
    data.update(changes)
    return data


def test_a_hundred_million_knots_are_refused_with_the_figures(tmp_path: Path, capsys) -> None:
    text = SHORT.read_text().replace("knots = 4\n", "knots = 100000000\n", 1)
    (tmp_path / "big.toml").write_text(text)
    out = tmp_path / "out"
    assert main(["solve", str(tmp_path / "big.toml"), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rh5opt: error: case 'walk-short' is too large: 100,000,017 knots "
                          "(1 problem(s) of 100,000,017), 4 knot structures")
    assert "GB of memory exceeds the maximum of" in err and "--max-memory-gb" in err
    assert not out.exists()


def test_raising_the_limit_by_api_case_and_flag(tmp_path: Path) -> None:
    big = _short(phases=[{"kind": "double", "knots": 2_000_000, "dt": 0.03}])
    case = parse_case(big)
    robot = case.robot()
    with pytest.raises(ValueError, match="too large.*2,000,000 knots.*memory_gb"):
        check_case_size(case, robot)
    assert check_case_size(case, robot, SizeLimits(memory_gb=1e4)).knots == 2_000_000
    assert check_case_size(parse_case({**big, "limits": {"memory_gb": 1e4}}), robot).knots == 2_000_000
    with pytest.raises(ValueError, match=r"\[limits\].memory_gb must be a number in \(0, 1e\+06\], not -1"):
        parse_case({**big, "limits": {"memory_gb": -1}})
    with pytest.raises(ValueError, match="size limit memory_gb must be a positive number"):
        SizeLimits(memory_gb=float("nan"))


def test_many_distinct_structures_are_refused_for_their_compile_time(tmp_path: Path, capsys) -> None:
    phases = [{"kind": "double", "knots": 2, "dt": 0.01 + 1e-4 * i} for i in range(1000)]
    (tmp_path / "many.toml").write_text(
        'name = "many"\n[robot]\nname = "rh5"\nvariant = "fixed-arms"\n[costs]\nstate = 1.0\n'
        + "".join(f"[[phases]]\nkind = \"double\"\nknots = 2\ndt = {p['dt']!r}\n" for p in phases))
    assert main(["solve", str(tmp_path / "many.toml"), "--out", str(tmp_path / "o"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "1001 knot structures" in err and "min of compiling on a cold cache exceeds the maximum " \
        "of 60.0 min (raise it with --max-compile-minutes" in err
    assert main(["solve", str(tmp_path / "many.toml"), "--quiet", "--max-compile-minutes", "-5"]) == 2
    assert "size limit compile_minutes must be a positive number, not -5.0" in capsys.readouterr().err


def test_the_estimate_is_in_the_summary(tmp_path: Path) -> None:
    assert main(["solve", str(SHORT), "--out", str(tmp_path), "--quiet", "--max-iter", "0",
                 "--no-outputs"]) == 1
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["stop"] is None  # no iteration, no stopping quantity (JSON has no NaN)
    problem = load_case(SHORT).build()  # what the builder makes: the measured oracle
    assert (problem.robot.nv, problem.robot.nu) == (21, 15)
    estimate = summary["estimate"]
    assert estimate["knots"] == estimate["knots_per_problem"] == summary["knots"] == problem.T + 1 == 21
    assert estimate["problems"] == 1
    assert estimate["structures"] == len(problem.structures()) == 4
    # By hand, the module docstring's rule nv² (k_kind + 13 contacts + 5 terms), nv² = 441:
    # double support 441 (92 + 26 + 5·5) = 63 063 (terms state, ctrl, limits, friction, cop),
    # the step 441 (92 + 13 + 5·6) = 59 535 (and track), the impulse 441 (55 + 13 + 5·2) =
    # 34 398 (impulse_state, land), the terminal (of the last, double, phase) 441 (15 + 26 +
    # 5·5) = 29 106; the second double phase shares the first's structure.
    assert estimate["instructions"] == 63063 + 59535 + 34398 + 29106 == 186102
    # 0.25 GB + 120 B per instruction + 120 B (2 nv + nu)² = 120 B · 57² per knot
    assert estimate["memory_gb"] == round((0.25e9 + 120 * 186102 + 120 * 57 ** 2 * 21) / 1e9, 3) == 0.281
    # 0.25 ms per instruction + 0.5 s per function (two per structure), over the cores
    # (at most two per structure)
    cores = min(os.cpu_count() or 1, 2 * 4)
    assert estimate["compile_minutes_cold"] == round((2.5e-4 * 186102 + 0.5 * 8) / cores / 60, 2)
