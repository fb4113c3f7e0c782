/*
 * rh5opt native knot assembly (part of the runtime library, rh5_runtime.h; driven from
 * Python by rh5opt/runtime/assembly.py).
 *
 * It computes what rh5opt/knots/assembly.py (assemble, stage_derivatives,
 * kkt_sensitivities) computes for Euler running, impulse and terminal knots, knot after
 * knot, with a different but equivalent factorization (results agree to rounding):
 *
 *   M = L'L, L lower triangular, factored from the last row up (Featherstone's "LTL"):
 *     for a kinematic tree numbered parents-first this has no fill-in, so L keeps the
 *     sparsity of M's lower triangle and every product with L skips its zeros;
 *   D = -K^-1 dr by the Schur complement in factored form:
 *     Y = L'^-1 B1, W = L'^-1 J' (so J M^-1 J' = W'W), y = (W'W)^-1 (B2 - W'Y),
 *     Da = L^-1 (Y + W y), Dl = y, with B = -dr;
 *   Lz = s (g_z + D' g_d), Lzz = s (H_zz + C + C' + D' H_dd D), C = H_zd D;
 *   Fz from the symplectic Euler step (running) or the impulse map.
 *
 * Every product is a sum of row updates "row_i += a * row_p" of width nz, skipped when
 * the factor a is exactly zero: this exploits, without any assumption about where they
 * are, the zeros of L, of W, of the contact Jacobian, of the integrator Jacobians
 * (identity outside the free-flyer block) and of the cost Hessians. The results are
 * those of the dense formulas (a skipped term is an exact zero), whatever the pattern.
 *
 * Inputs may have any element strides (CasADi returns Fortran-ordered knots); outputs
 * are C-ordered stacks. Never compile with -ffast-math.
 */

#include <math.h>
#include <stddef.h>
#include <stdint.h>
#include <string.h>

#include "rh5_runtime.h"

/* Block indices and knot kinds: see rh5_runtime.h (RH5_ASM_FAIL_M: M not positive
 * definite; RH5_ASM_FAIL_SCHUR: J M^-1 J' not positive definite, J rank deficient). */
enum { B_M = RH5_B_M, B_J = RH5_B_J, B_DR = RH5_B_DR, B_JQ = RH5_B_JQ, B_JV = RH5_B_JV,
       B_GZ = RH5_B_GZ, B_GD = RH5_B_GD, B_HZZ = RH5_B_HZZ, B_HZD = RH5_B_HZD,
       B_HDD = RH5_B_HDD, N_BLOCKS = RH5_N_BLOCKS };
enum { KIND_RUNNING = RH5_KIND_RUNNING, KIND_IMPULSE = RH5_KIND_IMPULSE,
       KIND_TERMINAL = RH5_KIND_TERMINAL };

typedef double vec __attribute__((vector_size(4 * sizeof(double))));
#define VW 4

static inline vec vload(const double *p)
{
    vec v;
    memcpy(&v, p, sizeof v);
    return v;
}

static inline void vstore(double *p, vec v) { memcpy(p, &v, sizeof v); }

/*
 * NV vectors of out = base + sum_k coef[k] rows[k] (base may be NULL: zero; out may be
 * base), accumulated in registers: vector v covers the columns from c0 + v VW, except
 * that the last one starts at column tail if tail >= 0 (an overlapping vector that ends
 * at the row's end: its overlap is computed identically, and it is stored last).
 */
static inline __attribute__((always_inline)) void
combo_chunk(const int NV, int c0, int tail, int cnt, const double *coef,
            const double *const *rows, const double *base, double post, double *out)
{
    vec acc[8];
    int off[8];
    for (int v = 0; v < NV; ++v)
        off[v] = c0 + v * VW;
    if (tail >= 0)
        off[NV - 1] = tail;
    for (int v = 0; v < NV; ++v)
        acc[v] = base ? vload(base + off[v]) : (vec){0.0, 0.0, 0.0, 0.0};
    for (int k = 0; k < cnt; ++k) {
        const double a = coef[k];
        const vec av = {a, a, a, a};
        const double *r = rows[k];
        for (int v = 0; v < NV; ++v)
            acc[v] += av * vload(r + off[v]);
    }
    const vec pv = {post, post, post, post};
    for (int v = 0; v < NV; ++v)
        vstore(out + off[v], post == 1.0 ? acc[v] : acc[v] * pv);
}

