"""Aeroelastic eigenanalysis of the nondimensional plate equations (paper Eqs. 3 and 7-13).

Equations and sign conventions
------------------------------
The nondimensional equations of motion (Eq. 3), written with the physical time t, are::

    (1/ω0²) M Ẅ + (ḡ/ω0) C Ẇ + (K + λ K_A) W = G

with K = K̄_S (symmetric), K_A = K̄_A = ∫ Nᵀ ∂N/∂x̄ dĀ (flow along +x̄, not symmetric),
M = M̄ (unit mass per area, SPD) and C = C̄_A = ∫ Nᵀ N dĀ (= M for uniform mass).  λ = λ̄ and
ḡ are defined in :mod:`.aero` (Eqs. 5-6).  With W = w e^{s t} and s̄ = s/ω0::

    (s̄² M + ḡ s̄ C + K + λ K_A) w = 0.                                           (*)

For C = M this is Eq. 7, (K + λ K_A) w = κ M w, with κ = -s̄² - ḡ s̄ (Eq. 8); each κ gives the
two roots s̄ = (-ḡ ± sqrt(ḡ² - 4κ))/2.  A root is neutral (s̄ = iω̄, ω̄ = ω/ω0 > 0) when
κ = ω̄² - i ḡ ω̄ (Eq. 9), i.e. κ_R = ω̄² (Eq. 10) and |κ_I| = ḡ ω̄, so ω = ω0 |κ_I| / ḡ (the
printed Eq. 11 "ω = ω0 ḡ κ_I" is a misprint) and ḡ = |κ_I| / sqrt(κ_R) (Eq. 12).  Reported
complex κ follow Eq. 9: Im κ <= 0 for the root with ω̄ > 0 (the conjugate κ belongs to the
conjugate root).

Stability: for a given κ the larger root has Re s̄ > 0 exactly when the *flutter margin*

    m(κ; ḡ) = κ_I² - ḡ² κ_R

is positive (this covers κ_R <= 0 too: a real κ < 0 is static divergence, s̄ > 0 real).  Proof:
max Re s̄ = (-ḡ + Re sqrt(z))/2 with z = ḡ² - 4κ, and Re sqrt(z) > ḡ ⇔ |z| > ḡ² + 4κ_R, which
holds when ḡ² + 4κ_R < 0 and otherwise, squared, ⇔ 16 κ_I² > 16 ḡ² κ_R.  With
ḡ² = λ μ/M (Eq. 6 for M ≫ 1; the exact Eq. 6 value ḡ²/λ is :func:`.aero.damping_factor`)
the flutter boundary m = 0 reads λ μ/M = κ_I(λ)² / κ_R(λ): Eq. 13 is an implicit equation in λ,
solved here by bracketing and root finding.  Below the first coalescence (and divergence) all
low κ are real and positive, so m < 0 and λ_FL >= λ_CR; λ_FL → λ_CR as μ/M → 0.

Definitions used in this module
-------------------------------
* λ_CR (:func:`critical_lambda`): the smallest λ at which a low eigenvalue of Eq. 7 becomes
  complex, |Im κ| > 1e-6 |κ| (coalescence of two real κ), or a real κ crosses zero
  (divergence).  "Low" = |κ| at most the ``n_low``-th in-vacuo eigenvalue (all modes when the
  system has at most ``n_low`` of them): the poorly resolved high modes of a truncated
  basis or a coarse mesh are ignored, so that λ_CR converges with the mesh.
* λ_FL (:func:`flutter_lambda`): the smallest λ at which a low mode has Re s̄ = 0 with ḡ > 0.
* Flow direction: K_A as defined is for flow along +x̄ (leading edge at x̄ = 0); for the
  opposite flow direction pass -K_A.

Limitations of the searches (documented, tested where possible): λ is scanned upward in steps
of at most ``max_growth`` λ, shortened by predictions of the next event, so an instability
window narrower than a step that is not foreshadowed by approaching eigenvalues can be missed;
the relative test |Im κ| > 1e-6 |κ| detects a coalescence δλ ≈ (1e-6 κ)² / (d κ_I²/dλ) late
(negligible for physical modes, visible only for nearly degenerate, strongly coupled pairs).

Systems
-------
All analyses take a :class:`~.modal.ReducedSystem` (small, dense): the projection of a large
FE model on a modal basis, or the full-order model itself (see :mod:`.modal`).  Each λ of a
search costs one small nonsymmetric ``scipy.linalg.eigvals`` of the system's standard form
A(λ) = Ks + λ KAs.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.linalg as sla
from numpy.typing import ArrayLike
from scipy.optimize import brentq, linear_sum_assignment

from ..checks import check_array, check_choice, check_integer, check_number, fail
from .modal import ReducedSystem

__all__ = [
    "IMAG_TOL",
    "LAM_MAX",
    "N_LOW",
    "CriticalResult",
    "FlutterResult",
    "NoInstabilityError",
    "critical_lambda",
    "eigenvalues",
    "flutter_lambda",
    "flutter_quadratic",
    "root_locus",
]

#: default relative test for a complex eigenvalue, |Im κ| > IMAG_TOL |κ|: loose enough to
#: ignore the round-off imaginary parts of real eigenvalues of a nonsymmetric eigvals, tight
#: enough to detect a coalescence within (IMAG_TOL κ)² / (d κ_I²/dλ) of where it happens
IMAG_TOL = 1e-6
#: default number of in-vacuo modes that bound the "low" part of the spectrum
N_LOW = 10
#: default upper end of the λ searches
LAM_MAX = 1e5


class NoInstabilityError(RuntimeError):
    """No coalescence, divergence or flutter was found for λ up to ``lam_max``."""

    def __init__(self, message: str, lam_max: float) -> None:
        super().__init__(message)
        self.lam_max = lam_max


# ----------------------------------------------------------------------------------------------
# eigenvalues and root locus
# ----------------------------------------------------------------------------------------------


def _sort_kappa(k: np.ndarray) -> np.ndarray:
    return k[np.lexsort((k.imag, k.real))]


def _eigvals_std(sys: ReducedSystem, lam: float) -> np.ndarray:
    A = sys.Ks + lam * sys.KAs
    return sla.eigvals(A, overwrite_a=True, check_finite=False)


def eigenvalues(sys: ReducedSystem, lam: float) -> np.ndarray:
    """All complex eigenvalues κ of (Kr + λ KAr) v = κ Mr v (Eq. 7), sorted by real part.

    Returns shape (n,); conjugate pairs are ordered by imaginary part (negative first).
    """
    return _sort_kappa(_eigvals_std(sys, check_number("lam", lam)))


def _eig_normalised(sys: ReducedSystem, lam: float) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues (n,) and unit-norm eigenvectors (n, n) of the standard form at λ."""
    k, V = sla.eig(sys.Ks + lam * sys.KAs, check_finite=False)
    V = V / np.linalg.norm(V, axis=0)
    return k, V


