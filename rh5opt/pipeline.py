"""The pipeline of a case's solve: build, compile, solve, check, and write the results.

:func:`run_case` is the one orchestrator: ``rh5opt solve`` runs it into a result folder
(:func:`solve_case`) and the one-call API ``rh5opt.solve("W2", {"phases[1].height": 0.08})``
(:func:`rh5opt.plan.solve`, which returns a :class:`~rh5opt.plan.Plan`) runs it in memory
or into a folder. What follows is the lower-level API they are built on.

``solve_case`` is what ``rh5opt solve`` runs. Before anything is built it checks the case's
size (:mod:`rh5opt.case.size`) and the output folder; it then builds the first problem
(so that a bad phase is reported before the folder is touched) and runs in the folder's
lifecycle of :mod:`rh5opt.results.run_dir`: an earlier run's outputs are moved to
``previous_run/``, ``summary.json`` says ``"running"`` until the run ends, and
``"interrupted"`` (SIGINT/SIGTERM) or ``"error"`` if it ends early. Its outputs:

* ``summary.json``: case, robot, sizes, solver, iterations, convergence, status, cost, stop
  (and ``stop_quantity``, what it measures), times (see below), ``max_cop_outside_m``,
  ``max_gap`` (largest dynamics defect), ``stages`` (every solver run, e.g. the FDDP warm
  start of Ipopt, with its iterations, status and times), the size ``estimate``, the
  list of ``files``, the balance ``classification`` and ``verdict``; with hard constraints
  also ``max_constraint_violation`` and ``constraint_violations`` (the largest violation of
  each kind of constraint: ``friction``, ``cop``, ``limits``, in their own units) and, for
  a solve reported infeasible, ``infeasibility_evidence`` (what showed it);
* ``solution.npz``: times, states, controls and per-knot contact wrenches (see
  :class:`rh5opt.results.solution.Solution`);
* unless disabled: ``analysis.json``, figures and the 1 kHz trajectory (:mod:`rh5opt.report`).

Times, in seconds: ``build_time_s`` generating, compiling and loading the knot functions
and every library built for them — the native runtime too, which a machine's first run
compiles (and, for Ipopt, assembling the NLP); ``solve_time_s`` everything the solve itself
takes after that: constructing the solvers (binding the loaded kernels), their iterations
and the evaluation of the solution (values, forces, defects), over every stage and
problem; ``times_s`` the same by name (``build``, ``solver_setup``, ``iterations``,
``evaluation``, ``analysis``, ``outputs``); ``wall_time_s`` the whole call.

A solve that does not converge is reported as such (``converged: false`` and the solver's
status) and the command exits non-zero; a solve that produced non-finite numbers writes no
solution at all.
"""

from __future__ import annotations

import dataclasses
import os
import time
from contextlib import nullcontext
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from rh5opt.case.schema import Case, load_case
from rh5opt.codegen.cache import usable_cache_dir
from rh5opt.codegen.compiler import compile_disabled
from rh5opt.compiled import CompiledProblem
from rh5opt.phases import surface_from_record
from rh5opt.problem import Problem
from rh5opt.results.run_dir import RunDirectory, check_output_dir
from rh5opt.runtime import load_library
from rh5opt.case.size import SizeLimits, check_case_size
from rh5opt.results.solution import Solution
from rh5opt.solvers import VerboseCallback, make_solver
from rh5opt.solvers.augmented_lagrangian import AugmentedLagrangian, OuterVerboseCallback

FEET = ("left", "right")


SOLVERS = ("fddp", "ipopt")

#: What ``rh5opt solve`` writes into its folder (an earlier run's copies are moved aside).
OUTPUTS = ("summary.json", "solution.npz", "analysis.json", "trajectory_1khz.csv",
           "trajectory_1khz.npz", "figures")

#: What ``stop`` measures, by solver.
STOP_QUANTITY = {
    "fddp": "|d1 + d2/2|: the expected cost decrease of a full step (Crocoddyl's stopping criterion)",
    "ipopt": "inf_du: Ipopt's (scaled) dual infeasibility at the last iterate",
}

TIME_NAMES = ("build", "solver_setup", "iterations", "evaluation")

#: Entries of an Ipopt result's ``violations`` that are not inequality terms.
IPOPT_EQUALITIES = ("dynamics", "defects", "controls")


