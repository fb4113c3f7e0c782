"""The 1 kHz file on every joint of the robot, and the mark of a solve that did not converge.

Oracle: Pinocchio's RNEA of the whole (unreduced) RH5 on the plan's knots must reproduce
the planned joints' torques and leave no wrench on the base (the plan is dynamically
consistent to the solver's precision), so the torques it gives the locked joints are the
ones that hold them during the motion.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from rh5opt.results.trajectory import export_trajectory, resample, write_trajectory
from rh5opt.results.whole_robot import inverse_dynamics_residual, whole_robot_solution
from rh5opt.report import robot_of
from rh5opt.results.solution import Solution
from tests.sim_data import walk_short_dir


@pytest.fixture(scope="module")
def walk():
    folder = walk_short_dir()
    solution = Solution.load(folder / "solution.npz")
    return folder, solution, robot_of(solution)


def test_inverse_dynamics_of_the_whole_robot_reproduces_the_plan(walk) -> None:
    _, solution, robot = walk
    whole, full = whole_robot_solution(solution, robot)
    residual = inverse_dynamics_residual(solution, whole, robot.model, full)
    assert residual["base_wrench"] < 1e-8, residual  # N, N·m
    assert residual["planned_torques"] < 1e-8, residual  # N·m
    # The locked joints carry real torques (the arms' weight), not zeros.
    locked = [full.idx_vs[full.getJointId(j)] - 6 for j in robot.locked_posture]
    rows = np.all(np.isfinite(whole.us), axis=1)
    assert np.abs(whole.us[rows][:, locked]).max() > 1.0


def test_locked_torques_hold_the_arms_against_gravity_when_standing_still() -> None:
    """On a motionless plan the inverse dynamics of a locked joint is its gravity torque."""
    from rh5opt.sim.statics import standing_solution
    from tests.sim_data import fixed_arms_robot

    robot = fixed_arms_robot()
    standing = standing_solution(robot, duration=0.3)
    whole, full = whole_robot_solution(standing, robot)
    gravity = pin.computeGeneralizedGravity(full, full.createData(), whole.xs[0, : full.nq])
    for joint in robot.locked_posture:
        column = full.idx_vs[full.getJointId(joint)]
        assert whole.us[0, column - 6] == pytest.approx(gravity[column], abs=1e-9), joint


def test_the_file_holds_every_joint_with_locked_ones_at_their_posture(walk) -> None:
    folder, solution, robot = walk
    with np.load(folder / "trajectory_1khz.npz") as stored:
        names = [str(n) for n in stored["joint_names"]]
        q, v, tau = stored["q"], stored["v"], stored["tau"]
        assert bool(stored["converged"]) and str(stored["status"]) == "converged"
        assert [str(n) for n in stored["actuated_joints"]] == names
    assert len(names) == 32 and set(robot.actuated_joints) < set(names)
    for joint, value in robot.locked_posture.items():
        i = names.index(joint)
        assert np.all(q[:, 7 + i] == value) and np.all(v[:, 6 + i] == 0.0), joint
    # The planned joints are what the reduced resampling gives, to rounding.
    reduced = resample(solution, robot.model, robot.soles, robot.actuated_joints)
    for j, joint in enumerate(robot.actuated_joints):
        i = names.index(joint)
        assert np.allclose(q[:, 7 + i], reduced.q[:, 7 + j], rtol=0, atol=1e-12), joint
        assert np.allclose(v[:, 6 + i], reduced.v[:, 6 + j], rtol=0, atol=1e-12), joint
        assert np.allclose(tau[:, i], reduced.tau[:, j], rtol=0, atol=1e-12), joint
    assert np.allclose(q[:, :7], reduced.q[:, :7], rtol=0, atol=1e-12)
    header = (folder / "trajectory_1khz.csv").read_text().splitlines()[0]
    assert header.startswith("t,q_base_x") and header.count("q_") == 7 + 32


def test_a_solve_that_did_not_converge_is_marked_in_the_file(walk, tmp_path) -> None:
    _, solution, robot = walk
    unconverged = Solution(**{**solution.__dict__, "converged": False, "status": "max_iter"})
    csv_path, npz_path = export_trajectory(unconverged, robot, tmp_path)
    lines = csv_path.read_text().splitlines()
    assert lines[0].startswith("# rh5opt: NOT CONVERGED") and "'max_iter'" in lines[0]
    assert lines[1].startswith("t,q_base_x")
    table = np.loadtxt(csv_path, delimiter=",", skiprows=2)
    with np.load(npz_path) as stored:
        assert not bool(stored["converged"]) and str(stored["status"]) == "max_iter"
        assert table.shape == (stored["t"].shape[0], len(stored["columns"]))
    # A converged solve's file starts with the column names, as before.
    converged_csv, _ = write_trajectory(resample(solution, robot.model, robot.soles), tmp_path / "c.csv",
                                        tmp_path / "c.npz", case="x")
    assert converged_csv.read_text().startswith("t,q_base_x")
