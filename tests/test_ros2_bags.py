"""``rh5opt export ros2``: ROS 2 bags of a plan, read back by two readers.

One result folder of the tiny biped (tests/data/tiny-biped.toml: a step with an impact,
0.15 s, solved by box-FDDP, its 1 kHz file and a MuJoCo simulation of it) is exported once
per format through the command line. Every bag is read back with ``rosbags`` (its Reader and
typestore); the MCAP file also with the ``mcap`` package's reader, decoding the raw CDR of
``/joint_states`` with rosbags' typestore. Values are compared with ``==`` on float64
(tolerance 0: the bag carries the record's doubles bit for bit), the record against
``solution.npz`` at the knot times to 1e-12 (the splines through the knots).
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from rh5opt.cli import main

rosbags = pytest.importorskip("rosbags")  # the [ros2] extra, part of [test]

DATA = Path(__file__).resolve().parent / "data"
TINY = DATA / "tiny-biped.toml"
MS = 1_000_000  # ns


@pytest.fixture(scope="module")
def result(tmp_path_factory) -> Path:
    """The tiny biped's step solved, with its 1 kHz file and a MuJoCo simulation."""
    from rh5opt.pipeline import solve_case
    from rh5opt.report import robot_of
    from rh5opt.results.solution import Solution
    from rh5opt.results.trajectory import export_trajectory
    from rh5opt.sim import simulate

    out = tmp_path_factory.mktemp("tiny-result")
    summary = solve_case(TINY, out, verbose=False, outputs=False)
    assert summary["converged"], summary
    solution = Solution.load(out / "solution.npz")
    export_trajectory(solution, robot_of(solution), out)
    simulate(out, hold=0.0, figures=False)
    assert (out / "sim-mujoco" / "sim_log.npz").is_file()
    return out


@pytest.fixture(scope="module")
def bags(result, tmp_path_factory) -> dict[str, Path]:
    """The bag of ``result`` in each format, written by the command line."""
    folder = tmp_path_factory.mktemp("bags")
    written = {}
    for fmt in ("mcap", "sqlite3"):
        out = folder / f"tiny-{fmt}"
        assert main(["export", "ros2", str(result), "--out", str(out), "--format", fmt]) == 0
        written[fmt] = out
    return written


@pytest.fixture(scope="module")
def record(result):
    from rh5opt.results.trajectory import read_trajectory

    return read_trajectory(result / "trajectory_1khz.npz").trajectory


@pytest.fixture(scope="module")
def sim_log(result):
    from rh5opt.sim.log import SimLog

    return SimLog.load(result / "sim-mujoco" / "sim_log.npz")


def _typestore():
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def _read(bag: Path) -> tuple[dict, dict[str, list]]:
    """(connections by topic, [(bag timestamp, message)] by topic) of a bag, by rosbags."""
    from rosbags.rosbag2 import Reader

    store = _typestore()
    messages: dict[str, list] = {}
    with Reader(bag) as reader:
        connections = {c.topic: c for c in reader.connections}
        for connection, stamp, raw in reader.messages():
            messages.setdefault(connection.topic, []).append(
                (stamp, store.deserialize_cdr(raw, connection.msgtype)))
    return connections, messages


@pytest.fixture(scope="module")
def read_back(bags) -> dict[str, tuple[dict, dict[str, list]]]:
    return {fmt: _read(path) for fmt, path in bags.items()}


def _ns(stamp) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


FORMATS = ("mcap", "sqlite3")


