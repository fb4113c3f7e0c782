"""ROS 2 bags of a plan (and of its simulations), written without a ROS installation.

:func:`export_ros2` turns a result folder of ``rh5opt solve`` into a ROS 2 bag (a folder
holding ``metadata.yaml`` and one ``.mcap`` or ``.db3`` file) with the pure-Python
``rosbags`` library (``pip install 'rh5opt[ros2]'``). The bag can be opened in Foxglove,
inspected with ``ros2 bag info`` and played into a robot stack with ``ros2 bag play``.

**What is read.** The plan is the folder's ``solution.npz`` and its 1 kHz record
(:mod:`rh5opt.results.trajectory`): the folder's ``trajectory_1khz.npz`` when it was written
from this very solution (same :func:`~rh5opt.results.trajectory.solution_digest`) and holds
every joint of the robot, else the record resampled from ``solution.npz`` by the same code
(:func:`~rh5opt.results.trajectory.resample_for_robot`). Nothing is interpolated here. A
simulation of the plan (``rh5opt simulate`` writes ``sim-<engine>/sim_log.npz`` into the
result folder) is added under ``/sim/<engine>/``.

**Time.** Every stamp (the header stamps and the bag's receive times, identical) is the
plan's time in nanoseconds, ``round(t·1e9)``, counted from the origin of the plan's clock
(t = 0 s of ``solution.npz``, which ROS tools show as 1970-01-01 00:00:00): the 1 kHz samples
are exactly 1 000 000 ns apart. A simulation runs on the same clock.

**Topics** (message definitions of ROS 2 Jazzy, the same as Humble's for these types;
rosbag2 metadata version 8, :data:`BAG_VERSION`):

- ``/robot_description``, ``std_msgs/msg/String``: 1 message (the URDF text, its relative
  mesh paths made absolute: :func:`robot_description`) at t_0;
- ``/joint_trajectory``, ``trajectory_msgs/msg/JointTrajectory``: 1 message at t_0 holding
  every sample as a point;
- ``/joint_states``, ``sensor_msgs/msg/JointState``: one per 1 kHz sample;
- ``/tf``, ``tf2_msgs/msg/TFMessage``: one per 1 kHz sample (and one per simulation step);
- ``/tf_static``, ``tf2_msgs/msg/TFMessage``: 1 message at t_0, with the links' transforms only;
- ``/wrench/<foot>``, ``geometry_msgs/msg/WrenchStamped``: one per 1 kHz sample, per foot;
- ``/sim/<engine>/joint_states`` and ``/sim/<engine>/wrench/<foot>``: one per simulation
  step, when the folder holds a simulation.

**What the messages carry.**

- **Joints**: the record's actuated joints (every joint of the robot: a variant's locked
  joints hold their posture, :mod:`rh5opt.results.whole_robot`), in the record's order;
  positions in rad or m, velocities in rad/s or m/s, efforts in N·m or N.
- ``/joint_trajectory`` is **one message holding every 1 kHz sample as a point** (header
  stamp t_0, ``time_from_start`` = t − t_0): that is what a ROS controller consumes.
  ``joint_trajectory_controller`` takes each message as a new goal that replaces the
  one it is executing and interpolates between its points; one message per millisecond
  would hand it a new one-point goal every millisecond, each cutting off the last. The points carry the
  record's positions, velocities and efforts, and accelerations that are the central
  differences of the record's velocities (second order, one-sided at the ends of a piece),
  never taken across an impact or a junction of problems (the knot times that repeat),
  where the velocity jumps; a piece of a single sample has zero acceleration.
- ``/joint_states``: position, velocity and effort of the same joints at every sample (what
  ``robot_state_publisher`` turns into the links' transforms).
- ``/tf``: per sample one message with ``world`` → the URDF's root link (the base pose of
  the plan: q's position and unit quaternion, whose x, y, z, w order is ROS's), ``world`` →
  ``com`` (the whole-robot centre of mass, identity rotation) and, per foot, ``world`` →
  ``<sole>_world_aligned`` (the sole frame's origin with the world's axes: Pinocchio's
  LOCAL_WORLD_ALIGNED frame, in which the wrenches are given). A simulation adds, in
  messages of their own, ``world`` → ``sim_<engine>/<root link>`` and ``world`` →
  ``sim_<engine>/<sole>_world_aligned`` from the simulated base and soles.
- **The links' transforms** (``link_transforms``, ``--link-transforms``): what
  ``robot_state_publisher`` would publish from ``/robot_description`` and ``/joint_states``,
  so that a viewer without ROS (Foxglove) shows the whole robot moving: each movable URDF
  joint's parent link → child link in every ``/tf`` message, and the fixed joints' once on
  ``/tf_static`` (transient-local, depth 1). Leave them out of a bag played into a stack
  that runs ``robot_state_publisher``: it would publish the same frames a second time.
- ``/wrench/<foot>`` (``<foot>`` the record's foot label, e.g. ``left`` or ``FL``): the
  planned contact wrench of the sole (N and N·m, zero while the foot is off the ground) in
  frame ``<sole>_world_aligned``. Impact impulses (N·s) are no forces: they are not on it.
- ``/sim/<engine>/...``: simulation step k (the interval [t_k, t_k+1)) at stamp t_k: the
  state at t_k with the torque applied over the step, and the ground wrench that acted
  during it, in frame ``sim_<engine>/<sole>_world_aligned``.

**QoS** (recorded as offered QoS, what ``ros2 bag play`` offers again): reliable,
volatile, keep-last; depth 1 for ``/robot_description``, which is **transient-local** as
``robot_state_publisher`` offers it (a late subscriber still gets the URDF), depth 100 for
``/tf`` (tf2's broadcaster) and 10 for the rest (the rclcpp default).

**Format**: MCAP by default, the default storage of rosbag2 since ROS 2 Iron and the
native format of Foxglove, one self-indexed file that other tools read without ROS (the
``mcap`` package); SQLite3 (``.db3``) for Humble and older rosbag2 installations.

**Bad input** is a ValueError that names it, before anything is written: an unknown
format, a folder without ``solution.npz``, an output that exists (replaced only with
``force``, and only if it is a bag folder), two joints or feet of the same name or a joint
and a foot topic of the same name, a name ROS does not accept in a topic.

**Atomic**: the bag is written into a hidden temporary sibling of the output
(``.<name>.<random>.tmp/<name>``), then renamed onto the output path; an error or an
interruption (SIGINT, SIGTERM) while writing deletes it and leaves an existing bag as it
was. Replacing (``force``) moves the old bag aside, renames the new one into place and then
deletes the old one: at every moment the output path is the old bag, the new bag, or (for
the instant between two renames) absent, never a partial bag.
"""

