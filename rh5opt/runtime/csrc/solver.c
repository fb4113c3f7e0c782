/*
 * The whole box-FDDP solve in one call (rh5_runtime.h, "solver.c"); driven from Python by
 * rh5opt/runtime/solver.py, and the core of the code `rh5opt export-c` writes.
 *
 * It is rh5opt.solvers.BoxFDDP.solve (ddp.py, fddp.py) step for step, on the runtime's
 * kernels: per iteration
 *   calc_diff   values (reused from the accepted trial), gaps fs[0] = x0 ⊖ xs[0],
 *               fs[t+1] = f_t ⊖ xs[t+1], then per knot rh5_knot_calc_diff_factored (the
 *               knot-function boundary of assembly.c: diff and the KKT assembly; the solver
 *               reads no velocity or contact counts), the transition Jacobian kept as its
 *               factors Fz = E + N D (rh5_transition), never formed;
 *   backward    rh5_backward_pass_factored (the products with Fz run on its factors, about
 *               half the arithmetic of the dense pass; box QP at bounded knots once
 *               feasible, or always with settings.box_qp_while_infeasible); a failure
 *               raises the regularization and retries (non-finite derivatives: status NAN);
 *   model       (dg, dq) from the backward pass; non-finite: status NAN;
 *   line search rh5_rollout for alpha in alphas, dv = rh5_gap_model while infeasible,
 *               d = (dg + dv, dq - 2 dv), FDDP's acceptance rule;
 *   schedule    preg / reg_decfactor after steps > th_stepdec, preg * reg_incfactor
 *               after steps <= th_stepinc (reaching reg_max ends the solve);
 *   stop        |d0 + d1 / 2| < th_stop after a step from a feasible iterate.
 * With problem->bounded == NULL it is FDDP (rh5opt.solvers.FDDP).
 *
 * All memory is the caller's (rh5_solver_workspace_size); nothing is allocated and there
 * is no global mutable state. Never compile with -ffast-math.
 *
 * Threads (problem->threads = 2, compiled with RH5_THREADS): the knots' derivative blocks
 * and their assembly, the independent part of calc_diff, run in two lanes (even and odd
 * knots), each with its own CasADi and assembly work memory; the second lane is a thread
 * started for that step and joined before it returns. Every knot is computed as in one
 * lane, so the iterates are the same bit for bit.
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

#ifdef RH5_THREADS
#include <pthread.h>
#define RH5_MAX_LANES 2
#else
#define RH5_MAX_LANES 1
#endif

#define RH5_REG_RESTART 1e-9 /* ddp.py's _REG_RESTART */

/* What differentiating and assembling one knot writes besides its results. */
typedef struct {
    const double **arg; double **resw; rh5_casadi_int *iw; double *w;
    double *blocks;                /* diff outputs of one knot */
    double *asm_work; int *asm_iwork;
    /* The structure whose diff last wrote `blocks` in full (NULL: none since the layout, or
     * its last call failed). Its next knot on this lane tells diff its constant zeros are
     * still in place (rh5_knot_calc_diff_factored): a lane differentiates knot after knot of
     * one phase, and RH5-full's double support cleared 21 710 entries (170 kB) at each. */
    const rh5_structure *filled;
} knot_scratch;

/* The value memo (see "Values kept from the last solve" below): a head, then entries. */
typedef struct {
    int64_t count, used; /* entries; bytes of entries after the head */
} memo_head;
typedef struct {
    uintptr_t fn;             /* the knot's calc function */
    int32_t nu, np, nv, pad;  /* controls, parameters, values held (nx states first) */
} memo_entry;

struct rh5_solver {
    int T, nx, ndx, nu_total, nu_max, log_capacity;
    rh5_problem problem; /* shallow copy; params, bounds and settings are copied below */
    rh5_settings settings;
    rh5_settings settings_given;   /* as passed to rh5_solver_init (for a retarget) */
    int64_t bytes;                 /* of the caller's block from the handle on */
    char *memo;                    /* the value memo: right after the handle, whatever T */
    int64_t memo_capacity;         /* its bytes for this problem */
    int values_reused;             /* knots of the last solve's first values pass taken from it */
    int memo_unread;               /* the solve's first values pass is still to come */
    int derivatives_reused;        /* knots of the last solve's first calc_diff prepared */
    /* state */
    int is_feasible, was_feasible, values_valid, iterations, status, failed_knot;
    double preg, dreg, cost, stop, gap_norm, d0, d1, steplength;
    /* per knot */
    int *nus, *offset, *nz;        /* [T + 1] (nus[T] = 0) */
    int *val_offset;               /* [T + 1] into a value set */
    double *x0;
    double *xs, *xs_try, *us, *us_try;
    double *vals, *vals_try;       /* per knot: xnext | cost | a | forces */
    uintptr_t *res, *res_try;      /* [5 (T + 1)] rollout output tables of the value sets */
    double *Lz, *Lzz;              /* per knot, C order */
    const double **Lz_p, **Lzz_p;
    int64_t *Lz_st, *Lzz_st;
    /* per knot t < T: the transition Jacobian's factors (rh5_transition: D, nv x nz, then
       for running knots Jq, Jv, nv x nv each), pointing into fz */
    double *fz;
    rh5_transition *tr;
    double *Vx, *Vxx, *Q, *q, *K, *k, *Quuk, *fs, *dxs;
    double **Q_p, **q_p;
    double *bw_work; int *bw_iwork;
    int lanes;                     /* 1, or 2 (see the header comment) */
    knot_scratch lane[RH5_MAX_LANES]; /* lane[0]'s arrays are also arg, resw, iw, w below */
    double *param_store;           /* all parameter vectors, packed */
    uintptr_t *param_p, *fn;       /* [T + 1] */
    uintptr_t *seen;               /* [T + 1], all pointing at seen_buf */
    unsigned char *seen_flag;
    double *seen_buf;
    double *scratch;               /* rollout: 2 ndx + nu_max + 1 */
    unsigned char *bounded;        /* [T] or NULL */
    double *lb, *ub;
    const double **arg; double **resw; rh5_casadi_int *iw; double *w;
    double *tmp;                   /* ndx */
    rh5_iteration *log;
    /* the derivatives prepared (rh5_solver_prepare, see "Derivatives prepared"): per knot
       whether Lz, Lzz and tr hold those of the inputs below, and the inputs */
    unsigned char *prep_ok;        /* [T + 1] */
    double *prep_x, *prep_u, *prep_p; /* as xs, us, param_store */
    /* the backward pass's tail prepared (see "Derivatives prepared"): bw_stashed says that a
       tail ran since the last solve, over the box QP's warm start k, which k_stash holds as
       it was; bw_prepared that it succeeded, at regularization bw_preg with the flags
       bw_infeasible and bw_box; backward_reused that the last solve's first backward pass
       took it */
    double *k_stash;
    int bw_stashed, bw_prepared, bw_infeasible, bw_box, backward_reused;
    double bw_preg;
};

/* Crocoddyl's step lengths 1, 1/2, ..., 1/512 (the line search's and the box QP's). */
static void halvings(double *alphas, int *n)
{
    *n = 10;
    for (int i = 0; i < 10; ++i)
        alphas[i] = ldexp(1.0, -i);
}

void rh5_settings_default(rh5_settings *s)
{
    memset(s, 0, sizeof *s);
    s->th_stop = 5e-5;
    s->th_grad = 1e-12;
    s->th_acceptstep = 0.1;
    s->th_acceptnegstep = 2.0;
    s->th_stepdec = 0.5;
    s->th_stepinc = 0.01;
    s->reg_incfactor = 10.0;
    s->reg_decfactor = 10.0;
    s->reg_min = 1e-9;
    s->reg_max = 1e9;
    halvings(s->alphas, &s->n_alphas);
    s->qp_max_iter = 100;
    s->qp_th_acceptstep = 0.1;
    s->qp_th_grad = 1e-5;
    s->qp_reg = 0.0;
    halvings(s->qp_alphas, &s->qp_n_alphas);
}

