"""Exit-safety of the project's FMU masters (issue 10).

pythonfmu 0.7.0's binary resets a static ``shared_ptr`` in a library destructor
(``finalizePythonInterpreter``) that runs at process exit after the C++ exit handlers have
already destroyed it: a read of freed memory (valgrind: "Invalid read of size 4 at
finalizePythonInterpreter", for an empty pythonfmu FMU too), which with some heap layouts
(scipy's libgfortran, multi-threaded OpenBLAS) aborts the process *after* every result is
written ("corrupted double-linked list", SIGABRT). Two remedies, both tested here:

* the FMU's own (``fmi_support.release_at_exit``): in a Python host, the FMU registers its
  binary's exported ``finalizePythonInterpreter()`` with the interpreter's exit handlers,
  which run before the C++ ones, so a host that does nothing (``none``) exits cleanly;
* the masters' (``finalize``): they call that function through a second ``ctypes`` handle
  after the last fmi2FreeInstance (``aerodamage.frontends.sweep.backends.
  hold_pythonfmu_binary`` / ``finalize_pythonfmu``: the sweep's FMU backend, the tests'
  ``fmu_instance``), the workaround for any pythonfmu FMU; throwaway processes flush and
  leave with ``os._exit`` (run_paper_case.py, tests/random_host.py).

Each test runs one of three patterns in fresh child processes (capped with RLIMIT_AS and a
timeout, default BLAS threads: the session's BLAS variables removed), exiting normally, N
times for each remedy, and asserts exit status 0 every time:

* ``plain``: FMPy's ``simulate_fmu`` of the plate (on a folder the master unpacked);
* ``gust_then_plate``: the gust generator, then the plate, in one process;
* ``two_unzips``: two plate instances alive together from two unzip folders.

``benchmarks/bench_fmu_exit.py`` runs the same children 30 times each. Run one by hand:
``python tests/test_fmu_exit.py PATTERN none|finalize|exit FMU_DIR``.
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import pytest

pytestmark = pytest.mark.slow

THIS = Path(__file__).resolve()
PATTERNS = ("plain", "gust_then_plate", "two_unzips")
#: how a child leaves: "none" (normal exit, no host workaround: the FMU's own release),
#: "finalize" (the masters' workaround, then a normal exit), "exit" (os._exit after flushing)
FIXES = ("none", "finalize", "exit")
N_RUNS = 5
CHILD_MEMORY, CHILD_TIMEOUT = 4 * 1024**3, 300
#: a small plate, quick to build and step (the exit path does not depend on its size)
SMALL = {"mesh.nx": 4, "mesh.ny": 4, "mesh.n_modes": 8, "mesh.n_modes_dynamics": 8,
         "flutter_update_interval": 0.02}
BLAS_VARIABLES = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS",
                  "AERODAMAGE_TEST_FMU_DIR", "PYTHONPATH")


def _cap() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (CHILD_MEMORY, CHILD_MEMORY))


def child_environment() -> dict[str, str]:
    """The environment of a user's shell: no BLAS thread settings (default threads)."""
    env = dict(os.environ)
    for var in BLAS_VARIABLES:
        env.pop(var, None)
    return env


def run_child(pattern: str, fix: str, fmu_dir: Path) -> subprocess.CompletedProcess[str]:
    """One child process running ``pattern`` and leaving as ``fix`` says."""
    return subprocess.run([sys.executable, str(THIS), pattern, fix, str(fmu_dir)],
                          capture_output=True, text=True, timeout=CHILD_TIMEOUT,
                          preexec_fn=_cap, env=child_environment(), check=False)


# ------------------------------------------------------------------ the children (script)
class _Master:
    """The unpacked FMUs and the second handles on their binaries."""

    def __init__(self, fix: str) -> None:
        self.fix = fix
        self.binaries: list[Any] = []
        self.tmp = tempfile.mkdtemp(prefix="fmu_exit_")

    def unpack(self, fmu: Path) -> tuple[str, Any]:
        from fmpy import extract, read_model_description

        from aerodamage.frontends.sweep.backends import hold_pythonfmu_binary

        md = read_model_description(str(fmu))
        unzip = extract(str(fmu), tempfile.mkdtemp(dir=self.tmp))
        if self.fix == "finalize":
            self.binaries.append(hold_pythonfmu_binary(unzip,
                                                       md.coSimulation.modelIdentifier))
        return unzip, md

    def leave(self) -> None:
        from aerodamage.frontends.sweep.backends import finalize_pythonfmu

        for binary in self.binaries:
            finalize_pythonfmu(binary)
        released = sum(len(getattr(m, "_RELEASED_AT_EXIT", ())) for name, m in
                       list(sys.modules.items()) if name.startswith("fmu_common_"))
        print(f"done; {released} binaries released at exit by the FMUs", flush=True)
        sys.stderr.flush()
        if self.fix == "exit":
            os._exit(0)


