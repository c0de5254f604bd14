/* The streaming rainflow count of kernels/modal_count.py in C: ad_count_bounds (the block's
 * bounds, BlockBounds), ad_count_block (count_block), ad_count_reversals (count_reversals of
 * one signal sigma = eta s). The numpy functions of modal_count.py are the reference twin; read
 * that module's docstring first: it is the specification (peak-driven damage = the sum of
 * f(peak) over the block's peaks + the end half-terms, the direction carried across blocks).
 *
 * What this file computes exactly
 * -------------------------------
 * For a signal with operator row S (n,), the stress of row t is DEFINED here as
 *
 *     sigma_t = (((0 + eta[t][0] S[0]) + eta[t][1] S[1]) + ...) + eta[t][n-1] S[n-1],
 *
 * the plain left-to-right sum of rounded products (no fused multiply-add: see the pragma
 * below), the same operation sequence in every loop below, so every place that computes
 * sigma_t gets the same bits -- the coarse rows, the fine rows, the last two rows, the
 * reversals of the top signal, ad_count_reversals.
 * With that, ad_count_block returns the dense kernel (modal_count._dense) applied to the
 * sequence sigma_0 .. sigma_{n_t-1}, exactly up to the summation of the f values: peaks and
 * directions are decided on the very numbers a dense evaluation would see. The bounds only
 * decide where that evaluation can be skipped, and they carry margins (MARGIN of each
 * signal's envelope) far above the round-off of any sigma_t (~n 1e-16 of it), so a skipped
 * interval is one the dense evaluation of the same numbers would find nothing in.
 *
 * Conventions (native.h): float64 C-contiguous arrays, int64 sizes, uint8 booleans. The
 * Python wrapper (modal_count._native_count) checks shapes, dtypes and contiguity; this file
 * checks the sizes and indices it is given again and returns a negative code instead of
 * touching memory outside them.
 */
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "native.h"

/* No fused multiply-add contraction in this file: sigma_t must be the same bits wherever it
 * is computed (scalar loops, vector loops, either clone), which fp-contract=fast (GCC's
 * default) does not promise: it fuses some products and not others. Every "acc + x y" below
 * is a rounded product, then a rounded sum. */
#pragma GCC optimize("fp-contract=off")

#define ALWAYS_INLINE static inline __attribute__((always_inline))

/* four doubles (GCC vector extension: one AVX register in the x86-64-v3 clone, two SSE2
 * registers in the default one; element-wise IEEE arithmetic either way) */
typedef double v4d __attribute__((vector_size(32)));
typedef int64_t v4i __attribute__((vector_size(32)));  /* shuffle masks */

/* eight floats (the screen's float32 arithmetic) */
typedef float v8f __attribute__((vector_size(32)));

ALWAYS_INLINE v8f v8_load(const float *p) {
    v8f x;
    memcpy(&x, p, sizeof x);
    return x;
}

ALWAYS_INLINE v4d v4_load(const double *p) {
    v4d x;
    memcpy(&x, p, sizeof x);
    return x;
}

ALWAYS_INLINE void v4_store(double *p, v4d x) { memcpy(p, &x, sizeof x); }

/* relative margin of each signal's envelope in every bound (modal_count.MARGIN) */
#define CNT_MARGIN 1e-12
/* signals handled per chunk of the screen (stack arrays) */
#define CNT_CHUNK 256


/* error codes (negative): bad sizes, a subset index out of range, a work buffer too small,
 * no memory */
#define CNT_EARG (-1)
#define CNT_EINDEX (-2)
#define CNT_EWORK (-3)
#define CNT_ENOMEM (-4)

/* ---------------------------------------------------------------- the block's grid ----- */

/* The coarse rows of a block of n_t >= 3 rows: c_j = j stride for j < n_j and c_{n_j} =
 * n_t - 1, with n_j = ceil((n_t - 2) / stride) (numpy: append(arange(0, n_t - 2, stride),
 * n_t - 1); the last interval has 2 .. stride + 1 differences). */
ALWAYS_INLINE int64_t grid_intervals(int64_t n_t, int64_t stride) {
    return (n_t - 2 + stride - 1) / stride;
}

ALWAYS_INLINE int64_t grid_row(int64_t j, int64_t n_j, int64_t n_t, int64_t stride) {
    return j < n_j ? j * stride : n_t - 1;
}

/* Layout of the bounds work buffer (doubles), for n_t >= 3:
 *   etaT   [n][n_t]      eta transposed (the fine rows of one mode are contiguous)
 *   etacT  [n][ncpp]     the coarse rows, transposed (ncpp: n_j + 1 rounded up to 4, the
 *                        columns beyond n_j zero: the coarse stresses in vector blocks)
 *   devr   [n_j][n]      curv_j L_j^2 / 8 + margin: times |S|, the largest deviation of a
 *                        signal from interval j's chord (+ its margin)
 *   sprr   [n_j][n]      curv_j L_j (L_j - 1) / 2 + margin: times |S|, the spread of the
 *                        differences times L about the chord's slope (+ margin)
 *   devmax [n]           max_j devr[j] (one dot bounds every interval's deviation)
 *   sprmax [n]           max_j sprr[j] (one dot bounds every interval's spread)
 *   env    [n]           max_t |eta_m(t)| <= env_m (BlockBounds.envelope)
 * then the scratch of ad_count_block:
 *   dlt [n] (eta_last - eta_prev), coarse [ncpp], fine [stride + 18] (room for a block of 16 rows beyond the interval's)
 */
typedef struct {
    int64_t n_t, n, stride, n_j, ncpp;
    double *etaT, *etacT, *devr, *sprr, *devmax, *sprmax, *env, *dlt, *coarse, *fine;
} bounds_t;

ALWAYS_INLINE int64_t padded(int64_t n_j) { return (n_j + 1 + 3) / 4 * 4; }

