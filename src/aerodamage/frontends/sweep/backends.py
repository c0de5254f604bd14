"""The two ways of computing one sweep point, each a pure top-level function of a
:class:`~.points.SweepPoint` returning one row of :data:`~.points.COLUMNS`:

* :func:`run_point` -- the library: ``flutter_summary`` of the undamaged plate, then
  ``evolve`` with the cycle-jump method up to ``max_cycles``;
* :func:`run_point_fmu` -- the same point simulated by ``DamagedCompositePlate.fmu`` under
  FMPy (this module is its co-simulation master: one FMU instance, a constant q∞ and a
  ``time_scale`` so that a short run stands for a long life).

A point whose case is invalid (e.g. a sample with ν12 >= sqrt(E1/E2)) gives a row with
``error`` set instead of raising: the sweep goes on and the row counts as done.
fmpy is imported only when an FMU point runs.
"""

from __future__ import annotations

import atexit
import math
import os
import shutil
import socket
import tempfile
import time
from pathlib import Path
from typing import Any

from ...analysis.evolution import evolve
from ...analysis.stability import flutter_summary
from ...case import schema
from ...case.loader import Case
from ...kernels.failure import FAILURE_MODES
from ...model.assembly import build_model
from ...model.plant import build_plant
from .points import FmuOptions, SweepPoint, base_row, file_sha256


def error_text(exc: BaseException) -> str:
    """The first line of an exception's message (its type name when it has none)."""
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


def _finish_row(row: dict[str, Any], t0: float) -> dict[str, Any]:
    row["wall_time_s"] = time.perf_counter() - t0
    row["host"] = socket.gethostname()
    row["pid"] = os.getpid()
    return row


# ------------------------------------------------------------------------ the library
def run_point(point: SweepPoint) -> dict[str, Any]:
    """One point computed by its backend (a row of :data:`~.points.COLUMNS`); for the
    ``python`` backend, flutter analysis and damage evolution with the library.

    ``flutter_summary`` of the undamaged plate of the point's case (λ̄_CR, λ̄_FL), then
    ``evolve`` (cycle-jump) at the operating λ̄ of the point's dynamic pressure up to
    ``max_cycles``. λ̄ values are referred to the nominal case's D_R. A point whose case is
    invalid gives a row with ``error`` set. Points of the ``fmu`` backend go to
    :func:`run_point_fmu`.
    """
    if point.backend == "fmu":
        return run_point_fmu(point)
    t0 = time.perf_counter()
    row = base_row(point)
    try:
        row.update(_python_results(point))
    except ValueError as exc:  # includes CaseError: an invalid sample or layup
        row["error"] = error_text(exc)
    return _finish_row(row, t0)


def _python_results(point: SweepPoint) -> dict[str, Any]:
    case = point.point_case()
    ratio = point.d_r_ratio()
    fs = flutter_summary(build_model(case))
    out: dict[str, Any] = {"lambda_cr": fs.lambda_cr * ratio, "kind_cr": fs.kind_cr,
                           "lambda_fl": fs.lambda_fl * ratio}
    if not point.evolve:  # a flutter map: no failure question asked
        return out
    plant = build_plant(case, case.mesh.n_modes_dynamics)
    res = evolve(plant, point.lam / ratio, law=case.damage_law, max_cycles=point.max_cycles)
    out.update(mode_columns(res.failure_mode, res.cycles_to_mode))
    out.update(failed=bool(res.failed), saturated=bool(res.saturated),
               cycles_to_failure=(None if res.cycles_to_failure is None
                                  else float(res.cycles_to_failure)),
               cycles=float(res.cycles), xi_max=float(res.xi.max()),
               xi_mean=float(res.xi.mean()),
               lambda_fl_end=float(res.lambda_fl_history[-1][1]) * ratio,
               n_evaluations=int(res.n_evaluations))
    return out


