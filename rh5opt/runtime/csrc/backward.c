/*
 * rh5opt native backward pass of DDP / FDDP / box-FDDP (part of the runtime library,
 * rh5_runtime.h; driven from Python by rh5opt/runtime/backward.py).
 *
 * It computes what rh5opt/solvers/ddp.py (DDP.backward_pass, DDP._compute_gains),
 * fddp.py (BoxFDDP._compute_gains, FDDP._prepare_expected_improvement) and box_qp.py
 * (solve_box_qp) compute, with the same algorithm, the same regularization and the same
 * failure tests, so that both take the same iterates (to rounding). The Python code is
 * the reference; where this file departs from its operation order, a comment says so.
 *
 * Matrices are row-major with explicit leading dimensions; per-knot inputs may have any
 * element strides (C- or Fortran-ordered views). No BLAS: the matrices are small, and a
 * register-tiled A'B kernel written with GCC/Clang vector extensions is faster than
 * calling BLAS once per product.
 *
 * Never compile this file with -ffast-math: the failure tests rely on IEEE NaN semantics.
 */

#include <limits.h>
#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include "rh5_runtime.h"

/* Failure codes (rh5_runtime.h): RH5_FAIL_CHOLESKY: Quu (plus preg) not positive definite;
 * RH5_FAIL_BOX_QP: free block of the box-QP Hessian not positive definite; RH5_FAIL_VALUE:
 * value function holds NaN/inf or entries >= 1e30. */

/* Crocoddyl treats magnitudes >= 1e30 like NaN; ddp.py tests squared norms < 1e60. */
#define RH5_HUGE_SQUARED (1e30 * 1e30)

int rh5_runtime_abi_version(void) { return RH5_RUNTIME_ABI_VERSION; }

/* ------------------------------------------------------------------ small kernels */

/*
 * Register tiles of MR rows x NV vectors of VW doubles, chosen by the instruction set the
 * file is compiled for (library.py passes -march=native): with AVX-512's 32 registers an
 * 8 x 2 tile of 8-double vectors (16 accumulators), with AVX/AVX2's 16 registers a 4 x 2
 * tile of 4-double vectors, and with 128-bit vectors only (SSE2, NEON) a 4 x 4 tile of
 * 2-double vectors. Measured on the AMD EPYC (Zen 5, KVM) machine of issue 25, best of
 * interleaved rounds of the factored backward pass's three products at RH5-full's sizes
 * (nv 38, nu 32: R = G D, Lzz + D'H', Qxx - Qux'K), microseconds, one run:
 *     8 x 2 tile of 4-double vectors        12.0  10.1  4.4  (this file's choice until then)
 *     8 x 2 tile of 8-double vectors        10.2   7.9  3.7
 *       and the edge's 4 columns as a vector  8.2   7.8  3.5  (tile_half)
 * (an 8 x 3 tile of 8-double vectors was faster at RH5-full's sizes in another run, 10.6
 * 6.8 3.5 against 11.5 7.3 4.2, but slower at W2's nv 21, nu 15, where its 24 columns cross
 * the diagonal); at W2's sizes 2.0 1.7 0.7 against 1.6 1.7 0.7. The whole factored_q: 29.6
 * against 23.4 us at RH5-full's sizes, 7.5 against 6.5 at W2's. On a Sapphire Rapids Xeon
 * (ndx 42, nu 15) 8-double vectors had not been faster than 4-double ones, nor slower.
 * Every entry is the same sum in the same order whatever the tile (gemm_tn), so the choice
 * moves no bit.
 */
#if !defined(VW) && !defined(MR) && !defined(NV) /* (all three may be -D'efined to experiment) */
#if defined(__AVX512F__)
#define VW 8
#define MR 8
#define NV 2
#elif defined(__AVX__)
#define VW 4
#define MR 4
#define NV 2
#else
#define VW 2
#define MR 4
#define NV 4
#endif
#endif
#define NR (NV * VW)

typedef double vec __attribute__((vector_size(VW * sizeof(double))));
/* dot's vectors: at most 4 doubles, as before the 8-double tiles: its order of additions
 * depends on the width (and the box QP's and the gap model's values with it) */
#define DW (VW > 4 ? 4 : VW)
typedef double dvec __attribute__((vector_size(DW * sizeof(double))));

static inline vec vload(const double *p)
{
    vec v;
    memcpy(&v, p, sizeof v);
    return v;
}

static inline dvec dload(const double *p)
{
    dvec v;
    memcpy(&v, p, sizeof v);
    return v;
}

static inline void vstore(double *p, vec v) { memcpy(p, &v, sizeof v); }

static inline vec splat(double x)
{
    vec v; /* not (vec){0} + x: that costs an addition (0 + -0 = 0) */
    for (int i = 0; i < VW; ++i)
        v[i] = x;
    return v;
}

static inline int imin(int a, int b) { return a < b ? a : b; }

enum { SET = 0, ADD = 1, SUB = 2 }; /* C = acc, C = D + acc, C = D - acc */

static inline double combine(int mode, double acc, double d)
{
    return mode == SET ? acc : (mode == ADD ? d + acc : d - acc);
}

/*
 * One tile of C = A'B: rows [0, mr) of C, columns [0, nv*VW). A is K x (>= mr), B is
 * K x (>= nv*VW), both row-major; D (if mode != SET) is read with strides (drs, dcs).
 * Called with constant mr and nv so that the accumulators live in registers.
 */
static inline __attribute__((always_inline)) void
tile_vec(const int mr, const int nv, int K, const double *A, ptrdiff_t lda, const double *B,
         ptrdiff_t ldb, double *C, ptrdiff_t ldc, int mode, const double *D, ptrdiff_t drs,
         ptrdiff_t dcs)
{
    vec acc[MR][NV];
    for (int r = 0; r < mr; ++r)
        for (int c = 0; c < nv; ++c)
            acc[r][c] = splat(0.0);
    for (int k = 0; k < K; ++k) {
        const double *a = A + k * lda;
        const double *b = B + k * ldb;
        vec bv[NV];
        for (int c = 0; c < nv; ++c)
            bv[c] = vload(b + c * VW);
        for (int r = 0; r < mr; ++r) {
            const vec ar = splat(a[r]);
            for (int c = 0; c < nv; ++c)
                acc[r][c] += ar * bv[c];
        }
    }
    for (int r = 0; r < mr; ++r) {
        double *Cr = C + r * ldc;
        const double *Dr = mode == SET ? NULL : D + r * drs;
        if (mode == SET) {
            for (int c = 0; c < nv; ++c)
                vstore(Cr + c * VW, acc[r][c]);
        } else if (dcs == 1) {
            /* D's rows contiguous (the C-ordered Lzz, Q of the solver): the same additions
             * as combine's, a vector at a time (a scalar epilogue was half the time of
             * these products at nz 57; perf annotate, issue 25) */
            for (int c = 0; c < nv; ++c)
                vstore(Cr + c * VW, mode == ADD ? vload(Dr + c * VW) + acc[r][c]
                                                : vload(Dr + c * VW) - acc[r][c]);
        } else {
            double row[NR];
            memcpy(row, acc[r], (size_t)nv * sizeof(vec));
            for (int c = 0; c < nv * VW; ++c)
                Cr[c] = combine(mode, row[c], Dr[c * dcs]);
        }
    }
}

/* a b + c, fused where the vector tiles' products are (gcc contracts those; for the
 * scalar edge it did not always, e.g. at a constant single row, so fma is explicit). */
#if defined(__FMA__) || defined(__ARM_FEATURE_FMA)
#define MADD(a, b, c) fma(a, b, c)
#else
#define MADD(a, b, c) ((c) + (a) * (b))
#endif

/* The same for any mr <= MR, nr < VW columns (the right edge). Called with constant mr
 * and nr (tile_edge) so that the accumulators live in registers: with run-time bounds
 * they lived on the stack, and this edge (one column of 57) took 15 % of R = G D at nz 57
 * (perf annotate, issue 25). Not a vector tile over the last VW columns: gcc 12 left
 * that one's products unfused for a single row, which changed the last bit of an entry. */
