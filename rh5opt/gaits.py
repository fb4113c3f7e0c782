"""Gait generators: a ``[gait]`` table of a case expanded into general phases.

A quadruped gait is written in a few lines::

    [gait]
    kind = "trot"          # walk, trot, pace, bound, jump
    step_length = 0.15     # m, forward travel of each swinging foot (a full step)
    step_height = 0.1      # m, apex of the swing reference
    dt = 0.01
    step_knots = 25
    support_knots = 2
    cycles = 1

and expands (:func:`expand_gait`) into the case's phases, as Crocoddyl's quadruped example
(``crocoddyl.utils.quadruped.SimpleQuadrupedalGaitProblem``) builds its problems: every cycle
is, per group of swinging feet, a support phase on all four feet (``support_knots``, no CoM
term), a phase on the other feet in which the group swings (``step_knots``; the CoM target moves
forward by ``step_length`` times the share of swinging feet, from the feet's centroid at the
CoM's height at the first step) and the touchdown of the group (an impulse landing each foot at
its last swing reference); the problem ends with one support knot (the terminal knot). The
first cycle's first group(s) take half steps (``first_step = "half"``, Crocoddyl's
``firstStep``; ``"full"`` takes full ones). Groups, in order (feet as left-front, right-front,
left-hind, right-hind):

=========  ===============================================================================
``walk``   RH, RF (the half steps), LH, LF — one foot at a time, a support phase before
           the first and the third
``trot``   the diagonals RF+LH (half step), LF+RH
``pace``   the right pair RF+RH (half step), the left pair LF+LH
``bound``  the front pair LF+RF, the hind pair LH+RH (full steps: Crocoddyl's bound takes
           no half step)
``jump``   ``ground_knots`` on four feet, ``flying_knots`` rising (the CoM target to half of
           ``jump_length`` [dx, dy, dz] plus ``jump_height``), ``flying_knots`` falling, the
           landing of all four feet displaced by ``jump_length``, ``ground_knots`` holding the
           CoM at the take-off target displaced by ``jump_length``
=========  ===============================================================================

``biped-walk`` is a biped's walk in its own phase kinds: ``support_knots`` of double support,
then ``steps`` steps of ``step_knots`` (the right foot first, then alternating; each foot moves
``step_length``, the first and the last ``first_step = "half"`` of it so that the feet end side
by side), each followed by the touchdown of the swinging foot and ``support_knots`` of double
support.

``feet`` names the four contacts (default: the robot's point feet, for the example-robot-data
quadrupeds). The expanded phases are plain phase tables (``kind = "general"`` and
``"impulse"``); the case's own ``[[phases]]`` follow them.
"""

from __future__ import annotations

from collections.abc import Mapping

from rh5opt.robots_registry import EXAMPLE_ROBOT_DATA_POINT_FEET

GAITS = ("walk", "trot", "pace", "bound", "jump", "biped-walk")
GAIT_KEYS = ("kind", "feet", "cycles", "step_length", "step_height", "dt", "step_knots",
             "support_knots", "first_step", "jump_height", "jump_length", "ground_knots",
             "flying_knots", "steps")
FIRST_STEPS = ("half", "full")
_STEPPING = ("step_length", "step_height", "dt", "step_knots", "support_knots")
_JUMPING = ("jump_height", "jump_length", "dt", "ground_knots", "flying_knots")

#: Groups of swinging feet per cycle (indices into feet = LF, RF, LH, RH); a support phase
#: precedes the groups whose index is listed in _SUPPORT_BEFORE; HALF: groups taking half
#: steps on the first cycle with first_step = "half".
_GROUPS = {"walk": ((3,), (1,), (2,), (0,)), "trot": ((1, 2), (0, 3)),
           "pace": ((1, 3), (0, 2)), "bound": ((0, 1), (2, 3))}
_SUPPORT_BEFORE = {"walk": (0, 2), "trot": (0, 1), "pace": (0, 1), "bound": (0, 1)}
_HALF = {"walk": (0, 1), "trot": (0,), "pace": (0,), "bound": ()}


class GaitError(ValueError):
    """A ``[gait]`` table that cannot be expanded; the message names the key."""


def default_feet(robot_name: str) -> list[str] | None:
    """The four point feet of a robot known by name (LF, RF, LH, RH order), or None."""
    feet = EXAMPLE_ROBOT_DATA_POINT_FEET.get(robot_name)
    return list(feet) if feet else None


def _require(gait: Mapping, keys, kind: str) -> None:
    for key in keys:
        if key not in gait:
            raise GaitError(f"a {kind!r} gait needs {key}")
    others = [k for k in gait if k not in (*keys, "kind", "feet", "cycles", "first_step")]
    if others:
        raise GaitError(f"{others[0]} is not a key of a {kind!r} gait (its keys: kind, feet, "
                        f"cycles, {', '.join(keys)}"
                        + (", first_step)" if kind != "jump" else ")"))


def _support(feet, knots: int, dt: float, name: str) -> dict:
    return {"kind": "general", "name": name, "contacts": list(feet), "knots": knots, "dt": dt,
            "costs": {"com": 0.0}}


