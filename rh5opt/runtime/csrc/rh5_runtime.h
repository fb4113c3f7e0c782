/*
 * rh5opt native runtime: the one ABI of the compiled solver code.
 *
 * One library is built from every .c file of this directory (rh5opt/runtime/library.py
 * compiles them together; `rh5opt export-c` copies them into a standalone C99 tree):
 *
 *   assembly.c  KKT sensitivities and chain rule of Euler running, impulse and terminal
 *               knots (rh5opt/knots/assembly.py is the numpy reference);
 *   backward.c  the DDP / FDDP / box-FDDP backward pass with the box QP
 *               (rh5opt/solvers/ddp.py, fddp.py, box_qp.py are the reference);
 *   rollout.c   the line-search trial (DDP._forward_pass is the reference);
 *   solver.c    the whole box-FDDP solve (rh5opt.solvers.BoxFDDP is the reference);
 *   outer.c     the augmented-Lagrangian outer loop of hard constraints around it
 *               (rh5opt.solvers.AugmentedLagrangian, first-order schedule, is the reference).
 *
 * Nothing here allocates or keeps global mutable state: every buffer is the caller's.
 * Never compile with -ffast-math (the failure tests rely on IEEE NaN semantics).
 * RH5_RUNTIME_ABI_VERSION is bumped whenever an exported signature or the meaning of an
 * argument changes; the Python loader refuses a library of another version.
 */
#ifndef RH5_RUNTIME_H
#define RH5_RUNTIME_H

#include <stddef.h>
#include <stdint.h>

#define RH5_RUNTIME_ABI_VERSION 11

