"""Lamina materials and Talreja matrix-cracking damage (Strganac & Kim, Eqs. 16-19, Table 1).

All quantities are SI (Pa, kg/m^3). Imperial values of the paper are converted once, here,
with the exact factors ``PSI`` and ``SLUG_PER_IN4`` (see docs/CONVENTIONS.md).

Damage model
============
A ply with matrix-cracking damage ``xi`` (Talreja's nondimensional crack-density parameter,
xi >= 0) has the engineering constants (paper Eqs. 16-19, *as adopted here*, see below)::

    E1^d   = E1  + 2 xi [C8 + C3 nu12^2 - C16 nu12]                      (16')
    E2^d   = E2  + 2 xi [C3 + C8 nu21^2 - C16 nu21]                      (17')
    nu12^d = nu12 + xi (1 - nu12 nu21) / E2^d * (C16 - 2 C3 nu12)       (18')
    G12^d  = G12 + 2 xi C13                                              (19)

with nu21 = nu12 E2 / E1 and nu12, nu21 of the *undamaged* lamina inside the brackets, and
the constants C3, C8, C13, C16 holding the values printed in the paper's material paragraph
(AS4/3502: C3 = -0.627e6 psi, C8 = -0.329e6 psi, C16 = -0.564e6 psi, C13 = 0).

Why not the equations as printed
--------------------------------
The printed Eqs. (16)-(18) read E1^d = E1 + 2 xi [C3 + C8 nu12^2 - C16 nu12],
E2^d = E2 + 2 xi [C8 + C3 nu21^2 - C16 nu21], nu12^d = nu12 + xi (1 - nu12 nu21)/E2
(C16 - 2 C8 nu12). With the printed constants they give (psi, rounded as in Table 1)::

    xi     E1 [1e6 psi]       E2 [1e6 psi]      nu12
           printed  Table 1   printed  Table 1  printed  Table 1
    0.1    19.70    19.76     1.39     1.33     0.27     0.29
    0.2    19.61    19.71     1.32     1.20     0.25     0.27
    0.3    19.51    19.67     1.26     1.08     0.22     0.25
    0.4    19.41    19.63     1.20     0.96     0.20     0.22

i.e. 12 of the 12 damaged entries are wrong: the fibre modulus would lose 2.0 % and the
transverse modulus only 17.5 % at xi = 0.4, whereas Table 1 (and the text, "the loss of
stiffness ... primarily occurs in the direction normal (the 2 direction) to the fiber") says
0.86 % and 34 %.

Structure of Talreja's model (Talreja 1985, 1986). Talreja's free energy for one family of
cracks adds to the plane-stress stiffness terms linear in the damage variable::

    Q11^d = Q11 + 2 xi c11,   Q22^d = Q22 + 2 xi c22,   Q12^d = Q12 + xi c12,
    Q66^d = Q66 + 2 xi c66.

Linearising E1 = Q11 - Q12^2/Q22, E2 = Q22 - Q12^2/Q11, nu12 = Q12/Q22 in xi (using
Q12/Q22 = nu12, Q12/Q11 = nu21, Q22 = E2/(1 - nu12 nu21)) gives exactly the structure of
Eqs. (16)-(19)::

    E1^d   = E1 + 2 xi [c11 + c22 nu12^2 - c12 nu12]
    E2^d   = E2 + 2 xi [c22 + c11 nu21^2 - c12 nu21]
    nu12^d = nu12 + xi (1 - nu12 nu21)/E2 (c12 - 2 c22 nu12),   G12^d = G12 + 2 xi c66.

So the constant multiplying "1" in E1^d belongs to Q11 (fibre direction), the constant
multiplying "1" in E2^d belongs to Q22 and is also the one multiplying -2 nu12 in the
Poisson equation. The printed equations are internally consistent with this structure
(C3 <-> Q11, C8 <-> Q22, C16 <-> Q12); what is wrong is which *value* goes with which
role. Matrix cracks run parallel to the fibres (crack normals along 2) and open under sigma2,
so the Q22 constant must be the dominant one; with the printed values the fibre-direction
constant (-0.627e6) would be the larger, contradicting both the physics and Table 1. Hence
reading (a): c11 = C8 = -0.329e6 psi, c22 = C3 = -0.627e6 psi, c12 = C16, c66 = C13
(equivalently: the values printed for C3 and C8 are swapped).

Reading (b): in Eq. (18) the denominator is the damaged E2^d. It is the natural partial
non-linear form: the exact nu12^d = Q12^d / Q22^d = nu12 + xi (c12 - 2 c22 nu12) / Q22^d with
Q22^d = E2^d / (1 - nu12^d nu21^d).

Reading (c): nu12, nu21 inside the brackets are the undamaged values.

Variants checked against all 15 entries of Table 1 (printed rounding: E1, E2 to 0.01e6 psi,
nu12 to 0.01; "swap" = reading (a); "Talreja" in the Eq.18-const column = the constant
multiplying -2 nu12 in Eq. (18) is the one multiplying 1 in E2^d, as in the printed Eqs.)::

    constants  nu in    Eq.18   (1-nu12  Eq.18    failing entries
               brackets denom.  nu21)    const
    printed    any      any     any      any      8 to 12 of 15
    swap       undam.   E2      either   Talreja  2 (nu12 at .3 -> .26, .4 -> .25)
    swap       undam.   any     either   other    4 (all four damaged nu12 entries)
    swap       damaged  E2      either   Talreja  3 (E1 .3 -> 19.66, .4 -> 19.61; E2 .4 -> .95)
    swap       damaged  E2      either   other    7
    swap       damaged  E2^d    either   any      7
    swap       undam.   E2^d    undam.   Talreja  0   <- adopted
    swap       undam.   E2^d    damaged  Talreja  0   (indistinguishable at printed rounding)
    swap, exact Q-perturbation (E1 = Q11^d - Q12^d^2/Q22^d, ...)  1 (E1 at .4 -> 19.62)

So the table was computed with the linearised Eqs. (16)-(17) (undamaged nu's in brackets, the
exact non-linear form already misses E1 at xi = 0.4) and with E2^d in Eq. (18). Whether the
(1 - nu12 nu21) factor of Eq. (18) is damaged or undamaged cannot be decided from the table;
the undamaged one is kept, as printed. Adopted values (psi)::

    xi     E1^d        E2^d       nu12^d
    0.1    19.75675e6  1.32705e6  0.28594
    0.2    19.71351e6  1.20409e6  0.26901
    0.3    19.67026e6  1.08114e6  0.24823
    0.4    19.62702e6  0.95819e6  0.22212

Physical range: E1^d, E2^d, G12^d are linear in xi and nu12^d is rational; the model becomes
unphysical at the first xi where E1^d, E2^d or G12^d reach 0, nu12^d becomes negative, or
1 - nu12^d nu21^d reaches 0 (the last is the quadratic E1^d E2^d - (nu12^d E2^d)^2 = 0).
``xi_limit`` returns that first root. For AS4/3502 the binding constraint is nu12^d = 0 at
xi = 0.78319 (E2^d would reach 0 only at xi = 1.1793).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..checks import check_number, fail

__all__ = [
    "PSI",
    "SLUG_PER_IN4",
    "Lamina",
    "DamagedProperties",
    "isotropic",
    "orthotropic",
    "AS4_3502",
    "AS4_3502_STRENGTHS",
    "MATERIALS",
    "STRENGTHS",
    "PlyStrengths",
    "get_material",
    "damaged_properties",
    "damaged_properties_as_printed",
    "xi_limit",
]

#: 1 psi in Pa (lbf / in^2, exact).
PSI: float = 4.4482216152605 / 0.0254**2  # = 6894.757293168361
#: 1 lb s^2 / in^4 (lbf s^2 in^-4, the paper's density unit) in kg/m^3 (exact).
SLUG_PER_IN4: float = 4.4482216152605 / 0.0254**4


@dataclass(frozen=True)
class Lamina:
    """Orthotropic lamina (ply) with Talreja matrix-cracking damage constants.

    Attributes (SI):
        name: label.
        E1, E2: Young's moduli along / across the fibre [Pa], > 0.
        nu12: major Poisson ratio, 0 <= nu12 < sqrt(E1/E2) (so that 1 - nu12 nu21 > 0).
        G12: in-plane shear modulus [Pa], > 0.
        rho: density [kg/m^3], > 0.
        C3, C8, C13, C16: Talreja damage constants [Pa] with the *values* labelled as in the
            paper's material paragraph. In the adopted reading (module docstring) C8 is the
            fibre-direction (Q11) constant, C3 the transverse (Q22, dominant) constant, C16 the
            Q12 constant and C13 the shear constant. All 0 = damage-insensitive.
    """

    name: str
    E1: float
    E2: float
    nu12: float
    G12: float
    rho: float
    C3: float = 0.0
    C8: float = 0.0
    C13: float = 0.0
    C16: float = 0.0

    def __post_init__(self) -> None:
        for field in ("E1", "E2", "G12"):
            value = check_number(field, getattr(self, field), 0.0, lo_open=True, unit="Pa")
            object.__setattr__(self, field, value)
        object.__setattr__(self, "rho", check_number("rho", self.rho, 0.0, lo_open=True,
                                                     unit="kg/m^3"))
        for field in ("C3", "C8", "C13", "C16"):
            object.__setattr__(self, field, check_number(field, getattr(self, field), unit="Pa"))
        nu12 = check_number("nu12", self.nu12)
        nu_max = math.sqrt(self.E1 / self.E2)
        if not 0.0 <= nu12 < nu_max:
            fail("nu12", f"a number in [0, sqrt(E1/E2)) = [0, {nu_max:.6g})", nu12)
        object.__setattr__(self, "nu12", nu12)

    @property
    def nu21(self) -> float:
        """Minor Poisson ratio nu21 = nu12 E2 / E1 (undamaged)."""
        return self.nu12 * self.E2 / self.E1

    @property
    def is_damageable(self) -> bool:
        """True if any damage constant is non-zero."""
        return any(c != 0.0 for c in (self.C3, self.C8, self.C13, self.C16))


def isotropic(name: str, E: float, nu: float, rho: float) -> Lamina:
    """Isotropic, damage-insensitive lamina: E1 = E2 = E, G12 = E / (2 (1 + nu))."""
    return Lamina(name=name, E1=E, E2=E, nu12=nu, G12=E / (2.0 * (1.0 + nu)), rho=rho)


def orthotropic(
    name: str,
    E1: float,
    E2: float,
    nu12: float,
    G12: float,
    rho: float,
    C3: float = 0.0,
    C8: float = 0.0,
    C13: float = 0.0,
    C16: float = 0.0,
) -> Lamina:
    """Orthotropic lamina from SI engineering constants (and optional damage constants, Pa)."""
    return Lamina(name, E1, E2, nu12, G12, rho, C3=C3, C8=C8, C13=C13, C16=C16)


#: AS4/3502 graphite/epoxy of the paper (Table 1 at xi = 0 and the material paragraph), SI.
AS4_3502: Lamina = Lamina(
    name="AS4/3502",
    E1=19.80e6 * PSI,
    E2=1.45e6 * PSI,
    nu12=0.30,
    G12=0.7e6 * PSI,
    rho=1.4488e-4 * SLUG_PER_IN4,
    C3=-0.627e6 * PSI,
    C8=-0.329e6 * PSI,
    C13=0.0,
    C16=-0.564e6 * PSI,
)

#: Registry of preset materials by name.
MATERIALS: dict[str, Lamina] = {AS4_3502.name: AS4_3502}


@dataclass(frozen=True)
class PlyStrengths:
    """Static strengths of an undamaged unidirectional ply in its material axes [Pa], all
    > 0 (compressive strengths as positive numbers): X_T / X_C along the fibres in tension /
    compression, Y_T / Y_C across them, S in-plane shear. They feed the ply-strength
    failure mode (``kernels/failure.py``: Hashin 1980, with Y_T and S degraded by the
    matrix-cracking damage)."""

    X_T: float
    X_C: float
    Y_T: float
    Y_C: float
    S: float

    def __post_init__(self) -> None:
        for field in ("X_T", "X_C", "Y_T", "Y_C", "S"):
            value = check_number(field, getattr(self, field), 0.0, lo_open=True, unit="Pa")
            object.__setattr__(self, field, value)


#: Published static strengths of AS4/3502 unidirectional tape (room temperature, dry):
#: X_T = 258 ksi, X_C = 204 ksi, Y_T = 7.76 ksi, Y_C = 34.6 ksi, S = 14.8 ksi, the
#: MIL-HDBK-17 lamina values of AS4/3502 (docs/verification.md, "Ply strengths", gives the
#: provenance and the cross-check against Daniel & Ishai's AS4/3501-6), converted with the
#: exact PSI: 1779 / 1407 / 53.5 / 238.6 / 102.0 MPa.
AS4_3502_STRENGTHS: PlyStrengths = PlyStrengths(
    X_T=258.0e3 * PSI,
    X_C=204.0e3 * PSI,
    Y_T=7.76e3 * PSI,
    Y_C=34.6e3 * PSI,
    S=14.8e3 * PSI,
)

#: Published ply strengths of the preset materials, by the preset's name.
STRENGTHS: dict[str, PlyStrengths] = {AS4_3502.name: AS4_3502_STRENGTHS}


def get_material(name: str) -> Lamina:
    """Preset lamina by name (exact, else case-insensitive).

    Raises:
        InvalidValueError (a ValueError) ``material: one of <known names>, got <name>``.
    """
    if name in MATERIALS:
        return MATERIALS[name]
    for key, value in MATERIALS.items():
        if key.lower() == str(name).lower():
            return value
    fail("material", "one of " + ", ".join(repr(k) for k in sorted(MATERIALS))
         + " (case-insensitive)", name)


@dataclass(frozen=True)
class DamagedProperties:
    """Damaged engineering constants, each an array with the shape of ``xi``.

    For a scalar ``xi`` the fields are numpy float64 scalars (0-d results).

    Attributes: E1, E2, G12 [Pa], nu12 [-].
    """

    E1: NDArray[np.float64]
    E2: NDArray[np.float64]
    nu12: NDArray[np.float64]
    G12: NDArray[np.float64]

    @property
    def nu21(self) -> NDArray[np.float64]:
        """Damaged minor Poisson ratio nu12^d E2^d / E1^d."""
        return self.nu12 * self.E2 / self.E1


def _coefficients(lam: Lamina) -> tuple[float, float, float, float]:
    """Slopes of the adopted Eqs. (16')-(19): E1^d = E1 + 2 xi a1, E2^d = E2 + 2 xi a2,
    nu12^d = nu12 + xi k / E2^d, G12^d = G12 + 2 xi C13. Returns (a1, a2, k, C13)."""
    c11, c22, c12 = lam.C8, lam.C3, lam.C16  # reading (a): printed C3/C8 values swapped
    nu12, nu21 = lam.nu12, lam.nu21
    a1 = c11 + c22 * nu12**2 - c12 * nu12
    a2 = c22 + c11 * nu21**2 - c12 * nu21
    k = (1.0 - nu12 * nu21) * (c12 - 2.0 * c22 * nu12)
    return a1, a2, k, lam.C13


def _evaluate(lam: Lamina, xi: NDArray[np.float64]) -> DamagedProperties:
    a1, a2, k, c66 = _coefficients(lam)
    E1d = lam.E1 + 2.0 * xi * a1
    E2d = lam.E2 + 2.0 * xi * a2
    with np.errstate(divide="ignore", invalid="ignore"):
        nu12d = lam.nu12 + xi * k / E2d  # reading (b): damaged E2 in Eq. (18)
    G12d = lam.G12 + 2.0 * xi * c66
    return DamagedProperties(E1=E1d, E2=E2d, nu12=nu12d, G12=G12d)


def _is_physical(lam: Lamina, xi: float) -> bool:
    p = _evaluate(lam, np.asarray(xi, dtype=float))
    if not (p.E1 > 0.0 and p.E2 > 0.0 and p.G12 > 0.0 and p.nu12 >= 0.0):
        return False
    return bool(1.0 - p.nu12 * p.nu21 > 0.0)


@functools.lru_cache(maxsize=64)
def xi_limit(lamina: Lamina) -> float:
    """Supremum of the physical damage range [0, xi_limit) of the adopted model.

    Physical means E1^d, E2^d, G12^d > 0, nu12^d >= 0 and 1 - nu12^d nu21^d > 0. The
    boundaries are roots of polynomials in xi (closed form): E1^d, E2^d, G12^d and
    N = nu12^d E2^d are linear, E1^d E2^d - N^2 is quadratic. Returns ``math.inf`` for a
    lamina that never becomes unphysical (e.g. all damage constants zero). Cached.
    AS4/3502: 0.78319 (nu12^d -> 0).
    """
    a1, a2, k, c66 = _coefficients(lamina)
    n1 = 2.0 * lamina.nu12 * a2 + k  # N(xi) = nu12 E2 + n1 xi
    n0 = lamina.nu12 * lamina.E2
    polys = [
        [2.0 * a1, lamina.E1],
        [2.0 * a2, lamina.E2],
        [2.0 * c66, lamina.G12],
        [n1, n0],
        np.polysub(
            np.polymul([2.0 * a1, lamina.E1], [2.0 * a2, lamina.E2]),
            np.polymul([n1, n0], [n1, n0]),
        ),
    ]
    roots: set[float] = set()
    for p in polys:
        p = np.trim_zeros(np.asarray(p, dtype=float), "f")
        if p.size < 2:
            continue
        for r in np.roots(p):
            if abs(r.imag) <= 1e-12 * max(1.0, abs(r.real)) and r.real > 0.0:
                roots.add(float(r.real))
    candidates = sorted(roots)
    for i, r in enumerate(candidates):
        nxt = candidates[i + 1] if i + 1 < len(candidates) else 2.0 * r + 1.0
        if not _is_physical(lamina, 0.5 * (r + nxt)):
            return r
    return math.inf


def _as_xi(xi: ArrayLike, lamina: Lamina, limit: float) -> NDArray[np.float64]:
    """``xi`` as a float array with every entry in [0, limit), else InvalidValueError."""
    try:
        arr = np.asarray(xi, dtype=float)
    except (TypeError, ValueError):
        fail("xi", "an array of real numbers", xi)
    bad = ~np.isfinite(arr) | (arr < 0.0)
    if limit != math.inf:
        bad |= arr >= limit
    if np.any(bad):
        if limit == math.inf:
            allowed = "a finite number >= 0"
        else:
            allowed = (f"a number in [0, xi_limit) = [0, {limit:.6g}) for {lamina.name} "
                       "(its damaged properties are unphysical beyond xi_limit)")
        fail("xi", allowed, float(arr[bad].flat[0]))
    return arr


def damaged_properties(lamina: Lamina, xi: ArrayLike) -> DamagedProperties:
    """Damaged lamina constants, adopted reading of paper Eqs. (16)-(19) (module docstring).

    Args:
        lamina: undamaged lamina.
        xi: damage parameter, any shape (scalar -> 0-d arrays); 0 <= xi < xi_limit(lamina).

    Returns:
        DamagedProperties with E1, E2, G12 [Pa] and nu12, each of the shape of ``xi``.
        Reproduces Table 1 of the paper for AS4/3502 to its printed rounding.

    Raises:
        InvalidValueError (a ValueError): if any xi is negative, non-finite or
        >= xi_limit(lamina), ``xi: a number in [0, xi_limit) = [0, 0.783193) ..., got 0.9``.
    """
    return _evaluate(lamina, _as_xi(xi, lamina, xi_limit(lamina)))


def damaged_properties_as_printed(lamina: Lamina, xi: ArrayLike) -> DamagedProperties:
    """Paper Eqs. (16)-(19) evaluated literally as printed (for reference only).

    E1^d = E1 + 2 xi [C3 + C8 nu12^2 - C16 nu12], E2^d = E2 + 2 xi [C8 + C3 nu21^2 - C16 nu21],
    nu12^d = nu12 + xi (1 - nu12 nu21)/E2 (C16 - 2 C8 nu12), G12^d = G12 + 2 xi C13.
    Does NOT reproduce Table 1 with the printed constants (module docstring). No physical
    range check besides xi finite and >= 0.
    """
    arr = _as_xi(xi, lamina, math.inf)
    nu12, nu21 = lamina.nu12, lamina.nu21
    c3, c8, c13, c16 = lamina.C3, lamina.C8, lamina.C13, lamina.C16
    E1d = lamina.E1 + 2.0 * arr * (c3 + c8 * nu12**2 - c16 * nu12)
    E2d = lamina.E2 + 2.0 * arr * (c8 + c3 * nu21**2 - c16 * nu21)
    nu12d = nu12 + arr * (1.0 - nu12 * nu21) / lamina.E2 * (c16 - 2.0 * c8 * nu12)
    G12d = lamina.G12 + 2.0 * arr * c13
    return DamagedProperties(E1=E1d, E2=E2d, nu12=nu12d, G12=G12d)
