/* The line-search rollout of DDP / FDDP / box-FDDP in one call (part of the runtime
 * library, rh5_runtime.h;
 * driven from Python by rh5opt/runtime/rollout.py).
 *
 * Robot-agnostic: the knots' value functions and the state manifold's integrate and
 * difference are CasADi-generated C functions, reached through function pointers with
 * CasADi's calling convention
 *     int f(const double** arg, double** res, long long* iw, double* w, int mem).
 * Knot functions take (x, u, p) and write (xnext, cost, costs, forces, a); the res
 * pointers of every knot are given by the caller (they point into its rollout cache).
 * integrate takes (x, dx) -> x ⊕ dx, difference (x0, x1) -> x1 ⊖ x0.
 *
 * Per trial, for t = 0..T, exactly as DDP._forward_pass in Python:
 *     x_t   = xnext_{t-1} (x0 at t = 0), or with keep_gaps x_t = xnext_{t-1} ⊕ (α−1) f_t
 *     u_t   = us_t − α k_t − K_t (x_t ⊖ xs_t), clipped into [lb, ub] at bounded knots
 *     cost += knot_t(x_t, u_t); fail at t if cost is not in (−inf, 1e30);
 *     fail after t < T if |xnext_t|² is not below 1e60 (NaN included).
 */

#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include "rh5_runtime.h"

static const double RH5_HUGE = 1e30;


/* Returns 0 on success, 1 for a non-finite (or huge) cost at *failed_knot, 2 for a
 * non-finite state after *failed_knot, 3 if a CasADi function reported an error.
 *
 * Arrays (all float64 unless stated):
 *   nus[T]                 controls per knot (int)
 *   x0[nx], xs[(T+1) nx], us[sum nus], k[sum nus], K[sum nus * ndx] (row-major per knot)
 *   fs[(T+1) ndx]          gaps (read only with keep_gaps)
 *   bounded[T] (uint8), lb/ub[sum nus]: clipping at knots with bounded[t] (NULL: none)
 *   fn[T+1], params[T+1]   knot function pointers and their parameter vectors
 *   res[5 (T+1)]           output pointers per knot (entries may be NULL)
 *   seen_x[T+1], seen_u[T+1], seen_flag[T+1]: where to record x_t, u_t and a 1 (uint8)
 *   xs_try[(T+1) nx], us_try[sum nus]: the trial
 *   dxs[(T+1) ndx]         if not NULL: xs_t ⊖ xs_try_t for every knot (FDDP's gap model)
 *   arg/resw: pointer scratch of at least max sz_arg / sz_res entries, iw/w: work
 *   scratch[2 ndx + max nu]
 */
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
    double *scratch, double *cost_out, int *failed_knot)
{
    rh5_casadi_fn integrate = (rh5_casadi_fn)integrate_fn;
    rh5_casadi_fn difference = (rh5_casadi_fn)difference_fn;
    double *step = scratch;          /* (α−1) f_t */
    double *dx = scratch + ndx;      /* x_t ⊖ xs_t */
    double *u = scratch + 2 * ndx;   /* the trial control */
    const double *xnext = x0;
    double cost = 0.0;
    ptrdiff_t offset = 0;            /* into the stacked controls */
    *failed_knot = -1;
    *cost_out = NAN;
    for (int t = 0; t <= T; ++t) {
        double *x = xs_try + (ptrdiff_t)t * nx;
        const double *xs_t = xs + (ptrdiff_t)t * nx;
        if (keep_gaps) {
            const double *f = fs + (ptrdiff_t)t * ndx;
            for (int i = 0; i < ndx; ++i) step[i] = f[i] * (alpha - 1.0);
            arg[0] = xnext; arg[1] = step; resw[0] = x;
            if (integrate(arg, resw, iw, w, 0)) { *failed_knot = t; return 3; }
        } else if (x != xnext) {
            memcpy(x, xnext, sizeof(double) * (size_t)nx);
        }
        int nu = t < T ? nus[t] : 0;
        double *u_try = us_try + offset;
        if (nu) {
            const double *us_t = us + offset, *k_t = k + offset;
            const double *K_t = K + offset * ndx;
            arg[0] = xs_t; arg[1] = x; resw[0] = dx;
            if (difference(arg, resw, iw, w, 0)) { *failed_knot = t; return 3; }
            for (int i = 0; i < nu; ++i) {
                const double *row = K_t + (ptrdiff_t)i * ndx;
                double Kdx = 0.0;
                for (int j = 0; j < ndx; ++j) Kdx += row[j] * dx[j];
                u[i] = (us_t[i] - alpha * k_t[i]) - Kdx;
            }
            if (bounded && bounded[t]) {
                const double *lb_t = lb + offset, *ub_t = ub + offset;
                for (int i = 0; i < nu; ++i) {  /* np.minimum(np.maximum(u, lb), ub): NaN stays */
                    double v = u[i];
                    if (v < lb_t[i]) v = lb_t[i];
                    if (v > ub_t[i]) v = ub_t[i];
                    u[i] = v;
                }
            }
            memcpy(u_try, u, sizeof(double) * (size_t)nu);
        }
        double *const *r = (double *const *)(res + 5 * (ptrdiff_t)t);
        arg[0] = x; arg[1] = u_try; arg[2] = (const double *)params[t];
        for (int i = 0; i < 5; ++i) resw[i] = r[i];
        if (((rh5_casadi_fn)fn[t])(arg, resw, iw, w, 0)) { *failed_knot = t; return 3; }
        memcpy((double *)seen_x[t], x, sizeof(double) * (size_t)nx);
        if (nu) memcpy((double *)seen_u[t], u_try, sizeof(double) * (size_t)nu);
        *(unsigned char *)seen_flag[t] = 1;
        cost += r[1][0];
        if (!(-INFINITY < cost && cost < RH5_HUGE)) {
            *failed_knot = t;
            *cost_out = cost;
            return 1;
        }
        if (t < T) {
            xnext = r[0];
            double sq = 0.0;
            for (int i = 0; i < nx; ++i) sq += xnext[i] * xnext[i];
            if (!(sq < RH5_HUGE * RH5_HUGE)) {
                *failed_knot = t;
                *cost_out = cost;
                return 2;
            }
        }
        offset += nu;
    }
    if (dxs) {
        for (int t = 0; t <= T; ++t) {
            arg[0] = xs_try + (ptrdiff_t)t * nx; arg[1] = xs + (ptrdiff_t)t * nx;
            resw[0] = dxs + (ptrdiff_t)t * ndx;
            if (difference(arg, resw, iw, w, 0)) { *failed_knot = t; return 3; }
        }
    }
    *cost_out = cost;
    return 0;
}
