"""The preparation phase of the MPC's updates (``rh5_solver_prepare``,
:meth:`rh5opt.solvers.NativeFDDP.prepare`, :meth:`rh5opt.mpc.controller.MPCController.prepare_next`):
a window's knots 1..N differentiated, and the backward pass over knots N-1 .. 1 run, before the
measured state arrives give the iterates of a solve without preparation bit for bit, and only
where their inputs are still the same bits. On the tiny biped's plan (and the tiny biped with a
tenth of its torque limits, where the box QP's warm start matters).""" 

from __future__ import annotations

import numpy as np
import pytest

from tests.mpc_data import near_state, tiny_plan


@pytest.fixture(scope="module")
def tiny():
    t = tiny_plan()
    return t.plan, t.evaluator


def _window(plan, ev, k0: int, seed: int):
    from rh5opt.mpc.horizon import HorizonProblem

    horizon = HorizonProblem(ev, plan)
    n = plan.knots_for(k0, 0.09)
    horizon.set_window(k0, n, near_state(ev, plan.xs[k0], 2e-3, seed=seed))
    xs, us = horizon.guess(None)
    return horizon, n, xs, us


def _solve(horizon, xs, us, x0, *, prepared=None, **settings):
    """A fresh C solver's two-iteration solve from ``(xs, us)`` with first state ``x0``
    (``prepared``: the guess it prepares at, with the window's first state as it is, first;
    ``settings``: SolverSettings fields)."""
    from rh5opt.solvers import NativeFDDP, SolverSettings

    native = NativeFDDP(horizon, SolverSettings(th_stop=1e-12, **settings))
    if prepared is not None:
        native.prepare(*prepared)
    horizon.set_rows(horizon.rows, horizon.end, x0)
    xs = [x.copy() for x in xs]
    xs[0] = x0.copy()
    out = native.solve(xs, [u.copy() for u in us], max_iter=2, init_reg=1e-9)
    return native, out


def _assert_same_bits(a, b) -> None:
    (na, oa), (nb, ob) = a, b
    assert oa.iterations == ob.iterations and oa.cost == ob.cost and oa.status == ob.status
    for p, q in zip([*oa.xs, *oa.us, *na.K], [*ob.xs, *ob.us, *nb.K]):
        np.testing.assert_array_equal(p, q)


@pytest.mark.parametrize("k0", [0, 2])
def test_a_prepared_window_solves_as_one_not_prepared_and_skips_all_but_its_first_knot(tiny, k0):
    """Prepared at the warm start, then solved from it with a new measured first state:
    the iterates (states, controls, gains) are those of a solver that prepared nothing, bit
    for bit, and the first derivative pass took every knot but knot 0 from the preparation
    (k0 = 2: the window crosses the impulse)."""
    plan, ev = tiny
    horizon, n, xs, us = _window(plan, ev, k0, seed=k0)
    measured = near_state(ev, plan.xs[k0], 2e-3, seed=10 + k0)
    plain = _solve(horizon, xs, us, measured)
    assert plain[0].derivatives_reused == 0 and not plain[0].backward_reused
    prepared = _solve(horizon, xs, us, measured, prepared=(xs, us))
    _assert_same_bits(prepared, plain)
    assert prepared[0].derivatives_reused == n  # knots 1..n: the terminal too
    assert prepared[0].backward_reused  # the first backward pass computed knot 0 alone


def test_a_knot_whose_inputs_changed_after_the_preparation_is_differentiated_again(tiny):
    """Prepared at one guess, solved from another whose controls differ at two knots and
    whose parameters differ at a third (the footholds moved): those three and knot 0 are
    differentiated again, the iterates are the unprepared solve's bit for bit. A preparation
    that skipped knots without comparing their inputs fails here."""
    plan, ev = tiny
    k0 = 1
    horizon, n, xs, us = _window(plan, ev, k0, seed=3)
    measured = near_state(ev, plan.xs[k0], 2e-3, seed=4)
    moved = [u.copy() for u in us]
    changed = [i for i in range(1, n) if us[i].size][:2]
    assert len(changed) == 2
    for i in changed:
        moved[i] = us[i] + 1e-3
    row = horizon.rows[n - 1]
    original = ev.knot_parameters(row)
    try:
        native_prepared = _solve(horizon, xs, moved, measured, prepared=(xs, us))
        # the same solve with the row's parameters changed after the preparation
        from rh5opt.solvers import NativeFDDP, SolverSettings

        native = NativeFDDP(horizon, SolverSettings(th_stop=1e-12))
        native.prepare(xs, us)
        ev.set_knot_parameters(row, original + 1e-6)
        horizon.set_rows(horizon.rows, horizon.end, measured)
        start = [x.copy() for x in xs]
        start[0] = measured.copy()
        out = native.solve(start, [u.copy() for u in us], max_iter=2, init_reg=1e-9)
        assert native.derivatives_reused == n - 1  # knot 0 and the knot of the changed row
        assert not native.backward_reused  # the tail read that knot: the whole pass ran
        reference = _solve(horizon, xs, us, measured)
        _assert_same_bits((native, out), reference)
    finally:
        ev.set_knot_parameters(row, original)
    assert native_prepared[0].derivatives_reused == n - 2
    assert not native_prepared[0].backward_reused
    _assert_same_bits(native_prepared, _solve(horizon, xs, moved, measured))


