"""Exit-safety benchmark of the FMU masters (issue 10: "0 aborts in 30 runs each").

Run:  .venv/bin/python benchmarks/bench_fmu_exit.py [--runs 30] [--fmu-dir DIR] [--jobs 4]

Runs the children of ``tests/test_fmu_exit.py`` (default BLAS threads, each a fresh
process exiting normally) ``--runs`` times for each of the three patterns

* ``plain``: FMPy's simulate_fmu of the plate;
* ``gust_then_plate``: the gust generator, then the plate, in one process;
* ``two_unzips``: two plate instances from two unzip folders,

once without any workaround (``none``: the abort the issue describes, for comparison) and
once with the masters' workaround (``finalize``: the binary's ``finalizePythonInterpreter``
called through a second ctypes handle after the last fmi2FreeInstance), and counts the runs
that did not exit with status 0. Without ``--fmu-dir`` the FMUs are built into a temporary
folder first. Prints a markdown table and ``RESULT key=value`` lines.

Target: 0 aborts in 30 runs of every pattern with the workaround.

Whether a run aborts depends on the heap layout (it may not abort on a given machine even
without any remedy); ``--valgrind`` adds the deterministic check: each pattern once under
valgrind without the host workaround (``none``), counting the "Invalid read" reports whose
top frame is ``finalizePythonInterpreter`` (0 with the FMUs' own release; 1 per binary with
FMUs built before it).
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))

from test_fmu_exit import PATTERNS, THIS, child_environment, run_child  # noqa: E402


def valgrind_reads(pattern: str, fmu_dir: Path) -> int:
    """Invalid reads in finalizePythonInterpreter of one ``none`` run under valgrind."""
    res = subprocess.run(["valgrind", "--error-limit=no", sys.executable, str(THIS), pattern,
                          "none", str(fmu_dir)], capture_output=True, text=True,
                         timeout=3600, env=child_environment(), check=False)
    text = res.stdout + res.stderr
    return len(re.findall(r"Invalid read[^\n]*\n[^\n]*at 0x[0-9A-Fa-f]+: "
                          r"finalizePythonInterpreter", text))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=30)
    parser.add_argument("--fmu-dir", type=Path, default=None)
    parser.add_argument("--jobs", type=int, default=4, help="children run at a time")
    parser.add_argument("--fixes", default="none,finalize")
    parser.add_argument("--valgrind", action="store_true",
                        help="also count the invalid reads under valgrind (slow)")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench_exit_") as tmp:
        fmu_dir = args.fmu_dir
        if fmu_dir is None:
            fmu_dir = Path(tmp)
            subprocess.run([sys.executable, str(ROOT / "build_fmu.py"), "--out", tmp,
                            "--no-fmutool"], check=True, capture_output=True)
        fixes = args.fixes.split(",")
        jobs = [(p, f) for p in PATTERNS for f in fixes for _ in range(args.runs)]
        with ThreadPoolExecutor(args.jobs) as pool:
            codes = list(pool.map(lambda job: run_child(job[0], job[1], fmu_dir).returncode,
                                  jobs))
        reads: list[int] = []
        if args.valgrind and shutil.which("valgrind"):
            with ThreadPoolExecutor(len(PATTERNS)) as pool:
                reads = list(pool.map(lambda p: valgrind_reads(p, fmu_dir), PATTERNS))
    print("| pattern | workaround | runs | non-zero exits | statuses |\n|---|---|---|---|---|")
    worst = 0
    for p in PATTERNS:
        for f in fixes:
            mine = [c for (pp, ff), c in zip(jobs, codes, strict=True) if (pp, ff) == (p, f)]
            bad = [c for c in mine if c != 0]
            if f != "none":
                worst = max(worst, len(bad))
            print(f"| {p} | {f} | {len(mine)} | {len(bad)} | {sorted(set(mine))} |")
            print(f"RESULT exit_{p}_{f}_failures={len(bad)}", file=sys.stderr)
    if reads:
        print("\n| pattern (valgrind, no host workaround) | invalid reads in "
              "finalizePythonInterpreter |\n|---|---|")
        for p, n in zip(PATTERNS, reads, strict=True):
            print(f"| {p} | {n} |")
            print(f"RESULT exit_{p}_valgrind_invalid_reads={n}", file=sys.stderr)
    return 0 if worst == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
