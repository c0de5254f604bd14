"""What the project's FMI 2.0 and FMI 3.0 adapters share, independent of the FMI version.

No import of pythonfmu or pythonfmu3 here: ``fmi_support`` (FMI 2.0, pythonfmu) and
``fmi3_support`` (FMI 3.0, pythonfmu3) both build on this module, and so does the plate's
adapter core ``plate_core``.

* :data:`UNITS`: the units the FMUs declare (SI base-unit exponents, factor, offset), and
  :data:`DISPLAY_UNITS`, the display units the FMI 3.0 model description offers for them;
* :class:`ParameterError`, :class:`InputError` and :func:`check_range` /
  :func:`check_finite`: the project's message style ``<name>: <allowed>, got <value>``
  (the gust generator's FMU bundles no aerodamage, so the same messages are written here;
  tests/test_checks.py checks that they are identical to ``aerodamage.checks``);
* :func:`split_step`: sub-steps with ``round(dt / h)``;
* :data:`BLAS`: single-threaded BLAS during the FMU's calls, the host's setting restored;
* :func:`release_binary_at_exit`: pythonfmu's (and pythonfmu3's) exit-time read of freed
  memory avoided in Python hosts (used by ``fmi3_support``; ``fmi_support`` keeps its own
  FMI 2.0 version, ``release_at_exit``).
"""

from __future__ import annotations

import atexit
import contextlib
import ctypes
import gc
import math
import os
import sys
import threading
from collections.abc import Callable
from typing import Any

__all__ = [
    "BLAS",
    "DISPLAY_UNITS",
    "UNITS",
    "InputError",
    "ParameterError",
    "check_finite",
    "check_range",
    "release_binary_at_exit",
    "release_freed_heap",
    "split_step",
    "step_guard",
]

# Units used by the project's FMUs: name -> (SI base-unit exponents, factor, offset).
# FMI 2.0: value_in_base_units = factor * value + offset.
UNITS: dict[str, tuple[dict[str, int], float, float]] = {
    "1": ({}, 1.0, 0.0),
    "m": ({"m": 1}, 1.0, 0.0),
    "s": ({"s": 1}, 1.0, 0.0),
    "Hz": ({"s": -1}, 1.0, 0.0),
    "rad": ({"rad": 1}, 1.0, 0.0),
    "rad/s": ({"s": -1, "rad": 1}, 1.0, 0.0),
    "deg": ({"rad": 1}, math.pi / 180.0, 0.0),
    "Pa": ({"kg": 1, "m": -1, "s": -2}, 1.0, 0.0),
    "m/s": ({"m": 1, "s": -1}, 1.0, 0.0),
    "kg/m3": ({"kg": 1, "m": -3}, 1.0, 0.0),
    "m3": ({"m": 3}, 1.0, 0.0),
    "1/(Pa.m2)": ({"kg": -1, "m": -1, "s": 2}, 1.0, 0.0),
}

#: Display units (FMI 3.0 ``<DisplayUnit>``) of a unit: name -> (display unit, factor,
#: offset) with value_in_display_unit = factor * value + offset (FMI 3.0 section 2.4.3.1).
#: The units people read these quantities in: mm for lengths and displacements, MPa for
#: stresses and moduli, kPa for dynamic and gust pressures, deg for angles.
DISPLAY_UNITS: dict[str, tuple[tuple[str, float, float], ...]] = {
    "m": (("mm", 1.0e3, 0.0),),
    "Pa": (("MPa", 1.0e-6, 0.0), ("kPa", 1.0e-3, 0.0)),
    "rad": (("deg", 180.0 / math.pi, 0.0),),
}


class ParameterError(ValueError):
    """A parameter value outside its allowed range; the message names the parameter."""


class InputError(ValueError):
    """An input value (NaN, inf, out of range); the message names the input."""


# The message style of the project's one validation policy, ``aerodamage.checks``:
# ``<name>: <what is allowed>, got <value>``. The gust generator's FMU bundles no aerodamage
# package, so this module writes the same messages itself; tests/test_checks.py checks that
# check_range and aerodamage.checks.check_number give identical messages.
def _g(x: float) -> str:
    return f"{x:.6g}"


