"""A second master: OSP libcosim (libcosimpy) runs gust generator -> plate and agrees with an
FMPy step-by-step master to 1e-9; the system files (models/OspSystemStructure.xml and the
SSP archive written by build_fmu.py) run under libcosim and under fmpy.ssp. The SSP's FMUs
are start-value variants of the two FMUs (same model, own GUID, the system's values as their
start values), so fmpy.ssp, which ignores the SSD's parameter bindings, runs the same
system as libcosim, which applies them (Ecos: tests/test_fmu_ecos.py); the system's gust is
0 at t = 0, so fmpy.ssp's connectors starting at 0 change nothing either."""

from __future__ import annotations

import math
import shutil
import zipfile
from pathlib import Path
from typing import Any
from xml.etree import ElementTree as ET

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
#: a small, quick version of the paper's cantilever, without the built-in paper gust
SMALL = {"mesh.nx": 4, "mesh.ny": 4, "mesh.n_modes": 8, "mesh.n_modes_dynamics": 8,
         "flutter_update_interval": 0.02, "gust.amplitude": 0.0}
#: the gust generator's values in models/OspSystemStructure.xml and the SSP
GUST = {"velocity_amplitude": 1.993954, "velocity_frequency": 19.09859317102744,
        "sigma_w": 0.0, "L_w": 533.4, "U": 498.4886, "seed": 1, "sample_time": 0.001}
PLATE = {"gust.amplitude": 0.0}
DT, N = 0.005, 16
NS = 1_000_000_000
RECORDED = ("tip_displacement", "midpoint_stress", "xi_max", "lambda_fl", "flutter_margin")


def fmpy_reference(fmu_instance: Any, gust_fmu: Path, plate_fmu: Path,
                   gust_params: dict[str, Any], plate_params: dict[str, Any]) -> np.ndarray:
    """gust -> plate with libcosim's semantics: the plate's inputs for the step from t_k are
    the gust's outputs at t_k."""
    g = fmu_instance(gust_fmu, "gust")
    p = fmu_instance(plate_fmu, "plate")
    assert g.initialize(**gust_params) == 0
    assert p.initialize(**plate_params) == 0
    rows = []
    for _ in range(N):
        p.set(gust_velocity=g.get("gust_velocity"), gust_pressure=g.get("gust_pressure"))
        assert g.step(DT) == 0 and p.step(DT) == 0
        rows.append([p.get(n) for n in RECORDED])
    return np.array(rows)


@pytest.fixture(scope="module")
def cosim() -> Any:
    pytest.importorskip("libcosimpy")
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level

    log_output_level(CosimLogLevel.WARNING)
    import libcosimpy.CosimEnums as enums
    import libcosimpy.CosimExecution as execution
    import libcosimpy.CosimObserver as observer
    import libcosimpy.CosimSlave as slave

    return type("cosim", (), {"Execution": execution.CosimExecution,
                              "LocalSlave": slave.CosimLocalSlave,
                              "Observer": observer.CosimObserver,
                              "VarType": enums.CosimVariableType})


def _set_initial(ex: Any, index: int, variables: dict[str, Any], values: dict[str, Any]) -> None:
    for name, value in values.items():
        v = variables[name]
        if isinstance(value, bool):
            assert ex.boolean_initial_value(index, v.reference, value)
        elif isinstance(value, int):
            assert ex.integer_initial_value(index, v.reference, value)
        elif isinstance(value, float):
            assert ex.real_initial_value(index, v.reference, value)
        else:
            assert ex.string_initial_value(index, v.reference, value)


def _record(cosim: Any, ex: Any) -> np.ndarray:
    """Run ``ex`` for N steps and return the plate outputs after each step."""
    plate = ex.slave_index_from_instance_name("plate")
    assert plate is not None
    refs = {v.name.decode(): v.reference for v in ex.slave_variables(plate)}
    obs = cosim.Observer.create_time_series()
    ex.add_observer(obs)
    for name in RECORDED:
        obs.start_time_series(plate, refs[name], cosim.VarType.REAL)
    assert ex.simulate_until(int(round(N * DT * NS))), ex.status()
    columns = []
    for name in RECORDED:
        times, steps, values = obs.time_series_real_samples(plate, refs[name], from_step=1,
                                                            sample_count=N)
        assert len(values) == N, (name, len(values))
        columns.append(values)
    assert ex.status().current_time == int(round(N * DT * NS))
    return np.array(columns).T


