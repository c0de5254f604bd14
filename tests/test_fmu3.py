"""The FMI 3.0 plate, fmi3/DamagedCompositePlate.fmu (pythonfmu3), under FMPy.

* its model description: the FMI 2.0 FMU's parameters, inputs and outputs (one schema, one
  outputs table), ``time`` (independent), structural parameters sizing the array outputs,
  units with display units; zero problems from ``fmpy validate`` and ``fmutool -check``;
  a byte-identical rebuild;
* bit-identical scalar outputs to the FMI 2.0 FMU for the same parameters, inputs and
  steps (the same adapter core and Simulator);
* the array outputs against the library's damage field (``Simulator.field_arrays`` of a
  Simulator run directly), and the scalars they summarise (max(peak_sigma2) is max_sigma2,
  max(xi) is xi_max); the structural parameters resizing them;
* FMU state get/set/serialize bit-exact, and fmi3Reset;
* the statuses: a bad parameter (fmi3Error from fmi3ExitInitializationMode itself), a bad
  input, an illegal call (fmi3Error from the call), a failure beyond flutter; nothing is
  fmi3Fatal;
* the patched pythonfmu3 wrapper the FMU carries (build_fmu.py, fmu_src/pythonfmu3_patches):
  compiled from the patched sources, byte-identical when compiled again elsewhere, patches
  applied strictly, a clear error for a missing tool, no exit-time read of freed memory
  (valgrind).
"""

from __future__ import annotations

import ast
import math
import resource
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path
from typing import Any
from xml.etree import ElementTree as ET

import numpy as np
import pytest
from test_fmu_plate import DT, SMALL, direct_simulator, inputs_at

ROOT = Path(__file__).resolve().parent.parent
OK, DISCARD, ERROR = 0, 2, 3


def _md(fmu: Path) -> ET.Element:
    with zipfile.ZipFile(fmu) as z:
        return ET.fromstring(z.read("modelDescription.xml"))


def run3(inst: Any, n: int, q18: float, t0: float = 0.0, arrays: bool = False
         ) -> list[dict[str, Any]]:
    rows = []
    for k in range(n):
        inst.set(**inputs_at(t0 + k * DT, q18))
        assert inst.step(DT) == OK, inst.messages
        rows.append(inst.outputs(arrays=arrays))
    return rows


# ---------------------------------------------------------------------- model description
def test_same_interface_as_the_fmi2_plate(plate_fmu: Path, plate_fmu3: Path) -> None:
    from fmpy import read_model_description

    md2, md3 = read_model_description(str(plate_fmu)), read_model_description(str(plate_fmu3))
    assert md3.fmiVersion == "3.0" and md3.coSimulation.modelIdentifier == \
        md2.coSimulation.modelIdentifier
    v2 = {v.name: v for v in md2.modelVariables}
    v3 = {v.name: v for v in md3.modelVariables}
    arrays = {"xi", "peak_sigma2", "centroid_x", "centroid_y"}
    assert set(v3) == set(v2) | {"time", "layup.n_plies"} | arrays
    assert v3["time"].causality == "independent" and v3["time"].valueReference == 0
    for name, v in v2.items():
        w = v3[name]
        if name in ("mesh.nx", "mesh.ny"):  # the dimensions of the arrays
            assert (w.causality, w.type, w.start) == ("structuralParameter", "UInt64",
                                                      v.start), name
            continue
        assert w.causality == v.causality and w.description == v.description, name
        assert w.unit == v.unit and str(w.start) == str(v.start), name
        assert w.min == v.min and w.max == v.max, name
        assert w.type == {"Real": "Float64", "Integer": "Int32"}.get(v.type, v.type), name
    by_vr = {v.valueReference: v.name for v in md3.modelVariables}
    dims = {n: [by_vr[d.valueReference] for d in v3[n].dimensions] for n in arrays}
    assert dims == {"xi": ["mesh.ny", "mesh.nx", "layup.n_plies"],
                    "peak_sigma2": ["mesh.ny", "mesh.nx", "layup.n_plies"],
                    "centroid_x": ["mesh.ny", "mesh.nx"], "centroid_y": ["mesh.ny", "mesh.nx"]}
    assert v3["layup.n_plies"].start == "4"  # 0/90/90/0


