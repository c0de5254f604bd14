"""Main job: run the paper's cantilever case through the FMU with FMPy and plot it.

    .venv/bin/python build_fmu.py && .venv/bin/python run_paper_case.py [--out out/]

Simulates ``models/DamagedCompositePlate.fmu`` (the ``paper-cantilever`` preset: a
cantilevered [0/90]s AS4/3502 plate, the paper's harmonic gust G_A = 0.004 sin(120 t) as a
downwash angle) with FMPy's ``simulate_fmu`` at the paper's operating point λ̄ = 18
(q∞ = 12.14 kPa) and at λ̄ = 19.9 (inside the band where damage growth leads to flutter),
with a damage time-scale factor so that a few seconds of co-simulation stand for a
service life, and writes ``paper-case-fmu.png`` (tip displacement, damage ξ and the flutter
boundary λ̄_FL over time) and ``paper-case-fmu-lambda<λ̄>.csv``.

A run that the FMU cuts short is an error, not a short result: if a step is discarded or
the result ends before ``--stop-time`` without the plate having failed (``failed``, a
legitimate end: the flutter boundary was reached), the script prints one line,
``run_paper_case.py: error: λ̄ = ...: ... FMU log: ...`` with the FMU's error messages, and
exits with status 1. ``--start NAME=VALUE`` passes extra start values to the FMU (e.g. a
finer ``mesh.nx``).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent
FMU = ROOT / "models" / "DamagedCompositePlate.fmu"
OUTPUTS = ["tip_displacement", "midpoint_stress", "xi_max", "xi_mean", "lambda_bar",
           "lambda_fl", "q_flutter", "flutter_margin", "cycles", "failed"]


def q_of_lambda(lam: float) -> float:
    """q∞ [Pa] of λ̄ for the preset (Eq. 5 with D_R = E2 h³, a = chord, M = 3)."""
    from aerodamage.case.loader import load_case

    return load_case("paper-cantilever").q_of_lambda(lam)


class RunError(RuntimeError):
    """The FMU did not complete a run (its message is one line, with the FMU's log)."""


def log_text(messages: list[tuple[int, str]]) -> str:
    """The FMU's warning/discard/error messages, one line ("no message" if none)."""
    names = {1: "warning", 2: "discard", 3: "error", 4: "fatal"}
    text = [f"[{names.get(status, status)}] {msg.strip().splitlines()[0] if msg.strip() else ''}"
            for status, msg in messages if status >= 1]
    return " | ".join(text) if text else "no message"


def run(fmu: Path, lam: float, stop_time: float, time_scale: float, step: float,
        start_values: dict[str, Any] | None = None) -> np.ndarray:
    """Simulate ``fmu`` with FMPy at λ̄ = ``lam``; the result, which reaches ``stop_time``
    unless the plate failed. RunError if the FMU stopped the run for any other reason."""
    from fmpy import simulate_fmu

    q = q_of_lambda(lam)
    inputs = np.array([(0.0, q, 0.0, 0.0), (stop_time, q, 0.0, 0.0)],
                      dtype=[("time", float), ("q_inf", float), ("gust_velocity", float),
                             ("gust_pressure", float)])
    messages: list[tuple[int, str]] = []

    def logger(env: Any, instance: Any, status: int, category: Any, message: bytes) -> None:
        messages.append((int(status), message.decode("utf-8", "replace")))

    where = f"lambda = {lam:g}"
    try:
        result = simulate_fmu(
            str(fmu), stop_time=stop_time, output_interval=step, input=inputs,
            start_values={"time_scale": time_scale, "flutter_update_interval": 0.05,
                          **(start_values or {})},
            output=OUTPUTS, logger=logger)
    except Exception as exc:  # FMPy raises for fmi2Error/fmi2Fatal and bad start values
        raise RunError(f"{where}: FMPy: {' '.join(str(exc).split())}; FMU log: "
                       f"{log_text(messages)}") from None
    end = float(result["time"][-1]) if len(result) else math.nan
    if not math.isclose(end, stop_time, rel_tol=0.0, abs_tol=step * 1e-6):
        if not (len(result) and bool(result["failed"][-1])):
            raise RunError(f"{where}: the FMU stopped the run at t = {end:g} s of "
                           f"{stop_time:g} s (a step was discarded, the plate has not "
                           f"failed); FMU log: {log_text(messages)}")
    return result


def parse_start(items: list[str]) -> dict[str, Any]:
    """``NAME=VALUE`` strings -> start values (int, float or string)."""
    out: dict[str, Any] = {}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or not name:
            raise SystemExit(f"run_paper_case.py: error: --start: NAME=VALUE, got {item!r}")
        value: Any = text
        for kind in (int, float):
            try:
                value = kind(text)
                break
            except ValueError:
                continue
        out[name] = value
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", default="out", help="output directory (default out/)")
    parser.add_argument("--stop-time", type=float, default=4.0, help="simulated time [s]")
    parser.add_argument("--fmu", type=Path, default=FMU,
                        help="the plate FMU (default models/DamagedCompositePlate.fmu)")
    parser.add_argument("--start", action="append", default=[], metavar="NAME=VALUE",
                        help="an extra start value of the FMU (repeatable)")
    args = parser.parse_args(argv)
    if not args.fmu.is_file():
        raise SystemExit(f"{args.fmu} not found: run `python build_fmu.py` first")
    start = parse_start(args.start)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    runs = {18.0: 2.0e5, 19.9: 20.0}  # λ̄ -> fatigue cycles per response cycle
    try:
        results = {lam: run(args.fmu, lam, args.stop_time, ts, 0.002, start)
                   for lam, ts in runs.items()}
    except RunError as exc:
        print(f"run_paper_case.py: error: {exc}", file=sys.stderr)
        return 1

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 2, figsize=(11, 8), sharex="col")
    for col, (lam, r) in enumerate(results.items()):
        t = r["time"]
        axes[0, col].plot(t, r["tip_displacement"] * 1e3, lw=0.6)
        axes[0, col].set_ylabel("tip displacement [mm]")
        axes[0, col].set_title(rf"$\bar\lambda$ = {lam:g}, time scale {runs[lam]:g} "
                               "fatigue cycles per response cycle", fontsize=9)
        axes[1, col].plot(t, r["xi_max"], label=r"$\xi_{max}$")
        axes[1, col].plot(t, r["xi_mean"], label=r"$\xi_{mean}$")
        axes[1, col].set_ylabel(r"damage $\xi$")
        axes[1, col].legend(fontsize=8)
        axes[2, col].plot(t, r["lambda_fl"], label=r"$\bar\lambda_{FL}$")
        axes[2, col].axhline(lam, color="k", ls="--", lw=0.8, label=r"operating $\bar\lambda$")
        failed = np.flatnonzero(r["failed"])
        if failed.size:
            axes[2, col].axvline(t[failed[0]], color="r", lw=0.8, label="failed (flutter)")
        axes[2, col].set_ylabel(r"$\bar\lambda_{FL}$")
        axes[2, col].set_xlabel("time [s]")
        axes[2, col].legend(fontsize=8)
        for ax in axes[:, col]:
            ax.grid(alpha=0.3)
    fig.suptitle("paper-cantilever through the FMU (FMPy simulate_fmu)")
    fig.tight_layout()
    png = out / "paper-case-fmu.png"
    fig.savefig(png, dpi=120)
    from fmpy.util import write_csv

    for lam, r in results.items():
        write_csv(str(out / f"paper-case-fmu-lambda{lam:g}.csv"), r)
        last = r[-1]
        fail = np.flatnonzero(r["failed"])
        when = f"failed at t = {r['time'][fail[0]]:.3f} s" if fail.size else "no failure"
        print(f"lambda = {lam:g}: xi_max = {last['xi_max']:.4f}, lambda_FL = "
              f"{last['lambda_fl']:.4f}, cycles = {last['cycles']:.4g}, {when}")
    print(f"plot written to {png}")
    return 0 if all(math.isfinite(float(r["lambda_fl"][-1])) for r in results.values()) else 1


if __name__ == "__main__":
    try:
        code = main()
    except SystemExit as exc:  # argparse and the checks above: print, then leave below
        if isinstance(exc.code, str):
            print(exc.code, file=sys.stderr)
        code = exc.code if isinstance(exc.code, int) else int(exc.code is not None)
    # Skip the exit handlers: pythonfmu 0.7.0's library destructor (finalizePythonInterpreter)
    # reads memory the C++ exit handlers have already freed and can abort the process
    # (README, "Known limitations"). This process is a throwaway and every result is written,
    # so it flushes and leaves with os._exit (simulate_fmu unpacks the FMU itself, so the
    # second-handle workaround of the sweep's backend does not apply). The FMU runs its own
    # BLAS single-threaded; the host's threads are left at their default.
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
