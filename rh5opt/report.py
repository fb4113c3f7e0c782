"""Everything rh5opt derives from a solved motion, written next to it.

:func:`write_outputs` turns a :class:`~rh5opt.results.solution.Solution` into

- ``analysis.json``: stability class, worst CoP margin per foot, ``max_cop_outside_m``,
  the limits row of thesis Table 5.4 and the per-joint details, and ``tracking``: the
  errors of the CoM and swing-foot targets and each swing's apex height and travel, asked
  against reached (:mod:`rh5opt.analysis.tracking`); for a robot on point contacts
  ``worst_cop_margin_per_foot_m`` and ``max_cop_outside_m`` are None (a point has no CoP)
  and ``point_contacts`` holds each contact's own verdict (holds, pulls, slips; its least
  and largest normal force, largest friction-cone row) and ``stability`` the support
  polygon of all contacts at the knot of the least FCoM margin
  (:class:`~rh5opt.analysis.points.PointContactReport`);
- ``figures/*.png|pdf``: the figures of :mod:`rh5opt.plots`;
- ``trajectory_1khz.csv`` and ``trajectory_1khz.npz``: the 1 kHz trajectory file.

:func:`report` does the same from a directory holding ``solution.npz`` (it is the
function behind ``rh5opt report DIR``): the robot is rebuilt from the solution's
``robot_spec``. :func:`load_result` is the one reader of a result (a folder, a solution
file or a :class:`~rh5opt.results.solution.Solution`) for every command that takes one
(``simulate``, ``mpc --plan``, ``animate``, ``view``, ``compare``, :func:`rh5opt.load`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any


from rh5opt.analysis import PointContactReport, analyze, check_robot_matches
from rh5opt.util.json_output import json_safe, write_folder_summary
from rh5opt.results.solution import Solution

SOLUTION_FILE = "solution.npz"
TRAJECTORY_FILE = "trajectory_1khz.npz"
ANALYSIS_FILE = "analysis.json"
FIGURES_DIR = "figures"


def write_outputs(
    solution: Solution, robot: Any, out_dir: str | os.PathLike[str], figures: bool = True,
    *, analysis: Any = None, figure_cache: bool = False,
) -> dict[str, Any]:
    """Analyse ``solution`` for ``robot`` and write all outputs into ``out_dir``.

    ``analysis``: :func:`rh5opt.analysis.analyze` of this solution and robot where the caller
    has it already (the pipeline does; 0.1-0.2 s for W2), else computed here. The 1 kHz
    file is written by a forked process while this one writes the figures
    (:func:`rh5opt.util.forked.run_beside`): each process imports only what its piece needs
    (scipy's interpolators 0.5 s, matplotlib 0.5-1 s), so a warm ``rh5opt solve`` whose
    figures come from the cache pays the larger of the two, not their sum. ``figure_cache``:
    figures drawn before from the same solution are copied (``rh5opt solve`` does;
    :mod:`rh5opt.plots.figure_cache`).
    Returns the content of ``analysis.json`` (with the list of files written).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    check_robot_matches(solution, robot)
    if analysis is None:
        analysis = analyze(solution, robot)
    stability = analysis.stability

    def trajectory() -> tuple[Path, Path]:
        from rh5opt.results.trajectory import export_trajectory  # scipy: only here

        return export_trajectory(solution, robot, out)

    if figures:
        from rh5opt.util.forked import run_beside

        drawn: list[Path] = []

        def draw() -> None:
            from rh5opt.plots import write_figures  # matplotlib only when figures are wanted

            drawn[:] = write_figures(solution, robot.model, analysis, out / FIGURES_DIR,
                                     cache=figure_cache)

        files = list(run_beside(
            trajectory, draw, what="rh5opt: the process writing the 1 kHz trajectory",
            redo="the caller wrote it after the figures (0.7 s longer on W2)"))
        files += drawn
    else:
        files = list(trajectory())

    points = isinstance(stability, PointContactReport)
    summary: dict[str, Any] = {
        "case": solution.case,
        "robot_spec": solution.robot_spec,
        "status": solution.status,
        "converged": solution.converged,
        "cost": solution.cost,
        "iterations": solution.iterations,
        "duration_s": solution.duration,
        "knots": solution.n_knots,
        "classification": stability.classification,
        "worst_cop_margin_per_foot_m": None if points else {
            foot: (extreme.margin_m if extreme else None)
            for foot, extreme in stability.worst_cop_per_foot.items()
        },
        "max_cop_outside_m": (stability.max_cop_outside_m
                              if not points or stability.min_cop_margin_m is not None else None),
        "limits_table": analysis.limits.table(),
        "stability": stability.to_dict(),
        **({"point_contacts": stability.to_dict()["per_contact"]} if points else {}),
        "limits": analysis.limits.to_dict(),
        "tracking": analysis.tracking.to_dict() if analysis.tracking is not None else None,
    }
    summary, _ = write_folder_summary(out, ANALYSIS_FILE, summary, files)
    return json_safe(summary)


def prepare_outputs() -> None:
    """Import what :func:`write_outputs` needs (matplotlib, its PDF backend's font
    machinery, scipy's interpolators of the 1 kHz file) and warm the figure backends
    (:func:`rh5opt.plots.figure_io.warm_backends`); writes nothing.

    ``rh5opt solve`` runs it while a first run's knot functions build in worker processes
    (:func:`rh5opt.knots.compiled.while_building`): about 1.4 s of CPU (0.64 s matplotlib and
    the plots, 0.30 s the backends, 0.46 s scipy) that otherwise lies between the solve and
    the first figure.
    """
    import rh5opt.plots  # noqa: F401  (matplotlib)
    import rh5opt.results.trajectory  # noqa: F401  (scipy's interpolators)
    from rh5opt.plots.figure_io import gc_paused, warm_backends

    with gc_paused():
        warm_backends()


def report(directory: str | os.PathLike[str], figures: bool = True) -> dict[str, Any]:
    """Rebuild every output of ``directory`` from its ``solution.npz``.

    The robot is loaded with ``rh5opt.robot.load_robot(name, **rest)`` from the
    solution's ``robot_spec`` = {"name": name, **rest}. Holds the folder's lock
    (:func:`rh5opt.results.run_dir.lock_folder`): refused (OutputDirBusy) while a run writes there.
    """
    folder = Path(directory)
    if not folder.is_dir():
        raise FileNotFoundError(f"no such directory: {folder}")
    source = folder / SOLUTION_FILE
    if not source.is_file():
        raise FileNotFoundError(f"{folder} holds no {SOLUTION_FILE}; run `rh5opt solve` first")
    from rh5opt.results.run_dir import lock_folder, unlock_folder

    lock = lock_folder(folder)  # not while a solve (or another report) writes there
    try:
        solution = Solution.load(source)
        robot = robot_of(solution)
        return write_outputs(solution, robot, folder, figures=figures)
    finally:
        unlock_folder(lock)


@dataclass(frozen=True)
class LoadedResult:
    """A solution, the folder it came from (None for an in-memory Solution), its robot
    (None unless asked for) and the folder's 1 kHz file (None where there is none)."""

    solution: Solution
    directory: Path | None
    robot: Any
    trajectory_file: Path | None


def load_result(source: Solution | str | os.PathLike[str], robot: Any = None, *,
                with_robot: bool = True) -> LoadedResult:
    """A Solution, a result folder holding ``solution.npz``, or a solution file.

    The robot is ``robot`` (checked against the solution) or, with ``with_robot``, rebuilt
    from the solution's ``robot_spec`` (URDF parsing: skip it where a robot is not needed).
    ValueError for a folder without a solution or a path that is neither.
    """
    if isinstance(source, Solution):
        solution, directory = source, None
    else:
        path = Path(source)
        if path.is_dir():
            directory, file = path, path / SOLUTION_FILE
            if not file.is_file():
                raise ValueError(f"{path} holds no {SOLUTION_FILE}; run `rh5opt solve` first")
        elif path.is_file():
            directory, file = path.parent, path
        else:
            raise ValueError(f"no result directory or solution file at {path}")
        solution = Solution.load(file)
    if robot is None and with_robot:
        robot = robot_of(solution)
    if robot is not None:
        check_robot_matches(solution, robot)
    trajectory = None if directory is None else directory / TRAJECTORY_FILE
    return LoadedResult(solution, directory, robot,
                        trajectory if trajectory is not None and trajectory.is_file() else None)


def robot_of(solution: Solution) -> Any:
    """The robot a solution was computed for, rebuilt from its ``robot_spec``."""
    from rh5opt.robot import load_robot  # heavy (URDF parsing); only needed here

    spec = dict(solution.robot_spec)
    if "name" not in spec:
        raise ValueError(f"the solution's robot_spec {spec} has no robot 'name'; cannot rebuild the robot")
    name = spec.pop("name")
    for key in ("soles", "foot_size"):
        if isinstance(spec.get(key), list):
            spec[key] = tuple(spec[key])
    return load_robot(name, **spec)


