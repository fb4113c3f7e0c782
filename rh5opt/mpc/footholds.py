"""Foothold adaptation: where the next touchdown goes after a push.

The horizon keeps the plan's knot structures and timing, so a push that carries the
capture point past what the stance foot's CoP can absorb can only be caught by putting the
swinging foot somewhere else. Before each solve this module moves the *references* of the
upcoming touchdown (knot parameters: nothing is compiled) by the instantaneous capture
point of the linear inverted pendulum (Pratt et al. 2006, Englsberger et al. 2011):

    ξ = c + ċ / ω,   ω = √(g / c_z),   Δξ = ξ_measured(t) − ξ_plan(t)   (x, y),
    e = sign(Δξ) · max(|Δξ| − m, 0)                                   (per axis),
    Δp = gain · e · exp(ω (t_td − t)).

``m`` (``cop_margin``, default a quarter of the foot's length and width: half the way
from the sole's centre to its edge; for a robot on point contacts, which have no CoP,
:data:`POINT_CONTACT_MARGIN_M` on both axes: a dead band only) is the part of the deviation
the stance foot's CoP takes up by itself, so an unpushed run keeps the plan's footholds; the rest grows as
``exp(ω t)`` while the CoP stays saturated, and ``Δp`` is where it will be at the planned
touchdown time ``t_td``. ``Δp`` is clipped to ``max_shift`` per axis (default
:data:`SOLE_MAX_SHIFT_M`, 0.2 m; on point contacts :data:`POINT_CONTACT_MAX_SHIFT_M`, 0.3 m); sideways the soles
stay at least ``min_width`` apart (default: the plan's own width, so a step only ever
widens: measured on W2, narrowing steps toward the stance foot lowered the push the MPC
survives toward that side from 187.5 N to 159 N), and ``Δp`` is frozen over the last
``freeze_s`` before touchdown (the foot is already coming down).

What moves: the swing's tracked placements by ``σ Δp`` (``σ`` the smoothstep of the
swing's progress, 0 at lift-off, 1 at touchdown: the same at every update, so a steady
``Δp`` gives one trajectory), the touchdown's landing target and every later reference
of that foot by ``Δp`` (a later step of that foot starts where it landed). Swings are the
running knots tracking a foot while another foot stands (a flight is not a step). A step
keeps its last shift once it has landed.

**With re-timing** (``timing_rule``, :mod:`rh5opt.mpc.timing`): before the shift is
computed, the capture-point step-timing rule may land the step sooner by whole knots
(when the shift it needs at the planned touchdown is out of the foothold's reach); the
shift is then computed for the new touchdown time, the re-timed swing knots carry the
re-parametrized reference (their smoothstep at their new progress), and every later step
comes as much sooner. The planned capture point compared with is the one of the knot the
re-timed sequence executes at ``t``.

Any robot: the feet are the robot's contacts by name (a biped's ``left``/``right``, a
quadruped's four feet); a trot's diagonal pair is two steps landing at one impulse, each
moved by the same ``Δp``. The width rule holds between a biped's two soles; a robot with
other contacts has none (a step may move either way sideways).

**On point contacts** (a robot whose contacts are not a biped's two soles) the touchdown
does not end on one foot but on a *support polygon*: the planned placements, at the
touchdown, of every contact in touch right after it (a trot's four feet; the stance feet
where they landed, with their shifts). What that polygon absorbs is not a fixed dead band:
the predicted capture point at touchdown, ``ξ_td = ξ_plan(t_td) + gain · Δξ · exp(ω (t_td −
t))``, is caught where it lies inside the polygon by ``m`` (:data:`POINT_CONTACT_MARGIN_M`,
or ``cop_margin``'s smaller entry; the plan's own ``ξ_plan(t_td)``'s margin where that is
smaller: an unpushed run moves no foot the plan lands with less). Where it does not, the
landing feet move together by the shortest ``Δp`` along the outward normal of the
polygon's nearest edge (from the point of the unshifted polygon nearest to ``ξ_td`` toward
it outside, away from it inside) that brings it ``m`` inside (bisected to
:data:`POLYGON_SHIFT_TOLERANCE_M`; the most ``max_shift`` per axis allows if none does and
that helps at all: where ``ξ_td`` lies beyond an edge of the standing feet alone the
landing feet stay, instead of going to the clip). A stance of three or more point feet
(a walk's) that holds the measured capture point by the margin (the plan's own there
where smaller) takes the deviation by its forces, as a sole by its CoP: no step moves
(:meth:`FootholdAdaptation.stance_holds`). Without these three the shipped ANYmal walk
moved its hind feet by up to 0.3 m unpushed (its predicted ``ξ_td`` beyond the stance
edge, the plan's margin at the first touchdown 3.2 cm of the rule's 2) and fell under MPC
at fixed delays of 5, 10 and 20 ms; with them it stays up at 1-20 ms and measured delays,
and the trot's, pace's and bound's runs below are the same bits. Before this rule the trot's diagonal pair moved by the per-axis excess of
``Δξ``: a sideways push makes a trot tip over its stance diagonal, which turns the
deviation by 45° (as much forward as sideways), and the pair's front foot was sent 0.2 m
ahead as well, to an outstretched leg, for a forward deviation the four feet's long
polygon absorbs by itself. Measured on the shipped trot (``python -m
rh5opt.mpc.push_bisection anymal-trot --plan R --at 0.25 --horizon 0.3 --hold 1``: 0.1 s
along y from 0.25 s, a fixed 30 ms delay; survived / fell, N): PD 406.2 / 412.5 toward +y
and 281.2 / 287.5 toward −y; the MPC with the per-axis rule clipped at 0.2 m 318.8 / 325.0
and 312.5 / 318.8, clipped at 0.3 m 384.4 / 393.8 and 356.2 / 365.6; with this rule and
0.3 m, 418.8 / 425.0 and 368.8 / 375.0 (with re-timing 578.1 / 585.9 and 400.0 / 406.2). The re-timing rule (:mod:`rh5opt.mpc.timing`)
still asks the per-axis ``needed_shift`` whether a touchdown time is within reach.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from rh5opt.compiled import CompiledProblem
from rh5opt.mpc.horizon import MPCPlan
from rh5opt.mpc.timing import Timing, TimingRule
from rh5opt.phases import FEET

GRAVITY = 9.81
#: The capture-point dead band (m, x and y) of a robot on point contacts: a point has no CoP
#: to absorb a deviation, so only what the tracking of an unpushed run deviates by is left.
POINT_CONTACT_MARGIN_M = 0.02
#: The bisection of the point-contact polygon rule stops when its bracket is this narrow (m).
POLYGON_SHIFT_TOLERANCE_M = 1e-4
#: ``max_shift``'s default (m, per axis) for a biped's soles (W2's steps) ...
SOLE_MAX_SHIFT_M = 0.20
#: ... and for point contacts: the ANYmal trot's measured need (the module docstring's
#: bisection; with the polygon rule clipped at 0.2 m its MPC fell at 360 N toward +y and at
#: 330 N toward -y, which 0.3 m survives)
POINT_CONTACT_MAX_SHIFT_M = 0.30


def contact_feet(robot) -> tuple[str, ...]:
    """The names a plan's knots call ``robot``'s contacts (``track_<name>.ref``): its
    declared contacts, else the biped's :data:`~rh5opt.phases.FEET`."""
    names = tuple(getattr(robot, "contact_names", ()) or ())
    return names or FEET