def mode_columns(failure_mode: str | None, cycles_to_mode: dict[str, float]
                 ) -> dict[str, Any]:
    """The failure-mode columns of a row: ``failure_mode`` ("" when nothing failed) and
    ``cycles_<mode>`` for every mode of ``FAILURE_MODES`` (NaN when not reached)."""
    out: dict[str, Any] = {"failure_mode": failure_mode or ""}
    for mode in FAILURE_MODES:
        out[f"cycles_{mode}"] = float(cycles_to_mode.get(mode, math.nan))
    return out


# ------------------------------------------------------------------------ the FMU file
_UNPACKED: dict[str, tuple[str, Any]] = {}


def shipped_fmu_name(sha256: str) -> str:
    """File name of the FMU with content hash ``sha256`` in a Dask worker's local
    directory (where the sweep's worker plugin writes it)."""
    return f"aerodamage-{sha256[:32]}.fmu"


def _local_fmu(opts: FmuOptions) -> Path:
    """The FMU on this machine: the copy shipped to this Dask worker, else ``opts.path``
    (checked against ``opts.sha256``)."""
    try:
        from distributed import get_worker

        cand = Path(get_worker().local_directory) / shipped_fmu_name(opts.sha256)
        if cand.is_file():
            return cand
    except (ImportError, ValueError):  # no dask, or not inside a worker
        pass
    p = Path(opts.path)
    if not p.is_file():
        raise ValueError(f"fmu: {opts.path!r} is not readable here and no copy was shipped")
    if file_sha256(p) != opts.sha256:
        raise ValueError(f"fmu: {opts.path!r} changed since the sweep was set up")
    return p


def _unpacked(opts: FmuOptions) -> tuple[str, Any]:
    """(unzip directory, model description) of the FMU, unpacked once per process.

    The FMU's binary is also held open here (:func:`hold_pythonfmu_binary`) and its
    ``finalizePythonInterpreter`` is called when the process exits, after the last instance
    was freed (every point frees its instance), so that a Dask worker leaves cleanly (README,
    "Known limitations")."""
    hit = _UNPACKED.get(opts.sha256)
    if hit is not None and Path(hit[0]).is_dir():
        return hit
    from fmpy import extract, read_model_description

    path = _local_fmu(opts)
    target = tempfile.mkdtemp(prefix="aerodamage-fmu-")
    atexit.register(shutil.rmtree, target, True)
    unzip = extract(str(path), target)
    md = read_model_description(str(path))
    binary = hold_pythonfmu_binary(unzip, md.coSimulation.modelIdentifier)
    if binary is not None:  # atexit is last-in first-out: before the folder is removed
        atexit.register(finalize_pythonfmu, binary)
    hit = (unzip, md)
    _UNPACKED[opts.sha256] = hit
    return hit


def hold_pythonfmu_binary(unzip: str, model_identifier: str) -> Any:
    """A second handle (``ctypes.CDLL``) on the FMU binary in ``unzip``, or None if it has
    no ``finalizePythonInterpreter`` (not a pythonfmu FMU) or is not there.

    pythonfmu 0.7.0's binary sets a static ``shared_ptr`` to null in a library destructor
    (``finalizePythonInterpreter``) that runs at process exit *after* the C++ exit handlers
    have destroyed that ``shared_ptr``: a read of freed memory, which with some heap layouts
    (scipy's libgfortran, OpenBLAS threads) aborts the process after all results are written
    ("corrupted double-linked list"). A master holds this handle while it runs the FMU (so
    the library stays loaded after the host frees its own handle) and calls
    :func:`finalize_pythonfmu` after the last fmi2FreeInstance: the destructor then finds
    nothing to release."""
    import ctypes

    lib = Path(unzip) / "binaries" / "linux64" / f"{model_identifier}.so"
    if os.name != "posix" or not lib.is_file():
        return None
    handle = ctypes.CDLL(str(lib))
    if not hasattr(handle, "finalizePythonInterpreter"):
        return None
    return handle


def finalize_pythonfmu(handle: Any) -> None:
    """Call ``finalizePythonInterpreter`` of a binary held by :func:`hold_pythonfmu_binary`
    (after the last instance of that FMU was freed; harmless when called twice)."""
    if handle is not None:
        func = handle.finalizePythonInterpreter
        func.restype = None
        func()


