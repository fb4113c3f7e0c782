"""``rh5opt export-c CASE --mpc`` and ``rh5opt mpc CASE --exported DIR``: the MPC as a C library.

On the tiny biped (0.09 s horizon, 0.06 s hold; it falls at 0.18 s in MuJoCo under either
controller, after six updates across its impulse): the library is exported once, built with
its Makefile and the system compiler (``make``), and

- closed in MuJoCo's loop through ctypes it gives the in-process MPC's torques (the same plan,
  the plan's footholds, the same fixed 5 ms delay) to 1e-9 N·m at every millisecond (measured:
  7e-12), with the same updates (times, activation, windows);
- ``make check`` passes: ``mpc_replay`` under ASan + UBSan, and linked with the counting
  allocator, no allocation inside the library after ``rh5_mpc_create``; two contexts in two
  threads equal each alone;
- bad input is refused: a directory not exported or not built, a library of another case (the
  case digest), settings other than the library's, NaN or wrong-length states, a time outside
  the motion, the law before any update.
"""

from __future__ import annotations

import shlex
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from rh5opt.cli import main
from rh5opt.codegen.compiler import find_compiler

TINY = Path(__file__).parent / "data" / "tiny-biped.toml"
COMPILER, NO_COMPILER = find_compiler()
pytestmark = pytest.mark.skipif(COMPILER is None, reason=f"no C compiler: {NO_COMPILER}")
SETTINGS = ["--horizon", "0.09", "--hold", "0.06"]


def _make(directory: Path, *targets: str) -> subprocess.CompletedProcess:
    make = shutil.which("make")
    assert make is not None, "make is not on PATH (the export's documented build)"
    return subprocess.run(["nice", make, "-j2", "-C", str(directory), f"CC={shlex.join(COMPILER.command)}", *targets],
                          capture_output=True, text=True)


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("mpc") / "tiny"
    assert main(["export-c", str(TINY), "--mpc", *SETTINGS, "--out", str(out)]) == 0
    done = _make(out)
    assert done.returncode == 0, done.stderr[-3000:]
    return out


def _run(tmp_path: Path, name: str, *arguments: str, case: Path = TINY) -> tuple[int, dict, object]:
    import json

    from rh5opt.sim.log import SimLog

    out = tmp_path / name
    status = main(["mpc", str(case), "--delay", "0.005", "--no-pd", "--no-figures", "--quiet",
                   "--out", str(out), *arguments])
    summary = json.loads((out / "mpc.json").read_text())
    return status, summary, SimLog.load(out / "mpc_log.npz")


def _assert_same_loop(exported_run, inproc_run, *, atol: float, rel: float, steps: int,
                      updates: int) -> tuple[list, list]:
    """The exported and in-process closed loops agree: status, fall time, simulator steps
    (more than ``steps``), torques to ``atol`` (and not zeros), at least ``updates`` updates
    with the same times, windows and line-search outcomes, costs to ``rel``. Returns the two
    update logs."""
    (s_c, exported, log_c), (s_py, inproc, log_py) = exported_run, inproc_run
    assert s_c == s_py and exported["fall_time_s"] == inproc["fall_time_s"]
    assert np.array_equal(log_c.t, log_py.t) and len(log_c.t) > steps
    np.testing.assert_allclose(log_c.tau, log_py.tau, rtol=0, atol=atol)
    assert np.abs(log_py.tau).max() > 10.0  # torques, not zeros
    up_c, up_py = exported["update_log"], inproc["update_log"]
    assert len(up_c) == len(up_py) >= updates
    for a, b in zip(up_c, up_py):
        assert (a["t"], a["active_from"], a["k0"], a["knots"], a["accepted"]) == \
            (b["t"], b["active_from"], b["k0"], b["knots"], b["accepted"])
        assert a["cost"] == pytest.approx(b["cost"], rel=rel)
    return up_c, up_py


