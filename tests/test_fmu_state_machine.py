"""The FMI 2.0 co-simulation state machine of the project's FMUs and transactional steps.

FMI 2.0.4, section 4.2.4: a slave is instantiated, in initialization mode, in step mode
(stepComplete), terminated, or in error. Illegal calls are never executed: they are logged
at error level naming the call and the states it is allowed in, nothing changes, and every
following fmi2DoStep returns fmi2Discard until fmi2Reset or fmi2SetFMUstate (pythonfmu
0.7.0 can return a status only from fmi2DoStep). Issue 9, rows 1 (slave side), 5 and 6.

The first part drives the built FMUs through FMPy's raw FMI calls (``FmuInstance`` in
conftest.py); the second runs the plate slave in process, to inject failures inside a step.
"""

from __future__ import annotations

import math
import pickle
import struct
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
#: a small, quick version of the paper's cantilever, without the built-in gust; a large
#: time scale so that cycles and damage move within a few steps (and, issue 11, no fatigue
#: threshold -- the small gust inputs below stay under the default 7 MPa endurance limit --
#: and no material failure modes: at this time scale the root saturates within the steps)
SMALL = {"mesh.nx": 4, "mesh.ny": 4, "mesh.n_modes": 8, "mesh.n_modes_dynamics": 8,
         "flutter_update_interval": 0.02, "gust.amplitude": 0.0, "time_scale": 1.0e6,
         "failure.endurance_limit": 0.0, "failure.saturation": False,
         "failure.ply_strength": False}
DT = 0.005
STATE_OUTPUTS = ("tip_displacement", "tip_twist", "midpoint_stress", "max_sigma2", "xi_max",
                 "xi_mean", "lambda_fl", "cycles", "failed")


def inputs_at(t: float, q: float) -> dict[str, float]:
    """Inputs of step k at time t: the operating q and a harmonic gust history."""
    return {"q_inf": q, "gust_velocity": 0.5 * math.sin(2 * math.pi * 13.0 * t),
            "gust_pressure": 200.0 * math.sin(2 * math.pi * 40.0 * t)}


def run(inst: Any, n: int) -> list[dict[str, Any]]:
    q = float(inst.vars["q_inf"].start)
    rows = []
    for _ in range(n):
        inst.set(**inputs_at(inst.time, q))
        assert inst.step(DT) == 0, inst.messages
        rows.append(inst.outputs())
    return rows


def running(fmu_instance: Any, plate_fmu: Path, n: int = 8) -> Any:
    """An initialised plate that has run n steps (from 8 on, with cycles and damage above
    zero: two damage updates)."""
    inst = fmu_instance(plate_fmu)
    assert inst.initialize(**SMALL) == 0
    run(inst, n)
    out = inst.outputs()
    assert out["tip_displacement"] != 0
    assert n < 8 or (out["cycles"] > 0 and out["xi_max"] > 0)
    return inst


def refused(inst: Any, call: str, *states: str) -> str:
    """The last error message, checked to name ``call`` and the allowed ``states``."""
    assert inst.errors(), inst.messages
    message = inst.errors()[-1]
    assert call in message, message
    for state in states:
        assert state in message, message
    return message


def discards_next_step(inst: Any, before: dict[str, Any]) -> None:
    """The step after an illegal call is discarded and nothing has changed."""
    assert inst.outputs() == before
    inst.set(**inputs_at(inst.time, float(inst.vars["q_inf"].start)))
    assert inst.step(DT) == 2
    assert "error state" in inst.errors()[-1], inst.messages
    assert inst.outputs() == before


# =============================================================== illegal calls (built FMUs)
def test_second_exit_initialization_is_refused_not_a_reset(plate_fmu: Path,
                                                          fmu_instance: Any) -> None:
    """Row 5: a second fmi2ExitInitializationMode in step mode used to re-initialise
    silently (tip, cycles and damage back to 0)."""
    inst = running(fmu_instance, plate_fmu)
    before = inst.outputs()
    assert inst._status(inst.fmu.exitInitializationMode) == 0  # pythonfmu: always OK
    refused(inst, "fmi2ExitInitializationMode", "stepComplete", "initializationMode")
    discards_next_step(inst, before)


