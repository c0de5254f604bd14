"""Command-line interface: ``aerodamage lamina | flutter | evolve | allowable | reproduce |
sweep``.

Stable, scripted against by later tools and users; documented in the README. Bad input -- a
command line argparse rejects, a case-file error, an option value out of range -- prints one
line ``aerodamage: error: <key>: <what is allowed>, got <value>`` and exits with status 2,
without a traceback. The options are checked here (``aerodamage.checks``) before the library
is called; :func:`main` catches only :class:`~aerodamage.checks.InvalidValueError` (and
``CaseError``) and usage errors, so any other exception is a bug and shows its traceback.

Also here: the parsing of the sweep's value lists (:func:`parse_values`,
:func:`parse_scatter`) and the progress bar of ``evolve`` and ``sweep``
(:class:`ProgressBar`).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn, TextIO

import numpy as np

from ..case.loader import Case, CaseError, load_case, preset_names
from ..checks import InvalidValueError, allowed_range, check_integer, check_number, fail
from ..kernels.materials import MATERIALS, Lamina, damaged_properties, xi_limit

if TYPE_CHECKING:
    from .sweep import AllowableStatistics, FmuOptions, SweepPoint, SweepSummary

PSI = 6894.757293168361


class UsageError(Exception):
    """A command line that argparse rejects (unknown option, missing argument, ...)."""


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are raised (:class:`UsageError`) for :func:`main` to
    report in the CLI's one-line style, instead of printing the usage and exiting."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(f"{message} (see {self.prog} --help)")


def _fail(msg: str) -> int:
    print(f"aerodamage: error: {msg}", file=sys.stderr)
    return 2


def _jsonable(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


# ------------------------------------------------------------------------- progress bar
def _count(x: float) -> str:
    return f"{int(x)}" if float(x).is_integer() and abs(x) < 1e6 else f"{x:.4g}"


class ProgressBar:
    """A progress bar on stderr, called as ``bar(done, total)``.

    On a terminal it is redrawn in place; elsewhere (a pipe, a log file) it writes a line at
    each tenth of the way when ``lines`` is set, else nothing. ``log_scale`` measures the way
    on a log scale (a cycle count that spans decades); ``unit`` names what is counted. With a
    linear scale the rate and the time left are shown.
    """

    def __init__(self, label: str, unit: str, *, log_scale: bool = False,
                 lines: bool = True, stream: TextIO | None = None) -> None:
        self.label = label
        self.unit = unit
        self.log_scale = log_scale
        self.lines = lines
        self.stream = sys.stderr if stream is None else stream
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0 = time.perf_counter()
        self._last_tenth = -1
        self._start: float | None = None
        self._closed = False

    def _fraction(self, done: float, total: float) -> float:
        if total <= 0:
            return 1.0
        if self.log_scale:
            return math.log1p(done) / math.log1p(total)
        return done / total

    def _rate(self, done: float, total: float) -> str:
        if self.log_scale or self._start is None or done >= total:
            return ""
        el = time.perf_counter() - self.t0
        rate = (done - self._start) / el if el > 0 else 0.0
        eta = (total - done) / rate if rate > 0 else math.nan
        return f", {rate:.3g}/s, ~{eta:.0f} s left" if math.isfinite(eta) else ""

    def __call__(self, done: float, total: float) -> None:
        if self._start is None:
            self._start = done
        frac = self._fraction(done, total)
        tail = f"{_count(done)}/{_count(total)} {self.unit}{self._rate(done, total)}"
        if self.tty:
            bar = "#" * int(30 * frac)
            self.stream.write(f"\r{self.label} [{bar:<30s}] {tail}  ")
            self.stream.flush()
        elif self.lines and int(10 * frac) > self._last_tenth:
            self._last_tenth = int(10 * frac)
            self.stream.write(f"{self.label}: {tail}\n")
            self.stream.flush()

    def close(self) -> None:
        """End the bar's line (on a terminal); closing again does nothing."""
        if self.tty and not self._closed:
            self.stream.write("\n")
            self.stream.flush()
        self._closed = True


