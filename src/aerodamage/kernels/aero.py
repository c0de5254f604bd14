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
theory at low supersonic Mach numbers); :func:`g_bar` returns the signed value.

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

    K_S  = (D_R / a²) K̄_S                                   [N/m]    structural_stiffness_scale
    M    = ρ h a² M̄                                         [kg]     mass_scale
    K_A  = (2 q a / β) K̄_A                                  [N/m]    aero_stiffness_scale
    C_A  = (2 q a² / (β U)) (M²-2)/(M²-1) C̄_A               [N s/m]  aero_damping_scale

(K_A carries one x-derivative and an area element, hence a¹; C_A no derivative, hence a²;
K_S four derivatives, hence a⁻².)  Dividing all four by D_R/a² recovers the nondimensional
equation with λ̄ and ḡ/ω0 as above.  The nodal force of a uniform gust pressure p_g
(:func:`gust_pressure`) is ``F = a² p_g ∫ N̄ᵀ dĀ`` [N].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "FlowState",
    "aero_damping_scale",
    "aero_stiffness_scale",
    "beta",
    "damping_factor",
    "damping_factor_from_mu_over_mach",
    "dynamic_pressure",
    "g_bar",
    "gust_pressure",
    "lambda_bar",
    "mass_ratio",
    "mass_scale",
    "omega0",
    "structural_stiffness_scale",
]

_SQRT2 = float(np.sqrt(2.0))


def _as_array(name: str, value: ArrayLike) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name} = {value!r} is not a real number (or array of them)") from exc
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} = {value!r} is out of range: {name} must be finite")
    return arr


def _check(name: str, value: ArrayLike, ok: np.ndarray | bool, requirement: str) -> None:
    if not np.all(ok):
        arr = np.asarray(value, dtype=float)
        bad = arr if arr.ndim == 0 else arr[~np.asarray(ok, dtype=bool)].flat[0]
        raise ValueError(f"{name} = {float(bad):g} is out of range: {requirement}")


def _positive(name: str, value: ArrayLike, what: str = "") -> np.ndarray:
    arr = _as_array(name, value)
    _check(name, arr, arr > 0, f"{what or name} must be > 0")
    return arr


def _nonnegative(name: str, value: ArrayLike, what: str = "") -> np.ndarray:
    arr = _as_array(name, value)
    _check(name, arr, arr >= 0, f"{what or name} must be >= 0")
    return arr


def _supersonic(mach: ArrayLike) -> np.ndarray:
    arr = _as_array("mach", mach)
    _check("mach", arr, arr > 1, "piston theory needs mach > 1")
    return arr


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
    q_ = _nonnegative("q", q, "the dynamic pressure q")
    b = np.asarray(beta(mach))
    a_ = _positive("a", a, "the chord a")
    d_ = _positive("D_R", D_R, "the reference stiffness D_R")
    return _out(2.0 * q_ * a_**3 / (b * d_))


def dynamic_pressure(
    lam: ArrayLike, mach: ArrayLike, a: ArrayLike, D_R: ArrayLike
) -> float | np.ndarray:
    """Dynamic pressure q = λ̄ β D_R / (2 a³) [Pa], the inverse of :func:`lambda_bar`."""
    lam_ = _nonnegative("lam", lam, "the nondimensional dynamic pressure lam")
    b = np.asarray(beta(mach))
    a_ = _positive("a", a, "the chord a")
    d_ = _positive("D_R", D_R, "the reference stiffness D_R")
    return _out(lam_ * b * d_ / (2.0 * a_**3))


def omega0(D_R: ArrayLike, rho: ArrayLike, h: ArrayLike, a: ArrayLike) -> float | np.ndarray:
    """Reference frequency ω0 = sqrt(D_R / (ρ h a⁴)) [rad/s] (Eq. 4).

    ``rho`` is the plate material density [kg/m³], ``h`` the total thickness [m].
    """
    d_ = _positive("D_R", D_R, "the reference stiffness D_R")
    r_ = _positive("rho", rho, "the plate density rho")
    h_ = _positive("h", h, "the thickness h")
    a_ = _positive("a", a, "the chord a")
    return _out(np.sqrt(d_ / (r_ * h_ * a_**4)))


def mass_ratio(
    rho_inf: ArrayLike, a: ArrayLike, rho: ArrayLike, h: ArrayLike
) -> float | np.ndarray:
    """Mass ratio μ = ρ∞ a / (ρ h) (paper, after Eq. 6)."""
    ri = _nonnegative("rho_inf", rho_inf, "the air density rho_inf")
    a_ = _positive("a", a, "the chord a")
    r_ = _positive("rho", rho, "the plate density rho")
    h_ = _positive("h", h, "the thickness h")
    return _out(ri * a_ / (r_ * h_))