from __future__ import annotations

import contextlib
import functools
import itertools
import os
import re
import shutil
import tempfile
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pinocchio as pin

from rh5opt.results.trajectory import (
    Resampled,
    read_trajectory,
    resample_for_robot,
    solution_digest,
)
from rh5opt.util.errors import disk_full_error, no_space

if TYPE_CHECKING:
    from rh5opt.results.solution import Solution

#: Storage formats, the first the default.
FORMATS = ("mcap", "sqlite3")
DEFAULT_FORMAT = FORMATS[0]
#: rosbag2 metadata version written: 8 (Iron's), which Jazzy and later read too; its
#: offered QoS is the YAML-text form that older rosbag2 releases parse (9 made it a list).
BAG_VERSION = 8
#: The world frame of the transforms.
WORLD_FRAME = "world"
#: The centre-of-mass frame.
COM_FRAME = "com"
#: Suffix of the frames at a sole origin with the world's axes.
ALIGNED_SUFFIX = "_world_aligned"
#: One ROS name token (a topic name is tokens joined by "/"): letters, digits and
#: underscores, not starting with a digit; no repeated underscores (checked apart).
_TOKEN = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")

ROBOT_DESCRIPTION = "/robot_description"
JOINT_TRAJECTORY = "/joint_trajectory"
JOINT_STATES = "/joint_states"
TF = "/tf"
TF_STATIC = "/tf_static"
WRENCH_PREFIX = "/wrench/"
SIM_PREFIX = "/sim/"

_STRING = "std_msgs/msg/String"
_TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
_JOINT_STATE = "sensor_msgs/msg/JointState"
_TF_MESSAGE = "tf2_msgs/msg/TFMessage"
_WRENCH = "geometry_msgs/msg/WrenchStamped"


@dataclass(frozen=True)
class SimRecording:
    """A simulation of the plan, as the bag needs it (see the module docstring).

    ``t (K+1,)`` sample times; ``q (K+1, 7 + J)``, ``v (K+1, 6 + J)`` simulated states
    (Pinocchio order, the joints in ``joint_names`` order); ``tau (K, J)`` torques applied
    over each step; ``wrenches (K, F, 6)`` ground wrenches at the sole origins
    (world-aligned axes) during each step; ``sole_positions (K+1, F, 3)``.
    """

    engine: str
    t: np.ndarray
    q: np.ndarray
    v: np.ndarray
    tau: np.ndarray
    wrenches: np.ndarray
    sole_positions: np.ndarray
    joint_names: tuple[str, ...]
    soles: tuple[str, ...]


