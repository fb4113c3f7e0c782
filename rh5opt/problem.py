"""A discretized motion: a robot, an initial state and a chain of knots.

A :class:`Problem` is the one description every backend reads (FDDP, Ipopt, the Crocoddyl
peer, C export). Each :class:`Knot` pairs a shared structure (:class:`KnotModel`, which owns
the compiled functions) with the knot's own parameter values (references), its time and the
soles in contact. Problems are made by :class:`rh5opt.phases.PhaseBuilder` from phases, or
directly.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rh5opt.knots import KnotModel
from rh5opt.knots.free_dt import TIME_STEP
from rh5opt.robot import Robot


@dataclass
class Knot:
    """One knot: its structure, parameter values, start time, phase and active soles.

    ``headings``: the yaw (rad) at which the plan puts each sole at this knot (the support
    rectangle of a sole in contact; the reference of a swinging one), when the problem was
    built from phases; empty otherwise. ``surfaces``: the surface each active contact
    stands on (its rows are written in that surface's frame, ``problem.info["surfaces"]``
    holds their planes when the case declares any).
    """

    structure: KnotModel
    params: dict[str, np.ndarray]
    time: float
    phase: str
    contacts: tuple[str, ...]
    headings: dict[str, float] = field(default_factory=dict)
    #: the name of the surface each active contact stands on (``"floor"`` or one of the
    #: case's ``[[surfaces]]``), when the problem was built from phases; empty otherwise
    surfaces: dict[str, str] = field(default_factory=dict)

    @property
    def kind(self) -> str:
        return self.structure.kind

    @property
    def dt(self) -> float:
        """The time step (s): the structure's, or for a free-dt knot
        (:mod:`rh5opt.knots.free_dt`) its ``time_step`` parameter; 0 without dynamics."""
        if self.kind != "running":
            return 0.0
        if getattr(self.structure, "free_dt", False):
            return float(np.asarray(self.params[TIME_STEP]).ravel()[0])
        return self.structure.dt

    def parameter_vector(self) -> np.ndarray:
        return self.structure.parameter_vector(self.params)


@dataclass
class Problem:
    """``T`` knots with dynamics (running or impulse) and a terminal knot, from ``x0``."""

    name: str
    robot: Robot
    x0: np.ndarray
    knots: list[Knot]
    terminal: Knot
    control_bounds: str = "effort"   # "effort" (the robot's torque limits) or "none"
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        if not self.knots:
            raise ValueError(f"problem {self.name!r} has no knots: give at least one phase with knots")
        x0 = np.asarray(self.x0, dtype=float)
        if x0.shape != (self.robot.nq + self.robot.nv,):
            raise ValueError(f"x0 has shape {x0.shape}, the robot needs ({self.robot.nq + self.robot.nv},)")
        if not np.all(np.isfinite(x0)):
            raise ValueError("x0 holds NaN or inf")
        if self.control_bounds not in ("effort", "none"):
            raise ValueError(f"control_bounds must be 'effort' or 'none', not {self.control_bounds!r}")
        if self.terminal.kind != "terminal":
            raise ValueError("the last knot of a problem must be a terminal knot")
        self.x0 = x0

    @property
    def T(self) -> int:
        return len(self.knots)

    @property
    def all_knots(self) -> list[Knot]:
        return [*self.knots, self.terminal]

    @property
    def times(self) -> np.ndarray:
        return np.array([k.time for k in self.all_knots])

    @property
    def duration(self) -> float:
        return float(self.terminal.time - self.knots[0].time)

    def control_limits(self) -> tuple[list, list]:
        """Per-knot control bounds (``None`` for knots without controls or without bounds)."""
        effort = np.asarray(self.robot.effort_limit)[6:]
        lb, ub = [], []
        for k in self.knots:
            if k.structure.nu == 0 or self.control_bounds == "none":
                lb.append(None)
                ub.append(None)
            else:
                lb.append(-effort.copy())
                ub.append(effort.copy())
        return lb, ub

    def quasi_static_controls(self, xs: list[np.ndarray] | None = None) -> list[np.ndarray]:
        """Torques that hold each knot's configuration still under its contacts.

        Crocoddyl's ``quasiStatic``: the first ``nu`` entries of the minimum-norm solution
        ``(u, λ)`` of ``S u + J_cᵀ λ = g(q)`` at zero velocity (``λ`` the contact wrenches);
        knots without controls get an empty vector.
        """
        import pinocchio as pin

        model = self.robot.model
        data = model.createData()
        nq, nv = model.nq, model.nv
        out = []
        for i, knot in enumerate(self.knots):
            nu = knot.structure.nu
            if nu == 0:
                out.append(np.zeros(0))
                continue
            q = (self.x0 if xs is None else xs[i])[:nq]
            g = pin.computeGeneralizedGravity(model, data, q)
            cols = [np.vstack([np.zeros((nv - nu, nu)), np.eye(nu)])]
            pin.computeJointJacobians(model, data, q)
            pin.updateFramePlacements(model, data)
            for c in knot.structure.contacts:
                J = pin.getFrameJacobian(model, data, model.getFrameId(c.frame), pin.LOCAL_WORLD_ALIGNED)
                cols.append((J if c.dim == 6 else J[:3]).T)
            A = np.hstack(cols)
            out.append((np.linalg.pinv(A) @ g)[:nu])
        return out

    def structures(self) -> list[KnotModel]:
        """The distinct knot structures, in order of first appearance."""
        seen: dict[int, KnotModel] = {}
        for k in self.all_knots:
            seen.setdefault(id(k.structure), k.structure)
        return list(seen.values())

    def summary(self) -> str:
        kinds = {}
        for k in self.all_knots:
            kinds[k.kind] = kinds.get(k.kind, 0) + 1
        return (f"{self.name}: {self.robot.name} ({self.robot.variant}), nv {self.robot.nv}, "
                f"{self.T} knots with dynamics ({kinds.get('running', 0)} running, "
                f"{kinds.get('impulse', 0)} impulse) + terminal, {self.duration:.2f} s, "
                f"{len(self.structures())} knot structures")
