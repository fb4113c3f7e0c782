"""The W2 / J2 knot types built twice: in rh5opt and in Crocoddyl 3.2, from one spec.

Used by the parity tests and by ``rh5opt bench nodes``-style comparisons. The spec is that of
``shared/specs/thesis-cases.md``; each builder returns ``(rh5opt KnotModel, param overrides,
crocoddyl action model)``.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from rh5opt.peers.crocoddyl import action_model

from rh5opt.knots import (Contact, ContactDynamics, ControlResidual, CoPResidual, Cost,
                          FramePlacementResidual, FrameTranslationResidual, FrictionConeResidual,
                          ImpulseDynamics, KnotModel, Quadratic, QuadraticBarrier, StateResidual,
                          WeightedQuadratic, WrenchConeResidual)

MU = 0.7


def state_weights(nv: int, torso: float) -> np.ndarray:
    return np.array([0, 0, 0, 10, 10, 10] + [torso] * 3 + [0.01] * (nv - 9) + [10] * nv) ** 2


def limit_bounds(model: pin.Model):
    nv = model.nv
    lb = np.concatenate([np.full(6, -np.inf), model.lowerPositionLimit[7:],
                         np.full(6, -np.inf), -model.velocityLimit[6:]])
    ub = np.concatenate([np.full(6, np.inf), model.upperPositionLimit[7:],
                         np.full(6, np.inf), model.velocityLimit[6:]])
    return lb, ub


def _swing_target(robot, frame: str) -> pin.SE3:
    data = robot.model.createData()
    pin.framesForwardKinematics(robot.model, data, robot.q0)
    M = data.oMf[robot.model.getFrameId(frame)].copy()
    M.translation = M.translation + np.array([0.2, 0.0, 0.05])
    M.rotation = np.eye(3)
    return M


def rh5opt_knot(robot, kind: str, torso: float = 10.0, gains=(0.0, 40.0), cop_weight=1e2,
                dt=0.03, with_limits=True) -> KnotModel:
    """One of: double, single_left (right foot swings), flight, impulse_right,
    impulse_both, terminal."""
    m, nv = robot.model, robot.model.nv
    lf, rf = robot.soles
    feet = {"lf": lf, "rf": rf}
    active = {"double": ["lf", "rf"], "single_left": ["lf"], "flight": [], "terminal": ["lf", "rf"],
              "impulse_right": ["rf"], "impulse_both": ["lf", "rf"]}[kind]
    contacts = [Contact(n, feet[n], 6, "local_world_aligned", gains) for n in active]
    xn = np.concatenate([pin.neutral(m), np.zeros(nv)])
    costs: list[Cost] = []
    if kind.startswith("impulse"):
        w = np.array([1.0] * 6 + [0.1] * (nv - 6) + [10.0] * nv) ** 2
        costs.append(Cost("state", StateResidual(robot.x0), WeightedQuadratic(w), 10.0))
        for n in active:
            M = _swing_target(robot, feet[n])
            costs.append(Cost(n + "_land", FrameTranslationResidual(feet[n], M.translation),
                              Quadratic(), 1e8))
            if kind == "impulse_both":
                fr = FrictionConeResidual(n, MU, 4, False)
                costs.append(Cost(n + "_friction", fr, QuadraticBarrier(fr.lb, fr.ub), 1e2))
                cp = CoPResidual(n, robot.foot_size)
                costs.append(Cost(n + "_cop", cp, QuadraticBarrier(cp.lb, cp.ub), 1e3))
        return KnotModel(m, ImpulseDynamics(contacts), costs, kind="impulse")
    costs.append(Cost("state", StateResidual(robot.x0), WeightedQuadratic(state_weights(nv, torso)), 10.0))
    costs.append(Cost("ctrl", ControlResidual(), Quadratic(), 0.1))
    if with_limits:
        lb, ub = limit_bounds(m)
        costs.append(Cost("limits", StateResidual(xn), QuadraticBarrier(lb, ub), 1e3))
    for n in active:
        fr = FrictionConeResidual(n, MU, 4, False)
        costs.append(Cost(n + "_friction", fr, QuadraticBarrier(fr.lb, fr.ub), 1e2))
        cp = CoPResidual(n, robot.foot_size)
        costs.append(Cost(n + "_cop", cp, QuadraticBarrier(cp.lb, cp.ub), cop_weight))
    swing = {"single_left": ["rf"], "flight": ["lf", "rf"]}.get(kind, [])
    for n in swing:
        costs.append(Cost(n + "_track", FramePlacementResidual(feet[n], _swing_target(robot, feet[n])),
                          Quadratic(), 1e6))
    return KnotModel(m, ContactDynamics(contacts, nv - 6), costs, dt=dt,
                     kind="terminal" if kind == "terminal" else "running")


def crocoddyl_knot(robot, knot: KnotModel):
    """The same knot in Crocoddyl 3.2 (costs named alike)."""
    return action_model(knot)


def surface_rotation(roll_deg: float = 20.0, pitch_deg: float = 10.0) -> np.ndarray:
    """An inclined contact surface: ``roll_deg`` about x, then ``pitch_deg`` about the new y."""
    return pin.utils.rotate("x", np.deg2rad(roll_deg)) @ pin.utils.rotate("y", np.deg2rad(pitch_deg))


def baumgarte_references(robot, contacts: list[Contact]) -> dict[str, np.ndarray]:
    """``<contact>_ref`` parameters a little away from the soles at ``q0`` (1 cm, 0.05 rad),
    so that the Kp terms of the drift do not vanish."""
    m = robot.model
    data = m.createData()
    pin.framesForwardKinematics(m, data, robot.q0)
    params: dict[str, np.ndarray] = {}
    for c in contacts:
        M = data.oMf[m.getFrameId(c.frame)].copy()
        M.translation = M.translation + np.array([0.01, -0.01, 0.005])
        M.rotation = M.rotation @ pin.utils.rotate("z", 0.05) @ pin.utils.rotate("x", -0.03)
        params.update(c.reference_values(M))
    return params


def contact_knot(robot, dim: int = 6, reference: str = "local_world_aligned",
                 gains=(25.0, 10.0), kind: str = "running", surface: np.ndarray | None = None,
                 inner: bool = True, cop: bool = True, wrench_cone: bool = False,
                 dt: float = 0.03, integrator: str = "euler"):
    """A double-support knot (both soles) with ``dim``-D contacts in ``reference`` and
    Baumgarte ``gains``, costs: state, control, friction cone (rotated by ``surface``,
    ``inner``) and, on 6D contacts, the CoP (``cop``) and/or wrench cone (``wrench_cone``)
    on the same surface. ``kind`` is ``"running"`` or ``"impulse"`` (no gains there).

    Returns ``(KnotModel, parameter overrides)`` (the Baumgarte references)."""
    m, nv = robot.model, robot.model.nv
    lf, rf = robot.soles
    impulse = kind == "impulse"
    contacts = [Contact(n, f, dim, reference, (0.0, 0.0) if impulse else gains)
                for n, f in (("lf", lf), ("rf", rf))]
    w = state_weights(nv, 10.0)
    costs: list[Cost] = [Cost("state", StateResidual(robot.x0), WeightedQuadratic(w), 10.0)]
    if not impulse:
        costs.append(Cost("ctrl", ControlResidual(), Quadratic(), 0.1))
    for c in contacts:
        fr = FrictionConeResidual(c.name, MU, 4, inner, surface)
        costs.append(Cost(c.name + "_friction", fr, QuadraticBarrier(fr.lb, fr.ub), 1e2))
        if dim == 6 and cop:
            cp = CoPResidual(c.name, robot.foot_size, surface)
            costs.append(Cost(c.name + "_cop", cp, QuadraticBarrier(cp.lb, cp.ub), 1e2))
        if dim == 6 and wrench_cone:
            wc = WrenchConeResidual(c.name, MU, robot.foot_size, 4, inner, surface)
            costs.append(Cost(c.name + "_wrench", wc, QuadraticBarrier(wc.lb, wc.ub), 1e2))
    if impulse:
        knot = KnotModel(m, ImpulseDynamics(contacts), costs, kind="impulse")
        return knot, {}
    knot = KnotModel(m, ContactDynamics(contacts, nv - 6), costs, dt=dt, integrator=integrator)
    return knot, baumgarte_references(robot, contacts)
