"""A :class:`~rh5opt.problem.Problem` as data: its knot structures, which knot has which,
the knots' parameter rows, control sizes and bounds.

:func:`describe` computes it once, without building or compiling anything; every consumer
reads it from here: :class:`~rh5opt.compiled.problem.CompiledProblem` (which compiles the
structures it lists), the binding to the C runtime (:mod:`rh5opt.compiled.native`) and the
exported C program (:mod:`rh5opt.export.c_solver`). Knots share a structure when they hold
the same :class:`~rh5opt.knots.KnotModel` object; structures are listed in the order of
their first knot.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rh5opt.knots import KnotModel
from rh5opt.problem import Problem
from rh5opt.solvers.problem import bounded_knots


@dataclass
class ProblemDescription:
    """The data of a problem (see the module docstring).

    Attributes:
        T: running knots; knot ``T`` is the terminal one.
        nq, nv: configuration and velocity sizes; states are ``(q, v)``, ``nx = nq + nv``,
            tangents ``ndx = 2 nv``.
        x0: the initial state.
        structures: the distinct knot structures, in order of first use.
        knots_of: per structure, the indices of its knots (``0..T``).
        params: per structure, the parameter rows of its knots (``len(knots_of[i])`` rows).
        structure_of: per knot (``T + 1``), the index of its structure.
        nus: controls per running knot.
        u_lb, u_ub: control bounds per running knot (None where unbounded).
        bounded: per running knot, whether box-FDDP bounds it
            (:func:`rh5opt.solvers.problem.bounded_knots`, the one rule).
    """

    T: int
    nq: int
    nv: int
    x0: np.ndarray
    structures: list[KnotModel]
    knots_of: list[np.ndarray]
    params: list[np.ndarray]
    structure_of: np.ndarray
    nus: list[int]
    u_lb: list
    u_ub: list
    bounded: list[bool]

    @property
    def nx(self) -> int:
        return self.nq + self.nv

    @property
    def ndx(self) -> int:
        return 2 * self.nv

    def rows_by_knot(self) -> list[np.ndarray]:
        """Knot ``t``'s parameter row at ``[t]`` (``T + 1`` views of ``params``)."""
        rows: list = [None] * (self.T + 1)
        for ids, params in zip(self.knots_of, self.params):
            for t, row in zip(ids, params):
                rows[int(t)] = row
        return rows


def distinct_structures(problem: Problem) -> tuple[list[KnotModel], list[np.ndarray]]:
    """The problem's knot structures in order of first use, and the knots of each."""
    knots = problem.all_knots
    by_structure: dict[int, list[int]] = {}
    for i, k in enumerate(knots):
        by_structure.setdefault(id(k.structure), []).append(i)
    return ([knots[ids[0]].structure for ids in by_structure.values()],
            [np.array(ids) for ids in by_structure.values()])


def describe(problem: Problem) -> ProblemDescription:
    """The :class:`ProblemDescription` of ``problem``. Nothing is compiled; a structure's
    parameter layout is that of its compiled functions where they were loaded
    (:func:`rh5opt.knots.compiled.compile_structures`), else its symbolic functions are
    built for it."""
    knots = problem.all_knots
    structures, knots_of = distinct_structures(problem)
    params = [np.array([knots[i].parameter_vector() for i in ids]) for ids in knots_of]
    structure_of = np.zeros(len(knots), dtype=np.intc)
    for s, ids in enumerate(knots_of):
        structure_of[ids] = s
    u_lb, u_ub = problem.control_limits()
    robot = problem.robot
    return ProblemDescription(
        T=problem.T, nq=robot.nq, nv=robot.nv, x0=np.array(problem.x0, dtype=float),
        structures=structures, knots_of=knots_of, params=params, structure_of=structure_of,
        nus=[k.structure.nu for k in problem.knots], u_lb=list(u_lb), u_ub=list(u_ub),
        bounded=bounded_knots(u_lb, u_ub, problem.T))
