"""Linear piston-theory aerodynamics (paper Eq. 2) and the nondimensional groups (Eqs. 4-6).

Sign conventions
----------------
Axes follow ``docs/CONVENTIONS.md``: x along the chord in the flow direction (leading edge at
x = 0), z up, the flow on the upper (+z) side of the plate.  Piston theory gives the
*overpressure on the upper surface* (it pushes the plate towards -z)::

    Δp = (2 q / β) [ w,x + (1/U) (M² - 2)/(M² - 1) (w,t - w_g) ],      β = sqrt(M² - 1)   (Eq. 2)

where ``w_g`` is the vertical (upward, +z) velocity of a gust.  The plate equation (Eq. 1) with
the load taken positive along +z is ``D ∇⁴w + ρ h w,tt = -Δp``; moving the motion-dependent
part to the left-hand side gives::

    D ∇⁴w + ρ h w,tt + (2q/β)(M²-2)/(M²-1) w,t / U + (2q/β) w,x = (2q/β)(M²-2)/(M²-1) w_g / U

so for M > √2 the aerodynamic damping is positive and an upward gust pushes the plate
upwards (the gust makes the air above the plate move away from it: suction on the upper face).
For 1 < M < √2 the factor (M² - 2)/(M² - 1) is negative (a known artefact of first-order piston
theory at low supersonic Mach numbers), so the exact Eq. 6 damping is accepted for M > √2 only
(:func:`damping_factor`).

Nondimensionalisation (Eqs. 3-6)
--------------------------------
With x̄ = x/a, ȳ = y/a, D̄ = D/D_R and unit mass per area, dividing the equation above by
D_R/a⁴ gives, for the FE/Galerkin matrices built on the nondimensional planform,

    (1/ω0²) M̄ Ẅ + (ḡ/ω0) C̄_A Ẇ + (K̄_S + λ̄ K̄_A) W = G,

    ω0 = sqrt(D_R / (ρ h a⁴))                              (Eq. 4)
    λ̄  = 2 q a³ / (β D_R)                                  (Eq. 5)
    ḡ  = sqrt(λ̄ μ / β) (M² - 2)/(M² - 1),  μ = ρ∞ a/(ρ h)  (Eq. 6)

with K̄_A = ∫ Nᵀ ∂N/∂x̄ dĀ and C̄_A = ∫ Nᵀ N dĀ (= M̄ for a plate of uniform mass).  Check of
Eq. 6: the damping coefficient of the nondimensional equation is λ̄ (a/U) (M²-2)/(M²-1), and
ḡ = ω0 λ̄ (a/U) (M²-2)/(M²-1); squaring and using q = ρ∞U²/2 gives ḡ² = (λ̄ μ/β) ((M²-2)/(M²-1))².
For M ≫ 1, ḡ → sqrt(λ̄ μ / M) (the form used in Eq. 13).

Scaling of the nondimensional operators back to SI
--------------------------------------------------
For a dof vector W whose entries are displacements [m] and derivatives of the displacement
with respect to the *nondimensional* coordinates (w,x̄ = a w,x, ...), also in metres, the
physical (force per displacement) matrices are::

    K_S  = (D_R / a²) K̄_S                                   [N/m]
    M    = ρ h a² M̄                                         [kg]
    K_A  = (2 q a / β) K̄_A                                  [N/m]
    C_A  = (2 q a² / (β U)) (M²-2)/(M²-1) C̄_A               [N s/m]

(K_A carries one x-derivative and an area element, hence a¹; C_A no derivative, hence a²;
K_S four derivatives, hence a⁻².)  Dividing all four by D_R/a² recovers the nondimensional
equation with λ̄ and ḡ/ω0 as above.  The nodal force of a uniform gust pressure p_g
(:func:`gust_pressure`) is ``F = a² p_g ∫ N̄ᵀ dĀ`` [N].

The SI values of the groups of a case (D_R, ω0, β, q of λ̄) are methods of
:class:`aerodamage.case.loader.Case`; this module holds the formulas.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from ..checks import allowed_range, fail

__all__ = [
    "beta",
    "damping_factor",
    "dynamic_pressure",
    "gust_pressure",
    "lambda_bar",
]

_SQRT2 = float(np.sqrt(2.0))


def _values(key: str, value: ArrayLike, lo: float | None = None, *, lo_open: bool = False,
            note: str = "") -> np.ndarray:
    """``value`` (a number or an array of them) as a float array of finite entries, each
    ``> lo`` (``lo_open``) or ``>= lo``; else :class:`~aerodamage.checks.InvalidValueError`
    (``<key>: <allowed> <note>, got <the first bad entry>``; ``note`` a unit or a reason)."""
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        fail(key, "a real number or an array of them", value)
    bad = ~np.isfinite(arr)
    if lo is not None:
        bad |= arr <= lo if lo_open else arr < lo
    if np.any(bad):
        allowed = allowed_range(lo, lo_open=lo_open)
        fail(key, f"{allowed} {note}" if note else allowed, float(arr[bad].flat[0]))
    return arr


def _supersonic(mach: ArrayLike) -> np.ndarray:
    return _values("mach", mach, 1.0, lo_open=True, note="(piston theory is supersonic)")


def _out(x: np.ndarray) -> float | np.ndarray:
    return float(x) if np.ndim(x) == 0 else x


def beta(mach: ArrayLike) -> float | np.ndarray:
    """Prandtl-Glauert factor β = sqrt(M² - 1) (supersonic, mach > 1)."""
    m = _supersonic(mach)
    return _out(np.sqrt(m * m - 1.0))


def _mach_factor(m: np.ndarray) -> np.ndarray:
    """(M² - 2)/(M² - 1), the piston-theory damping factor of Eq. 2."""
    return (m * m - 2.0) / (m * m - 1.0)


def lambda_bar(q: ArrayLike, mach: ArrayLike, a: ArrayLike, D_R: ArrayLike) -> float | np.ndarray:
    """Nondimensional dynamic pressure λ̄ = 2 q a³ / (β D_R) (Eq. 5).

    Parameters: ``q`` dynamic pressure [Pa] (>= 0), ``mach`` (> 1), ``a`` chord along the flow
    [m] (> 0), ``D_R`` reference bending stiffness E2 h³ [N m] (> 0).
    """
    q_ = _values("q", q, 0.0, note="Pa")
    b = np.asarray(beta(mach))
    a_ = _values("a", a, 0.0, lo_open=True, note="m")
    d_ = _values("D_R", D_R, 0.0, lo_open=True, note="N m")
    return _out(2.0 * q_ * a_**3 / (b * d_))


def dynamic_pressure(
    lam: ArrayLike, mach: ArrayLike, a: ArrayLike, D_R: ArrayLike
) -> float | np.ndarray:
    """Dynamic pressure q = λ̄ β D_R / (2 a³) [Pa], the inverse of :func:`lambda_bar`."""
    lam_ = _values("lam", lam, 0.0)
    b = np.asarray(beta(mach))
    a_ = _values("a", a, 0.0, lo_open=True, note="m")
    d_ = _values("D_R", D_R, 0.0, lo_open=True, note="N m")
    return _out(lam_ * b * d_ / (2.0 * a_**3))


def damping_factor(mu: ArrayLike, mach: ArrayLike, approx: bool = False) -> float | np.ndarray:
    """ḡ² / λ̄ (Eq. 6), the quantity that :func:`.flutter.flutter_lambda` calls ``mu_over_mach``.

    ``approx=True`` gives μ/M (Eq. 6 for M ≫ 1, ḡ = sqrt(λ̄ μ/M), as in Eq. 13); the exact
    Eq. 6, ḡ = sqrt(λ̄ μ/β) (M² - 2)/(M² - 1), gives (μ/β) ((M² - 2)/(M² - 1))², which requires
    mach > √2 (below it piston theory's damping is negative).  μ = ρ∞ a/(ρ h) is the mass
    ratio (paper, after Eq. 6).
    """
    mu_ = _values("mu", mu, 0.0)
    m = _supersonic(mach)
    if approx:
        return _out(mu_ / m)
    _values("mach", m, _SQRT2, lo_open=True,
            note="(the exact Eq. 6 damping is negative below sqrt(2))")
    return _out(mu_ / np.sqrt(m * m - 1.0) * _mach_factor(m) ** 2)


def gust_pressure(
    q: ArrayLike, mach: ArrayLike, U: ArrayLike, w_g: ArrayLike
) -> float | np.ndarray:
    """Pressure load of a vertical gust, (2q/β)(M²-2)/(M²-1) w_g/U [Pa].

    ``w_g`` is the upward (+z) gust velocity [m/s], ``U`` the flow speed [m/s] (> 0).  The value
    is the load on the plate positive along +z (the negative of the piston-theory overpressure
    on the upper surface): an upward gust pushes the plate up when mach > √2.
    """
    q_ = _values("q", q, 0.0, note="Pa")
    m = _supersonic(mach)
    u_ = _values("U", U, 0.0, lo_open=True, note="m/s")
    wg = _values("w_g", w_g)
    return _out(2.0 * q_ / np.sqrt(m * m - 1.0) * _mach_factor(m) * wg / u_)
