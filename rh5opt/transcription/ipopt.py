"""Solve a :class:`Problem` by direct multiple shooting with Ipopt (CasADi ``nlpsol``, MUMPS).

The cross-check of the FDDP solvers: the same problem (the same knot structures and
parameter vectors, no second definition of any case) transcribed by :mod:`.stages` and
:mod:`.layout` into one sparse NLP with exact first derivatives, and a Hessian of the
Lagrangian that is either Gauss-Newton (the default, built from the cost residuals) or
exact (AD). Hard mode turns the barrier cost terms into inequality constraints.

The stage functions are compiled to C and cached on disk by :mod:`rh5opt.codegen`
(one library per stage function, keyed by its generated code, so every problem with the
same knot structure reuses it); ``compile=False`` evaluates them with CasADi's
interpreter instead, which pays off only for tiny problems on a cold cache.

A problem with free phase durations (``problem.info["time_steps"]``, issue 26) gets one
variable per group of tied time steps, within its bounds, and the case's time weight in the
objective (:mod:`.layout`); the result's ``time_steps`` are the chosen steps and its
``problem`` the problem at them (its knots' times on the optimized grid). This is the
cross-check of the DDP outer loop :mod:`rh5opt.free_timing`. Measured on
``tests/data/tiny-free-timing.toml`` (shared 2-core machine, load ~10), ``tol`` 1e-10 from
the default guess: Gauss-Newton 63 iterations, exact Hessian 29, both at the DDP optimum to
5e-13; the interior-step variant of ``tests/test_free_dt.py`` 82 iterations (exact), 2.5 s
of Ipopt and ~10 s of building on a warm cache; the first build compiles the free-dt
stages (75-110 s cold). J2 with take-off, flight and landing steps free in [5, 20] ms
(Gauss-Newton, from the fixed-timing FDDP optimum, load ~10): 235 iterations, 116-146 s,
then ``Error_In_Step_Computation``, at the DDP outer loop's optimum (steps 6e-11 s apart,
cost 8.5e-9 relative) but not certified; building takes ~90 s on a warm cache. With
``hessian="exact"`` (same start; load ~15): ``Solve_Succeeded`` after 64 iterations, 51 s
of CPU in the process, 1633 s of wall with the cold compile of the exact-Hessian stages
(gcc children, not in that CPU figure); steps 20 ms (upper bound), 6.742366 ms, 5 ms
(lower bound), cost 4511.75330, the DDP outer loop's (:mod:`rh5opt.free_timing`, 44.5 s
of wall at that load) to 2.6e-8 s and 1.7e-8 relative. J1 (``problems/jump-in-place-
free-timing.toml``, exact, from the fixed-timing FDDP optimum, the stages then cached):
``Solve_Succeeded`` after 24 iterations, 42 s of CPU, 100 s of wall, take-off 14.20695 ms,
flight and landing on their lower bounds, cost 1249.24879, the DDP outer loop's (28.7 s
of wall) to 2.1e-6 s and 1.3e-9 relative.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import pinocchio as pin

from rh5opt.codegen import compile_functions
from rh5opt.codegen.compiler import FAST_FLAGS
from rh5opt.util.errors import unknown_name_error
from rh5opt.knots import QuadraticBarrier
from rh5opt.problem import Problem
from rh5opt.transcription.layout import Transcription
from rh5opt.transcription.stages import HESSIANS, Stage, build_stage

#: Ipopt's return status → ours. ``converged`` is True only for ``Solve_Succeeded``.
STATUS = {
    "Solve_Succeeded": "converged",
    "Solved_To_Acceptable_Level": "acceptable",
    "Maximum_Iterations_Exceeded": "max_iter",
    "Maximum_CpuTime_Exceeded": "max_time",
    "Maximum_WallTime_Exceeded": "max_time",
    "Infeasible_Problem_Detected": "infeasible",
    "Diverging_Iterates": "diverged",
}

#: Ipopt's ``tol`` by default. Rounding bounds what Ipopt's scaled NLP error can reach on
#: problems with stiff terms: on W2 the dual infeasibility stalls at 1-3e-8 (the 1e8 landing
#: weight times the rounding of a sole position), so at 1e-8 W2 ended
#: "Solved_To_Acceptable_Level" in both modes. With 1e-7 every shipped case ends
#: "Solve_Succeeded", penalized and hard, with the Gauss-Newton Hessian (measured: W2 68/54
#: iterations penalized/hard, W2-half 75/61, J1 55/40, J2 44/61, J3 44+53+54/49+160+104, balance
#: 29/34, squats 86/98, W1 33/34); W2's hard optimum is 1581.85349805711 at either tolerance.
DEFAULT_TOL = 1e-7
#: Ipopt's iteration limit where none is stated (``rh5opt solve --solver ipopt`` too).
IPOPT_MAX_ITER = 3000

#: nlpsol options that are CasADi's own (not Ipopt's) and may be given in ``ipopt_options``.
_CASADI_OPTIONS = ("print_time", "verbose", "error_on_fail", "record_time")


@dataclass
class IpoptResult:
    """Outcome of :func:`solve_ipopt`.

    Attributes:
        xs: ``T + 1`` states in Pinocchio's convention; ``us``: ``T`` controls (empty for
            impulse knots); ``forces``: per knot with dynamics, the stacked contact forces
            (impulses on impulse knots) in the contacts' frames, as the FDDP evaluator
            reports them; ``accelerations``: per knot with dynamics, ``a`` (running) or the
            post-impact velocity (impulse).
        cost: the problem's cost at the solution, ``Σ`` knot costs with every term (in
            hard mode the barrier terms too, which vanish where the constraints hold), as
            FDDP defines it (free durations: plus the time weight's term, the outer loop's
            objective); ``objective``: Ipopt's objective (hard mode: without the
            barrier terms).
        status: ``"converged"`` (Ipopt's ``Solve_Succeeded``), ``"acceptable"``
            (``Solved_To_Acceptable_Level``), ``"max_iter"``, ``"max_time"``,
            ``"infeasible"``, ``"diverged"`` or ``"error"`` (any other; see
            ``return_status``); ``converged``: ``status == "converged"``.
        return_status: Ipopt's own status string.
        iterations, solve_time_s (Ipopt's wall time), build_time_s (stage functions,
            compilation, NLP assembly).
        max_constraint_violation: the largest violation of the dynamics residuals, the
            defects ``next_state ⊖ x_{k+1}`` (Pinocchio's ``difference``), the control
            bounds and, in hard mode, the inequalities, each in its own units;
            ``violations`` holds the largest per category: ``"dynamics"``, ``"defects"``,
            ``"controls"`` and every barrier term by name (in penalized mode those are
            reported but not counted in ``max_constraint_violation``).
        ipopt_stats: CasADi's ``stats()`` of the solver (iteration log included).
    """

    xs: list[np.ndarray]
    us: list[np.ndarray]
    forces: list[np.ndarray]
    accelerations: list[np.ndarray]
    cost: float
    objective: float
    status: str
    converged: bool
    return_status: str
    iterations: int
    solve_time_s: float
    build_time_s: float
    max_constraint_violation: float
    violations: dict[str, float]
    hard_constraints: bool
    hessian: str
    ipopt_stats: dict = field(repr=False, default_factory=dict)
    #: free phase durations: the chosen time step of each group (s; empty when fixed) and
    #: the problem at those steps (the given one when fixed)
    time_steps: dict[str, float] = field(default_factory=dict)
    problem: Problem | None = field(repr=False, default=None)


def _as_trajectory(warm_start, problem: Problem):
    """``(xs, us)`` from a pair or from any result with ``xs``/``us`` attributes."""
    if hasattr(warm_start, "xs") and hasattr(warm_start, "us"):
        xs, us = warm_start.xs, warm_start.us
    else:
        try:
            xs, us = warm_start
        except (TypeError, ValueError):
            raise ValueError("warm_start must be a pair (xs, us) or a result with xs and us, "
                             f"not {type(warm_start).__name__}") from None
    T, nx = problem.T, problem.robot.nq + problem.robot.nv
    xs = [np.asarray(x, dtype=float).ravel() for x in xs]
    us = [np.asarray(u, dtype=float).ravel() for u in us]
    if len(xs) != T + 1 or len(us) != T:
        raise ValueError(f"warm_start needs {T + 1} states and {T} controls, got {len(xs)} and {len(us)}")
    for k, x in enumerate(xs):
        if x.shape != (nx,) or not np.all(np.isfinite(x)):
            raise ValueError(f"warm_start state {k} must be {nx} finite numbers")
    for k, (u, knot) in enumerate(zip(us, problem.knots)):
        if u.shape != (knot.structure.nu,) or not np.all(np.isfinite(u)):
            raise ValueError(f"warm_start control {k} must be {knot.structure.nu} finite numbers")
    return xs, us


def _stage_functions(stages: dict[int, Stage], compile: bool, verbose: bool) -> dict[int, dict]:
    names = ("val", "grad", "jac", "hess")
    symbolic = [getattr(s, n) for s in stages.values() for n in names]
    # Tiered, as the FDDP knot functions (rh5opt.codegen.build): where the -O1 libraries are
    # not cached, -O0 ones are compiled at once and used while the -O1 ones build in the
    # background for later runs. The hard jump-short's stage functions (tests/data): 264 s of
    # compiler CPU at -O1 before a 20-iteration solve (a fresh cache, 2 busy cores); its
    # evaluations, a few per iteration, are what -O0 makes ~3x slower.
    done = compile_functions(symbolic, verbose=verbose, fast_flags=FAST_FLAGS) if compile else symbolic
    out, i = {}, 0
    for key in stages:
        out[key] = dict(zip(names, done[i:i + len(names)]))
        i += len(names)
    return out


def _ipopt_options(tol: float, max_iter: int, verbose: bool, hard: bool,
                   extra: Mapping | None) -> dict:
    opts = {
        "ipopt.tol": tol,
        # "acceptable" (Solved_To_Acceptable_Level): within 10·tol for 15 iterations but not
        # below tol (see DEFAULT_TOL); reported as not converged.
        "ipopt.acceptable_tol": 10 * tol,
        "ipopt.max_iter": max_iter,
        "ipopt.linear_solver": "mumps",
        "ipopt.hessian_approximation": "exact",   # the Hessian we give (GN or exact)
        "ipopt.print_level": 5 if verbose else 0,
        "ipopt.sb": "yes",
        "print_time": bool(verbose),
        # CasADi would otherwise build the Lagrangian gradient by differentiating the NLP
        # function, which calls compiled (non-differentiable) stage functions; Ipopt
        # returns the multipliers itself.
        "no_nlp_grad": True,
        "calc_lam_p": False,
        # Gradient-based scaling divides the objective by its largest initial gradient
        # (4e7/100 on W2, from landing terms far from their targets); the control
        # regularization then falls below MUMPS's inertia detection, Ipopt regularizes
        # every iteration and crawls: cost 1644.5 after 2000 iterations (270 s), against
        # the optimum 1581.85 in 60-80 iterations (4 s) unscaled.
        "ipopt.nlp_scaling_method": "none",
        # Bounds are not relaxed (Ipopt's default relaxes them by 1e-8 relative): control
        # bounds and hard inequalities hold exactly at the solution, e.g. no CoP excursion.
        "ipopt.bound_relax_factor": 0.0,
        # Measured on W2 (Gauss-Newton): hard mode 65 iterations adaptive vs 109 monotone;
        # penalized 74 monotone vs 82 adaptive.
        "ipopt.mu_strategy": "adaptive" if hard else "monotone",
    }
    for key, value in (extra or {}).items():
        opts[key if key.startswith("ipopt.") or key in _CASADI_OPTIONS else "ipopt." + key] = value
    return opts


def _violations(tr: Transcription, xs, us, ds, hard: bool,
                problem: Problem | None = None) -> tuple[dict, list, float]:
    """Per-category violations (see :class:`IpoptResult`), the knot costs and the largest
    violation that counts (``max_constraint_violation``); ``problem``: the one whose knot
    parameters to use (a free-timing problem at its chosen steps), default the
    transcription's."""
    model, nq = tr.model, tr.model.nq
    viol = {"dynamics": 0.0, "defects": 0.0, "controls": 0.0}
    costs = []
    u_lb, u_ub = tr.problem.control_limits()
    for k, knot in enumerate(tr.knots if problem is None else problem.all_knots):
        s = tr.stages[k]
        u = us[k] if s.dynamic else np.zeros(0)
        d = ds[k] if s.dynamic else np.zeros(0)
        cost, dyn, xnext, res = (np.asarray(o.full()).ravel()
                                 for o in s.report(xs[k], u, knot.parameter_vector(), d))
        costs.append(float(cost[0]))
        if s.dynamic:
            viol["dynamics"] = max(viol["dynamics"], float(np.max(np.abs(dyn), initial=0.0)))
            x1 = xs[k + 1]
            defect = np.concatenate([pin.difference(model, x1[:nq], xnext[:nq]), xnext[nq:] - x1[nq:]])
            viol["defects"] = max(viol["defects"], float(np.max(np.abs(defect))))
            if u_lb[k] is not None:
                over = np.maximum(u_lb[k] - u, u - u_ub[k])
                viol["controls"] = max(viol["controls"], float(np.max(over, initial=0.0)))
        for cost_term in knot.structure.costs:
            act = cost_term.activation
            if cost_term.name not in s.residual_slices or not isinstance(act, QuadraticBarrier):
                continue
            start, n = s.residual_slices[cost_term.name]
            r = res[start:start + n]
            over = float(np.max(np.maximum(act.lb - r, r - act.ub), initial=0.0))
            viol[cost_term.name] = max(viol.get(cost_term.name, 0.0), over)
    counted = ["dynamics", "defects", "controls"]
    if hard:
        counted += sorted({r.name for s in tr.stages for r in s.inequalities})
    worst = max(max(viol.get(c, 0.0), 0.0) for c in counted)
    return viol, costs, worst


def solve_ipopt(problem: Problem, *, hard_constraints: bool = False,
                hessian: str = "gauss-newton",
                warm_start: tuple[Sequence[np.ndarray], Sequence[np.ndarray]] | object | None = None,
                max_iter: int = IPOPT_MAX_ITER, tol: float = DEFAULT_TOL, verbose: bool = True,
                compile: bool = True, ipopt_options: Mapping | None = None) -> IpoptResult:
    """Solve ``problem`` with Ipopt by direct multiple shooting.

    Args:
        problem: the problem, as FDDP gets it.
        hard_constraints: turn the barrier cost terms (friction cone and unilaterality,
            CoP, joint limits) into inequality constraints ``lb ≤ r ≤ ub`` and drop them
            from the objective. The control bounds (``problem.control_bounds ==
            "effort"``) are variable bounds in either mode.
        hessian: ``"gauss-newton"`` (the cost residuals' ``Σ w Jᵀ diag(a'') J``, no
            constraint curvature) or ``"exact"`` (AD Hessian of the Lagrangian).
        warm_start: ``(xs, us)`` (or a result with ``xs``/``us``, e.g. FDDP's) to start
            from; the states become the chart references ``x̄_k`` (``x̄_0 = x0``). Default:
            ``x0`` at every knot and quasi-static torques. The accelerations and forces
            start from the dynamics at the guess.
        max_iter, tol: Ipopt's ``max_iter`` and ``tol`` (default :data:`DEFAULT_TOL`, 1e-7:
            every shipped case ends ``Solve_Succeeded``).
        verbose: Ipopt's iteration log (print level 5) and the compile messages.
        compile: compile the stage functions (cached on disk); ``False``: interpret them.
        ipopt_options: further Ipopt options (``"mu_strategy": "adaptive"``, ...), which
            override the defaults.
    """
    if not isinstance(problem, Problem):
        raise TypeError(f"problem must be an rh5opt Problem, not {type(problem).__name__}")
    if hessian not in HESSIANS:
        raise unknown_name_error("hessian", hessian, HESSIANS)
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 0:
        raise ValueError(f"max_iter must be a non-negative integer, not {max_iter!r}")
    if not (np.isfinite(tol) and tol > 0):
        raise ValueError(f"tol must be a positive number, not {tol!r}")
    t_build = time.perf_counter()
    if warm_start is None:
        xbar = [problem.x0.copy() for _ in range(problem.T + 1)]
        us0 = problem.quasi_static_controls()
    else:
        xbar, us0 = _as_trajectory(warm_start, problem)
    xbar[0] = problem.x0.copy()

    stages: dict[int, Stage] = {}
    for s in problem.structures():
        stages[id(s)] = build_stage(s, hard=hard_constraints, hessian=hessian)
    functions = _stage_functions(stages, compile, verbose)
    tr = Transcription(problem, stages, functions, xbar)
    ds0 = tr.dynamics_guess(us0)
    w0 = tr.pack([np.zeros(s.ndx) for s in tr.stages], us0, ds0)
    w_lb, w_ub, g_lb, g_ub = tr.bounds()
    w0 = np.clip(w0, w_lb, w_ub)
    fns = tr.functions()
    solver = ca.nlpsol("rh5opt_ipopt", "ipopt", fns["nlp"], {
        "grad_f": fns["grad_f"], "jac_g": fns["jac_g"], "hess_lag": fns["hess_lag"],
        **_ipopt_options(tol, max_iter, verbose, hard_constraints, ipopt_options)})
    build_time = time.perf_counter() - t_build

    t_solve = time.perf_counter()
    sol = solver(x0=w0, lbx=w_lb, ubx=w_ub, lbg=g_lb, ubg=g_ub)
    solve_time = time.perf_counter() - t_solve
    stats = dict(solver.stats())
    w = np.asarray(sol["x"].full()).ravel()
    xs, us, ds = tr.unpack(w)
    steps = tr.unpack_time_steps(w)
    final = problem
    if steps:
        from rh5opt.free_timing import with_time_steps

        # Ipopt keeps the bounds (bound_relax_factor 0); clip the last rounding anyway
        steps = {n: min(max(v, tr.time_steps[n]["min"]), tr.time_steps[n]["max"])
                 for n, v in steps.items()}
        final = with_time_steps(problem, steps)
    violations, knot_costs, worst = _violations(tr, xs, us, ds, hard_constraints, final)
    cost = sum(knot_costs)
    if steps:  # the objective: knot costs and the time weight on the free durations
        cost += float(problem.info.get("time_weight", 0.0)) * sum(
            len(tr.time_steps[n]["knots"]) * v for n, v in steps.items())
    forces, accelerations = [], []
    for k in range(problem.T):
        nv = tr.stages[k].nv
        accelerations.append(ds[k][:nv].copy())
        forces.append(ds[k][nv:].copy())
    raw = str(stats.get("return_status", "unknown"))
    status = STATUS.get(raw, "error")
    return IpoptResult(
        xs=xs, us=us, forces=forces, accelerations=accelerations, cost=float(cost),
        objective=float(sol["f"]), status=status, converged=status == "converged",
        return_status=raw, iterations=int(stats.get("iter_count", 0)),
        solve_time_s=solve_time, build_time_s=build_time,
        max_constraint_violation=worst, violations=violations,
        hard_constraints=bool(hard_constraints), hessian=hessian, ipopt_stats=stats,
        time_steps=steps, problem=final)

