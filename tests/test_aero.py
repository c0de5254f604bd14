"""Tests of aerodamage.kernels.aero: piston theory (Eq. 2) and nondimensional groups (Eqs. 4-6).

Reference values are closed forms of the definitions in the paper (Strganac & Kim), evaluated
by hand in the tests, not the module's own output.
"""

import math

import numpy as np
import pytest

from aerodamage.kernels import aero

# an illustrative plate and flow (SI): AS4/3502-like laminate, 0.3 m chord, Mach 3 at altitude
A = 0.3  # chord [m]
H = 8 * 0.005 * 0.0254  # 8 plies of 0.005 in [m]
E2 = 1.45e6 * 6894.757293168361  # [Pa]
D_R = E2 * H**3  # [N m]
RHO = 1.4488e-4 * 4.4482216152605 / 0.0254**4  # lb s²/in⁴ → kg/m³ (≈ 1548)
RHO_INF = 0.4135  # [kg/m³]
C_SOUND = 295.1  # [m/s]
MACH = 3.0


def test_beta_values_and_vectorised():
    assert aero.beta(2.0) == pytest.approx(math.sqrt(3.0), rel=1e-15)
    b = aero.beta(np.array([1.25, 3.0, 10.0]))
    assert isinstance(b, np.ndarray)
    np.testing.assert_allclose(b, [0.75, math.sqrt(8.0), math.sqrt(99.0)], rtol=1e-15)
    assert isinstance(aero.beta(3.0), float)


def test_lambda_bar_definition_and_round_trip():
    q = 25_000.0
    lam = aero.lambda_bar(q, MACH, A, D_R)
    assert lam == pytest.approx(2 * q * A**3 / (math.sqrt(MACH**2 - 1) * D_R), rel=1e-14)
    qs = np.array([0.0, 1e3, 5e4, 2e5])
    machs = np.array([1.5, 2.0, 3.0, 8.0])
    lams = aero.lambda_bar(qs, machs, A, D_R)
    np.testing.assert_allclose(aero.dynamic_pressure(lams, machs, A, D_R), qs, rtol=1e-14)
    assert aero.lambda_bar(aero.dynamic_pressure(343.36, MACH, A, D_R), MACH, A, D_R) == (
        pytest.approx(343.36, rel=1e-14)
    )


def test_omega0_and_mass_ratio_definitions():
    assert aero.omega0(D_R, RHO, H, A) == pytest.approx(math.sqrt(D_R / (RHO * H * A**4)))
    assert aero.mass_ratio(RHO_INF, A, RHO, H) == pytest.approx(RHO_INF * A / (RHO * H))


def test_g_bar_exact_form_and_large_mach_limit():
    lam, mu = 300.0, 0.05
    for m in (1.8, 3.0, 10.0):
        beta = math.sqrt(m * m - 1)
        exact = math.sqrt(lam * mu / beta) * (m * m - 2) / (m * m - 1)
        assert aero.g_bar(lam, mu, m) == pytest.approx(exact, rel=1e-14)
        assert aero.g_bar(lam, mu, m, approx=True) == pytest.approx(math.sqrt(lam * mu / m))
    # exact / approx = sqrt(M/β) (M²-2)/(M²-1) → 1 - 3/(4 M²) + ... for M ≫ 1
    for m in (10.0, 30.0, 100.0):
        ratio = aero.g_bar(lam, mu, m) / aero.g_bar(lam, mu, m, approx=True)
        assert abs(ratio - 1) < 1.0 / m**2
        assert ratio == pytest.approx(1 - 0.75 / m**2, abs=2.0 / m**4)
    # piston-theory damping changes sign at M = sqrt(2)
    assert aero.g_bar(lam, mu, 1.2) < 0 < aero.g_bar(lam, mu, 1.5)


def test_damping_factor_is_g_bar_squared_over_lambda():
    mu = 0.08
    for m in (1.6, 3.0, 12.0):
        for approx in (False, True):
            g = aero.g_bar(123.0, mu, m, approx=approx)
            assert aero.damping_factor(mu, m, approx=approx) == pytest.approx(g * g / 123.0)
    assert aero.damping_factor(mu, 5.0, approx=True) == pytest.approx(mu / 5.0)


def test_damping_factor_from_mu_over_mach():
    mm, m = 0.1, 3.0
    assert aero.damping_factor_from_mu_over_mach(mm, m, approx=True) == pytest.approx(mm)
    beta = math.sqrt(m * m - 1)
    exact = mm * m / beta * ((m * m - 2) / (m * m - 1)) ** 2
    assert aero.damping_factor_from_mu_over_mach(mm, m) == pytest.approx(exact, rel=1e-14)
    with pytest.raises(ValueError, match="mu_over_mach"):
        aero.damping_factor_from_mu_over_mach(-0.1, m)


