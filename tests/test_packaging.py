"""A plain (non-editable) install of rh5opt carries its robot data and finds it.

The wheel is built from a copy of the source tree in a temporary folder (so the build leaves
nothing in the repository), with ``pip wheel --no-deps --no-build-isolation --no-index``:
no download, a few seconds.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
ROBOT_DATA = REPO / "robots" / "rh5"
_IGNORED = shutil.ignore_patterns("__pycache__", "*.pyc", "*.so", "*.o", "*.egg-info")


def _pip(*args: str, cwd: Path) -> None:
    env = {**os.environ, "PIP_DISABLE_PIP_VERSION_CHECK": "1", "PIP_NO_INPUT": "1"}
    done = subprocess.run(
        [sys.executable, "-m", "pip", *args], cwd=cwd, env=env, capture_output=True, text=True
    )
    assert done.returncode == 0, f"pip {' '.join(args)} failed:\n{done.stdout}\n{done.stderr}"


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("wheel")
    source = root / "source"
    source.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPO / name, source / name)
    for licence in REPO.glob("LICENSE*"):
        shutil.copy2(licence, source / licence.name)
    for folder in ("rh5opt", "robots", "problems"):
        shutil.copytree(REPO / folder, source / folder, ignore=_IGNORED)
    dist = root / "dist"
    _pip(
        "wheel",
        "--no-deps",
        "--no-build-isolation",
        "--no-index",
        "-q",
        "-w",
        str(dist),
        str(source),
        cwd=root,
    )
    (built,) = dist.glob("rh5opt-*.whl")
    return built


def test_wheel_contains_robot_data_and_every_module(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    data = "rh5opt/robots/rh5/"
    for relative in ("urdf/rh5.urdf", "limits.csv", "LICENSE", "README.md"):
        assert data + relative in names, relative
    for kernel in ("rh5opt/runtime/csrc/backward.c", "rh5opt/runtime/csrc/assembly.c",
                   "rh5opt/runtime/csrc/rollout.c", "rh5opt/runtime/csrc/rh5_runtime.h"):
        assert kernel in names, f"native kernel source {kernel} missing from the wheel"
    cases = sorted(p.name for p in (REPO / "problems").glob("*.toml"))
    assert cases and all(f"rh5opt/problems/{c}" in names for c in cases), "case files missing"
    meshes = sorted(p.name for p in (ROBOT_DATA / "meshes").glob("*.STL"))
    assert len(meshes) == 69
    missing = [m for m in meshes if f"{data}meshes/{m}" not in names]
    assert not missing, f"meshes missing from the wheel: {missing}"
    # Every mesh the URDF references (as ../meshes/NAME.STL) ships beside it.
    referenced = set(
        re.findall(r'filename="([^"]+)"', (ROBOT_DATA / "urdf" / "rh5.urdf").read_text())
    )
    assert referenced
    for reference in referenced:
        resolved = os.path.normpath(f"{data}urdf/{reference}")
        assert resolved in names, reference
    # A Python module left out of [tool.setuptools] packages would be missing here only.
    modules = sorted(
        p.relative_to(REPO).as_posix()
        for p in (REPO / "rh5opt").rglob("*.py")
        if "__pycache__" not in p.parts
    )
    left_out = [m for m in modules if m not in names]
    assert not left_out, (
        f"add their packages to pyproject.toml [tool.setuptools] packages: {left_out}"
    )
    entry_points = next(n for n in names if n.endswith(".dist-info/entry_points.txt"))
    text = zipfile.ZipFile(wheel).read(entry_points).decode()
    assert re.search(r"^rh5opt = rh5opt\.cli:main$", text, re.MULTILINE)


def test_installed_wheel_loads_rh5_from_its_package_data(wheel, tmp_path):
    target = tmp_path / "site"
    _pip(
        "install",
        "--no-deps",
        "--no-index",
        "-q",
        "--target",
        str(target),
        str(wheel),
        cwd=tmp_path,
    )
    script = (
        "import rh5opt, sys\n"
        "robot = rh5opt.load_robot('rh5', variant='fixed-arms')\n"
        "print(rh5opt.__file__)\n"
        "print(robot.urdf_path)\n"
        "print(robot.nv)\n"
    )
    env = {**os.environ, "PYTHONPATH": str(target)}
    done = subprocess.run(
        [sys.executable, "-c", script], cwd=tmp_path, env=env, capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr
    module, urdf, nv = done.stdout.split()
    assert Path(module).is_relative_to(target)
    assert Path(urdf) == target / "rh5opt" / "robots" / "rh5" / "urdf" / "rh5.urdf"
    assert nv == "21"


def test_readme_starts_with_the_commands_and_ci_runs_the_test_command():
    readme = (REPO / "README.md").read_text().splitlines()
    first_block = readme[readme.index("```bash") + 1 :]
    first_block = first_block[: first_block.index("```")]
    assert [line for line in readme[: readme.index("```bash")] if line.strip()] == ["# rh5opt"]
    assert first_block == [
        "pip install -e . && rh5opt solve walk-dynamic",
        'pip install -e ".[test]" && python -m pytest -q',
    ]
    ci = (REPO / ".ci" / "run").read_text().splitlines()
    assert ci[0] == "#!/usr/bin/env bash" and "set -euo pipefail" in ci
    assert ci[-1] == first_block[1]
