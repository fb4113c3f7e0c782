"""The whole FDDP / box-FDDP solve in C, as a solver class beside the Python reference.

:class:`NativeFDDP` has the interface of :class:`~rh5opt.solvers.fddp.FDDP` and
:class:`~rh5opt.solvers.fddp.BoxFDDP` (``solve()`` with the same arguments, the same
:class:`~rh5opt.solvers.ddp.SolveResult`, ``Vx``/``Vxx``/``K``/``k`` of the last backward
pass afterwards) and takes the same iterates (tests/test_solver_whole.py holds it to the
Python loop). It knows no robot: it runs what the problem's optional protocol method
``native()`` hands it (:class:`~rh5opt.runtime.whole_solve.NativeProblem`: compiled knot
functions, parameter rows, manifold, bounds), in one C call per solve
(:class:`~rh5opt.runtime.whole_solve.NativeSolver`, caller-owned workspace). When the problem's
native view changes between solves (a receding-horizon window moved to another sequence of
knot structures) the solver is re-initialized in its own workspace, not allocated anew, and
keeps the last solve's knot values for the next solve (``rh5_solver_retarget``: a knot whose
compiled function and inputs are the same bits is not evaluated again; ``values_reused``).

:func:`rh5opt.solvers.make_solver` chooses it; build it directly only to insist on C.
"""

from __future__ import annotations

from collections.abc import Sequence
from time import perf_counter

import numpy as np

from rh5opt.runtime.library import NativeUnavailable, warn_once
from rh5opt.solvers.ddp import Callback, IterationRecord, SolveResult, initial_guess
from rh5opt.solvers.fddp import python_solver
from rh5opt.solvers.problem import KnotProblem, check_problem
from rh5opt.solvers.settings import DEFAULT_MAX_ITER, SolverSettings

#: Log entries the C solver keeps at least (a longer solve grows it).
MIN_LOG = 100