@dataclass(frozen=True)
class BagPlan:
    """Everything one bag holds: the 1 kHz record and what is derived from it per sample
    (``com (M, 3)``, ``sole_positions (M, F, 3)``, ``accelerations (M, J)`` of the actuated
    joints), the URDF text, the root link's name, the simulations and the bag's custom data."""

    record: Resampled
    com: np.ndarray
    sole_positions: np.ndarray
    accelerations: np.ndarray
    urdf: str
    root_link: str
    sims: tuple[SimRecording, ...] = ()
    custom: dict[str, str] = field(default_factory=dict)
    links: LinkTransforms | None = None


@dataclass(frozen=True)
class LinkTransforms:
    """The links' transforms robot_state_publisher would publish for the record: per URDF
    joint after the root, parent link → child link. ``moving`` names the (parent, child)
    pairs of the movable joints, ``poses (M, len(moving), 7)`` their transforms per sample
    (position, then the unit quaternion x, y, z, w); ``fixed`` and ``fixed_poses
    (len(fixed), 7)`` those of the fixed joints, constant."""

    moving: tuple[tuple[str, str], ...]
    poses: np.ndarray
    fixed: tuple[tuple[str, str], ...]
    fixed_poses: np.ndarray


@dataclass(frozen=True)
class BagInfo:
    """What :func:`export_ros2` wrote: the bag folder, its format, the message count per
    topic, the size of the bag's files (bytes), the seconds it took, where the 1 kHz
    record came from, and whether the solve converged (with its status)."""

    path: Path
    format: str
    counts: dict[str, int]
    bytes: int
    seconds: float
    source: str
    converged: bool
    status: str


# ---------------------------------------------------------------------- the call
def export_ros2(result_dir: str | os.PathLike, out: str | os.PathLike, *,
                fmt: str = DEFAULT_FORMAT, force: bool = False,
                link_transforms: bool = False) -> BagInfo:
    """Write the ROS 2 bag of the result folder ``result_dir`` into the folder ``out``.

    ``fmt``: ``"mcap"`` (default) or ``"sqlite3"``; ``force`` replaces an existing bag at
    ``out``; ``link_transforms`` adds the links' transforms (see the module docstring for
    them, the topics, the stamps and the error cases).
    """
    start = time.perf_counter()
    check_format(fmt)
    require_rosbags()
    target = check_output(out, force)
    if _same_or_inside(Path(result_dir), target):
        raise ValueError(f"the bag {str(target)!r} would replace the result folder it is written from")
    plan = bag_plan(result_dir, link_transforms=link_transforms)
    counts = write_bag(plan, target, fmt=fmt, force=force)
    size = sum(p.stat().st_size for p in target.iterdir() if p.is_file())
    return BagInfo(target, fmt, counts, size, time.perf_counter() - start,
                   plan.custom["rh5opt.record"], plan.custom["rh5opt.converged"] == "true",
                   plan.custom["rh5opt.status"])


def require_rosbags() -> None:
    """ValueError (with the command that installs it) when the rosbags library is missing."""
    try:
        import rosbags.rosbag2
        import rosbags.typesys  # noqa: F401
    except ImportError as missing:
        raise ValueError(f"writing ROS 2 bags needs the rosbags library ({missing}); install it "
                         "with: pip install 'rh5opt[ros2]'") from None


def check_format(fmt: str) -> str:
    """``fmt`` if it is one of :data:`FORMATS`, else a ValueError that lists them."""
    if fmt not in FORMATS:
        raise ValueError(f"unknown bag format {fmt!r}; the formats are {', '.join(FORMATS)}")
    return fmt


def check_output(out: str | os.PathLike, force: bool) -> Path:
    """The bag folder ``out``, checked without writing: it must not exist unless ``force``,
    and with ``force`` it must be a bag folder (holding ``metadata.yaml``)."""
    target = Path(out)
    if target.exists() or target.is_symlink():
        if not force:
            raise ValueError(f"the output {str(target)!r} exists; give --force to replace it "
                             "(nothing was written)")
        if target.is_symlink() or not target.is_dir() or not (target / "metadata.yaml").is_file():
            raise ValueError(f"refusing to replace {str(target)!r}: it is not a ROS 2 bag folder "
                             "(no metadata.yaml in it); choose another output (nothing was written)")
    parent = target.parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise ValueError(f"cannot create the bag {str(target)!r}: {str(parent)!r} is not a directory")
    return target


