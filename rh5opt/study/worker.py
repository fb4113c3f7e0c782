"""What runs on a worker: solve one point and classify its limits.

:func:`solve_point` takes a plain dict (the point's case data) and returns a plain dict, so
that it runs the same in a local process and on a Dask worker of another machine; it writes
nothing where the study lives: the solution and summary come back as bytes and the parent
writes them. It never raises: a failure comes back as ``{"error": ..., "traceback": ...}``,
so one bad point does not stop a study.
"""

from __future__ import annotations

import os
import socket
import tempfile
import time
import traceback
from pathlib import Path
from typing import Any

#: Files of a point's solve that the study keeps (in ``points/<id>/``).
KEPT_FILES = ("summary.json", "solution.npz")
#: The environment variable that switches on the interruption handshake (:func:`gate`).
GATE_ENV = "RH5OPT_STUDY_GATE"
#: Seconds between looks for a gate's release file.
_GATE_POLL_S = 0.005


def gate(stage: str, point_id: str) -> None:
    """A handshake for tests that interrupt a study at a known place; nothing unless the
    environment variable :data:`GATE_ENV` names a folder. Then: announce ``stage`` of the
    point by creating ``<folder>/<stage>-<id>``, and wait until ``<folder>/<stage>-<id>.go``
    exists. Stages: ``"solve"`` (in the worker, before the point is solved) and ``"record"``
    (in the runner, after the point's files and before its record, the last write).
    """
    folder = os.environ.get(GATE_ENV)
    if not folder:
        return
    announce = Path(folder) / f"{stage}-{point_id}"
    announce.touch()
    release = announce.with_name(announce.name + ".go")
    while not release.exists():
        time.sleep(_GATE_POLL_S)


def task_of(point) -> dict[str, Any]:
    """The payload :func:`solve_point` needs for a :class:`~rh5opt.study.spec.StudyPoint`."""
    return {"id": point.id, "data": point.data, "source": point.source, "label": point.label,
            "solver": point.solver}


def _ratios(limits, report) -> dict[str, dict[str, float]]:
    """Peak |v| and |τ| of each joint over its limit (the figure's quantity)."""
    out: dict[str, dict[str, float]] = {"velocity": {}, "torque": {}}
    for j, joint in enumerate(report.joints):
        for kind, limit in (("velocity", limits.velocity[j]), ("torque", limits.effort[j])):
            peak = getattr(joint, kind).peak
            out[kind][joint.joint] = float(peak / limit) if limit > 0 and limit != float("inf") \
                else 0.0
    return out


def _only_after_impacts(solution, model, limits) -> list[str]:
    """Joints whose velocity exceeds its limit only in states right after an impulse.

    The impact map (restitution 0) changes velocities at once; whether such a state counts
    is a choice of the classification (:mod:`rh5opt.analysis.limits` counts it), so the
    study reports these joints beside the cell.
    """
    import numpy as np

    from rh5opt.analysis.kinematics import split_states
    from rh5opt.analysis.limits import EXCESS_RTOL

    _, vs = split_states(model, solution.xs)
    kinds = np.array(solution.knot_kinds)
    after = np.zeros(len(kinds), dtype=bool)
    after[np.flatnonzero(kinds[:-1] == "impulse") + 1] = True
    joints = []
    for j, name in enumerate(limits.names):
        excess = np.abs(vs[:, limits.v_index[j]]) - limits.velocity[j]
        tolerance = EXCESS_RTOL * max(1.0, limits.velocity[j])
        if excess[after].max(initial=-np.inf) > tolerance and excess[~after].max() <= tolerance:
            joints.append(name)
    return joints


def classify(solution, robot) -> dict[str, Any]:
    """What a study records of a solution's limits: ``limits``
    (:meth:`~rh5opt.analysis.limits.LimitsReport.to_dict`), ``ratios`` (peak |v| and |τ|
    over the limit per joint) and ``velocity_only_after_impacts`` (joint names)."""
    from rh5opt.analysis import analyze

    analysis = analyze(solution, robot)
    return {"limits": analysis.limits.to_dict(),
            "ratios": _ratios(analysis.joint_limits, analysis.limits),
            "velocity_only_after_impacts": _only_after_impacts(solution, robot.model,
                                                               analysis.joint_limits)}


def solve_point(task: dict[str, Any]) -> dict[str, Any]:
    """Solve the point of ``task`` (see :func:`task_of`); return its summary and limits,
    and ``code``, the digest of the rh5opt that solved it
    (:func:`~rh5opt.study.provenance.code_digest`)."""
    start = time.perf_counter()
    result: dict[str, Any] = {"id": task["id"], "worker": f"{socket.gethostname()}:{os.getpid()}"}
    try:
        from rh5opt.results.solution import Solution
        from rh5opt.pipeline import solve_case
        from rh5opt.study.provenance import code_digest
        from rh5opt.study.spec import rebuild_case

        result["code"] = code_digest()
        gate("solve", task["id"])
        case = rebuild_case(task["data"], task["source"])
        with tempfile.TemporaryDirectory(prefix="rh5opt-study-") as tmp:
            summary = solve_case(case, tmp, verbose=False, outputs=False,
                                 solver=task.get("solver", "fddp"))
            result["summary"] = summary
            result["files"] = {name: (Path(tmp) / name).read_bytes() for name in KEPT_FILES
                               if (Path(tmp) / name).is_file()}
            if (Path(tmp) / "solution.npz").is_file():
                solution = Solution.load(Path(tmp) / "solution.npz")
                result.update(classify(solution, case.robot()))
    except Exception as error:  # noqa: BLE001 - any failure is the point's status, not the study's
        result["error"] = f"{type(error).__name__}: {error}"
        result["traceback"] = traceback.format_exc()
    result["wall_time_s"] = time.perf_counter() - start
    return result


def check_worker() -> str:
    """What a Dask worker runs first: proves it can import rh5opt (returns its version)."""
    import rh5opt

    return rh5opt.__version__

