"""A third importer: Ecos (ecospy, FMUs in process) runs the plate alone like the FMPy
master, and the SSP system ``AerodamageGustPlate.ssp`` as written by build_fmu.py, given
nothing but the file, gives libcosim's numbers under Ecos and under fmpy.ssp after 5 s.

Each importer runs in a subprocess (this file run as a script, see :func:`main`), capped in
memory and time: a crash or a hang of a host fails one test, and the FMUs' Python modules
never enter the test process.
"""

from __future__ import annotations

import json
import os
import resource
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest

pytest.importorskip("ecospy")

THIS = Path(__file__).resolve()
#: a small, quick version of the paper's cantilever, without the built-in paper gust
SMALL = {"mesh.nx": 4, "mesh.ny": 4, "mesh.n_modes": 8, "mesh.n_modes_dynamics": 8,
         "flutter_update_interval": 0.02, "gust.amplitude": 0.0}
INPUTS = {"gust_pressure": 25.0, "gust_velocity": 0.3}
RECORDED = ("tip_displacement", "midpoint_stress", "xi_max", "lambda_fl", "cycles")
DT, N = 0.005, 12
#: the SSP run of the agreement test: its step, the number of steps (5 s)
SSP_DT, SSP_N = 0.005, 1000
#: address-space cap [bytes] and time limit [s] of an importer's process
MEMORY, TIMEOUT = 4 * 1024**3, 600


# ------------------------------------------------------------------ the importers (script)
def ecos_plate(fmu: str, n: int, dt: float, values: dict[str, Any]) -> list[list[float]]:
    """The plate FMU alone under Ecos: ``values`` as a parameter set, ``n`` steps of ``dt``;
    after each step [time, *RECORDED]."""
    from ecospy import EcosLib, EcosSimulation, EcosSimulationStructure

    EcosLib.set_log_level("warn")
    structure = EcosSimulationStructure()
    structure.add_model("plate", fmu)
    structure.add_parameter_set("values", {f"plate::{k}": v for k, v in values.items()})
    sim = EcosSimulation(structure=structure, step_size=dt)
    assert sim.init(parameter_set="values")
    rows = []
    for _ in range(n):
        sim.step(1)
        rows.append([sim.get_time()] + [sim.get_real(f"plate::{k}") for k in RECORDED])
    sim.terminate()
    sim.free()
    return rows


def proxy_uri(fmu: str) -> str:
    """Ecos's URI of an FMU run out of process by its ``proxyfmu`` (one process per
    instance)."""
    return f"proxyfmu://localhost?file={fmu}"


def ecos_proxy_system(paths: str, n: int, dt: float, values: dict[str, Any]
                      ) -> dict[str, Any]:
    """The gust generator driving the plate under Ecos, each FMU out of process through
    ``proxyfmu`` when ``values["proxy"]``, else in process. ``paths`` = "GUST.fmu,PLATE.fmu";
    after ``n`` steps: the plate's RECORDED outputs, and the FMU modules that entered this
    (the host's) process."""
    from ecospy import EcosLib, EcosSimulation, EcosSimulationStructure

    gust, plate = paths.split(",")
    proxy = bool(values.pop("proxy"))
    EcosLib.set_log_level("warn")
    structure = EcosSimulationStructure()
    structure.add_model("gust", proxy_uri(gust) if proxy else gust)
    structure.add_model("plate", proxy_uri(plate) if proxy else plate)
    for name in ("gust_velocity", "gust_pressure"):
        structure.make_real_connection(f"gust::{name}", f"plate::{name}")
    structure.add_parameter_set("values", values)
    sim = EcosSimulation(structure=structure, step_size=dt)
    assert sim.init(parameter_set="values")
    sim.step(n)
    out: dict[str, Any] = {k: sim.get_real(f"plate::{k}") for k in RECORDED}
    out["gust_velocity"] = sim.get_real("plate::gust_velocity")
    sim.terminate()
    sim.free()
    out["modules"] = sorted(m for m in sys.modules
                            if m.startswith(("aerodamage_", "fmi_support_",
                                             "DamagedCompositePlate", "AerodamageGust")))
    return out


def ecos_ssp(ssp: str, n: int, dt: float) -> dict[str, float]:
    """The SSP under Ecos, as it is (nothing set): the plate's outputs after ``n`` steps."""
    from ecospy import EcosLib, EcosSimulation

    EcosLib.set_log_level("warn")
    sim = EcosSimulation(step_size=dt, ssp_path=ssp)
    assert sim.init()
    sim.step(n)
    out = {k: sim.get_real(f"plate::{k}") for k in RECORDED}
    out["failed"] = float(sim.get_bool("plate::failed"))
    sim.terminate()
    sim.free()
    return out


