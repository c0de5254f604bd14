"""A randomised FMI 2.0 co-simulation host for DamagedCompositePlate.fmu (issue 9).

    python tests/random_host.py FMU SEED N_SEQUENCES OUT.json

Each sequence instantiates the FMU through FMPy's raw FMI calls and drives it with random
legal and illegal calls: setupExperiment, enter/exitInitializationMode (also twice and in
the wrong state), doStep with random step sizes and with communication points that are not
the FMU's time, inputs inside and outside their declared ranges (NaN, inf, negative or huge
values), parameter changes after initialisation, get/set/serialise of the FMU state,
terminate, reset. Beside the FMU runs an *oracle*: the library's ``Simulator`` built from the
same parameter values through the schema, with the FMI 2.0 state machine as the FMU
documents it (an illegal call changes nothing and puts the FMU in the error state, where
every doStep is discarded until fmi2Reset or fmi2SetFMUstate; an invalid input discards only
that step; a failed plate discards every step).

For every call the host records a *finding* when the FMU

* returns OK where the oracle expects a refusal, or refuses a legal step (status mismatch);
* returns OK with an output that differs from the oracle's, bit for bit ("silent wrong
  result");
* refuses a call without logging a message at warning level or above (a silent refusal).

The findings are written to OUT.json; the process leaves with ``os._exit`` after flushing
(pythonfmu 0.7.0 can abort at interpreter exit, which is not what this host tests).
Crashes and hangs are caught by the caller (the exit status and a timeout).
"""

from __future__ import annotations

import json
import math
import os
import random
import sys
import tempfile
from dataclasses import dataclass, field
from typing import Any

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import ctypes  # noqa: E402

from fmpy import extract, read_model_description  # noqa: E402
from fmpy.fmi1 import FMICallException  # noqa: E402
from fmpy.fmi2 import (  # noqa: E402
    FMU2Slave,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)

#: parameters that keep one sequence quick (a coarse mesh, few modes) and move the damage
#: within a few steps (a large time scale)
QUICK = {"mesh.nx": 4, "mesh.ny": 4, "mesh.n_modes": 8, "mesh.n_modes_dynamics": 8,
         "flutter_update_interval": 0.02}
STEP_SIZES = (0.0005, 0.001, 0.002, 0.005, 0.02, 0.05, 0.13)
OUTPUTS = ("tip_displacement", "tip_twist", "midpoint_stress", "max_sigma2", "xi_max",
           "xi_mean", "lambda_bar", "lambda_fl", "q_flutter", "flutter_margin", "cycles",
           "failed")
INPUTS = ("q_inf", "gust_velocity", "gust_pressure")
OK, DISCARD = 0, 2
INSTANTIATED, INIT, STEP, TERMINATED, ERROR = ("instantiated", "initializationMode",
                                               "stepComplete", "terminated", "error")


# ------------------------------------------------------------------------------ the oracle
@dataclass
class Oracle:
    """What the FMU must do, from the library and the FMI 2.0 state machine."""

    values: dict[str, Any]
    inputs_range: dict[str, tuple[float, float]]
    state: str = INSTANTIATED
    time: float = 0.0
    sim: Any = None
    failed: bool = False
    outputs: dict[str, Any] = field(default_factory=dict)

    def build(self) -> bool:
        """exitInitializationMode: build the Simulator, or fail as the FMU must."""
        from aerodamage.analysis.simulator import Simulator, SimulatorSettings
        from aerodamage.case import schema
        from aerodamage.case.loader import case_from_dict
        from aerodamage.checks import InvalidValueError

        try:
            case = case_from_dict(schema.fmu_case_dict(self.values))
            self.sim = Simulator(case, SimulatorSettings(**schema.fmu_settings(self.values)))
        except (InvalidValueError, ValueError):
            self.sim = None
            self.state = ERROR
            return False
        self.failed = False
        self.state = STEP
        if self.inputs_ok():
            self.sim.set_inputs(q_pa=self.values["q_inf"],
                                gust_velocity=self.values["gust_velocity"],
                                gust_pressure=self.values["gust_pressure"])
        self.outputs = self._sim_outputs()
        return True

    def inputs_ok(self) -> bool:
        for name in INPUTS:
            v = self.values[name]
            lo, hi = self.inputs_range[name]
            if not (math.isfinite(v) and lo <= v <= hi):
                return False
        return True

    def _sim_outputs(self) -> dict[str, Any]:
        out = self.sim.outputs
        return {k: (bool(out[k]) if k == "failed" else float(out[k])) for k in OUTPUTS}

    def step(self, t: float, dt: float) -> int:
        """The status the FMU must return for doStep(t, dt), advancing the oracle."""
        if self.state != STEP:
            if self.state != TERMINATED:
                self.state = ERROR
            return DISCARD
        if not (math.isfinite(dt) and dt > 0) or abs(t - self.time) > 1e-9 * max(1, self.time):
            self.state = ERROR
            return DISCARD
        if self.failed or not self.inputs_ok():
            return DISCARD
        self.sim.set_inputs(q_pa=self.values["q_inf"], gust_velocity=self.values["gust_velocity"],
                            gust_pressure=self.values["gust_pressure"])
        ok = self.sim.advance(dt)
        self.outputs = self._sim_outputs()
        if not ok:
            self.failed = True
            return DISCARD
        self.time = t + dt
        return OK

    def illegal(self) -> None:
        if self.state != TERMINATED:
            self.state = ERROR

    def snapshot(self) -> dict[str, Any]:
        sim_state = None if self.sim is None else self.sim.get_state()
        return {"values": dict(self.values), "state": self.state, "time": self.time,
                "sim": self.sim, "sim_state": sim_state, "failed": self.failed,
                "outputs": dict(self.outputs)}

    def restore(self, snap: dict[str, Any]) -> None:
        self.values = dict(snap["values"])
        self.state, self.time, self.failed = snap["state"], snap["time"], snap["failed"]
        self.sim = snap["sim"]
        if self.sim is not None:
            self.sim.set_state(snap["sim_state"])
        self.outputs = dict(snap["outputs"])


