"""DamagedCompositePlate.fmu under FMPy: simulate_fmu, a step-by-step master, agreement with
the physics package, FMU state, error handling, several instances, reset."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from aerodamage.case.loader import preset_path

ROOT = Path(__file__).resolve().parent.parent
#: a small, quick version of the paper's cantilever, without the built-in paper gust
SMALL = {"mesh.nx": 4, "mesh.ny": 4, "mesh.n_modes": 8, "mesh.n_modes_dynamics": 8,
         "flutter_update_interval": 0.02, "gust.amplitude": 0.0}
DT = 0.005
OUTPUTS = ("tip_displacement", "tip_twist", "midpoint_stress", "max_sigma2", "xi_max",
           "xi_mean", "lambda_bar", "lambda_fl", "q_flutter", "flutter_margin", "cycles",
           "failed")


def direct_simulator(**overrides: Any) -> Any:
    """The physics package's Simulator for the FMU's start values plus SMALL."""
    from aerodamage.analysis.simulator import Simulator, SimulatorSettings
    from aerodamage.case.loader import case_from_dict

    data = tomllib.loads(preset_path("paper-cantilever").read_text())
    data["mesh"] = {"nx": SMALL["mesh.nx"], "ny": SMALL["mesh.ny"],
                    "n_modes": SMALL["mesh.n_modes"],
                    "n_modes_dynamics": SMALL["mesh.n_modes_dynamics"]}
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


@pytest.mark.parametrize(("name", "value"), [
    ("q_inf", float("nan")), ("q_inf", -1.0), ("q_inf", float("inf")),
    ("gust_velocity", float("nan")), ("gust_pressure", float("-inf")),
])
def test_bad_input_gives_discard_with_message(plate_fmu: Path, fmu_instance: Any, name: str,
                                             value: float) -> None:
    inst = fmu_instance(plate_fmu)
    assert inst.initialize(**SMALL) == 0
    q18 = q_paper(inst)
    run_master(inst, 3, q18)
    before = inst.outputs()
    inst.set(**{**inputs_at(inst.time, q18), name: value})
    assert inst.step(DT) == 2
    assert inst.errors() and name in inst.errors()[-1], inst.messages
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
    assert out["failed"] is True
    assert all(math.isfinite(float(out[n])) for n in OUTPUTS)
    assert any("failed" in m for _, m in inst.messages)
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
    inst = fmu_instance(plate_fmu)
    assert inst.initialize(**SMALL) == 0
    inst.set_value("geometry.chord", 0.3)
    assert inst.get("geometry.chord") == pytest.approx(0.1524)
    assert "geometry.chord" in inst.errors()[-1]
    inst.set(**inputs_at(0.0, q_paper(inst)))
    assert inst.step(DT) == 0


def test_percent_in_a_string_parameter_does_not_crash_the_host(plate_fmu: Path,
                                                               fmu_instance: Any) -> None:
    inst = fmu_instance(plate_fmu)
    inst.initialize(**{**SMALL, "edges.x0": "%s%s%n"})
    assert "%s%s%n" in inst.errors()[0]


# ------------------------------------------------------------------------------ paper gust
def test_built_in_gust_is_the_papers_forcing(plate_fmu: Path, fmu_instance: Any) -> None:
    """The case's gust (default 0.004 at 120 rad/s, a downwash angle) = the gust pressure
    (2q/beta)(M^2-2)/(M^2-1) G_A(t) sampled at mid-step, as computed by the physics."""
    from aerodamage.analysis.evolution import gust_pressure_per_unit

    inst = fmu_instance(plate_fmu)
    params = {k: v for k, v in SMALL.items() if k != "gust.amplitude"}
    assert inst.initialize(**params) == 0
    assert inst.get("gust.amplitude") == 0.004
    assert inst.get("gust.omega") == 120.0
    q18 = q_paper(inst)
    sim = direct_simulator()
    sim.set_inputs(q_pa=q18)
    per_unit = gust_pressure_per_unit(sim.case, sim.lambda_bar, "downwash")
    rows, ref = [], []
    for k in range(20):
        assert inst.step(DT) == 0
        rows.append(inst.outputs())
        sim.set_inputs(gust_pressure=0.004 * math.sin(120.0 * (k + 0.5) * DT) * per_unit)
        assert sim.advance(DT)
        ref.append(dict(sim.outputs))
    np.testing.assert_allclose(as_array(rows), as_array(ref), rtol=1e-12, atol=1e-300)
    assert np.ptp([r["tip_displacement"] for r in rows]) > 0.0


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
