"""Warm starts that box-FDDP accepts: ``SolverSettings.box_qp_while_infeasible`` (off by
default, also in the MPC's window solves, which take it from ``solver_options`` /
``rh5opt mpc --box-qp-while-infeasible``) and the record of the updates whose line search
rejected every step.

On the tiny biped with a tenth of its torque limits (``tests/mpc_data.tight_tiny_plan``:
its plan has torques on their bounds, as a jump's), from states near the plan's: an MPC
warm start (the plan's knots, the first one the measured state) is infeasible, and
box-FDDP's own rule (unconstrained gains until the iterate is feasible, trial controls
clipped into the box) rejects every step of the first iteration in some windows; with the
box QP from the first iteration none are rejected. The C runtime takes the Python
reference's iterates with the setting on.
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.mpc_data import tight_horizon, tight_window

#: (k0, perturbation scale, seed) of the warm starts; one ``max_iter = 1`` solve each.
WINDOWS = [(k0, scale, seed) for k0 in range(4) for scale in (0.03, 0.1, 1.0) for seed in (0, 1)]


@pytest.fixture(scope="module")
def tight():
    return tight_horizon()


def _window(tight, k0, scale, seed):
    """The window at ``k0`` from the plan's state moved by ``scale`` (a random tangent
    vector of ``seed``), and its warm start from the plan."""
    return tight_window(tight, k0, scale, seed)


def _copies(xs, us):
    return [x.copy() for x in xs], [u.copy() for u in us]


def test_the_plans_torques_sit_on_their_bounds(tight) -> None:
    plan, ev, _ = tight
    on = sum(int(np.sum(np.isclose(np.abs(plan.us[k]), ev.u_ub[k], rtol=1e-6)))
             for k in range(plan.T) if plan.us[k].size)
    assert on >= 5


def test_the_box_qp_from_the_first_iteration_accepts_every_warm_start(tight) -> None:
    """Box-FDDP's own rule rejects every step of the first iteration for some of the 24
    warm starts (8 with these seeds); with ``box_qp_while_infeasible`` each accepts a step
    (planting the setting off inside ``BoxFDDP._compute_gains`` fails this test)."""
    from rh5opt.solvers import BoxFDDP, SolverSettings

    _, _, horizon = tight
    rejected = {False: [], True: []}
    for window in WINDOWS:
        xs, us = _window(tight, *window)
        for on in (False, True):
            options = SolverSettings(th_stop=1e-12, box_qp_while_infeasible=on).solver_options()
            result = BoxFDDP(horizon, **options).solve(*_copies(xs, us), max_iter=1,
                                                       is_feasible=False, init_reg=1e-9)
            assert result.iterations == 1 and result.status == "max_iter"
            if not result.log[0].accepted:
                rejected[on].append(window)
                # every step rejected: the solver's iterate is the warm start itself
                np.testing.assert_array_equal(np.concatenate(result.us), np.concatenate(us))
    assert len(rejected[False]) >= 4, rejected
    assert rejected[True] == []


@pytest.mark.parametrize("iterations", [1, 3])
def test_the_c_solve_takes_the_python_iterates_with_the_box_qp_while_infeasible(tight, iterations) -> None:
    """NativeFDDP equals box-FDDP's Python loop with the setting on, to 1e-10 (states
    absolute; controls relative to max(1, |u|); gains relative to their largest entry;
    cost relative), on the warm starts the default rule rejects among others (planting
    the setting off in solver.c's compute_direction fails this test)."""
    from rh5opt.solvers import BoxFDDP, NativeFDDP, SolverSettings

    _, _, horizon = tight
    settings = SolverSettings(th_stop=1e-12, box_qp_while_infeasible=True)
    native = NativeFDDP(horizon, settings)
    for window in [w for w in WINDOWS if w[2] == 0]:
        xs, us = _window(tight, *window)
        a = native.solve(*_copies(xs, us), max_iter=iterations, init_reg=1e-9)
        python = BoxFDDP(horizon, **settings.solver_options())
        b = python.solve(*_copies(xs, us), max_iter=iterations, is_feasible=False, init_reg=1e-9)
        assert [r.accepted for r in a.log] == [r.accepted for r in b.log], window
        assert [r.steplength for r in a.log] == [r.steplength for r in b.log], window
        assert a.cost == pytest.approx(b.cost, rel=1e-10, abs=0.0)
        for x, y in zip(a.xs, b.xs):
            np.testing.assert_allclose(x, y, rtol=0.0, atol=1e-10)
        for u, v in zip(a.us, b.us):
            np.testing.assert_allclose(u, v, rtol=0.0, atol=1e-10 * max(1.0, np.abs(v).max(initial=0.0)))
        for K, L in zip(native.K, python.K):
            if L.size:
                np.testing.assert_allclose(K, L, rtol=0.0, atol=1e-10 * np.abs(L).max())


def test_the_setting_is_off_by_default_and_the_mpc_passes_it_on() -> None:
    """Default solves keep Crocoddyl's rule (their parity with Crocoddyl), the MPC's window
    solves too unless ``solver_options`` turns it on; bad options are refused."""
    from rh5opt.mpc.controller import MPCSettings
    from rh5opt.solvers import BoxFDDP, SolverSettings

    assert SolverSettings().box_qp_while_infeasible is False
    assert SolverSettings().runtime_settings()["box_qp_while_infeasible"] == 0
    assert "box_qp_while_infeasible" not in SolverSettings(kind="fddp").solver_options()
    assert MPCSettings(0.6, 50.0, 1).solver_settings().box_qp_while_infeasible is False
    on = MPCSettings(0.6, 50.0, 1, solver_options={"box_qp_while_infeasible": True})
    assert on.solver_settings().box_qp_while_infeasible is True
    assert on.solver_settings().runtime_settings()["box_qp_while_infeasible"] == 1
    with pytest.raises(TypeError, match="True or False"):
        SolverSettings(box_qp_while_infeasible=1)
    from rh5opt.mpc.run import check_solver_options

    assert check_solver_options(None) == {}
    for bad, message in (({"box_qp_while_infeasible": "yes"}, "True or False"),
                         ({"no_such": 1}, "unknown solver settings: no_such"),
                         ({"kind": "ddp"}, "cannot set 'kind'")):
        with pytest.raises(ValueError, match=message):
            check_solver_options(bad)
    assert BoxFDDP.__init__.__kwdefaults__["box_qp_while_infeasible"] is False


def test_the_controllers_updates_record_the_steps_they_accepted(tight) -> None:
    """A 40 ms loop of the controller from states off the plan, once with box-FDDP's own
    rule and once with the MPC's default: each update records how many iterations accepted
    a step, the own rule (the MPC's default) has updates that accepted none, with
    ``box_qp_while_infeasible`` none do, and ``rejecting_updates`` (of ``mpc.json``)
    counts them."""
    from rh5opt.mpc.controller import MPCController, MPCSettings
    from rh5opt.mpc.run import _rejecting

    plan, ev, _ = tight
    nq, nv = plan.problem.robot.model.nq, plan.problem.robot.model.nv
    joints = np.arange(nv - 6)
    counts = {}
    for options in ({}, {"box_qp_while_infeasible": True}):
        settings = MPCSettings(0.09, 200.0, 1, 0.002, th_stop=1e-12, solver_options=options)
        controller = MPCController(ev, plan, settings, joints, joints, joints, nv - 6, 1e-3)
        controller.start(0.0, plan.xs[0])
        for k in range(40):
            t = k * 1e-3
            rng = np.random.default_rng(k)
            x = ev.integrate(plan.xs[plan.nearest_knot(t)], 0.1 * rng.standard_normal(ev.ndx))
            controller.torques(k, t, x[:nq], x[nq:], np.zeros(nv - 6))
        updates = controller.updates
        assert len(updates) >= 8 and all(u.accepted in (0, 1) for u in updates)
        summary = _rejecting(updates)
        assert summary["of"] == len(updates)
        assert summary["count"] == sum(u.accepted == 0 for u in updates)
        counts[bool(options)] = summary["count"]
    assert counts[False] >= 1 and counts[True] == 0, counts


def test_the_exported_library_solves_with_the_setting_it_was_exported_with(tmp_path) -> None:
    """``export-c --mpc --box-qp-while-infeasible`` (or the case's ``[mpc]`` setting) writes
    the setting into the library's solver settings and its manifest (which ``rh5opt mpc
    --exported`` reports); without either the library keeps box-FDDP's rule."""
    import json

    from rh5opt.cli import main
    from tests.mpc_data import TINY

    for i, (flag, value) in enumerate((([], 0), (["--box-qp-while-infeasible"], 1),
                                       (["--set", "mpc.box_qp_while_infeasible=true"], 1))):
        out = tmp_path / f"lib{i}"
        assert main(["export-c", str(TINY), "--mpc", "--horizon", "0.09", "--hold", "0.06",
                     "--out", str(out), *flag]) == 0
        data = (out / "rh5_mpc_data.c").read_text()
        assert f"s->box_qp_while_infeasible = {value};" in data
        assert json.loads((out / "rh5_mpc.json").read_text())["box_qp_while_infeasible"] is bool(value)


def test_a_case_files_mpc_table_holds_the_setting_for_the_mpc_only() -> None:
    """``[mpc] box_qp_while_infeasible`` (default false) is a case's default for the MPC's
    window solves: J2 sets it (a third of its updates rejected every step without), W2
    keeps box-FDDP's rule, offline solves never read it (their settings are the same), and
    a bad value or key is refused naming the key."""
    from rh5opt.case.schema import CaseError, MPCTable, load_case, parse_case
    from tests.mpc_data import TINY

    assert MPCTable().solver_options() == {}
    assert load_case("J2").mpc.solver_options()["box_qp_while_infeasible"] is True
    assert load_case("W2").mpc.solver_options() == {}
    tiny = load_case(TINY)
    assert tiny.mpc == MPCTable()
    on = tiny.set("mpc.box_qp_while_infeasible", True)
    assert on.mpc.solver_options() == {"box_qp_while_infeasible": True}
    assert on.mpc.solver_options({"box_qp_while_infeasible": False}) == {  # the caller's wins
        "box_qp_while_infeasible": False}
    assert on.solver.settings() == tiny.solver.settings()
    for table, message in (({"box_qp_while_infeasible": "yes"},
                            "[mpc].box_qp_while_infeasible must be true or false"),
                           ({"box_qp": True}, "box_qp")):
        with pytest.raises(CaseError, match=message.replace("[", r"\[").replace("]", r"\]")):
            parse_case({**tiny.data, "mpc": table}, TINY)


@pytest.mark.parametrize("edit, value", [([], False), (["--set", "mpc.box_qp_while_infeasible=true"], True)])
def test_the_mpc_solves_its_windows_with_the_cases_setting(tmp_path, edit, value) -> None:
    """``rh5opt mpc`` takes the case's ``[mpc]`` setting (``mpc.json``'s
    ``settings.box_qp_while_infeasible``, what the controller's solver settings hold); an
    explicit ``solver_options`` overrides it."""
    import json

    from rh5opt.cli import main
    from rh5opt.mpc.run import mpc
    from tests.mpc_data import TINY

    out = tmp_path / "out"
    assert main(["mpc", str(TINY), "--out", str(out), "--no-figures", "--no-pd", "--hold", "0.05",
                 "--quiet", *edit]) in (0, 1)
    assert json.loads((out / "mpc.json").read_text())["settings"]["box_qp_while_infeasible"] is value
    if value:
        from rh5opt.case.schema import load_case

        case = load_case(TINY).set("mpc.box_qp_while_infeasible", True)
        r = mpc(case, pd_baseline=False, write=False, figures=False, hold=0.05,
                solver_options={"box_qp_while_infeasible": False})
        assert r.summary["settings"]["box_qp_while_infeasible"] is False


def test_a_case_files_mpc_table_sets_the_line_searchs_step_lengths(tmp_path) -> None:
    """``[mpc] alphas`` (J3: 1 ... 1/8) is the window solves' line search, recorded in
    ``mpc.json`` and in the exported library (its solver settings and manifest); offline
    solves keep their ten halvings; a bad list is refused naming the key."""
    import json

    from rh5opt.case.schema import CaseError, load_case, parse_case
    from rh5opt.cli import main
    from tests.mpc_data import TINY

    assert load_case("J3").mpc.solver_options() == {"alphas": (1.0, 0.5, 0.25, 0.125)}
    assert load_case("J3").solver.settings().alphas == load_case("J2").solver.settings().alphas
    tiny = load_case(TINY)
    short = tiny.set("mpc.alphas", [1, 0.5])
    assert short.mpc.solver_options() == {"alphas": (1.0, 0.5)}
    assert short.set("mpc.alphas", [1, 0.25]).mpc.alphas == (1.0, 0.25)  # edits of an edit
    for bad in ([0.5, 0.25], [1, 2], [1, 0.5, 0.5], [], [1, "half"], [1] + [0.5 ** i for i in range(1, 11)]):
        with pytest.raises(CaseError, match=r"\[mpc\]\.alphas must be 1 to 10 decreasing"):
            parse_case({**tiny.data, "mpc": {"alphas": bad}}, TINY)
    out = tmp_path / "out"
    assert main(["mpc", str(TINY), "--out", str(out), "--no-figures", "--no-pd", "--hold", "0.05",
                 "--quiet", "--set", "mpc.alphas=[1, 0.5]"]) in (0, 1)
    assert json.loads((out / "mpc.json").read_text())["settings"]["alphas"] == [1.0, 0.5]
    lib = tmp_path / "lib"
    assert main(["export-c", str(TINY), "--mpc", "--horizon", "0.09", "--hold", "0.06",
                 "--out", str(lib), "--set", "mpc.alphas=[1, 0.5]"]) == 0
    assert json.loads((lib / "rh5_mpc.json").read_text())["alphas"] == [1.0, 0.5]
    assert "s->n_alphas = 2;" in (lib / "rh5_mpc_data.c").read_text()