def root_locus(sys: ReducedSystem, lambdas: ArrayLike) -> np.ndarray:
    """Eigenvalues κ of Eq. 7 along ``lambdas`` with mode tracking, shape (n_lam, n).

    Column j is one branch: at ``lambdas[0]`` the columns are sorted by real part, and from one
    λ to the next eigenvalues are matched by a linear assignment (Hungarian algorithm) whose
    cost combines the eigenvector overlap 1 - |v_iᴴ M v_j| (mass-normalised vectors, computed
    in standard form) with the distance to the linearly extrapolated eigenvalue.  Branches
    can therefore cross (modes that do not interact) and keep their identity through a
    coalescence (after which the pair is complex conjugate).  Use small steps near coalescence.
    """
    lams = check_array("lambdas", lambdas).ravel()
    if lams.size == 0:
        fail("lambdas", "at least one finite number", lams)
    n = sys.n
    out = np.empty((lams.size, n), dtype=complex)
    k, V = _eig_normalised(sys, lams[0])
    order = np.lexsort((k.imag, k.real))
    k_prev, V_prev = k[order], V[:, order]
    out[0] = k_prev
    k_prev2: np.ndarray | None = None
    for t in range(1, lams.size):
        k, V = _eig_normalised(sys, lams[t])
        if k_prev2 is None:
            pred = k_prev
            scale = 1e-2 * np.abs(k_prev)
        else:
            d_prev = lams[t - 1] - lams[t - 2]
            ratio = (lams[t] - lams[t - 1]) / d_prev if d_prev != 0 else 0.0
            step = k_prev - k_prev2
            pred = k_prev + ratio * step
            scale = np.abs(ratio * step)
        scale = np.maximum(scale, 1e-9 * np.maximum(np.abs(k_prev), 1e-300))
        overlap = np.abs(V_prev.conj().T @ V)
        dist = np.abs(pred[:, None] - k[None, :]) / scale[:, None]
        cost = (1.0 - overlap) + 0.1 * np.minimum(dist, 1e6)
        rows, cols = linear_sum_assignment(cost)
        perm = np.empty(n, dtype=int)
        perm[rows] = cols
        k_prev2 = k_prev
        k_prev, V_prev = k[perm], V[:, perm]
        out[t] = k_prev
    return out


# ----------------------------------------------------------------------------------------------
# search machinery
# ----------------------------------------------------------------------------------------------


def _low_threshold(sys: ReducedSystem, n_low: int) -> float:
    n_low = check_integer("n_low", n_low, 1)
    if sys.n <= n_low:
        return math.inf
    return float(sys.kappa0[n_low - 1])


def _check_positive_definite(sys: ReducedSystem) -> None:
    if not sys.kappa0[0] > 0:
        fail("sys", "a lowest in-vacuo kappa > 0 (K positive definite on the free dofs: apply "
             "the boundary conditions first)", float(sys.kappa0[0]))


