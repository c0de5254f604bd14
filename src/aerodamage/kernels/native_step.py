"""The held-q step of :class:`~aerodamage.analysis.simulator.Simulator` in compiled code
(``_native/step.c``): one chunk of sub-steps per call -- the chunk input
z = [x_0; u; c_0; s_0], the product with the compact chunk operator, the new state and,
after the last chunk of a segment, the transverse ply stresses σ2 at its end, their max and
the SIGMA_LIMIT decision -- instead of the numpy calls of ``Simulator._propagate`` (the
reference twin, which runs where the library is absent; :func:`held_chunk_reference` is the
same arithmetic as one function, for the tests). For a changing q∞ the chunk applies the
interpolated one-sub-step map Ẽ = Σ_p w_p K_p of a knot stack sub-step by sub-step
(``Simulator._native_any_chunk``; its twin ``Simulator._interpolated_chunk``).

Equations: the chunk operator is ``dynamics.held_harmonic_operator``'s (exact zero-order
hold with the built-in harmonic gust, paper Eq. 3), cut to the η rows of the k sub-steps and
the velocity rows of the last (``Simulator._chunk_operator``, shape (k n + n, 2n + 3)); σ2 is
the stress operator of the current damage (``Simulator._ops``, (n_sig, n)) times η_k.

Round-off: each entry of the products is the same dot product as numpy's GEMV with its
terms summed in another order (and fused multiply-adds on x86-64-v3): the results differ
from the twin's by a few units of round-off of |Op| |z| (|S| |η|) per entry
(tests/test_native_step.py: 1e-13 relative to those), and the max of σ2 is exactly the
max of the σ2 computed.

Memory rules (the Simulator's states share arrays and never modify them): the kernel writes
only into the scratch arrays of :class:`StepScratch` and :class:`HeldChunkPlan`, which no
state holds; the caller copies what it keeps (:meth:`HeldChunkPlan.run`). Every size the C
code uses comes from a plan built here, after the shapes, dtypes and contiguity are
checked, so no input the wrapper accepts makes it read or write out of bounds.
"""

from __future__ import annotations

import ctypes
import math
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from . import dynamics
from ._native import address as _address
from ._native import bind

__all__ = ["HeldChunkPlan", "StepScratch", "StressGroups", "available", "held_chunk_reference",
           "stress", "stress_groups", "transposed"]

FloatArray = NDArray[np.float64]

_P_LEN = 18  # the plan block of step.c (enum P_*)
#: the plan block's P_SEL, res's u, amp, phase (step.c)
P_SEL, R_U, R_AMP, R_PHASE = 12, 8, 9, 10


#: the C function (its one argument the address of a plan block), or None without the library
_HELD_CHUNK: Callable[..., int] | None = bind("ad_held_chunk", ctypes.c_int64, ctypes.c_void_p)


#: ad_stress(st, n_sig, n, eta, out): S η by the step's own column sweep
_STRESS: Callable[..., None] | None = bind("ad_stress", None, ctypes.c_void_p, ctypes.c_int64,
                                           ctypes.c_int64, ctypes.c_void_p, ctypes.c_void_p)


def available() -> bool:
    """Whether the compiled held-q step is loaded (``_native.library()`` is not None)."""
    return _HELD_CHUNK is not None


def transposed(a: FloatArray) -> FloatArray:
    """A C-contiguous float64 copy of a.T (the column-major layout the kernel reads)."""
    return np.ascontiguousarray(np.asarray(a, dtype=np.float64).T)


def _is_transpose(at: FloatArray, a: FloatArray) -> bool:
    """at is a C-contiguous float64 array of a.T's shape (the values are the caller's
    promise: checked by shape only, which is what memory safety needs)."""
    return (isinstance(at, np.ndarray) and at.dtype == np.float64
            and at.flags.c_contiguous and at.shape == a.shape[::-1])


