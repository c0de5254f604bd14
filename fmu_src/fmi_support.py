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
* **the FMI 2.0 state machine** of co-simulation (FMI 2.0.4, section 4.2.4): the slave is
  ``instantiated``, in ``initializationMode``, ``stepComplete`` (step mode), ``terminated``
  or in ``error``. An illegal call (a second fmi2ExitInitializationMode,
  fmi2EnterInitializationMode or fmi2SetupExperiment after initialisation, fmi2DoStep before
  initialisation or after fmi2Terminate, a fixed parameter set after initialisation, an
  unknown value reference, a ``currentCommunicationPoint`` that is not the FMU's time, a step
  size that is not > 0, an invalid FMU state) is never executed: it is logged at error level
  naming the call and the states it is allowed in, nothing else changes, and the slave goes
  to ``error``, where every fmi2DoStep returns fmi2Discard (naming the illegal call) until
  fmi2Reset or fmi2SetFMUstate (the FMU's time is restored with a state, so a master that
  restores a state and continues from its time is legal). pythonfmu 0.7.0 can return a
  status only from fmi2DoStep (True -> fmi2OK, False -> fmi2Discard); every other function
  returns fmi2OK, so an illegal call there can only be logged and remembered.
* **transactional steps**: a step that does not return fmi2OK because of an error (a bad
  input, an exception in the model) leaves ``self.values`` and the time as they were before
  the call; the subclass keeps its model state likewise (see :meth:`GuardedSlave.step`).
* **a check of the model description**: at initialisation the declared variables (names,
  value references, types) must be those of the FMU's modelDescription.xml; a host that had
  imported another version of a bundled module (``aerodamage``) before the FMU would
  otherwise send every value to the wrong variable. A mismatch is an error naming the
  foreign module.
* **FMU state** (get/set/serialize): a deep copy of the *whole* Python state (values, state
  machine, time, model), pickled.
* **an error guard**: no exception ever leaves a method the C++ wrapper calls. pythonfmu 0.7.0
  turns any exception into ``fmi2Fatal`` and then frees the Python object; a later call
  (libcosim calls ``fmi2Terminate``) touches freed memory. Instead every failure is logged at
  error level with the variable's name and allowed range, and surfaces as a status the wrapper
  can express: a step that cannot be taken returns ``False`` (``fmi2Discard``). An invalid
  parameter is reported by an error-level message in ``fmi2ExitInitializationMode`` and the
  FMU then refuses every step (``fmi2Discard``) until it is reset; the outputs keep their
  finite initial values.
