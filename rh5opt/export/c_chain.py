"""``rh5opt export-c CASE`` of a chained case (``[sequence] count = N > 1``): one C99 program
that solves the case's N problems in sequence, as ``rh5opt solve`` does
(:func:`rh5opt.pipeline.solve_parts`).

What ``rh5opt solve`` does per problem ``i``, and where the program takes it from:

- **the problem** (knot parameters, bounds): ``Case.build(robot, x0=..., index=i)`` builds it
  in Python from the previous problem's final state; its targets depend on that state in
  ways only the case builder knows (phases placed relative to the start), so the export
  solves the chain once in Python and embeds each problem's knot parameters. The knot
  structures are compiled once: problems share a structure where their structures have the
  same :func:`~rh5opt.knots.compiled.structure_key` (the compile cache's key);
- **x0**: problem 0's is embedded; problem ``i + 1`` starts from the program's own final
  state of problem ``i`` (``rh5_solver_set_x0``), as Python takes ``xs[-1]``;
- **the warm start**: Python starts every problem from ``x0`` at every knot and the
  quasi-static controls at ``x0`` (:meth:`rh5opt.problem.Problem.quasi_static_controls`, the
  minimum-norm ``(u, λ)`` of ``S u + Σ J_cᵀ λ = g(q0)``); they depend on ``x0``, so the
  program computes them: per distinct (contacts, nu) one generated function
  ``quasi_static_<k>(x) -> u`` = the last ``nu`` entries of ``(S Sᵀ + Σ J_cᵀ J_c)⁻¹ g(q)``
  (the minimum-norm solution ``Aᵀ (A Aᵀ)⁻¹ g`` of ``A = [S, J_cᵀ]``; without contacts
  ``Sᵀ g``). The export checks it against Python's pseudo-inverse at every problem's x0 to
  1e-12 (relative to the largest torque) and refuses a contact set where it does not hold
  (a rank-deficient ``A Aᵀ``);
- **the solve**: box-FDDP from ``init_reg`` (``is_feasible`` 0), or with hard constraints the
  C outer loop (``rh5_outer_solve``) over the augmented problem, as the single-problem export
  (:mod:`rh5opt.export.c_solver`); the chain stops after the first problem that does not
  converge, as Python's does.

The program ``solve`` prints one line per problem, ``problem=I iterations=N cost=C
solve_time_s=T status=S`` (hard: `` outer=K max_violation=V``), then a last line over the
whole chain: iterations and cost summed, the status (the first unconverged problem's, else
converged), ``problems=P`` solved (hard: outer summed, the largest violation); it writes
``solution.csv``: today's columns after a leading ``problem`` column, every problem's knots
in turn, and ``guess.csv``: ``problem,us...``, each problem's quasi-static guess.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import casadi as ca
import numpy as np

from rh5opt.compiled.description import describe
from rh5opt.export.c_sources import (
    OUTER_STATUS_NAME_C,
    SOLVER_STATUS_NAME_C,
    ExportError,
    ExportInfo,
    c_array,
    c_double,
    constraint_sets_c,
    function_init,
    generate_c,
    generate_knot_sources,
    makefile_text,
    outer_settings_c,
    structure_table,
)
from rh5opt.runtime.library import source_files
from rh5opt.util.atomic import write_text_atomic

#: The quasi-static guess in C against Python's pseudo-inverse, relative to the largest torque.
GUESS_RTOL = 1e-12


def quasi_static_function(model, contacts, nu: int, name: str) -> ca.Function:
    """``name(x) -> u``: the controls of :meth:`rh5opt.problem.Problem.quasi_static_controls`
    at a knot with these contacts and ``nu`` controls, from the state ``x`` (see the module
    docstring)."""
    from rh5opt.symbolic.dynamics import generalized_gravity
    from rh5opt.symbolic.linalg import spd_solve

    nq, nv = model.nq, model.nv
    x = ca.SX.sym("x", nq + nv)
    g = generalized_gravity(model, x[:nq])
    if not contacts:
        return ca.Function(name, [x], [g[nv - nu:]])
    A = ca.SX.zeros(nv, nv)
    A[nv - nu:, nv - nu:] = ca.SX.eye(nu)
    for c in contacts:  # Python's rows: LOCAL_WORLD_ALIGNED, the first 3 for a point contact
        J = dataclasses.replace(c, reference="local_world_aligned").jacobian(model, x[:nq])
        A = A + ca.mtimes(J.T, J)
    return ca.Function(name, [x], [spd_solve(A, g)[nv - nu:]])


def _guess_key(knot) -> tuple:
    return tuple((c.frame, c.dim) for c in knot.structure.contacts), int(knot.structure.nu)


def export_chain(case, out_dir, *, max_iter: int | None, hard: bool,
                 started: float) -> ExportInfo:
    """Write the program of the chained ``case`` into ``out_dir`` (see the module
    docstring); ``hard``: the constraint terms as hard constraints. Solves the chain once in
    Python first (the later problems are built from its final states)."""
    from rh5opt.compiled.constrained import (
        augmented_lagrangian_problem,
        constrained_knots,
    )
    from rh5opt.knots.compiled import structure_key
    from rh5opt.pipeline import solve_parts

    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ExportError(f"--out {str(out)!r} exists and is not a directory")
    robot = case.robot()
    iterations = case.solver.max_iter if max_iter is None else int(max_iter)
    first = case.build(robot, index=0)
    if "time_steps" in first.info:
        raise ExportError(f"case {case.name!r} has free time steps; the C solver's time steps "
                          "are fixed")
    parts = solve_parts(case, robot, first=first, max_iter=iterations, verbose=False, hard=hard)
    if len(parts) < case.count or not parts[-1].result.converged:
        raise ExportError(f"case {case.name!r}: problem {len(parts)} of {case.count} does not "
                          f"converge in {iterations} iterations here "
                          f"({parts[-1].result.status}); the later problems are built from "
                          "its final state, so the chain cannot be exported")
    penalized = [part.problem for part in parts]
    problems = [augmented_lagrangian_problem(p) if hard else p for p in penalized]
    for i, problem in enumerate(problems):
        rk4 = sorted({t for t, k in enumerate(problem.all_knots) if k.structure.integrator == "rk4"})
        if rk4:
            raise ExportError(f"case {case.name!r} has RK4 knots (problem {i}, knots "
                              f"{rk4[0]}..{rk4[-1]}); the C solver integrates with symplectic "
                              "Euler only")
    out.mkdir(parents=True, exist_ok=True)

    described = [describe(p) for p in problems]
    d0 = described[0]
    nq, nv, nx, ndx = d0.nq, d0.nv, d0.nx, d0.ndx
    # the structures of every problem, compiled once: one per compile-cache key
    keys: dict[str, int] = {}
    structures, n_params, local_to_global = [], [], []
    for d in described:
        mapping = []
        for s, rows in zip(d.structures, d.params, strict=True):
            key = structure_key(s)
            if key not in keys:
                keys[key] = len(structures)
                structures.append(s)
                n_params.append(int(rows.shape[1]))
            mapping.append(keys[key])
        local_to_global.append(mapping)
    files: dict[str, str] = {}
    table, knot_files, manifold = generate_knot_sources(structures, n_params, robot.model, nq,
                                                        nv, files)

    # the quasi-static guess: one function per (contacts, nu), checked against Python
    guesses: dict[tuple, ca.Function] = {}
    guess_of: list[list[int]] = []
    for i, p in enumerate(penalized):
        row = []
        for k in p.knots:
            if k.structure.nu == 0:
                row.append(-1)
                continue
            key = _guess_key(k)
            if key not in guesses:
                guesses[key] = quasi_static_function(robot.model, k.structure.contacts,
                                                     k.structure.nu, f"quasi_static_{len(guesses)}")
            row.append(list(guesses).index(key))
        guess_of.append(row)
        reference = p.quasi_static_controls([p.x0] * (p.T + 1))
        functions = list(guesses.values())
        for t, (g, u) in enumerate(zip(row, reference, strict=True)):
            if g < 0:
                continue
            mine = np.asarray(functions[g](p.x0), float).ravel()
            if np.abs(mine - u).max() > GUESS_RTOL * max(1.0, np.abs(u).max()):
                contacts = ", ".join(c.frame for c in p.knots[t].structure.contacts)
                raise ExportError(f"case {case.name!r}: the quasi-static guess of problem {i} at "
                                  f"knot {t} (contacts {contacts}) is not the minimum-norm "
                                  "solution of a full-rank system; the C guess cannot be had")
    guess_files = []
    for f in guesses.values():
        files[f"{f.name()}.c"] = generate_c(f, f.name())
        guess_files.append(f"{f.name()}.c")

    files["problem.c"] = _chain_problem_c(case, described, local_to_global, table, manifold,
                                          guess_of, list(guesses.values()))
    if hard:
        decl, tables, rows = constraint_sets_c(structures, files, knot_files)
        groups = [[t for group in constrained_knots(p) for t in group] for p in problems]
        files["problem.c"] += _chain_outer_c(case, decl, tables, rows, groups, len(structures))
    files["rh5opt_chain.h"] = _chain_h(case, len(problems), nx, ndx, iterations,
                                       case.solver.init_reg, hard)
    files["main.c"] = _CHAIN_MAIN_C
    files.update(source_files())
    files["Makefile"] = _chain_makefile(knot_files + guess_files,
                                        ["state_integrate.c", "state_difference.c"])
    files["README.txt"] = _CHAIN_README.format(case=case.name, count=len(problems), nx=nx,
                                               structures=len(structures),
                                               hard=" (hard constraints: the C outer loop)"
                                               if hard else "")
    total = 0
    for name, text in files.items():
        write_text_atomic(out / name, text)
        total += len(text.encode())
    return ExportInfo(out, sorted(files), total, len(structures),
                      sum(d.T + 1 for d in described), time.perf_counter() - started)


def _chain_problem_c(case, described, local_to_global, table, manifold, guess_of,
                     guesses) -> str:
    decl, rows = structure_table(table, manifold)
    d0 = described[0]
    nx, ndx = d0.nx, d0.ndx
    parts = []
    for i, (d, mapping) in enumerate(zip(described, local_to_global, strict=True)):
        T = d.T
        structure_of = [mapping[int(s)] for s in d.structure_of]
        params = d.rows_by_knot()
        nus = d.nus
        bounded = list(d.bounded) if case.solver.name != "fddp" else [False] * T
        lb = np.concatenate([np.asarray(d.u_lb[t], float) if bounded[t] else np.zeros(nus[t])
                             for t in range(T)] or [np.zeros(0)])
        ub = np.concatenate([np.asarray(d.u_ub[t], float) if bounded[t] else np.zeros(nus[t])
                             for t in range(T)] or [np.zeros(0)])
        n = max(int(sum(nus)), 1)
        parts.append("\n".join([
            f"/* problem {i}: {T} running knots + terminal */",
            (f"static const int structure_of_{i}[{T + 1}] = "
             f"{{{', '.join(str(s) for s in structure_of)}}};"),
            *(f"static const double params_{i}_{t}[] = {c_array(p)};" for t, p in enumerate(params)),
            (f"static const double *const params_{i}[{T + 1}] = "
             f"{{{', '.join(f'params_{i}_{t}' for t in range(T + 1))}}};"),
            (f"static const unsigned char bounded_{i}[{T}] = "
             f"{{{', '.join(str(int(b)) for b in bounded)}}};"),
            f"static const double u_lb_{i}[{n}] = {c_array(lb)};",
            f"static const double u_ub_{i}[{n}] = {c_array(ub)};",
            f"static const int guess_of_{i}[{T}] = {{{', '.join(map(str, guess_of[i]))}}};",
        ]))
    problem_rows = [
        f"    {{{d.T}, {nx}, {ndx}, {len(rows)}, structures, structure_of_{i}, params_{i},\n"
        f"     {function_init('state_integrate', manifold['state_integrate'])},\n"
        f"     {function_init('state_difference', manifold['state_difference'])},\n"
        f"     x0, bounded_{i}, u_lb_{i}, u_ub_{i},\n"
        "     RH5OPT_MAX_ITER > 1000 ? RH5OPT_MAX_ITER : 1000, 1}"
        for i, d in enumerate(described)]
    guess_decl = [f"int {g.name()}(const double **arg, double **res, long long *iw, double *w, "
                  "int mem);" for g in guesses]
    max_w = max([g.sz_w() for g in guesses] or [1])
    max_iw = max([g.sz_iw() for g in guesses] or [1])
    max_arg = max([g.sz_arg() for g in guesses] or [1])
    max_res = max([g.sz_res() for g in guesses] or [1])
    return f"""/* The {len(described)} problems of case {case.name!r} as data (generated by `rh5opt export-c`). */