# ---------------------------------------------------------------------- what is in a bag
@pytest.mark.parametrize("fmt", FORMATS)
def test_topics_types_counts_and_qos(fmt, read_back, bags, record, sim_log):
    connections, messages = read_back[fmt]
    m, k = record.t.shape[0], sim_log.tau.shape[0]
    assert m == 151 and k == 150  # 0.15 s at 1 kHz: 151 samples, 150 simulation steps
    expected = {"/robot_description": ("std_msgs/msg/String", 1),
                "/joint_trajectory": ("trajectory_msgs/msg/JointTrajectory", 1),
                "/joint_states": ("sensor_msgs/msg/JointState", m),
                "/tf": ("tf2_msgs/msg/TFMessage", m + k),
                "/wrench/left": ("geometry_msgs/msg/WrenchStamped", m),
                "/wrench/right": ("geometry_msgs/msg/WrenchStamped", m),
                "/sim/mujoco/joint_states": ("sensor_msgs/msg/JointState", k),
                "/sim/mujoco/wrench/left": ("geometry_msgs/msg/WrenchStamped", k),
                "/sim/mujoco/wrench/right": ("geometry_msgs/msg/WrenchStamped", k)}
    assert {t: (c.msgtype, c.msgcount) for t, c in connections.items()} == expected  # no /tf_static
    assert {t: len(v) for t, v in messages.items()} == {t: n for t, (_, n) in expected.items()}
    from rosbags.interfaces import QosDurability, QosReliability

    (description,) = connections["/robot_description"].ext.offered_qos_profiles
    assert description.durability == QosDurability.TRANSIENT_LOCAL and description.depth == 1
    (states,) = connections["/joint_states"].ext.offered_qos_profiles
    assert states.durability == QosDurability.VOLATILE
    assert states.reliability == QosReliability.RELIABLE
    storage = {"mcap": ".mcap", "sqlite3": ".db3"}[fmt]
    assert sorted(p.name for p in bags[fmt].iterdir()) == ["metadata.yaml", f"tiny-{fmt}{storage}"]


@pytest.mark.parametrize("fmt", FORMATS)
def test_metadata_says_which_plan(fmt, bags, result):
    from ruamel.yaml import YAML

    from rh5opt.results.solution import Solution
    from rh5opt.results.trajectory import solution_digest

    meta = YAML(typ="safe").load(bags[fmt] / "metadata.yaml")["rosbag2_bagfile_information"]
    assert meta["version"] == 8 and meta["storage_identifier"] == fmt
    assert meta["custom_data"] == {
        "rh5opt.case": "tiny-biped", "rh5opt.converged": "true", "rh5opt.status": "converged",
        "rh5opt.solution_digest": solution_digest(Solution.load(result / "solution.npz")),
        "rh5opt.record": str(result / "trajectory_1khz.npz"),
        "rh5opt.time_origin": "t = 0 s of the plan = 0 ns"}


@pytest.mark.parametrize("fmt", FORMATS)
def test_stamps_are_the_plan_time_at_exactly_1_khz(fmt, read_back, record):
    _, messages = read_back[fmt]
    m = record.t.shape[0]
    grid = np.arange(m, dtype=np.int64) * MS  # the plan starts at t = 0 s = 0 ns
    assert record.t[0] == 0.0
    for topic in ("/joint_states", "/wrench/left", "/wrench/right"):
        stamps = np.array([s for s, _ in messages[topic]])
        headers = np.array([_ns(msg.header.stamp) for _, msg in messages[topic]])
        assert np.array_equal(stamps, grid), topic
        assert np.array_equal(headers, grid), topic
    plan_tf = [(s, msg) for s, msg in messages["/tf"] if not msg.transforms[0].child_frame_id.startswith("sim_")]
    assert np.array_equal([s for s, _ in plan_tf], grid)
    assert all(_ns(tf.header.stamp) == s for s, msg in plan_tf for tf in msg.transforms)
    ((stamp, trajectory),) = messages["/joint_trajectory"]
    assert stamp == 0 and _ns(trajectory.header.stamp) == 0
    assert np.array_equal([_ns(p.time_from_start) for p in trajectory.points], grid)
    ((stamp, _),) = messages["/robot_description"]
    assert stamp == 0


@pytest.mark.parametrize("fmt", FORMATS)
def test_joint_states_and_trajectory_are_the_1khz_record(fmt, read_back, record):
    _, messages = read_back[fmt]
    joints = list(record.actuated_joints)
    q, v = record.q[:, 7:], record.v[:, 6:]
    assert joints == list(record.joint_names)  # the tiny biped locks nothing: same order
    states = [msg for _, msg in messages["/joint_states"]]
    assert all(list(s.name) == joints for s in states)
    assert np.array_equal(np.array([s.position for s in states]), q)
    assert np.array_equal(np.array([s.velocity for s in states]), v)
    assert np.array_equal(np.array([s.effort for s in states]), record.tau)
    ((_, trajectory),) = messages["/joint_trajectory"]
    assert list(trajectory.joint_names) == joints and len(trajectory.points) == q.shape[0]
    points = trajectory.points
    assert np.array_equal(np.array([p.positions for p in points]), q)
    assert np.array_equal(np.array([p.velocities for p in points]), v)
    assert np.array_equal(np.array([p.effort for p in points]), record.tau)


