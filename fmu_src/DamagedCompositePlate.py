"""FMI 2.0 co-simulation slave: a composite plate in supersonic flow with damage growth.

A thin adapter over :class:`aerodamage.analysis.simulator.Simulator` (Strganac & Kim: Kirchhoff
laminated plate, piston-theory aerodynamics, ply-level matrix-cracking damage, flutter
boundary re-evaluated as the damage grows). The adapter logic -- the tables of inputs and
outputs, parameters -> case, the checks, the transactional step, the outputs, the model
state -- is :class:`plate_core.PlateCore`, shared with the FMI 3.0 twin
(``DamagedCompositePlate_fmi3.py``); this module only maps it onto pythonfmu 0.7.0.

Inputs: ``q_inf`` [Pa] free-stream dynamic pressure, ``gust_velocity`` [m/s] vertical gust
velocity entering piston theory's downwash, ``gust_pressure`` [Pa] direct gust pressure. Each
is held constant over a communication step (zero-order hold, the FMI convention for
co-simulation inputs) and must lie in its declared range (:data:`plate_core.INPUTS`).

Outputs: tip_displacement, tip_twist, midpoint_stress, max_sigma2, xi_max, xi_mean,
lambda_bar, lambda_fl, q_flutter, flutter_margin, cycles, failed, failure_mode
(:data:`plate_core.OUTPUTS`).

Parameters: every setting of the analysis case, named as in the TOML case file
(``geometry.chord``, ``layup.angles_deg`` = "0/90/90/0", ``material.E2``, ``edges.y0``,
``aero.mach``, ``mesh.nx``, ``damage.rate``, ``gust.amplitude``, ...) and the simulator
settings (``time_scale``, ``flutter_update_interval``, ``max_substep``, ...), declared from
the table of :mod:`aerodamage.case.schema` (names, units, min/max, descriptions) and checked
with it: every parameter, used or not, then the rules that relate them, as for a case
file, with the same messages (``damage.xi_uniform: a number in [0, 0.783187) (below the xi
limit of AS4/3502), got 0.9``). The case's ``[gust]`` (the paper's G_A = 0.004 sin(120 t) as
a downwash angle by default) is a built-in harmonic forcing that the Simulator integrates
inside every step, on top of the gust inputs, so the results do not depend on the
communication step; set ``gust.amplitude = 0`` when a gust generator drives the inputs.
Start values are those of the bundled preset ``paper-cantilever`` (read from
``resources/presets`` through ``self.resources``).

Errors (see ``fmi_support``): an invalid parameter is logged at error level when
initialisation ends, in that message style, and the FMU then discards every step (pythonfmu
0.7.0 cannot return fmi2Error); an input that is NaN, infinite or outside its range makes that
step return fmi2Discard with an error message naming the input, its value and the range, and
leaves the state unchanged, so the step can be retried; so does a step that fails inside the
Simulator (the Simulator's step is transactional, the outputs are committed only after it
succeeded). A q_inf at or beyond flutter makes the step return fmi2Discard with
``failed = true``, finite outputs and a message naming q_inf and q_flutter; so does a material
failure of the case's ``[failure]`` (the characteristic damage state, ply strength), with a
message naming the mode and the quantity that reached its limit; ``failure_mode`` says which.
Error messages reach the host with logging off too.
"""

from __future__ import annotations

from typing import Any

from pythonfmu import DefaultExperiment

from aerodamage.analysis.simulator import Simulator
from aerodamage.case import schema
from fmi_support import GuardedSlave as Fmi2Slave
from fmu_common import ParameterError
from plate_core import INPUTS, OUTPUTS, OutputsLost, PlateCore, init_dependencies

#: FMI 2.0 type of each OUTPUTS type
_FMI2_TYPES = {"Real": "Real", "Integer": "Integer", "Boolean": "Boolean"}


