"""The case schema: ONE table of every key of a case file, and everything derived from it.

:data:`CASE_KEYS` lists every key of a TOML case file (section, name, type, SI unit,
allowed range, default, description, choices) and how it appears as a parameter of the
FMU ``DamagedCompositePlate`` (same name, ``section.key``). :data:`SIMULATOR_SETTINGS`
lists the FMU's further parameters, the settings of the time-domain simulator
(``aerodamage.analysis`` holds the ``SimulatorSettings`` dataclass; this layer is below it
and states the same defaults and ranges, which a test compares).

Driven by the table:

* TOML validation (:mod:`aerodamage.case.loader`): unknown keys, keys not used by the
  chosen model or material type, missing values, types, ranges and defaults;
* the FMU's parameter declarations: names, FMI types and units, min/max, descriptions and
  start values (:func:`fmu_parameter_starts`), the case the FMU builds from its parameter
  values (:func:`fmu_case_dict`) and their checks (:func:`check_fmu_parameters`);
* the FMU parameter values that describe a case (:func:`fmu_start_values`);
* the README's table of case keys (:func:`markdown_table`; ``python -m
  aerodamage.case.schema --readme README.md`` rewrites it, a test checks it is current).

Rules that relate keys (ν12 < sqrt(E1/E2), ξ_sat below the lamina's ξ limit, a span only
for a plate, ny >= 2 for a plate, the edges of each model, k or rate + reference_stress)
are code in :mod:`aerodamage.case.loader`, with the same message style
(:mod:`aerodamage.checks`): ``<key>: <what is allowed>, got <value>``.

Units are FMI unit strings (``Pa``, ``m``, ``kg/m3``, ``1``, ``rad/s``, ``deg``,
``1/(Pa.m2)``, ``m3``, ``s``); ``None`` for keys without a unit (strings, integers) or
whose unit depends on another key (``gust.amplitude``, ``damage.k``).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final, Literal

from ..checks import allowed_range, check_choice, check_integer, check_number, fail
from ..kernels.damage import DEFAULT_ENDURANCE_LIMIT, DamageLaw
from ..kernels.failure import DEFAULT_SATURATION_EXTENT, DEFAULT_SATURATION_FRACTION
from ..kernels.materials import AS4_3502_STRENGTHS, MATERIALS, STRENGTHS
from ..kernels.plate import BC_TYPES, PLATE_EDGES
from .case import Case

__all__ = [
    "CASE_KEYS",
    "DEFAULT_ENDURANCE_LIMIT",
    "STRENGTH_KEYS",
    "FLUTTER_UPDATE_INTERVAL_MIN",
    "FMU_PARAMETERS",
    "INITIAL_STATES",
    "MAX_SUBSTEP_MIN",
    "README_BEGIN",
    "README_END",
    "REQUIRED",
    "SECTIONS",
    "SIMULATOR_SETTINGS",
    "Key",
    "When",
    "check_fmu_parameters",
    "fmu_case_dict",
    "fmu_parameter_starts",
    "fmu_settings",
    "fmu_start_values",
    "format_list",
    "key",
    "markdown_table",
    "parse_list",
    "readme_with_table",
    "toml_keys",
]

#: How a case-file value is written: a string, one of ``choices``, a number, an integer, a
#: boolean, a list of numbers, or one number / a list of numbers (one per ply).
ValueType = Literal["str", "choice", "float", "int", "bool", "floats", "float|floats"]
#: How a key is an FMU parameter: ``same`` (the same value), ``joined`` (a list of numbers
#: as '/'-separated text, "0/90/90/0"), ``one`` (one number for every entry of a list),
#: ``none`` (not an FMU parameter), ``only`` (an FMU parameter that is not a case-file key).
FmuForm = Literal["same", "joined", "one", "none", "only"]


class _Required:
    def __repr__(self) -> str:
        return "REQUIRED"


#: The default of a key that must be given.
REQUIRED: Final[Any] = _Required()


@dataclass(frozen=True)
class When:
    """The key is used only when the key ``key`` has one of ``values``."""

    key: str
    values: tuple[str, ...]


@dataclass(frozen=True)
class Key:
    """One key of the case schema (a row of the table).

    ``lo``/``hi`` bound numbers (``None``: unbounded; ``*_open``: the end is excluded); a
    list is bounded entry by entry and has at least ``min_items`` entries. ``default`` is
    :data:`REQUIRED`, ``None`` (optional, absent by default, or a default computed from
    other keys, stated in ``default_text``) or the value. ``fmu_start`` is the FMU's start
    value when the FMU's preset does not set the key (e.g. ``material.E`` for a preset
    lamina).
    """

    section: str
    name: str
    type: ValueType
    description: str
    unit: str | None = None
    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    default: Any = REQUIRED
    default_text: str = ""
    choices: tuple[str, ...] = ()
    min_items: int = 1
    when: When | None = None
    fmu: FmuForm = "same"
    fmu_start: Any = None

    # ------------------------------------------------------------------ the case file
    @property
    def path(self) -> str:
        """``section.name`` (just ``name`` at the top level): the key in messages and the
        FMU parameter's name."""
        return f"{self.section}.{self.name}" if self.section else self.name

    @property
    def interval(self) -> str:
        """The allowed interval of a number (of each entry of a list): ``in [2, 400]``,
        ``> 0``; empty if unbounded."""
        return allowed_range(self.lo, self.hi, lo_open=self.lo_open, hi_open=self.hi_open,
                             what="").strip()

    @property
    def _unit_text(self) -> str:
        return "" if self.unit in (None, "1") else self.unit

    @property
    def allowed(self) -> str:
        """What the case file may give: the middle of this key's error message."""
        number = _with_unit(allowed_range(self.lo, self.hi, lo_open=self.lo_open,
                                          hi_open=self.hi_open), self._unit_text)
        count = "one or more" if self.min_items <= 1 else f"at least {self.min_items}"
        each = f", each {_with_unit(self.interval, self._unit_text)}" if self.interval else ""
        return {
            "str": "a string",
            "bool": "true or false",
            "choice": "one of " + ", ".join(repr(c) for c in self.choices),
            "float": number,
            "int": allowed_range(None if self.lo is None else int(self.lo),
                                 None if self.hi is None else int(self.hi),
                                 what="an integer"),
            "floats": f"a list of {count} numbers{each}",
            "float|floats": f"{number}, or a list of such numbers, one per ply",
        }[self.type]

    def check(self, value: Any) -> Any:
        """``value`` as given in a case file, checked: a str, float, int, bool or tuple of
        floats (:class:`aerodamage.checks.InvalidValueError` naming :attr:`path`)."""
        return _CHECKERS[self.type](self, value)

    def check_number(self, value: Any, path: str | None = None) -> float:
        """``value`` as a float in this key's interval (``path`` names a list entry)."""
        return check_number(path or self.path, value, self.lo, self.hi, lo_open=self.lo_open,
                            hi_open=self.hi_open, unit=self._unit_text)

    # ------------------------------------------------------------------ the FMU
    @property
    def fmi_type(self) -> str | None:
        """The FMI 2.0 type of the FMU parameter (None: not an FMU parameter)."""
        if self.fmu == "none":
            return None
        if self.fmu == "joined":
            return "String"
        return {"float": "Real", "float|floats": "Real", "int": "Integer", "bool": "Boolean",
                "str": "String", "choice": "String", "floats": "String"}[self.type]

    @property
    def fmi_unit(self) -> str | None:
        """The FMU parameter's unit (only Real variables carry one)."""
        return self.unit if self.fmi_type == "Real" else None

    @property
    def fmi_min(self) -> float | int | None:
        """The FMU parameter's min (FMI bounds are inclusive: an open end gives its value)."""
        return self._fmi_bound(self.lo)

    @property
    def fmi_max(self) -> float | int | None:
        """The FMU parameter's max."""
        return self._fmi_bound(self.hi)

    def _fmi_bound(self, bound: float | None) -> float | int | None:
        if bound is None or self.fmi_type not in ("Real", "Integer"):
            return None
        return int(bound) if self.fmi_type == "Integer" else float(bound)

    @property
    def fmu_description(self) -> str:
        """The FMU parameter's description: the table's, where it applies, what is allowed
        (the FMU appends the choices of a String parameter itself)."""
        text = self.description
        if self.when is not None:
            text += f" (used when {self.when.key} = {' or '.join(self.when.values)})"
        if self.type in ("float", "int") and (self.lo is not None or self.hi is not None):
            text += f"; {self.allowed}"
        elif self.fmu == "one":
            text += "; " + _with_unit(allowed_range(self.lo, self.hi, lo_open=self.lo_open,
                                                    hi_open=self.hi_open), self._unit_text)
        return text

    def to_fmu(self, value: Any) -> Any:
        """A case value of this key as the FMU parameter's value."""
        if self.fmu == "joined":
            return format_list(value)
        if self.fmu == "one" and isinstance(value, Sequence):
            if len(set(value)) != 1:
                fail(self.path, "one value for all plies (the FMU takes one)", tuple(value))
            return float(value[0])
        return value

    def from_fmu(self, value: Any) -> Any:
        """The FMU parameter's value as a checked case-file value."""
        if self.fmu == "joined":
            return self.check(parse_list(self.path, value))
        return self.check(value)

    @property
    def fmu_fallback(self) -> Any:
        """The FMU's start value when no case sets it (None: a case must)."""
        if self.fmu_start is not None:
            return self.fmu_start
        if self.default is REQUIRED or self.default is None:
            return None
        return self.to_fmu(self.default)