def test_accelerations_are_differences_of_the_velocities_never_across_the_impact(read_back, record):
    """Interior samples: the central difference (v[i+1] − v[i−1]) / 2 ms (to 1e-9 relative,
    rounding of the two formulas); the samples beside the impact at 0.12 s (where v jumps)
    use one-sided differences of their own side only."""
    ((_, trajectory),) = read_back["mcap"][1]["/joint_trajectory"]
    a = np.array([p.accelerations for p in trajectory.points])
    v, t = record.v[:, 6:], record.t
    (impact,) = record.impulse_times
    i = int(np.flatnonzero(t == impact)[0])
    assert i == 120 and not np.allclose(record.v[i], record.v[i - 1], atol=1e-3)  # a real jump
    for k in [*range(1, i - 1), *range(i + 1, t.shape[0] - 1)]:
        central = (v[k + 1] - v[k - 1]) / (t[k + 1] - t[k - 1])
        np.testing.assert_allclose(a[k], central, rtol=1e-9, atol=1e-9)
    dt = 1e-3
    before = (3 * v[i - 1] - 4 * v[i - 2] + v[i - 3]) / (2 * dt)  # one-sided, 2nd order
    after = (-3 * v[i] + 4 * v[i + 1] - v[i + 2]) / (2 * dt)
    np.testing.assert_allclose(a[i - 1], before, rtol=1e-9, atol=1e-6)
    np.testing.assert_allclose(a[i], after, rtol=1e-9, atol=1e-6)


def test_the_record_is_the_solution_at_its_knots(result, record):
    """The bag's values are the record's (above); the record passes through solution.npz's
    knots (1e-12: spline evaluation at its own knots), the post-impact state at the impact."""
    from rh5opt.results.solution import Solution

    solution = Solution.load(result / "solution.npz")
    nq = record.q.shape[1]
    for k, time in enumerate(solution.times):
        if k + 1 < solution.n_knots and solution.times[k + 1] == time:
            continue  # the pre-impact knot: the sample holds the post-impact one, k + 1
        (i,) = np.flatnonzero(record.t == time)
        np.testing.assert_allclose(record.q[i], solution.xs[k, :nq], rtol=0, atol=1e-12)
        np.testing.assert_allclose(record.v[i], solution.xs[k, nq:], rtol=0, atol=1e-12)


@pytest.mark.parametrize("fmt", FORMATS)
def test_transforms_and_wrenches(fmt, read_back, record, result):
    from rh5opt.report import robot_of
    from rh5opt.results.solution import Solution

    robot = robot_of(Solution.load(result / "solution.npz"))
    model, data = robot.model, robot.model.createData()
    _, messages = read_back[fmt]
    plan_tf = [msg for _, msg in messages["/tf"] if not msg.transforms[0].child_frame_id.startswith("sim_")]
    soles = list(record.soles)
    for k, msg in enumerate(plan_tf):
        frames = {tf.child_frame_id: tf for tf in msg.transforms}
        assert list(frames) == ["body", "com", "left_sole_world_aligned", "right_sole_world_aligned"]
        assert {tf.header.frame_id for tf in msg.transforms} == {"world"}
        base = frames["body"].transform
        got = [base.translation.x, base.translation.y, base.translation.z,
               base.rotation.x, base.rotation.y, base.rotation.z, base.rotation.w]
        assert got == record.q[k, :7].tolist()
        com = frames["com"].transform.translation
        np.testing.assert_allclose([com.x, com.y, com.z], pin.centerOfMass(model, data, record.q[k]),
                                   rtol=0, atol=1e-12)
        pin.framesForwardKinematics(model, data, record.q[k])
        for sole in soles:
            aligned = frames[f"{sole}_world_aligned"].transform
            p = aligned.translation
            np.testing.assert_allclose([p.x, p.y, p.z], data.oMf[model.getFrameId(sole)].translation,
                                       rtol=0, atol=1e-12)
            assert (aligned.rotation.x, aligned.rotation.y, aligned.rotation.z, aligned.rotation.w) == (0, 0, 0, 1)
    for i, label in enumerate(record.foot_labels):
        wrenches = [msg for _, msg in messages[f"/wrench/{label}"]]
        assert {w.header.frame_id for w in wrenches} == {f"{soles[i]}_world_aligned"}
        got = np.array([[w.wrench.force.x, w.wrench.force.y, w.wrench.force.z,
                         w.wrench.torque.x, w.wrench.torque.y, w.wrench.torque.z] for w in wrenches])
        assert np.array_equal(got, record.wrenches[:, i])
        assert np.abs(got[:, 2]).max() > 10.0  # a foot carries weight (not all zeros)


