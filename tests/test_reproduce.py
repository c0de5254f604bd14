"""`aerodamage reproduce`: Table 2 and Figs. 3-9 are written, and Table 2 moves the way the
paper's does (uniform damage raises λ̄_CR and lowers κ_R; stress-distributed damage lowers
λ̄_CR: 19.80 -> 21.60 and 19.80 -> 19.10 in the paper)."""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from aerodamage.frontends.reproduce import write_all


@pytest.fixture(scope="module")
def quick(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("repro")
    return out, write_all(out, quick=True, log=lambda m: None)


def test_all_figures_and_tables_written(quick) -> None:
    out, _ = quick
    for name in ("table2.csv", "table2.md", "results.json",
                 *(f"fig{k}.png" for k in range(3, 10))):
        path = out / name
        assert path.is_file() and path.stat().st_size > 200, name
        if name.endswith(".png"):
            assert path.read_bytes()[:4] == b"\x89PNG"


def test_table2_directions_match_the_paper(quick) -> None:
    out, res = quick
    rows = {r["case"]: r for r in csv.DictReader(open(out / "table2.csv"))}
    und, uni, stress = (rows[k] for k in ("Undamaged", "Uniform distribution",
                                          "Stress distribution"))
    assert float(und["lambda_CR"]) == pytest.approx(19.80, rel=1e-3)
    assert float(uni["lambda_CR"]) > float(und["lambda_CR"])
    assert float(uni["kappa_R"]) < float(und["kappa_R"])
    assert float(stress["lambda_CR"]) < float(und["lambda_CR"])
    # damage concentrates near the clamped edge and toward the trailing edge (Fig. 8)
    st = res["fig8"]["stats"][1]
    assert st["root_mean"] > 10 * max(st["tip_mean"], 1e-12)
    assert st["te_half_mean"] > st["le_half_mean"]
    assert st["inner_mean"] < 1e-3 * st["root_mean"]


def test_fig6_has_one_curve_per_mode_and_a_lower_bound(quick) -> None:
    """Fig. 6 with the failure modes (issue 11): below the endurance bound nothing grows;
    above it the characteristic damage state, near λ̄_FL ≅ 20.4 flutter; the time to
    failure falls as λ̄ approaches λ̄_FL (the paper's Fig. 6)."""
    _, res = quick
    f6 = res["fig6"]
    assert 15.0 < f6["lambda_endurance"] < 17.5
    assert 15.0 in f6["no_failure"]
    assert res["evolutions"]["15.0"]["xi_max"] == 0.0
    assert [lam for lam, _ in f6["curves"]["saturation"]] == [19.0]
    assert [lam for lam, _ in f6["curves"]["flutter"]] == [19.9, 20.2]
    lives = [n for _, _, n in f6["first"]]
    assert lives == sorted(lives, reverse=True) and lives[-1] > 0
    assert res["fig5"]["19.9"]["failure_mode"] == "flutter"
