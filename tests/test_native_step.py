"""The compiled held-q step (``kernels/native_step.py``, ``kernels/_native/step.c``) against
its numpy twin.

Tolerance: each entry of the compiled products is the same dot product as numpy's GEMV with
its terms summed in another order (and fused multiply-adds), so the two differ by a few
units of round-off of the sum of the absolute terms: |y - y_ref| <= 1e-13 (|Op| |z|)
entrywise (m eps with m = 35 terms is 8e-15: a margin of 10), the same for σ2 with
(|S| |η|); the max of σ2 is exactly the max of the σ2 computed and the SIGMA_LIMIT
decision is the numpy code's. Over a run of the Simulator the damped response keeps those
differences at round-off: the states, stresses, damage and cycles of a run with damage
growth agree with the twin's to 1e-9 relative (the response tolerance of the other
tests), and every refusal and the transactional semantics are the same.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from aerodamage.analysis import simulator as simulator_module
from aerodamage.analysis.simulator import CHUNK, SIGMA_LIMIT, Simulator, SimulatorSettings
from aerodamage.case.loader import load_case
from aerodamage.checks import InvalidValueError
from aerodamage.kernels import _native, native_step
from aerodamage.kernels.native_step import HeldChunkPlan, StepScratch, held_chunk_reference

needs_lib = pytest.mark.skipif(not native_step.available(),
                               reason=f"compiled kernels: {_native.disabled_reason()}")
RTOL = 1e-13


def test_the_kernel_is_loaded_when_the_library_is() -> None:
    """The Simulator uses the compiled step exactly when the library is loaded (a missing
    symbol would make every comparison below compare the twin with itself)."""
    assert native_step.available() == (_native.library() is not None)
    assert simulator_module._NATIVE_STEP == native_step.available()


def _check_chunk(op: np.ndarray, sig2: np.ndarray, x: np.ndarray, u: float, amp: float,
                 phase: float, sel: int = 0, chunk: int = CHUNK,
                 weights: tuple[float, float, float, float] | None = None) -> None:
    """The compiled chunk against the twin, within RTOL of the absolute terms."""
    n_sig, n = sig2.shape
    bound2 = float(np.max(np.einsum("ij,ij->i", sig2, sig2)))
    plan = HeldChunkPlan(StepScratch(n, n_sig, chunk), op, sig2, bound2, SIGMA_LIMIT)
    y, xk, sigma, smax, refused = plan.run(x, u, amp, phase, sel, weights)
    ry, rx, rsigma, rsmax, rrefused = held_chunk_reference(op, sig2, bound2, SIGMA_LIMIT,
                                                           x, u, amp, phase, weights)
    assert refused == rrefused
    if not np.all(np.isfinite(ry)):
        assert refused
        return
    z = np.concatenate([x, [u, amp * math.sin(phase), -amp * math.cos(phase)]])
    if weights is not None:
        z = (np.asarray(weights)[:, None] * z).reshape(-1)
    tol_y = RTOL * (np.abs(op) @ np.abs(z)) + 1e-300
    assert np.all(np.abs(y - ry) <= tol_y)
    assert np.array_equal(xk, y[y.size - 2 * n:])
    assert sigma is not None
    tol_s = RTOL * (np.abs(sig2) @ np.abs(xk[:n])) + RTOL * (np.abs(sig2) @ tol_y[-2 * n:-n])
    with np.errstate(invalid="ignore"):
        assert np.all(np.abs(sigma - rsigma) <= tol_s + 1e-300)
    assert smax == float(sigma.max())  # exactly the max of its own σ2
    assert abs(smax - rsmax) <= float(tol_s.max()) + 1e-300


@pytest.fixture(scope="module")
def held() -> Simulator:
    case = load_case("paper-cantilever")
    sim = Simulator(case)
    sim.set_inputs(q_pa=case.q_of_lambda(18.0))
    for _ in range(30):
        sim.advance(0.002)
    return sim


@needs_lib
@pytest.mark.parametrize("k", [1, 2, 3, 15, 16, 100, CHUNK])
def test_chunk_matches_the_twin_on_the_simulators_operators(held: Simulator, k: int) -> None:
    """The real compact chunk operators (k sub-steps of the default case's sub-step) and
    σ2 matrix, from the real state and from random ones of its size."""
    s = held._s
    h = held._cache.last["plan"][0][1]
    rows = simulator_module._chunk_rows(k)
    op = held._chunk_operator(s, h, rows, k)
    sig2 = held._ops(s)[1]
    amp = held._gust_amplitude(s.q)
    rng = np.random.default_rng(k)
    _check_chunk(op, sig2, s.x.copy(), 0.0, amp, 0.7)
    for _ in range(3):
        x = rng.standard_normal(s.x.size) * np.abs(s.x).max()
        _check_chunk(op, sig2, x, rng.standard_normal() * 1e3, amp, rng.uniform(0, 7), sel=1)


@needs_lib
@pytest.mark.parametrize("n, k, n_sig", [(1, 1, 1), (1, 3, 2), (2, 1, 5), (3, 2, 33),
                                         (5, 7, 31), (16, 15, 1760), (7, 9, 64)])
def test_chunk_matches_the_twin_on_synthetic_shapes(n: int, k: int, n_sig: int) -> None:
    """Shapes that exercise every block of the column sweeps (32-row blocks, 4-row blocks,
    single rows), plateaus (equal entries), zeros, and values of mixed scales."""
    rng = np.random.default_rng(100 * n + k)
    m, rows = 2 * n + 3, k * n + n
    cases = [
        (rng.standard_normal((rows, m)), rng.standard_normal((n_sig, n)),
         rng.standard_normal(2 * n)),
        (np.ones((rows, m)), np.ones((n_sig, n)), np.ones(2 * n)),        # plateaus
        (np.zeros((rows, m)), np.zeros((n_sig, n)), np.zeros(2 * n)),     # all zero
        (rng.standard_normal((rows, m)) * 10.0 ** rng.integers(-8, 8, (rows, m)),
         rng.standard_normal((n_sig, n)) * 10.0 ** rng.integers(-5, 5, (n_sig, n)),
         rng.standard_normal(2 * n) * 1e-3),                               # mixed scales
    ]
    for op, sig2, x in cases:
        for u, amp, phase in ((0.0, 0.0, 0.0), (1.5, -2.0, 1e3), (-1e-9, 1e-3, -0.25)):
            _check_chunk(op, sig2, x, u, amp, phase, chunk=k)


def _check_stack_chunk(stack: np.ndarray, sig2: np.ndarray, x: np.ndarray, u: float,
                       amp: float, phase: float, weights: tuple[float, float, float, float],
                       k: int, sel: int = 0) -> None:
    """The compiled chunk of a knot stack (k sub-steps of Ẽ = Σ w_p K_p) against the twin
    (``power_orbit``: the same sub-steps grouped by doubling): sub-step j within
    j RTOL (|Ẽ|^j |z|) per entry, |Ẽ| = Σ |w_p| |K_p| (the round-off of j products of m
    terms and of the two orders of the combination, carried by |Ẽ|)."""
    n_sig, n = sig2.shape
    bound2 = float(np.max(np.einsum("ij,ij->i", sig2, sig2)))
    plan = HeldChunkPlan(StepScratch(n, n_sig, CHUNK), stack, sig2, bound2, SIGMA_LIMIT,
                         k=k)
    y, xk, sigma, smax, refused = plan.run(x, u, amp, phase, sel, weights)
    ry, rx, rsigma, rsmax, rrefused = held_chunk_reference(stack, sig2, bound2, SIGMA_LIMIT,
                                                           x, u, amp, phase, weights, k=k)
    assert refused == rrefused and y.shape == ry.shape == (k * n + n,)
    z = np.abs(np.concatenate([x, [u, amp * math.sin(phase), -amp * math.cos(phase)]]))
    e_abs = np.tensordot(np.abs(weights), np.abs(stack), axes=1)
    bounds = []
    for j in range(1, k + 1):
        z = e_abs @ z
        bounds.append(j * RTOL * z)
    tol_y = np.concatenate([np.array([b[:n] for b in bounds]).reshape(-1), bounds[-1][n:2 * n]])
    assert np.all(np.abs(y - ry) <= tol_y + 1e-300)
    assert np.array_equal(xk, np.concatenate([y[(k - 1) * n:k * n], y[k * n:]]))
    assert np.all(np.abs(xk - rx) <= np.concatenate([tol_y[(k - 1) * n:k * n], tol_y[k * n:]])
                  + 1e-300)
    assert sigma is not None
    tol_s = RTOL * (np.abs(sig2) @ np.abs(xk[:n])) + (np.abs(sig2) @ tol_y[(k - 1) * n:k * n])
    assert np.all(np.abs(sigma - rsigma) <= tol_s + 1e-300)
    assert smax == float(sigma.max())


@needs_lib
@pytest.mark.parametrize("n, k", [(1, 1), (3, 2), (16, 3), (16, 15), (16, 64)])
def test_interpolated_chunks_match_the_twin(held: Simulator, n: int, k: int) -> None:
    """A knot stack (4, m, m) with the Hermite weights applied k times: synthetic stacks
    (random, plateaus of ones, zeros), and the Simulator's own knot interval at λ̄ = 18.3
    against its numpy _interpolated_chunk."""
    rng = np.random.default_rng(7 * n + k)
    m = 2 * n + 3
    w = (0.3, -0.01, 0.7, 0.02)
    for stack in (rng.standard_normal((4, m, m)) / m, np.ones((4, m, m)) / m,
                  np.zeros((4, m, m))):
        stack[:, 2 * n:, : 2 * n] = 0.0  # the augmented map's structure (u, c, s rows)
        _check_stack_chunk(stack, rng.standard_normal((5, n)), rng.standard_normal(2 * n),
                           0.5, 0.1, 2.0, w, k)
    if n != held._s.plant.n:
        return
    s = simulator_module._shallow_copy(held._s)
    s.q = held.case.q_of_lambda(18.3)
    s.q_moves = simulator_module.KNOT_AFTER_MOVES
    h = held._cache.last["plan"][0][1]
    rows = simulator_module._chunk_rows(k)
    knot = held._knot_within_tolerance(s, h, rows)
    assert knot is not None
    _, width, u, (stack, _) = knot
    weights = simulator_module.dynamics.hermite_weights(u, width)
    _check_stack_chunk(stack, held._ops(s)[1], s.x.copy(), 0.0, 1e-3, 0.4, weights, k)
    # the Simulator's twin: the same chunk response
    z = np.concatenate([s.x, [0.0, 1e-3 * math.sin(0.4), -1e-3 * math.cos(0.4)]])
    y = held._interpolated_chunk(s, h, rows, k, z)
    ry = held_chunk_reference(stack, held._ops(s)[1], 1.0, SIGMA_LIMIT, s.x, 0.0, 1e-3, 0.4,
                              weights, k=k)[0]
    assert y is not None and np.allclose(y, ry, rtol=1e-12, atol=1e-14 * np.abs(ry).max())


@needs_lib
def test_the_stress_limit_decision_is_the_twins_at_the_threshold() -> None:
    """σ exactly at SIGMA_LIMIT is taken, one ulp beyond refused, NaN and inf refused; the
    bound decides small states (the exact test is not reached) as in the twin."""
    n, k = 2, 1
    op = np.zeros((k * n + n, 2 * n + 3))
    op[:, : 2 * n] = np.eye(2 * n)  # y = x: the state is carried unchanged
    sig2 = np.array([[1.0, 0.0], [0.0, -1.0], [0.5, 0.5]])
    for eta0, refused in ((SIGMA_LIMIT, False), (np.nextafter(SIGMA_LIMIT, math.inf), True),
                          (-SIGMA_LIMIT, False), (1e-3, False), (math.nan, True),
                          (math.inf, True), (1e300, True)):
        x = np.array([eta0, 0.0, 0.0, 0.0])
        plan = HeldChunkPlan(StepScratch(n, 3, k), op, sig2, 1.0, SIGMA_LIMIT)
        got = plan.run(x, 0.0, 0.0, 0.0, 0)[4]
        ref = held_chunk_reference(op, sig2, 1.0, SIGMA_LIMIT, x, 0.0, 0.0, 0.0)[4]
        assert got == ref == refused, eta0


@needs_lib
def test_the_wrapper_refuses_what_the_kernel_could_not_handle() -> None:
    """Shapes, dtypes and sizes the scratch cannot hold are refused before any C call."""
    sc = StepScratch(2, 3, 4)
    good_op, good_sig = np.zeros((4, 7)), np.zeros((3, 2))
    HeldChunkPlan(sc, good_op, good_sig, 0.0, SIGMA_LIMIT)
    HeldChunkPlan(sc, np.zeros((10, 7)), good_sig, 0.0, SIGMA_LIMIT)  # k = 4: the largest
    bad: list[tuple[Any, Any]] = [
        (np.zeros((4, 6)), good_sig), (np.zeros((5, 7)), good_sig),   # columns, rows % n
        (np.zeros((2, 7)), good_sig), (np.zeros((12, 7)), good_sig),  # k = 0, k > chunk
        (good_op.astype(np.float32), good_sig), (np.zeros(28), good_sig),
        (good_op, np.zeros((3, 3))), (good_op, np.zeros((4, 2))),
        (good_op, good_sig.astype(np.int64)),
    ]
    for op, sig2 in bad:
        with pytest.raises(ValueError):
            HeldChunkPlan(sc, op, sig2, 0.0, SIGMA_LIMIT)
    plan = HeldChunkPlan(sc, good_op, good_sig, 0.0, SIGMA_LIMIT)
    with pytest.raises(ValueError):
        plan.run(np.zeros(3), 0.0, 0.0, 0.0)
    with pytest.raises(ValueError):
        plan.run(np.zeros(4), 0.0, 0.0, 0.0, 2)
    with pytest.raises(ValueError):
        plan.run(np.zeros(4), 0.0, 0.0, 0.0, 0, (1.0, 0.0, 0.0, 0.0))  # not a Hermite plan
    hermite = HeldChunkPlan(sc, np.zeros((4, 7, 7)), good_sig, 0.0, SIGMA_LIMIT, k=4)
    assert hermite.nc == 4 and hermite.k == 4 and hermite.rows == 10
    with pytest.raises(ValueError):
        hermite.run(np.zeros(4), 0.0, 0.0, 0.0)  # weights missing
    for stack, k in ((np.zeros((4, 28)), None), (np.zeros((4, 7, 7)), None),  # no k
                     (np.zeros((4, 7, 7)), 0), (np.zeros((4, 7, 7)), 5),    # k = 0, k > chunk
                     (np.zeros((4, 7, 7)), 2.0), (np.zeros((3, 7, 7)), 2),  # k a float, 3 knots
                     (np.zeros((4, 6, 6)), 2), (np.zeros((4, 7, 7), np.float32), 2),
                     (good_op, 2), (np.ones((4, 7, 7)), 2)):  # k with an operator; exo rows
                                                              # not zero in the state columns
        with pytest.raises(ValueError):
            HeldChunkPlan(sc, stack, good_sig, 0.0, SIGMA_LIMIT, k=k)  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        StepScratch(0, 3, 4)
    # a transposed σ2 copy of the wrong shape is not used (made again)
    p2 = HeldChunkPlan(sc, good_op, good_sig, 0.0, SIGMA_LIMIT, s_t=np.zeros((3, 3)))
    assert p2.s_t.shape == (2, 3)


# ------------------------------------------------------------- the Simulator, both ways
def _pair(monkeypatch: pytest.MonkeyPatch, **settings: Any) -> tuple[Simulator, Simulator]:
    case = load_case("paper-cantilever")
    sims = (Simulator(case, SimulatorSettings(**settings)),
            Simulator(case, SimulatorSettings(**settings)))
    for sim in sims:
        sim.set_inputs(q_pa=case.q_of_lambda(18.0))
    return sims


def _twin_step(monkeypatch: pytest.MonkeyPatch, twin: Simulator, dt: float) -> bool:
    with monkeypatch.context() as m:
        m.setattr(simulator_module, "_NATIVE_STEP", False)
        return twin.advance(dt)


def _close(a: Any, b: Any, rtol: float = 1e-9) -> None:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    scale = max(float(np.abs(b).max(initial=0.0)), 1e-300)
    assert np.all(np.abs(a - b) <= rtol * scale), float(np.abs(a - b).max() / scale)


@needs_lib
def test_a_run_with_damage_growth_agrees_with_the_twin(monkeypatch: pytest.MonkeyPatch
                                                       ) -> None:
    """2 ms steps, a long step (several chunks, a remainder chunk, an update inside), tiny
    steps and a step of one sub-step, with damage growing (time_scale 3e5: operator
    refreshes): state, outputs, damage and fields agree with the twin to 1e-9."""
    nat, twin = _pair(monkeypatch, time_scale=3e5)
    steps = [0.002] * 60 + [1.37] + [1e-5] * 5 + [0.002] * 30 + [0.7311] + [0.002] * 40
    for dt in steps:
        assert nat.advance(dt) == _twin_step(monkeypatch, twin, dt)
        _close(nat._s.x, twin._s.x)
        assert nat._s.time == twin._s.time and nat._s.n_updates == twin._s.n_updates
    assert nat._s.token > 0  # the operators were refreshed along the way
    assert "native-chunk" in nat._cache.last and "native-chunk" not in twin._cache.last
    a, b = nat.outputs, twin.outputs
    for name, value in b.items():
        if isinstance(value, float):
            _close(a[name], value)
        else:
            assert a[name] == value, name
    fa, fb = nat.field_arrays(), twin.field_arrays()
    for name in fb:
        _close(fa[name], fb[name])
    assert a["max_sigma2"] == float(fa["peak_sigma2"].max())


@needs_lib
def test_a_changing_q_and_the_interpolated_path_still_agree(monkeypatch: pytest.MonkeyPatch
                                                            ) -> None:
    """A q∞ ramp (the interpolated path after KNOT_AFTER_MOVES new values, compiled: the knot
    stack applied sub-step by sub-step) after held steps, then held again: the same run as
    the twin's."""
    nat, twin = _pair(monkeypatch)
    case = nat.case
    qs = [case.q_of_lambda(18.0)] * 20 + [case.q_of_lambda(18.0 + 0.01 * i)
                                          for i in range(60)] + [case.q_of_lambda(18.6)] * 20
    for q in qs:
        for sim in (nat, twin):
            sim.set_inputs(q_pa=q)
        assert nat.advance(0.002) == _twin_step(monkeypatch, twin, 0.002)
        _close(nat._s.x, twin._s.x)
        if q == qs[60]:  # the ramp's Hermite chunks ran compiled
            assert "native-knot-chunk" in nat._cache.last
    _close(nat.outputs["max_sigma2"], twin.outputs["max_sigma2"])


@needs_lib
def test_refusals_and_the_transaction_are_unchanged(monkeypatch: pytest.MonkeyPatch) -> None:
    """A gust driving the stresses beyond SIGMA_LIMIT is refused by both, naming the input,
    the state (and the σ2 of field_arrays) untouched; q∞ beyond flutter fails both with the
    same message; earlier snapshots' arrays are never written."""
    nat, twin = _pair(monkeypatch)
    for _ in range(10):
        nat.advance(0.002)
        _twin_step(monkeypatch, twin, 0.002)
    snap = nat.get_state()
    x0, buf0 = nat._s.x.copy(), nat._s.samples.copy()
    held_x, held_buf = nat._s.x, nat._s.samples
    peak0 = nat.field_arrays()["peak_sigma2"].copy()
    for sim in (nat, twin):
        sim.set_inputs(gust_pressure=1e12)
    messages = []
    for sim, step in ((nat, nat.advance),
                      (twin, lambda dt: _twin_step(monkeypatch, twin, dt))):
        with pytest.raises(InvalidValueError, match=r"^gust_pressure: a value for which") \
                as err:
            step(0.002)
        messages.append(str(err.value))
        assert sim._s.time == pytest.approx(0.02)
    assert messages[0] == messages[1]
    assert nat._s.x is held_x and np.array_equal(held_x, x0)
    assert np.array_equal(nat.field_arrays()["peak_sigma2"], peak0)
    nat.set_inputs(gust_pressure=0.0)
    for _ in range(5):
        assert nat.advance(0.002)
    assert np.array_equal(held_x, x0)  # the old state's arrays were never written
    assert np.array_equal(held_buf, buf0)
    assert np.array_equal(snap["state"].x, x0)
    q_fl = nat._s.flutter.q_flutter
    for sim in (nat, twin):
        sim.set_state(snap)
        sim.set_inputs(gust_pressure=0.0, q_pa=1.001 * q_fl)
    assert not nat.advance(0.002) and not _twin_step(monkeypatch, twin, 0.002)
    assert nat.failure == twin.failure and "flutter" in str(nat.failure)


@needs_lib
def test_a_restored_state_continues_as_the_twin(monkeypatch: pytest.MonkeyPatch) -> None:
    """set_state to an earlier snapshot (the scratch state is then loaded from it, not
    taken from the last step) continues as the twin does from the same snapshot."""
    nat, twin = _pair(monkeypatch)
    for _ in range(12):
        nat.advance(0.002)
    snap = nat.get_state()
    for _ in range(7):
        nat.advance(0.002)
    nat.set_state(snap)
    twin.set_state(snap)
    for _ in range(20):
        nat.advance(0.002)
        _twin_step(monkeypatch, twin, 0.002)
        _close(nat._s.x, twin._s.x)


@needs_lib
def test_a_copied_simulator_uses_its_own_work_arrays(monkeypatch: pytest.MonkeyPatch) -> None:
    """copy.deepcopy and pickle of a Simulator give plans addressing the copies' arrays (a
    copied plan block would write into the original's), and both continue as the twin."""
    import copy
    import pickle

    nat, twin = _pair(monkeypatch)
    for _ in range(10):
        nat.advance(0.002)
        _twin_step(monkeypatch, twin, 0.002)
    for other in (copy.deepcopy(nat), pickle.loads(pickle.dumps(nat))):
        # the memo holds the cache entry (the transposed operator, the plan)
        pl, opl = nat._cache.last["native-chunk"][1][1], other._cache.last["native-chunk"][1][1]
        assert opl.block != pl.block and opl.scratch is not pl.scratch
        assert opl.scratch.x_of is other._s.x
        # the row groups of the end-of-step max: the copy's own (their work array written)
        assert opl.grouped and other._sigma_end[3] is None
        assert opl.groups is not pl.groups and opl.groups.work is not pl.groups.work
        assert opl.plan[17] == opl.groups.work.__array_interface__["data"][0]
        x0 = nat._s.x.copy()
        for _ in range(5):
            other.advance(0.002)
        assert np.array_equal(nat._s.x, x0)
    for _ in range(5):
        nat.advance(0.002)
        _twin_step(monkeypatch, twin, 0.002)
    _close(nat._s.x, twin._s.x)
    _close(other._s.x, nat._s.x)


#: the Simulator methods a step that Simulator.blas_free admits must not reach: everything
#: that can call a BLAS routine able to run threaded (operators, knots, the count and the
#: update, the growth check, the stress operators, numpy's chunk)
_HEAVY = ("_update", "_count", "_operator", "_knot", "_knot_interval", "_native_chunk",
          "_native_any_chunk", "_grows", "_ops", "_propagate_numpy", "_refresh_operators")


@needs_lib
def test_a_step_said_blas_free_reaches_no_blas_path(monkeypatch: pytest.MonkeyPatch) -> None:
    """Over held q, a q ramp, a hold again, damage updates and operator refreshes, every step
    for which ``blas_free`` says True reaches none of :data:`_HEAVY` (the FMU then skips its
    BLAS thread guard), and most held steps between updates are such steps (else the
    shortcut would be dead code)."""
    case = load_case("paper-cantilever")
    sim = Simulator(case, SimulatorSettings(time_scale=1e5))
    q18 = case.q_of_lambda(18.0)
    calls: list[str] = []
    for name in _HEAVY:
        fn = getattr(sim, name)

        def spy(*a: Any, _fn: Any = fn, _name: str = name, **k: Any) -> Any:
            calls.append(_name)
            return _fn(*a, **k)
        monkeypatch.setattr(sim, name, spy)
    free = held_steps = 0
    for k in range(700):
        q = q18 * (1.0 + 0.02 * math.sin(k / 20.0)) if 200 <= k < 400 else q18
        sim.set_inputs(q_pa=q)
        said = sim.blas_free(0.002)
        calls.clear()
        assert sim.advance(0.002)
        if said:
            free += 1
            assert not calls, (k, calls)
        if not (200 <= k < 400) and "_update" not in calls:
            held_steps += 1
    assert free >= 0.8 * held_steps, (free, held_steps)
    assert sim.outputs["xi_max"] > case.xi_uniform  # the damage grew: updates ran
    assert not sim.blas_free(math.nan) and not sim.blas_free(-1.0)


# ------------------------------------------------- the end-of-step max by row groups
def _grouped_and_full(sig2: np.ndarray, x: np.ndarray, rows_per_group: int = 16
                      ) -> tuple[float, float, float, np.ndarray]:
    """(the grouped plan's max, the ungrouped plan's max, σ_i computed by the grouped plan,
    native_step.stress's σ) for sig2 (n_sig, n) at the state x (2n,), held-q operator y = x."""
    n_sig, n = sig2.shape
    op = np.zeros((2 * n, 2 * n + 3))
    op[:, : 2 * n] = np.eye(2 * n)  # one sub-step that keeps the state: η_k = x[:n]
    bound2 = float(np.max(np.einsum("ij,ij->i", sig2, sig2)))
    sc = StepScratch(n, n_sig, 1)
    groups = native_step.stress_groups(sig2, rows_per_group)
    grouped = HeldChunkPlan(sc, op, sig2, bound2, SIGMA_LIMIT, groups=groups)
    full = HeldChunkPlan(sc, op, sig2, bound2, SIGMA_LIMIT)
    g = grouped.run(x, 0.0, 0.0, 0.0, 0)
    f = full.run(x, 0.0, 0.0, 0.0, 0)
    assert g[4] == f[4] and g[2] is None and f[2] is not None
    sigma = native_step.stress(native_step.transposed(sig2), x[:n])
    assert np.array_equal(sigma, f[2])  # the step's own σ_i
    return g[3], f[3], grouped.res[11], sigma


@needs_lib
def test_row_groups_partition_the_rows_and_box_them() -> None:
    rng = np.random.default_rng(5)
    for n_sig, n, per in ((1760, 16, 16), (17, 3, 4), (1, 2, 16), (5, 1, 1)):
        sig2 = rng.standard_normal((n_sig, n))
        gr = native_step.stress_groups(sig2, per)
        order = np.argsort(gr.s_t.T[:, 0], kind="stable")  # rows are a permutation
        assert np.array_equal(np.sort(gr.s_t.T, axis=0), np.sort(sig2, axis=0))
        assert order.size == n_sig and gr.start[0] == 0 and gr.start[-1] == n_sig
        assert np.all(np.diff(gr.start) >= 1) and gr.n_groups <= max(1, 2 * n_sig // per)
        rows = gr.s_t.T
        for g in range(gr.n_groups):
            block = rows[gr.start[g]:gr.start[g + 1]]
            assert np.array_equal(block.min(axis=0), gr.box[0, :, g])
            assert np.array_equal(block.max(axis=0), gr.box[1, :, g])
            assert np.array_equal(np.abs(block).max(axis=0), gr.box[2, :, g])
    with pytest.raises(ValueError):
        native_step.StressGroups(np.zeros((2, 4)), np.array([0, 2, 3], dtype=np.int64),
                                 np.zeros((3, 2, 2)))  # ends before n_sig
    with pytest.raises(ValueError):
        HeldChunkPlan(StepScratch(2, 4, 1), np.zeros((4, 7)), np.zeros((4, 2)), 1.0,
                      SIGMA_LIMIT, groups=native_step.stress_groups(np.zeros((5, 2))))
    for s_t, eta in ((np.zeros(3), np.zeros(1)), (np.zeros((3, 2)).T, np.zeros(2)),
                     (np.zeros((2, 3), np.float32), np.zeros(2)), (np.zeros((2, 3)), np.zeros(3))):
        with pytest.raises(ValueError):  # 1-D, not C-contiguous, float32, η of another size
            native_step.stress(s_t, eta)


@needs_lib
def test_the_grouped_max_is_the_full_max_bit_for_bit(held: Simulator) -> None:
    """The max found from the row groups equals the max of every σ_i computed, exactly: on
    the Simulator's own stress matrix at states of a run and at random states, and on
    adversarial matrices (all rows equal, zeros, one dominant row, mixed scales, negative
    stresses everywhere, ties); and on the real data it evaluates a small part of the rows
    (else the groups would be dead weight)."""
    sig2 = held._ops(held._s)[1]
    n = sig2.shape[1]
    sim = Simulator(held.case)
    sim.set_inputs(q_pa=held.case.q_of_lambda(18.0))
    evaluated = []
    for _ in range(150):
        sim.advance(0.002)
        g, f, rows, sigma = _grouped_and_full(sig2, sim._s.x)
        assert g == f == float(sigma.max())
        evaluated.append(rows)
    assert np.median(evaluated) < 0.2 * sig2.shape[0], np.median(evaluated)
    rng = np.random.default_rng(9)
    for _ in range(50):
        x = rng.standard_normal(2 * n) * 10.0 ** rng.uniform(-6, 0, 2 * n)
        g, f, _, sigma = _grouped_and_full(sig2, x)
        assert g == f == float(sigma.max())
    base = rng.standard_normal((300, 5))
    adversarial = [np.ones((300, 5)), np.zeros((300, 5)), -np.abs(base),
                   base * 10.0 ** rng.integers(-8, 8, (300, 5)),
                   np.repeat(base[:3], 100, axis=0)]  # ties: three distinct rows
    dominant = base.copy()
    dominant[137] *= 1e3
    adversarial.append(dominant)
    for s2 in adversarial:
        for x in (rng.standard_normal(10), np.zeros(10), np.ones(10), -np.ones(10)):
            g, f, _, sigma = _grouped_and_full(s2, x, rows_per_group=8)
            assert g == f == float(sigma.max()), s2[:2]
    # few groups: 5 (bounds one by one) and 13 (eight at a time, then five one by one)
    for n_sig in (5, 13):
        s2 = rng.standard_normal((n_sig, 5))
        assert native_step.stress_groups(s2, 1).n_groups == n_sig
        for _ in range(20):
            x = rng.standard_normal(10)
            g, f, _, sigma = _grouped_and_full(s2, x, rows_per_group=1)
            assert g == f == float(sigma.max())


@needs_lib
def test_the_simulator_reports_the_grouped_max_and_its_field() -> None:
    """max_sigma2 is the max of field_arrays' peak σ2 exactly, with the step's grouped max
    (its σ buffer not written) and the stresses recomputed for the field."""
    case = load_case("paper-cantilever")
    sim = Simulator(case)
    sim.set_inputs(q_pa=case.q_of_lambda(18.0))
    for _ in range(40):
        assert sim.advance(0.002)
    assert sim._sigma_end[3] is None and sim._cache.last["native-chunk"][1][1].grouped
    out = sim.outputs
    assert out["max_sigma2"] == float(sim.field_arrays()["peak_sigma2"].max())
    full = sim._ops(sim._s)[1] @ sim._s.x[: sim._s.plant.n]
    assert out["max_sigma2"] == pytest.approx(float(full.max()), rel=1e-13)


@needs_lib
def test_a_rows_stress_does_not_depend_on_its_position() -> None:
    """The column sweep computes each row by the same arithmetic whichever block (32-row,
    4-row, the padded last 1-3) it falls in: the grouped max relies on it. Every row count
    mod 32 and a permutation of the rows give the same σ_i bit for bit."""
    rng = np.random.default_rng(3)
    sig2 = rng.standard_normal((1760, 16)) * 10.0 ** rng.uniform(-3, 3, (1760, 16))
    eta = rng.standard_normal(16)
    full = native_step.stress(native_step.transposed(sig2), eta)
    for k in range(1, 70):
        assert np.array_equal(native_step.stress(native_step.transposed(sig2[:k]), eta),
                              full[:k]), k
        assert np.array_equal(native_step.stress(native_step.transposed(sig2[k:k + 37]), eta),
                              full[k:k + 37]), k
    perm = rng.permutation(1760)
    assert np.array_equal(native_step.stress(native_step.transposed(sig2[perm]), eta),
                          full[perm])