def test_units_and_display_units(plate_fmu3: Path) -> None:
    root = _md(plate_fmu3)
    units = {u.get("name"): {d.get("name"): float(d.get("factor", "1"))
                             for d in u.iter("DisplayUnit")}
             for u in root.iter("Unit")}
    assert units["Pa"] == {"MPa": 1e-6, "kPa": 1e-3}
    assert units["m"] == {"mm": 1e3} and units["rad"] == {"deg": pytest.approx(180 / math.pi)}
    shown = {v.get("name"): (v.get("unit"), v.get("displayUnit"))
             for v in root.find("ModelVariables") or ()}
    assert shown["q_inf"] == ("Pa", "kPa") and shown["q_flutter"] == ("Pa", "kPa")
    assert shown["max_sigma2"] == ("Pa", "MPa") and shown["peak_sigma2"] == ("Pa", "MPa")
    assert shown["material.E2"] == ("Pa", "MPa")
    assert shown["tip_displacement"] == ("m", "mm") and shown["centroid_x"] == ("m", "mm")
    assert shown["tip_twist"] == ("rad", "deg")
    assert "generationDateAndTime" not in root.attrib
    assert root.get("instantiationToken", "").startswith("{")


def test_validators_find_no_problem(plate_fmu3: Path) -> None:
    sys.path.insert(0, str(ROOT))
    try:
        import build_fmu
    finally:
        sys.path.remove(str(ROOT))
    assert build_fmu.fmpy_problems(plate_fmu3) == []
    tool = build_fmu.fmutool_problems(plate_fmu3)
    if tool is None:
        pytest.skip("fmutool (fmu-manipulation-toolbox) is not installed")
    assert tool == []


def test_rebuild_is_byte_identical(plate_fmu3: Path, tmp_path: Path) -> None:
    """Rebuilt elsewhere, with the patched wrapper compiled again in another folder (an empty
    cache), the FMU is the same archive byte for byte."""
    cache = tmp_path / "elsewhere" / "wrapper-cache"
    res = subprocess.run([sys.executable, str(ROOT / "build_fmu.py"), "--out", str(tmp_path),
                          "--only", "DamagedCompositePlate_fmi3", "--no-fmutool",
                          "--wrapper-cache", str(cache)],
                         capture_output=True, text=True, timeout=600, check=False)
    assert res.returncode == 0, res.stdout + res.stderr
    again = tmp_path / "fmi3" / "DamagedCompositePlate.fmu"
    assert len(list(cache.glob("*/libpythonfmu-export.so"))) == 1  # compiled, not reused
    assert again.read_bytes() == plate_fmu3.read_bytes()


# ---------------------------------------------------------------------- FMI 2.0 == FMI 3.0
def test_scalar_outputs_bit_identical_to_the_fmi2_fmu(
        plate_fmu: Path, plate_fmu3: Path, fmu_instance: Any, fmu3_instance: Any) -> None:
    from test_fmu_plate import run_master

    two, three = fmu_instance(plate_fmu), fmu3_instance(plate_fmu3)
    assert two.initialize(**SMALL) == 0
    assert three.initialize(**SMALL) == OK, three.messages
    q18 = float(two.vars["q_inf"].start)
    assert float(three.vars["q_inf"].start) == q18
    first2, first3 = two.outputs(), three.outputs()
    rows2 = run_master(two, 25, q18)
    rows3 = run3(three, 25, q18)
    for a, b in zip([first2, *rows2], [first3, *rows3], strict=True):
        assert set(a) == set(b)
        for name in a:  # bit-identical, not approximately equal
            assert type(b[name])(a[name]) == b[name], (name, a[name], b[name])
    assert rows3[-1]["tip_displacement"] != 0.0 and rows3[-1]["cycles"] > 0