def _lambda_scale(sys: ReducedSystem, n_low: int) -> float:
    """Rough λ of the first instability from 2x2 modal estimates (only to size the first step).

    For each pair of low in-vacuo modes with coupling a_ij a_ji < 0, the 2x2 coalescence
    λ = |κ_i - κ_j| / (2 sqrt(-a_ij a_ji)); for a mode with a_ii < 0, the first-order
    divergence λ = κ_i / (-a_ii).
    """
    m = min(sys.n, max(int(n_low), 2))
    V = sys.Vs[:, :m]
    A = V.T @ sys.KAs @ V
    k = sys.kappa0[:m]
    est = math.inf
    for i in range(m):
        if A[i, i] < 0:
            est = min(est, k[i] / -A[i, i])
        for j in range(i + 1, m):
            c = A[i, j] * A[j, i]
            if c < 0:
                est = min(est, abs(k[j] - k[i]) / (2.0 * math.sqrt(-c)))
    if not math.isfinite(est) or est <= 0:
        amax = float(np.max(np.abs(A)))
        est = k[0] / amax if amax > 0 else math.inf
    return est


class _Search:
    """Eigenvalues of Eq. 7 restricted to the low spectrum, cached per λ, with event tests."""

    def __init__(self, sys: ReducedSystem, n_low: int, imag_tol: float) -> None:
        _check_positive_definite(sys)
        check_number("imag_tol", imag_tol, 0.0, lo_open=True)
        self.sys = sys
        self.thr = _low_threshold(sys, n_low)
        self.n_low = int(n_low)
        self.imag_tol = float(imag_tol)
        self.cache: dict[float, np.ndarray] = {}
        self.n_eval = 0

    def kappa(self, lam: float) -> np.ndarray:
        """Low eigenvalues at λ, sorted by (real, imag)."""
        k = self.cache.get(lam)
        if k is None:
            k = _eigvals_std(self.sys, lam)
            self.n_eval += 1
            k = _sort_kappa(k[np.abs(k) <= self.thr])
            self.cache[lam] = k
        return k

    def split(self, lam: float) -> tuple[np.ndarray, np.ndarray]:
        """(complex low eigenvalues, real parts of the real low eigenvalues, ascending)."""
        k = self.kappa(lam)
        cplx = np.abs(k.imag) > self.imag_tol * np.abs(k)
        return k[cplx], np.sort(k[~cplx].real)

    def event(self, lam: float) -> bool:
        cplx, real = self.split(lam)
        return cplx.size > 0 or bool(real.size and real[0] < 0)

    def event_functions(self, lam: float) -> np.ndarray:
        """Smooth functions that vanish at the next event: κ_min and squared adjacent gaps."""
        _, real = self.split(lam)
        return np.concatenate([real[:1], np.diff(real) ** 2])


def _predict_zero(xs: list[float], fs: list[np.ndarray]) -> float:
    """Earliest predicted zero beyond xs[-1] of the (positive) event functions.

    Per function: smallest root beyond xs[-1] of the quadratic through the last three points,
    else the secant zero of the last two when the function decreases.  Returns inf if none.
    """
    x1, x0 = xs[-1], xs[-2]
    m = min(fs[-1].size, fs[-2].size)
    if len(xs) >= 3:
        m = min(m, fs[-3].size)
    f1, f0 = fs[-1][:m], fs[-2][:m]
    if m == 0:
        return math.inf
    with np.errstate(all="ignore"):
        c1 = (f1 - f0) / (x1 - x0)
        t_sec = np.where((c1 < 0) & (f1 > 0), -f1 / c1, np.inf)
        t_quad = np.full(m, np.inf)
        if len(xs) >= 3:
            xm, fm = xs[-3], fs[-3][:m]
            c2 = (c1 - (f0 - fm) / (x0 - xm)) / (x1 - xm)
            A, B, C = c2, c1 + c2 * (x1 - x0), f1  # f(x1 + t) = A t² + B t + C
            sq = np.sqrt(np.where(B * B - 4 * A * C >= 0, B * B - 4 * A * C, np.nan))
            q = -0.5 * (B + np.copysign(sq, B))
            for t in (q / A, C / q):
                ok = np.isfinite(t) & (t > 0)
                t_quad = np.where(ok & (t < t_quad), t, t_quad)
        t = np.where(np.isfinite(t_quad), t_quad, t_sec)
    best = float(np.min(t))
    return x1 + best if math.isfinite(best) else math.inf


