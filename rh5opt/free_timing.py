"""Phase durations as decision variables in the DDP core (issue 26): an outer loop over the
free time steps around the box-FDDP solve of the trajectory.

The problem is ``min over dt ∈ [min, max] of J*(dt) + w_time · Σ_g n_g dt_g`` where
``J*(dt)`` is the optimum of the whole-body problem at the time steps ``dt`` (one per tied
group ``g`` of phases, :mod:`rh5opt.knots.free_dt`; ``n_g`` its running knots).

**The choice.** The durations are the slow variables of an outer loop, not extra states of
the DDP: there are a handful of them (one per group), each couples every knot of its
phases, and DDP's Riccati recursion has no place for a parameter shared by many knots
(augmenting the state with it, or holding per-knot copies equal with the augmented
Lagrangian, makes every knot's derivatives larger and the convergence that of the
multipliers). The outer loop instead uses what DDP gives exactly:

* **the gradient** of ``J*`` by the envelope theorem: at an optimum of the controls, the
  derivative of the optimal cost with respect to a time step is its partial derivative
  with the controls held, ``dJ*/d dt_g = Σ_{k ∈ g} ∂l_k/∂dt + λ_{k+1}ᵀ ∂f_k/∂dt``, with the
  costates ``λ_T = ∂l_T/∂x``, ``λ_k = ∂l_k/∂x + F_xᵀ λ_{k+1}`` (the value gradients of
  the converged, feasible trajectory; clamped controls stay clamped to first order, so
  box bounds do not change it) and the knots' exact time-step sensitivities
  (:func:`rh5opt.knots.free_dt.time_step_sensitivities`). :func:`duration_gradient`.
* **the step**: L-BFGS-B (SciPy) on the box of the time-step bounds — a bounded
  quasi-Newton method that needs only values and gradients (the second derivative of
  ``J*`` in ``dt`` would need the trajectory's sensitivity, a second Riccati sweep per
  duration), with the projected gradient as its stopping test.
* **each inner solve warm-started** from the best trajectory found so far; only knot
  parameters change between solves (the ``time_step`` rows), so the compiled structures
  are loaded from the cache, never rebuilt.

Costs: one inner solve per outer function evaluation. Measured on the shared 2-core
machine at load 3–5 (``/tmp``-free scripts in the issue's closing note), box-FDDP inside at
``th_stop`` 1e-9, steps free in [5, 20] ms for take-off, flight and landing:

* J1 (``problems/jump-in-place-free-timing.toml``): 17 evaluations, 344 inner iterations,
  8–10 s, against 64 iterations and 1.9 s for the fixed-timing solve (4–5×); objective
  5447.5 → 1257.11, flight and landing steps on their lower bound, take-off 19.94 ms
  (a flat direction: 19.90–20.0 ms differ by < 1e-8 of the cost);
* J2 with the same bounds: 19 evaluations, 3210 inner iterations, 83 s against 85
  iterations and 2.0 s fixed (~40×): warm starts from a neighbour's optimum at another
  time step take 90–390 iterations, and two stalled and were solved again from the first
  guess. Objective 7466.5 → 4511.75, flight step 6.742 ms (interior: a 0.196 s flight),
  take-off on its upper bound, landing on its lower.

Most evaluations are L-BFGS-B line-search trials near the optimum: ``J*`` has kinks where
the set of clamped torques changes, which a quasi-Newton model does not see.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from rh5opt.compiled.problem import CompiledProblem
from rh5opt.knots.free_dt import TIME_STEP, time_step_sensitivities
from rh5opt.problem import Problem
from rh5opt.solvers import make_solver
from rh5opt.solvers.settings import SolverSettings

#: A bound counts as active when the step is within this much (s) of it.
ACTIVE_BOUND_S = 1e-9


def time_step_groups(problem: Problem) -> dict[str, dict]:
    """``problem.info["time_steps"]`` (the builder's record of the free groups); ValueError
    for a problem without free time steps."""
    groups = problem.info.get("time_steps")
    if not groups:
        raise ValueError(f"problem {problem.name!r} has no free time step: give a phase "
                         "dt = { min, max } in its case")
    return groups


def with_time_steps(problem: Problem, values: Mapping[str, float]) -> Problem:
    """``problem`` with the free groups' time steps set to ``values`` (s, by group): the
    knots' ``time_step`` parameters and every knot's time; the structures are the same
    objects (nothing is rebuilt or recompiled)."""
    groups = time_step_groups(problem)
    unknown = set(values) - set(groups)
    if unknown:
        raise ValueError(f"no free time step named {sorted(unknown)[0]!r}; the problem's are "
                         f"{sorted(groups)}")
    step_of = {}
    info = {}
    for name, g in groups.items():
        value = float(values.get(name, g["value"]))
        if not (np.isfinite(value) and g["min"] <= value <= g["max"]):
            raise ValueError(f"time step of {name!r}: {value} lies outside "
                             f"[{g['min']}, {g['max']}]")
        info[name] = {**g, "value": value}
        for k in g["knots"]:
            step_of[k] = value
    knots, t = [], problem.knots[0].time
    for k, knot in enumerate(problem.knots):
        params = dict(knot.params)
        if k in step_of:
            params[TIME_STEP] = np.array([step_of[k]])
        new = dataclasses.replace(knot, params=params, time=t)
        knots.append(new)
        t += new.dt
    terminal = dataclasses.replace(problem.terminal, time=t)
    return dataclasses.replace(problem, knots=knots, terminal=terminal,
                               info={**problem.info, "time_steps": info})


def duration_gradient(compiled: CompiledProblem, xs, us) -> dict[str, float]:
    """``dJ/d dt_g`` of the knot costs along ``(xs, us)`` with the controls held (at an
    optimum of the controls: the gradient of the optimal cost, see the module docstring),
    per free group of ``compiled.problem``."""
    problem = compiled.problem
    groups = time_step_groups(problem)
    T = problem.T
    D = compiled.calc_diff_all(xs, us)
    ndx = compiled.ndx
    lam = [None] * (T + 1)
    lam[T] = np.asarray(D.Lz[T], dtype=float)[:ndx]
    for k in range(T - 1, -1, -1):
        Fx = np.asarray(D.Fz[k], dtype=float)[:, :ndx]
        lam[k] = np.asarray(D.Lz[k], dtype=float)[:ndx] + Fx.T @ lam[k + 1]
    out = {}
    for name, g in groups.items():
        total = 0.0
        for k in g["knots"]:
            group, _ = compiled.knot_group(k)
            F = compiled.groups[group].functions
            fdt, ldt = time_step_sensitivities(F, xs[k], us[k], compiled.knot_parameters(k))
            total += ldt + float(lam[k + 1] @ fdt)
        out[name] = total
    return out


@dataclass
class OuterIteration:
    """One evaluation of the outer objective: the time steps, the inner optimum there, the
    total (with the time weight), its gradient, the inner solve."""

    evaluation: int
    time_steps: dict[str, float]
    cost: float
    objective: float
    gradient: dict[str, float]
    inner_iterations: int
    inner_status: str
    gap: float
    seconds: float


@dataclass
class FreeTimingResult:
    """The optimum over trajectories and durations (:func:`solve_free_timing`)."""

    problem: Problem                 # at the chosen time steps
    result: object                   # the inner SolveResult there
    time_steps: dict[str, float]
    objective: float                 # knot costs + time weight × free durations
    converged: bool
    message: str
    log: list[OuterIteration] = field(default_factory=list)
    wall_time: float = 0.0

    def bound_activity(self) -> dict[str, str | None]:
        """Per group: ``"min"`` or ``"max"`` where the step lies on that bound, else None."""
        out = {}
        for name, g in self.problem.info["time_steps"].items():
            v = self.time_steps[name]
            out[name] = ("min" if v - g["min"] <= ACTIVE_BOUND_S
                         else "max" if g["max"] - v <= ACTIVE_BOUND_S else None)
        return out

    def summary(self) -> dict:
        """What ``summary.json`` records of the durations."""
        groups = self.problem.info["time_steps"]
        return {"objective": self.objective, "converged": self.converged,
                "message": self.message, "outer_evaluations": len(self.log),
                "inner_iterations": int(sum(r.inner_iterations for r in self.log)),
                "groups": {name: {"dt": self.time_steps[name], "min": g["min"], "max": g["max"],
                                  "knots": len(g["knots"]), "phases": g["phases"],
                                  "duration_s": self.time_steps[name] * len(g["knots"]),
                                  "active_bound": self.bound_activity()[name]}
                           for name, g in groups.items()},
                "duration_s": float(self.problem.duration)}


def solve_free_timing(problem: Problem, settings: SolverSettings | None = None, *,
                      warm_start=None, inner_max_iter: int = 500, max_outer: int = 30,
                      rtol: float = 1e-9, ftol: float = 1e-11,
                      callback: Callable[[OuterIteration], None] | None = None,
                      verbose: bool = False) -> FreeTimingResult:
    """Minimize ``problem``'s cost over trajectories and its free time steps (module
    docstring). ``settings``: the inner DDP-family solver (default box-FDDP, ``th_stop``
    1e-10 so that the envelope gradient is that of the optimum); ``warm_start``: ``(xs,
    us)``, else the problem's ``x0`` and quasi-static controls. Stops when the projected
    gradient promises less than ``rtol · max(1, |J₀|)`` over the whole box (L-BFGS-B's
    ``pgtol`` = that over the widest bound range; J₀ the first evaluation's objective) or
    the objective decreases by less than ``ftol`` relative; ``callback`` is given every
    outer evaluation."""
    from scipy.optimize import minimize

    groups = time_step_groups(problem)
    names = list(groups)
    settings = settings or SolverSettings(kind="box-fddp", th_stop=1e-10)
    weight = float(problem.info.get("time_weight", 0.0))
    counts = {n: len(groups[n]["knots"]) for n in names}
    if warm_start is None:
        xs = [problem.x0.copy() for _ in range(problem.T + 1)]
        warm = (xs, problem.quasi_static_controls(xs))
    else:
        warm = (list(warm_start[0]), list(warm_start[1]))
    t_start = time.perf_counter()
    best: dict = {"objective": np.inf}
    log: list[OuterIteration] = []
    seen: dict[tuple, tuple[float, np.ndarray]] = {}
    lower = np.array([groups[n]["min"] for n in names])
    upper = np.array([groups[n]["max"] for n in names])

    def projected_gradient(z, gradient) -> float:
        """L-BFGS-B's measure: max |P(z - g) - z| on the box."""
        return float(np.max(np.abs(np.clip(z - gradient, lower, upper) - z)))

    def evaluate(z: np.ndarray):
        key = tuple(float(v) for v in z)
        if key in seen:
            return seen[key]
        t0 = time.perf_counter()
        steps = dict(zip(names, key))
        candidate = with_time_steps(problem, steps)
        compiled = CompiledProblem(candidate, verbose=False)
        start = best.get("warm", warm)
        solver = make_solver(compiled, settings)
        result = solver.solve(start[0], start[1], max_iter=inner_max_iter)
        th_stop = settings.th_stop if settings.th_stop is not None else 1e-9
        if not result.converged and start is not warm and not result.stop <= 1e3 * th_stop:
            # a warm start that fails far from stationarity is retried from the first
            # guess, and the better solve kept: the envelope gradient needs an optimum
            # (J2 stalls at the regularization limit a few iterations from a neighbour's
            # optimum with its stop ~1e-9: that is an optimum to the precision used here)
            retry = make_solver(compiled, settings).solve(warm[0], warm[1],
                                                          max_iter=inner_max_iter)
            if retry.converged or retry.cost < result.cost:
                result = dataclasses.replace(retry, iterations=retry.iterations + result.iterations)
        grad = duration_gradient(compiled, result.xs, result.us)
        objective = float(result.cost) + weight * sum(counts[n] * steps[n] for n in names)
        gradient = np.array([grad[n] + weight * counts[n] for n in names])
        entry = OuterIteration(len(log), steps, float(result.cost), objective,
                               dict(zip(names, gradient.tolist())), int(result.iterations),
                               result.status, float(result.gap_norm), time.perf_counter() - t0)
        log.append(entry)
        if callback is not None:
            callback(entry)
        if verbose:
            print(f"outer {entry.evaluation:3d}  " + "  ".join(f"{n} {v:.6f}" for n, v in steps.items())
                  + f"  J {objective:.10e}  |proj g| {projected_gradient(z, gradient):.2e}  "
                  f"inner {entry.inner_iterations} ({entry.inner_status})")
        if objective < best["objective"]:
            best.update(objective=objective, warm=(result.xs, result.us), problem=candidate,
                        result=result, steps=steps)
        seen[key] = (objective, gradient)
        return seen[key]

    z0 = np.array([groups[n]["value"] for n in names], dtype=float)
    bounds = [(groups[n]["min"], groups[n]["max"]) for n in names]
    J0, _ = evaluate(z0)
    widest = max(hi - lo for lo, hi in bounds) or 1.0
    pgtol = rtol * max(1.0, abs(J0)) / widest
    outcome = minimize(evaluate, z0, jac=True, method="L-BFGS-B", bounds=bounds,
                       options={"maxiter": max_outer, "gtol": pgtol, "ftol": ftol})
    final = dict(zip(names, (float(v) for v in outcome.x)))
    if best.get("steps") != final:  # L-BFGS-B returns its last accepted point
        evaluate(np.asarray(outcome.x, dtype=float))
    inner_ok = best["result"].converged
    return FreeTimingResult(best["problem"], best["result"], dict(best["steps"]),
                            float(best["objective"]), bool(outcome.success and inner_ok),
                            str(outcome.message), log, time.perf_counter() - t_start)
