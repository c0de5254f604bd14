"""The case schema (aerodamage.case.schema): the README's table is the table, the FMU's
parameter values describe a case exactly (round trips for every preset), every FMU
parameter is checked with the case file's messages, the simulator settings' defaults are
SimulatorSettings()'s."""

from __future__ import annotations

import dataclasses
import math
import re
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

from aerodamage.case import schema
from aerodamage.case.case import Case
from aerodamage.case.loader import case_from_dict, load_case, preset_names, preset_path
from aerodamage.checks import InvalidValueError
from aerodamage.kernels.materials import get_material

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"


def _fmu_values(case: Case) -> dict[str, Any]:
    """A full set of FMU parameter values for ``case`` (the table's fallbacks for the
    parameters the case does not set)."""
    starts = {k.path: k.fmu_fallback for k in schema.FMU_PARAMETERS}
    starts.update(schema.fmu_start_values(case))
    return starts


def _same_case(a: Case, b: Case) -> None:
    """Equal except for the name and description (not FMU parameters)."""
    assert dataclasses.replace(a, name="", description="") == dataclasses.replace(
        b, name="", description="")


# ------------------------------------------------------------------------------ README
def _readme_section() -> str:
    text = README.read_text(encoding="utf-8")
    return text.split("## Case files (TOML, SI units)", 1)[1].split("\n## ", 1)[0]


def test_readme_table_is_the_schema() -> None:
    text = README.read_text(encoding="utf-8")
    assert schema.README_BEGIN in _readme_section()
    assert schema.readme_with_table(text) == text, (
        "the README's table of case keys is out of date: run "
        "`python -m aerodamage.case.schema --readme README.md`")


def test_readme_example_is_a_valid_case_file() -> None:
    block = re.search(r"```toml\n(.*?)```", _readme_section(), re.S)
    assert block is not None
    case = case_from_dict(tomllib.loads(block.group(1)))
    assert case.name == "my-plate"
    assert case.damage_law == load_case("paper-cantilever").damage_law


def test_every_case_file_key_is_in_the_table_once() -> None:
    table = schema.markdown_table().splitlines()[2:]
    keys = [line.split("|")[1].strip().strip("`") for line in table]
    assert keys == [k.path for k in schema.CASE_KEYS if k.fmu != "only"]
    assert len(set(keys)) == len(keys)


def test_module_prints_the_table() -> None:
    res = subprocess.run([sys.executable, "-m", "aerodamage.case.schema"],
                         capture_output=True, text=True, timeout=60, check=True)
    assert res.stdout == schema.markdown_table()


def test_readme_rewrite(tmp_path: Path) -> None:
    f = tmp_path / "R.md"
    f.write_text(f"intro\n{schema.README_BEGIN}\nold table\n{schema.README_END}\nrest\n")
    assert schema.main(["--readme", str(f)]) == 0
    assert f.read_text() == (f"intro\n{schema.README_BEGIN}\n{schema.markdown_table()}"
                             f"{schema.README_END}\nrest\n")
    with pytest.raises(ValueError, match="no lines"):
        schema.readme_with_table("no markers")


