"""DamagedCompositePlate.fmu under FMPy: simulate_fmu, a step-by-step master, agreement with
the physics package, FMU state, error handling (input ranges, failure beyond flutter, messages
with logging off), several instances, reset, BLAS threads of the host.

The FMI state machine and transactional steps are in tests/test_fmu_state_machine.py."""

from __future__ import annotations

import json
import math
import os
import resource
import subprocess
import sys
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from aerodamage.case.loader import preset_path

ROOT = Path(__file__).resolve().parent.parent
#: a small, quick version of the paper's cantilever, without the built-in paper gust and
#: without the fatigue threshold of issue 11 (the small gust inputs below stay under its
#: 7 MPa default, and these tests want cycles counted and damage growing)
SMALL = {"mesh.nx": 4, "mesh.ny": 4, "mesh.n_modes": 8, "mesh.n_modes_dynamics": 8,
         "flutter_update_interval": 0.02, "gust.amplitude": 0.0,
         "failure.endurance_limit": 0.0}
DT = 0.005
OUTPUTS = ("tip_displacement", "tip_twist", "midpoint_stress", "max_sigma2", "xi_max",
           "xi_mean", "lambda_bar", "lambda_fl", "q_flutter", "flutter_margin", "cycles",
           "failed")


def direct_simulator(gust: bool = False, **overrides: Any) -> Any:
    """The physics package's Simulator for the FMU's start values plus SMALL (``gust``:
    with the preset's built-in gust instead of SMALL's gust.amplitude = 0)."""
    from aerodamage.analysis.simulator import Simulator, SimulatorSettings
    from aerodamage.case.loader import case_from_dict

    data = tomllib.loads(preset_path("paper-cantilever").read_text())
    data["mesh"] = {"nx": SMALL["mesh.nx"], "ny": SMALL["mesh.ny"],
                    "n_modes": SMALL["mesh.n_modes"],
                    "n_modes_dynamics": SMALL["mesh.n_modes_dynamics"]}
    if not gust:
        data.setdefault("gust", {})["amplitude"] = SMALL["gust.amplitude"]
    data["failure"] = {"endurance_limit": SMALL["failure.endurance_limit"]}
    settings = SimulatorSettings(time_scale=overrides.get("time_scale", 1.0),
                                 flutter_update_interval=SMALL["flutter_update_interval"])
    return Simulator(case_from_dict(data), settings)


def q_paper(inst: Any) -> float:
    """The input's start value: the paper's operating point lambda_bar = 18."""
    return float(inst.vars["q_inf"].start)


def inputs_at(t: float, q18: float) -> dict[str, float]:
    """A q ramp (from 10 %) to the operating point and a gust history (harmonic pressure and
    velocity)."""
    return {"q_inf": q18 * min(1.0, 0.1 + 0.9 * t / 0.05),
            "gust_velocity": 0.5 * math.sin(2 * math.pi * 13.0 * t),
            "gust_pressure": 20.0 * math.sin(2 * math.pi * 40.0 * t)}


def run_master(inst: Any, n: int, q18: float, t0: float = 0.0) -> list[dict[str, Any]]:
    rows = []
    for k in range(n):
        inst.set(**inputs_at(t0 + k * DT, q18))
        assert inst.step(DT) == 0, inst.messages
        rows.append(inst.outputs())
    return rows


def as_array(rows: list[dict[str, Any]]) -> np.ndarray:
    return np.array([[float(r[n]) for n in OUTPUTS] for r in rows])


# ------------------------------------------------------------------------------ FMPy
def test_simulate_fmu_with_input_signals(plate_fmu: Path) -> None:
    from fmpy import read_model_description, simulate_fmu

    md = read_model_description(str(plate_fmu))
    q18 = float(next(v for v in md.modelVariables if v.name == "q_inf").start)
    t = np.linspace(0.0, 0.1, 41)
    signals = np.array([(ti, *inputs_at(ti, q18).values()) for ti in t],
                       dtype=[("time", float), ("q_inf", float), ("gust_velocity", float),
                              ("gust_pressure", float)])
    res = simulate_fmu(str(plate_fmu), start_values=SMALL, input=signals, stop_time=0.1,
                       output_interval=DT, output=list(OUTPUTS))
    assert len(res) == 21
    for name in OUTPUTS:
        assert np.all(np.isfinite(res[name].astype(float))), name
    assert not res["failed"].any()
    assert res["lambda_bar"][0] == pytest.approx(1.8, rel=1e-9)
    assert res["lambda_bar"][-1] == pytest.approx(18.0, rel=1e-9)
    assert np.ptp(res["tip_displacement"]) > 0.0  # the gusts excite the plate
    assert np.all(res["flutter_margin"] > 0.0)


