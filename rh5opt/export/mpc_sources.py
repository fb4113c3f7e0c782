"""The fixed C sources of the exported MPC library (``rh5opt export-c CASE --mpc``,
:mod:`rh5opt.export.c_mpc`): the API half of ``rh5_mpc.h`` (the case's constants come
first, generated), the internal data header, the controller ``rh5_mpc.c``, the example
``mpc_replay.c`` and the allocation counter ``alloc_count.c`` of ``make check``. Kept as
text here (as the offline export's ``main.c``) so that the package ships them as code."""

from __future__ import annotations

API_H = r"""/* ---- The API (the same for every case; the constants above are this case's).
 *
 * A context follows one plan: the plan's states, controls and knot times, the parameter
 * rows of its knots, the cost-to-go terminal of every window end, the knot functions and
 * the solver settings are data of this library (rh5_mpc_data.c). A receding-horizon
 * update solves the window of plan knots k0 .. k0+n-1 (k0 the knot whose start time is
 * nearest to t, the first on a tie; n the knots spanning RH5_MPC_HORIZON_S) ended by the
 * plan's cost-to-go at k0+n, from the measured state, warm-started by the last solution
 * shifted by plan knot (the plan where it does not reach), with the runtime's box-FDDP
 * (rh5_solver_*, rh5_runtime.h): RH5_MPC_MAX_ITER iterations, regularization from reg_min,
 * the warm start taken as infeasible (the settings of rh5_mpc_solver_settings, e.g.
 * box_qp_while_infeasible as exported). This is rh5opt.mpc.controller.MPCController's
 * update, solve for solve.
 *
 * Memory and threads: rh5_mpc_create reserves everything (malloc once, or the caller's
 * buffer of rh5_mpc_memory_size() bytes, 8-byte aligned); after it no function of this
 * library allocates, does I/O or touches global state (the data are const). One context
 * per thread; two contexts are independent.
 *
 * Time: seconds on the plan's clock (its first knot at RH5_MPC_T0). State x: RH5_MPC_NX
 * doubles (q: base position, base quaternion x y z w, the plan's joints; then v: base
 * twist in the base frame, joint velocities), as Pinocchio orders them. Torques tau:
 * RH5_MPC_NU doubles, the plan's actuated joints in order.
 *
 * The law between updates (rh5opt.mpc.policy): u(t) = u*_i - K_i (x ⊖ x*(t)) with the
 * window solve's gains, or, where the case asks for [mpc] feedback = "pd"
 * (RH5_MPC_FEEDBACK_PD 1), joint PD around the update's reference: u(t) = u*_i - kp dq -
 * kd dv, dq and dv the joints' entries of x ⊖ x*(t) (the base's are not fed back), kp and
 * kd per joint as exported (rh5_mpc_pd_kp, rh5_mpc_pd_kd in rh5_mpc_data.c); and
 * x*(t) = x*_i ⊕ s (x*_{i+1} ⊖ x*_i), s = (t - t_i)/dt_i clipped to [0, 1], i the running
 * knot of the solution in force whose interval holds t; impulse knots are never applied
 * (the running knot after one applies from the impulse time on); before the first running
 * knot the first applies (s = 0), past the horizon the last (s = 1).
 *
 * Scheduling (rh5opt.mpc.controller): the first update after create/reset is in force at
 * once; later ones become pending and take effect at their activation time, by default
 * t + RH5_MPC_STEP_S (the next 1 ms step; rh5_mpc_defer sets a later one, e.g. t plus the
 * solve time rounded up to the step). rh5_mpc_update_due(t) says when the next update is
 * due: none pending and t at or after the first tick n / RH5_MPC_RATE_HZ at or after the
 * last activation time.
 *
 * Preparation (a real-time iteration's preparation phase): rh5_mpc_prepare, called after
 * an update while its policy runs, places the window of the next due update and
 * differentiates its knots 1..n at the warm start that update will make
 * (rh5_solver_prepare); the update then differentiates knot 0 (the measured state) and any
 * knot whose inputs differ by then, bit for bit the update without preparation, in less
 * time (J2: the derivatives of 60 knots). Optional: an update never needs it.
 */
#define RH5_MPC_ABI_VERSION 4 /* 2: rh5_mpc_info.accepted; 3: rh5_mpc_prepare;
                                 4: rh5_mpc_info.prepared_backward */

enum {
    RH5_MPC_OK = 0,
    RH5_MPC_ENAN = -1,      /* t or x holds NaN or infinity */
    RH5_MPC_ESTATE = -2,    /* x is not a state: its base quaternion's norm is not 1 (1e-6) */
    RH5_MPC_EFACTOR = -3,   /* the solve failed: a factorization (KKT assembly), a knot
                               function's error or non-finite values; nothing changes */
    RH5_MPC_ETIME = -4,     /* t outside the motion: before its first knot by more than half
                               a knot, after its last, or no horizon fits from knot k0 */
    RH5_MPC_ENOPOLICY = -5, /* rh5_mpc_policy before a successful update */
    RH5_MPC_EARG = -6,      /* a NULL pointer, a buffer too small or misaligned, an
                               activation time before the update's measurement */
    RH5_MPC_ECASE = -7,     /* rh5_mpc_create: the expected case digest is not this one's */
    RH5_MPC_ENOMEM = -8     /* rh5_mpc_create could not reserve its memory */
};

typedef struct rh5_mpc rh5_mpc;

/* What the last update did. */
typedef struct {
    int status;          /* its RH5_MPC_* code */
    int solver_status;   /* rh5_solver_solve's RH5_SOLVER_* code */
    int k0, knots;       /* the window: first plan knot, knots with dynamics */
    int iterations;
    int reinitialized;   /* 1 if the solver was re-initialized (a new structure sequence) */
    double t, active_from, cost, stop;
    int accepted;        /* iterations that accepted a line-search step (0: every step was
                            rejected, the solution is the warm start with the new gains) */
    int prepared;        /* knots whose derivatives came from rh5_mpc_prepare (ABI 3) */
    int prepared_backward; /* 1 if the backward pass over knots 1..N came from it (ABI 4):
                              the update computed knot 0's step alone */
} rh5_mpc_info;

int rh5_mpc_abi_version(void);                 /* RH5_MPC_ABI_VERSION */
const char *rh5_mpc_case_digest(void);         /* RH5_MPC_CASE_DIGEST */
const char *rh5_mpc_case_name(void);           /* RH5_MPC_CASE */
const char *rh5_mpc_status_message(int status);
int64_t rh5_mpc_memory_size(void);             /* bytes of one context */
/* expected_digest: NULL, or the digest the caller was built for (RH5_MPC_CASE_DIGEST of
 * its header): another one gives RH5_MPC_ECASE. buffer NULL: the context mallocs its
 * memory (freed by destroy); else buffer of `bytes` >= rh5_mpc_memory_size(), 8-byte
 * aligned, the caller's until destroy. */
int rh5_mpc_create(const char *expected_digest, void *buffer, int64_t bytes, rh5_mpc **ctx);
void rh5_mpc_destroy(rh5_mpc *ctx);
void rh5_mpc_reset(rh5_mpc *ctx);              /* forget every solution: as created */
/* One receding-horizon solve from x measured at t; first activates a pending solution
 * whose time has come. RH5_MPC_OK: the solution is in force (first) or pending. */
int rh5_mpc_update(rh5_mpc *ctx, double t, const double *x);
/* The pending solution of the last update takes effect at active_from (>= its t). */
int rh5_mpc_defer(rh5_mpc *ctx, double active_from);
/* 1 if an update is due at t (after activating a pending solution whose time has come),
 * 0 if not, a negative code for a bad t. */
int rh5_mpc_update_due(rh5_mpc *ctx, double t);
/* tau = the law at (t, x) of the solution in force (a pending one whose time has come is
 * activated first); x_ref (NULL: not wanted) = x*(t), RH5_MPC_NX doubles. */
int rh5_mpc_policy(rh5_mpc *ctx, double t, const double *x, double *tau, double *x_ref);
void rh5_mpc_last_update(const rh5_mpc *ctx, rh5_mpc_info *info);
/* Prepare the next due update (see "Preparation"): RH5_MPC_OK, RH5_MPC_ENOPOLICY before a
 * successful update, RH5_MPC_ETIME if no window fits at the next update's time (nothing is
 * prepared; the update will say so), RH5_MPC_EFACTOR if a knot function failed (nothing
 * kept). It changes nothing the update, the law or the schedule read but the solver's
 * workspace. */
int rh5_mpc_prepare(rh5_mpc *ctx);

#ifdef __cplusplus
}
#endif
#endif
"""

