"""The one-call API: ``plan = rh5opt.solve("W2", {"phases[1].height": 0.08})``.

:func:`solve` takes a case (a shipped name such as ``"W2"``, a case-file path or a
:class:`~rh5opt.case.schema.Case`) and optional edits by key path (validated as a case file is:
an unknown key is a :class:`~rh5opt.case.schema.CaseError` listing the valid ones), solves it
and returns a :class:`Plan`. :func:`load` reads a result directory of ``rh5opt solve``
into the same object. A plan holds the low-level
:class:`~rh5opt.results.solution.Solution` and gives its content as named, shaped arrays:

- ``times (K,)`` s, ``q (K, nq)``, ``v (K, nv)`` (Pinocchio's convention: free-flyer base
  first, ``q`` with a unit quaternion x, y, z, w), ``tau (K-1, nu)`` N·m of the actuated
  joints ``joint_names`` (NaN on impulse and junction knots, which have no control);
- per foot (``"left"``, ``"right"``, the names of the case files, or a robot on point
  contacts' own contact names, e.g. ANYmal's ``LF_FOOT`` ...; ``soles`` maps them to the
  frames; ``feet`` lists them): ``contacts[foot] (K,)``, ``wrenches[foot] (K, 6)`` (force then torque
  at the sole frame, world-aligned axes; N and N·m, N·s on impulse knots; NaN when the
  foot is not in contact), ``forces[foot] (K, 3)``, ``cops[foot] (K, 3)`` (world frame,
  NaN when unloaded), ``sole_positions[foot] (K, 3)``;
- ``com (K, 3)`` the centre of mass reached, ``com_target (K, 3)`` and
  ``sole_targets[foot] (K, 3)`` the references the costs pulled towards (NaN where a knot
  has none), ``tracking_errors[name] (K, 3)`` = reached − target (``name`` "com" or a
  foot), and ``tracking`` (:class:`~rh5opt.analysis.tracking.TrackingReport`: largest
  and RMS errors, each swing's apex height and travel asked against reached);
- ``analysis`` (:class:`~rh5opt.analysis.Analysis`: balance, limits, tracking), and
  ``summary``, the content of ``summary.json``.

K is the number of knots (N + 1). Methods: :meth:`Plan.plot` (the report's figures),
:meth:`Plan.animate` (GIF/MP4 of the robot), :meth:`Plan.simulate` (MuJoCo/PyBullet),
:meth:`Plan.report` (every output of ``rh5opt solve`` into a folder). The lower-level API
(:func:`rh5opt.pipeline.solve_case`, :class:`~rh5opt.compiled.problem.CompiledProblem`,
:mod:`rh5opt.solvers`) stays as it is; this module only composes it.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from functools import cached_property
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from rh5opt.results.solution import Solution

if TYPE_CHECKING:  # imported when used: `import rh5opt` stays light
    from rh5opt.analysis import Analysis
    from rh5opt.analysis.tracking import TrackingReport
    from rh5opt.case.schema import Case
    from rh5opt.robot import Robot
    from rh5opt.sim import SimResult
    from rh5opt.case.size import SizeLimits
    from rh5opt.viz.animate import Animation

#: Foot names, in the order of the solution's sole columns.
FEET = ("left", "right")
#: Keys of a summary that describe its folder (written by :class:`~rh5opt.results.run_dir.RunDirectory`).
_FOLDER_KEYS = ("files", "previous_run", "previous_run_status", "started_at", "elapsed_s", "output_dir")


def _per_foot(array: np.ndarray, feet: tuple[str, ...] = FEET) -> dict[str, np.ndarray]:
    """Foot name -> ``array[:, i]`` (knots first, then the soles in the order of ``feet``)."""
    return {foot: array[:, i] for i, foot in enumerate(feet)}


class _FromSolution:
    """A read-only attribute of a plan that is its solution's attribute of the same name."""

    def __init__(self, doc: str):
        self.__doc__ = doc

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name

    def __get__(self, plan: Any, owner: type | None = None) -> Any:
        return self if plan is None else getattr(plan.solution, self.name)

    def __set__(self, plan: Any, value: Any) -> None:
        raise AttributeError(f"a plan's {self.name} is its solution's: it cannot be set")


