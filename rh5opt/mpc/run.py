"""``rh5opt.mpc``: plan a case, then close the loop on the simulator with the receding horizon.

The pipeline: check every input (nothing is built or written for a bad one), plan the case
as ``rh5opt solve`` does (box-FDDP on the compiled knots; a plan that does not converge is
an error; a chained case's problems in turn, followed as one plan whose windows span the
seams, :func:`~rh5opt.mpc.horizon.chain_problems`), continue it by hold knots (:mod:`rh5opt.mpc.horizon`), build the simulated
robot and its world as ``rh5opt simulate`` does (:mod:`rh5opt.sim`), and run the 1 kHz
loop of :func:`rh5opt.sim.runner.run_loop` with the torques of
:class:`~rh5opt.mpc.controller.MPCController`:

- the plan's joints are torque-controlled by the MPC's law ``u* − K (x ⊖ x*)`` plus a
  joint damping ``kd (v* − v)`` toward the policy's reference velocity, with ``kd`` the
  simulator's damping gain (``damping`` = 1: 10 ms · effort / 0.02 rad; no position gain)
  integrated implicitly as the simulator integrates its PD's damping. The Riccati gains
  assume rigid 6-D foot contacts; in MuJoCo a stance foot rocks onto an edge or a corner
  sphere (a point contact that lets it spin), and then the gains' negative diagonal
  velocity terms on the ankles (−21 N·m·s/rad on W2's stance ankle at the end of the
  first step) made the ankle diverge within 10 ms and W2 fell at every touchdown without
  the damping (with ``damping`` 0.1 as well; 0.3 stays up, 1 tracks best);
- the joints the plan's variant locked keep the simulation's joint PD toward their
  locked posture (the plan treats them as rigid);
- before each solve the upcoming touchdown's references move by the capture-point rule of
  :mod:`rh5opt.mpc.footholds` (``footholds="capture-point"``, the default; ``"plan"``
  keeps the plan's footholds).

The same motion under PD tracking (``rh5opt simulate``'s ``pd``) runs beside it, with the
same pushes, for the comparison. Outputs (``out``, default ``results/<case>/mpc-<engine>``):
``mpc.json`` (see :data:`MPC_KEYS`), ``mpc_log.npz`` (the 1 kHz log, as ``sim_log.npz``),
``pd_log.npz``, ``mpc_updates.csv`` (one line per update), ``solution.npz`` (the plan) and
the figures ``mpc_vs_pd`` (plan, MPC, PD: base position, its error, solve times).
"""

from __future__ import annotations

import contextlib
import gc
import math
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rh5opt.util.atomic import write_text_atomic
from rh5opt.util.json_output import write_folder_summary
from rh5opt.sim.controller import GainRule, Gains
from rh5opt.sim.falls import FallRules

#: Keys of ``mpc.json`` a script can rely on.
MPC_KEYS = ("fell", "fall_time_s", "updates", "solve_time_ms", "iterations_per_update",
            "base_position_error_max_m", "real_time_factor", "pushes")

DEFAULT_HORIZON_S = 0.6
DEFAULT_MAX_ITER = 1
DEFAULT_HOLD_S = 1.0
DEFAULT_DAMPING = 1.0
MAX_RATE_HZ = 1000.0
MPC_FILE = "mpc.json"


@dataclass
class MPCResult:
    """The outcome of :func:`mpc`: ``summary`` is ``mpc.json``, ``log`` the MPC's 1 kHz
    :class:`~rh5opt.sim.log.SimLog`, ``pd`` the PD-tracking run's result (or None)."""

    summary: dict[str, Any]
    log: Any
    pd: Any = None
    out_dir: Path | None = None
    files: list[Path] = field(default_factory=list)

    @property
    def fell(self) -> bool:
        return bool(self.summary["fell"])


def check_settings(horizon_s: float, rate: float | None, max_iter: int, hold: float,
                   delay: float | str, damping: float = 1.0) -> None:
    """ValueError naming the first bad setting."""
    def positive(name, value):
        if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a positive number, not {value!r}")

    positive("the horizon (s)", horizon_s)
    if rate is not None:
        if not (isinstance(rate, (int, float)) and math.isfinite(rate)) or rate <= 0 or rate > MAX_RATE_HZ:
            raise ValueError(f"the update rate must lie in (0, {MAX_RATE_HZ:g}] Hz (the simulator "
                             f"and the feedback law run at 1 kHz), not {rate!r}")
    if isinstance(max_iter, bool) or not isinstance(max_iter, (int, np.integer)) or max_iter < 1:
        raise ValueError(f"max_iter must be a positive integer, not {max_iter!r}")
    if not (isinstance(damping, (int, float)) and math.isfinite(damping) and damping >= 0):
        raise ValueError(f"damping must be a finite number ≥ 0, not {damping!r}")
    if not (isinstance(hold, (int, float)) and math.isfinite(hold) and hold >= 0):
        raise ValueError(f"hold must be a finite number of seconds ≥ 0, not {hold!r}")
    from rh5opt.mpc.policy import DelayRule

    DelayRule(delay, 1e-3)


def check_solver_options(options: dict | None) -> dict:
    """``options`` (None: none) as changes to the window solves' settings; ValueError for a
    name :class:`~rh5opt.solvers.SolverSettings` does not have or a bad value."""
    from rh5opt.mpc.controller import MPCSettings

    options = dict(options or {})
    if "kind" in options:
        raise ValueError("the MPC solves its windows by box-FDDP: solver_options cannot set 'kind'")
    try:
        MPCSettings(1.0, 1.0, 1, solver_options=options).solver_settings()
    except (TypeError, ValueError) as e:
        raise ValueError(f"bad solver_options: {e}") from None
    return options