def _with_unit(text: str, unit: str) -> str:
    return f"{text} {unit}" if unit and text else text


def _check_str(row: Key, value: Any) -> str:
    if not isinstance(value, str):
        fail(row.path, row.allowed, value)
    return value


def _check_bool(row: Key, value: Any) -> bool:
    if not isinstance(value, bool):
        fail(row.path, row.allowed, value)
    return value


def _check_floats(row: Key, value: Any) -> tuple[float, ...]:
    if (isinstance(value, (str, bytes)) or not isinstance(value, Sequence)
            or len(value) < row.min_items):
        fail(row.path, row.allowed, value)
    return tuple(row.check_number(v, f"{row.path}[{i}]") for i, v in enumerate(value))


def _check_float_or_floats(row: Key, value: Any) -> float | tuple[float, ...]:
    if isinstance(value, Sequence) and not isinstance(value, (str, bytes)):
        return _check_floats(row, value)
    return row.check_number(value)


_CHECKERS: dict[str, Callable[[Key, Any], Any]] = {
    "str": _check_str,
    "bool": _check_bool,
    "choice": lambda row, v: check_choice(row.path, v, row.choices),
    "float": lambda row, v: row.check_number(v),
    "int": lambda row, v: check_integer(row.path, v, None if row.lo is None else int(row.lo),
                                        None if row.hi is None else int(row.hi)),
    "floats": _check_floats,
    "float|floats": _check_float_or_floats,
}

