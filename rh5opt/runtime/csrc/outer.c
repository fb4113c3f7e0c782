/*
 * The augmented-Lagrangian outer loop of hard constraints in one call (rh5_runtime.h,
 * "outer.c"); driven from Python by rh5opt/runtime/outer_solve.py, and what the program of
 * `rh5opt export-c` runs for a hard case.
 *
 * It is rh5opt.solvers.AugmentedLagrangian.solve with the "first-order" schedule, step for
 * step (the Python module's docstring states the algorithm and its literature): per outer
 * iteration
 *   inner     the shifts s = lambda / rho and penalties rho written into the parameter
 *             vectors, K and k cleared (a fresh solver's), rh5_solver_solve at the
 *             tolerance omega from the previous iterate (warm start, last regularization);
 *   rows      c at the returned trajectory (each structure's constraint function, at the
 *             contact forces the solver computed there), e = max(c + s, 0),
 *             lambda+ = rho e, pi = |e - s|;
 *   stop      converged when the inner solve converged with stop < th_stop and
 *             max pi <= th_viol; polish (omega = th_stop, same lambda+) when only the
 *             inner tolerance was loose;
 *   update    lambda = lambda+, rho * rho_factor (<= rho_max) on the rows with
 *             pi > th_viol and pi > rho_stall * (their previous pi); the next
 *             omega = max(th_stop, omega * stop_factor,
 *                         min(omega, th_stop_initial * max pi / max(pi_0, th_viol)))
 *             (tied to the residual's progress; th_stop once max pi <= th_viol);
 *   evidence  infeasible when, over stall_outer outer iterations whose inner solves
 *             converged or broke down, max pi did not fall below stall_ratio times its
 *             value before while its worst row's penalty was at rho_max or grew
 *             rho_factor^stall_outer-fold; any other stop is max_iter or stopped.
 * Every decision is taken on the same IEEE operations as numpy's (elementwise), so that the
 * iterates equal the Python loop's over the C inner solver bit for bit; only the sums of
 * the objective may differ from numpy's (pairwise / BLAS order) in the last bits.
 *
 * All memory is the caller's (rh5_outer_workspace_size); nothing is allocated.
 */

#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>
#ifndef RH5_NO_CLOCK
#include <time.h>
#endif

#include "arena.h"
#include "rh5_runtime.h"

struct rh5_outer {
    rh5_solver *solver;
    const rh5_problem *problem;
    const rh5_outer_problem *op;
    rh5_outer_settings settings;
    int64_t n_rows, n_blocks;
    int nx, T, nu_total, n_hist;
    int *block_knot, *block_term, *block_row0; /* [n_blocks] */
    double *block_scale;                       /* [n_blocks] */
    double *shift, *rho, *c, *lam, *pi, *prev_pi, *new_rho, *new_lam, *weight; /* [rows] */
    double *hist_rho;                          /* [n_hist rows], a ring */
    double *hist_pi;                           /* [n_hist] */
    int *hist_worst;                           /* [n_hist] */
    double *row_buf;                           /* [max n_params] */
    double *xs, *us;                           /* the warm start of the next inner solve */
    const double **arg; double **resw; rh5_casadi_int *iw; double *w;
    rh5_iteration *inner_log;
    rh5_outer_iteration *log;
    rh5_outer_result result;
};

void rh5_outer_settings_default(rh5_outer_settings *s)
{
    memset(s, 0, sizeof *s);
    s->th_viol = 1e-6;
    s->th_stop = 5e-5;
    s->th_stop_initial = 1e-3;
    s->stop_factor = 0.1;
    s->rho_factor = 10.0;
    s->rho_max = 1e9;
    s->rho_stall = 0.25;
    s->stall_ratio = 0.5;
    s->stall_outer = 3;
    s->max_outer = 40;
}

static double seconds_now(void)
{
#ifndef RH5_NO_CLOCK
    struct timespec ts;
    if (clock_gettime(CLOCK_MONOTONIC, &ts) == 0)
        return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
#endif
    return 0.0;
}

static int64_t imax64(int64_t a, int64_t b) { return a > b ? a : b; }

