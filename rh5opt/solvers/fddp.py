"""Feasibility-driven DDP (Mastalli et al. 2020, "Crocoddyl: an efficient and versatile
framework for multi-contact optimal control") and its box-constrained variant.

FDDP starts from guesses whose states need not be a rollout of the controls (multiple
shooting) and closes the gaps ``fs`` gradually, following Crocoddyl 3.2's ``SolverFDDP``:

- forward pass: while infeasible, a step of length ``a < 1`` keeps a fraction ``1 - a`` of
  each gap, ``x_try[t] = f(x_try[t-1], u_try[t-1]) ⊕ (a - 1) fs[t]``; a full step
  (``a = 1``) or a feasible iterate rolls out exactly, and afterwards the iterate is feasible.
- expected improvement, with ``dx_t = xs[t] ⊖ x_try[t]``:
  ``dg = sum Qu'k - sum Vx'fs``, ``dq = -sum k'Quu k + sum fs'Vxx fs`` (computed once after
  the backward pass), ``dv = -sum fs'Vxx dx`` (per trial), ``d = (dg + dv, dq - 2 dv)``.
- acceptance: a descent model (``dVexp >= 0``) needs ``dV > th_acceptstep dVexp`` (or a tiny
  ``|d[0]|``); while infeasible, an ascent model may still be accepted if
  ``dV > th_acceptnegstep dVexp``, trading a little cost for smaller gaps.

Box-FDDP (Crocoddyl's ``SolverBoxFDDP``, after Tassa et al. 2014) computes the gains of a
bounded knot from the box QP ``min 0.5 du'Quu du + Qu'du, u_lb - u <= du <= u_ub - u``:
``k = -du*``, ``K = Quu_ff^-1 Qux`` on the free controls and 0 on the clamped ones, and it
zeroes ``Qu`` on the clamped controls (so that they do not count in the stopping criterion).
It does so only when the iterate is feasible (before, the plain gains are used) and clips
the trial controls into the bounds in the forward pass, so the bounds are never exceeded.
With ``box_qp_while_infeasible`` (not Crocoddyl's; off by default, see
:class:`~rh5opt.solvers.settings.SolverSettings`) the box QP gives the gains of bounded
knots at every iterate, feasible or not; the rest (gap terms, acceptance) is unchanged.
"""

from __future__ import annotations

import numpy as np

from rh5opt.solvers.box_qp import BoxQPFailure, solve_box_qp
from rh5opt.solvers.ddp import DDP, BackwardFailure
from rh5opt.solvers.problem import bounded_knots
from rh5opt.solvers.settings import DEFAULT_TH_STOP, SolverSettings


class FDDP(DDP):
    """Feasibility-driven DDP (Crocoddyl's ``SolverFDDP``); see the module docstring.

    Takes the settings of :class:`~rh5opt.solvers.ddp.DDP` plus ``th_acceptnegstep``
    (default 2, as Crocoddyl).
    """

    default_th_stop = DEFAULT_TH_STOP["fddp"]

    def __init__(self, problem, *, th_acceptnegstep: float = SolverSettings.th_acceptnegstep,
                 **settings) -> None:
        super().__init__(problem, **settings)
        if th_acceptnegstep < 0.0:
            raise ValueError(f"th_acceptnegstep must be >= 0, got {th_acceptnegstep}")
        self.th_acceptnegstep = float(th_acceptnegstep)
        self._dg = self._dq = 0.0

    def _prepare_expected_improvement(self) -> tuple[float, float]:
        """The trial-independent parts ``dg``, ``dq`` of the model (gap terms included)."""
        dg = dq = 0.0
        infeasible = not self.is_feasible
        Vx, Vxx, fs = self.Vx, self.Vxx, self.fs
        if infeasible:
            T = self.T
            dg -= Vx[T].dot(fs[T])
            dq += fs[T].dot(Vxx[T] @ fs[T])
        for t in range(self.T):
            if self.nus[t]:
                dg += self.Qu[t].dot(self.k[t])
                dq -= self.k[t].dot(self.Quuk[t])
            if infeasible:
                dg -= Vx[t].dot(fs[t])
                dq += fs[t].dot(Vxx[t] @ fs[t])
        self._dg, self._dq = dg, dq
        return dg, dq

    def _expected_improvement(self) -> tuple[float, float]:
        """Add the trial-dependent gap term ``dv`` (zero once feasible)."""
        dv = 0.0
        if not self.is_feasible:
            p, T = self.problem, self.T
            xs, xs_try, Vxx, fs = self.xs, self.xs_try, self.Vxx, self.fs
            dv -= fs[T].dot(Vxx[T] @ p.difference(xs_try[T], xs[T]))
            for t in range(T):
                dv -= fs[t].dot(Vxx[t] @ p.difference(xs_try[t], xs[t]))
        self.d = (self._dg + dv, self._dq - 2.0 * dv)
        return self.d

    def _accept(self, dV: float, dV_exp: float, d: tuple[float, float]) -> bool:
        if dV_exp >= 0.0:
            return abs(d[0]) < self.th_grad or dV > self.th_acceptstep * dV_exp
        return not self.is_feasible and dV > self.th_acceptnegstep * dV_exp

    def _feasible_after_step(self, alpha: float) -> bool:
        # called after was_feasible has taken the pre-step value of is_feasible
        return self.was_feasible or alpha == 1.0

    def _shooting_state(self, t: int, xnext: np.ndarray, alpha: float) -> np.ndarray:
        if self.is_feasible or alpha == 1.0:
            return xnext
        return np.array(self.problem.integrate(xnext, self.fs[t] * (alpha - 1.0)), dtype=float)


