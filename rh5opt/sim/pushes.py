"""Pushes: external forces on the floating base for a while.

A push is a constant force (N, world axes) applied at the origin of the base link from
``start`` for ``duration`` seconds (the simulation step that contains ``t`` applies it when
``start ≤ t < start + duration``). On the command line it reads
``"t=0.9,force=0,60,0,duration=0.1"`` (``duration`` defaults to 0.1 s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

DEFAULT_DURATION = 0.1


@dataclass(frozen=True)
class Push:
    """A force ``force`` (N, world axes) at the base origin during [start, start + duration)."""

    start: float
    force: tuple[float, float, float]
    duration: float = DEFAULT_DURATION

    def __post_init__(self) -> None:
        if not (math.isfinite(self.start) and self.start >= 0):
            raise ValueError(f"a push must start at a finite time ≥ 0 s, got t={self.start}")
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise ValueError(f"a push must last a positive finite time, got duration={self.duration}")
        force = tuple(float(f) for f in self.force)
        if len(force) != 3 or not all(math.isfinite(f) for f in force):
            raise ValueError(f"a push force must be three finite numbers (N), got {self.force!r}")
        object.__setattr__(self, "force", force)

    @property
    def end(self) -> float:
        return self.start + self.duration

    def active(self, t: float) -> bool:
        return self.start <= t < self.end

    def to_dict(self) -> dict:
        return {"t": self.start, "force_N": list(self.force), "duration_s": self.duration}


def parse_push(text: str) -> Push:
    """Parse ``"t=0.9,force=0,60,0,duration=0.1"`` (keys in any order; ``force`` takes the
    three numbers after it)."""
    items = [s.strip() for s in str(text).split(",")]
    values: dict[str, list[str]] = {}
    key = None
    for item in items:
        if "=" in item:
            key, _, value = item.partition("=")
            key = key.strip()
            if key not in ("t", "force", "duration"):
                raise ValueError(f"unknown key {key!r} in push {text!r}; the keys are t, force, duration")
            if key in values:
                raise ValueError(f"key {key!r} given twice in push {text!r}")
            values[key] = [value.strip()]
        elif key == "force" and len(values["force"]) < 3:
            values["force"].append(item)
        else:
            raise ValueError(f"cannot read push {text!r}: expected t=T,force=FX,FY,FZ[,duration=D]")
    if "t" not in values or "force" not in values or len(values["force"]) != 3 or any(len(v) != 1 for k, v in values.items() if k != "force"):
        raise ValueError(f"cannot read push {text!r}: expected t=T,force=FX,FY,FZ[,duration=D]")
    try:
        start = float(values["t"][0])
        force = tuple(float(f) for f in values["force"])
        duration = float(values["duration"][0]) if "duration" in values else DEFAULT_DURATION
    except ValueError:
        raise ValueError(f"cannot read push {text!r}: t, force and duration must be numbers") from None
    return Push(start=start, force=force, duration=duration)  # type: ignore[arg-type]


def check_pushes(pushes, start: float, end: float) -> list[Push]:
    """The pushes as :class:`Push` objects, each inside the simulated span [start, end]."""
    checked = []
    for push in pushes:
        push = parse_push(push) if isinstance(push, str) else push
        if not isinstance(push, Push):
            raise ValueError(f"a push must be a Push or a string like 't=0.9,force=0,60,0', got {push!r}")
        if push.start < start or push.end > end + 1e-9:
            raise ValueError(f"push at t={push.start:g} s lasting {push.duration:g} s lies outside the "
                             f"simulated time span [{start:g}, {end:g}] s (the motion and its hold)")
        checked.append(push)
    return checked


def push_force(pushes: list[Push], t: float) -> np.ndarray:
    """The total push force (N, world) at time ``t``."""
    total = np.zeros(3)
    for push in pushes:
        if push.active(t):
            total += push.force
    return total
