"""FMU benchmarks (issue: "communication-step cost at the default mesh against an empty
pythonfmu FMU in the same FMPy loop (target <= 3x the empty FMU's cost per step); memory over
1000 instantiate/free cycles (target: under 20 MB growth)").

Run:  .venv/bin/python benchmarks/bench_fmu.py            (prints markdown tables)
      .venv/bin/python benchmarks/bench_fmu.py --cycles 200 --no-breakdown   (quicker)

What it does:

1. builds ``models/DamagedCompositePlate.fmu`` with ``build_fmu.py`` if it is missing (or
   measures ``--fmu PATH``), and the same-interface floor: an *empty* pythonfmu FMU with the
   plate's 3 Real inputs and 11 Real outputs whose ``do_step`` copies an input to the
   outputs, in a temporary folder with pythonfmu's ``FmuBuilder`` (issue 10);
2. times one FMPy ``FMU2Slave`` loop -- ``setReal`` of the 3 inputs, ``doStep(t, dt)``,
   ``getReal`` of the 11 outputs -- for both FMUs interleaved in one process, dt = 0.002 s
   (the plate's default experiment step), 500 steps after 50 warm-up steps, best of 3 fresh
   instances (lowest mean). Regimes: the start values (default mesh ``paper-cantilever``
   10x11, 16 dynamic modes, q_inf held at lambda_bar = 18, the built-in paper gust, damage
   growing, counted every 0.05 s); q_inf changing every step (lambda_bar = 18 + sin(2 pi k /
   500), a slow sine over 17..19, as from a flight-trajectory FMU upstream; and, no target,
   its second period, N_STEPS steps after N_WARM + one period: the interpolation's knots of
   17..19, built in the first period, then exist); both again in a
   child process with the BLAS thread variables unset (a multi-threaded BLAS host), and
   in one with the compiled kernels disabled (``AERODAMAGE_NATIVE=0``: the numpy twins that
   run where the FMU's library cannot load; no target). The output says whether the plate
   FMU runs its compiled kernels (``RESULT native=1``).
   Targets: start values <= 3x the floor; q changing <= 1.5x the held-q step; the
   multi-threaded host no slower than the single-threaded one (10 % for timing noise);
3. breaks the plate's step down (best of 3) by timing wrappers around the slave's and the
   simulator's methods inside the running FMU (inclusive times, microseconds per step);
4. counts RSS (``/proc/self/status`` VmRSS) over 1000 instantiate / setupExperiment /
   enter+exitInitializationMode / doStep / terminate / freeInstance cycles, each FMU in a
   fresh child process (after one warm-up cycle that pays the imports), also after
   ``gc.collect()`` + glibc ``malloc_trim(0)`` (what is left once the allocator returns its
   free pages); then as many fmi2Reset cycles of one instance (reset, set up, initialise,
   step: "flat", < 5 MB). The plate uses its default mesh unless the projected run exceeds
   5 minutes; then the small parameter set ``SMALL`` (reported in the output).

Targets: RSS growth over 1000 cycles < 20 MB; a 10 s and a 100 s step in < 300 MB peak RSS.

5. times one refresh of the flutter boundary outside the FMU (library calls, default case,
   best of 7): the Simulator's estimate carried over from the previous damage state
   (``stability.flutter_estimate`` with a previous estimate, what the FMU does every
   ``flutter_update_interval`` once the damage has moved), a fresh flutter analysis of the
   same state (``flutter_estimate`` without one: new modes, the CLI's ``flutter_summary``
   λ̄_FL), and the λ̄_FL on the 16-mode dynamics basis (``evolution.flutter_boundary``, the
   FMU's boundary before issue 8; no target).

6. (issue 9) long communication steps: in a fresh child process each, the library
   ``Simulator`` behind the FMU (start values: paper-cantilever at lambda_bar = 18, built-in
   gust, default settings) takes ONE step of 10 s and ONE of 100 s: wall time, internal
   steps per second and the child's peak RSS (VmHWM; target < 300 MB, memory
   independent of the step length), against 2 ms steps of the same Simulator over 1 s
   (us per step; the FMU loop above adds the FMI layer).

Ends with ``RESULT key=value`` lines for ``run_all.py``.
"""

from __future__ import annotations

import argparse
import ctypes
import gc
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from benchlib import report_peak_rss, result

#: set in the multi-threaded-BLAS child (the host's BLAS left at its default threads)
MT_ENV = "AERODAMAGE_BENCH_MT_HOST"
if not os.environ.get(MT_ENV):
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # a single-threaded BLAS host

ROOT = Path(__file__).resolve().parent.parent
PLATE_FMU = ROOT / "models" / "DamagedCompositePlate.fmu"
EMPTY_NAME = "AerodamageBenchEmptySlave"  # unique: slave modules are imported by name
DT = 0.002
N_WARM = 50
N_STEPS = 500
REPEAT = 3
N_CYCLES = 1000
MEMORY_BUDGET_S = 300.0
#: a small mesh for the memory cycles, used only if the default mesh would take > 5 min
SMALL = {"mesh.nx": 4, "mesh.ny": 4, "mesh.n_modes": 8, "mesh.n_modes_dynamics": 8}
STEP_TARGET = 3.0
#: q_inf changing every step: at most this times the held-q step
SINE_TARGET = 1.5
MEMORY_TARGET_MB = 20.0
#: fmi2Reset reuse of one instance: "flat", i.e. less than this over the whole run
RESET_TARGET_MB = 5.0
#: one communication step of each length [s] (issue 9), and the peak-RSS target [MB]
LONG_STEPS = (10.0, 100.0)
LONG_RSS_TARGET_MB = 300.0

