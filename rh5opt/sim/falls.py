"""When a simulated robot has fallen.

Checked at every step, in this order; the first rule that holds ends the simulation:

1. ``contact``: a link other than the feet (the links rigidly attached to a sole) touches
   the ground;
2. ``tilt``: the base's z axis is more than ``max_tilt_deg`` (30°) away from the planned
   base's z axis at that time (a tilt, whatever the heading);
3. ``height``: the base origin is lower than ``min_height_fraction`` (0.75) of its planned
   height at that time.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

FALL_RULES = ("contact", "tilt", "height")


@dataclass(frozen=True)
class FallRules:
    """The thresholds of the fall rules (see the module docstring)."""

    max_tilt_deg: float = 30.0
    min_height_fraction: float = 0.75

    def __post_init__(self) -> None:
        if not (math.isfinite(self.max_tilt_deg) and 0 < self.max_tilt_deg <= 180):
            raise ValueError(f"max_tilt_deg must lie in (0, 180], got {self.max_tilt_deg}")
        if not (math.isfinite(self.min_height_fraction) and 0 <= self.min_height_fraction < 1):
            raise ValueError(f"min_height_fraction must lie in [0, 1), got {self.min_height_fraction}")

    def to_dict(self) -> dict:
        return {"order": list(FALL_RULES), "max_tilt_deg": self.max_tilt_deg,
                "min_height_fraction": self.min_height_fraction,
                "contact": "any link but the feet touching the ground"}


@dataclass(frozen=True)
class Fall:
    """A detected fall: when, by which rule, and what was seen."""

    time_s: float
    rule: str
    detail: str


def tilt_angle(rotation: np.ndarray, planned_rotation: np.ndarray) -> float:
    """Angle (rad) between the z axes of two orientations."""
    cosine = float(np.dot(np.asarray(rotation)[:, 2], np.asarray(planned_rotation)[:, 2]))
    return math.acos(max(-1.0, min(1.0, cosine)))


def detect_fall(rules: FallRules, t: float, rotation: np.ndarray, planned_rotation: np.ndarray,
                height: float, planned_height: float, touching: Iterable[str]) -> Fall | None:
    """The first rule that holds at time ``t``, or None.

    ``touching`` names the non-foot links that touch the ground.
    """
    links = sorted(set(touching))
    if links:
        return Fall(t, "contact", f"{', '.join(links)} touched the ground")
    tilt = tilt_angle(rotation, planned_rotation)
    if math.degrees(tilt) > rules.max_tilt_deg:
        return Fall(t, "tilt", f"base tilted {math.degrees(tilt):.1f}° from its planned orientation "
                               f"(limit {rules.max_tilt_deg:g}°)")
    if height < rules.min_height_fraction * planned_height:
        return Fall(t, "height", f"base at {height:.3f} m, below {rules.min_height_fraction:g} of its "
                                 f"planned {planned_height:.3f} m")
    return None
