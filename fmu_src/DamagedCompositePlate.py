"""FMI 2.0 co-simulation slave: a composite plate in supersonic flow with damage growth.

A thin adapter over :class:`aerodamage.analysis.simulator.Simulator` (Strganac & Kim: Kirchhoff
laminated plate, piston-theory aerodynamics, ply-level matrix-cracking damage, flutter
boundary re-evaluated as the damage grows).

Inputs: ``q_inf`` [Pa] free-stream dynamic pressure (>= 0), ``gust_velocity`` [m/s] vertical
gust velocity entering piston theory's downwash, ``gust_pressure`` [Pa] direct gust pressure
(the paper's G_A forcing).

Outputs: tip_displacement, tip_twist, midpoint_stress, max_sigma2, xi_max, xi_mean,
lambda_bar, lambda_fl, q_flutter, flutter_margin, cycles, failed (see the declarations).

Parameters: every setting of the analysis case, named as in the TOML case file
(``geometry.chord``, ``layup.angles_deg`` = "0/90/90/0", ``material.E2``, ``edges.y0``,
``aero.mach``, ``mesh.nx``, ``damage.rate``, ``gust.amplitude``, ...) and the simulator
settings ``time_scale``, ``flutter_update_interval`` and ``max_substep``, declared from the
table of :mod:`aerodamage.case.schema` (names, units, min/max, descriptions) and checked
with it: every parameter, used or not, then the rules that relate them, as for a case
file, with the same messages (``damage.xi_uniform: a number in [0, 0.783187) (below the xi
limit of AS4/3502), got 0.9``). The case's ``[gust]`` (the paper's
G_A = 0.004 sin(120 t) as a downwash angle by default) is a built-in harmonic forcing added
to the gust inputs; set ``gust.amplitude = 0`` when a gust generator drives the inputs.
Start values are those of the bundled preset ``paper-cantilever`` (read from
``resources/presets`` through ``self.resources``).

Errors: an invalid parameter is logged at error level when initialisation ends, in that
message style, and the FMU then discards every step (pythonfmu 0.7.0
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

from aerodamage.analysis.evolution import gust_pressure_per_unit
from aerodamage.analysis.simulator import Simulator, SimulatorSettings
from aerodamage.case import schema
from aerodamage.case.loader import case_from_dict
from fmi_support import GuardedSlave as Fmi2Slave
from fmi_support import InputError, ParameterError

PRESET = "paper-cantilever"
#: nondimensional dynamic pressure of the paper's cantilever runs (Figs. 7 and 9)
PAPER_LAMBDA = 18.0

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
        base = case_from_dict(self._read_preset(PRESET), source=f"{PRESET}.toml")

        # ------------------------------------------- the case and the simulator settings
        starts = schema.fmu_parameter_starts(base)
        for row in schema.FMU_PARAMETERS:
            self.parameter(row.path, starts[row.path], type=row.fmi_type, unit=row.fmi_unit,
                           min=row.fmi_min, max=row.fmi_max, description=row.fmu_description,
                           choices=row.choices or None)

        # ---------------------------------------------------------------- inputs
        q0 = base.q_of_lambda(PAPER_LAMBDA)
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
        """The case described by the parameters, as a TOML-like dict for case_from_dict
        (every parameter checked, InvalidValueError naming a bad one)."""
        return schema.fmu_case_dict(self.values)

    def settings(self) -> Any:
        """SimulatorSettings from the parameters (InvalidValueError naming a bad one)."""
        return SimulatorSettings(**schema.fmu_settings(self.values))

    def build_simulator(self) -> Any:
        """A new Simulator for the current parameters (InvalidValueError naming a bad
        parameter: ``damage.xi_uniform: a number in [0, 0.783187) ..., got 0.9``)."""
        case = case_from_dict(self.case_dict(), source="DamagedCompositePlate parameters")
        settings = self.settings()
        try:
            return Simulator(case, settings)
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