def test_enter_initialization_in_step_mode_is_refused(plate_fmu: Path,
                                                      fmu_instance: Any) -> None:
    inst = running(fmu_instance, plate_fmu)
    before = inst.outputs()
    inst._status(inst.fmu.enterInitializationMode)
    refused(inst, "fmi2EnterInitializationMode", "stepComplete", "instantiated")
    discards_next_step(inst, before)


def test_setup_experiment_after_initialisation_is_refused(plate_fmu: Path,
                                                          fmu_instance: Any) -> None:
    inst = running(fmu_instance, plate_fmu)
    before = inst.outputs()
    inst._status(inst.fmu.setupExperiment, None, 5.0)
    refused(inst, "fmi2SetupExperiment", "stepComplete", "instantiated")
    discards_next_step(inst, before)


@pytest.mark.parametrize("mode", ["instantiated", "initializationMode"])
def test_do_step_before_initialisation_is_discarded(plate_fmu: Path, fmu_instance: Any,
                                                    mode: str) -> None:
    inst = fmu_instance(plate_fmu)
    inst.fmu.setupExperiment(startTime=0.0)
    if mode == "initializationMode":
        inst.fmu.enterInitializationMode()
    assert inst.step(DT) == 2
    refused(inst, "fmi2DoStep", mode, "stepComplete")
    assert inst.get("cycles") == 0.0


def test_do_step_after_terminate_is_discarded(plate_fmu: Path, fmu_instance: Any) -> None:
    inst = running(fmu_instance, plate_fmu)
    before = inst.outputs()
    assert inst._status(inst.fmu.terminate) == 0
    assert not inst.errors()
    assert inst.step(DT) == 2
    refused(inst, "fmi2DoStep", "terminated", "stepComplete")
    assert inst.outputs() == before  # the outputs stay readable


@pytest.mark.parametrize("where", ["+0.5 s", "-0.01 s", "back to 0"])
def test_a_communication_point_that_is_not_the_fmus_time_is_refused(
        plate_fmu: Path, fmu_instance: Any, where: str) -> None:
    """Row 6: a currentCommunicationPoint other than the FMU's time was accepted."""
    inst = running(fmu_instance, plate_fmu)
    before = inst.outputs()
    t = {"+0.5 s": inst.time + 0.5, "-0.01 s": inst.time - 0.01, "back to 0": 0.0}[where]
    inst.set(**inputs_at(t, float(inst.vars["q_inf"].start)))
    assert inst._status(inst.fmu.doStep, t, DT) == 2
    message = refused(inst, "fmi2DoStep", "currentCommunicationPoint")
    assert repr(inst.time)[:8] in message  # the FMU's time
    discards_next_step(inst, before)


def test_a_communication_point_a_few_ulps_off_is_accepted(plate_fmu: Path,
                                                          fmu_instance: Any) -> None:
    """Masters add steps differently (n * dt, integer nanoseconds): a few ulps are fine."""
    inst = running(fmu_instance, plate_fmu, 3)
    t = inst.time * (1 + 4 * np.finfo(float).eps)
    assert inst._status(inst.fmu.doStep, t, 0.010000000000000009) == 0, inst.messages


@pytest.mark.parametrize("dt", [0.0, -DT, math.nan, math.inf])
def test_a_step_size_that_is_not_positive_is_refused(plate_fmu: Path, fmu_instance: Any,
                                                     dt: float) -> None:
    inst = running(fmu_instance, plate_fmu, 2)
    before = inst.outputs()
    assert inst._status(inst.fmu.doStep, inst.time, dt) == 2
    refused(inst, "fmi2DoStep", "communicationStepSize")
    discards_next_step(inst, before)