@dataclass(frozen=True)
class FootholdRule:
    """Settings of the capture-point rule (see the module docstring)."""

    gain: float = 1.0
    max_shift: float | None = None  # m, per horizontal axis; None: the robot's kind's default
    min_width: float | None = None  # m, sideways between the soles; None: the plan's
    freeze_s: float = 0.06       # s before touchdown
    cop_margin: tuple[float, float] | None = None  # m, x and y; None: a quarter of the foot's size

    def __post_init__(self) -> None:
        width = 0.0 if self.min_width is None else self.min_width
        reach = 0.0 if self.max_shift is None else self.max_shift
        margin = (0.0, 0.0) if self.cop_margin is None else tuple(self.cop_margin)
        if len(margin) != 2:
            raise ValueError(f"foothold rule: cop_margin must be two numbers (x, y), not {self.cop_margin!r}")
        for name, value in (("gain", self.gain), ("max_shift", reach),
                            ("min_width", width), ("freeze_s", self.freeze_s),
                            ("cop_margin x", margin[0]), ("cop_margin y", margin[1])):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
                raise ValueError(f"foothold rule: {name} must be a finite number ≥ 0, not {value!r}")


@dataclass
class Step:
    """One touchdown of the plan: ``foot``, its swing knots (running knots tracking it
    while another foot stands), its impulse knot, lift-off and touchdown times, and the
    shift in force (world x, y, z; z stays 0)."""

    foot: str
    swing: list[int]
    impulse: int
    t_lift: float
    t_touchdown: float
    shift: np.ndarray = field(default_factory=lambda: np.zeros(3))
    adapted_updates: int = 0
    landed: bool = False
    planned_lift: float = math.nan       # the plan's times (t_lift, t_touchdown: the re-timed ones)
    planned_touchdown: float = math.nan
    advanced_knots: int = 0              # knots the step lands sooner than planned
    support: list[int] = field(default_factory=list)  # the double-support knots before its lift-off
    advanced_support: int = 0            # of them, left out (the lift-off sooner)

    def __post_init__(self) -> None:
        if math.isnan(self.planned_lift):
            self.planned_lift, self.planned_touchdown = self.t_lift, self.t_touchdown

    def to_dict(self) -> dict:
        return {"foot": self.foot, "lift_off_s": self.t_lift, "touchdown_s": self.t_touchdown,
                "planned_touchdown_s": self.planned_touchdown, "advanced_knots": self.advanced_knots,
                "shift_m": [float(self.shift[0]), float(self.shift[1])],
                "adapted_updates": self.adapted_updates}


