"""One frame of an animation: floor, footprints, robot, overlays and captions.

A :class:`FrameRenderer` holds what stays the same over an animation (camera, floor, the
planned footprints) and draws frame ``n`` of a :class:`~rh5opt.viz.motion.Track`:

1. the floor (checkered, z = 0) and the footprints of the plan, precomputed once;
2. the soles in contact at this frame, filled in their colour just above the floor;
3. the robot's meshes at the frame's configuration (z-buffered, flat shaded);
4. the overlays on top: the CoM (the usual quartered disc) with its floor projection, each
   loaded sole's CoP (a dot in the sole's colour) and its contact force (an arrow from the
   CoP, :data:`FORCE_LENGTH_PER_WEIGHT` m per body weight);
5. captions: case, time stamp, phase, the panel's label and, for a solve that did not
   converge, a red "NOT CONVERGED" line.

Everything but the captions is drawn at ``supersample`` times the output size and reduced
(box filter), which antialiases edges; captions are drawn at the output size.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from rh5opt.util.errors import unknown_name_error
from rh5opt.viz.meshes import RobotMeshes
from rh5opt.viz.motion import Track
from rh5opt.viz.raster import Camera, draw_floor, front_faces, new_canvas, rasterize, shade

OVERLAYS = ("com", "cop", "forces", "footprints")
#: Arrow length of a contact force equal to the robot's weight, m.
FORCE_LENGTH_PER_WEIGHT = 0.5
#: Sole colours (left, right, ...), the figures' orange and green.
SOLE_RGB = ((255, 127, 14), (44, 160, 44), (148, 103, 189), (140, 86, 75))
COM_RGB = (20, 20, 20)
FORCE_RGB = (214, 39, 40)
BACKGROUND = (250, 250, 252)
#: Colour (0–1 RGB) of the boxes standing for a plan's declared surfaces (platforms, tables).
SURFACE_RGB = (0.72, 0.70, 0.66)
GRAVITY = 9.81


def parse_overlays(overlays: str | Sequence[str] | None) -> tuple[str, ...]:
    """Overlay names from ``"com,cop"``, a sequence, ``"none"``/``""``/None (no overlay) or
    ``"all"``; ValueError naming a bad one and the valid ones."""
    if overlays is None:
        return ()
    items = overlays.split(",") if isinstance(overlays, str) else list(overlays)
    items = [str(i).strip() for i in items if str(i).strip()]
    if items in (["none"], []):
        return ()
    if items == ["all"]:
        return OVERLAYS
    for item in items:
        if item not in OVERLAYS:
            raise unknown_name_error("overlay", item, (*OVERLAYS, "all", "none"))
    return tuple(dict.fromkeys(items))


@dataclass(frozen=True)
class Footprint:
    """A sole rectangle on the floor: corners ``(4, 3)`` (counter-clockwise from above)."""

    sole: int
    corners: np.ndarray


#: The side (m) of the square drawn around a point contact (a quadruped's foot) where a sole's
#: footprint is drawn: a mark of where the point touched, not a size of the contact.
POINT_MARK_M = 0.03


def footprint_size(robot) -> tuple[float, float]:
    """The rectangle drawn for each contact of ``robot``: its soles' ``foot_size``, or for a
    robot on point contacts a square of :data:`POINT_MARK_M`."""
    from rh5opt.analysis import on_point_contacts

    if on_point_contacts(robot):
        return (POINT_MARK_M, POINT_MARK_M)
    return tuple(robot.foot_size)


def footprint_corners(position: np.ndarray, rotation: np.ndarray, foot_size: Sequence[float], z: float = 0.0) -> np.ndarray:
    """Corners (4, 3) of a sole rectangle projected onto the floor plane at height ``z``."""
    half_l, half_w = 0.5 * float(foot_size[0]), 0.5 * float(foot_size[1])
    local = np.array([[half_l, half_w, 0.0], [-half_l, half_w, 0.0], [-half_l, -half_w, 0.0], [half_l, -half_w, 0.0]])
    world = np.asarray(position) + local @ np.asarray(rotation).T
    world[:, 2] = z
    return world


def planned_footprints(
    contacts: np.ndarray, positions: np.ndarray, rotations: np.ndarray, foot_size: Sequence[float], tolerance: float = 0.01
) -> list[Footprint]:
    """The distinct placements of each sole over the knots where it is in contact."""
    prints: list[Footprint] = []
    for i in range(contacts.shape[1]):
        kept: list[np.ndarray] = []
        for k in np.flatnonzero(contacts[:, i]):
            if any(np.linalg.norm(positions[k, i, :2] - p[:2]) < tolerance for p in kept):
                continue
            kept.append(positions[k, i])
            prints.append(Footprint(i, footprint_corners(positions[k, i], rotations[k, i], foot_size)))
    return prints


def _quad_outline(corners: np.ndarray, width: float) -> tuple[np.ndarray, np.ndarray]:
    """Triangles of a rectangle's outline of ``width`` (m), lying in the floor plane."""
    # the outline lies outside the sole: each corner pushed out along both edges meeting there
    outer = corners.copy()
    for c in range(4):
        a, b = corners[(c + 1) % 4] - corners[c], corners[c - 1] - corners[c]
        outer[c] = corners[c] - width * (a / np.linalg.norm(a) + b / np.linalg.norm(b))
    points = np.vstack([corners, outer])
    faces = []
    for c in range(4):
        n = (c + 1) % 4
        faces += [[c, 4 + c, 4 + n], [c, 4 + n, n]]
    return points, np.array(faces)


