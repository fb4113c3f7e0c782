"""Case files: a motion stated in TOML, turned into one or more :class:`Problem` objects.

A case names its robot (bundled name, example-robot-data name or URDF path; variant, sole
frames, foot size), contact and cost settings, solver settings and a list of phases::

    name = "walk-dynamic"
    title = "W2 — dynamic walking"

    [robot]
    name = "rh5"
    variant = "fixed-arms"
    foot_size = [0.20, 0.08]

    [contacts]
    gains = [0.0, 40.0]

    [costs]
    state = 10.0
    ctrl = 0.1

    [solver]
    max_iter = 500

    [[phases]]
    kind = "double"
    knots = 12
    dt = 0.03

Phase kinds: ``double`` (``com``, ``com_profile``), ``step`` (``swing``, ``length``,
``height``, ``yaw``, ``com``, ``com_profile``; ``length`` is how far the swing foot moves forward,
along x, from where it stands to where it lands, m — not the distance between the feet:
W2's two ``length = 0.40`` steps each move one foot 0.40 m, so the feet end side by side
0.40 m ahead; ``height`` is the apex of the swing foot's reference above its start;
``yaw``: radians the swinging sole turns),
``flight`` (``length``: how far both feet move forward, along x, from take-off to
landing, m — the jump length; ``height``: the apex of the feet's reference above take-off;
``knots = "auto"`` gives the ballistic flight time of the height), ``impulse`` (``feet``). Any phase may override cost weights in a ``costs``
table.

Any robot, any contacts: ``[robot] contacts = [{frame = "LF_FOOT"}, ...]`` declares contact
frames (``name``, ``frame``, ``kind`` ``"point"`` or ``"surface"``, ``size`` for a surface,
``mu``); without it a biped's soles are the surfaces ``left`` and ``right`` and an
example-robot-data quadruped stands on its four feet (:mod:`rh5opt.robot`). ``[robot] effort``
replaces the URDF's effort limits (N·m or N): one number for every joint, or a table
``joint = limit`` (example-robot-data's Solo12 states a placeholder 1000 N·m). The **general
phase** ``kind = "general"`` names the active ``contacts = [...]``, the moving ones
``swing = { NAME = { length = 0.1 | target = [dx, dy, dz], height = 0.05 } }``, the CoM
target's ``com_shift = [dx, dy, dz]`` (from the current target, or with ``com_start =
"contacts"`` from the contacts' centroid), ``com_profile``, ``costs``, and ``flight = true``
for a phase without contact; ``impulse`` takes ``contacts = [...]`` (any subset; ``land =
"swing_end"`` lands them at their last swing reference). The biped kinds above are shorthand
for these. A ``[gait]`` table (:mod:`rh5opt.gaits`: quadruped ``walk``, ``trot``, ``pace``,
``bound``, ``jump``) expands into phases, before the case's own ``[[phases]]``, which follow (``biped-walk``: a
biped's walk in its own kinds).
``[costs]`` also takes the state weights' ω (``state_base_orientation``, ``state_joints``,
``state_base_velocity``, ``state_joint_velocity``, ``impulse_joints``; see
:class:`rh5opt.phases.CostSettings`). ``[sequence] count = n`` solves the phases ``n`` times in a row, each problem starting
from the previous one's final state (thesis Eq. 5.1). ``[limits]`` (``memory_gb``,
``compile_minutes``) raises the maxima of the size guard (:mod:`rh5opt.case.size`). ``[mpc]``
(``box_qp_while_infeasible``, :class:`MPCTable`) holds the case's defaults for ``rh5opt mpc``
and ``rh5opt export-c --mpc``, which no offline solve reads. Every
table accepts only its own keys, and every value is checked for its type and range when the
case is read: an error names the file, the key and the valid values.

A case is named by a shipped name or short name (``walk-dynamic``, ``W2``) or by a path;
:func:`resolve_case_path` states how the two are told apart.

A case can be edited by key path, as a parameter study does: ``case.set("phases[1].height",
0.05)`` or ``case.with_overrides({"phases[1].height": 0.05, "solver.max_iter": 50})`` return
a new :class:`Case`, validated as a case file is. A key path names tables by key and lists by
index (``robot.foot_size[0]``, ``phases[3].com[0]``, ``phases[1].costs.track``); the edit is
made on the case's TOML data (``Case.data``), so every key a case file can hold is
reachable, and derived values follow (a flight with ``knots = "auto"`` gets the flight time
of its new height).
"""

from __future__ import annotations

import copy
import math
import os
import re
import sys
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rh5opt.util.errors import unknown_name_error
from rh5opt.phases import (COM_PROFILES, COST_TERMS, FEET, STATE_WEIGHT_KEYS, ContactSettings,
                           CostSettings, FreeTimeStep, PhaseBuilder, ballistic_flight_knots)
from rh5opt.gaits import GAIT_KEYS, GaitError, expand_gait
from rh5opt.problem import Problem
from rh5opt.robot import Robot, load_robot
from rh5opt.case.size import SizeLimits, check_case_size
from rh5opt.solvers.settings import DEFAULT_MAX_ITER

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib


TOP_KEYS = ("name", "title", "description", "thesis", "expected", "robot", "contacts", "costs",
            "solver", "phases", "sequence", "limits", "gait", "surfaces", "mpc")
SURFACE_KEYS = ("name", "height", "normal", "center", "extent")
ROBOT_KEYS = ("name", "variant", "soles", "foot_size", "locked", "posture", "contacts", "effort")
ROBOT_CONTACT_KEYS = ("name", "frame", "kind", "size", "mu", "offset")
CONTACT_KEYS = ("gains", "mu", "friction_facets", "friction_inner", "restitution")
COST_KEYS = (*COST_TERMS, *STATE_WEIGHT_KEYS)
SOLVER_KEYS = ("name", "max_iter", "th_stop", "init_reg", "control_bounds", "hard",
               "constraint_tolerance")
SEQUENCE_KEYS = ("count",)
MPC_KEYS = ("box_qp_while_infeasible", "alphas", "line_search", "rate", "feedback", "plan")
#: ``[mpc].feedback``: the 1 kHz law between updates (:class:`MPCTable`).
MPC_FEEDBACK = ("riccati", "pd")
LIMIT_KEYS = ("memory_gb", "compile_minutes")
PHASE_KEYS = {
    "double": ("kind", "name", "knots", "dt", "com", "com_profile", "costs"),
    "step": ("kind", "name", "knots", "dt", "swing", "length", "height", "yaw", "com",
             "com_profile", "costs", "surface"),
    "flight": ("kind", "name", "knots", "dt", "length", "height", "costs"),
    "impulse": ("kind", "name", "feet", "contacts", "land", "costs"),
    "general": ("kind", "name", "knots", "dt", "contacts", "swing", "com_shift", "com_start",
                "com_profile", "costs", "flight"),
}
SWING_KEYS = ("length", "target", "height", "surface")
LANDINGS = ("placement", "swing_end")
COM_STARTS = ("target", "contacts")
SOLVERS = ("box-fddp", "fddp")
#: Free phase durations (rh5opt.knots.free_dt): a phase with knots may tie its time step
#: to another's, and ``[costs] time`` weighs the total duration.
for _kind in ("double", "step", "flight"):
    PHASE_KEYS[_kind] = (*PHASE_KEYS[_kind], "same_dt_as")
COST_KEYS = (*COST_KEYS, "time")
#: Keys of a free time step, ``dt = { min = ..., max = ..., init = ... }`` (s).
FREE_DT_KEYS = ("min", "max", "init")


