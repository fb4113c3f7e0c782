"""The ``rh5opt`` command line: a thin layer over the Python API.

Each subcommand is one function registered with :func:`~rh5opt.cli.registry.subcommand`,
together with the function that declares its arguments, in a module of this package per
command: ``info``, ``solve``, ``list_cases``, ``report``, ``bench``, ``export_c``, ``viz``
(``animate``, ``view``, ``compare``), ``simulate``, ``study``, ``mpc`` and ``export``
(``export ros2``). Each imports
:mod:`rh5opt.cli.registry` and the API it drives (nothing imports the command line back,
and nothing heavy loads until a command runs); this module imports them
(which registers them, in the order ``rh5opt --help`` lists them) and builds the parser.
Adding a subcommand is writing its module and one import line here.

Bad input (any ValueError or OSError from the API, or an argparse error) is reported as
``rh5opt: error: <message>`` on stderr with exit status 2, without a traceback.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from rh5opt.cli.registry import EXIT_USAGE, PROG, SUBCOMMANDS, Subcommand, UsageError, subcommand

# --- the subcommands (each registers itself when imported; one line each) ------------------
from rh5opt.cli import info, solve, list_cases, report, bench, export_c  # noqa: E402,F401,I001
from rh5opt.cli import viz, simulate, study, mpc, export  # noqa: E402,F401,I001  (animate/view/compare, ...)

__all__ = ["EXIT_USAGE", "PROG", "SUBCOMMANDS", "Subcommand", "UsageError", "build_parser",
           "main", "subcommand"]


# --- entry point ---------------------------------------------------------------------------


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors raise instead of exiting, so :func:`main` returns."""

    def error(self, message: str):  # type: ignore[override]
        raise UsageError(message)


def build_parser() -> argparse.ArgumentParser:
    from rh5opt import __version__

    parser = _Parser(
        prog=PROG,
        description="Whole-body trajectory optimization for humanoid robots.",
    )
    parser.add_argument("--version", action="version", version=f"{PROG} {__version__}")
    commands = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    commands.required = True
    for command in SUBCOMMANDS.values():
        sub = commands.add_parser(command.name, help=command.help, description=command.help)
        command.add_arguments(sub)
        sub.set_defaults(_run=command.run)
    return parser


def _silence_stdout() -> None:
    """Point stdout at /dev/null so that the interpreter's final flush does not fail."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):  # stdout replaced by one without a fd
        pass


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``rh5opt`` with ``argv`` (default: ``sys.argv[1:]``); return the exit status.

    While the subcommand runs, SIGINT and SIGTERM raise
    :class:`~rh5opt.util.interrupts.Interrupted` (the previous handlers are restored after):
    the subcommand records the interruption (``summary.json`` of a solve says
    ``"interrupted"``) and the status is 128 + the signal number (130, 143).
    """
    from rh5opt.util.interrupts import interruption_of, signals_as_interrupts

    try:
        parser = build_parser()
        args = parser.parse_args(argv)
        with signals_as_interrupts():
            return int(args._run(args))
    except KeyboardInterrupt as interrupt:
        name, status = interruption_of(interrupt)
        print(f"{PROG}: interrupted by {name}", file=sys.stderr)
        return status
    except SystemExit as exit_:  # --help and --version
        return exit_.code if isinstance(exit_.code, int) else 0
    except BrokenPipeError:  # e.g. `rh5opt info | head`: the reader is gone, say nothing
        _silence_stdout()
        return 1
    except (ValueError, OSError) as error:
        print(f"{PROG}: error: {error}", file=sys.stderr)
        return EXIT_USAGE
