"""Figures (matplotlib, imported lazily with the non-interactive Agg backend).

Only the CLI and the reproduction scripts import this module; the physics never does.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ..analysis.evolution import EvolutionResult
    from ..analysis.stability import FlutterSummary


def pyplot() -> Any:
    """``matplotlib.pyplot`` with the non-interactive Agg backend selected."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def root_locus_figure(results: FlutterSummary | Sequence[FlutterSummary], *, title: str = "",
                      labels: Sequence[str] | None = None, n_branches: int = 4) -> Any:
    """Fig. 3-style root locus: κ_R (top) and κ_I (bottom) of the lowest branches vs λ̄.

    ``results`` is one ``model.FlutterSummary`` (with its root locus) or a sequence of them
    (e.g. undamaged / uniform / stress-distributed damage), drawn in different colours;
    λ_CR (coalescence) is marked with a dot, λ_FL with a dashed vertical line.
    """
    plt = pyplot()
    seq = list(results) if isinstance(results, Sequence) else [results]
    labels = list(labels) if labels is not None else [""] * len(seq)
    fig, (ax_r, ax_i) = plt.subplots(2, 1, figsize=(6.4, 6.4), sharex=True)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, (res, lab) in enumerate(zip(seq, labels, strict=True)):
        c = colours[k % len(colours)]
        if res.locus_lambda is None or res.locus_kappa is None:
            raise ValueError("results: root locus not computed (use with_locus=True)")
        lam = res.locus_lambda
        kap = res.locus_kappa[:, :n_branches]
        for j in range(kap.shape[1]):
            ax_r.plot(lam, kap[:, j].real, color=c, lw=1.4,
                      label=(lab or None) if j == 0 else None)
            ax_i.plot(lam, kap[:, j].imag, color=c, lw=1.4)
        ax_r.plot([res.lambda_cr], [res.kappa_cr], "o", color=c, ms=5)
        for ax in (ax_r, ax_i):
            if res.lambda_fl == res.lambda_fl:  # not NaN
                ax.axvline(res.lambda_fl, color=c, ls="--", lw=0.9)
    ax_r.set_ylabel(r"$\kappa_R$")
    ax_i.set_ylabel(r"$\kappa_I$")
    ax_i.set_xlabel(r"$\bar\lambda$")
    ax_r.set_title(title or r"Root locus: $\bullet$ $\bar\lambda_{CR}$, "
                   r"dashed $\bar\lambda_{FL}$")
    if any(labels):
        ax_r.legend(loc="best", fontsize=8)
    for ax in (ax_r, ax_i):
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    return fig


def evolution_figure(result: EvolutionResult, *, title: str = "") -> Any:
    """λ̄_FL (top) and ξ max / mean (bottom) against cycles for an ``EvolutionResult``
    (Fig. 9 style), with the operating λ̄ dashed and the failure point marked with its mode."""
    import numpy as np

    plt = pyplot()
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(6.4, 6.0), sharex=True)
    h = np.asarray(result.lambda_fl_history, dtype=float)
    x = np.asarray(result.xi_history, dtype=float)
    n1 = np.maximum(h[:, 0], 1.0)
    ax1.semilogx(n1, h[:, 1], "-", lw=1.6, label=r"$\bar\lambda_{FL}$")
    ax1.axhline(result.lam, color="k", ls="--", lw=0.9, label=r"operating $\bar\lambda$")
    if result.failed and result.cycles_to_failure is not None:
        ax1.plot([max(result.cycles_to_failure, 1.0)], [result.lam], "rx", ms=9,
                 label=f"failure ({result.failure_mode})")
    ax1.set_ylabel(r"$\bar\lambda_{FL}$")
    ax1.legend(fontsize=8)
    n2 = np.maximum(x[:, 0], 1.0)
    ax2.semilogx(n2, x[:, 1], label=r"$\xi_{max}$")
    ax2.semilogx(n2, x[:, 2], label=r"$\xi_{mean}$")
    ax2.set_xlabel("cycles N")
    ax2.set_ylabel(r"$\xi$")
    ax2.legend(fontsize=8)
    for ax in (ax1, ax2):
        ax.grid(True, alpha=0.3, which="both")
    ax1.set_title(title)
    fig.tight_layout()
    return fig