#include <math.h>
#include <stddef.h>

#include "rh5opt_chain.h"

{chr(10).join(decl)}
{chr(10).join(guess_decl)}

static const rh5_structure structures[{len(rows)}] = {{
{(',' + chr(10)).join(rows)}
}};

/* problem 0's initial state; problem i > 0 starts from problem i - 1's final state, which
   the caller sets (rh5_solver_set_x0): the rh5_problem of every problem holds this one */
static const double x0[{nx}] = {c_array(d0.x0)};

{chr(10).join(parts)}

static const rh5_problem problems[{len(described)}] = {{
{(',' + chr(10)).join(problem_rows)}
}};

static const rh5_function guesses[{max(len(guesses), 1)}] = {{
    {(',' + chr(10) + '    ').join(function_init(g.name(), g) for g in guesses) or '{0}'}
}};

static const int *const guess_of[{len(described)}] = {{{', '.join(f'guess_of_{i}' for i in range(len(described)))}}};

const rh5_problem *rh5opt_chain_problem(int i)
{{
    return i < 0 || i >= RH5OPT_PROBLEMS ? NULL : problems + i;
}}

const double *rh5opt_x0(void) {{ return x0; }}

void rh5opt_settings(rh5_settings *s)
{{
    rh5_settings_default(s);
    s->th_stop = {c_double(case.solver.th_stop)};
}}