@dataclass(frozen=True)
class Range:
    """The values a numeric case key may take: ``minimum``/``maximum`` inclusive unless
    ``open_minimum`` (then ``> minimum``); ``unit`` for messages; ``integer`` for counts."""

    minimum: float
    maximum: float
    unit: str = ""
    integer: bool = False
    open_minimum: bool = False

    def describe(self) -> str:
        low = "(" if self.open_minimum else "["
        unit = f" {self.unit}" if self.unit else ""
        return (f"{'an integer' if self.integer else 'a number'} in {low}{self.minimum:g}, "
                f"{self.maximum:g}]{unit}")

    def holds(self, value) -> bool:
        if not (isinstance(value, (int, float)) and not isinstance(value, bool)
                and math.isfinite(value)):
            return False
        if self.integer and not isinstance(value, int):
            return False
        low_ok = value > self.minimum if self.open_minimum else value >= self.minimum
        return low_ok and value <= self.maximum


#: The range of every numeric key of a case file, by schema path: ``table.key``, ``[]`` for
#: an array's entries, ``*`` for any key of a table, ``phases.<kind>.key`` for a phase's.
#: Bounds are what a motion of a legged robot can mean, not what one robot can do (that
#: is the solver's to find): a swing apex under its start (``height < 0``), a time step of
#: seconds or a friction coefficient of 100 describe no motion. tests/test_case_ranges.py
#: checks that every numeric value a shipped case holds has a range here.
RANGES: dict[str, Range] = {
    "robot.foot_size[]": Range(0.0, 2.0, "m", open_minimum=True),
    "robot.posture.*": Range(-100.0, 100.0, "rad or m"),
    "robot.effort": Range(0.0, 1e5, "N·m or N", open_minimum=True),
    "robot.effort.*": Range(0.0, 1e5, "N·m or N", open_minimum=True),
    "contacts.gains[]": Range(0.0, 1e6, "1/s^2 and 1/s"),
    "contacts.mu": Range(0.0, 10.0, open_minimum=True),
    "contacts.friction_facets": Range(2, 64, integer=True),
    "contacts.restitution": Range(0.0, 1.0),
    "costs.*": Range(0.0, 1e15),
    "solver.max_iter": Range(0, 1_000_000, integer=True),
    "solver.th_stop": Range(0.0, 1e6, open_minimum=True),
    "solver.init_reg": Range(0.0, 1e9),
    "mpc.alphas[]": Range(0.0, 1.0, open_minimum=True),
    "mpc.rate": Range(0.0, 1000.0, "Hz", open_minimum=True),
    "solver.constraint_tolerance": Range(0.0, 1e3, open_minimum=True),
    "sequence.count": Range(1, 1000, integer=True),
    "limits.*": Range(0.0, 1e6, open_minimum=True),
    "phases.*.knots": Range(1, 10**9, integer=True),  # the size guard refuses the too large
    "phases.*.dt": Range(0.0, 1.0, "s", open_minimum=True),
    "phases.*.dt.min": Range(0.0, 1.0, "s", open_minimum=True),
    "phases.*.dt.max": Range(0.0, 1.0, "s", open_minimum=True),
    "phases.*.dt.init": Range(0.0, 1.0, "s", open_minimum=True),
    "phases.*.costs.*": Range(0.0, 1e15),
    "phases.*.com[]": Range(-10.0, 10.0, "m"),
    "phases.step.length": Range(-2.0, 2.0, "m"),
    "phases.step.height": Range(0.0, 2.0, "m"),
    "phases.step.yaw": Range(-math.pi, math.pi, "rad"),
    "phases.flight.length": Range(-10.0, 10.0, "m"),
    "phases.flight.height": Range(0.0, 5.0, "m"),
    "phases.general.swing.*.length": Range(-2.0, 2.0, "m"),
    "phases.general.swing.*.height": Range(0.0, 2.0, "m"),
    "phases.general.swing.*.target[]": Range(-10.0, 10.0, "m"),
    "phases.general.com_shift[]": Range(-10.0, 10.0, "m"),
    "robot.contacts[].size[]": Range(0.0, 2.0, "m", open_minimum=True),
    "robot.contacts[].mu": Range(0.0, 10.0, open_minimum=True),
    "robot.contacts[].offset[]": Range(-2.0, 2.0, "m"),
    "gait.cycles": Range(1, 100, integer=True),
    "gait.step_length": Range(-2.0, 2.0, "m"),
    "gait.step_height": Range(0.0, 2.0, "m"),
    "gait.dt": Range(0.0, 1.0, "s", open_minimum=True),
    "gait.step_knots": Range(2, 10**6, integer=True),
    "gait.support_knots": Range(1, 10**6, integer=True),
    "gait.ground_knots": Range(1, 10**6, integer=True),
    "gait.flying_knots": Range(1, 10**6, integer=True),
    "gait.jump_height": Range(0.0, 5.0, "m"),
    "gait.jump_length[]": Range(-10.0, 10.0, "m"),
    "gait.steps": Range(1, 1000, integer=True),
    "surfaces[].height": Range(-10.0, 10.0, "m"),
    "surfaces[].normal[]": Range(-1e3, 1e3),
    "surfaces[].center[]": Range(-100.0, 100.0, "m"),
    "surfaces[].extent[]": Range(0.0, 100.0, "m", open_minimum=True),
}


def key_range(path: str) -> Range:
    """The :data:`RANGES` entry of a schema path (``phases.step.height``): the matching entry
    with the fewest ``*``. Raises KeyError for a key without a numeric range."""
    parts = path.split(".")
    matches = [pattern for pattern in RANGES
               if len(pattern.split(".")) == len(parts)
               and all(p in ("*", q) for p, q in zip(pattern.split("."), parts))]
    if not matches:
        raise KeyError(path)
    return RANGES[min(matches, key=lambda pattern: pattern.count("*"))]


COM_TARGETS = ("left", "right", "mid")

#: Short names of the shipped cases (``rh5opt solve W2`` = ``rh5opt solve walk-dynamic``).
ALIASES = {"W1": "walk-static", "W2": "walk-dynamic", "W2-half": "walk-dynamic-half",
           "J1": "jump-vertical", "J2": "jump-forward", "J3": "jump-obstacles"}


class CaseError(ValueError):
    """A case file that cannot be turned into a problem; the message says where and why."""


@dataclass
class SolverTable:
    """``[solver]``: the DDP-family solver and its settings (:meth:`settings` gives them as
    the solvers take them).

    ``hard = true`` makes the barrier terms (friction cone with unilaterality, CoP, joint
    limits) hard constraints, solved by the augmented-Lagrangian loop over this solver
    (``rh5opt solve --hard-constraints`` does the same for one run); they then hold to
    ``constraint_tolerance`` (default 1e-6, in each constraint's units: N, N·m, rad,
    rad/s), and ``th_stop`` is the final inner (stationarity) tolerance.
    """

    name: str = "box-fddp"
    max_iter: int = DEFAULT_MAX_ITER
    th_stop: float = 1e-7
    init_reg: float = 0.1
    control_bounds: str = "effort"
    hard: bool = False
    constraint_tolerance: float = 1e-6

    def settings(self):
        """The :class:`rh5opt.solvers.SolverSettings` of this table (solver kind and
        ``th_stop``; every other setting the solvers' default)."""
        from rh5opt.solvers.settings import SolverSettings

        return SolverSettings(kind=self.name, th_stop=self.th_stop)