def _first_event_bracket(
    s: _Search, lam_max: float, lam_start: float | None, max_growth: float
) -> tuple[float, float]:
    """(lo, hi): no event at lo, an event (coalescence or divergence) at hi."""
    if s.event(0.0):
        raise ValueError("sys: already unstable at lam = 0 (check K)")
    lam_est = _lambda_scale(s.sys, s.n_low)
    h0 = min(0.5 * lam_est, 0.1 * lam_max) if math.isfinite(lam_est) else 0.01 * lam_max
    xs: list[float] = [0.0]
    fs: list[np.ndarray] = [s.event_functions(0.0)]
    lo = 0.0
    if lam_start is not None:
        lam_start = check_number("lam_start", lam_start, 0.0, lam_max, lo_open=True,
                                 hi_open=True)
        if s.event(lam_start):
            return 0.0, float(lam_start)
        lo = float(lam_start)
        xs.append(lo)
        fs.append(s.event_functions(lo))
        h0 = 0.05 * lo
    h = h0
    while True:
        lam = min(lo + h, lam_max)
        if s.event(lam):
            return float(lo), float(lam)
        if lam >= lam_max:
            raise NoInstabilityError(
                f"no coalescence or divergence of the low modes for lam <= lam_max = {lam_max:g}",
                lam_max,
            )
        xs.append(lam)
        fs.append(s.event_functions(lam))
        lo = lam
        h_max = max(max_growth * lam, h0)
        pred = _predict_zero(xs, fs)
        if math.isfinite(pred):
            h = min(h_max, max(1.02 * (pred - lam) + 1e-7 * lam, 1e-6 * lam))
        else:
            h = h_max


def _check_lam_max(lam_max: float) -> float:
    return check_number("lam_max", lam_max, 0.0, lo_open=True)


def _check_search(lam_max: float, rtol: float) -> float:
    """Validated ``lam_max`` of a search with relative tolerance ``rtol``."""
    lam_max = _check_lam_max(lam_max)
    check_number("rtol", rtol, 0.0, 1.0, lo_open=True, hi_open=True)
    return lam_max


def _bisect_event(s: _Search, lo: float, hi: float, rtol: float) -> tuple[float, float]:
    while hi - lo > rtol * hi:
        mid = 0.5 * (lo + hi)
        if s.event(mid):
            hi = mid
        else:
            lo = mid
    return lo, hi


# ----------------------------------------------------------------------------------------------
# λ_CR
# ----------------------------------------------------------------------------------------------


def _branch_ids(sys: ReducedSystem, lams: list[float], values: np.ndarray) -> tuple[int, ...]:
    """In-vacuo mode indices of the eigenvalues ``values`` at lams[-1], by tracking the root
    locus through the points visited by the scan (:func:`root_locus`)."""
    last = root_locus(sys, lams)[-1]
    ids: list[int] = []
    for v in values:
        d = np.abs(last - v)
        d[ids] = np.inf
        ids.append(int(np.argmin(d)))
    return tuple(sorted(ids))


@dataclass(frozen=True)
class CriticalResult:
    """First instability of Eq. 7 (undamped, ḡ = 0).

    ``lam_cr`` midpoint of the final ``bracket`` (relative width <= rtol); ``kappa_cr`` real part
    of the coalescing pair (0 for divergence); ``modes`` the in-vacuo modes involved (0-based
    indices in ascending in-vacuo κ, identified by tracking the root locus through the scan
    points: two for a coalescence, one for divergence); ``kind``; ``n_eval`` number of
    eigenvalue evaluations (excluding the tracking).
    """

    lam_cr: float
    kappa_cr: float
    modes: tuple[int, ...]
    kind: Literal["coalescence", "divergence"]
    bracket: tuple[float, float]
    n_eval: int

    @property
    def omega_bar(self) -> float:
        """ω/ω0 = sqrt(κ_R) at coalescence (Eq. 10); 0 for divergence."""
        return math.sqrt(max(self.kappa_cr, 0.0))


def critical_lambda(
    sys: ReducedSystem,
    lam_max: float = LAM_MAX,
    rtol: float = 1e-4,
    n_low: int = N_LOW,
    *,
    imag_tol: float = IMAG_TOL,
    lam_start: float | None = None,
    max_growth: float = 0.5,
) -> CriticalResult:
    """λ_CR: first coalescence (|Im κ| > imag_tol |κ|) or divergence of the low modes of Eq. 7.

    λ is stepped upward from 0 (first step from 2x2 modal estimates, then steps limited to
    ``max_growth`` λ and shortened to land just past the predicted zero of the smooth event
    functions: the lowest real κ and the squared gaps between adjacent real κ, extrapolated by
    secant and quadratic fits).  The first step with an event gives a bracket, which is bisected
    on the event test to ``rtol`` relative.  ``lam_start`` (optional) is a λ believed to be below
    the event (e.g. the previous damage state's answer) where the scan starts if it is.

    Raises :class:`NoInstabilityError` when nothing happens up to ``lam_max``.
    """
    lam_max = _check_search(lam_max, rtol)
    s = _Search(sys, n_low, imag_tol)
    lo, hi = _first_event_bracket(s, lam_max, lam_start, max_growth)
    lo, hi = _bisect_event(s, lo, hi, rtol)
    cplx, _ = s.split(hi)
    _, real_lo = s.split(lo)
    if cplx.size:
        j = int(np.argmax(np.abs(cplx.imag) / np.abs(cplx)))
        kappa_cr = float(cplx[j].real)
        if real_lo.size >= 2:
            mids = 0.5 * (real_lo[1:] + real_lo[:-1])
            i = int(np.argmin(np.abs(mids - kappa_cr)))
            modes = _branch_ids(sys, sorted(x for x in s.cache if x <= lo), real_lo[i : i + 2])
        else:
            modes = ()
        kind: Literal["coalescence", "divergence"] = "coalescence"
    else:
        kappa_cr, kind = 0.0, "divergence"
        modes = _branch_ids(sys, sorted(x for x in s.cache if x <= lo), real_lo[:1])
    return CriticalResult(
        lam_cr=float(0.5 * (lo + hi)),
        kappa_cr=kappa_cr,
        modes=modes,
        kind=kind,
        bracket=(float(lo), float(hi)),
        n_eval=s.n_eval,
    )


