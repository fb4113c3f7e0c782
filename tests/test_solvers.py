"""Tests of rh5opt.solvers: DDP, FDDP and box-FDDP against exact oracles and Crocoddyl 3.2.

Oracles and tolerances:
- linear-quadratic problems: the KKT solution computed with numpy; one (unregularized)
  Newton step of DDP/FDDP reaches it to 1e-10 relative (machine precision times the
  conditioning of a ~150-variable KKT system);
- box QP: the exact minimizer found by enumerating active sets, to 1e-10;
- Crocoddyl's SolverDDP/SolverFDDP/SolverBoxFDDP on the same shooting problem and guess:
  same iteration count, same step lengths, same cost at every iteration to 1e-8 relative.
"""

from __future__ import annotations

import io
import itertools

import crocoddyl
import example_robot_data
import numpy as np
import pinocchio
import pytest

from rh5opt.solvers import (
    DDP,
    FDDP,
    BoxFDDP,
    KnotDerivatives,
    VerboseCallback,
    check_problem,
    solve_box_qp,
)
from rh5opt.solvers.crocoddyl_adapter import CrocoddylProblem

COST_RTOL = 1e-8  # per-iteration cost agreement with Crocoddyl (the brief's tolerance)


# --------------------------------------------------------------------------- helpers
class LQProblem:
    """Time-varying linear-quadratic knots on R^nx, written against the protocol only.

    Knot k: x+ = A_k x + B_k u + c_k, cost 0.5 z'H_k z + h_k'z with z = (x, u); knot 2 has
    no control (like an impulse knot).
    """

    def __init__(self, T: int = 12, nx: int = 4, seed: int = 0, nus=None) -> None:
        rng = np.random.default_rng(seed)
        self.T, self.nx, self.ndx = T, nx, nx
        self.nus = list(nus) if nus is not None else [2 if k != 2 else 0 for k in range(T)]
        self.x0 = rng.standard_normal(nx)
        self.A = [np.eye(nx) + 0.1 * rng.standard_normal((nx, nx)) for _ in range(T)]
        self.B = [rng.standard_normal((nx, n)) for n in self.nus]
        self.c = [0.1 * rng.standard_normal(nx) for _ in range(T)]
        self.H, self.h = [], []
        for n in self.nus + [0]:
            M = rng.standard_normal((nx + n, nx + n))
            self.H.append(M @ M.T / (nx + n) + 0.5 * np.eye(nx + n))
            self.h.append(rng.standard_normal(nx + n))
        self.u_lb = self.u_ub = None

    def integrate(self, x, dx):
        return x + dx

    def difference(self, x0, x1):
        return x1 - x0

    def _cost(self, k, x, u):
        z = x if k == self.T else np.concatenate([x, u])
        return 0.5 * z @ self.H[k] @ z + self.h[k] @ z

    def calc_knot(self, k, x, u):
        if k == self.T:
            return None, self._cost(k, x, None)
        return self.A[k] @ x + self.B[k] @ u + self.c[k], self._cost(k, x, u)

    def calc_all(self, xs, us):
        xn = [self.A[k] @ xs[k] + self.B[k] @ us[k] + self.c[k] for k in range(self.T)]
        costs = [self._cost(k, xs[k], us[k]) for k in range(self.T)]
        return xn, np.array(costs + [self._cost(self.T, xs[self.T], None)])

    def calc_diff_all(self, xs, us):
        xnext, cost = self.calc_all(xs, us)
        Fz = [np.hstack([self.A[k], self.B[k]]) for k in range(self.T)]
        Lz, Lzz = [], []
        for k in range(self.T + 1):
            z = xs[k] if k == self.T else np.concatenate([xs[k], us[k]])
            Lz.append(self.H[k] @ z + self.h[k])
            Lzz.append(self.H[k].copy())
        return KnotDerivatives(xnext=xnext, cost=cost, Fz=Fz, Lz=Lz, Lzz=Lzz)

    def kkt_solution(self):
        """Minimize the total cost subject to the dynamics and x_0 = x0 (numpy KKT solve)."""
        T, nx = self.T, self.nx
        xoff = [k * nx for k in range(T + 1)]
        uoff = list(np.cumsum([(T + 1) * nx] + self.nus))
        nw = uoff[-1]
        M, m = np.zeros((nw, nw)), np.zeros(nw)
        for k in range(T + 1):
            idx = list(range(xoff[k], xoff[k] + nx))
            if k < T:
                idx += list(range(uoff[k], uoff[k] + self.nus[k]))
            M[np.ix_(idx, idx)] += self.H[k]
            m[idx] += self.h[k]
        E, e = np.zeros(((T + 1) * nx, nw)), np.zeros((T + 1) * nx)
        E[:nx, :nx] = np.eye(nx)
        e[:nx] = self.x0
        for k in range(T):
            rows = slice((k + 1) * nx, (k + 2) * nx)
            E[rows, xoff[k + 1]:xoff[k + 1] + nx] = np.eye(nx)
            E[rows, xoff[k]:xoff[k] + nx] = -self.A[k]
            E[rows, uoff[k]:uoff[k] + self.nus[k]] = -self.B[k]
            e[rows] = self.c[k]
        kkt = np.block([[M, E.T], [E, np.zeros((E.shape[0], E.shape[0]))]])
        w = np.linalg.solve(kkt, np.concatenate([-m, e]))[:nw]
        xs = [w[xoff[k]:xoff[k] + nx] for k in range(T + 1)]
        us = [w[uoff[k]:uoff[k] + self.nus[k]] for k in range(T)]
        cost = 0.5 * w @ M @ w + m @ w
        return xs, us, cost