def expand_gait(gait: Mapping, robot_name: str) -> list[dict]:
    """The phase tables of ``gait`` (a ``[gait]`` table whose numbers were range-checked);
    GaitError naming the key for a bad one."""
    kind = gait.get("kind")
    if kind not in GAITS:
        raise GaitError(f"kind must be one of {', '.join(map(repr, GAITS))}, not {kind!r}")
    if kind == "biped-walk":
        return _biped_walk(gait)
    feet = gait.get("feet", default_feet(robot_name))
    if feet is None:
        raise GaitError(f"feet: robot {robot_name!r} has no default quadruped feet; give "
                        "feet = [left-front, right-front, left-hind, right-hind] contact names")
    if (not isinstance(feet, list) or len(feet) != 4 or not all(isinstance(f, str) for f in feet)
            or len(set(feet)) != 4):
        raise GaitError(f"feet must be four distinct contact names (left-front, right-front, "
                        f"left-hind, right-hind), not {feet!r}")
    cycles = int(gait.get("cycles", 1))
    if kind == "jump":
        _require(gait, _JUMPING, kind)
        if "cycles" in gait and cycles != 1:
            raise GaitError("cycles: a jump is one jump (cycles = 1)")
        return _jump(gait, feet)
    _require(gait, _STEPPING, kind)
    first = gait.get("first_step", "half")
    if first not in FIRST_STEPS:
        raise GaitError(f"first_step must be one of {', '.join(map(repr, FIRST_STEPS))}, "
                        f"not {first!r}")
    L, h, dt = float(gait["step_length"]), float(gait["step_height"]), float(gait["dt"])
    n, support = int(gait["step_knots"]), int(gait["support_knots"])
    phases: list[dict] = []
    com_started = False
    for cycle in range(cycles):
        for g, group in enumerate(_GROUPS[kind]):
            if g in _SUPPORT_BEFORE[kind]:
                phases.append(_support(feet, support, dt, f"support {cycle + 1}.{g + 1}"))
            half = cycle == 0 and first == "half" and g in _HALF[kind]
            length = 0.5 * L if half else L
            swinging = [feet[i] for i in group]
            label = "+".join(swinging)
            step = {"kind": "general", "name": f"{label} step {cycle + 1}",
                    "contacts": [f for f in feet if f not in swinging],
                    "knots": n, "dt": dt,
                    "swing": {f: {"length": length, "height": h} for f in swinging},
                    "com_shift": [length * len(swinging) / 4.0, 0.0, 0.0]}
            if not com_started:
                step["com_start"] = "contacts"
                com_started = True
            phases.append(step)
            phases.append({"kind": "impulse", "name": f"{label} touchdown {cycle + 1}",
                           "contacts": swinging, "land": "swing_end"})
    phases.append(_support(feet, 1, dt, "final support"))
    return phases


def _jump(gait: Mapping, feet: list[str]) -> list[dict]:
    h, dt = float(gait["jump_height"]), float(gait["dt"])
    jump = gait["jump_length"]
    if not isinstance(jump, list) or len(jump) != 3:
        raise GaitError(f"jump_length must be [dx, dy, dz] in m, not {jump!r}")
    d = [float(x) for x in jump]
    ground, flying = int(gait["ground_knots"]), int(gait["flying_knots"])
    return [
        _support(feet, ground, dt, "take-off"),
        {"kind": "general", "name": "rise", "contacts": [], "flight": True, "knots": flying,
         "dt": dt, "com_start": "contacts",
         "com_shift": [d[0] / 2.0, d[1] / 2.0, d[2] / 2.0 + h],
         "swing": {f: {"target": list(d), "height": 0.0} for f in feet},
         "costs": {"track": 0.0}},
        {"kind": "general", "name": "fall", "contacts": [], "flight": True, "knots": flying,
         "dt": dt, "costs": {"com": 0.0}},
        {"kind": "impulse", "name": "landing", "contacts": list(feet)},
        {"kind": "general", "name": "landed", "contacts": list(feet), "knots": ground, "dt": dt,
         "com_start": "contacts", "com_shift": [0.0, 0.0, d[2]], "com_profile": "constant"},
    ]


def _biped_walk(gait: Mapping) -> list[dict]:
    keys = ("steps", "step_length", "step_height", "dt", "step_knots", "support_knots")
    for key in keys:
        if key not in gait:
            raise GaitError(f"a 'biped-walk' gait needs {key}")
    others = [k for k in gait if k not in (*keys, "kind", "first_step")]
    if others:
        raise GaitError(f"{others[0]} is not a key of a 'biped-walk' gait (its keys: kind, "
                        f"{', '.join(keys)}, first_step)")
    first = gait.get("first_step", "half")
    if first not in FIRST_STEPS:
        raise GaitError(f"first_step must be one of {', '.join(map(repr, FIRST_STEPS))}, "
                        f"not {first!r}")
    steps, L = int(gait["steps"]), float(gait["step_length"])
    dt, n, support = float(gait["dt"]), int(gait["step_knots"]), int(gait["support_knots"])
    phases = [{"kind": "double", "name": "double support", "knots": support, "dt": dt}]
    for i in range(steps):
        foot = ("right", "left")[i % 2]
        half = first == "half" and (i == 0 or i == steps - 1) and steps > 1
        phases += [
            {"kind": "step", "name": f"{foot} step {i + 1}", "swing": foot, "knots": n, "dt": dt,
             "length": 0.5 * L if half else L, "height": float(gait["step_height"])},
            {"kind": "impulse", "name": f"{foot} touchdown {i + 1}", "feet": [foot]},
            {"kind": "double", "name": "double support", "knots": support, "dt": dt},
        ]
    return phases
