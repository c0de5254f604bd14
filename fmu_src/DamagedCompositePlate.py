"""FMI 2.0 co-simulation slave: a composite plate in supersonic flow with damage growth.

A thin adapter over :class:`aerodamage.analysis.simulator.Simulator` (Strganac & Kim: Kirchhoff
laminated plate, piston-theory aerodynamics, ply-level matrix-cracking damage, flutter
boundary re-evaluated as the damage grows).

Inputs: ``q_inf`` [Pa] free-stream dynamic pressure, ``gust_velocity`` [m/s] vertical gust
velocity entering piston theory's downwash, ``gust_pressure`` [Pa] direct gust pressure. Each
is held constant over a communication step (zero-order hold, the FMI convention for
co-simulation inputs) and must lie in its declared range (:data:`INPUTS`).

Outputs: tip_displacement, tip_twist, midpoint_stress, max_sigma2, xi_max, xi_mean,
lambda_bar, lambda_fl, q_flutter, flutter_margin, cycles, failed (see the declarations).

Parameters: every setting of the analysis case, named as in the TOML case file
(``geometry.chord``, ``layup.angles_deg`` = "0/90/90/0", ``material.E2``, ``edges.y0``,
``aero.mach``, ``mesh.nx``, ``damage.rate``, ``gust.amplitude``, ...) and the simulator
settings (``time_scale``, ``flutter_update_interval``, ``max_substep``, ...), declared from
the table of :mod:`aerodamage.case.schema` (names, units, min/max, descriptions) and checked
with it: every parameter, used or not, then the rules that relate them, as for a case
file, with the same messages (``damage.xi_uniform: a number in [0, 0.783187) (below the xi
limit of AS4/3502), got 0.9``). The case's ``[gust]`` (the paper's G_A = 0.004 sin(120 t) as
a downwash angle by default) is a built-in harmonic forcing that the Simulator integrates
inside every step, on top of the gust inputs, so the results do not depend on the
communication step; set ``gust.amplitude = 0`` when a gust generator drives the inputs.
Start values are those of the bundled preset ``paper-cantilever`` (read from
``resources/presets`` through ``self.resources``).

Errors (see ``fmi_support``): an invalid parameter is logged at error level when
initialisation ends, in that message style, and the FMU then discards every step (pythonfmu
0.7.0 cannot return fmi2Error); an input that is NaN, infinite or outside its range makes that
step return fmi2Discard with an error message naming the input, its value and the range, and
leaves the state unchanged, so the step can be retried; so does a step that fails inside the
Simulator (the Simulator's step is transactional, the outputs are committed only after it
succeeded). A q_inf at or beyond flutter makes the step return fmi2Discard with
``failed = true``, finite outputs and a message naming q_inf and q_flutter. Error messages
reach the host with logging off too.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

from pythonfmu import DefaultExperiment

from aerodamage.analysis.simulator import Simulator, SimulatorSettings
from aerodamage.case import schema
from aerodamage.case.loader import case_from_dict
from fmi_support import GuardedSlave as Fmi2Slave
from fmi_support import InputError, ParameterError, check_range

PRESET = "paper-cantilever"
#: nondimensional dynamic pressure of the paper's cantilever runs (Figs. 7 and 9)
PAPER_LAMBDA = 18.0

_HOLD = ("; held constant over each communication step (zero-order hold, the FMI "
         "convention)")
#: name -> (unit, min, max, description). The bounds are physical: no atmospheric flight
#: reaches q = 1e7 Pa (q = 0.7 p M^2 is 1.8e6 Pa at Mach 5 and 1e7 Pa at Mach 12 at sea
#: level, far beyond linear piston theory), no gust load exceeds that dynamic pressure, and
#: vertical gusts are tens of m/s (certification design gusts ~17 m/s EAS; the severest
#: measured ~50 m/s): 1000 m/s is beyond any flow speed at which w_g/U is small.
INPUTS: dict[str, tuple[str, float, float, str]] = {
    "q_inf": ("Pa", 0.0, 1.0e7,
              "free-stream dynamic pressure in [0, 1e7] Pa (1e7 Pa is q at Mach 12 at sea "
              "level, beyond atmospheric flight); the start value is the paper's operating "
              "point lambda_bar = 18" + _HOLD),
    "gust_velocity": ("m/s", -1.0e3, 1.0e3,
                      "vertical (upward) gust velocity in [-1000, 1000] m/s (atmospheric "
                      "gusts are tens of m/s), enters piston theory's downwash" + _HOLD
                      + "; the built-in gust [gust] is added inside the step"),
    "gust_pressure": ("Pa", -1.0e7, 1.0e7,
                      "direct gust pressure (upward load) in [-1e7, 1e7] Pa (no gust load "
                      "exceeds the largest dynamic pressure), the paper's G_A forcing"
                      + _HOLD + "; the built-in gust [gust] is added inside the step"),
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


class DamagedCompositePlate(Fmi2Slave):
    """Composite plate flutter with damage growth (Strganac & Kim) as an FMI 2.0 slave."""

    description = ("Cantilevered or panel composite laminate in supersonic flow (piston "
                   "theory) with matrix-cracking damage growth and an evolving flutter "
                   "boundary (Strganac & Kim)")
    version = "0.1.0"
    #: the paper's cantilever at lambda_bar = 18 under its gust G_A (the start values); 26
    #: communication steps per period of the 120 rad/s gust
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=1.0, step_size=0.002)
    #: the packages this FMU bundles in resources/ (checked against modelDescription.xml)
    bundled_modules = (Fmi2Slave.__module__, Simulator.__module__.partition(".")[0])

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
        for name, (unit, lo, hi, text) in INPUTS.items():
            self.input(name, q0 if name == "q_inf" else 0.0, unit=unit, min=lo, max=hi,
                       description=text)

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
        #: the inputs the simulator holds (None: not known, e.g. never set)
        self._held: tuple[float, float, float] | None = None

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

    def check_inputs(self) -> tuple[float, float, float]:
        """(q_inf, gust_velocity, gust_pressure), or InputError naming the first input that
        is NaN, infinite or out of its range: ``q_inf: a number in [0, 1e+07] Pa, got 1e+30``.
        """
        v = self.values
        q, wg, pg = (check_range(name, v[name], lo, hi, unit=unit, error=InputError)
                     for name, (unit, lo, hi, _) in INPUTS.items())
        return q, wg, pg

    def _outputs(self) -> dict[str, Any]:
        """The simulator's outputs as FMU values (a non-finite one keeps its last value)."""
        out = self._sim.outputs
        new: dict[str, Any] = {}
        for name in OUTPUTS:
            value = float(out[name])
            if math.isfinite(value):
                new[name] = value
            else:
                new[name] = self.values[name]
                self.log_error(f"{name}: the simulator returned {value!r}; the output keeps "
                               f"its last finite value {self.values[name]!r}")
        new["failed"] = bool(out["failed"])
        return new

    def _set_held(self, inputs: tuple[float, float, float]) -> None:
        q, wg, pg = inputs
        self._sim.set_inputs(q_pa=q, gust_velocity=wg, gust_pressure=pg)
        self._held = inputs

    def _failure_message(self, t: float) -> str:
        """Why the plate failed: the Simulator's message (naming q_inf, q_flutter and the
        time), or one built from the outputs."""
        why = getattr(self._sim, "failure", None)
        if not why:
            v = self.values
            why = (f"the plate failed at t = {t:.6g} s: q_inf = {v['q_inf']:.6g} Pa reached "
                   f"the flutter dynamic pressure q_flutter = {v['q_flutter']:.6g} Pa of the "
                   f"current damage state (lambda_bar = {v['lambda_bar']:.6g}, lambda_fl = "
                   f"{v['lambda_fl']:.6g}): the response grows without bound")
        return (f"{why}; the FMU takes no further step (reset it, or restore an earlier FMU "
                f"state, to go on)")

    # ------------------------------------------------------------------ FMI hooks
    def initialize(self) -> None:
        """Build the simulator (validates every parameter) and set the initial outputs."""
        self._sim = None
        self._sim_key = None
        self._held = None
        sim = self.build_simulator()
        self._sim = sim
        self._sim_key = self._params_key()
        try:
            inputs = self.check_inputs()
        except InputError as exc:
            self.log_warning(f"fmi2ExitInitializationMode: initial input not used (the first "
                             f"step will refuse it): {exc}")
        else:
            self._set_held(inputs)
        self.values.update(self._outputs())

    def step(self, current_time: float, step_size: float) -> bool:
        """Advance the simulator by ``step_size`` with the inputs held over the step; the
        outputs are committed only when the simulator's step succeeded.

        A step that raises (InputError, or anything inside the Simulator, whose step is
        transactional) leaves the simulator as it was before the call, held inputs
        included. A failure beyond flutter commits the outputs with ``failed = true`` and
        stops the FMU.
        """
        inputs = self.check_inputs()
        held = self._held
        snapshot = None
        if inputs != held:
            if held is None:  # the simulator's held inputs are not known: keep its state
                snapshot = self._sim.get_state()
            self._set_held(inputs)
        try:
            ok = bool(self._sim.advance(step_size))
        except BaseException:
            if snapshot is not None:
                self._sim.set_state(snapshot)
                self._held = None
            elif inputs != held and held is not None:
                self._set_held(held)
            raise
        try:
            new = self._outputs()
        except BaseException as exc:  # the simulator advanced, but its outputs are lost
            self.enter_error(f"fmi2DoStep at t={current_time!r}: the step was taken but its "
                             f"outputs could not be read ({type(exc).__name__}: {exc}); the "
                             f"FMU's state is no longer consistent: reset it or restore an "
                             f"FMU state")
            return False
        self.values.update(new)
        if ok and not new["failed"]:
            return True
        self.values["failed"] = True
        self.stopped = self._failure_message(current_time + step_size)
        self.log_error(f"fmi2DoStep at t={current_time!r}: {self.stopped}")
        return False

    def get_model_state(self) -> Any:
        """The simulator's state (and the parameter set it belongs to)."""
        if self._sim is None:
            return None
        return {"key": self._sim_key, "sim": self._sim.get_state(), "held": self._held}

    def set_model_state(self, state: Any) -> None:
        """Restore the simulator's state, rebuilding it if the parameters differ (the
        current simulator is kept if that fails)."""
        if state is None:
            self._sim = None
            self._sim_key = None
            self._held = None
            return
        sim = self._sim
        if sim is None or self._sim_key != state["key"]:
            sim = self.build_simulator()
        sim.set_state(state["sim"])
        self._sim, self._sim_key, self._held = sim, state["key"], state.get("held")
