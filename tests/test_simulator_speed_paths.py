"""The Simulator's fast paths (issue 10) against the exact paths they replace.

* ``_stream_count`` (reversals found in one pass, only those counted) is bit-identical to
  ``_stream_count_dense`` (the rainflow kernel on the whole block): on the Simulator's own
  blocks and on random blocks with plateaus, constant and monotone signals.
* ``dynamics.certainly_decays`` never claims decay for a system whose eigenvalues say it
  grows or is marginal, and proves it for the decaying operating systems of the default
  case; the Simulator's growth check (certificate first) gives the eigenvalues' answer.
* ``ModalSystem.of_checked`` / ``operating_system`` give the same system as the checked
  constructor.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla

from aerodamage.analysis import simulator as simulator_module
from aerodamage.analysis.simulator import Simulator
from aerodamage.case.loader import load_case
from aerodamage.kernels import dynamics
from aerodamage.model.plant import grows, operating_system


def _same(a: tuple[np.ndarray, ...], b: tuple[np.ndarray, ...]) -> bool:
    return all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


@pytest.fixture(scope="module")
def sim() -> Simulator:
    case = load_case("paper-cantilever")
    s = Simulator(case)
    s.set_inputs(q_pa=case.q_of_lambda(18.0))
    return s


def test_stream_count_is_bit_identical_on_simulator_blocks(sim: Simulator) -> None:
    s = sim._s
    sig2 = sim._ops(s)[1]
    reversal = s.reversal
    for _ in range(3):
        for _ in range(12):
            sim.advance(0.002)
        st = sim._s
        eta = np.concatenate(st.buffer, axis=0)
        seq = np.vstack([reversal[None], eta @ sig2.T])
        fast = simulator_module._stream_count(sim.law, seq)
        dense = simulator_module._stream_count_dense(sim.law, seq)
        assert _same(fast, dense)
        reversal = fast[2]


def test_stream_count_is_bit_identical_on_random_blocks(sim: Simulator) -> None:
    rng = np.random.default_rng(10)
    for trial in range(400):
        m, n_sig = int(rng.integers(3, 60)), int(rng.integers(1, 40))
        x = rng.normal(size=(m, n_sig)) * 1e7
        if trial % 3 == 0:
            x = np.round(x, -7)  # plateaus and repeated values
        if trial % 5 == 0:
            x[:, 0] = 3.0e6  # a constant signal
        if trial % 7 == 0:
            x = np.cumsum(np.abs(x), axis=0)  # monotone signals
        if trial % 11 == 0:
            x[0] = x[1]  # carried reversal equal to the first sample
        assert _same(simulator_module._stream_count(sim.law, x),
                     simulator_module._stream_count_dense(sim.law, x)), trial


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


def test_operating_system_equals_the_checked_constructor(sim: Simulator) -> None:
    s = sim._s
    fast = operating_system(s.plant, sim._kr(s), 18.3)
    checked = dynamics.ModalSystem(fast.K.copy(), fast.C.copy())
    assert np.array_equal(fast.A, checked.A)
    assert not fast.K.flags.writeable and not fast.C.flags.writeable
    with pytest.raises(ValueError, match="K"), np.errstate(invalid="ignore"):
        operating_system(s.plant, sim._kr(s), float("inf"))  # still refused, naming K
