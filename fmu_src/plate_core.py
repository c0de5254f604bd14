"""The plate FMU's adapter logic, independent of the FMI version.

Both plate FMUs -- ``DamagedCompositePlate`` (FMI 2.0, pythonfmu, ``DamagedCompositePlate.py``)
and its FMI 3.0 twin (pythonfmu3, ``DamagedCompositePlate_fmi3.py``) -- are thin slaves over
:class:`PlateCore`, which holds everything that is not FMI plumbing:

* the interface tables: :data:`INPUTS` (name -> unit, min, max, description) and
  :data:`OUTPUTS` (name -> type, unit, description): one line per variable, used by both
  FMUs; the parameters are the rows of :data:`aerodamage.case.schema.FMU_PARAMETERS`
  (names, units, ranges, descriptions, checks), with start values from the bundled preset
  :data:`PRESET` and the input ``q_inf`` at the paper's operating point :data:`PAPER_LAMBDA`;
* the parameters -> the case dict, the simulator settings and the
  :class:`aerodamage.analysis.simulator.Simulator` (:meth:`PlateCore.build_simulator`:
  every parameter checked, then the rules that relate them, as for a case file);
* the input checks (:meth:`PlateCore.check_inputs`), the transactional step
  (:meth:`PlateCore.advance`), the outputs (:meth:`PlateCore.outputs`), the failure
  message (:meth:`PlateCore.failure_message`) and the model state
  (:meth:`PlateCore.get_state` / :meth:`PlateCore.set_state`).

A new output is one line in :data:`OUTPUTS` (the Simulator's ``outputs`` must supply the
name): both FMUs declare, fill and document it from there.

The per-step path does no re-validation of the parameters and builds no dict it can avoid:
three interval tests of the inputs, one comparison with the held inputs, the Simulator's
step, one conversion of each output and one sum that proves the Real ones finite; the
checked code (check_range's messages, the output-by-output path that keeps a non-finite
Real) runs only when a test fails.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Callable, Mapping, MutableMapping
from pathlib import Path
from typing import Any

from aerodamage.analysis.simulator import OUTPUT_NAMES, Simulator, SimulatorSettings
from aerodamage.case import schema
from aerodamage.case.loader import case_from_dict
from aerodamage.kernels._native import disabled_reason
from fmu_common import InputError, ParameterError, check_range

__all__ = ["INPUTS", "OUTPUTS", "PAPER_LAMBDA", "PRESET", "OutputsLost", "PlateCore",
           "init_dependencies"]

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

#: name -> (type "Real" | "Integer" | "Boolean", unit ("" unless Real), description): the
#: outputs of both plate FMUs, in declaration order. A Real output that the Simulator
#: returns non-finite keeps its last value (logged); Integer and Boolean ones are taken
#: as they come.
OUTPUTS: dict[str, tuple[str, str, str]] = {
    "tip_displacement": ("Real", "m", "transverse displacement (+z) at the trailing edge of "
                                      "the tip"),
    "tip_twist": ("Real", "rad", "tip twist (w_leading_edge - w_trailing_edge) / chord"),
    "midpoint_stress": ("Real", "Pa", "spanwise stress sigma_y at the plate midpoint"),
    "max_sigma2": ("Real", "Pa", "largest transverse ply stress sigma_2 over the plate at "
                                 "the end of the last step"),
    "xi_max": ("Real", "1", "largest damage parameter xi over elements and plies"),
    "xi_mean": ("Real", "1", "mean damage parameter xi"),
    "lambda_bar": ("Real", "1", "nondimensional dynamic pressure of the input q_inf (Eq. 5)"),
    "lambda_fl": ("Real", "1", "flutter boundary lambda_FL of the current damage state "
                               "(Eq. 13)"),
    "q_flutter": ("Real", "Pa", "flutter dynamic pressure of the current damage state"),
    "flutter_margin": ("Real", "1", "1 - lambda_bar / lambda_fl (1 at q = 0, 0 at flutter)"),
    "cycles": ("Real", "1", "fatigue cycles counted (response cycles x time_scale)"),
    "failed": ("Boolean", "", "true once the plate has failed: flutter or a material mode "
                              "(see failure_mode)"),
    "failure_mode": ("Integer", "", "0 not failed, 1 flutter, 2 saturation (characteristic "
                                    "damage state), 3 ply_strength (Hashin)"),
}

#: what an output depends on at initialisation (FMI InitialUnknowns): "parameters",
#: "parameters+q_inf" or "none"; an output not listed depends on every parameter and input
_INIT_DEPENDS = {"lambda_bar": "parameters+q_inf", "flutter_margin": "parameters+q_inf",
                 "lambda_fl": "parameters", "q_flutter": "parameters", "xi_max": "parameters",
                 "xi_mean": "parameters", "cycles": "none", "failed": "none",
                 "failure_mode": "none"}


def init_dependencies(output: str, parameters: list[str]) -> list[str] | None:
    """The knowns output ``output`` depends on at initialisation (None: all of them)."""
    kind = _INIT_DEPENDS.get(output)
    if kind is None:
        return None
    return {"none": [], "parameters": list(parameters),
            "parameters+q_inf": [*parameters, "q_inf"]}[kind]


class OutputsLost(RuntimeError):
    """The Simulator advanced but its outputs could not be read: the FMU's state is no
    longer consistent (reset it or restore an FMU state)."""


#: ((name, type), ...) of OUTPUTS, for the per-step loop
_OUTPUT_TYPES = tuple((name, kind) for name, (kind, _, _) in OUTPUTS.items())
#: the names of the Real, Boolean and Integer OUTPUTS (each in declaration order)
_REAL_OUTPUTS = tuple(name for name, kind in _OUTPUT_TYPES if kind == "Real")
_BOOLEAN_OUTPUTS = tuple(name for name, kind in _OUTPUT_TYPES if kind == "Boolean")
_INTEGER_OUTPUTS = tuple(name for name, kind in _OUTPUT_TYPES if kind == "Integer")
if len(_REAL_OUTPUTS) + len(_BOOLEAN_OUTPUTS) + len(_INTEGER_OUTPUTS) != len(OUTPUTS):
    raise ValueError("plate_core.OUTPUTS: every type must be Real, Boolean or Integer")


def _compiled(expression: str) -> Callable[[tuple[Any, ...]], Any]:
    """``lambda v: <expression>``: the per-step reads of a Simulator.output_values tuple
    ``v`` as one expression each, generated from OUTPUTS below (a dict display with
    constant keys, a chain of additions: about half the cost of dict(zip(...)) and of
    sum(itemgetter(...)), the FMU's per-step floor being ~11 us)."""
    fn: Callable[[tuple[Any, ...]], Any] = eval(f"lambda v: {expression}", {})
    return fn


#: every output must be one of the Simulator's (ValueError here otherwise)
_INDEX = {name: OUTPUT_NAMES.index(name) for name in OUTPUTS}
#: Simulator.output_values -> the dict of OUTPUTS (declaration order), and the sum of the
#: Real ones (finite only if every one is; floats only: the Simulator's tuple is typed)
_outputs_of = _compiled("{" + ", ".join(f"{name!r}: v[{_INDEX[name]}]" for name in OUTPUTS)
                        + "}")
_real_sum = _compiled(" + ".join(f"v[{_INDEX[name]}]" for name in _REAL_OUTPUTS) or "0.0")
_INPUT_CHECKS = tuple((name, lo, hi, unit) for name, (unit, lo, hi, _) in INPUTS.items())
#: the inputs' bounds are finite, so ``lo <= v <= hi`` is False for NaN and inf: the whole
#: check of check_range (the per-step test of :meth:`PlateCore.check_inputs`); checked
#: here, not asserted, so that it holds under ``python -O`` too
if not all(math.isfinite(lo) and math.isfinite(hi) for _, lo, hi, _ in _INPUT_CHECKS):
    raise ValueError("plate_core.INPUTS: the bounds must be finite numbers "
                     "(PlateCore.check_inputs relies on it)")


class PlateCore:
    """The plate's adapter state over one :class:`Simulator`, shared by both FMI versions.

    ``values`` is the slave's name -> value mapping (parameters, inputs, outputs): the core
    reads parameters and inputs from it and returns new outputs; the slave commits them.
    ``log_error`` sends an error-level message to the host.
    """

    def __init__(self, resources: str | None, log_error: Callable[[str], None]) -> None:
        self.log_error = log_error
        #: the case of the bundled preset (the start values)
        self.base = case_from_dict(self._read_preset(resources, PRESET),
                                   source=f"{PRESET}.toml")
        self.sim: Any = None
        self.key: tuple[Any, ...] | None = None
        #: the inputs the simulator holds (None: not known, e.g. never set)
        self.held: tuple[float, float, float] | None = None

    # ------------------------------------------------------------------ declarations
    def parameter_starts(self) -> dict[str, Any]:
        """schema path -> start value of every FMU parameter (the preset's)."""
        return schema.fmu_parameter_starts(self.base)

    def input_start(self, name: str) -> float:
        """The start value of input ``name``: q_inf at lambda_bar = 18, the gusts 0."""
        return self.base.q_of_lambda(PAPER_LAMBDA) if name == "q_inf" else 0.0

    @staticmethod
    def _read_preset(resources: str | None, name: str) -> dict[str, Any]:
        if not resources:
            raise FileNotFoundError("no resources folder given to the FMU")
        path = Path(resources) / "presets" / f"{name}.toml"
        return tomllib.loads(path.read_text(encoding="utf-8"))

    # ------------------------------------------------------------------ parameters
    @staticmethod
    def params_key(values: Mapping[str, Any]) -> tuple[Any, ...]:
        """The parameter values (the identity of a simulator)."""
        return tuple((row.path, values[row.path]) for row in schema.FMU_PARAMETERS)

    @staticmethod
    def case_dict(values: Mapping[str, Any]) -> dict[str, Any]:
        """The case described by the parameters, as a TOML-like dict for case_from_dict
        (every parameter checked, InvalidValueError naming a bad one)."""
        return schema.fmu_case_dict(values)

    @staticmethod
    def settings(values: Mapping[str, Any]) -> SimulatorSettings:
        """SimulatorSettings from the parameters (InvalidValueError naming a bad one)."""
        return SimulatorSettings(**schema.fmu_settings(values))

    def build_simulator(self, values: Mapping[str, Any]) -> Simulator:
        """A new Simulator for the parameters in ``values`` (InvalidValueError naming a
        bad parameter: ``damage.xi_uniform: a number in [0, 0.783187) ..., got 0.9``)."""
        case = case_from_dict(self.case_dict(values), source="DamagedCompositePlate parameters")
        settings = self.settings(values)
        try:
            return Simulator(case, settings)
        except ValueError as exc:
            raise ParameterError(str(exc).replace("DamageLaw.", "damage.")) from None

    # ------------------------------------------------------------------ inputs
    @staticmethod
    def check_inputs(values: Mapping[str, Any]) -> tuple[float, float, float]:
        """(q_inf, gust_velocity, gust_pressure), or InputError naming the first input that
        is NaN, infinite or out of its range: ``q_inf: a number in [0, 1e+07] Pa, got 1e+30``.
        """
        (n0, lo0, hi0, u0), (n1, lo1, hi1, u1), (n2, lo2, hi2, u2) = _INPUT_CHECKS
        q, wg, pg = float(values[n0]), float(values[n1]), float(values[n2])
        if lo0 <= q <= hi0 and lo1 <= wg <= hi1 and lo2 <= pg <= hi2:  # finite, in range
            return q, wg, pg
        return (check_range(n0, values[n0], lo0, hi0, unit=u0, error=InputError),
                check_range(n1, values[n1], lo1, hi1, unit=u1, error=InputError),
                check_range(n2, values[n2], lo2, hi2, unit=u2, error=InputError))

    def blas_free_step(self, values: Mapping[str, Any], dt: float) -> bool:
        """Whether :meth:`advance` (values, dt) will call no BLAS routine that can run
        threaded: the inputs of ``values`` are the held ones (no new q∞ to set up) and the
        Simulator says so for dt (:meth:`Simulator.blas_free`); the slaves' fmi2DoStep /
        fmi3DoStep then skip the BLAS thread guard."""
        sim, held = self.sim, self.held
        (n0, _, _, _), (n1, _, _, _), (n2, _, _, _) = _INPUT_CHECKS
        return (sim is not None and held is not None
                and (values[n0], values[n1], values[n2]) == held and sim.blas_free(dt))

    def _set_held(self, inputs: tuple[float, float, float]) -> None:
        q, wg, pg = inputs
        self.sim.set_inputs(q_pa=q, gust_velocity=wg, gust_pressure=pg)
        self.held = inputs

    # ------------------------------------------------------------------ life cycle
    def initialize(self, values: Mapping[str, Any]) -> tuple[dict[str, Any], str | None]:
        """Build the simulator for the parameters (ParameterError / InvalidValueError naming
        a bad one); -> (the initial outputs, a warning for the host or None: why the initial
        inputs were not used, and that the compiled kernels are not loaded (unless
        AERODAMAGE_NATIVE=0 says so)).
        """
        self.sim = None
        self.key = None
        self.held = None
        sim = self.build_simulator(values)
        self.sim = sim
        self.key = self.params_key(values)
        unused = None
        try:
            inputs = self.check_inputs(values)
        except InputError as exc:
            unused = f"initial input not used (the first step will refuse it): {exc}"
        else:
            self._set_held(inputs)
        why = disabled_reason()
        if why and not why.startswith("disabled by"):  # (AERODAMAGE_NATIVE=0: on purpose)
            slow = (f"the compiled kernels are not loaded ({why}): their numpy twins run, with "
                    "the same results, ~2x slower per step")
            unused = slow if unused is None else f"{unused}; {slow}"
        return self.outputs(values), unused

    def advance(self, values: Mapping[str, Any], dt: float) -> tuple[bool, dict[str, Any]]:
        """Advance the simulator by ``dt`` [s] with the inputs of ``values`` held over the
        step; -> (step completed without failure, the new outputs to commit).

        Transactional: if it raises (InputError for a bad input, or anything inside the
        Simulator, whose step is transactional), the simulator is as it was before the call,
        held inputs included. OutputsLost if the step was taken but the outputs could not be
        read. ``ok`` False means the plate failed (``failed`` is then True).
        """
        inputs = self.check_inputs(values)
        held = self.held
        sim = self.sim
        snapshot = None
        if inputs != held:
            if held is None:  # the simulator's held inputs are not known: keep its state
                snapshot = sim.get_state()
            self._set_held(inputs)
        try:
            ok = bool(sim.advance(dt))
        except BaseException:
            if snapshot is not None:
                sim.set_state(snapshot)
                self.held = None
            elif inputs != held and held is not None:
                self._set_held(held)
            raise
        try:
            new = self.outputs(values)
        except BaseException as exc:
            raise OutputsLost(f"the step was taken but its outputs could not be read "
                              f"({type(exc).__name__}: {exc}); the FMU's state is no longer "
                              f"consistent: reset it or restore an FMU state") from exc
        if not (ok and not new["failed"]):
            new["failed"] = True
            ok = False
        return ok, new

    def outputs(self, values: Mapping[str, Any]) -> dict[str, Any]:
        """The simulator's outputs as FMU values (a non-finite Real keeps its last value in
        ``values``, logged at error level).

        The per-step case -- every Real finite -- is one sum: a sum of floats is finite
        only if every term is (an inf or a NaN term makes it inf or NaN); a sum that is not
        finite (a non-finite term, or finite terms whose sum overflows) takes the
        output-by-output path, which keeps and logs each non-finite one. The Simulator's
        values come as one tuple (``Simulator.output_values``, already Python floats, bool
        and int: no conversion; the sum and the dict are one generated expression each,
        :func:`_compiled`); a simulator without it gives its ``outputs`` dict, each output
        converted."""
        sim = self.sim
        read = getattr(sim, "output_values", None)
        if read is not None:  # a Simulator: its tuple, typed (Python float, bool, int)
            vals = read()
            if not math.isfinite(_real_sum(vals)):
                return self._checked_outputs(dict(zip(OUTPUT_NAMES, vals, strict=True)),
                                             values)
            new: dict[str, Any] = _outputs_of(vals)
            return new
        out = sim.outputs  # any other simulator (a stand-in): its dict, converted
        new = {name: float(out[name]) for name in _REAL_OUTPUTS}
        if not math.isfinite(sum(new.values())):
            return self._checked_outputs(out, values)
        for name in _BOOLEAN_OUTPUTS:
            new[name] = bool(out[name])
        for name in _INTEGER_OUTPUTS:
            new[name] = int(out[name])
        return new

    def _checked_outputs(self, out: Mapping[str, Any],
                         values: Mapping[str, Any]) -> dict[str, Any]:
        """:meth:`outputs` one output at a time: a non-finite Real keeps its last value."""
        new: dict[str, Any] = {}
        for name, kind in _OUTPUT_TYPES:
            raw = out[name]
            if kind == "Real":
                value = float(raw)
                if not math.isfinite(value):
                    new[name] = values[name]
                    self.log_error(f"{name}: the simulator returned {value!r}; the output "
                                   f"keeps its last finite value {values[name]!r}")
                    continue
                new[name] = value
            elif kind == "Boolean":
                new[name] = bool(raw)
            else:
                new[name] = int(raw)
        return new

    def failure_message(self, values: Mapping[str, Any], t: float) -> str:
        """Why the plate failed: the Simulator's message (naming q_inf, q_flutter and the
        time), or one built from the outputs in ``values``."""
        why = getattr(self.sim, "failure", None)
        if not why:
            v = values
            why = (f"the plate failed at t = {t:.6g} s: q_inf = {v['q_inf']:.6g} Pa reached "
                   f"the flutter dynamic pressure q_flutter = {v['q_flutter']:.6g} Pa of the "
                   f"current damage state (lambda_bar = {v['lambda_bar']:.6g}, lambda_fl = "
                   f"{v['lambda_fl']:.6g}): the response grows without bound")
        return (f"{why}; the FMU takes no further step (reset it, or restore an earlier FMU "
                f"state, to go on)")

    # ------------------------------------------------------------------ model state
    def get_state(self) -> Any:
        """The simulator's state (and the parameter set it belongs to), or None."""
        if self.sim is None:
            return None
        return {"key": self.key, "sim": self.sim.get_state(), "held": self.held}

    def set_state(self, state: Any, values: MutableMapping[str, Any]) -> None:
        """Restore a state of :meth:`get_state`, rebuilding the simulator from the
        parameters in ``values`` (already restored) if they differ; the current simulator
        is kept if that fails."""
        if state is None:
            self.sim = None
            self.key = None
            self.held = None
            return
        sim = self.sim
        if sim is None or self.key != state["key"]:
            sim = self.build_simulator(values)
        sim.set_state(state["sim"])
        self.sim, self.key, self.held = sim, state["key"], state.get("held")