# ---------------------------------------------------------------------- the arrays
def test_arrays_are_the_library_damage_and_stress_fields(plate_fmu3: Path,
                                                         fmu3_instance: Any) -> None:
    params = {**SMALL, "time_scale": 3.0e4}  # enough cycles per second for visible damage
    inst = fmu3_instance(plate_fmu3)
    assert inst.initialize(**params) == OK, inst.messages
    q18 = float(inst.vars["q_inf"].start)
    rows = run3(inst, 40, q18, arrays=True)
    sim = direct_simulator(time_scale=params["time_scale"])
    for k in range(40):
        u = inputs_at(k * DT, q18)
        sim.set_inputs(q_pa=u["q_inf"], gust_velocity=u["gust_velocity"],
                       gust_pressure=u["gust_pressure"])
        assert sim.advance(DT)
    ref = sim.field_arrays()
    last = rows[-1]
    ny, nx, n_ply = SMALL["mesh.ny"], SMALL["mesh.nx"], 4
    xi = np.array(last["xi"]).reshape(ny, nx, n_ply)
    peak = np.array(last["peak_sigma2"]).reshape(ny, nx, n_ply)
    np.testing.assert_array_equal(xi.reshape(-1, n_ply), ref["xi"])
    np.testing.assert_array_equal(peak.reshape(-1, n_ply), ref["peak_sigma2"])
    np.testing.assert_array_equal(np.array(last["centroid_x"]), ref["centroids"][:, 0])
    np.testing.assert_array_equal(np.array(last["centroid_y"]), ref["centroids"][:, 1])
    assert xi.max() > 0.0  # damage has grown
    for row in rows:  # the arrays and the scalars they summarise, at every output time
        assert max(row["peak_sigma2"]) == row["max_sigma2"]
        assert max(row["xi"]) == row["xi_max"]
        assert float(np.mean(row["xi"])) == pytest.approx(row["xi_mean"], rel=1e-12)
    # the centroids: mid-element positions of the 4 x 4 mesh on the 0.1524 m x span plate
    chord = float(inst.vars["geometry.chord"].start)
    span = float(inst.vars["geometry.span"].start)
    cx = np.array(last["centroid_x"]).reshape(ny, nx)
    cy = np.array(last["centroid_y"]).reshape(ny, nx)
    np.testing.assert_allclose(cx[0], (np.arange(nx) + 0.5) * chord / nx, rtol=1e-12)
    np.testing.assert_allclose(cy[:, 0], (np.arange(ny) + 0.5) * span / ny, rtol=1e-12)


def test_structural_parameters_size_the_arrays(plate_fmu3: Path, fmu3_instance: Any) -> None:
    inst = fmu3_instance(plate_fmu3)
    params = {**SMALL, "mesh.nx": 3, "mesh.ny": 2}
    assert inst.initialize(**params) == OK, inst.messages
    assert inst.step(DT) == OK
    out = inst.outputs(arrays=True)
    assert len(out["xi"]) == 3 * 2 * 4 and len(out["peak_sigma2"]) == 24
    assert len(out["centroid_x"]) == 6 and max(out["peak_sigma2"]) == out["max_sigma2"]
    # after initialisation a structural parameter is refused (FMI 3.0: Configuration Mode
    # only), naming it; the arrays keep their size
    inst.set_value("mesh.nx", 5)
    assert any("mesh.nx is a structural parameter" in m for m in inst.errors())
    assert inst.get("mesh.nx") == 3 and inst.step(DT) == ERROR


# ---------------------------------------------------------------------- FMU state
def test_state_get_set_and_serialize_continue_bit_identically(plate_fmu3: Path,
                                                              fmu3_instance: Any) -> None:
    inst = fmu3_instance(plate_fmu3)
    assert inst.initialize(**SMALL) == OK
    q18 = float(inst.vars["q_inf"].start)
    run3(inst, 8, q18)
    t_saved = inst.time
    state = inst.fmu.getFMUState()
    blob = inst.fmu.serializeFMUState(state)
    reference = run3(inst, 8, q18, t0=t_saved, arrays=True)

    inst.fmu.setFMUState(state)
    inst.time = t_saved
    assert inst.get("time") == t_saved
    assert run3(inst, 8, q18, t0=t_saved, arrays=True) == reference

    restored = inst.fmu.deserializeFMUState(blob)
    inst.fmu.setFMUState(restored)
    inst.time = t_saved
    assert run3(inst, 8, q18, t0=t_saved, arrays=True) == reference
    inst.fmu.freeFMUState(state)
    inst.fmu.freeFMUState(restored)


