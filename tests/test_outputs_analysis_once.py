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

    def counted(solution, robot):
        calls.append(solution)
        return real(solution, robot)

    monkeypatch.setattr(rh5opt.analysis, "analyze", counted)
    monkeypatch.setattr(rh5opt.report, "analyze", counted)
    summary = solve_case(TINY, tmp_path / "out", verbose=False)
    assert len(calls) == 1
    written = json.loads((tmp_path / "out" / "analysis.json").read_text())
    assert written["classification"] == summary["classification"]
    assert "figures/joint_torques.pdf" in written["files"]


_PROBE = """
import threading
THREAD = threading.current_thread().name
"""


def test_the_output_modules_are_imported_in_a_thread_waited_for_before_the_outputs(tmp_path, monkeypatch):
    """rh5opt.pipeline.OutputImports imports matplotlib and scipy (for the figures and the
    1 kHz file) beside the solve: in its own thread, which stops at an import that fails
    (left to fail where it is needed) and which a solve with outputs waits for before it
    writes them (the figures fork only without other threads)."""
    import sys
    import threading

    import rh5opt.pipeline as pipeline

    (tmp_path / "rh5opt_probe_a.py").write_text(_PROBE)
    (tmp_path / "rh5opt_probe_b.py").write_text(_PROBE)
    monkeypatch.syspath_prepend(str(tmp_path))
    for name in ("rh5opt_probe_a", "rh5opt_probe_b"):
        monkeypatch.delitem(sys.modules, name, raising=False)
    imports = pipeline.OutputImports(("rh5opt_probe_a", "rh5opt_no_such_module", "rh5opt_probe_b"))
    imports.join()
    assert sys.modules["rh5opt_probe_a"].THREAD == "rh5opt-output-imports"
    assert "rh5opt_probe_b" not in sys.modules  # given up after the failing import

    monkeypatch.setattr(pipeline, "OUTPUT_MODULES", ("rh5opt_probe_b",))
    real, seen = rh5opt.report.write_outputs, []

    def write_outputs(*args, **kwargs):
        seen.append(([t.name for t in threading.enumerate()], "rh5opt_probe_b" in sys.modules))
        return real(*args, **kwargs)

    monkeypatch.setattr(rh5opt.report, "write_outputs", write_outputs)
    solve_case(TINY, tmp_path / "out", verbose=False)
    assert len(seen) == 1
    threads, imported = seen[0]
    assert imported and "rh5opt-output-imports" not in threads
    assert sys.modules["rh5opt_probe_b"].THREAD == "rh5opt-output-imports"
