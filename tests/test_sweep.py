"""Dask-distributed parameter sweeps (``aerodamage.frontends.sweep``, ``aerodamage sweep``).

On a coarse version of the paper's cantilever (6x7 elements, 12/8 modes) at operating points
near λ̄_FL, where the plate fails within a few hundred to a few thousand cycles: the rows of a
LocalCluster (2 worker processes on loopback) equal the serial ones exactly, an interrupted
sweep resumes without recomputing finished points (CSV and parquet), a worker killed
mid-sweep loses no point, the FMU backend runs on the workers, and the CLI writes its
figures and rejects bad arguments with one line.
"""

from __future__ import annotations

import csv
import math
import os
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("distributed")

from aerodamage.case.loader import load_case
from aerodamage.frontends import sweep
from aerodamage.frontends.cli import main

ROOT = Path(__file__).resolve().parent.parent
PHYSICS = [n for n in sweep.COLUMN_NAMES if n not in sweep.RUN_COLUMNS]
LAMS = [19.95, 20.15, 20.3]


@pytest.fixture(autouse=True)
def deadline() -> Any:
    """Each test of this module is bounded: a hung cluster fails the test after 120 s."""
    if not hasattr(signal, "SIGALRM"):
        yield
        return

    def expire(signum: int, frame: Any) -> None:
        raise TimeoutError("test_sweep: the test ran for more than 120 s")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.alarm(120)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


@pytest.fixture(scope="module")
def case(coarse_case_file: Path) -> Any:
    return load_case(coarse_case_file)


@pytest.fixture(scope="module")
def pts(case: Any) -> list[sweep.SweepPoint]:
    """8 points: 3 λ̄ x the preset's [0/90]s and [-15/90]s (which does not fail), and two
    material samples (E2 and k scatter) at one λ̄."""
    return (sweep.points(case, LAMS, [0.0, -15.0], max_cycles=1e4)
            + sweep.points(case, [20.15], samples=2, scatter={"E2": 0.05, "k": 0.2},
                           max_cycles=1e4))


@pytest.fixture(scope="module")
def serial(pts: list[sweep.SweepPoint]) -> dict[str, dict[str, Any]]:
    """The rows computed one after the other in this process."""
    return {p.key: sweep.run_point(p) for p in pts}


@pytest.fixture(scope="module")
def client() -> Any:
    from distributed import Client

    cluster = sweep.local_cluster(2)
    c = Client(cluster)
    yield c
    c.close()
    cluster.close()


def same_physics(rows: list[dict[str, Any]], serial: dict[str, dict[str, Any]]) -> None:
    assert len(rows) == len(serial)
    assert len({r["key"] for r in rows}) == len(rows)
    for r in rows:
        ref = serial[r["key"]]
        for name in PHYSICS:
            assert r[name] == ref[name] or (_nan(r[name]) and _nan(ref[name])), \
                (name, r[name], ref[name])


def _nan(value: Any) -> bool:
    return isinstance(value, float) and math.isnan(value)


# ----------------------------------------------------------------------------- points
def test_points_keys_layups_and_scatter(case: Any, pts: list[sweep.SweepPoint],
                                        serial: dict[str, dict[str, Any]]) -> None:
    again = sweep.points(case, LAMS, [0.0, -15.0], max_cycles=1e4)
    assert [p.key for p in again] == [p.key for p in pts[:6]]  # stable
    assert len({p.key for p in pts}) == len(pts)
    renamed = sweep.points(load_case("paper-cantilever"), [19.95])[0]
    assert renamed.key != pts[0].key  # another mesh: another case
    assert sweep.points(case, [19.95], [0.0], max_cycles=1e5)[0].key != pts[0].key
    # the outer plies take θ, the inner keep theirs ([θ/90]s); θ = 0 is the preset
    assert pts[3].point_case().layup.angles_deg == (-15.0, 90.0, 90.0, -15.0)
    assert pts[0].point_case() == case
    # a sample is one specimen: lognormal, mean 1; adding k leaves the E2 draws unchanged
    e2 = [sweep.scatter_factors({"E2": 0.05}, s, 0)[0][1] for s in range(4000)]
    mean = sum(e2) / len(e2)
    sd = math.sqrt(sum((v - mean) ** 2 for v in e2) / len(e2))
    assert mean == pytest.approx(1.0, abs=0.003) and sd == pytest.approx(0.05, rel=0.05)
    assert sweep.scatter_factors({"E2": 0.05, "k": 0.2}, 7, 0)[0] == \
        sweep.scatter_factors({"E2": 0.05}, 7, 0)[0]
    p = pts[6]
    c = p.point_case()
    assert c.material.E2 == case.material.E2 * p.factor("E2")
    assert c.damage_law.k == case.damage_law.k * p.factor("k")
    # the physics: the preset fails after some cycles, sooner at higher λ̄; [-15/90]s not
    rows = [serial[q.key] for q in pts]
    assert all(not r["error"] for r in rows)
    ttf = [r["cycles_to_failure"] for r in rows[:3]]
    assert all(r["failed"] for r in rows[:3]) and ttf[0] > ttf[1] > ttf[2] > 0
    assert rows[0]["lambda_fl"] == pytest.approx(20.407, abs=2e-3)
    assert not any(r["failed"] for r in rows[3:6])
    with pytest.raises(ValueError, match="samples"):
        sweep.points(case, [20.0], samples=3)
    with pytest.raises(ValueError, match="scatter"):
        sweep.points(case, [20.0], samples=2, scatter={"Q": 0.1})


