"""Benchmarks against Crocoddyl 3.2, side by side in one run, reported as ratios.

* ``bench_solve(case)``: a case (shipped name or case file, optionally another robot
  variant) built once, solved from the same initial guess by rh5opt's BoxFDDP (compiled
  knots) and by Crocoddyl's ``SolverBoxFDDP`` on the same problem
  (``rh5opt.peers.crocoddyl``) as shipped and with the impulse knots' line-search evaluation
  corrected, with the same thread count; iterations (counted the same way,
  :data:`ITERATIONS_NOTE`), cost, per-iteration agreement, wall time and the ratio.
* ``bench_nodes()``: calc + derivatives of each W2/J2 knot type, all knots of a structure at
  once (as a solver evaluates them), per knot, in both libraries.

Wall times are the best of ``repeats`` runs (the machines are shared and noisy); the cold
build (code generation + compilation) is reported separately and is not in the ratio.
"""

from __future__ import annotations

import ctypes
import dataclasses
import math
import os
import subprocess
import time
import warnings
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rh5opt.case.schema import load_case
from rh5opt.compiled import CompiledProblem
from rh5opt.solvers import make_solver

# One thread for the peer too: Crocoddyl's OpenMP threads spin on a loaded 2-core machine
# (10× slower solves were seen); set before crocoddyl is first imported. Pinocchio loads
# libgomp when imported, which reads the variable then: see set_openmp_threads.
os.environ.setdefault("OMP_NUM_THREADS", "1")


def set_openmp_threads(n: int) -> None:
    """Set the OpenMP thread count of the running process (libgomp's ``omp_set_num_threads``).

    ``OMP_NUM_THREADS`` is read once, when libgomp is loaded, and importing Pinocchio loads it:
    set after that (any ``import rh5opt``), the variable has no effect, and Crocoddyl's solves
    on a loaded 2-core machine ran 10-20× slower (jump-short: 8 s instead of 0.4 s) with
    libgomp's default of one thread per core.
    """
    try:
        ctypes.CDLL("libgomp.so.1").omp_set_num_threads(int(n))
    except (OSError, AttributeError) as exc:
        if os.environ.get("OMP_NUM_THREADS") != str(n):
            warnings.warn(f"rh5opt bench: cannot set the OpenMP thread count to {n} ({exc}); "
                          f"set OMP_NUM_THREADS={n} before starting Python, or Crocoddyl's times "
                          "may be those of spinning threads (10× slower seen)", RuntimeWarning,
                          stacklevel=2)


#: How iterations are counted in every table: completed iterations, i.e. rh5opt's
#: ``SolveResult.iterations`` (``len(log)``) and the number of Crocoddyl's callback calls.
#: Crocoddyl's own ``solver.iter`` is the index of the last iteration, one less on
#: convergence (W2: rh5opt "26" is Crocoddyl's ``iter`` 25).
ITERATIONS_NOTE = ("iters = completed iterations, counted the same way for both libraries "
                   "(rh5opt's iterations = Crocoddyl's callback calls = its solver.iter + 1 "
                   "when converged)")


@dataclass
class PeerRun:
    """One Crocoddyl solve of the benchmarked problem.

    ``evaluation``: ``"shipped"`` (Crocoddyl 3.2.1 as is) or ``"corrected"`` (impulse knots'
    x-only calc evaluated fully, see :mod:`rh5opt.peers.crocoddyl`). ``iterations`` counts
    completed iterations (:data:`ITERATIONS_NOTE`), ``last_index`` is Crocoddyl's ``iter``.
    ``iterate_difference``: the largest relative difference of the cost after each
    iteration between rh5opt and this run, over the iterations both made.
    """

    evaluation: str
    threads: int             # the threads Crocoddyl really used (see peers.crocoddyl.set_threads)
    iterations: int
    last_index: int
    cost: float
    stop: float
    converged: bool
    time_s: float
    iterate_difference: float


@dataclass
class ExportedRun:
    """The exported C solver of the case (``rh5opt export-c``, built with ``make``): its own
    ``solve`` program timed by itself (``solve_time_s`` of its last line: the solve call only,
    as rh5opt's and Crocoddyl's times), best of the repeats."""

    directory: str
    iterations: int
    cost: float
    status: str
    time_s: float


def exported_case_name(directory: Path) -> str:
    header = directory / "rh5opt_solver.h"
    if not header.is_file():
        raise ValueError(f"{directory} is not an rh5opt export-c directory (no rh5opt_solver.h)")
    for line in header.read_text(encoding="utf-8").splitlines():
        if line.startswith("#define RH5OPT_CASE "):
            return line.split(None, 2)[2].strip().strip('"')
    raise ValueError(f"{header} names no case (no RH5OPT_CASE line)")


