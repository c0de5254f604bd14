"""AerodamageGustGenerator.fmu: harmonic and Dryden gusts, determinism, state, long steps
(vectorised propagation, a floor for sample_time, transactional steps), and the gust
generator coupled to the plate FMU."""

from __future__ import annotations

import math
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np
import pytest

from aerodamage.case.loader import preset_path

ROOT = Path(__file__).resolve().parent.parent
#: a small, quick version of the paper's cantilever, without the built-in paper gust
SMALL_PLATE = {"mesh.nx": 4, "mesh.ny": 4, "mesh.n_modes": 8, "mesh.n_modes_dynamics": 8,
               "flutter_update_interval": 0.02, "gust.amplitude": 0.0}


@pytest.fixture(scope="module")
def gust_module(gust_slave_module: ModuleType) -> ModuleType:
    """fmu_src/AerodamageGustGenerator.py imported under a private name (its math)."""
    return gust_slave_module


def test_dryden_filter_has_the_dryden_spectrum(gust_module: ModuleType) -> None:
    sigma, L, U = 2.0, 300.0, 250.0
    A, B, C = gust_module.dryden_filter(sigma, L, U)
    T = L / U
    for omega in (0.01, 0.3, 1.0, 4.0, 30.0):
        s = 1j * omega
        H = (C @ np.linalg.solve(s * np.eye(2) - A, B))[0, 0]
        phi = sigma**2 * T / math.pi * (1 + 3 * (T * omega) ** 2) / (1 + (T * omega) ** 2) ** 2
        assert abs(H) ** 2 == pytest.approx(math.pi * phi, rel=1e-12)
    # the stationary variance of the output is sigma^2 (integral of the one-sided spectrum)
    P = gust_module.stationary_covariance(A, B)
    assert (C @ P @ C.T).item() == pytest.approx(sigma**2, rel=1e-10)


@pytest.mark.parametrize("h", [1e-4, 0.01, 0.37, 5.0])
def test_discretisation_is_exact_for_any_step(gust_module: ModuleType, h: float) -> None:
    from scipy.integrate import quad_vec
    from scipy.linalg import expm

    A, B, _ = gust_module.dryden_filter(1.0, 533.4, 885.0)
    Phi, G = gust_module.discretize(A, B, h)
    np.testing.assert_allclose(Phi, expm(A * h), rtol=1e-13, atol=1e-15)
    # noise covariance: Q = int_0^h e^{A s} B B^T e^{A^T s} ds
    Q, _ = quad_vec(lambda s: expm(A * s) @ B @ B.T @ expm(A * s).T, 0.0, h, epsabs=1e-13,
                    epsrel=1e-11)
    np.testing.assert_allclose(G @ G.T, Q, rtol=1e-8, atol=1e-12 * np.abs(Q).max())
    # the sampled process keeps the stationary covariance: P = Phi P Phi^T + G G^T
    P = gust_module.stationary_covariance(A, B)
    np.testing.assert_allclose(Phi @ P @ Phi.T + G @ G.T, P, rtol=1e-12, atol=1e-14)


def test_split_step_rounds() -> None:
    sys.path.append(str(ROOT / "fmu_src"))
    from fmi_support import split_step

    assert split_step(0.010000000000000009, 0.01) == (1, 0.010000000000000009)
    assert split_step(0.0299999999, 0.01)[0] == 3
    assert split_step(0.004, 0.01)[0] == 1


def test_harmonic_outputs(gust_fmu: Path) -> None:
    from fmpy import simulate_fmu

    res = simulate_fmu(str(gust_fmu), stop_time=0.2, output_interval=0.01, start_values={
        "sigma_w": 0.0, "velocity_amplitude": 2.0, "velocity_frequency": 5.0,
        "velocity_phase": 0.3, "pressure_amplitude": 40.0, "pressure_frequency": 60.0})
    t = res["time"]
    np.testing.assert_allclose(res["gust_velocity"], 2.0 * np.sin(2 * np.pi * 5.0 * t + 0.3),
                               rtol=0, atol=1e-12)
    np.testing.assert_allclose(res["gust_pressure"], 40.0 * np.sin(2 * np.pi * 60.0 * t),
                               rtol=0, atol=1e-9)


