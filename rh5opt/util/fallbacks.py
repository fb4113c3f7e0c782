"""Warnings of fallbacks, said once per process.

Every warning that means "a slower or other path was taken" (the native runtime's, the
code generator's interpreter and cache rebuilds, the plots' PNG encoder and drawing process,
the knot cache, a stale trajectory file) is a :class:`FallbackWarning`, so that one filter
catches them all: the test configuration turns them into errors, and only the tests about a
fallback allow theirs. :func:`warn_once` names a fallback's cause and its cost once, however
often the path is taken; :func:`forget_said` (for tests) makes every reason new again.

``RH5OPT_FALLBACKS=error`` in the environment makes every fallback warning an error in that
process (a filter added when this module is imported), for runs that must take the fast
paths or fail: the tests set it for the interpreters they start (``PYTHONWARNINGS`` cannot
name a category of a package that is not imported yet).
"""

from __future__ import annotations

import os
import threading
import warnings

_said: set[str] = set()
_lock = threading.Lock()


class FallbackWarning(RuntimeWarning):
    """A slower or other path than the usual one is taken; the message names why and what
    it costs. The base of every such warning of rh5opt."""


#: The environment variable that makes fallbacks errors (its one value: ``error``).
ENVIRONMENT = "RH5OPT_FALLBACKS"


def _apply_environment() -> None:
    value = os.environ.get(ENVIRONMENT, "")
    if value == "error":
        warnings.filterwarnings("error", category=FallbackWarning)
    elif value:
        raise ValueError(f"{ENVIRONMENT}={value!r}: the one value it takes is 'error' "
                         "(every fallback warning an error); unset it for warnings")


_apply_environment()


def warn_once(key: str, message: str, category: type[Warning] = FallbackWarning,
              stacklevel: int = 2) -> None:
    """Issue ``message`` as ``category`` the first time ``key`` is seen in this process.
    ``stacklevel`` is that of :func:`warnings.warn` called where this is called."""
    with _lock:
        if key in _said:
            return
        _said.add(key)
    warnings.warn(message, category, stacklevel=stacklevel + 1)


def forget_said() -> None:
    """Forget every reason said so far in this process: the next :func:`warn_once` of any key
    warns again (tests that expect a fallback's warning, or that must see every fallback they
    hit, call it first)."""
    with _lock:
        _said.clear()
