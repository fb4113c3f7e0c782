"""Output folders (rh5opt.results.run_dir) and signals (rh5opt.util.interrupts): no stale results.

The lifecycle is checked on files alone; the end-to-end test kills a real solve with
SIGTERM/SIGINT in a subprocess (W2 shortened to one step, warm cache: ~10 s each).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from rh5opt.cli import main
from rh5opt.util.interrupts import Interrupted, signals_as_interrupts
from rh5opt.results.run_dir import PREVIOUS_DIR, RunDirectory, check_output_dir

SHORT = Path(__file__).parent / "data" / "walk-short.toml"


def plant_earlier_run(folder: Path) -> None:
    """What a converged earlier run left: a summary listing its files, and the files."""
    (folder / "figures").mkdir(parents=True)
    (folder / "figures" / "task_space.png").write_bytes(b"old figure")
    (folder / "solution.npz").write_bytes(b"old solution")
    (folder / "extra.csv").write_text("written by the earlier run, listed in its summary")
    (folder / "notes.txt").write_text("the user's own file")
    (folder / "summary.json").write_text(json.dumps(
        {"converged": True, "status": "converged", "files": ["summary.json", "extra.csv"]}))


def read(folder: Path) -> dict:
    return json.loads((folder / "summary.json").read_text())


def test_start_moves_the_earlier_run_aside_before_writing(tmp_path: Path) -> None:
    plant_earlier_run(tmp_path)
    run = RunDirectory(tmp_path, "solve", outputs=("solution.npz", "figures", "analysis.json"))
    run.start({"case": "x"})
    summary = read(tmp_path)
    assert summary["status"] == "running" and summary["converged"] is False
    assert summary["case"] == "x" and summary["previous_run"] == PREVIOUS_DIR
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt", PREVIOUS_DIR, "summary.json"]
    aside = tmp_path / PREVIOUS_DIR
    assert json.loads((aside / "summary.json").read_text())["converged"] is True
    assert (aside / "solution.npz").read_bytes() == b"old solution"
    assert (aside / "figures" / "task_space.png").read_bytes() == b"old figure"
    assert (aside / "extra.csv").is_file()
    # the next run replaces previous_run with this run's files
    (tmp_path / "solution.npz").write_bytes(b"new")
    run.record(tmp_path / "solution.npz")
    run.finish({"status": "converged", "converged": True})
    assert read(tmp_path)["files"] == ["solution.npz", "summary.json"]
    RunDirectory(tmp_path, "solve", outputs=("solution.npz",)).start()
    assert (aside / "solution.npz").read_bytes() == b"new"
    assert not (aside / "extra.csv").exists() and (tmp_path / "notes.txt").is_file()


def test_an_empty_or_new_folder_has_nothing_to_move(tmp_path: Path) -> None:
    RunDirectory(tmp_path / "a" / "b", "solve", outputs=("solution.npz",)).start()
    assert sorted(p.name for p in (tmp_path / "a" / "b").iterdir()) == ["summary.json"]
    assert "previous_run" not in read(tmp_path / "a" / "b")


def test_a_foreign_previous_run_folder_is_not_deleted(tmp_path: Path) -> None:
    plant_earlier_run(tmp_path)
    (tmp_path / PREVIOUS_DIR).mkdir()
    (tmp_path / PREVIOUS_DIR / "mine.txt").write_text("keep")
    with pytest.raises(ValueError, match="that rh5opt did not create"):
        RunDirectory(tmp_path, "solve").start()
    assert (tmp_path / PREVIOUS_DIR / "mine.txt").read_text() == "keep"
    assert read(tmp_path)["converged"] is True  # nothing touched


@pytest.mark.parametrize("error, status", [(Interrupted(signal.SIGTERM), "interrupted"),
                                           (KeyboardInterrupt(), "interrupted"),
                                           (RuntimeError("boom"), "error")])
def test_a_run_ended_by_an_exception_says_so(tmp_path: Path, error, status) -> None:
    run = RunDirectory(tmp_path, "solve").start({"case": "x"})
    with pytest.raises(type(error)), run:
        run.progress["iterations_done"] = 3
        raise error
    summary = read(tmp_path)
    assert summary["status"] == status and summary["converged"] is False
    assert summary["iterations_done"] == 3 and summary["case"] == "x"
    if status == "interrupted":
        expected = "SIGTERM" if isinstance(error, Interrupted) else "SIGINT"
        assert summary["signal"] == expected
        assert summary["exit_status"] == {"SIGTERM": 143, "SIGINT": 130}[expected]
    else:
        assert summary["message"] == "RuntimeError: boom"


def test_output_dir_checks(tmp_path: Path) -> None:
    afile = tmp_path / "afile"
    afile.write_text("x")
    with pytest.raises(ValueError, match="'.*afile' is an existing file, not a directory"):
        check_output_dir(afile)
    with pytest.raises(ValueError, match="cannot create output directory .*afile.* is a file"):
        check_output_dir(afile / "sub")
    assert check_output_dir(tmp_path / "new" / "dir") == tmp_path / "new" / "dir"


def test_cli_out_naming_an_existing_file_is_a_clear_error(tmp_path: Path, capsys) -> None:
    afile = tmp_path / "afile"
    afile.write_text("mine")
    assert main(["solve", str(SHORT), "--out", str(afile), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("rh5opt: error: output directory") and "is an existing file" in err
    assert "Errno" not in err and afile.read_text() == "mine"


# ---------------------------------------------------------------------- signals
def test_signals_raise_interrupted_and_the_handlers_are_restored() -> None:
    calls = []

    def previous(signum, frame):
        calls.append(signum)

    old = signal.signal(signal.SIGTERM, previous)
    try:
        with pytest.raises(Interrupted) as caught, signals_as_interrupts():
            os.kill(os.getpid(), signal.SIGTERM)
        assert caught.value.exit_status == 143 and caught.value.signal_name == "SIGTERM"
        assert signal.getsignal(signal.SIGTERM) is previous
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
        # a second signal while the first is handled goes to the previous handler
        with pytest.raises(Interrupted), signals_as_interrupts():
            try:
                os.kill(os.getpid(), signal.SIGTERM)
            except Interrupted:
                os.kill(os.getpid(), signal.SIGTERM)
                raise
        assert calls == [signal.SIGTERM]
    finally:
        signal.signal(signal.SIGTERM, old)


def test_outside_the_main_thread_nothing_is_installed() -> None:
    import threading

    seen = []

    def worker():
        with signals_as_interrupts():
            seen.append(signal.getsignal(signal.SIGTERM))

    t = threading.Thread(target=worker)
    t.start()
    t.join()
    assert seen == [signal.getsignal(signal.SIGTERM)]


# The child solves the short walk printing each iteration, and after its second waits for a
# signal (signal.pause: a handshake, not a margin), so that the signal surely lands mid-solve.
CHILD = textwrap.dedent("""
    import signal, sys
    import rh5opt.pipeline as solve

    original = solve._Progress.__call__

    def slow(self, record):
        original(self, record)
        print(f"iteration {record.iteration}", flush=True)
        if record.iteration >= 1:
            signal.pause()  # until the test's signal (whose handler raises)

    solve._Progress.__call__ = slow
    from rh5opt.cli import main
    sys.exit(main(sys.argv[1:]))