# ------------------------------------------------------------------------------ the host
class Host:
    """One FMU instance under raw FMI calls, and its oracle."""

    def __init__(self, fmu: str, unzip: str, rng: random.Random) -> None:
        self.md = read_model_description(fmu)
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.rng = rng
        self.messages: list[tuple[int, str]] = []

        def logger(env: Any, name: Any, status: int, category: Any, message: bytes) -> None:
            self.messages.append((status, message.decode("utf-8", "replace")))

        self._callbacks = fmi2CallbackFunctions()
        self._callbacks.logger = fmi2CallbackLoggerTYPE(logger)
        from fmpy import calloc, free
        from fmpy.fmi2 import fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE

        self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self.fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=unzip,
                             modelIdentifier=self.md.coSimulation.modelIdentifier,
                             instanceName="random")
        self.fmu.instantiate(callbacks=self._callbacks, loggingOn=False)
        self.start = {n: self._typed(v, v.start) for n, v in self.vars.items()
                      if v.causality in ("parameter", "input")}
        ranges = {n: (float(self.vars[n].min), float(self.vars[n].max)) for n in INPUTS}
        self.oracle = Oracle(values=dict(self.start), inputs_range=ranges)
        self.t = 0.0
        self.saved: list[tuple[Any, dict[str, Any]]] = []
        self.findings: list[str] = []
        self.calls: list[str] = []
        #: counts of what was exercised: OK steps, refused steps, output comparisons
        self.counts = {"ok_steps": 0, "refused_steps": 0, "compared": 0, "illegal": 0,
                       "restored": 0, "failed_plates": 0}

    @staticmethod
    def _typed(v: Any, text: Any) -> Any:
        if v.type == "Real":
            return float(text)
        if v.type == "Integer":
            return int(text)
        if v.type == "Boolean":
            return text in (True, "true", "1", 1)
        return str(text)

    # ------------------------------------------------------------ raw calls
    def _call(self, name: str, func: Any, *args: Any) -> int:
        n_msg = len(self.messages)
        try:
            func(*args)
            status = OK
        except FMICallException as exc:
            status = int(exc.status)
        self.calls.append(f"{name}{args} -> {status}")
        self._last_msgs = self.messages[n_msg:]
        return status

    def _warned(self) -> bool:
        return any(s >= 1 for s, _ in self._last_msgs)

    def set(self, name: str, value: Any) -> None:
        v = self.vars[name]
        vr = [v.valueReference]
        setter = {"Real": self.fmu.setReal, "Integer": self.fmu.setInteger,
                  "Boolean": self.fmu.setBoolean}.get(v.type, self.fmu.setString)
        self._call(f"set {name}={value!r}", setter, vr, [value])
        o = self.oracle
        if v.causality == "input":
            if o.state != TERMINATED:
                o.values[name] = float(value)
            else:
                o.illegal()
            return
        fixed = v.variability == "fixed"
        if o.state in (INSTANTIATED, INIT):
            o.values[name] = value
        elif o.state == TERMINATED or o.state == ERROR:
            o.illegal()
        elif fixed and value != o.values[name]:
            o.illegal()

    def get_outputs(self) -> dict[str, Any]:
        out = {}
        for name in OUTPUTS:
            v = self.vars[name]
            if v.type == "Boolean":
                out[name] = bool(self.fmu.getBoolean([v.valueReference])[0])
            else:
                out[name] = self.fmu.getReal([v.valueReference])[0]
        return out

    # ------------------------------------------------------------ actions
    def act_init(self, legal_params: bool) -> None:
        o = self.oracle
        st = self._call("setupExperiment", self.fmu.setupExperiment, None, 0.0)
        if o.state != INSTANTIATED:
            o.illegal()
        st = self._call("enterInitializationMode", self.fmu.enterInitializationMode)
        if o.state == INSTANTIATED:
            o.state = INIT
        else:
            o.illegal()
        for k, v in QUICK.items():
            self.set(k, v)
        self.set("time_scale", self.rng.choice((1.0, 100.0, 1.0e4)))
        self.set("gust.amplitude", self.rng.choice((0.0, 0.004, 0.02)))
        if not legal_params:
            bad = self.rng.choice((("mesh.nx", 1), ("damage.xi_uniform", 0.9),
                                   ("aero.mach", 0.5), ("geometry.chord", -1.0)))
            self.set(*bad)
        was = o.state
        st = self._call("exitInitializationMode", self.fmu.exitInitializationMode)
        if was == INIT:
            built = o.build()
            if not built and not self._warned():
                self.findings.append(f"a bad parameter was refused silently: {self.calls[-1]}")
        else:
            o.illegal()
        self.t = o.time
        del st

    def act_inputs(self) -> None:
        q_fl = self.oracle.outputs.get("q_flutter", 1.0e4) or 1.0e4
        r = self.rng.random()
        if r < 0.85:
            q = self.rng.uniform(0.0, 1.05 * min(q_fl, 1e6)) if math.isfinite(q_fl) else 0.0
            wg = self.rng.uniform(-2.0, 2.0)
            pg = self.rng.uniform(-50.0, 50.0)
        else:
            q, wg, pg = (self.rng.choice((math.nan, math.inf, -1.0, 1e30, 1e8)),
                         self.rng.choice((0.0, 1e30, -math.inf)),
                         self.rng.choice((0.0, 1e30, math.nan)))
        for name, value in zip(INPUTS, (q, wg, pg), strict=True):
            self.set(name, value)

    def act_step(self, legal_time: bool) -> None:
        o = self.oracle
        dt = self.rng.choice(STEP_SIZES)
        t = self.t if legal_time else self.t + self.rng.choice((0.5, -0.01, -self.t - 1e-3))
        if not legal_time and abs(t - self.t) <= 1e-9 * max(1, self.t):
            t = self.t + 0.25
        want = o.step(t, dt)
        got = self._call(f"doStep(t={t!r}, dt={dt!r})", self.fmu.doStep, t, dt)
        if got != want:
            self.findings.append(f"status {got} where {want} was expected: "
                                 f"{self.calls[-6:]}, log {self._last_msgs}")
            raise _Desync
        if got != OK and not self._warned():
            self.findings.append(f"a step was refused silently: {self.calls[-1]}")
        if got == OK:
            self.t = t + dt
            self.counts["ok_steps"] += 1
        else:
            self.counts["refused_steps"] += 1
        if got == OK or (o.sim is not None and o.failed):
            self.counts["compared"] += 1
            self.counts["failed_plates"] += int(o.failed)
            out = self.get_outputs()
            for name, value in o.outputs.items():
                if out[name] != value and not (isinstance(value, float) and
                                               math.isnan(value) and math.isnan(out[name])):
                    self.findings.append(f"silent wrong result: {name} = {out[name]!r}, the "
                                         f"library gives {value!r} after {self.calls[-4:]}")
                    raise _Desync

    def act_bad_call(self) -> None:
        """Calls that are illegal in every state: a step size that is not > 0, setting an
        output, an unknown value reference."""
        o = self.oracle
        which = self.rng.choice(("dt", "output", "reference"))
        if which == "dt":
            dt = self.rng.choice((0.0, -0.002, math.nan))
            got = self._call(f"doStep(t={self.t!r}, dt={dt!r})", self.fmu.doStep, self.t, dt)
            if got == OK:
                self.findings.append(f"a step of size {dt!r} was accepted")
                raise _Desync
            self.counts["refused_steps"] += 1
        elif which == "output":
            self._call("setReal(tip_displacement)", self.fmu.setReal,
                       [self.vars["tip_displacement"].valueReference], [1.0])
        else:
            self._call("setReal(vr 10**6)", self.fmu.setReal, [10**6], [0.0])
        o.illegal()
        self.counts["illegal"] += 1
        if not self._warned():
            self.findings.append(f"an illegal call passed silently: {self.calls[-1]}")

    def act_illegal(self) -> None:
        o = self.oracle
        which = self.rng.choice(("exit", "enter", "setup"))
        func = {"exit": self.fmu.exitInitializationMode,
                "enter": self.fmu.enterInitializationMode}.get(which)
        legal_now = (which == "exit" and o.state == INIT) or (
            which in ("enter", "setup") and o.state == INSTANTIATED)
        if which == "setup":
            self._call("setupExperiment", self.fmu.setupExperiment, None, 0.0)
        else:
            self._call(which, func)
        if legal_now:  # only reached in unusual orders; keep the oracle in step
            if which == "exit":
                o.build()
            elif which == "enter":
                o.state = INIT
        else:
            o.illegal()
            self.counts["illegal"] += 1
            if not self._warned():
                self.findings.append(f"an illegal call passed silently: {self.calls[-1]}")

    def act_fixed_parameter(self) -> None:
        self.set("mesh.nx", self.rng.choice((4, 5)))

    def act_save(self) -> None:
        try:
            state = self.fmu.getFMUstate()
        except FMICallException as exc:
            self.findings.append(f"getFMUstate failed: {exc}")
            return
        if self.rng.random() < 0.5:
            blob = self.fmu.serializeFMUstate(state)
            self.fmu.freeFMUstate(state)
            state = ("bytes", blob)
        snap = self.oracle.snapshot()
        snap["t"] = self.t
        self.saved.append((state, snap))

    def act_restore(self) -> None:
        if not self.saved:
            return
        state, snap = self.rng.choice(self.saved)
        if isinstance(state, tuple):
            state = self.fmu.deSerializeFMUstate(state[1])
            self._call("setFMUstate", self.fmu.setFMUstate, state)
            self.fmu.freeFMUstate(state)
        else:
            self._call("setFMUstate", self.fmu.setFMUstate, state)
        self.oracle.restore(snap)
        self.t = snap["t"]
        self.counts["restored"] += 1

    def act_terminate(self) -> None:
        o = self.oracle
        self._call("terminate", self.fmu.terminate)
        if o.state in (STEP, ERROR):
            o.state = TERMINATED
        else:
            o.illegal()

    def act_reset(self) -> None:
        self._call("reset", self.fmu.reset)
        self.oracle = Oracle(values=dict(self.start), inputs_range=self.oracle.inputs_range)
        self.t = 0.0

    def free(self) -> None:
        for state, _ in self.saved:
            if not isinstance(state, tuple):
                try:
                    self.fmu.freeFMUstate(state)
                except FMICallException:
                    pass
        try:
            self.fmu.terminate()
        except FMICallException:
            pass
        self.fmu.freeInstance()


