"""Where robot descriptions come from: the bundled ones and example-robot-data.

A *bundled* robot lives in the repository's top-level ``robots/NAME/`` folder, which is
installed as the package-data subpackage ``rh5opt.robots`` (see pyproject.toml), so it is
found through :func:`importlib.resources.files` both in an editable and in a plain
``pip install .``. What the folder cannot say by itself (nominal posture, variants, sole
frames, foot size) is stated here, once, in a :class:`BundledRobot`.

Robots of the optional ``example-robot-data`` package are also accepted by name when that
package is installed (floating-base ones only: rh5opt plans legged motions).
"""

from __future__ import annotations

import csv
import functools
import importlib.resources
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType

import numpy as np
import pinocchio as pin

from rh5opt.util.errors import unknown_name_error

#: The package whose data folder holds the bundled robot descriptions.
ROBOTS_PACKAGE = "rh5opt.robots"


@dataclass(frozen=True)
class JointLimits:
    """Planning limits of one 1-dof joint (rad or m, rad/s or m/s, N·m or N)."""

    lower_position: float
    upper_position: float
    velocity: float
    effort: float


@dataclass(frozen=True)
class BundledRobot:
    """What rh5opt knows about one robot shipped in ``robots/``.

    ``variants`` maps each variant name to the joints it locks; locked joints are held at
    their value in ``nominal_posture`` (0 for joints it does not name).
    """

    name: str
    urdf: str  # relative to robots/NAME/
    limits_csv: str | None  # relative to robots/NAME/, or None
    soles: tuple[str, str]  # (left, right) frame names
    foot_size: tuple[float, float]  # full length (x) and width (y) of each sole, m
    nominal_posture: Mapping[str, float]
    variants: Mapping[str, tuple[str, ...]]
    default_variant: str
    description: str = ""

    def path(self, relative: str) -> Path:
        """Return the installed path of a file of this robot's folder."""
        return bundled_file(self.name, relative)

    @property
    def urdf_path(self) -> Path:
        return self.path(self.urdf)


_RH5_ARM_JOINTS = tuple(
    f"A{side}{joint}"
    for side in "LR"
    for joint in (
        "Shoulder1",
        "Shoulder2",
        "Shoulder3",
        "Elbow",
        "WristRoll",
        "WristYaw",
        "WristPitch",
    )
)
_RH5_SHOULDER_JOINTS = tuple(j for j in _RH5_ARM_JOINTS if "Shoulder" in j)
_RH5_HEAD_JOINTS = ("HeadPitch", "HeadRoll", "HeadYaw")


def _rh5_nominal_posture() -> dict[str, float]:
    """Thesis standing posture (robots/rh5/README.md); joints not named here are 0."""
    posture = {"BodyPitch": 0.2}
    for leg in ("LL", "LR"):
        posture.update({f"{leg}Hip3": -0.33, f"{leg}Knee": 0.63, f"{leg}AnklePitch": -0.30})
    posture.update(
        {"ALShoulder1": -0.25, "ALShoulder2": 0.1, "ARShoulder1": 0.25, "ARShoulder2": -0.1}
    )
    return posture


RH5 = BundledRobot(
    name="rh5",
    urdf="urdf/rh5.urdf",
    limits_csv="limits.csv",
    soles=("FL_SupportCenter", "FR_SupportCenter"),
    foot_size=(0.20, 0.08),
    nominal_posture=MappingProxyType(_rh5_nominal_posture()),
    variants=MappingProxyType(
        {
            # thesis-cases.md, "Robot set-up": 14 arm + 3 head joints locked, nv 21.
            "fixed-arms": _RH5_ARM_JOINTS + _RH5_HEAD_JOINTS,
            # Elbows and wrists (4 per arm: 8 joints; the spec table's "(6)" miscounts
            # them, its actuated list and nv 27 are what is kept) and the head.
            "jump": tuple(j for j in _RH5_ARM_JOINTS if j not in _RH5_SHOULDER_JOINTS)
            + _RH5_HEAD_JOINTS,
            "full": (),
        }
    ),
    default_variant="full",
    description="DFKI RH5 humanoid, serialized tree model (32 actuated joints, about 65 kg)",
)

BUNDLED_ROBOTS: Mapping[str, BundledRobot] = MappingProxyType({RH5.name: RH5})