def test_the_exported_controller_gives_the_in_process_torques(built: Path, tmp_path: Path) -> None:
    exported_run = _run(tmp_path, "exported", "--exported", str(built))
    inproc_run = _run(tmp_path, "inproc", "--plan", str(built / "solution.npz"),
                      "--footholds", "plan", *SETTINGS)
    # 180 ms of the step (both fall at 0.18 s)
    up_c, up_py = _assert_same_loop(exported_run, inproc_run, atol=1e-9, rel=1e-9, steps=150,
                                    updates=6)
    exported, inproc, log_c = exported_run[1], inproc_run[1], exported_run[2]
    for a, b in zip(up_c, up_py):
        assert a["solver"] == "exported" and b["solver"] == "c" and a["applied"]
        # rh5_mpc_info.accepted (ABI 2): the steps accepted, as the in-process solve's
        assert a["accepted"] in (0, 1)
        # both prepared every update but the first (rh5_mpc_prepare, ABI 3): the same knots
        # took their derivatives from the preparation, all but knot 0 where nothing moved
        assert a["prepared_knots"] == b["prepared_knots"]
        assert a["prepare_ms"] is not None and b["prepare_ms"] is not None
    assert up_c[0]["prepared_knots"] == 0
    assert sum(u["prepared_knots"] == u["knots"] for u in up_c[1:]) >= len(up_c) // 2
    assert exported["rejecting_updates"] == inproc["rejecting_updates"]
    assert exported["rejecting_updates"]["of"] == len(up_c)
    assert exported["settings"]["footholds"] == {"mode": "plan"}
    # the closed loop's states replayed by the C example give the in-process controller's
    # torques on the same states
    states = tmp_path / "exported" / "mpc_states.txt"
    replay = subprocess.run([str(built / "mpc_replay"), str(states)], capture_output=True, text=True)
    assert replay.returncode == 0, replay.stderr
    lines = replay.stdout.splitlines()
    assert lines[-1] == f"steps={len(log_c.t) - 1} updates={len(up_c)}"
    tau = np.array([[float(v) for v in line.split()[1:]] for line in lines[1:-1]])
    np.testing.assert_allclose(tau, _in_process_torques(built, states), rtol=0, atol=1e-9)


def _in_process_torques(built: Path, states: Path) -> np.ndarray:
    """MPCController's torques over the recorded states (``s``: its start, ``p``: steps)."""
    import json

    from rh5opt.case.schema import load_case
    from rh5opt.mpc.controller import MPCController, MPCSettings
    from rh5opt.mpc.run import follow_plan

    manifest = json.loads((built / "rh5_mpc.json").read_text())
    case = load_case(TINY)
    problem = case.build(case.robot(), index=0)
    followed = follow_plan(case, problem, manifest["horizon_s"], manifest["hold_s"],
                           built / "solution.npz")
    header, *records = states.read_text().splitlines()
    assert "delay=0.005" in header
    nv = followed.plan.problem.robot.model.nv
    nq = followed.plan.problem.robot.model.nq
    joints = np.arange(nv - 6)
    settings = MPCSettings(manifest["horizon_s"], manifest["rate_hz"], manifest["max_iter"], 0.005,
                           th_stop=case.solver.th_stop)
    controller = MPCController(followed.evaluator, followed.plan, settings, joints, joints, joints,
                               nv - 6, 1e-3)
    out = []
    for k, line in enumerate(records):
        kind, t, *x = line.split()
        x = np.array([float(v) for v in x])
        if kind == "s":
            controller.start(float(t), x)
        else:
            out.append(controller.torques(k, float(t), x[:nq], x[nq:], np.zeros(nv - 6)).copy())
    return np.array(out)


def test_make_check_passes(built: Path) -> None:
    done = _make(built, "check")
    assert done.returncode == 0, (done.stdout[-2000:], done.stderr[-3000:])
    assert "check: OK" in done.stdout
    assert "0 allocation calls inside the library after create" in done.stderr
    assert "threads: OK" in done.stdout  # two contexts in two threads equal each alone
    asan = (built / "check_asan.txt").read_text().splitlines()
    plain = subprocess.run([str(built / "mpc_replay"), str(built / "plan_states.txt")],
                           capture_output=True, text=True)
    assert plain.returncode == 0 and asan[-1] == plain.stdout.splitlines()[-1]


def test_bad_directories_and_other_cases_exit_2(built: Path, tmp_path: Path, capsys) -> None:
    empty = tmp_path / "empty"
    empty.mkdir()
    unbuilt = tmp_path / "unbuilt"
    unbuilt.mkdir()
    shutil.copy(built / "rh5_mpc.json", unbuilt / "rh5_mpc.json")
    other = tmp_path / "tiny-other.toml"
    data = TINY.parent
    other.write_text(TINY.read_text().replace("track = 1e3", "track = 2e3").replace(
        'name = "tiny_biped.urdf"', f'name = "{data / "tiny_biped.urdf"}"'))
    assert "track = 2e3" in other.read_text()
    cases = [
        ([str(TINY), "--exported", str(empty)], "holds no exported MPC library"),
        ([str(TINY), "--exported", str(unbuilt)], "is not built (librh5_mpc.so missing): run make"),
        ([str(other), "--exported", str(built)], "not of 'tiny-biped' as built here"),
        ([str(TINY), "--exported", str(built), "--horizon", "0.06"], "was exported with horizon 0.09"),
        ([str(TINY), "--exported", str(built), "--footholds", "capture-point"], "plan's footholds"),
        ([str(TINY), "--exported", str(built), "--feedback", "pd"],
         "applies feedback 'riccati': drop --feedback or export again with --set mpc.feedback=pd"),
        ([str(TINY), "--exported", str(built), "--line-search", "interpolating"],
         "solves with the settings it was exported with"),
    ]
    for arguments, message in cases:
        out = tmp_path / "out"
        assert main(["mpc", *arguments, "--out", str(out), "--no-pd", "--quiet"]) == 2, arguments
        err = capsys.readouterr().err
        assert err.startswith("rh5opt: error:") and message in err, (arguments, err)
        assert not out.exists()