@dataclass
class ProblemResult:
    """One solved problem of a case (a case may chain several).

    ``times`` (s) by name (:data:`TIME_NAMES`), summed over ``stages``: one dict per solver
    run on this problem (an FDDP warm start, then Ipopt), each with its solver, iterations,
    status, cost, stop and times.
    """

    problem: Problem
    result: Any            # rh5opt.solvers SolveResult, or the Ipopt view below
    values: dict           # per knot: "forces" (and, for FDDP, xnext, cost, terms)
    max_gap: float
    build_time: float
    times: dict = field(default_factory=dict)
    stages: list = field(default_factory=list)
    #: The outer loop over free phase durations (rh5opt.free_timing.FreeTimingResult),
    #: for a case with free time steps; ``problem`` is then the one at the chosen steps.
    free_timing: Any = None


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


class _Progress:
    """A solver callback that keeps a run's progress (for an interrupted summary):
    ``iterations_done`` over all problems so far, and the ``last_iterate``."""

    def __init__(self, progress: dict | None):
        self.progress = progress

    def __call__(self, record) -> None:
        if self.progress is not None:
            self.progress["iterations_done"] = self.progress.get("iterations_done", 0) + 1
            self.progress["last_iterate"] = {"problem": self.progress.get("problem", 0),
                                             "iteration": record.iteration, "cost": record.cost,
                                             "stop": record.stop}


def _stage_of(progress: dict | None, stage: str) -> None:
    if progress is not None:
        progress["stage"] = stage


def _solver(case: Case, evaluator: CompiledProblem, verbose: bool, callbacks=(),
            hard: bool = False):
    settings = case.solver.settings()
    callbacks = ([VerboseCallback()] if verbose else []) + list(callbacks)
    if hard:
        return AugmentedLagrangian(evaluator, inner=settings, th_stop=case.solver.th_stop,
                                   th_viol=case.solver.constraint_tolerance, callbacks=callbacks,
                                   outer_callbacks=[OuterVerboseCallback()] if verbose else [])
    return make_solver(evaluator, settings, callbacks=callbacks)


def violations_by_kind(violations: dict[str, float]) -> dict[str, float]:
    """The largest violation per kind of constraint term (``friction_left`` → ``friction``)."""
    out: dict[str, float] = {}
    for name, value in violations.items():
        kind = name.split("_")[0]
        out[kind] = max(out.get(kind, 0.0), float(value))
    return dict(sorted(out.items()))


def max_gap(evaluator: CompiledProblem, xs, values: dict) -> float:
    """Largest dynamics defect ``‖f(x_k, u_k) ⊖ x_{k+1}‖∞`` along a trajectory."""
    gaps = [np.max(np.abs(evaluator.difference(xs[k + 1], values["xnext"][k])))
            for k in range(evaluator.T)]
    return float(max(gaps)) if gaps else 0.0


def _stage(solver: str, result, times: dict, stop_quantity: str) -> dict:
    return {"solver": solver, "iterations": int(result.iterations), "status": result.status,
            "converged": bool(result.converged), "cost": float(result.cost),
            "stop": float(result.stop), "stop_quantity": stop_quantity,
            "time_s": float(sum(times[k] for k in TIME_NAMES if k != "build")),
            "times_s": dict(times)}