static int64_t work_size(int64_t n_t, int64_t n, int64_t stride) {
    if (n_t < 3) return 0;
    int64_t n_j = grid_intervals(n_t, stride), ncpp = padded(n_j);
    return n * n_t + n * ncpp + 2 * n_j * n + 4 * n + ncpp + (stride + 18);
}

static void layout(bounds_t *b, double *work, int64_t n_t, int64_t n, int64_t stride) {
    b->n_t = n_t;
    b->n = n;
    b->stride = stride;
    b->n_j = grid_intervals(n_t, stride);
    b->ncpp = padded(b->n_j);
    b->etaT = work;
    b->etacT = b->etaT + n * n_t;
    b->devr = b->etacT + n * b->ncpp;
    b->sprr = b->devr + b->n_j * n;
    b->devmax = b->sprr + b->n_j * n;
    b->sprmax = b->devmax + n;
    b->env = b->sprmax + n;
    b->dlt = b->env + n;
    b->coarse = b->dlt + n;
    b->fine = b->coarse + b->ncpp;
}

/* Doubles of work ad_count_bounds / ad_count_block need for a block (0 for n_t < 3, where no
 * bounds are used); -1 for bad sizes. */
AD_EXPORT int64_t ad_count_work_size(int64_t n_t, int64_t n, int64_t stride) {
    if (n_t < 2 || n < 1 || stride < 1 || n_t > (INT64_C(1) << 40) || n > (1 << 20)
        || stride > (INT64_C(1) << 40))
        return -1;
    return work_size(n_t, n, stride);
}

/* modal_count.block_bounds in C, into the work buffer (its layout above). */
ALWAYS_INLINE void bounds_fill(bounds_t *b, const double *eta) {
    const int64_t n_t = b->n_t, n = b->n, stride = b->stride, n_j = b->n_j, ncp = b->ncpp;
    /* the transposes (the padding columns of etacT zero); etaT in 4 x 4 tiles (four rows'
     * four modes loaded, shuffled into four columns, stored), the edges one by one */
    int64_t t4 = n_t / 4 * 4, n4 = n / 4 * 4;
    for (int64_t t = 0; t < t4; t += 4)
        for (int64_t m = 0; m < n4; m += 4) {
            const double *e = eta + t * n + m;
            const v4d r0 = v4_load(e), r1 = v4_load(e + n), r2 = v4_load(e + 2 * n),
                      r3 = v4_load(e + 3 * n);
            const v4d u0 = __builtin_shuffle(r0, r1, (v4i){0, 4, 2, 6});
            const v4d u1 = __builtin_shuffle(r0, r1, (v4i){1, 5, 3, 7});
            const v4d u2 = __builtin_shuffle(r2, r3, (v4i){0, 4, 2, 6});
            const v4d u3 = __builtin_shuffle(r2, r3, (v4i){1, 5, 3, 7});
            double *o = b->etaT + m * n_t + t;
            v4_store(o, __builtin_shuffle(u0, u2, (v4i){0, 1, 4, 5}));
            v4_store(o + n_t, __builtin_shuffle(u1, u3, (v4i){0, 1, 4, 5}));
            v4_store(o + 2 * n_t, __builtin_shuffle(u0, u2, (v4i){2, 3, 6, 7}));
            v4_store(o + 3 * n_t, __builtin_shuffle(u1, u3, (v4i){2, 3, 6, 7}));
        }
    for (int64_t t = 0; t < n_t; t++)
        for (int64_t m = t < t4 ? n4 : 0; m < n; m++) b->etaT[m * n_t + t] = eta[t * n + m];
    for (int64_t m = 0; m < n; m++) {
        for (int64_t j = 0; j <= n_j; j++)
            b->etacT[m * ncp + j] = b->etaT[m * n_t + grid_row(j, n_j, n_t, stride)];
        for (int64_t j = n_j + 1; j < ncp; j++) b->etacT[m * ncp + j] = 0.0;
    }
    double *env = b->env, *dmax = b->devmax, *smax = b->sprmax;
    for (int64_t m = 0; m < n; m++) env[m] = dmax[m] = smax[m] = 0.0;
    for (int64_t j = 0; j < n_j; j++) {
        /* curv (accumulated in devr[j]): the largest |second difference| dd[r] =
         * (eta[r+2]-eta[r+1]) - (eta[r+1]-eta[r]) of each mode for r in [j stride, (j+1)
         * stride) (the last interval: r up to n_t - 3), i.e. over the interval's differences
         * and one beyond its end (as numpy does); the loop over the modes is the inner one
         * (contiguous, vectorised) */
        double *restrict curv = b->devr + j * n;
        const int64_t r0 = j * stride, r1 = j + 1 < n_j ? r0 + stride : n_t - 2;
        for (int64_t m = 0; m < n; m++) curv[m] = 0.0;
        for (int64_t r = r0; r < r1; r++) {
            const double *restrict e0 = eta + r * n, *restrict e1 = e0 + n,
                         *restrict e2 = e1 + n;
            for (int64_t m = 0; m < n; m++) {
                const double dd = fabs((e2[m] - e1[m]) - (e1[m] - e0[m]));
                curv[m] = dd > curv[m] ? dd : curv[m];
            }
        }
        const double len = (double)(grid_row(j + 1, n_j, n_t, stride) - r0);
        const double fdev = 0.125 * len * len, fspr = 0.5 * len * (len - 1.0);
        const double *c0 = eta + r0 * n, *c1 = eta + grid_row(j + 1, n_j, n_t, stride) * n;
        double *spr = b->sprr + j * n;
        for (int64_t m = 0; m < n; m++) {
            const double dev = fdev * curv[m];   /* max |deviation from the chord| */
            spr[m] = fspr * curv[m];             /* L x max |difference - chord slope| */
            curv[m] = dev;
            const double a0 = fabs(c0[m]), a1 = fabs(c1[m]);
            const double top = (a0 > a1 ? a0 : a1) + dev;
            env[m] = top > env[m] ? top : env[m];
        }
    }
    /* the margins, and the largest of each over the intervals */
    for (int64_t j = 0; j < n_j; j++) {
        double *dev = b->devr + j * n, *spr = b->sprr + j * n;
        for (int64_t m = 0; m < n; m++) {
            const double margin = CNT_MARGIN * env[m];
            dev[m] += margin;
            spr[m] += margin;
            dmax[m] = dev[m] > dmax[m] ? dev[m] : dmax[m];
            smax[m] = spr[m] > smax[m] ? spr[m] : smax[m];
        }
    }
}

