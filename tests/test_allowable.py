"""``aerodamage allowable``: the design allowable of a case end to end, its JSON and errors,
and the allowables of material samples through the sweep (serially and on a LocalCluster).

On a coarse version of the paper's cantilever (6x7 elements, 12/8 modes), where a required
life of 10³ cycles puts the allowable near λ̄ = 19.96, just below the undamaged λ̄_FL = 20.41:
a search costs about 2 s. The statistics and the search itself are checked against
published and closed-form numbers in ``test_allowable_stats.py``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest

from aerodamage.analysis.allowable import allowable, b_basis, k_factor_normal
from aerodamage.analysis.evolution import evolve
from aerodamage.analysis.stability import flutter_summary
from aerodamage.case.loader import load_case
from aerodamage.frontends import sweep
from aerodamage.frontends.cli import main
from aerodamage.model.assembly import build_model
from aerodamage.model.plant import build_plant

LIFE = 1e3
SCATTER = {"E2": 0.05, "k": 0.2}


@pytest.fixture(scope="module")
def case(coarse_case_file: Path) -> Any:
    return load_case(coarse_case_file)


@pytest.fixture(scope="module")
def plant(case: Any) -> Any:
    return build_plant(case, case.mesh.n_modes_dynamics)


@pytest.fixture(scope="module")
def result(plant: Any) -> Any:
    return allowable(plant, LIFE)


@pytest.mark.slow
def test_allowable_end_to_end(case: Any, plant: Any, result: Any) -> None:
    """The answer survives the life and the failing end 0.1 % above it does not, each
    confirmed by a fresh evolution to 10⁸ cycles; λ̄_FL, q∞ and the margin agree with the
    flutter analysis and Eq. 5."""
    lam, hi = result.lam_allowable, result.lam_fail
    assert result.converged and result.monotone
    assert lam is not None and hi is not None and 0.0 < (hi - lam) / lam <= 1e-3
    at_lam = evolve(plant, lam, max_cycles=1e8)
    at_hi = evolve(plant, hi, max_cycles=1e8)
    assert at_lam.cycles_to_failure is None or at_lam.cycles_to_failure >= LIFE
    assert at_hi.failed and at_hi.cycles_to_failure is not None
    assert at_hi.cycles_to_failure < LIFE
    assert result.cycles_at_fail == pytest.approx(at_hi.cycles_to_failure, rel=5e-3)
    assert result.failure_mode == "flutter"
    lam_fl = flutter_summary(build_model(case)).lambda_fl
    assert result.lam_fl == pytest.approx(lam_fl, rel=2e-3)
    assert lam < result.lam_fl
    assert result.q_allowable_pa == pytest.approx(case.q_of_lambda(lam), rel=1e-12)
    assert result.flutter_margin == pytest.approx(1.0 - lam / result.lam_fl, rel=1e-12)
    # a longer life is met only further below the flutter boundary
    assert allowable(plant, 1e4).lam_allowable < lam  # type: ignore[operator]


@pytest.mark.slow
def test_two_worker_processes_give_the_same_allowable(plant: Any, result: Any) -> None:
    """Two trials at a time on a pool of two processes: the answer within the tolerance of
    the serial one, each trial exactly what this process computes at that λ̄."""
    from aerodamage.analysis.allowable import evolution_trial

    par = allowable(plant, LIFE, workers=2)
    assert par.converged and par.lam_allowable is not None and par.lam_fail is not None
    assert (par.lam_fail - par.lam_allowable) <= 1e-3 * par.lam_allowable
    assert abs(par.lam_allowable / result.lam_allowable - 1.0) <= 1e-3
    assert par.lam_allowable < result.lam_fail and result.lam_allowable < par.lam_fail
    here = evolution_trial(plant, LIFE)
    for t in (par.trials[1], par.trials[-1]):
        assert here(t.lam) == t


def test_allowable_rejects_bad_input(plant: Any) -> None:
    from aerodamage.checks import InvalidValueError

    with pytest.raises(InvalidValueError, match=r"^life: a number >= 1, got 0.5$"):
        allowable(plant, 0.5)
    with pytest.raises(InvalidValueError, match=r"^rtol: a number in \[1e-06, 0.1\]"):
        allowable(plant, LIFE, rtol=1.0)
    with pytest.raises(InvalidValueError, match=r"^d_r_ratio: a number > 0"):
        allowable(plant, LIFE, d_r_ratio=0.0)
    with pytest.raises(InvalidValueError, match=r"^workers: an integer in \[1, 16\], got 0$"):
        allowable(plant, LIFE, workers=0)


def test_cli_json(coarse_case_file: Path, result: Any, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["allowable", str(coarse_case_file), "--life", "1e3", "--workers", "1",
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"case", "life", "lambda_allowable", "q_allowable_pa", "lambda_fl",
                        "flutter_margin", "lambda_fail", "failure_mode", "cycles_at_fail",
                        "converged", "monotone", "rtol", "n_trials", "trials", "elapsed_s"}
    assert out["case"] == "coarse-cantilever" and out["life"] == 1e3
    for key, value in (("lambda_allowable", result.lam_allowable),
                       ("q_allowable_pa", result.q_allowable_pa),
                       ("lambda_fail", result.lam_fail)):
        assert out[key] == value
    assert out["n_trials"] == len(out["trials"]) == len(result.trials)
    assert set(out["trials"][0]) == {"lambda", "failed", "cycles_to_failure", "failure_mode"}
    assert out["trials"][0] == {"lambda": result.lam_fl, "failed": True,
                                "cycles_to_failure": 0.0, "failure_mode": "flutter"}


def test_cli_text(coarse_case_file: Path, result: Any, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["allowable", str(coarse_case_file), "--life", "1000"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("case coarse-cantilever, required life 1000 cycles (")
    assert out[1].startswith(f"  allowable lambda = {result.lam_allowable:.5g} (to 0.001 "
                             f"relative), q_inf = {result.q_allowable_pa:.6g} Pa")
    assert f"flutter margin {result.flutter_margin:.2%}" in out[1]
    assert out[2] == (f"  at lambda = {result.lam_fail:.5g}: flutter after "
                      f"{result.cycles_at_fail:.4g} cycles")


@pytest.mark.parametrize(("extra", "message"), [
    (["--life", "0"], "--life: a number >= 1, got 0"),
    (["--life", "many"], "--life: a number >= 1, got 'many'"),
    (["--life", "inf"], "--life: a number >= 1, got inf"),
    (["--life", "1e3", "--rtol", "0.5"], "--rtol: a number in [1e-06, 0.1], got 0.5"),
    (["--life", "1e3", "--verify", "21"], "--verify: an integer in [0, 20], got 21"),
    (["--life", "1e3", "--verify", "x"], "--verify: an integer >= 0, got 'x'"),
    (["--life", "1e3", "--workers", "17"], "--workers: an integer in [0, 16], got 17"),
    (["--life", "1e3", "--out", "a.csv"], "--out: only used with --scatter"),
    (["--life", "1e3", "--samples", "3"], "--samples: 1 without --scatter"),
    (["--life", "1e3", "--scatter", "E2=5%"], "--out: a FILE.csv or FILE.parquet"),
    (["--life", "1e3", "--scatter", "E3=5%", "--out", "a.csv"], "--scatter: NAME=CV"),
    (["--life", "1e3", "--scatter", "E2=5%", "--out", "a.txt"],
     "--out: a file name ending in .csv or .parquet"),
    (["--life", "1e3", "--scatter", "E2=5%", "--samples", "0", "--out", "a.csv"],
     "--samples: an integer >= 1, got 0"),
    ([], "the following arguments are required: --life"),
])
def test_cli_errors_name_the_option(coarse_case_file: Path, tmp_path: Path, extra: list[str],
                                    message: str, capsys: pytest.CaptureFixture[str],
                                    monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(["allowable", str(coarse_case_file), *extra]) == 2
    err = capsys.readouterr().err
    assert err.startswith("aerodamage: error: ") and message in err, err
    assert len(err.strip().splitlines()) == 1
    assert not any(tmp_path.iterdir())  # nothing written


# ------------------------------------------------------------------- material scatter
@pytest.fixture(scope="module")
def scatter_points(case: Any) -> list[sweep.AllowablePoint]:
    return sweep.allowable_points(case, LIFE, 3, SCATTER, seed=1)


@pytest.fixture(scope="module")
def serial_rows(scatter_points: list[sweep.AllowablePoint],
                tmp_path_factory: pytest.TempPathFactory) -> dict[str, dict[str, Any]]:
    out = tmp_path_factory.mktemp("allow-serial") / "allow.csv"
    res = sweep.run_sweep(scatter_points, out, n_workers=0, task=sweep.run_allowable,
                          columns=sweep.ALLOWABLE_COLUMNS)
    assert (res.computed, res.error_rows, res.lost) == (3, 0, 0)
    rows = sweep.read_results(out, sweep.ALLOWABLE_COLUMNS)
    again = sweep.run_sweep(scatter_points, out, n_workers=0, task=sweep.run_allowable,
                            columns=sweep.ALLOWABLE_COLUMNS)
    assert (again.computed, again.skipped) == (0, 3)  # resumed: nothing recomputed
    return {r["key"]: r for r in rows}


@pytest.mark.slow
def test_scatter_allowables_and_their_b_basis(case: Any,
                                              scatter_points: list[sweep.AllowablePoint],
                                              serial_rows: dict[str, dict[str, Any]]) -> None:
    """Each sample's row is that sample's own allowable on the nominal λ̄ reference; the
    statistics are the normal B-basis of the three (k_B(3) = 6.157 of CMH-17)."""
    assert [p.key for p in scatter_points] == list(serial_rows)
    p = scatter_points[1]
    sp = p.sample_point
    assert sp.factor("E2") != 1.0 and sp.factor("k") != 1.0
    own = allowable(build_plant(sp.point_case(), case.mesh.n_modes_dynamics), LIFE,
                    d_r_ratio=sp.d_r_ratio())
    row = serial_rows[p.key]
    assert row["lambda_allowable"] == own.lam_allowable
    assert row["q_allowable_pa"] == pytest.approx(own.q_allowable_pa, rel=1e-12)
    assert row["q_allowable_pa"] == pytest.approx(case.q_of_lambda(own.lam_allowable),
                                                  rel=1e-12)
    assert row["sample"] == 1 and row["E2_factor"] == sp.factor("E2")
    lams = [r["lambda_allowable"] for r in serial_rows.values()]
    assert len(set(lams)) == 3  # the samples differ
    stats = sweep.allowable_statistics(list(serial_rows.values()))
    assert stats.n == 3 and stats.errors == 0 and stats.lam is not None
    mean = sum(lams) / 3
    s = math.sqrt(sum((v - mean) ** 2 for v in lams) / 2)
    assert stats.lam.value == pytest.approx(mean - 6.157 * s, abs=2e-3 * s)
    assert stats.lam.k_b == k_factor_normal(3)
    assert stats.q is not None
    assert stats.q.value == pytest.approx(b_basis([r["q_allowable_pa"] for r in
                                                   serial_rows.values()]).value, rel=1e-12)


@pytest.mark.slow
def test_scatter_on_a_local_cluster_equals_serial(
        scatter_points: list[sweep.AllowablePoint], serial_rows: dict[str, dict[str, Any]],
        tmp_path: Path) -> None:
    pytest.importorskip("distributed")
    out = tmp_path / "allow.parquet" if _has("pyarrow") else tmp_path / "allow.csv"
    res = sweep.run_sweep(scatter_points, out, n_workers=2, task=sweep.run_allowable,
                          columns=sweep.ALLOWABLE_COLUMNS)
    assert (res.computed, res.lost, res.threads) == (3, 0, 2)
    rows = sweep.read_results(out, sweep.ALLOWABLE_COLUMNS)
    physics = [n for n, _ in sweep.ALLOWABLE_COLUMNS if n not in sweep.RUN_COLUMNS]
    for r in rows:
        ref = serial_rows[r["key"]]
        assert {n: r[n] for n in physics} == {n: ref[n] for n in physics}


@pytest.mark.slow
def test_cli_scatter_writes_rows_statistics_and_figure(
        coarse_case_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "allow.csv"
    args = ["allowable", str(coarse_case_file), "--life", "1e3", "--samples", "2", "--scatter",
            "E2=5%,k=20%", "--seed", "1", "--workers", "0", "--out", str(out), "--json"]
    assert main(args) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["n"] == 2 and got["errors"] == 0 and got["sweep"]["computed"] == 2
    assert got["lambda"]["k_b"] == pytest.approx(20.581, abs=2e-3)  # CMH-17, n = 2
    assert got["lambda"]["b_basis"] < min(got["lambda_values"])
    figure = Path(got["figure"])
    assert figure == tmp_path / "allow-allowable.png" and figure.stat().st_size > 10000
    figure.unlink()
    assert main(args) == 0  # rerun: nothing recomputed, the figure drawn again
    again = json.loads(capsys.readouterr().out)
    assert again["sweep"]["computed"] == 0 and again["sweep"]["skipped"] == 2
    assert again["lambda"] == got["lambda"] and figure.is_file()


def _has(module: str) -> bool:
    import importlib.util

    return importlib.util.find_spec(module) is not None
