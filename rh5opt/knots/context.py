"""The symbols a knot is built from, and the tangent-space chart used to differentiate it.

A knot function takes the state ``x = (q, v)``, the control ``u`` and a parameter vector
``p`` (references that differ between knots of the same structure: swing-foot targets, CoM
targets, ...). Derivatives are taken in the tangent space: configurations are written as
``q ⊕ δq`` through a first-order chart (exact first derivatives at ``δq = 0``, no
trigonometry), differentiated with respect to ``δq`` and evaluated at ``δq = 0``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import pinocchio as pin

from rh5opt.symbolic.derivatives import WorldMotions, world_motions
from rh5opt.symbolic.joints import joint_kind


def first_order_chart(model: pin.Model, q: ca.SX, dq: ca.SX) -> ca.SX:
    """``q ⊕ δq`` to first order in ``δq``; equal to Pinocchio's ``integrate`` up to O(|δq|²).

    Free-flyer: ``p + R δv`` and ``quat ⊗ (δω/2, 1)``; other joints: ``q + δq``.
    """
    parts = []
    for i in range(1, model.njoints):
        iq, iv = model.idx_qs[i], model.idx_vs[i]
        if joint_kind(model.joints[i]).kind != "free_flyer":
            parts.append(q[iq] + dq[iv])
            continue
        from rh5opt.symbolic.spatial import quaternion_to_rotation

        quat = q[iq + 3:iq + 7]
        R = quaternion_to_rotation(quat)
        p = q[iq:iq + 3] + ca.mtimes(R, dq[iv:iv + 3])
        vec, w = quat[0:3], quat[3]
        half = 0.5 * dq[iv + 3:iv + 6]
        new_vec = w * half + vec + ca.cross(vec, half)
        new_w = w - ca.dot(vec, half)
        parts += [p, new_vec, new_w]
    return ca.vertcat(*parts)


PLACEMENT_SIZE = 12


def placement_parameter(rotation, translation) -> np.ndarray:
    """A placement as a knot parameter: the rotation column by column, then the translation
    (CasADi's column-major reshape reads it back)."""
    return np.concatenate([np.asarray(rotation, dtype=float).ravel(order="F"),
                           np.asarray(translation, dtype=float).ravel()])


def placement_from_parameter(p):
    """``(R, t)`` of a placement parameter: symbolic for SX, numpy for numbers."""
    if isinstance(p, (ca.SX, ca.MX, ca.DM)):
        return ca.reshape(p[0:9], 3, 3), p[9:12]
    p = np.asarray(p, dtype=float)
    return np.reshape(p[:9], (3, 3), order="F"), p[9:12]


@dataclass
class ParamLayout:
    """Named slices of a knot's parameter vector."""

    slots: dict[str, tuple[int, int]] = field(default_factory=dict)
    size: int = 0

    def add(self, name: str, n: int) -> tuple[int, int]:
        if name in self.slots:
            raise ValueError(f"parameter {name!r} declared twice in one knot")
        self.slots[name] = (self.size, n)
        self.size += n
        return self.slots[name]

    def pack(self, values: dict[str, np.ndarray]) -> np.ndarray:
        """The parameter vector from named values (every slot must be given)."""
        out = np.zeros(self.size)
        missing = set(self.slots) - set(values)
        if missing:
            raise ValueError(f"missing knot parameters: {sorted(missing)}")
        for name, (start, n) in self.slots.items():
            val = np.asarray(values[name], dtype=float).ravel()
            if val.size != n:
                raise ValueError(f"parameter {name!r} needs {n} values, got {val.size}")
            out[start:start + n] = val
        return out


class KnotContext:
    """Symbols of one knot structure: ``q0, v, u, p`` inputs and the symbols residuals use.

    Residuals are written in terms of ``q`` (= ``q0 ⊕ δq``), ``v``, ``u``, ``a`` (the
    acceleration, or post-impact velocity for impulse knots) and ``forces[name]`` (the
    contact forces or impulses); the knot later substitutes the solution of the dynamics
    for ``a`` and ``forces`` and chains their sensitivities.
    """

    def __init__(self, model: pin.Model, nu: int):
        self.model = model
        self.nq, self.nv, self.nu = model.nq, model.nv, nu
        self.q0 = ca.SX.sym("q", self.nq)
        self.dq = ca.SX.sym("dq", self.nv)
        self.v = ca.SX.sym("v", self.nv)
        self.u = ca.SX.sym("u", nu)
        self.q = first_order_chart(model, self.q0, self.dq)
        self.a = ca.SX.sym("a", self.nv)
        self.forces: dict[str, ca.SX] = {}
        self.params = ParamLayout()
        self._p_parts: list[ca.SX] = []
        self._motions: WorldMotions | None = None

    def force_symbol(self, name: str, size: int) -> ca.SX:
        if name not in self.forces:
            self.forces[name] = ca.SX.sym("f_" + name, size)
        return self.forces[name]

    def param(self, name: str, size: int) -> ca.SX:
        """A fresh parameter slot (its value is given per knot)."""
        self.params.add(name, size)
        sym = ca.SX.sym("p_" + name, size)
        self._p_parts.append(sym)
        return sym

    @property
    def motions(self) -> WorldMotions:
        """Placements and Jacobian columns of every joint at ``q0`` (and velocities and
        accelerations at ``(v, a)``), as the dynamics' analytic derivatives build them, so that
        CSE merges the residuals' tangent Jacobians (:mod:`.kinematic_jacobians`) with them."""
        if self._motions is None:
            self._motions = world_motions(self.model, self.q0, self.v, self.a)
        return self._motions

    @property
    def p(self) -> ca.SX:
        return ca.vertcat(*self._p_parts) if self._p_parts else ca.SX(0, 1)

    @property
    def x(self) -> ca.SX:
        return ca.vertcat(self.q0, self.v)