# ----------------------------------------------------------------------------------------------
# λ_FL
# ----------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class FlutterResult:
    """Flutter (or divergence) point with aerodynamic damping.

    ``lam_fl`` λ̄ at which the least-damped low root has Re s̄ = 0; ``kappa_fl`` its κ (Eq. 9
    convention, Im κ <= 0; for C ≠ M the value -s̄² - ḡ s̄); ``omega_bar`` ω/ω0 of the neutral
    root (sqrt(κ_R), 0 for divergence); ``g_bar`` ḡ at λ_FL; ``s_bar`` the neutral root
    (≈ i ω̄); ``mu_over_mach`` ḡ²/λ when given as a number; ``kind``; ``method`` "kappa"
    (Eq. 7/13) or "state-space" (quadratic eigenproblem); ``event_bracket`` bracket of the
    first undamped event (κ method only); ``n_eval`` eigenvalue evaluations.
    """

    lam_fl: float
    kappa_fl: complex
    omega_bar: float
    g_bar: float
    s_bar: complex
    mu_over_mach: float | None
    kind: Literal["flutter", "divergence"]
    method: Literal["kappa", "state-space"]
    event_bracket: tuple[float, float] | None
    n_eval: int


def _margins(k: np.ndarray, g2: float) -> np.ndarray:
    """Flutter margins κ_I² - ḡ² κ_R (> 0: unstable)."""
    return k.imag**2 - g2 * k.real


def flutter_lambda(
    sys: ReducedSystem,
    mu_over_mach: float,
    *,
    lam_max: float = LAM_MAX,
    rtol: float = 1e-8,
    n_low: int = N_LOW,
    imag_tol: float = IMAG_TOL,
    lam_start: float | None = None,
    max_growth: float = 0.5,
    method: Literal["auto", "kappa", "state-space"] = "auto",
) -> FlutterResult:
    """λ_FL: smallest λ where a low mode loses its damping, with ḡ² = λ · ``mu_over_mach``.

    ``mu_over_mach`` is μ/M (Eq. 6 for M ≫ 1, as in Eq. 13) or, for the exact Eq. 6, the value of
    :func:`.aero.damping_factor`.  κ method (C = M): solve Eq. 7 and find the root of
    F(λ) = max over low κ of (κ_I² - ḡ² κ_R) -- zero exactly where max Re s̄ = 0 with
    s̄ = (-ḡ ± sqrt(ḡ² - 4κ))/2, i.e. the implicit Eq. 13 λ = (M/μ) κ_I²/κ_R.

    Search, in four steps:

    1. F < 0 below the first undamped event, so λ_CR is bracketed first (as in
       :func:`critical_lambda`, without bisection; :func:`_stable_lower_end`);
    2. from there λ marches upward (steps <= ``max_growth`` λ) with secant predictions on the
       margin of the critical pair, continued analytically through the coalescence as
       -(Δκ/2)² - ḡ² κ_mean so that it is smooth (:func:`_march_to_instability`);
    3. the final bracket is narrowed to 2 % and solved by ``brentq`` on that smooth margin to
       ``rtol`` (``brentq`` on F itself if that fails or if F is not negative just below the
       root); a divergence (real κ through 0) before any flutter gives λ_FL = λ_div
       (:func:`_solve_boundary`);
    4. the fluttering root is characterised (:func:`_flutter_point`).

    Each step is one ``eigvals`` of an (n, n) matrix, cached per λ.  ``lam_start`` as in
    :func:`critical_lambda`.  ``method="auto"`` uses :func:`flutter_quadratic` when C ≠ M.
    μ/M = 0 returns λ_CR.

    Raises :class:`NoInstabilityError` when nothing is found up to ``lam_max``.
    """
    mu = check_number("mu_over_mach", mu_over_mach, 0.0)
    check_choice("method", method, ("auto", "kappa", "state-space"))
    if method == "state-space" or (method == "auto" and not sys.damping_is_mass):
        return flutter_quadratic(sys, mu, lam_max=lam_max, rtol=rtol, n_low=n_low)
    if not sys.damping_is_mass:
        fail("method", "'auto' or 'state-space' for a system with C != M (the kappa method "
             "needs C = M)", method)
    lam_max = _check_search(lam_max, rtol)
    if mu == 0.0:
        return _undamped_flutter(sys, lam_max, rtol, n_low, imag_tol, lam_start, max_growth)
    s = _Search(sys, n_low, imag_tol)
    lo, hi = _first_event_bracket(s, lam_max, lam_start, max_growth)
    bracket = (float(lo), float(hi))
    lo, hi = _stable_lower_end(s, lo, hi)
    a, b = _march_to_instability(s, mu, lo, hi, lam_max, max_growth)
    lam_fl = _solve_boundary(s, mu, a, b, rtol)
    return _flutter_point(s, mu, lam_fl, bracket)


