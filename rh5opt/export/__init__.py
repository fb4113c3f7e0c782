"""Files for use outside rh5opt: the 1 kHz trajectory for the robot, the C solver.

The names are loaded on first use (PEP 562): importing the trajectory module (SciPy's
interpolation, ~0.4 s) delayed the start of every command that imported this package.
Atomic writing is :mod:`rh5opt.util.atomic`.
"""

from __future__ import annotations

import importlib

_WHERE = {
    "Resampled": "trajectory",
    "TrajectoryFile": "trajectory",
    "export_trajectory": "trajectory",
    "read_trajectory": "trajectory",
    "resample": "trajectory",
    "write_trajectory": "trajectory",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str):
    module = _WHERE.get(name)
    if module is None:
        raise AttributeError(f"module 'rh5opt.export' has no attribute {name!r}")
    return getattr(importlib.import_module(f"rh5opt.export.{module}"), name)


def __dir__() -> list[str]:
    return sorted([*globals(), *_WHERE])
