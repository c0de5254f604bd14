"""Failure modes below the flutter boundary (issue 11): the kernels against hand-worked
single-element cases and published numbers, the ``[failure]`` keys and their errors, the
fatigue threshold, and the result contract of ``evolve`` and the ``Simulator``.

Provenance of the published numbers: docs/verification.md, "Ply strengths and the failure
criteria".
"""

from __future__ import annotations

import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from aerodamage.analysis import evolution
from aerodamage.analysis.simulator import Simulator, SimulatorSettings
from aerodamage.case import schema
from aerodamage.case.loader import CaseError, case_from_dict, load_case
from aerodamage.kernels import failure
from aerodamage.kernels.damage import DamageLaw, block_damage_sum
from aerodamage.kernels.materials import AS4_3502, AS4_3502_STRENGTHS, PSI, PlyStrengths
from aerodamage.kernels.rainflow import rainflow_damage_sum
from aerodamage.model.plant import build_plant

MODELS = (Path(__file__).resolve().parent.parent / "src" / "aerodamage" / "case"
          / "presets")

pytestmark = pytest.mark.kernel


def _preset_dict(name: str = "paper-cantilever") -> dict:
    return tomllib.loads((MODELS / f"{name}.toml").read_text())


def _with_failure(**keys: object) -> dict:
    data = _preset_dict()
    data["failure"] = dict(keys)
    return data


# ------------------------------------------------------------------------ the modes
def test_failure_modes_and_their_codes() -> None:
    assert failure.FAILURE_MODES == ("flutter", "saturation", "ply_strength")
    assert failure.MATERIAL_MODES == ("saturation", "ply_strength")
    assert [failure.mode_code(m) for m in (None, *failure.FAILURE_MODES)] == [0, 1, 2, 3]
    with pytest.raises(ValueError, match=r"^failure_mode: None or one of 'flutter', "):
        failure.mode_code("buckling")


# --------------------------------------------------------------- Hashin, by hand
def test_hashin_single_element_by_hand() -> None:
    """Hashin (1980) plane-stress criteria for one element's ply, each index worked out by
    hand from the formulas (strengths chosen independently of any preset)."""
    st = dict(X_T=1500e6, X_C=1200e6, Y_T=50e6, Y_C=200e6, S=80e6)
    # tension/tension: fibre (600/1500)^2 + (30/80)^2, matrix (30/50)^2 + (30/80)^2
    fib, mat = failure.hashin_indices([600e6, 30e6, 30e6], **st)
    assert float(fib) == pytest.approx(0.16 + 0.140625, rel=1e-14)
    assert float(mat) == pytest.approx(0.36 + 0.140625, rel=1e-14)
    # compression/compression: fibre (900/1200)^2, matrix (100/200)^2 + (30/80)^2
    # (S_T = Y_C/2: the linear term of Hashin's matrix-compression mode vanishes)
    fib, mat = failure.hashin_indices([-900e6, -100e6, -30e6], **st)
    assert float(fib) == pytest.approx(0.5625, rel=1e-14)
    assert float(mat) == pytest.approx(0.25 + 0.140625, rel=1e-14)
    # exactly at the transverse tensile strength: matrix index 1 (failure)
    _, mat = failure.hashin_indices([0.0, 50e6, 0.0], **st)
    assert float(mat) == pytest.approx(1.0, rel=1e-14)
    with pytest.raises(ValueError, match=r"^sigma: an array of shape \(\.\.\., 3\)"):
        failure.hashin_indices([1.0, 2.0], **st)


