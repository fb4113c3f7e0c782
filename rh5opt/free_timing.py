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
  with the controls held, ``dJ*/d dt_g = Σ_{k ∈ g} ∂l_k/∂dt + λ_{k+1}ᵀ ∂f_k/∂dt``, with
  costates ``λ_T = ∂l_T/∂x`` and the knots' exact time-step sensitivities
  (:func:`rh5opt.knots.free_dt.time_step_sensitivities`; clamped controls stay clamped
  to first order, so box bounds do not change it). :func:`duration_gradient`. The
  costates are the **closed-loop** ones of the inner solve's policy ``δu = −K δx``:
  ``λ_k = l_x − Kᵀ l_u + (F_x − F_u K)ᵀ λ_{k+1}``, equal to the open-loop
  ``l_x + F_xᵀ λ_{k+1}`` at an exact optimum, but bounded where the open-loop ones
  are not: a walking or jumping robot's dynamics are unstable, W2's open-loop costates
  grow ×2 per knot backwards (1e36 at the first knot, gradients of 1e35) and J2's
  amplified the inner solve's leftover control gradients into take-off gradients that
  flipped sign between neighbours 2 µs apart. With the closed-loop costates W2
  converges and J2 needs no value check (below).
* **the step**: a trust-region quasi-Newton method on the box of the time-step bounds
  (:func:`solve_free_timing`), chosen over L-BFGS-B, the loop's first version, from what
  J2's outer problem showed: (i) a few variables, each inner solve costly and cheaper the
  nearer its warm start, so every trial is kept within a radius (max-norm, intersected
  with the bounds) that grows only on good agreement of model and values (Conn, Gould &
  Toint, *Trust-Region Methods*, SIAM 2000) — L-BFGS-B's first step is a
  projected steepest-descent step to a corner of the box (J2: 365 inner iterations) and
  its line search keeps trying points far from the last optimum; (ii) the model's first
  Hessian from forward differences of the exact envelope gradients at the start (one
  near, warm-started solve per group, ~10–20 inner iterations each), then damped BFGS
  updates (Powell), so the steps are Newton steps from the first one; (iii) safeguards
  for a wrong gradient — the values decide: a trial is accepted on its actual decrease,
  a step off an active bound is taken only when a one-sided value difference confirms
  it, a trial that increases the value has the iterate's gradient replaced by value
  differences, and a row of the secant pair whose step stays on its bound is not used
  (the inexact-gradient conditions of derivative-based trust regions: Carter, SIAM J.
  Numer. Anal. 28, 1991; Conn et al.). They were what made J2 converge with the
  open-loop costates (883 inner iterations); with the closed-loop ones J2 takes none
  and J1 two rounds of checks near its optimum.
* **inexact inner solves**: the inner tolerance may be relative to the cost
  (``inner_rtol``; the pipeline uses 1e-9 of the first objective: J2 7.5e-6 instead of
  1e-9; box-FDDP converges only linearly in some of J2's valleys, ~0.97 per iteration
  near the take-off step's upper bound: 440 iterations to 1e-9, ~90 to 7.5e-6; the
  values then agree to 1e-7 relative). An inner tolerance tied to the outer step's
  predicted decrease (Eisenstat & Walker's forcing terms, SIAM J. Sci. Comput. 17, 1996;
  the bilevel version: Pedregosa, ICML 2016) was tried with the open-loop costates and
  dropped: capped at 1e-7 or 1e-6 of the cost, J2's trials were 10–30 iterations cheaper
  each, but the gradients too wrong for the model and the values too noisy (±0.05) for
  the ratio test: the loop stalled at take-off 16.3 / 16.5 ms, objective 4765 / 4755
  (the optimum: 4511.75). With the closed-loop costates it has not been tried again.
