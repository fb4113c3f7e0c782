"""A plan on the whole robot: the joints its variant locked added back.

A solution is computed on a reduced model (e.g. RH5 ``fixed-arms`` plans 15 of its 32
joints; the arms and the head are locked). The robot itself, and a simulator, run every
joint, so the file they read must hold every joint:

- a locked joint keeps its locked posture (the value ``buildReducedModel`` froze it at)
  with zero velocity and zero acceleration;
- its torque is the one that holds it there while the planned motion happens: the row of
  the whole robot's inverse dynamics ``τ = RNEA(q, v, a, f_ext)`` for that joint, with the
  knot's acceleration ``a_k = (v_{k+1} − v_k)/dt_k`` (the planner's symplectic Euler step)
  and the soles' planned wrenches as external forces. The rows of the planned joints
  reproduce the planned torques (to the solver's dynamic consistency), and the base rows
  vanish: :func:`inverse_dynamics_residual` reports both, so a caller can check them.

Impulse knots (zero duration) and the final knot carry no torque, as in the solution.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

if TYPE_CHECKING:
    from rh5opt.results.solution import Solution


def full_model(urdf_path: str, reduced: pin.Model, locked: Sequence[str]) -> pin.Model:
    """The unreduced model of the URDF (free-flyer root), checked against ``reduced``.

    Raises ValueError when a joint of ``reduced`` or a ``locked`` joint is not in it.
    """
    model = pin.buildModelFromUrdf(str(urdf_path), pin.JointModelFreeFlyer())
    missing = [n for n in [*reduced.names[2:], *locked] if not model.existJointName(n)]
    if missing:
        raise ValueError(
            f"the URDF {urdf_path} has no joint(s) {', '.join(map(repr, missing))} of the planned robot"
        )
    return model


def whole_robot_states(
    xs: np.ndarray, reduced: pin.Model, full: pin.Model, locked_posture: Mapping[str, float]
) -> np.ndarray:
    """States (K, nq+nv) of the reduced model → states of the full model (locked joints at
    their posture, zero velocity)."""
    xs = np.atleast_2d(np.asarray(xs, dtype=float))
    out = np.zeros((xs.shape[0], full.nq + full.nv))
    out[:, :7] = xs[:, :7]
    out[:, full.nq : full.nq + 6] = xs[:, reduced.nq : reduced.nq + 6]
    for jid in range(2, reduced.njoints):
        target = full.getJointId(reduced.names[jid])
        out[:, full.idx_qs[target]] = xs[:, reduced.idx_qs[jid]]
        out[:, full.nq + full.idx_vs[target]] = xs[:, reduced.nq + reduced.idx_vs[jid]]
    for name, value in locked_posture.items():
        out[:, full.idx_qs[full.getJointId(name)]] = value
    return out


def _sole_forces(full: pin.Model, data: pin.Data, q: np.ndarray, soles: Sequence[str],
                 wrenches: np.ndarray) -> list[pin.Force]:
    """External forces per joint (joint frames) from sole wrenches (LOCAL_WORLD_ALIGNED at
    the sole origins); NaN wrenches (no contact) are skipped."""
    pin.framesForwardKinematics(full, data, q)
    fext = [pin.Force.Zero() for _ in range(full.njoints)]
    for sole, wrench in zip(soles, wrenches, strict=True):
        if not np.all(np.isfinite(wrench)):
            continue
        frame = full.frames[full.getFrameId(sole)]
        rotation = data.oMf[full.getFrameId(sole)].rotation
        local = pin.Force(rotation.T @ wrench[:3], rotation.T @ wrench[3:])
        fext[frame.parentJoint] += frame.placement.act(local)
    return fext


def inverse_dynamics_torques(solution: Solution, full: pin.Model, xs_full: np.ndarray,
                             soles: Sequence[str]) -> np.ndarray:
    """``RNEA`` of the whole robot at every knot with a control (rows (N, nv)); NaN rows where
    the knot has no control (impulse knots, zero-duration junctions)."""
    data = full.createData()
    nq = full.nq
    taus = np.full((solution.n_knots - 1, full.nv), np.nan)
    for k in range(solution.n_knots - 1):
        dt = solution.times[k + 1] - solution.times[k]
        if dt <= 0.0 or not np.all(np.isfinite(solution.us[k])):
            continue
        q, v, v_next = xs_full[k, :nq], xs_full[k, nq:], xs_full[k + 1, nq:]
        a = (v_next - v) / dt
        fext = _sole_forces(full, data, q, soles, np.where(solution.contacts[k][:, None],
                                                             solution.wrenches[k], np.nan))
        taus[k] = pin.rnea(full, data, q, v, a, fext)
    return taus


def inverse_dynamics_residual(solution: Solution, whole: Solution, reduced: pin.Model,
                              full: pin.Model) -> dict[str, float]:
    """How well the whole robot's inverse dynamics agree with the plan: the largest base
    wrench it leaves (N or N·m; 0 for a dynamically consistent plan) and the largest
    difference of its planned-joint rows from the plan's controls (N·m)."""
    taus = np.asarray(whole.info["inverse_dynamics"], dtype=float)
    rows = np.all(np.isfinite(taus), axis=1)
    if not rows.any():
        return {"base_wrench": 0.0, "planned_torques": 0.0}
    columns = [full.idx_vs[full.getJointId(reduced.names[j])] for j in range(2, reduced.njoints)]
    planned = np.abs(taus[rows][:, columns] - solution.us[rows])
    return {"base_wrench": float(np.abs(taus[rows, :6]).max()), "planned_torques": float(planned.max())}