def test_unknown_value_reference_and_setting_an_output_are_refused(plate_fmu: Path,
                                                                  fmu_instance: Any) -> None:
    inst = running(fmu_instance, plate_fmu, 2)
    before = inst.outputs()
    inst.fmu.setReal([10**6], [1.0])
    refused(inst, "fmi2SetReal", "value reference 1000000")
    discards_next_step(inst, before)

    other = running(fmu_instance, plate_fmu, 2)
    before = other.outputs()
    other.set_value("tip_displacement", 1.0)
    refused(other, "fmi2SetReal", "tip_displacement", "output")
    discards_next_step(other, before)


def test_reset_leaves_the_error_state_and_equals_a_fresh_instance(plate_fmu: Path,
                                                                  fmu_instance: Any) -> None:
    inst = running(fmu_instance, plate_fmu, 4)
    inst._status(inst.fmu.exitInitializationMode)  # illegal: error state
    assert inst.step(DT) == 2
    inst.fmu.reset()
    inst.messages.clear()
    assert inst.initialize(**SMALL) == 0
    again = run(inst, 6)
    assert not inst.errors()
    fresh = fmu_instance(plate_fmu, "fresh")
    assert fresh.initialize(**SMALL) == 0
    assert again == run(fresh, 6)


def test_restoring_a_state_restores_its_time(plate_fmu: Path, fmu_instance: Any) -> None:
    """After fmi2SetFMUstate the FMU's time is the state's: continuing from it is legal and
    bit-identical; continuing from the master's later time is refused."""
    inst = running(fmu_instance, plate_fmu, 3)
    t_saved = inst.time
    state = inst.fmu.getFMUstate()
    reference = run(inst, 4)
    t_late = inst.time

    inst.fmu.setFMUstate(state)
    inst.time = t_saved
    assert run(inst, 4) == reference

    inst.fmu.setFMUstate(state)
    before = inst.outputs()
    assert inst._status(inst.fmu.doStep, t_late, DT) == 2
    refused(inst, "fmi2DoStep", "currentCommunicationPoint")
    # a restored state also leaves the error state
    inst.fmu.setFMUstate(state)
    inst.time = t_saved
    assert inst.outputs() == before
    assert run(inst, 4) == reference
    inst.fmu.freeFMUstate(state)


def test_gust_generator_refuses_a_second_initialisation(gust_fmu: Path,
                                                         fmu_instance: Any) -> None:
    g = fmu_instance(gust_fmu)
    assert g.initialize(seed=3, sigma_w=1.0) == 0
    for _ in range(3):
        assert g.step(0.01) == 0
    before = g.get("gust_velocity")
    g._status(g.fmu.exitInitializationMode)
    refused(g, "fmi2ExitInitializationMode", "stepComplete")
    assert g.step(0.01) == 2
    assert g.get("gust_velocity") == before


# ===================================================== the plate slave in process (no FMU)
@pytest.fixture(scope="module")
def plate_module(plate_slave_module: ModuleType) -> ModuleType:
    """fmu_src/DamagedCompositePlate.py imported under a private name."""
    return plate_slave_module


def set_values(slave: Any, values: dict[str, Any]) -> None:
    for name, value in values.items():
        info = slave.var_info[name]
        getattr(slave, f"set_{info.type.lower()}")([info.value_reference], [value])


def make_slave(mod: ModuleType, name: str = "in-process") -> Any:
    """An initialised in-process slave (resources: the package's own presets)."""
    slave = mod.DamagedCompositePlate(instance_name=name,
                                      resources=str(ROOT / "src" / "aerodamage" / "case"))
    slave.setup_experiment(0.0)
    slave.enter_initialization_mode()
    set_values(slave, SMALL)
    slave.exit_initialization_mode()
    assert slave.state == "stepComplete", [m.msg for m in slave.log_queue]
    return slave


def errors(slave: Any) -> list[str]:
    return [m.msg for m in slave.log_queue if int(m.status) == 3]


def step(slave: Any, k: int) -> bool:
    """Step k of the input history from the slave's time."""
    set_values(slave, inputs_at(k * DT, float(slave.var_info["q_inf"].start)))
    return bool(slave.do_step(slave.current_time, DT))


