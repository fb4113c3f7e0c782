"""The comparison figure of two solved motions (``rh5opt compare DIR1 DIR2``).

Six panels, the first result solid, the second dashed, each over its own time: the CoM path
seen from above with both results' footprints, the CoM's lateral sway and height, the
soles' heights, the total normal contact force in body weights, and the largest joint
torque relative to its limit. The title names both and marks any that did not converge.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Polygon

from rh5opt.analysis import Analysis
from rh5opt.analysis.stability import sole_corners
from rh5opt.plots.figure_io import new_figure
from rh5opt.plots.phases import SOLE_COLORS, sole_label, status_suffix
from rh5opt.results.solution import Solution

_STYLES = ({"linestyle": "-", "linewidth": 1.5}, {"linestyle": (0, (5, 2)), "linewidth": 1.5})
_GRAVITY = 9.81


@dataclass(frozen=True)
class Compared:
    """One side of a comparison: a label, the solution and its analysis."""

    label: str
    solution: Solution
    analysis: Analysis


def _footprints(ax, side: Compared, style: dict) -> None:
    solution, kin = side.solution, side.analysis.kinematics
    size = side.analysis.stability.foot_size
    seen: list[np.ndarray] = []
    for k in range(solution.n_knots):
        for i in np.flatnonzero(solution.contacts[k]):
            p = kin.sole_positions[k, i]
            if any(np.linalg.norm(p[:2] - q[:2]) < 0.01 for q in seen):
                continue
            seen.append(p)
            ax.add_patch(Polygon(sole_corners(p, kin.sole_rotations[k, i], size), closed=True, fill=False,
                                 edgecolor=SOLE_COLORS[i % len(SOLE_COLORS)], linestyle=style["linestyle"],
                                 linewidth=1.0))


def _torque_ratio(side: Compared) -> tuple[np.ndarray, np.ndarray]:
    """Time and max_j |τ_j| / τ_max,j over the knots that carry torques."""
    solution = side.solution
    effort = np.asarray(side.analysis.joint_limits.effort, dtype=float)
    rows = np.isfinite(solution.us).all(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.abs(solution.us[rows]) / np.where(effort > 0, effort, np.inf)
    return solution.times[:-1][rows], ratio.max(axis=1)


def comparison_figure(sides: Sequence[Compared]) -> Figure:
    """The comparison figure of two (or more) results; see the module docstring."""
    figure = new_figure(13.0, 11.0)
    grid = figure.subplots(3, 2)
    top, sway, height = grid[0, 0], grid[0, 1], grid[1, 0]
    feet, force, torque = grid[1, 1], grid[2, 0], grid[2, 1]
    colors = ("black", "tab:blue", "tab:purple", "tab:brown")
    for n, side in enumerate(sides):
        style = _STYLES[n % len(_STYLES)]
        color = colors[n % len(colors)]
        solution, kin, stab = side.solution, side.analysis.kinematics, side.analysis.stability
        t = solution.times
        top.plot(stab.fcom[:, 0], stab.fcom[:, 1], color=color, **style)
        _footprints(top, side, style)
        sway.plot(t, kin.com[:, 1], color=color, **style)
        height.plot(t, kin.com[:, 2], color=color, **style)
        for i in range(len(kin.soles)):
            feet.plot(t, kin.sole_positions[:, i, 2], color=SOLE_COLORS[i % len(SOLE_COLORS)], **style)
        fz = np.where(solution.contacts, solution.wrenches[..., 2], 0.0)
        # impulse knots carry impulses (N·s), and a terminal knot may have no forces computed
        keep = ~solution.kind_mask("impulse") & np.isfinite(fz).all(axis=1)
        force.plot(t[keep], fz[keep].sum(axis=1) / (kin.mass * _GRAVITY), color=color, **style)
        tt, ratio = _torque_ratio(side)
        torque.step(tt, ratio, where="post", color=color, **style)
    top.set_aspect("equal", adjustable="datalim")
    top.set(xlabel="x (m)", ylabel="y (m)", title="CoM floor path and footprints (top view)")
    sway.set(xlabel="time (s)", ylabel="CoM y (m)", title="lateral sway")
    height.set(xlabel="time (s)", ylabel="CoM z (m)", title="CoM height")
    feet.set(xlabel="time (s)", ylabel="sole z (m)", title="sole heights")
    force.set(xlabel="time (s)", ylabel="Σ normal force / weight", title="total normal contact force")
    torque.axhline(1.0, color="tab:red", linestyle="--", linewidth=1.0)
    torque.set(xlabel="time (s)", ylabel="max |τ| / τ limit", title="largest joint torque, relative to its limit")
    for ax in grid.ravel():
        ax.grid(True, alpha=0.3)
    handles = [Line2D([], [], color=colors[n % len(colors)], **_STYLES[n % len(_STYLES)], label=side.label)
               for n, side in enumerate(sides)]
    soles = sides[0].analysis.kinematics.soles
    handles += [Line2D([], [], color=SOLE_COLORS[i % len(SOLE_COLORS)], label=f"{sole_label(soles, i)} sole")
                for i in range(len(soles))]
    figure.legend(handles=handles, loc="outside lower center", ncol=len(handles), fontsize="small")
    warned = any(not s.solution.converged for s in sides)
    title = " vs ".join(f"{s.label}{status_suffix(s.solution)}" for s in sides)
    figure.suptitle(f"compare: {title}", color="#c00000" if warned else "black")
    return figure
