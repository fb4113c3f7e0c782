"""The joint figures: one small panel per actuated joint, for positions, velocities,
accelerations and torques, limits dashed red (±inf limits are not drawn), the contact
phases shaded behind (:mod:`rh5opt.plots.phases`).

The four figures have the same panels, so :class:`JointGrid` builds them once — axes,
titles, phase shading, time axes — and shows one quantity at a time
(:meth:`JointGrid.show`); a fresh grid per quantity draws the same pixels. Building the
panels and their ticks was half of the cost of a joint figure.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from matplotlib.artist import Artist
from matplotlib.figure import Figure

from rh5opt.analysis.limits import JointLimits
from rh5opt.plots.figure_io import new_figure
from rh5opt.plots.placement import place_ylabel, skip_label_placement
from rh5opt.plots.phases import set_title, shade_phases
from rh5opt.results.solution import Solution

_JOINT_COLUMNS = 4
_LIMIT_STYLE = {"color": "tab:red", "linestyle": "--", "linewidth": 1.0}
_CURVE_STYLE = {"linewidth": 1.2, "color": "tab:blue"}


@dataclass(frozen=True)
class JointSeries:
    """What one joint figure shows: ``values (T, n_joints)`` at ``times (T,)`` in ``unit``,
    with optional per-joint ``lower``/``upper`` limits; ``step`` draws a post-step curve."""

    name: str
    what: str
    unit: str
    times: np.ndarray
    values: np.ndarray
    lower: np.ndarray | None = None
    upper: np.ndarray | None = None
    step: bool = False


class JointGrid:
    """The panels of the joint figures, built once; :meth:`show` draws one quantity in them."""

    def __init__(self, solution: Solution, names: Sequence[str], soles: Sequence[str] = ()) -> None:
        self.solution = solution
        self.names = list(names)
        count = len(self.names)
        rows = max(1, math.ceil(count / _JOINT_COLUMNS))
        columns = min(_JOINT_COLUMNS, max(1, count))
        width, height = 3.4 * columns, 2.1 * rows + 0.8
        self.figure = new_figure(width, height, constrained=False)
        self.figure.subplots_adjust(
            left=0.75 / width,
            right=1 - 0.15 / width,
            bottom=0.5 / height,
            top=1 - 0.6 / height,
            hspace=0.55,
            wspace=0.38,
        )
        # One axes per joint, no empty ones; the time axes are not shared: shade_phases gives
        # each the same limits, and shared axes would re-scale all their siblings per artist.
        grid = self.figure.add_gridspec(rows, columns)
        self.axes = []
        for j, name in enumerate(self.names):
            ax = self.figure.add_subplot(grid[j // columns, j % columns])
            shade_phases(ax, solution, soles)
            # a fixed title position: the automatic one measures the tick labels at every draw
            ax.set_title(name, fontsize="medium", y=1.0)
            bottom = j >= count - columns  # no panel below: the time axis is labelled here
            ax.tick_params(labelsize="small", labelbottom=bottom)
            if bottom:
                ax.set_xlabel("time (s)", fontsize="small")
            else:
                skip_label_placement(ax.xaxis)
            ax.grid(True, alpha=0.3)
            self.axes.append(ax)
        self._shown: list[Artist] = []

    def show(self, series: JointSeries) -> Figure:
        """Draw ``series`` in the panels (replacing the quantity shown before); return the figure."""
        for artist in self._shown:
            artist.remove()
        self._shown = []
        for j, ax in enumerate(self.axes):
            ax.relim()
            if series.step:
                self._shown += ax.step(series.times, series.values[:, j], where="post", **_CURVE_STYLE)
            else:
                self._shown += ax.plot(series.times, series.values[:, j], **_CURVE_STYLE)
            for bound in (series.lower, series.upper):
                if bound is not None and np.isfinite(bound[j]):
                    self._shown.append(ax.axhline(bound[j], **_LIMIT_STYLE))
            ax.set_ylabel(series.unit, fontsize="small")
            place_ylabel(ax)
        limited = series.lower is not None or series.upper is not None
        set_title(self.figure, self.solution, series.what + (" (limits dashed)" if limited else ""))
        return self.figure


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
    soles: Sequence[str] = (),
) -> Figure:
    """One small panel per joint with optional dashed limits (±inf limits are not drawn)."""
    series = JointSeries(what, what, unit, times, values, lower, upper, step)
    return JointGrid(solution, names, soles).show(series)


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


def joint_series(solution: Solution, qs: np.ndarray, vs: np.ndarray, limits: JointLimits) -> list[JointSeries]:
    """Positions, velocities, accelerations and torques of the actuated joints, in that order.

    ``qs (K, nq)`` and ``vs (K, nv)`` are the solution's configurations and velocities.
    """
    acc_t, acc = joint_accelerations(solution, vs)
    torque_rows = np.isfinite(solution.us).all(axis=1)
    # u_k acts over [t_k, t_{k+1}): a post-step plot, closed by the final time.
    torque_t = np.append(solution.times[:-1][torque_rows], solution.times[-1])
    torques = np.vstack([solution.us[torque_rows], solution.us[torque_rows][-1:]])
    return [
        JointSeries("joint_positions", "joint positions", "rad", solution.times, qs[:, limits.q_index],
                    limits.lower_position, limits.upper_position),
        JointSeries("joint_velocities", "joint velocities", "rad/s", solution.times, vs[:, limits.v_index],
                    -limits.velocity, limits.velocity),
        JointSeries("joint_accelerations", "joint accelerations", "rad/s²", acc_t, acc[:, limits.v_index]),
        JointSeries("joint_torques", "joint torques", "N·m", torque_t, torques, -limits.effort, limits.effort,
                    step=True),
    ]


def joint_figures(
    solution: Solution, qs: np.ndarray, vs: np.ndarray, limits: JointLimits, soles: Sequence[str] = ()
) -> dict[str, Figure]:
    """The four joint figures of :func:`joint_series`, each its own figure, by name."""
    return {
        series.name: JointGrid(solution, limits.names, soles).show(series)
        for series in joint_series(solution, qs, vs, limits)
    }
