"""The Simulator's damage update of ξ in one pass (Eqs. 21-25 with the CDS factor).

At every damage update (``Simulator._update``) the rainflow damage sums counted since the
last one, ``dsum`` (n_elem, n_gp, n_ply), are averaged over each element's Gauss points, ξ
grows by them (:func:`.damage.grow`, ``time_scale`` blocks) and the update asks three
questions of the grown ξ: has it moved from the operators' damage ``xi_ops`` by more than
``dxi`` (refresh the operators), which fraction of each ply is saturated
(:func:`.failure.saturated_extent`), and its least and largest value (the ply-strength
screen, the ``xi_max`` output).

:class:`DamageUpdate` does all of it; with the compiled library
(``kernels/_native/update.c``) it is two C calls around numpy's expm1 (~4 numpy-level calls
instead of ~25 on arrays of 440 values: the update's cost was per-call overhead), otherwise
the numpy twin (:meth:`DamageUpdate.numpy`), the reference, runs. Both give the same floats
bit for bit: the C code does the same IEEE operations in the same order (no fused
multiply-add), and expm1, whose numpy implementation differs from libm's in the last bit,
stays numpy's (``tests/test_damage_update.py`` compares them).
"""

from __future__ import annotations

import ctypes
import math
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import NDArray

from . import damage, failure
from ._native import address as _addr
from ._native import bind
from .damage import DamageLaw

__all__ = ["DamageUpdate", "UpdateResult"]

FloatArray = NDArray[np.float64]

_c_i64, _c_dbl, _c_ptr = ctypes.c_int64, ctypes.c_double, ctypes.c_void_p


class _Params(ctypes.Structure):
    """``ad_update_params`` of ``_native/update.c`` (keep the two in step): what does not
    change from one update to the next, passed by pointer."""

    _fields_ = [("n_elem", _c_i64), ("n_gp", _c_i64), ("n_ply", _c_i64),
                ("inv_gp", _c_dbl), ("k", _c_dbl), ("cycles", _c_dbl), ("xi_sat", _c_dbl),
                ("sat_thr", _c_dbl), ("dxi", _c_dbl), ("work", _c_ptr), ("stats", _c_ptr)]


def _bind() -> tuple[Any, Any] | None:
    """(ad_update_expo, ad_update_apply) of the library with their ctypes signatures, or
    None (no library, or one without these kernels)."""
    # pointers only (addresses as ints): the constants are in the _Params
    expo = bind("ad_update_expo", _c_i64, _c_ptr, _c_ptr)
    apply = bind("ad_update_apply", _c_i64, _c_ptr, _c_ptr, _c_ptr, _c_ptr, _c_ptr)
    return None if expo is None or apply is None else (expo, apply)


_BOUND: list[tuple[Any, Any] | None] = []


def _kernels() -> tuple[Any, Any] | None:
    if not _BOUND:
        _BOUND.append(_bind())
    return _BOUND[0]


_F64 = np.dtype(np.float64)


class UpdateResult(NamedTuple):
    """One damage update: ``grew`` (some mean damage sum > 0; else ``xi`` is the input
    array itself and the rest describe it), ``xi`` (n_elem, n_ply) the grown damage (a new
    array), ``refresh`` (max |xi - xi_ops| > dxi; False when nothing grew), ``extent``
    (n_ply,) the saturated fraction of each ply and ``extent_max`` its largest value,
    ``xi_min`` / ``xi_max`` the extremes of xi."""

    grew: bool
    xi: FloatArray
    refresh: bool
    extent: FloatArray
    extent_max: float
    xi_min: float
    xi_max: float


