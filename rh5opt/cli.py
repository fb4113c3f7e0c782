"""The ``rh5opt`` command line: a thin layer over the Python API.

Each subcommand is one function registered with :func:`subcommand`, together with the
function that declares its arguments; :func:`main` builds the parser from the registry.
Adding a subcommand (``solve``, ``bench``, ``list``, ``report``, ...) is writing those two
functions, in this module or in one that this module imports.

Bad input (any ValueError or OSError from the API, or an argparse error) is reported as
``rh5opt: error: <message>`` on stderr with exit status 2, without a traceback.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path
from collections.abc import Callable, Sequence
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


# --- shared argument groups --------------------------------------------------------------


def add_robot_arguments(parser: argparse.ArgumentParser) -> None:
    """Arguments that select a robot, as :func:`rh5opt.load_robot` takes them."""
    parser.add_argument(
        "robot",
        nargs="?",
        default="rh5",
        metavar="ROBOT",
        help="robot name (rh5, or an example-robot-data name) or URDF path (default: rh5)",
    )
    parser.add_argument("--variant", help="robot variant, e.g. fixed-arms, jump, full (rh5)")
    parser.add_argument(
        "--soles", nargs=2, metavar=("LEFT", "RIGHT"), help="sole frame names (left, right)"
    )
    parser.add_argument(
        "--foot-size",
        nargs=2,
        type=float,
        metavar=("LENGTH", "WIDTH"),
        help="sole rectangle length (x) and width (y) in m",
    )
    parser.add_argument(
        "--lock", action="append", default=[], metavar="JOINT", help="lock one more joint"
    )
    parser.add_argument(
        "--posture",
        action="append",
        default=[],
        metavar="JOINT=VALUE",
        help="override one joint of the nominal posture",
    )


def _parse_posture(items: Sequence[str]) -> dict[str, float]:
    posture: dict[str, float] = {}
    for item in items:
        joint, sep, value = item.partition("=")
        try:
            number = float(value)
        except ValueError:
            number = math.nan
        if not sep or not joint or not math.isfinite(number):
            raise UsageError(f"--posture expects JOINT=VALUE with a finite number, got {item!r}")
        posture[joint] = number
    return posture


def robot_from_arguments(args: argparse.Namespace):
    """Load the robot that :func:`add_robot_arguments`' arguments select."""
    from rh5opt.robot import load_robot

    return load_robot(
        args.robot,
        variant=args.variant,
        locked=args.lock or None,
        posture=_parse_posture(args.posture) or None,
        soles=tuple(args.soles) if args.soles else None,
        foot_size=tuple(args.foot_size) if args.foot_size else None,
    )


# --- rh5opt info -------------------------------------------------------------------------


def _number(value: float) -> str:
    if math.isinf(value) or abs(value) >= 1e300:  # Pinocchio's "no limit" is the max float
        return "inf" if value > 0 else "-inf"
    return f"{value:.6g}"


def format_robot_info(robot) -> str:
    """The text that ``rh5opt info`` prints for ``robot``."""
    model = robot.model
    lines = [
        f"robot       {robot.name} (variant {robot.variant})",
        f"URDF        {robot.urdf_path}",
        f"nq nv nu    {robot.nq} {robot.nv} {robot.nu}",
        f"mass        {robot.mass:.3f} kg",
    ]
    if robot.soles is not None:
        lines.append(f"soles       left {robot.soles[0]}, right {robot.soles[1]}")
    else:
        lines.append("soles       none declared (pass --soles LEFT RIGHT)")
    if robot.foot_size is not None:
        length, width = robot.foot_size
        lines.append(f"foot size   {length:.3f} m x {width:.3f} m (length x width)")
    else:
        lines.append("foot size   unknown (pass --foot-size LENGTH WIDTH)")
    if robot.locked_posture:
        locked = ", ".join(f"{j}={_number(v)}" for j, v in robot.locked_posture.items())
        lines.append(f"locked      {len(robot.locked_posture)} joints: {locked}")
    else:
        lines.append("locked      none")

    header = ("joint", "type", "q0", "lower", "upper", "velocity", "effort")
    rows = []
    for jid in range(2, model.njoints):
        iq, iv, nq = model.idx_qs[jid], model.idx_vs[jid], model.nqs[jid]
        one_q = nq == 1
        rows.append(
            (
                model.names[jid],
                model.joints[jid].shortname().removeprefix("JointModel"),
                _number(robot.q0[iq]) if one_q else "-",
                _number(robot.lower_position_limit[iq]) if one_q else "-",
                _number(robot.upper_position_limit[iq]) if one_q else "-",
                _number(robot.velocity_limit[iv]),
                _number(robot.effort_limit[iv]),
            )
        )
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    lines.append("")
    lines.append(
        f"actuated joints ({len(rows)}; position rad or m, velocity rad/s or m/s, effort N m or N):"
    )
    for row in [header, *rows]:
        cells = [row[0].ljust(widths[0]), row[1].ljust(widths[1])]
        cells += [cell.rjust(w) for cell, w in zip(row[2:], widths[2:], strict=True)]
        lines.append("  " + "  ".join(cells).rstrip())
    return "\n".join(lines)