#: the plate's Real inputs and outputs, as the loop sets and gets them (the floor FMU has
#: the same interface)
INPUT_NAMES = ("q_inf", "gust_velocity", "gust_pressure")
OUTPUT_NAMES = ("tip_displacement", "tip_twist", "midpoint_stress", "max_sigma2", "xi_max",
                "xi_mean", "lambda_bar", "lambda_fl", "q_flutter", "flutter_margin", "cycles")

EMPTY_SLAVE = textwrap.dedent(f'''\
    """Same-interface floor: the cost of a pythonfmu FMU with the plate's 3 Real inputs and
    11 Real outputs in a host loop, do_step copying an input to the outputs."""

    from pythonfmu import Fmi2Causality, Fmi2Slave, Real

    INPUTS = {INPUT_NAMES!r}
    OUTPUTS = {OUTPUT_NAMES!r}


    class {EMPTY_NAME}(Fmi2Slave):
        """3 Real inputs, 11 Real outputs; do_step copies q_inf to every output."""

        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            for name in INPUTS:
                setattr(self, name, 0.0)
                self.register_variable(Real(name, causality=Fmi2Causality.input))
            for name in OUTPUTS:
                setattr(self, name, 0.0)
                self.register_variable(Real(name, causality=Fmi2Causality.output))

        def do_step(self, current_time, step_size):
            value = self.q_inf
            for name in OUTPUTS:
                setattr(self, name, value)
            return True
    ''')


# ----------------------------------------------------------------------------- building
def ensure_plate_fmu(rebuild: bool = False) -> Path:
    """models/DamagedCompositePlate.fmu, built with build_fmu.py if missing (or ``rebuild``)."""
    if rebuild or not PLATE_FMU.is_file():
        print(f"{PLATE_FMU}: building it with build_fmu.py", file=sys.stderr)
        subprocess.run([sys.executable, str(ROOT / "build_fmu.py"), "--only",
                        "DamagedCompositePlate"], check=True, cwd=ROOT)
    return PLATE_FMU


def build_empty_fmu(folder: Path) -> Path:
    """Build the empty FMU in ``folder`` with pythonfmu's FmuBuilder; return its path."""
    from pythonfmu import FmuBuilder

    script = folder / f"{EMPTY_NAME}.py"
    script.write_text(EMPTY_SLAVE, encoding="utf-8")
    return Path(FmuBuilder.build_FMU(script, dest=folder))


# ------------------------------------------------------------------------------ FMPy
class Fmu:
    """An FMU unpacked once; ``instance()`` makes a fresh FMPy FMU2Slave."""

    def __init__(self, path: Path, unzip_root: Path) -> None:
        from fmpy import extract, read_model_description

        self.path = path
        self.md = read_model_description(str(path))
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.unzip = extract(str(path), str(unzip_root / path.stem))
        self.count = 0

    def vr(self, name: str) -> list[int]:
        return [self.vars[name].valueReference]

    def vrs(self, names: tuple[str, ...]) -> list[int]:
        return [self.vars[name].valueReference for name in names]

    def start(self, name: str) -> float:
        return float(self.vars[name].start or 0.0)

    def instance(self, params: dict[str, float] | None = None) -> Any:
        """Instantiated, set up and initialised FMU2Slave (with ``params`` set)."""
        from fmpy.fmi2 import FMU2Slave

        self.count += 1
        fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzip,
                        modelIdentifier=self.md.coSimulation.modelIdentifier,
                        instanceName=f"bench{self.count}")
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        self.set_parameters(fmu, params)
        fmu.exitInitializationMode()
        return fmu

    def set_parameters(self, fmu: Any, params: dict[str, float] | None) -> None:
        """Set ``params`` (name -> value, Real or Integer) on ``fmu`` in initialisation mode."""
        for name, value in (params or {}).items():
            var = self.vars[name]
            if var.type == "Real":
                fmu.setReal([var.valueReference], [float(value)])
            else:
                fmu.setInteger([var.valueReference], [int(value)])


Inputs = Callable[[int], list[float]]


def step_loop(fmu: Any, vr_in: list[int], vr_out: list[int], u: Inputs,
              n_warm: int = N_WARM, n_steps: int = N_STEPS, dt: float = DT,
              t_start: float = 0.0) -> list[float]:
    """Seconds per communication step (setReal of the inputs, doStep, getReal of the
    outputs) after ``n_warm`` steps, from the communication point ``t_start`` (the FMU's
    time: it refuses any other); ``u(k)`` the input values of step k."""
    times = []
    t = t_start
    clock = time.perf_counter
    for k in range(n_warm + n_steps):
        value = u(k)
        t0 = clock()
        fmu.setReal(vr_in, value)
        fmu.doStep(t, dt)
        fmu.getReal(vr_out)
        times.append(clock() - t0)
        t += dt
    return times[n_warm:]


def best_loop(f: Fmu, u: Inputs, n_warm: int = N_WARM) -> dict[str, float]:
    """Best (lowest mean) of REPEAT fresh instances: mean and median us per step of the
    full interface (the 3 inputs set, the 11 outputs got) over N_STEPS steps after
    ``n_warm``."""
    best: list[float] | None = None
    for _ in range(REPEAT):
        fmu = f.instance()
        try:
            times = step_loop(fmu, f.vrs(INPUT_NAMES), f.vrs(OUTPUT_NAMES), u, n_warm=n_warm)
        finally:
            fmu.terminate()
            fmu.freeInstance()
        if best is None or sum(times) < sum(best):
            best = times
    assert best is not None
    return {"mean": 1e6 * statistics.fmean(best), "median": 1e6 * statistics.median(best)}


