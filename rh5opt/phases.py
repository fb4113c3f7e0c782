"""Compose a :class:`Problem` from phases: double support, steps, flight, impulses.

The builder tracks where each sole is and where the CoM should be as phases are appended,
and creates one :class:`KnotModel` per distinct knot structure (the references of each knot
are its parameters), so that e.g. all 38 swing knots of a step share one compiled function.
Soles have a heading (yaw about the vertical, rad): both start at 0 (facing +x, as the
robot's ``x0``) and a step may turn the swinging sole (``yaw``). The friction cone and the
CoP rectangle of a sole in contact are written in its surface frame, the floor turned by
its planned heading (``Rz(ψ)``; identity for ψ = 0, the thesis's world-aligned rows), the
tracked placements carry the heading, and every knot records the planned headings
(``Knot.headings``), which the balance analysis uses for the support rectangles. A sole's
heading is a knot parameter (``friction_<foot>.yaw``, ``cop_<foot>.yaw``), as are its landing
and tracked placements: knots whose soles stand at different headings or places share one
structure, so a turning walk compiles the structures of a straight one.

The cost terms and their meaning follow ``shared/specs/thesis-cases.md``:

=================  ==========================================================================
term               meaning
=================  ==========================================================================
``state``          weighted quad of ``x ⊖ x_nominal`` (ω: base orientation 10, torso ``t``,
                   other joints 0.01, velocities 10; base position 0)
``ctrl``           quad of ``u``
``limits``         quadratic barrier of ``x ⊖ x_neutral`` within position/velocity limits
``friction``       per sole in contact: barrier on the linearized friction cone + unilaterality
``cop``            per sole in contact: barrier keeping the CoP inside the foot rectangle
``track``          swing soles (or, in double support, both soles) tracking their placement
``com``            CoM position to its target (``com`` option of the phase)
``pose``           weighted quad of the joint positions to the nominal posture (recovery)
``impulse_state``  impulse knots: weighted quad of ``x ⊖ x_nominal`` (ω 1 base, 0.1 joints,
                   10 velocities)
``land``           impulse knots: landing-sole translation to its target
=================  ==========================================================================

Any robot, any contacts: besides the biped's shorthand (:meth:`PhaseBuilder.double`,
:meth:`~PhaseBuilder.step`, :meth:`~PhaseBuilder.flight`, :meth:`~PhaseBuilder.impulse`, whose
soles are the robot's surface contacts ``"left"`` and ``"right"``), the general
:meth:`PhaseBuilder.phase` names the active contacts (any of the robot's
:attr:`~rh5opt.robot.Robot.contact_frames`), what each moving contact does (``swing``: a
displacement with an apex height, tracked as a translation for a point contact and a
placement for a surface) and how the CoM target moves (``com_shift`` from the current target
or from the contacts' centroid, ``com_start = "contacts"``); :meth:`PhaseBuilder.touchdown`
is an impulse at any subset of contacts. A point contact's friction cone is written in the
world's axes (no heading), a surface's as above. The state weights of ``state`` and
``impulse_state`` are :class:`CostSettings` fields (defaults: the thesis's above), so a case
can state another robot's (``rh5opt.gaits`` states Crocoddyl's quadruped example's).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from rh5opt.util.errors import unknown_name_error
from rh5opt.knots import (CoMPositionResidual, Contact, ContactDynamics, ControlResidual, CoPResidual,
                    Cost, FramePlacementResidual, FrameTranslationResidual, FrictionConeResidual,
                    ImpulseDynamics, KnotModel, Quadratic, QuadraticBarrier, StateResidual,
                    WeightedQuadratic)
from rh5opt.knots.context import placement_parameter
from rh5opt.knots.free_dt import TIME_STEP, FreeDtKnotModel
from rh5opt.knots.residuals import surface_parameter_name, yaw_parameter_name
from rh5opt.problem import Knot, Problem
from rh5opt.robot import Robot

#: Gravity (m/s²) of a flight's ballistic time: ``knots = "auto"`` in a case file.
GRAVITY = 9.81


def ballistic_flight_knots(height: float, dt: float) -> int:
    """Knots of a flight whose feet rise ``height`` (m) and fall back: the ballistic flight
    time ``2 sqrt(2 h / g)`` in steps of ``dt`` (s), rounded; ``2**62`` where that is not
    finite (a tiny ``dt``: the size guard refuses it)."""
    value = 2.0 * math.sqrt(2.0 * height / GRAVITY) / dt
    return int(round(value)) if math.isfinite(value) else 2**62

FEET = ("left", "right")
COM_PROFILES = ("linear", "constant")
COST_TERMS = ("state", "ctrl", "limits", "friction", "cop", "track", "com", "pose",
              "impulse_state", "land")
#: Terms each phase kind uses when the case gives them a weight.
DEFAULT_TERMS = {
    "double": ("state", "ctrl", "limits", "friction", "cop", "com"),
    "step": ("state", "ctrl", "limits", "friction", "cop", "track", "com"),
    "flight": ("state", "ctrl", "limits", "track"),
    "impulse": ("impulse_state", "land"),
    # the general phase (flights too: without contacts friction and cop add nothing)
    "general": ("state", "ctrl", "limits", "friction", "cop", "track", "com"),
}


@dataclass(frozen=True)
class ContactSettings:
    """How soles touch the ground: Baumgarte gains and the friction cone."""

    gains: tuple[float, float] = (0.0, 40.0)
    mu: float = 0.7
    friction_facets: int = 4
    friction_inner: bool = False
    reference: str = "local_world_aligned"
    restitution: float = 0.0


#: The :class:`CostSettings` fields that shape the state weights (``[costs]`` keys of a case).
STATE_WEIGHT_KEYS = ("torso_weight", "state_base_orientation", "state_joints",
                     "state_base_velocity", "state_joint_velocity", "impulse_joints")


@dataclass(frozen=True)
class CostSettings:
    """Weights of the cost terms (absent or ``None``: the term is not used) and shapes.

    The ``state`` term's ω (squared into its weights): base position 0, base orientation
    ``state_base_orientation``, the first three joints ``torso_weight`` (RH5's torso), the
    other joints ``state_joints``, base velocity ``state_base_velocity``, joint velocities
    ``state_joint_velocity``; ``impulse_state``'s: base 1, joints ``impulse_joints``,
    velocities 10.
    """

    weights: Mapping[str, float] = field(default_factory=dict)
    torso_weight: float = 10.0
    state_base_orientation: float = 10.0
    state_joints: float = 0.01
    state_base_velocity: float = 10.0
    state_joint_velocity: float = 10.0
    impulse_joints: float = 0.1

    def __post_init__(self):
        for name, w in self.weights.items():
            if name not in COST_TERMS:
                raise unknown_name_error("cost term", name, COST_TERMS)
            if w is not None and (not np.isfinite(w) or w < 0):
                raise ValueError(f"cost term {name!r}: weight must be finite and ≥ 0, not {w}")


@dataclass(frozen=True)
class FreeTimeStep:
    """The time step of a phase whose duration is free: a decision variable within
    ``[minimum, maximum]`` (s), at ``value`` now; phases of one ``group`` (ties, named by
    the group's first phase) share it. ``nominal`` is the step the group's knot structures
    are compiled under (their cache key; :mod:`rh5opt.knots.free_dt`): the initial value,
    kept while ``value`` changes."""

    group: str
    minimum: float
    maximum: float
    value: float
    nominal: float

    def __post_init__(self):
        lo, hi, v = self.minimum, self.maximum, self.value
        if not all(np.isfinite(t) and t > 0 for t in (lo, hi, v, self.nominal)):
            raise ValueError(f"time step of {self.group!r}: bounds and value must be finite "
                             f"and > 0, not [{lo}, {hi}] at {v}")
        if lo > hi:
            raise ValueError(f"time step of {self.group!r}: min {lo} exceeds max {hi}")
        if not lo <= v <= hi:
            raise ValueError(f"time step of {self.group!r}: {v} lies outside [{lo}, {hi}]")


def yaw_rotation(yaw: float) -> np.ndarray:
    """``Rz(ψ)``: a rotation by ``yaw`` radians about the vertical."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def normal_rotation(normal) -> np.ndarray:
    """The rotation ``S`` of a surface whose (unit) normal is ``normal``: the shortest turn of
    ``e_z`` onto it (Rodrigues), so its third column is the normal and a horizontal surface
    gets ``I`` exactly; a normal pointing down (``-e_z``) turns about ``e_x``."""
    n = np.asarray(normal, dtype=float)
    c = float(n[2])
    if c == 1.0 and n[0] == 0.0 and n[1] == 0.0:
        return np.eye(3)
    if c <= -1.0 + 1e-12:
        return np.diag([1.0, -1.0, -1.0])
    k = np.cross([0.0, 0.0, 1.0], n)  # axis · sin θ
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + K + K @ K / (1.0 + c)


@dataclass(frozen=True)
class Surface:
    """A plane the robot may touch: the floor, a platform, a tilted ramp, a wall or a table.

    The plane passes through ``(center[0], center[1], height)`` (m) with the unit normal
    ``normal`` (given any length > 0, stored normalised); ``extent`` (length along x, width
    along y of its rectangle, m, or None: unbounded) is the box the simulator adds to its
    scene (:mod:`rh5opt.sim`) and the top view draws. Its frame :attr:`rotation` ``S``
    (:func:`normal_rotation`) is where the friction cone and the CoP rectangle of a contact
    on it are written: a knot parameter ``<term>.surface`` of those terms.
    """

    name: str
    height: float = 0.0
    normal: tuple[float, float, float] = (0.0, 0.0, 1.0)
    center: tuple[float, float] = (0.0, 0.0)
    extent: tuple[float, float] | None = None

    def __post_init__(self):
        where = f"surface {self.name!r}"
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"a surface needs a name (a non-empty string), not {self.name!r}")
        n = np.asarray(self.normal, dtype=float)
        if n.shape != (3,) or not np.all(np.isfinite(n)):
            raise ValueError(f"{where}: normal must be three finite numbers, not {self.normal!r}")
        length = float(np.linalg.norm(n))
        if length < 1e-9:
            raise ValueError(f"{where}: normal {list(map(float, n))!r} has zero length: give the "
                             "direction the surface faces, e.g. [0, 0, 1] for a platform")
        object.__setattr__(self, "normal", tuple(float(v) for v in n / length))
        if not np.isfinite(self.height):
            raise ValueError(f"{where}: height must be finite, not {self.height!r}")
        object.__setattr__(self, "height", float(self.height))
        center = np.asarray(self.center, dtype=float)
        if center.shape != (2,) or not np.all(np.isfinite(center)):
            raise ValueError(f"{where}: center must be two finite numbers [x, y], not "
                             f"{self.center!r}")
        object.__setattr__(self, "center", (float(center[0]), float(center[1])))
        if self.extent is not None:
            e = np.asarray(self.extent, dtype=float)
            if e.shape != (2,) or not np.all(np.isfinite(e)) or np.any(e <= 0):
                raise ValueError(f"{where}: extent must be two positive lengths [x, y] in m, "
                                 f"not {self.extent!r}")
            object.__setattr__(self, "extent", (float(e[0]), float(e[1])))

    @property
    def origin(self) -> np.ndarray:
        """The point ``(cx, cy, height)`` the plane passes through."""
        return np.array([self.center[0], self.center[1], self.height])

    @property
    def rotation(self) -> np.ndarray:
        """``S``: the surface's frame in the world's (third column the normal)."""
        return normal_rotation(self.normal)

    def project(self, point) -> np.ndarray:
        """``point`` moved along the normal onto the plane (a horizontal surface: its z set
        to ``height``)."""
        p = np.asarray(point, dtype=float)
        n = np.asarray(self.normal)
        return p - n * float(n @ (p - self.origin))


#: The floor: the plane z = 0 facing up, the surface every contact stands on by default.
FLOOR = Surface("floor")


def surface_record(surface: Surface) -> dict:
    """A surface as plain data (JSON): ``height``, ``normal``, ``center``, ``extent``."""
    return {"height": surface.height, "normal": list(surface.normal),
            "center": list(surface.center),
            "extent": None if surface.extent is None else list(surface.extent)}


def surface_from_record(name: str, record: Mapping) -> Surface:
    """The :class:`Surface` of a :func:`surface_record`."""
    return Surface(name, record["height"], tuple(record["normal"]), tuple(record["center"]),
                   None if record.get("extent") is None else tuple(record["extent"]))


def swing_reference(p0: np.ndarray, k: int, n: int, length: float, height: float) -> np.ndarray:
    """Swing-foot position at knot ``k`` of ``n``: forward ``L(k+1)/n``, a triangle in height."""
    m = n / 2
    z = height * k / m if k < m else height * (1 - (k - m) / m)
    return p0 + np.array([length * (k + 1) / n, 0.0, z])


class PhaseBuilder:
    """Appends phases and returns the :class:`Problem`.

    Every phase method checks its arguments and raises a ``ValueError`` naming the bad one.
    """

    def __init__(self, robot: Robot, name: str = "motion", *, x0: np.ndarray | None = None,
                 costs: CostSettings | None = None, contacts: ContactSettings | None = None,
                 control_bounds: str = "effort", surfaces: Sequence[Surface] = ()):
        if not robot.contact_frames:
            raise ValueError(f"robot {robot.name!r} declares no contacts: give soles= and "
                             "foot_size= (a biped) or contacts= to load_robot")
        self.robot = robot
        self.name = name
        self.costs = costs or CostSettings()
        self.contacts = contacts or ContactSettings()
        self.control_bounds = control_bounds
        self.x0 = np.array(robot.x0 if x0 is None else x0, dtype=float)
        model = robot.model
        self._data = model.createData()
        q = self.x0[:model.nq]
        pin.framesForwardKinematics(model, self._data, q)
        self.contact_frames = {c.name: c for c in robot.contact_frames}
        #: contact name -> frame (the biped's soles are the contacts "left" and "right")
        self.sole_frames = {c.name: c.frame for c in robot.contact_frames}
        self.feet = {f: np.array(self._data.oMf[model.getFrameId(s)].translation)
                     for f, s in self.sole_frames.items()}
        self.com0 = np.array(pin.centerOfMass(model, self._data, q))
        self.com_target = self.com0.copy()
        self.headings = {f: 0.0 for f in self.sole_frames}
        #: the surfaces contacts may touch, by name ("floor" and the case's)
        self.surfaces: dict[str, Surface] = {"floor": FLOOR}
        for surface in surfaces:
            if not isinstance(surface, Surface):
                raise ValueError(f"surfaces must be Surface objects, not {surface!r}")
            if surface.name in self.surfaces:
                raise ValueError(f"surface {surface.name!r} is declared twice"
                                 if surface.name != "floor" else
                                 "the surface name 'floor' is taken (the plane z = 0); "
                                 "name the surface otherwise")
            self.surfaces[surface.name] = surface
        #: whether contact terms carry the surface's rotation as a knot parameter: when the
        #: case declares surfaces (then any of them shares one structure); without, the
        #: terms are exactly those of a problem on the floor (same compiled structures)
        self.surface_parameters = bool(surfaces)
        #: the surface each contact stands on (or last landed on)
        self.surface_of = {f: "floor" for f in self.sole_frames}
        #: the surface a swinging contact lands on, during its swing
        self._landing: dict[str, Surface] = {}
        #: contacts touching the world at the end of the phases so far (all at the start)
        self.in_contact = set(self.sole_frames)
        #: each contact's last swing reference (an impulse may land it there)
        self.swing_end: dict[str, np.ndarray] = {}
        self.knots: list[Knot] = []
        self.time = 0.0
        self._structures: dict[tuple, KnotModel] = {}
        #: Free time steps by group (``FreeTimeStep``), with the phases and knots of each.
        self.time_steps: dict[str, dict] = {}
        self._free_step_of: dict[int, FreeTimeStep] = {}
        nv = model.nv
        self.x_nominal = np.concatenate([robot.q0, np.zeros(nv)])
        self.x_neutral = np.concatenate([pin.neutral(model), np.zeros(nv)])

    # -- cost terms -------------------------------------------------------------------
    def _weight(self, term: str, phase_costs: Mapping[str, float] | None, kind: str):
        overrides = dict(phase_costs or {})
        for name in overrides:
            if name not in COST_TERMS:
                raise unknown_name_error("cost term", name, COST_TERMS)
        if term in overrides:
            return overrides[term]
        if term in DEFAULT_TERMS[kind]:
            return self.costs.weights.get(term)
        return None

    def _terms(self, kind: str, phase_costs) -> dict[str, float]:
        out = {}
        for term in COST_TERMS:
            w = self._weight(term, phase_costs, kind)
            if w is not None and w > 0:
                out[term] = float(w)
        return out

    def _state_weights(self) -> np.ndarray:
        nv, c = self.robot.nv, self.costs
        b, t, j = c.state_base_orientation, c.torso_weight, c.state_joints
        omega = ([0, 0, 0, b, b, b] + [t] * 3 + [j] * (nv - 9) + [c.state_base_velocity] * 6
                 + [c.state_joint_velocity] * (nv - 6))
        return np.array(omega, dtype=float) ** 2

    def _limit_bounds(self):
        m = self.robot.model
        lb = np.concatenate([np.full(6, -np.inf), np.asarray(self.robot.lower_position_limit)[7:],
                             np.full(6, -np.inf), -np.asarray(self.robot.velocity_limit)[6:]])
        ub = np.concatenate([np.full(6, np.inf), np.asarray(self.robot.upper_position_limit)[7:],
                             np.full(6, np.inf), np.asarray(self.robot.velocity_limit)[6:]])
        assert lb.size == 2 * m.nv
        return lb, ub

    def _contact(self, foot: str) -> Contact:
        c = self.contacts
        return Contact(foot, self.sole_frames[foot], self.contact_frames[foot].dim, c.reference,
                       c.gains)

    def _sole_costs(self, foot: str, terms: dict, kind: str) -> list[Cost]:
        """Friction cone and CoP rectangle of a sole in contact, in the floor frame turned by
        the sole's heading, a knot parameter (``<term>.yaw``, set by :meth:`_heading_params`);
        a point contact's cone in the world's axes, without CoP."""
        out = []
        declared = self.contact_frames[foot]
        surface = declared.kind == "surface"
        if "friction" in terms:
            mu = self.contacts.mu if declared.mu is None else declared.mu
            fr = FrictionConeResidual(foot, mu, self.contacts.friction_facets,
                                      self.contacts.friction_inner, yaw_parameter=surface,
                                      surface_parameter=self.surface_parameters)
            out.append(Cost(f"friction_{foot}", fr, QuadraticBarrier(fr.lb, fr.ub), terms["friction"]))
        if "cop" in terms and surface:
            cp = CoPResidual(foot, tuple(declared.size), yaw_parameter=True,
                             surface_parameter=self.surface_parameters)
            out.append(Cost(f"cop_{foot}", cp, QuadraticBarrier(cp.lb, cp.ub), terms["cop"]))
        return out

    def _track_residual(self, foot: str):
        """A swinging contact's tracking residual: the placement of a surface, the translation
        of a point (its reference a knot parameter ``track_<foot>.ref``)."""
        frame = self.sole_frames[foot]
        if self.contact_frames[foot].kind == "point":
            return FrameTranslationResidual(frame, np.zeros(3))
        return FramePlacementResidual(frame, pin.SE3.Identity())

    def _heading_params(self, structure: KnotModel, headings: Mapping[str, float]) -> dict:
        """The heading parameter of every sole term of ``structure``: its sole's planned yaw;
        and the surface parameter of every contact term: the rotation of the surface its
        contact stands on (row-major)."""
        params = {}
        for cost in structure.costs:
            res = cost.residual
            if getattr(res, "yaw_parameter", False):
                params[yaw_parameter_name(cost.name)] = np.array([float(headings[res.contact])])
            if getattr(res, "surface_parameter", False):
                surface = self.surfaces[self.surface_of[res.contact]]
                params[surface_parameter_name(cost.name)] = surface.rotation.ravel()
        return params

    def _tracking_rotation(self, foot: str, heading: float) -> np.ndarray:
        """The orientation a tracked surface contact is held at: its heading about the normal
        of the surface it lands on (swinging) or stands on, ``S Rz(ψ)`` (``Rz(ψ)`` on a
        horizontal surface, computed as before)."""
        surface = self._landing.get(foot) or self.surfaces[self.surface_of[foot]]
        S = surface.rotation
        R = yaw_rotation(heading)
        return R if np.array_equal(S, np.eye(3)) else S @ R

    def _surface(self, name, phase: str, key: str) -> Surface:
        """The declared surface ``name`` (a phase's ``key``), or an error listing them."""
        if name not in self.surfaces:
            raise ValueError(f"phase {phase!r}: {key}: unknown surface {name!r}; the "
                             f"surfaces: {', '.join(map(repr, self.surfaces))}")
        return self.surfaces[name]

    def _running_costs(self, stance: Sequence[str], tracked: Sequence[str], terms: dict) -> list[Cost]:
        nv = self.robot.nv
        costs = []
        if "state" in terms:
            costs.append(Cost("state", StateResidual(self.x_nominal),
                              WeightedQuadratic(self._state_weights()), terms["state"]))
        if "ctrl" in terms:
            costs.append(Cost("ctrl", ControlResidual(), Quadratic(), terms["ctrl"]))
        if "limits" in terms:
            lb, ub = self._limit_bounds()
            costs.append(Cost("limits", StateResidual(self.x_neutral), QuadraticBarrier(lb, ub),
                              terms["limits"]))
        if "pose" in terms:
            w = np.array([0.0] * 6 + [1.0] * (nv - 6) + [0.0] * nv)
            costs.append(Cost("pose", StateResidual(self.x_nominal), WeightedQuadratic(w), terms["pose"]))
        for foot in stance:
            costs += self._sole_costs(foot, terms, "running")
        if "track" in terms:
            for foot in tracked:
                costs.append(Cost(f"track_{foot}", self._track_residual(foot), Quadratic(),
                                  terms["track"]))
        if "com" in terms:
            costs.append(Cost("com", CoMPositionResidual(self.com0), Quadratic(), terms["com"]))
        return costs

    def _structure(self, key: tuple, make) -> KnotModel:
        if key not in self._structures:
            self._structures[key] = make()
        return self._structures[key]

    def _running_structure(self, stance, tracked, terms, dt) -> KnotModel:
        if isinstance(dt, FreeTimeStep):
            return self._free_structure(stance, tracked, terms, dt)
        key = ("running", tuple(stance), tuple(tracked), tuple(sorted(terms.items())), dt)
        return self._structure(key, lambda: KnotModel(
            self.robot.model, ContactDynamics([self._contact(f) for f in stance], self.robot.nu),
            self._running_costs(stance, tracked, terms), dt=dt, kind="running"))

    def _free_structure(self, stance, tracked, terms, step: FreeTimeStep) -> KnotModel:
        """A structure of a free time step: one per group (its knots share the step, which
        the solvers' derivative assembly reads per structure), dt its parameter."""
        key = ("running-free", tuple(stance), tuple(tracked), tuple(sorted(terms.items())),
               step.group, step.nominal)
        structure = self._structure(key, lambda: FreeDtKnotModel(
            self.robot.model, ContactDynamics([self._contact(f) for f in stance], self.robot.nu),
            self._running_costs(stance, tracked, terms), dt=step.nominal, kind="running"))
        known = self.time_steps.get(step.group)
        if known is not None and known["step"] != step:
            raise ValueError(f"phases tied to {step.group!r} must share its time step "
                             f"{known['step']}, not {step}")
        self.time_steps.setdefault(step.group, {"step": step, "phases": [], "knots": []})
        self._free_step_of[id(structure)] = step
        return structure

    def _time_step_of(self, structure: KnotModel) -> float:
        step = self._free_step_of.get(id(structure))
        return structure.dt if step is None else step.value

    # -- phases -----------------------------------------------------------------------
    @staticmethod
    def _check_counts(name: str, knots: int, dt) -> None:
        if not isinstance(knots, (int, np.integer)) or knots < 1:
            raise ValueError(f"phase {name!r}: knots must be a positive integer, not {knots!r}")
        if isinstance(dt, FreeTimeStep):
            return  # checked when made
        if not np.isfinite(dt) or dt <= 0:
            raise ValueError(f"phase {name!r}: dt must be a positive time step, not {dt!r}")

    def _com_targets(self, com, knots: int, profile: str = "linear") -> list[np.ndarray]:
        """Per-knot CoM targets: a linear shift from the current target to the new one, or
        (``profile="constant"``) the new target at every knot."""
        if profile not in COM_PROFILES:
            raise unknown_name_error("CoM profile", profile, COM_PROFILES)
        start = self.com_target.copy()
        if com is None:
            end = start
        elif isinstance(com, str):
            if com == "left":
                end = np.array([*self.feet["left"][:2], self.com0[2]])
            elif com == "right":
                end = np.array([*self.feet["right"][:2], self.com0[2]])
            elif com == "mid":
                end = np.array([*(0.5 * (self.feet["left"] + self.feet["right"]))[:2], self.com0[2]])
            else:
                raise ValueError(f"com target must be 'left', 'right', 'mid' or an offset [dx, dy, dz] "
                                 f"from the initial CoM, not {com!r}")
        else:
            off = np.asarray(com, dtype=float)
            if off.shape != (3,) or not np.all(np.isfinite(off)):
                raise ValueError(f"com offset must be three finite numbers, not {com!r}")
            end = self.com0 + off
        self.com_target = end
        if profile == "constant":
            return [end.copy() for _ in range(knots)]
        return [start + (end - start) * (k + 1) / knots for k in range(knots)]

    def _append(self, structure: KnotModel, params: dict, phase: str, stance,
                headings: dict | None = None) -> None:
        self.knots.append(Knot(structure, params, self.time, phase, tuple(stance),
                               dict(self.headings if headings is None else headings),
                               {c: self.surface_of[c] for c in stance}))
        step = self._free_step_of.get(id(structure))
        if step is not None:
            group = self.time_steps[step.group]
            group["knots"].append(len(self.knots) - 1)
            if phase not in group["phases"]:
                group["phases"].append(phase)
        self.time += self._time_step_of(structure) if structure.kind == "running" else 0.0
        if structure.kind == "running":
            self.in_contact = set(stance)
        else:
            self.in_contact |= set(stance)

    def _params(self, structure: KnotModel, tracked_refs: dict, com_ref,
                headings: dict | None = None) -> dict:
        """Knot parameters: tracked sole placements (position ``tracked_refs[foot]`` at the
        heading ``headings[foot]``, default the current one), the CoM target and the
        headings of the soles in contact (their friction cones and CoP rectangles)."""
        headings = self.headings if headings is None else headings
        params = {}
        for cost in structure.costs:
            if cost.name.startswith("track_"):
                foot = cost.name[len("track_"):]
                if isinstance(cost.residual, FrameTranslationResidual):
                    params[cost.name + ".ref"] = np.array(tracked_refs[foot], dtype=float)
                    continue
                params[cost.name + ".ref"] = placement_parameter(
                    self._tracking_rotation(foot, headings[foot]), tracked_refs[foot])
            elif cost.name == "com":
                params["com.ref"] = com_ref
        params.update(self._heading_params(structure, headings))
        step = self._free_step_of.get(id(structure))
        if step is not None:
            params[TIME_STEP] = np.array([step.value])
        if structure.kind == "running":  # Baumgarte Kp > 0 holds each sole where it stands
            for contact in structure.dynamics.contacts:
                params.update(contact.reference_values(pin.SE3(np.eye(3), self.feet[contact.name])))
        return params

    def double(self, knots: int, dt: float, *, com=None, com_profile: str = "linear",
               costs: Mapping[str, float] | None = None,
               name: str = "double support") -> "PhaseBuilder":
        """Both soles on the ground; ``track`` (if weighted here) holds them where they are."""
        self._check_counts(name, knots, dt)
        self._check_biped(name)
        terms = self._terms("double", costs)
        stance = [f for f in FEET]
        tracked = list(FEET) if "track" in terms else []
        structure = self._running_structure(stance, tracked, terms, dt)
        for target in self._com_targets(com, knots, com_profile):
            self._append(structure, self._params(structure, self.feet, target), name, stance)
        return self

    def step(self, swing: str, knots: int, dt: float, length: float, height: float, *, com=None,
             com_profile: str = "linear", costs: Mapping[str, float] | None = None,
             name: str | None = None, yaw: float = 0.0,
             surface: str | None = None) -> "PhaseBuilder":
        """One sole swings along the spec's reference while the other supports the robot.

        ``length`` is the forward (x, world axis) travel of the swing foot itself, from its
        current place to its landing place (m; the other foot does not move); ``height`` the
        apex of its reference above the start (a triangle in time, reached at mid-swing);
        ``yaw`` (rad) turns the swinging sole about the vertical, its reference heading
        growing like the forward travel, ``ψ₀ + yaw·(k+1)/n`` at knot ``k`` of ``n``; it
        lands at ``ψ₀ + yaw``. ``surface`` names the declared surface it lands on (None: the
        floor, the landing place ``length`` ahead as before): the landing place is then
        moved along the surface's normal onto it (onto a platform: up to its height), the
        reference rising (or falling) linearly to it under the apex triangle.
        """
        if swing not in FEET:
            raise unknown_name_error("swing foot", swing, FEET)
        name = name or f"{swing} step"
        self._check_counts(name, knots, dt)
        self._check_biped(name)
        for what, value in (("length", length), ("height", height), ("yaw", yaw)):
            if not np.isfinite(value):
                raise ValueError(f"phase {name!r}: {what} must be finite, not {value!r}")
        if abs(yaw) >= np.pi:
            raise ValueError(f"phase {name!r}: yaw must lie within (-π, π) rad, not {yaw!r}")
        stance = [f for f in FEET if f != swing]
        landing = None if surface is None else self._surface(surface, name, "surface")
        terms = self._terms("step", costs)
        structure = self._running_structure(stance, [swing] if "track" in terms else [], terms, dt)
        p0 = self.feet[swing].copy()
        yaw0 = self.headings[swing]
        end = p0 + np.array([length, 0.0, 0.0])
        if landing is not None:
            end = landing.project(end)
            self._landing[swing] = landing
        rise = end - p0 - np.array([length, 0.0, 0.0])  # zero on the floor
        for k, target in enumerate(self._com_targets(com, knots, com_profile)):
            ref = {swing: swing_reference(p0, k, knots, length, height)}
            if landing is not None:
                ref[swing] = ref[swing] + rise * (k + 1) / knots
            headings = {**self.headings, swing: yaw0 + float(yaw) * (k + 1) / knots}
            self._append(structure, self._params(structure, ref, target, headings), name, stance,
                         headings)
        self._landing.pop(swing, None)
        self.feet[swing] = end
        self.surface_of[swing] = "floor" if landing is None else landing.name
        self.headings[swing] = yaw0 + float(yaw)
        return self

    def flight(self, knots: int, dt: float, length: float, height: float, *,
               costs: Mapping[str, float] | None = None, name: str = "flight") -> "PhaseBuilder":
        """No contact; both soles follow the swing reference of travel ``length``, ``height``."""
        self._check_counts(name, knots, dt)
        self._check_biped(name)
        terms = self._terms("flight", costs)
        structure = self._running_structure([], list(FEET) if "track" in terms else [], terms, dt)
        p0 = {f: self.feet[f].copy() for f in FEET}
        for k in range(knots):
            refs = {f: swing_reference(p0[f], k, knots, length, height) for f in FEET}
            self._append(structure, self._params(structure, refs, self.com_target), name, [])
        for f in FEET:
            self.feet[f] = p0[f] + np.array([length, 0.0, 0.0])
        return self

    def impulse(self, feet: Sequence[str], *, costs: Mapping[str, float] | None = None,
                name: str = "impulse") -> "PhaseBuilder":
        """Touchdown of ``feet``: the impact map, ``land`` at the soles' targets."""
        self._check_biped(name)
        return self.touchdown(feet, costs=costs, name=name, _what="foot")

    def touchdown(self, contacts: Sequence[str], *, land: str = "placement",
                  costs: Mapping[str, float] | None = None, name: str = "impulse",
                  _what: str = "contact") -> "PhaseBuilder":
        """An impulse at any subset ``contacts`` of the robot's contacts: the impact map,
        ``land`` (if weighted) pulling each to its planned placement (``land="placement"``:
        where its last swing took it) or to its last swing reference (``"swing_end"``, as
        Crocoddyl's quadruped example does: the swing's last knot, above the ground)."""
        feet = list(contacts)
        if not feet:
            raise ValueError(f"phase {name!r}: an impulse needs at least one "
                             f"{'foot' if _what == 'foot' else 'contact'}")
        valid = FEET if _what == "foot" else list(self.sole_frames)
        for f in feet:
            if f not in valid:
                if _what == "foot":
                    raise unknown_name_error("foot", f, FEET)
                raise self._unknown_contact(f, name, "contacts", _what)
        if len(set(feet)) != len(feet):
            raise ValueError(f"phase {name!r}: contacts names a contact twice: {feet!r}")
        if land not in ("placement", "swing_end"):
            raise unknown_name_error("landing target", land, ("placement", "swing_end"),
                                     context=f"phase {name!r}")
        terms = self._terms("impulse", costs)
        key = ("impulse", tuple(feet), tuple(sorted(terms.items())))

        def make():
            nv = self.robot.nv
            cs = []
            if "impulse_state" in terms:
                w = np.array([1.0] * 6 + [self.costs.impulse_joints] * (nv - 6)
                             + [10.0] * nv) ** 2
                cs.append(Cost("impulse_state", StateResidual(self.x_nominal), WeightedQuadratic(w),
                               terms["impulse_state"]))
            for f in feet:
                if "land" in terms:
                    cs.append(Cost(f"land_{f}", FrameTranslationResidual(self.sole_frames[f],
                                                                         np.zeros(3)),
                                   Quadratic(), terms["land"]))
                cs += self._sole_costs(f, terms, "impulse")
            return KnotModel(self.robot.model, ImpulseDynamics(
                [self._contact(f) for f in feet], self.contacts.restitution), cs, kind="impulse")

        structure = self._structure(key, make)
        if land == "swing_end":
            missing = [f for f in feet if f not in self.swing_end]
            if missing:
                raise ValueError(f"phase {name!r}: land = \"swing_end\" needs a swing of "
                                 f"{missing[0]!r} before it")
            targets = {f: self.swing_end[f] for f in feet}
        else:
            targets = self.feet
        params = {f"land_{f}.ref": targets[f] for f in feet if "land" in terms}
        params.update(self._heading_params(structure, self.headings))
        self._append(structure, params, name, feet)
        return self

    # -- any contacts --------------------------------------------------------------------
    def _check_biped(self, name: str) -> None:
        missing = [f for f in FEET if f not in self.sole_frames
                   or self.contact_frames[f].kind != "surface"]
        if missing:
            raise ValueError(f"phase {name!r}: the biped phase kinds (double, step, flight, "
                             f"impulse with feet) need the surface contacts 'left' and 'right' "
                             f"(soles); robot {self.robot.name!r} has "
                             f"{', '.join(map(repr, self.sole_frames))}: use the general phase")

    def _unknown_contact(self, contact, phase: str, key: str, what: str = "contact"):
        frames = [f.name for f in self.robot.model.frames]
        return ValueError(f"phase {phase!r}: {key}: robot {self.robot.name!r} has no {what} "
                          f"{contact!r}; its contacts: {', '.join(self.sole_frames)}; its "
                          f"frames: {', '.join(frames)}")

    def _check_contacts(self, contacts, phase: str, key: str) -> list[str]:
        if isinstance(contacts, str) or not isinstance(contacts, Sequence):
            raise ValueError(f"phase {phase!r}: {key} must be a list of contact names, "
                             f"not {contacts!r}")
        out = list(contacts)
        for c in out:
            if c not in self.sole_frames:
                raise self._unknown_contact(c, phase, key)
        if len(set(out)) != len(out):
            raise ValueError(f"phase {phase!r}: {key} names a contact twice: {out!r}")
        return out

    def _swing_displacement(self, phase: str, contact: str, spec: Mapping) -> tuple[np.ndarray, float]:
        where = f"phase {phase!r}: swing.{contact}"
        if not isinstance(spec, Mapping):
            raise ValueError(f"{where} must be a table of length or target, and height")
        extra = [k for k in spec if k not in ("length", "target", "height", "surface")]
        if extra:
            raise unknown_name_error("key", extra[0], ("length", "target", "height", "surface"),
                                     context=where)
        if "length" in spec and "target" in spec:
            raise ValueError(f"{where}: give length (forward, m) or target ([dx, dy, dz], m), "
                             "not both")
        if "target" in spec:
            d = np.asarray(spec["target"], dtype=float)
            if d.shape != (3,) or not np.all(np.isfinite(d)):
                raise ValueError(f"{where}.target must be three finite numbers [dx, dy, dz] in "
                                 f"m, not {spec['target']!r}")
        else:
            length = float(spec.get("length", 0.0))
            if not np.isfinite(length):
                raise ValueError(f"{where}.length must be finite, not {spec.get('length')!r}")
            d = np.array([length, 0.0, 0.0])
        height = float(spec.get("height", 0.0))
        if not np.isfinite(height) or height < 0:
            raise ValueError(f"{where}.height must be a finite apex ≥ 0 m, not {spec.get('height')!r}")
        return d, height

    def phase(self, contacts: Sequence[str], knots: int, dt: float, *,
              swing: Mapping[str, Mapping] | None = None, com_shift=None,
              com_start: str = "target", com_profile: str = "linear",
              costs: Mapping[str, float] | None = None, flight: bool = False,
              name: str = "phase") -> "PhaseBuilder":
        """A phase of running knots with ``contacts`` active (names of the robot's contacts).

        ``swing``: contact name -> ``{length | target, height}``: the contact (in contact at
        the end of the previous phase, not active here) moves by ``target`` = [dx, dy, dz]
        (or ``length`` forward along x) over the phase, its reference at knot ``k`` of ``n``
        ``p₀ + d (k+1)/n`` plus the triangle of apex ``height`` of :func:`swing_reference`,
        tracked (``track``) as a translation (point) or a placement (surface); it is then
        planned at ``p₀ + d`` whether tracked or not. ``com_shift`` [dx, dy, dz]: the CoM
        target moves by it over the phase (``com_profile`` ``"linear"``: ``c₀ + s (k+1)/n``;
        ``"constant"``: ``c₀ + s`` at every knot) from ``c₀``, the current target
        (``com_start="target"``) or the centroid of every contact's planned place at the CoM's
        initial height (``"contacts"``). No contact: only with ``flight=True``.
        """
        self._check_counts(name, knots, dt)
        active = self._check_contacts(contacts, name, "contacts")
        if not active and not flight:
            raise ValueError(f"phase {name!r}: contacts: no contact is active, so nothing can "
                             "hold the robot; name the contacts in touch, or give flight = true")
        if active and flight:
            raise ValueError(f"phase {name!r}: flight = true, but contacts names "
                             f"{', '.join(active)}: a flight has no contact")
        swing = dict(swing or {})
        moves = {}
        landings: dict[str, Surface] = {}
        for c, spec in swing.items():
            if c not in self.sole_frames:
                raise self._unknown_contact(c, name, "swing")
            if c in active:
                raise ValueError(f"phase {name!r}: swing.{c}: the contact is active in this "
                                 "phase, it cannot swing")
            if c not in self.in_contact:
                raise ValueError(f"phase {name!r}: swing.{c}: the contact is not in contact "
                                 "before this phase (a swing starts from where it stands); "
                                 f"in contact: {', '.join(sorted(self.in_contact)) or 'none'}")
            moves[c] = self._swing_displacement(name, c, spec)
            if "surface" in spec:
                landing = self._surface(spec["surface"], name, f"swing.{c}.surface")
                d = landing.project(self.feet[c] + moves[c][0]) - self.feet[c]
                moves[c] = (d, moves[c][1])
                landings[c] = landing
        if com_start not in ("target", "contacts"):
            raise unknown_name_error("com_start", com_start, ("target", "contacts"),
                                     context=f"phase {name!r}")
        if com_profile not in COM_PROFILES:
            raise unknown_name_error("CoM profile", com_profile, COM_PROFILES)
        shift = np.zeros(3) if com_shift is None else np.asarray(com_shift, dtype=float)
        if shift.shape != (3,) or not np.all(np.isfinite(shift)):
            raise ValueError(f"phase {name!r}: com_shift must be three finite numbers, "
                             f"not {com_shift!r}")
        terms = self._terms("general", costs)
        tracked = list(moves) if "track" in terms else []
        structure = self._running_structure(active, tracked, terms, dt)
        if com_start == "contacts":
            centroid = sum(self.feet.values()) / len(self.feet)
            start = np.array([centroid[0], centroid[1], self.com0[2]])
        else:
            start = self.com_target.copy()
        p0 = {c: self.feet[c].copy() for c in moves}
        refs: dict[str, np.ndarray] = {}
        self._landing.update(landings)
        for k in range(knots):
            for c, (d, height) in moves.items():
                rise = swing_reference(np.zeros(3), k, knots, 0.0, height)[2]
                refs[c] = p0[c] + np.array([d[0] * (k + 1) / knots, d[1] * (k + 1) / knots,
                                            d[2] * (k + 1) / knots + rise])
            target = start + shift if com_profile == "constant" else start + shift * (k + 1) / knots
            self._append(structure, self._params(structure, refs, target), name, active)
        for c, (d, _) in moves.items():
            self.feet[c] = p0[c] + d
            self.swing_end[c] = refs[c].copy()
            self._landing.pop(c, None)
            self.surface_of[c] = landings[c].name if c in landings else "floor"
        self.com_target = start + shift
        return self

    def build(self) -> Problem:
        """The problem: the last knot appended becomes the terminal knot (state costs only)."""
        if len(self.knots) < 2:
            raise ValueError(f"problem {self.name!r} needs at least two knots (one with dynamics "
                             f"and the terminal one), got {len(self.knots)}")
        last = self.knots[-1]
        if last.kind != "running":
            raise ValueError(f"problem {self.name!r} ends with an impulse: end with a phase of "
                             "running knots, whose last knot becomes the terminal knot")
        s = last.structure
        key = ("terminal", id(s))
        terminal_structure = self._structure(key, lambda: KnotModel(
            s.model, s.dynamics, list(s.costs), dt=s.dt, kind="terminal"))
        dropped = {c.name + "_ref" for c in s.dynamics.contacts}  # no dynamics at the end
        # nor contact forces: their terms are zero on a terminal knot and declare no heading
        dropped |= {yaw_parameter_name(c.name) for c in s.costs if c.residual.needs_controls}
        dropped.add(TIME_STEP)  # a terminal knot integrates nothing
        dropped |= {surface_parameter_name(c.name) for c in s.costs if c.residual.needs_controls}
        params = {k: v for k, v in last.params.items() if k not in dropped}
        terminal = Knot(terminal_structure, params, last.time, last.phase, last.contacts,
                        dict(last.headings), dict(last.surfaces))
        problem = Problem(self.name, self.robot, self.x0, self.knots[:-1], terminal,
                          self.control_bounds)
        if self.time_steps:
            problem.info["time_steps"] = time_step_info(self.time_steps, problem.T)
        if self.surface_parameters:
            problem.info["surfaces"] = {n: surface_record(s) for n, s in self.surfaces.items()}
        return problem


def time_step_info(groups: Mapping[str, dict], T: int) -> dict[str, dict]:
    """``problem.info["time_steps"]``: per group, its bounds, value, nominal step, phases
    and running knots (indices below ``T``; the last knot appended became the terminal)."""
    return {name: {"min": g["step"].minimum, "max": g["step"].maximum,
                   "value": g["step"].value, "nominal": g["step"].nominal,
                   "phases": list(g["phases"]), "knots": [k for k in g["knots"] if k < T]}
            for name, g in groups.items()}
