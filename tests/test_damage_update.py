"""The Simulator's damage update (``kernels/damage_update.py``): the compiled pass
(``kernels/_native/update.c``) against its numpy twin, bit for bit, on a Simulator's real
update and on adversarial fields (saturation, thresholds, NaN / inf, tiny shapes)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from aerodamage.analysis.simulator import OPERATOR_DXI, Simulator, SimulatorSettings
from aerodamage.case.loader import load_case
from aerodamage.kernels import _native, damage, failure
from aerodamage.kernels.damage import DamageLaw
from aerodamage.kernels.damage_update import DamageUpdate

LAW = DamageLaw()


def _native_or_skip() -> None:
    if _native.library() is None:
        pytest.skip(f"no compiled library: {_native.disabled_reason()}")


def _same(a: object, b: object) -> bool:
    """Equal bit for bit (arrays: dtype, shape and bytes; floats: NaN equals NaN)."""
    if isinstance(a, np.ndarray):
        return (isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape
                and a.tobytes() == b.tobytes())
    if isinstance(a, float) and isinstance(b, float):
        return math.copysign(1.0, a) == math.copysign(1.0, b) and (
            a == b or (math.isnan(a) and math.isnan(b)))
    return a == b


def _check(upd: DamageUpdate, dsum: np.ndarray, xi: np.ndarray, xi_ops: np.ndarray) -> None:
    twin = DamageUpdate(upd.law, upd.time_scale, upd.fraction, upd.dxi, native=False)
    got, want = upd(dsum, xi, xi_ops), twin(dsum, xi, xi_ops)
    for name, g, w in zip(want._fields, got, want, strict=True):
        assert _same(g, w), (name, g, w)
    if not want.grew:
        assert got.xi is xi


def test_the_twin_is_the_simulators_former_update() -> None:
    """The numpy twin is the update's former expressions: mean over the Gauss points,
    damage.grow, max |ξ - ξ_ops|, failure.saturated_extent."""
    rng = np.random.default_rng(3)
    dsum = rng.random((30, 4, 3)) * 1e48
    xi = rng.random((30, 3)) * 0.4
    ops = xi + rng.normal(0.0, 1e-4, xi.shape)
    res = DamageUpdate(LAW, 50.0, 0.9, OPERATOR_DXI, native=False)(dsum, xi, ops)
    mean = np.add.reduce(dsum, axis=1) * (1.0 / 4)
    new = damage.grow(LAW, xi, mean, 50.0, checked=False)
    assert res.grew and res.xi.tobytes() == new.tobytes()
    assert res.refresh == (float(np.max(np.abs(new - ops))) > OPERATOR_DXI)
    ext = failure.saturated_extent(new, LAW.xi_sat, 0.9, checked=False)
    assert res.extent.tobytes() == ext.tobytes() and res.extent_max == float(ext.max())
    assert (res.xi_min, res.xi_max) == (float(new.min()), float(new.max()))


def test_native_matches_the_twin_on_a_simulators_updates() -> None:
    """Every update of a Simulator whose damage grows fast (refreshes, saturation): the
    compiled pass gives the twin's floats, and the Simulator runs it."""
    _native_or_skip()
    case = load_case("paper-cantilever")
    sim = Simulator(case, SimulatorSettings(time_scale=600.0))
    sim.set_inputs(q_pa=case.q_of_lambda(19.3))
    seen = []
    original = DamageUpdate.__call__

    def spy(self: DamageUpdate, dsum: np.ndarray, xi: np.ndarray, ops: np.ndarray) -> object:
        seen.append((self, dsum.copy(), xi.copy(), ops.copy()))
        return original(self, dsum, xi, ops)

    DamageUpdate.__call__ = spy  # type: ignore[method-assign]
    try:
        for _ in range(3000):
            if not sim.advance(0.002):
                break
    finally:
        DamageUpdate.__call__ = original  # type: ignore[method-assign]
    assert len(seen) > 20 and sim.failure_mode == "saturation"
    upd = seen[0][0]
    assert upd.native
    for _, dsum, xi, ops in seen:
        _check(DamageUpdate(LAW, 600.0, 0.9, OPERATOR_DXI), dsum, xi, ops)


