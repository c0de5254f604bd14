"""The sweep's figures, written next to its output (matplotlib through ``plots``, imported
only when a figure is drawn)."""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..plots import pyplot

#: markers of the material failure modes in the time-to-failure figure (open, black, around
#: the point): the characteristic damage state and ply strength; flutter is unmarked
MODE_MARKERS = {"saturation": "s", "ply_strength": "D"}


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
      the failed samples and every sample as a faint dot; points that failed by a material
      mode (``failure_mode`` saturation or ply_strength) circled by an open square or
      diamond; run-outs (no failure within the cycle limit) as open triangles at the limit;
      the undamaged λ̄_FL of each layup dotted.
    * the undamaged λ̄_FL (and λ̄_CR, dashed) against θ, the min-max band over samples.

    The first is left out when no row has evolution results (``--flutter-only``). Failures
    at 0 cycles (λ̄ >= λ̄_FL from the start) are drawn at 1 cycle.
    """
    plt = pyplot()
    good = [r for r in rows if not r.get("error")]
    p_ttf, p_fl = plot_paths(out)
    p_ttf.parent.mkdir(parents=True, exist_ok=True)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    by_theta = _groups(good, "theta_deg")
    _flutter_vs_layup_figure(plt, good, by_theta, colours, p_fl)
    written = [p_fl]
    if any(r.get("failed") is not None for r in good):
        _time_to_failure_figure(plt, good, by_theta, colours, p_ttf)
        written.insert(0, p_ttf)
    return written


def _flutter_vs_layup_figure(plt: Any, good: list[Mapping[str, Any]],
                             by_theta: dict[Any, list[Mapping[str, Any]]],
                             colours: list[str], path: Path) -> None:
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
    fig.savefig(path, dpi=130)
    plt.close(fig)


def _mark_modes(ax: Any, lam: float, rows: Sequence[Mapping[str, Any]],
                marked: set[str]) -> None:
    """Circle the points at ``lam`` that failed by a material mode (:data:`MODE_MARKERS`),
    each mode labelled once (``marked``)."""
    for r in rows:
        mode = r.get("failure_mode")
        if r.get("failed") and mode in MODE_MARKERS and _finite(r.get("cycles_to_failure")):
            ax.semilogy([lam], [max(float(r["cycles_to_failure"]), 1.0)], MODE_MARKERS[mode],
                        mfc="none", color="k", ms=7, mew=0.8,
                        label=None if mode in marked else mode.replace("_", " "))
            marked.add(mode)


def _time_to_failure_figure(plt: Any, good: list[Mapping[str, Any]],
                            by_theta: dict[Any, list[Mapping[str, Any]]],
                            colours: list[str], path: Path) -> None:
    fig, ax = plt.subplots(figsize=(6.4, 4.6))
    lams = sorted({float(r["lambda"]) for r in good})
    span = (lams[-1] - lams[0]) if len(lams) > 1 else 0.0
    span = span or max(0.05 * abs(lams[0]), 0.5) if lams else 1.0
    x_lo, x_hi = (lams[0] - 0.05 * span, lams[-1] + 0.05 * span) if lams else (0.0, 1.0)
    marked: set[str] = set()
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
            _mark_modes(ax, lam, at, marked)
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