# --------------------------------------------------------------------------- the table
_PLATE = When("geometry.model", ("plate",))
_ORTHOTROPIC = When("material.type", ("orthotropic",))
_ISOTROPIC = When("material.type", ("isotropic",))
_EDGE_TEXT = {"x0": "leading edge (x = 0)", "x1": "trailing edge (x = a)",
              "y0": "root edge (y = 0)", "y1": "tip edge (y = b)"}
_DAMAGE_CONSTANT = ("Talreja damage constant {} (Eqs. 16-19), the {} one in the "
                    "README's reading; 0: damage-insensitive")


def _edge(name: str) -> Key:
    # y0 and y1 start as "free" in the FMU when its preset is a panel (no y edges)
    plate_only = name in ("y0", "y1")
    return Key("edges", name, "choice", _EDGE_TEXT[name], choices=tuple(BC_TYPES),
               when=_PLATE if plate_only else None, fmu_start="free" if plate_only else None)


#: Every key of a case file (and the FMU-only ``damage.use_k``), in the order of the
#: FMU's parameters. The damage law's defaults (Eq. 25 with saturation,
#: ``kernels.damage.DamageLaw``): the paper gives no k, n, C_m, V_L and only their product
#: is identifiable, so the default fixes it by a rate: ξ grows by 1e-5 per cycle at a
#: 20 MPa peak transverse stress in an undamaged ply, i.e. ~10⁴ cycles to a significant
#: crack density at 20 MPa and, with the stress exponent 2n + 1 = 7, 128x more at 10 MPa --
#: the order of the matrix-cracking lives of carbon/epoxy cross-plies at 30-60 % of the
#: transverse strength (Talreja 1985). A calibration, stated as such. n = 3 (G^n, the
#: moderate end for brittle epoxies); ξ_sat = 0.4 (the largest ξ of Table 1).
CASE_KEYS: tuple[Key, ...] = (
    Key("", "name", "str", "name of the case", default=None, default_text="the file name",
        fmu="none"),
    Key("", "description", "str", "free text", default="", fmu="none"),
    # ---------------------------------------------------------------- [geometry]
    Key("geometry", "model", "choice",
        "structural model: a rectangular plate, or a 2-D panel in cylindrical bending "
        "(semi-infinite along y)", choices=("plate", "panel2d"), default="plate"),
    Key("geometry", "chord", "float",
        "chord a along the flow (x), the reference length of Eqs. 4-6", unit="m", lo=0.0,
        lo_open=True),
    Key("geometry", "span", "float", "span b along y", unit="m", lo=0.0, lo_open=True,
        when=_PLATE),
    # ---------------------------------------------------------------- [layup]
    Key("layup", "angles_deg", "floats",
        "ply angles from x to the fibres, bottom ply first (FMU: '/'-separated text, "
        "e.g. '0/90/90/0' or '[0/90]s')", unit="deg", lo=-360.0, hi=360.0, fmu="joined"),
    Key("layup", "ply_thickness", "float|floats",
        "ply thickness: one value for all plies, or a list of one per ply (FMU: one value)",
        unit="m", lo=0.0, lo_open=True, fmu="one"),
    # ---------------------------------------------------------------- [material]
    Key("material", "type", "choice",
        "the lamina: a named preset, or orthotropic (E1 ... C16, rho) or isotropic (E, nu, "
        "rho) properties", choices=("preset", "orthotropic", "isotropic"), default="preset"),
    Key("material", "name", "str",
        f"preset lamina ({', '.join(sorted(MATERIALS))}) for type = preset, else a label",
        default=None, default_text="required for type = preset, else 'custom'"),
    Key("material", "E1", "float", "Young's modulus along the fibres", unit="Pa", lo=0.0,
        lo_open=True, when=_ORTHOTROPIC),
    Key("material", "E2", "float", "Young's modulus across the fibres", unit="Pa", lo=0.0,
        lo_open=True, when=_ORTHOTROPIC),
    Key("material", "nu12", "float", "major Poisson's ratio (below sqrt(E1/E2))", unit="1",
        lo=0.0, when=_ORTHOTROPIC),
    Key("material", "G12", "float", "in-plane shear modulus", unit="Pa", lo=0.0,
        lo_open=True, when=_ORTHOTROPIC),
    Key("material", "rho", "float", "density", unit="kg/m3", lo=0.0, lo_open=True,
        when=When("material.type", ("orthotropic", "isotropic"))),
    Key("material", "C3", "float", _DAMAGE_CONSTANT.format("C3", "transverse (Q22)"),
        unit="Pa", default=0.0, when=_ORTHOTROPIC),
    Key("material", "C8", "float", _DAMAGE_CONSTANT.format("C8", "fibre-direction (Q11)"),
        unit="Pa", default=0.0, when=_ORTHOTROPIC),
    Key("material", "C13", "float", _DAMAGE_CONSTANT.format("C13", "shear (Q66)"),
        unit="Pa", default=0.0, when=_ORTHOTROPIC),
    Key("material", "C16", "float", _DAMAGE_CONSTANT.format("C16", "Q12"), unit="Pa",
        default=0.0, when=_ORTHOTROPIC),
    Key("material", "E", "float", "Young's modulus", unit="Pa", lo=0.0, lo_open=True,
        when=_ISOTROPIC, fmu_start=70.0e9),
    Key("material", "nu", "float", "Poisson's ratio", unit="1", lo=0.0, hi=0.4999,
        when=_ISOTROPIC, fmu_start=0.3),
    # ---------------------------------------------------------------- [edges]
    *(_edge(name) for name in PLATE_EDGES),
    # ---------------------------------------------------------------- [aero]
    Key("aero", "mach", "float", "free-stream Mach number M (piston theory)", unit="1",
        lo=1.0, lo_open=True),
    Key("aero", "mu_over_mach", "float", "aerodynamic damping parameter mu/M of Eqs. 6 and 13",
        unit="1", lo=0.0),
    Key("aero", "flow_angle_deg", "float",
        "flow direction in the plate plane, from x (0 for panel2d)", unit="deg", lo=-180.0,
        hi=180.0, default=0.0),
    Key("aero", "damping_form", "choice",
        "aerodynamic damping: g^2 = lambda mu/M (the paper's Eq. 13) or the full Eq. 6",
        choices=("high-mach", "exact"), default="high-mach"),
    # ---------------------------------------------------------------- [mesh]
    Key("mesh", "nx", "int", "elements along x (the chord)", lo=2, hi=400),
    Key("mesh", "ny", "int", "elements along y (the span; 2 or more for a plate)", lo=1,
        hi=400, default=1, default_text="required for a plate, 1 for panel2d"),
    Key("mesh", "n_modes", "int", "in-vacuo modes of the reduced basis of the flutter analysis",
        lo=2, hi=2000, default=40),
    Key("mesh", "n_modes_dynamics", "int",
        "modes of the basis of the time response and damage evolution", lo=2, hi=2000,
        default=16, default_text="min(16, n_modes)"),
    # ---------------------------------------------------------------- [damage]
    Key("damage", "xi_uniform", "float",
        "initial uniform damage xi in every ply and element (below the lamina's xi limit)",
        unit="1", lo=0.0, default=0.0),
    Key("damage", "use_k", "bool",
        "true: the growth law uses damage.k; false: k follows from damage.rate at "
        "damage.reference_stress", default=False, fmu="only"),
    Key("damage", "n", "float",
        "exponent n of the energy release rate G in Eq. 23 (stress exponent 2n + 1 of "
        "Eq. 25)", unit="1", lo=0.0, lo_open=True, hi=10.0, default=3.0),
    Key("damage", "rate", "float",
        "calibration: d xi/dN of an undamaged ply per cycle at damage.reference_stress "
        "(not with damage.k)", unit="1", lo=0.0, default=1.0e-5),
    Key("damage", "reference_stress", "float",
        "calibration: the peak transverse stress of damage.rate (above damage.threshold)",
        unit="Pa", lo=0.0, lo_open=True, default=20.0e6),
    Key("damage", "k", "float",
        "growth coefficient k of Eq. 23 [m^(2+2n) J^-n per cycle], instead of damage.rate "
        "and damage.reference_stress", lo=0.0, default=None,
        default_text="from rate and reference_stress"),
    Key("damage", "xi_sat", "float",
        "characteristic damage state (saturation), below the lamina's xi limit", unit="1",
        lo=0.0, lo_open=True, default=0.4),
    Key("damage", "threshold", "float",
        "transverse stress below which a cycle adds no damage", unit="Pa", lo=0.0,
        default=0.0),
    Key("damage", "C_m", "float", "coefficient C_m of Eq. 24", unit="1/(Pa.m2)", lo=0.0,
        lo_open=True, default=1.0),
    Key("damage", "V_L", "float", "local homogenisation volume V_L of Eq. 25", unit="m3",
        lo=0.0, lo_open=True, default=1.0),
    Key("damage", "alpha_ref", "float", "the linear map xi = alpha22 / alpha_ref (Eq. 25)",
        unit="1", lo=0.0, lo_open=True, default=1.0),
    # ---------------------------------------------------------------- [gust]
    Key("gust", "kind", "choice",
        "the gust's amplitude is a downwash angle w_g/U ('downwash') or a pressure in Pa "
        "('pressure'); in the FMU this built-in gust is integrated inside every step, on top "
        "of the gust inputs",
        choices=("downwash", "pressure"), default="downwash"),
    Key("gust", "amplitude", "float",
        "peak value of the harmonic gust (the paper's G_A = 0.004; 0 switches it off), "
        "in 1 (downwash) or Pa (pressure)", lo=0.0, default=0.004),
    Key("gust", "omega", "float", "angular frequency of the gust (the paper's 120)",
        unit="rad/s", lo=0.0, lo_open=True, default=120.0),
    Key("gust", "samples_per_period", "int", "time samples per gust period", lo=8,
        hi=100_000, default=64, fmu="none"),
    Key("gust", "history", "floats",
        "one period of a sampled gust, evenly spaced over 2 pi/omega (replaces the "
        "harmonic gust)", min_items=8, default=None, default_text="none (harmonic)",
        fmu="none"),
    # ---------------------------------------------------------------- [failure]
    # flutter is always checked; the material modes and the fatigue threshold
    # (kernels/failure.py, kernels/damage.py; the defaults' calibration in
    # docs/reproduction.md)
    Key("failure", "saturation", "bool",
        "check the characteristic damage state (Reifsnider's CDS: matrix cracking saturated "
        "over failure.saturation_extent of a ply)", default=True),
    Key("failure", "saturation_fraction", "float",
        "a ply of an element counts as saturated at xi >= this fraction of damage.xi_sat",
        unit="1", lo=0.0, lo_open=True, hi=1.0, default=DEFAULT_SATURATION_FRACTION),
    Key("failure", "saturation_extent", "float",
        "critical saturated fraction of a ply's planform area (the CDS mode)", unit="1",
        lo=0.0, lo_open=True, hi=1.0, default=DEFAULT_SATURATION_EXTENT),
    Key("failure", "ply_strength", "bool",
        "check the Hashin (1980) criteria of the damaged plies (residual Y_T and S follow "
        "the residual E2 and G12)", default=None,
        default_text="true when the strengths are known (a preset lamina with published "
        "strengths, or all five given)", fmu_start=True),
    *(Key("failure", name, "float", text, unit="Pa", lo=0.0, lo_open=True, default=None,
          default_text=f"the preset lamina's published value "
          f"(AS4/3502: {getattr(AS4_3502_STRENGTHS, name) / 1e6:.4g} MPa)",
          fmu_start=float(getattr(AS4_3502_STRENGTHS, name)))
      for name, text in (
          ("X_T", "ply tensile strength along the fibres"),
          ("X_C", "ply compressive strength along the fibres (a positive number)"),
          ("Y_T", "ply tensile strength across the fibres (undamaged)"),
          ("Y_C", "ply compressive strength across the fibres (a positive number)"),
          ("S", "ply in-plane shear strength (undamaged)"))),
    Key("failure", "endurance_limit", "float",
        "fatigue threshold: a cycle whose peak transverse tensile ply stress is below it adds "
        "no damage (the paper's lower bound of dynamic pressure)", unit="Pa", lo=0.0,
        default=DEFAULT_ENDURANCE_LIMIT),
)

