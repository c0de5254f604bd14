"""Matrix-cracking damage growth (Strganac & Kim, Eqs. 21-25), rainflow counting, cycle jumps.

Growth law
==========
The paper (after Lo, Allen & Harris 1990) grows the internal state variable (ISV) of matrix
cracking cycle by cycle, driven by the transverse ply stress sigma_2::

    d alpha22 / dS = C_m sigma_bar                         (Eq. 24)
    G              = V_L sigma_bar d alpha22 / dS           (energy release rate)
    d alpha22 / dN = (d alpha22 / dS) k G^n                 (Eq. 23)
                   = C_m^(n+1) k V_L^n sigma_bar^(2n+1)     (Eq. 25)

Only tension opens a matrix crack, so sigma_bar is the tensile part of sigma_2 (see
"driving stress" below). This module adds the three things the paper leaves out:

* **The xi-alpha map**, taken linear: ``xi = alpha22 / alpha_ref``. Both variables measure
  the same thing for a fixed ply. Allen-Harris-Groves' ISV is
  alpha_ij = (1/V_L) * integral(u_i n_j dS). For a ply of thickness t_c with transverse cracks
  at spacing s it is (crack-face area per unit volume, ~ 1/s) x (mean crack-opening
  displacement ~ t_c). Talreja's damage vector is a volume average over the same crack
  surfaces, (1/V) sum integral(a_i n_j dS), with an "influence vector" a that scales with
  the crack opening, so it is likewise ~ crack density x t_c for a fixed ply thickness.
  Both are proportional to the crack density (1/s) with geometry-dependent constants, so
  their ratio alpha_ref is a constant of the ply. Any
  other monotone map would bring in a shape the paper gives no basis for. Because Eq. (25)
  is linear in the coefficient, alpha_ref only rescales it: only the product counts.
* **Saturation** at the characteristic damage state (CDS) ``xi_sat``. Transverse crack
  spacing in a cross-ply saturates. The common first-order (exponential) approach to the
  CDS is used::

      d xi / dN = c sigma_bar^m (1 - xi / xi_sat),   c = C_m^(n+1) k V_L^n / alpha_ref,
                                                     m = 2n + 1.

  The factor (1 - xi/xi_sat) says new cracks can only form in the uncracked ply length
  left between cracks, which shrinks linearly as the spacing nears the CDS. For
  xi << xi_sat it is Eq. (25) unchanged. A smooth factor was chosen over a hard cap
  because:

  (i) it has the closed-form block update below, exact for any number of cycles, so
  a cycle jump can never overshoot xi_sat;
  (ii) d xi/dN is continuous in xi, so the rate-difference error estimate of a
  cycle jump stays meaningful near saturation. A hard cap makes the rate jump to 0 there.

* **Parameter values** (defaults, see :class:`DamageLaw`).

Units (SI, stress in Pa)
------------------------
alpha22 is dimensionless (displacement x area / volume). d alpha/dS is per m^2, so C_m is
in 1/(Pa m^2). G is in J/m^2, k in m^(2+2n) J^(-n) per cycle, V_L in m^3. The product
C_m^(n+1) k V_L^n then has units Pa^-(2n+1) per cycle, and so does ``rate_coefficient``
(xi per cycle per Pa^m). The individual factors cannot be identified from the paper's
Eq. (25): only ``rate_coefficient`` (and ``n``) matter. The defaults therefore set
C_m = 1 Pa^-1 m^-2, V_L = 1 m^3, alpha_ref = 1 and put the whole coefficient into k. Use
:meth:`DamageLaw.from_rate` to set it by "xi per cycle at a reference stress".

Block update (exact)
--------------------
For a block (a stretch of stress history that is repeated) with rainflow damage sum
D = sum_c w_c sigma_bar_c^m, the block rate is dxi/dN = c D (1 - xi/xi_sat), with N
counting blocks. For D frozen over Delta N blocks the ODE integrates in closed form::

    xi(N + dN) = xi_sat - (xi_sat - xi) exp(-c D dN / xi_sat)

(:func:`grow`, using expm1 for accuracy). It stays in [xi, xi_sat] for every dN >= 0,
including dN = inf.

Rainflow counting (ASTM E1049-85, 5.4.4)
----------------------------------------
:func:`rainflow_cycles` is a literal implementation of the standard's three-point
procedure for one signal (the reference). :func:`rainflow_damage_sum` handles arrays of
signals in one go. Reversals are extracted with numpy over all signals at once (a plateau
counts once, at its first sample). All signals' reversals go into one flat array, with a NaN
sentinel after each signal.
Full cycles are then removed in vectorised sweeps with the equivalent four-point criterion:
an inner pair (b, c) of consecutive reversals a, b, c, d of one signal is a closed cycle if
|b-c| <= |a-b| and |b-c| <= |c-d|. Removing a closed cycle never destroys another
qualifying pair, so all disjoint qualifying pairs can go in the same sweep. Ties (runs of
overlapping qualifying pairs) are taken alternately. The array shrinks each sweep. What is
left (the residue, with unimodal ranges) is counted as half cycles. On a unimodal residue
this is exactly what the three-point ASTM procedure does, so the two give the same cycles.
The tests check this against :func:`rainflow_cycles` on random histories, including
heavily tied integer ones.

Driving stress of a cycle
-------------------------
``driving="peak"`` (default): sigma_bar_c = max(sigma_max,c - threshold, 0), the peak
tensile stress of the cycle. The energy release rate of an opening matrix crack is set by
the largest opening stress in the cycle: Eq. (23) is read with G at the cycle's maximum load
(G_max), which is how Lo, Allen & Harris' law is usually summarised. The original was not
available to check. Compression closes the cracks, so cycles that stay in compression add
nothing. ``driving="range"``: sigma_bar_c = max(max(sigma_max,0) - max(sigma_min,0) -
threshold, 0), the tensile part of the range. This is the choice for a Delta G-type law.
With peak driving every counted cycle adds sigma_max^m whatever its range, so a tiny
vibration on top of a large static tension counts as a full tension cycle. ``min_range``
filters such cycles: those with range <= min_range add nothing. Consecutive reversals
always differ, so the default 0 drops nothing. A constant stress has no cycles at all and
does not grow damage.

``periodic=True`` treats the history as one period of a repeating load (the case for a
block that a cycle jump repeats). Each signal is rotated to start and end at its highest
peak, so all cycles close (no residue half cycles).

Cycle jumps (after Cojocaru & Karlsson 2006)
--------------------------------------------
See :func:`jump_size`. The lead's loop computes a block (stresses at the current damage),
calls :func:`rate` and :func:`jump_size`, then :func:`grow` with ``cycles=jump``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "DEFAULT_N",
    "DEFAULT_REFERENCE_STRESS",
    "DEFAULT_REFERENCE_RATE",
    "DEFAULT_XI_SAT",
    "DamageLaw",
    "check_saturation",
    "rainflow_cycles",
    "rainflow_damage_sum",
    "block_damage_sum",
    "rate",
    "grow",
    "cycles_to_reach",
    "jump_size",
    "jump_error_estimate",
]

Driving = Literal["peak", "range"]

#: Default exponent n of G in Eq. (23), so m = 2n + 1 = 7 on the stress. Lo, Allen & Harris'
#: fitted value for AS4/3502 could not be found, so this is an assumption. Fatigue growth
#: of matrix (intra- and interlaminar) cracks in brittle carbon/epoxies goes as G^n with n
#: of about 3 or more. n = 3 sits at the moderate end, which keeps calibration well
#: conditioned: a 10 % higher stress gives a 2x faster rate.
DEFAULT_N: float = 3.0
#: Reference peak transverse stress of the default calibration: 25 MPa, about half the
#: transverse tensile strength of AS4/3502-class carbon/epoxy (~50 MPa).
DEFAULT_REFERENCE_STRESS: float = 25.0e6
#: Default initial growth rate at DEFAULT_REFERENCE_STRESS: 1e-6 xi per cycle, so the
#: undamaged ply reaches 63 % of the CDS after xi_sat/1e-6 = 4e5 cycles. That is a typical
#: order for CDS formation in cross-ply fatigue. It is a placeholder, to be calibrated
#: (DamageLaw.from_rate).
DEFAULT_REFERENCE_RATE: float = 1.0e-6
#: Default characteristic damage state: the largest xi in the paper's Table 1 (0.4), which
#: is below AS4/3502's xi_limit = 0.783 (materials.xi_limit).
DEFAULT_XI_SAT: float = 0.4
#: Largest accepted n: with m = 2n + 1 <= 21, sigma^m stays finite in float64 for stresses
#: up to ~1e14 Pa. Paris-type exponents for matrix cracking are well below this.
_N_MAX: float = 10.0

_DEFAULT_K: float = DEFAULT_REFERENCE_RATE / DEFAULT_REFERENCE_STRESS ** (2.0 * DEFAULT_N + 1.0)


def _check_real(
    name: str,
    value: object,
    *,
    low: float,
    low_open: bool,
    high: float = math.inf,
    high_open: bool = True,
    what: str,
) -> float:
    """Return ``value`` as float or raise ValueError naming ``name`` and its allowed range."""
    lo = "(" if low_open else "["
    hi = ")" if high_open or math.isinf(high) else "]"
    allowed = f"{lo}{low:g}, {high:g}{hi}"
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(
            f"{name} = {value!r} is not a real number; allowed range {allowed} ({what})"
        )
    v = float(value)
    ok = math.isfinite(v) and (v > low if low_open else v >= low)
    ok = ok and (v < high if high_open else v <= high)
    if not ok:
        raise ValueError(f"{name} = {value!r} is out of range: allowed {allowed} ({what})")
    return v


@dataclass(frozen=True)
class DamageLaw:
    """Parameters of the saturating matrix-cracking growth law (Eq. 25 + CDS).

    ``d xi/dN = rate_coefficient * sigma_bar^exponent * (1 - xi/xi_sat)`` per load cycle,
    with sigma_bar in Pa.

    Fields (SI):

    k : float, >= 0
        Coefficient of Eq. (23), m^(2+2n) J^-n per cycle. The default carries the whole
        calibrated coefficient (C_m = V_L = alpha_ref = 1): 1e-6 xi/cycle at a 25 MPa peak
        for n = 3. It belongs to DEFAULT_N only, so if you change n, change k as well
        (:meth:`from_rate`).
    n : float, (0, 10]
        Exponent of G in Eq. (23). Default 3 (assumed, see DEFAULT_N), so m = 7.
    C_m : float, > 0
        Eq. (24), 1/(Pa m^2). Default 1 (placeholder: only the product is identifiable).
    V_L : float, > 0
        Local homogenisation volume, m^3. Default 1 (placeholder).
    alpha_ref : float, > 0
        Linear xi-alpha map xi = alpha22/alpha_ref (see the module docstring). Default 1.
    xi_sat : float, > 0
        Characteristic damage state (saturation). Default 0.4, the largest xi of Table 1.
        It must also be below the lamina's xi_limit (0.783 for AS4/3502): check that with
        :func:`check_saturation`.
    sigma_ref : float, >= 0
        Threshold stress in Pa: cycles whose driving stress is at or below it add nothing,
        and above it sigma_bar is reduced by sigma_ref. Default 0.
    """

    k: float = _DEFAULT_K
    n: float = DEFAULT_N
    C_m: float = 1.0
    V_L: float = 1.0
    alpha_ref: float = 1.0
    xi_sat: float = DEFAULT_XI_SAT
    sigma_ref: float = 0.0

    def __post_init__(self) -> None:
        def setf(name: str, **kw: object) -> None:
            v = _check_real(f"DamageLaw.{name}", getattr(self, name), **kw)  # type: ignore[arg-type]
            object.__setattr__(self, name, v)

        setf("k", low=0.0, low_open=False, what="growth coefficient of Eq. 23")
        setf("n", low=0.0, low_open=True, high=_N_MAX, high_open=False,
             what="exponent of G in Eq. 23")
        setf("C_m", low=0.0, low_open=True, what="Eq. 24 coefficient, 1/(Pa m^2)")
        setf("V_L", low=0.0, low_open=True, what="local volume, m^3")
        setf("alpha_ref", low=0.0, low_open=True, what="xi = alpha22/alpha_ref")
        setf("xi_sat", low=0.0, low_open=True,
             what="saturation damage; must also be < the lamina's xi_limit")
        setf("sigma_ref", low=0.0, low_open=False, what="threshold stress, Pa")
        c = self.rate_coefficient
        if not (math.isfinite(c) and (c > 0.0 or self.k == 0.0)):
            raise ValueError(
                f"DamageLaw.k = {self.k!r}: rate_coefficient = C_m^(n+1) k V_L^n / alpha_ref"
                f" = {c!r} over- or underflows float64; choose parameters in a representable"
                " range"
            )

    @property
    def exponent(self) -> float:
        """Stress exponent m = 2n + 1 of Eq. (25)."""
        return 2.0 * self.n + 1.0

    @property
    def rate_coefficient(self) -> float:
        """c = C_m^(n+1) k V_L^n / alpha_ref: xi per cycle per Pa^m (at xi << xi_sat)."""
        return self.C_m ** (self.n + 1.0) * self.k * self.V_L**self.n / self.alpha_ref

    @classmethod
    def from_rate(
        cls,
        rate_at_sigma: float,
        sigma: float,
        n: float = DEFAULT_N,
        *,
        xi_sat: float = DEFAULT_XI_SAT,
        sigma_ref: float = 0.0,
        C_m: float = 1.0,
        V_L: float = 1.0,
        alpha_ref: float = 1.0,
    ) -> DamageLaw:
        """Law whose undamaged rate is ``rate_at_sigma`` xi per cycle for one full cycle of
        peak transverse stress ``sigma`` (Pa, > sigma_ref). That is,
        ``rate_coefficient * (sigma - sigma_ref)^(2n+1) = rate_at_sigma``. k is solved for
        and the other factors are kept as given."""
        r = _check_real("rate_at_sigma", rate_at_sigma, low=0.0, low_open=False,
                        what="xi per cycle at the reference stress")
        s = _check_real("sigma_ref", sigma_ref, low=0.0, low_open=False,
                        what="threshold stress, Pa")
        sig = _check_real("sigma", sigma, low=s, low_open=True,
                          what="reference peak stress in Pa, above sigma_ref")
        nn = _check_real("n", n, low=0.0, low_open=True, high=_N_MAX, high_open=False,
                         what="exponent of G in Eq. 23")
        cm = _check_real("C_m", C_m, low=0.0, low_open=True, what="Eq. 24 coefficient")
        vl = _check_real("V_L", V_L, low=0.0, low_open=True, what="local volume, m^3")
        ar = _check_real("alpha_ref", alpha_ref, low=0.0, low_open=True,
                         what="xi = alpha22/alpha_ref")
        m = 2.0 * nn + 1.0
        k = r * ar / (cm ** (nn + 1.0) * vl**nn * (sig - s) ** m)
        return cls(k=k, n=nn, C_m=cm, V_L=vl, alpha_ref=ar, xi_sat=xi_sat, sigma_ref=s)

    def scaled(self, factor: float) -> DamageLaw:
        """Copy with the rate coefficient multiplied by ``factor`` (>= 0), e.g. for calibration."""
        f = _check_real("factor", factor, low=0.0, low_open=False, what="rate multiplier")
        return replace(self, k=self.k * f)


def check_saturation(law: DamageLaw, xi_limit: float) -> None:
    """Raise ValueError unless ``0 < law.xi_sat < xi_limit``, where xi_limit is the lamina's
    physical damage limit (``aerodamage.materials.xi_limit(lamina)``, 0.783 for AS4/3502)."""
    if isinstance(xi_limit, (int, float, np.integer, np.floating)) and xi_limit == math.inf:
        lim = math.inf
    else:
        lim = _check_real("xi_limit", xi_limit, low=0.0, low_open=True,
                          what="lamina damage limit; math.inf if unbounded")
    if not law.xi_sat < lim:
        raise ValueError(
            f"DamageLaw.xi_sat = {law.xi_sat!r} is out of range: allowed (0, {lim:g}) "
            "(saturation damage must stay below the lamina's xi_limit)"
        )


# --------------------------------------------------------------------------------------
# Rainflow counting
# --------------------------------------------------------------------------------------


def _as_history(sigma: ArrayLike, name: str = "sigma") -> NDArray[np.float64]:
    x = np.asarray(sigma, dtype=np.float64)
    if x.ndim == 0:
        raise ValueError(f"{name} must have a time axis first: shape (n_t, ...), got a scalar")
    if not np.isfinite(x).all():
        raise ValueError(f"{name} contains non-finite values (NaN/inf)")
    return x


# Internal layout: all signals' reversals in ONE flat float array ``v``, signal after signal,
# with a NaN sentinel after each signal, plus ``sg`` (signal id of every entry, sentinels
# included). Ranges next to a sentinel are NaN and every comparison with NaN is False, so no
# vectorised test ever pairs points of two different signals. Compaction uses
# flatnonzero + take (several times faster than boolean indexing at ~50 % density).


def _compact(
    keep: NDArray[np.bool_], v: NDArray[np.float64], sg: NDArray[np.intp]
) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    kept = np.flatnonzero(keep)
    return v.take(kept), sg.take(kept)


def _flat_reversals(x2: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    """Reversals (peaks/valleys) of every column of ``x2`` (n_t >= 2, S), in the flat
    sentinel layout. First and last samples are kept; a plateau counts once (its first
    sample); monotone stretches and constant signals collapse."""
    n_t, n_sig = x2.shape
    d = np.diff(x2, axis=0)  # (n_t - 1, S)
    up = d > 0.0
    mask = np.empty((n_sig, n_t + 1), dtype=bool)  # signal-major + sentinel column
    mask[:, 0] = True
    mask[:, n_t - 1 :] = True
    inner = up[:-1] != up[1:]
    zero = d == 0.0
    has_zero = bool(zero.any())
    if has_zero:  # keep both ends of every plateau; cleaned up on the flat arrays below
        inner |= zero[:-1]
        inner |= zero[1:]
    mask[:, 1 : n_t - 1] = inner.T
    idx = np.flatnonzero(mask)
    sg = idx // (n_t + 1)
    if 8 * idx.size > mask.size:  # dense (noisy) histories: sequential gather from a copy
        ext = np.empty((n_sig, n_t + 1))
        ext[:, :n_t] = x2.T
        ext[:, n_t] = np.nan
        v = ext.ravel().take(idx)
    else:
        t = idx - sg * (n_t + 1)
        sentinel = t == n_t
        v = x2.ravel().take(np.minimum(t, n_t - 1) * n_sig + sg)
        v[sentinel] = np.nan
    if has_zero:
        v, sg = _drop_non_reversals(v, sg)
    return v, sg


def _drop_non_reversals(
    v: NDArray[np.float64], sg: NDArray[np.intp]
) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    """Remove repeated values (keeping the first) and interior points of monotone runs."""
    keep = np.ones(v.size, dtype=bool)
    np.not_equal(v[1:], v[:-1], out=keep[1:])  # NaN != NaN: sentinels are kept
    v, sg = _compact(keep, v, sg)
    if v.size < 3:
        return v, sg
    d = np.diff(v)
    keep = np.ones(v.size, dtype=bool)
    keep[1:-1] = ~(d[:-1] * d[1:] > 0.0)  # NaN (signal ends) compares False: kept
    return _compact(keep, v, sg)


def _strip(
    v: NDArray[np.float64], sg: NDArray[np.intp]
) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    return _compact(~np.isnan(v), v, sg)


def _add_sentinels(
    vals: NDArray[np.float64], seg: NDArray[np.intp], n_sig: int
) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    counts = np.bincount(seg, minlength=n_sig)
    v = np.full(vals.size + n_sig, np.nan)
    v[np.arange(vals.size) + seg] = vals  # seg is sorted: signal j shifts by j places
    return v, np.repeat(np.arange(n_sig), counts + 1)


def _rotate_to_max(
    v: NDArray[np.float64], sg: NDArray[np.intp], n_sig: int
) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    """Treat each signal as one period: rotate it to start at its (first) highest point,
    close it by appending that point again, then clean up the junction."""
    vals, seg = _strip(v, sg)
    counts = np.bincount(seg, minlength=n_sig)
    if (counts == 0).any():  # cannot happen for n_t >= 2 (first sample always kept)
        raise AssertionError("empty signal in rainflow layout")
    starts = np.cumsum(counts) - counts
    segmax = np.maximum.reduceat(vals, starts)
    pos = np.where(vals == segmax[seg], np.arange(vals.size), vals.size)
    offset = np.minimum.reduceat(pos, starts) - starts
    new_counts = counts + 1
    new_starts = np.cumsum(new_counts) - new_counts
    j = np.arange(int(new_counts.sum())) - np.repeat(new_starts, new_counts)
    src = np.repeat(starts, new_counts) + (np.repeat(offset, new_counts) + j) % np.repeat(
        counts, new_counts
    )
    v2, sg2 = _add_sentinels(vals[src], np.repeat(np.arange(n_sig), new_counts), n_sig)
    return _drop_non_reversals(v2, sg2)


def _power(x: NDArray[np.float64], m: float) -> NDArray[np.float64]:
    """x**m for x >= 0; exponentiation by squaring for integer m (np.power is ~4x slower)."""
    if m == int(m) and 1 <= m <= 64:
        e = int(m)
        result: NDArray[np.float64] | None = None
        base = x
        while True:
            if e & 1:
                result = base.copy() if result is None else result * base
            e >>= 1
            if not e:
                return result  # type: ignore[return-value]
            base = base * base
    return np.power(x, m)


def _cycle_damage(
    a: NDArray[np.float64],
    b: NDArray[np.float64],
    weight: float,
    exponent: float,
    driving: Driving,
    threshold: float,
    min_range: float,
) -> NDArray[np.float64]:
    """w * sigma_bar^m of the cycles (a_j, b_j) (points of a cycle, either order)."""
    hi = np.maximum(a, b)
    if driving == "peak":
        sb = hi - threshold
    else:
        sb = np.maximum(hi, 0.0) - np.maximum(np.minimum(a, b), 0.0) - threshold
    np.maximum(sb, 0.0, out=sb)
    dmg = _power(sb, exponent)
    if weight != 1.0:
        dmg *= weight
    # consecutive reversals always differ, so ranges are > 0 and min_range = 0 drops nothing
    if min_range > 0.0:
        dmg[np.abs(a - b) <= min_range] = 0.0
    return dmg


def _check_options(exponent: float, threshold: float, driving: str, min_range: float) -> None:
    _check_real("exponent", exponent, low=0.0, low_open=True, what="stress exponent m = 2n+1")
    _check_real("threshold", threshold, low=0.0, low_open=False, what="threshold stress, Pa")
    _check_real("min_range", min_range, low=0.0, low_open=False, what="smallest counted range")
    if driving not in ("peak", "range"):
        raise ValueError(f"driving = {driving!r} is not allowed: use 'peak' or 'range'")


def _remove_closed_cycles(
    v: NDArray[np.float64],
    sg: NDArray[np.intp],
    n_sig: int,
    out: NDArray[np.float64],
    exponent: float,
    driving: Driving,
    threshold: float,
    min_range: float,
) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    """Remove all closed (full) rainflow cycles with vectorised four-point sweeps, adding
    their damage to ``out`` (per signal). Returns the residue (same layout)."""
    while v.size >= 4:
        r = np.diff(v)
        np.abs(r, out=r)
        rm = r[1:-1]
        # candidate k <-> inner pair (k+1, k+2) with neighbours k and k+3 (same signal)
        cand = rm <= r[:-2]
        cand &= rm <= r[2:]
        if not cand.any():
            break
        if (cand[1:] & cand[:-1]).any():
            # ties: runs of overlapping candidates; take every other one (disjoint pairs)
            run_start = cand.copy()
            run_start[1:] &= ~cand[:-1]
            k = np.arange(cand.size)
            first = np.where(run_start, k, 0)
            np.maximum.accumulate(first, out=first)
            cand &= (k - first) % 2 == 0
        i = np.flatnonzero(cand)
        i += 1
        dmg = _cycle_damage(v[i], v[i + 1], 1.0, exponent, driving, threshold, min_range)
        out += np.bincount(sg[i], weights=dmg, minlength=n_sig)
        keep = np.ones(v.size, dtype=bool)
        keep[i] = False
        keep[i + 1] = False
        v, sg = _compact(keep, v, sg)
    return v, sg


def _residue_damage(
    v: NDArray[np.float64],
    sg: NDArray[np.intp],
    n_sig: int,
    out: NDArray[np.float64],
    exponent: float,
    driving: Driving,
    threshold: float,
    min_range: float,
) -> None:
    """Every remaining range (no NaN) is a half cycle."""
    if v.size < 2:
        return
    pair = np.flatnonzero(~np.isnan(np.diff(v)))
    dmg = _cycle_damage(v[pair], v[pair + 1], 0.5, exponent, driving, threshold, min_range)
    out += np.bincount(sg[pair], weights=dmg, minlength=n_sig)


def rainflow_damage_sum(
    sigma: ArrayLike,
    exponent: float,
    *,
    threshold: float = 0.0,
    driving: Driving = "peak",
    periodic: bool = False,
    min_range: float = 0.0,
) -> NDArray[np.float64]:
    """Rainflow damage sum ``sum_c w_c sigma_bar_c^exponent`` of every signal.

    Parameters
    ----------
    sigma : array (n_t, ...)
        Stress histories with time first and any trailing shape, e.g. (n_t, n_elem, n_gp, n_ply).
    exponent : float > 0
        m = 2n + 1 (``DamageLaw.exponent``).
    threshold : float >= 0
        Subtracted from each cycle's driving stress, which is then clipped at 0
        (``DamageLaw.sigma_ref``).
    driving : "peak" | "range"
        Driving stress of a cycle: peak tensile stress max(sigma_max - threshold, 0)
        (default), or the tensile part of the range (see the module docstring).
    periodic : bool
        Count the history as one period of a repeating load (all cycles closed).
    min_range : float >= 0
        Cycles with range <= min_range add nothing.

    Returns
    -------
    array with the trailing shape of ``sigma`` (0-d for a 1-D history). Full ASTM E1049-85
    cycles have weight w = 1 and residue half cycles w = 0.5. Histories with n_t < 2 give 0.
    """
    x = _as_history(sigma)
    _check_options(exponent, threshold, driving, min_range)
    trail = x.shape[1:]
    n_sig = int(np.prod(trail, dtype=np.int64))
    out = np.zeros(n_sig, dtype=np.float64)
    if x.shape[0] < 2 or n_sig == 0:
        return out.reshape(trail)
    opts = (float(exponent), driving, float(threshold), float(min_range))
    v, sg = _flat_reversals(x.reshape(x.shape[0], n_sig))
    v, sg = _remove_closed_cycles(v, sg, n_sig, out, *opts)
    if periodic:
        # The closed cycles of the open history are also closed cycles of the repeating
        # one (an inner pair keeps its neighbours), so only the residue is rotated.
        v, sg = _rotate_to_max(v, sg, n_sig)
        v, sg = _remove_closed_cycles(v, sg, n_sig, out, *opts)
    _residue_damage(v, sg, n_sig, out, *opts)
    return out.reshape(trail)


def rainflow_cycles(
    signal_1d: ArrayLike, *, periodic: bool = False
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """ASTM E1049-85 rainflow counting (5.4.4, three-point method) of one history.

    Returns ``(ranges, means, counts)``, each of shape (n_cycles,), in the order the
    standard counts them. counts is 1.0 for a full cycle and 0.5 for a half cycle; the
    residue half cycles come last. ``periodic=True``: as in :func:`rainflow_damage_sum`
    (reversals rotated to start and end at the highest peak). The peak of a cycle is
    ``means + ranges / 2``. A constant history has no cycles.
    """
    x = _as_history(signal_1d, "signal_1d")
    if x.ndim != 1:
        raise ValueError(f"signal_1d must be one-dimensional, got shape {x.shape}")
    empty = np.zeros(0, dtype=np.float64)
    if x.size < 2:
        return empty, empty.copy(), empty.copy()
    v, sg = _flat_reversals(x[:, None])
    if periodic:
        v, sg = _rotate_to_max(v, sg, 1)
    stack: list[float] = []
    lo_hi: list[tuple[float, float, float]] = []
    for p in v[~np.isnan(v)].tolist():
        stack.append(p)
        while len(stack) >= 3:
            rx = abs(stack[-1] - stack[-2])
            ry = abs(stack[-2] - stack[-3])
            if rx < ry:
                break
            if len(stack) == 3:  # range Y contains the starting point: half cycle
                lo_hi.append((stack[0], stack[1], 0.5))
                stack.pop(0)
            else:  # full cycle Y; discard its peak and valley
                lo_hi.append((stack[-3], stack[-2], 1.0))
                last = stack.pop()
                del stack[-2:]
                stack.append(last)
    lo_hi.extend((a, b, 0.5) for a, b in zip(stack[:-1], stack[1:], strict=True))
    if not lo_hi:
        return empty, empty.copy(), empty.copy()
    arr = np.asarray(lo_hi, dtype=np.float64)
    return np.abs(arr[:, 0] - arr[:, 1]), 0.5 * (arr[:, 0] + arr[:, 1]), arr[:, 2].copy()


def block_damage_sum(
    law: DamageLaw,
    sigma: ArrayLike,
    *,
    driving: Driving = "peak",
    periodic: bool = False,
    min_range: float = 0.0,
) -> NDArray[np.float64]:
    """:func:`rainflow_damage_sum` with the law's exponent and threshold (sigma_ref)."""
    return rainflow_damage_sum(
        sigma, law.exponent, threshold=law.sigma_ref, driving=driving, periodic=periodic,
        min_range=min_range,
    )


