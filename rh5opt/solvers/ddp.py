"""Differential dynamic programming (DDP) on a chain of knots, the base of FDDP and box-FDDP.

The algorithm follows Crocoddyl 3.2's ``SolverDDP`` step for step, so that on the same
problem and from the same guess both take the same iterates:

- *calc_diff*: values and derivatives of all knots at the current ``(xs, us)``; gaps
  ``fs[0] = x0 ⊖ xs[0]``, ``fs[k+1] = f_k(xs[k], us[k]) ⊖ xs[k+1]``.
- *backward pass*: Riccati recursion on the Q-function, regularized by ``preg`` on the
  diagonals of ``Quu`` and ``Vxx``; gains ``k = Quu^-1 Qu``, ``K = Quu^-1 Qux``; the gaps
  enter as ``Vx += Vxx fs`` while the guess is infeasible. A failed Cholesky factorization
  (or a non-finite value function) raises the regularization tenfold and retries.
- *expected improvement* ``d = (sum Qu'k, -sum k'Quu k)``; the model of the cost decrease
  for a step ``a`` is ``dVexp = a (d[0] + a d[1] / 2)`` and the stopping quantity is
  ``stop = |d[0] + d[1] / 2|`` (the expected decrease of a full step).
- *forward pass / line search* over ``alphas`` 1, 1/2, ..., 2^-9: roll the policy
  ``u = us - a k - K (x ⊖ xs)`` out from ``x0``; accept when ``dV > th_acceptstep dVexp``.
- The regularization is divided by ``reg_decfactor`` after steps longer than ``th_stepdec``
  and multiplied by ``reg_incfactor`` after steps not longer than ``th_stepinc``; reaching
  ``reg_max`` ends the solve.
- Converged when the accepted step started from a feasible trajectory and ``stop < th_stop``.

:class:`~rh5opt.solvers.fddp.FDDP` changes the expected improvement, the acceptance rule and
the forward pass (to close the gaps gradually); ``BoxFDDP`` changes the gains. Each pass is
a separate method. This is numpy throughout: the reference implementation, the oracle the C
runtime's solve (:class:`~rh5opt.solvers.native.NativeFDDP`) and its kernels are tested
against; :func:`rh5opt.solvers.make_solver` gives the C solve where a problem offers it.
"""

from __future__ import annotations

import itertools
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from time import perf_counter
from typing import TextIO

import numpy as np
from rh5opt.solvers.lapack import dpotrf, dpotrs

from rh5opt.solvers.problem import KnotDerivatives, KnotProblem, check_problem
from rh5opt.solvers.settings import (
    DEFAULT_ALPHAS,
    DEFAULT_MAX_ITER,
    DEFAULT_TH_STOP,
    INTERPOLATION_SKIP,
    LINE_SEARCHES,
    SolverSettings,
)

#: The smallest regularization (and the default first one of a solve), as in Crocoddyl.
REG_MIN = SolverSettings.reg_min

#: Where the regularization goes when it must increase from exactly 0 (Crocoddyl would
#: stay at 0 forever; with its default reg_min it never is 0).
_REG_RESTART = 1e-9

#: Crocoddyl treats values at or beyond this magnitude like NaN (``raiseIfNaN``).
_HUGE = 1e30


def _check_value_function(Vx: np.ndarray, Vxx: np.ndarray) -> None:
    """Raise :class:`BackwardFailure` if V holds NaN/inf or huge entries.

    Crocoddyl rejects any entry of magnitude >= 1e30; a squared norm below 1e60 implies
    that (one dot product instead of a scan for max and min).
    """
    if not (Vx.dot(Vx) < _HUGE**2 and np.vdot(Vxx, Vxx) < _HUGE**2):
        raise BackwardFailure("non-finite value function")


