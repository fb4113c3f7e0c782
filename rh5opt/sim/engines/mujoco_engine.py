"""MuJoCo adapter: the URDF through ``MjSpec``, a free joint, a ground plane, PD actuators.

Model (built from the same URDF the plan's Pinocchio model came from):

- MuJoCo's URDF importer fuses links attached by fixed joints into their parent (as
  Pinocchio does with frames); inertias come from the URDF only (``inertiafromgeom`` off:
  MuJoCo would otherwise give the massless sole-sphere links the mass of water spheres,
  +0.165 kg). The 6e-6 kg ``A?WristPitch_Link`` is fused with its 0.47 kg wrist sensor, so
  no tiny body remains and no inertia is changed: the dynamics equal Pinocchio's
  (``tests/test_sim_engines.py``). No joint damping, stiffness or friction loss; the
  armature is the model's (rotor inertia: 0 on RH5, 0.1 kg·m² on TALOS' joints) plus the
  controller's implicit damping below.
- The root link gets a free joint; joints get the plan's position limits.
- Collision geometry is the URDF's (RH5: four 0.017 m spheres per sole at the corners of
  its 0.20 m × 0.08 m support rectangle, boxes on the shanks, thighs, pelvis, torso, arms).
  Robot geoms collide with the ground only (``contype`` 1, ``conaffinity`` 0; the ground
  the reverse): the links' boxes overlap each other at the joints and the plan has no
  self-collision either. The plan's declared surfaces with an extent (a platform, a wall:
  ``SimModel.surfaces``) are boxes of the world like the ground (:func:`surface_box`), with
  its friction and contact softness; contacts with them are contacts with the world.
- Every joint has an affine actuator ``force = ctrl − kp·q − kd·q̇`` clamped to ±effort,
  with ``ctrl = kp·q̄ + kd·v̄ + τff``: the PD of :mod:`rh5opt.sim.controller`. Its damping is
  integrated by backward Euler: the semi-implicit Euler integrator with ``dt·kd`` as the
  joint's armature during each step in which the actuator is not clamped (see
  :mod:`rh5opt.sim.controller`; ``integrator="implicitfast"`` selects MuJoCo's own implicit
  actuator damping instead, with armature 0).

Contact parameters (:class:`MujocoSettings`), chosen once on the standing test (PD+FF,
2 s) and kept for every motion. ``solref`` time constant 5 ms (five steps) with
``dampratio`` 1 (critical): standing stays within 0.10 mm. The choice is not critical
from 2 to 10 ms (0.02–0.35 mm standing; W2 stays up under ``pd`` with base x errors of
−39, −31, −56 mm at 2, 5, 10 ms); MuJoCo's default 20 ms is spongy (0.84 mm standing, W2
−96 mm). ``solimp`` MuJoCo's default (0.9, 0.95, 0.001): the contact stiffens over the
first millimetre of penetration, ten times what a standing RH5 sinks. Elliptic friction
cones, as Coulomb's law has it (pyramidal ones stand as well, 0.05 mm, and give W2 −17 mm).
Friction is sliding only (``condim`` 3: the sole spheres are points), the case's μ on both
geoms (MuJoCo takes the larger of the two); ``impratio`` 1.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from importlib.metadata import PackageNotFoundError, version
from typing import Any

import mujoco
import numpy as np

from rh5opt.sim.controller import Gains, pd_torque
from rh5opt.sim.engines.base import ContactSet, Engine, cross3, quaternion_matrix
from rh5opt.sim.model import SimModel, surface_box


@dataclass(frozen=True)
class MujocoSettings:
    """MuJoCo's integration and contact settings (see the module docstring)."""

    integrator: str = "euler"
    cone: str = "elliptic"
    solref_timeconst_s: float = 0.005
    solref_dampratio: float = 1.0
    solimp: tuple[float, float, float, float, float] = (0.9, 0.95, 0.001, 0.5, 2.0)
    condim: int = 3
    impratio: float = 1.0

    @classmethod
    def from_options(cls, options: dict | None) -> MujocoSettings:
        """Settings with the fields of ``options`` replaced; unknown names are errors."""
        from dataclasses import fields

        from rh5opt.util.errors import unknown_name_error

        valid = [f.name for f in fields(cls)]
        for key in options or {}:
            if key not in valid:
                raise unknown_name_error("MuJoCo setting", key, valid)
        settings = cls(**(options or {}))
        if settings.integrator not in _INTEGRATORS:
            raise unknown_name_error("MuJoCo integrator", settings.integrator, list(_INTEGRATORS))
        if settings.cone not in _CONES:
            raise unknown_name_error("MuJoCo friction cone", settings.cone, list(_CONES))
        return settings


