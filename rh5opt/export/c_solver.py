"""``rh5opt export-c CASE --out DIR``: a self-contained C99 solver of one case.

The directory holds everything needed to solve the case without Python, CasADi or BLAS:

- ``s<i>_<kind>_calc.c``, ``s<i>_<kind>_diff.c``: the CasADi-generated value and
  derivative-block functions of every knot structure ``i`` (the code rh5opt compiles into
  its cache, with the function renamed so that structures of one kind do not clash);
  ``state_integrate.c``, ``state_difference.c``: the state manifold;
- ``rh5_runtime.h``, ``assembly.c``, ``backward.c``, ``rollout.c``, ``solver.c``,
  ``outer.c``: the native runtime (rh5opt/runtime/csrc), the whole box-FDDP solve and the
  hard-constraint outer loop included;
- ``problem.c``: the problem as data (x0, knot parameters, bounds, time steps, the
  solver settings, the case's initial guess) and ``rh5opt_solver.h``, the API;
- ``main.c`` (the program ``solve``: solves the case, prints the iterations, writes
  ``solution.csv``, last line ``iterations=N cost=C solve_time_s=T status=S``),
  ``threads_check.c`` (two instances in two threads vs each alone) and a ``Makefile``
  (``make``, ``make asan``, ``make threads_check``; plain ``cc``, libc and libm only).

Compiler flags follow the Python package's, so that the exported solve takes the same
iterates: the knot functions ``-O1 -march=native`` (rh5opt.knots.compiled.KNOT_FLAGS), the
manifold ``-O2``, the runtime ``-std=gnu99 -O3 -march=native`` (``make OPT=-O3
KNOT_OPT=-O1`` for a build that runs on other CPUs of the architecture).

Hard constraints (``[solver] hard = true``, every shipped case, or ``--hard-constraints``):
the program solves what ``rh5opt solve`` solves, the augmented problem's knots and their
constraint functions (``s<i>_<kind>_constraints.c``) by the runtime's outer loop
(``outer.c``, ``rh5_outer_solve``, the settings ``rh5opt solve`` uses), and ``main.c``
prints the outer iterations and a last line that adds ``outer=K max_violation=V``;
``--no-hard-constraints`` exports the penalized problem.

A chained case (``[sequence] count > 1``) is exported by :mod:`rh5opt.export.c_chain`: one
program that solves its problems in sequence as ``rh5opt solve`` does.

Refused, with a message naming the feature: RK4 knots, solvers other than box-FDDP/FDDP.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from rh5opt.compiled.description import describe
from rh5opt.util.atomic import write_text_atomic
from rh5opt.runtime.library import source_files
from rh5opt.export.c_sources import (
    OUTER_STATUS_NAME_C,
    SOLVER_STATUS_NAME_C,
    ExportError,
    ExportInfo,
    c_array,
    c_double,
    constraint_sets_c,
    function_init,
    generate_knot_sources,
    makefile_text,
    outer_settings_c,
    structure_table,
)


def _refuse_unsupported(case, hard_constraints: bool | None) -> None:
    if case.solver.name not in ("box-fddp", "fddp"):
        raise ExportError(f"case {case.name!r} uses the solver {case.solver.name!r}; the C "
                          "solver is box-FDDP / FDDP")


def export_c(case_name, out_dir: str | os.PathLike, *, max_iter: int | None = None,
             hard_constraints: bool | None = None) -> ExportInfo:
    """Write the C solver of ``case_name`` (a shipped case, a path or a
    :class:`~rh5opt.case.schema.Case`, e.g. edited by ``--set``) into ``out_dir``.

    ``hard_constraints`` (default: the case's ``[solver] hard``, true for every shipped
    case): the program solves what ``rh5opt solve`` solves, the constraint terms as hard
    constraints by the C outer loop (``rh5_outer_solve``: the augmented-Lagrangian loop's
    default schedule, over the augmented problem's knots and their compiled constraint
    functions ``s<i>_<kind>_constraints.c``); False: the penalized problem (the barrier
    terms as costs, as ``rh5opt bench`` solves)."""
    from rh5opt.case.schema import Case, load_case

    t0 = time.perf_counter()
    case = case_name if isinstance(case_name, Case) else load_case(case_name)
    _refuse_unsupported(case, hard_constraints)
    hard = bool(case.solver.hard if hard_constraints is None else hard_constraints)
    if case.count != 1:
        from rh5opt.export.c_chain import export_chain

        return export_chain(case, out_dir, max_iter=max_iter, hard=hard, started=t0)
    problem = case.build()
    penalized = problem
    if hard:
        from rh5opt.compiled.constrained import augmented_lagrangian_problem

        problem = augmented_lagrangian_problem(problem)
    knots = problem.all_knots
    rk4 = sorted({i for i, k in enumerate(knots) if k.structure.integrator == "rk4"})
    if rk4:
        raise ExportError(f"case {case.name!r} has RK4 knots (integrator = \"rk4\", knots "
                          f"{rk4[0]}..{rk4[-1]}); the C solver integrates with symplectic Euler "
                          "only")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise ExportError(f"--out {str(out)!r} exists and is not a directory")
    out.mkdir(parents=True, exist_ok=True)

    # the problem as data: what the compiled problem and its C binding read too
    d = describe(problem)
    nq, nv = d.nq, d.nv
    nx, ndx, T = d.nx, d.ndx, d.T
    files: dict[str, str] = {}
    structures, knot_files, manifold = generate_knot_sources(
        d.structures, [int(rows.shape[1]) for rows in d.params], problem.robot.model, nq, nv, files)
    structure_of = [int(i) for i in d.structure_of]

    params = d.rows_by_knot()
    nus, u_lb, u_ub = d.nus, d.u_lb, d.u_ub
    bounded = list(d.bounded)
    if case.solver.name == "fddp":
        bounded = [False] * T
    lb = np.concatenate([np.asarray(u_lb[t], float) if bounded[t] else np.zeros(nus[t])
                         for t in range(T)] or [np.zeros(0)])
    ub = np.concatenate([np.asarray(u_ub[t], float) if bounded[t] else np.zeros(nus[t])
                         for t in range(T)] or [np.zeros(0)])
    xs_guess = [problem.x0.copy() for _ in range(T + 1)]
    us_guess = np.concatenate([np.ravel(u) for u in penalized.quasi_static_controls(xs_guess)]
                              or [np.zeros(0)])
    settings = {"th_stop": case.solver.th_stop}
    iterations = case.solver.max_iter if max_iter is None else int(max_iter)

    files["problem.c"] = _problem_c(case, T, nx, ndx, structures, structure_of, params,
                                    problem.x0, bounded, lb, ub, us_guess, manifold, settings)
    if hard:
        files["problem.c"] += _outer_c(case, problem, d.structures, files, knot_files)
    files["rh5opt_solver.h"] = _solver_h(case, T, nx, ndx, int(sum(nus)), iterations,
                                         case.solver.init_reg, hard)
    files["main.c"] = _MAIN_HARD_C if hard else _MAIN_C
    files["threads_check.c"] = _THREADS_C
    runtime = source_files()
    files.update(runtime)
    files["Makefile"] = _makefile(knot_files, ["state_integrate.c", "state_difference.c"])
    files["README.txt"] = _README.format(case=case.name, T=T, nx=nx, structures=len(structures)) + (
        _README_HARD if hard else "")
    total = 0
    for name, text in files.items():
        write_text_atomic(out / name, text)
        total += len(text.encode())
    return ExportInfo(out, sorted(files), total, len(structures), T + 1,
                      time.perf_counter() - t0)


def _problem_c(case, T, nx, ndx, structures, structure_of, params, x0, bounded, lb, ub,
               us_guess, manifold, settings) -> str:
    decl, rows = structure_table(structures, manifold)
    param_arrays = "\n".join(
        f"static const double params_{t}[] = {c_array(p)};" for t, p in enumerate(params))
    param_table = ", ".join(f"params_{t}" for t in range(T + 1))
    nu_total = int(us_guess.size)
    return f"""/* The problem of case {case.name!r} as data (generated by `rh5opt export-c`). */