@subcommand("info", "show a robot's dimensions, joints, limits and soles", add_robot_arguments)
def run_info(args: argparse.Namespace) -> int:
    print(format_robot_info(robot_from_arguments(args)))
    return 0


def _add_solve_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("case", help="a shipped case (see `rh5opt list`; short names such as W2 "
                        "work) or a path to a case file (.toml)")
    parser.add_argument("--out", metavar="DIR", help="output directory (default results/<case>)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="edit the case by key path, checked as the case file is (repeatable), "
                             "e.g. --set 'phases[1].height=0.08'")
    parser.add_argument("--max-iter", type=int, metavar="N", help="override the case's iteration limit")
    parser.add_argument("--threads", type=int, default=1, choices=(1, 2),
                        help="threads for evaluating the knots (default 1)")
    parser.add_argument("--no-outputs", action="store_true",
                        help="write summary.json and solution.npz only (no analysis, figures or 1 kHz file)")
    parser.add_argument("--quiet", action="store_true", help="no iteration log")
    parser.add_argument("--solver", default="fddp", choices=("fddp", "ipopt"),
                        help="fddp (the case's box-FDDP, default) or ipopt (multiple-shooting transcription)")
    parser.add_argument("--hard-constraints", action=argparse.BooleanOptionalAction, default=None,
                        help="friction, CoP and joint limits as hard constraints, not penalties "
                        "(augmented Lagrangian on the box-FDDP core; with --solver ipopt, Ipopt's "
                        "inequalities); default: the case's [solver] hard")
    parser.add_argument("--warm-start-fddp", action="store_true",
                        help="with --solver ipopt: start Ipopt from the FDDP solution")
    parser.add_argument("--hessian", default="gauss-newton", choices=("gauss-newton", "exact"),
                        help="with --solver ipopt: Gauss-Newton (default) or exact Lagrangian Hessian")
    add_size_limit_arguments(parser)


def add_size_limit_arguments(parser: argparse.ArgumentParser) -> None:
    """``--max-memory-gb`` and ``--max-compile-minutes``: raise the size guard's maxima."""
    from rh5opt.size_guard import DEFAULT_COMPILE_MINUTES, DEFAULT_MEMORY_GB

    parser.add_argument("--max-memory-gb", type=float, metavar="GB",
                        help="refuse a case whose memory estimate exceeds this "
                             f"(default {DEFAULT_MEMORY_GB:g} GB or 80%% of the machine's memory)")
    parser.add_argument("--max-compile-minutes", type=float, metavar="MIN",
                        help="refuse a case whose cold-cache compile estimate exceeds this "
                             f"(default {DEFAULT_COMPILE_MINUTES:g} min)")


def size_limits_from_arguments(args: argparse.Namespace):
    """The :class:`~rh5opt.size_guard.SizeLimits` given on the command line."""
    from rh5opt.size_guard import SizeLimits

    return SizeLimits(memory_gb=args.max_memory_gb, compile_minutes=args.max_compile_minutes)


def _finite(value: float | None, spec: str) -> str:
    """A summary number (None where it was not finite: JSON has no NaN)."""
    return "not finite" if value is None else format(value, spec)


