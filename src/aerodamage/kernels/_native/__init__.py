"""The compiled kernels: C sources in this folder, built by ``setup.py`` into one shared
library (``lib*.so`` here, an optional extension: ``pip install`` compiles it when a C
compiler is present) and loaded with :mod:`ctypes` by :func:`library`.

Why compiled code: the FMU's step at the default case is a few small matrix products and the
damage update's streaming count (``kernels/modal_count.py``), where numpy's per-call cost and
the count's dense products dominate; the kernels do the same arithmetic in one call each
(issue 10's step target). The numpy code stays the reference: every kernel has a numpy
twin that the tests compare it with, and that runs wherever the library is absent.

The library uses no Python C API (only ctypes calls it), so one build serves any CPython of
its platform. It carries the hash of the sources it was built from (:func:`source_hash`,
passed by ``setup.py``); a library whose hash differs from the sources next to it (a stale
build after an edit) is not used. ``AERODAMAGE_NATIVE=0`` in the environment disables it.

This module uses the standard library only: ``setup.py`` loads it by path to hash the
sources before numpy is installed.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
from pathlib import Path
from typing import Any

__all__ = ["HERE", "address", "bind", "disabled_reason", "library", "source_hash"]

#: this folder: the C sources and the built library
HERE = Path(__file__).resolve().parent
#: environment variable: "0" disables the compiled kernels (the numpy twins run)
ENV = "AERODAMAGE_NATIVE"

_state: dict[str, object] = {}


def source_hash(folder: Path = HERE) -> str:
    """sha256 (16 hex digits) of the C sources (``*.c``, ``*.h``) in ``folder``, by name."""
    h = hashlib.sha256()
    for path in sorted(folder.glob("*.[ch]")):
        h.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return h.hexdigest()[:16]


def _load() -> tuple[ctypes.CDLL | None, str]:
    if os.environ.get(ENV, "1") == "0":
        return None, f"disabled by {ENV}=0"
    found = sorted(HERE.glob("lib*.so")) + sorted(HERE.glob("lib*.pyd"))
    if not found:
        return None, (f"no compiled library in {HERE} (pip install compiles it when a C "
                      "compiler is present)")
    try:
        lib = ctypes.CDLL(str(found[0]))
    except OSError as exc:
        return None, f"{found[0].name} cannot be loaded: {exc}"
    lib.ad_source_hash.restype = ctypes.c_char_p
    built = (lib.ad_source_hash() or b"").decode()
    want = source_hash()
    if built != want:
        return None, (f"{found[0].name} was built from other sources (hash {built}, the "
                      f"sources here are {want}): reinstall (pip install -e .) to rebuild it")
    return lib, ""


def library() -> ctypes.CDLL | None:
    """The loaded library, or None (then :func:`disabled_reason` says why); loaded once."""
    if "lib" not in _state:
        _state["lib"], _state["why"] = _load()
    return _state["lib"]  # type: ignore[return-value]


def disabled_reason() -> str:
    """Why :func:`library` is None ("" when it is loaded)."""
    library()
    return str(_state["why"])


def bind(name: str, restype: Any, *argtypes: Any) -> Any:
    """The library's function ``name`` with that ctypes signature, bound as PYFUNCTYPE:
    called with the GIL held (releasing and taking it back costs about as much as a short
    kernel; the FMU's host calls it from one thread). None without the library or without
    that function. Pass pointers (addresses as ints, :func:`address`) rather than doubles or
    int64s where a call is hot: ctypes converts each of those at ~0.15 us."""
    lib = library()
    if lib is None or not hasattr(lib, name):
        return None
    return ctypes.PYFUNCTYPE(restype, *argtypes)((name, lib))


_char_at = ctypes.c_char.from_buffer
_addressof = ctypes.addressof


def address(a: Any) -> int:
    """The address of a C-contiguous numpy array's data: through the buffer protocol
    (~0.2 us) for a writable non-empty one, else ``__array_interface__`` (~1 us: it builds
    a dict)."""
    if a.flags.writeable and a.size:
        return int(_addressof(_char_at(a)))
    return int(a.__array_interface__["data"][0])
