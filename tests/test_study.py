"""`rh5opt study`: grids, Table 5.4's definition, local pool vs Dask, interruption, bad input.

The studies here solve shortened vertical jumps (4 ground and 4 recovery knots, a flight of
9–13 knots, at most 3 iterations): what is tested is the study machinery, not the jumps.
Most of their time is the symbolic build of the knot functions in each worker (~10 s).
Resuming and interruption use the tiny biped (tests/data/tiny-biped.toml, 3 iterations);
the interruptions stop the study at a known place through the handshake of
:func:`rh5opt.study.worker.gate`, never a time window. The cells of a record are checked
against values computed by hand for a made-up tiny-biped motion.
"""

from __future__ import annotations

from dataclasses import replace

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from distributed import LocalCluster

from rh5opt.cli import main
from rh5opt.results.solution import Solution
from rh5opt.study import Axis, grid_study, parse_vary, run_study, table_5_4
from rh5opt.study.grid import parse_set
from rh5opt.study.records import without_run
from rh5opt.study.runner import LOG, POINTS_DIR

TINY = {"phases[0].knots": 4, "phases[3].knots": 4, "solver.max_iter": 3}
TINY_ARGS = [a for k, v in TINY.items() for a in ("--set", f"{k}={v}")]


def _tiny_study(heights):
    return grid_study("J1", [Axis(("phases[1].height",), tuple(heights))], TINY)


def _events(out: Path, kind: str) -> list[dict]:
    lines = (out / LOG).read_text().splitlines()
    return [e for e in map(json.loads, lines) if e["event"] == kind]


# --- grids ---------------------------------------------------------------------------------

def test_ranges_include_both_ends_and_lists_take_toml_values():
    assert parse_vary("phases[1].height=0.05:0.30:0.05").values == (0.05, 0.1, 0.15, 0.2, 0.25, 0.3)
    assert parse_vary("phases[0].knots=20:40:10").values == (20, 30, 40)
    assert parse_vary("a=0:1:0.3").values == (0.0, 0.3, 0.6, 0.9)        # 1 is not reached
    assert parse_vary("a=0.3:0.1:-0.1").values == (0.3, 0.2, 0.1)
    assert parse_vary("phases[1].length=0.1,0.2").values == (0.1, 0.2)
    assert parse_vary("solver.name=fddp,box-fddp").values == ("fddp", "box-fddp")
    assert parse_vary("phases[3].com=[0.1,0,0],[0.2,0,0]").values == ([0.1, 0, 0], [0.2, 0, 0])
    tied = parse_vary("phases[1].length,phases[3].com[0]=0.1:0.2:0.1")
    assert tied.keys == ("phases[1].length", "phases[3].com[0]") and tied.values == (0.1, 0.2)
    assert parse_set("solver.max_iter=7") == ("solver.max_iter", 7)


@pytest.mark.parametrize("text, message", [
    ("phases[1].height=0.3:0.05:0.05", "is empty"),
    ("phases[1].height=0:1:0", "step 0"),
    ("phases[1].height=0:1", "start:stop:step"),
    ("phases[1].height=", "no values"),
    ("phases[1].height", "KEY=VALUES"),
    ("phases[1].height=0.1,0.1", "listed twice"),
    ("a,a=1,2", "named twice"),
    ("phases[1=1", "malformed key path"),
])
def test_bad_axes_are_named(text, message):
    with pytest.raises(ValueError, match=message):
        parse_vary(text)


def test_grid_points_are_the_product_with_the_first_axis_slowest():
    study = grid_study("J2", [parse_vary("phases[1].height=0.05,0.1"),
                              parse_vary("phases[1].length,phases[3].com[0]=0.1,0.2,0.3")])
    assert len(study.points) == 6
    assert [p.params for p in study.points[:3]] == [
        {"phases[1].height": 0.05, "phases[1].length,phases[3].com[0]": v} for v in (0.1, 0.2, 0.3)]
    last = study.points[-1].case
    assert last.get("phases[1].height") == 0.1 and last.get("phases[3].com") == [0.3, 0.0, 0.0]
    with pytest.raises(ValueError, match="varied twice"):
        grid_study("J2", [parse_vary("phases[1].height=0.1"), parse_vary("phases[1].height=0.2")])
    with pytest.raises(ValueError, match="both varied"):
        grid_study("J2", [parse_vary("solver.max_iter=1,2")], {"solver.max_iter": 3})


