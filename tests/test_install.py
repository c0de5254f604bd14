"""A non-editable install works: the wheel, installed into a fresh venv outside the source tree,
runs the command line from another folder (presets come from the installed package data).

The wheel is built by ``pip wheel --no-deps`` from a copy of the working tree (so nothing is
written into the source tree). When the running venv can build it offline (setuptools >= 70.1,
or the ``wheel`` package) the build runs with ``--no-build-isolation --no-index``; otherwise
pip's default isolated build fetches the build backend (``[build-system]`` of pyproject.toml)
from the package index, exactly as ``pip install -e .`` of the README does. Installing is
always offline: ``--no-deps --no-index`` into a venv made with ``--without-pip`` (the running
pip installs into it with ``--python``); numpy, scipy and matplotlib are borrowed from the
running venv through a ``.pth`` file in the new venv's site-packages (a path listed in a
``.pth`` file is not itself scanned for ``.pth`` files, so the editable install's
``__editable__`` hook stays out). The test checks that the ``aerodamage`` imported is the
installed one.

Reference values: λ̄_FL of ``paper-cantilever`` from ``tests/golden/flutter-paper-cantilever.json``;
E1, E2, ν12 at ξ = 0.2 from Table 1 of Strganac & Kim (see docs/verification.md).
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import resource
import shutil
import subprocess
import sys
import sysconfig
from importlib import metadata
from pathlib import Path
from typing import Any

import pytest

from aerodamage.kernels import _native

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parent.parent
GOLDEN = ROOT / "tests" / "golden" / "flutter-paper-cantilever.json"
PSI = 6894.757293168361  # Pa
#: address-space cap of every child process [bytes]; numpy + scipy need well under 1 GiB
MEMORY_LIMIT = 3 * 1024**3
#: not copied into the build tree: environments, caches, build outputs, the FMUs
IGNORED = shutil.ignore_patterns(".git", ".venv", "venv", "build", "dist", "out", "*.egg-info",
                                 "__pycache__", ".pytest_cache", ".ruff_cache", ".mypy_cache",
                                 "*.fmu", "*.ssp", "*.so")


def _cap_memory() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT, MEMORY_LIMIT))


def _env() -> dict[str, str]:
    """The environment of the children: no PYTHONPATH, no preset override, one BLAS thread."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("PYTHONPATH", "PYTHONHOME", "AERODAMAGE_PRESETS", "PIP_REQUIRE_VIRTUALENV")}
    env.update(OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1", MKL_NUM_THREADS="1",
               PIP_DISABLE_PIP_VERSION_CHECK="1", PIP_NO_INPUT="1")
    return env


def _run(args: list[str], cwd: Path, timeout: float = 300.0) -> subprocess.CompletedProcess[str]:
    res = subprocess.run(args, cwd=cwd, env=_env(), capture_output=True, text=True,
                         timeout=timeout, preexec_fn=_cap_memory, check=False)
    assert res.returncode == 0, (f"{' '.join(args)} exited {res.returncode}\n"
                                 f"{res.stdout[-3000:]}\n{res.stderr[-3000:]}")
    return res


def _offline_build_possible() -> bool:
    """True if setuptools of the running venv can build a wheel without downloading anything."""
    if importlib.util.find_spec("wheel") is not None:
        return True
    try:
        major, minor = (int(p) for p in metadata.version("setuptools").split(".")[:2])
    except (metadata.PackageNotFoundError, ValueError):
        return False
    return (major, minor) >= (70, 1)  # bdist_wheel is part of setuptools from 70.1 on


def _round_half_up(x: float, decimals: int = 2) -> float:
    return math.floor(x * 10**decimals + 0.5) / 10**decimals