def test_residual_strength_follows_the_residual_stiffness_of_table1() -> None:
    """Y_T(ξ) = Y_T E2(ξ)/E2 with the paper's Table 1 (AS4/3502, E2 = 1.45e6 psi undamaged,
    0.96e6 psi at ξ = 0.4, printed to 0.01e6 psi); S is kept (C13 = 0: G12 undamaged)."""
    y_t, s = failure.residual_strengths(AS4_3502_STRENGTHS, AS4_3502, 0.4)
    assert float(y_t) / AS4_3502_STRENGTHS.Y_T == pytest.approx(0.96 / 1.45, abs=0.005 / 1.45)
    assert float(s) == AS4_3502_STRENGTHS.S
    # the damaged ply's matrix index by hand: sigma2 at half the residual Y_T -> 0.25
    sigma2 = 0.5 * AS4_3502_STRENGTHS.Y_T * 0.95819 / 1.45  # Table 1's adopted E2 at 0.4
    idx = failure.ply_strength_index(AS4_3502_STRENGTHS, AS4_3502, [0.0, sigma2, 0.0], 0.4)
    assert float(idx) == pytest.approx(0.25, rel=1e-4)


def test_residual_strengths_are_linear_and_the_scalar_bound_is_the_array_bound() -> None:
    """The screen's first bound rests on two facts: the residual strengths are linear in ξ
    (so least at an end of any range; checked against ``residual_strengths`` at many ξ) and
    the scalar bound equals ``hashin_upper_bound`` of a symmetric envelope."""
    yt0, dyt, s0, ds = failure.residual_strength_lines(AS4_3502_STRENGTHS, AS4_3502)
    xi = np.linspace(0.0, 0.7, 15)
    y_t, s = failure.residual_strengths(AS4_3502_STRENGTHS, AS4_3502, xi)
    np.testing.assert_allclose(y_t, yt0 + dyt * xi, rtol=1e-12)
    np.testing.assert_allclose(s, s0 + ds * xi, rtol=1e-12)
    assert dyt < 0.0 and ds <= 0.0  # damage weakens the ply (AS4/3502: not in shear)
    rng = np.random.default_rng(5)
    for _ in range(50):
        top = rng.uniform(0.0, 1.0, 3) * [2e9, 300e6, 150e6]
        x = float(rng.uniform(0.0, 0.7))
        ref = failure.hashin_upper_bound(AS4_3502_STRENGTHS, AS4_3502, top, -top, x)
        got = failure.hashin_bound_of_extremes(AS4_3502_STRENGTHS, yt0 + dyt * x,
                                               s0 + ds * x, *top.tolist())
        assert got == pytest.approx(ref, rel=1e-12)


def test_the_screens_bounds_are_above_the_exact_index() -> None:
    """``evolution.strength_index`` with ``at_least``: each of its three bounds (weakest ply,
    envelope per point, extremes per point) is >= the exact index over a response of the
    default plate with a damaged field, and it returns the exact index when the bounds reach
    at_least (the screen never hides a failure)."""
    case = load_case("paper-cantilever")
    plant = build_plant(case, case.mesh.n_modes_dynamics)
    rng = np.random.default_rng(3)
    xi = rng.uniform(0.0, 0.3, size=(plant.model.n_elem, plant.model.n_ply))
    ops = evolution.stress_operators(plant, xi)
    t = np.linspace(0.0, 0.05, 200)[:, None]
    eta = (np.sin(120.0 * t + rng.uniform(0, 6, plant.n)) * 1e-3
           * rng.uniform(0.1, 1.0, plant.n) / np.arange(1, plant.n + 1))
    exact = evolution.strength_index(plant, xi, ops, eta)
    assert exact > 0.0
    for at_least in (1e-9, exact * 1.01, 2.0 * exact, 1e9):
        got = evolution.strength_index(plant, xi, ops, eta, at_least=at_least)
        assert got >= exact * (1 - 1e-12)
        if got >= at_least:  # no bound below at_least: the exact index
            assert got == pytest.approx(exact, rel=1e-12)


