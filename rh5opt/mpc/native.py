"""Horizon windows solved in one call of the runtime's C solver.

A window (:class:`~rh5opt.mpc.horizon.HorizonProblem` after ``set_window``) is a chain
of the plan's knots ended by the cost-to-go. In the C solver (``rh5opt.runtime.solver``)
it is a problem of its own: the structures are the plan evaluator's compiled ones
(:meth:`~rh5opt.evaluator.ProblemEvaluator.native_problem`) plus the compiled cost-to-go
terminal of :mod:`rh5opt.mpc.cost_to_go`, the knots' parameter rows are those of the
plan's knots (the foothold rule's included, read at every solve) and the terminal's
those of the window's end. The run has one :class:`~rh5opt.runtime.solver.NativeSolver`:
when the window's sequence of structures changes (at phase changes: J2 has 76 shapes
of windows, ~10 MB of workspace each) it is re-initialized in its own workspace
(:meth:`~rh5opt.runtime.solver.NativeSolver.retarget`, a memset) instead of a solver per
shape being kept (which took 0.8 GB on J2) or allocated anew (20 ms each). The solve is
the same box-FDDP as the Python loop's on the window (tested to round-off).
"""

from __future__ import annotations

import numpy as np

from rh5opt.evaluator import knot_flags
from rh5opt.knots.compiled import compile_structures
from rh5opt.mpc.cost_to_go import cost_to_go_parameters, cost_to_go_structure
from rh5opt.mpc.horizon import HorizonProblem
from rh5opt.runtime.library import NativeUnavailable


class NativeHorizon:
    """Solves the current window of ``horizon`` in C (see the module docstring).

    Raises :class:`~rh5opt.runtime.library.NativeUnavailable` when the plan's evaluator
    has no native problem (no compiler, interpreted functions) or the cost-to-go cannot
    be compiled.
    """

    def __init__(self, horizon: HorizonProblem, settings: dict, reg_min: float) -> None:
        from rh5opt.runtime.rollout import CasadiSymbol
        from rh5opt.runtime.solver import StructureBinding

        self.horizon = horizon
        ev = horizon.evaluator
        whole = ev.native_problem()
        if whole is None:
            raise NativeUnavailable("the plan's knots have no native problem")
        self.whole = whole
        self.terminal = cost_to_go_structure(ev.problem.terminal.structure)
        F = compile_structures([self.terminal], flags=knot_flags(), verbose=False)[0]
        for function in (F.calc, F.diff):
            for j in range(function.n_out()):
                if not function.sparsity_out(j).is_dense():
                    raise NativeUnavailable(f"output {j} of the cost-to-go's {function.name()!r} is sparse")
        self._terminal_binding = StructureBinding(
            calc=CasadiSymbol.of(F.calc), diff=CasadiSymbol.of(F.diff), kind="terminal", nv=F.nv,
            nc=F.nc, nu=0, dt=float(F.dt), n_params=self.terminal.param_layout.size,
            blocks=tuple(F.blocks))
        self.structures = [*whole.structures, self._terminal_binding]
        self.settings = dict(settings)
        self.reg_min = float(reg_min)
        self._solver_of_run = None
        self._key: tuple | None = None
        self.shapes = 0
        self._ends: dict[int, np.ndarray] = {}

    def _end_parameters(self, e: int) -> np.ndarray:
        p = self._ends.get(e)
        if p is None:
            plan = self.horizon.plan
            p = cost_to_go_parameters(self.terminal, plan.xs[e], plan.Vx[e], plan.Vxx[e])
            self._ends[e] = p
        return p

    def _solver(self, params: list[np.ndarray]):
        """The run's one C solver, made that of the current window's shape (the sequence
        of structures) when it changed, with the window's parameter rows ``params``."""
        from rh5opt.runtime.solver import NativeProblem, NativeSolver

        h = self.horizon
        key = tuple(h.structure_of)
        if key == self._key:
            self._solver_of_run.problem.params = params
            return self._solver_of_run
        structure_of = np.array([*h.structure_of, len(self.structures) - 1], dtype=np.intc)
        problem = NativeProblem(T=h.T, nx=h.nx, ndx=h.ndx, x0=h.x0.copy(),
                                structures=self.structures, structure_of=structure_of,
                                params=params, integrate=self.whole.integrate,
                                difference=self.whole.difference, threads=1)
        bounded = [n > 0 and lb is not None for n, lb in zip(h.nus, h.u_lb)]
        if self._solver_of_run is None:
            self._solver_of_run = NativeSolver(problem, self.settings, h.nus, bounded, h.u_lb, h.u_ub)
        else:
            self._solver_of_run.retarget(problem, h.nus, bounded, h.u_lb, h.u_ub)
        self._key = key
        self.shapes += 1
        return self._solver_of_run

    def solve(self, xs, us, max_iter: int):
        """Solve the horizon's current window from the guess ``(xs, us)``: ``(outcome, K)``,
        the :class:`~rh5opt.runtime.solver.NativeSolveOutcome` and the feedback gains of
        the last backward pass (the Python solvers' convention)."""
        h = self.horizon
        ev = h.evaluator
        params = [ev.knot_parameters(h.k0 + i) for i in range(h.T)]
        params.append(self._end_parameters(h.k0 + h.T))
        solver = self._solver(params)
        out = solver.solve(xs, us, is_feasible=False, max_iter=int(max_iter), init_reg=self.reg_min,
                           x0=h.x0)
        return out, solver.gains(), solver.controls(out.us) if out.us.size else [np.zeros(0)] * h.T
