"""A small software renderer: orthographic cameras, a z-buffered triangle rasterizer, a floor.

Why this and not a GPU or a plotting library: ``rh5opt animate`` must render on a fresh
machine with no display, no GPU and nothing outside PyPI. OpenGL-based renderers (pyrender,
Open3D, VTK, moderngl) need a display, EGL or OSMesa from the system; matplotlib's Agg
draws depth-sorted polygons (painter's algorithm), which gets the occlusion of interlocking
robot parts wrong and took ~0.5 s per frame for a 25 k-triangle decimated RH5. This
rasterizer is numpy only, resolves visibility per pixel with a z-buffer, and draws the full
330 k-triangle RH5 (no decimation needed) in ~0.1–0.3 s per 1280×960 frame: triangles are
split into row spans (a scanline rasterizer, vectorized over all triangles at once), so the
work is proportional to the pixels covered, not to the triangles' bounding boxes.

Conventions: pixel ``(x, y)`` has its centre at ``(x + 0.5, y + 0.5)``, x to the right and
y downwards; ``depth`` grows towards the viewer (a z-buffer keeps the largest).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from rh5opt.util.errors import unknown_name_error

#: Viewing directions: (azimuth of the viewer around +z from +x, elevation above the floor),
#: degrees. ``side`` looks at the robot's right (walking along +x goes to the right of the
#: image), ``front`` at its face, ``top`` down on the floor (x right, y up), ``iso`` from the
#: front right and above.
VIEWS = {"side": (-90.0, 10.0), "front": (0.0, 10.0), "top": (-90.0, 90.0), "iso": (-40.0, 25.0)}
CAMERAS = tuple(VIEWS)

_Z = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class Camera:
    """An orthographic camera: image axes ``right``, ``up`` and ``back`` (towards the viewer),
    the world point ``center`` at the image centre, and the scale ``pixels_per_m``."""

    name: str
    right: np.ndarray
    up: np.ndarray
    back: np.ndarray
    center: np.ndarray
    pixels_per_m: float
    width: int
    height: int

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pixel coordinates ``x, y`` and depth of world points ``(..., 3)``."""
        relative = np.asarray(points, dtype=float) - self.center
        x = relative @ self.right * self.pixels_per_m + 0.5 * self.width
        y = 0.5 * self.height - relative @ self.up * self.pixels_per_m
        return x, y, relative @ self.back

    def project_xy(self, points: np.ndarray) -> np.ndarray:
        """Pixel coordinates ``(..., 2)`` of world points ``(..., 3)``."""
        x, y, _ = self.project(points)
        return np.stack([x, y], axis=-1)

    def scaled(self, factor: int) -> Camera:
        """The same view on an image ``factor`` times larger (for supersampling)."""
        return replace(
            self, pixels_per_m=self.pixels_per_m * factor, width=self.width * factor, height=self.height * factor
        )