def test_step_master_matches_physics_package(plate_fmu: Path, fmu_instance: Any) -> None:
    inst = fmu_instance(plate_fmu)
    assert inst.initialize(**SMALL) == 0
    q18 = q_paper(inst)
    rows = run_master(inst, 30, q18)
    sim = direct_simulator()
    ref = []
    for k in range(30):
        u = inputs_at(k * DT, q18)
        sim.set_inputs(q_pa=u["q_inf"], gust_velocity=u["gust_velocity"],
                       gust_pressure=u["gust_pressure"])
        assert sim.advance(DT)
        ref.append(dict(sim.outputs))
    np.testing.assert_array_equal(as_array(rows), as_array(ref))


def test_initial_outputs(plate_fmu: Path, fmu_instance: Any) -> None:
    inst = fmu_instance(plate_fmu)
    assert inst.initialize(**SMALL) == 0
    out = inst.outputs()
    sim = direct_simulator()
    sim.set_inputs(q_pa=q_paper(inst), gust_velocity=0.0, gust_pressure=0.0)
    for name in OUTPUTS:
        assert float(out[name]) == float(sim.outputs[name]), name
    assert out["lambda_bar"] == pytest.approx(18.0, rel=1e-12)


# ------------------------------------------------------------------------------ state
def test_state_get_set_and_serialize_continue_bit_identically(plate_fmu: Path,
                                                              fmu_instance: Any) -> None:
    inst = fmu_instance(plate_fmu)
    assert inst.initialize(**SMALL) == 0
    q18 = q_paper(inst)
    run_master(inst, 10, q18)
    t_saved = inst.time
    state = inst.fmu.getFMUstate()
    blob = inst.fmu.serializeFMUstate(state)
    reference = as_array(run_master(inst, 10, q18, t0=t_saved))

    inst.fmu.setFMUstate(state)
    inst.time = t_saved
    again = as_array(run_master(inst, 10, q18, t0=t_saved))
    np.testing.assert_array_equal(again, reference)

    restored = inst.fmu.deSerializeFMUstate(blob)
    inst.fmu.setFMUstate(restored)
    inst.time = t_saved
    np.testing.assert_array_equal(as_array(run_master(inst, 10, q18, t0=t_saved)), reference)
    inst.fmu.freeFMUstate(restored)
    inst.fmu.freeFMUstate(state)

    # a second instance continues from the serialized state of the first
    other = fmu_instance(plate_fmu, "other")
    assert other.initialize(**SMALL) == 0
    st = other.fmu.deSerializeFMUstate(blob)
    other.fmu.setFMUstate(st)
    other.fmu.freeFMUstate(st)
    other.time = t_saved
    np.testing.assert_array_equal(as_array(run_master(other, 10, q18, t0=t_saved)), reference)


# ------------------------------------------------------------------------------ errors
@pytest.mark.parametrize(("name", "value", "expect"), [
    ("geometry.chord", -1.0, "geometry.chord"),
    ("edges.y0", "glued", "edges.y0"),
    ("mesh.nx", 1, "mesh.nx"),
    ("aero.mach", 0.8, "aero.mach"),
    ("layup.angles_deg", "0/ninety", "layup.angles_deg"),
    ("material.type", "wood", "material.type"),
    ("damage.n", 50.0, "damage.n"),
    ("damage.xi_sat", 0.9, "damage.xi_sat"),
    ("max_substep", -1.0, "max_substep"),
    ("gust.omega", float("nan"), "gust.omega"),
    ("gust.kind", "sideways", "gust.kind"),
    ("damage.rate", -1.0, "damage.rate"),
    ("time_scale", 0.0, "time_scale"),
    ("flutter_update_interval", -1.0, "flutter_update_interval"),
    ("damage.xi_uniform", 0.9, "damage.xi_uniform"),
    ("material.E", -1.0, "material.E"),  # checked although the preset lamina does not use it
    ("mesh.ny", 1, "mesh.ny"),
])
def test_bad_parameter_is_reported_at_initialisation(plate_fmu: Path, fmu_instance: Any,
                                                     name: str, value: Any,
                                                     expect: str) -> None:
    inst = fmu_instance(plate_fmu)
    inst.initialize(**{**SMALL, name: value})
    errors = inst.errors()
    assert errors, inst.messages
    assert "fmi2ExitInitializationMode" in errors[0], errors
    # the case file's message: "<name>: <what is allowed>, got <value>"
    assert f"{expect}: " in errors[0] and ", got " in errors[0], errors
    # pythonfmu 0.7.0 cannot return fmi2Error: the FMU refuses to step instead
    assert inst.step(DT) == 2
    assert expect in inst.errors()[-1]
    out = inst.outputs()
    assert all(np.isfinite(float(out[n])) for n in OUTPUTS)