class StressGroups:
    """The rows of a stress matrix S (n_sig, n) in groups, for the end-of-step max of
    σ = S η that evaluates only the groups that can hold it (``step.c``'s max_grouped: each
    group's box lo <= S_ij <= hi per column bounds its σ_i; the result is the max of the
    full σ exactly).

    ``s_t`` (n, n_sig): S transposed with its rows in group order; ``start`` (ng + 1,)
    int64: group g is rows start[g] .. start[g+1] - 1 of that order; ``box`` (3, n, ng):
    each group's smallest and largest entry of each column and the larger of their
    magnitudes (box[:, j, g]; column-major over the groups, as the kernel sweeps them);
    ``work`` (2 ng + n_sig,): the kernel's bounds and evaluated σ (scratch)."""

    __slots__ = ("s_t", "start", "box", "work", "n_groups")

    def __init__(self, s_t: FloatArray, start: NDArray[np.int64], box: FloatArray) -> None:
        n, n_sig = s_t.shape
        ng = start.shape[0] - 1
        if not (s_t.dtype == np.float64 and s_t.flags.c_contiguous and start.dtype == np.int64
                and start.ndim == 1 and ng >= 1 and start[0] == 0 and start[-1] == n_sig
                and bool(np.all(np.diff(start) >= 1)) and box.dtype == np.float64
                and box.shape == (3, n, ng) and box.flags.c_contiguous):
            raise ValueError("StressGroups: s_t (n, n_sig) float64 C-contiguous, start an "
                             "increasing int64 (ng + 1,) from 0 to n_sig, box (3, n, ng) "
                             f"float64; got {s_t.shape}, {start.shape}, {box.shape}")
        self.s_t, self.start, self.box, self.n_groups = s_t, start, box, ng
        self.work = np.zeros(2 * ng + n_sig)


def stress_groups(sig2: FloatArray, rows_per_group: int = 16) -> StressGroups:
    """Groups of ~rows_per_group similar rows of a stress matrix sig2 (n_sig, n): split in
    halves at the median of the column of largest variance, 2^depth groups (depth =
    ceil(log2(n_sig / rows_per_group))), with the columns scaled by 1/||S[:, j]|| for the
    choice (so that no mode's scale decides alone; the boxes are in S's own units). Any
    grouping gives the exact max; a grouping of similar rows gives tight boxes: at the
    default case 128 groups, of which ~5 are evaluated per step (~65 of 1760 rows)."""
    s = np.asarray(sig2, dtype=np.float64)
    n_sig, n = s.shape
    depth = max(0, math.ceil(math.log2(max(n_sig / rows_per_group, 1.0))))
    norms = np.linalg.norm(s, axis=0)
    scaled = s / np.where(norms > 0.0, norms, 1.0)
    groups = [np.arange(n_sig)]
    for _ in range(depth):  # (per stress matrix, not per step)
        split = []
        for g in groups:
            if g.size < 2:
                split.append(g)
                continue
            sub = scaled[g]
            col = int(np.argmax(sub.var(axis=0)))
            order = g[np.argsort(sub[:, col], kind="stable")]
            half = order.size // 2
            split += [order[:half], order[half:]]
        groups = split
    perm = np.concatenate(groups)
    start = np.zeros(len(groups) + 1, dtype=np.int64)
    start[1:] = np.cumsum([g.size for g in groups])
    lo = np.array([s[g].min(axis=0) for g in groups]).T  # (n, ng)
    hi = np.array([s[g].max(axis=0) for g in groups]).T
    box = np.stack([lo, hi, np.maximum(np.abs(lo), np.abs(hi))])
    return StressGroups(np.ascontiguousarray(s[perm].T), start, np.ascontiguousarray(box))


def stress(s_t: FloatArray, eta: FloatArray) -> FloatArray:
    """σ = S η (n_sig,) by the compiled step's own column sweep (``ad_stress``), from S
    transposed s_t (n, n_sig) C-contiguous float64 and η (n,): each σ_i bit for bit the one
    the compiled step computes, so that its max is the step's max σ2."""
    if _STRESS is None:
        raise RuntimeError("the compiled kernels are not loaded")
    if not (isinstance(s_t, np.ndarray) and s_t.ndim == 2 and s_t.dtype == np.float64
            and s_t.flags.c_contiguous):
        raise ValueError("s_t: a C-contiguous float64 (n, n_sig) matrix, got "
                         f"{getattr(s_t, 'dtype', type(s_t).__name__)} "
                         f"{getattr(s_t, 'shape', '')}")
    e = np.ascontiguousarray(eta, dtype=np.float64)
    if e.shape != (s_t.shape[0],):
        raise ValueError(f"eta: shape ({s_t.shape[0]},), got {e.shape}")
    out = np.empty(s_t.shape[1])
    _STRESS(_address(s_t), s_t.shape[1], s_t.shape[0], _address(e), _address(out))
    return out


