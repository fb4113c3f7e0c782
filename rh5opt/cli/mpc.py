"""``rh5opt mpc CASE``: plan a case, then run it in a simulator under whole-body MPC.

Exit status 0 when the robot stayed up, 1 when it fell (all results are still written),
2 for bad input, including a horizon longer than the motion, an update rate above 1 kHz
or ≤ 0 and a plan that does not converge (nothing is written). Imported by
:mod:`rh5opt.cli` for every command: the MPC code loads in :func:`run`.
"""

from __future__ import annotations

import argparse

from rh5opt.cli.arguments import add_set_argument, case_from_arguments
from rh5opt.cli.registry import subcommand

_ENGINES = ("mujoco", "pybullet")


def _delay(text: str):
    if text == "measured":
        return text
    try:
        return float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--delay takes 'measured' or seconds, not {text!r}") from None


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("case", metavar="CASE", help="a shipped case (W2, J2, ...) or a case file")
    add_set_argument(parser)
    parser.add_argument("--engine", default=_ENGINES[0], metavar="|".join(_ENGINES),
                        help=f"physics engine (default {_ENGINES[0]})")
    parser.add_argument("--horizon", type=float, metavar="S",
                        help="seconds of the plan's knots per solve (default 0.6, or the whole motion when it "
                             "is shorter; with --exported: the library's)")
    parser.add_argument("--rate", type=float, metavar="HZ",
                        help="updates per second of simulated time, at most 1000 (default: 1/dt of "
                             "the plan's first phase)")
    parser.add_argument("--max-iter", type=int, metavar="N",
                        help="box-FDDP iterations per update (default 1; with --exported: the library's)")
    parser.add_argument("--delay", type=_delay, default="measured", metavar="measured|S",
                        help="when a solve takes effect: after its measured wall time (default) or a "
                             "fixed delay in seconds (at least one 1 ms step)")
    parser.add_argument("--damping", type=float, default=1.0, metavar="F",
                        help="joint damping of the torque-controlled joints toward the MPC's velocity, as a "
                             "fraction of the simulator's PD damping (default 1; 0: the bare Riccati law)")
    parser.add_argument("--footholds", choices=("capture-point", "plan"),
                        help="where the upcoming touchdown goes: moved by the capture-point rule when a "
                             "push carries the robot past what the stance foot absorbs (default), or "
                             "always the plan's (with --exported: always the plan's)")
    parser.add_argument("--retime", action="store_true",
                        help="online step re-timing: the capture-point step-timing rule may land the next "
                             "touchdown (and everything after it) sooner by whole knots when the foothold "
                             "alone cannot reach the capture point (off by default: the plan's timing; "
                             "needs the capture-point footholds; not with --exported)")
    parser.add_argument("--hold", type=float, metavar="S",
                        help="hold the final posture for S seconds after the motion (default 1; with "
                             "--exported: the library's)")
    parser.add_argument("--box-qp-while-infeasible", action="store_true",
                        help="solve the windows with box-FDDP's box QP from the first iteration, though the "
                             "warm start is infeasible (fewer updates whose line search rejects every step; "
                             "off by default: it weakened push recovery on the short walk; the case's [mpc] "
                             "box_qp_while_infeasible sets it, J2's does, --set mpc.box_qp_while_infeasible=false "
                             "undoes it); with --exported: export with it instead")
    # (rh5opt.solvers.settings.LINE_SEARCHES, spelled here for the same reason as --feedback's)
    parser.add_argument("--line-search", choices=("backtracking", "interpolating"),
                        help="the window solves' line search after a rejected trial: backtracking "
                             "(Crocoddyl's, the next step length) or interpolating (skip the step "
                             "lengths a quadratic fit of the rejected trial predicts rejected, up to 4 "
                             "at once: fewer rollouts in the slowest updates); default: the case's "
                             "[mpc] line_search, backtracking but for J2; with --exported: export "
                             "with it instead")
    parser.add_argument("--threads", type=int, default=1, choices=(1, 2),
                        help="lanes of the C window solve's knot derivatives (default 1; 2 uses a "
                             "second core, same updates bit for bit; not with --exported)")
    # (rh5opt.case.schema.MPC_FEEDBACK, spelled here: the parser imports no case module, which
    # would load CasADi and Pinocchio for every command)
    parser.add_argument("--feedback", choices=("riccati", "pd"),
                        help="the 1 kHz law between updates: riccati, the window solve's gains "
                             "(u = u* - K (x - x*)), or pd, joint PD around the update's reference "
                             "with the PD baseline's gains (u = u* - kp (q - q*) - kd (v - v*)); "
                             "default: the case's [mpc] feedback, riccati but for solo12-jump; "
                             "with --exported: the library's law (export with --set mpc.feedback=pd "
                             "for pd)")
    parser.add_argument("--no-prepare", action="store_true",
                        help="do not differentiate the next window between updates (by default the C "
                             "window solve's knots 1..N are differentiated from the shifted warm start "
                             "while the last policy runs, so an update differentiates knot 0 alone; the "
                             "same updates bit for bit, the preparation's time reported apart)")
    parser.add_argument("--coarse", metavar="FINE,SPAN",
                        help="windows of FINE plan knots, then knots of SPAN plan knots each over the "
                             "rest of the horizon (free-dt twins of the plan's structures, compiled once; "
                             "off by default; with the plan's footholds, not with --retime/--exported)")
    parser.add_argument("--exported", metavar="DIR",
                        help="run the loop on the MPC library exported and built in DIR (rh5opt export-c "
                             "CASE --mpc --out DIR; make -C DIR) instead of the in-process solver")
    parser.add_argument("--push", action="append", default=[], metavar="t=T,force=FX,FY,FZ[,duration=D]",
                        help="push the base with a force (N, world axes) from time T for D s (default 0.1); "
                             "repeatable; the PD run beside gets the same pushes")
    parser.add_argument("--plan", metavar="RESULT_DIR",
                        help="follow this converged `rh5opt solve` result of CASE instead of planning anew")
    parser.add_argument("--out", metavar="DIR", help="output directory (default results/CASE/mpc-ENGINE)")
    parser.add_argument("--no-pd", action="store_true", help="skip the PD-tracking run beside it")
    parser.add_argument("--no-figures", action="store_true", help="write mpc.json and the logs only")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")


