"""Every README route works as written.

The README's section "Running the FMU" gives one bash block per importer, each after a
marker ``<!-- route: NAME -->``: FMPy (FMI 2.0 and FMI 3.0) and the C host on the plate,
fmpy.ssp, libcosim (SSP and OSP file) and Ecos on the system ``AerodamageGustPlate.ssp``.
Each block runs here exactly as written, in bash (``-e -o pipefail``), in a temporary folder
with the repository's layout (``models/`` holding the FMUs built for this session,
``models/fmi3/``, ``tests/c_host/host.c``, ``run_paper_case.py``, ``.venv`` the environment
running the tests), with the environment a user's shell has (no BLAS thread settings of the
test session), capped in memory and time. The numbers must agree: the plate alone under
FMPy and the C host to 1e-9, the FMI 3.0 plate under FMPy bit for bit with the FMI 2.0 one;
the system under fmpy.ssp, libcosim (both files) and Ecos to 1e-9. The main job's last
command, ``.venv/bin/python run_paper_case.py --out out``, runs too (both figures), and
with a bad start value it fails with one line naming it.
"""

from __future__ import annotations

import os
import re
import resource
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
README = ROOT / "README.md"
ROUTES = ("fmpy", "fmpy-fmi3", "c-host", "fmpy-ssp", "libcosim", "ecos")
SYSTEM_FILES = ("DamagedCompositePlate.fmu", "AerodamageGustGenerator.fmu",
                "AerodamageGustPlate.ssp", "OspSystemStructure.xml")
#: address-space cap [bytes] and time limit [s] of one block (bash and what it starts)
MEMORY, TIMEOUT = 4 * 1024**3, 600
NUMBER = r"([-+0-9.eE]+|nan|inf)"


def routes() -> dict[str, str]:
    """{route name: its bash block} from the README's markers."""
    text = README.read_text(encoding="utf-8")
    found = re.findall(r"<!-- route: ([\w-]+) -->\n```bash\n(.*?)```", text, flags=re.S)
    return dict(found)


def main_job_command() -> str:
    """The last command of the README's main job (the block that runs run_paper_case.py)."""
    text = README.read_text(encoding="utf-8")
    blocks = [b.strip() for b in re.findall(r"```bash\n(.*?)```", text, flags=re.S)
              if "run_paper_case.py" in b and "python3 -m venv" in b]
    assert len(blocks) == 1, "one README block sets up and runs the main job"
    return blocks[0].split(" && ")[-1]


