"""Drawing a report's figures on two CPUs: a forked child draws one share, the caller the rest.

Matplotlib draws with the GIL held, so threads do not help; a fork is a copy of the caller
with the solution, analysis and matplotlib already loaded, so the figures are split over two
processes at no start-up cost (W2: 2.1 s instead of 4.3–4.7 s for the seven figures on this
2-CPU machine). The fork, where it is used and how a failing or interrupted child is
handled, is :func:`rh5opt.util.forked.run_beside`'s: a child that fails is reported once by a
:class:`~rh5opt.plots.figure_io.PlotFallbackWarning` naming its error, and its figures are
drawn by the caller, so every file is written either way.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

from rh5opt.plots.figure_io import PlotFallbackWarning
from rh5opt.util.forked import fork_usable, run_beside

__all__ = ["CHILD_SHARE", "draw_split", "fork_usable"]

#: The child's share of :data:`rh5opt.plots.FIGURE_NAMES` (three of the four joint figures:
#: one reused panel grid); measured to balance the caller's four on W2.
CHILD_SHARE = ("joint_positions", "joint_velocities", "joint_accelerations")


def draw_split(names: Sequence[str], draw: Callable[[Sequence[str]], None], *,
               processes: int | None = None) -> None:
    """``draw(share)`` for two shares of ``names`` in two processes (the child's share is
    :data:`CHILD_SHARE`), or ``draw(names)`` in this one (``processes=1``, or where
    :func:`~rh5opt.util.forked.fork_usable` is false with ``processes=None``)."""
    child_share = [n for n in names if n in CHILD_SHARE]
    own_share = [n for n in names if n not in CHILD_SHARE]
    if processes not in (None, 1, 2):
        raise ValueError(f"processes must be 1 or 2, not {processes!r}")
    if processes == 1 or not child_share or not own_share or not fork_usable():
        draw(names)
        return
    run_beside(lambda: draw(child_share), lambda: draw(own_share),
               what=f"rh5opt.plots: the process drawing {', '.join(child_share)}",
               redo="the caller drew those figures itself, taking about twice as long",
               warning=PlotFallbackWarning, processes=processes)