@pytest.mark.parametrize("fmt", FORMATS)
def test_robot_description_is_the_urdf(fmt, read_back, result):
    """The tiny biped's URDF has no meshes: its text as it is."""
    from rh5opt.results.solution import Solution

    urdf = Path(Solution.load(result / "solution.npz").robot_spec["name"]).read_text(encoding="utf-8")
    ((_, description),) = read_back[fmt][1]["/robot_description"]
    assert description.data == urdf


def test_link_transforms_are_the_links_forward_kinematics(result, record, tmp_path):
    """--link-transforms: composing world → root link with the movable joints' transforms
    on /tf and the fixed ones' on /tf_static gives every link's pose by Pinocchio's forward
    kinematics (1e-12 m and in the rotation matrix), at every 10th sample."""
    from rosbags.interfaces import QosDurability

    from rh5opt.report import robot_of
    from rh5opt.results.solution import Solution

    out = tmp_path / "links"
    assert main(["export", "ros2", str(result), "--out", str(out), "--link-transforms"]) == 0
    connections, messages = _read(out)
    (static_qos,) = connections["/tf_static"].ext.offered_qos_profiles
    assert static_qos.durability == QosDurability.TRANSIENT_LOCAL and static_qos.depth == 1
    ((stamp, static),) = messages["/tf_static"]
    assert stamp == 0
    assert [(t.header.frame_id, t.child_frame_id) for t in static.transforms] == [
        ("left_link3", "left_sole"), ("right_link3", "right_sole")]
    assert connections["/tf"].msgcount == 151 + 150

    def pose(transform) -> pin.SE3:
        r, p = transform.rotation, transform.translation
        return pin.SE3(pin.Quaternion(r.w, r.x, r.y, r.z).matrix(), np.array([p.x, p.y, p.z]))

    model = robot_of(Solution.load(result / "solution.npz")).model
    data = model.createData()
    plan_tf = [m for _, m in messages["/tf"] if not m.transforms[0].child_frame_id.startswith("sim_")]
    links = [f.name for f in model.frames if f.type == pin.FrameType.BODY]
    for k in range(0, len(plan_tf), 10):
        parents = {t.child_frame_id: (t.header.frame_id, pose(t.transform))
                   for t in [*plan_tf[k].transforms, *static.transforms]}
        pin.framesForwardKinematics(model, data, record.q[k])
        for link in links:
            composed, frame = pin.SE3.Identity(), link
            while frame != "world":
                parent, placement = parents[frame]
                composed, frame = placement * composed, parent
            expected = data.oMf[model.getFrameId(link)]
            np.testing.assert_allclose(composed.translation, expected.translation, rtol=0, atol=1e-12)
            np.testing.assert_allclose(composed.rotation, expected.rotation, rtol=0, atol=1e-12)


def test_relative_mesh_paths_of_the_description_become_absolute_uris(tmp_path):
    """A URDF on a topic has no folder: its relative mesh paths are resolved against the
    file's folder (file:// URIs); package://, http:// URIs and absolute paths are kept."""
    from rh5opt.export.ros2 import robot_description

    (tmp_path / "urdf").mkdir()
    urdf = tmp_path / "urdf" / "r.urdf"
    urdf.write_text('<robot name="r"><link name="a"><visual><geometry>'
                    '<mesh filename="../meshes/a.STL" scale="1 1 1"/></geometry></visual>'
                    "<collision><geometry><mesh filename='b.stl'/></geometry></collision></link>"
                    '<link name="b"><visual><geometry><mesh filename="package://r/m/b.dae"/>'
                    '<mesh filename="/abs/c.stl"/><mesh filename="https://x.org/d.stl"/>'
                    "</geometry></visual></link></robot>")
    meshes = (tmp_path / "meshes" / "a.STL").as_uri()
    assert robot_description(urdf) == (
        f'<robot name="r"><link name="a"><visual><geometry><mesh filename="{meshes}" scale="1 1 1"/>'
        f"</geometry></visual><collision><geometry><mesh filename='{(urdf.parent / 'b.stl').as_uri()}'/>"
        '</geometry></collision></link><link name="b"><visual><geometry>'
        '<mesh filename="package://r/m/b.dae"/><mesh filename="/abs/c.stl"/>'
        '<mesh filename="https://x.org/d.stl"/></geometry></visual></link></robot>')


