"""The Simulator's steps whatever the host does (issue 9): transactional steps, bounded time and
memory for long steps and every legal setting, results independent of the communication step,
a q∞ far beyond flutter, the streaming rainflow count, and fatigue lives that agree with
``aerodamage evolve`` when ``time_scale`` ≫ 1.

Tolerances (and why):

* step independence at t = 1 s (``STEP_RTOL`` = 1 %, the issue's requirement): the response is
  exact for any step, the damage updates happen at the same times k·interval; what differs is
  the grid of internal steps on which the stresses are sampled for counting (measured: ξ_max
  within 1e-5, cycles equal, tip within 1e-9 relative).
* one 10 s / 100 s step against 2 ms steps (``LONG_RTOL`` = 1e-4 for ξ_max, cycles equal, tip
  within 1e-8 of its amplitude): the same, over 10^5..10^6 internal steps (measured 8e-6, 0,
  2e-10).
* lives (``LIFE_RTOL`` = 5 %, the issue's requirement): cycles to failure of the Simulator
  with time_scale 100 at λ̄ = 19.6 and 50 at λ̄ = 19.9 against cycle-jump ``evolve`` (itself
  within 2 % of the direct method); the Simulator resolves failure to one
  flutter_update_interval, i.e. time_scale x 0.96 cycles (measured 0.1 % and 2.6 %).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
import textwrap
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from aerodamage.analysis import simulator as simulator_module
from aerodamage.analysis.evolution import evolve
from aerodamage.analysis.simulator import Simulator, SimulatorSettings, SimulatorState
from aerodamage.case import schema
from aerodamage.case.loader import load_case
from aerodamage.checks import InvalidValueError
from aerodamage.kernels import modal_count
from aerodamage.model.plant import build_plant

ROOT = Path(__file__).resolve().parent.parent
STEP_RTOL = 0.01
LONG_RTOL = 1e-4
LIFE_RTOL = 0.05
#: address-space cap [bytes] and wall-time limit [s] of the long-step child processes
CHILD_MEMORY = 1536 * 2**20
CHILD_TIMEOUT = 600
#: peak resident memory a long step may reach (the process included) [MB]
RSS_LIMIT_MB = 300.0


def _case():
    return load_case("paper-cantilever")


def _sim(case: Any = None, **settings: Any) -> Simulator:
    case = _case() if case is None else case
    sim = Simulator(case, SimulatorSettings(**settings))
    sim.set_inputs(q_pa=case.q_of_lambda(18.0))
    return sim


def _run(sim: Simulator, dt: float, t_end: float) -> dict[str, Any]:
    for _ in range(round(t_end / dt)):
        assert sim.advance(dt), sim.failure
    return sim.outputs


# ------------------------------------------------------------------ transactional steps
def _assert_same_state(a: SimulatorState, b: SimulatorState) -> None:
    """Every field bit-identical: arrays by np.array_equal, scalars exactly, the immutable
    plant and flutter estimate the same objects."""
    for f in fields(SimulatorState):
        va, vb = getattr(a, f.name), getattr(b, f.name)
        if f.name in ("plant", "flutter"):
            assert va is vb, f.name
        elif f.name == "buffer":  # the sample store: the samples the state owns
            assert np.array_equal(a.samples, b.samples), f.name
        elif isinstance(va, np.ndarray):
            assert va.dtype == vb.dtype and np.array_equal(va, vb), f.name
        elif isinstance(va, tuple):
            assert len(va) == len(vb), f.name
            assert all(np.array_equal(x, y) for x, y in zip(va, vb, strict=True)), f.name
        else:
            assert type(va) is type(vb) and va == vb, f.name


_INJECT = [
    # (module attribute, call that fails): inside the second damage update's rainflow count
    # (the compiled piece's call where the library is loaded, numpy's count otherwise),
    # the third flutter re-evaluation, the growth of the second update (its DamageUpdate
    # pass, compiled or numpy), a new step operator after a refresh
    ("modal_count.NativeCounter.piece" if modal_count.native_available()
     else "modal_count.count_block", 2),
    ("flutter_estimate", 3),
    ("DamageUpdate.__call__", 2),
    ("dynamics.held_harmonic_operator", 2),
]


@pytest.mark.parametrize("target, k", _INJECT)
def test_a_failure_mid_step_leaves_the_state_bit_identical(
        monkeypatch: pytest.MonkeyPatch, target: str, k: int) -> None:
    """A failure injected mid-step (a 0.23 s step spanning 4 damage updates, each of which
    refreshes the operators at time_scale 3e5) leaves get_state() bit-identical to before;
    the retried step then gives exactly what an uninterrupted run gives."""
    settings = {"time_scale": 3e5, "initial_state": "rest"}
    sim, ref = _sim(**settings), _sim(**settings)
    for s in (sim, ref):
        _run(s, 0.01, 0.07)
    before = sim.get_state()["state"]
    owner: Any = simulator_module
    *path, name = target.split(".")
    for part in path:
        owner = getattr(owner, part)
    original = getattr(owner, name)
    calls = [0]

    def fails_once(*args: Any, **kwargs: Any) -> Any:
        calls[0] += 1
        if calls[0] == k:
            raise MemoryError(f"injected into {target}")
        return original(*args, **kwargs)

    monkeypatch.setattr(owner, name, fails_once)
    with pytest.raises(MemoryError, match="injected"):
        sim.advance(0.23)
    assert calls[0] == k
    _assert_same_state(sim.get_state()["state"], before)
    monkeypatch.setattr(owner, name, original)
    assert sim.advance(0.23) and ref.advance(0.23)
    assert sim.outputs == ref.outputs
    a, b = sim.get_state()["state"], ref.get_state()["state"]  # (plants: equal, not the same)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.xi, b.xi)
    assert np.array_equal(a.rising, b.rising) and a.cycles == b.cycles
    assert a.damage_version == b.damage_version >= 4


def test_the_sample_store_is_append_only_and_shared_safely() -> None:
    """A state taken before some steps (a shallow copy, as advance's transaction takes)
    keeps its samples while later steps append to the shared store; stepping on from that
    older state again (what a failed step leaves) moves its rows to a store of its own
    instead of writing over the later state's, and continues exactly as a run that never
    took the later steps; neither changes through an update's count and more appends;
    get_state copies the state's own rows only."""
    sim, ref = _sim(), _sim()
    for s in (sim, ref):
        _run(s, 0.002, 0.01)
    old = simulator_module._shallow_copy(sim._s)
    held = old.samples.copy()
    _run(sim, 0.002, 0.01)
    later = sim._s
    assert later.buffer is old.buffer and later.n_buffered > old.n_buffered  # in place
    assert np.array_equal(old.samples, held)
    later_samples = later.samples.copy()
    sim._s = old
    assert sim.advance(0.002) and ref.advance(0.002)
    assert sim._s.buffer is not later.buffer
    assert np.array_equal(later.samples, later_samples)
    assert np.array_equal(sim._s.samples, ref._s.samples)
    assert np.array_equal(sim._s.x, ref._s.x)
    _run(sim, 0.002, 0.06)  # past the update at 0.05 s: a count, more appends
    assert np.array_equal(old.samples, held)
    assert np.array_equal(later.samples, later_samples)
    st = sim.get_state()["state"]
    assert st.buffer_start == 0 and st.buffer.rows.shape[0] == st.n_buffered
    assert np.array_equal(st.samples, sim._s.samples)


def test_bad_arguments_leave_the_state_unchanged() -> None:
    sim = _sim()
    _run(sim, 0.01, 0.03)
    before = sim.get_state()["state"]
    for dt in (0.0, -1.0, math.nan, math.inf, "0.01"):
        with pytest.raises(InvalidValueError, match=r"^dt: a number > 0 s, got "):
            sim.advance(dt)  # type: ignore[arg-type]
    with pytest.raises(InvalidValueError, match=r"^dt: a step of at most 2e\+06 internal "):
        sim.advance(1e4)
    with pytest.raises(InvalidValueError, match=r"^q_inf: a number >= 0 Pa, got -1$"):
        sim.set_inputs(q_pa=-1.0, gust_pressure=5.0)
    _assert_same_state(sim.get_state()["state"], before)


# ---------------------------------------------------------------- settings and ranges
def test_max_substep_has_a_floor() -> None:
    """max_substep >= 1 µs (None, the FMU's 0: automatic), the same in SimulatorSettings and
    the schema (the FMU's parameters): the cost of a step is at most dt / 1 µs stress
    samples (1e-9, inside the old range, allocated ~23 GiB on the first step)."""
    with pytest.raises(InvalidValueError, match=r"^max_substep: a number >= 1e-06 s, got 1e-09"):
        SimulatorSettings(max_substep=1e-9)
    assert SimulatorSettings(max_substep=1e-6).max_substep == 1e-6
    values = {k.path: k.default for k in schema.SIMULATOR_SETTINGS}
    with pytest.raises(InvalidValueError,
                       match=r"^max_substep: 0 \(automatic\) or a number >= 1e-06 s, got 1e-09"):
        schema.fmu_settings({**values, "max_substep": 1e-9})
    assert schema.fmu_settings({**values, "max_substep": 0.0})["max_substep"] is None
    assert schema.key("max_substep").fmi_min == 0.0
    assert "or >= 1e-06 s" in schema.key("max_substep").fmu_description


def test_update_interval_and_initial_state_settings() -> None:
    """flutter_update_interval >= 1 ms (each update is a rainflow count), declared as the
    FMU parameter's min; initial_state 'periodic' (default) or 'rest'."""
    with pytest.raises(InvalidValueError,
                       match=r"^flutter_update_interval: a number >= 0.001 s, got 0.0001$"):
        SimulatorSettings(flutter_update_interval=1e-4)
    with pytest.raises(InvalidValueError, match=r"^initial_state: one of 'periodic', 'rest', "):
        SimulatorSettings(initial_state="steady")
    rows = {k.name: k for k in schema.SIMULATOR_SETTINGS}
    assert rows["flutter_update_interval"].fmi_min == schema.FLUTTER_UPDATE_INTERVAL_MIN
    assert rows["initial_state"].choices == schema.INITIAL_STATES
    assert SimulatorSettings().initial_state == rows["initial_state"].default == "periodic"
    values = {k.path: k.default for k in schema.SIMULATOR_SETTINGS}
    with pytest.raises(InvalidValueError, match=r"^flutter_update_interval: "):
        schema.fmu_settings({**values, "flutter_update_interval": 1e-4})
    assert schema.fmu_settings({**values, "initial_state": "rest"})["initial_state"] == "rest"


def test_a_sampled_gust_history_is_rejected() -> None:
    case = _case()
    case = replace(case, gust=replace(case.gust, history=tuple(np.sin(np.arange(16.0)))))
    with pytest.raises(InvalidValueError, match=r"^gust\.history: none \(the Simulator's "):
        Simulator(case)


# ----------------------------------------------------------- independent of the step
@pytest.mark.parametrize("time_scale, steps", [
    (1.0, (0.0005, 0.001, 0.002, 0.004, 0.008, 0.01, 0.02, 0.04, 0.05)),
    (3e3, (0.0005, 0.002, 0.008, 0.05))])
def test_results_do_not_depend_on_the_communication_step(time_scale: float,
                                                         steps: tuple[float, ...]) -> None:
    """ξ_max, cycles and the tip displacement at t = 1 s agree within 1 % for steps from
    0.5 ms to 50 ms, also steps that do not divide the update interval (4, 8, 40 ms), at
    time_scale 1 and 3e3 (the damage, and with it the operators, then change at every
    update)."""
    results = {dt: _run(_sim(time_scale=time_scale), dt, 1.0) for dt in steps}
    ref = results[0.002]
    assert ref["xi_max"] > (1e-3 if time_scale > 1 else 3e-6) and ref["cycles"] > 18
    amp = 0.036  # the tip's amplitude [m]
    for dt, out in results.items():
        assert out["time"] == pytest.approx(1.0, abs=1e-12)
        assert out["xi_max"] == pytest.approx(ref["xi_max"], rel=STEP_RTOL), dt
        assert out["cycles"] == pytest.approx(ref["cycles"], rel=STEP_RTOL), dt
        assert abs(out["tip_displacement"] - ref["tip_displacement"]) < STEP_RTOL * amp, dt
        assert abs(out["lambda_fl"] / ref["lambda_fl"] - 1.0) < 1e-4, dt


def test_inputs_are_held_and_the_gust_is_built_in() -> None:
    """With the built-in gust off, a held gust pressure gives the exact step response: the
    same at t = 0.2 s for one step and for 100 steps; the built-in gust is part of the
    response (the amplitude sets it)."""
    case = _case()
    off = replace(case, gust=replace(case.gust, amplitude=0.0))
    a, b = _sim(off, initial_state="rest"), _sim(off, initial_state="rest")
    for s in (a, b):
        s.set_inputs(gust_pressure=50.0)
    assert a.advance(0.2)
    out_b = _run(b, 0.002, 0.2)
    assert a.outputs["tip_displacement"] == pytest.approx(out_b["tip_displacement"], rel=1e-9)
    assert a.outputs["tip_displacement"] > 0.0  # upward pressure, upward deflection
    quiet = _sim(off)
    assert _run(quiet, 0.01, 0.1)["tip_displacement"] == 0.0  # periodic state of no gust: rest


def test_periodic_initial_state_follows_q_until_the_first_step() -> None:
    case = _case()
    sim = Simulator(case)
    assert sim.outputs["tip_displacement"] == 0.0  # q = 0: a downwash gust has no load
    sim.set_inputs(q_pa=case.q_of_lambda(18.0))
    tip18 = sim.outputs["tip_displacement"]
    sim.set_inputs(q_pa=case.q_of_lambda(12.0))
    assert sim.outputs["tip_displacement"] not in (0.0, tip18)
    assert sim.advance(0.002)
    x = sim.get_state()["state"].x.copy()
    sim.set_inputs(q_pa=case.q_of_lambda(18.0))  # after the first step: an input only
    assert np.array_equal(sim.get_state()["state"].x, x)
    rest = Simulator(case, SimulatorSettings(initial_state="rest"))
    rest.set_inputs(q_pa=case.q_of_lambda(18.0))
    assert rest.outputs["tip_displacement"] == 0.0


# ------------------------------------------------------------------- beyond flutter
@pytest.mark.parametrize("factor", [1.0001, 10.0, 1e30])
def test_q_beyond_flutter_fails_with_a_message_naming_q_inf(factor: float) -> None:
    """q∞ at or beyond q_flutter: the step returns False (no overflow, nothing raised), the
    state stays finite at the failure point and failure names q_inf, its value and
    q_flutter; further steps return False too."""
    sim = _sim()
    _run(sim, 0.01, 0.05)
    q_fl = sim.outputs["q_flutter"]
    q = 1e30 if factor == 1e30 else factor * q_fl
    sim.set_inputs(q_pa=q)
    assert sim.advance(0.37) is False
    assert sim.time == pytest.approx(0.05, abs=1e-12)
    out = sim.outputs
    assert out["failed"] is True
    assert all(math.isfinite(v) for k, v in out.items() if k != "failed")
    msg = sim.failure
    assert msg is not None and msg.startswith(f"q_inf: {q:.6g} Pa is at or beyond the flutter "
                                              f"dynamic pressure q_flutter = {q_fl:.6g} Pa")
    assert sim.advance(0.01) is False and sim.failure == msg


def test_q_beyond_flutter_before_the_first_step() -> None:
    """A huge q∞ set before the first step (periodic initial state: none exists beyond
    flutter, so the plate is at rest) raises nothing and the first step fails."""
    for q in (1e30, 1.7e308):
        sim = Simulator(_case())
        sim.set_inputs(q_pa=q)
        assert sim.outputs["tip_displacement"] == 0.0
        assert sim.advance(0.01) is False and sim.time == 0.0
        assert sim.failure is not None and sim.failure.startswith(f"q_inf: {q:.6g} Pa")


@pytest.mark.parametrize("name, value", [("gust_pressure", 1e30), ("gust_velocity", 1e300),
                                         ("gust_pressure", -1e12)])
def test_absurd_gust_inputs_are_refused_naming_the_input(name: str, value: float) -> None:
    """A held gust input that would drive the ply stresses beyond SIGMA_LIMIT (1e12 Pa,
    10^4 times any lamina's strength) raises InvalidValueError naming it; the state is
    unchanged, and the step can be retried with a sane value."""
    sim = _sim()
    _run(sim, 0.01, 0.02)
    before = sim.get_state()["state"]
    sim.set_inputs(**{name: value})
    with pytest.raises(InvalidValueError, match=rf"^{name}: a value for which the ply "
                                                r"stresses stay below 1e\+12 Pa"):
        sim.advance(0.05)
    sim.set_inputs(**{name: 0.0})
    _assert_same_state(sim.get_state()["state"], before)
    assert sim.advance(0.05)


def test_damage_that_lowers_the_flutter_boundary_fails_inside_a_long_step() -> None:
    """At λ̄ = 19.6 and time_scale 100 the damage brings λ̄_FL down to λ̄ within a 5 s
    step: the step returns False at that damage update (time < 5 s), naming q_inf."""
    case = _case()
    sim = Simulator(case, SimulatorSettings(time_scale=100.0))
    sim.set_inputs(q_pa=case.q_of_lambda(19.6))
    assert sim.advance(5.0) is False
    assert 1.0 < sim.time < 2.0
    assert sim.time / 0.05 == pytest.approx(round(sim.time / 0.05), abs=1e-9)  # an update time
    msg = sim.failure
    assert msg is not None and "lowered the flutter dynamic pressure" in msg
    assert f"q_inf = {case.q_of_lambda(19.6):.6g} Pa" in msg
    assert sim.outputs["lambda_fl"] <= 19.6


# ----------------------------------------------------------------- streaming rainflow
def test_cycles_are_counted_once_whatever_the_update_interval() -> None:
    """A steady gust response counts one cycle per gust period at the most damaging point
    (19 in 1 s at 120 rad/s from the periodic state), for update intervals shorter and
    longer than the gust period (52 ms): the count in blocks of 0.05 s counted ~1.5."""
    for interval in (0.01, 0.05, 0.125, 1.0):
        out = _run(_sim(flutter_update_interval=interval), 0.01, 1.0)
        assert out["cycles"] == pytest.approx(19.0, abs=0.5), interval


# -------------------------------------------------------- long steps, bounded memory
_CHILD = textwrap.dedent('''\
    import json, resource, sys, time
    cap = int(sys.argv[1])
    resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
    from aerodamage.analysis.simulator import Simulator, SimulatorSettings
    from aerodamage.case.loader import load_case

    def peak_mb():
        # VmHWM: the peak RSS of this program (getrusage's ru_maxrss keeps, across exec, the
        # RSS of the parent that forked it: a large pytest process)
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0

    case = load_case("paper-cantilever")
    mode, t_end = sys.argv[2], float(sys.argv[3])
    settings = SimulatorSettings(**json.loads(sys.argv[4]))
    sim = Simulator(case, settings)
    sim.set_inputs(q_pa=case.q_of_lambda(18.0))
    t0 = time.perf_counter()
    if mode == "one":
        ok = sim.advance(t_end)
    else:  # int(mode) distinct steps of about t_end
        ok = all(sim.advance(t_end * (1.0 + 0.01 * k)) for k in range(int(mode)))
    out = {"ok": ok, "seconds": time.perf_counter() - t0, "peak_mb": peak_mb(),
           "outputs": sim.outputs}
    if len(sys.argv) > 5:  # the reference: steps of sys.argv[5] to the same time
        dt = float(sys.argv[5])
        ref = Simulator(case, settings)
        ref.set_inputs(q_pa=case.q_of_lambda(18.0))
        ok = all(ref.advance(dt) for _ in range(round(sim.time / dt)))
        out["reference"] = dict(ref.outputs, ok=ok)
    print(json.dumps(out))
    ''')


def _child(mode: str, t_end: float, settings: dict[str, Any] | None = None,
           ref_dt: float | None = None) -> dict[str, Any]:
    args = [sys.executable, "-c", _CHILD, str(CHILD_MEMORY), mode, str(t_end),
            json.dumps(settings or {})] + ([] if ref_dt is None else [str(ref_dt)])
    res = subprocess.run(args, capture_output=True, text=True, timeout=CHILD_TIMEOUT,
                         cwd=ROOT, check=False,
                         env={"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1",
                              "PATH": "/usr/bin:/bin"})
    assert res.returncode == 0, res.stderr[-3000:]
    return dict(json.loads(res.stdout.strip().splitlines()[-1]))


def _assert_agree(one: dict[str, Any], ref: dict[str, Any]) -> None:
    assert ref["ok"] and one["time"] == pytest.approx(ref["time"], abs=1e-9)
    assert one["xi_max"] == pytest.approx(ref["xi_max"], rel=LONG_RTOL)
    assert one["cycles"] == ref["cycles"]
    assert abs(one["tip_displacement"] - ref["tip_displacement"]) < 1e-8 * 0.036


def test_long_steps_are_bounded_in_memory_and_agree() -> None:
    """One 10 s step of the paper's cantilever at λ̄ = 18 (start values) completes in
    < 300 MB peak RSS (the 5000 sub-step operators of the old code took 6.5 GB) and agrees
    with 2 ms steps (ξ_max to LONG_RTOL, the same cycles, the tip to 1e-8 of its
    amplitude)."""
    res = _child("one", 10.0, ref_dt=0.002)
    assert res["ok"] and res["peak_mb"] < RSS_LIMIT_MB, res
    _assert_agree(res["outputs"], res["reference"])
    assert res["outputs"]["cycles"] > 150


@pytest.mark.slow
def test_one_100_s_step_in_bounded_memory_agrees_with_2_ms_steps() -> None:
    """As the 10 s step, for 100 s (711 000 internal steps; about 25 s in all)."""
    res = _child("one", 100.0, ref_dt=0.002)
    assert res["ok"] and res["peak_mb"] < RSS_LIMIT_MB, res
    _assert_agree(res["outputs"], res["reference"])


def test_distinct_long_steps_stay_in_bounded_memory() -> None:
    """25 distinct ~1 s steps (the old cache kept ~94 MB per step size: 2.4 GB for these)
    stay under 300 MB peak RSS: the operator cache is bounded in bytes."""
    res = _child("25", 1.0)
    assert res["ok"] and res["peak_mb"] < RSS_LIMIT_MB, res


def test_the_smallest_substep_stays_in_bounded_memory_and_time() -> None:
    """max_substep at its floor, 1 µs: 5 steps of ~20 ms (20 000 internal steps each) take
    seconds and stay under 300 MB peak RSS (1e-9, inside the old range, allocated ~23 GiB)."""
    res = _child("5", 0.02, {"max_substep": 1e-6})
    assert res["ok"] and res["peak_mb"] < RSS_LIMIT_MB and res["seconds"] < 60.0, res


# ------------------------------------------------------------- lives agree with evolve
@pytest.mark.parametrize("lam, time_scale", [(19.6, 100.0), (19.9, 50.0)])
def test_scaled_lives_agree_with_evolve(lam: float,
                                                             time_scale: float) -> None:
    """With time_scale ≫ 1 (the FMU's way to stand for a service life) the Simulator's cycles
    to failure -- from the periodic state of the built-in gust, the damage tracked
    adiabatically -- are within 5 % of ``evolve`` (cycle-jump) for the same case and λ̄.
    (Before: 12 % and 21 % low.)"""
    case = _case()
    ref = evolve(build_plant(case, case.mesh.n_modes_dynamics), lam)
    assert ref.failed and ref.cycles_to_failure is not None
    sim = Simulator(case, SimulatorSettings(time_scale=time_scale))
    sim.set_inputs(q_pa=case.q_of_lambda(lam))
    assert sim.advance(10.0) is False  # fails inside the step
    assert sim.outputs["cycles"] == pytest.approx(ref.cycles_to_failure, rel=LIFE_RTOL)