def libcosim_ssp(ssp: str, n: int, dt: float) -> dict[str, float]:
    """The SSP under libcosim, as it is: the plate's outputs after ``n`` steps."""
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.WARNING)
    ns = round(dt * 1e9)
    ex = CosimExecution.from_ssp_file(ssp, step_size=ns)
    plate = ex.slave_index_from_instance_name("plate")
    refs = {v.name.decode(): v.reference for v in ex.slave_variables(plate)}
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    assert ex.simulate_until(n * ns), ex.status()
    out = {k: obs.last_real_values(plate, [refs[k]])[0] for k in RECORDED}
    out["failed"] = float(obs.last_boolean_values(plate, [refs["failed"]])[0])
    return out


def fmpy_ssp(ssp: str, n: int, dt: float) -> dict[str, float]:
    """The SSP under fmpy.ssp, as it is: the plate's outputs after ``n`` steps (the SSD
    exposes the recorded outputs as connectors)."""
    from fmpy.ssp.simulation import simulate_ssp

    res = simulate_ssp(ssp, stop_time=(n - 0.5) * dt, step_size=dt)
    assert len(res) == n, len(res)
    return {k: float(res[f"plate.{k}"][-1]) for k in RECORDED if f"plate.{k}" in
            res.dtype.names}


def main(argv: list[str]) -> int:
    """``python test_fmu_ecos.py KIND PATH N DT [JSON values]``: print the result as JSON."""
    kind, path, n, dt = argv[0], argv[1], int(argv[2]), float(argv[3])
    runners = {"ecos-ssp": ecos_ssp, "libcosim-ssp": libcosim_ssp, "fmpy-ssp": fmpy_ssp}
    if kind == "ecos-plate":
        result: Any = ecos_plate(path, n, dt, json.loads(argv[4]))
    elif kind == "ecos-proxy-plate":
        result = ecos_plate(proxy_uri(path), n, dt, json.loads(argv[4]))
    elif kind == "ecos-system":
        result = ecos_proxy_system(path, n, dt, json.loads(argv[4]))
    else:
        result = runners[kind](path, n, dt)
    print(json.dumps(result))
    sys.stdout.flush()
    return 0


# ------------------------------------------------------------------ the tests
def _cap() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY, MEMORY))


def start(kind: str, path: Path | str, n: int, dt: float,
          values: dict[str, Any] | None = None, env: dict[str, str] | None = None
          ) -> subprocess.Popen[str]:
    """Start one importer run in a subprocess (single-threaded BLAS, as the README says)."""
    args = [sys.executable, str(THIS), kind, str(path), str(n), repr(dt)]
    if values is not None:
        args.append(json.dumps(values))
    env = {**(env or os.environ), "OPENBLAS_NUM_THREADS": "1"}
    # in a folder of its own: Ecos's proxyfmu writes logs/ into the working directory
    return subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env, preexec_fn=_cap, cwd=tempfile.mkdtemp(prefix="ecos_"))


def finish(proc: subprocess.Popen[str]) -> Any:
    """The JSON result of a run started by :func:`start` (fails the test on a crash)."""
    try:
        out, err = proc.communicate(timeout=TIMEOUT)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        pytest.fail(f"{proc.args[2]} did not finish in {TIMEOUT} s:\n{err[-3000:]}")
    assert proc.returncode == 0, f"{proc.args[2]}: exit {proc.returncode}\n{err[-3000:]}"
    return json.loads(out.strip().splitlines()[-1])


def fmpy_reference(fmu_instance: Any, plate_fmu: Path) -> np.ndarray:
    """The plate alone under the FMPy master (conftest's FmuInstance): N steps of DT with
    SMALL and INPUTS; rows [time, *RECORDED]."""
    inst = fmu_instance(plate_fmu)
    assert inst.initialize(**SMALL) == 0
    inst.set(**INPUTS)
    ref = []
    for _ in range(N):
        assert inst.step(DT) == 0
        ref.append([inst.time] + [inst.get(k) for k in RECORDED])
    return np.array(ref)


def test_ecos_runs_the_plate_like_fmpy(plate_fmu: Path, fmu_instance: Any) -> None:
    got = np.array(finish(start("ecos-plate", plate_fmu, N, DT, {**SMALL, **INPUTS})))
    np.testing.assert_allclose(got, fmpy_reference(fmu_instance, plate_fmu), rtol=1e-9,
                               atol=0)
    assert np.ptp(got[:, 1]) > 0.0


# ------------------------------------------------ out of process: Ecos's proxyfmu
def proxy_environment(folder: Path) -> dict[str, str]:
    """The environment under which Ecos runs FMUs out of process with its ``proxyfmu``: the
    wheel's binary (shipped without its run bit) copied into ``folder`` and made executable,
    that folder first on PATH (where Ecos looks for it), and libpython preloaded
    (``LD_PRELOAD``) for the child, which loads the pythonfmu binary into a process that
    has no Python of its own. Without the preload the child cannot bind and Ecos reads
    zeros."""
    import sysconfig

    import ecospy

    exe = Path(ecospy.__file__).parent / "binaries" / "proxyfmu"
    if not exe.is_file():
        pytest.skip(f"{exe}: the ecospy wheel has no proxyfmu binary")
    folder.mkdir(parents=True, exist_ok=True)
    copy = folder / "proxyfmu"
    copy.write_bytes(exe.read_bytes())
    copy.chmod(0o755)
    libpython = Path(str(sysconfig.get_config_var("LIBDIR")),
                     str(sysconfig.get_config_var("INSTSONAME")))
    if not libpython.is_file():
        pytest.skip(f"{libpython}: no shared libpython to preload for proxyfmu's child")
    env = dict(os.environ)
    env["PATH"] = f"{folder}{os.pathsep}{env.get('PATH', '')}"
    env["LD_PRELOAD"] = " ".join(p for p in (str(libpython), env.get("LD_PRELOAD", "")) if p)
    return env