static inline __attribute__((always_inline)) void tile_scalar(int mr, int nr, int K, const double *A, ptrdiff_t lda, const double *B,
                        ptrdiff_t ldb, double *C, ptrdiff_t ldc, int mode, const double *D,
                        ptrdiff_t drs, ptrdiff_t dcs)
{
    double acc[MR][VW] = {{0.0}}; /* (all of it: gcc 12 saw the rest as maybe unset) */
    for (int k = 0; k < K; ++k) {
        const double *a = A + k * lda;
        const double *b = B + k * ldb;
        for (int r = 0; r < mr; ++r)
            for (int c = 0; c < nr; ++c)
                acc[r][c] = MADD(a[r], b[c], acc[r][c]);
    }
    for (int r = 0; r < mr; ++r)
        for (int c = 0; c < nr; ++c)
            C[r * ldc + c] = combine(mode, acc[r][c], mode == SET ? 0.0 : D[r * drs + c * dcs]);
}

/* tile_scalar with constant mr and nr. */
static void tile_edge(int mr, int nr, int K, const double *A, ptrdiff_t lda, const double *B,
                      ptrdiff_t ldb, double *C, ptrdiff_t ldc, int mode, const double *D,
                      ptrdiff_t drs, ptrdiff_t dcs)
{
#define EDGE_CASE(mr_, nr_)                                                                \
    case (mr_) * VW + (nr_):                                                               \
        tile_scalar(mr_, nr_, K, A, lda, B, ldb, C, ldc, mode, D, drs, dcs); return;
#if VW == 8 /* nr is 1 ... 7 */
#define EDGE_ROW(mr_) EDGE_CASE(mr_, 1) EDGE_CASE(mr_, 2) EDGE_CASE(mr_, 3) EDGE_CASE(mr_, 4) \
    EDGE_CASE(mr_, 5) EDGE_CASE(mr_, 6) EDGE_CASE(mr_, 7)
#else /* VW 4: 1 ... 3 */
#define EDGE_ROW(mr_) EDGE_CASE(mr_, 1) EDGE_CASE(mr_, 2) EDGE_CASE(mr_, 3)
#endif
    switch (mr * VW + nr) {
#if VW >= 4
    EDGE_ROW(1) EDGE_ROW(2) EDGE_ROW(3) EDGE_ROW(4)
#if MR == 8
    EDGE_ROW(5) EDGE_ROW(6) EDGE_ROW(7) EDGE_ROW(8)
#endif
#else /* VW 2: nr is 1 */
    EDGE_CASE(1, 1) EDGE_CASE(2, 1) EDGE_CASE(3, 1) EDGE_CASE(4, 1)
#endif
    default:
        tile_scalar(mr, nr, K, A, lda, B, ldb, C, ldc, mode, D, drs, dcs);
    }
#undef EDGE_ROW
#undef EDGE_CASE
}

#if VW == 8 && defined(__FMA__)
#include <immintrin.h>
/*
 * With 8-double tiles, the right edge's first 4 columns as one 4-double vector per row
 * (gemm_tn): RH5-full's nz 108 and ndx 76 leave 4 columns past their last 8-double
 * vector, which the scalar edge took 2.6 % of the whole W2 solve for (perf, issue 25).
 * The fused multiply-adds are explicit (_mm256_fmadd_pd, each a fma() of tile_scalar's):
 * gcc 12 left a product of the 4-double vector tile unfused for a single row (above).
 */
static inline __attribute__((always_inline)) void
tile_half(const int mr, int K, const double *A, ptrdiff_t lda, const double *B,
          ptrdiff_t ldb, double *C, ptrdiff_t ldc, int mode, const double *D, ptrdiff_t drs,
          ptrdiff_t dcs)
{
    __m256d acc[MR];
    for (int r = 0; r < mr; ++r)
        acc[r] = _mm256_setzero_pd();
    for (int k = 0; k < K; ++k) {
        const double *a = A + k * lda;
        const __m256d b = _mm256_loadu_pd(B + k * ldb);
        for (int r = 0; r < mr; ++r)
            acc[r] = _mm256_fmadd_pd(_mm256_set1_pd(a[r]), b, acc[r]);
    }
    for (int r = 0; r < mr; ++r) {
        double *Cr = C + r * ldc;
        const double *Dr = mode == SET ? NULL : D + r * drs;
        if (mode == SET) {
            _mm256_storeu_pd(Cr, acc[r]);
        } else if (dcs == 1) {
            const __m256d d = _mm256_loadu_pd(Dr);
            _mm256_storeu_pd(Cr, mode == ADD ? _mm256_add_pd(d, acc[r])
                                             : _mm256_sub_pd(d, acc[r]));
        } else {
            double row[4];
            _mm256_storeu_pd(row, acc[r]);
            for (int c = 0; c < 4; ++c)
                Cr[c] = combine(mode, row[c], Dr[c * dcs]);
        }
    }
}

#define HALF_CASE(mr_)                                                                     \
    case mr_: tile_half(mr_, K, Ai, lda, B + j0, ldb, Cij, ldc, mode, Dij, drs, dcs); break;
#define HALF_TILE 1
#endif

#define TILE_CASE(mr_, nv_)                                                                \
    case mr_: tile_vec(mr_, nv_, K, Ai, lda, Bj, ldb, Cij, ldc, mode, Dij, drs, dcs); break;
#if MR == 4
#define TILE_ROWS(nv_)                                                                     \
    switch (mr) { TILE_CASE(4, nv_) TILE_CASE(3, nv_) TILE_CASE(2, nv_) TILE_CASE(1, nv_) }
#elif MR == 8
#define TILE_ROWS(nv_)                                                                     \
    switch (mr) { TILE_CASE(8, nv_) TILE_CASE(7, nv_) TILE_CASE(6, nv_) TILE_CASE(5, nv_)  \
                  TILE_CASE(4, nv_) TILE_CASE(3, nv_) TILE_CASE(2, nv_) TILE_CASE(1, nv_) }
#else
#error "MR must be 4 or 8"
#endif

/*
 * C (m x n) = A'B combined with D by mode; A is K x m, B is K x n. Each entry is the sum
 * over k in increasing order, as a plain dot product would give it. With lower != 0 only
 * the entries on and below the diagonal are guaranteed (tiles crossing the diagonal also
 * write some entries above it; callers mirror the lower triangle afterwards).
 */
static void gemm_tn(int m, int n, int K, const double *A, ptrdiff_t lda, const double *B,
                    ptrdiff_t ldb, double *C, ptrdiff_t ldc, int mode, const double *D,
                    ptrdiff_t drs, ptrdiff_t dcs, int lower)
{
    for (int i0 = 0; i0 < m; i0 += MR) {
        const int mr = imin(MR, m - i0);
        int jend = n;
        if (lower) {
            jend = ((i0 + mr + NR - 1) / NR) * NR;
            if (jend > n)
                jend = n;
        }
        const double *Ai = A + i0;
        int j0 = 0;
        for (; j0 + NR <= jend; j0 += NR) {
            const double *Bj = B + j0;
            double *Cij = C + i0 * ldc + j0;
            const double *Dij = mode == SET ? NULL : D + i0 * drs + j0 * dcs;
            TILE_ROWS(NV)
        }
        for (; j0 + VW <= jend; j0 += VW) {
            const double *Bj = B + j0;
            double *Cij = C + i0 * ldc + j0;
            const double *Dij = mode == SET ? NULL : D + i0 * drs + j0 * dcs;
            TILE_ROWS(1)
        }
#ifdef HALF_TILE
        if (j0 + 4 <= jend) {
            double *Cij = C + i0 * ldc + j0;
            const double *Dij = mode == SET ? NULL : D + i0 * drs + j0 * dcs;
            switch (mr) { HALF_CASE(8) HALF_CASE(7) HALF_CASE(6) HALF_CASE(5)
                          HALF_CASE(4) HALF_CASE(3) HALF_CASE(2) HALF_CASE(1) }
            j0 += 4;
        }
#endif
        if (j0 < jend)
            tile_edge(mr, jend - j0, K, Ai, lda, B + j0, ldb, C + i0 * ldc + j0, ldc, mode,
                      mode == SET ? NULL : D + i0 * drs + j0 * dcs, drs, dcs);
    }
}

