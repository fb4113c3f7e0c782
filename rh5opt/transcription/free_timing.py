"""The Ipopt cross-check of free phase durations (issue 26): a multiple-shooting NLP whose
variables are the states, controls, accelerations and contact forces of every knot *and*
the time step of every free group (:mod:`rh5opt.knots.free_dt`).

It is the reference the DDP outer loop (:mod:`rh5opt.free_timing`) is checked against, so
it is written independently of it and of the sparse transcription of :mod:`.ipopt`:

* variables per knot ``k``: ``δx_k`` in the chart around the warm start's ``x̄_k``
  (:mod:`.chart`; ``δx_0 = 0``: the initial state is given), and for knots with dynamics
  ``u_k`` (within the problem's control bounds) and ``d_k = (a_k, λ_k)``; per free group
  ``g`` its time step ``dt_g`` within ``[min, max]`` — tied phases are one variable, since
  their knots' ``time_step`` parameters are all that one symbol;
* constraints: each knot's dynamics residual ``= 0`` and the defect ``next_state ⊟ x̄_{k+1}
  − δx_{k+1} = 0``;
* objective: every knot's cost (barrier terms as costs: the penalized problem box-FDDP
  minimizes) plus ``time_weight · Σ_g n_g dt_g`` (``problem.info["time_weight"]``, the
  ``[costs] time`` of the case; ``n_g`` the group's running knots).

Each structure contributes one SX stage function (value of the constraints and cost of one
knot); the NLP is an MX graph calling them, with the exact Lagrangian Hessian by CasADi's
AD. Cost on the tiny test robot (nv 12, 15 knots): building and solving take ~1 s.

It is slow on the robot (~3 s per Ipopt iteration on J1/J2: one MX graph of every knot, its
Hessian by AD through it); :func:`rh5opt.transcription.solve_ipopt` (``rh5opt solve
--solver ipopt``) takes the free time steps as variables of the sparse, compiled
transcription instead and is the cross-check to use there. This one stays as the
independent reference of the tiny tests.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from rh5opt.knots.free_dt import TIME_STEP
from rh5opt.problem import Problem
from rh5opt.transcription.chart import local, retract


@dataclass
class FreeTimingIpoptResult:
    """What :func:`solve_free_timing_ipopt` found: the trajectory, the time step of each
    group, the total objective (knot costs + time weight × duration), Ipopt's status."""

    xs: list[np.ndarray]
    us: list[np.ndarray]
    time_steps: dict[str, float]
    cost: float
    status: str
    converged: bool
    iterations: int
    wall_time: float
    info: dict = field(default_factory=dict)


def _stage(structure, model, nx):
    """The SX function of one knot: ``(x̄, δx, u, p, d, x̄⁺) -> (dynamics, defect + δx⁺,
    cost)`` (terminal: ``(x̄, δx, p) -> cost``)."""
    F = structure.nlp_functions()
    ndx = 2 * model.nv
    xbar, dx = ca.SX.sym("xbar", nx), ca.SX.sym("dx", ndx)
    np_ = structure.param_layout.size
    p = ca.SX.sym("p", np_)
    x = retract(model, xbar, dx)
    if structure.kind == "terminal":
        cost = F.cost(x, ca.SX(0, 1), p, ca.SX(0, 1))
        return ca.Function("terminal_stage", [xbar, dx, p], [cost])
    u, d = ca.SX.sym("u", structure.nu), ca.SX.sym("d", F.nd)
    xbar_next = ca.SX.sym("xbar_next", nx)
    defect = local(model, xbar_next, F.next_state(x, u, p, d))
    return ca.Function(f"{structure.kind}_stage", [xbar, dx, u, p, d, xbar_next],
                       [F.dynamics(x, u, p, d), defect, F.cost(x, u, p, d)])