# --- Table 5.4 -------------------------------------------------------------------------------

def test_table_5_4_has_the_thesis_rows_and_cells():
    study = table_5_4()
    assert [p.label for p in study.points] == [
        "h = 1 cm", "h = 5 cm", "h = 10 cm", "h = 20 cm", "h = 30 cm",
        "l = 10 cm", "l = 20 cm", "l = 30 cm", "l = 40 cm", "l = 50 cm", "l = 60 cm"]
    velocity = [p.thesis["velocity"] for p in study.points]
    assert velocity == ["✓", "✗ 3", "✗ 3", "✗ 5", "✗ 7"] + ["✗ 7"] * 5 + ["✗ 7"]
    torque = [p.thesis["torque"] for p in study.points]
    assert torque == ["✓", "✓"] + ["(✓)"] * 8 + ["✗ 5"]
    assert all(p.thesis["position"] == "✓" for p in study.points)
    for point in study.points[:5]:                       # J1: the flight time of h
        h = point.params["h"]
        flight = sum(1 for k in point.case.build().knots if k.kind == "running" and not k.contacts)
        assert flight == round(2 * math.sqrt(2 * h / 9.81) / 0.01)
        assert point.case.name == "jump-vertical" and point.case.get("phases[1].length") == 0.0
    for point in study.points[5:10]:                     # J2: the landing CoM moves with l
        l = point.params["l"]
        assert point.case.get("phases[1].length") == l and point.case.get("phases[3].com") == [l, 0, 0]
        assert point.case.get("phases[1].height") == 0.10
    j3 = study.points[10]
    from rh5opt.case.schema import load_case
    assert j3.case.data == load_case("J3").set("solver.hard", False).data and j3.case.count == 3
    # the shipped cases default to hard constraints; the thesis's table is the penalized one
    assert load_case("J1").solver.hard and not any(p.case.solver.hard for p in study.points)
    # the structure code does not depend on h, l or the knot counts: one warm-up suffices
    assert len({p.structure_signature() for p in study.points[:10]}) == 1
    heavier = study.points[0].case.set("costs.ctrl", 1.0)
    assert heavier.data != study.points[0].case.data
    assert len({p.id for p in study.points}) == 11
    # J2's [mpc] table is read by the MPC alone: the offline point keeps its id and signature
    j2 = study.points[5]
    assert "mpc" in j2.case.data
    off = replace(j2, case=j2.case.set("mpc.box_qp_while_infeasible", False))
    assert off.case.data != j2.case.data
    assert (off.id, off.structure_signature()) == (j2.id, j2.structure_signature())
    # another solver, another result: another id
    assert table_5_4(solver="ipopt").points[0].id != study.points[0].id
    with pytest.raises(ValueError, match=r"unknown solver 'crocoddyl'.*'fddp', 'ipopt'"):
        table_5_4(solver="crocoddyl")


# --- running -----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def local_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("study-local")
    return run_study(_tiny_study((0.01, 0.02)), out, workers=2, progress=False)