def g_bar(
    lam: ArrayLike, mu: ArrayLike, mach: ArrayLike, approx: bool = False
) -> float | np.ndarray:
    """Aerodynamic damping parameter ḡ (Eq. 6).

    Exact form ``sqrt(λ̄ μ / β) (M² - 2)/(M² - 1)`` (negative for 1 < M < √2, where first-order
    piston theory predicts negative damping), or ``sqrt(λ̄ μ / M)`` when ``approx`` (M ≫ 1, the
    form behind Eq. 13).
    """
    lam_ = _nonnegative("lam", lam, "the nondimensional dynamic pressure lam")
    mu_ = _nonnegative("mu", mu, "the mass ratio mu")
    m = _supersonic(mach)
    if approx:
        return _out(np.sqrt(lam_ * mu_ / m))
    b = np.sqrt(m * m - 1.0)
    return _out(np.sqrt(lam_ * mu_ / b) * _mach_factor(m))


def damping_factor(mu: ArrayLike, mach: ArrayLike, approx: bool = False) -> float | np.ndarray:
    """ḡ² / λ̄, the quantity that :func:`aerodamage.flutter.flutter_lambda` calls ``mu_over_mach``.

    ``approx=True`` gives μ/M (Eq. 6 for M ≫ 1, as in Eq. 13); the exact Eq. 6 gives
    (μ/β) ((M² - 2)/(M² - 1))², which requires mach > √2 (below it ḡ < 0, see :func:`g_bar`).
    """
    mu_ = _nonnegative("mu", mu, "the mass ratio mu")
    m = _supersonic(mach)
    if approx:
        return _out(mu_ / m)
    _check("mach", m, m > _SQRT2, "the exact Eq. 6 damping is negative unless mach > sqrt(2)")
    return _out(mu_ / np.sqrt(m * m - 1.0) * _mach_factor(m) ** 2)


def damping_factor_from_mu_over_mach(
    mu_over_mach: ArrayLike, mach: ArrayLike, approx: bool = False
) -> float | np.ndarray:
    """ḡ²/λ̄ from the paper's damping parameter μ/M∞ (as used in Eq. 13 and the inputs).

    ``approx=True`` returns μ/M itself (ḡ = sqrt(λ̄ μ/M)); otherwise the exact Eq. 6 with
    μ = (μ/M) M: (μ/M) (M/β) ((M² - 2)/(M² - 1))² (mach > √2).  Pass the result as
    ``mu_over_mach`` to :func:`aerodamage.flutter.flutter_lambda`.
    """
    mm = _nonnegative("mu_over_mach", mu_over_mach, "the damping parameter mu_over_mach")
    m = _supersonic(mach)
    return damping_factor(mm * m, m, approx=approx)


def gust_pressure(
    q: ArrayLike, mach: ArrayLike, U: ArrayLike, w_g: ArrayLike
) -> float | np.ndarray:
    """Pressure load of a vertical gust, (2q/β)(M²-2)/(M²-1) w_g/U [Pa].

    ``w_g`` is the upward (+z) gust velocity [m/s], ``U`` the flow speed [m/s] (> 0).  The value
    is the load on the plate positive along +z (the negative of the piston-theory overpressure
    on the upper surface): an upward gust pushes the plate up when mach > √2.
    """
    q_ = _nonnegative("q", q, "the dynamic pressure q")
    m = _supersonic(mach)
    u_ = _positive("U", U, "the flow speed U")
    wg = _as_array("w_g", w_g)
    return _out(2.0 * q_ / np.sqrt(m * m - 1.0) * _mach_factor(m) * wg / u_)


def aero_stiffness_scale(q: ArrayLike, mach: ArrayLike, a: ArrayLike) -> float | np.ndarray:
    """Factor 2 q a / β [N/m] turning K̄_A into the physical aerodynamic stiffness."""
    q_ = _nonnegative("q", q, "the dynamic pressure q")
    b = np.asarray(beta(mach))
    a_ = _positive("a", a, "the chord a")
    return _out(2.0 * q_ * a_ / b)


def aero_damping_scale(
    q: ArrayLike, mach: ArrayLike, U: ArrayLike, a: ArrayLike
) -> float | np.ndarray:
    """Factor (2 q a² / (β U)) (M²-2)/(M²-1) [N s/m] turning C̄_A into physical damping."""
    q_ = _nonnegative("q", q, "the dynamic pressure q")
    m = _supersonic(mach)
    u_ = _positive("U", U, "the flow speed U")
    a_ = _positive("a", a, "the chord a")
    return _out(2.0 * q_ * a_**2 / (np.sqrt(m * m - 1.0) * u_) * _mach_factor(m))


