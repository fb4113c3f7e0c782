"""MkDocs hook: the sections of the site that are generated from the code.

A page asks for a generated section with a marker line of its own:

- ``<!-- rh5opt:case-keys -->`` (docs/guide/cases.md): every key a case file may hold, table
  by table, from :mod:`rh5opt.case.schema` — the keys from its key tuples (``TOP_KEYS``,
  ``ROBOT_KEYS``, ..., ``PHASE_KEYS``), the range and unit of each numeric key from
  ``RANGES`` (:func:`~rh5opt.case.schema.key_range`), the allowed names from the schema's
  own name tuples, the defaults from the dataclasses that hold the parsed values
  (``SolverTable``, ``ContactSettings``, ``CostSettings``, the size limits) and the keyword
  defaults of the :class:`~rh5opt.phases.PhaseBuilder` methods. Only the one-line meaning
  of each key is prose, in :data:`MEANINGS`; the build fails when the schema has a key
  :data:`MEANINGS` does not explain or :data:`MEANINGS` explains a key the schema lacks, so
  the table cannot drift from the code.
- ``<!-- rh5opt:cli -->`` (docs/reference/cli.md): one section per subcommand, found by
  walking the argument parser of :func:`rh5opt.cli.build_parser` (nested subcommands too),
  with its description, usage and every argument with its help and default. Section ids
  are ``rh5opt-<command>`` (``rh5opt-export-ros2`` for a nested one): tests/test_docs.py
  checks that the built page has one for every subcommand.

- ``<!-- rh5opt:module-doc MODULE -->``: the docstring of ``MODULE``, for a module that
  mkdocstrings cannot collect (griffe skips the namespace package ``rh5opt.results``, which
  has no ``__init__.py``); its reST markup (````code````, ``:class:`x```) becomes Markdown.

A marker the hook does not know fails the build, as does a page that lost its marker.
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import re
import sys
from pathlib import Path

from mkdocs.exceptions import PluginError

#: The checkout being built: its rh5opt is the one documented, not an installed copy.
ROOT = Path(__file__).resolve().parents[2]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

MARKER = re.compile(r"^<!-- rh5opt:([a-z-]+)(?: ([A-Za-z0-9_.]+))? -->$", re.MULTILINE)

#: Pages that must hold a marker, and which.
EXPECTED = {"guide/cases.md": "case-keys", "reference/cli.md": "cli"}

#: One line of meaning per case-file key, by ``table.key`` (``phases.<kind>.key`` for a
#: phase's, ``phases.*.key`` for a key every phase kind that has it shares). Types, ranges,
#: units, allowed names and defaults are not written here: they come from the code.
MEANINGS = {
    "name": "the case's name (results go to `results/<name>`); default: the file's stem",
    "title": "a one-line title, printed by `rh5opt list` and in `summary.json`",
    "description": "free text about the motion",
    "thesis": "where the motion is stated in the thesis (free text)",
    "expected": "free-form table of what the thesis reports for the motion (not checked)",
    "robot": "the robot: see the `[robot]` table",
    "contacts": "how soles touch the ground: see the `[contacts]` table",
    "costs": "cost weights of every phase: see the `[costs]` table",
    "solver": "solver settings: see the `[solver]` table",
    "phases": "the motion, phase after phase: see the `[[phases]]` tables",
    "sequence": "a problem solved several times in a row: see the `[sequence]` table",
    "limits": "raises the size guard's maxima: see the `[limits]` table",
    "mpc": "the case's defaults for `rh5opt mpc` and `rh5opt export-c --mpc` (no offline solve reads them): see the `[mpc]` table",
    "gait": "a gait generator that expands into phases before the case's own: see the `[gait]` table",
    "surfaces": "planes besides the floor that contacts may stand on (a platform, a ramp, a wall): see the `[[surfaces]]` tables",
    "surfaces.name": "the surface's name, as a step's or a swing's `surface` names it (not `floor`, the plane z = 0)",
    "surfaces.height": "the height of the plane at `center` (a horizontal surface: its height)",
    "surfaces.normal": "the direction the surface faces, `[nx, ny, nz]` (any length but zero; `[0, 0, 1]` for a platform, horizontal for a wall): its friction cones and CoP rectangles are written in its frame",
    "surfaces.center": "`[x, y]` of the point the plane passes through (with `height`), the centre of its rectangle",
    "surfaces.extent": "`[length, width]` of its rectangle about `center`: the box the simulators add to their world (none: not simulated)",
    "phases.step.surface": "the declared surface the swing foot lands on (default: the floor): the landing place is moved onto it along its normal",
    "robot.name": "`rh5`, an example-robot-data robot name, or a URDF path (relative to the case file)",
    "robot.variant": "a bundled robot's variant (RH5: `fixed-arms`, `jump`, `full`; default `full`)",
    "robot.soles": "the two sole frames, `[left, right]` (known for RH5 and TALOS)",
    "robot.foot_size": "the support rectangle of each sole, `[length, width]`",
    "robot.locked": "joint names to lock at the posture (besides the variant's)",
    "robot.posture": "table of `joint = value`: the nominal posture's joint positions",
    "robot.effort": "the joints' effort limits, replacing the URDF's: one number for every joint or a table of `joint = limit`; the plan's control bounds, the simulator's actuator ranges and PD gains follow them (example-robot-data's Solo12 states a placeholder 1000 N·m)",
    "robot.contacts": "the robot's contact frames, tables of `name`, `frame`, `kind` (`point` or `surface`), `size` (a surface's `[length, width]`), `mu`, `offset` (the contact point in the frame's axes, `[x, y, z]`); default: the soles as surfaces `left`, `right`, or a quadruped's four feet as points",
    "contacts.gains": "Baumgarte gains `[Kp, Kd]` on the sole's placement error and velocity",
    "contacts.mu": "friction coefficient of the linearized cone",
    "contacts.friction_facets": "facets of the linearized friction cone (even)",
    "contacts.friction_inner": "`true`: inner approximation of the cone; `false`: outer",
    "contacts.restitution": "restitution of the impact map at touchdown",
    "costs.state": "weighted quadratic of the state's distance to the nominal posture",
    "costs.ctrl": "quadratic of the joint torques",
    "costs.limits": "quadratic barrier of the joint position and velocity limits",
    "costs.friction": "quadratic barrier of the friction cone (and unilaterality) per sole in contact",
    "costs.cop": "quadratic barrier of the centre of pressure inside each sole in contact",
    "costs.track": "tracking of the swing foot's reference placement",
    "costs.com": "tracking of the CoM target of a phase with `com`",
    "costs.pose": "pose recovery: weighted quadratic of the joints to the nominal posture",
    "costs.impulse_state": "weighted quadratic of the state on impulse knots",
    "costs.land": "landing sole's translation to its target on impulse knots",
    "costs.time": "weight of the motion's total duration (cost per second); only with free time steps",
    "costs.torso_weight": "the `state` cost's weight ω on the three torso joints",
    "costs.state_base_orientation": "the `state` cost's ω on the base orientation",
    "costs.state_joints": "the `state` cost's ω on the joints after the first three",
    "costs.state_base_velocity": "the `state` cost's ω on the base velocity",
    "costs.state_joint_velocity": "the `state` cost's ω on the joint velocities",
    "costs.impulse_joints": "the `impulse_state` cost's ω on the joints",
    "solver.name": "the DDP-family solver",
    "solver.max_iter": "iteration limit (of each inner solve with `hard = true`)",
    "solver.th_stop": "stopping threshold on the solver's expected decrease",
    "solver.init_reg": "initial regularization",
    "solver.control_bounds": "`effort`: torques bounded by the effort limits; `none`: unbounded",
    "solver.hard": "`true`: the barrier terms become hard constraints (augmented Lagrangian)",
    "solver.constraint_tolerance": "with `hard = true`: the largest violation accepted, in each constraint's units (N, N·m, rad, rad/s)",
    "sequence.count": "solve the phases this many times, each from the previous final state (thesis Eq. 5.1)",
    "limits.memory_gb": "the most memory (GB) a case may need before it is refused",
    "limits.compile_minutes": "the longest cold compile (minutes) a case may need before it is refused",
    "mpc.box_qp_while_infeasible": "the MPC's window solves take the box QP's gains at bounded knots while the warm start is infeasible (box-FDDP's `box_qp_while_infeasible`; every warm start is, at its first knot): set where take-off torques sit on their bounds (J2), off by default as it lowered the short walk's push recovery; `rh5opt mpc --box-qp-while-infeasible` sets it for one run",
    "mpc.alphas": "the MPC's window solves' line-search step lengths (1 to 10, decreasing, in (0, 1], the first 1; default the solvers' ten halvings 1 ... 1/512): a real-time budget on the rollouts of an update that rejects every step; J3 sets 1 ... 1/8",
    "mpc.rate": "the MPC's updates per second of simulated time (`rh5opt mpc --rate`, `export-c --mpc --rate`; default one per knot of the first phase, 1/dt): between updates the 1 kHz policy runs on the last solve's gains; J3 (RH5 with every joint) re-plans every second knot, 50 Hz",
    "mpc.line_search": "the MPC's window solves' line search after a rejected trial: `\"backtracking\"` (default, Crocoddyl's) tries the next step length; `\"interpolating\"` skips, up to 4 at once, the step lengths that a quadratic through the rejected trial's cost change predicts rejected (fewer rollouts where the cost grows much faster than the model says; it may take a shorter step); J2 sets it; `rh5opt mpc --line-search` sets it for one run",
    "mpc.feedback": "the MPC's 1 kHz law between updates: `\"riccati\"` (default) the window solve's gains, u = u* - K (x - x*); `\"pd\"` joint PD around each update's reference with the PD baseline's gains (kp = effort / 0.02 rad, kd = 0.01 s kp), for a robot whose window gains at an impact are far beyond its motors (solo12-jump); `rh5opt mpc --feedback` overrides it; `export-c --mpc` exports the law with its gains",
    "mpc.plan": "edits of the case by key path, as `--set` makes them, for the plan the MPC follows and solves its windows on (`rh5opt mpc`, `export-c --mpc`; `rh5opt solve` never reads them); a key the caller sets with `--set` keeps the caller's value. J3 sets `{ \"solver.control_bounds\" = \"effort\" }`: as the thesis planned it, it asks for more torque than RH5 has",
    "phases.*.kind": "the phase kind: `double`, `step`, `flight`, `impulse` (the biped's shorthand) or `general`",
    "phases.*.name": "a label for the phase in logs and figures",
    "phases.*.knots": "number of knots of the phase",
    "phases.*.dt": "time step of each knot; or free, `{ min = ..., max = ..., init = ... }` (s; `init` default the midpoint): chosen with the trajectory, knots fixed",
    "phases.*.same_dt_as": "the name of a phase with a free `dt` whose time step this phase shares (same knot count; instead of `dt`)",
    "phases.*.com": "CoM target at the phase's end: over a sole (`left`, `right`), their midpoint (`mid`) or an offset `[dx, dy, dz]` from the start",
    "phases.*.com_profile": "how the CoM target moves over the phase",
    "phases.*.costs": "this phase's cost weights, replacing the case's `[costs]` for the terms it names",
    "phases.step.swing": "the foot that swings",
    "phases.step.length": "how far the swing foot moves forward (x), from where it stands to where it lands (default 0)",
    "phases.step.height": "apex of the swing foot's reference above its start (default 0)",
    "phases.step.yaw": "how far the swinging sole turns, about the vertical",
    "phases.flight.length": "the jump's length: how far both feet move forward (default 0)",
    "phases.flight.height": "the apex of the feet's reference above take-off (default 0)",
    "phases.flight.knots": "number of flight knots; `\"auto\"`: the ballistic flight time of `height`",
    "phases.impulse.feet": "the feet that touch down",
    "phases.impulse.contacts": "the contacts that touch down (any of the robot's; instead of `feet`)",
    "phases.impulse.land": "with `contacts`: land each at its planned placement, or at its last swing reference (`swing_end`, as Crocoddyl's quadruped example)",
    "phases.general.contacts": "the contacts active in the phase (names of the robot's contacts; `[]` with `flight = true`)",
    "phases.general.swing": "table of `contact = { length | target, height, surface }`: a contact in touch before moves by `target` `[dx, dy, dz]` (or `length` forward) with a triangle of apex `height`, landing on the declared `surface` (default: the floor)",
    "phases.general.com_shift": "how far the CoM target moves over the phase, `[dx, dy, dz]`",
    "phases.general.com_start": "where the CoM target starts: the current target, or the contacts' centroid at the initial CoM height",
    "phases.general.flight": "`true`: a phase without contact",
    "gait.kind": "the gait (quadrupeds; `biped-walk` for a biped)",
    "gait.steps": "a biped walk's number of steps",
    "gait.feet": "the four feet `[left-front, right-front, left-hind, right-hind]` (default: the robot's)",
    "gait.cycles": "cycles of the gait in one problem",
    "gait.step_length": "how far each swinging foot moves forward in a full step",
    "gait.step_height": "apex of the swing reference",
    "gait.dt": "time step of every knot",
    "gait.step_knots": "knots of each swing",
    "gait.support_knots": "knots of each support phase on all feet",
    "gait.first_step": "`half`: the first steps are half steps (Crocoddyl's `firstStep`); `full`",
    "gait.jump_height": "a jump's apex of the CoM target above the take-off",
    "gait.jump_length": "a jump's displacement `[dx, dy, dz]`",
    "gait.ground_knots": "a jump's knots on the ground before and after",
    "gait.flying_knots": "a jump's knots rising, and as many falling",
}


def _schema_keys() -> dict[str, tuple[str, ...]]:
    """The keys of each table of a case file, by table (``phases.<kind>`` for phases)."""
    from rh5opt.case import schema

    tables = {"": schema.TOP_KEYS, "robot": schema.ROBOT_KEYS, "contacts": schema.CONTACT_KEYS,
              "costs": schema.COST_KEYS, "solver": schema.SOLVER_KEYS,
              "sequence": schema.SEQUENCE_KEYS, "limits": schema.LIMIT_KEYS,
              "gait": schema.GAIT_KEYS, "surfaces": schema.SURFACE_KEYS, "mpc": schema.MPC_KEYS}
    for kind, keys in schema.PHASE_KEYS.items():
        tables[f"phases.{kind}"] = keys
    return tables


def _meaning_key(table: str, key: str) -> str:
    """The :data:`MEANINGS` entry of ``key`` in ``table``: its own, else the shared phase one."""
    own = f"{table}.{key}" if table else key
    if own in MEANINGS or not table.startswith("phases."):
        return own
    return f"phases.*.{key}"


def _range(table: str, key: str) -> tuple[str, str]:
    """The values (with their range) and the unit of a numeric key, from ``RANGES``."""
    from rh5opt.case.schema import key_range

    path = f"{table}.{key}" if table else key
    if table == "surfaces":   # an array of tables: its ranges are written surfaces[].key
        path = f"surfaces[].{key}"
    for candidate in (path, f"{path}[]", f"{path}.*"):
        try:
            allowed = key_range(candidate)
        except KeyError:
            continue
        low = "(" if allowed.open_minimum else "["
        kind = "integer " if allowed.integer else ""
        values = f"{kind}{low}{allowed.minimum:g}, {allowed.maximum:g}]"
        if candidate.endswith("[]"):
            values = f"each entry {values}"
        elif candidate.endswith(".*"):
            values = f"each value {values}"
        return values, allowed.unit
    return "", ""


def _choices(table: str, key: str) -> str:
    """The names a string key may take, from the schema's own tuples."""
    from rh5opt.case import schema
    from rh5opt.gaits import FIRST_STEPS, GAITS
    from rh5opt.phases import COM_PROFILES, FEET

    names = {("solver", "name"): schema.SOLVERS, ("phases.*", "kind"): tuple(schema.PHASE_KEYS),
             ("gait", "kind"): GAITS, ("gait", "first_step"): FIRST_STEPS,
             ("phases.impulse", "land"): schema.LANDINGS,
             ("phases.general", "com_start"): schema.COM_STARTS,
             ("phases.step", "swing"): FEET, ("phases.impulse", "feet"): FEET,
             ("phases.*", "com_profile"): COM_PROFILES, ("phases.*", "com"): schema.COM_TARGETS,
             ("phases.*", "costs"): schema.COST_TERMS}
    shared = "phases.*" if table.startswith("phases.") else table
    found = names.get((table, key)) or names.get((shared, key))
    return ", ".join(f"`{n}`" for n in found) if found else ""


