"""rh5opt: whole-body trajectory optimization for humanoid robots.

Symbolic rigid-body dynamics on CasADi, a box-constrained FDDP solver on generated C code,
contact-stability constraints (friction cone, centre of pressure). Start with
:func:`load_robot`.
"""

from importlib.metadata import PackageNotFoundError, version

from rh5opt.errors import unknown_name_error
from rh5opt.robot import Robot, load_robot
from rh5opt.robots_registry import available_robot_names

try:
    __version__ = version("rh5opt")
except PackageNotFoundError:  # running from a source tree that is not installed
    __version__ = "0+unknown"

__all__ = ["Robot", "load_robot", "available_robot_names", "unknown_name_error", "__version__"]
