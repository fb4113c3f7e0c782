"""Free phase durations (issue 26) on the tiny test robot: the case syntax, the knots whose
time step is an input, and the fixed-dt knots unchanged.

Oracles and tolerances:

* a free-dt knot at ``dt`` against the fixed-dt knot of that ``dt`` (same costs, dynamics):
  every output of ``calc`` and ``diff`` equal within 1e-12 (relative to max(1, |value|));
  the solver derivatives (Fx, Fu, Lx, Lu, Lxx, ...) too;
* the time-step sensitivities (:func:`rh5opt.knots.free_dt.time_step_sensitivities`)
  against central differences in the ``time_step`` parameter (ε = 1e-6, next states
  differenced in the tangent space by Pinocchio): within 1e-7 relative (central
  differences of smooth functions at this ε are good to ~1e-9).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rh5opt.case.schema import load_case
from rh5opt.knots import KnotModel, evaluate
from rh5opt.knots.free_dt import TIME_STEP, FreeDtKnotModel, time_step_sensitivities

from .knot_checks import random_state, state_minus

DATA = Path(__file__).parent / "data"
EQUAL = 1e-12
FD_TOL = 1e-7


def _rel(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b)) / max(1.0, float(np.max(np.abs(b), initial=0.0)))) if a.size else 0.0


@pytest.fixture(scope="module")
def case():
    return load_case(DATA / "tiny-free-timing.toml")


@pytest.fixture(scope="module")
def problem(case):
    return case.build()


def test_free_steps_are_grouped_tied_and_timed(case, problem) -> None:
    info = problem.info["time_steps"]
    assert list(info) == ["swing"]
    group = info["swing"]
    assert (group["min"], group["max"], group["value"], group["nominal"]) == (0.02, 0.05, 0.03, 0.03)
    assert group["phases"] == ["swing", "settle"]
    # 3 shift knots, 4 swing (3..6), the impulse (7), 4 settle (8..11; 11 is the terminal)
    assert group["knots"] == [3, 4, 5, 6, 8, 9, 10]
    free = [k for k in problem.knots if isinstance(k.structure, FreeDtKnotModel)]
    assert len(free) == 7 and all(k.dt == 0.03 for k in free)
    # the swing and settle knots: two structures of one group (each structure one step)
    assert len({id(k.structure) for k in free}) == 2
    faster = case.build(time_steps={"swing": 0.02})
    assert faster.info["time_steps"]["swing"]["value"] == 0.02
    np.testing.assert_allclose(faster.duration, 3 * 0.03 + 7 * 0.02, rtol=0, atol=1e-15)
    # the structures are compiled under the nominal step, whatever the value
    assert {k.structure.dt for k in faster.knots if k.structure.kind == "running"} == {0.03}


def test_fixed_cases_build_no_free_knots() -> None:
    fixed = load_case(DATA / "tiny-biped.toml").build()
    assert "time_steps" not in fixed.info
    assert not any(isinstance(s, FreeDtKnotModel) for s in fixed.structures())


def _pair(problem, kind_name: str):
    """A free-dt structure of ``problem`` and the fixed-dt twin at ``dt``."""
    knot = next(k for k in problem.knots if isinstance(k.structure, FreeDtKnotModel)
                and k.phase == kind_name)
    s = knot.structure
    twin = KnotModel(s.model, s.dynamics, list(s.costs), dt=knot.dt, kind="running")
    return knot, twin


@pytest.mark.parametrize("phase", ["swing", "settle"])
def test_free_dt_functions_equal_the_fixed_ones_at_the_same_step(problem, phase) -> None:
    knot, twin = _pair(problem, phase)
    F, G = knot.structure.functions(), twin.functions()
    p = knot.parameter_vector()
    params = {k: v for k, v in knot.params.items() if k != TIME_STEP}
    q = twin.parameter_vector(params)
    rng = np.random.default_rng(3)
    robot = problem.robot
    for _ in range(3):
        x = random_state(robot, rng)
        u = rng.normal(scale=2.0, size=twin.nu)
        for a, b in zip(F.calc(x, u, p), G.calc(x, u, q)):
            assert _rel(a, b) <= EQUAL
        va, da = evaluate(F, x, u, p)
        vb, db = evaluate(G, x, u, q)
        assert F.dt == G.dt  # the compiled problem sets F.dt from the rows (functions_at)
        for name in ("Fz", "Lz", "Lzz"):
            assert _rel(getattr(da, name), getattr(db, name)) <= EQUAL, name


@pytest.mark.parametrize("phase", ["swing", "settle"])
def test_time_step_sensitivities_match_finite_differences(problem, phase) -> None:
    knot, _ = _pair(problem, phase)
    F = knot.structure.functions()
    p = knot.parameter_vector()
    slot = F.params.slots[TIME_STEP][0]
    model = problem.robot.model
    rng = np.random.default_rng(5)
    eps = 1e-6
    for _ in range(3):
        x = random_state(problem.robot, rng)
        u = rng.normal(scale=2.0, size=knot.structure.nu)
        for dt in (0.02, 0.037):
            p[slot] = dt
            fdt, ldt = time_step_sensitivities(F, x, u, p)
            x0 = np.asarray(F.calc(x, u, p)[0], float).ravel()
            out = []
            for sign in (1.0, -1.0):
                pp = p.copy()
                pp[slot] = dt + sign * eps
                res = F.calc(x, u, pp)
                out.append((state_minus(model, x0, np.asarray(res[0], float).ravel()),
                            float(res[1])))
            assert _rel(fdt, (out[0][0] - out[1][0]) / (2 * eps)) <= FD_TOL
            assert _rel(ldt, (out[0][1] - out[1][1]) / (2 * eps)) <= FD_TOL


def test_impulse_knots_refuse_a_free_step(problem) -> None:
    impulse = next(k.structure for k in problem.knots if k.kind == "impulse")
    with pytest.raises(ValueError, match="an impulse has no duration"):
        FreeDtKnotModel(impulse.model, impulse.dynamics, list(impulse.costs), kind="impulse")