/* Copy the lower triangle of the n x n matrix C onto its upper triangle, in blocks of
 * 8 x 8 so that the column reads stay in a few cache lines: row by row, the reads of a
 * column of RH5-full's 88 x 88 Vxx (62 KB, more than the L1 cache) missed the cache at each
 * entry (perf annotate: ~1 % of the whole solve on that loop, issue 25). */
static void mirror_lower(int n, double *C, ptrdiff_t ldc)
{
    enum { B = 8 };
    for (int i0 = 0; i0 < n; i0 += B) {
        const int ie = imin(n, i0 + B);
        for (int j0 = i0; j0 < n; j0 += B) {
            const int je = imin(n, j0 + B);
            if (j0 > i0 && ie - i0 == B && je - j0 == B) {
                /* a whole block off the diagonal, with constant bounds that gcc unrolls:
                 * 1.97 -> 1.19 us for RH5-full's 76 x 76 Vxx (issue 25) */
                double *dst = C + i0 * ldc + j0;
                const double *src = C + j0 * ldc + i0;
                for (int i = 0; i < B; ++i)
                    for (int j = 0; j < B; ++j)
                        dst[i * ldc + j] = src[j * ldc + i];
                continue;
            }
            for (int i = i0; i < ie; ++i)
                for (int j = j0 > i + 1 ? j0 : i + 1; j < je; ++j)
                    C[i * ldc + j] = C[j * ldc + i];
        }
    }
}

/*
 * x'y with four vector accumulators. A plain loop would be summed in order, one latency-
 * bound addition at a time (the compiler may not reorder it); BLAS's ddot, which numpy
 * uses, does not sum in order either.
 */
static double dot(int n, const double *x, const double *y)
{
    dvec a0 = {0}, a1 = {0}, a2 = {0}, a3 = {0};
    int i = 0;
    for (; i + 4 * DW <= n; i += 4 * DW) {
        a0 += dload(x + i) * dload(y + i);
        a1 += dload(x + i + DW) * dload(y + i + DW);
        a2 += dload(x + i + 2 * DW) * dload(y + i + 2 * DW);
        a3 += dload(x + i + 3 * DW) * dload(y + i + 3 * DW);
    }
    for (; i + DW <= n; i += DW)
        a0 += dload(x + i) * dload(y + i);
    a0 = (a0 + a1) + (a2 + a3);
    double s = 0.0;
    for (int l = 0; l < DW; ++l)
        s += a0[l];
    for (; i < n; ++i)
        s += x[i] * y[i];
    return s;
}

/* y = A x for an n x n row-major A. */
static void matvec(int n, const double *A, ptrdiff_t lda, const double *x, double *y)
{
    for (int i = 0; i < n; ++i)
        y[i] = dot(n, A + i * lda, x);
}

/* y = A' x for a rows x cols row-major A: the rows of A scaled by x and summed in row order
 * (the order of numpy's A.T @ x that the Python reference evaluates). */
static void matvec_t(int rows, int cols, const double *A, ptrdiff_t lda, const double *x,
                     double *y)
{
    for (int i = 0; i < cols; ++i)
        y[i] = 0.0;
    for (int r = 0; r < rows; ++r) {
        const double a = x[r];
        const double *Ar = A + r * lda;
        for (int i = 0; i < cols; ++i)
            y[i] += Ar[i] * a;
    }
}

/*
 * In-place lower Cholesky factor of the n x n matrix L (only its lower triangle is read
 * and written). Returns 0, or j + 1 if the j-th pivot is not positive (or NaN), which is
 * when LAPACK's dpotrf reports info = j + 1.
 */
static int cholesky(int n, double *L, ptrdiff_t ld)
{
    for (int j = 0; j < n; ++j) {
        double *Lj = L + j * ld;
        const double s = Lj[j] - dot(j, Lj, Lj);
        if (!(s > 0.0))
            return j + 1;
        const double d = sqrt(s);
        Lj[j] = d;
        for (int i = j + 1; i < n; ++i) {
            double *Li = L + i * ld;
            Li[j] = (Li[j] - dot(j, Li, Lj)) / d;
        }
    }
    return 0;
}

/* One row of a triangular substitution: B_i -= sum_p l[p * step] B_p over p in [p0, p1),
 * then B_i *= 1 / diag (the reciprocal, as OpenBLAS's trsm). l[p * step] is L[i][p]
 * (step 1, forward) or L[p][i] (step ld, backward). */
static inline void substitute_row(double *Bi, const double *B, ptrdiff_t ldb, const double *l,
                                  ptrdiff_t step, int p0, int p1, double diag, int m)
{
    for (int p = p0; p < p1; ++p) {
        const double lp = l[p * step];
        const double *Bp = B + p * ldb;
        for (int c = 0; c < m; ++c)
            Bi[c] -= lp * Bp[c];
    }
    const double r = 1.0 / diag;
    for (int c = 0; c < m; ++c)
        Bi[c] *= r;
}

/* Solve (L L') X = B in place for the n x m row-major B (L from cholesky). */
static void cholesky_solve(int n, const double *L, ptrdiff_t ld, double *B, int m, ptrdiff_t ldb)
{
    for (int i = 0; i < n; ++i)
        substitute_row(B + i * ldb, B, ldb, L + i * ld, 1, 0, i, L[i * ld + i], m);
    for (int i = n - 1; i >= 0; --i)
        substitute_row(B + i * ldb, B, ldb, L + i, ld, i + 1, n, L[i * ld + i], m);
}

/*
 * cholesky_solve for many right-hand sides: rows in blocks of MR, the updates of a
 * block by the rows already solved done as one tiled A'B product (with the transposed
 * factor U = L', n x n, for the forward substitution) instead of one axpy per row pair.
 */
static void cholesky_solve_blocked(int n, const double *L, ptrdiff_t ld, double *U, double *B,
                                   int m, ptrdiff_t ldb)
{
    for (int i = 0; i < n; ++i)
        for (int p = 0; p <= i; ++p)
            U[p * n + i] = L[i * ld + p];
    for (int i0 = 0; i0 < n; i0 += MR) { /* L Y = B */
        const int e = imin(n, i0 + MR);
        if (i0 > 0)
            gemm_tn(e - i0, m, i0, U + i0, n, B, ldb, B + i0 * ldb, ldb, SUB, B + i0 * ldb, ldb,
                    1, 0);
        for (int i = i0; i < e; ++i)
            substitute_row(B + i * ldb, B, ldb, L + i * ld, 1, i0, i, L[i * ld + i], m);
    }
    for (int i0 = ((n - 1) / MR) * MR; i0 >= 0; i0 -= MR) { /* L' X = Y */
        const int e = imin(n, i0 + MR);
        if (e < n)
            gemm_tn(e - i0, m, n - e, L + e * ld + i0, ld, B + e * ldb, ldb, B + i0 * ldb, ldb,
                    SUB, B + i0 * ldb, ldb, 1, 0);
        for (int i = e - 1; i >= i0; --i)
            substitute_row(B + i * ldb, B, ldb, L + i, ld, i + 1, e, L[i * ld + i], m);
    }
}

/* numpy's minimum(maximum(v, lo), hi), NaN included. */
static inline double clip(double v, double lo, double hi)
{
    v = v < lo ? lo : v;
    return v > hi ? hi : v;
}

/* ------------------------------------------------------------------------- box QP */

/* Doubles of work that box_qp needs for n variables (besides L). */
#define BOX_QP_WORK(n) (8 * (size_t)(n))

/*
 * min 0.5 x'Hx + q'x  s.t.  lb <= x <= ub by projected Newton, as solve_box_qp in
 * box_qp.py (see there for the algorithm). H is n x n, row-major with leading dimension
 * ldh, symmetric (all of it is read). On return: x, clamped[i] (0/1), free_idx[0..nfree)
 * and L, the lower Cholesky factor of the free block (plus reg I) with leading dimension
 * nfree. Returns 0, or RH5_FAIL_BOX_QP if a free block is not positive definite.
 */