class CrocoddylRecorder(crocoddyl.CallbackAbstract):
    """Record Crocoddyl's per-iteration cost, step length and stopping quantity."""

    def __init__(self) -> None:
        crocoddyl.CallbackAbstract.__init__(self)
        self.costs, self.steps, self.stops = [], [], []

    def __call__(self, solver) -> None:
        self.costs.append(solver.cost)
        self.steps.append(solver.stepLength)
        self.stops.append(solver.stop)


def solve_with_crocoddyl(solver_cls, shooting_problem, xs, us, th_stop, is_feasible=False):
    solver = solver_cls(shooting_problem)
    solver.th_stop = th_stop
    recorder = CrocoddylRecorder()
    solver.setCallbacks([recorder])
    converged = solver.solve(list(xs), list(us), 100, is_feasible)
    return solver, recorder, converged


def assert_same_iterates(result, recorder, croc_converged):
    ours = np.array([r.cost for r in result.log])
    theirs = np.array(recorder.costs)
    assert len(ours) == len(theirs), (len(ours), len(theirs))
    assert result.converged == croc_converged
    assert [r.steplength for r in result.log] == recorder.steps
    np.testing.assert_allclose(ours, theirs, rtol=COST_RTOL, atol=0.0)


def unicycle_problem(T: int, bound: float | None) -> crocoddyl.ShootingProblem:
    running = crocoddyl.ActionModelUnicycle()
    running.costWeights = np.array([10.0, 1.0])
    if bound is not None:
        running.u_lb = -bound * np.ones(2)
        running.u_ub = bound * np.ones(2)
    terminal = crocoddyl.ActionModelUnicycle()
    terminal.costWeights = np.array([100.0, 1.0])
    return crocoddyl.ShootingProblem(np.array([-1.0, -1.0, 1.0]), [running] * T, terminal)


