"""Analytic partial derivatives of RNEA (Pinocchio's ``computeRNEADerivatives``).

The recursions of Carpentier & Mansard, "Analytical Derivatives of Rigid Body Dynamics
Algorithms" (RSS 2018), in their world-frame form: one forward pass for the world-frame
Jacobian columns, velocities and accelerations of the joints, one backward pass accumulating
composite quantities over each subtree, then one 6-vector product per pair (joint, ancestor).
This is O(n·depth), as the output is, and much shorter than automatic differentiation through
RNEA's local-frame recursion.

Notation (world frame, spatial quantities at the world origin; ``j ⪰ k``: ``j`` is in the
subtree of ``k``): ``J_k = ᵒX_k S_k``, ``v_k``/``a_k`` the joint velocity/acceleration
(``a_0 = -g`` with gravity), ``Y_k`` the body inertia, ``h_k = Y_k v_k``,
``f_k = Y_k a_k + v_k ×* h_k - fext_k`` and, summed over the subtree of ``k``, ``Yc_k``,
``F_k`` and ``G_k = Σ (v_i ×* Y_i - Y_i v_i× - h_i ×̄)`` (``u ×* h = -(h ×̄) u``). A tangent
displacement ``s`` of joint ``k`` moves its subtree rigidly by the world twist ``J_k s`` and
changes velocities and accelerations below it by ``-U_k s`` and ``-C_k s``, with
``U_k = v_λk× J_k`` and ``C_k = a_λk× J_k + v_λk× U_k`` (``λk``: the parent of ``k``); a
change of ``v̇_k`` changes accelerations in the subtree by ``W_k = (v_k + v_λk)× J_k``. Hence,
for ``j ⪰ k``:

* ``∂τ_j/∂q_k = (Yc_j J_j)ᵀ C_k + (G_jᵀ J_j)ᵀ U_k`` and, for ``j ≠ k``,
  ``∂τ_k/∂q_j = J_kᵀ (-(F_j ×̄) J_j + Yc_j C_j + G_j U_j)``;
* ``∂τ_j/∂v_k = (Yc_j J_j)ᵀ W_k + (G_jᵀ J_j)ᵀ J_k`` and, for ``j ≠ k``,
  ``∂τ_k/∂v_j = J_kᵀ (Yc_j W_j + G_j J_j)``;
* ``∂τ_j/∂a_k = M_jk = (Yc_j J_j)ᵀ J_k``, symmetric.

Conventions as Pinocchio's: ``∂τ/∂q`` in the tangent space (a free-flyer is displaced by a
twist in its own frame, as by ``pinocchio.integrate``), external forces ``fext`` per joint in
the joint's local frame and held fixed in it, armature added to ``M``; both triangles of ``M``
are filled.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import pinocchio as pin

from rh5opt.symbolic._numeric import numeric_or_symbolic
from rh5opt.symbolic.dynamics import check_sizes, external_force_list
from rh5opt.symbolic.kinematics import KinematicsData, forward_pass
from rh5opt.symbolic.spatial import SE3, Inertia, skew


def _cross_motion(v, m) -> ca.SX:
    """``v × m`` for spatial motions (6-vectors ``[lin; ang]``)."""
    return ca.vertcat(ca.cross(v[3:6], m[0:3]) + ca.cross(v[0:3], m[3:6]),
                      ca.cross(v[3:6], m[3:6]))


def _cross_force(v, h) -> ca.SX:
    """``v ×* h`` for a motion ``v`` and a force ``h = [f; n]``."""
    return ca.vertcat(ca.cross(v[3:6], h[0:3]),
                      ca.cross(v[3:6], h[3:6]) + ca.cross(v[0:3], h[0:3]))


def _columns(fn, X) -> ca.SX:
    return ca.horzcat(*[fn(X[:, c]) for c in range(X.shape[1])])


def _sym3(A):
    """The six independent entries of a symmetric 3×3 matrix, as a full matrix again."""
    return ca.vertcat(ca.horzcat(A[0, 0], A[0, 1], A[0, 2]),
                      ca.horzcat(A[0, 1], A[1, 1], A[1, 2]),
                      ca.horzcat(A[0, 2], A[1, 2], A[2, 2]))


class _WorldInertia:
    """A (composite) spatial inertia at the world origin: mass ``m``, first moment
    ``mc = m·c`` and rotational inertia ``Io`` about the origin (symmetric)."""

    def __init__(self, m, mc, Io):
        self.m, self.mc, self.Io = m, mc, Io

    @classmethod
    def of_body(cls, inertia: Inertia, R, p) -> "_WorldInertia":
        m = inertia.mass
        c = p + ca.mtimes(R, inertia.c)
        C = skew(c)
        Io = _sym3(ca.mtimes(R, ca.mtimes(inertia.Ic, R.T)) - m * ca.mtimes(C, C))
        return cls(m, m * c, Io)

    def __add__(self, other: "_WorldInertia") -> "_WorldInertia":
        return _WorldInertia(self.m + other.m, self.mc + other.mc, self.Io + other.Io)

    def apply(self, x) -> ca.SX:
        """``Y x`` for a motion ``x``: the momentum ``[m x_l - mc × x_w; mc × x_l + Io x_w]``."""
        xl, xw = x[0:3], x[3:6]
        return ca.vertcat(self.m * xl - ca.cross(self.mc, xw),
                          ca.cross(self.mc, xl) + ca.mtimes(self.Io, xw))

    def rate(self, v) -> ca.SX:
        """``dIo/dt`` of the body moving with the world twist ``v = [v_l; ω]``:
        ``[ω]× Io - Io [ω]× + 2 (mc·v_l) I - v_l mcᵀ - mc v_lᵀ`` (symmetric)."""
        A = ca.mtimes(skew(v[3:6]), self.Io)
        B = ca.mtimes(v[0:3], self.mc.T)
        return _sym3(A + A.T - B - B.T + 2 * ca.dot(self.mc, v[0:3]) * ca.DM.eye(3))


class _Variation:
    """``G = Σ (v ×* Y - Y v× - h ×̄)`` over a subtree, where ``u ×* h = -(h ×̄) u``.

    The first two terms are the rate ``dY/dt`` of the inertias; its linear blocks are the
    linear momentum, so ``G = [[0, -2[p]×], [0, D - [n]×]]`` with the subtree's momentum
    ``H = [p; n]`` and ``D = Σ dIo/dt``: it acts on the angular part of a motion only.
    """

    def __init__(self, H, D):
        self.H, self.D = H, D

    def __add__(self, other: "_Variation") -> "_Variation":
        return _Variation(self.H + other.H, self.D + other.D)

    def apply(self, x) -> ca.SX:
        """``G x``."""
        xw = x[3:6]
        return ca.vertcat(-2 * ca.cross(self.H[0:3], xw),
                          ca.mtimes(self.D, xw) - ca.cross(self.H[3:6], xw))

    def apply_transpose(self, x) -> ca.SX:
        """``Gᵀ x``."""
        xl, xw = x[0:3], x[3:6]
        return ca.vertcat(ca.DM.zeros(3, 1),
                          2 * ca.cross(self.H[0:3], xl) + ca.mtimes(self.D, xw)
                          + ca.cross(self.H[3:6], xw))


@dataclass
class WorldMotions:
    """Jacobian columns ``J[i]`` (6×nv_i), velocities ``v[i]``, accelerations ``a[i]``
    (``a[0] = -g`` with gravity, else 0) and placements ``M[i]`` of every joint, from one
    forward pass, all expressed in one inertial frame: the frame ``base`` (its world
    placement) that coincides with the free-flyer's joint frame at ``q`` when the tree hangs
    from a free-flyer (there its Jacobian is the identity, which shortens every product with
    it), the world frame otherwise."""

    kin: KinematicsData
    base: SE3
    M: list
    J: list
    v: list
    a: list

    def to_world(self, x):
        """A motion (6-vector or 6×k columns) expressed in the world frame."""
        return ca.mtimes(self.base.action(), x)


def _hangs_from_free_flyer(model: pin.Model) -> bool:
    return model.njoints > 1 and model.joints[1].shortname() == "JointModelFreeFlyer" and \
        all(model.parents[j] != 0 for j in range(2, model.njoints))


def world_motions(model: pin.Model, q, v, a, gravity: bool = True) -> WorldMotions:
    """The forward pass shared by :func:`rnea_derivatives`, :func:`joint_motion_partials`
    and the knots' contact rows (same expressions, so CSE merges them)."""
    kin = forward_pass(model, q)
    n = model.njoints
    identity = SE3(ca.DM.eye(3), ca.DM.zeros(3, 1))
    base = kin.oMi[1] if _hangs_from_free_flyer(model) else identity
    g = ca.DM(np.asarray(model.gravity.linear).reshape(3, 1)) if gravity else ca.DM.zeros(3, 1)
    if base is not identity and gravity:
        g = ca.mtimes(base.R.T, g)
    ov: list = [ca.DM.zeros(6, 1)] + [None] * (n - 1)
    oa: list = [ca.vertcat(-g, ca.DM.zeros(3, 1))] + [None] * (n - 1)
    Ms: list = [identity if base is identity else None] + [None] * (n - 1)
    Jc: list = [None] * n
    for J in kin.joints:
        i, lam = J.index, J.parent
        if i == 1 and base is not identity:
            M = identity
        else:
            M = Ms[lam] * kin.liMi[i]
        Ms[i] = M
        Jc[i] = ca.horzcat(*[ca.vertcat(*M.act_motion(ca.DM(s[:3]), ca.DM(s[3:])))
                             for s in J.S.T])
        vJ = ca.mtimes(Jc[i], v[J.idx_v:J.idx_v + J.nv])
        ov[i] = ov[lam] + vJ
        oa[i] = oa[lam] + ca.mtimes(Jc[i], a[J.idx_v:J.idx_v + J.nv]) + _cross_motion(ov[i], vJ)
    return WorldMotions(kin, base, Ms, Jc, ov, oa)