def test_reset_starts_again(plate_fmu3: Path, fmu3_instance: Any) -> None:
    inst = fmu3_instance(plate_fmu3)
    assert inst.initialize(**SMALL) == OK
    q18 = float(inst.vars["q_inf"].start)
    first = run3(inst, 4, q18)
    assert inst._status(inst.fmu.reset) == OK
    assert inst.initialize(**SMALL) == OK
    assert run3(inst, 4, q18) == first


# ---------------------------------------------------------------------- statuses
def test_bad_parameter_makes_initialisation_return_error(plate_fmu3: Path,
                                                          fmu3_instance: Any) -> None:
    """fmi3ExitInitializationMode itself returns fmi3Error (FMPy raises FMICallException
    with that status) after logging, at status fmi3Error, a message naming the parameter and
    its range; every step then returns fmi3Error too; nothing is fmi3Fatal."""
    from fmpy.fmi1 import FMICallException

    inst = fmu3_instance(plate_fmu3)
    inst.set(**{k: v for k, v in SMALL.items()
                if inst.vars[k].causality == "structuralParameter"})
    inst.fmu.enterInitializationMode(startTime=0.0)
    inst.set(**{k: v for k, v in SMALL.items()
                if inst.vars[k].causality != "structuralParameter"},
             **{"damage.xi_uniform": 0.9})
    with pytest.raises(FMICallException) as exc:
        inst.fmu.exitInitializationMode()
    assert exc.value.status == ERROR
    named = [m for m in inst.errors() if "damage.xi_uniform" in m]
    assert named and "a number in [0, 0.783187)" in named[0] and "got 0.9" in named[0]
    assert inst.step(DT) == ERROR
    assert "damage.xi_uniform" in inst.errors()[-1] and "not initialised" in inst.errors()[-1]
    assert inst.step(DT) == ERROR and inst.time == 0.0
    assert all(s != 4 for s, _ in inst.messages), inst.messages  # no fmi3Fatal


def test_ply_count_must_match_the_layup(plate_fmu3: Path, fmu3_instance: Any) -> None:
    inst = fmu3_instance(plate_fmu3)
    assert inst.initialize(**SMALL, **{"layup.n_plies": 3}) == ERROR
    assert any("layup.n_plies: the number of plies of layup.angles_deg (4), got 3" in m
               for m in inst.errors())
    assert inst.step(DT) == ERROR


BAD_INIT_CHILD = """
import sys
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi3 import FMU3Slave
md = read_model_description(sys.argv[1])
vr = {v.name: v.valueReference for v in md.modelVariables}
fmu = FMU3Slave(guid=md.guid, unzipDirectory=extract(sys.argv[1]),
                modelIdentifier=md.coSimulation.modelIdentifier, instanceName="bad")
fmu.instantiate(logMessage=lambda env, status, cat, msg: print(int(status), msg.decode()))
fmu.setUInt64([vr["mesh.nx"], vr["mesh.ny"]], [3, 2])
fmu.enterInitializationMode()
fmu.setFloat64([vr["damage.xi_uniform"]], [0.9])
try:
    fmu.exitInitializationMode()
    print("status 0")
except FMICallException as exc:
    print("status", int(exc.status))
fmu.freeInstance()
print("freed")
sys.stdout.flush()
"""


