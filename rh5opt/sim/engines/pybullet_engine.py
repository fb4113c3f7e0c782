"""PyBullet adapter (the thesis's simulator): the URDF, a ground plane, torque control.

Model:

- ``loadURDF`` with the URDF's inertias (``URDF_USE_INERTIA_FROM_FILE``; PyBullet would
  otherwise recompute them from the collision shapes) and without visual shapes (nothing
  is rendered). PyBullet gives links without ``<inertial>`` a mass of 1 kg (RH5 has 19
  such links, sole spheres and sensor frames: +19 kg); they get mass 0 here, as in
  Pinocchio, so the whole robot weighs what the plan's model weighs. No inertia is changed
  otherwise; the joint-space inertia equals Pinocchio's (``tests/test_sim_engines.py``).
- The plan's position limits (``changeDynamics`` joint limits), no joint damping, and no
  linear/angular velocity damping of the links (PyBullet's default 0.04 s⁻¹ is a numerical
  drag the plan does not have). The default velocity motors are switched off; joints are
  torque-controlled.
- Contact parameters are PyBullet's defaults, as in the thesis (rigid contacts solved by
  sequential impulses, 50 solver iterations, contact ERP 0.2 with split impulse, no
  restitution, no rolling or spinning friction), with the 1 ms step and the case's μ:
  ``lateralFriction`` μ on the robot's links and 1 on the ground, since Bullet multiplies
  the two. No self-collision (PyBullet's default for a URDF).

Control: the joint PD torque of :mod:`rh5opt.sim.controller` is evaluated explicitly and
applied for one ``stepSimulation``; then, because Bullet has no implicit actuator damping,
the velocities are updated with :func:`~rh5opt.sim.controller.implicit_damping_update` (the
update MuJoCo's ``implicitfast`` makes) and the positions moved accordingly
(``q⁺ = q_Bullet ⊕ dt·(v⁺ − v_Bullet)``, Bullet's step being semi-implicit Euler).
"""

from __future__ import annotations

import contextlib
import tempfile
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np
import pinocchio as pin
import pybullet

from rh5opt.sim.controller import Gains, implicit_damping_update, pd_torque
from rh5opt.sim.engines.base import ContactSet, Engine, cross3, quaternion_matrix, quiet_native_output
from rh5opt.sim.model import SimModel, surface_box, urdf_links_without_inertia