class Plan:
    """A solved motion with its robot, as named, shaped arrays (see the module docstring).

    Built by :func:`solve` or :func:`load`; ``Plan(solution, robot, summary=..., case=...)``
    wraps any :class:`~rh5opt.results.solution.Solution`. The analysis is computed on first use.
    """

    def __init__(self, solution: Solution, robot: Robot, *, summary: dict | None = None, case: Case | None = None,
                 directory: str | os.PathLike[str] | None = None) -> None:
        from rh5opt.analysis import check_robot_matches, on_point_contacts

        check_robot_matches(solution, robot)
        #: the names of the solution's contact columns: the biped's FEET, or the contacts'
        self.feet = tuple(robot.contact_names) if on_point_contacts(robot) else FEET
        if solution.n_soles != len(self.feet):
            raise ValueError(f"a Plan needs a solution with {len(self.feet)} contacts ({', '.join(self.feet)}), not {solution.n_soles}")
        self.solution = solution
        self.robot = robot
        self.case = case
        self.directory = Path(directory) if directory is not None else None
        self._summary = dict(summary) if summary is not None else None

    # ------------------------------------------------------------------ outcome
    converged = _FromSolution("Whether the solve converged (bool).")
    status = _FromSolution("The solver's status, e.g. ``'converged'`` (str).")
    cost = _FromSolution("The total cost of the solution (float).")
    iterations = _FromSolution("How many (inner) iterations the solve took (int).")

    @cached_property
    def summary(self) -> dict[str, Any]:
        """``summary.json``: the solve's record (sizes, solver, times, ...) with the
        analysis's ``max_cop_outside_m``, ``classification``, ``verdict`` and ``tracking``."""
        from rh5opt.pipeline import analysis_fields

        base = self._summary if self._summary is not None else {
            "case": self.solution.case, "converged": self.converged, "status": self.status,
            "cost": self.cost, "iterations": self.iterations, "knots": self.solution.n_knots}
        return {**base, **analysis_fields(self.analysis)}

    @cached_property
    def analysis(self) -> Analysis:
        """:class:`~rh5opt.analysis.Analysis` of the plan (kinematics, balance, limits, tracking)."""
        from rh5opt.analysis import analyze

        return analyze(self.solution, self.robot)

    # ------------------------------------------------------------------ joint space
    @property
    def times(self) -> np.ndarray:
        """Knot times (K,), s; an impulse knot and the knot after it share a time."""
        return self.solution.times

    @property
    def x(self) -> np.ndarray:
        """States (K, nq + nv)."""
        return self.solution.xs

    @property
    def q(self) -> np.ndarray:
        """Configurations (K, nq): base position, base quaternion (x, y, z, w), joints."""
        return self.solution.xs[:, : self.robot.nq]

    @property
    def v(self) -> np.ndarray:
        """Velocities (K, nv): base linear and angular (local frame), joints."""
        return self.solution.xs[:, self.robot.nq :]

    @property
    def tau(self) -> np.ndarray:
        """Joint torques (K-1, nu) acting over ``[times[k], times[k+1])``; NaN rows on knots
        without a control (impulse knots, the junctions of a sequence)."""
        return self.solution.us

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Names of the actuated joints: the columns of ``tau`` and of ``q[:, 7:]``."""
        return tuple(self.robot.actuated_joints)

    @property
    def knot_kinds(self) -> list[str]:
        """Per knot: "contact", "flight", "impulse" or "terminal"."""
        return self.solution.knot_kinds

    @property
    def phases(self) -> list[str] | None:
        """Per knot, the name of its phase ("double support", "right step", ...)."""
        return self.solution.knot_phases

    # ------------------------------------------------------------------ contacts
    @property
    def soles(self) -> dict[str, str]:
        """Foot name → sole frame name."""
        from rh5opt.analysis import contact_frame_names

        return dict(zip(self.feet, contact_frame_names(self.robot), strict=True))

    @property
    def contacts(self) -> dict[str, np.ndarray]:
        """Foot → (K,) whether the foot is in contact at each knot."""
        return _per_foot(self.solution.contacts, self.feet)

    @property
    def wrenches(self) -> dict[str, np.ndarray]:
        """Foot → (K, 6) contact wrench (fx, fy, fz, τx, τy, τz) at the sole frame, world-aligned
        axes; N and N·m (N·s, N·m·s on impulse knots); NaN when not in contact."""
        return _per_foot(self.solution.wrenches, self.feet)

    @property
    def forces(self) -> dict[str, np.ndarray]:
        """Foot → (K, 3) contact force, the linear part of ``wrenches``."""
        return {foot: w[:, :3] for foot, w in self.wrenches.items()}

    @property
    def cops(self) -> dict[str, np.ndarray]:
        """Foot → (K, 3) centre of pressure in the world frame; NaN where the foot carries no load."""
        from rh5opt.analysis import force_points

        return _per_foot(force_points(self.solution, self.analysis), self.feet)

    # ------------------------------------------------------------------ task space
    @property
    def com(self) -> np.ndarray:
        """Centre of mass reached (K, 3), world frame."""
        return self.analysis.kinematics.com

    @property
    def sole_positions(self) -> dict[str, np.ndarray]:
        """Foot → (K, 3) position of its sole frame reached, world frame."""
        return _per_foot(self.analysis.kinematics.sole_positions, self.feet)

    @property
    def com_target(self) -> np.ndarray:
        """CoM target (K, 3) of each knot's costs; NaN where a knot has none (all NaN for a
        solution that did not record targets)."""
        targets = self.solution.com_targets
        return np.full((self.solution.n_knots, 3), np.nan) if targets is None else targets

    @property
    def sole_targets(self) -> dict[str, np.ndarray]:
        """Foot → (K, 3) sole position target (swing reference, landing point); NaN where none."""
        targets = self.solution.sole_targets
        if targets is None:
            targets = np.full((self.solution.n_knots, len(self.feet), 3), np.nan)
        return _per_foot(targets, self.feet)

    @property
    def tracking_errors(self) -> dict[str, np.ndarray]:
        """"com" and each foot → (K, 3) reached − target, m; NaN where a knot has no target."""
        errors = {"com": self.com - self.com_target}
        reached = self.sole_positions
        errors.update({foot: reached[foot] - target for foot, target in self.sole_targets.items()})
        return errors

    @property
    def tracking(self) -> TrackingReport | None:
        """:class:`~rh5opt.analysis.tracking.TrackingReport` (targets keyed by sole frame name)."""
        return self.analysis.tracking

    # ------------------------------------------------------------------ outputs
    def plot(self, *names: str):
        """The report's figures (matplotlib :class:`~matplotlib.figure.Figure` objects, no
        pyplot state): one figure for one name, else a dict name → figure (all of
        :data:`rh5opt.plots.FIGURE_NAMES` when none is given). An unknown name is a
        ValueError listing the valid ones."""
        from rh5opt.plots import FIGURE_NAMES, make_figures

        figures = make_figures(self.solution, self.robot.model, self.analysis, names or FIGURE_NAMES)
        return figures[names[0]] if len(names) == 1 else figures

    def animate(self, out: str | os.PathLike[str] = "motion.gif", **options: Any) -> Animation:
        """Write a GIF or MP4 of the robot moving through the plan (:func:`rh5opt.viz.animate`:
        ``fps``, ``camera``, ``overlays``, ``size``, ``with_sim``); returns the
        :class:`~rh5opt.viz.animate.Animation`, which a notebook shows inline."""
        from rh5opt.viz import animate

        source = self.directory if options.get("with_sim") and self.directory else self.solution
        return animate(source, out, robot=self.robot, **options)

    def simulate(self, engine: str = "mujoco", controller: str = "pd", **options: Any) -> SimResult:
        """Run the plan in a physics simulator (:func:`rh5opt.sim.simulate`: ``hold``,
        ``pushes``, ``out``, ``mu``, ...); returns the :class:`~rh5opt.sim.SimResult`
        (``.summary``, ``.log``, ``.fell``). Writes files only when ``out`` is given."""
        from rh5opt.sim import simulate

        return simulate(self.solution, engine=engine, controller=controller, **options)

    def report(self, directory: str | os.PathLike[str], *, figures: bool = True) -> Path:
        """Write what ``rh5opt solve`` writes into ``directory``: ``summary.json`` (with the
        tracking errors), ``solution.npz``, ``analysis.json``, the figures (unless
        ``figures`` is false) and the 1 kHz trajectory, each atomically; the outputs of an
        earlier run there move to ``previous_run/``. Returns the directory."""
        from rh5opt.report import write_outputs
        from rh5opt.results.run_dir import RunDirectory, check_output_dir
        from rh5opt.pipeline import OUTPUTS

        out = check_output_dir(directory)
        run = RunDirectory(out, "report", outputs=OUTPUTS)
        with run.start({"case": self.solution.case, "output_dir": str(out)}):
            run.record(self.solution.save(out / "solution.npz"))
            written = write_outputs(self.solution, self.robot, out, figures=figures)
            run.record(*(out / f for f in written["files"]))
            # what RunDirectory states afresh for this folder is not copied from an earlier one
            kept = {k: v for k, v in self.summary.items() if k not in _FOLDER_KEYS}
            run.finish({**kept, "output_dir": str(out)})
        self.directory = out
        return out

    def __repr__(self) -> str:
        state = "converged" if self.converged else f"NOT converged ({self.status})"
        return (f"<Plan {self.solution.case!r}: {state}, {self.iterations} iterations, cost {self.cost:.6g}, "
                f"{self.solution.n_knots} knots over {self.solution.duration:.2f} s>")


def solve(case: str | os.PathLike[str] | Case, overrides: Mapping[str, Any] | None = None, *,
          out: str | os.PathLike[str] | None = None, max_iter: int | None = None, solver: str = "fddp", hard_constraints: bool | None = None,
          threads: int = 1, verbose: bool = False, warm_start_fddp: bool = False,
          hessian: str = "gauss-newton", limits: SizeLimits | None = None) -> Plan:
    """Solve a case and return its :class:`Plan`.

    ``case``: a shipped case name or short name (``"walk-dynamic"``, ``"W2"``), a case-file
    path or a :class:`~rh5opt.case.schema.Case`. ``overrides``: edits by key path, e.g.
    ``{"phases[1].height": 0.08, "solver.max_iter": 100}``
    (:meth:`~rh5opt.case.schema.Case.with_overrides`; an unknown key is a
    :class:`~rh5opt.case.schema.CaseError` that lists the valid keys at that place). The other
    arguments are those of :func:`rh5opt.pipeline.solve_case` (``rh5opt solve``):
    ``max_iter`` (default the case's), ``solver`` ("fddp" or "ipopt"),
    ``hard_constraints`` (default the case's ``[solver] hard``), ``threads``, ``verbose``
    (the iteration log), ``warm_start_fddp`` and ``hessian`` (Ipopt), ``limits`` (a
    :class:`~rh5opt.case.size.SizeLimits`).

    Without ``out`` nothing is written (:meth:`Plan.report` writes later); with ``out`` the
    run writes every output of ``rh5opt solve`` there. A solve that does not converge still
    returns its plan (``plan.converged`` is False, ``plan.status`` says why); one that
    produced non-finite numbers raises RuntimeError. Bad input raises ValueError.
    """
    from rh5opt.case.schema import Case, load_case
    from rh5opt import pipeline as solving

    base = case if isinstance(case, Case) else load_case(case)
    if overrides is not None:
        if not isinstance(overrides, Mapping):
            raise TypeError(f"overrides must be a mapping of key paths to values, such as "
                            f"{{'phases[1].height': 0.08}}, not {type(overrides).__name__}")
        base = base.with_overrides(overrides)
    done = solving.run_case(base, out, max_iter=max_iter, threads=threads, verbose=verbose,
                            solver=solver, hard_constraints=hard_constraints,
                            warm_start_fddp=warm_start_fddp, hessian=hessian, limits=limits)
    summary = done.summary
    if out is not None:
        if not (Path(out) / "solution.npz").is_file() or "solution.npz" not in summary.get("files", []):
            reason = summary.get("message") or summary["status"]
            raise RuntimeError(f"{base.name}: no solution was written: {reason}")
        return load(out, case=base, summary=summary)
    if not done.finite:
        raise RuntimeError(f"{base.name}: the solver produced non-finite values ({summary['status']}); "
                           "there is no plan")
    return Plan(solving.to_solution(done.case, done.parts), done.robot, summary=summary,
                case=done.case)


def load(directory: str | os.PathLike[str], *, robot: Robot | None = None, case: Case | None = None,
         summary: dict | None = None) -> Plan:
    """The :class:`Plan` of a result directory (``solution.npz``, and ``summary.json`` when
    there); the robot is rebuilt from the solution's ``robot_spec`` unless given."""
    import json

    from rh5opt.report import load_result

    loaded = load_result(directory, robot)
    folder = loaded.directory
    if summary is None and folder is not None and (folder / "summary.json").is_file():
        try:
            summary = json.loads((folder / "summary.json").read_text(encoding="utf-8"))
        except ValueError as err:
            raise ValueError(f"{folder / 'summary.json'} is not valid JSON: {err}") from err
    return Plan(loaded.solution, loaded.robot, summary=summary, case=case, directory=folder)
