"""What produced a study point's result, so that a rerun reuses only results of the same code.

A point's id (:func:`rh5opt.study.spec.point_id`) names the *problem* (the edited case and
the solver); the same problem solved by another rh5opt, or for another robot description
behind the same case, is another result. Each record therefore carries a ``producer``:

- ``code``: :func:`code_digest`, a SHA-256 over every source file of the installed
  ``rh5opt`` package (``*.py``, ``*.c``, ``*.h``, found by walking the package folder, not
  listed by hand), as the worker that solved the point saw it;
- ``settings``: :func:`point_settings`, what the solve depended on besides the code: the
  solver, the case's ``[solver]`` table (``max_iter`` and the rest) and a digest of the robot
  the case loads (its Pinocchio model with limits, its start state, soles and foot size), so
  that an edited URDF or ``limits.csv`` behind an unchanged case counts;
- ``rh5opt``: the package version (informative only: the digest decides).

On resume, :func:`stale_reason` compares a finished record with what this process would
produce; a record that differs (or, from an older rh5opt, has no ``producer``) is solved
again, and the runner says how many points and why.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any

from rh5opt.codegen.sources import PACKAGE_ROOT, digest_files

#: The suffixes of the package's source files that the code digest covers.
SOURCE_SUFFIXES = (".py", ".c", ".h")

#: Reasons :func:`stale_reason` gives, one per class (the runner counts points per reason).
NO_PRODUCER = "recorded by an older rh5opt that did not record its code version"
OTHER_CODE = "solved by another rh5opt version"
OTHER_SETTINGS = "solved with other settings"


def code_digest() -> str:
    """SHA-256 (hex) of every ``*.py``/``*.c``/``*.h`` file of the imported ``rh5opt``
    package, by path relative to the package folder and content
    (:func:`rh5opt.codegen.sources.digest_files`). Read afresh on every call (~10 ms), so
    that a long-lived process sees edits as its workers do."""
    files = [p for p in PACKAGE_ROOT.rglob("*") if p.suffix in SOURCE_SUFFIXES and p.is_file()
             and "__pycache__" not in p.parts]
    return digest_files(files)


def robot_digest(robot: Any) -> str:
    """SHA-256 (hex) of what a solve takes from an ``rh5opt.robot.Robot``: its Pinocchio
    model (joints, inertias, frames and limits), its start state, soles and foot size."""
    digest = hashlib.sha256()
    digest.update(robot.model.saveToString().encode())
    digest.update(robot.x0.astype(float).tobytes())
    for array in (robot.lower_position_limit, robot.upper_position_limit, robot.velocity_limit,
                  robot.effort_limit):
        digest.update(array.astype(float).tobytes())
    digest.update(json.dumps([robot.soles, robot.foot_size, sorted(robot.locked_posture.items())],
                             default=list).encode())
    return digest.hexdigest()


def point_settings(point: Any, robot: Any) -> dict[str, Any]:
    """The settings a point's result depends on besides the code (see the module docstring);
    plain JSON values, compared for equality on resume."""
    return {"solver": point.solver, "case_solver": point.data.get("solver", {}),
            "robot": robot_digest(robot)}


def producer(code: str, settings: dict[str, Any]) -> dict[str, Any]:
    """The ``producer`` field of a record."""
    import rh5opt

    return {"code": code, "rh5opt": rh5opt.__version__, "settings": settings}


def stale_reason(record: dict[str, Any], code: str, settings: dict[str, Any]) -> str | None:
    """Why ``record`` is not the result that the code of digest ``code`` would produce for a
    point with ``settings`` (one of :data:`NO_PRODUCER`, :data:`OTHER_CODE`,
    :data:`OTHER_SETTINGS` followed by the keys that differ), or None when it is."""
    made_by = record.get("producer")
    if not isinstance(made_by, dict) or "code" not in made_by:
        return NO_PRODUCER
    if made_by["code"] != code:
        return OTHER_CODE
    theirs = made_by.get("settings")
    if theirs != settings:
        theirs = theirs if isinstance(theirs, dict) else {}
        keys = sorted(k for k in {*settings, *theirs} if settings.get(k) != theirs.get(k))
        return f"{OTHER_SETTINGS} ({', '.join(keys)})"
    return None