def test_a_local_study_writes_every_output(local_run):
    out = local_run.out
    assert local_run.complete and len(local_run.solved) == 2
    data = json.loads((out / "study.json").read_text())
    assert data["complete"] and data["finished"] == 2 and len(data["records"]) == 2
    for record in data["records"]:
        for key in ("params", "status", "converged", "cost", "iterations", "limits"):
            assert key in record, key
        assert set(record["limits"]) == {"position", "torque", "velocity"}
        assert record["status"] == "max_iter" and record["converged"] is False
        assert record["iterations"] == 3
        folder = out / record["dir"]
        summary = json.loads((folder / "summary.json").read_text())
        assert summary["cost"] == record["cost"]
        solution = Solution.load(folder / "solution.npz")
        # h = 0.01: 4 + 9 + 1 + 4 knots, h = 0.02: 4 + 13 + 1 + 4
        assert solution.n_knots == 4 + round(2 * math.sqrt(2 * record["params"]["phases[1].height"]
                                                            / 9.81) / 0.01) + 1 + 4
    assert [r["params"]["phases[1].height"] for r in data["records"]] == [0.01, 0.02]
    rows = (out / "study.csv").read_text().splitlines()
    assert len(rows) == 3 and "phases[1].height" in rows[0]
    assert "| 0.01 |" in (out / "study.md").read_text()
    assert (out / "study_limits.png").stat().st_size > 0
    assert len(_events(out, "finished")) == 2


def test_dask_local_cluster_gives_the_same_records(local_run, tmp_path):
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        dask_run = run_study(_tiny_study((0.01, 0.02)), tmp_path, scheduler=cluster.scheduler_address,
                             progress=False, figure=False)
    assert dask_run.backend.startswith("the Dask scheduler")
    for point in dask_run.study.points:
        ours, theirs = local_run.records[point.id], dask_run.records[point.id]
        assert without_run(ours) == without_run(theirs)
        assert ours["run"]["worker"] != theirs["run"]["worker"]
        a = Solution.load(local_run.out / ours["dir"] / "solution.npz")
        b = Solution.load(tmp_path / theirs["dir"] / "solution.npz")
        assert np.array_equal(a.xs, b.xs) and np.array_equal(a.us, b.us, equal_nan=True)


def test_a_rerun_skips_finished_points(local_run):
    out = local_run.out
    before = {p: (out / POINTS_DIR / f"{p}.json").stat().st_mtime_ns for p in local_run.records}
    # the same problems in another order, as another study: recognized by their ids
    study = grid_study("J1", [Axis(("phases[1].height",), (0.02, 0.01))], TINY, name="again")
    again = run_study(study, out, workers=2, progress=False, figure=False)
    assert again.solved == [] and sorted(again.skipped) == sorted(local_run.records)
    assert {p: (out / POINTS_DIR / f"{p}.json").stat().st_mtime_ns for p in before} == before
    assert len(_events(out, "finished")) == 2
    data = json.loads((out / "study.json").read_text())
    assert data["name"] == "again" and data["complete"]
    assert [(r["index"], r["params"]["phases[1].height"]) for r in data["records"]] == [(0, 0.02), (1, 0.01)]


# --- resume: which finished points are reused ---------------------------------------------

TINY_BIPED = Path(__file__).resolve().parent / "data" / "tiny-biped.toml"
BIPED_ARGS = ["study", str(TINY_BIPED), "--vary", "phases[1].length=0.04,0.05",
              "--set", "solver.max_iter=3", "--workers", "1", "--no-figure"]


def _biped_study():
    return grid_study(str(TINY_BIPED), [Axis(("phases[1].length",), (0.04, 0.05))],
                      {"solver.max_iter": 3})


def _edit_record(out: Path, point_id: str, edit) -> None:
    path = out / POINTS_DIR / f"{point_id}.json"
    record = json.loads(path.read_text())
    edit(record)
    path.write_text(json.dumps(record, ensure_ascii=False))