def arm_reaching_problem(robot: str, T: int, torque_fraction: float):
    """Crocoddyl's arm-manipulation example (forward dynamics + Euler), with torque bounds
    of ``torque_fraction`` times the URDF effort limits."""
    if robot == "kinova":
        frame, q_name, target = "j2s6s200_end_effector", "arm_up", [0.6, 0.2, 0.5]
    else:
        frame, q_name, target = "gripper_left_joint", "half_sitting", [0.0, 0.0, 0.4]
    model = example_robot_data.load(robot).model
    state = crocoddyl.StateMultibody(model)
    actuation = crocoddyl.ActuationModelFull(state)
    x0 = np.concatenate([model.referenceConfigurations[q_name], np.zeros(model.nv)])
    nu = state.nv
    goal = crocoddyl.CostModelResidual(state, crocoddyl.ResidualModelFramePlacement(
        state, model.getFrameId(frame), pinocchio.SE3(np.eye(3), np.array(target)), nu))
    x_reg = crocoddyl.CostModelResidual(state, crocoddyl.ResidualModelState(state, x0, nu))
    u_reg = crocoddyl.CostModelResidual(state, crocoddyl.ResidualModelControl(state, nu))
    running_costs, terminal_costs = crocoddyl.CostModelSum(state, nu), crocoddyl.CostModelSum(state, nu)
    running_costs.addCost("gripperPose", goal, 1.0)
    running_costs.addCost("xReg", x_reg, 1e-1)
    running_costs.addCost("uReg", u_reg, 1e-1)
    terminal_costs.addCost("gripperPose", goal, 1e3)
    dam = crocoddyl.DifferentialActionModelFreeFwdDynamics(state, actuation, running_costs)
    dam.u_lb = -torque_fraction * model.effortLimit
    dam.u_ub = torque_fraction * model.effortLimit
    running = crocoddyl.IntegratedActionModelEuler(dam, 1e-2)
    terminal = crocoddyl.IntegratedActionModelEuler(
        crocoddyl.DifferentialActionModelFreeFwdDynamics(state, actuation, terminal_costs), 0.0)
    problem = crocoddyl.ShootingProblem(x0, [running] * T, terminal)
    problem.nthreads = 1  # OpenMP threads only slow down 50 small knots
    xs = [x0.copy() for _ in range(T + 1)]
    us = list(problem.quasiStatic([x0.copy() for _ in range(T)]))
    return problem, xs, us, dam.u_lb.copy(), dam.u_ub.copy()


# ------------------------------------------------------------------ 1. LQ problems
@pytest.mark.parametrize("solver_cls", [DDP, FDDP, BoxFDDP])
def test_lq_one_newton_step_reaches_kkt_solution(solver_cls):
    """From an infeasible random guess, the first full step lands on the KKT optimum;
    the second iteration confirms it (Crocoddyl needs the step to start feasible)."""
    lq = LQProblem()
    xs_ref, us_ref, cost_ref = lq.kkt_solution()
    rng = np.random.default_rng(1)
    xs0 = [rng.standard_normal(lq.nx) for _ in range(lq.T + 1)]
    us0 = [rng.standard_normal(n) for n in lq.nus]
    solver = solver_cls(lq, reg_min=0.0)
    result = solver.solve(xs0, us0, init_reg=0.0)
    assert result.status == "converged"
    assert result.iterations == 2
    assert result.log[0].steplength == 1.0
    assert result.log[0].cost == pytest.approx(cost_ref, rel=1e-12)
    if solver_cls is not DDP:  # FDDP's model, gap terms included, is exact on an LQ problem
        assert result.log[0].dV == pytest.approx(result.log[0].dV_expected, rel=1e-9)
    scale = max(np.abs(np.concatenate(xs_ref + us_ref)).max(), 1.0)
    np.testing.assert_allclose(np.concatenate(result.xs), np.concatenate(xs_ref), atol=1e-10 * scale)
    np.testing.assert_allclose(np.concatenate(result.us), np.concatenate(us_ref), atol=1e-10 * scale)
    assert result.gap_norm < 1e-12 * scale
    assert result.cost == pytest.approx(cost_ref, rel=1e-12)


def test_lq_with_default_regularization_is_within_regularization_error():
    lq = LQProblem(seed=3)
    _, us_ref, cost_ref = lq.kkt_solution()
    result = FDDP(lq).solve()
    assert result.converged
    assert result.cost == pytest.approx(cost_ref, rel=1e-8)
    np.testing.assert_allclose(np.concatenate(result.us), np.concatenate(us_ref), atol=1e-7)


def test_lq_crocoddyl_lqr_model_matches_crocoddyl_fddp():
    """The adapter on Crocoddyl's own LQR action model: same iterates as SolverFDDP/DDP."""
    T, nx, nu = 15, 5, 3
    running = crocoddyl.ActionModelLQR(nx, nu, False)
    terminal = crocoddyl.ActionModelLQR(nx, nu, False)
    problem = crocoddyl.ShootingProblem(np.linspace(-1.0, 1.0, nx), [running] * T, terminal)
    xs = [np.ones(nx) for _ in range(T + 1)]
    us = [np.ones(nu) for _ in range(T)]
    for ours_cls, croc_cls in [(FDDP, crocoddyl.SolverFDDP), (DDP, crocoddyl.SolverDDP)]:
        _, rec, ok = solve_with_crocoddyl(croc_cls, problem, xs, us, th_stop=1e-9)
        result = ours_cls(CrocoddylProblem(problem)).solve(xs, us)
        assert_same_iterates(result, rec, ok)


