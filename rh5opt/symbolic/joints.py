"""Joint models: how a Pinocchio joint maps its coordinates to a placement and a velocity.

Supported: the free-flyer root, revolute joints about x/y/z or any unit axis, prismatic joints
along x/y/z or any unit axis. Every joint is described by its configuration size ``nq``, its
tangent size ``nv``, its placement ``M(q)`` relative to the joint frame at rest, and its motion
subspace ``S`` (constant in the joint frame for all supported types, so the bias ``Ṡ q̇`` is 0).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import pinocchio as pin

from rh5opt.symbolic.spatial import SE3, exp6, quaternion_to_rotation, skew

_AXES = {"X": (1.0, 0.0, 0.0), "Y": (0.0, 1.0, 0.0), "Z": (0.0, 0.0, 1.0)}


@dataclass(frozen=True)
class JointKind:
    """Kind of a joint: ``"free_flyer"``, ``"revolute"`` or ``"prismatic"``, with its axis."""

    kind: str
    axis: tuple[float, float, float] | None = None

    @property
    def nq(self) -> int:
        return 7 if self.kind == "free_flyer" else 1

    @property
    def nv(self) -> int:
        return 6 if self.kind == "free_flyer" else 1


def joint_kind(joint: pin.JointModel) -> JointKind:
    """Classify a Pinocchio joint model, or raise a ``ValueError`` naming the unsupported type."""
    name = joint.shortname()
    if name == "JointModelFreeFlyer":
        return JointKind("free_flyer")
    for prefix, kind in (("JointModelR", "revolute"), ("JointModelP", "prismatic")):
        if name in (prefix + "X", prefix + "Y", prefix + "Z"):
            return JointKind(kind, _AXES[name[-1]])
    if name in ("JointModelRevoluteUnaligned", "JointModelPrismaticUnaligned"):
        axis = np.asarray(joint.extract().axis, dtype=float).ravel()
        axis = tuple(float(a) for a in axis / np.linalg.norm(axis))
        return JointKind("revolute" if "Revolute" in name else "prismatic", axis)
    raise ValueError(
        f"unsupported joint type {name!r}: the symbolic layer handles JointModelFreeFlyer, "
        "JointModelR{X,Y,Z}, JointModelRevoluteUnaligned, JointModelP{X,Y,Z} and "
        "JointModelPrismaticUnaligned"
    )


def joint_transform(kind: JointKind, q: ca.SX | ca.DM) -> SE3:
    """Placement of the joint's child frame for joint coordinates ``q`` (size ``nq``)."""
    if kind.kind == "free_flyer":
        return SE3(quaternion_to_rotation(q[3:7]), q[0:3])
    axis = ca.DM(kind.axis)
    if kind.kind == "prismatic":
        return SE3(ca.DM.eye(3), axis * q[0])
    x, y, z = kind.axis
    c, s = ca.cos(q[0]), ca.sin(q[0])
    if kind.axis == (1.0, 0.0, 0.0):
        R = ca.vertcat(ca.horzcat(1, 0, 0), ca.horzcat(0, c, -s), ca.horzcat(0, s, c))
    elif kind.axis == (0.0, 1.0, 0.0):
        R = ca.vertcat(ca.horzcat(c, 0, s), ca.horzcat(0, 1, 0), ca.horzcat(-s, 0, c))
    elif kind.axis == (0.0, 0.0, 1.0):
        R = ca.vertcat(ca.horzcat(c, -s, 0), ca.horzcat(s, c, 0), ca.horzcat(0, 0, 1))
    else:
        K = skew(axis)
        R = ca.DM.eye(3) + s * K + (1 - c) * ca.mtimes(K, K)
    return SE3(R, ca.DM.zeros(3))


def motion_subspace(kind: JointKind) -> np.ndarray:
    """The constant 6×nv motion subspace ``S`` in the joint frame (rows: linear, angular)."""
    if kind.kind == "free_flyer":
        return np.eye(6)
    S = np.zeros((6, 1))
    if kind.kind == "revolute":
        S[3:, 0] = kind.axis
    else:
        S[:3, 0] = kind.axis
    return S


def joint_motion(kind: JointKind, qd: ca.SX | ca.DM) -> tuple[ca.SX, ca.SX]:
    """The spatial motion ``S·q̇`` as a (linear, angular) pair."""
    if kind.kind == "free_flyer":
        return qd[0:3], qd[3:6]
    axis = ca.DM(kind.axis)
    if kind.kind == "revolute":
        return ca.DM.zeros(3), axis * qd[0]
    return axis * qd[0], ca.DM.zeros(3)


def joint_integrate(kind: JointKind, q: ca.SX, v: ca.SX) -> ca.SX:
    """``q ⊕ v`` for one joint: the SE(3) exponential for the free-flyer, a sum otherwise."""
    if kind.kind != "free_flyer":
        return q + v
    M0 = joint_transform(kind, q)
    M1 = M0 * exp6(v[0:3], v[3:6])
    from rh5opt.symbolic.spatial import rotation_to_quaternion

    quat = rotation_to_quaternion(M1.R)
    # Keep the hemisphere of the input quaternion, as Pinocchio does, so that integrating a
    # small step never flips the sign of every coordinate.
    quat = ca.if_else(ca.dot(quat, q[3:7]) < 0, -quat, quat)
    return ca.vertcat(M1.p, quat)
