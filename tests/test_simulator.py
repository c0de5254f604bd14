"""The time-domain Simulator behind the FMU: its response against the periodic steady state,
its state handling, failure, and its flutter boundary -- the case's flutter analysis, so that
the FMU and the CLI give one λ̄_FL per case (issue 8).

The Simulator's λ̄_FL is checked against a fresh ``flutter_summary`` of its damage field as the
damage grows (tolerance ``TRACKING_RTOL``): the flutter basis is carried from one refresh to
the next by one subspace iteration instead of a new eigensolution.
"""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from aerodamage.analysis.evolution import periodic_response
from aerodamage.analysis.simulator import Simulator, SimulatorSettings
from aerodamage.analysis.stability import flutter_summary
from aerodamage.case.loader import load_case, preset_path
from aerodamage.checks import InvalidValueError
from aerodamage.frontends.cli import main
from aerodamage.model.assembly import build_model

#: relative agreement of the Simulator's λ̄_FL with flutter_summary of its damage field
TRACKING_RTOL = 1e-7


def _sim(**kw):
    case = load_case("paper-cantilever")
    return Simulator(case, SimulatorSettings(**kw))


@pytest.mark.parametrize("initial_state", ["rest", "periodic"])
def test_simulator_harmonic_gust_matches_periodic_response(initial_state: str) -> None:
    """The Simulator's built-in harmonic gust (the case's [gust], integrated inside the
    steps) reaches the periodic steady state of ``periodic_response`` (same physics,
    different driver) from rest, and is on it from the start with the periodic initial
    state (to the first-order-hold error of periodic_response at 1024 samples, 1.3e-6)."""
    sim = _sim(flutter_update_interval=1e3, initial_state=initial_state)
    lam = 12.0
    c = sim.case
    q = lam * math.sqrt(c.aero.mach**2 - 1) * sim.plant.model.D_R / (2 * c.geometry.chord**3)
    sim.set_inputs(q_pa=q)
    assert sim.lambda_bar == pytest.approx(lam, rel=1e-12)
    gust = c.gust
    n_per = 256
    dt = gust.period / n_per
    periods = 40 if initial_state == "rest" else 1
    tips = [sim.outputs["tip_displacement"]]
    for _ in range(n_per * periods):
        assert sim.advance(dt)
        tips.append(sim.outputs["tip_displacement"])
    ref = periodic_response(sim.plant, sim.xi, lam, replace(gust, samples_per_period=1024),
                            c.damage_law)
    tip_ref = ref.eta[:, : sim.plant.n] @ sim.plant.tip_te
    amp_ref = abs(tip_ref).max()
    assert max(abs(t) for t in tips[-n_per:]) == pytest.approx(amp_ref, rel=0.01)
    if initial_state == "periodic":
        # the tip over the first period, sample for sample (periodic_response starts at t = 0)
        assert max(abs(t - r) for t, r in zip(tips, tip_ref[::4], strict=True)) \
            < 1e-5 * amp_ref


def test_simulator_state_round_trip_is_bit_identical() -> None:
    sim = _sim(time_scale=1e3, flutter_update_interval=0.02)
    sim.set_inputs(q_pa=12000.0, gust_pressure=40.0)
    for _ in range(10):
        sim.advance(0.01)
    state = sim.get_state()
    a = [(sim.advance(0.01), sim.outputs)[1] for _ in range(10)]
    sim.set_state(state)
    b = [(sim.advance(0.01), sim.outputs)[1] for _ in range(10)]
    assert a == b
    assert a[-1]["xi_max"] > 0.0


def test_a_state_of_another_version_or_simulator_is_refused_and_the_state_kept() -> None:
    """set_state names what is wrong (not a state, another case, a state saved by an older
    version: its samples a tuple of blocks) and leaves the simulator as it was."""
    import copy

    sim = _sim()
    sim.set_inputs(q_pa=12000.0)
    sim.advance(0.01)
    state = sim.get_state()
    before = sim.outputs
    old = copy.copy(state)
    old["state"] = copy.copy(state["state"])
    old["state"].buffer = (np.zeros((1, sim.plant.n)),)  # the tuple of blocks before 4531a92
    for bad, match in ((None, "not a Simulator state"), ({"state": 1}, "not a Simulator"),
                       (old, "another version of aerodamage"),
                       ({**state, "settings": None}, "another case or settings")):
        with pytest.raises(ValueError, match=match):
            sim.set_state(bad)  # type: ignore[arg-type]
        assert sim.outputs == before


def test_simulator_flags_flutter_and_stays_finite() -> None:
    sim = _sim()
    q_fl = sim.outputs["q_flutter"]
    sim.set_inputs(q_pa=1.05 * q_fl, gust_pressure=1.0)
    ok = [sim.advance(0.01) for _ in range(5)]
    out = sim.outputs
    assert ok == [False] * 5 and out["failed"] is True
    assert all(math.isfinite(v) for k, v in out.items() if k != "failed")
    assert out["flutter_margin"] < 0
    assert sim.failure is not None and sim.failure.startswith("q_inf: ")
    assert f"q_flutter = {q_fl:.6g} Pa" in sim.failure


def test_simulator_rejects_bad_inputs_without_losing_state() -> None:
    sim = _sim()
    sim.set_inputs(q_pa=5000.0)
    sim.advance(0.01)
    before = sim.get_state()
    for kw, message in (({"q_pa": -1.0}, r"q_inf: a number >= 0 Pa, got -1"),
                        ({"q_pa": float("nan")}, r"q_inf: a number >= 0 Pa, got nan"),
                        ({"gust_velocity": float("inf")},
                         r"gust_velocity: a finite number, got inf"),
                        ({"gust_pressure": "1"}, r"gust_pressure: a finite number, got '1'")):
        with pytest.raises(InvalidValueError, match=rf"^{message}$"):
            sim.set_inputs(**kw)
    with pytest.raises(InvalidValueError, match=r"^dt: a number > 0 s, got 0$"):
        sim.advance(0.0)
    assert sim.get_state()["state"].q == before["state"].q