# ------------------------------------------------------------------------------ settings
def test_simulator_settings_rows_are_simulator_settings() -> None:
    from aerodamage.analysis.simulator import SimulatorSettings

    default = SimulatorSettings()
    rows = {k.name: k for k in schema.SIMULATOR_SETTINGS}
    assert rows["time_scale"].default == default.time_scale
    assert rows["flutter_update_interval"].default == default.flutter_update_interval
    assert rows["initial_state"].default == default.initial_state
    assert default.max_substep is None and rows["max_substep"].default == 0.0  # 0: automatic
    assert SimulatorSettings(**schema.fmu_settings({k: r.default for k, r in rows.items()})) \
        == default
    # the same ranges: below the lower end rejected by both, at (just above) it accepted by
    # both; max_substep: 0 (automatic) or >= its floor, which bounds the cost of a step
    floors = {"time_scale": 0.0, "flutter_update_interval": schema.FLUTTER_UPDATE_INTERVAL_MIN,
              "max_substep": schema.MAX_SUBSTEP_MIN}
    for name, lo in floors.items():
        row = rows[name]
        below, ok = (0.0, 1e-9) if name == "time_scale" else (0.5 * lo, lo)
        with pytest.raises(InvalidValueError, match=rf"^{name}: a number "):
            SimulatorSettings(**{name: below})
        assert getattr(SimulatorSettings(**{name: ok}), name) == row.check(ok)
    with pytest.raises(InvalidValueError, match=r"^time_scale: "):
        rows["time_scale"].check(0.0)
    with pytest.raises(InvalidValueError, match=r"^flutter_update_interval: "):
        rows["flutter_update_interval"].check(0.5e-3)
    values = {k: r.default for k, r in rows.items()}
    with pytest.raises(InvalidValueError, match=r"^max_substep: 0 \(automatic\) or a number "):
        schema.fmu_settings({**values, "max_substep": 1e-9})


# ------------------------------------------------------------------------------ FMU values
@pytest.mark.parametrize("name", preset_names())
def test_fmu_values_round_trip_to_the_same_case(name: str) -> None:
    case = load_case(name)
    back = case_from_dict(schema.fmu_case_dict(_fmu_values(case)))
    _same_case(back, case)


def test_fmu_start_values_of_the_papers_case() -> None:
    case = load_case("paper-cantilever")
    v = schema.fmu_start_values(case)
    assert v["layup.angles_deg"] == "0/90/90/0"
    assert v["layup.ply_thickness"] == 0.00544 * 0.0254
    assert v["material.type"] == "preset" and v["material.name"] == "AS4/3502"
    assert v["material.E2"] == get_material("AS4/3502").E2
    assert v["damage.use_k"] is False
    assert v["damage.rate"] == 1e-5 and v["damage.reference_stress"] == 20e6
    assert v["edges.y0"] == "clamped" and v["gust.amplitude"] == 0.004
    assert set(v) <= {k.path for k in schema.FMU_PARAMETERS}
    assert not set(v) & {k.path for k in schema.SIMULATOR_SETTINGS}


def test_fmu_start_values_of_a_sample() -> None:
    """A scattered lamina is orthotropic, a scaled damage law is given by its k, an angle
    that %g would round is written in full: all still the same case."""
    case = load_case("paper-cantilever")
    lam = dataclasses.replace(case.material, E2=case.material.E2 * 1.0123456789)
    layup = dataclasses.replace(case.layup, angles_deg=(1 / 3, 90.0, 90.0, 1 / 3))
    sample = dataclasses.replace(case, material=lam, layup=layup,
                                 damage_law=case.damage_law.scaled(1.7))
    v = schema.fmu_start_values(sample)
    assert v["material.type"] == "orthotropic" and v["damage.use_k"] is True
    assert v["layup.angles_deg"].split("/")[0] == repr(1 / 3)
    _same_case(case_from_dict(schema.fmu_case_dict(_fmu_values(sample))), sample)


def test_what_the_fmu_cannot_take() -> None:
    case = load_case("paper-cantilever")
    plies = dataclasses.replace(case.layup, ply_thickness=(1e-4, 2e-4, 2e-4, 1e-4))
    with pytest.raises(InvalidValueError, match=r"^layup\.ply_thickness: one value for all"):
        schema.fmu_start_values(dataclasses.replace(case, layup=plies))
    gust = dataclasses.replace(case.gust, history=tuple(math.sin(k) for k in range(8)))
    with pytest.raises(InvalidValueError, match=r"^gust\.history: none"):
        schema.fmu_start_values(dataclasses.replace(case, gust=gust))


