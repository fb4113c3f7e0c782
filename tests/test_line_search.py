"""The interpolating line search (``SolverSettings.line_search = "interpolating"``): its rule
by hand, what it saves on MPC warm starts, the C runtime's ``next_step`` equal to the Python
reference's ``DDP._next_step``, the setting's default and bad values.

The rule's numbers by hand are J2's (an MPC update at t = 0.02 s and one at 0.42 s, from
``rh5opt mpc J2`` with the Python loop): backtracking tried nine and eight of the ten step
lengths there."""

from __future__ import annotations

import math

import numpy as np
import pytest

from tests.mpc_data import tight_horizon, tight_window


def _fddp(line_search: str, *, feasible: bool = False):
    """An FDDP object with the acceptance settings of the defaults, nothing else: the rule
    reads the step lengths, the thresholds and the feasibility flag only."""
    from rh5opt.solvers import FDDP, SolverSettings
    from rh5opt.solvers.settings import DEFAULT_ALPHAS

    s = SolverSettings()
    solver = object.__new__(FDDP)
    solver.alphas = DEFAULT_ALPHAS
    solver.line_search = line_search
    solver.th_grad, solver.th_acceptstep = s.th_grad, s.th_acceptstep
    solver.th_acceptnegstep, solver.is_feasible = s.th_acceptnegstep, feasible
    return solver


def test_the_rule_by_hand_on_two_of_j2s_updates() -> None:
    """t = 0.02 s: the full step's cost grew by 21 120 where the model expected 10 (it said
    a rise: an infeasible warm start); the quadratic through it says no step of the next four
    is accepted (the fit predicts a = 3.6e-4 at most), so the rule goes on at the fourth,
    1/16. t = 0.42 s: the model expected a gain, the full step lost 1 298: the fit accepts
    below a = 0.0103, none of the next four; at 1/16 the loss was 3.88, the fit then accepts
    below 0.0089: 1/128, three step lengths on. Backtracking goes one at a time."""
    solver = _fddp("interpolating")
    assert solver._next_step(0, -2.112e4, (-7.506, -5.091)) == 4
    assert solver._next_step(0, -1298.0, (14.97, -20.0)) == 4
    assert solver._next_step(4, -3.88, (11.65, -13.37)) == 7
    # a fit that accepts the next step length goes on there, as backtracking
    assert solver._next_step(0, -1.0, (14.97, -20.0)) == 1
    # never past the last step length; a failed fit (a non-finite cost change) goes one on
    assert solver._next_step(8, -1e6, (1.0, -1.0)) == 9
    assert solver._next_step(9, -1e6, (1.0, -1.0)) == 10
    assert solver._next_step(2, math.nan, (1.0, -1.0)) == 3
    backtracking = _fddp("backtracking")
    assert [backtracking._next_step(i, -2.112e4, (-7.506, -5.091)) for i in range(3)] == [1, 2, 3]


def test_the_skip_is_capped_at_four_step_lengths() -> None:
    """Whatever the fit says, at most ``INTERPOLATION_SKIP`` (4) step lengths at once: a
    model far off (J2's first update predicted 3.6e-4 where 1/256 was accepted) does not
    throw the step away."""
    from rh5opt.solvers.settings import INTERPOLATION_SKIP

    assert INTERPOLATION_SKIP == 4
    solver = _fddp("interpolating")
    assert [solver._next_step(i, -1e9, (-1.0, -1.0)) for i in (0, 4, 6)] == [4, 8, 9]


@pytest.fixture(scope="module")
def tight():
    return tight_horizon()


#: (k0, perturbation scale, seed): warm starts off the tight tiny plan (torques on bounds),
#: solved by box-FDDP's own rule (no box QP while infeasible), under which backtracking tries
#: 4-10 step lengths in 11 of them.
WINDOWS = [(k0, scale, seed) for k0 in range(4) for scale in (0.1, 0.3, 1.0, 2.0, 3.0)
           for seed in (0, 1)]


_window = tight_window


def test_interpolating_tries_fewer_step_lengths_and_each_accepted_step_is_accepted(tight) -> None:
    """One iteration from each of the 40 warm starts, both line searches (Python reference):
    where backtracking accepted a step after more than three trials, interpolating needs a
    quarter fewer in sum (measured: 48 against 32) and up to 4 fewer in one window (7 -> 3);
    every step it takes is one of ``alphas`` and passes the acceptance rule; a window that
    backtracking accepts, interpolating accepts too. Planting backtracking under the
    interpolating name fails this test."""
    from rh5opt.solvers import BoxFDDP, SolverSettings

    _, _, horizon = tight
    tried = {"backtracking": 0, "interpolating": 0}
    long_searches, saved = 0, 0
    for window in WINDOWS:
        runs = {}
        for line_search in tried:
            options = SolverSettings(th_stop=1e-12, line_search=line_search).solver_options()
            xs, us = _window(tight, *window)
            result = BoxFDDP(horizon, **options).solve(xs, us, max_iter=1, is_feasible=False,
                                                       init_reg=1e-9)
            runs[line_search] = record = result.log[0]
            assert record.steplength in SolverSettings().alphas
            if record.accepted and record.dV_expected < 0.0:
                assert record.dV > 2.0 * record.dV_expected
            elif record.accepted:
                assert record.dV > 0.1 * record.dV_expected
        if runs["backtracking"].n_forward > 3 and runs["backtracking"].accepted:
            long_searches += 1
            tried["backtracking"] += runs["backtracking"].n_forward
            tried["interpolating"] += runs["interpolating"].n_forward
            saved = max(saved, runs["backtracking"].n_forward - runs["interpolating"].n_forward)
        if runs["backtracking"].accepted:
            assert runs["interpolating"].accepted, window
    assert long_searches >= 8, long_searches
    assert tried["interpolating"] < 0.75 * tried["backtracking"], tried
    assert saved >= 3, saved