#: Smallest ``max_substep`` [s] other than 0 (automatic): every internal step is one stress
#: sample to count, so a step of dt costs at most dt / MAX_SUBSTEP_MIN samples (1 µs resolves
#: vibrations up to ~30 kHz, far above the modes a plate model of this kind carries).
MAX_SUBSTEP_MIN = 1.0e-6
#: Smallest ``flutter_update_interval`` [s]: every update is a rainflow count of the
#: stresses and possibly a λ̄_FL re-evaluation, so at most 1000 of them per simulated second.
FLUTTER_UPDATE_INTERVAL_MIN = 1.0e-3
#: Initial states of the time-domain simulator.
INITIAL_STATES: tuple[str, ...] = ("periodic", "rest")

#: The FMU's settings of the time-domain simulator (``analysis.SimulatorSettings``;
#: ``max_substep`` = 0 stands for its None, automatic).
SIMULATOR_SETTINGS: tuple[Key, ...] = (
    Key("", "time_scale", "float",
        "fatigue cycles per response cycle: the damage time-scale factor", unit="1", lo=0.0,
        lo_open=True, default=1.0, fmu="only"),
    Key("", "flutter_update_interval", "float",
        "simulated time between damage updates and re-evaluations of lambda_FL (at the "
        "times k * interval, also inside a long step)", unit="s",
        lo=FLUTTER_UPDATE_INTERVAL_MIN, default=0.05, fmu="only"),
    Key("", "max_substep", "float",
        "largest internal step: 0 (automatic, 1/32 of the period of the 6th mode) or "
        f">= {MAX_SUBSTEP_MIN:g} s", unit="s", lo=0.0, default=0.0, fmu="only"),
    Key("", "initial_state", "choice",
        "initial response: 'periodic' (the periodic steady state of the built-in gust at the "
        "q_inf of the first step, as aerodamage evolve assumes) or 'rest'",
        choices=INITIAL_STATES, default="periodic", fmu="only"),
)