/* The bounds of block eta (n_t >= 3, n) with coarse rows every stride, into work (work_len
 * doubles, >= ad_count_work_size) and its envelope (n,) into envelope. 0, or < 0 on bad
 * arguments. */
AD_EXPORT AD_CLONES int64_t ad_count_bounds(int64_t n_t, int64_t n, const double *eta, int64_t stride,
                                  double *work, int64_t work_len, double *envelope) {
    int64_t need = ad_count_work_size(n_t, n, stride);
    if (need < 0 || n_t < 3) return CNT_EARG;
    if (work_len < need) return CNT_EWORK;
    bounds_t b;
    layout(&b, work, n_t, n, stride);
    bounds_fill(&b, eta);
    memcpy(envelope, b.env, (size_t)n * sizeof(double));
    return 0;
}

/* ---------------------------------------------------------------- the damage law ------- */

typedef struct {
    double m, sref, endu, pmin;
    int strict;   /* endurance <= sigma_ref: f(p) > 0 iff p > sigma_ref, else iff p >= endu */
    int ipow;     /* m an integer in 1..64: exponentiation by squaring as rainflow.power */
} law_t;

/* f(p) = rainflow.peak_damage: max(p - sigma_ref, 0)^m, 0 below the endurance limit; the
 * power as rainflow.power computes it (the same multiplications for an integer m) */
ALWAYS_INLINE double law_f(const law_t *law, double p) {
    double sb;
    if (law->strict)
        sb = p - law->sref > 0.0 ? p - law->sref : 0.0;
    else
        sb = p >= law->endu ? p - law->sref : 0.0;
    if (sb == 0.0 && law->m > 0.0) return 0.0;
    if (!law->ipow) return pow(sb, law->m);
    int e = (int)law->m;
    double base = sb;
    while (!(e & 1)) {
        base = base * base;
        e >>= 1;
    }
    double result = base;
    e >>= 1;
    while (e) {
        base = base * base;
        if (e & 1) result = result * base;
        e >>= 1;
    }
    return result;
}

/* can a value <= v add damage? (the live test: v > p_min, or >= for an endurance limit) */
ALWAYS_INLINE int law_reach(const law_t *law, double v) {
    return law->strict ? v > law->pmin : v >= law->pmin;
}

/* ---------------------------------------------------------------- stresses ------------- */

/* sigma of one row: the left-to-right sum over the modes (the file's definition) */
ALWAYS_INLINE double row_sigma(const double *s, const double *eta_row, int64_t n) {
    double acc = 0.0;
    for (int64_t m = 0; m < n; m++) acc += eta_row[m] * s[m];
    return acc;
}

/* The reversal walk of modal_count.count_reversals over cnt stresses buf of rows t0 ..
 * t0 + cnt - 1: a change of direction (a plateau keeping the one before it) adds a turn;
 * prev is the stress of the row before (none before row 0), dir the direction carried. */
ALWAYS_INLINE void reversal_walk(const double *buf, int64_t cnt, int64_t t0, double *prev,
                                 uint8_t *dir, int64_t *turns) {
    for (int64_t q = 0; q < cnt; q++) {
        if (t0 + q > 0 && buf[q] != *prev) {
            const uint8_t up = buf[q] > *prev;
            *turns += up != *dir;
            *dir = up;
        }
        *prev = buf[q];
    }
}

/* NV vectors of four rows' sigma (rows t0 + q .. t0 + q + 4 NV - 1) held in registers over the
 * mode loop: 4 NV independent sums (each the left-to-right sum of row_sigma, element by
 * element: nothing is reordered within a sum), so that the additions' latency is hidden
 * (one or two accumulators would wait ~4 cycles per mode). */
#define ROWS_BLOCK(NV)                                                            \
    do {                                                                          \
        v4d acc_[NV];                                                             \
        for (int v_ = 0; v_ < (NV); v_++) acc_[v_] = (v4d){0.0, 0.0, 0.0, 0.0};   \
        for (int64_t m = 0; m < n; m++) {                                         \
            const double *e_ = etaT + m * ld + t0 + q;                            \
            const v4d sm_ = {s[m], s[m], s[m], s[m]};                             \
            for (int v_ = 0; v_ < (NV); v_++)                                     \
                acc_[v_] = acc_[v_] + v4_load(e_ + 4 * v_) * sm_;                 \
        }                                                                         \
        for (int v_ = 0; v_ < (NV); v_++) v4_store(out + q + 4 * v_, acc_[v_]);   \
        q += 4 * (NV);                                                            \
    } while (0)

/* sigma at rows t0 .. t0 + cnt - 1 from the transposed eta (rows of one mode contiguous,
 * leading dimension ld): each out[q] is the same left-to-right sum as row_sigma, element by
 * element. The rows go 32 at a time, then the remaining groups of four in one pass
 * (ROWS_BLOCK), the rest one by one. */
ALWAYS_INLINE void rows_sigma(const double *s, const double *etaT, int64_t ld, int64_t n,
                              int64_t t0, int64_t cnt, double *out) {
    int64_t q = 0;
    while (q + 32 <= cnt) ROWS_BLOCK(8);
    switch ((cnt - q) / 4) {
        case 7: ROWS_BLOCK(7); break;
        case 6: ROWS_BLOCK(6); break;
        case 5: ROWS_BLOCK(5); break;
        case 4: ROWS_BLOCK(4); break;
        case 3: ROWS_BLOCK(3); break;
        case 2: ROWS_BLOCK(2); break;
        case 1: ROWS_BLOCK(1); break;
        default: break;
    }
    for (; q < cnt; q++) {
        double acc = 0.0;
        for (int64_t m = 0; m < n; m++) acc += etaT[m * ld + t0 + q] * s[m];
        out[q] = acc;
    }
}