def test_upper_bound_of_the_index_over_a_history() -> None:
    """The Simulator's screen: the bound from each component's extremes is >= the largest
    index of every sample, and equal to it for a one-sample history."""
    rng = np.random.default_rng(7)
    hist = rng.normal(size=(50, 6, 3)) * [800e6, 40e6, 50e6]
    xi = rng.uniform(0.0, 0.4, size=6)
    exact = failure.ply_strength_index(AS4_3502_STRENGTHS, AS4_3502, hist, xi).max()
    bound = failure.hashin_upper_bound(AS4_3502_STRENGTHS, AS4_3502, hist.max(axis=0),
                                       hist.min(axis=0), xi)
    assert bound >= exact > 0.0
    one = hist[:1]
    assert failure.hashin_upper_bound(AS4_3502_STRENGTHS, AS4_3502, one[0], one[0], xi) == \
        pytest.approx(failure.ply_strength_index(AS4_3502_STRENGTHS, AS4_3502, one, xi).max(),
                      rel=1e-14)


def test_published_as4_3502_strengths_in_the_preset() -> None:
    """MIL-HDBK-17 AS4/3502 lamina strengths (ksi): 258 / 204 / 7.76 / 34.6 / 14.8."""
    ksi = 1000.0 * 4.4482216152605 / 0.0254**2
    st = AS4_3502_STRENGTHS
    assert (st.X_T, st.X_C, st.Y_T, st.Y_C, st.S) == pytest.approx(
        (258 * ksi, 204 * ksi, 7.76 * ksi, 34.6 * ksi, 14.8 * ksi), rel=1e-12)
    assert 1000.0 * PSI == pytest.approx(ksi, rel=1e-15)
    crit = load_case("paper-cantilever").failure
    assert crit.ply_strength and crit.strengths == st
    # an isotropic preset has no published strengths: the mode is off unless given
    assert not load_case("square-ssss").failure.ply_strength
    with pytest.raises(ValueError, match=r"^Y_T: a number > 0 Pa, got 0$"):
        PlyStrengths(X_T=1.0, X_C=1.0, Y_T=0.0, Y_C=1.0, S=1.0)


# --------------------------------------------------------------- the CDS, by hand
def test_saturated_extent_single_elements_by_hand() -> None:
    xi = np.array([[0.37, 0.10], [0.35, 0.00], [0.361, 0.39], [0.10, 0.00]])
    # saturated at xi >= 0.9 * 0.4 = 0.36: ply 0 elements 0 and 2, ply 1 element 2
    ext = failure.saturated_extent(xi, 0.4, 0.9)
    np.testing.assert_array_equal(ext, [2 / 4, 1 / 4])
    np.testing.assert_array_equal(failure.saturated_extent(xi, 0.4, 0.9, checked=False), ext)
    ext = failure.saturated_extent(xi, 0.4, 0.9, weights=[1.0, 1.0, 2.0, 0.0])
    np.testing.assert_array_equal(ext, [3 / 4, 2 / 4])
    crit = failure.FailureCriteria(saturation_extent=0.5)
    assert failure.saturation_reached(crit, xi, 0.4)
    assert not failure.saturation_reached(replace(crit, saturation_extent=0.6), xi, 0.4)
    assert not failure.saturation_reached(replace(crit, saturation=False), xi, 0.4)
    assert failure.material_failure(crit, xi, 0.4, 1.5) == ("saturation",)
    on = replace(crit, ply_strength=True, strengths=AS4_3502_STRENGTHS)
    assert failure.material_failure(on, xi, 0.4, 1.0) == ("saturation", "ply_strength")
    assert failure.material_failure(on, xi, 0.4, 0.999) == ("saturation",)


# ---------------------------------------------------------------- the threshold
def test_a_cycle_just_below_the_endurance_limit_adds_exactly_zero() -> None:
    e = 5.0e6
    law = DamageLaw(endurance=e)
    below = np.array([0.0, e * (1 - 1e-9), 0.0, -e, 0.0])
    above = np.array([0.0, e * (1 + 1e-9), 0.0, -e, 0.0])
    assert float(block_damage_sum(law, below, periodic=True)) == 0.0
    got = float(block_damage_sum(law, above, periodic=True))
    assert got == pytest.approx((e * (1 + 1e-9)) ** 7, rel=1e-12)  # the full sigma^m
    # the same from the counting kernel, and "range" driving (the tensile range)
    assert float(rainflow_damage_sum(below, 7.0, endurance=e, periodic=True)) == 0.0
    assert float(rainflow_damage_sum(above, 7.0, endurance=e, periodic=True)) > 0.0
    assert float(rainflow_damage_sum(below, 7.0, endurance=e, driving="range",
                                     periodic=True)) == 0.0
    # the case's default is the law's
    assert DamageLaw().endurance == schema.key("failure.endurance_limit").default
    assert load_case("paper-cantilever").damage_law.endurance == 7.0e6


