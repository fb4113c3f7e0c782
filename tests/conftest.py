"""Test-run settings shared by every test module."""

from __future__ import annotations


def pytest_terminal_summary(terminalreporter) -> None:
    """Say in one line, also under ``-q``, why the browser test did not run and how to run it
    (a skip reason alone is not printed by ``pytest -q``)."""
    from tests.test_viz_view import BROWSER_SKIP_REASON

    for report in terminalreporter.stats.get("skipped", []):
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
        if BROWSER_SKIP_REASON in reason:
            terminalreporter.write_line(f"rh5opt: {BROWSER_SKIP_REASON}")
            return
