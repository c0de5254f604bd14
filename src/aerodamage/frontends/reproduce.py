"""Regenerate the paper's Table 2 and Figs. 3-9 for the ``paper-cantilever`` case.

``aerodamage reproduce --out DIR`` writes ``table2.csv``, ``table2.md``, ``fig3.png`` ...
``fig9.png`` and ``results.json`` (the numbers quoted in ``docs/reproduction.md``).
Matplotlib is imported lazily through ``plots``.

The evolutions behind Figs. 6-9 run with ``all_modes=True`` (``analysis/evolution.py``): past
a material failure, so that Fig. 6 has one curve per failure mode (the cycles at which each
mode is first reached) and Fig. 9 shows the flutter boundary over the whole life. Fig. 5
shows the stress history up to the FIRST failure (the evolution a user runs).
"""

from __future__ import annotations

import csv
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..analysis.evolution import EvolutionResult, endurance_lambda, evolve, periodic_response
from ..analysis.stability import FlutterSummary, flutter_summary
from ..case.loader import Case, load_case
from ..kernels.failure import FAILURE_MODES, MATERIAL_MODES
from ..kernels.plate import PlateMesh
from ..model.assembly import build_model
from ..model.plant import Plant, build_plant, current_plant

FloatArray = NDArray[np.float64]

#: Table 2 of the paper (κ_R at coalescence, λ̄_CR) for the three damage cases
PAPER_TABLE_2 = {"undamaged": (4.37, 19.80), "uniform": (4.14, 21.60), "stress": (4.05, 19.10)}
#: operating points of the paper's figures
LAMBDA_FIG4 = (17.5, 19.5)
LAMBDA_FIG5 = 17.5
LAMBDA_FIG9 = 18.0
#: an operating point between the lowest λ̄_FL of the damage trajectory and the undamaged
#: λ̄_FL, where the model fails (used beside the paper's 17.5 in Figs. 5 and 8)
LAMBDA_FAIL = 19.9
#: Fig. 6 from below the lower bound of dynamic pressure to the undamaged λ̄_FL ≅ 20.4
LAMBDAS_FIG6 = (15.0, 16.0, 16.5, 17.0, 17.5, 18.0, 18.5, 19.0, 19.4, 19.6, 19.8, 19.9, 20.0,
                20.2, 20.3, 20.38)


@dataclass
class Reproduction:
    """Everything computed for the figures (kept to write results.json)."""

    case: Case
    plant: Plant
    summaries: dict[str, FlutterSummary]
    evolutions: dict[float, EvolutionResult]
    xi_stress: FloatArray
    n_stress: float
    to_failure: dict[float, EvolutionResult]
    lambda_endurance: float


def _amplitude(plant: Plant, xi: FloatArray, lam: float, case: Case,
               pick: Callable[[Any], FloatArray]) -> FloatArray:
    """Peak absolute value over one steady-state gust period of pick(ops) @ η."""
    p = current_plant(plant, xi)
    r = periodic_response(p, xi, lam, case.gust, case.damage_law)
    op = pick(r.ops)
    vals = np.tensordot(r.eta[:, : p.n], op, axes=([1], [-1]))
    return np.abs(vals).max(axis=0)


