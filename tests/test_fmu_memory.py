"""Memory of the plate FMU over many instantiations in one process (issue 10, row 4).

pythonfmu >= 0.6.4 executes the slave script into a fresh namespace at every
fmi2Instantiate and never releases the classes it defines (one leaked class, with its
module's objects, per instantiation). The FMU's slave script is therefore a shim
(``build_fmu.shim_script``) that imports the class from a bundled module, which Python
executes once per process. These tests run FMPy's FMU2Slave in a child process capped with
RLIMIT_AS and a timeout:

* 50 instantiate/free cycles execute the model's module once: one live class object, one
  bundled module;
* RSS grows < 20 MB over 200 instantiate/initialise/step/free cycles (gc.collect() each);
* fmi2Reset reuse of one instance stays flat;
* a freed instance is released by the next instantiation at the latest, also with the
  host's garbage collector off, and the heap it freed is returned to the system there
  (``fmu_common.release_freed_heap``, used by both FMI versions).

The same child is the benchmark of 1000 cycles:
``python tests/test_fmu_memory.py models/DamagedCompositePlate.fmu 1000``.
"""

from __future__ import annotations

import json
import resource
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

pytestmark = pytest.mark.slow

#: address-space cap of the child [bytes] and its timeout [s]
CHILD_MEMORY = 3 * 1024**3
CHILD_TIMEOUT = 600


def _cap() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (CHILD_MEMORY, CHILD_MEMORY))


def run_cycles(fmu: str, cycles: int, resets: int) -> dict[str, Any]:
    """In this process: ``cycles`` instantiate/initialise/step/free cycles of ``fmu``, then
    ``resets`` fmi2Reset cycles of one instance; RSS [MB] and the class/module counts."""
    import gc

    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    md = read_model_description(fmu)
    name = md.coSimulation.modelIdentifier
    unzip = extract(fmu)

    def rss() -> float:
        with open("/proc/self/status", encoding="ascii") as f:
            line = next(x for x in f if x.startswith("VmRSS:"))
        return int(line.split()[1]) / 1024

    def new() -> Any:
        s = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=name,
                      instanceName="memory")
        s.instantiate()
        return s

    def run(s: Any) -> None:
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
        s.doStep(0.0, 0.002)

    out: dict[str, Any] = {"cycles": cycles, "resets": resets, "cycle_rss": [],
                           "reset_rss": []}
    for i in range(cycles):
        s = new()
        run(s)
        s.terminate()
        s.freeInstance()
        gc.collect()
        out["cycle_rss"].append(rss())
        if i == 49:
            out["classes_after_50"] = sum(1 for o in gc.get_objects()
                                          if isinstance(o, type) and o.__name__ == name)
            out["modules_after_50"] = sorted(m for m in sys.modules
                                             if m.startswith(f"{name}_model_"))
    gc.collect()
    gc.disable()  # no automatic collection: released by the FMU's own doing, or not at all
    try:
        s = new()
        run(s)
        s.terminate()
        s.freeInstance()
        del s
        s = new()  # the next instantiation collects and trims what the freed one left
        out["alive_after_next_instantiation"] = sum(1 for o in gc.get_objects()
                                                    if type(o).__name__ == name)
        s.terminate()
        s.freeInstance()
        del s
    finally:
        gc.enable()
    s = new()
    for _ in range(resets):
        run(s)
        s.reset()
        gc.collect()
        out["reset_rss"].append(rss())
    s.freeInstance()
    return out


def _child(fmu: Path, cycles: int, resets: int) -> dict[str, Any]:
    res = subprocess.run([sys.executable, __file__, str(fmu), str(cycles), str(resets)],
                         capture_output=True, text=True, timeout=CHILD_TIMEOUT,
                         preexec_fn=_cap, check=False)
    assert res.returncode == 0, res.stdout + res.stderr
    return json.loads(res.stdout.strip().splitlines()[-1])  # type: ignore[no-any-return]


@pytest.fixture(scope="module")
def cycles(plate_fmu: Path) -> dict[str, Any]:
    return _child(plate_fmu, 200, 150)


def test_fifty_instantiations_execute_the_model_once(cycles: dict[str, Any]) -> None:
    assert cycles["classes_after_50"] == 1
    assert len(cycles["modules_after_50"]) == 1, cycles["modules_after_50"]


def test_rss_over_200_instantiations_grows_less_than_20_mb(cycles: dict[str, Any]) -> None:
    rss = cycles["cycle_rss"]
    assert rss[-1] - rss[9] < 20.0, (rss[9], rss[-1])


