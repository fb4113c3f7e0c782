"""rh5opt animate: the software renderer, the mesh placement, frame sampling, GIF/MP4 files
and the command's bad-input errors.

Oracles: analytic pixel areas for the rasterizer, yourdfpy's own forward kinematics for the
placement of the meshes by Pinocchio, the solution's knots for the sampling.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import imageio_ffmpeg
import numpy as np
import pinocchio as pin
import pytest
import yourdfpy
from PIL import Image

from rh5opt.cli import main
from rh5opt.robot import load_robot
from rh5opt.results.solution import Solution
from rh5opt.viz.animate import animate, prepare, render_frames
from rh5opt.report import load_result
from rh5opt.viz.meshes import robot_meshes
from rh5opt.viz.motion import frame_times, plan_track
from rh5opt.viz.raster import Camera, fit_camera, new_canvas, rasterize, view_axes

from .viz_support import short_result


@pytest.fixture(scope="module")
def result() -> Path:
    return short_result()


def _top_camera(ppm: float = 100.0, size: int = 200) -> Camera:
    right, up, back = view_axes("top")
    return Camera("top", right, up, back, np.zeros(3), ppm, size, size)


def _square(x0: float, y0: float, side: float, z: float) -> tuple[np.ndarray, np.ndarray]:
    points = np.array([[x0, y0, z], [x0 + side, y0, z], [x0 + side, y0 + side, z], [x0, y0 + side, z]])
    return points, np.array([[0, 1, 2], [0, 2, 3]])  # counter-clockwise seen from above


def test_rasterizer_covers_the_exact_area_and_keeps_the_nearest_surface() -> None:
    camera = _top_camera()
    color, depth = new_canvas(camera, (0, 0, 0))
    points, faces = _square(-0.3, -0.2, 0.5, 0.0)
    count = rasterize(camera, points, faces, np.array([[255, 0, 0]] * 2, np.uint8), color, depth)
    # 0.5 m at 100 px/m, pixel centres on half-integers: exactly 50 x 50 pixels, no double count
    assert count == 2500 + 50  # the shared diagonal's pixel centres belong to both triangles
    assert int((color[..., 0] == 255).sum()) == 2500
    # the covered block is where the square projects: columns 70..119 (x), rows 70..119 (y up)
    rows, cols = np.nonzero(color[..., 0] == 255)
    assert (cols.min(), cols.max(), rows.min(), rows.max()) == (70, 119, 70, 119)
    # a second square above the first wins where they overlap, drawn before or after it
    for order in ((0, 1), (1, 0)):
        color, depth = new_canvas(camera, (0, 0, 0))
        squares = [(_square(-0.3, -0.2, 0.5, 0.0), (255, 0, 0)), (_square(0.0, 0.0, 0.5, 0.1), (0, 255, 0))]
        for i in order:
            (p, f), rgb = squares[i]
            rasterize(camera, p, f, np.array([rgb] * 2, np.uint8), color, depth)
        assert int((color[..., 1] == 255).sum()) == 2500
        assert int((color[..., 0] == 255).sum()) == 2500 - 20 * 30  # the red square minus the overlap
    # a square seen from below is culled; without culling it is drawn
    color, depth = new_canvas(camera, (0, 0, 0))
    points, faces = _square(-0.3, -0.2, 0.5, 0.0)
    assert rasterize(camera, points, faces[:, ::-1], np.array([[9, 9, 9]] * 2, np.uint8), color, depth) == 0
    assert rasterize(camera, points, faces[:, ::-1], np.array([[9, 9, 9]] * 2, np.uint8), color, depth,
                     cull_back_faces=False) > 0


def test_cameras_frame_the_box_and_bad_names_list_the_valid_ones() -> None:
    lower, upper = np.array([0.0, -0.2, 0.0]), np.array([0.8, 0.2, 2.0])
    for view in ("side", "front", "top", "iso"):
        camera = fit_camera(view, lower, upper, 320, 240, margin=0.05)
        corners = np.array([[x, y, z] for x in (0, 0.8) for y in (-0.2, 0.2) for z in (0, 2.0)])
        xy = camera.project_xy(corners)
        assert xy.min() >= 0.05 * 240 - 1e-6 and xy[:, 0].max() <= 320 - 16 + 1e-6 and xy[:, 1].max() <= 240 - 12 + 1e-6
        # the box touches the margin on at least one side
        assert np.isclose(xy[:, 0].min(), 16) or np.isclose(xy[:, 1].min(), 12)
    right, up, back = view_axes("side")
    assert np.allclose(right, [1, 0, 0]) and up[2] > 0.9  # walking along +x goes to the right
    with pytest.raises(ValueError, match="unknown camera 'sid'; did you mean 'side'.*'front', 'top', 'iso'"):
        view_axes("sid")


def test_meshes_are_placed_as_yourdfpy_places_them() -> None:
    """Pinocchio's link placements (reduced model, free flyer, locked joints) against yourdfpy's
    forward kinematics of the same URDF at the same joint values."""
    robot = load_robot("rh5", variant="fixed-arms")
    meshes = robot_meshes(robot)
    assert len(meshes.visuals) > 50 and meshes.n_faces > 100_000
    rng = np.random.default_rng(3)
    model = robot.model
    q = pin.randomConfiguration(model, -np.ones(model.nq), np.ones(model.nq))
    q[:3] = rng.normal(size=3)
    q[3:7] = pin.Quaternion(pin.SE3.Random().rotation).coeffs()
    urdf = yourdfpy.URDF.load(str(robot.urdf_path), build_scene_graph=True, load_meshes=False)
    values = dict(robot.locked_posture)
    for j in range(2, model.njoints):
        values[model.names[j]] = float(q[model.idx_qs[j]])
    urdf.update_cfg(np.array([values.get(name, 0.0) for name in urdf.actuated_joint_names]))
    base = pin.XYZQUATToSE3(q[:7]).homogeneous  # the root link sits on the free flyer
    rotations, translations = meshes.placements(q)
    for visual, rotation, translation in zip(meshes.visuals, rotations, translations, strict=True):
        expected = base @ urdf.get_transform(visual.link, urdf.base_link)
        assert np.allclose(rotation, expected[:3, :3], atol=1e-9), visual.link
        assert np.allclose(translation, expected[:3, 3], atol=1e-9), visual.link


def test_frames_sample_the_plan_at_its_knots(result: Path) -> None:
    loaded = load_result(result)
    solution, model = loaded.solution, loaded.robot.model
    times = frame_times(solution.duration, 10.0)
    assert len(times) >= solution.duration * 10 and times[-1] <= solution.duration + 1e-12
    cops = np.zeros((solution.n_knots, solution.n_soles, 3))
    knots = [0, 5, solution.n_knots - 1]
    track = plan_track(solution, model, cops, solution.times[knots])
    for n, k in enumerate(knots):
        assert np.allclose(track.qs[n], solution.xs[k, : model.nq], atol=1e-12)
    impulse = solution.knot_kinds.index("impulse")
    at_impact = plan_track(solution, model, cops, solution.times[[impulse]])
    assert at_impact.contacts[0].all()  # the post-impact knot: both feet down
    half = 0.5 * (solution.times[3] + solution.times[4])
    mid = plan_track(solution, model, cops, np.array([half]))
    q3, q4 = solution.xs[3, : model.nq], solution.xs[4, : model.nq]
    assert np.allclose(mid.qs[0], pin.interpolate(model, q3, q4, 0.5), atol=1e-12)
    assert np.allclose(mid.forces[0], np.nan_to_num(solution.wrenches[3, :, :3]) * solution.contacts[3][:, None])


def _read_mp4(path: Path) -> tuple[dict, np.ndarray]:
    reader = imageio_ffmpeg.read_frames(str(path))
    meta = next(reader)
    width, height = meta["size"]
    frames = np.array([np.frombuffer(f, np.uint8).reshape(height, width, 3) for f in reader])
    return meta, frames


def test_gif_and_mp4_show_the_moving_robot_with_a_time_stamp(result: Path, tmp_path: Path) -> None:
    solution = Solution.load(result / "solution.npz")
    fps = 10.0
    gif = animate(result, tmp_path / "walk.gif", fps=fps, size=(160, 120), camera="iso")
    expected = int(np.floor(solution.duration * fps + 1e-9)) + 1
    assert gif.frames == expected >= solution.duration * fps
    with Image.open(gif.path) as image:
        assert image.n_frames == expected
        delays, frames = [], []
        for i in range(image.n_frames):
            image.seek(i)
            delays.append(image.info["duration"])
            frames.append(np.asarray(image.convert("RGB")))
    assert sum(delays) == pytest.approx(1000 * expected / fps, abs=10)
    frames = np.array(frames)
    assert frames.shape == (expected, 120, 160, 3)
    # not blank: the robot covers part of every frame (dark shaded pixels; the floor is light)
    robot_pixels = (frames.mean(axis=3) < 170).reshape(expected, -1).mean(axis=1)
    assert robot_pixels.min() > 0.02
    # the robot moves: consecutive frames differ below the captions
    assert all(np.abs(frames[i + 1, 30:].astype(int) - frames[i, 30:]).sum() > 0 for i in range(expected - 1))
    # the time stamp changes from frame to frame in the caption strip
    assert all((frames[i + 1, :14, :100] != frames[i, :14, :100]).any() for i in range(expected - 1))

    mp4 = animate(result, tmp_path / "walk.mp4", fps=fps, size=(160, 120), overlays="none")
    meta, video = _read_mp4(mp4.path)
    assert meta["fps"] == pytest.approx(fps) and tuple(meta["size"]) == (160, 120)
    assert len(video) == expected == mp4.frames
    assert (video.mean(axis=3) < 170).reshape(expected, -1).mean(axis=1).min() > 0.01
    assert np.abs(video[-1].astype(int) - video[0]).mean() > 0.5


def test_an_empty_scene_differs_from_one_with_the_robot(result: Path) -> None:
    loaded = load_result(result)
    panels, _ = prepare(loaded, fps=5, camera="side", overlays=(), size=(160, 120), with_sim=None)
    renderer, track, _ = panels[0]
    with_robot = next(render_frames(panels, [0]))
    empty = renderer._base[0][:: renderer.supersample, :: renderer.supersample]
    assert (np.abs(with_robot.astype(int) - empty).sum(axis=2) > 30).mean() > 0.05


def test_simulation_beside_the_plan(result: Path, tmp_path: Path) -> None:
    """The right panel draws the simulation's log, not the plan. The "simulation" is the
    plan at 1 kHz drifted by 5 cm forward; the oracle is the plan's own panel renderer
    drawing the plan's frames moved by those 5 cm (no overlays: the robot alone), which
    the simulation's panel must equal pixel for pixel, where the frames drawn unmoved
    differ (the contacts, forces and CoPs drawn are the log's in both)."""
    from dataclasses import replace

    from rh5opt.viz.animate import prepare

    folder = tmp_path / "result"
    shutil.copytree(result, folder)
    sim = folder / "sim-fake"
    sim.mkdir()
    loaded = load_result(folder)
    solution = loaded.solution
    t = frame_times(solution.duration, 1000.0)
    log = plan_track(solution, loaded.robot.model, np.zeros((solution.n_knots, 2, 3)), t)
    q = log.qs.copy()
    q[:, 0] += 0.05
    wrenches = np.concatenate([log.forces, np.zeros_like(log.forces)], axis=2)
    np.savez(sim / "log.npz", t=t, q=q, wrenches=wrenches, contacts=log.contacts)
    out = animate(folder, tmp_path / "both.gif", fps=5, size=(160, 120), with_sim="fake")
    assert out.size == (2 * 160 + 4, 120)

    panels, _ = prepare(load_result(folder), fps=5, camera="side", overlays=(), size=(160, 120),
                        with_sim="fake")
    (plan_renderer, plan, _), (sim_renderer, simulated, label) = panels
    moved = np.array(plan.qs)
    moved[:, 0] += 0.05
    assert np.array_equal(simulated.times, plan.times)
    for n in range(plan.n_frames):  # 3 frames
        drawn = sim_renderer.render(simulated, n, label).astype(int)
        oracle = plan_renderer.render(replace(simulated, qs=moved), n, label).astype(int)
        unmoved = plan_renderer.render(replace(simulated, qs=plan.qs), n, label).astype(int)
        assert np.array_equal(drawn, oracle), n
        # the unmoved robot differs visibly (measured: 1154-1212 pixels of 19 200)
        assert (np.abs(drawn - unmoved).sum(axis=2) > 30).sum() > 500, n

    assert main(["animate", str(folder), "--out", str(tmp_path / "x.gif"), "--with-sim", "mujoco"]) == 2


def test_bad_input_is_a_clear_error_with_exit_status_2(result: Path, tmp_path: Path, capsys) -> None:
    out = str(tmp_path / "a.gif")
    cases = [
        (["--camera", "sidee"], "unknown camera 'sidee'; did you mean 'side'? Valid camera names (4): 'side', 'front', 'top', 'iso'"),
        (["--overlay", "com,force"], "unknown overlay 'force'; did you mean 'forces'?"),
        (["--overlay", "grid"], "Valid overlay names (6): 'com', 'cop', 'forces', 'footprints', 'all', 'none'"),
        (["--fps", "0"], "fps must be a number in (0, 240]"),
        (["--size", "161x120"], "frame size must be even numbers"),
    ]
    for extra, message in cases:
        assert main(["animate", str(result), "--out", out, *extra]) == 2, extra
        err = capsys.readouterr().err
        assert err.startswith("rh5opt: error:") and message in err, (extra, err)
    assert main(["animate", str(result), "--out", str(tmp_path / "a.avi")]) == 2
    assert "extension '.avi' is not one of .gif, .mp4" in capsys.readouterr().err
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(["animate", str(empty), "--out", out]) == 2
    assert f"{empty} holds no solution.npz" in capsys.readouterr().err
    assert main(["animate", str(tmp_path / "missing"), "--out", out]) == 2
    assert "no result directory or solution file" in capsys.readouterr().err
    assert not list(tmp_path.glob("*.gif")) and not list(tmp_path.glob(".a.gif*"))


def test_the_simulation_helpers_log_layout_is_read(result: Path, tmp_path: Path) -> None:
    """sim_log.npz: q of the whole robot (all 32 joints, by name), wrenches per step."""
    from rh5opt.viz.simlog import load_sim_log

    loaded = load_result(result)
    model = loaded.robot.model
    solution = loaded.solution
    whole = load_robot("rh5")  # every joint
    t = frame_times(solution.duration, 100.0)
    plan = plan_track(solution, model, np.zeros((solution.n_knots, 2, 3)), t)
    names = [whole.model.names[j] for j in range(2, whole.model.njoints)]
    q = np.tile(whole.q0, (t.size, 1))
    q[:, :7] = plan.qs[:, :7]
    for j in range(2, model.njoints):
        q[:, 7 + names.index(model.names[j])] = plan.qs[:, model.idx_qs[j]]
    wrench = np.concatenate([plan.forces, np.zeros_like(plan.forces)], axis=2)[:-1]
    (tmp_path / "sim-mujoco").mkdir()
    np.savez(tmp_path / "sim-mujoco" / "sim_log.npz", t=t, q=q, joint_names=np.array(names),
             foot_wrench=wrench, foot_contacts=plan.contacts[:-1].astype(int) * 4)
    log = load_sim_log(tmp_path / "sim-mujoco" / "sim_log.npz", model)
    assert log.engine == "mujoco"
    assert np.allclose(log.q, plan.qs, atol=1e-12)
    assert np.array_equal(log.contacts, np.concatenate([plan.contacts[:-1], plan.contacts[-2:-1]]))
    assert log.wrenches.shape == (t.size, 2, 6)
    with pytest.raises(ValueError, match="names no joint_names"):
        np.savez(tmp_path / "sim-mujoco" / "sim_log.npz", t=t, q=q)
        load_sim_log(tmp_path / "sim-mujoco" / "sim_log.npz", model)


def test_a_surface_box_is_drawn_where_it_stands_with_its_top_face_seen_from_above() -> None:
    """A plan's declared surface (a 0.5 m x 0.3 m platform 0.1 m high) is drawn as a shaded
    box: seen from above exactly its top face's 50 x 30 pixels are covered (100 px/m), in
    the surface colour; a box turned upside down about x covers the same pixels (all six
    faces are closed and outward), one in front of the other by depth."""
    from rh5opt.sim.model import surface_box
    from rh5opt.phases import Surface
    from rh5opt.viz.frames import BACKGROUND, SURFACE_RGB, box_corners, draw_box

    camera = _top_camera()
    platform = Surface("platform", 0.10, (0.0, 0.0, 1.0), (0.05, 0.05), (0.5, 0.3))
    center, half, rotation = surface_box(platform)
    corners = box_corners(center, half, rotation)
    assert np.allclose(corners.max(axis=0), [0.30, 0.20, 0.10]) and np.allclose(corners.min(axis=0), [-0.20, -0.10, 0.0])
    color, depth = new_canvas(camera, BACKGROUND)
    draw_box(camera, corners, color, depth)
    covered = np.any(color != np.array(BACKGROUND, np.uint8), axis=2)
    rows, cols = np.nonzero(covered)
    assert covered.sum() == 50 * 30 and (cols.min(), cols.max()) == (80, 129) and (rows.min(), rows.max()) == (80, 109)  # rows grow downwards: y = 0.2 m is row 80
    top = color[100, 100].astype(float) / 255.0
    assert np.allclose(top / top.max(), np.array(SURFACE_RGB) / max(SURFACE_RGB), atol=0.02)  # shaded surface colour
    flipped = box_corners(center, half, rotation @ np.diag([1.0, -1.0, -1.0]))
    color2, depth2 = new_canvas(camera, BACKGROUND)
    draw_box(camera, flipped, color2, depth2)
    assert np.array_equal(np.any(color2 != np.array(BACKGROUND, np.uint8), axis=2), covered)
