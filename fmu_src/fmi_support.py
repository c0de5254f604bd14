"""A pythonfmu ``Fmi2Slave`` base class that fills in what pythonfmu 0.7.0 leaves out.

Both FMUs of the project (``DamagedCompositePlate`` and ``AerodamageGustGenerator``) derive
from :class:`GuardedSlave`. It adds

* **declared variables** (:meth:`GuardedSlave.declare`): type, causality, variability, initial,
  unit, min, max, nominal and description in one call, checked against the table of legal
  causality/variability/initial combinations of FMI 2.0 (section 2.2.7). Values live in a plain
  dict (``self.values``), so the whole state pickles.
* **a complete modelDescription.xml** (:meth:`GuardedSlave.to_xml`): ``UnitDefinitions`` (right
  after ``CoSimulation``), unit/min/max/nominal attributes, ``DefaultExperiment``,
  ``ModelStructure`` with ``Outputs`` and the ``InitialUnknowns`` FMI 2.0 requires, and no
  generation time stamp, so that an unchanged model gives a byte-identical file.
* **FMU state** (get/set/serialize): a deep copy of the *whole* Python state, pickled.
* **an error guard**: no exception ever leaves a method the C++ wrapper calls. pythonfmu 0.7.0
  turns any exception into ``fmi2Fatal`` and then frees the Python object; a later call
  (libcosim calls ``fmi2Terminate``) touches freed memory. Instead every failure is logged at
  error level with the variable's name and allowed range, and surfaces as a status the wrapper
  can express: a step that cannot be taken returns ``False`` (``fmi2Discard``).

  pythonfmu 0.7.0 has no way for Python code to return ``fmi2Error`` from any function (only
  an exception, i.e. ``fmi2Fatal``). So an invalid parameter is reported by an error-level log
  message in ``fmi2ExitInitializationMode`` and the FMU then refuses every step
  (``fmi2Discard``) until it is reset; the outputs keep their finite initial values.
* log messages with '%' escaped (hosts format the message printf-style; a stray "%s"
  crashes FMPy's logger proxy);
* sub-stepping helpers that use ``round(dt / h)`` (masters pass steps such as
  0.010000000000000009, for which ``ceil`` would take an extra tiny step).

Resources are found through ``self.resources`` (never ``__file__``: FMPy deletes its unpack
folder after a run while the module stays cached).
"""

from __future__ import annotations

import copy
import math
import pickle
import traceback
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Boolean, Fmi2Slave, Integer, Real, String
from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Status, Fmi2Variability

__all__ = [
    "UNITS",
    "GuardedSlave",
    "InputError",
    "ParameterError",
    "VariableInfo",
    "check_finite",
    "check_range",
    "split_step",
]

# Units used by the project's FMUs: name -> (SI base-unit exponents, factor, offset).
# FMI 2.0: value_in_base_units = factor * value + offset.
UNITS: dict[str, tuple[dict[str, int], float, float]] = {
    "1": ({}, 1.0, 0.0),
    "m": ({"m": 1}, 1.0, 0.0),
    "s": ({"s": 1}, 1.0, 0.0),
    "Hz": ({"s": -1}, 1.0, 0.0),
    "rad": ({"rad": 1}, 1.0, 0.0),
    "rad/s": ({"s": -1, "rad": 1}, 1.0, 0.0),
    "deg": ({"rad": 1}, math.pi / 180.0, 0.0),
    "Pa": ({"kg": 1, "m": -1, "s": -2}, 1.0, 0.0),
    "m/s": ({"m": 1, "s": -1}, 1.0, 0.0),
    "kg/m3": ({"kg": 1, "m": -3}, 1.0, 0.0),
    "m3": ({"m": 3}, 1.0, 0.0),
    "1/(Pa.m2)": ({"kg": -1, "m": -1, "s": 2}, 1.0, 0.0),
}
_BASE_UNIT_ORDER = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")

_TYPES = {"Real": Real, "Integer": Integer, "Boolean": Boolean, "String": String}