class StepScratch:
    """The work arrays of one Simulator's compiled steps (sizes fixed for its life).

    x (2n,): the state read and written by each call; ``x_of``: the state array whose values
    x holds (None: unknown, x must be loaded; :meth:`HeldChunkPlan.run`); z (2m + m², m =
    2n + 3: the chunk input, and for an interpolated chunk the next input and Ẽ); y
    (CHUNK n + n,): the chunk's response; sigma: two (n_sig,) buffers for σ2 at the end,
    the one :meth:`HeldChunkPlan.run`'s ``sel`` picks written (a caller that keeps one
    passes the other; with row groups only where the SIGMA_LIMIT bound cannot decide)."""

    __slots__ = ("n", "n_sig", "rows_max", "x", "z", "y", "sigma", "x_of")

    def __init__(self, n: int, n_sig: int, chunk: int) -> None:
        if n < 1 or n_sig < 1 or chunk < 1:
            raise ValueError(f"StepScratch: n = {n}, n_sig = {n_sig}, chunk = {chunk} "
                             "must be >= 1")
        self.n, self.n_sig, self.rows_max = n, n_sig, chunk * n + n
        self.x = np.zeros(2 * n)
        m = 2 * n + 3
        self.z = np.zeros(2 * m + m * m)  # z_j, z_(j+1), Ẽ of an interpolated chunk (nc = 4)
        self.y = np.zeros(self.rows_max)
        self.sigma = (np.zeros(n_sig), np.zeros(n_sig))
        self.x_of: object | None = None

    def __reduce__(self) -> tuple[Any, ...]:
        # copies (deepcopy, pickle of a Simulator) get their own arrays, with the same
        # identities among the copied objects (the σ buffer of a copied _sigma_end memo)
        return (_rebuild_scratch, (self.n, self.n_sig, self.rows_max // self.n - 1, self.x,
                                   self.z, self.y, self.sigma, self.x_of))


def _rebuild_scratch(n: int, n_sig: int, chunk: int, x: Any, z: Any, y: Any, sigma: Any,
                     x_of: object | None) -> StepScratch:
    """A StepScratch from its copied arrays (any that do not fit are made new: a copy of a
    plan never addresses memory of another size)."""
    sc = StepScratch(n, n_sig, chunk)

    def fits(a: Any, like: FloatArray) -> bool:
        return (isinstance(a, np.ndarray) and a.dtype == np.float64 and a.shape == like.shape
                and a.flags.c_contiguous and a.flags.writeable)

    if fits(x, sc.x):
        sc.x, sc.x_of = x, x_of
    if fits(z, sc.z):
        sc.z = z
    if fits(y, sc.y):
        sc.y = y
    if isinstance(sigma, tuple) and len(sigma) == 2 and all(fits(a, sc.sigma[0])
                                                             for a in sigma):
        sc.sigma = sigma
    return sc


