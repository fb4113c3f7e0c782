"""The MPC's per-update path does no work that the run's start can do once: what each
update computes, copies and hands to the C solver (rh5opt.mpc.controller, rh5opt.mpc.horizon,
rh5opt.compiled.native, rh5opt.runtime.whole_solve), on the tiny biped's plan.

The oracle of "the same updates" is a controller run on the same states with the work
done the old way (planted: each window end's cost-to-go factored at its first update; every
window knot's foothold parameters computed and compared), its policies compared bit for bit.
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.mpc_data import near_state, tiny_plan


@pytest.fixture(scope="module")
def tiny():
    t = tiny_plan()
    return t.plan, t.evaluator


def _run(plan, ev, ticks=40, started=lambda: None, footholds_rule=None, **settings):
    """A loop of ``ticks`` ms at 200 Hz from states off the plan (``started()`` called after the
    controller's start; ``footholds_rule``: capture-point footholds by that rule, the
    evaluator's parameters restored afterwards): the controller and its policies."""
    from rh5opt.mpc.controller import MPCController, MPCSettings
    from rh5opt.mpc.footholds import FootholdAdaptation

    nq, nv = plan.problem.robot.model.nq, plan.problem.robot.model.nv
    joints = np.arange(nv - 6)
    options = {"th_stop": 1e-12, **settings}
    saved = [ev.knot_parameters(k) for k in range(plan.T)]
    footholds = None if footholds_rule is None else FootholdAdaptation(ev, plan, footholds_rule)
    controller = MPCController(ev, plan, MPCSettings(0.09, 200.0, 1, 0.002, **options),
                               joints, joints, joints, nv - 6, 1e-3, footholds=footholds)
    try:
        controller.start(0.0, plan.xs[0])
        started()
        seen = [controller.policy]
        for k in range(ticks):
            t = k * 1e-3
            x = near_state(ev, plan.xs[plan.nearest_knot(t)], 1e-3, seed=k)
            controller.torques(k, t, x[:nq], x[nq:], np.zeros(nv - 6))
            if controller.pending is not None and all(controller.pending is not p for p in seen):
                seen.append(controller.pending)
    finally:
        for k, p in enumerate(saved):
            ev.set_knot_parameters(k, p)
    return controller, seen


def _assert_same_policies(a, b) -> None:
    assert len(a) == len(b) >= 5
    for p, q in zip(a, b):
        assert p.k0 == q.k0
        for name in ("xs", "us", "K"):
            for u, v in zip(getattr(p, name), getattr(q, name)):
                np.testing.assert_array_equal(u, v)


def test_no_update_factors_a_cost_to_go(tiny, monkeypatch) -> None:
    """Every window end's cost-to-go parameters (an eigendecomposition and a Cholesky
    factor of ``Vxx``: 0.6-0.8 ms per J2 update, more where OpenBLAS threads compete) are
    made by ``start``, before the clock; the updates make none, and their policies are
    bit for bit those of a controller that factors each end at its first update (the old
    way, planted)."""
    from rh5opt.mpc import horizon as horizon_module
    from rh5opt.compiled import CompiledWindow
    from rh5opt.mpc.horizon import HorizonProblem

    plan, ev = tiny
    made = []
    real = horizon_module.cost_to_go_parameters

    def counted(*args):
        made.append(args)
        return real(*args)

    monkeypatch.setattr(horizon_module, "cost_to_go_parameters", counted)
    at_start = []
    controller, fast = _run(plan, ev, started=lambda: at_start.append(len(made)))
    assert at_start == [plan.T + 1]  # every plan knot a window can end at
    assert len(controller.updates) > 5
    assert len(made) == plan.T + 1  # none in the updates

    # the old way (planted): the window's own prepare, each end factored at its first update
    monkeypatch.setattr(HorizonProblem, "prepare", CompiledWindow.prepare)
    made.clear()
    at_start.clear()
    _, slow = _run(plan, ev, started=lambda: at_start.append(len(made)))
    assert len(made) > at_start[0]  # the planted path did factor in its updates
    _assert_same_policies(fast, slow)


def test_the_windows_c_view_hands_the_parameters_without_copies(tiny) -> None:
    """The window's C view (``HorizonProblem.native()``) holds views of the plan
    evaluator's parameter storage, one per window knot, and of the window's terminal
    parameters (the C solver copies them into its workspace at each solve): a parameter
    written into the evaluator in place is what the view holds, without a new view; the
    rows' data addresses come with them."""
    from rh5opt.mpc.horizon import HorizonProblem

    plan, ev = tiny
    horizon = HorizonProblem(ev, plan)
    horizon.prepare(6)
    horizon.set_window(2, plan.knots_for(2, 0.09), plan.xs[2])
    view = horizon.native()
    whole = ev.native()
    assert len(view.params) == horizon.T + 1
    for i, r in enumerate(horizon.rows):
        assert np.shares_memory(view.params[i], whole.params[r])
    np.testing.assert_array_equal(view.params[-1], horizon.knot_parameters(horizon.T))
    # the data addresses the solver copies from, made from the whole problem's (bound once),
    # not read from each row at each solve
    assert view.param_addresses.tolist() == [r.ctypes.data for r in view.params]
    assert whole.param_addresses.tolist() == [r.ctypes.data for r in whole.params]
    k = horizon.rows[1]
    p = ev.knot_parameters(k)
    try:
        ev.set_knot_parameters(k, p + 0.25)
        np.testing.assert_array_equal(view.params[1], p + 0.25)
    finally:
        ev.set_knot_parameters(k, p)


def test_a_retarget_reuses_the_c_structures_and_settings(tiny, monkeypatch) -> None:
    """The C solver retargeted between windows of the plan's structures builds their
    ``rh5_structure`` array and its settings once: no block mask is made again (one per
    structure at every retarget before)."""
    from rh5opt.mpc.horizon import HorizonProblem
    from rh5opt.runtime import whole_solve
    from rh5opt.solvers import NativeFDDP, SolverSettings

    plan, ev = tiny
    masks = []
    real = whole_solve.block_mask
    monkeypatch.setattr(whole_solve, "block_mask", lambda blocks: masks.append(1) or real(blocks))
    horizon = HorizonProblem(ev, plan)
    horizon.set_window(0, plan.knots_for(0, 0.09), plan.xs[0])
    solver = NativeFDDP(horizon, SolverSettings(th_stop=1e-12))
    solver.solve(*horizon.guess(None), max_iter=1)
    first = len(masks)
    assert first == len(ev.native().structures) + 1  # the plan's structures and the terminal
    for k0 in (2, 1, 3):
        horizon.set_window(k0, plan.knots_for(k0, 0.09), plan.xs[k0])
        solver.solve(*horizon.guess(None), max_iter=1)
    assert solver.shapes >= 3  # the windows did change their sequence of structures
    assert len(masks) == first


def test_footholds_compute_only_the_knots_a_shift_reaches(tiny, monkeypatch) -> None:
    """Without a shift in force no update computes a knot's foothold parameters (each knot
    of each window before); with one (planted: a fixed capture-point shift of the step),
    the updates are bit for bit those of the old rule, which computed and compared every
    knot of the window (planted)."""
    from rh5opt.mpc.footholds import FootholdAdaptation, FootholdRule

    plan, ev = tiny
    computed = []
    parameters = FootholdAdaptation.parameters

    def counted(self, k, shifted=None):
        computed.append(k)
        return parameters(self, k, shifted)

    monkeypatch.setattr(FootholdAdaptation, "parameters", counted)
    rule = FootholdRule(freeze_s=0.0)
    _run(plan, ev, ticks=130, footholds_rule=rule)
    assert computed == []

    def old_apply(self, rows):
        for k in rows:
            p = self.parameters(k)
            if not np.array_equal(p, self.evaluator.knot_parameters(k)):
                self.evaluator.set_knot_parameters(k, p)

    monkeypatch.setattr(FootholdAdaptation, "shift_for",
                        lambda self, step, t, dxi, omega: np.array([0.004, -0.006, 0.0]))
    _, new = _run(plan, ev, ticks=130, footholds_rule=rule)
    assert computed  # the shift reached the step's knots
    monkeypatch.setattr(FootholdAdaptation, "_apply", old_apply)
    _, old = _run(plan, ev, ticks=130, footholds_rule=rule)
    _assert_same_policies(new, old)


def test_updates_reuse_the_values_of_the_shifted_warm_start(tiny, monkeypatch) -> None:
    """A window's warm start is the last solution shifted by a knot: at every knot but the
    first (the measured state) and the new tail its function and inputs are those of the
    last solve's returned trajectory, so the C solver takes their values from that solve
    (``rh5_solver_retarget`` keeps them across a change of the window's structures) instead
    of a values pass over every knot. The policies are bit for bit those of a solver
    initialized afresh before every solve (planted: every block zeroed, nothing kept), also
    the proof that the blocks a retarget no longer zeroes are written before they are
    read. Before the change no knot's values were reused (``values_reused`` absent)."""
    from rh5opt.runtime.whole_solve import NativeSolver
    from rh5opt.solvers import NativeFDDP

    plan, ev = tiny
    reused, knots = [], []
    solve = NativeFDDP.solve

    def counted(self, *args, **kwargs):
        result = solve(self, *args, **kwargs)
        reused.append(self.values_reused)
        knots.append(self.T + 1)
        return result

    monkeypatch.setattr(NativeFDDP, "solve", counted)
    controller, fast = _run(plan, ev, ticks=130)
    assert controller.c_solver is not None and controller.c_solver.shapes >= 3  # retargets
    assert len(reused) == len(controller.updates) >= 20
    assert reused[0] == 0  # the first solve has nothing before it
    # every later window: all knots but the measured first and the new ones at the end
    # (one knot per update at 200 Hz on 5 ms knots; the cost-to-go terminal moves with it)
    k0 = [u.k0 for u in controller.updates]
    same = [i for i in range(1, len(k0)) if (k0[i], knots[i]) == (k0[i - 1], knots[i - 1])]
    moved = [i for i in range(1, len(k0)) if k0[i] == k0[i - 1] + 1]
    assert len(same) >= 10 and len(moved) >= 3
    # a window where the last one was: every knot but the measured first
    assert [reused[i] for i in same] == [knots[i] - 1 for i in same]
    # one knot later: the running knots both windows hold but the first (the new tail knot
    # and the terminal are new), where the workspace kept the solver (it grows with a larger
    # window: a fresh one then)
    assert max(reused[i] - (knots[i] - 3) for i in moved) == 0

    real = NativeSolver.solve

    def fresh(self, *args, **kwargs):
        self.reinitialize()
        return real(self, *args, **kwargs)

    monkeypatch.setattr(NativeSolver, "solve", fresh)
    reused.clear()
    _, slow = _run(plan, ev, ticks=130)
    assert max(reused) == 0  # the planted path reused nothing
    _assert_same_policies(fast, slow)
