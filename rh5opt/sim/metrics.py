"""What a simulation is judged by, computed from its :class:`~rh5opt.sim.log.SimLog`.

All errors are simulated minus planned at the same time, over the simulated span (up to a
fall, if any):

- base position error per axis: largest magnitude, RMS and signed range (m);
- base orientation error: angle of ``R_planᵀ R_sim`` (rad), largest and RMS;
- joint tracking error per joint: RMS and largest magnitude (rad);
- foot slip: the largest horizontal travel of a sole origin while its foot stays loaded
  (normal force above :data:`~rh5opt.sim.log.LOADED_FORCE`), from where it was when the
  load began (m);
- CoP per foot: largest distance outside the foot rectangle (0 when always inside),
  smallest margin to its edges (m, positive inside) and RMS distance to the planned CoP
  while both are loaded; normal force RMS error (N);
- torque saturation: time each joint spends at its effort limit (s); time above its
  velocity limit (s), which the motors are not modelled to enforce.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from rh5opt.analysis.stability import rectangle_margin
from rh5opt.sim.log import LOADED_FORCE, SimLog


def _rms(x: np.ndarray, axis: int = 0) -> np.ndarray:
    return np.sqrt(np.mean(np.square(x), axis=axis)) if x.shape[axis] else np.zeros(x.shape[1 - axis])


def _nan_rms(x: np.ndarray) -> float | None:
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x**2))) if x.size else None


def foot_slip(log: SimLog, foot: int) -> float:
    """Largest horizontal slip of one sole while loaded (see the module docstring)."""
    loaded = log.foot_wrench[:, foot, 2] > LOADED_FORCE
    worst, start = 0.0, None
    for k in range(loaded.shape[0]):
        if loaded[k] and start is None:
            start = log.sole_position[k + 1, foot, :2]
        elif not loaded[k]:
            start = None
        if start is not None:
            worst = max(worst, float(np.linalg.norm(log.sole_position[k + 1, foot, :2] - start)))
    return worst


def compute_metrics(log: SimLog, foot_size: tuple[float, float] | None, effort: np.ndarray,
                    velocity_limit: np.ndarray, dt: float) -> dict[str, Any]:
    """The metrics of the module docstring, as JSON-able values."""
    base_err = log.q[:, :3] - log.q_ref[:, :3]
    r_sim = Rotation.from_quat(log.q[:, 3:7])
    r_ref = Rotation.from_quat(log.q_ref[:, 3:7])
    angle = (r_ref.inv() * r_sim).magnitude()
    joint_err = log.q[:, 7:] - log.q_ref[:, 7:]
    names = [str(n) for n in log.joint_names]
    feet: dict[str, Any] = {}
    for i, sole in enumerate(str(s) for s in log.soles):
        local = log.cop[:, i]
        loaded = np.all(np.isfinite(local), axis=1)
        if foot_size is None:  # point contacts: no rectangle, the CoP is the contact point
            margins = np.zeros(0)
        else:
            margins = (rectangle_margin(local[loaded], 0.5 * foot_size[0], 0.5 * foot_size[1])
                       if loaded.any() else np.zeros(0))
        both = loaded & np.all(np.isfinite(log.cop_ref_world[:, i]), axis=1)
        cop_error = np.linalg.norm(log.cop_world[both, i] - log.cop_ref_world[both, i], axis=1)
        feet[sole] = {
            "max_cop_outside_m": float(max(0.0, -margins.min())) if margins.size else 0.0,
            "min_cop_margin_m": float(margins.min()) if margins.size else None,
            "cop_error_rms_m": _nan_rms(cop_error),
            "normal_force_error_rms_N": float(_rms(log.foot_wrench[:, i, 2] - log.foot_wrench_ref[:, i, 2], 0))
            if log.foot_wrench.shape[0] else 0.0,
            "loaded_s": float(loaded.sum() * dt),
            "max_slip_m": foot_slip(log, i),
        }
    over_velocity = np.abs(log.v[1:, 6:]) > velocity_limit
    return {
        "base_position_error_max_m": np.abs(base_err).max(axis=0).tolist(),
        "base_position_error_rms_m": _rms(base_err).tolist(),
        "base_position_error_range_m": np.stack([base_err.min(axis=0), base_err.max(axis=0)], axis=1).tolist(),
        "base_orientation_error_max_rad": float(angle.max()),
        "base_orientation_error_rms_rad": float(_rms(angle[:, None])[0]),
        "joint_rms_rad": dict(zip(names, _rms(joint_err).tolist(), strict=True)),
        "joint_max_rad": dict(zip(names, np.abs(joint_err).max(axis=0).tolist(), strict=True)),
        "max_foot_slip_m": max((f["max_slip_m"] for f in feet.values()), default=0.0),
        "max_cop_outside_m": max((f["max_cop_outside_m"] for f in feet.values()), default=0.0),
        "feet": feet,
        "torque_saturation_s": dict(zip(names, (log.saturated.sum(axis=0) * dt).tolist(), strict=True)),
        "velocity_limit_exceeded_s": dict(zip(names, (over_velocity.sum(axis=0) * dt).tolist(), strict=True)),
    }
