"""The same problem in Crocoddyl 3.2: the peer for parity tests and benchmarks.

Every rh5opt knot structure maps onto Crocoddyl's models one to one (``ContactModel6D/3D``
and ``ImpulseModel6D/3D`` in the contact's reference frame, ``ResidualModel*``,
``ActivationModel*``, ``IntegratedActionModelEuler`` or ``IntegratedActionModelRK`` (RK4),
``ActionModelImpulseFwdDynamics``), with the knot's own references (Baumgarte references from
the ``<contact>_ref`` parameters), so that both libraries evaluate the same numbers.
Crocoddyl is an optional dependency (extra ``test``).

Two evaluations of impulse knots (``evaluation=``):

``"shipped"``
    Crocoddyl 3.2.1 as it is. Its FDDP/box-FDDP forward pass evaluates a knot without
    controls (``nu == 0``) with the x-only ``calc(data, x)``, and
    ``ActionModelImpulseFwdDynamics.calc(data, x)`` computes the costs as a terminal knot
    would, without solving the impact: the impulses keep the values the data held, so the
    friction and CoP residuals and the trial cost of the line search are not those of the
    trial point, and the next ``calcDiff``, which starts from that data, adds their spurious
    Gauss-Newton terms (J1: 239 iterations instead of 53).
``"corrected"``
    Each impulse model is wrapped (:func:`full_impulse_model`) so that its x-only calc is the
    full one, ``calc(data, x, u)`` with the empty control: the impact is solved and every
    residual evaluated, as rh5opt's line search does. Only impulse knots change; the
    wrapper is a Python action model, so each of its calls costs a Python round trip
    (measured: ~20 µs more per calc on a J1 impulse knot, a handful of knots per problem).
"""

from __future__ import annotations

import os
import sys

import numpy as np
import pinocchio as pin

from rh5opt.knots import (CoMPositionResidual, ControlResidual, CoPResidual, FramePlacementResidual,
                     FrameTranslationResidual, FrictionConeResidual, KnotModel, QuadraticBarrier,
                     StateResidual, WeightedQuadratic, WrenchConeResidual)
from rh5opt.knots.context import placement_from_parameter
from rh5opt.knots.residuals import (surface_parameter_name, surface_rotation_from_parameter,
                                     yaw_parameter_name)
from rh5opt.problem import Problem


def _crocoddyl():
    try:
        import crocoddyl
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise RuntimeError("the Crocoddyl peer needs crocoddyl==3.2.1: pip install -e '.[test]'") from exc
    return crocoddyl


def _ref(params: dict, name: str, default):
    value = params.get(name + ".ref")
    return default if value is None else np.asarray(value, dtype=float)


_REFERENCE_FRAMES = {"local": pin.LOCAL, "world": pin.WORLD,
                     "local_world_aligned": pin.LOCAL_WORLD_ALIGNED}


def _baumgarte_reference(contact, params: dict):
    """The Kp reference of a contact from its ``<name>_ref`` parameter (zero if absent)."""
    value = params.get(contact.name + "_ref")
    if contact.dim == 3:
        return np.zeros(3) if value is None else np.asarray(value, dtype=float)
    if value is None:
        return pin.SE3.Identity()
    value = np.asarray(value, dtype=float)
    return pin.SE3(*placement_from_parameter(value))


def _surface_rotation(res, name: str, params: dict) -> np.ndarray:
    """The surface frame of a contact residual: its ``rotation``, turned by the knot's
    heading parameter ``<name>.yaw`` when the residual declares one (``Rz(ψ) R``), then by
    the touched surface's ``<name>.surface`` when it declares that (``S Rz(ψ) R``)."""
    R = np.eye(3) if res.rotation is None else np.asarray(res.rotation, dtype=float)
    if getattr(res, "yaw_parameter", False):
        psi = float(np.asarray(params.get(yaw_parameter_name(name), 0.0), dtype=float).ravel()[0])
        c, s = np.cos(psi), np.sin(psi)
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ R
    if getattr(res, "surface_parameter", False):
        value = params.get(surface_parameter_name(name))
        if value is not None:
            R = surface_rotation_from_parameter(value) @ R
    return R


