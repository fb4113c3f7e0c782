"""Making and saving figures without touching matplotlib's global state.

Figures are built as :class:`matplotlib.figure.Figure` objects on an Agg canvas instead
of through pyplot, so that producing a report never switches the backend of the
process (a notebook keeps its inline backend) and never accumulates open figures.
Each figure is written as PNG (for viewing) and PDF (for print), atomically.
"""

from __future__ import annotations

import os
from pathlib import Path

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from rh5opt.export.atomic import atomic_output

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


def save_figure(figure: Figure, out_dir: str | os.PathLike[str], name: str) -> list[Path]:
    """Write ``figure`` as ``out_dir/name.png`` and ``out_dir/name.pdf``; return the paths."""
    paths = []
    for fmt in FORMATS:
        target = Path(out_dir) / f"{name}.{fmt}"
        with atomic_output(target) as tmp:
            figure.savefig(tmp, format=fmt, dpi=PNG_DPI, **({"pil_kwargs": {"compress_level": 1}} if fmt == "png" else {}))
        paths.append(target)
    return paths