/* a bound's dot |S| . v (any order: bounds carry margins far above its round-off) */
ALWAYS_INLINE double bound_dot(const double *a, const double *v, int64_t n) {
    double s0 = 0.0, s1 = 0.0, s2 = 0.0, s3 = 0.0;
    int64_t m = 0;
    for (; m + 4 <= n; m += 4) {
        s0 += a[m] * v[m];
        s1 += a[m + 1] * v[m + 1];
        s2 += a[m + 2] * v[m + 2];
        s3 += a[m + 3] * v[m + 3];
    }
    for (; m < n; m++) s0 += a[m] * v[m];
    return (s0 + s1) + (s2 + s3);
}

/* The direction into the last row when its difference sigma_last - sigma_prev is exactly 0:
 * the last non-zero difference before it (scanning back), the carried one if none (a plateau
 * keeps the direction before it; modal_count._directions). */
ALWAYS_INLINE uint8_t back_scan(const double *s, const double *eta, int64_t n_t, int64_t n,
                                uint8_t rising, double sigma_prev) {
    int zero = 1;
    for (int64_t m = 0; m < n; m++) zero &= s[m] == 0.0;
    if (zero) return rising;  /* sigma == 0 throughout */
    double later = sigma_prev;
    for (int64_t t = n_t - 3; t >= 0; t--) {
        double v = row_sigma(s, eta + t * n, n);
        if (later != v) return later > v;
        later = v;
    }
    return rising;
}

/* ---------------------------------------------------------------- one signal ----------- */

enum { DIR_DOWN = 0, DIR_UP = 1, DIR_UNKNOWN = 2 };

/* The damage one signal (operator row s, |s| = a) adds in the block (n_t >= 3), its envelope
 * reach env_i = |S| . envelope already found >= p_min; r0: the direction into row 0; r_end:
 * the exact direction into the last row (computed by the caller from the same sigma values).
 *
 * The block is walked interval by interval with the carried direction `dir` (the last
 * non-zero difference's sign). A peak is a row t <= n_t - 2 entered rising (dir UP after
 * the differences up to t) and left falling (sigma_{t+1} < sigma_t); a plateau keeps dir,
 * so a plateau peak counts once, at its last row (the kernel's semantics). Per interval j
 * (rows c_j .. c_{j+1}; it decides the peaks at rows c_j .. c_{j+1} - 1):
 *   - not live (max of its two coarse values + |S| . devr_j below p_min): every sigma in it,
 *     hence every peak it decides, is below p_min and adds 0. dir becomes UNKNOWN. An
 *     unknown dir only ever matters for values below p_min: it lasts until the first
 *     non-zero difference after such an interval, i.e. over a plateau at the value
 *     sigma_{c_{j+1}} <= that interval's bound < p_min, and every peak it could decide (or
 *     the end half-term, which uses r_end anyway) has that value: f = 0.
 *   - live and proven rising (rise > spread: every difference > 0): no peak; dir UP.
 *   - live and proven falling: a peak at c_j iff dir is UP (its value is the coarse value,
 *     the same number the dense evaluation has there); dir DOWN.
 *   - otherwise: every row of it evaluated, its peaks found as the dense kernel does.
 * The proofs: differences stay within spread / L of the chord's slope and sigma within
 * |S| . devr of the chord (modal_count docstring), with margins of MARGIN |S| . env per
 * bound and another (L - 1) MARGIN env_i in the monotonicity test, so that even at a large
 * stride the smallest proven difference (> margin / L) is far above the round-off of two
 * sigma values (~1e-15 env_i). */