def snapshot(slave: Any) -> Any:
    """The whole FMU state, through a pickle round trip (fmi2SerializeFMUstate)."""
    return pickle.loads(slave._fmu_state_to_bytes(slave._get_fmu_state()))


def assert_bit_equal(a: Any, b: Any, path: str = "state") -> None:
    """``a`` and ``b`` hold the same values bit for bit (arrays by their bytes, floats by
    their bits), recursively through dicts, sequences and objects."""
    assert type(a) is type(b), f"{path}: {type(a).__name__} != {type(b).__name__}"
    if isinstance(a, np.ndarray):
        assert a.shape == b.shape and a.dtype == b.dtype, path
        assert a.tobytes() == b.tobytes(), f"{path}: arrays differ"
    elif isinstance(a, float):
        assert struct.pack("<d", a) == struct.pack("<d", b), f"{path}: {a!r} != {b!r}"
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), f"{path}: keys differ"
        for key in a:
            assert_bit_equal(a[key], b[key], f"{path}[{key!r}]")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), f"{path}: lengths differ"
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_bit_equal(x, y, f"{path}[{i}]")
    elif hasattr(a, "__dict__") and not isinstance(a, type):
        assert_bit_equal(vars(a), vars(b), f"{path}.")
    else:
        assert a == b, f"{path}: {a!r} != {b!r}"


def test_a_step_that_raises_leaves_the_whole_state_bit_identical(
        plate_module: ModuleType, monkeypatch: pytest.MonkeyPatch) -> None:
    """Row 1, slave side: the Simulator's step raises (e.g. MemoryError on a long step)
    after the step's new inputs were handed to it: values, time and simulator state are
    as before, and the retried step gives what an undisturbed run gives."""
    slave = make_slave(plate_module)
    for k in range(5):
        assert step(slave, k)
    before, values, t = snapshot(slave), dict(slave.values), slave.current_time
    sim = slave.core.sim

    def fail(dt: float) -> bool:
        raise MemoryError("injected")

    monkeypatch.setattr(sim, "advance", fail)
    assert not step(slave, 5)  # new inputs set, then the failure
    assert "MemoryError" in errors(slave)[-1] and "state unchanged" in errors(slave)[-1]
    assert slave.current_time == t
    assert {k: v for k, v in slave.values.items() if k not in ("q_inf", "gust_velocity",
                                                                 "gust_pressure")} == \
        {k: v for k, v in values.items() if k not in ("q_inf", "gust_velocity",
                                                      "gust_pressure")}
    set_values(slave, {n: values[n] for n in ("q_inf", "gust_velocity", "gust_pressure")})
    assert_bit_equal(snapshot(slave), before)  # the simulator's held inputs included
    monkeypatch.undo()

    rows = []
    for k in range(5, 9):
        assert step(slave, k)
        rows.append(dict(slave.values))
    ref = make_slave(plate_module, "reference")
    for k in range(5):
        assert step(ref, k)
    expected = []
    for k in range(5, 9):
        assert step(ref, k)
        expected.append(dict(ref.values))
    assert rows == expected


def test_a_failure_inside_the_simulator_mid_step_leaves_the_state_bit_identical(
        plate_module: ModuleType, monkeypatch: pytest.MonkeyPatch) -> None:
    """Row 1: the failure happens inside the Simulator's step, after part of it (the
    response over the step) is computed, in the damage update; the Simulator's step is
    transactional, so the FMU state is bit-identical to the one before the step."""
    from aerodamage.kernels.damage_update import DamageUpdate

    slave = make_slave(plate_module)
    for k in range(3):
        assert step(slave, k)
    set_values(slave, inputs_at(3 * DT, float(slave.var_info["q_inf"].start)))
    before = snapshot(slave)  # with the new inputs set, not yet handed to the simulator
    calls = []

    def fail(*args: Any, **kwargs: Any) -> Any:
        calls.append(1)
        raise MemoryError("injected in the damage growth")

    monkeypatch.setattr(DamageUpdate, "__call__", fail)  # the growth, compiled or numpy
    assert not slave.do_step(slave.current_time, 0.05)  # includes a damage update
    assert calls, "the injected failure was not reached"
    assert_bit_equal(snapshot(slave), before)
    monkeypatch.undo()
    assert slave.do_step(slave.current_time, 0.05)