def _defaults() -> dict[str, object]:
    """Default values by ``table.key``, read from the objects that hold the parsed case."""
    from rh5opt.case.schema import Case, MPCTable, SolverTable
    from rh5opt.case import size
    from rh5opt.phases import ContactSettings, CostSettings, PhaseBuilder

    defaults: dict[str, object] = {}
    for prefix, cls in (("solver", SolverTable), ("contacts", ContactSettings), ("mpc", MPCTable)):
        for f in dataclasses.fields(cls):
            if f.default is not dataclasses.MISSING:
                defaults[f"{prefix}.{f.name}"] = f.default
    cost_fields = {f.name: f for f in dataclasses.fields(CostSettings)}
    for key in ("torso_weight", "state_base_orientation", "state_joints", "state_base_velocity",
                "state_joint_velocity", "impulse_joints"):
        defaults[f"costs.{key}"] = cost_fields[key].default
    defaults["sequence.count"] = {f.name: f for f in dataclasses.fields(Case)}["count"].default
    defaults["limits.memory_gb"] = size.DEFAULT_MEMORY_GB
    defaults["limits.compile_minutes"] = size.DEFAULT_COMPILE_MINUTES
    for kind, method in (("double", "double"), ("step", "step"), ("flight", "flight"),
                         ("impulse", "touchdown"), ("general", "phase")):
        for name, parameter in inspect.signature(getattr(PhaseBuilder, method)).parameters.items():
            if (parameter.default is not inspect.Parameter.empty and name != "costs"
                    and not name.startswith("_") and not (kind == "general" and name == "name")):
                defaults[f"phases.{kind}.{name}"] = parameter.default
    from rh5opt.gaits import FIRST_STEPS

    from rh5opt.phases import Surface

    for f in dataclasses.fields(Surface):
        if f.default is not dataclasses.MISSING:
            defaults[f"surfaces.{f.name}"] = f.default
    defaults["gait.cycles"] = 1
    defaults["gait.first_step"] = FIRST_STEPS[0]
    return defaults


