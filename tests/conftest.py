"""Test-run settings shared by every test module.

Every test sees each fallback it hits (see pyproject.toml's filterwarnings). A fallback
warns once per process and reason (:func:`rh5opt.util.fallbacks.warn_once`): after one test met
it, another would meet it silently. Each test therefore starts with no reason said.
Interpreters the tests start (the CLI, fresh interpreters, spawned pools) make fallbacks
errors too (``RH5OPT_FALLBACKS=error``); forked ones inherit the test's filters.
"""

from __future__ import annotations

import os

import pytest

from rh5opt.util import fallbacks

os.environ[fallbacks.ENVIRONMENT] = "error"


@pytest.fixture(autouse=True)
def _every_fallback_reason_is_new():
    fallbacks.forget_said()
    yield


def pytest_terminal_summary(terminalreporter) -> None:
    """Say in one line each, also under ``-q``, why the browser test or the tcc test did not
    run and how to run it (a skip reason alone is not printed by ``pytest -q``)."""
    from tests.test_compile_tiers import TCC_SKIP_REASON
    from tests.test_viz_view import BROWSER_SKIP_REASON

    said = set()
    for report in terminalreporter.stats.get("skipped", []):
        reason = report.longrepr[2] if isinstance(report.longrepr, tuple) else str(report.longrepr)
        for known in (BROWSER_SKIP_REASON, TCC_SKIP_REASON):
            if known in reason and known not in said:
                said.add(known)
                terminalreporter.write_line(f"rh5opt: {known}")