def solve_problem(case: Case, problem: Problem, *, max_iter: int, threads: int = 1,
                  verbose: bool = True, warm: tuple | None = None,
                  progress: dict | None = None, hard: bool = False) -> ProblemResult:
    """Solve one problem of ``case`` with the case's DDP-family solver (optionally
    warm-started); ``hard``: the constraint terms as hard constraints
    (:class:`~rh5opt.solvers.augmented_lagrangian.AugmentedLagrangian` over that solver, on
    :class:`~rh5opt.compiled.constrained.ConstrainedProblem`).

    ``progress``, if given, is updated after every iteration (see :class:`RunDirectory`).
    """
    _stage_of(progress, "building the knot functions (code generation, compilation, loading) "
                       "and the native runtime")
    t0 = time.perf_counter()
    if hard:
        from rh5opt.compiled.constrained import ConstrainedProblem

        evaluator: CompiledProblem = ConstrainedProblem(problem, threads=threads,
                                                           verbose=verbose)
    else:
        evaluator = CompiledProblem(problem, threads=threads, verbose=verbose)
    # The problem's C view and the runtime library (compiled on a machine's first run,
    # ~5-8 s, then cached) are build time, not solver setup. Where the C view cannot be
    # had, that says why once and the solver is the Python reference.
    if evaluator.native() is not None:
        load_library()
    times = {"build": time.perf_counter() - t0}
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
    t0 = time.perf_counter()
    solver = _solver(case, evaluator, verbose, [_Progress(progress)], hard)
    times["solver_setup"] = time.perf_counter() - t0
    _stage_of(progress, f"iterating ({solver_label(case, 'fddp', hard)})")
    t0 = time.perf_counter()
    result = solver.solve(xs, us, max_iter=max_iter, init_reg=init_reg, is_feasible=feasible)
    times["iterations"] = time.perf_counter() - t0
    _stage_of(progress, "evaluating the solution")
    t0 = time.perf_counter()
    values = evaluator.evaluate_all(result.xs, result.us)
    gap = max_gap(evaluator, result.xs, values)
    times["evaluation"] = time.perf_counter() - t0
    stage = _stage(solver_label(case, "fddp", hard), result, times, STOP_QUANTITY["fddp"])
    return ProblemResult(problem, result, values, gap, evaluator.build_time, times, [stage])


def solve_problem_free_timing(case: Case, problem: Problem, *, max_iter: int,
                              verbose: bool = True, progress: dict | None = None,
                              hard: bool = False) -> ProblemResult:
    """Solve a problem with free time steps: trajectory and durations
    (:func:`rh5opt.free_timing.solve_free_timing`, the case's box-FDDP inside: the first
    solve to its ``th_stop``, at most 1e-9, the later ones to 1e-9 of the first objective
    (``inner_rtol``), at which the optimal values are right to ~1e-7 relative); ``hard``:
    each inner solve the augmented-Lagrangian one (the case's ``constraint_tolerance``)."""
    from rh5opt.free_timing import solve_free_timing

    _stage_of(progress, "iterating over the free phase durations (a trust region around "
                        + ("box-FDDP + augmented Lagrangian)" if hard else "box-FDDP)"))
    settings = case.solver.settings()
    settings = settings.replace(th_stop=min(settings.th_stop or 1e-9, 1e-9))
    outer = solve_free_timing(problem, settings, inner_max_iter=max_iter, inner_rtol=1e-9,
                              hard=hard, th_viol=case.solver.constraint_tolerance,
                              verbose=verbose)
    final = outer.problem
    t0 = time.perf_counter()
    evaluator = CompiledProblem(final, verbose=False)
    build = time.perf_counter() - t0
    t0 = time.perf_counter()
    values = evaluator.evaluate_all(outer.result.xs, outer.result.us)
    gap = max_gap(evaluator, outer.result.xs, values)
    times = {"build": build, "solver_setup": 0.0,
             "iterations": outer.wall_time, "evaluation": time.perf_counter() - t0}
    stage = _stage(solver_label(case, "fddp", hard) + " over free durations (trust region)",
                   outer.result, times, STOP_QUANTITY["fddp"])
    stage["iterations"] = int(sum(e.inner_iterations for e in outer.log))
    return ProblemResult(final, outer.result, values, gap, build, times, [stage],
                         free_timing=outer)


def _ipopt_stop(stats: dict) -> float:
    """Ipopt's dual infeasibility at the last iterate (NaN when Ipopt recorded none)."""
    inf_du = (stats.get("iterations") or {}).get("inf_du") or []
    return float(inf_du[-1]) if len(inf_du) else float("nan")