def fmu_start_values(case: Case, opts: FmuOptions) -> dict[str, Any]:
    """Start values of DamagedCompositePlate.fmu that describe ``case``
    (:func:`aerodamage.case.schema.fmu_start_values`) and the simulator settings of ``opts``.

    InvalidValueError for what the FMU cannot take (per-ply thicknesses, a gust history).
    """
    return {**schema.fmu_start_values(case), "time_scale": opts.time_scale,
            "flutter_update_interval": opts.flutter_update_interval, "max_substep": 0.0}


# --------------------------------------------------------------- the co-simulation master
class _FmuInstance:
    """One instance of the FMU under FMPy's FMI 2.0 co-simulation API: variables set and
    read by name, the FMU's log messages kept (``first_error``)."""

    def __init__(self, opts: FmuOptions, instance_name: str) -> None:
        from fmpy import calloc, free
        from fmpy.fmi2 import (
            FMU2Slave,
            fmi2CallbackAllocateMemoryTYPE,
            fmi2CallbackFreeMemoryTYPE,
            fmi2CallbackFunctions,
            fmi2CallbackLoggerTYPE,
        )

        unzip, md = _unpacked(opts)
        self.variables = {v.name: v for v in md.modelVariables}
        self.messages: list[tuple[int, str]] = []

        def logger(env: Any, name: Any, status: int, category: Any, message: bytes) -> None:
            self.messages.append((int(status), message.decode("utf-8", "replace")))

        # the callbacks must outlive the instance: kept here
        self._callbacks = fmi2CallbackFunctions()
        self._callbacks.logger = fmi2CallbackLoggerTYPE(logger)
        self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self.fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip,
                             modelIdentifier=md.coSimulation.modelIdentifier,
                             instanceName=instance_name)
        self.fmu.instantiate(callbacks=self._callbacks, loggingOn=True)

    def set(self, name: str, value: Any) -> None:
        """Set the variable ``name`` (Real, Integer, Boolean or String)."""
        v = self.variables.get(name)
        if v is None:
            raise ValueError(f"fmu: the FMU has no variable {name!r}")
        vr = [v.valueReference]
        if v.type == "Real":
            self.fmu.setReal(vr, [float(value)])
        elif v.type == "Integer":
            self.fmu.setInteger(vr, [int(value)])
        elif v.type == "Boolean":
            self.fmu.setBoolean(vr, [bool(value)])
        else:
            self.fmu.setString(vr, [str(value)])

    def get(self, name: str) -> float:
        """The Real (or Boolean, as 0.0 / 1.0, or Integer) variable ``name``."""
        v = self.variables[name]
        if v.type == "Boolean":
            return float(bool(self.fmu.getBoolean([v.valueReference])[0]))
        if v.type == "Integer":
            return float(self.fmu.getInteger([v.valueReference])[0])
        return float(self.fmu.getReal([v.valueReference])[0])

    def failure_mode(self, failed: bool) -> str | None:
        """The FMU's ``failure_mode`` output as a mode name (None: no failure); an FMU built
        before it had the output fails only by flutter."""
        if "failure_mode" not in self.variables:
            return "flutter" if failed else None
        code = int(self.get("failure_mode"))
        return FAILURE_MODES[code - 1] if 1 <= code <= len(FAILURE_MODES) else None

    def first_error(self) -> str:
        """The FMU's first message with status error or worse, else its first discard
        message ("" if none): what the FMU said went wrong."""
        for worst in (3, 2):
            errs = [m for s, m in self.messages if s >= worst]
            if errs:
                return " ".join(errs[0].split())
        return ""

    def fail(self, what: str) -> ValueError:
        """A ValueError ``fmu: <what>: <the FMU's first error>`` (one line)."""
        return ValueError(f"fmu: {what}: {self.first_error() or 'no message from the FMU'}")

    def initialise(self, values: dict[str, Any]) -> None:
        """Set up the experiment at t = 0 with the start values ``values``; ValueError with
        the FMU's message if it refuses them (also when it only logs an error: pythonfmu
        0.7.0 returns fmi2OK from fmi2ExitInitializationMode)."""
        from fmpy.fmi1 import FMICallException

        try:
            self.fmu.setupExperiment(startTime=0.0)
            self.fmu.enterInitializationMode()
            for name, value in values.items():
                self.set(name, value)
            self.fmu.exitInitializationMode()
        except FMICallException as exc:
            raise self.fail(f"initialisation failed ({exc})") from None
        if any(s >= 3 for s, _ in self.messages):
            raise self.fail("initialisation failed")

    def step_to_failure(self, opts: FmuOptions, max_cycles: float) -> tuple[int, bool]:
        """Step by ``opts.step_size`` until the FMU fails (the step returns fmi2Discard with
        ``failed`` set), its cycle count reaches ``max_cycles`` or ``opts.stop_time``;
        returns (steps taken, failed). A step the FMU does not complete for another reason
        (a discard without ``failed``, an error) raises ValueError with the FMU's message:
        the row reports it instead of a result cut short."""
        from fmpy.fmi1 import FMICallException

        t, n_steps = 0.0, 0
        n_total = max(1, round(opts.stop_time / opts.step_size))
        while n_steps < n_total:
            try:
                self.fmu.doStep(t, opts.step_size)
            except FMICallException as exc:
                if exc.status == 2 and self.get("failed"):
                    return n_steps + 1, True
                raise self.fail(f"step at t = {t:g} s not completed ({exc})") from None
            n_steps += 1
            t = n_steps * opts.step_size
            if self.get("cycles") >= max_cycles:
                break
        return n_steps, False

    def close(self) -> None:
        """Terminate and free the instance."""
        try:
            self.fmu.terminate()
        except Exception:  # a failed instance may refuse: free it anyway
            pass
        self.fmu.freeInstance()