def q_constant(q18: float) -> Inputs:
    """The start values: q_inf held at lambda_bar = 18, no gust inputs."""
    return lambda k: [q18, 0.0, 0.0]


#: period [steps] of the slow sine of lambda_bar (17..19) of the q-changing regime
SINE_STEPS = N_STEPS


def q_sine(q18: float) -> Inputs:
    """q_inf changing every step, as from a flight-trajectory FMU upstream: lambda_bar =
    18 + sin(2 pi k / SINE_STEPS), i.e. a slow sine of lambda_bar over 17..19."""
    return lambda k: [q18 * (18.0 + math.sin(2.0 * math.pi * k / SINE_STEPS)) / 18.0,
                      0.0, 0.0]


def loops(empty: Fmu, plate: Fmu) -> dict[str, dict[str, float]]:
    """The floor and the plate, interleaved (floor, plate, floor, plate per regime): mean
    and median us per step of each regime."""
    q18 = plate.start("q_inf")
    out = {}
    for regime, u in (("const", q_constant), ("sine", q_sine)):
        out[f"empty_{regime}"] = best_loop(empty, u(q18))
        out[f"plate_{regime}"] = best_loop(plate, u(q18))
    # the second sine period: the knots of lambda_bar 17..19 were built in the first
    out["empty_sine2"] = best_loop(empty, q_sine(q18), n_warm=N_WARM + SINE_STEPS)
    out["plate_sine2"] = best_loop(plate, q_sine(q18), n_warm=N_WARM + SINE_STEPS)
    return out


def loop_child(empty_path: Path, plate_path: Path) -> dict[str, Any]:
    """Run in a fresh process (the host's BLAS threads as the parent left them): loops()."""
    import numpy as np  # noqa: F401  (FMPy imports numpy before the FMU does)
    from threadpoolctl import threadpool_info

    with tempfile.TemporaryDirectory(prefix="bench_fmu_child_") as tmp:
        plate = Fmu(plate_path, Path(tmp))
        out: dict[str, Any] = dict(loops(Fmu(empty_path, Path(tmp)), plate))
        out["kernels"] = fmu_native_state(plate.unzip)
    out["blas_threads"] = max((p["num_threads"] for p in threadpool_info()), default=1)
    return out


def run_loop_child(empty_path: Path, plate_path: Path, *, numpy_twins: bool = False
                   ) -> dict[str, Any]:
    """loop_child in a fresh interpreter, its JSON result: with the BLAS thread variables
    unset (a multi-threaded BLAS host), or (``numpy_twins``) single-threaded with the compiled
    kernels disabled (``AERODAMAGE_NATIVE=0``: the numpy twins, what the FMU runs where its
    library cannot load)."""
    env = dict(os.environ)
    if numpy_twins:
        env["AERODAMAGE_NATIVE"] = "0"
    else:
        for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            env.pop(k, None)
        env[MT_ENV] = "1"
    res = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--loop-child",
                          str(empty_path), str(plate_path)], capture_output=True, text=True,
                         check=False, cwd=ROOT, env=env)
    if res.returncode != 0:
        raise RuntimeError(f"loop child failed ({res.returncode}):\n{res.stderr}")
    return dict(json.loads(res.stdout.strip().splitlines()[-1]))


def fmu_native_state(unzip: str) -> str:
    """Whether the FMU unpacked in ``unzip`` (instantiated in this process) runs its compiled
    kernels: "compiled kernels" or "numpy twins (<why>)"."""
    import importlib

    root = Path(unzip).resolve()
    names = [name for name, m in list(sys.modules.items())
             if name.startswith("aerodamage_") and "." not in name
             and Path(getattr(m, "__file__", None) or "/").resolve().is_relative_to(root)]
    if len(names) != 1:
        return f"unknown ({len(names)} bundled packages of this FMU loaded)"
    native = importlib.import_module(f"{names[0]}.kernels._native")
    return "compiled kernels" if native.library() is not None else \
        f"numpy twins ({native.disabled_reason()})"