int64_t rh5opt_chain_guess_work_size(void)
{{
    return (int64_t)sizeof(double) * {max_w} + (int64_t)sizeof(long long) * {max_iw};
}}

int rh5opt_chain_guess(int i, const double *x, double *us, void *work)
{{
    if (i < 0 || i >= RH5OPT_PROBLEMS || !x || !us || !work)
        return RH5_SOLVER_EINPUT;
    for (int k = 0; k < {nx}; ++k)
        if (!isfinite(x[k]))
            return RH5_SOLVER_EINPUT;
    const rh5_problem *p = problems + i;
    double *w = (double *)work;
    long long *iw = (long long *)(w + {max_w});
    const double *arg[{max_arg}] = {{x}};
    double *res[{max_res}] = {{NULL}};
    int offset = 0;
    for (int t = 0; t < p->T; ++t) {{
        const int nu = p->structures[p->structure_of[t]].nu;
        if (nu == 0)
            continue;
        const rh5_function *g = guesses + guess_of[i][t];
        res[0] = us + offset;
        if (g->fn(arg, res, iw, w, 0) != 0)
            return RH5_SOLVER_FUNCTION;
        offset += nu;
    }}
    return 0;
}}
"""


def _chain_outer_c(case, decl, tables, rows, groups, n_structures) -> str:
    knot_arrays = "\n".join(
        f"static const int constrained_knots_{i}[{max(len(g), 1)}] = "
        f"{{{', '.join(map(str, g)) or '0'}}};" for i, g in enumerate(groups))
    settings = outer_settings_c(case)
    outer_rows = [f"    {{constraint_sets, {len(g)}, constrained_knots_{i},\n"
                  f"     RH5OPT_MAX_ITER > 1000 ? RH5OPT_MAX_ITER : 1000,\n     {settings}}}"
                  for i, g in enumerate(groups)]
    return f"""