class DamagedCompositePlate(Fmi2Slave):
    """Composite plate flutter with damage growth (Strganac & Kim) as an FMI 2.0 slave."""

    description = ("Cantilevered or panel composite laminate in supersonic flow (piston "
                   "theory) with matrix-cracking damage growth and an evolving flutter "
                   "boundary (Strganac & Kim)")
    version = "0.1.0"
    #: the paper's cantilever at lambda_bar = 18 under its gust G_A (the start values); 26
    #: communication steps per period of the 120 rad/s gust
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=1.0, step_size=0.002)
    #: the modules this FMU bundles in resources/ (checked against modelDescription.xml)
    bundled_modules = (Fmi2Slave.__module__, PlateCore.__module__, ParameterError.__module__,
                       Simulator.__module__.partition(".")[0])
    #: :meth:`step` commits the new outputs last (fmi2DoStep keeps no copy of the values)
    step_commits_last = True

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.core = PlateCore(self.resources, self.log_error)

        # ------------------------------------------- the case and the simulator settings
        starts = self.core.parameter_starts()
        for row in schema.FMU_PARAMETERS:
            self.parameter(row.path, starts[row.path], type=row.fmi_type, unit=row.fmi_unit,
                           min=row.fmi_min, max=row.fmi_max, description=row.fmu_description,
                           choices=row.choices or None)

        # ---------------------------------------------------------------- inputs
        for name, (unit, lo, hi, text) in INPUTS.items():
            self.input(name, self.core.input_start(name), unit=unit, min=lo, max=hi,
                       description=text)

        # ---------------------------------------------------------------- outputs
        params = [row.path for row in schema.FMU_PARAMETERS]
        for name, (kind, unit, text) in OUTPUTS.items():
            start = {"Real": 0.0, "Integer": 0, "Boolean": False}[kind]
            self.output(name, start, type=_FMI2_TYPES[kind], unit=unit or None,
                        description=text, init_deps=init_dependencies(name, params))

    # ------------------------------------------------------------------ the core
    def case_dict(self) -> dict[str, Any]:
        """The case described by the parameters (:meth:`PlateCore.case_dict`)."""
        return self.core.case_dict(self.values)

    def settings(self) -> Any:
        """SimulatorSettings from the parameters (:meth:`PlateCore.settings`)."""
        return self.core.settings(self.values)

    def build_simulator(self) -> Any:
        """A new Simulator for the current parameters (:meth:`PlateCore.build_simulator`)."""
        return self.core.build_simulator(self.values)

    def check_inputs(self) -> tuple[float, float, float]:
        """The inputs, checked (:meth:`PlateCore.check_inputs`)."""
        return self.core.check_inputs(self.values)

    # ------------------------------------------------------------------ FMI hooks
    def initialize(self) -> None:
        """Build the simulator (validates every parameter) and set the initial outputs."""
        outputs, unused = self.core.initialize(self.values)
        if unused:
            self.log_warning(f"fmi2ExitInitializationMode: {unused}")
        self.values.update(outputs)

    def blas_free_step(self, step_size: float) -> bool:
        """A step with the held inputs that the compiled kernels take whole calls no
        threadable BLAS routine (:meth:`PlateCore.blas_free_step`)."""
        return self.core.blas_free_step(self.values, step_size)

    def step(self, current_time: float, step_size: float) -> bool:
        """Advance the simulator by ``step_size`` with the inputs held over the step
        (:meth:`PlateCore.advance`, transactional); the outputs are committed only when the
        step succeeded. A failure beyond flutter commits the outputs with ``failed = true``
        and stops the FMU.

        ``self.values`` is written last, by ``dict.update`` (after it only the logging,
        which never raises): a step that raises has not changed it
        (:attr:`step_commits_last`)."""
        try:
            ok, new = self.core.advance(self.values, step_size)
        except OutputsLost as exc:
            self.enter_error(f"fmi2DoStep at t={current_time!r}: {exc}")
            return False
        if ok:
            self.values.update(new)
            return True
        stopped = self.core.failure_message({**self.values, **new}, current_time + step_size)
        self.values.update(new)
        self.stopped = stopped
        self.log_error(f"fmi2DoStep at t={current_time!r}: {stopped}")
        return False

    def get_model_state(self) -> Any:
        """The simulator's state (and the parameter set it belongs to)."""
        return self.core.get_state()

    def set_model_state(self, state: Any) -> None:
        """Restore the simulator's state, rebuilding it if the parameters differ (the
        current simulator is kept if that fails)."""
        self.core.set_state(state, self.values)