DATA_H = r"""/* rh5_mpc_data.h: the plan and the window's knot structures as data (rh5_mpc_data.c,
 * generated by `rh5opt export-c --mpc`), read by rh5_mpc.c. Internal: not part of the API. */
#ifndef RH5_MPC_DATA_H
#define RH5_MPC_DATA_H

#include "rh5_mpc.h"

/* the plan's structures, then the window terminal's (the cost-to-go), last */
extern const rh5_structure rh5_mpc_structures[RH5_MPC_N_STRUCTURES];
extern const int rh5_mpc_structure_of[RH5_MPC_T];        /* plan knot -> structure */
extern const double *const rh5_mpc_params[RH5_MPC_T];    /* plan knot -> parameter row */
extern const double *const rh5_mpc_ends[RH5_MPC_T + 1];  /* window end -> terminal row */
extern const double rh5_mpc_xs[(RH5_MPC_T + 1) * RH5_MPC_NX];
extern const double rh5_mpc_us[RH5_MPC_NU_PLAN > 0 ? RH5_MPC_NU_PLAN : 1];  /* packed */
extern const int rh5_mpc_u_offset[RH5_MPC_T + 1];
extern const int rh5_mpc_nus[RH5_MPC_T];
extern const double rh5_mpc_times[RH5_MPC_T + 1];
extern const double rh5_mpc_dts[RH5_MPC_T];              /* 0: impulse knot */
extern const unsigned char rh5_mpc_bounded[RH5_MPC_T];
extern const double rh5_mpc_u_lb[RH5_MPC_NU_PLAN > 0 ? RH5_MPC_NU_PLAN : 1];
extern const double rh5_mpc_u_ub[RH5_MPC_NU_PLAN > 0 ? RH5_MPC_NU_PLAN : 1];
extern const rh5_function rh5_mpc_integrate;   /* (x, dx) -> x ⊕ dx */
extern const rh5_function rh5_mpc_difference;  /* (x0, x1) -> x1 ⊖ x0 */
void rh5_mpc_solver_settings(rh5_settings *settings);
#if RH5_MPC_FEEDBACK_PD
/* the joint PD gains of [mpc] feedback = "pd", per torque (N·m/rad, N·m·s/rad) */
extern const double rh5_mpc_pd_kp[RH5_MPC_NU];
extern const double rh5_mpc_pd_kd[RH5_MPC_NU];
#endif

#endif
"""

