"""Horizon windows solved in one C call (rh5opt.solvers.NativeFDDP on a window of the
compiled problem, bound by rh5opt.compiled.native) and rh5opt.mpc.cost_to_go.

Oracles: the numpy cost-to-go (:class:`rh5opt.mpc.horizon.CostToGo`) for the compiled
terminal, and the Python box-FDDP loop on the same window for the C solve (iterates,
controls and feedback gains), on the tiny biped's plan.
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.mpc_data import near_state, tiny_plan


@pytest.fixture(scope="module")
def tiny():
    t = tiny_plan()
    return t.plan, t.evaluator


def test_the_compiled_cost_to_go_is_the_numpy_one(tiny) -> None:
    """Value, gradient and Gauss-Newton Hessian (Jᵀ Vxx J) of the compiled terminal equal
    the numpy model's at states off the reference, to round-off; ``Vxx`` is that of the
    plan (positive definite here: the factor changes nothing)."""
    from rh5opt.knots.compiled import compile_structures
    from rh5opt.compiled import knot_flags
    from rh5opt.knots import knot_derivatives
    from rh5opt.mpc.cost_to_go import cost_to_go_parameters, cost_to_go_structure
    from rh5opt.mpc.horizon import CostToGo

    plan, ev = tiny
    structure = cost_to_go_structure(ev.problem.terminal.structure)
    F = compile_structures([structure], flags=knot_flags(), verbose=False)[0]
    e = 4
    assert np.linalg.eigvalsh(0.5 * (plan.Vxx[e] + plan.Vxx[e].T)).min() > 0
    p = cost_to_go_parameters(structure, plan.xs[e], plan.Vx[e], plan.Vxx[e])
    reference = CostToGo(ev.model, plan.xs[e], plan.Vx[e], plan.Vxx[e])
    for seed in range(3):
        x = near_state(ev, plan.xs[e], 0.05, seed)
        val = F.calc(x, np.zeros(0), p)
        blocks = dict(zip(F.blocks, F.diff(x, np.zeros(0), p, np.zeros(0))))
        der = knot_derivatives(F, {k: np.asarray(v)[None] for k, v in blocks.items()})
        cost, grad, hess = reference.derivatives(x)
        assert float(val[1]) == pytest.approx(cost, rel=1e-9, abs=1e-12)
        np.testing.assert_allclose(der.Lz[0], grad, rtol=1e-9, atol=1e-9 * np.abs(grad).max())
        np.testing.assert_allclose(der.Lzz[0], hess, rtol=1e-9, atol=1e-9 * np.abs(hess).max())


def test_a_semidefinite_value_hessian_is_factored_with_its_negative_round_off_removed() -> None:
    from rh5opt.mpc.cost_to_go import factor

    rng = np.random.default_rng(3)
    Q, _ = np.linalg.qr(rng.standard_normal((6, 6)))
    lam = np.array([4.0, 2.0, 1.0, 0.5, 0.0, -1e-13])
    U = factor((Q * lam) @ Q.T)
    assert np.allclose(np.tril(U, -1), 0.0)
    np.testing.assert_allclose(U.T @ U, (Q * np.maximum(lam, 0)) @ Q.T, atol=1e-10)


@pytest.mark.parametrize("iterations", [1, 3])
@pytest.mark.parametrize("k0", [0, 2])
def test_a_window_solved_in_c_is_the_python_loops_solve(tiny, k0, iterations) -> None:
    """From a perturbed state (k0 = 2: the window crosses the impulse), the C solve's
    states, controls and gains equal those of box-FDDP's Python loop on the same window
    to 1e-8 (relative)."""
    from rh5opt.mpc.horizon import HorizonProblem
    from rh5opt.solvers import BoxFDDP, NativeFDDP, SolverSettings

    plan, ev = tiny
    horizon = HorizonProblem(ev, plan)
    n = plan.knots_for(k0, 0.09)
    x0 = near_state(ev, plan.xs[k0], 2e-3, seed=k0)
    horizon.set_window(k0, n, x0)
    xs, us = horizon.guess(None)
    xs[0] = x0.copy()
    native = NativeFDDP(horizon, SolverSettings(th_stop=1e-12))
    out = native.solve([x.copy() for x in xs], [u.copy() for u in us], max_iter=iterations,
                       init_reg=1e-9)
    K_c, us_c = native.K, out.us
    solver = BoxFDDP(horizon, th_stop=1e-12)
    ref = solver.solve(xs, us, max_iter=iterations, is_feasible=False, init_reg=1e-9)
    assert out.iterations == ref.iterations == iterations and out.status == ref.status
    assert out.cost == pytest.approx(ref.cost, rel=1e-9)
    for a, b in zip(out.xs, ref.xs):
        np.testing.assert_allclose(a, b, rtol=1e-8, atol=1e-10)
    for a, b in zip(us_c, ref.us):
        np.testing.assert_allclose(a, b, rtol=1e-8, atol=1e-8 * max(1.0, np.abs(b).max(initial=0.0)))
    for a, b in zip(K_c, solver.K):
        if b.size:
            np.testing.assert_allclose(a, b, rtol=1e-7, atol=1e-7 * np.abs(b).max())
    assert native.shapes == 1  # one window: the solver was made once


def test_moving_to_a_window_of_another_shape_reuses_the_solver_and_solves_it_alike(tiny) -> None:
    """The run's one C solver, retargeted from one window to a window of other structures
    (in its own workspace), solves that window exactly as a solver made for it."""
    from rh5opt.mpc.horizon import HorizonProblem
    from rh5opt.solvers import NativeFDDP, SolverSettings

    plan, ev = tiny
    results = []
    for path in ([0, 2], [2]):
        horizon = HorizonProblem(ev, plan)
        horizon.set_window(path[0], plan.knots_for(path[0], 0.09), plan.xs[path[0]])
        native = NativeFDDP(horizon, SolverSettings(th_stop=1e-12))
        for k0 in path:
            horizon.set_window(k0, plan.knots_for(k0, 0.09), near_state(ev, plan.xs[k0], 2e-3, seed=k0))
            xs, us = horizon.guess(None)
            out = native.solve(xs, us, max_iter=2)
        results.append((out, native.K, native.shapes))
    (a, Ka, shapes_a), (b, Kb, shapes_b) = results
    assert shapes_a == 2 and shapes_b == 1
    assert a.iterations == b.iterations and a.cost == b.cost
    np.testing.assert_array_equal(a.xs, b.xs)
    for x, y in zip(Ka, Kb):
        np.testing.assert_array_equal(x, y)


def test_a_window_a_little_larger_than_the_workspace_keeps_the_solver_and_its_values(tiny) -> None:
    """The run's C solver grows its workspace with a quarter to spare: the tiny plan's
    windows at k0 = 0..8, each warm-started by the last solution shifted, start without kept
    values only at the first window and at the first that needs more memory (k0 = 1 since
    ABI 9's prepared inputs, k0 = 2 before: the one growth); the windows after it need up to
    a few hundred bytes more and were fresh solvers (their values lost: J2 made 60 of its 77
    retargets so), now retargets that keep them."""
    from rh5opt.mpc.horizon import HorizonProblem
    from rh5opt.solvers import NativeFDDP, SolverSettings

    plan, ev = tiny
    horizon = HorizonProblem(ev, plan)
    horizon.set_window(0, plan.knots_for(0, 0.09), plan.xs[0])
    native = NativeFDDP(horizon, SolverSettings(th_stop=1e-12))
    previous, fresh, sizes = None, [], []
    for k0 in range(9):
        n = plan.knots_for(k0, 0.09)
        horizon.set_window(k0, n, near_state(ev, plan.xs[k0], 1e-3, seed=k0))
        xs, us = horizon.guess(previous)
        out = native.solve(xs, us, max_iter=1)
        previous = (k0, out.xs, out.us)
        sizes.append(n)
        if native.values_reused == 0:
            fresh.append(k0)
    assert sizes == [3, 3, 4, 4, 4, 3, 3, 3, 3]
    assert native.shapes == 6 and fresh == [0, 1], fresh


def test_the_controller_applies_the_same_law_with_the_c_and_the_python_solves(tiny) -> None:
    """Updates of a 30 ms loop from states off the plan: the policies (states, controls,
    gains) of the C path equal those of the Python loop's (``MPCSettings.native=False``)."""
    from rh5opt.mpc.controller import MPCController, MPCSettings

    plan, ev = tiny
    nq, nv = plan.problem.robot.model.nq, plan.problem.robot.model.nv
    joints = np.arange(nv - 6)
    policies = {}
    for native in (True, False):
        settings = MPCSettings(0.09, 200.0, 2, 0.002, th_stop=1e-12, native=native)
        controller = MPCController(ev, plan, settings, joints, joints, joints, nv - 6, 1e-3)
        controller.start(0.0, plan.xs[0])
        assert (controller.c_solver is not None) == native
        seen = []
        for k in range(30):
            t = k * 1e-3
            x = near_state(ev, plan.xs[plan.nearest_knot(t)], 1e-3, seed=k)
            controller.torques(k, t, x[:nq], x[nq:], np.zeros(nv - 6))
            if controller.pending is not None and all(controller.pending is not p for p in seen):
                seen.append(controller.pending)
        policies[native] = seen
        assert {u.solver for u in controller.updates} == {"c" if native else "python"}
    assert len(policies[True]) == len(policies[False]) >= 5
    for a, b in zip(policies[True], policies[False]):
        for xa, xb in zip(a.xs, b.xs):
            np.testing.assert_allclose(xa, xb, rtol=1e-8, atol=1e-10)
        for Ka, Kb in zip(a.K, b.K):
            if Kb.size:
                np.testing.assert_allclose(Ka, Kb, rtol=1e-7, atol=1e-7 * np.abs(Kb).max())


def test_the_mpc_benchmark_runs_both_horizon_solvers_on_the_same_updates(capsys, tmp_path) -> None:
    """... at the case's [mpc] rate, with the delay one period of it (the bench took one
    per knot, 1/dt, whatever the case asked: J2 at 50 Hz was benched with 10 ms delays), on
    the plan the case's controller follows (its [mpc] plan edits: the bench solved the
    offline plan, which rh5opt mpc then refused, as for every ANYmal case)."""
    pytest.importorskip("mujoco")
    from rh5opt.peers.bench import bench_mpc, format_mpc_table
    from rh5opt.cli import main
    from tests.sim_data import WALK_SHORT

    case = tmp_path / "walk-short.toml"
    case.write_text(WALK_SHORT.read_text().replace("../", str(WALK_SHORT.parent.parent) + "/")
                    + '\n[mpc]\nrate = 25.0\nplan = { "robot.foot_size" = [0.21, 0.08] }\n')
    row = bench_mpc(str(case), horizon=0.15, threads=2)
    assert row.rate_hz == 25.0
    c, python = row.runs["C"], row.runs["Python loop"]
    # the delay is fixed at one update period: both loops make the same updates
    assert c["updates"] == python["updates"] > 10
    assert c["solvers"] == {"c": c["updates"]} and python["solvers"] == {"python": python["updates"]}
    assert not c["fell"] and not python["fell"]
    # two lanes give the same updates bit for bit: the same line-search outcomes
    assert c["rejecting_updates"] == python["rejecting_updates"]
    assert set(c["solve_split_ms"]) == {"derivatives", "backward", "forward", "solver_other",
                                        "overhead"}
    table = format_mpc_table([row])
    assert "walk-short" in table and "Python loop" in table and "ratio" in table
    assert "derivatives" in table and "p99 ms" in table
    assert main(["bench", "W2", "--mpc", "--variant", "full"]) == 2
    assert "--variant" in capsys.readouterr().err
    assert main(["bench", "W2", "--mpc", "--exported", "/nonexistent/mpc-lib"]) == 2
    assert "does not exist" in capsys.readouterr().err


def test_two_lanes_of_derivatives_give_the_one_lane_updates_bit_for_bit(tiny) -> None:
    """``MPCSettings.threads = 2`` (the runtime's two-lane calc_diff on the window) gives
    the policies of one lane exactly (states, controls, gains: every knot is computed as in
    one lane), and the window's C view asks for the two lanes."""
    from rh5opt.mpc.controller import MPCController, MPCSettings

    plan, ev = tiny
    nq, nv = plan.problem.robot.model.nq, plan.problem.robot.model.nv
    joints = np.arange(nv - 6)
    policies = {}
    for threads in (1, 2):
        settings = MPCSettings(0.09, 200.0, 2, 0.002, th_stop=1e-12, threads=threads)
        controller = MPCController(ev, plan, settings, joints, joints, joints, nv - 6, 1e-3)
        controller.start(0.0, plan.xs[0])
        assert controller.horizon.native().threads == threads
        seen = []
        for k in range(30):
            x = near_state(ev, plan.xs[plan.nearest_knot(k * 1e-3)], 1e-3, seed=k)
            controller.torques(k, k * 1e-3, x[:nq], x[nq:], np.zeros(nv - 6))
            if controller.pending is not None and all(controller.pending is not p for p in seen):
                seen.append(controller.pending)
        policies[threads] = seen
        assert {u.solver for u in controller.updates} == {"c"}
    assert len(policies[1]) == len(policies[2]) >= 5
    for a, b in zip(policies[1], policies[2]):
        for name in ("xs", "us", "K"):
            for p, q in zip(getattr(a, name), getattr(b, name)):
                np.testing.assert_array_equal(p, q)
    with pytest.raises(ValueError, match="threads must be 1 or 2"):
        MPCController(ev, plan, MPCSettings(0.09, 200.0, 2, threads=3), joints, joints, joints,
                      nv - 6, 1e-3)


@pytest.mark.filterwarnings("default::rh5opt.runtime.library.NativeFallbackWarning")
def test_updates_the_python_loop_redoes_or_runs_are_recorded_as_such(tiny, monkeypatch) -> None:
    """The C path unavailable (planted: the window's C binding refuses) gives one warning
    and every update is ``solver="python"``; a window the C solve stops on with a function
    failure (planted on the first update after the start) is redone by the Python
    reference, with one warning, and only that update is "python" (the column of
    ``mpc_updates.csv``)."""
    from rh5opt.compiled import native as binding
    from rh5opt.mpc.controller import MPCController, MPCSettings
    from rh5opt.runtime.library import NativeFallbackWarning, NativeUnavailable
    from rh5opt.runtime.whole_solve import NativeSolver

    plan, ev = tiny
    nq, nv = plan.problem.robot.model.nq, plan.problem.robot.model.nv
    joints = np.arange(nv - 6)

    def run(controller, ticks):
        for k in range(ticks):
            t = k * 1e-3
            x = plan.xs[plan.nearest_knot(t)]
            controller.torques(k, t, x[:nq], x[nq:], np.zeros(nv - 6))
        return [u.solver for u in controller.updates]

    settings = MPCSettings(0.09, 200.0, 2, 0.002, th_stop=1e-12)

    def refuses(*args, **kwargs):
        raise NativeUnavailable("planted: no C horizon here")

    with monkeypatch.context() as m:
        m.setattr(binding.WindowBinding, "__init__", refuses)
        controller = MPCController(ev, plan, settings, joints, joints, joints, nv - 6, 1e-3)
        with pytest.warns(NativeFallbackWarning, match="planted: no C horizon here"):
            controller.start(0.0, plan.xs[0])
        assert controller.c_solver is None
        assert run(controller, 12) == ["python"] * 3

    controller = MPCController(ev, plan, settings, joints, joints, joints, nv - 6, 1e-3)
    controller.start(0.0, plan.xs[0])
    assert controller.c_solver is not None
    solve, calls = NativeSolver.solve, []

    def fails_once(self, *args, **kwargs):
        out = solve(self, *args, **kwargs)
        calls.append(out.status)
        if len(calls) == 1:  # the first update after the start
            out.status = "function_failure"
        return out

    monkeypatch.setattr(NativeSolver, "solve", fails_once)
    with pytest.warns(NativeFallbackWarning, match="stopped with function_failure"):
        assert run(controller, 12) == ["c", "python", "c"]


def test_every_update_records_where_its_time_went(tiny) -> None:
    """Each update's split (derivatives, backward, forward, the rest of the solver call, the
    overhead around it) sums to its measured solve time, to 1e-12 s, on the C and the Python
    paths; the three passes are the solver log's own times, each > 0 (one iteration each)."""
    from rh5opt.mpc.controller import MPCController, MPCSettings

    plan, ev = tiny
    nq, nv = plan.problem.robot.model.nq, plan.problem.robot.model.nv
    joints = np.arange(nv - 6)
    for native in (True, False):
        settings = MPCSettings(0.09, 200.0, 1, 0.002, th_stop=1e-12, native=native)
        controller = MPCController(ev, plan, settings, joints, joints, joints, nv - 6, 1e-3)
        controller.start(0.0, plan.xs[0])
        for k in range(16):
            x = near_state(ev, plan.xs[plan.nearest_knot(k * 1e-3)], 1e-3, seed=k)
            controller.torques(k, k * 1e-3, x[:nq], x[nq:], np.zeros(nv - 6))
        assert len(controller.updates) == 4
        for u in controller.updates:
            s = u.split
            assert set(s) == {"derivatives", "backward", "forward", "solver_other", "overhead"}
            assert abs(sum(s.values()) - u.solve_time_s) < 1e-12
            assert min(s["derivatives"], s["backward"], s["forward"]) > 0
            assert s["overhead"] > 0
            d = u.to_dict()["split_ms"]
            assert d["derivatives"] == pytest.approx(1e3 * s["derivatives"], rel=1e-15)


def test_the_cpu_clock_is_read_outside_the_measured_update_time(tiny, monkeypatch) -> None:
    """``time.process_time`` is a system call (measured: 1 µs idle, up to ms on this loaded
    2-core machine, where the scheduler runs others at its return), and the measured
    solve time is the delay of ``delay="measured"``: planted, a CPU clock read that costs
    1 s of wall clock; no update's solve time holds it."""
    import time as real

    from rh5opt.mpc import controller as module
    from rh5opt.mpc.controller import MPCController, MPCSettings

    class Clock:
        offset = 0.0

        def perf_counter(self):
            return real.perf_counter() + self.offset

        def process_time(self):
            self.offset += 1.0
            return real.process_time()

    monkeypatch.setattr(module, "time", Clock())
    plan, ev = tiny
    nq, nv = plan.problem.robot.model.nq, plan.problem.robot.model.nv
    joints = np.arange(nv - 6)
    for coarse in (None, (1, 2)):
        from rh5opt.mpc.coarse import coarse_setting

        settings = MPCSettings(0.09, 200.0, 1, 0.002, th_stop=1e-10, coarse=coarse_setting(coarse))
        controller = MPCController(ev, plan, settings, joints, joints, joints, nv - 6, 1e-3)
        controller.start(0.0, plan.xs[0])
        for k in range(11):
            x = plan.xs[plan.nearest_knot(k * 1e-3)]
            controller.torques(k, k * 1e-3, x[:nq], x[nq:], np.zeros(nv - 6))
        assert len(controller.updates) == 3
        assert all(u.solve_time_s < 0.5 for u in controller.updates), controller.updates


def test_a_continued_plan_outside_the_control_bounds_is_said_to_be_so(tiny) -> None:
    """The reference solve's failure names a plan whose controls exceed the bounds the
    window solves keep (an FDDP plan of Crocoddyl's quadruped jump: box-FDDP then clips every
    trial of the continued plan and diverges); a plan within them gets no such hint."""
    from dataclasses import replace

    from rh5opt.mpc.horizon import control_bounds_hint

    plan, ev = tiny
    assert control_bounds_hint(plan, ev) == ""
    t = next(t for t in range(plan.motion_T) if ev.bounded[t] and plan.us[t].size)
    us = [u.copy() for u in plan.us]
    us[t][0] = ev.u_ub[t][0] + 7.5
    hint = control_bounds_hint(replace(plan, us=us), ev)
    assert f"by up to 7.5 at knot {t}" in hint and "solver.name=box-fddp" in hint
