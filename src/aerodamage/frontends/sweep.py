"""Parameter studies at scale: Dask-distributed sweeps of flutter and damage evolution.

A sweep is a list of :class:`SweepPoint` s built by :func:`points` -- the product of

* operating points λ̄ (the nondimensional dynamic pressure of Eq. 5, always referred to the
  *nominal* case's D_R = E2 h³, so that every material sample of one λ̄ flies at the same
  dynamic pressure q),
* layups: an angle θ replaces the angle of the two outer plies (bottom and top) of the case's
  layup, the inner plies keep theirs. For the ``paper-cantilever`` preset, [0/90]s, that is
  the [θ/90]s family (θ = 0 is the preset itself); ply thicknesses are unchanged,
* material samples ("scatter"): each sample s draws one multiplicative factor per scattered
  quantity, lognormal with mean 1 and the given coefficient of variation cv
  (σ_ln = sqrt(ln(1 + cv²)), factor = exp(σ_ln z − σ_ln²/2), z standard normal from
  ``numpy.random.default_rng([seed, s, j])``, j the quantity's index in
  :data:`SCATTER_KEYS`). A sample is one specimen: the same factors at every λ̄ and layup
  (common random numbers), and adding a quantity to the scatter leaves the others' draws
  unchanged. ``E1``, ``E2``, ``G12``, ``nu12`` scale the lamina constants, ``rho`` the
  density (at a fixed flight condition μ = ρ∞ a/(ρ h), so μ/M is divided by the same
  factor), ``k`` the damage-law rate coefficient (``DamageLaw.scaled``).

:func:`run_point` (the library: ``model.flutter_summary`` of the undamaged plate, then
``evolution.evolve`` with the cycle-jump method up to ``max_cycles``) and
:func:`run_point_fmu` (the same point simulated by ``DamagedCompositePlate.fmu`` under FMPy,
a constant q∞ and a ``time_scale`` so that a short run stands for a long life) are pure,
top-level functions of one point returning one row (:data:`COLUMNS`). A point whose case is
invalid (e.g. a sample with ν12 >= sqrt(E1/E2)) gives a row with ``error`` set instead of
raising: the sweep goes on and the row counts as done.

:func:`run_sweep` runs the points on a Dask cluster -- a ``LocalCluster`` (processes, one
thread per worker, single-threaded BLAS, loopback) by default, or an existing cluster given
by its scheduler address -- with ``Client.submit`` / ``as_completed``, and writes each row
the moment it arrives:

* ``FILE.csv``: appended and flushed (fsync) row by row; a line cut by an interrupt is
  dropped when the sweep resumes;
* ``FILE.parquet``: each row is an atomically written part file in ``FILE.parquet.parts/``
  (a single parquet file cannot be appended to); when the sweep ends the parts and any
  earlier ``FILE.parquet`` are consolidated into ``FILE.parquet`` and the parts removed.

Each point has a stable key (a hash of everything that determines its row: the nominal case,
λ̄, θ, the sample and its factors, the backend and its settings, ``max_cycles``), so a sweep
rerun into the same output skips the points already written and computes only the missing
ones. At the end the output is rewritten in the order of the points (rows of other points
already in the file are kept, after them). A worker that dies mid-task loses nothing: the
scheduler reschedules its tasks (``distributed.scheduler.allowed-failures``, 3 by default);
``retries`` re-runs tasks that raised. The key hashes the inputs, not the code: after a
change of the physics, write to a new file. On an existing cluster the workers need the same
``aerodamage`` installed (and fmpy for the FMU backend, whose FMU is shipped to them by a
worker plugin); start them with one thread each (``dask worker --nthreads 1``).

Heavy imports (dask, fmpy, pyarrow, matplotlib) happen inside the functions that need them.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import os
import shutil
import socket
import sys
import tempfile
import time
import uuid
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ..case.loader import Case

#: quantities that can be scattered (``--scatter NAME=CV``), in the order of their draws
SCATTER_KEYS: tuple[str, ...] = ("E1", "E2", "G12", "nu12", "rho", "k")
#: the backends: the library itself, or the FMU under FMPy
BACKENDS: tuple[str, ...] = ("python", "fmu")
#: default cycle limit of the evolution of each point
DEFAULT_MAX_CYCLES = 1e7
#: the FMU that build_fmu.py writes, relative to the working directory (the repository root)
DEFAULT_FMU = Path("models") / "DamagedCompositePlate.fmu"
#: environment of the LocalCluster's workers: one BLAS thread each (the matrices are small)
WORKER_ENV = {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}

#: the output columns and their types (CSV and parquet); None / empty = not applicable
COLUMNS: tuple[tuple[str, type], ...] = (
    ("key", str),             # stable hash of the point's parameters (resume)
    ("backend", str),         # "python" (library) or "fmu"
    ("case", str),            # the case's name
    ("lambda", float),        # operating λ̄, referred to the nominal case's D_R
    ("theta_deg", float),     # outer-ply angle of the layup used
    ("layup", str),           # the layup used, bottom ply first, e.g. "15/90/90/15"
    ("sample", int),          # material sample number (0 without scatter)
    ("E1_factor", float),     # scatter factors (1 when not scattered)
    ("E2_factor", float),
    ("G12_factor", float),
    ("nu12_factor", float),
    ("rho_factor", float),
    ("k_factor", float),
    ("lambda_cr", float),     # undamaged coalescence/divergence λ̄_CR (nominal reference)
    ("kind_cr", str),         # "coalescence" | "divergence"
    ("lambda_fl", float),     # undamaged flutter boundary λ̄_FL (nominal reference)
    ("failed", bool),         # λ̄_FL fell to the operating λ̄ within max_cycles
    ("saturated", bool),      # damage stopped growing (no failure possible)
    ("cycles_to_failure", float),  # time to failure in load cycles (empty: no failure)
    ("cycles", float),        # cycles simulated
    ("xi_max", float),        # final damage, max and mean over elements and plies
    ("xi_mean", float),
    ("lambda_fl_end", float),  # λ̄_FL of the final damage state (nominal reference)
    ("n_evaluations", int),   # gust periods solved (python) or FMU steps (fmu)
    ("error", str),           # why the point has no result (empty: none)
    ("wall_time_s", float),   # time spent on the point
    ("host", str),            # where it ran
    ("pid", int),
)
COLUMN_NAMES: tuple[str, ...] = tuple(name for name, _ in COLUMNS)
#: columns that depend on where and how fast a point ran (not on the physics)
RUN_COLUMNS: tuple[str, ...] = ("wall_time_s", "host", "pid")


# ----------------------------------------------------------------------------- points
@dataclass(frozen=True)
class FmuOptions:
    """How :func:`run_point_fmu` simulates a point with the FMU.

    path : the FMU file (the workers use a copy shipped by :func:`run_sweep` when they cannot
        read it); sha256 : its content hash (part of the points' keys; :func:`fmu_options`).
    stop_time : simulated time [s]; step_size : communication step [s].
    time_scale : fatigue cycles per response cycle (the FMU's ``time_scale``).
    flutter_update_interval : simulated time [s] between damage updates.
    """

    path: str
    sha256: str
    stop_time: float = 1.0
    step_size: float = 0.002
    time_scale: float = 100.0
    flutter_update_interval: float = 0.05

    def __post_init__(self) -> None:
        for name in ("stop_time", "step_size", "time_scale", "flutter_update_interval"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (
                    math.isfinite(v) and v > 0):
                raise ValueError(f"fmu {name} = {v!r}: must be a finite number > 0")
        if self.step_size > self.stop_time:
            raise ValueError(f"fmu step_size = {self.step_size!r}: must be <= stop_time "
                             f"= {self.stop_time!r}")


def fmu_options(path: str | os.PathLike[str] = DEFAULT_FMU, **settings: float) -> FmuOptions:
    """:class:`FmuOptions` for the FMU at ``path`` (its hash computed here); ValueError if the
    file does not exist."""
    p = Path(path)
    if not p.is_file():
        raise ValueError(f"--fmu: no such file {str(p)!r} (build it with build_fmu.py)")
    return FmuOptions(path=str(p.resolve()), sha256=_file_sha256(p), **settings)


@dataclass(frozen=True)
class SweepPoint:
    """One point of a sweep (immutable, picklable).

    case : the nominal case; lam : operating λ̄ (nominal D_R); theta : outer-ply angle [deg]
    or None (the case's layup); sample : material sample number; factors : ((name, factor),
    ...) for the scattered quantities of :data:`SCATTER_KEYS`; max_cycles : evolution cycle
    limit; evolve : False for the flutter analysis only; backend : "python" or "fmu";
    fmu : the FMU settings (backend "fmu"). ``key`` is derived from all of these.
    """

    case: Case
    lam: float
    theta: float | None = None
    sample: int = 0
    factors: tuple[tuple[str, float], ...] = ()
    max_cycles: float = DEFAULT_MAX_CYCLES
    evolve: bool = True
    backend: str = "python"
    fmu: FmuOptions | None = None
    key: str = field(default="", init=False, compare=False)

    def __post_init__(self) -> None:
        if self.backend not in BACKENDS:
            raise ValueError(f"backend = {self.backend!r}: must be one of {', '.join(BACKENDS)}")
        if self.backend == "fmu" and self.fmu is None:
            raise ValueError("fmu: backend 'fmu' needs FmuOptions")
        object.__setattr__(self, "key", self._hash())

    def _hash(self) -> str:
        nominal = replace(self.case, name="", description="", source="")
        fmu = None
        if self.backend == "fmu" and self.fmu is not None:
            fmu = {k: v for k, v in vars(self.fmu).items() if k != "path"}
        spec = {"case": repr(nominal), "lam": repr(float(self.lam)),
                "theta": None if self.theta is None else repr(float(self.theta)),
                "sample": self.sample, "factors": [[k, repr(float(v))] for k, v in self.factors],
                "max_cycles": repr(float(self.max_cycles)), "evolve": self.evolve,
                "backend": self.backend, "fmu": fmu}
        text = json.dumps(spec, sort_keys=True)
        return hashlib.sha256(text.encode("utf-8")).hexdigest()[:20]

    def factor(self, name: str) -> float:
        """The scatter factor of ``name`` (1.0 when not scattered)."""
        return float(dict(self.factors).get(name, 1.0))

    def angles(self) -> tuple[float, ...]:
        """Ply angles of the point's layup (θ on the two outer plies)."""
        angles = list(self.case.layup.angles_deg)
        if self.theta is not None:
            angles[0] = angles[-1] = float(self.theta)
        return tuple(angles)

    def point_case(self) -> Case:
        """The case of this point: the nominal case with its layup and material sample
        (ValueError if the sample is not a physical lamina)."""
        c = self.case
        if self.theta is not None:
            c = replace(c, layup=replace(c.layup, angles_deg=self.angles()))
        if self.factors:
            f = self.factor
            lam = c.material
            mat = replace(lam, E1=lam.E1 * f("E1"), E2=lam.E2 * f("E2"), G12=lam.G12 * f("G12"),
                          nu12=lam.nu12 * f("nu12"), rho=lam.rho * f("rho"))
            aero = replace(c.aero, mu_over_mach=c.aero.mu_over_mach / f("rho"))
            c = replace(c, material=mat, aero=aero, damage_law=c.damage_law.scaled(f("k")))
        return c

    def d_r_ratio(self) -> float:
        """D_R of the point's sample over the nominal D_R (the factor of E2: h is fixed)."""
        return self.factor("E2")


def _check_values(values: Iterable[float], what: str, *, lo: float | None = None
                  ) -> list[float]:
    out = []
    for v in values:
        if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
            raise ValueError(f"{what}: expected numbers, got {v!r}")
        fv = float(v)
        if not math.isfinite(fv) or (lo is not None and fv < lo):
            raise ValueError(f"{what}: {fv!r} is out of range (need a finite number"
                             f"{f' >= {lo:g}' if lo is not None else ''})")
        out.append(fv)
    if not out:
        raise ValueError(f"{what}: need at least one value")
    return out


def scatter_factors(scatter: Mapping[str, float] | None, sample: int, seed: int
                    ) -> tuple[tuple[str, float], ...]:
    """The factors of one material sample: lognormal, mean 1, coefficient of variation
    ``scatter[name]``, from ``default_rng([seed, sample, SCATTER_KEYS.index(name)])``."""
    out = []
    for name, cv in sorted((scatter or {}).items(), key=lambda kv: SCATTER_KEYS.index(kv[0])):
        z = float(np.random.default_rng([seed, sample, SCATTER_KEYS.index(name)])
                  .standard_normal())
        s = math.sqrt(math.log1p(cv * cv))
        out.append((name, math.exp(s * z - 0.5 * s * s)))
    return tuple(out)


def points(case: Case, lambdas: Sequence[float], layup_angles: Sequence[float] | None = None,
           samples: int = 1, scatter: Mapping[str, float] | None = None, seed: int = 0, *,
           max_cycles: float = DEFAULT_MAX_CYCLES, evolve: bool = True,
           backend: str = "python", fmu: FmuOptions | None = None) -> list[SweepPoint]:
    """The points of a sweep: every layup angle x every sample x every λ̄ (in that nesting
    order; duplicates removed).

    layup_angles : outer-ply angles θ [deg] (None: the case's layup).
    samples, scatter, seed : ``samples`` material samples with the coefficients of variation
        ``scatter`` ({name: cv}, names from :data:`SCATTER_KEYS`); without scatter
        ``samples`` must be 1.
    max_cycles, evolve, backend, fmu : see :class:`SweepPoint`.
    Raises ValueError naming the offending argument.
    """
    lams = _check_values(lambdas, "lambdas", lo=0.0)
    thetas: list[float | None] = [None]
    if layup_angles is not None:
        thetas = list(_check_values(layup_angles, "layup_angles"))
        if any(abs(t) > 360.0 for t in thetas):
            raise ValueError("layup_angles: ply angles must be in [-360, 360] degrees")
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
        raise ValueError(f"samples: expected an integer >= 1, got {samples!r}")
    scatter = dict(scatter or {})
    for name, cv in scatter.items():
        if name not in SCATTER_KEYS:
            raise ValueError(f"scatter: unknown quantity {name!r}; known: "
                             f"{', '.join(SCATTER_KEYS)}")
        if not (isinstance(cv, (int, float)) and math.isfinite(cv) and 0.0 <= cv <= 1.0):
            raise ValueError(f"scatter: {name} = {cv!r}: the coefficient of variation must "
                             "be in [0, 100%]")
    if samples > 1 and not scatter:
        raise ValueError(f"samples: {samples} samples need a scatter (identical otherwise)")
    if not (isinstance(max_cycles, (int, float)) and math.isfinite(max_cycles)
            and max_cycles >= 1):
        raise ValueError(f"max_cycles: {max_cycles!r}: must be a finite number >= 1")
    out: dict[str, SweepPoint] = {}
    for theta in thetas:
        for s in range(samples):
            factors = scatter_factors(scatter, s, seed) if scatter else ()
            for lam in lams:
                p = SweepPoint(case=case, lam=lam, theta=theta, sample=s, factors=factors,
                               max_cycles=float(max_cycles), evolve=evolve, backend=backend,
                               fmu=fmu if backend == "fmu" else None)
                out.setdefault(p.key, p)
    return list(out.values())


# ----------------------------------------------------------------------- one point
def _base_row(point: SweepPoint) -> dict[str, Any]:
    row: dict[str, Any] = dict.fromkeys(COLUMN_NAMES)
    angles = point.angles()
    row.update(key=point.key, backend=point.backend, case=point.case.name,
               theta_deg=float(angles[0]), layup="/".join(f"{a:g}" for a in angles),
               sample=int(point.sample), error="")
    row["lambda"] = float(point.lam)
    for name in SCATTER_KEYS:
        row[f"{name}_factor"] = point.factor(name)
    return row


def _finish_row(row: dict[str, Any], t0: float) -> dict[str, Any]:
    row["wall_time_s"] = time.perf_counter() - t0
    row["host"] = socket.gethostname()
    row["pid"] = os.getpid()
    return row


def _error_text(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def run_point(point: SweepPoint) -> dict[str, Any]:
    """Flutter analysis and damage evolution of one point with the library (a row of
    :data:`COLUMNS`).

    ``model.flutter_summary`` of the undamaged plate of the point's case (λ̄_CR, λ̄_FL), then
    ``evolution.evolve`` (cycle-jump) at the operating λ̄ of the point's dynamic pressure up
    to ``max_cycles``. λ̄ values are referred to the nominal case's D_R. A point whose case
    is invalid gives a row with ``error`` set.
    """
    if point.backend == "fmu":
        return run_point_fmu(point)
    t0 = time.perf_counter()
    row = _base_row(point)
    try:
        row.update(_python_results(point))
    except ValueError as exc:  # includes CaseError: an invalid sample or layup
        row["error"] = _error_text(exc)
    return _finish_row(row, t0)


def _python_results(point: SweepPoint) -> dict[str, Any]:
    from ..analysis.evolution import evolve
    from ..model.assembly import build_model, flutter_summary
    from ..model.plant import build_plant

    case = point.point_case()
    ratio = point.d_r_ratio()
    fs = flutter_summary(build_model(case))
    out: dict[str, Any] = {"lambda_cr": fs.lambda_cr * ratio, "kind_cr": fs.kind_cr,
                           "lambda_fl": fs.lambda_fl * ratio}
    if not point.evolve:  # a flutter map: no failure question asked
        return out
    plant = build_plant(case, case.mesh.n_modes_dynamics)
    res = evolve(plant, point.lam / ratio, law=case.damage_law, max_cycles=point.max_cycles)
    out.update(failed=bool(res.failed), saturated=bool(res.saturated),
               cycles_to_failure=(None if res.cycles_to_failure is None
                                  else float(res.cycles_to_failure)),
               cycles=float(res.cycles), xi_max=float(res.xi.max()),
               xi_mean=float(res.xi.mean()),
               lambda_fl_end=float(res.lambda_fl_history[-1][1]) * ratio,
               n_evaluations=int(res.n_evaluations))
    return out


# ------------------------------------------------------------------------ FMU backend
_SHA_CACHE: dict[tuple[str, int, int], str] = {}
_UNPACKED: dict[str, tuple[str, Any]] = {}


def _file_sha256(path: Path) -> str:
    st = path.stat()
    k = (str(path.resolve()), st.st_mtime_ns, st.st_size)
    if k not in _SHA_CACHE:
        _SHA_CACHE[k] = hashlib.sha256(path.read_bytes()).hexdigest()
    return _SHA_CACHE[k]


def _shipped_name(sha: str) -> str:
    return f"aerodamage-{sha[:32]}.fmu"


def _local_fmu(opts: FmuOptions) -> Path:
    """The FMU on this machine: the copy shipped to this Dask worker, else ``opts.path``
    (checked against ``opts.sha256``)."""
    try:
        from distributed import get_worker

        cand = Path(get_worker().local_directory) / _shipped_name(opts.sha256)
        if cand.is_file():
            return cand
    except (ImportError, ValueError):  # no dask, or not inside a worker
        pass
    p = Path(opts.path)
    if not p.is_file():
        raise ValueError(f"fmu: {opts.path!r} is not readable here and no copy was shipped")
    if _file_sha256(p) != opts.sha256:
        raise ValueError(f"fmu: {opts.path!r} changed since the sweep was set up")
    return p


def _unpacked(opts: FmuOptions) -> tuple[str, Any]:
    """(unzip directory, model description) of the FMU, unpacked once per process."""
    hit = _UNPACKED.get(opts.sha256)
    if hit is not None and Path(hit[0]).is_dir():
        return hit
    import atexit

    from fmpy import extract, read_model_description

    path = _local_fmu(opts)
    target = tempfile.mkdtemp(prefix="aerodamage-fmu-")
    atexit.register(shutil.rmtree, target, True)
    unzip = extract(str(path), target)
    hit = (unzip, read_model_description(str(path)))
    _UNPACKED[opts.sha256] = hit
    return hit


def fmu_start_values(case: Case, opts: FmuOptions) -> dict[str, Any]:
    """Start values of DamagedCompositePlate.fmu that describe ``case`` (its parameters are
    named as in the TOML case file) and the simulator settings of ``opts``.

    The lamina is passed as ``orthotropic`` (all nine constants), the damage law by its k.
    ValueError for what the FMU cannot take (per-ply thicknesses, a sampled gust history).
    """
    thick = set(case.layup.ply_thickness)
    if len(thick) != 1:
        raise ValueError("fmu: the FMU takes one ply thickness for all plies")
    if case.gust.history is not None:
        raise ValueError("fmu: the FMU's built-in gust is harmonic (no sampled history)")
    lam, law, g = case.material, case.damage_law, case.gust
    values: dict[str, Any] = {
        "geometry.model": case.geometry.model, "geometry.chord": case.geometry.chord,
        "geometry.span": case.geometry.span,
        "layup.angles_deg": "/".join(repr(float(a)) for a in case.layup.angles_deg),
        "layup.ply_thickness": thick.pop(),
        "material.type": "orthotropic", "material.name": lam.name,
        "aero.mach": case.aero.mach, "aero.mu_over_mach": case.aero.mu_over_mach,
        "aero.flow_angle_deg": case.aero.flow_angle_deg,
        "aero.damping_form": case.aero.damping_form,
        "mesh.nx": case.mesh.nx, "mesh.ny": case.mesh.ny, "mesh.n_modes": case.mesh.n_modes,
        "mesh.n_modes_dynamics": case.mesh.n_modes_dynamics,
        "damage.xi_uniform": case.xi_uniform, "damage.use_k": True, "damage.k": law.k,
        "damage.n": law.n, "damage.xi_sat": law.xi_sat, "damage.threshold": law.sigma_ref,
        "damage.C_m": law.C_m, "damage.V_L": law.V_L, "damage.alpha_ref": law.alpha_ref,
        "gust.kind": g.kind, "gust.amplitude": g.amplitude, "gust.omega": g.omega,
        "time_scale": opts.time_scale, "flutter_update_interval": opts.flutter_update_interval,
        "max_substep": 0.0,
    }
    for key in ("E1", "E2", "nu12", "G12", "rho", "C3", "C8", "C13", "C16"):
        values[f"material.{key}"] = float(getattr(lam, key))
    for key, kind in case.edges:
        values[f"edges.{key}"] = kind
    return values


def run_point_fmu(point: SweepPoint) -> dict[str, Any]:
    """One point simulated by DamagedCompositePlate.fmu under FMPy (a row of :data:`COLUMNS`).

    The FMU gets the point's case as start values, a constant q∞ for the point's λ̄ (nominal
    D_R) and its built-in gust, and is stepped until it fails (the step returns fmi2Discard
    with ``failed`` set), the cycle count reaches ``max_cycles`` or ``stop_time``. Reported:
    ``lambda_fl`` at the start (undamaged) and ``lambda_fl_end``, ``cycles`` and
    ``cycles_to_failure`` (the FMU's cycle count at failure, resolved to ``time_scale``
    cycles), ``xi_max``/``xi_mean`` at the end, ``n_evaluations`` = steps taken.
    """
    t0 = time.perf_counter()
    row = _base_row(point)
    try:
        row.update(_fmu_results(point))
    except ValueError as exc:
        row["error"] = _error_text(exc)
    return _finish_row(row, t0)


def _fmu_results(point: SweepPoint) -> dict[str, Any]:
    from fmpy import calloc, free
    from fmpy.fmi1 import FMICallException
    from fmpy.fmi2 import (
        FMU2Slave,
        fmi2CallbackAllocateMemoryTYPE,
        fmi2CallbackFreeMemoryTYPE,
        fmi2CallbackFunctions,
        fmi2CallbackLoggerTYPE,
    )

    from ..kernels.aero import dynamic_pressure

    opts = point.fmu
    if opts is None:
        raise ValueError("fmu: the point has no FMU settings")
    case = point.point_case()
    ratio = point.d_r_ratio()
    unzip, md = _unpacked(opts)
    variables = {v.name: v for v in md.modelVariables}
    nominal = point.case
    d_r = nominal.material.E2 * nominal.layup.thickness**3
    values = fmu_start_values(case, opts)
    values["q_inf"] = float(dynamic_pressure(point.lam, nominal.aero.mach,
                                             nominal.geometry.chord, d_r))
    values["gust_velocity"] = values["gust_pressure"] = 0.0
    messages: list[tuple[int, str]] = []

    def logger(env: Any, name: Any, status: int, category: Any, message: bytes) -> None:
        messages.append((int(status), message.decode("utf-8", "replace")))

    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(logger)
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip,
                    modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName=f"sweep-{point.key}")
    fmu.instantiate(callbacks=callbacks, loggingOn=True)

    def setv(name: str, value: Any) -> None:
        v = variables.get(name)
        if v is None:
            raise ValueError(f"fmu: the FMU has no variable {name!r}")
        vr = [v.valueReference]
        if v.type == "Real":
            fmu.setReal(vr, [float(value)])
        elif v.type == "Integer":
            fmu.setInteger(vr, [int(value)])
        elif v.type == "Boolean":
            fmu.setBoolean(vr, [bool(value)])
        else:
            fmu.setString(vr, [str(value)])

    def getv(name: str) -> float:
        v = variables[name]
        if v.type == "Boolean":
            return float(bool(fmu.getBoolean([v.valueReference])[0]))
        return float(fmu.getReal([v.valueReference])[0])

    def errors() -> str:
        errs = [m for s, m in messages if s >= 3]
        return errs[0] if errs else ""

    try:
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        for name, value in values.items():
            setv(name, value)
        try:
            fmu.exitInitializationMode()
        except FMICallException:
            raise ValueError(f"fmu: initialisation failed: {errors()}") from None
        if errors():
            raise ValueError(f"fmu: {errors()}")
        lam_fl0 = getv("lambda_fl") * ratio
        t, n_steps, failed = 0.0, 0, False
        n_total = max(1, round(opts.stop_time / opts.step_size))
        while n_steps < n_total:
            try:
                fmu.doStep(t, opts.step_size)
            except FMICallException:
                if getv("failed"):
                    failed = True
                    n_steps += 1
                    break
                raise ValueError(f"fmu: step at t = {t:g} s discarded: "
                                 f"{errors() or 'no message'}") from None
            n_steps += 1
            t = n_steps * opts.step_size
            if getv("cycles") >= point.max_cycles:
                break
        cycles = getv("cycles")
        return {"lambda_fl": lam_fl0, "failed": failed, "saturated": False,
                "cycles_to_failure": cycles if failed else None, "cycles": cycles,
                "xi_max": getv("xi_max"), "xi_mean": getv("xi_mean"),
                "lambda_fl_end": getv("lambda_fl") * ratio, "n_evaluations": n_steps}
    finally:
        try:
            fmu.terminate()
        except Exception:  # a failed instance may refuse: free it anyway
            pass
        fmu.freeInstance()


def _fmu_plugin(opts: FmuOptions) -> Any:
    """A Dask worker plugin that writes the FMU into each worker's local directory (so a
    remote cluster needs no shared file system); :func:`_local_fmu` finds it there."""
    from distributed.diagnostics.plugin import WorkerPlugin

    class ShipFmu(WorkerPlugin):
        name = f"aerodamage-fmu-{opts.sha256[:16]}"

        def __init__(self, data: bytes, filename: str) -> None:
            self.data = data
            self.filename = filename

        def setup(self, worker: Any) -> None:
            target = Path(worker.local_directory) / self.filename
            if not target.is_file():
                tmp = target.with_suffix(f".tmp{os.getpid()}")
                tmp.write_bytes(self.data)
                os.replace(tmp, target)

    return ShipFmu(Path(opts.path).read_bytes(), _shipped_name(opts.sha256))


# ------------------------------------------------------------------------- output files
def _convert(value: str, kind: type) -> Any:
    if value == "":
        return "" if kind is str else None
    if kind is bool:
        return value == "True"
    if kind is int:
        return int(value)
    if kind is float:
        return float(value)
    return value


def _to_text(value: Any) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(value)
    return str(value)


class _CsvSink:
    """A CSV output appended row by row (flushed and fsynced)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._fh: Any = None
        self._writer: Any = None

    def finished_keys(self) -> set[str]:
        if not self.path.is_file():
            return set()
        self._repair()
        return {r["key"] for r in self.read()}

    def _repair(self) -> None:
        """Drop a last line cut short by an interrupt."""
        data = self.path.read_bytes()
        if data and not data.endswith(b"\n"):
            with open(self.path, "r+b") as fh:
                fh.truncate(data.rfind(b"\n") + 1)

    def read(self) -> list[dict[str, Any]]:
        if not self.path.is_file() or self.path.stat().st_size == 0:
            return []
        with open(self.path, newline="", encoding="utf-8") as fh:
            reader = csv.reader(fh)
            header = next(reader, None)
            if header is None:
                return []
            if tuple(header) != COLUMN_NAMES:
                raise ValueError(f"--out: {self.path} is not a sweep output with the columns "
                                 "of this version; choose another file")
            rows = []
            for line in reader:
                if len(line) != len(COLUMNS):
                    continue
                rows.append({n: _convert(v, k) for (n, k), v in zip(COLUMNS, line,
                                                                     strict=True)})
        return rows

    def write(self, row: Mapping[str, Any]) -> None:
        if self._fh is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            new = not self.path.is_file() or self.path.stat().st_size == 0
            self._fh = open(self.path, "a", newline="", encoding="utf-8")
            self._writer = csv.writer(self._fh)
            if new:
                self._writer.writerow(COLUMN_NAMES)
        self._writer.writerow([_to_text(row.get(n)) for n in COLUMN_NAMES])
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def finish(self, order: Mapping[str, int]) -> None:
        """Rewrite the file in the order of the points (atomically)."""
        self.close()
        rows = _ordered(self.read(), order)
        if not rows:
            return
        tmp = self.path.with_name(f".{self.path.name}.tmp{os.getpid()}")
        with open(tmp, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(COLUMN_NAMES)
            for r in rows:
                w.writerow([_to_text(r.get(n)) for n in COLUMN_NAMES])
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, self.path)


def _arrow_schema() -> Any:
    import pyarrow as pa

    kinds = {str: pa.string(), float: pa.float64(), int: pa.int64(), bool: pa.bool_()}
    return pa.schema([(n, kinds[k]) for n, k in COLUMNS])


class _ParquetSink:
    """A parquet output: one part file per row in ``FILE.parquet.parts/`` while the sweep
    runs, consolidated into ``FILE.parquet`` at the end."""

    def __init__(self, path: Path) -> None:
        try:
            import pyarrow  # noqa: F401
        except ImportError:
            raise ValueError("--out: writing parquet needs pyarrow "
                             "(pip install 'aerodamage[sweep]'), or use a .csv file") from None
        self.path = path
        self.parts = path.with_name(path.name + ".parts")

    def _part_files(self) -> list[Path]:
        if not self.parts.is_dir():
            return []
        return sorted(self.parts.glob("part-*.parquet"))

    def finished_keys(self) -> set[str]:
        keys = {p.stem[len("part-"):] for p in self._part_files()}
        if self.path.is_file():
            import pyarrow.parquet as pq

            keys.update(pq.read_table(self.path, columns=["key"]).column("key").to_pylist())
        return keys

    def read(self) -> list[dict[str, Any]]:
        import pyarrow.parquet as pq

        rows: list[dict[str, Any]] = []
        if self.path.is_file():
            rows.extend(pq.read_table(self.path).to_pylist())
        for p in self._part_files():
            rows.extend(pq.read_table(p).to_pylist())
        seen: set[str] = set()
        out = []
        for r in rows:
            if r["key"] not in seen:
                seen.add(r["key"])
                out.append({n: r.get(n) for n in COLUMN_NAMES})
        return out

    def write(self, row: Mapping[str, Any]) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        self.parts.mkdir(parents=True, exist_ok=True)
        table = pa.Table.from_pylist([{n: row.get(n) for n in COLUMN_NAMES}],
                                     schema=_arrow_schema())
        final = self.parts / f"part-{row['key']}.parquet"
        tmp = self.parts / f".tmp-{row['key']}-{os.getpid()}"
        pq.write_table(table, tmp)
        os.replace(tmp, final)

    def close(self) -> None:
        pass

    def finish(self, order: Mapping[str, int]) -> None:
        """Consolidate the parts (and an earlier FILE.parquet) into FILE.parquet."""
        import pyarrow as pa
        import pyarrow.parquet as pq

        rows = _ordered(self.read(), order)
        if rows:
            tmp = self.path.with_name(f".{self.path.name}.tmp{os.getpid()}")
            pq.write_table(pa.Table.from_pylist(rows, schema=_arrow_schema()), tmp)
            os.replace(tmp, self.path)
        shutil.rmtree(self.parts, ignore_errors=True)


def _ordered(rows: list[dict[str, Any]], order: Mapping[str, int]) -> list[dict[str, Any]]:
    """``rows`` without repeated keys (the first kept), in the order of the points, rows of
    other points last."""
    first: dict[str, int] = {}
    for i, r in enumerate(rows):
        first.setdefault(r["key"], i)
    n = len(order)
    idx = sorted(first.values(), key=lambda i: (order.get(rows[i]["key"], n), i))
    return [rows[i] for i in idx]


def _sink(out: str | os.PathLike[str]) -> _CsvSink | _ParquetSink:
    path = Path(out)
    suffix = path.suffix.lower()
    if suffix == ".csv":
        return _CsvSink(path)
    if suffix == ".parquet":
        return _ParquetSink(path)
    raise ValueError(f"--out: {str(out)!r} must end in .csv or .parquet")


def read_results(out: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """The rows of a sweep output (CSV, or parquet with any parts not yet consolidated),
    typed as in :data:`COLUMNS` (None for empty values)."""
    return _sink(out).read()


# ---------------------------------------------------------------------------- the sweep
@dataclass(frozen=True)
class SweepSummary:
    """What :func:`run_sweep` did.

    total : points asked for; skipped : already in the output (resumed); computed : rows
    written now; error_rows : of those, rows with ``error`` set (an invalid case);
    lost : tasks that raised or whose workers kept dying (not written: a rerun retries them);
    elapsed_s : wall time; threads : worker threads (0: serial, in this process).
    """

    out: str
    total: int
    skipped: int
    computed: int
    error_rows: int
    lost: int
    elapsed_s: float
    threads: int
    lost_messages: tuple[str, ...] = ()

    @property
    def throughput(self) -> float:
        """Points computed per second."""
        return self.computed / self.elapsed_s if self.elapsed_s > 0 else math.nan

    def as_dict(self) -> dict[str, Any]:
        """The summary as a JSON-able dict."""
        d = {k: getattr(self, k) for k in ("out", "total", "skipped", "computed", "error_rows",
                                           "lost", "elapsed_s", "threads")}
        d["points_per_s"] = self.throughput
        d["lost_messages"] = list(self.lost_messages)
        return d


def _task(point: SweepPoint) -> Callable[[SweepPoint], dict[str, Any]]:
    return run_point_fmu if point.backend == "fmu" else run_point


def run_sweep(points: Sequence[SweepPoint], out: str | os.PathLike[str], *,
              scheduler: str | None = None, n_workers: int = 2, client: Any = None,
              progress: Callable[[int, int], None] | None = None, retries: int = 2,
              max_in_flight: int | None = None,
              log: Callable[[str], None] | None = None) -> SweepSummary:
    """Run ``points`` and write one row per point to ``out`` (``.csv`` or ``.parquet``) as
    each arrives, skipping the points whose keys are already there.

    scheduler : address of an existing Dask scheduler (``tcp://HOST:PORT``); None starts a
        ``LocalCluster`` of ``n_workers`` processes (one thread each, BLAS single-threaded,
        on 127.0.0.1) for the sweep. ``n_workers = 0`` runs the points serially in this
        process without Dask.
    client : an existing ``distributed.Client`` to use instead (not closed here).
    progress : called as progress(done, total) after each point (done includes the points
        skipped as already written).
    retries : re-runs of a task that raised (a worker that dies is handled by the
        scheduler, which reschedules its tasks).
    max_in_flight : tasks submitted at once (default 4 per worker thread, at least 8); more
        are submitted as results arrive.
    log : called with a line of text for each lost task.
    On KeyboardInterrupt the pending tasks are cancelled and the rows written so far stay
    in ``out`` (the parquet parts unconsolidated): rerun to resume.
    """
    pts = list({p.key: p for p in points}.values())  # each point once, in order
    sink = _sink(out)
    order = {p.key: i for i, p in enumerate(pts)}
    done = sink.finished_keys()
    todo = [p for p in pts if p.key not in done]
    total = len(pts)
    skipped = total - len(todo)
    t0 = time.perf_counter()
    computed = error_rows = 0
    lost: list[str] = []
    say = log if log is not None else (lambda msg: print(msg, file=sys.stderr))

    def record(row: Mapping[str, Any]) -> None:
        nonlocal computed, error_rows
        sink.write(row)
        computed += 1
        error_rows += bool(row.get("error"))
        tick()

    def tick() -> None:
        if progress is not None:
            progress(skipped + computed + len(lost), total)

    if progress is not None:
        progress(skipped, total)
    threads = 0
    try:
        if todo and client is None and scheduler is None and n_workers == 0:
            for p in todo:
                record(_task(p)(p))
        elif todo:
            threads = _run_dask(todo, record, lost, tick, scheduler=scheduler,
                                n_workers=n_workers, client=client, retries=retries,
                                max_in_flight=max_in_flight, say=say)
    finally:
        sink.close()
    sink.finish(order)
    return SweepSummary(out=str(out), total=total, skipped=skipped, computed=computed,
                        error_rows=error_rows, lost=len(lost),
                        elapsed_s=time.perf_counter() - t0, threads=threads,
                        lost_messages=tuple(lost))


def local_cluster(n_workers: int = 2) -> Any:
    """A ``distributed.LocalCluster`` for sweeps: ``n_workers`` processes with one thread
    each and single-threaded BLAS (:data:`WORKER_ENV`), scheduler, workers and the (status
    only, no dashboard) HTTP server on 127.0.0.1 with free ports."""
    import dask
    from distributed import LocalCluster

    # Two Dask defaults cost the evolution's many small numpy operations time (measured):
    # MALLOC_TRIM_THRESHOLD_ switches off glibc's dynamic mmap threshold, so every large
    # temporary array is mmap-ed and unmapped again; the workers' statistical profiler
    # samples the running task's stack every 10 ms. Both are off in the sweep's workers.
    with dask.config.set({"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
                          "distributed.worker.profile.enabled": False}):
        return LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True,
                            host="127.0.0.1", dashboard_address=None,
                            scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                            env=WORKER_ENV)


def _run_dask(todo: list[SweepPoint], record: Callable[[Mapping[str, Any]], None],
              lost: list[str], tick: Callable[[], None], *, scheduler: str | None,
              n_workers: int, client: Any, retries: int, max_in_flight: int | None,
              say: Callable[[str], None]) -> int:
    """Submit ``todo`` to a Dask cluster and record the rows as they complete; returns the
    number of worker threads."""
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise ValueError("sweep: needs dask.distributed (pip install 'aerodamage[sweep]'), "
                         "or run serially with --workers 0") from None
    cluster = None
    own = client is None
    if own:
        if scheduler is not None:
            try:
                client = Client(scheduler, timeout="10s")
            except (OSError, ValueError) as exc:
                raise ValueError(f"--scheduler: cannot connect to {scheduler!r}: "
                                 f"{_error_text(exc)}") from None
        else:
            if n_workers < 1:
                raise ValueError(f"--workers: {n_workers}: need >= 1 (0: serial)")
            cluster = local_cluster(n_workers)
            client = Client(cluster)
    pending: set[Any] = set()
    try:
        fmus = {p.fmu.sha256: p.fmu for p in todo if p.backend == "fmu" and p.fmu is not None}
        for opts in fmus.values():
            client.register_plugin(_fmu_plugin(opts))
        threads = max(1, sum(client.nthreads().values()))
        window = max_in_flight or max(8, 4 * threads)
        queue: Iterator[SweepPoint] = iter(todo)
        ac = as_completed()

        def submit_next() -> bool:
            p = next(queue, None)
            if p is None:
                return False
            # a fresh Dask key per submission (pure=False): a task cancelled by an interrupted
            # sweep can never be confused with its resubmission
            fut = client.submit(_task(p), p, key=f"aerodamage-sweep-{p.key}-{uuid.uuid4().hex}",
                                retries=retries)
            pending.add(fut)
            ac.add(fut)
            return True

        for _ in range(window):
            if not submit_next():
                break
        for fut in ac:
            pending.discard(fut)
            try:
                row = fut.result()
            except Exception as exc:  # a lost task must not stop the sweep
                msg = f"point {str(fut.key).split('-')[2]}: {type(exc).__name__}: " \
                      f"{_error_text(exc)}"
                lost.append(msg)
                say(f"sweep: lost {msg} (rerun to retry)")
                tick()
            else:
                record(row)
            fut.release()
            submit_next()
        return threads
    finally:
        if pending:
            client.cancel(list(pending))
        if own:
            client.close()
            if cluster is not None:
                cluster.close()


# ------------------------------------------------------------------------- CLI parsing
def parse_values(text: str, option: str) -> list[float]:
    """Numbers from ``START:STOP:N`` (N evenly spaced values, both ends included), a comma
    list ``a,b,c`` or one number; ValueError naming ``option``."""
    s = str(text).strip()
    hint = f"expected START:STOP:N or a comma-separated list of numbers, got {text!r}"
    try:
        if ":" in s:
            parts = s.split(":")
            if len(parts) != 3:
                raise ValueError
            a, b = float(parts[0]), float(parts[1])
            n = int(parts[2])
            if n < 1:
                raise ValueError(f"{option}: N = {n} in START:STOP:N must be >= 1")
            vals = [float(v) for v in np.linspace(a, b, n)]
        else:
            vals = [float(v) for v in s.split(",") if v.strip()]
    except ValueError as exc:
        if str(exc).startswith(option):
            raise
        raise ValueError(f"{option}: {hint}") from None
    if not vals or not all(math.isfinite(v) for v in vals):
        raise ValueError(f"{option}: {hint}")
    return vals


def parse_scatter(text: str, option: str = "--scatter") -> dict[str, float]:
    """``E2=5%,k=20%`` (or fractions, ``E2=0.05``) -> {"E2": 0.05, "k": 0.2}; ValueError
    naming ``option``."""
    out: dict[str, float] = {}
    for item in str(text).split(","):
        item = item.strip()
        if not item:
            continue
        name, sep, val = item.partition("=")
        name, val = name.strip(), val.strip()
        if not sep or name not in SCATTER_KEYS:
            raise ValueError(f"{option}: {item!r}: expected NAME=CV with NAME one of "
                             f"{', '.join(SCATTER_KEYS)} and CV like 5% or 0.05")
        if name in out:
            raise ValueError(f"{option}: {name} given twice")
        try:
            cv = float(val[:-1]) / 100.0 if val.endswith("%") else float(val)
        except ValueError:
            raise ValueError(f"{option}: {item!r}: the coefficient of variation must be a "
                             "number like 5% or 0.05") from None
        if not (math.isfinite(cv) and 0.0 <= cv <= 1.0):
            raise ValueError(f"{option}: {item!r}: the coefficient of variation must be in "
                             "[0, 100%]")
        out[name] = cv
    if not out:
        raise ValueError(f"{option}: expected NAME=CV[,NAME=CV...], got {text!r}")
    return out


class TextProgress:
    """A progress bar on stderr: redrawn in place on a terminal, a line per 10 % otherwise."""

    def __init__(self, label: str, stream: Any = None) -> None:
        self.label = label
        self.stream = sys.stderr if stream is None else stream
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.t0 = time.perf_counter()
        self._last_decile = -1
        self._start: int | None = None

    def __call__(self, done: int, total: int) -> None:
        if self._start is None:
            self._start = done
        frac = done / total if total else 1.0
        el = time.perf_counter() - self.t0
        rate = (done - self._start) / el if el > 0 else 0.0
        eta = (total - done) / rate if rate > 0 else math.nan
        tail = f"{done}/{total} points" + (f", {rate:.3g}/s, ~{eta:.0f} s left"
                                           if math.isfinite(eta) and done < total else "")
        if self.tty:
            bar = "#" * int(30 * frac)
            self.stream.write(f"\r{self.label} [{bar:<30s}] {tail}  ")
            self.stream.flush()
        elif int(10 * frac) > self._last_decile:
            self._last_decile = int(10 * frac)
            self.stream.write(f"{self.label}: {tail}\n")
            self.stream.flush()

    def close(self) -> None:
        """End the bar's line."""
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


# -------------------------------------------------------------------------------- plots
def plot_paths(out: str | os.PathLike[str]) -> tuple[Path, Path]:
    """The two figures written next to ``out``: FILE-time-to-failure.png and
    FILE-flutter-vs-layup.png."""
    p = Path(out)
    stem = p.with_suffix("")
    return (stem.with_name(f"{stem.name}-time-to-failure.png"),
            stem.with_name(f"{stem.name}-flutter-vs-layup.png"))


def _groups(rows: Iterable[Mapping[str, Any]], key: str) -> dict[Any, list[Mapping[str, Any]]]:
    g: dict[Any, list[Mapping[str, Any]]] = {}
    for r in rows:
        g.setdefault(r[key], []).append(r)
    return dict(sorted(g.items(), key=lambda kv: (kv[0] is None, kv[0])))


def _finite(v: Any) -> bool:
    return v is not None and isinstance(v, (int, float)) and math.isfinite(v)


def plot_results(rows: Sequence[Mapping[str, Any]], out: str | os.PathLike[str]
                 ) -> list[Path]:
    """Write the sweep's figures next to ``out`` (:func:`plot_paths`); returns their paths.

    * time to failure (cycles, log scale) against λ̄, one curve per layup angle θ (the
      paper's Fig. 6 at scale): with material samples, the median and the min-max band of
      the failed samples and every sample as a faint dot; run-outs (no failure within the
      cycle limit) as open triangles at the limit; the undamaged λ̄_FL of each layup dotted.
    * the undamaged λ̄_FL (and λ̄_CR, dashed) against θ, the min-max band over samples.

    The first is left out when no row has evolution results (``--flutter-only``). Failures
    at 0 cycles (λ̄ >= λ̄_FL from the start) are drawn at 1 cycle.
    """
    from .plots import _pyplot

    plt = _pyplot()
    good = [r for r in rows if not r.get("error")]
    p_ttf, p_fl = plot_paths(out)
    p_ttf.parent.mkdir(parents=True, exist_ok=True)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    by_theta = _groups(good, "theta_deg")

    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    thetas, fl_med, fl_lo, fl_hi, cr_med = [], [], [], [], []
    for theta, rs in by_theta.items():
        per_sample = {r["sample"]: r for r in rs}  # λ̄_FL does not depend on the operating λ̄
        fl = [r["lambda_fl"] for r in per_sample.values() if _finite(r.get("lambda_fl"))]
        cr = [r["lambda_cr"] for r in per_sample.values() if _finite(r.get("lambda_cr"))]
        if not fl:
            continue
        thetas.append(theta)
        fl_med.append(float(np.median(fl)))
        fl_lo.append(min(fl))
        fl_hi.append(max(fl))
        cr_med.append(float(np.median(cr)) if cr else math.nan)
        if len(fl) > 1:
            ax.plot([theta] * len(fl), fl, ".", color=colours[0], alpha=0.25, ms=4)
    if thetas:
        ax.plot(thetas, fl_med, "o-", color=colours[0], lw=1.5, ms=4,
                label=r"$\bar\lambda_{FL}$ (zero damping)")
        if any(a != b for a, b in zip(fl_lo, fl_hi, strict=True)):
            ax.fill_between(thetas, fl_lo, fl_hi, color=colours[0], alpha=0.15, lw=0,
                            label="min-max over samples")
        if any(math.isfinite(v) for v in cr_med):
            ax.plot(thetas, cr_med, "s--", color=colours[1], lw=1.0, ms=3,
                    label=r"$\bar\lambda_{CR}$ (coalescence)")
        ax.legend(fontsize=8, loc="best")
    ax.set_xlabel("outer-ply angle θ [deg]")
    ax.set_ylabel(r"undamaged flutter boundary $\bar\lambda$")
    if good:
        plies = str(good[0]["layup"]).split("/")
        plies[0] = plies[-1] = "θ"
        ax.set_title(f"Undamaged flutter boundary vs layup [{'/'.join(plies)}]", fontsize=9)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(p_fl, dpi=130)
    plt.close(fig)
    written = [p_fl]
    if any(r.get("failed") is not None for r in good):
        _time_to_failure_figure(plt, good, by_theta, colours, p_ttf)
        written.insert(0, p_ttf)
    return written


def _time_to_failure_figure(plt: Any, good: list[Mapping[str, Any]],
                            by_theta: dict[Any, list[Mapping[str, Any]]],
                            colours: list[str], path: Path) -> None:
    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    lams = sorted({float(r["lambda"]) for r in good})
    span = (lams[-1] - lams[0]) if len(lams) > 1 else 0.0
    span = span or max(0.05 * abs(lams[0]), 0.5) if lams else 1.0
    x_lo, x_hi = (lams[0] - 0.05 * span, lams[-1] + 0.05 * span) if lams else (0.0, 1.0)
    for i, (theta, rs) in enumerate(by_theta.items()):
        c = colours[i % len(colours)]
        label: list[str | None] = [f"θ = {theta:g}°"]

        def once(lab: list[str | None] = label) -> str | None:
            out, lab[0] = lab[0], None
            return out

        lam_x, med, lo, hi = [], [], [], []
        for lam, at in _groups(rs, "lambda").items():
            fails = [max(float(r["cycles_to_failure"]), 1.0) for r in at
                     if r.get("failed") and _finite(r.get("cycles_to_failure"))]
            if len(at) > 1 and fails:
                ax.semilogy([lam] * len(fails), fails, ".", color=c, alpha=0.3, ms=4)
            if fails and len(fails) * 2 > len(at):
                lam_x.append(lam)
                med.append(float(np.median(fails)))
                lo.append(min(fails))
                hi.append(max(fails))
        if lam_x:
            ax.semilogy(lam_x, med, "o-", color=c, lw=1.5, ms=4, label=once())
            if any(a != b for a, b in zip(lo, hi, strict=True)):
                ax.fill_between(lam_x, lo, hi, color=c, alpha=0.15, lw=0)
        for lam, at in _groups(rs, "lambda").items():
            runouts = [float(r["cycles"]) for r in at if not r.get("failed")
                       and _finite(r.get("cycles"))]
            if runouts:
                ax.semilogy([lam], [max(runouts)], "^", mfc="none", color=c, ms=6,
                            label=once())
        fl = [r["lambda_fl"] for r in rs if _finite(r.get("lambda_fl"))]
        if fl and x_lo <= float(np.median(fl)) <= x_hi + 0.5 * span:
            x_hi = max(x_hi, float(np.median(fl)) + 0.02 * span)
            ax.axvline(float(np.median(fl)), color=c, ls=":", lw=1.0, label=once())
    ax.set_xlim(x_lo, x_hi)
    ax.set_yscale("log")
    ax.set_xlabel(r"operating $\bar\lambda$")
    ax.set_ylabel("cycles to failure (median and min-max over samples)")
    ax.set_title(r"Time to failure ($\triangle$: no failure within the cycle limit; "
                 r"dotted: undamaged $\bar\lambda_{FL}$)", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    if by_theta:
        ax.legend(fontsize=8, loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)


__all__ = [
    "BACKENDS",
    "COLUMNS",
    "COLUMN_NAMES",
    "DEFAULT_FMU",
    "DEFAULT_MAX_CYCLES",
    "FmuOptions",
    "RUN_COLUMNS",
    "SCATTER_KEYS",
    "SweepPoint",
    "SweepSummary",
    "TextProgress",
    "fmu_options",
    "fmu_start_values",
    "local_cluster",
    "parse_scatter",
    "parse_values",
    "plot_paths",
    "plot_results",
    "points",
    "read_results",
    "run_point",
    "run_point_fmu",
    "run_sweep",
    "scatter_factors",
]