ALWAYS_INLINE double count_signal(const bounds_t *b, const double *s, const double *a,
                                  double env_i, const law_t *law, uint8_t r0, uint8_t r_end) {
    const int64_t n_t = b->n_t, n = b->n, stride = b->stride, n_j = b->n_j;
    double *coarse = b->coarse, *fine = b->fine;
    rows_sigma(s, b->etacT, b->ncpp, n, 0, b->ncpp, coarse);  /* (the padding: zeros) */
    const double sigma_last = coarse[n_j];
    /* the cheap bounds first: |S| . devmax >= |S| . devr_j and |S| . sprmax >= |S| . sprr_j
     * for every j (one dot each per signal); the interval's own only where those fail (at
     * the default case the cheap ones decide ~99 % of the intervals) */
    const double dq = bound_dot(a, b->devmax, n), sq = bound_dot(a, b->sprmax, n);
    const double extra = CNT_MARGIN * env_i;
    double add = 0.0;
    int dir = r0 ? DIR_UP : DIR_DOWN;
    int64_t prev = -1;  /* the last live interval walked */
    for (int64_t j0 = 0; j0 < n_j; j0 += 64) {
        /* the live intervals of this chunk of 64 by the cheap bound, as bits (no branch per
         * interval: most are not live, and they come in runs around the peaks) */
        const int64_t j1 = n_j - j0 < 64 ? n_j : j0 + 64;
        uint64_t bits = 0;
        for (int64_t j = j0; j < j1; j++) {
            const double hi = coarse[j] > coarse[j + 1] ? coarse[j] : coarse[j + 1];
            bits |= (uint64_t)law_reach(law, hi + dq) << (j - j0);
        }
        while (bits) {
            const int64_t j = j0 + __builtin_ctzll(bits);
            bits &= bits - 1;
            if (j != prev + 1) dir = DIR_UNKNOWN;  /* a not live interval before (above) */
            prev = j;
            const double lo_v = coarse[j], hi_v = coarse[j + 1];
            const double hi = lo_v > hi_v ? lo_v : hi_v;
            const int64_t cj = j * stride, cn = grid_row(j + 1, n_j, n_t, stride), len = cn - cj;
            const double rise = hi_v - lo_v, more = (double)(len - 1) * extra;
            const double mag = rise < 0.0 ? -rise : rise;
            if (!(mag > sq + more)) {  /* not proven by the cheap bounds: the interval's own */
                if (!law_reach(law, hi + bound_dot(a, b->devr + j * n, n))) {
                    dir = DIR_UNKNOWN;  /* not live after all */
                    continue;
                }
                if (!(mag > bound_dot(a, b->sprr + j * n, n) + more)) {
                    /* not proven monotone: every row, fine[q] = sigma_{c_j + q}, q = 0 ..
                     * len (rows_sigma in blocks of 16 where the block's rows exist: a few
                     * rows beyond the interval are computed and not used) */
                    int64_t cnt = len - 1, full = (cnt + 15) / 16 * 16;
                    if (cj + 1 + full <= n_t) cnt = full;
                    fine[0] = lo_v;
                    rows_sigma(s, b->etaT, n_t, n, cj + 1, cnt, fine + 1);
                    fine[len] = hi_v;
                    for (int64_t q = 1; q <= len; q++) {
                        const double d = fine[q] - fine[q - 1];
                        if (d < 0.0) {
                            if (dir == DIR_UP) add += law_f(law, fine[q - 1]);  /* a peak */
                            dir = DIR_DOWN;
                        } else if (d > 0.0) {
                            dir = DIR_UP;
                        }
                    }
                    continue;
                }
            }
            if (rise > 0.0) {  /* proven rising: no peak */
                dir = DIR_UP;
            } else {  /* proven falling: the peak at c_j, if entered rising */
                if (dir == DIR_UP) add += law_f(law, lo_v);
                dir = DIR_DOWN;
            }
        }
    }
    add += 0.5 * ((r_end ? law_f(law, sigma_last) : 0.0) - (r0 ? law_f(law, coarse[0]) : 0.0));
    return add > 0.0 ? add : 0.0;
}

/* The block of n_t == 2 rows (one difference, no bounds): the dense kernel. */
ALWAYS_INLINE double count_pair(double s0, double s1, const law_t *law, uint8_t r0,
                                uint8_t *r_end) {
    const double d = s1 - s0;
    *r_end = d > 0.0 ? 1 : d < 0.0 ? 0 : r0;
    double add = (r0 && d < 0.0) ? law_f(law, s0) : 0.0;
    add += 0.5 * ((*r_end ? law_f(law, s1) : 0.0) - (r0 ? law_f(law, s0) : 0.0));
    return add > 0.0 ? add : 0.0;
}

/* ---------------------------------------------------------------- the block ------------ */

/* The damage law of the arguments (law_t). */
ALWAYS_INLINE law_t make_law(double exponent, double sigma_ref, double endurance) {
    law_t law = {exponent, sigma_ref, endurance, sigma_ref > endurance ? sigma_ref : endurance,
                 endurance <= sigma_ref, exponent == (double)(int)exponent && exponent >= 1.0
                                             && exponent <= 64.0};
    return law;
}

/* The checks shared by ad_count_block and ad_count_piece: 0, or a negative error code. */
ALWAYS_INLINE int64_t check_block(int64_t n_t, int64_t n, int64_t n_sig, int64_t stride,
                                  int64_t work_len, int64_t k, const int64_t *subset) {
    int64_t need = ad_count_work_size(n_t, n, stride);
    if (need < 0 || n_sig < 0 || (subset && (k < 0 || k > (INT64_C(1) << 40)))) return CNT_EARG;
    if (work_len < need) return CNT_EWORK;
    if (subset)
        for (int64_t q = 0; q < k; q++)
            if (subset[q] < 0 || subset[q] >= n_sig) return CNT_EINDEX;
    return 0;
}

/* The count of one block (the arguments of ad_count_block, checked by check_block), without
 * the top signal's reversals: added, rise_out, the envelope, and for n_t >= 3 the bounds in
 * *b (laid out on work). Returns the number of signals that passed the envelope screen (all
 * counted ones for n_t == 2). */
