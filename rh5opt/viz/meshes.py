"""The robot's visual meshes, read from its URDF with yourdfpy and placed by Pinocchio.

:func:`robot_meshes` loads every ``<visual>`` of every link of the URDF a robot was parsed
from (meshes through trimesh, boxes, cylinders and spheres as trimesh primitives), with the
visual's origin and scale applied, so that each :class:`VisualMesh` is expressed in its
link's frame. The links are then placed with Pinocchio's forward kinematics on the robot's
own model (:meth:`RobotMeshes.placements`): the model the motion was planned on, with its
free-flyer root and locked joints, so the drawing shows exactly the planned configuration.
URDF links are Pinocchio BODY frames of the same name.

The renderer (:mod:`rh5opt.viz.raster`) and the browser viewer (:mod:`rh5opt.viz.view`)
share these meshes. yourdfpy and trimesh come with the ``[viz]`` extra.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

from rh5opt.robots_registry import resolve_mesh_filename

#: Colour of visuals whose URDF gives none (RGB in [0, 1]).
DEFAULT_COLOR = (0.70, 0.70, 0.72)


@dataclass(frozen=True)
class VisualMesh:
    """One visual of one link: a triangle mesh in the link's frame.

    ``vertices (n, 3)`` in m, ``faces (m, 3)`` vertex indices (counter-clockwise seen from
    outside, as the mesh files have them), ``color (3,)`` RGB in [0, 1], ``frame_id`` the
    Pinocchio frame of the link.
    """

    link: str
    frame_id: int
    vertices: np.ndarray
    faces: np.ndarray
    color: np.ndarray


@dataclass(frozen=True)
class RobotMeshes:
    """All visuals of a robot, also concatenated into one vertex and one face array."""

    model: pin.Model
    visuals: tuple[VisualMesh, ...]
    vertices: np.ndarray  # (V, 3), each in its own link frame
    faces: np.ndarray  # (F, 3) into ``vertices``
    vertex_visual: np.ndarray  # (V,) index of the visual a vertex belongs to
    face_colors: np.ndarray  # (F, 3)
    #: Per visual, the centre and radius of a sphere holding it (link frame), for framing.
    centers: np.ndarray
    radii: np.ndarray

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    def placements(self, q: np.ndarray, data: Any = None) -> tuple[np.ndarray, np.ndarray]:
        """Rotations ``(n_visuals, 3, 3)`` and translations ``(n_visuals, 3)`` of the
        visuals' link frames in the world at configuration ``q`` (Pinocchio's convention)."""
        data = data if data is not None else self.model.createData()
        pin.framesForwardKinematics(self.model, data, np.asarray(q, dtype=float))
        rotations = np.empty((len(self.visuals), 3, 3))
        translations = np.empty((len(self.visuals), 3))
        for i, visual in enumerate(self.visuals):
            placement = data.oMf[visual.frame_id]
            rotations[i] = placement.rotation
            translations[i] = placement.translation
        return rotations, translations

    def world_vertices(self, q: np.ndarray, data: Any = None) -> np.ndarray:
        """Every vertex in world coordinates at configuration ``q``, ``(V, 3)``."""
        rotations, translations = self.placements(q, data)
        index = self.vertex_visual
        return np.einsum("nij,nj->ni", rotations[index], self.vertices) + translations[index]

    def bounds(self, qs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A box (lower, upper corner) holding the robot at every configuration of ``qs``."""
        data = self.model.createData()
        lower, upper = np.full(3, np.inf), np.full(3, -np.inf)
        for q in np.atleast_2d(qs):
            rotations, translations = self.placements(q, data)
            centers = np.einsum("nij,nj->ni", rotations, self.centers) + translations
            lower = np.minimum(lower, (centers - self.radii[:, None]).min(axis=0))
            upper = np.maximum(upper, (centers + self.radii[:, None]).max(axis=0))
        return lower, upper


def _primitive(geometry: Any):
    import trimesh

    if geometry.box is not None:
        return trimesh.creation.box(extents=geometry.box.size)
    if geometry.cylinder is not None:
        return trimesh.creation.cylinder(radius=geometry.cylinder.radius, height=geometry.cylinder.length)
    if geometry.sphere is not None:
        return trimesh.creation.icosphere(subdivisions=2, radius=geometry.sphere.radius)
    return None


