"""Module-level laziness shared by rh5opt's packages: names imported on first use, and modules
that are also a function.

``lazy_getattr`` keeps ``import rh5opt.sim`` (which every ``rh5opt`` command does) cheap;
``make_callable`` lets ``rh5opt.mpc`` stay an importable package and be the
one-call functions too: importing a submodule sets it as its package's attribute, so a
function of the same name would be replaced by the module on the first import of it.
"""

from __future__ import annotations

import importlib
import inspect
import sys
import types
from collections.abc import Callable, Mapping
from typing import Any


def lazy_getattr(module_name: str, exports: Mapping[str, str]) -> Callable[[str], Any]:
    """A module ``__getattr__`` serving ``exports`` (public name -> defining module), each
    imported on first use and then kept in the module's namespace."""
    namespace = vars(sys.modules[module_name])

    def __getattr__(name: str) -> Any:
        if name in exports:
            value = getattr(importlib.import_module(exports[name]), name)
            namespace[name] = value
            return value
        raise AttributeError(f"module {module_name!r} has no attribute {name!r}")

    return __getattr__


def make_callable(module_name: str, target_module: str, target_name: str) -> None:
    """Make the module ``module_name`` callable as ``target_module.target_name`` (imported on
    the first call), with that function's signature."""

    def target() -> Callable[..., Any]:
        return getattr(importlib.import_module(target_module), target_name)

    class CallableModule(types.ModuleType):
        __doc__ = f"The module {module_name}, callable as {target_module}.{target_name}."

        def __call__(self, *args: Any, **kwargs: Any) -> Any:
            return target()(*args, **kwargs)

        @property
        def __signature__(self) -> inspect.Signature:
            return inspect.signature(target())

    sys.modules[module_name].__class__ = CallableModule