#: The tables of a case file, in order; ``damage``, ``gust`` and ``failure`` may be left
#: out.
SECTIONS: tuple[str, ...] = ("geometry", "layup", "material", "edges", "aero", "mesh",
                             "damage", "gust", "failure")
#: Every parameter of the FMU, in the order it declares them.
FMU_PARAMETERS: tuple[Key, ...] = tuple(
    k for k in CASE_KEYS if k.fmu != "none") + SIMULATOR_SETTINGS

_BY_PATH: dict[str, Key] = {k.path: k for k in CASE_KEYS + SIMULATOR_SETTINGS}
#: The ``[failure]`` keys of the five ply strengths (the fields of ``materials.PlyStrengths``).
STRENGTH_KEYS: tuple[str, ...] = ("X_T", "X_C", "Y_T", "Y_C", "S")
_LAMINA_KEYS = ("E1", "E2", "nu12", "G12", "rho", "C3", "C8", "C13", "C16")


def key(path: str) -> Key:
    """The row of ``path`` (``section.name``, or a simulator setting's name)."""
    return _BY_PATH[path]


def toml_keys(section: str) -> tuple[str, ...]:
    """The keys a case file may give in ``section`` (``""``: the top level, with the
    tables)."""
    names = tuple(k.name for k in CASE_KEYS if k.section == section and k.fmu != "only")
    return names + SECTIONS if section == "" else names


