"""Outputs of a solution: the 1 kHz trajectory file, the figures and the report.

The trajectory file must reproduce the knot values at the knot times (to 1e-12, i.e.
rounding of the spline evaluation), keep the base quaternion unit-norm (to 1e-12), have
duration·1000 + 1 rows, and follow the documented rules at impacts and lift-offs.
"""

from __future__ import annotations

import json
import sys
import types
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pinocchio as pin
import pytest
from scipy.spatial.transform import Rotation

from rh5opt.results.trajectory import export_trajectory, resample, write_trajectory
from rh5opt.plots import FIGURE_NAMES
from rh5opt.report import report, write_outputs
from rh5opt.results.solution import Solution

URDF = Path(__file__).resolve().parents[1] / "robots" / "rh5" / "urdf" / "rh5.urdf"
SOLES = ("FL_SupportCenter", "FR_SupportCenter")
IMPULSE_KNOT = 20
VELOCITY_JUMP = 2.0


@pytest.fixture(scope="module")
def robot() -> SimpleNamespace:
    """RH5 with arms and head locked, shaped like an rh5opt.robot.Robot."""
    full = pin.buildModelFromUrdf(str(URDF), pin.JointModelFreeFlyer())
    locked = [full.getJointId(n) for n in full.names[2:] if n.startswith(("AL", "AR", "Head"))]
    model = pin.buildReducedModel(full, locked, pin.neutral(full))
    joints = [model.names[j] for j in range(2, model.njoints)]
    return SimpleNamespace(
        model=model,
        soles=SOLES,
        contact_frame_names=SOLES,
        foot_size=(0.20, 0.08),
        actuated_joints=joints,
        lower_position_limit=model.lowerPositionLimit,
        upper_position_limit=model.upperPositionLimit,
        velocity_limit=model.velocityLimit,
        effort_limit=model.effortLimit,
    )


def jump_like_solution(robot: SimpleNamespace, yaw_rate: float = 0.8) -> Solution:
    """10 knots on both feet, 10 in flight, an impulse on both, 10 on both feet (the last,
    terminal, without forces): dt = 10 ms, duration 0.29 s."""
    model = robot.model
    n_before, n_flight, n_after = 10, 10, 10
    times = np.concatenate([np.arange(21) * 0.01, 0.20 + np.arange(10) * 0.01])
    kinds = (
        ["contact"] * n_before
        + ["flight"] * n_flight
        + ["impulse"]
        + ["contact"] * (n_after - 1)
        + ["terminal"]
    )
    k_count = len(times)
    t = times[:, None]
    qs = np.zeros((k_count, model.nq))
    qs[:, :3] = np.hstack([0.3 * t, 0.05 * np.sin(4 * t), 0.9 + 0.1 * t**2])
    rotations = Rotation.from_euler("ZYX", np.hstack([yaw_rate * t, 0.3 * np.sin(3 * t), 0.1 * t]))
    qs[:, 3:7] = rotations.as_quat()
    qs[:, 7:] = t**3 - t + 0.01 * np.arange(model.nq - 7)[None, :]
    vs = 0.5 * np.cos(5 * t + np.arange(model.nv)[None, :])
    vs[IMPULSE_KNOT + 1 :] += VELOCITY_JUMP  # the impact changes every velocity
    us = 40 * np.sin(7 * times[:-1, None] + np.arange(model.nv - 6)[None, :])
    us[IMPULSE_KNOT] = np.nan
    contacts = np.zeros((k_count, 2), dtype=bool)
    contacts[:n_before] = True
    contacts[IMPULSE_KNOT:] = True
    forces = np.stack([300 + 50 * np.sin(3 * t + i) + np.arange(6)[None, :] for i in range(2)], axis=1)
    wrenches = np.where(contacts[..., None], forces, np.nan)
    wrenches[-1] = np.nan  # the terminal knot has no forces
    wrenches[IMPULSE_KNOT, :, 2] = 40.0  # an impulse, N·s
    return Solution(
        case="synthetic-jump",
        robot_spec={"name": "rh5", "variant": "fixed-arms"},
        times=times,
        xs=np.hstack([qs, vs]),
        us=us,
        knot_kinds=kinds,
        contacts=contacts,
        wrenches=wrenches,
        status="converged",
        converged=True,
        cost=1.0,
        iterations=3,
    )


