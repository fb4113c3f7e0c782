"""Faults a user's machine produces, on real ``rh5opt solve`` processes (issue 21).

A full disk (simulated by the file size limit, ``ulimit -f``: writes past it fail with
EFBIG), an unusable cache directory, two runs at once into one folder or one cache, a
``kill -9`` mid-compile or mid-write, and whether the same input gives the same bits.
Every test runs the tiny biped (tests/data/tiny-biped.toml) in subprocesses, each with
its own cache directory (``$RH5OPT_CACHE_DIR``) copied from one warm cache that the
module builds once, by two processes compiling the same structures at the same time.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import pickle
import re
import resource
import shutil
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

from rh5opt.util import fallbacks
from rh5opt.codegen import cache as cache_module
from rh5opt.codegen.build import TIER_ENV
from rh5opt.codegen.cache import CACHE_DIR_ENV, CacheDirWarning, CacheEntry, usable_cache_dir
from rh5opt.codegen.compiler import Compiler
from rh5opt.knots.compiled import RECORD_FORMAT
from rh5opt.util.errors import DiskFullError
from rh5opt.util.atomic import temporary_target

TINY = Path(__file__).parent / "data" / "tiny-biped.toml"
CLI = "import sys; from rh5opt.cli import main; sys.exit(main(sys.argv[1:]))"
#: A run that only solves and writes summary.json and solution.npz.
SOLVE = ["solve", str(TINY), "--quiet", "--no-outputs"]
LIMIT = 120.0  # s: a guard against a hung child, not a margin anything waits for

# The child of the kill tests: rh5opt's CLI in which the first os.replace onto a file whose
# path matches $KILL_AT (a glob) SIGKILLs the process instead, after the temporary file was
# written in full and before it is moved into place.
KILLED_AT_REPLACE = """
import fnmatch, os, signal, sys
real = os.replace
def replace(src, dst, *args, **kwargs):
    if fnmatch.fnmatch(os.fspath(dst), os.environ["KILL_AT"]):
        os.kill(os.getpid(), signal.SIGKILL)
    return real(src, dst, *args, **kwargs)
