"""Tests of aerodamage.kernels.aero: piston theory (Eq. 2) and nondimensional groups (Eqs. 4-6).

Reference values are closed forms of the definitions in the paper (Strganac & Kim), evaluated
by hand in the tests, not the module's own output.
"""

import math

import numpy as np
import pytest

from aerodamage.checks import InvalidValueError
from aerodamage.kernels import aero

# an illustrative plate and flow (SI): AS4/3502-like laminate, 0.3 m chord, Mach 3 at altitude
A = 0.3  # chord [m]
H = 8 * 0.005 * 0.0254  # 8 plies of 0.005 in [m]
E2 = 1.45e6 * 6894.757293168361  # [Pa]
D_R = E2 * H**3  # [N m]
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


def test_damping_factor_is_g_bar_squared_over_lambda():
    """ḡ of Eq. 6, sqrt(λ̄ μ/β) (M² - 2)/(M² - 1) (or sqrt(λ̄ μ/M) for M ≫ 1), squared over λ̄."""
    mu, lam = 0.08, 123.0
    for m in (1.6, 3.0, 12.0):
        beta = math.sqrt(m * m - 1)
        g_exact = math.sqrt(lam * mu / beta) * (m * m - 2) / (m * m - 1)
        g_approx = math.sqrt(lam * mu / m)
        assert aero.damping_factor(mu, m) == pytest.approx(g_exact**2 / lam, rel=1e-14)
        assert aero.damping_factor(mu, m, approx=True) == pytest.approx(g_approx**2 / lam)
    assert aero.damping_factor(mu, 5.0, approx=True) == pytest.approx(mu / 5.0)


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


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: aero.beta(0.8), r"mach: a number > 1 \(.*\), got 0\.8"),
        (lambda: aero.beta(np.array([1.5, 0.9])), r"mach: a number > 1 \(.*\), got 0\.9"),
        (lambda: aero.lambda_bar(-1.0, 2.0, A, D_R), r"q: a number >= 0 Pa, got -1"),
        (lambda: aero.lambda_bar(1.0, 2.0, 0.0, D_R), r"a: a number > 0 m, got 0"),
        (lambda: aero.lambda_bar(1.0, 2.0, A, -D_R), r"D_R: a number > 0 N m, got -.*"),
        (lambda: aero.dynamic_pressure(-5.0, 2.0, A, D_R), r"lam: a number >= 0, got -5"),
        (lambda: aero.damping_factor(0.1, 1.3), r"mach: a number > 1\.41421 \(.*\), got 1\.3"),
        (lambda: aero.damping_factor(-0.1, 2.0), r"mu: a number >= 0, got -0\.1"),
        (lambda: aero.damping_factor(0.1, 1.0), r"mach: a number > 1 \(.*\), got 1"),
        (lambda: aero.gust_pressure(1.0, 2.0, 0.0, 1.0), r"U: a number > 0 m/s, got 0"),
        (lambda: aero.gust_pressure(1.0, 2.0, 10.0, float("nan")),
         r"w_g: a finite number, got nan"),
        (lambda: aero.beta("fast"), r"mach: a real number or an array of them, got 'fast'"),
    ],
)
def test_invalid_inputs_raise_with_parameter_name(call, message):
    with pytest.raises(InvalidValueError, match=rf"^{message}$"):
        call()


def test_subsonic_message_names_the_requirement():
    msg = r"^mach: a number > 1 \(piston theory is supersonic\), got 0\.8$"
    with pytest.raises(ValueError, match=msg):
        aero.beta(0.8)
