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
"""

from __future__ import annotations

import numpy as np

from time import perf_counter

from rh5opt.runtime.library import warn_once
from rh5opt.solvers.box_qp import DEFAULT_ALPHAS, BoxQPFailure, solve_box_qp
from rh5opt.solvers.ddp import DDP, NATIVE_TRIAL_HOOKS, BackwardFailure, IterationRecord, SolveResult


class FDDP(DDP):
    """Feasibility-driven DDP (Crocoddyl's ``SolverFDDP``); see the module docstring.

    Takes the settings of :class:`~rh5opt.solvers.ddp.DDP` plus ``th_acceptnegstep``
    (default 2, as Crocoddyl).
    """

    def __init__(self, problem, *, th_acceptnegstep: float = 2.0, **settings) -> None:
        super().__init__(problem, **settings)
        if th_acceptnegstep < 0.0:
            raise ValueError(f"th_acceptnegstep must be >= 0, got {th_acceptnegstep}")
        self.th_acceptnegstep = float(th_acceptnegstep)
        self._dg = self._dq = 0.0

    def _whole_solve_supported(self) -> bool:
        cls = type(self)
        if cls in (FDDP, BoxFDDP):
            return self.th_gaptol == 0.0
        warn_once(f"whole:{cls.__module__}.{cls.__qualname__}",
                  f"rh5opt: {cls.__name__} subclasses {cls.__mro__[1].__name__}; the native "
                  "whole solve reproduces only the stock FDDP and box-FDDP, so its iterations "
                  "run the Python loop over the native kernels, ~1.4-1.7x slower per solve "
                  "(W2, J2).",
                  stacklevel=5)
        return False

    def _native_settings_for_solve(self) -> dict:
        return {"th_stop": self.th_stop, "th_grad": self.th_grad,
                "th_acceptstep": self.th_acceptstep, "th_acceptnegstep": self.th_acceptnegstep,
                "th_stepdec": self.th_stepdec, "th_stepinc": self.th_stepinc,
                "reg_incfactor": self.reg_incfactor, "reg_decfactor": self.reg_decfactor,
                "reg_min": self.reg_min, "reg_max": self.reg_max, "alphas": self.alphas}

    def _native_solve(self, xs_init, us_init, max_iter, is_feasible, init_reg):
        from rh5opt.runtime.solver import NativeSolver

        t_start = perf_counter()
        xs, us = self._initial_guess(xs_init, us_init)
        if self._whole is None:
            bounded = getattr(self, "_bounded", None)
            self._whole = NativeSolver(self._whole_problem, self._native_settings_for_solve(),
                                       self.nus, bounded, self.u_lb, self.u_ub,
                                       log_capacity=max(int(max_iter), 100))
        reg = self.reg_min if init_reg is None else float(init_reg)
        out = self._whole.solve(xs, us, is_feasible=bool(is_feasible), max_iter=int(max_iter),
                                init_reg=reg, x0=self.x0)
        if out.status in ("assembly_failure", "function_failure"):
            where = "the terminal knot" if out.failed_knot == self.T else f"knot {out.failed_knot}"
            warn_once(f"whole-failure:{out.status}",
                      f"rh5opt: the native whole solve stopped with {out.status} at {where} "
                      "(a KKT matrix the C assembly cannot factor, or a compiled function "
                      "error); this solve is redone by the Python loop: the time of the C "
                      "attempt plus ~1.4-1.7x that of a C solve.")
            return None
        T = self.T
        self.xs = list(out.xs)
        self.us = self._whole.controls(out.us) if out.us.size else [np.zeros(0)] * T
        self.is_feasible = out.is_feasible
        self.cost, self.stop, self.gap_norm = out.cost, out.stop, out.gap_norm
        # The last backward pass, in place (the Python loop's buffers), as after a Python solve:
        # the feedback gains and value function an MPC reads (rh5opt.mpc).
        for mine, theirs in zip((self.Vx, self.Vxx, self.K, self.k), self._whole.policy()):
            for a, b in zip(mine, theirs):
                a[...] = b
        log = []
        for i, r in enumerate(out.log):
            record = IterationRecord(
                iteration=i, cost=r["cost"], stop=r["stop"], steplength=r["steplength"],
                accepted=bool(r["accepted"]), preg=r["preg"], dreg=r["dreg"],
                gap_norm=r["gap_norm"], d=(r["d0"], r["d1"]), dV=r["dV"],
                dV_expected=r["dV_expected"], is_feasible=bool(r["is_feasible"]),
                t_calc_diff=r["t_calc_diff"], t_backward=r["t_backward"],
                t_forward=r["t_forward"],
                n_backward=r["n_backward"], n_forward=r["n_forward"])
            log.append(record)
        if log:
            self.preg = self.dreg = log[-1].preg
            self.d = log[-1].d
            self.steplength = log[-1].steplength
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
            xs=[x.copy() for x in self.xs], us=[u.copy() for u in self.us], cost=out.cost,
            iterations=len(log), converged=out.status == "converged", status=out.status,
            stop=out.stop, gap_norm=out.gap_norm, is_feasible=out.is_feasible,
            message=messages.get(out.status, out.status), log=log,
            timings={"native_solve": total, "total": perf_counter() - t_start})

    def _prepare_expected_improvement(self) -> tuple[float, float]:
        """The trial-independent parts ``dg``, ``dq`` of the model (gap terms included)."""
        if self._native is not None:  # summed by the native backward pass
            self._dg, self._dq = self._native.d
            return self._dg, self._dq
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

    def _native_settings(self) -> dict:
        return {"gap_terms": True}

    def _expected_improvement(self) -> tuple[float, float]:
        """Add the trial-dependent gap term ``dv`` (zero once feasible)."""
        dv = 0.0
        if not self.is_feasible and self._trial_dxs is not None:  # from the native rollout
            dv = self._native.gap_model(self._trial_dxs)
        elif not self.is_feasible and self._native is not None:
            p, xs, xs_try = self.problem, self.xs, self.xs_try
            dv = self._native.gap_model([p.difference(a, b) for a, b in zip(xs_try, xs)])
        elif not self.is_feasible:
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

    def _native_keeps_gaps(self, alpha: float) -> bool:
        return not (self.is_feasible or alpha == 1.0)

    def _native_gap_dxs(self) -> bool:
        return not self.is_feasible

    def _shooting_state(self, t: int, xnext: np.ndarray, alpha: float) -> np.ndarray:
        if self.is_feasible or alpha == 1.0:
            return xnext
        return np.array(self.problem.integrate(xnext, self.fs[t] * (alpha - 1.0)), dtype=float)


class BoxFDDP(FDDP):
    """Box-constrained FDDP (Crocoddyl's ``SolverBoxFDDP``); see the module docstring.

    Bounds come from the problem's ``u_lb``/``u_ub``. Crocoddyl's default ``th_stop`` for
    this solver is 5e-5 (the gradient it measures is that of the clamped problem); the box
    QP settings are ``qp_max_iter`` (100), ``qp_th_acceptstep`` (0.1), ``qp_th_grad`` (1e-5)
    and ``qp_reg`` (0), as Crocoddyl's.
    """

    default_th_stop = 5e-5

    def __init__(
        self,
        problem,
        *,
        qp_max_iter: int = 100,
        qp_th_acceptstep: float = 0.1,
        qp_th_grad: float = 1e-5,
        qp_reg: float = 0.0,
        **settings,
    ) -> None:
        super().__init__(problem, **settings)
        if qp_max_iter < 1:
            raise ValueError(f"qp_max_iter must be >= 1, got {qp_max_iter}")
        self.qp_max_iter = int(qp_max_iter)
        self.qp_th_acceptstep = float(qp_th_acceptstep)
        self.qp_th_grad = float(qp_th_grad)
        self.qp_reg = float(qp_reg)
        # Crocoddyl counts a knot as bounded if some bound on each side is finite.
        self._bounded = [
            lb is not None and ub is not None and bool(np.isfinite(lb).any())
            and bool(np.isfinite(ub).any())
            for lb, ub in zip(self.u_lb, self.u_ub)
        ]
        if self._native is not None:
            self._native.set_bounds(self._bounded, self.u_lb, self.u_ub)
        if self._rollout is not None:
            self._rollout.set_bounds(self._bounded, self.u_lb, self.u_ub)

    def _native_settings_for_solve(self) -> dict:
        return {**super()._native_settings_for_solve(), "qp_max_iter": self.qp_max_iter,
                "qp_th_acceptstep": self.qp_th_acceptstep, "qp_th_grad": self.qp_th_grad,
                "qp_reg": self.qp_reg, "qp_alphas": DEFAULT_ALPHAS}

    def _native_settings(self) -> dict:
        return {"gap_terms": True, "box": {
            "max_iter": self.qp_max_iter, "th_acceptstep": self.qp_th_acceptstep,
            "th_grad": self.qp_th_grad, "reg": self.qp_reg, "alphas": DEFAULT_ALPHAS}}

    def _compute_gains(self, t: int) -> None:
        if not self._bounded[t] or not self.is_feasible:
            super()._compute_gains(t)
            return
        Quu, Qu, Qxu, us = self.Quu[t], self.Qu[t], self.Qxu[t], self.us[t]
        try:
            # Warm start with the previous k (= -du of the previous QP), exactly as Crocoddyl.
            sol = solve_box_qp(
                Quu, Qu, self.u_lb[t] - us, self.u_ub[t] - us, self.k[t],
                max_iter=self.qp_max_iter, th_acceptstep=self.qp_th_acceptstep,
                th_grad=self.qp_th_grad, reg=self.qp_reg,
            )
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

    def _native_clips(self) -> bool:
        return True

    def _trial_control(self, t: int, u: np.ndarray) -> np.ndarray:
        if self._bounded[t]:
            return np.minimum(np.maximum(u, self.u_lb[t]), self.u_ub[t])
        return u


NATIVE_TRIAL_HOOKS["_shooting_state"].add(FDDP._shooting_state)
NATIVE_TRIAL_HOOKS["_trial_control"].add(BoxFDDP._trial_control)