# ---------------------------------------------------------------- one λ̄_FL per case
def _case_file(tmp_path: Path, n_modes: int) -> Path:
    """The paper-cantilever preset with ``mesh.n_modes`` changed, as a case file."""
    text = preset_path("paper-cantilever").read_text(encoding="utf-8")
    assert "n_modes = 40" in text
    path = tmp_path / f"cantilever-{n_modes}.toml"
    path.write_text(text.replace("n_modes = 40", f"n_modes = {n_modes}"), encoding="utf-8")
    return path


def _cli_flutter(case: str | Path, capsys: pytest.CaptureFixture[str]) -> dict[str, Any]:
    assert main(["flutter", str(case), "--json"]) == 0
    return dict(json.loads(capsys.readouterr().out))


def test_initial_flutter_boundary_is_the_cli_answer(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    """λ̄_FL and q_flutter at the start are those of ``aerodamage flutter`` (same operations:
    equal to the last bit), on the case's mesh.n_modes modes, which therefore matter."""
    cli = _cli_flutter("paper-cantilever", capsys)
    out = _sim().outputs
    assert out["lambda_fl"] == cli["lambda_fl"]
    assert out["q_flutter"] == cli["q_flutter_pa"]
    assert out["lambda_fl"] == pytest.approx(20.400595, abs=5e-7)
    path = _case_file(tmp_path, 12)
    cli12 = _cli_flutter(path, capsys)
    out12 = Simulator(load_case(path)).outputs
    assert out12["lambda_fl"] == cli12["lambda_fl"]
    assert abs(out12["lambda_fl"] / out["lambda_fl"] - 1) > 1e-5  # n_modes has an effect


def _grow(sim: Simulator, lam: float, t_end: float, dt: float = 0.005) -> list[Any]:
    """Step the Simulator at λ̄ under the case's built-in harmonic gust until ``t_end``; the
    states just after each refresh of the operators."""
    sim.set_inputs(q_pa=sim.case.q_of_lambda(lam))
    states, version = [], 0
    for _ in range(round(t_end / dt)):
        assert sim.advance(dt)
        st = sim.get_state()["state"]
        if st.damage_version != version:
            version = st.damage_version
            states.append(st)
    return states


def test_flutter_boundary_follows_a_fresh_flutter_analysis_as_damage_grows() -> None:
    """Large damage steps (time_scale 3e5: ξ_max to ~0.25 in 5 refreshes): after every refresh
    the Simulator's λ̄_FL is flutter_summary of its damage field to TRACKING_RTOL."""
    sim = _sim(time_scale=3e5)
    model = build_model(sim.case)
    states = _grow(sim, 18.0, 0.3)
    assert len(states) >= 4 and float(states[-1].xi.max()) > 0.15
    for st in states:
        ref = flutter_summary(model, st.xi_ops)
        assert st.flutter.lam_fl == pytest.approx(ref.lambda_fl, rel=TRACKING_RTOL)
        assert st.flutter.q_flutter == pytest.approx(ref.q_flutter_pa, rel=TRACKING_RTOL)
    # the outputs are the current estimate; reset restores the exact initial one
    assert sim.outputs["lambda_fl"] == states[-1].flutter.lam_fl
    first = _sim().outputs["lambda_fl"]
    assert sim.outputs["lambda_fl"] != first
    sim.reset()
    assert sim.outputs["lambda_fl"] == first and sim.outputs["xi_max"] == 0.0


def test_fmu_lambda_fl_after_initialisation_is_the_cli_answer(
        plate_fmu: Path, fmu_instance: Any, tmp_path: Path,
        capsys: pytest.CaptureFixture[str]) -> None:
    """DamagedCompositePlate.fmu (default parameters: paper-cantilever) outputs the CLI's
    λ̄_FL after initialisation, and its mesh.n_modes parameter changes it as the case's
    mesh.n_modes changes the CLI's."""
    cli40 = _cli_flutter("paper-cantilever", capsys)
    cli12 = _cli_flutter(_case_file(tmp_path, 12), capsys)
    for n_modes, cli in ((40, cli40), (12, cli12)):
        inst = fmu_instance(plate_fmu, f"n{n_modes}")
        assert inst.initialize(**{"mesh.n_modes": n_modes}) == 0, inst.messages
        assert inst.get("lambda_fl") == pytest.approx(cli["lambda_fl"], rel=1e-9)
        assert inst.get("q_flutter") == pytest.approx(cli["q_flutter_pa"], rel=1e-9)
    assert abs(cli12["lambda_fl"] / cli40["lambda_fl"] - 1) > 1e-5


def test_gust_velocity_without_air_density_adds_no_load() -> None:
    """μ/M = 0: ρ∞ = 0 and U∞ = inf, so a gust velocity gives no pressure (no division by 0);
    λ̄_FL is then λ̄_CR (no aerodynamic damping)."""
    case = load_case("paper-cantilever")
    case = replace(case, aero=replace(case.aero, mu_over_mach=0.0),
                   gust=replace(case.gust, amplitude=0.0))
    sim = Simulator(case)
    sim.set_inputs(q_pa=case.q_of_lambda(10.0), gust_velocity=3.0)
    assert sim.advance(0.01)
    assert sim.outputs["tip_displacement"] == 0.0
    assert sim.outputs["lambda_fl"] == pytest.approx(
        flutter_summary(build_model(case)).lambda_cr, rel=1e-3)
