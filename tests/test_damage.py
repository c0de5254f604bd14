"""Tests of aerodamage.kernels.damage: growth law, exact saturating update, rainflow counting
(ASTM E1049-85), cycle-jump control. Checked against closed forms and published examples."""

from __future__ import annotations

import math
from collections import defaultdict

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from aerodamage.kernels.damage import (
    DEFAULT_N,
    DEFAULT_REFERENCE_RATE,
    DEFAULT_REFERENCE_STRESS,
    DEFAULT_XI_SAT,
    DamageLaw,
    block_damage_sum,
    check_saturation,
    cycles_to_reach,
    grow,
    jump_error_estimate,
    jump_size,
    rainflow_cycles,
    rainflow_damage_sum,
    rate,
)
from aerodamage.kernels.materials import AS4_3502, xi_limit

# ASTM E1049-85, Fig. 6 / X1 rainflow example history and its cycle table
# (range: cycles), half cycles counted 0.5.
ASTM_HISTORY = [-2.0, 1.0, -3.0, 5.0, -1.0, 3.0, -4.0, 4.0, -2.0]
ASTM_TABLE = {3.0: 0.5, 4.0: 1.5, 6.0: 0.5, 8.0: 1.0, 9.0: 0.5}


def reference_sum(x, m, threshold=0.0, driving="peak", periodic=False, min_range=0.0):
    """Damage sum of one signal from the literal ASTM counting of rainflow_cycles."""
    r, mu, c = rainflow_cycles(x, periodic=periodic)
    hi, lo = mu + r / 2.0, mu - r / 2.0
    if driving == "peak":
        sb = np.maximum(hi - threshold, 0.0)
    else:
        sb = np.maximum(np.maximum(hi, 0.0) - np.maximum(lo, 0.0) - threshold, 0.0)
    d = c * sb**m
    d[r <= min_range] = 0.0
    return float(d.sum())


# --------------------------------------------------------------------------------------
# Rainflow: ASTM example
# --------------------------------------------------------------------------------------


def test_astm_example_table():
    ranges, means, counts = rainflow_cycles(ASTM_HISTORY)
    table: dict[float, float] = defaultdict(float)
    for r, c in zip(ranges, counts, strict=True):
        table[float(r)] += float(c)
    assert dict(table) == ASTM_TABLE
    # cycle by cycle, in the order of the standard's procedure (X1 walk-through)
    np.testing.assert_array_equal(ranges, [3, 4, 4, 8, 9, 8, 6])
    np.testing.assert_array_equal(counts, [0.5, 0.5, 1.0, 0.5, 0.5, 0.5, 0.5])
    np.testing.assert_array_equal(means, [-0.5, -1.0, 1.0, 1.0, 0.5, 0.0, 1.0])
    assert counts.sum() == 4.0


def test_astm_example_damage_sum_by_hand():
    x = np.array(ASTM_HISTORY)
    # peaks of the cycles: (-2,1)h:1 (1,-3)h:1 (-1,3)f:3 (-3,5)h:5 (5,-4)h:5 (-4,4)h:4 (4,-2)h:4
    assert rainflow_damage_sum(x, 3.0) == pytest.approx(
        0.5 * 1 + 0.5 * 1 + 27 + 0.5 * 125 + 0.5 * 125 + 0.5 * 64 + 0.5 * 64
    )  # = 217
    # threshold 1: sigma_bar = peak - 1
    assert rainflow_damage_sum(x, 3.0, threshold=1.0) == pytest.approx(8 + 32 + 32 + 13.5 + 13.5)
    # shifted up by 3, exponent 1: peak vs tensile part of the range differ
    y = x + 3.0  # 1, 4, 0, 8, 2, 6, -1, 7, 1
    assert rainflow_damage_sum(y, 1.0) == pytest.approx(2 + 2 + 6 + 4 + 4 + 3.5 + 3.5)
    assert rainflow_damage_sum(y, 1.0, driving="range") == pytest.approx(
        1.5 + 2 + 4 + 4 + 4 + 3.5 + 3
    )
    # shifted down: only the tensile excursions count
    z = x - 3.0  # -5, -2, -6, 2, -4, 0, -7, 1, -5
    assert rainflow_damage_sum(z, 1.0) == pytest.approx(1 + 1 + 0.5 + 0.5)
    # 0-d result for a 1-D history; agrees with the literal ASTM counting
    assert np.shape(rainflow_damage_sum(x, 3.0)) == ()
    assert rainflow_damage_sum(x, 3.0) == pytest.approx(reference_sum(x, 3.0))


