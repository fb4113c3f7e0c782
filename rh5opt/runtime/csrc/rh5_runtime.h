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
 *   rollout.c   the line-search trial (DDP._forward_pass is the reference).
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

#define RH5_RUNTIME_ABI_VERSION 2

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

#ifdef __cplusplus
}
#endif
#endif
