"""Rigid-body dynamics algorithms (RNEA, CRBA, ABA) and centroidal quantities.

Each is the recursive O(n) (CRBA: O(n·depth)) algorithm of Featherstone's book in Pinocchio's
local-frame formulation, so the SX graphs stay proportional to the tree, with no symbolic
inverse of a mass matrix. External forces ``fext`` follow Pinocchio: one spatial force per
joint, ``[f; n]`` expressed in that joint's local frame, given as a sequence of ``njoints``
entries (``None`` for none) or a mapping ``{joint index: force}``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import casadi as ca
import numpy as np
import pinocchio as pin

from rh5opt.symbolic._numeric import as_expr, numeric_or_symbolic
from rh5opt.symbolic.joints import joint_motion
from rh5opt.symbolic.kinematics import forward_pass
from rh5opt.symbolic.linalg import spd_solve
from rh5opt.symbolic.spatial import motion_cross_force


def external_force_list(model: pin.Model, fext) -> list:
    if fext is None:
        return [None] * model.njoints
    if isinstance(fext, Mapping):
        out = [None] * model.njoints
        for j, f in fext.items():
            if not 0 <= int(j) < model.njoints:
                raise ValueError(f"fext names joint {j}, but the model has {model.njoints} joints")
            out[int(j)] = None if f is None else as_expr(f)
        return out
    if isinstance(fext, Sequence) and len(fext) == model.njoints:
        return [None if f is None else as_expr(f) for f in fext]
    raise ValueError(
        f"fext must hold one force per joint ({model.njoints}) or map joint indices to forces"
    )


def _force_pair(f):
    return f[0:3], f[3:6]


def check_sizes(model: pin.Model, q, *vectors) -> None:
    if q.shape[0] != model.nq:
        raise ValueError(f"q has size {q.shape[0]}, the model needs nq = {model.nq}")
    for name, x in vectors:
        if x is not None and x.shape[0] != model.nv:
            raise ValueError(f"{name} has size {x.shape[0]}, the model needs nv = {model.nv}")


@numeric_or_symbolic(3)
def rnea(model: pin.Model, q, v, a, fext=None, gravity: bool = True):
    """Joint torques ``τ = M(q) a + b(q, v) - Σ Jᵀ fext`` (Pinocchio's ``rnea``).

    ``gravity=False`` leaves gravity out (impulse dynamics needs ``M(q) Δv`` alone)."""
    check_sizes(model, q, ("v", v), ("a", a))
    fext = external_force_list(model, fext)
    kin = forward_pass(model, q, v, a, gravity=gravity)
    forces: list = [None] * model.njoints
    for J in kin.joints:
        i = J.index
        vi, ai = kin.v[i], kin.a[i]
        f, n = J.inertia.apply(*ai)
        h = J.inertia.apply(*vi)
        cf, cn = motion_cross_force(vi[0], vi[1], h[0], h[1])
        f, n = f + cf, n + cn
        if fext[i] is not None:
            ef, en = _force_pair(fext[i])
            f, n = f - ef, n - en
        forces[i] = (f, n)
    tau = [None] * model.nv
    for J in reversed(kin.joints):
        i = J.index
        f, n = forces[i]
        for c in range(J.nv):
            s = J.S[:, c]
            tau[J.idx_v + c] = ca.dot(ca.DM(s[:3]), f) + ca.dot(ca.DM(s[3:]), n)
            if J.armature[c]:  # rotor inertia reflected on the joint (Pinocchio's armature)
                tau[J.idx_v + c] = tau[J.idx_v + c] + J.armature[c] * a[J.idx_v + c]
        if J.parent > 0:
            pf, pn = kin.liMi[i].act_force(f, n)
            forces[J.parent] = (forces[J.parent][0] + pf, forces[J.parent][1] + pn)
    return ca.vertcat(*tau)


@numeric_or_symbolic(2)
def nonlinear_effects(model: pin.Model, q, v):
    """Coriolis, centrifugal and gravity torques ``b(q, v)`` (Pinocchio's ``nonLinearEffects``)."""
    return rnea(model, q, v, ca.DM.zeros(model.nv, 1))


@numeric_or_symbolic(1)
def generalized_gravity(model: pin.Model, q):
    """Gravity torques ``g(q)`` (Pinocchio's ``computeGeneralizedGravity``)."""
    z = ca.DM.zeros(model.nv, 1)
    return rnea(model, q, z, z)


@numeric_or_symbolic(1)
def crba(model: pin.Model, q):
    """Joint-space inertia matrix ``M(q)``, both triangles filled (Pinocchio's ``crba``)."""
    check_sizes(model, q)
    kin = forward_pass(model, q)
    Yc = [None] + [J.inertia.matrix() for J in kin.joints]
    for J in reversed(kin.joints):
        if J.parent > 0:
            X = kin.liMi[J.index].action_inverse()  # motions: parent → child
            Yc[J.parent] = Yc[J.parent] + ca.mtimes(X.T, ca.mtimes(Yc[J.index], X))
    M = [[0] * model.nv for _ in range(model.nv)]
    infos = {J.index: J for J in kin.joints}
    for J in kin.joints:
        F = ca.mtimes(Yc[J.index], ca.DM(J.S))  # 6×nv_i, in frame i
        j = J.index
        while j > 0:
            Jj = infos[j]
            block = ca.mtimes(ca.DM(Jj.S).T, F)
            for r in range(Jj.nv):
                for c in range(J.nv):
                    M[Jj.idx_v + r][J.idx_v + c] = block[r, c]
                    M[J.idx_v + c][Jj.idx_v + r] = block[r, c]
            if Jj.parent > 0:
                F = ca.mtimes(kin.liMi[j].action_inverse().T, F)  # force transform child → parent
            j = Jj.parent
    for J in kin.joints:
        for c in range(J.nv):
            if J.armature[c]:
                M[J.idx_v + c][J.idx_v + c] = M[J.idx_v + c][J.idx_v + c] + J.armature[c]
    return ca.vertcat(*[ca.horzcat(*row) for row in M])


@numeric_or_symbolic(3)
def aba(model: pin.Model, q, v, tau, fext=None):
    """Forward dynamics ``a = M⁻¹ (τ - b + Σ Jᵀ fext)`` by the articulated-body algorithm."""
    check_sizes(model, q, ("v", v), ("tau", tau))
    fext = external_force_list(model, fext)
    kin = forward_pass(model, q, v)
    n = model.njoints
    IA: list = [None] * n
    pA: list = [None] * n
    c: list = [None] * n
    for J in kin.joints:
        i = J.index
        vi = kin.v[i]
        vJ = joint_motion(J.kind, v[J.idx_v:J.idx_v + J.nv])
        c[i] = ca.vertcat(ca.cross(vi[1], vJ[0]) + ca.cross(vi[0], vJ[1]), ca.cross(vi[1], vJ[1]))
        IA[i] = J.inertia.matrix()
        h = J.inertia.apply(*vi)
        pf, pn = motion_cross_force(vi[0], vi[1], h[0], h[1])
        p = ca.vertcat(pf, pn)
        if fext[i] is not None:
            p = p - fext[i]
        pA[i] = p
    U: list = [None] * n
    D: list = [None] * n
    u: list = [None] * n
    for J in reversed(kin.joints):
        i = J.index
        S = ca.DM(J.S)
        U[i] = ca.mtimes(IA[i], S)
        D[i] = ca.mtimes(S.T, U[i])
        if any(J.armature):
            D[i] = D[i] + ca.diag(ca.DM(J.armature))
        u[i] = tau[J.idx_v:J.idx_v + J.nv] - ca.mtimes(S.T, pA[i])
        if J.parent == 0:
            continue
        if J.nv == 1:
            Dinv_UT = U[i].T / D[i]
            Dinv_u = u[i] / D[i]
        else:
            Dinv_UT = spd_solve(D[i], U[i].T)
            Dinv_u = spd_solve(D[i], u[i])
        Ia = IA[i] - ca.mtimes(U[i], Dinv_UT)
        pa = pA[i] + ca.mtimes(Ia, c[i]) + ca.mtimes(U[i], Dinv_u)
        X = kin.liMi[i].action_inverse()
        IA[J.parent] = IA[J.parent] + ca.mtimes(X.T, ca.mtimes(Ia, X))
        pA[J.parent] = pA[J.parent] + ca.mtimes(X.T, pa)
    g = ca.DM(np.asarray(model.gravity.linear).reshape(3, 1))
    acc: list = [ca.vertcat(-g, ca.DM.zeros(3, 1))] + [None] * (n - 1)
    qdd = [None] * model.nv
    for J in kin.joints:
        i = J.index
        ap = ca.mtimes(kin.liMi[i].action_inverse(), acc[J.parent]) + c[i]
        rhs = u[i] - ca.mtimes(U[i].T, ap)
        ddq = rhs / D[i] if J.nv == 1 else spd_solve(D[i], rhs)
        acc[i] = ap + ca.mtimes(ca.DM(J.S), ddq)
        for k in range(J.nv):
            qdd[J.idx_v + k] = ddq[k]
    return ca.vertcat(*qdd)


def _total_mass(model: pin.Model) -> float:
    return float(sum(model.inertias[i].mass for i in range(1, model.njoints)))


@numeric_or_symbolic(2)
def center_of_mass(model: pin.Model, q, v=None):
    """Centre of mass in the world (and its velocity when ``v`` is given), like Pinocchio's
    ``centerOfMass``."""
    kin = forward_pass(model, q, v)
    mass = _total_mass(model)
    com = ca.DM.zeros(3, 1)
    vcom = ca.DM.zeros(3, 1)
    for J in kin.joints:
        m, ci = J.inertia.mass, J.inertia.c
        if m == 0:
            continue
        M = kin.oMi[J.index]
        com = com + m * M.act_point(ci)
        if v is not None:
            vl, wl = kin.v[J.index]
            vcom = vcom + m * ca.mtimes(M.R, vl + ca.cross(wl, ci))
    return (com / mass, vcom / mass) if v is not None else com / mass


@numeric_or_symbolic(2)
def centroidal_momentum(model: pin.Model, q, v):
    """Centroidal momentum ``h_G = [linear; angular]`` about the centre of mass, world axes
    (Pinocchio's ``computeCentroidalMomentum``)."""
    kin = forward_pass(model, q, v)
    com = center_of_mass(model, q)
    lin = ca.DM.zeros(3, 1)
    ang = ca.DM.zeros(3, 1)
    for J in kin.joints:
        h = J.inertia.apply(*kin.v[J.index])
        f, n = kin.oMi[J.index].act_force(*h)
        lin, ang = lin + f, ang + n
    return ca.vertcat(lin, ang - ca.cross(com, lin))