#: The 12 triangles of a box over its corners ``(±x, ±y, ±z)`` indexed ``4 i_x + 2 i_y + i_z``
#: (``i = 1`` for the + side), each counter-clockwise seen from outside.
_BOX_FACES = np.array([
    [0, 1, 3], [0, 3, 2],  # -x
    [4, 6, 7], [4, 7, 5],  # +x
    [0, 4, 5], [0, 5, 1],  # -y
    [2, 3, 7], [2, 7, 6],  # +y
    [0, 2, 6], [0, 6, 4],  # -z
    [1, 5, 7], [1, 7, 3],  # +z
])


def box_corners(center: np.ndarray, half_sizes: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """Corners (8, 3) in world coordinates of the box ``center + R diag(half) (±1, ±1, ±1)``,
    ordered as :data:`_BOX_FACES` expects."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
    return np.asarray(center, float) + (signs * np.asarray(half_sizes, float)) @ np.asarray(rotation, float).T


def draw_box(camera: Camera, corners: np.ndarray, color: np.ndarray, depth: np.ndarray) -> None:
    """A shaded, opaque box (its front faces) drawn into ``color``/``depth``."""
    front = front_faces(camera, corners, _BOX_FACES)
    faces = _BOX_FACES[front]
    rgb = shade(camera, corners, faces, np.broadcast_to(np.array(SURFACE_RGB), (len(faces), 3)))
    rasterize(camera, corners, faces, rgb, color, depth)


def _quad(corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return corners, np.array([[0, 1, 2], [0, 2, 3]])


def _fill_floor_polygon(camera, points, faces, rgb, color, depth, offset) -> None:
    colors = np.broadcast_to(np.asarray(rgb, dtype=np.uint8), (len(faces), 3))
    rasterize(camera, points, faces, colors, color, depth, cull_back_faces=False, depth_offset=offset)


def _font(size: int) -> ImageFont.ImageFont:
    """DejaVu Sans (shipped with matplotlib, a core dependency) at ``size`` pixels."""
    from matplotlib import font_manager

    try:
        return ImageFont.truetype(font_manager.findfont("DejaVu Sans"), size)
    except OSError:
        return ImageFont.load_default(size=size)


class FrameRenderer:
    """Draws frames of tracks of one robot for one camera (see the module docstring)."""

    def __init__(
        self,
        meshes: RobotMeshes,
        camera: Camera,
        *,
        overlays: Sequence[str] = OVERLAYS,
        footprints: Sequence[Footprint] = (),
        foot_size: Sequence[float] | None = None,
        soles: Sequence[str] = (),
        floor: tuple[np.ndarray, np.ndarray] | None = None,
        boxes: Sequence[np.ndarray] = (),
        mass: float = 1.0,
        title: str = "",
        warning: str = "",
        supersample: int = 2,
    ) -> None:
        self.meshes = meshes
        self.camera = camera
        self.overlays = tuple(overlays)
        self.foot_size = foot_size
        self.soles = tuple(soles)
        self.mass = float(mass)
        self.title = title
        self.warning = warning
        self.supersample = int(supersample)
        self.fine = camera.scaled(self.supersample)
        self._data = meshes.model.createData()
        self._sole_ids = [meshes.model.getFrameId(s) for s in self.soles]
        self._font = _font(max(10, camera.height // 32))
        self._small = _font(max(9, camera.height // 42))
        color, depth = new_canvas(self.fine, BACKGROUND)
        if floor is not None:
            draw_floor(self.fine, color, depth, floor[0], floor[1])
        for corners in boxes:  # the plan's surfaces (platforms, tables), under the footprints
            draw_box(self.fine, corners, color, depth)
        if "footprints" in self.overlays:
            for fp in footprints:
                points, faces = _quad_outline(fp.corners, 0.006)
                rgb = SOLE_RGB[fp.sole % len(SOLE_RGB)]
                _fill_floor_polygon(self.fine, points, faces, rgb, color, depth, 1e-4)
        self._base = (color, depth)

    # ------------------------------------------------------------------ drawing
    def _robot(self, q: np.ndarray, color: np.ndarray, depth: np.ndarray) -> None:
        points = self.meshes.world_vertices(q, self._data)
        front = front_faces(self.fine, points, self.meshes.faces)
        faces = self.meshes.faces[front]
        rgb = shade(self.fine, points, faces, self.meshes.face_colors[front])
        rasterize(self.fine, points, faces, rgb, color, depth)

    def _active_soles(self, track: Track, n: int, color: np.ndarray, depth: np.ndarray) -> None:
        if "footprints" not in self.overlays or track.contacts is None or self.foot_size is None:
            return
        for i in np.flatnonzero(track.contacts[n]):
            if i >= len(self._sole_ids):
                continue
            placement = self._data.oMf[self._sole_ids[i]]
            corners = footprint_corners(placement.translation, placement.rotation, self.foot_size)
            rgb = np.array(SOLE_RGB[i % len(SOLE_RGB)], dtype=float)
            tint = (0.55 * rgb + 0.45 * 255).astype(np.uint8)
            points, faces = _quad(corners)
            _fill_floor_polygon(self.fine, points, faces, tint, color, depth, 2e-4)

    def _overlays(self, track: Track, n: int, image: Image.Image) -> None:
        draw = ImageDraw.Draw(image)
        s = self.supersample
        camera = self.fine
        weight = self.mass * GRAVITY
        if "forces" in self.overlays and track.forces is not None and track.cops is not None:
            for i, force in enumerate(track.forces[n]):
                origin = track.cops[n, i]
                if not np.all(np.isfinite(origin)) or np.linalg.norm(force) < 1e-6:
                    continue
                tip = origin + force / weight * FORCE_LENGTH_PER_WEIGHT
                _arrow(draw, camera.project_xy(origin), camera.project_xy(tip), FORCE_RGB, 3 * s)
        if "cop" in self.overlays and track.cops is not None:
            for i, cop in enumerate(track.cops[n]):
                if np.all(np.isfinite(cop)):
                    _disc(draw, camera.project_xy(cop), 5 * s, SOLE_RGB[i % len(SOLE_RGB)], outline=(0, 0, 0), width=s)
        if "com" in self.overlays:
            com = track.com[n]
            ground = np.array([com[0], com[1], 0.0])
            a, b = camera.project_xy(com), camera.project_xy(ground)
            _dashed(draw, a, b, COM_RGB, max(1, s), 6 * s)
            _cross(draw, b, 5 * s, COM_RGB, max(1, s))
            _com_symbol(draw, a, 7 * s)

    def _captions(self, track: Track, n: int, image: Image.Image, label: str) -> None:
        draw = ImageDraw.Draw(image)
        pad = max(4, image.height // 60)
        line = self._font.size + 4 if hasattr(self._font, "size") else 14
        text = f"{self.title}   t = {track.times[n]:.2f} s" if self.title else f"t = {track.times[n]:.2f} s"
        draw.text((pad, pad), text, fill=(0, 0, 0), font=self._font)
        y = pad + line
        if track.phases is not None:
            draw.text((pad, y), track.phases[n], fill=(70, 70, 70), font=self._small)
            y += line
        if self.warning:
            draw.text((pad, y), self.warning, fill=(200, 0, 0), font=self._small)
        if label:
            width = draw.textlength(label, font=self._font)
            draw.text((image.width - pad - width, pad), label, fill=(0, 0, 0), font=self._font)
        self._legend(draw, image, pad)

    def _legend(self, draw: ImageDraw.ImageDraw, image: Image.Image, pad: int) -> None:
        items: list[tuple[str, tuple[int, int, int], str]] = []
        if "com" in self.overlays:
            items.append(("com", COM_RGB, "CoM"))
        if "cop" in self.overlays:
            names = ["left", "right"] if len(self.soles) == 2 else [s.split("_")[0] for s in self.soles]
            for i, name in enumerate(names):
                items.append(("cop", SOLE_RGB[i % len(SOLE_RGB)], f"CoP {name}"))
        if "forces" in self.overlays:
            items.append(("force", FORCE_RGB, f"force ({FORCE_LENGTH_PER_WEIGHT:g} m = weight)"))
        x, y = pad, image.height - pad - self._small.size
        for kind, rgb, text in items:
            r = max(3, self._small.size // 3)
            cy = y + self._small.size // 2 + 1
            if kind == "com":
                _com_symbol(draw, (x + r, cy), r)
            elif kind == "cop":
                _disc(draw, (x + r, cy), r, rgb, outline=(0, 0, 0), width=1)
            else:
                _arrow(draw, (x, cy), (x + 3 * r, cy), rgb, 2)
            x += 3 * r + 4
            draw.text((x, y), text, fill=(40, 40, 40), font=self._small)
            x += int(draw.textlength(text, font=self._small)) + 12

    def render(self, track: Track, n: int, label: str = "") -> np.ndarray:
        """Frame ``n`` of ``track`` as an RGB image ``(height, width, 3)`` uint8."""
        color, depth = self._base[0].copy(), self._base[1].copy()
        self._robot(track.qs[n], color, depth)  # also places the soles (self._data)
        self._active_soles(track, n, color, depth)
        image = Image.fromarray(color)
        self._overlays(track, n, image)
        if self.supersample > 1:
            image = image.reduce(self.supersample)
        self._captions(track, n, image, label)
        return np.asarray(image)


# ---------------------------------------------------------------------- primitives
def _disc(draw, center, radius, fill, outline=None, width=1) -> None:
    x, y = float(center[0]), float(center[1])
    draw.ellipse([x - radius, y - radius, x + radius, y + radius], fill=fill, outline=outline, width=width)


def _cross(draw, center, size, fill, width) -> None:
    x, y = float(center[0]), float(center[1])
    draw.line([x - size, y - size, x + size, y + size], fill=fill, width=width)
    draw.line([x - size, y + size, x + size, y - size], fill=fill, width=width)


def _dashed(draw, a, b, fill, width, dash) -> None:
    a, b = np.asarray(a, float), np.asarray(b, float)
    length = float(np.linalg.norm(b - a))
    if length < 1e-6:
        return
    steps = int(length // dash)
    for i in range(0, steps + 1, 2):
        p = a + (b - a) * min(i * dash, length) / length
        q = a + (b - a) * min((i + 1) * dash, length) / length
        draw.line([tuple(p), tuple(q)], fill=fill, width=width)


def _arrow(draw, a, b, fill, width) -> None:
    a, b = np.asarray(a, float), np.asarray(b, float)
    d = b - a
    length = float(np.linalg.norm(d))
    if length < 1.0:
        return
    u = d / length
    head = min(max(4.0 * width, 0.25 * length), 0.5 * length)
    base = b - u * head
    normal = np.array([-u[1], u[0]])
    draw.line([tuple(a), tuple(base)], fill=fill, width=width)
    draw.polygon([tuple(b), tuple(base + normal * head * 0.45), tuple(base - normal * head * 0.45)], fill=fill)


def _com_symbol(draw, center, radius) -> None:
    """The CoM symbol: a disc quartered black and white."""
    x, y = float(center[0]), float(center[1])
    box = [x - radius, y - radius, x + radius, y + radius]
    draw.ellipse(box, fill=(255, 255, 255), outline=(0, 0, 0), width=max(1, int(radius // 5)))
    draw.pieslice(box, 0, 90, fill=(0, 0, 0))
    draw.pieslice(box, 180, 270, fill=(0, 0, 0))
    draw.ellipse(box, outline=(0, 0, 0), width=max(1, int(radius // 5)))
