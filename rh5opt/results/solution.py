"""The result of one solve: a trajectory on the knots of a problem, and how it was reached.

A :class:`Solution` is what the solvers hand to everything downstream (analysis, figures,
the 1 kHz trajectory file) and what ``rh5opt solve`` stores as ``solution.npz``. It holds
plain arrays only, so that it can be saved, reloaded and analysed without the problem that
produced it; the robot is rebuilt from ``robot_spec`` when needed.

Knot conventions (Crocoddyl-compatible, see specs/thesis-cases.md):

- knot ``k`` has state ``xs[k]`` at time ``times[k]``; knots ``0..N-1`` carry the control
  ``us[k]``, which acts over ``[times[k], times[k+1])``; knot ``N`` is the last one;
- an *impulse* knot has duration 0: ``times[k+1] == times[k]``, ``xs[k]`` is the state
  just before the impact and ``xs[k+1]`` the one just after (same q, new v); its control
  row is NaN and its wrench rows are impulses (N·s), not forces (N);
- ``wrenches[k, i]`` is the contact wrench of sole ``i`` (linear part then angular part)
  at the sole frame's origin in LOCAL_WORLD_ALIGNED axes, NaN when sole ``i`` is not in
  contact at knot ``k``. A *terminal* knot may hold NaN for a sole in contact when the
  solver does not compute forces there;
- optional per-knot *targets*, the references the knot's costs pulled towards (world
  frame, m): ``com_targets[k]`` the CoM target, ``sole_targets[k, i]`` the position target
  of sole ``i`` (its tracking reference in a swing or flight phase, its landing point at an
  impulse knot); NaN where knot ``k`` has no such target. ``knot_phases[k]`` names the
  phase knot ``k`` belongs to ("double support", "right step", ...). Files written before
  these fields existed load with them set to ``None`` (unknown).
"""

from __future__ import annotations

import json
import os
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rh5opt.util.errors import unknown_name_error
from rh5opt.util.atomic import atomic_output

#: The kinds a knot can have. "contact": running knot with at least one sole in contact;
#: "flight": running knot without contact; "impulse": zero-duration impact knot;
#: "terminal": a knot evaluated on the state alone (the last of a problem).
KNOT_KINDS = ("contact", "flight", "impulse", "terminal")

#: Kinds after which the next knot may share the same time: an impulse has no duration,
#: and a terminal knot followed by more knots is the junction of problems solved in
#: sequence (thesis Eq. 5.1), where the next problem starts at the same instant.
ZERO_DURATION_KINDS = ("impulse", "terminal")

_FORMAT = "rh5opt.solution"
_VERSION = 1
_ARRAY_FIELDS = ("times", "xs", "us", "contacts", "wrenches")
_TEXT_FIELDS = ("case", "status")
_JSON_FIELDS = ("robot_spec", "knot_kinds", "info")
_SCALAR_FIELDS = ("converged", "cost", "iterations")
_ALL_FIELDS = ("format", "version", *_TEXT_FIELDS, *_JSON_FIELDS, *_ARRAY_FIELDS, *_SCALAR_FIELDS)
#: Fields added after version 1 first shipped: written when set, optional on reading.
_OPTIONAL_ARRAY_FIELDS = ("com_targets", "sole_targets")
_OPTIONAL_JSON_FIELDS = ("knot_phases",)