def test_list_text_form() -> None:
    assert schema.parse_list("k", "[0/90]s") == [0.0, 90.0, 90.0, 0.0]
    assert schema.parse_list("k", "0, 45, -45") == [0.0, 45.0, -45.0]
    for values in ([0.0, 90.0], [1 / 3, -1e-300, 33.333333333333336]):
        assert schema.parse_list("k", schema.format_list(values)) == values
    with pytest.raises(InvalidValueError, match=r"^layup\.angles_deg: numbers separated by"):
        schema.parse_list("layup.angles_deg", "0/ninety")


# ------------------------------------------------------------------------------ FMU checks
def _bad_fmu_value(row: schema.Key) -> Any:
    if row.choices:
        return "no-such-choice"
    if row.fmu == "joined":
        return "x/y"
    if row.lo is not None:
        return row.lo - 1 if row.fmi_type == "Integer" else row.lo - 1.0
    if row.hi is not None:
        return row.hi + 1.0
    return math.nan


@pytest.mark.parametrize("row", [k for k in schema.FMU_PARAMETERS
                                 if k.fmi_type in ("Real", "Integer") or k.choices
                                 or k.fmu == "joined"], ids=lambda k: k.path)
def test_every_fmu_parameter_is_checked_by_name(row: schema.Key) -> None:
    """Each parameter, used by the preset's case or not, is checked with the case file's
    message: ``<name>: <what is allowed>, got <value>``."""
    values = _fmu_values(load_case("paper-cantilever"))
    values[row.path] = _bad_fmu_value(row)
    with pytest.raises(InvalidValueError) as info:
        schema.fmu_case_dict(values)
    assert info.value.key == row.path
    assert str(info.value).startswith(f"{row.path}: ") and ", got " in str(info.value)


def test_fmu_cross_key_rules_name_the_parameter() -> None:
    values = _fmu_values(load_case("paper-cantilever"))
    with pytest.raises(InvalidValueError, match=r"^damage\.xi_uniform: a number in \[0, "
                                                r"0\.783\d*\) \(below the xi limit"):
        case_from_dict(schema.fmu_case_dict({**values, "damage.xi_uniform": 0.9}))
    with pytest.raises(InvalidValueError, match=r"^mesh\.ny: an integer in \[2, 400\]"):
        case_from_dict(schema.fmu_case_dict({**values, "mesh.ny": 1}))
    with pytest.raises(InvalidValueError, match=r"^material\.nu12: "):
        case_from_dict(schema.fmu_case_dict({**values, "material.type": "orthotropic",
                                             "material.nu12": 4.0}))


# ------------------------------------------------------------------------------ the slave
@pytest.fixture(scope="module")
def slave_class(plate_slave_module: ModuleType) -> type:
    """fmu_src/DamagedCompositePlate.py's slave class (imported, not built)."""
    return plate_slave_module.DamagedCompositePlate  # type: ignore[no-any-return]


@pytest.fixture
def slave(slave_class: type, tmp_path: Path) -> Any:
    presets = tmp_path / "presets"
    presets.mkdir()
    shutil.copyfile(preset_path("paper-cantilever"), presets / "paper-cantilever.toml")
    return slave_class(instance_name="schema-test", resources=str(tmp_path))


def test_slave_declares_the_table(slave: Any) -> None:
    params = [i for i in slave.var_info.values() if i.causality == "parameter"]
    assert [i.name for i in params] == [k.path for k in schema.FMU_PARAMETERS]
    starts = schema.fmu_parameter_starts(load_case("paper-cantilever"))
    for info in params:
        row = schema.key(info.name)
        assert (info.type, info.unit, info.min, info.max) == (
            row.fmi_type, row.fmi_unit, row.fmi_min, row.fmi_max), info.name
        assert slave.values[info.name] == starts[info.name], info.name


@pytest.mark.parametrize("name", preset_names())
def test_slave_case_dict_round_trips(slave: Any, name: str) -> None:
    case = load_case(name)
    slave.values.update(schema.fmu_start_values(case))
    _same_case(case_from_dict(slave.case_dict()), case)