def _dryden_run(gust_fmu: Path, seed: int, stop: float = 2.0, dt: float = 0.01,
                **extra: Any) -> np.ndarray:
    from fmpy import simulate_fmu

    res = simulate_fmu(str(gust_fmu), stop_time=stop, output_interval=dt,
                       start_values={"seed": seed, "sigma_w": 1.5, **extra})
    return np.asarray(res["gust_velocity"])


def test_dryden_is_deterministic_for_a_seed(gust_fmu: Path) -> None:
    a = _dryden_run(gust_fmu, 7)
    b = _dryden_run(gust_fmu, 7)
    c = _dryden_run(gust_fmu, 8)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)


def test_dryden_statistics(gust_fmu: Path) -> None:
    """Sample variance and lag correlation of a long record (T = L/U = 0.1 s)."""
    w = _dryden_run(gust_fmu, 3, stop=200.0, dt=0.01, L_w=20.0, U=200.0, sample_time=0.01)
    T, sigma = 0.1, 1.5
    assert np.mean(w) == pytest.approx(0.0, abs=0.1)
    assert np.var(w) == pytest.approx(sigma**2, rel=0.15)
    lag = 10  # tau = T: R(tau)/R(0) = e^{-tau/T} (1 - tau/(2T)) = 0.5/e
    r = np.mean(w[:-lag] * w[lag:]) / np.var(w)
    assert r == pytest.approx(0.5 / math.e, abs=0.06)
    assert T > 0


def test_gust_state_round_trip(gust_fmu: Path, fmu_instance: Any) -> None:
    g = fmu_instance(gust_fmu)
    assert g.initialize(seed=11, sigma_w=1.0, velocity_amplitude=0.2) == 0
    for _ in range(5):
        assert g.step(0.01) == 0
    state = g.fmu.getFMUstate()
    blob = g.fmu.serializeFMUstate(state)
    t0 = g.time
    ref = []
    for _ in range(5):
        assert g.step(0.01) == 0
        ref.append(g.get("gust_velocity"))
    restored = g.fmu.deSerializeFMUstate(blob)
    g.fmu.setFMUstate(restored)
    g.time = t0
    again = []
    for _ in range(5):
        assert g.step(0.01) == 0
        again.append(g.get("gust_velocity"))
    assert again == ref
    g.fmu.freeFMUstate(restored)
    g.fmu.freeFMUstate(state)


def test_bad_gust_parameter(gust_fmu: Path, fmu_instance: Any) -> None:
    g = fmu_instance(gust_fmu)
    g.initialize(L_w=0.0)
    assert g.errors() and "L_w" in g.errors()[0]
    assert g.step(0.01) == 2


def test_gust_generator_drives_the_plate(gust_fmu: Path, plate_fmu: Path,
                                         fmu_instance: Any) -> None:
    """A step-by-step master couples gust -> plate; the plate sees exactly the gusts."""
    from aerodamage.analysis.simulator import Simulator, SimulatorSettings
    from aerodamage.case.loader import case_from_dict

    g = fmu_instance(gust_fmu, "gust")
    p = fmu_instance(plate_fmu, "plate")
    assert g.initialize(seed=5, sigma_w=2.0, pressure_amplitude=30.0,
                        pressure_frequency=40.0) == 0
    assert p.initialize(**SMALL_PLATE) == 0
    dt, n = 0.005, 20
    gusts, outs = [], []
    for _ in range(n):
        wg, pg = g.get("gust_velocity"), g.get("gust_pressure")
        gusts.append((wg, pg))
        p.set(gust_velocity=wg, gust_pressure=pg)
        assert p.step(dt) == 0 and g.step(dt) == 0, (p.messages, g.messages)
        outs.append(p.get("tip_displacement"))
    assert np.ptp([w for w, _ in gusts]) > 0 and np.ptp(outs) > 0
    import tomllib

    data = tomllib.loads(preset_path("paper-cantilever").read_text())
    data["mesh"] = {"nx": 4, "ny": 4, "n_modes": 8, "n_modes_dynamics": 8}
    data.setdefault("gust", {})["amplitude"] = 0.0  # as SMALL_PLATE: no built-in gust
    sim = Simulator(case_from_dict(data), SimulatorSettings(time_scale=1.0,
                                                            flutter_update_interval=0.02))
    q = p.get("q_inf")
    ref = []
    for wg, pg in gusts:
        sim.set_inputs(q_pa=q, gust_velocity=wg, gust_pressure=pg)
        assert sim.advance(dt)
        ref.append(sim.outputs["tip_displacement"])
    np.testing.assert_array_equal(outs, ref)


