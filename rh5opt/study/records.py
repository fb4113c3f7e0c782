"""One record per point: what ``study.json`` lists and ``points/<id>.json`` holds.

A record has ``id``, ``index``, ``case``, ``label``, ``section``, ``params`` (what varies),
``overrides`` (every key path set on the case), ``status`` (the solver's: "converged",
"max_iter", "acceptable", ...; :data:`FAILED` when the point could not be solved, with
``error`` saying why), ``converged``,
``cost``, ``iterations``, ``stop``, ``max_gap``, ``limits`` (the Table 5.4 cells
{"position", "torque", "velocity"}: "✓", "(✓)", "✗ n"), ``exceeding`` (per kind, the joints
beyond their limit: peak, limit, excess and where), ``torque_saturated`` (joints held at
their torque limit for longer than 50 ms, and how long), ``ratios`` (peak |v| and |τ| over
the limit, per joint), for Table 5.4 ``thesis`` (its cells) and ``match`` (cell by cell),
``diagnostics`` (facts behind borderline cells: the longest torque saturation, the joints
whose velocity exceeds only right after an impact and the velocity cell without those
states), ``dir`` (the point's summary.json and solution.npz), ``producer`` (the digest of the
code that solved it and the settings it depended on: :mod:`rh5opt.study.provenance`; a rerun
reuses the record only when both are its own) and ``run`` (where and how long it ran: the only
field that differs between two runs of the same point by the same code).
"""

from __future__ import annotations

import time
from typing import Any

from rh5opt.study.table54 import CATEGORIES, cells_match

#: The status of a point that could not be solved (an exception, a worker that died): not a
#: solver status, so that it cannot be mistaken for one (Ipopt has a status "error").
FAILED = "failed"
#: The record field that depends on the run (machine, timing), not on the point.
RUN_FIELD = "run"


def _exceeding(limits: dict, ratios: dict) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = {c: [] for c in CATEGORIES}
    for joint in limits["joints"]:
        for category in CATEGORIES:
            check = joint[category]
            if not check["exceeded"]:
                continue
            item = {"joint": joint["joint"], "peak": check["peak"],
                    "max_excess": check["max_excess"], "max_excess_rel": check["max_excess_rel"],
                    "time_s": check["time_s"]}
            if category in ratios:
                item["peak_over_limit"] = ratios[category][joint["joint"]]
            out[category].append(item)
    return out


def make_record(point, result: dict[str, Any],
                producer: dict[str, Any] | None = None) -> dict[str, Any]:
    """The record of ``point`` from what :func:`~rh5opt.study.worker.solve_point` returned;
    ``producer``: :func:`rh5opt.study.provenance.producer` (None: not recorded, so that a
    rerun solves the point again)."""
    summary = result.get("summary") or {}
    record: dict[str, Any] = {
        "id": point.id, "index": point.index, "case": point.case.name, "label": point.label,
        "section": point.section, "params": dict(point.params), "overrides": dict(point.overrides),
        "solver": point.solver,
        "status": FAILED if "error" in result or not summary else summary["status"],
        "converged": bool(summary.get("converged", False)) and "error" not in result,
        "cost": summary.get("cost"), "iterations": summary.get("iterations"),
        "stop": summary.get("stop"), "max_gap": summary.get("max_gap"),
        "max_cop_outside_m": summary.get("max_cop_outside_m"),
        "problems": summary.get("problems"),
        "limits": None, "exceeding": None, "torque_saturated": None, "ratios": None,
        "diagnostics": None,
    }
    limits = result.get("limits")
    if limits is not None:
        ratios = result.get("ratios", {})
        record["limits"] = dict(limits["table"])
        record["exceeding"] = _exceeding(limits, ratios)
        record["torque_saturated"] = [
            {"joint": j["joint"], "longest_s": j["longest_torque_saturation_s"]}
            for j in limits["joints"] if j["torque_saturated_over_50ms"]]
        record["ratios"] = ratios
        longest = max(limits["joints"], key=lambda j: j["longest_torque_saturation_s"])
        after = result.get("velocity_only_after_impacts", [])
        n = len(record["exceeding"]["velocity"]) - len(after)
        record["diagnostics"] = {
            "longest_torque_saturation": {"joint": longest["joint"],
                                          "s": longest["longest_torque_saturation_s"]},
            "velocity_only_after_impacts": after,
            "velocity_without_post_impact_states": f"✗ {n}" if n else "✓",
        }
    if point.thesis is not None:
        record["thesis"] = dict(point.thesis)
        record["match"] = cells_match(record["limits"], point.thesis)
    if "error" in result:
        record["error"] = result["error"]
        record["traceback"] = result.get("traceback", "")
    elif summary.get("message"):
        record["error"] = summary["message"]
    record["dir"] = f"points/{point.id}"
    if producer is not None:
        record["producer"] = producer
    record[RUN_FIELD] = {
        "worker": result.get("worker"),
        "wall_time_s": result.get("wall_time_s"),
        "solve_time_s": summary.get("solve_time_s"),
        "build_time_s": summary.get("build_time_s"),
        "finished_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    return record


def relabel(record: dict[str, Any], point) -> dict[str, Any]:
    """A finished record seen from ``point``'s study (same problem, so the same id): its
    place and names come from the current study, its results stay."""
    record = {**record, "index": point.index, "label": point.label, "section": point.section,
              "params": dict(point.params), "overrides": dict(point.overrides)}
    record.pop("thesis", None)
    record.pop("match", None)
    if point.thesis is not None:
        record["thesis"] = dict(point.thesis)
        record["match"] = cells_match(record.get("limits"), point.thesis)
    return record


def without_run(record: dict[str, Any]) -> dict[str, Any]:
    """The record without its run-dependent field: equal for equal solves of a point."""
    return {k: v for k, v in record.items() if k != RUN_FIELD}
