"""What every time-series figure shows behind its curves: the contact phases and the impacts.

- **Phases** are the runs of knots with the same soles in contact, shaded over their time
  span: double support grey, single support in the colour of the stance sole (the colours of
  :data:`SOLE_COLORS`, shared by all figures), flight light blue.
- **Impacts** (impulse knots) are dotted vertical lines, labelled with the soles that land
  ("touchdown FR") on the top panel of a figure.
- **Titles** name the case and, for a solve that did not converge, say so in red with the
  solver's status: such a motion must not be read as a result.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from matplotlib.axes import Axes
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.colors import to_rgba
from matplotlib.figure import Figure
from matplotlib.patches import Patch

from rh5opt.results.solution import Solution

#: One colour per sole (left, right, ...), shared by all figures and the animation.
SOLE_COLORS = ("tab:orange", "tab:green", "tab:purple", "tab:brown")
_DOUBLE = "0.88"
_FLIGHT = "#dbe9f6"
_SHADE_ALPHA = 0.45
_SINGLE_SUPPORT_ALPHA = 0.12
#: The ``gid`` of the collection shading the phases and of the impact lines in each panel.
PHASE_SHADING_GID = "phase shading"
IMPACT_LINES_GID = "impact lines"


@dataclass(frozen=True)
class PhaseSpan:
    """A run of knots with one contact set: ``[start, end]`` in s and the soles in contact."""

    start: float
    end: float
    stance: tuple[int, ...]
    n_soles: int

    @property
    def kind(self) -> str:
        if not self.stance:
            return "flight"
        if len(self.stance) == self.n_soles:
            return "double support" if self.n_soles == 2 else "all soles down"
        return "single support"


def sole_label(soles: Sequence[str], i: int) -> str:
    """A short name of sole ``i``: "left"/"right" for two soles, else the frame name."""
    return ("left", "right")[i] if len(soles) == 2 else soles[i]


def phase_spans(solution: Solution) -> list[PhaseSpan]:
    """The contact phases of a solution over time (impulse knots belong to no phase)."""
    spans: list[PhaseSpan] = []
    knots = [k for k in range(solution.n_knots) if solution.knot_kinds[k] != "impulse"]
    start = None
    current: tuple[int, ...] | None = None
    for k in knots:
        stance = tuple(int(i) for i in np.flatnonzero(solution.contacts[k]))
        if stance != current:
            if current is not None:
                spans.append(PhaseSpan(start, float(solution.times[k]), current, solution.n_soles))
            start, current = float(solution.times[k]), stance
    if current is not None:
        spans.append(PhaseSpan(start, float(solution.times[-1]), current, solution.n_soles))
    return [s for s in spans if s.end > s.start]


def _span_color(span: PhaseSpan) -> str:
    if span.kind == "flight":
        return _FLIGHT
    if span.kind == "single support":
        return SOLE_COLORS[span.stance[0] % len(SOLE_COLORS)]
    return _DOUBLE


def _span_alpha(span: PhaseSpan) -> float:
    return _SINGLE_SUPPORT_ALPHA if span.kind == "single support" else _SHADE_ALPHA


def impacts(solution: Solution, soles: Sequence[str]) -> list[tuple[float, str]]:
    """(time, label) of every impulse knot: "touchdown" and the soles that land."""
    out = []
    for k in np.flatnonzero(solution.kind_mask("impulse")):
        landing = [i for i in np.flatnonzero(solution.contacts[k])
                   if k == 0 or not solution.contacts[k - 1, i]] or list(np.flatnonzero(solution.contacts[k]))
        names = "+".join(sole_label(soles, int(i)) for i in landing)
        out.append((float(solution.times[k]), f"touchdown {names}"))
    return out


def time_limits(solution: Solution) -> tuple[float, float]:
    """The time axis of every time-series panel: the motion's span with 5 % margins."""
    t0, t1 = float(solution.times[0]), float(solution.times[-1])
    pad = 0.05 * (t1 - t0) if t1 > t0 else 0.5
    return t0 - pad, t1 + pad


def shade_phases(ax: Axes, solution: Solution, soles: Sequence[str], *, label_impacts: bool = False) -> None:
    """Shade the phases behind the curves of ``ax``, mark the impacts, and fix the time
    axis to :func:`time_limits`.

    The shading is one collection of spans and the impacts one collection of lines per
    axes (spanning the axes' height, outside the data limits): a patch and a line per span
    made a joint figure (15-32 panels) cost as much to build as to draw.
    """
    ax.set_xlim(*time_limits(solution))
    # Both collections span the axes' height (x in data, y in axes coordinates) and stay out
    # of the data limits.
    in_band = {"transform": ax.get_xaxis_transform()}
    spans = phase_spans(solution)
    if spans:
        shading = PolyCollection(
            [((s.start, 0.0), (s.start, 1.0), (s.end, 1.0), (s.end, 0.0)) for s in spans],
            facecolors=[to_rgba(_span_color(s), _span_alpha(s)) for s in spans],
            edgecolors="none", linewidths=0.0, zorder=0, gid=PHASE_SHADING_GID, **in_band)
        ax.add_collection(shading, autolim=False)
    marks = impacts(solution, soles)
    if marks:
        lines = LineCollection([((t, 0.0), (t, 1.0)) for t, _ in marks], colors="0.35",
                               linestyles=":", linewidths=0.9, zorder=1, gid=IMPACT_LINES_GID,
                               **in_band)
        ax.add_collection(lines, autolim=False)
    if label_impacts:
        for t, label in marks:
            ax.annotate(label, (t, 1.0), xycoords=("data", "axes fraction"), xytext=(2, -2),
                        textcoords="offset points", fontsize="x-small", color="0.25", va="top", rotation=90)


def phase_legend_handles(solution: Solution, soles: Sequence[str]) -> list[Patch]:
    """Legend patches of the phase kinds that occur (one entry per kind)."""
    handles, seen = [], set()
    for span in phase_spans(solution):
        if span.kind == "single support":
            key = f"{'+'.join(sole_label(soles, i) for i in span.stance)} stance"
            color, alpha = _span_color(span), 0.2
        else:
            key, color, alpha = span.kind, _span_color(span), _SHADE_ALPHA
        if key not in seen:
            seen.add(key)
            handles.append(Patch(facecolor=color, alpha=alpha, label=key))
    return handles


def status_suffix(solution: Solution) -> str:
    """" — NOT CONVERGED (status)" for a solve that did not converge, else ""."""
    return "" if solution.converged else f" — NOT CONVERGED ({solution.status or 'no status'})"


def set_title(figure: Figure, solution: Solution, what: str) -> None:
    """The figure's title: case, what it shows, and the non-convergence warning in red."""
    text = f"{solution.case}: {what}" if solution.case else what
    figure.suptitle(text + status_suffix(solution), color="black" if solution.converged else "#c00000")