# --------------------------------------------------------------------------------------
# Growth
# --------------------------------------------------------------------------------------


def _nonneg(name: str, a: ArrayLike) -> NDArray[np.float64]:
    arr = np.asarray(a, dtype=np.float64)
    if np.isnan(arr).any() or (arr < 0.0).any():
        raise ValueError(f"{name} must be >= 0 (and not NaN)")
    return arr


def rate(law: DamageLaw, xi: ArrayLike, damage_sum: ArrayLike) -> NDArray[np.float64]:
    """dxi/dN per block: ``rate_coefficient * damage_sum * max(1 - xi/xi_sat, 0)``.

    xi and damage_sum (sum of w sigma_bar^m over one block, :func:`block_damage_sum`)
    broadcast against each other.
    """
    x = _nonneg("xi", xi)
    d = _nonneg("damage_sum", damage_sum)
    if np.isinf(x).any():
        raise ValueError("xi must be finite")
    sat = np.maximum(1.0 - x / law.xi_sat, 0.0)
    return np.asarray(law.rate_coefficient * d * sat, dtype=np.float64)


def grow(
    law: DamageLaw, xi: ArrayLike, damage_sum: ArrayLike, cycles: ArrayLike = 1.0
) -> NDArray[np.float64]:
    """Damage after ``cycles`` repetitions of a block with rainflow damage sum ``damage_sum``.

    Exact solution of dxi/dN = c D (1 - xi/xi_sat) for frozen D::

        xi_new = xi + (xi_sat - xi) * (1 - exp(-c D cycles / xi_sat))

    vectorised, with broadcasting. Returns a new array and never changes the input. For
    xi in [0, xi_sat] the result stays in [xi, xi_sat] for any cycles >= 0 (inf allowed).
    An input xi > xi_sat (set from outside) is returned unchanged: no growth, no healing.
    """
    x = _nonneg("xi", xi)
    d = _nonneg("damage_sum", damage_sum)
    n = _nonneg("cycles", cycles)
    if np.isinf(x).any():
        raise ValueError("xi must be finite")
    with np.errstate(invalid="ignore", over="ignore"):
        expo = (law.rate_coefficient / law.xi_sat) * d * n
    expo = np.where((d == 0.0) | (n == 0.0), 0.0, expo)  # 0 * inf -> no growth
    frac = -np.expm1(-expo)
    gap = np.maximum(law.xi_sat - x, 0.0)
    new = x + gap * frac
    new = np.minimum(new, np.maximum(x, law.xi_sat))  # guard rounding at saturation
    return np.array(new, dtype=np.float64)