# --------------------------------------------------------------------------- the FMU
def parse_list(path: str, text: Any) -> list[float]:
    """Numbers from the FMU's text form: "0/90/90/0", "0, 90, 90, 0", "[0/90]s"
    (symmetric: mirrored). InvalidValueError naming ``path`` if not numbers."""
    s = str(text).strip()
    symmetric = False
    if s.startswith("[") and s[-2:] in ("]s", "]S"):
        s, symmetric = s[1:-2], True
    elif s.startswith("[") and s.endswith("]"):
        s = s[1:-1]
    try:
        values = [float(p) for p in s.replace(",", "/").split("/")]
    except ValueError:
        fail(path, "numbers separated by '/', bottom ply first, e.g. '0/90/90/0' or "
             "'[0/90]s'", text)
    return values + values[::-1] if symmetric else values


def format_list(values: Sequence[float]) -> str:
    """The FMU's text form of a list of numbers: "0/90/90/0" (each the shortest text that
    reads back as the same float)."""
    return "/".join(f"{v:g}" if float(f"{v:g}") == v else repr(float(v)) for v in values)


def _is_default_calibration(law: DamageLaw) -> bool:
    """True if ``law`` is exactly the table's calibration (damage.rate at
    damage.reference_stress) with its other parameters."""
    try:
        ref = DamageLaw.from_rate(key("damage.rate").default,
                                  key("damage.reference_stress").default, law.n,
                                  xi_sat=law.xi_sat, sigma_ref=law.sigma_ref, C_m=law.C_m,
                                  V_L=law.V_L, alpha_ref=law.alpha_ref,
                                  endurance=law.endurance)
    except ValueError:
        return False
    return ref == law


