"""Benchmarks against Crocoddyl 3.2, side by side in one run, reported as ratios.

* ``bench_solve(cases)``: each case built once, solved from the same initial guess by
  rh5opt's BoxFDDP (compiled knots) and by Crocoddyl's ``SolverBoxFDDP`` on the same problem
  (``rh5opt.peers.crocoddyl``), one thread each; iterations, cost, wall time and the ratio.
* ``bench_nodes()``: calc + derivatives of each W2/J2 knot type, all knots of a structure at
  once (as a solver evaluates them), per knot, in both libraries.

Wall times are the best of ``repeats`` runs (the machines are shared and noisy); the cold
build (code generation + compilation) is reported separately and is not in the ratio.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np

from .cases import load_case
from .evaluator import ProblemEvaluator
from .solvers import BoxFDDP, FDDP

# One thread for the peer too: Crocoddyl's OpenMP threads spin on a loaded 2-core machine
# (10× slower solves were seen); set before crocoddyl is first imported.
os.environ.setdefault("OMP_NUM_THREADS", "1")


@dataclass
class SolveBench:
    case: str
    nv: int
    knots: int
    ours_iterations: int
    ours_cost: float
    ours_time_s: float
    ours_converged: bool
    peer_iterations: int
    peer_cost: float
    peer_time_s: float
    build_time_s: float

    @property
    def ratio(self) -> float:
        return self.ours_time_s / self.peer_time_s

    @property
    def cost_difference(self) -> float:
        return abs(self.ours_cost - self.peer_cost) / abs(self.peer_cost)


def _best(fn, repeats: int):
    best, out = np.inf, None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return best, out


def bench_solve(case_name: str, repeats: int = 3, verbose: bool = False) -> SolveBench:
    """Solve one case with rh5opt and with Crocoddyl from the same guess."""
    import crocoddyl

    from .peers.crocoddyl import shooting_problem

    case = load_case(case_name)
    if case.count != 1:
        raise ValueError(f"case {case.name!r} chains {case.count} problems; bench single problems")
    problem = case.build()
    t = time.perf_counter()
    evaluator = ProblemEvaluator(problem, verbose=verbose)
    build = time.perf_counter() - t
    xs = [problem.x0.copy() for _ in range(problem.T + 1)]
    us = problem.quasi_static_controls(xs)
    max_iter, init_reg = case.solver.max_iter, case.solver.init_reg
    cls = BoxFDDP if case.solver.name == "box-fddp" else FDDP

    def ours():
        return cls(evaluator, th_stop=case.solver.th_stop).solve(xs, us, max_iter=max_iter,
                                                                  init_reg=init_reg)

    sp = shooting_problem(problem, nthreads=1)

    def peer():
        s = (crocoddyl.SolverBoxFDDP if case.solver.name == "box-fddp" else crocoddyl.SolverFDDP)(sp)
        s.th_stop = case.solver.th_stop
        s.solve(xs, us, max_iter, False, init_reg)
        return s

    t_ours, r = _best(ours, repeats)
    t_peer, s = _best(peer, repeats)
    return SolveBench(case.name, problem.robot.nv, problem.T, r.iterations, r.cost, t_ours,
                      r.converged, s.iter, s.cost, t_peer, build)


def format_solve_table(rows: list[SolveBench]) -> str:
    head = (f"{'case':<16}{'nv':>4}{'knots':>7}{'iters':>7}{'peer':>6}{'cost':>12}{'peer cost':>12}"
            f"{'Δcost':>9}{'time s':>9}{'peer s':>9}{'ratio':>7}{'build s':>9}")
    lines = [head]
    for b in rows:
        lines.append(f"{b.case:<16}{b.nv:>4}{b.knots:>7}{b.ours_iterations:>7}{b.peer_iterations:>6}"
                     f"{b.ours_cost:>12.2f}{b.peer_cost:>12.2f}{b.cost_difference:>9.1e}"
                     f"{b.ours_time_s:>9.3f}{b.peer_time_s:>9.3f}{b.ratio:>7.2f}{b.build_time_s:>9.1f}")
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

    from .knots import assemble
    from .peers.crocoddyl import action_model

    problems = {}
    rows = []
    rng = np.random.default_rng(0)
    for name, (case_name, pick) in NODE_TYPES.items():
        if case_name not in problems:
            problem = load_case(case_name).build()
            problems[case_name] = (problem, ProblemEvaluator(problem, verbose=verbose))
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
            return assemble(F, dict(zip(F.blocks, group.diff_all(X, U, group.params, D))))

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
