"""Figures over time: task space, joint positions/velocities/accelerations, torques, wrenches.

Every function returns one :class:`matplotlib.figure.Figure`; impact times are marked by
thin vertical dotted lines, limits by dashed lines.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from rh5opt.analysis.kinematics import KnotKinematics
from rh5opt.analysis.limits import JointLimits
from rh5opt.plots.figure_io import new_figure
from rh5opt.solution import Solution

_JOINT_COLUMNS = 4
#: One colour per sole, shared with the CoP crosses of the top view.
SOLE_COLORS = ("tab:orange", "tab:green", "tab:purple", "tab:brown")
_LIMIT_STYLE = {"color": "tab:red", "linestyle": "--", "linewidth": 1.0}


def _mark_impacts(ax: Axes, solution: Solution) -> None:
    for t in solution.times[solution.kind_mask("impulse")]:
        ax.axvline(t, color="0.5", linestyle=":", linewidth=0.8)


def _title(figure: Figure, solution: Solution, what: str) -> None:
    figure.suptitle(f"{solution.case}: {what}" if solution.case else what)


def task_space_figure(solution: Solution, kinematics: KnotKinematics) -> Figure:
    """CoM and sole positions (x, y, z) over time."""
    figure = new_figure(9.0, 7.5)
    axes = figure.subplots(3, 1, sharex=True)
    for axis, (ax, label) in enumerate(zip(axes, "xyz", strict=True)):
        ax.plot(solution.times, kinematics.com[:, axis], label="CoM", color="black", linewidth=1.6)
        for i, sole in enumerate(kinematics.soles):
            color = SOLE_COLORS[i % len(SOLE_COLORS)]
            ax.plot(
                solution.times, kinematics.sole_positions[:, i, axis], label=sole, color=color, linewidth=1.2
            )
        _mark_impacts(ax, solution)
        ax.set_ylabel(f"{label} (m)")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="best", fontsize="small")
    axes[-1].set_xlabel("time (s)")
    _title(figure, solution, "task space (world frame)")
    return figure


def joint_grid_figure(
    solution: Solution,
    times: np.ndarray,
    values: np.ndarray,
    names: Sequence[str],
    *,
    what: str,
    unit: str,
    lower: np.ndarray | None = None,
    upper: np.ndarray | None = None,
    step: bool = False,
) -> Figure:
    """One small panel per joint with optional dashed limits (±inf limits are not drawn)."""
    count = len(names)
    rows = max(1, math.ceil(count / _JOINT_COLUMNS))
    columns = min(_JOINT_COLUMNS, max(1, count))
    width, height = 3.4 * columns, 2.1 * rows + 0.8
    figure = new_figure(width, height, constrained=False)
    figure.subplots_adjust(
        left=0.75 / width,
        right=1 - 0.15 / width,
        bottom=0.5 / height,
        top=1 - 0.6 / height,
        hspace=0.55,
        wspace=0.38,
    )
    axes = np.atleast_1d(figure.subplots(rows, columns, sharex=True, squeeze=False)).ravel()
    for j, name in enumerate(names):
        ax = axes[j]
        if step:
            ax.step(times, values[:, j], where="post", linewidth=1.2, color="tab:blue")
        else:
            ax.plot(times, values[:, j], linewidth=1.2, color="tab:blue")
        for bound in (lower, upper):
            if bound is not None and np.isfinite(bound[j]):
                ax.axhline(bound[j], **_LIMIT_STYLE)
        _mark_impacts(ax, solution)
        ax.set_title(name, fontsize="medium")
        ax.set_ylabel(unit, fontsize="small")
        ax.tick_params(labelsize="small")
        ax.grid(True, alpha=0.3)
    for ax in axes[count:]:
        ax.set_visible(False)
    for ax in axes[max(0, count - columns) : count]:
        ax.set_xlabel("time (s)", fontsize="small")
        ax.xaxis.set_tick_params(labelbottom=True)
    _title(figure, solution, what + (" (limits dashed)" if lower is not None or upper is not None else ""))
    return figure


def joint_accelerations(solution: Solution, vs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Finite differences (v_{k+1} − v_k)/dt_k at t_k, over the intervals with dt > 0.

    With the symplectic Euler step of the running knots this is exactly the acceleration
    each knot applied; impulse intervals (dt = 0) carry a velocity jump instead and are
    skipped.
    """
    dts = solution.dts
    keep = dts > 0.0
    accelerations = (vs[1:][keep] - vs[:-1][keep]) / dts[keep][:, None]
    return solution.times[:-1][keep], accelerations


def joint_figures(
    solution: Solution, qs: np.ndarray, vs: np.ndarray, limits: JointLimits
) -> dict[str, Figure]:
    """Joint positions, velocities, accelerations and torques of the actuated joints.

    ``qs (K, nq)`` and ``vs (K, nv)`` are the solution's configurations and velocities.
    """
    q = qs[:, limits.q_index]
    v = vs[:, limits.v_index]
    acc_t, acc = joint_accelerations(solution, vs)
    names = list(limits.names)
    torque_rows = np.isfinite(solution.us).all(axis=1)
    # u_k acts over [t_k, t_{k+1}): a post-step plot, closed by the final time.
    torque_t = np.append(solution.times[:-1][torque_rows], solution.times[-1])
    torques = np.vstack([solution.us[torque_rows], solution.us[torque_rows][-1:]])
    return {
        "joint_positions": joint_grid_figure(
            solution,
            solution.times,
            q,
            names,
            what="joint positions",
            unit="rad",
            lower=limits.lower_position,
            upper=limits.upper_position,
        ),
        "joint_velocities": joint_grid_figure(
            solution,
            solution.times,
            v,
            names,
            what="joint velocities",
            unit="rad/s",
            lower=-limits.velocity,
            upper=limits.velocity,
        ),
        "joint_accelerations": joint_grid_figure(
            solution,
            acc_t,
            acc[:, limits.v_index],
            names,
            what="joint accelerations",
            unit="rad/s²",
        ),
        "joint_torques": joint_grid_figure(
            solution,
            torque_t,
            torques,
            names,
            what="joint torques",
            unit="N·m",
            lower=-limits.effort,
            upper=limits.effort,
            step=True,
        ),
    }


def contact_wrench_figure(solution: Solution, soles: Sequence[str]) -> Figure:
    """Contact forces and torques of each sole over time (impulse knots left out: N·s)."""
    n = len(soles)
    figure = new_figure(5.0 * n, 6.5)
    axes = figure.subplots(2, n, sharex=True, squeeze=False)
    forces = ~solution.kind_mask("impulse")
    t = solution.times[forces]
    for i, sole in enumerate(soles):
        wrench = solution.wrenches[forces, i]
        for c, label in enumerate(("$f_x$", "$f_y$", "$f_z$")):
            axes[0, i].plot(t, wrench[:, c], label=label, linewidth=1.2)
        for c, label in enumerate(("$\\tau_x$", "$\\tau_y$", "$\\tau_z$")):
            axes[1, i].plot(t, wrench[:, 3 + c], label=label, linewidth=1.2)
        axes[0, i].set_title(sole)
        axes[0, i].set_ylabel("force (N)")
        axes[1, i].set_ylabel("torque (N·m)")
        axes[1, i].set_xlabel("time (s)")
        for ax in axes[:, i]:
            _mark_impacts(ax, solution)
            ax.grid(True, alpha=0.3)
            ax.legend(loc="best", fontsize="small")
    _title(figure, solution, "contact wrenches at the sole origins (world axes)")
    return figure