def test_plateaus_and_oversampling_do_not_change_the_count():
    x = np.array(ASTM_HISTORY)
    # linear interpolation (non-reversal samples) plus repeated samples (plateaus)
    fine = np.interp(np.linspace(0, len(x) - 1, 801), np.arange(len(x)), x)
    fine = np.repeat(fine, 3)
    r0, m0, c0 = rainflow_cycles(x)
    r1, m1, c1 = rainflow_cycles(fine)
    np.testing.assert_allclose(r1, r0, atol=1e-12)
    np.testing.assert_allclose(m1, m0, atol=1e-12)
    np.testing.assert_array_equal(c1, c0)
    assert rainflow_damage_sum(fine, 3.0) == pytest.approx(217.0)


# --------------------------------------------------------------------------------------
# Rainflow: sinusoids
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("m", [1.0, 5.0, 7.0])
def test_sinusoid_sampled_at_peaks(m):
    S, N, P = 3.0e7, 12, 64
    k = np.arange(N * P + 1)
    x = S * np.cos(2 * np.pi * k / P)  # starts and ends at a peak
    ranges, _, counts = rainflow_cycles(x)
    assert counts.sum() == pytest.approx(N)
    np.testing.assert_allclose(ranges, 2 * S, rtol=1e-12)
    assert rainflow_damage_sum(x, m) == pytest.approx(N * S**m, rel=1e-12)
    # starting at the mean: N - 1/2 cycles of 2S and two half cycles of S, same damage
    y = S * np.sin(2 * np.pi * k / P)
    ranges, _, counts = rainflow_cycles(y)
    big = np.isclose(ranges, 2 * S, rtol=1e-12)
    assert counts[big].sum() == pytest.approx(N - 0.5)
    np.testing.assert_allclose(ranges[~big], S, rtol=1e-12)
    assert counts[~big].sum() == pytest.approx(1.0)
    assert rainflow_damage_sum(y, m) == pytest.approx(N * S**m, rel=1e-12)
    # a repeating block: exactly N closed cycles
    assert rainflow_damage_sum(y[:-1], m, periodic=True) == pytest.approx(N * S**m, rel=1e-12)


def test_compressive_sinusoid_gives_no_damage():
    S, N, P = 2.0e7, 10, 64
    x = -2 * S + S * np.sin(2 * np.pi * np.arange(N * P + 1) / P)
    assert rainflow_damage_sum(x, 7.0) == 0.0
    assert rainflow_damage_sum(x, 7.0, driving="range") == 0.0
    assert rainflow_damage_sum(x, 7.0, periodic=True) == 0.0


@pytest.mark.parametrize("phase", [0.0, 0.1, 0.77, 1.9, 3.3, 5.0])
def test_sinusoid_phase_and_sampling_independence(phase):
    S, N, P, m = 1.0, 20, 64, 7.0
    t = np.arange(N * P + 1) / P
    x = S * np.sin(2 * np.pi * t + phase)
    # N periods as a repeating block: N cycles of peak S, whatever the phase. Sampling
    # misses a peak by at most half a spacing: 1 - cos(pi/64) = 0.12 %, 0.84 % in S^7.
    assert rainflow_damage_sum(x[:-1], m, periodic=True) == pytest.approx(N * S**m, rel=0.01)
    # as an open history, the residue adds at most one extra half cycle of peak <= S
    # (e.g. the opening half cycle when the history starts high and descending)
    open_sum = float(rainflow_damage_sum(x, m))
    assert N * S**m * 0.99 <= open_sum <= (N + 0.5) * S**m
    # irregular sampling: instants jittered by up to 0.2 sample spacings. Peaks are then
    # missed by up to 0.7 spacings, 1 - cos(2 pi 0.7/64) = 0.24 %, i.e. <= 1.7 % in S^7.
    rng = np.random.default_rng(int(phase * 100))
    tj = (np.arange(N * P) + rng.uniform(-0.2, 0.2, N * P)) / P
    xj = S * np.sin(2 * np.pi * tj + phase)
    assert rainflow_damage_sum(xj, m, periodic=True) == pytest.approx(N * S**m, rel=0.017)


