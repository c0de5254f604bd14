"""Flutter analysis of a case at one damage state: the Table 2 quantities in nondimensional
and SI form (paper Eqs. 4-13), and the warm-started λ̄_FL estimate that follows a damage
field as it grows.

* :func:`flutter_summary` — the case's flutter analysis (what ``aerodamage flutter`` prints):
  the lowest ``mesh.n_modes`` in-vacuo modes of the damaged plate, λ̄_CR (coalescence or
  divergence of Eq. 7) and λ̄_FL (Eqs. 12-13 with the case's ḡ²/λ̄), and their SI values
  (:func:`to_physical`).
* :func:`flutter_estimate` — λ̄_FL alone on the same ``mesh.n_modes`` basis; given the
  estimate of a previous, nearby damage state it carries that basis over with one step of
  subspace iteration (:func:`.modal.refine_basis`) instead of a new eigensolution. Without a
  previous estimate it is exactly the ``lambda_fl`` of :func:`flutter_summary`. The
  time-domain :class:`.simulator.Simulator` (the FMU) uses it, so that the FMU and the CLI
  give one λ̄_FL per case.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..case.loader import Case
from ..checks import check_number
from ..kernels import flutter, modal
from ..model.assembly import (
    Model,
    damping_per_lambda,
    flutter_basis_size,
    reduced_system,
    structural_stiffness,
)

__all__ = [
    "FlutterEstimate",
    "FlutterSummary",
    "PhysicalFlutterPoint",
    "flutter_estimate",
    "flutter_summary",
    "to_physical",
]

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class PhysicalFlutterPoint:
    """Flutter point in SI units: ``q`` [Pa], ``frequency`` [Hz], ``omega`` and ``omega0``
    [rad/s]."""

    q: float
    frequency: float
    omega: float
    omega0: float


def to_physical(case: Case, lam: float, omega_bar: float) -> PhysicalFlutterPoint:
    """Dynamic pressure [Pa] and frequency [Hz] of the nondimensional flutter point
    (λ̄ = ``lam``, ω̄ = ω/ω0 = ``omega_bar`` >= 0) of ``case``.

    q = λ̄ β D_R / (2 a³) (Eq. 5, :meth:`Case.q_of_lambda`); f = ω0 ω̄ / (2π) with
    ω0 = sqrt(D_R/(ρ h a⁴)) (Eq. 4, :attr:`Case.omega0`). For a neutral root of Eq. 7,
    ω̄ = sqrt(κ_R) (Eq. 10).
    """
    omega_bar = check_number("omega_bar", omega_bar, 0.0)
    w0 = case.omega0
    omega = w0 * omega_bar
    return PhysicalFlutterPoint(q=case.q_of_lambda(lam), frequency=omega / (2 * math.pi),
                                omega=omega, omega0=w0)


@dataclass(frozen=True)
class FlutterSummary:
    """Flutter characteristics of one damage state (Table 2 quantities and their SI values).

    lambda_cr, kappa_cr : coalescence (or divergence) λ̄_CR and κ_R there (Eq. 7).
    lambda_fl, kappa_fl, kappa_fl_imag : zero-damping λ̄_FL (Eqs. 12-13 solved implicitly
        with the case's μ/M) and κ_R, κ_I of the fluttering mode there.
    omega_bar_fl : flutter frequency ω/ω0 from the quadratic eigenproblem.
    q_flutter_pa, flutter_frequency_hz : the flutter point in SI (Mach of the case).
    locus_lambda (n_lam,), locus_kappa (n_lam, n_branch) complex : tracked root locus (or None).
    """

    lambda_cr: float
    kappa_cr: float
    kind_cr: str
    lambda_fl: float
    kappa_fl: float
    kappa_fl_imag: float
    omega_bar_fl: float
    q_flutter_pa: float
    flutter_frequency_hz: float
    q_critical_pa: float
    mu_over_mach: float
    n_modes: int
    locus_lambda: FloatArray | None = None
    locus_kappa: NDArray[np.complex128] | None = None

    def as_dict(self) -> dict[str, float | int | str]:
        """The scalar results (the CLI's JSON keys)."""
        return {
            "lambda_cr": self.lambda_cr, "kappa_cr": self.kappa_cr, "kind_cr": self.kind_cr,
            "lambda_fl": self.lambda_fl, "kappa_fl": self.kappa_fl,
            "kappa_fl_imag": self.kappa_fl_imag, "omega_bar_fl": self.omega_bar_fl,
            "q_flutter_pa": self.q_flutter_pa, "flutter_frequency_hz": self.flutter_frequency_hz,
            "q_critical_pa": self.q_critical_pa, "mu_over_mach": self.mu_over_mach,
            "n_modes": self.n_modes,
        }


def flutter_summary(model: Model, xi: ArrayLike | None = None, *,
                    system: modal.ReducedSystem | None = None, with_locus: bool = False,
                    n_locus: int = 241) -> FlutterSummary:
    """λ̄_CR, λ̄_FL and the SI flutter point of the damage state ξ (Eqs. 7-13).

    ``xi`` as in :func:`.assembly.damage_field` (None: the case's uniform ξ). The system is
    the damaged plate's own ``mesh.n_modes`` lowest modes; ``system`` may be given to reuse a
    reduced system instead (e.g. one projected on a fixed basis). ``with_locus`` adds the
    tracked root locus on ``n_locus`` λ̄ from 0 to 1.25 max(λ̄_FL, λ̄_CR).
    """
    case = model.case
    sys_ = reduced_system(model, xi) if system is None else system
    cr = flutter.critical_lambda(sys_)
    fl = flutter.flutter_lambda(sys_, damping_per_lambda(case))
    phys = to_physical(case, fl.lam_fl, fl.omega_bar)
    lam = kap = None
    if with_locus:
        lam = np.linspace(0.0, 1.25 * max(fl.lam_fl, cr.lam_cr), n_locus)
        kap = flutter.root_locus(sys_, lam)
    return FlutterSummary(
        lambda_cr=cr.lam_cr, kappa_cr=cr.kappa_cr, kind_cr=cr.kind,
        lambda_fl=fl.lam_fl, kappa_fl=float(np.real(fl.kappa_fl)),
        kappa_fl_imag=float(np.imag(fl.kappa_fl)), omega_bar_fl=fl.omega_bar,
        q_flutter_pa=phys.q, flutter_frequency_hz=phys.frequency,
        q_critical_pa=case.q_of_lambda(cr.lam_cr), mu_over_mach=case.aero.mu_over_mach,
        n_modes=sys_.n, locus_lambda=lam, locus_kappa=kap)


@dataclass(frozen=True, eq=False)
class FlutterEstimate:
    """λ̄_FL of one damage state and the flutter basis it was computed on.

    lam_fl : λ̄_FL (Eqs. 12-13 with the case's ḡ²/λ̄).
    q_flutter : its dynamic pressure [Pa] (Eq. 5).
    basis : the ``mesh.n_modes`` basis of the damage state (exact modes, or carried over
        from a previous estimate by :func:`.modal.refine_basis`); immutable, so copies of a
        simulator state share it.
    """

    lam_fl: float
    q_flutter: float
    basis: modal.ModalBasis


def flutter_estimate(model: Model, xi: ArrayLike | None = None,
                     previous: FlutterEstimate | None = None) -> FlutterEstimate:
    """λ̄_FL of the damage state ξ on the case's flutter basis (``mesh.n_modes`` modes).

    ``previous=None``: the lowest modes of ξ itself, i.e. exactly the ``lambda_fl`` of
    :func:`flutter_summary` (same operations, bit for bit). Given the estimate of a previous
    damage state, its basis is carried over to ξ by one step of subspace iteration with
    K̄_S(ξ) (one sparse factorisation instead of a new eigensolution); the result tracks
    :func:`flutter_summary` of ξ closely while ξ moves in small steps
    (``tests/test_simulator.py`` states and checks the tolerance).
    """
    k = structural_stiffness(model, xi)
    if previous is None:
        basis = modal.modal_basis(k, model.M, flutter_basis_size(model))
    else:
        basis = modal.refine_basis(previous.basis, k, model.M)
    system = modal.reduce(basis, k, model.KA, model.M)
    lam_fl = flutter.flutter_lambda(system, damping_per_lambda(model.case)).lam_fl
    return FlutterEstimate(lam_fl=lam_fl, q_flutter=model.case.q_of_lambda(lam_fl),
                           basis=basis)