# ------------------------------------------------------------------------------ long steps
@pytest.mark.parametrize("n", [1, 2, 3, 7, 1024, 1500])
def test_vectorised_propagation_is_the_recursion(gust_module: ModuleType, n: int) -> None:
    """x_L = Phi^L x_0 + sum_j Phi^(L-1-j) G xi_j (chunks of CHUNK sub-steps) is the
    sub-step recursion x_{k+1} = Phi x_k + G xi_k, to rounding."""
    A, B, _ = gust_module.dryden_filter(1.5, 533.4, 498.0)
    Phi, G = gust_module.discretize(A, B, 0.001)
    P = gust_module.filter_powers(Phi, min(n, gust_module.CHUNK))
    for k in (0, 1, min(n, gust_module.CHUNK)):
        np.testing.assert_allclose(P[k], np.linalg.matrix_power(Phi, k), rtol=1e-12,
                                   atol=1e-15)
    rng = np.random.default_rng(4)
    noise = rng.standard_normal((n, 2))
    x0 = np.array([0.3, -0.2])
    x = x0.copy()
    for xi in noise:
        x = Phi @ x + G @ xi
    y = x0.copy()
    for start in range(0, n, gust_module.CHUNK):
        y = gust_module.propagate(y, P, G, noise[start:start + gust_module.CHUNK])
    np.testing.assert_allclose(y, x, rtol=1e-10, atol=1e-12 * np.abs(x).max())


def test_one_long_step_equals_many_short_ones(gust_fmu: Path, fmu_instance: Any) -> None:
    """The same sub-steps and noise draws whatever the communication step: one 2 s step
    (2000 sub-steps, two chunks) ends where 2000 steps of 1 ms do."""
    outputs = []
    for name, dt, n in (("short", 0.001, 2000), ("long", 2.0, 1)):
        g = fmu_instance(gust_fmu, name)
        assert g.initialize(seed=9, sigma_w=2.0, velocity_amplitude=0.5) == 0
        for _ in range(n):
            assert g.step(dt) == 0
        outputs.append(g.get("gust_velocity"))
    assert outputs[1] == pytest.approx(outputs[0], rel=1e-9)


def test_sample_time_has_a_floor(gust_fmu: Path, fmu_instance: Any) -> None:
    """A sample time below 1e-5 s would make a step's cost unbounded: refused by name."""
    g = fmu_instance(gust_fmu)
    g.initialize(sample_time=1e-9)
    assert g.errors() and "sample_time: a number >= 1e-05 s, got 1e-09" in g.errors()[0]
    assert g.step(0.01) == 2


def test_a_gust_step_that_raises_changes_nothing(gust_module: ModuleType,
                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    """The filter state, the noise generator and the outputs change only once a step has
    been computed (in process, a failure injected in the propagation)."""
    g = gust_module.AerodamageGustGenerator(instance_name="gust", resources=str(ROOT))
    g.setup_experiment(0.0)
    g.enter_initialization_mode()
    g.exit_initialization_mode()
    assert g.do_step(0.0, 0.01)
    before = g._get_fmu_state()
    calls = []

    def fail(*args: Any) -> Any:
        if calls:
            raise MemoryError("injected")
        calls.append(1)
        return real(*args)

    real = gust_module.propagate
    monkeypatch.setattr(gust_module, "propagate", fail)
    assert not g.do_step(0.01, 3.0)  # three chunks: the second one fails
    monkeypatch.undo()
    after = g._get_fmu_state()
    assert after["values"] == before["values"]
    np.testing.assert_array_equal(after["model"]["x"], before["model"]["x"])
    assert after["model"]["rng"] == before["model"]["rng"]
    assert g.do_step(0.01, 0.01)