#: the columns of the sweep's output before issue 11, in their order
COLUMNS_BEFORE_ISSUE_11 = (
    "key", "backend", "case", "lambda", "theta_deg", "layup", "sample", "E1_factor",
    "E2_factor", "G12_factor", "nu12_factor", "rho_factor", "k_factor", "lambda_cr",
    "kind_cr", "lambda_fl", "failed", "saturated", "cycles_to_failure", "cycles", "xi_max",
    "xi_mean", "lambda_fl_end", "n_evaluations", "error", "wall_time_s", "host", "pid")


def test_failure_mode_columns(pts: list[sweep.SweepPoint],
                              serial: dict[str, dict[str, Any]], tmp_path: Path) -> None:
    """The existing columns keep their names and places; ``failure_mode`` and the cycles to
    each mode of FAILURE_MODES follow: the first mode's cycles are cycles_to_failure, the
    modes not reached NaN (also after a CSV round trip), and a flutter map leaves them
    empty."""
    from aerodamage.kernels.failure import FAILURE_MODES

    n_old = len(COLUMNS_BEFORE_ISSUE_11)
    assert sweep.COLUMN_NAMES[:n_old] == COLUMNS_BEFORE_ISSUE_11
    assert sweep.COLUMN_NAMES[n_old:] == ("failure_mode", *sweep.MODE_COLUMNS)
    assert sweep.MODE_COLUMNS == tuple(f"cycles_{m}" for m in FAILURE_MODES)
    rows = [serial[q.key] for q in pts]
    failed = [r for r in rows if r["failed"]]
    assert failed and any(not r["failed"] for r in rows)
    for r in rows:
        if r["failed"]:
            assert r["failure_mode"] in FAILURE_MODES
            assert r[f"cycles_{r['failure_mode']}"] == r["cycles_to_failure"]
        else:
            assert r["failure_mode"] == ""
            assert all(_nan(r[c]) for c in sweep.MODE_COLUMNS)
    out = tmp_path / "modes.csv"
    sweep.run_sweep(pts[:1], out, n_workers=0)
    (back,) = sweep.read_results(out)
    first = serial[pts[0].key]
    for c in ("failure_mode", *sweep.MODE_COLUMNS):
        assert back[c] == first[c] or (_nan(back[c]) and _nan(first[c])), c
    flutter_map = sweep.run_point(sweep.points(pts[0].case, [19.95], evolve=False)[0])
    assert flutter_map["failure_mode"] is None
    assert all(flutter_map[c] is None for c in sweep.MODE_COLUMNS)


