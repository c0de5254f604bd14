"""Golden test: the CLI's JSON for the presets is unchanged by refactoring (issue 8).

Each entry of ``GOLDEN`` is a command line and the file in ``tests/golden/`` holding what it
printed when the golden files were made (see ``tests/golden/README.md``). Numbers are compared
to ``RTOL`` relative (bit-exact with ``AERODAMAGE_GOLDEN_EXACT=1``); strings, booleans, nulls
and the structure exactly.
"""

from __future__ import annotations

import json
import math
import os
import sys
from pathlib import Path
from typing import Any

import pytest

from aerodamage.frontends.cli import main

GOLDEN_DIR = Path(__file__).resolve().parent / "golden"
RTOL = 1e-12
GOLDEN: dict[str, list[str]] = {
    "flutter-paper-cantilever": ["flutter", "paper-cantilever", "--json"],
    "flutter-paper-cantilever-xi0.167": ["flutter", "paper-cantilever", "--xi-uniform",
                                         "0.167", "--json"],
    "flutter-panel2d-ss": ["flutter", "panel2d-ss", "--json"],
    "flutter-panel2d-cc": ["flutter", "panel2d-cc", "--json"],
    "flutter-square-ssss": ["flutter", "square-ssss", "--json"],
    "flutter-square-cccc": ["flutter", "square-cccc", "--json"],
    "evolve-19.9": ["evolve", "paper-cantilever", "--lambda", "19.9", "--json"],
    "evolve-18": ["evolve", "paper-cantilever", "--lambda", "18", "--max-cycles", "1e6",
                  "--json"],
    "evolve-19.9-direct": ["evolve", "paper-cantilever", "--lambda", "19.9", "--method",
                           "direct", "--max-cycles", "3000", "--json"],
}
SLOW = {"reproduce-quick": ["reproduce", "--quick", "--out", "{tmp}", "--json"]}


def _run(argv: list[str], tmp: Path, capsys: pytest.CaptureFixture[str]) -> Any:
    code = main([a.replace("{tmp}", str(tmp)) for a in argv])
    out = capsys.readouterr().out
    assert code == 0, out
    return json.loads(out)


def assert_same(got: Any, want: Any, where: str = "$") -> None:
    """Recursive comparison: numbers to RTOL (or exactly), everything else exactly."""
    exact = os.environ.get("AERODAMAGE_GOLDEN_EXACT") == "1"
    if isinstance(want, dict):
        assert isinstance(got, dict) and set(got) == set(want), f"{where}: keys differ"
        for k in want:
            assert_same(got[k], want[k], f"{where}.{k}")
    elif isinstance(want, list):
        assert isinstance(got, list) and len(got) == len(want), f"{where}: lengths differ"
        for i, (g, w) in enumerate(zip(got, want, strict=True)):
            assert_same(g, w, f"{where}[{i}]")
    elif isinstance(want, float) and not isinstance(want, bool):
        assert isinstance(got, (int, float)), f"{where}: {got!r} is not a number"
        ok = got == want if exact else math.isclose(got, want, rel_tol=RTOL, abs_tol=0.0)
        assert ok, f"{where}: {got!r} != golden {want!r}"
    else:
        assert got == want and type(got) is type(want), f"{where}: {got!r} != golden {want!r}"


@pytest.mark.parametrize("name", sorted(GOLDEN))
def test_golden(name: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    want = json.loads((GOLDEN_DIR / f"{name}.json").read_text())
    assert_same(_run(GOLDEN[name], tmp_path, capsys), want)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SLOW))
def test_golden_slow(name: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    want = json.loads((GOLDEN_DIR / f"{name}.json").read_text())
    assert_same(_run(SLOW[name], tmp_path, capsys), want)


if __name__ == "__main__":  # regenerate: python tests/test_golden.py --regenerate
    import contextlib
    import io
    import tempfile

    if sys.argv[1:] != ["--regenerate"]:
        raise SystemExit("usage: python tests/test_golden.py --regenerate")
    with tempfile.TemporaryDirectory() as tmp:
        for name, argv in {**GOLDEN, **SLOW}.items():
            buf = io.StringIO()
            with contextlib.redirect_stdout(buf):
                main([a.replace("{tmp}", tmp) for a in argv])
            (GOLDEN_DIR / f"{name}.json").write_text(buf.getvalue())
            print(f"wrote {name}.json")
