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
* the statuses: a bad parameter, a bad input, an illegal call, a failure beyond flutter.
"""

from __future__ import annotations

import ast
import math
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
    res = subprocess.run([sys.executable, str(ROOT / "build_fmu.py"), "--out", str(tmp_path),
                          "--only", "DamagedCompositePlate_fmi3", "--no-fmutool"],
                         capture_output=True, text=True, timeout=600, check=False)
    assert res.returncode == 0, res.stdout + res.stderr
    again = tmp_path / "fmi3" / "DamagedCompositePlate.fmu"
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
def test_bad_parameter_is_an_error_naming_it(plate_fmu3: Path, fmu3_instance: Any) -> None:
    inst = fmu3_instance(plate_fmu3)
    # pythonfmu3 0.3.4 returns fmi3OK from fmi3ExitInitializationMode whatever the slave
    # does; the error is logged there with status fmi3Error, and the first step fails
    inst.initialize(**SMALL, **{"damage.xi_uniform": 0.9})
    assert any("damage.xi_uniform" in m and "got 0.9" in m for m in inst.errors())
    assert inst.step(DT) == ERROR
    assert "damage.xi_uniform" in inst.errors()[-1] and "not initialised" in inst.errors()[-1]
    assert inst.step(DT) == ERROR and inst.time == 0.0


def test_ply_count_must_match_the_layup(plate_fmu3: Path, fmu3_instance: Any) -> None:
    inst = fmu3_instance(plate_fmu3)
    inst.initialize(**SMALL, **{"layup.n_plies": 3})
    assert any("layup.n_plies: the number of plies of layup.angles_deg (4), got 3" in m
               for m in inst.errors())
    assert inst.step(DT) == ERROR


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

    inst = fmu3_instance(plate_fmu3, "late")
    assert inst.initialize(**SMALL) == OK
    assert inst.step(DT) == OK
    inst.time = 1.0  # a currentCommunicationPoint that is not the FMU's time
    assert inst.step(DT) == ERROR and "currentCommunicationPoint" in inst.errors()[-1]
    inst.time = DT
    assert inst.step(DT) == ERROR and "error state" in inst.errors()[-1]
    assert inst.fmu.getFloat64([12345]) == [0.0]  # an unknown reference: no crash
    assert inst._status(inst.fmu.reset) == OK and inst.initialize(**SMALL) == OK
    inst.set_value("mesh.n_modes", 12)  # a fixed parameter after initialisation
    assert "mesh.n_modes is a fixed parameter" in inst.errors()[-1]
    assert inst.step(DT) == ERROR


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