@pytest.mark.parametrize("fmt", FORMATS)
def test_the_simulation_is_under_sim(fmt, read_back, sim_log):
    _, messages = read_back[fmt]
    k = sim_log.tau.shape[0]
    stamps = np.rint(sim_log.t[:k] * 1e9).astype(np.int64)
    states = messages["/sim/mujoco/joint_states"]
    assert np.array_equal([s for s, _ in states], stamps)
    assert np.array_equal([_ns(m.header.stamp) for _, m in states], stamps)
    assert np.array_equal(np.array([m.position for _, m in states]), sim_log.q[:k, 7:])
    assert np.array_equal(np.array([m.velocity for _, m in states]), sim_log.v[:k, 6:])
    assert np.array_equal(np.array([m.effort for _, m in states]), sim_log.tau)
    for i, label in enumerate(("left", "right")):
        wrenches = [m for _, m in messages[f"/sim/mujoco/wrench/{label}"]]
        got = np.array([[w.wrench.force.x, w.wrench.force.y, w.wrench.force.z,
                         w.wrench.torque.x, w.wrench.torque.y, w.wrench.torque.z] for w in wrenches])
        assert np.array_equal(got, sim_log.foot_wrench[:, i])
    sim_tf = [m for _, m in messages["/tf"] if m.transforms[0].child_frame_id.startswith("sim_")]
    assert len(sim_tf) == k
    base = [tf for m in sim_tf for tf in m.transforms if tf.child_frame_id == "sim_mujoco/body"]
    assert [b.transform.translation.z for b in base] == sim_log.q[:k, 2].tolist()


def test_the_mcap_file_opens_in_the_mcap_reader(bags, record):
    """A second reader: the mcap package's (topics, schemas, counts), and the raw CDR of
    /joint_states decoded by rosbags' typestore."""
    from mcap.reader import make_reader

    store = _typestore()
    (file,) = bags["mcap"].glob("*.mcap")
    with open(file, "rb") as stream:
        reader = make_reader(stream)
        summary = reader.get_summary()
        channels = {c.topic: c for c in summary.channels.values()}
        assert {t: summary.schemas[c.schema_id].name for t, c in channels.items()} == {
            "/robot_description": "std_msgs/msg/String",
            "/joint_trajectory": "trajectory_msgs/msg/JointTrajectory",
            "/joint_states": "sensor_msgs/msg/JointState", "/tf": "tf2_msgs/msg/TFMessage",
            **{t: "geometry_msgs/msg/WrenchStamped" for t in (
                "/wrench/left", "/wrench/right", "/sim/mujoco/wrench/left", "/sim/mujoco/wrench/right")},
            "/sim/mujoco/joint_states": "sensor_msgs/msg/JointState"}
        assert {c.message_encoding for c in channels.values()} == {"cdr"}
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        counts = summary.statistics.channel_message_counts
        m = record.t.shape[0]
        assert counts[channels["/joint_states"].id] == m
        assert counts[channels["/tf"].id] == m + (m - 1)
        assert counts[channels["/joint_trajectory"].id] == 1
        positions, times = [], []
        for _, _, message in reader.iter_messages(topics=["/joint_states"]):
            state = store.deserialize_cdr(message.data, "sensor_msgs/msg/JointState")
            positions.append(state.position)
            times.append(message.log_time)
    assert np.array_equal(np.array(positions), record.q[:, 7:])
    assert times == [k * MS for k in range(m)]