def test_the_threshold_stops_growth_in_evolve_and_the_simulator() -> None:
    """Below the endurance limit nothing grows, in both drivers (the paper's lower bound)."""
    case = load_case("paper-cantilever")
    plant = build_plant(case, 8)
    res = evolution.evolve(plant, 10.0)  # peak sigma2 ~1.5 MPa < 7 MPa
    assert res.xi.max() == 0.0 and not res.failed and res.saturated
    assert res.failure_mode is None and res.cycles_to_mode == {}
    sim = Simulator(case, SimulatorSettings(n_modes=8, time_scale=1e4))
    sim.set_inputs(q_pa=case.q_of_lambda(10.0))
    assert sim.advance(0.2)
    assert sim.xi.max() == 0.0


# ---------------------------------------------------------------- case keys
@pytest.mark.parametrize(("keys", "message"), [
    ({"saturation_fraction": 0.0},
     r"^failure\.saturation_fraction: a number in \(0, 1\], got 0$"),
    ({"saturation_extent": 1.5},
     r"^failure\.saturation_extent: a number in \(0, 1\], got 1\.5$"),
    ({"saturation": "yes"}, r"^failure\.saturation: true or false, got 'yes'$"),
    ({"ply_strength": 1}, r"^failure\.ply_strength: true or false, got 1$"),
    ({"endurance_limit": -1.0}, r"^failure\.endurance_limit: a number >= 0 Pa, got -1$"),
    ({"Y_T": -5.0}, r"^failure\.Y_T: a number > 0 Pa, got -5$"),
    ({"X_T": 2e9}, r"^failure\.X_C: a number > 0 Pa \(give all five ply strengths X_T, X_C, "
                   r"Y_T, Y_C, S, or none for the preset's\), got no value$"),
    ({"endurance_limit": 30e6}, r"^damage\.reference_stress: a number >= 3e\+07 Pa \(at or "
                                r"above failure\.endurance_limit"),
    ({"mode": "x"}, r"^failure\.mode: unknown key \(the keys of \[failure\]: saturation, "),
])
def test_failure_key_errors(keys: dict, message: str) -> None:
    with pytest.raises(CaseError, match=message):
        case_from_dict(_with_failure(**keys))


def test_ply_strength_needs_strengths_for_a_lamina_without_published_ones() -> None:
    data = _preset_dict("square-ssss")
    data["failure"] = {"ply_strength": True}
    with pytest.raises(CaseError, match=r"^failure\.ply_strength: false, or true with the "
                                        r"five ply strengths failure\.X_T, "):
        case_from_dict(data)
    data["failure"].update(X_T=1e9, X_C=1e9, Y_T=5e7, Y_C=2e8, S=8e7)
    crit = case_from_dict(data).failure
    assert crit.ply_strength and crit.strengths == PlyStrengths(1e9, 1e9, 5e7, 2e8, 8e7)


# ---------------------------------------------------------------- the contract
def _weak_case() -> object:
    """paper-cantilever whose plies are 100x weaker across the fibres: fails by ply
    strength at once."""
    data = _with_failure(X_T=1.8e9, X_C=1.4e9, Y_T=0.5e6, Y_C=2.4e6, S=1.0e6)
    return case_from_dict(data)


