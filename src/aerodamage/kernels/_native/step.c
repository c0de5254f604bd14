/* The held-q step of the Simulator: one chunk of sub-steps in one call
 * (Python side: kernels/native_step.py; numpy twin: Simulator._propagate's numpy branch and
 * native_step.held_chunk_reference).
 *
 * What one call computes (n modes, n2 = 2n state entries, m = n2 + 3 chunk inputs, R rows
 * of the compact chunk operator = k n + n for a chunk of k sub-steps):
 *
 *   z      = [x_0; u; amp sin(phase); -amp cos(phase)]          (m,)  the chunk's input
 *   y      = Op z                                                 (R,)  [η_1 .. η_k, η'_k]
 *   x_k    = y[R - n2 : R]                                        (n2,) the state at its end
 * or, for a changing q∞ (nc = 4: the interpolated one-sub-step map, Simulator's
 * _native_any_chunk), from the knot stack K_0 .. K_3 (each m x m) and the Hermite weights w:
 *   Ẽ      = Σ_p w_p K_p                                          (m, m)
 *   z_j    = Ẽ z_(j-1), j = 1 .. k  (z_0 = z)                      the augmented state
 *   y      = [η of z_1 .. η of z_k, η' of z_k],  x_k = the first n2 entries of z_k
 * and, when asked (the last chunk of a segment):
 *   σ      = S η_k                     (n_sig,) the transverse ply stresses at the end
 *   max σ, and the SIGMA_LIMIT decision of Simulator._propagate:
 *   refused = !(x·x · bound2 <= bound_limit2) && !(Σx finite && every |σ_i| <= limit)
 *
 * The matrices come TRANSPOSED (column-major copies, made once per cached operator by the
 * wrapper): opT is (m, R) with opT[j R + i] = Op[i][j] (for nc = 4: four (m, m) blocks,
 * block p holding K_p transposed), sT is (n, n_sig). A product then is
 * a sum of scaled columns, out[i] = Σ_j a_j[i] v_j, accumulated for j = 0, 1, .. in that
 * order for every i: the inner loop runs over i with no reduction, so gcc vectorises it
 * without reassociating anything (AVX2 + FMA in the x86-64-v3 clone). Each out[i] is the
 * same dot product as numpy's GEMV up to the order of its terms (and FMA contraction):
 * the results differ from the numpy twin by round-off only (tests/test_native_step.py).
 *
 * Memory: the wrapper owns every array (sizes checked there, and fixed per plan); this
 * file allocates nothing and writes only into the plan's scratch arrays (y, x, z, the
 * selected σ buffer, res), never into an array a Simulator state holds.
 */
#include <math.h>
#include <stdint.h>
#include <string.h>

#include "native.h"

/* The plan: an int64 block built by native_step.HeldChunkPlan (addresses as integers). */
enum {
    P_ROWS = 0,   /* R: rows of the chunk operator (k n + n) */
    P_N2,         /* n2 = 2n: state entries (R >= n2, m = n2 + 3) */
    P_OPT,        /* double[m * R]: the operator, transposed */
    P_X,          /* double[n2]: in: x_0; out: x_k (may be read and written: z copies it) */
    P_Z,          /* double[2 m + m m]: scratch for z (nc = 4: z_j, z_(j+1) and Ẽ transposed) */
    P_Y,          /* double[R]: out: y */
    P_NSIG,       /* n_sig: stress signals (rows of S) */
    P_ST,         /* double[n * n_sig]: S transposed */
    P_SIG0,       /* double[n_sig]: σ buffer 0 */
    P_SIG1,       /* double[n_sig]: σ buffer 1 */
    P_RES,        /* double[12]: in: [1] bound2 = max_i ||S_i||², [2] (SIGMA_LIMIT/2)²,
                     [3] SIGMA_LIMIT, [4 .. 3 + nc] the weights w_p (nc = 4), [8] u,
                     [9] amp, [10] phase (of this call); out: [0] max σ, [11] the σ_i
                     computed for it (n_sig without groups) */
    P_NC,         /* nc: 1 (an exact chunk operator), 4 (the knot stack of an interpolated
                     one-sub-step map, applied k = R / n - 1 times) */
    P_SEL,        /* (of this call) -1: no stresses (not the last chunk of its segment);
                     0 / 1: the stresses at the end: σ into buffer P_SIG0 / P_SIG1 (without
                     groups; with them only when the SIGMA_LIMIT bound cannot decide) */
    P_NGRP,       /* ng: groups of the stress rows (0: none, every σ_i is computed) */
    P_GSTART,     /* int64[ng + 1]: group g is rows [start[g], start[g+1]) of P_SPT */
    P_GBOX,       /* double[3 n ng]: lo (n, ng), hi (n, ng), amax (n, ng): each group's
                     smallest and largest entry of each column of S, and the larger of
                     their magnitudes (column j of every group contiguous) */
    P_SPT,        /* double[n * n_sig]: S transposed with its rows in group order */
    P_GWORK,      /* double[2 ng + n_sig]: the groups' bounds and the evaluated σ */
    P_LEN
};

