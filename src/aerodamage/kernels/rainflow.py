"""Rainflow counting of stress histories (ASTM E1049-85, 5.4.4) and their damage sums.

Counting
--------
:func:`rainflow_cycles` is a literal implementation of the standard's three-point
procedure for one signal (the reference). :func:`rainflow_damage_sum` handles arrays of
signals in one go. Reversals are extracted with numpy over all signals at once (a plateau
counts once, at its first sample). All signals' reversals go into one flat array, with a NaN
sentinel after each signal.
Full cycles are then removed in vectorised sweeps with the equivalent four-point criterion:
an inner pair (b, c) of consecutive reversals a, b, c, d of one signal is a closed cycle if
|b-c| <= |a-b| and |b-c| <= |c-d|. Removing a closed cycle never destroys another
qualifying pair, so all disjoint qualifying pairs can go in the same sweep. Ties (runs of
overlapping qualifying pairs) are taken alternately. The array shrinks each sweep. What is
left (the residue, with unimodal ranges) is counted as half cycles. On a unimodal residue
this is exactly what the three-point ASTM procedure does, so the two give the same cycles.
The tests (tests/test_rainflow.py) check this against :func:`rainflow_cycles` on random
histories, including heavily tied integer ones.

Driving stress of a cycle
-------------------------
``driving="peak"`` (default): sigma_bar_c = max(sigma_max,c - threshold, 0), the peak
tensile stress of the cycle. The energy release rate of an opening matrix crack is set by
the largest opening stress in the cycle: Eq. (23) is read with G at the cycle's maximum load
(G_max), which is how Lo, Allen & Harris' law is usually summarised. The original was not
available to check. Compression closes the cracks, so cycles that stay in compression add
nothing. ``driving="range"``: sigma_bar_c = max(max(sigma_max,0) - max(sigma_min,0) -
threshold, 0), the tensile part of the range. This is the choice for a Delta G-type law.
With peak driving every counted cycle adds sigma_max^m whatever its range, so a tiny
vibration on top of a large static tension counts as a full tension cycle. ``min_range``
filters such cycles: those with range <= min_range add nothing. Consecutive reversals
always differ, so the default 0 drops nothing. A constant stress has no cycles at all and
does not grow damage. ``endurance`` is a cut-off (the fatigue threshold of
``kernels/damage.py``): a cycle whose peak (or tensile range, for "range") is below it adds
exactly nothing, one at or above it its full sigma_bar^m.

Streaming counts of many signals
---------------------------------
:func:`stream_count_dense` counts one block of a long history: each block carries every
signal's last reversal from the previous one, and the increments add up to the count (full
cycles + half the residue) of the whole history, however it is cut. With peak driving a
closed cycle and its two residue halves weigh the same, so the count of the history up to its
last reversal changes only by what the new samples add. It is the reference of the
time-domain Simulator's count (``kernels/modal_count.py``, which needs only the peaks).

``periodic=True`` treats the history as one period of a repeating load (the case for a
block that a cycle jump repeats). Each signal is rotated to start and end at its highest
peak, so all cycles close (no residue half cycles).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..checks import check_array, check_choice, check_number, fail

__all__ = [
    "Driving",
    "last_reversals",
    "peak_damage",
    "power",
    "rainflow_cycles",
    "rainflow_damage_sum",
    "stream_count_dense",
]

#: driving stress of a cycle: its peak tensile stress, or the tensile part of its range
Driving = Literal["peak", "range"]


def _as_history(sigma: ArrayLike) -> NDArray[np.float64]:
    x = check_array("sigma", sigma)
    if x.ndim == 0:
        fail("sigma", "an array with the time axis first, shape (n_t, ...)", float(x))
    return x


# Internal layout: all signals' reversals in ONE flat float array ``v``, signal after signal,
# with a NaN sentinel after each signal, plus ``sg`` (signal id of every entry, sentinels
# included). Ranges next to a sentinel are NaN and every comparison with NaN is False, so no
# vectorised test ever pairs points of two different signals. Compaction uses
# flatnonzero + take (faster than boolean indexing on these dense masks).


def _compact(
    keep: NDArray[np.bool_], v: NDArray[np.float64], sg: NDArray[np.intp]
) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    kept = np.flatnonzero(keep)
    return v.take(kept), sg.take(kept)


def _flat_reversals(x2: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    """Reversals (peaks/valleys) of every column of ``x2`` (n_t >= 2, S), in the flat
    sentinel layout. First and last samples are kept; a plateau counts once (its first
    sample); monotone stretches and constant signals collapse."""
    n_t, n_sig = x2.shape
    d = np.diff(x2, axis=0)  # (n_t - 1, S)
    up = d > 0.0
    mask = np.empty((n_sig, n_t + 1), dtype=bool)  # signal-major + sentinel column
    mask[:, 0] = True
    mask[:, n_t - 1 :] = True
    inner = up[:-1] != up[1:]
    zero = d == 0.0
    has_zero = bool(zero.any())
    if has_zero:  # keep both ends of every plateau; cleaned up on the flat arrays below
        inner |= zero[:-1]
        inner |= zero[1:]
    mask[:, 1 : n_t - 1] = inner.T
    idx = np.flatnonzero(mask)
    sg = idx // (n_t + 1)
    if 8 * idx.size > mask.size:  # dense (noisy) histories: sequential gather from a copy
        ext = np.empty((n_sig, n_t + 1))
        ext[:, :n_t] = x2.T
        ext[:, n_t] = np.nan
        v = ext.ravel().take(idx)
    else:
        t = idx - sg * (n_t + 1)
        sentinel = t == n_t
        v = x2.ravel().take(np.minimum(t, n_t - 1) * n_sig + sg)
        v[sentinel] = np.nan
    if has_zero:
        v, sg = _drop_non_reversals(v, sg)
    return v, sg


def _drop_non_reversals(
    v: NDArray[np.float64], sg: NDArray[np.intp]
) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    """Remove repeated values (keeping the first) and interior points of monotone runs."""
    keep = np.ones(v.size, dtype=bool)
    np.not_equal(v[1:], v[:-1], out=keep[1:])  # NaN != NaN: sentinels are kept
    v, sg = _compact(keep, v, sg)
    if v.size < 3:
        return v, sg
    d = np.diff(v)
    keep = np.ones(v.size, dtype=bool)
    keep[1:-1] = ~(d[:-1] * d[1:] > 0.0)  # NaN (signal ends) compares False: kept
    return _compact(keep, v, sg)


def _strip(
    v: NDArray[np.float64], sg: NDArray[np.intp]
) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    return _compact(~np.isnan(v), v, sg)


def _add_sentinels(
    vals: NDArray[np.float64], seg: NDArray[np.intp], n_sig: int
) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    counts = np.bincount(seg, minlength=n_sig)
    v = np.full(vals.size + n_sig, np.nan)
    v[np.arange(vals.size) + seg] = vals  # seg is sorted: signal j shifts by j places
    return v, np.repeat(np.arange(n_sig), counts + 1)


def _rotate_to_max(
    v: NDArray[np.float64], sg: NDArray[np.intp], n_sig: int
) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    """Treat each signal as one period: rotate it to start at its (first) highest point,
    close it by appending that point again, then clean up the junction."""
    vals, seg = _strip(v, sg)
    counts = np.bincount(seg, minlength=n_sig)
    if (counts == 0).any():  # cannot happen for n_t >= 2 (first sample always kept)
        raise AssertionError("empty signal in rainflow layout")
    starts = np.cumsum(counts) - counts
    segmax = np.maximum.reduceat(vals, starts)
    pos = np.where(vals == segmax[seg], np.arange(vals.size), vals.size)
    offset = np.minimum.reduceat(pos, starts) - starts
    new_counts = counts + 1
    new_starts = np.cumsum(new_counts) - new_counts
    j = np.arange(int(new_counts.sum())) - np.repeat(new_starts, new_counts)
    src = np.repeat(starts, new_counts) + (np.repeat(offset, new_counts) + j) % np.repeat(
        counts, new_counts
    )
    v2, sg2 = _add_sentinels(vals[src], np.repeat(np.arange(n_sig), new_counts), n_sig)
    return _drop_non_reversals(v2, sg2)


def power(x: NDArray[np.float64], m: float) -> NDArray[np.float64]:
    """x**m for x >= 0; exponentiation by squaring for integer m (faster than np.power)."""
    if m == int(m) and 1 <= m <= 64:
        e = int(m)
        base = x
        while not e & 1:  # powers of two below the lowest set bit of m
            base = base * base
            e >>= 1
        result = base.copy()
        e >>= 1
        while e:
            base = base * base
            if e & 1:
                result = result * base
            e >>= 1
        return result
    return np.power(x, m)


def peak_damage(peak: NDArray[np.float64], exponent: float, threshold: float = 0.0,
                endurance: float = 0.0) -> NDArray[np.float64]:
    """sigma_bar^m of cycles with the peaks ``peak`` [Pa], peak driving: max(peak -
    threshold, 0)^m, exactly 0 for a peak below ``endurance`` (the cut-off)."""
    if endurance <= threshold:  # below the cut-off the clip gives 0 anyway
        sb = np.maximum(peak - threshold, 0.0)
    else:  # peak >= endurance > threshold: peak - threshold > 0
        sb = np.where(peak >= endurance, peak - threshold, 0.0)
    return power(sb, exponent)


def _cycle_damage(
    a: NDArray[np.float64],
    b: NDArray[np.float64],
    weight: float,
    exponent: float,
    driving: Driving,
    threshold: float,
    min_range: float,
    endurance: float = 0.0,
) -> NDArray[np.float64]:
    """w * sigma_bar^m of the cycles (a_j, b_j) (points of a cycle, either order); cycles
    whose peak (driving "peak") or tensile range (driving "range") is below ``endurance``
    add exactly 0."""
    hi = np.maximum(a, b)
    if driving == "peak":
        dmg = peak_damage(hi, exponent, threshold, endurance)
    else:
        tensile = np.maximum(hi, 0.0) - np.maximum(np.minimum(a, b), 0.0)
        sb = tensile - threshold
        np.maximum(sb, 0.0, out=sb)
        if endurance > 0.0:
            sb[tensile < endurance] = 0.0
        dmg = power(sb, exponent)
    if weight != 1.0:
        dmg *= weight
    # consecutive reversals always differ, so ranges are > 0 and min_range = 0 drops nothing
    if min_range > 0.0:
        dmg[np.abs(a - b) <= min_range] = 0.0
    return dmg


def _check_options(exponent: float, threshold: float, driving: str, min_range: float,
                   endurance: float = 0.0) -> None:
    check_number("exponent", exponent, 0.0, lo_open=True)
    check_number("threshold", threshold, 0.0, unit="Pa")
    check_number("endurance", endurance, 0.0, unit="Pa")
    check_number("min_range", min_range, 0.0)
    check_choice("driving", driving, ("peak", "range"))


def _remove_closed_cycles(
    v: NDArray[np.float64],
    sg: NDArray[np.intp],
    n_sig: int,
    out: NDArray[np.float64],
    exponent: float,
    driving: Driving,
    threshold: float,
    min_range: float,
    endurance: float = 0.0,
) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    """Remove all closed (full) rainflow cycles with vectorised four-point sweeps, adding
    their damage to ``out`` (per signal). Returns the residue (same layout)."""
    while v.size >= 4:
        r = np.diff(v)
        np.abs(r, out=r)
        rm = r[1:-1]
        # candidate k <-> inner pair (k+1, k+2) with neighbours k and k+3 (same signal)
        cand = rm <= r[:-2]
        cand &= rm <= r[2:]
        if not cand.any():
            break
        if (cand[1:] & cand[:-1]).any():
            # ties: runs of overlapping candidates; take every other one (disjoint pairs)
            run_start = cand.copy()
            run_start[1:] &= ~cand[:-1]
            k = np.arange(cand.size)
            first = np.where(run_start, k, 0)
            np.maximum.accumulate(first, out=first)
            cand &= (k - first) % 2 == 0
        i = np.flatnonzero(cand)
        i += 1
        dmg = _cycle_damage(v[i], v[i + 1], 1.0, exponent, driving, threshold, min_range,
                            endurance)
        out += np.bincount(sg[i], weights=dmg, minlength=n_sig)
        keep = np.ones(v.size, dtype=bool)
        keep[i] = False
        keep[i + 1] = False
        v, sg = _compact(keep, v, sg)
    return v, sg


def _residue_damage(
    v: NDArray[np.float64],
    sg: NDArray[np.intp],
    n_sig: int,
    out: NDArray[np.float64],
    exponent: float,
    driving: Driving,
    threshold: float,
    min_range: float,
    endurance: float = 0.0,
) -> None:
    """Every remaining range (no NaN) is a half cycle."""
    if v.size < 2:
        return
    pair = np.flatnonzero(~np.isnan(np.diff(v)))
    dmg = _cycle_damage(v[pair], v[pair + 1], 0.5, exponent, driving, threshold, min_range,
                        endurance)
    out += np.bincount(sg[pair], weights=dmg, minlength=n_sig)


def rainflow_damage_sum(
    sigma: ArrayLike,
    exponent: float,
    *,
    threshold: float = 0.0,
    driving: Driving = "peak",
    periodic: bool = False,
    min_range: float = 0.0,
    endurance: float = 0.0,
) -> NDArray[np.float64]:
    """Rainflow damage sum ``sum_c w_c sigma_bar_c^exponent`` of every signal.

    Parameters
    ----------
    sigma : array (n_t, ...)
        Stress histories with time first and any trailing shape, e.g. (n_t, n_elem, n_gp, n_ply).
    exponent : float > 0
        m = 2n + 1 (``DamageLaw.exponent``).
    threshold : float >= 0
        Subtracted from each cycle's driving stress, which is then clipped at 0
        (``DamageLaw.sigma_ref``).
    driving : "peak" | "range"
        Driving stress of a cycle: peak tensile stress max(sigma_max - threshold, 0)
        (default), or the tensile part of the range (see the module docstring).
    periodic : bool
        Count the history as one period of a repeating load (all cycles closed).
    min_range : float >= 0
        Cycles with range <= min_range add nothing.
    endurance : float >= 0
        Endurance limit [Pa] (``DamageLaw.endurance``): a cycle whose peak (driving "peak")
        or tensile range (driving "range") is below it adds exactly nothing; at or above it,
        the cycle adds its full w sigma_bar^m (a cut-off, not a shift like ``threshold``).

    Returns
    -------
    array with the trailing shape of ``sigma`` (0-d for a 1-D history). Full ASTM E1049-85
    cycles have weight w = 1 and residue half cycles w = 0.5. Histories with n_t < 2 give 0.
    """
    x = _as_history(sigma)
    _check_options(exponent, threshold, driving, min_range, endurance)
    trail = x.shape[1:]
    n_sig = int(np.prod(trail, dtype=np.int64))
    out = np.zeros(n_sig, dtype=np.float64)
    if x.shape[0] < 2 or n_sig == 0:
        return out.reshape(trail)
    opts = (float(exponent), driving, float(threshold), float(min_range), float(endurance))
    v, sg = _flat_reversals(x.reshape(x.shape[0], n_sig))
    v, sg = _remove_closed_cycles(v, sg, n_sig, out, *opts)
    if periodic:
        # The closed cycles of the open history are also closed cycles of the repeating
        # one (an inner pair keeps its neighbours), so only the residue is rotated.
        v, sg = _rotate_to_max(v, sg, n_sig)
        v, sg = _remove_closed_cycles(v, sg, n_sig, out, *opts)
    _residue_damage(v, sg, n_sig, out, *opts)
    return out.reshape(trail)


def rainflow_cycles(
    signal_1d: ArrayLike, *, periodic: bool = False
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """ASTM E1049-85 rainflow counting (5.4.4, three-point method) of one history.

    Returns ``(ranges, means, counts)``, each of shape (n_cycles,), in the order the
    standard counts them. counts is 1.0 for a full cycle and 0.5 for a half cycle; the
    residue half cycles come last. ``periodic=True``: as in :func:`rainflow_damage_sum`
    (reversals rotated to start and end at the highest peak). The peak of a cycle is
    ``means + ranges / 2``. A constant history has no cycles.
    """
    x = check_array("signal_1d", signal_1d, ndim=1)
    empty = np.zeros(0, dtype=np.float64)
    if x.size < 2:
        return empty, empty.copy(), empty.copy()
    v, sg = _flat_reversals(x[:, None])
    if periodic:
        v, sg = _rotate_to_max(v, sg, 1)
    stack: list[float] = []
    lo_hi: list[tuple[float, float, float]] = []
    for p in v[~np.isnan(v)].tolist():
        stack.append(p)
        while len(stack) >= 3:
            rx = abs(stack[-1] - stack[-2])
            ry = abs(stack[-2] - stack[-3])
            if rx < ry:
                break
            if len(stack) == 3:  # range Y contains the starting point: half cycle
                lo_hi.append((stack[0], stack[1], 0.5))
                stack.pop(0)
            else:  # full cycle Y; discard its peak and valley
                lo_hi.append((stack[-3], stack[-2], 1.0))
                last = stack.pop()
                del stack[-2:]
                stack.append(last)
    lo_hi.extend((a, b, 0.5) for a, b in zip(stack[:-1], stack[1:], strict=True))
    if not lo_hi:
        return empty, empty.copy(), empty.copy()
    arr = np.asarray(lo_hi, dtype=np.float64)
    return np.abs(arr[:, 0] - arr[:, 1]), 0.5 * (arr[:, 0] + arr[:, 1]), arr[:, 2].copy()


# --------------------------------------------------------------------------------------
# Streaming (block by block) counts of many signals
# --------------------------------------------------------------------------------------


def stream_count_dense(
    seq: NDArray[np.float64], exponent: float, threshold: float = 0.0, endurance: float = 0.0
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """One block of a streaming rainflow count of S signals (peak driving).

    ``seq`` (m, S), m >= 3: row 0 the last reversal of every signal before row 1, row 1 the
    last sample of the previous block (or the first sample), then the block [Pa].
    ``exponent`` m = 2n + 1, ``threshold`` σ_ref [Pa], ``endurance`` the cut-off [Pa]
    (``DamageLaw``; see :func:`rainflow_damage_sum`).

    What the block adds to the rainflow damage sum (S,) and to the cycles (S,) of the
    history so far -- the count (full cycles + half the residue) of the history up to the
    block's end less that of the history up to row 1, so that the increments add up to the
    count of the whole history --, and the last reversal before the last row (S,), to carry
    to the next block.
    """
    added = (rainflow_damage_sum(seq, exponent, threshold=threshold, endurance=endurance)
             - rainflow_damage_sum(seq[:2], exponent, threshold=threshold, endurance=endurance))
    last, ranges = last_reversals(seq)
    cycles = 0.5 * (ranges - (seq[0] != seq[1]))
    return np.maximum(added, 0.0), np.maximum(cycles, 0.0), last


def last_reversals(seq: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(S,) the last reversal of every column of ``seq`` (m, S) before its last row (where
    the differences change sign last; the first row where they never do) and (S,) the
    number of ranges between its reversals (a plateau counts once, as in
    :func:`rainflow_damage_sum`: rainflow cycles = ranges / 2)."""
    n_sig = seq.shape[1]
    cols = np.arange(n_sig)
    up = seq[1:] > seq[:-1]
    turn = up[:-1] != up[1:]  # (m - 2, S): the differences change sign at row i + 1
    last = (turn * np.arange(1, seq.shape[0] - 1, dtype=np.uint16)[:, None]).max(axis=0)
    ranges = turn.sum(axis=0, dtype=np.float64) + 1.0
    flat = np.flatnonzero((seq[1:] == seq[:-1]).any(axis=0))  # plateaus: these exactly
    if flat.size:
        last = last.astype(np.intp)
        last[flat], ranges[flat] = _reversals_exact(seq[:, flat])
    return seq[last, cols], ranges


def _reversals_exact(seq: NDArray[np.float64]) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
    """:func:`last_reversals` (row index of the last reversal) for columns with plateaus:
    zero differences carry the sign before them; a column that never moves has no range."""
    d = np.sign(np.diff(seq, axis=0))
    rows = np.arange(d.shape[0])[:, None]
    d = np.take_along_axis(d, np.maximum.accumulate(np.where(d != 0.0, rows, 0), axis=0),
                           axis=0)
    turn = d[:-1] * d[1:] < 0.0
    last = (turn * np.arange(1, d.shape[0], dtype=np.intp)[:, None]).max(axis=0)
    moved = (d != 0.0).any(axis=0)
    return last, np.where(moved, turn.sum(axis=0) + 1.0, 0.0)
