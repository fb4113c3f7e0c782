"""``rh5opt export-c``: a self-contained C99 solver of a case."""

from __future__ import annotations

import argparse

from rh5opt.cli.registry import UsageError, subcommand


def _add_export_c_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("case", help="a shipped case (e.g. W2) or a path to a case file (.toml)")
    parser.add_argument("--out", metavar="DIR", required=True,
                        help="directory to write the C sources, Makefile and main.c into")
    parser.add_argument("--max-iter", type=int, metavar="N",
                        help="the program's default iteration limit (default: the case's)")
    parser.add_argument("--hard-constraints", action=argparse.BooleanOptionalAction, default=None,
                        help="--no-hard-constraints exports the penalized problem of a case "
                             "with [solver] hard = true (the C solver has no hard constraints)")


@subcommand("export-c", "write a self-contained C99 solver of a case (no Python, CasADi or BLAS)",
            _add_export_c_arguments)
def run_export_c(args: argparse.Namespace) -> int:
    from rh5opt.export.c_solver import export_c

    if args.max_iter is not None and args.max_iter < 0:
        raise UsageError(f"--max-iter must be ≥ 0, not {args.max_iter}")
    info = export_c(args.case, args.out, max_iter=args.max_iter,
                    hard_constraints=args.hard_constraints)
    print(f"wrote {len(info.files)} files ({info.bytes / 1e6:.1f} MB of C) for {info.knots} "
          f"knots of {info.structures} structures to {info.directory} in {info.seconds:.1f} s; "
          f"build with: make -C {info.directory}")
    return 0
