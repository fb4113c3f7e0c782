"""The whole FDDP / box-FDDP solve in one C call (:class:`rh5opt.solvers.NativeFDDP` on
rh5opt.runtime.whole_solve) against the numpy reference solvers (``FDDP``, ``BoxFDDP``: numpy
backward pass, box QP and Python rollout, Pinocchio's state geometry), on the shortened W2
case (tests/data/walk-short.toml).

Oracle and tolerances: the reference solvers follow Crocoddyl 3.2 (tests/test_solvers.py).
The C solve must take the same iterations (count, step lengths, feasibility, status) and
reach the same cost to 1e-9 relative per iteration; the returned trajectory is compared to
1e-9 (states) and 1e-6 (controls, whose differences the feedback gains amplify: measured
8e-14 and 8e-12), as in tests/test_rollout_native.py.
"""

from __future__ import annotations

import ctypes
import threading

import numpy as np
import pytest

from rh5opt.compiled import CompiledProblem
from rh5opt.runtime.library import compiler_present
from rh5opt.runtime.whole_solve import NativeSolver
from tests.native_cases import _runtime_builds, effort, unbounded  # noqa: F401  (fixtures)
from rh5opt.solvers import FDDP, BoxFDDP, NativeFDDP, SolverSettings, make_solver

COST_RTOL = 1e-9

pytestmark = pytest.mark.skipif(not compiler_present(), reason="no C compiler here")


def _guess(ev: CompiledProblem, gaps: bool = False):
    """``[x0] * (T + 1)`` and quasi-static controls (a rollout, nearly), or with ``gaps``
    joint velocities that make every knot's gap non-zero (FDDP's infeasible branch)."""
    xs = [ev.problem.x0.copy() for _ in range(ev.T + 1)]
    us = ev.problem.quasi_static_controls(xs)
    if gaps:
        nq = ev.nx - ev.ndx // 2
        rng = np.random.default_rng(3)
        for x in xs[1:]:
            x[nq + 6:] += 0.3 * rng.standard_normal(ev.nx - nq - 6)
    return xs, us


def _max_abs(a, b) -> float:
    return max(float(np.abs(x - y).max(initial=0.0)) for x, y in zip(a, b))


@pytest.mark.parametrize("cls,bounds,init_reg,gaps", [(BoxFDDP, "effort", None, False),
                                                      (BoxFDDP, "effort", 0.1, True),
                                                      (FDDP, "none", 0.1, True)])
def test_whole_solve_takes_the_reference_iterates(cls, bounds, init_reg, gaps, effort,
                                                  unbounded):
    ev = effort if bounds == "effort" else unbounded
    xs, us = _guess(ev, gaps)
    seen = []
    kind = "box-fddp" if cls is BoxFDDP else "fddp"
    native = make_solver(ev, SolverSettings(kind=kind, th_stop=1e-7), callbacks=[seen.append])
    assert isinstance(native, NativeFDDP)  # the factory's choice on a compiled problem
    nat = native.solve(xs, us, max_iter=60, init_reg=init_reg)
    assert "native_solve" in nat.timings  # one C call made the iterations
    reference = cls(ev, th_stop=1e-7)
    ref = reference.solve(xs, us, max_iter=60, init_reg=init_reg)
    assert nat.status == ref.status == "converged"
    assert nat.iterations == ref.iterations and len(nat.log) == len(ref.log)
    assert [r.steplength for r in nat.log] == [r.steplength for r in ref.log]
    assert [r.n_forward for r in nat.log] == [r.n_forward for r in ref.log]
    assert [r.n_backward for r in nat.log] == [r.n_backward for r in ref.log]
    assert [r.is_feasible for r in nat.log] == [r.is_feasible for r in ref.log]
    assert [r.preg for r in nat.log] == [r.preg for r in ref.log]
    if gaps:  # the first iteration linearized an infeasible guess (FDDP's gap terms)
        assert nat.log[0].gap_norm > 1e-3
    for a, b in zip(nat.log, ref.log):
        assert abs(a.cost - b.cost) <= COST_RTOL * abs(b.cost)
        assert abs(a.stop - b.stop) <= 1e-6 * abs(b.stop) + 1e-12
    assert abs(nat.cost - ref.cost) <= COST_RTOL * abs(ref.cost)
    assert abs(nat.gap_norm - ref.gap_norm) <= 1e-12
    assert _max_abs(nat.xs, ref.xs) <= 1e-9
    assert _max_abs(nat.us, ref.us) <= 1e-6
    assert [r.iteration for r in seen] == list(range(nat.iterations))  # callbacks after
    # The iteration log's pass times are measured inside the C solve: each pass that ran
    # took time, and together they fit in the one C call (not a speed check: an accounting
    # one, the three columns `rh5opt solve` prints).
    for r in nat.log:
        assert r.t_backward > 0 and r.t_forward > 0, r
    assert nat.log[0].t_calc_diff > 0
    assert sum(r.t_calc_diff + r.t_backward + r.t_forward for r in nat.log) <= nat.timings["native_solve"]
    # The feedback policy and value function of the last backward pass (what an MPC applies),
    # as the Python loop leaves them on the solver.
    for name in ("K", "k", "Vx", "Vxx"):
        mine, theirs = getattr(native, name), getattr(reference, name)
        scale = max(float(np.abs(b).max(initial=0.0)) for b in theirs) or 1.0
        assert _max_abs(mine, theirs) <= 1e-6 * scale, name
    assert max(float(np.abs(K).max(initial=0.0)) for K in native.K) > 0