def view_axes(view: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(right, up, back) unit vectors of a named view."""
    if view not in VIEWS:
        raise unknown_name_error("camera", view, CAMERAS)
    azimuth, elevation = np.radians(VIEWS[view])
    back = np.array(
        [np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)]
    )
    right = np.cross(_Z, back)
    if np.linalg.norm(right) < 1e-9:  # looking straight down: x to the right
        right = np.array([1.0, 0.0, 0.0])
    right /= np.linalg.norm(right)
    up = np.cross(back, right)
    return right, up, back


def fit_camera(view: str, lower: np.ndarray, upper: np.ndarray, width: int, height: int, margin: float = 0.06) -> Camera:
    """A camera of the named view whose image holds the box ``[lower, upper]`` (world, m)
    with ``margin`` (a fraction of the image) free on every side."""
    right, up, back = view_axes(view)
    lower, upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    corners = np.array([[x, y, z] for x in (lower[0], upper[0]) for y in (lower[1], upper[1]) for z in (lower[2], upper[2])])
    center = 0.5 * (lower + upper)
    u, v = (corners - center) @ right, (corners - center) @ up
    extent_u, extent_v = max(u.max() - u.min(), 1e-3), max(v.max() - v.min(), 1e-3)
    usable = 1.0 - 2.0 * margin
    scale = min(usable * width / extent_u, usable * height / extent_v)
    # centre the box's projection, not its 3-D centre (they differ for oblique views)
    center = center + right * 0.5 * (u.max() + u.min()) + up * 0.5 * (v.max() + v.min())
    return Camera(view, right, up, back, center, float(scale), int(width), int(height))


def new_canvas(camera: Camera, background: tuple[int, int, int] = (255, 255, 255)) -> tuple[np.ndarray, np.ndarray]:
    """A colour image ``(H, W, 3)`` uint8 filled with ``background`` and its empty depth buffer."""
    color = np.empty((camera.height, camera.width, 3), dtype=np.uint8)
    color[:] = background
    return color, np.full((camera.height, camera.width), -np.inf)


def _group_offsets(counts: np.ndarray) -> tuple[np.ndarray, int]:
    """For groups of sizes ``counts`` laid end to end: each element's index in its group."""
    total = int(counts.sum())
    starts = np.cumsum(counts) - counts
    return np.arange(total) - np.repeat(starts, counts), total


def rasterize(
    camera: Camera,
    points: np.ndarray,
    faces: np.ndarray,
    face_colors: np.ndarray,
    color: np.ndarray,
    depth: np.ndarray,
    *,
    cull_back_faces: bool = True,
    depth_offset: float = 0.0,
) -> int:
    """Draw triangles into ``color``/``depth`` in place; return the number of fragments.

    ``points (V, 3)`` world vertices, ``faces (F, 3)`` indices, counter-clockwise seen from
    the front; ``face_colors (F, 3)`` uint8. With ``cull_back_faces`` triangles seen from
    behind are skipped (closed meshes: they are hidden anyway). ``depth_offset`` is added
    to every fragment's depth (to draw markings just above a surface).
    """
    x, y, z = camera.project(points)
    fx, fy, fz = x[faces], y[faces], z[faces]
    ex1, ey1, ez1 = fx[:, 1] - fx[:, 0], fy[:, 1] - fy[:, 0], fz[:, 1] - fz[:, 0]
    ex2, ey2, ez2 = fx[:, 2] - fx[:, 0], fy[:, 2] - fy[:, 0], fz[:, 2] - fz[:, 0]
    # normal of the triangle in (pixel x, pixel y, depth) space; its depth component is the
    # signed area, negative for counter-clockwise-in-the-world triangles (y points down)
    nx, ny, nz = ey1 * ez2 - ez1 * ey2, ez1 * ex2 - ex1 * ez2, ex1 * ey2 - ey1 * ex2
    width, height = camera.width, camera.height
    row_first = np.maximum(np.ceil(fy.min(axis=1) - 0.5), 0)
    row_last = np.minimum(np.floor(fy.max(axis=1) - 0.5), height - 1)
    drawn = (np.abs(nz) > 1e-12) & (row_last >= row_first) & (fx.max(axis=1) >= 0) & (fx.min(axis=1) <= width)
    if cull_back_faces:
        drawn &= nz < 0
    tri = np.flatnonzero(drawn)
    if tri.size == 0:
        return 0
    # depth on the triangle's plane: z = a x + b y + c
    a, b = -nx[tri] / nz[tri], -ny[tri] / nz[tri]
    c = fz[tri, 0] - a * fx[tri, 0] - b * fy[tri, 0]
    row_first, row_last = row_first[tri].astype(np.int64), row_last[tri].astype(np.int64)
    # one entry per (triangle, pixel row): the span of pixel centres inside the triangle
    rows_in, n_rows = _group_offsets(row_last - row_first + 1)
    owner = np.repeat(np.arange(tri.size), row_last - row_first + 1)
    row = row_first[owner] + rows_in
    yc = row + 0.5
    tx, ty = fx[tri][owner], fy[tri][owner]
    left = np.full(n_rows, np.inf)
    right = np.full(n_rows, -np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for i, j in ((0, 1), (1, 2), (2, 0)):
            ya, yb, xa, xb = ty[:, i], ty[:, j], tx[:, i], tx[:, j]
            crosses = (yc >= np.minimum(ya, yb)) & (yc <= np.maximum(ya, yb)) & (ya != yb)
            xc = xa + (yc - ya) * (xb - xa) / (yb - ya)
            left = np.where(crosses, np.minimum(left, xc), left)
            right = np.where(crosses, np.maximum(right, xc), right)
    first = np.maximum(np.ceil(left - 0.5), 0)
    last = np.minimum(np.floor(right - 0.5), width - 1)
    counts = np.where(np.isfinite(first) & np.isfinite(last), last - first + 1, 0).clip(min=0).astype(np.int64)
    first = np.where(counts > 0, first, 0).astype(np.int64)
    # one entry per covered pixel
    in_span, n_fragments = _group_offsets(counts)
    span = np.repeat(np.arange(n_rows), counts)
    px = first[span] + in_span
    py = row[span]
    t = owner[span]
    fragment_depth = a[t] * (px + 0.5) + b[t] * (py + 0.5) + c[t] + depth_offset
    pixel = py * width + px
    flat_depth = depth.reshape(-1)
    np.maximum.at(flat_depth, pixel, fragment_depth)
    visible = fragment_depth >= flat_depth[pixel]
    color.reshape(-1, 3)[pixel[visible]] = face_colors[tri[t[visible]]]
    return n_fragments


def front_faces(camera: Camera, points: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Mask of the faces seen from the front (counter-clockwise towards the viewer)."""
    tri = points[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return normal @ camera.back > 0.0


def shade(camera: Camera, points: np.ndarray, faces: np.ndarray, base_colors: np.ndarray) -> np.ndarray:
    """Flat Lambert shading of each face for a light over the viewer's left shoulder; uint8."""
    tri = points[faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True) + 1e-300
    light = 0.75 * camera.back + 0.55 * camera.up - 0.35 * camera.right
    light /= np.linalg.norm(light)
    intensity = 0.30 + 0.70 * np.clip(normal @ light, 0.0, 1.0)
    return (np.clip(base_colors * intensity[:, None], 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def draw_floor(
    camera: Camera,
    color: np.ndarray,
    depth: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    *,
    tile: float = 0.25,
    colors: tuple[tuple[int, int, int], tuple[int, int, int]] = ((236, 236, 232), (214, 216, 214)),
) -> None:
    """A checkered floor z = 0 over the rectangle ``lower[:2]..upper[:2]``, into the buffers.

    Each pixel's viewing ray (parallel to ``-back``) is intersected with the floor; pixels
    whose floor point lies outside the rectangle keep the background.
    """
    if abs(camera.back[2]) < 1e-6:  # looking horizontally: the floor is a line
        return
    h, w = camera.height, camera.width
    u = (np.arange(w) + 0.5 - 0.5 * w) / camera.pixels_per_m
    v = (0.5 * h - (np.arange(h) + 0.5)) / camera.pixels_per_m
    plane = camera.center + u[None, :, None] * camera.right + v[:, None, None] * camera.up
    s = plane[..., 2] / camera.back[2]  # move along -back by s to reach z = 0
    ground = plane - s[..., None] * camera.back
    inside = (
        (ground[..., 0] >= lower[0]) & (ground[..., 0] <= upper[0])
        & (ground[..., 1] >= lower[1]) & (ground[..., 1] <= upper[1])
    )
    checker = (np.floor(ground[..., 0] / tile) + np.floor(ground[..., 1] / tile)).astype(np.int64) % 2 == 0
    floor_color = np.where(checker[..., None], np.array(colors[0], np.uint8), np.array(colors[1], np.uint8))
    floor_depth = (plane - camera.center) @ camera.back - s
    color[inside] = floor_color[inside]
    depth[inside] = floor_depth[inside]
