"""The plan's cost-to-go as a compiled terminal knot, for the native horizon solve.

The horizon ends with ``l(x) = Vx·d + ½ dᵀ Vxx d``, ``d = x ⊖ x*`` (see
:mod:`rh5opt.mpc.horizon`). To solve a window in one call of the runtime's C solver its
terminal must be a compiled knot structure like the others; it is one structure for the
whole run, the window's end entering only through parameters:

    l(x) = ½ ‖U d‖² + g·d,   UᵀU = Vxx⁺,   g = Vx,

two terms of the cost library: a :class:`~rh5opt.knots.TangentLinearResidual` with an
upper-triangular ``U`` under the quadratic activation, and a one-row one (``A = gᵀ``)
under the linear activation. ``Vxx⁺`` is ``Vxx`` with negative eigenvalues (round-off of
the backward pass) set to zero plus ``1e-12 · max(λ)`` so that the Cholesky factor
exists; where ``Vxx`` is positive definite this is the numpy :class:`CostToGo` to
round-off, derivatives included (both take the Gauss-Newton Hessian ``Jᵀ Vxx J`` through
the manifold difference's Jacobian ``J``).
"""

from __future__ import annotations

import numpy as np

from rh5opt.knots import Cost, KnotModel, Linear, Quadratic, TangentLinearResidual

QUADRATIC = "cost_to_go_quadratic"
LINEAR = "cost_to_go_linear"


def cost_to_go_structure(terminal: KnotModel) -> KnotModel:
    """The terminal structure of the cost-to-go, on the model (and dynamics) of the plan's
    terminal structure ``terminal``."""
    ndx = 2 * terminal.model.nv
    return KnotModel(terminal.model, terminal.dynamics,
                     [Cost(QUADRATIC, TangentLinearResidual(ndx, triangular=True), Quadratic(), 1.0),
                      Cost(LINEAR, TangentLinearResidual(1), Linear(), 1.0)],
                     dt=terminal.dt, kind="terminal")


def factor(Vxx: np.ndarray) -> np.ndarray:
    """Upper-triangular ``U`` with ``UᵀU = Vxx⁺`` (see the module docstring)."""
    V = 0.5 * (Vxx + Vxx.T)
    lam, Q = np.linalg.eigh(V)
    top = max(float(lam.max()), 1e-12)
    H = (Q * np.maximum(lam, 0.0)) @ Q.T + 1e-12 * top * np.eye(V.shape[0])
    return np.linalg.cholesky(H).T


def cost_to_go_parameters(structure: KnotModel, x_ref: np.ndarray, Vx: np.ndarray,
                          Vxx: np.ndarray) -> np.ndarray:
    """The parameter vector of :func:`cost_to_go_structure` for one window end."""
    U = factor(Vxx)
    upper = np.concatenate([U[i, i:] for i in range(U.shape[0])])
    return structure.parameter_vector({f"{QUADRATIC}.ref": x_ref, f"{QUADRATIC}.A": upper,
                                       f"{LINEAR}.ref": x_ref, f"{LINEAR}.A": np.asarray(Vx, dtype=float)})