def test_fddp_accepts_an_ascent_step_that_closes_the_gaps():
    """Guess at the unconstrained minimum (cost 0) but infeasible: any feasible trajectory
    costs more, so the first model predicts an increase (dVexp < 0); FDDP accepts it while
    infeasible (th_acceptnegstep), exactly as Crocoddyl does on the same LQR model."""
    nx, nu, T = 4, 2, 12
    rng = np.random.default_rng(0)
    A = np.eye(nx) + 0.1 * rng.standard_normal((nx, nx))
    B = rng.standard_normal((nx, nu))
    M = rng.standard_normal((nx + nu, nx + nu))
    H = M @ M.T / (nx + nu) + 0.5 * np.eye(nx + nu)
    lqr = crocoddyl.ActionModelLQR(A, B, H[:nx, :nx], H[nx:, nx:], H[:nx, nx:],
                                   np.zeros(nx), np.zeros(nx), np.zeros(nu))
    problem = crocoddyl.ShootingProblem(np.ones(nx), [lqr] * T, lqr)
    xs, us = [np.zeros(nx)] * (T + 1), [np.zeros(nu)] * T
    _, rec, ok = solve_with_crocoddyl(crocoddyl.SolverFDDP, problem, xs, us, th_stop=1e-9)
    result = FDDP(CrocoddylProblem(problem)).solve(xs, us)
    assert result.log[0].dV_expected < 0 and result.log[0].accepted
    assert result.log[0].steplength == 1.0 and result.log[0].cost > 1.0
    assert_same_iterates(result, rec, ok)


# -------------------------------------------------------------------- box QP oracle
def _box_qp_by_enumeration(H, q, lb, ub):
    """Exact minimizer of a strictly convex box QP: try every active set, keep the KKT one."""
    n = q.size
    for pattern in itertools.product((0, 1, 2), repeat=n):  # free, at lb, at ub
        x = np.where(np.array(pattern) == 1, lb, np.where(np.array(pattern) == 2, ub, 0.0))
        free = np.array([p == 0 for p in pattern])
        if free.any():
            rhs = -(q[free] + H[np.ix_(free, ~free)] @ x[~free])
            x[free] = np.linalg.solve(H[np.ix_(free, free)], rhs)
        g = H @ x + q
        tol = 1e-12
        if np.any(x < lb - tol) or np.any(x > ub + tol):
            continue
        at_lb, at_ub = np.array(pattern) == 1, np.array(pattern) == 2
        if np.all(g[at_lb] >= -tol) and np.all(g[at_ub] <= tol):
            return x
    raise AssertionError("no KKT point found")


@pytest.mark.parametrize("seed", range(8))
def test_box_qp_matches_active_set_enumeration(seed):
    rng = np.random.default_rng(seed)
    n = 4
    M = rng.standard_normal((n, n))
    H = M @ M.T + 0.1 * np.eye(n)
    q = 3.0 * rng.standard_normal(n)
    lb, ub = -rng.uniform(0.1, 1.0, n), rng.uniform(0.1, 1.0, n)
    x_ref = _box_qp_by_enumeration(H, q, lb, ub)
    sol = solve_box_qp(H, q, lb, ub, rng.standard_normal(n), th_grad=1e-12)
    np.testing.assert_allclose(sol.x, x_ref, atol=1e-10)
    assert np.all(sol.x >= lb) and np.all(sol.x <= ub)
    assert sorted(sol.free.tolist() + sol.clamped.tolist()) == list(range(n))
    if sol.free.size:  # the factor really is that of the free block
        Hff = H[np.ix_(sol.free, sol.free)]
        np.testing.assert_allclose(sol.solve_free(Hff), np.eye(sol.free.size), atol=1e-10)


