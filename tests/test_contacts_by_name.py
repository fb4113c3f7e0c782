"""Contacts by name (issue 23): a robot declares point and surface contacts; the biped's soles
are two surfaces; the example-robot-data quadrupeds stand on four point feet.

Oracles: example-robot-data's own models posed by Pinocchio directly (feet heights at the
reference configuration ``standing``); positions to 1e-12 m (the same floating-point
computation done two ways).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from rh5opt import load_robot
from rh5opt.robot import ContactFrame

DATA = Path(__file__).resolve().parent / "data"
TINY = DATA / "tiny_biped.urdf"
FEET = {"anymal": ("LF_FOOT", "RF_FOOT", "LH_FOOT", "RH_FOOT"),
        "solo12": ("FL_FOOT", "FR_FOOT", "HL_FOOT", "HR_FOOT"),
        "go2": ("FL_foot", "FR_foot", "RL_foot", "RR_foot")}


def heights(model, q, frames):
    data = model.createData()
    pin.framesForwardKinematics(model, data, q)
    return np.array([data.oMf[model.getFrameId(f)].translation[2] for f in frames])


@pytest.mark.parametrize("name", sorted(FEET))
def test_quadrupeds_stand_on_four_point_feet(name):
    erd = pytest.importorskip("example_robot_data")
    robot = load_robot(name)
    assert robot.contact_names == FEET[name]
    assert all(c.kind == "point" and c.dim == 3 and c.size is None and c.frame == c.name
               for c in robot.contact_frames)
    assert robot.soles is None and robot.foot_size is None
    reference = erd.load(name)
    standing = np.array(reference.model.referenceConfigurations["standing"])
    # nominal posture: the reference configuration, the base moved down by the feet's height
    lift = heights(reference.model, standing, FEET[name])
    np.testing.assert_array_equal(robot.q0[7:], standing[7:])
    np.testing.assert_array_equal(robot.q0[3:7], [0, 0, 0, 1])
    assert abs(robot.q0[2] - (standing[2] - lift.mean())) <= 1e-12
    np.testing.assert_allclose(heights(robot.model, robot.q0, FEET[name]), 0.0, atol=1e-12)


def test_biped_soles_are_two_surface_contacts():
    robot = load_robot("rh5", variant="fixed-arms")
    assert robot.contact_names == ("left", "right")
    left, right = robot.contact_frames
    assert (left.frame, right.frame) == robot.soles
    assert left.kind == right.kind == "surface" and left.dim == 6
    assert left.size == right.size == robot.foot_size == (0.20, 0.08)
    assert left.mu is None


def test_declared_point_contacts_on_a_urdf():
    robot = load_robot(TINY, contacts=[{"frame": "left_sole", "mu": 0.5},
                                       {"name": "r", "frame": "right_sole"}])
    assert robot.contact_names == ("left_sole", "r")
    assert robot.contact("left_sole").mu == 0.5 and robot.contact("r").kind == "point"
    np.testing.assert_allclose(heights(robot.model, robot.q0, ["left_sole", "right_sole"]),
                               0.0, atol=1e-12)


def test_bad_contact_declarations():
    with pytest.raises(ValueError, match="a point contact has no CoP rectangle"):
        ContactFrame("foot", "left_sole", "point", size=(0.1, 0.05))
    with pytest.raises(ValueError, match="surface contact needs its size"):
        ContactFrame("foot", "left_sole", "surface")
    with pytest.raises(ValueError, match="contact kind"):
        ContactFrame("foot", "left_sole", "line")
    with pytest.raises(ValueError, match="mu must be a positive"):
        ContactFrame("foot", "left_sole", mu=0.0)
    with pytest.raises(ValueError, match="contact frame 'left_sol'.*left_sole"):
        load_robot(TINY, contacts=[{"frame": "left_sol"}])
    with pytest.raises(ValueError, match="declares the contact 'a' twice"):
        load_robot(TINY, contacts=[{"name": "a", "frame": "left_sole"},
                                   {"name": "a", "frame": "right_sole"}])
    robot = load_robot(TINY, contacts=[{"frame": "left_sole"}])
    with pytest.raises(ValueError, match="unknown contact 'knee'.*its frames: .*left_sole"):
        robot.contact("knee")


def test_info_lists_the_contacts(capsys):
    from rh5opt.cli import main

    assert main(["info", "anymal"]) == 0
    out = capsys.readouterr().out
    assert "contacts    LF_FOOT (point), RF_FOOT (point), LH_FOOT (point), RH_FOOT (point)" in out
    assert main(["info", "rh5", "--variant", "fixed-arms"]) == 0
    out = capsys.readouterr().out
    assert "contacts    left (surface on FL_SupportCenter), right (surface on FR_SupportCenter)" in out


def test_a_contact_offset_from_its_frame_gets_a_frame_of_its_own():
    """``offset`` puts the contact point at [x, y, z] m in the frame's axes: the model gains
    the frame ``<name>_contact`` there (on the same joint, 1e-15 m from the offset point at
    every configuration), the contact stands on it, and the frames of the model loaded
    without the offset are unchanged (a copy, not the cached model)."""
    offset = (0.01, -0.02, 0.03)
    contacts = [ContactFrame("left", "left_sole", "surface", (0.1, 0.05)),
                {"name": "heel", "frame": "right_sole", "kind": "point", "offset": offset}]
    robot = load_robot(str(TINY), soles=("left_sole", "right_sole"), foot_size=(0.1, 0.05),
                       contacts=contacts)
    assert [c.frame for c in robot.contact_frames] == ["left_sole", "heel_contact"]
    plain = load_robot(str(TINY), soles=("left_sole", "right_sole"), foot_size=(0.1, 0.05))
    assert not plain.model.existFrame("heel_contact")
    model, data = robot.model, robot.model.createData()
    for _ in range(3):
        q = pin.randomConfiguration(model, -np.ones(model.nq), np.ones(model.nq))
        pin.framesForwardKinematics(model, data, q)
        sole = data.oMf[model.getFrameId("right_sole")]
        point = data.oMf[model.getFrameId("heel_contact")].translation
        np.testing.assert_allclose(point, sole.act(np.array(offset)), rtol=0, atol=1e-15)
    # the whole robot's model (the URDF's, for the 1 kHz file) gains the frame the same way
    from rh5opt.results.whole_robot import with_frames_of

    full = with_frames_of(plain.model, model, ["heel_contact", "left_sole"])
    assert full.existFrame("heel_contact") and not plain.model.existFrame("heel_contact")
    full_data = full.createData()
    pin.framesForwardKinematics(full, full_data, q)
    np.testing.assert_allclose(full_data.oMf[full.getFrameId("heel_contact")].translation,
                               point, rtol=0, atol=1e-15)
