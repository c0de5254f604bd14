"""The adapter's per-step fast paths give exactly what its checked paths give (issue 10).

``GuardedSlave``'s getters and setters, ``PlateCore.check_inputs`` / ``PlateCore.outputs``
and ``fmu_common.BLAS`` try the common case with less work -- every reference valid, every
input in range, every output finite, the thread count read with OpenBLAS's own function --
and fall back to the checked code for anything else. These tests run both on the same
slave state and inputs, valid and not, and compare the values, the state machine and the
messages (in process: the plate slave's class, no FMU build).
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from pathlib import Path
from types import ModuleType, SimpleNamespace
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parent.parent
STATES = ("instantiated", "initializationMode", "stepComplete", "error", "terminated")
#: a value reference no variable has
UNKNOWN_VR = 987654


@pytest.fixture(scope="module")
def slave(plate_slave_module: ModuleType) -> Any:
    """A declared (not initialised) plate slave: the getters and setters need no model."""
    return plate_slave_module.DamagedCompositePlate(
        instance_name="fast-paths", resources=str(ROOT / "src" / "aerodamage" / "case"))


def _snapshot(slave: Any) -> dict[str, Any]:
    return {"values": dict(slave.values), "state": slave.state, "error": slave.error,
            "messages": [(int(m.status), m.msg) for m in slave.log_queue]}


def _restore(slave: Any, snap: dict[str, Any]) -> None:
    slave.values = dict(snap["values"])
    slave.state = snap["state"]
    slave.error = snap["error"]
    slave.log_queue.clear()


def _both(slave: Any, fast: Callable[[], Any], checked: Callable[[], Any]) -> tuple[Any, Any]:
    """(result, snapshot) of ``fast`` and of ``checked``, each from the same slave state."""
    start = _snapshot(slave)
    out = []
    for call in (fast, checked):
        _restore(slave, start)
        result = call()
        out.append((result, _snapshot(slave)))
    _restore(slave, start)
    return out[0], out[1]


def _other_value(value: Any) -> Any:
    """A value of the same type that differs from ``value``."""
    if isinstance(value, bool):
        return not value
    if isinstance(value, int):
        return value + 1
    if isinstance(value, float):
        return value + 1.0
    return value + "x"


def _by_type(slave: Any) -> dict[str, list[Any]]:
    out: dict[str, list[Any]] = {}
    for info in slave.var_info.values():
        out.setdefault(info.type, []).append(info)
    return out


# ===================================================================== getters and setters
@pytest.mark.parametrize("state", STATES)
def test_a_set_of_each_variable_in_each_state_equals_the_checked_set(slave: Any,
                                                                      state: str) -> None:
    """Every variable, set to a new value and to the value it has, in every state of the
    state machine: the same values, state and messages as the checked path (settable ones
    changed, others refused as illegal calls)."""
    slave.state = state
    refused = 0
    for info in slave.var_info.values():
        vr, type_ = info.value_reference, info.type
        for value in (_other_value(slave.values[info.name]), slave.values[info.name]):
            (_, fast), (_, checked) = _both(
                slave, lambda vr=vr, value=value, t=type_: slave._set([vr], [value], t),
                lambda vr=vr, value=value, t=type_: slave._set_checked([vr], [value], t))
            assert fast == checked, (info.name, state)
            refused += bool(fast["messages"])
    assert refused > 0  # every state refuses some set (outputs at least)


@pytest.mark.parametrize("state", STATES)
def test_a_set_with_a_bad_reference_midway_equals_the_checked_set(slave: Any,
                                                                   state: str) -> None:
    """[input, unknown reference, another type's reference, input]: the fast path gives up
    at the second and the checked path redoes the call: values set before and after the bad
    references, the illegal calls logged, in the same order as the checked path."""
    slave.state = state
    q, wg = slave.var_info["q_inf"], slave.var_info["gust_velocity"]
    integer = next(i for i in slave.var_info.values() if i.type == "Integer")
    vrs = [q.value_reference, UNKNOWN_VR, integer.value_reference, wg.value_reference]
    values = [123.0, 1.0, 2.0, 4.5]
    (_, fast), (_, checked) = _both(slave, lambda: slave._set(vrs, values, "Real"),
                                    lambda: slave._set_checked(vrs, values, "Real"))
    assert fast == checked
    assert len(fast["messages"]) >= 2
    if state in ("instantiated", "initializationMode", "stepComplete"):
        assert fast["values"]["q_inf"] == 123.0  # set before the illegal call
        assert fast["values"]["gust_velocity"] == 4.5  # after it, in the error state
        assert fast["state"] == "error"


def test_a_set_of_unequal_lengths_and_of_values_that_do_not_convert(slave: Any) -> None:
    """More references than values (zip stops, as the checked path does) and a value that
    float() refuses (logged, the others set): the same outcome on both paths."""
    slave.state = "stepComplete"
    q, wg = slave.var_info["q_inf"], slave.var_info["gust_velocity"]
    for vrs, values in (([q.value_reference, wg.value_reference], [7.0]),
                        ([q.value_reference, wg.value_reference], ["not a number", 3.0])):
        (_, fast), (_, checked) = _both(
            slave, lambda vrs=vrs, values=values: slave._set(vrs, values, "Real"),
            lambda vrs=vrs, values=values: slave._set_checked(vrs, values, "Real"))
        assert fast == checked
    assert fast["values"]["gust_velocity"] == 3.0 and fast["messages"]


@pytest.mark.parametrize("state", STATES)
def test_a_get_equals_the_checked_get(slave: Any, state: str) -> None:
    """All variables of each type, and lists with an unknown reference or one of another
    type: the same values (defaults for the bad ones) and messages as the checked path."""
    slave.state = state
    defaults = {"Real": 0.0, "Integer": 0, "Boolean": False, "String": ""}
    groups = _by_type(slave)
    for type_, infos in groups.items():
        vrs = [i.value_reference for i in infos]
        other = next(i for t, g in groups.items() if t != type_ for i in g)
        for case in (vrs, [*vrs, UNKNOWN_VR], [vrs[0], other.value_reference, vrs[-1]]):
            (got, fast), (want, checked) = _both(
                slave, lambda c=case, t=type_: slave._get(c, t, defaults[t]),
                lambda c=case, t=type_: slave._get_checked(c, t, defaults[t]))
            assert got == want and [type(v) for v in got] == [type(v) for v in want]
            assert fast == checked
            assert bool(fast["messages"]) == (case is not vrs)


def test_the_setters_table_follows_declarations(plate_slave_module: ModuleType) -> None:
    """A variable declared after a set was made is in the next set's table."""
    s = plate_slave_module.DamagedCompositePlate(
        instance_name="late", resources=str(ROOT / "src" / "aerodamage" / "case"))
    s.set_real([s.var_info["q_inf"].value_reference], [1.0])
    info = s.input("late_input", 0.0)
    s.set_real([info.value_reference], [2.5])
    assert s.values["late_input"] == 2.5 and not list(s.log_queue)
    assert s.get_real([info.value_reference]) == [2.5]


# ================================================================= PlateCore inputs / outputs
@pytest.fixture(scope="module")
def core_module(plate_slave_module: ModuleType) -> ModuleType:
    return sys.modules["plate_core"]


def _core(core_module: ModuleType, outputs: dict[str, Any]) -> tuple[Any, list[str]]:
    """A PlateCore over a stand-in simulator that returns ``outputs``, and its error log."""
    log: list[str] = []
    core = core_module.PlateCore.__new__(core_module.PlateCore)
    core.log_error = log.append
    core.sim = SimpleNamespace(outputs=outputs)
    return core, log


def _sim_outputs(core_module: ModuleType, **reals: float) -> dict[str, Any]:
    out: dict[str, Any] = {"time": 0.5}
    for k, (name, (kind, _, _)) in enumerate(core_module.OUTPUTS.items()):
        out[name] = {"Real": 1.5 + k, "Boolean": 0, "Integer": True}[kind]
    out.update(reals)
    return out


@pytest.mark.parametrize("reals", [
    {}, {"xi_max": math.nan}, {"tip_displacement": math.inf, "cycles": -math.inf},
    {"max_sigma2": 1.0e308, "q_flutter": 1.0e308},  # finite, but their sum overflows
    {"midpoint_stress": -0.0, "lambda_fl": 5e-324},
])
def test_outputs_equal_the_output_by_output_path(core_module: ModuleType,
                                                 reals: dict[str, float]) -> None:
    """All finite, a NaN, infinities, finite values whose sum overflows: the outputs (and
    their Python types) and the messages equal the output-by-output path; a non-finite Real
    keeps its last value, logged naming it."""
    last = {name: -7.0 for name in core_module.OUTPUTS}
    sim_out = _sim_outputs(core_module, **reals)
    core, log = _core(core_module, sim_out)
    got = core.outputs(last)
    fast_log = list(log)
    log.clear()
    want = core._checked_outputs(sim_out, last)
    assert got == want and log == fast_log
    assert [type(v) for v in got.values()] == [type(v) for v in want.values()]
    assert {type(got["failed"]), type(got["failure_mode"])} == {bool, int}
    bad = sorted(n for n, v in reals.items() if not math.isfinite(v))
    assert sorted(n for n in got if got[n] == -7.0) == bad
    assert len(fast_log) == len(bad) and all(any(n in m for m in fast_log) for n in bad)
    assert all(math.isfinite(got[n]) for n in got)


@pytest.mark.parametrize("reals", [
    {}, {"xi_max": math.nan}, {"tip_displacement": math.inf, "cycles": -math.inf},
    {"max_sigma2": 1.0e308, "q_flutter": 1.0e308},  # finite, but their sum overflows
    {"midpoint_stress": -0.0, "lambda_fl": 5e-324},
])
def test_the_simulators_tuple_gives_the_output_by_output_path(
        core_module: ModuleType, reals: dict[str, float]) -> None:
    """A simulator with ``output_values`` (the Simulator's typed tuple, read without a
    dict): the same outputs, types, order and messages as the checked path of its
    ``outputs`` dict."""
    names = sys.modules["aerodamage.analysis.simulator"].OUTPUT_NAMES
    last = {name: -7.0 for name in core_module.OUTPUTS}
    sim_out = _sim_outputs(core_module, **reals)
    sim_out["failed"], sim_out["failure_mode"] = False, 2  # typed, as the Simulator's
    log: list[str] = []
    core = core_module.PlateCore.__new__(core_module.PlateCore)
    core.log_error = log.append
    values = tuple(sim_out[name] for name in names)
    core.sim = SimpleNamespace(output_values=lambda: values)
    got = core.outputs(last)
    fast_log = list(log)
    log.clear()
    want = core._checked_outputs(sim_out, last)
    assert got == want and log == fast_log
    assert list(got) == list(want) == list(core_module.OUTPUTS)
    assert [type(v) for v in got.values()] == [type(v) for v in want.values()]
    bad = sorted(n for n, v in reals.items() if not math.isfinite(v))
    assert sorted(n for n in got if got[n] == -7.0) == bad


def test_the_simulators_tuple_is_its_outputs(plate_slave_module: ModuleType) -> None:
    """Simulator.outputs is output_values named by OUTPUT_NAMES, bit for bit, typed; the
    plate's outputs are among them."""
    sim_module = sys.modules["aerodamage.analysis.simulator"]
    from aerodamage.case.loader import load_case

    case = load_case("paper-cantilever")
    sim = sim_module.Simulator(case)
    sim.set_inputs(q_pa=case.q_of_lambda(18.0))
    for _ in range(30):
        sim.advance(0.002)
        values = sim.output_values()
        assert sim.outputs == dict(zip(sim_module.OUTPUT_NAMES, values, strict=True))
        assert [type(v) for v in values] == [float] * 12 + [bool, int]
    assert set(sys.modules["plate_core"].OUTPUTS) <= set(sim_module.OUTPUT_NAMES)


def _reference_check(core_module: ModuleType, values: dict[str, Any]) -> Any:
    """The three check_range calls alone (the checked path), or the message it raises."""
    check_range = sys.modules["fmu_common"].check_range
    error = sys.modules["fmu_common"].InputError
    try:
        return tuple(check_range(name, values[name], lo, hi, unit=unit, error=error)
                     for name, (unit, lo, hi, _) in core_module.INPUTS.items())
    except error as exc:
        return str(exc)


def test_check_inputs_equals_check_range(core_module: ModuleType) -> None:
    """Each input at its bounds, just beyond them, NaN, +-inf and an int: the same values,
    or an InputError with the same message naming the first bad input."""
    base = {"q_inf": 1.0e5, "gust_velocity": 2.0, "gust_pressure": -3.0}
    cases = [dict(base)]
    for name, (_, lo, hi, _) in core_module.INPUTS.items():
        for value in (lo, hi, math.nextafter(lo, -math.inf), math.nextafter(hi, math.inf),
                      math.nan, math.inf, -math.inf, 1, -0.0):
            cases.append({**base, name: value})
    cases.append({**base, "q_inf": math.nan, "gust_pressure": math.inf})
    errors = 0
    for values in cases:
        want = _reference_check(core_module, values)
        try:
            got: Any = core_module.PlateCore.check_inputs(values)
        except sys.modules["fmu_common"].InputError as exc:
            got = str(exc)
            errors += 1
        assert got == want, values
        if isinstance(got, tuple):
            assert all(type(v) is float for v in got)
    assert errors == 3 * 5 + 1


# ======================================================================= BLAS thread reads
def test_blas_readers_give_threadpoolctls_answer(plate_slave_module: ModuleType) -> None:
    """The thread count read per call is threadpoolctl's get_num_threads of each library,
    also after the host changes it; ``with BLAS:`` runs them single-threaded and gives the
    host's count back."""
    threadpoolctl = pytest.importorskip("threadpoolctl")
    blas = sys.modules["fmu_common"].BLAS
    blas.refresh()
    assert blas._readers, "no BLAS library found"
    libs = [lib for lib, _ in blas._readers]
    for lib, read in blas._readers:
        assert read() == lib.get_num_threads()
    with threadpoolctl.threadpool_limits(limits=2, user_api="blas"):
        host = [lib.get_num_threads() for lib in libs]
        if set(host) == {1}:
            pytest.skip("the BLAS libraries cannot run 2 threads here")
        for lib, read in blas._readers:
            assert read() == lib.get_num_threads()
        with blas:
            assert [lib.get_num_threads() for lib in libs] == [1] * len(libs)
        assert [lib.get_num_threads() for lib in libs] == host


# ==================================================================== transactional steps
def test_a_step_that_writes_then_raises_is_undone_unless_it_commits_last(
        plate_slave_module: ModuleType) -> None:
    """fmi2DoStep restores ``self.values`` from its copy after a step that wrote a value
    and raised; a subclass that declares ``step_commits_last`` gets no copy (the plate's
    step writes last, so it needs none: its raising steps are tested in
    test_fmu_state_machine.py)."""
    from test_fmu_state_machine import SMALL, set_values

    base = plate_slave_module.DamagedCompositePlate
    assert base.step_commits_last

    class WritesThenRaises(base):  # type: ignore[misc, valid-type]
        step_commits_last = False

        def step(self, current_time: float, step_size: float) -> bool:
            self.values["tip_displacement"] = 99.0
            raise RuntimeError("injected after a write")

    for commits_last in (False, True):
        WritesThenRaises.step_commits_last = commits_last
        s = WritesThenRaises(instance_name="writes",
                             resources=str(ROOT / "src" / "aerodamage" / "case"))
        s.setup_experiment(0.0)
        s.enter_initialization_mode()
        set_values(s, SMALL)
        s.exit_initialization_mode()
        before = dict(s.values)
        assert not s.do_step(0.0, 0.005)
        assert any("injected after a write" in m.msg for m in s.log_queue)
        assert s.current_time == 0.0
        if commits_last:  # the promise broken: nothing restores the write
            assert s.values["tip_displacement"] == 99.0
        else:
            assert s.values == before


@pytest.mark.parametrize("why, warned", [
    ("", False), ("disabled by AERODAMAGE_NATIVE=0", False),
    ("no compiled library in /somewhere (pip install compiles it ...)", True),
])
def test_initialisation_warns_when_the_compiled_kernels_are_missing(
        slave: Any, core_module: ModuleType, monkeypatch: pytest.MonkeyPatch, why: str,
        warned: bool) -> None:
    """The host learns at initialisation that the FMU runs its numpy twins (slower), unless
    AERODAMAGE_NATIVE=0 asked for them; the same results either way."""
    monkeypatch.setattr(core_module, "disabled_reason", lambda: why)
    _, note = slave.core.initialize(dict(slave.values))
    if warned:
        assert note is not None and "compiled kernels are not loaded" in note and why in note
    else:
        assert note is None