os.replace = replace
from rh5opt.cli import main
sys.exit(main(sys.argv[1:]))
"""


def env_with(cache: Path, **extra: str) -> dict[str, str]:
    """The child's environment: its own cache, and the optimized libraries compiled at once
    (no fast first tier, so no background build writes into the cache while a test looks at
    it; the tiers' own faults are tests/test_compile_tiers.py's)."""
    return {**os.environ, CACHE_DIR_ENV: str(cache), TIER_ENV: "optimized",
            "PYTHONWARNINGS": "default", **extra}


def file_size_limit(nbytes: int):
    """preexec_fn: writes past ``nbytes`` fail with EFBIG (SIGXFSZ ignored, as a full disk
    gives ENOSPC rather than a signal)."""
    def apply() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (nbytes, nbytes))
    return apply


def solve(out: Path, cache: Path, *extra: str, limit: int | None = None, outputs: bool = False,
          child: str = CLI, env: dict | None = None) -> subprocess.CompletedProcess:
    """``rh5opt solve`` of the tiny biped into ``out`` (without analysis, figures and the
    1 kHz file unless ``outputs``), writes limited to ``limit`` bytes per file if given."""
    command = [c for c in SOLVE if outputs is False or c != "--no-outputs"]
    return subprocess.run([sys.executable, "-c", child, *command, "--out", str(out), *extra],
                          env=env or env_with(cache), capture_output=True, text=True,
                          timeout=LIMIT, preexec_fn=file_size_limit(limit) if limit else None)


def start_solve(out: Path, cache: Path, *extra: str, **popen) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", CLI, *SOLVE, "--out", str(out), *extra],
                            env=popen.pop("env", None) or env_with(cache), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **popen)


def summary_of(out: Path) -> dict:
    return json.loads((out / "summary.json").read_text())


def temporaries(folder: Path) -> list[Path]:
    return [p for p in folder.rglob("*") if temporary_target(p.name) is not None]


def assert_same_solution(path: Path, reference: Path) -> None:
    """Bit for bit: the files, and every array in them."""
    with np.load(path) as got, np.load(reference) as want:
        assert sorted(got.files) == sorted(want.files)
        for key in want.files:
            assert np.array_equal(got[key], want[key], equal_nan=want[key].dtype.kind == "f"), key
    assert path.read_bytes() == reference.read_bytes()


def assert_converged_run(out: Path, reference: Path) -> dict:
    summary = summary_of(out)
    assert summary["status"] != "running" and summary["converged"] is True, summary
    assert all((out / f).exists() for f in summary["files"]) and "solution.npz" in summary["files"]
    assert_same_solution(out / "solution.npz", reference)
    assert not temporaries(out)
    return summary


def assert_cache_valid(cache: Path) -> None:
    """Every library has a sidecar that it agrees with, every record reads, no leftovers
    of a build in the library folders."""
    libraries = 0
    for folder in (cache / "codegen", cache / "runtime"):
        assert not list(folder.glob(".*.part")), sorted(p.name for p in folder.glob(".*.part"))
        for library in folder.glob("*.so"):
            meta = json.loads(library.with_suffix(".json").read_text())
            entry = CacheEntry(name=meta["name"], key=meta["key"], directory=folder)
            assert entry.library == library and entry.problem(meta["signature"]) is None, library
            libraries += 1
    assert libraries > 0
    records = list((cache / "structures").glob("*.json"))
    assert records and all(json.loads(r.read_text())["format"] == RECORD_FORMAT for r in records)
    assert not list((cache / "structures").glob(".*.part"))


def copy_cache(source: Path, target: Path, *, without: tuple[str, ...] = ()) -> Path:
    """A private copy of a cache; ``without`` drops files matching globs (relative)."""
    shutil.copytree(source, target)
    for pattern in without:
        for path in target.glob(pattern):
            shutil.rmtree(path) if path.is_dir() else path.unlink()
    return target


#: What a warm cache leaves out so that one function must be compiled again (the smallest
#: of a structure's: the terminal knot's derivatives, ~40 kB of C, a second or two): its
#: structure-keyed and code-keyed entries, and every structure record.
COLD = ("codegen/terminal_diff-*", "structures")


@pytest.fixture(scope="module")
def warm(tmp_path_factory) -> tuple[Path, Path]:
    """(warm cache, reference solution.npz), made by two solves started at the same moment
    on one empty cache, so that both compile the same structures at once (fault 3)."""
    root = tmp_path_factory.mktemp("warm")
    cache = root / "cache"
    runs = [start_solve(root / f"out{i}", cache) for i in range(2)]
    for run in runs:
        _, err = run.communicate(timeout=LIMIT)
        assert run.returncode == 0, err
    assert_cache_valid(cache)
    reference = root / "out0" / "solution.npz"
    assert_converged_run(root / "out1", reference)
    return cache, reference


# --- 3. two processes compiling the same structures -------------------------------------


def test_two_processes_compiling_the_same_structures_both_end_correct(warm):
    """The module's warm cache was built that way: both solves exited 0 (checked there),
    with the same solution to the bit, and the cache they filled together is valid."""
    cache, _ = warm
    assert_cache_valid(cache)


# --- 1. a full disk ---------------------------------------------------------------------


def file_the_full_disk_stopped(run: subprocess.CompletedProcess, what: str) -> Path:
    """The file named by the one-line error of a run stopped by the file size limit (exit
    2, no traceback); ``what`` is the words before the path ("rh5opt's cache file ")."""
    assert run.returncode == 2, run.stderr
    assert "Traceback" not in run.stderr
    last = run.stderr.strip().splitlines()[-1]
    match = re.fullmatch(r"rh5opt: error: the file size limit \(ulimit -f\) was hit while writing "
                         + re.escape(what) + r"(\S+) \(File too large\); the file was not "
                         r"written and no partial copy was left: free some space and run again",
                         last)
    assert match, run.stderr
    return Path(match.group(1))


def test_a_full_disk_while_writing_outputs_names_the_file_and_leaves_no_partial_one(warm, tmp_path):
    cache = copy_cache(warm[0], tmp_path / "cache")
    out = tmp_path / "out"
    # summary.json (~1-4 kB) and solution.npz (~9 kB) fit, the 1 kHz trajectory and the
    # figures do not: the first of them to reach the limit is named (the trajectory is
    # written by a forked child while this process writes the figures, rh5opt.report)
    run = solve(out, cache, limit=50_000, outputs=True)
    failed = file_the_full_disk_stopped(run, "")
    assert (failed.parent == out and failed.name.startswith("trajectory_1khz")) or \
        (failed.parent == out / "figures" and failed.suffix in (".png", ".pdf")), failed
    assert not failed.exists() and not temporaries(out)
    summary = summary_of(out)
    assert summary["status"] == "error" and summary["converged"] is False
    assert str(failed) in summary["message"]
    assert "solution.npz" in summary["files"] and failed.name not in summary["files"]
    assert_same_solution(out / "solution.npz", warm[1])  # written before, complete
    # with room again the same command succeeds; the failed run is moved aside
    again = solve(out, cache)
    assert again.returncode == 0, again.stderr
    assert assert_converged_run(out, warm[1])["previous_run"] == "previous_run"


def test_a_full_disk_while_compiling_names_the_file_and_the_cache_stays_valid(warm, tmp_path):
    cache = copy_cache(warm[0], tmp_path / "cache", without=COLD)
    out = tmp_path / "out"
    # the C code of the terminal knot's derivatives (~40 kB) does not fit
    run = solve(out, cache, limit=20_000)
    failed = file_the_full_disk_stopped(run, "rh5opt's cache file ")
    assert failed.parent == cache / "codegen" and failed.name.startswith("terminal_diff-")
    assert failed.suffix == ".c" and not failed.exists()
    assert not list((cache / "codegen").glob(".*.part"))
    assert not list((cache / "codegen").glob("terminal_diff-*.so"))
    again = solve(out, cache)
    assert again.returncode == 0, again.stderr
    assert_converged_run(out, warm[1])
    assert len(list((cache / "codegen").glob("terminal_diff-*.so"))) == 2  # structure and code keys
    assert_cache_valid(cache)


def test_when_the_error_summary_does_not_fit_either_the_run_ends_with_the_first_error(tmp_path, monkeypatch):
    """On a really full disk the "error" summary cannot be written either: the error that
    ended the run (naming its file) is the one the user gets, not the summary's."""
    from rh5opt.results import run_dir

    run = run_dir.RunDirectory(tmp_path / "out", "solve").start({"case": "x"})
    first = DiskFullError(errno.ENOSPC, "the disk is full while writing out/solution.npz", "x")

    def full(path, value, **options):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(run_dir, "write_json_atomic", full)
    with pytest.raises(DiskFullError) as caught:
        with run:
            raise first
    assert caught.value is first
    assert summary_of(tmp_path / "out")["status"] == "running"  # the last one that fitted
    monkeypatch.undo()
    with run_dir.RunDirectory(tmp_path / "out", "solve").start() as after:  # the folder is free
        after.finish({"status": "converged", "converged": True})


