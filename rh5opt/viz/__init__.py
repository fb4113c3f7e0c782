"""See a solved motion: the robot animated (headless), in the browser, and two results compared.

- :func:`animate` (``rh5opt animate``): a GIF or MP4 of the robot's meshes moving through
  the plan, with overlays, optionally beside its simulation;
- :func:`view` (``rh5opt view``): an interactive 3-D viewer in the browser (viser);
- :func:`compare` (``rh5opt compare``): one figure of two results side by side.

Each takes a :class:`~rh5opt.results.solution.Solution` or a result directory. The heavy packages
(yourdfpy, trimesh, viser, imageio-ffmpeg: the ``[viz]`` extra) are imported when used.
"""

from __future__ import annotations

from typing import Any

__all__ = ["animate", "compare", "view"]


def animate(*args: Any, **kwargs: Any):
    from rh5opt.viz.animate import animate as _animate

    return _animate(*args, **kwargs)


animate.__doc__ = "Write an animation of a solved motion; see :func:`rh5opt.viz.animate.animate`."


def view(*args: Any, **kwargs: Any):
    from rh5opt.viz.view import view as _view

    return _view(*args, **kwargs)


view.__doc__ = "Serve the browser viewer of a solved motion; see :func:`rh5opt.viz.view.view`."


def compare(*args: Any, **kwargs: Any):
    from rh5opt.viz.compare import compare as _compare

    return _compare(*args, **kwargs)


compare.__doc__ = "Draw the comparison figure of two results; see :func:`rh5opt.viz.compare.compare`."