def solve_problem_ipopt(case: Case, problem: Problem, *, max_iter: int, hard: bool = False,
                        warm_fddp: bool = False, hessian: str = "gauss-newton",
                        verbose: bool = True, progress: dict | None = None) -> ProblemResult:
    """Solve with the Ipopt transcription (optionally warm-started by an FDDP solve).

    The FDDP warm start is a stage of its own in ``stages`` (iterations, status, times);
    its times count in ``times``.
    """
    from rh5opt.transcription import solve_ipopt

    warm, stages = None, []
    times = dict.fromkeys(TIME_NAMES, 0.0)
    if warm_fddp:
        first = solve_problem(case, problem, max_iter=case.solver.max_iter, verbose=verbose,
                              progress=progress)
        warm, stages = (first.result.xs, first.result.us), list(first.stages)
        times = dict(first.times)
    _stage_of(progress, "solving with Ipopt (building the NLP, then iterating)")
    r = solve_ipopt(problem, hard_constraints=hard, warm_start=warm, max_iter=max_iter,
                    hessian=hessian, verbose=verbose)
    t0 = time.perf_counter()
    forces = [np.asarray(f) for f in r.forces] + [np.zeros(0)]
    view = _IpoptView(list(r.xs), list(r.us), float(r.cost), bool(r.converged), r.status,
                      int(r.iterations), _ipopt_stop(r.ipopt_stats),
                      {"total": float(r.solve_time_s)})
    gap = float(r.violations.get("defects", r.max_constraint_violation))
    own = {"build": float(r.build_time_s), "solver_setup": 0.0,
           "iterations": float(r.solve_time_s), "evaluation": time.perf_counter() - t0}
    stages.append(_stage("ipopt (hard constraints)" if hard else "ipopt", view, own,
                         STOP_QUANTITY["ipopt"]))
    stages[-1]["max_constraint_violation"] = float(r.max_constraint_violation)
    times = {k: times[k] + own[k] for k in TIME_NAMES}
    free = None
    if r.time_steps:  # free durations: the solution on the chosen grid, summarized as DDP's
        from rh5opt.free_timing import FreeTimingResult

        problem = r.problem
        free = FreeTimingResult(problem, view, dict(r.time_steps), float(r.cost),
                                bool(r.converged), r.return_status, [], float(r.solve_time_s))
    part = ProblemResult(problem, view, {"forces": forces}, gap, times["build"], times, stages,
                         free_timing=free)
    part.ipopt = r  # the full Ipopt result (violations per constraint, statistics)
    return part


def to_solution(case: Case, parts: list[ProblemResult], *,
                constraint_tolerance: float | None = None) -> Solution:
    """Concatenate the solved problems of a case into one :class:`Solution`; a
    ``constraint_tolerance`` (the hard constraints' th_viol, when they were solved as such)
    goes into its ``info``, where the limits check reads it (:mod:`rh5opt.analysis.limits`)."""
    times, xs, us, kinds, contacts, wrenches, yaws = [], [], [], [], [], [], []
    planes: list = []   # per knot and contact: the surface's rotation (declared surfaces)
    declared = parts[0].problem.info.get("surfaces")
    com_targets, sole_targets, phases = [], [], []
    t_offset = 0.0
    nu = parts[0].problem.robot.nu
    # contacts in the robot's order (a biped's: left, right = FEET); a point contact's
    # wrench is its force and a zero moment
    names_all = parts[0].problem.robot.contact_names or FEET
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
            active = [f in knot.contacts for f in names_all]
            contacts.append(active)
            # the planned heading of each sole in contact (the analysis's support rectangles)
            yaws.append([float(knot.headings[f]) if on and f in knot.headings else None
                         for f, on in zip(names_all, active)])
            if declared is not None:
                planes.append([surface_from_record(knot.surfaces[f], declared[knot.surfaces[f]])
                               .rotation.ravel().tolist() if on and f in knot.surfaces else None
                               for f, on in zip(names_all, active)])
            w = np.full((len(names_all), 6), np.nan)
            forces = part.values["forces"][k]
            j = 0
            for contact in knot.structure.contacts:  # as functions().force_names
                row = names_all.index(contact.name)
                w[row] = 0.0
                w[row, :contact.dim] = forces[j:j + contact.dim]
                j += contact.dim
            wrenches.append(w)
            com_target, sole_target = knot_targets(knot.params, names_all)
            com_targets.append(com_target)
            sole_targets.append(sole_target)
            phases.append(knot.phase)
        t_offset = times[-1]
        if part is not parts[-1]:
            # the next problem starts from this terminal state: the junction knot is its
            # first knot, so the terminal control is the first control of the next problem
            us.append(np.full(nu, np.nan))
    result = parts[-1].result
    extra = {}
    if declared is not None:
        extra = {"surface_rotation": planes, "surfaces": declared,
                 "friction_facets": int(case.contacts.friction_facets),
                 "friction_inner": bool(case.contacts.friction_inner)}
    converged = all(p.result.converged for p in parts)
    status = "converged" if converged else next(p.result.status for p in parts if not p.result.converged)
    return Solution(
        case=case.name,
        robot_spec=dict(case.robot_spec),
        times=np.array(times), xs=np.array(xs), us=np.array(us), knot_kinds=kinds,
        contacts=np.array(contacts, dtype=bool), wrenches=np.array(wrenches),
        status=status, converged=converged, cost=float(sum(p.result.cost for p in parts)),
        iterations=int(sum(p.result.iterations for p in parts)),
        info={"problems": len(parts), "stop": float(result.stop), "mu": float(case.contacts.mu),
              "sole_yaw": yaws, **extra,
              **({"constraint_tolerance": float(constraint_tolerance)}
                 if constraint_tolerance is not None else {})},
        com_targets=np.array(com_targets), sole_targets=np.array(sole_targets), knot_phases=phases,
    )


