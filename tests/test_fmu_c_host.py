"""A non-Python host: tests/c_host/host.c (its own FMI 2.0 declarations, its own unzip with
zlib, dlopen) compiled with the machine's C compiler runs the plate FMU -- given as the .fmu
file or as an unpacked folder, variables by name or value reference -- and agrees with FMPy
bit for bit; bad command lines and bad parameters give the documented exit statuses."""

from __future__ import annotations

import os
import resource
import shutil
import site
import subprocess
import sys
import sysconfig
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


#: the compiler command of the README (``-o`` and the source path differ)
CC_FLAGS = ["-std=c99", "-O2", "-Wall", "-Wextra", "-Werror"]
CC_LIBS = ["-ldl", "-lz"]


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
    res = subprocess.run([cc, *CC_FLAGS, "-o", str(exe), str(HOST_C), *CC_LIBS],
                         capture_output=True, text=True, timeout=120,
                         preexec_fn=_cap(CC_MEMORY), check=False)
    if res.returncode != 0 and "zlib.h" in res.stderr:
        pytest.skip("the zlib development headers (zlib.h) are not installed")
    assert res.returncode == 0, res.stderr
    return exe


def run_host(host_exe: Path, *args: str | Path, cwd: Path | None = None) -> Any:
    """Run the C host with ``args`` in the environment of the README; its CompletedProcess."""
    return subprocess.run([str(host_exe), *map(str, args)], capture_output=True, text=True,
                          env=host_environment(), timeout=300, preexec_fn=_cap(HOST_MEMORY),
                          cwd=cwd, check=False)


def csv_table(stdout: str) -> tuple[list[str], np.ndarray]:
    """(header, rows) of the host's CSV output."""
    lines = stdout.strip().splitlines()
    rows = [[float(x) for x in ln.split(",")] for ln in lines[1:]]
    return lines[0].split(","), np.array(rows)


OUTPUTS = ["tip_displacement", "midpoint_stress", "xi_max", "lambda_fl", "cycles", "failed"]


def fmpy_rows(fmu_instance: Any, plate_fmu: Path) -> np.ndarray:
    """What the host's test run prints, from FMPy: SMALL, constant gust inputs, N steps."""
    inst = fmu_instance(plate_fmu)
    assert inst.initialize(**SMALL) == 0
    inst.set(gust_pressure=25.0, gust_velocity=0.3)
    ref = []
    for _ in range(N):
        assert inst.step(DT) == 0
        ref.append([inst.time] + [float(inst.get(n)) for n in OUTPUTS])
    return np.array(ref)


def test_c_host_runs_the_plate_fmu_like_fmpy(host_exe: Path, plate_fmu: Path,
                                            fmu_instance: Any, tmp_path: Path) -> None:
    args: list[str | Path] = [plate_fmu, repr(DT), str(N)]
    for name, value in SMALL.items():
        args += ["-i" if isinstance(value, int) else "-r", f"{name}={value!r}"]
    args += ["-r", "gust_pressure=25.0", "-r", "gust_velocity=0.3"]
    for name in OUTPUTS:
        args += ["-o", name]
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    env_tmp = {"TMPDIR": str(tmp)}
    res = subprocess.run([str(host_exe), *map(str, args)], capture_output=True, text=True,
                         env={**host_environment(), **env_tmp}, timeout=300,
                         preexec_fn=_cap(HOST_MEMORY), check=False)
    assert res.returncode == 0, f"exit {res.returncode}\n{res.stdout}\n{res.stderr}"
    header, table = csv_table(res.stdout)
    assert header == ["time", *OUTPUTS] and table.shape == (N, 1 + len(OUTPUTS))
    np.testing.assert_array_equal(table, fmpy_rows(fmu_instance, plate_fmu))
    assert np.ptp(table[:, 1]) > 0.0
    assert list(tmp.iterdir()) == []  # the unpacked copy is removed


def test_c_host_takes_an_unpacked_folder_and_value_references(
        host_exe: Path, plate_fmu: Path, fmu_instance: Any, tmp_path: Path) -> None:
    from fmpy import extract, read_model_description

    vr = {v.name: v.valueReference for v in read_model_description(str(plate_fmu))
          .modelVariables}
    unzip = extract(str(plate_fmu), str(tmp_path / "plate"))
    args: list[str | Path] = [unzip, repr(DT), str(N)]
    for name, value in SMALL.items():
        args += ["-i" if isinstance(value, int) else "-r", f"{vr[name]}={value!r}"]
    args += ["-r", f"{vr['gust_pressure']}=25.0", "-r", f"{vr['gust_velocity']}=0.3"]
    for name in OUTPUTS:
        args += ["-o", str(vr[name])]
    res = run_host(host_exe, *args)
    assert res.returncode == 0, f"exit {res.returncode}\n{res.stdout}\n{res.stderr}"
    header, table = csv_table(res.stdout)
    assert header == ["time", *OUTPUTS]
    np.testing.assert_array_equal(table, fmpy_rows(fmu_instance, plate_fmu))


def test_c_host_reports_a_bad_parameter(host_exe: Path, plate_fmu: Path) -> None:
    res = run_host(host_exe, plate_fmu, "0.01", "3", "-r", "geometry.chord=-2.0",
                   "-o", "tip_displacement")
    assert res.returncode == 4, res.stderr  # the first step is discarded
    assert "[ERROR]" in res.stderr and "geometry.chord" in res.stderr
    assert "returned fmi2Discard" in res.stderr


@pytest.mark.parametrize(("args", "status", "text"), [
    ([], 1, "usage:"),
    (["0.01"], 1, "usage:"),
    (["0", "3"], 1, "STEP must be a number > 0"),
    (["0.01", "3", "-r", "no_such_variable=1"], 1, "no variable no_such_variable"),
    (["0.01", "3", "-i", "geometry.chord=1"], 1, "does not fit geometry.chord"),
    (["0.01", "3", "-r", "geometry.chord=abc"], 1, "not a number"),
    (["0.01", "3", "-o", "geometry.chord"], 0, ""),
])
def test_c_host_command_line(host_exe: Path, plate_fmu: Path, args: list[str], status: int,
                             text: str) -> None:
    res = run_host(host_exe, plate_fmu, *args)
    assert res.returncode == status, res.stderr
    assert text in res.stderr


@pytest.mark.parametrize("content", [None, b"not a zip archive", b"PK\x05\x06" + bytes(18)])
def test_c_host_refuses_a_missing_or_broken_fmu(host_exe: Path, tmp_path: Path,
                                               content: bytes | None) -> None:
    fmu = tmp_path / "broken.fmu"
    if content is not None:
        fmu.write_bytes(content)
    res = run_host(host_exe, fmu, "0.01", "3")
    assert res.returncode == 2, res.stderr
    assert str(fmu) in res.stderr or "modelDescription.xml" in res.stderr
