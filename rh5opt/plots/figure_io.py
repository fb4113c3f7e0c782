"""Making and saving figures without touching matplotlib's global state.

Figures are built as :class:`matplotlib.figure.Figure` objects on an Agg canvas instead
of through pyplot, so that producing a report never switches the backend of the
process (a notebook keeps its inline backend) and never accumulates open figures.
Each figure is written as PNG (for viewing) and PDF (for print), atomically.
"""

from __future__ import annotations

import functools
import gc
import os
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.axes import Axes
from matplotlib.axis import Axis
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.font_manager import FontProperties
from matplotlib.textpath import text_to_path
from matplotlib.transforms import ScaledTranslation

from rh5opt.export.atomic import atomic_output
from rh5opt.plots.png import PngEncoding

#: Formats every figure is written in.
FORMATS = ("png", "pdf")
#: Resolution of the PNG files.
PNG_DPI = 150


def new_figure(width: float, height: float, *, constrained: bool = True) -> Figure:
    """A figure of ``width`` × ``height`` inches on an Agg canvas.

    ``constrained`` layout places labels automatically; figures with many panels set it
    off and place them by hand, since the automatic layout costs seconds per file there.
    """
    figure = Figure(figsize=(width, height), layout="constrained" if constrained else None)
    FigureCanvasAgg(figure)
    return figure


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


@contextmanager
def gc_paused() -> Iterator[None]:
    """Python's cyclic garbage collector off inside the block (as it was, after).

    Drawing figures allocates hundreds of thousands of small objects (artists,
    transforms, ticks), and each full collection walks all of them: about a tenth of the
    time of writing the report's figures. Their garbage is collected after the block.
    """
    enabled = gc.isenabled()
    gc.disable()
    try:
        yield
    finally:
        if enabled:
            gc.enable()


def agg_pixels(figure: Figure, dpi: float) -> np.ndarray:
    """The RGBA pixels ``(height, width, 4)`` of ``figure`` drawn by its Agg canvas at ``dpi``
    (what ``savefig(..., dpi=dpi)`` draws into a PNG)."""
    original = figure.dpi
    figure.dpi = dpi
    try:
        figure.canvas.draw()
        return np.asarray(figure.canvas.buffer_rgba())
    finally:
        figure.dpi = original


#: savefig settings under which savefig draws exactly what :func:`agg_pixels` draws.
_PLAIN_SAVEFIG = {"savefig.facecolor": "auto", "savefig.edgecolor": "auto", "savefig.transparent": False,
                  "savefig.bbox": None}
_warned: set[str] = set()


def _fast_png(figure: Figure) -> bool:
    """Whether the PNG of ``figure`` can be encoded from its Agg pixels; if not, say once
    that the PNGs go through savefig (Pillow's encoder: ~50 ms more per figure)."""
    if not isinstance(figure.canvas, FigureCanvasAgg):
        reason = "a figure not on an Agg canvas"
    else:
        changed = [key for key, value in _PLAIN_SAVEFIG.items() if matplotlib.rcParams[key] != value]
        if not changed:
            return True
        reason = f"the rcParams {', '.join(changed)} set"
    if reason not in _warned:
        _warned.add(reason)
        warnings.warn(f"rh5opt.plots: {reason}: its PNG is written by matplotlib's savefig, "
                      "~50 ms more per figure than rh5opt's encoder", stacklevel=3)
    return False


def save_figure(figure: Figure, out_dir: str | os.PathLike[str], name: str) -> list[Path]:
    """Write ``figure`` as ``out_dir/name.png`` and ``out_dir/name.pdf``; return the paths.

    The PNG is encoded by :mod:`rh5opt.plots.png` from the figure's Agg pixels, in a
    thread while the PDF is drawn (the Agg buffer stays untouched until it is joined); a
    figure on another canvas, or savefig rcParams that change the file, go through savefig.
    A figure with a layout engine is laid out once, at the PNG's resolution, for both files
    (savefig would lay it out, and draw it once more for that, per file); its engine is
    restored afterwards.
    """
    engine = figure.get_layout_engine()
    if engine is not None:
        dpi = figure.dpi
        figure.dpi = PNG_DPI
        try:
            engine.execute(figure)
        finally:
            figure.dpi = dpi
        figure.set_layout_engine(None)  # savefig draws once per file, at this layout
    pending: list[tuple[Path, PngEncoding]] = []
    try:
        paths = []
        for fmt in FORMATS:
            target = Path(out_dir) / f"{name}.{fmt}"
            if fmt == "png" and _fast_png(figure):
                pending.append((target, PngEncoding(agg_pixels(figure, PNG_DPI), PNG_DPI)))
            else:
                with atomic_output(target) as tmp:
                    figure.savefig(tmp, format=fmt, dpi=PNG_DPI)
            paths.append(target)
        for target, encoded in pending:
            with atomic_output(target) as tmp:
                tmp.write_bytes(encoded.result())
        return paths
    finally:
        for _, encoded in pending:
            encoded.join()  # no compressing thread outlives the call, even when drawing failed
        if engine is not None:
            figure.set_layout_engine(engine)