MPC_C = r"""/* rh5_mpc.c: the receding-horizon controller of rh5_mpc.h over the runtime's box-FDDP.
 * The reference is rh5opt.mpc.controller.MPCController, rh5opt.mpc.horizon.HorizonProblem
 * (window, warm start) and rh5opt.mpc.policy.Policy (the law); same order of operations. */
#include <math.h>
#include <stdlib.h>
#include <string.h>

#include "rh5_mpc_data.h"

#define NX RH5_MPC_NX
#define NDX RH5_MPC_NDX
#define NMAX RH5_MPC_MAX_KNOTS
#define NU_WINDOW (NMAX * RH5_MPC_NU > 0 ? NMAX * RH5_MPC_NU : 1)
#define TERMINAL (RH5_MPC_N_STRUCTURES - 1)

typedef struct {
    int valid, k0, n;
    double active_from;
    double *xs;   /* [(NMAX + 1) NX] */
    double *us;   /* [NU_WINDOW] packed */
    double *K;    /* [NU_WINDOW NDX] packed, row-major nu x ndx per knot */
    int *offset;  /* [NMAX + 1] control offsets */
} solution;

struct rh5_mpc {
    void *owned;                /* what create malloc'ed, or NULL */
    void *workspace;
    int64_t workspace_bytes;
    rh5_solver *solver;
    rh5_settings settings;
    rh5_problem problem;        /* the current window (its arrays below) */
    int initialized, window_n;  /* the structure sequence the solver was made for */
    int *sequence;              /* [NMAX + 1] */
    int *w_structure_of;        /* [NMAX + 1] */
    const double **w_params;    /* [NMAX + 1] */
    unsigned char *w_bounded;   /* [NMAX] */
    double *w_lb, *w_ub;        /* [NU_WINDOW] */
    double *x0, *xs_guess, *us_guess;
    solution slots[2];
    int current, pending;       /* slot indices, -1: none */
    int last_slot;              /* the slot of the last successful solve, -1: none */
    double next_update, last_t;
    int updated;                /* an update was made since create/reset */
    rh5_mpc_info info;
    /* the manifold functions' work */
    const double **arg;
    double **res;
    rh5_casadi_int *iw;
    double *w, *dx, *dx2, *xr;
};

/* ------------------------------------------------------------------ memory */
typedef struct {
    char *base;
    int64_t used;
} arena;

static void *take(arena *a, int64_t bytes)
{
    void *p = a->base ? a->base + a->used : NULL;
    a->used += (bytes + 15) / 16 * 16;
    return p;
}

static int64_t max64(int64_t a, int64_t b) { return a > b ? a : b; }

/* knots with dynamics from k0 spanning the horizon, 0 if the plan ends before it
   (MPCPlan.knots_for) */
static int knots_for(int k0)
{
    double total = 0.0;
    int k = k0;
    while (k < RH5_MPC_T && total < RH5_MPC_HORIZON_S - 1e-9) {
        total += rh5_mpc_dts[k];
        ++k;
    }
    return total < RH5_MPC_HORIZON_S - 1e-9 ? 0 : k - k0;
}

/* the window's problem arrays at (k0, n); the solver reads them */
static void fill_window(rh5_mpc *c, int k0, int n)
{
    int o = 0;
    for (int i = 0; i < n; ++i) {
        const int k = k0 + i, nu = rh5_mpc_nus[k];
        c->w_structure_of[i] = rh5_mpc_structure_of[k];
        c->w_params[i] = rh5_mpc_params[k];
        c->w_bounded[i] = rh5_mpc_bounded[k];
        for (int j = 0; j < nu; ++j) {
            c->w_lb[o + j] = rh5_mpc_bounded[k] ? rh5_mpc_u_lb[rh5_mpc_u_offset[k] + j] : 0.0;
            c->w_ub[o + j] = rh5_mpc_bounded[k] ? rh5_mpc_u_ub[rh5_mpc_u_offset[k] + j] : 0.0;
        }
        o += nu;
    }
    c->w_structure_of[n] = TERMINAL;
    c->w_params[n] = rh5_mpc_ends[k0 + n];
    rh5_problem *p = &c->problem;
    p->T = n;
    p->nx = NX;
    p->ndx = NDX;
    p->n_structures = RH5_MPC_N_STRUCTURES;
    p->structures = rh5_mpc_structures;
    p->structure_of = c->w_structure_of;
    p->params = c->w_params;
    p->integrate = rh5_mpc_integrate;
    p->difference = rh5_mpc_difference;
    p->x0 = c->x0;
    p->bounded = c->w_bounded;
    p->u_lb = c->w_lb;
    p->u_ub = c->w_ub;
    p->log_capacity = RH5_MPC_LOG_CAPACITY;
    p->threads = 1;
}

static int64_t function_work(const rh5_function *f, int which)
{
    return which == 0 ? f->sz_arg : which == 1 ? f->sz_res : which == 2 ? f->sz_iw : f->sz_w;
}

static int64_t layout(arena *a, rh5_mpc *c, int64_t workspace)
{
/* count elements of type for the context's field (assigned when laying out for real) */
#define PLACE(field, type, count)                                                      \
    do {                                                                               \
        type *place_ = take(a, (int64_t)sizeof(type) * (int64_t)(count));             \
        if (c)                                                                         \
            c->field = place_;                                                         \
    } while (0)
    (void)take(a, sizeof(rh5_mpc));
    PLACE(workspace, char, workspace);
    if (c)
        c->workspace_bytes = workspace;
    PLACE(sequence, int, NMAX + 1);
    PLACE(w_structure_of, int, NMAX + 1);
    PLACE(w_params, const double *, NMAX + 1);
    PLACE(w_bounded, unsigned char, NMAX);
    PLACE(w_lb, double, NU_WINDOW);
    PLACE(w_ub, double, NU_WINDOW);
    PLACE(x0, double, NX);
    PLACE(xs_guess, double, (NMAX + 1) * NX);
    PLACE(us_guess, double, NU_WINDOW);
    for (int i = 0; i < 2; ++i) {
        PLACE(slots[i].xs, double, (NMAX + 1) * NX);
        PLACE(slots[i].us, double, NU_WINDOW);
        PLACE(slots[i].K, double, NU_WINDOW * NDX);
        PLACE(slots[i].offset, int, NMAX + 1);
    }
    int64_t sizes[4];
    for (int j = 0; j < 4; ++j)
        sizes[j] = max64(max64(function_work(&rh5_mpc_integrate, j),
                               function_work(&rh5_mpc_difference, j)), 1);
    PLACE(arg, const double *, max64(sizes[0], 2));
    PLACE(res, double *, max64(sizes[1], 1));
    PLACE(iw, rh5_casadi_int, sizes[2]);
    PLACE(w, double, sizes[3]);
    PLACE(dx, double, NDX);
    PLACE(dx2, double, NDX);
    PLACE(xr, double, NX);
#undef PLACE
    return a->used;
}

/* the solver workspace of the largest window of the plan */
static int64_t workspace_size(void)
{
    static const double zeros[NX];
    int seq[NMAX + 1];
    const double *pr[NMAX + 1];
    unsigned char bd[NMAX];
    double lb[NU_WINDOW], ub[NU_WINDOW];
    rh5_mpc tmp;
    memset(&tmp, 0, sizeof tmp);
    tmp.w_structure_of = seq;
    tmp.w_params = pr;
    tmp.w_bounded = bd;
    tmp.w_lb = lb;
    tmp.w_ub = ub;
    tmp.x0 = (double *)zeros;
    int64_t most = 0;
    for (int k0 = 0; k0 < RH5_MPC_T; ++k0) {
        const int n = knots_for(k0);
        if (n == 0)
            break;
        fill_window(&tmp, k0, n);
        const int64_t size = rh5_solver_workspace_size(&tmp.problem);
        if (size < 0)
            return -1;
        most = max64(most, size);
    }
    return most;
}

int rh5_mpc_abi_version(void) { return RH5_MPC_ABI_VERSION; }
const char *rh5_mpc_case_digest(void) { return RH5_MPC_CASE_DIGEST; }
const char *rh5_mpc_case_name(void) { return RH5_MPC_CASE; }

const char *rh5_mpc_status_message(int status)
{
    switch (status) {
    case RH5_MPC_OK: return "ok";
    case RH5_MPC_ENAN: return "the time or the state holds NaN or infinity";
    case RH5_MPC_ESTATE: return "the state's base quaternion does not have norm 1";
    case RH5_MPC_EFACTOR: return "the solve failed (a factorization, a knot function or non-finite values)";
    case RH5_MPC_ETIME: return "the time lies outside the motion (or no horizon fits from it)";
    case RH5_MPC_ENOPOLICY: return "no solution yet: a successful update must come first";
    case RH5_MPC_EARG: return "a NULL pointer, a bad buffer or an activation before the measurement";
    case RH5_MPC_ECASE: return "the library is of another case (case digest)";
    case RH5_MPC_ENOMEM: return "no memory for the context";
    default: return "unknown status";
    }
}

int64_t rh5_mpc_memory_size(void)
{
    const int64_t ws = workspace_size();
    if (ws < 0)
        return -1;
    arena a = {NULL, 0};
    return layout(&a, NULL, ws) + 16;
}

void rh5_mpc_reset(rh5_mpc *c)
{
    if (!c)
        return;
    c->initialized = 0;
    c->window_n = 0;
    c->current = c->pending = c->last_slot = -1;
    c->slots[0].valid = c->slots[1].valid = 0;
    c->next_update = 0.0;
    c->last_t = 0.0;
    c->updated = 0;
    memset(&c->info, 0, sizeof c->info);
}

int rh5_mpc_create(const char *expected_digest, void *buffer, int64_t bytes, rh5_mpc **out)
{
    if (!out)
        return RH5_MPC_EARG;
    *out = NULL;
    if (expected_digest && strcmp(expected_digest, RH5_MPC_CASE_DIGEST) != 0)
        return RH5_MPC_ECASE;
    const int64_t ws = workspace_size();
    if (ws < 0)
        return RH5_MPC_EARG;
    arena count = {NULL, 0};
    const int64_t need = layout(&count, NULL, ws);
    void *owned = NULL;
    if (!buffer) {
        owned = malloc((size_t)need + 16);
        if (!owned)
            return RH5_MPC_ENOMEM;
        buffer = owned;
        bytes = need + 16;
    }
    char *base = (char *)buffer;
    const uintptr_t mis = (uintptr_t)base % 16;
    if (mis % 8) {
        free(owned);
        return RH5_MPC_EARG;
    }
    if (mis) {
        base += 16 - mis;
        bytes -= (int64_t)(16 - mis);
    }
    if (bytes < need) {
        free(owned);
        return RH5_MPC_EARG;
    }
    memset(base, 0, (size_t)need);
    rh5_mpc *c = (rh5_mpc *)base;
    arena a = {base, 0};
    layout(&a, c, ws);
    c->owned = owned;
    rh5_mpc_solver_settings(&c->settings);
    rh5_mpc_reset(c);
    *out = c;
    return RH5_MPC_OK;
}

void rh5_mpc_destroy(rh5_mpc *c)
{
    if (c && c->owned)
        free(c->owned);
}

/* ------------------------------------------------------------------ helpers */
static int finite_all(int n, const double *x)
{
    for (int i = 0; i < n; ++i)
        if (!isfinite(x[i]))
            return 0;
    return 1;
}

static int check_state(double t, const double *x)
{
    if (!isfinite(t) || !finite_all(NX, x))
        return RH5_MPC_ENAN;
    const double *quat = x + 3;
    const double norm = sqrt(quat[0] * quat[0] + quat[1] * quat[1] + quat[2] * quat[2] +
                             quat[3] * quat[3]);
    return fabs(norm - 1.0) > 1e-6 ? RH5_MPC_ESTATE : RH5_MPC_OK;
}

static int in_motion(double t)
{
    return t >= rh5_mpc_times[0] - 0.5 * rh5_mpc_dts[0] && t <= rh5_mpc_times[RH5_MPC_T];
}

/* the first tick n / rate at or after `after` (rh5opt.mpc.policy.next_tick) */
static double next_tick(double after)
{
    const double n = ceil(after * RH5_MPC_RATE_HZ - 1e-9);
    return n / RH5_MPC_RATE_HZ;
}

static void activate_due(rh5_mpc *c, double t)
{
    if (c->pending >= 0 && t >= c->slots[c->pending].active_from - 1e-9) {
        if (c->current >= 0)
            c->slots[c->current].valid = 0;
        c->current = c->pending;
        c->pending = -1;
    }
}

static int call2(rh5_mpc *c, const rh5_function *f, const double *a, const double *b, double *out)
{
    c->arg[0] = a;
    c->arg[1] = b;
    c->res[0] = out;
    return f->fn(c->arg, c->res, c->iw, c->w, 0);
}

/* ------------------------------------------------------------------ update */
static int nearest_knot(double t)
{
    int best = 0;
    double d = fabs(rh5_mpc_times[0] - t);
    for (int k = 1; k < RH5_MPC_T; ++k) {
        const double e = fabs(rh5_mpc_times[k] - t);
        if (e < d) {
            d = e;
            best = k;
        }
    }
    return best;
}

/* HorizonProblem.guess: the last solution shifted by plan knot, the plan beyond it */
static void warm_start(rh5_mpc *c, int k0, int n, const double *x)
{
    const solution *prev = c->last_slot >= 0 ? &c->slots[c->last_slot] : NULL;
    int o = 0;
    for (int i = 0; i <= n; ++i) {
        const int k = k0 + i;
        const int j = prev ? k - prev->k0 : -1;
        const double *xs = prev && j >= 0 && j <= prev->n ? prev->xs + (size_t)j * NX
                                                           : rh5_mpc_xs + (size_t)k * NX;
        memcpy(c->xs_guess + (size_t)i * NX, xs, sizeof(double) * NX);
        if (i < n) {
            const int nu = rh5_mpc_nus[k];
            const double *us = prev && j >= 0 && j < prev->n ? prev->us + prev->offset[j]
                                                              : rh5_mpc_us + rh5_mpc_u_offset[k];
            memcpy(c->us_guess + o, us, sizeof(double) * nu);
            o += nu;
        }
    }
    memcpy(c->xs_guess, x, sizeof(double) * NX);
}

/* Place the window of plan knots k0 .. k0+n-1 with the measured (or stand-in) state x in
   the solver: the warm start from the last solution, the solver retargeted where the
   structure sequence changed (info, if given, says so), parameters, x0 and warm start in.
   An RH5_SOLVER_* code. */
static int load_window(rh5_mpc *c, int k0, int n, const double *x, rh5_mpc_info *info)
{
    warm_start(c, k0, n, x);
    fill_window(c, k0, n);
    int same = c->initialized && c->window_n == n;
    for (int i = 0; same && i < n; ++i)
        same = c->sequence[i] == c->w_structure_of[i];
    int code = RH5_SOLVER_CONVERGED;
    if (!same) {
        /* a retarget keeps the last solve's values for the knots the window still holds
           (rh5_solver_retarget); the first window, or after reset, a fresh solver */
        code = c->initialized ? rh5_solver_retarget(c->solver, &c->problem)
                              : rh5_solver_init(c->workspace, c->workspace_bytes, &c->problem,
                                                &c->settings, &c->solver);
        c->initialized = code == RH5_SOLVER_CONVERGED;
        c->window_n = n;
        memcpy(c->sequence, c->w_structure_of, sizeof(int) * n);
        if (info)
            info->reinitialized = 1;
    }
    for (int i = 0; code == RH5_SOLVER_CONVERGED && i <= n; ++i)
        code = rh5_solver_set_params(c->solver, i, c->w_params[i]);
    if (code == RH5_SOLVER_CONVERGED)
        code = rh5_solver_set_x0(c->solver, x);
    if (code == RH5_SOLVER_CONVERGED)
        code = rh5_solver_warm_start(c->solver, c->xs_guess, c->us_guess, 0);
    return code;
}

int rh5_mpc_prepare(rh5_mpc *c)
{
    if (!c)
        return RH5_MPC_EARG;
    if (!c->updated || c->last_slot < 0)
        return RH5_MPC_ENOPOLICY;
    const double t = c->next_update;
    if (!in_motion(t))
        return RH5_MPC_ETIME;
    const int k0 = nearest_knot(t), n = knots_for(k0);
    if (n == 0)
        return RH5_MPC_ETIME;
    /* the last measured state stands in for the next one: knot 0 is the update's */
    int code = load_window(c, k0, n, c->x0, NULL);
    if (code == RH5_SOLVER_CONVERGED)
        code = rh5_solver_prepare(c->solver, c->settings.reg_min); /* the update's init_reg */
    return code == RH5_SOLVER_CONVERGED ? RH5_MPC_OK : RH5_MPC_EFACTOR;
}

int rh5_mpc_update(rh5_mpc *c, double t, const double *x)
{
    if (!c || !x)
        return RH5_MPC_EARG;
    int status = check_state(t, x);
    if (status == RH5_MPC_OK && !in_motion(t))
        status = RH5_MPC_ETIME;
    const int k0 = status == RH5_MPC_OK ? nearest_knot(t) : 0;
    const int n = status == RH5_MPC_OK ? knots_for(k0) : 0;
    if (status == RH5_MPC_OK && n == 0)
        status = RH5_MPC_ETIME;
    if (status != RH5_MPC_OK)
        return status;  /* bad input changes nothing, the schedule included */
    activate_due(c, t);
    rh5_mpc_info *info = &c->info;
    memset(info, 0, sizeof *info);
    info->t = t;
    info->k0 = k0;
    info->knots = n;
    memcpy(c->x0, x, sizeof(double) * NX);
    int code = load_window(c, k0, n, x, info);
    if (code == RH5_SOLVER_CONVERGED)
        code = rh5_solver_solve(c->solver, RH5_MPC_MAX_ITER, c->settings.reg_min);
    rh5_result r;
    memset(&r, 0, sizeof r);
    if (c->initialized)
        rh5_solver_result(c->solver, &r);
    info->solver_status = code;
    info->iterations = r.iterations;
    if (c->initialized) {
        const rh5_iteration *log = rh5_solver_log(c->solver);
        for (int i = 0; i < r.iterations && i < RH5_MPC_LOG_CAPACITY; ++i)
            info->accepted += log[i].accepted != 0;
    }
    info->cost = r.cost;
    info->stop = r.stop;
    info->prepared = c->initialized ? rh5_solver_derivatives_reused(c->solver) : 0;
    info->prepared_backward = c->initialized ? rh5_solver_backward_reused(c->solver) : 0;
    int nu_total = 0;
    for (int i = 0; i < n; ++i)
        nu_total += rh5_mpc_nus[k0 + i];
    const int ok = (code == RH5_SOLVER_CONVERGED || code == RH5_SOLVER_MAX_ITER ||
                    code == RH5_SOLVER_REG_LIMIT) &&
                   finite_all(nu_total, rh5_solver_us(c->solver));
    const int first = c->current < 0 && c->pending < 0;
    double active = t + RH5_MPC_STEP_S;
    if (ok) {
        /* a slot neither in force nor pending (a pending one is replaced) */
        const int slot = c->pending >= 0 ? c->pending : (c->current == 0 ? 1 : 0);
        solution *s = &c->slots[slot];
        s->valid = 1;
        s->k0 = k0;
        s->n = n;
        memcpy(s->xs, rh5_solver_xs(c->solver), sizeof(double) * (size_t)(n + 1) * NX);
        memcpy(s->us, rh5_solver_us(c->solver), sizeof(double) * nu_total);
        memcpy(s->K, rh5_solver_K(c->solver), sizeof(double) * (size_t)nu_total * NDX);
        int o = 0;
        for (int i = 0; i <= n; ++i) {
            s->offset[i] = o;
            if (i < n)
                o += rh5_mpc_nus[k0 + i];
        }
        c->last_slot = slot;
        if (first) {
            active = t;
            s->active_from = t;
            c->current = slot;
            c->pending = -1;
        } else {
            s->active_from = active;
            c->pending = slot;
        }
        status = RH5_MPC_OK;
    } else {
        status = RH5_MPC_EFACTOR;
    }
    info->status = status;
    info->active_from = active;
    c->last_t = t;
    c->updated = 1;
    if (ok && first)
        c->next_update = next_tick(t + 1.0 / RH5_MPC_RATE_HZ - 1e-9);
    else
        c->next_update = next_tick(active > t + 1e-9 ? active : t + 1e-9);
    return status;
}

int rh5_mpc_defer(rh5_mpc *c, double active_from)
{
    if (!c || !c->updated || !isfinite(active_from) || active_from < c->last_t)
        return RH5_MPC_EARG;
    if (c->info.status == RH5_MPC_OK && c->pending >= 0 && c->pending == c->last_slot)
        c->slots[c->pending].active_from = active_from;
    c->info.active_from = active_from;
    const double after = c->last_t + 1e-9;
    c->next_update = next_tick(active_from > after ? active_from : after);
    return RH5_MPC_OK;
}

int rh5_mpc_update_due(rh5_mpc *c, double t)
{
    if (!c)
        return RH5_MPC_EARG;
    if (!isfinite(t))
        return RH5_MPC_ENAN;
    activate_due(c, t);
    if (c->current < 0)
        return 1;
    return c->pending < 0 && t >= c->next_update - 1e-9;
}

void rh5_mpc_last_update(const rh5_mpc *c, rh5_mpc_info *info)
{
    if (c && info)
        *info = c->info;
}

/* ------------------------------------------------------------------ the law */
int rh5_mpc_policy(rh5_mpc *c, double t, const double *x, double *tau, double *x_ref)
{
    if (!c || !x || !tau)
        return RH5_MPC_EARG;
    const int status = check_state(t, x);
    if (status != RH5_MPC_OK)
        return status;
    if (!in_motion(t))
        return RH5_MPC_ETIME;
    activate_due(c, t);
    if (c->current < 0)
        return RH5_MPC_ENOPOLICY;
    const solution *s = &c->slots[c->current];
    /* Policy.knot_at: the last running knot starting at or before t, clipped */
    int i = -1, first = -1;
    for (int j = 0; j < s->n; ++j) {
        const int k = s->k0 + j;
        if (rh5_mpc_dts[k] <= 0.0)
            continue;
        if (first < 0)
            first = j;
        if (rh5_mpc_times[k] <= t)
            i = j;
    }
    if (i < 0)
        i = first;
    const int k = s->k0 + i;
    double r = (t - rh5_mpc_times[k]) / rh5_mpc_dts[k];
    r = r < 0.0 ? 0.0 : r > 1.0 ? 1.0 : r;
    const double *xi = s->xs + (size_t)i * NX;
    const double *xr = xi;
    if (r != 0.0) {
        if (call2(c, &rh5_mpc_difference, xi, xi + NX, c->dx))
            return RH5_MPC_EFACTOR;
        for (int j = 0; j < NDX; ++j)
            c->dx2[j] = r * c->dx[j];
        if (call2(c, &rh5_mpc_integrate, xi, c->dx2, c->xr))
            return RH5_MPC_EFACTOR;
        xr = c->xr;
    }
    if (call2(c, &rh5_mpc_difference, xr, x, c->dx))
        return RH5_MPC_EFACTOR;
    const int nu = rh5_mpc_nus[k];
    const double *u = s->us + s->offset[i];
#if RH5_MPC_FEEDBACK_PD
    /* Policy.pd_control: the joints are the last nu entries of each half of dx */
    const double *dq = c->dx + NDX / 2 - nu, *dv = c->dx + NDX - nu;
    for (int a = 0; a < nu; ++a)
        tau[a] = (u[a] - rh5_mpc_pd_kp[a] * dq[a]) - rh5_mpc_pd_kd[a] * dv[a];
#else
    const double *K = s->K + (size_t)s->offset[i] * NDX;
    for (int a = 0; a < nu; ++a) {
        double acc = 0.0;
        for (int b = 0; b < NDX; ++b)
            acc += K[(size_t)a * NDX + b] * c->dx[b];
        tau[a] = u[a] - acc;
    }
#endif
    if (x_ref)
        memcpy(x_ref, xr, sizeof(double) * NX);
    return RH5_MPC_OK;
}
"""