#: the declared range of every input: physical bounds (see DamagedCompositePlate.INPUTS)
INPUT_RANGES = {"q_inf": (0.0, 1e7), "gust_velocity": (-1e3, 1e3),
                "gust_pressure": (-1e7, 1e7)}


def test_every_input_declares_its_range_and_the_zero_order_hold(plate_fmu: Path) -> None:
    from fmpy import read_model_description

    md = read_model_description(str(plate_fmu))
    inputs = {v.name: v for v in md.modelVariables if v.causality == "input"}
    assert set(inputs) == set(INPUT_RANGES)
    for name, (lo, hi) in INPUT_RANGES.items():
        v = inputs[name]
        assert (float(v.min), float(v.max)) == (lo, hi), name
        assert lo <= float(v.start) <= hi, name
        assert "zero-order hold" in v.description, name


@pytest.mark.parametrize(("name", "value", "shown"), [
    ("q_inf", float("nan"), "nan"), ("q_inf", -1.0, "-1"), ("q_inf", float("inf"), "inf"),
    ("q_inf", 1e30, "1e+30"), ("q_inf", 1.0000001e7, "1e+07"),
    ("gust_velocity", float("nan"), "nan"), ("gust_velocity", 1e30, "1e+30"),
    ("gust_velocity", -1001.0, "-1001"),
    ("gust_pressure", float("-inf"), "-inf"), ("gust_pressure", -1e30, "-1e+30"),
])
def test_bad_input_gives_discard_with_message(plate_fmu: Path, fmu_instance: Any, name: str,
                                             value: float, shown: str) -> None:
    inst = fmu_instance(plate_fmu)
    assert inst.initialize(**SMALL) == 0
    q18 = q_paper(inst)
    run_master(inst, 3, q18)
    before = inst.outputs()
    inst.set(**{**inputs_at(inst.time, q18), name: value})
    assert inst.step(DT) == 2
    # the message names the input, its range and the value: "q_inf: a number in [0, 1e+07]
    # Pa, got 1e+30"
    lo, hi = INPUT_RANGES[name]
    assert inst.errors(), inst.messages
    message = inst.errors()[-1]
    assert f"{name}: a number in [{lo:g}, {hi:g}]" in message and f"got {shown}" in message
    assert not inst.get("failed")
    assert inst.outputs() == before
    # the state did not change: with a good input the run goes on as if nothing happened
    rest = run_master(inst, 2, q18, t0=inst.time)
    ref = fmu_instance(plate_fmu, "ref")
    assert ref.initialize(**SMALL) == 0
    run_master(ref, 3, q18)
    np.testing.assert_array_equal(as_array(rest), as_array(run_master(ref, 2, q18, t0=ref.time)))


def test_beyond_flutter_discards_with_failed_and_finite_outputs(plate_fmu: Path,
                                                                fmu_instance: Any) -> None:
    inst = fmu_instance(plate_fmu)
    assert inst.initialize(**SMALL) == 0
    q_fl = inst.get("q_flutter")
    status = 0
    for k in range(400):
        inst.set(q_inf=1.5 * q_fl, gust_velocity=0.0,
                 gust_pressure=50.0 * math.sin(2 * math.pi * 40.0 * k * DT))
        status = inst.step(DT)
        if status != 0:
            break
    assert status == 2, "the response should diverge beyond flutter"
    out = inst.outputs()
    assert out["failed"] is True and out["failure_mode"] == 1  # flutter
    assert all(math.isfinite(float(out[n])) for n in OUTPUTS)
    assert any("failed" in m and "q_inf" in m for m in inst.errors()), inst.messages
    assert inst.step(DT) == 2  # it stays failed