static int box_qp(int n, const double *H, ptrdiff_t ldh, const double *q, const double *lb,
                  const double *ub, const double *x_init, int max_iter, double th_acceptstep,
                  double th_grad, double reg, const double *alphas, int n_alphas, double *x_out,
                  int *clamped, int *free_idx, int *nfree_out, double *L, int *iterations,
                  double *work)
{
    double *x = work, *x_new = work + n, *Hx = work + 2 * n, *Hx_new = work + 3 * n;
    double *grad = work + 4 * n, *g = work + 5 * n, *step = work + 6 * n, *rhs = work + 7 * n;
    int nfree = n, it = 0;

    for (int i = 0; i < n; ++i)
        x[i] = clip(x_init[i], lb[i], ub[i]);

    /* The interior shortcut of solve_box_qp (_interior_minimizer). */
    int interior = reg == 0.0;
    for (int i = 0; interior && i < n; ++i)
        interior = lb[i] < x[i] && x[i] < ub[i];
    if (interior) {
        for (int i = 0; i < n; ++i)
            memcpy(L + i * n, H + i * ldh, (size_t)(i + 1) * sizeof(double));
        if (cholesky(n, L, n) == 0) {
            for (int i = 0; i < n; ++i)
                rhs[i] = -q[i];
            cholesky_solve(n, L, n, rhs, 1, 1);
            int inside = 1;
            for (int i = 0; inside && i < n; ++i)
                inside = lb[i] < rhs[i] && rhs[i] < ub[i];
            if (inside) {
                memcpy(x_out, rhs, (size_t)n * sizeof(double));
                for (int i = 0; i < n; ++i) {
                    clamped[i] = 0;
                    free_idx[i] = i;
                }
                *nfree_out = n;
                *iterations = 1;
                return RH5_OK;
            }
        }
    }

    matvec(n, H, ldh, x, Hx);
    for (it = 1; it <= max_iter; ++it) {
        for (int i = 0; i < n; ++i)
            grad[i] = q[i] + Hx[i];
        nfree = 0;
        for (int i = 0; i < n; ++i) {
            clamped[i] = (x[i] == lb[i] && grad[i] > 0.0) || (x[i] == ub[i] && grad[i] < 0.0);
            if (!clamped[i])
                free_idx[nfree++] = i;
        }
        for (int a = 0; a < nfree; ++a) {
            const double *Hrow = H + free_idx[a] * ldh;
            for (int b = 0; b <= a; ++b)
                L[a * nfree + b] = Hrow[free_idx[b]];
            if (reg != 0.0)
                L[a * nfree + a] += reg;
        }
        if (reg != 0.0)
            for (int i = 0; i < n; ++i)
                grad[i] += reg * x[i];
        for (int i = 0; i < n; ++i) {
            g[i] = clamped[i] ? 0.0 : grad[i];
            step[i] = 0.0;
        }
        if (nfree) {
            if (cholesky(nfree, L, nfree) != 0)
                return RH5_FAIL_BOX_QP;
            for (int a = 0; a < nfree; ++a)
                rhs[a] = -g[free_idx[a]];
            cholesky_solve(nfree, L, nfree, rhs, 1, 1);
            for (int a = 0; a < nfree; ++a)
                step[free_idx[a]] = rhs[a];
        }

        const double f_old = 0.5 * dot(n, x, Hx) + dot(n, q, x);
        for (int s = 0; s < n_alphas; ++s) {
            const double alpha = alphas[s];
            for (int i = 0; i < n; ++i)
                x_new[i] = clip(x[i] + alpha * step[i], lb[i], ub[i]);
            matvec(n, H, ldh, x_new, Hx_new);
            const double f_new = 0.5 * dot(n, x_new, Hx_new) + dot(n, q, x_new);
            double expected = 0.0;
            for (int i = 0; i < n; ++i)
                expected += g[i] * (x_new[i] - x[i]);
            if (f_old - f_new > th_acceptstep * expected) {
                double *t = x;
                x = x_new;
                x_new = t;
                t = Hx;
                Hx = Hx_new;
                Hx_new = t;
                break;
            }
        }

        double gmax = 0.0; /* numpy's abs(g).max(initial=0): NaN propagates */
        for (int i = 0; i < n; ++i) {
            const double a = fabs(g[i]);
            if (a > gmax || a != a)
                gmax = a;
        }
        if (gmax <= th_grad)
            break;
    }
    if (it > max_iter)
        it = max_iter;
    memcpy(x_out, x, (size_t)n * sizeof(double));
    *nfree_out = nfree;
    *iterations = it;
    return RH5_OK;
}

/* Standalone box QP (for tests): work holds BOX_QP_WORK(n) doubles, L n*n. */
int rh5_box_qp(int n, const double *H, const double *q, const double *lb, const double *ub,
               const double *x_init, int max_iter, double th_acceptstep, double th_grad,
               double reg, const double *alphas, int n_alphas, double *x, int *clamped,
               int *free_idx, int *nfree, double *L, int *iterations, double *work)
{
    return box_qp(n, H, n, q, lb, ub, x_init, max_iter, th_acceptstep, th_grad, reg, alphas,
                  n_alphas, x, clamped, free_idx, nfree, L, iterations, work);
}


/* ------------------------------------------- products with a factored transition Jacobian */

/*
 * The integrator Jacobians Jq, Jv of a floating-base robot are the identity outside their
 * leading block (the base's 6 x 6): the products with E and N below take the identity
 * part as slices of whole rows and run dense only on that block. identity_block is its
 * size b, the smallest with M[k][j] = (k == j) whenever k >= b or j >= b (0: M = I, n: no
 * structure, still exact: the dense block is then all of M); M NULL: 0.
 */
static int identity_block(int n, const double *M)
{
    if (!M)
        return 0;
    int b = 0;
    for (int k = 0; k < n; ++k) {
        const double *Mk = M + (ptrdiff_t)k * n;
        int last = -1; /* the last column where row k is not e_k' (branch-free: vectorized) */
        for (int j = 0; j < n; ++j)
            last = !(Mk[j] == (j == k ? 1.0 : 0.0)) ? j : last; /* NaN is not the identity */
        if (last >= 0) {
            const int e = (k > last ? k : last) + 1;
            b = e > b ? e : b;
        }
    }
    return b;
}

/* ------------------------------------------------------------- cache warming */

/*
 * Prefetches of the next knot's inputs, a few cache lines at a time (warm_init, in the
 * backward pass below), spread over the current knot's work. All of a knot's lines
 * (~680 for W2) at once left the products as stalled on Lzz and D as no prefetch at all on
 * the EPYC (Zen, KVM) machine of issue 25 (apparently the prefetches beyond the few dozen
 * misses a core keeps in flight were dropped), one volatile load a line instead stalled on
 * the loads themselves; spread out, the prefetches took W2's backward pass from 2.33 ms
 * (the loads) to 2.04 ms per iteration (interleaved, best of 24 solves). Data movement
 * only: no result depends on it.
 */
#define WARM_SPANS 6
typedef struct {
    const unsigned char *p[WARM_SPANS];
    int64_t bytes[WARM_SPANS];
    int n, i, per_step;  /* spans, the current one, lines per warm_step */
    int64_t o, lines;    /* offset in the current span, lines in all */
} warm_cursor;

static inline void warm_step(warm_cursor *w, int lines)
{
    for (; lines > 0 && w->i < w->n; --lines) {
        __builtin_prefetch(w->p[w->i] + w->o, 0, 2);
        w->o += 64;
        if (w->o >= w->bytes[w->i]) {
            ++w->i;
            w->o = 0;
        }
    }
}

/* out[0..m) += c x[0..m) */
static inline void axpy(int m, double c, const double *x, double *out)
{
    for (int i = 0; i < m; ++i)
        out[i] += c * x[i];
}

/* out[0..m) += sum_{k < b} M[k][j] X_k over the block of column j of the n x n M
 * (X_k = X + k ldx), scaled by c. */
static inline void block_column(int n, int b, const double *M, int j, double c,
                                const double *X, ptrdiff_t ldx, int m, double *out)
{
    for (int k = 0; k < b; ++k) {
        const double a = M[(ptrdiff_t)k * n + j];
        if (a != 0.0)
            axpy(m, c * a, X + k * ldx, out);
    }
}