#define COMBO_CASES(c0_, tail_)                                                            \
    switch (nvec) {                                                                        \
    case 8: combo_chunk(8, c0_, tail_, cnt, coef, rows, base, post, out); break;                 \
    case 7: combo_chunk(7, c0_, tail_, cnt, coef, rows, base, post, out); break;                 \
    case 6: combo_chunk(6, c0_, tail_, cnt, coef, rows, base, post, out); break;                 \
    case 5: combo_chunk(5, c0_, tail_, cnt, coef, rows, base, post, out); break;                 \
    case 4: combo_chunk(4, c0_, tail_, cnt, coef, rows, base, post, out); break;                 \
    case 3: combo_chunk(3, c0_, tail_, cnt, coef, rows, base, post, out); break;                 \
    case 2: combo_chunk(2, c0_, tail_, cnt, coef, rows, base, post, out); break;                 \
    case 1: combo_chunk(1, c0_, tail_, cnt, coef, rows, base, post, out); break;                 \
    default: break;                                                                        \
    }

/*
 * out[c] = post (base[c] + sum_k coef[k] rows[k][c]) for c < m, summed in the order of k (base
 * NULL: 0; out may equal base but must not overlap a row). The row updates of every
 * product of this file, in "pull" form: each output row is read and written once, its
 * accumulators in registers, in chunks of up to 8 vectors.
 */
static void combo_scaled(int m, int cnt, const double *coef, const double *const *rows,
                         const double *base, double post, double *out)
{
    if (m < VW) {
        for (int c = 0; c < m; ++c) {
            double s = base ? base[c] : 0.0;
            for (int k = 0; k < cnt; ++k)
                s += coef[k] * rows[k][c];
            out[c] = post == 1.0 ? s : s * post;
        }
        return;
    }
    const int total = (m + VW - 1) / VW; /* vectors, the last one possibly overlapping */
    const int ragged = m % VW != 0;
    /* The chunk holding the last vector goes first: with out == base, its overlapping
     * vector must read base before the previous chunk writes there. */
    int last = total % 8 ? total % 8 : 8;
    if (ragged && last == 1 && total > 1)
        last = 2; /* the overlapping vector needs a neighbour in its chunk */
    const int first = total - last;
    {
        const int nvec = last;
        COMBO_CASES(first * VW, ragged ? m - VW : -1)
    }
    for (int v0 = 0; v0 < first; v0 += 8) {
        const int nvec = first - v0 < 8 ? first - v0 : 8;
        COMBO_CASES(v0 * VW, -1)
    }
}

/* combo_scaled with post = 1: out = base + sum_k coef[k] rows[k]. */
static inline void combo(int m, int cnt, const double *coef, const double *const *rows,
                         const double *base, double *out)
{
    combo_scaled(m, cnt, coef, rows, base, 1.0, out);
}

static inline void scale(int n, double a, double *restrict y)
{
    for (int c = 0; c < n; ++c)
        y[c] *= a;
}

/* Read the r x c strided matrix A (element strides rs, cs) into row-major out (ld c),
 * multiplied by f; column-major A is transposed in 8 x 8 tiles. */
static void read_matrix(int r, int c, const double *A, int64_t rs, int64_t cs, double f,
                        double *out)
{
    if (cs == 1) {
        for (int i = 0; i < r; ++i)
            for (int j = 0; j < c; ++j)
                out[i * c + j] = f * A[i * rs + j];
        return;
    }
    if (rs != 1) {
        for (int i = 0; i < r; ++i)
            for (int j = 0; j < c; ++j)
                out[i * c + j] = f * A[i * rs + j * cs];
        return;
    }
    /* Column-major: transpose 4 x 4 blocks in registers. */
    const vec fv = {f, f, f, f};
    const int r4 = r & ~3, c4 = c & ~3;
    for (int j = 0; j < c4; j += 4) {
        const double *a0 = A + j * cs, *a1 = a0 + cs, *a2 = a1 + cs, *a3 = a2 + cs;
        for (int i = 0; i < r4; i += 4) {
            const vec x0 = vload(a0 + i) * fv, x1 = vload(a1 + i) * fv;
            const vec x2 = vload(a2 + i) * fv, x3 = vload(a3 + i) * fv;
            const vec t0 = __builtin_shufflevector(x0, x1, 0, 4, 2, 6);
            const vec t1 = __builtin_shufflevector(x0, x1, 1, 5, 3, 7);
            const vec t2 = __builtin_shufflevector(x2, x3, 0, 4, 2, 6);
            const vec t3 = __builtin_shufflevector(x2, x3, 1, 5, 3, 7);
            double *o = out + i * c + j;
            vstore(o, __builtin_shufflevector(t0, t2, 0, 1, 4, 5));
            vstore(o + c, __builtin_shufflevector(t1, t3, 0, 1, 4, 5));
            vstore(o + 2 * c, __builtin_shufflevector(t0, t2, 2, 3, 6, 7));
            vstore(o + 3 * c, __builtin_shufflevector(t1, t3, 2, 3, 6, 7));
        }
        for (int i = r4; i < r; ++i)
            for (int k = 0; k < 4; ++k)
                out[i * c + j + k] = f * A[i + (j + k) * cs];
    }
    for (int j = c4; j < c; ++j)
        for (int i = 0; i < r; ++i)
            out[i * c + j] = f * A[i + j * cs];
}