def test_material_failure_discards_naming_the_mode(plate_fmu: Path, fmu_instance: Any) -> None:
    """A material mode (issue 11): an initial damage at the characteristic damage state
    (xi >= 0.9 xi_sat everywhere) fails at the first damage update, below flutter, with
    failure_mode = 2 (saturation) and a message naming the mode and its limit."""
    inst = fmu_instance(plate_fmu)
    assert inst.initialize(**SMALL, **{"damage.xi_uniform": 0.37}) == 0
    assert inst.get("failure_mode") == 0 and inst.get("failed") is False
    status = [inst.step(DT) for _ in range(4)]  # the update at t = 0.02 s
    assert status == [0, 0, 0, 2], inst.messages
    out = inst.outputs()
    assert out["failed"] is True and out["failure_mode"] == 2
    assert out["flutter_margin"] > 0.0
    message = inst.errors()[-1]
    assert "(saturation)" in message and "failure.saturation_extent = 0.05" in message


@pytest.mark.parametrize("q", [1e6, 1e7])
def test_q_far_beyond_flutter_fails_naming_q_inf_and_q_flutter(plate_fmu: Path,
                                                               fmu_instance: Any,
                                                               q: float) -> None:
    """q_inf in range but far beyond flutter: failed = true, discard, finite outputs and a
    message naming q_inf (its value in Pa) and q_flutter (issue 9, row 7)."""
    inst = fmu_instance(plate_fmu)
    assert inst.initialize(**SMALL) == 0
    q_fl = inst.get("q_flutter")
    assert q > 10 * q_fl
    run_master(inst, 2, q_paper(inst))
    inst.set(q_inf=q, gust_velocity=0.0, gust_pressure=0.0)
    assert inst.step(DT) == 2
    out = inst.outputs()
    assert out["failed"] is True
    assert all(math.isfinite(float(out[n])) for n in OUTPUTS)
    message = inst.errors()[-1]
    assert "q_inf" in message and "q_flutter" in message, message
    assert f"{q:g}" in message or f"{q:.6g}" in message, message
    assert inst.step(DT) == 2  # it stays failed


# ------------------------------------------------------------------------------ instances
def test_two_instances_in_one_process_are_independent(plate_fmu: Path,
                                                      fmu_instance: Any) -> None:
    a = fmu_instance(plate_fmu, "a")
    b = fmu_instance(plate_fmu, "b")
    assert a.initialize(**SMALL) == 0
    assert b.initialize(**{**SMALL, "time_scale": 1000.0}) == 0
    q18 = q_paper(a)
    rows_a, rows_b = [], []
    for k in range(10):  # interleaved
        a.set(**inputs_at(k * DT, q18))
        b.set(**inputs_at(k * DT, 0.5 * q18))
        assert a.step(DT) == 0 and b.step(DT) == 0
        rows_a.append(a.outputs())
        rows_b.append(b.outputs())
    alone = fmu_instance(plate_fmu, "alone")
    assert alone.initialize(**SMALL) == 0
    np.testing.assert_array_equal(as_array(rows_a), as_array(run_master(alone, 10, q18)))
    assert rows_b[-1]["lambda_bar"] == pytest.approx(
        9.0 * min(1.0, 0.1 + 0.9 * 9 * DT / 0.05), rel=1e-12)


def test_reset_gives_the_results_of_a_fresh_instance(plate_fmu: Path, fmu_instance: Any) -> None:
    inst = fmu_instance(plate_fmu)
    assert inst.initialize(**SMALL) == 0
    q18 = q_paper(inst)
    first = as_array(run_master(inst, 8, q18))
    inst.fmu.reset()
    assert inst.initialize(**SMALL) == 0
    np.testing.assert_array_equal(as_array(run_master(inst, 8, q18)), first)


def test_fixed_parameter_change_after_initialisation_is_refused(plate_fmu: Path,
                                                                fmu_instance: Any) -> None:
    """An illegal set is not executed, and the step that follows is discarded (issue 9: it
    used to be logged and the run went on as if nothing had been asked)."""
    inst = fmu_instance(plate_fmu)
    assert inst.initialize(**SMALL) == 0
    inst.set_value("geometry.chord", 0.1524)  # the value it has: nothing to refuse
    assert not inst.errors()
    inst.set(**inputs_at(0.0, q_paper(inst)))
    assert inst.step(DT) == 0
    inst.set_value("geometry.chord", 0.3)
    assert inst.get("geometry.chord") == pytest.approx(0.1524)
    assert "geometry.chord" in inst.errors()[-1]
    assert "initializationMode" in inst.errors()[-1]  # the states it is allowed in
    assert inst.step(DT) == 2
    assert "geometry.chord" in inst.errors()[-1]


