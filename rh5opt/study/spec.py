"""What a study solves: its points, each a case with some keys edited.

A :class:`StudyPoint` carries the complete edited case data (the TOML tables), so that a
worker anywhere — another process, another machine of a Dask cluster — rebuilds the same
problem from it alone. Its ``id`` is a digest of that data (and of the case file's location
when the robot is a URDF path relative to it): the same point has the same id in every run,
which is how a rerun recognizes finished points and how a changed case is solved afresh.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rh5opt.case.schema import Case, load_case, parse_case
from rh5opt.study.grid import Axis, check_axes, grid

#: Top-level case keys that describe a case but do not change its problem.
_DESCRIPTIVE_KEYS = ("name", "title", "description", "thesis", "expected")
#: Top-level case keys read only by the MPC (``rh5opt mpc``, ``export-c --mpc``): a study's
#: points are offline solves, which they never change, so neither ids nor signatures hold them.
_MPC_KEYS = ("mpc",)
#: Keys of phases that set knot references (parameters) or knot counts, never the code of a
#: knot structure: points that differ only in these share every compiled knot function.
_PARAMETER_KEYS = ("knots", "height", "length", "com", "name")


@dataclass(frozen=True)
class StudyPoint:
    """One point of a study: a case with ``overrides`` applied.

    ``params``: what varies across the study, by name (key paths for a grid; ``h``/``l`` in
    metres for Table 5.4); ``label``/``section``: where the point sits in the table;
    ``thesis``: the thesis's cells for this point, if any; ``solver``: as
    :func:`rh5opt.pipeline.solve_case` takes it ("fddp": the case's box-FDDP, or "ipopt").
    """

    index: int
    case: Case
    params: dict[str, Any]
    overrides: dict[str, Any]
    label: str
    section: str = ""
    thesis: dict[str, str] | None = None
    solver: str = "fddp"

    @property
    def data(self) -> dict:
        return self.case.data

    @property
    def source(self) -> str | None:
        return str(self.case.source) if self.case.source else None

    @property
    def id(self) -> str:
        return point_id(self.case, self.solver)

    def structure_signature(self) -> str:
        """Equal for points whose knot structures compile to the same code (see
        :data:`_PARAMETER_KEYS`); a heuristic that only decides which points the warm-up
        builds, never what is solved."""
        data = {k: v for k, v in self.data.items()
                if k not in (*_DESCRIPTIVE_KEYS, *_MPC_KEYS, "sequence", "solver")}
        data["phases"] = [{k: v for k, v in phase.items() if k not in _PARAMETER_KEYS}
                          for phase in data.get("phases", [])]
        return _digest({"data": data, "source": _source_part(self.case), "solver": self.solver})


def _digest(value: Any) -> str:
    text = json.dumps(value, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    return hashlib.sha256(text.encode()).hexdigest()


def _source_part(case: Case) -> str | None:
    """The case file's folder when the robot is a URDF path (resolved relative to it)."""
    name = case.data.get("robot", {}).get("name", "")
    if isinstance(name, str) and name.endswith(".urdf") and case.source is not None:
        return str(Path(case.source).resolve().parent)
    return None


def point_id(case: Case, solver: str = "fddp") -> str:
    """A stable identity of an edited case solved by ``solver``: 16 hex digits of a digest."""
    data = {k: v for k, v in case.data.items() if k not in _MPC_KEYS}
    key: dict[str, Any] = {"data": data, "source": _source_part(case)}
    if solver != "fddp":
        key["solver"] = solver
    return _digest(key)[:16]


@dataclass
class Study:
    """A named list of points, with how they were made (for the outputs' layout)."""

    name: str
    kind: str                       # "table-5.4" or "grid"
    points: list[StudyPoint]
    axes: list[Axis] = field(default_factory=list)
    fixed: dict[str, Any] = field(default_factory=dict)
    case_name: str = ""
    solver: str = "fddp"

    def __post_init__(self):
        ids = [p.id for p in self.points]
        if len(set(ids)) != len(ids):
            dup = next(i for i in ids if ids.count(i) > 1)
            labels = [p.label for p in self.points if p.id == dup]
            raise ValueError(f"study {self.name!r}: points {labels} are the same problem")

    def describe(self) -> dict:
        return {"name": self.name, "kind": self.kind, "case": self.case_name,
                "axes": [{"keys": list(a.keys), "values": list(a.values)} for a in self.axes],
                "fixed": dict(self.fixed), "solver": self.solver, "points": len(self.points)}


def _label(params: Mapping[str, Any]) -> str:
    return ", ".join(f"{k}={v}" for k, v in params.items()) or "as is"


def check_solver(solver: str) -> str:
    from rh5opt.util.errors import unknown_name_error
    from rh5opt.pipeline import SOLVERS

    if solver not in SOLVERS:
        raise unknown_name_error("solver", solver, SOLVERS)
    return solver


def grid_study(case: str | Case, axes: Sequence[Axis], fixed: Mapping[str, Any] | None = None,
               *, name: str | None = None, solver: str = "fddp") -> Study:
    """The study of ``case`` over the grid of ``axes``, with the ``fixed`` edits on every point.

    Every point is validated as a case file (an unknown key lists the valid ones) before
    the study starts.
    """
    check_solver(solver)
    base = case if isinstance(case, Case) else load_case(case)
    fixed = dict(fixed or {})
    check_axes(axes, fixed)
    base = base.with_overrides(fixed) if fixed else base
    points = []
    for i, values in enumerate(grid(axes)):
        edited = base.with_overrides(values)
        params = {axis.name: values[axis.keys[0]] for axis in axes}
        points.append(StudyPoint(i, edited, params, {**fixed, **values}, _label(params),
                                 solver=solver))
    return Study(name or f"{base.name}-grid", "grid", points, list(axes), fixed, base.name, solver)


def rebuild_case(data: dict, source: str | None) -> Case:
    """The case of a point from its data (what a worker does)."""
    return parse_case(data, Path(source) if source else None)