# --------------------------------------------------------------------------------------
# Rainflow: vectorisation, periodic histories, edge cases
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["normal", "integer", "random_walk"])
def test_vectorised_equals_per_signal(kind):
    rng = np.random.default_rng({"normal": 1, "integer": 2, "random_walk": 3}[kind])
    shape = (500, 7, 3)
    if kind == "normal":
        X = rng.normal(size=shape)
    elif kind == "integer":  # many exact ties and plateaus
        X = rng.integers(-3, 4, size=shape).astype(float)
    else:
        X = np.round(np.cumsum(rng.normal(size=shape), axis=0), 1)
    flat = X.reshape(shape[0], -1)
    for periodic in (False, True):
        for driving, thr, m in (("peak", 0.0, 3.0), ("range", 0.5, 2.5), ("peak", 0.7, 7.0)):
            got = rainflow_damage_sum(X, m, threshold=thr, driving=driving, periodic=periodic)
            assert got.shape == (7, 3)
            want = [
                reference_sum(flat[:, j], m, thr, driving, periodic) for j in range(flat.shape[1])
            ]
            np.testing.assert_allclose(got.ravel(), want, rtol=1e-12, atol=1e-12)


def test_min_range_gate():
    rng = np.random.default_rng(5)
    X = rng.normal(size=(300, 4))
    got = rainflow_damage_sum(X, 3.0, min_range=0.8)
    want = [reference_sum(X[:, j], 3.0, min_range=0.8) for j in range(4)]
    np.testing.assert_allclose(got, want, rtol=1e-12)
    assert np.all(got < rainflow_damage_sum(X, 3.0))


def test_periodic_equals_rotation_to_the_highest_sample():
    rng = np.random.default_rng(11)
    for _ in range(50):
        x = rng.normal(size=rng.integers(3, 40))
        i = int(np.argmax(x))
        rotated = np.concatenate([x[i:], x[: i + 1]])  # one period, closed at the maximum
        assert rainflow_damage_sum(x, 3.0, periodic=True) == pytest.approx(
            rainflow_damage_sum(rotated, 3.0), rel=1e-12
        )
        r, _, c = rainflow_cycles(x, periodic=True)
        r2, _, c2 = rainflow_cycles(rotated)
        assert np.sort(r[c == 1.0]).tolist() == pytest.approx(np.sort(r2[c2 == 1.0]).tolist())


def test_periodic_block_matches_repeated_history():
    rng = np.random.default_rng(12)
    x = rng.normal(size=200) + 0.5
    m, reps = 3.0, 6
    per_block = rainflow_damage_sum(x, m, periodic=True)
    tiled = rainflow_damage_sum(np.tile(x, reps), m)
    # differs only by the open ends: at most one largest cycle
    assert abs(tiled - reps * per_block) <= x.max() ** m
    # the repeated history of the repeated block is the same repeating load
    assert rainflow_damage_sum(np.tile(x, reps), m, periodic=True) == pytest.approx(
        reps * per_block, rel=1e-12
    )


def test_rainflow_edge_cases():
    assert rainflow_damage_sum(np.zeros((1, 3)), 3.0).tolist() == [0.0, 0.0, 0.0]
    assert rainflow_damage_sum(np.zeros((0, 2, 2)), 3.0).shape == (2, 2)
    const = np.full((50, 2), 3.0e7)  # static tension: no cycles, no growth
    assert rainflow_damage_sum(const, 7.0).tolist() == [0.0, 0.0]
    assert rainflow_damage_sum(const, 7.0, periodic=True).tolist() == [0.0, 0.0]
    r, m, c = rainflow_cycles([1.0, 1.0, 1.0])
    assert r.size == m.size == c.size == 0
    # two samples: one half cycle
    assert rainflow_damage_sum([0.0, 2.0], 2.0) == pytest.approx(0.5 * 4.0)
    r, m, c = rainflow_cycles([0.0, 2.0])
    assert (r.tolist(), m.tolist(), c.tolist()) == ([2.0], [1.0], [0.5])
    # a mixed batch: constant, two-sample and long signals side by side
    X = np.zeros((40, 3))
    X[:, 1] = np.linspace(0, 1, 40)
    X[:, 2] = np.sin(np.arange(40.0))
    got = rainflow_damage_sum(X, 2.0)
    np.testing.assert_allclose(got, [reference_sum(X[:, j], 2.0) for j in range(3)], rtol=1e-12)


