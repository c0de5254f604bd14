"""Streaming rainflow damage of many stress signals that are linear in a few modal amplitudes,
evaluated only where a peak can add damage (the time-domain Simulator's count).

The signals are σ_i(t) = S_i · η(t): row i of a (n_sig, n) stress operator ``sig2`` times the
modal amplitudes η (n,) sampled at every internal step of the response (n_t samples per
block, n ~ 16, n_sig ~ 1760 ply stress points). Counting every signal at every sample costs
n_sig · n_t · n multiply-adds and a dense pass of the rainflow kernel per block; this module
gives the same damage sums, up to round-off, from a small part of that work.

Why the peaks alone decide the count
------------------------------------
With peak driving (``kernels/rainflow.py``: a cycle adds f(σ_max) = max(σ_max - σ_ref, 0)^m,
exactly 0 below the endurance limit) every rainflow cycle has one peak -- a local maximum of
the history -- as its maximum, and every interior peak is the maximum of exactly one closed
cycle or of two residue half cycles. So the rainflow damage sum of a history is

    D = Σ_{interior peaks p} f(p) + ½ f(σ_first)·[falls after it] + ½ f(σ_last)·[rises into it],

whatever the order of the cycles, and the increment of a block of a stream (the count of the
history up to the block's end less that up to its first row, :func:`rainflow.stream_count_dense`'s
definition) is Σ f over the peaks at rows 0 .. n_t - 2 (row 0 is judged with the direction
carried into it) + ½ f(σ_last)·[rising at the end] - ½ f(σ_0)·[rising into row 0]. A
plateau counts once, as in the kernel. (The cycles of a block are half its reversals,
:func:`count_reversals`: the Simulator counts them on the one signal whose cycles it
reports.)
``tests/test_modal_count.py`` checks both against the ASTM E1049 kernel on whole histories.

Where a peak can add damage
---------------------------
Only peaks with p >= p_min = max(endurance, σ_ref) (and p > σ_ref) add anything, so:

1. Signals: |σ_i(t)| <= |S_i| · max_t |η(t)| (the modal envelope); a signal whose envelope
   is below p_min adds exactly 0 in the block and is not evaluated (only the direction of
   its last difference, carried to the next block).
2. Intervals: the stresses of the remaining signals are computed at every ``stride``-th
   sample (and the last). Between two such samples the modal amplitudes deviate from their
   linear interpolation by at most dmax_j (componentwise, interval j), so σ_i stays below
   max(σ_i(c_j), σ_i(c_j+1)) + |S_i| · dmax_j; and the differences Δη_t of consecutive
   samples lie in the box [lo_j, hi_j], so S_i · Δη_t has the sign of S_i · mid_j wherever
   |S_i · mid_j| > |S_i| · rad_j (interval arithmetic): σ_i is then strictly monotone over
   the interval, which has no peak inside. Peaks at the coarse samples between two
   proven intervals are read from the coarse stresses.
3. Only the intervals that can reach p_min and are not proven monotone are evaluated at
   every sample (all such intervals of all signals in one product over the rows they
   need), and their peaks found there.

The bounds carry a relative margin far above round-off (``MARGIN`` of the envelope), so a
proof never depends on the last bits; a signal with a plateau (two equal consecutive
samples) in an evaluated interval is counted from its whole block (exact kernel semantics).
The answer does not depend on ``stride`` (only the cost does), which the tests check.

The compiled count
------------------
Where the compiled library is present (``kernels/_native``, ``count.c``), :func:`count_block`
and :func:`count_signal_reversals` run in C, one call per block (:func:`native_bounds` computes
the bounds in C beforehand when the caller needs the envelope first): the same method per
signal with early exits (envelope screen, coarse stresses, the interval bounds only where
the coarse values come near p_min, every row only of the intervals that signal needs), on
the stresses σ_t = Σ_m η_t,m S_m summed in the mode order, so that every decision is the
dense kernel's on those numbers. The numpy functions here are its reference twin (``native
=False``, or ``AERODAMAGE_NATIVE=0``): the two agree to round-off (the stresses are summed
in another order), ``tests/test_native_count.py``. :meth:`NativeCounter.piece` is one piece
of the Simulator's count in one call: the count, the lifetime sums, the signal whose cycles
are counted and its reversals (the Simulator's numpy bookkeeping, bit for bit).
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ._native import address as _addr
from ._native import bind, disabled_reason
from .rainflow import peak_damage

__all__ = ["MARGIN", "STRIDE", "BlockBounds", "NativeBounds", "NativeCounter", "block_bounds",
           "count_block", "count_reversals", "count_signal_reversals", "damage_threshold",
           "joint_operator", "native_available", "native_bounds"]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: default stride of the coarse samples (internal steps; at the default case 1/23 of the
#: gust period: few intervals to bound, few evaluated near each peak)
STRIDE = 16
#: relative margin (of each signal's envelope) added to every bound, far above the
#: round-off of a stress sample (~n · 1e-16 of the envelope)
MARGIN = 1e-12


def damage_threshold(sigma_ref: float, endurance: float) -> float:
    """p_min [Pa]: a cycle whose peak is below it adds exactly 0 (f(p) > 0 needs
    p > σ_ref and p >= endurance)."""
    return max(float(sigma_ref), float(endurance))


def _directions(sig: FloatArray, rising: BoolArray) -> tuple[FloatArray, FloatArray]:
    """(d, carried), each (n_t, k): d[t] the sign of σ_t - σ_{t-1} (d[0] the direction
    carried into row 0: +1 rising, -1 not), carried[t] the last non-zero d up to t (a
    plateau keeps the direction before it)."""
    n_t = sig.shape[0]
    d = np.empty(sig.shape)
    d[0] = np.where(rising, 1.0, -1.0)
    np.sign(np.diff(sig, axis=0), out=d[1:])
    rows = np.arange(n_t)[:, None]
    last = np.maximum.accumulate(np.where(d != 0.0, rows, 0), axis=0)
    return d, np.take_along_axis(d, last, axis=0)


def count_reversals(sig: FloatArray, rising: bool) -> tuple[int, bool]:
    """The reversals of a block ``sig`` (n_t,) of one signal's stream (rows 0 .. n_t - 2:
    where the direction changes, a plateau counting once) and whether it rises into the
    last row; ``rising``: the direction carried into row 0. Half the reversals are the
    rainflow cycles the block adds (every reversal closes a range, a cycle is two ranges)."""
    d = sig[1:] - sig[:-1]
    up = d[d != 0.0] > 0.0  # plateaus keep the direction before them
    if up.size == 0:
        return 0, bool(rising)
    turns = int(np.count_nonzero(up[1:] != up[:-1])) + int(bool(up[0]) != bool(rising))
    return turns, bool(up[-1])


def _dense(sig: FloatArray, rising: BoolArray, exponent: float, sigma_ref: float,
           endurance: float) -> tuple[FloatArray, BoolArray]:
    """The damage increments of whole blocks ``sig`` (n_t, k) (plateaus allowed), the
    reference semantics of :func:`count_block`; -> (damage, rising at the end)."""
    d, carried = _directions(sig, rising)
    peak = np.zeros(sig.shape, dtype=bool)
    peak[:-1] = (carried[:-1] > 0.0) & (d[1:] < 0.0)
    fp = peak_damage(sig, exponent, sigma_ref, endurance)
    rise_end = carried[-1] > 0.0
    added = (fp * peak).sum(axis=0) + 0.5 * (fp[-1] * rise_end - fp[0] * rising)
    return np.maximum(added, 0.0), rise_end


@lru_cache(maxsize=64)
def _grid(n_t: int, stride: int) -> tuple[NDArray[np.intp], FloatArray, FloatArray, FloatArray]:
    """The coarse rows c (n_j + 1,) of a block of n_t >= 3 rows (every stride-th row and the
    last; the last interval has >= 2 differences) and, per interval, as (n_j, 1) columns:
    its length L, the deviation factor L²/8 and the slope-spread factor L (L - 1)/2."""
    c = np.append(np.arange(0, n_t - 2, stride), n_t - 1)
    length = np.diff(c).astype(np.float64)[:, None]
    for a in (c, length):
        a.setflags(write=False)
    dev, spr = 0.125 * length**2, 0.5 * length * (length - 1.0)
    dev.setflags(write=False)
    spr.setflags(write=False)
    return c, length, dev, spr


@dataclass(frozen=True)
class BlockBounds:
    """Bounds of the modal amplitudes of one block (n_t, n), from its coarse rows.

    c : (n_j + 1,) the coarse rows; eta_c : (n_j + 1, n) their amplitudes; curv : (n_j, n)
    the largest |second difference| of each mode over each interval (and one beyond its
    end); envelope : (n,) max_t |η_m(t)| <= envelope_m over the block (from the coarse rows
    and curv: the deviation from the chord is at most curv·L²/8); left : (3 n_j + 1, 2n)
    the rows that, times [S | |S|]ᵀ of a signal, give its coarse stresses, the spread of
    its differences about each chord's slope (curv·L(L - 1)/2) and its largest deviation
    from each chord (curv·L²/8), each bound with the margin MARGIN · |S|·envelope."""

    c: NDArray[np.intp]
    eta_c: FloatArray
    curv: FloatArray
    envelope: FloatArray
    left: FloatArray


def block_bounds(eta: FloatArray, stride: int = STRIDE) -> BlockBounds:
    """:class:`BlockBounds` of ``eta`` (n_t >= 3, n) with coarse rows every ``stride``."""
    n_t, n = eta.shape
    c, _, dev, spr = _grid(n_t, stride)
    n_j = c.size - 1
    d1 = eta[1:] - eta[:-1]
    dd = d1[1:] - d1[:-1]
    np.abs(dd, out=dd)
    curv = np.empty((n_j, n))
    body = (n_j - 1) * stride
    if n_j > 1:
        np.maximum.reduce(dd[:body].reshape(n_j - 1, stride, n), axis=1, out=curv[:-1])
    np.maximum.reduce(dd[body:], axis=0, out=curv[-1])
    ec = eta.take(c, axis=0)
    aec = np.abs(ec)
    dev_c = dev * curv
    envelope = np.maximum.reduce(np.maximum(aec[:-1], aec[1:]) + dev_c, axis=0)
    left = np.zeros((3 * n_j + 1, 2 * n))
    left[: n_j + 1, :n] = ec
    margin = MARGIN * envelope
    np.add(spr * curv, margin, out=left[n_j + 1: 2 * n_j + 1, n:])
    np.add(dev_c, margin, out=left[2 * n_j + 1:, n:])
    return BlockBounds(c, ec, curv, envelope, left)


def _peaks(eta: FloatArray, s: FloatArray, c: NDArray[np.intp], need: BoolArray,
           r_end: BoolArray, r0: BoolArray, law: tuple[float, float, float]
           ) -> tuple[FloatArray, BoolArray, BoolArray | None]:
    """The peaks of the needed intervals (:func:`count_block`): the stresses η @ sᵀ at every
    row of the intervals some signal needs (and one beyond each end), the peaks at the rows
    each signal tests, -> (Σ f of each signal's peaks (k,), the direction into the last row
    (``r_end`` where the last interval is not evaluated), the signals with a plateau in what
    they test (None: none))."""
    n_t = eta.shape[0]
    n_j = c.size - 1
    k = need.shape[1]
    add = np.zeros(k)
    flat = None
    nj = np.asarray(need.any(axis=1)).nonzero()[0]
    if nj.size == 0:
        return add, r_end, flat
    # rows to evaluate: c_j - 1 .. c_{j+1} + 1 of every interval some signal needs (few)
    mark = np.zeros(n_t, dtype=bool)
    for j in nj.tolist():
        mark[max(int(c[j]) - 1, 0): int(c[j + 1]) + 2] = True
    rows = mark.nonzero()[0]
    fine = eta.take(rows, axis=0) @ s.T  # (n_r, k)
    # the positions each signal tests: the rows of its needed intervals (the last row
    # is the next block's first); c_j = j * stride but for the last
    tested = need[np.minimum(rows // int(c[1]), n_j - 1)]
    if rows[-1] == n_t - 1:
        tested[-1] = False
    # d[r] = fine[r] - fine[r-1] where rows r-1, r are consecutive (else untested)
    d = np.empty((rows.size + 1, k))
    np.subtract(fine[1:], fine[:-1], out=d[1:-1])
    d[-1] = 0.0
    if rows[0] == 0:  # row 0: the direction carried into it
        d[0] = np.where(r0, 1.0, -1.0)
    else:
        d[0] = 0.0
        tested[0] = False
    gap = (rows[1:] != rows[:-1] + 1).nonzero()[0]
    if gap.size:
        tested[gap] = False
        tested[gap + 1] = False
    d_l, d_r = d[:-1], d[1:]
    if (d[1:-1] == 0.0).any():  # plateaus (rare): those signals are counted densely
        flat = (tested & ((d_l == 0.0) | (d_r == 0.0))).any(axis=0)
    hit = (tested & (d_l > 0.0) & (d_r < 0.0)).ravel().nonzero()[0]
    if hit.size:
        add = np.bincount(hit % k, weights=peak_damage(fine.ravel()[hit], *law),
                          minlength=k).astype(np.float64)
    if rows[-1] == n_t - 1:  # the last interval needed: its last difference
        last_n = need[-1]
        if flat is not None:
            flat |= last_n & (d[-2] == 0.0)
        r_end = np.where(last_n, d[-2] > 0.0, r_end)
    return add, r_end, flat


def count_block(eta: FloatArray, joint: FloatArray, rising: BoolArray, exponent: float,
                sigma_ref: float, endurance: float, *, stride: int = STRIDE,
                bounds: BlockBounds | NativeBounds | None = None,
                subset: NDArray[np.intp] | None = None, native: bool | None = None,
                counter: NativeCounter | None = None) -> tuple[FloatArray, BoolArray]:
    """One block of the streaming count of the signals σ = η @ Sᵀ (module docstring).

    eta : (n_t, n) modal amplitudes, row 0 the last sample of the previous block (or the
        first sample); joint : (n_sig, 2n) the stress operator S [Pa per unit η] and its
        absolute values side by side, [S | |S|] (:func:`joint_operator`); rising : (n_sig,)
        whether each signal rose into row 0 (its last non-zero difference before it was
        > 0); exponent m, sigma_ref σ_ref [Pa], endurance [Pa]: the law (``DamageLaw``);
        stride >= 1: coarse sample spacing (cost only); bounds: :func:`block_bounds` of
        eta with this stride, if already computed (a :class:`NativeBounds` for the compiled
        count, a :class:`BlockBounds` for numpy's; the other kind is recomputed); subset:
        the signals to count (None: all); the others add 0 and keep ``rising``; native: the
        compiled count (None: where the library is present; False: numpy's); counter: a
        :class:`NativeCounter` of this ``joint`` for the compiled count (build it once per
        operator: it caches the float32 screen; else one without it is made per call).

    Returns (n_sig,) the damage sum the block adds (Σ f, as ``rainflow.stream_count_dense``)
    and whether each signal rises into the last row (carry it to the next block).
    """
    n_t, n = eta.shape
    n_sig = joint.shape[0]
    if n_t < 2 or n_sig == 0:
        return np.zeros(n_sig), rising.copy()
    if native is not False and _count_lib() is not None:
        if counter is not None and counter.joint.shape == joint.shape:
            return counter.count(eta, rising, exponent, sigma_ref, endurance, stride=stride,
                                 bounds=bounds if isinstance(bounds, NativeBounds) else None,
                                 subset=subset)
        return _count_native(eta, joint, rising, (exponent, sigma_ref, endurance), stride,
                             bounds if isinstance(bounds, NativeBounds) else None, subset)
    if isinstance(bounds, NativeBounds):
        bounds = None
    added = np.zeros(n_sig)
    law = (exponent, sigma_ref, endurance)
    p_min = damage_threshold(sigma_ref, endurance)
    strict = endurance <= sigma_ref  # f(p) > 0 iff p > σ_ref, else iff p >= endurance
    pool = None if subset is None else np.asarray(subset, dtype=np.intp)
    ops = joint if pool is None else joint.take(pool, axis=0)
    if n_t < 3:  # one difference: no interval to bound
        rise_out = rising.copy()
        r_pool = rising if pool is None else rising[pool]
        a, r = _dense(eta @ ops[:, :n].T, r_pool, *law)
        if pool is None:
            return a, r
        added[pool], rise_out[pool] = a, r
        return added, rise_out
    b = block_bounds(eta, stride) if bounds is None else bounds
    c = b.c
    n_j = c.size - 1
    # one product: the direction of every signal's last difference and its envelope
    probe = np.zeros((2 * n, 2))
    np.subtract(eta[-1], eta[-2], out=probe[:n, 0])
    probe[n:, 1] = b.envelope
    last_env = ops @ probe
    last, env = last_env[:, 0], last_env[:, 1]
    r_pool = rising if pool is None else rising[pool]
    r_new = last > 0.0
    zero = (last == 0.0).nonzero()[0]
    if zero.size:  # a plateau at the end (rare): the last non-zero difference's direction
        r_new[zero] = _directions(eta @ ops[zero, :n].T, r_pool[zero])[1][-1] > 0.0
    reach = env * (1.0 + MARGIN)
    sel = (reach > p_min if strict else reach >= p_min).nonzero()[0]
    if pool is None:
        rise_out = r_new
    else:
        rise_out = rising.copy()
        rise_out[pool] = r_new
    if sel.size == 0:
        return added, rise_out
    ci = sel if pool is None else pool[sel]
    js = ops.take(sel, axis=0)
    r0 = r_pool.take(sel)
    # coarse stresses, the spread of the differences about each chord's slope and the
    # deviation from each chord (margins included): one product
    prod = b.left @ js.T  # (3 n_j + 1, k)
    coarse, spread, dev = prod[: n_j + 1], prod[n_j + 1: 2 * n_j + 1], prod[2 * n_j + 1:]
    rise = coarse[1:] - coarse[:-1]
    up = rise > spread
    down = rise < -spread
    top = np.maximum(coarse[:-1], coarse[1:])
    top += dev
    live = top > p_min if strict else top >= p_min
    unproven = live & ~(up | down)  # (n_j, k): may hold a peak that adds damage
    # a peak may sit at c_j where interval j is proven falling and interval j - 1 rises or
    # is unproven (row 0: the carried direction): interval j is evaluated too, and finds
    # it at its first row; every position is then tested by its own interval only
    need = unproven.copy()
    need[1:] |= live[1:] & down[1:] & (up[:-1] | unproven[:-1])
    need[0] |= live[0] & r0 & down[0]

    # the direction into the last row: the one of the last difference, from the needed
    # last interval's own samples where it is evaluated (consistent with its peaks)
    add, r_end, flat = _peaks(eta, js[:, :n], c, need, r_new.take(sel), r0, law)
    # an unproven, not needed last interval has σ_last < p_min: its direction is irrelevant
    ends = peak_damage(coarse[::n_j], *law)  # rows 0 and n_j
    add += 0.5 * (ends[1] * r_end - ends[0] * r0)
    if flat is not None and flat.any():  # a plateau: those signals' whole block, exactly
        fi = np.flatnonzero(flat)
        add[fi], r_end[fi] = _dense(eta @ js[fi, :n].T, r0[fi], *law)
    np.maximum(add, 0.0, out=add)
    added[ci] = add
    rise_out[ci] = r_end
    return added, rise_out


def joint_operator(sig2: FloatArray) -> FloatArray:
    """[S | |S|] (n_sig, 2n): a stress operator and its absolute values side by side, the
    operator argument of :func:`count_block` (cache it with the operator)."""
    return np.ascontiguousarray(np.hstack([sig2, np.abs(sig2)]))


# -------------------------------------------------------------------- the compiled count --

_I64, _F64, _PTR, _U8 = ctypes.c_int64, ctypes.c_double, ctypes.c_void_p, ctypes.c_uint8
_DT_F64 = np.dtype(np.float64)  # (an identity test: the dtype of every float64 array)
_LIB: dict[str, Any] = {}


class _Lib:
    """count.c's functions, bound as PYFUNCTYPE (called with the GIL held: releasing and
    taking it back costs about as much as a short kernel; the FMU is single-threaded)."""

    def __init__(self) -> None:
        self.ad_count_work_size = bind("ad_count_work_size", _I64, _I64, _I64, _I64)
        self.ad_count_bounds = bind("ad_count_bounds", _I64, _I64, _I64, _PTR, _I64, _PTR,
                                    _I64, _PTR)
        self.ad_count_block = bind(
            "ad_count_block", _I64,
            _I64, _I64, _PTR, _I64, _PTR, _PTR, _F64, _PTR, _I64, _PTR,  # block, screen
            _F64, _F64, _F64, _I64, _PTR, _I64, _I64, _PTR, _PTR,  # law, work, outputs
            _PTR, _I64, _PTR)  # envelope, top
        self.ad_count_reversals = bind("ad_count_reversals", _I64, _I64, _I64, _PTR, _PTR,
                                       _U8, _PTR, _PTR, _I64, _I64)
        # (params, io, eta, rising, total, out): pointers only (PieceParams, count.c)
        self.ad_count_piece = bind("ad_count_piece", _I64, _PTR, _PTR, _PTR, _PTR, _PTR, _PTR)


class PieceParams(ctypes.Structure):
    """``ad_count_piece_params`` of count.c (keep the two in step): what
    :meth:`NativeCounter.piece` passes by pointer, set once per counter and law."""

    _fields_ = [("n", _I64), ("n_sig", _I64), ("stride", _I64), ("joint", _PTR),
                ("screen", _PTR), ("s_max", _F64), ("exponent", _F64), ("sigma_ref", _F64),
                ("endurance", _F64), ("switch_factor", _F64), ("tie_factor", _F64),
                ("work", _PTR), ("work_len", _I64)]


def _count_lib() -> Any:
    """count.c's functions (:class:`_Lib`), or None (no library, or one without them)."""
    if "lib" not in _LIB:
        lib = _Lib()
        _LIB["lib"] = lib if all(f is not None for f in vars(lib).values()) else None
    return _LIB["lib"]


def native_available() -> bool:
    """Whether :func:`count_block` and :func:`count_signal_reversals` run compiled."""
    return _count_lib() is not None


def _contiguous(a: NDArray[Any], dtype: Any, shape: tuple[int, ...], what: str
                ) -> NDArray[Any]:
    """``a`` as a C-contiguous array of ``dtype`` and ``shape`` (a copy only if needed)."""
    out = np.ascontiguousarray(a, dtype=dtype)
    if out.shape != shape:
        raise ValueError(f"{what}: shape {out.shape}, expected {shape}")
    return out


def _f64(a: NDArray[Any], shape: tuple[int, ...], what: str) -> FloatArray:
    """``a`` as a C-contiguous float64 array of ``shape`` (a copy only if needed)."""
    return _contiguous(a, np.float64, shape, what)


@dataclass(slots=True)
class NativeBounds:
    """The compiled count's bounds of one block (n_t >= 3, n) with coarse rows every
    ``stride``: ``work`` (the C layout, count.c; also the count's scratch), ``envelope``
    (n,) max_t |η_m(t)| <= it (as :attr:`BlockBounds.envelope`, to round-off). Valid only
    for the block it was made from: ``source`` (the caller's array), ``eta`` (its C-contiguous
    float64 data, ``source`` itself unless a copy was needed) at ``eta_addr``; made by a
    :class:`NativeCounter` (``owner``, generation ``gen``), its work is the counter's and
    valid until the counter's next :meth:`NativeCounter.bounds` (the counter checks)."""

    n_t: int
    n: int
    stride: int
    work: FloatArray
    envelope: FloatArray
    source: FloatArray
    eta: FloatArray
    eta_addr: int
    work_addr: int
    owner: object = None
    gen: int = 0


def _make_bounds(lib: Any, eta: FloatArray, stride: int,
                 reuse: tuple[FloatArray, int] | None = None
                 ) -> tuple[NativeBounds | None, tuple[FloatArray, int] | None]:
    """:class:`NativeBounds` of ``eta`` (n_t, n) by ``ad_count_bounds`` (None: n_t < 3), in
    the work buffer ``reuse`` (array, address) if it is large enough, else a new one; ->
    (the bounds, the buffer used)."""
    source = eta
    if not (eta.dtype == np.float64 and eta.flags.c_contiguous):
        eta = np.ascontiguousarray(eta, dtype=np.float64)
    if eta.ndim != 2 or eta.shape[1] < 1:
        raise ValueError(f"eta: shape {eta.shape}, expected (n_t, n)")
    n_t, n = eta.shape
    if n_t < 3:
        return None, reuse
    size = int(lib.ad_count_work_size(n_t, n, int(stride)))
    if size <= 0:
        raise ValueError(f"bad block {eta.shape} or stride {stride}")
    if reuse is None or reuse[0].size < size + n:
        buf = np.empty(size + n)  # the work, then the envelope
        reuse = (buf, _addr(buf))
    buf, addr = reuse
    eta_addr = _addr(eta)
    code = lib.ad_count_bounds(n_t, n, eta_addr, int(stride), addr, size, addr + 8 * size)
    if code < 0:  # pragma: no cover - sizes were checked above
        raise RuntimeError(f"ad_count_bounds failed ({code})")
    return NativeBounds(n_t, n, int(stride), buf[:size], buf[size:size + n].copy(), source,
                        eta, eta_addr, addr), reuse


class NativeCounter:
    """The compiled count (count.c) bound to one stress operator: ``joint`` [S | |S|]
    (n_sig, 2n) and its transpose, their addresses cached (build one per operator and keep
    it with it: a call then costs a few us of ctypes on top of the C).

    Every method checks the shapes, dtypes and contiguity of what it is given (or copies),
    and count.c checks the sizes and indices again, so no input reaches memory outside its
    arrays."""

    def __init__(self, joint: FloatArray, *, screen: bool = True) -> None:
        """joint (n_sig, 2n); screen: build the float32 screen (``screen32``: S rounded to
        nearest and |S| rounded up, transposed (2n, n_sig), and ``s_max`` >= max |S|; half
        the memory the screen of every signal reads per block), else the screen runs on the
        doubles per signal (slower, the same results)."""
        lib = _count_lib()
        if lib is None:
            raise RuntimeError(f"no compiled library: {disabled_reason()}")
        if joint.ndim != 2 or joint.shape[1] % 2 or joint.shape[1] == 0:
            raise ValueError(f"joint: shape {joint.shape}, expected (n_sig, 2n)")
        self._lib = lib
        self.joint = _f64(joint, joint.shape, "joint")
        self.n_sig, self.n = self.joint.shape[0], self.joint.shape[1] // 2
        self.screen32: NDArray[np.float32] | None = None
        self.s_max = -1.0
        if screen and self.n_sig:
            sig = self.joint[:, :self.n]
            with np.errstate(over="ignore"):
                s32 = sig.astype(np.float32)
                a = np.abs(sig)
                a32 = a.astype(np.float32)
            a32 = np.where(a32.astype(np.float64) < a, np.nextafter(a32, np.float32(np.inf)),
                           a32)
            self.screen32 = np.ascontiguousarray(np.vstack([s32.T, a32.T]))
            self.s_max = float(a32.max(initial=0.0))
        self._j = _addr(self.joint)
        self._sc = _addr(self.screen32) if self.screen32 is not None else 0
        # the last directions returned and their address: passed back as the next block's
        # (the streaming case), they need no new address look-up
        # (and, from piece(), the sums and their address: (rising, address, total | None,
        # address))
        self._last: tuple[BoolArray, int, FloatArray | None, int] | None = None
        #: piece()'s parameters (configure()), their address and its io block
        self._piece: tuple[PieceParams, int, NDArray[np.int64]] | None = None
        self._piece_io = 0
        self._piece_rows = -1
        self._piece_buf: tuple[FloatArray, int] | None = None  # the work prm points to
        self._buf: tuple[FloatArray, int] | None = None  # the bounds' work (reused)
        self._gen = 0  # bounds made so far
        self._rev = np.zeros(1, dtype=np.uint8)  # reversals: the direction out
        self._rev_addr = _addr(self._rev)
        self._hint = -1  # the signal last asked of reversals(): count() does it too
        self._memo: tuple[Any, ...] | None = None  # (block, signal, rising, turns, rise)
        #: the bounds the last count() used or made (None for n_t < 3), its envelope (n,)
        self.last: NativeBounds | None = None
        self.envelope: FloatArray = np.zeros(self.n)

    def bounds(self, eta: FloatArray, stride: int = STRIDE) -> NativeBounds | None:
        """:class:`NativeBounds` of ``eta`` (n_t, n); None for n_t < 3 (no bounds). Its work
        is this counter's buffer (reused: a fresh one per block costs page faults), valid
        until the next call (:meth:`count` and :meth:`reversals` check, and recompute
        otherwise)."""
        if eta.ndim != 2 or eta.shape[1] != self.n:
            raise ValueError(f"eta: shape {eta.shape}, expected (n_t, {self.n})")
        self._gen += 1
        b, self._buf = _make_bounds(self._lib, eta, stride, self._buf)
        if b is not None:
            b.owner, b.gen = self, self._gen
        return b

    def _valid(self, bounds: NativeBounds | None, eta: FloatArray, stride: int) -> bool:
        """Whether ``bounds`` hold for this ``eta`` (the very array) and stride (and, if made
        by this counter, are its latest)."""
        return bounds is not None and bounds.source is eta and bounds.n == self.n \
            and bounds.stride == stride and (bounds.owner is not self or bounds.gen == self._gen)

    def _block(self, eta: FloatArray, stride: int, bounds: NativeBounds | None
               ) -> tuple[FloatArray, int, FloatArray, int, int]:
        """(eta's C-contiguous float64 data (eta itself unless a copy was needed), its
        address, the work, its address, whether it holds the bounds already): ``bounds``'
        when they were made from this very ``eta``, else this counter's work buffer (reused;
        the count fills the bounds in)."""
        n = self.n
        if bounds is not None and self._valid(bounds, eta, stride):
            return bounds.eta, bounds.eta_addr, bounds.work, bounds.work_addr, 1
        if not (eta.dtype == np.float64 and eta.flags.c_contiguous):
            eta = np.ascontiguousarray(eta, dtype=np.float64)
        if eta.ndim != 2 or eta.shape[1] != n or eta.shape[0] < 1:
            raise ValueError(f"eta: shape {eta.shape}, expected (n_t, {n})")
        size = int(self._lib.ad_count_work_size(eta.shape[0], n, stride)) \
            if eta.shape[0] >= 2 else 0
        if size < 0:
            raise ValueError(f"bad block {eta.shape} or stride {stride}")
        if self._buf is None or self._buf[0].size < size + n:
            buf = np.empty(max(size + n, 1))
            self._buf = (buf, _addr(buf))
        self._gen += 1  # earlier bounds in the buffer are overwritten
        return eta, _addr(eta), self._buf[0][:max(size, 1)], self._buf[1], 0

    def _pool(self, subset: NDArray[np.intp]) -> tuple[NDArray[np.int64], int]:
        """The subset as int64 indices (checked) and its size (an empty one: a dummy
        index, size 0)."""
        pool = np.ascontiguousarray(subset, dtype=np.int64).reshape(-1)
        if pool.size and (int(pool.min()) < 0 or int(pool.max()) >= self.n_sig):
            raise IndexError("subset: index out of range")
        if pool.size == 0:
            return np.zeros(1, dtype=np.int64), 0
        return pool, pool.size

    def count(self, eta: FloatArray, rising: BoolArray, exponent: float, sigma_ref: float,
              endurance: float, *, stride: int = STRIDE, bounds: NativeBounds | None = None,
              subset: NDArray[np.intp] | None = None) -> tuple[FloatArray, BoolArray]:
        """:func:`count_block` of ``eta`` (n_t, n) through this operator -> (added (n_sig,),
        rising out (n_sig,)). ``bounds``: :meth:`bounds` of this eta and stride (used when
        made from this very array), else the count computes them in the same call: then
        :attr:`last` holds them (None for n_t < 3) and :attr:`envelope` the block's modal
        envelope (n,) either way. The reversals of the signal last asked of
        :meth:`reversals` are computed in the same call (and returned by it when asked for
        the same signal of this block with the same carried direction)."""
        n, n_sig = self.n, self.n_sig
        stride = int(stride)
        if stride < 1:
            raise ValueError(f"stride {stride} < 1")
        source = eta
        eta, eta_addr, work, work_addr, have = self._block(eta, stride, bounds)
        n_t = eta.shape[0]
        rise_in = rising
        if not (rise_in.dtype == np.bool_ and rise_in.flags.c_contiguous):
            rise_in = np.ascontiguousarray(rising, dtype=np.bool_)
        if rise_in.shape != (n_sig,):
            raise ValueError(f"rising: shape {rise_in.shape}, expected ({n_sig},)")
        if n_t < 2 or n_sig == 0:
            self.last, self.envelope = None, np.abs(eta).max(axis=0, initial=0.0)
            return np.zeros(n_sig), rise_in.copy()
        last = self._last
        rise_addr = last[1] if last is not None and last[0] is rise_in else _addr(rise_in)
        pool, k = (None, 0) if subset is None else self._pool(subset)
        sub = 0 if pool is None else _addr(pool)
        top = self._hint if self._hint < n_sig else -1
        # one buffer for the outputs: added (n_sig doubles), the envelope (n doubles), the
        # top's reversals and direction (2 int64), the directions (n_sig bytes); the arrays
        # returned are views of it; ad_count_block writes all of them (0 and rising[i] for
        # the signals not counted)
        nb = 8 * (n_sig + n + 2)
        out = np.empty(nb + n_sig, dtype=np.uint8)
        o = _addr(out)
        added = out[:8 * n_sig].view(np.float64)
        envelope = out[8 * n_sig: 8 * (n_sig + n)].view(np.float64)
        tail = out[8 * (n_sig + n): nb].view(np.int64)
        rise_out = out[nb:].view(np.bool_)
        code = self._lib.ad_count_block(
            n_t, n, eta_addr, n_sig, self._j, self._sc, self.s_max, rise_addr, k, sub,
            float(exponent), float(sigma_ref), float(endurance), stride, work_addr,
            work.size, have, o, o + nb, o + 8 * n_sig, top, o + 8 * (n_sig + n))
        if code < 0:  # pragma: no cover - the arguments were checked above
            raise RuntimeError(f"ad_count_block failed ({code})")
        self._last = (rise_out, o + nb, None, 0)
        self.envelope = envelope
        if have:
            self.last = bounds
        elif n_t >= 3:
            self.last = NativeBounds(n_t, n, stride, work, envelope, source, eta, eta_addr,
                                     work_addr, self, self._gen)
        else:
            self.last = None
        self._memo = (source, top, bool(rise_in[top]), int(tail[0]), bool(tail[1])) \
            if top >= 0 else None
        return added, rise_out

    def reversals(self, eta: FloatArray, i: int, rising: bool,
                  bounds: NativeBounds | None = None) -> tuple[int, bool]:
        """:func:`count_reversals` of signal ``i``'s stresses σ = η Sᵢ over the block ``eta``
        (n_t, n) from the carried direction ``rising`` -> (reversals, rising into the last
        row); σ summed as :meth:`count` sums it (from the bounds' transposed η when
        ``bounds`` were made from this very array)."""
        i = int(i)
        if not 0 <= i < self.n_sig:
            raise IndexError(f"signal {i} of {self.n_sig}")
        memo, self._hint = self._memo, i
        if memo is not None and memo[0] is eta and memo[1] == i and memo[2] == bool(rising):
            return memo[3], memo[4]  # computed by the count of this block
        row = self._j + 16 * self.n * i  # S_i: row i of joint (2n doubles), its first half
        out = self._rev
        if bounds is not None and self._valid(bounds, eta, bounds.stride):
            turns = self._lib.ad_count_reversals(
                bounds.n_t, self.n, bounds.eta_addr, row, int(bool(rising)), self._rev_addr,
                bounds.work_addr, bounds.work.size, bounds.stride)
        else:
            e = _f64(eta, (eta.shape[0], self.n), "eta") if eta.ndim == 2 else _f64(
                eta, (0, self.n), "eta")
            if e.shape[0] < 1:
                return 0, bool(rising)
            turns = self._lib.ad_count_reversals(e.shape[0], self.n, _addr(e), row,
                                                 int(bool(rising)), self._rev_addr, 0, 0, 1)
        if turns < 0:  # pragma: no cover - the arguments were checked above
            raise RuntimeError(f"ad_count_reversals failed ({turns})")
        return int(turns), bool(out[0])


    def configure(self, exponent: float, sigma_ref: float, endurance: float,
                  switch_factor: float, tie_factor: float, stride: int = STRIDE) -> None:
        """Set the law and the top-signal rule of :meth:`piece` (once per counter): the law
        (exponent m, σ_ref [Pa], endurance [Pa]), ``switch_factor`` (1 + the Simulator's
        TOP_SWITCH), ``tie_factor`` (1 - TOP_TIE) and the stride (>= 1)."""
        if int(stride) < 1:
            raise ValueError(f"stride {stride} < 1")
        prm = PieceParams(self.n, self.n_sig, int(stride), self._j, self._sc, self.s_max,
                          float(exponent), float(sigma_ref), float(endurance),
                          float(switch_factor), float(tie_factor), 0, 0)
        io = np.zeros(5, dtype=np.int64)
        self._piece = (prm, ctypes.addressof(prm), io)
        self._piece_io = _addr(io)
        self._piece_rows = -1  # the block length the work was last sized for

    def piece(self, eta: FloatArray, rising: BoolArray, total: FloatArray, top: int
              ) -> tuple[FloatArray, BoolArray, FloatArray, FloatArray, int, int]:
        """One piece of the Simulator's count in one compiled call (``ad_count_piece``):
        :meth:`count` of ``eta`` (n_t >= 2, n) from the directions ``rising`` (n_sig,) for
        every signal, the lifetime sums ``total`` (n_sig,) + the damage added, and the
        signal whose cycles are counted (``top``, -1 for none yet: kept unless another's
        sum exceeds its own by the switch factor, then the first within the tie factor of
        the largest; only where the largest sum is > 0) with its reversals over the piece
        (-1: no sum > 0, no cycles), whose direction replaces that signal's ``rising``
        out. :meth:`configure` first. -> (added (n_sig,), rising out (n_sig,), total +
        added (n_sig,), the piece's modal envelope (n,), top, reversals); the arrays are
        new (views of one buffer)."""
        p = self._piece
        if p is None:
            raise RuntimeError("piece(): configure() the counter first")
        prm, prm_addr, io = p
        n, n_sig = self.n, self.n_sig
        if not (eta.dtype is _DT_F64 and eta.flags.c_contiguous):
            eta = np.ascontiguousarray(eta, dtype=np.float64)
        shape = eta.shape
        if len(shape) != 2 or shape[1] != n or shape[0] < 2:
            raise ValueError(f"eta: shape {shape}, expected (n_t >= 2, {n})")
        n_t = shape[0]
        last = self._last  # the directions and sums the last call returned: known good
        if last is not None and last[0] is rising:
            rise_addr = last[1]
        else:
            rising = _contiguous(rising, np.bool_, (n_sig,), "rising")
            rise_addr = _addr(rising)
        if last is not None and last[2] is total:
            total_addr = last[3]
        else:
            total = _contiguous(total, np.float64, (n_sig,), "total")
            total_addr = _addr(total)
        if not -1 <= top < n_sig:
            raise IndexError(f"top {top} of {n_sig} signals")
        if n_t != self._piece_rows or self._piece_buf is not self._buf:
            # the work for blocks of n_t rows (a few sizes recur), in the counter's buffer
            # (which bounds() and count() may replace by a larger one)
            size = int(self._lib.ad_count_work_size(n_t, n, prm.stride))
            if self._buf is None or self._buf[0].size < size + n:
                buf = np.empty(max(size + n, 1))
                self._buf = (buf, _addr(buf))
            prm.work, prm.work_len = self._buf[1], self._buf[0].size
            self._piece_rows, self._piece_buf = n_t, self._buf
        self._gen += 1  # bounds made earlier in the work are overwritten
        self._memo = None
        nf = 8 * (2 * n_sig + n)
        out = np.empty(nf + n_sig, dtype=np.uint8)
        o = _addr(out)
        io[0] = n_t
        io[1] = top
        code = self._lib.ad_count_piece(prm_addr, self._piece_io, _addr(eta), rise_addr,
                                        total_addr, o)
        if code < 0:  # pragma: no cover - the arguments were checked above
            raise RuntimeError(f"ad_count_piece failed ({code})")
        f = out[:nf].view(np.float64)
        total_out, envelope = f[n_sig:2 * n_sig], f[2 * n_sig:]
        rise_out = out[nf:].view(np.bool_)
        self._last = (rise_out, o + nf, total_out, o + 8 * n_sig)
        self.last = None
        self.envelope = envelope
        _, _, top_out, turns, _ = io.tolist()
        return f[:n_sig], rise_out, total_out, envelope, top_out, turns


def native_bounds(eta: FloatArray, stride: int = STRIDE) -> NativeBounds | None:
    """:class:`NativeBounds` of ``eta`` (n_t >= 3, n) (None: no compiled library, or
    n_t < 3)."""
    lib = _count_lib()
    if lib is None or eta.ndim != 2 or eta.shape[0] < 3 or eta.shape[1] < 1:
        return None
    return _make_bounds(lib, eta, stride)[0]


def _count_native(eta: FloatArray, joint: FloatArray, rising: BoolArray,
                  law: tuple[float, float, float], stride: int, bounds: NativeBounds | None,
                  subset: NDArray[np.intp] | None) -> tuple[FloatArray, BoolArray]:
    """:func:`count_block` by ``ad_count_block`` (count.c) through a :class:`NativeCounter`
    of ``joint`` (without the float32 screen: not worth building for one block)."""
    if joint.ndim != 2 or joint.shape[1] != 2 * eta.shape[1]:
        raise ValueError(f"joint: shape {joint.shape}, expected (n_sig, {2 * eta.shape[1]})")
    counter = NativeCounter(joint, screen=False)
    return counter.count(eta, rising, *law, stride=stride, bounds=bounds, subset=subset)


def count_signal_reversals(eta: FloatArray, s: FloatArray, rising: bool,
                           native: bool | None = None) -> tuple[int, bool]:
    """:func:`count_reversals` of the signal σ = η @ s (eta (n_t, n), s (n,)): compiled where
    the library is present (σ summed as the compiled count sums it, so its direction agrees
    with :func:`count_block`'s bit for bit), else numpy's. (:meth:`NativeCounter.reversals`
    does the same for a signal of the counter's operator, faster with the block's bounds.)"""
    lib = None if native is False else _count_lib()
    if lib is None or eta.ndim != 2 or eta.shape[0] < 1 or eta.shape[1] < 1:
        return count_reversals(eta @ s, rising)
    n_t, n = eta.shape
    eta = _f64(eta, (n_t, n), "eta")
    s = _f64(s, (n,), "s")
    out = np.zeros(1, dtype=np.uint8)
    turns = int(lib.ad_count_reversals(n_t, n, _addr(eta), _addr(s), int(bool(rising)),
                                       _addr(out), 0, 0, 1))
    if turns < 0:  # pragma: no cover - the shapes were checked above
        raise RuntimeError(f"ad_count_reversals failed ({turns})")
    return turns, bool(out[0])
