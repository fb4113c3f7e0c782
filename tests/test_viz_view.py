"""rh5opt view: the viser server serves the page and the robot's scene, follows the time
slider, shows a simulation beside the plan, listens on loopback by default, and (where
Debian's Chromium is installed) renders the robot in a headless browser.

Oracle for the poses sent to the browser: the meshes' placements by Pinocchio's forward
kinematics (themselves checked against yourdfpy in test_viz_animate.py).
"""

from __future__ import annotations

import io
import os
import shutil
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from rh5opt.cli import main
from rh5opt.report import load_result
from rh5opt.viz.meshes import robot_meshes
from rh5opt.viz.motion import frame_times, plan_track
from rh5opt.viz.view import SIDE_BY_SIDE_M, VIEW_FPS, view

from .viz_support import REPLAY_DONE, Chromium, short_result, viser_messages


@pytest.fixture(scope="module")
def result() -> Path:
    return short_result()


@pytest.fixture(scope="module")
def viewer(result: Path):
    running = view(result, port=0)
    yield running
    running.stop()


def _poses(messages: list[dict], prefix: str) -> dict[str, np.ndarray]:
    """The last position sent for each node under ``prefix``."""
    out = {}
    for m in messages:
        if m.get("type") == "SetPositionMessage" and m["name"].startswith(prefix):
            out[m["name"]] = np.array(m["position"])
    return out


def test_the_page_and_the_robot_scene_are_served(viewer, result: Path) -> None:
    assert viewer.host == "127.0.0.1" and viewer.url == f"http://127.0.0.1:{viewer.port}/"
    with urllib.request.urlopen(viewer.url, timeout=20) as reply:
        assert reply.status == 200
        page = reply.read().decode()
    assert "<html" in page.lower() and "viser" in page.lower()

    loaded = load_result(result)
    meshes = robot_meshes(loaded.robot)
    messages, binary = viser_messages(viewer.port)
    mesh_nodes = [m["name"] for m in messages if m.get("type") == "MeshMessage"]
    assert len(mesh_nodes) == len(meshes.visuals) and all(n.startswith("/plan/robot/") for n in mesh_nodes)
    # every vertex and face array reached the client (float32 vertices, uint32 faces)
    assert binary >= 12 * (len(meshes.vertices) + len(meshes.faces))
    # the poses of the meshes are the plan's at t = 0
    rotations, translations = meshes.placements(loaded.solution.xs[0, : loaded.robot.model.nq])
    poses = _poses(messages, "/plan/robot/")
    for name, translation in zip(sorted(mesh_nodes), translations[np.argsort(mesh_nodes)], strict=True):
        assert np.allclose(poses[name], translation, atol=1e-9), name
    sliders = [m for m in messages if m.get("type") == "GuiSliderMessage"]
    assert sliders and sliders[0]["props"]["label"] == "time (s)"
    assert sliders[0]["props"]["max"] == pytest.approx(loaded.solution.duration, abs=1e-6)
    types = {m.get("type") for m in messages}
    assert {"IcosphereMessage", "ArrowMessage", "LineSegmentsMessage", "GridMessage"} <= types


def test_the_scene_follows_the_time_slider(viewer, result: Path) -> None:
    loaded = load_result(result)
    solution, model = loaded.solution, loaded.robot.model
    meshes = robot_meshes(loaded.robot)
    t = 0.31
    viewer.set_time(t)
    messages, _ = viser_messages(viewer.port)
    times = frame_times(solution.duration, VIEW_FPS, include_end=True)
    n = int(np.argmin(np.abs(times - t)))
    track = plan_track(solution, model, np.zeros((solution.n_knots, 2, 3)), times[[n]])
    _, translations = meshes.placements(track.qs[0])
    poses = _poses(messages, "/plan/robot/")
    names = sorted(poses)
    assert np.allclose(np.array([poses[k] for k in names]), translations, atol=1e-9)
    com = _poses(messages, "/plan/overlays/com")["/plan/overlays/com"]
    assert np.allclose(com, track.com[0], atol=1e-9)
    viewer.set_time(0.0)