/* ---- hard constraints: the C outer loop (rh5_outer_solve) of each problem */
{chr(10).join(decl)}

{chr(10).join(tables)}

static const rh5_constraints constraint_sets[{n_structures}] = {{
{(',' + chr(10)).join(rows)}
}};

{knot_arrays}

static const rh5_outer_problem outers[{len(groups)}] = {{
{(',' + chr(10)).join(outer_rows)}
}};

const rh5_outer_problem *rh5opt_chain_outer(int i)
{{
    return i < 0 || i >= RH5OPT_PROBLEMS ? NULL : outers + i;
}}
"""


def _chain_h(case, count, nx, ndx, max_iter, init_reg, hard) -> str:
    outer = ("/* The outer loop's problem of problem i (hard constraints). */\n"
             "const rh5_outer_problem *rh5opt_chain_outer(int i);\n" + OUTER_STATUS_NAME_C
             if hard else "")
    return f"""/* rh5opt_chain.h: the C solver of the chained case {case.name!r}, {count} problems
 * solved in sequence (generated by `rh5opt export-c`; main.c is the sequence).
 *
 * Per problem i (no allocation inside; the memory is the caller's):
 *     const rh5_problem *p = rh5opt_chain_problem(i);
 *     rh5_settings st;  rh5opt_settings(&st);
 *     rh5_solver_init(mem, rh5_solver_workspace_size(p), p, &st, &s);
 *     i > 0: rh5_solver_set_x0(s, final state of problem i - 1);
 *     rh5opt_chain_guess(i, x0, us, work);   (the quasi-static controls at x0, as Python's)
 *     rh5_solver_warm_start(s, NULL, us, 0); rh5_solver_solve(s, RH5OPT_MAX_ITER, RH5OPT_INIT_REG)
 *     (hard: rh5_outer_init over rh5opt_chain_outer(i), rh5_outer_solve(o, NULL, us, 0, ...))
 */