#include <math.h>
#include <stddef.h>

#include "rh5opt_solver.h"

{chr(10).join(decl)}

static const rh5_structure structures[{len(structures)}] = {{
{(',' + chr(10)).join(rows)}
}};

static const int structure_of[{T + 1}] = {{{', '.join(str(s) for s in structure_of)}}};

{param_arrays}

static const double *const params[{T + 1}] = {{{param_table}}};

static const double x0[{nx}] = {c_array(x0)};

static const unsigned char bounded[{T}] = {{{', '.join(str(int(b)) for b in bounded)}}};

static const double u_lb[{max(nu_total, 1)}] = {c_array(lb)};

static const double u_ub[{max(nu_total, 1)}] = {c_array(ub)};

static const double guess_us[{max(nu_total, 1)}] = {c_array(us_guess)};

static const rh5_problem the_problem = {{
    {T}, {nx}, {ndx}, {len(structures)}, structures, structure_of, params,
    {function_init("state_integrate", manifold["state_integrate"])},
    {function_init("state_difference", manifold["state_difference"])},
    x0, bounded, u_lb, u_ub, RH5OPT_MAX_ITER > 1000 ? RH5OPT_MAX_ITER : 1000,
    1 /* threads: this Makefile builds the runtime without RH5_THREADS */
}};