def check_exported(directory: str | os.PathLike, case_name: str) -> Path:
    """The built export of ``case_name`` in ``directory``; ValueError naming what is wrong
    (not an export, another case, not built)."""
    d = Path(directory)
    exported = exported_case_name(d)
    if exported != case_name:
        raise ValueError(f"{d} holds the exported solver of case {exported!r}, not {case_name!r}")
    if not os.access(d / "solve", os.X_OK):
        raise ValueError(f"{d} is not built: run `make -C {d}` first")
    return d


def run_exported(directory: Path, repeats: int) -> ExportedRun:
    """Run the exported program ``repeats`` times; its last line
    ``iterations=N cost=C solve_time_s=T status=S`` gives the figures."""
    best = None
    for _ in range(repeats):
        done = subprocess.run(["./solve"], cwd=directory, capture_output=True, text=True,
                              env={**os.environ, "OMP_NUM_THREADS": "1"})
        lines = done.stdout.strip().splitlines()
        if done.returncode not in (0, 1) or not lines or not lines[-1].startswith("iterations="):
            raise RuntimeError(f"{directory}/solve failed (exit {done.returncode}): "
                               f"{(done.stderr or done.stdout).strip()[-500:]}")
        fields = dict(item.split("=", 1) for item in lines[-1].split())
        run = ExportedRun(str(directory), int(fields["iterations"]), float(fields["cost"]),
                          fields["status"], float(fields["solve_time_s"]))
        if best is None or run.time_s < best.time_s:
            best = run
    return best


@dataclass
class SolveBench:
    case: str
    nv: int
    knots: int
    threads: int
    ours_iterations: int
    ours_cost: float
    ours_stop: float
    ours_time_s: float
    ours_converged: bool
    peers: list[PeerRun]
    build_time_s: float
    exported: ExportedRun | None = None
    #: rh5opt's reported run split by pass: seconds summed over its iterations spent in the
    #: derivatives (calc_diff: values, gaps, diff + KKT assembly of every knot), the backward
    #: passes (with their retries) and the line search's rollouts, as the solver's iteration
    #: log times them (IterationRecord.t_calc_diff, t_backward, t_forward: clock_gettime
    #: inside the one-call C solve when ``split_in_c``, else the Python solver's clock)
    ours_split: tuple[float, float, float] = (0.0, 0.0, 0.0)
    split_in_c: bool = False

    def peer(self, evaluation: str) -> PeerRun:
        return next(p for p in self.peers if p.evaluation == evaluation)

    @property
    def reference(self) -> PeerRun:
        """The peer the ratio is taken against: the corrected one where it was run."""
        return next((p for p in self.peers if p.evaluation == "corrected"), self.peers[0])

    @property
    def ratio(self) -> float:
        return self.ours_time_s / self.reference.time_s

    @property
    def cost_difference(self) -> float:
        return abs(self.ours_cost - self.reference.cost) / abs(self.reference.cost)


def _best_of_rounds(runners, repeats: int) -> tuple[list[float], list]:
    """``repeats`` rounds in which every runner runs once; per runner its shortest time
    (the exported program reports its own solve time: an :class:`ExportedRun`) and the
    output of that run."""
    best = [np.inf] * len(runners)
    outs: list = [None] * len(runners)
    for _ in range(repeats):
        for i, run in enumerate(runners):
            t = time.perf_counter()
            out = run()
            elapsed = out.time_s if isinstance(out, ExportedRun) else time.perf_counter() - t
            if elapsed < best[i]:
                best[i], outs[i] = elapsed, out
    return best, outs


def _best(fn, repeats: int):
    best, out = np.inf, None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def _recorder():
    """A Crocoddyl callback recording each completed iteration's cost and stop (a few µs
    per iteration, inside the timed solve)."""
    import crocoddyl

    class Recorder(crocoddyl.CallbackAbstract):
        def __init__(self):
            crocoddyl.CallbackAbstract.__init__(self)
            self.costs: list[float] = []
            self.stops: list[float] = []

        def __call__(self, solver):
            self.costs.append(solver.cost)
            self.stops.append(solver.stop)

    return Recorder()