@pytest.mark.parametrize("seed", range(4))
def test_box_qp_interior_shortcut_equals_the_iterations(seed):
    """With the minimizer inside the box, a warm start inside takes the shortcut and one on
    a bound runs the projected-Newton iterations; both give the exact minimizer."""
    rng = np.random.default_rng(seed)
    n = 5
    M = rng.standard_normal((n, n))
    H = M @ M.T + 0.1 * np.eye(n)
    q = rng.standard_normal(n)
    x_star = np.linalg.solve(H, -q)
    lb, ub = x_star - rng.uniform(0.5, 1.0, n), x_star + rng.uniform(0.5, 1.0, n)
    shortcut = solve_box_qp(H, q, lb, ub, x_star + 0.1 * (ub - x_star))
    iterated = solve_box_qp(H, q, lb, ub, lb.copy(), th_grad=1e-12)
    assert shortcut.iterations == 1 and iterated.iterations > 1
    for sol in (shortcut, iterated):
        np.testing.assert_allclose(sol.x, x_star, rtol=0, atol=1e-12 * np.abs(x_star).max())
        assert sol.clamped.size == 0


# ------------------------------------------------------------ 2. unicycle with bounds
def test_unicycle_box_fddp_matches_crocoddyl_and_respects_bounds():
    T, bound = 30, 0.3
    problem = unicycle_problem(T, bound)
    xs = [problem.x0.copy() for _ in range(T + 1)]
    us = [np.zeros(2) for _ in range(T)]
    croc, rec, ok = solve_with_crocoddyl(crocoddyl.SolverBoxFDDP, problem, xs, us, th_stop=1e-9)
    ours = BoxFDDP(CrocoddylProblem(problem), th_stop=1e-9)
    worst = []
    ours.callbacks.append(lambda r: worst.append(max(np.abs(u).max() for u in ours.us)))
    result = ours.solve(xs, us)
    assert_same_iterates(result, rec, ok)
    assert result.converged
    assert max(worst) <= bound  # every iterate, not only the last, stays inside the box
    assert max(np.abs(u).max() for u in result.us) == pytest.approx(bound)  # bounds active
    np.testing.assert_allclose(np.concatenate(result.us), np.concatenate(croc.us), atol=1e-7)
    # without bounds the optimum is cheaper: the bounds matter
    free = FDDP(CrocoddylProblem(unicycle_problem(T, None))).solve(xs, us)
    assert free.cost < 0.2 * result.cost


def test_unicycle_fddp_and_ddp_match_crocoddyl():
    T = 30
    problem = unicycle_problem(T, None)
    xs = [problem.x0.copy() for _ in range(T + 1)]
    us = [np.zeros(2) for _ in range(T)]
    for ours_cls, croc_cls in [(FDDP, crocoddyl.SolverFDDP), (DDP, crocoddyl.SolverDDP)]:
        _, rec, ok = solve_with_crocoddyl(croc_cls, problem, xs, us, th_stop=1e-9)
        assert_same_iterates(ours_cls(CrocoddylProblem(problem)).solve(xs, us), rec, ok)


# ---------------------------------------------------------- 3. multibody arm reaching
@pytest.mark.parametrize(
    "robot, torque_fraction, ours_cls, croc_cls",
    [
        ("kinova", 0.2, FDDP, crocoddyl.SolverFDDP),
        ("kinova", 0.2, BoxFDDP, crocoddyl.SolverBoxFDDP),
        ("talos_arm", 1.0, FDDP, crocoddyl.SolverFDDP),
        ("talos_arm", 1.0, BoxFDDP, crocoddyl.SolverBoxFDDP),
        ("talos_arm", 1.0, DDP, crocoddyl.SolverDDP),
    ],
)
def test_arm_reaching_matches_crocoddyl(robot, torque_fraction, ours_cls, croc_cls):
    """kinova has continuous joints (nq = 9 != nv = 6): the manifold ops are exercised."""
    problem, xs, us, u_lb, u_ub = arm_reaching_problem(robot, 50, torque_fraction)
    th_stop = 1e-7
    croc, rec, ok = solve_with_crocoddyl(croc_cls, problem, xs, us, th_stop)
    result = ours_cls(CrocoddylProblem(problem), th_stop=th_stop).solve(xs, us)
    assert ok and result.converged
    assert_same_iterates(result, rec, ok)
    assert result.cost == pytest.approx(croc.cost, rel=COST_RTOL)
    np.testing.assert_allclose(np.concatenate(result.us), np.concatenate(croc.us), rtol=0, atol=1e-6)
    if ours_cls is BoxFDDP:
        U = np.array(result.us)
        assert np.all(U >= u_lb) and np.all(U <= u_ub)
        assert np.any(np.isclose(U, u_lb) | np.isclose(U, u_ub))  # some bound is active