def print_loops(st: dict[str, Any], mt: dict[str, Any] | None,
                tw: dict[str, Any] | None = None) -> dict[str, Any]:
    """The step-cost table (ratios to the floor and to the held-q step); RESULT values."""
    held = st["plate_const"]["mean"]
    print()
    print("| regime (us per step) | floor mean / median | plate mean / median | plate / "
          "floor | plate / held-q plate | target |")
    print("|---|---|---|---|---|---|")
    rows = [("start values (built-in gust, q held, damage growing)", st, "const"),
            ("q_inf every step (lambda_bar = 18 + sin, 17..19)", st, "sine"),
            ("q_inf every step, the second sine period (knots built in the first)", st,
             "sine2")]
    if mt is not None:
        rows += [(f"multi-threaded BLAS host ({mt['blas_threads']} threads), start values",
                  mt, "const"),
                 ("multi-threaded BLAS host, q_inf every step", mt, "sine")]
    if tw is not None:
        rows += [(f"{tw['kernels']}, start values", tw, "const"),
                 ("numpy twins, q_inf every step", tw, "sine")]
    for name, d, regime in rows:
        e, p = d[f"empty_{regime}"], d[f"plate_{regime}"]
        ratio, rel = p["mean"] / e["mean"], p["mean"] / held
        if d is tw:
            target, ok = "none (what runs where the library cannot load)", None
        elif regime == "sine2":
            target, ok = "none (the steady cost of a trajectory once its knots exist)", None
        elif d is mt:
            target = "no slower than single-threaded"
            ok = p["mean"] <= 1.1 * st[f"plate_{regime}"]["mean"]  # 10 %: timing noise
        elif regime == "const":
            target, ok = f"<= {STEP_TARGET:g}x floor", ratio <= STEP_TARGET
        else:
            target, ok = f"<= {SINE_TARGET:g}x held-q", rel <= SINE_TARGET
        print(f"| {name} | {e['mean']:.1f} / {e['median']:.1f} | {p['mean']:.1f} / "
              f"{p['median']:.1f} | {ratio:.1f}x | {rel:.2f}x | {target}"
              f"{'' if ok is None else ': ' + verdict(ok)} |")
    sys.stdout.flush()
    out: dict[str, Any] = {
        "step_ratio_const": st["plate_const"]["mean"] / st["empty_const"]["mean"],
        "step_ratio_sine": st["plate_sine"]["mean"] / st["empty_sine"]["mean"],
        "step_sine_over_held": st["plate_sine"]["mean"] / held,
        "step_us_const": held, "step_us_sine": st["plate_sine"]["mean"],
        "empty_us_const": st["empty_const"]["mean"], "empty_us_sine": st["empty_sine"]["mean"],
        "step_us_sine2": st["plate_sine2"]["mean"],
        "step_sine2_over_held": st["plate_sine2"]["mean"] / held}
    if mt is not None:
        out.update(step_us_mt_const=mt["plate_const"]["mean"],
                   step_us_mt_sine=mt["plate_sine"]["mean"],
                   step_mt_over_st=mt["plate_const"]["mean"] / held,
                   mt_blas_threads=mt["blas_threads"])
    if tw is not None:
        out.update(step_us_twins_const=tw["plate_const"]["mean"],
                   step_us_twins_sine=tw["plate_sine"]["mean"])
    return out


# ------------------------------------------------------------------------- breakdown
#: (label, where, attribute): timing wrappers around methods of the running FMU's objects;
#: where = slave class, simulator class, the simulator's module (the names it imported) or a
#: module of the FMU's bundled aerodamage
PARTS = (
    ("fmi2SetReal: GuardedSlave.set_real (the 3 inputs, Python side)", "slave", "set_real"),
    ("fmi2GetReal: GuardedSlave.get_real (the 11 outputs, Python side)", "slave", "get_real"),
    ("fmi2DoStep: GuardedSlave.do_step (whole step inside the FMU)", "slave", "do_step"),
    ("  DamagedCompositePlate.step (PlateCore.advance, the outputs committed)", "slave",
     "step"),
    ("  Simulator.advance", "sim", "advance"),
    ("    Simulator._propagate (response of a segment, chunk by chunk)", "sim", "_propagate"),
    ("      Simulator._grows (new q or damage: growing root? proof of decay, else eig)",
     "sim", "_grows"),
    ("        Simulator._certainly_decays (n x n eigenvalues of K, no operator)", "sim",
     "_certainly_decays"),
    ("        dynamics.certainly_decays (repeated squares of the step operator)", "dynamics",
     "certainly_decays"),
    ("        dynamics.eigenvalues (only what the proofs cannot decide)", "dynamics",
     "eigenvalues"),
    ("      Simulator._system (new q or damage: operating system)", "sim", "_system"),
    ("        plant.operating_system (K_r(xi) + lambda K_A)", "simulator", "operating_system"),
    ("      Simulator._interpolated_chunk (changing q: sub-step map Hermite in "
     "sqrt(lambda_bar), applied k times)", "sim", "_interpolated_chunk"),
    ("        Simulator._knot_interval (new knot interval: knots + midpoint check)", "sim",
     "_knot_interval"),
    ("      Simulator._operator (held q, new step or damage: exact chunk operator)", "sim",
     "_operator"),
    ("        dynamics.held_harmonic_operator (expm, powers)", "dynamics",
     "held_harmonic_operator"),
    ("    Simulator._update (every 0.05 s)", "sim", "_update"),
    ("      Simulator._count (streaming rainflow where a peak can add damage)", "sim",
     "_count"),
    ("        modal_count.block_bounds (coarse rows, curvature, modal envelope)", "modal_count",
     "block_bounds"),
    ("        modal_count.count_block (bounds, proofs, peaks of the intervals that matter)",
     "modal_count", "count_block"),
    ("        modal_count.count_reversals (cycles of the most damaged point)", "modal_count",
     "count_reversals"),
    ("      evolution.strength_index (ply strength: envelope bounds of the Hashin index)",
     "simulator", "strength_index"),
    ("      Simulator._refresh_operators (after a damage change)", "sim",
     "_refresh_operators"),
    ("        stability.flutter_estimate (lambda_FL)", "simulator", "flutter_estimate"),
    ("    plant.stress_operators (after a damage change)", "simulator", "stress_operators"),
    ("  PlateCore.advance (input checks, held inputs, Simulator.advance, outputs)", "core",
     "advance"),
    ("    PlateCore.outputs (Simulator.outputs)", "core", "outputs"),
    ("aero.lambda_bar + dynamic_pressure + gust_pressure (all callers)", "aero",
     "lambda_bar dynamic_pressure gust_pressure"),
)


def _live_slave(class_name: str) -> Any:
    """The one live slave object of the running plate FMU, found by its type's name (the
    model identifier, or a per-build name starting with it) and a live simulator
    (:func:`_simulator`): it does not matter which module the FMU's slave class is defined
    in."""
    gc.collect()  # (older builds: freed instances sat in reference cycles until then)
    found = [o for o in gc.get_objects() if type(o).__name__.startswith(class_name)
             and _simulator(o) is not None]
    if len(found) != 1:
        raise RuntimeError(f"expected one live {class_name}, found {len(found)}")
    return found[0]