/*
 * read_matrix where only the entries of the compressed-column pattern pat may be nonzero
 * (rh5_structure.pattern: colind[c + 1], then the rows; NULL: read_matrix itself): out is
 * zeroed, then only the pattern's entries are read. The same out as read_matrix's (an entry
 * outside the pattern is an exact zero either way, up to the sign of f times zero).
 */
static void read_block(int r, int c, const double *A, int64_t rs, int64_t cs, double f,
                       const int32_t *pat, double *out)
{
    if (!pat) {
        read_matrix(r, c, A, rs, cs, f, out);
        return;
    }
    memset(out, 0, (size_t)r * c * sizeof(double));
    const int32_t *row = pat + c + 1;
    for (int j = 0; j < c; ++j) {
        const double *Aj = A + j * cs;
        double *oj = out + j;
        for (int32_t k = pat[j]; k < pat[j + 1]; ++k) {
            const int i = row[k];
            oj[(ptrdiff_t)i * c] = f * Aj[i * rs];
        }
    }
}

/* Gather the nonzero factors a[k * stride], k < n, into coef and the matching rows
 * X + k * ldx into rows, negated if neg; returns their number. */
static inline int gather(int n, const double *a, ptrdiff_t stride, int neg, const double *X,
                         ptrdiff_t ldx, double *coef, const double **rows)
{
    int m = 0;
    for (int k = 0; k < n; ++k) {
        const double v = a[k * stride];
        coef[m] = neg ? -v : v; /* branch-free: the pattern is irregular */
        rows[m] = X + k * ldx;
        m += v != 0.0;
    }
    return m;
}

/*
 * M = L'L in place in the row-major n x n buffer L (its lower triangle holds M on entry,
 * L on return; the strict upper triangle is not used). Returns 0 or k + 1 if pivot k
 * is not positive. idx: n ints.
 */
static int ltl(int n, double *L, int *idx)
{
    for (int k = n - 1; k >= 0; --k) {
        double *Lk = L + (ptrdiff_t)k * n;
        const double s = Lk[k];
        if (!(s > 0.0))
            return k + 1;
        const double d = sqrt(s), r = 1.0 / d;
        Lk[k] = d;
        int m = 0;
        for (int i = 0; i < k; ++i) {
            if (Lk[i] != 0.0) {
                Lk[i] *= r;
                idx[m++] = i;
            }
        }
        /* M[i, j] -= L[k, i] L[k, j] for the nonzero pairs j <= i < k. */
        for (int a = 0; a < m; ++a) {
            const int i = idx[a];
            const double li = Lk[i];
            double *Li = L + (ptrdiff_t)i * n;
            for (int b = 0; b <= a; ++b)
                Li[idx[b]] -= li * Lk[idx[b]];
        }
    }
    return 0;
}

/* Scratch of the row combinations: factors and row pointers, n_max entries each. */
typedef struct {
    double *coef;
    const double **rows;
} scratch;

/* X = L'^-1 X in place, X row-major n x m (ld m), L from ltl. */
static void solve_lt(int n, const double *L, double *X, int m, scratch w)
{
    for (int i = n - 1; i >= 0; --i) {
        double *Xi = X + (ptrdiff_t)i * m;
        const int cnt = gather(n - 1 - i, L + (ptrdiff_t)(i + 1) * n + i, n, 1,
                               X + (ptrdiff_t)(i + 1) * m, m, w.coef, w.rows);
        combo_scaled(m, cnt, w.coef, w.rows, Xi, 1.0 / L[(ptrdiff_t)i * n + i], Xi);
    }
}

/* X = L^-1 X in place, X row-major n x m (ld m), L from ltl. */
static void solve_l(int n, const double *L, double *X, int m, scratch w)
{
    for (int i = 0; i < n; ++i) {
        double *Xi = X + (ptrdiff_t)i * m;
        const int cnt = gather(i, L + (ptrdiff_t)i * n, 1, 1, X, m, w.coef, w.rows);
        combo_scaled(m, cnt, w.coef, w.rows, Xi, 1.0 / L[(ptrdiff_t)i * n + i], Xi);
    }
}