# FMI 2.0 section 2.2.7: legal variability per causality, and legal initial per causality
# (None = attribute not given; the first entry is the default the slave writes out).
_LEGAL_VARIABILITY = {
    "parameter": ("fixed", "tunable"),
    "calculatedParameter": ("fixed", "tunable"),
    "input": ("discrete", "continuous"),
    "output": ("constant", "discrete", "continuous"),
    "local": ("constant", "fixed", "tunable", "discrete", "continuous"),
}
_LEGAL_INITIAL = {
    "parameter": (None, "exact"),
    "calculatedParameter": ("calculated", "approx"),
    "input": (None,),
    "output": ("calculated", "exact", "approx"),
    "local": ("calculated", "exact", "approx"),
}


class ParameterError(ValueError):
    """A parameter value outside its allowed range; the message names the parameter."""


class InputError(ValueError):
    """An input value (NaN, inf, out of range); the message names the input."""


# The message style of the project's one validation policy, ``aerodamage.checks``:
# ``<name>: <what is allowed>, got <value>``. The gust generator's FMU bundles no aerodamage
# package, so this module writes the same messages itself; tests/test_checks.py checks that
# check_range and aerodamage.checks.check_number give identical messages.
def _g(x: float) -> str:
    return f"{x:.6g}"


def _show(value: float) -> str:
    return _g(value) if math.isfinite(value) else repr(value)


def _allowed(lo: float | None, hi: float | None, lo_open: bool, hi_open: bool,
             unit: str) -> str:
    if lo is None and hi is None:
        text = "a finite number"
    elif hi is None:
        assert lo is not None
        text = f"a number {'>' if lo_open else '>='} {_g(lo)}"
    elif lo is None:
        text = f"a number {'<' if hi_open else '<='} {_g(hi)}"
    else:
        text = (f"a number in {'(' if lo_open else '['}{_g(lo)}, {_g(hi)}"
                f"{')' if hi_open else ']'}")
    return f"{text} {unit}" if unit else text


def check_finite(name: str, value: float, *, error: type[ValueError] = InputError) -> float:
    """``value`` as a float, or ``error`` (default :class:`InputError`) naming ``name`` if it
    is NaN or inf: ``gust_velocity: a finite number, got nan``."""
    return check_range(name, value, error=error)


def check_range(name: str, value: float, lo: float | None = None, hi: float | None = None,
                *, lo_open: bool = False, hi_open: bool = False, unit: str = "",
                error: type[ValueError] = ParameterError) -> float:
    """``value`` as a finite float within [lo, hi] (``*_open``: the end excluded).

    Raises ``error`` (default :class:`ParameterError`) with the message
    ``<name>: <allowed interval> [unit], got <value>``, e.g. ``L_w: a number > 0 m, got 0``.
    """
    v = float(value)
    bad = (not math.isfinite(v)
           or (lo is not None and (v <= lo if lo_open else v < lo))
           or (hi is not None and (v >= hi if hi_open else v > hi)))
    if bad:
        raise error(f"{name}: {_allowed(lo, hi, lo_open, hi_open, unit)}, got {_show(v)}")
    return v


def split_step(dt: float, h: float) -> tuple[int, float]:
    """Split a communication step ``dt`` into ``n = max(1, round(dt / h))`` equal sub-steps.

    Returns ``(n, dt / n)``. ``round`` (not ``ceil``) keeps a step such as
    0.010000000000000009 with h = 0.01 a single sub-step.
    """
    check_range("communication step size", dt, 0.0, lo_open=True, unit="s", error=InputError)
    check_range("internal step", h, 0.0, lo_open=True, unit="s")
    n = max(1, round(dt / h))
    return n, dt / n


@dataclass
class VariableInfo:
    """Everything the model description says about one variable."""

    name: str
    type: str
    causality: str
    variability: str
    initial: str | None
    start: Any
    unit: str | None = None
    min: float | int | None = None
    max: float | int | None = None
    nominal: float | None = None
    description: str | None = None
    init_deps: tuple[str, ...] | None = None
    choices: tuple[str, ...] | None = None
    value_reference: int = -1


def _fmt_number(value: float | int, type_: str) -> str:
    return str(int(value)) if type_ == "Integer" else repr(float(value))