@subcommand("solve", "solve a case and write summary.json, solution.npz, analysis, figures and the 1 kHz trajectory",
            _add_solve_arguments)
def run_solve(args: argparse.Namespace) -> int:
    from rh5opt.solve import solve_case

    if args.max_iter is not None and args.max_iter < 0:
        raise UsageError(f"--max-iter must be ≥ 0, not {args.max_iter}")
    case = args.case
    if args.set:
        from rh5opt.cases import load_case
        from rh5opt.study.grid import parse_set

        case = load_case(args.case).with_overrides(dict(parse_set(item) for item in args.set))
    summary = solve_case(case, args.out, max_iter=args.max_iter, threads=args.threads,
                         verbose=not args.quiet, outputs=not args.no_outputs, solver=args.solver,
                         hard_constraints=args.hard_constraints,
                         warm_start_fddp=args.warm_start_fddp, hessian=args.hessian,
                         limits=size_limits_from_arguments(args))
    state = "converged" if summary["converged"] else f"NOT converged ({summary['status']})"
    cop = summary.get("max_cop_outside_m")
    by_solver: dict[str, int] = {}
    for stage in summary["stages"]:
        by_solver[stage["solver"]] = by_solver.get(stage["solver"], 0) + stage["iterations"]
    iterations = (f"{summary['iterations']} iterations" if len(by_solver) < 2 else
                  " + ".join(f"{n} {solver}" for solver, n in by_solver.items()) + " iterations")
    viol = summary.get("max_constraint_violation")
    print(f"{summary['case']}: {state} after {iterations}, cost "
          f"{_finite(summary['cost'], '.6g')}, solve {summary['solve_time_s']:.2f} s (build "
          f"{summary['build_time_s']:.1f} s), max gap {_finite(summary['max_gap'], '.2e')}"
          + ("" if viol is None else f", max constraint violation {viol:.2e}")
          + ("" if cop is None else f", max CoP outside {cop * 1000:.2f} mm"))
    if summary.get("verdict"):
        print(f"balance: {summary['verdict']}")
    if "tracking" in summary:  # absent when no solution was written
        from rh5opt.analysis.tracking import describe_tracking

        print("\n".join(describe_tracking(summary["tracking"])))
    print(f"results in {summary['output_dir']}")
    return 0 if summary["converged"] else 1


@subcommand("list", "list the shipped cases", lambda parser: None)
def run_list(args: argparse.Namespace) -> int:
    from rh5opt.cases import ALIASES, load_case, shipped_cases

    short = {v: k for k, v in ALIASES.items()}
    for name, path in shipped_cases().items():
        case = load_case(path)
        alias = f" ({short[name]})" if name in short else ""
        print(f"{name + alias:<28} {case.title}")
    return 0


def _add_report_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("directory", help="a result directory holding solution.npz")
    parser.add_argument("--no-figures", action="store_true", help="skip the figures")


@subcommand("report", "rebuild analysis.json, figures and the 1 kHz trajectory from solution.npz",
            _add_report_arguments)
def run_report(args: argparse.Namespace) -> int:
    from rh5opt.report import report

    summary = report(args.directory, figures=not args.no_figures)
    print(f"{summary['case']}: {summary['classification']}, max CoP outside "
          f"{summary['max_cop_outside_m'] * 1000:.2f} mm; wrote {len(summary['files'])} files "
          f"in {args.directory}")
    from rh5opt.analysis.tracking import describe_tracking

    print("\n".join(describe_tracking(summary["tracking"])))
    return 0


