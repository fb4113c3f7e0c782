"""``rh5opt info``: a robot's dimensions, joints, limits, soles and contacts."""

from __future__ import annotations

import argparse
import math

from rh5opt.cli.arguments import add_robot_arguments, robot_from_arguments
from rh5opt.cli.registry import subcommand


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
    if robot.contact_frames:
        lines.append("contacts    " + ", ".join(
            f"{c.name} ({c.kind}" + (f" on {c.frame}" if c.frame != c.name else "")
            + (f", mu {c.mu:g}" if c.mu is not None else "") + ")" for c in robot.contact_frames))
    else:
        lines.append("contacts    none declared")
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