def test_a_compiler_that_reports_no_space_raises_a_disk_full_error(tmp_path):
    """A full disk under the compiler or linker (their complaint, not an errno) is an
    OSError naming the library's folder, not a compile error with a traceback."""
    for complaint, code, reason in [
            ("ld: final link failed: No space left on device", errno.ENOSPC, "the disk is full"),
            ("cc: internal compiler error: File size limit exceeded signal terminated program cc1",
             errno.EFBIG, "the file size limit (ulimit -f) was hit")]:
        cc = Compiler(command=("sh", "-c", f"echo '{complaint}' >&2; exit 1", "cc"), identity="fake")
        with pytest.raises(DiskFullError) as caught:
            cc.build(tmp_path / "f.c", tmp_path / "lib" / ".f.so.x.part", ["-O1"])
        assert caught.value.errno == code
        assert str(caught.value).startswith(f"{reason}") and "compiling a library into" in str(caught.value)
        assert str(tmp_path / "lib") in str(caught.value)
        # it crosses a process pool (a study's worker) whole
        assert str(pickle.loads(pickle.dumps(caught.value))) == str(caught.value)


# --- 2. an unusable cache directory ---------------------------------------------------------


def test_an_unusable_cache_dir_named_by_the_variable_is_a_clear_error(tmp_path):
    (tmp_path / "file").write_text("a file, not a directory")
    cache = tmp_path / "file" / "cache"
    out = tmp_path / "out"
    run = solve(out, cache)
    assert run.returncode == 2, run.stderr
    assert run.stderr.strip().splitlines()[-1] == (
        f"rh5opt: error: cannot use {str(cache)!r} as rh5opt's cache directory (Not a directory); "
        f"set {CACHE_DIR_ENV} to a writable directory (it names this one) or unset it to use "
        "~/.cache/rh5opt")
    assert not out.exists()  # said before the output folder is touched