REPLAY_C = r"""/* mpc_replay: feed a recorded state log through the controller (rh5_mpc.h) and print the
 * torques, as rh5opt's closed loop calls it (rh5opt.mpc.exported.ExportedController).
 *
 * Usage: ./mpc_replay STATES            print the torques
 *        ./mpc_replay --threads STATES  two contexts (the log, and the log with the base
 *                                       1 mm higher) replayed at once in two threads must
 *                                       give exactly what each gives alone ("threads: OK")
 * STATES is the text log rh5opt writes (rh5opt.export.c_mpc.state_log_text):
 *     rh5_mpc_states nx=NX delay=D step=S
 *     s T X...     the start: the first update (in force at once)
 *     p T X...     a control step: the update if one is due (in force after the fixed
 *                  delay D rounded up to the step S, at least one step), then the law
 * Output: one line "T TAU..." per control step (%.17g), then "steps=N updates=M".
 * Built with -DRH5_COUNT_ALLOC (make check) it is linked with alloc_count.c, counts the
 * malloc/calloc/realloc/free calls made inside the library after rh5_mpc_create and fails
 * (exit 3) unless there are none. Exit 2: a bad log or a failed library call. */
#include <math.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "rh5_mpc.h"

#ifdef RH5_COUNT_ALLOC
extern int rh5_alloc_counting;
extern long rh5_alloc_calls;
#define COUNTED(expr) (rh5_alloc_counting = 1, (expr)); rh5_alloc_counting = 0
#else
#define COUNTED(expr) (expr)
#endif

#define NU_OUT (RH5_MPC_NU > 0 ? RH5_MPC_NU : 1)

typedef struct {
    char kind;
    double t, x[RH5_MPC_NX];
} record;

typedef struct {
    const record *log;
    size_t n;
    double delay, step, z_shift;
    rh5_mpc *ctx;
    double *tau;      /* [n NU_OUT] */
    long steps, updates;
    int status;       /* 0, or the failing call's RH5_MPC_* code */
    const char *failed;
} replay_job;

/* The preparation of the next update while the policy runs (as rh5opt mpc --exported);
   0 (j->status set) if it failed otherwise than for a window past the motion. */
static int prepare_next(replay_job *j)
{
    const int status = COUNTED(rh5_mpc_prepare(j->ctx));
    if (status != RH5_MPC_OK && status != RH5_MPC_ETIME && status != RH5_MPC_EFACTOR) {
        j->failed = "rh5_mpc_prepare";
        j->status = status;
        return 0;
    }
    return 1;
}

static void *replay(void *arg)
{
    replay_job *j = (replay_job *)arg;
    double x[RH5_MPC_NX];
    j->steps = j->updates = 0;
    j->status = 0;
    for (size_t i = 0; i < j->n; ++i) {
        const record *r = j->log + i;
        memcpy(x, r->x, sizeof x);
        x[2] += j->z_shift;
        int status;
        if (r->kind == 's') {
            status = COUNTED(rh5_mpc_update(j->ctx, r->t, x));
            if (status != RH5_MPC_OK) {
                j->failed = "the first update";
                j->status = status;
                return NULL;
            }
            ++j->updates;
            if (!prepare_next(j))
                return NULL;
            continue;
        }
        const int due = COUNTED(rh5_mpc_update_due(j->ctx, r->t));
        if (due < 0) {
            j->failed = "rh5_mpc_update_due";
            j->status = due;
            return NULL;
        }
        if (due) {
            status = COUNTED(rh5_mpc_update(j->ctx, r->t, x));
            if (status != RH5_MPC_OK && status != RH5_MPC_EFACTOR) {
                j->failed = "rh5_mpc_update";
                j->status = status;
                return NULL;
            }
            const double k = ceil(j->delay / j->step - 1e-9);
            status = COUNTED(rh5_mpc_defer(j->ctx, r->t + (k > 1.0 ? k : 1.0) * j->step));
            if (status != RH5_MPC_OK) {
                j->failed = "rh5_mpc_defer";
                j->status = status;
                return NULL;
            }
            ++j->updates;
            if (!prepare_next(j))
                return NULL;
        }
        status = COUNTED(rh5_mpc_policy(j->ctx, r->t, x, j->tau + (size_t)j->steps * NU_OUT, NULL));
        if (status != RH5_MPC_OK) {
            j->failed = "rh5_mpc_policy";
            j->status = status;
            return NULL;
        }
        ++j->steps;
    }
    return NULL;
}

static int fail(const char *what, int status)
{
    fprintf(stderr, "mpc_replay: %s: %s (%d)\n", what, rh5_mpc_status_message(status), status);
    return 2;
}

static record *read_log(const char *path, size_t *count, double *delay, double *step)
{
    FILE *f = fopen(path, "r");
    if (!f) {
        fprintf(stderr, "mpc_replay: cannot open %s\n", path);
        return NULL;
    }
    int nx = 0;
    if (fscanf(f, "rh5_mpc_states nx=%d delay=%lf step=%lf", &nx, delay, step) != 3 ||
        nx != RH5_MPC_NX || !(*step > 0.0) || !(*delay >= 0.0)) {
        fprintf(stderr, "mpc_replay: %s is not a state log of %d-vectors\n", path, RH5_MPC_NX);
        fclose(f);
        return NULL;
    }
    size_t n = 0, capacity = 1024;
    record *log = malloc(capacity * sizeof *log);
    for (;;) {
        char kind[2];
        if (fscanf(f, "%1s", kind) != 1)
            break;
        if (n == capacity) {
            capacity *= 2;
            log = realloc(log, capacity * sizeof *log);
        }
        record *r = log + n;
        r->kind = kind[0];
        int ok = (r->kind == 's' || r->kind == 'p') && fscanf(f, "%lf", &r->t) == 1;
        for (int i = 0; ok && i < RH5_MPC_NX; ++i)
            ok = fscanf(f, "%lf", &r->x[i]) == 1;
        if (!ok) {
            fprintf(stderr, "mpc_replay: bad record %zu in %s\n", n + 1, path);
            fclose(f);
            free(log);
            return NULL;
        }
        ++n;
    }
    fclose(f);
    *count = n;
    return log;
}

static int make_job(replay_job *j, const record *log, size_t n, double delay, double step,
                    double z_shift)
{
    memset(j, 0, sizeof *j);
    j->log = log;
    j->n = n;
    j->delay = delay;
    j->step = step;
    j->z_shift = z_shift;
    j->tau = malloc((n ? n : 1) * sizeof(double) * NU_OUT);
    return rh5_mpc_create(RH5_MPC_CASE_DIGEST, NULL, 0, &j->ctx);
}

static int threads_check(const record *log, size_t n, double delay, double step)
{
    replay_job alone[2], together[2];
    for (int i = 0; i < 2; ++i) {
        if (make_job(&alone[i], log, n, delay, step, 1e-3 * i) ||
            make_job(&together[i], log, n, delay, step, 1e-3 * i))
            return fail("rh5_mpc_create", RH5_MPC_ENOMEM);
        replay(&alone[i]);
        if (alone[i].status)
            return fail(alone[i].failed, alone[i].status);
    }
    pthread_t threads[2];
    for (int i = 0; i < 2; ++i)
        pthread_create(&threads[i], NULL, replay, &together[i]);
    for (int i = 0; i < 2; ++i)
        pthread_join(threads[i], NULL);
    const size_t bytes = (size_t)alone[0].steps * NU_OUT * sizeof(double);
    if (alone[0].steps == 0 || memcmp(alone[0].tau, alone[1].tau, bytes) == 0) {
        printf("threads: the two logs gave the same torques\n");
        return 1;
    }
    for (int i = 0; i < 2; ++i)
        if (together[i].status || together[i].steps != alone[i].steps ||
            memcmp(together[i].tau, alone[i].tau, bytes) != 0) {
            printf("threads: context %d differs from its replay alone\n", i);
            return 1;
        }
    for (int i = 0; i < 2; ++i) {
        rh5_mpc_destroy(alone[i].ctx);
        rh5_mpc_destroy(together[i].ctx);
        free(alone[i].tau);
        free(together[i].tau);
    }
    printf("threads: OK (%ld steps, two contexts in two threads equal each alone)\n",
           alone[0].steps);
    return 0;
}

int main(int argc, char **argv)
{
    const int threads = argc == 3 && strcmp(argv[1], "--threads") == 0;
    if (argc != 2 && !threads) {
        fprintf(stderr, "usage: %s [--threads] STATES\n", argv[0]);
        return 2;
    }
#ifdef RH5_COUNT_ALLOC
    {   /* the counter counts: one malloc and one free */
        void *(*volatile allocate)(size_t) = malloc;  /* not elided by the compiler */
        void (*volatile release)(void *) = free;
        rh5_alloc_counting = 1;
        release(allocate(8));
        rh5_alloc_counting = 0;
        if (rh5_alloc_calls != 2) {
            fprintf(stderr, "mpc_replay: the allocation counter saw %ld of 2 calls\n",
                    rh5_alloc_calls);
            return 3;
        }
        rh5_alloc_calls = 0;
    }
#endif
    size_t n = 0;
    double delay = 0.0, step = 0.0;
    record *log = read_log(argv[argc - 1], &n, &delay, &step);
    if (!log)
        return 2;
    if (threads) {
        const int status = threads_check(log, n, delay, step);
        free(log);
        return status;
    }
    replay_job job;
    int status = make_job(&job, log, n, delay, step, 0.0);
    if (status != RH5_MPC_OK)
        return fail("rh5_mpc_create", status);
    printf("# case %s, %d knots per horizon at most, %lld bytes\n", rh5_mpc_case_name(),
           RH5_MPC_MAX_KNOTS, (long long)rh5_mpc_memory_size());
    replay(&job);
    if (job.status)
        return fail(job.failed, job.status);
    COUNTED(rh5_mpc_reset(job.ctx));
    rh5_mpc_destroy(job.ctx);
    size_t s = 0;
    for (size_t i = 0; i < n; ++i) {
        if (log[i].kind != 'p')
            continue;
        printf("%.17g", log[i].t);
        for (int j = 0; j < RH5_MPC_NU; ++j)
            printf(" %.17g", job.tau[s * NU_OUT + j]);
        printf("\n");
        ++s;
    }
    printf("steps=%ld updates=%ld\n", job.steps, job.updates);
    free(job.tau);
    free(log);
#ifdef RH5_COUNT_ALLOC
    fprintf(stderr, "mpc_replay: %ld allocation calls inside the library after create\n",
            rh5_alloc_calls);
    if (rh5_alloc_calls != 0)
        return 3;
#endif
    return 0;
}
"""

ALLOC_C = r"""/* alloc_count.c: malloc, calloc, realloc and free interposed (glibc's __libc_* beneath),
 * counting the calls made while rh5_alloc_counting is set: mpc_replay's proof (make check)
 * that the library allocates nothing after rh5_mpc_create. Test harness only. */
#include <stddef.h>

extern void *__libc_malloc(size_t size);
extern void *__libc_calloc(size_t n, size_t size);
extern void *__libc_realloc(void *p, size_t size);
extern void __libc_free(void *p);

int rh5_alloc_counting = 0;
long rh5_alloc_calls = 0;

void *malloc(size_t size)
{
    rh5_alloc_calls += rh5_alloc_counting;
    return __libc_malloc(size);
}

void *calloc(size_t n, size_t size)
{
    rh5_alloc_calls += rh5_alloc_counting;
    return __libc_calloc(n, size);
}

void *realloc(void *p, size_t size)
{
    rh5_alloc_calls += rh5_alloc_counting;
    return __libc_realloc(p, size);
}

void free(void *p)
{
    rh5_alloc_calls += rh5_alloc_counting;
    __libc_free(p);
}
"""