/* out_j += c sum_k M[k][j] X_k for column j of M = blockdiag(B, I) (b = its block). */
static inline void structured_column(int n, int b, const double *M, int j, double c,
                                     const double *X, ptrdiff_t ldx, int m, double *out)
{
    if (c == 0.0)
        return;
    if (j < b)
        block_column(n, b, M, j, c, X, ldx, m, out);
    else
        axpy(m, c, X + j * ldx, out);
}

/*
 * Q = Fz' V1 Fz + Lzz and q = Fz' v1 + Lz for Fz = E + N D (rh5_transition), VT = V1'
 * (V1 itself where it is stored symmetric): with
 *   G' = N' VT   (nv x ndx),  R = V1 Fz = G D + V1 E  (ndx x nz, one product of inner
 *   size nv),  H' = N' R  (nv x nz),  Q = Lzz + D' H' + E' R  (lower triangle, one product
 *   of inner size nv),  q = Lz + D' (N' v1) + E' v1,
 * instead of the dense Fz'(V1 Fz) with inner size ndx twice; E and N enter as row slices
 * (identity parts) and their small dense blocks. R: ndx x nz, X: nv (ndx + nz),
 * tmp: max(ndx, nz). Only Q's lower triangle is written right (the caller mirrors what
 * it reads above the diagonal).
 */
static void factored_q(int ndx, int nz, const rh5_transition *tr, const double *V1,
                       const double *VT, const double *v1, const double *Lzz, ptrdiff_t lrs,
                       ptrdiff_t lcs, const double *Lz, ptrdiff_t ls, double *Qt, double *qt,
                       double *R, double *X, double *tmp, warm_cursor *w)
{
    const int nv = ndx / 2;
    const int ws = w->per_step;
    const double *D = tr->D, *Jq = tr->Jq, *Jv = tr->Jv;
    const double c1 = Jv ? tr->c1 : 0.0, c2 = tr->c2, c3 = Jv ? tr->c3 : 0.0, c4 = tr->c4;
    const int bq = identity_block(nv, Jq), bv = identity_block(nv, Jv);
    double *GT = X, *HT = X + (ptrdiff_t)nv * ndx;
    const double *VTv = VT + (ptrdiff_t)nv * ndx; /* the velocity rows of V1' */

    for (int j = 0; j < nv; ++j) { /* G' = N' V1': rows c3 (Jv' V1')_j + c4 V1'_{nv+j} */
        double *g = GT + (ptrdiff_t)j * ndx;
        const double *vj = VTv + (ptrdiff_t)j * ndx;
        for (int i = 0; i < ndx; ++i)
            g[i] = c4 * vj[i];
        structured_column(nv, bv, Jv, j, c3, VT, ndx, ndx, g);
        warm_step(w, ws);
    }
    gemm_tn(ndx, nz, nv, GT, ndx, D, nz, R, nz, SET, NULL, 0, 0, 0); /* R = G D */
    for (int i = 0; i < ndx; ++i) { /* R_i += (V1 E)_i = sum_k V1[i][k] E_k */
        double *Ri = R + (ptrdiff_t)i * nz;
        const double *wr = V1 + (ptrdiff_t)i * ndx;
        warm_step(w, ws);
        /* q columns: (w_q' Jq) */
        for (int a = bq; a < nv; ++a)
            Ri[a] += wr[a];
        /* (the block's sums column by column, each in registers in the order of k: row by
         * row, every k re-read and re-wrote the same few entries of R_i, a chain of
         * dependent stores and loads that took a third of this function's own time; perf,
         * issue 25. The fused multiply-adds are explicit: written r += f * J, gcc 12 left
         * some unfused, which moved the last bit of entries against the row-by-row form.) */
        for (int a = 0; a < bq; ++a) {
            double r = Ri[a];
            for (int k = 0; k < bq; ++k)
                r = MADD(wr[k], Jq[(ptrdiff_t)k * nv + a], r);
            Ri[a] = r;
        }
        /* v columns: c1 (w_q' Jv) + c2 w_v */
        double *Riv = Ri + nv;
        const double *wv = wr + nv;
        if (c1 != 0.0) {
            for (int a = bv; a < nv; ++a)
                Riv[a] += c1 * wr[a] + c2 * wv[a];
            for (int a = 0; a < bv; ++a)
                Riv[a] += c2 * wv[a];
            for (int a = 0; a < bv; ++a) { /* (as the block of Jq above) */
                double r = Riv[a];
                for (int k = 0; k < bv; ++k)
                    r = MADD(c1 * wr[k], Jv[(ptrdiff_t)k * nv + a], r);
                Riv[a] = r;
            }
        } else if (c2 != 0.0) {
            for (int a = 0; a < nv; ++a)
                Riv[a] += c2 * wv[a];
        }
    }
    const double *Rv = R + (ptrdiff_t)nv * nz;
    for (int j = 0; j < nv; ++j) { /* H' = N' R */
        double *h = HT + (ptrdiff_t)j * nz;
        const double *rj = Rv + (ptrdiff_t)j * nz;
        for (int b = 0; b < nz; ++b)
            h[b] = c4 * rj[b];
        structured_column(nv, bv, Jv, j, c3, R, nz, nz, h);
        warm_step(w, ws);
    }
    gemm_tn(nz, nz, nv, D, nz, HT, nz, Qt, nz, ADD, Lzz, lrs, lcs, 1); /* Lzz + D' H' */
    for (int a = 0; a < nv; ++a) /* + E' R, on and below the diagonal: q rows (Jq' R) */
        structured_column(nv, bq, Jq, a, 1.0, R, nz, a + 1, Qt + (ptrdiff_t)a * nz);
    for (int j = 0; j < nv; ++j) { /* v rows: c1 (Jv' R)_j + c2 R_{nv+j} */
        double *Qa = Qt + (ptrdiff_t)(nv + j) * nz;
        structured_column(nv, bv, Jv, j, c1, R, nz, nv + j + 1, Qa);
        if (c2 != 0.0)
            axpy(nv + j + 1, c2, Rv + (ptrdiff_t)j * nz, Qa);
        warm_step(w, ws);
    }

    double *wq = X; /* q: wq = N' v1, then D' wq + E' v1 */
    for (int j = 0; j < nv; ++j) {
        wq[j] = c4 * v1[nv + j];
        structured_column(nv, bv, Jv, j, c3, v1, 1, 1, wq + j);
    }
    matvec_t(nv, nz, D, nz, wq, tmp);
    for (int a = 0; a < nv; ++a)
        structured_column(nv, bq, Jq, a, 1.0, v1, 1, 1, tmp + a);
    for (int j = 0; j < nv; ++j) {
        structured_column(nv, bv, Jv, j, c1, v1, 1, 1, tmp + nv + j);
        tmp[nv + j] += c2 * v1[nv + j];
    }
    for (int i = 0; i < nz; ++i)
        qt[i] = tmp[i] + Lz[i * ls];
}

/* ------------------------------------------------------------------ backward pass */

/* Sizes of the double and int work buffers of rh5_backward_pass. */
void rh5_backward_work_size(int T, int ndx, int nu_max, int64_t *n_double, int64_t *n_int)
{
    const int64_t nz = (int64_t)ndx + nu_max;
    *n_double = (int64_t)T + 1    /* f'Vxx f per knot */
                + 2 * ndx * nz    /* transposed copy of Fz, P' = Vxx' Fz */
                + nz              /* vector temporary */
                + 2 * (int64_t)nu_max * nu_max      /* Cholesky factor and its transpose */
                + (int64_t)nu_max * ndx             /* free rows of K */
                + 2 * (int64_t)nu_max               /* box bounds of du */
                + nu_max                            /* QP solution */
                + (int64_t)BOX_QP_WORK(nu_max) + 8  /* QP work, slack */
                + (int64_t)ndx * ndx;               /* V1' of the terminal (factored Fz) */
    *n_int = 2 * (int64_t)nu_max + 2;
}