ALWAYS_INLINE int64_t count_signals(
    int64_t n_t, int64_t n, const double *eta, int64_t n_sig, const double *joint,
    const float *screen, double s_max, const uint8_t *rising, int64_t k, const int64_t *subset,
    const law_t *law, int64_t stride, double *work, int64_t have_bounds, double *added,
    uint8_t *rise_out, double *envelope, bounds_t *b) {
    const int64_t count = subset ? k : n_sig;
    /* the outputs of the signals not counted: 0 added, the direction kept (the counted
     * ones' directions are all written below, their damage where they pass the screen) */
    memset(added, 0, (size_t)n_sig * sizeof(double));
    if (subset) memcpy(rise_out, rising, (size_t)n_sig);
    const int64_t n2 = 2 * n;
    if (n_t == 2) {
        for (int64_t q = 0; q < count; q++) {
            const int64_t i = subset ? subset[q] : q;
            const double *s = joint + i * n2;
            added[i] = count_pair(row_sigma(s, eta, n), row_sigma(s, eta + n, n), law,
                                  rising[i], &rise_out[i]);
        }
        if (envelope)
            for (int64_t m = 0; m < n; m++) {
                const double a0 = fabs(eta[m]), a1 = fabs(eta[n + m]);
                envelope[m] = a0 > a1 ? a0 : a1;  /* max_t |eta_m| of the two rows */
            }
        return count;
    }
    layout(b, work, n_t, n, stride);
    if (!have_bounds) bounds_fill(b, eta);
    if (envelope) memcpy(envelope, b->env, (size_t)n * sizeof(double));
    const double *e_last = eta + (n_t - 1) * n, *e_prev = eta + (n_t - 2) * n;
    double *dlt = b->dlt;
    double e_max = 0.0;
    for (int64_t m = 0; m < n; m++) {
        dlt[m] = e_last[m] - e_prev[m];
        e_max = b->env[m] > e_max ? b->env[m] : e_max;
    }
    /* The float32 screen (half the memory of the operator's doubles: it reads every signal,
     * ~1760 x 2n numbers per block). Its bounds: with |S| and env rounded up and a
     * float32 sum of n positive products, ev_true <= ev32 (1 + (n + 2) 2^-23) + (n + 1)
     * 2^-148 (the last term: underflowed products); the last difference in float32 is
     * within (n + 3) 2^-23 (2 ev_true) + (n + 1) 2^-148 of S . (eta_last - eta_prev), and
     * its sign is taken only beyond twice that (else the double sums decide). Used when no
     * float32 product or sum can overflow: n s_max (2 e_max) < 1e37 (else doubles). */
    const int use32 = screen && !subset && n <= 4096 && s_max >= 0.0
                      && (double)n * s_max * 2.0 * e_max < 1e37;
    float dlt32[use32 ? n : 1], env32[use32 ? n : 1];
    const double ev_rel = 1.0 + (double)(n + 2) * 0x1p-23, ev_abs = (double)(n + 1) * 0x1p-148;
    const double dl_rel = 4.0 * (double)(n + 3) * 0x1p-23;
    if (use32)
        for (int64_t m = 0; m < n; m++) {
            dlt32[m] = (float)dlt[m];
            float e = (float)b->env[m];
            env32[m] = (double)e < b->env[m] ? nextafterf(e, INFINITY) : e;
        }
    double dl[CNT_CHUNK], ev[CNT_CHUNK];
    int64_t passed = 0;
    for (int64_t q0 = 0; q0 < count; q0 += CNT_CHUNK) {
        const int64_t cnt = count - q0 < CNT_CHUNK ? count - q0 : CNT_CHUNK;
        /* the screen: the last difference S . (eta_last - eta_prev) (its sign, where it is
         * clear, is the direction carried out) and the envelope reach |S| . envelope of
         * every signal of the chunk (any summation order: both are tested with margins) */
        if (use32) {  /* float32, vectorised over the signals, 8 at a time */
            int64_t q = 0;
            /* 32 signals at a time: eight independent sums (each signal's own sums stay in
             * the mode order, the same floats as 8 at a time), hiding the additions'
             * latency */
            for (; q + 32 <= cnt; q += 32) {
                v8f l[4] = {{0.0f}, {0.0f}, {0.0f}, {0.0f}}, v[4] = {{0.0f}, {0.0f}, {0.0f}, {0.0f}};
                for (int64_t m = 0; m < n; m++) {
                    const float *st = screen + m * n_sig + q0 + q;
                    const float *at = screen + (n + m) * n_sig + q0 + q;
                    const float dm = dlt32[m], en = env32[m];
                    const v8f dv = {dm, dm, dm, dm, dm, dm, dm, dm};
                    const v8f evv = {en, en, en, en, en, en, en, en};
                    for (int g = 0; g < 4; g++) {
                        l[g] = l[g] + dv * v8_load(st + 8 * g);
                        v[g] = v[g] + evv * v8_load(at + 8 * g);
                    }
                }
                for (int g = 0; g < 4; g++)
                    for (int r = 0; r < 8; r++) {
                        dl[q + 8 * g + r] = (double)l[g][r];
                        ev[q + 8 * g + r] = (double)v[g][r] * ev_rel + ev_abs;
                    }
            }
            for (; q + 8 <= cnt; q += 8) {
                v8f l0 = {0.0f}, v0 = {0.0f};
                for (int64_t m = 0; m < n; m++) {
                    const float *st = screen + m * n_sig + q0 + q;
                    const float *at = screen + (n + m) * n_sig + q0 + q;
                    const float dm = dlt32[m], en = env32[m];
                    l0 = l0 + (v8f){dm, dm, dm, dm, dm, dm, dm, dm} * v8_load(st);
                    v0 = v0 + (v8f){en, en, en, en, en, en, en, en} * v8_load(at);
                }
                for (int r = 0; r < 8; r++) {
                    dl[q + r] = (double)l0[r];
                    ev[q + r] = (double)v0[r] * ev_rel + ev_abs;
                }
            }
            for (; q < cnt; q++) {
                float l = 0.0f, v = 0.0f;
                for (int64_t m = 0; m < n; m++) {
                    l += dlt32[m] * screen[m * n_sig + q0 + q];
                    v += env32[m] * screen[(n + m) * n_sig + q0 + q];
                }
                dl[q] = (double)l;
                ev[q] = (double)v * ev_rel + ev_abs;
            }
        } else {
            for (int64_t q = 0; q < cnt; q++) {
                const double *s = joint + (subset ? subset[q0 + q] : q0 + q) * n2;
                dl[q] = bound_dot(s, dlt, n);
                ev[q] = bound_dot(s + n, b->env, n);
            }
        }
        /* The direction into the last row: the sign of sigma_last - sigma_prev (this file's
         * sums), else (exactly 0) the last non-zero difference before. Each computed
         * sigma_t is within n u |S| . |eta_t| <= n u env_i of S . eta_t (u the unit
         * round-off; env bounds every |eta_m(t)|), and dl within ~2 (n + 1) u env_i of
         * S . (eta_last - eta_prev) (the float32 screen: the bounds above): where |dl| >
         * tol the two differences have dl's sign; else (rare) both sums are computed. The
         * signals whose sign is unclear and those that pass the envelope screen (below
         * p_min a signal adds exactly 0) are listed without a branch, then handled. */
        int64_t unclear[CNT_CHUNK], pass[CNT_CHUNK], n_unclear = 0, n_pass = 0;
        for (int64_t q = 0; q < cnt; q++) {
            const int64_t i = subset ? subset[q0 + q] : q0 + q;
            const double tol = use32 ? dl_rel * ev[q] + 2.0 * ev_abs : CNT_MARGIN * ev[q];
            const int rises = dl[q] > tol, falls = dl[q] < -tol;
            rise_out[i] = (uint8_t)rises;
            unclear[n_unclear] = q;
            n_unclear += !(rises | falls);
            pass[n_pass] = q;
            n_pass += law_reach(law, ev[q] * (1.0 + CNT_MARGIN));
        }
        for (int64_t u = 0; u < n_unclear; u++) {
            const int64_t i = subset ? subset[q0 + unclear[u]] : q0 + unclear[u];
            const double *s = joint + i * n2;
            const double sl = row_sigma(s, e_last, n), sp = row_sigma(s, e_prev, n);
            rise_out[i] = sl > sp ? 1 : sl < sp ? 0 : back_scan(s, eta, n_t, n, rising[i], sp);
        }
        for (int64_t u = 0; u < n_pass; u++) {
            const int64_t q = pass[u], i = subset ? subset[q0 + q] : q0 + q;
            const double *s = joint + i * n2;
            added[i] = count_signal(b, s, s + n, ev[q], law, rising[i], rise_out[i]);
        }
        passed += n_pass;
    }
    return passed;
}

