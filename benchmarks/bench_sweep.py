"""Sweep benchmark (issue: "sweep throughput with 1 and 2 workers", "peak memory").

Run:  .venv/bin/python benchmarks/bench_sweep.py        (prints a markdown table)

What it measures: ``aerodamage.frontends.sweep.run_sweep`` of one modest sweep of
``paper-cantilever`` with the library backend -- lambda_bar 19.8..20.3 (4 values) x 4
material samples (E2 and k scattered, cv 5 % and 20 %, seed 0) = 16 points, each
``flutter_summary`` + cycle-jump ``evolve`` up to 1e5 cycles; the CLI equivalent is

    aerodamage sweep paper-cantilever --lambda 19.8:20.3:4 --samples 4 \\
        --scatter E2=5%,k=20% --max-cycles 1e5 --workers N --out FILE.csv

in three configurations, each run twice (every run into a fresh CSV in a temporary
folder; the faster run is reported, the machine may be shared):

1. serially in this process (``n_workers=0``, no Dask), after one warm-up point;
2. on a warm ``aerodamage.frontends.sweep.local_cluster(1)`` (1 worker process, 1 thread), passed to
   ``run_sweep`` as ``client=``; warm = every worker has run one warm-up point (imports,
   first solves) through ``Client.run`` before the clock starts. The cluster (started once
   for both runs) reports its start-up time separately;
3. the same with ``local_cluster(2)``.

Throughput = points computed / ``run_sweep``'s wall time (``SweepSummary.throughput``);
"busy" = sum of the points' own ``wall_time_s`` / wall time (how many workers were kept
busy); worker CPU = CPU seconds of the computing processes over the run and steal = the
hypervisor's steal time (both to tell a slow run from a contended machine). The rows'
physics columns are compared between all runs (they must agree).
Peak memory: ``getrusage(RUSAGE_SELF).ru_maxrss`` of each worker, asked through
``Client.run`` before the cluster closes, and of this process (which ran the serial sweep
and the scheduler). Ends with ``RESULT key=value`` lines for ``run_all.py``.

Targets: none in the issue; throughput and memory are reported.
"""

from __future__ import annotations

import math
import os
import resource
import tempfile
import time
from pathlib import Path
from typing import Any

from benchlib import report_peak_rss, result

from aerodamage.case.loader import load_case
from aerodamage.frontends import sweep

CASE = "paper-cantilever"
LAMBDAS = [19.8 + 0.5 * i / 3 for i in range(4)]  # 19.8:20.3:4 (numpy only after aerodamage)
SAMPLES = 4
SCATTER = {"E2": 0.05, "k": 0.20}
SEED = 0
MAX_CYCLES = 1e5
WORKERS = (1, 2)
REPEAT = 2  # runs per configuration; the fastest is reported (the machine may be shared)
#: columns that must agree between runs (the physics; not wall time, host or pid)
CHECK = ("key", "failed", "cycles_to_failure", "cycles", "lambda_fl", "error")


def _peak_rss_kib() -> int:
    """Run on a worker through Client.run: its peak RSS [KiB]."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss


def _cpu_s() -> float:
    """CPU seconds (user + system) of the calling process (also run on workers)."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _stat() -> tuple[int, int]:
    """(steal, total) jiffies of all CPUs from /proc/stat ((0, 0) if unreadable)."""
    try:
        with open("/proc/stat", encoding="ascii") as fh:
            fields = [int(v) for v in fh.readline().split()[1:]]
    except (OSError, ValueError):
        return 0, 0
    return (fields[7] if len(fields) > 7 else 0), sum(fields[:8])


def _warm_point(case: Any) -> sweep.SweepPoint:
    """A point outside the measured set (nominal material, lambda_bar 20, fails in ~200
    cycles): imports and first solves."""
    return sweep.points(case, [20.0], max_cycles=MAX_CYCLES)[0]


def _signature(rows: list[dict[str, Any]]) -> list[tuple[Any, ...]]:
    def norm(v: Any) -> Any:
        return round(v, 6) if isinstance(v, float) and math.isfinite(v) else v

    return sorted(tuple(norm(r.get(c)) for c in CHECK) for r in rows)


def _measure(pts: list[sweep.SweepPoint], out: Path, client: Any) -> dict[str, Any]:
    """One timed run_sweep of ``pts`` into the fresh file ``out`` (serially without a
    client), with the CPU time of whoever computed and the machine's steal time."""
    cpu0 = client.run(_cpu_s) if client is not None else {"self": _cpu_s()}
    steal0, total0 = _stat()
    if client is None:
        summary = sweep.run_sweep(pts, out, n_workers=0)
    else:
        summary = sweep.run_sweep(pts, out, client=client)
    steal1, total1 = _stat()
    cpu1 = client.run(_cpu_s) if client is not None else {"self": _cpu_s()}
    rows = sweep.read_results(out)
    return {"summary": summary, "rows": rows,
            "busy": sum(r["wall_time_s"] for r in rows) / summary.elapsed_s,
            "cpu_s": sum(cpu1[k] - cpu0[k] for k in cpu1),
            "steal": (steal1 - steal0) / (total1 - total0) if total1 > total0 else math.nan}