def compute(case: Case | None = None, *, lambdas_fig6: Sequence[float] = LAMBDAS_FIG6,
            max_cycles: float = 1e8, log: Callable[[str], None] = print) -> Reproduction:
    """Run the analyses behind Table 2 and Figs. 3-9."""
    case = load_case("paper-cantilever") if case is None else case
    model = build_model(case)
    plant = build_plant(case, case.mesh.n_modes_dynamics)
    evols: dict[float, EvolutionResult] = {}
    for lam in sorted(set(lambdas_fig6) | {LAMBDA_FIG5, LAMBDA_FIG9, LAMBDA_FAIL}):
        log(f"evolve lambda = {lam:g}")
        evols[lam] = evolve(plant, lam, max_cycles=max_cycles, all_modes=True)
    # Fig. 5 up to the first failure: the all-modes run is that run unless it went on past
    # a material mode
    to_failure: dict[float, EvolutionResult] = {}
    for lam in (LAMBDA_FIG5, LAMBDA_FAIL):
        ev = evols[lam]
        if ev.failure_mode in MATERIAL_MODES and ev.cycles != ev.cycles_to_failure:
            log(f"evolve lambda = {lam:g} to its failure")
            ev = evolve(plant, lam, max_cycles=max_cycles)
        to_failure[lam] = ev
    # the stress-distributed damage state of Table 2: the damage grown at λ̄ = 18 when its
    # flutter boundary is lowest
    h = np.asarray(evols[LAMBDA_FIG9].lambda_fl_history)
    n_stress = float(h[int(np.argmin(h[:, 1])), 0])
    xi_stress = evolve(plant, LAMBDA_FIG9, max_cycles=max(n_stress, 1.0), all_modes=True).xi
    log("flutter summaries")
    summaries = {
        "undamaged": flutter_summary(model, 0.0, with_locus=True),
        "uniform": flutter_summary(model, 0.167, with_locus=True),
        "stress": flutter_summary(model, xi_stress, with_locus=True),
    }
    return Reproduction(case, plant, summaries, evols, xi_stress, n_stress, to_failure,
                        endurance_lambda(plant))


# ---------------------------------------------------------------------------- writers
def write_table2(rep: Reproduction, out: Path) -> None:
    rows = []
    xi_avg = {"undamaged": 0.0, "uniform": 0.167, "stress": float(rep.xi_stress.mean())}
    for key, label in (("undamaged", "Undamaged"), ("uniform", "Uniform distribution"),
                       ("stress", "Stress distribution")):
        s = rep.summaries[key]
        k_p, l_p = PAPER_TABLE_2[key]
        rows.append({"case": label, "xi_avg": xi_avg[key], "kappa_R": s.kappa_cr,
                     "kappa_R_paper": k_p, "lambda_CR": s.lambda_cr, "lambda_CR_paper": l_p,
                     "lambda_FL": s.lambda_fl})
    with open(out / "table2.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    lines = ["| case | ξ_avg | κ_R (paper) | κ_R (model) | λ̄_CR (paper) | λ̄_CR (model) | "
             "λ̄_FL (model) |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['case']} | {r['xi_avg']:.3f} | {r['kappa_R_paper']:.2f} | "
                     f"{r['kappa_R']:.2f} | {r['lambda_CR_paper']:.2f} | {r['lambda_CR']:.2f} |"
                     f" {r['lambda_FL']:.2f} |")
    (out / "table2.md").write_text("\n".join(lines) + "\n")


def _plt() -> Any:
    from .plots import pyplot

    return pyplot()


def fig3(rep: Reproduction, out: Path) -> None:
    from .plots import root_locus_figure

    labels = ["undamaged", "uniform ξ = 0.167", f"stress-distributed (ξ_avg = "
              f"{rep.xi_stress.mean():.3f})"]
    fig = root_locus_figure([rep.summaries[k] for k in ("undamaged", "uniform", "stress")],
                            labels=labels, n_branches=2,
                            title=r"Fig. 3: $\kappa$ vs $\bar\lambda$ ($\bullet$ $\lambda_{CR}$, "
                                  r"$\bar g$ = 0; dashed $\lambda_{FL}$, $\mu/M$ of the case)")
    fig.savefig(out / "fig3.png", dpi=130)


def fig4(rep: Reproduction, out: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    xi0 = np.zeros((rep.plant.model.n_elem, rep.plant.model.n_ply))
    for lam in LAMBDA_FIG4:
        r = periodic_response(rep.plant, xi0, lam, rep.case.gust, rep.case.damage_law)
        sig = r.eta[:, : rep.plant.n] @ r.ops.mid_sigma_y
        t = np.concatenate([r.t + k * r.t[-1] for k in range(3)])
        ax.plot(t * 1e3, np.tile(sig, 3) / 1e6, label=rf"$\bar\lambda$ = {lam:g}")
    ax.set_xlabel("t [ms]")
    ax.set_ylabel(r"spanwise stress $\sigma_y$ at mid-point [MPa]")
    ax.set_title("Fig. 4: mid-point stress, undamaged plate, steady gust response")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "fig4.png", dpi=130)


