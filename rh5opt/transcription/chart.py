"""The chart of the state manifold the NLP's variables live in: ``x = x̄ ⊞ δx``, ``δx = x ⊟ x̄``.

Around a fixed reference state ``x̄`` the state is described by ``δx ∈ R^{2 nv}``:

* free-flyer: position ``p = p̄ + R̄ δp`` (``δp`` in the reference base frame) and
  orientation ``quat = quat̄ ⊗ exp(δθ)``; the inverse is ``δp = R̄ᵀ (p − p̄)``,
  ``δθ = log(quat̄⁻¹ ⊗ quat)``;
* every other joint (1-dof) and every velocity: ``x̄ + δx``.

This is a chart of SE(3) × Rⁿ (a diffeomorphism for rotations of less than π from the
reference), with the dimension of the tangent space, so the NLP needs no unit-norm
constraint. It differs from Pinocchio's ``integrate`` only in not coupling translation and
rotation (Pinocchio applies ``exp6``, ``p = p̄ + R̄ V(δθ) δp``). That coupling is why it is
not used here: ``V``'s coefficients ``(1 − cos θ)/θ²`` and ``(θ − sin θ)/θ³`` cancel
catastrophically for small ``θ`` (their derivatives computed by AD carry relative errors of
80 % and 380 % at ``θ = 2·10⁻⁴``, 2·10⁻⁴ and 2·10⁻³ at ``10⁻³``), and they are multiplied
by ``δp``, which reaches 0.8 m along a walk whose references are all ``x0``: Ipopt then
sees gradients wrong by ~10⁻⁴ and stalls. Here every angle function is a power series in
``θ²`` below ``SERIES_ANGLE`` and a closed form without cancellation above it (``sin(θ/2)/θ``,
``cos(θ/2)``, ``atan2(s, c)/s``), so values and first and second derivatives are accurate
to rounding everywhere, including at ``θ = 0``.
"""

from __future__ import annotations

import casadi as ca
import pinocchio as pin

from rh5opt.symbolic.model import model_info
from rh5opt.symbolic.spatial import quaternion_to_rotation

#: Below this angle (rad) the series are used; their truncation error there is < 1e-20.
SERIES_ANGLE = 1e-2


def _quat_mul(a, b):
    """Hamilton product of quaternions stored ``(x, y, z, w)``."""
    av, aw, bv, bw = a[0:3], a[3], b[0:3], b[3]
    return ca.vertcat(aw * bv + bw * av + ca.cross(av, bv), aw * bw - ca.dot(av, bv))


def _exp_quat(phi):
    """Unit quaternion of the rotation vector ``phi``: ``(sin(θ/2) φ/θ, cos(θ/2))``."""
    t2 = ca.dot(phi, phi)
    small = t2 < SERIES_ANGLE ** 2
    # sin(θ/2)/θ and cos(θ/2) as series in θ² (terms up to θ⁸)
    s_series = 0.5 * (1 - t2 / 24 * (1 - t2 / 80 * (1 - t2 / 168 * (1 - t2 / 288))))
    c_series = 1 - t2 / 8 * (1 - t2 / 48 * (1 - t2 / 120 * (1 - t2 / 224)))
    # θ, floored so that the unused branch (and every derivative of it) stays finite at 0
    safe = ca.sqrt(ca.fmax(t2, SERIES_ANGLE ** 2))
    s = ca.if_else(small, s_series, ca.sin(safe / 2) / safe)
    c = ca.if_else(small, c_series, ca.cos(safe / 2))
    return ca.vertcat(s * phi, c)


def _log_quat(quat):
    """Rotation vector of a unit quaternion (either hemisphere): ``2 atan2(|ε|, η) ε/|ε|``."""
    sign = ca.if_else(quat[3] < 0, -1.0, 1.0)
    eps, eta = sign * quat[0:3], sign * quat[3]
    s2 = ca.dot(eps, eps)
    small = s2 < (SERIES_ANGLE / 2) ** 2
    # atan2(s, η)/s = (1/η) Σ (−1)ⁿ (s/η)²ⁿ/(2n+1) for s ≪ η (terms up to (s/η)⁸)
    r = s2 / (eta * eta)
    f_series = (1 - r * (1 / 3 - r * (1 / 5 - r * (1 / 7 - r / 9)))) / eta
    safe = ca.sqrt(ca.fmax(s2, (SERIES_ANGLE / 2) ** 2))
    f = ca.if_else(small, f_series, ca.atan2(safe, eta) / safe)
    return 2 * f * eps


def _check_joints(model: pin.Model) -> list:
    infos = model_info(model)
    for J in infos:
        if J.kind.kind != "free_flyer" and J.nq != J.nv:
            raise ValueError(f"joint with nq {J.nq} != nv {J.nv} is not supported by the chart")
    return infos


def _joint_by_joint(model: pin.Model, xbar, y, tangent: bool, free_flyer, other, velocity):
    """``vertcat`` of ``free_flyer(q̄_J, y_J)`` (a list of parts) or ``other(q̄_J, y_J)`` per
    joint ``J`` and then ``velocity(v̄, y_v)``; ``y_J`` is ``y``'s joint slice in the tangent
    (``tangent``, ``y`` a ``δx``) or the configuration layout (``y`` a state)."""
    nq, nv = model.nq, model.nv
    parts = []
    for J in _check_joints(model):
        qb = xbar[J.idx_q:J.idx_q + J.nq]
        yj = y[J.idx_v:J.idx_v + J.nv] if tangent else y[J.idx_q:J.idx_q + J.nq]
        parts += free_flyer(qb, yj) if J.kind.kind == "free_flyer" else [other(qb, yj)]
    y_v = y[nv:2 * nv] if tangent else y[nq:nq + nv]
    return ca.vertcat(*parts, velocity(xbar[nq:nq + nv], y_v))


def retract(model: pin.Model, xbar, dx):
    """``x̄ ⊞ δx`` (symbolic): the state in Pinocchio's convention."""

    def free_flyer(qb, d):
        R = quaternion_to_rotation(qb[3:7])
        return [qb[0:3] + ca.mtimes(R, d[0:3]), _quat_mul(qb[3:7], _exp_quat(d[3:6]))]

    return _joint_by_joint(model, xbar, dx, True, free_flyer, lambda qb, d: qb + d,
                           lambda vb, dv: vb + dv)


def local(model: pin.Model, xbar, x):
    """``x ⊟ x̄`` (symbolic): the chart coordinates of ``x`` around ``x̄``."""

    def free_flyer(qb, q):
        R = quaternion_to_rotation(qb[3:7])
        conj = ca.vertcat(-qb[3:6], qb[6])
        return [ca.mtimes(R.T, q[0:3] - qb[0:3]), _log_quat(_quat_mul(conj, q[3:7]))]

    return _joint_by_joint(model, xbar, x, False, free_flyer, lambda qb, q: q - qb,
                           lambda vb, v: v - vb)


def numeric(model: pin.Model) -> tuple[ca.Function, ca.Function]:
    """``retract(x̄, δx)`` and ``local(x̄, x)`` as numeric CasADi functions."""
    nx, ndx = model.nq + model.nv, 2 * model.nv
    xb, dx, x = ca.SX.sym("xbar", nx), ca.SX.sym("dx", ndx), ca.SX.sym("x", nx)
    return (ca.Function("chart_retract", [xb, dx], [retract(model, xb, dx)]),
            ca.Function("chart_local", [xb, x], [local(model, xb, x)]))

