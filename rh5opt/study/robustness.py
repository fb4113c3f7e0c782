"""The robustness suite of the hard-constrained solve: a generated family of motions, each
solved with hard constraints by the DDP core (augmented Lagrangian over box-FDDP) and by
Ipopt, side by side (``rh5opt bench robustness``; issue 28).

A member is a case and a set of key-path edits (:meth:`rh5opt.case.schema.Case.with_overrides`,
checked as a case file is). The family (:func:`members`):

* turning walks (``walk-turn-left``/``walk-turn-right``) with several yaw sequences, both ways;
* W2 with step heights and lengths at and beyond its own (0.05 m, 0.40 m), and W2-half;
* J1 and J2 with other jump heights and lengths;
* balance and squats with shifted CoM targets;

and a *small* family (``small=True``) on the 10-dof tiny biped of ``tests/data`` (a straight
and a turning step), cheap enough for the test suite.

Per member, :func:`run_member` returns a :class:`MemberResult`: the DDP core's status, outer
and inner iterations, solve time (iterations only, as ``times_s.iterations`` of a solve) and
largest violation; Ipopt's status, time and cost; and the relative cost difference
``|J_ddp − J_ipopt| / |J_ipopt|``. A member *agrees* when Ipopt converged and so did the DDP
core, to Ipopt's cost within :data:`COST_RTOL` and every violation within the case's
``constraint_tolerance``. :func:`format_table` prints the rows.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

#: The relative cost difference a member may show against Ipopt (issue 28).
COST_RTOL = 1e-6

TINY_CASE = "tiny-biped.toml"


@dataclass(frozen=True)
class Member:
    """One motion of the family: ``case`` (a shipped name or a path) edited by ``overrides``."""

    name: str
    case: str
    overrides: Mapping[str, Any] = field(default_factory=dict)


@dataclass
class MemberResult:
    """One row of the table (module docstring); times in s, costs as the solvers report."""

    name: str
    ddp_status: str
    outer_iterations: int
    inner_iterations: int
    ddp_time_s: float
    ddp_cost: float
    max_violation: float
    ipopt_status: str
    ipopt_time_s: float
    ipopt_cost: float
    tolerance: float
    ddp_message: str = ""

    @property
    def cost_difference(self) -> float:
        """``|J_ddp − J_ipopt| / |J_ipopt|`` (NaN when either is not finite)."""
        if not (math.isfinite(self.ddp_cost) and math.isfinite(self.ipopt_cost)):
            return math.nan
        return abs(self.ddp_cost - self.ipopt_cost) / max(abs(self.ipopt_cost), 1e-300)

    @property
    def agrees(self) -> bool | None:
        """Whether the DDP core matched Ipopt (None where Ipopt did not converge)."""
        if self.ipopt_status != "converged":
            return None
        return (self.ddp_status == "converged" and self.cost_difference <= COST_RTOL
                and self.max_violation <= self.tolerance)


def _yaw_edits(yaws: Sequence[float]) -> dict[str, float]:
    """The ``yaw`` of the four step phases of a turning walk (phases 1, 4, 7, 10)."""
    return {f"phases[{1 + 3 * i}].yaw": float(y) for i, y in enumerate(yaws)}


def small_members(data_dir: str | Path) -> list[Member]:
    """Two members on the tiny biped (``data_dir`` holds ``tiny-biped.toml``): its straight
    step and the step turning by 0.3 rad, with room for the outer loop's inner iterations."""
    case = str(Path(data_dir) / TINY_CASE)
    budget = {"solver.max_iter": 300}
    return [Member("tiny-straight", case, budget),
            Member("tiny-turn-0.3", case, {**budget, "phases[1].yaw": 0.3})]