def plan_steps(plan: MPCPlan) -> list[Step]:
    """The touchdowns of the plan that follow a swing (see :class:`Step`), in time order."""
    knots = plan.problem.knots
    steps = []
    for k, knot in enumerate(knots):
        if knot.kind != "impulse":
            continue
        for foot in contact_feet(plan.problem.robot):
            swing, j = [], k - 1
            while (j >= 0 and knots[j].kind == "running" and f"track_{foot}.ref" in knots[j].params
                   and foot not in knots[j].contacts and knots[j].contacts):
                swing.insert(0, j)
                j -= 1
            if swing and foot in knot.contacts:
                support, j = [], swing[0] - 1
                while (j >= 0 and knots[j].kind == "running" and foot in knots[j].contacts
                       and len(knots[j].contacts) > 1):
                    support.insert(0, j)
                    j -= 1
                steps.append(Step(foot, swing, k, float(plan.times[swing[0]]), float(plan.times[k]),
                                  support=support))
    return steps


def _capture_point(c: np.ndarray, v: np.ndarray, omega: float) -> np.ndarray:
    """The capture point (x, y) of a CoM at ``c`` moving at ``v``: ``c + v / ω``."""
    return c[:2] + v[:2] / omega


def _smoothstep(s: float) -> float:
    s = min(max(s, 0.0), 1.0)
    return s * s * (3.0 - 2.0 * s)


