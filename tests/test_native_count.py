"""The compiled streaming count (``kernels/_native/count.c`` through ``modal_count``) against
its numpy twin, the dense rainflow kernel and the ASTM E1049 reference.

Tolerance: the compiled count sums each stress σ_t = Σ_m η_t,m S_m in the mode order where
numpy's BLAS sums in its own order, so the two see stresses that differ by round-off (~1e-16
of the signal's envelope); the damage sums agree to rtol 1e-11 (atol 1e-12 of the largest),
far above that and far below anything physical, and the directions carried agree exactly
(the test signals have no differences at round-off level). Integer-valued signals (exact
arithmetic either way) agree to 1e-12. Against itself the compiled count is exact: its
answer does not depend on the stride, bit for bit (every stress it decides on is the same
sum wherever it is computed), which the tests check with ``array_equal``.
"""

from __future__ import annotations

import os
from typing import Any

import numpy as np
import pytest
from test_modal_count import last_direction

from aerodamage.analysis.simulator import Simulator, SimulatorSettings
from aerodamage.case.loader import load_case
from aerodamage.kernels import _native, modal_count, rainflow

DISABLED = os.environ.get("AERODAMAGE_NATIVE", "1") == "0"
needs_lib = pytest.mark.skipif(not modal_count.native_available(),
                               reason=f"no compiled count: {_native.disabled_reason()}")

#: (σ_ref, endurance, exponent): σ_ref above / below the endurance limit, none, integer and
#: non-integer exponents
LAWS = [(0.0, 0.6, 7.0), (0.8, 0.3, 3.0), (0.2, 0.9, 2.5), (0.5, 0.5, 1.0), (0.0, 0.0, 4.0),
        (0.1, 0.0, 1.7)]


def test_the_library_is_there() -> None:
    """Where the environment does not disable it, the compiled count is loaded (a stale or
    missing build falls back to numpy silently: this test makes it loud)."""
    if DISABLED:
        assert not modal_count.native_available()
        pytest.skip("AERODAMAGE_NATIVE=0")
    assert modal_count.native_available(), _native.disabled_reason()


def _both(eta: np.ndarray, joint: np.ndarray, rising: np.ndarray, law: tuple[float, ...],
          stride: int, subset: Any = None, counter: Any = None
          ) -> tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    sr, en, m = law
    ref = modal_count.count_block(eta, joint, rising, m, sr, en, stride=stride, subset=subset,
                                  native=False)
    got = modal_count.count_block(eta, joint, rising, m, sr, en, stride=stride, subset=subset,
                                  counter=counter)
    return ref, got


def _dense(sigma: np.ndarray, rising: np.ndarray, law: tuple[float, ...]) -> np.ndarray:
    """The dense reference of one block: the kernel on the block behind a reversal in the
    carried direction, less the kernel on that reversal's pair (``stream_count_dense``)."""
    sr, en, m = law
    carried = np.where(rising, sigma[0] - 1.0, sigma[0] + 1.0)
    return rainflow.stream_count_dense(np.vstack([carried[None], sigma]), m, sr, en)[0]


def _close(a: np.ndarray, b: np.ndarray, rtol: float = 1e-11, msg: Any = "") -> None:
    np.testing.assert_allclose(a, b, rtol=rtol, atol=1e-12 * max(float(np.max(b, initial=0.0)),
                                                                  1e-300), err_msg=str(msg))


def _smooth(rng: np.random.Generator, n_t: int, n: int) -> np.ndarray:
    t = np.arange(n_t)[:, None] * rng.uniform(0.002, 0.05)
    return (np.sin(t * rng.uniform(1.0, 30.0, n) + rng.uniform(0, 6, n))
            * rng.uniform(0.2, 1.0, n) + 0.02 * np.sin(t * 61.0 + rng.uniform(0, 6, n)))


