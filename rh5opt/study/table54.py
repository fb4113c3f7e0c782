"""The capability study of the thesis (Table 5.4): which jumps RH5 can do within its limits.

Eleven rows, each a shipped jump case with its height h or length l changed
(``shared/specs/thesis-cases.md``, "Capability study"):

- vertical jumps (J1, ``jump-vertical``) of h = 1, 5, 10, 20, 30 cm: ``phases[1].height``;
  the flight keeps ``knots = "auto"``, so its length is the ballistic flight time of h;
- forward jumps (J2, ``jump-forward``) of l = 10 ... 50 cm at h = 10 cm:
  ``phases[1].length`` and the recovery's CoM target ``phases[3].com[0]`` (the initial CoM
  shifted by l, as the case states it for l = 30 cm);
- the obstacle jump (J3, ``jump-obstacles``): three jumps of l = 60 cm, h = 25 cm in
  sequence, without torque bounds.

Each row has three cells, position, torque and velocity limits, in the notation of
:mod:`rh5opt.analysis.limits`: "✓", "(✓)" (a torque at its limit for longer than 50 ms),
"✗ n" (n joints exceed the limit). :data:`THESIS` holds the thesis's cells.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from rh5opt.case.schema import load_case
from rh5opt.study.spec import Study, StudyPoint, check_solver

NAME = "table-5.4"
CATEGORIES = ("position", "torque", "velocity")
TITLES = {"position": "Position limits", "torque": "Torque limits", "velocity": "Velocity limits"}

VERTICAL = "Vertical jump (l = 0 cm)"
FORWARD = "Forward jump (h = 10 cm)"
OBSTACLE = "Obstacle jump (h = 25 cm)"
SECTIONS = (VERTICAL, FORWARD, OBSTACLE)


def _cells(position: str, torque: str, velocity: str) -> dict[str, str]:
    return {"position": position, "torque": torque, "velocity": velocity}


#: (section, case, h [m], l [m], the thesis's cells), in the thesis's row order.
ROWS: tuple[tuple[str, str, float, float, dict[str, str]], ...] = (
    (VERTICAL, "jump-vertical", 0.01, 0.0, _cells("✓", "✓", "✓")),
    (VERTICAL, "jump-vertical", 0.05, 0.0, _cells("✓", "✓", "✗ 3")),
    (VERTICAL, "jump-vertical", 0.10, 0.0, _cells("✓", "(✓)", "✗ 3")),
    (VERTICAL, "jump-vertical", 0.20, 0.0, _cells("✓", "(✓)", "✗ 5")),
    (VERTICAL, "jump-vertical", 0.30, 0.0, _cells("✓", "(✓)", "✗ 7")),
    (FORWARD, "jump-forward", 0.10, 0.10, _cells("✓", "(✓)", "✗ 7")),
    (FORWARD, "jump-forward", 0.10, 0.20, _cells("✓", "(✓)", "✗ 7")),
    (FORWARD, "jump-forward", 0.10, 0.30, _cells("✓", "(✓)", "✗ 7")),
    (FORWARD, "jump-forward", 0.10, 0.40, _cells("✓", "(✓)", "✗ 7")),
    (FORWARD, "jump-forward", 0.10, 0.50, _cells("✓", "(✓)", "✗ 7")),
    (OBSTACLE, "jump-obstacles", 0.25, 0.60, _cells("✓", "✗ 5", "✗ 7")),
)
#: The thesis's cells, by (section, h, l).
THESIS = {(section, h, l): cells for section, _, h, l, cells in ROWS}


def row_overrides(section: str, h: float, l: float) -> dict[str, Any]:
    """The key paths that make a row's jump from its shipped case. Every row is solved in
    the thesis's penalized formulation (``solver.hard = false``; the shipped cases default to
    hard constraints): its cells classify how far the barrier penalties let the joints pass
    their limits, which hard joint limits would rule out by construction."""
    edits: dict[str, Any] = {"phases[1].height": h, "phases[1].length": l, "solver.hard": False}
    if section != VERTICAL:
        edits["phases[3].com[0]"] = l   # the recovery CoM target: the initial CoM shifted by l
    return edits


def row_label(section: str, h: float, l: float) -> str:
    value = h if section == VERTICAL else l
    return f"{'h' if section == VERTICAL else 'l'} = {round(value * 100):g} cm"


def table_5_4(fixed: Mapping[str, Any] | None = None, *, solver: str = "fddp") -> Study:
    """The Table 5.4 study; ``fixed`` edits (key path → value) apply to every row on top;
    ``solver``: "fddp" (each case's box-FDDP) or "ipopt" (the multiple-shooting transcription
    of the same problem)."""
    check_solver(solver)
    fixed = dict(fixed or {})
    cases: dict[str, Any] = {}
    points = []
    for i, (section, name, h, l, cells) in enumerate(ROWS):
        if name not in cases:
            cases[name] = load_case(name)
        overrides = {**row_overrides(section, h, l), **fixed}
        case = cases[name].with_overrides(overrides)
        points.append(StudyPoint(i, case, {"h": h, "l": l}, overrides, row_label(section, h, l),
                                 section, dict(cells), solver))
    return Study(NAME, NAME, points, fixed=fixed, case_name="J1, J2, J3", solver=solver)


def cells_match(ours: Mapping[str, str] | None, thesis: Mapping[str, str]) -> dict[str, bool]:
    """Which of a row's three cells equal the thesis's."""
    return {c: bool(ours) and ours.get(c) == thesis[c] for c in CATEGORIES}
