"""A pythonfmu3 ``Fmi3Slave`` base class for the project's FMI 3.0 co-simulation FMUs.

The FMI 3.0 counterpart of ``fmi_support`` (FMI 2.0): the same guarantees, in FMI 3.0's
terms, over pythonfmu3 0.3.4. :class:`GuardedSlave` adds

* **declared variables** (:meth:`GuardedSlave.declare`): Float64, Int32, UInt64, Boolean and
  String variables with causality, variability, initial, unit, display unit, min, max,
  description, and arrays whose ``<Dimension>`` refers to a structural parameter
  (``causality="structuralParameter"``, UInt64); the independent variable ``time`` (FMI 3.0
  requires one) is declared first, valueReference 0. Values live in a plain dict
  (``self.values``), so the whole state pickles.
* **its own modelDescription.xml** (:meth:`GuardedSlave.to_xml`): ``UnitDefinitions`` with
  ``DisplayUnit``s (:data:`fmu_common.DISPLAY_UNITS`: mm, MPa, kPa, deg), unit, displayUnit,
  min, max, start written with the digits that round-trip, ``Dimension``s,
  ``ModelStructure`` with ``Output`` and ``InitialUnknown`` (with dependencies), no
  generation time stamp (build_fmu.py then derives the instantiationToken from a hash of
  the content).
* **the FMI 3.0 co-simulation state machine** (FMI 3.0.1 section 4.2.4, without event mode):
  ``instantiated`` (Configuration Mode included: pythonfmu3 does not tell the slave about
  it), ``initializationMode``, ``stepMode``, ``terminated`` and ``error``. An illegal call
  (a step before initialisation, after fmi3Terminate or in the error state, a
  ``currentCommunicationPoint`` that is not the FMU's time, a step size that is not > 0,
  a fixed or structural parameter set after initialisation, an unknown value reference, a
  variable set that is not settable, an invalid FMU state) is never executed: it is logged
  at error level naming the call and the states it is allowed in, and the slave goes to
  ``error``, where every fmi3DoStep returns **fmi3Error** (naming the cause) until
  fmi3Reset or fmi3SetFMUState -- as FMI 3.0 prescribes after fmi3Error.
* **real step statuses**: :meth:`GuardedSlave.step` returns a :class:`Fmi3Status`;
  fmi3DoStep returns it (fmi3OK, fmi3Discard with the state unchanged -- e.g. an input
  outside its range, so the importer may retry --, fmi3Error) and ``terminateSimulation``
  when the model cannot go on.
* **real statuses from initialisation, termination and the setters**: fmi3EnterInitializationMode,
  fmi3ExitInitializationMode, fmi3Terminate and the fmi3Set* functions return
  ``Fmi3Status.error`` from Python when they refuse the call (a bad parameter, an illegal
  call, an unknown value reference), ``None`` when they accept it. pythonfmu3 0.3.4's stock
  C++ wrapper ignores that value (fmi3OK whatever Python does) and turns an exception into
  **fmi3Fatal** (after which it has released the Python instance); the FMU therefore carries
  a *patched* wrapper (build_fmu.py, ``fmu_src/pythonfmu3_patches/``) that passes the
  messages on and returns **fmi3Error** for such a status. The message, logged at error
  level, names the parameter and its range; the slave goes to ``error`` and every
  fmi3DoStep returns fmi3Error with the same message too (also under a stock wrapper).
  Nothing ever escapes as an exception (every entry point catches everything), so nothing
  becomes fmi3Fatal. The getters cannot report a status (pythonfmu3 calls them for a list
  of values): an unknown value reference there is logged at error level and puts the slave
  in ``error``.
* **the start time**: pythonfmu3 0.3.4 does not pass fmi3EnterInitializationMode's
  ``startTime`` to Python; the first fmi3DoStep's ``currentCommunicationPoint`` is taken as
  the start time (every later one must match the FMU's time).
* **FMU state** (get/set/serialize): a deep copy of the *whole* Python state (values, state
  machine, time, model), pickled: a restored state continues bit-identically.
* **its own BLAS threads** (:data:`fmu_common.BLAS`), as the FMI 2.0 FMUs (a step the slave
  proves BLAS-free, :meth:`GuardedSlave.blas_free_step`, skips the guard);
* **no exit-time abort**: pythonfmu3 0.3.4's stock binary has pythonfmu's exit-time read of
  freed memory; the FMU's patched binary does not (patch 0002), and in Python hosts the
  slave still has the interpreter's exit release it first
  (:func:`fmu_common.release_binary_at_exit`), as the FMI 2.0 FMUs do (harmless now, and
  what protects a host that runs this slave over a stock wrapper).

Resources are found through ``self.resources`` (never ``__file__``).
"""