/* ------------------------------------------------------------------ layout */

/* The bump allocator over the caller's memory (or, with base NULL, a size count): arena.h. */

static int64_t max64(int64_t a, int64_t b) { return a > b ? a : b; }

static int check_problem(const rh5_problem *p)
{
    if (!p || p->T < 1 || p->nx < 1 || p->ndx < 1 || p->n_structures < 1 || !p->structures ||
        !p->structure_of || !p->params || !p->x0 || !p->integrate.fn || !p->difference.fn ||
        p->log_capacity < 0 || p->threads < 0 || p->threads > 2)
        return RH5_SOLVER_EPROBLEM;
    for (int i = 0; i < p->n_structures; ++i) {
        if (rh5_knot_check(p->structures + i, p->ndx))
            return RH5_SOLVER_EPROBLEM;
    }
    for (int t = 0; t <= p->T; ++t) {
        const int i = p->structure_of[t];
        if (i < 0 || i >= p->n_structures)
            return RH5_SOLVER_EPROBLEM;
        const int kind = p->structures[i].kind;
        if ((t == p->T) != (kind == RH5_KIND_TERMINAL))
            return RH5_SOLVER_EPROBLEM;
    }
    return 0;
}

/* Grow fw = {sz_arg, sz_res, sz_iw, sz_w} to what the CasADi function f needs. */
static void fit_function_work(const rh5_function *f, int64_t fw[4])
{
    fw[0] = max64(fw[0], f->sz_arg);
    fw[1] = max64(fw[1], f->sz_res);
    fw[2] = max64(fw[2], f->sz_iw);
    fw[3] = max64(fw[3], f->sz_w);
}

/* Blocks of the layout that rh5_solver_init leaves as they are (not zeroed): each is
 * written in full by every solve before it is read (the warm start, the values, the knots'
 * derivative assembly, the backward pass), so zeroing them (~9 MB on J2's windows, 0.4 ms
 * at each of the 38 % of J2's MPC updates that change the window's structures) bought
 * nothing. Everything else starts zero as before. */
#define RH5_MAX_RAW 16
typedef struct {
    int n;
    int64_t begin[RH5_MAX_RAW], end[RH5_MAX_RAW];
} raw_spans;

static int64_t memo_entry_bytes(const rh5_structure *S, int nx, int terminal)
{
    const int64_t nu = terminal ? 0 : S->nu;
    return (int64_t)sizeof(memo_entry) +
           (int64_t)sizeof(double) * (nx + nu + S->n_params + rh5_knot_value_size(S, nx));
}

/* The memo's bytes for problem p: room for T + 2 entries of its largest structure (a
   window one knot longer than the last one keeps every entry). */
static int64_t memo_capacity(const rh5_problem *p)
{
    int64_t most = 0;
    for (int i = 0; i < p->n_structures; ++i) {
        const rh5_structure *S = p->structures + i;
        most = max64(most, memo_entry_bytes(S, p->nx, S->kind == RH5_KIND_TERMINAL));
    }
    return (int64_t)sizeof(memo_head) + (int64_t)(p->T + 2) * most;
}

/* Lay the solver out in a (NULL: size count only); s->... are set when a->base; raw (or
   NULL) collects the blocks init does not zero. */
static void layout(rh5_arena *a, const rh5_problem *p, rh5_solver *s, raw_spans *raw)
{
    const int T = p->T, nx = p->nx, ndx = p->ndx;
    int64_t nu_total = 0, nu_max = 0, vals = 0, fz = 0, lz = 0, lzz = 0, params = 0;
    int64_t blocks = 0, asm_w = 0, asm_iw = 0;
    int64_t fw[4] = {5, 10, 1, 1}; /* CasADi work sizes: arg, res, iw, w (at least these) */
    for (int t = 0; t <= T; ++t) {
        const rh5_structure *S = p->structures + p->structure_of[t];
        const int64_t nu = t < T ? S->nu : 0, nz = ndx + nu;
        nu_total += nu;
        nu_max = max64(nu_max, nu);
        vals += rh5_knot_value_size(S, nx);
        fz += t < T ? (ndx / 2) * (nz + (S->kind == RH5_KIND_RUNNING ? ndx : 0)) : 0;
        lz += nz;
        lzz += nz * nz;
        params += S->n_params;
    }
    for (int i = 0; i < p->n_structures; ++i) {
        const rh5_structure *S = p->structures + i;
        blocks = max64(blocks, rh5_knot_blocks_size(S));
        asm_w = max64(asm_w, rh5_knot_work_size(S));
        asm_iw = max64(asm_iw, rh5_knot_iwork_size(S));
        fit_function_work(&S->calc, fw);
        fit_function_work(&S->diff, fw);
    }
    fit_function_work(&p->integrate, fw);
    fit_function_work(&p->difference, fw);
    const int64_t sz_arg = fw[0], sz_res = fw[1], sz_iw = fw[2], sz_w = fw[3];
    int64_t bw_d, bw_i;
    rh5_backward_work_size(T, ndx, (int)nu_max, &bw_d, &bw_i);
    const int64_t n2 = (int64_t)ndx * ndx, nu1 = nu_total > 0 ? nu_total : 1;

    rh5_solver *self = RH5_TAKE(a, rh5_solver, 1);
    (void)self;
#define PLACE(field, type, n)                    \
    do {                                         \
        type *ptr_ = RH5_TAKE(a, type, (n));     \
        if (s)                                   \
            s->field = ptr_;                     \
    } while (0)
#define PLACE_RAW(field, type, count)                                    \
    do {                                                                 \
        type *raw_ = RH5_TAKE(a, type, (count));                         \
        if (s)                                                           \
            s->field = raw_;                                             \
        if (raw && a->base && raw->n < RH5_MAX_RAW) {                    \
            raw->begin[raw->n] = (char *)raw_ - a->base;                 \
            raw->end[raw->n++] = a->used;                                \
        }                                                                \
    } while (0)
    const int64_t memo_bytes = memo_capacity(p);
    PLACE(memo, char, memo_bytes); /* first: at the same place for every problem */
    PLACE(nus, int, T + 1);
    PLACE(offset, int, T + 2);
    PLACE(nz, int, T + 1);
    PLACE(val_offset, int, T + 2);
    PLACE(x0, double, nx);
    PLACE_RAW(xs, double, (int64_t)(T + 1) * nx);
    PLACE_RAW(xs_try, double, (int64_t)(T + 1) * nx);
    PLACE(us, double, nu1);
    PLACE(us_try, double, nu1);
    PLACE_RAW(vals, double, vals);
    PLACE_RAW(vals_try, double, vals);
    PLACE(res, uintptr_t, 5 * (T + 1));
    PLACE(res_try, uintptr_t, 5 * (T + 1));
    PLACE_RAW(fz, double, fz > 0 ? fz : 1);
    PLACE(tr, rh5_transition, T);
    PLACE_RAW(Lz, double, lz);
    PLACE_RAW(Lzz, double, lzz);
    PLACE(Lz_p, const double *, T + 1);
    PLACE(Lzz_p, const double *, T + 1);
    PLACE(Lz_st, int64_t, T + 1);
    PLACE(Lzz_st, int64_t, 2 * (T + 1));
    PLACE(Vx, double, (int64_t)(T + 1) * ndx);
    PLACE_RAW(Vxx, double, (int64_t)(T + 1) * n2);
    PLACE(Q, double, (ndx + nu_max) * (ndx + nu_max)); /* one knot's: see Q_p */
    PLACE(q, double, lz);
    PLACE(Q_p, double *, T);
    PLACE(q_p, double *, T);
    PLACE(K, double, nu1 * ndx);
    PLACE(k, double, nu1);
    PLACE(Quuk, double, nu1);
    PLACE(k_stash, double, nu1);
    PLACE_RAW(fs, double, (int64_t)(T + 1) * ndx);
    PLACE_RAW(dxs, double, (int64_t)(T + 1) * ndx);
    PLACE(bw_work, double, bw_d);
    PLACE(bw_iwork, int, bw_i);
    const int lanes = p->threads > 1 ? RH5_MAX_LANES : 1;
    for (int l = 0; l < lanes; ++l) {
        PLACE(lane[l].asm_work, double, asm_w);
        PLACE(lane[l].asm_iwork, int, asm_iw);
        PLACE(lane[l].blocks, double, blocks);
        if (l > 0) {
            PLACE(lane[l].arg, const double *, sz_arg);
            PLACE(lane[l].resw, double *, sz_res);
            PLACE(lane[l].iw, rh5_casadi_int, sz_iw);
            PLACE(lane[l].w, double, sz_w);
        }
    }
    PLACE(param_store, double, params > 0 ? params : 1);
    PLACE(param_p, uintptr_t, T + 1);
    PLACE(fn, uintptr_t, T + 1);
    PLACE(seen, uintptr_t, T + 1);
    PLACE(seen_flag, unsigned char, 1);
    PLACE(seen_buf, double, max64(nx, nu_max) + 1);
    PLACE(scratch, double, 2 * (int64_t)ndx + nu_max + 1);
    PLACE(bounded, unsigned char, T);
    PLACE(lb, double, nu1);
    PLACE(ub, double, nu1);
    PLACE(arg, const double *, sz_arg);
    PLACE(resw, double *, sz_res);
    PLACE(iw, rh5_casadi_int, sz_iw);
    PLACE(w, double, sz_w);
    PLACE(tmp, double, ndx);
    PLACE(log, rh5_iteration, p->log_capacity > 0 ? p->log_capacity : 1);
    PLACE(prep_ok, unsigned char, T + 1);
    PLACE_RAW(prep_x, double, (int64_t)(T + 1) * nx);
    PLACE_RAW(prep_u, double, nu1);
    PLACE_RAW(prep_p, double, params > 0 ? params : 1);
#undef PLACE_RAW
#undef PLACE
    if (s) {
        s->memo_capacity = memo_bytes;
        s->nu_total = (int)nu_total;
        s->nu_max = (int)nu_max;
        s->lanes = lanes;
        s->lane[0].arg = s->arg;
        s->lane[0].resw = s->resw;
        s->lane[0].iw = s->iw;
        s->lane[0].w = s->w;
    }
}

