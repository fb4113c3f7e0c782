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
``height``, ``com``, ``com_profile``),
``flight`` (``length``, ``height``; ``knots = "auto"`` gives the ballistic flight time of
the height), ``impulse`` (``feet``). Any phase may override cost weights in a ``costs``
table. ``[sequence] count = n`` solves the phases ``n`` times in a row, each problem starting
from the previous one's final state (thesis Eq. 5.1). Every table accepts only its own keys:
an unknown key is an error that lists the allowed ones.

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

from .errors import unknown_name_error
from .phases import COST_TERMS, ContactSettings, CostSettings, PhaseBuilder
from .problem import Problem
from .robot import Robot, load_robot

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

GRAVITY = 9.81

TOP_KEYS = ("name", "title", "description", "thesis", "expected", "robot", "contacts", "costs",
            "solver", "phases", "sequence")
ROBOT_KEYS = ("name", "variant", "soles", "foot_size", "locked", "posture")
CONTACT_KEYS = ("gains", "mu", "friction_facets", "friction_inner", "restitution")
COST_KEYS = (*COST_TERMS, "torso_weight")
SOLVER_KEYS = ("name", "max_iter", "th_stop", "init_reg", "control_bounds")
SEQUENCE_KEYS = ("count",)
PHASE_KEYS = {
    "double": ("kind", "name", "knots", "dt", "com", "com_profile", "costs"),
    "step": ("kind", "name", "knots", "dt", "swing", "length", "height", "com", "com_profile", "costs"),
    "flight": ("kind", "name", "knots", "dt", "length", "height", "costs"),
    "impulse": ("kind", "name", "feet", "costs"),
}
SOLVERS = ("box-fddp", "fddp")

#: Short names of the shipped cases (``rh5opt solve W2`` = ``rh5opt solve walk-dynamic``).
ALIASES = {"W1": "walk-static", "W2": "walk-dynamic", "W2-half": "walk-dynamic-half",
           "J1": "jump-vertical", "J2": "jump-forward", "J3": "jump-obstacles"}


class CaseError(ValueError):
    """A case file that cannot be turned into a problem; the message says where and why."""


@dataclass
class SolverSettings:
    name: str = "box-fddp"
    max_iter: int = 500
    th_stop: float = 1e-7
    init_reg: float = 0.1
    control_bounds: str = "effort"


@dataclass
class Case:
    """A parsed case file: everything needed to build its problem(s)."""

    name: str
    source: Path | None
    robot_spec: dict
    contacts: ContactSettings
    costs: CostSettings
    solver: SolverSettings
    phases: list[dict]
    count: int = 1
    title: str = ""
    description: str = ""
    expected: dict = field(default_factory=dict)
    #: The case's TOML data as read (what :meth:`set` edits); treat as read-only.
    data: dict = field(default_factory=dict, repr=False, compare=False)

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
        return parse_case(data, self.source)

    def robot(self) -> Robot:
        spec = dict(self.robot_spec)
        return load_robot(spec.pop("name"), **spec)

    def build(self, robot: Robot | None = None, x0: np.ndarray | None = None,
              index: int = 0) -> Problem:
        """The problem of this case (``index``-th of a sequence), starting from ``x0``."""
        robot = robot or self.robot()
        name = self.name if self.count == 1 else f"{self.name}[{index + 1}/{self.count}]"
        b = PhaseBuilder(robot, name, x0=x0, costs=self.costs, contacts=self.contacts,
                         control_bounds=self.solver.control_bounds)
        for i, phase in enumerate(self.phases):
            _add_phase(b, phase, f"phases[{i}]", self.source)
        try:
            problem = b.build()
        except ValueError as exc:
            raise CaseError(_where(self.source, str(exc))) from exc
        problem.info.update({"case": self.name, "index": index, "count": self.count})
        return problem


def _where(source: Path | None, what: str) -> str:
    return f"{source.name if source else 'case'}: {what}"


def _check_keys(table: Any, allowed, what: str, source) -> dict:
    if not isinstance(table, dict):
        raise CaseError(_where(source, f"{what} must be a table, not {type(table).__name__}"))
    for key in table:
        if key not in allowed:
            err = unknown_name_error("key", key, allowed, context=what)
            raise CaseError(_where(source, str(err)))
    return table


