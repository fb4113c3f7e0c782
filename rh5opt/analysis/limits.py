"""Hardware limits along a solution, in the semantics of the thesis' Table 5.4.

For every actuated joint: are its position, velocity and torque limits respected at every
knot, and by how much are they exceeded; and does its torque sit at the limit for longer
than :data:`SATURATION_MIN_DURATION` (50 ms), which a real actuator cannot necessarily
sustain. Per category the table entry is

- ``"✓"`` — every joint within its limits;
- ``"(✓)"`` — (torques only) within the limits, but some torque saturated for > 50 ms;
- ``"✗ n"`` — n joints exceed the limit.

Tolerances: a value *exceeds* a limit when it passes it by more than
:data:`EXCESS_RTOL` × max(1, |limit|) (1e-9: float noise of a solver that clips exactly to
its bounds does not count); for a plan solved with hard constraints (its solution's
``info["constraint_tolerance"]``, the augmented-Lagrangian loop's ``th_viol``), a position or
velocity passes its limit only beyond that tolerance too, in the constraint's own unit (rad,
m, rad/s, m/s): the solve holds its joint-limit rows to it, and an optimum on a limit sits
there within it (J1 at 5 cm with free ground timing: velocities 1e-8 rad/s past theirs).
Torques are box bounds of the solver, held exactly. A torque is *saturated* when |τ| ≥ (1 − :data:`SATURATION_RTOL`)
× effort limit, with SATURATION_RTOL = 1e-3 (0.1 %: a box-constrained solver sits on its
bound up to its tolerance) and the sign held. Saturation time follows the discrete
model: the control u_k acts over [t_k, t_{k+1}), so a run of consecutive saturated knots
a..b lasts t_{b+1} − t_a; impulse knots (no duration, no torque) neither break nor extend
a run. A run counts when it lasts longer than 50 ms (by more than 1e-9 s).

Velocities and positions are checked at every knot (before and after each impact);
torques at every knot that has one.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import pinocchio as pin

from rh5opt.analysis.kinematics import split_states
from rh5opt.util.errors import unknown_name_error
from rh5opt.results.solution import Solution

#: Torque saturation must last longer than this (s) to be flagged "(✓)" (thesis Table 5.4).
SATURATION_MIN_DURATION = 0.050
#: |τ| ≥ (1 − SATURATION_RTOL)·limit counts as "at the limit".
SATURATION_RTOL = 1e-3
#: Excess below EXCESS_RTOL·max(1, |limit|) is float noise, not a violation.
EXCESS_RTOL = 1e-9
_DURATION_EPS = 1e-9

RESPECTED = "✓"
SATURATED = "(✓)"
EXCEEDED = "✗"


@dataclass(frozen=True)
class JointLimits:
    """Limits of the actuated joints, in the order of the solution's control columns.

    ``q_index``/``v_index``: each joint's index in q and in v. Arrays have one entry per
    joint; ±inf means "no limit" (Pinocchio's ±1.8e308 placeholders are mapped to ±inf).
    """

    names: tuple[str, ...]
    q_index: np.ndarray
    v_index: np.ndarray
    lower_position: np.ndarray
    upper_position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray

    @classmethod
    def from_model(
        cls,
        model: pin.Model,
        joints: Sequence[str] | None = None,
        *,
        lower_position: Sequence[float] | None = None,
        upper_position: Sequence[float] | None = None,
        velocity: Sequence[float] | None = None,
        effort: Sequence[float] | None = None,
    ) -> JointLimits:
        """Limits of ``joints`` (default: every joint after the root) of ``model``.

        Each limit array may be given per joint (len(joints)), per model coordinate (nq
        for positions, nv for velocities and efforts) or omitted to take the model's own.
        """
        if joints is None:
            joints = [model.names[j] for j in range(2, model.njoints)]
        names = tuple(joints)
        q_index, v_index = [], []
        for name in names:
            if not model.existJointName(name):
                raise unknown_name_error(
                    "joint", name, list(model.names)[1:], context=f"model {model.name!r}"
                )
            joint = model.joints[model.getJointId(name)]
            if joint.nq != 1 or joint.nv != 1:
                raise ValueError(f"joint {name!r} has nq={joint.nq}, nv={joint.nv}; limits need 1-dof joints")
            q_index.append(joint.idx_q)
            v_index.append(joint.idx_v)
        qi, vi = np.array(q_index, dtype=int), np.array(v_index, dtype=int)

        def pick(
            given: Sequence[float] | None, own: np.ndarray, index: np.ndarray, what: str, full: int
        ) -> np.ndarray:
            values = own if given is None else np.asarray(given, dtype=float).reshape(-1)
            if values.size == len(names):
                out = values.astype(float)
            elif values.size == full:
                out = values[index].astype(float)
            else:
                raise ValueError(
                    f"{what} limits have {values.size} entries; expected {len(names)} "
                    "(one per actuated joint) "
                    f"or {full} (one per model coordinate)"
                )
            return np.where(out >= 1e300, np.inf, np.where(out <= -1e300, -np.inf, out))

        return cls(
            names=names,
            q_index=qi,
            v_index=vi,
            lower_position=pick(lower_position, model.lowerPositionLimit, qi, "lower position", model.nq),
            upper_position=pick(upper_position, model.upperPositionLimit, qi, "upper position", model.nq),
            velocity=pick(velocity, model.velocityLimit, vi, "velocity", model.nv),
            effort=pick(effort, model.effortLimit, vi, "effort", model.nv),
        )

    @classmethod
    def from_robot(cls, robot: Any) -> JointLimits:
        """Limits of an ``rh5opt.robot.Robot`` (its actuated joints and limit arrays)."""
        return cls.from_model(
            robot.model,
            list(robot.actuated_joints),
            lower_position=robot.lower_position_limit,
            upper_position=robot.upper_position_limit,
            velocity=robot.velocity_limit,
            effort=robot.effort_limit,
        )


@dataclass(frozen=True)
class LimitCheck:
    """One category (position, velocity or torque) of one joint.

    ``peak``: the largest value reached (|v|, |τ|; q's extreme nearest to a bound);
    ``max_excess``: the largest amount beyond the limit (0 if none), in the quantity's unit;
    ``max_excess_rel``: that excess divided by the limit (velocity, torque) or by the
    joint's position range; ``knot``/``time_s``: where the excess is largest (None if none).
    """

    exceeded: bool
    max_excess: float
    max_excess_rel: float
    peak: float
    knot: int | None = None
    time_s: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """The fields by name, in their order."""
        return asdict(self)


@dataclass(frozen=True)
class JointLimitReport:
    """All checks of one joint, plus its longest torque saturation (s)."""

    joint: str
    position: LimitCheck
    velocity: LimitCheck
    torque: LimitCheck
    longest_saturation_s: float

    @property
    def saturated(self) -> bool:
        return self.longest_saturation_s > SATURATION_MIN_DURATION + _DURATION_EPS

    def to_dict(self) -> dict[str, Any]:
        return {
            "joint": self.joint,
            "position": self.position.to_dict(),
            "velocity": self.velocity.to_dict(),
            "torque": self.torque.to_dict(),
            "longest_torque_saturation_s": self.longest_saturation_s,
            "torque_saturated_over_50ms": self.saturated,
        }


@dataclass(frozen=True)
class LimitsReport:
    """Limit checks of every actuated joint and the Table 5.4 row they make."""

    joints: tuple[JointLimitReport, ...]

    def exceeding(self, category: str) -> list[str]:
        """Names of the joints that exceed their ``category`` limit."""
        if category not in ("position", "velocity", "torque"):
            raise unknown_name_error("limit category", category, ("position", "velocity", "torque"))
        return [j.joint for j in self.joints if getattr(j, category).exceeded]

    @property
    def saturated_joints(self) -> list[str]:
        """Joints whose torque sits at its limit for longer than 50 ms."""
        return [j.joint for j in self.joints if j.saturated]

    def table(self) -> dict[str, str]:
        """Table 5.4 entries: {"position": ..., "torque": ..., "velocity": ...}."""
        row = {}
        for category in ("position", "torque", "velocity"):
            count = len(self.exceeding(category))
            if count:
                row[category] = f"{EXCEEDED} {count}"
            elif category == "torque" and self.saturated_joints:
                row[category] = SATURATED
            else:
                row[category] = RESPECTED
        return row

    def to_dict(self) -> dict[str, Any]:
        return {
            "table": self.table(),
            "exceeding": {c: self.exceeding(c) for c in ("position", "torque", "velocity")},
            "torque_saturated_over_50ms": self.saturated_joints,
            "tolerances": {
                "excess_rtol": EXCESS_RTOL,
                "saturation_rtol": SATURATION_RTOL,
                "saturation_min_duration_s": SATURATION_MIN_DURATION,
            },
            "joints": [j.to_dict() for j in self.joints],
        }


def check_limits(solution: Solution, model: pin.Model, limits: JointLimits) -> LimitsReport:
    """Check positions, velocities and torques of ``solution`` against ``limits``."""
    if solution.nu != len(limits.names):
        raise ValueError(
            f"the solution has {solution.nu} control columns but {len(limits.names)} actuated joints "
            "are given"
        )
    qs, vs = split_states(model, solution.xs)
    times = solution.times
    held = float(solution.info.get("constraint_tolerance") or 0.0)  # hard joint-limit rows
    reports = []
    for j, name in enumerate(limits.names):
        q = qs[:, limits.q_index[j]]
        v = vs[:, limits.v_index[j]]
        tau = solution.us[:, j]
        lower, upper = limits.lower_position[j], limits.upper_position[j]
        position_excess = np.maximum(q - upper, lower - q)
        position = _check(
            position_excess,
            upper - lower,
            _nearest_extreme(q, lower, upper),
            max(abs(lower), abs(upper)),
            times,
            held,
        )
        velocity = _check(
            np.abs(v) - limits.velocity[j],
            limits.velocity[j],
            float(np.abs(v).max()),
            limits.velocity[j],
            times,
            held,
        )
        finite = np.isfinite(tau)
        torque_excess = np.where(finite, np.abs(tau) - limits.effort[j], -np.inf)
        peak_tau = float(np.abs(tau[finite]).max()) if finite.any() else 0.0
        torque = _check(torque_excess, limits.effort[j], peak_tau, limits.effort[j], times)
        reports.append(
            JointLimitReport(
                joint=name,
                position=position,
                velocity=velocity,
                torque=torque,
                longest_saturation_s=longest_saturation(times, tau, limits.effort[j]),
            )
        )
    return LimitsReport(joints=tuple(reports))


def longest_saturation(
    times: np.ndarray, tau: np.ndarray, effort: float, rtol: float = SATURATION_RTOL
) -> float:
    """Longest time (s) the torque ``tau`` (one per knot interval) holds ±``effort``.

    ``times (N+1,)``, ``tau (N,)``; NaN torques on zero-duration knots are skipped.
    """
    if not np.isfinite(effort) or effort <= 0.0:
        return 0.0
    dts = np.diff(np.asarray(times, dtype=float))
    tau = np.asarray(tau, dtype=float)
    level = (1.0 - rtol) * effort
    longest = current = 0.0
    side = 0
    for dt, value in zip(dts, tau, strict=True):
        if not np.isfinite(value):
            if dt == 0.0:
                continue  # an impulse knot: instantaneous, no torque
            current, side = 0.0, 0
            continue
        now = 1 if value >= level else (-1 if value <= -level else 0)
        if now != 0 and now == side:
            current += dt
        elif now != 0:
            current, side = dt, now
        else:
            current, side = 0.0, 0
        longest = max(longest, current)
    return float(longest)


def _nearest_extreme(q: np.ndarray, lower: float, upper: float) -> float:
    """The value of q that comes nearest to (or goes furthest past) a bound."""
    lo, hi = float(q.min()), float(q.max())
    if not np.isfinite(lower) and not np.isfinite(upper):
        return hi
    return hi if (upper - hi) <= (lo - lower) else lo


def _check(
    excess: np.ndarray, scale: float, peak: float, limit_magnitude: float, times: np.ndarray,
    held: float = 0.0,
) -> LimitCheck:
    """Summarize per-knot excesses (negative = within the limit) into a LimitCheck."""
    finite = np.isfinite(excess)
    if not finite.any():
        return LimitCheck(exceeded=False, max_excess=0.0, max_excess_rel=0.0, peak=peak)
    k = int(np.flatnonzero(finite)[np.argmax(excess[finite])])
    worst = float(excess[k])
    tolerance = EXCESS_RTOL * max(1.0, abs(limit_magnitude)) if np.isfinite(limit_magnitude) else 0.0
    tolerance = max(tolerance, held)
    if worst <= tolerance:
        return LimitCheck(exceeded=False, max_excess=0.0, max_excess_rel=0.0, peak=peak)
    rel = worst / scale if np.isfinite(scale) and scale > 0 else float("inf")
    return LimitCheck(
        exceeded=True, max_excess=worst, max_excess_rel=float(rel), peak=peak, knot=k, time_s=float(times[k])
    )
