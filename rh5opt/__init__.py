"""rh5opt: whole-body trajectory optimization for humanoid robots.

Symbolic rigid-body dynamics on CasADi, a box-constrained FDDP solver on generated C code,
contact-stability constraints (friction cone, centre of pressure).

Start with the one-call API::

    import rh5opt
    plan = rh5opt.solve("W2", {"phases[1].height": 0.08})   # a shipped case, edited by key path
    plan.com, plan.wrenches["right"], plan.tracking_errors["com"], plan.summary["tracking"]
    plan.plot("task_space"); plan.animate("w2.gif"); plan.simulate("mujoco"); plan.report("out/")

(:func:`rh5opt.plan.solve`, :class:`rh5opt.plan.Plan`; ``rh5opt.load(result_dir)`` reads a
result of ``rh5opt solve``). :func:`load_robot` loads a robot. Everything but the robot
loader is imported on first use, so ``import rh5opt`` stays light.
"""

import os

# The solvers and the batched knot assembly work on many small matrices (≤ 60×60), where
# OpenBLAS's threads cost more than they save (up to 3× slower on 2 cores): one BLAS thread
# unless the user chose otherwise. Only effective when rh5opt is imported before numpy.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from importlib.metadata import PackageNotFoundError, version  # noqa: E402

from rh5opt.util.errors import unknown_name_error  # noqa: E402
from rh5opt.robot import Robot, load_robot  # noqa: E402
from rh5opt.robots_registry import available_robot_names  # noqa: E402

try:
    __version__ = version("rh5opt")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0+unknown"

__all__ = ["Robot", "load_robot", "available_robot_names", "unknown_name_error", "solve", "load", "Plan",
           "simulate", "SimResult", "mpc", "__version__"]

#: Names served lazily by :func:`__getattr__`, so that ``import rh5opt`` stays light:
#: name -> (module, attribute; None for the module itself).
_LAZY = {"simulate": ("rh5opt.sim", "simulate"), "SimResult": ("rh5opt.sim", "SimResult"),
         "solve": ("rh5opt.plan", "solve"), "load": ("rh5opt.plan", "load"), "Plan": ("rh5opt.plan", "Plan"),
         "mpc": ("rh5opt.mpc", None)}


def __getattr__(name: str):
    """``rh5opt.solve`` (:func:`rh5opt.plan.solve`), ``rh5opt.load`` and ``rh5opt.Plan`` (:mod:`rh5opt.plan`),
    ``rh5opt.simulate`` (:func:`rh5opt.sim.simulate`), ``rh5opt.SimResult`` and ``rh5opt.mpc``
    (the callable package :mod:`rh5opt.mpc`: calling it is :func:`rh5opt.mpc.run.mpc`),
    imported on first use."""
    if name in _LAZY:
        import importlib

        module, attribute = _LAZY[name]
        value = importlib.import_module(module)
        if attribute is not None:
            value = getattr(value, attribute)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'rh5opt' has no attribute {name!r}")