def members(*, small: bool = False, data_dir: str | Path | None = None) -> list[Member]:
    """The family of the module docstring (``small``: :func:`small_members`)."""
    if small:
        if data_dir is None:
            raise ValueError("the small family needs data_dir, the folder of tiny-biped.toml")
        return small_members(data_dir)
    out = [Member("turn-left", "walk-turn-left"), Member("turn-right", "walk-turn-right")]
    for label, yaws in (("0.1x4", (0.1, 0.1, 0.1, 0.1)), ("0.2-0.4", (0.2, 0.4, 0.4, 0.4)),
                        ("0.3x4", (0.3, 0.3, 0.3, 0.3))):
        out.append(Member(f"turn-left {label}", "walk-turn-left", _yaw_edits(yaws)))
        out.append(Member(f"turn-right {label}", "walk-turn-right",
                          _yaw_edits([-y for y in yaws])))
    for h in (0.05, 0.08, 0.10):
        out.append(Member(f"W2 height {h:.2f}", "W2", {"phases[1].height": h, "phases[4].height": h}))
    for length in (0.30, 0.50):
        out.append(Member(f"W2 length {length:.2f}", "W2",
                          {"phases[1].length": length, "phases[4].length": length}))
    out.append(Member("W2-half", "W2-half"))
    for h in (0.10, 0.15):
        out.append(Member(f"J1 height {h:.2f}", "J1", {"phases[1].height": h}))
    for length, h in ((0.30, 0.10), (0.40, 0.10), (0.30, 0.15)):
        out.append(Member(f"J2 length {length:.2f} height {h:.2f}", "J2",
                          {"phases[1].length": length, "phases[1].height": h}))
    out.append(Member("balance", "balance"))
    out.append(Member("balance end over left", "balance", {"phases[4].com": "left"}))
    out.append(Member("squats", "squats"))
    out.append(Member("squats shifted", "squats", {"phases[0].com": [0.03, 0.0, -0.12],
                                                   "phases[2].com": [0.0, 0.02, -0.18]}))
    return out


def run_member(member: Member, *, verbose: bool = False) -> MemberResult:
    """Solve ``member`` hard with the DDP core and with Ipopt (module docstring)."""
    from rh5opt.case.schema import load_case
    from rh5opt.pipeline import prepare_case, solve_problem, solve_problem_ipopt
    from rh5opt.transcription.ipopt import IPOPT_MAX_ITER

    case = load_case(member.case)
    if member.overrides:
        case = case.with_overrides(member.overrides)
    if case.count != 1:
        raise ValueError(f"member {member.name!r}: case {case.name!r} chains {case.count} "
                         "problems; the suite solves single problems")
    case, robot, problem, _, max_iter, _ = prepare_case(case, solver="fddp", hard_constraints=True)
    ddp = solve_problem(case, problem, max_iter=max_iter, verbose=verbose, hard=True)
    r = ddp.result
    ip = solve_problem_ipopt(case, case.build(robot, index=0), max_iter=IPOPT_MAX_ITER,
                             hard=True, verbose=verbose)
    return MemberResult(
        name=member.name, ddp_status=r.status, outer_iterations=len(r.outer),
        inner_iterations=int(r.iterations), ddp_time_s=float(ddp.times["iterations"]),
        ddp_cost=float(r.cost), max_violation=float(r.max_violation),
        ipopt_status=ip.result.status, ipopt_time_s=float(ip.times["iterations"]),
        ipopt_cost=float(ip.result.cost), tolerance=float(case.solver.constraint_tolerance),
        ddp_message="" if r.converged else r.message)


def format_table(rows: Sequence[MemberResult]) -> str:
    """The rows as a fixed-width text table, with a closing line counting agreements."""
    head = (f"{'member':<34} {'DDP status':<11} {'outer':>5} {'inner':>5} {'time s':>7} "
            f"{'violation':>9} {'Ipopt':<11} {'time s':>7} {'Ipopt cost':>13} {'cost diff':>9}  ok")
    lines = [head, "-" * len(head)]
    for r in rows:
        ok = {True: "yes", False: "NO", None: "-"}[r.agrees]
        lines.append(f"{r.name:<34} {r.ddp_status:<11} {r.outer_iterations:>5} "
                     f"{r.inner_iterations:>5} {r.ddp_time_s:>7.2f} {r.max_violation:>9.1e} "
                     f"{r.ipopt_status:<11} {r.ipopt_time_s:>7.2f} {r.ipopt_cost:>13.6f} "
                     f"{r.cost_difference:>9.1e}  {ok}")
    judged = [r for r in rows if r.agrees is not None]
    lines.append(f"{sum(bool(r.agrees) for r in judged)} of {len(judged)} members where Ipopt "
                 f"converged agree (DDP converged, cost within {COST_RTOL:g}, violations within "
                 f"tolerance); {len(rows) - len(judged)} where Ipopt did not")
    for r in rows:
        if r.ddp_message:
            lines.append(f"  {r.name}: DDP core: {r.ddp_message}")
    return "\n".join(lines)