class HeldChunkPlan:
    """The compiled chunk for one compact chunk operator op (R, 2n + 3) -- or a knot stack
    op (4, 2n + 3, 2n + 3) of the one-sub-step map, for chunks of ``k`` sub-steps
    (``Simulator._knot_interval``; the Hermite weights go to ``res[4:8]`` before each call;
    its last three rows, of u and the harmonic pair, zero in the first 2n columns)
    -- and one stress matrix sig2 (n_sig, n) with bound2 = max_i ||S_i||² (their transposed
    copies, the plan block of ``step.c`` and views of the scratch; built once per cached
    operator).

    ``plan`` (a ctypes int64 array) and ``res`` (ctypes doubles): the blocks of ``step.c``;
    ``block`` (int): the plan's address, ``fn`` the C function: with ``res[R_U]``,
    ``res[R_AMP]``, ``res[R_PHASE]`` and ``plan[P_SEL]`` set, ``fn(block)`` runs one chunk
    (the hot path does that directly; :meth:`run` is the checked, copying form).
    ``y_block`` (k, n) and ``y`` (R,): views of the scratch response, ``res[0]``: max σ2
    after a call with sel >= 0, ``res[11]`` the number of σ_i computed for it. With
    ``groups`` (:func:`stress_groups` of sig2) that max is found without most of the σ_i,
    and the σ buffer is not written (``grouped``: the caller gets the σ_i from
    :func:`stress` where it needs them)."""

    __slots__ = ("scratch", "op_t", "s_t", "res", "plan", "block", "fn", "rows", "k",
                 "nc", "y", "y_block", "groups", "grouped")

    def __init__(self, scratch: StepScratch, op: FloatArray, sig2: FloatArray,
                 bound2: float, sigma_limit: float, s_t: FloatArray | None = None,
                 k: int | None = None, groups: StressGroups | None = None) -> None:
        if _HELD_CHUNK is None:
            raise RuntimeError("the compiled kernels are not loaded")
        n, n_sig = scratch.n, scratch.n_sig
        n2, m = 2 * n, 2 * n + 3
        op = np.asarray(op)
        sig2 = np.asarray(sig2)
        k_max = scratch.rows_max // n - 1
        if op.dtype == np.float64 and op.shape == (4, m, m):  # a knot stack
            if not (type(k) is int and 1 <= k <= k_max):
                raise ValueError(f"k: the sub-steps of a chunk of the knot stack, an integer "
                                 f"in [1, {k_max}], got {k!r}")
            if np.any(op[:, n2:, :n2] != 0.0):  # the kernel takes these rows as 3 x 3
                raise ValueError("op: a knot stack of the augmented map [x; u; c; s], whose "
                                 f"last three rows are zero in the first {n2} columns")
            self.nc, rows = 4, k * n + n
            self.op_t = np.ascontiguousarray(op.transpose(0, 2, 1))  # block p: K_p.T
        elif op.dtype == np.float64 and op.ndim == 2 and op.shape[1] == m and k is None:
            self.nc, rows = 1, op.shape[0]
            if rows % n or not n2 <= rows <= scratch.rows_max:
                raise ValueError(f"op: k n + n rows (n = {n}, 1 <= k <= {k_max}), got {rows}")
            self.op_t = np.ascontiguousarray(op.T)  # (m, R): column j of op contiguous
        else:
            raise ValueError(f"op: a float64 (R, {m}) matrix (and no k), or a (4, {m}, {m}) "
                             f"knot stack with k, got {op.dtype} {op.shape}, k = {k!r}")
        if sig2.dtype != np.float64 or sig2.shape != (n_sig, n):
            raise ValueError(f"sig2: a float64 ({n_sig}, {n}) matrix, got {sig2.dtype} "
                             f"{sig2.shape}")
        self.scratch = scratch
        self.rows, self.k = rows, rows // n - 1
        # (n, n_sig); a caller's copy (shared by the plans of one stress matrix) if it is one
        self.s_t = transposed(sig2) if s_t is None or not _is_transpose(s_t, sig2) else s_t
        if groups is not None and (not isinstance(groups, StressGroups)
                                   or groups.s_t.shape != (n, n_sig)):
            raise ValueError(f"groups: the StressGroups of a ({n_sig}, {n}) stress matrix")
        self.groups, self.grouped = groups, groups is not None
        g_addr = (0, 0, 0, 0, 0) if groups is None else (
            groups.n_groups, _address(groups.start), _address(groups.box),
            _address(groups.s_t), _address(groups.work))
        self.res = (ctypes.c_double * 12)(0.0, float(bound2), 0.25 * sigma_limit**2,
                                          float(sigma_limit))
        self.plan = (ctypes.c_int64 * _P_LEN)(
            rows, n2, _address(self.op_t), _address(scratch.x), _address(scratch.z),
            _address(scratch.y), n_sig, _address(self.s_t), _address(scratch.sigma[0]),
            _address(scratch.sigma[1]), ctypes.addressof(self.res), self.nc, -1, *g_addr)
        self.block = ctypes.addressof(self.plan)
        self.fn: Callable[..., int] = _HELD_CHUNK
        self.y = scratch.y[:rows]
        self.y_block = scratch.y[: rows - n].reshape(self.k, n)

    def __reduce__(self) -> tuple[Any, ...]:
        # a copy is a new plan (new block: the addresses of the copied arrays), never a
        # copy of the block, whose addresses are those of the original's arrays
        op = self.op_t.T if self.nc == 1 else self.op_t.transpose(0, 2, 1)
        return (HeldChunkPlan, (self.scratch, op, self.s_t.T, self.res[1], self.res[3],
                                self.s_t, None if self.nc == 1 else self.k, self.groups))

    def run(self, x: FloatArray, u: float, amp: float, phase: float, sel: int = -1,
            weights: tuple[float, float, float, float] | None = None
            ) -> tuple[FloatArray, FloatArray, FloatArray | None, float, bool]:
        """One chunk from the state x (2n,): (y (R,), the new state (2n,), σ2 (n_sig,) or
        None (no stresses, or a grouped plan's), max σ2 (nan without stresses), refused) --
        fresh copies. sel: -1 no stresses,
        0 / 1 the σ buffer to write; weights: the Hermite weights (a knot stack only)."""
        sc = self.scratch
        if (weights is None) != (self.nc == 1):
            raise ValueError("weights: four Hermite weights for a knot stack's plan, none "
                             "otherwise")
        if weights is not None:
            self.res[4:8] = [float(w) for w in weights]
        xv = np.asarray(x, dtype=np.float64)
        if xv.shape != (2 * sc.n,):
            raise ValueError(f"x: shape ({2 * sc.n},), got {xv.shape}")
        if sel not in (-1, 0, 1):
            raise ValueError(f"sel: -1, 0 or 1, got {sel}")
        sc.x[:] = xv
        sc.x_of = None
        res = self.res
        res[R_U], res[R_AMP], res[R_PHASE] = float(u), float(amp), float(phase)
        self.plan[P_SEL] = int(sel)
        refused = bool(self.fn(self.block))
        sigma = sc.sigma[sel].copy() if sel >= 0 and not self.grouped else None
        return (self.y.copy(), sc.x.copy(), sigma, self.res[0] if sel >= 0 else math.nan,
                refused)