def pd_feedback_gains(robot, gains: GainRule = GainRule()) -> tuple[np.ndarray, np.ndarray]:
    """``(kp, kd)`` of ``[mpc] feedback = "pd"`` on ``robot``'s actuated joints (the plan's
    controls, in order): ``gains``' rule on their effort limits, the PD baseline's gains on
    them, from the plan's robot where no simulated one is at hand (what ``rh5opt export-c
    --mpc`` embeds; ``rh5opt mpc --exported`` checks them against its baseline's)."""
    g = gains.gains(np.asarray(robot.effort_limit[6:], dtype=float))
    return g.kp, g.kd


def _check_embedded_gains(library, pd_gains) -> None:
    """ValueError unless the exported ``library`` applies ``pd_gains`` (to 1e-12)."""
    embedded = library.manifest.get("pd_gains") or {}
    for name, ours in zip(("kp", "kd"), pd_gains):
        theirs = np.asarray(embedded.get(name, ()), dtype=float)
        if theirs.shape != ours.shape or not np.allclose(theirs, ours, rtol=1e-12, atol=0.0):
            raise ValueError(f"the library in {library.directory} applies other PD gains ({name}) "
                             "than this run's rule: export again, or run with the default gains")


FOOTHOLD_MODES = ("capture-point", "plan")


#: Why a robot braced on other contacts keeps the plan's footholds by default.
BRACED_FOOTHOLDS_WHY = ("the robot braces on point contacts beside its soles ({}): the "
                        "capture-point rule models a robot on its feet alone, so the plan's "
                        "footholds are kept unless --footholds capture-point asks")


def braced_contacts(robot) -> tuple[str, ...]:
    """The point contacts of a robot that also stands on surface contacts (its soles): a
    hand braced on a table, say. Empty for a biped on its soles alone and for a quadruped
    on its point feet alone."""
    kinds = {c.kind for c in robot.contact_frames}
    if not {"surface", "point"} <= kinds:
        return ()
    return tuple(c.name for c in robot.contact_frames if c.kind == "point")


def foothold_setting(footholds: Any):
    """The :class:`~rh5opt.mpc.footholds.FootholdRule` of ``footholds`` (None: ``"plan"``)."""
    from rh5opt.mpc.footholds import FootholdRule

    if isinstance(footholds, FootholdRule):
        return footholds
    if footholds == "capture-point":
        return FootholdRule()
    if footholds == "plan" or footholds is None:
        return None
    raise ValueError(f"footholds must be one of {', '.join(FOOTHOLD_MODES)} or a FootholdRule, "
                     f"not {footholds!r}")


def load_plan(path, case, problem) -> tuple[Any, list, list, Any]:
    """``(solution, xs, us, problem)`` of a solved result of ``case`` (a directory or its
    ``solution.npz``), checked against the case's ``problem``; a case with free time steps
    gets its problem on the plan's time grid (each group's step read from the knot times:
    the optimized timing is what the MPC keeps)."""
    from rh5opt.report import load_result

    solution = load_result(path, with_robot=False).solution
    if solution.case != case.name:
        raise ValueError(f"{path} holds a plan of case {solution.case!r}, not of {case.name!r}")
    if not solution.converged:
        raise ValueError(f"the plan in {path} did not converge ({solution.status}); MPC follows "
                         "converged plans only")
    planned_robot, followed_robot = _spec_text(solution.robot_spec), _spec_text(case.robot_spec)
    if planned_robot != followed_robot:
        edits = [k for k in case.mpc.plan if k.split(".")[0] == "robot"]
        raise ValueError(f"the plan in {path} was solved for the robot {planned_robot}, "
                         f"not the {followed_robot} that the controller of {case.name!r} follows"
                         + (" (its [mpc] plan edits " + ", ".join(edits) + "): solve it with --set of "
                            "those keys, or drop --plan" if edits else ""))
    if solution.xs.shape[0] != problem.T + 1:
        raise ValueError(f"the plan in {path} does not have the knots of case {case.name!r} "
                         f"({solution.xs.shape[0]} knots, the case {problem.T + 1})")
    if "time_steps" in problem.info:
        problem = _on_plan_time_grid(problem, solution.times, path)
    if not np.allclose(solution.times, problem.times - problem.times[0]):
        raise ValueError(f"the plan in {path} does not have the knot times of case {case.name!r} "
                         f"(it ends at {solution.times[-1]:.6g} s, the case at "
                         f"{problem.times[-1] - problem.times[0]:.6g} s)")
    xs = [np.array(x) for x in solution.xs]
    us = [np.array(solution.us[k]) if knot.structure.nu else np.zeros(0)
          for k, knot in enumerate(problem.knots)]
    return solution, xs, us, problem


def _spec_text(spec) -> str:
    """A robot specification (``[robot]``) as canonical JSON, for comparing plans' robots."""
    import json

    return json.dumps(spec, sort_keys=True, default=str)