def test_evolve_result_carries_the_mode() -> None:
    case = load_case("paper-cantilever").with_uniform_damage(0.37)  # >= 0.9 xi_sat
    plant = build_plant(case, 8)
    res = evolution.evolve(plant, 15.0)
    assert res.failed and res.failure_mode == "saturation"
    assert res.cycles_to_failure == 0.0 and res.cycles_to_mode == {"saturation": 0.0}
    out = res.as_dict()
    assert out["failure_mode"] == "saturation" and out["cycles_to_mode"] == {"saturation": 0.0}
    assert out["saturated_extent"] == 1.0
    weak = build_plant(_weak_case(), 8)
    res = evolution.evolve(weak, 17.5)
    assert res.failure_mode == "ply_strength" and res.strength_index_max >= 1.0
    # beyond the undamaged boundary: flutter at once
    res = evolution.evolve(plant, 30.0)
    assert res.as_dict()["failure_mode"] == "flutter"
    assert res.as_dict()["cycles_to_mode"] == {"flutter": 0.0}


def test_simulator_names_the_material_mode() -> None:
    case = load_case("paper-cantilever").with_uniform_damage(0.37)
    sim = Simulator(case, SimulatorSettings(n_modes=8))
    assert sim.outputs["failure_mode"] == 0 and sim.failure_mode is None
    sim.set_inputs(q_pa=case.q_of_lambda(15.0))
    assert not sim.advance(0.06)
    assert sim.failure_mode == "saturation" and sim.failure.endswith("(saturation)")
    assert "failure.saturation_extent = 0.05" in sim.failure
    assert sim.outputs["failed"] and sim.outputs["failure_mode"] == 2
    weak = Simulator(_weak_case(), SimulatorSettings(n_modes=8))
    weak.set_inputs(q_pa=case.q_of_lambda(17.5))
    assert not weak.advance(0.06)
    assert weak.failure_mode == "ply_strength" and "Hashin failure index" in weak.failure
    assert weak.outputs["failure_mode"] == 3


@pytest.mark.slow
def test_evolve_at_17_5_fails_by_a_material_mode() -> None:
    """The paper's Fig. 5: at λ̄ = 17.5, below every flutter boundary a damage trajectory
    reaches, the plate fails -- here by the characteristic damage state."""
    case = load_case("paper-cantilever")
    plant = build_plant(case, case.mesh.n_modes_dynamics)
    res = evolution.evolve(plant, 17.5)
    assert res.failed and res.failure_mode in failure.MATERIAL_MODES
    assert res.cycles_to_failure == res.cycles_to_mode[res.failure_mode] < 1e8
    assert min(v for _, v in res.lambda_fl_history) > 17.5  # not flutter


@pytest.mark.slow
def test_simulator_saturation_life_agrees_with_evolve() -> None:
    """The Simulator checks the CDS with the same kernel at its damage updates: at λ̄ = 19
    (no flutter on this trajectory) its cycles to the characteristic damage state with
    time_scale 3000 are within 5 % of cycle-jump ``evolve`` (measured -1.0 %; -2.2 % and
    +3.7 % at time_scale 300 and 1000, the resolution being time_scale x ~1 cycle per
    update)."""
    case = load_case("paper-cantilever")
    ref = evolution.evolve(build_plant(case, case.mesh.n_modes_dynamics), 19.0)
    assert ref.failure_mode == "saturation"
    sim = Simulator(case, SimulatorSettings(time_scale=3000.0))
    sim.set_inputs(q_pa=case.q_of_lambda(19.0))
    assert sim.advance(60.0) is False
    assert sim.failure_mode == "saturation"
    assert sim.outputs["cycles"] == pytest.approx(ref.cycles_to_failure, rel=0.05)


def test_cli_evolve_json_carries_the_mode(capsys: pytest.CaptureFixture[str]) -> None:
    import json

    from aerodamage.frontends.cli import main

    assert main(["evolve", "paper-cantilever", "--lambda", "10", "--all-modes", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["failure_mode"] is None and out["cycles_to_mode"] == {}
    assert out["cycles_to_failure"] is None and out["failed"] is False
    assert main(["evolve", "paper-cantilever", "--lambda", "10", "--method", "direct",
                 "--all-modes", "--json"]) == 2
    assert "all_modes: False for method='direct'" in capsys.readouterr().err