# ---------------------------------------------------------------------- reading the result
def bag_plan(result_dir: str | os.PathLike, *, link_transforms: bool = False) -> BagPlan:
    """What the bag of the result folder ``result_dir`` holds, with the links' transforms
    when ``link_transforms`` (ValueError for a folder without a solution, or with names a
    bag cannot hold)."""
    # The result readers sit above this module (they import the 1 kHz record's module):
    # imported here, when a bag is made.
    from rh5opt.report import load_result

    folder = Path(result_dir)
    if not folder.is_dir():
        raise ValueError(f"no result folder at {str(folder)!r}")
    loaded = load_result(folder)
    solution, robot = loaded.solution, loaded.robot
    record, source = _record(solution, robot, loaded.trajectory_file)
    model = _record_model(robot)
    if tuple(_joint_names(model)) != tuple(record.joint_names):
        raise ValueError(f"the joints of the 1 kHz record of {str(folder)!r} are not those of its "
                         f"robot {robot.name!r}; run `rh5opt report {folder}` to rewrite it")
    check_names(record.actuated_joints, record.foot_labels, record.soles)
    sims = tuple(_sim_recordings(folder, record))
    custom = {"rh5opt.case": solution.case, "rh5opt.converged": str(bool(solution.converged)).lower(),
              "rh5opt.status": solution.status, "rh5opt.solution_digest": solution_digest(solution),
              "rh5opt.record": source, "rh5opt.time_origin": "t = 0 s of the plan = 0 ns"}
    return BagPlan(record=record, com=_com(model, record.q), sole_positions=_sole_positions(
        model, record.q, record.soles), accelerations=joint_accelerations(record, solution.times),
        urdf=robot_description(robot.urdf_path), root_link=_root_link(model),
        sims=sims, custom=custom,
        links=links_of_record(model, record.q) if link_transforms else None)


_MESH_FILE = re.compile(r"""(<mesh\b[^>]*?\bfilename\s*=\s*)(["'])([^"']*)\2""")


def robot_description(urdf_path: str | os.PathLike) -> str:
    """The URDF text for ``/robot_description``: the file's text, with each mesh file given
    as a relative path (RH5's ``../meshes/*.STL``) made an absolute ``file://`` URI resolved
    against the URDF's folder, since a URDF received on a topic has no folder to resolve it
    against (RViz and Foxglove then find the meshes on this machine); URIs with a scheme
    (``package://``, ``file://``, ``http://``) and absolute paths are kept as they are."""
    path = Path(urdf_path)
    text = path.read_text(encoding="utf-8")
    folder = path.resolve().parent

    def absolute(match: re.Match) -> str:
        target = match.group(3)
        if "://" in target or os.path.isabs(target):
            return match.group(0)
        uri = (folder / target).resolve().as_uri()
        return f"{match.group(1)}{match.group(2)}{uri}{match.group(2)}"

    return _MESH_FILE.sub(absolute, text)


def _record(solution: Solution, robot: Any, file: Path | None) -> tuple[Resampled, str]:
    """The 1 kHz record: the folder's file when it is this solution's, else resampled."""
    if file is not None:
        try:
            stored = read_trajectory(file)
        except ValueError:
            stored = None
        if stored is not None and stored.solution_digest == solution_digest(solution):
            return stored.trajectory, str(file)
    return resample_for_robot(solution, robot), "solution.npz (resampled at 1 kHz)"


def _record_model(robot: Any) -> pin.Model:
    """The model of the record's joints: the whole robot when the variant locked some."""
    if getattr(robot, "locked_posture", None):
        from rh5opt.results.whole_robot import full_model

        return full_model(str(robot.urdf_path), robot.model, list(robot.locked_joints))
    return robot.model


def _joint_names(model: pin.Model) -> list[str]:
    return [str(model.names[j]) for j in range(2, model.njoints)]


def _root_link(model: pin.Model) -> str:
    """The URDF link the free-flyer root joint (joint 1) moves."""
    for frame in model.frames:
        if frame.type == pin.FrameType.BODY and frame.parentJoint == 1:
            return str(frame.name)
    raise ValueError(f"model {model.name!r} has no link on its root joint")


