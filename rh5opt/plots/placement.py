"""Placing panels and axis labels at fixed spots instead of at every draw.

Matplotlib places an axis label, and constrained layout places panels, by measuring every
tick label at every draw, for the PNG and again for the PDF. The figures drawn in every
report use these instead: :func:`set_margins` (fixed margins and gaps in inches),
:func:`place_ylabel` (a y label measured once, where matplotlib would put it) and
:func:`skip_label_placement` (an empty label never measured).
"""

from __future__ import annotations

import functools

from matplotlib.axes import Axes
from matplotlib.axis import Axis
from matplotlib.figure import Figure
from matplotlib.font_manager import FontProperties
from matplotlib.textpath import text_to_path
from matplotlib.transforms import ScaledTranslation


def set_margins(
    figure: Figure,
    rows: int = 1,
    columns: int = 1,
    *,
    left: float,
    right: float,
    bottom: float,
    top: float,
    hgap: float = 0.0,
    wgap: float = 0.0,
) -> None:
    """Place a ``rows`` × ``columns`` grid of panels with fixed margins and gaps in inches.

    For the figures drawn in every report, in place of constrained layout, which measured
    every tick label twice per file: the margins leave room for tick labels of up to six
    characters and the axis labels beside them.
    """
    width, height = figure.get_size_inches()
    panel_w = (width - left - right - (columns - 1) * wgap) / columns
    panel_h = (height - bottom - top - (rows - 1) * hgap) / rows
    figure.subplots_adjust(
        left=left / width,
        right=1 - right / width,
        bottom=bottom / height,
        top=1 - top / height,
        wspace=wgap / panel_w,
        hspace=hgap / panel_h,
    )


@functools.lru_cache(maxsize=4096)
def _text_width(text: str, font: FontProperties) -> float:
    """The unhinted width in points of one line of plain ``text`` in ``font``."""
    return text_to_path.get_text_width_height_descent(text, font, ismath=False)[0]


def place_ylabel(ax: Axes) -> None:
    """Fix ``ax``'s y label where matplotlib puts it — ``labelpad`` left of the widest tick
    label (widths unhinted, as in the PDF) — for its current y limits: matplotlib measured
    every tick label and the spine for it at every draw, a tenth of drawing a joint figure.
    Call it once the limits are final; math-text tick labels keep the automatic placement."""
    axis = ax.yaxis
    low, high = sorted(ax.get_ylim())  # the autoscaled limits the ticks are drawn for
    locs = axis.get_majorticklocs()
    labels = axis.major.formatter.format_ticks(locs)  # as a draw formats them: all locations
    margin = 1e-10 * (high - low)
    shown = [text for loc, text in zip(locs, labels, strict=True) if low - margin <= loc <= high + margin]
    if any("$" in text for text in shown):
        return
    tick = axis.get_major_ticks()[0]
    font = tick.label1.get_fontproperties()
    widest = max((_text_width(text, font) for text in shown if text), default=0.0)
    offset = tick.get_tick_padding() + tick.get_pad() + widest + axis.labelpad  # points
    shift = ScaledTranslation(-offset / 72, 0.0, ax.get_figure(root=True).dpi_scale_trans)
    axis.set_label_coords(0.0, 0.5, transform=ax.transAxes + shift)


def skip_label_placement(axis: Axis) -> None:
    """Place ``axis``'s label, which must stay empty, at a fixed spot: matplotlib places an
    axis label at every draw by measuring the tick labels, even an empty one."""
    if axis.label.get_text():
        raise ValueError(f"the axis label {axis.label.get_text()!r} is not empty")
    axis.set_label_coords(0.5, 0.0)