def bundled_file(robot_name: str, relative: str) -> Path:
    """Return the path of ``robots/ROBOT_NAME/RELATIVE`` as installed with rh5opt.

    Raises ValueError if the file is not there (a broken installation).
    """
    traversable = importlib.resources.files(ROBOTS_PACKAGE) / robot_name / relative
    path = Path(str(traversable))
    if not path.is_file():
        raise ValueError(
            f"bundled file {robot_name}/{relative} is missing from the rh5opt installation "
            f"(looked at {path}); reinstall rh5opt"
        )
    return path


def read_limits_csv(path: Path) -> dict[str, JointLimits]:
    """Parse a limits table with header ``joint,lower_position,upper_position,velocity,effort``.

    Raises ValueError naming the file and line of any malformed or inconsistent row.
    """
    expected = ["joint", "lower_position", "upper_position", "velocity", "effort"]
    limits: dict[str, JointLimits] = {}
    with open(path, newline="", encoding="utf-8") as stream:
        reader = csv.reader(stream)
        header = next(reader, None)
        if header is None or [h.strip() for h in header] != expected:
            raise ValueError(f"{path}: header must be {','.join(expected)}, got {header}")
        for row in reader:
            line = reader.line_num
            if not row or all(not cell.strip() for cell in row):
                continue
            if len(row) != len(expected):
                raise ValueError(f"{path}:{line}: expected {len(expected)} columns, got {row}")
            joint = row[0].strip()
            try:
                lower, upper, velocity, effort = (float(cell) for cell in row[1:])
            except ValueError:
                raise ValueError(f"{path}:{line}: non-numeric limit in {row}") from None
            if not all(math.isfinite(x) for x in (lower, upper, velocity, effort)):
                raise ValueError(f"{path}:{line}: limits must be finite, got {row}")
            if lower > upper or velocity <= 0 or effort <= 0:
                raise ValueError(
                    f"{path}:{line}: need lower <= upper and positive velocity and effort, "
                    f"got {row}"
                )
            if joint in limits:
                raise ValueError(f"{path}:{line}: joint {joint!r} is listed twice")
            limits[joint] = JointLimits(lower, upper, velocity, effort)
    return limits


# --- example-robot-data -----------------------------------------------------------------

#: Sole frames and foot size (length x width, m) used for example-robot-data robots when
#: the caller gives none. TALOS' feet are taken as 0.20 m x 0.10 m rectangles.
EXAMPLE_ROBOT_DATA_DEFAULTS: Mapping[str, tuple[tuple[str, str], tuple[float, float]]] = (
    MappingProxyType(
        {
            name: (("left_sole_link", "right_sole_link"), (0.20, 0.10))
            for name in ("talos", "talos_box", "talos_full", "talos_full_box", "talos_legs")
        }
    )
)


#: Point-contact feet of the example-robot-data quadrupeds (frame names, in the order
#: left-front, right-front, left-hind, right-hind), used when the caller declares no contacts.
EXAMPLE_ROBOT_DATA_POINT_FEET: Mapping[str, tuple[str, ...]] = MappingProxyType({
    "anymal": ("LF_FOOT", "RF_FOOT", "LH_FOOT", "RH_FOOT"),
    "anymal_c": ("LF_FOOT", "RF_FOOT", "LH_FOOT", "RH_FOOT"),
    "hyq": ("lf_foot", "rf_foot", "lh_foot", "rh_foot"),
    "solo12": ("FL_FOOT", "FR_FOOT", "HL_FOOT", "HR_FOOT"),
    "go2": ("FL_foot", "FR_foot", "RL_foot", "RR_foot"),
})


def _example_robot_data_loaders() -> Mapping[str, type] | None:
    try:
        from example_robot_data.robots_loader import ROBOTS
    except ImportError:
        return None
    return ROBOTS


def example_robot_data_names() -> list[str]:
    """Names of the floating-base robots of example-robot-data (empty if not installed)."""
    loaders = _example_robot_data_loaders()
    if loaders is None:
        return []
    return sorted(name for name, loader in loaders.items() if getattr(loader, "free_flyer", False))


def available_robot_names() -> list[str]:
    """Every robot name :func:`rh5opt.load_robot` accepts: bundled first, then others."""
    bundled = list(BUNDLED_ROBOTS)
    return bundled + [n for n in example_robot_data_names() if n not in BUNDLED_ROBOTS]


def is_example_robot_data_name(name: str) -> bool:
    """True if ``name`` is a robot of example-robot-data (installed), of any base kind."""
    loaders = _example_robot_data_loaders()
    return loaders is not None and name in loaders


