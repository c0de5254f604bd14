"""What a sweep computes: its points, the material scatter of their samples, and the row of
results each point gives.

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

Each point has a stable key (a hash of everything that determines its row: the nominal case,
λ̄, θ, the sample and its factors, the backend and its settings, ``max_cycles``), so a sweep
rerun into the same output skips the points already written. The key hashes the inputs, not
the code: after a change of the physics, write to a new file.

Invalid arguments raise :class:`~aerodamage.checks.InvalidValueError` naming the argument.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ...case.loader import Case
from ...checks import check_choice, check_integer, check_number, fail
from ...kernels.failure import FAILURE_MODES

#: quantities that can be scattered (``--scatter NAME=CV``), in the order of their draws
SCATTER_KEYS: tuple[str, ...] = ("E1", "E2", "G12", "nu12", "rho", "k")
#: the backends: the library itself, or the FMU under FMPy
BACKENDS: tuple[str, ...] = ("python", "fmu")
#: default cycle limit of the evolution of each point
DEFAULT_MAX_CYCLES = 1e7
#: the FMU that build_fmu.py writes, relative to the working directory (the repository root)
DEFAULT_FMU = Path("models") / "DamagedCompositePlate.fmu"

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
    # appended (issue 11), so that every column above keeps its name, meaning and place:
    ("failure_mode", str),    # the first failure mode reached (empty: none; FAILURE_MODES)
    *((f"cycles_{mode}", float) for mode in FAILURE_MODES),  # cycles to each mode (NaN: not
)                                                           # reached; empty: not evolved)
#: the columns of the cycles to each failure mode, in :data:`FAILURE_MODES` order
MODE_COLUMNS: tuple[str, ...] = tuple(f"cycles_{mode}" for mode in FAILURE_MODES)
COLUMN_NAMES: tuple[str, ...] = tuple(name for name, _ in COLUMNS)
#: columns that depend on where and how fast a point ran (not on the physics)
RUN_COLUMNS: tuple[str, ...] = ("wall_time_s", "host", "pid")


# ------------------------------------------------------------------------- FMU settings
_SHA_CACHE: dict[tuple[str, int, int], str] = {}


def file_sha256(path: Path) -> str:
    """Hex SHA-256 of the file's content (cached per path, modification time and size)."""
    st = path.stat()
    k = (str(path.resolve()), st.st_mtime_ns, st.st_size)
    if k not in _SHA_CACHE:
        _SHA_CACHE[k] = hashlib.sha256(path.read_bytes()).hexdigest()
    return _SHA_CACHE[k]


@dataclass(frozen=True)
class FmuOptions:
    """How the FMU backend (``backends.run_point_fmu``) simulates a point.

    path : the FMU file (the workers use a copy shipped by ``run_sweep`` when they cannot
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
            check_number(name, getattr(self, name), 0.0, lo_open=True)
        if self.step_size > self.stop_time:
            fail("step_size", f"a number <= stop_time = {self.stop_time:g} s", self.step_size)


def fmu_options(path: str | os.PathLike[str] = DEFAULT_FMU, **settings: float) -> FmuOptions:
    """:class:`FmuOptions` for the FMU at ``path`` (its hash computed here);
    InvalidValueError if the file does not exist."""
    p = Path(path)
    if not p.is_file():
        fail("path", "an existing FMU file (build it with build_fmu.py)", str(p))
    return FmuOptions(path=str(p.resolve()), sha256=file_sha256(p), **settings)


# ------------------------------------------------------------------------------ points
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
        check_choice("backend", self.backend, BACKENDS)
        if self.backend == "fmu" and self.fmu is None:
            fail("fmu", "FmuOptions for backend 'fmu'", self.fmu)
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
        """Ply angles of the point's layup (θ on the two outer plies) [deg]."""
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


def base_row(point: SweepPoint) -> dict[str, Any]:
    """The row of :data:`COLUMNS` with what the point itself fixes (key, backend, case,
    λ̄, layup, sample, factors); the results are None and ``error`` is empty."""
    row: dict[str, Any] = dict.fromkeys(COLUMN_NAMES)
    angles = point.angles()
    row.update(key=point.key, backend=point.backend, case=point.case.name,
               theta_deg=float(angles[0]), layup="/".join(f"{a:g}" for a in angles),
               sample=int(point.sample), error="")
    row["lambda"] = float(point.lam)
    for name in SCATTER_KEYS:
        row[f"{name}_factor"] = point.factor(name)
    return row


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


def _numbers(key: str, values: Iterable[Any], lo: float | None = None,
             hi: float | None = None) -> list[float]:
    out = [check_number(key, v, lo, hi) for v in values]
    if not out:
        fail(key, "at least one value", out)
    return out


def _check_scatter(scatter: Mapping[str, float] | None, samples: int) -> dict[str, float]:
    checked = {check_choice("scatter", name, SCATTER_KEYS): check_number(
        f"scatter[{name}]", cv, 0.0, 1.0) for name, cv in (scatter or {}).items()}
    if samples > 1 and not checked:
        fail("samples", "1 without a scatter (the samples would be identical)", samples)
    return checked


def points(case: Case, lambdas: Sequence[float], layup_angles: Sequence[float] | None = None,
           samples: int = 1, scatter: Mapping[str, float] | None = None, seed: int = 0, *,
           max_cycles: float = DEFAULT_MAX_CYCLES, evolve: bool = True,
           backend: str = "python", fmu: FmuOptions | None = None) -> list[SweepPoint]:
    """The points of a sweep: every layup angle x every sample x every λ̄ (in that nesting
    order; duplicates removed).

    lambdas : operating λ̄ values (>= 0).
    layup_angles : outer-ply angles θ [deg] in [-360, 360] (None: the case's layup).
    samples, scatter, seed : ``samples`` material samples with the coefficients of variation
        ``scatter`` ({name: cv}, names from :data:`SCATTER_KEYS`, cv in [0, 1]); without
        scatter ``samples`` must be 1.
    max_cycles, evolve, backend, fmu : see :class:`SweepPoint` (max_cycles >= 1).
    Raises InvalidValueError naming the offending argument.
    """
    lams = _numbers("lambdas", lambdas, lo=0.0)
    thetas: list[float | None] = [None]
    if layup_angles is not None:
        thetas = list(_numbers("layup_angles", layup_angles, -360.0, 360.0))
    samples = check_integer("samples", samples, 1)
    checked = _check_scatter(scatter, samples)
    max_cycles = check_number("max_cycles", max_cycles, 1.0)
    out: dict[str, SweepPoint] = {}
    for theta in thetas:
        for s in range(samples):
            factors = scatter_factors(checked, s, seed) if checked else ()
            for lam in lams:
                p = SweepPoint(case=case, lam=lam, theta=theta, sample=s, factors=factors,
                               max_cycles=max_cycles, evolve=evolve, backend=backend,
                               fmu=fmu if backend == "fmu" else None)
                out.setdefault(p.key, p)
    return list(out.values())