@pytest.fixture(scope="module")
def installed(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Build the wheel, make a fresh venv, install it there; returns the paths used."""
    base = tmp_path_factory.mktemp("install")
    assert not base.resolve().is_relative_to(ROOT), "the tmp dir must be outside the source tree"
    src = base / "src-copy"
    shutil.copytree(ROOT, src, ignore=IGNORED)
    wheels = base / "wheels"
    offline = ["--no-build-isolation", "--no-index"] if _offline_build_possible() else []
    _run([sys.executable, "-m", "pip", "wheel", "--no-deps", *offline, "-q", "-w", str(wheels),
          str(src)], cwd=base)
    (wheel,) = wheels.glob("aerodamage-*.whl")

    venv = base / "venv"
    _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], cwd=base)
    python = venv / "bin" / "python"
    _run([sys.executable, "-m", "pip", "--python", str(python), "install", "--no-deps",
          "--no-index", "-q", str(wheel)], cwd=base)
    where = "import sysconfig; print(sysconfig.get_path('purelib'))"
    purelib = Path(_run([str(python), "-c", where], cwd=base).stdout.strip())
    borrowed = dict.fromkeys([sysconfig.get_path("purelib"), sysconfig.get_path("platlib")])
    (purelib / "zz_borrowed_test_dependencies.pth").write_text("\n".join(borrowed) + "\n")

    elsewhere = base / "elsewhere"
    elsewhere.mkdir()
    return {"venv": venv, "python": python, "cli": venv / "bin" / "aerodamage",
            "elsewhere": elsewhere}


def test_the_installed_package_is_imported(installed: dict[str, Path]) -> None:
    code = ("import aerodamage, numpy, scipy; from aerodamage.case.loader import preset_dirs; "
            "print(aerodamage.__file__); print(preset_dirs()[-1])")
    res = _run([str(installed["python"]), "-c", code], cwd=installed["elsewhere"])
    out = res.stdout.split("\n")
    venv = installed["venv"].resolve()
    assert Path(out[0]).resolve().is_relative_to(venv), out[0]
    presets = Path(out[1]).resolve()
    assert presets.is_relative_to(venv) and (presets / "paper-cantilever.toml").is_file()


def test_the_installed_package_loads_its_compiled_kernels(installed: dict[str, Path]) -> None:
    """The wheel carries the library built from its C sources, and those sources (the
    library's hash check needs them): the installed package runs the compiled kernels."""
    if _native.library() is None:
        pytest.skip(f"no compiled kernels in the source tree: {_native.disabled_reason()}")
    code = ("from aerodamage.kernels import _native; "
            "print(_native.library() is not None, _native.disabled_reason())")
    out = _run([str(installed["python"]), "-c", code], cwd=installed["elsewhere"]).stdout
    assert out.strip() == "True", out


def test_flutter_of_the_paper_case_from_another_folder(installed: dict[str, Path]) -> None:
    res = _run([str(installed["cli"]), "flutter", "paper-cantilever", "--json"],
               cwd=installed["elsewhere"])
    got: dict[str, Any] = json.loads(res.stdout)
    want = json.loads(GOLDEN.read_text())
    assert set(got) == set(want)
    assert got["kind_cr"] == want["kind_cr"] == "coalescence"
    for key in ("lambda_fl", "lambda_cr", "kappa_cr"):
        assert math.isclose(got[key], want[key], rel_tol=1e-12, abs_tol=0.0), key
    assert got["lambda_fl"] == pytest.approx(20.40, abs=5e-3)  # the paper's λ̄_FL ≅ 20.4


def test_lamina_table1_from_another_folder(installed: dict[str, Path]) -> None:
    res = _run([str(installed["cli"]), "lamina", "--xi", "0.2", "--json"],
               cwd=installed["elsewhere"])
    d = json.loads(res.stdout)
    assert d["material"] == "AS4/3502" and d["xi"] == 0.2
    # Strganac & Kim, Table 1 at ξ = 0.2: E1 = 19.71e6 psi, E2 = 1.20e6 psi, ν12 = 0.27
    assert _round_half_up(d["E2"] / PSI / 1e6) == pytest.approx(1.20, abs=1e-9)
    assert _round_half_up(d["E1"] / PSI / 1e6) == pytest.approx(19.71, abs=1e-9)
    assert _round_half_up(d["nu12"]) == pytest.approx(0.27, abs=1e-9)