@functools.lru_cache(maxsize=8)
def _load_example_robot_data_cached(name: str) -> tuple[pin.Model, np.ndarray, Path]:
    loaders = _example_robot_data_loaders()
    assert loaders is not None and name in loaders
    loader = loaders[name]()
    return (
        loader.robot.model,
        np.array(loader.robot.q0, dtype=float),
        Path(loader.df_path).resolve(),
    )


def load_example_robot_data(name: str) -> tuple[pin.Model, np.ndarray, Path]:
    """Return (model, reference posture q0, URDF path) of an example-robot-data robot.

    The model is a fresh copy (the parsed one is cached, parsing takes ~0.5 s). Its q0 is
    the loader's reference posture (SRDF ``half_sitting`` where the robot has one, else
    neutral). Raises ValueError for unknown or fixed-base names.
    """
    loaders = _example_robot_data_loaders()
    if loaders is None or name not in loaders:
        raise unknown_name_error("robot", name, available_robot_names(), max_listed=100)
    if not getattr(loaders[name], "free_flyer", False):
        raise ValueError(
            f"robot {name!r} of example-robot-data has a fixed base; rh5opt needs a "
            f"floating-base (free-flyer) robot. Floating-base robots: "
            + ", ".join(repr(n) for n in available_robot_names())
        )
    model, q0, urdf = _load_example_robot_data_cached(name)
    return pin.Model(model), q0.copy(), urdf


# --- mesh file names --------------------------------------------------------------------
#
# URDFs name their meshes as paths relative to the file, ``file://`` URIs or ROS
# ``package://PACKAGE/PATH`` URIs (every example-robot-data robot does). Pinocchio needs no
# meshes, but the simulators' collision geometry and the viewer's and animation's visuals
# do; MuJoCo and PyBullet cannot resolve ``package://`` themselves, so the URDF they read
# has every mesh resolved first (:meth:`rh5opt.sim.model.SimModel.engine_urdf`).

def package_search_roots() -> list[Path]:
    """The folders that may hold ROS packages, in the order they are searched: each entry of
    ``$ROS_PACKAGE_PATH`` (a package itself or a folder of packages), ``share/`` of each
    prefix of ``$AMENT_PREFIX_PATH`` and ``$COLCON_PREFIX_PATH`` (ROS 2), and the ``share/``
    folder of example-robot-data (its package ``example-robot-data``) when it is installed."""
    roots = [Path(p) for p in os.environ.get("ROS_PACKAGE_PATH", "").split(os.pathsep) if p]
    for variable in ("AMENT_PREFIX_PATH", "COLCON_PREFIX_PATH"):
        roots += [Path(p) / "share" for p in os.environ.get(variable, "").split(os.pathsep) if p]
    try:
        from example_robot_data.robots_loader import EXAMPLE_ROBOT_DATA_MODEL_DIR
    except ImportError:
        pass
    else:  # .../share/example-robot-data/robots
        roots.append(Path(EXAMPLE_ROBOT_DATA_MODEL_DIR).resolve().parent.parent)
    return roots


def resolve_mesh_filename(filename: str, urdf_dir: str | os.PathLike[str]) -> Path:
    """The file a URDF's mesh ``filename`` names: a path relative to the URDF's folder
    ``urdf_dir``, an absolute path, a ``file://`` URI or ``package://PACKAGE/PATH``, found as
    ``ROOT/PACKAGE/PATH`` or ``ROOT/PATH`` for a root that is the package itself, among
    :func:`package_search_roots` and then the folders above the URDF named ``PACKAGE``.

    Raises ValueError naming the file name and every place looked in when it is not a file.
    """
    base = Path(urdf_dir)
    if filename.startswith("package://"):
        package, _, relative = filename[len("package://"):].partition("/")
        candidates = []
        for root in package_search_roots():
            candidates += [root / package / relative] + ([root / relative] if root.name == package else [])
        candidates += [folder / relative for folder in [base, *base.parents] if folder.name == package]
        for candidate in candidates:
            if candidate.is_file():
                return candidate.resolve()
        looked = ", ".join(str(c) for c in candidates) or "nowhere"
        raise ValueError(
            f"the URDF in {base} names the mesh {filename!r}, whose package {package!r} was not "
            f"found (looked in: {looked}); add the folder holding {package!r} to ROS_PACKAGE_PATH")
    path = Path(filename[len("file://"):]) if filename.startswith("file://") else Path(filename)
    path = path if path.is_absolute() else base / path
    if not path.is_file():
        raise ValueError(f"the URDF in {base} names the mesh {filename!r}, which is not a file "
                         f"(looked for {path})")
    return path.resolve()