def fig5(rep: Reproduction, out: Path) -> None:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 3.8))
    for lam in (LAMBDA_FIG5, LAMBDA_FAIL):
        ev = rep.to_failure[lam]
        n = [s[0] for s in ev.snapshots]
        amp = [float(_amplitude(rep.plant, x, lam, rep.case, lambda o: o.mid_sigma_y))
               for _, x in ev.snapshots]
        tag = (f"fails by {ev.failure_mode} at N = {ev.cycles_to_failure:.3g}" if ev.failed
               else "no failure")
        line = ax.semilogx(np.maximum(n, 1.0), np.asarray(amp) / 1e6, "o-",
                           label=rf"$\bar\lambda$ = {lam:g} ({tag})")[0]
        if ev.failed:
            ax.plot([max(n[-1], 1.0)], [amp[-1] / 1e6], "X", ms=10, color=line.get_color())
    ax.set_xlabel("cycles N")
    ax.set_ylabel(r"mid-point $\sigma_y$ amplitude [MPa]")
    ax.set_title("Fig. 5: mid-point spanwise stress as damage grows, to failure (X)")
    ax.legend()
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(out / "fig5.png", dpi=130)


def fig6(rep: Reproduction, out: Path) -> dict[str, Any]:
    """Time to failure against λ̄, one curve per failure mode (the cycles at which each mode
    is first reached, from the all-modes evolutions), the first mode marked, the operating
    points without any failure in the cycle limit, and the two lower bounds: the endurance
    limit's (below it nothing grows) and the largest λ̄ without failure."""
    plt = _plt()
    evs = sorted(rep.evolutions.items())
    curves = {m: [(lam, ev.cycles_to_mode[m]) for lam, ev in evs if m in ev.cycles_to_mode]
              for m in FAILURE_MODES}
    first = [(lam, ev.failure_mode, ev.cycles_to_failure) for lam, ev in evs if ev.failed]
    safe = [lam for lam, ev in evs if not ev.failed]
    lfl0 = rep.summaries["undamaged"].lambda_fl
    fig, ax = plt.subplots(figsize=(6.8, 4.4))
    style = {"flutter": ("o-", "C0"), "saturation": ("s-", "C1"), "ply_strength": ("^-", "C2")}
    for m, pts in curves.items():
        if pts:
            ax.semilogy([p[0] for p in pts], [max(p[1], 0.5) for p in pts], style[m][0],
                        color=style[m][1], mfc="none", label=f"{m}")
    for lam, mode, n in first:
        mark, colour = style[str(mode)]
        ax.semilogy([lam], [max(n or 0.0, 0.5)], mark[0], color=colour)
    if safe:
        top = max(rep.evolutions[lam].cycles for lam in safe)
        top = top if top > 0 else max(ev.cycles for _, ev in evs)
        ax.semilogy(safe, [top] * len(safe), "v", color="gray",
                    label=f"no failure in {top:.0e} cycles")
    ax.axvline(lfl0, color="k", ls="--", lw=0.9, label=rf"undamaged $\bar\lambda_{{FL}}$ = "
               f"{lfl0:.2f}")
    ax.axvline(rep.lambda_endurance, color="r", ls=":", lw=1.0,
               label=rf"endurance limit reached: $\bar\lambda$ = {rep.lambda_endurance:.2f}")
    ax.set_xlabel(r"operating $\bar\lambda$")
    ax.set_ylabel("cycles to failure (filled: the first mode)")
    ax.set_title("Fig. 6: time to failure vs dynamic pressure, by failure mode")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(out / "fig6.png", dpi=130)
    lam_fl_min = [min(v for _, v in ev.lambda_fl_history) for _, ev in evs]
    return {"curves": curves, "first": first, "no_failure": safe,
            "largest_safe_lambda": max(safe) if safe else None,
            "lambda_endurance": rep.lambda_endurance,
            "lowest_lambda_fl": min(lam_fl_min)}


