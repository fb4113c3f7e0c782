"""Warnings said once per process: a fallback to a slower path names its cause and its cost
once, however often the path is taken (the native runtime, the plots' encoder and their
second process use it)."""

from __future__ import annotations

import threading
import warnings

_said: set[str] = set()
_lock = threading.Lock()


def warn_once(key: str, message: str, category: type[Warning] = RuntimeWarning,
              stacklevel: int = 2) -> None:
    """Issue ``message`` as ``category`` the first time ``key`` is seen in this process.
    ``stacklevel`` is that of :func:`warnings.warn` called where this is called."""
    with _lock:
        if key in _said:
            return
        _said.add(key)
    warnings.warn(message, category, stacklevel=stacklevel + 1)