def test_a_rerun_solves_again_what_another_version_or_other_settings_solved(tmp_path, capsys,
                                                                            monkeypatch):
    from rh5opt.study import provenance
    from rh5opt.study.provenance import NO_PRODUCER, OTHER_CODE, code_digest

    study = _biped_study()
    a, b = (p.id for p in study.points)
    first = run_study(study, tmp_path, workers=1, progress=False, figure=False)
    assert sorted(first.solved) == sorted([a, b]) and first.stale == {}
    made_by = first.records[a]["producer"]
    assert made_by["code"] == code_digest() and len(made_by["code"]) == 64
    assert made_by["settings"]["solver"] == "fddp"
    assert made_by["settings"]["case_solver"] == {"max_iter": 3}
    # point a as if solved by another rh5opt; point b as written before records had a producer
    _edit_record(tmp_path, a, lambda r: r["producer"].update(code="0" * 64))
    _edit_record(tmp_path, b, lambda r: r.pop("producer"))
    capsys.readouterr()
    second = run_study(study, tmp_path, workers=1, progress=True, figure=False)
    err = capsys.readouterr().err
    assert sorted(second.solved) == sorted([a, b])
    assert second.stale == {OTHER_CODE: [a], NO_PRODUCER: [b]}
    assert ("1 point re-solved: solved by another rh5opt version: phases[1].length=0.04"
            in err), err
    assert ("1 point re-solved: recorded by an older rh5opt that did not record its code "
            "version: phases[1].length=0.05" in err), err
    assert _events(tmp_path, "start")[-1]["stale"] == {OTHER_CODE: 1, NO_PRODUCER: 1}
    # the same code and settings: both reused, nothing said
    before = {p: (tmp_path / POINTS_DIR / f"{p}.json").read_bytes() for p in (a, b)}
    third = run_study(study, tmp_path, workers=1, progress=True, figure=False)
    assert third.solved == [] and sorted(third.skipped) == sorted([a, b]) and third.stale == {}
    assert "re-solved" not in capsys.readouterr().err
    assert {p: (tmp_path / POINTS_DIR / f"{p}.json").read_bytes() for p in (a, b)} == before
    # the robot behind the case changed (an edited URDF): same ids, solved again
    monkeypatch.setattr(provenance, "robot_digest", lambda robot: "an edited robot")
    fourth = run_study(study, tmp_path, workers=1, progress=True, figure=False)
    assert sorted(fourth.solved) == sorted([a, b])
    assert fourth.stale == {"solved with other settings (robot)": [a, b]}
    assert "2 points re-solved: solved with other settings (robot): phases[1].length=0.04, " \
           "phases[1].length=0.05" in capsys.readouterr().err
    assert len(_events(tmp_path, "finished")) == 6


def _start_gated(args: list[str], gate: Path) -> subprocess.Popen:
    """``rh5opt`` with ``args`` in a new process group, stopping at every gate of
    :func:`rh5opt.study.worker.gate` in the folder ``gate``."""
    from rh5opt.study.worker import GATE_ENV

    gate.mkdir()
    command = [sys.executable, "-c", "import sys; from rh5opt.cli import main; "
               "sys.exit(main(sys.argv[1:]))", *args]
    return subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, GATE_ENV: str(gate)}, start_new_session=True)


def _hold(proc: subprocess.Popen, gate: Path, stage: str, nth: int, ready=lambda: True) -> str:
    """Let the study in ``proc`` pass every gate until the ``nth`` point to reach ``stage``
    (1-based) announces it; keep that one closed and, once ``ready()`` holds, return its
    point id. A handshake: the study cannot move past the held gate."""
    deadline = time.monotonic() + 600      # a guard against a hung study, not a margin
    reached: list[str] = []
    held = None
    while time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()
        for announce in sorted(p for p in gate.iterdir() if not p.name.endswith(".go")):
            kind, point = announce.name.split("-", 1)
            if kind == stage and point not in reached:
                reached.append(point)
            if kind == stage and len(reached) >= nth and point == reached[nth - 1]:
                held = point
            else:
                announce.with_name(announce.name + ".go").touch()
        if held is not None and ready():
            return held
        time.sleep(0.005)
    raise AssertionError(f"the study never reached gate {stage!r} of a point {nth} times")