@needs_lib
@pytest.mark.parametrize("law", LAWS)
def test_smooth_blocks_equal_the_numpy_twin_and_the_dense_count(law: tuple[float, ...]) -> None:
    """Random smooth multi-mode blocks (n_t from 2 up, among them 2, 3, 4, 17), strides 1 to
    64, with and without the float32 screen: the damage of numpy's count and of the dense
    kernel, its directions; and some peaks count."""
    rng = np.random.default_rng(int(1e3 * sum(law)))
    counted = 0
    for trial in range(60):
        n, n_sig = int(rng.integers(1, 9)), int(rng.integers(1, 70))
        n_t = [2, 3, 4, 17][trial] if trial < 4 else int(rng.integers(2, 420))
        eta = _smooth(rng, n_t, n)
        sig2 = rng.normal(size=(n_sig, n))
        joint = modal_count.joint_operator(sig2)
        counter = modal_count.NativeCounter(joint)
        rising = rng.random(n_sig) < 0.5
        dense = _dense(eta @ sig2.T, rising, law)
        counted += int((dense > 0).sum())
        first = None
        for stride in sorted({1, 2, 3, 7, 16, 31, 64, int(rng.integers(1, 65))}):
            for c in (None, counter):
                (a0, r0), (a1, r1) = _both(eta, joint, rising, law, stride, counter=c)
                _close(a1, a0, msg=(trial, stride))
                _close(a1, dense, msg=(trial, stride))
                assert np.array_equal(r1, r0), (trial, stride)
                if first is None:
                    first = a1
                assert np.array_equal(a1, first), (trial, stride)  # bit for bit
    assert counted > 50


