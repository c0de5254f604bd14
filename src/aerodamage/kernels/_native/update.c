/* The damage update's elementwise work around numpy's expm1 (Simulator._update, Eqs. 21-25
 * with the CDS factor; kernels/damage_update.py is the Python side and holds the numpy twin).
 *
 * The update of a damage state is, per element e and ply p (n_elem x n_ply values, 440 at
 * the default case):
 *
 *   D      = (dsum[e,0,p] + dsum[e,1,p] + ... ) * (1 / n_gp)    mean over the Gauss points
 *   expo   = ((c / xi_sat) * D) * cycles, 0 where D == 0         damage.grow's exponent
 *   frac   = -expm1(-expo)                                       (numpy: see below)
 *   gap    = max(xi_sat - xi, 0)
 *   xi'    = min(xi + gap * frac, max(xi, xi_sat))
 *
 * then the Simulator's questions about xi': has it moved from the operators' damage by more
 * than OPERATOR_DXI (max |xi' - xi_ops|), which fraction of each ply is saturated
 * (xi' >= fraction * xi_sat, failure.saturated_extent), and xi's extremes.
 *
 * expm1 is NOT computed here: numpy's float64 expm1 is its own SIMD implementation (it
 * differs from libm's in the last bit for ~1 % of arguments), and the results must be the
 * numpy reference's bit for bit. So the update is two calls with numpy's expm1 between them:
 * ad_update_expo writes -expo, numpy overwrites it in place with expm1(-expo) (elementwise,
 * independent of the array's length and alignment), ad_update_apply finishes. The caller
 * guarantees the shapes (>= 1 each) and that every array is C-contiguous float64 of them.
 *
 * Exactness: every value is one IEEE operation in the same order as the numpy code, so the
 * results are identical provided the compiler neither reassociates nor fuses: the build has
 * no -ffast-math, and fp-contract is switched off below (a fused multiply-add a*b + c rounds
 * once, numpy rounds twice). The mean adds the Gauss points in index order, as numpy's
 * add.reduce over a non-contiguous axis does (tested). NaN follows numpy: np.maximum /
 * np.minimum / np.max propagate it, comparisons with it are false.
 */
#pragma GCC optimize("fp-contract=off")

#include <math.h>
#include <stdint.h>

#include "native.h"

/* What does not change from one update to the next (set once per Simulator and shape by
 * kernels/damage_update.py, which mirrors it as a ctypes Structure: keep the two in step):
 * the shapes, the law's constants and the persistent work arrays. Passing it by pointer
 * keeps the calls at 2 and 5 pointer arguments: ctypes converts each double or int64
 * argument at ~0.15 us, more than the kernels' own work. */
typedef struct {
    int64_t n_elem, n_gp, n_ply; /* dsum (n_elem, n_gp, n_ply); xi (n_elem, n_ply); >= 1 */
    double inv_gp;               /* 1 / n_gp */
    double k;                    /* rate_coefficient / xi_sat (finite, >= 0) */
    double cycles;               /* blocks per update, time_scale (finite, >= 0) */
    double xi_sat;               /* the CDS */
    double sat_thr;              /* fraction * xi_sat: saturated at xi >= it */
    double dxi;                  /* the operators are refreshed beyond max |xi - xi_ops| */
    double *work;                /* (n_elem, n_ply): -expo, then numpy's expm1(-expo) */
    double *stats;               /* (4,): see ad_update_apply */
} ad_update_params;

/* -expo of every (e, p) into p->work. dsum is (n_elem, n_gp, n_ply) contiguous. Returns 1
 * if some mean D > 0 (np.any(D > 0): growth), else 0 (the work is written either way; with
 * 0 the caller keeps xi unchanged). */