def run_config(pts: list[sweep.SweepPoint], folder: Path, n_workers: int,
               warm: sweep.SweepPoint) -> dict[str, Any]:
    """REPEAT sweeps of ``pts``: serially (0 workers) or on one warm LocalCluster; the
    fastest run's measurements, the other runs' wall times and the workers' peak RSS."""
    info: dict[str, Any] = {"workers": n_workers, "startup_s": math.nan,
                            "worker_rss_mb": []}
    runs = []
    if n_workers == 0:
        sweep.run_point(warm)
        for k in range(REPEAT):
            runs.append(_measure(pts, folder / f"sweep-serial-{k}.csv", None))
    else:
        from distributed import Client

        t0 = time.perf_counter()
        cluster = sweep.local_cluster(n_workers)
        client = Client(cluster)
        try:
            client.wait_for_workers(n_workers)
            info["startup_s"] = time.perf_counter() - t0
            client.run(sweep.run_point, warm)
            for k in range(REPEAT):
                runs.append(_measure(pts, folder / f"sweep-{n_workers}w-{k}.csv", client))
            info["worker_rss_mb"] = sorted(v / 1024 for v in client.run(_peak_rss_kib).values())
        finally:
            client.close()
            cluster.close()
    best = min(runs, key=lambda r: r["summary"].elapsed_s)
    info.update(best, walls=[r["summary"].elapsed_s for r in runs], all_rows=[r["rows"]
                                                                             for r in runs])
    return info


def main() -> None:
    case = load_case(CASE)
    pts = sweep.points(case, LAMBDAS, samples=SAMPLES, scatter=SCATTER, seed=SEED,
                       max_cycles=MAX_CYCLES)
    warm = _warm_point(case)
    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    runs = []
    with tempfile.TemporaryDirectory(prefix="bench_sweep_") as tmp:
        for n in (0, *WORKERS):
            runs.append(run_config(pts, Path(tmp), n, warm))
    rows0 = runs[0]["rows"]
    n_failed = sum(bool(r["failed"]) for r in rows0)
    n_err = sum(bool(r["error"]) for r in rows0)
    ref = _signature(rows0)
    agree = all(_signature(rows) == ref for r in runs for rows in r["all_rows"])
    scatter = ", ".join(f"{k} cv {v:.0%}" for k, v in SCATTER.items())
    print(f"{CASE}: {len(pts)} points = lambda_bar {', '.join(f'{v:.4g}' for v in LAMBDAS)} "
          f"x {SAMPLES} material samples ({scatter}, seed {SEED}); cycle-jump evolve up to "
          f"{MAX_CYCLES:.0e} cycles; {n_failed} points fail, {len(pts) - n_failed} run out, "
          f"{n_err} error rows; rows identical across all runs: "
          f"{'yes' if agree else '**no**'}; load average at start {load}")
    print(f"each configuration run {REPEAT} times (the cluster started once, warm); the "
          f"fastest run reported (all wall times listed); worker CPU = CPU seconds of the "
          f"processes that computed (this one when serial); steal = the hypervisor's steal "
          f"time over the run (/proc/stat, all CPUs)")
    print()
    print("| run | workers | cluster start-up [s] | sweep wall [s] (all runs) | "
          "throughput [points/s] | speed-up vs serial | busy (point times / wall) | "
          "worker CPU [s] | steal | peak RSS per worker [MB] |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    base = runs[0]["summary"].throughput
    for r in runs:
        s = r["summary"]
        label = "serial, in process" if r["workers"] == 0 else "warm LocalCluster"
        start = "-" if math.isnan(r["startup_s"]) else f"{r['startup_s']:.1f}"
        rss = " / ".join(f"{v:.0f}" for v in r["worker_rss_mb"]) or "- (this process)"
        walls = ", ".join(f"{w:.1f}" for w in r["walls"])
        steal = "-" if math.isnan(r["steal"]) else f"{r['steal']:.1%}"
        print(f"| {label} | {r['workers']} | {start} | {s.elapsed_s:.1f} ({walls}) | "
              f"{s.throughput:.3g} | {s.throughput / base:.2f}x | {r['busy']:.2f} | "
              f"{r['cpu_s']:.1f} | {steal} | {rss} |")
    print()
    by_n = {r["workers"]: r for r in runs}
    values: dict[str, Any] = {"sweep_points": len(pts), "sweep_rows_agree": int(agree)}
    for n, r in by_n.items():
        tag = "serial" if n == 0 else f"{n}w"
        values[f"sweep_{tag}_pps"] = r["summary"].throughput
        values[f"sweep_{tag}_s"] = r["summary"].elapsed_s
        values[f"sweep_{tag}_speedup"] = r["summary"].throughput / base
        if n:
            values[f"sweep_{tag}_startup_s"] = r["startup_s"]
            values[f"sweep_{tag}_worker_rss_mb"] = max(r["worker_rss_mb"], default=math.nan)
    values["sweep_worker_peak_rss_mb"] = max(
        (v for r in runs for v in r["worker_rss_mb"]), default=math.nan)
    result(**values)
    report_peak_rss()


if __name__ == "__main__":
    main()
