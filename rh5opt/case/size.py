"""How big a case is before it is built, and refusing what cannot fit or would take hours.

:func:`estimate_case_size` reads a parsed :class:`~rh5opt.case.schema.Case` (its phases, without
building any knot) and the robot's dimensions, and estimates

* the **knots**: every phase's knot count (``"auto"`` flights included, impulses one
  each), times the ``[sequence] count`` of problems solved in a row;
* the **knot structures** (each one compiled library pair): one per distinct running
  phase shape (kind, swing foot, ``dt``, phase cost overrides) and impulse (feet, cost
  overrides), plus the terminal knot; a sequence reuses its structures;
* the **memory** of a solve: a per-knot part (derivative blocks, Riccati matrices and
  Python objects of one knot, ``PER_KNOT_BYTES`` × ``(2 nv + nu)²``) for every knot of
  every problem, a per-structure part (the symbolic functions, ``PER_INSTRUCTION_BYTES``
  per SX instruction) and the interpreter with its libraries (``BASE_BYTES``);
* the **compile work** on a cold cache: generating and compiling each structure's value
  and derivative functions, ``COMPILE_SECONDS_PER_INSTRUCTION`` per instruction plus
  ``COMPILE_SECONDS_PER_FUNCTION``, spread over the cores (a warm cache makes it ~0).

Instructions per structure are estimated from the robot's ``nv``, the structure's contact
dimensions and its number of cost terms::

    instructions ≈ nv² · (k_kind + 13 · contact_dims / 6 + 5 · cost_terms)
    k_kind = 92 (running), 55 (impulse), 15 (terminal)

Calibration (rh5opt 0.1, CasADi 3.8.2, gcc 12 ``-O1``, the 2-core development machine),
on the knot structures of every shipped case (nv 21 and 27; 23 structures): the
formula's instruction counts are within 10 % of ``n_instructions()`` of the value plus
derivative functions of the running knots (98 k–170 k), within 1 % for impulses
(58 k–103 k) and within a factor 2.5 for the small terminal knots (4 k–29 k, which weigh
little); it scales as nv² where the RNEA Jacobian grows as nv^1.6 (README table), so it
over-estimates a 38-dof robot by about a quarter. Since the derivative blocks use the
analytic RNEA derivatives (:mod:`rh5opt.symbolic.derivatives`), ``k_kind`` was refitted on
W2's and J2's structures: running knots (60 k–122 k) within 9 %, impulses (39 k and
75 k) within 13 %. Compile time: cold builds of the W2 and
J2 functions, one at a time on the shared machine (load 2–3), took 0.16–8.7 s for W2's
0.8 k–73 k instructions and 1.4–38 s for J2's 3 k–121 k (code generation, ``cc -O1`` and
loading): 0.1–0.35 ms per instruction; the guard takes the slow end, 0.25 ms per
instruction plus 0.5 s per function. Memory: peak RSS of ``rh5opt solve --max-iter 3
--no-outputs`` on the one-step walk of ``tests/data/walk-short.toml`` with its first
phase stretched to 4, 200 and 800 knots: 221, 273 and 464 MB for nv 21 (``fixed-arms``,
(2 nv + nu)² = 3249), 251 and 337 MB at 4 and 200 knots for nv 27 (``jump``, 5625): 80–100
bytes per knot and unit of (2 nv + nu)², taken as 120; the symbolic functions measured
about 110 bytes per instruction (RSS growth while generating W2's and J2's structures),
taken as 120; 0.25 GB for the interpreter and its libraries.

:func:`check_case_size` refuses a case whose estimate exceeds :class:`SizeLimits`
(``ValueError`` with the figures and the option that raises the limit). The defaults are
``DEFAULT_MEMORY_GB`` (or 80 % of the machine's memory, if smaller) and
``DEFAULT_COMPILE_MINUTES``; a case raises them in its ``[limits]`` table (``memory_gb``,
``compile_minutes``), the CLI with ``--max-memory-gb`` / ``--max-compile-minutes``, the
API with ``solve_case(..., limits=SizeLimits(...))``.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, fields
from typing import Any, Protocol

from rh5opt.phases import DEFAULT_TERMS, ballistic_flight_knots

class CaseDescription(Protocol):
    """What the estimate reads of a parsed case (:class:`rh5opt.case.schema.Case` is one): its
    name, phase tables, cost settings and problem count. A protocol, so that this module,
    which the case parser calls, does not import it back."""

    name: str
    phases: list
    costs: Any
    count: int

GB = 1e9

#: Default maximum of the memory estimate (GB); lowered to 80 % of physical memory.
DEFAULT_MEMORY_GB = 8.0
#: Default maximum of the cold-cache compile estimate (minutes of wall time).
DEFAULT_COMPILE_MINUTES = 60.0

#: Instruction model (see the module docstring): ``nv² · (k_kind + k_contact·dims/6 + k_term·terms)``.
INSTRUCTIONS_PER_NV2 = {"running": 92.0, "impulse": 55.0, "terminal": 15.0}
INSTRUCTIONS_PER_CONTACT = 13.0
INSTRUCTIONS_PER_TERM = 5.0

COMPILE_SECONDS_PER_INSTRUCTION = 2.5e-4
COMPILE_SECONDS_PER_FUNCTION = 0.5
PER_INSTRUCTION_BYTES = 120.0
PER_KNOT_BYTES = 120.0          # times (2 nv + nu)², see the calibration
BASE_BYTES = 0.25e9             # Python, NumPy, CasADi, Pinocchio, matplotlib

CONTACT_DIMS = 6                # 6D sole contacts


@dataclass(frozen=True)
class SizeLimits:
    """Maxima of the size estimate; ``None`` means the default (see the module docstring)."""

    memory_gb: float | None = None
    compile_minutes: float | None = None

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if value is None:
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value) or value <= 0:
                raise ValueError(f"size limit {f.name} must be a positive number, not {value!r}")

    def raised_by(self, other: SizeLimits | None) -> SizeLimits:
        """These limits with ``other``'s given values taking precedence."""
        if other is None:
            return self
        return SizeLimits(*(getattr(other, f.name) if getattr(other, f.name) is not None
                            else getattr(self, f.name) for f in fields(self)))

    @property
    def memory_bytes(self) -> float:
        if self.memory_gb is not None:
            return self.memory_gb * GB
        return min(DEFAULT_MEMORY_GB * GB, 0.8 * physical_memory())

    @property
    def compile_seconds(self) -> float:
        return 60.0 * (DEFAULT_COMPILE_MINUTES if self.compile_minutes is None
                       else self.compile_minutes)