def test_a_simulation_stands_beside_the_plan(result: Path, tmp_path: Path) -> None:
    folder = tmp_path / "result"
    shutil.copytree(result, folder)
    loaded = load_result(folder)
    solution = loaded.solution
    t = frame_times(solution.duration, 1000.0)
    log = plan_track(solution, loaded.robot.model, np.zeros((solution.n_knots, 2, 3)), t)
    (folder / "sim-fake").mkdir()
    np.savez(folder / "sim-fake" / "log.npz", t=t, q=log.qs)
    running = view(folder, port=0)  # every simulation found is shown
    try:
        messages, _ = viser_messages(running.port)
    finally:
        running.stop()
    plan, sim = _poses(messages, "/plan/robot/"), _poses(messages, "/sim-fake/robot/")
    assert len(sim) == len(plan) > 0
    for name, position in plan.items():
        other = sim[name.replace("/plan/", "/sim-fake/")]
        assert np.allclose(other - position, [0.0, -SIDE_BY_SIDE_M, 0.0], atol=1e-9)
    labels = [m["props"]["text"] for m in messages if m.get("type") == "LabelMessage"]
    assert labels == ["plan", "simulation (fake)"]

    assert main(["view", str(folder), "--port", "0", "--with-sim", "mujoco"]) == 2


def test_the_command_serves_until_interrupted(result: Path, tmp_path: Path, capsys) -> None:
    process = subprocess.Popen(
        [sys.executable, "-m", "rh5opt.cli", "view", str(result), "--port", "0"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        url = None
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and url is None:
            line = process.stdout.readline()
            if not line:
                break
            if line.startswith("rh5opt view: http://127.0.0.1:"):
                url = line.split()[2]
        assert url is not None, process.stderr.read() if process.poll() is not None else "no URL printed"
        with urllib.request.urlopen(url, timeout=20) as reply:
            assert reply.status == 200
    finally:
        process.send_signal(2)  # Ctrl-C
        assert process.wait(timeout=30) == 0
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["view", str(empty)]) == 2
    assert "holds no solution.npz" in capsys.readouterr().err
    assert main(["view", str(result), "--port", "70000"]) == 2
    assert "--port must be in 0..65535" in capsys.readouterr().err


CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
#: Set by .ci/run: there the browser test must run (a missing browser fails it, not skips).
REQUIRE_BROWSER_ENV = "RH5OPT_REQUIRE_BROWSER"
#: The one line the test run prints when this test is skipped (tests/conftest.py).
BROWSER_SKIP_REASON = ("Debian's chromium is not installed: the browser viewer's screenshot "
                       "test was skipped (`apt-get install chromium` runs it; .ci/run installs it)")


def test_headless_chromium_shows_the_robot(viewer) -> None:
    if CHROMIUM is None:
        if os.environ.get(REQUIRE_BROWSER_ENV):
            pytest.fail(f"{REQUIRE_BROWSER_ENV} is set but no chromium is on PATH")
        pytest.skip(BROWSER_SKIP_REASON)
    browser = Chromium(CHROMIUM, 1024, 720)
    try:
        browser.open(viewer.url)
        browser.wait_for_messages(lambda seen: any(m.get("type") == REPLAY_DONE for m in seen))
        with_robot = np.asarray(Image.open(io.BytesIO(browser.settled_screenshot())).convert("RGB")).astype(int)
        hidden = {h.name for h in viewer.panels[0].meshes}
        for handle in viewer.panels[0].meshes:
            handle.visible = False
        browser.wait_for_messages(lambda seen: hidden <= {  # every mesh hidden in the page
            m["name"] for m in seen if m.get("type") == "SetSceneNodeVisibilityMessage" and not m["visible"]})
        without = np.asarray(Image.open(io.BytesIO(browser.settled_screenshot())).convert("RGB")).astype(int)
    finally:
        for handle in viewer.panels[0].meshes:
            handle.visible = True
        browser.close()
    assert with_robot.shape == without.shape == (720, 1024, 3)
    scene = slice(0, 600)  # columns left of viser's control panel
    changed = np.abs(with_robot[:, scene] - without[:, scene]).sum(axis=2) > 40
    assert changed.mean() > 0.01, f"only {changed.mean():.4f} of the scene changed with the robot shown"
    # the robot is shaded grey: the changed pixels are darker than the empty floor there
    assert with_robot[:, scene][changed].mean() < without[:, scene][changed].mean() - 10
    assert without[:, scene].std() > 1.0  # not a blank page: the floor grid is drawn
