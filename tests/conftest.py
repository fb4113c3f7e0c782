"""Every test sees each fallback it hits (see pyproject.toml's filterwarnings).

A fallback warns once per process and reason (:func:`rh5opt.fallbacks.warn_once`): after
one test met it, another would meet it silently. Each test therefore starts with no reason
said. Interpreters the tests start (the CLI, fresh interpreters, spawned pools) make
fallbacks errors too (``RH5OPT_FALLBACKS=error``); forked ones inherit the test's filters.
"""

import os

import pytest

from rh5opt import fallbacks

os.environ[fallbacks.ENVIRONMENT] = "error"


@pytest.fixture(autouse=True)
def _every_fallback_reason_is_new():
    fallbacks.forget_said()
    yield