def test_a_pd_feedback_case_exported_gives_the_in_process_torques(tmp_path: Path) -> None:
    """``[mpc] feedback = "pd"`` (solo12-jump's law, here on the tiny biped by ``--set``):
    the library applies joint PD around the update's reference with the PD baseline's gains
    (embedded, in its manifest), and in MuJoCo's loop gives the in-process MPC's torques to
    1e-9 at every millisecond (the same updates). Planting the window's gains in the
    library's law (RH5_MPC_FEEDBACK_PD 0 in its header) fails this test."""
    import json

    out = tmp_path / "pd"
    assert main(["export-c", str(TINY), "--mpc", *SETTINGS, "--set", "mpc.feedback='pd'",
                 "--out", str(out)]) == 0
    assert "#define RH5_MPC_FEEDBACK_PD 1" in (out / "rh5_mpc.h").read_text()
    manifest = json.loads((out / "rh5_mpc.json").read_text())
    assert manifest["feedback"] == "pd" and len(manifest["pd_gains"]["kp"]) == manifest["nu"]
    done = _make(out)
    assert done.returncode == 0, done.stderr[-3000:]
    exported_run = _run(tmp_path, "exported", "--exported", str(out))
    inproc_run = _run(tmp_path, "inproc", "--plan", str(out / "solution.npz"), "--footholds",
                      "plan", "--feedback", "pd", *SETTINGS)
    _assert_same_loop(exported_run, inproc_run, atol=1e-9, rel=1e-9, steps=150, updates=6)
    for summary in (exported_run[1], inproc_run[1]):
        assert summary["settings"]["feedback"] == "pd"
        np.testing.assert_array_equal(summary["settings"]["pd_gains"]["kp"], manifest["pd_gains"]["kp"])


def test_the_library_refuses_bad_states_times_and_order(built: Path) -> None:
    import ctypes

    from rh5opt.mpc.exported import ExportedLibrary, ExportedMPC

    library = ExportedLibrary(built)
    solution = np.load(built / "solution.npz")
    x0 = np.array(solution["xs"][0], dtype=float)
    mpc = ExportedMPC(library)
    with pytest.raises(ValueError, match="no solution yet"):
        mpc.policy(0.0, x0)
    with pytest.raises(ValueError, match=f"states of {x0.size} values, not {x0.size - 1}"):
        mpc.update(0.0, x0[:-1])
    bad = x0.copy()
    bad[8] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        mpc.update(0.0, bad)
    bad = x0.copy()
    bad[3:7] *= 1.1
    with pytest.raises(ValueError, match="quaternion"):
        mpc.update(0.0, bad)
    with pytest.raises(ValueError, match="outside the motion"):
        mpc.update(5.0, x0)
    assert mpc.update(0.0, x0) == 0
    tau, x_ref = mpc.policy(0.0, x0)
    assert np.all(np.isfinite(tau)) and np.array_equal(x_ref, x0)
    # another context is independent and gives the same solve; reset forgets the solution
    other = ExportedMPC(library)
    assert other.update(0.0, x0) == 0
    assert np.array_equal(other.policy(0.004, x0)[0], mpc.policy(0.004, x0)[0])
    mpc.reset()
    with pytest.raises(ValueError, match="no solution yet"):
        mpc.policy(0.0, x0)
    # the ABI/case check of create: another digest is refused with its status
    handle = ctypes.c_void_p()
    assert library.lib.rh5_mpc_create(b"0" * 64, None, 0, ctypes.byref(handle)) == -7
    assert library.lib.rh5_mpc_create(library.digest.encode(), None, 0, ctypes.byref(handle)) == 0
    library.lib.rh5_mpc_destroy(handle.value)
    mpc.close()
    other.close()


