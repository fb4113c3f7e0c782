"""What a solver needs to know about an optimal-control problem: a chain of knots.

The solvers in this package know nothing of robots. They see ``T`` running knots and one
terminal knot. Running knot ``k`` maps a state ``x_k`` (a point of a manifold of dimension
``nx``, with tangent dimension ``ndx``) and a control ``u_k`` (``nus[k]`` numbers, possibly
zero, e.g. at an impulse) to the next state ``x_{k+1} = f_k(x_k, u_k)`` and a cost
``l_k(x_k, u_k)``; the terminal knot has only a cost ``l_T(x_T)``.

Anything with the attributes and methods of :class:`KnotProblem` can be solved. rh5opt's
compiled knots implement it, and :mod:`rh5opt.solvers.crocoddyl_adapter` wraps a
``crocoddyl.ShootingProblem`` in it.

Containers are plain Python lists of numpy arrays, one entry per knot, so that knots may
have different control sizes. Derivatives are stored *stacked* over ``z = (dx, u)``: the
dynamics Jacobian ``Fz = [Fx | Fu]`` and the cost gradient and Hessian ``Lz = [Lx; Lu]``,
``Lzz = [[Lxx, Lxu], [Lux, Luu]]``. That is what a code generator produces naturally
(derivatives with respect to one stacked variable) and it lets the backward pass build the
whole Q-function of a knot in two matrix products. :meth:`KnotDerivatives.from_blocks`
builds the container from separate blocks, and the ``Fx``/``Fu``/... accessors give the
blocks back as views.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class KnotProblem(Protocol):
    """A chain of ``T`` running knots and a terminal knot, seen by the solvers.

    Attributes:
        x0: initial state, shape ``(nx,)``.
        T: number of running knots.
        nx: size of a state vector (a point of the state manifold).
        ndx: size of a state tangent vector.
        nus: control size of each running knot (``len(nus) == T``; 0 allowed).
        u_lb, u_ub: per-knot control bounds, or ``None`` for a problem without bounds.
            Either a list of ``T`` entries, each an array of shape ``(nus[k],)`` (entries
            may be ``+-inf``) or ``None`` for an unbounded knot.

    Ownership rules: the solver copies the arrays it keeps from :meth:`calc_knot`,
    :meth:`integrate` and :meth:`difference`, so these may return views of reused buffers. Arrays returned by :meth:`calc_diff_all` must stay valid
    (not be overwritten, including by :meth:`calc_knot`) until the next call of
    :meth:`calc_diff_all`.
    """

    x0: np.ndarray
    T: int
    nx: int
    ndx: int
    nus: Sequence[int]
    u_lb: Sequence[np.ndarray | None] | None
    u_ub: Sequence[np.ndarray | None] | None

    def integrate(self, x: np.ndarray, dx: np.ndarray) -> np.ndarray:
        """Return ``x ⊕ dx``: the state reached from ``x`` along tangent vector ``dx``."""
        ...

    def difference(self, x0: np.ndarray, x1: np.ndarray) -> np.ndarray:
        """Return ``x1 ⊖ x0``: the tangent vector at ``x0`` that leads to ``x1``."""
        ...

    def calc_knot(
        self, k: int, x: np.ndarray, u: np.ndarray | None
    ) -> tuple[np.ndarray | None, float]:
        """Evaluate one knot: ``(x_next, cost)``; for ``k == T`` (terminal) ``(None, cost)``.

        Used by the sequential rollout of the forward pass (line search).
        """
        ...

    def calc_all(
        self, xs: Sequence[np.ndarray], us: Sequence[np.ndarray]
    ) -> tuple[list[np.ndarray], np.ndarray]:
        """Evaluate all knots at once: ``(xnexts, costs)``.

        ``xnexts`` has ``T`` entries (``f_k(x_k, u_k)``), ``costs`` has shape ``(T + 1,)``
        (running costs, then the terminal cost).
        """
        ...

    def calc_diff_all(
        self, xs: Sequence[np.ndarray], us: Sequence[np.ndarray]
    ) -> KnotDerivatives:
        """Evaluate values and derivatives of all knots at once (one batched call)."""
        ...


@dataclass
class KnotDerivatives:
    """Values and first/second derivatives of every knot at one trajectory ``(xs, us)``.

    With ``nz_k = ndx + nus[k]``:

    - ``xnext[k]``: ``f_k(x_k, u_k)``, shape ``(nx,)``, ``k < T``.
    - ``cost``: shape ``(T + 1,)``, running costs then the terminal cost.
    - ``Fz[k]``: ``[Fx | Fu]``, shape ``(ndx, nz_k)``, ``k < T``; derivative of
      ``f_k(x_k ⊕ dx, u) ⊖ f_k(x_k, u_k)`` with respect to ``(dx, u)``.
    - ``Lz[k]``: ``[Lx; Lu]``, shape ``(nz_k,)``; ``Lz[T]`` is the terminal ``Lx``,
      shape ``(ndx,)``.
    - ``Lzz[k]``: ``[[Lxx, Lxu], [Lux, Luu]]``, shape ``(nz_k, nz_k)``; ``Lzz[T]`` is the
      terminal ``Lxx``, shape ``(ndx, ndx)``.
    """

    xnext: list[np.ndarray]
    cost: np.ndarray
    Fz: list[np.ndarray]
    Lz: list[np.ndarray]
    Lzz: list[np.ndarray]

    @classmethod
    def empty(cls, T: int) -> KnotDerivatives:
        """A container for ``T`` running knots and the terminal one, every entry None (cost
        zero), to be filled knot by knot."""
        return cls(xnext=[None] * T, cost=np.zeros(T + 1), Fz=[None] * T, Lz=[None] * (T + 1),
                   Lzz=[None] * (T + 1))

    @classmethod
    def from_blocks(
        cls,
        *,
        xnext: Sequence[np.ndarray],
        cost: Sequence[float],
        Fx: Sequence[np.ndarray],
        Fu: Sequence[np.ndarray],
        Lx: Sequence[np.ndarray],
        Lu: Sequence[np.ndarray],
        Lxx: Sequence[np.ndarray],
        Lxu: Sequence[np.ndarray],
        Luu: Sequence[np.ndarray],
    ) -> KnotDerivatives:
        """Stack separate blocks; ``Lx`` and ``Lxx`` have ``T + 1`` entries (terminal last)."""
        T = len(Fx)
        if not (len(Fu) == len(Lu) == len(Lxu) == len(Luu) == len(xnext) == T):
            raise ValueError(f"running-knot blocks must all have {T} entries (len(Fx))")
        if not (len(Lx) == len(Lxx) == len(cost) == T + 1):
            raise ValueError(f"Lx, Lxx and cost must have T + 1 = {T + 1} entries")
        Fz = [np.hstack([Fx[k], np.reshape(Fu[k], (Fx[k].shape[0], -1))]) for k in range(T)]
        Lz = [np.concatenate([Lx[k], np.ravel(Lu[k])]) for k in range(T)]
        Lz.append(np.array(Lx[T], dtype=float))
        Lzz = []
        for k in range(T):
            nu = np.size(Lu[k])
            Lxu_k = np.reshape(Lxu[k], (Lxx[k].shape[0], nu))
            Luu_k = np.reshape(Luu[k], (nu, nu))
            Lzz.append(np.block([[Lxx[k], Lxu_k], [Lxu_k.T, Luu_k]]))
        Lzz.append(np.array(Lxx[T], dtype=float))
        return cls(
            xnext=[np.asarray(x, dtype=float) for x in xnext],
            cost=np.asarray(cost, dtype=float),
            Fz=Fz,
            Lz=Lz,
            Lzz=Lzz,
        )

    @property
    def T(self) -> int:
        return len(self.Fz)

    def _ndx(self) -> int:
        return self.Lzz[-1].shape[0]

    @property
    def Fx(self) -> list[np.ndarray]:
        return [F[:, : self._ndx()] for F in self.Fz]

    @property
    def Fu(self) -> list[np.ndarray]:
        return [F[:, self._ndx() :] for F in self.Fz]

    @property
    def Lx(self) -> list[np.ndarray]:
        """``T + 1`` entries, terminal last."""
        return [L[: self._ndx()] for L in self.Lz]

    @property
    def Lu(self) -> list[np.ndarray]:
        return [L[self._ndx() :] for L in self.Lz[:-1]]

    @property
    def Lxx(self) -> list[np.ndarray]:
        """``T + 1`` entries, terminal last."""
        n = self._ndx()
        return [L[:n, :n] for L in self.Lzz]

    @property
    def Lxu(self) -> list[np.ndarray]:
        n = self._ndx()
        return [L[:n, n:] for L in self.Lzz[:-1]]

    @property
    def Luu(self) -> list[np.ndarray]:
        n = self._ndx()
        return [L[n:, n:] for L in self.Lzz[:-1]]

    def first_non_finite(self) -> str | None:
        """Describe the first knot/field holding NaN or inf, or ``None`` if all are finite."""
        T = self.T
        for k in range(T + 1):
            fields = [("cost", self.cost[k : k + 1]), ("Lz", self.Lz[k]), ("Lzz", self.Lzz[k])]
            if k < T:
                fields = [("xnext", self.xnext[k]), ("Fz", self.Fz[k])] + fields
            for name, value in fields:
                if not np.isfinite(value).all():
                    where = "terminal knot" if k == T else f"knot {k}"
                    return f"non-finite {name} at {where} (of {T} running knots)"
        return None


def check_problem(problem: KnotProblem) -> None:
    """Raise ValueError if the sizes a problem declares do not fit together."""
    missing = [
        name
        for name in ("x0", "T", "nx", "ndx", "nus", "u_lb", "u_ub", "integrate", "difference",
                     "calc_knot", "calc_all", "calc_diff_all")
        if not hasattr(problem, name)
    ]
    if missing:
        raise ValueError(f"problem {type(problem).__name__} lacks {', '.join(missing)} "
                         "(see rh5opt.solvers.problem.KnotProblem)")
    T = int(problem.T)
    if T < 1:
        raise ValueError(f"problem has T = {T} running knots; at least 1 is needed")
    if np.shape(problem.x0) != (problem.nx,):
        raise ValueError(f"x0 has shape {np.shape(problem.x0)}, expected ({problem.nx},)")
    if len(problem.nus) != T:
        raise ValueError(f"len(nus) = {len(problem.nus)} but T = {T}")
    for name in ("u_lb", "u_ub"):
        bounds = getattr(problem, name)
        if bounds is None:
            continue
        if len(bounds) != T:
            raise ValueError(f"len({name}) = {len(bounds)} but T = {T}")
        for k, b in enumerate(bounds):
            if b is not None and np.shape(b) != (problem.nus[k],):
                raise ValueError(
                    f"{name}[{k}] has shape {np.shape(b)}, expected ({problem.nus[k]},)"
                )
    if problem.u_lb is not None and problem.u_ub is not None:
        for k, (lb, ub) in enumerate(zip(problem.u_lb, problem.u_ub)):
            if lb is not None and ub is not None and np.any(np.asarray(lb) > np.asarray(ub)):
                bad = int(np.argmax(np.asarray(lb) > np.asarray(ub)))
                raise ValueError(
                    f"u_lb[{k}][{bad}] = {lb[bad]} exceeds u_ub[{k}][{bad}] = {ub[bad]}"
                )


def bounded_knots(u_lb: Sequence[np.ndarray | None] | None,
                  u_ub: Sequence[np.ndarray | None] | None, T: int) -> list[bool]:
    """Which running knots box-FDDP treats as bounded: the one rule of rh5opt (Python and
    C solvers, the MPC window, the exported program), Crocoddyl's: a knot is bounded if
    it has bounds on both sides and some entry of each is finite. A knot without controls
    is never bounded."""
    if u_lb is None or u_ub is None:
        return [False] * T
    return [lb is not None and ub is not None and bool(np.isfinite(lb).any())
            and bool(np.isfinite(ub).any()) for lb, ub in zip(u_lb, u_ub)]