def run_point_fmu(point: SweepPoint) -> dict[str, Any]:
    """One point simulated by DamagedCompositePlate.fmu under FMPy (a row of
    :data:`~.points.COLUMNS`).

    The FMU gets the point's case as start values, a constant q∞ for the point's λ̄ (nominal
    D_R) and its built-in gust, and is stepped until it fails (the step returns fmi2Discard
    with ``failed`` set), the cycle count reaches ``max_cycles`` or ``stop_time``. Reported:
    ``lambda_fl`` at the start (undamaged) and ``lambda_fl_end``, ``cycles`` and
    ``cycles_to_failure`` (the FMU's cycle count at failure, resolved to ``time_scale``
    cycles), ``xi_max``/``xi_mean`` at the end, ``n_evaluations`` = steps taken.
    """
    t0 = time.perf_counter()
    row = base_row(point)
    try:
        row.update(_fmu_results(point))
    except ValueError as exc:
        row["error"] = error_text(exc)
    return _finish_row(row, t0)


def _fmu_results(point: SweepPoint) -> dict[str, Any]:
    opts = point.fmu
    if opts is None:
        raise ValueError("fmu: the point has no FMU settings")
    ratio = point.d_r_ratio()
    values = fmu_start_values(point.point_case(), opts)
    values["q_inf"] = point.case.q_of_lambda(point.lam)  # the nominal D_R
    values["gust_velocity"] = values["gust_pressure"] = 0.0
    inst = _FmuInstance(opts, f"sweep-{point.key}")
    try:
        inst.initialise(values)
        lam_fl0 = inst.get("lambda_fl") * ratio
        n_steps, failed = inst.step_to_failure(opts, point.max_cycles)
        cycles = inst.get("cycles")
        mode = inst.failure_mode(failed) if failed else None
        modes = mode_columns(mode, {} if mode is None else {mode: cycles})
        return {**modes, "lambda_fl": lam_fl0, "failed": failed, "saturated": False,
                "cycles_to_failure": cycles if failed else None, "cycles": cycles,
                "xi_max": inst.get("xi_max"), "xi_mean": inst.get("xi_mean"),
                "lambda_fl_end": inst.get("lambda_fl") * ratio, "n_evaluations": n_steps}
    finally:
        inst.close()