/* Four doubles as one value (GNU vector extension: AVX2 registers in the x86-64-v3 clone,
 * SSE2 pairs in the default one); aligned(8): loads and stores need no 32-byte alignment. */
typedef double v4d __attribute__((vector_size(32), aligned(8)));

static inline v4d load4(const double *p) { v4d v; memcpy(&v, p, sizeof v); return v; }
static inline void store4(double *p, v4d v) { memcpy(p, &v, sizeof v); }

/* out (rows,) = Σ_{j < cols} at[j ld + i] v[j] (ld >= rows: the rows of a taller matrix's
 * block): a column-major GEMV, the columns summed in order j = 0, 1, .. for every row (out[i] = a_0[i] v_0, then += a_j[i] v_j; fused
 * multiply-adds in the x86-64-v3 clone). Rows are taken 32 at a time as 8 vectors of sums
 * kept in registers across the whole column loop (one load of `at` per 4 multiply-adds,
 * 8 independent chains to cover the FMA latency, out written once), then 4 at a time, then
 * the last 1-3 as one zero-padded vector. Every row's arithmetic is the same whichever
 * block it falls in (tests/test_native_step.py checks it for every row count mod 32). */
AD_CLONES static void gemv_columns(const double *restrict at, int64_t rows, int64_t ld,
                                   int64_t cols, const double *restrict v,
                                   double *restrict out)
{
    int64_t i0 = 0;
    for (; i0 + 32 <= rows; i0 += 32) {
        const double *a = at + i0;
        const v4d b0 = {v[0], v[0], v[0], v[0]};
        v4d s0 = load4(a) * b0, s1 = load4(a + 4) * b0, s2 = load4(a + 8) * b0,
            s3 = load4(a + 12) * b0, s4 = load4(a + 16) * b0, s5 = load4(a + 20) * b0,
            s6 = load4(a + 24) * b0, s7 = load4(a + 28) * b0;
        for (int64_t j = 1; j < cols; j++) {
            const double *c = a + j * ld;
            const v4d b = {v[j], v[j], v[j], v[j]};
            s0 += load4(c) * b;
            s1 += load4(c + 4) * b;
            s2 += load4(c + 8) * b;
            s3 += load4(c + 12) * b;
            s4 += load4(c + 16) * b;
            s5 += load4(c + 20) * b;
            s6 += load4(c + 24) * b;
            s7 += load4(c + 28) * b;
        }
        store4(out + i0, s0);
        store4(out + i0 + 4, s1);
        store4(out + i0 + 8, s2);
        store4(out + i0 + 12, s3);
        store4(out + i0 + 16, s4);
        store4(out + i0 + 20, s5);
        store4(out + i0 + 24, s6);
        store4(out + i0 + 28, s7);
    }
    for (; i0 + 4 <= rows; i0 += 4) {
        const double *a = at + i0;
        v4d s0 = load4(a) * (v4d){v[0], v[0], v[0], v[0]};
        for (int64_t j = 1; j < cols; j++)
            s0 += load4(a + j * ld) * (v4d){v[j], v[j], v[j], v[j]};
        store4(out + i0, s0);
    }
    if (i0 < rows) {  /* the last 1-3 rows: the 4-row block's vector arithmetic on lanes
                        * padded with zeros (a scalar loop is compiled differently -- no
                        * fused multiply-add -- and would round some rows otherwise) */
        const int64_t r = rows - i0;
        const double *a = at + i0;
        v4d s0 = (v4d){a[0], r > 1 ? a[1] : 0.0, r > 2 ? a[2] : 0.0, 0.0}
                 * (v4d){v[0], v[0], v[0], v[0]};
        for (int64_t j = 1; j < cols; j++) {
            const double *c = a + j * ld;
            s0 += (v4d){c[0], r > 1 ? c[1] : 0.0, r > 2 ? c[2] : 0.0, 0.0}
                  * (v4d){v[j], v[j], v[j], v[j]};
        }
        for (int64_t l = 0; l < r; l++)
            out[i0 + l] = s0[l];
    }
}