def test_percent_in_a_string_parameter_does_not_crash_the_host(plate_fmu: Path,
                                                               fmu_instance: Any) -> None:
    inst = fmu_instance(plate_fmu)
    inst.initialize(**{**SMALL, "edges.x0": "%s%s%n"})
    assert "%s%s%n" in inst.errors()[0]


# ------------------------------------------------------------------------------ paper gust
def test_built_in_gust_is_the_simulators_case_gust(plate_fmu: Path, fmu_instance: Any) -> None:
    """The case's gust (default 0.004 at 120 rad/s, a downwash angle) is applied by the
    Simulator inside its steps: the FMU adds nothing, so its outputs are those of the
    Simulator of the same case, bit for bit."""
    inst = fmu_instance(plate_fmu)
    params = {k: v for k, v in SMALL.items() if k != "gust.amplitude"}
    assert inst.initialize(**params) == 0
    assert inst.get("gust.amplitude") == 0.004
    assert inst.get("gust.omega") == 120.0
    q18 = q_paper(inst)
    sim = direct_simulator(gust=True)
    sim.set_inputs(q_pa=q18, gust_velocity=0.0, gust_pressure=0.0)
    rows, ref = [], []
    for _ in range(20):
        assert inst.step(DT) == 0
        rows.append(inst.outputs())
        assert sim.advance(DT)
        ref.append(dict(sim.outputs))
    np.testing.assert_array_equal(as_array(rows), as_array(ref))
    assert np.ptp([r["tip_displacement"] for r in rows]) > 0.0  # the gust excites the plate


def test_default_experiment_is_the_papers_case(plate_fmu: Path) -> None:
    from fmpy import read_model_description

    md = read_model_description(str(plate_fmu))
    de = md.defaultExperiment
    assert float(de.startTime) == 0.0 and float(de.stopTime) > 0.0
    assert 120.0 * float(de.stepSize) < 2 * math.pi / 20  # >= 20 steps per gust period
    start = {v.name: v.start for v in md.modelVariables}
    assert start["gust.amplitude"] == "0.004" and start["layup.angles_deg"] == "0/90/90/0"
    assert start["edges.y0"] == "clamped" and start["material.name"] == "AS4/3502"


def test_zero_dynamic_pressure_steps(plate_fmu: Path, fmu_instance: Any) -> None:
    inst = fmu_instance(plate_fmu)
    assert inst.initialize(**SMALL) == 0
    inst.set(q_inf=0.0, gust_pressure=10.0)
    assert inst.step(DT) == 0
    assert inst.get("flutter_margin") == 1.0


def test_initial_uniform_damage_moves_the_flutter_boundary(plate_fmu: Path) -> None:
    """damage.xi_uniform is the initial damage state: at the paper's uniform ξ = 0.167 the
    FMU's λ̄_FL is the library's (full 40-mode flutter analysis), and above the undamaged
    boundary, as in Table 2's uniform column."""
    from fmpy import simulate_fmu

    from aerodamage.analysis.stability import flutter_summary
    from aerodamage.case.loader import load_case
    from aerodamage.model.assembly import build_model

    res = simulate_fmu(str(plate_fmu), stop_time=0.004, output_interval=0.002,
                       start_values={"damage.xi_uniform": 0.167, "gust.amplitude": 0.0},
                       output=["xi_mean", "xi_max", "lambda_fl"])
    assert res["xi_mean"][0] == pytest.approx(0.167, rel=1e-12)
    model = build_model(load_case("paper-cantilever"))
    ref = flutter_summary(model, 0.167).lambda_fl
    assert res["lambda_fl"][-1] == pytest.approx(ref, rel=2e-3)
    assert res["lambda_fl"][-1] > flutter_summary(model, 0.0).lambda_fl


