"""The Simulator's fast paths (issue 10) against the exact paths they replace.

* ``modal_count.count_block`` (the stresses evaluated only where a peak can add damage)
  gives the damage of ``rainflow.stream_count_dense`` (the rainflow kernel on every stress
  of the block) on the Simulator's own blocks, at λ̄ = 18 and near flutter.
* ``dynamics.certainly_decays`` never claims decay for a system whose eigenvalues say it
  grows or is marginal, and proves it for the decaying operating systems of the default
  case; the Simulator's growth check (the n x n eigenvalues of K first, then the
  certificate) gives the eigenvalues' answer.
* ``ModalSystem.of_checked`` / ``operating_system`` give the same system as the checked
  constructor.
* The approximations, each against the exact path (a setting of 0): the stress points
  skipped by ``count_tolerance`` miss less than ε of the largest point's damage (the stated
  bound holds on the real blocks of a law without an endurance limit: the skipped points
  counted exactly add less); the
  operators of ``operator_tolerance`` (the one-sub-step map interpolated in √λ̄, applied
  sub-step by sub-step) are within their measured error of ``held_harmonic_operator`` at
  any λ̄, and a q∞ ramp run with both agrees with the exact run to far below the tests'
  tolerances.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
import scipy.linalg as sla

from aerodamage.analysis.simulator import (
    KNOT_AFTER_MOVES,
    KNOT_SPACING,
    OPERATOR_TOLERANCE,
    SIGMA_LIMIT,
    Simulator,
    SimulatorSettings,
)
from aerodamage.case.loader import load_case
from aerodamage.checks import InvalidValueError
from aerodamage.kernels import dynamics, modal_count, rainflow
from aerodamage.kernels.damage import DamageLaw
from aerodamage.model.plant import grows, operating_system


def _args(sim: Simulator, seq: np.ndarray) -> tuple[np.ndarray, float, float, float]:
    return seq, sim.law.exponent, sim.law.sigma_ref, sim.law.endurance


@pytest.fixture(scope="module")
def sim() -> Simulator:
    case = load_case("paper-cantilever")
    s = Simulator(case)
    s.set_inputs(q_pa=case.q_of_lambda(18.0))
    return s


@pytest.mark.parametrize("lam", [18.0, 19.8])
def test_count_equals_the_dense_count_on_simulator_blocks(lam: float) -> None:
    """The Simulator's own blocks (the ~340 samples of 1760 signals buffered before each of
    four damage updates, with the directions the Simulator carries into them): the damage
    ``count_block`` gives equals the dense count of every stress of the block
    (``stream_count_dense``), and the directions it carries are those of the stresses."""
    case = load_case("paper-cantilever")
    sim = Simulator(case)
    sim.set_inputs(q_pa=case.q_of_lambda(lam))
    law = sim.law
    hit = 0
    for _ in range(4):
        for _ in range(24):  # the update every 0.05 s comes with the 25th step
            assert sim.advance(0.002)
        s = sim._s
        _, sig2, joint = sim._ops(s)
        eta = s.samples
        sigma = eta @ sig2.T
        reversal = np.where(s.rising, sigma[0] - 1.0, sigma[0] + 1.0)  # the same direction
        dense = rainflow.stream_count_dense(np.vstack([reversal[None], sigma]),
                                            law.exponent, law.sigma_ref, law.endurance)[0]
        added, rising = modal_count.count_block(eta, joint, s.rising, law.exponent,
                                                law.sigma_ref, law.endurance)
        np.testing.assert_allclose(added, dense, rtol=1e-10,
                                   atol=1e-12 * max(dense.max(), 1e-300))
        assert np.array_equal(rising, sigma[-1] > sigma[-2])
        hit += int((dense > 0.0).sum())
        assert sim.advance(0.002)
    assert hit > 100  # peaks above the endurance limit were counted


def test_certainly_decays_never_contradicts_the_eigenvalues() -> None:
    rng = np.random.default_rng(3)
    for trial in range(300):
        n = int(rng.integers(1, 8))
        a = rng.normal(size=(n, n)) * rng.uniform(0.1, 3.0)
        a -= np.eye(n) * rng.uniform(-1.0, 1.0)  # decaying, marginal or growing
        power = sla.expm(a * rng.uniform(0.01, 2.0))
        if dynamics.certainly_decays(power):
            assert np.max(np.linalg.eigvals(a).real) < 0.0, trial
    # marginal (undamped) and growing systems are never certified
    rot = np.array([[0.0, 1.0], [-1.0, 0.0]])
    assert not dynamics.certainly_decays(sla.expm(rot * 0.1))
    assert not dynamics.certainly_decays(sla.expm((rot + 1e-6 * np.eye(2)) * 0.1))
    assert dynamics.certainly_decays(sla.expm((rot - 0.1 * np.eye(2)) * 0.1))


@pytest.mark.parametrize("lam", [0.0, 5.0, 17.0, 18.0, 19.0, 19.9, 25.0, 40.0])
def test_growth_check_is_the_eigenvalues_answer(sim: Simulator, lam: float) -> None:
    case = sim.case
    fresh = Simulator(case, plant=sim._plant0)
    fresh.set_inputs(q_pa=case.q_of_lambda(lam))
    s = fresh._s
    exact = grows(dynamics.eigenvalues(fresh._system(s)))
    h = float(f"{0.002 / 15:.12e}")
    assert fresh._grows(s, h, 16) == exact
    fresh._cache.clear()
    assert fresh._grows(s) == exact
    fresh._cache.clear()
    s.q_moves = KNOT_AFTER_MOVES  # a changing q∞: the time-response λ̄_FL, then K's roots
    assert fresh._interpolating(s) == (lam > 0.0)
    assert fresh._grows(s, h, 16) == exact
    if lam > 0.0:
        assert (lam < fresh._lam_fl_dyn(s)) == (not exact)


def test_operating_system_equals_the_checked_constructor(sim: Simulator) -> None:
    s = sim._s
    fast = operating_system(s.plant, sim._kr(s), 18.3)
    checked = dynamics.ModalSystem(fast.K.copy(), fast.C.copy())
    assert np.array_equal(fast.A, checked.A)
    assert not fast.K.flags.writeable and not fast.C.flags.writeable
    with pytest.raises(ValueError, match="K"), np.errstate(invalid="ignore"):
        operating_system(s.plant, sim._kr(s), float("inf"))  # still refused, naming K


# ------------------------------------------------------------------ the approximations
def _settings(**kw: Any) -> SimulatorSettings:
    return SimulatorSettings(**kw)  # type: ignore[arg-type]


def test_eigenvalues_uniform_damping_are_those_of_a() -> None:
    rng = np.random.default_rng(4)
    for _ in range(20):
        n = int(rng.integers(1, 10))
        k = rng.normal(size=(n, n)) + np.eye(n) * rng.uniform(0.0, 5.0)
        g = float(rng.uniform(0.0, 1.0))
        sys_ = dynamics.ModalSystem(k, g * np.eye(n))
        fast = dynamics.eigenvalues_uniform_damping(k, g)
        exact = np.linalg.eigvals(sys_.A)
        dist = np.abs(fast[:, None] - exact[None, :])  # the same set (multiplicities too)
        tol = 1e-7 * max(1.0, float(np.abs(exact).max()))
        assert fast.size == exact.size
        assert dist.min(axis=0).max() < tol and dist.min(axis=1).max() < tol


_NO_ENDURANCE = DamageLaw(endurance=0.0)  # every tensile peak adds: the screen matters


def test_skipped_points_miss_less_than_the_stated_bound() -> None:
    """On the Simulator's own blocks (λ̄ = 18 and 19.5, built-in gust, a law without an
    endurance limit): the points that ``count_tolerance`` skips, counted exactly, add less
    than ε times the largest increment of the block -- the docstring's bound -- and no point
    adds more than its damage bound."""
    case = load_case("paper-cantilever")
    eps = 1e-4
    checked = 0
    for lam in (18.0, 19.5):
        sim = Simulator(case, _settings(count_tolerance=eps, damage=_NO_ENDURANCE))
        sim.set_inputs(q_pa=case.q_of_lambda(lam))
        for _ in range(4):
            for _ in range(24):
                assert sim.advance(0.002)
            s = sim._s
            eta = s.samples
            _, sig2, joint = sim._ops(s)
            env_mode = modal_count.block_bounds(eta).envelope
            subset, env = sim._counted(s, eta.shape[0], env_mode, s.damage_total)
            assert subset is not None and env is not None
            np.testing.assert_array_equal(env, joint[:, sig2.shape[1]:] @ env_mode)
            law = sim.law
            full = modal_count.count_block(eta, joint, s.rising, law.exponent,
                                           law.sigma_ref, law.endurance)[0]
            bound = sim._damage_bound(eta.shape[0], env)
            assert np.all(full <= bound * (1 + 1e-9))  # the bound holds for every point
            late = sim._late(eta.shape[0], env, subset, float(full[subset].max()))
            skipped = np.setdiff1d(np.arange(full.size), np.concatenate([subset, late]))
            assert skipped.size > 100  # the screen does skip
            assert np.all(full[skipped] < eps * full.max())
            assert sim.advance(0.002)  # the update: counted with the screen
            checked += 1
    assert checked == 8


def test_screened_count_agrees_with_the_exact_count() -> None:
    """ξ after 0.6 s (12 updates) with count_tolerance 1e-4 against 0 (every point), a law
    without an endurance limit: the cycles equal, every ξ within 1e-4 of the largest growth,
    the largest ξ within 1e-6; with the case's law (endurance 7 MPa) the screen skips no
    point that can add damage and the runs are identical."""
    case = load_case("paper-cantilever")
    for law, same in ((_NO_ENDURANCE, False), (None, True)):
        runs = []
        for eps in (0.0, 1e-4):
            sim = Simulator(case, _settings(count_tolerance=eps, time_scale=1e3, damage=law))
            sim.set_inputs(q_pa=case.q_of_lambda(19.0))
            assert sim.advance(0.6)
            runs.append(sim)
        exact, fast = runs
        growth = exact.xi - exact._xi0
        assert growth.max() > 1e-3
        assert fast.outputs["cycles"] == exact.outputs["cycles"]
        if same:
            assert fast.outputs == exact.outputs and np.array_equal(fast.xi, exact.xi)
            continue
        # the largest point is counted exactly; it differs only through the stiffness of the
        # skipped points (their damage below 1e-4 of its own)
        assert fast.outputs["xi_max"] == pytest.approx(exact.outputs["xi_max"], rel=1e-6)
        assert np.abs(fast.xi - exact.xi).max() <= 1e-4 * growth.max()


def _interpolated_operator(sim: Simulator, s: Any, h: float, rows: int) -> np.ndarray:
    """(rows, 2n, 2n + 3) the chunk operator that the interpolated one-sub-step map
    (``Simulator._interpolated_step``) amounts to: the top rows of its powers."""
    e = sim._interpolated_step(s, h, rows)
    assert e is not None
    return dynamics.step_powers(e, rows)[:, : 2 * s.plant.n]


@pytest.mark.parametrize("lam", [0.7, 3.3, 12.25, 18.0, 18.37, 19.6, 20.1])
def test_interpolated_operator_is_within_its_tolerance(sim: Simulator, lam: float) -> None:
    """The chunk operator of the interpolated sub-step map at any λ̄ > 0 (knots, midpoints,
    anywhere between) equals the exact ``held_harmonic_operator`` to a few times
    OPERATOR_TOLERANCE of its largest entry (the tolerance is measured at the midpoint,
    where the interpolation error peaks)."""
    case = sim.case
    fresh = Simulator(case, plant=sim._plant0)
    fresh.set_inputs(q_pa=case.q_of_lambda(lam))
    s = fresh._s
    s.q_moves = KNOT_AFTER_MOVES  # as after so many steps with a new q∞: a changing q∞
    assert fresh._interpolating(s)
    h = float(f"{0.002 / 15:.12e}")
    approx = _interpolated_operator(fresh, s, h, 16)
    exact = fresh._operator(s, h, 16)
    err = np.abs(approx - exact).max() / np.abs(exact).max()
    assert err < 3 * OPERATOR_TOLERANCE, err
    # the chunk response without forming the operator: the same, to round-off
    z = np.random.default_rng(1).normal(size=approx.shape[2])
    n = s.plant.n
    for k in (16, 11, 1):
        y = fresh._interpolated_chunk(s, h, 16, k, z)  # [η_1 .. η_k, η'_k]
        assert y is not None and y.shape == (k * n + n,)
        eta, x_end = y[: k * n].reshape(k, n), y[(k - 1) * n:]
        xs = approx[:k] @ z
        np.testing.assert_allclose(eta, xs[:, : s.plant.n], rtol=1e-12,
                                   atol=1e-13 * np.abs(xs).max())
        np.testing.assert_allclose(x_end, xs[-1], rtol=1e-12, atol=1e-13 * np.abs(xs).max())


def test_q_ramp_with_interpolated_operators_agrees_with_the_exact_run() -> None:
    """λ̄ = 18 + sin(2πk/500) every 2 ms step for 0.6 s, operators interpolated in λ̄ (no
    matrix exponential per step) against operator_tolerance 0 (an exact discretisation per
    step): tip displacement within 1e-8 of its amplitude, ξ within 1e-8 relative, the same
    cycles and λ̄_FL."""
    case = load_case("paper-cantilever")
    runs = []
    for tol in (0.0, OPERATOR_TOLERANCE):
        sim = Simulator(case, _settings(operator_tolerance=tol, count_tolerance=0.0,
                                        time_scale=1e3))
        for k in range(300):
            sim.set_inputs(q_pa=case.q_of_lambda(18.0 + np.sin(2 * np.pi * k / 500)))
            assert sim.advance(0.002)
        runs.append(sim.outputs | {"xi": sim.xi})
    exact, fast = runs
    assert abs(fast["tip_displacement"] - exact["tip_displacement"]) < 1e-8 * 0.036
    assert fast["xi_max"] > 1e-3
    np.testing.assert_allclose(fast["xi"], exact["xi"], rtol=1e-8, atol=1e-12)
    assert fast["cycles"] == exact["cycles"]
    assert fast["lambda_fl"] == pytest.approx(exact["lambda_fl"], rel=1e-10)


def test_a_held_q_takes_the_exact_operators() -> None:
    """With q∞ held (one change, at the start) the run is bit-identical to the exact path
    (operator_tolerance 0): the knots are for a changing q∞ only; after a refresh of the
    operators the count of changes starts again."""
    case = load_case("paper-cantilever")
    outs = []
    for tol in (0.0, OPERATOR_TOLERANCE):
        sim = Simulator(case, _settings(operator_tolerance=tol, time_scale=3e5))
        sim.set_inputs(q_pa=case.q_of_lambda(18.0))
        assert all(sim.advance(0.002) for _ in range(60))
        assert sim._s.damage_version > 0 and sim._s.q_moves == 0  # refreshed meanwhile
        assert not sim._interpolating(sim._s)
        outs.append((sim.outputs, sim.xi))
    assert outs[0][0] == outs[1][0]
    assert np.array_equal(outs[0][1], outs[1][1])


# ------------------------------------------------------- the per-step response path
def test_compact_chunk_operator_gives_the_full_operators_rows_bit_for_bit(
        sim: Simulator) -> None:
    """The compact chunk operator (η rows of the k sub-steps, velocity rows of the last)
    times z is, row for row, the full operator's product (the same dot products), so the
    held-q response is the one of the full operator to the last bit."""
    s = sim._s
    n = s.plant.n
    h = float(f"{0.002 / 15:.12e}")
    full = sim._operator(s, h, 16)
    rng = np.random.default_rng(12)
    for k in (15, 16, 9, 1):
        op = sim._chunk_operator(s, h, 16, k)
        assert op.shape == (k * n + n, 2 * n + 3)
        for _ in range(50):
            z = rng.normal(size=2 * n + 3) * 10.0 ** rng.uniform(-8, 3, 2 * n + 3)
            xs = (full[:k].reshape(k * 2 * n, -1) @ z).reshape(k, 2 * n)
            y = op @ z
            assert np.array_equal(y[: k * n].reshape(k, n), xs[:, :n])
            assert np.array_equal(y[(k - 1) * n:], xs[-1])


def test_knot_interval_memo_gives_the_search_result(sim: Simulator) -> None:
    """The memoised knot interval (the last one found) is the one a fresh search finds,
    for √λ̄ anywhere in it, on its edges (√λ̄ = 4.25, 4.5, 4: λ̄ = 18.0625, 20.25, 16) and
    just outside."""
    case = sim.case
    fresh = Simulator(case, plant=sim._plant0)
    fresh.set_inputs(q_pa=case.q_of_lambda(18.2))
    s = fresh._s
    s.q_moves = KNOT_AFTER_MOVES
    h = float(f"{0.002 / 15:.12e}")
    lams = [18.2, 18.0625, 18.0624999, 20.25, 20.2499999, 16.0, 15.9999999, 19.0, 18.3]
    for lam in lams:
        s.q = case.q_of_lambda(lam)
        memo = fresh._knot_within_tolerance(s, h, 16)
        fresh._cache.last.clear()
        search = fresh._knot_within_tolerance(s, h, 16)
        assert memo is not None and search is not None
        assert memo[:3] == search[:3] and memo[3] is search[3], lam
        a, w, u, _ = memo
        assert a <= (s.q * fresh._lam_per_q) ** 0.5 < a + w and 0.0 <= u < 1.0


def test_knots_in_the_square_root_of_lambda_need_no_refinement(sim: Simulator) -> None:
    """In √λ̄ the system matrix is a polynomial (λ̄ K_A, ḡ ∝ √λ̄), so the interpolated
    sub-step map meets operator_tolerance at the coarsest spacing for 16-sub-step chunks
    from λ̄ = 0.01 (the aerodynamic damping's √λ̄ is steepest there) to beyond flutter, and
    the error measured at the interval's middle is within 3x of the one anywhere in it
    (the Hermite error peaks at the middle; the error of k sub-steps grows ~k: 64-sub-step
    chunks take the next level at most). Knots in λ̄ itself (the k-step operator
    interpolated) missed the tolerance by 20x to 10^4x at this spacing."""
    case = sim.case
    fresh = Simulator(case, plant=sim._plant0)
    s = fresh._s
    s.q_moves = KNOT_AFTER_MOVES
    h = float(f"{0.002 / 15:.12e}")
    for lam in (0.01, 1.0, 12.25, 18.0, 19.9, 30.0):
        s.q = case.q_of_lambda(lam)
        knot = fresh._knot_within_tolerance(s, h, 16)
        assert knot is not None and knot[1] == KNOT_SPACING, lam
        assert knot[3][1] <= OPERATOR_TOLERANCE
        wide = fresh._knot_within_tolerance(s, h, 64)
        assert wide is not None and wide[1] >= KNOT_SPACING / 2, lam
        a, w = knot[0], knot[1]
        exact_at = []
        for u in (0.1, 0.3, 0.5, 0.8):
            s.q = case.q_of_lambda((a + u * w) ** 2)
            approx = _interpolated_operator(fresh, s, h, 16)
            exact = fresh._operator(s, h, 16)
            exact_at.append(np.abs(approx - exact).max() / np.abs(exact).max())
        assert max(exact_at) <= 3.0 * max(knot[3][1], 1e-12), (lam, exact_at)


def test_stress_limit_is_decided_as_by_the_stresses() -> None:
    """The SIGMA_LIMIT refusal, decided by a norm bound where it can and by the stresses
    where it cannot: a held pressure driving the stresses to half the limit is taken (the
    bound cannot decide it), one driving them to twice the limit is refused, state
    unchanged; small ones are taken by the bound alone."""
    case = load_case("paper-cantilever")
    sim = Simulator(case)
    sim.set_inputs(q_pa=case.q_of_lambda(18.0))
    assert sim.advance(0.002)
    before = sim.get_state()
    probe = Simulator(case)
    probe.set_state(before)
    probe.set_inputs(gust_pressure=1e6)
    assert probe.advance(0.002)
    peak = float(np.abs(probe._sigma2_end(probe._s)).max())
    p_limit = 1e6 * SIGMA_LIMIT / peak  # the static response dominates: σ ∝ p
    for factor, taken in ((1e-6, True), (0.5, True), (2.0, False)):
        probe.set_state(before)
        probe.set_inputs(gust_pressure=factor * p_limit)
        if taken:
            assert probe.advance(0.002)
            sigma = probe._sigma2_end(probe._s)
            assert np.abs(sigma).max() <= SIGMA_LIMIT
            assert probe.outputs["max_sigma2"] == float(sigma.max())
            x = probe._s.x
            by_bound = float(x @ x) * probe._stress_end(probe._s)[1] <= (SIGMA_LIMIT / 2) ** 2
            assert by_bound == (factor < 0.01)  # 0.5: decided by the stresses themselves
        else:
            with pytest.raises(InvalidValueError, match=r"^gust_pressure: a value for which"):
                probe.advance(0.002)
            assert np.array_equal(probe._s.x, before["state"].x)
            assert probe._s.time == before["state"].time


def test_memos_are_cleared_with_the_state_of_another_simulator() -> None:
    """A state restored from another simulator (its tokens may name other operators)
    continues bit for bit as it does there, whatever the memos of the last steps held."""
    case = load_case("paper-cantilever")
    a = Simulator(case, _settings(time_scale=3e5))
    b = Simulator(case, _settings(time_scale=3e5))
    for sim in (a, b):
        sim.set_inputs(q_pa=case.q_of_lambda(18.0))
    for _ in range(60):
        assert a.advance(0.002)
    assert a._s.token > 0
    for _ in range(5):
        assert b.advance(0.002)  # b's memos: token 0
    state = a.get_state()
    b.set_state(state)
    outs_b = [(b.advance(0.002), b.outputs)[1] for _ in range(30)]
    outs_a = [(a.advance(0.002), a.outputs)[1] for _ in range(30)]
    assert outs_a == outs_b
    a.set_state(b.get_state())  # and back: the same again
    assert [(a.advance(0.002), a.outputs)[1] for _ in range(5)] == \
        [(b.advance(0.002), b.outputs)[1] for _ in range(5)]
