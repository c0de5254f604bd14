"""Command-line interface: ``aerodamage lamina | flutter | evolve | reproduce | sweep``.

Stable, scripted against by later tools and users; documented in the README. Bad input (a
case-file error, a value out of range) prints one line ``aerodamage: error: ...`` naming the
key and what is allowed, and exits with status 2, without a traceback.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from ..case.loader import CaseError, load_case, preset_names
from ..kernels.materials import MATERIALS, damaged_properties, get_material, xi_limit

PSI = 6894.757293168361


def _fail(msg: str) -> int:
    print(f"aerodamage: error: {msg}", file=sys.stderr)
    return 2


def _jsonable(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def cmd_lamina(args: argparse.Namespace) -> int:
    lam = get_material(args.material)
    p = damaged_properties(lam, args.xi)
    out = {"material": lam.name, "xi": args.xi, "xi_limit": xi_limit(lam),
           "E1": float(p.E1), "E2": float(p.E2), "nu12": float(p.nu12), "G12": float(p.G12)}
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        print(f"{lam.name} at xi = {args.xi:g} (valid range [0, {out['xi_limit']:.4g}))")
        for key, unit in (("E1", "Pa"), ("E2", "Pa"), ("G12", "Pa")):
            print(f"  {key:5s} = {out[key]:.6e} {unit}  ({out[key] / PSI / 1e6:.4f} Msi)")
        print(f"  nu12  = {out['nu12']:.5f}")
    return 0


def cmd_flutter(args: argparse.Namespace) -> int:
    from ..model.assembly import build_model, flutter_summary

    case = load_case(args.case)
    if args.xi_uniform is not None:
        case = case.with_uniform_damage(args.xi_uniform)
    model = build_model(case)
    res = flutter_summary(model, with_locus=args.plot is not None)
    out = {key: _jsonable(val) for key, val in res.as_dict().items()}
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        print(f"case {case.name}: xi_uniform = {case.xi_uniform:g}, mu/M = "
              f"{case.aero.mu_over_mach:g}, mesh {case.mesh.nx}x{case.mesh.ny}, "
              f"{res.n_modes} modes")
        print(f"  lambda_CR = {res.lambda_cr:.4f} ({res.kind_cr}), kappa_R = {res.kappa_cr:.4f}")
        print(f"  lambda_FL = {res.lambda_fl:.4f}, kappa_R = {res.kappa_fl:.4f}, "
              f"kappa_I = {res.kappa_fl_imag:.4f}")
        print(f"  q_flutter = {res.q_flutter_pa:.6g} Pa, f_flutter = "
              f"{res.flutter_frequency_hz:.6g} Hz (Mach {case.aero.mach:g})")
    if args.plot is not None:
        from .plots import root_locus_figure

        path = Path(args.plot)
        path.parent.mkdir(parents=True, exist_ok=True)
        root_locus_figure(res, title=f"{case.name}, xi = {case.xi_uniform:g}").savefig(
            path, dpi=130)
        if not args.json:
            print(f"  root locus written to {path}")
    return 0


class _Progress:
    """A one-line progress bar on stderr, shown only on a terminal."""

    def __init__(self, label: str) -> None:
        self.label = label
        self.on = sys.stderr.isatty()

    def __call__(self, n: float, total: float) -> None:
        if not self.on:
            return
        frac = 0.0 if total <= 0 else math.log1p(n) / math.log1p(total)
        bar = "#" * int(30 * frac)
        sys.stderr.write(f"\r{self.label} [{bar:<30s}] N = {n:.4g}")
        sys.stderr.flush()

    def close(self) -> None:
        if self.on:
            sys.stderr.write("\n")


def cmd_evolve(args: argparse.Namespace) -> int:
    from ..analysis.evolution import evolve
    from ..model.plant import build_plant

    case = load_case(args.case)
    if args.max_cycles is not None and not (args.max_cycles >= 1):
        raise ValueError(f"--max-cycles = {args.max_cycles:g}: must be >= 1")
    plant = build_plant(case, case.mesh.n_modes_dynamics)
    bar = _Progress(f"evolve {case.name} at lambda = {args.lam:g}")
    try:
        res = evolve(plant, args.lam, method=args.method, progress=bar,
                     max_cycles=args.max_cycles if args.max_cycles is not None else 1e8)
    finally:
        bar.close()
    out = res.as_dict()
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        status = (f"failed after {res.cycles_to_failure:.6g} cycles" if res.failed else
                  "damage saturated, no failure" if res.saturated else
                  f"no failure within {res.cycles:.6g} cycles")
        lfl = [v for _, v in res.lambda_fl_history]
        print(f"case {case.name} at lambda = {args.lam:g} ({res.method}): {status}")
        print(f"  xi max = {out['xi_max']:.4f}, xi mean = {out['xi_mean']:.4f}; lambda_FL "
              f"{lfl[0]:.4f} -> min {min(lfl):.4f} -> {lfl[-1]:.4f}; "
              f"{res.n_evaluations} response periods solved")
    if args.plot is not None:
        from .plots import evolution_figure

        path = Path(args.plot)
        path.parent.mkdir(parents=True, exist_ok=True)
        evolution_figure(res, title=f"{case.name}, lambda = {args.lam:g}").savefig(path, dpi=130)
        if not args.json:
            print(f"  plot written to {path}")
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from .reproduce import write_all

    def log(msg: str) -> None:
        if not args.json:
            print(msg, file=sys.stderr)

    res = write_all(args.out, quick=args.quick, log=log)
    if args.json:
        print(json.dumps(res["table2"], indent=2))
    else:
        print(f"Table 2 and Figs. 3-9 written to {args.out}")
    return 0


def cmd_sweep(args: argparse.Namespace) -> int:
    from . import sweep

    case = load_case(args.case)
    lambdas = sweep.parse_values(args.lam, "--lambda")
    if any(v < 0 for v in lambdas):
        raise ValueError(f"--lambda: lambda_bar must be >= 0, got {min(lambdas):g}")
    angles = (sweep.parse_values(args.layup_angles, "--layup-angles")
              if args.layup_angles is not None else None)
    if angles is not None and any(abs(a) > 360 for a in angles):
        raise ValueError("--layup-angles: ply angles must be in [-360, 360] degrees")
    scatter = sweep.parse_scatter(args.scatter) if args.scatter is not None else None

    def integer(text: str, option: str, lo: int) -> int:
        try:
            value = int(text)
        except ValueError:
            raise ValueError(f"{option}: expected an integer >= {lo}, got {text!r}") from None
        if value < lo:
            raise ValueError(f"{option}: expected an integer >= {lo}, got {value}")
        return value

    def positive(text: str, option: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{option}: expected a number > 0, got {text!r}")
        return value

    samples = integer(args.samples, "--samples", 1)
    if samples > 1 and scatter is None:
        raise ValueError("--samples: more than one sample needs --scatter")
    seed = integer(args.seed, "--seed", 0)
    workers = integer(args.workers, "--workers", 0)
    try:
        max_cycles = float(args.max_cycles)
    except ValueError:
        max_cycles = math.nan
    if not (math.isfinite(max_cycles) and max_cycles >= 1):
        raise ValueError(f"--max-cycles: expected a number >= 1, got {args.max_cycles!r}")
    fmu = None
    if args.backend == "fmu":
        fmu = sweep.fmu_options(args.fmu or sweep.DEFAULT_FMU,
                                stop_time=positive(args.fmu_stop_time, "--fmu-stop-time"),
                                step_size=positive(args.fmu_step, "--fmu-step"),
                                time_scale=positive(args.fmu_time_scale, "--fmu-time-scale"))
    elif args.fmu is not None:
        raise ValueError("--fmu: only used with --backend fmu")
    if Path(args.out).suffix.lower() not in (".csv", ".parquet"):
        raise ValueError(f"--out: {args.out!r} must end in .csv or .parquet")
    pts = sweep.points(case, lambdas, angles, samples, scatter, seed, max_cycles=max_cycles,
                       evolve=not args.flutter_only, backend=args.backend, fmu=fmu)
    where = (args.scheduler if args.scheduler is not None else
             "this process" if workers == 0 else f"a local cluster of {workers} workers")
    bar = sweep.TextProgress(f"sweep {case.name}")
    if not args.json:
        print(f"sweep {case.name}: {len(pts)} point{'s' if len(pts) != 1 else ''} "
              f"({args.backend}) on {where} -> {args.out}", file=sys.stderr)
    try:
        res = sweep.run_sweep(pts, args.out, scheduler=args.scheduler, n_workers=workers,
                              progress=bar)
    except KeyboardInterrupt:
        bar.close()
        print(f"sweep interrupted: the rows written so far are in {args.out}; run the same "
              "command again to resume", file=sys.stderr)
        raise
    except BaseException:
        bar.close()
        raise
    bar.close()
    figures: list[str] = []
    if not args.no_plots:
        rows = sweep.read_results(args.out)
        figures = [str(p) for p in sweep.plot_results(rows, args.out)]
    out = {**res.as_dict(), "figures": figures}
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        print(f"{res.computed} points computed, {res.skipped} already in {args.out}, "
              f"{res.error_rows} with errors, {res.lost} lost; {res.elapsed_s:.1f} s "
              f"({res.throughput:.3g} points/s)")
        for path in figures:
            print(f"  figure written to {path}")
    return 1 if res.lost else 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="aerodamage",
        description="Aeroelastic flutter of damaged composite plates (Strganac & Kim).")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("lamina", help="damaged lamina properties (Eqs. 16-19, Table 1)")
    p.add_argument("--xi", type=float, required=True, help="damage parameter xi")
    p.add_argument("--material", default="AS4/3502",
                   help=f"lamina preset ({', '.join(sorted(MATERIALS))})")
    p.add_argument("--json", action="store_true", help="print JSON (SI units)")
    p.set_defaults(func=cmd_lamina)

    p = sub.add_parser("flutter", help="root locus, lambda_CR and lambda_FL of a case")
    p.add_argument("case", help=f"preset name ({', '.join(preset_names())}) or a TOML file")
    p.add_argument("--xi-uniform", type=float, default=None,
                   help="uniform damage xi in every ply (overrides the case)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.add_argument("--plot", metavar="FILE.png", default=None,
                   help="write a Fig. 3-style root locus")
    p.set_defaults(func=cmd_flutter)

    p = sub.add_parser("evolve", help="damage growth to failure at an operating lambda")
    p.add_argument("case", help="preset name or a TOML file")
    p.add_argument("--lambda", dest="lam", type=float, required=True,
                   help="operating dynamic pressure parameter lambda_bar (Eq. 5)")
    p.add_argument("--method", choices=("cycle-jump", "direct"), default="cycle-jump")
    p.add_argument("--max-cycles", type=float, default=None, help="cycle limit (default 1e8)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.add_argument("--plot", metavar="FILE.png", default=None,
                   help="write lambda_FL and damage against cycles")
    p.set_defaults(func=cmd_evolve)

    p = sub.add_parser("reproduce", help="regenerate the paper's Table 2 and Figs. 3-9")
    p.add_argument("--out", required=True, help="output directory")
    p.add_argument("--quick", action="store_true",
                   help="fewer operating points and a 1e6-cycle limit (a smoke run)")
    p.add_argument("--json", action="store_true", help="print Table 2 as JSON")
    p.set_defaults(func=cmd_reproduce)

    p = sub.add_parser("sweep", help="parameter study on a Dask cluster (time to failure, "
                                     "flutter boundary vs layup, material scatter)")
    p.add_argument("case", help="preset name or a TOML file")
    p.add_argument("--lambda", dest="lam", required=True, metavar="START:STOP:N|A,B,...",
                   help="operating lambda_bar values (nominal D_R), e.g. 16:20:9")
    p.add_argument("--layup-angles", default=None, metavar="A,B,...|START:STOP:N",
                   help="outer-ply angles theta [deg] replacing the two outer plies of the "
                        "case's layup ([theta/90]s for paper-cantilever)")
    p.add_argument("--samples", default="1", metavar="N",
                   help="material samples (with --scatter; default 1)")
    p.add_argument("--scatter", default=None, metavar="NAME=CV,...",
                   help="lognormal scatter (mean 1) of E1, E2, G12, nu12, rho, k, e.g. "
                        "E2=5%%,k=20%%")
    p.add_argument("--seed", default="0", help="random seed of the samples (default 0)")
    p.add_argument("--max-cycles", default="1e7", help="cycle limit per point (default 1e7)")
    p.add_argument("--flutter-only", action="store_true",
                   help="flutter analysis only (no damage evolution)")
    p.add_argument("--backend", choices=("python", "fmu"), default="python",
                   help="run each point with the library (default) or the FMU under FMPy")
    p.add_argument("--fmu", default=None, metavar="FILE.fmu",
                   help="the FMU of --backend fmu (default models/DamagedCompositePlate.fmu)")
    p.add_argument("--fmu-stop-time", default="1.0", metavar="S",
                   help="simulated time per point [s] (fmu; default 1)")
    p.add_argument("--fmu-step", default="0.002", metavar="S",
                   help="communication step [s] (fmu; default 0.002)")
    p.add_argument("--fmu-time-scale", default="100", metavar="X",
                   help="fatigue cycles per response cycle (fmu; default 100)")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="run on this existing Dask cluster (default: a LocalCluster)")
    p.add_argument("--workers", default="2", metavar="N",
                   help="LocalCluster worker processes (default 2; 0: serial, no Dask)")
    p.add_argument("--out", required=True, metavar="FILE.csv|FILE.parquet",
                   help="results, one row per point, written as they arrive; an existing "
                        "file is resumed")
    p.add_argument("--no-plots", action="store_true", help="do not write the PNG figures")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    p.set_defaults(func=cmd_sweep)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except CaseError as exc:
        return _fail(str(exc))
    except ValueError as exc:
        return _fail(str(exc).splitlines()[0] if str(exc) else type(exc).__name__)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