@dataclass(frozen=True)
class MPCTable:
    """``[mpc]``: the case's defaults for the receding-horizon controller (``rh5opt mpc``,
    ``rh5opt export-c --mpc``); offline solves never read it.

    ``box_qp_while_infeasible``: the window solves' box-FDDP setting of that name
    (:class:`rh5opt.solvers.SolverSettings`): the box QP gives the gains of bounded knots
    while the warm start is infeasible, which every MPC warm start is at its first knot. Off
    by default (box-FDDP's rule, Crocoddyl's): on the short walk it lowered the push recovery
    (docs/guide/mpc.md, "Warm starts the line search accepts"). A jump whose take-off torques
    sit on their bounds (J2) sets it: without it a third of its updates reject every
    line-search step (ten rollouts each, the slowest updates). An explicit
    ``solver_options`` of :func:`rh5opt.mpc` overrides it.

    ``alphas``: the window solves' line-search step lengths (decreasing, in (0, 1], the first
    1), None for the solvers' ten halvings 1 ... 1/512: a real-time budget on the rollouts of
    an update that rejects every step (ten by default). J3 within its torque limits sets
    1 ... 1/8 (docs/guide/mpc.md, "Every shipped case").

    ``line_search``: the window solves' line search after a rejected trial
    (:attr:`rh5opt.solvers.SolverSettings.line_search`), None for the solvers' default
    (``"backtracking"``, Crocoddyl's: the next step length); ``"interpolating"`` skips, up to
    4 at once, the step lengths a quadratic fit of the rejected trial predicts rejected. J2
    sets ``"interpolating"``: its slowest updates tried 9-10 of the ten step lengths, 2-4 with
    it (docs/guide/mpc.md, "The line search").

    ``rate``: updates per second of simulated time (``rh5opt mpc --rate``), None for one per
    knot of the plan's first phase (1/dt). Between updates the 1 kHz policy runs on the last
    solve's gains, so a heavy robot may re-plan every second knot (J3, RH5 with every joint).

    ``feedback``: the law of the 1 kHz policy between updates (:mod:`rh5opt.mpc.policy`):
    ``"riccati"`` (default) the window solve's gains, ``u = u* − K (x ⊖ x*)``; ``"pd"`` joint
    PD around the update's reference, ``u = u* − kp (q − q*) − kd (v − v*)`` on the joints
    with the simulator's PD gains (``kp = effort / 0.02 rad``, ``kd = 0.01 s · kp``). For a
    robot whose window gains at an impact are far beyond its motors (solo12-jump: 12 770
    N·m/rad against 2.7 N·m motors at its landing, docs/guide/mpc.md). ``export-c --mpc``
    exports the law with its gains (``RH5_MPC_FEEDBACK_PD``, the manifest's ``pd_gains``).

    ``plan``: edits of this case by key path (as ``--set`` makes them, e.g.
    ``{"solver.control_bounds": "effort"}``) for the plan the MPC follows and solves its
    windows on: a case whose offline plan cannot be tracked (J3 as the thesis planned it asks
    for more torque than RH5 has) states the plan its controller follows. An edit of a key
    the caller set (:attr:`Case.overrides`) is left out: the caller's value wins
    (:meth:`Case.for_mpc`).
    """

    box_qp_while_infeasible: bool = False
    alphas: tuple[float, ...] | None = None
    line_search: str | None = None
    rate: float | None = None
    feedback: str = "riccati"
    plan: Mapping[str, Any] = field(default_factory=dict)

    #: The fields that are settings of the window solves (:meth:`solver_options`).
    SOLVER_FIELDS = ("box_qp_while_infeasible", "alphas", "line_search")

    def solver_options(self, overrides: Mapping[str, Any] | None = None) -> dict:
        """The window solves' settings this table asks for (``solver_options`` of
        :func:`rh5opt.mpc`): its solver keys that differ from the default, then
        ``overrides`` (a caller's explicit settings, which win over the case's)."""
        default = MPCTable()
        return {**{name: getattr(self, name) for name in self.SOLVER_FIELDS
                   if getattr(self, name) != getattr(default, name)}, **(overrides or {})}


@dataclass
class Case:
    """A parsed case file: everything needed to build its problem(s)."""

    name: str
    source: Path | None
    robot_spec: dict
    contacts: ContactSettings
    costs: CostSettings
    solver: SolverTable
    phases: list[dict]
    count: int = 1
    title: str = ""
    description: str = ""
    expected: dict = field(default_factory=dict)
    limits: SizeLimits = field(default_factory=SizeLimits)
    #: ``[costs] time``: weight (cost per second) of the motion's total duration; it
    #: matters only with free time steps (a phase's ``dt = { min, max }``).
    time_weight: float = 0.0
    #: The case's TOML data as read (what :meth:`set` edits); treat as read-only.
    data: dict = field(default_factory=dict, repr=False, compare=False)
    #: The case's ``[[surfaces]]`` (besides the floor), :class:`rh5opt.phases.Surface`.
    surfaces: tuple = ()
    #: The case's ``[mpc]``, :class:`MPCTable`.
    mpc: MPCTable = field(default_factory=MPCTable)
    #: The key paths :meth:`with_overrides` set on the case file's data, in order (a caller's
    #: ``--set``); what :meth:`for_mpc` leaves to the caller.
    overrides: tuple[str, ...] = field(default=(), compare=False)

    def get(self, key: str) -> Any:
        """The value at ``key`` (a key path such as ``"phases[1].height"``) in :attr:`data`."""
        node: Any = self.data
        steps = parse_key_path(key)
        for i, step in enumerate(steps):
            node = _child(node, step, _path_text(steps[:i]), self.source, create=False)
        return copy.deepcopy(node)

    def set(self, key: str, value: Any) -> Case:
        """A new case with ``key`` set to ``value`` (see :meth:`with_overrides`)."""
        return self.with_overrides({key: value})

    def with_overrides(self, overrides: Mapping[str, Any]) -> Case:
        """A new case with each key path of ``overrides`` set, validated as a case file.

        An unknown key raises a :class:`CaseError` listing the valid keys at that place; a
        value whose type differs from the one it replaces (a string for a number, ...) or
        that the case format rejects raises one naming the key. ``self`` is not changed.
        """
        data = copy.deepcopy(self.data)
        for key, value in overrides.items():
            _set_path(data, key, _plain(value), self.source)
        edited = parse_case(data, self.source)
        edited.overrides = self.overrides + tuple(k for k in overrides if k not in self.overrides)
        return edited

    def mpc_edits(self) -> dict[str, Any]:
        """The ``[mpc] plan`` edits (:class:`MPCTable`) :meth:`for_mpc` applies: all but those
        of keys the caller set (:attr:`overrides`, which win), or that lie within or around
        one (``solver`` and ``solver.control_bounds``)."""
        return {key: value for key, value in self.mpc.plan.items()
                if not any(_same_or_within(key, given) for given in self.overrides)}

    def for_mpc(self) -> Case:
        """The case the MPC plans and follows (``rh5opt mpc``, ``rh5opt export-c --mpc``):
        this one with its :meth:`mpc_edits`; ``self`` where there are none."""
        edits = self.mpc_edits()
        return self.with_overrides(edits) if edits else self


    def robot(self) -> Robot:
        """The robot of ``[robot]``; a bad name, variant, joint or frame is a CaseError."""
        spec = dict(self.robot_spec)
        try:
            return load_robot(spec.pop("name"), **spec)
        except CaseError:
            raise
        except ValueError as exc:
            raise CaseError(_where(self.source, f"[robot]: {exc}")) from exc

    def free_time_steps(self, values: Mapping[str, float] | None = None) -> dict[int, FreeTimeStep]:
        """The free time step of each phase (by index) that has one: its group (the name of
        the phase whose ``dt`` table it uses), bounds, and value (``values[group]`` where
        given, else the table's ``init``, else the midpoint of its bounds)."""
        return free_time_steps(self.phases, values, self.source)

    def build(self, robot: Robot | None = None, x0: np.ndarray | None = None,
              index: int = 0, time_steps: Mapping[str, float] | None = None) -> Problem:
        """The problem of this case (``index``-th of a sequence), starting from ``x0``;
        ``time_steps``: values of the free time steps by group (:meth:`free_time_steps`).

        Refuses (ValueError with the figures) a case beyond its size limits
        (:mod:`rh5opt.case.size`) before any knot is made.
        """
        robot = robot or self.robot()
        check_case_size(self, robot, self.limits)
        name = self.name if self.count == 1 else f"{self.name}[{index + 1}/{self.count}]"
        b = PhaseBuilder(robot, name, x0=x0, costs=self.costs, contacts=self.contacts,
                         control_bounds=self.solver.control_bounds, surfaces=self.surfaces)
        steps = self.free_time_steps(time_steps)
        for i, phase in enumerate(self.phases):
            _add_phase(b, phase, f"phases[{i}]", self.source, steps.get(i))
        try:
            problem = b.build()
        except ValueError as exc:
            raise CaseError(_where(self.source, str(exc))) from exc
        problem.info.update({"case": self.name, "index": index, "count": self.count})
        if steps:
            problem.info["time_weight"] = float(self.time_weight)
        return problem


