"""rh5opt: whole-body trajectory optimization for humanoid robots.

Symbolic rigid-body dynamics on CasADi, a box-constrained FDDP solver on generated C code,
contact-stability constraints (friction cone, centre of pressure). Start with
:func:`load_robot`.
"""

import os

# The solvers and the batched knot assembly work on many small matrices (≤ 60×60), where
# OpenBLAS's threads cost more than they save (up to 3× slower on 2 cores): one BLAS thread
# unless the user chose otherwise. Only effective when rh5opt is imported before numpy.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from importlib.metadata import PackageNotFoundError, version  # noqa: E402

from rh5opt.errors import unknown_name_error  # noqa: E402
from rh5opt.robot import Robot, load_robot  # noqa: E402
from rh5opt.robots_registry import available_robot_names  # noqa: E402

try:
    __version__ = version("rh5opt")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0+unknown"

__all__ = ["Robot", "load_robot", "available_robot_names", "unknown_name_error", "simulate", "mpc", "__version__"]

#: Names served lazily by :func:`__getattr__`, so that ``import rh5opt`` stays light.
_LAZY = {"simulate": ("rh5opt.sim", "simulate"), "SimResult": ("rh5opt.sim", "SimResult"),
         "mpc": ("rh5opt", "mpc")}


def __getattr__(name: str):
    """``rh5opt.simulate`` (:func:`rh5opt.sim.simulate`), ``rh5opt.SimResult`` and
    ``rh5opt.mpc`` (the package, callable as :func:`rh5opt.mpc.run.mpc`), imported on first
    use."""
    if name in _LAZY:
        import importlib

        module, attribute = _LAZY[name]
        if name == "mpc":  # the package rh5opt.mpc, callable as rh5opt.mpc(case, ...)
            return importlib.import_module("rh5opt.mpc")
        value = getattr(importlib.import_module(module), attribute)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'rh5opt' has no attribute {name!r}")
