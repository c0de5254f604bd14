"""Tests of aerodamage.kernels.damage: the growth law, its defaults (the case file's), the exact
saturating update and the block damage sum of a law. Checked against closed forms and the ODE
itself. (Rainflow counting: tests/test_rainflow.py.)"""

from __future__ import annotations

import dataclasses
import math
import tomllib

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from aerodamage.case.loader import case_from_dict, preset_path
from aerodamage.checks import InvalidValueError
from aerodamage.kernels.damage import (
    DEFAULT_N,
    DEFAULT_REFERENCE_RATE,
    DEFAULT_REFERENCE_STRESS,
    DEFAULT_XI_SAT,
    DamageLaw,
    block_damage_sum,
    check_saturation,
    grow,
    rate,
)
from aerodamage.kernels.materials import AS4_3502, xi_limit

# --------------------------------------------------------------------------------------
# Growth law
# --------------------------------------------------------------------------------------


def test_default_law():
    law = DamageLaw()
    assert law.n == DEFAULT_N == 3.0
    assert law.exponent == 7.0
    assert law.xi_sat == DEFAULT_XI_SAT == 0.4
    assert law.sigma_ref == 0.0
    # the default coefficient: 1e-5 xi per cycle at a 20 MPa peak (the case file's default)
    assert (DEFAULT_REFERENCE_RATE, DEFAULT_REFERENCE_STRESS) == (1e-5, 20e6)
    assert law.rate_coefficient * DEFAULT_REFERENCE_STRESS**7 == pytest.approx(
        DEFAULT_REFERENCE_RATE
    )
    assert float(rate(law, 0.0, DEFAULT_REFERENCE_STRESS**7)) == pytest.approx(1e-5)
    check_saturation(law, xi_limit(AS4_3502))  # 0.4 < 0.783


def test_default_law_is_the_case_files_default() -> None:
    """A case without [damage] has exactly ``DamageLaw()``, field by field."""
    data = tomllib.loads(preset_path("paper-cantilever").read_text(encoding="utf-8"))
    data.pop("damage", None)
    law = case_from_dict(data).damage_law
    for f in dataclasses.fields(DamageLaw):
        assert getattr(law, f.name) == getattr(DamageLaw(), f.name), f.name
    assert law == DamageLaw()


def test_rate_coefficient_is_the_product_of_eq25():
    law = DamageLaw(k=2.5e-40, n=2.0, C_m=3.0e-3, V_L=4.0e-2, alpha_ref=0.5)
    assert law.exponent == 5.0
    assert law.rate_coefficient == pytest.approx(3.0e-3**3 * 2.5e-40 * 4.0e-2**2 / 0.5)
    # only the product matters: a different split, same coefficient, same growth
    other = DamageLaw(k=law.rate_coefficient, n=2.0)
    assert other.rate_coefficient == pytest.approx(law.rate_coefficient)
    assert float(grow(law, 0.1, 1e30, 1e3)) == pytest.approx(float(grow(other, 0.1, 1e30, 1e3)))


def test_from_rate_and_scaled():
    law = DamageLaw.from_rate(2e-6, 40e6, 2.5, xi_sat=0.3, sigma_ref=5e6, C_m=7.0, V_L=0.1)
    assert (law.n, law.xi_sat, law.sigma_ref, law.C_m, law.V_L) == (2.5, 0.3, 5e6, 7.0, 0.1)
    assert law.rate_coefficient * (35e6) ** 6.0 == pytest.approx(2e-6)
    # one full cycle of peak 40 MPa (threshold 5 MPa) at xi = 0 grows xi by ~2e-6
    x = 40e6 * np.cos(2 * np.pi * np.arange(65) / 64)
    d = block_damage_sum(law, x)
    assert float(rate(law, 0.0, d)) == pytest.approx(2e-6)
    assert float(grow(law, 0.0, d)) == pytest.approx(2e-6, rel=1e-5)
    assert law.scaled(3.0).rate_coefficient == pytest.approx(3 * law.rate_coefficient)
    assert law.scaled(0.0).rate_coefficient == 0.0
    with pytest.raises(InvalidValueError,
                       match=r"^sigma: a number > 5e\+06 Pa \(above sigma_ref\), got 4e\+06$"):
        DamageLaw.from_rate(1e-6, 4e6, sigma_ref=5e6)


