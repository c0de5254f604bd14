"""The analysis case: a TOML file (or a preset name) parsed into frozen dataclasses.

A case says everything the physics needs: planform, layup, lamina, edge conditions, the
aerodynamic parameters and the mesh. The schema is documented in the README ("Case files");
this module is its single source of truth. Every value is checked here, once, so that the
physics modules can assume valid input. A bad file raises :class:`CaseError` whose message
names the key (``section.key``) and what is allowed; the CLI prints it on one line and exits 2.

Units are SI throughout: lengths in m, moduli in Pa, density in kg/m^3, angles in degrees.

Presets are package data, ``aerodamage/case/presets/<name>.toml`` (found with
:mod:`importlib.resources`, so they work from a wheel as from the source tree); directories
listed in the environment variable ``AERODAMAGE_PRESETS`` are searched first. The FMU passes
its resources directory explicitly.
"""

from __future__ import annotations

import math
import os
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

from ..kernels import aero
from ..kernels.damage import DamageLaw, check_saturation
from ..kernels.gust import Gust
from ..kernels.laminate import Layup
from ..kernels.materials import MATERIALS, Lamina, get_material, isotropic, xi_limit

EDGE_TYPES = ("clamped", "simply_supported", "free")
MODEL_TYPES = ("plate", "panel2d")
DAMPING_FORMS = ("high-mach", "exact")
PLATE_EDGES = ("x0", "x1", "y0", "y1")
PANEL_EDGES = ("x0", "x1")


class CaseError(ValueError):
    """An invalid case file or case value; the message names the key and what is allowed."""


@dataclass(frozen=True)
class Geometry:
    """Planform. ``chord`` is the reference length a of Eqs. 4-6 (along the flow, x) [m];
    ``span`` is the plate's extent along y [m] (unused by the 2-D panel)."""

    model: str
    chord: float
    span: float

    @property
    def aspect(self) -> float:
        """Span/chord ratio b/a: the extent of the nondimensional planform along y."""
        return self.span / self.chord


@dataclass(frozen=True)
class Aero:
    """Piston-theory parameters.

    ``mach`` enters β = sqrt(M² - 1) (Eq. 5) and the SI conversions; ``mu_over_mach`` is the
    aerodynamic damping parameter μ/M∞ of Eqs. 6 and 13; ``damping_form`` selects
    ḡ = sqrt(λ̄ μ/M) ("high-mach", the paper's form used in Eq. 13) or the full Eq. 6
    ("exact"); ``flow_angle_deg`` is the flow direction in the plate plane measured from x.
    """

    mach: float
    mu_over_mach: float
    flow_angle_deg: float = 0.0
    damping_form: str = "high-mach"


@dataclass(frozen=True)
class MeshSpec:
    """Finite-element mesh (elements along x and y) and modal basis sizes: ``n_modes`` for
    the flutter analysis, ``n_modes_dynamics`` for the time response and damage evolution."""

    nx: int
    ny: int
    n_modes: int
    n_modes_dynamics: int = 16