@pytest.mark.parametrize("shape", [(1, 1, 1), (1, 4, 1), (2, 1, 3), (3, 2, 5), (110, 4, 4)])
@pytest.mark.parametrize("seed", range(4))
def test_native_matches_the_twin_on_random_fields(shape: tuple[int, int, int],
                                                   seed: int) -> None:
    _native_or_skip()
    rng = np.random.default_rng(seed)
    n_elem, _, n_ply = shape
    dsum = rng.random(shape) * 10.0 ** rng.uniform(30, 60, shape)
    dsum[rng.random(shape) < 0.3] = 0.0
    xi = rng.random((n_elem, n_ply)) * 0.45  # some beyond xi_sat = 0.4: no change
    xi[rng.random(xi.shape) < 0.2] = LAW.xi_sat
    xi[rng.random(xi.shape) < 0.2] = 0.9 * LAW.xi_sat  # exactly at the saturation threshold
    ops = xi + rng.normal(0.0, 2e-4, xi.shape)
    for ts in (1.0, 1e3, 1e9, 0.0):
        _check(DamageUpdate(LAW, ts, 0.9, OPERATOR_DXI), dsum, xi, ops)


def test_native_matches_the_twin_at_the_edges() -> None:
    """No damage (no growth: ξ itself returned), a deviation of exactly dxi, NaN and inf in
    the sums, NaN in ξ and ξ_ops, saturated and over-saturated plies."""
    _native_or_skip()
    upd = DamageUpdate(LAW, 100.0, 0.9, OPERATOR_DXI)
    xi = np.full((4, 2), 0.1)
    zero = np.zeros((4, 3, 2))
    _check(upd, zero, xi, xi.copy())
    ro = zero.copy()
    ro.flags.writeable = False  # the Simulator's shared zero sums
    _check(upd, ro, xi, xi.copy())
    tiny = zero.copy()
    tiny[0, 0, 0] = 5e-324  # the smallest sum: grows by round-off only
    _check(upd, tiny, xi, xi.copy())
    big = zero + 1e50
    ops = xi.copy()
    _check(upd, big, xi, ops)
    grown = upd(big, xi, ops).xi
    at_dxi = grown - OPERATOR_DXI  # every deviation exactly dxi (or its round-off)
    _check(upd, big, xi, at_dxi)
    for bad in (math.nan, math.inf):
        d = big.copy()
        d[1, 2, 1] = bad
        _check(upd, d, xi, ops)
    x = xi.copy()
    x[2, 0] = math.nan
    _check(upd, big, x, ops)
    o = ops.copy()
    o[3, 1] = math.nan
    _check(upd, big, xi, o)
    sat = np.array([[0.4, 0.5], [0.36, 0.0], [0.3599999999999999, 0.41], [0.2, 0.4]])
    _check(upd, big, sat, sat.copy())
    _check(DamageUpdate(LAW, 1.0, 1.0, 0.0), big, sat, sat.copy())


def test_other_layouts_take_the_twin() -> None:
    """Fortran-ordered, strided, float32 or mismatched inputs run the numpy twin (the C
    code is only called on C-contiguous float64 arrays of matching shapes)."""
    upd = DamageUpdate(LAW, 10.0, 0.9, OPERATOR_DXI)
    rng = np.random.default_rng(7)
    dsum = rng.random((6, 4, 3)) * 1e50
    xi = rng.random((6, 3)) * 0.3
    twin = DamageUpdate(LAW, 10.0, 0.9, OPERATOR_DXI, native=False)
    for d, x in ((np.asfortranarray(dsum), xi), (dsum, np.asfortranarray(xi)),
                 (dsum[:, ::2], xi), ((dsum * 1e-30).astype(np.float32), xi)):
        got, want = upd(d, x, x.copy()), twin(d, x, x.copy())
        assert all(_same(g, w) for g, w in zip(got, want, strict=True))
    with pytest.raises(ValueError):
        upd(dsum, xi[:5], xi[:5].copy())  # a shape that does not broadcast: numpy's error


def test_describe_is_memoised_on_identity() -> None:
    upd = DamageUpdate(LAW, 10.0, 0.9, OPERATOR_DXI)
    xi = np.full((5, 2), 0.37)
    ext, top, lo, hi = upd.describe(xi)
    assert ext.tolist() == [1.0, 1.0] and top == 1.0 and lo == hi == 0.37
    assert upd.describe(xi)[0] is ext
    other = np.full((5, 2), 0.1)
    assert upd.describe(other)[0].tolist() == [0.0, 0.0]
