"""The receding horizon: windows of the plan's knots, solved as problems of their own.

**The plan the controller follows** (:class:`MPCPlan`) is the solved case's problem
continued past the end of the motion by *hold knots*: copies of the plan's last running
knot (same structure, same references: both soles where they landed, the final CoM), so
the horizon can slide through the whole simulated time (the motion, then the hold)
without any new knot structure. :func:`solve_reference` solves this continued problem
by box-FDDP from the plan (the motion's knots, then the final posture at rest held
quasi-statically); its solution is the reference and its last backward pass gives the
plan's cost-to-go ``V_k`` at every knot (gradient ``Vx_k``, Hessian ``Vxx_k`` in the
tangent space at the reference state).

**A horizon** (:class:`HorizonProblem`, a :class:`~rh5opt.solvers.problem.KnotProblem`)
starting at plan knot ``k0`` with ``N`` knots with dynamics is the chain
``k0, k0+1, ..., k0+N-1`` of the plan's knots (running and impulse, with their own
structures and references, unchanged) followed by a terminal knot whose cost is the quadratic model
of the plan's cost-to-go at knot ``k0+N``:

    l_N(x) = Vx·d + ½ dᵀ Vxx d,   d = x ⊖ x*_{k0+N},

so that, started from the reference state, the horizon's optimum is the reference itself
(to second order) however short the horizon: a truncated horizon with a plain terminal
cost drifts along the directions W2's costs leave free (the base height, the posture).
It starts from the measured state.

Every horizon is a window of the plan's compiled problem
(:class:`~rh5opt.compiled.window.CompiledWindow`: its one-knot value and derivative
functions mapped over the window's knots of each structure, no compilation per update)
whose terminal is the compiled cost-to-go (:mod:`rh5opt.mpc.cost_to_go`); the numpy
:class:`CostToGo` is its oracle, tested equal. Any solver runs it, in C where the plan's
problem is native (:func:`rh5opt.solvers.make_solver`).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, replace

import numpy as np
import pinocchio as pin

from rh5opt.compiled import CompiledProblem, CompiledWindow
from rh5opt.knots.free_dt import TIME_STEP
from rh5opt.mpc.cost_to_go import cost_to_go_parameters, cost_to_go_structure
from rh5opt.problem import Knot, Problem

#: Phase name of the knots appended after the motion.
HOLD_PHASE = "hold"


@dataclass
class MPCPlan:
    """The plan the controller follows (see the module docstring).

    Attributes:
        problem: the plan's knots, then ``n_hold`` hold knots, then the plan's terminal knot.
        xs, us: reference state of every knot (``T + 1``) and control of every knot with
            dynamics (``T``; empty on impulse knots).
        times: start time of every knot (``T + 1``; an impulse knot shares its time with
            the running knot after it).
        motion_T: number of the plan's own knots with dynamics (hold knots come after).
        motion_end: time of the plan's terminal knot (end of the motion), s.
        Vx, Vxx: the cost-to-go at every knot (``T + 1``), set by :func:`solve_reference`.
    """

    problem: Problem
    xs: list[np.ndarray]
    us: list[np.ndarray]
    times: np.ndarray
    motion_T: int
    motion_end: float
    Vx: list[np.ndarray] | None = None
    Vxx: list[np.ndarray] | None = None

    @property
    def T(self) -> int:
        return self.problem.T

    def dts(self) -> np.ndarray:
        """Duration of every knot with dynamics (0 for impulse knots)."""
        return np.array([k.dt for k in self.problem.knots])

    def knots_for(self, start: int, horizon_s: float) -> int:
        """Number of knots with dynamics from ``start`` that span ``horizon_s`` seconds:
        running knots until their durations reach the horizon (to 1e-9 s), with the
        impulse knots among them."""
        dts = self.dts()
        total, k = 0.0, start
        while k < self.T and total < horizon_s - 1e-9:
            total += dts[k]
            k += 1
        if total < horizon_s - 1e-9:
            raise ValueError(f"the plan's knots end {total:.3f} s after knot {start}, before the "
                             f"{horizon_s:g} s horizon")
        return k - start

    def nearest_knot(self, t: float) -> int:
        """The knot whose start time is nearest to ``t`` (the first one on a tie, so an
        impulse knot comes before the running knot that shares its time)."""
        return int(np.argmin(np.abs(self.times[: self.T] - t)))


def chain_problems(problems: list[Problem], solutions: list[tuple[list, list]]
                   ) -> tuple[Problem, list[np.ndarray], list[np.ndarray]]:
    """One problem of a chained case's ``problems`` (each solved from the previous one's
    final state, thesis Eq. 5.1) and its plan from their ``solutions`` (``(xs, us)`` each):
    the knots of each problem in order, its times shifted to start at the previous one's
    terminal time, the intermediate terminals dropped (the next problem's first knot starts
    from that state: a window spans the seam as any other knot), the last problem's
    terminal. The states: each problem's but its last, then the last problem's all."""
    if len(problems) != len(solutions) or not problems:
        raise ValueError("chain_problems takes one (xs, us) per problem")
    knots, xs, us = [], [], []
    offset = 0.0
    for i, (problem, (p_xs, p_us)) in enumerate(zip(problems, solutions)):
        start = float(problem.knots[0].time)
        knots += [replace(k, time=offset + float(k.time) - start) for k in problem.knots]
        last = i == len(problems) - 1
        xs += [np.asarray(x, dtype=float).copy() for x in (p_xs if last else p_xs[:-1])]
        us += [np.asarray(u, dtype=float).reshape(-1).copy() for u in p_us]
        if last:
            terminal = replace(problem.terminal, time=offset + float(problem.terminal.time) - start,
                               params=dict(problem.terminal.params))
        offset += float(problem.terminal.time) - start
    first = problems[0]
    name = str(first.info.get("case", first.name))
    chained = Problem(name, first.robot, first.x0, knots, terminal, first.control_bounds,
                      {**first.info, "chained": len(problems)})
    return chained, xs, us


def extend_plan(problem: Problem, xs, us, horizon_s: float, hold_s: float) -> MPCPlan:
    """The :class:`MPCPlan` of a solved ``problem`` (states ``xs``, controls ``us``) with
    enough hold knots for ``hold_s`` seconds after the motion plus one horizon.

    The hold knots are the plan's last knot; a plan that ends on a touchdown (an impulse
    knot, as Crocoddyl's quadruped gaits end) is held with its last running knot whose
    contacts are the terminal knot's (e.g. a support on all four feet): its structure and
    references, so nothing new is compiled. Of a free-timing plan whose last phase chose a
    step shorter than its nominal one, the hold takes the nominal step (a copy of the
    structure: the same compiled functions)."""
    last = problem.knots[-1]
    if last.kind != "running":
        standing = set(problem.terminal.contacts)
        last = next((kn for kn in reversed(problem.knots)
                     if kn.kind == "running" and set(kn.contacts) == standing), None)
        if last is None:
            raise ValueError("the plan must end with a running knot to be held, or have a "
                             f"running knot on its final contacts ({', '.join(sorted(standing))})")
    dt, structure, params = last.dt, last.structure, dict(last.params)
    if getattr(structure, "free_dt", False) and structure.dt > dt:
        # A free-timing plan's last phase may have chosen a short step (J1 with free timing:
        # its recovery took the 5 ms minimum, and a 0.6 s window of the hold held 120 knots;
        # its updates there cost twice those of the motion's windows). The hold, at rest,
        # takes the phase's nominal step instead (never a shorter one). Its knots need a
        # structure object of their own, as the knots of one free-dt structure share one
        # time step: a copy, whose compiled functions are the same (loaded by its key).
        structure, dt = copy.copy(structure), float(structure.dt)
        params[TIME_STEP] = np.array([dt])
    n_hold = int(math.ceil((hold_s + horizon_s) / dt - 1e-9)) + 1
    end = float(problem.terminal.time)
    hold = [Knot(structure, dict(params), end + i * dt, HOLD_PHASE, last.contacts,
                 dict(last.headings), dict(last.surfaces)) for i in range(n_hold)]
    terminal = replace(problem.terminal, time=end + n_hold * dt, params=dict(problem.terminal.params))
    extended = Problem(f"{problem.name}-mpc", problem.robot, problem.x0, [*problem.knots, *hold],
                       terminal, problem.control_bounds, dict(problem.info))
    nv = problem.robot.nv
    x_rest = np.asarray(xs[-1], dtype=float).copy()
    x_rest[-nv:] = 0.0
    rest = [x_rest] * (extended.T + 1)
    u_rest = extended.quasi_static_controls(rest)[-1]
    ref_xs = [np.asarray(x, dtype=float).copy() for x in xs] + [x_rest.copy() for _ in range(n_hold)]
    ref_us = [np.asarray(u, dtype=float).reshape(-1).copy() for u in us]
    ref_us += [u_rest.copy() for _ in range(n_hold)]
    return MPCPlan(extended, ref_xs, ref_us, extended.times, problem.T, end)


def solve_reference(plan: MPCPlan, evaluator: CompiledProblem, *, th_stop: float,
                    max_iter: int = 200):
    """Solve the continued plan from its guess (see the module docstring); sets the plan's
    ``xs``, ``us``, ``Vx``, ``Vxx``. Returns the solve's result; ValueError if it did not
    converge."""
    from rh5opt.solvers import SolverSettings, make_solver

    solver = make_solver(evaluator, SolverSettings(kind="box-fddp", th_stop=th_stop))
    result = solver.solve(plan.xs, plan.us, max_iter=max_iter, init_reg=1e-9)
    if not result.converged:
        raise ValueError(f"the plan continued by its hold knots did not converge ({result.status}: "
                         f"{result.message}){control_bounds_hint(plan, evaluator)}")
    plan.xs = [np.array(x) for x in result.xs]
    plan.us = [np.array(u) for u in result.us]
    plan.Vx = [np.array(v) for v in solver.Vx]
    plan.Vxx = [np.array(v) for v in solver.Vxx]
    return result


def control_bounds_hint(plan: MPCPlan, evaluator: CompiledProblem) -> str:
    """Why a continued plan may not converge: its controls outside the control bounds the
    window solves keep (box-FDDP clips every trial control into them, so the plan itself is
    not a trajectory they can follow; a plan solved by FDDP without bounds, as Crocoddyl's
    quadruped examples are, can be). Empty where the controls are within the bounds."""
    worst, at = 0.0, -1
    for t in range(plan.motion_T):
        if not evaluator.bounded[t] or plan.us[t].size == 0:
            continue
        over = float(np.max(np.maximum(plan.us[t] - evaluator.u_ub[t],
                                       evaluator.u_lb[t] - plan.us[t])))
        if over > worst:
            worst, at = over, t
    if at < 0 or worst <= 1e-9:
        return ""
    return (f"; the plan's controls exceed the control bounds the MPC keeps (by up to {worst:.4g} "
            f"at knot {at}): plan within them (box-FDDP on the effort limits: --set "
            f"solver.name=box-fddp --set solver.control_bounds=effort)")


class CostToGo:
    """The terminal model ``l(x) = Vx·d + ½ dᵀ Vxx d``, ``d = x ⊖ x_ref``, with its tangent
    derivatives (the Jacobian of ``⊖`` from Pinocchio's ``dDifference``)."""

    def __init__(self, model: pin.Model, x_ref: np.ndarray, Vx: np.ndarray, Vxx: np.ndarray) -> None:
        self.model, self.x_ref, self.Vx, self.Vxx = model, x_ref, Vx, Vxx
        self.nq, self.nv = model.nq, model.nv

    def _d(self, x: np.ndarray) -> np.ndarray:
        nq = self.nq
        return np.concatenate([pin.difference(self.model, self.x_ref[:nq], x[:nq]), x[nq:] - self.x_ref[nq:]])

    def cost(self, x: np.ndarray) -> float:
        d = self._d(x)
        return float(self.Vx @ d + 0.5 * d @ self.Vxx @ d)

    def derivatives(self, x: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        d = self._d(x)
        nq, nv = self.nq, self.nv
        J = np.eye(2 * nv)
        J[:nv, :nv] = pin.dDifference(self.model, self.x_ref[:nq], x[:nq], pin.ArgumentPosition.ARG1)
        g = self.Vx + self.Vxx @ d
        return float(self.Vx @ d + 0.5 * d @ self.Vxx @ d), J.T @ g, J.T @ self.Vxx @ J


class HorizonProblem(CompiledWindow):
    """The window of the plan's knots ``k0 .. k0+N-1`` ended by the plan's cost-to-go at
    ``k0+N``, from a measured state (see the module docstring): a
    :class:`~rh5opt.compiled.window.CompiledWindow` of the plan's compiled problem (so a
    :class:`~rh5opt.solvers.problem.KnotProblem`, native like it) whose terminal is the
    compiled cost-to-go (:mod:`rh5opt.mpc.cost_to_go`). :meth:`set_window` moves it;
    ``cost_to_go`` is the numpy model of the current terminal (the compiled one's oracle)."""

    def __init__(self, evaluator: CompiledProblem, plan: MPCPlan, *, threads: int = 1) -> None:
        if evaluator.problem is not plan.problem:
            raise ValueError("the evaluator must be the one of the plan's (extended) problem")
        if plan.Vx is None or plan.Vxx is None:
            raise ValueError("the plan has no cost-to-go: run solve_reference first")
        super().__init__(evaluator, cost_to_go_structure(plan.problem.terminal.structure),
                         threads=threads)
        self.evaluator = evaluator
        self.plan = plan
        self.model = plan.problem.robot.model
        self.x0 = plan.xs[0].copy()
        self.cost_to_go: CostToGo | None = None
        self._ends: dict[int, np.ndarray] = {}

    def prepare(self, max_knots: int) -> None:
        """Build every map a window of up to ``max_knots`` knots can need and the
        cost-to-go parameters of every plan knot a window can end at (the factorization of
        each ``Vxx``, :func:`~rh5opt.mpc.cost_to_go.factor`: an eigendecomposition of a
        ``ndx x ndx`` matrix, 0.6-0.8 ms on J2 at every update before this), before a run's
        clock starts, so that no move pays for them."""
        super().prepare(max_knots)
        for e in range(self.plan.T + 1):
            self._end_parameters(e)

    def _end_parameters(self, e: int) -> np.ndarray:
        """The terminal parameters of a window ending at plan knot ``e`` (made once per
        knot and kept: they depend on the plan's ``xs``, ``Vx``, ``Vxx`` alone)."""
        p = self._ends.get(e)
        if p is None:
            plan = self.plan
            p = cost_to_go_parameters(self.terminal_structure, plan.xs[e], plan.Vx[e], plan.Vxx[e])
            self._ends[e] = p
        return p

    # -- the window ----------------------------------------------------------------------
    def set_window(self, k0: int, n: int, x0: np.ndarray) -> None:
        """Knots ``k0 .. k0+n-1`` of the plan, the cost-to-go of knot ``k0+n`` as the
        terminal, starting from ``x0``."""
        self.set_rows(list(range(k0, k0 + n)), k0 + n, x0)

    def set_rows(self, rows: list[int], end: int, x0: np.ndarray) -> None:
        """The plan's knots ``rows`` (a window of a re-timed sequence,
        :mod:`rh5opt.mpc.timing`), the cost-to-go of plan knot ``end`` as the terminal,
        starting from ``x0``."""
        self.move_rows(rows, end, x0, None)
        e = self.end
        self.set_terminal_parameters(self._end_parameters(e))
        self.cost_to_go = CostToGo(self.model, self.plan.xs[e], self.plan.Vx[e], self.plan.Vxx[e])

    def guess(self, previous: tuple | dict | None = None,
              start: int | None = None) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """The warm start: ``previous = (k0, xs, us)`` of the last solve shifted to this
        window (knot for knot by plan index, or by sequence position where ``start``, this
        window's position, is given), the plan's states and controls where the last solve
        did not reach; or ``previous`` a dict ``{plan knot: (x, u)}`` (after a re-timing:
        the last solve's state and control at each plan knot it held); the first state is
        the measured one."""
        # every entry a copy of its own, made once (the plan's, or the last solve's below)
        xs: list = [None] * (self.T + 1)
        us: list = [None] * self.T
        if isinstance(previous, dict):
            for i in range(self.T + 1):
                got = previous.get(self.plan_index(i))
                if got is not None:
                    xs[i] = np.array(got[0], dtype=float)
                    if i < self.T and got[1] is not None:
                        us[i] = np.array(got[1], dtype=float)
            previous = None
        if previous is not None:
            k_prev, xs_prev, us_prev = previous
            for i in range(self.T + 1):
                j = (self.k0 if start is None else start) + i - k_prev
                if 0 <= j < len(xs_prev):
                    xs[i] = np.array(xs_prev[j], dtype=float)
                if i < self.T and 0 <= j < len(us_prev):
                    us[i] = np.array(us_prev[j], dtype=float)
        plan = self.plan
        for i in range(1, self.T + 1):
            if xs[i] is None:
                xs[i] = plan.xs[self.plan_index(i)].copy()
        for i in range(self.T):
            if us[i] is None:
                us[i] = plan.us[self.rows[i]].copy()
        xs[0] = self.x0.copy()
        return xs, us