@dataclass(frozen=True)
class Case:
    """A complete, validated analysis case."""

    name: str
    description: str
    geometry: Geometry
    layup: Layup
    material: Lamina
    edges: tuple[tuple[str, str], ...]
    aero: Aero
    mesh: MeshSpec
    xi_uniform: float = 0.0
    damage_law: DamageLaw = field(default_factory=lambda: DamageLaw.from_rate(1e-5, 20e6))
    gust: Gust = field(default_factory=Gust)
    source: str = field(default="", compare=False)

    # ------------------------------------------------------------ derived quantities
    # The nondimensional groups of Eqs. 4-6, written once. Units: SI.
    @property
    def reference_stiffness(self) -> float:
        """D_R = E2 h³ [N m] (Eq. 4): the *undamaged* transverse modulus E2 of the lamina and
        the laminate thickness h; held fixed as the damage grows."""
        return float(self.material.E2 * self.layup.thickness**3)

    @property
    def mass_per_area(self) -> float:
        """ρ h [kg/m²] of the laminate."""
        return float(self.material.rho * self.layup.thickness)

    @property
    def omega0(self) -> float:
        """ω0 = sqrt(D_R / (ρ h a⁴)) [rad/s] (Eq. 4), the reference frequency."""
        return float(math.sqrt(self.reference_stiffness
                               / (self.mass_per_area * self.geometry.chord**4)))

    @property
    def beta(self) -> float:
        """β = sqrt(M² - 1) (Eq. 5)."""
        return math.sqrt(self.aero.mach**2 - 1.0)

    def lambda_of_q(self, q: float) -> float:
        """λ̄ = 2 q a³ / (β D_R) (Eq. 5) of a dynamic pressure ``q`` [Pa]."""
        return float(aero.lambda_bar(q, self.aero.mach, self.geometry.chord,
                                     self.reference_stiffness))

    def q_of_lambda(self, lam: float) -> float:
        """The dynamic pressure q [Pa] of λ̄ = ``lam`` (Eq. 5 solved for q)."""
        return float(aero.dynamic_pressure(lam, self.aero.mach, self.geometry.chord,
                                           self.reference_stiffness))

    @property
    def edge_map(self) -> dict[str, str]:
        """Edge conditions as a dict, e.g. ``{"x0": "free", "y0": "clamped", ...}``."""
        return dict(self.edges)

    def with_uniform_damage(self, xi: float) -> Case:
        """The same case with a uniform damage state ξ in every ply and element."""
        return replace(self, xi_uniform=_number(xi, "xi_uniform", lo=0.0))


# --------------------------------------------------------------------------- parsing helpers
_SCHEMA: dict[str, tuple[str, ...]] = {
    "": ("name", "description", "geometry", "layup", "material", "edges", "aero", "mesh",
         "damage", "gust"),
    "geometry": ("model", "chord", "span"),
    "layup": ("angles_deg", "ply_thickness"),
    "material": ("name", "type", "E1", "E2", "nu12", "G12", "rho", "C3", "C8", "C13", "C16",
                 "E", "nu"),
    "edges": PLATE_EDGES,
    "aero": ("mach", "mu_over_mach", "flow_angle_deg", "damping_form"),
    "mesh": ("nx", "ny", "n_modes", "n_modes_dynamics"),
    "damage": ("xi_uniform", "n", "k", "rate", "reference_stress", "C_m", "V_L", "alpha_ref",
               "xi_sat", "threshold"),
    "gust": ("kind", "amplitude", "omega", "samples_per_period", "history"),
}

#: Default damage law (Eq. 25 with saturation, ``damage.DamageLaw``). The paper gives no k, n,
#: C_m, V_L; only their product is identifiable, so the default fixes it by a rate: ξ grows
#: by 1e-5 per cycle at a 20 MPa peak transverse stress in an undamaged ply, i.e. ~10⁴
#: cycles to a significant crack density at 20 MPa and, with the exponent 2n + 1 = 7, 128x
#: more at 10 MPa -- the order of the matrix-cracking lives of carbon/epoxy cross-plies at
#: 30-60 % of the transverse strength (Talreja 1985). A calibration, stated as such.
#: n = 3 (G^n, moderate end for brittle epoxies); ξ_sat = 0.4 (largest ξ of Table 1).
DEFAULT_DAMAGE = {"n": 3.0, "rate": 1.0e-5, "reference_stress": 20.0e6, "xi_sat": 0.4,
                  "threshold": 0.0, "C_m": 1.0, "V_L": 1.0, "alpha_ref": 1.0}