def _where(source: Path | None, what: str) -> str:
    return f"{source.name if source else 'case'}: {what}"


def _check_keys(table: Any, allowed, what: str, source) -> dict:
    if not isinstance(table, dict):
        raise CaseError(_where(source, f"{what} must be a table, not {_type(table)}"))
    for key in table:
        if key not in allowed:
            err = unknown_name_error("key", key, allowed, context=what)
            raise CaseError(_where(source, str(err)))
    return table


def _type(value: Any) -> str:
    """How a TOML value's type reads in a message."""
    return {bool: "a boolean", int: "an integer", float: "a number", str: "a string",
            list: "an array", dict: "a table"}.get(type(value), type(value).__name__)


def _ranged(value, schema: str, what: str, source):
    """``value`` if it is in the range of ``schema`` (a :data:`RANGES` path), else a
    CaseError naming ``what`` (the key as the user wrote it) and the range."""
    allowed = key_range(schema)
    if not allowed.holds(value):
        if value is None:
            raise CaseError(_where(source, f"{what} is missing: give {allowed.describe()}"))
        raise CaseError(_where(source, f"{what} must be {allowed.describe()}, not {value!r}"))
    return value


def _text(value, what: str, source) -> str:
    if not isinstance(value, str):
        raise CaseError(_where(source, f"{what} must be a string, not {_type(value)} {value!r}"))
    return value


def _choice(value, valid, kind: str, what: str, source) -> str:
    """``value`` if it is one of ``valid`` (names of a ``kind``, found at ``what``)."""
    if not isinstance(value, str):
        raise CaseError(_where(source, f"{what} must be one of {', '.join(map(repr, valid))}, "
                                       f"not {_type(value)} {value!r}"))
    if value not in valid:
        raise CaseError(_where(source, str(unknown_name_error(kind, value, valid, context=what))))
    return value


def _array(value, what: str, source, length: int | None = None) -> list:
    if not isinstance(value, list) or (length is not None and len(value) != length):
        size = f"{length} " if length is not None else ""
        raise CaseError(_where(source, f"{what} must be an array of {size}values, not {value!r}"))
    return value


def _weights(table: dict, what: str, source, schema: str = "costs") -> None:
    for term, w in table.items():
        _ranged(w, f"{schema}.*", f"{what}.{term}", source)


def _flight_knots(phase: dict, what: str, source) -> int:
    knots = phase.get("knots", "auto")
    if knots == "auto":
        h = _ranged(phase.get("height"), "phases.flight.height", f"{what}.height", source)
        if h <= 0:
            raise CaseError(_where(source, f"{what}.height must be > 0 with knots = \"auto\" "
                                           f"(the flight time of a {h!r} m apex is zero)"))
        dt = _ranged(phase.get("dt"), "phases.*.dt", f"{what}.dt", source)
        return ballistic_flight_knots(h, dt)
    return _ranged(knots, "phases.*.knots", f"{what}.knots", source)


def _check_phase(phase: Any, what: str, source) -> None:
    """Every key of one phase, checked for type and range (nothing is built here)."""
    if not isinstance(phase, dict) or "kind" not in phase:
        raise CaseError(_where(source, f"{what} needs a 'kind' ({', '.join(PHASE_KEYS)})"))
    kind = phase["kind"]
    if not isinstance(kind, str) or kind not in PHASE_KEYS:
        raise CaseError(_where(source, str(unknown_name_error("phase kind", kind, PHASE_KEYS,
                                                               context=what))))
    if kind == "impulse":
        for key in ("dt", "same_dt_as"):
            if key in phase:
                raise CaseError(_where(source, f"{what}.{key}: an impulse phase has no duration "
                                               "(its one knot is an instant): remove the key"))
    _check_keys(phase, PHASE_KEYS[kind], what, source)
    if "name" in phase:
        _text(phase["name"], f"{what}.name", source)
    if phase.get("costs") is not None:
        _check_keys(phase["costs"], COST_TERMS, f"{what}.costs", source)
        _weights(phase["costs"], f"{what}.costs", source, "phases.*.costs")
    if kind == "impulse" and "contacts" in phase:
        if "feet" in phase:
            raise CaseError(_where(source, f"{what}: give feet (a biped's soles) or contacts "
                                           "(any of the robot's contacts), not both"))
        contacts = _names(phase["contacts"], f"{what}.contacts", source)
        if not contacts:
            raise CaseError(_where(source, f"{what}.contacts must name at least one contact"))
        if "land" in phase:
            _choice(phase["land"], LANDINGS, "landing target", f"{what}.land", source)
        return
    if kind == "impulse":
        if "land" in phase:
            raise CaseError(_where(source, f"{what}.land needs contacts (the general impulse), "
                                           "not feet"))
        feet = _array(phase.get("feet"), f"{what}.feet", source)
        if not feet:
            raise CaseError(_where(source, f"{what}.feet must name at least one foot "
                                           f"({', '.join(map(repr, FEET))})"))
        for foot in feet:
            _choice(foot, FEET, "foot", f"{what}.feet", source)
        if len(set(feet)) != len(feet):
            raise CaseError(_where(source, f"{what}.feet names a foot twice: {feet!r}"))
        return
    _check_dt(phase, what, source)
    if kind == "flight":
        _flight_knots(phase, what, source)
    else:
        _ranged(phase.get("knots"), "phases.*.knots", f"{what}.knots", source)
    if kind == "general":
        _check_general(phase, what, source)
    if kind == "step":
        if "swing" not in phase:
            raise CaseError(_where(source, f"{what} needs a 'swing' foot ({', '.join(map(repr, FEET))})"))
        _choice(phase["swing"], FEET, "swing foot", what, source)
        if "surface" in phase:
            _text(phase["surface"], f"{what}.surface", source)
    for key in ("length", "height", "yaw"):
        if key in phase:
            _ranged(phase[key], f"phases.{kind}.{key}", f"{what}.{key}", source)
    if "com_profile" in phase:
        _choice(phase["com_profile"], COM_PROFILES, "CoM profile", what, source)
    com = phase.get("com")
    if com is not None and not (isinstance(com, str) and com in COM_TARGETS):
        if not isinstance(com, list) or len(com) != 3:
            raise CaseError(_where(source, f"{what}.com must be one of "
                                           f"{', '.join(map(repr, COM_TARGETS))} or an offset "
                                           f"[dx, dy, dz] in m, not {com!r}"))
        for i, c in enumerate(com):
            _ranged(c, "phases.*.com[]", f"{what}.com[{i}]", source)


def _names(value, what: str, source) -> list[str]:
    """A list of distinct contact names."""
    names = _array(value, what, source)
    for i, n in enumerate(names):
        _text(n, f"{what}[{i}]", source)
    if len(set(names)) != len(names):
        raise CaseError(_where(source, f"{what} names a contact twice: {names!r}"))
    return names


