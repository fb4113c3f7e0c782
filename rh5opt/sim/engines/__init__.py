"""Engine adapters: one small module per physics engine, loaded only when asked for.

``ENGINES`` lists them, default first. :func:`engine_class` imports an adapter; a missing
engine package is a clear error naming the extra that installs it.
"""

from __future__ import annotations

import importlib

from rh5opt.util.errors import unknown_name_error

#: The engines, default first: name -> (adapter module, class, Python package it needs).
_ADAPTERS = {
    "mujoco": ("rh5opt.sim.engines.mujoco_engine", "MujocoEngine", "mujoco"),
    "pybullet": ("rh5opt.sim.engines.pybullet_engine", "PybulletEngine", "pybullet"),
}
ENGINES = tuple(_ADAPTERS)
DEFAULT_ENGINE = ENGINES[0]

#: The pip extra that installs every engine.
EXTRA = "sim"


def check_engine(name: str) -> str:
    """``name`` if it is a known engine, else the ValueError listing the valid ones."""
    if name not in _ADAPTERS:
        raise unknown_name_error("engine", name, ENGINES)
    return name


def engine_class(name: str):
    """The adapter class of engine ``name``; ValueError if unknown or not installed."""
    from rh5opt.sim.engines.base import quiet_native_output

    module, cls, package = _ADAPTERS[check_engine(name)]
    try:
        with quiet_native_output():
            importlib.import_module(package)
    except ImportError as err:
        raise ValueError(
            f"engine {name!r} needs the Python package {package!r}, which is not installed "
            f"({err}); pip install 'rh5opt[{EXTRA}]' installs it"
        ) from None
    return getattr(importlib.import_module(module), cls)