""")


@pytest.mark.parametrize("signum, status", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_a_solve_killed_mid_solve_leaves_an_interrupted_summary(tmp_path: Path, signum, status) -> None:
    out = tmp_path / "out"
    plant_earlier_run(out)
    child = subprocess.Popen([sys.executable, "-c", CHILD, "solve", str(SHORT), "--out", str(out),
                              "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        for line in child.stdout:
            if line.startswith("iteration 1"):
                break
        else:
            pytest.fail(f"the solve ended before its second iteration: {child.stderr.read()}")
        assert read(out)["status"] == "running"
        child.send_signal(signum)
        _, err = child.communicate(timeout=120)
    finally:
        child.kill()
    assert child.returncode == status, err
    assert f"rh5opt: interrupted by {signal.Signals(signum).name}" in err and "Traceback" not in err
    summary = read(out)
    assert summary["status"] == "interrupted" and summary["converged"] is False
    assert summary["signal"] == signal.Signals(signum).name and summary["exit_status"] == status
    assert summary["case"] == "walk-short" and summary["iterations_done"] >= 2
    assert summary["stage"] == "iterating (box-fddp)" and summary["last_iterate"]["problem"] == 0
    assert summary["files"] == ["summary.json"]
    # nothing of the earlier run beside the new summary; the user's file untouched
    assert sorted(p.name for p in out.iterdir()) == ["notes.txt", PREVIOUS_DIR, "summary.json"]
    assert json.loads((out / PREVIOUS_DIR / "summary.json").read_text())["converged"] is True


def test_an_interrupted_cold_build_does_not_start_the_queued_compilers(monkeypatch) -> None:
    """codegen's parallel build: when the wait for the compilers ends by an exception (an
    interruption, a failed compile), the entries still queued are not built (the running
    ones finish). Fake jobs on 2 workers: job 0 fails at once; a job that runs meanwhile
    (job 1, and job 2 if job 0's worker took it) ends only once the pool is shut down, a
    handshake (an event set by the pool's shutdown after it cancelled the queue), so no
    job can end, and no worker take another, before the failure was handled."""
    import threading

    from rh5opt.codegen import build

    started: list[int] = []
    lock = threading.Lock()
    shut_down = threading.Event()

    class Observed(build.ThreadPoolExecutor):
        def shutdown(self, wait=True, *, cancel_futures=False):
            super().shutdown(wait=False, cancel_futures=cancel_futures)  # the queue, as asked
            shut_down.set()  # the running jobs may end now
            super().shutdown(wait=wait)

    monkeypatch.setattr(build, "ThreadPoolExecutor", Observed)

    class Job:
        def __init__(self, i: int):
            self.i = i

        def ensure_built(self, verbose: bool):
            with lock:
                started.append(self.i)
            if self.i == 0:
                raise KeyboardInterrupt
            assert shut_down.wait(timeout=120), "the pool was never shut down"  # a deadlock guard
            return None

    with pytest.raises(KeyboardInterrupt):
        build._build_all([Job(i) for i in range(6)], verbose=False, max_workers=2)
    assert shut_down.is_set()  # shut down before the interruption went on
    # Jobs 1 and 2 may or may not have been picked up by the two workers before the failure
    # was seen (thread timing); the three still queued behind them must never start.
    assert 0 in started and set(started) <= {0, 1, 2}, started


def test_files_listed_inside_a_moved_output_folder_are_moved_with_it(tmp_path: Path) -> None:
    """A full run's summary lists "figures" (an output) and "figures/task_space.png" (a file
    it wrote): moving the folder moves the file, and the next run starts (it once stopped
    with FileNotFoundError on the file the folder had taken along)."""
    (tmp_path / "figures").mkdir()
    (tmp_path / "figures" / "task_space.png").write_bytes(b"old figure")
    (tmp_path / "summary.json").write_text(json.dumps(
        {"converged": True, "files": ["figures/task_space.png", "summary.json"]}))
    RunDirectory(tmp_path, "solve", outputs=("figures",)).start()
    assert (tmp_path / PREVIOUS_DIR / "figures" / "task_space.png").read_bytes() == b"old figure"
    assert sorted(p.name for p in tmp_path.iterdir()) == [PREVIOUS_DIR, "summary.json"]