def cycles_to_reach(
    law: DamageLaw, xi_target: ArrayLike, damage_sum: ArrayLike, xi0: ArrayLike = 0.0
) -> NDArray[np.float64]:
    """Blocks needed to go from xi0 to xi_target at a constant damage sum D (inverse of
    :func:`grow`): ``N = (xi_sat/(c D)) ln((xi_sat - xi0)/(xi_sat - xi_target))``.

    Returns inf if xi_target >= xi_sat or D = 0 (not reached), and 0 if xi_target <= xi0.
    """
    xt = _nonneg("xi_target", xi_target)
    x0 = _nonneg("xi0", xi0)
    d = _nonneg("damage_sum", damage_sum)
    s = law.xi_sat
    with np.errstate(divide="ignore", invalid="ignore"):
        n = (s / (law.rate_coefficient * d)) * np.log((s - x0) / (s - xt))
    n = np.where(xt >= s, np.inf, n)
    n = np.where(xt <= x0, 0.0, n)
    n = np.where((d == 0.0) & (xt > x0), np.inf, n)
    return np.asarray(n, dtype=np.float64)


# --------------------------------------------------------------------------------------
# Cycle jumps
# --------------------------------------------------------------------------------------


def jump_error_estimate(
    rate_now: ArrayLike, rate_prev: ArrayLike, cycles: float, *, spacing: float = 1.0
) -> NDArray[np.float64]:
    """Second-order (truncation) error of extrapolating xi over ``cycles`` blocks with the
    current rate: ``0.5 * |rate_now - rate_prev| / spacing * cycles^2``.

    ``spacing`` is the number of blocks between the two rate evaluations. It is the
    Taylor remainder 0.5 |d^2 xi/dN^2| dN^2, with the second derivative taken as the
    backward difference of the rate.
    """
    sp = _check_real("spacing", spacing, low=0.0, low_open=True, what="blocks between rates")
    cy = _check_real("cycles", cycles, low=0.0, low_open=False, high=math.inf, what="jump length")
    r1 = np.asarray(rate_now, dtype=np.float64)
    r0 = np.asarray(rate_prev, dtype=np.float64)
    return np.asarray(0.5 * np.abs(r1 - r0) / sp * cy * cy, dtype=np.float64)