def test_libcosim_agrees_with_fmpy(cosim: Any, gust_fmu: Path, plate_fmu: Path,
                                   fmu_instance: Any) -> None:
    ex = cosim.Execution.from_step_size(int(round(DT * NS)))
    g = ex.add_local_slave(cosim.LocalSlave(fmu_path=str(gust_fmu), instance_name="gust"))
    p = ex.add_local_slave(cosim.LocalSlave(fmu_path=str(plate_fmu), instance_name="plate"))
    gv = {v.name.decode(): v for v in ex.slave_variables(g)}
    pv = {v.name.decode(): v for v in ex.slave_variables(p)}
    for out in ("gust_velocity", "gust_pressure"):
        # connect_* returns the raw libcosim status (0 = success), unlike *_initial_value
        assert ex.connect_real_variables(g, gv[out].reference, p, pv[out].reference) == 0
    _set_initial(ex, g, gv, GUST)
    _set_initial(ex, p, pv, SMALL)
    result = _record(cosim, ex)
    ref = fmpy_reference(fmu_instance, gust_fmu, plate_fmu, GUST, SMALL)
    np.testing.assert_allclose(result, ref, rtol=1e-9, atol=0)
    assert np.ptp(result[:, 0]) > 0.0


def _osp_copy(fmu_dir: Path, dest: Path, plate_values: dict[str, Any]) -> Path:
    """models/OspSystemStructure.xml next to copies of the FMUs, with extra plate values."""
    for name in ("DamagedCompositePlate", "AerodamageGustGenerator"):
        shutil.copyfile(fmu_dir / f"{name}.fmu", dest / f"{name}.fmu")
    ns = "http://opensimulationplatform.com/MSMI/OSPSystemStructure"
    ET.register_namespace("", ns)
    tree = ET.parse(ROOT / "models" / "OspSystemStructure.xml")
    plate = tree.getroot().find(f"{{{ns}}}Simulators/{{{ns}}}Simulator[@name='plate']")
    assert plate is not None
    values = plate.find(f"{{{ns}}}InitialValues")
    if values is None:
        values = ET.SubElement(plate, f"{{{ns}}}InitialValues")
    for name, value in plate_values.items():
        iv = ET.SubElement(values, f"{{{ns}}}InitialValue", {"variable": name})
        kind = "Integer" if isinstance(value, int) else "Real"
        ET.SubElement(iv, f"{{{ns}}}{kind}", {"value": str(value)})
    path = dest / "OspSystemStructure.xml"
    tree.write(path, encoding="utf-8", xml_declaration=True)
    return path


def test_osp_system_structure_runs_under_libcosim(cosim: Any, fmu_dir: Path, tmp_path: Path,
                                                  gust_fmu: Path, plate_fmu: Path,
                                                  fmu_instance: Any) -> None:
    osp = _osp_copy(fmu_dir, tmp_path, SMALL)
    ex = cosim.Execution.from_osp_config_file(str(osp))
    result = _record(cosim, ex)
    ref = fmpy_reference(fmu_instance, gust_fmu, plate_fmu, GUST, SMALL)
    np.testing.assert_allclose(result, ref, rtol=1e-9, atol=0)


def _ssp_parameters(ssp: Path) -> dict[str, dict[str, Any]]:
    """The ParameterBindings of the SSP's components: {component: {name: value}}."""
    from fmpy.ssp.ssd import find_components, read_ssd

    out: dict[str, dict[str, Any]] = {}
    for comp in find_components(read_ssd(str(ssp)).system):
        values: dict[str, Any] = {}
        for binding in comp.parameterBindings:
            for pset in binding.parameterValues:
                for par in pset.parameters:
                    values[par.name] = int(par.value) if par.type == "Integer" \
                        else float(par.value)
        out[comp.name] = values
    return out


def _osp_values() -> dict[str, dict[str, Any]]:
    ns = "{http://opensimulationplatform.com/MSMI/OSPSystemStructure}"
    root = ET.parse(ROOT / "models" / "OspSystemStructure.xml").getroot()
    out: dict[str, dict[str, Any]] = {}
    for sim in root.iter(f"{ns}Simulator"):
        values = out.setdefault(str(sim.get("name")), {})
        for iv in sim.iter(f"{ns}InitialValue"):
            (typed,) = list(iv)
            value = str(typed.get("value"))
            values[str(iv.get("variable"))] = (int(value) if typed.tag.endswith("Integer")
                                               else float(value))
    return out


def test_ssp_is_valid_and_matches_the_osp_file(fmu_dir: Path) -> None:
    ssp = fmu_dir / "AerodamageGustPlate.ssp"
    assert ssp.is_file()
    params = _ssp_parameters(ssp)  # read_ssd validates against the SSP 1.0 schema
    assert params == {"gust": GUST, "plate": PLATE}
    assert _osp_values() == {"gust": GUST, "plate": PLATE}