def joint_motion_partials(model: pin.Model, w: WorldMotions, joint: int):
    """``(∂v/∂q, ∂a/∂q, ∂a/∂v)`` (each 6×nv) of the spatial velocity and acceleration of
    ``joint``, in the frame of ``w``; ``∂v/∂v = ∂a/∂a`` is its Jacobian (:func:`joint_jacobian`).

    A displacement ``s`` of a supporting joint ``k`` (parent ``λ``) gives
    ``δv = s × (v_i - v_λ)``, ``δa = s × (a_i - a_λ) - (s × v_λ) × (v_i - v_λ)``; a change of
    its velocity ``δa = s × v_i + (v_k + v_λ) × s``.
    """
    nv = model.nv
    infos = {J.index: J for J in w.kin.joints}
    vq = [ca.DM.zeros(6, 1)] * nv
    aq = [ca.DM.zeros(6, 1)] * nv
    av = [ca.DM.zeros(6, 1)] * nv
    vi, ai = w.v[joint], w.a[joint]
    k = joint
    while k > 0:
        K = infos[k]
        lam = K.parent
        dv_rel, da_rel = vi - w.v[lam], ai - w.a[lam]
        for c in range(K.nv):
            s = w.J[k][:, c]
            vq[K.idx_v + c] = _cross_motion(s, dv_rel)
            aq[K.idx_v + c] = _cross_motion(s, da_rel) \
                - _cross_motion(_cross_motion(s, w.v[lam]), dv_rel)
            av[K.idx_v + c] = _cross_motion(s, vi) + _cross_motion(w.v[k] + w.v[lam], s)
        k = lam
    return ca.horzcat(*vq), ca.horzcat(*aq), ca.horzcat(*av)