static int value_function_ok(int ndx, const double *v, const double *V)
{
    return dot(ndx, v, v) < RH5_HUGE_SQUARED && dot(ndx * ndx, V, V) < RH5_HUGE_SQUARED;
}

/* The end of knot t's value function, after its regularization: with gaps (infeasible),
 * Vx += Vxx f_t and fVf[t] = f_t' Vxx f_t (FDDP's gap terms, kept for the expected
 * improvement). Nonzero if the value function is finite and not huge. */
static int close_value_function(int t, int ndx, int infeasible, const double *fs, double *V,
                                double *v, double *tmp, double *fVf)
{
    if (infeasible) {
        const double *f = fs + (ptrdiff_t)t * ndx;
        matvec(ndx, V, ndx, f, tmp);
        for (int i = 0; i < ndx; ++i)
            v[i] += tmp[i];
        fVf[t] = dot(ndx, f, tmp);
    }
    return value_function_ok(ndx, v, V);
}

/*
 * The whole backward pass (DDP.backward_pass plus the gains of DDP/BoxFDDP) and then the
 * expected-improvement sums (DDP/FDDP._prepare_expected_improvement).
 *
 * Per-knot inputs are arrays of pointers with element strides:
 *   Fz[t] (ndx x nz_t, strides Fz_st[2t], Fz_st[2t+1]), t < T;
 *   Lz[t] (nz_t, stride Lz_st[t]) and Lzz[t] (nz_t x nz_t, strides Lzz_st[2t], [2t+1]),
 *   t <= T, where nz_T = ndx;
 * fs: (T+1) x ndx gaps. Outputs: Vx ((T+1) x ndx), Vxx ((T+1) x ndx x ndx), per-knot Q
 * buffers Q[t] (nz_t x nz_t, C order) and q[t] (nz_t), and K, k, Quuk packed knot after
 * knot (nu_t x ndx, nu_t and nu_t entries). k is also an input: the warm start of the
 * box QP. Box-QP gains are used at knot t iff bounded != NULL and bounded[t] (box-FDDP's
 * callers pass NULL while the iterate is infeasible, unless box_qp_while_infeasible);
 * u_lb, u_ub and us are then packed like k. With gap_terms (FDDP) and an infeasible
 * iterate the gap terms enter the expected improvement.
 *
 * Returns RH5_OK and d[0], d[1]; or a failure code with *failed_knot = t (T: terminal).
 * As in ddp.py, the knots after t then hold their new outputs and the knots before t
 * their old ones; knot t's gains are new only if the value-function test failed.
 */
static int backward_pass(int part, int T, int ndx, const int *nus, const double *const *Fz,
                         const int64_t *Fz_st, const rh5_transition *tr,
                         const double *const *Lz, const int64_t *Lz_st,
                         const double *const *Lzz, const int64_t *Lzz_st, const double *fs,
                         int infeasible, double preg, double *Vx, double *Vxx,
                         double *const *Q, double *const *q, double *K, double *k,
                         double *Quuk, const unsigned char *bounded, const double *u_lb,
                         const double *u_ub, const double *us, int qp_max_iter,
                         double qp_th_acceptstep, double qp_th_grad, double qp_reg,
                         const double *qp_alphas, int qp_n_alphas, int gap_terms,
                         double *work, int *iwork, double *d, int *failed_knot);

int rh5_backward_pass(int T, int ndx, const int *nus, const double *const *Fz,
                      const int64_t *Fz_st, const double *const *Lz, const int64_t *Lz_st,
                      const double *const *Lzz, const int64_t *Lzz_st, const double *fs,
                      int infeasible, double preg, double *Vx, double *Vxx, double *const *Q,
                      double *const *q, double *K, double *k, double *Quuk,
                      const unsigned char *bounded, const double *u_lb, const double *u_ub,
                      const double *us, int qp_max_iter, double qp_th_acceptstep,
                      double qp_th_grad, double qp_reg, const double *qp_alphas,
                      int qp_n_alphas, int gap_terms, double *work, int *iwork, double *d,
                      int *failed_knot)
{
    return backward_pass(RH5_BACKWARD_WHOLE, T, ndx, nus, Fz, Fz_st, NULL, Lz, Lz_st, Lzz, Lzz_st, fs, infeasible,
                         preg, Vx, Vxx, Q, q, K, k, Quuk, bounded, u_lb, u_ub, us, qp_max_iter,
                         qp_th_acceptstep, qp_th_grad, qp_reg, qp_alphas, qp_n_alphas,
                         gap_terms, work, iwork, d, failed_knot);
}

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
                               int *failed_knot)
{
    return backward_pass(RH5_BACKWARD_WHOLE, T, ndx, nus, NULL, NULL, tr, Lz, Lz_st, Lzz,
                         Lzz_st, fs, infeasible, preg, Vx, Vxx, Q, q, K, k, Quuk, bounded, u_lb,
                         u_ub, us, qp_max_iter, qp_th_acceptstep, qp_th_grad, qp_reg, qp_alphas,
                         qp_n_alphas, gap_terms, work, iwork, d, failed_knot);
}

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
                                    double *work, int *iwork, double *d, int *failed_knot)
{
    if (part != RH5_BACKWARD_WHOLE && part != RH5_BACKWARD_TAIL && part != RH5_BACKWARD_HEAD)
        return RH5_FAIL_VALUE;
    if (T < 2 && part == RH5_BACKWARD_TAIL) { /* nothing to split: the head is the whole */
        *failed_knot = -1;
        return RH5_OK;
    }
    if (T < 2)
        part = RH5_BACKWARD_WHOLE;
    return backward_pass(part, T, ndx, nus, NULL, NULL, tr, Lz, Lz_st, Lzz, Lzz_st, fs,
                         infeasible, preg, Vx, Vxx, Q, q, K, k, Quuk, bounded, u_lb, u_ub, us,
                         qp_max_iter, qp_th_acceptstep, qp_th_grad, qp_reg, qp_alphas,
                         qp_n_alphas, gap_terms, work, iwork, d, failed_knot);
}

/* Calls of warm_step per knot that the next knot's lines are spread over: about the row
 * loops of factored_q (3 nv + ndx, 105 for W2, each calls it once); what is left when the
 * knot ends (all of it in the dense pass) is prefetched then. */
#define WARM_STEPS 96

/* Queue the span doubles from p: a strided array's, at most 2 n0 doubles (else nothing). */
static void warm_add(warm_cursor *w, const double *p, int64_t span, int64_t n0)
{
    if (!p || span > 2 * n0 || w->n == WARM_SPANS)
        return;
    w->p[w->n] = (const unsigned char *)p;
    w->bytes[w->n] = span * (int64_t)sizeof(double);
    w->lines += (w->bytes[w->n] + 63) / 64;
    ++w->n;
}

/*
 * Start the prefetches of knot t's inputs (Lzz, Lz and Fz or its factors; t < 0: none)
 * while knot t + 1 is worked on: the derivatives are written knot after knot long before
 * the backward pass reads them (4-5 MB for W2, more than the L2 cache), and perf annotate
 * showed the loads of Lzz and D as half of the time of the products that read them first
 * (issue 25). (The prefetches were once issued by a function of its own, which gcc's IPA
 * pure-const analysis found without side effects, prefetches not counting: it was marked
 * const and every call deleted, no prefetch was in the library; test_runtime_prefetch.)
 */
static void warm_init(warm_cursor *w, int t, int ndx, const int *nus, const double *const *Fz,
                      const int64_t *Fz_st, const rh5_transition *tr,
                      const double *const *Lz, const int64_t *Lz_st,
                      const double *const *Lzz, const int64_t *Lzz_st)
{
    w->n = w->i = w->per_step = 0;
    w->o = w->lines = 0;
    if (t < 0)
        return;
    const int64_t nz = ndx + nus[t], nv = ndx / 2;
    warm_add(w, Lzz[t], (nz - 1) * (Lzz_st[2 * t] + Lzz_st[2 * t + 1]) + 1, nz * nz);
    warm_add(w, Lz[t], (nz - 1) * Lz_st[t] + 1, nz);
    if (tr) {
        warm_add(w, tr[t].D, nv * nz, nv * nz);
        warm_add(w, tr[t].Jq, nv * nv, nv * nv);
        warm_add(w, tr[t].Jv, nv * nv, nv * nv);
    } else {
        warm_add(w, Fz[t], (ndx - 1) * Fz_st[2 * t] + (nz - 1) * Fz_st[2 * t + 1] + 1,
                 ndx * nz);
    }
    w->per_step = (int)((w->lines + WARM_STEPS - 1) / WARM_STEPS);
}