class _KnotWorkspace:
    """Buffers of one running knot's backward pass: ``Q = [[Qxx, Qxu], [Qux, Quu]]``,
    ``q = [Qx; Qu]`` over ``z = (dx, u)``, and views into them."""

    __slots__ = ("FzT_Vxx", "Q", "Qu", "Quu", "Quu_diag", "Qx", "Qxu", "Qxx", "nu", "q", "rhs")

    def __init__(self, ndx: int, nu: int) -> None:
        nz = ndx + nu
        self.nu = nu
        self.Q = np.zeros((nz, nz))
        self.q = np.zeros(nz)
        self.FzT_Vxx = np.zeros((nz, ndx))
        self.rhs = np.zeros((nu, ndx + 1), order="F")  # [Qux | Qu] for the gain solve
        self.Qxx, self.Qxu, self.Quu = self.Q[:ndx, :ndx], self.Q[:ndx, ndx:], self.Q[ndx:, ndx:]
        self.Qx, self.Qu = self.q[:ndx], self.q[ndx:]
        self.Quu_diag = self.Q.reshape(-1)[ndx * (nz + 1) :: nz + 1]


class BackwardFailure(ArithmeticError):
    """The backward pass broke down (Quu not positive definite or non-finite V)."""


class _ForwardFailure(ArithmeticError):
    """A line-search trial produced a non-finite (or huge) state or cost."""


@dataclass
class IterationRecord:
    """What happened in one solver iteration; handed to callbacks and kept in the log.

    ``cost`` is the cost after the iteration (of the accepted trial, else unchanged);
    ``stop``, ``gap_norm`` (max-norm of the gaps) and ``d`` refer to the trajectory the
    iteration linearized. Times are wall-clock seconds spent in each pass (all attempts).
    """

    iteration: int
    cost: float
    stop: float
    steplength: float
    accepted: bool
    preg: float
    dreg: float
    gap_norm: float
    d: tuple[float, float]
    dV: float
    dV_expected: float
    is_feasible: bool
    t_calc_diff: float
    t_backward: float
    t_forward: float
    n_backward: int
    n_forward: int

    @property
    def t_total(self) -> float:
        return self.t_calc_diff + self.t_backward + self.t_forward


@dataclass
class SolveResult:
    """Outcome of :meth:`DDP.solve`.

    Attributes:
        xs, us: the final trajectory (``T + 1`` states, ``T`` controls).
        cost: its total cost.
        iterations: number of completed iterations (= ``len(log)``).
        converged: ``status == "converged"``.
        status: ``"converged"``, ``"max_iter"``, ``"regularization_limit"`` (the
            regularization reached ``reg_max``) or ``"nan"`` (the problem returned
            non-finite values at the current trajectory; ``message`` names the knot).
        stop: the last stopping quantity ``|d[0] + d[1] / 2|``.
        gap_norm: max-norm of the gaps of the returned trajectory (evaluated afresh).
        is_feasible: whether the solver regards ``xs`` as a rollout of ``us`` (pass it back
            as ``is_feasible`` when warm-starting from this result).
        message: human-readable detail on the status.
        log: one :class:`IterationRecord` per completed iteration.
        timings: total seconds in ``calc_diff``, ``backward``, ``forward``,
            ``final_eval`` and ``total``.
    """

    xs: list[np.ndarray]
    us: list[np.ndarray]
    cost: float
    iterations: int
    converged: bool
    status: str
    stop: float
    gap_norm: float
    is_feasible: bool
    message: str
    log: list[IterationRecord] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)


Callback = Callable[[IterationRecord], None]


class VerboseCallback:
    """Print one line per iteration, in the spirit of Crocoddyl's ``CallbackVerbose``."""

    _HEADER = ("iter     cost        stop        preg     step     ||gaps||     dV-exp"
               "          dV     t_cd[ms]  t_bw[ms]  t_fw[ms]")

    def __init__(self, stream: TextIO | None = None, header_every: int = 10) -> None:
        self.stream = stream
        self.header_every = header_every

    def __call__(self, r: IterationRecord) -> None:
        out = self.stream if self.stream is not None else sys.stdout
        if r.iteration % self.header_every == 0:
            print(self._HEADER, file=out)
        print(f"{r.iteration:4d}  {r.cost:.4e}  {r.stop:.3e}  {r.preg:.1e}  {r.steplength:.4f}"
              f"  {r.gap_norm:.3e}  {r.dV_expected:.3e}  {r.dV:.3e}  {1e3 * r.t_calc_diff:8.2f}"
              f"  {1e3 * r.t_backward:8.2f}  {1e3 * r.t_forward:8.2f}", file=out)


