"""Making and saving figures without touching matplotlib's global state.

Figures are built as :class:`matplotlib.figure.Figure` objects on an Agg canvas instead
of through pyplot, so that producing a report never switches the backend of the
process (a notebook keeps its inline backend) and never accumulates open figures.
Each figure is written as PNG (for viewing) and PDF (for print), atomically.
"""

from __future__ import annotations

import gc
import io
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from rh5opt.util.atomic import atomic_output
from rh5opt.util.fallbacks import FallbackWarning, warn_once
from rh5opt.plots.png import PngEncoding

#: Formats every figure is written in.
FORMATS = ("png", "pdf")
#: Resolution of the PNG files.
PNG_DPI = 150


class PlotFallbackWarning(FallbackWarning, UserWarning):
    """The plots take a slower path: a PNG written by savefig instead of rh5opt's encoder,
    or figures of a failed drawing process drawn again by the caller."""


class ReportFigure(Figure):
    """A :class:`~matplotlib.figure.Figure` that Jupyter shows inline by itself: a figure
    made without pyplot is not one that the inline backend displays (it shows
    ``<Figure size ...>``), so this one gives IPython its PNG (``_repr_png_``, at the
    screen resolution of matplotlib's ``figure.dpi``)."""

    def _repr_png_(self) -> bytes:
        buffer = io.BytesIO()
        self.savefig(buffer, format="png")
        return buffer.getvalue()


def new_figure(width: float, height: float, *, constrained: bool = True) -> Figure:
    """A figure (:class:`ReportFigure`) of ``width`` × ``height`` inches on an Agg canvas.

    ``constrained`` layout places labels automatically; figures with many panels set it
    off and place them by hand, since the automatic layout costs seconds per file there.
    """
    figure = ReportFigure(figsize=(width, height), layout="constrained" if constrained else None)
    FigureCanvasAgg(figure)
    return figure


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


def warm_backends() -> None:
    """Load, once per process, what the first PDF and PNG of a process load: the PDF
    backend and its font subsetting (fontTools), the default font's files and metrics.

    About 0.1 s (the first of a report's PDFs cost that much more than the others); called
    before the figures are split over two processes (:mod:`rh5opt.plots.split`), so that
    the caller pays it once instead of each process. It writes nothing and changes no
    setting: what is drawn after it is the same byte for byte.
    """
    global _WARM
    if _WARM:
        return
    figure = new_figure(1.0, 1.0, constrained=False)
    ax = figure.add_subplot()
    ax.plot([0.0, 1.0], [0.0, 1.0])
    ax.set_title("warm −0.5")
    figure.canvas.draw()
    figure.savefig(io.BytesIO(), format="pdf")
    _WARM = True


_WARM = False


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
    warn_once(f"plots-png:{reason}", f"rh5opt.plots: {reason}: its PNG is written by matplotlib's "
              "savefig, ~50 ms more per figure than rh5opt's encoder", PlotFallbackWarning,
              stacklevel=3)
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