def test_arm_with_too_tight_bounds_fails_like_crocoddyl():
    """At 10 % of the effort limits Crocoddyl's box-FDDP gives up after 17 iterations
    (regularization at its maximum); ours takes the same iterates and gives up alike."""
    problem, xs, us, _, _ = arm_reaching_problem("kinova", 50, 0.1)
    croc, rec, ok = solve_with_crocoddyl(crocoddyl.SolverBoxFDDP, problem, xs, us, 1e-7)
    result = BoxFDDP(CrocoddylProblem(problem), th_stop=1e-7).solve(xs, us)
    assert not ok and croc.preg == 1e9
    assert result.status == "regularization_limit" and "reg_max = 1e+09" in result.message
    assert_same_iterates(result, rec, ok)


# ---------------------------------------------- 4. warm start, bad guesses, NaN problems
def test_warm_start_from_solution_stops_at_once():
    th_stop = 1e-7
    problem, xs, us, _, _ = arm_reaching_problem("kinova", 30, 0.2)
    adapter = CrocoddylProblem(problem)
    for solver_cls in (FDDP, BoxFDDP):
        first = solver_cls(adapter, th_stop=th_stop).solve(xs, us)
        assert first.converged and first.is_feasible and first.gap_norm == 0.0
        warm = [solver_cls(adapter, th_stop=th_stop).solve(first.xs, first.us, is_feasible=True),
                # or let exactly closed gaps count as feasible (Crocoddyl <= 2's rule)
                solver_cls(adapter, th_stop=th_stop, th_gaptol=1e-16).solve(first.xs, first.us)]
        for again in warm:
            assert again.converged and again.iterations == 1
            assert 0.0 <= first.cost - again.cost <= th_stop  # a step of expected size < th_stop


def test_warm_start_flagged_infeasible_behaves_like_crocoddyl():
    """By default (th_gaptol = 0) only the is_feasible flag and full steps make an iterate
    feasible, as in Crocoddyl 3.2: a solution passed back flagged infeasible makes FDDP take
    a second iteration and box-FDDP (which ignores the bounds in its backward pass while
    infeasible) wander off for many; ours takes exactly Crocoddyl's iterates."""
    th_stop = 1e-7
    problem, xs, us, _, _ = arm_reaching_problem("kinova", 30, 0.2)
    adapter = CrocoddylProblem(problem)
    for ours_cls, croc_cls in [(FDDP, crocoddyl.SolverFDDP), (BoxFDDP, crocoddyl.SolverBoxFDDP)]:
        first = ours_cls(adapter, th_stop=th_stop).solve(xs, us)
        _, rec, ok = solve_with_crocoddyl(croc_cls, problem, first.xs, first.us, th_stop)
        flagged = ours_cls(adapter, th_stop=th_stop).solve(first.xs, first.us)
        assert_same_iterates(flagged, rec, ok)
        assert flagged.iterations == 2 if ours_cls is FDDP else flagged.iterations > 2


@pytest.mark.parametrize("which", ["xs", "us"])
def test_nan_in_guess_raises_naming_the_knot(which):
    lq = LQProblem()
    xs = [lq.x0.copy() for _ in range(lq.T + 1)]
    us = [np.zeros(n) for n in lq.nus]
    (xs if which == "xs" else us)[5][1] = np.nan
    with pytest.raises(ValueError, match=rf"{which}_init\[5\] \(knot 5\).*entries \[1\]"):
        FDDP(lq).solve(xs, us)


def test_guess_of_wrong_size_raises():
    lq = LQProblem()
    with pytest.raises(ValueError, match=r"xs_init has 3 entries, expected 13"):
        FDDP(lq).solve([lq.x0] * 3, None)
    with pytest.raises(ValueError, match=r"us_init\[0\] has 3 entries, expected 2"):
        FDDP(lq).solve(None, [np.zeros(3)] + [np.zeros(n) for n in lq.nus[1:]])


class _PoisonedDerivatives(LQProblem):
    """An LQ problem whose derivatives at one knot become NaN from the second linearization."""

    def __init__(self, knot: int, field: str) -> None:
        super().__init__()
        self.knot, self.field, self.calls = knot, field, 0

    def calc_diff_all(self, xs, us):
        D = super().calc_diff_all(xs, us)
        self.calls += 1
        if self.calls >= 2:
            getattr(D, self.field)[self.knot][0] = np.nan
        return D