def _quaternion_of(rotation: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w), w ≥ 0, of a rotation matrix."""
    quat = pin.Quaternion(rotation).normalized().coeffs()
    return -quat if quat[3] < 0 else quat


class PybulletEngine(Engine):
    """PyBullet running the whole robot (see the module docstring)."""

    name = "pybullet"

    def __init__(self, model: SimModel, gains: Gains, dt: float, options: dict | None = None) -> None:
        super().__init__(model, gains, dt)
        if options:
            raise ValueError(f"the PyBullet adapter takes no engine settings (it uses PyBullet's "
                             f"defaults, as the thesis did), got {sorted(options)}")
        rotors = [name for name, a in zip(model.joint_names, model.joint_armature, strict=True) if a != 0]
        if rotors:
            raise ValueError(
                f"robot {model.robot.name!r} has rotor inertia (armature) on {len(rotors)} joints "
                f"({', '.join(rotors[:4])}{', ...' if len(rotors) > 4 else ''}), which PyBullet cannot "
                f"model: the simulated robot would not be the planned one; use engine 'mujoco'")
        self._pin = model.model
        self._pin_data = self._pin.createData()
        with quiet_native_output():
            self.client = pybullet.connect(pybullet.DIRECT)
            try:
                self._build()
            except pybullet.error as err:
                pybullet.disconnect(physicsClientId=self.client)
                raise ValueError(f"PyBullet cannot load the URDF {model.urdf_path}: {err}") from err

    def _build(self) -> None:
        model, c = self.model, self.client
        pybullet.setGravity(0.0, 0.0, -model.gravity, physicsClientId=c)
        pybullet.setPhysicsEngineParameter(fixedTimeStep=self.dt, physicsClientId=c)
        plane = pybullet.createCollisionShape(pybullet.GEOM_PLANE, physicsClientId=c)
        self.ground = pybullet.createMultiBody(0.0, plane, physicsClientId=c)
        pybullet.changeDynamics(self.ground, -1, lateralFriction=1.0, physicsClientId=c)
        #: the world's bodies: the ground and a box per declared surface of the plan
        self._world = [self.ground]
        for surface in model.surfaces:
            center, half, rotation = surface_box(surface)
            box = pybullet.createCollisionShape(pybullet.GEOM_BOX, halfExtents=half.tolist(),
                                                physicsClientId=c)
            body = pybullet.createMultiBody(0.0, box, basePosition=center.tolist(),
                                            baseOrientation=pin.Quaternion(rotation).coeffs().tolist(),
                                            physicsClientId=c)
            pybullet.changeDynamics(body, -1, lateralFriction=1.0, physicsClientId=c)
            self._world.append(body)
        flags = pybullet.URDF_USE_INERTIA_FROM_FILE | pybullet.URDF_IGNORE_VISUAL_SHAPES
        resolved = model.engine_urdf()  # None: the URDF as it is
        if resolved is None:
            self.robot = pybullet.loadURDF(str(model.urdf_path), flags=flags, physicsClientId=c)
        else:  # PyBullet reads files only: the resolved text in a file of its own, then gone
            with tempfile.TemporaryDirectory(prefix="rh5opt-urdf-") as folder:
                urdf = Path(folder) / model.urdf_path.name
                urdf.write_text(resolved, encoding="utf-8")
                self.robot = pybullet.loadURDF(str(urdf), flags=flags, physicsClientId=c)
        massless = urdf_links_without_inertia(model.urdf_path)
        self._link_name = {-1: model.root_link}
        joint_index = {}
        for j in range(pybullet.getNumJoints(self.robot, physicsClientId=c)):
            info = pybullet.getJointInfo(self.robot, j, physicsClientId=c)
            joint_index[info[1].decode()] = j
            link = info[12].decode()
            self._link_name[j] = link
            if link in massless:
                pybullet.changeDynamics(self.robot, j, mass=0.0, localInertiaDiagonal=[0.0, 0.0, 0.0],
                                        physicsClientId=c)
        for link in self._link_name:
            pybullet.changeDynamics(self.robot, link, lateralFriction=model.mu, restitution=0.0,
                                    linearDamping=0.0, angularDamping=0.0, jointDamping=0.0,
                                    physicsClientId=c)
        missing = [n for n in model.joint_names if n not in joint_index]
        if missing:
            raise ValueError(f"PyBullet's model of {model.urdf_path} lacks joints {missing}")
        self._joints = [joint_index[n] for n in model.joint_names]
        lower, upper = model.lower_position_limit, model.upper_position_limit
        for i, j in enumerate(self._joints):
            pybullet.changeDynamics(self.robot, j, jointLowerLimit=float(lower[i]),
                                    jointUpperLimit=float(upper[i]), physicsClientId=c)
        pybullet.setJointMotorControlArray(self.robot, self._joints, pybullet.VELOCITY_CONTROL,
                                           forces=[0.0] * len(self._joints), physicsClientId=c)
        dynamics = pybullet.getDynamicsInfo(self.robot, -1, physicsClientId=c)
        # PyBullet reports the base by its CoM frame: its placement in the base link frame.
        # (pybullet.multiplyTransforms computes in single precision; these are doubles.)
        self._com_offset = np.asarray(dynamics[3], dtype=float)
        self._com_rotation = quaternion_matrix(np.asarray(dynamics[4], dtype=float))
        self._state: tuple[np.ndarray, np.ndarray] | None = None

    @property
    def version(self) -> str:
        try:
            return version("pybullet")
        except PackageNotFoundError:
            return str(pybullet.getAPIVersion())

    def settings(self) -> dict[str, Any]:
        params = pybullet.getPhysicsEngineParameters(physicsClientId=self.client)
        return {"timestep_s": self.dt, "ground": "plane z = 0", "friction": self.model.mu,
                "contact_model": "PyBullet defaults (rigid, sequential impulse)",
                "solver_iterations": int(params.get("numSolverIterations", 50)),
                "restitution": 0.0, "rolling_friction": 0.0, "spinning_friction": 0.0,
                "self_collision": False, "link_damping": 0.0,
                "implicit_actuator_damping": "post-step velocity update (as MuJoCo implicitfast)"}

    # ------------------------------------------------------------------ state
    def reset(self, q: np.ndarray, v: np.ndarray) -> None:
        c = self.client
        rotation = quaternion_matrix(q[3:7])
        position = q[:3] + rotation @ self._com_offset
        orientation = _quaternion_of(rotation @ self._com_rotation)
        pybullet.resetBasePositionAndOrientation(self.robot, position.tolist(), orientation.tolist(),
                                                 physicsClientId=c)
        omega = rotation @ v[3:6]
        com_velocity = rotation @ v[:3] + cross3(omega, position - q[:3])
        pybullet.resetBaseVelocity(self.robot, com_velocity, omega, physicsClientId=c)
        pybullet.resetJointStatesMultiDof(self.robot, self._joints, [[x] for x in q[7:]],
                                          [[x] for x in v[6:]], physicsClientId=c)
        self._state = None

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        if self._state is None:
            self._state = self._read_state()
        return self._state[0].copy(), self._state[1].copy()

    def _read_state(self) -> tuple[np.ndarray, np.ndarray]:
        c = self.client
        com, orientation = pybullet.getBasePositionAndOrientation(self.robot, physicsClientId=c)
        linear, angular = pybullet.getBaseVelocity(self.robot, physicsClientId=c)
        joints = pybullet.getJointStates(self.robot, self._joints, physicsClientId=c)
        orientation = np.asarray(orientation, dtype=float)
        rotation = quaternion_matrix(orientation / np.linalg.norm(orientation)) @ self._com_rotation.T
        quat = _quaternion_of(rotation)
        com = np.asarray(com, dtype=float)
        origin = com - rotation @ self._com_offset
        velocity = np.asarray(linear) - cross3(angular, com - origin)
        q = np.concatenate([origin, quat, [s[0] for s in joints]])
        v = np.concatenate([rotation.T @ velocity, rotation.T @ np.asarray(angular), [s[1] for s in joints]])
        return q, v

    # ------------------------------------------------------------------ stepping
    def step(self, q_ref, v_ref, feedforward, push) -> tuple[np.ndarray, np.ndarray]:
        c = self.client
        q, v = self.state()
        torque, saturated = pd_torque(self.gains, self.effort, q[7:], v[6:], q_ref, v_ref, feedforward)
        pybullet.setJointMotorControlArray(self.robot, self._joints, pybullet.TORQUE_CONTROL,
                                           forces=torque.tolist(), physicsClientId=c)
        if np.any(push):
            pybullet.applyExternalForce(self.robot, -1, push.tolist(), q[:3].tolist(),
                                        pybullet.WORLD_FRAME, physicsClientId=c)
        pybullet.stepSimulation(physicsClientId=c)
        q_explicit, v_explicit = self._read_state()
        damping = np.where(saturated, 0.0, self.gains.kd)
        v_next = implicit_damping_update(self._pin, self._pin_data, q, v, v_explicit, damping, self.dt)
        q_next = pin.integrate(self._pin, q_explicit, self.dt * (v_next - v_explicit))
        self.reset(q_next, v_next)
        return torque, saturated

    def contacts(self) -> ContactSet:
        raw = [point for body in self._world
               for point in pybullet.getContactPoints(self.robot, body, physicsClientId=self.client)]
        # Bullet keeps points within its contact threshold that neither touch nor push.
        raw = [c for c in raw if c[9] > 0.0 or c[8] <= 0.0]
        if not raw:
            return ContactSet.empty()
        normal = np.array([c[7] for c in raw])  # on the ground, pointing toward the robot
        forces = (np.array([c[9] for c in raw])[:, None] * normal
                  + np.array([c[10] for c in raw])[:, None] * np.array([c[11] for c in raw])
                  + np.array([c[12] for c in raw])[:, None] * np.array([c[13] for c in raw]))
        return ContactSet(tuple(self._link_name[c[3]] for c in raw), np.array([c[6] for c in raw]), forces)

    def close(self) -> None:
        if getattr(self, "client", None) is not None:
            with contextlib.suppress(pybullet.error):
                pybullet.disconnect(physicsClientId=self.client)
            self.client = None