def physical_memory() -> float:
    """Bytes of physical memory (inf where the platform does not say)."""
    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (ValueError, OSError, AttributeError):  # pragma: no cover - non-POSIX
        return math.inf


@dataclass(frozen=True)
class SizeEstimate:
    """What :func:`estimate_case_size` found (see the module docstring for the model)."""

    knots: int                # all knots of all problems of the case
    knots_per_problem: int
    problems: int
    structures: int
    instructions: float       # estimated SX instructions of all structures
    memory_bytes: float
    compile_seconds: float    # wall time on a cold cache
    nv: int
    nu: int

    def to_dict(self) -> dict[str, Any]:
        return {"knots": self.knots, "knots_per_problem": self.knots_per_problem,
                "problems": self.problems, "structures": self.structures,
                "instructions": int(self.instructions),
                "memory_gb": round(self.memory_bytes / GB, 3),
                "compile_minutes_cold": round(self.compile_seconds / 60.0, 2)}

    def describe(self) -> str:
        return (f"{self.knots:,} knots ({self.problems} problem(s) of {self.knots_per_problem:,}), "
                f"{self.structures} knot structures of about {self.instructions / 1e3:,.0f} k "
                f"instructions: about {self.memory_bytes / GB:,.2f} GB of memory and "
                f"{self.compile_seconds / 60:,.1f} min of compiling on a cold cache")


def _phase_knots(phase: dict) -> int:
    """Knots of one phase as the builder will make them (values were validated by the parser)."""
    kind = phase["kind"]
    if kind == "impulse":
        return 1
    knots = phase.get("knots", "auto" if kind == "flight" else 0)
    if knots == "auto":
        h, dt = phase.get("height"), phase.get("dt")
        if not (isinstance(h, (int, float)) and isinstance(dt, (int, float)) and h > 0 and dt > 0):
            return 0
        return ballistic_flight_knots(h, dt)
    return int(knots) if isinstance(knots, int) and not isinstance(knots, bool) and knots > 0 else 0


def _terms(case: CaseDescription, phase: dict) -> int:


    overrides = phase.get("costs") or {}
    weights = dict(case.costs.weights)
    count = 0
    kind = phase["kind"]
    for term in {*DEFAULT_TERMS[kind], *overrides}:
        w = overrides.get(term, weights.get(term))
        if isinstance(w, (int, float)) and w > 0:
            count += 1
    return count


