"""The one validation policy of the package: checks of user-given values and their messages.

Every value that comes from a user (a case file, an FMU parameter or input, a command-line
option, an argument of a public function) is checked with these functions, and every failure
raises :class:`InvalidValueError` with one message style::

    <key>: <what is allowed>, got <value>

e.g. ``mesh.nx: an integer in [2, 400], got 1`` or ``damage.xi_uniform: a number in
[0, 0.7832), got 0.9``. ``key`` names the value as the user wrote it (``section.key`` of the
case file, the FMU variable name, or the function's argument name).

This module sits below every layer (it imports nothing of the package), so kernels, the case,
the drivers and the front ends share it. Front ends catch :class:`InvalidValueError` (and only
that) to turn bad input into a one-line error; any other exception is a programming error.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NoReturn

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "MISSING",
    "InvalidValueError",
    "allowed_range",
    "check_array",
    "check_choice",
    "check_integer",
    "check_number",
    "fail",
]


class InvalidValueError(ValueError):
    """A user-given value outside what is allowed; ``key`` names it."""

    def __init__(self, key: str, allowed: str, value: Any) -> None:
        self.key = key
        self.allowed = allowed
        self.value = value
        super().__init__(f"{key}: {allowed}, got {_show(value)}")


class _Missing:
    """The "value" of a required key that was not given (shown as ``got no value``)."""

    def __repr__(self) -> str:
        return "no value"


#: Pass as the value of :func:`fail` when a required value is missing:
#: ``aero.mach: a number > 1 (required), got no value``.
MISSING: Any = _Missing()


def _show(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.6g}" if math.isfinite(value) else repr(value)
    if isinstance(value, np.ndarray):
        return f"an array of shape {value.shape}"
    return repr(value)


def fail(key: str, allowed: str, value: Any) -> NoReturn:
    """Raise :class:`InvalidValueError` (``<key>: <allowed>, got <value>``)."""
    raise InvalidValueError(key, allowed, value)


def _g(x: float) -> str:
    return f"{x:.6g}"


def allowed_range(lo: float | None = None, hi: float | None = None, *, lo_open: bool = False,
                  hi_open: bool = False, what: str = "a number") -> str:
    """Text of an allowed interval: ``a number in (0, 10]``, ``a number >= 0``, ...

    ``None`` for an end means unbounded on that side; a finite number is always required.
    """
    if lo is None and hi is None:
        return "a finite number" if what == "a number" else what
    if hi is None:
        assert lo is not None
        return f"{what} {'>' if lo_open else '>='} {_g(lo)}"
    if lo is None:
        return f"{what} {'<' if hi_open else '<='} {_g(hi)}"
    return (f"{what} in {'(' if lo_open else '['}{_g(lo)}, {_g(hi)}"
            f"{')' if hi_open else ']'}")


def check_number(key: str, value: Any, lo: float | None = None, hi: float | None = None, *,
                 lo_open: bool = False, hi_open: bool = False, unit: str = "") -> float:
    """``value`` as a finite float in the interval, else :class:`InvalidValueError`.

    Booleans and strings are not numbers. ``unit`` is appended to the allowed range in the
    message (``a number > 0 m``).
    """
    allowed = allowed_range(lo, hi, lo_open=lo_open, hi_open=hi_open)
    if unit:
        allowed = f"{allowed} {unit}"
    if isinstance(value, (bool, str, bytes)) or not isinstance(value, (int, float, np.number)):
        fail(key, allowed, value)
    v = float(value)
    if (not math.isfinite(v)
            or (lo is not None and (v <= lo if lo_open else v < lo))
            or (hi is not None and (v >= hi if hi_open else v > hi))):
        fail(key, allowed, v)
    return v


def check_integer(key: str, value: Any, lo: int | None = None, hi: int | None = None) -> int:
    """``value`` as an int in [lo, hi] (an integral float such as 3.0 is accepted)."""
    allowed = allowed_range(lo, hi, what="an integer")
    if isinstance(value, (bool, str, bytes)):
        fail(key, allowed, value)
    if isinstance(value, (float, np.floating)):
        if not (math.isfinite(value) and float(value).is_integer()):
            fail(key, allowed, value)
        value = int(value)
    if not isinstance(value, (int, np.integer)):
        fail(key, allowed, value)
    v = int(value)
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        fail(key, allowed, v)
    return v


def check_choice(key: str, value: Any, choices: Sequence[str]) -> str:
    """``value`` if it is one of ``choices``, else :class:`InvalidValueError`."""
    if not isinstance(value, str) or value not in choices:
        fail(key, f"one of {', '.join(repr(c) for c in choices)}", value)
    return value


def check_array(key: str, value: ArrayLike, *, ndim: int | None = None,
                shape: tuple[int | None, ...] | None = None, lo: float | None = None,
                hi: float | None = None, lo_open: bool = False,
                hi_open: bool = False) -> NDArray[np.float64]:
    """``value`` as a float64 array of finite entries, optionally of a shape and in a range.

    ``shape`` entries that are ``None`` match any length.
    """
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        fail(key, "an array of real numbers", value)
    if ndim is not None and arr.ndim != ndim:
        fail(key, f"an array with {ndim} dimension(s)", arr)
    if shape is not None and (arr.ndim != len(shape) or any(
            s is not None and s != n for s, n in zip(shape, arr.shape, strict=True))):
        want = "(" + ", ".join("any" if s is None else str(s) for s in shape) + ")"
        fail(key, f"an array of shape {want}", arr)
    if not np.all(np.isfinite(arr)):
        fail(key, "an array of finite numbers", arr)
    if lo is not None or hi is not None:
        bad = np.zeros(arr.shape, dtype=bool)
        if lo is not None:
            bad |= arr <= lo if lo_open else arr < lo
        if hi is not None:
            bad |= arr >= hi if hi_open else arr > hi
        if np.any(bad):
            allowed = allowed_range(lo, hi, lo_open=lo_open, hi_open=hi_open,
                                    what="entries")
            fail(key, allowed, float(arr[bad].flat[0]))
    return arr
