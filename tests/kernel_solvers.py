"""The runtime's C kernels run inside the reference solvers' loop: the harness that checks
them pass by pass and trial by trial against the numpy passes.

``kernel_solver(cls)`` is ``cls`` (DDP, FDDP or BoxFDDP of rh5opt.solvers, numpy
throughout) with its backward pass done by the C kernel (:class:`NativeBackwardPass`:
value function, gains, the expected-improvement sums, FDDP's gap model) and, if the
problem offers it (``native_rollout()``: rh5opt's compiled problems), its line-search
trial done by the C rollout (:class:`NativeRollout`). Everything else (calc_diff, the
acceptance rule, the regularization schedule) is the reference's own code, so a
difference is the kernel's. The package's solvers do not have these modes: the C solve
is :class:`rh5opt.solvers.NativeFDDP` (the same kernels inside one C call); the modes live
here, in the test harness, as the oracle's instrument.
"""

from __future__ import annotations

import numpy as np

from rh5opt.runtime.arrays import pack_bounds
from rh5opt.runtime.backward import NativeBackwardPass
from rh5opt.solvers import FDDP, BoxFDDP
from rh5opt.solvers.box_qp import BoxQPSettings
from rh5opt.solvers.ddp import BackwardFailure, _ForwardFailure

_CACHE: dict[type, type] = {}


def kernel_solver(cls: type) -> type:
    """``cls`` whose passes run on the C kernels (see the module docstring)."""
    if cls in _CACHE:
        return _CACHE[cls]
    fddp = issubclass(cls, FDDP)
    box = issubclass(cls, BoxFDDP)

    class Kernel(cls):
        def __init__(self, problem, *, library=None, rollout: bool = True, **settings):
            super().__init__(problem, **settings)
            self.use_library(library)
            offer = getattr(problem, "native_rollout", None)
            self.rollout = offer() if rollout and callable(offer) else None
            if self.rollout is not None and box:
                self.rollout.set_bounds(pack_bounds(self.nus, self._bounded, self.u_lb, self.u_ub))
            self.trial_dxs = None

        def use_library(self, library) -> None:
            """Run the backward pass on ``library`` (a build of the runtime; None: the
            loaded one). V and the gains become views of the kernel's stacked arrays."""
            self.kernel = NativeBackwardPass(self.T, self.ndx, self.nus,
                                             [w.Q for w in self._work], [w.q for w in self._work],
                                             library=library)
            if box:
                self.kernel.set_bounds(pack_bounds(self.nus, self._bounded, self.u_lb, self.u_ub))
            self.Vx, self.Vxx = self.kernel.Vx, self.kernel.Vxx
            self._Vxx_diag = [V.reshape(-1)[:: self.ndx + 1] for V in self.Vxx]
            self.k, self.K, self.Quuk = self.kernel.k, self.kernel.K, self.kernel.Quuk

        def kernel_settings(self) -> dict:
            if not box:
                return {"gap_terms": fddp}
            return {"gap_terms": True, "box": dict(vars(BoxQPSettings(
                max_iter=self.qp_max_iter, th_acceptstep=self.qp_th_acceptstep,
                th_grad=self.qp_th_grad, reg=self.qp_reg)))}

        def backward_pass(self) -> None:
            if not self.kernel.run(self.derivs, self.fs, self.us, self.preg,
                                   not self.is_feasible, **self.kernel_settings()):
                raise BackwardFailure(self.kernel.failure_message)

        def _prepare_expected_improvement(self):
            if fddp:
                self._dg, self._dq = self.kernel.d
                return self._dg, self._dq
            self.d = self.kernel.d
            return self.d

        def _expected_improvement(self):
            if not fddp:
                return self.d
            dv = 0.0
            if not self.is_feasible:
                if self.trial_dxs is not None:  # from the C rollout
                    dv = self.kernel.gap_model(self.trial_dxs)
                else:
                    p = self.problem
                    dv = self.kernel.gap_model([p.difference(a, b)
                                                for a, b in zip(self.xs_try, self.xs)])
            self.d = (self._dg + dv, self._dq - 2.0 * dv)
            return self.d

        def _forward_pass(self, alpha: float) -> float:
            if self.rollout is None:
                self.trial_dxs = None
                return super()._forward_pass(alpha)
            nb = self.kernel
            keep_gaps = fddp and not (self.is_feasible or alpha == 1.0)
            gap_dxs = fddp and not self.is_feasible
            r = self.rollout.run(self.xs, self.us, nb.packed_k, nb.packed_K, nb.packed_gaps,
                                 alpha, keep_gaps=keep_gaps, clip=box, gap_dxs=gap_dxs)
            self.trial_dxs = self.rollout.dxs if gap_dxs and r.ok else None
            if not r.ok:
                raise _ForwardFailure(r.message)
            self.xs_try = self.rollout.states()
            self.us_try = self.rollout.controls()
            return r.cost

    Kernel.__name__ = Kernel.__qualname__ = f"Kernel{cls.__name__}"
    _CACHE[cls] = Kernel
    return Kernel


def linearized(solver, xs, us, *, feasible: bool, preg: float):
    """``solver`` at the trajectory ``(xs, us)`` after ``calc_diff`` (ready for a pass)."""
    solver.xs, solver.us = [np.array(x) for x in xs], [np.array(u) for u in us]
    solver.is_feasible = feasible
    solver.preg = solver.dreg = preg
    assert solver.calc_diff() is None
    return solver