def _value_text(value: object) -> str:
    if value is None:
        return "none"
    if isinstance(value, bool):
        return f"`{str(value).lower()}`"
    if isinstance(value, tuple):
        return "`[" + ", ".join(f"{v:g}" if isinstance(v, float) else str(v) for v in value) + "]`"
    if isinstance(value, float):
        return f"`{value:g}`"
    if isinstance(value, str):
        return f'`"{value}"`'
    return f"`{value}`"


def check_meanings() -> None:
    """Fail unless :data:`MEANINGS` explains exactly the schema's keys."""
    wanted = {_meaning_key(table, key) for table, keys in _schema_keys().items() for key in keys}
    missing = sorted(wanted - set(MEANINGS))
    extra = sorted(set(MEANINGS) - wanted)
    if missing or extra:
        raise PluginError(f"docs/hooks/generate.py MEANINGS is out of step with "
                          f"rh5opt/case/schema.py: keys without a meaning {missing}, meanings "
                          f"of keys the schema does not have {extra}")


def case_keys_markdown() -> str:
    """The case-file reference: one table per case-file table."""
    check_meanings()
    defaults = _defaults()
    headings = {"": "Top level", "robot": "`[robot]`", "contacts": "`[contacts]`",
                "costs": "`[costs]`", "solver": "`[solver]`", "sequence": "`[sequence]`",
                "limits": "`[limits]`", "gait": "`[gait]`", "surfaces": "`[[surfaces]]`",
                "mpc": "`[mpc]`"}
    out = []
    for table, keys in _schema_keys().items():
        title = headings.get(table) or f"`[[phases]]` with `kind = \"{table.split('.')[1]}\"`"
        anchor = "keys-" + (table.replace(".", "-") or "top")
        out += [f"### {title} {{#{anchor}}}", ""]
        if not table:  # a top-level key is a text or names a table described below
            out += ["| key | meaning |", "| --- | --- |"]
            out += [f"| `{key}` | {MEANINGS[key]} |" for key in keys]
            out.append("")
            continue
        out += ["| key | meaning | values | unit | default |", "| --- | --- | --- | --- | --- |"]
        for key in keys:
            values, unit = _range(table, key)
            choices = _choices(table, key)
            if choices:
                values = f"{values}; one of {choices}" if values else f"one of {choices}"
            path = f"{table}.{key}" if table else key
            if not values and isinstance(defaults.get(path), bool):
                values = "`true` or `false`"
            default_text = _value_text(defaults[path]) if path in defaults else ""
            if table == "costs" and path not in defaults:
                default_text = "absent: term not used"
            meaning = MEANINGS[_meaning_key(table, key)].replace("|", "\\|")
            out.append(f"| `{key}` | {meaning} | {values.replace('|', '/')} | {unit} | {default_text} |")
        out.append("")
    return "\n".join(out)