@dataclass
class Solution:
    """A solved trajectory on N+1 knots (see the module docstring for the conventions).

    Shapes: ``times (N+1,)``, ``xs (N+1, nx)`` with x = (q, v) in Pinocchio's convention,
    ``us (N, nu)`` actuated-joint torques (finite on contact and flight knots, NaN allowed
    on impulse and terminal knots), ``knot_kinds`` N+1 names from
    :data:`KNOT_KINDS`, ``contacts (N+1, n_soles)`` booleans in the order of the robot's
    soles, ``wrenches (N+1, n_soles, 6)``. ``robot_spec`` holds the keyword arguments of
    ``rh5opt.robot.load_robot`` that rebuild the robot. ``info`` is free, JSON-able data
    (numpy arrays in it are stored as lists). Optional (``None``: not recorded):
    ``com_targets (N+1, 3)``, ``sole_targets (N+1, n_soles, 3)`` (NaN where a knot has no
    target) and ``knot_phases`` (N+1 phase names).
    """

    case: str
    robot_spec: dict[str, Any]
    times: np.ndarray
    xs: np.ndarray
    us: np.ndarray
    knot_kinds: list[str]
    contacts: np.ndarray
    wrenches: np.ndarray
    status: str = ""
    converged: bool = False
    cost: float = float("nan")
    iterations: int = 0
    info: dict[str, Any] = field(default_factory=dict)
    com_targets: np.ndarray | None = None
    sole_targets: np.ndarray | None = None
    knot_phases: list[str] | None = None

    def __post_init__(self) -> None:
        self.times = np.array(self.times, dtype=float)
        self.xs = np.array(self.xs, dtype=float)
        self.us = np.array(self.us, dtype=float)
        self.contacts = np.array(self.contacts, dtype=bool)
        self.wrenches = np.array(self.wrenches, dtype=float)
        self.knot_kinds = [str(k) for k in self.knot_kinds]
        self.robot_spec = dict(self.robot_spec)
        self.info = dict(self.info)
        self.case = str(self.case)
        self.status = str(self.status)
        self.converged = bool(self.converged)
        self.cost = float(self.cost)
        self.iterations = int(self.iterations)
        if self.com_targets is not None:
            self.com_targets = np.array(self.com_targets, dtype=float)
        if self.sole_targets is not None:
            self.sole_targets = np.array(self.sole_targets, dtype=float)
        if self.knot_phases is not None:
            self.knot_phases = [str(p) for p in self.knot_phases]
        self._validate()

    # ------------------------------------------------------------------ derived sizes
    n_knots = property(lambda self: int(self.times.shape[0]), doc="Number of knots, N+1.")
    nx = property(lambda self: int(self.xs.shape[1]), doc="State size, nq + nv.")
    nu = property(lambda self: int(self.us.shape[1]), doc="Control size (the driven joints).")
    n_soles = property(lambda self: int(self.contacts.shape[1]), doc="Number of soles.")

    @property
    def dts(self) -> np.ndarray:
        """Durations of the N knot intervals (0 at impulse knots)."""
        return np.diff(self.times)

    @property
    def duration(self) -> float:
        """Time from the first to the last knot, s."""
        return float(self.times[-1] - self.times[0])

    def kind_mask(self, *kinds: str) -> np.ndarray:
        """Boolean mask (N+1,) of the knots whose kind is one of ``kinds``."""
        for kind in kinds:
            if kind not in KNOT_KINDS:
                raise unknown_name_error("knot kind", kind, KNOT_KINDS)
        return np.array([k in kinds for k in self.knot_kinds], dtype=bool)

    # ------------------------------------------------------------------ validation
    def _validate(self) -> None:
        n = self.times.shape[0] if self.times.ndim == 1 else -1
        if n < 2:
            raise ValueError(
                f"Solution.times must be a vector of at least 2 knot times, got shape {self.times.shape}"
            )
        _expect_shape("xs", self.xs, (n, None))
        _expect_shape("us", self.us, (n - 1, None))
        _expect_shape("contacts", self.contacts, (n, None))
        _expect_shape("wrenches", self.wrenches, (n, self.contacts.shape[1], 6))
        if len(self.knot_kinds) != n:
            raise ValueError(
                f"Solution.knot_kinds has {len(self.knot_kinds)} entries, expected {n} (one per knot)"
            )
        for k, kind in enumerate(self.knot_kinds):
            if kind not in KNOT_KINDS:
                raise unknown_name_error("knot kind", kind, KNOT_KINDS, context=f"knot {k}")
        if not np.all(np.isfinite(self.times)):
            raise ValueError("Solution.times contains non-finite values")
        if not np.all(np.isfinite(self.xs)):
            bad = int(np.argwhere(~np.isfinite(self.xs))[0, 0])
            raise ValueError(f"Solution.xs contains non-finite values (first at knot {bad})")
        dts = np.diff(self.times)
        if np.any(dts < 0):
            bad = int(np.argmax(dts < 0))
            raise ValueError(
                f"Solution.times must not decrease: times[{bad + 1}] = {self.times[bad + 1]} < "
                f"times[{bad}] = {self.times[bad]}"
            )
        for k, dt in enumerate(dts):
            kind = self.knot_kinds[k]
            if kind == "impulse" and dt != 0.0:
                raise ValueError(
                    f"impulse knot {k} must have duration 0, but times[{k + 1}] - times[{k}] = {dt}"
                )
            if dt == 0.0 and kind not in ZERO_DURATION_KINDS:
                raise ValueError(
                    f"knot {k} of kind {kind!r} has duration 0 (times[{k}] == times[{k + 1}]); only "
                    f"{' and '.join(ZERO_DURATION_KINDS)} knots may be followed by a knot at the same time"
                )
            if kind in ("contact", "flight") and not np.all(np.isfinite(self.us[k])):
                raise ValueError(f"Solution.us[{k}] of a {kind!r} knot contains non-finite values")
        if self.com_targets is not None:
            _expect_shape("com_targets", self.com_targets, (n, 3))
        if self.sole_targets is not None:
            _expect_shape("sole_targets", self.sole_targets, (n, self.contacts.shape[1], 3))
        if self.knot_phases is not None and len(self.knot_phases) != n:
            raise ValueError(
                f"Solution.knot_phases has {len(self.knot_phases)} entries, expected {n} (one per knot)"
            )
        for k, kind in enumerate(self.knot_kinds):
            in_contact = self.contacts[k]
            if kind == "flight" and in_contact.any():
                raise ValueError(
                    f"flight knot {k} has soles in contact: contacts[{k}] = {in_contact.tolist()}"
                )
            if kind in ("contact", "impulse") and not in_contact.any():
                raise ValueError(f"{kind} knot {k} has no sole in contact")
            if kind != "terminal":
                for i in np.flatnonzero(in_contact):
                    if not np.all(np.isfinite(self.wrenches[k, i])):
                        raise ValueError(
                            f"Solution.wrenches[{k}, {i}] is not finite although sole {i} is in contact "
                            f"at knot {k}"
                        )

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the solution to ``path`` (conventionally ``solution.npz``), atomically."""
        target = Path(path)
        payload: dict[str, np.ndarray] = {
            "format": np.array(_FORMAT),
            "version": np.array(_VERSION),
            "case": np.array(self.case),
            "status": np.array(self.status),
            "robot_spec": np.array(_to_json(self.robot_spec, "robot_spec")),
            "knot_kinds": np.array(_to_json(self.knot_kinds, "knot_kinds")),
            "info": np.array(_to_json(self.info, "info")),
            "times": self.times,
            "xs": self.xs,
            "us": self.us,
            "contacts": self.contacts,
            "wrenches": self.wrenches,
            "converged": np.array(self.converged),
            "cost": np.array(self.cost),
            "iterations": np.array(self.iterations),
        }
        for name in _OPTIONAL_ARRAY_FIELDS:
            if getattr(self, name) is not None:
                payload[name] = getattr(self, name)
        for name in _OPTIONAL_JSON_FIELDS:
            if getattr(self, name) is not None:
                payload[name] = np.array(_to_json(getattr(self, name), name))
        with atomic_output(target) as tmp:
            with open(tmp, "wb") as stream:
                np.savez(stream, **payload)
        return target

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Solution:
        """Read a solution written by :meth:`save`; ValueError if the file is not one."""
        source = Path(path)
        if not source.is_file():
            raise FileNotFoundError(f"no solution file at {source}")
        if not zipfile.is_zipfile(source):
            raise ValueError(f"{source} is not a readable solution file: it is not an .npz (zip) archive")
        try:
            with np.load(source, allow_pickle=False) as archive:
                stored = {name: archive[name] for name in archive.files}
        except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError) as err:
            raise ValueError(
                f"{source} is not a readable solution file (corrupt or not an .npz): {err}"
            ) from err
        missing = [name for name in _ALL_FIELDS if name not in stored]
        if missing:
            raise ValueError(
                f"{source} is not a complete solution file: missing field(s) {', '.join(missing)}"
            )
        if str(stored["format"]) != _FORMAT:
            raise ValueError(
                f"{source} is not a solution file: format {str(stored['format'])!r}, expected {_FORMAT!r}"
            )
        if int(stored["version"]) != _VERSION:
            raise ValueError(
                f"{source} has solution format version {int(stored['version'])}; "
                f"this rh5opt reads version {_VERSION}"
            )
        try:
            fields = {name: str(stored[name]) for name in _TEXT_FIELDS}
            for name in _JSON_FIELDS:
                try:
                    fields[name] = json.loads(str(stored[name]))
                except ValueError as err:
                    raise ValueError(f"field {name!r} is not valid JSON ({err})") from err
            fields.update({name: stored[name] for name in _ARRAY_FIELDS})
            fields["converged"] = bool(stored["converged"])
            fields["cost"] = float(stored["cost"])
            fields["iterations"] = int(stored["iterations"])
            fields.update({name: stored[name] for name in _OPTIONAL_ARRAY_FIELDS if name in stored})
            fields.update(
                {name: json.loads(str(stored[name])) for name in _OPTIONAL_JSON_FIELDS if name in stored}
            )
            return cls(**fields)
        except (ValueError, TypeError) as err:
            raise ValueError(f"{source} holds an invalid solution: {err}") from err


def _expect_shape(name: str, array: np.ndarray, shape: tuple[int | None, ...]) -> None:
    """Raise a ValueError unless ``array`` has ``shape`` (None matches any length)."""
    ok = array.ndim == len(shape) and all(
        s is None or s == a for s, a in zip(shape, array.shape, strict=True)
    )
    if not ok:
        wanted = "(" + ", ".join("any" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"Solution.{name} has shape {array.shape}, expected {wanted}")


def _json_default(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"{type(value).__name__} is not JSON-serializable")


def _to_json(value: Any, name: str) -> str:
    try:
        return json.dumps(value, default=_json_default, allow_nan=True)
    except (TypeError, ValueError) as err:
        raise ValueError(f"Solution.{name} cannot be stored: {err}") from err