def fmu_start_values(case: Case) -> dict[str, Any]:
    """The FMU parameter values that describe ``case`` (named as the case-file keys).

    The lamina is written as ``preset`` when it is the preset of its name, else as
    ``orthotropic`` (an isotropic lamina is an orthotropic one with E1 = E2); its nine
    constants are always written. The growth law is written as the table's calibration
    (``damage.use_k`` false) when it is that, else by its k. The 2-D panel's unused
    ``edges.y0``/``y1`` are left out; the simulator settings are not part of a case.
    :class:`aerodamage.checks.InvalidValueError` for what the FMU cannot take: per-ply
    thicknesses that differ, a sampled gust history.
    """
    if case.gust.history is not None:
        fail("gust.history", "none (the FMU's built-in gust is harmonic)", case.gust.history)
    lam, law, g = case.material, case.damage_law, case.gust
    calibrated = _is_default_calibration(law)
    values: dict[str, Any] = {
        "geometry.model": case.geometry.model, "geometry.chord": case.geometry.chord,
        "geometry.span": case.geometry.span,
        "layup.angles_deg": case.layup.angles_deg,
        "layup.ply_thickness": case.layup.ply_thickness,
        "material.type": "preset" if MATERIALS.get(lam.name) == lam else "orthotropic",
        "material.name": lam.name,
        **{f"material.{k}": float(getattr(lam, k)) for k in _LAMINA_KEYS},
        **{f"edges.{k}": v for k, v in case.edges},
        "aero.mach": case.aero.mach, "aero.mu_over_mach": case.aero.mu_over_mach,
        "aero.flow_angle_deg": case.aero.flow_angle_deg,
        "aero.damping_form": case.aero.damping_form,
        "mesh.nx": case.mesh.nx, "mesh.ny": case.mesh.ny, "mesh.n_modes": case.mesh.n_modes,
        "mesh.n_modes_dynamics": case.mesh.n_modes_dynamics,
        "damage.xi_uniform": case.xi_uniform, "damage.use_k": not calibrated,
        "damage.n": law.n, "damage.k": law.k, "damage.xi_sat": law.xi_sat,
        "damage.threshold": law.sigma_ref, "damage.C_m": law.C_m, "damage.V_L": law.V_L,
        "damage.alpha_ref": law.alpha_ref,
        "gust.kind": g.kind, "gust.amplitude": g.amplitude, "gust.omega": g.omega,
        "failure.saturation": case.failure.saturation,
        "failure.saturation_fraction": case.failure.saturation_fraction,
        "failure.saturation_extent": case.failure.saturation_extent,
        "failure.ply_strength": case.failure.ply_strength,
        "failure.endurance_limit": law.endurance,
    }
    strengths = case.failure.strengths or STRENGTHS.get(lam.name)
    if strengths is not None:
        values.update({f"failure.{k}": float(getattr(strengths, k)) for k in STRENGTH_KEYS})
    if calibrated:
        values["damage.rate"] = key("damage.rate").default
        values["damage.reference_stress"] = key("damage.reference_stress").default
    return {name: key(name).to_fmu(v) for name, v in values.items()}


def fmu_parameter_starts(case: Case) -> dict[str, Any]:
    """Start values of every FMU parameter, in declaration order: those that describe
    ``case`` (the FMU's preset), the others from the table."""
    given = fmu_start_values(case)
    starts = {k.path: given.get(k.path, k.fmu_fallback) for k in FMU_PARAMETERS}
    unset = [name for name, v in starts.items() if v is None]
    if unset:  # a programming error: a row without a fallback for a case that lacks it
        raise ValueError(f"FMU parameters without a start value: {', '.join(unset)}")
    return starts