# --- the command line ----------------------------------------------------------------------


def walk_parser(parser: argparse.ArgumentParser, words: tuple[str, ...] = ("rh5opt",)):
    """Yield ``(words, parser, help)`` for every subcommand below ``parser``, depth first.

    argparse offers no public way to list a parser's subcommands: the subparsers action
    (``argparse._SubParsersAction``, in ``parser._actions``) is the standard library's own
    record of them, read here and in tests/test_docs.py.
    """
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {choice.dest: choice.help for choice in action._choices_actions}
            for name, sub in action.choices.items():
                path = (*words, name)
                yield path, sub, helps.get(name, "")
                yield from walk_parser(sub, path)


def section_id(words: tuple[str, ...]) -> str:
    """The CLI page's section id of a subcommand: ``rh5opt-solve``, ``rh5opt-export-ros2``."""
    return "-".join(words)


def _argument_row(action: argparse.Action, prog: str) -> str | None:
    if isinstance(action, (argparse._HelpAction, argparse._SubParsersAction)) \
            or action.help == argparse.SUPPRESS:
        return None
    if action.option_strings:
        metavar = action.metavar
        if metavar is None and action.nargs != 0:
            metavar = ("{" + ",".join(map(str, action.choices)) + "}" if action.choices
                       else action.dest.upper())
        if isinstance(metavar, tuple):
            metavar = " ".join(metavar)
        names = ", ".join(f"`{o}{' ' + metavar if metavar else ''}`" for o in action.option_strings)
    else:
        names = f"`{action.metavar or action.dest}`"
    text = action.help or ""
    if "%" in text:
        params = {**vars(action), "prog": prog}
        if isinstance(params.get("choices"), (list, tuple)):
            params["choices"] = ", ".join(map(str, params["choices"]))
        text = text % params
    default = action.default
    show_default = (action.option_strings and action.nargs != 0 and default not in (None, argparse.SUPPRESS)
                    and not isinstance(default, list))
    default_text = f"`{default}`" if show_default else ""
    return f"| {names} | {text.replace('|', '/')} | {default_text} |"


