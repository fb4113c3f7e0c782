"""ANYmal gaits: the rh5opt cases (problems/anymal-*.toml, a ``[gait]`` table) are the problems
Crocoddyl 3.2.1's own quadruped example builds (``SimpleQuadrupedalGaitProblem``).

Knot by knot (as tests/test_knot_parity.py): every knot of a short trot and jump (the
shipped cases with fewer knots per phase: the same knot structures; the walk, pace and bound
are the trot's kinds of knot on other feet, compared by hand, see the closing note) against the example's
action model at the same index, at a random (x, u): next state, cost and every derivative to
``TOL`` relative per quantity, max |a - b| / max(1, max |b|) (seen: ≤ 3e-12 on all five full
gaits). Whole solve: the short trot solved by rh5opt (its C solver) and by Crocoddyl's FDDP
from the same quasi-static guess take the same number of iterations and reach the same cost to
``FINAL_RTOL`` (seen on the full trot: 8 iterations both, 2.5e-15), every iteration's cost to
``COST_RTOL`` (seen: 7e-9 on the full trot). Crocoddyl's impulse knots are evaluated as
shipped: these problems' impulse terms (landing, state) read no impulse, so the shipped x-only
calc gives the same costs (see rh5opt.peers.crocoddyl). Cost: ~20 s with the six compiled
structures cached, plus their first compile (~25 s fast tier here).
"""

from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import pinocchio as pin  # noqa: E402
import pytest  # noqa: E402

import crocoddyl  # noqa: E402  (the parity oracle: a test dependency, never skipped)

pytest.importorskip("example_robot_data")

from rh5opt.case.schema import load_case  # noqa: E402
from rh5opt.knots.derivatives import evaluate  # noqa: E402
from rh5opt.peers.crocoddyl import example_gait_problem  # noqa: E402

TOL = 1e-8
FINAL_RTOL = 1e-10
COST_RTOL = 1e-8
SHORT = {"gait.step_knots": 4, "gait.support_knots": 1}
SHORT_JUMP = {"gait.ground_knots": 2, "gait.flying_knots": 3}


def short(name: str):
    case = load_case(name)
    return case.with_overrides(SHORT_JUMP if case.data["gait"]["kind"] == "jump" else SHORT)


def close(a, b, what):
    a, b = np.asarray(a, float), np.asarray(b, float).reshape(np.shape(a))
    err = np.max(np.abs(a - b)) / max(1.0, np.max(np.abs(b))) if a.size else 0.0
    assert err <= TOL, f"{what}: relative error {err:.2e} > {TOL:.0e}"


@pytest.mark.parametrize("name", ["anymal-trot", "anymal-jump"])
def test_every_knot_is_the_examples(name):
    case = short(name)
    problem = case.build()
    peer = example_gait_problem(problem.robot, case.data["gait"])
    models = [*peer.runningModels, peer.terminalModel]
    assert len(models) == len(problem.all_knots)
    robot, rng, functions = problem.robot, np.random.default_rng(7), {}
    for t, (knot, model) in enumerate(zip(problem.all_knots, models)):
        s = knot.structure
        if id(s) not in functions:
            functions[id(s)] = s.functions()
        F = functions[id(s)]
        assert (model.nu == 0) == (s.kind == "impulse"), t
        dq = rng.normal(scale=0.05, size=robot.nv)
        x = np.concatenate([pin.integrate(robot.model, robot.q0, dq),
                            rng.normal(scale=0.3, size=robot.nv)])
        u = rng.normal(scale=5.0, size=s.nu)
        val, der = evaluate(F, x, u, s.parameter_vector(knot.params))
        data = model.createData()
        if s.kind == "terminal":
            model.calc(data, x)
            model.calcDiff(data, x)
        else:
            model.calc(data, x, u)
            model.calcDiff(data, x, u)
        what = f"{name} knot {t} ({knot.phase}, {s.kind})"
        close(val.cost, data.cost, what + ": cost")
        close(der.Lx[0], data.Lx, what + ": Lx")
        close(der.Lxx[0], data.Lxx, what + ": Lxx")
        if s.kind == "terminal":
            continue
        close(val.xnext, data.xnext, what + ": xnext")
        close(der.Fx[0], data.Fx, what + ": Fx")
        if s.nu:
            close(der.Fu[0], data.Fu, what + ": Fu")
            close(der.Lu[0], data.Lu, what + ": Lu")
            close(der.Luu[0], data.Luu, what + ": Luu")
            close(der.Lxu[0], data.Lxu, what + ": Lxu")


class _Costs(crocoddyl.CallbackAbstract):
    def __init__(self):
        crocoddyl.CallbackAbstract.__init__(self)
        self.costs = []

    def __call__(self, solver):
        self.costs.append(solver.cost)


def test_short_trot_reaches_the_examples_optimum_in_as_many_iterations():
    from rh5opt.compiled import CompiledProblem
    from rh5opt.solvers.factory import make_solver

    case = short("anymal-trot")
    problem = case.build()
    xs = [problem.x0.copy() for _ in range(problem.T + 1)]
    us = problem.quasi_static_controls(xs)
    peer = example_gait_problem(problem.robot, case.data["gait"])
    for ours, theirs in zip(us, peer.quasiStatic(xs[:-1])):  # the same guess
        np.testing.assert_allclose(ours, theirs, rtol=0, atol=1e-9)
    solver = crocoddyl.SolverFDDP(peer)
    solver.th_stop = case.solver.th_stop
    recorder = _Costs()
    solver.setCallbacks([recorder])
    converged = solver.solve(xs, us, case.solver.max_iter, False, case.solver.init_reg)
    evaluator = CompiledProblem(problem, verbose=False)
    result = make_solver(evaluator, case.solver.settings()).solve(
        xs, us, max_iter=case.solver.max_iter, init_reg=case.solver.init_reg)
    assert converged and result.converged
    assert result.iterations == solver.iter + 1 == len(recorder.costs)
    np.testing.assert_allclose([r.cost for r in result.log], recorder.costs, rtol=COST_RTOL, atol=0)
    assert abs(result.cost - solver.cost) <= FINAL_RTOL * abs(solver.cost)
