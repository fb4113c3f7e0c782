"""Online step re-timing: the next touchdown (and everything after it) moved by whole knots.

The horizon is a window of the plan's compiled knots; re-timing changes *which* knots the
window holds, never what is compiled. :class:`Timing` is the sequence of the plan's knots
the robot is to execute (``rows``: plan knot indices, with their start times ``times``):
at first the plan's own order. :meth:`Timing.advance` lands a step ``j`` knots sooner:

- of the step's swing knots still ahead (``r`` of them, from the window's first knot on),
  the last ``j`` leave the sequence; the ``r − j`` kept ones (the same compiled structures,
  their parameter rows rewritten) carry the rest of the swing reference re-parametrized to
  the shorter duration: kept knot ``i`` gets the parameters of the plan's swing at the
  fractional swing knot ``f_i = f₀ + (i + 1)(S − 1 − f₀)/(r − j)`` (``S`` the plan's swing
  knots, ``f₀`` the last executed knot's, −1 before the first), interpolated linearly
  between the plan's neighbouring swing knots (the tracked placement's position and, exact
  where the heading is constant within the step as in the shipped cases, its rotation; the
  CoM reference alike), so the swing still starts where it is and ends at the touchdown
  placement;
- the impulse and every later knot come ``j`` knots sooner (the double support after the
  touchdown keeps its length, so the *following lift-off* moves with it), and the
  sequence's end gets ``j`` more copies of the plan's last hold knot so the horizon still
  reaches past the simulated time.

Nothing is compiled: a window of the new sequence is a :meth:`~rh5opt.compiled.window.
CompiledWindow.move_rows` of the same compiled problem, and the C solver re-initializes
its workspace for the new sequence of structures as at any window change.

**The rule** (:class:`TimingRule`, run by :class:`~rh5opt.mpc.footholds.FootholdAdaptation`
before each solve, so foothold and timing adapt together) follows capture-point step
timing (Khadiv, Herzog, Moosavian, Righetti, "Step timing adjustment: a step toward
generating robust gaits", Humanoids 2016, and "Walking control based on step timing
adaptation", IEEE T-RO 36(3), 2020: the step duration is a decision variable chosen each
control cycle so that the divergent component of motion at touchdown is reachable by the
next foothold). In the linear inverted pendulum the capture point's excess ``e`` over the
stance foot's CoP margin (``rh5opt.mpc.footholds``) grows as ``e·exp(ωτ)`` until the foot
lands after ``τ``; the foothold can absorb it where that lies within its reach: ``±
max_shift`` per axis, and sideways no narrower than the plan's stance (a swing foot cannot
cross under the stance leg). The rule takes the *latest* touchdown, on the knot grid, no
later than the current one, at which the needed shift ``e·exp(ωτ)`` lies within reach; if
none does, the soonest allowed, but only where the foothold falls short by its reach
(``max_shift``) and once the capture point has left the region the stance foot's CoP
holds (``region``, default half the foot's size: the sole's edge). Where the foothold
would have to narrow the stance (a push toward the stance foot's side: no touchdown
time lets the swinging foot catch it) the step keeps its timing, and the next step,
lifting the loaded foot, is re-timed by its own reach. Measured on W2 (the bisection
below): landing as soon as allowed toward the stance side made the MPC fall at 109.4 N
(106.2 N survived), below the plan's timing (156.2 N); keeping the timing there, 203.1 N. Sooner is bounded: at least ``min_remaining_s`` of the
swing stays ahead (no change within it: the foot is coming down), and a step lands at most
``max_advance`` of its planned swing sooner in all. So an unpushed run (no excess) keeps
the plan's timing; a push whose capture point the step cannot reach in time — toward the
stance foot's side always — lands the swing foot as soon as allowed, and the next step
(lifting the loaded foot sooner) catches it with its own foothold shift. The rule only
lands sooner: later touchdowns (which grow the excess) are not chosen.

``min_double_s`` (off by default) applies the same rule in the double support before a
lift-off: its knots ahead are left out (:meth:`Timing.lift_sooner`, re-parametrized the
same way) down to ``min_double_s``, so the foot lifts and lands sooner still.

The defaults were chosen on W2 pushed toward the stance foot's side (0.1 s from 0.88 s,
mid swing of its first step, MuJoCo, fixed 30 ms delay, capture-point footholds), with
the rule before the region and the stance-side exception (landing as soon as allowed
whenever out of reach): ``min_remaining_s`` 0.15 s with ``max_advance`` 0.5 survived
170 N and fell at 185 and 200 N; every other setting tried fell at the forces tried:
0.06 s (the foot slammed down from mid swing within 60 ms) at 200 N; 0.1 s
(``max_advance`` 0.5, 0.7), 0.15 s (0.7) and 0.2 s (0.5, 0.7) at 185 N; 0.15 s (0.25,
0.35), 0.24 s (0.35, 0.5), 0.3 s (0.25, 0.5) and shortening the double support too
(``min_double_s`` 0.06, 0.18) at 170 N. A later lift-off of the loaded foot (its double
support's last knot repeated while the capture point stayed outside the region on its
side, up to 0.3 or 0.6 s) fell at 150 and 200 N and is not kept.

Measured, the rule as it is (``python -m rh5opt.mpc.push_bisection``, W2, 2 s hold,
survived / fell): toward the stance side 203.1 / 205.5 N (joint PD 200.0 / 203.1 N, the
plan's timing 156.2 / 159.4 N); toward the swing side 383.6 / 385.9 N (PD 71.9 / 75.0 N,
the plan's timing 190.6 / 193.8 N).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TimingRule:
    """Settings of the re-timing rule (see the module docstring)."""

    min_remaining_s: float = 0.15  # s of swing kept ahead of the window's first knot
    max_advance: float = 0.5       # share of the planned swing a step may land sooner, in all
    #: s of the double support before a lift-off kept ahead when it is shortened (None: never)
    min_double_s: float | None = None
    #: m (x, y): the capture-point error the stance foot's CoP holds; beyond it an out-of-reach
    #: step lands sooner (None: half the foot's size)
    region: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        for name, value, top in (("min_remaining_s", self.min_remaining_s, math.inf),
                                 ("max_advance", self.max_advance, 1.0),
                                 ("min_double_s", 0.0 if self.min_double_s is None else self.min_double_s,
                                  math.inf)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and 0 <= value <= top):
                raise ValueError(f"timing rule: {name} must be a finite number in [0, {top:g}], "
                                 f"not {value!r}")

    def to_dict(self) -> dict:
        return {"min_remaining_s": self.min_remaining_s, "max_advance": self.max_advance,
                "region_m": None if self.region is None else [float(v) for v in self.region],
                "min_double_s": self.min_double_s,
                "rule": "the latest touchdown on the knot grid, not later than the current one, at "
                        "which the capture-point excess e*exp(omega*tau) lies within the foothold's "
                        "reach (+-max_shift, never narrower than the plan's stance); else the "
                        "soonest allowed (Khadiv et al. 2016/2020)"}


@dataclass
class TimingChange:
    """One re-timing: at ``t`` the ``foot``'s touchdown moved from ``old`` to ``new`` (s),
    by ``knots`` (negative: sooner), with the foothold shift then in force."""

    t: float
    foot: str
    old: float
    new: float
    knots: int
    shift: tuple[float, float] = (0.0, 0.0)
    event: str = "touchdown"  # what was moved first: the touchdown, or the lift-off before the swing

    def to_dict(self) -> dict:
        return {"t": self.t, "foot": self.foot, "event": self.event, "old_touchdown_s": self.old,
                "new_touchdown_s": self.new, "knots": self.knots,
                "foothold_shift_m": [float(self.shift[0]), float(self.shift[1])]}


class Timing:
    """The sequence of plan knots to execute and their times (see the module docstring).

    ``rows``: the plan's knot (with dynamics) at every position, then the sequence ends at
    the plan's terminal; ``times`` (one more): start times, the last the terminal's.
    ``evaluator``: the plan's compiled problem, whose parameter rows :meth:`advance`
    rewrites for the kept swing knots (:meth:`base_parameters` are the rewritten or the
    plan's); ``changed``: whether any re-timing happened (before, the sequence and its
    times are the plan's exactly)."""

    def __init__(self, plan, evaluator=None) -> None:
        self.plan, self.evaluator = plan, evaluator
        self.rows: list[int] = list(range(plan.T))
        self.times = np.asarray(plan.times, dtype=float).copy()
        self._dts = plan.dts()
        self.changed = False
        self.version = 0
        self._original: dict[int, np.ndarray] = {}
        self._params: dict[int, np.ndarray] = {}
        self._progress: dict[int, float] = {}  # swing knot row -> fractional plan swing knot
        self.changes: list[TimingChange] = []

    # -- the sequence ------------------------------------------------------------------
    @property
    def T(self) -> int:
        return len(self.rows)

    def nearest(self, t: float) -> int:
        """The position whose start time is nearest to ``t`` (the first on a tie), as
        :meth:`~rh5opt.mpc.horizon.MPCPlan.nearest_knot` on the plan."""
        return int(np.argmin(np.abs(self.times[: self.T] - t)))

    def knots_for(self, start: int, horizon_s: float) -> int:
        """Knots from position ``start`` spanning ``horizon_s`` (as the plan's
        :meth:`~rh5opt.mpc.horizon.MPCPlan.knots_for`)."""
        total, k = 0.0, start
        while k < self.T and total < horizon_s - 1e-9:
            total += self._dts[self.rows[k]]
            k += 1
        if total < horizon_s - 1e-9:
            raise ValueError(f"the plan's knots end {total:.3f} s after knot {start}, before the "
                             f"{horizon_s:g} s horizon")
        return k - start

    def window(self, start: int, n: int) -> tuple[list[int], int]:
        """``(rows, end)``: the plan knots of positions ``start .. start+n-1`` and the plan
        knot after them (the terminal's index ``plan.T`` past the sequence's end)."""
        rows = self.rows[start:start + n]
        end = self.rows[start + n] if start + n < self.T else self.plan.T
        return rows, end

    def dts(self, start: int, n: int) -> np.ndarray:
        return np.array([self._dts[r] for r in self.rows[start:start + n]])

    def position(self, row: int) -> int | None:
        """The first position of plan knot ``row`` in the sequence (None: left out)."""
        try:
            return self.rows.index(row)
        except ValueError:
            return None

    # -- parameters --------------------------------------------------------------------
    def progress(self, row: int, swing: list[int]) -> float:
        """Swing progress at the end of ``row`` (one of ``swing``'s), 0 at lift-off, 1 at
        touchdown: ``(f + 1)/S`` of its fractional plan swing knot ``f``."""
        f = self._progress.get(row, float(swing.index(row)))
        return (f + 1.0) / len(swing)

    def base_parameters(self, row: int, original: np.ndarray) -> np.ndarray:
        """Row ``row``'s parameters before foothold shifts: the re-parametrized swing's
        where re-timed, else ``original`` (the plan's)."""
        p = self._params.get(row)
        return original.copy() if p is None else p.copy()

    def _plan_parameters(self, row: int) -> np.ndarray:
        p = self._original.get(row)
        if p is None:
            p = self.evaluator.knot_parameters(row) if self.evaluator is not None else None
            self._original[row] = p
        return p

    # -- re-timing ---------------------------------------------------------------------
    def remaining(self, step, start: int) -> tuple[list[int], list[int]]:
        """``(executed, ahead)``: the step's swing rows in the sequence before position
        ``start`` and from it on."""
        in_sequence = [r for r in step.swing if r in self.rows]
        executed = [r for r in in_sequence if self.rows.index(r) < start]
        return executed, [r for r in in_sequence if self.rows.index(r) >= start]

    def advance(self, step, start: int, j: int, t: float, shift=(0.0, 0.0),
                original=None) -> None:
        """Land ``step`` ``j ≥ 1`` knots sooner, its swing knots ahead counted from
        position ``start`` (see the module docstring). ``original(row)``: the plan's
        parameters of a row (default: the evaluator's at the first re-timing of that row).
        The caller updates the steps' times (:meth:`touchdown`, :meth:`lift_off`). Records
        a :class:`TimingChange`."""
        old = self.touchdown(step)
        self._compress(step.swing, start, j, original, "swing")
        self.changes.append(TimingChange(float(t), step.foot, old, self.touchdown(step), -j,
                                         (float(shift[0]), float(shift[1]))))

    def lift_sooner(self, step, support: list[int], start: int, j: int, t: float, shift=(0.0, 0.0),
                    original=None) -> None:
        """Lift ``step``'s foot (and land it) ``j ≥ 1`` knots sooner: the last ``j`` of the
        double-support knots ``support`` ahead of position ``start`` leave the sequence,
        the kept ones re-parametrized over the rest of the double support as a swing's."""
        old = self.touchdown(step)
        self._compress(support, start, j, original, "double support")
        self.changes.append(TimingChange(float(t), step.foot, old, self.touchdown(step), -j,
                                         (float(shift[0]), float(shift[1])), "lift-off"))

    def _compress(self, run: list[int], start: int, j: int, original, what: str) -> None:
        in_sequence = [r for r in run if r in self.rows]
        executed = [r for r in in_sequence if self.rows.index(r) < start]
        ahead = [r for r in in_sequence if self.rows.index(r) >= start]
        if not 1 <= j < len(ahead):
            raise ValueError(f"a {what} with {len(ahead)} knots ahead cannot end {j} knots sooner")
        S = len(run)
        f0 = self._progress.get(executed[-1], float(run.index(executed[-1]))) if executed else -1.0
        kept, dropped = ahead[:len(ahead) - j], ahead[len(ahead) - j:]
        get = original or self._plan_parameters
        plan_rows = [get(r) for r in run]
        if len({p.shape for p in plan_rows}) != 1:
            raise ValueError(f"the {what}'s knots have different parameter layouts: it cannot be re-timed")
        for i, r in enumerate(kept):
            f = f0 + (i + 1) * (S - 1 - f0) / len(kept)
            lo = int(math.floor(f + 1e-12))
            hi = min(lo + 1, S - 1)
            w = f - lo
            self._params[r] = (1.0 - w) * plan_rows[lo] + w * plan_rows[hi]
            self._progress[r] = f
        for r in dropped:
            self.rows.remove(r)
        self.rows += [self.plan.T - 1] * j  # the hold's last knot, so the horizon still fits
        self._retime()

    def _retime(self) -> None:
        times = np.empty(self.T + 1)
        times[0] = self.plan.times[0]
        for p, r in enumerate(self.rows):
            times[p + 1] = times[p] + self._dts[r]
        self.times = times
        self.changed = True
        self.version += 1

    def touchdown(self, step) -> float:
        """The time of ``step``'s impulse in the sequence."""
        return float(self.times[self.position(step.impulse)])

    def lift_off(self, step) -> float:
        return float(self.times[self.position(step.swing[0])])
