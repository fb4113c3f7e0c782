"""Read-only view of a ``pinocchio.Model`` in the form the symbolic algorithms use.

The view is derived from the model each time it is needed (a few dozen joints: microseconds);
it holds no state of its own, so the Pinocchio model stays the single source of truth.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import casadi as ca
import numpy as np
import pinocchio as pin

from rh5opt.util.errors import unknown_name_error
from rh5opt.symbolic.joints import JointKind, joint_kind, motion_subspace
from rh5opt.symbolic.spatial import SE3, Inertia


@dataclass(frozen=True)
class JointInfo:
    """One joint of the tree: its kind, parent, rest placement, body inertia and index ranges."""

    index: int
    name: str
    kind: JointKind
    parent: int
    placement: SE3
    inertia: Inertia
    idx_q: int
    idx_v: int
    armature: tuple[float, ...] = ()

    @property
    def nq(self) -> int:
        return self.kind.nq

    @property
    def nv(self) -> int:
        return self.kind.nv

    @cached_property
    def S(self) -> np.ndarray:
        return motion_subspace(self.kind)


def _se3(M: pin.SE3) -> SE3:
    return SE3(ca.DM(np.asarray(M.rotation)), ca.DM(np.asarray(M.translation).reshape(3, 1)))


def model_info(model: pin.Model) -> list[JointInfo]:
    """Joints 1 … njoints-1 of ``model`` (the universe joint 0 is left out)."""
    joints = []
    for i in range(1, model.njoints):
        Y = model.inertias[i]
        joints.append(
            JointInfo(
                index=i,
                name=model.names[i],
                kind=joint_kind(model.joints[i]),
                parent=model.parents[i],
                placement=_se3(model.jointPlacements[i]),
                inertia=Inertia(float(Y.mass), ca.DM(np.asarray(Y.lever).reshape(3, 1)),
                                ca.DM(np.asarray(Y.inertia))),
                idx_q=model.idx_qs[i],
                idx_v=model.idx_vs[i],
                armature=tuple(float(x) for x in
                               model.armature[model.idx_vs[i]:model.idx_vs[i] + model.nvs[i]]),
            )
        )
    return joints


def frame_index(model: pin.Model, frame: str | int) -> int:
    """Index of a frame given by name or index; a ``ValueError`` names unknown frames."""
    if isinstance(frame, (int, np.integer)):
        if not 0 <= int(frame) < model.nframes:
            raise ValueError(f"frame index {frame} out of range: the model has {model.nframes} frames")
        return int(frame)
    names = [f.name for f in model.frames]
    if frame not in names:
        raise unknown_name_error("frame", frame, names)
    return model.getFrameId(frame)


def frame_parent_and_placement(model: pin.Model, frame: str | int) -> tuple[int, SE3]:
    """The joint a frame is attached to and the frame's placement in that joint's frame."""
    f = model.frames[frame_index(model, frame)]
    return f.parentJoint, _se3(f.placement)


def support(model: pin.Model, joint: int) -> list[int]:
    """Joints from the root down to ``joint`` (inclusive), excluding the universe."""
    chain = []
    while joint > 0:
        chain.append(joint)
        joint = model.parents[joint]
    return chain[::-1]