typedef int64_t v4i __attribute__((vector_size(32), aligned(8)));

/* the larger of a and b in each lane (a comparison mask selects it, bit for bit) */
static inline v4d max4(v4d a, v4d b)
{
    const v4i gt = a > b;  /* all ones where a is larger */
    return (v4d)(((v4i)a & gt) | ((v4i)b & ~gt));
}

/* max_i s[i] (n >= 1): 4 vectors of running maxima over blocks of 16 (independent chains:
 * the comparisons' latency overlaps), then blocks of 4, the lanes and the tail. Exact: a
 * maximum does not depend on the order (the caller uses it for finite s only). */
AD_CLONES static double max_lanes(const double *restrict s, int64_t n)
{
    double m = s[0];
    int64_t i = 0;
    if (n >= 4) {
        v4d m0 = load4(s), m1 = m0, m2 = m0, m3 = m0;
        for (; i + 16 <= n; i += 16) {
            m0 = max4(load4(s + i), m0);
            m1 = max4(load4(s + i + 4), m1);
            m2 = max4(load4(s + i + 8), m2);
            m3 = max4(load4(s + i + 12), m3);
        }
        for (; i + 4 <= n; i += 4)
            m0 = max4(load4(s + i), m0);
        m0 = max4(max4(m0, m1), max4(m2, m3));
        for (int l = 0; l < 4; l++)
            m = m0[l] > m ? m0[l] : m;
    }
    for (; i < n; i++)
        m = s[i] > m ? s[i] : m;
    return m;
}

/* out (len,) = w[0] k[i] + w[1] k[len + i] + w[2] k[2 len + i] + w[3] k[3 len + i]: the
 * Hermite combination of four knot blocks, summed in that order for every entry (the order
 * of numpy's (4,) @ (4, len) in the twin up to FMA contraction) */
AD_CLONES static void combine4(const double *restrict k, int64_t len, const double *restrict w,
                               double *restrict out)
{
    const double w0 = w[0], w1 = w[1], w2 = w[2], w3 = w[3];
    for (int64_t i = 0; i < len; i++)
        out[i] = w0 * k[i] + w1 * k[len + i] + w2 * k[2 * len + i] + w3 * k[3 * len + i];
}

/* max_i σ_i of σ = S η without most of the σ_i (P_NGRP > 0). Each group of rows has a box:
 * lo[g][j] <= S_ij <= hi[g][j] for its rows i, so that
 *     σ_i <= ub_g = Σ_j max(lo[g][j] η_j, hi[g][j] η_j)   for every row i of group g.
 * The group of the largest bound is evaluated first (its σ_i by the same column sweep as
 * the full σ, so each σ_i is bit for bit the one gemv_columns gives in the full product),
 * then every other group whose bound reaches the best σ_i so far (less a margin for the
 * round-off of both: 1e-12 Σ_j max(|lo|, |hi|) |η_j|, far beyond the few ulps of 16-term
 * sums); a group below it cannot hold the max. The result is the max of the full σ exactly.
 * (NaN in η: every comparison fails, the groups are skipped or not, the result is NaN or a
 * σ_i; the caller refuses such a state by its SIGMA_LIMIT decision.) */