def _on_plan_time_grid(problem, times: np.ndarray, path) -> Any:
    """``problem`` (free time steps) with each group's step as the plan's ``times`` give it
    (the mean step over the group's knots; a group whose knots disagree beyond 1e-9 s is
    not this problem's plan: ValueError)."""
    from rh5opt.free_timing import time_step_groups, with_time_steps

    steps = np.diff(np.asarray(times, dtype=float))
    values = {}
    for name, group in time_step_groups(problem).items():
        knots = list(group["knots"])
        chosen = steps[knots]
        if np.ptp(chosen) > 1e-9:
            raise ValueError(f"the plan in {path} has unequal time steps over the free group "
                             f"{name!r} ({chosen.min():.6g} to {chosen.max():.6g} s)")
        # the knot times' differences carry rounding (a step at its bound 0.01 s reads
        # 0.009999999999999998): within 1e-9 s of a bound it is the bound
        value = float(np.mean(chosen))
        if group["min"] - 1e-9 <= value <= group["max"] + 1e-9:
            value = min(max(value, float(group["min"])), float(group["max"]))
        values[name] = value
    try:
        return with_time_steps(problem, values)
    except ValueError as exc:
        raise ValueError(f"the plan in {path} is not on this case's time grid: {exc}") from None


@dataclass
class FollowedPlan:
    """What the controller follows (:func:`follow_plan`): the case's ``solution`` (the
    plan), the :class:`~rh5opt.mpc.horizon.MPCPlan` ``plan`` continued by its hold knots and
    solved (its cost-to-go set), its compiled problem ``evaluator``, the reference solve's
    result and the seconds the plan took."""

    solution: Any
    plan: Any
    evaluator: Any
    reference_solve: Any
    plan_time: float


def follow_plan(case, problem, horizon: float, hold: float, plan=None,
                verbose: bool = False) -> FollowedPlan:
    """Plan ``problem`` of ``case`` (box-FDDP; a plan that does not converge is a
    ValueError) or load ``plan`` (a result directory or ``solution.npz``); of a chained case
    (``case.count > 1``, ``problem`` its first) plan every problem in turn and follow them
    as one (:func:`~rh5opt.mpc.horizon.chain_problems`; no ``plan``); continue it by
    hold knots for ``hold`` seconds plus one ``horizon`` and solve the continued plan: what
    the in-process MPC and the exported one (:mod:`rh5opt.export.c_mpc`) both follow."""
    import time

    from rh5opt.compiled import CompiledProblem
    from rh5opt.mpc.horizon import chain_problems, extend_plan, solve_reference
    from rh5opt.pipeline import solve_parts, to_solution

    t0 = time.perf_counter()
    if plan is not None:
        if case.count > 1:
            raise ValueError(f"case {case.name!r} chains {case.count} problems: rh5opt mpc plans it "
                             "anew (drop --plan)")
        solution, xs, us, problem = load_plan(plan, case, problem)
    else:
        # planned as `rh5opt solve` plans it (a free-timing problem with its durations; a
        # chained case's problems in turn, followed as one)
        parts = solve_parts(case, problem.robot, first=problem, max_iter=case.solver.max_iter,
                            verbose=verbose)
        failed = next((p for p in parts if not p.result.converged), None)
        if failed is not None or len(parts) != case.count:
            r = (failed or parts[-1]).result
            which = f" (problem {len(parts)} of {case.count})" if case.count > 1 else ""
            raise ValueError(f"the offline plan of {case.name!r}{which} did not converge "
                             f"({r.status}: {r.message}); MPC follows converged plans only")
        solution = to_solution(case, parts)
        if case.count > 1:
            problem, xs, us = chain_problems([p.problem for p in parts],
                                             [(p.result.xs, p.result.us) for p in parts])
        else:  # a free-timing problem on the chosen time grid, which the MPC keeps
            problem, xs, us = parts[0].problem, parts[0].result.xs, parts[0].result.us
    plan_time = time.perf_counter() - t0
    continued = extend_plan(problem, xs, us, horizon, hold)
    evaluator = CompiledProblem(continued.problem, verbose=verbose)
    reference_solve = solve_reference(continued, evaluator, th_stop=case.solver.th_stop)
    return FollowedPlan(solution, continued, evaluator, reference_solve, plan_time)



def _check_embedded_plan(library, solution) -> None:
    """ValueError unless the exported ``library`` embeds ``solution``'s plan (to 1e-9):
    a chained case's plan, made anew here, is the one the library follows."""
    from rh5opt.report import load_result

    embedded = load_result(library.directory / "solution.npz", with_robot=False).solution
    if embedded.xs.shape != solution.xs.shape or not np.allclose(embedded.xs, solution.xs, rtol=0.0,
                                                                 atol=1e-9):
        raise ValueError(f"the library in {library.directory} follows another plan of "
                         f"{solution.case!r} than this rh5opt makes: export it again")


def torque_gains(gains: Gains, planned: np.ndarray, damping: float) -> Gains:
    """``gains`` with the planned joints' position gains removed (they are torque-controlled)
    and their damping scaled by ``damping`` (see the module docstring)."""
    kp, kd = gains.kp.copy(), gains.kd.copy()
    kp[planned] = 0.0
    kd[planned] *= damping
    return Gains(kp=kp, kd=kd, rule=gains.rule)


@contextlib.contextmanager
def settled_heap() -> Iterator[None]:
    """The loop of a real-time controller in Python: everything the setup allocated (the
    plan, the compiled problem, the simulator: ~10^6 objects) collected once and frozen out
    of the cyclic collector's reach (``gc.freeze``) for the block, then let back in.
    Without it a full collection walking them took 39 ms (``gc.callbacks``, W2 after its plan
    in ``rh5opt bench --mpc``) and landed in an update now and then (max 33-37 ms in two
    runs of the bench, p99 2.3 ms); the loop's own allocations are collected as before."""
    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