def _check_general(phase: dict, what: str, source) -> None:
    """The keys of a general phase (whether its contacts exist is the robot's to say, when
    the problem is built)."""
    if "contacts" not in phase:
        raise CaseError(_where(source, f"{what} needs contacts = [...] (the active contacts; "
                                       "[] with flight = true for a flight)"))
    contacts = _names(phase["contacts"], f"{what}.contacts", source)
    flight = phase.get("flight", False)
    if not isinstance(flight, bool):
        raise CaseError(_where(source, f"{what}.flight must be true or false, not {flight!r}"))
    if not contacts and not flight:
        raise CaseError(_where(source, f"{what}.contacts is empty: no contact can hold the "
                                       "robot; name the contacts in touch, or give flight = true"))
    if contacts and flight:
        raise CaseError(_where(source, f"{what}.flight = true, but {what}.contacts names "
                                       f"{', '.join(contacts)}: a flight has no contact"))
    swing = phase.get("swing", {})
    if not isinstance(swing, dict):
        raise CaseError(_where(source, f"{what}.swing must be a table of contact = "
                                       f"{{length | target, height}}, not {_type(swing)}"))
    for contact, spec in swing.items():
        where = f"{what}.swing.{contact}"
        _check_keys(spec, SWING_KEYS, where, source)
        if contact in contacts:
            raise CaseError(_where(source, f"{where}: {contact!r} is active in this phase "
                                           f"({what}.contacts), it cannot swing"))
        if "length" in spec and "target" in spec:
            raise CaseError(_where(source, f"{where}: give length or target, not both"))
        for key in ("length", "height"):
            if key in spec:
                _ranged(spec[key], f"phases.general.swing.*.{key}", f"{where}.{key}", source)
        if "surface" in spec:
            _text(spec["surface"], f"{where}.surface", source)
        if "target" in spec:
            for i, d in enumerate(_array(spec["target"], f"{where}.target", source, 3)):
                _ranged(d, "phases.general.swing.*.target[]", f"{where}.target[{i}]", source)
    if "com_shift" in phase:
        for i, d in enumerate(_array(phase["com_shift"], f"{what}.com_shift", source, 3)):
            _ranged(d, "phases.general.com_shift[]", f"{what}.com_shift[{i}]", source)
    if "com_start" in phase:
        _choice(phase["com_start"], COM_STARTS, "com_start", f"{what}.com_start", source)


def _check_dt(phase: dict, what: str, source) -> None:
    """A phase's ``dt``: a number, a free step ``{ min, max, init }``, or absent with
    ``same_dt_as`` (checked against its target by :func:`free_time_steps`)."""
    dt = phase.get("dt")
    if "same_dt_as" in phase:
        _text(phase["same_dt_as"], f"{what}.same_dt_as", source)
        if dt is not None:
            raise CaseError(_where(source, f"{what}: give dt or same_dt_as, not both (a tied "
                                           "phase takes the time step of the phase it names)"))
    elif isinstance(dt, dict):
        _check_keys(dt, FREE_DT_KEYS, f"{what}.dt", source)
        for key in FREE_DT_KEYS:
            if key in dt or key != "init":
                _ranged(dt.get(key), f"phases.*.dt.{key}", f"{what}.dt.{key}", source)
        if dt["min"] > dt["max"]:
            raise CaseError(_where(source, f"{what}.dt.min ({dt['min']!r} s) exceeds "
                                           f"{what}.dt.max ({dt['max']!r} s)"))
        if "init" in dt and not dt["min"] <= dt["init"] <= dt["max"]:
            raise CaseError(_where(source, f"{what}.dt.init ({dt['init']!r} s) lies outside "
                                           f"[{dt['min']!r}, {dt['max']!r}] s"))
    else:
        _ranged(dt, "phases.*.dt", f"{what}.dt", source)
    free = isinstance(dt, dict) or "same_dt_as" in phase
    if free and phase.get("knots", "auto" if phase["kind"] == "flight" else None) == "auto":
        raise CaseError(_where(source, f"{what}.knots = \"auto\" needs a fixed dt: with a free "
                                       "time step the knot count (and the size guard's "
                                       "estimate of the case) would follow the step; give "
                                       "knots as a number"))


def _phase_label(phase: dict, index: int) -> str:
    return phase.get("name") or f"phases[{index}]"


def free_time_steps(phases: list[dict], values: Mapping[str, float] | None = None,
                    source=None) -> dict[int, FreeTimeStep]:
    """See :meth:`Case.free_time_steps`; a tie to an unknown, ambiguous, fixed-step or
    differently sized phase is a CaseError naming the key."""
    named: dict[str, list[int]] = {}
    for i, phase in enumerate(phases):
        if phase.get("name"):
            named.setdefault(phase["name"], []).append(i)
    steps: dict[int, FreeTimeStep] = {}
    values = dict(values or {})
    for i, phase in enumerate(phases):
        if isinstance(phase.get("dt"), dict):
            dt, group = phase["dt"], _phase_label(phase, i)
            init = float(dt.get("init", 0.5 * (dt["min"] + dt["max"])))
            value = float(values.pop(group, init))
            try:
                steps[i] = FreeTimeStep(group, float(dt["min"]), float(dt["max"]), value, init)
            except ValueError as exc:
                raise CaseError(_where(source, f"phases[{i}].dt: {exc}")) from exc
    for i, phase in enumerate(phases):
        if "same_dt_as" not in phase:
            continue
        what, target = f"phases[{i}].same_dt_as", phase["same_dt_as"]
        found = named.get(target, [])
        if not found:
            raise CaseError(_where(source, str(unknown_name_error(
                "phase", target, sorted(named), context=what))))
        if len(found) > 1:
            raise CaseError(_where(source, f"{what}: {len(found)} phases are named {target!r} "
                                           f"(phases{found}): name the one to tie to uniquely"))
        j = found[0]
        if j not in steps:
            raise CaseError(_where(source, f"{what}: phase {target!r} (phases[{j}]) has no free "
                                           "time step: tie to a phase with dt = { min, max }"))
        if phase.get("knots") != phases[j].get("knots"):
            raise CaseError(_where(source, f"{what}: phase {target!r} has {phases[j].get('knots')} "
                                           f"knots, this phase {phase.get('knots')}: tied phases "
                                           "must have the same number of knots"))
        steps[i] = steps[j]
    if values:
        raise CaseError(_where(source, str(unknown_name_error(
            "free time step", sorted(values)[0], sorted({s.group for s in steps.values()})))))
    return steps


def _add_phase(b: PhaseBuilder, phase: dict, what: str, source,
               free_step: FreeTimeStep | None = None) -> None:
    kind, costs = phase["kind"], phase.get("costs")
    name = phase.get("name")
    extra = {"name": name} if name else {}
    try:
        if kind == "impulse" and "contacts" in phase:
            b.touchdown(phase["contacts"], land=phase.get("land", "placement"), costs=costs,
                        name=name or what)
            return
        if kind == "general":
            b.phase(phase["contacts"], phase["knots"], phase["dt"] if free_step is None else free_step,
                    swing=phase.get("swing"),
                    com_shift=phase.get("com_shift"), com_start=phase.get("com_start", "target"),
                    com_profile=phase.get("com_profile", "linear"), costs=costs,
                    flight=phase.get("flight", False), name=name or what)
            return
        if kind == "impulse":
            b.impulse(phase.get("feet", []), costs=costs, **extra)
            return
        # every value was checked against RANGES when the case was parsed (_check_phase)
        dt = phase["dt"] if free_step is None else free_step
        if kind == "flight":
            knots = _flight_knots(phase, what, source)
        else:
            knots = phase["knots"]
        if kind == "double":
            b.double(knots, dt, com=phase.get("com"), com_profile=phase.get("com_profile", "linear"),
                     costs=costs, **extra)
        elif kind == "step":
            if "surface" in phase:
                extra["surface"] = phase["surface"]
            b.step(phase.get("swing"), knots, dt,
                   phase.get("length", 0.0),
                   phase.get("height", 0.0),
                   com=phase.get("com"), com_profile=phase.get("com_profile", "linear"),
                   costs=costs, yaw=phase.get("yaw", 0.0), **extra)
        else:
            b.flight(knots, dt, phase.get("length", 0.0),
                     phase.get("height", 0.0), costs=costs, **extra)
    except CaseError:
        raise
    except ValueError as exc:
        raise CaseError(_where(source, f"{what}: {exc}")) from exc