EVALUATIONS = ("shipped", "corrected")

_FULL_IMPULSE_CLASS = None


def _full_impulse_class():
    """The wrapper class (defined on first use: Crocoddyl is imported lazily)."""
    global _FULL_IMPULSE_CLASS
    if _FULL_IMPULSE_CLASS is None:
        crocoddyl = _crocoddyl()

        class FullImpulseCalc(crocoddyl.ActionModelAbstract):
            """An action model without controls whose x-only calc is the full calc.

            Crocoddyl's base class implements ``calc(data, x)`` as ``calc(data, x, 0_nu)``
            for Python models, which here forwards to the wrapped model's full
            ``calc(data, x, u)``. The data is the wrapped model's own (no copies).
            """

            def __init__(self, inner):
                crocoddyl.ActionModelAbstract.__init__(self, inner.state, inner.nu, inner.nr)
                self.inner = inner
                self._u = np.zeros(inner.nu)

            def calc(self, data, x, u=None):
                self.inner.calc(data, x, self._u if u is None else u)

            def calcDiff(self, data, x, u=None):
                self.inner.calcDiff(data, x, self._u if u is None else u)

            def createData(self):
                return self.inner.createData()

        _FULL_IMPULSE_CLASS = FullImpulseCalc
    return _FULL_IMPULSE_CLASS


def full_impulse_model(model):
    """``model`` (an action model without controls) wrapped so that ``calc(data, x)``
    evaluates it fully, as ``calc(data, x, u)`` with the empty control (the ``"corrected"``
    evaluation, see the module docstring)."""
    if model.nu != 0:
        raise ValueError(f"full_impulse_model wraps models without controls, not nu = {model.nu}")
    return _full_impulse_class()(model)


def _check_evaluation(evaluation: str) -> None:
    if evaluation not in EVALUATIONS:
        from rh5opt.util.errors import unknown_name_error

        raise unknown_name_error("Crocoddyl evaluation", evaluation, EVALUATIONS)


