"""The ``rh5opt animate``, ``rh5opt view`` and ``rh5opt compare`` subcommands.

Thin layers over :func:`rh5opt.viz.animate.animate`, :func:`rh5opt.viz.view.view` and
:func:`rh5opt.viz.compare.compare`. This module is imported by :mod:`rh5opt.cli` to register
them, so it imports nothing heavy (yourdfpy, viser, imageio) at import time.
"""

from __future__ import annotations

import argparse
import sys

from rh5opt.cli.registry import UsageError, subcommand

_CAMERAS = ("side", "front", "top", "iso")  # rh5opt.viz.raster.CAMERAS, without importing it
_OVERLAYS = "com,cop,forces,footprints"


def _size(text: str) -> tuple[int, int]:
    width, sep, height = text.lower().partition("x")
    try:
        if not sep:
            raise ValueError
        return int(width), int(height)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT in pixels (e.g. 640x480), not {text!r}") from None


def _add_animate_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("directory", metavar="RESULT_DIR", help="a result directory holding solution.npz")
    parser.add_argument("--out", metavar="FILE",
                        help="output file, .gif or .mp4 (default RESULT_DIR/motion.gif)")
    parser.add_argument("--fps", type=float, default=30.0, help="frames per second, played in real time (default 30)")
    parser.add_argument("--camera", default="side", metavar="|".join(_CAMERAS),
                        help="viewing direction (default side)")
    parser.add_argument("--overlay", default=_OVERLAYS, metavar="LIST",
                        help=f"comma-separated overlays, 'all' or 'none' (default {_OVERLAYS})")
    parser.add_argument("--size", type=_size, default=(640, 480), metavar="WxH",
                        help="frame size in pixels (default 640x480; even numbers)")
    parser.add_argument("--with-sim", metavar="ENGINE",
                        help="draw the simulation RESULT_DIR/sim-ENGINE/ beside the plan")


@subcommand("animate", "render the robot moving through a solved motion to a GIF or MP4 (headless)",
            _add_animate_arguments)
def run_animate(args: argparse.Namespace) -> int:
    from pathlib import Path

    from rh5opt.viz.animate import animate

    out = args.out if args.out is not None else Path(args.directory) / "motion.gif"
    result = animate(args.directory, out, fps=args.fps, camera=args.camera, overlays=args.overlay,
                     size=args.size, with_sim=args.with_sim, verbose=True)
    print(f"{result.path}: {result.frames} frames at {result.fps:g} fps ({result.duration_s:.2f} s of motion, "
          f"{result.size[0]}x{result.size[1]}, camera {result.camera}) in {result.seconds:.1f} s")
    return 0


def _add_view_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("directory", metavar="RESULT_DIR", help="a result directory holding solution.npz")
    parser.add_argument("--port", type=int, default=8080, help="port to serve on (default 8080)")
    parser.add_argument("--host", default="127.0.0.1",
                        help="address to listen on (default 127.0.0.1: this machine only)")
    parser.add_argument("--with-sim", metavar="ENGINE", action="append", default=None,
                        help="also show RESULT_DIR/sim-ENGINE/ (default: every simulation found)")


@subcommand("view", "serve an interactive 3-D viewer of a solved motion in the browser (viser)", _add_view_arguments)
def run_view(args: argparse.Namespace) -> int:
    from rh5opt.viz.view import view

    if not 0 <= args.port <= 65535:
        raise UsageError(f"--port must be in 0..65535, not {args.port}")
    viewer = view(args.directory, host=args.host, port=args.port, simulations=args.with_sim)
    print(f"rh5opt view: {viewer.url} (Ctrl-C to stop)", flush=True)
    try:
        viewer.serve_forever()
    except KeyboardInterrupt:
        print("", file=sys.stderr)
    finally:
        viewer.stop()
    return 0


def _add_compare_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("first", metavar="DIR1", help="a result directory holding solution.npz")
    parser.add_argument("second", metavar="DIR2", help="another result directory")
    parser.add_argument("--out", default="compare.png", metavar="FILE",
                        help="figure file, .png, .pdf or .svg (default compare.png)")


@subcommand("compare", "draw one figure comparing two results (CoM, feet, forces, CoPs, torques)",
            _add_compare_arguments)
def run_compare(args: argparse.Namespace) -> int:
    from rh5opt.viz.compare import compare

    result = compare(args.first, args.second, args.out)
    for line in result.table_lines():
        print(line)
    print(f"wrote {result.path}")
    return 0