def joint_jacobian(model: pin.Model, w: WorldMotions, joint: int):
    """6×nv Jacobian of ``joint`` in the frame of ``w`` (Pinocchio's
    ``getJointJacobian(..., WORLD)`` when that is the world frame)."""
    infos = {J.index: J for J in w.kin.joints}
    cols = [ca.DM.zeros(6, 1)] * model.nv
    k = joint
    while k > 0:
        K = infos[k]
        for c in range(K.nv):
            cols[K.idx_v + c] = w.J[k][:, c]
        k = K.parent
    return ca.horzcat(*cols)


@numeric_or_symbolic(3)
def joint_acceleration_derivatives(model: pin.Model, q, v, a, joint: int):
    """``(∂v/∂q, ∂a/∂q, ∂a/∂v, ∂a/∂a)`` of a joint's spatial velocity and acceleration in
    the world frame (Pinocchio's ``getJointAccelerationDerivatives(..., WORLD)``), no gravity."""
    check_sizes(model, q, ("v", v), ("a", a))
    if not 0 < int(joint) < model.njoints:
        raise ValueError(f"joint index {joint} out of range 1..{model.njoints - 1}")
    w = world_motions(model, q, v, a, gravity=False)
    parts = (*joint_motion_partials(model, w, int(joint)), joint_jacobian(model, w, int(joint)))
    return tuple(w.to_world(x) for x in parts)