def test_parameters_set_on_the_problem_reach_the_next_solve(effort):
    xs, us = _guess(effort)
    solver = NativeFDDP(effort, SolverSettings(th_stop=1e-7))
    before = solver.solve(xs, us, max_iter=3)
    p = effort.knot_parameters(effort.T)
    try:
        effort.set_knot_parameters(effort.T, p * 0.9 + 0.01)
        after = solver.solve(xs, us, max_iter=3)
        ref = BoxFDDP(effort, th_stop=1e-7).solve(xs, us, max_iter=3)
    finally:
        effort.set_knot_parameters(effort.T, p)
    assert abs(after.cost - before.cost) > 1e-6 * abs(before.cost)
    assert abs(after.cost - ref.cost) <= COST_RTOL * abs(ref.cost)


def _fresh_solver(ev: CompiledProblem) -> NativeSolver:
    view = ev.native()
    return NativeSolver(view, SolverSettings(th_stop=1e-7).runtime_settings(), log_capacity=60)


def test_nan_in_x0_or_warm_start_is_an_error_status_not_a_crash(effort):
    solver = _fresh_solver(effort)
    lib, h = solver.lib, solver._handle
    x0 = effort.x0.copy()
    x0[3] = np.nan
    assert lib.rh5_solver_set_x0(h, x0.ctypes.data) == -1
    xs = np.tile(effort.x0, (effort.T + 1, 1))
    xs[5, 2] = np.inf
    us = np.zeros(max(solver.nu_total, 1))
    assert lib.rh5_solver_warm_start(h, xs.ctypes.data, us.ctypes.data, 0) == -1
    us[0] = np.nan
    assert lib.rh5_solver_warm_start(h, None, us.ctypes.data, 0) == -1
    assert lib.rh5_solver_solve(h, 5, ctypes.c_double(np.nan)) == -1  # NaN init_reg
    with pytest.raises(ValueError, match="non-finite"):
        solver.solve(list(xs), [np.zeros(n) for n in solver.nus], is_feasible=False,
                     max_iter=3, init_reg=0.1)
    with pytest.raises(ValueError, match=r"us_init\[0\].*non-finite"):
        NativeFDDP(effort).solve(None, [np.full(n, np.nan) for n in solver.nus])


