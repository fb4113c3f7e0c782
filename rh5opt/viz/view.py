"""``rh5opt view``: an interactive 3-D viewer of a solved motion in the browser, on viser.

:func:`view` starts a viser server (loopback only unless another ``host`` is asked for) that
shows the robot's meshes (:mod:`rh5opt.viz.meshes`: the URDF through yourdfpy, placed by
Pinocchio) at any time of the motion, with

- a time slider, play/pause, playback speed and looping;
- overlays on/off: CoM, CoPs, contact forces (:data:`~rh5opt.viz.frames.FORCE_LENGTH_PER_WEIGHT`
  m per body weight), the planned footprints;
- the plan and each simulation of it (``RESULT_DIR/sim-<engine>/``) side by side: the
  simulations stand :data:`SIDE_BY_SIDE_M` apart along -y, each labelled, each can be hidden;
- the case, its convergence status (a solve that did not converge says so in red) and the
  current phase.

The server runs in background threads; :func:`view` returns a :class:`Viewer` at once, whose
:meth:`Viewer.serve_forever` blocks (the CLI) and :meth:`Viewer.stop` ends it. The motion is
sampled at :data:`VIEW_FPS` frames per second, the slider's resolution.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pinocchio as pin

from rh5opt.results.solution import Solution
from rh5opt.viz.frames import COM_RGB, FORCE_LENGTH_PER_WEIGHT, FORCE_RGB, GRAVITY, SOLE_RGB, planned_footprints
from rh5opt.viz.motion import Track, frame_times, plan_track, sim_track

#: Distance between the plan and each simulation beside it, m (along -y).
SIDE_BY_SIDE_M = 1.2
#: Sampling of the motion for the slider and playback, frames per second.
VIEW_FPS = 50.0
SPEEDS = ("0.1", "0.25", "0.5", "1", "2")


@dataclass
class _Panel:
    """The scene nodes of one robot (plan or simulation)."""

    prefix: str
    track: Track
    offset: np.ndarray
    meshes: list[Any] = field(default_factory=list)
    com: Any = None
    cops: list[Any] = field(default_factory=list)
    forces: list[Any] = field(default_factory=list)
    footprints: Any = None
    label: Any = None


class Viewer:
    """A running viewer: its URL, the server, and the time shown."""

    def __init__(self, server: Any, panels: list[_Panel], meshes: Any, solution: Solution, mass: float) -> None:
        self.server = server
        self.panels = panels
        self.meshes = meshes
        self.solution = solution
        self.duration = float(panels[0].track.times[-1] - panels[0].track.times[0])
        self._weight = mass * GRAVITY
        self._data = meshes.model.createData()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.time = 0.0
        self._gui: dict[str, Any] = {}

    @property
    def host(self) -> str:
        return self.server.get_host()

    @property
    def port(self) -> int:
        return int(self.server.get_port())

    @property
    def url(self) -> str:
        host = self.host
        shown = "127.0.0.1" if host in ("0.0.0.0", "") else host
        return f"http://{shown}:{self.port}/"

    def frame_index(self, t: float) -> int:
        """The sampled frame nearest to time ``t`` (s from the start)."""
        times = self.panels[0].track.times
        return int(np.argmin(np.abs(times - (times[0] + t))))

    def overlay_on(self, name: str) -> bool:
        box = self._gui.get(f"overlay:{name}")
        return True if box is None else bool(box.value)

    def set_time(self, t: float) -> None:
        """Show the motion at time ``t`` (s from its start)."""
        with self._lock:
            self.time = float(np.clip(t, 0.0, self.duration))
            n = self.frame_index(self.time)
            with self.server.atomic():
                for panel in self.panels:
                    self._place(panel, n)
            phase = self.panels[0].track.phases
            if "phase" in self._gui and phase is not None:
                self._gui["phase"].content = f"**t = {self.time:.2f} s** — {phase[n]}"

    def _place(self, panel: _Panel, n: int) -> None:
        track = panel.track
        rotations, translations = self.meshes.placements(track.qs[n], self._data)
        for handle, rotation, translation in zip(panel.meshes, rotations, translations, strict=True):
            handle.position = translation + panel.offset
            handle.wxyz = _wxyz(rotation)
        panel.com.position = track.com[n] + panel.offset
        panel.com.visible = self.overlay_on("com")
        for i, (cop, arrow) in enumerate(zip(panel.cops, panel.forces, strict=True)):
            point = track.cops[n, i] if track.cops is not None else np.full(3, np.nan)
            loaded = bool(np.all(np.isfinite(point)))
            cop.visible = loaded and self.overlay_on("cop")
            if loaded:
                cop.position = point + panel.offset
            force = track.forces[n, i] if track.forces is not None else np.zeros(3)
            arrow.visible = loaded and self.overlay_on("forces") and float(np.linalg.norm(force)) > 1e-6
            if arrow.visible:
                tip = point + force / self._weight * FORCE_LENGTH_PER_WEIGHT
                arrow.points = np.array([[point, tip]], dtype=np.float32) + panel.offset.astype(np.float32)
        if panel.footprints is not None:
            panel.footprints.visible = self.overlay_on("footprints")

    def serve_forever(self) -> None:
        """Block until :meth:`stop` (or Ctrl-C in the caller)."""
        while not self._stop.wait(0.5):
            pass

    def stop(self) -> None:
        """Stop playback and the server."""
        self._stop.set()
        self.server.stop()

    # ------------------------------------------------------------------ playback
    def _play_loop(self) -> None:
        last = time.perf_counter()
        while not self._stop.wait(1.0 / 30.0):
            now = time.perf_counter()
            elapsed, last = now - last, now
            play = self._gui.get("play")
            if play is None or not play.value:
                continue
            t = self.time + elapsed * float(self._gui["speed"].value)
            if t > self.duration:
                if self._gui["loop"].value:
                    t = 0.0
                else:
                    t = self.duration
                    play.value = False
            self._gui["time"].value = round(t, 6)


def _wxyz(rotation: np.ndarray) -> np.ndarray:
    quaternion = pin.Quaternion(rotation)
    return np.array([quaternion.w, quaternion.x, quaternion.y, quaternion.z])


def _footprint_segments(prints) -> np.ndarray:
    segments = []
    for fp in prints:
        corners = fp.corners + np.array([0.0, 0.0, 1e-3])
        segments += [[corners[c], corners[(c + 1) % 4]] for c in range(4)]
    return np.array(segments, dtype=np.float32).reshape(-1, 2, 3)


def _footprint_colors(prints) -> np.ndarray:
    colors = [[SOLE_RGB[fp.sole % len(SOLE_RGB)]] * 2 for fp in prints for _ in range(4)]
    return np.array(colors, dtype=np.uint8).reshape(-1, 2, 3)


def _add_panel(server: Any, panel: _Panel, meshes: Any, prints, n_soles: int, title: str) -> None:
    scene = server.scene
    for i, visual in enumerate(meshes.visuals):
        color = tuple(int(c) for c in np.clip(visual.color * 255.0, 0, 255))
        handle = scene.add_mesh_simple(
            f"/{panel.prefix}/robot/{i:03d}_{visual.link}",
            visual.vertices.astype(np.float32),
            visual.faces.astype(np.uint32),
            color=color,
        )
        panel.meshes.append(handle)
    panel.com = scene.add_icosphere(f"/{panel.prefix}/overlays/com", radius=0.035, color=COM_RGB)
    for i in range(n_soles):
        rgb = SOLE_RGB[i % len(SOLE_RGB)]
        panel.cops.append(scene.add_icosphere(f"/{panel.prefix}/overlays/cop_{i}", radius=0.018, color=rgb))
        panel.forces.append(
            scene.add_arrows(
                f"/{panel.prefix}/overlays/force_{i}",
                np.zeros((1, 2, 3), dtype=np.float32),
                FORCE_RGB,
                shaft_radius=0.008,
                head_radius=0.02,
                head_length=0.05,
            )
        )
    if prints:
        panel.footprints = scene.add_line_segments(
            f"/{panel.prefix}/overlays/footprints",
            _footprint_segments(prints),
            _footprint_colors(prints),
            thickness=0.006,
            position=tuple(panel.offset),
        )
    panel.label = scene.add_label(
        f"/{panel.prefix}/label", title, position=tuple(panel.offset + np.array([0.0, 0.0, 2.2]))
    )


def view(
    source: Solution | str | os.PathLike[str],
    *,
    host: str = "127.0.0.1",
    port: int = 8080,
    simulations: Sequence[str] | None = None,
    robot: Any = None,
    verbose: bool = False,
) -> Viewer:
    """Serve the viewer of a solved motion and return at once (see the module docstring).

    ``source`` is a Solution, a result directory or a ``solution.npz``; ``simulations``
    names the engines whose ``sim-<engine>/`` logs to show beside the plan (default: every
    one the result directory holds; ``[]`` for none). ``port`` 0 picks a free port; a busy
    port is replaced by the next free one (:attr:`Viewer.port` tells which).
    """
    import viser

    from rh5opt.analysis import analyze, contact_frame_names, force_points
    from rh5opt.viz.frames import footprint_size
    from rh5opt.report import load_result
    from rh5opt.viz.meshes import robot_meshes
    from rh5opt.viz.simlog import available_engines, find_sim_log, load_sim_log

    loaded = load_result(source, robot)
    solution, robot = loaded.solution, loaded.robot
    model = robot.model
    if simulations is None:
        simulations = available_engines(loaded.directory) if loaded.directory is not None else []
    elif simulations and loaded.directory is None:
        raise ValueError("simulations need a result directory (their logs live in it), not a Solution")
    logs = [load_sim_log(find_sim_log(loaded.directory, engine), model, engine) for engine in simulations]
    analysis = analyze(solution, robot)
    times = frame_times(solution.duration, VIEW_FPS, float(solution.times[0]), include_end=True)
    tracks = [plan_track(solution, model, force_points(solution, analysis), times)]
    tracks += [sim_track(log, model, contact_frame_names(robot), times) for log in logs]
    meshes = robot_meshes(robot)
    kin = analysis.kinematics
    prints = planned_footprints(solution.contacts, kin.sole_positions, kin.sole_rotations, footprint_size(robot))

    server = viser.ViserServer(host=host, port=port, label=f"rh5opt: {solution.case}", verbose=verbose)
    try:
        server.scene.set_up_direction("+z")
        lower, upper = meshes.bounds(tracks[0].qs[:: max(1, len(times) // 20)])
        server.scene.add_grid(
            "/floor", width=float(upper[0] - lower[0]) + 3.0, height=float(upper[1] - lower[1]) + 3.0 + SIDE_BY_SIDE_M * len(logs),
            cell_size=0.25, section_size=1.0, position=(0.5 * (lower[0] + upper[0]), -0.5 * SIDE_BY_SIDE_M * len(logs), 0.0),
            plane_opacity=0.6, plane_color=(235, 235, 232),
        )
        panels = []
        for k, track in enumerate(tracks):
            prefix = "plan" if k == 0 else f"sim-{logs[k - 1].engine}"
            panel = _Panel(prefix, track, np.array([0.0, -SIDE_BY_SIDE_M * k, 0.0]))
            _add_panel(server, panel, meshes, prints, solution.n_soles, track.label)
            panels.append(panel)
        viewer = Viewer(server, panels, meshes, solution, kin.mass)
        _add_gui(server, viewer, solution, panels)
        center = 0.5 * (lower + upper)
        server.initial_camera.position = (float(center[0]) + 1.6, float(center[1]) - 2.4 - 0.5 * SIDE_BY_SIDE_M * len(logs), 1.5)
        server.initial_camera.look_at = (float(center[0]), float(center[1]) - 0.5 * SIDE_BY_SIDE_M * len(logs), 0.9)
        viewer.set_time(0.0)
    except BaseException:
        server.stop()
        raise
    threading.Thread(target=viewer._play_loop, name="rh5opt-view-playback", daemon=True).start()
    return viewer


def _add_gui(server: Any, viewer: Viewer, solution: Solution, panels: list[_Panel]) -> None:
    gui = server.gui
    status = (
        "converged"
        if solution.converged
        else f"<span style='color:#c00'><b>NOT CONVERGED</b> ({solution.status})</span>"
    )
    gui.add_markdown(
        f"**{solution.case}** — {solution.duration:.2f} s, {solution.n_knots} knots, {status}"
    )
    viewer._gui["phase"] = gui.add_markdown("")
    slider = gui.add_slider("time (s)", 0.0, round(viewer.duration, 6), round(1.0 / VIEW_FPS, 6), 0.0)
    viewer._gui["time"] = slider
    play = gui.add_checkbox("play", initial_value=False)
    viewer._gui["play"] = play
    viewer._gui["speed"] = gui.add_dropdown("speed", SPEEDS, initial_value="1")
    viewer._gui["loop"] = gui.add_checkbox("loop", initial_value=True)
    with gui.add_folder("overlays"):
        for name in ("com", "cop", "forces", "footprints"):
            box = gui.add_checkbox(name, initial_value=True)
            viewer._gui[f"overlay:{name}"] = box
            box.on_update(lambda _event: viewer.set_time(viewer.time))
    if len(panels) > 1:
        with gui.add_folder("robots"):
            for panel in panels:
                box = gui.add_checkbox(panel.track.label, initial_value=True)

                def toggle(_event, panel=panel, box=box) -> None:
                    for handle in (*panel.meshes, panel.label):
                        handle.visible = box.value

                box.on_update(toggle)
    slider.on_update(lambda _event: viewer.set_time(float(slider.value)))
