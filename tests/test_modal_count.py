"""``kernels/modal_count.py`` against the ASTM E1049 rainflow count of whole histories.

The references are independent of the code under test: ``rainflow.rainflow_damage_sum`` (the
vectorised four-point kernel, itself checked against the literal three-point procedure in
tests/test_rainflow.py) and ``rainflow.rainflow_cycles`` (the literal ASTM procedure), on the
whole history; the streaming count cuts the history into blocks anywhere and evaluates only
where a peak can add damage.
"""

from __future__ import annotations

import numpy as np
import pytest

from aerodamage.kernels import modal_count, rainflow
from aerodamage.kernels.damage import DamageLaw


def _reference(hist: np.ndarray, law: DamageLaw) -> tuple[np.ndarray, np.ndarray]:
    """Damage sum and rainflow cycles of every signal of the whole history (n_t, S), by the
    ASTM kernels (the cycles by the literal three-point procedure)."""
    damage = rainflow.rainflow_damage_sum(hist, law.exponent, threshold=law.sigma_ref,
                                          endurance=law.endurance)
    cycles = np.array([rainflow.rainflow_cycles(hist[:, j])[2].sum()
                       for j in range(hist.shape[1])])
    return damage, cycles


def _stream(eta: np.ndarray, sig2: np.ndarray, cuts: np.ndarray, law: DamageLaw,
            stride: int, native: bool | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Count σ = η sig2ᵀ block by block as the Simulator does (blocks share one row, the
    directions carried): the damage by ``count_block`` (compiled where present, or numpy's
    with native=False), the cycles as half the reversals of ``count_reversals``; the history
    starts falling into its first row."""
    rising = np.zeros(sig2.shape[0], dtype=bool)
    rev_dir = rising.copy()
    damage = np.zeros(sig2.shape[0])
    cycles = np.zeros(sig2.shape[0])
    joint = modal_count.joint_operator(sig2)
    edges = [0, *sorted({int(c) for c in cuts}), eta.shape[0] - 1]
    for i, j in zip(edges[:-1], edges[1:], strict=True):
        if j <= i:
            continue
        a, rising = modal_count.count_block(eta[i:j + 1], joint, rising, law.exponent,
                                            law.sigma_ref, law.endurance, stride=stride,
                                            native=native)
        sigma = eta[i:j + 1] @ sig2.T
        for k in range(sig2.shape[0]):
            turns, rev_dir[k] = modal_count.count_reversals(sigma[:, k], bool(rev_dir[k]))
            cycles[k] += 0.5 * turns
        damage += a
    return damage, cycles


def _histories(rng: np.random.Generator) -> list[tuple[np.ndarray, np.ndarray]]:
    """(η (n_t, n), sig2 (S, n)) pairs: smooth modal responses seen through random stress
    operators (with a leading valley row so that the history starts at a trough), and
    integer signals (ties, plateaus, constant signals) through the identity."""
    n_t, n, n_sig = 400, 5, 40
    t = np.arange(n_t)[:, None] * 0.01
    eta = (np.sin(t * rng.uniform(2.0, 9.0, n) + rng.uniform(0, 6, n))
           * rng.uniform(0.2, 1.0, n) + 0.05 * np.sin(t * 47.0 + rng.uniform(0, 6, n)))
    valley = np.zeros((n_t + 1, n + 1))
    valley[1:, :n] = eta
    valley[0, n] = 1.0
    sig2 = np.hstack([rng.normal(size=(n_sig, n)), -50.0 * np.ones((n_sig, 1))])
    ties = rng.integers(-3, 4, size=(n_t, 12)).astype(float)
    ties[:, 0] = 2.0  # constant
    ties[100:180, 1] = ties[100, 1]  # a long plateau
    ties[:50, 2] = 0.0  # a plateau at the start
    ties = np.vstack([np.full((1, 12), -50.0), ties])
    return [(valley, sig2), (ties, np.eye(12))]


def last_direction(sigma: np.ndarray, rising: np.ndarray) -> np.ndarray:
    """(k,) whether each column of sigma (n_t, k) rises into its last row, written out by
    hand: the sign of its last non-zero difference, else the carried ``rising``."""
    expected = rising.copy()
    for j in range(sigma.shape[1]):
        moves = np.flatnonzero(np.diff(sigma[:, j]))
        if moves.size:
            expected[j] = sigma[moves[-1] + 1, j] > sigma[moves[-1], j]
    return expected


@pytest.mark.parametrize("native", [None, False])
@pytest.mark.parametrize("seed", range(6))
def test_streamed_count_equals_the_count_of_the_whole_history(seed: int,
                                                              native: bool | None) -> None:
    """However the history is cut into blocks and whatever the coarse stride, the increments
    add up to the rainflow damage of the whole history, and half the reversals to its
    rainflow cycles: nothing straddling a cut is lost or counted twice, no peak between
    coarse rows is missed. (The history starts at a trough entered falling: its first range
    counts as the first reversal's.) Both the compiled count (where present) and numpy's."""
    rng = np.random.default_rng(seed)
    law = DamageLaw(sigma_ref=0.5 if seed % 2 else 0.0, endurance=0.0 if seed < 3 else 1.0)
    for eta, sig2 in _histories(rng):
        hist = eta @ sig2.T
        whole, counts = _reference(hist, law)
        assert whole.max() > 0.0 and counts.max() >= 5.0
        n_t = hist.shape[0]
        for cuts, stride in ((rng.integers(1, n_t - 1, 30), 16), (np.arange(1, n_t - 1), 4),
                             (np.array([n_t // 2]), 1), (np.array([7, 300]), 37)):
            total, cycles = _stream(eta, sig2, cuts, law, stride, native)
            np.testing.assert_allclose(total, whole, rtol=1e-11, atol=1e-12 * whole.max())
            np.testing.assert_allclose(cycles, counts, rtol=0.0, atol=1e-9)


def test_one_block_equals_the_dense_streaming_reference() -> None:
    """One block of smooth random signals: the damage added equals
    ``rainflow.stream_count_dense`` (the kernel on the whole block less the kernel on its
    first two rows), for strides 1 to 64."""
    rng = np.random.default_rng(7)
    law = DamageLaw(endurance=0.6)
    for trial in range(40):
        n, n_sig = int(rng.integers(2, 9)), int(rng.integers(1, 80))
        n_t = int(rng.integers(3, 500))
        t = np.arange(n_t)[:, None] * rng.uniform(0.002, 0.05)
        eta = np.sin(t * rng.uniform(1.0, 30.0, n) + rng.uniform(0, 6, n))
        sig2 = rng.normal(size=(n_sig, n))
        sigma = eta @ sig2.T
        rising = rng.random(n_sig) < 0.5
        carried = np.where(rising, sigma[0] - 1.0, sigma[0] + 1.0)  # a reversal before row 0
        dense = rainflow.stream_count_dense(np.vstack([carried[None], sigma]), law.exponent,
                                            law.sigma_ref, law.endurance)[0]
        for stride in (1, 3, 16, 64):
            added, _ = modal_count.count_block(eta, modal_count.joint_operator(sig2), rising,
                                               law.exponent, law.sigma_ref, law.endurance,
                                               stride=stride)
            np.testing.assert_allclose(added, dense, rtol=1e-11,
                                       atol=1e-12 * max(dense.max(), 1e-300), err_msg=trial)


def test_the_carried_direction_is_that_of_the_last_non_zero_difference() -> None:
    """Integer-valued signals (plateaus everywhere, also at the end and whole-block): the
    direction ``count_block`` carries is that of each signal's last non-zero difference
    (the carried one if the block never moves), and its damage that of the dense count."""
    rng = np.random.default_rng(12)
    law = DamageLaw(endurance=1.0)
    for trial in range(300):
        n_t, k = int(rng.integers(2, 30)), 6
        sigma = rng.integers(-2, 3, size=(n_t, k)).astype(float)
        sigma[:, 0] = 1.5  # never moves
        rising = rng.random(k) < 0.5
        added, out = modal_count.count_block(sigma, modal_count.joint_operator(np.eye(k)),
                                             rising, law.exponent, law.sigma_ref,
                                             law.endurance, stride=int(rng.integers(1, 9)))
        expected = last_direction(sigma, rising)
        assert np.array_equal(out, expected), trial
        carried = np.where(rising, sigma[0] - 1.0, sigma[0] + 1.0)
        dense = rainflow.stream_count_dense(np.vstack([carried[None], sigma]), law.exponent,
                                            law.sigma_ref, law.endurance)[0]
        np.testing.assert_allclose(added, dense, rtol=1e-12, atol=1e-12, err_msg=trial)


def test_the_envelope_and_the_chord_bounds_hold() -> None:
    """``block_bounds``: every |η_m(t)| is below the envelope, and every sample deviates from
    the chord of its interval by at most curv·L²/8 (the bounds the count's proofs rest on)."""
    rng = np.random.default_rng(3)
    for _ in range(30):
        n_t, n = int(rng.integers(3, 300)), int(rng.integers(1, 6))
        stride = int(rng.integers(1, 40))
        eta = np.cumsum(rng.normal(size=(n_t, n)), axis=0) + rng.normal(size=(n_t, n))
        b = modal_count.block_bounds(eta, stride)
        assert np.all(np.abs(eta) <= b.envelope * (1 + 1e-12))
        for j in range(b.c.size - 1):
            lo, hi = int(b.c[j]), int(b.c[j + 1])
            w = (np.arange(lo, hi + 1) - lo)[:, None] / (hi - lo)
            chord = eta[lo] + w * (eta[hi] - eta[lo])
            dev = np.abs(eta[lo:hi + 1] - chord).max(axis=0)
            assert np.all(dev <= b.curv[j] * (hi - lo) ** 2 / 8 * (1 + 1e-12) + 1e-12)


def test_a_subset_counts_only_its_signals_and_signals_below_the_threshold_add_nothing() -> None:
    rng = np.random.default_rng(11)
    n_t, n = 300, 4
    eta = np.sin(np.arange(n_t)[:, None] * 0.05 * rng.uniform(1, 4, n))
    sig2 = rng.normal(size=(30, n))
    sig2[:5] *= 1e-3  # far below the endurance limit: exactly nothing
    law = DamageLaw(endurance=0.5)
    rising = np.zeros(30, dtype=bool)
    joint = modal_count.joint_operator(sig2)
    full = modal_count.count_block(eta, joint, rising, law.exponent, law.sigma_ref,
                                   law.endurance)
    assert np.all(full[0][:5] == 0.0)
    assert full[0][5:].max() > 0.0
    subset = np.arange(10, 20)
    part = modal_count.count_block(eta, joint, rising, law.exponent, law.sigma_ref,
                                   law.endurance, subset=subset)
    np.testing.assert_array_equal(part[0][subset], full[0][subset])
    np.testing.assert_array_equal(part[1][subset], full[1][subset])
    others = np.setdiff1d(np.arange(30), subset)
    assert np.all(part[0][others] == 0.0) and np.all(part[1][others] == rising[others])