def test_outputs_lost_after_a_step_put_the_fmu_in_the_error_state(
        plate_module: ModuleType, monkeypatch: pytest.MonkeyPatch) -> None:
    """If the Simulator advanced but its outputs cannot be read, the FMU cannot be
    consistent: it says so and refuses further steps (never a silent wrong result)."""
    slave = make_slave(plate_module)
    assert step(slave, 0)
    before = dict(slave.values)

    def broken(self: Any) -> Any:
        raise MemoryError("injected in outputs")

    monkeypatch.setattr(type(slave.core.sim), "outputs", property(broken))
    monkeypatch.setattr(type(slave.core.sim), "output_values", broken)  # (the FMU's read)
    assert not step(slave, 1)
    monkeypatch.undo()
    assert slave.state == "error" and "outputs could not be read" in errors(slave)[-1]
    assert {k: slave.values[k] for k in STATE_OUTPUTS} == {k: before[k] for k in STATE_OUTPUTS}
    assert not step(slave, 1)
    assert "error state" in errors(slave)[-1]


def test_an_invalid_fmu_state_is_refused(plate_module: ModuleType) -> None:
    slave = make_slave(plate_module)
    assert step(slave, 0)
    before = snapshot(slave)
    slave._set_fmu_state(slave._fmu_state_from_bytes(b"not a pickle"))
    assert "fmi2SetFMUstate" in errors(slave)[-1]
    assert slave.state == "error"
    slave._set_fmu_state(before)  # a valid state restores step mode
    assert slave.state == "stepComplete"
    assert_bit_equal(snapshot(slave), before)
    assert step(slave, 1)


def _resources_with(tmp_path: Path, description: str) -> Path:
    """An FMU folder with the package's presets as resources and ``description`` as its
    modelDescription.xml."""
    import shutil

    resources = tmp_path / "resources"
    shutil.copytree(ROOT / "src" / "aerodamage" / "case" / "presets", resources / "presets")
    (tmp_path / "modelDescription.xml").write_text(description, encoding="utf-8")
    return resources


def test_code_that_does_not_match_the_model_description_refuses_to_run(
        plate_module: ModuleType, plate_fmu: Path, tmp_path: Path) -> None:
    """A host that imported another aerodamage before the FMU runs the FMU's slave with that
    package's variables: if they are not the modelDescription's, every value reference
    would reach the wrong variable. The FMU says so and takes no step."""
    import re
    import zipfile

    with zipfile.ZipFile(plate_fmu) as z:
        text = z.read("modelDescription.xml").decode("utf-8")
    good = make_slave_in(plate_module, _resources_with(tmp_path / "good", text))
    assert good.state == "stepComplete"

    def swap(m: re.Match[str]) -> str:
        return {"q_inf": m.group(0).replace(m.group(2), "999999")}.get(m.group(1), m.group(0))

    bad_text = re.sub(r'name="([^"]+)" valueReference="(\d+)"', swap, text)
    assert bad_text != text
    bad = make_slave_in(plate_module, _resources_with(tmp_path / "bad", bad_text))
    assert bad.state == "error"
    message = errors(bad)[-1]
    assert "modelDescription.xml" in message and "q_inf" in message, message
    assert "aerodamage from" in message  # the package came from the host, not resources/
    assert not bad.do_step(0.0, DT)


def make_slave_in(mod: ModuleType, resources: Path) -> Any:
    slave = mod.DamagedCompositePlate(instance_name="md", resources=str(resources))
    slave.setup_experiment(0.0)
    slave.enter_initialization_mode()
    set_values(slave, SMALL)
    slave.exit_initialization_mode()
    return slave
