"""``rh5opt animate``: the robot moving through a planned motion, as a GIF or an MP4 file.

:func:`animate` draws the robot's meshes (from the URDF the plan used, through yourdfpy)
at every frame of the motion on a checkered floor, seen from a fixed camera that frames the
whole motion (``side``, ``front``, ``top``, ``iso``: see :data:`rh5opt.viz.raster.VIEWS`),
with overlays (``com``, ``cop``, ``forces``, ``footprints``), a time stamp on every frame
and, when asked, the simulated motion in a second panel beside the plan (``with_sim``: an
engine whose ``sim-<engine>/`` log the result directory holds; see
:mod:`rh5opt.viz.simlog`). A solve that did not converge says so on every frame.

Frames are taken at ``t_0 + i / fps`` over the whole motion (``floor(duration × fps) + 1``
frames; with a simulation that runs longer than the plan, to its end, the plan holding its
final pose) and played at ``fps``, i.e. in real time. GIF stores frame delays in units of 10 ms;
the delays alternate (e.g. 30 and 40 ms at 30 fps) so that the average rate is ``fps``.
Rendering is done in software (:mod:`rh5opt.viz.raster`, why there), headless.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rh5opt.util.atomic import atomic_output
from rh5opt.results.solution import Solution
from rh5opt.viz.frames import OVERLAYS, FrameRenderer, box_corners, parse_overlays, planned_footprints
from rh5opt.viz.motion import Track, frame_times, plan_track, sim_track
from rh5opt.viz.raster import CAMERAS, fit_camera, view_axes
from rh5opt.report import LoadedResult, load_result

#: Output formats, by file extension.
FORMATS = (".gif", ".mp4")
DEFAULT_SIZE = (640, 480)
#: Floor margin around the motion, m.
FLOOR_MARGIN = 0.6


@dataclass(frozen=True)
class Animation:
    """What :func:`animate` wrote."""

    path: Path
    frames: int
    fps: float
    duration_s: float
    size: tuple[int, int]
    camera: str
    overlays: tuple[str, ...]
    with_sim: str | None
    seconds: float

    def _repr_html_(self) -> str:
        """The animation inline in a notebook: the GIF as an image, the MP4 as a video,
        embedded (base64) so that the notebook shows it without the file beside it."""
        import base64

        data = base64.b64encode(self.path.read_bytes()).decode("ascii")
        width = self.size[0] * (2 if self.with_sim else 1)
        if self.path.suffix.lower() == ".mp4":
            return (f'<video width="{width}" controls loop autoplay muted>'
                    f'<source src="data:video/mp4;base64,{data}" type="video/mp4"></video>')
        return f'<img width="{width}" src="data:image/gif;base64,{data}" alt="{self.path.name}"/>'


def check_output(out: str | os.PathLike[str]) -> str:
    """The format (``.gif``/``.mp4``) of an output path; ValueError for any other extension."""
    suffix = Path(out).suffix.lower()
    if suffix not in FORMATS:
        raise ValueError(
            f"cannot write an animation to {str(out)!r}: the extension {suffix or '(none)'!r} is not one of "
            f"{', '.join(FORMATS)} (the format follows the extension)"
        )
    return suffix


def check_size(size: Sequence[int]) -> tuple[int, int]:
    """Width and height of the frames: even numbers (the MP4 encoder needs them) ≥ 64."""
    try:
        width, height = (int(v) for v in size)
    except (TypeError, ValueError):
        raise ValueError(f"size must be (width, height) in pixels, not {size!r}") from None
    if width < 64 or height < 64 or width % 2 or height % 2 or width > 4096 or height > 4096:
        raise ValueError(f"frame size must be even numbers of pixels from 64 to 4096, not {width}x{height}")
    return width, height


def _status_line(solution: Solution) -> str:
    return "" if solution.converged else f"NOT CONVERGED ({solution.status or 'no status'}): do not trust this motion"


def _title(solution: Solution) -> str:
    return solution.case or "motion"


def prepare(
    loaded: LoadedResult,
    *,
    fps: float,
    camera: str,
    overlays: Sequence[str],
    size: tuple[int, int],
    with_sim: str | None,
    supersample: int = 2,
) -> tuple[list[tuple[FrameRenderer, Track, str]], np.ndarray]:
    """Renderers and tracks of the panels (plan, then simulation) and the frame times."""
    from rh5opt.analysis import analyze, contact_frame_names, force_points
    from rh5opt.sim.model import solution_surfaces, surface_box
    from rh5opt.viz.frames import footprint_size
    from rh5opt.viz.meshes import robot_meshes
    from rh5opt.viz.simlog import find_sim_log, load_sim_log

    solution, robot = loaded.solution, loaded.robot
    model = robot.model
    sim_log = None
    if with_sim is not None:
        if loaded.directory is None:
            raise ValueError("with_sim needs a result directory (the simulation log lives in it), not a Solution")
        sim_log = load_sim_log(find_sim_log(loaded.directory, with_sim), model, with_sim)
    analysis = analyze(solution, robot)
    # a simulation that goes on after the plan (holding its end) is shown to its end
    duration = solution.duration if sim_log is None else max(solution.duration, float(sim_log.t[-1] - solution.times[0]))
    times = frame_times(duration, fps, float(solution.times[0]))
    plan = plan_track(solution, model, force_points(solution, analysis), times)
    tracks = [plan]
    if sim_log is not None:
        tracks.append(sim_track(sim_log, model, contact_frame_names(robot), times))
    meshes = robot_meshes(robot)
    stride = max(1, len(times) // 40)
    lower, upper = np.full(3, np.inf), np.full(3, -np.inf)
    for track in tracks:
        lo, hi = meshes.bounds(track.qs[::stride])
        lo2, hi2 = meshes.bounds(track.qs[-1:])
        lower, upper = np.minimum(lower, np.minimum(lo, lo2)), np.maximum(upper, np.maximum(hi, hi2))
    # the plan's declared surfaces (platforms, tables) as the simulators build them
    boxes = [box_corners(*surface_box(s)) for s in solution_surfaces(solution)]
    for corners in boxes:
        lower, upper = np.minimum(lower, corners.min(axis=0)), np.maximum(upper, corners.max(axis=0))
    lower[2] = min(lower[2], 0.0)
    kin = analysis.kinematics
    footprints = planned_footprints(solution.contacts, kin.sole_positions, kin.sole_rotations, footprint_size(robot))
    floor = (lower - FLOOR_MARGIN, upper + FLOOR_MARGIN)
    view = fit_camera(camera, lower, upper, *size)
    panels = []
    for track in tracks:
        renderer = FrameRenderer(
            meshes,
            view,
            overlays=overlays,
            footprints=footprints,
            foot_size=footprint_size(robot),
            soles=contact_frame_names(robot),
            floor=floor,
            boxes=boxes,
            mass=kin.mass,
            title=_title(solution),
            warning=_status_line(solution),
            supersample=supersample,
        )
        panels.append((renderer, track, track.label if len(tracks) > 1 else ""))
    return panels, times


def render_frames(panels: list[tuple[FrameRenderer, Track, str]], frames: Sequence[int] | None = None):
    """Yield the frames (RGB uint8 arrays; panels side by side)."""
    count = panels[0][1].n_frames
    for n in range(count) if frames is None else frames:
        images = [renderer.render(track, n, label) for renderer, track, label in panels]
        gap = np.full((images[0].shape[0], 4, 3), 255, dtype=np.uint8)
        row = [images[0]]
        for image in images[1:]:
            row += [gap, image]
        yield np.hstack(row) if len(row) > 1 else images[0]


def _gif_delays(count: int, fps: float) -> list[int]:
    """Per-frame delays (ms, multiples of 10) whose running sum tracks ``i / fps``."""
    ends = np.round(np.arange(1, count + 1) * 100.0 / fps) * 10.0
    starts = np.concatenate([[0.0], ends[:-1]])
    return [int(max(10.0, d)) for d in ends - starts]


def _write_gif(path: Path, frames, fps: float, progress) -> int:
    from PIL import Image

    images = []
    for frame in frames:
        images.append(Image.fromarray(frame).quantize(colors=255, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE))
        progress(len(images))
    if not images:
        raise ValueError("no frames to write")
    images[0].save(
        path, format="GIF", save_all=True, append_images=images[1:], duration=_gif_delays(len(images), fps), loop=0
    )
    return len(images)


def _write_mp4(path: Path, frames, fps: float, size: tuple[int, int], progress) -> int:
    import imageio_ffmpeg

    writer = imageio_ffmpeg.write_frames(
        str(path),
        size,
        fps=fps,
        codec="libx264",
        pix_fmt_in="rgb24",
        pix_fmt_out="yuv420p",
        quality=8,
        macro_block_size=2,
        ffmpeg_log_level="error",
        output_params=["-movflags", "+faststart"],
    )
    writer.send(None)
    count = 0
    try:
        for frame in frames:
            writer.send(np.ascontiguousarray(frame))
            count += 1
            progress(count)
    finally:
        writer.close()
    return count


def animate(
    source: Solution | str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    fps: float = 30.0,
    camera: str = "side",
    overlays: str | Sequence[str] | None = OVERLAYS,
    size: Sequence[int] = DEFAULT_SIZE,
    with_sim: str | None = None,
    robot: Any = None,
    supersample: int = 2,
    verbose: bool = False,
) -> Animation:
    """Write the animation of a solved motion to ``out`` (``.gif`` or ``.mp4``).

    ``source`` is a :class:`~rh5opt.results.solution.Solution`, a result directory or a
    ``solution.npz``; ``camera`` one of :data:`CAMERAS`; ``overlays`` names from
    :data:`OVERLAYS` (a list or ``"com,cop"``; ``"none"`` for none); ``size`` the frame
    (width, height) in pixels (each panel: with ``with_sim`` the frame is two panels wide);
    ``with_sim`` an engine name whose simulation log the result directory holds. Bad input
    raises ValueError before any rendering. Returns what was written and how long it took.
    """
    started = time.perf_counter()
    suffix = check_output(out)
    view_axes(camera)  # a ValueError listing the cameras
    chosen = parse_overlays(overlays)
    width, height = check_size(size)
    if not (isinstance(fps, (int, float)) and np.isfinite(fps) and 0 < fps <= 240):
        raise ValueError(f"fps must be a number in (0, 240], not {fps!r}")
    if supersample not in (1, 2, 3, 4):
        raise ValueError(f"supersample must be 1, 2, 3 or 4, not {supersample!r}")
    loaded = load_result(source, robot)
    panels, times = prepare(
        loaded, fps=fps, camera=camera, overlays=chosen, size=(width, height), with_sim=with_sim, supersample=supersample
    )
    total = len(times)
    step = max(1, total // 10)

    def progress(done: int) -> None:
        if verbose and (done % step == 0 or done == total):
            print(f"rh5opt animate: {done}/{total} frames", file=sys.stderr, flush=True)

    frames = render_frames(panels)
    frame_width = width * len(panels) + 4 * (len(panels) - 1)
    with atomic_output(out) as tmp:
        if suffix == ".gif":
            count = _write_gif(tmp, frames, fps, progress)
        else:
            count = _write_mp4(tmp, frames, fps, (frame_width, height), progress)
    return Animation(
        path=Path(out),
        frames=count,
        fps=float(fps),
        duration_s=loaded.solution.duration,
        size=(frame_width, height),
        camera=camera,
        overlays=chosen,
        with_sim=with_sim,
        seconds=time.perf_counter() - started,
    )


__all__ = ["CAMERAS", "FORMATS", "OVERLAYS", "Animation", "animate", "load_result", "render_frames"]
