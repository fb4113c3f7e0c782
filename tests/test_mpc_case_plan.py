"""A case's ``[mpc] plan`` and ``[mpc] rate``: the plan its controller follows and how often
it re-plans (rh5opt.case.schema.MPCTable, Case.for_mpc; rh5opt.mpc.run.mpc and
rh5opt.export.c_mpc.export_mpc read them).

J3 as the thesis planned it asks for more torque than RH5 has and falls in its first jump
under MPC; its ``[mpc]`` has the controller follow the plan within the limits, at 50 Hz
(docs/guide/mpc.md, "Chained cases"). Offline solves never read either.
"""

from __future__ import annotations

import json

import pytest

from rh5opt.case.schema import CaseError, MPCTable, load_case, parse_case
from tests.mpc_data import TINY


def test_j3s_controller_follows_its_plan_within_the_torque_limits_at_50_hz() -> None:
    j3 = load_case("J3")
    assert j3.solver.control_bounds == "none"  # the thesis's plan, offline
    assert j3.mpc.rate == 50.0
    assert j3.mpc_edits() == {"solver.control_bounds": "effort"}
    followed = j3.for_mpc()
    assert followed.solver.control_bounds == "effort"
    assert followed.mpc == j3.mpc and followed.phases == j3.phases
    # the window solves' settings are the [mpc] solver keys only
    assert j3.mpc.solver_options() == {"alphas": (1.0, 0.5, 0.25, 0.125)}
    assert MPCTable().rate is None and MPCTable().plan == {}
    # balance's controller weighs the base orientation 10x (the pelvis drifted 9 deg under MPC)
    balance = load_case("balance")
    assert balance.mpc_edits() == {"costs.state_base_orientation": 100.0}
    assert balance.for_mpc().costs.state_base_orientation == 10 * balance.costs.state_base_orientation
    w2 = load_case("W2")
    assert w2.mpc_edits() == {} and w2.for_mpc() is w2


def test_the_callers_edits_win_over_the_cases_plan_edits() -> None:
    j3 = load_case("J3")
    thesis = j3.set("solver.control_bounds", "none")
    assert thesis.overrides == ("solver.control_bounds",)
    assert thesis.mpc_edits() == {}
    assert thesis.for_mpc().solver.control_bounds == "none"
    # a key around the edited one (the whole [solver] table) is the caller's too
    table = j3.set("solver", {**j3.data["solver"], "control_bounds": "none"})
    assert table.mpc_edits() == {} and table.for_mpc().solver.control_bounds == "none"
    # an edit elsewhere leaves the case's plan edits in place, and is kept
    other = j3.set("solver.max_iter", 300)
    assert other.mpc_edits() == {"solver.control_bounds": "effort"}
    followed = other.for_mpc()
    assert followed.solver.control_bounds == "effort" and followed.solver.max_iter == 300


@pytest.mark.parametrize("table, message", [
    ({"rate": 0}, r"\[mpc\]\.rate must be a number in \(0, 1000\] Hz, not 0"),
    ({"rate": 1500.0}, r"\[mpc\]\.rate must be a number in \(0, 1000\] Hz"),
    ({"rate": "50"}, r"\[mpc\]\.rate must be a number \(updates per second\), not a string"),
    ({"rate": True}, r"\[mpc\]\.rate must be a number \(updates per second\), not a boolean"),
    ({"plan": "effort"}, r"\[mpc\]\.plan must be a table of key paths and values"),
    ({"plan": {"solver.nope": 1}}, r"\[mpc\]\.plan: unknown key 'solver\.nope' of solver"),
    ({"plan": {"solver.control_bounds": 3}},
     r"\[mpc\]\.plan: \[solver\]\.control_bounds must be 'effort' or 'none', not 3"),
    ({"plan": {"solver.control_bounds": "some"}},
     r"\[mpc\]\.plan: \[solver\]\.control_bounds must be 'effort' or 'none', not 'some'"),
    ({"plan": {"mpc.rate": 20}}, r"\[mpc\]\.plan edits the case the MPC follows, not its own"),
    ({"plan": {"phases..dt": 0.01}}, r"\[mpc\]\.plan: malformed key path"),
])
def test_a_bad_rate_or_plan_edit_is_refused_when_the_case_is_read(table, message) -> None:
    tiny = load_case(TINY)
    with pytest.raises(CaseError, match=message):
        parse_case({**tiny.data, "mpc": table}, TINY)