static int check_settings(const rh5_outer_settings *s)
{
    return isfinite(s->th_viol) && s->th_viol > 0.0 && isfinite(s->rho_max) && s->rho_max > 0.0 &&
           s->rho_factor > 1.0 && s->stop_factor > 0.0 && s->stop_factor <= 1.0 &&
           s->stall_ratio > 0.0 && s->stall_ratio < 1.0 && s->rho_stall > 0.0 &&
           s->rho_stall < 1.0 && s->max_outer >= 1 && s->stall_outer >= 1 &&
           s->th_stop >= 0.0 && s->th_stop_initial >= s->th_stop;
}

int64_t rh5_outer_rows(const rh5_problem *p, const rh5_outer_problem *o, int64_t *blocks)
{
    if (!p || !o || !o->sets || o->n_knots < 0 || (o->n_knots > 0 && !o->knots) ||
        o->log_capacity < 0 || !check_settings(&o->settings))
        return -1;
    int64_t rows = 0, nb = 0;
    for (int i = 0; i < p->n_structures; ++i) {
        const rh5_constraints *C = o->sets + i;
        if (!C->fn.fn)
            continue;
        if (C->n_terms < 1 || !C->rows || !C->shift_at || !C->rho_at || !C->rho0)
            return -1;
        for (int j = 0; j < C->n_terms; ++j)
            if (C->rows[j] < 0 || C->shift_at[j] < 0 || C->rho_at[j] < 0 ||
                C->shift_at[j] + C->rows[j] > p->structures[i].n_params ||
                C->rho_at[j] + C->rows[j] > p->structures[i].n_params ||
                !(isfinite(C->rho0[j]) && C->rho0[j] > 0.0))
                return -1;
    }
    for (int a = 0; a < o->n_knots; ++a) {
        const int t = o->knots[a];
        if (t < 0 || t > p->T)
            return -1;
        const rh5_constraints *C = o->sets + p->structure_of[t];
        if (!C->fn.fn)
            return -1;
        for (int j = 0; j < C->n_terms; ++j)
            rows += C->rows[j];
        nb += C->n_terms;
    }
    if (blocks)
        *blocks = nb;
    return rows;
}

/* The bump allocator (arena.h); every block of the outer workspace holds at least one
   element (RH5_TAKE_NONEMPTY). */

static void outer_layout(rh5_arena *a, const rh5_problem *p, const rh5_outer_problem *o,
                         int64_t rows, int64_t nb, rh5_outer *s)
{
    const int n_hist = o->settings.stall_outer + 1;
    int64_t nu_total = 0, n_params = 1;
    int64_t fw[4] = {4, 1, 1, 1};
    for (int t = 0; t < p->T; ++t)
        nu_total += p->structures[p->structure_of[t]].nu;
    for (int i = 0; i < p->n_structures; ++i) {
        n_params = imax64(n_params, p->structures[i].n_params);
        const rh5_function *f = &o->sets[i].fn;
        if (!f->fn)
            continue;
        fw[0] = imax64(fw[0], f->sz_arg);
        fw[1] = imax64(fw[1], f->sz_res);
        fw[2] = imax64(fw[2], f->sz_iw);
        fw[3] = imax64(fw[3], f->sz_w);
    }
    rh5_outer *self = RH5_TAKE_NONEMPTY(a, rh5_outer, 1);
    (void)self;
#define PUT(field, type, n)                           \
    do {                                              \
        type *ptr_ = RH5_TAKE_NONEMPTY(a, type, (n)); \
        if (s)                                        \
            s->field = ptr_;                          \
    } while (0)
    PUT(block_knot, int, nb);
    PUT(block_term, int, nb);
    PUT(block_row0, int, nb);
    PUT(block_scale, double, nb);
    PUT(shift, double, rows);
    PUT(rho, double, rows);
    PUT(c, double, rows);
    PUT(lam, double, rows);
    PUT(pi, double, rows);
    PUT(prev_pi, double, rows);
    PUT(new_rho, double, rows);
    PUT(new_lam, double, rows);
    PUT(weight, double, rows);
    PUT(hist_rho, double, rows * n_hist);
    PUT(hist_pi, double, n_hist);
    PUT(hist_worst, int, n_hist);
    PUT(row_buf, double, n_params);
    PUT(xs, double, (int64_t)(p->T + 1) * p->nx);
    PUT(us, double, nu_total);
    PUT(arg, const double *, fw[0]);
    PUT(resw, double *, fw[1]);
    PUT(iw, rh5_casadi_int, fw[2]);
    PUT(w, double, fw[3]);
    PUT(inner_log, rh5_iteration, o->log_capacity);
    PUT(log, rh5_outer_iteration, o->settings.max_outer);
#undef PUT
    if (s) {
        s->nu_total = (int)nu_total;
        s->n_hist = n_hist;
    }
}

