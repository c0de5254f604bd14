"""The one compiled part of aerodamage: the optional C kernels of ``kernels/_native``
(everything else is in pyproject.toml). ``optional=True``: without a C compiler the install
still succeeds and the numpy twins of the kernels run (``aerodamage.kernels._native``)."""

import importlib.util
from pathlib import Path

from setuptools import Extension, setup

NATIVE = Path("src/aerodamage/kernels/_native")
_spec = importlib.util.spec_from_file_location("_native_sources", NATIVE / "__init__.py")
assert _spec is not None and _spec.loader is not None
_mod = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_mod)

setup(ext_modules=[Extension(
    "aerodamage.kernels._native.lib",
    sources=[p.as_posix() for p in sorted(NATIVE.glob("*.c"))],
    depends=[p.as_posix() for p in sorted(NATIVE.glob("*.h"))],
    define_macros=[("AD_SOURCE_HASH", f'"{_mod.source_hash(NATIVE)}"')],
    extra_compile_args=["-O3", "-std=gnu11", "-fvisibility=hidden", "-fno-math-errno"],
    optional=True,
)])