def sample_index(t: float) -> int:
    return int(round(t * 1000))


def test_rows_knot_values_and_unit_quaternions(robot: SimpleNamespace) -> None:
    solution = jump_like_solution(robot)
    out = resample(solution, robot.model, SOLES, robot.actuated_joints)
    nq = robot.model.nq
    assert out.t.shape == (round(solution.duration * 1000) + 1,) == (291,)
    assert out.t[0] == 0.0 and out.t[-1] == solution.times[-1]
    assert np.allclose(np.diff(out.t), 1e-3, rtol=0, atol=1e-12)
    assert np.allclose(np.linalg.norm(out.q[:, 3:7], axis=1), 1.0, rtol=0, atol=1e-12)
    for k, time in enumerate(solution.times):
        if k == IMPULSE_KNOT:
            continue  # shares its time with the post-impact knot, whose value the sample holds
        i = sample_index(time)
        assert out.t[i] == time
        assert np.allclose(out.q[i], solution.xs[k, :nq], rtol=0, atol=1e-12), k
        assert np.allclose(out.v[i], solution.xs[k, nq:], rtol=0, atol=1e-12), k
        if k < solution.n_knots - 1 and solution.knot_kinds[k] != "impulse":
            assert np.allclose(out.tau[i], solution.us[k], rtol=0, atol=1e-10), k
        for foot in range(2):
            if solution.knot_kinds[k] == "flight":
                assert np.all(out.wrenches[i, foot] == 0.0) and not out.contacts[i, foot]
            elif k < solution.n_knots - 1:
                assert np.allclose(out.wrenches[i, foot], solution.wrenches[k, foot], rtol=0, atol=1e-10), k
                assert out.contacts[i, foot]


def test_rules_at_impacts_lift_off_and_end(robot: SimpleNamespace) -> None:
    solution = jump_like_solution(robot)
    out = resample(solution, robot.model, SOLES, robot.actuated_joints)
    nq = robot.model.nq
    impact = sample_index(solution.times[IMPULSE_KNOT])
    pre, post = solution.xs[IMPULSE_KNOT, nq:], solution.xs[IMPULSE_KNOT + 1, nq:]
    # At the impact time: post-impact velocity. One millisecond before: the pre-impact
    # segment (a single spline through both would smear the jump over the flight).
    assert np.allclose(out.v[impact], post, atol=1e-12)
    assert np.abs(out.v[impact - 1] - pre).max() < 0.01
    assert np.abs(out.v[impact - 1] - post).min() > VELOCITY_JUMP - 0.01
    # Configurations do not jump at an impact.
    assert np.abs(out.q[impact - 1] - out.q[impact]).max() < 0.01
    # Lift-off after knot 9 (t = 0.09): its force is held until the flight knot at 0.10.
    for i in range(sample_index(0.09), sample_index(0.10)):
        assert np.allclose(out.wrenches[i], solution.wrenches[9], atol=1e-12)
        assert out.contacts[i].all()
    # The impulse (N·s) is kept apart, never interpolated as a force.
    assert out.impulse_times.tolist() == [0.20]
    assert np.allclose(out.impulses[0, :, 2], 40.0)
    assert np.all(out.wrenches[:, :, 2] > 200.0, where=out.contacts)
    # The end: the last control and the last force are held to the final time.
    assert np.allclose(out.tau[-1], solution.us[-1], atol=1e-12)
    assert np.allclose(out.wrenches[-1], solution.wrenches[-2], atol=1e-12)
    assert np.isfinite(out.tau).all()