/* Dense lower Cholesky S = R R' in place (lower triangle), n x n row-major. */
static int cholesky(int n, double *S)
{
    for (int j = 0; j < n; ++j) {
        double *Sj = S + j * n;
        double s = Sj[j];
        for (int p = 0; p < j; ++p)
            s -= Sj[p] * Sj[p];
        if (!(s > 0.0))
            return j + 1;
        const double d = sqrt(s);
        Sj[j] = d;
        for (int i = j + 1; i < n; ++i) {
            double *Si = S + i * n;
            double t = Si[j];
            for (int p = 0; p < j; ++p)
                t -= Si[p] * Sj[p];
            Si[j] = t / d;
        }
    }
    return 0;
}

/* X = (R R')^-1 X in place for the row-major n x m X. */
static void cholesky_solve(int n, const double *R, double *X, int m, scratch w)
{
    for (int i = 0; i < n; ++i) {
        double *Xi = X + (ptrdiff_t)i * m;
        const int cnt = gather(i, R + i * n, 1, 1, X, m, w.coef, w.rows);
        combo_scaled(m, cnt, w.coef, w.rows, Xi, 1.0 / R[i * n + i], Xi);
    }
    for (int i = n - 1; i >= 0; --i) {
        double *Xi = X + (ptrdiff_t)i * m;
        const int cnt = gather(n - 1 - i, R + (i + 1) * n + i, n, 1, X + (ptrdiff_t)(i + 1) * m,
                               m, w.coef, w.rows);
        combo_scaled(m, cnt, w.coef, w.rows, Xi, 1.0 / R[i * n + i], Xi);
    }
}

/* Doubles of work rh5_assemble needs. */
int64_t rh5_assembly_work_size(int nv, int nc, int nu)
{
    const int64_t nd = nv + nc, nz = 2 * (int64_t)nv + nu;
    return (int64_t)nv * nv     /* L */
           + nd * nz            /* B, then D */
           + 2 * (int64_t)nv * nc  /* W and W' */
           + (int64_t)nc * nc   /* Schur complement */
           + nd * nz            /* P = H_dd D (active rows) */
           + nz * nz            /* C = H_zd D */
           + nd * nd + nz * nd  /* row-major copies of H_dd and H_zd */
           + 2 * (int64_t)nv * nv /* row-major Jq, Jv */
           + 2 * (nd + nz) + 16; /* combination scratch (factors, row pointers), slack */
}

/* Ints of work rh5_assemble needs. */
int64_t rh5_assembly_iwork_size(int nv, int nc, int nu)
{
    (void)nu;
    return (int64_t)nv + nc + 8;
}

/*
 * Derivatives of n knots of one structure. kind: KIND_*; nc = 0 iff J is absent; nu = 0
 * for impulse and terminal knots. blocks[b] is block b of knot 0 (NULL if absent) and
 * st[3b .. 3b+2] its element strides over (knot, row, column); a column output such as
 * g_z is given with shape (n, k) or (n, k, 1) and read with strides st[3b], st[3b+1].
 * Outputs (C-ordered): Fz n x ndx x nz (terminal: ndx x ndx), Lz n x nz, Lzz n x nz x nz.
 * Returns RH5_ASM_OK, or a failure code with *failed_knot set (outputs of the knots from
 * there on are then undefined).
 */
static int assemble(int n, int kind, int nv, int nc, int nu, double dt,
                    const double *const *blocks, const int64_t *st,
                    const int32_t *const *pattern, double *Fz, double *Dout, double *Jqout,
                    double *Jvout, double *Lz, double *Lzz, double *work, int *iwork,
                    int *failed_knot);

int rh5_assemble(int n, int kind, int nv, int nc, int nu, double dt,
                 const double *const *blocks, const int64_t *st, double *Fz, double *Lz,
                 double *Lzz, double *work, int *iwork, int *failed_knot)
{
    return assemble(n, kind, nv, nc, nu, dt, blocks, st, NULL, Fz, NULL, NULL, NULL, Lz, Lzz,
                    work, iwork, failed_knot);
}

/*
 * rh5_assemble, and with Dout (n x nv x nz) the factors of the transition Jacobian as well:
 * Da of every knot and, for running knots (Jqout, Jvout: n x nv x nv), the integrator's
 * Jacobians Jq, Jv, so that Fz = E + N Da (rh5_transition). Fz NULL: Fz is not formed.
 * pattern: NULL (every block read whole) or, per block, NULL or the pattern of its entries
 * that may be nonzero (rh5_structure.pattern), the same for every knot: the matrix blocks
 * are then read by read_block, only there. W2's double-support knot has 1 892 such entries
 * of 7 884 (H_zz 60 of 3 249, dr 792 of 1 881, Jq and Jv 42 of 441 each).
 */