int64_t rh5_solver_workspace_size(const rh5_problem *problem)
{
    if (check_problem(problem) != 0)
        return -1;
    rh5_arena a = {NULL, 0};
    layout(&a, problem, NULL, NULL);
    return a.used + 64;
}

static void fill_value_tables(rh5_solver *s, double *vals, uintptr_t *res)
{
    for (int t = 0; t <= s->T; ++t) {
        const rh5_structure *S = s->problem.structures + s->problem.structure_of[t];
        rh5_knot_value_outputs(S, s->nx, vals + s->val_offset[t], res + 5 * t);
    }
}

static int all_finite(int n, const double *x)
{
    for (int i = 0; i < n; ++i)
        if (!isfinite(x[i]))
            return 0;
    return 1;
}

/* ------------------------------------------------------------------ values kept
 *
 * Values kept from the last solve (the value memo). At its end a solve keeps, per knot of
 * the trajectory it returns, the knot's calc function, its inputs (x, u, parameters) and
 * its values (xnext | cost | a | forces, what calc writes), in the memo at the start of
 * the workspace. The next solve's first values pass takes a knot's values from the memo
 * where an entry holds the same function and the same inputs bit for bit, and calls calc
 * only for the others: an MPC warm start shifted by a knot has, at every knot but the
 * first (the measured state) and the new tail, the inputs the last solve returned, so its
 * values are the same bits (J2: ~1 ms of values pass per update). The entries are
 * searched in order (a window's knots keep their order when it moves). rh5_solver_retarget
 * keeps the memo (as many entries as fit the new problem's memo, in order);
 * rh5_solver_init empties it. Nothing is reused without the full comparison, so the
 * iterates are those of a solver without the memo. */

static memo_head *memo_of(rh5_solver *s) { return (memo_head *)s->memo; }

static memo_entry *memo_first(char *memo) { return (memo_entry *)(memo + sizeof(memo_head)); }

static int64_t entry_size(const memo_entry *e, int nx)
{
    return (int64_t)sizeof(memo_entry) + (int64_t)sizeof(double) * (nx + e->nu + e->np + e->nv);
}

/* Keep the memo's first entries that fit capacity bytes. */
static void memo_truncate(char *memo, int64_t capacity, int nx)
{
    memo_head *h = (memo_head *)memo;
    char *e = (char *)memo_first(memo);
    int64_t kept = 0, used = 0;
    while (kept < h->count) {
        const int64_t size = entry_size((const memo_entry *)e, nx);
        if ((int64_t)sizeof(memo_head) + used + size > capacity)
            break;
        used += size;
        e += size;
        ++kept;
    }
    h->count = kept;
    h->used = used;
}

/* Keep knot 0..T's inputs and values (the trajectory's: values_valid) for the next solve. */
static void memo_store(rh5_solver *s)
{
    memo_head *h = memo_of(s);
    h->count = h->used = 0;
    if (!s->values_valid)
        return;
    const int nx = s->nx;
    char *e = (char *)memo_first(s->memo);
    for (int t = 0; t <= s->T; ++t) {
        const rh5_structure *S = s->problem.structures + s->problem.structure_of[t];
        memo_entry head = {(uintptr_t)S->calc.fn, s->nus[t], S->n_params,
                           (int32_t)rh5_knot_value_size(S, nx), 0};
        const int64_t size = entry_size(&head, nx);
        if ((int64_t)sizeof(memo_head) + h->used + size > s->memo_capacity)
            break;
        double *d = (double *)(e + sizeof(memo_entry));
        memcpy(e, &head, sizeof head);
        memcpy(d, s->xs + (ptrdiff_t)t * nx, sizeof(double) * (size_t)nx);
        memcpy(d + nx, s->us + s->offset[t], sizeof(double) * (size_t)head.nu);
        memcpy(d + nx + head.nu, (const double *)s->param_p[t], sizeof(double) * (size_t)head.np);
        memcpy(d + nx + head.nu + head.np, s->vals + s->val_offset[t],
               sizeof(double) * (size_t)head.nv);
        e += size;
        h->used += size;
        ++h->count;
    }
}

/* The entry from `from` on (index i of count) with knot t's function and inputs, or NULL. */
static const memo_entry *memo_find(const rh5_solver *s, int t, const char *from, int64_t i,
                                   int64_t count, int64_t *found_at)
{
    const int nx = s->nx;
    const rh5_structure *S = s->problem.structures + s->problem.structure_of[t];
    const uintptr_t fn = (uintptr_t)S->calc.fn;
    const int nu = s->nus[t], np = S->n_params, nv = (int)rh5_knot_value_size(S, nx);
    const double *x = s->xs + (ptrdiff_t)t * nx, *u = s->us + s->offset[t];
    const double *p = (const double *)s->param_p[t];
    for (; i < count; ++i) {
        const memo_entry *e = (const memo_entry *)from;
        const double *d = (const double *)(from + sizeof(memo_entry));
        if (e->fn == fn && e->nu == nu && e->np == np && e->nv == nv &&
            memcmp(d, x, sizeof(double) * (size_t)nx) == 0 &&
            memcmp(d + nx, u, sizeof(double) * (size_t)nu) == 0 &&
            memcmp(d + nx + nu, p, sizeof(double) * (size_t)np) == 0) {
            *found_at = i;
            return e;
        }
        from += entry_size(e, nx);
    }
    return NULL;
}