const rh5_problem *rh5opt_problem(void) {{ return &the_problem; }}

const double *rh5opt_x0(void) {{ return x0; }}

const double *rh5opt_guess_us(void) {{ return guess_us; }}

int rh5opt_knot_params_size(int knot)
{{
    return knot < 0 || knot > {T} ? -1 : structures[structure_of[knot]].n_params;
}}

void rh5opt_settings(rh5_settings *s)
{{
    rh5_settings_default(s);
    s->th_stop = {c_double(settings['th_stop'])};
}}

int64_t rh5opt_workspace_size(void) {{ return rh5_solver_workspace_size(&the_problem); }}

int rh5opt_init(void *mem, int64_t bytes, rh5_solver **solver)
{{
    rh5_settings s;
    rh5opt_settings(&s);
    return rh5_solver_init(mem, bytes, &the_problem, &s, solver);
}}
"""


def _outer_c(case, problem, structures, files: dict[str, str], knot_files: list[str]) -> str:
    """The C outer loop's problem (constraint functions, their terms' parameter slots, the
    constrained knots in block order, the settings ``rh5opt solve`` uses) and its API;
    writes the constraint functions' sources into ``files`` (listed in ``knot_files``:
    compiled as the knot functions, as rh5opt compiles them)."""
    from rh5opt.compiled.constrained import constrained_knots

    index = {id(st): i for i, st in enumerate(structures)}
    decl, tables, rows = constraint_sets_c(structures, files, knot_files)
    knots = [i for group in constrained_knots(problem) for i in group]
    assert all(id(problem.all_knots[i].structure) in index for i in knots)
    settings = outer_settings_c(case)
    return f"""
/* ---- hard constraints: the C outer loop (rh5_outer_solve) */
{chr(10).join(decl)}

{chr(10).join(tables)}

static const rh5_constraints constraint_sets[{len(structures)}] = {{
{(',' + chr(10)).join(rows)}
}};

static const int constrained_knots[{max(len(knots), 1)}] = {{{', '.join(map(str, knots)) or '0'}}};

static const rh5_outer_problem the_outer = {{
    constraint_sets, {len(knots)}, constrained_knots,
    RH5OPT_MAX_ITER > 1000 ? RH5OPT_MAX_ITER : 1000,
    {settings}
}};

