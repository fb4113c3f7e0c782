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

Every horizon evaluates the compiled functions of the plan's evaluator: its one-knot value
and derivative functions, mapped over the window's knots of each structure (a CasADi map
of a compiled function: a loop in C, no compilation; one map per structure and knot count,
kept). The terminal model is numpy here; the C solve of a window
(:mod:`rh5opt.mpc.native`) uses its compiled twin (:mod:`rh5opt.mpc.cost_to_go`), tested
equal. Nothing is compiled per update.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import pinocchio as pin

from rh5opt.codegen import CompiledFunction
from rh5opt.evaluator import ProblemEvaluator
from rh5opt.knots import assemble
from rh5opt.problem import Knot, Problem
from rh5opt.solvers.problem import KnotDerivatives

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


def extend_plan(problem: Problem, xs, us, horizon_s: float, hold_s: float) -> MPCPlan:
    """The :class:`MPCPlan` of a solved ``problem`` (states ``xs``, controls ``us``) with
    enough hold knots for ``hold_s`` seconds after the motion plus one horizon."""
    last = problem.knots[-1]
    if last.kind != "running":
        raise ValueError("the plan must end with a running knot to be held")
    dt = last.dt
    n_hold = int(math.ceil((hold_s + horizon_s) / dt - 1e-9)) + 1
    end = float(problem.terminal.time)
    hold = [Knot(last.structure, dict(last.params), end + i * dt, HOLD_PHASE, last.contacts,
                 dict(last.headings)) for i in range(n_hold)]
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


def solve_reference(plan: MPCPlan, evaluator: ProblemEvaluator, *, th_stop: float,
                    max_iter: int = 200):
    """Solve the continued plan from its guess (see the module docstring); sets the plan's
    ``xs``, ``us``, ``Vx``, ``Vxx``. Returns the solve's result; ValueError if it did not
    converge."""
    from rh5opt.solvers import BoxFDDP

    solver = BoxFDDP(evaluator, th_stop=th_stop)
    result = solver.solve(plan.xs, plan.us, max_iter=max_iter, init_reg=1e-9)
    if not result.converged:
        raise ValueError(f"the plan continued by its hold knots did not converge ({result.status}: "
                         f"{result.message})")
    plan.xs = [np.array(x) for x in result.xs]
    plan.us = [np.array(u) for u in result.us]
    plan.Vx = [np.array(v) for v in solver.Vx]
    plan.Vxx = [np.array(v) for v in solver.Vxx]
    return result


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


