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

import casadi as ca
import numpy as np
import pinocchio as pin

from ._numeric import numeric_or_symbolic
from .dynamics import _check_sizes, _fext_list
from .kinematics import forward_pass
from .spatial import Inertia, skew


def _motion_cross(v) -> ca.SX:
    """The 6×6 matrix of ``m ↦ v × m`` for a spatial motion ``v = [lin; ang]``."""
    W, V = skew(v[3:6]), skew(v[0:3])
    return ca.vertcat(ca.horzcat(W, V), ca.horzcat(ca.DM.zeros(3, 3), W))


def _force_bar(h) -> ca.SX:
    """The 6×6 matrix ``h ×̄`` with ``u ×* h = -(h ×̄) u`` for a spatial force ``h = [f; n]``."""
    F, N = skew(h[0:3]), skew(h[3:6])
    return ca.vertcat(ca.horzcat(ca.DM.zeros(3, 3), F), ca.horzcat(F, N))


def _world_inertia(inertia: Inertia, R, p) -> Inertia:
    return Inertia(inertia.mass, p + ca.mtimes(R, inertia.c),
                   ca.mtimes(R, ca.mtimes(inertia.Ic, R.T)))


def _force_of_motion(Y: Inertia, m) -> ca.SX:
    f, n = Y.apply(m[0:3], m[3:6])
    return ca.vertcat(f, n)


def _dual_cross(v, h) -> ca.SX:
    """``v ×* h`` for a motion ``v`` and a force ``h`` (6-vectors)."""
    w, lin, f, n = v[3:6], v[0:3], h[0:3], h[3:6]
    return ca.vertcat(ca.cross(w, f), ca.cross(w, n) + ca.cross(lin, f))


@numeric_or_symbolic(3)
def rnea_derivatives(model: pin.Model, q, v, a, fext=None, gravity: bool = True):
    """``(∂τ/∂q, ∂τ/∂v, ∂τ/∂a = M)`` of ``τ = rnea(q, v, a, fext)``, each nv×nv
    (Pinocchio's ``computeRNEADerivatives``; ``gravity=False`` as in :func:`rnea`)."""
    _check_sizes(model, q, ("v", v), ("a", a))
    fext = _fext_list(model, fext)
    kin = forward_pass(model, q)
    n, nv = model.njoints, model.nv
    g = np.asarray(model.gravity.linear).reshape(3, 1) if gravity else np.zeros((3, 1))
    ov: list = [ca.DM.zeros(6, 1)] + [None] * (n - 1)
    oa: list = [ca.vertcat(-ca.DM(g), ca.DM.zeros(3, 1))] + [None] * (n - 1)
    Jc: list = [None] * n      # world Jacobian columns of each joint, 6×nv_k
    Yc: list = [None] * n      # composite inertia of the subtree (6×6)
    G: list = [None] * n       # Σ over the subtree of v×*Y - Y v× - h×̄ (6×6)
    F: list = [None] * n       # subtree force
    for J in kin.joints:
        i, lam = J.index, J.parent
        M = kin.oMi[i]
        Jc[i] = ca.horzcat(*[ca.vertcat(*M.act_motion(ca.DM(s[:3]), ca.DM(s[3:])))
                             for s in J.S.T])
        vJ = ca.mtimes(Jc[i], v[J.idx_v:J.idx_v + J.nv])
        ov[i] = ov[lam] + vJ
        oa[i] = oa[lam] + ca.mtimes(Jc[i], a[J.idx_v:J.idx_v + J.nv]) \
            + ca.mtimes(_motion_cross(ov[i]), vJ)
        Y = _world_inertia(J.inertia, M.R, M.p)
        Ym = Y.matrix()
        h = _force_of_motion(Y, ov[i])
        f = _force_of_motion(Y, oa[i]) + _dual_cross(ov[i], h)
        if fext[i] is not None:
            fw, nw = M.act_force(fext[i][0:3], fext[i][3:6])
            f = f - ca.vertcat(fw, nw)
        X = _motion_cross(ov[i])
        Yc[i], F[i] = Ym, f
        G[i] = -ca.mtimes(X.T, Ym) - ca.mtimes(Ym, X) - _force_bar(h)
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
        Xv = _motion_cross(ov[lam])
        U[k] = ca.mtimes(Xv, Jc[k])
        C[k] = ca.mtimes(_motion_cross(oa[lam]), Jc[k]) + ca.mtimes(Xv, U[k])
        W[k] = ca.mtimes(_motion_cross(ov[k] + ov[lam]), Jc[k])
        YJ[k] = ca.mtimes(Yc[k], Jc[k])
        GJ[k] = ca.mtimes(G[k].T, Jc[k])
        P[k] = -ca.mtimes(_force_bar(F[k]), Jc[k]) + ca.mtimes(Yc[k], C[k]) + ca.mtimes(G[k], U[k])
        Q[k] = ca.mtimes(Yc[k], W[k]) + ca.mtimes(G[k], Jc[k])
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