# ------------------------------------------------------------------ option values
def parse_values(text: str, option: str) -> list[float]:
    """Numbers from ``START:STOP:N`` (N evenly spaced values, both ends included), a comma
    list ``a,b,c`` or one number; InvalidValueError naming ``option``."""
    allowed = "START:STOP:N (N >= 1) or a comma-separated list of finite numbers"
    parts = str(text).strip().split(":")
    try:
        if len(parts) == 3 and int(parts[2]) >= 1:
            a, b = float(parts[0]), float(parts[1])
            vals = ([float(v) for v in np.linspace(a, b, int(parts[2]))]
                    if math.isfinite(a) and math.isfinite(b) else [])
        elif len(parts) == 1:
            vals = [float(v) for v in parts[0].split(",") if v.strip()]
        else:
            vals = []
    except ValueError:
        vals = []
    if not vals or not all(math.isfinite(v) for v in vals):
        fail(option, allowed, text)
    return vals


def parse_scatter(text: str, option: str = "--scatter") -> dict[str, float]:
    """``E2=5%,k=20%`` (or fractions, ``E2=0.05``) -> {"E2": 0.05, "k": 0.2}; names from
    ``sweep.SCATTER_KEYS``, each once, CVs in [0, 100 %]; InvalidValueError naming
    ``option``."""
    from .sweep import SCATTER_KEYS

    allowed = (f"NAME=CV[,NAME=CV...], each NAME once, one of {', '.join(SCATTER_KEYS)}, "
               "and CV in [0, 100%] like 5% or 0.05")
    out: dict[str, float] = {}
    for item in str(text).split(","):
        item = item.strip()
        if not item:
            continue
        name, sep, val = (s.strip() for s in item.partition("="))
        if not sep or name not in SCATTER_KEYS or name in out:
            fail(option, allowed, item)
        try:
            cv = float(val[:-1]) / 100.0 if val.endswith("%") else float(val)
        except ValueError:
            fail(option, allowed, item)
        if not (math.isfinite(cv) and 0.0 <= cv <= 1.0):
            fail(option, allowed, item)
        out[name] = cv
    if not out:
        fail(option, allowed, text)
    return out


def _integer(text: str, option: str, lo: int) -> int:
    """An integer option given as text (>= ``lo``)."""
    try:
        value = int(text)
    except ValueError:
        fail(option, allowed_range(lo, what="an integer"), text)
    return check_integer(option, value, lo)


def _number(text: str, option: str, lo: float, *, lo_open: bool = False) -> float:
    """A finite number option given as text (> or >= ``lo``)."""
    try:
        value = float(text)
    except ValueError:
        fail(option, allowed_range(lo, lo_open=lo_open), text)
    return check_number(option, value, lo, lo_open=lo_open)


def _material(name: str) -> Lamina:
    """The lamina preset ``name`` (exact, else case-insensitive)."""
    for key, lam in MATERIALS.items():
        if name == key or name.lower() == key.lower():
            return lam
    fail("--material", f"one of {', '.join(sorted(MATERIALS))}", name)


def _damage(option: str, xi: float, lam: Lamina) -> float:
    """A damage value ξ in the physical range [0, xi_limit) of ``lam``."""
    return check_number(option, xi, 0.0, xi_limit(lam), hi_open=True)


# ---------------------------------------------------------------------------- commands
def cmd_lamina(args: argparse.Namespace) -> int:
    lam = _material(args.material)
    _damage("--xi", args.xi, lam)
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


def _save(fig: Any, path_text: str) -> Path:
    """Write a figure to ``path_text`` (its folder created) at 130 dpi."""
    path = Path(path_text)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130)
    return path