int64_t rh5opt_outer_workspace_size(void)
{{
    return rh5_outer_workspace_size(&the_problem, &the_outer);
}}

int rh5opt_outer_init(void *mem, int64_t bytes, rh5_solver *solver, rh5_outer **outer)
{{
    return rh5_outer_init(mem, bytes, &the_problem, &the_outer, solver, outer);
}}
"""


def _solver_h(case, T, nx, ndx, nu_total, max_iter, init_reg, hard: bool = False) -> str:
    return f"""/* rh5opt_solver.h: the C solver of case {case.name!r} (generated by `rh5opt export-c`).
 *
 * Usage (no allocation inside; the memory is the caller's, two instances are independent):
 *     int64_t n = rh5opt_workspace_size();
 *     void *mem = malloc(n);           (8-byte aligned)
 *     rh5_solver *s;  rh5opt_init(mem, n, &s);
 *     rh5opt_set_x0(s, x0);            (optional; non-finite values: RH5_SOLVER_EINPUT)
 *     rh5opt_set_references(s, k, p);  (optional: knot k's parameter vector)
 *     rh5opt_warm_start(s, xs, us, 0); (NULL, NULL: x0 everywhere, zero controls)
 *     int status = rh5opt_solve(s, RH5OPT_MAX_ITER);
 *     rh5opt_xs(s), rh5opt_us(s), rh5opt_forces(s, k), rh5opt_result(s, &result)
 * Status codes and the rh5_* types: rh5_runtime.h.
 */
#ifndef RH5OPT_SOLVER_H
#define RH5OPT_SOLVER_H

#include "rh5_runtime.h"

#define RH5OPT_CASE "{case.name}"
#define RH5OPT_T {T}
#define RH5OPT_NX {nx}
#define RH5OPT_NDX {ndx}
#define RH5OPT_NU_TOTAL {nu_total}
#define RH5OPT_MAX_ITER {max_iter}
#define RH5OPT_INIT_REG {c_double(init_reg)}
#define RH5OPT_HARD {int(hard)} /* 1: the constraint terms are hard (the outer loop below) */

const rh5_problem *rh5opt_problem(void);
void rh5opt_settings(rh5_settings *settings);
const double *rh5opt_x0(void);
const double *rh5opt_guess_us(void); /* the case's initial guess (quasi-static controls) */
int rh5opt_knot_params_size(int knot);
int64_t rh5opt_workspace_size(void);
int rh5opt_init(void *mem, int64_t bytes, rh5_solver **solver);

static inline int rh5opt_set_x0(rh5_solver *s, const double *x0)
{{ return rh5_solver_set_x0(s, x0); }}
static inline int rh5opt_set_references(rh5_solver *s, int knot, const double *p)
{{ return rh5_solver_set_params(s, knot, p); }}
static inline int rh5opt_warm_start(rh5_solver *s, const double *xs, const double *us,
                                    int is_feasible)
{{ return rh5_solver_warm_start(s, xs, us, is_feasible); }}
static inline int rh5opt_solve(rh5_solver *s, int max_iter)
{{ return rh5_solver_solve(s, max_iter, RH5OPT_INIT_REG); }}
static inline const double *rh5opt_xs(const rh5_solver *s) {{ return rh5_solver_xs(s); }}
static inline const double *rh5opt_us(const rh5_solver *s) {{ return rh5_solver_us(s); }}
static inline const double *rh5opt_forces(const rh5_solver *s, int knot)
{{ return rh5_solver_forces(s, knot); }}
static inline void rh5opt_result(const rh5_solver *s, rh5_result *r) {{ rh5_solver_result(s, r); }}
/* The last backward pass's feedback gains K [sum nu, ndx] and feed-forward k [sum nu],
   packed per knot (see rh5_runtime.h), for a controller applying u - K (x ⊖ x_t). */
static inline const double *rh5opt_K(const rh5_solver *s) {{ return rh5_solver_K(s); }}
static inline const double *rh5opt_k(const rh5_solver *s) {{ return rh5_solver_k(s); }}

