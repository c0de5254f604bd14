"""The case-level flutter analysis (analysis/stability.py): SI conversion of a flutter point
(Eqs. 4, 5, 10), flutter_summary, and the flutter estimate with and without a previous
basis."""

from __future__ import annotations

import math

import numpy as np
import pytest

from aerodamage.analysis.stability import flutter_estimate, flutter_summary, to_physical
from aerodamage.case.loader import load_case
from aerodamage.checks import InvalidValueError
from aerodamage.kernels import flutter, modal
from aerodamage.model.assembly import build_model, damping_per_lambda, reduced_system


@pytest.fixture(scope="module")
def model():
    return build_model(load_case("paper-cantilever"))


def test_to_physical_uses_eqs_4_5_and_10(model) -> None:
    case = model.case
    a, h, rho = case.geometry.chord, case.layup.thickness, case.material.rho
    D_R = case.material.E2 * h**3
    mach = case.aero.mach
    f = flutter.flutter_lambda(reduced_system(model), 0.1)
    p = to_physical(case, f.lam_fl, math.sqrt(f.kappa_fl.real))  # ω̄ = sqrt(κ_R), Eq. 10
    w0 = math.sqrt(D_R / (rho * h * a**4))
    assert p.q == pytest.approx(f.lam_fl * math.sqrt(mach**2 - 1) * D_R / (2 * a**3))
    assert p.omega0 == pytest.approx(w0)
    assert p.frequency == pytest.approx(w0 * math.sqrt(f.kappa_fl.real) / (2 * math.pi))
    assert p.omega == pytest.approx(2 * math.pi * p.frequency)
    p2 = to_physical(case, f.lam_fl, f.omega_bar)
    assert p2.frequency == pytest.approx(p.frequency, rel=1e-12)
    with pytest.raises(InvalidValueError, match=r"^omega_bar: a number >= 0, got -1$"):
        to_physical(case, f.lam_fl, -1.0)


def test_damage_field_names_xi_and_its_range(model) -> None:
    with pytest.raises(InvalidValueError,
                       match=r"^xi: a number in \[0, 0\.783\d*\) \(below the xi limit of "
                             r"AS4/3502\), got 0\.9$"):
        reduced_system(model, 0.9)
    with pytest.raises(InvalidValueError, match=r"^xi: a number in \[0, .*, got nan$"):
        reduced_system(model, np.full(model.n_ply, np.nan))
    with pytest.raises(InvalidValueError,
                       match=rf"^xi: a number, an array of shape \({model.n_ply},\) \(per ply\) "
                             r"or .*, got an array of shape \(1, 2, 3\)$"):
        reduced_system(model, np.zeros((1, 2, 3)))


def test_flutter_summary_is_the_flutter_analysis_of_the_damaged_modes(model) -> None:
    res = flutter_summary(model, 0.1)
    sys_ = reduced_system(model, 0.1)
    assert res.n_modes == sys_.n == model.case.mesh.n_modes
    assert res.lambda_cr == flutter.critical_lambda(sys_).lam_cr
    assert res.q_critical_pa == model.case.q_of_lambda(res.lambda_cr)
    assert res.q_flutter_pa == model.case.q_of_lambda(res.lambda_fl)
    assert res.lambda_fl > res.lambda_cr
    with_locus = flutter_summary(model, 0.1, with_locus=True, n_locus=11)
    assert with_locus.locus_lambda is not None and with_locus.locus_lambda.shape == (11,)
    assert with_locus.locus_kappa is not None and with_locus.locus_kappa.shape[0] == 11
    assert set(res.as_dict()) >= {"lambda_cr", "lambda_fl", "q_flutter_pa", "n_modes"}


def test_flutter_estimate_without_previous_is_flutter_summary(model) -> None:
    rng = np.random.default_rng(8)
    xi = rng.uniform(0.0, 0.2, (model.n_elem, model.n_ply))
    est = flutter_estimate(model, xi)
    assert est.lam_fl == flutter_summary(model, xi).lambda_fl
    assert est.q_flutter == model.case.q_of_lambda(est.lam_fl)
    assert est.basis.n_modes == model.case.mesh.n_modes


def test_flutter_estimate_carries_a_basis_over(model) -> None:
    """From the undamaged estimate in one step to a rough random damage field of up to 0.2
    (harsher than a grown field): the carried-over basis gives flutter_summary's λ̄_FL to
    1e-6, the undamaged basis itself is off by more than 1e-4."""
    rng = np.random.default_rng(9)
    xi = rng.uniform(0.0, 0.2, (model.n_elem, model.n_ply))
    start = flutter_estimate(model, 0.0)
    carried = flutter_estimate(model, xi, start)
    ref = flutter_summary(model, xi).lambda_fl
    assert carried.lam_fl == pytest.approx(ref, rel=1e-6)
    fixed = flutter.flutter_lambda(reduced_system(model, xi, start.basis),
                                   damping_per_lambda(model.case)).lam_fl
    assert abs(fixed / ref - 1) > 1e-4
    assert isinstance(carried.basis, modal.ModalBasis) and carried.basis is not start.basis