def _stats(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"median": None, "p95": None, "p99": None, "max": None}
    a = np.asarray(values, dtype=float)
    return {"median": float(np.median(a)), "p95": float(np.percentile(a, 95)),
            "p99": float(np.percentile(a, 99)), "max": float(a.max())}


def _split_medians(updates) -> dict[str, float] | None:
    """The median of each part of the updates' time split (ms, :attr:`Update.split`), or
    None where an update has none (the exported library's)."""
    if not updates or any(u.split is None for u in updates):
        return None
    return {k: 1e3 * float(np.median([u.split[k] for u in updates])) for k in updates[0].split}


def mpc(case, engine: str = "mujoco", *, horizon: float | None = None, rate: float | None = None,
        max_iter: int | None = None, pushes: Iterable = (), out=None, hold: float | None = None,
        delay: float | str = "measured", pd_baseline: bool = True, figures: bool = True,
        write: bool = True, progress: bool = False, falls: FallRules = FallRules(),
        gains: GainRule = GainRule(), engine_settings: dict | None = None,
        verbose: bool = False, plan=None, damping: float = DEFAULT_DAMPING,
        footholds: Any = None, native: bool = True, exported=None,
        solver_options: dict | None = None, retime: Any = False, threads: int = 1,
        coarse: Any = None, prepare: bool = True, feedback: str | None = None) -> MPCResult:
    """Plan ``case`` (a name, path or :class:`~rh5opt.case.schema.Case`) and run it in ``engine``
    under the receding-horizon controller (see the module docstring).

    ``horizon`` seconds of knots per solve; ``rate`` updates per second (default: one per
    knot of the plan's first phase, 1/dt); ``max_iter`` box-FDDP iterations per update;
    ``delay``: ``"measured"`` (the solve's wall time) or fixed seconds; ``hold`` seconds
    at the final posture after the motion. ``footholds``: ``"capture-point"`` (default, but
    for a robot braced on point contacts beside its soles, :func:`braced_contacts`, which
    keeps the plan's and says why in ``summary["settings"]["footholds"]["why"]``:
    the upcoming touchdown moves by the capture-point rule of :mod:`rh5opt.mpc.footholds`
    when a push carries the robot past what the stance foot absorbs), a
    :class:`~rh5opt.mpc.footholds.FootholdRule` with other settings, or ``"plan"`` (the
    plan's footholds, always). ``solver_options``: changes to the window solves' settings
    (:class:`~rh5opt.solvers.SolverSettings` fields), e.g.
    ``{"box_qp_while_infeasible": True}`` (see :class:`~rh5opt.mpc.controller.MPCSettings`),
    over the case's ``[mpc]`` defaults (:class:`~rh5opt.case.schema.MPCTable`: J2 sets
    ``box_qp_while_infeasible``; ``{"box_qp_while_infeasible": False}`` undoes it).
    ``retime``: False (default: the plan's step timing), True (the capture-point step-timing
    rule of :mod:`rh5opt.mpc.timing` may land the next touchdown, and all after it, sooner
    by whole knots; with capture-point footholds only) or a
    :class:`~rh5opt.mpc.timing.TimingRule`; every change is in ``summary["timing_changes"]``.
    ``threads`` (1 or 2): lanes of the C window solve's derivatives (see
    :class:`~rh5opt.mpc.controller.MPCSettings`; the same updates, bit for bit).
    ``coarse``: None (default: every window knot is a plan knot) or ``(fine, span)`` (a
    :class:`~rh5opt.mpc.coarse.CoarseSetting`, or the text ``"FINE,SPAN"``): the windows
    hold ``fine`` plan knots, then knots of ``span`` plan knots each (:mod:`rh5opt.mpc.coarse`);
    with the plan's footholds (``footholds="plan"``), not with ``retime`` or ``exported``.
    ``prepare``: differentiate the next window between updates (default; the same updates,
    see :class:`~rh5opt.mpc.controller.MPCSettings`); ``summary["prepare_time_ms"]`` holds
    its times. ``feedback``: the 1 kHz law between updates, ``"riccati"`` (the window's
    gains) or ``"pd"`` (joint PD around the update's reference with the PD baseline's
    gains), None for the case's ``[mpc] feedback`` (:class:`~rh5opt.case.schema.MPCTable`;
    with ``exported`` the library's, the window's gains). ``plan``: a result directory (or
    ``solution.npz``) of ``rh5opt solve`` of this case to follow instead of planning anew
    (it must be converged and have the case's knots). Bad input raises ValueError before
    anything is built or written; a fall is a result (``summary["fell"]``).

    ``exported``: a directory written by ``rh5opt export-c CASE --mpc`` and built (``make``):
    the loop calls that C library (:mod:`rh5opt.mpc.exported`) instead of the in-process
    solver, following the plan it embeds (its ``solution.npz``; a chained case is planned
    anew and checked to be that plan) with its settings
    (``horizon``, ``rate``, ``max_iter``, ``hold``: None takes the library's, another value
    is an error) and the plan's footholds (the library has no capture-point rule;
    ``footholds`` must be None or ``"plan"``). None values elsewhere: the defaults above
    (0.6 s, 1 iteration, 1 s hold, capture-point footholds).
    """
    import time

    from rh5opt.case.schema import MPC_FEEDBACK, Case, load_case
    from rh5opt.mpc.controller import MPCController, MPCSettings
    from rh5opt.sim.engines import check_engine, engine_class
    from rh5opt.sim.model import build_sim_model, solution_surfaces
    from rh5opt.sim.pushes import check_pushes
    from rh5opt.sim.reference import reference_from_solution
    from rh5opt.sim.runner import friction_of, run_loop, simulate

    t_start = time.perf_counter()
    check_engine(engine)
    if isinstance(threads, bool) or threads not in (1, 2):
        raise ValueError(f"threads must be 1 or 2, not {threads!r}")
    if threads != 1 and exported is not None:
        raise ValueError("the exported library solves in one thread (it starts none): drop --threads")
    timing_rule = timing_setting(retime)
    from rh5opt.mpc.coarse import coarse_setting

    coarse = coarse_setting(coarse)
    if coarse is not None and (exported is not None or timing_rule is not None
                               or footholds not in (None, "plan")):
        raise ValueError("the coarse horizon is in-process only and follows the plan's footholds "
                         "and timing: drop --exported, --retime and --footholds capture-point")
    if coarse is not None:
        footholds = "plan"
    if timing_rule is not None and exported is not None:
        raise ValueError("the exported library keeps the plan's step timing (the re-timing rule is not "
                         "in it): drop --retime")
    if feedback is not None and feedback not in MPC_FEEDBACK:
        raise ValueError(f"feedback must be one of {', '.join(map(repr, MPC_FEEDBACK))}, "
                         f"not {feedback!r}")
    library = None
    if exported is not None:
        from rh5opt.mpc.exported import ExportedLibrary

        library = ExportedLibrary(exported)
        if plan is not None:
            raise ValueError("--exported follows the plan the library embeds: drop --plan")
        if footholds not in (None, "plan"):
            raise ValueError("the exported library keeps the plan's footholds (the capture-point "
                             "rule is not in it): drop --footholds or pass --footholds plan")
        footholds = "plan"
        if solver_options:
            raise ValueError("the exported library solves with the settings it was exported with: "
                             "drop solver_options")
        embedded = library.manifest
        for name, given, key in (("horizon", horizon, "horizon_s"), ("rate", rate, "rate_hz"),
                                 ("max_iter", max_iter, "max_iter"), ("hold", hold, "hold_s")):
            if given is not None and not math.isclose(float(given), float(embedded[key]),
                                                      rel_tol=1e-12, abs_tol=1e-12):
                raise ValueError(f"the library in {exported} was exported with {name} "
                                 f"{embedded[key]:g}, not {given:g}: drop the option or export again")
        horizon, rate = float(embedded["horizon_s"]), float(embedded["rate_hz"])
        max_iter, hold = int(embedded["max_iter"]), float(embedded["hold_s"])
        # a chained case is planned anew (deterministic) and checked against the embedded plan
        plan = library.directory / "solution.npz" if int(embedded.get("problems", 1)) == 1 else None
    asked_horizon, horizon = horizon, DEFAULT_HORIZON_S if horizon is None else horizon
    max_iter = DEFAULT_MAX_ITER if max_iter is None else max_iter
    hold = DEFAULT_HOLD_S if hold is None else hold
    footholds_given = footholds
    footholds = "capture-point" if footholds is None else footholds
    check_settings(horizon, rate, max_iter, hold, delay, damping)
    solver_options = check_solver_options(solver_options)
    foothold_rule = foothold_setting(footholds)
    if timing_rule is not None and foothold_rule is None:
        raise ValueError("re-timing adapts the step's timing together with its foothold: it needs the "
                         "capture-point footholds (drop --footholds plan or --retime)")
    case = case if isinstance(case, Case) else load_case(case)
    plan_edits = case.mpc_edits()
    case = case.for_mpc()  # the plan the case's controller follows ([mpc] plan)
    if library is None:  # the case's [mpc] defaults; what the caller gives overrides them
        solver_options = case.mpc.solver_options(solver_options)
        rate = case.mpc.rate if rate is None else rate
        feedback = case.mpc.feedback if feedback is None else feedback
    else:  # the library's law, whatever the case's [mpc] says for the in-process loop
        embedded_law = library.manifest.get("feedback", "riccati")
        if feedback is not None and feedback != embedded_law:
            raise ValueError(f"the library in {exported} applies feedback {embedded_law!r}: drop "
                             f"--feedback or export again with --set mpc.feedback={feedback}")
        feedback = embedded_law
    if case.count != 1 and plan is not None:
        raise ValueError(f"case {case.name!r} chains {case.count} problems: rh5opt mpc plans it "
                         "anew (drop --plan)")
    robot = case.robot()
    footholds_why = None
    braced = braced_contacts(robot) if footholds_given is None else ()
    if braced:  # the capture-point rule is the pendulum of a robot on its feet alone
        foothold_rule = None
        footholds_why = BRACED_FOOTHOLDS_WHY.format(", ".join(braced))
        if timing_rule is not None:
            raise ValueError(f"re-timing needs the capture-point footholds, which {case.name!r} "
                             f"does not take by default ({footholds_why}): pass --footholds "
                             "capture-point to force them")
    problem = case.build(robot, index=0)
    if library is not None:
        from rh5opt.mpc.exported import case_digest

        library.check_case(case.name, case_digest(problem))
    # a chained case repeats its phases from each final state: the same knots each time
    duration = case.count * problem.duration
    uncut_horizon = horizon
    horizon = motion_horizon(case, problem, asked_horizon, uncut_horizon)
    pushes = check_pushes(list(pushes), 0.0, duration + hold)
    asked_rate = rate
    out_dir = Path(out) if out is not None else Path("results") / case.name / f"mpc-{engine}"
    if write and out_dir.exists() and not out_dir.is_dir():
        raise ValueError(f"the output path {out_dir} exists and is not a directory")

    # -- the plan
    planned = follow_plan(case, problem, horizon, hold, plan, verbose)
    if library is not None and case.count != 1:
        _check_embedded_plan(library, planned.solution)
    solution, plan, evaluator = planned.solution, planned.plan, planned.evaluator
    reference_solve, plan_time = planned.reference_solve, planned.plan_time
    if "time_steps" in problem.info:
        # free durations: the motion (its pushes), the horizon's cut and the default update
        # rate are the plan's (its optimized steps), not those of the case's initial steps
        duration = solution.duration
        pushes = check_pushes(list(pushes), 0.0, duration + hold)
    horizon = motion_horizon(case, problem, asked_horizon, uncut_horizon, solution)
    rate = update_rate(problem, solution, asked_rate)

    # -- the simulated robot
    # the world of `rh5opt simulate`: the floor and the plan's declared surfaces (a platform, a
    # table) as boxes, so the loop closes on the scene the plan stands on
    model = build_sim_model(solution.robot_spec, friction_of(solution, None),
                            surfaces=solution_surfaces(solution))
    reference = reference_from_solution(solution, model, None).with_hold(hold)
    full, planned_model = model.model, robot.model
    names = list(model.joint_names)
    planned_names = list(robot.actuated_joints)
    planned_tau = np.array([names.index(j) for j in planned_names])
    planned_q = np.array([full.idx_qs[full.getJointId(j)] - 7 for j in planned_names])
    planned_v = np.array([full.idx_vs[full.getJointId(j)] - 6 for j in planned_names])
    if planned_model.nv != 6 + len(planned_names):
        raise ValueError(f"the plan's robot has {planned_model.nv - 6} joint velocities but "
                         f"{len(planned_names)} actuated joints; rh5opt mpc needs one per joint")
    rule_gains = gains.gains(model.effort_limit)
    sim = engine_class(engine)(model, torque_gains(rule_gains, planned_tau, damping), reference.dt, engine_settings)
    pd_gains = ((rule_gains.kp[planned_tau], rule_gains.kd[planned_tau]) if feedback == "pd"
                else None)  # the PD baseline's gains on the plan's joints
    if pd_gains is not None and library is not None:  # pd_feedback_gains' at the export
        _check_embedded_gains(library, pd_gains)
    settings = MPCSettings(horizon_s=float(horizon), rate=rate, max_iter=int(max_iter), delay=delay,
                           th_stop=case.solver.th_stop, native=bool(native),
                           solver_options=solver_options, threads=int(threads), coarse=coarse,
                           prepare=bool(prepare), feedback=feedback, pd_gains=pd_gains)
    if library is not None:  # what the library was built with (none before the setting existed)
        settings.solver_options = {"box_qp_while_infeasible": bool(
            library.manifest.get("box_qp_while_infeasible", False))}
        if "alphas" in library.manifest:
            settings.solver_options["alphas"] = tuple(library.manifest["alphas"])
        if "line_search" in library.manifest:
            settings.solver_options["line_search"] = library.manifest["line_search"]
    adaptation = None
    if foothold_rule is not None:
        from rh5opt.mpc.footholds import FootholdAdaptation

        adaptation = FootholdAdaptation(evaluator, plan, foothold_rule, timing_rule)
    if library is None:
        controller = MPCController(evaluator, plan, settings, planned_q, planned_v, planned_tau,
                                   model.n_joints, reference.dt, footholds=adaptation)
    else:
        from rh5opt.mpc.exported import ExportedController

        controller = ExportedController(library, settings, planned_q, planned_v, planned_tau,
                                        model.n_joints, reference.dt, planned_model.nq)
    x_start = controller.plan_state(reference.q[0], reference.v[0])
    try:
        with settled_heap():
            controller.start(float(reference.t[0]), x_start)
            log, fall, wall = run_loop(sim, model, reference, "pd", pushes, falls, progress,
                                       label=f"{case.name} under MPC in {engine}",
                                       command=controller.torques)
        engine_info = {"name": sim.name, "version": sim.version, "settings": sim.settings()}
    finally:
        sim.close()
        if library is not None:
            controller.close()
    pd = simulate(solution, engine, "pd", hold=hold, pushes=pushes, write=False, figures=False,
                  falls=falls, gains=gains, engine_settings=engine_settings) if pd_baseline else None
    summary = _summary(case, solution, plan, model, reference, controller, log, fall, wall, pushes,
                       hold, falls, engine_info, pd, plan_time, damping)
    if footholds_why is not None:
        summary["settings"]["footholds"]["why"] = footholds_why
    if feedback == "pd":
        summary["settings"]["pd_gains"] = {"rule": gains.describe(),
                                           "kp": pd_gains[0].tolist(), "kd": pd_gains[1].tolist()}
    summary["plan"]["edits"] = plan_edits
    summary["plan"]["solver"] = case.solver.name
    summary["plan"]["continued"] = {"knots": plan.T, "hold_knots": plan.T - plan.motion_T,
                                    "iterations": reference_solve.iterations,
                                    "cost": reference_solve.cost}
    summary["plan"]["torque_over_limit_Nm"] = torque_over_limit(
        solution.us, model.effort_limit[planned_tau], planned_names)
    summary["wall_time_s"] = time.perf_counter() - t_start
    if library is not None:
        summary["exported"] = {"directory": str(library.directory), "library": str(library.path),
                               "case_digest": library.digest}
    result = MPCResult(summary=summary, log=log, pd=pd, out_dir=out_dir if write else None)
    if write:
        extra = []
        if library is not None:
            out_dir.mkdir(parents=True, exist_ok=True)  # the states ``mpc_replay`` reads
            extra.append(write_text_atomic(out_dir / "mpc_states.txt", controller.state_log()))
        result.files = write_results(result, solution, model, out_dir, figures, extra)
    return result


