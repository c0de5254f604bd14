"""End-to-end flutter checks of the assembled FE models against published values.

Conventions of the references: λ = 2 q a³ / (β D) with D = E h³ / (12 (1 - ν²)) the plate
rigidity, a the length along the flow. The project's λ̄ uses D_R = E2 h³ (Eq. 5), so for an
isotropic plate λ = λ̄ · D_R / D = 12 (1 - ν²) λ̄.

Reference values (converged thin-plate piston-theory flutter; provenance, the independent
computations behind the project-converged values and every tolerance in docs/verification.md):
* 2-D panel, simply supported: 343.36; clamped–clamped: 636.57 (Dowell, "Aeroelasticity of
  Plates and Shells", 1975).
* 2-D panel clamped at the upstream edge, free downstream: 135.34 (converged by the project:
  beam FE and the kernel's Hermite beam, tests/test_beam.py and tests/test_flutter.py).
* Square plate, flow along x, SSSS: 512.65 (converged by the project: exact-mode Galerkin in
  tests/test_flutter.py; Dowell 1975 quotes ≈ 512); CCCC: 851.15 (converged by the project
  with the BFS plate; ≈ 850 is the classical clamped value).
* Paper (Strganac & Kim), Table 2, undamaged cantilever: κ_R = 4.37, λ_CR = 19.80; uniform
  ξ = 0.167: κ_R = 4.14, λ_CR = 21.60.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from aerodamage.analysis.stability import flutter_summary
from aerodamage.case.loader import load_case
from aerodamage.kernels import flutter, modal
from aerodamage.model.assembly import build_model, modes, reduced_system


def _lambda_plate(case_name: str, **edges: str) -> float:
    case = load_case(case_name)
    if edges:
        case = replace(case, edges=tuple({**case.edge_map, **edges}.items()))
    model = build_model(case)
    res = flutter.critical_lambda(reduced_system(model))
    nu = case.material.nu12
    return res.lam_cr * 12.0 * (1.0 - nu**2), res.kind


@pytest.mark.parametrize(
    ("name", "edges", "expected"),
    [
        ("panel2d-ss", {}, 343.36),
        ("panel2d-cc", {}, 636.57),
        ("panel2d-cc", {"x1": "free"}, 135.34),
        ("square-ssss", {}, 512.65),
        ("square-cccc", {}, 851.15),
    ],
)
def test_published_flutter_values_at_default_mesh(name: str, edges: dict, expected: float) -> None:
    lam, kind = _lambda_plate(name, **edges)
    assert kind == "coalescence"
    assert lam == pytest.approx(expected, rel=5e-3)


def test_upstream_free_cantilever_diverges_not_flutters() -> None:
    # Clamped downstream, free upstream edge facing the flow: static divergence comes first
    # (closed form λ_div ≈ 6.33 in tests/test_flutter.py); the search must report divergence,
    # not a coalescence.
    lam, kind = _lambda_plate("panel2d-cc", x0="free")
    assert kind == "divergence"


def test_modal_truncation_converges_to_full_order() -> None:
    case = load_case("square-ssss")
    case = replace(case, mesh=replace(case.mesh, nx=8, ny=8))
    model = build_model(case)
    from aerodamage.model.assembly import structural_stiffness

    full = flutter.critical_lambda(modal.full_system(structural_stiffness(model),
                                                     model.KA.toarray(), model.M.toarray()))
    errors = []
    for n in (6, 12, 24, 48):
        red = flutter.critical_lambda(reduced_system(model, basis=modes(model, n_modes=n)))
        errors.append(abs(red.lam_cr - full.lam_cr) / full.lam_cr)
    assert errors[-1] < 1e-3
    assert errors[0] > errors[-1]
    assert all(e2 <= e1 + 1e-6 for e1, e2 in zip(errors, errors[1:], strict=False))


def test_paper_cantilever_undamaged_matches_table_2() -> None:
    res = flutter_summary(build_model(load_case("paper-cantilever")))
    # span/chord was fitted to λ_CR = 19.80; κ_R is then a prediction (Table 2: 4.37)
    assert res.lambda_cr == pytest.approx(19.80, rel=1e-3)
    assert res.kappa_cr == pytest.approx(4.37, rel=0.05)
    # λ_FL = 20.4 quoted in the paper for this case (μ/M of the preset calibrated to it)
    assert res.lambda_fl == pytest.approx(20.4, rel=2e-3)
    assert res.lambda_fl > res.lambda_cr


def test_uniform_damage_moves_the_boundary_as_table_2() -> None:
    model = build_model(load_case("paper-cantilever"))
    base = flutter_summary(model)
    dmg = flutter_summary(model, 0.167)
    # Table 2: uniform damage raises λ_CR (19.80 -> 21.60) and lowers κ_R (4.37 -> 4.14)
    assert dmg.lambda_cr > base.lambda_cr
    assert dmg.kappa_cr < base.kappa_cr
    assert dmg.lambda_cr == pytest.approx(21.60, rel=0.05)
    assert dmg.kappa_cr == pytest.approx(4.14, rel=0.08)


def test_lambda_fl_tends_to_lambda_cr_as_damping_vanishes() -> None:
    model = build_model(load_case("paper-cantilever"))
    sys_ = reduced_system(model)
    cr = flutter.critical_lambda(sys_).lam_cr
    fl = [flutter.flutter_lambda(sys_, mu).lam_fl for mu in (0.1, 0.01, 0.001, 1e-5)]
    assert np.all(np.diff(fl) < 0)
    assert fl[-1] == pytest.approx(cr, rel=1e-3)