* **messages that reach the host with logging off**: pythonfmu 0.7.0 hands every queued
  message to the host only when ``loggingOn`` is true (its ``log(debug=...)`` argument has no
  effect), so an error would vanish under FMPy's default ``debug_logging=False``. Error,
  warning and discard messages are therefore passed straight to the host's
  ``fmi2CallbackLogger`` when logging is off (:class:`_HostLogger`, which finds it through
  the logger object pythonfmu 0.7.0 gives the slave and checks that object's layout before
  using it; where it cannot, messages go through the queue as before). Debug and info
  messages (status OK) obey ``loggingOn``. '%' is escaped in every message (hosts format the
  message printf-style; a stray "%s" crashes FMPy's logger proxy).
* **its own BLAS threads** (:data:`BLAS`): the BLAS libraries (OpenBLAS of numpy and scipy)
  run single-threaded during initialisation, fmi2DoStep and the FMU-state calls
  (threadpoolctl), and the host's setting is restored after each call, so that the results
  do not depend on the host's threading or on what ran before in the process. A step that
  calls no BLAS routine able to run threaded (the slave's :meth:`GuardedSlave.blas_free_step`
  says so: the plate's held-input steps that the compiled kernels take whole) skips the
  guard's reads and sets of the thread counts.
* sub-stepping helpers that use ``round(dt / h)`` (masters pass steps such as
  0.010000000000000009, for which ``ceil`` would take an extra tiny step).

Resources are found through ``self.resources`` (never ``__file__``: FMPy deletes its unpack
folder after a run while the module stays cached).
"""

from __future__ import annotations

import copy
import ctypes
import math
import os
import pickle
import platform
import sys
import traceback
import weakref
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any
from xml.etree.ElementTree import Element, SubElement, parse

from pythonfmu import Boolean, Fmi2Slave, Integer, Real, String
from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Status, Fmi2Variability

from fmu_common import (
    BLAS,
    UNITS,
    InputError,
    ParameterError,
    check_finite,
    check_range,
    release_binary_at_exit,
    release_freed_heap,
    split_step,
    step_guard,
)

__all__ = [
    "BLAS",
    "ERROR",
    "INITIALIZATION_MODE",
    "INSTANTIATED",
    "STEP_COMPLETE",
    "TERMINATED",
    "UNITS",
    "GuardedSlave",
    "InputError",
    "ParameterError",
    "VariableInfo",
    "check_finite",
    "check_range",
    "split_step",
]

_BASE_UNIT_ORDER = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")

_TYPES = {"Real": Real, "Integer": Integer, "Boolean": Boolean, "String": String}
#: the Python type a value of each FMI type is stored and returned as
_COERCE: dict[str, Any] = {"Real": float, "Integer": int, "Boolean": bool, "String": str}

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


# ============================================================== the host's logger, directly
class _DlInfo(ctypes.Structure):
    _fields_ = [("dli_fname", ctypes.c_char_p), ("dli_fbase", ctypes.c_void_p),
                ("dli_sname", ctypes.c_char_p), ("dli_saddr", ctypes.c_void_p)]


#: fmi2CallbackLogger(componentEnvironment, instanceName, status, category, message, ...)
_LOGGER_TYPE = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int,
                                ctypes.c_char_p, ctypes.c_char_p)
#: Layout of pythonfmu 0.7.0's ``Fmi2Logger`` (linux64, libstdc++), read from its binary
#: (``PyLogger::log`` and ``Fmi2Logger::debugLog``): vtable, ``bool debugLogging_`` at 8,
#: ``std::string instanceName_`` at 16 (data pointer, size, then the 16-byte local buffer
#: at 32), ``std::vector categories_`` at 48, ``const fmi2CallbackFunctions* f_`` at 72;
#: fmi2CallbackFunctions holds ``logger`` at 0 and ``componentEnvironment`` at 32.
_FLAG, _NAME_PTR, _NAME_LEN, _NAME_BUF, _CALLBACKS, _ENV = 8, 16, 24, 32, 72, 32


def _address_in(address: int, library: str) -> bool:
    """True if ``address`` lies in a loaded shared object whose file is named ``library``."""
    for name in (None, "libdl.so.2"):
        try:
            dladdr = ctypes.CDLL(name).dladdr
        except (OSError, AttributeError):
            continue
        dladdr.argtypes = [ctypes.c_void_p, ctypes.POINTER(_DlInfo)]
        dladdr.restype = ctypes.c_int
        info = _DlInfo()
        if not dladdr(ctypes.c_void_p(address), ctypes.byref(info)) or not info.dli_fname:
            return False
        return os.path.basename(info.dli_fname.decode("utf-8", "replace")) == library
    return False


class _HostLogger:
    """The host's ``fmi2CallbackLogger``, called directly when the host's logging is off.

    pythonfmu 0.7.0 passes the address of its C++ logger object to the slave's constructor
    (keyword ``logger``) and forwards queued messages only while ``loggingOn`` is true.
    :meth:`attach` accepts that object only on linux x86_64 with pythonfmu 0.7.0, if its
    vtable lies in the FMU's own binary and it holds this instance's name where the layout
    puts it; otherwise it returns None and messages go through pythonfmu's queue.
    """

    def __init__(self, address: int, logger: Any, env: int | None, name: bytes) -> None:
        self._flag = ctypes.c_uint8.from_address(address + _FLAG)
        self._logger = logger
        self._env = env
        self._name = name

    @classmethod
    def attach(cls, address: Any, instance_name: str, model_identifier: str) -> _HostLogger | None:
        """The host logger behind pythonfmu's logger object at ``address``, or None."""
        try:
            from pythonfmu import __version__

            if (__version__ != "0.7.0" or not sys.platform.startswith("linux")
                    or platform.machine() != "x86_64" or not isinstance(address, int)
                    or address <= 0):
                return None
            vtable = ctypes.c_void_p.from_address(address).value
            if not vtable or not _address_in(vtable, f"{model_identifier}.so"):
                return None
            name = instance_name.encode("utf-8")
            if ctypes.c_uint8.from_address(address + _FLAG).value not in (0, 1):
                return None
            ptr = ctypes.c_void_p.from_address(address + _NAME_PTR).value
            size = ctypes.c_size_t.from_address(address + _NAME_LEN).value
            local = size < 16
            if (size != len(name) or not ptr or (local and ptr != address + _NAME_BUF)
                    or (not local and ctypes.c_size_t.from_address(address + _NAME_BUF).value
                        < size)
                    or ctypes.string_at(ptr, size) != name):
                return None
            callbacks = ctypes.c_void_p.from_address(address + _CALLBACKS).value
            if not callbacks:
                return None
            function = ctypes.c_void_p.from_address(callbacks).value
            if not function:
                return None
            env = ctypes.c_void_p.from_address(callbacks + _ENV).value
            return cls(address, _LOGGER_TYPE(function), env, name)
        except BaseException:  # never let the probe fail the instantiation
            return None

    def logging_on(self) -> bool:
        """The host's current ``loggingOn`` (fmi2Instantiate / fmi2SetDebugLogging)."""
        return bool(self._flag.value)

    def send(self, status: int, category: str, message: str) -> None:
        """Call the host's logger now (``message`` already has '%' escaped)."""
        self._logger(self._env, self._name, int(status), category.encode("utf-8"),
                     message.encode("utf-8", "replace"))


#: states of the FMI 2.0 co-simulation state machine (FMI 2.0.4 section 4.2.4)
INSTANTIATED = "instantiated"
INITIALIZATION_MODE = "initializationMode"
STEP_COMPLETE = "stepComplete"
TERMINATED = "terminated"
ERROR = "error"

#: (modelDescription.xml path, mtime, size) -> {name: (value reference, type)}
_DESCRIBED: dict[tuple[str, int, int], dict[str, tuple[int, str]]] = {}


def _described_variables(path: str) -> dict[str, tuple[int, str]]:
    """The variables of the modelDescription.xml at ``path``: name -> (value reference,
    type), parsed once per file version."""
    st = os.stat(path)
    key = (path, st.st_mtime_ns, st.st_size)
    if key not in _DESCRIBED:
        out = {}
        for sv in parse(path).getroot().iter("ScalarVariable"):
            kind = next((c.tag for c in sv if c.tag in _TYPES), "")
            out[sv.get("name", "")] = (int(sv.get("valueReference", "-1")), kind)
        if len(_DESCRIBED) > 64:
            _DESCRIBED.clear()
        _DESCRIBED[key] = out
    return _DESCRIBED[key]


def _foreign_modules(resources: str, names: Iterable[str]) -> list[str]:
    """Modules among ``names`` that are loaded from outside the FMU's ``resources``."""
    root = os.path.realpath(resources)
    out = []
    for name in names:
        path = getattr(sys.modules.get(name), "__file__", None)
        if path and not os.path.realpath(path).startswith(root + os.sep):
            out.append(f"{name} from {path}")
    return out


def release_at_exit(resources: str | None, model_identifier: str) -> bool:
    """In a Python host, have the interpreter's exit call ``finalizePythonInterpreter`` of
    this FMU's binary (``binaries/linux64/<model_identifier>.so`` next to ``resources``) if
    the binary is still loaded then (:func:`fmu_common.release_binary_at_exit`, which says
    why: pythonfmu 0.7.0's library destructor reads freed memory at process exit); True if
    registered."""
    if not resources:
        return False
    lib = os.path.join(os.path.dirname(os.path.abspath(resources)), "binaries", "linux64",
                       f"{model_identifier}.so")
    return release_binary_at_exit(lib)


#: (base class, variant, start values) -> the class made by :func:`start_value_variant`
_VARIANTS: dict[tuple[type, str, tuple[tuple[str, float | int], ...]], type] = {}


def start_value_variant(base: type[GuardedSlave], variant: str,
                        start_values: Mapping[str, float | int]) -> type[GuardedSlave]:
    """The slave class ``base`` with the start values ``start_values`` (named ``variant``):
    the same model and class name (so the same model identifier), only these start values
    differ, in the model description and in the running slave, so that a host which sets
    nothing (e.g. an SSP importer that ignores parameter bindings) runs with them. Made once
    per process: the slave script that calls this runs at every fmi2Instantiate."""
    key = (base, variant, tuple(sorted(start_values.items())))
    cls = _VARIANTS.get(key)
    if cls is not None:
        return cls
    values = dict(start_values)

    def __init__(self: GuardedSlave, **kwargs: Any) -> None:
        base.__init__(self, **kwargs)
        for name, value in values.items():
            if name not in self.values:
                raise KeyError(f"{name}: not a variable of {base.__name__}")
            self.values[name] = type(self.values[name])(value)

    description = ((base.description or base.__name__) + f" (start values of {variant}: "
                   + ", ".join(f"{k} = {v!r}" for k, v in values.items()) + ")")
    cls = type(base.__name__, (base,), {
        "__init__": __init__, "description": description, "START_VALUES": values,
        "__module__": base.__module__, "__qualname__": base.__qualname__,
        "__doc__": f"{base.__name__} with the start values of {variant} (START_VALUES)."})
    _VARIANTS[key] = cls
    return cls


class GuardedSlave(Fmi2Slave):
    """Base class of the project's FMUs (see the module docstring).

    A subclass declares its variables in ``__init__`` with :meth:`declare` (or the
    :meth:`parameter`, :meth:`input`, :meth:`output` short-hands) and implements

    * :meth:`initialize` -- called by ``fmi2ExitInitializationMode``; validate the parameters
      (raise :class:`ParameterError`/``ValueError`` with a message naming the parameter) and
      build the model;
    * :meth:`step` -- advance from ``t`` by ``dt``; return ``False`` for a step that could not
      be completed (fmi2Discard); raise :class:`InputError` for a bad input. A step that
      raises must leave the model state as it was (``self.values`` and the time are restored
      here, from a copy of ``self.values`` taken before the step unless the subclass sets
      :attr:`step_commits_last`); a step that returns False may change the outputs (e.g.
      ``failed``);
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
        #: FMI type -> {value reference: name} of every variable (the getters' table)
        self._names_by_type: dict[str, dict[int, str]] = {t: {} for t in _TYPES}
        #: state -> FMI type -> {value reference: name} of the variables a set may change
        #: in that state unconditionally (the setters' table, made on first use per state)
        self._settable_names: dict[str, dict[str, dict[int, str]]] = {}
        #: the state of the FMI state machine (INSTANTIATED ... ERROR)
        self.state = INSTANTIATED
        #: why the slave is in ERROR (the illegal call or the invalid parameter)
        self.error: str | None = None
        self.stopped: str | None = None  # set once the model cannot continue (e.g. failed)
        self.start_time = 0.0
        self.current_time = 0.0
        release_at_exit(self.resources, type(self).__name__)
        release_freed_heap(collect=True)  # what instances freed before this one left
        self._host = _HostLogger.attach(kwargs.get("logger"), self.instance_name,
                                        type(self).__name__)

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
        # a weak reference: closures holding the slave would put every instance in a
        # reference cycle, freed only by the next full garbage collection (not at
        # fmi2FreeInstance), with all its arrays
        ref = weakref.ref(self)

        def getter(key: str = name) -> Any:
            return ref().values[key]  # type: ignore[union-attr]

        def setter(value: Any, key: str = name) -> None:
            ref().values[key] = value  # type: ignore[union-attr]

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
        self._names_by_type[info.type][var.value_reference] = name
        self._settable_names.clear()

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
        """``value`` as the Python type of FMI type ``type_`` (float, int, bool or str)."""
        return _COERCE.get(type_, str)(value)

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
        """Send a message to the host, with every '%' doubled (hosts format it printf-style).

        ``debug`` (default: True for status OK, False otherwise) messages obey the host's
        ``loggingOn``; the others reach the host's logger even when logging is off.
        """
        try:
            text = str(msg).replace("%", "%%")
            if category is None:
                category = f"logStatus{status.name.capitalize()}"
                if category not in self.log_categories:
                    category = "logAll"
            if debug is None:
                debug = status == Fmi2Status.ok
            host = self._host
            if not debug and host is not None and not host.logging_on():
                host.send(int(status), category, text)
            else:
                super().log(text, status, category)
        except BaseException:  # logging must never raise
            pass

    def log_error(self, message: str) -> None:
        """Log ``message`` at error level (category logStatusError; reaches the host always)."""
        self.log(message, Fmi2Status.error)

    def log_warning(self, message: str) -> None:
        """Log ``message`` at warning level (logStatusWarning; reaches the host always)."""
        self.log(message, Fmi2Status.warning)

    def log_discard(self, message: str) -> None:
        """Log ``message`` with status discard (logStatusDiscard; reaches the host always)."""
        self.log(message, Fmi2Status.discard)

    def log_debug(self, message: str) -> None:
        """Log ``message`` with status OK as a debug message (only while loggingOn)."""
        self.log(message, Fmi2Status.ok, debug=True)

    def _log_exception(self, where: str, exc: BaseException) -> None:
        if isinstance(exc, ValueError):  # our own checks: the message says it all
            self.log_error(f"{where}: {exc}")
        else:
            tb = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
            self.log_error(f"{where}: unexpected {type(exc).__name__}: {exc}\n{tb}")

    # ------------------------------------------------------------------ state machine
    def illegal(self, call: str, allowed: Sequence[str], detail: str = "") -> None:
        """Refuse an illegal call: log it at error level, naming the call, the current state
        and the states it is allowed in, and go to ERROR (every step is then discarded until
        fmi2Reset or fmi2SetFMUstate). Nothing else changes. After fmi2Terminate the slave
        stays terminated."""
        what = (f"{call}: illegal in state {self.state} (allowed in {' or '.join(allowed)})"
                + (f": {detail}" if detail else ""))
        if self.state == TERMINATED:
            self.log_error(f"{what}; ignored (the FMU is terminated: call fmi2Reset to start "
                           f"again)")
            return
        if self.state != ERROR:
            self.error = what
        self.state = ERROR
        self.log_error(f"{what}; ignored, nothing changed. The FMU is now in the error state: "
                       f"every fmi2DoStep returns fmi2Discard until fmi2Reset (or "
                       f"fmi2SetFMUstate)")

    def enter_error(self, why: str) -> None:
        """Go to ERROR for a reason that is not an illegal call (e.g. an internal failure
        that left the model state unknown); log ``why`` at error level."""
        if self.state not in (ERROR, TERMINATED):
            self.error = why
            self.state = ERROR
        self.log_error(why)

    #: True if the subclass's :meth:`step` writes ``self.values`` only once nothing can
    #: raise any more (it computes its new values first and commits them last): a step that
    #: raises has then left ``self.values`` as it was, and fmi2DoStep takes no copy of it to
    #: restore (a copy of every variable per step, ~75 for the plate). False: the copy.
    step_commits_last: bool = False

    #: modules the FMU bundles in resources/ (a subclass adds its own packages); the names
    #: as imported: build_fmu.py bundles them as ``fmi_support_<hash>`` etc.
    bundled_modules: tuple[str, ...] = (__name__,)

    def model_description_mismatch(self) -> str | None:
        """Why the variables this code declares are not those of the FMU's
        modelDescription.xml (names, value references, types), or None if they are (or
        there is no modelDescription.xml next to the resources). A mismatch means the host
        imported another version of a module the FMU bundles before loading it: every value
        reference would reach the wrong variable."""
        if not self.resources:
            return None
        path = os.path.join(os.path.dirname(os.path.abspath(self.resources)),
                            "modelDescription.xml")
        if not os.path.isfile(path):
            return None
        described = _described_variables(path)
        mine = {n: (i.value_reference, i.type) for n, i in self.var_info.items()}
        if described == mine:
            return None
        diff = sorted(set(described.items()) ^ set(mine.items()))[:4]
        foreign = _foreign_modules(self.resources, self.bundled_modules)
        return (
            f"the FMU's Python code does not declare the variables of its "
            f"modelDescription.xml (first differences, name and (value reference, type): "
            f"{diff}); "
            + (f"the host had already imported {', '.join(foreign)} instead of the FMU's "
               f"own copy: run the FMU in a process that has not imported them, or rebuild "
               f"the FMU from that version" if foreign else
               "rebuild the FMU"))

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
        """fmi2SetupExperiment: remember the start time (only when instantiated)."""
        try:
            if self.state != INSTANTIATED:
                self.illegal("fmi2SetupExperiment", (INSTANTIATED,))
                return
            t0 = float(start_time)
            if not math.isfinite(t0):
                self.illegal("fmi2SetupExperiment", (INSTANTIATED,),
                             f"startTime: a finite number, got {t0!r}")
                return
            self.start_time = self.current_time = t0
        except BaseException as exc:  # the guard must catch everything
            self._log_exception("fmi2SetupExperiment", exc)

    def enter_initialization_mode(self) -> None:
        """fmi2EnterInitializationMode: instantiated -> initializationMode."""
        try:
            if self.state != INSTANTIATED:
                self.illegal("fmi2EnterInitializationMode", (INSTANTIATED,))
                return
            self.state = INITIALIZATION_MODE
        except BaseException as exc:
            self._log_exception("fmi2EnterInitializationMode", exc)

    def exit_initialization_mode(self) -> None:
        """fmi2ExitInitializationMode: validate parameters and build the model.

        A bad parameter is logged at error level (naming it and its allowed range); the FMU
        then discards every step (pythonfmu 0.7.0 cannot return fmi2Error here).
        """
        try:
            if self.state != INITIALIZATION_MODE:
                self.illegal("fmi2ExitInitializationMode", (INITIALIZATION_MODE,),
                             "the FMU is not re-initialised")
                return
            BLAS.refresh()
            if BLAS.missing:
                self.log_warning(f"fmi2ExitInitializationMode: {BLAS.missing}")
            mismatch = self.model_description_mismatch()
            if mismatch:
                self.enter_error(f"fmi2ExitInitializationMode: the FMU is not initialised: "
                                 f"{mismatch}")
                return
            with BLAS:
                self.stopped = None
                self.initialize()
            self.state = STEP_COMPLETE
            self.log_debug(f"fmi2ExitInitializationMode: initialised at t = "
                           f"{self.current_time!r} s")
        except BaseException as exc:
            self.state = ERROR
            self.error = (f"the FMU is not initialised ({exc}); fix the parameter and reset "
                          f"the FMU")
            self._log_exception("fmi2ExitInitializationMode: invalid parameter", exc)

    def blas_free_step(self, step_size: float) -> bool:
        """Whether the next :meth:`step` of ``step_size`` [s] calls no BLAS routine that can
        run threaded (then fmi2DoStep skips its BLAS thread guard, ``fmu_common.step_guard``).
        False here: a slave that knows better overrides it; False is always safe."""
        return False

    def do_step(self, current_time: float, step_size: float) -> bool:
        """fmi2DoStep: guarded, transactional call of :meth:`step`; False = fmi2Discard."""
        with step_guard(self.blas_free_step, step_size):
            try:
                return self._do_step(float(current_time), float(step_size))
            except BaseException as exc:
                self._log_exception(f"fmi2DoStep at t={current_time!r}", exc)
                return False

    def _do_step(self, t: float, dt: float) -> bool:
        # the per-step path: the checks are comparisons, the messages are built only when
        # a check fails
        if self.state != STEP_COMPLETE:
            if self.state == ERROR:
                self.log_error(f"fmi2DoStep at t={t!r}: no step taken, the FMU is in the "
                               f"error state: {self.error}")
            else:
                self.illegal("fmi2DoStep", (STEP_COMPLETE,),
                             "call fmi2ExitInitializationMode first" if self.state in
                             (INSTANTIATED, INITIALIZATION_MODE) else "")
            return False
        if not 0.0 < dt < math.inf:  # finite and > 0 (NaN fails the comparisons)
            self.illegal("fmi2DoStep", (STEP_COMPLETE,),
                         f"communicationStepSize: a finite number > 0 s, got {dt!r}")
            return False
        now = self.current_time
        # the FMU's time to a few ulps: |t - now| <= 1e-9 max(1, |now|), as comparisons
        tol = 1e-9 if -1.0 <= now <= 1.0 else 1e-9 * (now if now > 0.0 else -now)
        if not -tol <= t - now <= tol:  # (NaN fails them)
            self.illegal("fmi2DoStep", (STEP_COMPLETE,),
                         f"currentCommunicationPoint: the FMU's time {now!r} s "
                         f"(or the time of an FMU state restored with fmi2SetFMUstate), "
                         f"got {t!r}")
            return False
        if self.stopped is not None:
            self.log_discard(f"fmi2DoStep at t={t!r}: {self.stopped}")
            return False
        saved = self.values if self.step_commits_last else dict(self.values)
        try:
            ok = bool(self.step(t, dt))
        except InputError as exc:
            self.values = saved
            self.log_error(f"fmi2DoStep at t={t!r}: invalid input, step not taken (state "
                           f"unchanged): {exc}")
            return False
        except BaseException as exc:
            self.values = saved
            self._log_exception(f"fmi2DoStep at t={t!r}: step not taken (state unchanged)",
                                exc)
            return False
        if ok:
            self.current_time = t + dt
        return ok

    def terminate(self) -> None:
        """fmi2Terminate: stepComplete (or error) -> terminated."""
        try:
            if self.state not in (STEP_COMPLETE, ERROR):
                self.illegal("fmi2Terminate", (STEP_COMPLETE, ERROR))
                return
            self.state = TERMINATED
            release_freed_heap()
        except BaseException as exc:
            self._log_exception("fmi2Terminate", exc)

    # getters/setters: never raise (a bad reference is an illegal call). Each tries the
    # common case first -- every reference valid for the call -- with one table lookup per
    # value and nothing else; anything else (an unknown reference, one of another type, a
    # variable not settable now, a value that does not convert) takes the checked path,
    # which does the whole call again, one reference at a time, and names what is wrong.
    def _get(self, vrs: Sequence[int], type_: str, default: Any) -> list[Any]:
        """The values of ``vrs`` (variables of FMI type ``type_``); ``default`` for a bad
        reference (an illegal call)."""
        try:
            names = self._names_by_type[type_]
            store = self.values
            coerce = _COERCE[type_]
            return [coerce(store[names[vr]]) for vr in vrs]
        except BaseException:  # the checked path says what is wrong
            return self._get_checked(vrs, type_, default)

    def _get_checked(self, vrs: Sequence[int], type_: str, default: Any) -> list[Any]:
        out: list[Any] = []
        for vr in vrs:
            try:
                info = self._info_by_vr.get(vr)
                if info is None or info.type != type_:
                    what = "unknown" if info is None else f"{info.type} variable {info.name!r}"
                    self.illegal(f"fmi2Get{type_}", (f"every state, for a {type_} variable",),
                                 f"value reference {vr} is {what}")
                    out.append(default)
                else:
                    out.append(self._coerce(type_, self.values[info.name]))
            except BaseException as exc:
                self._log_exception(f"fmi2Get{type_}", exc)
                out.append(default)
        return out

    @staticmethod
    def _set_rule(info: VariableInfo, state: str) -> str:
        """What a set of ``info`` is in ``state``: "ok" (always allowed), "causality" (not
        settable at all), "state" (not in this state) or "fixed" (a fixed parameter after
        initialisation: allowed only with the value it has). The one rule of
        :meth:`_settable` and of the setters' table."""
        if info.causality not in ("parameter", "input"):
            return "causality"
        if state == TERMINATED or (state == ERROR and info.causality != "input"):
            return "state"
        if (info.causality == "parameter" and info.variability == "fixed"
                and state not in (INSTANTIATED, INITIALIZATION_MODE)):
            return "fixed"
        return "ok"

    def _settable_table(self, state: str) -> dict[str, dict[int, str]]:
        """FMI type -> {value reference: name} of the variables whose set is "ok" in
        ``state`` (:meth:`_set_rule`), made once per state (until a new declaration)."""
        table: dict[str, dict[int, str]] = {t: {} for t in _TYPES}
        for vr, info in self._info_by_vr.items():
            if self._set_rule(info, state) == "ok":
                table[info.type][vr] = info.name
        self._settable_names[state] = table
        return table

    def _settable(self, call: str, info: VariableInfo, value: Any) -> bool:
        """Whether ``info`` may be set to ``value`` now; an illegal set is refused here."""
        rule = self._set_rule(info, self.state)
        if rule == "causality":
            self.illegal(call, ("no state: it is not settable",),
                         f"{info.name} has causality {info.causality}")
            return False
        if rule == "state":
            self.illegal(call, (INSTANTIATED, INITIALIZATION_MODE, STEP_COMPLETE),
                         f"{info.name} not set")
            return False
        if rule == "fixed":
            if value == self.values[info.name]:
                return False  # the value it has: nothing to do
            self.illegal(call, (INSTANTIATED, INITIALIZATION_MODE),
                         f"{info.name} is a fixed parameter and cannot change after "
                         f"initialisation (reset the FMU to change it)")
            return False
        return True

    def _set(self, vrs: Sequence[int], values: Sequence[Any], type_: str) -> None:
        """Set the variables ``vrs`` (FMI type ``type_``) to ``values``; an illegal set is
        refused (logged, the slave goes to ERROR), the others are done in order."""
        try:
            tables = self._settable_names.get(self.state)
            if tables is None:
                tables = self._settable_table(self.state)
            names = tables[type_]
            store = self.values
            coerce = _COERCE[type_]
            for vr, value in zip(vrs, values, strict=False):
                store[names[vr]] = coerce(value)
            return
        except BaseException:
            # the checked path redoes the call from the first value: the values set here
            # are set again to the same value, in the same state, as it would have done
            pass
        self._set_checked(vrs, values, type_)

    def _set_checked(self, vrs: Sequence[int], values: Sequence[Any], type_: str) -> None:
        call = f"fmi2Set{type_}"
        try:
            pairs = list(zip(vrs, values, strict=False))
        except BaseException as exc:
            self._log_exception(call, exc)
            return
        for vr, value in pairs:
            try:
                info = self._info_by_vr.get(vr)
                if info is None or info.type != type_:
                    what = "unknown" if info is None else f"{info.type} variable {info.name!r}"
                    self.illegal(call, (f"every state before fmi2Terminate, for a {type_} "
                                        f"variable",), f"value reference {vr} is {what}")
                    continue
                coerced = self._coerce(type_, value)
                if self._settable(call, info, coerced):
                    self.values[info.name] = coerced
            except BaseException as exc:
                self._log_exception(call, exc)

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
        """fmi2SetReal (NaN, inf and out-of-range inputs are stored and rejected by the next
        step, naming the input)."""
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
        """fmi2GetFMUstate: a deep copy of the whole Python state (in every state)."""
        with BLAS:
            try:
                return copy.deepcopy({
                    "values": self.values,
                    "state": self.state,
                    "error": self.error,
                    "stopped": self.stopped,
                    "start_time": self.start_time,
                    "current_time": self.current_time,
                    "model": self.get_model_state(),
                })
            except BaseException as exc:
                self._log_exception("fmi2GetFMUstate", exc)
                return {"invalid": True}

    def _set_fmu_state(self, state: Mapping[str, Any]) -> None:
        """fmi2SetFMUstate: restore a state from :meth:`_get_fmu_state` (it stays reusable),
        the time and the state machine's state with it. An invalid state is an illegal call;
        a state that cannot be restored leaves everything as it was."""
        with BLAS:
            try:
                if (not isinstance(state, Mapping) or state.get("invalid")
                        or "state" not in state):
                    self.illegal("fmi2SetFMUstate", ("every state, with a state of this FMU",),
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
                self.state = st["state"]
                self.error = st["error"]
                self.stopped = st["stopped"]
                self.start_time = st["start_time"]
                self.current_time = st["current_time"]
            except BaseException as exc:
                self._log_exception("fmi2SetFMUstate: the state was not restored", exc)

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