def horizon_within(asked: float | None, horizon: float, duration: float, motion: str) -> float:
    """:func:`window_horizon`, refused (ValueError naming ``motion``) when still longer than
    the motion's ``duration``."""
    horizon = window_horizon(asked, horizon, duration)
    if horizon > duration + 1e-9:
        raise ValueError(f"the horizon ({horizon:g} s) is longer than {motion} ({duration:.3f} s)")
    return horizon


def motion_horizon(case, problem, asked: float | None, horizon: float, solution=None) -> float:
    """The window length of ``case``'s controller (``rh5opt mpc`` and ``export-c --mpc``
    alike): :func:`horizon_within` the motion, a chained case's whole motion; given the
    followed plan's ``solution``, of a free-timing plan its optimized motion (before the plan
    exists, the case's initial steps', by which the plan is continued)."""
    if solution is not None and "time_steps" in problem.info:
        return horizon_within(asked, horizon, solution.duration,
                              f"the optimized motion of {case.name!r}")
    return horizon_within(asked, horizon, case.count * problem.duration,
                          f"the motion of {case.name!r}")


def update_rate(problem, solution, asked: float | None) -> float:
    """Updates per second of ``problem``'s controller (``rh5opt mpc``, ``export-c --mpc``,
    ``rh5opt bench --mpc`` alike): ``asked`` (the caller's, or the case's ``[mpc] rate``),
    else one per knot of the plan's first phase; of a free-timing plan (``solution``, the plan
    followed) one per its optimized first step, not the case's initial one."""
    if asked is not None:
        return float(asked)
    if "time_steps" in problem.info:
        return 1.0 / float(solution.dts[0])
    return 1.0 / problem.knots[0].dt


