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
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray

from .rainflow import peak_damage

__all__ = ["MARGIN", "STRIDE", "BlockBounds", "block_bounds", "count_block", "count_reversals",
           "damage_threshold", "joint_operator"]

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
                bounds: BlockBounds | None = None, subset: NDArray[np.intp] | None = None
                ) -> tuple[FloatArray, BoolArray]:
    """One block of the streaming count of the signals σ = η @ Sᵀ (module docstring).

    eta : (n_t, n) modal amplitudes, row 0 the last sample of the previous block (or the
        first sample); joint : (n_sig, 2n) the stress operator S [Pa per unit η] and its
        absolute values side by side, [S | |S|] (:func:`joint_operator`); rising : (n_sig,)
        whether each signal rose into row 0 (its last non-zero difference before it was
        > 0); exponent m, sigma_ref σ_ref [Pa], endurance [Pa]: the law (``DamageLaw``);
        stride >= 1: coarse sample spacing (cost only); bounds: :func:`block_bounds` of
        eta with this stride, if already computed; subset: the signals to count (None:
        all); the others add 0 and keep ``rising``.

    Returns (n_sig,) the damage sum the block adds (Σ f, as ``rainflow.stream_count_dense``)
    and whether each signal rises into the last row (carry it to the next block).
    """
    n_t, n = eta.shape
    n_sig = joint.shape[0]
    added = np.zeros(n_sig)
    if n_t < 2 or n_sig == 0:
        return added, rising.copy()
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