def knot_targets(params: dict, contacts=FEET) -> tuple[np.ndarray, np.ndarray]:
    """The CoM target (3,) and contact position targets (n contacts, 3; default the biped's
    two soles) in a knot's parameters, NaN where the knot has none: ``com.ref``,
    ``track_<foot>.ref`` (a placement, or a point contact's translation) and
    ``land_<foot>.ref``."""
    from rh5opt.knots.context import placement_from_parameter

    com = np.asarray(params["com.ref"], dtype=float) if "com.ref" in params else np.full(3, np.nan)
    soles = np.full((len(contacts), 3), np.nan)
    for i, foot in enumerate(contacts):
        if f"track_{foot}.ref" in params:
            ref = np.asarray(params[f"track_{foot}.ref"], dtype=float)
            soles[i] = ref if ref.size == 3 else placement_from_parameter(ref)[1]
        elif f"land_{foot}.ref" in params:
            soles[i] = np.asarray(params[f"land_{foot}.ref"], dtype=float)
    return com, soles


def check_options(solver: str, hard_constraints: bool, warm_start_fddp: bool, hessian: str) -> None:
    """Raise ValueError for options of a solve that do not go together."""
    if solver not in SOLVERS:
        from rh5opt.util.errors import unknown_name_error

        raise unknown_name_error("solver", solver, SOLVERS)
    if (warm_start_fddp or hessian != "gauss-newton") and solver != "ipopt":
        raise ValueError("--warm-start-fddp and --hessian need --solver ipopt")


def solver_label(case: Case, solver: str, hard_constraints: bool) -> str:
    """How the summary and the log name the solver of a solve."""
    if solver == "fddp":
        return case.solver.name + (" + augmented Lagrangian (hard constraints)"
                                   if hard_constraints else "")
    return "ipopt (hard constraints)" if hard_constraints else "ipopt"


def summarize(case: Case, robot, parts: list[ProblemResult], label: str,
              solver: str, hard: bool) -> tuple[dict, bool]:
    """The summary of a solved case's parts (what ``summary.json`` holds) and whether every
    part is finite; ``label`` is :func:`solver_label`'s."""
    finite = all(p.result.status != "nan" and np.all(np.isfinite(np.asarray(p.result.xs)))
                 for p in parts)
    times = {k: float(sum(p.times.get(k, 0.0) for p in parts)) for k in TIME_NAMES}
    stages = [{"problem": i, **s} for i, p in enumerate(parts) for s in p.stages]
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
        "solver": label,
        "hard_constraints": hard,
        "iterations": int(sum(p.result.iterations for p in parts)),
        "converged": bool(finite and len(parts) == case.count and all(p.result.converged for p in parts)),
        "status": parts[-1].result.status if parts[-1].result.converged or not finite else
        next(p.result.status for p in parts if not p.result.converged),
        "cost": float(sum(p.result.cost for p in parts)),
        "stop": float(parts[-1].result.stop),
        "stop_quantity": STOP_QUANTITY[solver],
        "solve_time_s": times["solver_setup"] + times["iterations"] + times["evaluation"],
        "build_time_s": times["build"],
        "times_s": times,
        "max_gap": float(max(p.max_gap for p in parts)),
        "max_cop_outside_m": None,
        "stages": stages,
    }
    free = [p.free_timing for p in parts if p.free_timing is not None]
    if free:  # the chosen durations, their bounds' activity and the outer log
        summary["free_timing"] = [r.summary() | {"log": [dataclasses.asdict(e) for e in r.log]}
                                  for r in free]
        summary["iterations"] = int(sum(s["iterations"] for s in stages))
        summary["converged"] = bool(summary["converged"] and all(r.converged for r in free))
        if not all(r.converged for r in free):
            summary["status"] = "outer_not_converged"
    if solver == "ipopt":
        summary["max_constraint_violation"] = float(max(p.ipopt.max_constraint_violation
                                                        for p in parts))
        summary["ipopt_status"] = [p.ipopt.return_status for p in parts]
        if hard:
            terms: dict[str, float] = {}
            for p in parts:
                for name, value in p.ipopt.violations.items():
                    if name not in IPOPT_EQUALITIES:
                        terms[name] = max(terms.get(name, 0.0), value)
            summary["constraint_violations"] = violations_by_kind(terms)
    elif hard:
        terms = {}
        for p in parts:
            for name, value in p.result.violations.items():
                terms[name] = max(terms.get(name, 0.0), value)
        summary["max_constraint_violation"] = float(max(
            (p.result.max_violation for p in parts), default=0.0))
        summary["constraint_violations"] = violations_by_kind(terms)
        summary["constraint_tolerance"] = case.solver.constraint_tolerance
        summary["objective"] = float(sum(p.result.objective for p in parts))
        summary["outer_iterations"] = int(sum(len(p.result.outer) for p in parts))
        evidence = next((p.result.evidence for p in parts if getattr(p.result, "evidence", "")), "")
        if evidence:   # what showed the constraints cannot all hold (status "infeasible")
            summary["infeasibility_evidence"] = evidence
    if not summary["converged"]:
        summary["message"] = next((p.result.message for p in parts if not p.result.converged
                                   and getattr(p.result, "message", "")), "")
    return summary, finite