@pytest.fixture(scope="module")
def layout(fmu_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder with the repository's layout for the README's commands."""
    if shutil.which("bash") is None:
        pytest.skip("no bash")
    root = tmp_path_factory.mktemp("readme")
    (root / "models").mkdir()
    for name in SYSTEM_FILES:
        shutil.copyfile(fmu_dir / name, root / "models" / name)
    (root / "models" / "fmi3").mkdir()
    shutil.copyfile(fmu_dir / "fmi3" / "DamagedCompositePlate.fmu",
                    root / "models" / "fmi3" / "DamagedCompositePlate.fmu")
    (root / "tests" / "c_host").mkdir(parents=True)
    shutil.copyfile(ROOT / "tests" / "c_host" / "host.c", root / "tests" / "c_host" / "host.c")
    shutil.copyfile(ROOT / "run_paper_case.py", root / "run_paper_case.py")
    (root / ".venv").symlink_to(Path(sys.prefix), target_is_directory=True)
    return root


def _cap() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (MEMORY, MEMORY))


def shell_environment() -> dict[str, str]:
    """The environment of a user's shell: the test session's BLAS settings removed."""
    env = dict(os.environ)
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS",
                "AERODAMAGE_TEST_FMU_DIR", "PYTHONPATH"):
        env.pop(var, None)
    return env


def start(command: str, cwd: Path) -> subprocess.Popen[str]:
    """Run ``command`` as written in bash in ``cwd`` (in the background)."""
    return subprocess.Popen(["bash", "-e", "-o", "pipefail", "-c", command], cwd=cwd,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=shell_environment(), preexec_fn=_cap)


def finish(proc: subprocess.Popen[str], *, status: int = 0) -> tuple[str, str]:
    """(stdout, stderr) of a command started by :func:`start`, which must exit ``status``."""
    try:
        out, err = proc.communicate(timeout=TIMEOUT)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        pytest.fail(f"did not finish in {TIMEOUT} s:\n{proc.args[-1]}\n{err[-3000:]}")
    assert proc.returncode == status, (f"exit {proc.returncode}:\n{proc.args[-1]}\n"
                                       f"stdout: {out[-2000:]}\nstderr: {err[-3000:]}")
    return out, err


def xi_values(out: str) -> list[float]:
    """Every ``xi_max = X`` a route printed."""
    return [float(x) for x in re.findall(rf"xi_max = {NUMBER}", out)]


def test_the_readme_gives_every_route() -> None:
    assert tuple(routes()) == ROUTES
    assert main_job_command() == ".venv/bin/python run_paper_case.py --out out"


def test_the_readme_c_host_command_runs_as_written(layout: Path) -> None:
    blocks = routes()
    procs = {name: start(blocks[name], layout) for name in ("fmpy", "c-host")}
    out = {name: finish(proc)[0] for name, proc in procs.items()}
    match = re.search(rf"t = ([0-9.]+) s: tip_displacement = {NUMBER} m, xi_max = {NUMBER}",
                      out["fmpy"])
    assert match, out["fmpy"]
    t, tip, xi = (float(g) for g in match.groups())
    assert t == pytest.approx(1.0) and xi > 0.0
    last = out["c-host"].strip().splitlines()[-1].split(",")
    host_t, host_tip, host_xi = (float(x) for x in last)
    assert host_t == pytest.approx(1.0, abs=1e-12)
    assert host_tip == pytest.approx(tip, rel=1e-9, abs=0)
    assert host_xi == pytest.approx(xi, rel=1e-9, abs=0)
    assert (layout / "out" / "host").is_file()


def test_the_fmi3_route_gives_the_fmi2_numbers(layout: Path) -> None:
    """The FMI 3.0 plate over its DefaultExperiment: the FMI 2.0 plate's numbers, bit for
    bit, and its array output xi (mesh.ny x mesh.nx x plies) whose maximum is xi_max."""
    blocks = routes()
    procs = {name: start(blocks[name], layout) for name in ("fmpy", "fmpy-fmi3")}
    out = {name: finish(proc)[0] for name, proc in procs.items()}
    pattern = rf"t = ([0-9.]+) s: tip_displacement = {NUMBER} m, xi_max = {NUMBER}"
    two, three = (re.search(pattern, out[name]) for name in ("fmpy", "fmpy-fmi3"))
    assert two and three, out
    assert three.groups() == two.groups()
    match = re.search(rf"xi \(11, 10, 4\), max {NUMBER}", out["fmpy-fmi3"])
    assert match and float(match.group(1)) == float(three.group(3)), out["fmpy-fmi3"]


def test_system_routes_agree(layout: Path) -> None:
    """fmpy.ssp, libcosim (SSP and OSP file) and Ecos on the system, each given nothing but
    the file: the same system (the SSP's FMUs start with its values)."""
    blocks = routes()
    procs = {name: start(blocks[name], layout) for name in ("fmpy-ssp", "libcosim", "ecos")}
    out = {name: finish(proc)[0] for name, proc in procs.items()}
    (ssp, osp) = xi_values(out["libcosim"])
    (ecos,) = xi_values(out["ecos"])
    (fmpy_ssp,) = xi_values(out["fmpy-ssp"])
    assert ssp > 0.0
    assert osp == pytest.approx(ssp, rel=1e-9, abs=0)
    assert ecos == pytest.approx(ssp, rel=1e-9, abs=0)
    assert fmpy_ssp == pytest.approx(ssp, rel=1e-9, abs=0)
    assert "t = 1.000 s" in out["ecos"] and "200 steps" in out["fmpy-ssp"]


def test_main_job_runs_as_written(layout: Path) -> None:
    out, err = finish(start(main_job_command(), layout))
    assert "lambda = 18:" in out and "lambda = 19.9:" in out, out + err
    png = layout / "out" / "paper-case-fmu.png"
    assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"
    assert (layout / "out" / "paper-case-fmu-lambda18.csv").is_file()
    field = layout / "out" / "paper-case-fmu3-damage-field.png"
    assert field.stat().st_size > 10_000 and field.read_bytes()[:4] == b"\x89PNG"
    assert "max(xi) == xi_max: yes, max(peak_sigma2) == max_sigma2: yes" in out


@pytest.mark.parametrize(("extra", "named"), [
    ("--start geometry.chord=-2", "geometry.chord"),
    ("--start no_such_variable=1", "no_such_variable"),
])
def test_main_job_fails_loudly(layout: Path, extra: str, named: str) -> None:
    """A run the FMU refuses ends with status 1 and one line naming the cause."""
    out, err = finish(start(f"{main_job_command()} {extra}", layout), status=1)
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("run_paper_case.py: error: lambda = 18: ") and named in lines[0]