def _ssp_fmus(ssp: Path, dest: Path) -> dict[str, Path]:
    """The SSP's FMUs, copied to ``dest``: {component: path}."""
    from fmpy.ssp.ssd import find_components, read_ssd

    out = {}
    with zipfile.ZipFile(ssp) as z:
        for comp in find_components(read_ssd(str(ssp)).system):
            path = dest / Path(comp.source).name
            path.write_bytes(z.read(comp.source))
            out[comp.name] = path
    return out


def _variables(fmu: Path) -> tuple[ET.Element, dict[str, ET.Element]]:
    with zipfile.ZipFile(fmu) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    return root, {str(sv.get("name")): sv for sv in root.iter("ScalarVariable")}


@pytest.mark.parametrize(("component", "plain"), [("gust", "AerodamageGustGenerator"),
                                                  ("plate", "DamagedCompositePlate")])
def test_ssp_fmus_start_with_the_systems_values(fmu_dir: Path, tmp_path: Path,
                                                fmu_instance: Any, component: str,
                                                plain: str) -> None:
    """Each FMU in the SSP is its plain FMU with the bound values as start values: the same
    variables, value references, causalities and model identifier, its own GUID, the same
    bundled files but its generated slave script; an instance that is set nothing reports
    the system's values."""
    fmu = _ssp_fmus(fmu_dir / "AerodamageGustPlate.ssp", tmp_path)[component]
    bound = {"gust": GUST, "plate": PLATE}[component]
    root, variables = _variables(fmu)
    plain_root, plain_variables = _variables(fmu_dir / f"{plain}.fmu")
    assert root.get("guid") != plain_root.get("guid")
    model = "CoSimulation"
    assert root.find(model).get("modelIdentifier") == plain  # type: ignore[union-attr]
    assert variables.keys() == plain_variables.keys()
    for name, sv in variables.items():
        other = plain_variables[name]
        assert sv.attrib == other.attrib, name
        (typed,), (plain_typed,) = list(sv), list(other)
        if name in bound:
            assert float(str(typed.get("start"))) == float(bound[name]), name
            assert {k: v for k, v in typed.attrib.items() if k != "start"} == \
                {k: v for k, v in plain_typed.attrib.items() if k != "start"}, name
        else:
            assert typed.attrib == plain_typed.attrib, name
    with zipfile.ZipFile(fmu) as z, zipfile.ZipFile(fmu_dir / f"{plain}.fmu") as zp:
        files, plain_files = set(z.namelist()), set(zp.namelist())
        script = f"resources/{plain}_AerodamageGustPlate.py"
        assert files == plain_files | {script}
        same = plain_files - {"modelDescription.xml", "resources/slavemodule.txt"}
        assert all(z.read(n) == zp.read(n) for n in same)
        assert z.read("resources/slavemodule.txt").decode().strip() == Path(script).stem
    inst = fmu_instance(fmu)
    assert inst.initialize() == 0
    assert {name: inst.get(name) for name in bound} == bound


def test_ssp_fmus_keep_their_start_values_after_reset(fmu_dir: Path, tmp_path: Path,
                                                      fmu_instance: Any) -> None:
    fmu = _ssp_fmus(fmu_dir / "AerodamageGustPlate.ssp", tmp_path)["plate"]
    inst = fmu_instance(fmu)
    assert inst.initialize(**{"gust.amplitude": 0.003}) == 0
    assert inst.get("gust.amplitude") == 0.003
    inst.fmu.reset()
    assert inst.initialize() == 0
    assert inst.get("gust.amplitude") == PLATE["gust.amplitude"]


def test_system_gust_reproduces_the_paper_forcing(plate_fmu: Path, fmu_instance: Any) -> None:
    """velocity_amplitude = 0.004 U at 120 rad/s, U the plate's flow speed at lambda = 18."""
    p = fmu_instance(plate_fmu)
    assert p.initialize(**SMALL) == 0
    q = p.get("q_inf")
    rho_inf = (p.get("aero.mu_over_mach") * p.get("aero.mach") * p.get("material.rho")
               * 4 * p.get("layup.ply_thickness") / p.get("geometry.chord"))
    u = math.sqrt(2.0 * q / rho_inf)
    assert GUST["U"] == pytest.approx(u, rel=1e-6)
    assert GUST["velocity_amplitude"] == pytest.approx(0.004 * u, rel=1e-6)
    assert GUST["velocity_frequency"] == pytest.approx(120.0 / (2 * math.pi), rel=1e-12)
    assert p.get("gust.omega") == 120.0 and p.get("layup.angles_deg") == "0/90/90/0"