def test_rainflow_validation():
    with pytest.raises(ValueError, match="exponent"):
        rainflow_damage_sum(np.zeros((5, 2)), 0.0)
    with pytest.raises(ValueError, match="threshold"):
        rainflow_damage_sum(np.zeros((5, 2)), 3.0, threshold=-1.0)
    with pytest.raises(ValueError, match="driving"):
        rainflow_damage_sum(np.zeros((5, 2)), 3.0, driving="mean")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="min_range"):
        rainflow_damage_sum(np.zeros((5, 2)), 3.0, min_range=-0.1)
    with pytest.raises(ValueError, match="non-finite"):
        rainflow_damage_sum(np.array([0.0, np.nan, 1.0]), 3.0)
    with pytest.raises(ValueError, match="time axis"):
        rainflow_damage_sum(1.0, 3.0)
    with pytest.raises(ValueError, match="one-dimensional"):
        rainflow_cycles(np.zeros((4, 2)))


# --------------------------------------------------------------------------------------
# Growth law
# --------------------------------------------------------------------------------------


def test_default_law():
    law = DamageLaw()
    assert law.n == DEFAULT_N == 3.0
    assert law.exponent == 7.0
    assert law.xi_sat == DEFAULT_XI_SAT == 0.4
    assert law.sigma_ref == 0.0
    # the default coefficient: 1e-6 xi per cycle at a 25 MPa peak
    assert law.rate_coefficient * DEFAULT_REFERENCE_STRESS**7 == pytest.approx(
        DEFAULT_REFERENCE_RATE
    )
    assert float(rate(law, 0.0, DEFAULT_REFERENCE_STRESS**7)) == pytest.approx(1e-6)
    check_saturation(law, xi_limit(AS4_3502))  # 0.4 < 0.783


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
    with pytest.raises(ValueError, match="sigma"):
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
    # and it is the solution of the ODE dxi/dN = c D (1 - xi/xi_sat)
    x0, d0, n0 = 0.05, 30e6**7, 4e4
    sol = solve_ivp(
        lambda N, y: c * d0 * (1 - y / s), (0, n0), [x0], rtol=1e-12, atol=1e-15
    )
    assert float(grow(law, x0, d0, n0)) == pytest.approx(sol.y[0, -1], rel=1e-9)


def test_small_steps_converge_to_one_large_step():
    law = DamageLaw()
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


def test_constant_amplitude_cycles_to_reach_xi():
    law = DamageLaw.from_rate(1e-6, 25e6)
    c, m, s = law.rate_coefficient, law.exponent, law.xi_sat
    for sigma in (15e6, 25e6, 40e6):
        for target in (0.05, 0.2, 0.39):
            n_analytic = -(s / (c * sigma**m)) * math.log(1 - target / s)
            assert float(cycles_to_reach(law, target, sigma**m)) == pytest.approx(n_analytic)
            # one full cycle of peak sigma per block, counted from an actual history
            x = sigma * np.cos(2 * np.pi * np.arange(65) / 64)
            d = float(block_damage_sum(law, x))
            assert d == pytest.approx(sigma**m, rel=1e-12)
            assert float(grow(law, 0.0, d, n_analytic)) == pytest.approx(target, rel=1e-10)
    assert float(cycles_to_reach(law, 0.4, 1e50)) == math.inf
    assert float(cycles_to_reach(law, 0.1, 0.0)) == math.inf
    assert float(cycles_to_reach(law, 0.1, 1e50, xi0=0.2)) == 0.0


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
    "kwargs, name",
    [
        ({"k": -1.0}, "DamageLaw.k"),
        ({"k": math.nan}, "DamageLaw.k"),
        ({"n": 0.0}, "DamageLaw.n"),
        ({"n": 11.0}, "DamageLaw.n"),
        ({"C_m": 0.0}, "DamageLaw.C_m"),
        ({"V_L": -2.0}, "DamageLaw.V_L"),
        ({"alpha_ref": 0.0}, "DamageLaw.alpha_ref"),
        ({"xi_sat": 0.0}, "DamageLaw.xi_sat"),
        ({"xi_sat": math.inf}, "DamageLaw.xi_sat"),
        ({"sigma_ref": -1.0}, "DamageLaw.sigma_ref"),
        ({"n": "3"}, "DamageLaw.n"),
        ({"k": True}, "DamageLaw.k"),
    ],
)
def test_law_validation_names_the_parameter(kwargs, name):
    with pytest.raises(ValueError, match=name.replace(".", r"\.")) as err:
        DamageLaw(**kwargs)
    assert "allowed" in str(err.value)