def test_a_terminated_study_keeps_its_points_and_a_rerun_solves_each_point_once(tmp_path,
                                                                               monkeypatch):
    from rh5opt.study.worker import GATE_ENV

    out = tmp_path / "out"
    args = [*BIPED_ARGS, "--out", str(out)]
    proc = _start_gated(args, tmp_path / "gate")
    # SIGTERM while the second point is being solved and after the first one is written
    held = _hold(proc, tmp_path / "gate", "solve", 2,
                 ready=lambda: (out / LOG).exists() and bool(_events(out, "finished")))
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "run the same command again" in err
    first = {e["id"] for e in _events(out, "finished")}
    assert len(first) == 1 and held not in first
    kept = {i: (out / POINTS_DIR / f"{i}.json").read_bytes() for i in first}
    data = json.loads((out / "study.json").read_text())
    assert data["complete"] is False and data["finished"] == len(first)
    assert not [p for p in (out / POINTS_DIR).rglob("*") if ".tmp" in p.name]

    monkeypatch.delenv(GATE_ENV, raising=False)
    assert main(args + ["--quiet"]) == 1          # every point finished; none converged (3 it)
    finished = [e["id"] for e in _events(out, "finished")]
    assert len(finished) == 2 and len(set(finished)) == 2 and finished[-1] == held
    assert _events(out, "start")[-1]["todo"] == 1
    assert {i: (out / POINTS_DIR / f"{i}.json").read_bytes() for i in first} == kept
    assert json.loads((out / "study.json").read_text())["complete"] is True


@pytest.mark.parametrize("stage", ["solve", "record"])
def test_a_study_killed_by_sigkill_solves_the_killed_point_again(tmp_path, monkeypatch, stage):
    """``kill -9`` of the study and its workers while the second point is solved, or after
    its files are written but before its record: the rerun solves that point again and
    reuses the first, whose record is untouched."""
    from rh5opt.study.worker import GATE_ENV

    out = tmp_path / "out"
    args = [*BIPED_ARGS, "--out", str(out)]
    proc = _start_gated(args, tmp_path / "gate")
    held = _hold(proc, tmp_path / "gate", stage, 2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=120)
    assert proc.returncode == -signal.SIGKILL
    (done,) = [e["id"] for e in _events(out, "finished")]
    assert done != held and (out / POINTS_DIR / f"{done}.json").is_file()
    assert not (out / POINTS_DIR / f"{held}.json").exists()
    # after "record", the held point's files are there without its record: not finished
    assert (out / POINTS_DIR / held / "solution.npz").is_file() == (stage == "record")
    kept = (out / POINTS_DIR / f"{done}.json").read_bytes()

    monkeypatch.delenv(GATE_ENV, raising=False)
    assert main(args + ["--quiet"]) == 1
    assert [e["id"] for e in _events(out, "finished")] == [done, held]
    assert _events(out, "start")[-1]["todo"] == 1
    assert (out / POINTS_DIR / f"{done}.json").read_bytes() == kept
    record = json.loads((out / POINTS_DIR / f"{held}.json").read_text())
    summary = json.loads((out / POINTS_DIR / held / "summary.json").read_text())
    assert record["run"]["finished_at"] and summary["cost"] == record["cost"]
    assert json.loads((out / "study.json").read_text())["complete"] is True


def test_a_point_killed_while_solved_again_leaves_no_record_of_its_earlier_solve(tmp_path,
                                                                                 monkeypatch):
    """--retry-failed solves a failed point again; ``kill -9`` after its new files are
    written: its earlier record must be gone (else the next run would take the old record
    beside the new files), and the next run solves it again."""
    from rh5opt.study.worker import GATE_ENV

    out = tmp_path / "out"
    args = [*BIPED_ARGS, "--out", str(out)]
    monkeypatch.delenv(GATE_ENV, raising=False)
    assert main(args + ["--quiet"]) == 1
    a, b = (p.id for p in _biped_study().points)
    _edit_record(out, b, lambda r: r.update(status="failed"))      # same code, same settings
    proc = _start_gated([*args, "--retry-failed"], tmp_path / "gate")
    assert _hold(proc, tmp_path / "gate", "record", 1) == b
    os.killpg(proc.pid, signal.SIGKILL)
    proc.communicate(timeout=120)
    assert (out / POINTS_DIR / b / "solution.npz").is_file()
    assert not (out / POINTS_DIR / f"{b}.json").exists()
    assert main(args + ["--quiet"]) == 1
    assert [e["id"] for e in _events(out, "finished")][-1] == b
    assert _events(out, "start")[-1]["todo"] == 1
    assert json.loads((out / POINTS_DIR / f"{b}.json").read_text())["status"] == "max_iter"