def window_horizon(asked: float | None, horizon: float, duration: float) -> float:
    """The window length: ``horizon`` as asked, or the default (:data:`DEFAULT_HORIZON_S`)
    cut to the motion's ``duration`` when the motion is shorter (ANYmal's trot lasts 0.54 s:
    each window then spans the whole motion from its start, continued by the hold knots);
    a horizon asked for longer than the motion stays an error for the caller to raise."""
    return min(horizon, duration) if asked is None else horizon


def torque_over_limit(us: np.ndarray, effort: np.ndarray, names: Sequence[str]) -> dict[str, float]:
    """Per joint whose planned torque ``|u|`` exceeds its effort limit somewhere, the largest
    excess (N·m; NaN rows, the impulse knots, skipped). A plan solved without torque bounds
    (``control_bounds = "none"``, as the thesis solved J3) may ask for these: the simulated
    actuators clip at the limit, so no controller can track that part of the plan."""
    us = np.asarray(us, dtype=float)
    rows = us[np.isfinite(us).all(axis=1)] if us.size else us
    if not len(rows):
        return {}
    excess = np.abs(rows).max(axis=0) - np.asarray(effort, dtype=float)
    return {name: float(e) for name, e in zip(names, excess, strict=True) if e > 1e-9}


def _summary(case, solution, plan, model, reference, controller, log, fall, wall, pushes, hold,
             rules, engine_info, pd, plan_time, damping) -> dict[str, Any]:
    from rh5opt.sim.metrics import compute_metrics

    metrics = compute_metrics(log, model.foot_size, model.effort_limit, model.velocity_limit, reference.dt)
    updates = controller.updates
    in_loop = updates[1:]  # the first solve is made before the clock starts
    simulated = float(log.t[-1] - log.t[0])
    s = controller.settings
    summary: dict[str, Any] = {
        "case": case.name,
        "engine": engine_info["name"],
        "engine_version": engine_info["version"],
        "settings": {
            "horizon_s": s.horizon_s, "rate_hz": s.rate, "max_iter": s.max_iter,
            "knots_per_horizon": sorted({u.knots for u in updates}),
            "delay": s.delay, "delay_rule": controller.delay.describe(),
            "th_stop": s.th_stop, "hold_s": hold, "sim_step_s": reference.dt,
            "damping": damping,
            "feedback": s.feedback,
            "law": (("u = u*_i - K_i (x - x*(t))" if s.feedback == "riccati" else
                     "u = u*_i - kp (q - q*(t)) - kd (v - v*(t)) on the joints (kp, kd: the PD "
                     "baseline's gains, settings.pd_gains)")
                    + " + damping * kd (v*(t) - v) on the plan's joints (kd the "
                    "simulator's PD damping, implicit; no position gain); locked joints: joint PD to their posture"),
            "impulse_knots": "never applied: from the impulse time on the running knot after it",
            "horizon_end": "the last running knot's u*, K toward the terminal state",
            "terminal_knot": "the plan's cost-to-go at the horizon's end: Vx d + d' Vxx d / 2, d = x - x*",
            "warm_start": "previous solution shifted by plan knot; the plan beyond it; x0 measured",
            "box_qp_while_infeasible": s.solver_settings().box_qp_while_infeasible,
            "alphas": list(s.solver_settings().alphas),
            "line_search": s.solver_settings().line_search,
            "threads": s.threads,
            "prepare": s.prepare,
            "coarse": None if s.coarse is None else s.coarse.to_dict(),
            "footholds": _footholds_setting(controller.footholds),
            "retime": _timing_setting(controller.footholds),
            "horizon_solver": (getattr(controller, "solver_description", None)
                               or ("C (rh5opt.solvers.NativeFDDP, one call per update)"
                                   if controller.c_solver is not None
                                   else "Python reference box-FDDP over the compiled knots")),
        },
        "plan": {"converged": solution.converged, "status": solution.status, "cost": solution.cost,
                 "iterations": solution.iterations, "duration_s": plan.motion_end, "solve_time_s": plan_time},
        "fell": fall is not None,
        "fall_time_s": None if fall is None else fall.time_s,
        "fall_reason": None if fall is None else f"{fall.rule}: {fall.detail}",
        "updates": len(updates),
        "failed_updates": controller.failed,
        "solve_time_ms": _stats([1e3 * u.solve_time_s for u in in_loop]),
        "solve_cpu_ms": _stats([1e3 * u.solve_cpu_s for u in in_loop]),
        "solve_split_ms": _split_medians(in_loop),
        "prepare_time_ms": _stats([1e3 * u.prepare_s for u in in_loop if u.prepare_s is not None]),
        "iterations_per_update": {
            "median": float(np.median([u.iterations for u in updates])) if updates else None,
            "max": int(max(u.iterations for u in updates)) if updates else None},
        "converged_updates": sum(u.status == "converged" for u in updates),
        "rejecting_updates": _rejecting(updates),
        "pushes": [p.to_dict() for p in pushes],
        "foothold_shifts": ([] if controller.footholds is None
                            else [st.to_dict() for st in controller.footholds.steps if st.adapted_updates]),
        "timing_changes": ([] if controller.footholds is None
                           else [c.to_dict() for c in controller.footholds.timing.changes]),
        "fall_rules": rules.to_dict(),
        "simulated_s": simulated,
        **metrics,
        "loop_wall_time_s": wall,
        "real_time_factor": simulated / wall if wall > 0 else None,
        "update_log": [u.to_dict() for u in updates],
    }
    if pd is not None:
        p = pd.summary
        summary["pd"] = {key: p[key] for key in ("fell", "fall_time_s", "fall_reason",
                                                  "base_position_error_max_m", "base_position_error_rms_m",
                                                  "base_position_error_range_m", "real_time_factor")}
    return summary


