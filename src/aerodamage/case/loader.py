"""TOML case files (or preset names) parsed into a validated :class:`~.case.Case`.

The keys, their types, units, ranges and defaults are those of the table in
:mod:`aerodamage.case.schema`; this module reads a parsed TOML mapping with it and applies
the rules that relate keys (the keys used by each geometry.model and material.type, the
edges of each model, ν12 < sqrt(E1/E2), ξ below the lamina's ξ limit, k or
rate + reference_stress, ...). Every value is checked here, once, so that the physics can
assume valid input. A bad file raises :class:`CaseError` (an
:class:`aerodamage.checks.InvalidValueError`) with the one message style
``<key>: <what is allowed>, got <value>``, the key as ``section.key``; the CLI prints it on
one line and exits 2.

Presets are package data, ``aerodamage/case/presets/<name>.toml`` (found with
:mod:`importlib.resources`, so they work from a wheel as from the source tree); directories
listed in the environment variable ``AERODAMAGE_PRESETS`` are searched first. The FMU passes
its resources directory explicitly.
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Callable, Mapping, Sequence
from importlib import resources
from pathlib import Path
from typing import Any, TypeVar

from ..checks import MISSING, InvalidValueError, allowed_range, fail
from ..kernels.damage import DamageLaw
from ..kernels.failure import FailureCriteria
from ..kernels.gust import Gust
from ..kernels.laminate import Layup
from ..kernels.materials import MATERIALS, STRENGTHS, Lamina, PlyStrengths, isotropic, xi_limit
from . import schema
from .case import Aero, Case, CaseError, Geometry, MeshSpec, check_xi_uniform

__all__ = [
    "Aero",
    "Case",
    "CaseError",
    "Geometry",
    "MeshSpec",
    "case_from_dict",
    "load_case",
    "preset_dirs",
    "preset_names",
    "preset_path",
]

_T = TypeVar("_T")
#: the case-file keys of the fields of ``kernels.damage.DamageLaw`` named differently
_DAMAGE_FIELDS = {"sigma_ref": "threshold", "rate_at_sigma": "rate",
                  "sigma": "reference_stress"}


# --------------------------------------------------------------------------- reading keys
def _table(data: Mapping[str, Any], name: str, *, required: bool = True) -> Mapping[str, Any]:
    """The table ``[name]`` of the file ({} if optional and absent)."""
    if name not in data:
        if required:
            fail(name, f"a table [{name}] (required)", MISSING)
        return {}
    sec = data[name]
    if not isinstance(sec, Mapping):
        fail(name, f"a table [{name}]", sec)
    return sec


def _applies(row: schema.Key, context: Mapping[str, Any]) -> bool:
    return row.when is None or context[row.when.key] in row.when.values


def _check_keys(sec: Mapping[str, Any], section: str, context: Mapping[str, Any]) -> None:
    """Every key of ``sec`` is a key of ``section`` used with the ``context`` (the values
    of geometry.model and material.type)."""
    allowed = schema.toml_keys(section)
    for name, value in sec.items():
        path = f"{section}.{name}" if section else name
        if name not in allowed:
            where = f"[{section}]" if section else "the top level"
            fail(path, f"unknown key (the keys of {where}: {', '.join(allowed)})", value)
        if section == "" and name in schema.SECTIONS:
            continue
        row = schema.key(path)
        if row.when is not None and not _applies(row, context):
            only = " or ".join(repr(v) for v in row.when.values)
            fail(path, f"not used by {row.when.key} = {context[row.when.key]!r} (only by "
                 f"{only})", value)


def _get(sec: Mapping[str, Any], path: str) -> Any:
    """The checked value of key ``path`` in its table ``sec``, or its default."""
    row = schema.key(path)
    if row.name in sec:
        return row.check(sec[row.name])
    if row.default is schema.REQUIRED:
        fail(path, f"{row.allowed} (required)", MISSING)
    return row.default


def _build(section: str, make: Callable[[], _T]) -> _T:
    """``make()`` (a kernel dataclass), its errors under the case-file keys of
    ``section``."""
    try:
        return make()
    except InvalidValueError as exc:
        name = exc.key.rsplit(".", 1)[-1]
        raise CaseError.of(exc, f"{section}.{_DAMAGE_FIELDS.get(name, name)}") from None
    except ValueError as exc:
        raise CaseError(section, "parameters the physics accepts", str(exc)) from None


# --------------------------------------------------------------------------- the sections
def _geometry(data: Mapping[str, Any]) -> Geometry:
    g = _table(data, "geometry")
    model = _get(g, "geometry.model")
    _check_keys(g, "geometry", {"geometry.model": model})
    chord = _get(g, "geometry.chord")
    span = _get(g, "geometry.span") if model == "plate" else chord
    return Geometry(model=model, chord=chord, span=span)


def _layup(data: Mapping[str, Any]) -> Layup:
    sec = _table(data, "layup")
    _check_keys(sec, "layup", {})
    angles = _get(sec, "layup.angles_deg")
    t = _get(sec, "layup.ply_thickness")
    if isinstance(t, tuple) and len(t) != len(angles):
        fail("layup.ply_thickness", f"one value, or a list of one per ply ({len(angles)})", t)
    thick = t if isinstance(t, tuple) else (t,) * len(angles)
    return _build("layup", lambda: Layup(angles_deg=angles, ply_thickness=thick))


def _material(data: Mapping[str, Any]) -> Lamina:
    sec = _table(data, "material")
    kind = _get(sec, "material.type")
    _check_keys(sec, "material", {"material.type": kind})
    if kind == "preset":
        name = sec.get("name", MISSING)
        if not isinstance(name, str) or name not in MATERIALS:
            fail("material.name", "one of " + ", ".join(repr(m) for m in sorted(MATERIALS))
                 + " (a preset lamina)", name)
        return MATERIALS[name]
    name = _get(sec, "material.name")
    name = "custom" if name is None else name
    if kind == "isotropic":
        e, nu, rho = (_get(sec, f"material.{k}") for k in ("E", "nu", "rho"))
        return _build("material", lambda: isotropic(name, e, nu, rho))
    vals = {k: _get(sec, f"material.{k}")
            for k in ("E1", "E2", "G12", "rho", "nu12", "C3", "C8", "C13", "C16")}
    nu_max = math.sqrt(vals["E1"] / vals["E2"])
    if vals["nu12"] >= nu_max:
        fail("material.nu12", f"{allowed_range(0.0, nu_max, hi_open=True)} (below "
             "sqrt(E1/E2))", vals["nu12"])
    return _build("material", lambda: Lamina(name=name, **vals))


def _edges(data: Mapping[str, Any], model: str) -> tuple[tuple[str, str], ...]:
    sec = _table(data, "edges")
    context = {"geometry.model": model}
    _check_keys(sec, "edges", context)
    rows = [k for k in schema.CASE_KEYS if k.section == "edges" and _applies(k, context)]
    edges = tuple((k.name, str(_get(sec, k.path))) for k in rows)
    if all(v == "free" for _, v in edges):
        fail("edges", "at least one edge 'clamped' or 'simply_supported'", dict(edges))
    return edges


def _aero(data: Mapping[str, Any], model: str) -> Aero:
    sec = _table(data, "aero")
    _check_keys(sec, "aero", {})
    aero = Aero(*(_get(sec, f"aero.{k}")
                  for k in ("mach", "mu_over_mach", "flow_angle_deg", "damping_form")))
    if model == "panel2d" and aero.flow_angle_deg != 0.0:
        fail("aero.flow_angle_deg", "0 for geometry.model = 'panel2d' (flow along x only)",
             aero.flow_angle_deg)
    return aero


def _mesh(data: Mapping[str, Any], model: str) -> MeshSpec:
    sec = _table(data, "mesh")
    _check_keys(sec, "mesh", {})
    nx = _get(sec, "mesh.nx")
    ny = _get(sec, "mesh.ny")
    if model == "plate":
        need = allowed_range(2, schema.key("mesh.ny").hi, what="an integer")
        if "ny" not in sec:
            fail("mesh.ny", f"{need} (required for a plate)", MISSING)
        if ny < 2:
            fail("mesh.ny", f"{need} for a plate", ny)
    n_modes = _get(sec, "mesh.n_modes")
    n_dyn = (_get(sec, "mesh.n_modes_dynamics") if "n_modes_dynamics" in sec
             else min(schema.key("mesh.n_modes_dynamics").default, n_modes))
    return MeshSpec(nx=nx, ny=ny, n_modes=n_modes, n_modes_dynamics=n_dyn)


def _damage_law(d: Mapping[str, Any], material: Lamina, endurance: float) -> DamageLaw:
    """The growth law of Eq. 25 from [damage] (k given, or fixed by rate at a stress), with
    the endurance limit of [failure]."""
    n = _get(d, "damage.n")
    lim = xi_limit(material)
    xi_sat = _get(d, "damage.xi_sat")
    if xi_sat >= lim:
        fail("damage.xi_sat", f"{allowed_range(0.0, lim, lo_open=True, hi_open=True)} "
             f"(below the xi limit of {material.name}, where the damaged lamina stops being "
             "physical)", xi_sat)
    common: dict[str, float] = {
        "xi_sat": xi_sat, "sigma_ref": _get(d, "damage.threshold"),
        "C_m": _get(d, "damage.C_m"), "V_L": _get(d, "damage.V_L"),
        "alpha_ref": _get(d, "damage.alpha_ref"), "endurance": endurance}
    if "k" in d:
        if "rate" in d or "reference_stress" in d:
            fail("damage.k", "not together with damage.rate or damage.reference_stress (give "
                 "k, or rate and reference_stress)", d["k"])
        k = _get(d, "damage.k")
        return _build("damage", lambda: DamageLaw(k=k, n=n, **common))
    rate = _get(d, "damage.rate")
    sigma = _get(d, "damage.reference_stress")
    if sigma <= common["sigma_ref"]:
        fail("damage.reference_stress", f"{allowed_range(common['sigma_ref'], lo_open=True)} "
             "Pa (above damage.threshold)", sigma)
    if sigma < endurance:
        fail("damage.reference_stress", f"{allowed_range(endurance)} Pa (at or above "
             "failure.endurance_limit, which a cycle must reach to add damage)", sigma)
    return _build("damage", lambda: DamageLaw.from_rate(rate, sigma, n, **common))


def _failure(data: Mapping[str, Any], material: Lamina,
             preset: bool) -> tuple[FailureCriteria, float]:
    """The failure criteria of [failure] and its endurance limit [Pa] (which belongs to the
    growth law). The ply strengths: all five given, or none (the preset lamina's published
    ones, ``materials.STRENGTHS``); ply_strength defaults to whether they are known, and
    the criteria keep the strengths only when ply_strength is on (one case, one value)."""
    sec = _table(data, "failure", required=False)
    _check_keys(sec, "failure", {})
    given = {k: _get(sec, f"failure.{k}") for k in schema.STRENGTH_KEYS if k in sec}
    strengths: PlyStrengths | None = None
    if given:
        missing = [k for k in schema.STRENGTH_KEYS if k not in given]
        if missing:
            row = schema.key(f"failure.{missing[0]}")
            fail(row.path, f"{row.allowed} (give all five ply strengths "
                 f"{', '.join(schema.STRENGTH_KEYS)}, or none for the preset's)", MISSING)
        strengths = _build("failure", lambda: PlyStrengths(**given))
    elif preset:
        strengths = STRENGTHS.get(material.name)
    check = _get(sec, "failure.ply_strength")
    if check is None:
        check = strengths is not None
    elif check and strengths is None:
        fail("failure.ply_strength", "false, or true with the five ply strengths "
             f"{', '.join(f'failure.{k}' for k in schema.STRENGTH_KEYS)} (the lamina "
             f"{material.name!r} has no published strengths in the presets)", check)
    criteria = _build("failure", lambda: FailureCriteria(
        saturation=_get(sec, "failure.saturation"),
        saturation_fraction=_get(sec, "failure.saturation_fraction"),
        saturation_extent=_get(sec, "failure.saturation_extent"),
        ply_strength=check, strengths=strengths if check else None))
    return criteria, _get(sec, "failure.endurance_limit")


def _gust(data: Mapping[str, Any]) -> Gust:
    sec = _table(data, "gust", required=False)
    _check_keys(sec, "gust", {})
    kind, amplitude, omega, samples, history = (
        _get(sec, f"gust.{k}")
        for k in ("kind", "amplitude", "omega", "samples_per_period", "history"))
    return _build("gust", lambda: Gust(kind=kind, amplitude=amplitude, omega=omega,
                                       samples_per_period=samples, history=history))


def _case(data: Mapping[str, Any], source: str) -> Case:
    _check_keys(data, "", {})
    name = _get(data, "name")
    geometry = _geometry(data)
    layup = _layup(data)
    material = _material(data)
    edges = _edges(data, geometry.model)
    aero = _aero(data, geometry.model)
    mesh = _mesh(data, geometry.model)
    d = _table(data, "damage", required=False)
    _check_keys(d, "damage", {})
    xi = check_xi_uniform(_get(d, "damage.xi_uniform"), material)
    mat_sec = data.get("material", {})
    preset = isinstance(mat_sec, Mapping) and _get(mat_sec, "material.type") == "preset"
    failure, endurance = _failure(data, material, preset)
    law = _damage_law(d, material, endurance)
    gust = _gust(data)
    return Case(name=(Path(source).stem if source else "case") if name is None else name,
                description=_get(data, "description"), geometry=geometry, layup=layup,
                material=material, edges=edges, aero=aero, mesh=mesh, xi_uniform=xi,
                damage_law=law, gust=gust, failure=failure, source=source)


def case_from_dict(data: Mapping[str, Any], *, source: str = "") -> Case:
    """Validate a parsed TOML mapping and build a :class:`Case` (raises CaseError)."""
    try:
        return _case(data, source)
    except CaseError:
        raise
    except InvalidValueError as exc:
        raise CaseError.of(exc) from None


# --------------------------------------------------------------------------- presets, files
def preset_dirs() -> list[Path]:
    """Directories searched for presets, first match wins."""
    dirs: list[Path] = []
    env = os.environ.get("AERODAMAGE_PRESETS")
    if env:
        dirs.extend(Path(p) for p in env.split(os.pathsep) if p)
    dirs.append(Path(str(resources.files(__package__ or "aerodamage.case") / "presets")))
    return dirs


def preset_names() -> list[str]:
    """Names of the presets found on the preset path."""
    names: set[str] = set()
    for d in preset_dirs():
        if d.is_dir():
            names.update(p.stem for p in d.glob("*.toml"))
    return sorted(names)


def _presets_text() -> str:
    return ", ".join(preset_names()) or "none found"


def preset_path(name: str) -> Path:
    """The TOML file of preset ``name`` (the first match on :func:`preset_dirs`)."""
    for d in preset_dirs():
        candidate = d / f"{name}.toml"
        if candidate.is_file():
            return candidate
    raise CaseError("case", f"a preset name (presets: {_presets_text()})", name)


def load_case(spec: str | os.PathLike[str], *, search: Sequence[Path] | None = None) -> Case:
    """Load a case from a TOML file path or a preset name (raises CaseError)."""
    path = Path(spec)
    if not (path.suffix == ".toml" and path.is_file()):
        for d in (search if search is not None else preset_dirs()):
            candidate = Path(d) / f"{spec}.toml"
            if candidate.is_file():
                path = candidate
                break
        else:
            if path.suffix == ".toml":
                raise CaseError("case", "the path of an existing .toml file", str(spec))
            raise CaseError("case", f"a .toml file or a preset name (presets: "
                            f"{_presets_text()})", str(spec))
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise CaseError("case", f"a file of valid TOML ({exc})", path.name) from None
    return case_from_dict(data, source=str(path))