{_HARD_API if hard else ""}
{SOLVER_STATUS_NAME_C}#endif
"""


_HARD_API = """/* Hard constraints (RH5OPT_HARD): the outer loop over a solver made by rh5opt_init.
 *     int64_t m = rh5opt_outer_workspace_size();
 *     rh5_outer *o;  rh5opt_outer_init(malloc(m), m, s, &o);
 *     int status = rh5opt_hard_solve(o, NULL, rh5opt_guess_us(), RH5OPT_MAX_ITER);
 *     rh5_outer_result_get(o, &r), rh5_outer_log(o); the trajectory: rh5opt_xs(s), ... */
int64_t rh5opt_outer_workspace_size(void);
int rh5opt_outer_init(void *mem, int64_t bytes, rh5_solver *solver, rh5_outer **outer);
static inline int rh5opt_hard_solve(rh5_outer *o, const double *xs, const double *us,
                                    int max_iter)
{ return rh5_outer_solve(o, xs, us, 0, max_iter, RH5OPT_INIT_REG); }
""" + OUTER_STATUS_NAME_C


def _makefile(knot_files: list[str], manifold_files: list[str]) -> str:
    return makefile_text(
        knot_files, manifold_files, title="The C solver of one rh5opt case",
        header="rh5opt_solver.h", threads_check=True, outputs=("solution.csv",),
        usage=("make                 the program ./solve",
               "make asan            ./solve_asan, with AddressSanitizer and UndefinedBehaviorSanitizer",
               "make threads_check   ./threads_check: two instances in two threads vs each alone"))


_MAIN_C = r"""/* Solve the exported case once: the iterations, solution.csv and a last line
 *     iterations=N cost=C solve_time_s=T status=S
 * Usage: ./solve [max_iter]   (default: the case's). Exit status 0 iff converged. */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "rh5opt_solver.h"