def test_time_to_failure_figure_marks_the_material_modes(
        serial: dict[str, dict[str, Any]], tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Rows that failed by a material mode get its marker and one legend entry per mode."""
    from aerodamage.frontends.sweep import figures

    rows = [dict(r) for r in serial.values() if r["failed"]]
    rows[0].update(failure_mode="saturation")
    rows[1].update(failure_mode="ply_strength")
    rows[2].update(failure_mode="saturation")
    labels: list[str] = []
    real = figures.pyplot

    def spy() -> Any:
        plt = real()
        save = plt.Figure.savefig

        def savefig(fig: Any, *args: Any, **kwargs: Any) -> Any:
            for ax in fig.axes:
                labels.extend(h.get_label() for h in ax.get_legend_handles_labels()[0])
            return save(fig, *args, **kwargs)

        monkeypatch.setattr(plt.Figure, "savefig", savefig)
        return plt

    monkeypatch.setattr(figures, "pyplot", spy)
    paths = sweep.plot_results(rows, tmp_path / "m.csv")
    assert paths[0].name == "m-time-to-failure.png" and paths[0].stat().st_size > 1000
    assert labels.count("saturation") == 1 and labels.count("ply strength") == 1


def test_unphysical_sample_gives_an_error_row(case: Any) -> None:
    p = sweep.SweepPoint(case=case, lam=20.0, factors=(("nu12", 100.0),))
    row = sweep.run_point(p)
    assert "nu12" in row["error"] and row["lambda_fl"] is None and row["pid"] == os.getpid()


def test_import_stays_light() -> None:
    code = ("import sys, aerodamage.frontends.sweep, aerodamage.frontends.cli; "
            "print(sorted(m for m in ('dask', 'distributed', 'fmpy', 'pyarrow', 'matplotlib') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60, check=True)
    assert out.stdout.strip() == "[]"


# ------------------------------------------------------------------------ distributed
def test_local_cluster_equals_serial(client: Any, pts: list[sweep.SweepPoint],
                                     serial: dict[str, dict[str, Any]], tmp_path: Path
                                     ) -> None:
    seen: list[tuple[int, int]] = []
    res = sweep.run_sweep(pts, tmp_path / "r.csv", client=client,
                          progress=lambda d, t: seen.append((d, t)))
    assert (res.total, res.computed, res.skipped, res.lost, res.threads) == (8, 8, 0, 0, 2)
    assert seen[0] == (0, 8) and seen[-1] == (8, 8)
    rows = sweep.read_results(tmp_path / "r.csv")
    assert [r["key"] for r in rows] == [p.key for p in pts]  # rewritten in point order
    same_physics(rows, serial)
    assert os.getpid() not in {r["pid"] for r in rows}  # computed on the workers


def test_parquet_interrupted_and_resumed(client: Any, pts: list[sweep.SweepPoint],
                                         serial: dict[str, dict[str, Any]],
                                         tmp_path: Path) -> None:
    out = tmp_path / "r.parquet"

    def stop_after_three(done: int, total: int) -> None:
        if done >= 3:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        sweep.run_sweep(pts, out, client=client, progress=stop_after_three)
    parts = sorted((tmp_path / "r.parquet.parts").glob("part-*.parquet"))
    assert len(parts) == 3 and not out.exists()  # written as they arrived, not consolidated
    done = {p.stem.removeprefix("part-") for p in parts}
    computed: list[str] = []
    res = sweep.run_sweep(pts, out, client=client,
                          progress=lambda d, t: computed.append(d))
    assert (res.skipped, res.computed, res.lost) == (3, 5, 0)
    assert out.is_file() and not (tmp_path / "r.parquet.parts").exists()
    rows = sweep.read_results(out)
    assert [r["key"] for r in rows] == [p.key for p in pts]
    same_physics(rows, serial)
    # delete two rows from the consolidated file: only those two are computed again
    import pyarrow as pa
    import pyarrow.parquet as pq

    keep = [r for r in rows if r["key"] not in (pts[1].key, pts[6].key)]
    pq.write_table(pa.Table.from_pylist(keep, schema=pq.read_schema(out)), out)
    before = {r["key"]: r["pid"] for r in keep}
    res = sweep.run_sweep(pts, out, client=client)
    assert (res.skipped, res.computed) == (6, 2)
    rows = sweep.read_results(out)
    same_physics(rows, serial)
    assert all(before[r["key"]] == r["pid"] for r in rows if r["key"] in before)
    assert done <= {r["key"] for r in rows}


def test_csv_interrupt_with_a_cut_line_resumes_serially(pts: list[sweep.SweepPoint],
                                                        serial: dict[str, dict[str, Any]],
                                                        tmp_path: Path) -> None:
    out = tmp_path / "r.csv"
    few = pts[:4]

    def stop_after_two(done: int, total: int) -> None:
        if done >= 2:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        sweep.run_sweep(few, out, n_workers=0, progress=stop_after_two)
    with open(out, "a", encoding="utf-8") as fh:  # a row cut short by the interrupt
        fh.write(f"{few[2].key},python,coarse-cantil")
    assert len(sweep.read_results(out)) == 2
    res = sweep.run_sweep(few, out, n_workers=0)
    assert (res.skipped, res.computed, res.threads) == (2, 2, 0)
    with open(out, newline="", encoding="utf-8") as fh:
        lines = list(csv.reader(fh))
    assert tuple(lines[0]) == sweep.COLUMN_NAMES and len(lines) == 5
    rows = sweep.read_results(out)
    assert [r["key"] for r in rows] == [p.key for p in few]
    same_physics(rows, {p.key: serial[p.key] for p in few})


def test_fmu_backend_runs_on_the_workers(client: Any, case: Any, plate_fmu: Path,
                                         serial: dict[str, dict[str, Any]],
                                         pts: list[sweep.SweepPoint], tmp_path: Path) -> None:
    opts = sweep.fmu_options(plate_fmu, stop_time=0.6)
    fpts = sweep.points(case, [20.15, 20.3], backend="fmu", fmu=opts, max_cycles=1e4)
    assert {p.key for p in fpts}.isdisjoint(p.key for p in pts)
    res = sweep.run_sweep(fpts, tmp_path / "f.csv", client=client)
    assert (res.computed, res.lost, res.error_rows) == (2, 0, 0)
    rows = sweep.read_results(tmp_path / "f.csv")
    ref = {r["lambda"]: r for r in serial.values() if r["theta_deg"] == 0.0
           and r["sample"] == 0 and r["E2_factor"] == 1.0}
    for r in rows:
        assert r["backend"] == "fmu" and r["pid"] != os.getpid()
        py = ref[r["lambda"]]
        assert r["lambda_fl"] == pytest.approx(py["lambda_fl"], rel=2e-3)
        assert r["failed"] and r["lambda_fl_end"] <= r["lambda"] + 0.05
        # the same order of life: the FMU starts from rest (near λ̄_FL the response takes many
        # cycles to build up) and counts damage in blocks of time_scale cycles, the
        # cycle-jump evolution starts in the periodic steady state
        assert 0.5 < r["cycles_to_failure"] / py["cycles_to_failure"] < 5.0
        # the FMU's failure_mode output names the mode; its cycles are the failure's
        assert r["failure_mode"] == py["failure_mode"] == "flutter"
        assert r["cycles_flutter"] == r["cycles_to_failure"]
        assert all(_nan(r[c]) for c in sweep.MODE_COLUMNS if c != "cycles_flutter")
    # the FMU was shipped to every worker's local directory (no shared file system needed)
    name = f"aerodamage-{opts.sha256[:32]}.fmu"
    found = client.run(lambda dask_worker: (Path(dask_worker.local_directory) / name)
                       .is_file())
    assert found and all(found.values())


#: one FMU point in a fresh process (its FMU never loads into the test process); extra start
#: values (JSON) patched into the backend's start values stand for a bad parameter
FMU_POINT = """
import json, os, sys
from aerodamage.case.loader import load_case
from aerodamage.frontends import sweep
from aerodamage.frontends.sweep import backends
case_file, fmu, lam, extra = sys.argv[1], sys.argv[2], float(sys.argv[3]), json.loads(sys.argv[4])
if extra:
    start = backends.fmu_start_values
    backends.fmu_start_values = lambda c, o: {**start(c, o), **extra}
(point,) = sweep.points(load_case(case_file), [lam], backend="fmu",
                        fmu=sweep.fmu_options(fmu, stop_time=0.1), max_cycles=1e4)
row = backends.run_point(point)
print(json.dumps({k: row[k] for k in ("error", "failed", "cycles", "n_evaluations")}))
sys.stdout.flush()
os._exit(0)
"""


@pytest.mark.parametrize(("lam", "extra", "named"), [
    (20000.0, {}, "q_inf"),  # q = 1.3e7 Pa, beyond the input's declared range
    (20.15, {"geometry.chord": -2.0}, "geometry.chord"),  # refused at initialisation
])
def test_fmu_backend_gives_an_error_row_not_a_short_result(
        coarse_case_file: Path, plate_fmu: Path, lam: float, extra: dict[str, Any],
        named: str) -> None:
    """A point the FMU refuses gives a row whose error is the FMU's message (naming the
    input or parameter), not a row of results cut short."""
    import json

    res = subprocess.run([sys.executable, "-c", FMU_POINT, str(coarse_case_file), str(plate_fmu),
                          repr(lam), json.dumps(extra)], capture_output=True, text=True,
                         timeout=100, env={**os.environ, "OPENBLAS_NUM_THREADS": "1"},
                         check=False)
    assert res.returncode == 0, res.stderr[-3000:]
    row = json.loads(res.stdout.strip().splitlines()[-1])
    assert row["error"] and row["error"].startswith("fmu: ") and named in row["error"], row
    assert "\n" not in row["error"]
    assert row["failed"] is None and row["cycles"] is None  # no results reported


def test_cli_sweep_writes_csv_and_figures(coarse_case_file: Path, client: Any, tmp_path: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cli" / "s.csv"
    rc = main(["sweep", str(coarse_case_file), "--lambda", "20.15:20.3:2", "--layup-angles", "0",
               "--max-cycles", "1e4", "--out", str(out), "--workers", "1"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert "2 points computed" in captured.out
    rows = sweep.read_results(out)
    assert [r["lambda"] for r in rows] == [20.15, 20.3] and all(r["failed"] for r in rows)
    for png in sweep.plot_paths(out):
        assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"
    # the same command against an existing cluster: everything is already there
    rc = main(["sweep", str(coarse_case_file), "--lambda", "20.15:20.3:2", "--layup-angles", "0",
               "--max-cycles", "1e4", "--out", str(out), "--no-plots",
               "--scheduler", client.scheduler.address])
    assert rc == 0 and "0 points computed, 2 already" in capsys.readouterr().out


@pytest.mark.parametrize(("args", "option"), [
    (["--lambda", "20:16:x"], "--lambda"),
    (["--lambda", "18", "--scatter", "E2=abc"], "--scatter"),
    (["--lambda", "18", "--scatter", "Q=5%"], "--scatter"),
    (["--lambda", "18", "--samples", "3"], "--samples"),
    (["--lambda", "18", "--samples", "zero", "--scatter", "E2=5%"], "--samples"),
    (["--lambda", "18", "--layup-angles", "0,a"], "--layup-angles"),
    (["--lambda", "18", "--max-cycles", "-1"], "--max-cycles"),
    (["--lambda", "18", "--workers", "-1"], "--workers"),
    (["--lambda", "18", "--backend", "fmu", "--fmu", "missing.fmu"], "--fmu"),
    (["--lambda", "18", "--out", "x.txt"], "--out"),
])
def test_cli_bad_arguments_exit_2_with_one_line(coarse_case_file: Path, tmp_path: Path,
                                                capsys: pytest.CaptureFixture[str],
                                                args: list[str], option: str) -> None:
    if "--out" not in args:
        args = [*args, "--out", str(tmp_path / "x.csv")]
    rc = main(["sweep", str(coarse_case_file), *args])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.count("\n") == 1 and err.startswith(f"aerodamage: error: {option}:"), err
    assert not (tmp_path / "x.csv").exists()


def test_worker_killed_mid_sweep_loses_no_point(client: Any, pts: list[sweep.SweepPoint],
                                                serial: dict[str, dict[str, Any]],
                                                tmp_path: Path) -> None:
    """SIGKILL a worker that is busy with a point when the first row arrives: the scheduler
    reschedules its tasks on the other worker (the nanny restarts the killed one)."""
    client.wait_for_workers(2, timeout=60)
    pids = client.run(os.getpid)
    killed: dict[str, Any] = {}

    def kill_busy_worker(done: int, total: int) -> None:
        if done < 1 or killed:
            return
        busy = {w: keys for w, keys in client.processing().items() if keys}
        victim = next(iter(busy))
        os.kill(pids[victim], signal.SIGKILL)
        killed.update(pid=pids[victim], points={str(k).split("-")[2] for k in busy[victim]})

    res = sweep.run_sweep(pts, tmp_path / "k.csv", client=client, progress=kill_busy_worker)
    assert killed, "no worker was killed"
    assert (res.computed, res.lost) == (len(pts), 0)
    rows = sweep.read_results(tmp_path / "k.csv")
    assert [r["key"] for r in rows] == [p.key for p in pts]
    same_physics(rows, serial)
    # the points the killed worker was computing were computed again by another process
    redone = [r for r in rows if r["key"] in killed["points"]]
    assert redone and all(r["pid"] != killed["pid"] for r in redone)