def test_the_mpc_follows_the_edited_plan_at_the_cases_rate(tmp_path) -> None:
    """``rh5opt mpc`` plans the case with its ``[mpc] plan`` edits (the plan's cost is the
    edited case's; ``plan.edits`` in ``mpc.json``) and updates at its ``[mpc] rate``; a
    ``--set`` of the edited key keeps the caller's plan; ``export-c --mpc`` embeds the same."""
    from rh5opt.cli import main
    from rh5opt.mpc.run import mpc

    tiny = load_case(TINY)
    edited = tiny.set("mpc.plan", {"costs.ctrl": 0.4}).set("mpc.rate", 1 / 0.06)
    runs = {}
    for name, case in (("edited", edited), ("caller", edited.set("costs.ctrl", 0.1)),
                       ("plain", tiny)):
        r = mpc(case, pd_baseline=False, write=False, figures=False, hold=0.05)
        runs[name] = r.summary
    assert runs["edited"]["plan"]["edits"] == {"costs.ctrl": 0.4}
    assert runs["caller"]["plan"]["edits"] == {} and runs["plain"]["plan"]["edits"] == {}
    assert runs["edited"]["settings"]["rate_hz"] == pytest.approx(1 / 0.06, rel=1e-12)
    assert runs["plain"]["settings"]["rate_hz"] == pytest.approx(1 / 0.03, rel=1e-12)
    assert runs["caller"]["plan"]["cost"] == runs["plain"]["plan"]["cost"]
    assert runs["edited"]["plan"]["cost"] != pytest.approx(runs["plain"]["plan"]["cost"], rel=1e-6)
    # the plan followed is the edited case's offline optimum
    import rh5opt

    offline = rh5opt.solve(tiny, {"costs.ctrl": 0.4})
    assert runs["edited"]["plan"]["cost"] == pytest.approx(offline.cost, rel=1e-12)
    lib = tmp_path / "lib"
    assert main(["export-c", str(TINY), "--mpc", "--horizon", "0.09", "--hold", "0.06",
                 "--out", str(lib), "--set", "mpc.plan={ \"costs.ctrl\" = 0.4 }",
                 "--set", "mpc.rate=16.666666666666668"]) == 0
    manifest = json.loads((lib / "rh5_mpc.json").read_text())
    assert manifest["plan_edits"] == {"costs.ctrl": 0.4}
    assert manifest["rate_hz"] == pytest.approx(1 / 0.06, rel=1e-12)


def test_a_given_plan_of_another_robot_than_the_controllers_is_refused(tmp_path) -> None:
    """``--plan`` of a case whose ``[mpc] plan`` edits its robot (ANYmal's contact points):
    a plan solved without them stands on other contact points and is refused, naming the
    edits; one solved with them is followed."""
    import rh5opt
    from rh5opt.mpc.run import mpc

    tiny = load_case(TINY)
    edited = tiny.set("mpc.plan", {"robot.foot_size": [0.11, 0.05]})
    rh5opt.solve(tiny, out=tmp_path / "plain")
    with pytest.raises(ValueError, match=r"was solved for the robot .* \(its \[mpc\] plan edits "
                                         r"robot\.foot_size\): solve it with --set"):
        mpc(edited, plan=tmp_path / "plain", pd_baseline=False, write=False, figures=False, hold=0.05)
    rh5opt.solve(tiny, {"robot.foot_size": [0.11, 0.05]}, out=tmp_path / "edited")
    r = mpc(edited, plan=tmp_path / "edited", pd_baseline=False, write=False, figures=False, hold=0.05)
    assert r.summary["plan"]["edits"] == {"robot.foot_size": [0.11, 0.05]}
