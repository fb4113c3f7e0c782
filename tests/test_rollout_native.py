"""The native line-search rollout (rh5opt.runtime.rollout) against the Python loop.

Oracle: ``DDP._forward_pass``'s Python loop (the rollout kernel runs inside the
reference solvers' loop through the harness of tests/kernel_solvers.py) (Pinocchio's integrate/difference, numpy
gains, the evaluator's ``calc_knot``), which tests/test_solvers.py checks against
Crocoddyl. The C rollout calls the same compiled knot functions; only the rounding of
``K dx`` and of the SE(3) geometry (CasADi-generated instead of Pinocchio) differs, so:

- one trial from the same data: states, controls, cost and FDDP's gap model agree to 1e-11 (relative to the largest entry; measured up to 1.2e-12: the
  feedback gains, entries up to ~1e3, amplify the 1e-16 differences of dx); the rollout
  cache then holds exactly (bitwise) what ``calc_knot`` records at the native trial;
- whole solves: the same iterations, step lengths and status, and per-iteration costs to
  1e-9 relative. Not tighter because this problem amplifies rounding: perturbing the
  guess's controls by 1e-16 relative moves the Python path's own per-iteration costs by
  up to 1.7e-10 (measured on walk-short, box-FDDP), and native vs Python differ by 2.3e-10;
- a trial producing NaN fails at the same knot with the same message.
"""

from __future__ import annotations


import numpy as np
import pytest

from rh5opt.compiled import CompiledProblem
from tests.native_cases import _runtime_builds, effort, unbounded  # noqa: F401  (fixtures)
from rh5opt.solvers import DDP, FDDP, BoxFDDP, NativeFDDP, make_solver
from rh5opt.solvers.ddp import _ForwardFailure
from rh5opt.runtime.library import compiler_present
from rh5opt.runtime.rollout import NativeRollout
from tests.kernel_solvers import kernel_solver


TRIAL_RTOL = 1e-11
SOLVE_RTOL = 1e-9

# Where a compiler exists the runtime must build: a broken kernel fails these tests (the
# solvers then raise NativeUnavailable with the compiler's message), it does not skip them.
pytestmark = pytest.mark.skipif(not compiler_present(), reason="no C compiler here")


def _guess(ev: CompiledProblem):
    prob = ev.problem
    xs = [prob.x0.copy() for _ in range(prob.T + 1)]
    return xs, prob.quasi_static_controls(xs)


def _rel(a, b) -> float:
    a = np.concatenate([np.ravel(x) for x in a])
    b = np.concatenate([np.ravel(x) for x in b])
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-300))


def _solver_after(cls, ev, iterations: int):
    """A solver with the gains of its iteration ``iterations`` (Python trials throughout)."""
    xs, us = _guess(ev)
    solver = kernel_solver(cls)(ev, th_stop=1e-7)
    rollout = solver.rollout
    assert isinstance(rollout, NativeRollout)
    solver.rollout = None
    solver.solve(xs, us, max_iter=iterations, init_reg=0.1)
    # solve() ended with the accepted trial; redo the direction at that point.
    solver._compute_direction(True, {"calc_diff": 0.0, "backward": 0.0, "forward": 0.0}, [0, 0])
    solver._prepare_expected_improvement()
    return solver, rollout


def _snapshot_cache(ev):
    return [tuple(np.copy(a) for a in (g.seen_x, g.seen_u, g.seen_xnext, g.seen_cost,
                                       g.seen_d, g.seen)) for g in ev.groups]


def _clear_cache(ev):
    for g in ev.groups:
        for a in (g.seen_x, g.seen_u, g.seen_xnext, g.seen_cost, g.seen_d):
            a[:] = np.nan
        g.seen[:] = False


