"""A non-Python host: tests/c_host/host.c (its own FMI 2.0 declarations, dlopen) compiled
with the machine's C compiler runs the plate FMU and agrees with FMPy bit for bit."""

from __future__ import annotations

import os
import resource
import shutil
import site
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest

HOST_C = Path(__file__).resolve().parent / "c_host" / "host.c"
#: a small, quick version of the paper's cantilever, without the built-in paper gust
SMALL = {"mesh.nx": 4, "mesh.ny": 4, "mesh.n_modes": 8, "mesh.n_modes_dynamics": 8,
         "flutter_update_interval": 0.02, "gust.amplitude": 0.0}
DT, N = 0.005, 12
#: address-space caps of the child processes [bytes]: the compiler, and the host (which
#: embeds Python with numpy and scipy through the FMU)
CC_MEMORY, HOST_MEMORY = 1024**3, 3 * 1024**3


def _cap(limit: int) -> Any:
    """A ``preexec_fn`` that caps the child's address space at ``limit`` bytes."""
    def cap() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    return cap


def libpython() -> Path | None:
    """The shared libpython of the running interpreter (what a C host must preload)."""
    libdir = sysconfig.get_config_var("LIBDIR")
    name = sysconfig.get_config_var("LDLIBRARY")
    if not libdir or not name or not name.endswith(".so"):
        return None
    path = Path(libdir) / name
    return path if path.is_file() else None


def host_environment() -> dict[str, str]:
    """Environment for a non-Python host running a pythonfmu FMU (see the README)."""
    lib = libpython()
    assert lib is not None
    env = dict(os.environ)
    env["LD_PRELOAD"] = str(lib)
    env["PYTHONPATH"] = os.pathsep.join(site.getsitepackages())
    env["OPENBLAS_NUM_THREADS"] = "1"
    env.pop("PYTHONHOME", None)
    return env


@pytest.fixture(scope="module")
def host_exe(tmp_path_factory: pytest.TempPathFactory) -> Path:
    cc = shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    if cc is None:
        pytest.skip("no C compiler")
    if not sys.platform.startswith("linux"):
        pytest.skip("the C host is written for Linux (dlopen, binaries/linux64)")
    if libpython() is None:
        pytest.skip("this Python has no shared libpython to preload")
    exe = tmp_path_factory.mktemp("c_host") / "host"
    res = subprocess.run([cc, "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-o", str(exe),
                          str(HOST_C), "-ldl"], capture_output=True, text=True, timeout=120,
                         preexec_fn=_cap(CC_MEMORY), check=False)
    assert res.returncode == 0, res.stderr
    return exe


def test_c_host_runs_the_plate_like_fmpy(host_exe: Path, plate_fmu: Path, tmp_path: Path,
                                        fmu_instance: Any) -> None:
    from fmpy import read_model_description

    md = read_model_description(str(plate_fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    unzip = tmp_path / "plate"
    with zipfile.ZipFile(plate_fmu) as z:
        z.extractall(unzip)
    outputs = ["tip_displacement", "midpoint_stress", "xi_max", "lambda_fl", "cycles"]
    args = [str(host_exe), str(unzip), md.coSimulation.modelIdentifier, md.guid, repr(DT),
            str(N)]
    for name, value in SMALL.items():
        args += ["-i" if isinstance(value, int) else "-r", f"{vr[name]}={value!r}"]
    args += ["-r", f"{vr['gust_pressure']}=25.0", "-r", f"{vr['gust_velocity']}=0.3"]
    for name in outputs:
        args += ["-o", str(vr[name])]
    args += ["-b", str(vr["failed"])]
    res = subprocess.run(args, capture_output=True, text=True, env=host_environment(),
                         timeout=300, preexec_fn=_cap(HOST_MEMORY), check=False)
    assert res.returncode == 0, f"exit {res.returncode}\n{res.stdout}\n{res.stderr}"
    lines = res.stdout.strip().splitlines()
    assert len(lines) == N + 1
    table = np.array([[float(x) for x in ln.split(",")] for ln in lines[1:]])

    inst = fmu_instance(plate_fmu)
    assert inst.initialize(**SMALL) == 0
    inst.set(gust_pressure=25.0, gust_velocity=0.3)
    ref = []
    for _ in range(N):
        assert inst.step(DT) == 0
        ref.append([inst.time] + [inst.get(n) for n in outputs] + [float(inst.get("failed"))])
    np.testing.assert_array_equal(table, np.array(ref))
    assert np.ptp(table[:, 1]) > 0.0


def test_c_host_reports_a_bad_parameter(host_exe: Path, plate_fmu: Path,
                                        tmp_path: Path) -> None:
    from fmpy import read_model_description

    md = read_model_description(str(plate_fmu))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    unzip = tmp_path / "plate"
    with zipfile.ZipFile(plate_fmu) as z:
        z.extractall(unzip)
    args = [str(host_exe), str(unzip), md.coSimulation.modelIdentifier, md.guid, "0.01", "3",
            "-r", f"{vr['geometry.chord']}=-2.0", "-o", str(vr["tip_displacement"])]
    res = subprocess.run(args, capture_output=True, text=True, env=host_environment(),
                         timeout=300, preexec_fn=_cap(HOST_MEMORY), check=False)
    assert res.returncode == 4, res.stderr  # the first step is discarded
    assert "[ERROR]" in res.stderr and "geometry.chord" in res.stderr