def action_model(structure: KnotModel, params: dict | None = None, evaluation: str = "shipped"):
    """Crocoddyl action model of one knot (``params``: the knot's parameter overrides;
    ``evaluation``: how an impulse knot's x-only calc evaluates, see the module docstring)."""
    _check_evaluation(evaluation)
    crocoddyl = _crocoddyl()
    params = params or {}
    m = structure.model
    state = crocoddyl.StateMultibody(m)
    actuation = crocoddyl.ActuationModelFloatingBase(state)
    nu = actuation.nu
    impulse = structure.kind == "impulse"
    contacts = structure.dynamics.contacts if structure.dynamics else []
    frames = {c.name: m.getFrameId(c.frame) for c in contacts}
    costs = crocoddyl.CostModelSum(state, 0 if impulse else nu)
    if impulse:
        cm = crocoddyl.ImpulseModelMultiple(state)
        for c in contacts:
            model = crocoddyl.ImpulseModel6D if c.dim == 6 else crocoddyl.ImpulseModel3D
            cm.addImpulse(c.name, model(state, frames[c.name], _REFERENCE_FRAMES[c.reference]))
    else:
        cm = crocoddyl.ContactModelMultiple(state, nu)
        for c in contacts:
            model = crocoddyl.ContactModel6D if c.dim == 6 else crocoddyl.ContactModel3D
            cm.addContact(c.name, model(state, frames[c.name], _baumgarte_reference(c, params),
                                        _REFERENCE_FRAMES[c.reference], nu, np.array(c.gains)))
    cu = 0 if impulse else nu
    for cost in structure.costs:
        res, act = cost.residual, cost.activation
        if isinstance(act, WeightedQuadratic):
            activation = crocoddyl.ActivationModelWeightedQuad(act.weights)
        elif isinstance(act, QuadraticBarrier):
            lb, ub = act.lb, act.ub
            if isinstance(res, CoPResidual):  # Crocoddyl's CoPSupport holds -A: A w ≤ 0
                lb, ub = -ub, -lb
            activation = crocoddyl.ActivationModelQuadraticBarrier(crocoddyl.ActivationBounds(lb, ub))
        else:
            activation = None
        if isinstance(res, StateResidual):
            r = crocoddyl.ResidualModelState(state, _ref(params, cost.name, res.x_ref), cu)
        elif isinstance(res, ControlResidual):
            r = crocoddyl.ResidualModelControl(state, nu)
        elif isinstance(res, FramePlacementResidual):
            p = params.get(cost.name + ".ref")
            M = res.placement if p is None else pin.SE3(*placement_from_parameter(p))
            r = crocoddyl.ResidualModelFramePlacement(state, m.getFrameId(res.frame), M, cu)
        elif isinstance(res, FrameTranslationResidual):
            r = crocoddyl.ResidualModelFrameTranslation(
                state, m.getFrameId(res.frame), _ref(params, cost.name, res.translation), cu)
        elif isinstance(res, CoMPositionResidual):
            r = crocoddyl.ResidualModelCoMPosition(state, _ref(params, cost.name, res.com), cu)
        elif isinstance(res, FrictionConeResidual):
            cone = crocoddyl.FrictionCone(_surface_rotation(res, cost.name, params), res.mu,
                                          res.n_facets, res.inner)
            # fwddyn=True also on impulses: the impulses are functions of the state there,
            # and with False Crocoddyl leaves the residual Jacobians at zero.
            r = crocoddyl.ResidualModelContactFrictionCone(state, frames[res.contact], cone, cu, True)
        elif isinstance(res, CoPResidual):
            support = crocoddyl.CoPSupport(_surface_rotation(res, cost.name, params),
                                           np.array(res.foot_size))
            r = crocoddyl.ResidualModelContactCoPPosition(state, frames[res.contact], support, cu, True)
        elif isinstance(res, WrenchConeResidual):
            cone = crocoddyl.WrenchCone(_surface_rotation(res, cost.name, params), res.mu,
                                        np.array(res.foot_size),
                                        res.n_facets, res.inner, res.min_force, res.max_force)
            r = crocoddyl.ResidualModelContactWrenchCone(state, frames[res.contact], cone, cu, True)
        else:
            raise TypeError(f"no Crocoddyl counterpart for {type(res).__name__}")
        term = crocoddyl.CostModelResidual(state, activation, r) if activation else \
            crocoddyl.CostModelResidual(state, r)
        costs.addCost(cost.name, term, cost.weight)
    if impulse:
        model = crocoddyl.ActionModelImpulseFwdDynamics(state, cm, costs, 0.0, 0.0, True)
        return full_impulse_model(model) if evaluation == "corrected" else model
    dam = crocoddyl.DifferentialActionModelContactFwdDynamics(state, actuation, cm, costs, 0.0, True)
    if structure.integrator == "rk4":
        return crocoddyl.IntegratedActionModelRK(dam, crocoddyl.RKType.four, structure.dt)
    # a terminal knot is evaluated on x alone (calc(data, x)), where the time step is unused
    return crocoddyl.IntegratedActionModelEuler(dam, structure.dt if structure.dt > 0 else 0.01)


