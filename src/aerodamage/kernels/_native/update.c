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
 * independent of the array's length and alignment), ad_update_apply finishes.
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

/* -expo of every (e, p), contiguous (n_elem, n_ply), into neg_expo. dsum is
 * (n_elem, n_gp, n_ply) contiguous, n_gp >= 1; inv_gp = 1 / n_gp; k = rate_coefficient /
 * xi_sat and cycles are the caller's (finite, >= 0). Returns 1 if some mean D > 0
 * (np.any(D > 0): growth), else 0 (neg_expo is written either way; with 0 the caller keeps
 * xi unchanged). */
AD_EXPORT int64_t ad_update_expo(const double *dsum, int64_t n_elem, int64_t n_gp,
                                 int64_t n_ply, double inv_gp, double k, double cycles,
                                 double *neg_expo)
{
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

/* Finish the growth from em1 = expm1(-expo) (numpy, in place of ad_update_expo's output):
 * xi_new = min(xi + gap * (-em1), max(xi, xi_sat)), gap = max(xi_sat - xi, 0), for the
 * values of xi (contiguous (n_elem, n_ply), n_elem >= 1, n_ply >= 1).
 * Also, of xi_new:
 *   ext[p]   = #{e : xi_new[e, p] >= sat_thr} / n_elem       (failure.saturated_extent)
 *   stats[0] = max |xi_new - xi_ops| (NaN if any difference is NaN, like np.max)
 *   stats[1] = min xi_new, stats[2] = max xi_new (NaN if any is NaN, like ndarray.min/max)
 * Returns 1 if stats[0] > dxi (the operators are refreshed), else 0. */
AD_EXPORT int64_t ad_update_apply(const double *xi, const double *em1, const double *xi_ops,
                                  int64_t n_elem, int64_t n_ply, double xi_sat, double sat_thr,
                                  double dxi, double *xi_new, double *ext, double *stats)
{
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
    for (int64_t p = 0; p < n_ply; p++)
        ext[p] = ext[p] / (double)n_elem;
    stats[0] = nan_dev ? NAN : dev;
    stats[1] = nan_xi ? NAN : lo;
    stats[2] = nan_xi ? NAN : hi;
    return (!nan_dev && dev > dxi) ? 1 : 0;
}