/* The reversals of the signal with operator row s over the block and its direction into the
 * last row, from the carried direction `rising` (modal_count.count_reversals on this file's
 * sigma): from the bounds' transposed eta (b, n_t >= 3) or, for n_t == 2, from the rows. */
ALWAYS_INLINE void top_reversals(const bounds_t *b, const double *eta, int64_t n_t, int64_t n,
                                 const double *s, uint8_t rising, int64_t *turns_out,
                                 uint8_t *dir_out) {
    double buf[16], prev = 0.0;
    int64_t turns = 0;
    uint8_t dir = rising ? 1 : 0;
    if (n_t < 3) {
        for (int64_t t = 0; t < n_t; t++) buf[t] = row_sigma(s, eta + t * n, n);
        reversal_walk(buf, n_t, 0, &prev, &dir, &turns);
    } else {
        for (int64_t t0 = 0; t0 < n_t; t0 += 16) {
            const int64_t cnt = n_t - t0 < 16 ? n_t - t0 : 16;
            rows_sigma(s, b->etaT, n_t, n, t0, cnt, buf);
            reversal_walk(buf, cnt, t0, &prev, &dir, &turns);
        }
    }
    *turns_out = turns;
    *dir_out = dir;
}

/* modal_count.count_block in C.
 *
 * eta (n_t, n) the block's modal amplitudes (row 0: the previous block's last); joint
 * (n_sig, 2n) [S | |S|]; screen (2n, n_sig) float32: S rounded to nearest and |S| rounded
 * up (>= |S|), transposed, with s_max >= max |S| (modal_count.NativeCounter), or NULL (the
 * screen of all signals then runs per signal on the doubles: slower, the same results);
 * rising (n_sig,) the directions into row 0; subset (k,) the signals to count or NULL
 * (all; k ignored); the law; stride >= 1; work (work_len doubles): the bounds of this eta
 * and stride from ad_count_bounds when have_bounds, else filled here (n_t >= 3).
 * Writes added (n_sig,) and rise_out (n_sig,): the counted signals' damage and direction,
 * 0 and rising[i] for the others; envelope (n, or NULL): the block's modal envelope (the
 * bounds' env; max_t |eta_m| for n_t = 2); with 0 <= top < n_sig and top_out (2 int64)
 * non-NULL: the reversals of signal top (as ad_count_reversals, from rising[top]) and its
 * direction into the last row. Returns the number of signals that passed the envelope
 * screen (>= 0), or a negative error code. */
AD_EXPORT AD_CLONES int64_t ad_count_block(
    int64_t n_t, int64_t n, const double *eta, int64_t n_sig, const double *joint,
    const float *screen, double s_max, const uint8_t *rising, int64_t k, const int64_t *subset,
    double exponent, double sigma_ref, double endurance, int64_t stride, double *work,
    int64_t work_len, int64_t have_bounds, double *added, uint8_t *rise_out,
    double *envelope, int64_t top, int64_t *top_out) {
    const int64_t bad = check_block(n_t, n, n_sig, stride, work_len, k, subset);
    if (bad < 0) return bad;
    const law_t law = make_law(exponent, sigma_ref, endurance);
    bounds_t b;
    const int64_t passed = count_signals(n_t, n, eta, n_sig, joint, screen, s_max, rising, k,
                                         subset, &law, stride, work, have_bounds, added,
                                         rise_out, envelope, &b);
    if (n_t == 2) {
        if (top >= 0 && top < n_sig && top_out) {
            const double *s = joint + top * 2 * n;
            const double d = row_sigma(s, eta + n, n) - row_sigma(s, eta, n);
            const uint8_t r = rising[top], up = d > 0.0 ? 1 : d < 0.0 ? 0 : r;
            top_out[0] = up != r;
            top_out[1] = up;
        }
        return passed;
    }
    if (top >= 0 && top < n_sig && top_out) {
        uint8_t dir;
        top_reversals(&b, eta, n_t, n, joint + top * 2 * n, rising[top], &top_out[0], &dir);
        top_out[1] = dir;
    }
    return passed;
}

/* ------------------------------------------------------- one piece of the Simulator ----- */

/* What ad_count_piece needs that does not change from one piece to the next (set once per
 * operator by modal_count.NativeCounter, which mirrors it as a ctypes Structure: keep the
 * two in step; a struct by pointer instead of ~20 arguments, which ctypes converts at
 * ~0.15 us each). The work buffer is the counter's, (re)set by it when a longer block needs
 * more (work_len doubles). */