def cmd_flutter(args: argparse.Namespace) -> int:
    from ..analysis.stability import flutter_summary
    from ..model.assembly import build_model

    case = load_case(args.case)
    if args.xi_uniform is not None:
        case = case.with_uniform_damage(_damage("--xi-uniform", args.xi_uniform,
                                                case.material))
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

        path = _save(root_locus_figure(res, title=f"{case.name}, xi = {case.xi_uniform:g}"),
                     args.plot)
        if not args.json:
            print(f"  root locus written to {path}")
    return 0


def cmd_evolve(args: argparse.Namespace) -> int:
    from ..analysis.evolution import evolve
    from ..model.plant import build_plant

    case = load_case(args.case)
    check_number("--lambda", args.lam, 0.0)
    max_cycles = 1e8 if args.max_cycles is None else check_number("--max-cycles",
                                                                  args.max_cycles, 1.0)
    plant = build_plant(case, case.mesh.n_modes_dynamics)
    bar = ProgressBar(f"evolve {case.name} at lambda = {args.lam:g}", "cycles",
                      log_scale=True, lines=False)
    try:
        res = evolve(plant, args.lam, method=args.method, progress=bar, max_cycles=max_cycles,
                     all_modes=args.all_modes)
    finally:
        bar.close()
    out = res.as_dict()
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        status = (f"failed ({res.failure_mode}) after {res.cycles_to_failure:.6g} cycles"
                  if res.failed else
                  "damage saturated, no failure" if res.saturated else
                  f"no failure within {res.cycles:.6g} cycles")
        lfl = [v for _, v in res.lambda_fl_history]
        print(f"case {case.name} at lambda = {args.lam:g} ({res.method}): {status}")
        print(f"  xi max = {out['xi_max']:.4f}, xi mean = {out['xi_mean']:.4f}; lambda_FL "
              f"{lfl[0]:.4f} -> min {min(lfl):.4f} -> {lfl[-1]:.4f}; "
              f"{res.n_evaluations} response periods solved")
    if args.plot is not None:
        from .plots import evolution_figure

        path = _save(evolution_figure(res, title=f"{case.name}, lambda = {args.lam:g}"),
                     args.plot)
        if not args.json:
            print(f"  plot written to {path}")
    return 0


# -------------------------------------------------------------------------- allowable
def _allowable_options(args: argparse.Namespace) -> tuple[float, float, int]:
    """(life, rtol, verify) of ``aerodamage allowable``, checked."""
    life = _number(args.life, "--life", 1.0)
    try:
        rtol = float(args.rtol)
    except ValueError:
        fail("--rtol", allowed_range(1e-6, 0.1), args.rtol)
    rtol = check_number("--rtol", rtol, 1e-6, 0.1)
    verify = _integer(args.verify, "--verify", 0)
    return life, rtol, check_integer("--verify", verify, 0, 20)


def cmd_allowable(args: argparse.Namespace) -> int:
    case = load_case(args.case)
    life, rtol, verify = _allowable_options(args)
    if args.scatter is not None or args.samples != "1":
        return _allowable_scatter(args, case, life, rtol, verify)
    for option in ("out", "scheduler"):
        if getattr(args, option) is not None:
            fail(f"--{option}", "only used with --scatter (material samples)",
                 getattr(args, option))
    from ..analysis.allowable import allowable
    from ..model.plant import build_plant

    workers = (1 if args.workers is None else
               check_integer("--workers", _integer(args.workers, "--workers", 0), 0, 16))
    plant = build_plant(case, case.mesh.n_modes_dynamics)
    bar = ProgressBar(f"allowable {case.name} for {life:.4g} cycles", "trials", lines=False)
    try:
        res = allowable(plant, life, rtol=rtol, verify=verify, progress=bar,
                        workers=max(workers, 1))
    finally:
        bar.close()
    out = {key: _jsonable(val) for key, val in res.as_dict().items()}
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    print(f"case {case.name}, required life {life:.6g} cycles ({len(res.trials)} evolutions, "
          f"{res.elapsed_s:.1f} s):")
    if res.lam_allowable is None:
        print("  no operating lambda >= 0 reaches the required life")
    else:
        print(f"  allowable lambda = {res.lam_allowable:.5g} (to {rtol:.2g} relative), "
              f"q_inf = {res.q_allowable_pa:.6g} Pa; undamaged lambda_FL = {res.lam_fl:.5g}, "
              f"flutter margin {res.flutter_margin:.2%}")
    if res.lam_fail is not None and res.cycles_at_fail is not None:
        print(f"  at lambda = {res.lam_fail:.5g}: {res.failure_mode} after "
              f"{res.cycles_at_fail:.4g} cycles")
    if not res.monotone:
        print("  note: the evaluated lives were not monotone in lambda (see --json trials)")
    return 0