* **each inner solve warm-started** from the current iterate's optimum, with the initial
  regularization ``warm_init_reg`` (the guess has gaps at the new steps: from ``reg_min``
  the first 8 of 32 iterations of a J2 neighbour were rejected raising it; a feasible
  closed-loop rollout with the last feedback gains drifted 1.1 in the state and took
  more iterations); only knot parameters change between solves (the ``time_step`` rows),
  so the first evaluation's compiled functions (and their maps, and the state manifold's
  symbols) serve every later one (``CompiledProblem(..., shared=...)``): J1's evaluations
  cost ~0.13 s of CPU each in loading them again before.

**Hard constraints** (``hard=True``; issue 26's "within every limit"). Each inner solve
is then the augmented-Lagrangian solve of the problem with its constraint terms as hard
constraints ``c ≤ 0`` (:class:`~rh5opt.compiled.constrained.ConstrainedProblem`, whose
free-dt knots keep their ``time_step`` parameter; :mod:`rh5opt.solvers.augmented_lagrangian`),
the outer objective its ``objective`` (the cost without the constraint terms), ``J_h*(dt)``.
Why the envelope gradient stays right: at a KKT point of the hard problem with multipliers
``μ``, the derivative of its optimal value in a parameter is that of its Lagrangian
``J + Σ μᵀ c`` at the optimum with ``μ`` held (the envelope theorem of constrained
problems, under strict complementarity and the constraints' linear independence; e.g.
Fiacco, *Introduction to Sensitivity and Stability Analysis*, 1983). The last inner problem
of a converged augmented-Lagrangian solve is ``min J + Σ_k dt_k Σ ½ ρ max(c + s, 0)²``
with its shifts ``s = λ/ρ`` and penalties held; its minimizer is the hard optimum (to the
primal tolerance) and its own envelope gradient — the closed-loop costates above, applied
to the augmented problem, with the final inner problem's gains — carries, through the
states, the multipliers ``dt_k ρ max(c + s, 0) = dt_k λ⁺ = μ`` (converged: ``λ⁺ = λ``),
i.e. exactly the Lagrangian's. The one difference is the explicit term of a free-dt knot,
whose cost the time step scales: the inner terms are ``½ ρ max(c + s, 0)²``, which at a
converged, complementary point equal ``½ ρ s²`` on the active rows (``c = 0``) where the
Lagrangian's ``μᵀ c`` is 0; the Powell–Hestenes–Rockafellar form ``(max(λ + ρ c, 0)² −
λ²) / 2ρ`` has the constant ``−½ ρ s²`` that the inner solver, which it does not change,
omits. :func:`duration_gradient` subtracts it per knot
(:meth:`~rh5opt.compiled.constrained.ConstrainedProblem.shift_constants`): then it is the
derivative of the final inner problem's PHR augmented Lagrangian with its shifts and
penalties held, which equals the Lagrangian's. tests/test_free_dt.py holds it to central
differences of the hard optimum on the tiny robot (2.6e-7 and 1e-7 relative; without the
constant 3e-4 and 2e-4 off, with the penalized problem's cost 7e-2). The C outer loop does
not hand back its last inner gains, so one inner iteration of the final inner problem from
the hard result gives them (:func:`final_gains`: one backward pass). Each evaluation's
augmented-Lagrangian solve starts from zero multipliers (its API has no multiplier warm
start; the trajectory is warm): a hard evaluation costs several outer iterations.

Measured (the shared 2-core machine at load 1.2–1.5, min of 3 runs, wall and CPU seconds
of the whole outer solve from the case's first guess, box-FDDP inside, ``inner_rtol``
1e-9; against the fixed-timing box-FDDP solve at ``th_stop`` 1e-9 from the same guess; at
load 15–18 the walls were ~10× longer, the ratios the same):

* J1 (``problems/jump-in-place-free-timing.toml``; take-off, flight and landing steps
  free in [5, 20] ms): 11 evaluations, 141 inner iterations, 3.70 s wall / 3.58 s CPU
  against 64 iterations, 1.05 s / 1.02 s fixed (3.5×); objective 5447.54 →
  1249.2488, take-off 14.205 ms, flight and landing on their lower bounds. The L-BFGS-B
  loop ended at take-off 19.94 ms, objective 1257.11 (a cold inner solve there:
  1257.1124): another, worse local minimum in the take-off step; the open-loop trust
  region stopped at 14.860 ms, 1249.3782 — ``J*`` is flat there (1e-4 relative over
  0.7 ms). Ipopt with the exact Hessian (rh5opt.transcription): take-off 14.20695 ms,
  1249.24879 (2.1e-6 s, 1.3e-9 relative from this loop), 100 s of wall at load ~15
  (this loop: 28.7 s there).
* J2 (problems/jump-forward.toml with ``hard = false``, 29 flight knots, the same
  bounds): 10 evaluations, 303 inner iterations, 5.73 s wall / 5.69 s CPU against 85
  iterations, 1.68 s / 1.66 s fixed (3.4×; the L-BFGS-B loop: 19 evaluations, 3210
  iterations, 36× in CPU); objective 7466.51 → 4511.75338 (L-BFGS-B at ``th_stop`` 1e-9:
  4511.75330, 1.7e-8 relative apart), take-off on its upper bound, flight 6.7423 ms
  (L-BFGS-B 6.7424), landing on its lower bound; Ipopt with the exact Hessian: the same
  bounds, flight 6.742366 ms, 4511.75330 (2.6e-8 s, 1.7e-8 relative), 1633 s of wall
  with its cold compile at load ~15 (this loop: 44.5 s there).
* W2 (``problems/walk-dynamic-free-timing.toml``; stance and swing steps free in
  [15, 60] ms, tied across the gait): 18 evaluations, 173 inner iterations, 3.16 s wall /
  3.13 s CPU against 34 iterations, 0.31 s / 0.31 s fixed (10×: the fixed W2 solve is
  short, and each of the 18 evaluations costs a solver setup); stance 15.692 ms, swing
  22.016 ms, a 1.03 s step against the thesis's 1.5 s, objective 1581.85 → 1537.68;
  Ipopt (Gauss-Newton, from the fixed-timing FDDP optimum): ``Solve_Succeeded`` after 160
  iterations, 256 s of wall with its cold compile at load ~15, the steps to 2.5e-7 s
  and the cost to 5.5e-11 relative.
* W2 free with hard constraints (``hard=True``, the case's ``constraint_tolerance`` 1e-6;
  load ~6, one run): 15 evaluations, 208 inner iterations, stance 15.700 ms, swing
  22.017 ms, objective 1537.6918 (the penalized optimum's steps to 8 µs), every constraint
  to 2.2e-7. With 100 per second on the total duration
  (``problems/walk-dynamic-time-optimal.toml``): 10 evaluations, 142 inner iterations,
  5.0–7.9 s wall against the fixed hard W2's 0.64 s (each evaluation a hard solve from zero
  multipliers), stances on their 15 ms bound, swing 18.8252 ms (a 0.895 s step), objective
  1744.34467; Ipopt (hard, Gauss-Newton, from the fixed-timing FDDP solve): 29 iterations,
  12 s (149 s of cold build), the swing to 4.4e-8 s, the objective to 9e-11 relative.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np

from rh5opt.compiled.constrained import ConstrainedProblem
from rh5opt.compiled.problem import CompiledProblem
from rh5opt.knots.free_dt import TIME_STEP, time_step_sensitivities
from rh5opt.problem import Problem
from rh5opt.solvers import AugmentedLagrangian, make_solver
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


def duration_gradient(compiled: CompiledProblem, xs, us, gains=None) -> dict[str, float]:
    """``dJ/d dt_g`` of the knot costs along ``(xs, us)``, per free group of
    ``compiled.problem``: with the controls held (``gains`` None), or, given the inner
    solve's feedback gains (``gains[k]``: ``δu_k = -K_k δx_k``, the solvers' ``K``), along
    that closed-loop policy. At an exact optimum of the controls both are the gradient of
    the optimal cost (the module docstring). Away from it they differ by the control
    gradients ``Q_u`` times the costates' growth: the open-loop costates run backwards
    through ``F_x``, which a walking or jumping robot's unstable dynamics amplify (W2:
    ×2 per knot, 1e36 at the first knot), the closed-loop ones through ``F_x − F_u K``,
    which the feedback stabilizes.

    ``compiled`` may be a :class:`~rh5opt.compiled.constrained.ConstrainedProblem` with the
    final shifts and penalties of a hard solve in its rows: the gradient is then that of
    the hard optimum (module docstring, "hard constraints"), each knot's explicit term
    less its :meth:`~rh5opt.compiled.constrained.ConstrainedProblem.shift_constants`."""
    problem = compiled.problem
    groups = time_step_groups(problem)
    T = problem.T
    D = compiled.calc_diff_all(xs, us)
    ndx = compiled.ndx
    lam = [None] * (T + 1)
    lam[T] = np.asarray(D.Lz[T], dtype=float)[:ndx]
    for k in range(T - 1, -1, -1):
        Fz = np.asarray(D.Fz[k], dtype=float)
        Lz = np.asarray(D.Lz[k], dtype=float)
        lam[k] = Lz[:ndx] + Fz[:, :ndx].T @ lam[k + 1]
        if gains is not None and Fz.shape[1] > ndx:
            # λ_k = (L_x + F_xᵀλ) − Kᵀ (L_u + F_uᵀλ): the cost-to-go's state gradient when
            # the controls follow δu = −K δx
            K = np.asarray(gains[k], dtype=float)
            lam[k] -= K.T @ (Lz[ndx:] + Fz[:, ndx:].T @ lam[k + 1])
    # a hard problem's knots (ConstrainedProblem): their terms' ½ρs², the PHR constant the
    # inner cost omits (module docstring, "hard constraints"); zeros for a penalized one
    constants = compiled.shift_constants()
    out = {}
    for name, g in groups.items():
        total = 0.0
        for k in g["knots"]:
            group, _ = compiled.knot_group(k)
            F = compiled.groups[group].functions
            fdt, ldt = time_step_sensitivities(F, xs[k], us[k], compiled.knot_parameters(k))
            total += ldt - float(constants[k]) + float(lam[k + 1] @ fdt)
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
    #: what the evaluation was for: "start" (the initial steps), "curvature" (a finite-
    #: difference neighbour for the first Hessian), "trial" (a trust-region step), "check"
    #: (a neighbour for a one-sided value difference of the iterate)
    role: str = "trial"
    inner_tolerance: float = float("nan")   # the inner box-FDDP's th_stop for this solve
    accepted: bool = False                  # a trial that became the iterate
    radius: float = float("nan")            # the trust radius (s, max-norm) it was taken in
    predicted: float = float("nan")         # the model's decrease for a trial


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



def final_gains(compiled, inner: SolverSettings, result) -> list[np.ndarray]:
    """The feedback gains of the last inner problem of a hard solve at its result: one
    inner iteration of ``inner`` from ``(result.xs, result.us)`` on ``compiled`` as the
    augmented-Lagrangian loop left it (its rows hold the final shifts and penalties; the
    C loop's solve does not hand its gains back), at the smallest regularization. Its
    backward pass, at that point, gives them; a step it may take is not used."""
    solver = make_solver(compiled, inner)
    solver.solve(result.xs, result.us, max_iter=1, is_feasible=bool(result.is_feasible),
                 init_reg=inner.reg_min)
    return solver.K


def _box_model_step(g: np.ndarray, B: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """``argmin gᵀs + ½ sᵀBs`` over the box ``lo ≤ s ≤ hi`` (``B`` positive definite; a
    handful of variables): L-BFGS-B on the quadratic in variables scaled to the box (no
    inner solve is involved, so its cost is nothing beside one)."""
    from scipy.optimize import minimize

    width = np.maximum(hi - lo, 1e-300)
    centre = 0.5 * (lo + hi)

    def model(t):
        step = centre + width * t
        grad = g + B @ step
        return float(g @ step + 0.5 * step @ B @ step), grad * width

    t0 = np.clip(-np.linalg.solve(B, g), lo, hi)
    t0 = (t0 - centre) / width
    out = minimize(model, t0, jac=True, method="L-BFGS-B", bounds=[(-0.5, 0.5)] * len(g),
                   options={"gtol": 1e-14, "ftol": 1e-15, "maxiter": 200})
    return np.clip(centre + width * np.asarray(out.x, dtype=float), lo, hi)


def _positive_definite(B: np.ndarray, floor: float) -> np.ndarray:
    """``B`` symmetrized with its eigenvalues' magnitudes floored at ``floor`` (a
    finite-difference Hessian of a kinked ``J*`` may be indefinite)."""
    B = 0.5 * (B + B.T)
    w, V = np.linalg.eigh(B)
    w = np.maximum(np.abs(w), floor)
    return (V * w) @ V.T


def solve_free_timing(problem: Problem, settings: SolverSettings | None = None, *,
                      warm_start=None, inner_max_iter: int = 500, max_outer: int = 30,
                      rtol: float = 1e-9, xtol: float = 1e-6, inner_rtol: float | None = None,
                      warm_init_reg: float = 0.1, closed_loop: bool = True,
                      hard: bool = False, th_viol: float = 1e-6,
                      callback: Callable[[OuterIteration], None] | None = None,
                      verbose: bool = False) -> FreeTimingResult:
    """Minimize ``problem``'s cost over trajectories and its free time steps by a
    trust-region quasi-Newton method on the durations around warm-started inner solves
    (module docstring, "the step").

    ``settings``: the inner DDP-family solver (default box-FDDP, ``th_stop`` 1e-10);
    ``warm_start``: ``(xs, us)``, else the problem's ``x0`` and quasi-static controls.
    The first solve stops at ``settings``' ``th_stop``, every later one at ``th_final =
    th_stop``, or ``max(th_stop, inner_rtol · S)`` with ``S = max(1, |J₀|)`` (``J₀`` the
    first objective) when ``inner_rtol`` is given. The loop ends, converged, when the
    bounded Newton step of the model promises at most ``max(th_final, rtol · S)`` of
    decrease, or when the trust radius falls below ``xtol`` seconds (the steps are then
    known to ``xtol``); else after ``max_outer`` trust-region trials (not converged).
    ``warm_init_reg``: the initial regularization of a warm-started inner solve.
    ``hard``: the constraint terms as hard constraints (module docstring, "hard
    constraints"): each inner solve is the augmented-Lagrangian solve of
    :class:`~rh5opt.compiled.constrained.ConstrainedProblem` (``th_viol`` its primal
    tolerance, the inner tolerance its ``th_stop``), the value its ``objective`` (the cost
    without the constraint terms), the inner result a ``ConstrainedSolveResult``.
    ``callback`` is given every evaluation (:class:`OuterIteration`; ``role`` says what
    it was for); the result is the last accepted iterate."""
    groups = time_step_groups(problem)
    names = list(groups)
    n = len(names)
    settings = settings or SolverSettings(kind="box-fddp", th_stop=1e-10)
    th_stop = settings.stop_tolerance
    weight = float(problem.info.get("time_weight", 0.0))
    counts = np.array([len(groups[nm]["knots"]) for nm in names], dtype=float)
    if warm_start is None:
        xs = [problem.x0.copy() for _ in range(problem.T + 1)]
        cold = (xs, problem.quasi_static_controls(xs))
    else:
        cold = (list(warm_start[0]), list(warm_start[1]))
    t_start = time.perf_counter()
    log: list[OuterIteration] = []
    lower = np.array([groups[nm]["min"] for nm in names], dtype=float)
    upper = np.array([groups[nm]["max"] for nm in names], dtype=float)
    widest = float(np.max(upper - lower)) or 1.0

    first: dict = {}

    def make_inner(compiled, inner: SolverSettings):
        if not hard:
            return make_solver(compiled, inner)
        return AugmentedLagrangian(compiled, inner=inner, th_stop=inner.stop_tolerance,
                                   th_viol=th_viol)

    def value_of(result) -> float:
        # a hard solve's value is its objective: the cost without the constraint terms
        return float(result.objective if hard else result.cost)

    def evaluate(z: np.ndarray, tol: float, start, role: str, **record) -> dict:
        t0 = time.perf_counter()
        steps = dict(zip(names, (float(v) for v in z)))
        candidate = with_time_steps(problem, steps)
        # the structures are the first evaluation's: their compiled functions are shared
        if hard:
            compiled = ConstrainedProblem(candidate, verbose=False, shared=first.get("compiled"))
        else:
            compiled = CompiledProblem(candidate, verbose=False, shared=first.get("compiled"))
        first.setdefault("compiled", compiled)
        inner = settings.replace(th_stop=float(tol))
        is_cold = start is None
        guess = cold if is_cold else (start["result"].xs, start["result"].us)
        solver = make_inner(compiled, inner)
        result = solver.solve(guess[0], guess[1], max_iter=inner_max_iter,
                              init_reg=None if is_cold else warm_init_reg)
        if not result.converged and not is_cold and not result.stop <= 1e3 * tol:
            # a warm start that fails far from stationarity is retried from the first
            # guess, and the better solve kept: the envelope gradient needs an optimum
            again = make_inner(compiled, inner)
            retry = again.solve(cold[0], cold[1], max_iter=inner_max_iter)
            if retry.converged or value_of(retry) < value_of(result):
                result = dataclasses.replace(retry, iterations=retry.iterations + result.iterations)
                solver = again
        gains = None
        if closed_loop:
            gains = final_gains(compiled, inner, result) if hard else solver.K
        grad = duration_gradient(compiled, result.xs, result.us, gains=gains)
        gradient = np.array([grad[nm] for nm in names]) + weight * counts
        objective = value_of(result) + weight * float(counts @ z)
        entry = OuterIteration(len(log), steps, float(result.cost), objective,
                               dict(zip(names, gradient.tolist())), int(result.iterations),
                               result.status, float(result.gap_norm),
                               time.perf_counter() - t0, role=role,
                               inner_tolerance=float(tol), **record)
        log.append(entry)
        if callback is not None:
            callback(entry)
        if verbose:
            print(f"outer {entry.evaluation:3d} {role:9s} "
                  + "  ".join(f"{nm} {v:.6f}" for nm, v in steps.items())
                  + f"  J {objective:.10e}  inner {entry.inner_iterations} "
                  f"({entry.inner_status}, th_stop {tol:.1e})")
        return {"z": np.array(z, dtype=float), "objective": objective, "gradient": gradient,
                "result": result, "problem": candidate, "steps": steps, "entry": entry}

    def value_gradient(at: dict, which) -> np.ndarray:
        """``at``'s gradient with its components ``which`` replaced by forward differences
        of ``J*`` (steps ``1e-4`` of each bound range, towards the box's inside), each
        neighbour solved to ``th_final`` from ``at``."""
        out = np.array(at["gradient"], dtype=float)
        for i in which:
            z = at["z"].copy()
            step = hv[i] if z[i] + hv[i] <= upper[i] else -hv[i]
            z[i] += step
            out[i] = (evaluate(z, th_final, at, "check")["objective"] - at["objective"]) / step
        return out

    current = evaluate(np.array([groups[nm]["value"] for nm in names], dtype=float),
                       th_stop, None, "start")
    scale = max(1.0, abs(current["objective"]))
    th_final = th_stop if inner_rtol is None else max(th_stop, inner_rtol * scale)

    # the first Hessian: forward differences of the envelope gradient, each neighbour
    # warm-started from the start's optimum
    h = 1e-3 * (upper - lower)
    hv = 1e-4 * (upper - lower)
    B = np.zeros((n, n))
    for i in range(n):
        z = current["z"].copy()
        step = h[i] if z[i] + h[i] <= upper[i] else -h[i]
        z[i] += step
        near = evaluate(z, th_final, current, "curvature")
        B[:, i] = (near["gradient"] - current["gradient"]) / step
    floor = 1e-8 * max(1.0, float(np.max(np.abs(B))))
    B = _positive_definite(B, floor)

    radius = 0.25 * widest
    converged, message, trials = False, f"no convergence within {max_outer} trials", 0
    while True:
        leaving = [i for i in range(n)
                   if (current["z"][i] - lower[i] <= ACTIVE_BOUND_S and current["gradient"][i] < 0)
                   or (upper[i] - current["z"][i] <= ACTIVE_BOUND_S and current["gradient"][i] > 0)]
        if leaving and not current.get("checked"):
            # a step off an active bound is taken only on the word of the values: near
            # its upper bound J2's take-off gradient from the costates flips sign between
            # neighbours 2 µs apart (an ill-conditioned valley of the inner problem, not
            # solved to its bottom), while its optimal values fall towards the bound
            current = {**current, "gradient": value_gradient(current, leaving),
                       "checked": True}
            continue
        z, g = current["z"], current["gradient"]
        full = _box_model_step(g, B, lower - z, upper - z)
        promise = float(-(g @ full + 0.5 * full @ B @ full))
        if promise <= max(th_final, rtol * scale) or radius < xtol:
            converged = True
            message = (f"the bounded Newton step promises {promise:.2e} "
                       f"(<= {max(th_final, rtol * scale):.2e})" if radius >= xtol else
                       f"trust radius {radius:.1e} s < xtol = {xtol:g} s")
            break
        if trials >= max_outer:
            break
        s = _box_model_step(g, B, np.maximum(lower - z, -radius), np.minimum(upper - z, radius))
        predicted = float(-(g @ s + 0.5 * s @ B @ s))
        if predicted <= 0.0 or not np.any(s):
            radius *= 0.25
            continue
        trials += 1
        znew = np.clip(z + s, lower, upper)
        near = 1e-12 * (upper - lower)  # a step to a bound lands on it, not 1 ulp inside
        znew = np.where(znew - lower <= near, lower, np.where(upper - znew <= near, upper, znew))
        trial = evaluate(znew, th_final, current, "trial",
                         radius=radius, predicted=predicted)
        actual = current["objective"] - trial["objective"]
        rho = actual / predicted
        size = float(np.max(np.abs(s)))
        # damped BFGS update (Powell): keeps B positive definite whatever the curvature
        y = trial["gradient"] - g
        Bs = B @ s
        # a step on a bound it does not leave (s_i = 0 there) says nothing about that
        # row: its y_i (J2's take-off step on its upper bound: envelope gradients of an
        # ill-conditioned valley, ±1e7 between neighbours) would otherwise set the
        # coupling of the next model
        held = (s == 0.0)
        y[held] = Bs[held]
        sBs = float(s @ Bs)
        sy = float(s @ y)
        theta = 1.0 if sy >= 0.2 * sBs else 0.8 * sBs / (sBs - sy)
        r = theta * y + (1.0 - theta) * Bs
        B = B - np.outer(Bs, Bs) / sBs + np.outer(r, r) / float(s @ r)
        if rho < 0.25:
            radius = 0.25 * size
        elif rho > 0.75 and size >= 0.99 * radius:
            radius = min(2.0 * radius, widest)
        if rho > 0.1:
            trial["entry"].accepted = True
            current = trial
        elif rho < 0.0 and not current.get("checked"):
            # the model promised a decrease that the values deny: the envelope gradient
            # of an inexact inner optimum can be wrong (J2's take-off step near its upper
            # bound: +1e8 where the values fall), so the iterate's gradient is replaced by
            # one-sided differences of the optimal values, each neighbour warm-started
            current = {**current, "gradient": value_gradient(current, range(n)),
                       "checked": True}
    wall = time.perf_counter() - t_start
    return FreeTimingResult(current["problem"], current["result"], dict(current["steps"]),
                            float(current["objective"]),
                            bool(converged and current["result"].converged), message, log, wall)