def cli_markdown() -> str:
    from rh5opt.cli import build_parser

    parser = build_parser()
    out = []
    for words, sub, summary in walk_parser(parser):
        depth = len(words)  # rh5opt solve: ##, rh5opt export ros2: ###
        out += [f"{'#' * depth} `{' '.join(words)}` {{#{section_id(words)}}}", ""]
        if sub.description or summary:
            out += [sub.description or summary, ""]
        usage = sub.format_usage().strip()
        out += ["```text", usage, "```", ""]
        rows = [row for row in (_argument_row(a, sub.prog) for a in sub._actions) if row]
        if rows:
            out += ["| argument | meaning | default |", "| --- | --- | --- |", *rows]
        else:
            out.append("No arguments.")
        out.append("")
    return "\n".join(out)


def module_doc_markdown(module: str | None) -> str:
    import importlib

    if not module:
        raise PluginError("<!-- rh5opt:module-doc --> needs a module name")
    text = inspect.cleandoc(importlib.import_module(module).__doc__ or "")
    if not text:
        raise PluginError(f"{module} has no docstring to show")
    text = re.sub(r":[a-z]+:`~?([^`]+)`", r"`\1`", text)
    text = re.sub(r"``([^`]+)``", r"`\1`", text)
    return text.replace("::\n", ":\n")


GENERATORS = {"case-keys": lambda argument: case_keys_markdown(),
              "cli": lambda argument: cli_markdown(),
              "module-doc": module_doc_markdown}


def on_page_markdown(markdown: str, page, config, files) -> str:
    found = [name for name, _ in MARKER.findall(markdown)]
    wanted = EXPECTED.get(page.file.src_uri)
    if wanted and wanted not in found:
        raise PluginError(f"{page.file.src_uri} lost its <!-- rh5opt:{wanted} --> marker")
    for name in found:
        if name not in GENERATORS:
            raise PluginError(f"{page.file.src_uri}: unknown marker <!-- rh5opt:{name} -->; "
                              f"known: {', '.join(GENERATORS)}")
    return MARKER.sub(lambda m: GENERATORS[m.group(1)](m.group(2)), markdown)