def _simulator(slave: Any) -> Any:
    """The slave's Simulator: ``slave.core.sim`` (the adapter core, plate_core.PlateCore),
    or ``slave._sim`` of FMUs built before the core was factored out (to compare)."""
    core = getattr(slave, "core", None)
    return getattr(core, "sim", None) if core is not None else getattr(slave, "_sim", None)


def _timed(fn: Callable[..., Any], acc: dict[str, float], label: str) -> Callable[..., Any]:
    clock = time.perf_counter

    def wrapper(*args: Any, **kwargs: Any) -> Any:
        t0 = clock()
        try:
            return fn(*args, **kwargs)
        finally:
            acc[label] += clock() - t0

    return wrapper


def breakdown(f: Fmu, u: Inputs) -> dict[str, float]:
    """Inclusive us per step of each of PARTS, from one instrumented loop of the plate."""
    fmu = f.instance()
    patched: list[tuple[Any, str, Any]] = []
    acc = {label: 0.0 for label, _, _ in PARTS}
    try:
        slave = _live_slave(f.md.coSimulation.modelIdentifier)
        sim = _simulator(slave)
        mod = sys.modules[type(sim).__module__]
        core = getattr(slave, "core", None)
        owners = {"slave": type(slave), "sim": type(sim), "simulator": mod,
                  "dynamics": mod.dynamics, "damage": mod.damage, "aero": mod.aero,
                  "core": None if core is None else type(core),
                  "rainflow": getattr(mod, "rainflow", None),
                  "modal_count": getattr(mod, "modal_count", None)}
        for label, where, names in PARTS:
            owner = owners[where]
            for name in names.split():
                if owner is None or not hasattr(owner, name):  # not in this build: -
                    acc[label] = math.nan
                    continue
                # a class attribute defined on the class itself is restored; one inherited
                # from a base class (GuardedSlave.do_step) is shadowed, then deleted
                own = owner.__dict__.get(name) if isinstance(owner, type) else \
                    getattr(owner, name)
                patched.append((owner, name, own))
                setattr(owner, name, _timed(getattr(owner, name), acc, label))
        vr_in, vr_out = f.vrs(INPUT_NAMES), f.vrs(OUTPUT_NAMES)
        step_loop(fmu, vr_in, vr_out, u, n_warm=N_WARM, n_steps=0)
        for label in acc:
            acc[label] = 0.0
        t0 = time.perf_counter()
        step_loop(fmu, vr_in, vr_out, u, n_warm=0, n_steps=N_STEPS,
                  t_start=sum([DT] * N_WARM))  # as step_loop adds up
        total = time.perf_counter() - t0
    finally:
        for owner, name, orig in reversed(patched):
            if orig is None:
                delattr(owner, name)  # a wrapper set on a subclass over an inherited method
            else:
                setattr(owner, name, orig)
        fmu.terminate()
        fmu.freeInstance()
    out = {label: 1e6 * v / N_STEPS for label, v in acc.items()}
    out["total"] = 1e6 * total / N_STEPS
    return out


def best_breakdown(f: Fmu, u: Inputs) -> dict[str, float]:
    """breakdown() of the fastest (lowest instrumented total) of REPEAT fresh instances."""
    return min((breakdown(f, u) for _ in range(REPEAT)), key=lambda d: d["total"])


# ---------------------------------------------------------------------------- memory
def rss_mb() -> float:
    """Resident set size of this process [MB] (VmRSS)."""
    with open("/proc/self/status", encoding="ascii") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmRSS in /proc/self/status")


def _malloc_trim() -> bool:
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):
        return False
    return True