@pytest.mark.parametrize("cls,bounds,iterations,feasible", [
    (BoxFDDP, "effort", 0, False),   # infeasible: the gaps are kept, gap model per trial
    (BoxFDDP, "effort", 3, True),    # feasible: box-QP gains, clipped controls
    (FDDP, "none", 0, False),
    (DDP, "none", 2, True),
])
def test_one_trial_matches_the_python_loop(cls, bounds, iterations, feasible, effort, unbounded):
    ev = effort if bounds == "effort" else unbounded
    solver, rollout = _solver_after(cls, ev, iterations)
    if cls is not DDP:
        assert solver.is_feasible == feasible
    for alpha in (1.0, 0.5, 0.0625):
        _clear_cache(ev)
        solver.rollout = None
        cost_py = solver._forward_pass(alpha)
        xs_py = [x.copy() for x in solver.xs_try]
        us_py = [u.copy() for u in solver.us_try]
        d_py = solver._expected_improvement()
        cache_py = _snapshot_cache(ev)
        _clear_cache(ev)
        solver.rollout = rollout
        cost_nat = solver._forward_pass(alpha)
        d_nat = solver._expected_improvement()
        assert abs(cost_nat - cost_py) <= TRIAL_RTOL * abs(cost_py)
        assert _rel(solver.xs_try, xs_py) <= TRIAL_RTOL
        assert _rel(solver.us_try, us_py) <= TRIAL_RTOL
        assert np.allclose(d_nat, d_py, rtol=TRIAL_RTOL, atol=TRIAL_RTOL * abs(d_py[1]))
        # The rollout cache holds exactly what calc_knot records at the native trial.
        cache_nat = _snapshot_cache(ev)
        _clear_cache(ev)
        for t in range(ev.T + 1):
            ev.calc_knot(t, solver.xs_try[t], solver.us_try[t] if t < ev.T else None)
        for got, want, py in zip(cache_nat, _snapshot_cache(ev), cache_py):
            assert py[5].all() and got[5].all()
            for a, b in zip(got, want):
                assert np.array_equal(a, b)
        if cls is BoxFDDP and feasible:
            for t, u in enumerate(solver.us_try):
                if solver._bounded[t]:
                    assert np.all(u >= solver.u_lb[t]) and np.all(u <= solver.u_ub[t])


def test_derivatives_at_a_native_trial_reuse_its_values(effort):
    solver, rollout = _solver_after(BoxFDDP, effort, 2)
    solver.rollout = rollout
    solver._forward_pass(0.5)
    xs, us = solver.xs_try, solver.us_try
    reused = effort.calc_diff_all(xs, us)
    _clear_cache(effort)
    fresh = effort.calc_diff_all(xs, us)
    for name in ("Fz", "Lz", "Lzz", "xnext"):
        assert _rel(getattr(reused, name), getattr(fresh, name)) <= TRIAL_RTOL, name
    assert np.array_equal(reused.cost, fresh.cost)


@pytest.mark.parametrize("cls,bounds", [(BoxFDDP, "effort"), (FDDP, "none"), (DDP, "none")])
def test_whole_solves_take_the_same_iterates(cls, bounds, effort, unbounded):
    ev = effort if bounds == "effort" else unbounded
    results = []
    for native in (False, True):
        xs, us = _guess(ev)
        solver = kernel_solver(cls)(ev, th_stop=1e-7, rollout=native)
        assert (solver.rollout is not None) == native
        results.append(solver.solve(xs, us, max_iter=60, init_reg=0.1))
    py, nat = results
    assert nat.status == py.status and nat.iterations == py.iterations
    assert [r.steplength for r in nat.log] == [r.steplength for r in py.log]
    assert [r.n_forward for r in nat.log] == [r.n_forward for r in py.log]
    assert [r.is_feasible for r in nat.log] == [r.is_feasible for r in py.log]
    for a, b in zip(nat.log, py.log):
        assert abs(a.cost - b.cost) <= SOLVE_RTOL * abs(b.cost)
    assert _rel(nat.us, py.us) <= 1e-6  # converged controls (th_stop 1e-7)


@pytest.mark.parametrize("knot", [0, 7])
@pytest.mark.parametrize("cls", [BoxFDDP, FDDP])
def test_nan_trial_fails_at_the_same_knot(cls, knot, effort):
    solver, rollout = _solver_after(cls, effort, 1)
    solver.us[knot] = solver.us[knot].copy()
    solver.us[knot][3] = np.nan
    messages = []
    for native in (False, True):
        solver.rollout = rollout if native else None
        with pytest.raises(_ForwardFailure) as info:
            solver._forward_pass(0.5)
        messages.append(str(info.value))
    assert messages[0] == messages[1] == f"cost not finite at knot {knot}"


def test_the_compiled_problem_is_solved_in_c_unless_the_reference_is_asked_for(effort):
    """The factory's choice on a compiled problem: the C solve; the Python reference (numpy
    passes, no kernels) when asked; the harness's rollout is the problem's one binding."""
    assert isinstance(make_solver(effort), NativeFDDP)
    assert type(make_solver(effort, implementation="python")) is BoxFDDP
    assert kernel_solver(BoxFDDP)(effort).rollout is effort.native_rollout()