def _add_bench_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("what", nargs="+", metavar="CASE|FILE|nodes",
                        help="shipped cases (e.g. W2 J2) or case files (.toml) to solve side by "
                             "side, or 'nodes' for the knot benchmark")
    parser.add_argument("--against", default="crocoddyl", choices=("crocoddyl",),
                        help="the peer library (default crocoddyl)")
    parser.add_argument("--peer", default="both", choices=("both", "shipped", "corrected"),
                        help="Crocoddyl as shipped, with impulse knots evaluated fully in its "
                             "line search (corrected), or both (default)")
    parser.add_argument("--variant", help="solve the cases on another robot variant, e.g. "
                                          "full (RH5 with all joints, nv 38)")
    parser.add_argument("--threads", type=int, default=1, choices=(1, 2),
                        help="threads for both libraries (default 1)")
    parser.add_argument("--repeats", type=int, default=3, help="best of N runs (default 3)")
    parser.add_argument("--exported", action="append", default=[], metavar="DIR",
                        help="also time the exported C solver in DIR (rh5opt export-c CASE --out "
                             "DIR, then make -C DIR) beside the case it was exported from; "
                             "repeat for several cases")
    parser.add_argument("--mpc", action="store_true",
                        help="time the MPC's updates instead (rh5opt mpc in MuJoCo, 0.6 s horizon, one "
                             "thread): windows solved in C and by the Python loop, per-update solve "
                             "time median/p95/max and the loop's real-time factor")


@subcommand("bench", "benchmark against Crocoddyl in one run: solves (W2 J2 ...) or knot evaluations (nodes)",
            _add_bench_arguments)
def run_bench(args: argparse.Namespace) -> int:
    from rh5opt import bench

    if args.repeats < 1:
        raise UsageError(f"--repeats must be ≥ 1, not {args.repeats}")
    if args.mpc:
        if "nodes" in args.what or args.exported or args.threads != 1 or args.variant is not None:
            raise UsageError("--mpc times the MPC updates of cases at one thread: drop nodes, "
                             "--exported, --threads and --variant")
        for c in args.what:  # every case checked before the first run
            bench.load_bench_case(c)
        print(bench.format_mpc_table([bench.bench_mpc(c) for c in args.what]))
        return 0
    try:
        import crocoddyl  # noqa: F401
    except ImportError:
        raise UsageError("the benchmark needs crocoddyl==3.2.1: pip install -e '.[test]'") from None
    if "nodes" in args.what:
        print(bench.format_node_table(bench.bench_nodes(repeats=max(args.repeats, 10))))
    cases = [w for w in args.what if w != "nodes"]
    if cases:
        names = [bench.load_bench_case(c, args.variant).name for c in cases]  # all checked first
        exported: dict[str, str] = {}
        for d in args.exported:
            try:
                case_name = bench.exported_case_name(Path(d))
            except ValueError as e:
                raise UsageError(str(e)) from None
            if case_name not in names:
                raise UsageError(f"--exported {d} holds case {case_name!r}, which is not "
                                 f"benchmarked here ({', '.join(names)})")
            if args.threads != 1 or args.variant is not None:
                raise UsageError("--exported compares the exported solver at one thread on the "
                                 "case as exported: drop --threads/--variant")
            try:
                bench.check_exported(d, case_name)
            except ValueError as e:
                raise UsageError(str(e)) from None
            exported[case_name] = d
        evaluations = ("shipped", "corrected") if args.peer == "both" else (args.peer,)
        rows = [bench.bench_solve(c, repeats=args.repeats, evaluations=evaluations,
                                  threads=args.threads, variant=args.variant,
                                  exported=exported.get(n)) for c, n in zip(cases, names)]
        print(bench.format_solve_table(rows))
    return 0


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


# --- subcommands in their own modules (each registers itself when imported; one line each) --
import rh5opt.viz.command  # noqa: E402,F401  (animate, view, compare)
import rh5opt.sim.command  # noqa: E402,F401  rh5opt simulate
import rh5opt.study.command  # noqa: E402,F401  rh5opt study
import rh5opt.mpc.command  # noqa: E402,F401  rh5opt mpc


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
    :class:`~rh5opt.interrupts.Interrupted` (the previous handlers are restored after):
    the subcommand records the interruption (``summary.json`` of a solve says
    ``"interrupted"``) and the status is 128 + the signal number (130, 143).
    """
    from rh5opt.interrupts import interruption_of, signals_as_interrupts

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


if __name__ == "__main__":
    # `python -m rh5opt.cli`: run the imported module's main, whose registry holds the
    # subcommands that other modules registered through `rh5opt.cli` (not `__main__`).
    from rh5opt.cli import main as _main

    sys.exit(_main())
