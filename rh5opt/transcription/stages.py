"""One knot structure as a stage of a multiple-shooting NLP: variables, constraints, costs.

A stage is one knot ``k`` with its own decision variables

    z_k = (δx_k, u_k, d_k),   d_k = (a_k, λ_k)

(terminal knot: ``z = δx``), where the state is written in a chart around a fixed reference
``x̄_k``: ``x_k = x̄_k ⊞ δx_k`` (:mod:`.chart`: the free-flyer's orientation as ``quat̄ ⊗
exp(δθ)``, its position as ``p̄ + R̄ δp``, a sum for the joints and velocities). The chart is
exact (not a first-order approximation), smooth, of the manifold's dimension ``2 nv`` and
needs no unit-norm constraint; it covers every base rotation of less than π from the
reference, far more than any motion of the spec turns the base. (Keeping the quaternion as
four variables would add a unit-norm equality per knot and make the defects four equations
for three degrees of freedom.) :mod:`.chart` says why it is not Pinocchio's ``integrate``.

The stage's constraints are

* ``dynamics(x_k, u_k, p_k, d_k) = 0`` (``nd`` rows): inverse dynamics with the contact
  forces, and the contact constraint (see :mod:`rh5opt.knots.dynamics`);
* the defect in the chart of the next knot, ``(next_state(x_k, u_k, p_k, d_k) ⊟ x̄_{k+1})
  − δx_{k+1} = 0`` (``2 nv`` rows). Since ``⊞``/``⊟`` are inverse maps, it holds exactly
  when ``next_state = x_{k+1}``, i.e. ``next_state ⊖ x_{k+1} = 0``; written this way it is linear in ``δx_{k+1}``, so
  that variable enters only as the constant ``−I`` added by :mod:`.layout` and the stage
  functions (hence their Hessian blocks) involve ``z_k`` alone;
* in hard mode, ``lb ≤ r ≤ ub`` for every row with a finite bound of every cost term
  that has a :class:`~rh5opt.knots.costs.QuadraticBarrier` activation (and a positive
  weight): friction cone with unilaterality, CoP, joint position and velocity limits. Those
  terms are then left out of the objective.

The stage's objective is the knot's cost ``scale · Σ wᵢ aᵢ(rᵢ)`` (``scale`` = dt on running
knots), exactly the cost FDDP minimizes. Its Lagrangian Hessian is either exact (CasADi's
AD of ``σ f + λᵀ g``) or Gauss-Newton: ``σ · scale · Σ wᵢ Jᵢᵀ diag(aᵢ''(rᵢ)) Jᵢ`` from the
residual Jacobians ``Jᵢ = ∂rᵢ/∂z`` (what Crocoddyl and :mod:`rh5opt.knots` use for
``Lzz``), without the constraints' curvature.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from rh5opt.knots import KnotModel, QuadraticBarrier
from rh5opt.knots.free_dt import TIME_STEP
from rh5opt.transcription.chart import local, retract

HESSIANS = ("gauss-newton", "exact")


@dataclass
class InequalityRows:
    """The rows of one barrier cost term that become ``lb ≤ r ≤ ub`` in hard mode."""

    name: str            # the cost term's name, e.g. "friction_left"
    rows: np.ndarray     # indices into the residual
    lb: np.ndarray
    ub: np.ndarray


@dataclass
class Stage:
    """The NLP functions of one knot structure (see the module docstring).

    Function signatures (``P = (x̄_k, x̄_{k+1}, p_k)``, terminal ``P = (x̄_k, p_k)``):

    * ``val(z, P) -> (f, g)``;
    * ``grad(z, P) -> (f, ∇f)``;
    * ``jac(z, P) -> (g, nonzeros of ∂g/∂z)`` in the order of ``jac_rows``/``jac_cols``;
    * ``hess(z, P, σ, λ) -> nonzeros of triu(∇²(σ f + λᵀ g))`` (exact) or of the
      Gauss-Newton matrix (``λ`` unused), in the order of ``hess_rows``/``hess_cols``.

    ``g`` stacks ``dynamics`` (``nd`` rows), the chart defect (``2 nv``) and the
    inequalities (``inequalities``, in order); its bounds are ``g_lb``/``g_ub``.
    """

    structure: KnotModel
    hard: bool
    hessian: str
    nv: int
    nx: int
    nu: int
    nd: int
    n_params: int
    inequalities: list[InequalityRows]
    val: ca.Function
    grad: ca.Function
    jac: ca.Function
    hess: ca.Function
    jac_rows: np.ndarray
    jac_cols: np.ndarray
    hess_rows: np.ndarray
    hess_cols: np.ndarray
    g_lb: np.ndarray
    g_ub: np.ndarray
    report: ca.Function = field(repr=False)
    #: name -> (start, size) of each non-empty cost residual in ``report``'s ``residuals``
    residual_slices: dict[str, tuple[int, int]] = field(default_factory=dict)
    #: a free-dt knot (:mod:`rh5opt.knots.free_dt`): its time step ``τ`` is a variable, the
    #: last entry of ``z`` (shared by its group's knots, see :mod:`.layout`); the
    #: ``time_step`` entry of ``p`` is then unused by ``val``/``grad``/``jac``/``hess``
    time_step: bool = False

    @property
    def kind(self) -> str:
        return self.structure.kind

    @property
    def dynamic(self) -> bool:
        return self.kind != "terminal"

    @property
    def ndx(self) -> int:
        return 2 * self.nv

    @property
    def n_own(self) -> int:
        """The knot's own variables ``(δx, u, d)``, contiguous in the NLP's ``w``."""
        return self.ndx + self.nu + self.nd

    @property
    def nz(self) -> int:
        """The stage functions' ``z``: the own variables, then ``τ`` on a free-dt knot."""
        return self.n_own + int(self.time_step)

    @property
    def ng(self) -> int:
        return self.g_lb.size

    @property
    def n_defect(self) -> int:
        return self.ndx if self.dynamic else 0

    @property
    def defect_offset(self) -> int:
        """First defect row within ``g``."""
        return self.nd