def held_chunk_reference(op: FloatArray, sig2: FloatArray, bound2: float,
                         sigma_limit: float, x: FloatArray, u: float, amp: float,
                         phase: float, weights: tuple[float, float, float, float] | None = None,
                         k: int | None = None
                         ) -> tuple[FloatArray, FloatArray, FloatArray, float, bool]:
    """The numpy twin of one chunk with stresses (the arithmetic of ``Simulator._propagate``'s
    numpy branch; with a knot stack op (4, m, m), the Hermite ``weights`` and ``k``
    sub-steps, that of ``_interpolated_chunk``): (y, the new state, σ2, max σ2, refused)."""
    n2 = x.shape[0]
    z = np.empty(n2 + 3)
    z[:n2] = x
    z[n2] = u
    z[n2 + 1] = amp * math.sin(phase)
    z[n2 + 2] = -amp * math.cos(phase)
    with np.errstate(over="ignore", invalid="ignore"):
        if weights is None:
            y = np.dot(op, z)
        else:  # Ẽ = Σ w_p K_p, applied k times
            assert k is not None
            e = (np.asarray(weights, dtype=float) @ op.reshape(4, -1)).reshape(op.shape[1:])
            orbit = dynamics.power_orbit(e, z, k)
            n = n2 // 2
            y = np.concatenate([orbit[:, :n].reshape(-1), orbit[k - 1, n:n2]])
        xk = y[y.shape[0] - n2:]
        sigma = np.dot(sig2, xk[: n2 // 2])
        smax = float(sigma.max())
        xx = float(xk @ xk)
        refused = not xx * bound2 <= 0.25 * sigma_limit**2 and not (
            math.isfinite(float(xk.sum())) and max(smax, -float(sigma.min())) <= sigma_limit)
    return y, xk.copy(), sigma, smax, refused