# --- the cells of a record, against values computed by hand ---------------------------------

def _known_biped_solution():
    """A made-up motion of the tiny biped (6 joints: yaw, roll, pitch with |q| ≤ 1,
    |v| ≤ 10, |τ| ≤ 150; slide x, y, z with |q| ≤ 0.1, |v| ≤ 2, |τ| ≤ 400) on 7 knots:
    contact knots at t = 0, 0.03, 0.06, an impulse at 0.09 (knot 3, the state after the
    impact is knot 4), contact knots at 0.09 and 0.12, the terminal knot at 0.15."""
    from rh5opt.case.schema import load_case

    case = load_case(TINY_BIPED)
    robot = case.robot()
    kinds = ["contact", "contact", "contact", "impulse", "contact", "contact", "terminal"]
    times = [0.0, 0.03, 0.06, 0.09, 0.09, 0.12, 0.15]
    xs = np.tile(robot.x0, (7, 1))
    q, v = 7, 13 + 6                    # the first joint's column in x = (q (13), v (12))
    xs[5, q + 5] = 0.13                 # right_slide_z: 0.03 beyond its upper bound 0.1
    xs[2, v + 0] = 15.0                 # left_hip_yaw: 1.5 x its limit, before the impact
    xs[1, v + 1] = -11.0                # left_hip_roll: beyond before the impact ...
    xs[4, v + 1] = -12.0                # ... and right after it (its worst)
    xs[4, v + 3] = 2.5                  # right_slide_x: beyond only right after the impact
    us = np.zeros((6, 6))
    us[3] = np.nan                      # the impulse knot has no torque
    us[0:3, 2] = 150.0                  # left_hip_pitch at its limit over 3 intervals
    us[[2, 4], 5] = 400.0               # right_slide_z at its limit: 2 intervals around the impact
    us[0:3, 4] = 399.5                  # right_slide_y below (1 - 1e-3) x 400 = 399.6: not at it
    wrenches = np.zeros((7, 2, 6))
    wrenches[..., 2] = 20.0
    from rh5opt.results.solution import Solution

    solution = Solution(case.name, case.robot_spec, times, xs, us, kinds,
                        np.ones((7, 2), dtype=bool), wrenches, status="converged", converged=True,
                        cost=1.0, iterations=5)
    return case, robot, solution