def _show(value: float) -> str:
    return _g(value) if math.isfinite(value) else repr(value)


def _allowed(lo: float | None, hi: float | None, lo_open: bool, hi_open: bool,
             unit: str) -> str:
    if lo is None and hi is None:
        text = "a finite number"
    elif hi is None:
        assert lo is not None
        text = f"a number {'>' if lo_open else '>='} {_g(lo)}"
    elif lo is None:
        text = f"a number {'<' if hi_open else '<='} {_g(hi)}"
    else:
        text = (f"a number in {'(' if lo_open else '['}{_g(lo)}, {_g(hi)}"
                f"{')' if hi_open else ']'}")
    return f"{text} {unit}" if unit else text


def check_finite(name: str, value: float, *, error: type[ValueError] = InputError) -> float:
    """``value`` as a float, or ``error`` (default :class:`InputError`) naming ``name`` if it
    is NaN or inf: ``gust_velocity: a finite number, got nan``."""
    return check_range(name, value, error=error)


def check_range(name: str, value: float, lo: float | None = None, hi: float | None = None,
                *, lo_open: bool = False, hi_open: bool = False, unit: str = "",
                error: type[ValueError] = ParameterError) -> float:
    """``value`` as a finite float within [lo, hi] (``*_open``: the end excluded).

    Raises ``error`` (default :class:`ParameterError`) with the message
    ``<name>: <allowed interval> [unit], got <value>``, e.g. ``L_w: a number > 0 m, got 0``.
    """
    v = float(value)
    bad = (not math.isfinite(v)
           or (lo is not None and (v <= lo if lo_open else v < lo))
           or (hi is not None and (v >= hi if hi_open else v > hi)))
    if bad:
        raise error(f"{name}: {_allowed(lo, hi, lo_open, hi_open, unit)}, got {_show(v)}")
    return v


def split_step(dt: float, h: float) -> tuple[int, float]:
    """Split a communication step ``dt`` into ``n = max(1, round(dt / h))`` equal sub-steps.

    Returns ``(n, dt / n)``. ``round`` (not ``ceil``) keeps a step such as
    0.010000000000000009 with h = 0.01 a single sub-step.
    """
    check_range("communication step size", dt, 0.0, lo_open=True, unit="s", error=InputError)
    check_range("internal step", h, 0.0, lo_open=True, unit="s")
    n = max(1, round(dt / h))
    return n, dt / n