int64_t rh5_outer_workspace_size(const rh5_problem *p, const rh5_outer_problem *o)
{
    int64_t nb = 0;
    const int64_t rows = rh5_outer_rows(p, o, &nb);
    if (rows < 0)
        return -1;
    rh5_arena a = {NULL, 0};
    outer_layout(&a, p, o, rows, nb, NULL);
    return a.used + 64;
}

int rh5_outer_init(void *mem, int64_t bytes, const rh5_problem *p, const rh5_outer_problem *o,
                   rh5_solver *solver, rh5_outer **out)
{
    if (out)
        *out = NULL;
    int64_t nb = 0;
    const int64_t rows = rh5_outer_rows(p, o, &nb);
    if (rows < 0 || !solver || p->log_capacity < o->log_capacity)
        return RH5_SOLVER_EPROBLEM;
    const int64_t need = rh5_outer_workspace_size(p, o);
    if (!mem || ((uintptr_t)mem % 8) != 0 || bytes < need)
        return RH5_SOLVER_EWORKSPACE;
    char *base = rh5_arena_align(mem);
    memset(base, 0, (size_t)(need - 64));
    rh5_arena a = {base, 0};
    rh5_outer *s = (rh5_outer *)base;
    {
        rh5_outer tmp;
        memset(&tmp, 0, sizeof tmp);
        outer_layout(&a, p, o, rows, nb, &tmp);
        *s = tmp;
    }
    s->solver = solver;
    s->problem = p;
    s->op = o;
    s->settings = o->settings;
    s->n_rows = rows;
    s->n_blocks = nb;
    s->nx = p->nx;
    s->T = p->T;
    int b = 0, r = 0;
    for (int k = 0; k < o->n_knots; ++k) {
        const int t = o->knots[k];
        const rh5_structure *S = p->structures + p->structure_of[t];
        const rh5_constraints *C = o->sets + p->structure_of[t];
        for (int j = 0; j < C->n_terms; ++j, ++b) {
            s->block_knot[b] = t;
            s->block_term[b] = j;
            s->block_row0[b] = r;
            s->block_scale[b] = S->kind == RH5_KIND_RUNNING ? S->dt : 1.0;
            for (int i = 0; i < C->rows[j]; ++i)
                s->weight[r + i] = C->rho0[j];
            r += C->rows[j];
        }
    }
    if (out)
        *out = s;
    return 0;
}

/* numpy's maximum / minimum (NaN propagates from the first argument). */
static double np_max(double a, double b) { return (a >= b || a != a) ? a : b; }
static double np_min(double a, double b) { return (a <= b || a != a) ? a : b; }
/* Python's max(a, b) of floats: b only if b > a. */
static double py_max(double a, double b) { return b > a ? b : a; }
/* Python's min(a, b) of floats: b only if b < a. */
static double py_min(double a, double b) { return b < a ? b : a; }

/* Write shifts and penalties into every constrained knot's parameter vector. */
static int set_parameters(rh5_outer *s)
{
    const rh5_problem *p = s->problem;
    int b = 0;
    for (int k = 0; k < s->op->n_knots; ++k) {
        const int t = s->op->knots[k];
        const int si = p->structure_of[t];
        const int n = p->structures[si].n_params;
        const rh5_constraints *C = s->op->sets + si;
        memcpy(s->row_buf, rh5_solver_params(s->solver, t), sizeof(double) * (size_t)n);
        const int b0 = b;
        b += C->n_terms;
        for (int j = 0; j < C->n_terms; ++j) {
            const int r0 = s->block_row0[b0 + j];
            for (int i = 0; i < C->rows[j]; ++i) {
                s->row_buf[C->shift_at[j] + i] = s->shift[r0 + i];
                s->row_buf[C->rho_at[j] + i] = s->rho[r0 + i];
            }
        }
        if (rh5_solver_set_params(s->solver, t, s->row_buf))
            return RH5_SOLVER_EINPUT;
    }
    return 0;
}