def test_grow_equals_closed_form():
    law = DamageLaw.from_rate(1e-5, 30e6, xi_sat=0.35)
    rng = np.random.default_rng(7)
    xi = rng.uniform(0, 0.35, size=(20, 4))
    d = rng.uniform(0, 2, size=(20, 4)) * 30e6**7
    n = rng.uniform(0, 1e5, size=(20, 4))
    c, s = law.rate_coefficient, law.xi_sat
    expected = s - (s - xi) * np.exp(-c * d * n / s)
    np.testing.assert_allclose(grow(law, xi, d, n), expected, rtol=1e-13, atol=1e-16)
    # without the checks (valid input): the same numbers
    np.testing.assert_array_equal(grow(law, xi, d, n, checked=False), grow(law, xi, d, n))
    # and it is the solution of the ODE dxi/dN = c D (1 - xi/xi_sat)
    x0, d0, n0 = 0.05, 30e6**7, 4e4
    sol = solve_ivp(
        lambda N, y: c * d0 * (1 - y / s), (0, n0), [x0], rtol=1e-12, atol=1e-15
    )
    assert float(grow(law, x0, d0, n0)) == pytest.approx(sol.y[0, -1], rel=1e-9)


def test_small_steps_converge_to_one_large_step():
    # a slow law (1e-6 per cycle at 25 MPa), so that 2e5 cycles of 30 MPa stay far from
    # saturation and the Euler errors below are not at round-off
    law = DamageLaw.from_rate(1e-6, 25e6)
    d = (30e6) ** 7
    big = float(grow(law, 0.01, d, 2e5))
    xi = np.array(0.01)
    for _ in range(1000):
        xi = grow(law, xi, d, 200.0)
    assert float(xi) == pytest.approx(big, rel=1e-12)
    # forward Euler with many small steps converges to the same value (first order)
    errs = []
    for steps in (100, 1000, 10000):
        x, h = 0.01, 2e5 / steps
        for _ in range(steps):
            x += h * float(rate(law, x, d))
        errs.append(abs(x - big))
    assert errs[2] < errs[1] < errs[0]
    assert errs[2] < 1e-4 * big


def test_grow_never_exceeds_saturation_and_does_not_mutate():
    law = DamageLaw()
    xi = np.array([0.0, 0.1, 0.39, 0.4, 0.399999999])
    before = xi.copy()
    for cycles in (1e9, 1e30, math.inf):
        out = grow(law, xi, 1e80, cycles)
        assert np.all(out <= law.xi_sat)
        assert np.all(out >= xi)
        np.testing.assert_allclose(out, law.xi_sat, rtol=1e-15)
    out = grow(law, xi, (30e6) ** 7, 1.0)
    assert out is not xi
    np.testing.assert_array_equal(xi, before)
    # zero damage sum or zero cycles: unchanged (also 0 * inf)
    np.testing.assert_array_equal(grow(law, xi, 0.0, math.inf), xi)
    np.testing.assert_array_equal(grow(law, xi, 1e60, 0.0), xi)
    # xi already above xi_sat (set externally): held, never healed
    assert float(grow(law, 0.5, 1e60, 1e6)) == 0.5
    assert float(rate(law, 0.5, 1e60)) == 0.0
    assert float(rate(law, 0.4, 1e60)) == 0.0


def test_compressive_history_gives_no_growth():
    law = DamageLaw()
    t = np.linspace(0, 10, 641)
    sigma = np.empty((t.size, 3, 2))
    sigma[:, :, 0] = (-40e6 + 20e6 * np.sin(2 * np.pi * t))[:, None]  # always compressive
    sigma[:, :, 1] = (-5e6 + 20e6 * np.sin(2 * np.pi * t))[:, None]  # partly tensile
    d = block_damage_sum(law, sigma)
    assert np.all(d[:, 0] == 0.0)
    assert np.all(d[:, 1] > 0.0)
    xi = np.full((3, 2), 0.05)
    new = grow(law, xi, d, 1e7)
    np.testing.assert_array_equal(new[:, 0], 0.05)
    assert np.all(new[:, 1] > 0.05)


def test_constant_amplitude_growth_reaches_xi_at_the_analytic_cycle_count():
    """One full cycle of peak sigma per block: xi(N) = xi_sat (1 - exp(-c sigma^m N/xi_sat)),
    so xi reaches a target after N = -(xi_sat/(c sigma^m)) ln(1 - target/xi_sat) blocks."""
    law = DamageLaw.from_rate(1e-6, 25e6)
    c, m, s = law.rate_coefficient, law.exponent, law.xi_sat
    for sigma in (15e6, 25e6, 40e6):
        for target in (0.05, 0.2, 0.39):
            n_analytic = -(s / (c * sigma**m)) * math.log(1 - target / s)
            # one full cycle of peak sigma per block, counted from an actual history
            x = sigma * np.cos(2 * np.pi * np.arange(65) / 64)
            d = float(block_damage_sum(law, x))
            assert d == pytest.approx(sigma**m, rel=1e-12)
            assert float(grow(law, 0.0, d, n_analytic)) == pytest.approx(target, rel=1e-10)