def test_two_instances_in_two_threads_equal_each_alone(effort):
    """Different x0 (a shifted base height) in two threads at once vs each solved alone."""
    xs, us = _guess(effort)
    starts = [effort.x0.copy(), effort.x0.copy()]
    starts[1][2] += 0.01
    alone = []
    for x0 in starts:
        alone.append(_fresh_solver(effort).solve(xs, us, is_feasible=False, max_iter=30,
                                                 init_reg=0.1, x0=x0))
    solvers = [_fresh_solver(effort) for _ in starts]
    together: list = [None, None]

    def run(i):
        together[i] = solvers[i].solve(xs, us, is_feasible=False, max_iter=30, init_reg=0.1,
                                       x0=starts[i])

    threads = [threading.Thread(target=run, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert alone[0].cost != alone[1].cost
    for a, b in zip(alone, together):
        assert a.iterations == b.iterations and a.status == b.status
        assert a.cost == b.cost and np.array_equal(a.xs, b.xs) and np.array_equal(a.us, b.us)


def test_two_lane_derivatives_give_the_one_lane_iterates_bit_for_bit():
    """threads=2: the knots' derivatives and assembly run in two lanes (even and odd knots,
    one of them on a second thread) inside the one C call; every knot is computed as in one
    lane, so iterations, costs, trajectories and gains are identical, not merely close."""
    from tests.native_cases import SHORT, load_case

    problem = load_case(SHORT).build()
    runs = []
    for threads in (1, 2):
        ev = CompiledProblem(problem, threads=threads, verbose=False)
        assert ev.native().threads == threads
        xs, us = _guess(ev)
        solver = NativeFDDP(ev, SolverSettings(th_stop=1e-7))
        runs.append((solver.solve(xs, us, max_iter=40), solver))
    (one, s1), (two, s2) = runs
    assert "native_solve" in two.timings  # the whole C solve, not the Python loop
    assert one.iterations == two.iterations and one.iterations > 3
    assert [r.cost for r in one.log] == [r.cost for r in two.log]
    assert all(np.array_equal(a, b) for a, b in zip(one.xs, two.xs))
    assert all(np.array_equal(a, b) for a, b in zip(one.us, two.us))
    assert all(np.array_equal(a, b) for a, b in zip(s1.K, s2.K))


def _solve_with(ev: CompiledProblem, view, xs, us):
    solver = NativeSolver(view, SolverSettings(th_stop=1e-7).runtime_settings(), log_capacity=40)
    out = solver.solve(xs, us, is_feasible=False, max_iter=40, init_reg=0.1)
    return out, solver.gains()


def test_the_assembly_reads_only_the_blocks_nonzero_patterns_and_keeps_the_iterates(effort):
    """Each structure's binding carries the pattern of the entries of its derivative blocks
    that may be nonzero (rh5_structure.pattern, from the symbolic function), and the C
    assembly reads only those. Oracles: (1) at random inputs the compiled diff writes exact
    zeros everywhere outside the patterns; (2) the solve reading by the patterns equals the
    one reading every entry (patterns left out) bit for bit: iterations, costs, trajectory,
    gains; (3) with H_zz's pattern emptied the solve changes, so the patterns are what the
    C code reads (not a path that ignores them)."""
    import dataclasses

    view = effort.native()
    assert all(s.patterns is not None and set(s.patterns) == set(s.blocks)
               for s in view.structures)
    rng = np.random.default_rng(5)
    read = total = 0
    for g in effort.groups:
        F = g.functions
        for _ in range(3):
            args = [rng.standard_normal(F.diff.size1_in(j)) for j in range(F.diff.n_in())]
            for j, value in enumerate(F.diff(*args)):
                name = F.diff.name_out(j)
                rows, cols = F.diff.size_out(j)
                pat = F.patterns[name]
                inside = np.zeros((rows, cols), dtype=bool)
                for c in range(cols):
                    inside[pat[cols + 1 + pat[c]:cols + 1 + pat[c + 1]], c] = True
                dense = np.asarray(value).reshape((rows, cols), order="F")
                assert not np.any(dense[~inside]), (F.kind, name)
        read += sum(len(p) - F.diff.size_out(n)[1] - 1 for n, p in F.patterns.items())
        total += sum(F.diff.numel_out(j) for j in range(F.diff.n_out()))
    assert read < 0.4 * total  # what the patterns save: W2's structures ~25 % read
    xs, us = _guess(effort)
    whole = dataclasses.replace(view, structures=[dataclasses.replace(s, patterns=None)
                                                  for s in view.structures])
    (a, Ka), (b, Kb) = _solve_with(effort, view, xs, us), _solve_with(effort, whole, xs, us)
    assert a.iterations == b.iterations > 3 and a.status == b.status
    assert [r["cost"] for r in a.log] == [r["cost"] for r in b.log]
    assert np.array_equal(a.xs, b.xs) and np.array_equal(a.us, b.us)
    assert all(np.array_equal(x, y) for x, y in zip(Ka, Kb))

    def no_cost_hessian(s):
        cols = (2 * s.nv + s.nu) if s.kind != "terminal" else 2 * s.nv
        return dataclasses.replace(s, patterns={**s.patterns, "H_zz": (0,) * (cols + 1)})

    planted = dataclasses.replace(view, structures=[no_cost_hessian(s) for s in view.structures])
    c, _ = _solve_with(effort, planted, xs, us)
    assert [r["cost"] for r in c.log] != [r["cost"] for r in a.log]