def memory_child(fmu_path: Path, n_cycles: int) -> dict[str, Any]:
    """Run in a fresh process: RSS over ``n_cycles`` full life cycles of one FMU."""
    with tempfile.TemporaryDirectory(prefix="bench_fmu_mem_") as tmp:
        f = Fmu(fmu_path, Path(tmp))
        names = [v.name for v in f.md.modelVariables]
        vr_in = f.vr("q_inf" if "q_inf" in names else "u")
        vr_out = f.vr("tip_displacement" if "tip_displacement" in names else "y")
        u0 = f.start("q_inf" if "q_inf" in names else "u")
        slave_name = f.md.coSimulation.modelIdentifier

        def cycle(params: dict[str, float] | None) -> None:
            fmu = f.instance(params)
            fmu.setReal(vr_in, [u0])
            fmu.doStep(0.0, DT)
            fmu.getReal(vr_out)
            fmu.terminate()
            fmu.freeInstance()

        t0 = time.perf_counter()
        cycle(None)  # warm-up: imports numpy, scipy, the package
        t_first = time.perf_counter() - t0
        t0 = time.perf_counter()
        for _ in range(3):
            cycle(None)
        per_cycle = (time.perf_counter() - t0) / 3
        params = None
        if per_cycle * n_cycles > MEMORY_BUDGET_S and "mesh.nx" in names:
            params = dict(SMALL)
            cycle(params)
        gc.collect()
        path0 = len(sys.path)
        classes0 = sum(1 for o in gc.get_objects()
                       if isinstance(o, type) and o.__name__ == slave_name)
        rss0 = rss_mb()
        blocks0 = sys.getallocatedblocks()
        samples = []
        t0 = time.perf_counter()
        for k in range(1, n_cycles + 1):
            cycle(params)
            if k % max(1, n_cycles // 10) == 0:
                samples.append((k, round(rss_mb() - rss0, 2)))
        elapsed = time.perf_counter() - t0
        gc.collect()
        rss_end = rss_mb()
        blocks1 = sys.getallocatedblocks()
        classes1 = sum(1 for o in gc.get_objects()
                       if isinstance(o, type) and o.__name__ == slave_name)
        trimmed = _malloc_trim()
        rss_trim = rss_mb()
        # fmi2Reset reuse: one instance, n_cycles x (reset, set up, initialise, step)
        fmu = f.instance(params)
        fmu.setReal(vr_in, [u0])
        fmu.doStep(0.0, DT)
        rss_r0 = rss_mb()
        reset_samples = []
        t0 = time.perf_counter()
        for k in range(1, n_cycles + 1):
            fmu.reset()
            fmu.setupExperiment(startTime=0.0)
            fmu.enterInitializationMode()
            f.set_parameters(fmu, params)
            fmu.exitInitializationMode()
            fmu.setReal(vr_in, [u0])
            fmu.doStep(0.0, DT)
            fmu.getReal(vr_out)
            if k % max(1, n_cycles // 10) == 0:
                reset_samples.append((k, round(rss_mb() - rss_r0, 2)))
        reset_elapsed = time.perf_counter() - t0
        reset_growth = rss_mb() - rss_r0
        fmu.terminate()
        fmu.freeInstance()
    return {"fmu": fmu_path.name, "cycles": n_cycles, "params": params,
            "reset_growth_mb": reset_growth, "reset_samples": reset_samples,
            "ms_per_reset": 1e3 * reset_elapsed / n_cycles,
            "first_cycle_s": t_first, "ms_per_cycle": 1e3 * elapsed / n_cycles,
            "rss0_mb": rss0, "growth_mb": rss_end - rss0,
            "growth_after_trim_mb": (rss_trim - rss0) if trimmed else math.nan,
            "sys_path_added": len(sys.path) - path0, "blocks_added": blocks1 - blocks0,
            "slave_classes_added": classes1 - classes0, "samples": samples}


def run_memory(fmu_path: Path, n_cycles: int) -> dict[str, Any]:
    """memory_child in a fresh interpreter; its JSON result."""
    res = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--memory-child",
                          str(fmu_path), "--cycles", str(n_cycles)],
                         capture_output=True, text=True, check=False, cwd=ROOT)
    if res.returncode != 0:
        raise RuntimeError(f"memory child failed ({res.returncode}):\n{res.stderr}")
    return json.loads(res.stdout.strip().splitlines()[-1])


# ------------------------------------------------------------------------ long steps
LONG_CHILD = textwrap.dedent('''\
    import json, resource, sys, time
    from aerodamage.analysis.simulator import Simulator
    from aerodamage.case.loader import load_case

    def peak_mb():  # VmHWM: ru_maxrss keeps the forking parent's RSS across exec
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0

    case = load_case("paper-cantilever")
    q18 = case.q_of_lambda(18.0)
    sim = Simulator(case)
    sim.set_inputs(q_pa=q18)
    rss0 = peak_mb()
    step = float(sys.argv[1])
    t0 = time.perf_counter()
    if step >= 1.0:  # one step
        ok = sim.advance(step)
        n = 1
    else:  # 1 s of steps, after 0.1 s of warm-up
        ok = all(sim.advance(step) for _ in range(round(0.1 / step)))
        t0 = time.perf_counter()
        n = round(1.0 / step)
        ok = ok and all(sim.advance(step) for _ in range(n))
    seconds = time.perf_counter() - t0
    print(json.dumps({"ok": ok, "seconds": seconds, "us_per_step": 1e6 * seconds / n,
                      "substeps": round(n * step / sim.max_substep),
                      "rss_start_mb": rss0, "peak_mb": peak_mb(),
                      "xi_max": sim.outputs["xi_max"], "cycles": sim.outputs["cycles"]}))
    ''')


def long_step(step: float) -> dict[str, Any]:
    """LONG_CHILD in a fresh interpreter (library Simulator, start values): one step of
    ``step`` seconds (>= 1), or 1 s of steps of ``step``; its JSON result."""
    res = subprocess.run([sys.executable, "-c", LONG_CHILD, repr(step)], capture_output=True,
                         text=True, check=False, cwd=ROOT, timeout=3600)
    if res.returncode != 0:
        raise RuntimeError(f"long-step child failed ({res.returncode}):\n{res.stderr}")
    return dict(json.loads(res.stdout.strip().splitlines()[-1]))


def run_long_steps() -> dict[str, Any]:
    """The long-step table (issue 9) and its RESULT values."""
    short = long_step(DT)
    rows = [(f"{DT * 1e3:g} ms steps over 1 s", short)]
    rows += [(f"one {t:g} s step", long_step(t)) for t in LONG_STEPS]
    print()
    print("Long communication steps (library Simulator behind the FMU, start values, fresh "
          "process each; peak RSS includes the interpreter, numpy, scipy and the plant):")
    print()
    print(f"| step | wall time [s] | internal steps | internal steps / s | peak RSS [MB] | "
          f"target < {LONG_RSS_TARGET_MB:.0f} MB |")
    print("|---|---|---|---|---|---|")
    for name, r in rows:
        ok = r["ok"] and r["peak_mb"] < LONG_RSS_TARGET_MB
        print(f"| {name} | {r['seconds']:.2f} | {r['substeps']} | "
              f"{r['substeps'] / r['seconds']:.0f} | {r['peak_mb']:.0f} | {verdict(ok)} |")
    print()
    print(f"Simulator.advance({DT}) alone: {short['us_per_step']:.0f} us per step "
          f"(start values, q_inf constant)")
    sys.stdout.flush()
    out: dict[str, Any] = {"sim_step_us": short["us_per_step"]}
    for t, (_, r) in zip(LONG_STEPS, rows[1:], strict=True):
        out[f"long{t:g}_s"] = r["seconds"]
        out[f"long{t:g}_peak_mb"] = r["peak_mb"]
    return out


