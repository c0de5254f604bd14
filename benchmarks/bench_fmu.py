"""FMU benchmarks (issue: "communication-step cost at the default mesh against an empty
pythonfmu FMU in the same FMPy loop (target <= 3x the empty FMU's cost per step); memory over
1000 instantiate/free cycles (target: under 20 MB growth)").

Run:  .venv/bin/python benchmarks/bench_fmu.py            (prints markdown tables)
      .venv/bin/python benchmarks/bench_fmu.py --cycles 200 --no-breakdown   (quicker)

What it does:

1. builds ``models/DamagedCompositePlate.fmu`` with ``build_fmu.py`` if it is missing, and an
   *empty* pythonfmu FMU (one Real input, one Real output, ``do_step`` returning True) in a
   temporary folder with pythonfmu's ``FmuBuilder``;
2. times one FMPy ``FMU2Slave`` loop -- ``setReal(input)``, ``doStep(t, dt)``,
   ``getReal(output)`` -- for both FMUs, dt = 0.002 s (the plate's default experiment step),
   500 steps after 50 warm-up steps, best of 3 fresh instances (lowest mean). The plate runs
   with its start values (default mesh ``paper-cantilever`` 10x11, 16 dynamic modes, the
   built-in paper gust, damage counted every 0.05 s): once with q_inf held at its start
   value (lambda_bar = 18), once with q_inf ramped from 50 % to 100 % of it (q changes every
   step, which forces a re-discretisation of the step operator every step);
3. breaks the plate's step down (best of 3) by timing wrappers around the slave's and the
   simulator's methods inside the running FMU (inclusive times, microseconds per step);
4. counts RSS (``/proc/self/status`` VmRSS) over 1000 instantiate / setupExperiment /
   enter+exitInitializationMode / doStep / terminate / freeInstance cycles, each FMU in a
   fresh child process (after one warm-up cycle that pays the imports), also after
   ``gc.collect()`` + glibc ``malloc_trim(0)`` (what is left once the allocator returns its
   free pages). The plate uses its default mesh unless the projected run exceeds 5 minutes;
   then the small parameter set ``SMALL`` (reported in the output).

Targets: plate step cost <= 3x the empty FMU's (mean per step, same loop);
RSS growth over 1000 cycles < 20 MB; a 10 s and a 100 s step in < 300 MB peak RSS.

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

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # as aerodamage does on import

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
MEMORY_TARGET_MB = 20.0
#: one communication step of each length [s] (issue 9), and the peak-RSS target [MB]
LONG_STEPS = (10.0, 100.0)
LONG_RSS_TARGET_MB = 300.0

EMPTY_SLAVE = textwrap.dedent(f'''\
    """Empty co-simulation slave: the cost floor of a pythonfmu FMU in a host loop."""

    from pythonfmu import Fmi2Causality, Fmi2Slave, Real


    class {EMPTY_NAME}(Fmi2Slave):
        """One Real input, one Real output; do_step does nothing."""

        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.u = 0.0
            self.y = 0.0
            self.register_variable(Real("u", causality=Fmi2Causality.input))
            self.register_variable(Real("y", causality=Fmi2Causality.output))

        def do_step(self, current_time, step_size):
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
        for name, value in (params or {}).items():
            var = self.vars[name]
            if var.type == "Real":
                fmu.setReal([var.valueReference], [float(value)])
            else:
                fmu.setInteger([var.valueReference], [int(value)])
        fmu.exitInitializationMode()
        return fmu


def step_loop(fmu: Any, vr_in: list[int], vr_out: list[int], u: Callable[[int], float],
              n_warm: int = N_WARM, n_steps: int = N_STEPS, dt: float = DT,
              t_start: float = 0.0) -> list[float]:
    """Seconds per communication step (setReal, doStep, getReal) after ``n_warm`` steps,
    from the communication point ``t_start`` (the FMU's time: it refuses any other)."""
    times = []
    t = t_start
    clock = time.perf_counter
    for k in range(n_warm + n_steps):
        value = [u(k)]
        t0 = clock()
        fmu.setReal(vr_in, value)
        fmu.doStep(t, dt)
        fmu.getReal(vr_out)
        times.append(clock() - t0)
        t += dt
    return times[n_warm:]


def best_loop(f: Fmu, vr_in: str, vr_out: str, u: Callable[[int], float]) -> dict[str, float]:
    """Best (lowest mean) of REPEAT fresh instances: mean and median us per step."""
    best: list[float] | None = None
    for _ in range(REPEAT):
        fmu = f.instance()
        try:
            times = step_loop(fmu, f.vr(vr_in), f.vr(vr_out), u)
        finally:
            fmu.terminate()
            fmu.freeInstance()
        if best is None or sum(times) < sum(best):
            best = times
    assert best is not None
    return {"mean": 1e6 * statistics.fmean(best), "median": 1e6 * statistics.median(best)}


def q_constant(q18: float) -> Callable[[int], float]:
    return lambda k: q18


def q_ramp(q18: float) -> Callable[[int], float]:
    n = N_WARM + N_STEPS
    return lambda k: q18 * (0.5 + 0.5 * k / (n - 1))


# ------------------------------------------------------------------------- breakdown
#: (label, where, attribute): timing wrappers around methods of the running FMU's objects;
#: where = slave class, simulator class, the simulator's module (the names it imported) or a
#: module of the FMU's bundled aerodamage
PARTS = (
    ("fmi2DoStep: GuardedSlave.do_step (whole step inside the FMU)", "slave", "do_step"),
    ("  Simulator.advance", "sim", "advance"),
    ("    Simulator._propagate (response of a segment, chunk by chunk)", "sim", "_propagate"),
    ("      Simulator._system (new q or damage: operating system, its eigenvalues)", "sim",
     "_system"),
    ("        plant.operating_system (K_r(xi) + lambda K_A)", "simulator", "operating_system"),
    ("      Simulator._operator (new q, step or damage: new chunk operator)", "sim",
     "_operator"),
    ("        dynamics.held_harmonic_operator (expm, powers)", "dynamics",
     "held_harmonic_operator"),
    ("    Simulator._update (every 0.05 s)", "sim", "_update"),
    ("      Simulator._count (streaming rainflow of every point)", "sim", "_count"),
    ("        damage.block_damage_sum (rainflow kernel)", "damage", "block_damage_sum"),
    ("      Simulator._refresh_operators (after a damage change)", "sim",
     "_refresh_operators"),
    ("        stability.flutter_estimate (lambda_FL)", "simulator", "flutter_estimate"),
    ("    plant.stress_operators (after a damage change)", "simulator", "stress_operators"),
    ("  DamagedCompositePlate._outputs (Simulator.outputs)", "slave", "_outputs"),
    ("aero.lambda_bar + dynamic_pressure + gust_pressure (all callers)", "aero",
     "lambda_bar dynamic_pressure gust_pressure"),
)


def _live_slave(class_name: str) -> Any:
    gc.collect()  # freed instances sit in reference cycles until the next collection
    found = [o for o in gc.get_objects() if type(o).__name__ == class_name]
    if len(found) != 1:
        raise RuntimeError(f"expected one live {class_name}, found {len(found)}")
    return found[0]


def _timed(fn: Callable[..., Any], acc: dict[str, float], label: str) -> Callable[..., Any]:
    clock = time.perf_counter

    def wrapper(*args: Any, **kwargs: Any) -> Any:
        t0 = clock()
        try:
            return fn(*args, **kwargs)
        finally:
            acc[label] += clock() - t0

    return wrapper


def breakdown(f: Fmu, u: Callable[[int], float]) -> dict[str, float]:
    """Inclusive us per step of each of PARTS, from one instrumented loop of the plate."""
    fmu = f.instance()
    patched: list[tuple[Any, str, Any]] = []
    acc = {label: 0.0 for label, _, _ in PARTS}
    try:
        slave = _live_slave("DamagedCompositePlate")
        sim = slave._sim
        mod = sys.modules[type(sim).__module__]
        owners = {"slave": type(slave), "sim": type(sim), "simulator": mod,
                  "dynamics": mod.dynamics, "damage": mod.damage, "aero": mod.aero}
        for label, where, names in PARTS:
            owner = owners[where]
            for name in names.split():
                if not hasattr(owner, name):  # not in this build of the FMU: reported as -
                    acc[label] = math.nan
                    continue
                # a class attribute defined on the class itself is restored; one inherited
                # from a base class (GuardedSlave.do_step) is shadowed, then deleted
                own = owner.__dict__.get(name) if isinstance(owner, type) else \
                    getattr(owner, name)
                patched.append((owner, name, own))
                setattr(owner, name, _timed(getattr(owner, name), acc, label))
        step_loop(fmu, f.vr("q_inf"), f.vr("tip_displacement"), u, n_warm=N_WARM,
                  n_steps=0)
        for label in acc:
            acc[label] = 0.0
        t0 = time.perf_counter()
        step_loop(fmu, f.vr("q_inf"), f.vr("tip_displacement"), u, n_warm=0,
                  n_steps=N_STEPS, t_start=sum([DT] * N_WARM))  # as step_loop adds up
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


def best_breakdown(f: Fmu, u: Callable[[int], float]) -> dict[str, float]:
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
    return {"fmu": fmu_path.name, "cycles": n_cycles, "params": params,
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
    parser.add_argument("--memory-child", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.memory_child is not None:
        print(json.dumps(memory_child(args.memory_child, args.cycles)))
        return

    # before any FMU is loaded: its bundled aerodamage would shadow the installed one
    cost = flutter_refresh_cost()
    plate_path = ensure_plate_fmu(rebuild=args.rebuild)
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
        print(f"plate FMU: {plate_path.relative_to(ROOT)} (built {built}, guid "
              f"{plate.md.guid}), start values (mesh {mesh}, "
              f"q_inf = {q18:.1f} Pa i.e. lambda_bar = 18, built-in paper gust on, damage "
              f"update every {float(md['flutter_update_interval'].start):g} s); empty FMU "
              f"built with pythonfmu's FmuBuilder")
        print(f"loop: setReal(input), doStep(t, {DT}), getReal(output); {N_STEPS} steps "
              f"after {N_WARM} warm-up steps; best of {REPEAT} fresh instances")
        e_const = best_loop(empty, "u", "y", q_constant(1.0))
        e_ramp = best_loop(empty, "u", "y", q_ramp(1.0))
        p_const = best_loop(plate, "q_inf", "tip_displacement", q_constant(q18))
        p_ramp = best_loop(plate, "q_inf", "tip_displacement", q_ramp(q18))
        print()
        print("| loop (us per step) | empty FMU mean / median | plate FMU mean / median | "
              "ratio of means | target <= 3x |")
        print("|---|---|---|---|---|")
        for name, e, p in (("q_inf constant", e_const, p_const),
                           ("q_inf ramp 50-100 % (re-discretise every step)", e_ramp, p_ramp)):
            ratio = p["mean"] / e["mean"]
            print(f"| {name} | {e['mean']:.1f} / {e['median']:.1f} | {p['mean']:.0f} / "
                  f"{p['median']:.0f} | {ratio:.0f}x | {verdict(ratio <= STEP_TARGET)} |")
        sys.stdout.flush()
        results: dict[str, Any] = {
            "step_ratio_const": p_const["mean"] / e_const["mean"],
            "step_ratio_ramp": p_ramp["mean"] / e_ramp["mean"],
            "step_us_const": p_const["mean"], "step_us_ramp": p_ramp["mean"],
            "empty_us_const": e_const["mean"], "empty_us_ramp": e_ramp["mean"]}
        if not args.no_breakdown:
            print_breakdown(best_breakdown(plate, q_constant(q18)),
                            best_breakdown(plate, q_ramp(q18)), e_const, e_ramp)
        if not args.no_memory:
            e_mem = run_memory(empty_path, args.cycles)
            p_mem = run_memory(plate_path, args.cycles)
            print_memory(e_mem, p_mem, args.cycles)
            results.update(mem_cycles=args.cycles, mem_growth_mb=p_mem["growth_mb"],
                           mem_growth_trim_mb=p_mem["growth_after_trim_mb"],
                           mem_growth_empty_mb=e_mem["growth_mb"],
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
    print("| part | q_inf constant | q_inf ramp |")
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


if __name__ == "__main__":
    main()