def _kinds(name: str, start: Any, causality: str, type_: str | None,
           variability: str | None, initial: str | None) -> tuple[str, str, str | None]:
    """FMI type, variability and initial of a declaration, defaults filled in; ValueError
    for an illegal combination (FMI 2.0 section 2.2.7)."""
    if type_ is None:
        type_ = ("Boolean" if isinstance(start, bool) else "Integer" if isinstance(start, int)
                 else "String" if isinstance(start, str) else "Real")
    if type_ not in _TYPES:
        raise ValueError(f"{name}: unknown type {type_!r}")
    if causality not in _LEGAL_VARIABILITY:
        raise ValueError(f"{name}: unknown causality {causality!r}")
    if variability is None:
        variability = ("fixed" if causality in ("parameter", "calculatedParameter")
                       else "continuous" if type_ == "Real" else "discrete")
    if variability not in _LEGAL_VARIABILITY[causality]:
        raise ValueError(f"{name}: variability {variability!r} is illegal for causality "
                         f"{causality!r}; allowed: {_LEGAL_VARIABILITY[causality]}")
    if type_ != "Real" and variability == "continuous":
        raise ValueError(f"{name}: a {type_} variable cannot be continuous")
    if initial is None:
        initial = ("exact" if causality == "output" and variability == "constant"
                   else _LEGAL_INITIAL[causality][0])
    if initial not in _LEGAL_INITIAL[causality]:
        raise ValueError(f"{name}: initial {initial!r} is illegal for causality "
                         f"{causality!r}; allowed: {_LEGAL_INITIAL[causality]}")
    if variability == "constant" and initial != "exact":
        raise ValueError(f"{name}: a constant needs initial='exact'")
    return type_, variability, initial


