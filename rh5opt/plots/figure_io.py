"""Making and saving figures without touching matplotlib's global state.

Figures are built as :class:`matplotlib.figure.Figure` objects on an Agg canvas instead
of through pyplot, so that producing a report never switches the backend of the
process (a notebook keeps its inline backend) and never accumulates open figures.
Each figure is written as PNG (for viewing) and PDF (for print), atomically.
"""

from __future__ import annotations

import gc
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from rh5opt.export.atomic import atomic_output

#: Formats every figure is written in.
FORMATS = ("png", "pdf")
#: Resolution of the PNG files.
PNG_DPI = 150
#: zlib level 1 instead of 6: the PNG encode took a tenth of writing the figures, for 20 % smaller files.
_SAVE_OPTIONS = {"png": {"pil_kwargs": {"compress_level": 1}}}


def new_figure(width: float, height: float, *, constrained: bool = True) -> Figure:
    """A figure of ``width`` × ``height`` inches on an Agg canvas.

    ``constrained`` layout places labels automatically; figures with many panels set it
    off and place them by hand, since the automatic layout costs seconds per file there.
    """
    figure = Figure(figsize=(width, height), layout="constrained" if constrained else None)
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


def save_figure(figure: Figure, out_dir: str | os.PathLike[str], name: str) -> list[Path]:
    """Write ``figure`` as ``out_dir/name.png`` and ``out_dir/name.pdf``; return the paths.

    A figure with a layout engine is laid out once, at the PNG's resolution, for both
    files (savefig would lay it out, and draw it once more for that, per file); its engine
    is restored afterwards.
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
    try:
        paths = []
        for fmt in FORMATS:
            target = Path(out_dir) / f"{name}.{fmt}"
            with atomic_output(target) as tmp:
                figure.savefig(tmp, format=fmt, dpi=PNG_DPI, **_SAVE_OPTIONS.get(fmt, {}))
            paths.append(target)
        return paths
    finally:
        if engine is not None:
            figure.set_layout_engine(engine)