def _sim_recordings(folder: Path, record: Resampled) -> Iterator[SimRecording]:
    """The simulations ``rh5opt simulate`` wrote into the result folder (``sim-<engine>/``)."""
    from rh5opt.sim.log import SimLog

    for log_file in sorted(folder.glob("sim-*/sim_log.npz")):
        engine = log_file.parent.name[len("sim-"):]
        try:
            log = SimLog.load(log_file)
        except (OSError, KeyError, ValueError) as err:
            raise ValueError(f"{log_file} is not a readable simulation log: {err}") from err
        joints = tuple(str(n) for n in log.joint_names)
        soles = tuple(str(s) for s in log.soles)
        if joints != tuple(record.joint_names) or soles != tuple(record.soles):
            raise ValueError(f"the simulation {log_file} ran other joints or feet than the plan "
                             f"of {str(folder)!r}; simulate the plan again")
        if not _TOKEN.match(engine) or "__" in engine:
            raise ValueError(f"the simulation folder {str(log_file.parent)!r} gives {engine!r}, "
                             "which is no ROS name; rename the folder sim-<letters, digits, _>")
        yield SimRecording(engine=engine, t=log.t, q=log.q, v=log.v, tau=log.tau,
                           wrenches=log.foot_wrench, sole_positions=log.sole_position,
                           joint_names=joints, soles=soles)


def check_names(joints: Sequence[str], feet: Sequence[str], soles: Sequence[str]) -> None:
    """ValueError for names a bag cannot hold apart: two joints or two feet of one name, a
    foot (its ``/wrench/<foot>`` topic) named as a joint, or a frame of the bag's
    transforms named twice; and for a foot that is no ROS name token."""
    for what, names in (("joints", joints), ("feet", feet), ("soles", soles)):
        seen = [n for i, n in enumerate(names) if n in names[:i]]
        if seen:
            raise ValueError(f"two {what} are named {seen[0]!r}; a bag cannot tell them apart")
    both = [n for n in feet if n in joints]
    if both:
        raise ValueError(f"the foot {both[0]!r} (topic {WRENCH_PREFIX}{both[0]}) has the name of a "
                         "joint; a bag cannot tell them apart")
    for foot in feet:
        if not _TOKEN.match(foot) or "__" in foot:
            raise ValueError(f"the foot name {foot!r} cannot be a ROS topic name "
                             f"({WRENCH_PREFIX}{foot}): use letters, digits and single _, "
                             "not starting with a digit")
    frames = [WORLD_FRAME, COM_FRAME, *(s + ALIGNED_SUFFIX for s in soles)]
    clash = [n for n in joints if n in frames]
    if clash:
        raise ValueError(f"the joint {clash[0]!r} has the name of a frame of the bag's transforms")


# ---------------------------------------------------------------------- derived per sample
def joint_accelerations(record: Resampled, knot_times: np.ndarray) -> np.ndarray:
    """Accelerations (M, J) of the record's actuated joints: central differences of its
    velocities (``numpy.gradient``, second order, one-sided at the ends), taken piece by
    piece between the knot times that repeat (impacts, junctions), where the velocity
    jumps; a sample on such a time starts the next piece (it holds the post-impact value).
    A piece of one sample has zero acceleration."""
    columns = [6 + record.joint_names.index(j) for j in record.actuated_joints]
    v = record.v[:, columns]
    t = record.t
    repeated = np.unique(knot_times[1:][np.diff(knot_times) == 0.0])
    bounds = [0, *np.searchsorted(t, repeated, side="left").tolist(), len(t)]
    a = np.zeros_like(v)
    for lo, hi in itertools.pairwise(bounds):
        if hi - lo >= 3:
            a[lo:hi] = np.gradient(v[lo:hi], t[lo:hi], axis=0, edge_order=2)
        elif hi - lo == 2:
            a[lo:hi] = (v[lo + 1] - v[lo]) / (t[lo + 1] - t[lo])
    return a


def _com(model: pin.Model, qs: np.ndarray) -> np.ndarray:
    data = model.createData()
    return np.array([pin.centerOfMass(model, data, q, False) for q in qs])


def _sole_positions(model: pin.Model, qs: np.ndarray, soles: Sequence[str]) -> np.ndarray:
    data = model.createData()
    ids = [model.getFrameId(s) for s in soles]
    out = np.zeros((qs.shape[0], len(ids), 3))
    for k, q in enumerate(qs):
        pin.framesForwardKinematics(model, data, q)
        for i, frame in enumerate(ids):
            out[k, i] = data.oMf[frame].translation
    return out


