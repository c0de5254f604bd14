"""Reduced plant, periodic response and the service-life damage evolution (``evolve``).

Physics checks against closed forms (Euler-Bernoulli cantilever under uniform load), the
paper's qualitative findings (damage in the outer laminae, little in the inner; time to
failure shrinks towards λ̄_FL), and the agreement of cycle-jump with the direct method.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from aerodamage.analysis import evolution
from aerodamage.case.loader import load_case
from aerodamage.checks import InvalidValueError
from aerodamage.kernels import dynamics, flutter
from aerodamage.kernels.gust import Gust
from aerodamage.model.assembly import build_model, modes, reduced_system, structural_stiffness
from aerodamage.model.plant import (
    build_plant,
    operating_system,
    reduced_stiffness,
    stress_operators,
)


@pytest.fixture(scope="module")
def plant():
    return build_plant(load_case("paper-cantilever"), 16)


def _panel_cantilever():
    c = load_case("panel2d-cc")
    return replace(c, edges=(("x0", "clamped"), ("x1", "free")),
                   mesh=replace(c.mesh, nx=20, n_modes=16))


def test_static_cantilever_panel_matches_beam_theory() -> None:
    """Uniform pressure on a clamped-free 2-D panel: w_tip = p L⁴ / (8 D) and root stress
    σx = 6 M / h² with M = p (L - x)² / 2 (Euler-Bernoulli, cylindrical bending)."""
    case = _panel_cantilever()
    p = build_plant(case, 16)
    pressure = 100.0
    eta = np.linalg.solve(reduced_stiffness(p, np.zeros((20, 1))), p.load * pressure)
    e, nu, h, a = 70e9, 0.3, case.layup.thickness, case.geometry.chord
    d = e * h**3 / (12 * (1 - nu**2))
    assert p.tip_te @ eta == pytest.approx(pressure * a**4 / (8 * d), rel=2e-3)
    ops = stress_operators(p, np.zeros((20, 1)))
    x_gp = p.gauss_xy[0, :] * a  # Gauss points of the root element [m]
    m_root = pressure * (a - x_gp) ** 2 / 2
    sigma_x = ops.ply_xy[0, :, 0, 0, :] @ eta  # (n_gp,) top surface of the single ply
    assert np.allclose(np.abs(sigma_x), 6 * m_root / h**2, rtol=0.03)


def test_fixed_basis_projection_is_exact_and_converged(plant) -> None:
    rng = np.random.default_rng(3)
    xi = rng.uniform(0.0, 0.35, (plant.model.n_elem, 4))
    phi = plant.basis.Phi
    ref = phi.T @ (structural_stiffness(plant.model, xi) @ phi)
    assert np.allclose(reduced_stiffness(plant, xi), ref, rtol=0, atol=1e-10 * abs(ref).max())
    # λ_FL of a damaged state on the fixed undamaged basis vs its own 40-mode basis
    model = build_model(plant.case)
    own = flutter.flutter_lambda(reduced_system(model, xi, modes(model, xi, 40)),
                                 plant.damping_per_lambda).lam_fl
    fixed = evolution.flutter_boundary(plant, xi)
    assert fixed == pytest.approx(own, rel=2e-3)  # re-based: plant.REBASE_DXI


def test_periodic_response_is_periodic_and_matches_harmonic_steady_state(plant) -> None:
    xi = np.zeros((plant.model.n_elem, 4))
    gust = Gust(samples_per_period=128)
    r = evolution.periodic_response(plant, xi, 15.0, gust, plant.case.damage_law)
    assert np.allclose(r.eta[0], r.eta[-1], atol=1e-12 * abs(r.eta).max())
    # closed-form steady state of the modal system at the gust frequency
    sys_ = operating_system(plant, reduced_stiffness(plant, xi), 15.0)
    w_bar = gust.omega / plant.model.omega0
    amp = gust.amplitude * evolution.gust_pressure_per_unit(plant.case, 15.0, gust.kind)
    eta_hat = dynamics.harmonic_steady_state(sys_, -1j * amp * plant.load, w_bar)
    t_bar = r.t * plant.model.omega0
    expected = (eta_hat[None, :] * np.exp(1j * w_bar * t_bar)[:, None]).real
    gain = dynamics.hold_gain(w_bar, t_bar[1] - t_bar[0], "foh")
    expected_h = (eta_hat[None, :] * gain * np.exp(1j * w_bar * t_bar)[:, None]).real
    tip, tip_ref = r.eta[:, : plant.n] @ plant.tip_te, expected_h @ plant.tip_te
    assert np.allclose(tip, tip_ref, atol=1e-6 * abs(tip_ref).max())
    assert abs(tip).max() == pytest.approx(abs(expected @ plant.tip_te).max(), rel=2e-3)


def test_damage_grows_in_outer_laminae_near_the_root(plant) -> None:
    res = evolution.evolve(plant, 19.0, max_cycles=2e5)
    xi = res.xi.reshape(plant.model.mesh.ny, plant.model.mesh.nx, 4)
    outer = xi[..., [0, 3]].mean()
    inner = xi[..., [1, 2]].mean()
    # "Very little growth in damage occurs within the inner lamina" (paper)
    assert outer > 10 * max(inner, 1e-12)
    # "The largest concentration of damage occurs near the clamped edge" (root row j = 0)
    assert xi[0, :, 3].mean() > xi[-1, :, 3].mean()
    # the flutter boundary first drops as the stress-distributed damage grows (Fig. 9)
    lfl = np.array(res.lambda_fl_history)[:, 1]
    assert lfl.min() < lfl[0] - 0.1


def test_cycle_jump_agrees_with_direct_on_cycles_to_failure() -> None:
    case = load_case("paper-cantilever")
    p = build_plant(case, 12)
    law = case.damage_law.scaled(2.0)
    jump = evolution.evolve(p, 19.8, law=law, method="cycle-jump")
    direct = evolution.evolve(p, 19.8, law=law, method="direct", max_cycles=5000)
    assert jump.failed and direct.failed
    assert jump.cycles_to_failure == pytest.approx(direct.cycles_to_failure, rel=0.02)
    assert jump.n_evaluations < direct.n_evaluations / 5


def test_time_to_failure_shrinks_towards_flutter(plant) -> None:
    lam_fl = evolution.flutter_boundary(plant, np.zeros((plant.model.n_elem, 4)))
    lives = [evolution.evolve(plant, lam, max_cycles=1e7).cycles_to_failure
             for lam in (19.8, 20.0, 20.2)]
    assert all(n is not None for n in lives)
    assert lives[0] > lives[1] > lives[2] > 0
    # at or beyond the undamaged boundary the plate fails at once
    assert evolution.evolve(plant, lam_fl * 1.001).cycles_to_failure == 0.0


def test_evolve_rejects_bad_input(plant) -> None:
    with pytest.raises(InvalidValueError, match=r"^lam: a number >= 0, got nan$"):
        evolution.evolve(plant, float("nan"))
    with pytest.raises(InvalidValueError,
                       match=r"^method: one of 'cycle-jump', 'direct', got 'magic'$"):
        evolution.evolve(plant, 10.0, method="magic")  # type: ignore[arg-type]
    with pytest.raises(InvalidValueError, match=r"^max_cycles: a number >= 1, got 0$"):
        evolution.evolve(plant, 10.0, max_cycles=0)
    with pytest.raises(InvalidValueError, match=r"^stop_xi_mean: None for method='direct' "):
        evolution.evolve(plant, 10.0, method="direct", stop_xi_mean=0.1)


def test_sampled_gust_history_equals_harmonic_and_handles_non_harmonic(plant) -> None:
    """One period of a sampled gust: a sampled sine reproduces the harmonic gust exactly; a
    two-harmonic (non-sinusoidal) gust obeys superposition (the response is linear between
    damage updates) and its damage is counted by rainflow from the stress history itself."""
    xi = np.zeros((plant.model.n_elem, 4))
    law = plant.case.damage_law
    g = plant.case.gust
    n = 64
    t = np.arange(n) / n
    sine = replace(g, history=tuple(g.amplitude * np.sin(2 * np.pi * t)))
    a = evolution.periodic_response(plant, xi, 18.0, g, law)
    b = evolution.periodic_response(plant, xi, 18.0, sine, law)
    assert np.array_equal(a.damage_sum, b.damage_sum)
    third = replace(g, history=tuple(0.5 * g.amplitude * np.sin(6 * np.pi * t)))
    two = replace(g, history=tuple(g.amplitude * (np.sin(2 * np.pi * t)
                                                  + 0.5 * np.sin(6 * np.pi * t))))
    c = evolution.periodic_response(plant, xi, 18.0, third, law)
    d = evolution.periodic_response(plant, xi, 18.0, two, law)
    assert np.allclose(d.eta, a.eta + c.eta, rtol=0, atol=1e-9 * abs(d.eta).max())
    assert not np.allclose(d.damage_sum, a.damage_sum, rtol=1e-3)
    res = evolution.evolve(plant, 19.9, gust=two, max_cycles=1e6)
    assert res.failed and res.cycles_to_failure > 0