class DamageUpdate:
    """The damage update of one Simulator: its law, ``time_scale`` (blocks per update),
    saturation threshold (``fraction`` · xi_sat) and operator-refresh distance ``dxi``.

    Call it with dsum (n_elem, n_gp, n_ply), xi and xi_ops (n_elem, n_ply), float64; the
    compiled path runs for C-contiguous float64 arrays of those shapes (checked on every
    call, else the numpy twin runs), ``native=False`` forces the twin."""

    def __init__(self, law: DamageLaw, time_scale: float, fraction: float, dxi: float,
                 *, native: bool = True) -> None:
        self.law = law
        self.time_scale = float(time_scale)
        self.threshold = fraction * law.xi_sat  # as saturated_extent computes it
        self.fraction = fraction
        self.dxi = float(dxi)
        k = law.rate_coefficient / law.xi_sat
        # the C path mirrors grow for a finite scalar cycles and a finite k (always so for
        # the Simulator's validated law and time_scale); the twin covers the rest
        ok = math.isfinite(k) and math.isfinite(self.time_scale) and self.time_scale >= 0.0
        self._k = k
        self._c = _kernels() if native and ok else None
        #: (dsum's shape, the kernels' parameters, their address, the work (n_elem, n_ply)
        #: and stats (4,) arrays they point to), made for the first shape and on a change
        self._work: tuple[tuple[int, ...], _Params, int, FloatArray, FloatArray] | None = None
        #: (array, address) of the last xi and xi_ops seen (identity memos: an address
        #: costs ~1 us to read, and both change only at updates / refreshes)
        self._xi_addr: tuple[FloatArray | None, int] = (None, 0)
        self._ops_addr: tuple[FloatArray | None, int] = (None, 0)
        #: (xi, extent, its max, min, max) of the last damage field described or grown
        self._known: tuple[FloatArray | None, FloatArray, float, float, float] = (
            None, np.zeros(0), 0.0, 0.0, 0.0)

    @property
    def native(self) -> bool:
        """Whether the compiled kernels run."""
        return self._c is not None

    def __call__(self, dsum: FloatArray, xi: FloatArray, xi_ops: FloatArray) -> UpdateResult:
        c = self._c
        if c is None:
            return self.numpy(dsum, xi, xi_ops)
        shape = dsum.shape
        xi_memo, ops_memo = self._xi_addr, self._ops_addr
        if not (len(shape) == 3 and shape[1] >= 1 and xi.shape == xi_ops.shape
                == (shape[0], shape[2]) and xi.size > 0
                and dsum.dtype is _F64 and dsum.flags.c_contiguous
                # xi and xi_ops as memoised (checked when they were) or checked now
                and (xi_memo[0] is xi or (xi.dtype is _F64 and xi.flags.c_contiguous))
                and (ops_memo[0] is xi_ops or (xi_ops.dtype is _F64
                                               and xi_ops.flags.c_contiguous))):
            return self.numpy(dsum, xi, xi_ops)
        work = self._work
        if work is None or work[0] != shape:
            work = self._work = self._params(shape)
        _, _, prm_addr, w, st = work
        expo_fn, apply_fn = c
        if not expo_fn(prm_addr, _addr(dsum)):
            return UpdateResult(False, xi, False, *self.describe(xi))
        np.expm1(w, out=w)  # numpy's expm1: the reference's bits (w held -expo)
        xi_addr = xi_memo[1] if xi_memo[0] is xi else _addr(xi)
        if ops_memo[0] is not xi_ops:
            ops_memo = self._ops_addr = (xi_ops, _addr(xi_ops))
        new = np.empty(xi.shape)
        new_addr = _addr(new)
        ext = np.empty(shape[2])
        refresh = apply_fn(prm_addr, xi_addr, ops_memo[1], new_addr, _addr(ext))
        self._xi_addr = (new, new_addr)  # the next update's xi (C-contiguous float64)
        _, lo, hi, top = st.tolist()
        self._known = (new, ext, top, lo, hi)
        return UpdateResult(True, new, bool(refresh), ext, top, lo, hi)

    def _params(self, shape: tuple[int, ...]
                ) -> tuple[tuple[int, ...], _Params, int, FloatArray, FloatArray]:
        """The kernels' parameters for dsum of ``shape`` (n_elem, n_gp, n_ply), >= 1 each,
        with their work arrays (kept alive here: the parameters point to them)."""
        n_elem, n_gp, n_ply = shape
        w, st = np.empty((n_elem, n_ply)), np.empty(4)
        prm = _Params(n_elem, n_gp, n_ply, 1.0 / n_gp, self._k, self.time_scale,
                      self.law.xi_sat, self.threshold, self.dxi, _addr(w), _addr(st))
        return shape, prm, ctypes.addressof(prm), w, st

    def describe(self, xi: FloatArray) -> tuple[FloatArray, float, float, float]:
        """(saturated extent (n_ply,), its max, min, max) of a damage field: numpy, memoised on the
        identity of the last field described or grown (an identity memo: the caller never
        modifies a damage field in place, as the Simulator's states never do). The extent
        array is shared: read it, do not write it."""
        known = self._known
        if known[0] is xi:
            return known[1], known[2], known[3], known[4]
        ext = failure.saturated_extent(xi, self.law.xi_sat, self.fraction, checked=False)
        top, lo, hi = float(ext.max()), float(xi.min()), float(xi.max())
        self._known = (xi, ext, top, lo, hi)
        return ext, top, lo, hi

    def numpy(self, dsum: FloatArray, xi: FloatArray, xi_ops: FloatArray) -> UpdateResult:
        """The reference: the Simulator's update as numpy expressions."""
        d = np.add.reduce(dsum, axis=1) * (1.0 / dsum.shape[1])  # mean over the points
        if not np.any(d > 0.0):
            return UpdateResult(False, xi, False, *self.describe(xi))
        new = damage.grow(self.law, xi, d, self.time_scale, checked=False)
        refresh = float(np.max(np.abs(new - xi_ops))) > self.dxi
        ext = failure.saturated_extent(new, self.law.xi_sat, self.fraction, checked=False)
        top, lo, hi = float(ext.max()), float(new.min()), float(new.max())
        self._known = (new, ext, top, lo, hi)
        return UpdateResult(True, new, refresh, ext, top, lo, hi)
