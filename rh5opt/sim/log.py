"""The 1 kHz log of a simulation, and the foot quantities derived from its contacts.

Sample ``k`` is the state at ``t[k]``; step ``k`` is the interval [t[k], t[k+1]): the
torques applied over it and the ground forces that acted during it (reported after it).
The loop records only what the engine reports (:class:`LogBuilder`); the feet's wrenches
and CoPs are derived afterwards (:func:`derive_feet`), so that the real-time factor
measures the simulation, not its analysis.

Foot wrenches are at the sole origins in world-aligned axes, like the plan's. The CoP of a
foot is the point of the ground where its contact forces have no horizontal moment (the
normal-force-weighted mean of its contact points on the flat ground), given on the ground
(world x, y) and in the sole's own x, y axes relative to the sole origin; NaN while the
foot carries at most :data:`LOADED_FORCE` of normal force. The planned CoP follows from the
planned sole wrench by the same definition (thesis Eq. 2.4 on the floor).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
import pinocchio as pin

from rh5opt.util.atomic import atomic_output

#: Normal force (N) above which a foot counts as loaded (its CoP and slip are measured).
LOADED_FORCE = 20.0


@dataclass
class SimLog:
    """Arrays of one simulation (see the module docstring). Shapes: K steps, K+1 samples,
    J joints, F feet, P contact points over the whole run."""

    t: np.ndarray                 # (K+1,)
    q: np.ndarray                 # (K+1, nq) simulated
    v: np.ndarray                 # (K+1, nv)
    q_ref: np.ndarray             # (K+1, nq) planned (the reference at the same times)
    v_ref: np.ndarray             # (K+1, nv)
    tau: np.ndarray               # (K, J) applied torques (explicit part)
    saturated: np.ndarray         # (K, J) bool
    tau_ref: np.ndarray           # (K, J) planned torques
    push: np.ndarray              # (K, 3) push force on the base, N
    contact_step: np.ndarray      # (P,) step of each contact point
    contact_foot: np.ndarray      # (P,) its sole index, −1 for any other link
    contact_position: np.ndarray  # (P, 3) on the ground, world
    contact_force: np.ndarray     # (P, 3) ground on robot, world
    foot_wrench: np.ndarray       # (K, F, 6) simulated
    foot_wrench_ref: np.ndarray   # (K, F, 6) planned
    foot_contacts: np.ndarray     # (K, F) number of contact points
    cop: np.ndarray               # (K, F, 2) simulated CoP in the sole's axes (NaN unloaded)
    cop_world: np.ndarray         # (K, F, 2) simulated CoP on the ground, world x, y
    cop_ref_world: np.ndarray     # (K, F, 2) planned CoP on the ground, world x, y (NaN unloaded)
    sole_position: np.ndarray     # (K+1, F, 3) simulated sole origins
    sole_position_ref: np.ndarray  # (K+1, F, 3) planned sole origins
    sole_yaw: np.ndarray          # (K+1, F) simulated sole headings, rad
    joint_names: np.ndarray       # (J,)
    soles: np.ndarray             # (F,)

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the log as NPZ, atomically."""
        with atomic_output(path) as tmp:
            with open(tmp, "wb") as stream:
                np.savez(stream, **{f.name: getattr(self, f.name) for f in fields(self)})
        return Path(path)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> SimLog:
        with np.load(path, allow_pickle=False) as stored:
            return cls(**{f.name: stored[f.name] for f in fields(cls)})


class LogBuilder:
    """Collects what a simulation loop sees, step by step."""

    def __init__(self, capacity: int, nq: int, nv: int, n_joints: int) -> None:
        k = capacity
        self.t = np.zeros(k + 1)
        self.q, self.v = np.zeros((k + 1, nq)), np.zeros((k + 1, nv))
        self.tau = np.zeros((k, n_joints))
        self.saturated = np.zeros((k, n_joints), dtype=bool)
        self.push = np.zeros((k, 3))
        self._contacts: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]] = []

    def contacts(self, step: int, feet: np.ndarray, positions: np.ndarray, forces: np.ndarray) -> None:
        if feet.size:
            self._contacts.append((step, feet, positions, forces))

    def raw_contacts(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        if not self._contacts:
            return np.zeros(0, int), np.zeros(0, int), np.zeros((0, 3)), np.zeros((0, 3))
        steps = np.concatenate([np.full(len(f), s) for s, f, _, _ in self._contacts])
        return (steps, np.concatenate([f for _, f, _, _ in self._contacts]),
                np.concatenate([p for _, _, p, _ in self._contacts]),
                np.concatenate([f for _, _, _, f in self._contacts]))


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1], a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                     a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]], axis=1)


