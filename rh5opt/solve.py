"""Solve a case end to end: build, compile, solve, check, and write the results.

``solve_case`` is what ``rh5opt solve`` runs. Its outputs in the result directory:

* ``summary.json``: case, robot, sizes, solver, iterations, convergence, status, cost, stop,
  times, ``max_cop_outside_m`` and ``max_gap`` (largest dynamics defect);
* ``solution.npz``: times, states, controls and per-knot contact wrenches (see
  :class:`rh5opt.solution.Solution`);
* unless disabled: ``analysis.json``, figures and the 1 kHz trajectory (:mod:`rh5opt.report`).

A solve that does not converge is reported as such (``converged: false`` and the solver's
status) and the command exits non-zero; a solve that produced non-finite numbers writes no
solution at all.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .cases import Case, load_case
from .evaluator import ProblemEvaluator
from .export.atomic import write_text_atomic
from .problem import Problem
from .solution import Solution
from .solvers import BoxFDDP, FDDP, VerboseCallback

FEET = ("left", "right")


SOLVERS = ("fddp", "ipopt")


@dataclass
class ProblemResult:
    """One solved problem of a case (a case may chain several)."""

    problem: Problem
    result: Any            # rh5opt.solvers SolveResult, or the Ipopt view below
    values: dict           # per knot: "forces" (and, for FDDP, xnext, cost, terms)
    max_gap: float
    build_time: float


@dataclass
class _IpoptView:
    """An Ipopt result read through the fields the FDDP path reports."""

    xs: list
    us: list
    cost: float
    converged: bool
    status: str
    iterations: int
    stop: float
    timings: dict


def _solver(case: Case, evaluator: ProblemEvaluator, verbose: bool):
    cls = BoxFDDP if case.solver.name == "box-fddp" else FDDP
    callbacks = [VerboseCallback()] if verbose else []
    return cls(evaluator, th_stop=case.solver.th_stop, callbacks=callbacks)


def max_gap(evaluator: ProblemEvaluator, xs, values: dict) -> float:
    """Largest dynamics defect ``‖f(x_k, u_k) ⊖ x_{k+1}‖∞`` along a trajectory."""
    gaps = [np.max(np.abs(evaluator.difference(xs[k + 1], values["xnext"][k])))
            for k in range(evaluator.T)]
    return float(max(gaps)) if gaps else 0.0


def solve_problem(case: Case, problem: Problem, *, max_iter: int, threads: int = 1,
                  verbose: bool = True, warm: tuple | None = None) -> ProblemResult:
    evaluator = ProblemEvaluator(problem, threads=threads, verbose=verbose)
    init_reg, feasible = case.solver.init_reg, False
    if warm is None:
        xs = [problem.x0.copy() for _ in range(problem.T + 1)]
        us = problem.quasi_static_controls(xs)
    else:
        # A warm start that is already a rollout (no gaps) is flagged feasible and starts at
        # the smallest regularization, so that a converged guess stops at once.
        xs, us = [np.asarray(x) for x in warm[0]], [np.asarray(u) for u in warm[1]]
        xnext, _ = evaluator.calc_all(xs, us)
        feasible = all(np.max(np.abs(evaluator.difference(xs[k + 1], xnext[k]))) < 1e-12
                       for k in range(problem.T))
        init_reg = 1e-9 if feasible else init_reg
    solver = _solver(case, evaluator, verbose)
    result = solver.solve(xs, us, max_iter=max_iter, init_reg=init_reg, is_feasible=feasible)
    values = evaluator.evaluate_all(result.xs, result.us)
    return ProblemResult(problem, result, values, max_gap(evaluator, result.xs, values),
                         evaluator.build_time)


def solve_problem_ipopt(case: Case, problem: Problem, *, max_iter: int, hard: bool = False,
                        warm_fddp: bool = False, hessian: str = "gauss-newton",
                        verbose: bool = True) -> ProblemResult:
    """Solve with the Ipopt transcription (optionally warm-started by an FDDP solve)."""
    from .transcription import solve_ipopt

    warm, build = None, 0.0
    if warm_fddp:
        first = solve_problem(case, problem, max_iter=case.solver.max_iter, verbose=verbose)
        warm, build = (first.result.xs, first.result.us), first.build_time
    r = solve_ipopt(problem, hard_constraints=hard, warm_start=warm, max_iter=max_iter,
                    hessian=hessian, verbose=verbose)
    forces = [np.asarray(f) for f in r.forces] + [np.zeros(0)]
    view = _IpoptView(list(r.xs), list(r.us), float(r.cost), bool(r.converged), r.status,
                      int(r.iterations), float(r.max_constraint_violation),
                      {"total": float(r.solve_time_s)})
    gap = float(r.violations.get("defects", r.max_constraint_violation))
    part = ProblemResult(problem, view, {"forces": forces}, gap, build + float(r.build_time_s))
    part.ipopt = r  # the full Ipopt result (violations per constraint, statistics)
    return part


def to_solution(case: Case, parts: list[ProblemResult]) -> Solution:
    """Concatenate the solved problems of a case into one :class:`Solution`."""
    times, xs, us, kinds, contacts, wrenches = [], [], [], [], [], []
    t_offset = 0.0
    nu = parts[0].problem.robot.nu
    for part in parts:
        prob, res = part.problem, part.result
        knots = prob.all_knots
        t0 = knots[0].time
        for k, knot in enumerate(knots):
            times.append(t_offset + knot.time - t0)
            xs.append(np.asarray(res.xs[k]))
            if k < prob.T:
                u = np.asarray(res.us[k])
                us.append(u if u.size == nu else np.full(nu, np.nan))
            kind = knot.kind if knot.kind != "running" else ("contact" if knot.contacts else "flight")
            kinds.append(kind)
            active = [f in knot.contacts for f in FEET]
            contacts.append(active)
            w = np.full((2, 6), np.nan)
            forces = part.values["forces"][k]
            j = 0
            names = knot.structure.functions().force_names
            for name in names:
                w[FEET.index(name)] = forces[j:j + 6]
                j += 6
            wrenches.append(w)
        t_offset = times[-1]
        if part is not parts[-1]:
            # the next problem starts from this terminal state: the junction knot is its
            # first knot, so the terminal control is the first control of the next problem
            us.append(np.full(nu, np.nan))
    result = parts[-1].result
    converged = all(p.result.converged for p in parts)
    status = "converged" if converged else next(p.result.status for p in parts if not p.result.converged)
    return Solution(
        case=case.name,
        robot_spec=dict(case.robot_spec),
        times=np.array(times), xs=np.array(xs), us=np.array(us), knot_kinds=kinds,
        contacts=np.array(contacts, dtype=bool), wrenches=np.array(wrenches),
        status=status, converged=converged, cost=float(sum(p.result.cost for p in parts)),
        iterations=int(sum(p.result.iterations for p in parts)),
        info={"problems": len(parts), "stop": float(result.stop)},
    )


def solve_case(name_or_path: str | os.PathLike | Case, out_dir: str | os.PathLike | None = None, *,
               max_iter: int | None = None, threads: int = 1, verbose: bool = True,
               outputs: bool = True, solver: str = "fddp", hard_constraints: bool = False,
               warm_start_fddp: bool = False, hessian: str = "gauss-newton") -> dict:
    """Solve a case and write its results; returns the summary (also ``summary.json``).

    ``solver="ipopt"`` solves the same problem by the Ipopt transcription, with the
    barrier terms as constraints when ``hard_constraints``; ``warm_start_fddp`` starts
    Ipopt from an FDDP solution. ``name_or_path`` may also be a :class:`Case` object, e.g.
    one edited with :meth:`Case.set`.
    """
    if solver not in SOLVERS:
        from .errors import unknown_name_error

        raise unknown_name_error("solver", solver, SOLVERS)
    if (hard_constraints or warm_start_fddp or hessian != "gauss-newton") and solver != "ipopt":
        raise ValueError("--hard-constraints, --warm-start-fddp and --hessian need --solver ipopt")
    case = name_or_path if isinstance(name_or_path, Case) else load_case(name_or_path)
    out = Path(out_dir) if out_dir is not None else Path("results") / case.name
    robot = case.robot()
    if solver == "fddp":
        max_iter = case.solver.max_iter if max_iter is None else int(max_iter)
    t_start = time.perf_counter()
    parts: list[ProblemResult] = []
    x0 = None
    for index in range(case.count):
        problem = case.build(robot, x0=x0, index=index)
        if verbose:
            print(f"rh5opt: {problem.summary()}")
        if solver == "ipopt":
            part = solve_problem_ipopt(case, problem, max_iter=max_iter if max_iter is not None
                                       else 3000, hard=hard_constraints, warm_fddp=warm_start_fddp,
                                       hessian=hessian, verbose=verbose)
        else:
            part = solve_problem(case, problem, max_iter=max_iter, threads=threads, verbose=verbose)
        parts.append(part)
        if not part.result.converged:
            break
        x0 = np.asarray(part.result.xs[-1])
    wall = time.perf_counter() - t_start
    finite = all(p.result.status != "nan" and np.all(np.isfinite(np.asarray(p.result.xs)))
                 for p in parts)
    summary: dict[str, Any] = {
        "case": case.name,
        "title": case.title,
        "robot": robot.name,
        "variant": robot.variant,
        "nv": robot.nv,
        "knots": int(sum(p.problem.T + 1 for p in parts)),
        "running_knots": int(sum(p.problem.T for p in parts)),
        "problems": len(parts),
        "problems_in_case": case.count,
        "solver": case.solver.name if solver == "fddp" else
        ("ipopt (hard constraints)" if hard_constraints else "ipopt"),
        "iterations": int(sum(p.result.iterations for p in parts)),
        "converged": bool(finite and len(parts) == case.count and all(p.result.converged for p in parts)),
        "status": parts[-1].result.status if parts[-1].result.converged or not finite else
        next(p.result.status for p in parts if not p.result.converged),
        "cost": float(sum(p.result.cost for p in parts)),
        "stop": float(parts[-1].result.stop),
        "solve_time_s": float(sum(p.result.timings.get("total", 0.0) for p in parts)),
        "build_time_s": float(sum(p.build_time for p in parts)),
        "wall_time_s": wall,
        "max_gap": float(max(p.max_gap for p in parts)),
        "max_cop_outside_m": None,
        "output_dir": str(out),
    }
    if solver == "ipopt":
        summary["max_constraint_violation"] = float(max(p.ipopt.max_constraint_violation
                                                        for p in parts))
        summary["ipopt_status"] = [p.ipopt.return_status for p in parts]
    out.mkdir(parents=True, exist_ok=True)
    if finite:
        solution = to_solution(case, parts)
        solution.save(out / "solution.npz")
        from .analysis import analyze

        analysis = analyze(solution, robot)
        summary["max_cop_outside_m"] = float(analysis.stability.max_cop_outside_m)
        summary["classification"] = analysis.stability.classification
        if outputs:
            from .report import write_outputs

            write_outputs(solution, robot, out, figures=True)
    else:
        summary["message"] = "the solver produced non-finite values; no solution was written"
    write_text_atomic(out / "summary.json", json.dumps(summary, indent=2, allow_nan=False) + "\n")
    return summary
