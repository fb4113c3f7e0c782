"""Figures of a solved motion, one figure per file, each as PNG and PDF.

:func:`write_figures` draws them all from a solution and its analysis: task space,
joint positions, velocities, accelerations, torques (with limits), contact wrenches and
the stability top view. Every time series shades the contact phases and marks the
impacts; every title of a solve that did not converge says so (:mod:`rh5opt.plots.phases`).

The same seven figures are drawn for a robot on point contacts (an analysis whose
``stability`` is a :class:`~rh5opt.analysis.points.PointContactReport`): the task space and
the joint grids over all its contacts and joints, the contact forces alone (a point has no
moment), and :func:`~rh5opt.plots.topview.point_contact_top_view`.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from pathlib import Path

import pinocchio as pin
from matplotlib.figure import Figure

from rh5opt.analysis import Analysis, PointContactReport
from rh5opt.analysis.kinematics import split_states
from rh5opt.util.errors import unknown_name_error
from rh5opt.plots import figure_cache
from rh5opt.plots.figure_io import FORMATS, gc_paused, save_figure, warm_backends
from rh5opt.plots.joints import JointGrid, joint_series
from rh5opt.plots.split import draw_split
from rh5opt.plots.timeseries import contact_wrench_figure, task_space_figure
from rh5opt.plots.topview import point_contact_top_view, stability_top_view
from rh5opt.results.solution import Solution

#: The figures written by write_figures, in order (file names without extension).
FIGURE_NAMES = (
    "task_space",
    "joint_positions",
    "joint_velocities",
    "joint_accelerations",
    "joint_torques",
    "contact_wrenches",
    "stability_top_view",
)

#: The figures drawn by :class:`~rh5opt.plots.joints.JointGrid`, in the order of
#: :func:`~rh5opt.plots.joints.joint_series`.
JOINT_FIGURES = ("joint_positions", "joint_velocities", "joint_accelerations", "joint_torques")

__all__ = ["FIGURE_NAMES", "FORMATS", "iter_figures", "joint_grid", "make_figures", "write_figures"]


def iter_figures(
    solution: Solution,
    model: pin.Model,
    analysis: Analysis,
    names: Sequence[str] = FIGURE_NAMES,
    *,
    reuse: bool = False,
    grid: JointGrid | None = None,
) -> Iterator[tuple[str, Figure]]:
    """(name, figure) of the figures ``names`` (from :data:`FIGURE_NAMES`), in that order,
    each drawn when it is asked for; an unknown name is a ValueError listing the valid ones.

    With ``reuse`` the joint figures are one :class:`~rh5opt.plots.joints.JointGrid` showing
    each quantity in turn: a joint figure is then valid only until the next is yielded (as
    for saving them one by one). ``grid`` (implies ``reuse``) is that grid built already
    (:func:`joint_grid`), e.g. once before the figures are split over two processes.
    """
    for name in names:
        if name not in FIGURE_NAMES:
            raise unknown_name_error("figure", name, FIGURE_NAMES)
    wanted = set(names)
    soles = analysis.kinematics.soles
    if "task_space" in wanted:
        yield "task_space", task_space_figure(solution, analysis.kinematics, analysis.tracking)
    if wanted & set(JOINT_FIGURES):
        qs, vs = split_states(model, solution.xs)
        reuse = reuse or grid is not None
        for series in joint_series(solution, qs, vs, analysis.joint_limits):
            if series.name in wanted:
                if grid is None or not reuse:
                    grid = joint_grid(solution, analysis)
                yield series.name, grid.show(series)
    points = isinstance(analysis.stability, PointContactReport)
    if "contact_wrenches" in wanted:
        yield "contact_wrenches", contact_wrench_figure(
            solution, list(analysis.stability.contacts) if points else soles, torques=not points)
    if "stability_top_view" in wanted:
        view = point_contact_top_view if points else stability_top_view
        yield "stability_top_view", view(solution, analysis.kinematics, analysis.stability)


def joint_grid(solution: Solution, analysis: Analysis) -> JointGrid:
    """The panels of the joint figures of ``solution`` (one per joint of its analysis)."""
    return JointGrid(solution, analysis.joint_limits.names, analysis.kinematics.soles)


def make_figures(
    solution: Solution, model: pin.Model, analysis: Analysis, names: Sequence[str] = FIGURE_NAMES
) -> dict[str, Figure]:
    """The figures ``names`` (from :data:`FIGURE_NAMES`, in that order) as matplotlib
    figures on an Agg canvas (no pyplot state); an unknown name is a ValueError listing
    the valid ones."""
    return dict(iter_figures(solution, model, analysis, names))


def write_figures(
    solution: Solution, model: pin.Model, analysis: Analysis, out_dir: str | os.PathLike[str],
    *, processes: int | None = None, cache: bool = False,
) -> list[Path]:
    """Draw every figure of :data:`FIGURE_NAMES` into ``out_dir``; return the files written.

    The figures are drawn and saved one at a time, the joint figures in one reused grid,
    with the garbage collector paused (:func:`~rh5opt.plots.figure_io.gc_paused`), in two
    processes where a fork is safe (:mod:`rh5opt.plots.split`; ``processes=1``: in this one).
    What both processes need is done once before the fork: the joint grid is built (0.25 s
    on W2) and the backends are warmed (:func:`~rh5opt.plots.figure_io.warm_backends`: the
    PDF backend's font machinery, 0.1 s per process otherwise). The files are the same
    byte for byte as without (PDFs with ``SOURCE_DATE_EPOCH`` set, which fixes their date).
    With ``cache``, figures drawn before from the same solution, analysis
    and model by the same code and settings are copied instead
    (:mod:`rh5opt.plots.figure_cache`), and those drawn here are kept for that.
    """
    paths = [Path(out_dir) / f"{name}.{fmt}" for name in FIGURE_NAMES for fmt in FORMATS]
    key = figure_cache.figures_key(solution, model, analysis) if cache else None
    if key is not None and figure_cache.cached_figures(key, [p.name for p in paths], out_dir):
        return paths
    with gc_paused():
        warm_backends()
        grid = joint_grid(solution, analysis)

    def draw(names: Sequence[str]) -> None:
        with gc_paused():
            for name, figure in iter_figures(solution, model, analysis, names, grid=grid):
                save_figure(figure, out_dir, name)

    draw_split(FIGURE_NAMES, draw, processes=processes)
    if key is not None:
        figure_cache.store_figures(key, paths)
    return paths
