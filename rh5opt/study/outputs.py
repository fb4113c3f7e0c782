"""A study's files: ``study.json``, ``study.csv``, ``study.md`` and ``study_limits.png/.pdf``.

``study.json``: the study (name, kind, axes, fixed edits), how many points are finished and
every finished record (:mod:`rh5opt.study.records`), in the study's order; for Table 5.4
also ``matches`` (cells equal to the thesis's, of 33). ``study.csv``: one row per record,
flat. ``study.md``: for Table 5.4 the table in the thesis's layout with the thesis's cell
beside each of ours and mismatches marked, for a grid one row per point; then the joints
behind every "✗" and "(✓)". The figure: peak |velocity| and |torque| over the limit, per
joint, against the varied parameter. All written atomically; unfinished points are listed
as such, so that the files of an interrupted study are true as far as they go.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rh5opt.util.atomic import write_text_atomic
from rh5opt.study.records import FAILED
from rh5opt.study.spec import Study
from rh5opt.study.table54 import CATEGORIES, SECTIONS, TITLES

FIGURE = "study_limits"
MISMATCH = "≠"


def _ordered(study: Study, records: dict[str, dict]) -> list[dict]:
    return [records[p.id] for p in study.points if p.id in records]


def match_count(study: Study, records: dict[str, dict]) -> tuple[int, int]:
    """(cells equal to the thesis's, cells with a thesis value) over the finished points."""
    total = sum(len(CATEGORIES) for p in study.points if p.thesis is not None)
    hits = sum(sum(r.get("match", {}).values()) for r in _ordered(study, records))
    return hits, total


def study_json(study: Study, records: dict[str, dict]) -> str:
    ordered = _ordered(study, records)
    data: dict[str, Any] = {
        **study.describe(),
        "finished": len(ordered),
        "complete": len(ordered) == len(study.points),
        "unfinished": [p.label for p in study.points if p.id not in records],
    }
    if any(p.thesis is not None for p in study.points):
        hits, total = match_count(study, records)
        data["matches"] = {"equal": hits, "cells": total}
    data["records"] = ordered
    return json.dumps(data, indent=2, ensure_ascii=False, allow_nan=False) + "\n"


def _joints(record: dict, category: str) -> str:
    return ";".join(e["joint"] for e in (record.get("exceeding") or {}).get(category, []))


def study_csv(study: Study, records: dict[str, dict]) -> str:
    param_keys = list(dict.fromkeys(k for p in study.points for k in p.params))
    thesis = any(p.thesis is not None for p in study.points)
    header = ["index", "id", "case", "section", "label", *param_keys, "status", "converged",
              "cost", "iterations", "stop", "max_gap", *CATEGORIES]
    if thesis:
        header += [f"thesis_{c}" for c in CATEGORIES] + ["cells_matching"]
    header += [f"{c}_exceeding" for c in CATEGORIES] + ["torque_saturated", "wall_time_s", "dir",
                                                        "error"]
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(header)
    for r in _ordered(study, records):
        cells = r.get("limits") or {}
        row = [r["index"], r["id"], r["case"], r["section"], r["label"],
               *[r["params"].get(k, "") for k in param_keys], r["status"], r["converged"],
               r["cost"], r["iterations"], r["stop"], r["max_gap"],
               *[cells.get(c, "") for c in CATEGORIES]]
        if thesis:
            row += [(r.get("thesis") or {}).get(c, "") for c in CATEGORIES]
            row += [sum((r.get("match") or {}).values())]
        row += [_joints(r, c) for c in CATEGORIES]
        row += [";".join(s["joint"] for s in r.get("torque_saturated") or []),
                (r.get("run") or {}).get("wall_time_s"), r["dir"], r.get("error", "")]
        writer.writerow(["" if v is None else v for v in row])
    return out.getvalue()


def _cell(record: dict | None, category: str) -> str:
    if record is None:
        return "…"
    if record.get("limits") is None:
        return "—"
    return record["limits"][category]


def _solve_cell(record: dict | None) -> str:
    if record is None:
        return "not solved yet"
    if record["status"] == FAILED:
        return "failed"
    state = "converged" if record["converged"] else f"**{record['status']}**"
    return f"{state}, {record['iterations']} it"


def _details(study: Study, records: dict[str, dict]) -> list[str]:
    lines = ["", "## What exceeds its limits", "",
             "Per point: each joint beyond its limit (peak, and the largest excess over the "
             "limit), and each torque held at its limit for longer than 50 ms.", ""]
    for record in _ordered(study, records):
        title = f"{record['section']}, {record['label']}" if record["section"] else record["label"]
        items = []
        if record.get("error"):
            items.append(f"error: {record['error']}")
        for category in CATEGORIES:
            for e in (record.get("exceeding") or {}).get(category, []):
                ratio = e.get("peak_over_limit")
                times = f" ×{ratio:.2f} of the limit" if ratio else ""
                items.append(f"{category}: {e['joint']} peak {e['peak']:.4g}{times} "
                             f"(+{100 * e['max_excess_rel']:.1f} %, at {e['time_s']:.2f} s)")
        for s in record.get("torque_saturated") or []:
            items.append(f"torque saturated: {s['joint']} for {1000 * s['longest_s']:.0f} ms")
        lines.append(f"- **{title}**: " + ("; ".join(items) if items else "every limit holds"))
    return lines


def table_markdown(study: Study, records: dict[str, dict]) -> str:
    """Table 5.4 in the thesis's layout, the thesis's cell beside each of ours."""
    hits, total = match_count(study, records)
    finished = len(_ordered(study, records))
    lines = ["# Table 5.4: capabilities of RH5 for jumps within its limits", "",
             f"{hits} of {total} cells equal the thesis's"
             + ("" if finished == len(study.points) else
                f" ({finished} of {len(study.points)} points finished: rerun the same command "
                "to solve the rest)")
             + f". Each category shows ours, then the thesis's; {MISMATCH} marks a mismatch. "
             "✓ within the limits; (✓) torques within the limits but one held at its limit "
             "longer than 50 ms; ✗ n: n joints exceed the limit."
             + ("" if study.solver == "fddp" else f" Solved with {study.solver}."), ""]
    header = ["", *[f"{TITLES[c]} (ours / thesis)" for c in CATEGORIES], "solve"]
    lines += ["| " + " | ".join(header) + " |", "|" + " --- |" * len(header)]
    for section in SECTIONS:
        lines.append(f"| **{section}** |" + " |" * (len(header) - 1))
        for point in (p for p in study.points if p.section == section):
            record = records.get(point.id)
            cells = []
            for c in CATEGORIES:
                ours, theirs = _cell(record, c), point.thesis[c]
                mark = f" {MISMATCH}" if record is not None and ours != theirs else ""
                cells.append(f"**{ours}** / {theirs}{mark}" if mark else f"{ours} / {theirs}")
            lines.append(f"| {point.label} | " + " | ".join(cells) + f" | {_solve_cell(record)} |")
    lines += _mismatches(study, records)
    lines += _details(study, records)
    return "\n".join(lines) + "\n"


def _mismatches(study: Study, records: dict[str, dict]) -> list[str]:
    """Facts behind each cell that differs from the thesis's."""
    lines = ["", "## Mismatches", ""]
    for point in study.points:
        record = records.get(point.id)
        if record is None or point.thesis is None:
            continue
        for category in CATEGORIES:
            ours, theirs = _cell(record, category), point.thesis[category]
            if ours == theirs:
                continue
            facts = []
            diag = record.get("diagnostics") or {}
            exceeding = [e["joint"] for e in (record.get("exceeding") or {}).get(category, [])]
            if exceeding:
                facts.append("beyond the limit: " + ", ".join(exceeding))
            if category == "velocity" and diag.get("velocity_only_after_impacts"):
                facts.append("of these, only in the state right after a touchdown impulse: "
                             + ", ".join(diag["velocity_only_after_impacts"])
                             + f"; without those states {diag['velocity_without_post_impact_states']}")
            if category == "torque" and diag.get("longest_torque_saturation"):
                sat = diag["longest_torque_saturation"]
                facts.append(f"longest torque saturation {1000 * sat['s']:.0f} ms ({sat['joint']}); "
                             "(✓) needs longer than 50 ms")
            if not record["converged"]:
                facts.append(f"the solve did not converge ({record['status']})")
            lines.append(f"- {point.section}, {point.label}, {category}: ours {ours}, thesis "
                         f"{theirs}. " + "; ".join(facts) + ".")
    if len(lines) == 3:
        lines.append("None." if records else "No point finished yet.")
    return lines


def grid_markdown(study: Study, records: dict[str, dict]) -> str:
    finished = len(_ordered(study, records))
    keys = [a.name for a in study.axes]
    lines = [f"# Study {study.name}: {study.case_name}", "",
             f"{finished} of {len(study.points)} points finished"
             + ("." if finished == len(study.points) else ": rerun the same command to solve the rest.")]
    if study.solver != "fddp":
        lines.append(f"Solved with {study.solver}.")
    if study.fixed:
        lines.append("Set on every point: " + ", ".join(f"`{k} = {v!r}`" for k, v in
                                                       study.fixed.items()) + ".")
    lines.append("")
    header = [*keys, *[TITLES[c] for c in CATEGORIES], "solve", "cost"]
    lines += ["| " + " | ".join(f"`{h}`" if h in keys else h for h in header) + " |",
              "|" + " --- |" * len(header)]
    for point in study.points:
        record = records.get(point.id)
        cost = "" if record is None or record["cost"] is None else f"{record['cost']:.6g}"
        lines.append("| " + " | ".join([*[str(point.params[k]) for k in keys],
                                        *[_cell(record, c) for c in CATEGORIES],
                                        _solve_cell(record), cost]) + " |")
    lines += _details(study, records)
    return "\n".join(lines) + "\n"


def _panels(study: Study, records: dict[str, dict]) -> list[tuple[str, str, list[tuple[Any, dict]]]]:
    """(title, x label, [(x, record)]) per panel of the figure."""
    done = _ordered(study, records)
    if study.kind == "table-5.4":
        panels = []
        for section in SECTIONS:
            rows = [r for r in done if r["section"] == section]
            key = "h" if section.startswith("Vertical") else "l"
            panels.append((section, f"{key} [cm]", [(100 * r["params"][key], r) for r in rows]))
        return panels
    if not study.axes:
        return [("", "point", [(r["index"], r) for r in done])]
    first, rest = study.axes[0].name, [a.name for a in study.axes[1:]]
    groups: dict[tuple, list] = {}
    for r in done:
        groups.setdefault(tuple(r["params"][k] for k in rest), []).append((r["params"][first], r))
    return [(", ".join(f"{k}={v}" for k, v in zip(rest, g, strict=True)), first, rows)
            for g, rows in groups.items()]


def write_figure(study: Study, records: dict[str, dict], out: Path) -> list[Path]:
    """Peak |v| and |τ| over the limit per joint against the varied parameter."""
    from rh5opt.plots.figure_io import new_figure, save_figure

    panels = [(title, xlabel, [(x, r) for x, r in rows if r.get("ratios")])
              for title, xlabel, rows in _panels(study, records)]
    panels = [p for p in panels if p[2]][:6]
    if not panels:
        return []
    fig = new_figure(4.2 * len(panels), 6.4)
    axes = fig.subplots(2, len(panels), squeeze=False)
    for col, (title, xlabel, rows) in enumerate(panels):
        numeric = all(isinstance(x, (int, float)) and not isinstance(x, bool) for x, _ in rows)
        xs = [x if numeric else i for i, (x, _) in enumerate(rows)]
        for row, kind in enumerate(("velocity", "torque")):
            ax = axes[row][col]
            joints = list(rows[0][1]["ratios"][kind]) if rows else []
            for joint in joints:
                ys = [r["ratios"][kind][joint] for _, r in rows]
                hot = max(ys) > 1.0 + 1e-9
                style = {"marker": "o", "lw": 1.4, "label": joint} if hot else \
                    {"color": "0.75", "lw": 0.8, "zorder": 0}
                if len(xs) == 1:
                    ax.scatter([joints.index(joint)], ys, s=14,
                               color=None if hot else "0.6", label=joint if hot else None)
                else:
                    ax.plot(xs, ys, **style)
            ax.axhline(1.0, color="k", lw=0.8, ls="--")
            ax.set_title(title if row == 0 else "", fontsize=9)
            ax.set_ylabel(f"peak |{'v' if kind == 'velocity' else 'τ'}| / limit")
            if len(xs) == 1:
                ax.set_xticks(range(len(joints)), joints, rotation=90, fontsize=5)
            else:
                ax.set_xlabel(xlabel)
                if not numeric:
                    ax.set_xticks(xs, [str(x) for x, _ in rows], rotation=30, fontsize=7)
            if ax.get_legend_handles_labels()[0]:
                ax.legend(fontsize=6, loc="best", ncol=2)
    fig.suptitle(f"{study.name}: peak joint velocity and torque over their limits "
                 "(coloured: joints beyond a limit)", fontsize=10)
    return save_figure(fig, out, FIGURE)


def write_outputs(study: Study, records: dict[str, dict], out: Path, *,
                  figure: bool = True) -> list[Path]:
    """Write the study's files into ``out``; returns their paths."""
    markdown = table_markdown if study.kind == "table-5.4" else grid_markdown
    paths = [write_text_atomic(out / "study.json", study_json(study, records)),
             write_text_atomic(out / "study.csv", study_csv(study, records)),
             write_text_atomic(out / "study.md", markdown(study, records))]
    if figure:
        paths += write_figure(study, records, out)
    return paths


def records_in_order(study: Study, records: dict[str, dict]) -> Sequence[dict]:
    return _ordered(study, records)