class NativeFDDP:
    """FDDP or box-FDDP (``settings.kind``) solved in C; see the module docstring.

    Raises NativeUnavailable if ``problem`` has no native view (``native()`` absent or
    None) and ValueError for a kind the C solver does not have (plain DDP) or a
    ``th_gaptol`` it does not implement.
    """

    implementation = "c"

    def __init__(self, problem: KnotProblem, settings: SolverSettings | None = None, *,
                 callbacks: Sequence[Callback] = ()) -> None:
        settings = SolverSettings() if settings is None else settings
        if settings.kind not in ("fddp", "box-fddp"):
            raise ValueError(f"the C solver is FDDP / box-FDDP, not {settings.kind!r}")
        if settings.th_gaptol != 0.0:
            raise ValueError("the C solver has no th_gaptol (Crocoddyl 3.2 ignores it too)")
        check_problem(problem)
        offer = getattr(problem, "native", None)
        if not callable(offer) or offer() is None:
            raise NativeUnavailable(f"{type(problem).__name__} has no native view")
        self.problem = problem
        self.settings = settings
        self.th_stop = settings.stop_tolerance
        self.reg_min, self.reg_max = settings.reg_min, settings.reg_max
        self.callbacks = list(callbacks)
        self.T = problem.T
        self._solver = None       # rh5opt.runtime.whole_solve.NativeSolver, at the first solve
        self._view = None         # the NativeProblem it was made for
        self._left: dict = {}     # what the last solve left: "policy" and/or "K", read once
        self._reference = None    # the Python solver, should a C solve fail
        #: Knots of the last C solve whose values were the solve before's (same compiled
        #: function and inputs bit for bit; a shifted MPC warm start's: all but the first
        #: and the new tail), not evaluated again; 0 before any.
        self.values_reused = 0
        #: Knots of the last C solve whose derivatives were those :meth:`prepare` computed
        #: (same inputs bit for bit), not computed again; 0 before any.
        self.derivatives_reused = 0
        #: Whether the last C solve's first backward pass took the tail :meth:`prepare`
        #: computed (then only knot 0's step was computed in the solve); False before any.
        self.backward_reused = False

    def _native_solver(self, max_iter: int):
        from rh5opt.runtime.whole_solve import NativeSolver

        view = self.problem.native()
        if self._solver is None:
            self._solver = NativeSolver(view, self.settings.runtime_settings(),
                                        box=self.settings.kind != "fddp",
                                        log_capacity=max(int(max_iter), MIN_LOG))
        elif view is not self._view:
            self._solver.retarget(view)
        self._view = view
        self.T = view.T
        return self._solver

    # -- what the last solve left ------------------------------------------------------------
    def _last(self, what: str):
        """``"policy"`` (``(Vx, Vxx, K, k)``) or ``"K"`` (the gains alone, without copying the
        value function: what an MPC applies) of the last solve, read from C on first use."""
        if what not in self._left:
            self._left[what] = self._solver.policy() if what == "policy" else self._solver.gains()
        return self._left[what]

    Vx = property(lambda self: self._last("policy")[0],
                  doc="The value function's gradient per knot after the last solve.")
    Vxx = property(lambda self: self._last("policy")[1],
                   doc="The value function's Hessian per knot after the last solve.")
    K = property(lambda self: self._last("K"),
                 doc="The feedback gains per running knot after the last solve (``du = k + K dx`` "
                     "in the Python solvers' convention).")
    k = property(lambda self: self._last("policy")[3],
                 doc="The feed-forward terms per running knot after the last solve.")

    @property
    def shapes(self) -> int:
        """How many problem views the C solver was initialized for (a window that changed
        its sequence of structures counts one more)."""
        return 0 if self._solver is None else self._solver.initializations

    # -- solve -------------------------------------------------------------------------------
    def solve(self, xs_init: Sequence[np.ndarray] | None = None,
              us_init: Sequence[np.ndarray] | None = None, max_iter: int = DEFAULT_MAX_ITER,
              is_feasible: bool = False, init_reg: float | None = None) -> SolveResult:
        """As :meth:`rh5opt.solvers.DDP.solve`; the iterations run in one C call and the
        callbacks are called after it, once per iteration, in order (``timings`` holds
        ``native_solve`` and ``total``; each record its per-pass times)."""
        t_start = perf_counter()
        solver = self._native_solver(max_iter)
        # checked, not copied: the C solver copies them into its workspace
        xs, us = initial_guess(self.problem, xs_init, us_init, copy=False)
        reg = self.reg_min if init_reg is None else float(init_reg)
        self._left = {}
        out = solver.solve(xs, us, is_feasible=bool(is_feasible), max_iter=int(max_iter),
                           init_reg=reg, x0=self.problem.x0)
        self.values_reused = out.values_reused
        self.derivatives_reused = out.derivatives_reused
        self.backward_reused = out.backward_reused
        if out.status in ("assembly_failure", "function_failure"):
            return self._redo_in_python(out, xs, us, max_iter, is_feasible, init_reg)
        T = self.T
        us_out = solver.controls(out.us) if out.us.size else [np.zeros(0)] * T
        log = [IterationRecord(
            iteration=i, cost=r["cost"], stop=r["stop"], steplength=r["steplength"],
            accepted=bool(r["accepted"]), preg=r["preg"], dreg=r["dreg"],
            gap_norm=r["gap_norm"], d=(r["d0"], r["d1"]), dV=r["dV"],
            dV_expected=r["dV_expected"], is_feasible=bool(r["is_feasible"]),
            t_calc_diff=r["t_calc_diff"], t_backward=r["t_backward"], t_forward=r["t_forward"],
            n_backward=r["n_backward"], n_forward=r["n_forward"]) for i, r in enumerate(out.log)]
        total = perf_counter() - t_start
        messages = {
            "converged": f"stop = {out.stop:.3e} < th_stop = {self.th_stop:g}",
            "max_iter": f"no convergence within {max_iter} iterations",
            "regularization_limit": f"regularization reached reg_max = {self.reg_max:g}",
            "nan": "non-finite values" + (f" at knot {out.failed_knot}"
                                          if out.failed_knot >= 0 else ""),
        }
        for record in log:
            for callback in self.callbacks:
                callback(record)
        return SolveResult(
            xs=list(out.xs), us=us_out, cost=out.cost,  # rows of the outcome's own copies
            iterations=len(log), converged=out.status == "converged", status=out.status,
            stop=out.stop, gap_norm=out.gap_norm, is_feasible=out.is_feasible,
            message=messages.get(out.status, out.status), log=log,
            timings={"native_solve": total, "total": perf_counter() - t_start})

    def prepare(self, xs_init: Sequence[np.ndarray] | None = None,
                us_init: Sequence[np.ndarray] | None = None,
                init_reg: float | None = None) -> None:
        """The preparation phase of a real-time iteration: differentiate knots 1..T of the
        problem at its current position and parameters from the guess ``(xs_init,
        us_init)`` and run the backward pass over knots T-1 .. 1 at ``init_reg`` (default
        ``reg_min``, as :meth:`solve`'s; :meth:`rh5opt.runtime.whole_solve.NativeSolver.prepare`),
        so that the next :meth:`solve` from the same guess and ``init_reg``, whatever its
        first state, differentiates knot 0 alone (and any knot whose inputs changed in
        between; :attr:`derivatives_reused` counts those it did not) and, where no knot's
        inputs changed, computes knot 0's step of the backward pass alone
        (:attr:`backward_reused`). Its iterates are the same bits as without. An MPC prepares
        its next window while the policy of the last one runs (:mod:`rh5opt.mpc.controller`).
        """
        solver = self._native_solver(MIN_LOG)
        xs, us = initial_guess(self.problem, xs_init, us_init, copy=False)
        reg = self.reg_min if init_reg is None else float(init_reg)
        solver.prepare(xs, us, init_reg=reg, x0=self.problem.x0)

    def _redo_in_python(self, out, xs, us, max_iter, is_feasible, init_reg) -> SolveResult:
        """A C solve that stopped at a knot the C assembly cannot factor (or a compiled
        function's error) is redone by the Python reference, which has numpy's general
        inverses; said once."""
        where = "the terminal knot" if out.failed_knot == self.T else f"knot {out.failed_knot}"
        warn_once(f"whole-failure:{out.status}",
                  f"rh5opt: the C solve stopped with {out.status} at {where} (a KKT matrix "
                  "the C assembly cannot factor, or a compiled function error); this solve "
                  "is redone by the Python reference: the time of the C attempt plus "
                  "~2.6-2.8x that of a C solve (W2, J2).")
        if self._reference is None or self._reference.T != self.T:
            self._reference = python_solver(self.problem, self.settings, callbacks=self.callbacks)
        result = self._reference.solve(xs, us, max_iter=max_iter, is_feasible=is_feasible,
                                       init_reg=init_reg)
        ref = self._reference
        self._left = {"policy": (ref.Vx, ref.Vxx, ref.K, ref.k), "K": ref.K}
        return result