class DDP:
    """Plain DDP (Crocoddyl's ``SolverDDP``): infeasible guesses are closed in one step.

    Args:
        problem: the knots to optimize (see :class:`~rh5opt.solvers.problem.KnotProblem`).
        th_stop: convergence threshold on ``stop``.
        th_grad: below this ``|d[0]|`` any descent step is accepted.
        th_acceptstep: Armijo-like fraction of the expected decrease a step must achieve.
        th_stepdec, th_stepinc: step lengths above / at-or-below which the regularization
            decreases / increases.
        reg_incfactor, reg_decfactor, reg_min, reg_max: the regularization schedule.
        alphas: line-search step lengths, decreasing from 1.
        th_gaptol: if > 0, a trajectory whose gaps are all below it (max-norm) counts as
            feasible, as in Crocoddyl <= 2. Crocoddyl 3.2 keeps the setting but never uses
            it (only the ``is_feasible`` flag and full steps make an iterate feasible), so
            the default 0 reproduces 3.2's iterates. Beware: the usual guesses
            ``[x0] * (T + 1)`` with zero or quasi-static controls are often exact rollouts,
            so a positive ``th_gaptol`` changes the iterates on them.
        line_search: after a rejected trial, ``"backtracking"`` (Crocoddyl's) tries the next
            step length; ``"interpolating"`` skips those a quadratic fit of the rejected
            trial predicts rejected (:meth:`_next_step`; see
            :class:`~rh5opt.solvers.SolverSettings`).
        callbacks: called with each :class:`IterationRecord`.
    """

    default_th_stop = DEFAULT_TH_STOP["ddp"]
    #: What runs the iterations (the C solver class says "c").
    implementation = "python"

    def __init__(
        self,
        problem: KnotProblem,
        *,
        th_stop: float | None = None,
        th_grad: float = SolverSettings.th_grad,
        th_acceptstep: float = SolverSettings.th_acceptstep,
        th_stepdec: float = SolverSettings.th_stepdec,
        th_stepinc: float = SolverSettings.th_stepinc,
        reg_incfactor: float = SolverSettings.reg_incfactor,
        reg_decfactor: float = SolverSettings.reg_decfactor,
        reg_min: float = SolverSettings.reg_min,
        reg_max: float = SolverSettings.reg_max,
        alphas: Sequence[float] = DEFAULT_ALPHAS,
        th_gaptol: float = SolverSettings.th_gaptol,
        line_search: str = SolverSettings.line_search,
        callbacks: Sequence[Callback] = (),
    ) -> None:
        check_problem(problem)
        if reg_incfactor <= 1.0 or reg_decfactor <= 1.0:
            raise ValueError(f"reg_incfactor ({reg_incfactor}) and reg_decfactor "
                             f"({reg_decfactor}) must exceed 1")
        if not 0.0 <= reg_min <= reg_max:
            raise ValueError(f"need 0 <= reg_min ({reg_min}) <= reg_max ({reg_max})")
        alphas = tuple(float(a) for a in alphas)
        if not alphas or any(not 0.0 < a <= 1.0 for a in alphas) or any(
            a >= b for b, a in itertools.pairwise(alphas)
        ):
            raise ValueError(f"alphas must decrease strictly within (0, 1], got {alphas}")
        self.problem = problem
        self.th_stop = self.default_th_stop if th_stop is None else float(th_stop)
        self.th_grad = float(th_grad)
        self.th_acceptstep = float(th_acceptstep)
        self.th_stepdec = float(th_stepdec)
        # As Crocoddyl: a step-increase threshold below the smallest alpha could never fire.
        self.th_stepinc = max(float(th_stepinc), alphas[-1])
        self.reg_incfactor = float(reg_incfactor)
        self.reg_decfactor = float(reg_decfactor)
        self.reg_min = float(reg_min)
        self.reg_max = float(reg_max)
        self.alphas = alphas
        self.th_gaptol = float(th_gaptol)
        if line_search not in LINE_SEARCHES:
            from rh5opt.util.errors import unknown_name_error

            raise unknown_name_error("line search", line_search, LINE_SEARCHES)
        self.line_search = line_search
        self.callbacks = list(callbacks)
        self._allocate()

    # ------------------------------------------------------------------ data
    def _allocate(self) -> None:
        p = self.problem
        T, ndx = p.T, p.ndx
        self.T, self.ndx = T, ndx
        self.nus = [int(n) for n in p.nus]
        self.u_lb = self._bounds(p.u_lb)
        self.u_ub = self._bounds(p.u_ub)
        self.x0 = np.array(p.x0, dtype=float)
        # Value function and Q-function live in per-knot buffers reused by every backward
        # pass; Qu, Quu, Qxu (and the diagonals that get the regularization) are views.
        self.Vx = [np.zeros(ndx) for _ in range(T + 1)]
        self.Vxx = [np.zeros((ndx, ndx)) for _ in range(T + 1)]
        self._Vxx_diag = [V.reshape(-1)[:: ndx + 1] for V in self.Vxx]
        self._work = [_KnotWorkspace(ndx, n) for n in self.nus]
        self.Qu = [w.Qu for w in self._work]
        self.Quu = [w.Quu for w in self._work]
        self.Qxu = [w.Qxu for w in self._work]
        self.Quuk = [np.zeros(n) for n in self.nus]
        # k persists across iterations: box-FDDP warm-starts its QP with it, as Crocoddyl.
        self.k = [np.zeros(n) for n in self.nus]
        self.K = [np.zeros((n, ndx)) for n in self.nus]
        self.fs = [np.zeros(ndx) for _ in range(T + 1)]
        self.xs_try: list[np.ndarray] = [self.x0.copy() for _ in range(T + 1)]
        self.us_try: list[np.ndarray] = [np.zeros(n) for n in self.nus]
        self.derivs: KnotDerivatives | None = None
        self.d = (0.0, 0.0)
    def _bounds(self, bounds) -> list[np.ndarray | None]:
        if bounds is None:
            return [None] * self.T
        return [None if b is None else np.asarray(b, dtype=float) for b in bounds]

    def _initial_guess(self, xs_init, us_init) -> tuple[list[np.ndarray], list[np.ndarray]]:
        return initial_guess(self.problem, xs_init, us_init)

    # ----------------------------------------------------------------- solve
    def solve(
        self,
        xs_init: Sequence[np.ndarray] | None = None,
        us_init: Sequence[np.ndarray] | None = None,
        max_iter: int = DEFAULT_MAX_ITER,
        is_feasible: bool = False,
        init_reg: float | None = None,
    ) -> SolveResult:
        """Optimize from a guess; by default ``xs = [x0] * (T + 1)`` and ``us = 0``.

        Set ``is_feasible`` only if ``xs`` is exactly the rollout of ``us`` from ``x0``. To
        warm-start from a previous result ``r``, pass ``r.xs, r.us, is_feasible=r.is_feasible``:
        a converged result then stops after one iteration (flagged infeasible, FDDP needs
        two and box-FDDP, which ignores the bounds while infeasible, many, as Crocoddyl).
        ``init_reg`` is the initial regularization (default ``reg_min``).

        The problem's ``x0`` is read at every solve (a receding-horizon window moves it).
        """
        t_start = perf_counter()
        self.x0 = np.array(self.problem.x0, dtype=float)
        self.xs, self.us = self._initial_guess(xs_init, us_init)
        self.is_feasible = bool(is_feasible)
        self.was_feasible = False
        self.preg = self.dreg = self.reg_min if init_reg is None else float(init_reg)
        self.d = (0.0, 0.0)
        self.stop = math.nan
        self.cost = math.nan
        self.gap_norm = math.nan
        totals = {"calc_diff": 0.0, "backward": 0.0, "forward": 0.0}
        log: list[IterationRecord] = []
        status, message = "max_iter", f"no convergence within {max_iter} iterations"
        recalc = True
        for it in range(max_iter):
            times = {"calc_diff": 0.0, "backward": 0.0, "forward": 0.0}
            counts = [0, 0]
            failure = self._compute_direction(recalc, times, counts)
            if failure is None:
                t0 = perf_counter()
                model = self._prepare_expected_improvement()
                if not (math.isfinite(model[0]) and math.isfinite(model[1])):
                    failure = ("nan", self._diagnose_non_finite("expected improvement"))
                times["backward"] += perf_counter() - t0
            if failure is None:
                t0 = perf_counter()
                accepted, dV, dV_exp = self._line_search(counts)
                recalc = accepted
                times["forward"] += perf_counter() - t0
                if self.steplength > self.th_stepdec:
                    self._decrease_regularization()
                if self.steplength <= self.th_stepinc:
                    self._increase_regularization()
                    if self.preg == self.reg_max:
                        failure = ("regularization_limit", (
                            f"regularization reached reg_max = {self.reg_max:g} "
                            "after a failed line search"))
            for key in totals:
                totals[key] += times[key]
            if failure is not None:
                status, message = failure
                break
            self.stop = self._stopping_criteria()
            record = IterationRecord(
                iteration=it, cost=self.cost, stop=self.stop, steplength=self.steplength,
                accepted=accepted, preg=self.preg, dreg=self.dreg, gap_norm=self.gap_norm,
                d=self.d, dV=dV, dV_expected=dV_exp, is_feasible=self.is_feasible,
                t_calc_diff=times["calc_diff"], t_backward=times["backward"],
                t_forward=times["forward"], n_backward=counts[0], n_forward=counts[1],
            )
            log.append(record)
            for callback in self.callbacks:
                callback(record)
            if self.was_feasible and self.stop < self.th_stop:
                status, message = "converged", f"stop = {self.stop:.3e} < th_stop = {self.th_stop:g}"
                break
        return self._result(status, message, log, totals, t_start)

    def _result(self, status, message, log, totals, t_start) -> SolveResult:
        t0 = perf_counter()
        xnexts, costs = self.problem.calc_all(self.xs, self.us)
        gap_norm = float(np.abs(self.problem.difference(self.xs[0], self.x0)).max())
        for k in range(self.T):
            gap = self.problem.difference(self.xs[k + 1], xnexts[k])
            gap_norm = max(gap_norm, float(np.abs(gap).max()))
        cost = float(np.sum(costs))
        if status != "nan" and not (math.isfinite(cost) and math.isfinite(gap_norm)):
            status, message = "nan", "the returned trajectory evaluates to non-finite values"
        totals["final_eval"] = perf_counter() - t0
        totals["total"] = perf_counter() - t_start
        return SolveResult(
            xs=[x.copy() for x in self.xs], us=[u.copy() for u in self.us],
            cost=cost if math.isnan(self.cost) else self.cost, iterations=len(log),
            converged=status == "converged", status=status, stop=self.stop,
            gap_norm=gap_norm, is_feasible=self.is_feasible, message=message, log=log,
            timings=totals,
        )

    def _compute_direction(self, recalc: bool, times: dict, counts: list) -> tuple | None:
        """calc_diff (if asked) and backward pass, raising the regularization on failure.

        Returns ``None`` on success, else ``(status, message)`` ending the solve.
        """
        while True:
            if recalc:
                t0 = perf_counter()
                message = self.calc_diff()
                times["calc_diff"] += perf_counter() - t0
                if message is not None:
                    return "nan", message
                recalc = False
            t0 = perf_counter()
            counts[0] += 1
            try:
                self.backward_pass()
                return None
            except BackwardFailure:
                message = self.derivs.first_non_finite()
                if message is not None:
                    return "nan", message
                self._increase_regularization()
                if self.preg == self.reg_max:
                    return "regularization_limit", (
                        f"regularization reached reg_max = {self.reg_max:g} in the backward pass")
            finally:
                times["backward"] += perf_counter() - t0

    def _line_search(self, counts: list) -> tuple[bool, float, float]:
        """Try the step lengths in turn (with ``line_search = "interpolating"``, skipping
        those :meth:`_next_step` predicts rejected); on acceptance the trial becomes the
        iterate."""
        dV = dV_exp = math.nan
        alphas, i = self.alphas, 0
        while i < len(alphas):
            alpha = alphas[i]
            self.steplength = alpha
            counts[1] += 1
            try:
                cost_try = self._forward_pass(alpha)
            except _ForwardFailure:
                i += 1
                continue
            dV = self.cost - cost_try
            d = self._expected_improvement()
            dV_exp = alpha * (d[0] + 0.5 * alpha * d[1])
            if self._accept(dV, dV_exp, d):
                self.was_feasible = self.is_feasible
                self.is_feasible = self._feasible_after_step(alpha)
                self.xs, self.xs_try = self.xs_try, self.xs
                self.us, self.us_try = self.us_try, self.us
                self.cost = cost_try
                return True, dV, dV_exp
            i = self._next_step(i, dV, d)
        return False, dV, dV_exp

    def _next_step(self, i: int, dV: float, d: tuple[float, float]) -> int:
        """The index of the step length to try after ``alphas[i]`` was rejected with cost
        change ``dV`` and model ``d``. Backtracking (Crocoddyl's): ``i + 1``. Interpolating:
        the cost change as the quadratic ``a d0 + q a²`` through the model's slope ``d0`` and
        the rejected trial, the model's expectation ``a (d0 + a d1 / 2)`` kept, and the first
        of the next :data:`INTERPOLATION_SKIP` step lengths (else the last of them) that
        :meth:`_accept` takes under it. The C runtime's ``next_step`` is the same rule."""
        if self.line_search != "interpolating":
            return i + 1
        alpha = self.alphas[i]
        q = (dV - alpha * d[0]) / (alpha * alpha)
        if not math.isfinite(q):
            return i + 1
        last = min(i + INTERPOLATION_SKIP, len(self.alphas) - 1)
        j = i + 1
        while j < last:
            a = self.alphas[j]
            if self._accept(a * d[0] + q * a * a, a * (d[0] + 0.5 * a * d[1]), d):
                break
            j += 1
        return j

    def _accept(self, dV: float, dV_exp: float, d: tuple[float, float]) -> bool:
        if dV_exp < 0.0:
            return False
        return abs(d[0]) < self.th_grad or not self.is_feasible or dV > self.th_acceptstep * dV_exp

    def _feasible_after_step(self, alpha: float) -> bool:
        return True  # DDP's rollout from x0 closes every gap

    def _stopping_criteria(self) -> float:
        return abs(self.d[0] + 0.5 * self.d[1])

    def _increase_regularization(self) -> None:
        increased = self.preg * self.reg_incfactor
        if increased == 0.0:  # started from preg = 0, which no factor can raise
            increased = max(self.reg_min, _REG_RESTART)
        self.preg = min(increased, self.reg_max)
        self.dreg = self.preg

    def _decrease_regularization(self) -> None:
        self.preg = max(self.preg / self.reg_decfactor, self.reg_min)
        self.dreg = self.preg

    def _diagnose_non_finite(self, what: str) -> str:
        message = self.derivs.first_non_finite() if self.derivs is not None else None
        return message or f"{what} is not finite"

    # ------------------------------------------------------------- calc_diff
    def calc_diff(self) -> str | None:
        """Derivatives and gaps at ``(xs, us)``; returns a message if they are not finite."""
        p = self.problem
        D = p.calc_diff_all(self.xs, self.us)
        self.derivs = D
        cost = 0.0
        for c in D.cost:  # summed in knot order, as Crocoddyl
            cost += float(c)
        fs = self.fs
        fs[0] = np.array(p.difference(self.xs[0], self.x0), dtype=float)
        gap_norm = float(np.abs(fs[0]).max())
        for k in range(self.T):
            fs[k + 1] = np.array(p.difference(self.xs[k + 1], D.xnext[k]), dtype=float)
            gap_norm = max(gap_norm, float(np.abs(fs[k + 1]).max()))
        if not (math.isfinite(cost) and math.isfinite(gap_norm)):
            return self._diagnose_non_finite("cost or gap")
        self.cost = cost
        self.gap_norm = gap_norm
        if self.th_gaptol > 0.0 and not self.is_feasible and gap_norm < self.th_gaptol:
            self.is_feasible = True
        return None

    # --------------------------------------------------------- backward pass
    def backward_pass(self) -> None:
        """Riccati recursion from the terminal knot; raises :class:`BackwardFailure`."""
        D, preg, infeasible, T = self.derivs, self.preg, not self.is_feasible, self.T
        Vx, Vxx = self.Vx, self.Vxx
        np.copyto(Vxx[T], D.Lzz[T])
        self._Vxx_diag[T] += preg
        np.copyto(Vx[T], D.Lz[T])
        if infeasible:
            Vx[T] += np.dot(Vxx[T], self.fs[T])
        _check_value_function(Vx[T], Vxx[T])
        for t in range(T - 1, -1, -1):
            w, Fz = self._work[t], D.Fz[t]
            np.dot(Fz.T, Vxx[t + 1], out=w.FzT_Vxx)
            np.dot(w.FzT_Vxx, Fz, out=w.Q)
            w.Q += D.Lzz[t]
            np.dot(Fz.T, Vx[t + 1], out=w.q)
            w.q += D.Lz[t]
            if w.nu:
                w.Quu_diag += preg
                self._compute_gains(t)
                K, k = self.K[t], self.k[t]
                self.Quuk[t] = np.dot(w.Quu, k)
                np.subtract(w.Qx, np.dot(K.T, w.Qu), out=Vx[t])
                np.subtract(w.Qxx, np.dot(w.Qxu, K), out=Vxx[t])
            else:
                np.copyto(Vx[t], w.Qx)
                np.copyto(Vxx[t], w.Qxx)
            Vxx[t] += Vxx[t].T
            Vxx[t] *= 0.5
            self._Vxx_diag[t] += preg
            if infeasible:
                Vx[t] += np.dot(Vxx[t], self.fs[t])
            _check_value_function(Vx[t], Vxx[t])

    def _compute_gains(self, t: int) -> None:
        """Unconstrained gains: ``k = Quu^-1 Qu``, ``K = Quu^-1 Qux`` (one Cholesky)."""
        w = self._work[t]
        chol, info = dpotrf(w.Quu, lower=1, clean=0)
        if info != 0:
            raise BackwardFailure(f"Quu not positive definite at knot {t}")
        w.rhs[:, : self.ndx] = w.Qxu.T
        w.rhs[:, self.ndx] = w.Qu
        sol, info = dpotrs(chol, w.rhs, lower=1)
        self.K[t] = sol[:, : self.ndx]
        self.k[t] = sol[:, self.ndx]

    # ---------------------------------------------------- expected improvement
    def _prepare_expected_improvement(self) -> tuple[float, float]:
        """Compute (and return) the expected-improvement model after a backward pass."""
        d0 = d1 = 0.0
        for t in range(self.T):
            if self.nus[t]:
                d0 += self.Qu[t].dot(self.k[t])
                d1 -= self.k[t].dot(self.Quuk[t])
        self.d = (d0, d1)
        return self.d

    def _expected_improvement(self) -> tuple[float, float]:
        """The model ``d`` for the current trial (DDP: independent of the trial)."""
        return self.d

    # ---------------------------------------------------------- forward pass
    def _forward_pass(self, alpha: float) -> float:
        """Roll the policy out with step length ``alpha`` into ``xs_try, us_try``.

        Returns the trial cost; raises :class:`_ForwardFailure` on non-finite values.
        """
        p = self.problem
        xs, us, xs_try, us_try = self.xs, self.us, self.xs_try, self.us_try
        cost = 0.0
        xnext = self.x0
        for t in range(self.T):
            x = self._shooting_state(t, xnext, alpha)
            xs_try[t] = x
            if self.nus[t]:
                dx = p.difference(xs[t], x)
                u = self._trial_control(t, us[t] - alpha * self.k[t] - self.K[t] @ dx)
            else:
                u = us[t]
            us_try[t] = u
            xn, c = p.calc_knot(t, x, u)
            cost += c
            if not -math.inf < cost < _HUGE:
                raise _ForwardFailure(f"cost not finite at knot {t}")
            xnext = np.array(xn, dtype=float)  # the problem may reuse its buffer
            if not xnext.dot(xnext) < _HUGE**2:  # also false for NaN
                raise _ForwardFailure(f"state not finite after knot {t}")
        x = self._shooting_state(self.T, xnext, alpha)
        xs_try[self.T] = x
        _, c = p.calc_knot(self.T, x, None)
        cost += c
        if not -math.inf < cost < _HUGE:
            raise _ForwardFailure("cost not finite at the terminal knot")
        return cost

    def _shooting_state(self, t: int, xnext: np.ndarray, alpha: float) -> np.ndarray:
        """The trial state at knot ``t`` given the previous knot's output (DDP: the rollout)."""
        return xnext

    def _trial_control(self, t: int, u: np.ndarray) -> np.ndarray:
        """Hook to modify a trial control (box-FDDP clips it into the bounds)."""
        return u