# ================================================================= the FMU's BLAS threads
class _BlasThreads:
    """Single-threaded BLAS during the FMU's calls; the host's setting restored after.

    ``with BLAS:`` around a call sets every loaded BLAS library (threadpoolctl) that runs
    more than one thread to one, and sets it back on leaving; nested and interleaved calls
    (several instances in one process) restore only when the outermost call ends. The
    libraries are found once (:meth:`refresh`, ~0.2 ms, at each initialisation); a call then
    costs one read of the thread count per library (plus two set_num_threads in a threaded
    host): the host may change its setting between any two calls of the FMU, so it is read
    at every call, with OpenBLAS's own C function (:meth:`_reader`: ~0.15 us, against
    ~0.4 us for threadpoolctl's ``get_num_threads``, which looks the symbol up each time),
    and set with it too where threadpoolctl would (:meth:`_setter`).
    Without threadpoolctl nothing is limited and :attr:`missing` says why.
    """

    def __init__(self) -> None:
        self._libs: list[Any] | None = None
        #: (library controller, its thread-count reader) of each BLAS library
        self._readers: list[tuple[Any, Any]] = []
        #: id(library controller) -> its thread-count setter (:meth:`_setter`)
        self._setters: dict[int, Any] = {}
        self._depth = 0
        self._saved: list[tuple[Any, int]] = []
        self.missing: str | None = None

    def refresh(self) -> None:
        """Find the BLAS libraries loaded now (numpy's and scipy's are loaded first)."""
        try:
            import numpy  # noqa: F401  (loads numpy's BLAS)
            import scipy.linalg  # noqa: F401  (loads scipy's BLAS)
        except ImportError:
            pass
        try:
            from threadpoolctl import ThreadpoolController
        except ImportError:
            self._libs = []
            self._readers = []
            self._setters = {}
            self.missing = ("threadpoolctl is not installed where the FMU runs: BLAS runs "
                            "with the host's threads and results may differ in the last "
                            "digits between hosts (pip install threadpoolctl)")
            return
        try:
            libs = ThreadpoolController().lib_controllers
            self._libs = [lib for lib in libs if lib.user_api == "blas"]
        except BaseException as exc:
            self._libs = []
            self.missing = f"threadpoolctl could not inspect the BLAS libraries: {exc}"
        self._readers = [(lib, self._reader(lib)) for lib in self._libs]
        self._setters = {id(lib): self._setter(lib) for lib in self._libs}

    @staticmethod
    def _reader(lib: Any) -> Any:
        """A callable that returns ``lib.get_num_threads()``: for OpenBLAS the C function
        that threadpoolctl's method calls (``[prefix]openblas_get_num_threads[suffix]``, or
        ``omp_get_max_threads`` for an OpenMP build), found once; kept only if it gives the
        method's answer now, else (another library, another threadpoolctl) the method."""
        method = lib.get_num_threads
        try:
            if type(lib).__name__ == "OpenBLASController":
                name = ("omp_get_max_threads" if getattr(lib, "threading_layer", None)
                        == "openmp" else "openblas_get_num_threads")
                function = lib._get_symbol(name)
                if function is not None and function() == method():
                    return function
        except BaseException:
            pass
        return method

    @staticmethod
    def _setter(lib: Any) -> Any:
        """A callable that does ``lib.set_num_threads(n)``: for a pthreads OpenBLAS the C
        function threadpoolctl's method ends in (``[prefix]openblas_set_num_threads
        [suffix]``: ~0.3 us, against ~1.2 us for the method), but only while this Python
        thread controls the library's shared pool in threadpoolctl's sense (the method keeps
        that rule: it takes control when no thread has it and does nothing when another
        thread has); otherwise, and for any other library, the method."""
        method = lib.set_num_threads
        try:
            if (type(lib).__name__ != "OpenBLASController"
                    or getattr(lib, "threading_layer", None) == "openmp"):
                return method
            function = lib._get_symbol("openblas_set_num_threads")
            shared = lib._SHARED_STATE
            if function is None or not hasattr(shared, "controlling_thread"):
                return method
        except BaseException:
            return method

        def set_num_threads(n: int) -> None:
            if shared.controlling_thread is threading.current_thread():
                function(n)
            else:  # threadpoolctl decides (and may take control for this thread)
                method(n)

        return set_num_threads

    def __enter__(self) -> _BlasThreads:
        self._depth += 1
        if self._depth == 1:
            try:
                if self._libs is None:
                    self.refresh()
                for lib, read in self._readers:
                    n = read()
                    if n is not None and n != 1:
                        self._setters.get(id(lib), lib.set_num_threads)(1)
                        self._saved.append((lib, n))
            except BaseException:
                pass
        return self

    def __exit__(self, *exc: object) -> None:
        self._depth -= 1
        if self._depth == 0:
            saved, self._saved = self._saved, []
            for lib, n in saved:
                try:
                    self._setters.get(id(lib), lib.set_num_threads)(n)
                except BaseException:
                    pass


#: the process-wide BLAS thread control shared by every instance
BLAS = _BlasThreads()
#: the guard of a step that calls no BLAS routine that can run threaded (:func:`step_guard`)
_NO_GUARD = contextlib.nullcontext()


def step_guard(blas_free: Callable[[float], bool],
               step_size: float) -> contextlib.AbstractContextManager[Any]:
    """The thread guard of one step: :data:`BLAS`, or nothing when ``blas_free(step_size)``
    is True -- the slave knows the step calls no BLAS routine that can run threaded, so the
    guard's reads and sets of the thread counts (~1.5 us in a multi-threaded host, more than
    the rest of such a step's overhead) are skipped. Any doubt (False, an error) gives the
    guard."""
    try:
        free = blas_free(float(step_size)) is True
    except BaseException:
        free = False
    return _NO_GUARD if free else BLAS


