"""Damage-evolution benchmarks (issue: "cycles to failure at lambda_bar = 18 for
paper-cantilever with cycle-jump in under 60 s on this 2-core machine; direct vs cycle-jump
speed-up reported").

Run:  .venv/bin/python benchmarks/bench_evolve.py        (prints markdown tables)

What it measures (wall time, one run each, single-threaded BLAS):

1. ``evolve(build_plant(case, case.mesh.n_modes_dynamics), 18.0)`` for ``paper-cantilever``
   (cycle-jump, up to the default 1e8 cycles). In this model lambda_bar = 18 never reaches
   flutter (the flutter boundary drops from 20.4 to about 19.5 as the damage grows, then
   recovers); with the default [failure] criteria it fails by the characteristic damage
   state (issue 11), so the run ends there; the table names the mode and gives the lowest
   lambda_FL. The same at lambda_bar = 19.9, which fails by flutter.
2. direct vs cycle-jump on the failing case of ``tests/test_evolution.py``: lambda_bar = 19.8,
   ``law = case.damage_law.scaled(2.0)``, 12 modes; cycles to failure of both, their relative
   difference, wall times and the speed-up. Then the same at the unscaled law, run directly
   if the projected direct time is under 2 minutes, else estimated from the per-cycle cost.
3. an *estimate* of the direct method at lambda_bar = 18 up to 1e8 cycles (per-cycle cost of a
   short direct run on the 16-mode plant times 1e8).

Targets: lambda_bar = 18 with cycle-jump in < 60 s (to its failure, or to the 1e8-cycle
limit when the material modes are off); the direct vs cycle-jump speed-up is reported (no target).
Ends with ``RESULT key=value`` lines for ``run_all.py``.
"""

from __future__ import annotations

import time
from typing import Any

from benchlib import report_peak_rss, result

from aerodamage.analysis.evolution import evolve

# importing aerodamage first sets single-threaded BLAS (see aerodamage/__init__.py)
from aerodamage.case.loader import load_case
from aerodamage.model.plant import build_plant

CASE = "paper-cantilever"
TARGET_S = 60.0
DIRECT_BUDGET_S = 120.0
N_DIRECT_SAMPLE = 300  # cycles of the short direct run behind the lambda_bar = 18 estimate


def timed(fn: Any, *args: Any, **kwargs: Any) -> tuple[Any, float]:
    t0 = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - t0


def outcome(res: Any) -> str:
    if res.failed:
        return f"fails ({res.failure_mode})"
    if res.saturated:
        return "saturates (no failure)"
    return f"no failure by {res.cycles:.3g} cycles"


def lfl_summary(res: Any) -> str:
    hist = res.lambda_fl_history
    n_min, l_min = min(hist, key=lambda p: p[1])
    return (f"lambda_FL {hist[0][1]:.2f} -> min {l_min:.2f} at N = {n_min:.3g} -> "
            f"{hist[-1][1]:.2f} at N = {hist[-1][0]:.3g}")


def fmt_n(n: float | None) -> str:
    return "-" if n is None else f"{n:.1f}"


