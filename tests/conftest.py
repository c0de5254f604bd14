"""Shared pytest fixtures and the test tiers (markers, see README "Tests").

Tiers (markers registered in pyproject.toml, ``--strict-markers``):

* ``kernel`` -- the fast tier, given here to whole modules (:data:`KERNEL_MODULES`): the
  kernels, the case files, the checks against published values and the repository rules.
  Seconds in all; no FMU, no Dask, no subprocess (but ``git ls-files``). ``pytest -m kernel``.
* ``fmu`` -- given here to ``tests/test_fmu_*.py`` and ``tests/test_fmu3*.py`` and to every
  test that uses the ``fmu_dir`` fixture (directly or through ``plate_fmu`` / ``gust_fmu`` /
  ``plate_fmu3``): builds or runs the FMUs. ``pytest -m fmu``.
* ``slow`` -- set by the tests themselves (more than about 5 s each). ``pytest -m "not slow"``.

A test marked ``slow`` is never in the ``kernel`` tier.
"""

from __future__ import annotations

import os

# Single-threaded BLAS before numpy is imported anywhere: the package's matrices are small,
# and threaded OpenBLAS oversubscribes a loaded 2-core machine (see aerodamage/__init__.py).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import pytest

# ================================================================================ test tiers
#: Test modules of the fast tier (marker ``kernel``). A new module belongs here if it runs in
#: a few seconds without FMUs, Dask or the command line in a subprocess.
KERNEL_MODULES = frozenset({
    "test_aero", "test_beam", "test_case", "test_checks", "test_damage", "test_dynamics",
    "test_flutter", "test_laminate", "test_materials", "test_modal", "test_plate",
    "test_rainflow", "test_repository", "test_schema", "test_verification",
    "test_allowable_stats",
})
#: Fixtures that build the FMUs; a test using one (even indirectly) is marked ``fmu``.
FMU_FIXTURES = frozenset({"fmu_dir", "plate_fmu", "gust_fmu", "plate_fmu3"})


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Apply the ``kernel``, ``fmu`` and ``conformance`` markers (module docstring)."""
    from test_fmu_conformance import replaying_tests

    conformance = replaying_tests()
    for item in items:
        if (f"{item.path.name}::{item.originalname}" in conformance
                or item.path.stem == "test_fmu_conformance"):
            item.add_marker(pytest.mark.conformance)
        module = item.path.stem
        uses = set(getattr(item, "fixturenames", ()))
        if module.startswith(("test_fmu_", "test_fmu3")) or uses & FMU_FIXTURES:
            item.add_marker(pytest.mark.fmu)
        elif module in KERNEL_MODULES and item.get_closest_marker("slow") is None:
            item.add_marker(pytest.mark.kernel)

# ================================================================================ shared cases
@pytest.fixture(scope="session")
def coarse_case_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The ``paper-cantilever`` preset on a coarse 6 x 7 mesh (12 flutter / 8 dynamics
    modes), named ``coarse-cantilever``: the cheap case of the sweep and allowable tests."""
    import re

    from aerodamage.case.loader import preset_path

    text = preset_path("paper-cantilever").read_text(encoding="utf-8")
    text = re.sub(r"\[mesh\][\s\S]*", "[mesh]\nnx = 6\nny = 7\nn_modes = 12\n"
                  "n_modes_dynamics = 8\n", text)
    text = text.replace('name = "paper-cantilever"', 'name = "coarse-cantilever"')
    path = tmp_path_factory.mktemp("coarse") / "coarse.toml"
    path.write_text(text, encoding="utf-8")
    return path


# ================================================================================ FMU build
# FMU-building session fixtures (owned by the FMI work: build_fmu.py, tests/test_fmu_*.py).
# Keep this section self-contained; nothing outside it depends on it.
import ctypes
import resource
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

FMU_ROOT = Path(__file__).resolve().parent.parent
FMU_NAMES = ("DamagedCompositePlate", "AerodamageGustGenerator")
#: the FMI 3.0 FMUs, built into <fmu_dir>/fmi3/
FMU3_NAMES = ("DamagedCompositePlate",)
#: address-space cap of build_fmu.py and the validators it runs [bytes]
FMU_BUILD_MEMORY = 3 * 1024**3


