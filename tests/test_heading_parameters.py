"""Sole headings as knot parameters: a turning walk compiles the structures of a straight one.

Oracles and tolerances:
- a turning four-step walk of the tiny biped (the swing sole turns 0.25, 0.50, 0.75, 1.00
  rad) and the same walk without turning have the same number of knot structures, the same
  structure keys (the compile-cache key, :func:`rh5opt.knots.compiled.structure_key`) knot
  by knot, and differ only in the ``.yaw`` parameters (and the tracked placements' rotations);
- a contact residual with the heading as the parameter ψ equals, in value and every
  derivative block, the same residual with its surface frame fixed at ``Rz(ψ)`` (the
  representation before headings became parameters), to 1e-12 relative, on random states;
  at ψ = 0 it equals the world-aligned residual exactly.

Run time: < 5 s (no solve; two symbolic builds of one tiny knot).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from rh5opt.case.schema import load_case
from rh5opt.knots import (Contact, ContactDynamics, CoPResidual, Cost, FrictionConeResidual,
                          KnotModel, QuadraticBarrier, evaluate_knot)
from rh5opt.knots import compiled as structure_cache
from rh5opt.phases import yaw_rotation

from .knot_checks import random_state

TINY = Path(__file__).parent / "data" / "tiny-biped.toml"
YAWS = (0.25, 0.50, 0.75, 1.00)


def four_steps(tmp_path: Path, yaws) -> Path:
    """The tiny biped's case with four steps (right first) turning by ``yaws``."""
    head = TINY.read_text().split("[[phases]]")[0].replace(
        'name = "tiny_biped.urdf"', f'name = "{TINY.parent / "tiny_biped.urdf"}"')
    phases = ['[[phases]]\nkind = "double"\nknots = 2\ndt = 0.03\n']
    for i, yaw in enumerate(yaws):
        foot = ("right", "left")[i % 2]
        phases.append(f'[[phases]]\nkind = "step"\nswing = "{foot}"\nknots = 2\ndt = 0.03\n'
                      f'length = 0.05\nheight = 0.02\nyaw = {yaw}\n')
        phases.append(f'[[phases]]\nkind = "impulse"\nfeet = ["{foot}"]\n')
        phases.append('[[phases]]\nkind = "double"\nknots = 2\ndt = 0.03\n')
    path = tmp_path / f"tiny-{'turn' if any(yaws) else 'straight'}.toml"
    path.write_text(head + "\n".join(phases))
    return path


def test_a_turning_walk_shares_the_structures_of_a_straight_one(tmp_path):
    turning = load_case(four_steps(tmp_path, YAWS)).build()
    straight = load_case(four_steps(tmp_path, (0.0,) * 4)).build()
    assert len(turning.structures()) == len(straight.structures()) == 6
    keys = [structure_cache.structure_key(k.structure) for k in turning.all_knots]
    assert keys == [structure_cache.structure_key(k.structure) for k in straight.all_knots]
    assert len(set(keys)) == 6
    headings = set()
    for kt, ks in zip(turning.all_knots, straight.all_knots):
        assert kt.params.keys() == ks.params.keys()
        for name, value in kt.params.items():
            if name.endswith(".yaw"):
                foot = name.split(".")[0].split("_")[1]
                assert value == pytest.approx([kt.headings[foot]], abs=1e-15)
                assert ks.params[name] == 0.0
                headings.add(round(float(value[0]), 12))
            elif not name.startswith("track_"):
                np.testing.assert_array_equal(value, ks.params[name])
    # the soles stand at 0, 0.25 (right), 0.5 (left), 1.0 (right), 1.5 (left) on the way
    assert headings == {0.0, 0.25, 0.5, 1.0, 1.5}


def _knot(robot, residuals) -> KnotModel:
    contacts = [Contact(f, s, 6, "local_world_aligned", (0.0, 40.0))
                for f, s in zip(("left", "right"), robot.soles)]
    costs = [Cost(name, r, QuadraticBarrier(r.lb, r.ub), 100.0) for name, r in residuals]
    return KnotModel(robot.model, ContactDynamics(contacts, robot.nu), costs, dt=0.03)


def test_the_heading_parameter_turns_the_rows_as_a_fixed_surface_frame():
    case = load_case(TINY)
    robot = case.build().robot
    size = tuple(robot.foot_size)
    psi = 0.7
    param = _knot(robot, [("friction_left", FrictionConeResidual("left", yaw_parameter=True)),
                          ("cop_left", CoPResidual("left", size, yaw_parameter=True))])
    fixed = _knot(robot, [("friction_left", FrictionConeResidual("left", rotation=yaw_rotation(psi))),
                          ("cop_left", CoPResidual("left", size, rotation=yaw_rotation(psi)))])
    aligned = _knot(robot, [("friction_left", FrictionConeResidual("left")),
                            ("cop_left", CoPResidual("left", size))])
    assert param.param_layout.slots.keys() >= {"friction_left.yaw", "cop_left.yaw"}
    turned = param.parameter_vector({"friction_left.yaw": [psi], "cop_left.yaw": [psi]})
    zero = param.parameter_vector()
    rng = np.random.default_rng(3)
    for _ in range(3):
        x = random_state(robot, rng)
        u = rng.normal(scale=5.0, size=param.nu)
        for p, reference, exact in ((turned, fixed, False), (zero, aligned, True)):
            val, der = evaluate_knot(param, x, u, p)
            ref_val, ref_der = evaluate_knot(reference, x, u, reference.parameter_vector())
            pairs = [(val.cost, ref_val.cost), (val.costs, ref_val.costs),
                     (der.Lz, ref_der.Lz), (der.Lzz, ref_der.Lzz), (der.Fz, ref_der.Fz)]
            assert abs(float(ref_val.cost)) > 1.0    # the barriers are active here
            for a, b in pairs:
                a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
                if exact:
                    np.testing.assert_array_equal(a, b)
                else:
                    np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * np.max(np.abs(b)))
