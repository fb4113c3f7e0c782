"""The world `rh5opt mpc` closes its loop on is the plan's, as `rh5opt simulate`'s: the
declared surfaces stand in the simulated scene (a platform the plan steps onto); and a robot
braced on point contacts beside its soles keeps the plan's footholds by default."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from tests.test_surfaces import PLATFORM, tiny_case


class _Built(Exception):
    pass


def test_the_mpc_simulates_the_surfaces_the_plan_stands_on(tmp_path, monkeypatch) -> None:
    """The tiny biped stepping onto a platform: the simulated model the MPC's loop is built on
    holds the platform (before, only the floor: step-up-platform's sole went through the
    platform under MPC and RH5 fell at 2.5 s, where PD, on the platform, stays up)."""
    import rh5opt.sim.model as sim_model
    from rh5opt.mpc.run import mpc

    seen = {}
    build = sim_model.build_sim_model

    def spy(*args, **kwargs):
        seen["surfaces"] = kwargs.get("surfaces", ())
        build(*args, **kwargs)
        raise _Built

    monkeypatch.setattr(sim_model, "build_sim_model", spy)
    with pytest.raises(_Built):
        mpc(tiny_case(tmp_path, PLATFORM, "platform"), "mujoco", horizon=0.09, hold=0.06,
            pd_baseline=False, write=False, figures=False)
    assert [s.name for s in seen["surfaces"]] == ["platform"]


def _robot(*contacts):
    return SimpleNamespace(contact_frames=tuple(SimpleNamespace(name=n, kind=k) for n, k in contacts))


def test_a_robot_braced_on_a_point_contact_beside_its_soles_keeps_the_plans_footholds() -> None:
    from rh5opt.mpc.run import braced_contacts

    assert braced_contacts(_robot(("left", "surface"), ("right", "surface"), ("hand", "point"))) == ("hand",)
    assert braced_contacts(_robot(("left", "surface"), ("right", "surface"))) == ()
    assert braced_contacts(_robot(*[(f, "point") for f in ("LF", "RF", "LH", "RH")])) == ()


def test_the_loop_runs_on_a_settled_heap() -> None:
    """Inside the loop the setup's objects are frozen out of the cyclic collector (its full
    collections took 39 ms over them), and let back in after, also after an error."""
    import gc

    from rh5opt.mpc.run import settled_heap

    junk = [[i] for i in range(1000)]
    assert gc.get_freeze_count() == 0
    with settled_heap():
        assert gc.get_freeze_count() >= len(junk)
    assert gc.get_freeze_count() == 0
    with pytest.raises(RuntimeError):
        with settled_heap():
            raise RuntimeError("the loop failed")
    assert gc.get_freeze_count() == 0
