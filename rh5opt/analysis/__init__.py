"""Post-solve analysis: balance (CoP, ZMP, FCoM, stability class), hardware limits and
how closely the CoM and swing-foot targets were tracked.

:func:`analyze` runs both on a :class:`~rh5opt.results.solution.Solution` for an
``rh5opt.robot.Robot``; the functions of :mod:`.stability`, :mod:`.limits` and
:mod:`.kinematics` take plain Pinocchio models, frame names and arrays instead.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from rh5opt.analysis.kinematics import KnotKinematics, compute_kinematics, split_states
from rh5opt.analysis.limits import JointLimits, LimitsReport, check_limits
from rh5opt.analysis.stability import StabilityReport, analyze_stability
from rh5opt.analysis.tracking import TrackingReport, analyze_tracking
from rh5opt.results.solution import Solution

__all__ = [
    "Analysis",
    "JointLimits",
    "KnotKinematics",
    "LimitsReport",
    "StabilityReport",
    "TrackingReport",
    "analyze",
    "analyze_stability",
    "analyze_tracking",
    "check_limits",
    "check_robot_matches",
    "compute_kinematics",
    "split_states",
]


@dataclass(frozen=True)
class Analysis:
    """Everything the report derives from a solution: kinematics, balance, limits, tracking."""

    kinematics: KnotKinematics
    stability: StabilityReport
    limits: LimitsReport
    joint_limits: JointLimits
    tracking: TrackingReport | None = None

    def to_dict(self) -> dict[str, Any]:
        out = {"stability": self.stability.to_dict(), "limits": self.limits.to_dict()}
        if self.tracking is not None:
            out["tracking"] = self.tracking.to_dict()
        return out


def check_robot_matches(solution: Solution, robot: Any) -> None:
    """Raise a ValueError if ``solution`` was not computed for ``robot``'s model."""
    model = robot.model
    if not robot.soles or not robot.foot_size:
        raise ValueError(
            f"robot {getattr(robot, 'name', '?')!r} declares no soles or foot size; the analysis needs both "
            f"(load it with soles=(left, right) and foot_size=(length, width))"
        )
    if solution.nx != model.nq + model.nv:
        raise ValueError(
            f"solution of case {solution.case!r} has states of size {solution.nx}, but the robot's model "
            f"has nq + nv = {model.nq + model.nv}; was it solved for another robot or variant? "
            f"(robot_spec {solution.robot_spec})"
        )
    if solution.nu != len(robot.actuated_joints):
        raise ValueError(
            f"solution has {solution.nu} controls, the robot {len(robot.actuated_joints)} actuated joints"
        )
    if solution.n_soles != len(robot.soles):
        raise ValueError(
            f"solution has {solution.n_soles} soles, the robot {len(robot.soles)}: {robot.soles}"
        )


def analyze(solution: Solution, robot: Any) -> Analysis:
    """Balance and limit analysis of ``solution`` for an ``rh5opt.robot.Robot``.

    Uses the robot's model, sole frames (in the order of the solution's contact columns),
    foot size and limit arrays.
    """
    check_robot_matches(solution, robot)
    kinematics = compute_kinematics(robot.model, solution.xs, list(robot.soles))
    stability = analyze_stability(solution, kinematics, robot.foot_size, model=robot.model)
    joint_limits = JointLimits.from_robot(robot)
    limits = check_limits(solution, robot.model, joint_limits)
    tracking = analyze_tracking(solution, kinematics)
    return Analysis(
        kinematics=kinematics, stability=stability, limits=limits, joint_limits=joint_limits, tracking=tracking
    )
