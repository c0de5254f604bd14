"""The compiled kernels' library (``aerodamage.kernels._native``): built by the install from the
sources next to it, refused when stale or disabled, bundled into the plate FMU."""

from __future__ import annotations

import importlib
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from aerodamage.kernels import _native


def test_the_install_built_the_library_from_these_sources() -> None:
    """pip install -e . compiled it (CI has a C compiler): a missing library would make every
    test of the compiled kernels compare the numpy twin with itself."""
    if _native.disabled_reason().startswith("disabled by"):
        pytest.skip("AERODAMAGE_NATIVE=0")
    lib = _native.library()
    assert lib is not None, _native.disabled_reason()
    assert lib.ad_source_hash().decode() == _native.source_hash()


def _probe(folder: Path, env_value: str | None = None) -> str:
    """disabled_reason() of a copy of the _native folder, loaded in a fresh interpreter."""
    code = ("import importlib.util, sys; s = importlib.util.spec_from_file_location('n', "
            f"{str(folder / '__init__.py')!r}); m = importlib.util.module_from_spec(s); "
            "s.loader.exec_module(m); print(m.disabled_reason() or 'loaded')")
    env = None
    if env_value is not None:
        import os
        env = {**os.environ, _native.ENV: env_value}
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True, env=env).stdout.strip()


def test_a_stale_library_is_refused(tmp_path: Path) -> None:
    if _native.library() is None:
        pytest.skip(_native.disabled_reason())
    copy = tmp_path / "_native"
    shutil.copytree(_native.HERE, copy, ignore=shutil.ignore_patterns("__pycache__"))
    assert _probe(copy) == "loaded"
    assert _probe(copy, "0") == f"disabled by {_native.ENV}=0"
    with (copy / "version.c").open("a") as fh:
        fh.write("/* edited after the build */\n")
    assert "was built from other sources" in _probe(copy)
    for lib in copy.glob("lib*.so"):
        lib.unlink()
    assert "no compiled library" in _probe(copy)


def test_the_plate_fmu_bundles_and_loads_the_library(plate_fmu: Path, tmp_path: Path) -> None:
    """build_fmu.py puts the library (and its sources) into the FMU's copy of the package, and
    the FMU, run by FMPy, loads it from there (not from the source tree)."""
    import zipfile

    from conftest import FmuInstance
    from fmpy import extract

    if _native.library() is None:
        pytest.skip(_native.disabled_reason())
    names = zipfile.ZipFile(plate_fmu).namelist()
    native = [n for n in names if "/kernels/_native/" in n]
    assert any(n.rsplit("/", 1)[1].startswith("lib") and n.endswith(".so") for n in native)
    assert any(n.endswith("/native.h") for n in native), native
    unzip = Path(extract(str(plate_fmu), str(tmp_path / "unzip")))
    inst = FmuInstance(plate_fmu, str(unzip))
    try:
        packages = [name for name, m in list(sys.modules.items())
                    if name.startswith("aerodamage_") and "." not in name
                    and Path(m.__file__ or "/").resolve().is_relative_to(unzip.resolve())]
        assert len(packages) == 1, packages
        bundled = importlib.import_module(f"{packages[0]}.kernels._native")
        assert Path(bundled.HERE).is_relative_to(unzip.resolve())
        assert bundled.library() is not None, bundled.disabled_reason()
    finally:
        inst.fmu.freeInstance()