def _checked_list(name: str, values, sizes: list[int], copy: bool = True) -> list[np.ndarray]:
    if len(values) != len(sizes):
        raise ValueError(f"{name} has {len(values)} entries, expected {len(sizes)}")
    if copy:
        out = [np.array(v, dtype=float).reshape(-1) for v in values]  # copies: the solver's own
    else:
        out = [np.asarray(v, dtype=float).reshape(-1) for v in values]
    for k, (a, n) in enumerate(zip(out, sizes)):
        if a.shape != (n,):
            raise ValueError(f"{name}[{k}] has {a.size} entries, expected {n}")
    # one finiteness test of everything (a receding horizon checks every update), then
    # the knot and entries named where it fails
    if out and not np.isfinite(np.concatenate(out)).all():
        for k, a in enumerate(out):
            bad = np.flatnonzero(~np.isfinite(a))
            if bad.size:
                raise ValueError(f"{name}[{k}] (knot {k}) holds non-finite values at "
                                 f"entries {bad.tolist()}: {a[bad].tolist()}")
    return out


def initial_guess(problem: KnotProblem, xs_init, us_init, *,
                  copy: bool = True) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """A solve's starting trajectory, checked: ``xs_init`` (default ``[x0] * (T + 1)``)
    and ``us_init`` (default zeros); ValueError naming the knot for a wrong size or a
    non-finite value. ``copy=False``: the given entries themselves where they are float
    arrays already (for a solver that copies them into memory of its own, as the C solve
    does: 121 copies were ~0.1 ms of a J2 MPC update)."""
    T, nx = problem.T, problem.nx
    nus = [int(n) for n in problem.nus]
    if xs_init is None:
        xs = [np.array(problem.x0, dtype=float) for _ in range(T + 1)]
    else:
        xs = _checked_list("xs_init", xs_init, [nx] * (T + 1), copy)
    us = ([np.zeros(n) for n in nus] if us_init is None
          else _checked_list("us_init", us_init, nus, copy))
    return xs, us
