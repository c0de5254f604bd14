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
    P_RES,        /* double[11]: in: [1] bound2 = max_i ||S_i||², [2] (SIGMA_LIMIT/2)²,
                     [3] SIGMA_LIMIT, [4 .. 3 + nc] the weights w_p (nc = 4), [8] u,
                     [9] amp, [10] phase (of this call); out: [0] max σ */
    P_NC,         /* nc: 1 (an exact chunk operator), 4 (the knot stack of an interpolated
                     one-sub-step map, applied k = R / n - 1 times) */
    P_SEL,        /* (of this call) -1: no stresses (not the last chunk of its segment);
                     0 / 1: σ into buffer P_SIG0 / P_SIG1 */
    P_LEN
};

/* Four doubles as one value (GNU vector extension: AVX2 registers in the x86-64-v3 clone,
 * SSE2 pairs in the default one); aligned(8): loads and stores need no 32-byte alignment. */
typedef double v4d __attribute__((vector_size(32), aligned(8)));

static inline v4d load4(const double *p) { v4d v; memcpy(&v, p, sizeof v); return v; }
static inline void store4(double *p, v4d v) { memcpy(p, &v, sizeof v); }

/* out (rows,) = Σ_{j < cols} at[j rows + i] v[j]: a column-major GEMV, the columns summed in
 * order j = 0, 1, .. for every row (out[i] = a_0[i] v_0, then += a_j[i] v_j; fused
 * multiply-adds in the x86-64-v3 clone). Rows are taken 32 at a time as 8 vectors of sums
 * kept in registers across the whole column loop (one load of `at` per 4 multiply-adds,
 * 8 independent chains to cover the FMA latency, out written once), then 4 at a time, then
 * one by one. Every row's arithmetic is the same whichever block it falls in. */
AD_CLONES static void gemv_columns(const double *restrict at, int64_t rows, int64_t cols,
                                   const double *restrict v, double *restrict out)
{
    int64_t i0 = 0;
    for (; i0 + 32 <= rows; i0 += 32) {
        const double *a = at + i0;
        const v4d b0 = {v[0], v[0], v[0], v[0]};
        v4d s0 = load4(a) * b0, s1 = load4(a + 4) * b0, s2 = load4(a + 8) * b0,
            s3 = load4(a + 12) * b0, s4 = load4(a + 16) * b0, s5 = load4(a + 20) * b0,
            s6 = load4(a + 24) * b0, s7 = load4(a + 28) * b0;
        for (int64_t j = 1; j < cols; j++) {
            const double *c = a + j * rows;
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
            s0 += load4(a + j * rows) * (v4d){v[j], v[j], v[j], v[j]};
        store4(out + i0, s0);
    }
    for (; i0 < rows; i0++) {
        double s0 = at[i0] * v[0];
        for (int64_t j = 1; j < cols; j++)
            s0 += at[i0 + j * rows] * v[j];
        out[i0] = s0;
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
         * sub-steps z <- Ẽ z, each a column sweep over the m x m Ẽ (all m rows: the last
         * three carry u and rotate the harmonic pair (c, s), so the next z is the whole
         * product); the η of each sub-step go to y, the state of the last to x */
        const double *kt = (const double *)(intptr_t)plan[P_OPT];
        const int64_t k = rows / n - 1;
        double *cur = z, *nxt = z + m, *et = z + 2 * m;
        combine4(kt, m * m, res + 4, et);
        for (int64_t j = 0; j < k; j++) {
            gemv_columns(et, m, m, cur, nxt);
            memcpy(y + j * n, nxt, (size_t)n * sizeof(double));
            double *t = cur;
            cur = nxt;
            nxt = t;
        }
        memcpy(y + k * n, cur + n, (size_t)n * sizeof(double));  /* η'_k */
        memcpy(x, cur, (size_t)n2 * sizeof(double));
    } else {
        gemv_columns((const double *)(intptr_t)plan[P_OPT], rows, m, z, y);
        memcpy(x, y + (rows - n2), (size_t)n2 * sizeof(double));  /* x_k = [η_k; η'_k] */
    }
    if (sigma_out < 0)
        return 0;

    /* σ = S η_k (η_k: the first n entries of x_k), its max, the SIGMA_LIMIT decision */
    const int64_t n_sig = plan[P_NSIG];
    double *sigma = (double *)(intptr_t)plan[sigma_out ? P_SIG1 : P_SIG0];
    gemv_columns((const double *)(intptr_t)plan[P_ST], n_sig, n, x, sigma);
    res[0] = max_lanes(sigma, n_sig);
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
    const double limit = res[3];
    int64_t beyond = 0;
    for (int64_t i = 0; i < n_sig; i++)
        beyond += !(fabs(sigma[i]) <= limit);
    return beyond != 0;
}
