"""Figures of a solved motion, one figure per file, each as PNG and PDF.

:func:`write_figures` draws them all from a solution and its analysis: task space,
joint positions, velocities, accelerations, torques (with limits), contact wrenches and
the stability top view. Every time series shades the contact phases and marks the
impacts; every title of a solve that did not converge says so (:mod:`rh5opt.plots.phases`).
"""

from __future__ import annotations

import os
from pathlib import Path

import pinocchio as pin

from rh5opt.analysis import Analysis
from rh5opt.analysis.kinematics import split_states
from rh5opt.plots.figure_io import FORMATS, save_figure
from rh5opt.plots.timeseries import contact_wrench_figure, joint_figures, task_space_figure
from rh5opt.plots.topview import stability_top_view
from rh5opt.solution import Solution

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

__all__ = ["FIGURE_NAMES", "FORMATS", "write_figures"]


def write_figures(
    solution: Solution, model: pin.Model, analysis: Analysis, out_dir: str | os.PathLike[str]
) -> list[Path]:
    """Draw every figure of :data:`FIGURE_NAMES` into ``out_dir``; return the files written."""
    qs, vs = split_states(model, solution.xs)
    soles = analysis.kinematics.soles
    figures = {"task_space": task_space_figure(solution, analysis.kinematics, analysis.tracking)}
    figures.update(joint_figures(solution, qs, vs, analysis.joint_limits, soles))
    figures["contact_wrenches"] = contact_wrench_figure(solution, analysis.kinematics.soles)
    figures["stability_top_view"] = stability_top_view(solution, analysis.kinematics, analysis.stability)
    paths: list[Path] = []
    for name in FIGURE_NAMES:
        paths += save_figure(figures[name], out_dir, name)
    return paths
