"""Forward kinematics and frame quantities, named and defined as in Pinocchio.

All spatial velocities and accelerations of joints are kept in their local joint frames, as in
Pinocchio's ``data.v`` and ``data.a``; the ``reference`` argument of the frame functions says in
which frame a result is expressed:

* ``"local"``: the frame itself;
* ``"world"``: the world frame (a spatial quantity at the world origin);
* ``"local_world_aligned"``: at the frame origin, with axes parallel to the world's.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import pinocchio as pin

from rh5opt.symbolic._numeric import numeric_or_symbolic
from rh5opt.symbolic.joints import joint_motion, joint_transform
from rh5opt.symbolic.model import JointInfo, frame_parent_and_placement, model_info, support
from rh5opt.symbolic.spatial import SE3, motion_cross_motion

REFERENCES = ("local", "world", "local_world_aligned")


def reference_name(reference) -> str:
    """Normalize a reference frame given as a string or a ``pinocchio.ReferenceFrame``."""
    if isinstance(reference, pin.ReferenceFrame):
        return {pin.LOCAL: "local", pin.WORLD: "world",
                pin.LOCAL_WORLD_ALIGNED: "local_world_aligned"}[reference]
    name = str(reference).lower()
    if name not in REFERENCES:
        raise ValueError(f"unknown reference frame {reference!r}; valid: {', '.join(REFERENCES)}")
    return name


@dataclass
class KinematicsData:
    """Per-joint results of a forward pass (index 0 is the universe)."""

    joints: list[JointInfo]
    liMi: list[SE3 | None]
    oMi: list[SE3]
    v: list[tuple] | None = None
    a: list[tuple] | None = None


def _zero3():
    return ca.DM.zeros(3, 1)


def forward_pass(model: pin.Model, q, v=None, a=None, gravity: bool = False) -> KinematicsData:
    """Placements and (optionally) local spatial velocities and accelerations of all joints.

    With ``gravity=True`` the root acceleration is ``-g`` (as in RNEA), which adds gravity to
    every joint acceleration; frame accelerations use ``gravity=False``.
    """
    joints = model_info(model)
    n = model.njoints
    liMi: list = [None] * n
    oMi: list = [SE3(ca.DM.eye(3), _zero3())] + [None] * (n - 1)
    vel = [(_zero3(), _zero3())] + [None] * (n - 1) if v is not None else None
    acc = None
    if a is not None:
        a0 = (-ca.DM(np.asarray(model.gravity.linear).reshape(3, 1)), _zero3()) if gravity \
            else (_zero3(), _zero3())
        acc = [a0] + [None] * (n - 1)
    for J in joints:
        i = J.index
        M = J.placement * joint_transform(J.kind, q[J.idx_q:J.idx_q + J.nq])
        liMi[i] = M
        oMi[i] = oMi[J.parent] * M
        if vel is None:
            continue
        vJ = joint_motion(J.kind, v[J.idx_v:J.idx_v + J.nv])
        vp = M.act_inv_motion(*vel[J.parent])
        vi = (vp[0] + vJ[0], vp[1] + vJ[1])
        vel[i] = vi
        if acc is None:
            continue
        aJ = joint_motion(J.kind, a[J.idx_v:J.idx_v + J.nv])
        ap = M.act_inv_motion(*acc[J.parent])
        cv, cw = motion_cross_motion(vi[0], vi[1], vJ[0], vJ[1])
        acc[i] = (ap[0] + aJ[0] + cv, ap[1] + aJ[1] + cw)
    return KinematicsData(joints, liMi, oMi, vel, acc)


def _frame_placement(kin: KinematicsData, model: pin.Model, frame) -> tuple[int, SE3, SE3]:
    joint, iMf = frame_parent_and_placement(model, frame)
    return joint, iMf, kin.oMi[joint] * iMf


def _express(vl, wl, oMf: SE3, reference: str):
    """Re-express a local (frame) spatial motion in ``reference``."""
    if reference == "local":
        return vl, wl
    if reference == "world":
        return oMf.act_motion(vl, wl)
    return ca.mtimes(oMf.R, vl), ca.mtimes(oMf.R, wl)


@numeric_or_symbolic(1)
def forward_kinematics(model: pin.Model, q) -> list[tuple]:
    """World placements ``(R, p)`` of every joint (Pinocchio's ``data.oMi``)."""
    return [tuple(M) for M in forward_pass(model, q).oMi]


@numeric_or_symbolic(1)
def frame_placement(model: pin.Model, q, frame) -> tuple:
    """World placement ``(R, p)`` of a frame (Pinocchio's ``updateFramePlacement``)."""
    kin = forward_pass(model, q)
    return tuple(_frame_placement(kin, model, frame)[2])


@numeric_or_symbolic(2)
def frame_velocity(model: pin.Model, q, v, frame, reference="local"):
    """Spatial velocity ``[v; ω]`` of a frame (Pinocchio's ``getFrameVelocity``)."""
    reference = reference_name(reference)
    kin = forward_pass(model, q, v)
    joint, iMf, oMf = _frame_placement(kin, model, frame)
    vl, wl = iMf.act_inv_motion(*kin.v[joint])
    return ca.vertcat(*_express(vl, wl, oMf, reference))


@numeric_or_symbolic(3)
def frame_acceleration(model: pin.Model, q, v, a, frame, reference="local", classical=False):
    """Spatial (or, with ``classical=True``, classical) acceleration of a frame.

    The classical acceleration is the second derivative of the frame origin's position: the
    spatial one plus ``ω × v`` (Pinocchio's ``getFrameClassicalAcceleration``).
    """
    reference = reference_name(reference)
    kin = forward_pass(model, q, v, a)
    joint, iMf, oMf = _frame_placement(kin, model, frame)
    vel = _express(*iMf.act_inv_motion(*kin.v[joint]), oMf, reference)
    acc = _express(*iMf.act_inv_motion(*kin.a[joint]), oMf, reference)
    lin = acc[0] + ca.cross(vel[1], vel[0]) if classical else acc[0]
    return ca.vertcat(lin, acc[1])


def jacobian_columns(model: pin.Model, kin: KinematicsData, joint: int, oMf: SE3, reference: str):
    """6×nv Jacobian of the point ``oMf`` rigidly attached to ``joint``."""
    blocks = [ca.DM.zeros(6, 1)] * model.nv
    infos = {J.index: J for J in kin.joints}
    fMo = oMf.inverse()
    for j in support(model, joint):
        J = infos[j]
        oMj = kin.oMi[j]
        X = (fMo * oMj) if reference != "world" else oMj
        for c in range(J.nv):
            s = J.S[:, c]
            vl, wl = X.act_motion(ca.DM(s[:3]), ca.DM(s[3:]))
            if reference == "local_world_aligned":
                vl, wl = ca.mtimes(oMf.R, vl), ca.mtimes(oMf.R, wl)
            blocks[J.idx_v + c] = ca.vertcat(vl, wl)
    return ca.horzcat(*blocks)


@numeric_or_symbolic(1)
def frame_jacobian(model: pin.Model, q, frame, reference="local"):
    """6×nv Jacobian of a frame's spatial velocity (Pinocchio's ``computeFrameJacobian``)."""
    reference = reference_name(reference)
    kin = forward_pass(model, q)
    joint, _, oMf = _frame_placement(kin, model, frame)
    return jacobian_columns(model, kin, joint, oMf, reference)
