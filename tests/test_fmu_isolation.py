"""Module isolation of the FMUs in one process (issue 10).

Python imports a module by name once per process, and pythonfmu puts each FMU's
``resources/`` on ``sys.path``: two FMUs bundling a module of the same name (``fmi_support``,
``aerodamage``) would share whichever loaded first. build_fmu.py therefore names each build's
modules after a hash of its content (``fmi_support_<hash>``, ``aerodamage_<hash>``,
``<FMU>_<hash>``). Here, in a child process (capped, with a timeout) that runs FMPy's
FMU2Slave:

* two plate FMUs built from different sources (a temporary copy of ``fmu_src/`` whose
  operating point is lambda_bar = 17 instead of 18) each run their own code: their start
  values and initial outputs are those each was built with;
* the plate and the gust generator share no module of the project, and a host that has
  imported its own ``aerodamage`` first does not hand it to the FMU.

The pythonfmu package the builder embeds is the one module every pythonfmu FMU shares by
name (as the host's own pythonfmu when installed); all FMUs of the project are built with
the same version.
"""

from __future__ import annotations

import json
import os
import resource
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parent.parent
CHILD_MEMORY, CHILD_TIMEOUT = 3 * 1024**3, 600


def _cap() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (CHILD_MEMORY, CHILD_MEMORY))


def probe(fmus: list[str]) -> dict[str, Any]:
    """In this process (after importing the host's own ``aerodamage``): instantiate and
    initialise each FMU of ``fmus`` in turn, all instances alive together; per FMU its
    q_inf/lambda_bar (plate) and the project modules loaded from its unzip folder."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    import aerodamage  # the host's own copy, imported first

    out: dict[str, Any] = {"fmus": [], "host_aerodamage": aerodamage.__file__}
    live = []
    for fmu in fmus:
        md = read_model_description(fmu)
        unzip = os.path.realpath(extract(fmu))
        before = set(sys.modules)
        s = FMU2Slave(guid=md.guid, unzipDirectory=unzip,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="iso")
        s.instantiate()
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.exitInitializationMode()
        vrs = {v.name: v for v in md.modelVariables}
        row: dict[str, Any] = {"fmu": fmu, "starts": {}, "values": {}}
        for name in ("q_inf", "lambda_bar", "U"):
            if name in vrs:
                start = vrs[name].start
                row["starts"][name] = None if start is None else float(start)
                row["values"][name] = s.getReal([vrs[name].valueReference])[0]
        mods = {}
        for m in sorted(set(sys.modules) - before):
            f = getattr(sys.modules[m], "__file__", None)
            if f:
                mods[m] = os.path.realpath(f).startswith(unzip + os.sep)
        row["modules"] = mods
        live.append(s)
        out["fmus"].append(row)
    for s in live:
        s.terminate()
        s.freeInstance()
    return out


def _child(fmus: list[Path]) -> dict[str, Any]:
    res = subprocess.run([sys.executable, __file__, *map(str, fmus)], capture_output=True,
                         text=True, timeout=CHILD_TIMEOUT, preexec_fn=_cap, check=False)
    assert res.returncode == 0, res.stdout + res.stderr
    return json.loads(res.stdout.strip().splitlines()[-1])  # type: ignore[no-any-return]


@pytest.fixture(scope="module")
def other_plate(fmu_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The plate built from a copy of fmu_src/ whose operating point is lambda_bar = 17."""
    src = tmp_path_factory.mktemp("fmu_src_copy")
    for f in (ROOT / "fmu_src").glob("*.py"):
        shutil.copyfile(f, src / f.name)
    script = src / "plate_core.py"  # the plate's adapter logic, shared by both FMI versions
    text = script.read_text(encoding="utf-8")
    assert "PAPER_LAMBDA = 18.0" in text
    script.write_text(text.replace("PAPER_LAMBDA = 18.0", "PAPER_LAMBDA = 17.0"),
                      encoding="utf-8")
    out = tmp_path_factory.mktemp("other_plate")
    res = subprocess.run([sys.executable, str(ROOT / "build_fmu.py"), "--out", str(out),
                          "--src", str(src), "--only", "DamagedCompositePlate",
                          "--no-fmutool"], capture_output=True, text=True,
                         timeout=CHILD_TIMEOUT, preexec_fn=_cap, check=False)
    assert res.returncode == 0, res.stdout + res.stderr
    return out / "DamagedCompositePlate.fmu"


#: the project's bundled modules, by name (the slave scripts and their _<hash> modules)
PROJECT = ("fmi_support", "fmu_common", "plate_core", "aerodamage", "DamagedCompositePlate",
           "AerodamageGustGenerator")


def _project_modules(row: dict[str, Any]) -> dict[str, bool]:
    """The project's top-level modules an FMU loaded: name -> loaded from its own folder."""
    return {m: own for m, own in row["modules"].items()
            if m.startswith(PROJECT) and "." not in m}


def test_two_plates_from_different_sources_run_their_own_code(
        plate_fmu: Path, other_plate: Path) -> None:
    got = _child([plate_fmu, other_plate])
    first, second = got["fmus"]
    for row in (first, second):
        assert row["values"]["q_inf"] == pytest.approx(row["starts"]["q_inf"], rel=1e-12)
    assert first["values"]["lambda_bar"] == pytest.approx(18.0, rel=1e-9)
    assert second["values"]["lambda_bar"] == pytest.approx(17.0, rel=1e-9)
    a, b = _project_modules(first), _project_modules(second)
    assert a and b and all(a.values()) and all(b.values()), (a, b)
    assert not set(a) & set(b), set(a) & set(b)


def test_plate_and_gust_share_no_module_nor_the_hosts_aerodamage(
        plate_fmu: Path, gust_fmu: Path) -> None:
    got = _child([gust_fmu, plate_fmu])
    gust, plate = (_project_modules(r) for r in got["fmus"])
    assert any(m.startswith("fmi_support_") for m in gust), gust
    assert any(m.startswith("aerodamage_") for m in plate), plate
    assert all(gust.values()) and all(plate.values()), (gust, plate)
    assert not set(gust) & set(plate)
    assert "aerodamage" not in plate  # the host's copy stays the host's


if __name__ == "__main__":
    result = probe(sys.argv[1:])
    print(json.dumps(result), flush=True)
    os._exit(0)  # leave without pythonfmu's exit-time destructors (README "Known limitations")