def load_bench_case(case_name: str, variant: str | None = None):
    """The case to benchmark: a shipped name or a case file, optionally on another robot
    variant (``"full"``: RH5 with every joint, nv 38)."""
    case = load_case(case_name)
    if variant is not None:
        case = case.set("robot.variant", variant)
    if case.count != 1:
        raise ValueError(f"case {case.name!r} chains {case.count} problems; bench single problems")
    free = case.free_time_steps()
    if free:  # Crocoddyl's problem has its time steps fixed: there is nothing to compare
        phases = ", ".join(f"phases[{i}]" for i in sorted(free))
        raise ValueError(f"case {case.name!r} has free phase durations ({phases}); the peer "
                         "solves fixed time steps: bench a case with every dt fixed")
    return case


def bench_solve(case_name: str, repeats: int = 3, verbose: bool = False,
                evaluations: tuple[str, ...] = ("shipped", "corrected"), threads: int = 1,
                variant: str | None = None, exported: str | os.PathLike | None = None) -> SolveBench:
    """Solve one case with rh5opt and with Crocoddyl (each evaluation) from the same guess,
    and with its exported C solver (``exported``: a built ``rh5opt export-c`` directory)."""
    import crocoddyl

    from rh5opt.peers.crocoddyl import set_threads, shooting_problem

    set_openmp_threads(threads)
    case = load_bench_case(case_name, variant)
    problem = case.build()
    t = time.perf_counter()
    evaluator = CompiledProblem(problem, threads=threads, verbose=verbose)
    build = time.perf_counter() - t
    xs = [problem.x0.copy() for _ in range(problem.T + 1)]
    us = problem.quasi_static_controls(xs)
    max_iter, init_reg = case.solver.max_iter, case.solver.init_reg
    settings = case.solver.settings()

    def ours():
        return make_solver(evaluator, settings).solve(xs, us, max_iter=max_iter,
                                                      init_reg=init_reg)

    runners = [ours]
    problems = []
    for evaluation in evaluations:
        sp = shooting_problem(problem, nthreads=1, evaluation=evaluation)
        problems.append((evaluation, set_threads(sp, threads)))

        def peer(sp=sp):
            solver_cls = crocoddyl.SolverBoxFDDP if case.solver.name == "box-fddp" else crocoddyl.SolverFDDP
            s = solver_cls(sp)
            s.th_stop = case.solver.th_stop
            recorder = _recorder()
            s.setCallbacks([recorder])
            converged = s.solve(xs, us, max_iter, False, init_reg)
            return s, recorder, converged

        runners.append(peer)
    directory = None if exported is None else check_exported(exported, case.name)
    if directory is not None:
        runners.append(lambda: run_exported(directory, 1))
    # Rounds of one run each, best of the rounds per solver: a slow spell of a shared
    # machine then hits every solver alike instead of one block of repeats.
    times, outs = _best_of_rounds(runners, repeats)
    t_ours, r = times[0], outs[0]
    ours_costs = np.array([rec.cost for rec in r.log])
    peers = []
    for (evaluation, used), t_peer, (s, rec, converged) in zip(problems, times[1:], outs[1:]):
        n = min(len(rec.costs), len(ours_costs))
        theirs = np.array(rec.costs[:n])
        diff = float(np.max(np.abs(ours_costs[:n] - theirs) / np.abs(theirs))) if n else np.nan
        peers.append(PeerRun(evaluation, used, len(rec.costs), s.iter, s.cost,
                             rec.stops[-1] if rec.stops else np.nan, bool(converged), t_peer, diff))
    exported_run = outs[-1] if directory is not None else None
    split = tuple(float(sum(getattr(rec, f) for rec in r.log))
                  for f in ("t_calc_diff", "t_backward", "t_forward"))
    return SolveBench(case.name + ("" if variant is None else f" ({variant})"), problem.robot.nv,
                      problem.T, threads, r.iterations, r.cost, r.stop, t_ours, r.converged,
                      peers, build, exported_run, split, "native_solve" in r.timings)


def format_split(b: SolveBench) -> str:
    """The per-iteration split of rh5opt's reported solve: ms per iteration and share of the
    three passes' sum, then what the solve spent outside them (set-up, final evaluation)."""
    n = max(b.ours_iterations, 1)
    inside = sum(b.ours_split)
    parts = ", ".join(f"{name} {1e3 * t / n:.3f} ms ({100 * t / inside if inside else 0:.0f} %)"
                      for name, t in zip(("derivatives", "backward", "forward"), b.ours_split))
    where = "timed inside the C solve" if b.split_in_c else "timed by the Python solver"
    return (f"{'':<22}per iteration: {parts}; other {1e3 * (b.ours_time_s - inside) / n:.3f} ms "
            f"({where})")