def jump_size(
    xi: ArrayLike,
    rate_now: ArrayLike,
    rate_prev: ArrayLike,
    *,
    max_dxi: float,
    N_min: float = 1.0,
    N_max: float = math.inf,
    spacing: float = 1.0,
    atol: float | None = None,
    rtol: float = 0.0,
    q: float | None = None,
    max_growth: float | None = None,
) -> float:
    """Number of blocks dN to extrapolate in one cycle jump (Cojocaru & Karlsson 2006).

    The loop computes blocks in full (one or more load cycles of the coupled aeroelastic
    response, at the current damage) and then jumps over dN blocks with the damage rate
    held fixed. Three limits are taken, each over all elements (min over the array):

    1. **State increment** (the cycle-jump criterion on the change of the state variables):
       the predicted increment ``dN * |rate_now|`` of every xi stays <= ``max_dxi``.
    2. **Second-order error.** The rate changes as damage redistributes the stress. The
       truncation error of the extrapolation is ``0.5 |xi''| dN^2`` with
       ``xi'' ~ (rate_now - rate_prev)/spacing`` (:func:`jump_error_estimate`). It is
       kept <= ``atol + rtol*|xi|`` (default atol = 0.1*max_dxi, rtol = 0), so
       ``dN <= sqrt(2 tol / |xi''|)``.
    3. Optionally, Cojocaru & Karlsson's slope criterion: the linearly extrapolated
       slope may change by at most a fraction ``q``, i.e.
       ``dN |xi''| <= q |rate_now|``. This implies an error <= q/2 * (increment) and
       hence <= q*max_dxi/2. It is relative, so an element with a negligible rate can
       dominate; atol (2.) does not have that problem.

    4. Optionally, ``dN <= max_growth * spacing``. This is the usual step-growth cap of
       ODE step control (2 to 4 is typical).

    Accuracy: where d(rate)/dN keeps its sign, the estimate is asymptotically exact. In the
    tests the actual error per jump was 1.0 to 1.3 x atol, for both the frozen-D
    :func:`grow` update and Euler. Where d(rate)/dN passes through zero (an inflection of
    xi(N)), the second-order term vanishes and the third-order term is not estimated, so
    the actual error can exceed atol there: ~5x in an Euler test even with
    max_growth = 2. When D changes monotonically, the frozen-D update avoids this, because
    its error depends only on dD/dN.

    The result is clipped to [N_min, N_max]. N_min wins over the tolerances: the caller
    must compute at least one block per step. If nothing grows, the result is N_max (inf
    by default).

    Which rates to pass:

    * Plain (Euler) extrapolation ``xi += dN * rate``: the rates of the last two
      computed blocks, ``spacing`` blocks apart (typically the previous jump).
    * Exact saturating update :func:`grow` with the block's damage sum frozen (the
      intended use): the saturation factor is then integrated exactly, and the only
      error is the change of the damage sum D. Pass both rates evaluated at the current
      xi, ``rate(law, xi, D_now)`` and ``rate(law, xi, D_prev)``, so the difference
      holds only the change of D. Condition 2 then bounds that error: it is
      ``0.5 c |dD/dN| (1 - xi/xi_sat) dN^2 = 0.5 |rate_now - rate_prev|/spacing * dN^2``
      to second order.

    For the first block, where no previous rate exists, pass ``rate_prev = rate_now``
    (only the increment limit applies) or compute two blocks.
    """
    dmax = _check_real("max_dxi", max_dxi, low=0.0, low_open=True,
                       what="largest xi increment per jump")
    nmin = _check_real("N_min", N_min, low=0.0, low_open=False, what="smallest jump, blocks")
    if isinstance(N_max, (int, float, np.integer, np.floating)) and N_max == math.inf:
        nmax = math.inf
    else:
        nmax = _check_real("N_max", N_max, low=nmin, low_open=False,
                           what="largest jump in blocks, >= N_min; math.inf for no cap")
    sp = _check_real("spacing", spacing, low=0.0, low_open=True, what="blocks between rates")
    tol_abs = 0.1 * dmax if atol is None else _check_real(
        "atol", atol, low=0.0, low_open=True, what="absolute error tolerance on xi per jump")
    tol_rel = _check_real("rtol", rtol, low=0.0, low_open=False, what="relative error tolerance")
    if q is not None:
        q = _check_real("q", q, low=0.0, low_open=True, what="largest relative slope change")
    if max_growth is not None:
        max_growth = _check_real("max_growth", max_growth, low=1.0, low_open=False,
                                 what="largest ratio of this jump to spacing")

    x = np.abs(np.asarray(xi, dtype=np.float64))
    r1 = np.asarray(rate_now, dtype=np.float64)
    r0 = np.asarray(rate_prev, dtype=np.float64)
    if not (np.isfinite(x).all() and np.isfinite(r1).all() and np.isfinite(r0).all()):
        raise ValueError("xi, rate_now and rate_prev must be finite")
    x, r1, r0 = np.broadcast_arrays(x, r1, r0)
    s = np.abs(r1)
    curv = np.abs(r1 - r0) / sp
    limit = math.inf if max_growth is None else max_growth * sp
    with np.errstate(divide="ignore"):
        if s.size and s.max() > 0.0:
            limit = min(limit, float(dmax / s.max()))
        if curv.size and curv.max() > 0.0:
            tol = tol_abs + tol_rel * x
            limit = min(limit, float(np.min(np.sqrt(2.0 * tol / curv))))
            if q is not None:
                pos = curv > 0.0
                limit = min(limit, float(np.min(q * s[pos] / curv[pos])))
    return float(min(max(limit, nmin), nmax))