def _cap_build_memory() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (FMU_BUILD_MEMORY, FMU_BUILD_MEMORY))


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A folder with both FMUs, built once per session by ``build_fmu.py``.

    Set ``AERODAMAGE_TEST_FMU_DIR`` to a folder holding already-built FMUs to test those
    instead (e.g. ``models/``).
    """
    pytest.importorskip("pythonfmu")
    pytest.importorskip("pythonfmu3")
    pytest.importorskip("fmpy")
    prebuilt = os.environ.get("AERODAMAGE_TEST_FMU_DIR")
    if prebuilt:
        out = Path(prebuilt)
    else:
        out = tmp_path_factory.mktemp("fmus")
        res = subprocess.run(
            [sys.executable, str(FMU_ROOT / "build_fmu.py"), "--out", str(out)],
            capture_output=True, text=True, timeout=600, preexec_fn=_cap_build_memory,
            check=False)
        if res.returncode != 0:
            pytest.fail(f"build_fmu.py failed ({res.returncode}):\n{res.stdout}\n{res.stderr}")
    for name in FMU_NAMES:
        assert (out / f"{name}.fmu").is_file(), f"{name}.fmu was not built"
    for name in FMU3_NAMES:
        assert (out / "fmi3" / f"{name}.fmu").is_file(), f"fmi3/{name}.fmu was not built"
    return out


def import_slave_script(name: str) -> Any:
    """fmu_src/<name>.py imported under a private name (``_<name>_under_test``): a slave's
    class and math in process, without building an FMU."""
    import importlib.util

    pytest.importorskip("pythonfmu")
    src = FMU_ROOT / "fmu_src"
    if str(src) not in sys.path:
        sys.path.append(str(src))
    spec = importlib.util.spec_from_file_location(f"_{name}_under_test", src / f"{name}.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="session")
def plate_slave_module() -> Any:
    """fmu_src/DamagedCompositePlate.py imported in process (:func:`import_slave_script`)."""
    return import_slave_script("DamagedCompositePlate")


@pytest.fixture(scope="session")
def gust_slave_module() -> Any:
    """fmu_src/AerodamageGustGenerator.py imported in process (:func:`import_slave_script`)."""
    return import_slave_script("AerodamageGustGenerator")


@pytest.fixture(scope="session")
def plate_fmu(fmu_dir: Path) -> Path:
    """Path of DamagedCompositePlate.fmu."""
    return fmu_dir / "DamagedCompositePlate.fmu"


@pytest.fixture(scope="session")
def gust_fmu(fmu_dir: Path) -> Path:
    """Path of AerodamageGustGenerator.fmu."""
    return fmu_dir / "AerodamageGustGenerator.fmu"


@pytest.fixture(scope="session")
def plate_fmu3(fmu_dir: Path) -> Path:
    """Path of the FMI 3.0 plate, fmi3/DamagedCompositePlate.fmu."""
    return fmu_dir / "fmi3" / "DamagedCompositePlate.fmu"


class FmuInstance:
    """A step-by-step FMPy master for one co-simulation instance.

    Calls the raw FMI functions so that a status is returned, not raised; log messages are
    collected in ``self.messages`` as (status, text).
    """

    def __init__(self, path: Path, unzip_dir: str, instance_name: str = "instance") -> None:
        from fmpy import read_model_description
        from fmpy.fmi2 import FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE

        self.md = read_model_description(str(path))
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.messages: list[tuple[int, str]] = []

        def logger(env: Any, name: Any, status: int, category: Any, message: bytes) -> None:
            self.messages.append((status, message.decode("utf-8", "replace")))

        from fmpy import calloc, free
        from fmpy.fmi2 import fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE

        self._callbacks = fmi2CallbackFunctions()
        self._callbacks.logger = fmi2CallbackLoggerTYPE(logger)
        self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        try:
            from fmpy.logging import addLoggerProxy

            addLoggerProxy(ctypes.byref(self._callbacks))
        except Exception:  # the proxy only formats printf-style arguments
            pass
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=unzip_dir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier,
                             instanceName=instance_name)
        self.fmu.instantiate(callbacks=self._callbacks, loggingOn=True)
        self.time = 0.0

    # ---------------------------------------------------------------- values
    def set(self, **values: Any) -> None:
        """Set variables by name (the type is taken from the model description)."""
        for name, value in values.items():
            self.set_value(name, value)

    def set_value(self, name: str, value: Any) -> None:
        """Set one variable by name."""
        v = self.vars[name]
        vr = [v.valueReference]
        if v.type == "Real":
            self.fmu.setReal(vr, [float(value)])
        elif v.type == "Integer":
            self.fmu.setInteger(vr, [int(value)])
        elif v.type == "Boolean":
            self.fmu.setBoolean(vr, [bool(value)])
        else:
            self.fmu.setString(vr, [str(value)])

    def get(self, name: str) -> Any:
        """Get one variable by name."""
        v = self.vars[name]
        vr = [v.valueReference]
        if v.type == "Real":
            return self.fmu.getReal(vr)[0]
        if v.type == "Integer":
            return self.fmu.getInteger(vr)[0]
        if v.type == "Boolean":
            return bool(self.fmu.getBoolean(vr)[0])
        return self.fmu.getString(vr)[0].decode("utf-8")

    def outputs(self) -> dict[str, Any]:
        """All outputs by name."""
        return {n: self.get(n) for n, v in self.vars.items() if v.causality == "output"}

    # ---------------------------------------------------------------- life cycle
    def initialize(self, start_time: float = 0.0, **parameters: Any) -> int:
        """setupExperiment, parameters, enter/exit initialisation; returns the exit status."""
        self.fmu.setupExperiment(startTime=start_time)
        self.fmu.enterInitializationMode()
        self.set(**parameters)
        self.time = start_time
        return self._status(self.fmu.exitInitializationMode)

    def step(self, dt: float) -> int:
        """One fmi2DoStep from the current time; returns the status (0 ok, 2 discard...)."""
        status = self._status(self.fmu.doStep, self.time, dt)
        if status == 0:
            self.time += dt
        return status

    @staticmethod
    def _status(func: Any, *args: Any) -> int:
        from fmpy.fmi1 import FMICallException

        try:
            func(*args)
        except FMICallException as exc:
            return int(exc.status)
        return 0

    def errors(self) -> list[str]:
        """Messages logged with status error."""
        return [m for s, m in self.messages if s == 3]

    def free(self) -> None:
        """Terminate and free the instance."""
        self.fmu.terminate()
        self.fmu.freeInstance()


@pytest.fixture
def fmu_instance(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    """Factory: ``fmu_instance(path, name="instance")`` -> an initialised-able FmuInstance.

    Each FMU is unpacked once per test; instances are freed after the test, and then each
    binary's ``finalizePythonInterpreter`` is called through a second handle, the host-side
    workaround of pythonfmu's exit-time read of freed memory (README, "Known limitations").
    """
    from fmpy import extract

    from aerodamage.frontends.sweep.backends import finalize_pythonfmu, hold_pythonfmu_binary

    made: list[FmuInstance] = []
    unpacked: dict[Path, str] = {}
    binaries: list[Any] = []

    def make(path: Path, name: str = "instance") -> FmuInstance:
        if path not in unpacked:
            unpacked[path] = extract(str(path), str(tmp_path_factory.mktemp(path.stem)))
        inst = FmuInstance(path, unpacked[path], name)
        binaries.append(hold_pythonfmu_binary(unpacked[path],
                                              inst.md.coSimulation.modelIdentifier))
        made.append(inst)
        return inst

    yield make
    for inst in made:
        try:
            inst.free()
        except Exception:
            pass
    for binary in binaries:
        finalize_pythonfmu(binary)

class Fmu3Instance:
    """A step-by-step FMPy master for one FMI 3.0 co-simulation instance.

    Statuses are returned, not raised; log messages are collected in ``self.messages`` as
    (status, text); ``terminate_requested`` is the last fmi3DoStep's terminateSimulation.
    """

    def __init__(self, path: Path, unzip_dir: str, instance_name: str = "instance") -> None:
        from fmpy import read_model_description
        from fmpy.fmi3 import FMU3Slave

        self.md = read_model_description(str(path))
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.by_vr = {v.valueReference: v for v in self.md.modelVariables}
        self.messages: list[tuple[int, str]] = []
        self.terminate_requested = False

        def logger(env: Any, status: int, category: Any, message: bytes) -> None:
            self.messages.append((int(status), message.decode("utf-8", "replace")))

        self.fmu = FMU3Slave(guid=self.md.guid, unzipDirectory=unzip_dir,
                             modelIdentifier=self.md.coSimulation.modelIdentifier,
                             instanceName=instance_name)
        self.fmu.instantiate(loggingOn=False, logMessage=logger)
        self.time = 0.0

    # ---------------------------------------------------------------- values
    def size(self, name: str) -> int:
        """The number of values of variable ``name`` (its dimensions' current values)."""
        n = 1
        for dim in self.vars[name].dimensions:
            if dim.valueReference is not None:
                n *= int(self.get(self.by_vr[dim.valueReference].name))
            else:
                n *= int(dim.start)
        return n

    def set(self, **values: Any) -> int:
        """Set variables by name; the worst status."""
        return max([self.set_value(k, v) for k, v in values.items()] or [0])

    def set_value(self, name: str, value: Any) -> int:
        """Set one variable by name (the type from the model description); the status."""
        v = self.vars[name]
        setter = getattr(self.fmu, f"set{v.type}")
        if v.type == "String":
            value = str(value)
        return self._status(setter, [v.valueReference], [value])

    def get(self, name: str) -> Any:
        """Get one variable by name (an array: a list, row-major)."""
        v = self.vars[name]
        n = self.size(name) if v.dimensions else 1
        values = getattr(self.fmu, f"get{v.type}")([v.valueReference], nValues=n) \
            if v.type != "String" else self.fmu.getString([v.valueReference])
        if v.type == "String":
            values = [s.decode("utf-8") if isinstance(s, bytes) else s for s in values]
        return list(values) if v.dimensions else values[0]

    def outputs(self, arrays: bool = False) -> dict[str, Any]:
        """The scalar outputs (``arrays``: and the array ones) by name."""
        return {n: self.get(n) for n, v in self.vars.items()
                if v.causality == "output" and (arrays or not v.dimensions)}

    # ---------------------------------------------------------------- life cycle
    def initialize(self, start_time: float = 0.0, **parameters: Any) -> int:
        """Structural parameters (while instantiated), enter initialisation, the other
        parameters, exit; the worst status."""
        structural = {k: v for k, v in parameters.items()
                      if self.vars[k].causality == "structuralParameter"}
        rest = {k: v for k, v in parameters.items() if k not in structural}
        status = self.set(**structural)
        status = max(status, self._status(self.fmu.enterInitializationMode,
                                          None, start_time))
        status = max(status, self.set(**rest))
        self.time = start_time
        return max(status, self._status(self.fmu.exitInitializationMode))

    def step(self, dt: float) -> int:
        """One fmi3DoStep from the current time; the status (0 ok, 2 discard, 3 error)."""
        from fmpy.fmi3 import fmi3Boolean, fmi3Float64

        flags = [fmi3Boolean() for _ in range(3)]
        last = fmi3Float64()
        func = self.fmu.dll.fmi3DoStep  # the raw call: a status, terminateSimulation with it
        func.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_double, fmi3Boolean,
                         *[ctypes.POINTER(fmi3Boolean)] * 3, ctypes.POINTER(fmi3Float64)]
        func.restype = ctypes.c_int
        status = int(func(self.fmu.component, self.time, dt, fmi3Boolean(True),
                          *map(ctypes.byref, flags), ctypes.byref(last)))
        self.terminate_requested = bool(flags[1].value)
        if status == 0:
            self.time += dt
        return status

    @staticmethod
    def _status(func: Any, *args: Any) -> int:
        from fmpy.fmi1 import FMICallException

        try:
            func(*args)
        except FMICallException as exc:
            return int(exc.status)
        return 0

    def errors(self) -> list[str]:
        """Messages logged with status error."""
        return [m for s, m in self.messages if s == 3]

    def free(self) -> None:
        """Terminate and free the instance."""
        self._status(self.fmu.terminate)
        self.fmu.freeInstance()