def check_fmu_parameters(values: Mapping[str, Any]) -> dict[str, Any]:
    """Every FMU parameter of ``values`` checked against its row, used or not, as a
    case-file value (InvalidValueError naming the parameter)."""
    return {k.path: k.from_fmu(values[k.path]) for k in FMU_PARAMETERS}


def fmu_case_dict(values: Mapping[str, Any]) -> dict[str, Any]:
    """The case file (a TOML-like mapping for ``loader.case_from_dict``) that the FMU's
    parameter values describe: the keys that apply to its geometry.model and material.type,
    damage.k or damage.rate + reference_stress as damage.use_k says. Every parameter is
    checked first (:func:`check_fmu_parameters`)."""
    checked = check_fmu_parameters(values)
    unused = ({"damage.rate", "damage.reference_stress"} if checked["damage.use_k"]
              else {"damage.k"})
    data: dict[str, Any] = {"name": "DamagedCompositePlate"}
    for k in CASE_KEYS:
        if k.fmu in ("none", "only") or k.path in unused:
            continue
        if k.when is not None and checked[k.when.key] not in k.when.values:
            continue
        data.setdefault(k.section, {})[k.name] = checked[k.path]
    return data


def fmu_settings(values: Mapping[str, Any]) -> dict[str, Any]:
    """The simulator settings of the FMU's parameter values, checked, as keyword
    arguments of ``analysis.SimulatorSettings`` (max_substep 0 -> None, automatic)."""
    out = {k.name: k.check(values[k.path]) for k in SIMULATOR_SETTINGS}
    if out["max_substep"] == 0.0:
        out["max_substep"] = None
    elif out["max_substep"] < MAX_SUBSTEP_MIN:
        fail("max_substep", f"0 (automatic) or a number >= {MAX_SUBSTEP_MIN:g} s",
             out["max_substep"])
    return out


# --------------------------------------------------------------------------- the README
README_BEGIN = ("<!-- case keys: generated from aerodamage/case/schema.py by "
                "`python -m aerodamage.case.schema --readme README.md`; do not edit -->")
README_END = "<!-- end of case keys -->"
_TYPE_TEXT = {"str": "string", "choice": "string", "float": "number", "int": "integer",
              "bool": "boolean", "floats": "list of numbers",
              "float|floats": "number or list of numbers"}


def _toml_literal(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, float):
        return repr(value) if len(repr(value)) <= 8 else f"{value:g}"
    return str(value)


def _range_text(row: Key) -> str:
    if row.type == "choice":
        return ", ".join(f'`"{c}"`' for c in row.choices)
    text = row.interval
    if row.type == "floats":
        count = f">= {row.min_items} values" if row.min_items > 1 else ""
        text = ", ".join(t for t in (f"each {text}" if text else "", count) if t)
    return text


def _default_text(row: Key) -> str:
    if row.default_text:
        return row.default_text
    if row.default is REQUIRED:
        return "required"
    return f"`{_toml_literal(row.default)}`"


def markdown_table() -> str:
    """The README's table of case keys (key, type, unit, range, default, description)."""
    lines = ["| key | type | unit | range | default | description |",
             "|---|---|---|---|---|---|"]
    for row in CASE_KEYS:
        if row.fmu == "only":
            continue
        text = row.description
        if row.when is not None:
            values = " or ".join(f'"{v}"' for v in row.when.values)
            text += f"; only for {row.when.key} = {values}"
        lines.append(f"| `{row.path}` | {_TYPE_TEXT[row.type]} | {row.unit or ''} | "
                     f"{_range_text(row)} | {_default_text(row)} | {text} |")
    return "\n".join(lines) + "\n"


def readme_with_table(text: str) -> str:
    """``text`` (the README) with the part between :data:`README_BEGIN` and
    :data:`README_END` replaced by :func:`markdown_table` (ValueError without markers)."""
    try:
        head, rest = text.split(README_BEGIN + "\n", 1)
        _, tail = rest.split(README_END, 1)
    except ValueError:
        raise ValueError(f"no lines {README_BEGIN!r} ... {README_END!r} in the text") from None
    return f"{head}{README_BEGIN}\n{markdown_table()}{README_END}{tail}"


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m aerodamage.case.schema``: print the table; ``--readme FILE`` rewrites
    FILE's table between the marker lines instead."""
    parser = argparse.ArgumentParser(description="The README's table of case keys.")
    parser.add_argument("--readme", type=Path, default=None,
                        help="rewrite the table in this file (between its marker lines)")
    args = parser.parse_args(argv)
    if args.readme is None:
        sys.stdout.write(markdown_table())
        return 0
    text = args.readme.read_text(encoding="utf-8")
    args.readme.write_text(readme_with_table(text), encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
