"""Editing a case by key path (``Case.set`` / ``Case.with_overrides``), as a study does."""

from __future__ import annotations

import pytest

from rh5opt.case.schema import CaseError, load_case, parse_key_path


def _flight_knots(problem) -> int:
    return sum(1 for k in problem.knots if k.kind == "running" and not k.contacts)


def test_key_paths_parse_into_keys_and_indices():
    assert parse_key_path("phases[1].costs.track") == ("phases", 1, "costs", "track")
    assert parse_key_path("robot.foot_size[0]") == ("robot", "foot_size", 0)
    assert parse_key_path("phases[3].com[0]") == ("phases", 3, "com", 0)
    for bad in ("", "phases[1", "phases.[1]", "a..b", "phases[x]"):
        with pytest.raises(CaseError, match="key path"):
            parse_key_path(bad)


def test_set_returns_a_new_validated_case_and_leaves_the_original():
    j1 = load_case("J1")
    edited = j1.set("phases[1].height", 0.30)
    assert edited.get("phases[1].height") == 0.30
    assert j1.get("phases[1].height") == 0.10 and j1.phases[1]["height"] == 0.10
    assert edited.name == j1.name and edited.source == j1.source
    # knots = "auto": the ballistic flight time 2·sqrt(2h/g) of the new height in knots of
    # dt, rounded; worked out by hand for g = 9.81 m/s², dt = 0.01 s (flight time / dt:
    # 9.03, 20.19, 28.56, 40.39, 49.46)
    assert j1.get("phases[1].dt") == 0.01
    by_hand = {0.01: 9, 0.05: 20, 0.10: 29, 0.20: 40, 0.30: 49}
    assert {h: _flight_knots(j1.set("phases[1].height", h).build()) for h in by_hand} == by_hand


def test_every_table_of_a_case_file_is_reachable():
    j2 = load_case("J2")
    edited = j2.with_overrides({
        "robot.foot_size[0]": 0.25, "contacts.mu": 0.5, "costs.ctrl": 0.2,
        "solver.max_iter": 7, "sequence.count": 2, "phases[0].knots": 10,
        "phases[1].costs.track": 1e5, "phases[3].com[0]": 0.2, "phases[1].length": 0.2,
        "title": "edited",
    })
    assert edited.robot_spec["foot_size"] == (0.25, 0.08)
    assert edited.contacts.mu == 0.5
    assert edited.costs.weights["ctrl"] == 0.2
    assert edited.solver.max_iter == 7 and edited.count == 2
    assert edited.phases[0]["knots"] == 10
    assert edited.phases[1]["costs"] == {"track": 1e5}   # created: the phase had none
    assert edited.phases[3]["com"] == [0.2, 0.0, 0.0]
    assert edited.title == "edited"
    problem = edited.build()
    assert problem.T == 10 + 29 + 1 + 25 - 1   # the last recovery knot is the terminal one
    assert j2.solver.max_iter == 500 and j2.phases[1].get("costs") is None


def test_unknown_keys_list_the_valid_ones_where_they_are():
    j1 = load_case("J1")
    with pytest.raises(CaseError, match=r"unknown key 'phases\[1\].heigth'.*did you mean "
                                        r"'phases\[1\].height'.*'phases\[1\].length'"):
        j1.set("phases[1].heigth", 0.1)
    with pytest.raises(CaseError, match=r"'solver.maxiter'.*'solver.max_iter'.*'solver.th_stop'"):
        j1.set("solver.maxiter", 10)
    with pytest.raises(CaseError, match=r"'phases\[2\].feet'"):   # an impulse phase's keys
        j1.set("phases[2].height", 0.1)
    with pytest.raises(CaseError, match=r"unknown key 'colour' of the case.*'phases'"):
        j1.set("colour", "red")
    with pytest.raises(CaseError, match=r"phases\[7\] is out of range: phases has 4 entries"):
        j1.set("phases[7].height", 0.1)


def test_wrong_types_and_values_are_named():
    j1 = load_case("J1")
    with pytest.raises(CaseError, match=r"phases\[1\].height must be a number.*not the string 'high'"):
        j1.set("phases[1].height", "high")
    with pytest.raises(CaseError, match=r"phases\[1\].height must be a number in \[0, 5\] m, not -0.1"):
        j1.set("phases[1].height", -0.1)
    with pytest.raises(CaseError, match=r"phases\[1\].height must be > 0 with knots = \"auto\""):
        j1.set("phases[1].height", 0.0)     # "auto" knots need a positive height
    with pytest.raises(CaseError, match=r"phases\[0\].knots must be an integer in \[1, 1e\+09\], not 4.5"):
        j1.set("phases[0].knots", 4.5)
    with pytest.raises(CaseError, match=r"\[solver\].max_iter must be an integer"):
        j1.set("solver.max_iter", 2.5)
    with pytest.raises(CaseError, match=r"unknown solver 'ddp'"):
        j1.set("solver.name", "ddp")
    # a flight's knots may be "auto" or a count
    assert _flight_knots(j1.set("phases[1].knots", 12).build()) == 12
