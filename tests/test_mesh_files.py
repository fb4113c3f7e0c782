"""Mesh file names of URDFs: relative paths, ``file://`` and ROS ``package://`` URIs
(:func:`rh5opt.robots_registry.resolve_mesh_filename`), as the simulators, the viewer and the
animation read them; example-robot-data's robots name every mesh by ``package://``."""

from __future__ import annotations

from pathlib import Path

import pytest

from rh5opt.robot import load_robot
from rh5opt.robots_registry import package_search_roots, resolve_mesh_filename


@pytest.fixture
def packages(tmp_path: Path, monkeypatch) -> Path:
    """A folder of ROS packages on ROS_PACKAGE_PATH: my_robot/meshes/foot.stl."""
    mesh = tmp_path / "src" / "my_robot" / "meshes" / "foot.stl"
    mesh.parent.mkdir(parents=True)
    mesh.write_text("solid foot\nendsolid foot\n")
    monkeypatch.setenv("ROS_PACKAGE_PATH", str(tmp_path / "src"))
    monkeypatch.delenv("AMENT_PREFIX_PATH", raising=False)
    return tmp_path


def test_package_uri_is_found_on_ros_package_path(packages: Path) -> None:
    urdf_dir = packages / "elsewhere"
    expected = (packages / "src" / "my_robot" / "meshes" / "foot.stl").resolve()
    assert resolve_mesh_filename("package://my_robot/meshes/foot.stl", urdf_dir) == expected
    assert package_search_roots()[0] == packages / "src"


def test_package_uri_is_found_above_the_urdf(tmp_path: Path, monkeypatch) -> None:
    """No search path: the folder above the URDF named as the package (a source checkout)."""
    monkeypatch.delenv("ROS_PACKAGE_PATH", raising=False)
    monkeypatch.delenv("AMENT_PREFIX_PATH", raising=False)
    mesh = tmp_path / "robot_pkg" / "meshes" / "a.stl"
    mesh.parent.mkdir(parents=True)
    mesh.write_text("solid a\nendsolid a\n")
    urdf_dir = tmp_path / "robot_pkg" / "urdf"
    assert resolve_mesh_filename("package://robot_pkg/meshes/a.stl", urdf_dir) == mesh.resolve()


def test_relative_and_file_uri(tmp_path: Path) -> None:
    mesh = tmp_path / "meshes" / "b.stl"
    mesh.parent.mkdir()
    mesh.write_text("solid b\nendsolid b\n")
    urdf_dir = tmp_path / "urdf"
    urdf_dir.mkdir()
    assert resolve_mesh_filename("../meshes/b.stl", urdf_dir) == mesh.resolve()
    assert resolve_mesh_filename(f"file://{mesh}", urdf_dir) == mesh.resolve()


def test_unknown_package_says_where_it_looked(packages: Path) -> None:
    with pytest.raises(ValueError, match=r"package 'no_such_pkg' was not found \(looked in: .*src/no_such_pkg/m\.stl.*ROS_PACKAGE_PATH"):
        resolve_mesh_filename("package://no_such_pkg/m.stl", packages / "urdf")
    with pytest.raises(ValueError, match=r"names the mesh 'missing\.stl', which is not a file"):
        resolve_mesh_filename("missing.stl", packages)


def test_talos_visuals_are_read_through_package_uris() -> None:
    """The viewer's and animation's meshes of an example-robot-data robot: every visual of
    the links its model has (TALOS' legs: the base and 12 leg links)."""
    from rh5opt.viz.meshes import robot_meshes

    meshes = robot_meshes(load_robot("talos_legs"))
    links = {v.link for v in meshes.visuals}
    assert "base_link" in links and "leg_left_6_link" in links and "torso_2_link" not in links
    assert len(meshes.faces) > 1000