def _contacts(phase: dict) -> int:
    kind = phase["kind"]
    if kind == "impulse" or kind == "general":
        feet = phase.get("feet", phase.get("contacts", []))
        return len(set(feet)) if isinstance(feet, list) else 0
    return {"double": 2, "step": 1, "flight": 0}[kind]


def _dt_key(phase: dict):
    """What a phase's time step adds to its structure's key: the step, or for a free one
    (``dt = { min, max }``, or ``same_dt_as``) its tied group: one structure per group."""
    dt = phase.get("dt")
    if isinstance(dt, dict) or "same_dt_as" in phase:
        return ("free", phase.get("same_dt_as", phase.get("name")))
    return dt


def structure_instructions(kind: str, nv: int, contacts: int, terms: int) -> float:
    """Estimated SX instructions of one structure's value plus derivative functions."""
    return nv * nv * (INSTRUCTIONS_PER_NV2[kind]
                      + INSTRUCTIONS_PER_CONTACT * contacts * CONTACT_DIMS / 6.0
                      + INSTRUCTIONS_PER_TERM * terms)


def estimate_case_size(case: CaseDescription, nv: int, nu: int) -> SizeEstimate:
    """Estimate knots, structures, memory and compile time of ``case`` for a robot of
    dimensions ``nv``, ``nu``, without building anything."""
    knots = 0
    shapes: dict[tuple, float] = {}
    last = None
    for phase in case.phases:
        knots += _phase_knots(phase)
        kind = phase["kind"]
        overrides = tuple(sorted((phase.get("costs") or {}).items(), key=str))
        if kind == "impulse":
            feet = phase.get("feet", phase.get("contacts", []))
            key = ("impulse", tuple(feet) if isinstance(feet, list) else (), overrides)
            struct_kind = "impulse"
        elif kind == "general":
            contacts, swing = phase.get("contacts", []), phase.get("swing") or {}
            key = (kind, tuple(contacts) if isinstance(contacts, list) else (),
                   tuple(sorted(swing)) if isinstance(swing, dict) else (), phase.get("dt"),
                   overrides)
            struct_kind = "running"
            last = phase
        else:
            key = (kind, phase.get("swing"), _dt_key(phase), overrides)
            struct_kind = "running"
            last = phase
        if key not in shapes:
            shapes[key] = structure_instructions(struct_kind, nv, _contacts(phase), _terms(case, phase))
    instructions = sum(shapes.values())
    n_structures = len(shapes)
    if last is not None:
        instructions += structure_instructions("terminal", nv, _contacts(last), _terms(case, last))
        n_structures += 1
    problems = int(case.count)
    total = knots * problems
    per_knot = PER_KNOT_BYTES * float(2 * nv + nu) ** 2
    memory = BASE_BYTES + PER_INSTRUCTION_BYTES * instructions + per_knot * total
    cores = max(1, min(os.cpu_count() or 1, 2 * n_structures))
    compile_s = (COMPILE_SECONDS_PER_INSTRUCTION * instructions
                 + COMPILE_SECONDS_PER_FUNCTION * 2 * n_structures) / cores
    return SizeEstimate(total, knots, problems, n_structures, instructions, memory, compile_s,
                        int(nv), int(nu))


def check_case_size(case: CaseDescription, robot, limits: SizeLimits | None = None) -> SizeEstimate:
    """The size estimate of ``case`` for ``robot``; ValueError if it exceeds ``limits``
    (default: the case's own ``[limits]``, whose unset values are the defaults)."""
    if limits is None:
        limits = getattr(case, "limits", None) or SizeLimits()
    estimate = estimate_case_size(case, robot.nv, robot.nu)
    problems = []
    if estimate.memory_bytes > limits.memory_bytes:
        problems.append(f"about {estimate.memory_bytes / GB:,.2f} GB of memory exceeds the "
                        f"maximum of {limits.memory_bytes / GB:,.2f} GB (raise it with "
                        "--max-memory-gb or [limits] memory_gb)")
    if estimate.compile_seconds > limits.compile_seconds:
        problems.append(f"about {estimate.compile_seconds / 60:,.1f} min of compiling on a cold "
                        f"cache exceeds the maximum of {limits.compile_seconds / 60:,.1f} min "
                        "(raise it with --max-compile-minutes or [limits] compile_minutes)")
    if problems:
        raise ValueError(f"case {case.name!r} is too large: {estimate.describe()}; "
                         + "; ".join(problems))
    return estimate