def links_of_record(model: pin.Model, qs: np.ndarray) -> LinkTransforms:
    """The links' transforms (:class:`LinkTransforms`) of ``model`` at the postures ``qs``,
    by Pinocchio's forward kinematics (each URDF link is a body frame; the frame before it
    is the joint it hangs on, the one before that the parent link)."""
    pairs: list[tuple[str, str, bool, int, int]] = []
    for child, frame in enumerate(model.frames):
        if frame.type != pin.FrameType.BODY:
            continue
        joint = model.frames[frame.parentFrame]
        parent = joint.parentFrame
        while parent != 0 and model.frames[parent].type != pin.FrameType.BODY:
            parent = model.frames[parent].parentFrame
        if parent == 0:  # the root link: world → root link is the base pose
            continue
        pairs.append((model.frames[parent].name, frame.name,
                      joint.type == pin.FrameType.FIXED_JOINT, parent, child))
    data = model.createData()

    def relative(parent: int, child: int) -> np.ndarray:
        pose = data.oMf[parent].actInv(data.oMf[child])
        return np.concatenate([pose.translation, pin.Quaternion(pose.rotation).coeffs()])

    moving = [p for p in pairs if not p[2]]
    fixed = [p for p in pairs if p[2]]
    poses = np.zeros((qs.shape[0], len(moving), 7))
    fixed_poses = np.zeros((len(fixed), 7))
    for k, q in enumerate(qs):
        pin.framesForwardKinematics(model, data, q)
        for i, (_, _, _, parent, child) in enumerate(moving):
            poses[k, i] = relative(parent, child)
        if k == 0:
            for i, (_, _, _, parent, child) in enumerate(fixed):
                fixed_poses[i] = relative(parent, child)
    return LinkTransforms(tuple((a, b) for a, b, *_ in moving), poses,
                          tuple((a, b) for a, b, *_ in fixed), fixed_poses)


def stamps_ns(t: np.ndarray) -> np.ndarray:
    """Nanosecond stamps of the times ``t`` (s): ``round(t·1e9)``; ValueError before 0."""
    ns = np.rint(np.asarray(t, dtype=float) * 1e9).astype(np.int64)
    if ns.size and ns.min() < 0:
        raise ValueError(f"a bag cannot hold times before 0 s (the plan starts at {t[0]} s)")
    return ns