def test_instance_refused_at_initialisation_is_freed_cleanly(plate_fmu3: Path,
                                                              tmp_path: Path) -> None:
    """A host frees an instance whose initialisation returned fmi3Error (no fmi3Terminate:
    FMI 3.0 allows fmi3FreeInstance or fmi3Reset after fmi3Error) and exits normally."""
    res = subprocess.run([sys.executable, "-c", BAD_INIT_CHILD, str(plate_fmu3)],
                         cwd=tmp_path, capture_output=True, text=True, timeout=300,
                         check=False)
    assert res.returncode == 0, res.stdout + res.stderr
    lines = res.stdout.splitlines()
    assert "status 3" in lines and lines[-1] == "freed", res.stdout
    assert any(line.startswith("3 ") and "damage.xi_uniform" in line for line in lines)
    assert not any(line.startswith("4 ") for line in lines), res.stdout


def test_bad_input_discards_the_step_and_keeps_the_state(plate_fmu3: Path,
                                                         fmu3_instance: Any) -> None:
    inst = fmu3_instance(plate_fmu3)
    assert inst.initialize(**SMALL) == OK
    q18 = float(inst.vars["q_inf"].start)
    run3(inst, 3, q18)
    before = inst.outputs(arrays=True)
    inst.set(q_inf=1.0e30)
    assert inst.step(DT) == DISCARD
    assert "q_inf: a number in [0, 1e+07] Pa, got 1e+30" in inst.errors()[-1]
    assert inst.outputs(arrays=True) == before and inst.get("time") == inst.time
    inst.set(gust_velocity=math.nan, q_inf=q18)
    assert inst.step(DT) == DISCARD and "gust_velocity" in inst.errors()[-1]
    inst.set(gust_velocity=0.0)
    assert inst.step(DT) == OK  # the retried step goes on


def test_illegal_calls_return_error(plate_fmu3: Path, fmu3_instance: Any) -> None:
    early = fmu3_instance(plate_fmu3, "early")
    assert early.step(DT) == ERROR  # before initialisation
    assert "fmi3DoStep: illegal in state instantiated" in early.errors()[-1]
    # the call itself returns fmi3Error (the patched wrapper), after the slave's message
    assert early._status(early.fmu.exitInitializationMode) == ERROR
    assert "fmi3ExitInitializationMode: illegal in state error" in early.errors()[-2]
    assert early._status(early.fmu.terminate) == OK  # allowed in the error state

    twice = fmu3_instance(plate_fmu3, "twice")
    assert twice._status(twice.fmu.enterInitializationMode, None, 0.0) == OK
    assert twice._status(twice.fmu.enterInitializationMode, None, 0.0) == ERROR
    assert "fmi3EnterInitializationMode: illegal in state initializationMode" in (
        twice.errors()[-2])
    out = fmu3_instance(plate_fmu3, "output")
    assert out.set_value("xi_max", 0.5) == ERROR  # an output is not settable
    assert "xi_max has causality output" in out.errors()[-2]
    unknown = fmu3_instance(plate_fmu3, "unknown")
    assert unknown._status(unknown.fmu.setFloat64, [12345], [1.0]) == ERROR
    assert "value reference 12345 is unknown" in unknown.errors()[-2]
    struct = fmu3_instance(plate_fmu3, "structural")
    assert struct._status(struct.fmu.enterInitializationMode, None, 0.0) == OK
    assert struct._status(struct.fmu.setUInt64, [struct.vars["mesh.nx"].valueReference],
                          [7]) == ERROR  # a structural parameter after Configuration Mode
    assert "mesh.nx is a structural parameter" in struct.errors()[-2]

    ended = fmu3_instance(plate_fmu3, "ended")
    assert ended._status(ended.fmu.terminate) == ERROR  # before initialisation
    assert "fmi3Terminate: illegal in state instantiated" in ended.errors()[-2]

    inst = fmu3_instance(plate_fmu3, "late")
    assert inst.initialize(**SMALL) == OK
    assert inst.step(DT) == OK
    inst.time = 1.0  # a currentCommunicationPoint that is not the FMU's time
    assert inst.step(DT) == ERROR and "currentCommunicationPoint" in inst.errors()[-1]
    inst.time = DT
    assert inst.step(DT) == ERROR and "error state" in inst.errors()[-1]
    assert inst.fmu.getFloat64([12345]) == [0.0]  # an unknown reference: no crash
    assert inst._status(inst.fmu.reset) == OK and inst.initialize(**SMALL) == OK
    # a fixed parameter after initialisation: fmi3Error from the setter itself
    assert inst.set_value("mesh.n_modes", 12) == ERROR
    assert "mesh.n_modes is a fixed parameter" in inst.errors()[-2]
    assert inst.step(DT) == ERROR
    assert all(s != 4 for i in (early, twice, out, unknown, struct, ended, inst)
               for s, _ in i.messages)  # never fmi3Fatal