class BoxFDDP(FDDP):
    """Box-constrained FDDP (Crocoddyl's ``SolverBoxFDDP``); see the module docstring.

    Bounds come from the problem's ``u_lb``/``u_ub``. Crocoddyl's default ``th_stop`` for
    this solver is 5e-5 (the gradient it measures is that of the clamped problem); the box
    QP settings are ``qp_max_iter`` (100), ``qp_th_acceptstep`` (0.1), ``qp_th_grad`` (1e-5)
    and ``qp_reg`` (0), as Crocoddyl's; ``box_qp_while_infeasible`` (False) is ours (see the
    module docstring).
    """

    default_th_stop = DEFAULT_TH_STOP["box-fddp"]

    def __init__(
        self,
        problem,
        *,
        qp_max_iter: int = SolverSettings.qp_max_iter,
        qp_th_acceptstep: float = SolverSettings.qp_th_acceptstep,
        qp_th_grad: float = SolverSettings.qp_th_grad,
        qp_reg: float = SolverSettings.qp_reg,
        box_qp_while_infeasible: bool = SolverSettings.box_qp_while_infeasible,
        **settings,
    ) -> None:
        super().__init__(problem, **settings)
        if qp_max_iter < 1:
            raise ValueError(f"qp_max_iter must be >= 1, got {qp_max_iter}")
        self.qp_max_iter = int(qp_max_iter)
        self.qp_th_acceptstep = float(qp_th_acceptstep)
        self.qp_th_grad = float(qp_th_grad)
        self.qp_reg = float(qp_reg)
        self.box_qp_while_infeasible = bool(box_qp_while_infeasible)
        self._bounded = bounded_knots(self.u_lb, self.u_ub, self.T)

    def _compute_gains(self, t: int) -> None:
        if not self._bounded[t] or not (self.is_feasible or self.box_qp_while_infeasible):
            super()._compute_gains(t)
            return
        Qu, Qxu = self.Qu[t], self.Qxu[t]
        sol = self._box_qp(t, self.k[t])
        try:
            if sol.clamped.size == 0:
                K = sol.solve_free(Qxu.T)
            else:
                K = np.zeros((Qu.shape[0], self.ndx))
                K[sol.free] = sol.solve_free(Qxu.T[sol.free])
        except BoxQPFailure as e:
            raise BackwardFailure(f"box QP failed at knot {t}: {e}") from e
        self.K[t] = K
        self.k[t] = -sol.x
        Qu[sol.clamped] = 0.0

    def _box_qp(self, t: int, warm_start: np.ndarray):
        """Knot ``t``'s box QP ``min 0.5 du'Quu du + Qu'du`` on ``[u_lb - u, u_ub - u]``."""
        us = self.us[t]
        try:
            # Warm start with the previous k (= -du of the previous QP), exactly as Crocoddyl.
            return solve_box_qp(
                self.Quu[t], self.Qu[t], self.u_lb[t] - us, self.u_ub[t] - us, warm_start,
                max_iter=self.qp_max_iter, th_acceptstep=self.qp_th_acceptstep,
                th_grad=self.qp_th_grad, reg=self.qp_reg,
            )
        except BoxQPFailure as e:
            raise BackwardFailure(f"box QP failed at knot {t}: {e}") from e

    def _trial_control(self, t: int, u: np.ndarray) -> np.ndarray:
        if self._bounded[t]:
            return np.minimum(np.maximum(u, self.u_lb[t]), self.u_ub[t])
        return u




#: The Python reference class of each solver kind (rh5opt.solvers.settings.KINDS).
PYTHON_SOLVERS: dict[str, type[DDP]] = {"ddp": DDP, "fddp": FDDP, "box-fddp": BoxFDDP}


def python_solver(problem, settings: SolverSettings, *, callbacks=()) -> DDP:
    """The Python reference solver of ``settings`` on ``problem``."""
    return PYTHON_SOLVERS[settings.kind](problem, callbacks=callbacks, **settings.solver_options())