# ---------------------------------------------------------------------- writing
def write_bag(plan: BagPlan, out: str | os.PathLike, *, fmt: str = DEFAULT_FORMAT,
              force: bool = False) -> dict[str, int]:
    """Write ``plan`` as a bag folder ``out`` (atomically, see the module docstring);
    return the message count per topic."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    check_format(fmt)
    target = check_output(out, force)
    plugin = StoragePlugin.MCAP if fmt == "mcap" else StoragePlugin.SQLITE3
    created = [p for p in target.parents if not p.exists()]  # deepest first
    target.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}.", suffix=".tmp"))
    done = False
    try:
        bag = staging / target.name
        counts: dict[str, int] = {}
        with Writer(bag, version=BAG_VERSION, storage_plugin=plugin) as writer:
            for key, value in plan.custom.items():
                writer.set_custom_data(key, value)
            connections: dict[str, Any] = {}
            store = _typestore()
            for topic, msgtype, qos in _topics(plan):
                connections[topic] = writer.add_connection(topic, msgtype, typestore=store,
                                                           offered_qos_profiles=[qos])
                counts[topic] = 0
            for stamp, topic, data in _messages(plan):
                writer.write(connections[topic], int(stamp), data)
                counts[topic] += 1
        _publish(bag, target)
        done = True
    except OSError as error:
        if no_space(error):
            raise disk_full_error(error, target, "the ROS 2 bag") from error
        raise OSError(error.errno, f"writing the ROS 2 bag {target} failed ({error}); "
                                   "no partial bag was left") from error
    finally:
        shutil.rmtree(staging, ignore_errors=True)
        for folder in created if not done else ():  # the parents made for the bag, if it failed
            with contextlib.suppress(OSError):
                folder.rmdir()
    return counts


def _publish(bag: Path, target: Path) -> None:
    """Rename the finished ``bag`` onto ``target``, an existing bag moved aside first."""
    if not (target.exists() or target.is_symlink()):
        os.rename(bag, target)
        return
    old = Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}.", suffix=".old"))
    aside = old / target.name
    os.rename(target, aside)
    try:
        os.rename(bag, target)
    except BaseException:
        os.rename(aside, target)
        raise
    finally:
        shutil.rmtree(old, ignore_errors=True)  # the old bag (or nothing, once put back)


@functools.cache
def _typestore():
    """The message definitions of ROS 2 Jazzy (rosbags' typestore)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_JAZZY)


def _qos(depth: int, transient_local: bool = False):
    from rosbags.interfaces import (
        Qos,
        QosDurability,
        QosHistory,
        QosLiveliness,
        QosReliability,
        QosTime,
    )

    zero = QosTime(0, 0)  # the RMW default (infinite)
    return Qos(QosHistory.KEEP_LAST, depth, QosReliability.RELIABLE,
               QosDurability.TRANSIENT_LOCAL if transient_local else QosDurability.VOLATILE,
               zero, zero, QosLiveliness.AUTOMATIC, zero, False)


def sim_namespace(engine: str) -> str:
    """The topic namespace of the simulation in ``engine``: ``/sim/<engine>``."""
    return f"{SIM_PREFIX}{engine}"


def _topics(plan: BagPlan) -> list[tuple[str, str, Any]]:
    topics = [(ROBOT_DESCRIPTION, _STRING, _qos(1, transient_local=True)),
              (JOINT_TRAJECTORY, _TRAJECTORY, _qos(10)),
              (JOINT_STATES, _JOINT_STATE, _qos(10)),
              (TF, _TF_MESSAGE, _qos(100))]
    if plan.links is not None:
        topics.append((TF_STATIC, _TF_MESSAGE, _qos(1, transient_local=True)))
    topics += [(WRENCH_PREFIX + foot, _WRENCH, _qos(10)) for foot in plan.record.foot_labels]
    for sim in plan.sims:
        ns = sim_namespace(sim.engine)
        topics.append((ns + JOINT_STATES, _JOINT_STATE, _qos(10)))
        topics += [(ns + WRENCH_PREFIX + foot, _WRENCH, _qos(10)) for foot in plan.record.foot_labels]
    return topics


def _messages(plan: BagPlan) -> Iterator[tuple[int, str, bytes]]:
    """Every message as (stamp ns, topic, CDR bytes), in time order."""
    store = _typestore()
    m = _Messages(store)
    rec = plan.record
    ns = stamps_ns(rec.t)
    joints = list(rec.actuated_joints)
    cols = [rec.joint_names.index(j) for j in joints]
    q, v = rec.q[:, 7:][:, cols], rec.v[:, 6:][:, cols]
    labels = list(rec.foot_labels)
    aligned = [s + ALIGNED_SUFFIX for s in rec.soles]
    out: list[tuple[int, int, str, bytes]] = []  # (stamp, order, topic, data)
    out.append((int(ns[0]), 0, ROBOT_DESCRIPTION, m.serialize(m.string(plan.urdf), _STRING)))
    links = plan.links
    if links is not None:
        static = [(child, links.fixed_poses[i, :3], links.fixed_poses[i, 3:], parent)
                  for i, (parent, child) in enumerate(links.fixed)]
        out.append((int(ns[0]), 0, TF_STATIC, m.serialize(m.tf(int(ns[0]), static), _TF_MESSAGE)))
    out.append((int(ns[0]), 1, JOINT_TRAJECTORY,
                m.serialize(m.trajectory(int(ns[0]), joints, ns - ns[0], q, v, plan.accelerations,
                                         rec.tau), _TRAJECTORY)))
    for k in range(rec.t.shape[0]):
        stamp = int(ns[k])
        out.append((stamp, 2, JOINT_STATES,
                    m.serialize(m.joint_state(stamp, joints, q[k], v[k], rec.tau[k]), _JOINT_STATE)))
        frames = [(plan.root_link, rec.q[k, :3], rec.q[k, 3:7]), (COM_FRAME, plan.com[k], None)]
        frames += [(name, plan.sole_positions[k, i], None) for i, name in enumerate(aligned)]
        if links is not None:
            frames += [(child, links.poses[k, i, :3], links.poses[k, i, 3:], parent)
                       for i, (parent, child) in enumerate(links.moving)]
        out.append((stamp, 3, TF, m.serialize(m.tf(stamp, frames), _TF_MESSAGE)))
        for i, label in enumerate(labels):
            out.append((stamp, 4 + i, WRENCH_PREFIX + label,
                        m.serialize(m.wrench(stamp, aligned[i], rec.wrenches[k, i]), _WRENCH)))
    order = 4 + len(labels)
    for sim in plan.sims:
        ns_sim = stamps_ns(sim.t)
        prefix = sim_namespace(sim.engine)
        frame_prefix = f"sim_{sim.engine}/"
        cols_sim = [sim.joint_names.index(j) for j in joints]
        for k in range(sim.tau.shape[0]):
            stamp = int(ns_sim[k])
            out.append((stamp, order, prefix + JOINT_STATES, m.serialize(m.joint_state(
                stamp, joints, sim.q[k, 7:][cols_sim], sim.v[k, 6:][cols_sim], sim.tau[k][cols_sim]),
                _JOINT_STATE)))
            frames = [(frame_prefix + plan.root_link, sim.q[k, :3], sim.q[k, 3:7])]
            frames += [(frame_prefix + name, sim.sole_positions[k, i], None)
                       for i, name in enumerate(aligned)]
            out.append((stamp, order + 1, TF, m.serialize(m.tf(stamp, frames), _TF_MESSAGE)))
            for i, label in enumerate(labels):
                out.append((stamp, order + 2 + i, prefix + WRENCH_PREFIX + label, m.serialize(
                    m.wrench(stamp, frame_prefix + aligned[i], sim.wrenches[k, i]), _WRENCH)))
        order += 2 + len(labels)
    out.sort(key=lambda item: (item[0], item[1]))
    for stamp, _, topic, data in out:
        yield stamp, topic, data


class _Messages:
    """Builders of the bag's messages from numpy rows (float64 values kept as they are)."""

    def __init__(self, store) -> None:
        self.store = store
        self.types = store.types

    def serialize(self, message, msgtype: str) -> bytes:
        return bytes(self.store.serialize_cdr(message, msgtype))

    def time(self, ns: int):
        sec, nanosec = divmod(int(ns), 1_000_000_000)
        return self.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)

    def duration(self, ns: int):
        sec, nanosec = divmod(int(ns), 1_000_000_000)
        return self.types["builtin_interfaces/msg/Duration"](sec=sec, nanosec=nanosec)

    def header(self, ns: int, frame: str = ""):
        return self.types["std_msgs/msg/Header"](stamp=self.time(ns), frame_id=frame)

    def string(self, text: str):
        return self.types[_STRING](data=text)

    def joint_state(self, ns: int, names: list[str], q: np.ndarray, v: np.ndarray, tau: np.ndarray):
        return self.types[_JOINT_STATE](
            header=self.header(ns), name=names, position=np.ascontiguousarray(q, dtype=np.float64),
            velocity=np.ascontiguousarray(v, dtype=np.float64),
            effort=np.ascontiguousarray(tau, dtype=np.float64))

    def trajectory(self, ns: int, names: list[str], from_start: np.ndarray, q: np.ndarray,
                   v: np.ndarray, a: np.ndarray, tau: np.ndarray):
        point = self.types["trajectory_msgs/msg/JointTrajectoryPoint"]
        f64 = lambda row: np.ascontiguousarray(row, dtype=np.float64)
        points = [point(positions=f64(q[k]), velocities=f64(v[k]), accelerations=f64(a[k]),
                        effort=f64(tau[k]), time_from_start=self.duration(int(from_start[k])))
                  for k in range(q.shape[0])]
        return self.types[_TRAJECTORY](header=self.header(ns), joint_names=names, points=points)

    def tf(self, ns: int, frames: list[tuple]):
        """A TFMessage of (child, position, quaternion x y z w or None for identity[, parent
        frame, default the world]) tuples."""
        t = self.types
        transforms = []
        for child, position, quat, *parent in frames:
            x, y, z, w = (0.0, 0.0, 0.0, 1.0) if quat is None else (float(c) for c in quat)
            transforms.append(t["geometry_msgs/msg/TransformStamped"](
                header=self.header(ns, parent[0] if parent else WORLD_FRAME), child_frame_id=child,
                transform=t["geometry_msgs/msg/Transform"](
                    translation=self.vector(position),
                    rotation=t["geometry_msgs/msg/Quaternion"](x=x, y=y, z=z, w=w))))
        return t[_TF_MESSAGE](transforms=transforms)

    def vector(self, xyz: np.ndarray):
        return self.types["geometry_msgs/msg/Vector3"](x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2]))

    def wrench(self, ns: int, frame: str, w: np.ndarray):
        return self.types[_WRENCH](header=self.header(ns, frame), wrench=self.types[
            "geometry_msgs/msg/Wrench"](force=self.vector(w[:3]), torque=self.vector(w[3:6])))


def _same_or_inside(folder: Path, target: Path) -> bool:
    """Whether ``folder`` is ``target`` or inside it (replacing ``target`` would delete it)."""
    a, b = os.path.realpath(folder), os.path.realpath(target)
    return a == b or a.startswith(b.rstrip(os.sep) + os.sep)


__all__ = [
    "ALIGNED_SUFFIX",
    "BAG_VERSION",
    "COM_FRAME",
    "DEFAULT_FORMAT",
    "FORMATS",
    "WORLD_FRAME",
    "BagInfo",
    "BagPlan",
    "LinkTransforms",
    "SimRecording",
    "bag_plan",
    "check_format",
    "check_names",
    "check_output",
    "export_ros2",
    "joint_accelerations",
    "links_of_record",
    "require_rosbags",
    "robot_description",
    "sim_namespace",
    "stamps_ns",
    "write_bag",
]