def _rejecting(updates) -> dict[str, Any]:
    """How many updates rejected every line-search step (an iteration count of 0 accepted
    steps), of how many that say so (all: the exported library's too, ``rh5_mpc_info.accepted``
    since its ABI version 2)."""
    known = [u for u in updates if u.accepted is not None]
    count = sum(u.accepted == 0 for u in known)
    return {"count": count, "of": len(known), "share": count / len(known) if known else None}


def timing_setting(retime: Any):
    """The :class:`~rh5opt.mpc.timing.TimingRule` of ``retime`` (None: the plan's timing)."""
    from rh5opt.mpc.timing import TimingRule

    if isinstance(retime, TimingRule):
        return retime
    if retime is True:
        return TimingRule()
    if retime is False or retime is None:
        return None
    raise ValueError(f"retime must be True, False or a TimingRule, not {retime!r}")


def _timing_setting(adaptation) -> dict | None:
    rule = None if adaptation is None else adaptation.timing_rule
    return None if rule is None else rule.to_dict()


def _footholds_setting(adaptation) -> dict:
    if adaptation is None:
        return {"mode": "plan"}
    rule = adaptation.rule
    return {"mode": "capture-point", "gain": rule.gain, "max_shift_m": adaptation.max_shift,
            "support_polygon_rule": adaptation.polygon_rule,
            "min_width_m": rule.min_width, "freeze_s": rule.freeze_s,
            "cop_margin_m": [float(m) for m in adaptation.margin],
            "rule": "dp = gain * sign(dxi) max(|dxi| - margin, 0) * exp(omega (t_touchdown - t)), "
                    "dxi the capture-point error (x, y); clipped; never narrower than min_width "
                    "(null: the plan's width)"}