def _undamped_flutter(sys: ReducedSystem, lam_max: float, rtol: float, n_low: int,
                      imag_tol: float, lam_start: float | None,
                      max_growth: float) -> FlutterResult:
    """λ_FL for ḡ = 0 (μ/M = 0): the first coalescence or divergence, λ_CR."""
    cr = critical_lambda(sys, lam_max, rtol, n_low, imag_tol=imag_tol, lam_start=lam_start,
                         max_growth=max_growth)
    kind: Literal["flutter", "divergence"] = (
        "flutter" if cr.kind == "coalescence" else "divergence"
    )
    return FlutterResult(
        lam_fl=cr.lam_cr,
        kappa_fl=complex(cr.kappa_cr, 0.0),
        omega_bar=cr.omega_bar,
        g_bar=0.0,
        s_bar=complex(0.0, cr.omega_bar),
        mu_over_mach=0.0,
        kind=kind,
        method="kappa",
        event_bracket=cr.bracket,
        n_eval=cr.n_eval,
    )


def _stable_lower_end(s: _Search, lo: float, hi: float) -> tuple[float, float]:
    """The bracket (lo, hi) of the first event with lo > 0: F(0) = 0, and the march needs a
    strictly stable lower end (bisection towards 0 until one is found)."""
    while lo == 0.0:
        mid = 0.5 * hi
        if s.event(mid):
            hi = mid
        else:
            lo = mid
    return lo, hi


def _max_margin(lam: float, s: _Search, mu: float) -> float:
    """F(λ): max over the low κ of the flutter margin κ_I² - ḡ² κ_R, ḡ² = μ λ (> 0: unstable)."""
    k = s.kappa(lam)
    if k.size == 0:
        return -mu * lam * s.thr
    return float(np.max(_margins(k, mu * lam)))


def _critical_term(s: _Search, mu: float, lam: float) -> tuple[bool, float]:
    """(is complex, κ_R) of the eigenvalue with the largest margin at λ."""
    k = s.kappa(lam)
    j = int(np.argmax(_margins(k, mu * lam)))
    return bool(abs(k[j].imag) > s.imag_tol * abs(k[j])), float(k[j].real)


def _pair_margin(lam: float, s: _Search, mu: float, target: float) -> float:
    """Smooth margin of the pair whose (mean) κ_R is nearest ``target``.

    Complex pair: κ_I² - ḡ² κ_R; real pair before it coalesces: -(Δκ/2)² - ḡ² mean, the
    analytic continuation through the coalescence (κ_I² ↔ -(Δκ/2)²).
    """
    cplx, real = s.split(lam)
    g2 = mu * lam
    best, dist = -g2 * target, math.inf
    if cplx.size:
        i = int(np.argmin(np.abs(cplx.real - target)))
        dist = abs(cplx[i].real - target)
        best = float(cplx[i].imag ** 2 - g2 * cplx[i].real)
    if real.size >= 2:
        means = 0.5 * (real[1:] + real[:-1])
        i = int(np.argmin(np.abs(means - target)))
        if abs(means[i] - target) < dist:
            best = float(-((0.5 * (real[i + 1] - real[i])) ** 2) - g2 * means[i])
    return best


def _neg_kappa_min(lam: float, s: _Search) -> float:
    """-(lowest real κ): crosses zero upward at divergence."""
    _, real = s.split(lam)
    return -float(real[0]) if real.size else 1.0


def _march_step(s: _Search, mu: float, a: float, b: float, max_growth: float) -> float:
    """Next step from b: at most ``max_growth`` b, shortened to land 5 % past the secant zero
    (through a and b) of the critical pair's smooth margin when it is complex and rising."""
    is_c, target = _critical_term(s, mu, b)
    pred = math.inf
    if is_c:
        pa, pb = _pair_margin(a, s, mu, target), _pair_margin(b, s, mu, target)
        if pb > pa:
            pred = b - pb * (b - a) / (pb - pa)
    h_max = max_growth * b
    return min(h_max, max(1.05 * (pred - b), 1e-4 * b)) if math.isfinite(pred) else h_max


