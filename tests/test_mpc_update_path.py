"""The MPC's per-update path does no work that the run's start can do once: what each
update computes, copies and hands to the C solver (rh5opt.mpc.controller, rh5opt.mpc.horizon,
rh5opt.compiled.native, rh5opt.runtime.whole_solve), on the tiny biped's plan.

The oracle of "the same updates" is a controller run on the same states with the work
done the old way (every cost-to-go factored at its update), compared bit for bit.
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.mpc_data import tiny_plan


@pytest.fixture(scope="module")
def tiny():
    t = tiny_plan()
    return t.plan, t.evaluator


def _near(ev, x, scale, seed):
    rng = np.random.default_rng(seed)
    return ev.integrate(x, scale * rng.standard_normal(ev.ndx))


def _run(plan, ev, ticks=40, started=lambda: None, **settings):
    """A 40 ms loop at 200 Hz from states off the plan (``started()`` called after the
    controller's start): the controller and its policies."""
    from rh5opt.mpc.controller import MPCController, MPCSettings

    nq, nv = plan.problem.robot.model.nq, plan.problem.robot.model.nv
    joints = np.arange(nv - 6)
    options = {"th_stop": 1e-12, **settings}
    controller = MPCController(ev, plan, MPCSettings(0.09, 200.0, 1, 0.002, **options),
                               joints, joints, joints, nv - 6, 1e-3)
    controller.start(0.0, plan.xs[0])
    started()
    seen = [controller.policy]
    for k in range(ticks):
        t = k * 1e-3
        x = _near(ev, plan.xs[plan.nearest_knot(t)], 1e-3, seed=k)
        controller.torques(k, t, x[:nq], x[nq:], np.zeros(nv - 6))
        if controller.pending is not None and all(controller.pending is not p for p in seen):
            seen.append(controller.pending)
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
