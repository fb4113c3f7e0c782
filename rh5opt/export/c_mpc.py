"""``rh5opt export-c CASE --mpc --out DIR``: the receding-horizon controller as a C99 library.

The directory builds with ``make`` and a C compiler alone (libc, libm) into
``librh5_mpc.a``, ``librh5_mpc.so`` and the example ``mpc_replay``; ``make check`` runs the
example under AddressSanitizer + UndefinedBehaviorSanitizer and, linked with an interposed
``malloc``/``calloc``/``realloc``/``free`` that counts, proves that the library allocates
nothing after ``rh5_mpc_create``, and that two contexts replaying in two threads give what
each gives alone (``mpc_replay --threads``; the library itself uses no threads). Files:

- the knot functions of the plan's structures and of the window terminal (the plan's
  cost-to-go, :mod:`rh5opt.mpc.cost_to_go`), ``state_integrate.c``/``state_difference.c``,
  generated as ``rh5opt export-c`` generates them (:mod:`rh5opt.export.c_solver`);
- the runtime (rh5opt/runtime/csrc): the controller solves its windows with the runtime's
  box-FDDP (``rh5_solver_*``), not a solver of its own;
- ``rh5_mpc.h`` (the API and ABI, documented there; this case's constants first),
  ``rh5_mpc.c`` (:data:`rh5opt.export.mpc_sources.MPC_C`, the controller), ``rh5_mpc_data.c``
  (the plan as data: reference states and controls, knot times, the structure and parameter
  row of every plan knot, the cost-to-go terminal row of every window end, bounds, the
  solver settings), ``mpc_replay.c``, ``alloc_count.c``, ``plan_states.txt`` (a state log of
  the plan itself, 1 ms steps, for ``make check``), ``solution.npz`` (the plan, which
  ``rh5opt mpc CASE --exported DIR`` simulates), ``rh5_mpc.json`` (the manifest: case,
  digest, settings) and the ``Makefile``.

The plan is what the in-process MPC follows (:func:`rh5opt.mpc.run.follow_plan`: the case
solved by box-FDDP, a chained case's problems as one plan, continued by hold knots, its
cost-to-go from the continued plan's solve); the settings are ``rh5opt mpc``'s (horizon,
rate, iterations per update, hold, ``solver_options``). The case digest is that of the
case's first problem.
Not in the library: the capture-point foothold rule (:mod:`rh5opt.mpc.footholds`: the
exported controller keeps the plan's footholds) and the Python reference's redo of a window
the C assembly cannot factor (the library reports ``RH5_MPC_EFACTOR`` and keeps the
solution in force).

The **case digest** (:func:`case_digest`) is the sha256 of the case's problem as numbers
(robot joints and masses, knot structures and their cost terms, every knot's parameter row,
x0, bounds): a library of another case or robot is refused at ``rh5_mpc_create`` (given the
expected digest) and by ``rh5opt mpc --exported``.
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path

import numpy as np

from rh5opt.export import mpc_sources
from rh5opt.export.c_sources import (KNOT_OPT, MANIFOLD_OPT, RUNTIME_OPT, ExportError, ExportInfo,
                                     c_array, c_double, function_init, generate_knot_sources,
                                     object_rules, structure_table)
from rh5opt.mpc.exported import ABI_VERSION, MANIFEST, case_digest, state_log_text
from rh5opt.runtime.library import SOURCES, runtime_headers, source_files
from rh5opt.runtime.whole_solve import INT_SETTINGS
from rh5opt.solvers.settings import LINE_SEARCHES
from rh5opt.util.atomic import write_text_atomic

#: The control step of the loop (s): the default activation delay of an update.
STEP_S = 1e-3
STATES_FILE = "plan_states.txt"

def export_mpc(case_name, out_dir: str | os.PathLike, *, horizon: float | None = None,
               rate: float | None = None, max_iter: int | None = None, hold: float | None = None,
               plan=None, verbose: bool = False, solver_options: dict | None = None) -> ExportInfo:
    """Write the MPC library of ``case_name`` (a shipped case, a path or a
    :class:`~rh5opt.case.schema.Case`, e.g. edited by ``--set``) into ``out_dir`` (see the
    module docstring).

    ``horizon``, ``rate``, ``max_iter``, ``hold``, ``solver_options``: as
    :func:`rh5opt.mpc.mpc` (None: its defaults; ``solver_options`` over the case's ``[mpc]``); ``plan``: a solved result of the case to follow instead of planning anew.
    Bad input raises ValueError (:class:`~rh5opt.export.c_sources.ExportError` for what the
    library does not have) before anything is written."""
    from rh5opt.case.schema import Case, load_case
    from rh5opt.mpc.controller import MPCController, MPCSettings
    from rh5opt.mpc.horizon import HorizonProblem
    from rh5opt.mpc.cost_to_go import cost_to_go_parameters
    from rh5opt.mpc.run import (DEFAULT_HOLD_S, DEFAULT_HORIZON_S, DEFAULT_MAX_ITER, check_settings,
                                check_solver_options, follow_plan, motion_horizon,
                                pd_feedback_gains, update_rate)
    from rh5opt.solvers.native import MIN_LOG

    t_start = time.perf_counter()
    asked_horizon, horizon = horizon, DEFAULT_HORIZON_S if horizon is None else horizon
    max_iter = DEFAULT_MAX_ITER if max_iter is None else max_iter
    hold = DEFAULT_HOLD_S if hold is None else hold
    check_settings(horizon, rate, max_iter, hold, "measured")
    solver_options = check_solver_options(solver_options)
    case = case_name if isinstance(case_name, Case) else load_case(case_name)
    plan_edits = case.mpc_edits()
    case = case.for_mpc()  # the plan the case's controller follows, as rh5opt mpc plans it
    solver_options = case.mpc.solver_options(solver_options)  # over the case's [mpc]
    rate = case.mpc.rate if rate is None else rate
    if case.solver.name not in ("box-fddp", "fddp"):
        raise ExportError(f"case {case.name!r} uses the solver {case.solver.name!r}; the MPC "
                          "solves its windows by box-FDDP")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ExportError(f"--out {str(out)!r} exists and is not a directory")
    robot = case.robot()
    problem = case.build(robot, index=0)
    rk4 = [i for i, k in enumerate(problem.all_knots) if k.structure.integrator == "rk4"]
    if rk4:
        raise ExportError(f"case {case.name!r} has RK4 knots (from knot {rk4[0]}); the C solver "
                          "integrates with symplectic Euler only")
    # the window length and update rate as rh5opt mpc takes them (of a free-timing plan its
    # optimized motion and step: the case's initial ones gave the library other update times)
    uncut = horizon
    horizon = motion_horizon(case, problem, asked_horizon, uncut)
    followed = follow_plan(case, problem, float(horizon), float(hold), plan, verbose)
    horizon = motion_horizon(case, problem, asked_horizon, uncut, followed.solution)
    rate = update_rate(problem, followed.solution, rate)
    mp, ev = followed.plan, followed.evaluator
    settings = MPCSettings(horizon_s=float(horizon), rate=rate, max_iter=int(max_iter),
                           th_stop=case.solver.th_stop, solver_options=solver_options)
    # the windows the controller can take, as the in-process controller counts them
    joints = np.arange(mp.problem.robot.model.nv - 6)
    max_knots = MPCController(ev, mp, settings, joints, joints, joints, len(joints),
                              STEP_S).max_knots()
    if max_knots < 1:
        raise ValueError(f"no {horizon:g} s horizon fits the plan of {case.name!r}")
    window = HorizonProblem(ev, mp)
    d = ev.description
    T = mp.T
    ends = sorted({k0 + mp.knots_for(k0, settings.horizon_s) for k0 in range(T)
                   if _fits(mp, k0, settings.horizon_s)})

    files: dict[str, str] = {}
    terminal = window.terminal_structure  # the cost-to-go terminal, after the plan's structures
    structures, knot_files, manifold = generate_knot_sources(
        [*d.structures, terminal],
        [int(rows.shape[1]) for rows in d.params] + [terminal.param_layout.size],
        mp.problem.robot.model, d.nq, d.nv, files)
    # A free-dt structure's dt is its nominal step (the compile key's); the table carries the
    # step its knots take (their time_step parameter, as the in-process assembly reads it:
    # FreeDtKnotModel.functions_at). With the nominal one the library's derivatives of a
    # free-timing plan's knots were those of another step: J1 with free timing rejected every
    # line-search step in 24 of 67 updates where the in-process controller rejected 1.
    structures = [(names, s.functions_at(F, rows) if getattr(s, "free_dt", False) else F, mask, size)
                  for (names, F, mask, size), s, rows
                  in zip(structures, d.structures, d.params, strict=False)] + structures[len(d.structures):]

    nus = [int(ev.nus[k]) for k in range(T)]
    offsets = np.concatenate([[0], np.cumsum(nus)]).astype(int)
    bounded = [bool(ev.bounded[k]) for k in range(T)]
    if case.solver.name == "fddp":
        bounded = [False] * T
    lb = np.concatenate([np.asarray(ev.u_lb[k], float) if bounded[k] else np.zeros(nus[k])
                         for k in range(T)])
    ub = np.concatenate([np.asarray(ev.u_ub[k], float) if bounded[k] else np.zeros(nus[k])
                         for k in range(T)])
    params = [ev.knot_parameters(k) for k in range(T)]
    end_rows = {e: cost_to_go_parameters(terminal, mp.xs[e], mp.Vx[e], mp.Vxx[e]) for e in ends}
    runtime = settings.solver_settings().runtime_settings()
    # [mpc] feedback = "pd": the PD baseline's gains on the plan's joints, as rh5opt mpc
    # takes them (rh5opt.mpc.run.pd_feedback_gains; that run checks them against these)
    pd_gains = pd_feedback_gains(robot) if case.mpc.feedback == "pd" else None
    digest = case_digest(problem)
    nu = max(nus) if nus else 0
    if any(n not in (0, nu) for n in nus):
        raise ExportError(f"case {case.name!r}: its running knots have different control sizes "
                          f"{sorted(set(nus))}; the library's torque vector is one size")
    constants = {
        "RH5_MPC_T": T, "RH5_MPC_NX": d.nx, "RH5_MPC_NDX": d.ndx, "RH5_MPC_NQ": d.nq,
        "RH5_MPC_NV": d.nv, "RH5_MPC_NU": nu, "RH5_MPC_NU_PLAN": int(offsets[-1]),
        "RH5_MPC_MAX_KNOTS": max_knots, "RH5_MPC_N_STRUCTURES": len(structures),
        "RH5_MPC_MAX_ITER": int(max_iter), "RH5_MPC_LOG_CAPACITY": max(int(max_iter), MIN_LOG),
        "RH5_MPC_HORIZON_S": c_double(settings.horizon_s), "RH5_MPC_RATE_HZ": c_double(rate),
        "RH5_MPC_STEP_S": c_double(STEP_S), "RH5_MPC_HOLD_S": c_double(hold),
        "RH5_MPC_T0": c_double(mp.times[0]), "RH5_MPC_MOTION_END": c_double(mp.motion_end),
        "RH5_MPC_FEEDBACK_PD": int(pd_gains is not None),
    }
    files["rh5_mpc.h"] = _header(case.name, digest, constants)
    files["rh5_mpc_data.h"] = mpc_sources.DATA_H
    files["rh5_mpc.c"] = mpc_sources.MPC_C
    files["rh5_mpc_data.c"] = _data_c(case.name, structures, d, T, params, end_rows, mp, nus,
                                      offsets, bounded, lb, ub, manifold, runtime, pd_gains)
    files["mpc_replay.c"] = mpc_sources.REPLAY_C
    files["alloc_count.c"] = mpc_sources.ALLOC_C
    files.update(source_files())
    files["Makefile"] = _makefile(knot_files, ["state_integrate.c", "state_difference.c"])
    files[STATES_FILE] = plan_state_log(mp, hold, delay=0.005)
    manifest = {"case": case.name, "case_digest": digest, "abi_version": ABI_VERSION,
                "horizon_s": settings.horizon_s, "rate_hz": rate, "max_iter": int(max_iter),
                "hold_s": float(hold), "nx": d.nx, "nq": d.nq, "nv": d.nv, "nu": nu,
                "plan_knots": T, "max_knots": max_knots, "th_stop": case.solver.th_stop,
                "footholds": "plan", "problems": int(case.count),
                "box_qp_while_infeasible": bool(runtime["box_qp_while_infeasible"]),
                "line_search": LINE_SEARCHES[runtime["line_search"]],
                "alphas": [float(a) for a in runtime["alphas"]], "plan_edits": plan_edits,
                "feedback": case.mpc.feedback,
                "pd_gains": None if pd_gains is None else {
                    "kp": [float(v) for v in pd_gains[0]], "kd": [float(v) for v in pd_gains[1]]}}
    out.mkdir(parents=True, exist_ok=True)
    total = 0
    for name, text in files.items():
        write_text_atomic(out / name, text)
        total += len(text.encode())
    followed.solution.save(out / "solution.npz")
    write_text_atomic(out / MANIFEST, json.dumps(manifest, indent=2) + "\n")
    names = sorted([*files, "solution.npz", MANIFEST])
    return ExportInfo(out, names, total, len(structures), T + 1, time.perf_counter() - t_start)


def _fits(plan, k0: int, horizon_s: float) -> bool:
    try:
        plan.knots_for(k0, horizon_s)
    except ValueError:
        return False
    return True


def plan_state_log(plan, hold: float, *, delay: float, step: float = STEP_S) -> str:
    """A state log (the format ``mpc_replay`` reads, see :func:`write_state_log`) of the plan
    itself: the start at the first knot, then the reference state of the nearest knot at
    every step of the motion and the hold."""
    t0 = float(plan.times[0])
    n = int(math.floor((plan.motion_end + hold - t0) / step + 1e-9))
    records = [("s", t0, plan.xs[0])]
    records += [("p", t0 + i * step, plan.xs[plan.nearest_knot(t0 + i * step)]) for i in range(n)]
    return state_log_text(records, len(plan.xs[0]), delay, step)


def _header(case: str, digest: str, constants: dict) -> str:
    defines = "\n".join(f"#define {k} {v}" if isinstance(v, int) else f"#define {k} ({v})"
                        for k, v in constants.items())
    return f"""/* rh5_mpc.h: the receding-horizon controller of rh5opt case {case!r} as a C library
 * (generated by `rh5opt export-c --mpc`). Link librh5_mpc.a or librh5_mpc.so and libm.
 *
 * This case: RH5_MPC_T plan knots with dynamics (the motion, then the hold knots),
 * states of RH5_MPC_NX values (tangent RH5_MPC_NDX), RH5_MPC_NU torques, windows of at
 * most RH5_MPC_MAX_KNOTS knots spanning RH5_MPC_HORIZON_S s, RH5_MPC_RATE_HZ updates per
 * second, RH5_MPC_MAX_ITER box-FDDP iterations per update.
 */
#ifndef RH5_MPC_H
#define RH5_MPC_H

#include <stdint.h>

#include "rh5_runtime.h"

#ifdef __cplusplus
extern "C" {{
#endif

#define RH5_MPC_CASE "{case}"
#define RH5_MPC_CASE_DIGEST "{digest}"
{defines}

{mpc_sources.API_H}"""


def _data_c(case, structures, d, T, params, end_rows, mp, nus, offsets, bounded, lb, ub,
            manifold, runtime, pd_gains=None) -> str:
    decl, rows = structure_table(structures, manifold)
    # identical rows (the hold knots') are written once
    arrays, seen = [], {}

    def row_name(prefix: str, row: np.ndarray) -> str:
        key = np.ascontiguousarray(row, dtype=float).tobytes()
        if key not in seen:
            seen[key] = f"{prefix}{len(seen)}"
            arrays.append(f"static const double {seen[key]}[] = {c_array(row)};")
        return seen[key]

    param_names = [row_name("row_", p) for p in params]
    end_names = [row_name("row_", end_rows[e]) if e in end_rows else "NULL" for e in range(T + 1)]
    us = np.concatenate([np.ravel(mp.us[k]) for k in range(T)] or [np.zeros(0)])
    xs = np.concatenate([np.ravel(x) for x in mp.xs])
    pd = "" if pd_gains is None else (
        f"\nconst double rh5_mpc_pd_kp[RH5_MPC_NU] = {c_array(pd_gains[0])};\n"
        f"\nconst double rh5_mpc_pd_kd[RH5_MPC_NU] = {c_array(pd_gains[1])};\n")
    s_lines = []
    for name, value in runtime.items():
        if name in ("alphas", "qp_alphas"):
            values = [float(a) for a in value]
            count = name.replace("alphas", "n_alphas")
            s_lines.append(f"    s->{count} = {len(values)};")
            s_lines += [f"    s->{name}[{i}] = {c_double(a)};" for i, a in enumerate(values)]
        elif name in INT_SETTINGS:
            s_lines.append(f"    s->{name} = {int(value)};")
        else:
            s_lines.append(f"    s->{name} = {c_double(value)};")
    return f"""/* The plan of case {case!r} as data (generated by `rh5opt export-c --mpc`). */
#include <math.h>
#include <stddef.h>

#include "rh5_mpc_data.h"

{chr(10).join(decl)}

const rh5_structure rh5_mpc_structures[RH5_MPC_N_STRUCTURES] = {{
{(',' + chr(10)).join(rows)}
}};

const int rh5_mpc_structure_of[RH5_MPC_T] = {{{', '.join(str(int(s)) for s in d.structure_of[:T])}}};

{chr(10).join(arrays)}

const double *const rh5_mpc_params[RH5_MPC_T] = {{{', '.join(param_names)}}};

const double *const rh5_mpc_ends[RH5_MPC_T + 1] = {{{', '.join(end_names)}}};

const double rh5_mpc_xs[(RH5_MPC_T + 1) * RH5_MPC_NX] = {c_array(xs)};

const double rh5_mpc_us[RH5_MPC_NU_PLAN > 0 ? RH5_MPC_NU_PLAN : 1] = {c_array(us)};

const int rh5_mpc_u_offset[RH5_MPC_T + 1] = {{{', '.join(str(int(o)) for o in offsets)}}};

const int rh5_mpc_nus[RH5_MPC_T] = {{{', '.join(str(n) for n in nus)}}};

const double rh5_mpc_times[RH5_MPC_T + 1] = {c_array(mp.times)};

const double rh5_mpc_dts[RH5_MPC_T] = {c_array(mp.dts())};

const unsigned char rh5_mpc_bounded[RH5_MPC_T] = {{{', '.join(str(int(b)) for b in bounded)}}};

const double rh5_mpc_u_lb[RH5_MPC_NU_PLAN > 0 ? RH5_MPC_NU_PLAN : 1] = {c_array(lb)};

const double rh5_mpc_u_ub[RH5_MPC_NU_PLAN > 0 ? RH5_MPC_NU_PLAN : 1] = {c_array(ub)};

const rh5_function rh5_mpc_integrate = {function_init("state_integrate", manifold["state_integrate"])};

const rh5_function rh5_mpc_difference = {function_init("state_difference", manifold["state_difference"])};

void rh5_mpc_solver_settings(rh5_settings *s)
{{
    rh5_settings_default(s);
{chr(10).join(s_lines)}
}}
{pd}"""


def _makefile(knot_files: list[str], manifold_files: list[str]) -> str:
    runtime = list(SOURCES)
    library = ["rh5_mpc.c", "rh5_mpc_data.c", *runtime, *knot_files, *manifold_files]
    objects = [f.replace(".c", ".o") for f in library]
    rules = ["rh5_mpc.o: rh5_mpc.c rh5_mpc.h rh5_mpc_data.h rh5_runtime.h\n\t$(CC) $(CFLAGS) $(OPT) -c -o $@ rh5_mpc.c",
             "rh5_mpc_data.o: rh5_mpc_data.c rh5_mpc.h rh5_mpc_data.h rh5_runtime.h\n\t$(CC) $(CFLAGS) $(OPT) -c -o $@ rh5_mpc_data.c"]
    rules += object_rules(knot_files, manifold_files)
    sources = " ".join(library)
    return f"""# The MPC library of one rh5opt case (generated by `rh5opt export-c --mpc`): cc, libc, libm.
#   make          librh5_mpc.a, librh5_mpc.so and the example ./mpc_replay
#   make check    mpc_replay on {STATES_FILE} under AddressSanitizer + UndefinedBehaviorSanitizer,
#                 then linked with alloc_count.c: no allocation inside the library after create,
#                 then two contexts in two threads (sanitized) equal each alone
# OPT=-O3 KNOT_OPT=-O1 for a build without -march=native (other CPUs of the architecture).
CC = cc
CFLAGS = -std=gnu99 -fPIC
OPT = {RUNTIME_OPT}
KNOT_OPT = {KNOT_OPT}
MANIFOLD_OPT = {MANIFOLD_OPT}
OBJECTS = {' '.join(objects)}
SANITIZE = -O1 -g1 -fno-omit-frame-pointer -fsanitize=address,undefined -fno-sanitize-recover=undefined

all: librh5_mpc.a librh5_mpc.so mpc_replay

librh5_mpc.a: $(OBJECTS)
\trm -f $@
\tar rcs $@ $(OBJECTS)

librh5_mpc.so: $(OBJECTS)
\t$(CC) -shared -o $@ $(OBJECTS) -lm

mpc_replay: mpc_replay.c rh5_mpc.h librh5_mpc.a
\t$(CC) $(CFLAGS) $(OPT) -pthread -o $@ mpc_replay.c librh5_mpc.a -lm

mpc_replay_asan: mpc_replay.c {sources} rh5_mpc.h rh5_mpc_data.h {' '.join(runtime_headers())}
\t$(CC) $(CFLAGS) $(SANITIZE) -pthread -o $@ mpc_replay.c {sources} -lm

mpc_replay_count: mpc_replay.c alloc_count.c rh5_mpc.h librh5_mpc.a
\t$(CC) $(CFLAGS) $(OPT) -DRH5_COUNT_ALLOC -pthread -o $@ mpc_replay.c alloc_count.c librh5_mpc.a -lm

check: mpc_replay_asan mpc_replay_count
\t./mpc_replay_asan {STATES_FILE} > check_asan.txt
\t./mpc_replay_count {STATES_FILE} > check_count.txt
\t./mpc_replay_asan --threads {STATES_FILE}
\t@tail -n 1 check_asan.txt
\t@echo "check: OK (sanitizers clean, no allocation after rh5_mpc_create, two threads equal each alone)"

{chr(10).join(rules)}

clean:
\trm -f librh5_mpc.a librh5_mpc.so mpc_replay mpc_replay_asan mpc_replay_count *.o check_*.txt

.PHONY: all check clean
"""