def _march_to_instability(s: _Search, mu: float, lo: float, hi: float, lam_max: float,
                          max_growth: float) -> tuple[float, float]:
    """(a, b) with F(a) < 0 <= F(b), marching up from the first-event bracket (lo, hi)."""
    a, b = lo, hi
    fb = _max_margin(b, s, mu)
    while fb < 0:
        if b >= lam_max:
            raise NoInstabilityError(
                f"no flutter for lam <= lam_max = {lam_max:g} (mu_over_mach = {mu:g})", lam_max
            )
        h = _march_step(s, mu, a, b, max_growth)
        a, b = b, min(b + h, lam_max)
        fb = _max_margin(b, s, mu)
    return a, b


def _solve_boundary(s: _Search, mu: float, a: float, b: float, rtol: float) -> float:
    """λ_FL in the bracket F(a) < 0 <= F(b).

    Solved on the smooth function of the term that crosses at b (the critical pair's margin
    for flutter, the lowest real κ for divergence), then checked that nothing crossed earlier
    (else ``brentq`` on the max-margin function F itself).
    """
    xtol = 1e-14 * b
    rt = max(rtol, 1e-15)
    while b - a > 0.02 * b:  # narrow the bracket so that the pair is identified reliably
        mid = 0.5 * (a + b)
        if _max_margin(mid, s, mu) >= 0:
            b = mid
        else:
            a = mid
    is_c, target = _critical_term(s, mu, b)
    g: Callable[..., float] = _pair_margin if is_c else _neg_kappa_min
    args: tuple[object, ...] = (s, mu, target) if is_c else (s,)
    lam_fl = math.nan
    if g(a, *args) < 0 <= g(b, *args):
        try:
            lam_fl = float(brentq(g, a, b, args=args, xtol=xtol, rtol=rt, maxiter=40))
        except RuntimeError:
            lam_fl = math.nan
    if math.isnan(lam_fl) or _max_margin(lam_fl * (1 - 4 * rt) - 2 * xtol, s, mu) >= 0:
        lam_fl = float(brentq(_max_margin, a, b, args=(s, mu), xtol=xtol, rtol=rt))
    return lam_fl


def _flutter_point(s: _Search, mu: float, lam_fl: float,
                   bracket: tuple[float, float]) -> FlutterResult:
    """The :class:`FlutterResult` of the κ method at λ_FL (Eqs. 9-12)."""
    k = s.kappa(lam_fl)
    g2 = mu * lam_fl
    j = int(np.argmax(_margins(k, g2)))
    kap = complex(k[j].real, -abs(k[j].imag))
    gb = math.sqrt(g2)
    root = complex((-gb + np.sqrt(complex(gb * gb - 4 * kap))) / 2)
    # divergence: the critical κ is real and (numerically) zero; a real κ_R > 0 at the root only
    # happens when λ_FL coincides with a coalescence (μ/M → 0), which is flutter.
    if abs(k[j].imag) <= s.imag_tol * abs(k[j]) and k[j].real <= 1e-3 * s.sys.kappa0[0]:
        kind: Literal["flutter", "divergence"] = "divergence"
        omega_bar = 0.0
    else:
        kind = "flutter"
        omega_bar = math.sqrt(max(kap.real, 0.0))
    return FlutterResult(
        lam_fl=lam_fl,
        kappa_fl=kap,
        omega_bar=omega_bar,
        g_bar=gb,
        s_bar=root,
        mu_over_mach=mu,
        kind=kind,
        method="kappa",
        event_bracket=bracket,
        n_eval=s.n_eval,
    )


# ----------------------------------------------------------------------------------------------
# λ_FL from the quadratic eigenproblem
# ----------------------------------------------------------------------------------------------


def _sqrt_mu_lambda(mu: float, lam: float) -> float:
    """ḡ = sqrt(λ μ/M) (Eq. 6 for M ≫ 1)."""
    return math.sqrt(mu * lam)


class _StateSpaceSearch:
    """Low roots s̄ of the first-order form of (*) at λ, counted, with the growth-rate test."""

    def __init__(self, sys: ReducedSystem, g_fun: Callable[[float], float], n_low: int) -> None:
        self.sys = sys
        self.g_fun = g_fun
        self.thr = _low_threshold(sys, n_low)
        n = sys.n
        self.eye, self.zero = np.eye(n), np.zeros((n, n))
        self.scale = math.sqrt(sys.kappa0[min(n, max(int(n_low), 1)) - 1])
        self.tol = 1e-10 * self.scale
        self.n_eval = 0

    def roots(self, lam: float) -> tuple[np.ndarray, float]:
        """(low roots s̄, ḡ) at λ: eigenvalues of [[0, I], [-(Ks + λ KAs), -ḡ Cs]] whose
        κ = -s̄² - ḡ s̄ is at most the ``n_low``-th in-vacuo eigenvalue in modulus."""
        sys = self.sys
        gb = float(self.g_fun(lam))
        A = np.block([[self.zero, self.eye], [-(sys.Ks + lam * sys.KAs), -gb * sys.Cs]])
        sv = sla.eigvals(A, overwrite_a=True, check_finite=False)
        self.n_eval += 1
        kap = -(sv**2) - gb * sv
        return sv[np.abs(kap) <= self.thr], gb

    def growth(self, lam: float) -> float:
        """max Re s̄ of the low roots minus a round-off tolerance (>= 0: unstable)."""
        sv, _ = self.roots(lam)
        return float(np.max(sv.real)) - self.tol if sv.size else -self.tol