def test_saturation_must_stay_below_the_lamina_limit():
    lim = xi_limit(AS4_3502)
    assert lim == pytest.approx(0.78319, abs=1e-5)
    check_saturation(DamageLaw(xi_sat=0.78), lim)
    with pytest.raises(ValueError, match=r"DamageLaw\.xi_sat.*0\.78"):
        check_saturation(DamageLaw(xi_sat=0.79), lim)
    with pytest.raises(ValueError, match="xi_limit"):
        check_saturation(DamageLaw(), -1.0)
    check_saturation(DamageLaw(xi_sat=5.0), math.inf)


def test_growth_validation():
    law = DamageLaw()
    with pytest.raises(ValueError, match="xi"):
        grow(law, -0.1, 1.0)
    with pytest.raises(ValueError, match="damage_sum"):
        grow(law, 0.1, -1.0)
    with pytest.raises(ValueError, match="cycles"):
        grow(law, 0.1, 1.0, -5.0)
    with pytest.raises(ValueError, match="xi"):
        rate(law, np.nan, 1.0)
    with pytest.raises(ValueError, match="max_dxi"):
        jump_size(0.1, 1e-6, 1e-6, max_dxi=0.0)
    with pytest.raises(ValueError, match="N_max"):
        jump_size(0.1, 1e-6, 1e-6, max_dxi=0.01, N_min=10.0, N_max=5.0)
    with pytest.raises(ValueError, match="spacing"):
        jump_size(0.1, 1e-6, 1e-6, max_dxi=0.01, spacing=0.0)
    with pytest.raises(ValueError, match="atol"):
        jump_size(0.1, 1e-6, 1e-6, max_dxi=0.01, atol=-1.0)
    with pytest.raises(ValueError, match="finite"):
        jump_size(0.1, np.inf, 1e-6, max_dxi=0.01)


# --------------------------------------------------------------------------------------
# Cycle jumps
# --------------------------------------------------------------------------------------


def test_jump_size_limits():
    xi = np.array([0.0, 0.1, 0.2])
    r = np.array([1e-6, 4e-6, 2e-6])
    # constant rates: only the increment criterion, dN = max_dxi / max rate
    assert jump_size(xi, r, r, max_dxi=0.02) == pytest.approx(5000.0)
    assert jump_size(xi, r, r, max_dxi=0.02, N_max=1000.0) == 1000.0
    assert jump_size(xi, r, r, max_dxi=1e-9, N_min=1.0) == 1.0
    # nothing grows: N_max
    assert jump_size(xi, 0 * r, 0 * r, max_dxi=0.02) == math.inf
    assert jump_size(xi, 0 * r, 0 * r, max_dxi=0.02, N_max=1e6) == 1e6
    # changing rates: second-order limit sqrt(2 tol / |r'|), r' = dr / spacing
    r_prev = r - np.array([0.0, 1e-9, 4e-9])  # r' = 1e-11 at spacing 100 (largest, last)
    n = jump_size(xi, r, r_prev, max_dxi=0.02, spacing=100.0, atol=1e-4)
    assert n == pytest.approx(math.sqrt(2 * 1e-4 / 4e-11))
    est = jump_error_estimate(r, r_prev, n, spacing=100.0)
    assert est.max() == pytest.approx(1e-4)
    # rtol adds |xi| rtol to the tolerance
    n2 = jump_size(xi, r, r_prev, max_dxi=0.02, spacing=100.0, atol=1e-4, rtol=1e-3)
    assert n2 == pytest.approx(math.sqrt(2 * (1e-4 + 0.2e-3) / 4e-11))
    # Cojocaru-Karlsson slope criterion: |r_jump - r| <= q |r|
    n3 = jump_size(xi, r, r_prev, max_dxi=1.0, spacing=100.0, atol=1.0, q=0.05)
    slope_change = np.abs(r - r_prev) / 100.0 * n3
    assert np.all(slope_change <= 0.05 * np.abs(r) * (1 + 1e-12))
    assert np.any(np.isclose(slope_change, 0.05 * np.abs(r)))
    # step-growth cap relative to the previous jump
    assert jump_size(xi, r, r, max_dxi=0.02, spacing=300.0, max_growth=2.0) == 600.0
    with pytest.raises(ValueError, match="max_growth"):
        jump_size(xi, r, r, max_dxi=0.02, max_growth=0.5)