def _plate_mesh(plant: Plant) -> PlateMesh:
    """The plate mesh of the plant (the figures of the paper are of a plate)."""
    m = plant.model.mesh
    if not isinstance(m, PlateMesh):
        raise TypeError(f"reproduce: the figures need a plate model, got {type(m).__name__}")
    return m


def _field(plant: Plant, values: FloatArray) -> FloatArray:
    """(n_elem,) element values -> (ny, nx) array for contour plots."""
    m = _plate_mesh(plant)
    return np.asarray(values).reshape(m.ny, m.nx)


def _contour(ax: Any, plant: Plant, values: FloatArray, title: str, levels: Any = 12) -> Any:
    m = _plate_mesh(plant)
    x = (np.arange(m.nx) + 0.5) * m.hx
    y = (np.arange(m.ny) + 0.5) * m.hy
    cs = ax.contourf(x, y, _field(plant, values), levels=levels, cmap="viridis")
    ax.set_aspect("equal")
    ax.set_xlabel("x/a (chord: leading edge 0, trailing edge 1)")
    ax.set_ylabel("y/a (root 0)")
    ax.set_title(title, fontsize=9)
    return cs


def fig7(rep: Reproduction, out: Path) -> dict[str, Any]:
    plt = _plt()
    ev = rep.evolutions[LAMBDA_FIG9]
    snaps = [ev.snapshots[0], min(ev.snapshots, key=lambda s: abs(s[0] - rep.n_stress)),
             ev.snapshots[-1]]
    n_ply = rep.plant.model.n_ply
    plies = (n_ply - 1, n_ply // 2)  # outer (top) and inner lamina
    fig, axes = plt.subplots(2, 3, figsize=(11, 6.4))
    peaks: dict[str, list[float]] = {"outer": [], "inner": []}
    for col, (n, xi) in enumerate(snaps):
        amp = _amplitude(rep.plant, xi, LAMBDA_FIG9, rep.case,
                         lambda o: o.ply_xy[..., 1, :])  # σy, (n_elem, n_gp, n_ply)
        amp = amp.mean(axis=1)
        for row, (ply, name) in enumerate(zip(plies, ("outer", "inner"), strict=True)):
            theta = rep.case.layup.angles_deg[ply]
            cs = _contour(axes[row, col], rep.plant, amp[:, ply] / 1e6,
                          f"{name} lamina ({theta:g}°), N = {n:.3g}")
            fig.colorbar(cs, ax=axes[row, col], label=r"$\sigma_y$ amplitude [MPa]")
            peaks[name].append(float(amp[:, ply].max()))
    fig.suptitle(rf"Fig. 7: spanwise stress fields, $\bar\lambda$ = {LAMBDA_FIG9:g}")
    fig.tight_layout()
    fig.savefig(out / "fig7.png", dpi=120)
    return {"N": [s[0] for s in snaps], "peak_sigma_y_outer": peaks["outer"],
            "peak_sigma_y_inner": peaks["inner"]}


def fig8(rep: Reproduction, out: Path) -> dict[str, Any]:
    plt = _plt()
    outer = rep.plant.model.n_ply - 1
    ev9 = rep.evolutions[LAMBDA_FIG9]
    evf = rep.evolutions[LAMBDA_FAIL]
    early = next((s for s in ev9.snapshots if s[1].max() > 0), ev9.snapshots[-1])
    panels = [(f"a) early, λ̄ = {LAMBDA_FIG9:g}, N = {early[0]:.3g}", early[1]),
              (f"λ̄ = {LAMBDA_FIG9:g} at the lowest λ̄_FL, N = {rep.n_stress:.3g}",
               rep.xi_stress),
              (f"b) just before flutter, λ̄ = {LAMBDA_FAIL:g}, N = {evf.cycles:.4g}", evf.xi)]
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.9))
    stats = []
    for ax, (title, xi) in zip(axes, panels, strict=True):
        cs = _contour(ax, rep.plant, xi[:, outer], title)
        fig.colorbar(cs, ax=ax, label=r"$\xi$ (outer lamina)")
        f = _field(rep.plant, xi[:, outer])
        nx = f.shape[1]
        stats.append({"root_mean": float(f[0].mean()), "tip_mean": float(f[-1].mean()),
                      "le_half_mean": float(f[:, : nx // 2].mean()),
                      "te_half_mean": float(f[:, nx // 2:].mean()),
                      "inner_mean": float(xi[:, 1:outer].mean())})
    fig.suptitle("Fig. 8: damage ξ in the outer lamina")
    fig.tight_layout()
    fig.savefig(out / "fig8.png", dpi=120)
    return {"panels": [p[0] for p in panels], "stats": stats}


def fig9(rep: Reproduction, out: Path) -> dict[str, Any]:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    info = {}
    for lam in (LAMBDA_FIG9, 19.0, LAMBDA_FAIL):
        if lam not in rep.evolutions:
            continue
        ev = rep.evolutions[lam]
        h = np.asarray(ev.lambda_fl_history)
        line = ax.semilogx(np.maximum(h[:, 0], 1.0), h[:, 1], "-",
                           lw=2.0 if lam == LAMBDA_FIG9 else 1.0,
                           label=rf"operating $\bar\lambda$ = {lam:g}")[0]
        for m, n in ev.cycles_to_mode.items():  # where each mode is reached on the way
            ax.plot([max(n, 1.0)], [float(np.interp(n, h[:, 0], h[:, 1]))], "X", ms=8,
                    color=line.get_color())
            ax.annotate(m, (max(n, 1.0), float(np.interp(n, h[:, 0], h[:, 1]))),
                        fontsize=7, textcoords="offset points", xytext=(4, 4))
        info[str(lam)] = {"start": float(h[0, 1]), "min": float(h[:, 1].min()),
                          "N_at_min": float(h[int(np.argmin(h[:, 1])), 0]),
                          "end": float(h[-1, 1]), "N_end": float(h[-1, 0]),
                          "cycles_to_mode": dict(ev.cycles_to_mode)}
    ax.axhline(LAMBDA_FIG9, color="k", ls="--", lw=0.8)
    ax.set_xlabel("cycles N")
    ax.set_ylabel(r"$\bar\lambda_{FL}$ of the current damage state")
    ax.set_title("Fig. 9: evolution of the flutter boundary (X: a failure mode reached)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(out / "fig9.png", dpi=130)
    return info


def write_all(out: str | Path, *, quick: bool = False,
              log: Callable[[str], None] = print) -> dict[str, Any]:
    """Compute and write Table 2 and Figs. 3-9 into ``out``; returns the quoted numbers.

    ``quick`` uses fewer operating points for Fig. 6 and a shorter cycle limit (tests).
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rep = compute(lambdas_fig6=(15.0, 19.0, 19.9, 20.2) if quick else LAMBDAS_FIG6,
                  max_cycles=1e6 if quick else 1e8, log=log)
    write_table2(rep, out)
    fig3(rep, out)
    fig4(rep, out)
    fig5(rep, out)
    results: dict[str, Any] = {
        "table2": {k: {"kappa_R": s.kappa_cr, "lambda_CR": s.lambda_cr, "lambda_FL": s.lambda_fl}
                   for k, s in rep.summaries.items()},
        "xi_stress_mean": float(rep.xi_stress.mean()), "N_stress": rep.n_stress,
        "fig6": fig6(rep, out), "fig7": fig7(rep, out), "fig8": fig8(rep, out),
        "fig9": fig9(rep, out),
        "evolutions": {str(k): {"failed": v.failed, "cycles_to_failure": v.cycles_to_failure,
                                "failure_mode": v.failure_mode,
                                "cycles_to_mode": dict(v.cycles_to_mode),
                                "cycles": v.cycles, "xi_max": float(v.xi.max()),
                                "xi_mean": float(v.xi.mean()),
                                "saturated_extent": v.saturated_extent,
                                "strength_index_max": v.strength_index_max}
                       for k, v in rep.evolutions.items()},
        "fig5": {str(k): {"failure_mode": v.failure_mode,
                          "cycles_to_failure": v.cycles_to_failure,
                          "N": [n for n, _ in v.snapshots]}
                 for k, v in rep.to_failure.items()},
    }
    (out / "results.json").write_text(json.dumps(results, indent=2))
    return results