# ------------------------------------------------------------------ flutter refresh cost
def flutter_refresh_cost(n: int = 7) -> dict[str, float]:
    """ms per λ̄_FL refresh (best of ``n``) at a grown damage state of the default case."""
    import numpy as np

    from aerodamage.analysis.evolution import flutter_boundary
    from aerodamage.analysis.stability import flutter_estimate
    from aerodamage.case.loader import load_case
    from aerodamage.model.plant import build_plant

    case = load_case("paper-cantilever")
    plant = build_plant(case, case.mesh.n_modes_dynamics)
    model = plant.model
    rng = np.random.default_rng(1)
    xi_prev = rng.uniform(0.0, 0.01, (model.n_elem, model.n_ply))
    xi = xi_prev + 2e-4  # one refresh later (OPERATOR_DXI = 1e-4)
    previous = flutter_estimate(model, xi_prev)

    def best(fn: Callable[[], Any]) -> float:
        times = []
        for _ in range(n):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
        return 1e3 * min(times)

    return {"carried": best(lambda: flutter_estimate(model, xi, previous)),
            "fresh": best(lambda: flutter_estimate(model, xi)),
            "dynamics_basis": best(lambda: flutter_boundary(plant, xi))}


def print_flutter_refresh(cost: dict[str, float]) -> None:
    print()
    print("One refresh of lambda_FL (library calls, paper-cantilever, best of 7):")
    print()
    print("| lambda_FL refresh | ms |")
    print("|---|---|")
    print(f"| carried-over flutter basis, mesh.n_modes modes (the FMU) | {cost['carried']:.1f} |")
    print(f"| fresh flutter analysis, mesh.n_modes modes (the CLI's) | {cost['fresh']:.1f} |")
    print(f"| fixed dynamics basis, mesh.n_modes_dynamics modes (before issue 8) | "
          f"{cost['dynamics_basis']:.1f} |")
    sys.stdout.flush()