/* The zeroing init does: the block [from, to) of base but the raw spans. */
static void zero_but_raw(char *base, int64_t from, int64_t to, const raw_spans *raw)
{
    int64_t at = from;
    for (int i = 0; i <= raw->n; ++i) {
        int64_t b = i < raw->n ? raw->begin[i] : to, e = i < raw->n ? raw->end[i] : to;
        if (b < at)
            b = at;
        if (b > to)
            b = to;
        if (b > at)
            memset(base + at, 0, (size_t)(b - at));
        if (e > at)
            at = e;
    }
}

/* rh5_solver_init and rh5_solver_retarget: the solver of p in the 64-byte-aligned base
   of `bytes`; keep_memo: the memo at its place is kept (what fits). */
static int setup(char *base, int64_t bytes, const rh5_problem *p, const rh5_settings *settings,
                 int keep_memo, rh5_solver **out)
{
    raw_spans raw;
    raw.n = 0;
    rh5_arena a = {base, 0};
    rh5_solver tmp;
    memset(&tmp, 0, sizeof tmp);
    layout(&a, p, &tmp, &raw);  /* the handle comes first; its fields point behind it */
    if (a.used > bytes)
        return RH5_SOLVER_EWORKSPACE;
    const int64_t memo_begin = tmp.memo - base, memo_end = memo_begin + tmp.memo_capacity;
    if (keep_memo)
        memo_truncate(tmp.memo, tmp.memo_capacity, p->nx);
    else
        memset(tmp.memo, 0, sizeof(memo_head));
    zero_but_raw(base, memo_end, a.used, &raw);
    rh5_solver *s = (rh5_solver *)base;
    memset(base, 0, (size_t)memo_begin);
    *s = tmp;
    s->bytes = bytes;
    s->settings_given = *settings;
    s->T = p->T;
    s->nx = p->nx;
    s->ndx = p->ndx;
    s->log_capacity = p->log_capacity;
    s->problem = *p;
    s->settings = *settings;
    /* As DDP.__init__: a step-increase threshold below the smallest alpha never fires. */
    if (s->settings.th_stepinc < s->settings.alphas[s->settings.n_alphas - 1])
        s->settings.th_stepinc = s->settings.alphas[s->settings.n_alphas - 1];
    const int T = s->T, ndx = s->ndx;
    int o = 0, vo = 0, po = 0;
    int64_t fo = 0, lo = 0, llo = 0;
    for (int t = 0; t <= T; ++t) {
        const rh5_structure *S = p->structures + p->structure_of[t];
        const int nu = t < T ? S->nu : 0, nz = ndx + nu;
        s->nus[t] = nu;
        s->offset[t] = o;
        s->nz[t] = nz;
        s->val_offset[t] = vo;
        o += nu;
        vo += (int)rh5_knot_value_size(S, p->nx);
        if (t < T) {
            const int nv = ndx / 2, running = S->kind == RH5_KIND_RUNNING;
            double *D = s->fz + fo, *Jq = D + (ptrdiff_t)nv * nz, *Jv = Jq + (ptrdiff_t)nv * nv;
            rh5_knot_transition(S, D, running ? Jq : NULL, running ? Jv : NULL, s->tr + t);
            /* every knot's Q in one buffer: nothing reads a knot's Q after its gains
             * (the backward pass's output Q[t] is for its Python callers), and a
             * buffer that stays in the cache saves writing 26-45 KB of fresh memory
             * per knot (W2, J2): ~10 % of the backward pass at J2's sizes (issue 25) */
            s->Q_p[t] = s->Q;
            s->q_p[t] = s->q + lo;
            fo += (int64_t)nv * (nz + (running ? ndx : 0));
        }
        s->Lz_p[t] = s->Lz + lo;
        s->Lz_st[t] = 1;
        s->Lzz_p[t] = s->Lzz + llo;
        s->Lzz_st[2 * t] = nz;
        s->Lzz_st[2 * t + 1] = 1;
        lo += nz;
        llo += (int64_t)nz * nz;
        double *pt = s->param_store + po;
        if (S->n_params) {
            if (!p->params[t] || !all_finite(S->n_params, p->params[t]))
                return RH5_SOLVER_EINPUT;
            memcpy(pt, p->params[t], sizeof(double) * (size_t)S->n_params);
        }
        s->param_p[t] = (uintptr_t)pt;
        po += S->n_params;
        s->fn[t] = (uintptr_t)S->calc.fn;
        s->seen[t] = (uintptr_t)s->seen_buf;
    }
    s->offset[T + 1] = o;
    s->val_offset[T + 1] = vo;
    fill_value_tables(s, s->vals, s->res);
    fill_value_tables(s, s->vals_try, s->res_try);
    if (p->bounded) {
        memcpy(s->bounded, p->bounded, (size_t)T);
        for (int t = 0; t < T; ++t)
            if (s->bounded[t] && s->nus[t]) {
                if (!p->u_lb || !p->u_ub)
                    return RH5_SOLVER_EPROBLEM;
                memcpy(s->lb + s->offset[t], p->u_lb + s->offset[t], sizeof(double) * (size_t)s->nus[t]);
                memcpy(s->ub + s->offset[t], p->u_ub + s->offset[t], sizeof(double) * (size_t)s->nus[t]);
            }
    } else {
        s->bounded = NULL;
    }
    if (!all_finite(s->nx, p->x0))
        return RH5_SOLVER_EINPUT;
    memcpy(s->x0, p->x0, sizeof(double) * (size_t)s->nx);
    s->status = RH5_SOLVER_MAX_ITER;
    s->failed_knot = -1;
    s->cost = s->stop = s->gap_norm = NAN;
    rh5_solver_warm_start(s, NULL, NULL, 0);
    if (out)
        *out = s;
    return 0;
}

static int check_settings(const rh5_settings *settings)
{
    return !settings || settings->n_alphas < 1 || settings->n_alphas > RH5_MAX_ALPHAS ||
           settings->qp_n_alphas < 1 || settings->qp_n_alphas > RH5_MAX_ALPHAS ||
           (settings->line_search != RH5_LINE_SEARCH_BACKTRACKING &&
            settings->line_search != RH5_LINE_SEARCH_INTERPOLATING);
}

int rh5_solver_init(void *mem, int64_t bytes, const rh5_problem *p, const rh5_settings *settings,
                    rh5_solver **out)
{
    if (out)
        *out = NULL;
    const int bad = check_problem(p);
    if (bad)
        return bad;
    if (check_settings(settings))
        return RH5_SOLVER_EPROBLEM;
    const int64_t need = rh5_solver_workspace_size(p);
    if (!mem || ((uintptr_t)mem % 8) != 0 || bytes < need)
        return RH5_SOLVER_EWORKSPACE;
    char *base = rh5_arena_align(mem);
    return setup(base, bytes - (int64_t)(base - (char *)mem), p, settings, 0, out);
}

int rh5_solver_retarget(rh5_solver *s, const rh5_problem *p)
{
    if (!s)
        return RH5_SOLVER_EINPUT;
    const int bad = check_problem(p);
    if (bad)
        return bad;
    if (rh5_solver_workspace_size(p) - 64 > s->bytes)
        return RH5_SOLVER_EWORKSPACE;
    const rh5_settings settings = s->settings_given;
    return setup((char *)s, s->bytes, p, &settings, 1, NULL);
}

int rh5_solver_values_reused(const rh5_solver *s) { return s->values_reused; }

int rh5_solver_derivatives_reused(const rh5_solver *s) { return s->derivatives_reused; }

int rh5_solver_backward_reused(const rh5_solver *s) { return s->backward_reused; }

int rh5_solver_set_x0(rh5_solver *s, const double *x0)
{
    if (!x0 || !all_finite(s->nx, x0))
        return RH5_SOLVER_EINPUT;
    memcpy(s->x0, x0, sizeof(double) * (size_t)s->nx);
    return 0;
}