def analysis_fields(analysis) -> dict[str, Any]:
    """What ``summary.json`` takes from the analysis: ``max_cop_outside_m``, the balance
    ``classification`` and ``verdict`` ("not judged" for a solve that did not converge) and
    ``tracking``, the errors of the CoM and swing-foot targets against what was reached
    (:meth:`~rh5opt.analysis.tracking.TrackingReport.summary`). A robot on point contacts
    has no CoP (``max_cop_outside_m`` None) and gets ``point_contacts``, its report
    (:meth:`~rh5opt.analysis.points.PointContactReport.to_dict`)."""
    from rh5opt.analysis import PointContactReport

    tracking = analysis.tracking
    points = isinstance(analysis.stability, PointContactReport)
    # a point-contact robot has a CoP only where a surface contact stands among its points
    # (a sole beside a hand: PointContactReport.min_cop_margin_m is then not None)
    cop = not points or analysis.stability.min_cop_margin_m is not None
    out = {"max_cop_outside_m": float(analysis.stability.max_cop_outside_m) if cop else None,
           "classification": analysis.stability.classification,
           "verdict": analysis.stability.verdict,
           "tracking": tracking.summary() if tracking is not None else None}
    if points:
        out["point_contacts"] = analysis.stability.to_dict()
    return out


def _write_results(run: RunDirectory, case: Case, robot, parts, summary: dict, finite: bool,
                   outputs: bool) -> None:
    """solution.npz, and unless ``outputs`` is false the analysis, figures and 1 kHz file."""
    if not finite:
        summary["message"] = "the solver produced non-finite values; no solution was written"
        return
    run.progress["stage"] = "writing the solution"
    solution = to_solution(case, parts, constraint_tolerance=summary.get("constraint_tolerance"))
    run.record(solution.save(run.path / "solution.npz"))
    t0 = time.perf_counter()
    from rh5opt.analysis import analyze

    analysis = analyze(solution, robot, friction_facets=case.contacts.friction_facets,
                       friction_inner=case.contacts.friction_inner)
    summary.update(analysis_fields(analysis))
    summary["times_s"]["analysis"] = time.perf_counter() - t0
    if outputs:
        run.progress["stage"] = "writing analysis, figures and the 1 kHz trajectory"
        t0 = time.perf_counter()
        from rh5opt.report import write_outputs

        written = write_outputs(solution, robot, run.path, figures=True, analysis=analysis,
                                figure_cache=True)
        run.record(*(run.path / f for f in written["files"]))
        summary["times_s"]["outputs"] = time.perf_counter() - t0