#ifndef RH5OPT_CHAIN_H
#define RH5OPT_CHAIN_H

#include "rh5_runtime.h"

#define RH5OPT_CASE "{case.name}"
#define RH5OPT_PROBLEMS {count}
#define RH5OPT_NX {nx}
#define RH5OPT_NDX {ndx}
#define RH5OPT_MAX_ITER {max_iter}
#define RH5OPT_INIT_REG {c_double(init_reg)}
#define RH5OPT_HARD {int(hard)} /* 1: the constraint terms are hard (the outer loop) */

const rh5_problem *rh5opt_chain_problem(int i); /* NULL outside 0..RH5OPT_PROBLEMS-1 */
const double *rh5opt_x0(void);                  /* problem 0's initial state */
void rh5opt_settings(rh5_settings *settings);
/* Bytes of the work buffer of rh5opt_chain_guess (8-byte aligned). */
int64_t rh5opt_chain_guess_work_size(void);
/* Problem i's initial guess of the controls from its initial state x: the quasi-static
   controls at x of every running knot, packed (sum nu). 0, or RH5_SOLVER_EINPUT. */
int rh5opt_chain_guess(int i, const double *x, double *us, void *work);
{outer}
{SOLVER_STATUS_NAME_C}#endif
"""


def _chain_makefile(knot_files: list[str], manifold_files: list[str]) -> str:
    return makefile_text(
        knot_files, manifold_files, title="The C solver of a chained rh5opt case",
        header="rh5opt_chain.h", threads_check=False, outputs=("solution.csv", "guess.csv"),
        usage=("make                 the program ./solve (the problems in sequence)",
               "make asan            ./solve_asan, with AddressSanitizer and UndefinedBehaviorSanitizer"))


_CHAIN_MAIN_C = r"""/* Solve the exported chained case: its problems in sequence, each from the previous
 * one's final state and the quasi-static guess there. One line per problem
 *     problem=I iterations=N cost=C solve_time_s=T status=S [outer=K max_violation=V]
 * then the chain's: iterations and costs summed, the first unconverged problem's status (else
 * converged), problems=P solved. Writes solution.csv (problem,knot,kind,x...,u...,forces...)
 * and guess.csv (problem,us...). Usage: ./solve [max_iter]. Exit status 0 iff all converged. */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "rh5opt_chain.h"