@pytest.mark.parametrize("refuse", ["access", "create"])
def test_a_cache_dir_that_refuses_writes_is_detected(tmp_path, monkeypatch, refuse):
    """No permission (os.access) or a read-only mount (creating a file fails): as root,
    chmod stops nobody, so the refusals are planted."""
    cache = (tmp_path / "cache").resolve()
    monkeypatch.setenv(CACHE_DIR_ENV, str(cache))
    if refuse == "access":
        monkeypatch.setattr(cache_module.os, "access", lambda path, mode: Path(path) != cache)
        reason = "Permission denied"
    else:
        def read_only(*args, **kwargs):
            raise OSError(errno.EROFS, os.strerror(errno.EROFS))
        monkeypatch.setattr(cache_module.tempfile, "mkstemp", read_only)
        reason = os.strerror(errno.EROFS)
    with pytest.raises(ValueError, match=re.escape(f"cannot use {str(cache)!r} as rh5opt's cache "
                                                   f"directory ({reason}); set {CACHE_DIR_ENV}")):
        usable_cache_dir()


def test_an_unusable_default_cache_dir_falls_back_to_a_temporary_one_with_one_warning(tmp_path, monkeypatch):
    (tmp_path / "file").write_text("a file, not a directory")
    monkeypatch.delenv(CACHE_DIR_ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "file"))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        first = usable_cache_dir()
        second = usable_cache_dir()  # the variable now names the temporary directory
    try:
        assert [w.category for w in caught] == [CacheDirWarning]
        message = str(caught[0].message)
        assert f"the cache directory {str(tmp_path / 'file' / 'rh5opt')!r} cannot be used (Not a directory)" in message
        assert f"temporary directory {str(first)!r}, deleted when this process ends" in message
        assert "compiles its knot functions again" in message and f"Set {CACHE_DIR_ENV}" in message
        assert first == second and first.is_dir() and os.environ[CACHE_DIR_ENV] == str(first)
    finally:
        shutil.rmtree(first, ignore_errors=True)


FALLBACK_CHILD = """
import os, sys
import casadi as ca
from rh5opt.codegen import compile_function, library_path
x = ca.SX.sym("x", 2)
f = compile_function(ca.Function("fallback_probe", [x], [ca.sin(x) * x[0]]), verbose=False)
print(library_path(f))
print(os.environ["RH5OPT_CACHE_DIR"])
print(float(f([0.5, 2.0])[1]))
"""