def test_fmpy_ssp_runs_the_bound_system_without_being_given_the_bindings(
        fmu_dir: Path, gust_fmu: Path, plate_fmu: Path, fmu_instance: Any) -> None:
    """fmpy.ssp ignores the SSD's parameter bindings: given only the small mesh, it runs the
    bound system (the plain FMUs with the bound values) -- the SSP's FMUs start with them."""
    from fmpy.ssp.simulation import simulate_ssp
    from fmpy.ssp.ssd import Parameter, ParameterSet

    ssp = fmu_dir / "AerodamageGustPlate.ssp"
    mesh = {k: v for k, v in SMALL.items() if k not in PLATE}
    pset = ParameterSet(name="test", parameters=[
        Parameter(name=f"plate.{name}", type="Integer" if isinstance(v, int) else "Real",
                  value=v) for name, v in mesh.items()])
    res = simulate_ssp(str(ssp), stop_time=N * DT - DT / 2, step_size=DT, parameter_set=pset)
    assert len(res) == N
    got = np.array([res[f"plate.{n}"] for n in RECORDED]).T
    # fmpy.ssp starts its connectors at 0: the same first input, the gust is 0 at t = 0
    ref = fmpy_reference(fmu_instance, gust_fmu, plate_fmu, GUST, {**PLATE, **SMALL})
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=0)


def test_system_gust_is_zero_at_the_start(gust_fmu: Path, fmu_instance: Any) -> None:
    """The system's gust outputs are exactly 0 at t = 0, so an importer that starts the
    connections at 0 (fmpy.ssp) gives the plate's first step the same input as one that
    passes the initial outputs (libcosim, Ecos); with Dryden turbulence they would not be."""
    g = fmu_instance(gust_fmu, "gust")
    assert g.initialize(**GUST) == 0
    assert (g.get("gust_velocity"), g.get("gust_pressure")) == (0.0, 0.0)
    turbulent = fmu_instance(gust_fmu, "turbulent")
    assert turbulent.initialize(**{**GUST, "sigma_w": 0.5}) == 0
    assert turbulent.get("gust_velocity") != 0.0


def test_ssp_runs_under_libcosim(cosim: Any, fmu_dir: Path, tmp_path: Path, gust_fmu: Path,
                                 plate_fmu: Path, fmu_instance: Any) -> None:
    # a copy whose plate binds the small mesh (the file in models/ runs the paper's mesh)
    src = fmu_dir / "AerodamageGustPlate.ssp"
    ssp = tmp_path / "small.ssp"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(ssp, "w") as zout:
        for info in zin.infolist():
            data = zin.read(info)
            if info.filename == "SystemStructure.ssd":
                data = _bind_small_plate(data)
            zout.writestr(info, data)
    ex = cosim.Execution.from_ssp_file(str(ssp), step_size=int(round(DT * NS)))
    result = _record(cosim, ex)
    ref = fmpy_reference(fmu_instance, gust_fmu, plate_fmu, GUST, SMALL)
    np.testing.assert_allclose(result, ref, rtol=1e-9, atol=0)


def _bind_small_plate(ssd: bytes) -> bytes:
    ns = {"ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
          "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
          "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon"}
    for prefix, uri in ns.items():
        ET.register_namespace(prefix, uri)
    root = ET.fromstring(ssd)
    plate = root.find(".//ssd:Component[@name='plate']", ns)
    assert plate is not None
    plist = plate.find("ssd:ParameterBindings/ssd:ParameterBinding/ssd:ParameterValues/"
                       "ssv:ParameterSet/ssv:Parameters", ns)
    if plist is None:
        bindings = ET.SubElement(plate, f"{{{ns['ssd']}}}ParameterBindings")
        binding = ET.SubElement(bindings, f"{{{ns['ssd']}}}ParameterBinding")
        values = ET.SubElement(binding, f"{{{ns['ssd']}}}ParameterValues")
        pset = ET.SubElement(values, f"{{{ns['ssv']}}}ParameterSet", {"version": "1.0",
                                                                      "name": "small"})
        plist = ET.SubElement(pset, f"{{{ns['ssv']}}}Parameters")
    for par in list(plist):
        if par.get("name") in SMALL:
            plist.remove(par)
    for name, value in SMALL.items():
        par = ET.SubElement(plist, f"{{{ns['ssv']}}}Parameter", {"name": name})
        kind = "Integer" if isinstance(value, int) else "Real"
        ET.SubElement(par, f"{{{ns['ssv']}}}{kind}", {"value": str(value)})
    return ET.tostring(root, encoding="utf-8", xml_declaration=True)