static int backward_pass(int part, int T, int ndx, const int *nus, const double *const *Fz,
                         const int64_t *Fz_st, const rh5_transition *tr,
                         const double *const *Lz, const int64_t *Lz_st,
                         const double *const *Lzz, const int64_t *Lzz_st, const double *fs,
                         int infeasible, double preg, double *Vx, double *Vxx,
                         double *const *Q, double *const *q, double *K, double *k,
                         double *Quuk, const unsigned char *bounded, const double *u_lb,
                         const double *u_ub, const double *us, int qp_max_iter,
                         double qp_th_acceptstep, double qp_th_grad, double qp_reg,
                         const double *qp_alphas, int qp_n_alphas, int gap_terms,
                         double *work, int *iwork, double *d, int *failed_knot)
{
    const ptrdiff_t n2 = (ptrdiff_t)ndx * ndx;
    int nu_max = 0;
    int64_t nu_total = 0;
    for (int t = 0; t < T; ++t) {
        nu_max = nus[t] > nu_max ? nus[t] : nu_max;
        nu_total += nus[t];
    }
    const int nz_max = ndx + nu_max;
    double *fVf = work; /* fs[t]'Vxx[t] fs[t], while infeasible */
    double *Fbuf = fVf + T + 1;
    double *PT = Fbuf + (ptrdiff_t)ndx * nz_max;
    double *tmp = PT + (ptrdiff_t)ndx * nz_max;
    double *L = tmp + nz_max;
    double *U = L + (ptrdiff_t)nu_max * nu_max;
    double *Kfree = U + (ptrdiff_t)nu_max * nu_max;
    double *dlb = Kfree + (ptrdiff_t)nu_max * ndx;
    double *dub = dlb + nu_max;
    double *xqp = dub + nu_max;
    double *qpwork = xqp + nu_max;
    double *VTbuf = qpwork + BOX_QP_WORK(nu_max) + 8; /* ndx x ndx */
    int *clamped = iwork, *free_idx = iwork + nu_max;

    /* The parts (rh5_backward_pass_factored_part): the tail is the terminal knot and knots
     * T-1 .. 1 but for knot 1's gap term, the head that gap term, knot 0 and the sums; the
     * whole pass is the tail then the head, the same operations in the same order. */
    const int tail = part != RH5_BACKWARD_HEAD, head = part != RH5_BACKWARD_TAIL;

    /* Terminal knot: Vxx = Lxx + preg I (not symmetrized, as ddp.py), Vx = Lx (+ Vxx f). */
    if (tail) {
        double *VT = Vxx + T * n2, *vT = Vx + (ptrdiff_t)T * ndx;
        const double *LT = Lzz[T];
        const ptrdiff_t rs = Lzz_st[2 * T], cs = Lzz_st[2 * T + 1], ls = Lz_st[T];
        for (int i = 0; i < ndx; ++i)
            for (int j = 0; j < ndx; ++j)
                VT[i * ndx + j] = LT[i * rs + j * cs];
        for (int i = 0; i < ndx; ++i) {
            VT[i * ndx + i] += preg;
            vT[i] = Lz[T][i * ls];
        }
        if (!close_value_function(T, ndx, infeasible, fs, VT, vT, tmp, fVf)) {
            *failed_knot = T;
            return RH5_FAIL_VALUE;
        }
    }

    int64_t uoff = nu_total; /* offset of knot t's controls in the packed vectors */
    int top = T - 1;         /* the first knot of the loop below */
    if (!tail) {
        /* knot 1's gap term (fs[1] follows knot 0's state, the part a head is for) */
        if (!close_value_function(1, ndx, infeasible, fs, Vxx + n2, Vx + ndx, tmp, fVf)) {
            *failed_knot = 1;
            return RH5_FAIL_VALUE;
        }
        uoff = nus[0];
        top = 0;
    }
    warm_cursor warm;
    warm_init(&warm, top, ndx, nus, Fz, Fz_st, tr, Lz, Lz_st, Lzz, Lzz_st);
    warm_step(&warm, INT_MAX);
    for (int t = top; t >= (head ? 0 : 1); --t) {
        const int nu = nus[t], nz = ndx + nu;
        uoff -= nu;
        warm_init(&warm, t - 1, ndx, nus, Fz, Fz_st, tr, Lz, Lz_st, Lzz, Lzz_st);
        const double *V1 = Vxx + (t + 1) * n2, *v1 = Vx + (ptrdiff_t)(t + 1) * ndx;
        double *Vt = Vxx + t * n2, *vt = Vx + (ptrdiff_t)t * ndx;
        double *Qt = Q[t], *qt = q[t];

        if (tr) {
            /* V1 is stored symmetric (mirrored) except at the terminal knot */
            const double *VT = V1;
            if (t + 1 == T) {
                for (int i = 0; i < ndx; ++i)
                    for (int j = 0; j < ndx; ++j)
                        VTbuf[i * ndx + j] = V1[j * ndx + i];
                VT = VTbuf;
            }
            factored_q(ndx, nz, tr + t, V1, VT, v1, Lzz[t], Lzz_st[2 * t], Lzz_st[2 * t + 1],
                       Lz[t], Lz_st[t], Qt, qt, PT, Fbuf, tmp, &warm);
            /* What is read above the diagonal below: the rows of Quu (box QP, Quu k) and,
             * without controls, the rows of Qxx (Vxx = Qxx). Mirroring only that, not all of
             * Q, saved ~nz^2 / 2 strided copies per knot (issue 25). */
            if (nu)
                mirror_lower(nu, Qt + (ptrdiff_t)ndx * nz + ndx, nz);
            else
                mirror_lower(nz, Qt, nz);
        } else {
            const double *F = Fz[t];
            ptrdiff_t ldf = Fz_st[2 * t];
            const ptrdiff_t fcs = Fz_st[2 * t + 1];
            if (fcs != 1) { /* e.g. a Fortran-ordered Fz: make a row-major copy */
                for (int i = 0; i < ndx; ++i)
                    for (int j = 0; j < nz; ++j)
                        Fbuf[i * nz + j] = F[i * ldf + j * fcs];
                F = Fbuf;
                ldf = nz;
            }

            /* Q = Fz'(Vxx Fz) + Lzz, lower triangle, as P = Fz'Vxx (stored transposed) and
             * then P Fz; the sums run in the order of ddp.py's two matrix products. */
            gemm_tn(ndx, nz, ndx, V1, ndx, F, ldf, PT, nz, SET, NULL, 0, 0, 0);
            gemm_tn(nz, nz, ndx, PT, nz, F, ldf, Qt, nz, ADD, Lzz[t], Lzz_st[2 * t],
                    Lzz_st[2 * t + 1], 1);
            mirror_lower(nz, Qt, nz);

            /* q = Fz' Vx + Lz */
            matvec_t(ndx, nz, F, ldf, v1, tmp);
            const double *l = Lz[t];
            const ptrdiff_t ls = Lz_st[t];
            for (int i = 0; i < nz; ++i)
                qt[i] = tmp[i] + l[i * ls];
        }

        if (nu) {
            double *Quu = Qt + (ptrdiff_t)ndx * nz + ndx, *Qux = Qt + (ptrdiff_t)ndx * nz;
            double *Qu = qt + ndx;
            double *Kt = K + uoff * ndx, *kt = k + uoff;
            for (int i = 0; i < nu; ++i)
                Quu[i * nz + i] += preg;

            if (bounded != NULL && bounded[t]) {
                /* BoxFDDP._compute_gains: warm start with the previous k, as Crocoddyl. */
                int nfree = 0, iterations = 0;
                for (int i = 0; i < nu; ++i) {
                    dlb[i] = u_lb[uoff + i] - us[uoff + i];
                    dub[i] = u_ub[uoff + i] - us[uoff + i];
                }
                if (box_qp(nu, Quu, nz, Qu, dlb, dub, kt, qp_max_iter, qp_th_acceptstep,
                           qp_th_grad, qp_reg, qp_alphas, qp_n_alphas, xqp, clamped, free_idx,
                           &nfree, L, &iterations, qpwork) != RH5_OK) {
                    *failed_knot = t;
                    return RH5_FAIL_BOX_QP;
                }
                for (int a = 0; a < nfree; ++a)
                    memcpy(Kfree + a * ndx, Qux + free_idx[a] * nz, (size_t)ndx * sizeof(double));
                cholesky_solve_blocked(nfree, L, nfree, U, Kfree, ndx, ndx);
                memset(Kt, 0, (size_t)nu * ndx * sizeof(double));
                for (int a = 0; a < nfree; ++a)
                    memcpy(Kt + free_idx[a] * ndx, Kfree + a * ndx, (size_t)ndx * sizeof(double));
                for (int i = 0; i < nu; ++i) {
                    kt[i] = -xqp[i];
                    if (clamped[i])
                        Qu[i] = 0.0;
                }
            } else {
                /* DDP._compute_gains: k = Quu^-1 Qu, K = Quu^-1 Qux. */
                for (int i = 0; i < nu; ++i)
                    memcpy(L + i * nu, Quu + i * nz, (size_t)(i + 1) * sizeof(double));
                if (cholesky(nu, L, nu) != 0) {
                    *failed_knot = t;
                    return RH5_FAIL_CHOLESKY;
                }
                for (int i = 0; i < nu; ++i)
                    memcpy(Kt + i * ndx, Qux + i * nz, (size_t)ndx * sizeof(double));
                cholesky_solve_blocked(nu, L, nu, U, Kt, ndx, ndx);
                memcpy(kt, Qu, (size_t)nu * sizeof(double));
                cholesky_solve(nu, L, nu, kt, 1, 1);
            }

            for (int i = 0; i < nu; ++i)
                Quuk[uoff + i] = dot(nu, Quu + i * nz, kt);
            /* Vx = Qx - K'Qu */
            matvec_t(nu, ndx, Kt, ndx, Qu, tmp);
            for (int i = 0; i < ndx; ++i)
                vt[i] = qt[i] - tmp[i];
            /* Vxx = Qxx - Qxu K, lower triangle (ddp.py symmetrizes the full matrix; the
             * two agree to rounding since Qxu K = Qxu Quu^-1 Qux is symmetric). */
            gemm_tn(ndx, ndx, nu, Qux, nz, Kt, ndx, Vt, ndx, SUB, Qt, nz, 1, 1);
            mirror_lower(ndx, Vt, ndx);
        } else {
            for (int i = 0; i < ndx; ++i) {
                memcpy(Vt + i * ndx, Qt + i * nz, (size_t)ndx * sizeof(double));
                vt[i] = qt[i];
            }
        }
        warm_step(&warm, INT_MAX); /* what is left of knot t - 1's lines */
        for (int i = 0; i < ndx; ++i)
            Vt[i * ndx + i] += preg;
        if (!head && t == 1)
            break; /* knot 1's gap term is the head's */
        if (!close_value_function(t, ndx, infeasible, fs, Vt, vt, tmp, fVf)) {
            *failed_knot = t;
            return RH5_FAIL_VALUE;
        }
    }
    if (!head) {
        *failed_knot = -1;
        return RH5_OK;
    }

    /* Expected improvement, summed in the order of FDDP._prepare_expected_improvement
     * (DDP's is the same without the gap terms). */
    {
        const int gaps = gap_terms && infeasible;
        double dg = 0.0, dq = 0.0;
        if (gaps) {
            const double *fT = fs + (ptrdiff_t)T * ndx;
            dg -= dot(ndx, Vx + (ptrdiff_t)T * ndx, fT);
            dq += fVf[T];
        }
        int64_t off = 0;
        for (int t = 0; t < T; ++t) {
            const int nu = nus[t];
            if (nu) {
                dg += dot(nu, q[t] + ndx, k + off);
                dq -= dot(nu, k + off, Quuk + off);
            }
            if (gaps) {
                const double *ft = fs + (ptrdiff_t)t * ndx;
                dg -= dot(ndx, Vx + (ptrdiff_t)t * ndx, ft);
                dq += fVf[t];
            }
            off += nu;
        }
        d[0] = dg;
        d[1] = dq;
    }
    *failed_knot = -1;
    return RH5_OK;
}

