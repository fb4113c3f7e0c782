"""``rh5opt export-c``: a self-contained C99 solver of a case, or (``--mpc``) its receding-horizon
controller as a C library (:mod:`rh5opt.export.c_mpc`)."""

from __future__ import annotations

import argparse

from rh5opt.cli.arguments import add_set_argument, case_from_arguments
from rh5opt.cli.mpc import solver_options
from rh5opt.cli.registry import UsageError, subcommand


def _add_export_c_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("case", help="a shipped case (e.g. W2) or a path to a case file (.toml)")
    add_set_argument(parser)
    parser.add_argument("--out", metavar="DIR", required=True,
                        help="directory to write the C sources, Makefile and main.c into")
    parser.add_argument("--max-iter", type=int, metavar="N",
                        help="the program's default iteration limit (default: the case's); with --mpc: "
                             "box-FDDP iterations per update (default 1)")
    parser.add_argument("--hard-constraints", action=argparse.BooleanOptionalAction, default=None,
                        help="the constraint terms as hard constraints, solved by the C "
                             "outer loop (default: the case's [solver] hard, true for every "
                             "shipped case); --no-hard-constraints exports the penalized problem")
    parser.add_argument("--mpc", action="store_true",
                        help="write the MPC as a C library instead (librh5_mpc.a/.so, rh5_mpc.h, "
                             "mpc_replay; make check): the plan is solved here and embedded")
    for option, kind, metavar, what in _MPC_OPTIONS:
        parser.add_argument(option, type=kind, metavar=metavar, help=f"with --mpc: {what}")
    parser.add_argument("--box-qp-while-infeasible", action="store_true",
                        help="with --mpc: the window solves' box QP from the first iteration (see "
                             "rh5opt mpc --help; default: the case's [mpc] setting)")
    parser.add_argument("--line-search", choices=("backtracking", "interpolating"),
                        help="with --mpc: the window solves' line search (see rh5opt mpc --help; "
                             "default: the case's [mpc] line_search)")


#: The options that go with --mpc only: (option, type, metavar, what it sets).
_MPC_OPTIONS = (
    ("--horizon", float, "S", "seconds per window (default 0.6, or the whole motion when it is shorter)"),
    ("--rate", float, "HZ", "updates per second (default 1/dt of the plan's first phase)"),
    ("--hold", float, "S", "seconds held at the final posture after the motion (default 1)"),
    ("--plan", str, "RESULT_DIR", "follow this converged `rh5opt solve` result instead of planning anew"),
)


@subcommand("export-c", "write a self-contained C99 solver of a case (no Python, CasADi or BLAS)",
            _add_export_c_arguments)
def run_export_c(args: argparse.Namespace) -> int:
    from rh5opt.export.c_solver import export_c

    mpc_only = [option[2:] for option, *_ in _MPC_OPTIONS if getattr(args, option[2:]) is not None]
    if args.mpc:
        from rh5opt.export.c_mpc import export_mpc

        if args.hard_constraints is not None:
            raise UsageError("--mpc follows the plan solved with the case's own constraints: drop "
                             "--hard-constraints")
        info = export_mpc(case_from_arguments(args), args.out, horizon=args.horizon, rate=args.rate,
                          max_iter=args.max_iter, hold=args.hold, plan=args.plan,
                          solver_options=solver_options(args))
        print(f"wrote {len(info.files)} files ({info.bytes / 1e6:.1f} MB of C) of the MPC of "
              f"{info.knots} plan knots, {info.structures} structures to {info.directory} in "
              f"{info.seconds:.1f} s; build with: make -C {info.directory} (make check: sanitizers, "
              "allocations)")
        return 0
    if args.box_qp_while_infeasible:
        mpc_only.append("box-qp-while-infeasible")
    if args.line_search is not None:
        mpc_only.append("line-search")
    if mpc_only:
        raise UsageError(f"--{mpc_only[0]} is an option of --mpc")
    if args.max_iter is not None and args.max_iter < 0:
        raise UsageError(f"--max-iter must be ≥ 0, not {args.max_iter}")
    info = export_c(case_from_arguments(args), args.out, max_iter=args.max_iter,
                    hard_constraints=args.hard_constraints)
    print(f"wrote {len(info.files)} files ({info.bytes / 1e6:.1f} MB of C) for {info.knots} "
          f"knots of {info.structures} structures to {info.directory} in {info.seconds:.1f} s; "
          f"build with: make -C {info.directory}")
    return 0