@pytest.fixture
def fmu3_instance(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    """Factory: ``fmu3_instance(path, name="instance")`` -> an Fmu3Instance (FMI 3.0).

    As :func:`fmu_instance`: each FMU unpacked once per test, instances freed after the
    test, then each binary's ``finalizePythonInterpreter`` called through a second handle
    (pythonfmu3 0.3.4 has pythonfmu's exit-time read of freed memory too)."""
    import ctypes as _ctypes

    from fmpy import extract

    made: list[Fmu3Instance] = []
    unpacked: dict[Path, str] = {}
    binaries: list[Any] = []

    def make(path: Path, name: str = "instance") -> Fmu3Instance:
        if path not in unpacked:
            unpacked[path] = extract(str(path), str(tmp_path_factory.mktemp(path.stem)))
        inst = Fmu3Instance(path, unpacked[path], name)
        lib = (Path(unpacked[path]) / "binaries" / "x86_64-linux"
               / f"{inst.md.coSimulation.modelIdentifier}.so")
        if lib.is_file():
            binaries.append(_ctypes.CDLL(str(lib)))
        made.append(inst)
        return inst

    yield make
    for inst in made:
        try:
            inst.free()
        except Exception:
            pass
    for binary in binaries:
        func = binary.finalizePythonInterpreter
        func.restype = None
        func()
# ============================================================================ end FMU build