static int assemble(int n, int kind, int nv, int nc, int nu, double dt,
                    const double *const *blocks, const int64_t *st,
                    const int32_t *const *pattern, double *Fz, double *Dout, double *Jqout,
                    double *Jvout, double *Lz, double *Lzz, double *work, int *iwork,
                    int *failed_knot)
{
    const int ndx = 2 * nv, nd = nv + nc;
    const int nz = kind == KIND_TERMINAL ? ndx : ndx + nu;
    const double s = kind == KIND_RUNNING ? dt : 1.0;
    double *L = work;
    double *B = L + (ptrdiff_t)nv * nv;
    double *W = B + (ptrdiff_t)nd * nz;       /* nv x nc */
    double *Wt = W + (ptrdiff_t)nv * nc;      /* nc x nv */
    double *S = Wt + (ptrdiff_t)nv * nc;      /* nc x nc */
    double *P = S + (ptrdiff_t)nc * nc;       /* nd x nz */
    double *C = P + (ptrdiff_t)nd * nz;       /* nz x nz */
    double *Hdd = C + (ptrdiff_t)nz * nz;     /* nd x nd */
    double *Hzd = Hdd + (ptrdiff_t)nd * nd;   /* nz x nd */
    double *Jq = Hzd + (ptrdiff_t)nz * nd;    /* nv x nv */
    double *Jv = Jq + (ptrdiff_t)nv * nv;     /* nv x nv */
    double *gd = Jv + (ptrdiff_t)nv * nv;     /* combination scratch */
    int *active = iwork;                      /* nd */
    const int nmax = nd > nz ? nd : nz;
    scratch w = {gd, (const double **)(gd + nmax)};
    *failed_knot = -1;
#define PAT(b) (pattern ? pattern[b] : NULL)

    for (int t = 0; t < n; ++t) {
        double *Fzt = Fz ? Fz + (ptrdiff_t)t * ndx * nz : NULL;
        double *Lzt = Lz + (ptrdiff_t)t * nz;
        double *Lzzt = Lzz + (ptrdiff_t)t * nz * nz;
#define BLOCK(b) (blocks[b] + (ptrdiff_t)t * st[3 * (b)])
        {
            const double *g = BLOCK(B_GZ);
            for (int i = 0; i < nz; ++i)
                Lzt[i] = g[i * st[3 * B_GZ + 1]];
            read_block(nz, nz, BLOCK(B_HZZ), st[3 * B_HZZ + 1], st[3 * B_HZZ + 2], s,
                       PAT(B_HZZ), Lzzt);
        }
        if (kind == KIND_TERMINAL) {
            if (Fzt) {
                memset(Fzt, 0, (size_t)ndx * nz * sizeof(double));
                for (int i = 0; i < ndx; ++i)
                    Fzt[i * nz + i] = 1.0;
            }
            /* s is 1: Lz, Lzz are g_z, H_zz */
            continue;
        }

        /* ---- D = -K^-1 dr */
        {
            const double *M = BLOCK(B_M);
            const int64_t rs = st[3 * B_M + 1], cs = st[3 * B_M + 2];
            const int32_t *pat = PAT(B_M);
            if (!pat) {
                for (int i = 0; i < nv; ++i)
                    for (int j = 0; j <= i; ++j)
                        L[i * nv + j] = M[i * rs + j * cs];
            } else { /* the lower triangle's pattern entries, the rest of it zero */
                memset(L, 0, (size_t)nv * nv * sizeof(double));
                const int32_t *row = pat + nv + 1;
                for (int j = 0; j < nv; ++j)
                    for (int32_t k = pat[j]; k < pat[j + 1]; ++k)
                        if (row[k] >= j)
                            L[row[k] * nv + j] = M[row[k] * rs + j * cs];
            }
        }
        if (ltl(nv, L, active) != 0) {
            *failed_knot = t;
            return RH5_ASM_FAIL_M;
        }
        read_block(nd, nz, BLOCK(B_DR), st[3 * B_DR + 1], st[3 * B_DR + 2], -1.0, PAT(B_DR),
                   B);
        solve_lt(nv, L, B, nz, w); /* B1 <- Y = L'^-1 B1 */
        if (nc) {
            const double *J = BLOCK(B_J);
            const int64_t rs = st[3 * B_J + 1], cs = st[3 * B_J + 2];
            /* W = J' (nv x nc): J read with its strides swapped */
            read_block(nv, nc, J, cs, rs, 1.0, NULL, W);
            solve_lt(nv, L, W, nc, w);
            for (int i = 0; i < nv; ++i)
                for (int c = 0; c < nc; ++c)
                    Wt[c * nv + i] = W[i * nc + c];
            for (int a = 0; a < nc; ++a)
                for (int b = 0; b <= a; ++b) {
                    double v = 0.0;
                    const double *x = Wt + a * nv, *y = Wt + b * nv;
                    for (int i = 0; i < nv; ++i)
                        v += x[i] * y[i];
                    S[a * nc + b] = v;
                }
            if (cholesky(nc, S) != 0) {
                *failed_knot = t;
                return RH5_ASM_FAIL_SCHUR;
            }
            double *B2 = B + (ptrdiff_t)nv * nz;
            for (int c = 0; c < nc; ++c) { /* B2 - W'Y */
                double *Bc = B2 + (ptrdiff_t)c * nz;
                const int cnt = gather(nv, Wt + c * nv, 1, 1, B, nz, w.coef, w.rows);
                if (cnt)
                    combo(nz, cnt, w.coef, w.rows, Bc, Bc);
            }
            cholesky_solve(nc, S, B2, nz, w); /* y */
            for (int i = 0; i < nv; ++i) { /* Y + W y */
                double *Bi = B + (ptrdiff_t)i * nz;
                const int cnt = gather(nc, W + i * nc, 1, 0, B2, nz, w.coef, w.rows);
                if (cnt)
                    combo(nz, cnt, w.coef, w.rows, Bi, Bi);
            }
        }
        solve_l(nv, L, B, nz, w); /* Da */
        const double *D = B;

        /* ---- cost: Lz = s (g_z + D' g_d), Lzz = s H_zz + s (C + C') + D' H_dd (s D) */
        {
            const int cnt = blocks[B_GD] ? gather(nd, BLOCK(B_GD), st[3 * B_GD + 1], 0, D, nz,
                                                  w.coef, w.rows) : 0;
            combo_scaled(nz, cnt, w.coef, w.rows, Lzt, s, Lzt);
        }
        if (blocks[B_HZD]) {
            read_block(nz, nd, BLOCK(B_HZD), st[3 * B_HZD + 1], st[3 * B_HZD + 2], 1.0,
                       PAT(B_HZD), Hzd);
            for (int i = 0; i < nz; ++i) {
                const int cnt = gather(nd, Hzd + (ptrdiff_t)i * nd, 1, 0, D, nz, w.coef, w.rows);
                combo(nz, cnt, w.coef, w.rows, NULL, C + (ptrdiff_t)i * nz);
            }
            for (int i = 0; i < nz; ++i)
                for (int j = 0; j < nz; ++j)
                    Lzzt[i * nz + j] += s * (C[i * nz + j] + C[j * nz + i]);
        }
        if (blocks[B_HDD]) {
            read_block(nd, nd, BLOCK(B_HDD), st[3 * B_HDD + 1], st[3 * B_HDD + 2], 1.0,
                       PAT(B_HDD), Hdd);
            int na = 0; /* P = H_dd D, only its rows with a nonzero in H_dd */
            for (int c = 0; c < nd; ++c) {
                const int cnt = gather(nd, Hdd + (ptrdiff_t)c * nd, 1, 0, D, nz, w.coef, w.rows);
                if (cnt) {
                    combo(nz, cnt, w.coef, w.rows, NULL, P + (ptrdiff_t)na * nz);
                    active[na++] = c;
                }
            }
            if (na) {
                for (int i = 0; i < nz; ++i) { /* Lzz_i += sum_c D[c, i] P_c */
                    double *Li = Lzzt + (ptrdiff_t)i * nz;
                    int cnt = 0;
                    for (int a = 0; a < na; ++a) {
                        const double f = D[(ptrdiff_t)active[a] * nz + i];
                        w.coef[cnt] = s * f;
                        w.rows[cnt] = P + (ptrdiff_t)a * nz;
                        cnt += f != 0.0;
                    }
                    if (cnt)
                        combo(nz, cnt, w.coef, w.rows, Li, Li);
                }
            }
        }

        /* ---- transition Jacobian: its factors, and Fz itself if wanted */
        if (Dout) {
            memcpy(Dout + (ptrdiff_t)t * nv * nz, D, (size_t)nv * nz * sizeof(double));
            if (kind == KIND_RUNNING) {
                read_block(nv, nv, BLOCK(B_JQ), st[3 * B_JQ + 1], st[3 * B_JQ + 2], 1.0,
                           PAT(B_JQ), Jqout + (ptrdiff_t)t * nv * nv);
                read_block(nv, nv, BLOCK(B_JV), st[3 * B_JV + 1], st[3 * B_JV + 2], 1.0,
                           PAT(B_JV), Jvout + (ptrdiff_t)t * nv * nv);
            }
        }
        if (!Fzt) {
            /* factors only */
        } else if (kind == KIND_IMPULSE) {
            memset(Fzt, 0, (size_t)nv * nz * sizeof(double));
            for (int i = 0; i < nv; ++i)
                Fzt[i * nz + i] = 1.0;
            memcpy(Fzt + (ptrdiff_t)nv * nz, D, (size_t)nv * nz * sizeof(double));
        } else {
            const double dt2 = dt * dt;
            read_block(nv, nv, BLOCK(B_JQ), st[3 * B_JQ + 1], st[3 * B_JQ + 2], 1.0,
                       PAT(B_JQ), Jq);
            read_block(nv, nv, BLOCK(B_JV), st[3 * B_JV + 1], st[3 * B_JV + 2], 1.0,
                       PAT(B_JV), Jv);
            for (int i = 0; i < nv; ++i) {
                double *Fi = Fzt + (ptrdiff_t)i * nz;
                const double *jv = Jv + i * nv, *jq = Jq + i * nv;
                const int cnt = gather(nv, jv, 1, 0, D, nz, w.coef, w.rows);
                combo_scaled(nz, cnt, w.coef, w.rows, NULL, dt2, Fi);
                for (int k = 0; k < nv; ++k) {
                    Fi[k] += jq[k];
                    Fi[nv + k] += dt * jv[k];
                }
            }
            for (int i = 0; i < nv; ++i) {
                double *Fi = Fzt + (ptrdiff_t)(nv + i) * nz;
                const double *Di = D + (ptrdiff_t)i * nz;
                for (int j = 0; j < nz; ++j)
                    Fi[j] = dt * Di[j];
                Fi[nv + i] += 1.0;
            }
        }
#undef BLOCK
    }
#undef PAT
    return RH5_ASM_OK;
}