def _load_geometry(geometry: Any, urdf_dir: Path):
    """A trimesh.Trimesh for one URDF geometry, or None if it has no surface to draw."""
    import trimesh

    if geometry.mesh is None:
        return _primitive(geometry)
    filename = resolve_mesh_filename(geometry.mesh.filename, urdf_dir)  # also package:// URIs
    mesh = trimesh.load(filename, force="mesh")
    scale = geometry.mesh.scale
    if scale is not None:
        mesh.apply_scale(np.broadcast_to(np.asarray(scale, dtype=float), (3,)))
    return mesh


def _material_colors(urdf: Any) -> dict[str, np.ndarray]:
    return {
        m.name: np.asarray(m.color.rgba[:3], dtype=float)
        for m in urdf.robot.materials
        if m.name and m.color is not None
    }


@functools.lru_cache(maxsize=4)
def _visual_meshes(urdf_path: str, mtime: float) -> tuple[tuple[str, np.ndarray, np.ndarray, np.ndarray], ...]:
    """(link, vertices in the link frame, faces, colour) of every visual of a URDF file."""
    import yourdfpy

    try:
        urdf = yourdfpy.URDF.load(urdf_path, build_scene_graph=False, load_meshes=False)
    except Exception as err:  # yourdfpy raises various errors for malformed files
        raise ValueError(f"cannot read the visuals of {urdf_path}: {err}") from err
    named = _material_colors(urdf)
    out = []
    for link in urdf.robot.links:
        for visual in link.visuals:
            mesh = _load_geometry(visual.geometry, Path(urdf_path).parent)
            if mesh is None or len(mesh.faces) == 0:
                continue
            origin = np.eye(4) if visual.origin is None else np.asarray(visual.origin, dtype=float)
            vertices = np.asarray(mesh.vertices, dtype=float) @ origin[:3, :3].T + origin[:3, 3]
            color = np.array(DEFAULT_COLOR)
            if visual.material is not None:
                if visual.material.color is not None:
                    color = np.asarray(visual.material.color.rgba[:3], dtype=float)
                elif visual.material.name in named:
                    color = named[visual.material.name]
            out.append((link.name, vertices, np.asarray(mesh.faces, dtype=np.int64), color))
    return tuple(out)


def robot_meshes(robot: Any) -> RobotMeshes:
    """The visual meshes of an ``rh5opt.robot.Robot``, placed by its Pinocchio model.

    Meshes are read once per URDF file and process (the RH5's 82 visuals, 330 k triangles,
    take about a second). Links of the URDF that the model lacks are left out; a robot
    without any visual is a ValueError.
    """
    path = Path(robot.urdf_path)
    if not path.is_file():
        raise ValueError(f"robot {robot.name!r}: its URDF {path} is not a file")
    model = robot.model
    visuals = []
    for link, vertices, faces, color in _visual_meshes(str(path), path.stat().st_mtime):
        if not model.existFrame(link):
            continue
        visuals.append(VisualMesh(link, model.getFrameId(link), vertices, faces, color))
    if not visuals:
        raise ValueError(f"robot {robot.name!r} ({path}) has no visual geometry to draw")
    sizes = np.array([len(v.vertices) for v in visuals])
    offsets = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    centers = np.array([0.5 * (v.vertices.min(axis=0) + v.vertices.max(axis=0)) for v in visuals])
    radii = np.array([np.linalg.norm(v.vertices - c, axis=1).max() for v, c in zip(visuals, centers, strict=True)])
    return RobotMeshes(
        model=model,
        visuals=tuple(visuals),
        vertices=np.concatenate([v.vertices for v in visuals]),
        faces=np.concatenate([v.faces + o for v, o in zip(visuals, offsets, strict=True)]),
        vertex_visual=np.repeat(np.arange(len(visuals)), sizes),
        face_colors=np.concatenate([np.broadcast_to(v.color, (len(v.faces), 3)) for v in visuals]),
        centers=centers,
        radii=radii,
    )
