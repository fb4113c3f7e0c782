"""Running a study: validate, compile once, fan the points out, write each as it finishes.

The order of work, and why:

1. every point's first problem is built in this process (milliseconds each), so that a bad
   value fails before anything runs (``ValueError``, nothing written);
2. a Dask scheduler, if asked for, is connected (an unreachable one fails here);
3. points already finished in the output folder (``points/<id>.json``, see
   :mod:`rh5opt.study.spec` for the id) are skipped when their record's ``producer`` is
   this code with the point's settings (:mod:`rh5opt.study.provenance`); the others are
   solved again, and a line per reason says how many and which (e.g. "2 points re-solved:
   solved by another rh5opt version: ...");
4. the knot functions are compiled once here, for one point of each distinct structure set
   (:meth:`~rh5opt.study.spec.StudyPoint.structure_signature`), into the shared cache:
   workers then load them instead of compiling the same code concurrently;
5. the points run on the backend, larger ones first (fewer idle workers at the end); each
   result is written at once: the point's earlier record, if any, is removed, then
   ``points/<id>/summary.json`` and ``solution.npz`` are written, then the
   record ``points/<id>.json`` (atomically, last: its presence means "finished"), then a line
   in ``log.jsonl``; ``study.json``/``.csv``/``.md`` are rewritten after every point, the
   figure at the end.

Ctrl-C or SIGTERM stops the workers and keeps every finished point; rerunning the same
command solves only the rest. A point that fails or does not converge is recorded with its
status and does not stop the study (``retry_failed`` solves points that could not be solved,
status "failed", again).

A ``kill -9`` loses at most the points being solved or written: the point's files are written
first, each atomically, and its record last (atomically), and only a record marks a point
finished. Tests stop a study at a known place through the handshake of
:func:`rh5opt.study.worker.gate` (the environment variable ``RH5OPT_STUDY_GATE``).
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import sys
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rh5opt.util.atomic import atomic_output, write_text_atomic
from rh5opt.study.outputs import write_outputs
from rh5opt.study.progress import Progress, format_duration
from rh5opt.study.provenance import code_digest, point_settings, producer, stale_reason
from rh5opt.study.records import FAILED, make_record, relabel
from rh5opt.study.spec import Study, StudyPoint
from rh5opt.study.worker import KEPT_FILES, gate, task_of

POINTS_DIR = "points"
LOG = "log.jsonl"


class StudyInterrupted(Exception):
    """The study was stopped by a signal; ``signum`` says which (finished points are kept)."""

    def __init__(self, signum: int):
        super().__init__(f"interrupted by {signal.Signals(signum).name}")
        self.signum = signum


@dataclass
class StudyRun:
    """What :func:`run_study` did."""

    study: Study
    out: Path
    records: dict[str, dict]      # by point id, every finished point (this run and earlier)
    solved: list[str]             # ids solved by this run
    skipped: list[str]            # ids found finished
    wall_time_s: float
    backend: str
    stale: dict[str, list[str]] = field(default_factory=dict)   # reason → ids solved again

    @property
    def complete(self) -> bool:
        return all(p.id in self.records for p in self.study.points)


def _read_record(path: Path, point: StudyPoint) -> dict | None:
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None   # absent, or not a record (e.g. edited by hand): solve the point again
    return record if isinstance(record, dict) and record.get("id") == point.id else None


def finished_records(study: Study, out: Path, settings: dict[str, dict] | None = None,
                     stale: dict[str, list[str]] | None = None) -> dict[str, dict]:
    """The records of ``study``'s points already in ``out`` (by id).

    With ``settings`` (by point id, :func:`~rh5opt.study.provenance.point_settings`), only
    records this code (:func:`~rh5opt.study.provenance.code_digest`) would produce with
    those settings count as finished; each other one is left out and its id appended to
    ``stale[reason]`` (reasons of :func:`~rh5opt.study.provenance.stale_reason`).
    """
    code = code_digest() if settings is not None else ""
    found = {}
    for point in study.points:
        record = _read_record(out / POINTS_DIR / f"{point.id}.json", point)
        if record is None:
            continue
        if settings is not None:
            reason = stale_reason(record, code, settings[point.id])
            if reason is not None:
                if stale is not None:
                    stale.setdefault(reason, []).append(point.id)
                continue
        found[point.id] = relabel(record, point)
    return found


def _validate(points: list[StudyPoint]) -> tuple[dict[str, int], dict[str, dict]]:
    """Build each point's first problem; return its size (knots × problems) and its
    settings (:func:`~rh5opt.study.provenance.point_settings`), by id."""
    robots: dict[str, Any] = {}
    sizes, settings = {}, {}
    for point in points:
        key = json.dumps(point.case.robot_spec, sort_keys=True, default=str)
        try:
            if key not in robots:
                robots[key] = point.case.robot()
            problem = point.case.build(robots[key])
        except ValueError as error:
            raise ValueError(f"study point {point.label!r}: {error}") from None
        sizes[point.id] = (problem.T + 1) * point.case.count
        settings[point.id] = point_settings(point, robots[key])
    return sizes, settings


def warm_up(points: list[StudyPoint], *, verbose: bool = True) -> int:
    """Compile the knot functions of one point per distinct structure set; return how many."""
    from rh5opt.compiled import CompiledProblem

    representatives: dict[str, StudyPoint] = {}
    for point in points:
        representatives.setdefault(point.structure_signature(), point)
    for point in representatives.values():
        start = time.perf_counter()
        if point.solver == "ipopt":
            from rh5opt.transcription import solve_ipopt

            solve_ipopt(point.case.build(), max_iter=0, verbose=False)   # compiles, no solve
        else:
            CompiledProblem(point.case.build(), verbose=False)
        if verbose:
            print(f"rh5opt: knot functions of {point.label} ready in "
                  f"{time.perf_counter() - start:.1f} s", file=sys.stderr)
    return len(representatives)


def _write_point(out: Path, point: StudyPoint, result: dict, run_id: str,
                 settings: dict) -> dict:
    """Write a finished point: its files, then its record (the mark of "finished"). The
    point's earlier record goes first and its earlier files that this result lacks with
    it, so that a kill at any moment leaves no record beside files of another solve."""
    folder = out / POINTS_DIR / point.id
    (out / POINTS_DIR / f"{point.id}.json").unlink(missing_ok=True)
    for name in KEPT_FILES:
        data = result.get("files", {}).get(name)
        if data is not None:
            with atomic_output(folder / name) as tmp:
                tmp.write_bytes(data)
        else:
            (folder / name).unlink(missing_ok=True)
    # A worker that died reports no code: the failure is this process's record of it.
    record = make_record(point, result, producer(result.get("code") or code_digest(), settings))
    gate("record", point.id)
    write_text_atomic(out / POINTS_DIR / f"{point.id}.json",
                      json.dumps(record, indent=2, ensure_ascii=False, allow_nan=False) + "\n")
    _log(out, {"event": "finished", "id": point.id, "label": point.label,
               "status": record["status"], "run": run_id})
    return record


def _log(out: Path, event: dict) -> None:
    event = {"time": time.strftime("%Y-%m-%dT%H:%M:%S%z"), **event}
    with open(out / LOG, "a", encoding="utf-8") as fh:   # one short line: one write
        fh.write(json.dumps(event, ensure_ascii=False) + "\n")


def _point_text(record: dict) -> str:
    cells = record.get("limits")
    limits = " ".join(cells[c] for c in ("position", "torque", "velocity")) if cells else ""
    where = f"{record['section']}, " if record.get("section") else ""
    if record["status"] == FAILED:
        return f"{where}{record['label']}: failed: {record.get('error', '')}"
    it = f"{record['iterations']} it"
    return (f"{where}{record['label']}: {record['status']} ({it}), limits {limits}, "
            f"{(record['run'] or {}).get('wall_time_s', 0):.1f} s")


class _Signals:
    """While active, SIGINT, SIGTERM and SIGHUP raise :class:`StudyInterrupted` in the main
    thread, except inside :meth:`critical` (writing a finished point), where they wait for
    its end: a point whose result came back is never lost to a signal."""

    SIGNALS = tuple(s for s in (signal.SIGINT, signal.SIGTERM, getattr(signal, "SIGHUP", None))
                    if s is not None)

    def __init__(self):
        self._old: dict = {}
        self._depth = 0
        self._pending: int | None = None

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for s in self.SIGNALS:
                self._old[s] = signal.signal(s, self._handle)
        return self

    def _handle(self, signum, frame):
        if self._depth:
            self._pending = signum
            return
        raise StudyInterrupted(signum)

    @contextlib.contextmanager
    def critical(self):
        self._depth += 1
        try:
            yield
        finally:
            self._depth -= 1
        if not self._depth and self._pending is not None:
            signum, self._pending = self._pending, None
            raise StudyInterrupted(signum)

    def __exit__(self, *exc):
        for s, handler in self._old.items():
            signal.signal(s, handler)


def _count(n: int, noun: str) -> str:
    return f"{n} {noun}{'s' * (n != 1)}"


def run_study(study: Study, out_dir: str | os.PathLike, *, workers: int | None = None,
              scheduler: str | None = None, retry_failed: bool = False, progress: bool = True,
              figure: bool = True, connect_timeout: float = 10.0) -> StudyRun:
    """Solve every unfinished point of ``study`` into ``out_dir`` (see the module docstring).

    ``workers``: local processes (default: the cores); ``scheduler``: the address of a Dask
    distributed scheduler to run on instead (``connect_timeout``: seconds to wait for it;
    an unreachable one raises ``ValueError`` before anything is written). Raises :class:`StudyInterrupted` on Ctrl-C or
    SIGTERM, after writing the study's files for the points finished so far.
    """
    from rh5opt.study.backends import DaskBackend, LocalBackend

    start = time.perf_counter()
    out = Path(out_dir)
    sizes, settings = _validate(study.points)
    backend = DaskBackend(scheduler, timeout=connect_timeout) if scheduler else \
        LocalBackend(workers)
    try:
        if scheduler:
            backend.check_workers()
        (out / POINTS_DIR).mkdir(parents=True, exist_ok=True)
        stale: dict[str, list[str]] = {}
        records = finished_records(study, out, settings, stale)
        if retry_failed:
            records = {i: r for i, r in records.items() if r.get("status") != FAILED}
        todo = sorted((p for p in study.points if p.id not in records),
                      key=lambda p: (-sizes[p.id], p.index))
        skipped = [p.id for p in study.points if p.id in records]
        run_id = uuid.uuid4().hex[:12]
        where = backend.describe()
        if progress:
            print(f"rh5opt: study {study.name}: {_count(len(study.points), 'point')}, {len(skipped)} "
                  f"finished before, {len(todo)} to solve on {where}; results in {out}",
                  file=sys.stderr)
            labels = {p.id: p.label for p in study.points}
            for reason, ids in stale.items():
                print(f"rh5opt: study {study.name}: {_count(len(ids), 'point')} re-solved: {reason}: "
                      + ", ".join(labels[i] for i in ids), file=sys.stderr)
        by_id = {p.id: p for p in todo}
        solved: list[str] = []
        with _Signals() as signals:
            try:
                if todo:
                    _log(out, {"event": "start", "run": run_id, "study": study.name,
                               "todo": len(todo), "backend": where,
                               "stale": {reason: len(ids) for reason, ids in stale.items()}})
                    warm_up(todo, verbose=progress)
                    with Progress(len(todo), enabled=progress) as bar:
                        for result in backend.run([task_of(p) for p in todo]):
                            point = by_id[result["id"]]
                            with signals.critical():
                                record = _write_point(out, point, result, run_id,
                                                      settings[point.id])
                                records[point.id] = record
                                solved.append(point.id)
                            bar.point(_point_text(record))
                            write_outputs(study, records, out, figure=False)
                    _log(out, {"event": "done", "run": run_id, "solved": len(solved)})
            except StudyInterrupted as stop:
                backend.close()
                _log(out, {"event": "interrupted", "run": run_id, "signal": stop.signum,
                           "solved": len(solved)})
                write_outputs(study, records, out, figure=False)
                raise
        write_outputs(study, records, out, figure=figure)
    finally:
        if scheduler:
            backend.shutdown()
        else:
            backend.close()
    wall = time.perf_counter() - start
    if progress:
        print(f"rh5opt: study {study.name}: solved {_count(len(solved), 'point')} in "
              f"{format_duration(wall)} ({wall:.1f} s) on {where}", file=sys.stderr)
    return StudyRun(study, out, records, solved, skipped, wall, where, stale)
