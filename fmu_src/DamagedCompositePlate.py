"""FMI 2.0 co-simulation slave: a composite plate in supersonic flow with damage growth.

A thin adapter over :class:`aerodamage.analysis.evolution.Simulator` (Strganac & Kim: Kirchhoff
laminated plate, piston-theory aerodynamics, ply-level matrix-cracking damage, flutter
boundary re-evaluated as the damage grows).

Inputs: ``q_inf`` [Pa] free-stream dynamic pressure (>= 0), ``gust_velocity`` [m/s] vertical
gust velocity entering piston theory's downwash, ``gust_pressure`` [Pa] direct gust pressure
(the paper's G_A forcing).

Outputs: tip_displacement, tip_twist, midpoint_stress, max_sigma2, xi_max, xi_mean,
lambda_bar, lambda_fl, q_flutter, flutter_margin, cycles, failed (see the declarations).

Parameters: every setting of the analysis case, named as in the TOML case file
(``geometry.chord``, ``layup.angles_deg`` = "0/90/90/0", ``material.E2``, ``edges.y0``,
``aero.mach``, ``mesh.nx``, ``damage.rate``, ``gust.amplitude``, ...; the schema is
``aerodamage.case.loader``) and the simulator settings ``time_scale``,
``flutter_update_interval`` and ``max_substep``. The case's ``[gust]`` (the paper's
G_A = 0.004 sin(120 t) as a downwash angle by default) is a built-in harmonic forcing added
to the gust inputs; set ``gust.amplitude = 0`` when a gust generator drives the inputs.
Start values are those of the bundled preset ``paper-cantilever`` (read from
``resources/presets`` through ``self.resources``).

Errors: an invalid parameter is logged at error level when initialisation ends, naming the
parameter and its allowed range, and the FMU then discards every step (pythonfmu 0.7.0
cannot return fmi2Error); a NaN, infinite or negative input makes that step return
fmi2Discard with an error message (state unchanged, so the step can be retried); a failure
beyond flutter makes the step return fmi2Discard with ``failed = true`` and finite outputs.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

from pythonfmu import DefaultExperiment

from aerodamage.analysis.evolution import Simulator, SimulatorSettings, gust_pressure_per_unit
from aerodamage.case.loader import DEFAULT_DAMAGE, case_from_dict
from aerodamage.kernels.aero import dynamic_pressure
from aerodamage.kernels.materials import get_material
from fmi_support import GuardedSlave as Fmi2Slave
from fmi_support import InputError, ParameterError

PRESET = "paper-cantilever"
#: nondimensional dynamic pressure of the paper's cantilever runs (Figs. 7 and 9)
PAPER_LAMBDA = 18.0

EDGE_CHOICES = ("clamped", "simply_supported", "free")
MATERIAL_KEYS = ("E1", "E2", "nu12", "G12", "rho", "C3", "C8", "C13", "C16")
ORTHOTROPIC_UNITS = {"E1": "Pa", "E2": "Pa", "nu12": "1", "G12": "Pa", "rho": "kg/m3",
                     "C3": "Pa", "C8": "Pa", "C13": "Pa", "C16": "Pa"}
DAMAGE_KEYS = {  # [damage] key of the case -> (unit, min, description)
    "n": ("1", 0.0, "exponent n of the energy release rate in Eq. 23, (0, 10]"),
    "rate": ("1", 0.0, "calibration: damage growth d xi/dN per cycle of an undamaged ply at "
                       "damage.reference_stress (used unless damage.use_k)"),
    "reference_stress": ("Pa", 0.0, "calibration: peak transverse stress of damage.rate "
                                    "(> damage.threshold)"),
    "k": (None, 0.0, "growth coefficient k of Eq. 23 [m^(2+2n) J^-n per cycle], used "
                     "instead of rate/reference_stress when damage.use_k"),
    "xi_sat": ("1", 0.0, "saturation damage, the characteristic damage state (> 0, below the "
                         "lamina's damage limit)"),
    "threshold": ("Pa", 0.0, "threshold transverse stress below which cycles add no damage"),
    "C_m": ("1/(Pa.m2)", 0.0, "coefficient C_m of Eq. 24 (> 0)"),
    "V_L": ("m3", 0.0, "local homogenisation volume V_L (> 0)"),
    "alpha_ref": ("1", 0.0, "xi = alpha22 / alpha_ref (> 0)"),
}
OUTPUTS = {  # name -> (unit, description)
    "tip_displacement": ("m", "transverse displacement (+z) at the trailing edge of the tip"),
    "tip_twist": ("rad", "tip twist (w_leading_edge - w_trailing_edge) / chord"),
    "midpoint_stress": ("Pa", "spanwise stress sigma_y at the plate midpoint"),
    "max_sigma2": ("Pa", "largest transverse ply stress sigma_2 over the plate at the end of "
                         "the last step"),
    "xi_max": ("1", "largest damage parameter xi over elements and plies"),
    "xi_mean": ("1", "mean damage parameter xi"),
    "lambda_bar": ("1", "nondimensional dynamic pressure of the input q_inf (Eq. 5)"),
    "lambda_fl": ("1", "flutter boundary lambda_FL of the current damage state (Eq. 13)"),
    "q_flutter": ("Pa", "flutter dynamic pressure of the current damage state"),
    "flutter_margin": ("1", "1 - lambda_bar / lambda_fl (1 at q = 0, 0 at flutter)"),
    "cycles": ("1", "fatigue cycles counted (response cycles x time_scale)"),
}


def parse_angles(text: str) -> list[float]:
    """Ply angles in degrees from "0/90/90/0" (also "0, 90, 90, 0" and "[0/90]s").

    Raises :class:`ParameterError` naming ``layup.angles_deg``.
    """
    s = str(text).strip()
    symmetric = False
    if s.startswith("[") and (s.endswith("]s") or s.endswith("]S")):
        s, symmetric = s[1:-2], True
    elif s.startswith("[") and s.endswith("]"):
        s = s[1:-1]
    parts = [p.strip() for p in s.replace(",", "/").split("/")]
    try:
        angles = [float(p) for p in parts]
    except ValueError:
        raise ParameterError(
            f"layup.angles_deg: expected ply angles in degrees separated by '/', bottom ply "
            f"first, e.g. '0/90/90/0' or '[0/90]s'; got {text!r}") from None
    if not angles or not all(math.isfinite(a) for a in angles):
        raise ParameterError(f"layup.angles_deg: need at least one finite angle; got {text!r}")
    return angles + angles[::-1] if symmetric else angles


def format_angles(angles: list[float]) -> str:
    """"0/90/90/0" from a list of angles (integers without a decimal point)."""
    return "/".join(f"{a:g}" for a in angles)


class DamagedCompositePlate(Fmi2Slave):
    """Composite plate flutter with damage growth (Strganac & Kim) as an FMI 2.0 slave."""

    description = ("Cantilevered or panel composite laminate in supersonic flow (piston "
                   "theory) with matrix-cracking damage growth and an evolving flutter "
                   "boundary (Strganac & Kim)")
    version = "0.1.0"
    #: the paper's cantilever at lambda_bar = 18 under its gust G_A (the start values); 26
    #: communication steps per period of the 120 rad/s gust
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=1.0, step_size=0.002)

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        preset = self._read_preset(PRESET)
        base = case_from_dict(preset, source=f"{PRESET}.toml")
        mat = preset.get("material", {})
        preset_material = base.material
        if mat.get("type", "preset") == "isotropic":  # keep orthotropic start values sensible
            preset_material = get_material("AS4/3502")
        edges = dict(base.edges)
        p = self.parameter

        # ---------------------------------------------------------------- the case
        p("geometry.model", base.geometry.model, choices=("plate", "panel2d"),
          description="structural model: cantilever/plate or 2-D panel (semi-infinite)")
        p("geometry.chord", base.geometry.chord, unit="m", min=0.0,
          description="chord a along the flow, the reference length (> 0)")
        p("geometry.span", base.geometry.span, unit="m", min=0.0,
          description="span b (> 0; unused by panel2d)")
        p("layup.angles_deg", format_angles(list(base.layup.angles_deg)),
          description="ply angles in degrees from x, bottom ply first, '/'-separated, e.g. "
                      "'0/90/90/0' or '[0/90]s'")
        p("layup.ply_thickness", base.layup.ply_thickness[0], unit="m", min=0.0,
          description="thickness of every ply (> 0)")
        p("material.type", mat.get("type", "preset"),
          choices=("preset", "orthotropic", "isotropic"),
          description="lamina: a named preset, or custom orthotropic (E1..C16) or "
                      "isotropic (E, nu, rho) properties")
        p("material.name", mat.get("name", preset_material.name),
          description="preset material name (type = preset), else a label")
        for key in MATERIAL_KEYS:
            lo = 0.0 if key in ("E1", "E2", "G12", "rho", "nu12") else None
            p(f"material.{key}", float(getattr(preset_material, key)),
              unit=ORTHOTROPIC_UNITS[key], min=lo,
              description=f"lamina {key} (used when material.type = orthotropic"
                          f"{'; rho also for isotropic' if key == 'rho' else ''})")
        p("material.E", 70.0e9, unit="Pa", min=0.0,
          description="Young's modulus (material.type = isotropic, > 0)")
        p("material.nu", 0.3, unit="1", min=0.0, max=0.4999,
          description="Poisson's ratio (material.type = isotropic)")
        for key in ("x0", "x1", "y0", "y1"):
            p(f"edges.{key}", edges.get(key, "free"), choices=EDGE_CHOICES,
              description={"x0": "leading edge", "x1": "trailing edge",
                           "y0": "root edge (plate only)", "y1": "tip edge (plate only)"}[key])
        p("aero.mach", base.aero.mach, unit="1", min=1.0, description="Mach number (> 1)")
        p("aero.mu_over_mach", base.aero.mu_over_mach, unit="1", min=0.0,
          description="aerodynamic damping parameter mu/M (Eqs. 6, 13)")
        p("aero.flow_angle_deg", base.aero.flow_angle_deg, unit="deg", min=-180.0, max=180.0,
          description="flow direction in the plate plane from x (0 for panel2d)")
        p("aero.damping_form", base.aero.damping_form, choices=("high-mach", "exact"),
          description="aerodynamic damping: g = sqrt(lambda mu/M) or the full Eq. 6")
        p("mesh.nx", base.mesh.nx, min=2, max=400, description="elements along the chord")
        p("mesh.ny", base.mesh.ny, min=1, max=400,
          description="elements along the span (>= 2 for a plate)")
        p("mesh.n_modes", base.mesh.n_modes, min=2, max=2000,
          description="modes of the basis of the flutter analysis")
        p("mesh.n_modes_dynamics", base.mesh.n_modes_dynamics, min=2, max=2000,
          description="modes of the basis of the time response and damage evolution")

        # ---------------------------------------------------------------- damage law
        d = {**DEFAULT_DAMAGE, **preset.get("damage", {})}
        law = base.damage_law
        p("damage.xi_uniform", base.xi_uniform, unit="1", min=0.0,
          description="initial uniform damage xi in every ply and element")
        p("damage.use_k", "k" in d,
          description="true: the growth law uses damage.k; false: k follows from damage.rate "
                      "at damage.reference_stress")
        starts = {"n": law.n, "rate": d["rate"], "reference_stress": d["reference_stress"],
                  "k": law.k, "xi_sat": law.xi_sat, "threshold": law.sigma_ref,
                  "C_m": law.C_m, "V_L": law.V_L, "alpha_ref": law.alpha_ref}
        for key, (unit, lo, text) in DAMAGE_KEYS.items():
            p(f"damage.{key}", float(starts[key]), unit=unit, min=lo, description=text)

        # ---------------------------------------------------------------- the case's gust
        g = base.gust
        p("gust.kind", g.kind, choices=("downwash", "pressure"),
          description="built-in harmonic gust of the case, amplitude sin(omega t): a "
                      "downwash angle w_g/U, or a pressure in Pa; added to the gust inputs")
        p("gust.amplitude", float(g.amplitude), min=0.0,
          description="amplitude of the built-in gust (the paper's G_A = 0.004; 0 switches "
                      "it off), in 1 (downwash) or Pa (pressure)")
        p("gust.omega", float(g.omega), unit="rad/s", min=0.0,
          description="angular frequency of the built-in gust (> 0; the paper's 120)")

        # ---------------------------------------------------------------- simulator
        settings = SimulatorSettings()
        p("time_scale", float(settings.time_scale), unit="1", min=0.0,
          description="fatigue cycles per response cycle (> 0): the damage time-scale factor")
        p("flutter_update_interval", float(settings.flutter_update_interval), unit="s",
          min=0.0, description="simulated time between damage updates and re-evaluations "
                               "of lambda_FL (> 0)")
        p("max_substep", float(settings.max_substep or 0.0), unit="s", min=0.0,
          description="largest internal step (0: automatic, 1/32 of the 6th mode's period)")

        # ---------------------------------------------------------------- inputs
        h = sum(base.layup.ply_thickness)
        d_r = preset_material.E2 * h**3
        q0 = float(dynamic_pressure(PAPER_LAMBDA, base.aero.mach, base.geometry.chord, d_r))
        self.input("q_inf", q0, unit="Pa", min=0.0,
                   description="free-stream dynamic pressure (>= 0); the start value is the "
                               "paper's operating point lambda_bar = 18")
        self.input("gust_velocity", 0.0, unit="m/s",
                   description="vertical (upward) gust velocity, enters piston theory's "
                               "downwash")
        self.input("gust_pressure", 0.0, unit="Pa",
                   description="direct gust pressure (upward load), the paper's G_A forcing")

        # ---------------------------------------------------------------- outputs
        params = [n for n, i in self.var_info.items() if i.causality == "parameter"]
        deps = {"lambda_bar": params + ["q_inf"], "flutter_margin": params + ["q_inf"],
                "lambda_fl": params, "q_flutter": params, "xi_max": params,
                "xi_mean": params, "cycles": []}
        for name, (unit, text) in OUTPUTS.items():
            self.output(name, 0.0, unit=unit, description=text, init_deps=deps.get(name))
        self.output("failed", False, description="true once the response has diverged "
                                                  "(beyond flutter): the plate has failed",
                    init_deps=[])

        self._sim: Any = None
        self._sim_key: tuple[Any, ...] | None = None

    # ------------------------------------------------------------------ helpers
    def _read_preset(self, name: str) -> dict[str, Any]:
        if not self.resources:
            raise FileNotFoundError("no resources folder given to the FMU")
        path = Path(self.resources) / "presets" / f"{name}.toml"
        return tomllib.loads(path.read_text(encoding="utf-8"))

    def _params_key(self) -> tuple[Any, ...]:
        return tuple((k, v) for k, v in sorted(self.values.items())
                     if self.var_info[k].causality == "parameter")

    def case_dict(self) -> dict[str, Any]:
        """The case described by the parameters, as a TOML-like dict for case_from_dict."""
        v = self.values
        model = v["geometry.model"]
        geometry: dict[str, Any] = {"model": model, "chord": v["geometry.chord"]}
        if model != "panel2d":
            geometry["span"] = v["geometry.span"]
        mtype = v["material.type"]
        material: dict[str, Any] = {"type": mtype, "name": v["material.name"]}
        if mtype == "orthotropic":
            material.update({k: v[f"material.{k}"] for k in MATERIAL_KEYS})
        elif mtype == "isotropic":
            material.update({k: v[f"material.{k}"] for k in ("E", "nu", "rho")})
        edge_names = ("x0", "x1") if model == "panel2d" else ("x0", "x1", "y0", "y1")
        return {
            "name": "DamagedCompositePlate",
            "geometry": geometry,
            "layup": {"angles_deg": parse_angles(v["layup.angles_deg"]),
                      "ply_thickness": v["layup.ply_thickness"]},
            "material": material,
            "edges": {k: v[f"edges.{k}"] for k in edge_names},
            "aero": {"mach": v["aero.mach"], "mu_over_mach": v["aero.mu_over_mach"],
                     "flow_angle_deg": v["aero.flow_angle_deg"],
                     "damping_form": v["aero.damping_form"]},
            "mesh": {"nx": v["mesh.nx"], "ny": v["mesh.ny"], "n_modes": v["mesh.n_modes"],
                     "n_modes_dynamics": v["mesh.n_modes_dynamics"]},
            "damage": self._damage_dict(),
        }

    def _damage_dict(self) -> dict[str, Any]:
        v = self.values
        skip = ("rate", "reference_stress") if v["damage.use_k"] else ("k",)
        out: dict[str, Any] = {"xi_uniform": v["damage.xi_uniform"]}
        out.update({k: v[f"damage.{k}"] for k in DAMAGE_KEYS if k not in skip})
        return out

    def settings(self) -> Any:
        """SimulatorSettings from the parameters (ParameterError naming the parameter)."""
        v = self.values
        h = v["max_substep"]
        if not (math.isfinite(h) and h >= 0.0):
            raise ParameterError(f"max_substep: must be a finite number >= 0 s (0: automatic), "
                                 f"got {h!r}")
        try:
            return SimulatorSettings(time_scale=v["time_scale"],
                                     flutter_update_interval=v["flutter_update_interval"],
                                     max_substep=h if h > 0.0 else None)
        except ValueError as exc:
            raise ParameterError(f"{exc}") from None

    def check_gust(self) -> None:
        """Validate the built-in gust's parameters (ParameterError naming them)."""
        v = self.values
        self.check_choice("gust.kind")
        amp, omega = v["gust.amplitude"], v["gust.omega"]
        if not (math.isfinite(amp) and amp >= 0.0):
            raise ParameterError(f"gust.amplitude: must be a finite number >= 0, got {amp!r}")
        if not (math.isfinite(omega) and omega > 0.0):
            raise ParameterError(f"gust.omega: must be a finite number > 0 rad/s, got "
                                 f"{omega!r}")

    def build_simulator(self) -> Any:
        """A new Simulator for the current parameters (ParameterError/CaseError if invalid)."""
        for name in ("geometry.model", "material.type", "aero.damping_form", "edges.x0",
                     "edges.x1", "edges.y0", "edges.y1"):
            self.check_choice(name)
        self.check_gust()
        case = case_from_dict(self.case_dict(), source="DamagedCompositePlate parameters")
        try:
            return Simulator(case, self.settings())
        except ValueError as exc:
            raise ParameterError(str(exc).replace("DamageLaw.", "damage.")) from None

    def _check_inputs(self) -> tuple[float, float, float]:
        v = self.values
        q = v["q_inf"]
        if not (math.isfinite(q) and q >= 0.0):
            raise InputError(f"q_inf: must be a finite number >= 0 Pa, got {q!r}")
        for name in ("gust_velocity", "gust_pressure"):
            if not math.isfinite(v[name]):
                raise InputError(f"{name}: must be a finite number, got {v[name]!r}")
        return q, v["gust_velocity"], v["gust_pressure"]

    def _copy_outputs(self) -> None:
        out = self._sim.outputs
        for name in OUTPUTS:
            value = float(out[name])
            if math.isfinite(value):
                self.values[name] = value
            else:
                self.log_error(f"{name}: the simulator returned {value!r}; the output keeps "
                               f"its last finite value {self.values[name]!r}")
        self.values["failed"] = bool(out["failed"])

    # ------------------------------------------------------------------ FMI hooks
    def initialize(self) -> None:
        """Build the simulator (validates every parameter) and set the initial outputs."""
        self._sim = None
        self._sim_key = None
        sim = self.build_simulator()
        self._sim = sim
        self._sim_key = self._params_key()
        try:
            q, wg, pg = self._check_inputs()
        except InputError as exc:
            self.log_warning(f"initial input ignored until the first step: {exc}")
        else:
            sim.set_inputs(q_pa=q, gust_velocity=wg, gust_pressure=pg)
        self._copy_outputs()

    def built_in_gust_pressure(self, t: float) -> float:
        """Pressure [Pa] of the case's built-in gust at time ``t`` for the current q.

        ``gust.amplitude sin(gust.omega t)`` is a downwash angle w_g/U (pressure
        (2q/beta)(M^2-2)/(M^2-1) per unit, ``aerodamage.analysis.evolution.gust_pressure_per_unit``)
        or a pressure in Pa, as in ``aerodamage.analysis.evolution.evolve``.
        """
        v = self.values
        amp = v["gust.amplitude"]
        if amp == 0.0:
            return 0.0
        kind = v["gust.kind"]
        if kind == "downwash" and v["q_inf"] == 0.0:
            return 0.0
        per_unit = gust_pressure_per_unit(self._sim.case, self._sim.lambda_bar, kind)
        return amp * math.sin(v["gust.omega"] * t) * per_unit

    def step(self, current_time: float, step_size: float) -> bool:
        """Set the inputs, advance the simulator by ``step_size``, copy the outputs.

        The inputs are held over the step (zero-order hold); the built-in gust is sampled
        at the step's midpoint.
        """
        q, wg, pg = self._check_inputs()
        self._sim.set_inputs(q_pa=q)
        pg += self.built_in_gust_pressure(current_time + 0.5 * step_size)
        self._sim.set_inputs(q_pa=q, gust_velocity=wg, gust_pressure=pg)
        ok = bool(self._sim.advance(step_size))
        self._copy_outputs()
        if not ok or self.values["failed"]:
            self.values["failed"] = True
            self.stopped = (
                f"the plate failed at t = {current_time + step_size:g} s: the operating "
                f"lambda_bar = {self.values['lambda_bar']:.6g} reached the flutter boundary "
                f"lambda_fl = {self.values['lambda_fl']:.6g} of the current damage state "
                f"(the response grows without bound); reset the FMU to start over")
            self.log_discard(f"fmi2DoStep: {self.stopped}")
            return False
        return True

    def get_model_state(self) -> Any:
        """The simulator's state (and the parameter set it belongs to)."""
        if self._sim is None:
            return None
        return {"key": self._sim_key, "sim": self._sim.get_state()}

    def set_model_state(self, state: Any) -> None:
        """Restore the simulator's state, rebuilding it if the parameters differ."""
        if state is None:
            self._sim = None
            self._sim_key = None
            return
        if self._sim is None or self._sim_key != state["key"]:
            self._sim = self.build_simulator()
            self._sim_key = state["key"]
        self._sim.set_state(state["sim"])