static double seconds(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

static int write_solution(const rh5_solver *s, const char *path)
{
    const rh5_problem *p = rh5opt_problem();
    FILE *f = fopen(path, "w");
    if (!f)
        return -1;
    const double *xs = rh5opt_xs(s), *us = rh5opt_us(s);
    fprintf(f, "knot,kind");
    for (int i = 0; i < p->nx; ++i)
        fprintf(f, ",x%d", i);
    fprintf(f, ",u...,forces...\n");
    int offset = 0;
    for (int t = 0; t <= p->T; ++t) {
        const rh5_structure *S = p->structures + p->structure_of[t];
        fprintf(f, "%d,%d", t, S->kind);
        for (int i = 0; i < p->nx; ++i)
            fprintf(f, ",%.17g", xs[(size_t)t * p->nx + i]);
        const int nu = t < p->T ? S->nu : 0;
        for (int i = 0; i < nu; ++i)
            fprintf(f, ",%.17g", us[offset + i]);
        offset += nu;
        const double *forces = rh5opt_forces(s, t);
        for (int i = 0; i < S->nc; ++i)
            fprintf(f, ",%.17g", forces[i]);
        fprintf(f, "\n");
    }
    return fclose(f);
}

int main(int argc, char **argv)
{
    const int max_iter = argc > 1 ? atoi(argv[1]) : RH5OPT_MAX_ITER;
    const int64_t bytes = rh5opt_workspace_size();
    void *mem = bytes > 0 ? malloc((size_t)bytes) : NULL;
    rh5_solver *s = NULL;
    const int init = mem ? rh5opt_init(mem, bytes, &s) : RH5_SOLVER_EWORKSPACE;
    if (init != 0) {
        fprintf(stderr, "solve: rh5opt_init failed: %s\n", rh5opt_status_name(init));
        free(mem);
        return 2;
    }
    rh5opt_warm_start(s, NULL, rh5opt_guess_us(), 0);
    const double start = seconds();
    const int status = rh5opt_solve(s, max_iter);
    const double elapsed = seconds() - start;
    rh5_result r;
    rh5opt_result(s, &r);
    const rh5_iteration *log = rh5_solver_log(s);
    printf("case %s: %d knots, workspace %lld bytes\n", RH5OPT_CASE, RH5OPT_T + 1,
           (long long)bytes);
    printf("iter  cost                    stop        step    preg\n");
    for (int i = 0; i < r.iterations; ++i)
        printf("%4d  %.17g  %.3e  %.4f  %.1e\n", i, log[i].cost, log[i].stop,
               log[i].steplength, log[i].preg);
    if (write_solution(s, "solution.csv") != 0)
        fprintf(stderr, "solve: could not write solution.csv\n");
    printf("iterations=%d cost=%.17g solve_time_s=%.6f status=%s\n", r.iterations, r.cost,
           elapsed, rh5opt_status_name(status));
    free(mem);
    return status == RH5_SOLVER_CONVERGED ? 0 : 1;
}
"""

_MAIN_HARD_C = r"""/* Solve the exported case once with hard constraints (the C outer loop): the outer
 * iterations, solution.csv and a last line
 *     iterations=N cost=C solve_time_s=T status=S outer=K max_violation=V
 * (N: inner iterations in all). Usage: ./solve [max_iter]. Exit status 0 iff converged. */
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "rh5opt_solver.h"

static double seconds(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
}

""" + _MAIN_C[_MAIN_C.index("static int write_solution"):_MAIN_C.index("int main(")] + r"""static const char *update_name(int u)
{
    return u == RH5_UPDATE_MULTIPLIERS ? "multipliers" : u == RH5_UPDATE_PENALTIES ? "penalties"
         : u == RH5_UPDATE_POLISH ? "polish" : "none";
}

int main(int argc, char **argv)
{
    const int max_iter = argc > 1 ? atoi(argv[1]) : RH5OPT_MAX_ITER;
    const int64_t bytes = rh5opt_workspace_size(), outer_bytes = rh5opt_outer_workspace_size();
    void *mem = bytes > 0 ? malloc((size_t)bytes) : NULL;
    void *outer_mem = outer_bytes > 0 ? malloc((size_t)outer_bytes) : NULL;
    rh5_solver *s = NULL;
    rh5_outer *o = NULL;
    int init = mem ? rh5opt_init(mem, bytes, &s) : RH5_SOLVER_EWORKSPACE;
    if (init == 0)
        init = outer_mem ? rh5opt_outer_init(outer_mem, outer_bytes, s, &o) : RH5_SOLVER_EWORKSPACE;
    if (init != 0) {
        fprintf(stderr, "solve: initialization failed: %s\n", rh5opt_status_name(init));
        free(mem);
        free(outer_mem);
        return 2;
    }
    const double start = seconds();
    const int status = rh5opt_hard_solve(o, NULL, rh5opt_guess_us(), max_iter);
    const double elapsed = seconds() - start;
    rh5_outer_result r;
    rh5_outer_result_get(o, &r);
    const rh5_outer_iteration *log = rh5_outer_log(o);
    printf("case %s (hard constraints): %d knots, workspace %lld + %lld bytes\n", RH5OPT_CASE,
           RH5OPT_T + 1, (long long)bytes, (long long)outer_bytes);
    printf("outer  inner  tolerance  stop       cost                    max violation  rho max  update\n");
    for (int i = 0; i < r.outer_iterations; ++i)
        printf("%5d  %5d  %.0e      %.3e  %.17g  %.3e      %.0e    %s\n", i,
               log[i].inner_iterations, log[i].inner_tolerance, log[i].stop, log[i].cost,
               log[i].max_violation, log[i].rho_max, update_name(log[i].update));
    if (write_solution(s, "solution.csv") != 0)
        fprintf(stderr, "solve: could not write solution.csv\n");
    printf("iterations=%d cost=%.17g solve_time_s=%.6f status=%s outer=%d max_violation=%.17g\n",
           r.iterations, r.cost, elapsed, rh5opt_outer_status_name(status), r.outer_iterations,
           r.max_violation);
    free(mem);
    free(outer_mem);
    return status == RH5_OUTER_CONVERGED ? 0 : 1;
}
"""

_THREADS_C = r"""/* Two solver instances with different x0 (base height +1 cm) solved at once in two
 * threads must give exactly what each gives alone. Prints "threads: OK" (exit 0) or
 * what differs (exit 1). */
#include <math.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "rh5opt_solver.h"

typedef struct {
    rh5_solver *s;
    double x0[RH5OPT_NX];
    int max_iter, status;
} job;

static rh5_solver *make(void)
{
    const int64_t n = rh5opt_workspace_size();
    void *mem = malloc((size_t)n);
    rh5_solver *s = NULL;
    if (!mem || rh5opt_init(mem, n, &s) != 0)
        exit(2);
    return s;
}

static void *run(void *arg)
{
    job *j = (job *)arg;
    rh5opt_set_x0(j->s, j->x0);
    rh5opt_warm_start(j->s, NULL, rh5opt_guess_us(), 0);
    j->status = rh5opt_solve(j->s, j->max_iter);
    return NULL;
}

static int same(const rh5_solver *a, const rh5_solver *b)
{
    rh5_result ra, rb;
    rh5opt_result(a, &ra);
    rh5opt_result(b, &rb);
    return ra.iterations == rb.iterations && ra.status == rb.status && ra.cost == rb.cost &&
           memcmp(rh5opt_xs(a), rh5opt_xs(b), sizeof(double) * (RH5OPT_T + 1) * RH5OPT_NX) == 0 &&
           memcmp(rh5opt_us(a), rh5opt_us(b), sizeof(double) * RH5OPT_NU_TOTAL) == 0;
}

int main(int argc, char **argv)
{
    const int max_iter = argc > 1 ? atoi(argv[1]) : RH5OPT_MAX_ITER;
    job alone[2], together[2];
    for (int i = 0; i < 2; ++i) {
        memcpy(alone[i].x0, rh5opt_x0(), sizeof alone[i].x0);
        alone[i].x0[2] += 0.01 * i;
        alone[i].max_iter = max_iter;
        alone[i].s = make();
        run(&alone[i]);
        together[i] = alone[i];
        together[i].s = make();
    }
    pthread_t threads[2];
    for (int i = 0; i < 2; ++i)
        pthread_create(&threads[i], NULL, run, &together[i]);
    for (int i = 0; i < 2; ++i)
        pthread_join(threads[i], NULL);
    rh5_result r0, r1;
    rh5opt_result(alone[0].s, &r0);
    rh5opt_result(alone[1].s, &r1);
    if (r0.cost == r1.cost) {
        printf("threads: the two x0 gave the same cost %.17g\n", r0.cost);
        return 1;
    }
    for (int i = 0; i < 2; ++i)
        if (!same(alone[i].s, together[i].s)) {
            printf("threads: instance %d differs from its solve alone\n", i);
            return 1;
        }
    printf("threads: OK (costs %.17g and %.17g)\n", r0.cost, r1.cost);
    return 0;
}
"""

_README = """The C solver of rh5opt case {case} (generated by `rh5opt export-c`).
{T} running knots + 1 terminal, nx = {nx}, {structures} knot structures.

    make && ./solve          solve once: iterations, solution.csv, last line
                             iterations=N cost=C solve_time_s=T status=S
    make asan && ./solve_asan
    make threads_check && ./threads_check
API: rh5opt_solver.h (and rh5_runtime.h). Needs only a C99 compiler with GNU vector
extensions (gcc, clang), libc and libm.
"""

_README_HARD = """Hard constraints: ./solve runs the augmented-Lagrangian outer loop (outer.c,
rh5opt_hard_solve) and prints one line per outer iteration; its last line adds
outer=K max_violation=V (K outer iterations, N inner ones in all).
"""
