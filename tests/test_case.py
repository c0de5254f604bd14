"""Case files: presets load, and every kind of bad input gets a one-line error naming the key."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from aerodamage.case.loader import CaseError, case_from_dict, load_case, preset_names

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
    with pytest.raises(CaseError, match="neither a .toml file nor a preset"):
        load_case("no-such-preset")
    with pytest.raises(CaseError, match="no such file"):
        load_case(str(tmp_path / "missing.toml"))
    bad = tmp_path / "bad.toml"
    bad.write_text("[geometry\n")
    with pytest.raises(CaseError, match="not valid TOML"):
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
        (("geometry", "span"), None, True, r"geometry\.span: missing value"),
        (("aero", "mach"), None, True, r"aero\.mach: missing value"),
        (("layup", "ply_thickness"), -1e-4, False, r"layup\.ply_thickness: must be > 0"),
        (("layup", "ply_thickness"), 0.0, False, r"layup\.ply_thickness: must be > 0"),
        (("layup", "angles_deg"), "0/90/90/0", False, r"layup\.angles_deg: must be a non-empty"),
        (("layup", "angles_deg"), [0, "x", 90], False, r"angles_deg\[1\]: expected a number"),
        (("edges", "y0"), "welded", False, r"edges\.y0: must be one of clamped, simply_supported"),
        (("edges", "z0"), "free", False, r"edges\.z0: unknown key"),
        (("aero", "mach"), 0.8, False, r"aero\.mach: must be > 1"),
        (("mesh", "nx"), 2.5, False, r"mesh\.nx: expected an integer"),
        (("geometry", "chord"), float("nan"), False, r"geometry\.chord: must be finite"),
    ],
)
def test_bad_case_values_name_the_key(path, value, delete, message) -> None:
    with pytest.raises(CaseError, match=message):
        case_from_dict(_mutate(path, value, delete))


def test_material_errors() -> None:
    d = _preset_dict()
    d["material"] = {"type": "orthotropic", "E1": 140e9, "E2": 10e9, "nu12": 4.0,
                     "G12": 5e9, "rho": 1500.0}
    with pytest.raises(CaseError, match=r"material\.nu12: must be in \[0, sqrt\(E1/E2\)"):
        case_from_dict(d)
    d["material"] = {"type": "isotropic", "E": 70e9, "nu": 0.7, "rho": 2700.0}
    with pytest.raises(CaseError, match=r"material\.nu: must be <= 0\.4999"):
        case_from_dict(d)
    d["material"] = {"name": "unobtainium"}
    with pytest.raises(CaseError, match=r"material\.name: unknown material"):
        case_from_dict(d)
    d["material"] = {"type": "isotropic", "E": 70e9, "nu": 0.3, "rho": 2700.0, "E1": 1.0}
    with pytest.raises(CaseError, match=r"material\.E1: not used by material\.type"):
        case_from_dict(d)


def test_all_free_edges_rejected() -> None:
    d = _preset_dict()
    d["edges"] = {"x0": "free", "x1": "free", "y0": "free", "y1": "free"}
    with pytest.raises(CaseError, match="at least one edge"):
        case_from_dict(d)


def test_panel_rejects_plate_only_keys() -> None:
    d = _preset_dict("panel2d-ss")
    d["edges"]["y0"] = "clamped"
    with pytest.raises(CaseError, match=r"edges\.y0: not an edge of a panel2d"):
        case_from_dict(d)
    d = _preset_dict("panel2d-ss")
    d["geometry"]["span"] = 1.0
    with pytest.raises(CaseError, match=r"geometry\.span: not used"):
        case_from_dict(d)
