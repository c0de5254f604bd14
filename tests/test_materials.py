"""Tests of aerodamage.kernels.materials against the paper's Table 1 and exact unit conversions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from aerodamage.checks import InvalidValueError
from aerodamage.kernels.materials import (
    AS4_3502,
    MATERIALS,
    PSI,
    DamagedProperties,
    Lamina,
    damaged_properties,
    damaged_properties_as_printed,
    get_material,
    isotropic,
    orthotropic,
    xi_limit,
)

PSI_EXACT = 6894.757293168361  # Pa
LBS2_IN4 = 4.4482216152605 / 0.0254**4  # kg/m^3 per lb s^2/in^4

# Strganac & Kim, Table 1: xi, E1 [1e6 psi], E2 [1e6 psi], nu12 (printed rounding).
TABLE1 = [
    (0.00, 19.80, 1.45, 0.30),
    (0.10, 19.76, 1.33, 0.29),
    (0.20, 19.71, 1.20, 0.27),
    (0.30, 19.67, 1.08, 0.25),
    (0.40, 19.63, 0.96, 0.22),
]


def _round_half_up(x: float, decimals: int = 2) -> float:
    return math.floor(x * 10**decimals + 0.5) / 10**decimals


@pytest.mark.parametrize("xi, e1, e2, nu", TABLE1)
@pytest.mark.parametrize("quantity", ["E1", "E2", "nu12"])
def test_table1_every_entry(xi: float, e1: float, e2: float, nu: float, quantity: str) -> None:
    p = damaged_properties(AS4_3502, xi)
    value = {"E1": p.E1 / PSI_EXACT / 1e6, "E2": p.E2 / PSI_EXACT / 1e6, "nu12": p.nu12}[quantity]
    expected = {"E1": e1, "E2": e2, "nu12": nu}[quantity]
    assert _round_half_up(float(value)) == pytest.approx(expected, abs=1e-9)


def test_table1_vectorised_matches_scalar_and_shape() -> None:
    xi = np.array([[0.0, 0.1], [0.3, 0.4]])
    p = damaged_properties(AS4_3502, xi)
    for field in ("E1", "E2", "nu12", "G12"):
        assert np.shape(getattr(p, field)) == (2, 2)
    assert float(p.E2[1, 1]) == pytest.approx(float(damaged_properties(AS4_3502, 0.4).E2))
    assert isinstance(p, DamagedProperties)
    assert np.shape(damaged_properties(AS4_3502, 0.2).E1) == ()


def test_g12_unchanged_for_c13_zero() -> None:
    p = damaged_properties(AS4_3502, np.array([0.0, 0.2, 0.4]))
    np.testing.assert_allclose(p.G12, 0.7e6 * PSI_EXACT, rtol=1e-15)


def test_undamaged_si_values_exact() -> None:
    assert PSI == pytest.approx(PSI_EXACT, rel=1e-15)
    m = AS4_3502
    assert m.E1 == pytest.approx(19.80e6 * PSI_EXACT, rel=1e-15)
    assert m.E2 == pytest.approx(1.45e6 * PSI_EXACT, rel=1e-15)
    assert m.G12 == pytest.approx(0.7e6 * PSI_EXACT, rel=1e-15)
    assert m.nu12 == 0.30
    assert m.rho == pytest.approx(1.4488e-4 * LBS2_IN4, rel=1e-15)
    assert m.rho == pytest.approx(1548.3174, rel=1e-7)
    assert m.C3 == pytest.approx(-0.627e6 * PSI_EXACT, rel=1e-15)
    assert m.C8 == pytest.approx(-0.329e6 * PSI_EXACT, rel=1e-15)
    assert m.C16 == pytest.approx(-0.564e6 * PSI_EXACT, rel=1e-15)
    assert m.C13 == 0.0
    p = damaged_properties(m, 0.0)
    assert float(p.E1) == m.E1 and float(p.E2) == m.E2 and float(p.nu12) == m.nu12


def _printed_by_hand(xi: float) -> tuple[float, float, float]:
    """Eqs. (16)-(18) exactly as printed, with the printed constants, in psi."""
    E1, E2, nu, C3, C8, C16 = 19.80e6, 1.45e6, 0.30, -0.627e6, -0.329e6, -0.564e6
    nu21 = nu * E2 / E1
    e1 = E1 + 2 * xi * (C3 + C8 * nu**2 - C16 * nu)
    e2 = E2 + 2 * xi * (C8 + C3 * nu21**2 - C16 * nu21)
    n = nu + xi * (1 - nu * nu21) / E2 * (C16 - 2 * C8 * nu)
    return e1 / 1e6, e2 / 1e6, n


def test_printed_equations_do_not_reproduce_table1() -> None:
    """Documents the misprint: the printed Eqs. (16)-(18) miss every damaged entry."""
    mismatches = 0
    for xi, e1, e2, nu in TABLE1[1:]:
        hand = _printed_by_hand(xi)
        p = damaged_properties_as_printed(AS4_3502, xi)
        code = (float(p.E1) / PSI_EXACT / 1e6, float(p.E2) / PSI_EXACT / 1e6, float(p.nu12))
        np.testing.assert_allclose(code, hand, rtol=1e-12)
        for v, t in zip(hand, (e1, e2, nu), strict=True):
            mismatches += _round_half_up(v) != pytest.approx(t, abs=1e-9)
    assert mismatches == 12
    # e.g. at xi = 0.4 the printed equations give E2 = 1.20e6 psi (Table 1: 0.96e6 psi)
    assert _round_half_up(_printed_by_hand(0.4)[1]) == pytest.approx(1.20)


def test_undamaged_e2_in_eq18_fails_table1() -> None:
    """Reading (b): with the undamaged E2 in Eq. (18), nu12(0.3) rounds to 0.26, not 0.25."""
    E2, nu, C3, C16 = 1.45e6, 0.30, -0.627e6, -0.564e6
    nu21 = nu * E2 / 19.80e6
    nu_03 = nu + 0.3 * (1 - nu * nu21) / E2 * (C16 - 2 * C3 * nu)
    assert _round_half_up(nu_03) == pytest.approx(0.26)


def test_xi_limit_as4() -> None:
    # nu12^d = 0: nu12 E2 + xi [2 nu12 a2 + (1 - nu12 nu21)(C16 - 2 C3 nu12)] = 0 (psi units)
    E1, E2, nu, C3, C8, C16 = 19.80e6, 1.45e6, 0.30, -0.627e6, -0.329e6, -0.564e6
    nu21 = nu * E2 / E1
    a2 = C3 + C8 * nu21**2 - C16 * nu21
    k = (1 - nu * nu21) * (C16 - 2 * C3 * nu)
    expected = -nu * E2 / (2 * nu * a2 + k)
    lim = xi_limit(AS4_3502)
    assert lim == pytest.approx(expected, rel=1e-10)
    assert lim == pytest.approx(0.78319, abs=1e-5)
    p = damaged_properties(AS4_3502, 0.999 * lim)
    assert float(p.nu12) > 0 and float(p.E2) > 0


def test_xi_limit_damage_insensitive_is_infinite() -> None:
    al = isotropic("Al", 70e9, 0.33, 2700.0)
    assert xi_limit(al) == math.inf
    assert float(damaged_properties(al, 5.0).E1) == 70e9


def test_xi_limit_stiffness_bound() -> None:
    # only C3 (transverse in the adopted reading) non-zero and nu12 = 0: E2^d = E2 + 2 xi C3
    lam = orthotropic("t", 100e9, 10e9, 0.0, 5e9, 1500.0, C3=-10e9)
    assert xi_limit(lam) == pytest.approx(0.5, rel=1e-12)


@pytest.mark.parametrize("bad", [-0.1, math.nan, math.inf, 0.8, 1.5])
def test_damaged_properties_rejects_bad_xi(bad: float) -> None:
    with pytest.raises(InvalidValueError, match=r"^xi: ") as err:
        damaged_properties(AS4_3502, bad)
    assert "xi_limit" in str(err.value)


def test_damaged_properties_rejects_bad_entry_in_array() -> None:
    with pytest.raises(ValueError, match=r"^xi: .*\[0, 0\.78.*, got 0\.9$"):
        damaged_properties(AS4_3502, np.array([0.1, 0.9, 0.2]))


@pytest.mark.parametrize(
    "kwargs, field",
    [
        (dict(E1=-1.0), "E1"),
        (dict(E2=0.0), "E2"),
        (dict(G12=-5.0), "G12"),
        (dict(rho=0.0), "rho"),
        (dict(nu12=-0.1), "nu12"),
        (dict(nu12=0.9, E1=1.0, E2=4.0), "nu12"),
        (dict(E1=math.nan), "E1"),
        (dict(C3=math.inf), "C3"),
    ],
)
def test_lamina_validation(kwargs: dict, field: str) -> None:
    base = dict(name="x", E1=140e9, E2=10e9, nu12=0.3, G12=5e9, rho=1600.0)
    base.update(kwargs)
    with pytest.raises(InvalidValueError, match=rf"^{field}: .*, got "):
        Lamina(**base)


def test_lamina_nu12_message_names_range() -> None:
    with pytest.raises(ValueError, match=r"^nu12: .*sqrt\(E1/E2\)\) = \[0, 0\.5\), got 0\.9$"):
        Lamina("x", E1=1.0, E2=4.0, nu12=0.9, G12=1.0, rho=1.0)


def test_isotropic_constructor() -> None:
    m = isotropic("steel", 200e9, 0.3, 7850.0)
    assert m.G12 == pytest.approx(200e9 / 2.6)
    assert m.E1 == m.E2 == 200e9
    assert (m.C3, m.C8, m.C13, m.C16) == (0.0, 0.0, 0.0, 0.0)


def test_registry() -> None:
    assert get_material("AS4/3502") is AS4_3502
    assert MATERIALS["AS4/3502"] is AS4_3502
    with pytest.raises(InvalidValueError, match=r"^material: .*'AS4/3502'.*, got 'unobtainium'"):
        get_material("unobtainium")