def _number(value: Any, key: str, *, lo: float | None = None, lo_open: bool = False,
            hi: float | None = None) -> float:
    """A finite real number within [lo, hi] (or (lo, hi] with lo_open)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise CaseError(f"{key}: expected a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise CaseError(f"{key}: must be finite, got {value!r}")
    if lo is not None and (v <= lo if lo_open else v < lo):
        op = ">" if lo_open else ">="
        raise CaseError(f"{key}: must be {op} {lo:g}, got {v:g}")
    if hi is not None and v > hi:
        raise CaseError(f"{key}: must be <= {hi:g}, got {v:g}")
    return v


def _integer(value: Any, key: str, *, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise CaseError(f"{key}: expected an integer in [{lo}, {hi}], got {value!r}")
    if not lo <= value <= hi:
        raise CaseError(f"{key}: must be an integer in [{lo}, {hi}], got {value}")
    return int(value)


def _choice(value: Any, key: str, allowed: Sequence[str]) -> str:
    if not isinstance(value, str) or value not in allowed:
        raise CaseError(f"{key}: must be one of {', '.join(allowed)}; got {value!r}")
    return value


def _section(data: Mapping[str, Any], name: str, *, required: bool = True) -> Mapping[str, Any]:
    if name not in data:
        if required:
            raise CaseError(f"{name}: missing section [{name}]")
        return {}
    sec = data[name]
    if not isinstance(sec, Mapping):
        raise CaseError(f"{name}: must be a table [{name}], got {type(sec).__name__}")
    _check_keys(sec, name)
    return sec


def _check_keys(sec: Mapping[str, Any], name: str) -> None:
    allowed = _SCHEMA[name]
    for key in sec:
        if key not in allowed:
            where = f"{name}.{key}" if name else key
            raise CaseError(f"{where}: unknown key; allowed keys here: {', '.join(allowed)}")


def _get(sec: Mapping[str, Any], name: str, key: str, default: Any = ...) -> Any:
    if key in sec:
        return sec[key]
    if default is ...:
        raise CaseError(f"{name}.{key}: missing value")
    return default


def _material(sec: Mapping[str, Any]) -> Lamina:
    kind = _choice(_get(sec, "material", "type", "preset"), "material.type",
                   ("preset", "orthotropic", "isotropic"))
    extra = {"preset": ("name", "type"),
             "orthotropic": ("name", "type", "E1", "E2", "nu12", "G12", "rho",
                             "C3", "C8", "C13", "C16"),
             "isotropic": ("name", "type", "E", "nu", "rho")}[kind]
    for key in sec:
        if key not in extra:
            raise CaseError(f"material.{key}: not used by material.type = {kind!r}; "
                            f"allowed: {', '.join(extra)}")
    name = _get(sec, "material", "name", "custom" if kind != "preset" else ...)
    if not isinstance(name, str):
        raise CaseError(f"material.name: expected a string, got {name!r}")
    if kind == "preset":
        if name not in MATERIALS:
            raise CaseError(f"material.name: unknown material {name!r}; "
                            f"known: {', '.join(sorted(MATERIALS))}")
        return get_material(name)
    if kind == "isotropic":
        e = _number(_get(sec, "material", "E"), "material.E", lo=0.0, lo_open=True)
        nu = _number(_get(sec, "material", "nu"), "material.nu", lo=0.0, hi=0.4999)
        rho = _number(_get(sec, "material", "rho"), "material.rho", lo=0.0, lo_open=True)
        return isotropic(name, e, nu, rho)
    vals: dict[str, float] = {}
    for key in ("E1", "E2", "G12", "rho"):
        vals[key] = _number(_get(sec, "material", key), f"material.{key}", lo=0.0,
                            lo_open=True)
    nu_max = math.sqrt(vals["E1"] / vals["E2"])
    nu12 = _get(sec, "material", "nu12")
    vals["nu12"] = _number(nu12, "material.nu12", lo=0.0)
    if vals["nu12"] >= nu_max:
        raise CaseError(f"material.nu12: must be in [0, sqrt(E1/E2) = {nu_max:.4g}), "
                        f"got {vals['nu12']:g}")
    for key in ("C3", "C8", "C13", "C16"):
        vals[key] = _number(_get(sec, "material", key, 0.0), f"material.{key}")
    try:
        return Lamina(name=name, **vals)
    except ValueError as exc:  # the lamina's own physical checks
        raise CaseError(f"material: {exc}") from None


def _layup(sec: Mapping[str, Any]) -> Layup:
    angles = _get(sec, "layup", "angles_deg")
    if isinstance(angles, (str, bytes)) or not isinstance(angles, Sequence) or not angles:
        raise CaseError("layup.angles_deg: must be a non-empty list of ply angles in degrees "
                        f"(bottom ply first), got {angles!r}")
    ang = tuple(_number(a, f"layup.angles_deg[{i}]", lo=-360.0, hi=360.0)
                for i, a in enumerate(angles))
    t = _get(sec, "layup", "ply_thickness")
    if isinstance(t, Sequence) and not isinstance(t, (str, bytes)):
        if len(t) != len(ang):
            raise CaseError(f"layup.ply_thickness: a list must have one entry per ply "
                            f"({len(ang)}), got {len(t)}")
        thick = tuple(_number(v, f"layup.ply_thickness[{i}]", lo=0.0, lo_open=True)
                      for i, v in enumerate(t))
    else:
        thick = (_number(t, "layup.ply_thickness", lo=0.0, lo_open=True),) * len(ang)
    return Layup(angles_deg=ang, ply_thickness=thick)


def case_from_dict(data: Mapping[str, Any], *, source: str = "") -> Case:
    """Validate a parsed TOML mapping and build a :class:`Case` (raises CaseError)."""
    _check_keys(data, "")
    name = _get(data, "", "name", Path(source).stem if source else "case")
    if not isinstance(name, str):
        raise CaseError(f"name: expected a string, got {name!r}")
    description = _get(data, "", "description", "")
    if not isinstance(description, str):
        raise CaseError(f"description: expected a string, got {description!r}")

    g = _section(data, "geometry")
    model = _choice(_get(g, "geometry", "model", "plate"), "geometry.model", MODEL_TYPES)
    chord = _number(_get(g, "geometry", "chord"), "geometry.chord", lo=0.0, lo_open=True)
    if model == "plate":
        span = _number(_get(g, "geometry", "span"), "geometry.span", lo=0.0, lo_open=True)
    else:
        if "span" in g:
            raise CaseError("geometry.span: not used by geometry.model = 'panel2d' "
                            "(a semi-infinite plate); remove it")
        span = chord
    geometry = Geometry(model=model, chord=chord, span=span)

    layup = _layup(_section(data, "layup"))
    material = _material(_section(data, "material"))

    e = _section(data, "edges")
    names = PLATE_EDGES if model == "plate" else PANEL_EDGES
    for key in e:
        if key not in names:
            raise CaseError(f"edges.{key}: not an edge of a {model}; edges: {', '.join(names)}")
    edges = tuple((k, _choice(_get(e, "edges", k), f"edges.{k}", EDGE_TYPES)) for k in names)
    if all(v == "free" for _, v in edges):
        raise CaseError("edges: at least one edge must be clamped or simply_supported")

    a = _section(data, "aero")
    aero = Aero(
        mach=_number(_get(a, "aero", "mach"), "aero.mach", lo=1.0, lo_open=True),
        mu_over_mach=_number(_get(a, "aero", "mu_over_mach"), "aero.mu_over_mach", lo=0.0),
        flow_angle_deg=_number(_get(a, "aero", "flow_angle_deg", 0.0), "aero.flow_angle_deg",
                               lo=-180.0, hi=180.0),
        damping_form=_choice(_get(a, "aero", "damping_form", "high-mach"),
                             "aero.damping_form", DAMPING_FORMS),
    )
    if model == "panel2d" and aero.flow_angle_deg != 0.0:
        raise CaseError("aero.flow_angle_deg: the 2-D panel has flow along x only; must be 0")

    m = _section(data, "mesh")
    nx = _integer(_get(m, "mesh", "nx"), "mesh.nx", lo=2, hi=400)
    ny = _integer(_get(m, "mesh", "ny", 1), "mesh.ny", lo=1 if model == "panel2d" else 2,
                  hi=400)
    n_modes = _integer(_get(m, "mesh", "n_modes", 40), "mesh.n_modes", lo=2, hi=2000)
    n_dyn = _integer(_get(m, "mesh", "n_modes_dynamics", min(16, n_modes)),
                     "mesh.n_modes_dynamics", lo=2, hi=2000)
    mesh = MeshSpec(nx=nx, ny=ny, n_modes=n_modes, n_modes_dynamics=n_dyn)

    d = _section(data, "damage", required=False)
    xi = _number(_get(d, "damage", "xi_uniform", 0.0), "damage.xi_uniform", lo=0.0)
    law = _damage_law(d, material)
    gust = _gust(_section(data, "gust", required=False))

    return Case(name=name, description=description, geometry=geometry, layup=layup,
                material=material, edges=edges, aero=aero, mesh=mesh, xi_uniform=xi,
                damage_law=law, gust=gust, source=source)


def _damage_law(d: Mapping[str, Any], material: Lamina) -> DamageLaw:
    """The growth law of Eq. 25 from [damage] (k given, or fixed by rate at a stress)."""
    v = {key: _get(d, "damage", key, val) for key, val in DEFAULT_DAMAGE.items()}
    n = _number(v["n"], "damage.n", lo=0.0, lo_open=True, hi=10.0)
    lim = xi_limit(material)
    xi_sat = _number(v["xi_sat"], "damage.xi_sat", lo=0.0, lo_open=True)
    if xi_sat >= lim:
        raise CaseError(f"damage.xi_sat: must be < xi_limit = {lim:.4g} of {material.name} "
                        f"(where the damaged lamina stops being physical), got {xi_sat:g}")
    common = {
        "xi_sat": xi_sat,
        "sigma_ref": _number(v["threshold"], "damage.threshold", lo=0.0),
        "C_m": _number(v["C_m"], "damage.C_m", lo=0.0, lo_open=True),
        "V_L": _number(v["V_L"], "damage.V_L", lo=0.0, lo_open=True),
        "alpha_ref": _number(v["alpha_ref"], "damage.alpha_ref", lo=0.0, lo_open=True),
    }
    try:
        if "k" in d:
            if "rate" in d or "reference_stress" in d:
                raise CaseError("damage.k: give either k or rate + reference_stress, not both")
            law = DamageLaw(k=_number(d["k"], "damage.k", lo=0.0), n=n, **common)
        else:
            rate = _number(v["rate"], "damage.rate", lo=0.0)
            sig = _number(v["reference_stress"], "damage.reference_stress",
                          lo=common["sigma_ref"], lo_open=True)
            law = DamageLaw.from_rate(rate, sig, n, **common)
        check_saturation(law, lim)
    except CaseError:
        raise
    except ValueError as exc:
        raise CaseError(f"damage: {exc}") from None
    return law


def _gust(g: Mapping[str, Any]) -> Gust:
    kind = _choice(_get(g, "gust", "kind", "downwash"), "gust.kind", ("downwash", "pressure"))
    history = None
    if "history" in g:
        h = g["history"]
        if isinstance(h, (str, bytes)) or not isinstance(h, Sequence) or len(h) < 8:
            raise CaseError("gust.history: must be a list of >= 8 gust values sampled evenly "
                            "over one period (the period is 2 pi / gust.omega)")
        history = tuple(_number(v, f"gust.history[{i}]") for i, v in enumerate(h))
    return Gust(
        history=history,
        kind=kind,
        amplitude=_number(_get(g, "gust", "amplitude", 0.004), "gust.amplitude", lo=0.0),
        omega=_number(_get(g, "gust", "omega", 120.0), "gust.omega", lo=0.0, lo_open=True),
        samples_per_period=_integer(_get(g, "gust", "samples_per_period", 64),
                                    "gust.samples_per_period", lo=8, hi=100_000),
    )


def preset_dirs() -> list[Path]:
    """Directories searched for presets, first match wins."""
    dirs = []
    env = os.environ.get("AERODAMAGE_PRESETS")
    if env:
        dirs.extend(Path(p) for p in env.split(os.pathsep) if p)
    dirs.append(Path(str(resources.files("aerodamage.case") / "presets")))
    return dirs


def preset_names() -> list[str]:
    """Names of the presets found on the preset path."""
    names: set[str] = set()
    for d in preset_dirs():
        if d.is_dir():
            names.update(p.stem for p in d.glob("*.toml"))
    return sorted(names)


def preset_path(name: str) -> Path:
    """The TOML file of preset ``name`` (the first match on :func:`preset_dirs`)."""
    for d in preset_dirs():
        candidate = d / f"{name}.toml"
        if candidate.is_file():
            return candidate
    raise CaseError(f"case: {name!r} is not a preset; presets: "
                    f"{', '.join(preset_names()) or '(none found)'}")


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
                raise CaseError(f"case: no such file {str(spec)!r}")
            raise CaseError(f"case: {str(spec)!r} is neither a .toml file nor a preset; "
                            f"presets: {', '.join(preset_names()) or '(none found)'}")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise CaseError(f"case: {path.name} is not valid TOML: {exc}") from None
    return case_from_dict(data, source=str(path))