def test_a_stale_or_missing_1khz_file_is_resampled_from_the_solution(result, record, tmp_path):
    """The folder's trajectory_1khz.npz is used only when it is this solution's: beside the
    file of another solution (stale), or with none, the record is resampled from
    solution.npz by the code that writes the file (the same values as the fresh file)."""
    from dataclasses import replace

    from rh5opt.report import robot_of
    from rh5opt.export.ros2 import export_ros2
    from rh5opt.results.solution import Solution
    from rh5opt.results.trajectory import export_trajectory

    solution = Solution.load(result / "solution.npz")
    folder = tmp_path / "stale"
    folder.mkdir()
    xs = solution.xs.copy()
    xs[:, 7] += 0.05  # another plan's file: left_hip_yaw 0.05 rad off
    export_trajectory(replace(solution, xs=xs), robot_of(solution), folder)
    solution.save(folder / "solution.npz")
    for name in ("stale", "missing"):
        info = export_ros2(folder, tmp_path / f"bag-{name}")
        assert info.source == "solution.npz (resampled at 1 kHz)", name
        _, messages = _read(tmp_path / f"bag-{name}")
        positions = np.array([m.position for _, m in messages["/joint_states"]])
        assert np.array_equal(positions, record.q[:, 7:]), name
        (folder / "trajectory_1khz.npz").unlink(missing_ok=True)
    fresh = export_ros2(result, tmp_path / "bag-fresh")
    assert fresh.source == str(result / "trajectory_1khz.npz")


# ---------------------------------------------------------------------- bad input
def _leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


