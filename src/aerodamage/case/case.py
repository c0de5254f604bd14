"""The analysis case as frozen dataclasses, and the quantities derived from it (Eqs. 4-6).

A :class:`Case` says everything the physics needs: planform, layup, lamina, edge
conditions, the aerodynamic parameters, the mesh, the initial damage, the growth law, the
periodic gust and the failure criteria. It is built, validated, from a TOML case file by
:func:`aerodamage.case.loader.case_from_dict` (the keys are those of
:mod:`aerodamage.case.schema`), so the physics can assume valid values. Units are SI:
lengths in m, moduli in Pa, density in kg/m^3, angles in degrees.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

from ..checks import InvalidValueError, check_number
from ..kernels import aero
from ..kernels.damage import DamageLaw
from ..kernels.failure import FailureCriteria
from ..kernels.gust import Gust
from ..kernels.laminate import Layup
from ..kernels.materials import Lamina, xi_limit

__all__ = ["Aero", "Case", "CaseError", "Geometry", "MeshSpec", "check_xi_uniform"]


class CaseError(InvalidValueError):
    """An invalid case file or case value: ``<key>: <what is allowed>, got <value>``.

    ``key`` is the case-file key (``section.key``; ``case`` for the file itself). A subclass
    of :class:`aerodamage.checks.InvalidValueError`, so a front end that catches that (the
    CLI) also catches every case error.
    """

    @classmethod
    def of(cls, exc: InvalidValueError, key: str | None = None) -> CaseError:
        """``exc`` as a CaseError (under the case-file key ``key`` if given)."""
        return cls(exc.key if key is None else key, exc.allowed, exc.value)


@dataclass(frozen=True)
class Geometry:
    """Planform. ``chord`` is the reference length a of Eqs. 4-6 (along the flow, x) [m];
    ``span`` is the plate's extent along y [m] (equal to the chord for the 2-D panel, which
    does not use it)."""

    model: str
    chord: float
    span: float

    @property
    def aspect(self) -> float:
        """Span/chord ratio b/a: the extent of the nondimensional planform along y."""
        return self.span / self.chord


@dataclass(frozen=True)
class Aero:
    """Piston-theory parameters.

    ``mach`` enters β = sqrt(M² - 1) (Eq. 5) and the SI conversions; ``mu_over_mach`` is the
    aerodynamic damping parameter μ/M∞ of Eqs. 6 and 13; ``damping_form`` selects
    ḡ = sqrt(λ̄ μ/M) ("high-mach", the paper's form used in Eq. 13) or the full Eq. 6
    ("exact"); ``flow_angle_deg`` is the flow direction in the plate plane measured from x.
    """

    mach: float
    mu_over_mach: float
    flow_angle_deg: float = 0.0
    damping_form: str = "high-mach"


@dataclass(frozen=True)
class MeshSpec:
    """Finite-element mesh (elements along x and y) and modal basis sizes: ``n_modes`` for
    the flutter analysis, ``n_modes_dynamics`` for the time response and damage evolution."""

    nx: int
    ny: int
    n_modes: int
    n_modes_dynamics: int = 16


def check_xi_uniform(xi: Any, lamina: Lamina) -> float:
    """A uniform damage state ξ as a float in [0, xi_limit(lamina)), else
    :class:`CaseError` naming ``damage.xi_uniform`` (beyond xi_limit the damaged lamina is
    unphysical, ``materials.xi_limit``)."""
    lim = xi_limit(lamina)
    hi = None if math.isinf(lim) else lim
    try:
        return check_number("damage.xi_uniform", xi, 0.0, hi, hi_open=True)
    except InvalidValueError as exc:
        why = "" if hi is None else f" (below the xi limit of {lamina.name})"
        raise CaseError(exc.key, exc.allowed + why, exc.value) from None


@dataclass(frozen=True)
class Case:
    """A complete, validated analysis case."""

    name: str
    description: str
    geometry: Geometry
    layup: Layup
    material: Lamina
    edges: tuple[tuple[str, str], ...]
    aero: Aero
    mesh: MeshSpec
    xi_uniform: float = 0.0
    damage_law: DamageLaw = field(default_factory=DamageLaw)
    gust: Gust = field(default_factory=Gust)
    failure: FailureCriteria = field(default_factory=FailureCriteria)
    source: str = field(default="", compare=False)

    # ------------------------------------------------------------ derived quantities
    # The nondimensional groups of Eqs. 4-6, written once. Units: SI.
    @property
    def reference_stiffness(self) -> float:
        """D_R = E2 h³ [N m] (Eq. 4): the *undamaged* transverse modulus E2 of the lamina and
        the laminate thickness h; held fixed as the damage grows."""
        return float(self.material.E2 * self.layup.thickness**3)

    @property
    def mass_per_area(self) -> float:
        """ρ h [kg/m²] of the laminate."""
        return float(self.material.rho * self.layup.thickness)

    @property
    def omega0(self) -> float:
        """ω0 = sqrt(D_R / (ρ h a⁴)) [rad/s] (Eq. 4), the reference frequency."""
        return float(math.sqrt(self.reference_stiffness
                               / (self.mass_per_area * self.geometry.chord**4)))

    @property
    def beta(self) -> float:
        """β = sqrt(M² - 1) (Eq. 5)."""
        return math.sqrt(self.aero.mach**2 - 1.0)

    @property
    def mass_ratio(self) -> float:
        """μ = (μ/M) M (Eq. 6) of the case's ``aero.mu_over_mach`` and Mach number."""
        return self.aero.mu_over_mach * self.aero.mach

    @property
    def air_density(self) -> float:
        """ρ∞ = μ ρ h / a [kg/m³]: Eq. 6's μ = ρ∞ a / (ρ h) solved for the free-stream
        density."""
        return self.aero.mu_over_mach * self.aero.mach * self.mass_per_area / self.geometry.chord

    def flow_speed(self, q: float) -> float:
        """U∞ = sqrt(2 q / ρ∞) [m/s] at the dynamic pressure ``q`` [Pa] (inf when ρ∞ = 0)."""
        rho = self.air_density
        return math.sqrt(2.0 * q / rho) if rho > 0.0 else math.inf

    def lambda_of_q(self, q: float) -> float:
        """λ̄ = 2 q a³ / (β D_R) (Eq. 5) of a dynamic pressure ``q`` [Pa]."""
        return float(aero.lambda_bar(q, self.aero.mach, self.geometry.chord,
                                     self.reference_stiffness))

    def q_of_lambda(self, lam: float) -> float:
        """The dynamic pressure q [Pa] of λ̄ = ``lam`` (Eq. 5 solved for q)."""
        return float(aero.dynamic_pressure(lam, self.aero.mach, self.geometry.chord,
                                           self.reference_stiffness))

    @property
    def edge_map(self) -> dict[str, str]:
        """Edge conditions as a dict, e.g. ``{"x0": "free", "y0": "clamped", ...}``."""
        return dict(self.edges)

    def with_uniform_damage(self, xi: float) -> Case:
        """The same case with a uniform damage state ξ in every ply and element
        (:class:`CaseError` unless 0 <= ξ < the lamina's xi_limit)."""
        return replace(self, xi_uniform=check_xi_uniform(xi, self.material))