def test_a_freed_instance_is_released_by_the_next_instantiation(
        cycles: dict[str, Any]) -> None:
    """With the host's automatic garbage collection off, a freed slave (and its arrays) is
    gone once the next instance exists: the variables' getters and setters hold no strong
    reference to it, and fmi2Instantiate collects what a model object's cycle keeps (the
    plate's core holds a bound method of its slave) before trimming the heap."""
    assert cycles["alive_after_next_instantiation"] == 1


def test_reset_reuse_is_flat(cycles: dict[str, Any]) -> None:
    """fmi2Reset and initialise again: after a warm-up, the second half of the run grows
    no more than the first (no growth per reset) and the whole run by < 10 MB."""
    rss = cycles["reset_rss"]
    n = len(rss)
    first, second = rss[n // 2] - rss[9], rss[-1] - rss[n // 2]
    assert rss[-1] - rss[9] < 10.0, (rss[9], rss[n // 2], rss[-1])
    assert second <= max(first, 0.0) + 2.0, (rss[9], rss[n // 2], rss[-1])


_FMI3_CYCLES = """
import gc, os, sys
from fmpy import extract, read_model_description
from fmpy.fmi3 import FMU3Slave
md = read_model_description(sys.argv[1])
unzip = extract(sys.argv[1])
def rss():
    with open("/proc/self/status", encoding="ascii") as f:
        return int(next(x for x in f if x.startswith("VmRSS:")).split()[1]) / 1024
def cycle():
    f = FMU3Slave(guid=md.guid, unzipDirectory=unzip,
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="p")
    f.instantiate(); f.enterInitializationMode(); f.exitInitializationMode()
    f.doStep(0.0, 0.002); f.terminate(); f.freeInstance()
for _ in range(5):
    cycle()
gc.collect()
r0 = rss()
for _ in range(int(sys.argv[2])):
    cycle()
gc.collect()
print(rss() - r0)
sys.stdout.flush()
os._exit(0)
"""


def test_fmi3_cycles_stay_flat(plate_fmu3: Path) -> None:
    """The FMI 3.0 FMU returns the heap its freed instances left too (``release_freed_heap``
    at instantiation and fmi3Terminate): 100 instantiate/initialise/step/free cycles grow
    RSS by < 5 MB (+51 MB without it)."""
    res = subprocess.run([sys.executable, "-c", _FMI3_CYCLES, str(plate_fmu3), "100"],
                         capture_output=True, text=True, timeout=CHILD_TIMEOUT,
                         preexec_fn=_cap, check=False)
    assert res.returncode == 0, res.stderr[-2000:]
    assert float(res.stdout.split()[-1]) < 5.0, res.stdout


def test_release_freed_heap_runs_malloc_trim_where_glibc_is() -> None:
    """fmu_common.release_freed_heap (fmi_support re-exports it): True on glibc Linux
    (malloc_trim ran), False (a no-op, never an error) elsewhere, in a child so the FMU's
    module stays unloaded here."""
    code = ("import sys, platform; sys.path.insert(0, sys.argv[1]); import fmi_support as f; "
            "print(f.release_freed_heap(), f.release_freed_heap(), platform.libc_ver()[0])")
    res = subprocess.run([sys.executable, "-c", code, str(Path(__file__).parent.parent /
                                                          "fmu_src")],
                         capture_output=True, text=True, timeout=120, preexec_fn=_cap,
                         check=False)
    assert res.returncode == 0, res.stderr
    first, second, libc = res.stdout.split()
    expected = str(sys.platform.startswith("linux") and libc == "glibc")
    assert (first, second) == (expected, expected), res.stdout


if __name__ == "__main__":
    import os

    result = run_cycles(sys.argv[1], int(sys.argv[2]),
                        int(sys.argv[3]) if len(sys.argv) > 3 else int(sys.argv[2]))
    if len(sys.argv) > 4 or sys.stdout.isatty():
        r, q = result["cycle_rss"], result["reset_rss"]
        print(f"{result['cycles']} cycles: RSS {r[0]:.1f} -> {r[9]:.1f} (10) -> {r[-1]:.1f} MB; "
              f"{result['resets']} resets: {q[0]:.1f} -> {q[9]:.1f} -> {q[-1]:.1f} MB; "
              f"classes after 50: {result['classes_after_50']}", file=sys.stderr)
    print(json.dumps(result), flush=True)
    # leave without pythonfmu's exit-time destructors (see README "Known limitations")
    os._exit(0)