def test_an_unknown_format_is_refused(result, tmp_path, capsys):
    out = tmp_path / "bag"
    assert main(["export", "ros2", str(result), "--out", str(out), "--format", "rosbag1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rh5opt: error:") and "'rosbag1'" in err and "mcap" in err
    assert not out.exists()
    from rh5opt.export.ros2 import export_ros2

    with pytest.raises(ValueError, match="unknown bag format 'db3'; the formats are mcap, sqlite3"):
        export_ros2(result, out, fmt="db3")
    assert list(tmp_path.iterdir()) == []


def test_the_parser_offers_the_writer_s_formats():
    from rh5opt.cli.export import BAG_FORMATS
    from rh5opt.export.ros2 import DEFAULT_FORMAT, FORMATS

    assert BAG_FORMATS == FORMATS and FORMATS[0] == DEFAULT_FORMAT == "mcap"


def test_without_rosbags_the_error_says_how_to_install_it(result, tmp_path, monkeypatch, capsys):
    import sys

    monkeypatch.setitem(sys.modules, "rosbags.rosbag2", None)  # import fails as if not installed
    assert main(["export", "ros2", str(result), "--out", str(tmp_path / "bag")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rh5opt: error: writing ROS 2 bags needs the rosbags library")
    assert err.rstrip().endswith("install it with: pip install 'rh5opt[ros2]'")
    assert list(tmp_path.iterdir()) == []


def test_a_folder_without_a_solution_is_refused(tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    out = tmp_path / "bag"
    assert main(["export", "ros2", str(empty), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rh5opt: error:") and "holds no solution.npz" in err and str(empty) in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty"]


def test_an_existing_output_is_kept_unless_force_and_then_replaced_whole(result, bags, tmp_path, capsys):
    out = tmp_path / "bag"
    shutil.copytree(bags["sqlite3"], out)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert main(["export", "ros2", str(result), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"the output '{out}' exists; give --force to replace it" in err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert main(["export", "ros2", str(result), "--out", str(out), "--force"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["bag.mcap", "metadata.yaml"]
    assert _leftovers(tmp_path) == []  # no temporary or old bag left beside it
    connections, _ = _read(out)
    assert connections["/joint_states"].msgcount == 151


def test_force_replaces_only_a_bag(result, tmp_path, capsys):
    precious = tmp_path / "notes"
    precious.mkdir()
    (precious / "thesis.tex").write_text("keep me")
    assert main(["export", "ros2", str(result), "--out", str(precious), "--force"]) == 2
    assert "it is not a ROS 2 bag folder (no metadata.yaml in it)" in capsys.readouterr().err
    assert (precious / "thesis.tex").read_text() == "keep me"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes"]


def test_a_joint_named_as_a_foot_topic_is_refused(result, tmp_path, capsys):
    """The tiny biped's joint left_hip_yaw renamed "left", the name of the left foot's
    topic /wrench/left: refused before anything is written."""
    from rh5opt.results.solution import Solution

    solution = Solution.load(result / "solution.npz")
    urdf = tmp_path / "clash.urdf"
    urdf.write_text(Path(solution.robot_spec["name"]).read_text().replace('"left_hip_yaw"', '"left"'))
    folder = tmp_path / "clash"
    folder.mkdir()
    solution.robot_spec = {**solution.robot_spec, "name": str(urdf)}
    solution.save(folder / "solution.npz")
    out = tmp_path / "bag"
    assert main(["export", "ros2", str(folder), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "the foot 'left' (topic /wrench/left) has the name of a joint" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clash", "clash.urdf"]


def test_names_a_bag_cannot_tell_apart():
    from rh5opt.export.ros2 import check_names

    check_names(["a", "b"], ["left", "right"], ["l_sole", "r_sole"])  # fine
    with pytest.raises(ValueError, match="two joints are named 'a'"):
        check_names(["a", "b", "a"], ["left", "right"], ["l_sole", "r_sole"])
    with pytest.raises(ValueError, match="two feet are named 'left'"):
        check_names(["a"], ["left", "left"], ["l_sole", "r_sole"])
    with pytest.raises(ValueError, match=r"the foot 'right' \(topic /wrench/right\) has the name of a joint"):
        check_names(["right"], ["left", "right"], ["l_sole", "r_sole"])
    for bad in ("left-foot", "2nd", "left__foot"):
        with pytest.raises(ValueError, match=f"the foot name '{bad}' cannot be a ROS topic name"):
            check_names(["a"], [bad], ["l_sole"])
    check_names(["a"], ["_left", "FL"], ["l_sole", "r_sole"])
    with pytest.raises(ValueError, match="the joint 'com' has the name of a frame"):
        check_names(["com"], ["left"], ["l_sole"])


@pytest.mark.parametrize("failure", [KeyboardInterrupt, OSError])
def test_an_interrupted_write_leaves_no_partial_bag(result, bags, tmp_path, monkeypatch, capsys, failure):
    """A write stopped after 500 messages (Ctrl-C, or a full disk): no bag at the output, no
    temporary beside it, no folder made for it; with --force, the bag that was there is
    still there, whole."""
    from rosbags.rosbag2 import Writer

    real_write = Writer.write
    written = []

    def failing_write(self, connection, timestamp, data):
        if len(written) == 500:
            raise failure(28, "No space left on device") if failure is OSError else failure()
        written.append(timestamp)
        return real_write(self, connection, timestamp, data)

    monkeypatch.setattr(Writer, "write", failing_write)
    nested = tmp_path / "new" / "folders" / "bag"  # the folders made for it go too
    status = main(["export", "ros2", str(result), "--out", str(nested)])
    assert status == (130 if failure is KeyboardInterrupt else 2)
    assert len(written) == 500 and list(tmp_path.iterdir()) == []
    err = capsys.readouterr().err
    assert err == ("rh5opt: interrupted by SIGINT\n" if failure is KeyboardInterrupt else
                   f"rh5opt: error: the disk is full (or the disk quota is used up) while writing "
                   f"the ROS 2 bag {nested} (No space left on device); the file was not written and "
                   "no partial copy was left: free some space and run again\n")

    out = tmp_path / "bag"

    shutil.copytree(bags["mcap"], out)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    written.clear()
    status = main(["export", "ros2", str(result), "--out", str(out), "--force"])
    assert status == (130 if failure is KeyboardInterrupt else 2)
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert _leftovers(tmp_path) == [] and sorted(os.listdir(tmp_path)) == ["bag"]


def test_export_c_is_unchanged_beside_export():
    from rh5opt.cli import build_parser
    from rh5opt.cli.export import run_export
    from rh5opt.cli.export_c import run_export_c

    parser = build_parser()
    c = parser.parse_args(["export-c", "W2", "--out", "c-dir", "--max-iter", "3"])
    assert (c._run, c.case, c.out, c.max_iter) == (run_export_c, "W2", "c-dir", 3)
    bag = parser.parse_args(["export", "ros2", "res", "--out", "bag"])
    assert (bag._run, bag.directory, bag.out, bag.format, bag.force) == (run_export, "res", "bag", "mcap", False)
