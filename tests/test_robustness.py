"""Two small members of the hard-constraint robustness suite (``rh5opt bench robustness``).

The tiny biped's step, straight and turning by 0.3 rad, each solved with hard constraints by
the DDP core (augmented Lagrangian over box-FDDP) and by Ipopt. Oracle: Ipopt's optimum of
the same constrained problem; the DDP core must converge to its cost within
``robustness.COST_RTOL`` (1e-6 relative) with every violation within the case's tolerance
(1e-6), and the table must show both rows as agreeing. Also: the full family is generated
from valid case edits (each member's case builds).

Run time (warm compile cache): ~35 s on a loaded 2-core machine (two hard DDP and two Ipopt
solves of the tiny biped).
"""

from __future__ import annotations

from pathlib import Path

import pytest

from rh5opt.case.schema import load_case
from rh5opt.study import robustness

DATA = Path(__file__).parent / "data"


@pytest.mark.parametrize("member", robustness.small_members(DATA), ids=lambda m: m.name)
def test_a_small_member_agrees_with_ipopt(member):
    row = robustness.run_member(member)
    assert row.ipopt_status == "converged"
    assert row.ddp_status == "converged", row.ddp_message
    assert row.cost_difference <= robustness.COST_RTOL
    assert row.max_violation <= row.tolerance == 1e-6
    assert row.agrees is True
    table = robustness.format_table([row])
    assert member.name in table and "1 of 1 members where Ipopt converged agree" in table


def test_every_member_of_the_family_is_a_valid_case():
    names = set()
    for member in robustness.members():
        case = load_case(member.case).with_overrides(member.overrides)
        assert case.count == 1 and case.solver.hard
        names.add(member.name)
    assert len(names) == len(robustness.members()) >= 20
    assert {"turn-left", "turn-right", "W2-half", "balance", "squats"} <= names
