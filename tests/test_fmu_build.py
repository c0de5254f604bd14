"""The built FMUs: validation, model description content, reproducible builds."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import pytest

ROOT = Path(__file__).resolve().parent.parent

PLATE_OUTPUTS = {"tip_displacement", "tip_twist", "midpoint_stress", "max_sigma2", "xi_max",
                 "xi_mean", "lambda_bar", "lambda_fl", "q_flutter", "flutter_margin", "cycles",
                 "failed", "failure_mode"}
PLATE_INPUTS = {"q_inf", "gust_velocity", "gust_pressure"}


def _md(fmu: Path) -> ET.Element:
    with zipfile.ZipFile(fmu) as z:
        return ET.fromstring(z.read("modelDescription.xml"))


@pytest.mark.parametrize("which", ["plate_fmu", "gust_fmu"])
def test_fmpy_validation_reports_no_problem(which: str, request: pytest.FixtureRequest) -> None:
    from fmpy.validation import validate_fmu

    fmu = request.getfixturevalue(which)
    assert validate_fmu(str(fmu)) == []


@pytest.mark.parametrize("which", ["plate_fmu", "gust_fmu"])
def test_fmutool_check_passes(which: str, request: pytest.FixtureRequest) -> None:
    exe = shutil.which("fmutool") or shutil.which("fmutool", path=str(Path(sys.executable).parent))
    if exe is None:
        pytest.skip("fmu-manipulation-toolbox (fmutool) is not installed")
    fmu = request.getfixturevalue(which)
    res = subprocess.run([exe, "-input", str(fmu), "-check"], capture_output=True, text=True,
                         timeout=300, check=False)
    text = res.stdout + res.stderr
    assert res.returncode == 0, text
    assert "No semantic error" in text, text
    assert not [ln for ln in text.splitlines() if ln.lstrip().startswith(("ERROR", "WARNING"))]


def test_plate_model_description(plate_fmu: Path) -> None:
    from fmpy import read_model_description

    md = read_model_description(str(plate_fmu))
    by_name = {v.name: v for v in md.modelVariables}
    assert {v.name for v in md.modelVariables if v.causality == "output"} == PLATE_OUTPUTS
    assert {v.name for v in md.modelVariables if v.causality == "input"} == PLATE_INPUTS
    params = {v.name for v in md.modelVariables if v.causality == "parameter"}
    for name in ("geometry.model", "geometry.chord", "geometry.span", "layup.angles_deg",
                 "layup.ply_thickness", "material.type", "material.name", "material.E1",
                 "material.E2", "material.nu12", "material.G12", "material.rho", "material.C3",
                 "material.C8", "material.C13", "material.C16", "edges.x0", "edges.x1",
                 "edges.y0", "edges.y1", "aero.mach", "aero.mu_over_mach",
                 "aero.flow_angle_deg", "aero.damping_form", "mesh.nx", "mesh.ny",
                 "mesh.n_modes", "mesh.n_modes_dynamics", "damage.xi_uniform",
                 "damage.use_k", "damage.k", "damage.n", "damage.rate",
                 "damage.reference_stress", "damage.C_m", "damage.V_L", "damage.alpha_ref",
                 "damage.xi_sat", "damage.threshold", "gust.kind", "gust.amplitude",
                 "gust.omega", "time_scale", "flutter_update_interval", "max_substep",
                 "initial_state"):
        assert name in params, name
    assert all(by_name[p].variability in ("fixed", "tunable") for p in params)
    assert by_name["q_inf"].unit == "Pa" and float(by_name["q_inf"].min) == 0.0
    assert by_name["gust_velocity"].unit == "m/s"
    assert by_name["tip_twist"].unit == "rad"
    assert by_name["layup.angles_deg"].start == "0/90/90/0"
    assert by_name["failed"].type == "Boolean" and by_name["failed"].variability == "discrete"
    assert {u.name for u in md.unitDefinitions} >= {"Pa", "m", "m/s", "rad", "s", "1"}
    initial = {u.variable.name for u in md.initialUnknowns}
    assert initial == PLATE_OUTPUTS
    assert all(u.dependencies == [] for u in md.outputs)
    assert md.defaultExperiment is not None and md.defaultExperiment.stopTime is not None
    cs = md.coSimulation
    assert cs.canGetAndSetFMUstate and cs.canSerializeFMUstate
    # every description of a parameter or input says what it is
    assert all(v.description for v in md.modelVariables)


def _number(text: str | None, fmi_type: str) -> float | int | None:
    if text is None:
        return None
    return int(text) if fmi_type == "Integer" else float(text)


def test_plate_parameters_are_the_case_schema(plate_fmu: Path) -> None:
    """The parameters are the rows of aerodamage.case.schema, in order, each with its FMI
    type, unit, min, max and description, and the start values of the bundled preset
    paper-cantilever (the case file's values, parsed independently of the FMU)."""
    from fmpy import read_model_description

    from aerodamage.case import schema
    from aerodamage.case.loader import load_case

    md = read_model_description(str(plate_fmu))
    params = [v for v in md.modelVariables if v.causality == "parameter"]
    assert [v.name for v in params] == [k.path for k in schema.FMU_PARAMETERS]
    assert len(params) == 58  # 48 + the 10 keys of [failure] (issue 11)
    starts = schema.fmu_parameter_starts(load_case("paper-cantilever"))
    for v in params:
        row = schema.key(v.name)
        assert v.type == row.fmi_type, v.name
        assert v.unit == row.fmi_unit, v.name
        assert _number(v.min, v.type) == row.fmi_min, v.name
        assert _number(v.max, v.type) == row.fmi_max, v.name
        assert v.description.startswith(row.description), v.name
        start = starts[v.name]
        if v.type == "Boolean":
            assert v.start == ("true" if start else "false"), v.name
        elif v.type == "String":
            assert v.start == start, v.name
        else:
            assert _number(v.start, v.type) == start, v.name
    units = {u.name for u in md.unitDefinitions}
    assert {k.fmi_unit for k in schema.FMU_PARAMETERS} - {None} <= units
    # independent facts of the paper's case (a preset lamina, the rate calibration)
    by_name = {v.name: v.start for v in params}
    assert by_name["material.type"] == "preset" and by_name["damage.use_k"] == "false"
    assert by_name["mesh.nx"] == "10" and by_name["aero.mach"] == "3.0"


def test_plate_bundles_resources(plate_fmu: Path) -> None:
    with zipfile.ZipFile(plate_fmu) as z:
        names = set(z.namelist())
        req = z.read("resources/requirements.txt").decode()
        suffix = _suffix(names, "fmi_support")
        shim = z.read(f"resources/DamagedCompositePlate_{suffix}.py").decode()
        assert z.read("resources/slavemodule.txt").decode().strip() == \
            f"DamagedCompositePlate_{suffix}"
    assert f"resources/DamagedCompositePlate_model_{suffix}.py" in names
    assert f"resources/aerodamage_{suffix}/__init__.py" in names
    assert f"resources/aerodamage_{suffix}/analysis/evolution.py" in names
    assert "resources/presets/paper-cantilever.toml" in names
    assert not [n for n in names if n.startswith(("resources/aerodamage/",
                                                  "resources/fmi_support.py"))]
    assert not [n for n in names if "__pycache__" in n or n.endswith(".pyc")]
    assert "numpy" in req and "scipy" in req
    # the slave script is the shim: the balancing line first, then the bundled class
    lines = shim.splitlines()
    assert lines[0].startswith("import ctypes; ctypes.pythonapi.Py_IncRef("
                               "ctypes.py_object(globals()))")
    assert lines[-1] == \
        f"from DamagedCompositePlate_model_{suffix} import DamagedCompositePlate"


def _suffix(names: set[str], module: str) -> str:
    """The build suffix of ``resources/<module>_<suffix>.py`` among ``names``."""
    found = {m.group(1) for n in names
             if (m := re.fullmatch(rf"resources/{module}_([0-9a-f]{{10}})\.py", n))}
    assert len(found) == 1, found
    return found.pop()


def test_builds_of_other_sources_bundle_other_module_names(fmu_dir: Path) -> None:
    """The plate and the gust generator bundle fmi_support and their slave scripts under
    different names (each build's modules are named after a hash of its content), and
    nothing under a plain name a host or another FMU could have imported."""
    suffixes = []
    for name in ("DamagedCompositePlate", "AerodamageGustGenerator"):
        with zipfile.ZipFile(fmu_dir / f"{name}.fmu") as z:
            names = set(z.namelist())
        suffixes.append(_suffix(names, "fmi_support"))
        assert _suffix(names, name) == suffixes[-1]
    assert suffixes[0] != suffixes[1]


def test_unit_definitions_precede_log_categories(plate_fmu: Path) -> None:
    tags = [c.tag for c in _md(plate_fmu)]
    assert tags.index("CoSimulation") + 1 == tags.index("UnitDefinitions")
    assert "generationDateAndTime" not in _md(plate_fmu).attrib


def test_rebuild_is_reproducible(fmu_dir: Path, tmp_path: Path) -> None:
    """Unchanged sources give the same GUID and a byte-identical modelDescription.xml."""
    res = subprocess.run([sys.executable, str(ROOT / "build_fmu.py"), "--out", str(tmp_path),
                          "--no-fmutool"], capture_output=True, text=True, timeout=600,
                         check=False)
    assert res.returncode == 0, res.stdout + res.stderr
    for name in ("DamagedCompositePlate", "AerodamageGustGenerator"):
        with zipfile.ZipFile(fmu_dir / f"{name}.fmu") as a, \
                zipfile.ZipFile(tmp_path / f"{name}.fmu") as b:
            assert a.read("modelDescription.xml") == b.read("modelDescription.xml")
        assert (fmu_dir / f"{name}.fmu").read_bytes() == (tmp_path / f"{name}.fmu").read_bytes()


def test_guid_depends_on_content(fmu_dir: Path, tmp_path: Path) -> None:
    """A change in a bundled file changes the GUID."""
    sys.path.insert(0, str(ROOT))
    try:
        import build_fmu
    finally:
        sys.path.remove(str(ROOT))
    fmu = tmp_path / "copy.fmu"
    with zipfile.ZipFile(fmu_dir / "AerodamageGustGenerator.fmu") as src, \
            zipfile.ZipFile(fmu, "w") as dst:
        for info in src.infolist():
            data = src.read(info)
            if info.filename == "resources/requirements.txt":
                data += b"# changed\n"
            dst.writestr(info, data)
    guid = build_fmu.make_reproducible(fmu)
    assert guid != _md(fmu_dir / "AerodamageGustGenerator.fmu").get("guid")
    assert guid == _md(fmu).get("guid")


def test_system_gust_is_the_papers_gust_at_the_preset_flow_speed() -> None:
    """The SSP system's gust generator makes the paper's G_A = 0.004 sin(120 t) as a
    downwash angle at the flow speed of paper-cantilever at lambda_bar = 18."""
    import math

    from aerodamage.case.loader import load_case

    sys.path.insert(0, str(ROOT))
    try:
        import build_fmu
    finally:
        sys.path.remove(str(ROOT))
    case = load_case("paper-cantilever")
    u = case.flow_speed(case.q_of_lambda(18.0))
    components = {name: params for name, _, params in build_fmu.SYSTEM_COMPONENTS}
    gust = components["gust"]
    assert gust["U"] == pytest.approx(u, rel=1e-6)
    assert gust["velocity_amplitude"] == pytest.approx(0.004 * u, rel=1e-6)
    assert gust["velocity_frequency"] == pytest.approx(120.0 / (2 * math.pi), rel=1e-12)
    assert components["plate"] == {"gust.amplitude": 0.0}  # the plate's own gust is off