def test_a_records_cells_diagnostics_and_thesis_matches_are_the_hand_computed_ones(tmp_path):
    from rh5opt.study.outputs import match_count, study_csv, study_json
    from rh5opt.study.records import make_record
    from rh5opt.study.spec import Study, StudyPoint
    from rh5opt.study.worker import classify

    case, robot, solution = _known_biped_solution()
    thesis = {"position": "✓", "torque": "(✓)", "velocity": "✗ 3"}
    point = StudyPoint(0, case, {"x": 1}, {}, "x=1", thesis=thesis)
    other = StudyPoint(1, case.set("costs.ctrl", 0.2), {"x": 2}, {}, "x=2", thesis=thesis)
    summary = {"status": "converged", "converged": True, "cost": 1.0, "iterations": 5}
    record = make_record(point, {"id": point.id, "summary": summary,
                                 **classify(solution, robot)})

    # one joint beyond its position limit, none beyond its torque limit but two held at it
    # longer than 50 ms, three beyond their velocity limit
    assert record["limits"] == {"position": "✗ 1", "torque": "(✓)", "velocity": "✗ 3"}
    (position,) = record["exceeding"]["position"]
    assert position["joint"] == "right_slide_z" and position["peak"] == 0.13
    assert position["max_excess"] == pytest.approx(0.13 - 0.1, abs=1e-15)
    assert position["max_excess_rel"] == pytest.approx((0.13 - 0.1) / (0.1 - -0.1), abs=1e-15)
    assert position["time_s"] == 0.12
    assert record["exceeding"]["torque"] == []
    velocity = {e["joint"]: e for e in record["exceeding"]["velocity"]}
    assert list(velocity) == ["left_hip_yaw", "left_hip_roll", "right_slide_x"]
    # joint: (peak, excess, excess / limit, time of the worst excess, peak / limit)
    expected = {"left_hip_yaw": (15.0, 15.0 - 10, (15.0 - 10) / 10, 0.06, 15.0 / 10),
                "left_hip_roll": (12.0, 12.0 - 10, (12.0 - 10) / 10, 0.09, 12.0 / 10),
                "right_slide_x": (2.5, 2.5 - 2, (2.5 - 2) / 2, 0.09, 2.5 / 2)}
    for joint, (peak, excess, rel, when, ratio) in expected.items():
        e = velocity[joint]
        assert (e["peak"], e["max_excess"], e["time_s"]) == (peak, excess, when), joint
        assert e["max_excess_rel"] == pytest.approx(rel, abs=1e-15), joint
        assert e["peak_over_limit"] == pytest.approx(ratio, abs=1e-15), joint
    # saturated runs: pitch over knots 0-2 (3 intervals of 30 ms); slide z over knots 2 and 4,
    # the impulse between them neither breaking nor extending the run (2 intervals)
    saturated = {s["joint"]: s["longest_s"] for s in record["torque_saturated"]}
    assert list(saturated) == ["left_hip_pitch", "right_slide_z"]
    assert saturated["left_hip_pitch"] == pytest.approx(0.03 + 0.03 + 0.03, abs=1e-12)
    assert saturated["right_slide_z"] == pytest.approx(0.03 + 0.03, abs=1e-12)
    assert record["ratios"]["torque"] == pytest.approx(
        {"left_hip_yaw": 0.0, "left_hip_roll": 0.0, "left_hip_pitch": 150 / 150,
         "right_slide_x": 0.0, "right_slide_y": 399.5 / 400, "right_slide_z": 400 / 400},
        abs=1e-15)
    assert record["ratios"]["velocity"] == pytest.approx(
        {"left_hip_yaw": 1.5, "left_hip_roll": 1.2, "left_hip_pitch": 0.0,
         "right_slide_x": 1.25, "right_slide_y": 0.0, "right_slide_z": 0.0}, abs=1e-15)
    diagnostics = record["diagnostics"]
    assert diagnostics["longest_torque_saturation"]["joint"] == "left_hip_pitch"
    assert diagnostics["longest_torque_saturation"]["s"] == pytest.approx(0.09, abs=1e-12)
    # roll also exceeds before the impact: only slide x is beyond only right after it
    assert diagnostics["velocity_only_after_impacts"] == ["right_slide_x"]
    assert diagnostics["velocity_without_post_impact_states"] == "✗ 2"
    # against the thesis's cells: torque and velocity equal, position not
    assert record["match"] == {"position": False, "torque": True, "velocity": True}
    study = Study("known", "grid", [point, other])
    assert match_count(study, {point.id: record}) == (2, 2 * 3)
    assert json.loads(study_json(study, {point.id: record}))["matches"] == {"equal": 2, "cells": 6}
    rows = study_csv(study, {point.id: record}).splitlines()
    row = dict(zip(rows[0].split(","), rows[1].split(","), strict=True))
    assert (row["position"], row["torque"], row["velocity"], row["cells_matching"]) == \
        ("✗ 1", "(✓)", "✗ 3", "2")
    assert row["velocity_exceeding"] == "left_hip_yaw;left_hip_roll;right_slide_x"
    assert row["torque_saturated"] == "left_hip_pitch;right_slide_z"


# --- bad input -----------------------------------------------------------------------------

def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


