"""The compiled kernels' library (``aerodamage.kernels._native``): built by the install from the
sources next to it, refused when stale or disabled, bundled into the plate FMU."""

from __future__ import annotations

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


#: run in a fresh interpreter: instantiate the FMU with FMPy, then import its bundled
#: package's _native (in one process an FMU's modules are imported once, from the first
#: unzip folder: a fresh process sees this FMU's own)
_FMU_PROBE = """
import importlib, json, sys
from pathlib import Path
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
fmu, where = sys.argv[1], sys.argv[2]
md = read_model_description(fmu)
unzip = Path(extract(fmu, where)).resolve()
slave = FMU2Slave(guid=md.guid, unzipDirectory=str(unzip),
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="probe")
slave.instantiate()
names = [n for n, m in list(sys.modules.items()) if n.startswith("aerodamage_") and "." not in n
         and Path(getattr(m, "__file__", None) or "/").resolve().is_relative_to(unzip)]
native = importlib.import_module(names[0] + ".kernels._native") if len(names) == 1 else None
print(json.dumps({"packages": names, "here": str(native.HERE) if native else "",
                  "loaded": bool(native and native.library() is not None),
                  "why": native.disabled_reason() if native else ""}), flush=True)
slave.freeInstance()
import os; os._exit(0)
"""


def test_the_plate_fmu_bundles_and_loads_the_library(plate_fmu: Path, tmp_path: Path) -> None:
    """build_fmu.py puts the library (and its sources) into the FMU's copy of the package, and
    the FMU, run by FMPy, loads it from there (not from the source tree)."""
    import json
    import zipfile

    if _native.library() is None:
        pytest.skip(_native.disabled_reason())
    names = zipfile.ZipFile(plate_fmu).namelist()
    native = [n for n in names if "/kernels/_native/" in n]
    assert any(n.rsplit("/", 1)[1].startswith("lib") and n.endswith(".so") for n in native)
    assert any(n.endswith("/native.h") for n in native), native
    res = subprocess.run([sys.executable, "-c", _FMU_PROBE, str(plate_fmu), str(tmp_path)],
                         capture_output=True, text=True, timeout=300, check=False)
    assert res.returncode == 0, res.stderr[-3000:]
    got = json.loads(res.stdout.strip().splitlines()[-1])
    assert len(got["packages"]) == 1, got
    assert Path(got["here"]).is_relative_to(tmp_path.resolve()), got
    assert got["loaded"], got["why"]