class HorizonProblem:
    """The knots ``k0 .. k0+N-1`` of the plan and a terminal knot, from a measured state
    (see the module docstring). Implements :class:`~rh5opt.solvers.problem.KnotProblem`;
    :meth:`set_window` moves it."""

    def __init__(self, evaluator: ProblemEvaluator, plan: MPCPlan) -> None:
        if evaluator.problem is not plan.problem:
            raise ValueError("the evaluator must be the one of the plan's (extended) problem")
        self.evaluator = evaluator
        self.plan = plan
        self.nx, self.ndx = evaluator.nx, evaluator.ndx
        if plan.Vx is None or plan.Vxx is None:
            raise ValueError("the plan has no cost-to-go: run solve_reference first")
        self.model = plan.problem.robot.model
        self.terminal: CostToGo | None = None
        self._maps: dict[tuple[int, int], tuple[CompiledFunction, CompiledFunction]] = {}
        self._empty = np.zeros(0)
        self.k0, self.T = 0, 0
        self.x0 = plan.xs[0].copy()
        self.nus: list[int] = []
        self.u_lb: list = []
        self.u_ub: list = []
        self._rows: list[tuple] = []

    # -- the window ----------------------------------------------------------------------
    def set_window(self, k0: int, n: int, x0: np.ndarray) -> None:
        """Knots ``k0 .. k0+n-1`` of the plan, the cost-to-go of knot ``k0+n`` as the
        terminal, starting from ``x0``."""
        ev = self.evaluator
        if not (0 <= k0 and n >= 1 and k0 + n <= ev.T):
            raise ValueError(f"a horizon of {n} knots from knot {k0} does not fit the plan's "
                             f"{ev.T} knots")
        self.k0, self.T = int(k0), int(n)
        self.x0 = np.array(x0, dtype=float)
        self.nus = [int(ev.nus[k0 + i]) for i in range(n)]
        self.u_lb = [ev.u_lb[k0 + i] for i in range(n)]
        self.u_ub = [ev.u_ub[k0 + i] for i in range(n)]
        e = k0 + n
        self.terminal = CostToGo(self.model, self.plan.xs[e], self.plan.Vx[e], self.plan.Vxx[e])
        # per structure group: (group, horizon positions, plan rows in the group)
        rows = []
        where = [ev.knot_group(k) for k in range(k0, k0 + n)]
        for gi, g in enumerate(ev.groups):
            positions = [i for i, (group, _) in enumerate(where) if group == gi]
            if positions:
                rows.append((gi, g, np.array(positions), np.array([where[i][1] for i in positions])))
        self._rows = rows
        self.structure_of = [group for group, _ in where]

    def plan_index(self, i: int) -> int:
        """The plan knot of horizon knot ``i`` (``i == T``: the knot whose cost-to-go ends it)."""
        return self.k0 + i

    def guess(self, previous: tuple | None = None) -> tuple[list[np.ndarray], list[np.ndarray]]:
        """The warm start: ``previous = (k0, xs, us)`` of the last solve shifted to this
        window (knot for knot by plan index), the plan's states and controls where the last
        solve did not reach; the first state is the measured one."""
        xs = [self.plan.xs[self.k0 + i].copy() for i in range(self.T + 1)]
        us = [self.plan.us[self.k0 + i].copy() for i in range(self.T)]
        if previous is not None:
            k_prev, xs_prev, us_prev = previous
            for i in range(self.T + 1):
                j = self.k0 + i - k_prev
                if 0 <= j < len(xs_prev):
                    xs[i] = np.array(xs_prev[j], dtype=float)
                if i < self.T and 0 <= j < len(us_prev):
                    us[i] = np.array(us_prev[j], dtype=float)
        xs[0] = self.x0.copy()
        return xs, us

    # -- the KnotProblem protocol ----------------------------------------------------------
    def integrate(self, x, dx):
        return self.evaluator.integrate(x, dx)

    def difference(self, x0, x1):
        return self.evaluator.difference(x0, x1)

    def calc_knot(self, k, x, u):
        if k == self.T:
            return None, self.terminal.cost(x)
        return self.evaluator.calc_knot(self.k0 + k, x, u)

    def _bucket(self, g, m: int) -> int:
        """The map size that evaluates ``m`` knots of group ``g``: the next power of two,
        at most the group's size (CasADi takes ~1.5 ms per knot to build a map of the
        derivative function, so sizes are few and kept; the padding rows cost at most
        as much as the rows asked for)."""
        return min(1 << (m - 1).bit_length(), len(g.indices))

    def _mapped(self, gi: int, g, b: int) -> tuple[CompiledFunction, CompiledFunction]:
        key = (gi, b)
        if key not in self._maps:
            calc, diff = g.base
            self._maps[key] = (CompiledFunction(calc.map(b, "serial"), batch=b),
                               CompiledFunction(diff.map(b, "serial"), batch=b))
        return self._maps[key]

    def prepare(self, max_knots: int) -> None:
        """Build every map a horizon of up to ``max_knots`` knots can need (before the
        clock starts, so that no update pays for it)."""
        for gi, g in enumerate(self.evaluator.groups):
            if g.structure.kind == "terminal":
                continue
            m = 1
            while m <= min(max_knots, len(g.indices)):
                self._mapped(gi, g, self._bucket(g, m))
                m *= 2
            self._mapped(gi, g, self._bucket(g, min(max_knots, len(g.indices))))

    @staticmethod
    def _pad(a: np.ndarray, b: int) -> np.ndarray:
        """``a`` with its first row repeated to ``b`` rows."""
        if a.shape[0] == b:
            return a
        return np.concatenate([a, np.broadcast_to(a[:1], (b - a.shape[0], *a.shape[1:]))])

    def _stack(self, g, positions, xs, us):
        X = np.array([xs[i] for i in positions])
        U = np.array([us[i] for i in positions]).reshape(len(positions), g.structure.nu)
        return X, U

    def calc_all(self, xs, us):
        xnexts: list = [None] * self.T
        costs = np.zeros(self.T + 1)
        for gi, g, positions, rows in self._rows:
            X, U = self._stack(g, positions, xs, us)
            m = len(positions)
            b = self._bucket(g, m)
            calc, _ = self._mapped(gi, g, b)
            out = calc(self._pad(X, b), self._pad(U, b), self._pad(g.params[rows], b))
            costs[positions] = out[1].reshape(-1)[:m]
            for r, i in enumerate(positions):
                xnexts[i] = out[0][r].copy()
        costs[self.T] = self.terminal.cost(xs[self.T])
        return xnexts, costs

    def calc_diff_all(self, xs, us) -> KnotDerivatives:
        T = self.T
        xnext: list = [None] * T
        cost = np.zeros(T + 1)
        Fz: list = [None] * T
        Lz: list = [None] * (T + 1)
        Lzz: list = [None] * (T + 1)
        for gi, g, positions, rows in self._rows:
            X, U = self._stack(g, positions, xs, us)
            m = len(positions)
            b = self._bucket(g, m)
            calc, diff = self._mapped(gi, g, b)
            Xb, Ub, params = self._pad(X, b), self._pad(U, b), self._pad(g.params[rows], b)
            if (g.seen[rows].all() and np.array_equal(X, g.seen_x[rows])
                    and np.array_equal(U, g.seen_u[rows])):  # the line search evaluated them
                xn, c, D = g.seen_xnext[rows], g.seen_cost[rows], self._pad(g.seen_d[rows], b)
            else:
                val = calc(Xb, Ub, params)
                xn, c = val[0][:m], val[1].reshape(-1)[:m]
                D = np.hstack([val[4].reshape(b, -1), val[3].reshape(b, -1)])
            F = g.functions
            blocks = {name: block[:m] for name, block in zip(F.blocks, diff(Xb, Ub, params, D))}
            der = assemble(F, blocks)
            for r, i in enumerate(positions):
                cost[i] = c[r]
                xnext[i] = np.array(xn[r])
                Fz[i], Lz[i], Lzz[i] = der.Fz[r], der.Lz[r], der.Lzz[r]
        cost[T], Lz[T], Lzz[T] = self.terminal.derivatives(xs[T])
        return KnotDerivatives(xnext=xnext, cost=cost, Fz=Fz, Lz=Lz, Lzz=Lzz)
