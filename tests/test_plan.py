"""The one-call API (rh5opt.solve -> Plan): its arrays against the lower-level results and
Pinocchio, its summary against summary.json, its outputs and its errors.

One solve of the 10-dof tiny biped (tests/data/tiny-biped.toml, a step 3 cm high) by the
API in memory, and the same edited case by ``rh5opt solve`` (the lower-level path) into a
folder; the solver is deterministic, so the two agree to the last bit.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

import rh5opt
from rh5opt.case.schema import CaseError
from rh5opt.cli import main
from rh5opt.results.solution import Solution

TINY = Path(__file__).parent / "data" / "tiny-biped.toml"
EDIT = {"phases[1].height": 0.03, "solver.max_iter": 15}


@pytest.fixture(scope="module")
def plan():
    return rh5opt.solve(TINY, EDIT)


def _cli_solve(tmp_path: Path, capsys) -> tuple[Path, dict, str]:
    """``rh5opt solve`` of the same edits (``--set``), into a folder."""
    out = tmp_path / "out"
    edits = [arg for key, value in EDIT.items() for arg in ("--set", f"{key}={value}")]
    status = main(["solve", str(TINY), *edits, "--out", str(out), "--quiet", "--no-outputs"])
    assert status == 0
    return out, json.loads((out / "summary.json").read_text()), capsys.readouterr().out


def test_the_plan_is_the_lower_level_solution_by_name(plan, tmp_path: Path, capsys) -> None:
    out, summary, printed = _cli_solve(tmp_path, capsys)
    solution = Solution.load(out / "solution.npz")
    robot = plan.robot
    assert plan.converged and summary["converged"] and plan.iterations == summary["iterations"]
    assert plan.cost == summary["cost"]
    nq, nv, nu, K = robot.nq, robot.nv, robot.nu, solution.n_knots
    assert (plan.q.shape, plan.v.shape, plan.tau.shape, plan.com.shape) == ((K, nq), (K, nv), (K - 1, nu), (K, 3))
    assert np.array_equal(plan.times, solution.times)
    assert np.array_equal(plan.q, solution.xs[:, :nq]) and np.array_equal(plan.v, solution.xs[:, nq:])
    assert np.array_equal(plan.tau, solution.us, equal_nan=True)
    assert plan.joint_names == robot.actuated_joints and len(plan.joint_names) == nu
    assert plan.soles == {"left": "left_sole", "right": "right_sole"}
    for i, foot in enumerate(("left", "right")):
        assert plan.wrenches[foot].shape == (K, 6) and plan.forces[foot].shape == (K, 3)
        assert np.array_equal(plan.wrenches[foot], solution.wrenches[:, i], equal_nan=True)
        assert np.array_equal(plan.contacts[foot], solution.contacts[:, i])
        assert np.array_equal(plan.sole_targets[foot], solution.sole_targets[:, i], equal_nan=True)
    assert np.array_equal(plan.com_target, solution.com_targets, equal_nan=True)
    # the tracking errors of summary.json are those of the plan, and the command prints them
    assert plan.summary["tracking"] == summary["tracking"]
    [swing] = summary["tracking"]["swings"]
    assert swing["sole"] == "right_sole" and swing["apex_height_asked_m"] == pytest.approx(0.03, abs=1e-12)
    assert "tracking: right_sole max" in printed and "apex" in printed and "of 30.0 mm asked" in printed


def test_task_space_arrays_match_pinocchio(plan) -> None:
    model = plan.robot.model
    data = model.createData()
    sole_ids = {foot: model.getFrameId(frame) for foot, frame in plan.soles.items()}
    for k, q in enumerate(plan.q):
        assert np.allclose(plan.com[k], pin.centerOfMass(model, data, q), atol=1e-12)
        pin.framesForwardKinematics(model, data, q)
        for foot, fid in sole_ids.items():
            position = data.oMf[fid].translation
            assert np.allclose(plan.sole_positions[foot][k], position, atol=1e-12)
            error = plan.tracking_errors[foot][k]
            target = plan.sole_targets[foot][k]
            assert np.array_equal(np.isnan(error), np.isnan(target))
            if np.isfinite(target).all():
                assert np.allclose(error, position - target, atol=1e-12)
            # CoP of a sole on the floor: p + (-τy, τx, 0) / fz, where the sole presses
            f, tau = plan.wrenches[foot][k, :3], plan.wrenches[foot][k, 3:]
            cop = plan.cops[foot][k]
            if np.isfinite(cop).all():
                expected = position + np.array([-tau[1], tau[0], 0.0]) / f[2]
                assert np.allclose(cop, expected, atol=1e-9)
            else:
                assert not plan.contacts[foot][k] or not f[2] > 0
    right = plan.tracking_errors["right"]
    rows = np.isfinite(right).all(axis=1)
    assert rows.any()
    tracked = plan.summary["tracking"]["targets"]["right_sole"]
    assert tracked["max_error_m"] == pytest.approx(np.linalg.norm(right[rows], axis=1).max(), rel=1e-12)
    assert np.isnan(plan.tracking_errors["com"]).all() == np.isnan(plan.com_target).all()


def test_report_writes_a_result_folder_that_loads_back(plan, tmp_path: Path) -> None:
    folder = plan.report(tmp_path / "r", figures=False)
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["tracking"] == json.loads(json.dumps(plan.summary["tracking"]))
    assert {"solution.npz", "analysis.json", "trajectory_1khz.csv"} <= set(summary["files"])
    again = rh5opt.load(folder)
    assert np.array_equal(again.x, plan.x) and again.summary["tracking"] == summary["tracking"]
    assert np.array_equal(again.wrenches["left"], plan.wrenches["left"], equal_nan=True)
    plan.report(folder, figures=False)  # a second report into the same folder moves the first aside
    assert (folder / "previous_run" / "solution.npz").is_file()


def test_plot_gives_named_figures(plan) -> None:
    figure = plan.plot("task_space")
    assert len(figure.axes) >= 4
    figures = plan.plot("contact_wrenches", "stability_top_view")
    assert list(figures) == ["contact_wrenches", "stability_top_view"]
    with pytest.raises(ValueError, match="unknown figure 'task'.*task_space"):
        plan.plot("task")


def test_a_bad_override_key_lists_the_valid_keys() -> None:
    with pytest.raises(CaseError) as error:
        rh5opt.solve(TINY, {"phases[1].heigth": 0.03})
    message = str(error.value)
    assert "unknown key 'phases[1].heigth'" in message
    assert "did you mean 'phases[1].height'" in message and "'phases[1].length'" in message
    with pytest.raises(CaseError, match="solver.max_iter must be a number"):
        rh5opt.solve(TINY, {"solver.max_iter": "many"})
    with pytest.raises(TypeError, match="overrides must be a mapping"):
        rh5opt.solve(TINY, [("phases[1].height", 0.03)])
    assert main(["solve", "no-such-case", "--quiet"]) == 2


def test_a_bad_set_on_the_command_line_is_a_clear_error(tmp_path: Path, capsys) -> None:
    assert main(["solve", str(TINY), "--set", "phases[1].heigth=0.03", "--out", str(tmp_path / "x")]) == 2
    error = capsys.readouterr().err
    assert error.startswith("rh5opt: error: ") and "did you mean 'phases[1].height'" in error
    assert not (tmp_path / "x").exists()


def test_import_rh5opt_stays_light_and_solve_is_callable_either_way() -> None:
    code = (
        "import sys, rh5opt\n"
        "heavy = [m for m in ('casadi', 'matplotlib', 'rh5opt.pipeline', 'rh5opt.plan', 'rh5opt.case.schema') "
        "if m in sys.modules]\n"
        "assert not heavy, heavy\n"
        "from rh5opt.pipeline import solve_case\n"  # the orchestrator imported first ...
        "import rh5opt.plan\n"
        "assert callable(rh5opt.solve) and rh5opt.solve is rh5opt.plan.solve\n"  # ... the API is the same
        "import inspect\n"
        "assert list(inspect.signature(rh5opt.solve).parameters)[:2] == ['case', 'overrides']\n"
        "assert rh5opt.Plan is rh5opt.plan.Plan and rh5opt.load is rh5opt.plan.load\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_an_animation_shows_itself_inline_in_a_notebook(tmp_path: Path) -> None:
    """Animation._repr_html_ embeds the written file (a notebook shows it without the file)."""
    import base64

    from PIL import Image

    from rh5opt.viz.animate import Animation

    gif = tmp_path / "m.gif"
    Image.new("RGB", (4, 3), "red").save(gif)
    shown = Animation(gif, 1, 10.0, 0.1, (4, 3), "side", ("com",), None, 0.0)._repr_html_()
    assert shown.startswith('<img width="4"') and base64.b64encode(gif.read_bytes()).decode() in shown
    mp4 = tmp_path / "m.mp4"
    mp4.write_bytes(b"not really a video")
    shown = Animation(mp4, 1, 10.0, 0.1, (4, 3), "side", (), "mujoco", 0.0)._repr_html_()
    assert '<video width="8"' in shown and base64.b64encode(b"not really a video").decode() in shown


def test_solve_into_a_folder_gives_the_same_plan(plan, tmp_path: Path) -> None:
    written = rh5opt.solve(TINY, EDIT, out=tmp_path / "run")
    assert written.directory == tmp_path / "run" and (tmp_path / "run" / "figures").is_dir()
    assert np.array_equal(written.x, plan.x) and written.cost == plan.cost
    assert written.summary["tracking"] == json.loads(json.dumps(plan.summary["tracking"]))


def test_a_solve_that_does_not_converge_still_gives_its_plan() -> None:
    stopped = rh5opt.solve(TINY, {"solver.max_iter": 1})
    assert not stopped.converged and stopped.status != "converged" and stopped.iterations == 1
    assert stopped.summary["converged"] is False and stopped.summary["classification"] == "not judged"
    assert "NOT converged" in repr(stopped)
