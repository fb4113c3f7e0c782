"""What a simulator is told about the robot and its world, independent of the engine.

The simulated robot is the **whole** robot of the plan's URDF: every joint is driven (the
joints the plan's variant locked are held at their locked posture by the same controller,
as on the real robot). Its limits are those the plan used (``limits.csv`` of a bundled
robot overrides the URDF's), its soles and foot size those of the plan; the world is a flat
ground plane at z = 0 with the case's friction coefficient and gravity 9.81 m/s².

Each engine adapter builds its own model from ``urdf_path`` (MuJoCo and PyBullet both read
the URDF; its collision geometry is the contact model) and is checked against
:attr:`SimModel.robot`'s Pinocchio model, the model the plan's dynamics came from
(``tests/test_sim_engines.py``: total mass, joint-space inertia and gravity torques).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin

#: Gravity of the simulated world, m/s² (along −z).
GRAVITY = 9.81


@dataclass(frozen=True, eq=False)
class SimModel:
    """The robot and world of a simulation (see the module docstring).

    Attributes:
        robot: the whole robot (``rh5opt.robot.Robot``, nothing locked): its Pinocchio
            model orders the joints, and gives the limits of every joint.
        planned: the robot the plan was computed for (its variant).
        mu: Coulomb friction coefficient between the robot and the ground.
        gravity: magnitude of gravity, m/s².
        foot_links: per sole, the URDF links rigidly attached to it (moving with the
            sole's parent joint): contacts of these links are foot contacts.
    """

    robot: Any
    planned: Any
    mu: float
    gravity: float
    foot_links: tuple[frozenset[str], ...]
    #: the plan's declared surfaces (:class:`rh5opt.phases.Surface`) besides the floor: the
    #: engine adds each one with an ``extent`` to its world as a box (:func:`surface_box`)
    surfaces: tuple = ()

    @property
    def urdf_path(self) -> Path:
        return Path(self.robot.urdf_path)

    @property
    def model(self) -> pin.Model:
        return self.robot.model

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Every driven joint, in the order of the Pinocchio model."""
        return tuple(self.robot.actuated_joints)

    @property
    def n_joints(self) -> int:
        return len(self.joint_names)

    @property
    def soles(self) -> tuple[str, ...]:
        """The frames of the robot's contacts (a biped's two soles, a quadruped's four feet),
        in the order of the plan's contact columns."""
        return tuple(self.robot.contact_frame_names)

    @property
    def foot_size(self) -> tuple[float, float] | None:
        """The soles' rectangle (length, width), m; None for point contacts (no CoP)."""
        return None if self.robot.foot_size is None else tuple(self.robot.foot_size)

    @property
    def locked_posture(self) -> Mapping[str, float]:
        """Joints the plan's variant locked -> the value they are held at."""
        return self.planned.locked_posture

    @property
    def planned_joints(self) -> tuple[str, ...]:
        return tuple(self.planned.actuated_joints)

    # The limits of the driven joints (the robot's without its free flyer: 6 velocity and
    # effort entries, 7 configuration entries), copies.
    effort_limit = property(lambda self: np.array(self.robot.effort_limit[6:]),
                            doc="Effort limit per driven joint (N·m or N).")
    velocity_limit = property(lambda self: np.array(self.robot.velocity_limit[6:]),
                              doc="Velocity limit per driven joint (rad/s or m/s).")
    lower_position_limit = property(lambda self: np.array(self.robot.lower_position_limit[7:]),
                                    doc="Lower position limit per driven joint (rad or m).")
    upper_position_limit = property(lambda self: np.array(self.robot.upper_position_limit[7:]),
                                    doc="Upper position limit per driven joint (rad or m).")

    joint_armature = property(lambda self: np.array(self.robot.model.armature[6:]),
                              doc="Rotor inertia per driven joint (kg·m² or kg; Pinocchio's armature).")

    def engine_urdf(self) -> str | None:
        """The URDF text the engines read, or None when ``urdf_path`` serves as it is.

        Three things make a rewritten text necessary (the first two are true of
        example-robot-data's robots, the third of ANYmal's): meshes named by ``package://`` or ``file://`` URIs, which neither engine
        resolves (they become absolute paths, :func:`rh5opt.robots_registry.resolve_mesh_filename`),
        and links the robot's model leaves out — ``talos_legs`` is TALOS' URDF with the
        torso, arms and head cut off the tree, their masses too — which are cut from the
        URDF the same way, with the joints leading to them, so that the simulated robot is
        the planned one; and inertia tensors MuJoCo cannot read (singular: ANYmal's
        massless ``base`` link writes 1e-6 in all six entries), which lose their products of
        inertia (:func:`_make_inertia_definite`). A kept link hanging on a joint the model
        lacks (a joint locked into a rigid body) is a ValueError: the engines would let it
        swing."""
        return engine_urdf_text(self.urdf_path, self.model)

    @property
    def root_link(self) -> str:
        """The URDF link the free-flyer base moves."""
        return self.model.frames[_body_frames_of_joint(self.model, 1)[0]].name


def _body_frames_of_joint(model: pin.Model, joint: int) -> list[int]:
    return [i for i, f in enumerate(model.frames) if f.type == pin.FrameType.BODY and f.parentJoint == joint]


def whole_robot_spec(robot_spec: Mapping[str, Any]) -> dict[str, Any]:
    """The ``load_robot`` keyword arguments of the plan's robot with nothing locked."""
    spec = {k: (tuple(v) if isinstance(v, list) else v) for k, v in dict(robot_spec).items()}
    spec.pop("locked", None)
    spec.pop("variant", None)
    return spec


def surface_box(surface, slab: float = 0.05) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The box standing for a declared surface in a simulated world: ``(center, half_sizes,
    rotation)``, world axes, its top face the surface's rectangle (``extent`` about
    ``center``, in the surface's frame ``S``). A horizontal surface above the floor is a
    block standing on the floor (a platform, a step of stairs, a table top: thickness its
    height); any other a slab ``slab`` m thick behind the plane (a wall, a ramp)."""
    S = surface.rotation
    lx, ly = surface.extent
    horizontal = np.array_equal(S, np.eye(3)) and surface.height > 0
    thickness = surface.height if horizontal else float(slab)
    center = surface.origin - S[:, 2] * (0.5 * thickness)
    return center, np.array([0.5 * lx, 0.5 * ly, 0.5 * thickness]), S


def build_sim_model(robot_spec: Mapping[str, Any], mu: float, *, gravity: float = GRAVITY,
                    surfaces: tuple = ()) -> SimModel:
    """The :class:`SimModel` of a plan's ``robot_spec`` (``Solution.robot_spec``);
    ``surfaces`` the plan's declared surfaces (boxes in the simulated world)."""
    from rh5opt.robot import load_robot

    if "name" not in robot_spec:
        raise ValueError(f"robot_spec {dict(robot_spec)} has no robot 'name'; cannot rebuild the robot")
    if not (isinstance(mu, (int, float)) and math.isfinite(mu) and mu > 0):
        raise ValueError(f"the friction coefficient must be a positive number, got {mu!r}")
    planned_spec = {k: (tuple(v) if isinstance(v, list) else v) for k, v in dict(robot_spec).items()}
    name = planned_spec.pop("name")
    planned = load_robot(name, **planned_spec)
    whole = whole_robot_spec(robot_spec)
    robot = load_robot(whole.pop("name"), **whole)
    if (robot.soles is None or robot.foot_size is None) and not robot.contact_frames:
        raise ValueError(f"robot {robot.name!r} has no soles and foot size, nor contacts; a "
                         "simulation needs its contacts")
    missing = [j for j in planned.actuated_joints if j not in robot.actuated_joints]
    if missing:
        raise ValueError(f"joints {missing} of the plan's robot are not joints of its URDF")
    for j in range(2, robot.model.njoints):
        if robot.model.nqs[j] != 1:
            raise ValueError(f"joint {robot.model.names[j]!r} has nq={robot.model.nqs[j]}; only 1-dof joints can be simulated")
    efforts = np.asarray(robot.effort_limit[6:])
    bad = [robot.actuated_joints[i] for i in np.flatnonzero(~np.isfinite(efforts) | (efforts <= 0) | (efforts > 1e12))]
    if bad:
        raise ValueError(f"joints {bad} have no finite positive effort limit; the controller saturates at it")
    model = robot.model
    feet = []
    for sole in robot.contact_frame_names:
        parent = int(model.frames[model.getFrameId(sole)].parentJoint)
        feet.append(frozenset(model.frames[i].name for i in _body_frames_of_joint(model, parent)))
    boxes = tuple(s for s in surfaces if s.name != "floor" and s.extent is not None)
    return SimModel(robot=robot, planned=planned, mu=float(mu), gravity=float(gravity),
                    foot_links=tuple(feet), surfaces=boxes)


def solution_surfaces(solution) -> tuple:
    """The declared surfaces a solution was planned on (``info["surfaces"]``), as
    :class:`rh5opt.phases.Surface`; empty for a plan on the floor."""
    from rh5opt.phases import surface_from_record

    records = solution.info.get("surfaces") if isinstance(solution.info, dict) else None
    return tuple(surface_from_record(n, r) for n, r in (records or {}).items() if n != "floor")


def urdf_links_without_inertia(urdf_path: str | Path) -> frozenset[str]:
    """Links of a URDF that have no ``<inertial>`` element (massless in Pinocchio)."""
    import xml.etree.ElementTree as ET

    root = ET.parse(str(urdf_path)).getroot()
    return frozenset(link.get("name", "") for link in root.findall("link") if link.find("inertial") is None)


#: A link's inertia tensor whose smallest eigenvalue is below this fraction of its largest
#: (or not positive) cannot be read by MuJoCo ("inertia must have positive eigenvalues").
INERTIA_CONDITION = 1e-9


def _inertia_tensor(link) -> np.ndarray | None:
    inertial = link.find("inertial")
    element = None if inertial is None else inertial.find("inertia")
    if element is None:
        return None
    g = {k: float(element.get(k, "0")) for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")}
    return np.array([[g["ixx"], g["ixy"], g["ixz"]], [g["ixy"], g["iyy"], g["iyz"]],
                     [g["ixz"], g["iyz"], g["izz"]]])


def _singular_inertia(link) -> bool:
    tensor = _inertia_tensor(link)
    if tensor is None or not np.any(tensor):
        return False
    eig = np.linalg.eigvalsh(tensor)
    return bool(eig[0] <= INERTIA_CONDITION * max(eig[-1], 0.0))


def _make_inertia_definite(link) -> None:
    """Replace a link's singular inertia tensor by its diagonal (ANYmal's massless ``base``
    link states 1e-6 kg·m² in all six entries, a rank-one tensor MuJoCo refuses): the
    change is at most the off-diagonal entries, 1e-6 kg·m² there."""
    element = link.find("inertial").find("inertia")
    for key in ("ixy", "ixz", "iyz"):
        element.set(key, "0")


def engine_urdf_text(urdf_path: str | Path, model: pin.Model) -> str | None:
    """See :meth:`SimModel.engine_urdf`: the URDF at ``urdf_path`` cut to the links that are
    frames of ``model`` and with its mesh URIs resolved, or None if it needs neither."""
    import xml.etree.ElementTree as ET

    from rh5opt.robots_registry import resolve_mesh_filename

    path = Path(urdf_path)
    root = ET.parse(str(path)).getroot()
    uris = any("://" in m.get("filename", "") for m in root.iter("mesh"))
    cut = {link.get("name", "") for link in root.findall("link") if not model.existFrame(link.get("name", ""))}
    singular = [link for link in root.findall("link") if _singular_inertia(link)]
    if not uris and not cut and not singular:
        return None
    for link in singular:
        _make_inertia_definite(link)
    joints = {j.get("name", ""): j for j in root.findall("joint")}
    removed = {name for name, joint in joints.items() if joint.find("child").get("link", "") in cut}
    model_joints = set(model.names)
    for name, joint in joints.items():
        if name not in removed and joint.get("type") not in ("fixed", "floating") and name not in model_joints:
            raise ValueError(
                f"the link {joint.find('child').get('link', '')!r} of {path} hangs on the joint "
                f"{name!r}, which the robot's model does not have (locked into a rigid body?): it "
                f"cannot be simulated from this URDF")
    for element in list(root):  # the cut links, their joints, and what refers to either
        if ((element.tag == "link" and element.get("name", "") in cut)
                or (element.tag == "joint" and element.get("name", "") in removed)
                or (element.tag == "gazebo" and element.get("reference") in cut | removed)
                or (element.tag == "transmission"
                    and {j.get("name") for j in element.iter("joint")} & removed)):
            root.remove(element)
    for mesh in root.iter("mesh"):
        if "://" in mesh.get("filename", ""):
            mesh.set("filename", str(resolve_mesh_filename(mesh.get("filename"), path.parent)))
    return ET.tostring(root, encoding="unicode")