def format_solve_table(rows: list[SolveBench]) -> str:
    """One line per solve: rh5opt, then each Crocoddyl evaluation with rh5opt's time over
    its time (``ratio``) and the largest per-iteration cost difference (``Δiterates``)."""
    head = (f"{'case':<22}{'solver':<20}{'nv':>4}{'knots':>6}{'thr':>4}{'iters':>6}{'cost':>14}"
            f"{'Δcost':>9}{'Δiterates':>10}{'time s':>9}{'ratio':>7}{'build s':>9}")
    lines = [head]
    for b in rows:
        lines.append(f"{b.case:<22}{'rh5opt':<20}{b.nv:>4}{b.knots:>6}{b.threads:>4}"
                     f"{b.ours_iterations:>6}{b.ours_cost:>14.6f}{'':>9}{'':>10}"
                     f"{b.ours_time_s:>9.3f}{'':>7}{b.build_time_s:>9.1f}")
        lines.append(format_split(b))
        for p in b.peers:
            dcost = abs(b.ours_cost - p.cost) / abs(p.cost)
            name = f"crocoddyl {p.evaluation}" + ("" if p.converged else " (no conv.)")
            lines.append(f"{'':<22}{name:<20}{'':>4}{'':>6}{p.threads:>4}{p.iterations:>6}"
                         f"{p.cost:>14.6f}{dcost:>9.1e}{p.iterate_difference:>10.1e}"
                         f"{p.time_s:>9.3f}{b.ours_time_s / p.time_s:>7.2f}{'':>9}")
        if b.exported is not None:
            e, ref = b.exported, b.reference
            dcost = abs(e.cost - b.ours_cost) / abs(b.ours_cost)
            name = "exported C" + ("" if e.status == "converged" else f" ({e.status})")
            lines.append(f"{'':<22}{name:<20}{'':>4}{'':>6}{1:>4}{e.iterations:>6}"
                         f"{e.cost:>14.6f}{dcost:>9.1e}{'':>10}"
                         f"{e.time_s:>9.3f}{e.time_s / ref.time_s:>7.2f}{'':>9}")
    if any(b.exported is not None for b in rows):
        lines.append("(exported C: the rh5opt export-c program's own solve time; its ratio is "
                     "against the same Crocoddyl run as rh5opt's (the corrected one where run), its Δcost relative to rh5opt's cost)")
    lines.append("(the penalized problem, barrier terms as costs, as Crocoddyl states it: a case's "
                 "[solver] hard = true is not applied here; `rh5opt solve --no-hard-constraints` "
                 "solves this problem)")
    lines.append(f"({ITERATIONS_NOTE}; ratio = rh5opt time / Crocoddyl time; Δcost: final cost "
                 "relative to rh5opt's; Δiterates: largest relative cost difference after the "
                 "same iteration; 'corrected': impulse knots' x-only calc evaluated fully in "
                 "Crocoddyl's line search, see rh5opt/peers/crocoddyl.py)")
    if any(p.threads < b.threads for b in rows for p in b.peers):
        lines.append("(thr: threads used; Crocoddyl runs a problem on one thread when an action "
                     "model cannot be cloned, as the corrected peer's Python impulse wrapper, and "
                     "so every problem built after one in the same process: bench one case per "
                     "process for the shipped peer at 2 threads)")
    return "\n".join(lines)


# -- nodes ------------------------------------------------------------------------------------

NODE_TYPES = {
    # name: (case, predicate on knots picking the structure)
    "W2 double support": ("walk-dynamic", lambda k: k.kind == "running" and len(k.contacts) == 2),
    "W2 single support": ("walk-dynamic", lambda k: k.kind == "running" and len(k.contacts) == 1),
    "W2 impulse": ("walk-dynamic", lambda k: k.kind == "impulse"),
    "W2 terminal": ("walk-dynamic", lambda k: k.kind == "terminal"),
    "J2 double support": ("jump-forward", lambda k: k.kind == "running" and len(k.contacts) == 2),
    "J2 flight": ("jump-forward", lambda k: k.kind == "running" and not k.contacts),
    "J2 impulse": ("jump-forward", lambda k: k.kind == "impulse"),
    "J2 terminal": ("jump-forward", lambda k: k.kind == "terminal"),
}


@dataclass
class NodeBench:
    name: str
    knots: int
    ours_us: float     # per knot, calc + derivatives
    peer_us: float
    instructions: int  # SX instructions of calc + diff

    @property
    def ratio(self) -> float:
        return self.ours_us / self.peer_us