def test_failure_beyond_flutter_discards_and_asks_to_terminate(plate_fmu3: Path,
                                                               fmu3_instance: Any) -> None:
    inst = fmu3_instance(plate_fmu3)
    assert inst.initialize(**SMALL) == OK
    q_fl = inst.get("q_flutter")
    inst.set(q_inf=1.5 * q_fl)
    assert inst.step(DT) == DISCARD
    assert inst.terminate_requested
    out = inst.outputs(arrays=True)
    assert out["failed"] is True or out["failed"] == 1
    assert all(math.isfinite(float(v)) for k, v in out.items() if not isinstance(v, list))
    assert "q_flutter" in inst.errors()[-1]
    assert inst.step(DT) == DISCARD  # no further step


# ---------------------------------------------------------------------- Ecos
ECOS_CHILD = """
import os, sys
from ecospy import EcosLib, EcosSimulation, EcosSimulationStructure
EcosLib.set_log_level("warn")
s = EcosSimulationStructure()
s.add_model("plate", sys.argv[1])
s.add_parameter_set("small", {"plate::flutter_update_interval": 0.02})
sim = EcosSimulation(structure=s, step_size=0.005)
assert sim.init(parameter_set="small")
sim.step(40)
print(repr([sim.get_time()] + [sim.get_real("plate::" + k) for k in
            ("tip_displacement", "max_sigma2", "xi_max", "lambda_fl", "cycles")]))
sim.terminate()
sim.free()
sys.stdout.flush()
os._exit(0)
"""


def test_ecos_runs_the_fmi3_fmu_with_the_fmi2_numbers(plate_fmu: Path, plate_fmu3: Path,
                                                       tmp_path: Path) -> None:
    """Ecos (ecospy, in process) loads FMI 3.0 co-simulation FMUs: the FMI 3.0 plate (start
    values: the paper's gust on) gives the FMI 2.0 plate's numbers there too, bit for bit."""
    pytest.importorskip("ecospy")
    rows = []
    for fmu in (plate_fmu, plate_fmu3):
        res = subprocess.run([sys.executable, "-c", ECOS_CHILD, str(fmu)], cwd=tmp_path,
                             capture_output=True, text=True, timeout=300, check=False)
        assert res.returncode == 0, res.stdout + res.stderr
        rows.append(res.stdout.strip().splitlines()[-1])
    assert rows[0] == rows[1]
    values = ast.literal_eval(rows[1])
    assert values[0] == pytest.approx(0.2) and values[1] != 0.0 and values[5] > 0


EXIT_CHILD = """
import sys
import fmpy
r = fmpy.simulate_fmu(sys.argv[1], stop_time=0.01, output_interval=0.005,
                      start_values={"mesh.nx": 3, "mesh.ny": 2, "mesh.n_modes": 6,
                                    "mesh.n_modes_dynamics": 6}, output=["xi_max"])
mods = [m for name, m in sys.modules.items() if name.startswith("fmu_common_")]
print(len(r), sorted(p for m in mods for p in m._RELEASED_AT_EXIT))
"""


def test_a_python_host_exits_cleanly(plate_fmu3: Path, tmp_path: Path) -> None:
    """The FMI 3.0 FMU registers the release of pythonfmu3's interpreter state at the host's
    exit (pythonfmu3 0.3.4 has pythonfmu's exit-time read of freed memory), and a host that
    leaves normally exits with status 0."""
    res = subprocess.run([sys.executable, "-c", EXIT_CHILD, str(plate_fmu3)], cwd=tmp_path,
                         capture_output=True, text=True, timeout=300, check=False)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "binaries/x86_64-linux/DamagedCompositePlate.so" in res.stdout, res.stdout


