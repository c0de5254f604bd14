"""Tests of aerodamage.kernels.rainflow: ASTM E1049-85 rainflow counting and the vectorised
damage sums, checked against the standard's worked example, sinusoids and the literal
three-point procedure."""

from __future__ import annotations

from collections import defaultdict

import numpy as np
import pytest

from aerodamage.checks import InvalidValueError
from aerodamage.kernels.rainflow import rainflow_cycles, rainflow_damage_sum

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
    with pytest.raises(InvalidValueError, match=r"^sigma: an array of finite numbers, got "):
        rainflow_damage_sum(np.array([0.0, np.nan, 1.0]), 3.0)
    with pytest.raises(InvalidValueError, match=r"^sigma: an array with the time axis first"):
        rainflow_damage_sum(1.0, 3.0)
    with pytest.raises(InvalidValueError,
                       match=r"^signal_1d: an array with 1 dimension.*, got an array of shape "
                             r"\(4, 2\)$"):
        rainflow_cycles(np.zeros((4, 2)))