int rh5_solver_set_params(rh5_solver *s, int t, const double *p)
{
    if (t < 0 || t > s->T)
        return RH5_SOLVER_EINPUT;
    const int n = s->problem.structures[s->problem.structure_of[t]].n_params;
    if (n == 0)
        return 0;
    if (!p || !all_finite(n, p))
        return RH5_SOLVER_EINPUT;
    memcpy((double *)s->param_p[t], p, sizeof(double) * (size_t)n);
    s->values_valid = 0;
    return 0;
}

int rh5_solver_warm_start(rh5_solver *s, const double *xs, const double *us, int is_feasible)
{
    const int T = s->T, nx = s->nx;
    if ((xs && !all_finite((T + 1) * nx, xs)) || (us && !all_finite(s->nu_total, us)))
        return RH5_SOLVER_EINPUT;
    for (int t = 0; t <= T; ++t)
        memcpy(s->xs + (ptrdiff_t)t * nx, xs ? xs + (ptrdiff_t)t * nx : s->x0,
               sizeof(double) * (size_t)nx);
    if (us)
        memcpy(s->us, us, sizeof(double) * (size_t)s->nu_total);
    else
        memset(s->us, 0, sizeof(double) * (size_t)s->nu_total);
    s->is_feasible = is_feasible != 0;
    s->values_valid = 0;
    return 0;
}

/* ------------------------------------------------------------------ passes */

static int call(const rh5_function *f, rh5_solver *s)
{
    return f->fn(s->arg, s->resw, s->iw, s->w, 0);
}

/* Values of every knot at (xs, us) into vals; 0 or RH5_SOLVER_FUNCTION. */
static int calc_values(rh5_solver *s, const double *xs, const double *us, uintptr_t *res)
{
    for (int t = 0; t <= s->T; ++t) {
        const rh5_structure *S = s->problem.structures + s->problem.structure_of[t];
        s->arg[0] = xs + (ptrdiff_t)t * s->nx;
        s->arg[1] = us + s->offset[t];
        s->arg[2] = (const double *)s->param_p[t];
        for (int i = 0; i < 5; ++i)
            s->resw[i] = (double *)res[5 * t + i];
        if (call(&S->calc, s)) {
            s->failed_knot = t;
            return RH5_SOLVER_FUNCTION;
        }
    }
    return 0;
}

/* calc_values of (s->xs, s->us) into s->vals, each knot's values taken from the memo where
   it holds them (see "values kept"); the count of those in s->values_reused. */
static int calc_values_reusing(rh5_solver *s)
{
    const memo_head *h = memo_of(s);
    const char *from = (const char *)memo_first(s->memo);
    int64_t next = 0, at = -1;
    int reused = 0;
    for (int t = 0; t <= s->T; ++t) {
        const rh5_structure *S = s->problem.structures + s->problem.structure_of[t];
        const memo_entry *e = memo_find(s, t, from, next, h->count, &at);
        if (e) {
            const double *v = (const double *)((const char *)e + sizeof(memo_entry)) + s->nx +
                              e->nu + e->np;
            memcpy(s->vals + s->val_offset[t], v, sizeof(double) * (size_t)e->nv);
            from = (const char *)e + entry_size(e, s->nx);
            next = at + 1;
            ++reused;
            continue;
        }
        s->arg[0] = s->xs + (ptrdiff_t)t * s->nx;
        s->arg[1] = s->us + s->offset[t];
        s->arg[2] = (const double *)s->param_p[t];
        for (int i = 0; i < 5; ++i)
            s->resw[i] = (double *)s->res[5 * t + i];
        if (call(&S->calc, s)) {
            s->failed_knot = t;
            return RH5_SOLVER_FUNCTION;
        }
    }
    s->values_reused = reused;
    return 0;
}

/* max |x1 ⊖ x0| after writing it to out (ndx). */
static int difference(rh5_solver *s, const double *x0, const double *x1, double *out,
                      double *norm)
{
    s->arg[0] = x0;
    s->arg[1] = x1;
    s->resw[0] = out;
    if (call(&s->problem.difference, s))
        return RH5_SOLVER_FUNCTION;
    double m = 0.0;
    for (int i = 0; i < s->ndx; ++i) {
        const double a = fabs(out[i]);
        m = a > m || a != a ? a : m; /* NaN propagates, as numpy's max */
    }
    *norm = m;
    return 0;
}

/* Whether Lz, Lzz and the factors of Fz (so Fz itself) are finite at every knot. */
static int derivatives_finite(const rh5_solver *s)
{
    const int nv = s->ndx / 2;
    for (int t = 0; t <= s->T; ++t) {
        const int nz = s->nz[t];
        if (!all_finite(nz, s->Lz_p[t]) || !all_finite(nz * nz, s->Lzz_p[t]))
            return 0;
        if (t < s->T) {
            const rh5_transition *tr = s->tr + t;
            if (!all_finite(nv * nz, tr->D) || (tr->Jq && !all_finite(nv * nv, tr->Jq)) ||
                (tr->Jv && !all_finite(nv * nv, tr->Jv)))
                return 0;
        }
    }
    return 1;
}

/* Knot t's derivatives: Fz's factors (s->tr[t]), Lz, Lzz (the knot-function boundary,
 * rh5_knot_calc_diff_factored), on the work memory of one lane; 0, RH5_SOLVER_FUNCTION or
 * RH5_SOLVER_ASSEMBLY. The factors, not Fz: the backward pass's products run on them at
 * about half the arithmetic of the dense Fz' Vxx Fz (rh5_backward_pass_factored), and Fz
 * is never formed. */
static int diff_knot(rh5_solver *s, int t, knot_scratch *L)
{
    const rh5_structure *S = s->problem.structures + s->problem.structure_of[t];
    const rh5_transition *tr = t < s->T ? s->tr + t : NULL;
    const int st = rh5_knot_calc_diff_factored(
        S, s->nx, s->xs + (ptrdiff_t)t * s->nx, s->us + s->offset[t],
        (const double *)s->param_p[t], s->vals + s->val_offset[t],
        tr ? (double *)tr->D : NULL, tr ? (double *)tr->Jq : NULL, tr ? (double *)tr->Jv : NULL,
        (double *)s->Lz_p[t], (double *)s->Lzz_p[t], L->arg, L->resw, L->iw, L->w, L->blocks,
        L->asm_work, L->asm_iwork, L->filled == S);
    L->filled = st == 1 ? NULL : S; /* a failed diff may have left any entry */
    return st == 1 ? RH5_SOLVER_FUNCTION : st == 2 ? RH5_SOLVER_ASSEMBLY : 0;
}

/* ------------------------------------------------------------------ derivatives prepared
 *
 * rh5_solver_prepare differentiates knots 1..T at the solver's (xs, us) and parameters
 * ahead of the solve that will start there, and keeps each knot's inputs (x, u,
 * parameters) beside its derivatives (prep_*). The next solve's first calc_diff skips a
 * knot whose derivatives were prepared at the same inputs bit for bit, as the same
 * compiled function at the same inputs gives the same bits: an MPC prepares the next window
 * from the shifted warm start while the policy of the last one runs (the preparation phase
 * of a real-time iteration); once the measured state arrives, only knot 0 (its state is the
 * measurement) and any knot whose inputs changed are differentiated. Every calc_diff
 * forgets what was prepared (it overwrites the derivatives of the knots it computes), and so
 * do init and retarget (the layout moves). Nothing is reused without the full comparison,
 * so the iterates are those of a solve without preparation. */