def bench_nodes(repeats: int = 20, verbose: bool = False) -> list[NodeBench]:
    """Per-knot calc + derivative time of each W2/J2 knot type, rh5opt vs Crocoddyl."""
    import crocoddyl

    from rh5opt.knots import knot_derivatives
    from rh5opt.peers.crocoddyl import action_model

    set_openmp_threads(1)
    problems = {}
    rows = []
    rng = np.random.default_rng(0)
    for name, (case_name, pick) in NODE_TYPES.items():
        if case_name not in problems:
            problem = load_case(case_name).build()
            problems[case_name] = (problem, CompiledProblem(problem, verbose=verbose))
        problem, ev = problems[case_name]
        knots = problem.all_knots
        group = next(g for g in ev.groups if pick(knots[g.indices[0]]))
        n = len(group.indices)
        F = group.structure.functions()
        X = np.array([problem.x0] * n)
        X[:, problem.robot.nq:] = rng.normal(scale=0.1, size=(n, problem.robot.nv))
        U = rng.normal(scale=10.0, size=(n, group.structure.nu))

        def ours():
            val = group.calc_all(X, U, group.params)
            D = np.hstack([val[4].reshape(n, -1), val[3].reshape(n, -1)])
            return knot_derivatives(F, dict(zip(F.blocks, group.diff_all(X, U, group.params, D))))

        t_ours, _ = _best(ours, repeats)
        models = [action_model(knots[i].structure, knots[i].params) for i in group.indices]
        datas = [m.createData() for m in models]
        terminal = knots[group.indices[0]].kind == "terminal"

        if terminal:
            def peer():
                for m, d, x in zip(models, datas, X):
                    m.calc(d, x)
                    m.calcDiff(d, x)
        else:  # Crocoddyl's own loop over the knots (C++), one thread; its terminal knot
            # (the last model again, evaluated on x alone) is a small extra
            sp = crocoddyl.ShootingProblem(X[0], models, models[-1])
            sp.nthreads = 1
            xs, us = list(X) + [X[-1]], list(U)

            def peer():
                sp.calc(xs, us)
                sp.calcDiff(xs, us)

        t_peer, _ = _best(peer, repeats)
        rows.append(NodeBench(name, n, t_ours / n * 1e6, t_peer / n * 1e6,
                              F.calc.n_instructions() + F.diff.n_instructions()))
    return rows


def format_node_table(rows: list[NodeBench]) -> str:
    lines = [f"{'knot type':<20}{'knots':>6}{'rh5opt µs':>11}{'Crocoddyl µs':>14}{'ratio':>7}{'SX instr':>10}"]
    for b in rows:
        lines.append(f"{b.name:<20}{b.knots:>6}{b.ours_us:>11.1f}{b.peer_us:>14.1f}{b.ratio:>7.2f}"
                     f"{b.instructions:>10}")
    return "\n".join(lines)


# --- MPC updates ------------------------------------------------------------------------------


@dataclass
class MPCBench:
    """One case's closed loop under MPC, its windows solved in C, by the Python loop and
    (where given) by the exported library."""

    case: str
    rate_hz: float
    runs: dict  # "C" / "Python loop" / "exported" -> the run's mpc.json keys used here
    threads: int = 1


#: The parts of an update's time (:attr:`rh5opt.mpc.controller.Update.split`) in the table.
MPC_SPLIT = ("derivatives", "backward", "forward", "solver_other", "overhead")