def write_results(result: MPCResult, solution, model, out_dir: Path, figures: bool,
                  written_before: list[Path] = ()) -> list[Path]:
    """The logs, the plan, the figures and ``mpc.json`` (last), each written atomically
    (``written_before``: files already written into ``out_dir``, listed with them)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    files = [*written_before, result.log.save(out_dir / "mpc_log.npz"),
             solution.save(out_dir / "solution.npz")]
    if result.pd is not None:
        files.append(result.pd.log.save(out_dir / "pd_log.npz"))
    lines = ["t,active_from,k0,knots,iterations,solve_time_ms,solve_cpu_ms,status,cost,stop,applied,solver,"
             "accepted"]
    for u in result.summary["update_log"]:
        lines.append(f"{u['t']:.4f},{u['active_from']:.4f},{u['k0']},{u['knots']},{u['iterations']},"
                     f"{u['solve_time_ms']:.3f},{u['solve_cpu_ms']:.3f},{u['status']},{u['cost']:.6g},{u['stop']:.3e},"
                     f"{int(u['applied'])},{u['solver']},{'' if u['accepted'] is None else u['accepted']}")
    files.append(write_text_atomic(out_dir / "mpc_updates.csv", "\n".join(lines) + "\n"))
    if figures:
        from rh5opt.mpc.figures import write_mpc_figures

        files += write_mpc_figures(result, out_dir / "figures")
    result.summary, written = write_folder_summary(out_dir, MPC_FILE, result.summary, files)
    return [*files, written]