def _robot_spec(data: Any, source) -> dict:
    robot = dict(_check_keys(data, ROBOT_KEYS, "[robot]", source))
    if "name" not in robot:
        raise CaseError(_where(source, "[robot] needs a 'name' (e.g. \"rh5\" or a URDF path)"))
    name = _text(robot["name"], "[robot].name", source)
    if not name:
        raise CaseError(_where(source, "[robot].name is empty: give \"rh5\", an "
                                       "example-robot-data name or a URDF path"))
    if source is not None and name.endswith(".urdf"):
        path = Path(name).expanduser()
        robot["name"] = str(path if path.is_absolute() else (source.parent / path).resolve())
    if "variant" in robot:
        _text(robot["variant"], "[robot].variant", source)
    if "soles" in robot:
        soles = _array(robot["soles"], "[robot].soles", source, 2)
        for i, s in enumerate(soles):
            _text(s, f"[robot].soles[{i}]", source)
        robot["soles"] = tuple(soles)
    if "foot_size" in robot:
        size = _array(robot["foot_size"], "[robot].foot_size", source, 2)
        for i, s in enumerate(size):
            _ranged(s, "robot.foot_size[]", f"[robot].foot_size[{i}]", source)
        robot["foot_size"] = tuple(float(s) for s in size)
    if "locked" in robot:
        for i, joint in enumerate(_array(robot["locked"], "[robot].locked", source)):
            _text(joint, f"[robot].locked[{i}]", source)
    if "contacts" in robot:
        declared = []
        for i, c in enumerate(_array(robot["contacts"], "[robot].contacts", source)):
            where = f"[robot].contacts[{i}]"
            c = dict(_check_keys(c, ROBOT_CONTACT_KEYS, where, source))
            if "frame" not in c:
                raise CaseError(_where(source, f"{where} needs a frame"))
            for key in ("name", "frame", "kind"):
                if key in c:
                    _text(c[key], f"{where}.{key}", source)
            if "size" in c:
                if c.get("kind", "point") == "point":
                    raise CaseError(_where(source, f"{where}.size: a point contact has no CoP "
                                                   "rectangle (give kind = \"surface\")"))
                size = _array(c["size"], f"{where}.size", source, 2)
                for j, x in enumerate(size):
                    _ranged(x, "robot.contacts[].size[]", f"{where}.size[{j}]", source)
                c["size"] = tuple(float(x) for x in size)
            if "mu" in c:
                _ranged(c["mu"], "robot.contacts[].mu", f"{where}.mu", source)
            if "offset" in c:
                offset = _array(c["offset"], f"{where}.offset", source, 3)
                for j, x in enumerate(offset):
                    _ranged(x, "robot.contacts[].offset[]", f"{where}.offset[{j}]", source)
                c["offset"] = tuple(float(x) for x in offset)
            declared.append(c)
        robot["contacts"] = declared
    if "effort" in robot:
        effort = robot["effort"]
        if isinstance(effort, dict):
            for joint, value in effort.items():
                _ranged(value, "robot.effort.*", f"[robot].effort.{joint}", source)
        else:
            _ranged(effort, "robot.effort", "[robot].effort", source)
    if "posture" in robot:
        posture = robot["posture"]
        if not isinstance(posture, dict):
            raise CaseError(_where(source, f"[robot].posture must be a table of joint = value, "
                                           f"not {_type(posture)}"))
        for joint, value in posture.items():
            _ranged(value, "robot.posture.*", f"[robot].posture.{joint}", source)
    return robot


def _contact_settings(data: Any, source) -> dict:
    contacts = dict(_check_keys(data, CONTACT_KEYS, "[contacts]", source))
    if "gains" in contacts:
        gains = contacts["gains"]
        if not (isinstance(gains, list) and len(gains) == 2):
            raise CaseError(_where(source, f"[contacts].gains must be [Kp, Kd], not {gains!r}"))
        for i, g in enumerate(gains):
            _ranged(g, "contacts.gains[]", f"[contacts].gains[{i}]", source)
        contacts["gains"] = tuple(float(g) for g in gains)
    if "mu" in contacts:
        _ranged(contacts["mu"], "contacts.mu", "[contacts].mu", source)
    if "friction_facets" in contacts:
        facets = _ranged(contacts["friction_facets"], "contacts.friction_facets",
                         "[contacts].friction_facets", source)
        if facets % 2:
            raise CaseError(_where(source, f"[contacts].friction_facets must be even, not {facets}"))
    if "friction_inner" in contacts and not isinstance(contacts["friction_inner"], bool):
        raise CaseError(_where(source, f"[contacts].friction_inner must be true or false, "
                                       f"not {contacts['friction_inner']!r}"))
    if "restitution" in contacts:
        _ranged(contacts["restitution"], "contacts.restitution", "[contacts].restitution", source)
    return contacts


def _solver_settings(data: Any, source) -> SolverTable:
    table = _check_keys(data, SOLVER_KEYS, "[solver]", source)
    solver = SolverTable(**table)
    _choice(solver.name, SOLVERS, "solver", "[solver].name", source)
    for key in ("max_iter", "th_stop", "init_reg"):
        _ranged(getattr(solver, key), f"solver.{key}", f"[solver].{key}", source)
    if not isinstance(solver.hard, bool):
        raise CaseError(_where(source, f"[solver].hard must be true or false, not {solver.hard!r}"))
    _ranged(solver.constraint_tolerance, "solver.constraint_tolerance",
            "[solver].constraint_tolerance", source)
    if solver.control_bounds not in ("effort", "none"):
        raise CaseError(_where(source, f"[solver].control_bounds must be 'effort' or 'none', "
                                       f"not {solver.control_bounds!r}"))
    return solver


def _size_limits(data: Any, source) -> SizeLimits:
    table = _check_keys(data, LIMIT_KEYS, "[limits]", source)
    for key, value in table.items():
        _ranged(value, f"limits.{key}", f"[limits].{key}", source)
    return SizeLimits(**table)


def _mpc_table(data: Any, source) -> MPCTable:
    table = dict(_check_keys(data, MPC_KEYS, "[mpc]", source))  # the case's data unchanged
    for key, value in table.items():
        if key == "alphas":
            table[key] = _step_lengths(value, source)
        elif key == "rate":
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise CaseError(_where(source, f"[mpc].rate must be a number (updates per second), "
                                               f"not {_type(value)} {value!r}"))
            table[key] = float(_ranged(value, "mpc.rate", "[mpc].rate", source))
        elif key == "plan":
            table[key] = _plan_edits(value, source)
        elif key == "line_search":
            from rh5opt.solvers.settings import LINE_SEARCHES

            if value not in LINE_SEARCHES:
                raise CaseError(_where(source, f"[mpc].line_search must be one of "
                                               f"{', '.join(map(repr, LINE_SEARCHES))}, not {value!r}"))
        elif key == "feedback":
            if value not in MPC_FEEDBACK:
                raise CaseError(_where(source, f"[mpc].feedback must be one of "
                                               f"{', '.join(map(repr, MPC_FEEDBACK))}, not {value!r}"))
        elif not isinstance(value, bool):
            raise CaseError(_where(source, f"[mpc].{key} must be true or false, not {value!r}"))
    return MPCTable(**table)


def _plan_edits(value: Any, source) -> dict:
    """``[mpc].plan``: a table of key paths (``"solver.control_bounds"``) and their values;
    each path is checked when the whole case has been read (:func:`_check_plan_edits`)."""
    if not isinstance(value, dict):
        raise CaseError(_where(source, f"[mpc].plan must be a table of key paths and values, e.g. "
                                       f'{{ "solver.control_bounds" = "effort" }}, not {_type(value)}'))
    for key in value:
        try:
            steps = parse_key_path(key)
        except CaseError as exc:
            raise CaseError(_where(source, f"[mpc].plan: {exc}")) from exc
        if steps[0] == "mpc":
            raise CaseError(_where(source, f"[mpc].plan edits the case the MPC follows, not its own "
                                           f"[mpc] settings: drop {key!r}"))
    return dict(value)


def _same_or_within(key: str, given: str) -> bool:
    """Whether the key path ``key`` is ``given`` or lies inside or around it
    (``solver.control_bounds`` and ``solver``)."""
    a, b = parse_key_path(key), parse_key_path(given)
    n = min(len(a), len(b))
    return a[:n] == b[:n]