def bench_mpc(case_name: str, horizon: float = 0.6, engine: str = "mujoco", *, threads: int = 1,
              exported: str | os.PathLike | None = None, coarse=None) -> MPCBench:
    """Plan ``case_name``, then run it under MPC (the horizon's windows solved in one C call
    each, then by the Python loop over the same compiled knots, then by the library exported
    in ``exported`` if given), each with the delay fixed at one update period, so that all
    make the same updates whatever the machine's load; the per-update solve times (with the
    split of the in-process ones) and real-time factors of each. ``threads``: lanes of the C
    path's derivatives (the Python loop and the exported library use one); ``coarse``: the
    in-process runs' coarse horizon (:mod:`rh5opt.mpc.coarse`, with the plan's footholds),
    None for every knot a plan knot."""
    import tempfile

    from rh5opt.mpc.run import mpc, update_rate
    from rh5opt.pipeline import solve_case
    from rh5opt.results.solution import Solution

    set_openmp_threads(1)
    case = load_bench_case(case_name)
    with tempfile.TemporaryDirectory(prefix="rh5opt-bench-mpc-") as tmp:
        # the plan the case's controller follows (its [mpc] plan edits: the ANYmal cases')
        summary = solve_case(case.for_mpc(), tmp, verbose=False, outputs=False)
        if not summary["converged"]:
            raise ValueError(f"{case.name}: the plan did not converge ({summary['status']})")
        # the case's update rate as rh5opt mpc takes it ([mpc] rate, else one per first step)
        rate = update_rate(case.for_mpc().build(), Solution.load(Path(tmp) / "solution.npz"),
                           case.mpc.rate)
        runs = {}
        variants = [("C", {"native": True, "threads": threads, "plan": tmp, "coarse": coarse}),
                    ("Python loop", {"native": False, "plan": tmp, "coarse": coarse})]
        if exported is not None:
            variants.append(("exported", {"exported": exported, "horizon": None}))
        for label, options in variants:
            options.setdefault("horizon", horizon)
            r = mpc(case, engine, pd_baseline=False, write=False, figures=False,
                    delay=1.0 / rate, **options)
            s = r.summary
            if not math.isclose(s["settings"]["rate_hz"], rate, rel_tol=1e-12):
                raise RuntimeError(f"{case.name}: the MPC ran at {s['settings']['rate_hz']:g} Hz, "
                                   f"not the {rate:g} Hz whose period is the bench's delay")
            runs[label] = {k: s[k] for k in ("fell", "updates", "solve_time_ms", "solve_cpu_ms",
                                             "real_time_factor", "iterations_per_update",
                                             "solve_split_ms", "rejecting_updates")}
            runs[label]["prepare_time_ms"] = s.get("prepare_time_ms")
            runs[label]["knots"] = s["settings"]["knots_per_horizon"]
            # which solver ran each update ("c", "python"): a C run with Python updates in it
            # (a fallback) is not a measurement of the C path
            runs[label]["solvers"] = dict(Counter(u["solver"] for u in s["update_log"]))
    return MPCBench(case.name, rate, runs, threads)


def format_mpc_table(rows: list[MPCBench]) -> str:
    """One line per case and horizon solver: per-update solve time (wall, CPU), updates,
    the loop's real-time factor, and the C path's median over the Python loop's; then the
    split of the in-process updates' wall time (medians of each part, ms)."""
    head = (f"{'case':<18}{'horizon solver':<16}{'thr':>4}{'knots':>8}{'Hz':>7}{'updates':>8}"
            f"{'median ms':>10}{'p95 ms':>8}{'p99 ms':>8}{'max ms':>8}{'CPU med':>8}{'CPU p99':>8}"
            f"{'prep med':>9}{'prep p99':>9}{'RTF':>6}{'ratio':>7}  state")
    lines = [head]
    for b in rows:
        python = b.runs["Python loop"]["solve_time_ms"]["median"]
        for label, run in b.runs.items():
            t, c = run["solve_time_ms"], run["solve_cpu_ms"]
            knots = "-".join(str(k) for k in (min(run["knots"]), max(run["knots"])))
            ratio = f"{t['median'] / python:.2f}" if label == "C" else ""
            threads = b.threads if label == "C" else 1
            prep = run.get("prepare_time_ms") or {}
            prep_cells = "".join(f"{prep[k]:>9.1f}" if prep.get(k) is not None else f"{'-':>9}"
                                 for k in ("median", "p99"))
            lines.append(f"{b.case:<18}{label:<16}{threads:>4}{knots:>8}{b.rate_hz:>7.1f}"
                         f"{run['updates']:>8}{t['median']:>10.1f}{t['p95']:>8.1f}{t['p99']:>8.1f}"
                         f"{t['max']:>8.1f}{c['median']:>8.1f}{c['p99']:>8.1f}{prep_cells}"
                         f"{run['real_time_factor']:>6.2f}{ratio:>7}  "
                         f"{'FELL' if run['fell'] else 'up'}")
    lines.append("one box-FDDP iteration per update, delay fixed at one update period; thr: lanes of "
                 "the derivatives; ratio: the C path's median over the Python loop's; median/p95/p99/"
                 "max ms: the update (the feedback: measured state to policy); prep: the preparation "
                 "of the next window after it (knots 1..N differentiated from the shifted warm start "
                 "while the policy runs; RTF counts both)")
    lines.append("")
    lines.append(f"{'case':<18}{'horizon solver':<16}" + "".join(f"{k:>14}" for k in MPC_SPLIT)
                 + f"{'rejecting':>11}")
    for b in rows:
        for label, run in b.runs.items():
            split = run["solve_split_ms"]
            rej = run["rejecting_updates"]
            cells = ("".join(f"{split[k]:>14.2f}" for k in MPC_SPLIT) if split
                     else "".join(f"{'-':>14}" for _ in MPC_SPLIT))
            lines.append(f"{b.case:<18}{label:<16}{cells}"
                         f"{rej['count']:>6}/{rej['of']:<4}" if rej.get("of") else
                         f"{b.case:<18}{label:<16}{cells}")
    lines.append("split: medians per update, ms of wall time (derivatives, backward and forward "
                 "passes, the rest of the solver call, the update's overhead outside it); "
                 "rejecting: updates whose line search rejected every step")
    return "\n".join(lines)


