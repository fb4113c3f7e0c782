"""Forward kinematics along a solution: CoM and sole placements at every knot.

The stability analysis, the figures and the report all need the same few kinematic
quantities per knot; they are computed once here, with Pinocchio (the numerical oracle),
from the solution's states.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from rh5opt.util.errors import unknown_name_error


@dataclass(frozen=True)
class KnotKinematics:
    """Kinematics of every knot of a trajectory.

    ``com (K, 3)`` centre of mass in the world frame; ``sole_positions (K, n_soles, 3)``
    and ``sole_rotations (K, n_soles, 3, 3)`` the placements of the sole frames (world
    frame, columns of a rotation are the sole's axes; column 2 is the sole normal);
    ``mass`` the robot's total mass (kg).
    """

    soles: tuple[str, ...]
    com: np.ndarray
    sole_positions: np.ndarray
    sole_rotations: np.ndarray
    mass: float


def split_states(model: pin.Model, xs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split states (K, nq+nv) into configurations (K, nq) and velocities (K, nv)."""
    xs = np.asarray(xs, dtype=float)
    if xs.ndim != 2 or xs.shape[1] != model.nq + model.nv:
        raise ValueError(
            f"states have shape {xs.shape}, but model {model.name!r} needs nx = nq + nv = "
            f"{model.nq} + {model.nv} = {model.nq + model.nv} columns"
        )
    return xs[:, : model.nq], xs[:, model.nq :]


def frame_ids(model: pin.Model, frames: Sequence[str]) -> list[int]:
    """Look frame names up in ``model``; ValueError with close names if one is unknown."""
    ids = []
    names = [f.name for f in model.frames]
    for frame in frames:
        if not model.existFrame(frame):
            raise unknown_name_error("frame", frame, names, context=f"model {model.name!r}")
        ids.append(model.getFrameId(frame))
    return ids


def compute_kinematics(model: pin.Model, xs: np.ndarray, soles: Sequence[str]) -> KnotKinematics:
    """Centre of mass and sole placements at every state of ``xs``."""
    qs, _ = split_states(model, xs)
    ids = frame_ids(model, soles)
    data = model.createData()
    k_count = qs.shape[0]
    com = np.empty((k_count, 3))
    positions = np.empty((k_count, len(ids), 3))
    rotations = np.empty((k_count, len(ids), 3, 3))
    for k, q in enumerate(qs):
        com[k] = pin.centerOfMass(model, data, q, False)
        pin.updateFramePlacements(model, data)  # centerOfMass ran forwardKinematics on q
        for i, fid in enumerate(ids):
            placement = data.oMf[fid]
            positions[k, i] = placement.translation
            rotations[k, i] = placement.rotation
    return KnotKinematics(
        soles=tuple(soles),
        com=com,
        sole_positions=positions,
        sole_rotations=rotations,
        mass=float(pin.computeTotalMass(model)),
    )