def prepare_case(case: Case, *, solver: str = "fddp", max_iter: int | None = None,
                 hard_constraints: bool | None = None, limits: SizeLimits | None = None):
    """Everything a solve of ``case`` needs before it starts, each input checked:
    ``(case, robot, first_problem, hard, max_iter, estimate)``.

    ``case`` comes back with ``limits`` raised over its own ``[limits]``; ``hard`` is
    ``hard_constraints`` or the case's ``[solver] hard``; ``max_iter`` defaults to the
    case's (FDDP) or :data:`rh5opt.transcription.ipopt.IPOPT_MAX_ITER` (Ipopt); ``estimate`` is the size guard's (a case beyond the
    limits is refused with it, ValueError); the first problem is built, so a bad phase
    is reported here (:class:`~rh5opt.case.schema.CaseError`).
    """
    hard = case.solver.hard if hard_constraints is None else bool(hard_constraints)
    robot = case.robot()
    case = replace(case, limits=case.limits.raised_by(limits))
    estimate = check_case_size(case, robot, case.limits)
    if solver == "fddp":
        max_iter = case.solver.max_iter if max_iter is None else int(max_iter)
    elif max_iter is None:
        from rh5opt.transcription.ipopt import IPOPT_MAX_ITER

        max_iter = IPOPT_MAX_ITER
    first = case.build(robot, index=0)
    return case, robot, first, hard, max_iter, estimate


@dataclass
class CaseRun:
    """What :func:`run_case` did: the ``summary`` (as ``summary.json``; ``output_dir`` None
    when nothing was written), the ``case`` as solved (limits applied), its ``robot``, the
    solved ``parts`` (one :class:`ProblemResult` per problem of the case) and whether all
    their numbers are ``finite``."""

    summary: dict
    case: Case
    robot: object
    parts: list[ProblemResult]
    finite: bool


def run_case(name_or_path: str | os.PathLike | Case, out_dir: str | os.PathLike | None = None, *,
             max_iter: int | None = None, threads: int = 1, verbose: bool = True,
             outputs: bool = True, solver: str = "fddp", hard_constraints: bool | None = None,
             warm_start_fddp: bool = False, hessian: str = "gauss-newton",
             limits: SizeLimits | None = None) -> CaseRun:
    """The one orchestrator of a case's solve, which ``rh5opt solve``
    (:func:`solve_case`) and ``rh5opt.solve`` (:func:`rh5opt.plan.solve`) both run: check
    the options and the case (size guard, first problem) before anything is touched, solve
    its problems in sequence (:func:`solve_parts`), summarize; with ``out_dir`` into a
    result folder (:class:`~rh5opt.results.run_dir.RunDirectory`: previous run aside, progress,
    every output of ``rh5opt solve``, a clean status on interruption), without it in
    memory only. The arguments are :func:`solve_case`'s.
    """
    t_start = time.perf_counter()
    check_options(solver, bool(hard_constraints), warm_start_fddp, hessian)
    case = name_or_path if isinstance(name_or_path, Case) else load_case(name_or_path)
    out = None if out_dir is None else check_output_dir(out_dir)
    # a bad robot or phase is an error before the folder is touched
    case, robot, first, hard, max_iter, estimate = prepare_case(
        case, solver=solver, max_iter=max_iter, hard_constraints=hard_constraints, limits=limits)
    if out is not None and not compile_disabled():
        usable_cache_dir()  # an unusable $RH5OPT_CACHE_DIR, too, before the folder is touched
    label = solver_label(case, solver, hard)

    def solve_and_summarize(progress: dict | None):
        parts = solve_parts(case, robot, first=first, solver=solver, max_iter=max_iter,
                            threads=threads, verbose=verbose, hard=hard,
                            warm_start_fddp=warm_start_fddp, hessian=hessian, progress=progress)
        summary, finite = summarize(case, robot, parts, label, solver, hard)
        summary.update({"estimate": estimate.to_dict(),
                        "output_dir": None if out is None else str(out)})
        return parts, summary, finite

    if out is None:
        parts, summary, finite = solve_and_summarize(None)
        summary["wall_time_s"] = time.perf_counter() - t_start
        return CaseRun(summary, case, robot, parts, finite)
    run = RunDirectory(out, "solve", outputs=OUTPUTS)
    preparing = nullcontext()
    if outputs:  # a first run imports what its figures need while its knot functions build
        from rh5opt.knots.compiled import while_building
        from rh5opt.report import prepare_outputs

        preparing = while_building(prepare_outputs)
    with preparing, run.start({"case": case.name, "title": case.title, "robot": robot.name,
                    "variant": robot.variant, "nv": robot.nv, "solver": label,
                    "problems_in_case": case.count, "estimate": estimate.to_dict(),
                    "output_dir": str(out)}):
        parts, summary, finite = solve_and_summarize(run.progress)
        _write_results(run, case, robot, parts, summary, finite, outputs)
        summary["wall_time_s"] = time.perf_counter() - t_start
        return CaseRun(run.finish(summary), case, robot, parts, finite)