/* c of every row at the solver's trajectory (0 or RH5_SOLVER_FUNCTION). */
static int constraint_values(rh5_outer *s)
{
    const rh5_problem *p = s->problem;
    const double *xs = rh5_solver_xs(s->solver), *us = rh5_solver_us(s->solver);
    int b = 0;
    for (int k = 0; k < s->op->n_knots; ++k) {
        const int t = s->op->knots[k];
        const int si = p->structure_of[t];
        const rh5_constraints *C = s->op->sets + si;
        int offset = 0;
        for (int q = 0; q < t; ++q)
            offset += p->structures[p->structure_of[q]].nu;
        s->arg[0] = xs + (ptrdiff_t)t * s->nx;
        s->arg[1] = us + offset;
        s->arg[2] = rh5_solver_params(s->solver, t);
        s->arg[3] = rh5_solver_forces(s->solver, t);
        s->resw[0] = s->c + s->block_row0[b];
        if (C->fn.fn(s->arg, s->resw, s->iw, s->w, 0))
            return RH5_SOLVER_FUNCTION;
        b += C->n_terms;
    }
    return 0;
}

/* The objective: the inner cost minus the shifted penalty terms (shift, rho in use). */
static double objective_of(const rh5_outer *s, double cost)
{
    double al = 0.0;
    for (int64_t b = 0; b < s->n_blocks; ++b) {
        const int64_t r0 = s->block_row0[b];
        const int64_t r1 = b + 1 < s->n_blocks ? s->block_row0[b + 1] : s->n_rows;
        double dot = 0.0;
        for (int64_t i = r0; i < r1; ++i) {
            const double e = np_max(s->c[i] + s->shift[i], 0.0);
            dot += s->rho[i] * (e * e);
        }
        al += 0.5 * s->block_scale[b] * dot;
    }
    return cost - al;
}

static double penalty_at_weights(const rh5_outer *s)
{
    double total = 0.0;
    for (int64_t b = 0; b < s->n_blocks; ++b) {
        const int64_t r0 = s->block_row0[b];
        const int64_t r1 = b + 1 < s->n_blocks ? s->block_row0[b + 1] : s->n_rows;
        double dot = 0.0;
        for (int64_t i = r0; i < r1; ++i) {
            const double v = np_max(s->c[i], 0.0);
            dot += s->weight[i] * (v * v);
        }
        total += 0.5 * s->block_scale[b] * dot;
    }
    return total;
}