def _check_plan_edits(data: dict, source) -> None:
    """Apply a case's ``[mpc].plan`` edits to a copy of its data and parse it, so that an
    unknown key or a bad value is an error when the case is read, not when the MPC runs."""
    edits = data["mpc"]["plan"]
    edited = copy.deepcopy(data)
    del edited["mpc"]["plan"]
    try:
        for key, value in edits.items():
            _set_path(edited, key, _plain(value), source)
        parse_case(edited, source)
    except CaseError as exc:
        message = str(exc).removeprefix(_where(source, ""))
        raise CaseError(_where(source, f"[mpc].plan: {message}")) from exc


def _step_lengths(value: Any, source) -> tuple[float, ...]:
    """``[mpc].alphas``: 1 to 10 decreasing step lengths in (0, 1], the first 1."""
    ok = (isinstance(value, list) and 1 <= len(value) <= 10
          and all(isinstance(a, (int, float)) and not isinstance(a, bool) and 0 < a <= 1
                  for a in value)
          and value[0] == 1 and all(a > b for a, b in zip(value, value[1:])))
    if not ok:
        raise CaseError(_where(source, "[mpc].alphas must be 1 to 10 decreasing step lengths in "
                                       f"(0, 1] starting at 1, e.g. [1, 0.5, 0.25], not {value!r}"))
    return tuple(float(a) for a in value)


def parse_case(data: dict, source: Path | None = None) -> Case:
    """Validate a case given as a dict (as read from TOML): every key's type and range."""
    _check_keys(data, TOP_KEYS, "the case", source)
    name = data.get("name") or (source.stem if source else None)
    if not name:
        raise CaseError(_where(source, "the case needs a 'name'"))
    _text(name, "name", source)
    for key in ("title", "description", "thesis"):
        if key in data:
            _text(data[key], key, source)
    expected = data.get("expected", {})
    if not isinstance(expected, dict):
        raise CaseError(_where(source, f"[expected] must be a table, not {_type(expected)}"))
    robot = _robot_spec(data.get("robot", {}), source)
    contacts = _contact_settings(data.get("contacts", {}), source)
    costs = dict(_check_keys(data.get("costs", {}), COST_KEYS, "[costs]", source))
    _weights(costs, "[costs]", source)
    shape = {k: float(costs.pop(k)) for k in STATE_WEIGHT_KEYS if k in costs}
    torso = shape.pop("torso_weight", 10.0)
    time_weight = float(costs.pop("time", 0.0))
    solver = _solver_settings(data.get("solver", {}), source)
    sequence = _check_keys(data.get("sequence", {}), SEQUENCE_KEYS, "[sequence]", source)
    count = _ranged(sequence.get("count", 1), "sequence.count", "[sequence].count", source)
    limits = _size_limits(data.get("limits", {}), source)
    phases = data.get("phases", [] if "gait" in data else None)
    if "gait" in data:
        if not isinstance(phases, list):
            raise CaseError(_where(source, f"phases must be an array of tables, not {_type(phases)}"))
        gait = _check_keys(data["gait"], GAIT_KEYS, "[gait]", source)
        for key, value in gait.items():
            if isinstance(value, list):
                for i, v in enumerate(value):
                    if f"gait.{key}[]" in RANGES:
                        _ranged(v, f"gait.{key}[]", f"[gait].{key}[{i}]", source)
            elif f"gait.{key}" in RANGES:
                _ranged(value, f"gait.{key}", f"[gait].{key}", source)
        try:
            phases = expand_gait(gait, robot["name"]) + list(phases)
        except GaitError as exc:
            raise CaseError(_where(source, f"[gait]: {exc}")) from exc
    if not isinstance(phases, list) or not phases:
        raise CaseError(_where(source, "the case needs at least one [[phases]] entry"))
    for i, phase in enumerate(phases):
        _check_phase(phase, f"phases[{i}]", source)
    steps = free_time_steps(phases, None, source)
    if time_weight > 0 and not steps:
        raise CaseError(_where(source, "[costs].time weighs the total duration, which is fixed "
                                       "here: give a phase a free time step (dt = { min, max })"))
    surfaces = _surfaces(data.get("surfaces", []), source)
    _check_surface_names(phases, surfaces, source)
    mpc = _mpc_table(data.get("mpc", {}), source)
    if mpc.plan:
        _check_plan_edits(data, source)
    try:
        contact_settings = ContactSettings(**contacts)
        cost_settings = CostSettings(costs, torso_weight=float(torso), **shape)
    except (TypeError, ValueError) as exc:
        raise CaseError(_where(source, str(exc))) from exc
    return Case(str(name), source, robot, contact_settings, cost_settings, solver, phases, count,
                data.get("title", ""), data.get("description", ""), expected, limits,
                time_weight, data=copy.deepcopy(data), surfaces=surfaces, mpc=mpc)


def _surfaces(data: Any, source) -> tuple:
    """The ``[[surfaces]]`` of a case: each a plane (``name``, ``height``, ``normal``,
    ``center``, ``extent``) checked for types, ranges and a normal of non-zero length."""
    from rh5opt.phases import Surface

    if not isinstance(data, list):
        raise CaseError(_where(source, f"surfaces must be an array of tables ([[surfaces]]), "
                                       f"not {_type(data)}"))
    out, names = [], set()
    for i, table in enumerate(data):
        what = f"surfaces[{i}]"
        _check_keys(table, SURFACE_KEYS, what, source)
        if "name" not in table:
            raise CaseError(_where(source, f"{what} needs a 'name' (phases name it in "
                                           "surface = \"...\")"))
        name = _text(table["name"], f"{what}.name", source)
        if name == "floor" or name in names:
            raise CaseError(_where(source, f"{what}.name: {name!r} is "
                                           + ("the floor's name (the plane z = 0)"
                                              if name == "floor" else "declared twice")
                                           + ": give each surface its own name"))
        names.add(name)
        height = _ranged(table.get("height", 0.0), "surfaces[].height", f"{what}.height", source)
        values = {}
        for key, n in (("normal", 3), ("center", 2), ("extent", 2)):
            if key in table:
                values[key] = tuple(_ranged(v, f"surfaces[].{key}[]", f"{what}.{key}[{j}]", source)
                                    for j, v in enumerate(_array(table[key], f"{what}.{key}",
                                                                 source, n)))
        if "normal" in values and math.hypot(*values["normal"]) < 1e-9:
            raise CaseError(_where(source, f"{what}.normal {list(values['normal'])!r} has zero "
                                           "length: give the direction the surface faces, "
                                           "e.g. [0, 0, 1] for a platform, [-1, 0, 0] for a "
                                           "wall ahead"))
        try:
            out.append(Surface(name, float(height), **values))
        except ValueError as exc:
            raise CaseError(_where(source, f"{what}: {exc}")) from exc
    return tuple(out)


def _check_surface_names(phases: list, surfaces: tuple, source) -> None:
    """Every ``surface = "..."`` of a step or a swing names the floor or a declared surface."""
    known = ["floor", *(s.name for s in surfaces)]
    for i, phase in enumerate(phases):
        places = []
        if phase.get("kind") == "step" and "surface" in phase:
            places.append((f"phases[{i}].surface", phase["surface"]))
        if phase.get("kind") == "general":
            for contact, spec in (phase.get("swing") or {}).items():
                if "surface" in spec:
                    places.append((f"phases[{i}].swing.{contact}.surface", spec["surface"]))
        for where, name in places:
            if name not in known:
                raise CaseError(_where(source, str(unknown_name_error(
                    "surface", name, known, context=where))
                    + " (declare it in [[surfaces]])"))


def shipped_cases() -> dict[str, Path]:
    """The case files under ``problems/`` (installed as ``rh5opt.problems``), by name."""
    from importlib.resources import files

    folder = Path(str(files("rh5opt.problems")))
    return {p.stem: p for p in sorted(folder.glob("*.toml"))}


def _looks_like_path(text: str) -> bool:
    return (text.endswith(".toml") or "/" in text or os.sep in text
            or text.startswith(("~", ".")) or (os.altsep is not None and os.altsep in text))