class GuardedSlave(Fmi2Slave):
    """Base class of the project's FMUs (see the module docstring).

    A subclass declares its variables in ``__init__`` with :meth:`declare` (or the
    :meth:`parameter`, :meth:`input`, :meth:`output` short-hands) and implements

    * :meth:`initialize` -- called by ``fmi2ExitInitializationMode``; validate the parameters
      (raise :class:`ParameterError`/``ValueError`` with a message naming the parameter) and
      build the model;
    * :meth:`step` -- advance from ``t`` by ``dt``; return ``False`` for a step that could not
      be completed (fmi2Discard); raise :class:`InputError` for a bad input;
    * :meth:`get_model_state` / :meth:`set_model_state` -- the Python state beyond
      ``self.values`` (both optional; the default keeps nothing else).

    Anything raised by these methods is caught here and logged at error level.
    """

    #: class attributes read by pythonfmu's ``to_xml`` (strings, or None)
    author: str | None = "aerodamage developers"
    license: str | None = "MIT"
    version: str | None = None
    copyright: str | None = None
    description: str | None = None

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.values: dict[str, Any] = {}
        self.var_info: dict[str, VariableInfo] = {}
        self._info_by_vr: dict[int, VariableInfo] = {}
        self.initialized = False
        self.init_error: str | None = None
        self.stopped: str | None = None  # set once the model cannot continue (e.g. failed)
        self._init_values: dict[str, Any] = {}
        self.start_time = 0.0
        self.current_time = 0.0

    # ------------------------------------------------------------------ declarations
    def declare(
        self,
        name: str,
        start: Any,
        *,
        causality: str,
        type: str | None = None,  # the FMI attribute name
        variability: str | None = None,
        initial: str | None = None,
        unit: str | None = None,
        min: float | int | None = None,
        max: float | int | None = None,
        nominal: float | None = None,
        description: str | None = None,
        init_deps: Iterable[str] | None = None,
        choices: Sequence[str] | None = None,
    ) -> VariableInfo:
        """Declare and register one variable with start value ``start``.

        ``type`` defaults from the start value (float -> Real, bool -> Boolean, int ->
        Integer, str -> String). ``variability`` defaults to ``fixed`` for parameters,
        ``continuous`` for Real and ``discrete`` for other inputs/outputs. ``initial``
        defaults to the FMI default of the causality. ``init_deps`` names the knowns (inputs,
        parameters) an output depends on at initialisation (``None``: all of them);
        ``choices`` lists the allowed values of a String parameter (documented in its
        description and checked by :meth:`check_choice`). Raises ``ValueError`` for an
        illegal combination (a programming error, caught when the FMU is built).
        """
        type, variability, initial = _kinds(name, start, causality, type, variability,
                                            initial)
        if unit is not None and unit not in UNITS:
            raise ValueError(f"{name}: unit {unit!r} is not in fmi_support.UNITS")
        if unit is not None and type != "Real":
            raise ValueError(f"{name}: only Real variables carry a unit")
        if name in self.var_info:
            raise ValueError(f"{name}: declared twice")
        if choices is not None:
            choices = tuple(choices)
            text = "one of: " + ", ".join(choices)
            description = f"{description} ({text})" if description else text
        info = VariableInfo(
            name=name, type=type, causality=causality, variability=variability,
            initial=initial, start=start, unit=unit, min=min, max=max, nominal=nominal,
            description=description,
            init_deps=None if init_deps is None else tuple(init_deps), choices=choices)
        self.values[name] = self._coerce(type, start)
        self._register(info)
        return info

    def _register(self, info: VariableInfo) -> None:
        """Register ``info`` with pythonfmu (getter and setter on ``self.values``)."""
        name = info.name

        def getter(key: str = name) -> Any:
            return self.values[key]

        def setter(value: Any, key: str = name) -> None:
            self.values[key] = value

        settable = info.causality in ("parameter", "input")
        kwargs: dict[str, Any] = dict(
            causality=Fmi2Causality[info.causality],
            variability=Fmi2Variability[info.variability],
            description=info.description,
            getter=getter,
            setter=setter if settable else (lambda value: None),
        )
        # pythonfmu writes the initial attribute only when given; leave FMI defaults implicit
        if info.initial is not None and info.initial != _LEGAL_INITIAL[info.causality][0]:
            kwargs["initial"] = Fmi2Initial[info.initial]
        var = _TYPES[info.type](name, **kwargs)
        self.register_variable(var, nested=False)
        info.value_reference = var.value_reference
        self.var_info[name] = info
        self._info_by_vr[var.value_reference] = info

    def parameter(self, name: str, start: Any, **kwargs: Any) -> VariableInfo:
        """Declare a parameter (variability ``fixed`` unless given)."""
        return self.declare(name, start, causality="parameter", **kwargs)

    def input(self, name: str, start: Any, **kwargs: Any) -> VariableInfo:
        """Declare an input."""
        return self.declare(name, start, causality="input", **kwargs)

    def output(self, name: str, start: Any, **kwargs: Any) -> VariableInfo:
        """Declare an output (``initial="calculated"`` unless given)."""
        return self.declare(name, start, causality="output", **kwargs)

    @staticmethod
    def _coerce(type_: str, value: Any) -> Any:
        if type_ == "Real":
            return float(value)
        if type_ == "Integer":
            return int(value)
        if type_ == "Boolean":
            return bool(value)
        return str(value)

    def check_choice(self, name: str) -> str:
        """The value of String parameter ``name``, or :class:`ParameterError` if not allowed."""
        value = self.values[name]
        choices = self.var_info[name].choices
        if choices is not None and value not in choices:
            raise ParameterError(f"{name}: one of {', '.join(repr(c) for c in choices)}, "
                                 f"got {value!r}")
        return value

    # ------------------------------------------------------------------ logging
    def log(self, msg: str, status: Fmi2Status = Fmi2Status.ok, category: str | None = None,
            debug: Any = None) -> None:
        """Queue a log message for the host, with every '%' doubled.

        FMI hosts treat the message as a printf format (FMPy's logger proxy does): a stray
        "%s" in a message would read a missing argument and crash the host.
        """
        try:
            super().log(str(msg).replace("%", "%%"), status, category)
        except BaseException:  # logging must never raise
            pass

    def log_error(self, message: str) -> None:
        """Log ``message`` at error level (category logStatusError)."""
        self.log(message, Fmi2Status.error)

    def log_warning(self, message: str) -> None:
        """Log ``message`` at warning level (category logStatusWarning)."""
        self.log(message, Fmi2Status.warning)

    def log_discard(self, message: str) -> None:
        """Log ``message`` with status discard (category logStatusDiscard)."""
        self.log(message, Fmi2Status.discard)

    def _log_exception(self, where: str, exc: BaseException) -> None:
        if isinstance(exc, ValueError):  # our own checks: the message says it all
            self.log_error(f"{where}: {exc}")
        else:
            tb = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
            self.log_error(f"{where}: unexpected {type(exc).__name__}: {exc}\n{tb}")

    # ------------------------------------------------------------------ hooks for subclasses
    def initialize(self) -> None:
        """Validate the parameters and build the model (override)."""

    def step(self, current_time: float, step_size: float) -> bool:
        """Advance the model by one communication step (override)."""
        raise NotImplementedError

    def get_model_state(self) -> Any:
        """Python state beyond ``self.values`` (override; default: none)."""
        return None

    def set_model_state(self, state: Any) -> None:
        """Restore what :meth:`get_model_state` returned (override)."""

    # ------------------------------------------------------------------ FMI entry points
    def setup_experiment(self, start_time: float, stop_time: float | None = None,
                         tolerance: float | None = None) -> None:
        """fmi2SetupExperiment: remember the start time."""
        try:
            self.start_time = float(start_time)
            self.current_time = self.start_time
        except BaseException as exc:  # the guard must catch everything
            self._log_exception("fmi2SetupExperiment", exc)

    def enter_initialization_mode(self) -> None:
        """fmi2EnterInitializationMode: nothing to do."""

    def exit_initialization_mode(self) -> None:
        """fmi2ExitInitializationMode: validate parameters and build the model.

        A bad parameter is logged at error level (naming it and its allowed range); the FMU
        then discards every step (pythonfmu 0.7.0 cannot return fmi2Error here).
        """
        try:
            self.init_error = None
            self.stopped = None
            self.initialize()
            self.initialized = True
            self._init_values = {k: v for k, v in self.values.items()
                                 if self.var_info[k].causality == "parameter"}
        except BaseException as exc:
            self.initialized = False
            self.init_error = f"{exc}"
            self._log_exception("fmi2ExitInitializationMode: invalid parameter", exc)

    def do_step(self, current_time: float, step_size: float) -> bool:
        """fmi2DoStep: guarded call of :meth:`step`; False means fmi2Discard."""
        try:
            if not self.initialized:
                why = self.init_error or "fmi2ExitInitializationMode was not called"
                self.log_error(f"fmi2DoStep at t={current_time:g}: the FMU is not initialised "
                               f"({why}); fix the parameter and reset the FMU")
                return False
            changed = [k for k, v in self._init_values.items()
                       if self.var_info[k].variability == "fixed" and self.values[k] != v]
            if changed:
                self.log_error(
                    f"fmi2DoStep at t={current_time:g}: fixed parameter(s) "
                    f"{', '.join(changed)} changed after initialisation; reset the FMU to "
                    f"change them")
                return False
            if self.stopped is not None:
                self.log_discard(f"fmi2DoStep at t={current_time:g}: {self.stopped}")
                return False
            if not (math.isfinite(step_size) and step_size > 0.0):
                self.log_error(f"fmi2DoStep at t={current_time:g}: communication step size "
                               f"must be a finite number > 0, got {step_size!r}")
                return False
            ok = bool(self.step(float(current_time), float(step_size)))
            if ok:
                self.current_time = current_time + step_size
            return ok
        except InputError as exc:
            self.log_error(f"fmi2DoStep at t={current_time:g}: invalid input: {exc}")
            return False
        except BaseException as exc:
            self._log_exception(f"fmi2DoStep at t={current_time:g}", exc)
            return False

    def terminate(self) -> None:
        """fmi2Terminate: nothing to release (the model is garbage collected)."""

    # getters/setters: never raise (a bad reference is logged and ignored)
    def _get(self, vrs: Sequence[int], type_: str, default: Any) -> list[Any]:
        out: list[Any] = []
        for vr in vrs:
            try:
                info = self._info_by_vr.get(vr)
                if info is None or info.type != type_:
                    what = "unknown" if info is None else f"{info.type} variable {info.name!r}"
                    self.log_error(f"fmi2Get{type_}: value reference {vr} is {what}, "
                                   f"not a {type_} variable")
                    out.append(default)
                else:
                    out.append(self._coerce(type_, self.values[info.name]))
            except BaseException as exc:
                self._log_exception(f"fmi2Get{type_}", exc)
                out.append(default)
        return out

    def _set(self, vrs: Sequence[int], values: Sequence[Any], type_: str) -> None:
        try:
            pairs = list(zip(vrs, values, strict=False))
        except BaseException as exc:
            self._log_exception(f"fmi2Set{type_}", exc)
            return
        for vr, value in pairs:
            try:
                info = self._info_by_vr.get(vr)
                if info is None or info.type != type_:
                    what = "unknown" if info is None else f"{info.type} variable {info.name!r}"
                    self.log_error(f"fmi2Set{type_}: value reference {vr} is {what}; ignored")
                    continue
                if info.causality not in ("parameter", "input"):
                    self.log_error(f"fmi2Set{type_}: {info.name} has causality "
                                   f"{info.causality} and cannot be set; ignored")
                    continue
                if (info.causality == "parameter" and info.variability == "fixed"
                        and self.initialized):
                    self.log_error(f"fmi2Set{type_}: {info.name} is a fixed parameter and "
                                   f"cannot change after initialisation; ignored (reset the "
                                   f"FMU to change it)")
                    continue
                self.values[info.name] = self._coerce(type_, value)
            except BaseException as exc:
                self._log_exception(f"fmi2Set{type_}", exc)

    def get_real(self, vrs: list[int]) -> list[float]:
        """fmi2GetReal."""
        return self._get(vrs, "Real", 0.0)

    def get_integer(self, vrs: list[int]) -> list[int]:
        """fmi2GetInteger."""
        return self._get(vrs, "Integer", 0)

    def get_boolean(self, vrs: list[int]) -> list[bool]:
        """fmi2GetBoolean."""
        return self._get(vrs, "Boolean", False)

    def get_string(self, vrs: list[int]) -> list[str]:
        """fmi2GetString."""
        return self._get(vrs, "String", "")

    def set_real(self, vrs: list[int], values: list[float]) -> None:
        """fmi2SetReal (NaN/inf are stored and rejected by the next step)."""
        self._set(vrs, values, "Real")

    def set_integer(self, vrs: list[int], values: list[int]) -> None:
        """fmi2SetInteger."""
        self._set(vrs, values, "Integer")

    def set_boolean(self, vrs: list[int], values: list[bool]) -> None:
        """fmi2SetBoolean."""
        self._set(vrs, values, "Boolean")

    def set_string(self, vrs: list[int], values: list[str]) -> None:
        """fmi2SetString."""
        self._set(vrs, values, "String")

    # ------------------------------------------------------------------ FMU state
    def _get_fmu_state(self) -> dict[str, Any]:
        """fmi2GetFMUstate: a deep copy of the whole Python state."""
        try:
            return copy.deepcopy({
                "values": self.values,
                "initialized": self.initialized,
                "init_error": self.init_error,
                "stopped": self.stopped,
                "init_values": self._init_values,
                "start_time": self.start_time,
                "current_time": self.current_time,
                "model": self.get_model_state(),
            })
        except BaseException as exc:
            self._log_exception("fmi2GetFMUstate", exc)
            return {"invalid": True}

    def _set_fmu_state(self, state: Mapping[str, Any]) -> None:
        """fmi2SetFMUstate: restore a state from :meth:`_get_fmu_state` (it stays reusable)."""
        try:
            if not isinstance(state, Mapping) or state.get("invalid"):
                self.log_error("fmi2SetFMUstate: not a valid state of this FMU; ignored")
                return
            st = copy.deepcopy(dict(state))
            self.values = st["values"]
            self.init_error = st["init_error"]
            self.stopped = st["stopped"]
            self._init_values = st["init_values"]
            self.start_time = st["start_time"]
            self.current_time = st["current_time"]
            self.initialized = st["initialized"]
            self.set_model_state(st["model"])
        except BaseException as exc:
            self.initialized = False
            self.init_error = f"fmi2SetFMUstate failed: {exc}"
            self._log_exception("fmi2SetFMUstate", exc)

    @staticmethod
    def _fmu_state_to_bytes(state: Any) -> bytes:
        """fmi2SerializeFMUstate: pickle (never raises; an unpicklable state gives b'')."""
        try:
            return pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL)
        except BaseException:
            return b""

    @staticmethod
    def _fmu_state_from_bytes(state: bytes) -> Any:
        """fmi2DeSerializeFMUstate: unpickle (a broken byte string gives an invalid state)."""
        try:
            return pickle.loads(state)  # states come from this FMU's own pickle
        except BaseException:
            return {"invalid": True}

    # ------------------------------------------------------------------ model description
    def to_xml(self, model_options: dict[str, str] | None = None) -> Element:
        """pythonfmu's model description, completed (see the module docstring)."""
        root = super().to_xml(model_options or {})
        root.attrib.pop("generationDateAndTime", None)
        self._add_unit_definitions(root)
        self._complete_variables(root)
        self._write_model_structure(root)
        return root

    def _add_unit_definitions(self, root: Element) -> None:
        used = sorted({i.unit for i in self.var_info.values() if i.unit is not None})
        if not used:
            return
        units = Element("UnitDefinitions")
        for name in used:
            exps, factor, offset = UNITS[name]
            unit = SubElement(units, "Unit", {"name": name})
            attrib = {k: str(exps[k]) for k in _BASE_UNIT_ORDER if k in exps}
            if factor != 1.0:
                attrib["factor"] = repr(factor)
            if offset != 0.0:
                attrib["offset"] = repr(offset)
            SubElement(unit, "BaseUnit", attrib)
        children = list(root)
        pos = next(i for i, c in enumerate(children) if c.tag == "CoSimulation") + 1
        root.insert(pos, units)

    def _complete_variables(self, root: Element) -> None:
        model_variables = root.find("ModelVariables")
        assert model_variables is not None
        for sv in model_variables.findall("ScalarVariable"):
            info = self.var_info.get(sv.get("name", ""))
            if info is None:
                continue
            typed = sv.find(info.type)
            assert typed is not None
            start = typed.attrib.pop("start", None)
            attrib: dict[str, str] = {}
            if info.unit is not None:
                attrib["unit"] = info.unit
            if info.min is not None:
                attrib["min"] = _fmt_number(info.min, info.type)
            if info.max is not None:
                attrib["max"] = _fmt_number(info.max, info.type)
            if info.nominal is not None:
                attrib["nominal"] = _fmt_number(info.nominal, info.type)
            if start is not None:
                # repr: the shortest string that round-trips (pythonfmu writes 16 digits)
                attrib["start"] = (repr(float(self.values[info.name])) if info.type == "Real"
                                   else start)
            typed.attrib.clear()
            typed.attrib.update(attrib)

    def _write_model_structure(self, root: Element) -> None:
        old = root.find("ModelStructure")
        if old is not None:
            root.remove(old)
        structure = SubElement(root, "ModelStructure")
        index = {info.name: i + 1 for i, info in enumerate(
            sorted(self.var_info.values(), key=lambda v: v.value_reference))}
        outputs = [i for i in self.var_info.values() if i.causality == "output"]
        outputs.sort(key=lambda v: index[v.name])
        if outputs:
            node = SubElement(structure, "Outputs")
            for info in outputs:
                # outputs change only in fmi2DoStep: no direct feed-through of inputs
                SubElement(node, "Unknown", {"index": str(index[info.name]),
                                             "dependencies": ""})
        initial = [i for i in self.var_info.values()
                   if (i.causality == "output" and i.initial in ("approx", "calculated"))
                   or i.causality == "calculatedParameter"]
        initial.sort(key=lambda v: index[v.name])
        if initial:
            node = SubElement(structure, "InitialUnknowns")
            for info in initial:
                attrib = {"index": str(index[info.name])}
                if info.init_deps is not None:
                    deps = sorted(index[d] for d in info.init_deps)
                    attrib["dependencies"] = " ".join(str(d) for d in deps)
                SubElement(node, "Unknown", attrib)