def _number(value, what: str, source, *, positive=False, integer=False, minimum=None):
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if integer:
        ok = ok and isinstance(value, int)
    if ok and positive and value <= 0:
        ok = False
    if ok and minimum is not None and value < minimum:
        ok = False
    if not ok:
        kind = "a positive integer" if integer and positive else "an integer" if integer else \
            "a positive number" if positive else "a finite number"
        raise CaseError(_where(source, f"{what} must be {kind}, not {value!r}"))
    return value


def _flight_knots(phase: dict, what: str, source) -> int:
    knots = phase.get("knots", "auto")
    if knots == "auto":
        h = _number(phase.get("height"), f"{what}.height", source, positive=True)
        dt = _number(phase.get("dt"), f"{what}.dt", source, positive=True)
        return int(round(2 * math.sqrt(2 * h / GRAVITY) / dt))
    return _number(knots, f"{what}.knots", source, positive=True, integer=True)


def _check_phase(phase: Any, what: str, source) -> None:
    if not isinstance(phase, dict) or "kind" not in phase:
        raise CaseError(_where(source, f"{what} needs a 'kind' ({', '.join(PHASE_KEYS)})"))
    kind = phase["kind"]
    if kind not in PHASE_KEYS:
        raise CaseError(_where(source, str(unknown_name_error("phase kind", kind, PHASE_KEYS,
                                                               context=what))))
    _check_keys(phase, PHASE_KEYS[kind], what, source)
    if phase.get("costs") is not None:
        _check_keys(phase["costs"], COST_TERMS, f"{what}.costs", source)
    if kind == "impulse":
        return
    # the numbers, here rather than at build time, so that an edited case fails at the edit
    _number(phase.get("dt"), f"{what}.dt", source, positive=True)
    if kind == "flight":
        _flight_knots(phase, what, source)
    else:
        _number(phase.get("knots"), f"{what}.knots", source, positive=True, integer=True)
    for key in ("length", "height"):
        if key in phase:
            _number(phase[key], f"{what}.{key}", source)


def _add_phase(b: PhaseBuilder, phase: dict, what: str, source) -> None:
    kind, costs = phase["kind"], phase.get("costs")
    name = phase.get("name")
    extra = {"name": name} if name else {}
    try:
        if kind == "impulse":
            b.impulse(phase.get("feet", []), costs=costs, **extra)
            return
        dt = _number(phase.get("dt"), f"{what}.dt", source, positive=True)
        if kind == "flight":
            knots = _flight_knots(phase, what, source)
        else:
            knots = _number(phase.get("knots"), f"{what}.knots", source, positive=True, integer=True)
        if kind == "double":
            b.double(knots, dt, com=phase.get("com"), com_profile=phase.get("com_profile", "linear"),
                     costs=costs, **extra)
        elif kind == "step":
            b.step(phase.get("swing"), knots, dt,
                   _number(phase.get("length", 0.0), f"{what}.length", source),
                   _number(phase.get("height", 0.0), f"{what}.height", source),
                   com=phase.get("com"), com_profile=phase.get("com_profile", "linear"),
                   costs=costs, **extra)
        else:
            b.flight(knots, dt, _number(phase.get("length", 0.0), f"{what}.length", source),
                     _number(phase.get("height", 0.0), f"{what}.height", source), costs=costs, **extra)
    except CaseError:
        raise
    except ValueError as exc:
        raise CaseError(_where(source, f"{what}: {exc}")) from exc


