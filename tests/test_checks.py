"""The one validation policy (aerodamage.checks): what each check accepts, its message
``<key>: <what is allowed>, got <value>``, and the FMUs' copy of the message style
(fmu_src/fmi_support.py, for the gust generator that bundles no aerodamage) agreeing with
it."""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from aerodamage.checks import (
    MISSING,
    InvalidValueError,
    allowed_range,
    check_array,
    check_choice,
    check_integer,
    check_number,
    fail,
)

ROOT = Path(__file__).resolve().parent.parent


def _message(func: Any, *args: Any, **kwargs: Any) -> str:
    with pytest.raises(InvalidValueError) as info:
        func(*args, **kwargs)
    return str(info.value)


def test_allowed_range_text() -> None:
    assert allowed_range() == "a finite number"
    assert allowed_range(0.0) == "a number >= 0"
    assert allowed_range(0.0, lo_open=True) == "a number > 0"
    assert allowed_range(hi=1.0, hi_open=True) == "a number < 1"
    assert allowed_range(0.0, 10.0, lo_open=True) == "a number in (0, 10]"
    assert allowed_range(2, 400, what="an integer") == "an integer in [2, 400]"
    assert allowed_range(0.0, 0.78318712345, hi_open=True) == "a number in [0, 0.783187)"


def test_check_number() -> None:
    assert check_number("x", 3) == 3.0 and isinstance(check_number("x", 3), float)
    assert check_number("x", np.float32(0.5), 0.0, 1.0) == 0.5
    assert check_number("x", 1.0, 0.0, 1.0) == 1.0  # closed ends are allowed
    assert _message(check_number, "aero.mach", 0.8, 1.0, lo_open=True) == \
        "aero.mach: a number > 1, got 0.8"
    assert _message(check_number, "geometry.chord", 0.0, 0.0, lo_open=True, unit="m") == \
        "geometry.chord: a number > 0 m, got 0"
    assert _message(check_number, "x", 1.0, 0.0, 1.0, hi_open=True) == \
        "x: a number in [0, 1), got 1"
    assert _message(check_number, "x", math.nan) == "x: a finite number, got nan"
    assert _message(check_number, "x", math.inf, 0.0) == "x: a number >= 0, got inf"
    for not_a_number in (True, "1.0", None, [1.0]):
        assert _message(check_number, "x", not_a_number).startswith("x: a finite number, got ")


def test_check_integer() -> None:
    assert check_integer("n", 3, 2, 400) == 3
    assert check_integer("n", 3.0, 2, 400) == 3  # an integral float is an integer
    assert _message(check_integer, "mesh.nx", 1, 2, 400) == \
        "mesh.nx: an integer in [2, 400], got 1"
    assert _message(check_integer, "mesh.nx", 2.5, 2, 400) == \
        "mesh.nx: an integer in [2, 400], got 2.5"
    assert _message(check_integer, "n", True) == "n: an integer, got True"
    assert _message(check_integer, "n", "3", 0) == "n: an integer >= 0, got '3'"


def test_check_choice_and_fail() -> None:
    assert check_choice("edges.y0", "free", ("clamped", "free")) == "free"
    assert _message(check_choice, "edges.y0", "glued", ("clamped", "free")) == \
        "edges.y0: one of 'clamped', 'free', got 'glued'"
    assert _message(fail, "aero.mach", "a number > 1 (required)", MISSING) == \
        "aero.mach: a number > 1 (required), got no value"
    err = InvalidValueError("k", "allowed", 1.5)
    assert isinstance(err, ValueError)
    assert (err.key, err.allowed, err.value) == ("k", "allowed", 1.5)


def test_check_array() -> None:
    a = check_array("xi", [[0.0, 0.1]], shape=(None, 2), lo=0.0)
    assert a.dtype == np.float64 and a.shape == (1, 2)
    assert _message(check_array, "xi", [0.0, -0.1], lo=0.0) == \
        "xi: entries >= 0, got -0.1"
    assert _message(check_array, "xi", [0.0, math.nan]) == \
        "xi: an array of finite numbers, got an array of shape (2,)"
    assert _message(check_array, "xi", [1.0], shape=(None, 2)) == \
        "xi: an array of shape (any, 2), got an array of shape (1,)"
    assert _message(check_array, "xi", "x").startswith("xi: an array of real numbers")


# ------------------------------------------------------------------------------ FMU copy
@pytest.fixture(scope="module")
def fmi_support() -> Any:
    pytest.importorskip("pythonfmu")
    src = str(ROOT / "fmu_src")
    if src not in sys.path:
        sys.path.append(src)
    import fmi_support

    return fmi_support


@pytest.mark.parametrize(("value", "lo", "hi", "lo_open", "hi_open", "unit"), [
    (math.nan, None, None, False, False, ""),
    (-math.inf, 0.0, None, False, False, "Pa"),
    (-1.0, 0.0, None, False, False, "Pa"),
    (0.0, 0.0, None, True, False, "m"),
    (11.0, 0.0, 10.0, True, False, ""),
    (1.0, 0.0, 1.0, False, True, "s"),
    (2.0, None, 1.5, False, False, "rad/s"),
    (0.123456789, 0.5, 2.0, False, False, ""),
])
def test_fmi_support_writes_the_policy_messages(fmi_support: Any, value: float,
                                               lo: float | None, hi: float | None,
                                               lo_open: bool, hi_open: bool,
                                               unit: str) -> None:
    with pytest.raises(fmi_support.ParameterError) as info:
        fmi_support.check_range("p", value, lo, hi, lo_open=lo_open, hi_open=hi_open,
                                unit=unit)
    expected = _message(check_number, "p", value, lo, hi, lo_open=lo_open, hi_open=hi_open,
                        unit=unit)
    assert str(info.value) == expected


def test_fmi_support_accepts_what_the_policy_accepts(fmi_support: Any) -> None:
    for value, lo, hi in ((0.0, 0.0, None), (10.0, 0.0, 10.0), (-1e300, None, None)):
        assert fmi_support.check_range("p", value, lo, hi) == check_number("p", value, lo, hi)
    with pytest.raises(fmi_support.InputError, match=r"^q: a finite number, got nan$"):
        fmi_support.check_finite("q", math.nan)