def test_a_process_with_an_unusable_default_cache_dir_compiles_into_a_temporary_one(tmp_path):
    """End to end in a process of its own: the library is compiled into the temporary
    directory (which the variable names for the processes it starts), the warning comes
    once, and the directory is gone when the process has ended."""
    (tmp_path / "file").write_text("a file, not a directory")
    env = {k: v for k, v in env_with(tmp_path).items() if k != CACHE_DIR_ENV}
    env["XDG_CACHE_HOME"] = str(tmp_path / "file")
    run = subprocess.run([sys.executable, "-c", FALLBACK_CHILD], env=env, capture_output=True,
                         text=True, timeout=LIMIT)
    assert run.returncode == 0, run.stderr
    library, variable, value = run.stdout.split()
    said = re.findall(r"CacheDirWarning: .*temporary directory '([^']+)'", run.stderr)
    assert said == [variable], run.stderr
    assert Path(library).parent == Path(variable) / "codegen"
    assert float(value) == np.sin(2.0) * 0.5
    assert not Path(variable).exists()


# --- 3. two runs into one folder ------------------------------------------------------------


def test_a_run_into_a_folder_another_run_holds_is_refused_untouched(warm, tmp_path):
    """The test holds the folder's lock as a running rh5opt would (its running summary
    names it): the second run refuses at once and changes nothing."""
    cache = copy_cache(warm[0], tmp_path / "cache")
    out = tmp_path / "out"
    out.mkdir()
    (out / "summary.json").write_text(json.dumps({"command": "solve", "status": "running",
                                                  "pid": os.getpid(), "started_at": "T0"}))
    (out / "solution.npz").write_bytes(b"being written by the other run")
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    fd = os.open(out, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        run = solve(out, cache)
    finally:
        os.close(fd)
    assert run.returncode == 2, run.stderr
    assert run.stderr.strip().splitlines()[-1] == (
        f"rh5opt: error: another rh5opt run (pid {os.getpid()}, solve, started at T0) is writing "
        f"into {str(out)!r}; wait until it ends or choose another output directory (nothing was "
        "changed)")
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_a_report_into_a_folder_a_run_holds_is_refused_untouched(warm, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    shutil.copy(warm[1], out / "solution.npz")
    fd = os.open(out, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        run = subprocess.run([sys.executable, "-c", CLI, "report", str(out), "--no-figures"],
                             env=env_with(tmp_path / "cache"), capture_output=True, text=True,
                             timeout=LIMIT)
    finally:
        os.close(fd)
    assert run.returncode == 2, run.stderr
    assert run.stderr.strip().splitlines()[-1] == (
        f"rh5opt: error: another rh5opt run is writing into {str(out)!r}; wait until it ends or "
        "choose another output directory (nothing was changed)")
    assert sorted(p.name for p in out.iterdir()) == ["solution.npz"]


def test_two_solves_into_one_folder_at_once_never_mix_their_files(warm, tmp_path):
    """Whatever the interleaving: each run converges or refuses with the busy message, one
    at least converges, and the folder holds one complete run (and, if both ran, the
    other complete in previous_run/)."""
    cache = copy_cache(warm[0], tmp_path / "cache")
    out = tmp_path / "out"
    runs = [start_solve(out, cache) for _ in range(2)]
    results = [(run.wait(timeout=LIMIT), run.communicate()[1]) for run in runs]
    for code, err in results:
        assert code == 0 or (code == 2 and "is writing into" in err.splitlines()[-1]), err
    assert 0 in [code for code, _ in results]
    summary = assert_converged_run(out, warm[1])
    if [code for code, _ in results] == [0, 0]:
        assert summary["previous_run"] == "previous_run"
        assert_converged_run(out / "previous_run", warm[1])


# --- 4. kill -9 ---------------------------------------------------------------------------


def test_kill_9_during_a_compile_is_repaired_by_the_next_run(warm, tmp_path):
    cache = copy_cache(warm[0], tmp_path / "cache", without=COLD)
    out = tmp_path / "out"
    run = start_solve(out, cache, start_new_session=True)
    deadline = time.monotonic() + LIMIT
    try:
        while not list((cache / "codegen").glob(".terminal_diff-*.so.*.part")):  # the compiler runs
            assert run.poll() is None and time.monotonic() < deadline, run.communicate()
            time.sleep(0.01)
        os.killpg(run.pid, signal.SIGKILL)  # the process and its compilers
    finally:
        run.communicate(timeout=LIMIT)
    assert run.returncode == -signal.SIGKILL
    assert summary_of(out)["status"] == "running"  # what the killed run left
    again = solve(out, cache)
    assert again.returncode == 0, again.stderr
    summary = assert_converged_run(out, warm[1])
    assert summary["previous_run_status"] == "unfinished"
    assert_cache_valid(cache)


@pytest.mark.parametrize("where", ["sidecar", "record", "output"])
def test_kill_9_during_a_write_is_repaired_by_the_next_run(warm, tmp_path, where):
    """Killed once a file was written under its temporary name, before it took its place:
    a library without its sidecar (rebuilt, with a warning), a structure without its
    record (built again, its libraries loaded), a solve without solution.npz (the next
    run deletes the temporary and moves the unfinished run aside)."""
    cache = tmp_path / "cache"
    out = tmp_path / "out"
    if where == "sidecar":
        copy_cache(warm[0], cache, without=COLD)
        kill_at = str(cache / "codegen" / "terminal_diff-*.json")
    elif where == "record":
        copy_cache(warm[0], cache, without=("structures",))
        kill_at = str(cache / "structures" / "*.json")
    else:
        copy_cache(warm[0], cache)
        kill_at = str(out / "solution.npz")
    run = solve(out, cache, child=KILLED_AT_REPLACE, env=env_with(cache, KILL_AT=kill_at))
    assert run.returncode == -signal.SIGKILL, run.stderr
    leftovers = list(cache.rglob(".*.part")) + temporaries(out)
    assert leftovers  # the temporary file, written in full, never moved into place
    # the rebuild of a library without its sidecar is a fallback this test is about: its
    # warning is expected, not an error (conftest makes fallbacks errors in children)
    again = solve(out, cache, env=env_with(cache, **{fallbacks.ENVIRONMENT: ""}))
    assert again.returncode == 0, again.stderr
    if where == "sidecar":
        assert "CacheRebuildWarning" in again.stderr and "metadata file" in again.stderr
    summary = assert_converged_run(out, warm[1])
    assert summary["previous_run_status"] == "unfinished"
    assert_cache_valid(cache)


# --- 5. same input, same bits -------------------------------------------------------------


def test_same_input_gives_the_same_solution_file_at_one_and_two_threads(warm, tmp_path):
    cache = copy_cache(warm[0], tmp_path / "cache")
    for name, threads in [("again", "1"), ("two", "2")]:
        run = solve(tmp_path / name, cache, "--threads", threads)
        assert run.returncode == 0, run.stderr
        assert_same_solution(tmp_path / name / "solution.npz", warm[1])


def test_a_plan_reported_elsewhere_does_not_carry_its_folder_s_unfinished_note(warm, tmp_path):
    """previous_run_status tells about one folder: Plan.report into another does not copy it."""
    import rh5opt.plan

    here = tmp_path / "here"
    here.mkdir()
    shutil.copy(warm[1], here / "solution.npz")
    (here / "summary.json").write_text(json.dumps({
        "status": "converged", "converged": True, "previous_run": "previous_run",
        "previous_run_status": "unfinished", "files": ["solution.npz", "summary.json"]}))
    there = rh5opt.plan.load(here).report(tmp_path / "there", figures=False)
    summary = summary_of(there)
    assert summary["converged"] is True and "previous_run_status" not in summary
