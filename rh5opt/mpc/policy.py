"""The feedback law applied at 1 kHz between updates, and when a new one takes effect.

**The law.** A solve of the horizon from plan knot ``k0`` gives states ``x*_i`` (knot start
times ``τ_i``), controls ``u*_i`` and the solver's feedback gains ``K_i``. Its sign
convention is that of the solvers' forward pass (:mod:`rh5opt.solvers.ddp`):
``u = u* − α k − K (x ⊖ x*)``; with the step taken, the policy at time ``t`` is

    u(t) = u*_i − K_i (x(t) ⊖ x*(t)),   x*(t) = x*_i ⊕ s (x*_{i+1} ⊖ x*_i),
    s = (t − τ_i) / dt_i,

with ``i`` the running knot whose interval ``[τ_i, τ_i + dt_i)`` holds ``t``: the control
is held over the knot (as in the plan's dynamics), the reference state moves along the
knot's segment. Rules at the edges:

- **impulse knots** have no control and no duration: they are never applied. From the
  impulse's time on, the running knot after it applies, with the post-impact state as its
  reference;
- **before the horizon's first running knot** (the measurement was taken up to half a
  knot before the knot the horizon starts at) its first running knot applies, with ``s``
  clipped to 0;
- **past the horizon's end** (only if the next update comes late) the last running knot's
  control and gains apply toward the horizon's terminal state (``s`` clipped to 1).

**Delay.** A solve measured at ``t_m`` takes effect at ``t_m + d`` rounded up to the
simulator step and at least one step later (never at once): ``d`` is the solve's measured
wall time (``delay="measured"``) or a fixed number of seconds (``delay=0.005``). Until
then the previous policy goes on. One solver runs at a time: the next measurement is taken
at the first update tick ``n / rate`` at or after the moment the previous solve took effect.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

Difference = Callable[[np.ndarray, np.ndarray], np.ndarray]
Integrate = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass
class Policy:
    """The law of the module docstring from one solve (``N`` knots with dynamics).

    ``times`` (N + 1,) are the knots' start times (the last one: the terminal knot's),
    ``dts`` (N,) their durations (0: impulse), ``xs`` N + 1 states, ``us`` and ``K`` N
    controls and gains (empty on impulse knots), ``active_from`` the time it takes effect.
    """

    k0: int
    times: np.ndarray
    dts: np.ndarray
    xs: Sequence[np.ndarray]
    us: Sequence[np.ndarray]
    K: Sequence[np.ndarray]
    active_from: float

    def __post_init__(self) -> None:
        self.times = np.asarray(self.times, dtype=float)
        self.dts = np.asarray(self.dts, dtype=float)
        self._running = np.flatnonzero(self.dts > 0.0)
        if self._running.size == 0:
            raise ValueError("a policy needs at least one running knot")
        self._starts = self.times[self._running]

    def knot_at(self, t: float) -> int:
        """The running knot whose control applies at ``t`` (see the edge rules)."""
        j = int(np.searchsorted(self._starts, t, side="right")) - 1
        return int(self._running[min(max(j, 0), self._running.size - 1)])

    def reference(self, t: float, integrate: Integrate, difference: Difference) -> tuple[int, np.ndarray]:
        """``(i, x*(t))``: the applied knot and the reference state at ``t``."""
        i = self.knot_at(t)
        s = min(max((t - self.times[i]) / self.dts[i], 0.0), 1.0)
        if s == 0.0:
            return i, self.xs[i]
        return i, integrate(self.xs[i], s * difference(self.xs[i], self.xs[i + 1]))

    def control(self, x: np.ndarray, t: float, integrate: Integrate, difference: Difference) -> np.ndarray:
        """``u(t) = u*_i − K_i (x ⊖ x*(t))``."""
        i, x_ref = self.reference(t, integrate, difference)
        return self.us[i] - self.K[i] @ difference(x_ref, x)

    def pd_control(self, i: int, dx: np.ndarray, kp: np.ndarray, kd: np.ndarray) -> np.ndarray:
        """The law of ``[mpc] feedback = "pd"`` at knot ``i`` for ``dx = x ⊖ x*(t)``:
        ``u*_i − kp dq − kd dv`` with ``dq``, ``dv`` the joints' entries of ``dx`` (the last
        ``len(kp)`` of its configuration half and of its velocity half: the base's entries
        come first and are not fed back)."""
        nv, nj = dx.size // 2, kp.size
        if dx.size != 2 * nv or nj > nv or kd.size != nj or self.us[i].size != nj:
            raise ValueError(f"PD feedback of {nj} joints on a state difference of {dx.size} "
                             f"entries and {self.us[i].size} controls")
        return self.us[i] - kp * dx[nv - nj:nv] - kd * dx[2 * nv - nj:]


@dataclass(frozen=True)
class DelayRule:
    """When a solve takes effect (see the module docstring): ``delay`` is ``"measured"``
    or a fixed number of seconds ≥ 0; ``step`` the simulator's step (s)."""

    delay: float | str
    step: float

    def __post_init__(self) -> None:
        if isinstance(self.delay, str):
            if self.delay != "measured":
                raise ValueError(f"delay must be 'measured' or a number of seconds ≥ 0, not {self.delay!r}")
        elif not (isinstance(self.delay, (int, float)) and math.isfinite(self.delay) and self.delay >= 0):
            raise ValueError(f"delay must be 'measured' or a number of seconds ≥ 0, not {self.delay!r}")

    def effective(self, measured_at: float, solve_time_s: float) -> float:
        """The time a solve measured at ``measured_at`` taking ``solve_time_s`` of wall
        time takes effect: on the simulator's grid, at least one step later."""
        d = solve_time_s if self.delay == "measured" else float(self.delay)
        steps = max(1, math.ceil(d / self.step - 1e-9))
        return measured_at + steps * self.step

    def describe(self) -> str:
        if self.delay == "measured":
            return "the measured solve time, rounded up to the 1 ms step (at least one step)"
        return f"fixed {float(self.delay):g} s, rounded up to the 1 ms step (at least one step)"


def next_tick(after: float, rate: float) -> float:
    """The first update tick ``n / rate`` at or after ``after``."""
    n = math.ceil(after * rate - 1e-9)
    return n / rate