@numeric_or_symbolic(3)
def rnea_derivatives(model: pin.Model, q, v, a, fext=None, gravity: bool = True):
    """``(∂τ/∂q, ∂τ/∂v, ∂τ/∂a = M)`` of ``τ = rnea(q, v, a, fext)``, each nv×nv
    (Pinocchio's ``computeRNEADerivatives``; ``gravity=False`` as in :func:`rnea`)."""
    check_sizes(model, q, ("v", v), ("a", a))
    fext = external_force_list(model, fext)
    wm = world_motions(model, q, v, a, gravity)
    kin, Jc, ov, oa = wm.kin, wm.J, wm.v, wm.a
    n, nv = model.njoints, model.nv
    Yc: list = [None] * n      # composite inertia of the subtree
    G: list = [None] * n       # its variation (see _Variation)
    F: list = [None] * n       # subtree force
    for J in kin.joints:
        i = J.index
        M = wm.M[i]
        Y = _WorldInertia.of_body(J.inertia, M.R, M.p)
        h = Y.apply(ov[i])
        f = Y.apply(oa[i]) + _cross_force(ov[i], h)
        if fext[i] is not None:
            fw, nw = M.act_force(fext[i][0:3], fext[i][3:6])
            f = f - ca.vertcat(fw, nw)
        Yc[i], G[i], F[i] = Y, _Variation(h, Y.rate(ov[i])), f
    for J in reversed(kin.joints):
        i, lam = J.index, J.parent
        if lam > 0:
            Yc[lam], G[lam], F[lam] = Yc[lam] + Yc[i], G[lam] + G[i], F[lam] + F[i]

    dq = [[0] * nv for _ in range(nv)]
    dv = [[0] * nv for _ in range(nv)]
    da = [[0] * nv for _ in range(nv)]

    def put(out, rows_of, cols_of, block):
        for r in range(rows_of.nv):
            for c in range(cols_of.nv):
                out[rows_of.idx_v + r][cols_of.idx_v + c] = block[r, c]

    U, C, W, YJ, GJ, P, Q = ({} for _ in range(7))
    for K in kin.joints:
        k, lam = K.index, K.parent
        U[k] = _columns(lambda x: _cross_motion(ov[lam], x), Jc[k])
        C[k] = _columns(lambda x: _cross_motion(oa[lam], x), Jc[k]) \
            + _columns(lambda x: _cross_motion(ov[lam], x), U[k])
        W[k] = _columns(lambda x: _cross_motion(ov[k] + ov[lam], x), Jc[k])
        YJ[k] = _columns(Yc[k].apply, Jc[k])
        GJ[k] = _columns(G[k].apply_transpose, Jc[k])
        P[k] = _columns(lambda x: _cross_force(x, F[k]), Jc[k]) + _columns(Yc[k].apply, C[k]) \
            + _columns(G[k].apply, U[k])
        Q[k] = _columns(Yc[k].apply, W[k]) + _columns(G[k].apply, Jc[k])
    infos = {J.index: J for J in kin.joints}
    for K in kin.joints:
        k = K.index
        put(dq, K, K, ca.mtimes(YJ[k].T, C[k]) + ca.mtimes(GJ[k].T, U[k]))
        put(dv, K, K, ca.mtimes(YJ[k].T, W[k]) + ca.mtimes(GJ[k].T, Jc[k]))
        put(da, K, K, ca.mtimes(YJ[k].T, Jc[k]))
        j = K.parent
        while j > 0:  # each ancestor j of k: the pair in both orders
            A = infos[j]
            put(dq, K, A, ca.mtimes(YJ[k].T, C[j]) + ca.mtimes(GJ[k].T, U[j]))
            put(dv, K, A, ca.mtimes(YJ[k].T, W[j]) + ca.mtimes(GJ[k].T, Jc[j]))
            Mkj = ca.mtimes(YJ[k].T, Jc[j])
            put(da, K, A, Mkj)
            put(da, A, K, Mkj.T)
            put(dq, A, K, ca.mtimes(Jc[j].T, P[k]))
            put(dv, A, K, ca.mtimes(Jc[j].T, Q[k]))
            j = A.parent
    for J in kin.joints:
        for c in range(J.nv):
            if J.armature[c]:
                da[J.idx_v + c][J.idx_v + c] = da[J.idx_v + c][J.idx_v + c] + J.armature[c]

    def mat(rows):
        return ca.vertcat(*[ca.horzcat(*row) for row in rows])

    return mat(dq), mat(dv), mat(da)