int rh5_outer_solve(rh5_outer *s, const double *xs_init, const double *us_init,
                    int is_feasible, int max_iter, double init_reg)
{
    const rh5_outer_settings *c = &s->settings;
    rh5_solver *solver = s->solver;
    const int64_t R = s->n_rows;
    rh5_outer_result *res = &s->result;
    memset(res, 0, sizeof *res);
    res->worst_block = res->worst_row = -1;
    res->status = RH5_OUTER_STOPPED;
    res->cost = res->objective = res->max_violation = res->primal_residual = NAN;
    if (max_iter < 1 || max_iter > s->op->log_capacity || init_reg != init_reg) {
        res->status = RH5_SOLVER_EINPUT;
        return res->status;
    }
    const int xs_n = (s->T + 1) * s->nx;
    if (rh5_solver_warm_start(solver, xs_init, us_init, is_feasible)) {
        res->status = RH5_SOLVER_EINPUT;
        return res->status;
    }
    memcpy(s->xs, rh5_solver_xs(solver), sizeof(double) * (size_t)xs_n);
    memcpy(s->us, rh5_solver_us(solver), sizeof(double) * (size_t)s->nu_total);
    for (int64_t i = 0; i < R; ++i) {
        s->shift[i] = 0.0;
        s->rho[i] = s->weight[i];
        s->lam[i] = 0.0;
        s->prev_pi[i] = INFINITY;
    }
    int feasible = is_feasible != 0, n_log = 0, h_len = 0, have_c = 0;
    double reg = init_reg, omega = c->th_stop_initial, pi_max = INFINITY, pi_ref = INFINITY;
    int status = RH5_OUTER_STOPPED, it;
    rh5_result inner;
    for (it = 0; it < c->max_outer; ++it) {
        const double t_outer = seconds_now();
        if (set_parameters(s) || rh5_solver_set_stop(solver, omega)) {
            status = RH5_SOLVER_EINPUT;
            break;
        }
        rh5_solver_clear_policy(solver);
        rh5_solver_warm_start(solver, s->xs, s->us, feasible);
        const int left = max_iter - n_log;
        const int code = rh5_solver_solve(solver, left > 1 ? left : 1, reg);
        rh5_solver_result(solver, &inner);
        const rh5_iteration *ilog = rh5_solver_log(solver);
        for (int i = 0; i < inner.iterations && n_log < s->op->log_capacity; ++i)
            s->inner_log[n_log++] = ilog[i];
        res->inner_status = code;
        if (code == RH5_SOLVER_NAN) {
            status = RH5_OUTER_NAN;
            break;
        }
        if (code == RH5_SOLVER_ASSEMBLY || code == RH5_SOLVER_FUNCTION) {
            status = RH5_OUTER_INNER_FAILED;
            break;
        }
        if (constraint_values(s)) {
            res->inner_status = RH5_SOLVER_FUNCTION;
            status = RH5_OUTER_INNER_FAILED;
            break;
        }
        have_c = 1;
        double viol = 0.0, rho_top = 0.0;
        int worst = -1;
        double worst_pi = 0.0;
        pi_max = 0.0;
        for (int64_t i = 0; i < R; ++i) {
            const double e = np_max(s->c[i] + s->shift[i], 0.0);
            s->new_lam[i] = s->rho[i] * e;   /* lambda+ */
            s->pi[i] = fabs(e - s->shift[i]);
            pi_max = py_max(pi_max, s->pi[i]);
            viol = py_max(viol, s->c[i]);
            rho_top = py_max(rho_top, s->rho[i]);
            if (worst < 0 || s->pi[i] > worst_pi) {
                worst = (int)i;
                worst_pi = s->pi[i];
            }
        }
        const double objective = objective_of(s, inner.cost);
        /* lam = lambda+ (Python: lam = lam_plus, kept by every break below) */
        memcpy(s->lam, s->new_lam, sizeof(double) * (size_t)R);
        const int converged = code == RH5_SOLVER_CONVERGED;
        const int done = converged && inner.stop < c->th_stop && pi_max <= c->th_viol;
        int increased = 0, update = RH5_UPDATE_NONE, at_cap = 0;
        memcpy(s->new_rho, s->rho, sizeof(double) * (size_t)R);
        if (done) {
        } else if (pi_max <= c->th_viol) {
            update = RH5_UPDATE_POLISH;
        } else {
            int capped = 0;
            for (int64_t i = 0; i < R; ++i) {
                const double r = s->rho[i], p_i = s->pi[i];
                if (p_i > c->th_viol && p_i > c->rho_stall * s->prev_pi[i] && r < c->rho_max) {
                    s->new_rho[i] = np_min(r * c->rho_factor, c->rho_max);
                    ++increased;
                }
                if (p_i > c->th_viol && r >= c->rho_max)
                    capped = 1;
            }
            update = increased ? RH5_UPDATE_PENALTIES : RH5_UPDATE_MULTIPLIERS;
            at_cap = capped && !increased;
        }
        if (it < c->max_outer)
            s->log[it] = (rh5_outer_iteration){
                .inner_tolerance = omega, .stop = inner.stop, .cost = inner.cost,
                .objective = objective, .max_violation = viol, .primal_residual = pi_max,
                .rho_max = rho_top, .time = seconds_now() - t_outer,
                .inner_iterations = inner.iterations, .inner_status = code,
                .rho_increased = increased, .update = update};
        res->outer_iterations = it + 1;
        res->objective = objective;
        res->max_violation = viol;
        if (done) {
            status = RH5_OUTER_CONVERGED;
            break;
        }
        if (n_log >= max_iter) {
            status = RH5_OUTER_MAX_ITER;
            break;
        }
        const int broke_down = code == RH5_SOLVER_REG_LIMIT;
        if (converged || broke_down) {
            const int slot = h_len % s->n_hist;
            s->hist_pi[slot] = pi_max;
            s->hist_worst[slot] = worst;
            memcpy(s->hist_rho + (int64_t)slot * R, s->rho, sizeof(double) * (size_t)R);
            ++h_len;
            if (broke_down)
                for (int64_t i = 0; i < R; ++i)
                    s->new_lam[i] = s->shift[i] * s->rho[i];
        } else {
            h_len = 0;
        }
        const int n = c->stall_outer;
        if (h_len > n && worst >= 0 && pi_max > c->th_viol) {
            const int then = (h_len - 1 - n) % s->n_hist;
            const double before = s->hist_pi[then];
            const double rho_now = s->rho[worst];
            const double rho_then = s->hist_rho[(int64_t)then * R + worst];
            const int pushed = rho_now >= c->rho_max ||
                               rho_now >= rho_then * pow(c->rho_factor, (double)n) * (1.0 - 1e-12);
            if (pi_max > c->stall_ratio * before && pushed) {
                status = RH5_OUTER_INFEASIBLE;
                int b = 0;
                while (b + 1 < s->n_blocks && s->block_row0[b + 1] <= worst)
                    ++b;
                res->worst_block = b;
                res->worst_row = worst - s->block_row0[b];
                res->residual_before = before;
                res->residual_now = pi_max;
                res->rho_then = rho_then;
                res->rho_now = rho_now;
                break;
            }
        }
        if (broke_down && !at_cap) {
            status = RH5_OUTER_STOPPED;
            break;
        }
        memcpy(s->prev_pi, s->pi, sizeof(double) * (size_t)R);
        for (int64_t i = 0; i < R; ++i) {
            s->lam[i] = s->new_lam[i];
            s->shift[i] = s->new_lam[i] / s->new_rho[i];
            s->rho[i] = s->new_rho[i];
        }
        /* omega: th_stop once the constraints hold, else tied to the residual's progress,
           max(th_stop, omega * stop_factor, min(omega, th_stop_initial * pi / pi_ref)) */
        if (it == 0)
            pi_ref = py_max(pi_max, c->th_viol);
        omega = pi_max <= c->th_viol
                    ? c->th_stop
                    : py_max(py_max(c->th_stop, omega * c->stop_factor),
                             py_min(omega, c->th_stop_initial * pi_max / pi_ref));
        memcpy(s->xs, rh5_solver_xs(solver), sizeof(double) * (size_t)xs_n);
        memcpy(s->us, rh5_solver_us(solver), sizeof(double) * (size_t)s->nu_total);
        feasible = inner.is_feasible;
        reg = broke_down || inner.iterations == 0 ? init_reg : ilog[inner.iterations - 1].preg;
    }
    if (it == c->max_outer)
        status = RH5_OUTER_MAX_OUTER;
    res->status = status;
    res->iterations = n_log;
    res->primal_residual = pi_max;
    if (res->outer_iterations == 0)
        res->objective = inner.cost;
    res->cost = res->objective + (have_c ? penalty_at_weights(s) : 0.0);
    return status;
}

void rh5_outer_result_get(const rh5_outer *s, rh5_outer_result *out) { *out = s->result; }
const rh5_outer_iteration *rh5_outer_log(const rh5_outer *s) { return s->log; }
const rh5_iteration *rh5_outer_inner_log(const rh5_outer *s) { return s->inner_log; }
const double *rh5_outer_constraints(const rh5_outer *s) { return s->c; }
const double *rh5_outer_multipliers(const rh5_outer *s) { return s->lam; }
const double *rh5_outer_penalties(const rh5_outer *s) { return s->rho; }
