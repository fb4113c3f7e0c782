"""The registry of ``rh5opt`` subcommands and the error of a bad argument.

A subcommand is one ``run(args) -> exit status`` function registered with
:func:`subcommand` together with the function that declares its arguments; the command
modules (``rh5opt/cli/<command>.py``) import this module, and :mod:`rh5opt.cli` imports
them and builds the parser from :data:`SUBCOMMANDS`, so nothing imports back up.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass

PROG = "rh5opt"
EXIT_USAGE = 2


@dataclass(frozen=True)
class Subcommand:
    """One ``rh5opt NAME`` subcommand: its arguments and the function that runs it."""

    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


SUBCOMMANDS: dict[str, Subcommand] = {}


def subcommand(
    name: str, help: str, add_arguments: Callable[[argparse.ArgumentParser], None]
) -> Callable[[Callable[[argparse.Namespace], int]], Callable[[argparse.Namespace], int]]:
    """Register the decorated ``run(args) -> exit status`` function as subcommand ``name``."""

    def register(run: Callable[[argparse.Namespace], int]) -> Callable[[argparse.Namespace], int]:
        if name in SUBCOMMANDS:
            raise RuntimeError(f"subcommand {name!r} is registered twice")
        SUBCOMMANDS[name] = Subcommand(name, help, add_arguments, run)
        return run

    return register


class UsageError(ValueError):
    """A command-line argument that argparse accepted but that makes no sense."""
