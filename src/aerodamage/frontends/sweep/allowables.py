"""Design allowables under material scatter: the allowable λ̄ of each material sample
(``analysis.allowable``), computed through the sweep's machinery (serially or on a Dask
cluster, each sample's row written as it arrives, an interrupted run resumed), their
distribution and its B-basis value (CMH-17 normal model, with the Anderson-Darling check).

A sample is the sweep's material sample (:func:`.points.scatter_factors`: lognormal factors
with mean 1 of E1, E2, G12, ν12, ρ, k, common random numbers by ``seed`` and sample number).
Each sample's allowable is searched on the *nominal* case's λ̄ reference (λ̄ ∝ q at the
nominal D_R, as in the sweep), so the distribution of λ̄ is the distribution of the
allowable dynamic pressure q∞ [Pa] up to one constant factor; both are reported::

    pts = allowable_points(case, life=1e5, samples=30, scatter={"E2": 0.05, "k": 0.2})
    run_sweep(pts, "out/allow.csv", task=run_allowable, columns=ALLOWABLE_COLUMNS)
    stats = allowable_statistics(read_results("out/allow.csv", ALLOWABLE_COLUMNS))
    plot_allowables(rows, "out/allow.csv", stats)  # out/allow-allowable.png

The command line is ``aerodamage allowable CASE --life N --samples S --scatter ... --out
FILE.csv`` (``frontends.cli``); rerun into the same file, it computes nothing new and
redraws the figure.
"""

from __future__ import annotations

import hashlib
import json
import os
import socket
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ...analysis.allowable import DEFAULT_RTOL, BasisValue, allowable, b_basis
from ...case.loader import Case
from ...checks import check_integer, check_number
from ...model.plant import build_plant
from .backends import error_text
from .points import SCATTER_KEYS, SweepPoint, points

#: the columns of an allowables output, one row per material sample
ALLOWABLE_COLUMNS: tuple[tuple[str, type], ...] = (
    ("key", str),               # stable hash of the sample and the search settings (resume)
    ("case", str),              # the case's name
    ("sample", int),            # material sample number
    *((f"{name}_factor", float) for name in SCATTER_KEYS),  # scatter factors (1: none)
    ("life", float),            # required life [load cycles]
    ("lambda_allowable", float),  # the sample's allowable λ̄ (nominal D_R); 0: none meets it
    ("q_allowable_pa", float),  # its dynamic pressure q∞ [Pa]
    ("lambda_fl", float),       # the sample's undamaged λ̄_FL (nominal D_R)
    ("flutter_margin", float),  # 1 − λ̄_allowable/λ̄_FL
    ("lambda_fail", float),     # smallest failing λ̄ evaluated above the allowable
    ("failure_mode", str),      # the failure mode there
    ("cycles_at_fail", float),  # its cycles to failure
    ("converged", bool),        # bracket within rtol
    ("monotone", bool),         # the evaluated lives were monotone in λ̄
    ("n_trials", int),          # evolutions run
    ("error", str),             # why the sample has no result (empty: none)
    ("wall_time_s", float),
    ("host", str),
    ("pid", int),
)


@dataclass(frozen=True)
class AllowablePoint:
    """One material sample's allowable search (immutable, picklable): the sample as a
    :class:`~.points.SweepPoint` (its ``lam`` unused, its ``max_cycles`` the life), the
    relative tolerance and the verification points. ``key`` hashes all of them."""

    sample_point: SweepPoint
    rtol: float = DEFAULT_RTOL
    verify: int = 0
    key: str = field(default="", init=False, compare=False)

    def __post_init__(self) -> None:
        spec = {"allowable": self.sample_point.key, "rtol": repr(float(self.rtol)),
                "verify": int(self.verify)}
        digest = hashlib.sha256(json.dumps(spec, sort_keys=True).encode("utf-8"))
        object.__setattr__(self, "key", digest.hexdigest()[:20])

    @property
    def life(self) -> float:
        """Required life [load cycles]."""
        return float(self.sample_point.max_cycles)


def allowable_points(case: Case, life: float, samples: int = 1,
                     scatter: Mapping[str, float] | None = None, seed: int = 0, *,
                     rtol: float = DEFAULT_RTOL, verify: int = 0) -> list[AllowablePoint]:
    """One allowable search per material sample of the sweep's scatter model
    (:func:`.points.points`; without scatter ``samples`` must be 1). life >= 1 cycles; rtol
    in [1e-6, 0.1]; verify in [0, 20]. InvalidValueError naming the argument."""
    life = check_number("life", life, 1.0)
    rtol = check_number("rtol", rtol, 1e-6, 0.1)
    verify = check_integer("verify", verify, 0, 20)
    pts = points(case, [0.0], None, samples, scatter, seed, max_cycles=life)
    return [AllowablePoint(p, rtol=rtol, verify=verify) for p in pts]


def run_allowable(point: AllowablePoint) -> dict[str, Any]:
    """One sample's allowable as a row of :data:`ALLOWABLE_COLUMNS` (a sample whose case is
    invalid, e.g. ν12 >= sqrt(E1/E2), gives a row with ``error`` set)."""
    t0 = time.perf_counter()
    sp = point.sample_point
    row: dict[str, Any] = dict.fromkeys(name for name, _ in ALLOWABLE_COLUMNS)
    row.update(key=point.key, case=sp.case.name, sample=int(sp.sample), life=point.life,
               error="")
    for name in SCATTER_KEYS:
        row[f"{name}_factor"] = sp.factor(name)
    try:
        case = sp.point_case()
        plant = build_plant(case, case.mesh.n_modes_dynamics)
        res = allowable(plant, point.life, rtol=point.rtol, verify=point.verify,
                        d_r_ratio=sp.d_r_ratio())
        lam = 0.0 if res.lam_allowable is None else res.lam_allowable
        row.update(lambda_allowable=lam,
                   q_allowable_pa=sp.case.q_of_lambda(lam),  # nominal D_R
                   lambda_fl=res.lam_fl, flutter_margin=1.0 - lam / res.lam_fl,
                   lambda_fail=res.lam_fail, failure_mode=res.failure_mode or "",
                   cycles_at_fail=res.cycles_at_fail, converged=res.converged,
                   monotone=res.monotone, n_trials=len(res.trials))
    except ValueError as exc:  # includes CaseError: an invalid material sample
        row["error"] = error_text(exc)
    row.update(wall_time_s=time.perf_counter() - t0, host=socket.gethostname(),
               pid=os.getpid())
    return row