static int prepared_at_inputs(const rh5_solver *s, int t)
{
    if (!s->prep_ok[t])
        return 0;
    const int nx = s->nx, nu = s->nus[t];
    const rh5_structure *S = s->problem.structures + s->problem.structure_of[t];
    const ptrdiff_t po = (const double *)s->param_p[t] - s->param_store;
    return memcmp(s->prep_x + (ptrdiff_t)t * nx, s->xs + (ptrdiff_t)t * nx,
                  sizeof(double) * (size_t)nx) == 0 &&
           memcmp(s->prep_u + s->offset[t], s->us + s->offset[t], sizeof(double) * (size_t)nu) == 0 &&
           memcmp(s->prep_p + po, (const double *)s->param_p[t],
                  sizeof(double) * (size_t)S->n_params) == 0;
}

static void keep_prepared_inputs(rh5_solver *s, int t)
{
    const int nx = s->nx;
    const rh5_structure *S = s->problem.structures + s->problem.structure_of[t];
    const ptrdiff_t po = (const double *)s->param_p[t] - s->param_store;
    memcpy(s->prep_x + (ptrdiff_t)t * nx, s->xs + (ptrdiff_t)t * nx, sizeof(double) * (size_t)nx);
    memcpy(s->prep_u + s->offset[t], s->us + s->offset[t], sizeof(double) * (size_t)s->nus[t]);
    memcpy(s->prep_p + po, (const double *)s->param_p[t], sizeof(double) * (size_t)S->n_params);
    s->prep_ok[t] = 1;
}

/* One lane's share of the knots from `first`: lane, lane + step, ... (those at or after
 * first); with `reuse`, a knot prepared at its inputs is skipped (counted in `reused`);
 * stops at its first failure. */
typedef struct {
    rh5_solver *s;
    int lane, step, first, reuse, status, failed, reused;
} diff_job;

static void *run_job(void *arg)
{
    diff_job *j = (diff_job *)arg;
    j->status = 0;
    j->failed = -1;
    j->reused = 0;
    for (int t = j->lane; t <= j->s->T; t += j->step) {
        if (t < j->first)
            continue;
        if (j->reuse && prepared_at_inputs(j->s, t)) {
            ++j->reused;
            continue;
        }
        const int st = diff_knot(j->s, t, &j->s->lane[j->lane]);
        if (st) {
            j->status = st;
            j->failed = t;
            break;
        }
    }
    return NULL;
}

/* Lane 0 on the calling thread, lane 1 (if any) on a thread of its own; a thread that
 * cannot be started runs its lane here after lane 0. */
static void run_lanes(diff_job *jobs, int lanes)
{
#ifdef RH5_THREADS
    if (lanes > 1) {
        pthread_t thread;
        const int started = pthread_create(&thread, NULL, run_job, &jobs[1]) == 0;
        run_job(&jobs[0]);
        if (started)
            pthread_join(thread, NULL);
        else
            run_job(&jobs[1]);
        return;
    }
#endif
    for (int l = 0; l < lanes; ++l)
        run_job(&jobs[l]);
}

/* The derivatives of knots first..T in s->lanes lanes (with reuse, those prepared at their
   inputs kept: s->derivatives_reused counts them); 0 or a status (s->failed_knot set). */
static int differentiate(rh5_solver *s, int first, int reuse)
{
    diff_job jobs[RH5_MAX_LANES];
    for (int l = 0; l < s->lanes; ++l) {
        jobs[l].s = s;
        jobs[l].lane = l;
        jobs[l].step = s->lanes;
        jobs[l].first = first;
        jobs[l].reuse = reuse;
    }
    run_lanes(jobs, s->lanes);
    int status = 0, failed = -1, reused = 0;
    for (int l = 0; l < s->lanes; ++l) {
        reused += jobs[l].reused;
        if (jobs[l].status && (failed < 0 || jobs[l].failed < failed)) {
            status = jobs[l].status;
            failed = jobs[l].failed;
        }
    }
    if (reuse)
        s->derivatives_reused += reused; /* after the first pass of a solve: 0 */
    if (status)
        s->failed_knot = failed;
    return status;
}

/* DDP.calc_diff: derivatives and gaps at (xs, us). Returns 0 or a status. */
static int calc_diff(rh5_solver *s)
{
    const int T = s->T, nx = s->nx, ndx = s->ndx;
    if (!s->values_valid) {
        const int st = s->memo_unread ? calc_values_reusing(s) : calc_values(s, s->xs, s->us, s->res);
        s->memo_unread = 0;
        if (st)
            return st;
        s->values_valid = 1;
    }
    double cost = 0.0, gap = 0.0, g;
    for (int t = 0; t <= T; ++t)
        cost += s->vals[s->val_offset[t] + nx];
    if (difference(s, s->xs, s->x0, s->fs, &gap))
        return RH5_SOLVER_FUNCTION;
    for (int t = 0; t < T; ++t) {
        if (difference(s, s->xs + (ptrdiff_t)(t + 1) * nx, s->vals + s->val_offset[t],
                       s->fs + (ptrdiff_t)(t + 1) * ndx, &g))
            return RH5_SOLVER_FUNCTION;
        gap = g > gap || g != g ? g : gap;
    }
    if (!(isfinite(cost) && isfinite(gap))) {
        s->failed_knot = -1;
        return RH5_SOLVER_NAN;
    }
    /* derivative blocks and their assembly, knot by knot, in s->lanes lanes; those
       prepared at their inputs are kept (then forgotten: the others are overwritten) */
    const int status = differentiate(s, 0, 1);
    memset(s->prep_ok, 0, (size_t)s->T + 1);
    if (status)
        return status;
    s->cost = cost;
    s->gap_norm = gap;
    return 0;
}

/* The box QP's warm start as it was before a tail was prepared over it (see k_stash). */
static void restore_k(rh5_solver *s)
{
    if (s->bw_stashed)
        memcpy(s->k, s->k_stash, sizeof(double) * (size_t)(s->nu_total > 0 ? s->nu_total : 1));
    s->bw_stashed = s->bw_prepared = 0;
}

/* Whether the box QP gives the gains of bounded knots in the next backward pass. */
static int box_gains(const rh5_solver *s)
{
    return s->bounded != NULL && (s->is_feasible || s->settings.box_qp_while_infeasible);
}

static int backward_part(rh5_solver *s, int part, double d[2], int *failed)
{
    const rh5_settings *c = &s->settings;
    const int box = box_gains(s);
    return rh5_backward_pass_factored_part(
        part, s->T, s->ndx, s->nus, s->tr, s->Lz_p, s->Lz_st, s->Lzz_p, s->Lzz_st, s->fs,
        !s->is_feasible, s->preg, s->Vx, s->Vxx, s->Q_p, s->q_p, s->K, s->k, s->Quuk,
        box ? s->bounded : NULL, box ? s->lb : NULL, box ? s->ub : NULL, box ? s->us : NULL,
        box ? c->qp_max_iter : 0, box ? c->qp_th_acceptstep : 0.0, box ? c->qp_th_grad : 0.0,
        box ? c->qp_reg : 0.0, box ? c->qp_alphas : NULL, box ? c->qp_n_alphas : 0, 1,
        s->bw_work, s->bw_iwork, d, failed);
}

