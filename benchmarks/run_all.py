"""Run every benchmark, print one summary table and append it to benchmarks/RESULTS.md.

Run:  .venv/bin/python benchmarks/run_all.py                (all five, ~7 min)
      .venv/bin/python benchmarks/run_all.py --only bench_evolve.py --dry-run

Runs ``bench_flutter.py``, ``bench_evolve.py``, ``bench_fmu.py``, ``bench_sweep.py`` and
``bench_allowable.py`` one after the other, each as a subprocess of this interpreter (so
that each starts cold and they do not share caches), and captures their output. Each
benchmark ends its output with ``RESULT key=value`` lines (``benchlib.result``): its
headline numbers and its peak memory (``getrusage`` ``ru_maxrss`` of the benchmark process
and of its largest child process; for the sweep also of its Dask workers). From these,
run_all prints ONE summary table -- one row per headline quantity (lambda_FL time, CLI time,
flutter scaling exponents, FMU step cost ratios, FMU memory growth, evolve wall time, direct
vs cycle-jump speed-up, sweep throughput, allowable search time, peak RSS of each
benchmark) with its target and "met" / "**missed**" (or "reported" where the issue sets no
target) -- and appends it, with a description of the machine (date, ``uname -a``, CPU model
from /proc/cpuinfo, core count, total memory, load average, Python / numpy / scipy / FMPy /
pythonfmu / dask versions) and the verbatim output of every benchmark (without its RESULT
lines), to ``benchmarks/RESULTS.md`` under a dated heading. The targets are those of the
benchmarks' docstrings (repeated in ``TARGETS``).
Exit status: 1 if any benchmark failed (its stderr is recorded), else 0.
"""

from __future__ import annotations

import argparse
import datetime as dt
import math
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable
from importlib import metadata
from pathlib import Path

from benchlib import as_float, parse, strip

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
RESULTS = HERE / "RESULTS.md"
BENCHMARKS = ("bench_flutter.py", "bench_evolve.py", "bench_fmu.py", "bench_sweep.py",
              "bench_allowable.py")
#: arguments of each benchmark: the FMU benchmark rebuilds models/ from the sources first, so
#: that it never measures an FMU left over from an older build
ARGS: dict[str, tuple[str, ...]] = {"bench_fmu.py": ("--rebuild",)}
#: the issue's targets (also in the benchmarks' docstrings)
TARGETS = {"lambda_fl_ms": 20.0, "cli_s": 0.5, "step_ratio": 3.0, "sine_over_held": 1.5,
           "mem_growth_mb": 20.0, "reset_growth_mb": 5.0, "evolve18_s": 60.0,
           "allowable_s": 60.0}