def format_summary(s: dict) -> str:
    """The lines ``rh5opt mpc`` prints."""
    state = f"FELL at {s['fall_time_s']:.3f} s ({s['fall_reason']})" if s["fell"] else "stayed up"
    st, it, cpu = s["solve_time_ms"], s["iterations_per_update"], s["solve_cpu_ms"]
    cfg = s["settings"]
    lines = [f"{s['case']} in {s['engine']} under MPC (horizon {cfg['horizon_s']:g} s, "
             f"{cfg['rate_hz']:.4g} Hz, ≤ {cfg['max_iter']} iterations): {state} "
             f"({s['simulated_s']:.2f} s simulated, {s['real_time_factor']:.2f}x real time)",
             f"  {s['updates']} updates, solve time median {st['median']:.1f} ms, p95 {st['p95']:.1f} ms, "
             f"max {st['max']:.1f} ms (CPU median {cpu['median']:.1f} ms, p95 {cpu['p95']:.1f} ms); "
             f"iterations median {it['median']:g}, max {it['max']}",
             *([f"  {s['rejecting_updates']['count']} of {s['rejecting_updates']['of']} updates rejected "
                "every line-search step"] if s.get("rejecting_updates", {}).get("of") else []),
             "  base error max x, y, z: " + ", ".join(f"{1e3 * e:.1f}" for e in s["base_position_error_max_m"])
             + " mm"]
    edits = s.get("plan", {}).get("edits") or {}
    if edits:
        lines.append("  plan: the case's [mpc] plan edits " + ", ".join(f"{k}={v}" for k, v in edits.items())
                     + " (--set the key to plan otherwise)")
    over = s.get("plan", {}).get("torque_over_limit_Nm") or {}
    if over:
        worst = max(over, key=over.get)
        within = ("--set solver.name=box-fddp" if s.get("plan", {}).get("solver") == "fddp"
                  else "--set solver.control_bounds=effort")  # FDDP plans without bounds
        lines.append(f"  the plan asks for more torque than the robot has at {len(over)} joint(s) (up to "
                     f"{over[worst]:.1f} N·m over at {worst}); the simulated actuators clip there - plan "
                     f"within the limits with {within}")
    why = cfg.get("footholds", {}).get("why")
    if why:
        lines.append(f"  footholds: the plan's, as {why}")
    for shift in s.get("foothold_shifts", []):
        dx, dy = shift["shift_m"]
        lines.append(f"  {shift['foot']} touchdown at {shift['touchdown_s']:.2f} s moved by "
                     f"{1e3 * dx:+.0f}, {1e3 * dy:+.0f} mm (capture point)")
    for change in s.get("timing_changes", []):
        lines.append(f"  {change['foot']} touchdown re-timed at {change['t']:.3f} s: "
                     f"{change['old_touchdown_s']:.3f} -> {change['new_touchdown_s']:.3f} s "
                     f"({change['knots']:+d} knots)")
    if "pd" in s:
        p = s["pd"]
        pd_state = f"FELL at {p['fall_time_s']:.3f} s ({p['fall_reason']})" if p["fell"] else "stayed up"
        lines.append(f"  PD tracking: {pd_state}; base error max x, y, z: "
                     + ", ".join(f"{1e3 * e:.1f}" for e in p["base_position_error_max_m"]) + " mm")
    return "\n".join(lines)


def solver_options(args: argparse.Namespace) -> dict | None:
    """The window solves' settings the command line asks for (None: the case's)."""
    options = {}
    if args.box_qp_while_infeasible:
        options["box_qp_while_infeasible"] = True
    if args.line_search is not None:
        options["line_search"] = args.line_search
    return options or None


@subcommand("mpc", "plan a case and run it in a simulator under whole-body MPC (receding-horizon box-FDDP)",
            add_arguments)
def run(args: argparse.Namespace) -> int:
    from rh5opt.mpc.run import mpc

    result = mpc(case_from_arguments(args), args.engine, horizon=args.horizon, rate=args.rate, max_iter=args.max_iter,
                 pushes=args.push, out=args.out, hold=args.hold, delay=args.delay,
                 pd_baseline=not args.no_pd, figures=not args.no_figures, progress=not args.quiet,
                 plan=args.plan, damping=args.damping, footholds=args.footholds, exported=args.exported,
                 solver_options=solver_options(args),
                 retime=args.retime, threads=args.threads, coarse=args.coarse,
                 prepare=not args.no_prepare, feedback=args.feedback)
    print(format_summary(result.summary))
    print(f"results in {result.out_dir}")
    return 1 if result.fell else 0