class FootholdAdaptation:
    """The capture-point rule of the module docstring on the plan's evaluator.

    :meth:`update` (before each solve) writes the parameters of the window's knots into the
    evaluator of the plan's extended problem: the plan's own references plus the shifts of
    the steps. ``steps`` records what was done. ``timing_rule`` (None: the plan's timing)
    turns on the re-timing of :mod:`rh5opt.mpc.timing`; ``timing`` is the sequence of knots
    executed (the plan's without re-timing), which the controller's windows follow.
    """

    def __init__(self, evaluator: CompiledProblem, plan: MPCPlan, rule: FootholdRule = FootholdRule(),
                 timing_rule: TimingRule | None = None) -> None:
        self.evaluator, self.plan, self.rule = evaluator, plan, rule
        self.timing_rule = timing_rule
        self.timing = Timing(plan, evaluator)
        robot = plan.problem.robot
        if rule.cop_margin is not None:
            self.margin = np.asarray(rule.cop_margin, dtype=float)
        elif robot.foot_size is not None:
            self.margin = 0.25 * np.asarray(robot.foot_size, dtype=float)
        else:  # point contacts: no CoP to take the deviation up
            self.margin = np.full(2, POINT_CONTACT_MARGIN_M)
        self.model = robot.model
        self.data = self.model.createData()
        self._frame_of = {c.name: self.model.getFrameId(c.frame) for c in robot.contact_frames}
        self.steps = plan_steps(plan)
        self._original = [evaluator.knot_parameters(k) for k in range(plan.T)]
        self._written: set[int] = set()  # knots whose parameters differ from the plan's
        self._applied: tuple | None = None  # what the last _apply wrote: rows and state
        self._layouts = [knot.structure.param_layout for knot in plan.problem.knots]
        nq = self.model.nq
        self._planned_com = [self._com(x[:nq], x[nq:]) for x in plan.xs]
        self._width = {id(step): self._planned_width(step) for step in self.steps}
        # point contacts: the touchdown's support polygon (see the module docstring)
        self.polygon_rule = tuple(contact_feet(robot)) != FEET
        self.max_shift = float(rule.max_shift if rule.max_shift is not None else
                               POINT_CONTACT_MAX_SHIFT_M if self.polygon_rule else SOLE_MAX_SHIFT_M)
        self._support = ({step.impulse: self._planned_support(step.impulse) for step in self.steps}
                         if self.polygon_rule else {})

    def _com(self, q: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        c = pin.centerOfMass(self.model, self.data, q, v)
        return np.array(c), np.array(self.data.vcom[0])

    def capture_point_error(self, t: float, x: np.ndarray) -> tuple[np.ndarray, float]:
        """``(Δξ, ω)``: the measured minus the planned capture point (x, y) at ``t`` (the
        plan's at its knot nearest in time)."""
        nq = self.model.nq
        c, v = self._com(x[:nq], x[nq:])
        c_ref, v_ref = self._planned_com[self.timing.rows[self.timing.nearest(t)]]
        omega = math.sqrt(GRAVITY / max(float(c_ref[2]), 0.1))
        return _capture_point(c, v, omega) - _capture_point(c_ref, v_ref, omega), omega

    def _planned_support(self, impulse: int) -> tuple[tuple[str, ...], np.ndarray]:
        """The contacts in touch right after the touchdown at knot ``impulse`` and their
        planned placements there (x, y; forward kinematics of the plan's state)."""
        knots = self.plan.problem.knots
        after = knots[impulse + 1] if impulse + 1 < len(knots) else self.plan.problem.terminal
        names = tuple(sorted(after.contacts))
        pin.framesForwardKinematics(self.model, self.data, self.plan.xs[impulse][: self.model.nq])
        points = np.array([self.data.oMf[self._frame_of[n]].translation[:2] for n in names])
        return names, points

    def support_after(self, step: Step, shift: np.ndarray) -> np.ndarray:
        """The support polygon's points (x, y) right after ``step``'s touchdown with the feet
        landing there moved by ``shift`` (x, y) and the others where they landed (their own
        shifts in force)."""
        names, planned = self._support[step.impulse]
        points = planned.copy()
        landing = {s.foot for s in self.steps if s.impulse == step.impulse}
        for i, name in enumerate(names):
            if name in landing:
                points[i] += shift[:2]
                continue
            before = [s for s in self.steps if s.foot == name and s.impulse < step.impulse]
            if before:
                points[i] += before[-1].shift[:2]
        return points

    def stance_holds(self, t: float, x: np.ndarray, omega: float) -> bool:
        """Whether the feet in contact at ``t`` (the executed knot's, where the measured state
        ``x`` has them) span a polygon that holds the measured capture point by the margin
        (or by the plan's own capture point's margin there, where that is smaller): three or
        more point feet (a walk's stance) can take the deviation by their forces, as a
        biped's sole by its CoP, so no touchdown needs to move; two (a trot's diagonal, a
        pace's side) span none."""
        from rh5opt.analysis.stability import convex_hull, polygon_margin

        knots = self.plan.problem.knots
        k = self.timing.rows[self.timing.nearest(t)]
        knot = knots[k] if k < len(knots) else self.plan.problem.terminal
        if len(knot.contacts) < 3:
            return False
        nq = self.model.nq
        pin.framesForwardKinematics(self.model, self.data, x[:nq])
        hull = convex_hull(np.array([self.data.oMf[self._frame_of[n]].translation[:2]
                                     for n in sorted(knot.contacts)]))
        if len(hull) < 3:
            return False
        c, v = self._com(x[:nq], x[nq:])
        m = min(float(np.min(self.margin)),
                polygon_margin(_capture_point(*self._planned_com[k], omega), hull))
        return polygon_margin(_capture_point(c, v, omega), hull) >= m

    def polygon_shift(self, step: Step, t: float, dxi: np.ndarray, omega: float) -> np.ndarray:
        """The point-contact rule's ``Δp`` (x, y, 0) for ``step`` at ``t`` (module docstring)."""
        from rh5opt.analysis.stability import convex_hull, polygon_margin

        rule = self.rule
        xi_plan = _capture_point(*self._planned_com[step.impulse], omega)  # at its touchdown
        xi = xi_plan + rule.gain * dxi * math.exp(omega * (step.t_touchdown - t))
        hull = convex_hull(self.support_after(step, np.zeros(2)))
        shift = np.zeros(3)
        if len(hull) < 3:
            return shift
        # the margin asked for: the rule's, or the plan's own where it is smaller (an unpushed
        # run should not move a foot the plan itself lands with less)
        m = min(float(np.min(self.margin)), polygon_margin(xi_plan, hull))
        unshifted = polygon_margin(xi, hull)
        if unshifted >= m:
            return shift
        # the outward normal at the point of the unshifted polygon nearest to the capture point
        # (from the polygon toward it outside, from it toward the polygon's edge inside)
        starts, edges = hull, np.roll(hull, -1, axis=0) - hull
        along = np.clip(np.einsum("ij,ij->i", xi - starts, edges) / np.einsum("ij,ij->i", edges, edges), 0, 1)
        nearest = starts + along[:, None] * edges
        gap = xi - nearest[np.argmin(np.linalg.norm(xi - nearest, axis=1))]
        if unshifted > 0.0:
            gap = -gap
        if np.linalg.norm(gap) < 1e-12:   # on the boundary: the nearest edge's outward normal
            i = int(np.argmin(np.linalg.norm(xi - nearest, axis=1)))
            gap = np.array([edges[i, 1], -edges[i, 0]])
        u = gap / np.linalg.norm(gap)

        def margin(alpha: float) -> tuple[float, np.ndarray]:
            d = np.clip(alpha * u, -self.max_shift, self.max_shift)
            points = self.support_after(step, d)
            return polygon_margin(xi, convex_hull(points)), d

        low, high = 0.0, math.sqrt(2.0) * self.max_shift
        best, d_high = margin(high)
        if best < m:   # out of reach: as far as the clip allows, where that helps at all
            if best > unshifted + POLYGON_SHIFT_TOLERANCE_M:
                shift[:2] = d_high
            return shift
        while high - low > POLYGON_SHIFT_TOLERANCE_M:
            mid = 0.5 * (low + high)
            if margin(mid)[0] >= m:
                high = mid
            else:
                low = mid
        shift[:2] = margin(high)[1]
        return shift

    def shift_for(self, step: Step, t: float, dxi: np.ndarray, omega: float) -> np.ndarray:
        """The rule's ``Δp`` (x, y, 0) for ``step`` at ``t`` from the capture-point error
        (on point contacts, :meth:`polygon_shift`)."""
        if self.polygon_rule:
            return self.polygon_shift(step, t, dxi, omega)
        rule = self.rule
        excess = np.sign(dxi) * np.maximum(np.abs(dxi) - self.margin, 0.0)
        shift = np.zeros(3)
        shift[:2] = np.clip(rule.gain * excess * math.exp(omega * (step.t_touchdown - t)),
                            -self.max_shift, self.max_shift)
        side, y_land, y_other = self._width[id(step)]
        if side:
            width = abs(y_land - y_other) if rule.min_width is None else rule.min_width
            y_new = y_land + shift[1]
            if side * (y_new - y_other) < width:
                shift[1] = y_other + side * width - y_land
        return shift

    def needed_shift(self, step: Step, tau: float, dxi: np.ndarray, omega: float) -> np.ndarray:
        """The shift (x, y) a touchdown after ``tau`` seconds needs: the rule's ``Δp``
        before clipping and the width limit."""
        excess = np.sign(dxi) * np.maximum(np.abs(dxi) - self.margin, 0.0)
        return self.rule.gain * excess * math.exp(omega * tau)

    def within_reach(self, step: Step, needed: np.ndarray) -> bool:
        """Whether the foothold can take ``needed`` (x, y): within ``max_shift`` per axis
        and sideways no narrower than the rule's width (the plan's stance)."""
        if np.any(np.abs(needed) > self.max_shift + 1e-12):
            return False
        side, y_land, y_other = self._width[id(step)]
        if side:
            width = abs(y_land - y_other) if self.rule.min_width is None else self.rule.min_width
            if side * (y_land + needed[1] - y_other) < width - 1e-12:
                return False
        return True

    def sooner_knots(self, step: Step, t: float, dxi: np.ndarray, omega: float) -> int:
        """The re-timing rule (:mod:`rh5opt.mpc.timing`): how many knots sooner ``step``
        should land, measured at ``t`` (0: keep its timing)."""
        _, ahead = self.timing.remaining(step, self.timing.nearest(t))
        j, j_max = self._first_within_reach(step, t, dxi, omega, len(ahead), step.swing,
                                            self.timing_rule.min_remaining_s, step.advanced_knots)
        if j is not None:
            return j
        needed = self.needed_shift(step, step.t_touchdown - t, dxi, omega)
        if self.narrower(step, needed):  # toward the stance foot: no touchdown time helps
            return 0
        return j_max if self.outside_stance_region(dxi) else 0

    def narrower(self, step: Step, needed: np.ndarray) -> bool:
        """Whether the shift ``needed`` (x, y) would put the foot narrower than the rule's
        width (toward the stance foot, which the foothold never takes)."""
        side, y_land, y_other = self._width[id(step)]
        if not side:
            return False
        width = abs(y_land - y_other) if self.rule.min_width is None else self.rule.min_width
        return bool(side * (y_land + needed[1] - y_other) < width - 1e-12)

    def outside_stance_region(self, dxi: np.ndarray) -> bool:
        """Whether the capture-point error ``dxi`` (x, y) leaves the region the stance
        foot's CoP can hold: beyond the timing rule's ``region`` per axis (None: half the
        foot's size, the sole's edge from its centre)."""
        region = self.timing_rule.region
        if region is None:
            region = 2.0 * self.margin if self.rule.cop_margin is None else self._half_foot()
        return bool(np.any(np.abs(dxi) > np.asarray(region, dtype=float)))

    def _half_foot(self) -> np.ndarray:
        size = self.plan.problem.robot.foot_size
        if size is None:
            raise ValueError("the timing rule needs a region for a robot without a foot size")
        return 0.5 * np.asarray(size, dtype=float)

    def sooner_lift_knots(self, step: Step, t: float, dxi: np.ndarray, omega: float) -> int:
        """In the double support before ``step``'s lift-off: how many of its knots ahead
        to leave out (0: keep them), by the same rule as :meth:`sooner_knots` on the
        step's touchdown (which comes as much sooner), keeping ``min_double_s``."""
        rule, timing = self.timing_rule, self.timing
        if not step.support or rule.min_double_s is None:
            return 0
        start = timing.nearest(t)
        first = timing.position(step.support[0])
        if first is None or first > start:
            return 0
        ahead = [r for r in step.support if r in timing.rows and timing.rows.index(r) >= start]
        j, j_max = self._first_within_reach(step, t, dxi, omega, len(ahead), step.support,
                                            rule.min_double_s, step.advanced_support)
        if j is not None:
            return j
        return j_max if self.outside_stance_region(dxi) else 0

    def _first_within_reach(self, step: Step, t: float, dxi: np.ndarray, omega: float, n_ahead: int,
                            knots: list[int], keep_s: float, advanced: int) -> tuple[int | None, int]:
        """``(j, j_max)``: the fewest knots ``j`` (of the ``n_ahead`` of ``knots`` still ahead)
        to leave out so that ``step``'s touchdown, ``j`` knots sooner, is within the
        foothold's reach (None: no such ``j``), and the most that may be left out: ``keep_s``
        seconds of them kept (at least one knot), at most the timing rule's ``max_advance``
        of ``knots`` in all, of which ``advanced`` are out already."""
        dt = float(self.plan.dts()[knots[0]])
        keep = max(1, int(math.ceil(keep_s / dt - 1e-9)))
        budget = int(math.floor(self.timing_rule.max_advance * len(knots) + 1e-9)) - advanced
        j_max = max(0, min(n_ahead - keep, budget))
        for j in range(j_max + 1):
            if self.within_reach(step, self.needed_shift(step, step.t_touchdown - j * dt - t, dxi, omega)):
                return j, j_max
        return None, j_max

    def _retime(self, step: Step, t: float, j: int, lift: bool = False) -> None:
        timing = self.timing
        original = lambda r: self._original[r]  # noqa: E731
        if lift:
            timing.lift_sooner(step, step.support, timing.nearest(t), j, t, step.shift[:2], original)
            step.advanced_support += j
        else:
            timing.advance(step, timing.nearest(t), j, t, step.shift[:2], original=original)
            step.advanced_knots += j
        for other in self.steps:  # this step and every later one come sooner
            other.t_lift, other.t_touchdown = timing.lift_off(other), timing.touchdown(other)

    def adapt(self, t: float, x: np.ndarray) -> None:
        """Before a solve measured at ``t`` in state ``x``: the steps' timing (with a timing
        rule) and shifts. Write them into the window's knots with :meth:`apply`. On point
        contacts a stance that holds the capture point (:meth:`stance_holds`) leaves every
        step as it is."""
        dxi, omega = self.capture_point_error(t, x)
        held = None  # whether the stance holds it: asked once, where a step may change
        for step in self.steps:
            if step.landed:
                continue
            if t >= step.t_touchdown - 1e-9:
                step.landed = True
                continue
            lifting = t < step.t_lift - 1e-9 and self.timing_rule is not None
            swinging = step.t_lift - 1e-9 <= t <= step.t_touchdown - self.rule.freeze_s
            if not (lifting or swinging):
                continue
            if held is None:
                held = self.polygon_rule and self.stance_holds(t, x, omega)
            if held:  # the stance takes the deviation: timing and shifts stay as they are
                continue
            if lifting:
                j = self.sooner_lift_knots(step, t, dxi, omega)
                if j:
                    self._retime(step, t, j, lift=True)
            else:
                if self.timing_rule is not None:
                    j = self.sooner_knots(step, t, dxi, omega)
                    if j:
                        self._retime(step, t, j)
                        self.timing.changes[-1].shift = tuple(
                            float(v) for v in self.shift_for(step, t, dxi, omega)[:2])
                step.shift = self.shift_for(step, t, dxi, omega)
                step.adapted_updates += bool(step.shift.any())

    def update(self, t: float, x: np.ndarray, k0: int, n: int) -> None:
        """Before the solve of the window ``k0 .. k0+n`` (plan knots, the plan's timing)
        measured at ``t`` in state ``x``: :meth:`adapt`, then the window's parameters."""
        self.adapt(t, x)
        self._apply(range(k0, min(k0 + n + 1, self.plan.T)))

    def apply(self, rows, end: int) -> None:
        """Write the parameters in force into the plan knots ``rows`` and ``end`` (a window
        of :attr:`timing`)."""
        self._apply(sorted({*rows, *([end] if end < self.plan.T else [])}))

    def _planned_width(self, step: Step) -> tuple[float, float, float]:
        """``(side, y_land, y_other)``: the planned landing and the stance sole sideways (at
        lift-off); side ±1 (0 for a robot without two soles, or a foot not one of them)."""
        soles = self.plan.problem.robot.soles
        land = self._slot(step.impulse, f"land_{step.foot}.ref")
        if land is not None:
            y_land = float(self._original[step.impulse][land][1])
        else:  # no landing cost: the last tracked placement
            track = self._slot(step.swing[-1], f"track_{step.foot}.ref")
            y_land = float(self._original[step.swing[-1]][track][10])
        if soles is None or step.foot not in FEET or tuple(contact_feet(self.plan.problem.robot)) != FEET:
            return 0.0, y_land, 0.0
        q = self.plan.xs[step.swing[0]][: self.model.nq]
        pin.framesForwardKinematics(self.model, self.data, q)
        other = soles[1 - FEET.index(step.foot)]
        y_other = float(self.data.oMf[self.model.getFrameId(other)].translation[1])
        return math.copysign(1.0, y_land - y_other), y_land, y_other

    def _slot(self, k: int, name: str) -> slice | None:
        slot = self._layouts[k].slots.get(name)
        if slot is None:
            return None
        start, n = slot
        return slice(start, start + n)

    def _shifted_steps(self) -> list:
        """The steps whose shift is not zero."""
        return [step for step in self.steps if step.shift.any()]

    def parameters(self, k: int, shifted: list | None = None) -> np.ndarray:
        """Knot ``k``'s parameters under the shifts in force (``shifted``: the steps whose
        shift is not zero, if the caller has them)."""
        timing = self.timing
        p = timing.base_parameters(k, self._original[k])
        for step in self._shifted_steps() if shifted is None else shifted:
            if k < step.swing[0]:
                continue
            if k <= step.swing[-1] and step.advanced_knots:  # re-timed: its new progress
                s = _smoothstep(timing.progress(k, step.swing))
            elif k <= step.swing[-1]:
                s = _smoothstep((self.plan.times[k + 1] - step.planned_lift)
                                / (step.planned_touchdown - step.planned_lift))
            else:
                s = 1.0
            foot = step.foot
            for name in (f"track_{foot}.ref", f"land_{foot}.ref", f"{foot}_ref"):
                sl = self._slot(k, name)
                if sl is None:
                    continue
                at = sl.start + (9 if sl.stop - sl.start == 12 else 0)  # a placement: R, then p
                p[at:at + 3] += s * step.shift
        return p

    def _apply(self, rows) -> None:
        """Write :meth:`parameters` into the evaluator's knots ``rows`` where they differ
        from what it holds. A knot that holds the plan's parameters (never written, or
        written back) and that no shift in force reaches, before any re-timing, is skipped
        without computing them: they are the plan's (most knots of most updates: ~0.2 ms
        of an update on W2 and J2). The same rows under the same shifts and timing as the
        last call are left as that call wrote them (this module is the only writer of the
        knots' parameters during a run): the update after the preparation of its window
        (:meth:`rh5opt.mpc.controller.MPCController.prepare_next`) where no push moved a step
        (ANYmal's walk: ~0.5 ms of the update)."""
        state = (tuple(rows), self.timing.version,
                 tuple(step.shift.tobytes() for step in self.steps))
        if state == self._applied:
            return
        self._applied = state
        ev = self.evaluator
        written = self._written
        # the shifted steps once per call, not per knot and step (a quadruped's eight steps
        # at 60 knots: ~0.9 ms of an ANYmal update)
        shifted = self._shifted_steps()
        reach = None if self.timing.changed else min(
            (step.swing[0] for step in shifted), default=self.plan.T + 1)
        for k in rows:
            if reach is not None and k < reach and k not in written:
                continue
            p = self.parameters(k, shifted)
            if not np.array_equal(p, ev.knot_parameters(k)):
                ev.set_knot_parameters(k, p)
                if np.array_equal(p, self._original[k]):
                    written.discard(k)
                else:
                    written.add(k)
