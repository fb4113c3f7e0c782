"""The general phase (any contacts by name), impulses at any subset, and gait generators.

Oracles: the biped shorthand (a shortened W2 written both ways must give the same knots,
bit for bit), Crocoddyl's quadruped example's sequence of phases (tests/test_quadruped_parity.py
compares the problems themselves), and hand-computed swing references and CoM targets.
Nothing here compiles: problems are built, not solved.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rh5opt.case.schema import CaseError, load_case, parse_case
from rh5opt.gaits import expand_gait

DATA = Path(__file__).parent / "data"
SHORT = DATA / "walk-short.toml"


def fingerprint(problem):
    """Everything a knot is made of: structure identity and description, its parameters."""
    ids = {}
    out = []
    for k in problem.all_knots:
        s = k.structure
        ids.setdefault(id(s), len(ids))
        costs = [(c.name, c.weight, type(c.residual).__name__, type(c.activation).__name__)
                 for c in s.costs]
        contacts = [(c.name, c.frame, c.dim, c.gains) for c in s.dynamics.contacts]
        params = {n: np.asarray(v, dtype=float).tobytes() for n, v in k.params.items()}
        out.append((ids[id(s)], s.kind, s.dt, costs, contacts, params, k.time, k.contacts,
                    sorted(k.headings.items())))
    return out


def test_the_biped_shorthand_and_the_general_form_build_the_same_knots():
    case = load_case(SHORT)
    data = dict(case.data)
    data["phases"] = [
        {"kind": "general", "contacts": ["left", "right"], "knots": 4, "dt": 0.03},
        {"kind": "general", "contacts": ["left"], "knots": 12, "dt": 0.03,
         "swing": {"right": {"length": 0.10, "height": 0.03}}},
        {"kind": "impulse", "contacts": ["right"]},
        {"kind": "general", "contacts": ["left", "right"], "knots": 4, "dt": 0.03},
    ]
    general = parse_case(data, case.source).build()
    shorthand = case.build()
    assert fingerprint(general) == fingerprint(shorthand)


def tiny_points(phases, **costs):
    data = {"name": "points", "robot": {"name": str(DATA / "tiny_biped.urdf"), "contacts": [
        {"name": "l", "frame": "left_sole"}, {"name": "r", "frame": "right_sole", "mu": 0.4}]},
        "costs": {"state": 10.0, "ctrl": 0.1, "friction": 10.0, "track": 1e3, "com": 1e2,
                  "land": 1e3, **costs}, "phases": phases}
    return parse_case(data).build()


def test_point_contacts_swing_and_touch_down_by_name():
    problem = tiny_points([
        {"kind": "general", "contacts": ["l"], "knots": 4, "dt": 0.02,
         "swing": {"r": {"target": [0.04, 0.01, 0.0], "height": 0.02}},
         "com_shift": [0.02, 0.0, 0.0]},
        {"kind": "impulse", "contacts": ["r"], "land": "swing_end"},
        {"kind": "general", "contacts": ["l", "r"], "knots": 2, "dt": 0.02},
    ])
    swing = [k for k in problem.knots if k.phase == "phases[0]"]
    s = swing[0].structure
    assert [c.dim for c in s.dynamics.contacts] == [3]
    names = [c.name for c in s.costs]
    assert "friction_l" in names and "track_r" in names and "cop_l" not in names
    friction = next(c.residual for c in s.costs if c.name == "friction_l")
    assert friction.mu == 0.7 and not friction.yaw_parameter  # the case's mu, world axes
    r0 = problem.robot.model.createData()
    import pinocchio as pin

    pin.framesForwardKinematics(problem.robot.model, r0, problem.robot.q0)
    p0 = r0.oMf[problem.robot.model.getFrameId("right_sole")].translation
    apex = [0.0, 0.01, 0.02, 0.01]  # the triangle of swing_reference, n = 4
    for k, knot in enumerate(swing):
        expected = p0 + np.array([0.04, 0.01, 0.0]) * (k + 1) / 4 + np.array([0, 0, apex[k]])
        np.testing.assert_allclose(knot.params["track_r.ref"], expected, rtol=0, atol=1e-15)
        np.testing.assert_allclose(knot.params["com.ref"] - swing[0].params["com.ref"],
                                   [0.02 * k / 4, 0, 0], rtol=0, atol=1e-15)
    impulse = next(k for k in problem.knots if k.kind == "impulse")
    np.testing.assert_array_equal(impulse.params["land_r.ref"], swing[-1].params["track_r.ref"])
    final = problem.knots[-1].structure
    r_cone = next(c.residual for c in final.costs if c.name == "friction_r")
    assert r_cone.mu == 0.4  # the contact's own friction coefficient


def test_flights_and_the_contact_rules():
    problem = tiny_points([
        {"kind": "general", "contacts": [], "flight": True, "knots": 3, "dt": 0.02,
         "swing": {"l": {"length": 0.05}, "r": {"length": 0.05}}},
        {"kind": "impulse", "contacts": ["l", "r"]},
        {"kind": "general", "contacts": ["l", "r"], "knots": 2, "dt": 0.02},
    ])
    assert [k.contacts for k in problem.knots[:3]] == [()] * 3
    with pytest.raises(CaseError, match="phase 'phases\\[1\\]': swing.r: the contact is not "
                                        "in contact before this phase"):
        tiny_points([{"kind": "general", "contacts": ["l"], "knots": 2, "dt": 0.02,
                      "swing": {"r": {"length": 0.05}}},
                     {"kind": "general", "contacts": ["l"], "knots": 2, "dt": 0.02,
                      "swing": {"r": {"length": 0.05}}}])
    with pytest.raises(CaseError, match="phases\\[0\\].flight = true, but"):
        tiny_points([{"kind": "general", "contacts": ["l"], "flight": True, "knots": 2,
                      "dt": 0.02}])
    with pytest.raises(CaseError, match="give feet .* or contacts"):
        tiny_points([{"kind": "impulse", "contacts": ["l"], "feet": ["left"]}])
    with pytest.raises(CaseError, match="biped phase kinds .* need the surface contacts"):
        tiny_points([{"kind": "double", "knots": 2, "dt": 0.02}])


def test_a_trot_expands_as_crocoddyls_example_sequences_it():
    feet = ["LF", "RF", "LH", "RH"]
    gait = {"kind": "trot", "feet": feet, "step_length": 0.2, "step_height": 0.1, "dt": 0.01,
            "step_knots": 5, "support_knots": 2}
    phases = expand_gait(gait, "any")
    assert [p["kind"] for p in phases] == ["general", "general", "impulse"] * 2 + ["general"]
    steps = [p for p in phases if p.get("swing")]
    assert [sorted(p["swing"]) for p in steps] == [["LH", "RF"], ["LF", "RH"]]
    assert [p["contacts"] for p in steps] == [["LF", "RH"], ["RF", "LH"]]
    assert [p["swing"]["RF"]["length"] for p in steps[:1]] == [0.1]  # the first a half step
    assert [p["com_shift"][0] for p in steps] == [0.05, 0.1]  # half the feet swing
    assert steps[0]["com_start"] == "contacts" and "com_start" not in steps[1]
    assert phases[0]["costs"] == {"com": 0.0} and phases[-1]["knots"] == 1
    assert [p["land"] for p in phases if p["kind"] == "impulse"] == ["swing_end"] * 2
    two = expand_gait({**gait, "cycles": 2, "first_step": "full"}, "any")
    assert len(two) == 2 * (len(phases) - 1) + 1
    assert all(p["swing"][f]["length"] == 0.2 for p in two if p.get("swing") for f in p["swing"])


def test_a_gait_case_can_be_edited_and_extended():
    case = load_case("anymal-trot")
    assert case.robot_spec["name"] == "anymal"
    assert len(case.phases) == 7
    edited = case.with_overrides({"gait.step_knots": 3, "gait.support_knots": 1})
    assert [p.get("knots") for p in edited.phases] == [1, 3, None, 1, 3, None, 1]
    data = dict(case.data)
    data["phases"] = [{"kind": "general", "contacts": ["LF_FOOT", "RF_FOOT", "LH_FOOT",
                                                      "RH_FOOT"], "knots": 5, "dt": 0.01}]
    assert len(parse_case(data).phases) == 8  # the case's own phases follow the gait's
    with pytest.raises(CaseError, match="\\[gait\\]: a 'trot' gait needs step_knots"):
        parse_case({**case.data, "gait": {k: v for k, v in case.data["gait"].items()
                                          if k != "step_knots"}})
    with pytest.raises(CaseError, match="\\[gait\\].step_height must be"):
        case.set("gait.step_height", -0.1)


def test_a_biped_walk_gait_is_its_written_phases():
    case = load_case(DATA / "tiny-biped.toml")
    written = {**case.data, "phases": [
        {"kind": "double", "knots": 2, "dt": 0.03},
        {"kind": "step", "swing": "right", "knots": 3, "dt": 0.03, "length": 0.025, "height": 0.02},
        {"kind": "impulse", "feet": ["right"]},
        {"kind": "double", "knots": 2, "dt": 0.03},
        {"kind": "step", "swing": "left", "knots": 3, "dt": 0.03, "length": 0.025, "height": 0.02},
        {"kind": "impulse", "feet": ["left"]},
        {"kind": "double", "knots": 2, "dt": 0.03}]}
    gait = {k: v for k, v in case.data.items() if k != "phases"}
    gait["gait"] = {"kind": "biped-walk", "steps": 2, "step_length": 0.05, "step_height": 0.02,
                    "dt": 0.03, "step_knots": 3, "support_knots": 2}
    src = case.source
    assert fingerprint(parse_case(gait, src).build()) == fingerprint(parse_case(written, src).build())
    full = parse_case({**gait, "gait": {**gait["gait"], "steps": 3, "first_step": "full"}}, src)
    assert [p.get("length") for p in full.phases if p["kind"] == "step"] == [0.05] * 3
    with pytest.raises(CaseError, match="cycles is not a key of a 'biped-walk' gait"):
        parse_case({**gait, "gait": {**gait["gait"], "cycles": 2}}, src)