@pytest.fixture
def previous_study(tmp_path):
    """An output folder with a finished point from an earlier run: nothing may touch it."""
    (tmp_path / POINTS_DIR).mkdir()
    (tmp_path / POINTS_DIR / "0123456789abcdef.json").write_text('{"id": "0123456789abcdef"}\n')
    (tmp_path / "study.json").write_text("{}\n")
    return tmp_path


@pytest.mark.parametrize("extra, message", [
    (["--vary", "phases[1].heigth=0.1,0.2"],
     r"unknown key 'phases\[1\].heigth'.*did you mean 'phases\[1\].height'.*Valid key names \(8\): "
     r"'phases\[1\].kind', 'phases\[1\].name', 'phases\[1\].knots', 'phases\[1\].dt', "
     r"'phases\[1\].length', 'phases\[1\].height', 'phases\[1\].costs', "
     r"'phases\[1\].same_dt_as'"),
    (["--vary", "solvr.max_iter=1,2"], r"unknown key 'solvr'.*did you mean 'solver'"),
    (["--vary", "phases[1].height=0.30:0.05:0.05"], r"range 0.30:0.05:0.05 is empty"),
    (["--vary", "phases[1].height=0.1,-0.1"], r"phases\[1\].height must be a number in \[0, 5\] m, not -0.1"),
    (["--vary", "phases[1].height=0.1", "--scheduler", "tcp://127.0.0.1:1", "--connect-timeout",
      "1"], r"cannot reach the Dask scheduler at 'tcp://127.0.0.1:1' within 1 s"),
    ([], r"needs at least one --vary"),
])
def test_bad_input_is_a_clear_error_and_loses_nothing(previous_study, capsys, extra, message):
    before = _snapshot(previous_study)
    code = main(["study", "J1", *extra, "--out", str(previous_study)])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith("rh5opt: error:"), err
    assert len(__import__("re").findall(message, err)) == 1, err
    assert _snapshot(previous_study) == before


def test_table_5_4_takes_no_vary(capsys, tmp_path):
    assert main(["study", "table-5.4", "--vary", "phases[1].height=0.1", "--out", str(tmp_path)]) == 2
    assert "fixed study" in capsys.readouterr().err
    assert not os.listdir(tmp_path)


def test_a_worker_that_dies_fails_its_point_only():
    from rh5opt.study.backends import LocalBackend
    from tests.study_tasks import echo_or_die

    tasks = [{"id": "a"}, {"id": "b", "die": True}, {"id": "c"}, {"id": "d"}]
    results = {r["id"]: r for r in LocalBackend(2, function=echo_or_die).run(tasks)}
    assert sorted(results) == ["a", "b", "c", "d"]
    assert results["b"]["error"] == "the worker process died (killed by SIGKILL) while solving this point"
    assert all("error" not in results[i] for i in "acd")


def test_failed_points_are_recorded_with_their_status(tmp_path):
    from rh5opt.study.outputs import write_outputs
    from rh5opt.study.records import make_record

    study = grid_study("J1", [parse_vary("phases[1].height=0.05,0.1"),
                              parse_vary("solver.name=fddp,box-fddp")])
    records = {}
    for point in study.points[:3]:
        records[point.id] = make_record(point, {"id": point.id, "worker": "w:1",
                                                "error": "RuntimeError: boom", "traceback": "..."})
    write_outputs(study, records, tmp_path)
    data = json.loads((tmp_path / "study.json").read_text())
    assert data["finished"] == 3 and data["complete"] is False
    assert data["unfinished"] == ["phases[1].height=0.1, solver.name=box-fddp"]
    for record in data["records"]:
        assert record["status"] == "failed" and record["converged"] is False
        assert record["error"] == "RuntimeError: boom" and record["limits"] is None
    md = (tmp_path / "study.md").read_text()
    assert md.count("| failed |") == 3 and "not solved yet" in md and "3 of 4 points finished" in md
    assert (tmp_path / "study.csv").read_text().count("RuntimeError: boom") == 3
    assert not (tmp_path / "study_limits.png").exists()     # nothing to plot