def parse_case(data: dict, source: Path | None = None) -> Case:
    """Validate a case given as a dict (as read from TOML)."""
    _check_keys(data, TOP_KEYS, "the case", source)
    name = data.get("name") or (source.stem if source else None)
    if not name:
        raise CaseError(_where(source, "the case needs a 'name'"))
    robot = dict(_check_keys(data.get("robot", {}), ROBOT_KEYS, "[robot]", source))
    if "name" not in robot:
        raise CaseError(_where(source, "[robot] needs a 'name' (e.g. \"rh5\" or a URDF path)"))
    if source is not None and isinstance(robot["name"], str) and robot["name"].endswith(".urdf"):
        path = Path(robot["name"])
        robot["name"] = str(path if path.is_absolute() else (source.parent / path).resolve())
    for key in ("soles", "foot_size"):
        if key in robot:
            robot[key] = tuple(robot[key])
    contacts = _check_keys(data.get("contacts", {}), CONTACT_KEYS, "[contacts]", source)
    if "gains" in contacts:
        gains = contacts["gains"]
        if not (isinstance(gains, list) and len(gains) == 2):
            raise CaseError(_where(source, f"[contacts].gains must be [Kp, Kd], not {gains!r}"))
        contacts = {**contacts, "gains": tuple(float(g) for g in gains)}
    costs = dict(_check_keys(data.get("costs", {}), COST_KEYS, "[costs]", source))
    torso = costs.pop("torso_weight", 10.0)
    for term, w in costs.items():
        _number(w, f"[costs].{term}", source, minimum=0)
    solver_table = _check_keys(data.get("solver", {}), SOLVER_KEYS, "[solver]", source)
    solver = SolverSettings(**solver_table)
    if solver.name not in SOLVERS:
        raise CaseError(_where(source, str(unknown_name_error("solver", solver.name, SOLVERS))))
    _number(solver.max_iter, "[solver].max_iter", source, integer=True, minimum=0)
    if solver.control_bounds not in ("effort", "none"):
        raise CaseError(_where(source, f"[solver].control_bounds must be 'effort' or 'none', "
                                       f"not {solver.control_bounds!r}"))
    sequence = _check_keys(data.get("sequence", {}), SEQUENCE_KEYS, "[sequence]", source)
    count = _number(sequence.get("count", 1), "[sequence].count", source, positive=True, integer=True)
    phases = data.get("phases")
    if not isinstance(phases, list) or not phases:
        raise CaseError(_where(source, "the case needs at least one [[phases]] entry"))
    for i, phase in enumerate(phases):
        _check_phase(phase, f"phases[{i}]", source)
    try:
        contact_settings = ContactSettings(**contacts)
        cost_settings = CostSettings(costs, torso_weight=float(torso))
    except (TypeError, ValueError) as exc:
        raise CaseError(_where(source, str(exc))) from exc
    return Case(str(name), source, robot, contact_settings, cost_settings, solver, phases, count,
                data.get("title", ""), data.get("description", ""), data.get("expected", {}),
                data=copy.deepcopy(data))


def shipped_cases() -> dict[str, Path]:
    """The case files under ``problems/`` (installed as ``rh5opt.problems``), by name."""
    from importlib.resources import files

    folder = Path(str(files("rh5opt.problems")))
    return {p.stem: p for p in sorted(folder.glob("*.toml"))}


def resolve_case_path(name_or_path: str | os.PathLike) -> Path:
    """A shipped case by name or alias, or a path to a TOML file."""
    text = str(name_or_path)
    path = Path(text)
    if text.endswith(".toml") or path.exists():
        if not path.is_file():
            raise CaseError(f"case file {text!r} does not exist")
        return path
    cases = shipped_cases()
    name = ALIASES.get(text, text)
    if name not in cases:
        raise unknown_name_error("case", text, [*cases, *ALIASES])
    return cases[name]


def load_case(name_or_path: str | os.PathLike) -> Case:
    """Read and validate a case (shipped name, alias such as ``W2``, or a TOML path)."""
    path = resolve_case_path(name_or_path)
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise CaseError(f"{path.name}: not valid TOML: {exc}") from exc
    return parse_case(data, path)


# --- edits by key path ---------------------------------------------------------------------

_STEP = re.compile(r"([A-Za-z_][A-Za-z0-9_]*)((?:\[-?\d+\])*)")
#: Keys of the case's tables, by table; None: free-form (any key).
_TABLE_KEYS: dict[str, tuple[str, ...] | None] = {
    "": TOP_KEYS, "robot": ROBOT_KEYS, "contacts": CONTACT_KEYS, "costs": COST_KEYS,
    "solver": SOLVER_KEYS, "sequence": SEQUENCE_KEYS, "expected": None, "robot.posture": None,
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