TIMEOUT_S = 3600
HEADER = """# Benchmark results

Appended by `benchmarks/run_all.py`, newest last. Each section records the machine, a summary
table (one row per headline quantity, its target and met / missed) and the verbatim output of
every benchmark; the targets are in the scripts' docstrings.
"""


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            for line in fh:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _mem_total() -> str:
    try:
        with open("/proc/meminfo", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("MemTotal:"):
                    return f"{int(line.split()[1]) / 1024**2:.1f} GiB"
    except OSError:
        pass
    return "unknown"


def _version(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "not installed"


def _uname() -> str:
    try:
        return subprocess.run(["uname", "-a"], capture_output=True, text=True, check=True,
                              timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return " ".join(platform.uname())


def machine() -> str:
    """Markdown bullet list describing this machine and the software versions."""
    now = dt.datetime.now().astimezone()
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    blas = ", ".join(f"{k}={os.environ[k]}" for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS")
                     if k in os.environ) or "not set (aerodamage sets 1 on import)"
    return "\n".join([
        f"- date: {now.isoformat(timespec='seconds')}",
        f"- `uname -a`: `{_uname()}`",
        f"- CPU: {_cpu_model()}; {os.cpu_count()} cores ({usable} usable by this process)",
        f"- memory: {_mem_total()}",
        f"- load average (1, 5, 15 min) at start: {load}",
        f"- Python {platform.python_version()} ({sys.executable}); numpy "
        f"{_version('numpy')}; scipy {_version('scipy')}; FMPy {_version('fmpy')}; pythonfmu "
        f"{_version('pythonfmu')}; dask {_version('dask')}; distributed "
        f"{_version('distributed')}",
        f"- BLAS threads: {blas}",
    ])


def as_markdown(text: str) -> str:
    """The benchmark's output with a blank line between consecutive non-empty lines unless
    both are table rows (markdown would join plain lines into one paragraph, or read a
    line right after a table as one more row)."""
    lines = text.rstrip().splitlines()
    out: list[str] = []
    for i, line in enumerate(lines):
        out.append(line)
        nxt = lines[i + 1] if i + 1 < len(lines) else ""
        if line.strip() and nxt.strip() and not (line.startswith("|") and nxt.startswith("|")):
            out.append("")
    return "\n".join(out)


def run(name: str) -> tuple[int, float, str, str]:
    """Run one benchmark; (exit status, wall seconds, stdout, stderr)."""
    t0 = time.perf_counter()
    try:
        res = subprocess.run([sys.executable, str(HERE / name), *ARGS.get(name, ())],
                             capture_output=True, text=True,
                             cwd=ROOT, timeout=TIMEOUT_S, check=False)
        code, out, err = res.returncode, res.stdout, res.stderr
    except subprocess.TimeoutExpired as exc:
        out = exc.stdout.decode() if isinstance(exc.stdout, bytes) else (exc.stdout or "")
        code, err = -1, f"timed out after {TIMEOUT_S} s"
    return code, time.perf_counter() - t0, out, err


Row = tuple[str, str, str, str]


def summary_rows(results: dict[str, dict[str, str]]) -> list[Row]:
    """The summary table's rows (quantity, measured, target, status) from the benchmarks'
    RESULT values; rows of benchmarks that were not run are left out."""
    rows: list[Row] = []

    def add(bench: str, quantity: str, key: str, fmt: Callable[[float], str],
            target: str = "", ok: Callable[[float], bool] | None = None) -> None:
        if bench not in results:
            return
        v = as_float(results[bench].get(key))
        if math.isnan(v):
            rows.append((quantity, "-", target or "-", "not measured"))
            return
        status = "reported (no target)" if ok is None else ("met" if ok(v) else "**missed**")
        rows.append((quantity, fmt(v), target or "-", status))

    def get(bench: str, key: str) -> float:
        return as_float(results.get(bench, {}).get(key))

    fl, ev, fm, sw, al = BENCHMARKS
    t = TARGETS
    add(fl, "lambda_FL of paper-cantilever, assembled (best of 7)", "lambda_fl_ms",
        lambda v: f"{v:.1f} ms", f"< {t['lambda_fl_ms']:g} ms", lambda v: v < t["lambda_fl_ms"])
    add(fl, "CLI `aerodamage flutter paper-cantilever --json`, less interpreter start",
        "cli_s", lambda v: f"{v:.3f} s", f"< {t['cli_s']:g} s", lambda v: v < t["cli_s"])
    span = f"dof {get(fl, 'dof_min'):.0f}-{get(fl, 'dof_max'):.0f}"
    add(fl, f"flutter solve time ~ dof^p (assemble + modal basis + lambda_CR), {span}",
        "exp_solve", lambda v: f"p = {v:.2f} (3 largest meshes: "
                               f"{get(fl, 'exp_solve_large'):.2f})")
    for key, what in (("exp_assemble", "assembly"), ("exp_modal", "modal basis (40 modes)"),
                      ("exp_cr", "lambda_CR (40-mode reduced system)")):
        add(fl, f"· scaling exponent, {what}", key, lambda v: f"p = {v:.2f}")
    add(fm, "FMU step cost / same-interface empty pythonfmu FMU, start values",
        "step_ratio_const", lambda v: f"{v:.1f}x ({get(fm, 'step_us_const'):.0f} vs "
                                      f"{get(fm, 'empty_us_const'):.1f} us)",
        f"<= {t['step_ratio']:g}x", lambda v: v <= t["step_ratio"])
    add(fm, "FMU step cost, q_inf changing every step / held-q step", "step_sine_over_held",
        lambda v: f"{v:.2f}x ({get(fm, 'step_us_sine'):.0f} us, "
                  f"{get(fm, 'step_ratio_sine'):.1f}x the floor)",
        f"<= {t['sine_over_held']:g}x", lambda v: v <= t["sine_over_held"])
    add(fm, "FMU step cost, multi-threaded BLAS host / single-threaded, start values",
        "step_mt_over_st", lambda v: f"{v:.2f}x ({get(fm, 'step_us_mt_const'):.0f} us, "
                                     f"{get(fm, 'mt_blas_threads'):.0f} BLAS threads)",
        "<= 1.1x (noise)", lambda v: v <= 1.1)
    cycles = get(fm, "mem_cycles")
    mesh = " (small mesh)" if get(fm, "mem_small_mesh") == 1 else ""
    add(fm, f"RSS growth over {cycles:.0f} plate-FMU instantiate/free cycles{mesh}",
        "mem_growth_mb", lambda v: f"{v:.1f} MB ({get(fm, 'mem_growth_trim_mb'):.1f} MB after "
                                   f"gc + malloc_trim; empty FMU "
                                   f"{get(fm, 'mem_growth_empty_mb'):.1f} MB)",
        f"< {t['mem_growth_mb']:g} MB", lambda v: v < t["mem_growth_mb"])
    add(fm, f"RSS growth over {cycles:.0f} fmi2Reset cycles of one plate instance{mesh}",
        "mem_reset_growth_mb", lambda v: f"{v:.1f} MB", f"flat (< {t['reset_growth_mb']:g} MB)",
        lambda v: v < t["reset_growth_mb"])
    end = ("fails" if get(ev, "evolve18_failed") == 1 else
           f"no failure by {get(ev, 'evolve18_cycles'):.3g} cycles")
    add(ev, "evolve lambda_bar = 18, cycle-jump, plant build + evolve", "evolve18_s",
        lambda v: f"{v:.1f} s ({end})", f"< {t['evolve18_s']:g} s",
        lambda v: v < t["evolve18_s"])
    est = " (estimate)" if get(ev, "speedup_unscaled_estimate") == 1 else ""
    add(ev, "direct vs cycle-jump speed-up, lambda_bar = 19.8, 12 modes, unscaled law",
        "speedup_unscaled", lambda v: f"{v:.1f}x{est}")
    add(ev, "direct vs cycle-jump speed-up, lambda_bar = 18 to the cycle limit",
        "speedup18_estimate", lambda v: f"~{v:.2g}x (estimate)")
    n_pts = f"{get(sw, 'sweep_points'):.0f} points"
    add(sw, f"sweep throughput, serial in process ({n_pts})", "sweep_serial_pps",
        lambda v: f"{v:.2f} points/s")
    add(sw, "sweep throughput, warm LocalCluster, 1 worker", "sweep_1w_pps",
        lambda v: f"{v:.2f} points/s ({get(sw, 'sweep_1w_speedup'):.2f}x serial)")
    add(sw, "sweep throughput, warm LocalCluster, 2 workers", "sweep_2w_pps",
        lambda v: f"{v:.2f} points/s ({v / get(sw, 'sweep_1w_pps'):.2f}x 1 worker)")
    add(al, "allowable paper-cantilever --life 1e5 (plant build + search, one process)",
        "allowable_s", lambda v: f"{v:.1f} s ({get(al, 'allowable_trials'):.0f} evolutions, "
                                 f"{get(al, 'allowable_floor_ratio'):.1f}x one surviving "
                                 f"evolution of {get(al, 'allowable_floor_s'):.1f} s; 2 "
                                 f"processes {get(al, 'allowable_2p_s'):.1f} s)",
        f"< {t['allowable_s']:g} s", lambda v: v < t["allowable_s"])
    add(al, f"allowables of {get(al, 'allowable_scatter_samples'):.0f} material samples, "
            "life 1e4, 2-worker LocalCluster", "allowable_scatter_s",
        lambda v: f"{v:.1f} s ({get(al, 'allowable_scatter_busy'):.2f} busy workers)")
    for bench in BENCHMARKS:
        child = get(bench, "peak_rss_children_mb")
        if bench == sw:
            extra = f"largest worker {get(sw, 'sweep_worker_peak_rss_mb'):.0f} MB"
        elif child >= 1:
            extra = f"largest child process {child:.0f} MB"
        else:
            extra = "no child processes"
        add(bench, f"peak RSS (ru_maxrss), {bench}", "peak_rss_mb",
            lambda v, extra=extra: f"{v:.0f} MB ({extra})")
    return rows


def summary_table(rows: list[Row]) -> str:
    """The summary rows as a markdown table."""
    lines = ["| quantity | measured | target | status |", "|---|---|---|---|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--only", action="append", choices=BENCHMARKS,
                        help="run only this benchmark (repeatable)")
    parser.add_argument("--dry-run", action="store_true",
                        help="print the section instead of appending it to RESULTS.md")
    args = parser.parse_args()
    started = dt.datetime.now().astimezone()
    head = [f"## {started:%Y-%m-%d %H:%M %Z} — run_all.py", "", machine(), ""]
    parts: list[str] = []
    results: dict[str, dict[str, str]] = {}
    statuses: list[str] = []
    failed = False
    for name in args.only or BENCHMARKS:
        print(f"running {name} ...", file=sys.stderr, flush=True)
        code, wall, out, err = run(name)
        failed |= code != 0
        results[name] = parse(out)
        statuses.append(f"{name} {'ok' if code == 0 else f'**exit status {code}**'} "
                        f"({wall:.0f} s)")
        text = strip(out)
        print(text, end="" if text.endswith("\n") else "\n", flush=True)
        parts += [f"### {name} (exit status {code}, {wall:.0f} s)", "", as_markdown(text), ""]
        if err.strip():
            print(err, file=sys.stderr)
            tail = "\n".join(err.rstrip().splitlines()[-40:])
            parts += ["stderr (last 40 lines):", "", "```text", tail, "```", ""]
    table = summary_table(summary_rows(results))
    print()
    print("Summary:")
    print()
    print(table)
    print()
    print("; ".join(statuses))
    summary = ["### Summary", "",
               "One row per headline quantity, from the benchmarks' outputs below (targets "
               "from the issue and the benchmarks' docstrings).", "", table, "",
               "; ".join(statuses), ""]
    section = "\n".join(head + summary + parts) + "\n"
    if args.dry_run:
        print(section)
    else:
        new = not RESULTS.is_file()
        with RESULTS.open("a", encoding="utf-8") as fh:
            if new:
                fh.write(HEADER + "\n")
            fh.write(section)
        print(f"appended to {RESULTS}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
