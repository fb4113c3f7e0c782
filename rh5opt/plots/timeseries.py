"""Figures over time: task space, contact wrenches (and the joint figures of :mod:`rh5opt.plots.joints`).

Every function returns one :class:`matplotlib.figure.Figure`. Behind the curves the contact
phases are shaded and the impacts marked (:mod:`rh5opt.plots.phases`); limits are dashed
red lines; a solve that did not converge says so in red in every title.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from rh5opt.analysis.kinematics import KnotKinematics
from rh5opt.analysis.tracking import TrackingReport
from rh5opt.plots.figure_io import new_figure
from rh5opt.plots.placement import place_ylabel, set_margins, skip_label_placement
from rh5opt.plots.joints import joint_accelerations, joint_figures, joint_grid_figure
from rh5opt.plots.phases import SOLE_COLORS, phase_legend_handles, set_title, shade_phases, sole_label
from rh5opt.results.solution import Solution

_TARGET_STYLE = {"linestyle": (0, (4, 2)), "linewidth": 1.0, "alpha": 0.9}

__all__ = [
    "SOLE_COLORS",
    "contact_wrench_figure",
    "joint_accelerations",
    "joint_figures",
    "joint_grid_figure",
    "task_space_figure",
]


def _sole_color(i: int) -> str:
    return SOLE_COLORS[i % len(SOLE_COLORS)]


def _pad_limits(ax, values: np.ndarray, minimum: float) -> None:
    """Scale the y axis to ``values`` (at least ``minimum`` tall), so small motions show."""
    finite = values[np.isfinite(values)]
    if finite.size == 0:
        return
    lo, hi = float(finite.min()), float(finite.max())
    span = max(hi - lo, minimum)
    mid = 0.5 * (lo + hi)
    ax.set_ylim(mid - 0.55 * span, mid + 0.55 * span)


def task_space_figure(
    solution: Solution, kinematics: KnotKinematics, tracking: TrackingReport | None = None
) -> Figure:
    """CoM and sole positions over time with their targets (dashed), in four panels each
    scaled to its own motion: x, y, sole heights, CoM height. Each swing's apex height is
    annotated, reached against asked."""
    figure = new_figure(9.5, 10.0, constrained=False)
    set_margins(figure, 4, 1, left=0.85, right=0.12, bottom=0.5, top=0.4, hgap=0.13)
    axes = figure.subplots(4, 1, sharex=True)
    t = solution.times
    soles = kinematics.soles
    com_target = solution.com_targets
    sole_target = solution.sole_targets
    panels = [
        (axes[0], 0, "x (m)", True, True),
        (axes[1], 1, "y (m)", True, True),
        (axes[2], 2, "sole height z (m)" if len(soles) == 2 else "contact height z (m)", False, True),
        (axes[3], 2, "CoM height z (m)", True, False),
    ]
    for ax, axis, label, show_com, show_soles in panels:
        shade_phases(ax, solution, soles, label_impacts=ax is axes[0])
        drawn = []
        if show_com:
            ax.plot(t, kinematics.com[:, axis], color="black", linewidth=1.6)
            drawn.append(kinematics.com[:, axis])
            if com_target is not None and np.isfinite(com_target[:, axis]).any():
                ax.plot(t, com_target[:, axis], color="black", **_TARGET_STYLE)
                drawn.append(com_target[:, axis])
        if show_soles:
            for i in range(len(soles)):
                ax.plot(t, kinematics.sole_positions[:, i, axis], color=_sole_color(i), linewidth=1.3)
                drawn.append(kinematics.sole_positions[:, i, axis])
                if sole_target is not None and np.isfinite(sole_target[:, i, axis]).any():
                    ax.plot(t, sole_target[:, i, axis], color=_sole_color(i), **_TARGET_STYLE)
                    drawn.append(sole_target[:, i, axis])
        _pad_limits(ax, np.concatenate(drawn), 0.01 if axis == 2 else 0.02)
        ax.set_ylabel(label)
        place_ylabel(ax)
        ax.grid(True, alpha=0.3)
    if tracking is not None:
        for swing in tracking.swings:
            i = soles.index(swing.sole) if swing.sole in soles else 0
            k = swing.first + int(np.argmax(kinematics.sole_positions[swing.first : swing.last + 1, i, 2]))
            axes[2].annotate(
                f"apex {swing.apex_reached_m * 1000:.0f} mm\n(asked {swing.apex_asked_m * 1000:.0f} mm)",
                (t[k], kinematics.sole_positions[k, i, 2]), textcoords="offset points", xytext=(0, 6),
                ha="center", va="bottom", fontsize="x-small", color=_sole_color(i),
            )
    handles = [Line2D([], [], color="black", linewidth=1.6, label="CoM")]
    handles += [Line2D([], [], color=_sole_color(i), linewidth=1.3, label=f"{sole_label(soles, i)} sole ({s})"
                       if len(soles) == 2 else s)
                for i, s in enumerate(soles)]
    if (com_target is not None and np.isfinite(com_target).any()) or (
        sole_target is not None and np.isfinite(sole_target).any()
    ):
        handles.append(Line2D([], [], color="0.3", label="target (dashed)", **_TARGET_STYLE))
    handles += phase_legend_handles(solution, soles)
    axes[0].legend(handles=handles, loc="upper left", fontsize="x-small", ncol=2, framealpha=0.85)
    axes[-1].set_xlabel("time (s)")
    for ax in axes[:-1]:
        skip_label_placement(ax.xaxis)
    set_title(figure, solution, "task space (world frame)")
    return figure


def contact_wrench_figure(solution: Solution, soles: Sequence[str], torques: bool = True) -> Figure:
    """Contact forces and torques of each sole over time (impulse knots left out: N·s);
    ``torques=False``: the forces alone (point contacts: one panel per contact)."""
    n = len(soles)
    rows = 2 if torques else 1
    figure = new_figure(5.0 * n, 6.5 if torques else 3.6, constrained=False)
    set_margins(figure, rows, n, left=0.75, right=0.12, bottom=0.5, top=0.55, hgap=0.13, wgap=0.8)
    axes = figure.subplots(rows, n, sharex=True, squeeze=False)
    forces = ~solution.kind_mask("impulse")
    t = solution.times[forces]
    for i, sole in enumerate(soles):
        wrench = solution.wrenches[forces, i]
        for c, label in enumerate(("$f_x$", "$f_y$", "$f_z$")):
            axes[0, i].plot(t, wrench[:, c], label=label, linewidth=1.2)
        if torques:
            for c, label in enumerate(("$\\tau_x$", "$\\tau_y$", "$\\tau_z$")):
                axes[1, i].plot(t, wrench[:, 3 + c], label=label, linewidth=1.2)
            axes[1, i].set_ylabel("torque (N·m)")
        axes[0, i].set_title(sole, y=1.0)
        axes[0, i].set_ylabel("force (N)")
        axes[rows - 1, i].set_xlabel("time (s)")
        if torques:
            skip_label_placement(axes[0, i].xaxis)
        for ax in axes[:, i]:
            shade_phases(ax, solution, soles, label_impacts=ax is axes[0, i])
            ax.grid(True, alpha=0.3)
        for ax in axes[:, i]:
            ax.legend(loc="upper right", fontsize="small")
    for ax in axes.ravel():
        place_ylabel(ax)
    set_title(figure, solution, "contact wrenches at the sole origins (world axes)" if torques
              else "contact forces at the contact points (world axes)")
    return figure