from __future__ import annotations

import copy
import ctypes
import math
import os
import pickle
import sys
import traceback
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any
from xml.etree.ElementTree import Element, SubElement, parse

from pythonfmu3 import Fmi3Slave, Fmi3Status, Fmi3StepResult
from pythonfmu3 import __version__ as PYTHONFMU3_VERSION

from fmu_common import (
    BLAS,
    DISPLAY_UNITS,
    UNITS,
    InputError,
    release_binary_at_exit,
    release_freed_heap,
    step_guard,
)

__all__ = [
    "ERROR",
    "INITIALIZATION_MODE",
    "INSTANTIATED",
    "STEP_MODE",
    "TERMINATED",
    "Fmi3Status",
    "GuardedSlave",
    "Variable",
]

#: states of the FMI 3.0 co-simulation state machine (FMI 3.0.1 section 4.2.4)
INSTANTIATED = "instantiated"
INITIALIZATION_MODE = "initializationMode"
STEP_MODE = "stepMode"
TERMINATED = "terminated"
ERROR = "error"

_BASE_UNIT_ORDER = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
_TYPES = ("Float64", "Int32", "UInt64", "Boolean", "String")
#: FMI 3.0 section 2.4.7.4: legal variability per causality
_LEGAL_VARIABILITY = {
    "parameter": ("fixed", "tunable"),
    "structuralParameter": ("fixed", "tunable"),
    "calculatedParameter": ("fixed", "tunable"),
    "input": ("discrete", "continuous"),
    "output": ("constant", "discrete", "continuous"),
    "local": ("constant", "fixed", "tunable", "discrete", "continuous"),
    "independent": ("continuous",),
}
_DEFAULT_INITIAL = {"parameter": "exact", "structuralParameter": "exact",
                    "calculatedParameter": "calculated", "input": None,
                    "output": "calculated", "local": "calculated", "independent": None}


@dataclass
class Variable:
    """Everything the model description says about one variable."""

    name: str
    type: str
    causality: str
    variability: str
    initial: str | None
    start: Any
    value_reference: int
    unit: str | None = None
    display_unit: str | None = None
    min: float | int | None = None
    max: float | int | None = None
    description: str | None = None
    #: names of the structural parameters giving the array's dimensions (() = a scalar)
    dimensions: tuple[str, ...] = ()
    #: the knowns an output depends on at initialisation (None: all of them)
    init_deps: tuple[str, ...] | None = None
    choices: tuple[str, ...] | None = None
    #: an array's current values, flat (row-major), when it is not in ``values``
    getter: Callable[[], list[Any]] | None = None


def _fmt(value: Any, type_: str) -> str:
    if type_ == "Float64":
        return repr(float(value))
    if type_ == "Boolean":
        return "true" if value else "false"
    return str(int(value)) if type_ in ("Int32", "UInt64") else str(value)