#ifdef __cplusplus
extern "C" {
#endif

/* CasADi's calling convention for generated functions (casadi_int = long long). */
typedef long long rh5_casadi_int;
typedef int (*rh5_casadi_fn)(const double **arg, double **res, rh5_casadi_int *iw, double *w,
                             int mem);

int rh5_runtime_abi_version(void);

/* ---- assembly.c */
enum { RH5_KIND_RUNNING = 0, RH5_KIND_IMPULSE = 1, RH5_KIND_TERMINAL = 2 };
enum { RH5_ASM_OK = 0, RH5_ASM_FAIL_M = 1, RH5_ASM_FAIL_SCHUR = 2 };
/* Indices of the derivative blocks in the pointer/stride tables (rh5opt.knots.knot.BLOCKS). */
enum { RH5_B_M, RH5_B_J, RH5_B_DR, RH5_B_JQ, RH5_B_JV, RH5_B_GZ, RH5_B_GD, RH5_B_HZZ,
       RH5_B_HZD, RH5_B_HDD, RH5_N_BLOCKS };
int64_t rh5_assembly_work_size(int nv, int nc, int nu);
int64_t rh5_assembly_iwork_size(int nv, int nc, int nu);
int rh5_assemble(int n, int kind, int nv, int nc, int nu, double dt,
                 const double *const *blocks, const int64_t *st, double *Fz, double *Lz,
                 double *Lzz, double *work, int *iwork, int *failed_knot);

/* ---- backward.c */
enum { RH5_OK = 0, RH5_FAIL_CHOLESKY = 1, RH5_FAIL_BOX_QP = 2, RH5_FAIL_VALUE = 3 };
int rh5_box_qp(int n, const double *H, const double *q, const double *lb, const double *ub,
               const double *x_init, int max_iter, double th_acceptstep, double th_grad,
               double reg, const double *alphas, int n_alphas, double *x, int *clamped,
               int *free_idx, int *nfree, double *L, int *iterations, double *work);
void rh5_backward_work_size(int T, int ndx, int nu_max, int64_t *n_double, int64_t *n_int);
int rh5_backward_pass(int T, int ndx, const int *nus, const double *const *Fz,
                      const int64_t *Fz_st, const double *const *Lz, const int64_t *Lz_st,
                      const double *const *Lzz, const int64_t *Lzz_st, const double *fs,
                      int infeasible, double preg, double *Vx, double *Vxx, double *const *Q,
                      double *const *q, double *K, double *k, double *Quuk,
                      const unsigned char *bounded, const double *u_lb, const double *u_ub,
                      const double *us, int qp_max_iter, double qp_th_acceptstep,
                      double qp_th_grad, double qp_reg, const double *qp_alphas,
                      int qp_n_alphas, int gap_terms, double *work, int *iwork, double *d,
                      int *failed_knot);
double rh5_gap_model(int T, int ndx, const double *fs, const double *Vxx, const double *dx,
                     double *tmp);

/* A knot's transition Jacobian in factored form, Fz = E + N D (ndx x nz, nv = ndx / 2):
 *   E = [[Jq, c1 Jv, 0], [0, c2 I, 0]] (columns: dq, dv, du), N = [[c3 Jv], [c4 I]],
 * D (nv x nz, row-major) the derivative of the acceleration (running knots) or of the
 * post-impact velocity (impulse knots), Jq, Jv (nv x nv, row-major) the integrator's
 * Jacobians; Jq NULL: the identity, Jv NULL: zero (c1, c3 unused). rh5_knot_transition
 * fills it from a knot's factors (rh5_knot_calc_diff_factored). */
typedef struct {
    const double *D, *Jq, *Jv;
    double c1, c2, c3, c4;
} rh5_transition;

/* rh5_backward_pass with the transition Jacobians in factored form, tr[t] for t < T: the
 * products with Fz run on D (nv rows) and on the nonzeros of Jq, Jv, about half the
 * arithmetic of the dense Fz' Vxx Fz (the results agree with rh5_backward_pass's on the
 * formed Fz to rounding). Its work is rh5_backward_work_size's. Its Q[t] is right on and
 * below the diagonal and in the whole Quu block (the whole Q where nu_t = 0); the rest of
 * the upper triangle is left unspecified: the gains never read it, and not mirroring it
 * saved nz^2 / 2 strided copies per knot (ABI 8; rh5_backward_pass's Q[t] is whole). */
int rh5_backward_pass_factored(int T, int ndx, const int *nus, const rh5_transition *tr,
                               const double *const *Lz, const int64_t *Lz_st,
                               const double *const *Lzz, const int64_t *Lzz_st,
                               const double *fs, int infeasible, double preg, double *Vx,
                               double *Vxx, double *const *Q, double *const *q, double *K,
                               double *k, double *Quuk, const unsigned char *bounded,
                               const double *u_lb, const double *u_ub, const double *us,
                               int qp_max_iter, double qp_th_acceptstep, double qp_th_grad,
                               double qp_reg, const double *qp_alphas, int qp_n_alphas,
                               int gap_terms, double *work, int *iwork, double *d,
                               int *failed_knot);

/* The backward pass in two parts (ABI 11), for the preparation phase of a real-time
 * iteration (rh5_solver_prepare): RH5_BACKWARD_TAIL computes the terminal knot and knots
 * T-1 .. 1 but for knot 1's gap term (Vx[1] += Vxx[1] fs[1], which follows the measured
 * state through fs[1]); RH5_BACKWARD_HEAD then computes that term, knot 0 and d from what
 * the tail left in Vx, Vxx, q, K, k, Quuk and work (the same arrays, untouched in between).
 * Tail then head gives the bits of the whole pass (RH5_BACKWARD_WHOLE, which is
 * rh5_backward_pass_factored); with T < 2 a head is the whole pass. The tail returns d
 * untouched. */
enum { RH5_BACKWARD_WHOLE = 0, RH5_BACKWARD_TAIL = 1, RH5_BACKWARD_HEAD = 2 };
int rh5_backward_pass_factored_part(int part, int T, int ndx, const int *nus,
                                    const rh5_transition *tr, const double *const *Lz,
                                    const int64_t *Lz_st, const double *const *Lzz,
                                    const int64_t *Lzz_st, const double *fs, int infeasible,
                                    double preg, double *Vx, double *Vxx, double *const *Q,
                                    double *const *q, double *K, double *k, double *Quuk,
                                    const unsigned char *bounded, const double *u_lb,
                                    const double *u_ub, const double *us, int qp_max_iter,
                                    double qp_th_acceptstep, double qp_th_grad, double qp_reg,
                                    const double *qp_alphas, int qp_n_alphas, int gap_terms,
                                    double *work, int *iwork, double *d, int *failed_knot);

/* ---- rollout.c */
enum { RH5_ROLL_OK = 0, RH5_ROLL_COST = 1, RH5_ROLL_STATE = 2, RH5_ROLL_FUNCTION = 3 };
int rh5_rollout(
    int T, int nx, int ndx, const int *nus,
    const double *x0, const double *xs, const double *us, const double *k, const double *K,
    const double *fs, double alpha, int keep_gaps,
    const unsigned char *bounded, const double *lb, const double *ub,
    const uintptr_t *fn, const uintptr_t *params, const uintptr_t *res,
    const uintptr_t *seen_x, const uintptr_t *seen_u, const uintptr_t *seen_flag,
    uintptr_t integrate_fn, uintptr_t difference_fn,
    double *xs_try, double *us_try, double *dxs,
    const double **arg, double **resw, rh5_casadi_int *iw, double *w,
    double *scratch, double *cost_out, int *failed_knot);

/* ---- solver.c: the whole box-FDDP solve (rh5opt.solvers.BoxFDDP) in one call.
 *
 * The solver lives in caller-provided memory (rh5_solver_workspace_size bytes, 8-byte
 * aligned); it allocates nothing and keeps no global state, so two instances are
 * independent. The problem's functions are CasADi-generated (see rh5_function); the
 * problem description must outlive the solver (its arrays are read, not copied, except
 * the parameters, the bounds and the settings).
 */

/* A CasADi-generated function and its work sizes (from its <name>_work). */
typedef struct {
    rh5_casadi_fn fn;
    rh5_casadi_int sz_arg, sz_res, sz_iw, sz_w;
} rh5_function;

/* One knot structure: calc(x, u, p) -> (xnext, cost, costs, forces, a) and
 * diff(x, u, p, d = (a, forces)) -> the blocks flagged in `blocks` (bit RH5_B_*), in
 * RH5_B_* order, each dense and column-major.
 *
 * pattern[b] (optional; NULL, as an initializer that leaves it out makes it: block b is
 * read whole) is the compressed-column pattern of the entries of block b that may be
 * nonzero: colind[cols + 1] then row[colind[cols]], rows ascending within a column, the
 * shape block b's (rh5_knot_blocks_size's). Every entry outside it must be exactly zero at
 * every evaluation (diff writes constant zeros there: CasADi's structural zeros of the
 * densified block); the assembly then reads only the pattern's entries. */
typedef struct {
    rh5_function calc, diff;
    int kind;       /* RH5_KIND_*; RK4 knots are not supported */
    int nv, nc, nu; /* nu = 0 for impulse and terminal knots */
    double dt;
    int n_params;
    unsigned blocks;
    const int32_t *pattern[RH5_N_BLOCKS];
} rh5_structure;

/* ---- assembly.c: the knot-function boundary. What a solver needs of a knot structure,
 * so that it consumes derivatives (Fz, Lz, Lzz, as Crocoddyl's calcDiff) and never reads
 * the structure's sizes (velocities, contact forces) or block layout itself. A knot's
 * values are laid out as calc writes them: xnext[nx], cost, a[nv or 0], forces[nc]. */
int rh5_knot_check(const rh5_structure *S, int ndx);   /* 0 if S is one the runtime runs */
int64_t rh5_knot_value_size(const rh5_structure *S, int nx);
int64_t rh5_knot_forces_offset(const rh5_structure *S, int nx);
int64_t rh5_knot_blocks_size(const rh5_structure *S);  /* doubles of diff's outputs */
int64_t rh5_knot_work_size(const rh5_structure *S);    /* doubles of the assembly */
int64_t rh5_knot_iwork_size(const rh5_structure *S);   /* ints of the assembly */
/* calc's five result pointers (xnext, cost, costs: not wanted, forces, a) into values. */
void rh5_knot_value_outputs(const rh5_structure *S, int nx, double *values, uintptr_t *res);
/* diff at (x, u, p) with d = (a, forces) read from values, then the derivatives Fz (ndx x nz,
 * column-major; the terminal's is written too), Lz, Lzz; arg, resw, iw, w: diff's work,
 * blocks, work, iwork: sized as above. 0, 1 (diff failed) or 2 (a factorization failed). */
int rh5_knot_calc_diff(const rh5_structure *S, int nx, const double *x, const double *u,
                       const double *p, const double *values, double *Fz, double *Lz,
                       double *Lzz, const double **arg, double **resw, rh5_casadi_int *iw,
                       double *w, double *blocks, double *work, int *iwork);
/* The same with the transition Jacobian's factors instead of Fz (what the one-call solve
 * uses): D [nv x nz of the knot] (not written for terminal knots), Jq, Jv [nv x nv]
 * (running knots only); rh5_knot_transition then describes Fz = E + N D. zeros_kept != 0
 * (ABI 10) says `blocks` holds what diff of S wrote there at its last call (nothing else
 * wrote there since): diff, where its code is rh5opt.codegen.fastc's, then leaves its
 * constant zeros in place instead of clearing them again (CasADi's mem argument with the bit
 * RH5_ZEROS_KEPT; code that ignores it writes them all). The results are the same bits. */
#define RH5_ZEROS_KEPT 0x40000000
int rh5_knot_calc_diff_factored(const rh5_structure *S, int nx, const double *x,
                                const double *u, const double *p, const double *values,
                                double *D, double *Jq, double *Jv, double *Lz, double *Lzz,
                                const double **arg, double **resw, rh5_casadi_int *iw,
                                double *w, double *blocks, double *work, int *iwork,
                                int zeros_kept);
void rh5_knot_transition(const rh5_structure *S, const double *D, const double *Jq,
                         const double *Jv, rh5_transition *tr);

typedef struct {
    int T, nx, ndx;
    int n_structures;
    const rh5_structure *structures;
    const int *structure_of;      /* [T + 1] */
    const double *const *params;  /* [T + 1] initial parameter vectors (copied at init) */
    rh5_function integrate;       /* (x, dx) -> x ⊕ dx */
    rh5_function difference;      /* (x0, x1) -> x1 ⊖ x0 */
    const double *x0;             /* [nx] */
    const unsigned char *bounded; /* [T] or NULL: box QP and clipping at knot t iff set */
    const double *u_lb, *u_ub;    /* [sum nu] packed, read where bounded */
    int log_capacity;             /* iterations recorded in the log (>= max_iter wanted) */
    int threads;                  /* knots differentiated in parallel: 1, or 2 where the
                                     runtime is compiled with RH5_THREADS (else 1) */
} rh5_problem;

#define RH5_MAX_ALPHAS 32
typedef struct {
    double th_stop, th_grad, th_acceptstep, th_acceptnegstep, th_stepdec, th_stepinc;
    double reg_incfactor, reg_decfactor, reg_min, reg_max;
    int n_alphas;
    double alphas[RH5_MAX_ALPHAS];
    int qp_max_iter;
    double qp_th_acceptstep, qp_th_grad, qp_reg;
    int qp_n_alphas;
    double qp_alphas[RH5_MAX_ALPHAS]; /* the box QP's line search */
    /* 1: box-QP gains at bounded knots also while the iterate is infeasible (not
       Crocoddyl's rule, which is 0, the default; rh5opt.solvers.SolverSettings) */
    int box_qp_while_infeasible;
    /* the line search after a rejected trial (ABI 11): RH5_LINE_SEARCH_BACKTRACKING (0, the
       default, Crocoddyl's) tries the next step length of alphas; RH5_LINE_SEARCH_INTERPOLATING
       (1) skips to the largest of the next RH5_INTERPOLATION_SKIP step lengths that the
       quadratic through the rejected trial predicts accepted (solver.c, next_step;
       rh5opt.solvers.SolverSettings.line_search) */
    int line_search;
} rh5_settings;

enum { RH5_LINE_SEARCH_BACKTRACKING = 0, RH5_LINE_SEARCH_INTERPOLATING = 1 };
#define RH5_INTERPOLATION_SKIP 4

/* Crocoddyl's (and rh5opt.solvers.BoxFDDP's) defaults. */
void rh5_settings_default(rh5_settings *settings);

enum {
    RH5_SOLVER_CONVERGED = 0,
    RH5_SOLVER_MAX_ITER = 1,
    RH5_SOLVER_REG_LIMIT = 2,   /* regularization reached reg_max */
    RH5_SOLVER_NAN = 3,         /* non-finite values at the current trajectory */
    RH5_SOLVER_ASSEMBLY = 4,    /* M or J M^-1 J' not positive definite at failed_knot */
    RH5_SOLVER_FUNCTION = 5,    /* a CasADi function reported an error */
    RH5_SOLVER_EINPUT = -1,     /* non-finite or invalid input (x0, warm start, parameters) */
    RH5_SOLVER_EWORKSPACE = -2, /* workspace too small or misaligned */
    RH5_SOLVER_EPROBLEM = -3    /* unsupported problem (e.g. an RK4 knot, bad sizes) */
};

typedef struct {
    double cost, stop, steplength, preg, dreg, gap_norm, d0, d1, dV, dV_expected;
    /* seconds (CLOCK_MONOTONIC) spent in the iteration's three passes: the derivatives
       (calc_diff), the backward passes (with their retries), the line search's rollouts;
       0 where compiled with RH5_NO_CLOCK (a platform without clock_gettime) */
    double t_calc_diff, t_backward, t_forward;
    int accepted, is_feasible, n_backward, n_forward;
} rh5_iteration;

typedef struct {
    int status, iterations, is_feasible, failed_knot;
    double cost, stop, gap_norm;
} rh5_result;

typedef struct rh5_solver rh5_solver;

int64_t rh5_solver_workspace_size(const rh5_problem *problem);
/* Returns RH5_SOLVER_CONVERGED (0) on success, else an error code; *solver = mem. */
int rh5_solver_init(void *mem, int64_t bytes, const rh5_problem *problem,
                    const rh5_settings *settings, rh5_solver **solver);
/* The solver of another problem (same settings) in the workspace s was initialized in,
   where it is large enough (rh5_solver_workspace_size(problem) <= the bytes given to init,
   else RH5_SOLVER_EWORKSPACE); the handle stays s. As rh5_solver_init, except that the
   values kept from the last solve (the memo, solver.c) stay for the next solve, which takes
   a knot's values from them where its function and inputs are the same bits. A failed
   retarget leaves s to be initialized anew. */
int rh5_solver_retarget(rh5_solver *s, const rh5_problem *problem);
/* Knots whose values the last solve's first values pass took from the solve before. */
int rh5_solver_values_reused(const rh5_solver *s);
/* The preparation phase of a real-time iteration (ABI 9; init_reg since ABI 11):
   differentiate knots 1..T at the solver's current warm start and parameters
   (rh5_solver_warm_start, rh5_solver_set_params) ahead of the solve that will start there,
   keeping each knot's inputs, then run the backward pass's tail (knots T-1 .. 1,
   RH5_BACKWARD_TAIL) at the regularization init_reg (as rh5_solver_solve's: < 0 is reg_min)
   and the warm start's feasibility. That solve's first derivative pass skips every knot
   prepared at the same inputs bit for bit, so after a new x0 and xs[0] (an MPC's measured
   state) only knot 0 and the knots whose inputs changed are differentiated; where none
   changed and the solve starts at init_reg, its first backward pass computes knot 0 alone
   (RH5_BACKWARD_HEAD). Its iterates are those of a solve without preparation, bit for bit
   (the box QP's warm start k the tail wrote over is put back where the tail is not taken).
   Any derivative pass, init, retarget and rh5_solver_clear_policy forget what was prepared.
   0, RH5_SOLVER_EINPUT (non-finite warm start or init_reg) or RH5_SOLVER_FUNCTION /
   RH5_SOLVER_ASSEMBLY (no derivatives kept; a tail that fails is not kept either, and the
   solve meets the failure itself). */
int rh5_solver_prepare(rh5_solver *s, double init_reg);
/* Knots whose derivatives the last solve's first derivative pass took from the preparation. */
int rh5_solver_derivatives_reused(const rh5_solver *s);
/* Whether the last solve's first backward pass took the prepared tail (1) or not (0). */
int rh5_solver_backward_reused(const rh5_solver *s);
int rh5_solver_set_x0(rh5_solver *s, const double *x0);
int rh5_solver_set_params(rh5_solver *s, int knot, const double *p);
/* xs [(T+1) nx], us [sum nu] packed; NULL: x0 everywhere / zero controls. */
int rh5_solver_warm_start(rh5_solver *s, const double *xs, const double *us, int is_feasible);
/* init_reg < 0: reg_min. Returns the status (also in rh5_solver_result). */
int rh5_solver_solve(rh5_solver *s, int max_iter, double init_reg);
void rh5_solver_result(const rh5_solver *s, rh5_result *out);
const double *rh5_solver_xs(const rh5_solver *s);      /* [(T+1) nx] */
const double *rh5_solver_us(const rh5_solver *s);      /* [sum nu] */
/* Knot t's contact forces [nc of its structure] at the returned trajectory. */
const double *rh5_solver_forces(const rh5_solver *s, int knot);
const rh5_iteration *rh5_solver_log(const rh5_solver *s); /* [iterations] */
/* The last backward pass at the returned trajectory (the feedback policy of an MPC):
   Vx [(T+1) ndx], Vxx [(T+1) ndx ndx] (row-major per knot), K [sum nu, ndx] packed per knot
   in knot order (row-major nu_t x ndx blocks), k [sum nu]; du = k + K dx with dx = x ⊖ x_t
   is the controller's correction in rh5opt.solvers' sign convention (K, k as ddp.DDP holds). */
const double *rh5_solver_Vx(const rh5_solver *s);
const double *rh5_solver_Vxx(const rh5_solver *s);
const double *rh5_solver_K(const rh5_solver *s);
const double *rh5_solver_k(const rh5_solver *s);
/* For an outer loop (outer.c): knot t's parameter vector as the solver holds it; the stopping
   tolerance of the next solves; K and k set to zero, as in a freshly initialized solver (the
   box QP starts from the previous k, so a reused solver would otherwise not take the
   iterates of a new one). */
const double *rh5_solver_params(const rh5_solver *s, int knot);
int rh5_solver_set_stop(rh5_solver *s, double th_stop);
void rh5_solver_clear_policy(rh5_solver *s);

/* ---- outer.c: hard inequality constraints c(x, u) <= 0 by the augmented-Lagrangian outer
 * loop of rh5opt.solvers.augmented_lagrangian (its docstring states the algorithm; this is
 * its default "first-order" schedule, step for step, on the solver above: every inner solve
 * warm-started from the previous one, at its last regularization).
 *
 * Each constraint term of a knot is a shifted penalty 0.5 scale sum rho_i max(c_i + s_i, 0)^2
 * inside the knot's cost, whose shifts s and penalties rho are entries of the knot's
 * parameter vector; the loop sets them between inner solves. Blocks (one term at one knot)
 * are ordered by the knots of rh5_outer_problem.knots, then by the terms of the structure;
 * rows by block, then by row: every per-row array below is in that order. scale is dt on
 * running knots, 1 elsewhere. Caller-owned memory (rh5_outer_workspace_size bytes), nothing
 * allocated, no global state. */

/* The constraint terms of one knot structure: c(x, u, p, forces) -> c (every term's rows,
   stacked in term order, dense), forces the knot's contact forces as calc computes them. */
typedef struct {
    rh5_function fn;      /* fn.fn NULL: the structure has no constraint term */
    int n_terms;
    const int *rows;      /* [n_terms] rows per term */
    const int *shift_at;  /* [n_terms] offset of the term's shifts in the parameter vector */
    const int *rho_at;    /* [n_terms] offset of its penalties */
    const double *rho0;   /* [n_terms] initial penalty (the barrier weight) */
} rh5_constraints;

typedef struct {
    double th_viol;         /* primal tolerance: max pi */
    double th_stop;         /* the inner solver's final tolerance */
    double th_stop_initial; /* the first inner solve's (then following the residual, at most
                               stop_factor-fold per outer iteration, down to th_stop) */
    double stop_factor, rho_factor, rho_max, rho_stall, stall_ratio;
    int stall_outer, max_outer;
} rh5_outer_settings;

/* AugmentedLagrangian's defaults (th_stop 5e-5, th_stop_initial 1e-3). */
void rh5_outer_settings_default(rh5_outer_settings *settings);

typedef struct {
    const rh5_constraints *sets; /* [n_structures of the rh5_problem] */
    int n_knots;
    const int *knots;            /* [n_knots] the knots with constraint terms, in block order */
    int log_capacity;            /* inner iterations recorded over all outer iterations */
    rh5_outer_settings settings;
} rh5_outer_problem;

enum { RH5_UPDATE_NONE = 0, RH5_UPDATE_MULTIPLIERS = 1, RH5_UPDATE_PENALTIES = 2,
       RH5_UPDATE_POLISH = 3 };

/* One outer iteration (rh5opt's OuterRecord): the inner solve and the update after it. */
typedef struct {
    double inner_tolerance, stop, cost, objective, max_violation, primal_residual, rho_max;
    double time;          /* seconds (CLOCK_MONOTONIC; 0 with RH5_NO_CLOCK) */
    int inner_iterations, inner_status, rho_increased, update;
} rh5_outer_iteration;

enum {
    RH5_OUTER_CONVERGED = 0,
    RH5_OUTER_MAX_ITER = 1,     /* the inner iteration budget (max_iter) was spent */
    RH5_OUTER_NAN = 3,          /* an inner solve met non-finite values */
    RH5_OUTER_INNER_FAILED = 6, /* an inner solve ended with RH5_SOLVER_ASSEMBLY/FUNCTION */
    RH5_OUTER_INFEASIBLE = 7,   /* with evidence: see rh5_outer_result */
    RH5_OUTER_STOPPED = 8,      /* the inner solver broke down (reg_max) below the cap */
    RH5_OUTER_MAX_OUTER = 9     /* max_outer outer iterations without convergence */
};

typedef struct {
    int status, outer_iterations, iterations; /* iterations: inner, in all */
    int inner_status;        /* the last inner solve's RH5_SOLVER_* */
    double cost;             /* objective + the penalty terms at the initial penalties */
    double objective, max_violation, primal_residual;
    /* RH5_OUTER_INFEASIBLE: the worst row (block, its row), the primal residual stall_outer
       outer iterations before and now, the row's penalty then and now */
    int worst_block, worst_row;
    double residual_before, residual_now, rho_then, rho_now;
} rh5_outer_result;

typedef struct rh5_outer rh5_outer;

/* The number of blocks and rows of (p, o); -1 for an invalid description. */
int64_t rh5_outer_rows(const rh5_problem *p, const rh5_outer_problem *o, int64_t *blocks);
int64_t rh5_outer_workspace_size(const rh5_problem *p, const rh5_outer_problem *o);
/* The outer loop over `solver` (initialized for p, log_capacity >= o->log_capacity); both
   descriptions must outlive it. 0 or RH5_SOLVER_EPROBLEM / EWORKSPACE. */
int rh5_outer_init(void *mem, int64_t bytes, const rh5_problem *p, const rh5_outer_problem *o,
                   rh5_solver *solver, rh5_outer **outer);
/* One hard solve from (xs, us) (as rh5_solver_warm_start; NULL: x0 / zero controls),
   max_iter inner iterations in all, init_reg < 0: reg_min. Returns the status; the
   trajectory is the solver's (rh5_solver_xs, rh5_solver_us). */
int rh5_outer_solve(rh5_outer *o, const double *xs, const double *us, int is_feasible,
                    int max_iter, double init_reg);
void rh5_outer_result_get(const rh5_outer *o, rh5_outer_result *out);
const rh5_outer_iteration *rh5_outer_log(const rh5_outer *o);  /* [outer_iterations] */
const rh5_iteration *rh5_outer_inner_log(const rh5_outer *o);  /* [iterations] */
/* Per row at the end: c at the returned trajectory, the multipliers lambda+ of the shifted
   terms (the constraint's own is scale lambda+) and the penalties. */
const double *rh5_outer_constraints(const rh5_outer *o);
const double *rh5_outer_multipliers(const rh5_outer *o);
const double *rh5_outer_penalties(const rh5_outer *o);

#ifdef __cplusplus
}
#endif
#endif