def _instance(unzip: str, md: Any, name: str, values: dict[str, float]) -> Any:
    from fmpy.fmi2 import FMU2Slave

    s = FMU2Slave(guid=md.guid, unzipDirectory=unzip,
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName=name)
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    vrs = {v.name: v for v in md.modelVariables}
    for key, value in values.items():
        v = vrs[key]
        if v.type == "Integer":
            s.setInteger([v.valueReference], [int(value)])
        else:
            s.setReal([v.valueReference], [float(value)])
    s.exitInitializationMode()
    return s


def _steps(s: Any, n: int, dt: float = 0.005) -> None:
    for k in range(n):
        s.doStep(k * dt, dt)


def child(pattern: str, fix: str, fmu_dir: Path) -> None:
    import numpy as np  # noqa: F401  (as a host does: numpy and its BLAS before the FMU)
    import scipy.linalg  # noqa: F401

    master = _Master(fix)
    plate = fmu_dir / "DamagedCompositePlate.fmu"
    if pattern == "plain":
        from fmpy import simulate_fmu

        unzip, _ = master.unpack(plate)
        res = simulate_fmu(unzip, stop_time=0.05, output_interval=0.005,
                           start_values=SMALL, output=["xi_max"])
        assert len(res) > 1
    elif pattern == "gust_then_plate":
        unzip, md = master.unpack(fmu_dir / "AerodamageGustGenerator.fmu")
        g = _instance(unzip, md, "gust", {})
        _steps(g, 10)
        g.terminate()
        g.freeInstance()
        unzip, md = master.unpack(plate)
        p = _instance(unzip, md, "plate", SMALL)
        _steps(p, 10)
        p.terminate()
        p.freeInstance()
    elif pattern == "two_unzips":
        (ua, ma), (ub, mb) = master.unpack(plate), master.unpack(plate)
        a, b = _instance(ua, ma, "a", SMALL), _instance(ub, mb, "b", SMALL)
        _steps(a, 10)
        _steps(b, 10)
        for s in (a, b):
            s.terminate()
            s.freeInstance()
    else:
        raise SystemExit(f"pattern: one of {PATTERNS}, got {pattern!r}")
    master.leave()


# ------------------------------------------------------------------------------ the tests
@pytest.mark.parametrize("fix", ["none", "finalize"])
@pytest.mark.parametrize("pattern", PATTERNS)
def test_exits_cleanly(pattern: str, fix: str, fmu_dir: Path) -> None:
    """N runs with default BLAS threads, each exiting normally (``none``: the FMU's own
    release only; ``finalize``: the masters' workaround too)."""
    statuses = []
    for _ in range(N_RUNS):
        res = run_child(pattern, fix, fmu_dir)
        statuses.append(res.returncode)
        assert res.returncode == 0 and "done" in res.stdout, \
            f"exit {res.returncode}: {res.stdout[-500:]}\n{res.stderr[-2000:]}"
    assert statuses == [0] * N_RUNS
    n_fmus = 1 if pattern == "plain" else 2
    assert f"done; {n_fmus} binaries released at exit" in res.stdout, res.stdout


def test_run_paper_case_leaves_with_os_exit() -> None:
    """run_paper_case.py's process is a throwaway: it flushes and leaves with os._exit."""
    text = (THIS.parent.parent / "run_paper_case.py").read_text(encoding="utf-8")
    tail = text[text.index('if __name__ == "__main__":'):]
    assert "sys.stdout.flush()" in tail and "os._exit(code)" in tail


if __name__ == "__main__":
    child(sys.argv[1], sys.argv[2], Path(sys.argv[3]))