def solve_case(name_or_path: str | os.PathLike | Case, out_dir: str | os.PathLike | None = None, *,
               max_iter: int | None = None, threads: int = 1, verbose: bool = True,
               outputs: bool = True, solver: str = "fddp", hard_constraints: bool | None = None,
               warm_start_fddp: bool = False, hessian: str = "gauss-newton",
               limits: SizeLimits | None = None) -> dict:
    """Solve a case and write its results (``rh5opt solve``); returns the summary (also
    ``summary.json``). :func:`run_case` into ``out_dir`` (default ``results/<case>``).

    ``hard_constraints`` (default: the case's ``[solver] hard``) turns the barrier terms
    (friction cone with unilaterality, CoP, joint limits) into hard constraints: with
    ``solver="fddp"`` solved by the augmented-Lagrangian loop over the case's box-FDDP,
    with ``solver="ipopt"`` by the Ipopt transcription (the cross-check);
    ``warm_start_fddp`` starts Ipopt from an FDDP solution. ``name_or_path`` may also be
    a :class:`Case` object, e.g. one edited with :meth:`Case.set`. ``limits`` raise (or lower) the size guard's maxima,
    over the case's own ``[limits]``; a case beyond them is refused before anything is
    built (ValueError with the estimate).

    Bad input raises ValueError before the output folder is touched. A run stopped by
    SIGINT/SIGTERM (with :func:`rh5opt.util.interrupts.signals_as_interrupts` active, as in the
    CLI) or KeyboardInterrupt leaves ``"status": "interrupted"`` in ``summary.json`` and
    re-raises; one stopped by an error leaves ``"status": "error"``.
    """
    if out_dir is None:
        check_options(solver, bool(hard_constraints), warm_start_fddp, hessian)
        case = name_or_path if isinstance(name_or_path, Case) else load_case(name_or_path)
        out_dir = Path("results") / case.name
        name_or_path = case
    return run_case(name_or_path, out_dir, max_iter=max_iter, threads=threads, verbose=verbose,
                    outputs=outputs, solver=solver, hard_constraints=hard_constraints,
                    warm_start_fddp=warm_start_fddp, hessian=hessian, limits=limits).summary


def solve_parts(case: Case, robot, *, first: Problem | None = None, solver: str = "fddp",
                max_iter: int, threads: int = 1, verbose: bool = True, hard: bool = False,
                warm_start_fddp: bool = False, hessian: str = "gauss-newton",
                progress: dict | None = None) -> list[ProblemResult]:
    """Solve the problems of ``case`` in sequence, each from the previous one's final state
    (thesis Eq. 5.1), stopping after the first that does not converge; writes nothing.

    ``first`` is the case's first problem if already built. ``progress``, if given, is
    updated as :class:`~rh5opt.results.run_dir.RunDirectory` expects.
    """
    parts: list[ProblemResult] = []
    x0 = None
    for index in range(case.count):
        problem = first if index == 0 and first is not None else case.build(robot, x0=x0, index=index)
        if progress is not None:
            progress.update({"stage": "building the problem", "problem": index})
        if verbose:
            print(f"rh5opt: {problem.summary()}")
        if "time_steps" in problem.info and solver != "ipopt":
            part = solve_problem_free_timing(case, problem, max_iter=max_iter, verbose=verbose,
                                             progress=progress, hard=hard)
        elif solver == "ipopt":
            part = solve_problem_ipopt(case, problem, max_iter=max_iter, hard=hard,
                                       warm_fddp=warm_start_fddp, hessian=hessian,
                                       verbose=verbose, progress=progress)
        else:
            part = solve_problem(case, problem, max_iter=max_iter, threads=threads,
                                 verbose=verbose, progress=progress, hard=hard)
        parts.append(part)
        if progress is not None:
            progress["problems_done"] = len(parts)
        if not part.result.converged:
            break
        x0 = np.asarray(part.result.xs[-1])
    return parts