@needs_lib
def test_integer_signals_with_plateaus_everywhere() -> None:
    """Integer-valued signals (exact arithmetic): plateaus at the start, the end, across
    coarse rows, whole-block constants, signals exactly at the thresholds; through the
    identity and an integer operator. The damage is the dense kernel's, the direction that
    of the last non-zero difference (the carried one if the block never moves)."""
    rng = np.random.default_rng(5)
    for trial in range(400):
        n_t, k = int(rng.integers(2, 40)), 6
        sigma = rng.integers(-2, 3, size=(n_t, k)).astype(float)
        sigma[:, 0] = 1.0  # never moves, exactly at a threshold
        sigma[: n_t // 2, 1] = 2.0  # a long plateau at the limit
        sr, en, _ = LAWS[trial % len(LAWS)]
        law = (float(np.round(sr * 4)), float(np.round(en * 4)),
               float(rng.choice([1.0, 2.0, 3.5])))
        # through the identity or a signed permutation (exact: one non-zero per row)
        op = np.eye(k)
        if trial % 2 == 0:
            op = op[rng.permutation(k)] * rng.choice([-1.0, 1.0], size=(k, 1))
        eta = sigma @ op  # op orthogonal: eta @ op.T == sigma exactly
        assert np.array_equal(eta @ op.T, sigma)
        joint = modal_count.joint_operator(op)
        rising = rng.random(k) < 0.5
        stride = int(rng.choice([1, 2, 3, 5, 9, 64]))
        (a0, r0), (a1, r1) = _both(eta, joint, rising, law, stride)
        expected = last_direction(sigma, rising)
        assert np.array_equal(r1, expected), trial
        assert np.array_equal(r0, expected), trial
        np.testing.assert_allclose(a1, _dense(sigma, rising, law), rtol=1e-12, atol=1e-12,
                                   err_msg=str(trial))
        np.testing.assert_allclose(a1, a0, rtol=1e-12, atol=1e-12, err_msg=str(trial))


def _stream(eta: np.ndarray, sig2: np.ndarray, cuts: np.ndarray, law: tuple[float, ...],
            stride: int) -> tuple[np.ndarray, np.ndarray]:
    """The compiled count block by block (blocks share a row, the directions carried) and the
    cycles as half the reversals of every signal (NativeCounter.reversals); the history
    starts falling into its first row."""
    sr, en, m = law
    counter = modal_count.NativeCounter(modal_count.joint_operator(sig2))
    rising = np.zeros(sig2.shape[0], dtype=bool)
    rev = rising.copy()
    damage = np.zeros(sig2.shape[0])
    cycles = np.zeros(sig2.shape[0])
    edges = [0, *sorted({int(c) for c in cuts}), eta.shape[0] - 1]
    for i, j in zip(edges[:-1], edges[1:], strict=True):
        if j <= i:
            continue
        block = eta[i:j + 1]
        bounds = counter.bounds(block, stride)
        a, rising = counter.count(block, rising, m, sr, en, stride=stride, bounds=bounds)
        for k in range(sig2.shape[0]):
            turns, rev[k] = counter.reversals(block, k, bool(rev[k]), bounds)
            cycles[k] += 0.5 * turns
        damage += a
    return damage, cycles


@needs_lib
@pytest.mark.parametrize("seed", range(4))
def test_histories_cut_anywhere_equal_the_astm_count(seed: int) -> None:
    """Whole histories (smooth, and integer with ties) cut into blocks anywhere, any stride:
    the compiled increments add up to the ASTM rainflow damage of the whole history and half
    the reversals to its cycles (nothing straddling a cut lost or counted twice)."""
    rng = np.random.default_rng(100 + seed)
    law = LAWS[seed]
    n_t, n, n_sig = 500, 5, 30
    eta = np.zeros((n_t + 1, n + 1))
    eta[1:, :n] = _smooth(rng, n_t, n)
    eta[0, n] = 1.0  # a leading valley row: the history starts at a trough
    sig2 = np.hstack([rng.normal(size=(n_sig, n)), -50.0 * np.ones((n_sig, 1))])
    ties = rng.integers(-3, 4, size=(n_t, 8)).astype(float)
    ties[100:180, 1] = ties[100, 1]
    ties = np.vstack([np.full((1, 8), -50.0), ties])
    for e, s in ((eta, sig2), (ties, np.eye(8))):
        hist = e @ s.T
        whole = rainflow.rainflow_damage_sum(hist, law[2], threshold=law[0], endurance=law[1])
        counts = np.array([rainflow.rainflow_cycles(hist[:, j])[2].sum()
                           for j in range(hist.shape[1])])
        assert whole.max() > 0.0
        for cuts, stride in ((rng.integers(1, n_t, 40), 16), (np.arange(1, n_t), 3),
                             (np.array([1, 2, 3, 250]), 64), (np.array([7]), 1)):
            total, cycles = _stream(e, s, cuts, law, stride)
            np.testing.assert_allclose(total, whole, rtol=1e-11, atol=1e-12 * whole.max())
            np.testing.assert_allclose(cycles, counts, rtol=0.0, atol=1e-9)


@needs_lib
def test_subsets_count_only_their_signals() -> None:
    """A subset (unsorted, repeated, empty) counts its signals as the full count does; the
    others add 0 and keep their direction; an index out of range is refused."""
    rng = np.random.default_rng(11)
    eta = _smooth(rng, 300, 4)
    sig2 = rng.normal(size=(40, 4))
    joint = modal_count.joint_operator(sig2)
    counter = modal_count.NativeCounter(joint)
    rising = rng.random(40) < 0.5
    law = (0.0, 0.5, 7.0)
    full, r_full = counter.count(eta, rising, 7.0, 0.0, 0.5)
    for subset in (np.array([17, 3, 3, 39, 0]), np.arange(10, 20), np.array([], dtype=int)):
        (a0, r0), (a1, r1) = _both(eta, joint, rising, law, 16, subset=subset, counter=counter)
        _close(a1, a0)
        assert np.array_equal(r1, r0)
        assert np.array_equal(a1[subset], full[subset])
        assert np.array_equal(r1[subset], r_full[subset])
        others = np.setdiff1d(np.arange(40), subset)
        assert np.all(a1[others] == 0.0) and np.array_equal(r1[others], rising[others])
    for bad in (np.array([40]), np.array([-1]), np.array([0, 10**12])):
        with pytest.raises(IndexError):
            counter.count(eta, rising, 7.0, 0.0, 0.5, subset=bad)


@needs_lib
def test_bad_input_is_refused_not_read_out_of_bounds() -> None:
    """Wrong shapes raise (no call reaches C); non-contiguous and other dtypes are copied;
    NaN and inf stresses return (whatever they count) without touching foreign memory;
    operators whose float32 screen would overflow or underflow fall back to the doubles."""
    rng = np.random.default_rng(2)
    eta = _smooth(rng, 200, 3)
    sig2 = rng.normal(size=(20, 3))
    joint = modal_count.joint_operator(sig2)
    counter = modal_count.NativeCounter(joint)
    rising = np.zeros(20, dtype=bool)
    for args in ((eta[:, :2], rising), (eta, rising[:5]), (eta[None], rising)):
        with pytest.raises(ValueError):
            counter.count(*args, 7.0, 0.0, 0.5)  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        counter.count(eta, rising, 7.0, 0.0, 0.5, stride=0)
    with pytest.raises(ValueError):
        modal_count.NativeCounter(np.ones((3, 5)))
    with pytest.raises(IndexError):
        counter.reversals(eta, 20, True)
    ref = counter.count(eta, rising, 7.0, 0.0, 0.5)
    strided = np.asfortranarray(eta)
    got = counter.count(strided, rising.astype(np.int8), 7.0, 0.0, 0.5)  # type: ignore[arg-type]
    assert np.array_equal(got[0], ref[0]) and np.array_equal(got[1], ref[1])
    bad = eta.copy()
    bad[50, 1], bad[90, 0] = np.nan, np.inf
    counter.count(bad, rising, 7.0, 0.0, 0.5)
    counter.count(bad, rising, 7.0, 0.0, 0.5, bounds=counter.bounds(bad))
    for scale in (1e36, 1e-41):  # beyond float32 / in its subnormals
        s = sig2 * scale
        big = modal_count.NativeCounter(modal_count.joint_operator(s))
        law = (0.0, 0.0, 1.0)  # every positive peak adds: nothing may be screened out
        (a0, r0), (a1, r1) = _both(eta, modal_count.joint_operator(s), rising, law, 16,
                                   counter=big)
        _close(a1, a0)
        assert np.array_equal(r1, r0) and a1.max() > 0.0


def _bookkeeping(counter: Any, eta: np.ndarray, rising: np.ndarray, total: np.ndarray,
                 top: int, law: tuple[float, ...]) -> tuple[Any, ...]:
    """The Simulator's numpy bookkeeping of one piece around count() and reversals() (what
    NativeCounter.piece does in one call): -> (added, rising, total, envelope, top,
    reversals or -1)."""
    sr, en, m = law
    added, r_out = counter.count(eta, rising, m, sr, en)
    r_out = r_out.copy()
    env = counter.envelope.copy()
    summed = total + added
    peak = float(summed.max())
    turns = -1
    if peak > 0.0:
        if top < 0 or peak > 1.1 * summed[top]:
            top = int(np.argmax(summed >= (1.0 - 1e-9) * peak))
        turns, r_out[top] = counter.reversals(eta, top, bool(rising[top]))
    return added, r_out, summed, env, top, turns


@needs_lib
@pytest.mark.parametrize("law", LAWS[:3])
def test_the_piece_is_the_count_and_its_bookkeeping(law: tuple[float, ...]) -> None:
    """NativeCounter.piece (one compiled call) returns exactly what count(), the sums, the
    top rule (kept, none yet, switched, ties: the first) and reversals() give, for blocks of
    2, 3, 17 and 300 rows; no sum > 0 or a NaN sum: no reversals (-1), the top kept."""
    rng = np.random.default_rng(int(1e3 * sum(law)) + 5)
    sr, en, m = law
    sig2 = rng.normal(size=(60, 5))
    joint = modal_count.joint_operator(sig2)
    counter = modal_count.NativeCounter(joint)
    counter.configure(m, sr, en, 1.1, 1.0 - 1e-9)
    ref_counter = modal_count.NativeCounter(joint)
    switched = kept = 0
    for n_t in (2, 3, 17, 300):
        eta = _smooth(rng, n_t, 5)
        rising = rng.random(60) < 0.5
        base = rng.random(60) * 10.0
        tied = base.copy()
        tied[[7, 31]] = 1e6  # mirror points: the first of the two
        for total, top in ((np.zeros(60), -1), (base, 3), (base, int(np.argmax(base))),
                           (tied, 31), (tied, -1), (np.zeros(60), 4)):
            want = _bookkeeping(ref_counter, eta, rising, total, top, law)
            got = counter.piece(eta, rising, total, top)
            for a, b in zip(got[:4], want[:4], strict=True):
                assert a.dtype == b.dtype and np.array_equal(a, b)
            assert got[4:] == want[4:]
            switched += got[4] != top
            kept += got[4] == top >= 0
        # the outputs fed back (the streaming case: their addresses are known)
        again = counter.piece(eta, got[1], got[2], got[4])
        want = _bookkeeping(ref_counter, eta, got[1].copy(), got[2].copy(), got[4], law)
        assert np.array_equal(again[2], want[2]) and again[4:] == want[4:]
    assert switched and kept
    eta = _smooth(rng, 50, 5)
    rising = np.zeros(60, dtype=bool)
    flat = np.zeros((50, 5))  # nothing added, no sum > 0: no cycles counted
    added, _, summed, _, top, turns = counter.piece(flat, rising, np.zeros(60), 2)
    assert turns == -1 and top == 2 and not summed.any() and not added.any()
    nan = np.zeros(60)
    nan[9] = np.nan
    _, _, summed, _, top, turns = counter.piece(eta, rising, nan, 5)
    assert turns == -1 and top == 5 and np.isnan(summed[9])


@needs_lib
def test_the_piece_refuses_bad_input() -> None:
    """Unconfigured, wrong shapes, a top out of range: refused before C; other dtypes and
    layouts are copied (the same answer)."""
    rng = np.random.default_rng(4)
    eta = _smooth(rng, 40, 3)
    joint = modal_count.joint_operator(rng.normal(size=(20, 3)))
    counter = modal_count.NativeCounter(joint)
    rising, total = np.zeros(20, dtype=bool), np.zeros(20)
    with pytest.raises(RuntimeError, match="configure"):
        counter.piece(eta, rising, total, -1)
    with pytest.raises(ValueError):
        counter.configure(7.0, 0.0, 0.5, 1.1, 0.9, stride=0)
    counter.configure(7.0, 0.0, 0.5, 1.1, 0.9)
    for args in ((eta[:1], rising, total, -1), (eta[:, :2], rising, total, -1),
                 (eta[None], rising, total, -1), (eta, rising[:5], total, -1),
                 (eta, rising, total[:3], -1)):
        with pytest.raises(ValueError):
            counter.piece(*args)  # type: ignore[arg-type]
    for top in (20, -2):
        with pytest.raises(IndexError):
            counter.piece(eta, rising, total, top)
    ref = counter.piece(eta, rising, total, -1)
    got = counter.piece(np.asfortranarray(eta), rising.astype(np.int8),  # type: ignore[arg-type]
                        total.astype(np.float32), -1)  # type: ignore[arg-type]
    for a, b in zip(got[:4], ref[:4], strict=True):
        assert np.array_equal(a, b)
    assert got[4:] == ref[4:]
    longer = _smooth(rng, 900, 3)  # a longer block after a bounds() of it: the work grows
    counter.bounds(longer)
    counter.piece(longer, rising, total, -1)
    counter.piece(eta, rising, total, -1)


@needs_lib
@pytest.mark.parametrize("lam", [18.0, 19.8])
def test_the_simulator_blocks(lam: float) -> None:
    """The Simulator's own blocks (~375 samples of 1760 signals before each of four damage
    updates, with the directions it carries): the compiled count gives the damage of the
    numpy twin and of the dense count, numpy's directions, and the top signal's reversals
    of ``count_reversals``; and its envelope bounds every sample as numpy's does."""
    case = load_case("paper-cantilever")
    sim = Simulator(case)
    sim.set_inputs(q_pa=case.q_of_lambda(lam))
    law = (sim.law.sigma_ref, sim.law.endurance, sim.law.exponent)
    hit = 0
    for _ in range(4):
        for _ in range(24):
            assert sim.advance(0.002)
        s = sim._s
        _, sig2, joint = sim._ops(s)
        counter = sim._counter(s)
        eta = s.samples
        sigma = eta @ sig2.T
        dense = _dense(sigma, s.rising, law)
        bounds = counter.bounds(eta)
        assert bounds is not None
        np.testing.assert_allclose(bounds.envelope, modal_count.block_bounds(eta).envelope,
                                   rtol=1e-14)
        assert np.all(np.abs(eta) <= bounds.envelope)
        (a0, r0), (a1, r1) = _both(eta, joint, s.rising, law, modal_count.STRIDE,
                                   counter=counter)
        _close(a1, a0, rtol=1e-10)
        _close(a1, dense, rtol=1e-10)
        assert np.array_equal(r1, r0)
        top = int(np.argmax(dense))
        assert counter.reversals(eta, top, bool(s.rising[top]), bounds) == \
            modal_count.count_reversals(sigma[:, top], bool(s.rising[top]))
        hit += int((dense > 0.0).sum())
        assert sim.advance(0.002)
    assert hit > 100


@needs_lib
@pytest.mark.parametrize("lam, time_scale", [(18.0, 1.0), (18.0, 1e5), (19.8, 1.0)])
def test_simulator_results_with_and_without_the_library(
        monkeypatch: pytest.MonkeyPatch, lam: float, time_scale: float) -> None:
    """0.5 s of simulated time (10 damage updates; with time_scale 1e5 the damage refreshes
    the operators 10 times): ξ, the damage sums and the cycles with the compiled count equal
    those with numpy's (AERODAMAGE_NATIVE=0's path) to rtol 1e-9 (the cycles exactly)."""

    case = load_case("paper-cantilever")

    def run() -> tuple[Any, ...]:
        sim = Simulator(case, SimulatorSettings(time_scale=time_scale))
        sim.set_inputs(q_pa=case.q_of_lambda(lam))
        for _ in range(250):
            assert sim.advance(0.002)
        s = sim._s
        return sim.xi.copy(), s.damage_total.copy(), s.cycles, s.dsum.copy(), s.token

    native = run()
    with monkeypatch.context() as m:
        m.setattr(modal_count, "native_available", lambda: False)
        ref = run()
    for a, b in zip(native[:2], ref[:2], strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-300)
    assert native[2] == ref[2] and native[2] > 0
    np.testing.assert_allclose(native[3], ref[3], rtol=1e-9, atol=1e-300)
    assert native[4] == ref[4]
    assert np.max(native[1]) > 0.0