#: how often a proxyfmu run is started when its child could not bind its port
PROXY_ATTEMPTS = 3


def run_proxied(kind: str, path: Path | str, n: int, dt: float, values: dict[str, Any],
                env: dict[str, str]) -> Any:
    """:func:`start` + :func:`finish` of a proxyfmu run, started again (up to
    PROXY_ATTEMPTS times) when proxyfmu's child reported "Unable to bind" (Ecos 0.7.2's
    proxyfmu fails so in about 1 run of 6 here, and Ecos then crashes); any other failure
    fails the test."""
    for _ in range(PROXY_ATTEMPTS - 1):
        proc = start(kind, path, n, dt, dict(values), env=env)
        out, err = proc.communicate(timeout=TIMEOUT)
        if proc.returncode == 0:
            return json.loads(out.strip().splitlines()[-1])
        assert "Unable to bind" in out + err, f"{kind}: exit {proc.returncode}\n{err[-3000:]}"
    return finish(start(kind, path, n, dt, dict(values), env=env))


def test_ecos_proxyfmu_runs_the_plate_out_of_process_like_fmpy(
        plate_fmu: Path, fmu_instance: Any, tmp_path: Path) -> None:
    env = proxy_environment(tmp_path / "bin")
    got = np.array(run_proxied("ecos-proxy-plate", plate_fmu, N, DT, {**SMALL, **INPUTS},
                               env))
    np.testing.assert_allclose(got, fmpy_reference(fmu_instance, plate_fmu), rtol=1e-9,
                               atol=0)
    assert np.ptp(got[:, 1]) > 0.0


@pytest.mark.slow
def test_ecos_proxyfmu_isolates_the_gust_plate_system(fmu_dir: Path, tmp_path: Path) -> None:
    """The gust generator driving the plate, both FMUs through proxyfmu (each instance in
    its own process): the numbers of the same system in process, and no FMU module ever
    enters the host's process."""
    env = proxy_environment(tmp_path / "bin")
    paths = f"{fmu_dir / 'AerodamageGustGenerator.fmu'},{fmu_dir / 'DamagedCompositePlate.fmu'}"
    values = {**{f"plate::{k}": v for k, v in SMALL.items()},
              "gust::velocity_amplitude": 2.0, "gust::velocity_frequency": 19.1,
              "gust::sigma_w": 0.0, "gust::U": 498.4886}
    inproc = finish(start("ecos-system", paths, 40, DT, {**values, "proxy": False}, env=env))
    out = run_proxied("ecos-system", paths, 40, DT, {**values, "proxy": True}, env)
    assert out["modules"] == [] and inproc["modules"], (out["modules"], inproc["modules"])
    assert out["gust_velocity"] != 0.0
    for key in (*RECORDED, "gust_velocity"):
        assert out[key] == pytest.approx(inproc[key], rel=1e-9, abs=0), key


@pytest.mark.slow
def test_ecos_runs_the_ssp_as_libcosim_does(fmu_dir: Path) -> None:
    """libcosim (applies the SSD's bindings), Ecos and fmpy.ssp (ignore them; fmpy.ssp also
    starts its connectors at 0) on the SSP as shipped, 5 s: the same numbers to 1e-9."""
    ssp = fmu_dir / "AerodamageGustPlate.ssp"
    procs = {kind: start(kind, ssp, SSP_N, SSP_DT)
             for kind in ("libcosim-ssp", "ecos-ssp", "fmpy-ssp")}
    res = {kind: finish(proc) for kind, proc in procs.items()}
    ref = res["libcosim-ssp"]
    assert ref["xi_max"] > 0.0 and not ref["failed"]
    for key in RECORDED:
        assert res["ecos-ssp"][key] == pytest.approx(ref[key], rel=1e-9, abs=0), key
    assert res["ecos-ssp"]["failed"] == ref["failed"]
    assert set(res["fmpy-ssp"]) == set(RECORDED) - {"cycles"}  # the SSD's connectors
    for key in res["fmpy-ssp"]:
        assert res["fmpy-ssp"][key] == pytest.approx(ref[key], rel=1e-9, abs=0), key


if __name__ == "__main__":
    # skip interpreter finalisation: pythonfmu 0.7.0's binary can abort a host at exit after
    # its FMU was freed (README, "Known limitations"); the result is printed and flushed
    os._exit(main(sys.argv[1:]))
