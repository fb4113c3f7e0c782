"""Present a ``crocoddyl.ShootingProblem`` as a :class:`~rh5opt.solvers.problem.KnotProblem`.

With it any Crocoddyl problem can be solved by rh5opt's solvers, which is how they are
checked against Crocoddyl's own solvers iterate by iterate. Crocoddyl is imported lazily:
only code that builds an adapter needs it.

The batched calls go through the shooting problem's own ``calc``/``calcDiff`` (one C++
call over all knots) and its datas; the sequential rollout (:meth:`calc_knot`) uses a
separate set of datas so that it never disturbs derivatives handed out earlier. Crocoddyl
models compute their derivatives from quantities cached by ``calc``, so
:meth:`calc_diff_all` always calls ``calc`` first.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from rh5opt.solvers.problem import KnotDerivatives


class CrocoddylProblem:
    """A ``crocoddyl.ShootingProblem`` seen through the knot protocol.

    Control bounds are taken from each running model's ``u_lb``/``u_ub`` when the model
    ``has_control_limits`` (Crocoddyl's rule: some finite bound on each side), else ``None``.
    All knots must share one state manifold (that of the first running model), as in
    Crocoddyl's shooting problems.

    ``nthreads``, if given, sets the shooting problem's OpenMP thread count. On a busy
    machine Crocoddyl's parallel loops can be tens of times slower than one thread (we saw
    15 ms instead of 0.6 ms for calc + calcDiff of a 50-knot arm problem on 2 loaded cores).
    """

    def __init__(self, shooting_problem, nthreads: int | None = None) -> None:
        if nthreads is not None:
            if nthreads < 1:
                raise ValueError(f"nthreads must be >= 1, got {nthreads}")
            shooting_problem.nthreads = int(nthreads)
        self.shooting_problem = shooting_problem
        self.running_models = list(shooting_problem.runningModels)
        self.terminal_model = shooting_problem.terminalModel
        self.state = self.running_models[0].state
        self.x0 = np.array(shooting_problem.x0, dtype=float)
        self.T = int(shooting_problem.T)
        self.nx = int(shooting_problem.nx)
        self.ndx = int(shooting_problem.ndx)
        self.nus = [int(m.nu) for m in self.running_models]
        self.u_lb = [np.array(m.u_lb, dtype=float) if m.has_control_limits else None
                     for m in self.running_models]
        self.u_ub = [np.array(m.u_ub, dtype=float) if m.has_control_limits else None
                     for m in self.running_models]
        if all(b is None for b in self.u_lb):
            self.u_lb = self.u_ub = None
        self._rollout_datas = [m.createData() for m in self.running_models]
        self._rollout_terminal_data = self.terminal_model.createData()

    # ---- manifold
    def integrate(self, x: np.ndarray, dx: np.ndarray) -> np.ndarray:
        return self.state.integrate(x, dx)

    def difference(self, x0: np.ndarray, x1: np.ndarray) -> np.ndarray:
        return self.state.diff(x0, x1)

    # ---- values
    def calc_knot(self, k: int, x: np.ndarray, u: np.ndarray | None):
        if k == self.T:
            data = self._rollout_terminal_data
            self.terminal_model.calc(data, x)
            return None, float(data.cost)
        model, data = self.running_models[k], self._rollout_datas[k]
        if self.nus[k]:
            model.calc(data, x, u)
        else:
            model.calc(data, x)
        return data.xnext, data.cost  # a view into the data: the solver copies it

    def calc_all(self, xs: Sequence[np.ndarray], us: Sequence[np.ndarray]):
        sp = self.shooting_problem
        sp.calc(list(xs), list(us))
        datas = sp.runningDatas
        xnexts = [np.array(d.xnext) for d in datas]
        costs = np.array([d.cost for d in datas] + [sp.terminalData.cost])
        return xnexts, costs

    def calc_diff_all(self, xs: Sequence[np.ndarray], us: Sequence[np.ndarray]) -> KnotDerivatives:
        sp = self.shooting_problem
        xs, us = list(xs), list(us)
        sp.calc(xs, us)
        sp.calcDiff(xs, us)
        ndx = self.ndx
        Fz, Lz, Lzz, xnext, cost = [], [], [], [], []
        for d, nu in zip(sp.runningDatas, self.nus):
            F = np.empty((ndx, ndx + nu))
            F[:, :ndx] = d.Fx
            F[:, ndx:] = d.Fu
            g = np.empty(ndx + nu)
            g[:ndx] = d.Lx
            g[ndx:] = d.Lu
            H = np.empty((ndx + nu, ndx + nu))
            H[:ndx, :ndx] = d.Lxx
            Lxu = d.Lxu
            H[:ndx, ndx:] = Lxu
            H[ndx:, :ndx] = Lxu.T
            H[ndx:, ndx:] = d.Luu
            Fz.append(F)
            Lz.append(g)
            Lzz.append(H)
            xnext.append(np.array(d.xnext))
            cost.append(d.cost)
        dT = sp.terminalData
        Lz.append(np.array(dT.Lx))
        Lzz.append(np.array(dT.Lxx))
        cost.append(dT.cost)
        return KnotDerivatives(xnext=xnext, cost=np.array(cost), Fz=Fz, Lz=Lz, Lzz=Lzz)