# ------------------------------------------------------------------------------ main
def verdict(ok: bool) -> str:
    return "met" if ok else "**missed**"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--cycles", type=int, default=N_CYCLES,
                        help="instantiate/free cycles of the memory test (1000)")
    parser.add_argument("--no-breakdown", action="store_true",
                        help="skip the instrumented breakdown of the plate's step")
    parser.add_argument("--no-memory", action="store_true", help="skip the memory test")
    parser.add_argument("--no-long", action="store_true",
                        help="skip the long-step measurement (one 10 s and one 100 s step)")
    parser.add_argument("--rebuild", action="store_true",
                        help="rebuild models/DamagedCompositePlate.fmu from fmu_src first")
    parser.add_argument("--no-mt", action="store_true",
                        help="skip the multi-threaded-BLAS host (a child process)")
    parser.add_argument("--no-twins", action="store_true",
                        help="skip the plate with its numpy twins (AERODAMAGE_NATIVE=0, a child)")
    parser.add_argument("--fmu", type=Path,
                        help="the plate FMU to measure (models/DamagedCompositePlate.fmu)")
    parser.add_argument("--memory-child", type=Path, help=argparse.SUPPRESS)
    parser.add_argument("--loop-child", type=Path, nargs=2, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.memory_child is not None:
        print(json.dumps(memory_child(args.memory_child, args.cycles)))
        return
    if args.loop_child is not None:
        print(json.dumps(loop_child(*args.loop_child)), flush=True)
        sys.stderr.flush()
        os._exit(0)  # past pythonfmu's exit-time finaliser (README: known limitations)

    # before any FMU is loaded: its bundled aerodamage would shadow the installed one
    cost = flutter_refresh_cost()
    plate_path = args.fmu if args.fmu is not None else ensure_plate_fmu(rebuild=args.rebuild)
    with tempfile.TemporaryDirectory(prefix="bench_fmu_") as tmp_s:
        tmp = Path(tmp_s)
        (tmp / "build").mkdir()
        empty_path = build_empty_fmu(tmp / "build")
        empty = Fmu(empty_path, tmp)
        plate = Fmu(plate_path, tmp)
        q18 = plate.start("q_inf")
        md = plate.vars
        mesh = (f"{int(md['mesh.nx'].start)}x{int(md['mesh.ny'].start)} elements, "
                f"{int(md['mesh.n_modes_dynamics'].start)} dynamic modes")
        built = time.strftime("%Y-%m-%d %H:%M", time.localtime(plate_path.stat().st_mtime))
        shown = plate_path.relative_to(ROOT) if plate_path.is_relative_to(ROOT) else plate_path
        print(f"plate FMU: {shown} (built {built}, guid "
              f"{plate.md.guid}), start values (mesh {mesh}, "
              f"q_inf = {q18:.1f} Pa i.e. lambda_bar = 18, built-in paper gust on, damage "
              f"update every {float(md['flutter_update_interval'].start):g} s); empty FMU "
              f"built with pythonfmu's FmuBuilder")
        print(f"loop: setReal of the {len(INPUT_NAMES)} inputs, doStep(t, {DT}), getReal of "
              f"the {len(OUTPUT_NAMES)} outputs; {N_STEPS} steps after {N_WARM} warm-up "
              f"steps; best of {REPEAT} fresh instances; the floor and the plate "
              f"interleaved in one process")
        st = loops(empty, plate)
        kernels = fmu_native_state(plate.unzip)
        print(f"the plate FMU runs its {kernels}")
        mt = run_loop_child(empty_path, plate_path) if not args.no_mt else None
        tw = run_loop_child(empty_path, plate_path, numpy_twins=True) \
            if not args.no_twins else None
        results: dict[str, Any] = print_loops(st, mt, tw)
        results["native"] = int(kernels == "compiled kernels")
        if not args.no_breakdown:
            print_breakdown(best_breakdown(plate, q_constant(q18)),
                            best_breakdown(plate, q_sine(q18)), st["empty_const"],
                            st["empty_sine"])
        if not args.no_memory:
            e_mem = run_memory(empty_path, args.cycles)
            p_mem = run_memory(plate_path, args.cycles)
            print_memory(e_mem, p_mem, args.cycles)
            results.update(mem_cycles=args.cycles, mem_growth_mb=p_mem["growth_mb"],
                           mem_growth_trim_mb=p_mem["growth_after_trim_mb"],
                           mem_growth_empty_mb=e_mem["growth_mb"],
                           mem_reset_growth_mb=p_mem["reset_growth_mb"],
                           mem_small_mesh=int(p_mem["params"] is not None))
    if not args.no_long:
        results.update(run_long_steps())
    print_flutter_refresh(cost)
    results.update(flutter_refresh_ms=cost["carried"], flutter_fresh_ms=cost["fresh"],
                   flutter_dynamics_basis_ms=cost["dynamics_basis"])
    print()
    result(**results)
    report_peak_rss()


def print_breakdown(const: dict[str, float], ramp: dict[str, float],
                    e_const: dict[str, float], e_ramp: dict[str, float]) -> None:
    print()
    print("Where the plate's step goes (timing wrappers inside the running FMU; inclusive "
          "us per step, averaged over the steps, fastest of 3 instances; the wrappers add "
          "~1 us per wrapped call):")
    print()
    print("| part | start values (q held) | q_inf every step (sine) |")
    print("|---|---|---|")
    print(f"| FMPy loop, empty FMU (floor) | {e_const['mean']:.1f} | {e_ramp['mean']:.1f} |")
    print(f"| FMPy loop, plate FMU (instrumented) | {const['total']:.0f} | "
          f"{ramp['total']:.0f} |")
    for label, _, _ in PARTS:
        depth = (len(label) - len(label.lstrip())) // 2
        cells = ["-" if math.isnan(v[label]) else f"{v[label]:.0f}" for v in (const, ramp)]
        print(f"| {'· ' * depth}{label.strip()} | {cells[0]} | {cells[1]} |")
    sys.stdout.flush()


def print_memory(e: dict[str, Any], p: dict[str, Any], n_cycles: int) -> None:
    used = "default mesh" if p["params"] is None else f"SMALL {p['params']}"
    print()
    print(f"| {n_cycles} instantiate/setup/initialise/step/terminate/free cycles, one "
          "process | empty FMU | plate FMU | target |")
    print("|---|---|---|---|")
    rows = (
        ("plate parameters", "-", used, ""),
        ("first cycle (imports) [s]", f"{e['first_cycle_s']:.2f}",
         f"{p['first_cycle_s']:.2f}", ""),
        ("time per cycle [ms]", f"{e['ms_per_cycle']:.1f}", f"{p['ms_per_cycle']:.1f}", ""),
        ("RSS after the warm-up cycle [MB]", f"{e['rss0_mb']:.0f}", f"{p['rss0_mb']:.0f}", ""),
        ("RSS growth [MB]", f"{e['growth_mb']:.1f}", f"{p['growth_mb']:.1f}",
         f"< {MEMORY_TARGET_MB:.0f} MB: {verdict(p['growth_mb'] < MEMORY_TARGET_MB)}"),
        ("RSS growth after gc + malloc_trim(0) [MB]", f"{e['growth_after_trim_mb']:.1f}",
         f"{p['growth_after_trim_mb']:.1f}", ""),
        (f"fmi2Reset reuse, {n_cycles} x reset/set up/initialise/step of one instance: "
         "RSS growth [MB]", f"{e['reset_growth_mb']:.1f}", f"{p['reset_growth_mb']:.1f}",
         f"flat (< {RESET_TARGET_MB:.0f} MB): {verdict(p['reset_growth_mb'] < RESET_TARGET_MB)}"),
        ("time per reset cycle [ms]", f"{e['ms_per_reset']:.1f}", f"{p['ms_per_reset']:.1f}",
         ""),
        ("sys.path entries added (pythonfmu inserts resources/ per instance)",
         str(e["sys_path_added"]), str(p["sys_path_added"]), ""),
        ("slave class objects added (still alive after gc)", str(e["slave_classes_added"]),
         str(p["slave_classes_added"]), ""),
        ("Python memory blocks added (sys.getallocatedblocks)", str(e["blocks_added"]),
         str(p["blocks_added"]), ""),
    )
    for row in rows:
        print("| " + " | ".join(row) + " |")
    print()
    print("RSS growth [MB] after k cycles, plate: "
          + ", ".join(f"{k}: {v:.1f}" for k, v in p["samples"]))
    print("RSS growth [MB] after k cycles, empty: "
          + ", ".join(f"{k}: {v:.1f}" for k, v in e["samples"]))
    print("RSS growth [MB] after k fmi2Reset cycles, plate: "
          + ", ".join(f"{k}: {v:.1f}" for k, v in p["reset_samples"]))


if __name__ == "__main__":
    main()