def test_code_that_does_not_match_the_model_description_is_refused(plate_fmu3: Path,
                                                                     tmp_path: Path) -> None:
    """In process: the slave checks at initialisation that it declares exactly the
    variables of the modelDescription.xml next to its resources (a host that had imported
    another version of a bundled module would otherwise get values on wrong variables)."""
    from conftest import import_slave_script

    mod = import_slave_script("DamagedCompositePlate_fmi3")
    res = tmp_path / "resources"
    (res / "presets").mkdir(parents=True)
    preset = ROOT / "src" / "aerodamage" / "case" / "presets" / "paper-cantilever.toml"
    (res / "presets" / preset.name).write_bytes(preset.read_bytes())
    root = _md(plate_fmu3)

    def initialised(tree: ET.Element) -> Any:
        (tmp_path / "modelDescription.xml").write_bytes(ET.tostring(tree))
        slave = mod.DamagedCompositePlate(instance_name="in-process", resources=str(res))
        for k, v in SMALL.items():
            slave.values[k] = v
        slave.enter_initialization_mode()
        slave.exit_initialization_mode()
        return slave

    assert initialised(root).state == "stepMode"
    for v in root.find("ModelVariables") or ():
        if v.get("name") == "q_inf":
            v.set("valueReference", "999")
    slave = initialised(root)
    assert slave.state == "error"
    text = " ".join(m.msg for m in slave.log_queue)
    assert "does not declare the variables of its modelDescription.xml" in text
    assert "q_inf" in text


# ---------------------------------------------------------------------- the patched wrapper
def _build_fmu() -> Any:
    sys.path.insert(0, str(ROOT))
    try:
        import build_fmu
    finally:
        sys.path.remove(str(ROOT))
    return build_fmu


def test_the_fmu_carries_the_patched_wrapper(plate_fmu3: Path) -> None:
    """Its Linux binary is pythonfmu3's wrapper compiled from the patched sources (not the
    stock binary), its sources/ are those patched sources, the stock Windows binary is left
    out, and the model description says so."""
    import pythonfmu3

    build_fmu = _build_fmu()
    with zipfile.ZipFile(plate_fmu3) as z:
        names = z.namelist()
        binary = z.read("binaries/x86_64-linux/DamagedCompositePlate.so")
        source = z.read("sources/src/pythonfmu/PySlaveInstance.cpp")
    assert [n for n in names if n.startswith("binaries/")] == [
        "binaries/x86_64-linux/DamagedCompositePlate.so"]
    stock = (Path(pythonfmu3.__file__).parent / "resources" / "binaries" / "x86_64-linux"
             / "libpythonfmu-export.so").read_bytes()
    assert binary != stock and binary == build_fmu.patched_wrapper()
    assert source == build_fmu.wrapper_sources()["src/pythonfmu/PySlaveInstance.cpp"]
    assert b"refuse_on_error_status(*this, f, \"fmi3ExitInitializationMode\"" in source
    assert b"refused by the model" in binary  # the patch's message, compiled in
    assert "C++ wrapper patched (0001-status-from-python" in (
        _md(plate_fmu3).get("generationTool", ""))


