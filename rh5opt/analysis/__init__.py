"""Post-solve analysis: balance (CoP, ZMP, FCoM, stability class), hardware limits and
how closely the CoM and swing-foot targets were tracked.

:func:`analyze` runs both on a :class:`~rh5opt.results.solution.Solution` for an
``rh5opt.robot.Robot``; the functions of :mod:`.stability`, :mod:`.limits` and
:mod:`.kinematics` take plain Pinocchio models, frame names and arrays instead.

A robot with point contacts (a quadruped's feet; see ``rh5opt.robot.ContactFrame``) or
without two soles is judged per contact by :mod:`.points` (friction, unilaterality, the
support polygon of all contacts in touch): its :class:`Analysis` holds a
:class:`~rh5opt.analysis.points.PointContactReport` as ``stability`` and kinematics over
every contact frame, in the order of the solution's contact columns; limits and tracking
are the biped's.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from rh5opt.analysis.kinematics import KnotKinematics, compute_kinematics, split_states
from rh5opt.analysis.limits import JointLimits, LimitsReport, check_limits
from rh5opt.analysis.points import PointContactReport, analyze_point_contacts
from rh5opt.analysis.stability import StabilityReport, analyze_stability
from rh5opt.analysis.tracking import TrackingReport, analyze_tracking
from rh5opt.results.solution import Solution

__all__ = [
    "Analysis",
    "JointLimits",
    "KnotKinematics",
    "LimitsReport",
    "PointContactReport",
    "StabilityReport",
    "TrackingReport",
    "analyze",
    "analyze_stability",
    "analyze_tracking",
    "check_limits",
    "check_robot_matches",
    "compute_kinematics",
    "contact_frame_names",
    "force_points",
    "on_point_contacts",
    "split_states",
]


@dataclass(frozen=True)
class Analysis:
    """Everything the report derives from a solution: kinematics, balance, limits, tracking.

    ``stability`` is the biped's :class:`StabilityReport` (soles and CoPs) or, for a robot on
    point contacts, a :class:`PointContactReport` (per-contact friction and unilaterality,
    support polygon of all contacts); ``kinematics.soles`` are then all the contact frames."""

    kinematics: KnotKinematics
    stability: StabilityReport | PointContactReport
    limits: LimitsReport
    joint_limits: JointLimits
    tracking: TrackingReport | None = None

    def to_dict(self) -> dict[str, Any]:
        out = {"stability": self.stability.to_dict(), "limits": self.limits.to_dict()}
        if self.tracking is not None:
            out["tracking"] = self.tracking.to_dict()
        return out


def on_point_contacts(robot: Any) -> bool:
    """Whether ``robot`` is judged per point contact (:mod:`.points`): it declares a point
    contact, or not the biped's two soles."""
    contacts = tuple(getattr(robot, "contact_frames", ()) or ())
    return bool(contacts) and (any(c.kind == "point" for c in contacts) or not robot.soles)


def contact_frame_names(robot: Any) -> tuple[str, ...]:
    """The frames of the solution's contact columns: a biped's two soles, else every
    declared contact's frame (in the robot's order)."""
    if on_point_contacts(robot):
        return tuple(c.frame for c in robot.contact_frames)
    return tuple(robot.soles)


def force_points(solution: Solution, analysis: Analysis) -> Any:
    """``(K, n, 3)`` where each contact's force acts, world frame, NaN where it does not press
    (normal force at most the tensile tolerance, 1 N): a sole's CoP
    (``StabilityReport.cop_world``), a point contact's own position."""
    import numpy as np

    from rh5opt.analysis.stability import MIN_NORMAL_FORCE

    stability = analysis.stability
    if isinstance(stability, StabilityReport):
        return stability.cop_world
    normal = np.nan_to_num(solution.wrenches[..., 2], nan=0.0)
    pressing = solution.contacts & (normal > MIN_NORMAL_FORCE)
    return np.where(pressing[..., None], analysis.kinematics.sole_positions, np.nan)


def check_robot_matches(solution: Solution, robot: Any) -> None:
    """Raise a ValueError if ``solution`` was not computed for ``robot``'s model."""
    model = robot.model
    points = on_point_contacts(robot)
    if not points and (not robot.soles or not robot.foot_size):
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
    if points and solution.n_soles != len(robot.contact_frames):
        raise ValueError(
            f"solution has {solution.n_soles} contacts, the robot {len(robot.contact_frames)}: "
            f"{', '.join(robot.contact_names)}"
        )
    if not points and solution.n_soles != len(robot.soles):
        raise ValueError(
            f"solution has {solution.n_soles} soles, the robot {len(robot.soles)}: {robot.soles}"
        )


def analyze(solution: Solution, robot: Any, *, friction_facets: int | None = None,
            friction_inner: bool | None = None) -> Analysis:
    """Balance and limit analysis of ``solution`` for an ``rh5opt.robot.Robot``.

    Uses the robot's model, sole frames (in the order of the solution's contact columns),
    foot size and limit arrays; a robot on point contacts (:func:`on_point_contacts`) is
    judged per contact with the linearized cone of ``friction_facets`` facets (inner or not)
    the plan used (default: the solution's ``info``, else 4 outer facets).
    """
    check_robot_matches(solution, robot)
    if on_point_contacts(robot):
        info = solution.info if isinstance(solution.info, dict) else {}
        facets = int(info.get("friction_facets", 4) if friction_facets is None else friction_facets)
        inner = bool(info.get("friction_inner", False) if friction_inner is None else friction_inner)
        kinematics = compute_kinematics(robot.model, solution.xs,
                                        [c.frame for c in robot.contact_frames])
        stability = analyze_point_contacts(solution, robot, facets, inner)
    else:
        kinematics = compute_kinematics(robot.model, solution.xs, list(robot.soles))
        stability = analyze_stability(solution, kinematics, robot.foot_size, model=robot.model)
    joint_limits = JointLimits.from_robot(robot)
    limits = check_limits(solution, robot.model, joint_limits)
    tracking = analyze_tracking(solution, kinematics)
    return Analysis(
        kinematics=kinematics, stability=stability, limits=limits, joint_limits=joint_limits, tracking=tracking
    )