@pytest.mark.parametrize("iterations", [1, 3])
def test_the_c_solve_takes_the_python_iterates_with_the_interpolating_line_search(tight, iterations) -> None:
    """NativeFDDP (solver.c's next_step) equals box-FDDP's Python loop with the setting on:
    the same step lengths and trial counts, iterates to 1e-10 (states absolute; controls
    relative to max(1, |u|); cost relative). Planting a cap of 3 in solver.c's next_step
    fails this test."""
    from rh5opt.solvers import BoxFDDP, NativeFDDP, SolverSettings

    _, _, horizon = tight
    settings = SolverSettings(th_stop=1e-12, line_search="interpolating")
    native = NativeFDDP(horizon, settings)
    skipped = 0
    for window in WINDOWS:
        xs, us = _window(tight, *window)
        a = native.solve([x.copy() for x in xs], [u.copy() for u in us], max_iter=iterations,
                         init_reg=1e-9)
        b = BoxFDDP(horizon, **settings.solver_options()).solve(xs, us, max_iter=iterations,
                                                                 is_feasible=False, init_reg=1e-9)
        assert [r.steplength for r in a.log] == [r.steplength for r in b.log], window
        assert [r.n_forward for r in a.log] == [r.n_forward for r in b.log], window
        skipped += sum(r.n_forward < 1 - math.log2(r.steplength) for r in b.log if r.accepted)
        assert a.cost == pytest.approx(b.cost, rel=1e-10, abs=0.0)
        for x, y in zip(a.xs, b.xs):
            np.testing.assert_allclose(x, y, rtol=0.0, atol=1e-10)
        for u, v in zip(a.us, b.us):
            np.testing.assert_allclose(u, v, rtol=0.0, atol=1e-10 * max(1.0, np.abs(v).max(initial=0.0)))
    assert skipped >= 3, skipped  # the windows exercise the skips


def test_the_setting_defaults_to_crocoddyls_and_refuses_other_names() -> None:
    """Offline solves keep backtracking (their Crocoddyl parity); the C runtime reads the
    index in ``LINE_SEARCHES``; an unknown name is refused naming the valid ones, in the
    settings, the Python solvers and a case's ``[mpc]``."""
    from rh5opt.case.schema import CaseError, MPCTable, load_case
    from rh5opt.mpc.controller import MPCSettings
    from rh5opt.solvers import DDP, SolverSettings
    from rh5opt.solvers.settings import LINE_SEARCHES
    from tests.mpc_data import TINY

    assert LINE_SEARCHES == ("backtracking", "interpolating")
    assert SolverSettings().line_search == "backtracking"
    assert SolverSettings().runtime_settings()["line_search"] == 0
    assert SolverSettings(line_search="interpolating").runtime_settings()["line_search"] == 1
    assert DDP.__init__.__kwdefaults__["line_search"] == "backtracking"
    assert MPCSettings(0.6, 50.0, 1).solver_settings().line_search == "backtracking"
    with pytest.raises(ValueError, match="backtracking"):
        SolverSettings(line_search="armijo")
    assert MPCTable().solver_options() == {} and MPCTable().line_search is None  # the solvers'
    assert load_case("J2").mpc.solver_options()["line_search"] == "interpolating"
    assert "line_search" not in load_case("W2").mpc.solver_options()
    tiny = load_case(TINY)
    assert tiny.set("mpc.line_search", "interpolating").mpc.solver_options() == {
        "line_search": "interpolating"}
    with pytest.raises(CaseError, match=r"\[mpc\].line_search must be one of 'backtracking', "
                                        r"'interpolating', not 'armijo'"):
        tiny.set("mpc.line_search", "armijo")


def test_the_cli_choices_are_the_settings_line_searches() -> None:
    """``rh5opt mpc --line-search`` and ``export-c --line-search`` spell the choices (their
    parsers import no solver module): each line search of the settings is taken, another
    name is refused."""
    import argparse

    from rh5opt.cli.export_c import _add_export_c_arguments
    from rh5opt.cli.mpc import add_arguments
    from rh5opt.solvers.settings import LINE_SEARCHES

    for add, head in ((add_arguments, ["W2"]), (_add_export_c_arguments, ["W2", "--out", "x"])):
        parser = argparse.ArgumentParser()
        add(parser)
        for name in LINE_SEARCHES:
            assert parser.parse_args([*head, "--line-search", name]).line_search == name
        with pytest.raises(SystemExit):
            parser.parse_args([*head, "--line-search", "armijo"])
