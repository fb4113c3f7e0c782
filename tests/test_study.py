"""`rh5opt study`: grids, Table 5.4's definition, local pool vs Dask, interruption, bad input.

The studies here solve shortened vertical jumps (4 ground and 4 recovery knots, a flight of
9–13 knots, at most 3 iterations): what is tested is the study machinery, not the jumps.
Most of their time is the symbolic build of the knot functions in each worker (~10 s).
"""

from __future__ import annotations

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
from rh5opt.solution import Solution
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
    from rh5opt.cases import load_case
    assert j3.case.data == load_case("J3").data and j3.case.count == 3
    # the structure code does not depend on h, l or the knot counts: one warm-up suffices
    assert len({p.structure_signature() for p in study.points[:10]}) == 1
    heavier = study.points[0].case.set("costs.ctrl", 1.0)
    assert heavier.data != study.points[0].case.data
    assert len({p.id for p in study.points}) == 11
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


def test_a_killed_study_keeps_its_points_and_a_rerun_solves_each_point_once(tmp_path):
    # The kill must land while the second point is being solved: J1's own ground and
    # recovery knots (45, 25) give that point ~0.3 s on this machine (the tiny ones ~0.1 s,
    # which the log could finish within one poll), and the log is polled every 2 ms.
    args = ["study", "J1", "--vary", "phases[1].height=0.01,0.015", *TINY_ARGS,
            "--set", "phases[0].knots=45", "--set", "phases[3].knots=25",
            "--workers", "1", "--out", str(tmp_path), "--no-figure"]
    command = [sys.executable, "-c", "import sys; from rh5opt.cli import main; "
               "sys.exit(main(sys.argv[1:]))", *args]
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 600
    while time.monotonic() < deadline and proc.poll() is None:
        if (tmp_path / LOG).exists() and _events(tmp_path, "finished"):
            break
        time.sleep(0.002)
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "run the same command again" in err
    first = {e["id"] for e in _events(tmp_path, "finished")}
    assert len(first) == 1
    kept = {i: (tmp_path / POINTS_DIR / f"{i}.json").read_bytes() for i in first}
    data = json.loads((tmp_path / "study.json").read_text())
    assert data["complete"] is False and data["finished"] == len(first)
    assert not [p for p in (tmp_path / POINTS_DIR).rglob("*") if ".tmp" in p.name]

    assert main(args + ["--quiet"]) == 1          # every point finished; none converged (3 it)
    finished = [e["id"] for e in _events(tmp_path, "finished")]
    assert len(finished) == 2 and len(set(finished)) == 2     # each point solved once
    assert _events(tmp_path, "start")[-1]["todo"] == 1
    assert {i: (tmp_path / POINTS_DIR / f"{i}.json").read_bytes() for i in first} == kept
    assert json.loads((tmp_path / "study.json").read_text())["complete"] is True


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
     r"unknown key 'phases\[1\].heigth'.*did you mean 'phases\[1\].height'.*Valid key names \(7\): "
     r"'phases\[1\].kind', 'phases\[1\].name', 'phases\[1\].knots', 'phases\[1\].dt', "
     r"'phases\[1\].length', 'phases\[1\].height', 'phases\[1\].costs'"),
    (["--vary", "solvr.max_iter=1,2"], r"unknown key 'solvr'.*did you mean 'solver'"),
    (["--vary", "phases[1].height=0.30:0.05:0.05"], r"range 0.30:0.05:0.05 is empty"),
    (["--vary", "phases[1].height=0.1,-0.1"], r"phases\[1\].height must be a positive number"),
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