def _exact(f, y0, n):
    return solve_ivp(f, (0.0, n), y0, method="DOP853", rtol=1e-12, atol=1e-16).y[:, -1]


def _run_jumps(law, stress, atol, n_end, record_local=None):
    """The intended evolution loop: compute a block at the current damage (damage sum
    D(xi)), choose the jump from the rates at the current xi, grow exactly with D frozen."""
    xi = np.zeros(stress(np.zeros(1)).shape)
    n, d_prev, spacing, steps = 0.0, None, 1.0, 0
    while n < n_end:
        d_now = stress(xi) ** law.exponent
        if d_prev is None:
            dn = 1.0  # first block: no rate history yet
        else:
            dn = jump_size(xi, rate(law, xi, d_now), rate(law, xi, d_prev),
                           max_dxi=0.02, spacing=spacing, atol=atol)
        dn = min(dn, n_end - n)
        new = grow(law, xi, d_now, dn)
        if record_local is not None:
            record_local.append((xi.copy(), dn, new))
        xi, n, d_prev, spacing, steps = new, n + dn, d_now, dn, steps + 1
    return xi, steps


def test_cycle_jumps_keep_the_local_error_within_tolerance():
    law = DamageLaw.from_rate(1e-5, 30e6)
    c, m, s = law.rate_coefficient, law.exponent, law.xi_sat
    sig0 = np.array([20e6, 25e6, 30e6])
    gam = np.array([1.0, 0.5, 1.5])  # stress grows as damage redistributes the load

    def stress(xi):
        return sig0 * (1 + gam * xi)

    def ode(_n, y):
        return c * stress(y) ** m * (1 - y / s)

    n_end = 3e5
    exact_end = _exact(ode, np.zeros(3), n_end)
    errors = []
    for atol in (1e-4, 1e-5):
        local: list = []
        xi, steps = _run_jumps(law, stress, atol, n_end, local)
        # error per jump against the exact ODE from the same state: within the tolerance
        worst = max(float(np.abs(new - _exact(ode, x0, dn)).max()) for x0, dn, new in local)
        assert worst <= 1.5 * atol
        assert steps < n_end / 500  # and far fewer evaluations than cycles
        errors.append(float(np.abs(xi - exact_end).max()))
    assert errors[1] < errors[0] < 0.02
    # with a frozen stress field the exact update makes any jump exact
    law2 = DamageLaw()
    xi, steps = _run_jumps(law2, lambda xi: np.full(xi.shape, 25e6), 1e-6, 1e6)
    want = grow(law2, np.zeros(1), (25e6) ** 7, 1e6)
    np.testing.assert_allclose(xi, want, rtol=1e-12)


def test_cycle_jumps_with_euler_extrapolation():
    # generic use: rates at successive states, xi += dN * rate. (The rate's slope keeps
    # its sign here; where it passes through zero the second-order estimate is optimistic,
    # see jump_size's max_growth.)
    a, s, b = 2e-5, 0.4, 1.0

    def ode(_n, y):
        return a * (1 + b * y) * (1 - y / s)

    n_end = 1e5
    for atol in (1e-4, 1e-5):
        xi, n, r_prev, spacing = np.array([0.0]), 0.0, None, 1.0
        worst, steps = 0.0, 0
        while n < n_end:
            r_now = ode(0, xi)
            dn = 1.0 if r_prev is None else jump_size(
                xi, r_now, r_prev, max_dxi=0.02, spacing=spacing, atol=atol
            )
            dn = min(dn, n_end - n)
            new = xi + dn * r_now
            worst = max(worst, float(np.abs(new - _exact(ode, xi, dn)).max()))
            xi, n, r_prev, spacing, steps = new, n + dn, r_now, dn, steps + 1
        assert worst <= 1.5 * atol
        assert steps < n_end / 100
        assert float(abs(xi[0] - _exact(ode, [0.0], n_end)[0])) < 30 * atol