#: binaries whose pythonfmu state this module releases at interpreter exit (their paths)
_RELEASED_AT_EXIT: set[str] = set()


def release_binary_at_exit(lib: str) -> bool:
    """In a Python host, have the interpreter's exit call ``finalizePythonInterpreter`` of
    the FMU binary ``lib`` if it is still loaded then; registered once per binary; True if
    registered.

    pythonfmu's and pythonfmu3's library destructor resets a static ``shared_ptr`` that the
    C++ exit handlers have already destroyed when the library is still loaded at process
    exit (a read of freed memory that aborts some processes after all results are
    written). Released earlier -- by the Python exit handlers, which run before the C++
    ones -- that destructor finds nothing to do. No handle is kept meanwhile
    (``RTLD_NOLOAD`` at exit), so a host that unloads FMUs still does. Only where the host
    started the interpreter (``sys.orig_argv`` is set): where the FMU started it (C hosts),
    its own ``Py_Finalize`` runs inside that function, which must not call itself.
    """
    if not getattr(sys, "orig_argv", None) or not sys.platform.startswith("linux"):
        return False
    if lib in _RELEASED_AT_EXIT:
        return True
    if not os.path.isfile(lib) or len(_RELEASED_AT_EXIT) >= 4096:
        return False
    _RELEASED_AT_EXIT.add(lib)
    atexit.register(_release_if_loaded, lib)
    return True


def _release_if_loaded(lib: str) -> None:
    """``finalizePythonInterpreter()`` of the binary ``lib`` if it is still loaded."""
    mode = getattr(os, "RTLD_NOLOAD", 4) | getattr(os, "RTLD_LAZY", 1)
    for name in dict.fromkeys((lib, os.path.realpath(lib))):
        try:
            handle = ctypes.CDLL(name, mode=mode)
            func = handle.finalizePythonInterpreter
        except (OSError, AttributeError):
            continue
        func.restype = None
        func()
        return


# ================================================================= the freed heap
#: glibc's malloc_trim, loaded on first use (False: not glibc, the release is a no-op)
_MALLOC_TRIM: Any = None


def release_freed_heap(collect: bool = False) -> bool:
    """Give the memory that freed FMU instances left in the C heap back to the system:
    glibc's ``malloc_trim(0)``, after a full garbage collection with ``collect`` (at an
    instantiation: a freed instance that a subclass keeps in a reference cycle -- e.g. a
    model object holding one of the slave's bound methods -- is collected there at the
    latest, ~15 ms); True if the trim ran (a no-op where the C library is not glibc).

    Why: glibc raises its mmap threshold to the size of every large block freed, so the
    numpy arrays of the next instance are carved out of the heap, and when they are freed
    glibc keeps those pages (RSS +84 MB over 1000 instantiate/free cycles of the plate
    FMU, +2.4 MB once trimmed). Called when an instance is created (``fmi2Instantiate``,
    and ``fmi2Reset``, which pythonfmu 0.7.0 implements by creating the instance anew) and
    at ``fmi2Terminate`` (the FMI 3.0 FMU: at its instantiation and ``fmi3Terminate``), so
    the heap freed by earlier instances never accumulates. Cost:
    well below a millisecond per call; never raises.
    """
    global _MALLOC_TRIM
    try:
        if collect:
            gc.collect()
        if _MALLOC_TRIM is None:
            _MALLOC_TRIM = False
            if sys.platform.startswith("linux"):
                libc = ctypes.CDLL(None)
                trim = getattr(libc, "malloc_trim", None)  # glibc only (not musl)
                if trim is not None and getattr(libc, "gnu_get_libc_version", None):
                    trim.argtypes = [ctypes.c_size_t]
                    trim.restype = ctypes.c_int
                    _MALLOC_TRIM = trim
        if _MALLOC_TRIM:
            _MALLOC_TRIM(0)
            return True
    except BaseException:
        _MALLOC_TRIM = False
    return False
