"""``rh5opt study``: the thesis's Table 5.4, or any grid over a case's keys.

Registered in :mod:`rh5opt.cli`; imports nothing heavy until it runs (Dask only with
``--scheduler``).
"""

from __future__ import annotations

import argparse
import sys

from rh5opt.cli.registry import UsageError, subcommand

EXIT_INTERRUPTED = 128   # + the signal's number, as a shell reports it


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("what", metavar="table-5.4|CASE",
                        help="table-5.4 (the thesis's capability study: J1, J2, J3 at the "
                             "thesis's heights and lengths), or a case (shipped name, short "
                             "name such as J1, or a .toml path) to study over --vary grids")
    parser.add_argument("--vary", action="append", default=[], metavar="KEY=VALUES",
                        help="a grid axis: a key path of the case and its values, a range "
                             "start:stop:step (both ends included) or a comma list, e.g. "
                             "phases[1].height=0.05:0.30:0.05 or phases[1].length=0.1,0.2; "
                             "KEY1,KEY2=VALUES varies keys together; repeat for more axes")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="a fixed edit of every point, e.g. solver.max_iter=100")
    parser.add_argument("--max-iter", type=int, metavar="N",
                        help="iteration limit of every solve (same as --set solver.max_iter=N)")
    parser.add_argument("--solver", default="fddp", choices=("fddp", "ipopt"),
                        help="fddp (each case's box-FDDP, default) or ipopt (the multiple-"
                             "shooting transcription of the same problem, as rh5opt solve)")
    parser.add_argument("--out", metavar="DIR",
                        help="output folder (default results/study-<table-5.4|case>); a rerun "
                             "into the same folder solves only the unfinished points")
    parser.add_argument("--workers", type=int, metavar="N",
                        help="local worker processes (default: the number of cores)")
    parser.add_argument("--scheduler", metavar="ADDRESS",
                        help="run the points on this Dask distributed scheduler "
                             "(e.g. tcp://10.0.0.5:8786) instead of the local pool")
    parser.add_argument("--connect-timeout", type=float, default=10.0, metavar="SECONDS",
                        help="with --scheduler: how long to wait for the scheduler (default 10)")
    parser.add_argument("--retry-failed", action="store_true",
                        help="solve again the finished points whose status is 'failed' (an exception "
                             "or a worker that died)")
    parser.add_argument("--no-figure", action="store_true", help="skip the figure")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")


def build_study(args: argparse.Namespace):
    """The :class:`~rh5opt.study.spec.Study` the arguments describe."""
    from rh5opt.study.grid import parse_set, parse_vary
    from rh5opt.study.spec import grid_study
    from rh5opt.study.table54 import NAME, table_5_4

    fixed = dict(parse_set(item) for item in args.set)
    if args.max_iter is not None:
        if args.max_iter < 0:
            raise UsageError(f"--max-iter must be ≥ 0, not {args.max_iter}")
        fixed["solver.max_iter"] = args.max_iter
    if args.what == NAME:
        if args.vary:
            raise UsageError("table-5.4 is a fixed study: --vary applies to a case "
                             "(e.g. rh5opt study J1 --vary phases[1].height=0.05:0.30:0.05)")
        return table_5_4(fixed, solver=args.solver)
    if not args.vary:
        raise UsageError(f"rh5opt study {args.what} needs at least one --vary KEY=VALUES "
                         "(or run `rh5opt study table-5.4`)")
    axes = [parse_vary(item) for item in args.vary]
    return grid_study(args.what, axes, fixed, solver=args.solver)


@subcommand("study", "a parameter study: Table 5.4 of the thesis, or grids over case keys "
            "(local pool or Dask cluster)", add_arguments)
def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from rh5opt.study.outputs import match_count
    from rh5opt.study.runner import StudyInterrupted, run_study

    if args.workers is not None and args.workers < 1:
        raise UsageError(f"--workers must be ≥ 1, not {args.workers}")
    if not args.connect_timeout > 0:
        raise UsageError(f"--connect-timeout must be > 0, not {args.connect_timeout}")
    if args.workers is not None and args.scheduler:
        raise UsageError("--workers is for the local pool; with --scheduler the cluster's "
                         "workers run the points")
    study = build_study(args)
    default = f"study-{study.name.removesuffix('-grid')}" + ("-ipopt" if args.solver == "ipopt" else "")
    out = Path(args.out) if args.out else Path("results") / default
    try:
        result = run_study(study, out, workers=args.workers, scheduler=args.scheduler,
                           retry_failed=args.retry_failed, progress=not args.quiet,
                           figure=not args.no_figure, connect_timeout=args.connect_timeout)
    except StudyInterrupted as stop:
        print(f"rh5opt: study {study.name} {stop}: the finished points are kept in {out}; "
              "run the same command again to solve the rest", file=sys.stderr)
        return EXIT_INTERRUPTED + stop.signum
    records = [result.records[p.id] for p in study.points]
    failed = [r["label"] for r in records if not r["converged"]]
    text = (out / "study.md").read_text(encoding="utf-8")
    print(text.split("\n## ")[0].rstrip())
    if study.kind == "table-5.4":
        hits, total = match_count(study, result.records)
        print(f"\n{hits} of {total} cells equal the thesis's")
    if failed:
        print(f"not converged: {', '.join(failed)}")
    print(f"results in {out} (study.md, study.json, study.csv, points/)")
    return 0 if not failed else 1
