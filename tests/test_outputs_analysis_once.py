"""`rh5opt solve` analyses its solution once: the pipeline hands its analysis to the report
writer (rh5opt.report.write_outputs(analysis=...)) instead of computing it again."""

from __future__ import annotations

import json
import os

import rh5opt.analysis
import rh5opt.report
from rh5opt.pipeline import solve_case

TINY = os.path.join(os.path.dirname(__file__), "data", "tiny-biped.toml")


def test_a_solve_with_outputs_analyses_once(tmp_path, monkeypatch):
    calls = []
    real = rh5opt.analysis.analyze

    def counted(solution, robot, **options):  # options: the case's friction cone
        calls.append(solution)
        return real(solution, robot, **options)

    monkeypatch.setattr(rh5opt.analysis, "analyze", counted)
    monkeypatch.setattr(rh5opt.report, "analyze", counted)
    summary = solve_case(TINY, tmp_path / "out", verbose=False)
    assert len(calls) == 1
    written = json.loads((tmp_path / "out" / "analysis.json").read_text())
    assert written["classification"] == summary["classification"]
    assert "figures/joint_torques.pdf" in written["files"]
