"""Main job: run the paper's cantilever case through the FMU with FMPy and plot it.

    .venv/bin/python build_fmu.py && .venv/bin/python run_paper_case.py [--out out/]

Simulates ``models/DamagedCompositePlate.fmu`` (the ``paper-cantilever`` preset: a
cantilevered [0/90]s AS4/3502 plate, the paper's harmonic gust G_A = 0.004 sin(120 t) as a
downwash angle) with FMPy's ``simulate_fmu`` at the paper's operating point λ̄ = 18
(q∞ = 12.14 kPa) and at λ̄ = 19.9 (inside the band where damage growth leads to flutter),
with a damage time-scale factor so that a few seconds of co-simulation stand for a
service life, and writes ``paper-case-fmu.png`` (tip displacement, damage ξ and the flutter
boundary λ̄_FL over time) and ``paper-case-fmu-lambda<λ̄>.csv``.

Then it runs the FMI 3.0 twin ``models/fmi3/DamagedCompositePlate.fmu`` step by step
(FMPy's ``FMU3Slave``) at λ̄ = 18 with the same settings, reads its array outputs at the end
-- ξ per element and ply, the peak transverse ply stress σ2 per element and ply, the element
centroids -- and draws the damage field from them, ``paper-case-fmu3-damage-field.png``
(ξ of each ply over the planform, and σ2 of the most damaged ply), checking that the arrays
agree with the scalar outputs (max ξ = xi_max, max σ2 = max_sigma2, exactly) and that its
scalars are those of the FMI 2.0 run (to 1e-9: simulate_fmu's interpolation of the input
table moves the constant q_inf by an ulp at some steps).

A run that the FMU cuts short is an error, not a short result: if a step is discarded or
the result ends before ``--stop-time`` without the plate having failed (``failed``, a
legitimate end: the flutter boundary or a material failure mode was reached), the script
prints one line,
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
FMU3 = ROOT / "models" / "fmi3" / "DamagedCompositePlate.fmu"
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


def run_fields(fmu3: Path, lam: float, stop_time: float, time_scale: float, step: float,
               start_values: dict[str, Any] | None = None) -> dict[str, Any]:
    """Run the FMI 3.0 FMU ``fmu3`` step by step at λ̄ = ``lam``; its scalar and array
    outputs at ``stop_time``, or where the plate failed (a discarded step with ``failed``
    set: flutter or a material mode, a legitimate end as in :func:`run`), arrays reshaped
    to (ny, nx[, n_ply]). RunError if a step does not return fmi3OK for another reason."""
    import ctypes
    import tempfile

    from fmpy import extract, read_model_description
    from fmpy.fmi3 import FMU3Slave

    md = read_model_description(str(fmu3))
    var = {v.name: v for v in md.modelVariables}
    messages: list[tuple[int, str]] = []

    def logger(env: Any, status: int, category: Any, message: bytes) -> None:
        messages.append((int(status), message.decode("utf-8", "replace")))

    where = f"FMI 3.0, lambda = {lam:g}"
    values = {"time_scale": time_scale, "flutter_update_interval": 0.05,
              **(start_values or {})}
    with tempfile.TemporaryDirectory(prefix="paper_case_fmu3_") as tmp:
        unzip = extract(str(fmu3), tmp)
        fmu = FMU3Slave(guid=md.guid, unzipDirectory=unzip,
                        modelIdentifier=md.coSimulation.modelIdentifier, instanceName="plate")
        # a second handle: finalizePythonInterpreter after the free (README "Known
        # limitations"; pythonfmu3 0.3.4 has pythonfmu's exit-time bug too)
        lib = ctypes.CDLL(str(Path(unzip) / "binaries" / "x86_64-linux"
                              / f"{md.coSimulation.modelIdentifier}.so"))

        def put(name: str, value: Any) -> None:
            v = var[name]
            getattr(fmu, f"set{v.type}")([v.valueReference],
                                         [str(value) if v.type == "String" else value])

        def get(name: str) -> Any:
            v = var[name]
            n = 1
            for d in v.dimensions:
                n *= int(fmu.getUInt64([d.valueReference])[0])
            return getattr(fmu, f"get{v.type}")([v.valueReference], nValues=n)

        try:
            fmu.instantiate(loggingOn=False, logMessage=logger)
            for name in ("mesh.nx", "mesh.ny"):  # structural: before initialisation
                if name in values:
                    put(name, int(values.pop(name)))
            fmu.enterInitializationMode()
            for name, value in values.items():
                put(name, value)
            put("q_inf", q_of_lambda(lam))
            fmu.exitInitializationMode()
            t = 0.0
            for k in range(round(stop_time / step)):  # FMPy simulate_fmu's points and steps
                t_next = (k + 1) * step
                try:
                    fmu.doStep(t, t_next - t)
                except Exception:  # FMPy raises for a discard: legitimate if it failed
                    if not fmu.getBoolean([var["failed"].valueReference])[0]:
                        raise
                    break
                t = t_next
            out = {name: (list(get(name)) if v.dimensions else get(name)[0])
                   for name, v in var.items() if v.causality == "output"}
            out["time"] = get("time")[0]
            fmu.terminate()
            fmu.freeInstance()
        except Exception as exc:  # FMPy raises for fmi3Discard/Error/Fatal
            raise RunError(f"{where}: FMPy: {' '.join(str(exc).split())}; FMU log: "
                           f"{log_text(messages)}") from None
        finally:
            func = lib.finalizePythonInterpreter
            func.restype = None
            func()
    ny = int(var["mesh.ny"].start) if "mesh.ny" not in (start_values or {}) else \
        int((start_values or {})["mesh.ny"])
    nx = len(out["centroid_x"]) // ny
    out["xi"] = np.reshape(out["xi"], (ny, nx, -1))
    out["peak_sigma2"] = np.reshape(out["peak_sigma2"], (ny, nx, -1))
    out["centroid_x"] = np.reshape(out["centroid_x"], (ny, nx))
    out["centroid_y"] = np.reshape(out["centroid_y"], (ny, nx))
    return out


def plot_fields(fields: dict[str, Any], lam: float, time_scale: float, png: Path) -> None:
    """The damage field of the FMI 3.0 FMU's array outputs: ξ of each ply over the planform
    (element centroids, mm) and the peak σ2 [MPa] of the most damaged ply."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    xi, sig = fields["xi"], fields["peak_sigma2"]
    x, y = fields["centroid_x"] * 1e3, fields["centroid_y"] * 1e3
    n_ply = xi.shape[2]
    worst = int(np.argmax(xi.reshape(-1, n_ply).max(axis=0)))
    fig, axes = plt.subplots(1, n_ply + 1, figsize=(3.0 * (n_ply + 1), 4.2), sharey=True)
    vmax = float(xi.max()) or 1.0
    for k in range(n_ply):
        ax = axes[k]
        mesh = ax.pcolormesh(x, y, xi[:, :, k], shading="nearest", vmin=0.0, vmax=vmax,
                             cmap="magma")
        ax.set_title(f"ply {k + 1}: " + r"$\xi$", fontsize=9)
        ax.set_xlabel("x (chord) [mm]")
        ax.set_aspect("equal")
    fig.colorbar(mesh, ax=axes[:n_ply], shrink=0.8, label=r"damage $\xi$")
    ax = axes[n_ply]
    m2 = ax.pcolormesh(x, y, sig[:, :, worst] * 1e-6, shading="nearest", cmap="viridis")
    ax.set_title(rf"ply {worst + 1}: peak $\sigma_2$ [MPa]", fontsize=9)
    ax.set_xlabel("x (chord) [mm]")
    ax.set_aspect("equal")
    fig.colorbar(m2, ax=ax, shrink=0.8)
    axes[0].set_ylabel("y (span, from the root) [mm]")
    fig.suptitle(rf"damage field from the FMI 3.0 FMU's array outputs, $\bar\lambda$ = "
                 rf"{lam:g}, t = {fields['time']:.3g} s (time scale {time_scale:g})",
                 fontsize=10)
    fig.savefig(png, dpi=120)
    plt.close(fig)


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
    parser.add_argument("--fmu3", type=Path, default=FMU3,
                        help="the FMI 3.0 plate FMU (default models/fmi3/DamagedCompositePlate"
                             ".fmu) whose array outputs draw the damage field")
    parser.add_argument("--start", action="append", default=[], metavar="NAME=VALUE",
                        help="an extra start value of the FMU (repeatable)")
    args = parser.parse_args(argv)
    for fmu in (args.fmu, args.fmu3):
        if not fmu.is_file():
            raise SystemExit(f"{fmu} not found: run `python build_fmu.py` first")
    start = parse_start(args.start)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    runs = {18.0: 2.0e5, 19.9: 20.0}  # λ̄ -> fatigue cycles per response cycle
    try:
        results = {lam: run(args.fmu, lam, args.stop_time, ts, 0.002, start)
                   for lam, ts in runs.items()}
        fields = run_fields(args.fmu3, 18.0, args.stop_time, runs[18.0], 0.002, start)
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
            axes[2, col].axvline(t[failed[0]], color="r", lw=0.8, label="failed")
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
    last2 = results[18.0][-1]
    checks = {"max(xi) == xi_max": float(fields["xi"].max()) == fields["xi_max"],
              "max(peak_sigma2) == max_sigma2":
                  float(fields["peak_sigma2"].max()) == fields["max_sigma2"],
              # to 1e-9, not bit for bit: simulate_fmu interpolates the constant q_inf of its
              # input table, which moves it by an ulp at some steps (bit-identical outputs for
              # identical inputs: tests/test_fmu3.py)
              "FMI 3.0 xi_max = FMI 2.0 xi_max": math.isclose(
                  fields["xi_max"], float(last2["xi_max"]), rel_tol=1e-9),
              "FMI 3.0 lambda_fl = FMI 2.0 lambda_fl": math.isclose(
                  fields["lambda_fl"], float(last2["lambda_fl"]), rel_tol=1e-9)}
    png3 = out / "paper-case-fmu3-damage-field.png"
    plot_fields(fields, 18.0, runs[18.0], png3)
    print(f"FMI 3.0 arrays at t = {fields['time']:g} s: " + ", ".join(
        f"{k}: {'yes' if v else 'NO'}" for k, v in checks.items()))
    print(f"damage field written to {png3}")
    if not all(checks.values()):
        print("run_paper_case.py: error: the FMI 3.0 FMU's arrays or scalars disagree (see "
              "above)", file=sys.stderr)
        return 1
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
