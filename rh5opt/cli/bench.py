"""``rh5opt bench``: rh5opt against Crocoddyl in one run (solves, knots, MPC updates)."""

from __future__ import annotations

import argparse
from pathlib import Path

from rh5opt.cli.registry import UsageError, subcommand


def _add_bench_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("what", nargs="+", metavar="CASE|FILE|nodes|robustness",
                        help="shipped cases (e.g. W2 J2) or case files (.toml) to solve side by "
                             "side, 'nodes' for the knot benchmark, or 'robustness' for the "
                             "hard-constraint suite (a generated family of motions, each solved "
                             "hard by the DDP core and by Ipopt; no Crocoddyl)")
    parser.add_argument("--only", action="append", default=[], metavar="TEXT",
                        help="with robustness: the members whose name contains TEXT "
                             "(repeatable; default all)")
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
    parser.add_argument("--coarse", metavar="FINE,SPAN",
                        help="with --mpc: the in-process windows' coarse horizon (rh5opt mpc --coarse)")
    parser.add_argument("--cold", action="store_true",
                        help="time the cases' cold builds instead: knot functions built from an "
                             "empty cache, per structure and stage (symbolic, codegen, compile, "
                             "load), best of --repeats rounds from an empty cache each; the native "
                             "runtime, built once per machine, is not counted")
    parser.add_argument("--command", action="store_true",
                        help="with --cold: also time the whole `rh5opt solve CASE` (all outputs) "
                             "in a fresh process with an empty cache")
    parser.add_argument("--mpc", action="store_true",
                        help="time the MPC's updates instead (rh5opt mpc in MuJoCo, 0.6 s horizon): "
                             "windows solved in C (--threads lanes of derivatives), by the Python loop "
                             "and by an exported MPC library (--exported DIR: rh5opt export-c CASE --mpc, "
                             "built), per-update solve time median/p95/p99/max, its split, and the "
                             "loop's real-time factor")


@subcommand("bench", "benchmark against Crocoddyl in one run: solves (W2 J2 ...) or knot evaluations (nodes)",
            _add_bench_arguments)
def run_bench(args: argparse.Namespace) -> int:
    from rh5opt.codegen.build import tier_set
    from rh5opt.peers import bench

    if args.repeats < 1:
        raise UsageError(f"--repeats must be ≥ 1, not {args.repeats}")
    if args.command and not args.cold:
        raise UsageError("--command goes with --cold")
    if "robustness" in args.what:
        with tier_set("optimized"):  # it times the solves too
            return _run_robustness(args)
    if args.only:
        raise UsageError("--only selects members of the robustness suite: "
                         "rh5opt bench robustness --only TEXT")
    if args.cold:
        if "nodes" in args.what or args.exported or args.mpc or args.threads != 1:
            raise UsageError("--cold times the builds of cases: drop nodes, --exported, --mpc "
                             "and --threads")
        for c in args.what:  # every case checked before the first build
            bench.load_bench_case(c, args.variant)
        rounds = [[bench.bench_cold(c, variant=args.variant, command=args.command)
                   for c in args.what] for _ in range(args.repeats)]  # cases interleaved
        print(bench.format_cold_table([bench.best_cold(r) for r in zip(*rounds)]))
        return 0
    # Timed solves run on the optimized libraries (never the fast first tier).
    with tier_set("optimized"):
        return _run_timed(args)


def _run_timed(args: argparse.Namespace) -> int:
    from rh5opt.peers import bench

    if args.coarse is not None and not args.mpc:
        raise UsageError("--coarse goes with --mpc")
    if args.mpc:
        if "nodes" in args.what or args.variant is not None:
            raise UsageError("--mpc times the MPC updates of cases: drop nodes and --variant")
        names = [bench.load_bench_case(c).name for c in args.what]  # all checked before a run
        libraries = {}
        for d in args.exported:  # MPC libraries (rh5opt export-c CASE --mpc), built
            from rh5opt.mpc.exported import ExportedLibrary

            try:
                library = ExportedLibrary(d)
            except ValueError as e:
                raise UsageError(str(e)) from None
            if library.case not in names or library.case in libraries:
                raise UsageError(f"--exported {d} holds the MPC of case {library.case!r}: give one "
                                 f"library per benchmarked case ({', '.join(names)})")
            libraries[library.case] = d
        try:
            from rh5opt.mpc.coarse import coarse_setting

            coarse = coarse_setting(args.coarse)
        except ValueError as e:
            raise UsageError(str(e)) from None
        print(bench.format_mpc_table([bench.bench_mpc(c, threads=args.threads, coarse=coarse,
                                                      exported=libraries.get(n))
                                      for c, n in zip(args.what, names)]))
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


def _run_robustness(args: argparse.Namespace) -> int:
    """``rh5opt bench robustness``: the table of :mod:`rh5opt.study.robustness`; exits 1
    when a member where Ipopt converged does not agree."""
    from rh5opt.study import robustness

    if args.what != ["robustness"] or args.mpc or args.exported or args.variant is not None \
            or args.threads != 1:
        raise UsageError("robustness runs alone: rh5opt bench robustness [--only TEXT]")
    chosen = [m for m in robustness.members()
              if not args.only or any(t in m.name for t in args.only)]
    if not chosen:
        raise UsageError(f"no robustness member matches {args.only}; the members: "
                         + ", ".join(m.name for m in robustness.members()))
    rows = []
    for member in chosen:
        rows.append(robustness.run_member(member))
        print(robustness.format_table(rows[-1:]).splitlines()[2], flush=True)
    print(robustness.format_table(rows))
    return 0 if all(r.agrees is not False for r in rows) else 1
