"""The tiny biped's plan continued for MPC, shared by the MPC test modules (built once per
session: the continued plan, its cost-to-go and its evaluator)."""

from __future__ import annotations

import functools
from pathlib import Path
from types import SimpleNamespace

TINY = Path(__file__).resolve().parent / "data" / "tiny-biped.toml"


def near_state(evaluator, x, scale: float, seed: int):
    """A state near ``x``: ``x ⊕ scale·ξ`` with ``ξ`` standard normal (seeded), the measured
    state the MPC tests feed their controllers."""
    import numpy as np

    rng = np.random.default_rng(seed)
    return evaluator.integrate(x, scale * rng.standard_normal(evaluator.ndx))


@functools.lru_cache(maxsize=1)
def tiny_plan() -> SimpleNamespace:
    """``case``, ``problem``, ``plan`` (continued for a 0.09 s horizon and a 0.06 s hold,
    its reference solved to 1e-10) and ``evaluator`` (of the continued problem)."""
    from rh5opt.case.schema import load_case
    from rh5opt.compiled import CompiledProblem
    from rh5opt.mpc.horizon import extend_plan, solve_reference
    from rh5opt.pipeline import solve_problem

    case = load_case(TINY)
    problem = case.build(case.robot(), index=0)
    part = solve_problem(case, problem, max_iter=200, verbose=False)
    assert part.result.converged, part.result.status
    plan = extend_plan(problem, part.result.xs, part.result.us, horizon_s=0.09, hold_s=0.06)
    evaluator = CompiledProblem(plan.problem, verbose=False)
    solve_reference(plan, evaluator, th_stop=1e-10)
    return SimpleNamespace(case=case, problem=problem, plan=plan, evaluator=evaluator)


@functools.lru_cache(maxsize=1)
def tight_tiny_plan() -> SimpleNamespace:
    """The tiny biped with a tenth of its joints' torque limits (15 N·m, 40 N: a copy of its
    URDF in a temporary folder), planned and continued as :func:`tiny_plan`: its plan has
    torques on their bounds at most knots (what an MPC warm start of a jump has)."""
    import re
    import tempfile

    from rh5opt.case.schema import load_case
    from rh5opt.compiled import CompiledProblem
    from rh5opt.mpc.horizon import extend_plan, solve_reference
    from rh5opt.pipeline import solve_problem

    folder = Path(tempfile.mkdtemp(prefix="rh5opt-tight-tiny-"))
    urdf = (TINY.parent / "tiny_biped.urdf").read_text()
    urdf = re.sub(r'effort="(\d+)"', lambda m: f'effort="{int(m.group(1)) // 10}"', urdf)
    (folder / "tiny_biped.urdf").write_text(urdf)
    (folder / TINY.name).write_text(TINY.read_text())
    case = load_case(folder / TINY.name)
    problem = case.build(case.robot(), index=0)
    part = solve_problem(case, problem, max_iter=200, verbose=False)
    assert part.result.converged, part.result.status
    plan = extend_plan(problem, part.result.xs, part.result.us, horizon_s=0.09, hold_s=0.06)
    evaluator = CompiledProblem(plan.problem, verbose=False)
    solve_reference(plan, evaluator, th_stop=1e-10)
    return SimpleNamespace(case=case, problem=problem, plan=plan, evaluator=evaluator)


def tight_horizon():
    """``(plan, evaluator, horizon)`` of :func:`tight_tiny_plan`, the horizon's storage
    reserved for 8 knots: what the warm-start and line-search tests solve windows of."""
    from rh5opt.mpc.horizon import HorizonProblem

    t = tight_tiny_plan()
    horizon = HorizonProblem(t.evaluator, t.plan)
    horizon.prepare(8)
    return t.plan, t.evaluator, horizon


def tight_window(tight, k0: int, scale: float, seed: int):
    """The 0.09 s window of ``tight`` (:func:`tight_horizon`) at plan knot ``k0`` from the
    plan's state moved by ``scale`` (a random tangent vector of ``seed``), and its warm start
    from the plan (fresh copies)."""
    import numpy as np

    plan, ev, horizon = tight
    rng = np.random.default_rng(seed)
    x0 = ev.integrate(plan.xs[k0], scale * rng.standard_normal(ev.ndx))
    horizon.set_window(k0, plan.knots_for(k0, 0.09), x0)
    xs, us = horizon.guess(None)
    return [x.copy() for x in xs], [u.copy() for u in us]