def _allowable_scatter(args: argparse.Namespace, case: Case, life: float, rtol: float,
                       verify: int) -> int:
    """``aerodamage allowable --samples S --scatter ...``: one allowable per material sample
    through the sweep, their B-basis value and figure."""
    from . import sweep

    if args.scatter is None:
        fail("--samples", "1 without --scatter (the samples would be identical)", args.samples)
    if args.out is None:
        fail("--out", "a FILE.csv or FILE.parquet for the samples' allowables (required "
             "with --scatter)", args.out)
    scatter = parse_scatter(args.scatter)
    samples = _integer(args.samples, "--samples", 1)
    pts = sweep.allowable_points(case, life, samples, scatter, _integer(args.seed, "--seed", 0),
                                 rtol=rtol, verify=verify)
    if args.workers is None:
        args.workers = "2"
    workers = _sweep_output(args)
    where = _sweep_place(args, workers)
    if not args.json:
        print(f"allowable {case.name} for {life:.4g} cycles: {len(pts)} material sample"
              f"{'s' if len(pts) != 1 else ''} on {where} -> {args.out}", file=sys.stderr)
    bar = ProgressBar(f"allowable {case.name}", "samples")
    try:
        res = sweep.run_sweep(pts, args.out, scheduler=args.scheduler, n_workers=workers,
                              progress=bar, task=sweep.run_allowable,
                              columns=sweep.ALLOWABLE_COLUMNS)
    except KeyboardInterrupt:
        bar.close()
        print(f"interrupted: the samples done so far are in {args.out}; run the same command "
              "again to resume", file=sys.stderr)
        raise
    finally:
        bar.close()
    keys = {p.key for p in pts}
    rows = [r for r in sweep.read_results(args.out, sweep.ALLOWABLE_COLUMNS)
            if r["key"] in keys]
    stats = sweep.allowable_statistics(rows)
    figure = None
    if not args.no_plots and stats.n:
        figure = str(sweep.plot_allowables(rows, args.out, stats))
    out = {"case": case.name, "life": life, "samples": samples, "scatter": scatter,
           "seed": int(args.seed), "rtol": rtol, **stats.as_dict(), "figure": figure,
           "sweep": res.as_dict()}
    if args.json:
        print(json.dumps(_json_tree(out), indent=2))
    else:
        print(f"{stats.n} samples with an allowable, {stats.errors} without (invalid "
              f"samples or lost tasks: {res.lost} lost); {res.elapsed_s:.1f} s")
        _print_basis(stats, figure)
    return 1 if res.lost else 0


def _print_basis(stats: AllowableStatistics, figure: str | None) -> None:
    """The B-basis values of ``aerodamage allowable --scatter`` as text."""
    for name, b, unit in (("lambda", stats.lam, ""), ("q_inf", stats.q, " Pa")):
        if b is None:
            continue
        check = ("" if b.osl is None else
                 f"; Anderson-Darling OSL {b.osl:.3f}"
                 f"{' (normality REJECTED at 0.05)' if not b.normal else ''}")
        print(f"  {name}: mean {b.mean:.6g}{unit}, s {b.std:.4g}{unit}, k_B {b.k_b:.4f} -> "
              f"B-basis {b.value:.6g}{unit} (normal model, n = {b.n}){check}")
    if stats.lam is None:
        print("  no B-basis value: it needs at least 2 samples with an allowable")
    if stats.not_monotone:
        print(f"  note: {stats.not_monotone} samples had lives not monotone in lambda")
    if figure is not None:
        print(f"  figure written to {figure}")