int rh5_solver_prepare(rh5_solver *s, double init_reg)
{
    if (!s)
        return RH5_SOLVER_EINPUT;
    memset(s->prep_ok, 0, (size_t)s->T + 1);
    restore_k(s);
    if (!all_finite((s->T + 1) * s->nx, s->xs) || !all_finite(s->nu_total, s->us) ||
        !(init_reg < 0.0 || isfinite(init_reg)))
        return RH5_SOLVER_EINPUT;
    /* the values first (the derivatives' assembly reads them), from the memo where it holds
       them, as the solve's first values pass will; the solve computes them again */
    s->failed_knot = -1;
    int st = calc_values_reusing(s);
    s->values_valid = 0;
    if (!st)
        st = differentiate(s, 1, 0);
    if (st)
        return st; /* nothing kept: prep_ok was cleared above */
    for (int t = 1; t <= s->T; ++t)
        keep_prepared_inputs(s, t);
    if (s->T < 2)
        return 0;
    /* the backward pass's tail at the regularization the solve will start at: its inputs
       are those of knots 1..T and the gaps fs[2..T] (knots 1..T's values and states); the
       box QP's warm start k is kept for a solve that cannot take the tail */
    const int T = s->T, nx = s->nx, ndx = s->ndx;
    double g;
    for (int t = 2; t <= T; ++t)
        if (difference(s, s->xs + (ptrdiff_t)t * nx, s->vals + s->val_offset[t - 1],
                       s->fs + (ptrdiff_t)t * ndx, &g)) {
            memset(s->prep_ok, 0, (size_t)s->T + 1); /* nothing kept */
            return RH5_SOLVER_FUNCTION;
        }
    const double preg = s->preg, dreg = s->dreg;
    s->preg = s->dreg = init_reg < 0.0 ? s->settings.reg_min : init_reg;
    memcpy(s->k_stash, s->k, sizeof(double) * (size_t)(s->nu_total > 0 ? s->nu_total : 1));
    s->bw_stashed = 1;
    double d[2];
    int failed = -1;
    s->bw_prepared = backward_part(s, RH5_BACKWARD_TAIL, d, &failed) == RH5_OK;
    s->bw_preg = s->preg;
    s->bw_infeasible = !s->is_feasible;
    s->bw_box = box_gains(s);
    s->preg = preg;
    s->dreg = dreg;
    return 0;
}

static void increase_regularization(rh5_solver *s)
{
    double increased = s->preg * s->settings.reg_incfactor;
    if (increased == 0.0)
        increased = s->settings.reg_min > RH5_REG_RESTART ? s->settings.reg_min : RH5_REG_RESTART;
    s->preg = increased < s->settings.reg_max ? increased : s->settings.reg_max;
    s->dreg = s->preg;
}

static void decrease_regularization(rh5_solver *s)
{
    const double decreased = s->preg / s->settings.reg_decfactor;
    s->preg = decreased > s->settings.reg_min ? decreased : s->settings.reg_min;
    s->dreg = s->preg;
}

/* DDP._compute_direction: 0 or a status ending the solve. */
/* Monotonic seconds for the iteration log's pass times (0 without a clock). */
static double monotonic_seconds(void)
{
#ifndef RH5_NO_CLOCK
    struct timespec ts;
    if (clock_gettime(CLOCK_MONOTONIC, &ts) == 0)
        return (double)ts.tv_sec + 1e-9 * (double)ts.tv_nsec;
#endif
    return 0.0;
}

static int compute_direction(rh5_solver *s, int recalc, int *n_backward, double *dg, double *dq,
                             double *t_calc_diff, double *t_backward)
{
    const rh5_settings *c = &s->settings;
    for (;;) {
        if (recalc) {
            const double t0 = monotonic_seconds();
            const int st = calc_diff(s);
            *t_calc_diff += monotonic_seconds() - t0;
            if (st)
                return st;
            recalc = 0;
        }
        const double t0 = monotonic_seconds();
        ++*n_backward;
        /* a prepared tail serves the first backward pass of a solve whose knots 1..T took
           their derivatives from the preparation, at its regularization and flags */
        int part = RH5_BACKWARD_WHOLE;
        if (s->bw_stashed) {
            if (s->bw_prepared && s->derivatives_reused == s->T && s->preg == s->bw_preg &&
                s->bw_infeasible == !s->is_feasible && s->bw_box == box_gains(s)) {
                part = RH5_BACKWARD_HEAD;
                s->bw_stashed = s->bw_prepared = 0;
                s->backward_reused = 1;
            } else {
                restore_k(s);
            }
        }
        double d[2];
        int failed = -1;
        const int st = backward_part(s, part, d, &failed);
        *t_backward += monotonic_seconds() - t0;
        if (st == RH5_OK) {
            *dg = d[0];
            *dq = d[1];
            return 0;
        }
        if (!derivatives_finite(s)) {
            s->failed_knot = failed;
            return RH5_SOLVER_NAN;
        }
        increase_regularization(s);
        if (s->preg == c->reg_max)
            return RH5_SOLVER_REG_LIMIT;
    }
}

/* FDDP._accept: whether a trial of cost change dV (the model expected dV_exp, s->d0 its
   slope) is taken. */
static int accepts(const rh5_solver *s, double dV, double dV_exp)
{
    const rh5_settings *c = &s->settings;
    if (dV_exp >= 0.0)
        return fabs(s->d0) < c->th_grad || dV > c->th_acceptstep * dV_exp;
    return !s->is_feasible && dV > c->th_acceptnegstep * dV_exp;
}

/* DDP._next_step: the index of the step length to try after alphas[i] = alpha was rejected
 * with cost change dV (rolled: whether its rollout succeeded). Backtracking: i + 1.
 * Interpolating: the cost change as a quadratic in the step length through the model's slope
 * and the rejected trial, dV(a) ~ a d0 + q a^2 with q = (dV - alpha d0) / alpha^2, the
 * model's expectation a (d0 + a d1 / 2) kept; the first of alphas[i+1 .. i+SKIP] (the last
 * one) that the acceptance rule takes under it. Never skips after a failed rollout or a
 * non-finite fit. */
static int next_step(const rh5_solver *s, int i, double alpha, double dV, int rolled)
{
    const rh5_settings *c = &s->settings;
    if (c->line_search != RH5_LINE_SEARCH_INTERPOLATING || !rolled)
        return i + 1;
    const double d0 = s->d0, d1 = s->d1;
    const double q = (dV - alpha * d0) / (alpha * alpha);
    if (!isfinite(q))
        return i + 1;
    int last = i + RH5_INTERPOLATION_SKIP;
    if (last > c->n_alphas - 1)
        last = c->n_alphas - 1;
    int j = i + 1;
    for (; j < last; ++j) {
        const double a = c->alphas[j];
        if (accepts(s, a * d0 + q * a * a, a * (d0 + 0.5 * a * d1)))
            break;
    }
    return j;
}

/* DDP._line_search with FDDP's model and acceptance. Returns whether a step was taken. */
static int line_search(rh5_solver *s, double dg, double dq, int *n_forward, double *dV_out,
                       double *dV_exp_out)
{
    const rh5_settings *c = &s->settings;
    double dV = NAN, dV_exp = NAN;
    for (int i = 0; i < c->n_alphas;) {
        const double alpha = c->alphas[i];
        s->steplength = alpha;
        ++*n_forward;
        const int keep_gaps = !(s->is_feasible || alpha == 1.0);
        const int gap_dxs = !s->is_feasible;
        double cost_try = NAN;
        int failed = -1;
        const int rolled = rh5_rollout(
            s->T, s->nx, s->ndx, s->nus, s->x0, s->xs, s->us, s->k, s->K, s->fs, alpha,
            keep_gaps, s->bounded, s->lb, s->ub, s->fn, s->param_p, s->res_try, s->seen,
            s->seen, s->seen, (uintptr_t)s->problem.integrate.fn,
            (uintptr_t)s->problem.difference.fn, s->xs_try, s->us_try,
            gap_dxs ? s->dxs : NULL, s->arg, s->resw, s->iw, s->w, s->scratch, &cost_try,
            &failed);
        if (rolled != RH5_ROLL_OK) { /* as DDP._line_search: a failed trial is skipped */
            i = next_step(s, i, alpha, NAN, 0);
            continue;
        }
        const double dV_try = s->cost - cost_try;
        dV = dV_try;
        double dv = 0.0;
        if (!s->is_feasible)
            dv = rh5_gap_model(s->T, s->ndx, s->fs, s->Vxx, s->dxs, s->tmp);
        s->d0 = dg + dv;
        s->d1 = dq - 2.0 * dv;
        dV_exp = alpha * (s->d0 + 0.5 * alpha * s->d1);
        if (accepts(s, dV, dV_exp)) {
            s->was_feasible = s->is_feasible;
            s->is_feasible = s->was_feasible || alpha == 1.0;
            double *x = s->xs; s->xs = s->xs_try; s->xs_try = x;
            double *u = s->us; s->us = s->us_try; s->us_try = u;
            double *v = s->vals; s->vals = s->vals_try; s->vals_try = v;
            uintptr_t *r = s->res; s->res = s->res_try; s->res_try = r;
            s->values_valid = 1;
            s->cost = cost_try;
            *dV_out = dV;
            *dV_exp_out = dV_exp;
            return 1;
        }
        i = next_step(s, i, alpha, dV_try, 1);
    }
    *dV_out = dV;
    *dV_exp_out = dV_exp;
    return 0;
}