class GuardedSlave(Fmi3Slave):
    """Base class of the project's FMI 3.0 FMUs (see the module docstring).

    A subclass declares its variables in ``__init__`` with :meth:`declare` and implements
    :meth:`initialize` (validate the parameters, build the model: raise ``ValueError``
    naming a bad parameter), :meth:`step` (advance from ``t`` by ``dt``; return a
    :class:`Fmi3Status`; raise :class:`fmu_common.InputError` for a bad input -- the values
    and time are restored here, the subclass keeps its model state likewise), and
    :meth:`get_model_state` / :meth:`set_model_state`.
    """

    author: str | None = "aerodamage developers"
    license: str | None = "MIT"
    version: str | None = None
    description: str | None = None
    default_experiment: Any = None

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        # pythonfmu3 sets these per instance in its __init__: the class's values win
        for attr in ("author", "license", "version", "description", "default_experiment"):
            setattr(self, attr, getattr(type(self), attr))
        self.values: dict[str, Any] = {}
        self.var_info: dict[str, Variable] = {}
        self._by_vr: dict[int, Variable] = {}
        self.state = INSTANTIATED
        self.error: str | None = None
        self.stopped: str | None = None
        self.started = False  # a step was taken (the start time is known)
        self.start_time = 0.0
        self.current_time = 0.0
        self.declare("time", 0.0, causality="independent", variability="continuous",
                     unit="s", description="simulation time")
        release_freed_heap(collect=True)  # what instances freed before this one left
        if self.resources:
            release_binary_at_exit(os.path.join(
                os.path.dirname(os.path.abspath(self.resources)), "binaries", "x86_64-linux",
                f"{type(self).__name__}.so"))

    # ------------------------------------------------------------------ declarations
    def declare(self, name: str, start: Any, *, causality: str, type: str = "Float64",
                variability: str | None = None, initial: str | None = None,
                unit: str | None = None, display_unit: str | None = None,
                min: float | int | None = None, max: float | int | None = None,
                description: str | None = None, dimensions: Sequence[str] = (),
                init_deps: Iterable[str] | None = None, choices: Sequence[str] | None = None,
                getter: Callable[[], list[Any]] | None = None) -> Variable:
        """Declare one variable (ValueError for an illegal declaration: a programming error,
        caught when the FMU is built). ``dimensions`` names the structural parameters of an
        array (declared before it); an array's values come from ``getter``."""
        variability = self._check_declaration(name, causality, type, variability, unit,
                                              display_unit, dimensions, getter)
        if choices is not None:
            choices = tuple(choices)
            text = "one of: " + ", ".join(choices)
            description = f"{description} ({text})" if description else text
        var = Variable(name=name, type=type, causality=causality, variability=variability,
                       initial=initial or _DEFAULT_INITIAL[causality], start=start,
                       value_reference=len(self.var_info), unit=unit,
                       display_unit=display_unit, min=min, max=max, description=description,
                       dimensions=tuple(dimensions),
                       init_deps=None if init_deps is None else tuple(init_deps),
                       choices=choices, getter=getter)
        if not dimensions:
            self.values[name] = self._coerce(type, start)
        self.var_info[name] = var
        self._by_vr[var.value_reference] = var
        return var

    def _check_declaration(self, name: str, causality: str, type_: str,
                           variability: str | None, unit: str | None,
                           display_unit: str | None, dimensions: Sequence[str],
                           getter: Callable[[], list[Any]] | None) -> str:
        """The variability of a declaration (default filled in); ValueError if illegal."""
        if type_ not in _TYPES:
            raise ValueError(f"{name}: unknown type {type_!r}")
        if name in self.var_info:
            raise ValueError(f"{name}: declared twice")
        if causality not in _LEGAL_VARIABILITY:
            raise ValueError(f"{name}: unknown causality {causality!r}")
        if variability is None:
            variability = ("fixed" if "arameter" in causality
                           else "continuous" if type_ == "Float64" else "discrete")
        if variability not in _LEGAL_VARIABILITY[causality]:
            raise ValueError(f"{name}: variability {variability!r} is illegal for causality "
                             f"{causality!r}")
        if type_ != "Float64" and variability == "continuous":
            raise ValueError(f"{name}: a {type_} variable cannot be continuous")
        if causality == "structuralParameter" and type_ != "UInt64":
            raise ValueError(f"{name}: a structural parameter giving a dimension is UInt64")
        self._check_units(name, unit, display_unit)
        for dim in dimensions:
            if self.var_info.get(dim) is None or \
                    self.var_info[dim].causality != "structuralParameter":
                raise ValueError(f"{name}: dimension {dim!r} is not a structural parameter")
        if dimensions and getter is None:
            raise ValueError(f"{name}: an array needs a getter")
        return variability

    @staticmethod
    def _check_units(name: str, unit: str | None, display_unit: str | None) -> None:
        if unit is not None and unit not in UNITS:
            raise ValueError(f"{name}: unit {unit!r} is not in fmu_common.UNITS")
        if display_unit is not None and display_unit not in {
                d for d, _, _ in DISPLAY_UNITS.get(unit or "", ())}:
            raise ValueError(f"{name}: no display unit {display_unit!r} for {unit!r}")

    @staticmethod
    def _coerce(type_: str, value: Any) -> Any:
        if type_ == "Float64":
            return float(value)
        if type_ in ("Int32", "UInt64"):
            if isinstance(value, ctypes.c_uint64):
                value = value.value
            if isinstance(value, float) and not value.is_integer():
                raise ValueError(f"not an integer: {value!r}")
            return int(value)
        if type_ == "Boolean":
            return bool(value)
        return value.decode("utf-8") if isinstance(value, bytes) else str(value)

    def size(self, var: Variable) -> int:
        """The number of values of ``var`` now (1 for a scalar)."""
        n = 1
        for dim in var.dimensions:
            n *= int(self.values[dim])
        return n

    def check_choice(self, name: str) -> str:
        """The value of String parameter ``name``, or ValueError if not one of its choices."""
        value = self.values[name]
        choices = self.var_info[name].choices
        if choices is not None and value not in choices:
            raise ValueError(f"{name}: one of {', '.join(repr(c) for c in choices)}, "
                             f"got {value!r}")
        return str(value)

    # ------------------------------------------------------------------ logging
    def log(self, msg: str, status: Fmi3Status = Fmi3Status.ok, category: str | None = None,
            debug: bool | None = None) -> None:
        """Queue a message for the host (pythonfmu3 passes it on after the call). ``debug``
        (default: True for status OK) messages obey the host's logging switch; the others
        reach the host always."""
        try:
            if debug is None:
                debug = status == Fmi3Status.ok
            super().log(str(msg), status, category, debug)
        except BaseException:  # logging must never raise
            pass

    def log_error(self, message: str) -> None:
        """Log ``message`` with status fmi3Error (reaches the host always)."""
        self.log(message, Fmi3Status.error)

    def log_warning(self, message: str) -> None:
        """Log ``message`` with status fmi3Warning (reaches the host always)."""
        self.log(message, Fmi3Status.warning)

    def log_discard(self, message: str) -> None:
        """Log ``message`` with status fmi3Discard (reaches the host always)."""
        self.log(message, Fmi3Status.discard)

    def log_debug(self, message: str) -> None:
        """Log ``message`` with status OK, only while the host's logging is on."""
        self.log(message, Fmi3Status.ok, debug=True)

    def _log_exception(self, where: str, exc: BaseException) -> None:
        if isinstance(exc, ValueError):  # our own checks: the message says it all
            self.log_error(f"{where}: {exc}")
        else:
            tb = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
            self.log_error(f"{where}: unexpected {type(exc).__name__}: {exc}\n{tb}")

    # ------------------------------------------------------------------ state machine
    def illegal(self, call: str, allowed: Sequence[str], detail: str = "") -> Fmi3Status:
        """Refuse an illegal call: log it at error level naming the call, the state and the
        states it is allowed in, and go to ERROR (fmi3DoStep then returns fmi3Error until
        fmi3Reset or fmi3SetFMUState). Nothing else changes. -> ``Fmi3Status.error``, the
        status the call returns (FMI 3.0 section 2.2.4: an illegal call is an error)."""
        what = (f"{call}: illegal in state {self.state} (allowed in {' or '.join(allowed)})"
                + (f": {detail}" if detail else ""))
        if self.state == TERMINATED:
            self.log_error(f"{what}; ignored (the FMU is terminated: call fmi3Reset to start "
                           f"again)")
            return Fmi3Status.error
        if self.state != ERROR:
            self.error = what
        self.state = ERROR
        self.log_error(f"{what}; ignored, nothing changed. The FMU is now in the error state: "
                       f"every fmi3DoStep returns fmi3Error until fmi3Reset (or "
                       f"fmi3SetFMUState)")
        return Fmi3Status.error

    def enter_error(self, why: str) -> None:
        """Go to ERROR for a reason that is not an illegal call; log ``why``."""
        if self.state not in (ERROR, TERMINATED):
            self.error = why
            self.state = ERROR
        self.log_error(why)

    # ------------------------------------------------------------------ self-check
    #: modules the FMU bundles in resources/ (a subclass adds its own), named in a mismatch
    bundled_modules: tuple[str, ...] = (__name__,)

    def model_description_mismatch(self) -> str | None:
        """Why the variables this code declares are not those of the FMU's
        modelDescription.xml (names, value references, types), or None if they are (or
        there is none next to the resources): a host that had imported another version of a
        bundled module would otherwise send every value to the wrong variable."""
        if not self.resources:
            return None
        path = os.path.join(os.path.dirname(os.path.abspath(self.resources)),
                            "modelDescription.xml")
        if not os.path.isfile(path):
            return None
        variables = parse(path).getroot().find("ModelVariables")
        described = {v.get("name", ""): (int(v.get("valueReference", "-1")), v.tag)
                     for v in (variables if variables is not None else ())}
        mine = {n: (v.value_reference, v.type) for n, v in self.var_info.items()}
        if described == mine:
            return None
        diff = sorted(set(described.items()) ^ set(mine.items()))[:4]
        root = os.path.realpath(self.resources)
        foreign = [f"{m} from {f}" for m in self.bundled_modules
                   if (f := getattr(sys.modules.get(m), "__file__", None))
                   and not os.path.realpath(f).startswith(root + os.sep)]
        return (f"the FMU's Python code does not declare the variables of its "
                f"modelDescription.xml (first differences, name and (value reference, "
                f"type): {diff}); "
                + (f"the host had already imported {', '.join(foreign)} instead of the FMU's "
                   f"own copy: run the FMU in a process that has not imported them"
                   if foreign else "rebuild the FMU"))

    # ------------------------------------------------------------------ subclass hooks
    def initialize(self) -> None:
        """Validate the parameters and build the model (override)."""

    def step(self, current_time: float, step_size: float) -> Fmi3Status:
        """Advance the model by one communication step (override)."""
        raise NotImplementedError

    def get_model_state(self) -> Any:
        """Python state beyond ``self.values`` (override)."""
        return None

    def set_model_state(self, state: Any) -> None:
        """Restore what :meth:`get_model_state` returned (override)."""

    def model_changed(self) -> None:
        """Called whenever the model state may have changed (override, e.g. to drop a
        cache of array outputs)."""

    # ------------------------------------------------------------------ FMI entry points
    def setup_experiment(self, start_time: float) -> None:
        """Not called by pythonfmu3 0.3.4 for co-simulation (kept harmless)."""

    def enter_initialization_mode(self) -> Fmi3Status | None:
        """fmi3EnterInitializationMode: instantiated -> initializationMode; an illegal call
        -> ``Fmi3Status.error`` (fmi3Error under the FMU's patched wrapper)."""
        try:
            if self.state != INSTANTIATED:
                return self.illegal("fmi3EnterInitializationMode", (INSTANTIATED,))
            self.state = INITIALIZATION_MODE
        except BaseException as exc:
            self._log_exception("fmi3EnterInitializationMode", exc)
            return Fmi3Status.error
        return None

    def exit_initialization_mode(self) -> Fmi3Status | None:
        """fmi3ExitInitializationMode: validate the parameters and build the model; a bad
        parameter is logged with status fmi3Error naming it and its range, and the call
        returns ``Fmi3Status.error`` (fmi3Error under the FMU's patched wrapper; every
        fmi3DoStep returns fmi3Error too, see the module docstring)."""
        try:
            if self.state != INITIALIZATION_MODE:
                return self.illegal("fmi3ExitInitializationMode", (INITIALIZATION_MODE,),
                                    "the FMU is not re-initialised")
            BLAS.refresh()
            if BLAS.missing:
                self.log_warning(f"fmi3ExitInitializationMode: {BLAS.missing}")
            mismatch = self.model_description_mismatch()
            if mismatch:
                self.enter_error(f"fmi3ExitInitializationMode: the FMU is not initialised: "
                                 f"{mismatch}")
                return Fmi3Status.error
            with BLAS:
                self.stopped = None
                self.initialize()
            self.model_changed()
            self.state = STEP_MODE
            self.log_debug("fmi3ExitInitializationMode: initialised")
        except BaseException as exc:
            self.model_changed()
            self.state = ERROR
            self.error = (f"the FMU is not initialised ({exc}); fix the parameter and reset "
                          f"the FMU")
            self._log_exception("fmi3ExitInitializationMode: invalid parameter", exc)
            return Fmi3Status.error
        return None

    def blas_free_step(self, step_size: float) -> bool:
        """Whether the next :meth:`step` of ``step_size`` [s] calls no BLAS routine that can
        run threaded (then fmi3DoStep skips its BLAS thread guard, ``fmu_common.step_guard``).
        False here: a slave that knows better overrides it; False is always safe."""
        return False

    def do_step(self, current_time: float, step_size: float) -> Fmi3StepResult:
        """fmi3DoStep: guarded, transactional call of :meth:`step` -> its status."""
        with step_guard(self.blas_free_step, step_size):
            try:
                status = self._do_step(float(current_time), float(step_size))
            except BaseException as exc:
                self._log_exception(f"fmi3DoStep at t={current_time!r}", exc)
                status = Fmi3Status.discard
        return Fmi3StepResult(status=status,
                              terminateSimulation=self.stopped is not None)

    def _do_step(self, t: float, dt: float) -> Fmi3Status:
        where = f"fmi3DoStep at t={t!r}"
        if self.state != STEP_MODE:
            if self.state == ERROR:
                self.log_error(f"{where}: no step taken, the FMU is in the error state: "
                               f"{self.error}")
            else:
                self.illegal("fmi3DoStep", (STEP_MODE,),
                             "call fmi3ExitInitializationMode first" if self.state in
                             (INSTANTIATED, INITIALIZATION_MODE) else "")
            return Fmi3Status.error
        if not (math.isfinite(dt) and dt > 0.0):
            self.illegal("fmi3DoStep", (STEP_MODE,),
                         f"communicationStepSize: a finite number > 0 s, got {dt!r}")
            return Fmi3Status.error
        if not self.started and math.isfinite(t):
            self.start_time = self.current_time = self.values["time"] = t
        elif abs(t - self.current_time) > 1e-9 * max(1.0, abs(self.current_time)):
            self.illegal("fmi3DoStep", (STEP_MODE,),
                         f"currentCommunicationPoint: the FMU's time {self.current_time!r} s "
                         f"(or the time of an FMU state restored with fmi3SetFMUState), "
                         f"got {t!r}")
            return Fmi3Status.error
        if self.stopped is not None:
            self.log_discard(f"{where}: {self.stopped}")
            return Fmi3Status.discard
        saved = dict(self.values)
        try:
            status = self.step(t, dt)
        except InputError as exc:
            self.values = saved
            self.log_error(f"{where}: invalid input, step not taken (state unchanged): {exc}")
            return Fmi3Status.discard
        except BaseException as exc:
            self.values = saved
            self._log_exception(f"{where}: step not taken (state unchanged)", exc)
            return Fmi3Status.discard
        self.model_changed()
        if status == Fmi3Status.ok:
            self.started = True
            self.current_time = self.values["time"] = t + dt
        return status

    def terminate(self) -> Fmi3Status | None:
        """fmi3Terminate: stepMode (or error) -> terminated; an illegal call ->
        ``Fmi3Status.error``."""
        try:
            if self.state not in (STEP_MODE, ERROR):
                return self.illegal("fmi3Terminate", (STEP_MODE, ERROR))
            self.state = TERMINATED
            release_freed_heap()
        except BaseException as exc:
            self._log_exception("fmi3Terminate", exc)
            return Fmi3Status.error
        return None

    # ------------------------------------------------------------------ getters / setters
    def _get(self, call: str, vrs: Sequence[int], type_: str, default: Any) -> list[Any]:
        out: list[Any] = []
        for vr in vrs:
            try:
                var = self._by_vr.get(vr)
                if var is None or var.type != type_:
                    what = "unknown" if var is None else f"{var.type} variable {var.name!r}"
                    self.illegal(call, (f"every state, for a {type_} variable",),
                                 f"value reference {vr} is {what}")
                    out.extend([default] * (1 if var is None else self.size(var)))
                elif var.getter is not None:
                    out.extend(var.getter())
                else:
                    out.append(self.values[var.name])
            except BaseException as exc:
                self._log_exception(call, exc)
                out.append(default)
        return out

    def _settable(self, call: str, var: Variable) -> bool:
        if var.causality not in ("parameter", "structuralParameter", "input"):
            self.illegal(call, ("no state: it is not settable",),
                         f"{var.name} has causality {var.causality}")
            return False
        before_init = self.state in (INSTANTIATED, INITIALIZATION_MODE)
        if self.state == TERMINATED or (self.state == ERROR and var.causality != "input"):
            self.illegal(call, (INSTANTIATED, INITIALIZATION_MODE, STEP_MODE),
                         f"{var.name} not set")
            return False
        if var.causality == "structuralParameter" and self.state != INSTANTIATED:
            self.illegal(call, ("instantiated (Configuration Mode)",),
                         f"{var.name} is a structural parameter: it sets the size of array "
                         f"variables and can change only before fmi3EnterInitializationMode")
            return False
        if var.causality == "parameter" and var.variability == "fixed" and not before_init:
            self.illegal(call, (INSTANTIATED, INITIALIZATION_MODE),
                         f"{var.name} is a fixed parameter and cannot change after "
                         f"initialisation (reset the FMU to change it)")
            return False
        return True

    def _set(self, call: str, vrs: Sequence[int], values: Sequence[Any],
             type_: str) -> Fmi3Status | None:
        """Set the values of ``vrs`` (arrays flattened row-major); each refused one is
        logged and left unchanged, the others set. -> ``Fmi3Status.error`` if one was
        refused (an illegal call, a value of the wrong type), else None."""
        refused = False
        try:
            pairs = list(zip(vrs, values, strict=False))
        except BaseException as exc:
            self._log_exception(call, exc)
            return Fmi3Status.error
        for vr, value in pairs:
            try:
                var = self._by_vr.get(vr)
                if var is None or var.type != type_:
                    what = "unknown" if var is None else f"{var.type} variable {var.name!r}"
                    self.illegal(call, (f"every state before fmi3Terminate, for a {type_} "
                                        f"variable",), f"value reference {vr} is {what}")
                    refused = True
                    continue
                coerced = self._coerce(type_, value)
                if (var.causality in ("parameter", "structuralParameter")
                        and coerced == self.values.get(var.name)):
                    continue  # the value it has: nothing to do, in any state
                if self._settable(call, var):
                    self.values[var.name] = coerced
                else:
                    refused = True
            except BaseException as exc:
                self._log_exception(call, exc)
                refused = True
        return Fmi3Status.error if refused else None

    def get_float64(self, vrs: list[int]) -> list[float]:
        """fmi3GetFloat64 (arrays flattened row-major)."""
        return self._get("fmi3GetFloat64", vrs, "Float64", 0.0)

    def get_int32(self, vrs: list[int]) -> list[int]:
        """fmi3GetInt32."""
        return self._get("fmi3GetInt32", vrs, "Int32", 0)

    def get_uint64(self, vrs: list[int]) -> list[ctypes.c_uint64]:
        """fmi3GetUInt64 (as ctypes.c_uint64, what pythonfmu3's wrapper reads)."""
        return [ctypes.c_uint64(int(v)) for v in self._get("fmi3GetUInt64", vrs, "UInt64", 0)]

    def get_boolean(self, vrs: list[int]) -> list[bool]:
        """fmi3GetBoolean."""
        return self._get("fmi3GetBoolean", vrs, "Boolean", False)

    def get_string(self, vrs: list[int]) -> list[str]:
        """fmi3GetString."""
        return self._get("fmi3GetString", vrs, "String", "")

    def set_float64(self, vrs: list[int], values: list[float]) -> Fmi3Status | None:
        """fmi3SetFloat64 (a NaN, infinite or out-of-range input is stored and refused by
        the next step, naming it)."""
        return self._set("fmi3SetFloat64", vrs, values, "Float64")

    def set_int32(self, vrs: list[int], values: list[int]) -> Fmi3Status | None:
        """fmi3SetInt32."""
        return self._set("fmi3SetInt32", vrs, values, "Int32")

    def set_int64(self, vrs: list[int], values: list[int]) -> Fmi3Status | None:
        """fmi3SetInt64: this FMU has no Int64 variable (an illegal call)."""
        return self._set("fmi3SetInt64", vrs, values, "Int64")

    def get_int64(self, vrs: list[int]) -> list[int]:
        """fmi3GetInt64: this FMU has no Int64 variable (an illegal call)."""
        return self._get("fmi3GetInt64", vrs, "Int64", 0)

    def set_uint64(self, vrs: list[int], values: list[int]) -> Fmi3Status | None:
        """fmi3SetUInt64 (the structural parameters: only before initialisation)."""
        return self._set("fmi3SetUInt64", vrs, values, "UInt64")

    def set_boolean(self, vrs: list[int], values: list[bool]) -> Fmi3Status | None:
        """fmi3SetBoolean."""
        return self._set("fmi3SetBoolean", vrs, values, "Boolean")

    def set_string(self, vrs: list[int], values: list[str]) -> Fmi3Status | None:
        """fmi3SetString."""
        return self._set("fmi3SetString", vrs, values, "String")

    # ------------------------------------------------------------------ FMU state
    def _get_fmu_state(self) -> dict[str, Any]:
        """fmi3GetFMUState: a deep copy of the whole Python state (in every state)."""
        with BLAS:
            try:
                return copy.deepcopy({
                    "values": self.values, "state": self.state, "error": self.error,
                    "stopped": self.stopped, "started": self.started,
                    "start_time": self.start_time, "current_time": self.current_time,
                    "model": self.get_model_state()})
            except BaseException as exc:
                self._log_exception("fmi3GetFMUState", exc)
                return {"invalid": True}

    def _set_fmu_state(self, state: Mapping[str, Any]) -> None:
        """fmi3SetFMUState: restore a state of :meth:`_get_fmu_state` (it stays reusable);
        an invalid state is an illegal call; one that cannot be restored changes nothing."""
        with BLAS:
            try:
                if (not isinstance(state, Mapping) or state.get("invalid")
                        or "state" not in state or "values" not in state
                        or set(state["values"]) != set(self.values)):
                    self.illegal("fmi3SetFMUState", ("every state, with a state of this FMU",),
                                 "not a valid state of this FMU")
                    return
                st = copy.deepcopy(dict(state))
                saved = dict(self.values)
                try:
                    self.values = st["values"]
                    self.set_model_state(st["model"])
                except BaseException:
                    self.values = saved
                    raise
                finally:
                    self.model_changed()
                self.state = st["state"]
                self.error = st["error"]
                self.stopped = st["stopped"]
                self.started = st["started"]
                self.start_time = st["start_time"]
                self.current_time = st["current_time"]
            except BaseException as exc:
                self._log_exception("fmi3SetFMUState: the state was not restored", exc)

    @staticmethod
    def _fmu_state_to_bytes(state: Any) -> bytes:
        """fmi3SerializeFMUState: pickle (never raises; an unpicklable state gives b'')."""
        try:
            return pickle.dumps(state, protocol=pickle.HIGHEST_PROTOCOL)
        except BaseException:
            return b""

    @staticmethod
    def _fmu_state_from_bytes(state: bytes) -> Any:
        """fmi3DeserializeFMUState: unpickle (a broken byte string gives an invalid state)."""
        try:
            return pickle.loads(state)  # states come from this FMU's own pickle
        except BaseException:
            return {"invalid": True}

    # ------------------------------------------------------------------ model description
    def to_xml(self, model_options: dict[str, str] | None = None) -> Element:
        """The complete FMI 3.0 model description (see the module docstring)."""
        attrib = {"fmiVersion": "3.0", "modelName": type(self).__name__,
                  "instantiationToken": "", "description": self.description or "",
                  "author": self.author or "", "version": self.version or "",
                  "license": self.license or "",
                  "generationTool": f"PythonFMU3 {PYTHONFMU3_VERSION} (aerodamage build_fmu.py)",
                  "variableNamingConvention": "structured"}
        root = Element("fmiModelDescription", {k: v for k, v in attrib.items()
                                                if v or k == "instantiationToken"})
        SubElement(root, "CoSimulation", {
            "modelIdentifier": type(self).__name__, "needsExecutionTool": "true",
            "canBeInstantiatedOnlyOncePerProcess": "false", "canGetAndSetFMUState": "true",
            "canSerializeFMUState": "true", "canHandleVariableCommunicationStepSize": "true"})
        self._unit_definitions(root)
        cats = SubElement(root, "LogCategories")
        for name, text in self.log_categories.items():
            SubElement(cats, "Category", {"name": name, "description": text})
        exp = self.default_experiment
        if exp is not None:
            SubElement(root, "DefaultExperiment", {
                k: repr(float(v)) for k, v in (("startTime", exp.start_time),
                                               ("stopTime", exp.stop_time),
                                               ("stepSize", exp.step_size)) if v is not None})
        variables = SubElement(root, "ModelVariables")
        for var in self.var_info.values():
            variables.append(self._variable_xml(var))
        self._model_structure(root)
        return root

    def _unit_definitions(self, root: Element) -> None:
        used = sorted({v.unit for v in self.var_info.values() if v.unit is not None})
        units = SubElement(root, "UnitDefinitions")
        for name in used:
            exps, factor, offset = UNITS[name]
            unit = SubElement(units, "Unit", {"name": name})
            attrib = {k: str(exps[k]) for k in _BASE_UNIT_ORDER if k in exps}
            if factor != 1.0:
                attrib["factor"] = repr(factor)
            if offset != 0.0:
                attrib["offset"] = repr(offset)
            SubElement(unit, "BaseUnit", attrib)
            shown = {v.display_unit for v in self.var_info.values() if v.unit == name}
            for disp, dfactor, doffset in DISPLAY_UNITS.get(name, ()):
                if disp in shown:
                    d = {"name": disp, "factor": repr(dfactor)}
                    if doffset != 0.0:
                        d["offset"] = repr(doffset)
                    SubElement(unit, "DisplayUnit", d)

    def _variable_xml(self, var: Variable) -> Element:
        attrib = {"name": var.name, "valueReference": str(var.value_reference)}
        if var.description:
            attrib["description"] = var.description
        attrib["causality"] = var.causality
        attrib["variability"] = var.variability
        if var.initial is not None and not (var.causality in ("parameter",
                                                              "structuralParameter")
                                            and var.initial == "exact"):
            attrib["initial"] = var.initial
        if var.unit is not None:
            attrib["unit"] = var.unit
        if var.display_unit is not None:
            attrib["displayUnit"] = var.display_unit
        if var.min is not None:
            attrib["min"] = _fmt(var.min, var.type)
        if var.max is not None:
            attrib["max"] = _fmt(var.max, var.type)
        has_start = var.causality in ("parameter", "structuralParameter", "input") or \
            var.initial in ("exact", "approx")
        if has_start and var.type != "String" and not var.dimensions:
            attrib["start"] = _fmt(self.values[var.name], var.type)
        node = Element(var.type, attrib)
        if has_start and var.type == "String":
            SubElement(node, "Start", {"value": str(self.values[var.name])})
        for dim in var.dimensions:
            SubElement(node, "Dimension",
                       {"valueReference": str(self.var_info[dim].value_reference)})
        return node

    def _model_structure(self, root: Element) -> None:
        structure = SubElement(root, "ModelStructure")
        outputs = [v for v in self.var_info.values() if v.causality == "output"]
        for var in outputs:  # outputs change only in fmi3DoStep: no direct feed-through
            SubElement(structure, "Output", {"valueReference": str(var.value_reference),
                                             "dependencies": ""})
        for var in outputs:
            if var.initial not in ("approx", "calculated"):
                continue
            attrib = {"valueReference": str(var.value_reference)}
            if var.init_deps is not None:
                refs = sorted(self.var_info[d].value_reference for d in var.init_deps)
                attrib["dependencies"] = " ".join(str(r) for r in refs)
            SubElement(structure, "InitialUnknown", attrib)