_INTEGRATORS = {"euler": mujoco.mjtIntegrator.mjINT_EULER, "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
                "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT}
_CONES = {"elliptic": mujoco.mjtCone.mjCONE_ELLIPTIC, "pyramidal": mujoco.mjtCone.mjCONE_PYRAMIDAL}


def build_spec(model: SimModel, gains: Gains, dt: float, settings: MujocoSettings) -> mujoco.MjSpec:
    """The MuJoCo model specification of ``model`` (see the module docstring)."""
    resolved = model.engine_urdf()  # None: the URDF as it is
    try:
        spec = (mujoco.MjSpec.from_file(str(model.urdf_path)) if resolved is None
                else mujoco.MjSpec.from_string(resolved))
    except Exception as err:  # MuJoCo raises plain ValueError/RuntimeError with its parser's text
        raise ValueError(f"MuJoCo cannot read the URDF {model.urdf_path}: {err}") from err
    spec.compiler.inertiafromgeom = mujoco.mjtInertiaFromGeom.mjINERTIAFROMGEOM_FALSE
    spec.option.timestep = dt
    spec.option.gravity = [0.0, 0.0, -model.gravity]
    spec.option.integrator = _INTEGRATORS[settings.integrator]
    spec.option.cone = _CONES[settings.cone]
    spec.option.impratio = settings.impratio
    root = spec.body(model.root_link)
    if root is None:
        raise ValueError(f"MuJoCo's model of {model.urdf_path} has no body {model.root_link!r}")
    root.add_freejoint()
    solref = [settings.solref_timeconst_s, settings.solref_dampratio]
    for geom in spec.geoms:
        geom.contype, geom.conaffinity, geom.condim = 1, 0, settings.condim
        geom.friction = [model.mu, 0.0, 0.0]
        geom.solref, geom.solimp = solref, list(settings.solimp)
    spec.worldbody.add_geom(name="ground", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0.0, 0.0, 1.0],
                            contype=0, conaffinity=1, condim=settings.condim,
                            friction=[model.mu, 0.0, 0.0], solref=solref, solimp=list(settings.solimp))
    for i, surface in enumerate(model.surfaces):   # the plan's platforms, walls, tables
        center, half, rotation = surface_box(surface)
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, np.ascontiguousarray(rotation).ravel())
        spec.worldbody.add_geom(name=f"surface_{surface.name}", type=mujoco.mjtGeom.mjGEOM_BOX,
                                size=half.tolist(), pos=center.tolist(), quat=quat.tolist(),
                                contype=0, conaffinity=1, condim=settings.condim,
                                friction=[model.mu, 0.0, 0.0], solref=solref,
                                solimp=list(settings.solimp))
    lower, upper = model.lower_position_limit, model.upper_position_limit
    for i, name in enumerate(model.joint_names):
        joint = spec.joint(name)
        if joint is None:
            raise ValueError(f"MuJoCo's model of {model.urdf_path} has no joint {name!r}")
        joint.range = [lower[i], upper[i]]
        joint.limited = mujoco.mjtLimited.mjLIMITED_TRUE
        joint.damping, joint.stiffness = np.zeros(3), np.zeros(3)
        joint.armature, joint.frictionloss = model.joint_armature[i], 0.0
        actuator = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        actuator.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        actuator.gainprm[0] = 1.0
        actuator.biastype = mujoco.mjtBias.mjBIAS_AFFINE
        actuator.biasprm[:3] = [0.0, -gains.kp[i], -gains.kd[i]]
        actuator.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        actuator.forcerange = [-model.effort_limit[i], model.effort_limit[i]]
    return spec