@pytest.fixture(scope="module")
def tight():
    from tests.mpc_data import tight_tiny_plan

    t = tight_tiny_plan()
    return t.plan, t.evaluator


@pytest.mark.parametrize("change", ["none", "controls", "regularization"])
def test_the_prepared_backward_tail_is_taken_only_where_it_holds_and_keeps_the_box_qps_warm_start(
        tight, change) -> None:
    """With torques on their bounds and the box QP's gains while infeasible (an MPC jump's
    windows): prepared at the warm start, solved from it with a new first state (``none``:
    the tail is taken), with two knots' controls changed after the preparation (their
    derivatives and the tail are computed again), or at another regularization than the
    preparation's (the tail is not taken). Each gives the unprepared solve's iterates bit for
    bit, on a solver whose box-QP warm start ``k`` is a previous solve's. Planting a tail
    that does not put ``k`` back (solver.c, restore_k) fails the ``controls`` case (the
    box QP's last bits follow its warm start); a head that skips knot 1's gap term fails
    ``none``."""
    from rh5opt.solvers import NativeFDDP, SolverSettings

    plan, ev = tight
    k0 = 1
    horizon, n, xs, us = _window(plan, ev, k0, seed=5)
    measured = near_state(ev, plan.xs[k0], 5e-2, seed=6)
    start = [x.copy() for x in xs]
    start[0] = measured.copy()
    moved = [u.copy() for u in us]
    if change == "controls":
        for i in [i for i in range(1, n) if us[i].size][:2]:
            moved[i] = us[i] + 1e-3
    settings = SolverSettings(th_stop=1e-12, box_qp_while_infeasible=True)
    reg = 1e-9 if change != "regularization" else 1e-7
    runs = {}
    for prepared in (True, False):
        native = NativeFDDP(horizon, settings)
        # a previous solve far from the plan: k, the box QP's warm start, is its (0.5-1.7 at
        # knots 1 and 2, where the plan's are ~1e-6)
        first = near_state(ev, plan.xs[k0], 1e-1, seed=7)
        native.solve([first, *[x.copy() for x in xs[1:]]], [u + 0.5 * np.sign(u) for u in us],
                     max_iter=1, init_reg=1e-9)
        if prepared:
            native.prepare([x.copy() for x in xs], [u.copy() for u in us], init_reg=1e-9)
        horizon.set_rows(horizon.rows, horizon.end, measured)
        out = native.solve([x.copy() for x in start], [u.copy() for u in moved], max_iter=2,
                           init_reg=reg)
        runs[prepared] = (native, out)
    assert runs[True][0].backward_reused is (change == "none")
    assert not runs[False][0].backward_reused
    _assert_same_bits(runs[True], runs[False])
    # the box QP gave gains at clamped torques: k is an input of the backward pass here
    assert any(np.count_nonzero(K) < K.size for K in runs[False][0].K if K.size)


def test_the_controller_prepares_each_next_window_and_applies_the_same_law(tiny) -> None:
    """A 30 ms loop of updates from states off the plan with and without preparation: the
    same policies bit for bit (states, controls, gains); with it every update after the
    first took all its knots but knot 0 from the preparation, and records the preparation's
    time apart from its solve time."""
    from rh5opt.mpc.controller import MPCController, MPCSettings

    plan, ev = tiny
    nq, nv = plan.problem.robot.model.nq, plan.problem.robot.model.nv
    joints = np.arange(nv - 6)
    policies, reused = {}, {}
    for prepare in (True, False):
        settings = MPCSettings(0.09, 200.0, 1, 0.002, th_stop=1e-12, prepare=prepare)
        controller = MPCController(ev, plan, settings, joints, joints, joints, nv - 6, 1e-3)
        controller.start(0.0, plan.xs[0])
        seen, counts, tails = [], [], []
        for k in range(30):
            x = near_state(ev, plan.xs[plan.nearest_knot(k * 1e-3)], 1e-3, seed=k)
            before = len(controller.updates)
            controller.torques(k, k * 1e-3, x[:nq], x[nq:], np.zeros(nv - 6))
            if len(controller.updates) > before:
                counts.append((controller.c_solver.derivatives_reused, controller.horizon.T))
                tails.append(controller.c_solver.backward_reused)
            if controller.pending is not None and all(controller.pending is not p for p in seen):
                seen.append(controller.pending)
        policies[prepare], reused[prepare] = seen, counts
        assert tails and all(t is prepare for t in tails), tails
        prepared = [u.prepare_s for u in controller.updates]
        if prepare:
            assert all(p is not None and p > 0 for p in prepared)
        else:
            assert prepared == [None] * len(prepared)
    assert len(policies[True]) == len(policies[False]) >= 5
    for a, b in zip(policies[True], policies[False]):
        for name in ("xs", "us", "K"):
            for p, q in zip(getattr(a, name), getattr(b, name)):
                np.testing.assert_array_equal(p, q)
    assert reused[False] and all(r == 0 for r, _ in reused[False])
    assert reused[True] and all(r == T for r, T in reused[True]), reused[True]