@dataclass(frozen=True)
class AllowableStatistics:
    """The distribution of the samples' allowables and its B-basis values.

    n : samples with a result; errors : samples without (invalid cases); lam, q : B-basis
    values (:class:`~aerodamage.analysis.allowable.BasisValue`) of λ̄_allowable and of
    q∞_allowable [Pa] (None with fewer than 2 samples); lam_values : (n,) the allowables;
    not_monotone : samples whose evaluated lives were not monotone in λ̄.
    """

    n: int
    errors: int
    lam: BasisValue | None
    q: BasisValue | None
    lam_values: tuple[float, ...]
    not_monotone: int

    def as_dict(self) -> dict[str, Any]:
        """JSON keys."""
        return {"n": self.n, "errors": self.errors, "not_monotone": self.not_monotone,
                "lambda": None if self.lam is None else self.lam.as_dict(),
                "q_pa": None if self.q is None else self.q.as_dict(),
                "lambda_values": list(self.lam_values)}


def allowable_statistics(rows: Sequence[Mapping[str, Any]]) -> AllowableStatistics:
    """B-basis values (CMH-17 normal model) of the allowables in ``rows`` (rows with an
    error left out and counted)."""
    good = [r for r in rows if not r.get("error") and r.get("lambda_allowable") is not None]
    lam = [float(r["lambda_allowable"]) for r in good]
    q = [float(r["q_allowable_pa"]) for r in good]
    two = len(good) >= 2
    return AllowableStatistics(n=len(good), errors=len(rows) - len(good),
                               lam=b_basis(lam) if two else None,
                               q=b_basis(q) if two else None, lam_values=tuple(lam),
                               not_monotone=sum(1 for r in good if r.get("monotone") is False))


def allowable_plot_path(out: str | os.PathLike[str]) -> Path:
    """The figure written next to ``out``: FILE-allowable.png."""
    stem = Path(out).with_suffix("")
    return stem.with_name(f"{stem.name}-allowable.png")


def plot_allowables(rows: Sequence[Mapping[str, Any]], out: str | os.PathLike[str],
                    stats: AllowableStatistics) -> Path:
    """Write FILE-allowable.png next to ``out``: left, the histogram of the samples'
    allowable λ̄ with the fitted normal density, the mean and the B-basis value; right, the
    normal probability plot (sorted allowables against the standard normal quantiles of
    the plotting positions (i − 0.5)/n) with the fitted line and the Anderson-Darling OSL.
    Returns the path."""
    from scipy import stats as sps

    from ..plots import pyplot

    plt = pyplot()
    path = allowable_plot_path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    x = np.sort(np.asarray(stats.lam_values, dtype=np.float64))
    good = [r for r in rows if not r.get("error")]
    title = (f"{good[0]['case']}: allowable for a life of {float(good[0]['life']):.3g} "
             f"cycles, {stats.n} material samples" if good else "no samples")
    fig, (ax_h, ax_p) = plt.subplots(1, 2, figsize=(10.0, 4.4))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    if x.size:
        ax_h.hist(x, bins=max(5, min(20, x.size // 2)), density=stats.lam is not None,
                  color=colours[0], alpha=0.45, label="samples")
    b = stats.lam
    if b is not None and b.std > 0.0:
        grid = np.linspace(min(x.min(), b.value) - b.std, x.max() + b.std, 200)
        ax_h.plot(grid, sps.norm.pdf(grid, b.mean, b.std), color=colours[0], lw=1.5,
                  label=f"normal fit (x̄ = {b.mean:.4g}, s = {b.std:.3g})")
        ax_h.axvline(b.mean, color="k", ls=":", lw=1.0, label="mean")
        ax_h.axvline(b.value, color=colours[3], ls="--", lw=1.5,
                     label=f"B-basis = {b.value:.4g} (k_B = {b.k_b:.3f})")
        pos = (np.arange(1, x.size + 1) - 0.5) / x.size
        zq = sps.norm.ppf(pos)
        ax_p.plot(zq, x, "o", color=colours[0], ms=4, label="samples")
        ax_p.plot(zq, b.mean + b.std * zq, color=colours[0], lw=1.0, label="normal fit")
        ax_p.axhline(b.value, color=colours[3], ls="--", lw=1.5, label="B-basis")
        osl = ("" if b.osl is None else
               f"Anderson-Darling OSL = {b.osl:.3f} "
               f"({'normality rejected' if not b.normal else 'normal not rejected'} at 0.05)")
        ax_p.set_title(osl, fontsize=9)
    ax_h.set_xlabel(r"allowable $\bar\lambda$ (nominal $D_R$)")
    ax_h.set_ylabel("density" if b is not None else "samples")
    ax_h.set_title(title, fontsize=9)
    ax_h.legend(fontsize=7, loc="best")
    ax_p.set_xlabel("standard normal quantile")
    ax_p.set_ylabel(r"allowable $\bar\lambda$")
    ax_p.legend(fontsize=7, loc="best")
    for ax in (ax_h, ax_p):
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path