def test_a_chained_case_exported_gives_the_in_process_torques(tmp_path: Path) -> None:
    """The tiny step chained twice (``[sequence] count = 2``): exported, built and closed
    in MuJoCo's loop, the library gives the in-process MPC's torques to 1e-9 at every
    millisecond (both plan the chained case anew; the exported run checks that its plan is
    the embedded one), windows across the seam included. Before chained cases were
    followed, the export was refused ("chains 2 problems")."""
    case = tmp_path / "tiny-chained.toml"
    shutil.copy(TINY.parent / "tiny_biped.urdf", tmp_path / "tiny_biped.urdf")
    case.write_text(TINY.read_text() + "\n[sequence]\ncount = 2\n")
    out = tmp_path / "lib"
    assert main(["export-c", str(case), "--mpc", *SETTINGS, "--out", str(out)]) == 0
    # the second problem's structures are the first one's (the same compile keys): their code
    # is written once (5 sources for the 8 structures: 2 x (2 running, 1 impulse), 2 terminals)
    assert len(list(out.glob("s*_calc.c"))) == len(list(out.glob("s*_diff.c"))) == 5
    table = (out / "rh5_mpc_data.c").read_text()
    assert "RH5_MPC_N_STRUCTURES 8" in (out / "rh5_mpc.h").read_text()
    assert all(table.count(f"{{{{s{i}_{kind}_calc,") == 2
               for i, kind in enumerate(("running", "running", "impulse")))
    done = _make(out)
    assert done.returncode == 0, done.stderr[-3000:]
    runs = {}
    for name, arguments in (("exported", ["--exported", str(out)]),
                            ("inproc", ["--footholds", "plan", *SETTINGS])):
        runs[name] = _run(tmp_path, name, *arguments, case=case)
    (s_c, exported, log_c), (s_py, inproc, log_py) = runs["exported"], runs["inproc"]
    assert s_c == s_py and exported["fall_time_s"] == inproc["fall_time_s"]
    assert np.array_equal(log_c.t, log_py.t) and len(log_c.t) > 150
    np.testing.assert_allclose(log_c.tau, log_py.tau, rtol=0, atol=1e-9)
    continued = inproc["plan"]["continued"]
    seam = (continued["knots"] - continued["hold_knots"]) // 2  # two problems of equal knots
    up_c, up_py = exported["update_log"], inproc["update_log"]
    assert [(u["k0"], u["knots"]) for u in up_c] == [(u["k0"], u["knots"]) for u in up_py]
    assert any(u["k0"] < seam < u["k0"] + u["knots"] for u in up_c), up_c


def test_a_free_timing_case_exported_gives_the_in_process_torques(tmp_path: Path) -> None:
    """The tiny sway-and-step with free time steps: the library integrates and differentiates
    each knot over the step its solve chose, as the in-process MPC does, to 1e-9 at every
    millisecond. Its table carried the structures' nominal steps (the compile keys'): the
    derivatives were those of another step (J1 with free timing rejected every line-search
    step in 24 of 67 updates, in-process 1), and its default update rate was one per initial
    step, not per optimized one."""
    case = TINY.parent / "tiny-free-timing.toml"
    settings = ["--horizon", "0.06", "--hold", "0.05"]
    out = tmp_path / "lib"
    assert main(["export-c", str(case), "--mpc", *settings, "--out", str(out)]) == 0
    done = _make(out)
    assert done.returncode == 0, done.stderr[-3000:]
    runs = {name: _run(tmp_path, name, *arguments, case=case)
            for name, arguments in (("exported", ["--exported", str(out)]),
                                    ("inproc", ["--plan", str(out / "solution.npz"),
                                                "--footholds", "plan", *settings]))}
    # to 1e-6: the two compile the knot functions with other flags (the library's Makefile,
    # the in-process cache's), whose roundings differ in the last bits (1e-16 at 20 ms), and
    # this motion amplifies them: 1e-12 at 50 ms, 1.2e-7 N m (of 200) in the fall at 0.18 s.
    # The in-process C solve and the Python reference, on the same compiled functions, differ
    # as much (5e-9 by 0.12 s), where on the fixed-step tiny step (above) both stay within
    # 1e-11. With the structures' nominal steps in the library (the bug), or its update rate
    # from the case's initial step, the torques differed by up to 490-540 N m.
    _assert_same_loop(runs["exported"], runs["inproc"], atol=1e-6, rel=1e-7, steps=100, updates=5)


@pytest.mark.parametrize("arguments, message", [
    (["--mpc", "--rate", "0"], "update rate must lie in (0, 1000] Hz"),
    (["--mpc", "--horizon", "30"], "longer than the motion"),
    (["--mpc", "--max-iter", "0"], "max_iter must be a positive integer"),
    (["--horizon", "0.09"], "--horizon is an option of --mpc"),
    (["--box-qp-while-infeasible"], "--box-qp-while-infeasible is an option of --mpc"),
])
def test_bad_export_settings_exit_2_and_write_nothing(tmp_path: Path, capsys, arguments, message) -> None:
    out = tmp_path / "out"
    assert main(["export-c", str(TINY), *arguments, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rh5opt: error:") and message in err, err
    assert not out.exists()
