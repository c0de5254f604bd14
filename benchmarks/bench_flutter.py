"""Flutter benchmarks (issue 2): λ_FL of paper-cantilever once assembled, the whole CLI call,
and the flutter solve time against the number of degrees of freedom.

Run:  .venv/bin/python benchmarks/bench_flutter.py   (prints a markdown table)

The table times, for meshes 4x5 .. 32x36, the assembly (``build_model``), the modal basis
(``reduced_system``: the eigenproblem behind the 40 modes) and λ_CR (``critical_lambda`` on
the reduced system), best of 3 each; the solve is their sum. Below it, the scaling
exponent p of each (least-squares fit of log t = a + p log dof over the table's rows; for
the solve also over the 3 largest meshes, where the modal basis dominates).
Ends with ``RESULT key=value`` lines for ``run_all.py``.

Targets: λ_FL < 20 ms once assembled; CLI call < 0.5 s less interpreter start; the
exponents are reported (no target).
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import time
from dataclasses import replace

from benchlib import fit_power, report_peak_rss, result

from aerodamage.analysis.stability import flutter_summary
from aerodamage.case.loader import load_case
from aerodamage.kernels import flutter
from aerodamage.model.assembly import build_model, damping_per_lambda, reduced_system


def best_of(fn, n: int = 7) -> float:
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times), statistics.median(times)


def main() -> None:
    case = load_case("paper-cantilever")
    model = build_model(case)
    sys_ = reduced_system(model)
    g = damping_per_lambda(case)
    b, m = best_of(lambda: flutter.flutter_lambda(sys_, g))
    t_fl = b
    print(f"lambda_FL, paper-cantilever ({model.free.size} dof, {sys_.n} modes), assembled: "
          f"best {b * 1e3:.1f} ms, median {m * 1e3:.1f} ms (target < 20 ms)")
    b, m = best_of(lambda: flutter_summary(build_model(case)), 5)
    t_summary = b
    print(f"assemble + modes + lambda_CR + lambda_FL: best {b * 1e3:.0f} ms, median "
          f"{m * 1e3:.0f} ms")
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", "pass"], check=True)
    t_py = time.perf_counter() - t0
    cli = []
    for _ in range(3):
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "aerodamage", "flutter", "paper-cantilever",
                        "--json"], check=True, capture_output=True)
        cli.append(time.perf_counter() - t0 - t_py)
    print(f"CLI `aerodamage flutter paper-cantilever --json` less interpreter start: "
          f"{min(cli):.2f} s (target < 0.5 s)")
    print()
    print("| mesh | dof (free) | modes | assemble [ms] | modal basis [ms] | lambda_CR [ms] | "
          "solve (sum) [ms] |")
    print("|---|---|---|---|---|---|---|")
    dofs: list[float] = []
    times: dict[str, list[float]] = {"assemble": [], "modal": [], "cr": [], "solve": []}
    for n in (4, 8, 12, 16, 24, 32):
        c = replace(case, mesh=replace(case.mesh, nx=n, ny=round(n * case.geometry.aspect)))
        t_asm, _ = best_of(lambda c=c: build_model(c), 3)
        mdl = build_model(c)
        t_sys, _ = best_of(lambda mdl=mdl: reduced_system(mdl), 3)
        s = reduced_system(mdl)
        t_cr, _ = best_of(lambda s=s: flutter.critical_lambda(s), 3)
        total = t_asm + t_sys + t_cr
        print(f"| {c.mesh.nx}x{c.mesh.ny} | {mdl.free.size} | {s.n} | {t_asm * 1e3:.1f} | "
              f"{t_sys * 1e3:.1f} | {t_cr * 1e3:.1f} | {total * 1e3:.1f} |")
        dofs.append(float(mdl.free.size))
        for key, t in (("assemble", t_asm), ("modal", t_sys), ("cr", t_cr), ("solve", total)):
            times[key].append(t)
    p = {key: fit_power(dofs, ts)[0] for key, ts in times.items()}
    p_large = fit_power(dofs[-3:], times["solve"][-3:])[0]
    print()
    print(f"Scaling, t ~ dof^p (least-squares fit of log t = a + p log dof, dof "
          f"{dofs[0]:.0f}..{dofs[-1]:.0f}): solve p = {p['solve']:.2f}; assemble p = "
          f"{p['assemble']:.2f}, modal basis p = {p['modal']:.2f}, lambda_CR p = "
          f"{p['cr']:.2f} (fixed number of modes); solve over the 3 largest meshes p = "
          f"{p_large:.2f}")
    print()
    result(lambda_fl_ms=t_fl * 1e3, summary_ms=t_summary * 1e3, cli_s=min(cli),
           dof_min=dofs[0], dof_max=dofs[-1], exp_solve=p["solve"],
           exp_solve_large=p_large, exp_assemble=p["assemble"], exp_modal=p["modal"],
           exp_cr=p["cr"])
    report_peak_rss()


if __name__ == "__main__":
    main()