# ------------------------------------------------------------------------------ messages
@pytest.mark.parametrize("debug_logging", [False, True])
def test_errors_reach_the_host_with_logging_off(plate_fmu: Path, debug_logging: bool) -> None:
    """FMPy's simulate_fmu with its default (logging off) and a logger callback: the bad
    parameter's error arrives, once; debug messages only with logging on (issue 9, row 9).
    pythonfmu 0.7.0 forwards its message queue only while loggingOn is true, so the FMU
    hands error-level messages to the host's logger itself then."""
    from fmpy import simulate_fmu

    messages: list[tuple[int, str]] = []

    def logger(env: Any, name: Any, status: int, category: Any, message: bytes) -> None:
        messages.append((status, message.decode("utf-8", "replace")))

    res = simulate_fmu(str(plate_fmu), start_values={**SMALL, "geometry.chord": -1.0},
                       stop_time=0.01, output_interval=DT, logger=logger,
                       debug_logging=debug_logging)
    assert len(res) <= 2  # no step was taken
    errors = [m for s, m in messages if s == 3]
    init = [m for m in errors if "fmi2ExitInitializationMode" in m]
    assert len(init) == 1, messages
    assert "geometry.chord: a number > 0 m, got -1" in init[0]
    assert any("fmi2DoStep" in m and "geometry.chord" in m for m in errors), messages

    messages.clear()
    simulate_fmu(str(plate_fmu), start_values=SMALL, stop_time=0.01, output_interval=DT,
                 logger=logger, debug_logging=debug_logging)
    assert not [m for s, m in messages if s >= 2], messages
    debug = [m for s, m in messages if s == 0]
    assert bool(debug) == debug_logging, messages


# ------------------------------------------------------------------------------ BLAS threads
#: a host script: numpy first, optionally the gust FMU first, then the plate; prints the
#: plate's outputs (hex) and the BLAS thread counts before and after
BLAS_HOST = r"""
import json, os, sys
import numpy
from threadpoolctl import threadpool_info
from fmpy import simulate_fmu
plate, gust, gust_first = sys.argv[1], sys.argv[2], sys.argv[3] == "1"
threads = lambda: {i["filepath"]: i["num_threads"] for i in threadpool_info()
                   if i["user_api"] == "blas"}
before = threads()
if gust_first:
    simulate_fmu(gust, stop_time=0.05, output_interval=0.001, start_values={"sigma_w": 1.0})
res = simulate_fmu(plate, stop_time=0.3, output_interval=0.002,
                   start_values={"flutter_update_interval": 0.02},
                   output=["tip_displacement", "midpoint_stress", "xi_max", "lambda_fl",
                           "cycles"])
print(json.dumps({"before": before, "after": threads(),
                  "out": {n: [float(x).hex() for x in res[n]] for n in res.dtype.names}}))
sys.stdout.flush()
os._exit(0)  # pythonfmu 0.7.0 can abort at interpreter exit (README, Known limitations)
"""
BLAS_HOST_MEMORY = 4 * 1024**3


def _run_blas_host(plate_fmu: Path, gust_fmu: Path, gust_first: bool,
                   threads: str | None) -> dict[str, Any]:
    env = {k: v for k, v in os.environ.items()
           if k not in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    if threads is not None:
        env["OPENBLAS_NUM_THREADS"] = threads

    def cap() -> None:
        resource.setrlimit(resource.RLIMIT_AS, (BLAS_HOST_MEMORY, BLAS_HOST_MEMORY))

    res = subprocess.run([sys.executable, "-c", BLAS_HOST, str(plate_fmu), str(gust_fmu),
                          "1" if gust_first else "0"], capture_output=True, text=True,
                         env=env, timeout=600, preexec_fn=cap, check=False)
    assert res.returncode == 0, res.stdout + res.stderr
    return json.loads(res.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("host_threads", [None, "2"])
def test_outputs_do_not_depend_on_the_hosts_blas_threads(plate_fmu: Path, gust_fmu: Path,
                                                         host_threads: str | None) -> None:
    """A host with multi-threaded BLAS (OPENBLAS_NUM_THREADS unset or 2, numpy imported
    first, the gust FMU run first) gets the outputs of a fresh single-threaded process bit
    for bit, and its own thread setting back (issue 9, row 12)."""
    threaded = _run_blas_host(plate_fmu, gust_fmu, True, host_threads)
    fresh = _run_blas_host(plate_fmu, gust_fmu, False, "1")
    assert set(fresh["after"].values()) == {1}
    expected = 2 if host_threads == "2" else min(os.cpu_count() or 1, 64)
    assert set(threaded["after"].values()) == {expected}  # the host's setting, unchanged
    for path, n in threaded["before"].items():
        assert threaded["after"][path] == n
    assert threaded["out"] == fresh["out"]
