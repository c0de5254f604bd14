"""Matrix-cracking damage growth (Strganac & Kim, Eqs. 21-25): the growth law, its
saturation and its exact block update.

Growth law
==========
The paper (after Lo, Allen & Harris 1990) grows the internal state variable (ISV) of matrix
cracking cycle by cycle, driven by the transverse ply stress sigma_2::

    d alpha22 / dS = C_m sigma_bar                         (Eq. 24)
    G              = V_L sigma_bar d alpha22 / dS           (energy release rate)
    d alpha22 / dN = (d alpha22 / dS) k G^n                 (Eq. 23)
                   = C_m^(n+1) k V_L^n sigma_bar^(2n+1)     (Eq. 25)

Only tension opens a matrix crack, so sigma_bar is the tensile part of sigma_2 (see "Driving
stress of a cycle" in :mod:`.rainflow`). This module adds the three things the paper leaves out:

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

Fatigue threshold (endurance limit)
-----------------------------------
Talreja's fatigue-life diagram (R. Talreja, "Fatigue of composite materials: damage
mechanisms and fatigue-life diagrams", Proc. R. Soc. Lond. A 378:461-475, 1981) has a
lower bound, the fatigue limit of the matrix, below which the cyclic strain starts no
matrix crack and no crack grows. ``DamageLaw.endurance`` is that bound in stress: a cycle
whose peak tensile transverse stress is below it adds exactly zero damage, one at or above
it adds the full sigma_bar^m (a cut-off of the cycle, unlike ``sigma_ref``, which shifts
every cycle's driving stress). It is the paper's "lower bound of dynamic pressure ... at
which the presence of damage will not lead to failure since significant stresses are not
present" (Fig. 6): below it nothing grows, so no material mode is ever reached. Where the
limit sits relative to the stresses of a case is a calibration (the case's
``failure.endurance_limit``; docs/reproduction.md).

Rainflow counting and the driving stress of a cycle are in :mod:`.rainflow`;
:func:`block_damage_sum` applies it with a law's exponent, threshold and endurance limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..checks import allowed_range, check_number, fail
from .rainflow import Driving, rainflow_damage_sum

__all__ = [
    "DEFAULT_ENDURANCE_LIMIT",
    "DEFAULT_N",
    "DEFAULT_REFERENCE_RATE",
    "DEFAULT_REFERENCE_STRESS",
    "DEFAULT_XI_SAT",
    "DamageLaw",
    "block_damage_sum",
    "check_saturation",
    "grow",
    "rate",
]

#: Default exponent n of G in Eq. (23), so m = 2n + 1 = 7 on the stress. Lo, Allen & Harris'
#: fitted value for AS4/3502 could not be found, so this is an assumption. Fatigue growth
#: of matrix (intra- and interlaminar) cracks in brittle carbon/epoxies goes as G^n with n
#: of about 3 or more. n = 3 sits at the moderate end, which keeps calibration well
#: conditioned: a 10 % higher stress gives a 2x faster rate.
DEFAULT_N: float = 3.0
#: Reference peak transverse stress of the default calibration: 20 MPa, below the
#: transverse tensile strength of AS4/3502-class carbon/epoxy (~50 MPa).
DEFAULT_REFERENCE_STRESS: float = 20.0e6
#: Default initial growth rate at DEFAULT_REFERENCE_STRESS: 1e-5 xi per cycle, so the
#: undamaged ply reaches 63 % of the CDS after xi_sat/1e-5 = 4e4 cycles at that stress. It
#: is a placeholder, to be calibrated (DamageLaw.from_rate). These defaults are the case
#: file's defaults (a case without [damage] has ``DamageLaw()``).
DEFAULT_REFERENCE_RATE: float = 1.0e-5
#: Default characteristic damage state: the largest xi in the paper's Table 1 (0.4), which
#: is below AS4/3502's xi_limit = 0.783 (materials.xi_limit).
DEFAULT_XI_SAT: float = 0.4
#: Default endurance limit of matrix cracking (the case file's ``failure.endurance_limit``):
#: 7 MPa peak transverse stress, 0.35 DEFAULT_REFERENCE_STRESS and 13 % of AS4/3502's Y_T.
#: With the exponent 7 a cycle at the limit would add (0.35)^7 = 6e-4 of the reference rate,
#: so the cut-off removes only cycles that grow little damage, yet it bounds from below the
#: loads that grow any. A calibration: it puts the paper-cantilever's lower bound of
#: dynamic pressure (Fig. 6) between lambda = 16.5 and 17 (docs/reproduction.md).
DEFAULT_ENDURANCE_LIMIT: float = 7.0e6
#: Largest accepted n: with m = 2n + 1 <= 21, sigma^m stays finite in float64 for stresses
#: up to ~1e14 Pa. Paris-type exponents for matrix cracking are well below this.
_N_MAX: float = 10.0

_DEFAULT_K: float = DEFAULT_REFERENCE_RATE / DEFAULT_REFERENCE_STRESS ** (2.0 * DEFAULT_N + 1.0)


@dataclass(frozen=True)
class DamageLaw:
    """Parameters of the saturating matrix-cracking growth law (Eq. 25 + CDS).

    ``d xi/dN = rate_coefficient * sigma_bar^exponent * (1 - xi/xi_sat)`` per load cycle,
    with sigma_bar in Pa.

    Fields (SI):

    k : float, >= 0
        Coefficient of Eq. (23), m^(2+2n) J^-n per cycle. The default carries the whole
        calibrated coefficient (C_m = V_L = alpha_ref = 1): DEFAULT_REFERENCE_RATE xi/cycle
        at a DEFAULT_REFERENCE_STRESS peak for n = 3. It belongs to DEFAULT_N only, so if
        you change n, change k as well (:meth:`from_rate`).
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
        and above it sigma_bar is reduced by sigma_ref (a shift, as a Paris-type threshold).
        Default 0.
    endurance : float, >= 0
        Endurance limit of matrix cracking in Pa (the case's ``failure.endurance_limit``):
        a cycle whose peak tensile transverse stress is below it adds exactly no damage, one
        at or above it the full law (a cut-off, not a shift). See "Fatigue threshold" in the
        module docstring. Default DEFAULT_ENDURANCE_LIMIT (5 MPa), the case file's.
    """

    k: float = _DEFAULT_K
    n: float = DEFAULT_N
    C_m: float = 1.0
    V_L: float = 1.0
    alpha_ref: float = 1.0
    xi_sat: float = DEFAULT_XI_SAT
    sigma_ref: float = 0.0
    endurance: float = DEFAULT_ENDURANCE_LIMIT

    def __post_init__(self) -> None:
        # (field, lower bound, lower bound open, upper bound, unit); keys DamageLaw.<field>
        fields: tuple[tuple[str, float, bool, float | None, str], ...] = (
            ("k", 0.0, False, None, ""),
            ("n", 0.0, True, _N_MAX, ""),
            ("C_m", 0.0, True, None, "1/(Pa m^2)"),
            ("V_L", 0.0, True, None, "m^3"),
            ("alpha_ref", 0.0, True, None, ""),
            ("xi_sat", 0.0, True, None, ""),
            ("sigma_ref", 0.0, False, None, "Pa"),
            ("endurance", 0.0, False, None, "Pa"),
        )
        for name, lo, lo_open, hi, unit in fields:
            v = check_number(f"DamageLaw.{name}", getattr(self, name), lo, hi,
                             lo_open=lo_open, unit=unit)
            object.__setattr__(self, name, v)
        try:
            c = self.rate_coefficient
        except OverflowError:  # float ** raises instead of returning inf
            c = math.inf
        if not (math.isfinite(c) and (c > 0.0 or self.k == 0.0)):
            fail("DamageLaw.k", "a value for which rate_coefficient = C_m^(n+1) k V_L^n / "
                 "alpha_ref neither over- nor underflows float64", self.k)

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
        endurance: float = DEFAULT_ENDURANCE_LIMIT,
    ) -> DamageLaw:
        """Law whose undamaged rate is ``rate_at_sigma`` xi per cycle for one full cycle of
        peak transverse stress ``sigma`` (Pa, > sigma_ref and >= endurance). That is,
        ``rate_coefficient * (sigma - sigma_ref)^(2n+1) = rate_at_sigma``. k is solved for
        and the other factors are kept as given."""
        r = check_number("rate_at_sigma", rate_at_sigma, 0.0)
        s = check_number("sigma_ref", sigma_ref, 0.0, unit="Pa")
        e = check_number("endurance", endurance, 0.0, unit="Pa")
        sig = check_number("sigma", sigma)
        if not sig > s:
            fail("sigma", f"{allowed_range(s, lo_open=True)} Pa (above sigma_ref)", sig)
        if not sig >= e:
            fail("sigma", f"{allowed_range(e)} Pa (at or above the endurance limit)", sig)
        nn = check_number("n", n, 0.0, _N_MAX, lo_open=True)
        cm = check_number("C_m", C_m, 0.0, lo_open=True, unit="1/(Pa m^2)")
        vl = check_number("V_L", V_L, 0.0, lo_open=True, unit="m^3")
        ar = check_number("alpha_ref", alpha_ref, 0.0, lo_open=True)
        m = 2.0 * nn + 1.0
        try:
            k = r * ar / (cm ** (nn + 1.0) * vl**nn * (sig - s) ** m)
        except (OverflowError, ZeroDivisionError):  # float ** raises instead of inf; 1/0
            k = math.nan
        if not (math.isfinite(k) and (k > 0.0 or r == 0.0)):
            fail("rate_at_sigma", "a value for which k = rate_at_sigma alpha_ref / (C_m^(n+1) "
                 "V_L^n (sigma - sigma_ref)^(2n+1)) neither over- nor underflows float64", r)
        return cls(k=k, n=nn, C_m=cm, V_L=vl, alpha_ref=ar, xi_sat=xi_sat, sigma_ref=s,
                   endurance=e)

    def scaled(self, factor: float) -> DamageLaw:
        """Copy with the rate coefficient multiplied by ``factor`` (>= 0), e.g. for calibration."""
        f = check_number("factor", factor, 0.0)
        return replace(self, k=self.k * f)


def check_saturation(law: DamageLaw, xi_limit: float) -> None:
    """Raise InvalidValueError unless ``0 < law.xi_sat < xi_limit``, where xi_limit is the
    lamina's physical damage limit (``kernels.materials.xi_limit(lamina)``, 0.783 for
    AS4/3502)."""
    if isinstance(xi_limit, (int, float, np.integer, np.floating)) and xi_limit == math.inf:
        lim = math.inf
    else:
        lim = check_number("xi_limit", xi_limit, 0.0, lo_open=True)
    if not law.xi_sat < lim:
        fail("DamageLaw.xi_sat", f"{allowed_range(0.0, lim, lo_open=True, hi_open=True)} "
             "(below the lamina's xi_limit)", law.xi_sat)


def block_damage_sum(
    law: DamageLaw,
    sigma: ArrayLike,
    *,
    driving: Driving = "peak",
    periodic: bool = False,
    min_range: float = 0.0,
) -> NDArray[np.float64]:
    """:func:`rainflow_damage_sum` with the law's exponent, threshold (sigma_ref) and
    endurance limit (a cycle with a peak below ``law.endurance`` adds exactly 0)."""
    return rainflow_damage_sum(
        sigma, law.exponent, threshold=law.sigma_ref, driving=driving, periodic=periodic,
        min_range=min_range, endurance=law.endurance,
    )


# --------------------------------------------------------------------------------------
# Growth
# --------------------------------------------------------------------------------------


def _nonneg(key: str, a: ArrayLike, *, finite: bool = False) -> NDArray[np.float64]:
    """``a`` as a float64 array of values >= 0 (inf allowed unless ``finite``)."""
    arr = np.asarray(a, dtype=np.float64)
    bad = np.isnan(arr) | (arr < 0.0)
    if finite:
        bad |= np.isinf(arr)
    if bad.any():
        fail(key, "finite values >= 0" if finite else "values >= 0 (inf allowed)",
             float(arr[bad].flat[0]))
    return arr


def rate(law: DamageLaw, xi: ArrayLike, damage_sum: ArrayLike) -> NDArray[np.float64]:
    """dxi/dN per block: ``rate_coefficient * damage_sum * max(1 - xi/xi_sat, 0)``.

    xi and damage_sum (sum of w sigma_bar^m over one block, :func:`block_damage_sum`)
    broadcast against each other.
    """
    x = _nonneg("xi", xi, finite=True)
    d = _nonneg("damage_sum", damage_sum)
    sat = np.maximum(1.0 - x / law.xi_sat, 0.0)
    return np.asarray(law.rate_coefficient * d * sat, dtype=np.float64)


def grow(
    law: DamageLaw, xi: ArrayLike, damage_sum: ArrayLike, cycles: ArrayLike = 1.0, *,
    checked: bool = True
) -> NDArray[np.float64]:
    """Damage after ``cycles`` repetitions of a block with rainflow damage sum ``damage_sum``.

    Exact solution of dxi/dN = c D (1 - xi/xi_sat) for frozen D::

        xi_new = xi + (xi_sat - xi) * (1 - exp(-c D cycles / xi_sat))

    vectorised, with broadcasting. Returns a new array and never changes the input. For
    xi in [0, xi_sat] the result stays in [xi, xi_sat] for any cycles >= 0 (inf allowed).
    An input xi > xi_sat (set from outside) is returned unchanged: no growth, no healing.
    ``checked=False`` skips the checks that xi is finite and every argument >= 0 (for
    arrays the caller built itself, e.g. the Simulator's damage update).
    """
    if checked:
        x = _nonneg("xi", xi, finite=True)
        d = _nonneg("damage_sum", damage_sum)
        n = _nonneg("cycles", cycles)
    else:
        x, d, n = (np.asarray(v, dtype=np.float64) for v in (xi, damage_sum, cycles))
    with np.errstate(invalid="ignore", over="ignore"):
        expo = (law.rate_coefficient / law.xi_sat) * d * n
    expo = np.where((d == 0.0) | (n == 0.0), 0.0, expo)  # 0 * inf -> no growth
    frac = -np.expm1(-expo)
    gap = np.maximum(law.xi_sat - x, 0.0)
    new = x + gap * frac
    new = np.minimum(new, np.maximum(x, law.xi_sat))  # guard rounding at saturation
    return np.array(new, dtype=np.float64)