/* ---------------------------------------------------------- the knot-function boundary */
int rh5_knot_check(const rh5_structure *S, int ndx)
{
    if (!S->calc.fn || !S->diff.fn || S->kind < 0 || S->kind > 2 || 2 * S->nv != ndx ||
        S->nc < 0 || S->nu < 0 || S->n_params < 0 || (S->kind != RH5_KIND_RUNNING && S->nu != 0))
        return -1;
    return 0;
}

static int knot_na(const rh5_structure *S) { return S->kind == RH5_KIND_TERMINAL ? 0 : S->nv; }

int64_t rh5_knot_value_size(const rh5_structure *S, int nx)
{
    return (int64_t)nx + 1 + knot_na(S) + S->nc;
}

int64_t rh5_knot_forces_offset(const rh5_structure *S, int nx)
{
    return (int64_t)nx + 1 + knot_na(S);
}

/* Rows and columns of every block diff may output (RH5_B_* order). */
static void block_shapes(const rh5_structure *S, int rows[RH5_N_BLOCKS], int cols[RH5_N_BLOCKS])
{
    const int nv = S->nv, nc = S->nc, nd = nv + nc;
    const int nz = S->kind == RH5_KIND_TERMINAL ? 2 * nv : 2 * nv + S->nu;
    const int r[RH5_N_BLOCKS] = {nv, nc, nd, nv, nv, nz, nd, nz, nz, nd};
    const int c[RH5_N_BLOCKS] = {nv, nv, nz, nv, nv, 1, 1, nz, nd, nd};
    for (int b = 0; b < RH5_N_BLOCKS; ++b) {
        rows[b] = r[b];
        cols[b] = c[b];
    }
}