def resolve_case_path(name_or_path: str | os.PathLike) -> Path:
    """The case file meant by ``name_or_path``: a shipped case, or a TOML file.

    The rules, so that a name and a path are never confused:

    * a ``PathLike``, or a text that looks like a path (ends with ``.toml``, contains a
      ``/``, starts with ``.`` or ``~``) is a **path**: it must be a file (a directory or a
      missing path is an error that says which was tried);
    * any other text is a **shipped case name** or short name (``walk-dynamic``, ``W2``):
      a file or folder of that name in the working directory does not shadow it (write
      ``./name`` for the file); a text that is no shipped name is taken as a path if a
      file of that name exists, else the error lists the shipped names.
    """
    if isinstance(name_or_path, os.PathLike):
        return _case_file(Path(name_or_path), str(name_or_path))
    if not isinstance(name_or_path, str):
        raise CaseError(f"a case is a shipped case name or a path, not {name_or_path!r}")
    text = name_or_path
    if not text.strip():
        raise CaseError("the case name is empty: give a shipped case (see `rh5opt list`) or "
                        "a path to a case file (.toml)")
    if _looks_like_path(text):
        return _case_file(Path(text).expanduser(), text)
    cases = shipped_cases()
    name = ALIASES.get(text, text)
    if name in cases:
        return cases[name]
    path = Path(text)
    if path.is_file():
        return path
    error = unknown_name_error("case", text, [*cases, *ALIASES])
    if path.is_dir():
        raise CaseError(f"{error} There is a directory {text!r} here, but a case file is a "
                        f"TOML file: give its path, e.g. {text}/case.toml.")
    raise CaseError(f"{error} No file {text!r} exists here either (a path to a case file "
                    "ends in .toml or contains a '/').")


def _case_file(path: Path, text: str) -> Path:
    shipped = shipped_cases()
    stem = ALIASES.get(path.stem, path.stem)
    hint = (f" The shipped case {stem!r} is named without a path or suffix: rh5opt solve {stem}."
            if stem in shipped and path.parent == Path(".") else "")
    if path.is_dir():
        raise CaseError(f"case file {text!r} is a directory, not a TOML file.{hint}")
    if not path.exists():
        raise CaseError(f"case file {text!r} does not exist (tried the path "
                        f"{str(path.absolute())!r}).{hint}")
    if not path.is_file():
        raise CaseError(f"case file {text!r} is not a regular file")
    return path


def load_case(name_or_path: str | os.PathLike) -> Case:
    """Read and validate a case (shipped name, alias such as ``W2``, or a TOML path;
    see :func:`resolve_case_path` for how one is told from the other)."""
    path = resolve_case_path(name_or_path)
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise CaseError(f"{path.name}: not valid TOML: {exc}") from exc
    except UnicodeDecodeError as exc:
        raise CaseError(f"{path.name}: not valid TOML: the file is not UTF-8 text "
                        f"(byte {exc.start})") from exc
    except OSError as exc:
        raise CaseError(f"cannot read case file {str(path)!r}: {exc.strerror or exc}") from exc
    return parse_case(data, path)


# --- edits by key path ---------------------------------------------------------------------

_STEP = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)((?:\[-?\d+\])*)")
#: Keys of the case's tables, by table; None: free-form (any key).
_TABLE_KEYS: dict[str, tuple[str, ...] | None] = {
    "": TOP_KEYS, "robot": ROBOT_KEYS, "contacts": CONTACT_KEYS, "costs": COST_KEYS,
    "solver": SOLVER_KEYS, "sequence": SEQUENCE_KEYS, "expected": None, "robot.posture": None,
    "gait": GAIT_KEYS, "mpc": MPC_KEYS,
}


def parse_key_path(key: str) -> tuple[str | int, ...]:
    """``"phases[1].costs.track"`` → ``("phases", 1, "costs", "track")``."""
    if not isinstance(key, str) or not key:
        raise CaseError(f"a key path must be a non-empty string such as 'phases[1].height', "
                        f"not {key!r}")
    steps: list[str | int] = []
    for part in key.split("."):
        match = _STEP.fullmatch(part)
        if not match:
            raise CaseError(f"malformed key path {key!r}: write table keys separated by '.' "
                            "and list indices in brackets, e.g. 'phases[1].height' or "
                            "'robot.foot_size[0]'")
        steps.append(match.group(1))
        steps += [int(i) for i in re.findall(r"-?\d+", match.group(2))]
    return tuple(steps)


def _path_text(steps) -> str:
    text = ""
    for step in steps:
        text += f"[{step}]" if isinstance(step, int) else (f".{step}" if text else step)
    return text


def _allowed_keys(steps, table: dict) -> tuple[str, ...] | None:
    """The keys a table at ``steps`` may hold (None: any)."""
    if len(steps) == 2 and steps[0] == "phases" and isinstance(steps[1], int):
        kind = table.get("kind")
        return PHASE_KEYS.get(kind, ("kind",)) if isinstance(kind, str) else ("kind",)
    if len(steps) == 3 and steps[0] == "phases" and steps[2] == "costs":
        return COST_TERMS
    return _TABLE_KEYS.get(_path_text(steps), None)


def _check_step(node: Any, step: str | int, where: str, source) -> None:
    """Raise unless ``step`` is a valid key (table) or an existing index (list) of ``node``."""
    steps = parse_key_path(where) if where else ()
    if isinstance(step, int):
        if not isinstance(node, list):
            raise CaseError(_where(source, f"{where or 'the case'} is not a list: it has no "
                                           f"index [{step}]"))
        if not -len(node) <= step < len(node):
            raise CaseError(_where(source, f"{where}[{step}] is out of range: {where} has "
                                           f"{len(node)} entries (indices 0..{len(node) - 1})"))
        return
    if not isinstance(node, dict):
        raise CaseError(_where(source, f"{where} is a {_type_name(node)}, not a table: it has "
                                       f"no key {step!r}"))
    allowed = _allowed_keys(steps, node)
    if allowed is not None and step not in allowed:
        prefix = f"{where}." if where else ""
        phase = len(steps) == 2 and steps[0] == "phases"
        place = f"{where} (a {node.get('kind')!r} phase)" if phase else (where or "the case")
        raise CaseError(_where(source, str(unknown_name_error(
            "key", prefix + step, [prefix + k for k in allowed], context=place))))


def _child(node: Any, step: str | int, where: str, source, *, create: bool) -> Any:
    """``node[step]`` after :func:`_check_step`; a missing table is created if ``create``."""
    _check_step(node, step, where, source)
    if isinstance(step, str) and step not in node:
        if not create:
            raise CaseError(_where(source, f"{where + '.' if where else ''}{step} is not set "
                                           "in this case"))
        node[step] = {}
    return node[step]


def _type_name(value: Any) -> str:
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, (int, float)):
        return "number"
    if isinstance(value, str):
        return "string"
    if isinstance(value, list):
        return "list"
    if isinstance(value, dict):
        return "table"
    return type(value).__name__


def _plain(value: Any) -> Any:
    """numpy scalars/arrays and tuples as the TOML types they stand for."""
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, (tuple, np.ndarray)):
        return [_plain(v) for v in (value.tolist() if isinstance(value, np.ndarray) else value)]
    if isinstance(value, list):
        return [_plain(v) for v in value]
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    return value


def _set_path(data: dict, key: str, value: Any, source) -> None:
    steps = parse_key_path(key)
    node: Any = data
    for i, step in enumerate(steps[:-1]):
        node = _child(node, step, _path_text(steps[:i]), source, create=True)
    last = steps[-1]
    _check_step(node, last, _path_text(steps[:-1]), source)
    old = node[last] if isinstance(last, int) or last in node else None
    if old is not None and _type_name(old) != _type_name(value) and not (
            last == "knots" and {_type_name(old), _type_name(value)} == {"string", "number"}):
        raise CaseError(_where(source, f"{key} must be a {_type_name(old)} (it is {old!r}), "
                                       f"not the {_type_name(value)} {value!r}"))
    node[last] = value
