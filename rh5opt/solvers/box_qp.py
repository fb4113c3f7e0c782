"""Box-constrained QP by projected Newton steps: min 0.5 x'Hx + q'x  s.t.  lb <= x <= ub.

This is the per-knot QP of box-FDDP (Tassa, Mansard, Todorov 2014, "Control-limited
differential dynamic programming"), following Crocoddyl 3.2's ``BoxQP`` step for step so
that the solver's iterates match Crocoddyl's:

1. ``x`` starts at the warm start clipped into the box.
2. Each iteration splits the variables: *clamped* ones sit on a bound with the gradient
   pushing outwards, the others are *free*.
3. A Newton step on the free variables (with the clamped ones fixed) is followed by a
   projected backtracking line search (``alphas`` 1, 1/2, ..., 2^-9).
4. It stops when the free part of the gradient (evaluated before the step) is small.

When the warm start and the unconstrained minimizer both lie strictly inside the box, these
iterations end at that minimizer; :func:`solve_box_qp` then returns it directly.

The solver uses the Cholesky factor of the free block ``Hff`` from the last iteration to
build the feedback gains (``K_free = Hff^-1 Qux_free``, ``K_clamped = 0``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from rh5opt.solvers.lapack import dpotrf, dpotrs

#: Backtracking step lengths, as in Crocoddyl: 1, 1/2, ..., 1/512.
DEFAULT_ALPHAS = tuple(0.5**n for n in range(10))


class BoxQPFailure(ArithmeticError):
    """The free block of the Hessian is not positive definite."""


@dataclass
class BoxQPSolution:
    """Result of :func:`solve_box_qp`.

    Attributes:
        x: the (approximate) minimizer, inside the box.
        free: indices of the free variables at the last iteration.
        clamped: indices of the clamped variables at the last iteration.
        chol_free: lower Cholesky factor of ``H[free][:, free] + reg I`` (LAPACK layout,
            upper triangle zeroed), for solves with the free block.
        iterations: number of projected-Newton iterations done.
    """

    x: np.ndarray
    free: np.ndarray
    clamped: np.ndarray
    chol_free: np.ndarray
    iterations: int

    def solve_free(self, rhs: np.ndarray) -> np.ndarray:
        """Return ``Hff^-1 rhs`` for ``rhs`` with ``len(free)`` rows."""
        if self.free.size == 0:
            return np.zeros_like(rhs)
        sol, info = dpotrs(self.chol_free, rhs, lower=1)
        if info != 0:
            raise BoxQPFailure(f"dpotrs failed with info={info}")
        return sol


@dataclass(frozen=True)
class BoxQPSettings:
    """The box QP's settings, Crocoddyl's defaults (box-FDDP's ``qp_*`` settings are these)."""

    max_iter: int = 100
    th_acceptstep: float = 0.1
    th_grad: float = 1e-5
    reg: float = 0.0
    alphas: tuple[float, ...] = DEFAULT_ALPHAS


def solve_box_qp(H: np.ndarray, q: np.ndarray, lb: np.ndarray, ub: np.ndarray,
                 x_init: np.ndarray, **settings) -> BoxQPSolution:
    """Minimize ``0.5 x'Hx + q'x`` over ``lb <= x <= ub`` (see the module docstring).

    ``settings``: the fields of :class:`BoxQPSettings` (``max_iter``, ``th_acceptstep``,
    ``th_grad``, ``reg``, ``alphas``).

    Raises:
        BoxQPFailure: if a free block of ``H`` is not positive definite.
    """
    s = BoxQPSettings(**settings)
    max_iter, th_acceptstep, th_grad, reg, alphas = (s.max_iter, s.th_acceptstep, s.th_grad,
                                                     s.reg, s.alphas)
    n = q.shape[0]
    all_idx = np.arange(n)
    no_idx = all_idx[:0]
    x = np.minimum(np.maximum(x_init, lb), ub)
    if reg == 0.0 and bool(np.all((lb < x) & (x < ub))):
        interior = _interior_minimizer(H, q, lb, ub)
        if interior is not None:
            x_star, chol = interior
            return BoxQPSolution(x=x_star, free=all_idx, clamped=no_idx, chol_free=chol,
                                 iterations=1)
    Hx = np.dot(H, x)
    for it in range(1, max_iter + 1):
        grad = q + Hx
        is_clamped = ((x == lb) & (grad > 0.0)) | ((x == ub) & (grad < 0.0))
        if is_clamped.any():
            free, clamped = np.flatnonzero(~is_clamped), np.flatnonzero(is_clamped)
            Hff = H[free][:, free]
        else:
            free, clamped, Hff = all_idx, no_idx, H
        if reg != 0.0:  # Crocoddyl regularizes the Newton system, not the objective
            Hff = Hff + reg * np.eye(free.size)
            grad = grad + reg * x
        # Gradient of the free variables, zero on the clamped ones: in the dot products
        # below the clamped entries then contribute exact zeros, since they do not move.
        g_free = np.where(is_clamped, 0.0, grad)
        step = np.zeros(n)
        if free.size:
            chol, info = dpotrf(Hff, lower=1, clean=1)
            if info != 0:
                raise BoxQPFailure(f"free block of the QP Hessian not positive definite "
                                   f"(dpotrf info={info})")
            step[free] = dpotrs(chol, -g_free[free], lower=1)[0]
        else:
            chol = np.zeros((0, 0))

        # Projected backtracking. Crocoddyl's acceptance test compares the decrease with
        # th_acceptstep * g_free . (x_new - x); we keep that exact test.
        f_old = 0.5 * x.dot(Hx) + q.dot(x)
        for alpha in alphas:
            x_new = np.minimum(np.maximum(x + alpha * step, lb), ub)
            Hx_new = np.dot(H, x_new)
            f_new = 0.5 * x_new.dot(Hx_new) + q.dot(x_new)
            if f_old - f_new > th_acceptstep * g_free.dot(x_new - x):
                x, Hx = x_new, Hx_new
                break

        if np.abs(g_free).max(initial=0.0) <= th_grad:
            break
    return BoxQPSolution(x=x, free=free, clamped=clamped, chol_free=chol, iterations=it)


def _interior_minimizer(H, q, lb, ub) -> tuple[np.ndarray, np.ndarray] | None:
    """The unconstrained minimizer ``-H^-1 q`` and the factor of ``H``, if strictly inside.

    From a start strictly inside the box nothing is clamped, so the first projected-Newton
    step goes straight to ``-H^-1 q``; if that point is strictly inside too, the step is
    accepted with length 1 and the next iteration, finding a zero gradient, stops there.
    Returning it directly gives the same answer (up to rounding) for a fraction of the work
    — the common case of a knot whose bounds are not active.
    """
    chol, info = dpotrf(H, lower=1, clean=1)
    if info != 0:
        return None  # let the iterations report the failure
    x_star, _ = dpotrs(chol, -q, lower=1)
    if bool(np.all((lb < x_star) & (x_star < ub))):
        return x_star, chol
    return None


def solve_box_qp_native(H: np.ndarray, q: np.ndarray, lb: np.ndarray, ub: np.ndarray,
                        x_init: np.ndarray, *, library=None, **settings) -> BoxQPSolution:
    """:func:`solve_box_qp` computed by the C runtime's kernel of box-FDDP (``rh5_box_qp``).

    Same arguments and result (the factor ``chol_free`` is lower with a zero upper
    triangle, as LAPACK's with ``clean=1``). Raises BoxQPFailure like the Python version.
    It is the code the native backward pass runs at each bounded knot, exposed so that it
    can be checked against the Python version directly.
    """
    import ctypes

    from rh5opt.runtime.arrays import address as _address
    from rh5opt.runtime.library import load_library

    s = BoxQPSettings(**settings)
    max_iter, th_acceptstep, th_grad, reg, alphas = (s.max_iter, s.th_acceptstep, s.th_grad,
                                                     s.reg, s.alphas)
    lib = (library if library is not None else load_library()).kernels
    H = np.ascontiguousarray(H, dtype=np.float64)
    n = H.shape[0]
    if H.shape != (n, n):
        raise ValueError(f"H must be square, got shape {H.shape}")
    vectors = []
    for name, v in (("q", q), ("lb", lb), ("ub", ub), ("x_init", x_init)):
        v = np.ascontiguousarray(v, dtype=np.float64)
        if v.shape != (n,):
            raise ValueError(f"{name} has shape {v.shape}, expected ({n},)")
        vectors.append(v)
    q, lb, ub, x_init = vectors
    alphas = np.ascontiguousarray(alphas, dtype=np.float64)
    x = np.zeros(n)
    clamped = np.zeros(n, dtype=np.intc)
    free_idx = np.zeros(n, dtype=np.intc)
    L = np.zeros(max(n * n, 1))
    nfree, iterations = ctypes.c_int(), ctypes.c_int()
    work = np.zeros(8 * max(n, 1))
    status = lib.rh5_box_qp(
        n, _address(H), _address(q), _address(lb), _address(ub), _address(x_init),
        int(max_iter), float(th_acceptstep), float(th_grad), float(reg),
        _address(alphas), len(alphas), _address(x), _address(clamped), _address(free_idx),
        ctypes.byref(nfree), _address(L), ctypes.byref(iterations), _address(work),
    )
    if status != 0:
        raise BoxQPFailure("free block of the QP Hessian not positive definite")
    nf = nfree.value
    chol = np.tril(L[: nf * nf].reshape(nf, nf))
    return BoxQPSolution(
        x=x, free=free_idx[:nf].astype(np.intp), clamped=np.flatnonzero(clamped).astype(np.intp),
        chol_free=chol, iterations=iterations.value,
    )