def _triplets(sp: ca.Sparsity) -> tuple[np.ndarray, np.ndarray]:
    rows, cols = sp.get_triplet()
    return np.asarray(rows, dtype=np.int64), np.asarray(cols, dtype=np.int64)


def _nonzeros(expr: ca.SX) -> ca.SX:
    """The structural nonzeros of ``expr`` as a column, in CasADi's column-major order."""
    return expr.nz[:] if expr.nnz() else ca.SX(0, 1)


def barrier_inequalities(structure: KnotModel) -> list[tuple[int, InequalityRows]]:
    """``(cost index, rows)`` of the barrier terms that hard mode turns into constraints.

    Terms with zero weight, and those empty on this knot (control-dependent terms on a
    terminal knot), are skipped; rows with two infinite bounds are dropped.
    """
    out = []
    for i, cost in enumerate(structure.costs):
        if not isinstance(cost.activation, QuadraticBarrier) or cost.weight <= 0:
            continue
        if structure.kind == "terminal" and cost.residual.needs_controls:
            continue
        lb, ub = cost.activation.lb, cost.activation.ub
        rows = np.flatnonzero(np.isfinite(lb) | np.isfinite(ub))
        if rows.size:
            out.append((i, InequalityRows(cost.name, rows, lb[rows].copy(), ub[rows].copy())))
    return out