def structural_stiffness_scale(D_R: ArrayLike, a: ArrayLike) -> float | np.ndarray:
    """Factor D_R / a² [N/m] turning K̄_S into the physical structural stiffness."""
    d_ = _positive("D_R", D_R, "the reference stiffness D_R")
    a_ = _positive("a", a, "the chord a")
    return _out(d_ / a_**2)


def mass_scale(rho: ArrayLike, h: ArrayLike, a: ArrayLike) -> float | np.ndarray:
    """Factor ρ h a² [kg] turning M̄ (unit mass per area) into the physical mass matrix."""
    r_ = _positive("rho", rho, "the plate density rho")
    h_ = _positive("h", h, "the thickness h")
    a_ = _positive("a", a, "the chord a")
    return _out(r_ * h_ * a_**2)


@dataclass(frozen=True)
class FlowState:
    """Free-stream state in SI units, checked for consistency on construction.

    Attributes: ``q`` dynamic pressure [Pa], ``mach``, ``U`` flow speed [m/s], ``rho_inf`` air
    density [kg/m³], ``speed_of_sound`` [m/s].  Requires U = mach * speed_of_sound and
    q = ρ∞ U² / 2 (relative tolerance 1e-9).  Use :meth:`from_q_mach` or
    :meth:`from_density_velocity` rather than giving all five values.
    """

    q: float
    mach: float
    U: float
    rho_inf: float
    speed_of_sound: float

    def __post_init__(self) -> None:
        for name in ("q", "mach", "U", "rho_inf", "speed_of_sound"):
            value = _as_array(name, getattr(self, name))
            if value.ndim != 0:
                raise ValueError(f"{name} = {getattr(self, name)!r} must be a scalar")
            _check(name, value, value > 0, f"{name} must be > 0")
            object.__setattr__(self, name, float(value))
        rtol = 1e-9
        if abs(self.U - self.mach * self.speed_of_sound) > rtol * self.U:
            raise ValueError(
                f"U = {self.U:g} is inconsistent: U must equal mach * speed_of_sound = "
                f"{self.mach * self.speed_of_sound:g}"
            )
        q_expected = 0.5 * self.rho_inf * self.U**2
        if abs(self.q - q_expected) > rtol * self.q:
            raise ValueError(
                f"q = {self.q:g} is inconsistent: q must equal rho_inf * U**2 / 2 = {q_expected:g}"
            )

    @classmethod
    def from_q_mach(cls, q: float, mach: float, speed_of_sound: float) -> FlowState:
        """State from dynamic pressure [Pa], Mach number and speed of sound [m/s]."""
        q_ = float(_positive("q", q, "the dynamic pressure q"))
        m = float(_positive("mach", mach))
        c = float(_positive("speed_of_sound", speed_of_sound))
        u = m * c
        return cls(q=q_, mach=m, U=u, rho_inf=2.0 * q_ / u**2, speed_of_sound=c)

    @classmethod
    def from_density_velocity(cls, rho_inf: float, U: float, speed_of_sound: float) -> FlowState:
        """State from air density [kg/m³], flow speed [m/s] and speed of sound [m/s]."""
        r = float(_positive("rho_inf", rho_inf, "the air density rho_inf"))
        u = float(_positive("U", U, "the flow speed U"))
        c = float(_positive("speed_of_sound", speed_of_sound))
        return cls(q=0.5 * r * u**2, mach=u / c, U=u, rho_inf=r, speed_of_sound=c)

    @property
    def beta(self) -> float:
        """β = sqrt(M² - 1); raises ValueError if the flow is not supersonic."""
        return float(beta(self.mach))

    def lambda_bar(self, a: float, D_R: float) -> float:
        """λ̄ of this flow for chord ``a`` [m] and reference stiffness ``D_R`` [N m] (Eq. 5)."""
        return float(lambda_bar(self.q, self.mach, a, D_R))

    def mass_ratio(self, a: float, rho: float, h: float) -> float:
        """μ = ρ∞ a / (ρ h) for a plate of density ``rho`` and thickness ``h``."""
        return float(mass_ratio(self.rho_inf, a, rho, h))

    def g_bar(self, a: float, D_R: float, rho: float, h: float, approx: bool = False) -> float:
        """ḡ of Eq. 6 for this flow and plate."""
        lam = self.lambda_bar(a, D_R)
        return float(g_bar(lam, self.mass_ratio(a, rho, h), self.mach, approx=approx))

    def gust_pressure(self, w_g: ArrayLike) -> float | np.ndarray:
        """Gust load [Pa] along +z for an upward gust velocity ``w_g`` [m/s]."""
        return gust_pressure(self.q, self.mach, self.U, w_g)