def test_threshold_stress():
    law = DamageLaw.from_rate(1e-6, 25e6, sigma_ref=10e6)
    x = 8e6 * np.sin(2 * np.pi * np.arange(641) / 64)  # peaks below the threshold
    assert float(block_damage_sum(law, x)) == 0.0
    x = 20e6 * np.cos(2 * np.pi * np.arange(641) / 64)  # 10 cycles, 10 MPa above it
    assert float(block_damage_sum(law, x)) == pytest.approx(10 * (10e6) ** 7, rel=1e-12)


# --------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"k": -1.0}, "DamageLaw.k: a number >= 0, got -1"),
        ({"k": math.nan}, "DamageLaw.k: a number >= 0, got nan"),
        ({"n": 0.0}, "DamageLaw.n: a number in (0, 10], got 0"),
        ({"n": 11.0}, "DamageLaw.n: a number in (0, 10], got 11"),
        ({"C_m": 0.0}, "DamageLaw.C_m: a number > 0 1/(Pa m^2), got 0"),
        ({"V_L": -2.0}, "DamageLaw.V_L: a number > 0 m^3, got -2"),
        ({"alpha_ref": 0.0}, "DamageLaw.alpha_ref: a number > 0, got 0"),
        ({"xi_sat": 0.0}, "DamageLaw.xi_sat: a number > 0, got 0"),
        ({"xi_sat": math.inf}, "DamageLaw.xi_sat: a number > 0, got inf"),
        ({"sigma_ref": -1.0}, "DamageLaw.sigma_ref: a number >= 0 Pa, got -1"),
        ({"n": "3"}, "DamageLaw.n: a number in (0, 10], got '3'"),
        ({"k": True}, "DamageLaw.k: a number >= 0, got True"),
    ],
)
def test_law_validation_names_the_parameter(kwargs, message):
    with pytest.raises(InvalidValueError) as err:
        DamageLaw(**kwargs)
    assert str(err.value) == message


def test_law_rejects_parameters_whose_rate_coefficient_overflows():
    with pytest.raises(InvalidValueError,
                       match=r"^DamageLaw\.k: .* nor underflows float64, got 1e\+300$"):
        DamageLaw(k=1e300, C_m=1e30, n=10.0)  # C_m^(n+1) overflows
    with pytest.raises(InvalidValueError,
                       match=r"^rate_at_sigma: .* nor underflows float64, got 1e-05$"):
        DamageLaw.from_rate(1e-5, 1e300, 10.0)  # sigma^(2n+1) overflows
    with pytest.raises(InvalidValueError, match=r"^rate_at_sigma: "):
        DamageLaw.from_rate(1e-5, 1e8, 10.0, C_m=1e-30)  # C_m^(n+1) underflows to 0


def test_saturation_must_stay_below_the_lamina_limit():
    lim = xi_limit(AS4_3502)
    assert lim == pytest.approx(0.78319, abs=1e-5)
    check_saturation(DamageLaw(xi_sat=0.78), lim)
    with pytest.raises(InvalidValueError,
                       match=r"^DamageLaw\.xi_sat: a number in \(0, 0\.783\d*\) .*, got 0\.79$"):
        check_saturation(DamageLaw(xi_sat=0.79), lim)
    with pytest.raises(InvalidValueError, match=r"^xi_limit: a number > 0, got -1$"):
        check_saturation(DamageLaw(), -1.0)
    check_saturation(DamageLaw(xi_sat=5.0), math.inf)


def test_growth_validation():
    law = DamageLaw()
    with pytest.raises(InvalidValueError, match=r"^xi: finite values >= 0, got -0\.1$"):
        grow(law, -0.1, 1.0)
    with pytest.raises(InvalidValueError, match=r"^damage_sum: values >= 0 .*, got -1$"):
        grow(law, 0.1, -1.0)
    with pytest.raises(InvalidValueError, match=r"^cycles: values >= 0 .*, got -5$"):
        grow(law, 0.1, 1.0, -5.0)
    with pytest.raises(InvalidValueError, match=r"^xi: finite values >= 0, got nan$"):
        rate(law, np.nan, 1.0)
    with pytest.raises(InvalidValueError, match=r"^xi: finite values >= 0, got inf$"):
        grow(law, [0.1, np.inf], 1.0)