def shooting_problem(problem: Problem, nthreads: int = 1, evaluation: str = "shipped"):
    """``crocoddyl.ShootingProblem`` of a problem, with control bounds as rh5opt sets them
    (``evaluation``: ``"shipped"`` or ``"corrected"`` impulse knots, see the module docstring)."""
    _check_evaluation(evaluation)
    crocoddyl = _crocoddyl()
    lb, ub = problem.control_limits()
    running = []
    for k, (knot, l, u) in enumerate(zip(problem.knots, lb, ub)):
        model = action_model(knot.structure, knot.params, evaluation)
        if l is not None:
            model.u_lb, model.u_ub = l, u
        running.append(model)
    terminal = action_model(problem.terminal.structure, problem.terminal.params)
    sp = crocoddyl.ShootingProblem(problem.x0, running, terminal)
    if nthreads == 1:
        sp.nthreads = 1
    else:
        set_threads(sp, nthreads)
    return sp


def set_threads(sp, nthreads: int) -> int:
    """Set ``sp.nthreads`` and return the number of threads Crocoddyl will really use.

    Crocoddyl runs the knots of a shooting problem in parallel only if it was built with
    multithreading and every action model can be cloned; a Python action model (such as the
    corrected peer's impulse wrapper) cannot, and then setting ``nthreads`` only prints
    "the number of threads won't affect the computational performance ..." on the process's
    stderr (C++), which is what is looked for here: 1 if it was printed, else ``nthreads``.
    """
    import tempfile

    if nthreads == 1:
        sp.nthreads = 1
        return 1
    with tempfile.TemporaryFile() as captured:
        sys.stderr.flush()
        saved = os.dup(2)
        try:
            os.dup2(captured.fileno(), 2)
            sp.nthreads = int(nthreads)
        finally:
            os.dup2(saved, 2)
            os.close(saved)
        captured.seek(0)
        text = captured.read().decode(errors="replace")
    return 1 if "won't affect the computational performance" in text else int(nthreads)


def example_gait_problem(robot, gait, evaluation: str = "shipped"):
    """The ``crocoddyl.ShootingProblem`` that Crocoddyl's own quadruped example builds for a
    case's ``[gait]`` table (:mod:`rh5opt.gaits`): ``SimpleQuadrupedalGaitProblem`` (from
    ``crocoddyl.utils.quadruped``, a fresh builder: the first step is a half step) on the
    robot's model and its four feet, from the robot's ``x0``. The builder's default state is
    the model's ``standing`` configuration, set to ``robot.q0`` (rh5opt lowers the reference
    configuration so the feet touch z = 0; the example's state terms weigh the base height on
    impulse knots). ``evaluation="corrected"`` wraps its impulse knots as
    :func:`full_impulse_model` does. The peer of the rh5opt problem of the same case."""
    _check_evaluation(evaluation)
    crocoddyl = _crocoddyl()
    from crocoddyl.utils.quadruped import SimpleQuadrupedalGaitProblem

    from rh5opt.gaits import default_feet

    model = pin.Model(robot.model)
    model.referenceConfigurations["standing"] = np.array(robot.q0)
    feet = gait.get("feet") or default_feet(robot.name)
    builder = SimpleQuadrupedalGaitProblem(model, *feet)
    x0 = np.array(robot.x0)
    if gait["kind"] == "jump":
        sp = builder.createJumpingProblem(x0, gait["jump_height"], list(gait["jump_length"]),
                                          gait["dt"], gait["ground_knots"], gait["flying_knots"])
    else:
        if int(gait.get("cycles", 1)) != 1 or gait.get("first_step", "half") != "half":
            raise ValueError("Crocoddyl's example builds one cycle with a half first step: "
                             "cycles = 1, first_step = \"half\"")
        make = {"walk": builder.createWalkingProblem, "trot": builder.createTrottingProblem,
                "pace": builder.createPacingProblem,
                "bound": builder.createBoundingProblem}[gait["kind"]]
        sp = make(x0, gait["step_length"], gait["step_height"], gait["dt"], gait["step_knots"],
                  gait["support_knots"])
    if evaluation == "corrected":
        running = [full_impulse_model(m) if m.nu == 0 else m for m in sp.runningModels]
        sp = crocoddyl.ShootingProblem(x0, running, sp.terminalModel)
    sp.nthreads = 1
    return sp