int64_t rh5_knot_blocks_size(const rh5_structure *S)
{
    int rows[RH5_N_BLOCKS], cols[RH5_N_BLOCKS];
    block_shapes(S, rows, cols);
    int64_t total = 0;
    for (int b = 0; b < RH5_N_BLOCKS; ++b)
        if (S->blocks & (1u << b))
            total += (int64_t)rows[b] * cols[b];
    return total;
}

int64_t rh5_knot_work_size(const rh5_structure *S)
{
    return rh5_assembly_work_size(S->nv, S->nc, S->nu);
}

int64_t rh5_knot_iwork_size(const rh5_structure *S)
{
    return rh5_assembly_iwork_size(S->nv, S->nc, S->nu);
}

void rh5_knot_value_outputs(const rh5_structure *S, int nx, double *v, uintptr_t *res)
{
    const int na = knot_na(S);
    res[0] = (uintptr_t)v;                  /* xnext */
    res[1] = (uintptr_t)(v + nx);           /* cost */
    res[2] = 0;                             /* cost terms: not wanted */
    res[3] = (uintptr_t)(v + nx + 1 + na);  /* forces */
    res[4] = (uintptr_t)(v + nx + 1);       /* a */
}

static int knot_calc_diff(const rh5_structure *S, int nx, const double *x, const double *u,
                          const double *p, const double *values, double *Fz, double *D,
                          double *Jq, double *Jv, double *Lz, double *Lzz, const double **arg,
                          double **resw, rh5_casadi_int *iw, double *w, double *blocks,
                          double *work, int *iwork, int zeros_kept);