def test_interpolation_is_cubic_and_on_the_rotation_manifold(robot: SimpleNamespace) -> None:
    solution = jump_like_solution(robot, yaw_rate=0.8)
    out = resample(solution, robot.model, SOLES, robot.actuated_joints)
    t = out.t[:, None]
    # Joints follow the cubic t³ − t (+ offset): not-a-knot cubic splines reproduce it.
    expected = t**3 - t + 0.01 * np.arange(robot.model.nq - 7)[None, :]
    assert np.allclose(out.q[:, 7:], expected, rtol=0, atol=1e-12)
    # The orientation between knots stays close to the smooth rotation the knots sample
    # (spline error ~ dt⁴: 1e-4 rad is loose), with unit quaternions (tested above).
    truth = Rotation.from_euler("ZYX", np.hstack([0.8 * t, 0.3 * np.sin(3 * t), 0.1 * t]))
    assert (Rotation.from_quat(out.q[:, 3:7]) * truth.inv()).magnitude().max() < 1e-4
    # A turn at constant rate about a fixed axis is a geodesic: a rotation spline
    # follows it exactly between the knots (a component-wise quaternion spline does not).
    xs = solution.xs.copy()
    xs[:, 3:7] = Rotation.from_rotvec(np.outer(solution.times, [0.0, 0.0, 2.5])).as_quat()
    turning = resample(Solution(**{**solution.__dict__, "xs": xs}), robot.model, SOLES)
    yaw = Rotation.from_quat(turning.q[:, 3:7]).as_rotvec()
    assert np.allclose(yaw, np.outer(turning.t, [0.0, 0.0, 2.5]), rtol=0, atol=1e-12)


