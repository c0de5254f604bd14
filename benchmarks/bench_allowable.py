"""Design-allowable benchmarks (issue 11: "benchmarks for ``allowable`` (target: < 60 s for one
case on 2 cores)").

Run:  .venv/bin/python benchmarks/bench_allowable.py        (prints markdown tables, ~2 min)

What it measures (wall time, single-threaded BLAS, on this 2-core machine):

1. ``allowable(build_plant(case, case.mesh.n_modes_dynamics), 1e5)`` for
   ``paper-cantilever``: the largest operating λ̄ whose cycles to failure (any failure mode)
   reach a required life of 10⁵ load cycles, to 0.1 % -- what ``aerodamage allowable
   paper-cantilever --life 1e5`` computes (one trial at a time, bisection; plant build +
   search, the CLI adds the interpreter start). Target: < 60 s. The same search on 2
   worker processes (``workers=2``: two trials at a time, trisection) is reported.
2. the floor: one evolution at the answer up to the life (a survivor, the most expensive
   kind of trial), measured right after the searches so that all see the same machine load;
   each search's cost in units of it ("trial-equivalents") is a load-independent figure of
   merit.
3. the allowables of 4 material samples (E2 cv 5 %, k cv 20 %, seed 0) at a life of 10⁴
   cycles through the sweep on a LocalCluster of 2 worker processes (one per core): wall
   time including the cluster start-up, and the B-basis value of the 4 allowables
   (reported, no target).

Ends with ``RESULT key=value`` lines for ``run_all.py``.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path
from typing import Any

from benchlib import report_peak_rss, result

# importing aerodamage first sets single-threaded BLAS (see aerodamage/__init__.py)
from aerodamage.analysis.allowable import allowable
from aerodamage.analysis.evolution import evolve
from aerodamage.case.loader import load_case
from aerodamage.frontends import sweep
from aerodamage.model.plant import build_plant

CASE = "paper-cantilever"
LIFE = 1e5
TARGET_S = 60.0
SCATTER = {"E2": 0.05, "k": 0.20}
SCATTER_SAMPLES = 4
SCATTER_LIFE = 1e4
WORKERS = 2


def timed(fn: Any, *args: Any, **kwargs: Any) -> tuple[Any, float]:
    t0 = time.perf_counter()
    out = fn(*args, **kwargs)
    return out, time.perf_counter() - t0


def main() -> None:
    case = load_case(CASE)
    load0 = os.getloadavg()[0]

    # ----------------------------------------------------------- 1. one case, one life
    plant, t_build = timed(build_plant, case, case.mesh.n_modes_dynamics)
    res, t_search = timed(allowable, plant, LIFE)
    par, t_par = timed(allowable, plant, LIFE, workers=2)
    total = t_build + t_search
    ok = total < TARGET_S
    lam = res.lam_allowable
    # ----------------------------------------------------------- 2. the floor
    floor, t_floor = timed(evolve, plant, lam, max_cycles=LIFE)
    n_fail = sum(t.failed for t in res.trials)
    rounds = (len(par.trials) + 1) // 2
    print(f"{CASE}: required life {LIFE:.0e} cycles; load average at start {load0:.2f}")
    print()
    print("| quantity | value |")
    print("|---|---|")
    print(f"| allowable lambda_bar (to {res.rtol:.1%}) | {lam:.5g} (q_inf = "
          f"{res.q_allowable_pa:.6g} Pa, flutter margin {res.flutter_margin:.2%} of "
          f"lambda_FL = {res.lam_fl:.4g}) |")
    print(f"| failing end of the bracket | lambda_bar = {res.lam_fail:.5g}: "
          f"{res.failure_mode} after {res.cycles_at_fail:.4g} cycles |")
    print(f"| trials (evolutions) | {len(res.trials)} ({n_fail} failing, "
          f"{len(res.trials) - n_fail} surviving the life) |")
    print(f"| wall time, plant build + search | {t_build:.2f} + {t_search:.1f} = "
          f"{total:.1f} s (target < {TARGET_S:.0f} s: {'met' if ok else '**missed**'}) |")
    print(f"| the same on 2 worker processes (trisection) | {t_par:.1f} s, {len(par.trials)} "
          f"trials in about {rounds} rounds, allowable {par.lam_allowable:.5g} "
          f"({par.lam_allowable / lam - 1.0:+.2e} relative); speed-up "
          f"{t_search / t_par:.2f}x |")
    print(f"| floor: one evolution at the answer to the life | {t_floor:.1f} s "
          f"({'fails' if floor.failed else 'survives'}, {floor.n_evaluations} periods) |")
    print(f"| search / floor, one process / 2 processes | {t_search / t_floor:.1f} / "
          f"{t_par / t_floor:.1f} trial-equivalents |")
    print()
    print("Trials of the search, in order:")
    print()
    print("| trial | lambda_bar | outcome |")
    print("|---|---|---|")
    for i, t in enumerate(res.trials, 1):
        what = (f"{t.failure_mode} after {t.cycles_to_failure:.4g} cycles" if t.failed
                else f"survives {LIFE:.0e} cycles")
        print(f"| {i} | {t.lam:.5f} | {what} |")
    print()

    # ----------------------------------------------------------- 3. material scatter
    pts = sweep.allowable_points(case, SCATTER_LIFE, SCATTER_SAMPLES, SCATTER, seed=0)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "allow.csv"
        summary, t_scatter = timed(sweep.run_sweep, pts, out, n_workers=WORKERS,
                                   task=sweep.run_allowable, columns=sweep.ALLOWABLE_COLUMNS)
        rows = sweep.read_results(out, sweep.ALLOWABLE_COLUMNS)
    stats = sweep.allowable_statistics(rows)
    busy = sum(float(r["wall_time_s"]) for r in rows)
    b = stats.lam
    print(f"Material scatter: {SCATTER_SAMPLES} samples (E2 cv 5%, k cv 20%, seed 0), life "
          f"{SCATTER_LIFE:.0e} cycles, LocalCluster of {WORKERS} workers")
    print()
    print("| quantity | value |")
    print("|---|---|")
    print(f"| wall time (cluster start-up included) | {t_scatter:.1f} s; samples' own times "
          f"sum to {busy:.1f} s ({busy / t_scatter:.2f} busy workers) |")
    print(f"| samples computed / with errors / lost | {summary.computed} / "
          f"{summary.error_rows} / {summary.lost} |")
    print(f"| allowable lambda_bar of the samples | "
          f"{', '.join(f'{v:.4f}' for v in stats.lam_values)} |")
    if b is not None:
        print(f"| normal B-basis (n = {b.n}, k_B = {b.k_b:.3f}) | {b.value:.4f} (mean "
              f"{b.mean:.4f}, s {b.std:.4f}) |")
    print()
    result(allowable_s=total, allowable_trials=len(res.trials), allowable_lambda=lam,
           allowable_2p_s=t_build + t_par, allowable_2p_trials=len(par.trials),
           allowable_2p_speedup=t_search / t_par,
           allowable_floor_s=t_floor, allowable_floor_ratio=t_search / t_floor,
           allowable_scatter_s=t_scatter, allowable_scatter_samples=SCATTER_SAMPLES,
           allowable_scatter_busy=busy / t_scatter,
           allowable_b_basis=None if b is None else b.value)
    report_peak_rss()


if __name__ == "__main__":
    main()
