"""The joint-space controller: PD on the 1 kHz reference, optionally with feed-forward.

**The law.** Every joint i (planned or locked) gets

    τ_i = sat_i( kp_i (q̄_i − q_i) + kd_i (v̄_i − v_i) + τff_i ),   sat_i = clip to ±effort_i,

with q̄, v̄ the reference at the end of the control step (t + dt) and, for ``pd-ff``, τff
the planned torque of the step (for locked joints: the inverse-dynamics torque that holds
them, see :mod:`rh5opt.results.whole_robot`); ``pd`` (the thesis's controller) has τff = 0.
The floating base is not actuated.

**The gains: one rule for every motion and robot.** ``kp_i = effort_i / θ_sat`` and
``kd_i = T_d · kp_i``: the position term alone reaches the joint's effort limit at an error
of θ_sat = 0.02 rad (1.15°), and the damping term adds a time constant T_d = 10 ms. Gains
thus scale with each joint's motor (a larger robot has stronger motors and stiffer gains)
and no case is tuned. For RH5: knee kp 16 250 N·m/rad, kd 162.5 N·m·s/rad; wrist 625, 6.25.

**The discretization.** Over a step of dt = 1 ms the torque is the PD of the measured
state, except that the damping acts on the velocity at the end of the step: backward Euler
on kd, ``M (v⁺ − v) = dt (f − kd v⁺)`` on the joint rows, forward on kp. A purely explicit
PD at 1 kHz is unstable here: a swinging foot has an effective inertia of about
0.003 kg·m² about the ankle, so kd·dt/I ≈ 30 ≫ 2, while gains soft enough for that would
let the stance leg sag (the "40 ms" trap of issue 9). Backward Euler on kd is
``(M + dt·D)(v⁺ − v) = dt (f − D v)`` with ``D = diag(kd)``: the explicit step with
``dt·kd`` added to the diagonal of the joint-space inertia. Joints whose torque saturates
get no implicit damping for that step (their torque is the limit, independent of
velocity).

- MuJoCo realizes this exactly, contacts included: affine actuators (gain 1, bias
  −kp·q − kd·q̇, force range ±effort) under the semi-implicit Euler integrator, with
  ``dt·kd`` as the joints' ``armature`` for that step (0 while clamped), so that the
  constraint solver sees the same damped inertia. (MuJoCo's own ``implicitfast`` applies
  the damping after the constraint forces have been computed with the undamped inertia;
  with contact time constants below 5 ms that lets a standing RH5's feet chatter.)
- PyBullet cannot change the inertia its contact solver uses; its adapter applies the
  explicit torque for one Bullet step and then :func:`implicit_damping_update`, the
  update ``implicitfast`` makes.

The ``dt·kd`` on the diagonal is not an inertia of the robot: it is the term by which the
damping force of the step, ``−kd·v⁺``, differs from the explicit ``−kd·v``. For motions
slower than the controller (every planned one) the two agree to O(dt).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from rh5opt.util.errors import unknown_name_error

#: The controllers: ``pd`` (the thesis's joint PD) and ``pd-ff`` (plus planned torques).
CONTROLLERS = ("pd", "pd-ff")


def check_controller(name: str) -> str:
    if name not in CONTROLLERS:
        raise unknown_name_error("controller", name, CONTROLLERS)
    return name


@dataclass(frozen=True)
class GainRule:
    """``kp = effort / saturation_error_rad``, ``kd = damping_time_s · kp`` (per joint)."""

    saturation_error_rad: float = 0.02
    damping_time_s: float = 0.01

    def __post_init__(self) -> None:
        for name in ("saturation_error_rad", "damping_time_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"GainRule.{name} must be a positive number, got {value!r}")

    def gains(self, effort_limit: np.ndarray) -> Gains:
        kp = np.asarray(effort_limit, dtype=float) / self.saturation_error_rad
        return Gains(kp=kp, kd=self.damping_time_s * kp, rule=self)

    def describe(self) -> str:
        return (f"kp = effort / {self.saturation_error_rad:g} rad, "
                f"kd = {self.damping_time_s:g} s * kp")


@dataclass(frozen=True)
class Gains:
    """Per-joint PD gains (N·m/rad, N·m·s/rad) and the rule they came from."""

    kp: np.ndarray
    kd: np.ndarray
    rule: GainRule


def pd_torque(gains: Gains, effort: np.ndarray, q: np.ndarray, v: np.ndarray, q_ref: np.ndarray,
              v_ref: np.ndarray, feedforward: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The explicit PD(+FF) torque of the joints and which of them saturate (``|τ| ≥ effort``).

    ``q, v, q_ref, v_ref, feedforward`` are joint vectors (no base)."""
    raw = gains.kp * (q_ref - q) + gains.kd * (v_ref - v) + feedforward
    return np.clip(raw, -effort, effort), np.abs(raw) >= effort


def implicit_damping_update(model: pin.Model, data: pin.Data, q: np.ndarray, v: np.ndarray,
                            v_explicit: np.ndarray, damping: np.ndarray, dt: float) -> np.ndarray:
    """The end-of-step velocity with the joints' damping integrated implicitly, after an
    explicit step whose forces (contacts included) are already known.

    The explicit step from ``(q, v)`` gave ``v_explicit``: ``M Δv = dt·f`` with every force
    f evaluated at the step's start. With the damping implicit,
    ``(M + dt·D) Δv = dt·f``, hence ``v⁺ = v + (M + dt·D)⁻¹ M (v_explicit − v)``
    (``D = diag(0₆, damping)``; base rows undamped), MuJoCo's ``implicitfast`` update.
    """
    mass = pin.crba(model, data, q)
    mass = np.triu(mass) + np.triu(mass, 1).T
    lhs = mass.copy()
    lhs[np.arange(6, model.nv), np.arange(6, model.nv)] += dt * damping
    return v + np.linalg.solve(lhs, mass @ (v_explicit - v))