def test_csv_and_npz_files(robot: SimpleNamespace, tmp_path: Path) -> None:
    solution = jump_like_solution(robot)
    csv_path, npz_path = export_trajectory(solution, robot, tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["trajectory_1khz.csv", "trajectory_1khz.npz"]
    header = csv_path.read_text().splitlines()[0].split(",")
    joints = robot.actuated_joints
    assert header[:8] == [
        "t",
        "q_base_x",
        "q_base_y",
        "q_base_z",
        "q_base_qx",
        "q_base_qy",
        "q_base_qz",
        "q_base_qw",
    ]
    assert header[8 : 8 + len(joints)] == [f"q_{j}" for j in joints]
    assert "v_base_wz" in header and f"tau_{joints[-1]}" in header
    assert header[-14:] == [
        f"{f}_{c}" for f in ("FL", "FR") for c in ("fx", "fy", "fz", "tx", "ty", "tz")
    ] + ["FL_contact", "FR_contact"]
    table = np.loadtxt(csv_path, delimiter=",", skiprows=1)
    out = resample(solution, robot.model, SOLES, joints)
    assert table.shape == (291, len(header)) == out.table().shape
    assert np.allclose(table, out.table(), rtol=1e-11, atol=1e-12)
    with np.load(npz_path) as stored:
        assert stored["columns"].tolist() == header
        assert np.array_equal(stored["q"], out.q) and np.array_equal(stored["wrenches"], out.wrenches)
        assert stored["soles"].tolist() == list(SOLES)
        assert float(stored["rate"]) == 1000.0


def test_bad_inputs_are_clear_errors(robot: SimpleNamespace) -> None:
    solution = jump_like_solution(robot)
    fixed_base = pin.buildSampleModelManipulator()
    with pytest.raises(ValueError, match="free-flyer root"):
        resample(solution, fixed_base, SOLES)
    with pytest.raises(ValueError, match="3 actuated joints given for 15 control columns"):
        resample(solution, robot.model, SOLES, ["a", "b", "c"])
    with pytest.raises(ValueError, match="rate must be positive"):
        resample(solution, robot.model, SOLES, rate=0.0)


def tiny_solution(robot: SimpleNamespace) -> Solution:
    """Seven knots: both feet, right foot lifted, impulse, both feet, terminal."""
    model = robot.model
    data = model.createData()
    q0 = pin.neutral(model)
    q0[model.joints[model.getJointId("LLKnee")].idx_q] = 0.4
    q0[model.joints[model.getJointId("LRKnee")].idx_q] = 0.4
    pin.framesForwardKinematics(model, data, q0)
    q0[2] -= data.oMf[model.getFrameId(SOLES[0])].translation[2]
    times = np.array([0.0, 0.03, 0.06, 0.09, 0.09, 0.12, 0.15])
    kinds = ["contact", "contact", "contact", "impulse", "contact", "contact", "terminal"]
    xs = np.tile(np.concatenate([q0, np.zeros(model.nv)]), (7, 1))
    xs[:, 0] = np.linspace(0.0, 0.05, 7)
    contacts = np.array([[1, 1], [1, 0], [1, 0], [0, 1], [1, 1], [1, 1], [1, 1]], dtype=bool)
    weight = pin.computeTotalMass(model) * 9.81
    wrench = np.array([5.0, 0.0, weight / 2, 2.0, -3.0, 0.1])
    wrenches = np.where(contacts[..., None], wrench, np.nan)
    us = np.full((6, model.nv - 6), 20.0)
    us[3] = np.nan
    return Solution(
        case="tiny",
        robot_spec={"name": "rh5", "variant": "fixed-arms"},
        times=times,
        xs=xs,
        us=us,
        knot_kinds=kinds,
        contacts=contacts,
        wrenches=wrenches,
        status="converged",
        converged=True,
        info={"sole_yaw": [[0.0, 0.0]] * 7},  # planned headings, as a straight plan records them
    )


def test_write_outputs_writes_analysis_figures_and_trajectory(robot: SimpleNamespace, tmp_path: Path) -> None:
    summary = write_outputs(tiny_solution(robot), robot, tmp_path)
    for name in FIGURE_NAMES:
        for fmt, magic in (("png", b"\x89PNG"), ("pdf", b"%PDF")):
            path = tmp_path / "figures" / f"{name}.{fmt}"
            assert path.is_file() and path.stat().st_size > 1000, path
            assert path.read_bytes()[:4] == magic
    stored = json.loads((tmp_path / "analysis.json").read_text(encoding="utf-8"))
    assert stored == summary
    # Expected from the construction of tiny_solution, not from the analysis: every loaded
    # sole carries (f, τ) = ((5, 0, W/2), (2, -3, 0.1)) at its origin, so its CoP on the
    # floor is n × τ / f_z = (3, 2) / (W/2) m (n = +z), inside the 0.20 x 0.08 m sole with
    # the margin 0.04 - 2 / (W/2) (the y side is the closer one); no contact pulls. On knots
    # 1 and 2 only the left sole is down and the CoM (between the feet) lies outside it, so
    # the motion is not statically stable: "dynamically balanced".
    fz = pin.computeTotalMass(robot.model) * 9.81 / 2
    assert 3 / fz < 0.1 - 0.05 and 2 / fz < 0.04 - 0.03  # the CoP is well inside
    assert stored["classification"] == "dynamically balanced"
    assert stored["worst_cop_margin_per_foot_m"] == {sole: pytest.approx(0.04 - 2 / fz, abs=1e-12)
                                                     for sole in SOLES}
    solution = tiny_solution(robot)
    data = robot.model.createData()
    q = solution.xs[1, : robot.model.nq]
    com = pin.centerOfMass(robot.model, data, q)
    pin.framesForwardKinematics(robot.model, data, q)
    left = data.oMf[robot.model.getFrameId(SOLES[0])].translation
    outside = np.maximum(np.abs(com[:2] - left[:2]) - [0.10, 0.04], 0.0)  # the sole rectangle
    assert outside[1] > 0.05  # the CoM is clearly beside the left sole
    assert stored["stability"]["fcom_always_inside_support"] is False
    worst = stored["stability"]["worst_fcom"]
    assert worst["knot"] in (1, 2)
    assert worst["margin_m"] == pytest.approx(-np.hypot(*outside), abs=1e-12)
    assert stored["limits_table"] == {"position": "✓", "torque": "✓", "velocity": "✓"}
    assert stored["max_cop_outside_m"] == 0.0
    assert "trajectory_1khz.csv" in stored["files"] and "figures/stability_top_view.pdf" in stored["files"]
    assert not [p for p in tmp_path.rglob(".*")]  # no temporary files left


def test_report_rebuilds_from_the_solution_file(robot: SimpleNamespace, tmp_path: Path, monkeypatch) -> None:
    """report(DIR) loads solution.npz and the robot through robot_spec (here a stand-in
    for rh5opt.robot, so that this test does not depend on it)."""
    calls = []

    def load_robot(name, **kwargs):
        calls.append((name, kwargs))
        return robot

    monkeypatch.setitem(sys.modules, "rh5opt.robot", types.SimpleNamespace(load_robot=load_robot))
    tiny_solution(robot).save(tmp_path / "solution.npz")
    summary = report(tmp_path, figures=False)
    assert calls == [("rh5", {"variant": "fixed-arms"})]
    assert summary["case"] == "tiny"
    assert (tmp_path / "analysis.json").is_file() and (tmp_path / "trajectory_1khz.npz").is_file()
    assert not (tmp_path / "figures").exists()
    (tmp_path / "empty").mkdir()
    with pytest.raises(FileNotFoundError, match="holds no solution.npz"):
        report(tmp_path / "empty")


def test_write_trajectory_is_atomic(robot: SimpleNamespace, tmp_path: Path) -> None:
    out = resample(jump_like_solution(robot), robot.model, SOLES)
    target = tmp_path / "traj.csv"
    target.write_text("old")
    write_trajectory(out, target, tmp_path / "traj.npz")
    assert target.read_text().startswith("t,q_base_x")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["traj.csv", "traj.npz"]


def test_the_1khz_file_reads_back_as_what_was_written(tmp_path):
    """One record type for the 1 kHz file, written and read in one module: every array and
    name of the resampled trajectory, the case, the solve's status and the solution digest
    come back unchanged (NPZ: exact)."""
    from rh5opt.results.trajectory import (Resampled, TrajectoryFile, read_trajectory,
                                          write_trajectory)

    rng = np.random.default_rng(7)
    m = 5
    written = Resampled(
        t=np.linspace(0.0, 0.004, m), q=rng.standard_normal((m, 9)), v=rng.standard_normal((m, 8)),
        tau=rng.standard_normal((m, 2)), wrenches=rng.standard_normal((m, 2, 6)),
        contacts=rng.random((m, 2)) > 0.5, joint_names=("a", "b"), actuated_joints=("a", "b"),
        soles=("left_sole", "right_sole"), foot_labels=("left", "right"), rate=1000.0,
        impulse_times=np.array([0.002]), impulses=rng.standard_normal((1, 2, 6)))
    write_trajectory(written, tmp_path / "t.csv", tmp_path / "t.npz", case="c", converged=False,
                     status="max_iter", source_digest="abc")
    back = read_trajectory(tmp_path / "t.npz")
    assert isinstance(back, TrajectoryFile)
    assert (back.case, back.converged, back.status, back.solution_digest) == ("c", False, "max_iter", "abc")
    for name in ("t", "q", "v", "tau", "wrenches", "contacts", "impulse_times", "impulses"):
        assert np.array_equal(getattr(back.trajectory, name), getattr(written, name)), name
    for name in ("joint_names", "actuated_joints", "soles", "foot_labels", "rate"):
        assert getattr(back.trajectory, name) == getattr(written, name), name
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="bad.npz is not a readable 1 kHz trajectory file"):
        read_trajectory(tmp_path / "bad.npz")