AD_EXPORT int64_t ad_update_expo(const ad_update_params *prm, const double *dsum)
{
    const int64_t n_elem = prm->n_elem, n_gp = prm->n_gp, n_ply = prm->n_ply;
    const double inv_gp = prm->inv_gp, k = prm->k, cycles = prm->cycles;
    double *neg_expo = prm->work;
    int64_t grows = 0;
    for (int64_t e = 0; e < n_elem; e++) {
        const double *blk = dsum + e * n_gp * n_ply;
        for (int64_t p = 0; p < n_ply; p++) {
            /* add.reduce(axis=1): the first point, then the others in order */
            double s = blk[p];
            for (int64_t g = 1; g < n_gp; g++)
                s += blk[g * n_ply + p];
            double d = s * inv_gp;
            /* grow's where((D == 0) | (cycles == 0), 0, (k * D) * cycles) */
            double x = (d == 0.0 || cycles == 0.0) ? 0.0 : (k * d) * cycles;
            neg_expo[e * n_ply + p] = -x;
            if (d > 0.0)
                grows = 1;
        }
    }
    return grows;
}

/* Finish the growth from em1 = expm1(-expo) (numpy, in place in p->work):
 * xi_new = min(xi + gap * (-em1), max(xi, xi_sat)), gap = max(xi_sat - xi, 0), for every
 * value of xi (contiguous (n_elem, n_ply)). Also, of xi_new:
 *   ext[p]   = #{e : xi_new[e, p] >= sat_thr} / n_elem       (failure.saturated_extent)
 *   stats[0] = max |xi_new - xi_ops| (NaN if any difference is NaN, like np.max)
 *   stats[1] = min xi_new, stats[2] = max xi_new (NaN if any is NaN, like ndarray.min/max)
 *   stats[3] = max ext (the saturation test's; counts: never NaN)
 * Returns 1 if stats[0] > dxi (the operators are refreshed), else 0. */
AD_EXPORT int64_t ad_update_apply(const ad_update_params *prm, const double *xi,
                                  const double *xi_ops, double *xi_new, double *ext)
{
    const int64_t n_elem = prm->n_elem, n_ply = prm->n_ply;
    const double xi_sat = prm->xi_sat, sat_thr = prm->sat_thr;
    const double *em1 = prm->work;
    double *stats = prm->stats;
    double dev = 0.0, lo = INFINITY, hi = -INFINITY;
    int nan_dev = 0, nan_xi = 0;
    for (int64_t p = 0; p < n_ply; p++)
        ext[p] = 0.0;
    for (int64_t e = 0; e < n_elem; e++) {
        for (int64_t p = 0; p < n_ply; p++) {
            int64_t i = e * n_ply + p;
            double x = xi[i];
            double frac = -em1[i];
            double gap = xi_sat - x;
            if (gap < 0.0) /* np.maximum(gap, 0): NaN stays */
                gap = 0.0;
            double grown = gap * frac; /* two roundings, as numpy: no fused multiply-add */
            grown = x + grown;
            double cap = (x >= xi_sat || isnan(x)) ? x : xi_sat; /* np.maximum(x, xi_sat) */
            double v = (grown <= cap || isnan(grown)) ? grown : cap; /* np.minimum */
            xi_new[i] = v;
            double a = fabs(v - xi_ops[i]);
            if (isnan(a))
                nan_dev = 1;
            else if (a > dev)
                dev = a;
            if (isnan(v))
                nan_xi = 1;
            else {
                if (v < lo)
                    lo = v;
                if (v > hi)
                    hi = v;
            }
            if (v >= sat_thr) /* counts of 1.0: exact, as numpy's float sum of booleans */
                ext[p] += 1.0;
        }
    }
    double ext_max = 0.0;
    for (int64_t p = 0; p < n_ply; p++) {
        ext[p] = ext[p] / (double)n_elem;
        if (ext[p] > ext_max)
            ext_max = ext[p];
    }
    stats[0] = nan_dev ? NAN : dev;
    stats[1] = nan_xi ? NAN : lo;
    stats[2] = nan_xi ? NAN : hi;
    stats[3] = ext_max;
    return (!nan_dev && dev > prm->dxi) ? 1 : 0;
}