def test_wrapper_patches_apply_strictly(monkeypatch: pytest.MonkeyPatch) -> None:
    """The patches change only what they name, refuse a source they were not made for (no
    fuzz: another pythonfmu3 version fails the build loudly) and another pythonfmu3 version."""
    import pythonfmu3

    build_fmu = _build_fmu()
    patch = (build_fmu.WRAPPER_PATCHES / "0001-status-from-python.patch").read_text()
    export = Path(pythonfmu3.__file__).parent / "pythonfmu-export"
    rel = "src/pythonfmu/PySlaveInstance.cpp"
    stock = {rel: (export / rel).read_bytes(), "CMakeLists.txt": b"unchanged\n"}
    patched = build_fmu.apply_patch(stock, patch, "test")
    assert patched["CMakeLists.txt"] == b"unchanged\n"
    changed = patched[rel].decode().splitlines()
    assert len(changed) - len(stock[rel].decode().splitlines()) == 26
    assert sum("refuse_on_error_status(*this, f," in line for line in changed) == 9
    moved = stock[rel].replace(b"        Py_DECREF(f);\n        clearLogBuffer();",
                               b"        Py_DECREF(f);\n\n        clearLogBuffer();", 1)
    with pytest.raises(build_fmu.BuildError, match="does not match pythonfmu3's source"):
        build_fmu.apply_patch({rel: moved}, patch, "test")
    with pytest.raises(build_fmu.BuildError, match="no such file"):
        build_fmu.apply_patch({"CMakeLists.txt": b""}, patch, "test")
    monkeypatch.setattr(pythonfmu3, "__version__", "0.3.5")
    with pytest.raises(build_fmu.BuildError, match=r"pythonfmu3 0\.3\.5 is installed.*0\.3\.4"):
        build_fmu.wrapper_sources()


def test_a_missing_compiler_is_a_clear_error(monkeypatch: pytest.MonkeyPatch,
                                             tmp_path: Path) -> None:
    """Without cmake, make and the compilers on PATH the FMI 3.0 build fails naming them
    (no silent fallback to the stock wrapper) and writes no FMU."""
    build_fmu = _build_fmu()
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.delenv("CXX", raising=False)
    with pytest.raises(build_fmu.BuildError) as exc:
        build_fmu.build_fmi3("DamagedCompositePlate", tmp_path, wrapper_cache=tmp_path / "c")
    for tool in ("cmake", "make", "C compiler", "C++ compiler", "apt-get install"):
        assert tool in str(exc.value)
    assert not list(tmp_path.rglob("*.fmu"))


VALGRIND_CHILD = """
import atexit, sys
from fmpy import extract, read_model_description
from fmpy.fmi3 import FMU3Slave
md = read_model_description(sys.argv[1])
vr = {v.name: v.valueReference for v in md.modelVariables}
fmu = FMU3Slave(guid=md.guid, unzipDirectory=extract(sys.argv[1]),
                modelIdentifier=md.coSimulation.modelIdentifier, instanceName="vg")
fmu.instantiate()
fmu.setUInt64([vr["mesh.nx"], vr["mesh.ny"]], [2, 2])
fmu.enterInitializationMode()
fmu.exitInitializationMode()
fmu.freeInstance()
# without the slave's host-side release at exit: what the binary itself does at exit
released = [m for name, m in sys.modules.items() if name.startswith("fmu_common_")]
for m in released:
    atexit.unregister(m._release_if_loaded)
print("exiting", len(released))
"""


def _cpu_limit() -> None:
    resource.setrlimit(resource.RLIMIT_CPU, (600, 600))


@pytest.mark.slow
def test_no_read_of_freed_memory_at_exit(plate_fmu3: Path, tmp_path: Path) -> None:
    """Patch 0002: the library destructor no longer resets a shared_ptr the C++ exit handlers
    have destroyed. Under valgrind, a host that instantiates, initialises and frees the FMU
    and exits normally -- with the slave's own release at exit switched off -- gets no
    error in finalizePythonInterpreter (built with 0001 only, the same run shows two invalid
    reads there). About 40 s."""
    valgrind = shutil.which("valgrind")
    if valgrind is None:
        pytest.skip("valgrind is not installed")
    res = subprocess.run([valgrind, "--error-limit=no", sys.executable, "-c", VALGRIND_CHILD,
                          str(plate_fmu3)], cwd=tmp_path, capture_output=True, text=True,
                         timeout=900, check=False, preexec_fn=_cpu_limit)
    assert res.returncode == 0, res.stdout + res.stderr[-3000:]
    assert res.stdout.strip().splitlines()[-1] == "exiting 1", res.stdout
    assert "ERROR SUMMARY" in res.stderr
    assert "finalizePythonInterpreter" not in res.stderr, res.stderr[-4000:]