def _json_tree(value: Any) -> Any:
    """``value`` with non-finite floats as None, recursively."""
    if isinstance(value, dict):
        return {k: _json_tree(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_json_tree(v) for v in value]
    return _jsonable(value)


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


# ------------------------------------------------------------------------------ sweep
def _needs(module: str, option: str, value: Any, why: str) -> None:
    """Fail naming ``option`` if the optional dependency ``module`` is not installed."""
    if importlib.util.find_spec(module) is None:
        fail(option, f"{why} (pip install 'aerodamage[sweep]')", value)


def _sweep_fmu(args: argparse.Namespace) -> FmuOptions | None:
    """The FMU settings of ``--backend fmu`` (None for the python backend)."""
    from . import sweep

    if args.backend != "fmu":
        if args.fmu is not None:
            fail("--fmu", "only used with --backend fmu", args.fmu)
        return None
    path = Path(args.fmu or sweep.DEFAULT_FMU)
    if not path.is_file():
        fail("--fmu", "an existing FMU file (build it with build_fmu.py)", str(path))
    stop_time = _number(args.fmu_stop_time, "--fmu-stop-time", 0.0, lo_open=True)
    step = _number(args.fmu_step, "--fmu-step", 0.0, lo_open=True)
    if step > stop_time:
        fail("--fmu-step", f"a number <= --fmu-stop-time = {stop_time:g}", step)
    return sweep.fmu_options(path, stop_time=stop_time, step_size=step,
                             time_scale=_number(args.fmu_time_scale, "--fmu-time-scale", 0.0,
                                                lo_open=True))


def _sweep_points(args: argparse.Namespace, case: Case) -> list[SweepPoint]:
    """The points of ``aerodamage sweep``, every option checked."""
    from . import sweep

    lambdas = parse_values(args.lam, "--lambda")
    if min(lambdas) < 0:
        fail("--lambda", "values >= 0", min(lambdas))
    angles = None
    if args.layup_angles is not None:
        angles = parse_values(args.layup_angles, "--layup-angles")
        if max(abs(a) for a in angles) > 360:
            fail("--layup-angles", "ply angles in [-360, 360] degrees",
                 max(angles, key=abs))
    scatter = parse_scatter(args.scatter) if args.scatter is not None else None
    samples = _integer(args.samples, "--samples", 1)
    if samples > 1 and scatter is None:
        fail("--samples", "1 without --scatter (the samples would be identical)", samples)
    seed = _integer(args.seed, "--seed", 0)
    max_cycles = _number(args.max_cycles, "--max-cycles", 1.0)
    return sweep.points(case, lambdas, angles, samples, scatter, seed, max_cycles=max_cycles,
                        evolve=not args.flutter_only, backend=args.backend,
                        fmu=_sweep_fmu(args))


def _sweep_output(args: argparse.Namespace) -> int:
    """Check ``--out`` and the options of where the sweep runs; the number of workers."""
    from . import sweep

    suffix = Path(args.out).suffix.lower()
    if suffix not in sweep.SUFFIXES:
        fail("--out", f"a file name ending in {' or '.join(sweep.SUFFIXES)}", args.out)
    if suffix == ".parquet":
        _needs("pyarrow", "--out", args.out, "a .csv file when pyarrow is not installed")
    workers = _integer(args.workers, "--workers", 0)
    if args.scheduler is not None:
        _needs("distributed", "--scheduler", args.scheduler, "dask.distributed installed")
    elif workers > 0:
        _needs("distributed", "--workers", workers, "0 (serial) without dask.distributed")
    return workers


def _sweep_place(args: argparse.Namespace, workers: int) -> str:
    """Where a sweep runs, for the message before it starts."""
    if args.scheduler is not None:
        return str(args.scheduler)
    return "this process" if workers == 0 else f"a local cluster of {workers} workers"


def _run_sweep(args: argparse.Namespace, pts: list[SweepPoint], workers: int,
               label: str) -> SweepSummary:
    """Run the sweep with a progress bar; on an interrupt, say how to resume."""
    from . import sweep

    bar = ProgressBar(label, "points")
    try:
        return sweep.run_sweep(pts, args.out, scheduler=args.scheduler, n_workers=workers,
                               progress=bar)
    except KeyboardInterrupt:
        bar.close()  # before the message, which would otherwise land on the bar's line
        print(f"sweep interrupted: the rows written so far are in {args.out}; run the same "
              "command again to resume", file=sys.stderr)
        raise
    finally:
        bar.close()


def cmd_sweep(args: argparse.Namespace) -> int:
    from . import sweep

    case = load_case(args.case)
    pts = _sweep_points(args, case)
    workers = _sweep_output(args)
    where = _sweep_place(args, workers)
    if not args.json:
        print(f"sweep {case.name}: {len(pts)} point{'s' if len(pts) != 1 else ''} "
              f"({args.backend}) on {where} -> {args.out}", file=sys.stderr)
    res = _run_sweep(args, pts, workers, f"sweep {case.name}")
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
    parser = _Parser(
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
    p.add_argument("--all-modes", action="store_true",
                   help="carry on past a material failure (saturation, ply_strength) and "
                        "report when each further mode is reached (cycle-jump only)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.add_argument("--plot", metavar="FILE.png", default=None,
                   help="write lambda_FL and damage against cycles")
    p.set_defaults(func=cmd_evolve)

    p = sub.add_parser("allowable", help="largest operating lambda meeting a required life "
                                         "(and its B-basis value under material scatter)")
    p.add_argument("case", help="preset name or a TOML file")
    p.add_argument("--life", required=True, metavar="N",
                   help="required life in load cycles (>= 1)")
    p.add_argument("--rtol", default="1e-3", metavar="R",
                   help="relative tolerance of the allowable lambda (default 1e-3 = 0.1%%)")
    p.add_argument("--verify", default="0", metavar="K",
                   help="extra points checked below the answer, over 20%% of it (0-20; "
                        "default 0)")
    p.add_argument("--samples", default="1", metavar="S",
                   help="material samples (with --scatter): one allowable each, and their "
                        "B-basis value")
    p.add_argument("--scatter", default=None, metavar="NAME=CV,...",
                   help="lognormal scatter of E1, E2, G12, nu12, rho, k as in sweep, e.g. "
                        "E2=5%%,k=20%%")
    p.add_argument("--seed", default="0", help="random seed of the samples (default 0)")
    p.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                   help="run the samples on this Dask cluster (default: a LocalCluster)")
    p.add_argument("--workers", default=None, metavar="N",
                   help="worker processes: one case evaluates N trials at once (default "
                        "1: one at a time, in this process); with --scatter the "
                        "LocalCluster's workers (default 2; 0: serial, no Dask)")
    p.add_argument("--out", default=None, metavar="FILE.csv|FILE.parquet",
                   help="the samples' allowables, one row each (required with --scatter; "
                        "an existing file is resumed)")
    p.add_argument("--no-plots", action="store_true",
                   help="do not write FILE-allowable.png (with --scatter)")
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_allowable)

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
    """Run the command line ``argv`` (default: ``sys.argv[1:]``); returns the exit status.

    0: done; 1: a sweep lost points; 2: a usage error, an invalid case or option value
    (one line on stderr); 130: interrupted. Any other exception propagates: it is a bug.
    """
    try:
        args = build_parser().parse_args(argv)
        return int(args.func(args))
    except (UsageError, InvalidValueError, CaseError) as exc:
        return _fail(str(exc).splitlines()[0] if str(exc) else type(exc).__name__)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
