"""Figures of a simulation, after thesis Figs. 6.1–6.4, and the top view with its CoPs.

- ``sim_joints``: every planned joint, planned (solid) against simulated (dotted), with the
  largest deviation of the joints the variant locked in the title (Figs. 6.1, 6.3);
- ``sim_base``: the floating base's x, y, z planned against simulated, and their errors in
  millimetres (Figs. 6.2, 6.4);
- ``sim_contact_forces``: each foot's normal force, planned against simulated;
- ``sim_top_view``: from above, the soles where they were loaded, the planned CoPs and the
  simulated ones per foot.

A fall is marked by a red vertical line; the end of the plan (start of the hold) by a grey
dashed one. The title says when the plan did not converge.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib.patches import Polygon

from rh5opt.analysis.stability import sole_corners
from rh5opt.plots.figure_io import new_figure, save_figure

_COLORS = ("tab:orange", "tab:green", "tab:purple", "tab:brown")
_COLUMNS = 4


def _title(result, what: str) -> str:
    s = result.summary
    title = f"{s['case']}: {what} ({s['engine']}, {s['controller']})"
    if not s.get("plan_converged", True):
        title += " - PLAN NOT CONVERGED"
    return title


def _marks(ax, result) -> None:
    s = result.summary
    ax.axvline(s["plan_duration_s"] + result.log.t[0], color="0.5", linestyle="--", linewidth=0.8)
    if s["fell"]:
        ax.axvline(s["fall_time_s"], color="tab:red", linewidth=1.0)


def joints_figure(result, model):
    log = result.log
    names = list(model.planned_joints)
    index = {str(n): i for i, n in enumerate(log.joint_names)}
    rows = math.ceil(len(names) / _COLUMNS)
    figure = new_figure(3.0 * _COLUMNS, 1.9 * rows + 0.8, constrained=False)
    axes = np.atleast_2d(figure.subplots(rows, _COLUMNS, sharex=True))
    for n, ax in enumerate(axes.flat):
        if n >= len(names):
            ax.set_visible(False)
            continue
        column = 7 + index[names[n]]
        ax.plot(log.t, log.q_ref[:, column], color="black", linewidth=1.2, label="planned")
        ax.plot(log.t, log.q[:, column], color="tab:blue", linestyle=":", linewidth=1.6, label="simulated")
        _marks(ax, result)
        ax.set_title(names[n], fontsize="small")
        ax.tick_params(labelsize="x-small")
        ax.grid(True, alpha=0.3)
    axes.flat[0].legend(fontsize="x-small")
    locked = [index[j] for j in model.locked_posture if j in index]
    extra = ""
    if locked:
        worst = float(np.abs(log.q[:, [7 + i for i in locked]] - log.q_ref[:, [7 + i for i in locked]]).max())
        extra = f"; locked joints within {worst * 1e3:.2f} mrad of their posture"
    figure.suptitle(_title(result, "joint positions (rad), planned vs simulated") + extra, fontsize="medium")
    figure.subplots_adjust(left=0.05, right=0.99, bottom=0.05, top=1 - 0.5 / (1.9 * rows + 0.8), hspace=0.45)
    return figure


def base_figure(result):
    log = result.log
    figure = new_figure(10.0, 7.0)
    axes = figure.subplots(3, 2, sharex=True)
    for axis, label in enumerate("xyz"):
        ax = axes[axis, 0]
        ax.plot(log.t, log.q_ref[:, axis], color="black", linewidth=1.2, label="planned")
        ax.plot(log.t, log.q[:, axis], color="tab:blue", linestyle=":", linewidth=1.6, label="simulated")
        ax.set_ylabel(f"base {label} (m)")
        err = axes[axis, 1]
        err.plot(log.t, 1e3 * (log.q[:, axis] - log.q_ref[:, axis]), color="tab:blue")
        err.set_ylabel(f"{label} error (mm)")
        for a in (ax, err):
            _marks(a, result)
            a.grid(True, alpha=0.3)
    axes[0, 0].legend(fontsize="small")
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    figure.suptitle(_title(result, "floating base, planned vs simulated"))
    return figure


def contact_force_figure(result):
    log = result.log
    figure = new_figure(10.0, 5.0)
    axes = figure.subplots(len(log.soles), 1, sharex=True, squeeze=False)[:, 0]
    steps = log.t[:-1]
    for i, (ax, sole) in enumerate(zip(axes, log.soles, strict=True)):
        ax.plot(steps, log.foot_wrench_ref[:, i, 2], color="black", linewidth=1.2, label="planned")
        ax.plot(steps, log.foot_wrench[:, i, 2], color=_COLORS[i % 2], linewidth=0.9, label="simulated")
        _marks(ax, result)
        ax.set_ylabel(f"{sole}\nnormal force (N)", fontsize="small")
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize="small")
    axes[-1].set_xlabel("time (s)")
    figure.suptitle(_title(result, "sole normal forces"))
    return figure


def top_view_figure(result, model):
    log = result.log
    figure = new_figure(9.0, 6.5)
    ax = figure.subplots()
    loaded = log.foot_wrench[:, :, 2] > 20.0
    for i, sole in enumerate(log.soles):
        color = _COLORS[i % len(_COLORS)]
        samples = np.flatnonzero(loaded[:, i])[::250] if model.foot_size is not None else []
        for k in samples:  # a sole's rectangle where it was loaded (point contacts: none)
            yaw = log.sole_yaw[k + 1, i]
            rotation = np.array([[math.cos(yaw), -math.sin(yaw), 0], [math.sin(yaw), math.cos(yaw), 0], [0, 0, 1]])
            corners = sole_corners(log.sole_position[k + 1, i], rotation, model.foot_size)
            ax.add_patch(Polygon(corners, closed=True, fill=False, edgecolor=color, alpha=0.35, linewidth=0.8))
        ax.plot(log.cop_ref_world[:, i, 0], log.cop_ref_world[:, i, 1], "x", color="black", markersize=2,
                alpha=0.5, label="planned CoP" if i == 0 else None)
        ax.plot(log.cop_world[:, i, 0], log.cop_world[:, i, 1], ".", color=color, markersize=1.5,
                label=f"simulated CoP, {sole}")
    ax.plot(log.q[:, 0], log.q[:, 1], color="tab:blue", linewidth=1.0, label="base (simulated)")
    ax.plot(log.q_ref[:, 0], log.q_ref[:, 1], color="black", linewidth=0.8, linestyle="--", label="base (planned)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize="small", loc="best", markerscale=4)
    outside = result.summary["max_cop_outside_m"]
    figure.suptitle(_title(result, f"top view, largest simulated CoP excursion {outside * 1e3:.2f} mm"))
    return figure


def write_sim_figures(result, model, out_dir: Path) -> list[Path]:
    """Write the figures of the module docstring (PNG and PDF) into ``out_dir``."""
    files: list[Path] = []
    for name, figure in (("sim_joints", joints_figure(result, model)), ("sim_base", base_figure(result)),
                         ("sim_contact_forces", contact_force_figure(result)),
                         ("sim_top_view", top_view_figure(result, model))):
        files += save_figure(figure, out_dir, name)
    return files
