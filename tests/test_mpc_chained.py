"""A chained case under the MPC: its problems (each from the previous one's final state)
followed as one plan, the windows spanning the seams.

On the tiny biped's step repeated twice (``[sequence] count = 2``, a copy of
tests/data/tiny-biped.toml in a temporary folder): the chained plan has both problems'
knots in order, one clock, the second problem's states from its first knot on; the
controller's windows cross the seam and their solves (in C) apply.
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.mpc_data import TINY

HORIZON, HOLD = 0.09, 0.06


@pytest.fixture(scope="module")
def chained(tmp_path_factory):
    from rh5opt.case.schema import load_case
    from rh5opt.mpc.run import follow_plan

    folder = tmp_path_factory.mktemp("chained")
    (folder / "tiny_biped.urdf").write_text((TINY.parent / "tiny_biped.urdf").read_text())
    path = folder / "tiny-chained.toml"
    path.write_text(TINY.read_text().replace('name = "tiny-biped"', 'name = "tiny-chained"')
                    + "\n[sequence]\ncount = 2\n")
    case = load_case(path)
    first = case.build(case.robot(), index=0)
    followed = follow_plan(case, first, HORIZON, HOLD)
    return case, first, followed


def test_the_chained_problem_is_the_problems_knots_on_one_clock() -> None:
    """chain_problems by hand: two problems' knots in order, the second's times after the
    first's terminal time, the first's terminal dropped; the states are the first's but
    its last, then the second's; controls both."""
    from rh5opt.case.schema import load_case
    from rh5opt.mpc.horizon import chain_problems

    case = load_case(TINY)
    robot = case.robot()
    a = case.build(robot, index=0)
    b = case.build(robot, x0=np.asarray(a.x0), index=1)
    xa = [np.full(len(a.x0), float(k)) for k in range(a.T + 1)]
    xb = [np.full(len(a.x0), 100.0 + k) for k in range(b.T + 1)]
    ua = [np.full(k.structure.nu, 1.0) for k in a.knots]
    ub = [np.full(k.structure.nu, 2.0) for k in b.knots]
    chained, xs, us = chain_problems([a, b], [(xa, ua), (xb, ub)])
    assert chained.T == a.T + b.T and len(xs) == chained.T + 1 and len(us) == chained.T
    assert chained.knots[:a.T] == a.knots
    for k, knot in zip(chained.knots[a.T:], b.knots):
        assert knot.structure is k.structure and k.time == pytest.approx(a.duration + knot.time)
    assert chained.terminal.time == pytest.approx(a.duration + b.duration)
    assert chained.terminal.structure is b.terminal.structure
    assert [x[0] for x in xs] == [*range(a.T), *(100.0 + k for k in range(b.T + 1))]
    assert np.concatenate(us).tolist() == np.concatenate(ua + ub).tolist()
    with pytest.raises(ValueError, match="one"):
        chain_problems([a, b], [(xa, ua)])


def test_the_mpc_follows_a_chained_case_as_one_plan(chained) -> None:
    case, first, followed = chained
    plan = followed.plan
    assert case.count == 2
    assert plan.motion_T == 2 * first.T
    assert plan.motion_end == pytest.approx(2 * first.duration)
    assert np.all(np.diff(plan.times) >= 0.0)
    # the seam: the second problem's first knot, at the first one's terminal time
    assert plan.times[first.T] == pytest.approx(first.duration)
    assert followed.reference_solve.converged
    # the solution simulated beside (and the reference of the log) holds both problems
    assert followed.solution.xs.shape[0] == 2 * (first.T + 1)


def test_windows_across_the_seam_are_solved_and_applied(chained) -> None:
    """A 0.3 s loop of the controller from states near the plan's: updates whose window
    spans the seam (first knot before it, last after) are solved in C and applied, the
    law is finite throughout, and the windows move past the seam into the second step."""
    from rh5opt.mpc.controller import MPCController, MPCSettings

    _, first, followed = chained
    plan, ev = followed.plan, followed.evaluator
    nq, nv = plan.problem.robot.model.nq, plan.problem.robot.model.nv
    joints = np.arange(nv - 6)
    settings = MPCSettings(HORIZON, 100.0, 1, 0.002, th_stop=1e-12)
    controller = MPCController(ev, plan, settings, joints, joints, joints, nv - 6, 1e-3)
    controller.start(0.0, plan.xs[0])
    rng = np.random.default_rng(0)
    for k in range(300):
        t = k * 1e-3
        x = ev.integrate(plan.xs[plan.nearest_knot(t)], 1e-3 * rng.standard_normal(ev.ndx))
        tau = controller.torques(k, t, x[:nq], x[nq:], np.zeros(nv - 6))
        assert np.all(np.isfinite(tau))
    updates = controller.updates
    seam = first.T
    across = [u for u in updates if u.k0 < seam < u.k0 + u.knots]
    assert len(across) >= 3, [(u.k0, u.knots) for u in updates]
    assert all(u.applied and u.solver == "c" for u in updates)
    assert max(u.k0 for u in updates) > seam


def test_a_chained_case_is_planned_anew(chained, tmp_path) -> None:
    """``--plan`` takes single-problem cases: a clear error before anything is built or
    written."""
    from rh5opt.mpc.run import mpc

    case = chained[0]
    with pytest.raises(ValueError, match="chains 2 problems: rh5opt mpc plans it anew"):
        mpc(case.source, plan=tmp_path / "nowhere", out=tmp_path / "out")
    assert not (tmp_path / "out").exists()