def solve_free_timing_ipopt(problem: Problem, warm_start, *, time_steps: dict | None = None,
                            tol: float = 1e-10, max_iter: int = 1000,
                            verbose: bool = False) -> FreeTimingIpoptResult:
    """Optimize ``problem``'s trajectory and free time steps with Ipopt (module docstring).

    ``warm_start``: ``(xs, us)`` (or a result with them), the chart's references and the
    first iterate; ``time_steps``: the initial step of each group (default: the problem's).
    """
    t0 = time.perf_counter()
    groups = problem.info.get("time_steps") or {}
    xs0 = [np.asarray(x, dtype=float).ravel() for x in getattr(warm_start, "xs", None)
           or warm_start[0]]
    us0 = [np.asarray(u, dtype=float).ravel() for u in getattr(warm_start, "us", None)
           or warm_start[1]]
    if len(xs0) != problem.T + 1 or len(us0) != problem.T:
        raise ValueError(f"warm_start needs {problem.T + 1} states and {problem.T} controls")
    model = problem.robot.model
    nx, ndx = model.nq + model.nv, 2 * model.nv
    dt_vars = {g: ca.MX.sym(f"dt_{i}") for i, g in enumerate(groups)}
    group_of = {k: g for g, info in groups.items() for k in info["knots"]}
    stages: dict[int, ca.Function] = {}
    w, w0, lbw, ubw, g_parts = [], [], [], [], []
    objective = 0
    knots = problem.all_knots
    dxs = []
    for k, knot in enumerate(knots):
        dx = ca.MX.sym(f"dx_{k}", ndx)
        dxs.append(dx)
        w.append(dx)
        w0.append(np.zeros(ndx))
        fixed = 0.0 if k == 0 else np.inf
        lbw.append(np.full(ndx, -fixed))
        ubw.append(np.full(ndx, fixed))
    u_lb, u_ub = problem.control_limits()
    extra = []
    for k, knot in enumerate(knots):
        s = knot.structure
        if id(s) not in stages:
            stages[id(s)] = _stage(s, model, nx)
        fun = stages[id(s)]
        p_num = knot.parameter_vector()
        if k in group_of:
            start, _ = s.param_layout.slots[TIME_STEP]
            p = ca.vertcat(ca.DM(p_num[:start]), dt_vars[group_of[k]], ca.DM(p_num[start + 1:]))
        else:
            p = ca.DM(p_num)
        if s.kind == "terminal":
            objective += fun(xs0[k], dxs[k], p)
            continue
        u = ca.MX.sym(f"u_{k}", s.nu)
        nd = fun.size1_in(4)
        d = ca.MX.sym(f"d_{k}", nd)
        extra += [(u, us0[k], u_lb[k], u_ub[k]), (d, None, None, None)]
        dyn, defect, cost = fun(xs0[k], dxs[k], u, p, d, xs0[k + 1])
        g_parts += [dyn, defect - dxs[k + 1]]
        objective += cost
    # initial a, λ: those the dynamics give at the warm start (one calc per knot)
    for k, knot in enumerate(problem.knots):
        u, u0, lo, hi = extra[2 * k]
        d = extra[2 * k + 1][0]
        F = knot.structure.functions()
        out = F.calc(xs0[k], us0[k], knot.parameter_vector())
        d0 = np.concatenate([np.asarray(out[4], float).ravel(), np.asarray(out[3], float).ravel()])
        w += [u, d]
        w0 += [us0[k], d0]
        lbw += [np.full(u.shape[0], -np.inf) if lo is None else np.asarray(lo, float),
                np.full(d.shape[0], -np.inf)]
        ubw += [np.full(u.shape[0], np.inf) if hi is None else np.asarray(hi, float),
                np.full(d.shape[0], np.inf)]
    start_steps = {g: float(info["value"]) for g, info in groups.items()}
    start_steps.update(time_steps or {})
    weight = float(problem.info.get("time_weight", 0.0))
    for g, info in groups.items():
        w.append(dt_vars[g])
        w0.append(np.array([start_steps[g]]))
        lbw.append(np.array([info["min"]]))
        ubw.append(np.array([info["max"]]))
        objective += weight * len(info["knots"]) * dt_vars[g]
    nlp = {"x": ca.vertcat(*w), "f": objective, "g": ca.vertcat(*g_parts)}
    opts = {"ipopt.tol": tol, "ipopt.max_iter": max_iter, "ipopt.print_level": 5 if verbose else 0,
            "print_time": verbose, "ipopt.mu_strategy": "adaptive",
            # the time-step bounds hold exactly (Ipopt relaxes bounds by 1e-8 by default,
            # worth ~1e-6 of the cost where a step lies on its bound)
            "ipopt.bound_relax_factor": 0.0}
    solver = ca.nlpsol("free_timing", "ipopt", nlp, opts)
    sol = solver(x0=np.concatenate(w0), lbx=np.concatenate(lbw), ubx=np.concatenate(ubw),
                 lbg=0.0, ubg=0.0)
    stats = solver.stats()
    z = np.asarray(sol["x"], dtype=float).ravel()
    # unpack: the δx of every knot first, then (u, d) per knot with dynamics, then the steps
    offset, xs, us = 0, [], []
    xa, xb = ca.SX.sym("a", nx), ca.SX.sym("b", ndx)
    ret = ca.Function("retract", [xa, xb], [retract(model, xa, xb)])
    for k in range(len(knots)):
        xs.append(np.asarray(ret(xs0[k], z[offset:offset + ndx]), float).ravel())
        offset += ndx
    for knot in problem.knots:
        nu = knot.structure.nu
        us.append(z[offset:offset + nu].copy())
        offset += nu + int(np.prod(extra[2 * len(us) - 1][0].shape))
    steps = {g: float(z[offset + i]) for i, g in enumerate(groups)}
    return FreeTimingIpoptResult(xs, us, steps, float(sol["f"]), stats["return_status"],
                                 bool(stats["success"]), int(stats["iter_count"]),
                                 time.perf_counter() - t0)