# --- cold builds ------------------------------------------------------------------------------

#: The stages of a cold build, in order, as ``rh5opt bench --cold`` reports them.
COLD_STAGES = ("symbolic", "codegen", "compile", "load")


@dataclass
class ColdStructure:
    """One knot structure's cold build: seconds per stage (:data:`COLD_STAGES`; ``compile``
    and ``codegen`` summed over its two functions, which compile in parallel threads)."""

    label: str
    knots: int
    instructions: int
    seconds: dict


@dataclass
class ColdBench:
    """A case's knot functions built from an empty cache.

    ``build_s``: wall time of the whole build (the symbolic stage, then
    :class:`~rh5opt.compiled.CompiledProblem`, which generates, compiles and loads);
    ``other_s``: what of it no stage accounts for (keys, records, maps; compiles in
    parallel make it negative); ``command_s``: wall time of ``rh5opt solve CASE`` with all
    outputs run with an empty cache in a fresh process (None unless asked for);
    ``tiers``: what each library was built with (flags), by library file.
    """

    case: str
    structures: list[ColdStructure]
    build_s: float
    command_s: float | None
    tiers: dict
    rounds: int = 1  # the best of this many (best_cold)


def best_cold(rounds: Sequence[ColdBench]) -> ColdBench:
    """The best of a case's cold benches, each from an empty cache: the stages of the round
    whose build was the fastest, the fastest command of any round. Why best of rounds: the
    shared machines drift by up to 2x within seconds (W2's cold build took 3.6-7.3 s in four
    consecutive runs of the same tree), as for every timing of :mod:`rh5opt.peers.bench`."""
    if not rounds or len({b.case for b in rounds}) != 1:
        raise ValueError("best_cold takes one or more benches of one case")
    fastest = min(rounds, key=lambda b: b.build_s)
    commands = [b.command_s for b in rounds if b.command_s is not None]
    return dataclasses.replace(fastest, command_s=min(commands) if commands else None,
                               rounds=sum(b.rounds for b in rounds))


def seed_runtime(cache: Path) -> None:
    """Give the empty cache ``cache`` this machine's native runtime (built once per machine,
    in the usual cache, and not counted against a case): a copy of its cache entries. Call
    with the usual ``$RH5OPT_CACHE_DIR`` in place."""
    import shutil

    from rh5opt.codegen.cache import usable_cache_dir
    from rh5opt.runtime import load_library

    load_library()  # built into the usual cache if this machine has none yet
    source = usable_cache_dir() / "runtime"
    cache.mkdir(parents=True, exist_ok=True)
    if source.is_dir():
        shutil.copytree(source, cache / "runtime", dirs_exist_ok=True)