class MujocoEngine(Engine):
    """MuJoCo running the whole robot (see the module docstring)."""

    name = "mujoco"

    def __init__(self, model: SimModel, gains: Gains, dt: float, options: dict | None = None) -> None:
        super().__init__(model, gains, dt)
        self._settings = settings = MujocoSettings.from_options(options)
        self.spec = build_spec(model, gains, dt, settings)
        try:
            self.mj_model = self.spec.compile()
        except Exception as err:
            raise ValueError(f"MuJoCo cannot build a model from {model.urdf_path}: {err}") from err
        self.mj_data = mujoco.MjData(self.mj_model)
        m = self.mj_model
        joints = [m.joint(name).id for name in model.joint_names]
        self._qpos = np.array([m.jnt_qposadr[j] for j in joints])
        self._qvel = np.array([m.jnt_dofadr[j] for j in joints])
        self._act = np.array([m.actuator(name).id for name in model.joint_names])
        self._root = m.body(model.root_link).id
        free = int(m.body_jntadr[self._root])
        self._base_q, self._base_v = int(m.jnt_qposadr[free]), int(m.jnt_dofadr[free])
        self._ground = m.geom("ground").id
        #: the world's geoms: the ground and the plan's surfaces (contacts with any are
        #: contacts with the world)
        self._world = np.array([self._ground] + [m.geom(f"surface_{s.name}").id
                                                 for s in model.surfaces])
        self._link_of_geom = [m.body(int(m.geom_bodyid[g])).name for g in range(m.ngeom)]
        self._force6 = np.zeros(6)
        self._armature = model.joint_armature
        self._implicit_damping = dt * gains.kd

    @property
    def version(self) -> str:
        try:
            return version("mujoco")
        except PackageNotFoundError:
            return str(mujoco.__version__)

    def settings(self) -> dict[str, Any]:
        out = asdict(self._settings)
        out.update({"timestep_s": self.dt, "ground": "plane z = 0", "friction": self.model.mu,
                    "surfaces": [{"name": sf.name, "box_center": c.tolist(), "box_half_sizes": h.tolist()}
                                 for sf in self.model.surfaces
                                 for c, h, _ in [surface_box(sf)]],
                    "self_collision": False, "joint_damping": 0.0,
                    "implicit_actuator_damping": ("dt*kd as armature of each unclamped joint (backward Euler)"
                                                  if self._settings.integrator == "euler"
                                                  else "MuJoCo implicitfast (the model's armature)")})
        return out

    def reset(self, q: np.ndarray, v: np.ndarray) -> None:
        d = self.mj_data
        mujoco.mj_resetData(self.mj_model, d)
        b, c = self._base_q, self._base_v
        d.qpos[b : b + 3] = q[:3]
        d.qpos[b + 3 : b + 7] = [q[6], q[3], q[4], q[5]]
        d.qpos[self._qpos] = q[7:]
        d.qvel[c : c + 3] = quaternion_matrix(q[3:7]) @ v[:3]
        d.qvel[c + 3 : c + 6] = v[3:6]
        d.qvel[self._qvel] = v[6:]
        mujoco.mj_forward(self.mj_model, d)

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        d = self.mj_data
        b, c = self._base_q, self._base_v
        wxyz = d.qpos[b + 3 : b + 7] / np.linalg.norm(d.qpos[b + 3 : b + 7])
        xyzw = np.array([wxyz[1], wxyz[2], wxyz[3], wxyz[0]])
        q = np.concatenate([d.qpos[b : b + 3], xyzw, d.qpos[self._qpos]])
        rotation = quaternion_matrix(xyzw)
        v = np.concatenate([rotation.T @ d.qvel[c : c + 3], d.qvel[c + 3 : c + 6], d.qvel[self._qvel]])
        return q, v

    def step(self, q_ref, v_ref, feedforward, push) -> tuple[np.ndarray, np.ndarray]:
        d = self.mj_data
        if self._settings.integrator == "euler":
            # Backward Euler on the damping: dt·kd on the diagonal of M while the actuator is
            # not clamped (the actuator computes the same torque from the same state).
            _, clamped = pd_torque(self.gains, self.effort, d.qpos[self._qpos], d.qvel[self._qvel],
                                   q_ref, v_ref, feedforward)
            self.mj_model.dof_armature[self._qvel] = self._armature + np.where(clamped, 0.0, self._implicit_damping)
        d.ctrl[self._act] = self.gains.kp * q_ref + self.gains.kd * v_ref + feedforward
        if np.any(push):
            offset = d.xpos[self._root] - d.xipos[self._root]  # xfrc_applied acts at the body's CoM
            d.xfrc_applied[self._root, :3] = push
            d.xfrc_applied[self._root, 3:] = cross3(offset, push)
        else:
            d.xfrc_applied[self._root] = 0.0
        mujoco.mj_step(self.mj_model, d)
        applied = np.array(d.actuator_force[self._act])
        return applied, np.abs(applied) >= self.effort * (1.0 - 1e-12)

    def contacts(self) -> ContactSet:
        m, d = self.mj_model, self.mj_data
        if d.ncon == 0:
            return ContactSet.empty()
        contact = d.contact
        geom1, geom2 = np.asarray(contact.geom1), np.asarray(contact.geom2)
        world1, world2 = np.isin(geom1, self._world), np.isin(geom2, self._world)
        keep = np.flatnonzero((np.asarray(contact.dist) <= 0.0) & (world1 | world2))
        frames = np.asarray(contact.frame)[keep].reshape(-1, 3, 3)
        if self.mj_model.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC:
            # An elliptic cone's rows are the force itself in the contact frame (normal first).
            rows = np.asarray(contact.efc_address)[keep][:, None] + np.arange(3)
            local = np.asarray(d.efc_force)[rows]
        else:
            local = np.zeros((keep.size, 3))
            for n, i in enumerate(keep):
                mujoco.mj_contactForce(m, d, int(i), self._force6)
                local[n] = self._force6[:3]
        forces = np.einsum("ni,nij->nj", local, frames)  # frame rows: normal, tangents
        robot_geom = np.where(world1[keep], geom2[keep], geom1[keep])
        forces *= np.where(world1[keep], 1.0, -1.0)[:, None]  # normal: geom1 -> geom2
        links = tuple(self._link_of_geom[g] for g in robot_geom)
        return ContactSet(links, np.array(np.asarray(contact.pos)[keep]), forces)