def with_frames_of(full: pin.Model, reduced: pin.Model, frames: list[str]) -> pin.Model:
    """``full``, or a copy with each of ``frames`` it lacks (a contact offset from its frame,
    which the robot's model gained: :class:`rh5opt.robot.ContactFrame` ``offset``) added at
    the same place relative to the same parent frame."""
    missing = [f for f in frames if not full.existFrame(f)]
    if not missing:
        return full
    full = pin.Model(full)
    for name in missing:
        frame = reduced.frames[reduced.getFrameId(name)]
        parent = reduced.frames[frame.parentFrame]
        full_parent_id = full.getFrameId(parent.name)
        full_parent = full.frames[full_parent_id]
        placement = full_parent.placement * parent.placement.inverse() * frame.placement
        full.addFrame(pin.Frame(name, full_parent.parentJoint, full_parent_id, placement,
                                frame.type))
    return full


def whole_robot_solution(solution: Solution, robot: Any, full: pin.Model | None = None) -> tuple[Solution, pin.Model]:
    """``solution`` on every joint of ``robot``'s URDF, and that full model.

    ``robot`` is an ``rh5opt.robot.Robot`` (its ``model``, ``urdf_path``, ``soles`` and
    ``locked_posture`` are used). The planned joints keep the plan's own torques; the
    locked ones get the inverse-dynamics torques that hold them (see the module docstring).
    The whole inverse-dynamics rows (N, nv) are kept in ``info["inverse_dynamics"]``.
    """
    reduced = robot.model
    locked = dict(robot.locked_posture)
    full = full if full is not None else full_model(str(robot.urdf_path), reduced, list(locked))
    full = with_frames_of(full, reduced, list(robot.contact_frame_names))
    xs = whole_robot_states(solution.xs, reduced, full, locked)
    taus = inverse_dynamics_torques(solution, full, xs, list(robot.contact_frame_names))
    us = taus[:, 6:].copy()
    for jid in range(2, reduced.njoints):
        column = full.idx_vs[full.getJointId(reduced.names[jid])] - 6
        us[:, column] = solution.us[:, reduced.idx_vs[jid] - 6]
    info = dict(solution.info)
    info["inverse_dynamics"] = taus
    info["locked_joints"] = locked
    return replace(solution, xs=xs, us=us, info=info), full