class _Desync(Exception):
    """The FMU and the oracle disagree: stop this sequence (the finding is recorded)."""


def _recover(host: Host) -> None:
    """The ways out of the error and terminated states: restore a saved state, or reset."""
    if host.rng.random() < 0.5 and host.saved:
        host.act_restore()
    else:
        _restart(host)


def _restart(host: Host) -> None:
    host.act_reset()
    host.act_init(legal_params=host.rng.random() < 0.9)


def _input_and_step(host: Host) -> None:
    host.act_inputs()
    host.act_step(legal_time=True)


#: the random actions and their weights (per cent)
ACTIONS: tuple[tuple[int, Any], ...] = (
    (60, _input_and_step),
    (5, lambda h: h.act_step(legal_time=False)),
    (2, Host.act_illegal),
    (2, Host.act_bad_call),
    (3, Host.act_fixed_parameter),
    (10, Host.act_save),
    (10, Host.act_restore),
    (3, Host.act_terminate),
    (5, _restart),
)


def sequence(fmu: str, unzip: str, seed: int, n_actions: int = 60) -> dict[str, Any]:
    """One random sequence of ``n_actions`` actions on a fresh instance; its findings."""
    rng = random.Random(seed)
    host = Host(fmu, unzip, rng)
    weights = [w for w, _ in ACTIONS]
    try:
        host.act_init(legal_params=rng.random() < 0.9)
        for _ in range(n_actions):
            if host.oracle.state in (ERROR, TERMINATED) and rng.random() < 0.6:
                _recover(host)
            else:
                rng.choices(ACTIONS, weights)[0][1](host)
    except _Desync:
        pass
    finally:
        host.free()
    return {"seed": seed, "findings": host.findings, "n_calls": len(host.calls),
            **host.counts}


def main(argv: list[str]) -> None:
    fmu, seed0, n_seq, out = argv[0], int(argv[1]), int(argv[2]), argv[3]
    unzip = extract(fmu, tempfile.mkdtemp(prefix="random_host_"))
    results = [sequence(fmu, unzip, seed0 + k) for k in range(n_seq)]
    with open(out, "w", encoding="utf-8") as f:
        json.dump(results, f, indent=1)
        f.flush()
        os.fsync(f.fileno())
    sys.stdout.flush()
    os._exit(0)


if __name__ == "__main__":
    del ctypes
    main(sys.argv[1:])
