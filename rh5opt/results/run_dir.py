"""The output folder of one run: no stale results, a summary that always tells the truth.

Every command that writes results into a folder (``rh5opt solve``, later ``simulate``,
``study``, ``mpc``) goes through :class:`RunDirectory`, whose lifecycle is

1. **check** (:func:`check_output_dir`, nothing written): the path is a directory or can
   be created as one; an existing *file* is refused with a clear message;
2. **start** (:meth:`RunDirectory.start`): the outputs of an earlier run in the folder
   (the files its ``summary.json`` lists, plus every file name the command writes) are
   moved into ``previous_run/`` (replacing the one before, and only if rh5opt made it),
   then a ``summary.json`` saying ``"status": "running"`` is written: from this moment no
   earlier result sits beside the new ones looking current;
3. **write** the outputs (atomically, :mod:`rh5opt.util.atomic`), telling the run
   which ones (:meth:`RunDirectory.record`), and keep :attr:`RunDirectory.progress`
   up to date (what an interrupted summary reports);
4. **finalize** (:meth:`RunDirectory.finish`): the final ``summary.json``, with the
   list of files the run wrote; or, if the run ends by an exception inside the
   ``with`` block, ``"status": "interrupted"`` (SIGINT/SIGTERM, see
   :mod:`rh5opt.util.interrupts`; with the signal name and exit status) or ``"status":
   "error"`` (with the message). Either way ``"converged"`` is false and the exception
   goes on to the caller.

One run at a time per folder: :meth:`RunDirectory.start` takes an exclusive ``flock`` on
the folder itself (no extra file), held until the ``with`` block ends (the kernel drops
it when the process dies, even by ``kill -9``). A second run into the same folder while
the first holds it is refused at once with :class:`OutputDirBusy` (a ValueError: the CLI
prints it and exits 2) before it touches anything, naming the running one's pid from its
``summary.json``. Two runs therefore never mix their files: one writes, the other
refuses, or (if the first had ended) the second moves the first's results aside as usual.

A run killed without a chance to write its last summary (``kill -9``, power loss) leaves
a ``summary.json`` that still says ``"running"`` and at most the temporary files of the
outputs it was writing (:func:`rh5opt.util.atomic.temporary_target`), never a truncated
output under its final name. The next run in the folder deletes those temporaries (under
the lock, so no live run is writing them) and moves the rest aside as usual; its summary
then says ``"previous_run_status": "unfinished"``.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from rh5opt.util.atomic import temporary_target
from rh5opt.util.interrupts import interruption_of
from rh5opt.util.json_output import json_safe, write_json_atomic

try:  # POSIX; elsewhere a second run in the same folder is not detected
    import fcntl
except ImportError:  # pragma: no cover - Windows
    fcntl = None  # type: ignore[assignment]

SUMMARY_FILE = "summary.json"
PREVIOUS_DIR = "previous_run"
_MARKER = ".rh5opt-previous-run"

RUNNING, INTERRUPTED, ERROR = "running", "interrupted", "error"


class OutputDirBusy(ValueError):
    """Another process is running an rh5opt command into the same output folder."""


def check_output_dir(path: str | os.PathLike) -> Path:
    """``path`` as an output folder, checked without writing anything.

    ValueError if it is an existing file, if one of its parents is a file, or if the
    folder (or the nearest existing parent, when it is to be created) is not writable.
    """
    out = Path(path)
    if out.exists() and not out.is_dir():
        raise ValueError(f"output directory {str(out)!r} is an existing file, not a directory; "
                         "give a directory (it is created if missing)")
    existing = out
    while not existing.exists():
        if existing.parent == existing:
            break
        existing = existing.parent
    if existing != out and not existing.is_dir():
        raise ValueError(f"cannot create output directory {str(out)!r}: {str(existing)!r} is a file")
    if existing.exists() and not os.access(existing, os.W_OK | os.X_OK):
        raise ValueError(f"cannot write into {str(existing)!r} (permission denied); "
                         f"choose another output directory than {str(out)!r}")
    return out


def lock_folder(path: str | os.PathLike) -> int | None:
    """Take the exclusive lock of the output folder ``path`` (an existing directory) for
    this process; return what :func:`unlock_folder` takes (None where there are no locks).

    Raises :class:`OutputDirBusy` at once if another process holds it, naming it (pid,
    command, start) from the folder's running summary when there is one.
    """
    if fcntl is None:
        return None
    fd = os.open(path, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise OutputDirBusy(f"another rh5opt run{_holder(Path(path))} is writing into "
                            f"{str(path)!r}; wait until it ends or choose another output "
                            "directory (nothing was changed)") from None
    except OSError:
        os.close(fd)  # a file system without flock: run unlocked, as before
        return None
    return fd


def unlock_folder(lock: int | None) -> None:
    """Drop a lock taken by :func:`lock_folder` (closing the descriptor drops the flock)."""
    if lock is not None:
        os.close(lock)


def _read_summary(folder: Path) -> dict | None:
    """The ``summary.json`` in ``folder`` as a dict, or None where there is none readable."""
    try:
        summary = json.loads((folder / SUMMARY_FILE).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    return summary if isinstance(summary, dict) else None


def _holder(folder: Path) -> str:
    """`` (pid N, solve, started at T)`` from a running summary in ``folder``, if it reads."""
    summary = _read_summary(folder)
    if summary is None or summary.get("status") != RUNNING:
        return ""
    parts = [f"pid {summary['pid']}" if "pid" in summary else "",
             str(summary.get("command", "")),
             f"started at {summary['started_at']}" if summary.get("started_at") else ""]
    text = ", ".join(p for p in parts if p)
    return f" ({text})" if text else ""


def _inside(rel: str) -> bool:
    parts = Path(rel).parts
    return bool(parts) and not Path(rel).is_absolute() and ".." not in parts


class RunDirectory:
    """One run's output folder (see the module docstring for the lifecycle).

    ``outputs`` names the files and folders (relative to the output folder) that the
    command writes: an earlier run's copies of them are moved aside at :meth:`start`
    even when that run left no summary.

    Use as a context manager around the run, after :meth:`start`::

        run = RunDirectory(out, "solve", outputs=("solution.npz", "figures"))
        with run.start({"case": name}):
            ...                       # write files, run.record(...), run.progress[...] = ...
            summary = run.finish({...})

    The folder's lock (see the module docstring) is taken by :meth:`start` and dropped by
    :meth:`finish`, :meth:`end_interrupted`, :meth:`end_failed` or the end of the ``with``
    block, whichever comes first.
    """

    def __init__(self, path: str | os.PathLike, command: str, outputs: Iterable[str] = ()):
        self.path = Path(path)
        self.command = command
        self.outputs = tuple(outputs)
        self.progress: dict[str, Any] = {}
        self.files: list[str] = []
        self.moved: list[str] = []
        self.finished = False
        self._t0 = time.perf_counter()
        self._started_at = ""
        self._lock_fd: int | None = None
        self._previous_unfinished = False

    @property
    def summary_path(self) -> Path:
        return self.path / SUMMARY_FILE

    # -- lifecycle ----------------------------------------------------------------------
    def start(self, info: dict | None = None) -> RunDirectory:
        """Create the folder and lock it (:class:`OutputDirBusy` if another run holds it),
        delete the temporaries of a killed run, move an earlier run's outputs aside and
        write a "running" summary (with this process's pid)."""
        check_output_dir(self.path)
        self.path.mkdir(parents=True, exist_ok=True)
        self._lock()
        try:
            earlier = _read_summary(self.path)
            # a "running" summary whose writer is gone (we hold the lock): killed or crashed
            self._previous_unfinished = earlier is not None and earlier.get("status") == RUNNING
            self._remove_temporaries()
            self._move_previous(earlier)
            self._started_at = time.strftime("%Y-%m-%dT%H:%M:%S%z")
            self._t0 = time.perf_counter()
            self.progress = {"command": self.command, **(info or {})}
            self._write({**self.progress, "status": RUNNING, "converged": False,
                         "pid": os.getpid()})
        except BaseException:
            self._unlock()
            raise
        return self

    def record(self, *paths: str | os.PathLike) -> None:
        """Note files written by this run, given as written (the folder joined with a name)."""
        for p in paths:
            rel = os.path.relpath(os.path.abspath(p), os.path.abspath(self.path))
            if _inside(rel) and rel not in self.files:
                self.files.append(rel)

    def finish(self, summary: dict) -> dict:
        """Write the final summary (``summary`` plus the run's files); return what was written."""
        self.finished = True
        try:
            return self._write(summary)
        finally:
            self._unlock()  # the run is over: the folder is free for the next one

    def end_interrupted(self, error: BaseException) -> dict:
        """Write the summary of a run stopped by a signal (what it had done so far)."""
        name, status = interruption_of(error)
        self.finished = True
        try:
            return self._write({**self.progress, "status": INTERRUPTED, "converged": False,
                                "signal": name, "exit_status": status,
                                "message": f"the run was interrupted by {name}; its results "
                                           "are incomplete"})
        finally:
            self._unlock()

    def end_failed(self, error: BaseException) -> dict:
        """Write the summary of a run that stopped on an error."""
        self.finished = True
        try:
            return self._write({**self.progress, "status": ERROR, "converged": False,
                                "message": f"{type(error).__name__}: {error}"})
        finally:
            self._unlock()

    def __enter__(self) -> RunDirectory:
        return self

    def __exit__(self, kind, error, traceback) -> bool:
        try:
            if error is not None and not self.finished:
                try:
                    if isinstance(error, KeyboardInterrupt):
                        self.end_interrupted(error)
                    elif isinstance(error, Exception):
                        self.end_failed(error)
                except OSError:
                    pass  # e.g. the disk is full: the error that ended the run is the one to tell
        finally:
            self._unlock()
        return False

    # -- internals ----------------------------------------------------------------------
    def _lock(self) -> None:
        if self._lock_fd is None:
            self._lock_fd = lock_folder(self.path)

    def _unlock(self) -> None:
        fd, self._lock_fd = self._lock_fd, None
        unlock_folder(fd)

    def _remove_temporaries(self) -> None:
        """Delete the temporary files of outputs that a killed run was writing (call only
        under the lock: no live run writes them then)."""
        ours = {SUMMARY_FILE, *self.outputs}
        for folder in [self.path, *(self.path / n for n in self.outputs)]:
            if not folder.is_dir() or folder.is_symlink():
                continue
            for leftover in folder.iterdir():
                target = temporary_target(leftover.name)
                # in the folder itself only those of rh5opt's outputs; inside an output folder
                # (figures/) every one
                if target is not None and leftover.is_file() and (folder != self.path or target in ours):
                    leftover.unlink(missing_ok=True)

    def _write(self, summary: dict) -> dict:
        content = {**summary}
        content["files"] = sorted(f for f in {*self.files, SUMMARY_FILE}
                                  if (self.path / f).exists() or f == SUMMARY_FILE)
        if self.moved:
            content["previous_run"] = PREVIOUS_DIR
            if self._previous_unfinished:
                content["previous_run_status"] = "unfinished"
        content["started_at"] = self._started_at
        content["elapsed_s"] = time.perf_counter() - self._t0
        # ASCII-escaped, as summary.json has always been written.
        write_json_atomic(self.summary_path, content, ensure_ascii=True)
        return json_safe(content)

    def _previous_files(self, earlier: dict | None) -> list[str]:
        """What to move aside: rh5opt's outputs and the files the earlier summary (None: no
        summary, or not one we can read; it is moved aside as it is) lists."""
        names = [SUMMARY_FILE, *self.outputs]
        listed = earlier.get("files", []) if earlier is not None else []
        names += [f for f in listed if isinstance(f, str)]
        unique = dict.fromkeys(n for n in names if _inside(n) and Path(n).parts[0] != PREVIOUS_DIR)
        return [n for n in unique if (self.path / n).exists() or (self.path / n).is_symlink()]

    def _move_previous(self, earlier: dict | None) -> None:
        names = self._previous_files(earlier)
        if not names:
            return
        aside = self.path / PREVIOUS_DIR
        if aside.exists():
            if not (aside / _MARKER).is_file():
                raise ValueError(f"{str(self.path)!r} holds an earlier run's results and a folder "
                                 f"{PREVIOUS_DIR!r} that rh5opt did not create; move it away or "
                                 "choose another output directory")
            shutil.rmtree(aside)
        aside.mkdir()
        (aside / _MARKER).write_text(
            f"Moved here by rh5opt {self.command} at {time.strftime('%Y-%m-%dT%H:%M:%S%z')}: the "
            "outputs of the run before it in the folder above. Replaced by the next run.\n")
        for name in names:
            source = self.path / name
            if not (source.exists() or source.is_symlink()):
                continue  # inside a folder moved before it ("figures/task_space.png" after "figures")
            target = aside / name
            target.parent.mkdir(parents=True, exist_ok=True)
            os.replace(self.path / name, target)
            self.moved.append(name)