/* DDP._result: re-evaluate the returned trajectory (cost if none yet, gaps, finiteness). */
static void final_evaluation(rh5_solver *s)
{
    const int T = s->T, nx = s->nx, ndx = s->ndx;
    /* The values at (xs, us) are usually at hand already: those of the accepted trial's
     * rollout or of the last derivatives (the same compiled functions at the same points);
     * computing them again cost a pass over every knot (a sixth of a one-iteration MPC
     * update). */
    if (!s->values_valid) {
        if (calc_values(s, s->xs, s->us, s->res_try)) {
            if (s->status != RH5_SOLVER_NAN)
                s->status = RH5_SOLVER_FUNCTION;
            return;
        }
        double *v = s->vals; s->vals = s->vals_try; s->vals_try = v;
        uintptr_t *r = s->res; s->res = s->res_try; s->res_try = r;
        s->values_valid = 1;
    }
    double cost = 0.0, gap = 0.0, g;
    for (int t = 0; t <= T; ++t)
        cost += s->vals[s->val_offset[t] + nx];
    int bad = difference(s, s->xs, s->x0, s->tmp, &gap);
    for (int t = 0; t < T && !bad; ++t) {
        bad = difference(s, s->xs + (ptrdiff_t)(t + 1) * nx, s->vals + s->val_offset[t],
                         s->tmp, &g);
        gap = g > gap || g != g ? g : gap;
    }
    (void)ndx;
    s->gap_norm = bad ? NAN : gap;
    if (isnan(s->cost))
        s->cost = cost;
    if (s->status != RH5_SOLVER_NAN && !(isfinite(cost) && isfinite(s->gap_norm)))
        s->status = RH5_SOLVER_NAN;
}

int rh5_solver_solve(rh5_solver *s, int max_iter, double init_reg)
{
    const rh5_settings *c = &s->settings;
    if (!all_finite(s->nx, s->x0) || !all_finite((s->T + 1) * s->nx, s->xs) ||
        !all_finite(s->nu_total, s->us) || init_reg != init_reg) {
        s->status = RH5_SOLVER_EINPUT;
        s->iterations = 0;
        return s->status;
    }
    s->was_feasible = 0;
    s->preg = s->dreg = init_reg < 0.0 ? c->reg_min : init_reg;
    s->d0 = s->d1 = 0.0;
    s->stop = s->cost = s->gap_norm = NAN;
    s->steplength = 0.0;
    s->iterations = 0;
    s->failed_knot = -1;
    s->status = RH5_SOLVER_MAX_ITER;
    s->values_valid = 0;
    s->values_reused = 0;
    s->derivatives_reused = 0;
    s->backward_reused = 0;
    s->memo_unread = 1;
    int recalc = 1;
    for (int it = 0; it < max_iter; ++it) {
        int n_backward = 0, n_forward = 0, accepted = 0;
        double dg = 0.0, dq = 0.0, dV = NAN, dV_exp = NAN;
        double t_calc_diff = 0.0, t_backward = 0.0, t_forward = 0.0;
        int failure = compute_direction(s, recalc, &n_backward, &dg, &dq, &t_calc_diff,
                                        &t_backward);
        if (!failure && !(isfinite(dg) && isfinite(dq)))
            failure = RH5_SOLVER_NAN;
        if (!failure) {
            const double t0 = monotonic_seconds();
            accepted = line_search(s, dg, dq, &n_forward, &dV, &dV_exp);
            t_forward = monotonic_seconds() - t0;
            recalc = accepted;
            if (s->steplength > c->th_stepdec)
                decrease_regularization(s);
            if (s->steplength <= c->th_stepinc) {
                increase_regularization(s);
                if (s->preg == c->reg_max)
                    failure = RH5_SOLVER_REG_LIMIT;
            }
        }
        if (failure) {
            s->status = failure;
            break;
        }
        s->stop = fabs(s->d0 + 0.5 * s->d1);
        if (it < s->log_capacity)
            s->log[it] = (rh5_iteration){
                .cost = s->cost, .stop = s->stop, .steplength = s->steplength, .preg = s->preg,
                .dreg = s->dreg, .gap_norm = s->gap_norm, .d0 = s->d0, .d1 = s->d1, .dV = dV,
                .dV_expected = dV_exp, .t_calc_diff = t_calc_diff, .t_backward = t_backward,
                .t_forward = t_forward, .accepted = accepted, .is_feasible = s->is_feasible,
                .n_backward = n_backward, .n_forward = n_forward};
        s->iterations = it + 1;
        if (s->was_feasible && s->stop < c->th_stop) {
            s->status = RH5_SOLVER_CONVERGED;
            break;
        }
    }
    final_evaluation(s);
    s->memo_unread = 0;
    if (s->status == RH5_SOLVER_CONVERGED || s->status == RH5_SOLVER_MAX_ITER ||
        s->status == RH5_SOLVER_REG_LIMIT)
        memo_store(s);
    else
        memo_of(s)->count = memo_of(s)->used = 0;
    return s->status;
}

void rh5_solver_result(const rh5_solver *s, rh5_result *out)
{
    *out = (rh5_result){.status = s->status, .iterations = s->iterations,
                        .is_feasible = s->is_feasible, .failed_knot = s->failed_knot,
                        .cost = s->cost, .stop = s->stop, .gap_norm = s->gap_norm};
}

const double *rh5_solver_xs(const rh5_solver *s) { return s->xs; }
const double *rh5_solver_us(const rh5_solver *s) { return s->us; }
const rh5_iteration *rh5_solver_log(const rh5_solver *s) { return s->log; }
const double *rh5_solver_Vx(const rh5_solver *s) { return s->Vx; }
const double *rh5_solver_Vxx(const rh5_solver *s) { return s->Vxx; }
const double *rh5_solver_K(const rh5_solver *s) { return s->K; }
const double *rh5_solver_k(const rh5_solver *s) { return s->k; }

const double *rh5_solver_forces(const rh5_solver *s, int t)
{
    if (t < 0 || t > s->T)
        return NULL;
    const rh5_structure *S = s->problem.structures + s->problem.structure_of[t];
    return s->vals + s->val_offset[t] + rh5_knot_forces_offset(S, s->nx);
}

/* ------------------------------------------------------------------ for outer loops */

const double *rh5_solver_params(const rh5_solver *s, int t)
{
    if (t < 0 || t > s->T)
        return NULL;
    return (const double *)s->param_p[t];
}

int rh5_solver_set_stop(rh5_solver *s, double th_stop)
{
    if (!(th_stop >= 0.0) || !isfinite(th_stop))
        return RH5_SOLVER_EINPUT;
    s->settings.th_stop = th_stop;
    return 0;
}

void rh5_solver_clear_policy(rh5_solver *s)
{
    const int64_t nu1 = s->nu_total > 0 ? s->nu_total : 1;
    memset(s->K, 0, sizeof(double) * (size_t)(nu1 * s->ndx));
    memset(s->k, 0, sizeof(double) * (size_t)nu1);
    s->bw_stashed = s->bw_prepared = 0; /* the warm start is 0 now, prepared or not */
}