AD_CLONES static double max_grouped(const int64_t *plan, const double *restrict eta,
                                    double *restrict evaluated)
{
    const int64_t n = plan[P_N2] / 2, n_sig = plan[P_NSIG], ng = plan[P_NGRP];
    const int64_t *start = (const int64_t *)(intptr_t)plan[P_GSTART];
    const double *lo = (const double *)(intptr_t)plan[P_GBOX], *hi = lo + n * ng,
                 *amax = hi + n * ng;
    const double *spt = (const double *)(intptr_t)plan[P_SPT];
    double *ub = (double *)(intptr_t)plan[P_GWORK], *ab = ub + ng, *sig = ab + ng;
    /* the bounds of all groups, summed over the columns: eight groups at a time (two
     * vectors, independent chains of each sum), the rest (fewer than 8 groups: a small
     * stress matrix) one by one; the bounds need no exact arithmetic, only their margin */
    int64_t g0 = 0;
    for (; g0 + 8 <= ng; g0 += 8) {
        v4d u0 = {0.0, 0.0, 0.0, 0.0}, u1 = u0, a0 = u0, a1 = u0;
        for (int64_t j = 0; j < n; j++) {
            const v4d e = {eta[j], eta[j], eta[j], eta[j]};
            const double fe = fabs(eta[j]);
            const v4d ae = {fe, fe, fe, fe};
            const double *l = lo + j * ng + g0, *h = hi + j * ng + g0, *am = amax + j * ng + g0;
            u0 += max4(load4(l) * e, load4(h) * e);
            u1 += max4(load4(l + 4) * e, load4(h + 4) * e);
            a0 += load4(am) * ae;
            a1 += load4(am + 4) * ae;
        }
        store4(ub + g0, u0);
        store4(ub + g0 + 4, u1);
        store4(ab + g0, a0);
        store4(ab + g0 + 4, a1);
    }
    for (; g0 < ng; g0++) {
        double u = 0.0, a = 0.0;
        for (int64_t j = 0; j < n; j++) {
            const double pl = lo[j * ng + g0] * eta[j], ph = hi[j * ng + g0] * eta[j];
            u += pl > ph ? pl : ph;
            a += amax[j * ng + g0] * fabs(eta[j]);
        }
        ub[g0] = u;
        ab[g0] = a;
    }
    int64_t top = 0;
    for (int64_t g = 1; g < ng; g++)
        top = ub[g] > ub[top] ? g : top;
    const int64_t r0 = start[top], r1 = start[top + 1];
    gemv_columns(spt + r0, r1 - r0, n_sig, n, eta, sig + r0);
    double best = max_lanes(sig + r0, r1 - r0);
    int64_t rows = r1 - r0;
    for (int64_t g = 0; g < ng; g++) {
        if (g == top || !(ub[g] + 1e-12 * ab[g] >= best))
            continue;
        const int64_t a0 = start[g], a1 = start[g + 1];
        gemv_columns(spt + a0, a1 - a0, n_sig, n, eta, sig + a0);
        const double m = max_lanes(sig + a0, a1 - a0);
        best = m > best ? m : best;
        rows += a1 - a0;
    }
    *evaluated = (double)rows;
    return best;
}

/* out (n_sig,) = S η by the column sweep of the held-q step's stresses: st (n, n_sig) is S
 * transposed, η (n,). Every σ_i bit for bit the one the step computes (in full or in its
 * groups): Simulator.field_arrays' σ2 of the compiled path, whose max is max_sigma2. */
AD_EXPORT void ad_stress(const double *st, int64_t n_sig, int64_t n, const double *eta,
                         double *out)
{
    gemv_columns(st, n_sig, n_sig, n, eta, out);
}

/* One chunk of the held-q step (see the top of this file), its scalars in the plan (u,
 * amp, phase in res[8..10], sel in plan[P_SEL]: ctypes converts a Python float argument at
 * ~0.1-0.3 us, a store into a ctypes array costs less). Returns 0, or 1 when the stresses
 * are refused (beyond SIGMA_LIMIT, NaN or inf). */