def main() -> None:
    case = load_case(CASE)
    n_dyn = case.mesh.n_modes_dynamics
    rows: list[tuple[str, ...]] = []

    # ---------------------------------------------------- 1. lambda_bar = 18 and 19.9
    plant16, t_build16 = timed(build_plant, case, n_dyn)
    runs = {}
    for lam in (18.0, 19.9):
        res, t = timed(evolve, plant16, lam)
        runs[lam] = (res, t)
        target = ""
        if lam == 18.0:
            ok = t_build16 + t < TARGET_S
            target = f"< {TARGET_S:.0f} s: {'met' if ok else '**missed**'}"
        rows.append((f"{lam:g}", str(plant16.n), "unscaled", "cycle-jump", outcome(res),
                     f"{res.cycles:.4g}", fmt_n(res.cycles_to_failure),
                     str(res.n_evaluations), f"{t_build16:.2f} + {t:.1f}", target))

    # ---------------------------------------------------- 2. direct vs cycle-jump, 19.8
    plant12, t_build12 = timed(build_plant, case, 12)
    comparisons = []
    per_cycle = 0.0
    for scale in (2.0, 1.0):
        law = case.damage_law.scaled(scale)
        jump, t_jump = timed(evolve, plant12, 19.8, law=law)
        label = f"scaled({scale:g})" if scale != 1.0 else "unscaled"
        rows.append(("19.8", "12", label, "cycle-jump", outcome(jump), f"{jump.cycles:.4g}",
                     fmt_n(jump.cycles_to_failure), str(jump.n_evaluations),
                     f"{t_build12:.2f} + {t_jump:.1f}", ""))
        estimate = False
        if scale == 2.0:
            direct, t_direct = timed(evolve, plant12, 19.8, law=law, method="direct",
                                     max_cycles=5000)
            per_cycle = t_direct / max(direct.cycles, 1.0)
        else:
            n_expect = (jump.cycles_to_failure or jump.cycles) * 1.2 + 100
            if per_cycle * n_expect <= DIRECT_BUDGET_S:
                direct, t_direct = timed(evolve, plant12, 19.8, law=law, method="direct",
                                         max_cycles=int(2 * n_expect))
            else:
                direct, t_direct, estimate = None, per_cycle * n_expect, True
        if direct is not None:
            rows.append(("19.8", "12", label, "direct", outcome(direct), f"{direct.cycles:.4g}",
                         fmt_n(direct.cycles_to_failure), str(direct.n_evaluations),
                         f"{t_build12:.2f} + {t_direct:.1f}", ""))
        comparisons.append((label, jump, t_jump, direct, t_direct, estimate))

    # ---------------------------------------------------- 3. direct estimate at 18
    sample, t_sample = timed(evolve, plant16, 18.0, method="direct",
                             max_cycles=N_DIRECT_SAMPLE)
    per_cycle16 = t_sample / sample.cycles
    res18, t18 = runs[18.0]
    est18 = per_cycle16 * res18.cycles

    # ---------------------------------------------------- tables
    print(f"{CASE}: plant build {t_build16:.2f} s ({plant16.n} modes), "
          f"{t_build12:.2f} s (12 modes); lambda_bar = 18: {lfl_summary(res18)}; "
          f"lambda_bar = 19.9: {lfl_summary(runs[19.9][0])}")
    print()
    print("| lambda_bar | modes | law | method | outcome | cycles | cycles to failure | "
          "evaluations | wall [s] (build + evolve) | target |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for row in rows:
        print("| " + " | ".join(row) + " |")
    print()
    print("| lambda_bar = 19.8, 12 modes | N_f cycle-jump | N_f direct | relative difference | "
          "t cycle-jump [s] | t direct [s] | speed-up | evaluations jump / direct |")
    print("|---|---|---|---|---|---|---|---|")
    for label, jump, t_jump, direct, t_direct, estimate in comparisons:
        nj = jump.cycles_to_failure
        if direct is not None:
            nd = direct.cycles_to_failure
            diff = f"{(nj - nd) / nd:+.2%}" if nj is not None and nd else "-"
            evals = f"{jump.n_evaluations} / {direct.n_evaluations}"
            td = f"{t_direct:.1f}"
        else:
            nd, diff, evals = None, "-", f"{jump.n_evaluations} / -"
            td = f"~{t_direct:.0f} (estimate)"
        speed = f"{t_direct / t_jump:.1f}x" + (" (estimate)" if estimate else "")
        print(f"| law {label} | {fmt_n(nj)} | {fmt_n(nd)} | {diff} | {t_jump:.1f} | {td} | "
              f"{speed} | {evals} |")
    print(f"| lambda_bar = 18, 16 modes, to {res18.cycles:.3g} cycles (estimate: "
          f"{per_cycle16 * 1e3:.1f} ms/cycle from {N_DIRECT_SAMPLE} direct cycles) | - | - | - | "
          f"{t18:.1f} | ~{est18:.3g} (~{est18 / 86400:.1f} days, estimate) | "
          f"~{est18 / t18:.2g}x (estimate) | {res18.n_evaluations} / {res18.cycles:.3g} |")
    print()
    speed = {label: (t_direct / t_jump, estimate)
             for label, _, t_jump, _, t_direct, estimate in comparisons}
    result(evolve18_s=t_build16 + t18, evolve18_cycles=res18.cycles,
           evolve18_failed=int(res18.failed), evolve199_s=t_build16 + runs[19.9][1],
           speedup_scaled2=speed["scaled(2)"][0],
           speedup_unscaled=speed["unscaled"][0],
           speedup_unscaled_estimate=int(speed["unscaled"][1]),
           speedup18_estimate=est18 / t18)
    report_peak_rss()


if __name__ == "__main__":
    main()
