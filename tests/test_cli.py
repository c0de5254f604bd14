"""The command-line interface, run as a user would run it (a subprocess)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

PSI = 6894.757293168361
MODELS = (Path(__file__).resolve().parent.parent / "src" / "aerodamage" / "case"
          / "presets")


def run(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "aerodamage.frontends.cli", *args],
                          capture_output=True, text=True, timeout=120)


def test_lamina_json_reproduces_table_1_row() -> None:
    # Table 1, xi = 0.30: E1 = 19.67e6 psi, E2 = 1.08e6 psi, nu12 = 0.25
    out = run("lamina", "--xi", "0.3", "--json")
    assert out.returncode == 0, out.stderr
    d = json.loads(out.stdout)
    assert round(d["E1"] / PSI / 1e6, 2) == 19.67
    assert round(d["E2"] / PSI / 1e6, 2) == 1.08
    assert round(d["nu12"], 2) == 0.25
    assert d["G12"] == pytest.approx(0.7e6 * PSI, rel=1e-12)


def test_lamina_rejects_xi_out_of_range() -> None:
    out = run("lamina", "--xi", "0.9")
    assert out.returncode == 2
    assert out.stderr.count("\n") == 1 and "xi" in out.stderr and "Traceback" not in out.stderr


def test_flutter_json_keys_and_published_value(tmp_path: Path) -> None:
    png = tmp_path / "locus.png"
    out = run("flutter", "panel2d-ss", "--json", "--plot", str(png))
    assert out.returncode == 0, out.stderr
    d = json.loads(out.stdout)
    for key in ("lambda_cr", "kappa_cr", "lambda_fl", "kappa_fl", "q_flutter_pa",
                "flutter_frequency_hz"):
        assert key in d
    # Dowell: λ = 2 q a³/(β D) = 343.36 for the simply supported 2-D panel; λ̄ = λ D/D_R
    assert d["lambda_cr"] * 12 * (1 - 0.3**2) == pytest.approx(343.36, rel=5e-3)
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"


def test_flutter_physical_units_are_consistent() -> None:
    d = json.loads(run("flutter", "paper-cantilever", "--json").stdout)
    # q = λ̄ β D_R / (2 a³) with D_R = E2 h³ (Eq. 5), a = chord
    e2 = 1.45e6 * PSI
    h = 4 * 0.00544 * 0.0254
    a = 0.1524
    beta = (3.0**2 - 1) ** 0.5
    assert d["q_flutter_pa"] == pytest.approx(d["lambda_fl"] * beta * e2 * h**3 / (2 * a**3),
                                              rel=1e-9)


@pytest.mark.parametrize(
    ("edit", "key"),
    [
        (lambda s: s.replace('name = "AS4/3502"', 'name = "AS4/3502"\ncolour = 1'),
         "material.colour"),
        (lambda s: s.replace("mach = 3.0\n", ""), "aero.mach"),
        (lambda s: s.replace("ply_thickness = 1.38176e-4", "ply_thickness = -1.0"),
         "layup.ply_thickness"),
        (lambda s: s.replace('y0 = "clamped"', 'y0 = "glued"'), "edges.y0"),
        (lambda s: s.replace("angles_deg = [0.0, 90.0, 90.0, 0.0]", 'angles_deg = "0/90"'),
         "layup.angles_deg"),
        (lambda s: s.replace('[material]\nname = "AS4/3502"',
                             '[material]\ntype = "orthotropic"\nE1 = 1.4e11\nE2 = 1e10\n'
                             'nu12 = 5.0\nG12 = 5e9\nrho = 1500.0'), "material.nu12"),
    ],
)
def test_bad_case_file_one_line_error_exit_2(tmp_path: Path, edit, key: str) -> None:
    text = (MODELS / "paper-cantilever.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(edit(text))
    out = run("flutter", str(bad))
    assert out.returncode == 2
    assert out.stdout == ""
    assert out.stderr.count("\n") == 1, out.stderr
    assert "Traceback" not in out.stderr
    assert key in out.stderr


def test_evolve_json_keys_and_failure(tmp_path: Path) -> None:
    png = tmp_path / "evolve.png"
    out = run("evolve", "paper-cantilever", "--lambda", "20.2", "--json", "--plot", str(png))
    assert out.returncode == 0, out.stderr
    d = json.loads(out.stdout)
    for key in ("cycles_to_failure", "xi_max", "xi_mean", "lambda_fl_history", "failed"):
        assert key in d
    assert d["failed"] is True and d["cycles_to_failure"] > 0
    n, lam = zip(*d["lambda_fl_history"], strict=True)
    assert lam[0] == pytest.approx(20.40, rel=2e-3) and lam[-1] <= 20.2 + 1e-3
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_evolve_rejects_bad_lambda() -> None:
    out = run("evolve", "paper-cantilever", "--lambda", "-3")
    assert out.returncode == 2 and "lambda" in out.stderr and "Traceback" not in out.stderr


def test_python_m_aerodamage_entry_point() -> None:
    out = subprocess.run([sys.executable, "-m", "aerodamage", "lamina", "--xi", "0", "--json"],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert json.loads(out.stdout)["xi"] == 0.0


@pytest.mark.parametrize("argv", [["lamina"], ["lamina", "--xi", "abc"], ["nonsense"], []])
def test_usage_error_one_line_exit_2(argv: list[str], capsys: pytest.CaptureFixture[str]
                                     ) -> None:
    from aerodamage.frontends.cli import main

    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("aerodamage: error: "), err


def test_programming_error_is_not_a_usage_error(monkeypatch: pytest.MonkeyPatch) -> None:
    """Only bad input exits with status 2; a ValueError from a bug propagates (traceback)."""
    from aerodamage.frontends import cli

    def broken(*args: object, **kwargs: object) -> None:
        raise ValueError("a bug, not bad input")

    monkeypatch.setattr(cli, "damaged_properties", broken)
    with pytest.raises(ValueError, match="a bug"):
        cli.main(["lamina", "--xi", "0.3"])


def test_progress_bar_off_a_terminal_writes_a_line_per_tenth() -> None:
    import io

    from aerodamage.frontends.cli import ProgressBar

    stream = io.StringIO()
    bar = ProgressBar("sweep x", "points", stream=stream)
    for done in range(21):
        bar(done, 20)
    bar.close()
    lines = stream.getvalue().splitlines()
    assert len(lines) == 11 and lines[0] == "sweep x: 0/20 points"
    assert lines[-1] == "sweep x: 20/20 points"
    quiet = io.StringIO()
    evolve_bar = ProgressBar("evolve", "cycles", log_scale=True, lines=False, stream=quiet)
    evolve_bar(1e3, 1e8)
    assert quiet.getvalue() == ""