int rh5_knot_calc_diff(const rh5_structure *S, int nx, const double *x, const double *u,
                       const double *p, const double *values, double *Fz, double *Lz,
                       double *Lzz, const double **arg, double **resw, rh5_casadi_int *iw,
                       double *w, double *blocks, double *work, int *iwork)
{
    return knot_calc_diff(S, nx, x, u, p, values, Fz, NULL, NULL, NULL, Lz, Lzz, arg, resw, iw,
                          w, blocks, work, iwork, 0);
}

int rh5_knot_calc_diff_factored(const rh5_structure *S, int nx, const double *x,
                                const double *u, const double *p, const double *values,
                                double *D, double *Jq, double *Jv, double *Lz, double *Lzz,
                                const double **arg, double **resw, rh5_casadi_int *iw,
                                double *w, double *blocks, double *work, int *iwork,
                                int zeros_kept)
{
    return knot_calc_diff(S, nx, x, u, p, values, NULL, D, Jq, Jv, Lz, Lzz, arg, resw, iw, w,
                          blocks, work, iwork, zeros_kept);
}

void rh5_knot_transition(const rh5_structure *S, const double *D, const double *Jq,
                         const double *Jv, rh5_transition *tr)
{
    tr->D = D;
    if (S->kind == RH5_KIND_RUNNING) { /* symplectic Euler: v' = v + dt a, q' = q + dt v' */
        const double dt = S->dt;
        tr->Jq = Jq;
        tr->Jv = Jv;
        tr->c1 = dt;
        tr->c2 = 1.0;
        tr->c3 = dt * dt;
        tr->c4 = dt;
    } else { /* impulse: q' = q, v' = v + Dv (D holds the velocity map) */
        tr->Jq = NULL;
        tr->Jv = NULL;
        tr->c1 = 0.0;
        tr->c2 = 0.0;
        tr->c3 = 0.0;
        tr->c4 = 1.0;
    }
}

static int knot_calc_diff(const rh5_structure *S, int nx, const double *x, const double *u,
                          const double *p, const double *values, double *Fz, double *D,
                          double *Jq, double *Jv, double *Lz, double *Lzz, const double **arg,
                          double **resw, rh5_casadi_int *iw, double *w, double *blocks,
                          double *work, int *iwork, int zeros_kept)
{
    int rows[RH5_N_BLOCKS], cols[RH5_N_BLOCKS];
    block_shapes(S, rows, cols);
    const double *bp[RH5_N_BLOCKS];
    int64_t st[3 * RH5_N_BLOCKS];
    double *next = blocks;
    int r = 0;
    for (int b = 0; b < RH5_N_BLOCKS; ++b) {
        bp[b] = NULL;
        st[3 * b] = st[3 * b + 1] = st[3 * b + 2] = 0;
        if (!(S->blocks & (1u << b)))
            continue;
        resw[r++] = next;
        if (!(b == RH5_B_J && S->nc == 0)) {
            bp[b] = next;
            st[3 * b + 1] = rows[b] > 1 ? 1 : 0;
            st[3 * b + 2] = cols[b] > 1 ? rows[b] : 0;
        }
        next += (ptrdiff_t)rows[b] * cols[b];
    }
    arg[0] = x;
    arg[1] = u;
    arg[2] = p;
    arg[3] = values + nx + 1; /* d = (a, forces) */
    if (S->diff.fn(arg, resw, iw, w, zeros_kept ? RH5_ZEROS_KEPT : 0))
        return 1;
    int failed = -1;
    if (assemble(1, S->kind, S->nv, S->nc, S->nu, S->dt, bp, st, S->pattern, Fz,
                 S->kind == RH5_KIND_TERMINAL ? NULL : D, Jq, Jv, Lz, Lzz, work, iwork,
                 &failed) != 0)
        return 2;
    return 0;
}

