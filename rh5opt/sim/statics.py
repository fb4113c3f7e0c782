"""Quasi-static standing: the torques and sole wrenches that hold a posture still.

Standing still on both soles, gravity ``g(q)`` is balanced by the joint torques and the
sole wrenches: ``g(q) = Sᵀτ + Σ_i J_iᵀ w_i`` (J_i the sole frames' Jacobians in
LOCAL_WORLD_ALIGNED, w_i the wrenches at the sole origins). The six base rows fix the total
wrench; the split between the soles is the least-norm one (for a symmetric posture an
equal split), and τ follows from the joint rows.

:func:`standing_solution` wraps that into a :class:`~rh5opt.results.solution.Solution` that holds
the nominal posture: what the standing tests of the simulators run.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pinocchio as pin


def quasi_static_wrenches_and_torques(model: pin.Model, q: np.ndarray, soles: Sequence[str]
                                      ) -> tuple[np.ndarray, np.ndarray]:
    """``(wrenches (n_soles, 6), torques (nv − 6,))`` that hold ``q`` still on ``soles``."""
    data = model.createData()
    pin.computeJointJacobians(model, data, q)
    pin.framesForwardKinematics(model, data, q)
    gravity = pin.computeGeneralizedGravity(model, data, q)
    jac = np.vstack([pin.getFrameJacobian(model, data, model.getFrameId(s), pin.LOCAL_WORLD_ALIGNED)
                     for s in soles])
    wrenches = np.linalg.lstsq(jac[:, :6].T, gravity[:6], rcond=None)[0]
    torques = gravity[6:] - jac[:, 6:].T @ wrenches
    return wrenches.reshape(len(soles), 6), torques


def standing_solution(robot: Any, duration: float = 2.0, dt: float = 0.03, *, mu: float = 0.7):
    """A :class:`~rh5opt.results.solution.Solution` that stands in ``robot``'s nominal posture
    ``robot.x0`` for ``duration`` s on both soles with quasi-static torques (knots every
    ``dt`` s). ``robot`` is an ``rh5opt.robot.Robot``; its ``robot_spec`` is rebuilt from
    its name and variant (and ``mu`` stored in ``info``)."""
    from rh5opt.results.solution import Solution

    if not duration > 0 or not dt > 0:
        raise ValueError(f"duration and dt must be positive, got {duration}, {dt}")
    n = int(round(duration / dt))
    wrenches, torques = quasi_static_wrenches_and_torques(robot.model, robot.q0, robot.soles)
    times = np.arange(n + 1) * (duration / n)
    return Solution(
        case="standing",
        robot_spec={"name": robot.name, "variant": robot.variant, "soles": list(robot.soles),
                    "foot_size": list(robot.foot_size)},
        times=times,
        xs=np.tile(robot.x0, (n + 1, 1)),
        us=np.tile(torques, (n, 1)),
        knot_kinds=["contact"] * n + ["terminal"],
        contacts=np.ones((n + 1, len(robot.soles)), dtype=bool),
        wrenches=np.tile(wrenches, (n + 1, 1, 1)),
        status="converged",
        converged=True,
        cost=0.0,
        info={"mu": float(mu), "standing": True},
    )