def sole_placements(model: pin.Model, soles, qs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Positions (K, F, 3) and rotations (K, F, 3, 3) of the sole frames along ``qs``."""
    data = model.createData()
    frames = [model.getFrameId(s) for s in soles]
    positions = np.zeros((qs.shape[0], len(frames), 3))
    rotations = np.zeros((qs.shape[0], len(frames), 3, 3))
    for k, q in enumerate(qs):
        pin.framesForwardKinematics(model, data, q)
        for i, f in enumerate(frames):
            positions[k, i], rotations[k, i] = data.oMf[f].translation, data.oMf[f].rotation
    return positions, rotations


def build_log(builder: LogBuilder, samples: int, reference, model, joint_names, soles) -> SimLog:
    """The :class:`SimLog` of the first ``samples`` samples of a run, with the feet's
    wrenches and CoPs derived from the raw contacts (see the module docstring)."""
    n, m, feet = samples, samples - 1, len(soles)
    q = builder.q[:n]
    steps, foot, positions, forces = builder.raw_contacts()
    sole_pos, sole_rot = sole_placements(model, soles, q)
    ref_pos, _ = sole_placements(model, soles, reference.q[:n])

    wrench = np.zeros((m, feet, 6))
    count = np.zeros((m, feet), dtype=int)
    weighted = np.zeros((m, feet, 3))
    on_foot = foot >= 0
    s, f = steps[on_foot], foot[on_foot]
    p, force = positions[on_foot], forces[on_foot]
    # The forces of step k act on the configuration reached at its end, sample k + 1.
    lever = p - sole_pos[s + 1, f]
    np.add.at(wrench, (s, f, slice(0, 3)), force)
    np.add.at(wrench, (s, f, slice(3, 6)), _cross(lever, force))
    np.add.at(count, (s, f), 1)
    np.add.at(weighted, (s, f), force[:, 2:3] * p)
    normal = wrench[..., 2]
    loaded = normal > LOADED_FORCE
    cop_world = np.full((m, feet, 3), np.nan)
    cop_world[loaded] = weighted[loaded] / normal[loaded][:, None]
    relative = cop_world - sole_pos[1:]
    cop_local = np.einsum("kfji,kfj->kfi", sole_rot[1:], relative)[..., :2]

    planned = np.asarray(reference.wrenches[:m], dtype=float)
    planned_loaded = np.asarray(reference.contacts[:m], bool) & (planned[..., 2] > LOADED_FORCE)
    cop_ref = np.full((m, feet, 2), np.nan)
    with np.errstate(divide="ignore", invalid="ignore"):
        offset = np.stack([-planned[..., 4], planned[..., 3]], axis=-1) / planned[..., 2:3]
    cop_ref[planned_loaded] = (ref_pos[:m, :, :2] + offset)[planned_loaded]
    yaw = np.arctan2(sole_rot[..., 1, 0], sole_rot[..., 0, 0])
    return SimLog(
        t=builder.t[:n], q=q, v=builder.v[:n], q_ref=np.array(reference.q[:n]), v_ref=np.array(reference.v[:n]),
        tau=builder.tau[:m], saturated=builder.saturated[:m], tau_ref=np.array(reference.tau[:m]),
        push=builder.push[:m], contact_step=steps, contact_foot=foot, contact_position=positions,
        contact_force=forces, foot_wrench=wrench, foot_wrench_ref=np.where(np.isfinite(planned), planned, 0.0),
        foot_contacts=count, cop=cop_local, cop_world=cop_world[..., :2], cop_ref_world=cop_ref,
        sole_position=sole_pos, sole_position_ref=ref_pos, sole_yaw=yaw,
        joint_names=np.array(joint_names), soles=np.array(soles),
    )
