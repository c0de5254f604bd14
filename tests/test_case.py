"""Case files: presets load, and every kind of bad input gets a one-line error naming the key."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from aerodamage.case import schema
from aerodamage.case.loader import CaseError, case_from_dict, load_case, preset_names
from aerodamage.checks import InvalidValueError

MODELS = (Path(__file__).resolve().parent.parent / "src" / "aerodamage" / "case"
          / "presets")


def _preset_dict(name: str = "paper-cantilever") -> dict:
    return tomllib.loads((MODELS / f"{name}.toml").read_text())


def test_presets_are_found_and_load() -> None:
    names = preset_names()
    for name in ("paper-cantilever", "panel2d-ss", "panel2d-cc", "square-ssss", "square-cccc"):
        assert name in names
        case = load_case(name)
        assert case.name == name


def test_paper_cantilever_preset_matches_the_paper() -> None:
    case = load_case("paper-cantilever")
    assert case.layup.angles_deg == (0.0, 90.0, 90.0, 0.0)
    # 0.00544 in per ply (paper, "Results")
    assert case.layup.ply_thickness == pytest.approx((0.00544 * 0.0254,) * 4, rel=1e-12)
    assert case.material.name == "AS4/3502"
    assert case.edge_map == {"x0": "free", "x1": "free", "y0": "clamped", "y1": "free"}


def test_case_file_path_and_unknown_preset(tmp_path: Path) -> None:
    p = tmp_path / "mine.toml"
    p.write_text((MODELS / "panel2d-ss.toml").read_text())
    assert load_case(str(p)).geometry.model == "panel2d"
    with pytest.raises(CaseError, match=r"case: a \.toml file or a preset name \(presets: "
                                          r".*paper-cantilever"):
        load_case("no-such-preset")
    with pytest.raises(CaseError, match=r"case: the path of an existing \.toml file, got"):
        load_case(str(tmp_path / "missing.toml"))
    bad = tmp_path / "bad.toml"
    bad.write_text("[geometry\n")
    with pytest.raises(CaseError, match=r"case: a file of valid TOML"):
        load_case(str(bad))


def _mutate(path: tuple[str, ...], value: object, delete: bool = False) -> dict:
    d = _preset_dict()
    node = d
    for key in path[:-1]:
        node = node[key]
    if delete:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return d


@pytest.mark.parametrize(
    ("path", "value", "delete", "message"),
    [
        (("geometry", "colour"), "red", False, r"geometry\.colour: unknown key"),
        (("bogus",), 1, False, r"bogus: unknown key"),
        (("geometry", "span"), None, True, r"geometry\.span: a number > 0 m \(required\), "
                                                r"got no value"),
        (("aero", "mach"), None, True, r"aero\.mach: a number > 1 \(required\), got no value"),
        (("layup", "ply_thickness"), -1e-4, False, r"layup\.ply_thickness: a number > 0 m"),
        (("layup", "ply_thickness"), 0.0, False, r"layup\.ply_thickness: a number > 0 m, got 0"),
        (("layup", "angles_deg"), "0/90/90/0", False,
         r"layup\.angles_deg: a list of one or more numbers"),
        (("layup", "angles_deg"), [0, "x", 90], False,
         r"angles_deg\[1\]: a number in \[-360, 360\] deg"),
        (("edges", "y0"), "welded", False, "edges\\.y0: one of 'clamped', 'simply_supported'"),
        (("edges", "z0"), "free", False, r"edges\.z0: unknown key"),
        (("aero", "mach"), 0.8, False, r"aero\.mach: a number > 1, got 0\.8"),
        (("mesh", "nx"), 2.5, False, r"mesh\.nx: an integer in \[2, 400\], got 2\.5"),
        (("geometry", "chord"), float("nan"), False, r"geometry\.chord: a number > 0 m, got nan"),
    ],
)
def test_bad_case_values_name_the_key(path, value, delete, message) -> None:
    with pytest.raises(CaseError, match=message):
        case_from_dict(_mutate(path, value, delete))


def test_material_errors() -> None:
    d = _preset_dict()
    d["material"] = {"type": "orthotropic", "E1": 140e9, "E2": 10e9, "nu12": 4.0,
                     "G12": 5e9, "rho": 1500.0}
    with pytest.raises(CaseError, match=r"material\.nu12: a number in \[0, 3\.74166\) "
                                          r"\(below sqrt\(E1/E2\)\)"):
        case_from_dict(d)
    d["material"] = {"type": "isotropic", "E": 70e9, "nu": 0.7, "rho": 2700.0}
    with pytest.raises(CaseError, match=r"material\.nu: a number in \[0, 0\.4999\], got 0\.7"):
        case_from_dict(d)
    d["material"] = {"name": "unobtainium"}
    with pytest.raises(CaseError, match="material\\.name: one of 'AS4/3502'"):
        case_from_dict(d)
    d["material"] = {"type": "isotropic", "E": 70e9, "nu": 0.3, "rho": 2700.0, "E1": 1.0}
    with pytest.raises(CaseError, match=r"material\.E1: not used by material\.type"):
        case_from_dict(d)


def test_all_free_edges_rejected() -> None:
    d = _preset_dict()
    d["edges"] = {"x0": "free", "x1": "free", "y0": "free", "y1": "free"}
    with pytest.raises(CaseError, match=r"edges: at least one edge 'clamped' or "
                                          r"'simply_supported'"):
        case_from_dict(d)


def test_panel_rejects_plate_only_keys() -> None:
    d = _preset_dict("panel2d-ss")
    d["edges"]["y0"] = "clamped"
    with pytest.raises(CaseError, match="edges\\.y0: not used by geometry\\.model = 'panel2d'"):
        case_from_dict(d)
    d = _preset_dict("panel2d-ss")
    d["geometry"]["span"] = 1.0
    with pytest.raises(CaseError, match=r"geometry\.span: not used"):
        case_from_dict(d)


# ------------------------------------------------------------------ every key of the schema
AS4 = {"type": "orthotropic", "name": "AS4-copy", "E1": 127.6e9, "E2": 11.3e9, "nu12": 0.3,
       "G12": 6.0e9, "rho": 1578.0}
ALUMINIUM = {"type": "isotropic", "name": "aluminium", "E": 70e9, "nu": 0.3, "rho": 2700.0}


def _base_for(row: schema.Key) -> dict:
    """A valid case file in which ``row`` is used."""
    d = _preset_dict()
    if row.when is not None and row.when.key == "material.type":
        d["material"] = dict(ALUMINIUM if row.when.values == ("isotropic",) else AS4)
    return d


def _set(d: dict, row: schema.Key, value: object) -> dict:
    (d.setdefault(row.section, {}) if row.section else d)[row.name] = value
    return d


_WRONG_TYPE = {"str": 1, "bool": "yes", "choice": "no-such-choice", "float": "x", "int": "x",
               "floats": "x", "float|floats": "x"}
TOML_KEYS = [k for k in schema.CASE_KEYS if k.fmu != "only"]


@pytest.mark.parametrize("row", TOML_KEYS, ids=lambda k: k.path)
def test_a_value_of_the_wrong_type_names_the_key(row: schema.Key) -> None:
    with pytest.raises(CaseError) as info:
        case_from_dict(_set(_base_for(row), row, _WRONG_TYPE[row.type]))
    assert str(info.value).startswith(f"{row.path}: "), info.value
    assert ", got " in str(info.value)
    assert info.value.key == row.path


@pytest.mark.parametrize("row", [k for k in TOML_KEYS if k.lo is not None or k.hi is not None],
                         ids=lambda k: k.path)
def test_a_value_out_of_range_names_the_key_and_the_limit(row: schema.Key) -> None:
    bad = row.lo - 1.0 if row.lo is not None else row.hi + 1.0  # type: ignore[operator]
    if row.type == "int":
        bad = int(bad)
    value = [bad] * 4 if row.type == "floats" else bad
    with pytest.raises(CaseError) as info:
        case_from_dict(_set(_base_for(row), row, value))
    text = str(info.value)
    assert text.startswith(row.path), text
    limit = row.lo if row.lo is not None else row.hi
    assert f"{limit:g}" in text, text


@pytest.mark.parametrize("row", [k for k in TOML_KEYS if k.default is schema.REQUIRED],
                         ids=lambda k: k.path)
def test_a_missing_required_key_is_named(row: schema.Key) -> None:
    d = _base_for(row)
    d[row.section].pop(row.name, None)
    with pytest.raises(CaseError, match=rf"^{row.path}: .*\(required\), got no value$"):
        case_from_dict(d)


def test_case_error_is_the_policy_error() -> None:
    assert issubclass(CaseError, InvalidValueError)
    with pytest.raises(InvalidValueError):
        case_from_dict(_mutate(("aero", "mach"), 0.5))


def test_defaults_come_from_the_table() -> None:
    case = load_case("paper-cantilever")  # no [damage], no [gust], no flow angle
    assert case.aero.flow_angle_deg == schema.key("aero.flow_angle_deg").default
    assert case.aero.damping_form == schema.key("aero.damping_form").default
    assert case.gust.omega == schema.key("gust.omega").default
    assert case.gust.amplitude == 0.004  # the paper's G_A
    assert case.damage_law.n == schema.key("damage.n").default
    assert case.damage_law.xi_sat == schema.key("damage.xi_sat").default
    assert case.mesh.n_modes_dynamics == 16
    d = _preset_dict()
    d["mesh"]["n_modes"] = 8
    assert case_from_dict(d).mesh.n_modes_dynamics == 8  # min(16, n_modes)


def test_cross_key_rules() -> None:
    d = _preset_dict()
    d["damage"] = {"xi_uniform": 0.9}
    with pytest.raises(CaseError, match=r"^damage\.xi_uniform: a number in \[0, 0\.783\d*\) "
                                        r"\(below the xi limit of AS4/3502\), got 0\.9$"):
        case_from_dict(d)
    d["damage"] = {"xi_sat": 0.8}
    with pytest.raises(CaseError, match=r"^damage\.xi_sat: a number in \(0, 0\.783\d*\) "):
        case_from_dict(d)
    d["damage"] = {"k": 1e-20, "rate": 1e-5}
    with pytest.raises(CaseError, match=r"^damage\.k: not together with damage\.rate"):
        case_from_dict(d)
    d["damage"] = {"threshold": 30e6}
    with pytest.raises(CaseError, match=r"^damage\.reference_stress: a number > 3e\+07 Pa"):
        case_from_dict(d)
    d = _preset_dict()
    del d["mesh"]["ny"]
    with pytest.raises(CaseError, match=r"^mesh\.ny: an integer in \[2, 400\] \(required for "
                                        r"a plate\), got no value$"):
        case_from_dict(d)
    d["mesh"]["ny"] = 1
    with pytest.raises(CaseError, match=r"^mesh\.ny: an integer in \[2, 400\] for a plate"):
        case_from_dict(d)
    d = _preset_dict("panel2d-ss")
    d["aero"]["flow_angle_deg"] = 10.0
    with pytest.raises(CaseError, match=r"^aero\.flow_angle_deg: 0 for geometry\.model"):
        case_from_dict(d)
    d = _preset_dict()
    d["layup"]["ply_thickness"] = [1e-4, 1e-4]
    with pytest.raises(CaseError, match=r"^layup\.ply_thickness: one value, or a list of one "
                                        r"per ply \(4\)"):
        case_from_dict(d)


def test_damage_k_replaces_the_calibration() -> None:
    law = load_case("paper-cantilever").damage_law
    d = _preset_dict()
    d["damage"] = {"k": law.k}
    assert case_from_dict(d).damage_law == law


def test_with_uniform_damage_checks_the_lamina_limit() -> None:
    case = load_case("paper-cantilever")
    assert case.with_uniform_damage(0.167).xi_uniform == 0.167
    with pytest.raises(CaseError, match=r"^damage\.xi_uniform: a number in \[0, 0\.783\d*\) "):
        case.with_uniform_damage(0.9)
    with pytest.raises(CaseError, match=r"^damage\.xi_uniform: "):
        case.with_uniform_damage(-0.1)


def test_unknown_and_malformed_tables() -> None:
    d = _preset_dict()
    d["aero"] = "fast"
    with pytest.raises(CaseError, match=r"^aero: a table \[aero\], got 'fast'$"):
        case_from_dict(d)
    del d["aero"]
    with pytest.raises(CaseError, match=r"^aero: a table \[aero\] \(required\), got no value$"):
        case_from_dict(d)


def test_derived_quantities_of_the_papers_case() -> None:
    """Eqs. 4-6 against the case's own numbers: D_R = E2 h^3, mu = rho_inf a / (rho h),
    lambda_bar <-> q, U = sqrt(2 q / rho_inf)."""
    case = load_case("paper-cantilever")
    h = 4 * 0.00544 * 0.0254
    assert case.reference_stiffness == pytest.approx(case.material.E2 * h**3, rel=1e-12)
    assert case.mass_ratio == pytest.approx(0.0058 * 3.0, rel=1e-15)
    assert case.air_density * 0.1524 / (case.material.rho * h) == pytest.approx(
        case.mass_ratio, rel=1e-12)
    q = case.q_of_lambda(18.0)
    assert case.lambda_of_q(q) == pytest.approx(18.0, rel=1e-14)
    assert 0.5 * case.air_density * case.flow_speed(q) ** 2 == pytest.approx(q, rel=1e-12)
    assert load_case("panel2d-ss").flow_speed(1.0) == float("inf")  # mu/M = 0: no air