typedef struct {
    int64_t n, n_sig, stride;
    const double *joint;   /* (n_sig, 2n) [S | |S|] */
    const float *screen;   /* (2n, n_sig) or NULL (ad_count_block) */
    double s_max;
    double exponent, sigma_ref, endurance;  /* the law */
    double switch_factor;  /* 1 + TOP_SWITCH: another signal takes over beyond this ratio */
    double tie_factor;     /* 1 - TOP_TIE: the first signal within this of the most */
    double *work;
    int64_t work_len;
} ad_count_piece_params;

/* One piece of Simulator._count (its compiled path, every signal counted) in one call:
 * ad_count_block of the piece eta (io[0] = n_t >= 2 rows, n) from the directions rising,
 * then the lifetime damage sums total_out = total + added (elementwise, as numpy adds),
 * their largest value peak (NaN if any is NaN, as ndarray.max) and, when peak > 0, the
 * signal whose cycles are counted: the current one io[1] (-1: none yet) unless it is none
 * or peak > switch_factor total_out[top], then the first i with total_out[i] >= tie_factor
 * peak; and that signal's reversals over the piece (from rising[top], as
 * ad_count_reversals), whose direction into the last row replaces rise_out[top].
 *
 * out (bytes): added (n_sig doubles), total_out (n_sig doubles), envelope (n doubles),
 * rise_out (n_sig bytes). io (int64): in io[0] n_t, io[1] top; out io[2] the top (unchanged
 * when peak <= 0), io[3] its reversals (-1 when peak <= 0 or NaN: no cycles counted), io[4]
 * the number of signals past the envelope screen. Returns 0, or a negative error code
 * (bad sizes, a top out of range, a work buffer too small). */
AD_EXPORT AD_CLONES int64_t ad_count_piece(const ad_count_piece_params *prm, int64_t *io,
                                           const double *eta, const uint8_t *rising,
                                           const double *total, uint8_t *out) {
    const int64_t n_t = io[0], n = prm->n, n_sig = prm->n_sig;
    int64_t top = io[1];
    const int64_t bad = check_block(n_t, n, n_sig, prm->stride, prm->work_len, 0, NULL);
    if (bad < 0) return bad;
    if (n_sig < 1 || top < -1 || top >= n_sig) return CNT_EARG;
    double *added = (double *)out, *total_out = added + n_sig, *envelope = total_out + n_sig;
    uint8_t *rise_out = (uint8_t *)(envelope + n);
    const law_t law = make_law(prm->exponent, prm->sigma_ref, prm->endurance);
    bounds_t b = {0};  /* (laid out by the count for n_t >= 3; unused for n_t == 2) */
    io[4] = count_signals(n_t, n, eta, n_sig, prm->joint, prm->screen, prm->s_max, rising, 0,
                          NULL, &law, prm->stride, prm->work, 0, added, rise_out, envelope,
                          &b);
    /* total + added and its max (numpy's: NaN wins) */
    double peak = -INFINITY;
    int nan = 0;
    for (int64_t i = 0; i < n_sig; i++) {
        const double t = total[i] + added[i];
        total_out[i] = t;
        if (isnan(t))
            nan = 1;
        else if (t > peak)
            peak = t;
    }
    io[3] = -1;
    if (!nan && peak > 0.0) {
        if (top < 0 || peak > prm->switch_factor * total_out[top]) {
            const double thr = prm->tie_factor * peak;
            top = 0;  /* argmax of the booleans: the first True (peak itself passes) */
            for (int64_t i = 0; i < n_sig; i++)
                if (total_out[i] >= thr) {
                    top = i;
                    break;
                }
        }
        top_reversals(&b, eta, n_t, n, prm->joint + top * 2 * n, rising[top], &io[3],
                      &rise_out[top]);
    }
    io[2] = top;
    return 0;
}

/* modal_count.count_reversals of sigma = eta s (eta (n_t, n), s (n,)): the number of
 * direction changes over rows 0 .. n_t - 1 (a plateau counting once; the first difference
 * compared with the carried direction `rising`), and the direction into the last row in
 * *rise_out. sigma is the file's sum (the same bits ad_count_block decides on): from the
 * transposed eta of the bounds in work (work_len doubles, made by ad_count_bounds for this
 * eta and stride) when work is given, else from eta, eight rows at a time (independent sums,
 * each in the mode order). Returns -1 on bad sizes. */
AD_EXPORT AD_CLONES int64_t ad_count_reversals(int64_t n_t, int64_t n, const double *eta,
                                               const double *s, uint8_t rising,
                                               uint8_t *rise_out, const double *work,
                                               int64_t work_len, int64_t stride) {
    if (n_t < 1 || n < 1 || n > (1 << 20) || n_t > (INT64_C(1) << 40)) return -1;
    const double *etaT = NULL;
    if (work && n_t >= 3) {
        const int64_t need = ad_count_work_size(n_t, n, stride);
        if (need < 0 || work_len < need) return -1;
        etaT = work;  /* the layout's first array */
    }
    int64_t turns = 0;
    uint8_t dir = rising ? 1 : 0;
    double prev = 0.0, buf[16];
    for (int64_t t0 = 0; t0 < n_t; t0 += 16) {
        const int64_t cnt = n_t - t0 < 16 ? n_t - t0 : 16;
        if (etaT) {
            rows_sigma(s, etaT, n_t, n, t0, cnt, buf);
        } else {
            int64_t q = 0;
            for (; q + 8 <= cnt; q += 8) {
                double acc[8] = {0.0};
                for (int64_t m = 0; m < n; m++)
                    for (int r = 0; r < 8; r++) acc[r] += eta[(t0 + q + r) * n + m] * s[m];
                for (int r = 0; r < 8; r++) buf[q + r] = acc[r];
            }
            for (; q < cnt; q++) buf[q] = row_sigma(s, eta + (t0 + q) * n, n);
        }
        reversal_walk(buf, cnt, t0, &prev, &dir, &turns);
    }
    *rise_out = dir;
    return turns;
}