def test_nondimensional_scales_reproduce_lambda_g_and_omega0():
    """Dividing the SI aero/mass matrices by D_R/a² gives λ̄, ḡ/ω0 and 1/ω0² (Eq. 3)."""
    flow = aero.FlowState.from_density_velocity(RHO_INF, MACH * C_SOUND, C_SOUND)
    ks = aero.structural_stiffness_scale(D_R, A)
    w0 = aero.omega0(D_R, RHO, H, A)
    lam = aero.aero_stiffness_scale(flow.q, MACH, A) / ks
    assert lam == pytest.approx(aero.lambda_bar(flow.q, MACH, A, D_R), rel=1e-13)
    g_over_w0 = aero.aero_damping_scale(flow.q, MACH, flow.U, A) / ks
    mu = aero.mass_ratio(RHO_INF, A, RHO, H)
    assert g_over_w0 * w0 == pytest.approx(aero.g_bar(lam, mu, MACH), rel=1e-13)
    assert aero.mass_scale(RHO, H, A) / ks == pytest.approx(1 / w0**2, rel=1e-13)


def test_flow_state_constructors_are_consistent():
    f1 = aero.FlowState.from_q_mach(30_000.0, 2.5, 300.0)
    assert f1.U == pytest.approx(750.0)
    assert f1.q == pytest.approx(0.5 * f1.rho_inf * f1.U**2, rel=1e-14)
    f2 = aero.FlowState.from_density_velocity(f1.rho_inf, f1.U, f1.speed_of_sound)
    for name in ("q", "mach", "U", "rho_inf", "speed_of_sound"):
        assert getattr(f2, name) == pytest.approx(getattr(f1, name), rel=1e-14)
    assert f1.beta == pytest.approx(math.sqrt(2.5**2 - 1))
    assert f1.lambda_bar(A, D_R) == pytest.approx(aero.lambda_bar(30_000.0, 2.5, A, D_R))
    assert f1.mass_ratio(A, RHO, H) == pytest.approx(f1.rho_inf * A / (RHO * H))


def test_flow_state_rejects_inconsistent_values():
    with pytest.raises(ValueError, match="q"):
        aero.FlowState(q=1000.0, mach=2.0, U=600.0, rho_inf=1.0, speed_of_sound=300.0)
    with pytest.raises(ValueError, match="U"):
        aero.FlowState(q=180000.0, mach=2.0, U=500.0, rho_inf=1.0, speed_of_sound=300.0)
    with pytest.raises(ValueError, match="rho_inf"):
        aero.FlowState.from_density_velocity(-1.0, 600.0, 300.0)
    with pytest.raises(ValueError, match="mach > 1"):
        _ = aero.FlowState.from_q_mach(1000.0, 0.8, 300.0).beta


def test_gust_pressure_sign_and_value():
    q, m, u = 20_000.0, 3.0, 900.0
    w_g = 2.0
    beta = math.sqrt(m * m - 1)
    # Eq. 2 with the gust: overpressure on the upper face for a still plate (w,x = w,t = 0)
    dp_upper = 2 * q / beta * (1 / u) * (m * m - 2) / (m * m - 1) * (0.0 - w_g)
    p = aero.gust_pressure(q, m, u, w_g)
    assert p == pytest.approx(-dp_upper, rel=1e-14)
    assert p > 0  # an upward gust pushes the plate up (+z) for M > sqrt(2)
    np.testing.assert_allclose(
        aero.gust_pressure(q, m, u, np.array([-1.0, 0.0, 1.0])),
        np.array([-1.0, 0.0, 1.0]) * p / w_g,
        rtol=1e-14,
    )
    flow = aero.FlowState.from_q_mach(q, m, u / m)
    assert flow.gust_pressure(w_g) == pytest.approx(p)


@pytest.mark.parametrize(
    ("call", "name"),
    [
        (lambda: aero.beta(0.8), "mach"),
        (lambda: aero.beta(np.array([1.5, 0.9])), "mach"),
        (lambda: aero.lambda_bar(-1.0, 2.0, A, D_R), "q"),
        (lambda: aero.lambda_bar(1.0, 2.0, 0.0, D_R), "a"),
        (lambda: aero.lambda_bar(1.0, 2.0, A, -D_R), "D_R"),
        (lambda: aero.dynamic_pressure(-5.0, 2.0, A, D_R), "lam"),
        (lambda: aero.omega0(D_R, 0.0, H, A), "rho"),
        (lambda: aero.omega0(D_R, RHO, -H, A), "h"),
        (lambda: aero.mass_ratio(-0.1, A, RHO, H), "rho_inf"),
        (lambda: aero.g_bar(100.0, -0.1, 2.0), "mu"),
        (lambda: aero.g_bar(100.0, 0.1, 1.0), "mach"),
        (lambda: aero.damping_factor(0.1, 1.3), "mach"),
        (lambda: aero.gust_pressure(1.0, 2.0, 0.0, 1.0), "U"),
        (lambda: aero.gust_pressure(1.0, 2.0, 10.0, float("nan")), "w_g"),
    ],
)
def test_invalid_inputs_raise_with_parameter_name(call, name):
    with pytest.raises(ValueError, match=rf"^{name} = .* out of range"):
        call()


def test_subsonic_message_names_the_requirement():
    msg = r"mach = 0\.8 is out of range: piston theory needs mach > 1"
    with pytest.raises(ValueError, match=msg):
        aero.beta(0.8)