def _damping_function(
    g_of_lambda: Callable[[float], float] | float,
) -> tuple[Callable[[float], float], float | None]:
    """(ḡ(λ), μ/M or None): a callable as given, a number μ/M as ḡ = sqrt(λ μ/M)."""
    if callable(g_of_lambda):
        return g_of_lambda, None
    mu = check_number("g_of_lambda", g_of_lambda, 0.0)
    return functools.partial(_sqrt_mu_lambda, mu), mu


def _scan_to_instability(q: _StateSpaceSearch, lam_min: float, lam_max: float,
                         rel_step: float) -> tuple[float, float]:
    """(prev, lam): consecutive points of the geometric scan from ``lam_min`` with the system
    stable at prev and unstable at lam."""
    lam = check_number("lam_min", lam_min, 0.0, lam_max, lo_open=True, hi_open=True)
    prev: float | None = None
    while not q.growth(lam) >= 0:  # (a NaN growth rate keeps scanning)
        if lam >= lam_max:
            raise NoInstabilityError(f"no flutter for lam <= lam_max = {lam_max:g}", lam_max)
        prev = lam
        lam = min(lam * (1.0 + rel_step), lam_max)
    if prev is None:
        fail("lam_min", "a number below the first instability (the system is already "
             "unstable there)", lam)
    return prev, lam


def _state_space_point(q: _StateSpaceSearch, lam_fl: float, mu: float | None) -> FlutterResult:
    """The :class:`FlutterResult` of the state-space method at λ_FL."""
    sv, gb = q.roots(lam_fl)
    sv = sv[sv.imag >= 0] if np.any(sv.imag >= 0) else sv
    root = complex(sv[np.argmax(sv.real)])
    kap = -(root**2) - gb * root
    real_root = abs(root.imag) <= 1e-6 * max(abs(root), 1e-300) or abs(root) <= 1e-6 * q.scale
    kind: Literal["flutter", "divergence"] = "divergence" if real_root else "flutter"
    return FlutterResult(
        lam_fl=lam_fl,
        kappa_fl=complex(kap.real, -abs(kap.imag)),
        omega_bar=0.0 if real_root else abs(root.imag),
        g_bar=gb,
        s_bar=root,
        mu_over_mach=mu,
        kind=kind,
        method="state-space",
        event_bracket=None,
        n_eval=q.n_eval,
    )


def flutter_quadratic(
    sys: ReducedSystem,
    g_of_lambda: Callable[[float], float] | float,
    *,
    lam_max: float = LAM_MAX,
    rtol: float = 1e-6,
    n_low: int = N_LOW,
    rel_step: float = 0.02,
    lam_min: float | None = None,
) -> FlutterResult:
    """λ_FL from the quadratic eigenproblem (*) (s̄² M + ḡ s̄ C + K + λ K_A) w = 0 (any C).

    First-order form in the mass-normalised coordinates u = Lᵀ w:
    ``[[0, I], [-(Ks + λ KAs), -ḡ Cs]]`` with eigenvalues s̄ (2n of them).  ``g_of_lambda`` is
    ḡ(λ) as a callable, or a number μ/M meaning ḡ = sqrt(λ μ/M).  Low roots are those whose
    κ = -s̄² - ḡ s̄ (exact Eq. 8 for C = M) satisfies |κ| <= the ``n_low``-th in-vacuo eigenvalue.
    λ is scanned geometrically (factor 1 + ``rel_step``) from ``lam_min`` (default 1e-3 times a
    2x2 modal estimate of λ_CR) for the first λ with max Re s̄ >= 0, then ``brentq`` to ``rtol``.
    Independent of the κ method (no assumption λ_FL >= λ_CR), so it also covers
    damping-induced instabilities when C ≠ M.
    """
    g_fun, mu = _damping_function(g_of_lambda)
    _check_positive_definite(sys)
    lam_max = _check_lam_max(lam_max)
    check_number("rel_step", rel_step, 0.0, 1.0, lo_open=True, hi_open=True)
    q = _StateSpaceSearch(sys, g_fun, n_low)
    if lam_min is None:
        est = _lambda_scale(sys, n_low)
        lam_min = 1e-3 * est if math.isfinite(est) else 1e-6 * lam_max
    prev, lam = _scan_to_instability(q, lam_min, lam_max, rel_step)
    lam_fl = float(brentq(q.growth, prev, lam, xtol=1e-14 * lam, rtol=max(rtol, 1e-15)))
    return _state_space_point(q, lam_fl, mu)
