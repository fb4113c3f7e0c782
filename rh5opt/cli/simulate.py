"""``rh5opt simulate RESULT_DIR``: run a solved motion in MuJoCo or PyBullet.

Exit status 0 when the robot stayed up, 1 when it fell (all results are still written),
2 for bad input (nothing is written). This module is imported by :mod:`rh5opt.cli` for
every command, so it imports nothing heavy: the simulation code loads in :func:`run`.
"""

from __future__ import annotations

import argparse

from rh5opt.cli.registry import UsageError, subcommand

_ENGINES = ("mujoco", "pybullet")  # for the help text; rh5opt.sim.engines checks the name


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("directory", metavar="RESULT_DIR",
                        help="a result directory of `rh5opt solve` (holding solution.npz), or a solution.npz")
    parser.add_argument("--engine", default=_ENGINES[0], metavar="|".join(_ENGINES),
                        help=f"physics engine (default {_ENGINES[0]}; `pip install 'rh5opt[sim]'` installs both)")
    parser.add_argument("--controller", default="pd", metavar="pd|pd-ff",
                        help="joint PD on the 1 kHz reference (pd, the thesis's; default) or PD plus the "
                             "planned torques as feed-forward (pd-ff)")
    parser.add_argument("--hold", type=float, default=1.0, metavar="S",
                        help="hold the last posture for S seconds after the motion (default 1)")
    parser.add_argument("--push", action="append", default=[], metavar="t=T,force=FX,FY,FZ[,duration=D]",
                        help="push the base with a force (N, world axes) from time T for D s (default 0.1); repeatable")
    parser.add_argument("--out", metavar="DIR", help="output directory (default RESULT_DIR/sim-ENGINE)")
    parser.add_argument("--mu", type=float, help="override the friction coefficient the solve recorded")
    parser.add_argument("--no-figures", action="store_true", help="write sim.json and the log only")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")


def _mm(values) -> str:
    return ", ".join(f"{1e3 * v:+.1f}" for v in values)


def format_summary(summary: dict) -> str:
    """The lines ``rh5opt simulate`` prints about a finished simulation."""
    s = summary
    state = (f"FELL at {s['fall_time_s']:.3f} s ({s['fall_reason']})" if s["fell"] else "stayed up")
    lines = [f"{s['case']} in {s['engine']} {s['engine_version']} under {s['controller']}: {state} "
             f"({s['simulated_s']:.2f} s simulated, {s['real_time_factor']:.2f}x real time)"]
    ranges = s["base_position_error_range_m"]
    lines.append("  base error x, y, z: " + "; ".join(
        f"[{1e3 * lo:+.1f}, {1e3 * hi:+.1f}] mm" for lo, hi in ranges)
        + f" (RMS {_mm(s['base_position_error_rms_m'])} mm)")
    thesis = s.get("thesis")
    if thesis:
        parts = []
        for axis, r in zip("xyz", thesis["base_position_error_range_m"], strict=True):
            if r is not None:
                parts.append(f"{axis} [{1e3 * r[0]:+.0f}, {1e3 * r[1]:+.0f}] mm")
        lines.append(f"  thesis (PyBullet, Fig. {thesis['figure']}): " + ", ".join(parts)
                     + ("" if thesis["stayed_up"] else f"; it fell: {thesis.get('note', '')}"))
    worst = max(s["joint_rms_rad"], key=s["joint_rms_rad"].get)
    lines.append(f"  joint RMS error: largest {s['joint_rms_rad'][worst] * 1e3:.2f} mrad ({worst}); "
                 f"foot slip {s['max_foot_slip_m'] * 1e3:.1f} mm; CoP outside the feet "
                 f"{s['max_cop_outside_m'] * 1e3:.2f} mm")
    return "\n".join(lines)


@subcommand("simulate", "run a solved motion in a physics simulator (MuJoCo or PyBullet) under joint PD at 1 kHz",
            add_arguments)
def run(args: argparse.Namespace) -> int:
    from rh5opt.sim import simulate

    if args.hold is not None and not args.hold >= 0:
        raise UsageError(f"--hold must be ≥ 0 s, not {args.hold}")
    result = simulate(args.directory, engine=args.engine, controller=args.controller, hold=args.hold,
                      pushes=args.push, out=args.out, mu=args.mu, figures=not args.no_figures,
                      progress=not args.quiet)
    print(format_summary(result.summary))
    print(f"results in {result.out_dir}")
    return 1 if result.fell else 0