AD_EXPORT int64_t ad_held_chunk(const int64_t *plan)
{
    const int64_t rows = plan[P_ROWS], n2 = plan[P_N2], m = n2 + 3, n = n2 / 2;
    double *x = (double *)(intptr_t)plan[P_X];
    double *z = (double *)(intptr_t)plan[P_Z];
    double *y = (double *)(intptr_t)plan[P_Y];
    double *res = (double *)(intptr_t)plan[P_RES];
    const int64_t nc = plan[P_NC], sigma_out = plan[P_SEL];
    const double u = res[8], amp = res[9], phase = res[10];

    /* z = [x_0; u; c_0; s_0], c_0 = amp sin(ω t_0), s_0 = -amp cos(ω t_0): the same
     * expressions (and libm) as the numpy branch, so z is bit for bit its z */
    memcpy(z, x, (size_t)n2 * sizeof(double));
    z[n2] = u;
    z[n2 + 1] = amp * sin(phase);
    z[n2 + 2] = -amp * cos(phase);
    if (nc == 4) {
        /* Ẽ = Σ_p w_p K_p entry by entry (in the transposed layout of the blocks), then k
         * sub-steps z <- Ẽ z (all m rows: the last three carry u and rotate the harmonic
         * pair (c, s), so the next z is the whole product); the η of each sub-step go to
         * y, the state of the last to x */
        const double *kt = (const double *)(intptr_t)plan[P_OPT];
        const int64_t k = rows / n - 1;
        double *cur = z, *nxt = z + m, *et = z + 2 * m;
        combine4(kt, m * m, res + 4, et);
        for (int64_t j = 0; j < k; j++) {
            /* the state rows over all m columns; the last three (u, c, s) have exact zeros
             * in the first n2 columns (E is block triangular, and so are its Hermite
             * combinations), so they are their 3 x 3 block times (u, c, s): the same sums
             * less terms 0 z_i */
            gemv_columns(et, n2, m, m, cur, nxt);
            gemv_columns(et + n2 * m + n2, 3, m, 3, cur + n2, nxt + n2);
            memcpy(y + j * n, nxt, (size_t)n * sizeof(double));
            double *t = cur;
            cur = nxt;
            nxt = t;
        }
        memcpy(y + k * n, cur + n, (size_t)n * sizeof(double));  /* η'_k */
        memcpy(x, cur, (size_t)n2 * sizeof(double));
    } else {
        gemv_columns((const double *)(intptr_t)plan[P_OPT], rows, rows, m, z, y);
        memcpy(x, y + (rows - n2), (size_t)n2 * sizeof(double));  /* x_k = [η_k; η'_k] */
    }
    if (sigma_out < 0)
        return 0;

    /* max σ, σ = S η_k (η_k: the first n entries of x_k): by groups (max_grouped), or every
     * σ_i into the σ buffer and their max */
    const int64_t n_sig = plan[P_NSIG];
    const double *st = (const double *)(intptr_t)plan[P_ST];
    double *sigma = (double *)(intptr_t)plan[sigma_out ? P_SIG1 : P_SIG0];
    const int grouped = plan[P_NGRP] > 0;
    if (grouped) {
        res[0] = max_grouped(plan, x, res + 11);
    } else {
        gemv_columns(st, n_sig, n_sig, n, x, sigma);
        res[0] = max_lanes(sigma, n_sig);
        res[11] = (double)n_sig;
    }
    double xx = 0.0, sx = 0.0;
    for (int64_t i = 0; i < n2; i++) {
        xx += x[i] * x[i];
        sx += x[i];
    }
    /* ||S_i||² x·x <= (SIGMA_LIMIT/2)²: every |σ_i| is within the limit (false for NaN) */
    if (xx * res[1] <= res[2])
        return 0;
    /* otherwise the stresses themselves: every entry finite and within the limit (a NaN
     * fails the comparison; a finite sum of x means every entry of x is finite) */
    if (!isfinite(sx))
        return 1;
    if (grouped)  /* the bound could not decide: every σ_i */
        gemv_columns(st, n_sig, n_sig, n, x, sigma);
    const double limit = res[3];
    int64_t beyond = 0;
    for (int64_t i = 0; i < n_sig; i++)
        beyond += !(fabs(sigma[i]) <= limit);
    return beyond != 0;
}
