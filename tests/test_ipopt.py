"""Tests of rh5opt.transcription: the Ipopt multiple-shooting cross-check of FDDP.

Oracles and tolerances:
- the chart: ``local`` inverts ``retract`` to 1e-14; to first order it is Pinocchio's
  ``integrate`` (finite differences, 1e-7); the free-flyer's orientation equals
  ``R̄ exp3(δθ)`` to 1e-14; first and second derivatives are finite at ``δx = 0``;
- the assembled NLP (a 3-knot problem, random point): the sparse constraint Jacobian and
  objective gradient equal central finite differences of the NLP function to 1e-6
  relative, the exact Lagrangian Hessian equals finite differences of the Lagrangian
  gradient to 1e-5 relative, and the Gauss-Newton Hessian equals
  ``Σ scale·w·Jᵀ diag(a'') J`` formed here from finite-difference residual Jacobians;
- penalized problems (an arm reach with an active joint-limit barrier, a squat with an
  active CoP barrier): BoxFDDP (stop 1e-10) and Ipopt reach the same optimum, cost to
  1e-9 relative, states to 1e-5 (rad, m, rad/s, m/s), torques to 1e-5 relative to the
  largest torque; dynamics and defects hold to 1e-9;
- hard mode: every inequality holds (violation ≤ 1e-9 in its units, where the penalized
  solutions violate by > 1e-3), and the cost obeys what must hold between the optima:
  ``J_pen*(w) ≤ J_pen*(w') ≤ J_hard`` for barrier weights ``w < w'`` (the penalized cost is
  below the hard one pointwise on the feasible set, and increasing in ``w``), with a gap
  that shrinks as ``w`` grows;
- failures: ``max_iter=2`` and an infeasible hard bound report Ipopt's status and
  ``converged=False``.
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from rh5opt import load_robot
from rh5opt.compiled import CompiledProblem
from rh5opt.knots import (
    Contact,
    ContactDynamics,
    ControlResidual,
    Cost,
    FrameTranslationResidual,
    KnotModel,
    Quadratic,
    QuadraticBarrier,
    StateResidual,
    WeightedQuadratic,
)
from rh5opt.phases import ContactSettings, CostSettings, PhaseBuilder
from rh5opt.problem import Knot, Problem
from rh5opt.solvers import BoxFDDP
from rh5opt.transcription import chart, solve_ipopt
from rh5opt.transcription.ipopt import _stage_functions
from rh5opt.transcription.layout import Transcription
from rh5opt.transcription.stages import build_stage

COST_RTOL = 1e-9
STATE_ATOL = 1e-5
TORQUE_RTOL = 1e-5
FEASIBLE_ATOL = 1e-9

HAND = "ALWrist_FT"
SHOULDER = "ALShoulder1"     # moves from -0.25 to about -0.40 rad in the free reach


# --------------------------------------------------------------------------- problems
def reach_problem(shoulder_lb: float = -0.33, limit_weight: float = 1e3, T: int = 10,
                  dt: float = 0.05) -> Problem:
    """RH5 (jump variant) standing on both soles, the left hand reaching a point.

    Knots are built directly from ``KnotModel``s: state regularization, controls, the hand
    translation to the target (weight 1e2 per running knot, 1e4 at the end) and a
    joint-limit barrier whose lower bound on the left shoulder cuts the free reach short.
    """
    robot = load_robot("rh5", variant="jump")
    model, nv = robot.model, robot.nv
    x_nominal = np.concatenate([robot.q0, np.zeros(nv)])
    data = model.createData()
    pin.framesForwardKinematics(model, data, robot.q0)
    target = data.oMf[model.getFrameId(HAND)].translation + np.array([0.15, 0.05, 0.15])
    omega = np.array([0] * 3 + [10] * 6 + [1.0] * (nv - 9) + [10] * nv, dtype=float)
    lb = np.concatenate([np.full(6, -np.inf), robot.lower_position_limit[7:], np.full(nv, -np.inf)])
    ub = np.concatenate([np.full(6, np.inf), robot.upper_position_limit[7:], np.full(nv, np.inf)])
    lb[model.idx_vs[model.getJointId(SHOULDER)]] = shoulder_lb
    x_neutral = np.concatenate([pin.neutral(model), np.zeros(nv)])

    def costs(terminal: bool) -> list[Cost]:
        out = [Cost("state", StateResidual(x_nominal), WeightedQuadratic(omega ** 2), 1.0),
               Cost("hand", FrameTranslationResidual(HAND, target), Quadratic(),
                    1e4 if terminal else 1e2),
               Cost("limits", StateResidual(x_neutral), QuadraticBarrier(lb, ub), limit_weight)]
        if not terminal:
            out.append(Cost("ctrl", ControlResidual(), Quadratic(), 1e-2))
        return out

    contacts = [Contact(foot, sole, 6, "local_world_aligned", (0.0, 40.0))
                for foot, sole in zip(("left", "right"), robot.soles)]
    dynamics = ContactDynamics(contacts, robot.nu)
    running = KnotModel(model, dynamics, costs(False), dt=dt, kind="running")
    terminal = KnotModel(model, dynamics, costs(True), dt=dt, kind="terminal")
    knots = [Knot(running, {}, k * dt, "reach", ("left", "right")) for k in range(T)]
    return Problem("reach", robot, x_nominal.copy(), knots,
                   Knot(terminal, {}, T * dt, "reach", ("left", "right")))


def squat_problem(T: int = 15, com=(0.05, 0.0, -0.05), foot_size=(0.12, 0.08)) -> Problem:
    """RH5 (fixed arms) lowering its CoM by 5 cm while shifting it 5 cm forward, on soles
    shortened to 12 cm so that the CoP barrier is active."""
    robot = load_robot("rh5", variant="fixed-arms", foot_size=foot_size)
    weights = {"state": 10.0, "ctrl": 0.1, "limits": 1e3, "friction": 1e2, "cop": 1e2, "com": 1e5}
    b = PhaseBuilder(robot, "squat", costs=CostSettings(weights, torso_weight=10.0),
                     contacts=ContactSettings(gains=(0.0, 40.0)))
    b.double(T, 0.03, com=list(com))
    return b.build()


def fddp(problem: Problem):
    ev = CompiledProblem(problem, verbose=False)
    xs = [problem.x0.copy() for _ in range(problem.T + 1)]
    r = BoxFDDP(ev, th_stop=1e-10).solve(xs, problem.quasi_static_controls(), max_iter=500,
                                         init_reg=0.1)
    assert r.converged, r.message
    return r


@pytest.fixture(scope="module")
def reach():
    return reach_problem()


@pytest.fixture(scope="module")
def squat():
    return squat_problem()


@pytest.fixture(scope="module")
def reach_fddp(reach):
    return fddp(reach)


@pytest.fixture(scope="module")
def squat_fddp(squat):
    return fddp(squat)


@pytest.fixture(scope="module")
def reach_ipopt(reach):
    # Interpreted: the jump variant's stage functions take minutes to compile cold.
    return solve_ipopt(reach, verbose=False, compile=False, tol=1e-10)


@pytest.fixture(scope="module")
def squat_ipopt(squat):
    return solve_ipopt(squat, verbose=False, tol=1e-10)  # compiled (the default)


def trajectory_errors(problem: Problem, a, b) -> tuple[float, float]:
    """Largest state difference (tangent space) and torque difference (relative)."""
    model, nq = problem.robot.model, problem.robot.nq
    dx = max(np.abs(np.concatenate([pin.difference(model, xa[:nq], xb[:nq]), xb[nq:] - xa[nq:]])).max()
             for xa, xb in zip(a.xs, b.xs))
    u_scale = max(np.abs(u).max() for u in a.us if u.size)
    du = max(np.abs(ua - ub).max() for ua, ub in zip(a.us, b.us) if ua.size) / u_scale
    return dx, du


# --------------------------------------------------------------------------- chart
def test_chart_inverts_and_matches_pinocchio_to_first_order():
    robot = load_robot("rh5", variant="fixed-arms")
    model, nq, nv = robot.model, robot.nq, robot.nv
    retract, local = chart.numeric(model)
    rng = np.random.default_rng(3)
    xbar = np.concatenate([pin.randomConfiguration(model, -np.ones(nq), np.ones(nq)),
                           rng.standard_normal(nv)])
    xbar[:3] = rng.standard_normal(3)
    for angle in (0.0, 1e-9, 1e-5, 0.0099, 0.0101, 0.3, 2.5):
        dx = rng.standard_normal(2 * nv)
        axis = rng.standard_normal(3)
        dx[3:6] = angle * axis / np.linalg.norm(axis)
        x = np.asarray(retract(xbar, dx).full()).ravel()
        assert np.abs(np.asarray(local(xbar, x).full()).ravel() - dx).max() < 1e-14
        Rbar = pin.Quaternion(xbar[3:7]).matrix()
        assert np.abs(pin.Quaternion(x[3:7]).matrix() - Rbar @ pin.exp3(dx[3:6])).max() < 1e-14
        assert np.abs(x[:3] - (xbar[:3] + Rbar @ dx[:3])).max() < 1e-14
        assert abs(np.linalg.norm(x[3:7]) - 1) < 1e-15
    eps, dx = 1e-6, rng.standard_normal(2 * nv)
    x = np.asarray(retract(xbar, eps * dx).full()).ravel()
    first = np.concatenate([pin.difference(model, xbar[:nq], x[:nq]), x[nq:] - xbar[nq:]]) / eps
    assert np.abs(first - dx).max() < 1e-6 * np.abs(dx).max()


def test_chart_derivatives_are_finite_at_the_reference():
    robot = load_robot("rh5", variant="fixed-arms")
    model, nx, ndx = robot.model, robot.nq + robot.nv, 2 * robot.nv
    xbar, dx = ca.SX.sym("xbar", nx), ca.SX.sym("dx", ndx)
    x = chart.retract(model, xbar, dx)
    back = chart.local(model, xbar, x)
    f = ca.Function("f", [xbar, dx], [ca.jacobian(x, dx), ca.hessian(ca.sum1(x), dx)[0],
                                      ca.jacobian(back, dx), ca.hessian(ca.sum1(back), dx)[0]])
    x0 = np.concatenate([robot.q0, np.zeros(robot.nv)])
    outs = [np.asarray(o.full()) for o in f(x0, np.zeros(ndx))]
    assert all(np.all(np.isfinite(o)) for o in outs)
    assert np.abs(outs[2] - np.eye(ndx)).max() < 1e-14   # local ∘ retract = id


# --------------------------------------------------------------------------- assembly
@pytest.fixture(scope="module")
def tiny():
    """A 3-knot squat (2 running + terminal) transcribed in both Hessian modes at a random
    point where barrier rows are active."""
    problem = squat_problem(T=3, foot_size=(0.2, 0.08))
    out = {}
    for hessian in ("gauss-newton", "exact"):
        stages = {id(s): build_stage(s, hard=False, hessian=hessian) for s in problem.structures()}
        xbar = [problem.x0.copy() for _ in range(problem.T + 1)]
        tr = Transcription(problem, stages, _stage_functions(stages, False, False), xbar)
        out[hessian] = (tr, tr.functions())
    rng = np.random.default_rng(7)
    tr = out["exact"][0]
    us = problem.quasi_static_controls()
    ds = [d + 200 * rng.standard_normal(d.size) for d in tr.dynamics_guess(us)]
    dxs = [0.05 * rng.standard_normal(s.ndx) for s in tr.stages]
    w = tr.pack(dxs, [u + rng.standard_normal(u.size) for u in us], ds)
    return problem, out, w


def _dense(m) -> np.ndarray:
    return np.asarray(ca.DM(m).full())


def test_jacobian_and_gradient_match_finite_differences(tiny):
    _, out, w = tiny
    tr, fns = out["gauss-newton"]
    f, g = (lambda v: float(fns["nlp"](v, [])[0])), (lambda v: _dense(fns["nlp"](v, [])[1]).ravel())
    J = _dense(fns["jac_g"](w, [])[1])
    grad = _dense(fns["grad_f"](w, [])[1]).ravel()
    h = 1e-6
    J_fd, grad_fd = np.zeros_like(J), np.zeros_like(grad)
    for i in range(w.size):
        e = np.zeros(w.size)
        e[i] = h
        J_fd[:, i] = (g(w + e) - g(w - e)) / (2 * h)
        grad_fd[i] = (f(w + e) - f(w - e)) / (2 * h)
    assert np.abs(J - J_fd).max() < 1e-6 * np.abs(J).max()
    assert np.abs(grad - grad_fd).max() < 1e-6 * np.abs(grad).max()
    # the defects' -I in the next knot's chart coordinates
    s0 = tr.stages[0]
    rows = tr.g_slice(0).start + s0.defect_offset + np.arange(s0.ndx)
    cols = tr.z_slice(1).start + np.arange(s0.ndx)
    assert np.array_equal(J[np.ix_(rows, cols)], -np.eye(s0.ndx))


def test_exact_hessian_matches_finite_differences_of_the_lagrangian_gradient(tiny):
    _, out, w = tiny
    tr, fns = out["exact"]
    lam = np.random.default_rng(11).standard_normal(tr.n_g)
    sigma = 0.7

    def grad_lagrangian(v):
        return sigma * _dense(fns["grad_f"](v, [])[1]).ravel() + _dense(fns["jac_g"](v, [])[1]).T @ lam

    H = _dense(fns["hess_lag"](w, [], sigma, lam))
    assert np.all(np.tril(H, -1) == 0)      # Ipopt's upper triangle
    H = H + np.triu(H, 1).T
    h = 1e-6
    H_fd = np.zeros_like(H)
    for i in range(w.size):
        e = np.zeros(w.size)
        e[i] = h
        H_fd[:, i] = (grad_lagrangian(w + e) - grad_lagrangian(w - e)) / (2 * h)
    assert np.abs(H - H_fd).max() < 1e-5 * np.abs(H).max()


def test_gauss_newton_hessian_is_the_residual_jacobians_product(tiny):
    problem, out, w = tiny
    tr, fns = out["gauss-newton"]
    sigma = 0.7
    H = _dense(fns["hess_lag"](w, [], sigma, np.zeros(tr.n_g)))
    H = H + np.triu(H, 1).T
    retract, _ = chart.numeric(problem.robot.model)
    expected = np.zeros_like(H)
    active_barrier_rows = 0
    for k, knot in enumerate(problem.all_knots):
        s, zk = tr.stages[k], w[tr.z_slice(k)]
        F = knot.structure.nlp_functions()
        p = knot.parameter_vector()

        def split(z, xbar=tr.xbar[k], s=s, p=p):
            x = np.asarray(retract(xbar, z[:s.ndx]).full()).ravel()
            return x, z[s.ndx:s.ndx + s.nu], p, z[s.ndx + s.nu:]

        for cost, residual in zip(F.costs, F.residuals):
            r0 = _dense(residual(*split(zk))).ravel()
            if not r0.size:
                continue
            Jr = np.zeros((r0.size, zk.size))
            for i in range(zk.size):
                e = np.zeros(zk.size)
                e[i] = 1e-6
                Jr[:, i] = (_dense(residual(*split(zk + e))).ravel()
                            - _dense(residual(*split(zk - e))).ravel()) / 2e-6
            a2 = _dense(cost.activation.hessian_diagonal(ca.DM(r0))).ravel() * np.ones(r0.size)
            if isinstance(cost.activation, QuadraticBarrier):
                active_barrier_rows += int(a2.sum())
            block = sigma * F.scale * cost.weight * Jr.T @ (a2[:, None] * Jr)
            expected[tr.z_slice(k), tr.z_slice(k)] += block
    assert active_barrier_rows > 0          # the random point exercises the barrier
    assert np.abs(H - expected).max() < 1e-6 * np.abs(expected).max()


# --------------------------------------------------------------------------- same optimum
@pytest.mark.parametrize("case", ["reach", "squat"])
def test_penalized_ipopt_reaches_the_fddp_optimum(case, request):
    problem = request.getfixturevalue(case)
    ref = request.getfixturevalue(case + "_fddp")
    r = request.getfixturevalue(case + "_ipopt")
    assert r.converged and r.status == "converged", r.return_status
    assert abs(r.cost - ref.cost) <= COST_RTOL * abs(ref.cost)
    dx, du = trajectory_errors(problem, ref, r)
    assert dx <= STATE_ATOL and du <= TORQUE_RTOL
    assert r.violations["dynamics"] <= FEASIBLE_ATOL and r.violations["defects"] <= FEASIBLE_ATOL
    assert r.max_constraint_violation <= FEASIBLE_ATOL
    # the barriers are active at this optimum (else the hard-mode tests would be vacuous)
    term = "limits" if case == "reach" else "cop_left"
    assert r.violations[term] > 1e-3
    assert len(r.xs) == problem.T + 1 and len(r.us) == len(r.forces) == problem.T
    assert r.forces[0].shape == (12,) and r.build_time_s > 0 and r.solve_time_s > 0


def test_exact_hessian_reaches_the_same_optimum(reach, reach_ipopt):
    r = solve_ipopt(reach, hessian="exact", verbose=False, compile=False, tol=1e-10)
    assert r.converged, r.return_status
    assert abs(r.cost - reach_ipopt.cost) <= COST_RTOL * abs(r.cost)
    dx, du = trajectory_errors(reach, reach_ipopt, r)
    assert dx <= STATE_ATOL and du <= TORQUE_RTOL


def test_warm_start_from_fddp(squat, squat_fddp, squat_ipopt):
    r = solve_ipopt(squat, warm_start=squat_fddp, verbose=False, tol=1e-10)
    assert r.converged, r.return_status
    assert abs(r.cost - squat_fddp.cost) <= COST_RTOL * abs(squat_fddp.cost)
    # an interior-point method re-centres from a primal warm start, so it saves few (at
    # best) iterations; what must hold is that it ends where it started, at FDDP's optimum
    assert r.iterations <= squat_ipopt.iterations
    xs_gap = max(np.max(np.abs(pin.difference(squat.robot.model, a[:squat.robot.nq], b[:squat.robot.nq])))
                 for a, b in zip(r.xs, squat_fddp.xs))
    assert xs_gap <= 1e-5


# --------------------------------------------------------------------------- hard mode
def test_hard_joint_limit_holds_and_bounds_the_penalized_optima(reach, reach_ipopt, reach_fddp):
    hard = solve_ipopt(reach, hard_constraints=True, verbose=False, compile=False)
    assert hard.converged, hard.return_status
    assert hard.violations["limits"] <= FEASIBLE_ATOL
    assert hard.max_constraint_violation <= FEASIBLE_ATOL
    assert abs(hard.objective - hard.cost) <= 1e-12 * hard.cost   # barrier terms vanish
    stiff = solve_ipopt(reach_problem(limit_weight=1e5), verbose=False, compile=False)
    assert stiff.converged, stiff.return_status
    tol = COST_RTOL * hard.cost
    assert reach_fddp.cost <= stiff.cost + tol and stiff.cost <= hard.cost + tol
    assert hard.cost - stiff.cost < (hard.cost - reach_ipopt.cost) / 10
    assert stiff.violations["limits"] < reach_ipopt.violations["limits"] / 10


def test_hard_cop_and_friction_hold_on_the_squat(squat, squat_fddp):
    hard = solve_ipopt(squat, hard_constraints=True, verbose=False)
    assert hard.converged, hard.return_status
    for term in ("cop_left", "cop_right", "friction_left", "friction_right", "limits"):
        assert hard.violations[term] <= FEASIBLE_ATOL, term
    assert hard.max_constraint_violation <= FEASIBLE_ATOL
    assert hard.cost >= squat_fddp.cost - COST_RTOL * squat_fddp.cost
    assert abs(hard.objective - hard.cost) <= 1e-12 * hard.cost
    # the soles' CoP from the returned wrenches lies inside the 12 cm x 8 cm feet
    for f in hard.forces:
        for wrench in (f[:6], f[6:]):
            cop_x, cop_y = -wrench[4] / wrench[2], wrench[3] / wrench[2]
            assert abs(cop_x) <= 0.06 + 1e-12 and abs(cop_y) <= 0.04 + 1e-12


# --------------------------------------------------------------------------- failures
def test_iteration_limit_is_reported(squat):
    r = solve_ipopt(squat, max_iter=2, verbose=False)
    assert (r.status, r.return_status, r.converged, r.iterations) == \
        ("max_iter", "Maximum_Iterations_Exceeded", False, 2)


def test_infeasible_hard_bound_is_reported():
    # the shoulder starts at -0.25 rad: a lower bound of -0.2 excludes the initial state
    r = solve_ipopt(reach_problem(shoulder_lb=-0.2), hard_constraints=True, verbose=False,
                    compile=False)
    assert (r.status, r.return_status, r.converged) == \
        ("infeasible", "Infeasible_Problem_Detected", False)
    assert r.violations["limits"] > 0.01


def test_bad_arguments_raise_clear_errors(squat):
    with pytest.raises(ValueError, match="gauss-newton"):
        solve_ipopt(squat, hessian="gauss_newton")
    with pytest.raises(ValueError, match=f"{squat.T + 1} states and {squat.T} controls"):
        solve_ipopt(squat, warm_start=([squat.x0] * 3, []))
    with pytest.raises(ValueError, match="tol"):
        solve_ipopt(squat, tol=0.0)
    with pytest.raises(ValueError, match="max_iter"):
        solve_ipopt(squat, max_iter=-1)
    with pytest.raises(TypeError, match="Problem"):
        solve_ipopt("W2")