/*
 * The trial-dependent part of FDDP's expected improvement (FDDP._expected_improvement):
 * returns dv = -sum_t fs[t]' Vxx[t] dx[t], the terminal knot first, with fs, Vxx as
 * rh5_backward_pass uses them and dx ((T+1) x ndx) the trial's deviations. tmp: ndx.
 */
double rh5_gap_model(int T, int ndx, const double *fs, const double *Vxx, const double *dx,
                     double *tmp)
{
    const ptrdiff_t n2 = (ptrdiff_t)ndx * ndx;
    double dv = 0.0;
    for (int s = 0; s <= T; ++s) {
        const int t = s == 0 ? T : s - 1;
        matvec(ndx, Vxx + t * n2, ndx, dx + (ptrdiff_t)t * ndx, tmp);
        dv -= dot(ndx, fs + (ptrdiff_t)t * ndx, tmp);
    }
    return dv;
}

/* ------------------------------------------------------- Python-side array gathering */

#ifdef RH5_WITH_PYTHON
#define PY_SSIZE_T_CLEAN
#include <Python.h>

static int is_native_float64(const char *format)
{
    if (format == NULL)
        return 0;
    if (format[0] == '@' || format[0] == '=')
        ++format;
#if defined(__BYTE_ORDER__) && __BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__
    else if (format[0] == '<')
        ++format;
#elif defined(__BYTE_ORDER__) && __BYTE_ORDER__ == __ORDER_BIG_ENDIAN__
    else if (format[0] == '>' || format[0] == '!')
        ++format;
#endif
    return format[0] == 'd' && format[1] == '\0';
}

/*
 * Read the data pointers and element strides of items [start, n) of the list or tuple seq
 * through the buffer protocol (call with the GIL held: load with ctypes.PyDLL). Each item
 * must be an aligned float64 array of ndim dimensions and the shape shapes[i*ndim ...].
 * Returns -1 when all were read, else the index of the first item that is not such an
 * array (the caller converts or rejects it and continues after it), or -2 if seq is not
 * a list or tuple of n items. The pointers stay valid while the items live unchanged.
 */
Py_ssize_t rh5_gather_arrays(PyObject *seq, Py_ssize_t start, Py_ssize_t n, int ndim,
                             const int64_t *shapes, const double **ptrs, int64_t *strides)
{
    if (!(PyList_Check(seq) || PyTuple_Check(seq)) || PySequence_Fast_GET_SIZE(seq) != n)
        return -2;
    PyObject **items = PySequence_Fast_ITEMS(seq);
    for (Py_ssize_t i = start; i < n; ++i) {
        Py_buffer view;
        if (PyObject_GetBuffer(items[i], &view, PyBUF_STRIDES | PyBUF_FORMAT) != 0) {
            PyErr_Clear();
            return i;
        }
        int ok = view.itemsize == (Py_ssize_t)sizeof(double) && view.ndim == ndim &&
                 is_native_float64(view.format) &&
                 ((uintptr_t)view.buf % sizeof(double)) == 0;
        for (int a = 0; ok && a < ndim; ++a) {
            ok = view.shape[a] == shapes[i * ndim + a];
            if (ok && view.shape[a] > 1)
                ok = view.strides[a] % (Py_ssize_t)sizeof(double) == 0;
        }
        if (ok) {
            ptrs[i] = (const double *)view.buf;
            for (int a = 0; a < ndim; ++a)
                strides[i * ndim + a] =
                    view.shape[a] > 1 ? view.strides[a] / (Py_ssize_t)sizeof(double) : 0;
        }
        PyBuffer_Release(&view);
        if (!ok)
            return i;
    }
    return -1;
}
#endif