def bench_cold(case_name: str, *, variant: str | None = None, command: bool = False) -> ColdBench:
    """Build ``case_name``'s knot functions from an empty cache (a temporary
    ``$RH5OPT_CACHE_DIR``), timing each structure's stages (:data:`COLD_STAGES`); with
    ``command``, also time ``rh5opt solve`` (all outputs) in a fresh process on another
    empty cache. The native runtime is copied into each empty cache, not built: it is
    built once per machine and is not a case's cost."""
    import shutil
    import subprocess
    import sys
    import tempfile

    from rh5opt.codegen.build import compile_tier, library_path, stage_times, tier_set
    from rh5opt.codegen.cache import CACHE_DIR_ENV
    from rh5opt.compiled.description import distinct_structures

    case = load_bench_case(case_name, variant)
    previous = os.environ.get(CACHE_DIR_ENV)
    # What a first run waits for is the fast tier; its background build of the optimized
    # libraries (niced, for later runs) is left out: it would outlive the throwaway cache.
    tier = compile_tier()
    tmp = Path(tempfile.mkdtemp(prefix="rh5opt-cold-"))
    try:
        with tier_set("fast" if tier == "tiered" else tier):
            seed_runtime(tmp / "stages")
            seed_runtime(tmp / "command")
            os.environ[CACHE_DIR_ENV] = str(tmp / "stages")
            problem = case.build()
            structures, knots_of = distinct_structures(problem)
            # the symbolic builds are timed where they run (compile_structures: in forked
            # workers, one structure each, or in this process), recorded by calc library
            t0 = time.perf_counter()
            with stage_times() as events:
                evaluator = CompiledProblem(problem, verbose=False)
            build = time.perf_counter() - t0
            rows, tiers = [], {}
            for s, ids, group in zip(structures, knots_of, evaluator.groups):
                F = group.functions
                libraries = {library_path(F.calc).name, library_path(F.diff).name}
                seconds = {stage: sum(e.seconds for e in events
                                      if e.stage == stage and e.library in libraries)
                           for stage in COLD_STAGES}
                label = f"{s.kind} " + ("+".join(c.name for c in s.contacts) or "no contact")
                sym_f = s.functions()
                rows.append(ColdStructure(label, len(ids), sym_f.calc.n_instructions()
                                          + sym_f.diff.n_instructions(), seconds))
                tiers.update({lib: _library_flags(lib) for lib in libraries})
            command_s = None
            if command:
                env = {**os.environ, CACHE_DIR_ENV: str(tmp / "command")}
                cmd = [sys.executable, "-m", "rh5opt.cli", "solve", case_name, "--quiet",
                       "--out", str(tmp / "out")] + ([] if variant is None else
                                                      ["--set", f"robot.variant={variant}"])
                t = time.perf_counter()
                proc = subprocess.run(cmd, env=env, capture_output=True, text=True, check=False)
                command_s = time.perf_counter() - t
                if proc.returncode not in (0, 1):  # 1: solved, not converged
                    raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stderr[-2000:]}")
            return ColdBench(case.name + ("" if variant is None else f" ({variant})"), rows, build,
                             command_s, tiers)
    finally:
        if previous is None:
            os.environ.pop(CACHE_DIR_ENV, None)
        else:
            os.environ[CACHE_DIR_ENV] = previous
        shutil.rmtree(tmp, ignore_errors=True)


def _library_flags(library: str) -> str:
    """The compiler and optimization flags a library of the (current) cache was built with,
    from its sidecar (``"tcc -O0"``, ``"cc -O1 -march=native"``)."""
    import json

    from rh5opt.codegen.cache import library_dir

    try:
        meta = json.loads((library_dir() / library).with_suffix(".json").read_text())
    except (OSError, ValueError):
        return "?"
    compiler = Path(str(meta.get("compiler", "?")).split(" | ")[0].split(" ")[0]).name
    return " ".join([compiler, *(f for f in meta.get("flags", []) if f.startswith(("-O", "-m")))])


def format_cold_table(rows: list[ColdBench]) -> str:
    """Per case, one line per knot structure with its seconds per stage, then the case's
    sums, the build's wall time and (if measured) the whole command's."""
    width = max([14, *(len(b.case) + 2 for b in rows)])  # "walk-dynamic (full)" and longer
    head = (f"{'case':<{width}}{'structure':<34}{'knots':>6}{'SX instr':>10}"
            + "".join(f"{s + ' s':>11}" for s in COLD_STAGES) + f"{'wall s':>9}{'command s':>11}")
    lines = [head]
    for b in rows:
        for r in b.structures:
            lines.append(f"{b.case:<{width}}{r.label[:33]:<34}{r.knots:>6}{r.instructions:>10}"
                         + "".join(f"{r.seconds[s]:>11.2f}" for s in COLD_STAGES))
        totals = {s: sum(r.seconds[s] for r in b.structures) for s in COLD_STAGES}
        command = "" if b.command_s is None else f"{b.command_s:>11.1f}"
        lines.append(f"{b.case:<{width}}{'total':<34}{sum(r.knots for r in b.structures):>6}"
                     f"{sum(r.instructions for r in b.structures):>10}"
                     + "".join(f"{totals[s]:>11.2f}" for s in COLD_STAGES)
                     + f"{b.build_s:>9.1f}{command}")
        flags = sorted(set(b.tiers.values()))
        lines.append(f"{'':<{width}}libraries built with: {'; '.join(flags)}")
    rounds = {b.rounds for b in rows}
    if rounds != {1}:
        lines.append(f"best of {'/'.join(str(n) for n in sorted(rounds))} rounds (cases "
                     "interleaved): the stages of the fastest build, the fastest command")
    lines.append("(empty cache per case; the knot functions at the tier a first run uses "
                 "($RH5OPT_COMPILE_TIER: tiered = fast, without the background build of the "
                 "optimized ones); the native runtime is built once per machine and copied "
                 "in, not counted; codegen/compile/load are summed over a structure's functions, "
                 "which compile in parallel (one compiler per core), so they add up to more than "
                 "the wall time; wall = symbolic + generate + compile + load of the case; command = "
                 "`rh5opt solve CASE` with all outputs, fresh process, empty cache)")
    return "\n".join(lines)