static double seconds(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static void write_rows(FILE *f, int problem, const rh5_problem *p, const rh5_solver *s)
{
    const double *xs = rh5_solver_xs(s), *us = rh5_solver_us(s);
    int offset = 0;
    for (int t = 0; t <= p->T; ++t) {
        const rh5_structure *S = p->structures + p->structure_of[t];
        fprintf(f, "%d,%d,%d", problem, t, S->kind);
        for (int i = 0; i < p->nx; ++i)
            fprintf(f, ",%.17g", xs[(size_t)t * p->nx + i]);
        const int nu = t < p->T ? S->nu : 0;
        for (int i = 0; i < nu; ++i)
            fprintf(f, ",%.17g", us[offset + i]);
        offset += nu;
        const double *forces = rh5_solver_forces(s, t);
        for (int i = 0; i < S->nc; ++i)
            fprintf(f, ",%.17g", forces[i]);
        fprintf(f, "\n");
    }
}

static int nu_total(const rh5_problem *p)
{
    int n = 0;
    for (int t = 0; t < p->T; ++t)
        n += p->structures[p->structure_of[t]].nu;
    return n;
}

int main(int argc, char **argv)
{
    const int max_iter = argc > 1 ? atoi(argv[1]) : RH5OPT_MAX_ITER;
    int64_t bytes = 0, outer_bytes = 0;
    int nu_max = 1;
    for (int i = 0; i < RH5OPT_PROBLEMS; ++i) {
        const rh5_problem *p = rh5opt_chain_problem(i);
        const int64_t b = rh5_solver_workspace_size(p);
        bytes = b > bytes ? b : bytes;
#if RH5OPT_HARD
        const int64_t ob = rh5_outer_workspace_size(p, rh5opt_chain_outer(i));
        outer_bytes = ob > outer_bytes ? ob : outer_bytes;
#endif
        nu_max = nu_total(p) > nu_max ? nu_total(p) : nu_max;
    }
    void *mem = bytes > 0 ? malloc((size_t)bytes) : NULL;
    void *outer_mem = outer_bytes > 0 ? malloc((size_t)outer_bytes) : NULL;
    void *guess_work = malloc((size_t)rh5opt_chain_guess_work_size());
    double *us = malloc(sizeof(double) * (size_t)nu_max);
    double x0[RH5OPT_NX];
    FILE *solution = fopen("solution.csv", "w"), *guess = fopen("guess.csv", "w");
    if (!mem || (RH5OPT_HARD && !outer_mem) || !guess_work || !us) {
        fprintf(stderr, "solve: out of memory\n");
        return 2;
    }
    if (!solution || !guess)
        fprintf(stderr, "solve: could not write solution.csv / guess.csv\n");
    if (solution) {
        fprintf(solution, "problem,knot,kind");
        for (int i = 0; i < RH5OPT_NX; ++i)
            fprintf(solution, ",x%d", i);
        fprintf(solution, ",u...,forces...\n");
    }
    memcpy(x0, rh5opt_x0(), sizeof x0);
    rh5_settings settings;
    rh5opt_settings(&settings);
    printf("case %s: %d problems in sequence%s\n", RH5OPT_CASE, RH5OPT_PROBLEMS,
           RH5OPT_HARD ? " (hard constraints)" : "");
    int iterations = 0, solved = 0, outer_total = 0, all_converged = 1;
    double cost = 0.0, elapsed = 0.0, max_violation = 0.0;
    const char *status_name = "converged";
    for (int i = 0; i < RH5OPT_PROBLEMS; ++i) {
        const rh5_problem *p = rh5opt_chain_problem(i);
        rh5_solver *s = NULL;
        int init = rh5_solver_init(mem, bytes, p, &settings, &s);
        if (init == 0)
            init = rh5_solver_set_x0(s, x0);
        if (init == 0)
            init = rh5opt_chain_guess(i, x0, us, guess_work);
        if (init != 0) {
            fprintf(stderr, "solve: problem %d: initialization failed: %s\n", i,
                    rh5opt_status_name(init));
            return 2;
        }
        if (guess) {
            fprintf(guess, "%d", i);
            for (int k = 0, n = nu_total(p); k < n; ++k)
                fprintf(guess, ",%.17g", us[k]);
            fprintf(guess, "\n");
        }
        int converged;
        const double start = seconds();
#if RH5OPT_HARD
        rh5_outer *o = NULL;
        init = rh5_outer_init(outer_mem, outer_bytes, p, rh5opt_chain_outer(i), s, &o);
        if (init != 0) {
            fprintf(stderr, "solve: problem %d: outer initialization failed: %s\n", i,
                    rh5opt_status_name(init));
            return 2;
        }
        const int status = rh5_outer_solve(o, NULL, us, 0, max_iter, RH5OPT_INIT_REG);
        const double t = seconds() - start;
        rh5_outer_result r;
        rh5_outer_result_get(o, &r);
        converged = status == RH5_OUTER_CONVERGED;
        printf("problem=%d iterations=%d cost=%.17g solve_time_s=%.6f status=%s outer=%d "
               "max_violation=%.17g\n", i, r.iterations, r.cost, t,
               rh5opt_outer_status_name(status), r.outer_iterations, r.max_violation);
        outer_total += r.outer_iterations;
        max_violation = r.max_violation > max_violation ? r.max_violation : max_violation;
        if (!converged)
            status_name = rh5opt_outer_status_name(status);
#else
        rh5_solver_warm_start(s, NULL, us, 0);
        const int status = rh5_solver_solve(s, max_iter, RH5OPT_INIT_REG);
        const double t = seconds() - start;
        rh5_result r;
        rh5_solver_result(s, &r);
        converged = status == RH5_SOLVER_CONVERGED;
        printf("problem=%d iterations=%d cost=%.17g solve_time_s=%.6f status=%s\n", i,
               r.iterations, r.cost, t, rh5opt_status_name(status));
        if (!converged)
            status_name = rh5opt_status_name(status);
#endif
        iterations += r.iterations;
        cost += r.cost;
        elapsed += t;
        ++solved;
        if (solution)
            write_rows(solution, i, p, s);
        /* the next problem starts where this one ends */
        memcpy(x0, rh5_solver_xs(s) + (size_t)p->T * p->nx, sizeof x0);
        if (!converged) {
            all_converged = 0;
            break;
        }
    }
    if ((solution && fclose(solution) != 0) || (guess && fclose(guess) != 0))
        fprintf(stderr, "solve: could not write solution.csv / guess.csv\n");
    printf("iterations=%d cost=%.17g solve_time_s=%.6f status=%s problems=%d", iterations, cost,
           elapsed, status_name, solved);
    if (RH5OPT_HARD)
        printf(" outer=%d max_violation=%.17g", outer_total, max_violation);
    printf("\n");
    free(mem);
    free(outer_mem);
    free(guess_work);
    free(us);
    return all_converged ? 0 : 1;
}
"""

_CHAIN_README = """The C solver of rh5opt's chained case {case} (generated by `rh5opt export-c`):
{count} problems in sequence{hard}, nx = {nx}, {structures} knot structures.

    make && ./solve          solve the problems in sequence: one line per problem
                             (problem=I iterations=N cost=C ...), then the chain's
                             iterations=N cost=C solve_time_s=T status=S problems=P;
                             solution.csv (problem,knot,kind,...), guess.csv
    make asan && ./solve_asan
API: rh5opt_chain.h (and rh5_runtime.h). Needs only a C99 compiler with GNU vector
extensions (gcc, clang), libc and libm.
"""