def build_stage(structure: KnotModel, *, hard: bool, hessian: str) -> Stage:
    """The stage functions of ``structure`` (symbolic SX functions, not yet compiled)."""
    if hessian not in HESSIANS:
        from rh5opt.util.errors import unknown_name_error

        raise unknown_name_error("hessian", hessian, HESSIANS)
    model = structure.model
    nq, nv = model.nq, model.nv
    nx = nq + nv
    F = structure.nlp_functions()
    n_params = structure.functions().params.size
    dynamic = structure.kind != "terminal"
    nu, nd = structure.nu, F.nd

    dx = ca.SX.sym("dx", 2 * nv)
    u = ca.SX.sym("u", nu)
    d = ca.SX.sym("d", nd)
    xbar = ca.SX.sym("xbar", nx)
    xbar_next = ca.SX.sym("xbar_next", nx if dynamic else 0)
    p_in = ca.SX.sym("p", n_params)
    slot = structure.functions().params.slots.get(TIME_STEP) if dynamic else None
    free = slot is not None
    tau = ca.SX.sym("tau", int(free))
    z = ca.vertcat(dx, u, d, tau)
    P = ca.vertcat(xbar, xbar_next, p_in)
    # a free-dt knot: the time step is the variable τ where the functions read the parameter
    p = (ca.vertcat(p_in[:slot[0]], tau, p_in[slot[0] + 1:]) if free else p_in)
    x = retract(model, xbar, dx)

    residuals = [r(x, u, p, d) for r in F.residuals]
    hard_rows = barrier_inequalities(structure) if hard else []
    constrained = {i for i, _ in hard_rows}
    objective_terms = [i for i in range(len(F.costs)) if i not in constrained
                       and residuals[i].shape[0]]
    terms = [F.costs[i].weight * F.costs[i].activation.value(residuals[i]) for i in objective_terms]
    # the running cost's factor: dt (a free-dt knot's time step τ, else the structure's)
    scale = tau if free else F.scale
    f = scale * ca.sum1(ca.vertcat(*terms)) if terms else ca.SX(0)

    g_parts, lb_parts, ub_parts = [], [], []
    if dynamic:
        xnext = F.next_state(x, u, p, d)
        g_parts += [F.dynamics(x, u, p, d), local(model, xbar_next, xnext)]
        lb_parts += [np.zeros(nd), np.zeros(2 * nv)]
        ub_parts += [np.zeros(nd), np.zeros(2 * nv)]
    inequalities = []
    for i, rows in hard_rows:
        g_parts.append(residuals[i][list(rows.rows)])
        lb_parts.append(rows.lb)
        ub_parts.append(rows.ub)
        inequalities.append(rows)
    g = ca.densify(ca.vertcat(*g_parts)) if g_parts else ca.SX(0, 1)

    J = ca.jacobian(g, z)
    grad_f = ca.densify(ca.gradient(f, z))
    sigma = ca.SX.sym("sigma")
    lam = ca.SX.sym("lam", g.shape[0])
    if hessian == "exact":
        H = ca.triu(ca.hessian(sigma * f + ca.dot(lam, g), z)[0])
    else:
        H = ca.SX(z.shape[0], z.shape[0])
        for i in objective_terms:
            cost, r = F.costs[i], residuals[i]
            Ji = ca.jacobian(r, z)
            h = cost.activation.hessian_diagonal(r)
            H = H + (scale * cost.weight) * ca.mtimes(Ji.T, ca.mtimes(ca.diag(h), Ji))
        H = sigma * H
        if free:
            # the time step's row and column exact (the residuals do not depend on τ, so
            # Gauss-Newton alone gives τ no curvature; the integrator's and the cost
            # factor's dependence on τ are all of it)
            L = sigma * f + ca.dot(lam, g)
            row = ca.jacobian(ca.gradient(L, tau), z)
            n = z.shape[0]
            H = ca.vertcat(ca.horzcat(H[:n - 1, :n - 1], row[:, :n - 1].T), row)
        H = ca.triu(H)
    jac_rows, jac_cols = _triplets(J.sparsity())
    hess_rows, hess_cols = _triplets(H.sparsity())

    tag = f"{structure.kind}_{'hard' if hard else 'pen'}_{'ex' if hessian == 'exact' else 'gn'}"
    opts = {"cse": True}
    f = ca.densify(f)
    val = ca.Function(f"ipopt_{tag}_val", [z, P], [f, g], ["z", "P"], ["f", "g"], opts)
    grad = ca.Function(f"ipopt_{tag}_grad", [z, P], [f, grad_f], ["z", "P"], ["f", "grad_f"], opts)
    jac = ca.Function(f"ipopt_{tag}_jac", [z, P], [g, _nonzeros(J)], ["z", "P"], ["g", "jac_nz"], opts)
    hess = ca.Function(f"ipopt_{tag}_hess", [z, P, sigma, lam], [_nonzeros(H)],
                       ["z", "P", "sigma", "lam"], ["hess_nz"], opts)

    # Values in the problem's own variables, for the result and the violation report.
    xs_ = ca.SX.sym("x", nx)
    rs = [r(xs_, u, p_in, d) for r in F.residuals]
    report_out = [F.cost(xs_, u, p_in, d),
                  F.dynamics(xs_, u, p_in, d) if dynamic else ca.SX(0, 1),
                  F.next_state(xs_, u, p_in, d) if dynamic else ca.SX(0, 1),
                  ca.vertcat(*[r for r in rs if r.shape[0]]) if any(r.shape[0] for r in rs)
                  else ca.SX(0, 1)]
    slices, start = {}, 0
    for cost, r in zip(F.costs, rs):
        if r.shape[0]:
            slices[cost.name] = (start, r.shape[0])
            start += r.shape[0]
    report = ca.Function(f"ipopt_{tag}_report", [xs_, u, p_in, d], [ca.densify(o) for o in report_out],
                         ["x", "u", "p", "d"], ["cost", "dynamics", "xnext", "residuals"])
    return Stage(structure, hard, hessian, nv, nx, nu, nd, n_params, inequalities, val, grad,
                 jac, hess, jac_rows, jac_cols, hess_rows, hess_cols,
                 np.concatenate(lb_parts) if lb_parts else np.zeros(0),
                 np.concatenate(ub_parts) if ub_parts else np.zeros(0), report, slices, free)