@pytest.mark.parametrize("field, knot", [("Fz", 4), ("Lzz", 7), ("Lz", 12)])
def test_non_finite_derivatives_give_status_nan(field, knot):
    problem = _PoisonedDerivatives(knot, field)
    result = FDDP(problem).solve()
    assert result.status == "nan" and not result.converged
    where = "terminal knot" if knot == problem.T else f"knot {knot}"
    assert f"non-finite {field} at {where}" in result.message
    assert result.iterations == 1  # the first iteration was fine; we stop at the poisoned one
    assert all(np.isfinite(x).all() for x in result.xs)  # the last good iterate is returned


def test_non_finite_initial_cost_gives_status_nan():
    class NaNCost(LQProblem):
        def calc_diff_all(self, xs, us):
            D = super().calc_diff_all(xs, us)
            D.cost[3] = np.nan
            return D

    result = DDP(NaNCost()).solve()
    assert result.status == "nan" and result.iterations == 0
    assert "non-finite cost at knot 3" in result.message


@pytest.mark.parametrize("poison", ["cost", "state"])
def test_nan_in_a_trial_rollout_rejects_that_step(poison):
    """A trial rollout that returns NaN (e.g. a simulation blowing up) is rejected and the
    line search backtracks, as in Crocoddyl; the NaN never reaches the result."""

    class Fragile(LQProblem):
        calls_at_knot_5 = 0

        def calc_knot(self, k, x, u):
            xn, c = super().calc_knot(k, x, u)
            if k == 5:
                self.calls_at_knot_5 += 1
                if self.calls_at_knot_5 == 1:  # only the very first trial
                    if poison == "cost":
                        c = np.nan
                    else:
                        xn = np.full_like(xn, np.nan)
            return xn, c

    problem = Fragile()
    _, _, cost_ref = problem.kkt_solution()
    result = FDDP(problem).solve()
    assert result.log[0].n_forward == 2 and result.log[0].steplength == 0.5
    assert result.converged
    assert result.cost == pytest.approx(cost_ref, rel=1e-8)
    assert all(np.isfinite(x).all() for x in result.xs)


# -------------------------------------------------------------------- odds and ends
def test_log_timings_and_verbose_callback():
    lq = LQProblem()
    out = io.StringIO()
    result = FDDP(lq, callbacks=[VerboseCallback(stream=out)]).solve()
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("iter") and len(lines) == 1 + result.iterations
    for r in result.log:
        assert r.t_calc_diff >= 0 and r.t_backward > 0 and r.t_forward > 0
        assert r.n_backward >= 1 and r.n_forward >= 1
    assert set(result.timings) == {"calc_diff", "backward", "forward", "final_eval", "total"}
    assert result.timings["total"] >= sum(r.t_total for r in result.log)


def test_knot_derivatives_from_blocks_round_trip():
    lq = LQProblem(T=3, nus=[2, 0, 1])
    xs = [np.arange(4.0) + k for k in range(4)]
    us = [np.ones(n) for n in lq.nus]
    D = lq.calc_diff_all(xs, us)
    E = KnotDerivatives.from_blocks(
        xnext=D.xnext, cost=D.cost, Fx=D.Fx, Fu=D.Fu, Lx=D.Lx, Lu=D.Lu,
        Lxx=D.Lxx, Lxu=D.Lxu, Luu=D.Luu)
    for a, b in zip(D.Fz + D.Lz + D.Lzz, E.Fz + E.Lz + E.Lzz):
        np.testing.assert_array_equal(a, b)
    assert D.first_non_finite() is None


def test_check_problem_rejects_inconsistent_bounds():
    lq = LQProblem(T=3, nus=[2, 2, 2])
    lq.u_lb = [np.zeros(2)] * 3
    lq.u_ub = [np.ones(2), np.ones(2), np.array([1.0, -1.0])]
    with pytest.raises(ValueError, match=r"u_lb\[2\]\[1\] = 0.0 exceeds u_ub\[2\]\[1\] = -1.0"):
        check_problem(lq)
    lq.u_ub = [np.ones(2)] * 2
    with pytest.raises(ValueError, match=r"len\(u_ub\) = 2 but T = 3"):
        BoxFDDP(lq)
