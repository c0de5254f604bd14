"""FMI 3.0 co-simulation slave: the composite plate with damage growth, with its fields.

The FMI 3.0 twin of ``DamagedCompositePlate.py`` (FMI 2.0), built by ``build_fmu.py`` as
``models/fmi3/DamagedCompositePlate.fmu`` (pythonfmu3 0.3.4): the same model identifier,
physics, parameters (the rows of :data:`aerodamage.case.schema.FMU_PARAMETERS`), inputs and
outputs (:data:`plate_core.INPUTS`, :data:`plate_core.OUTPUTS`) and the same adapter logic
(:class:`plate_core.PlateCore`): for the same parameters, inputs and steps both FMUs give
bit-identical scalar outputs. In addition:

* **array outputs** (FMI 3.0 ``<Dimension>``), row-major, elements in mesh order (element
  e = j nx + i, i along the chord, j along the span): ``xi`` [mesh.ny, mesh.nx,
  layup.n_plies], the damage parameter per element and ply; ``peak_sigma2`` [mesh.ny,
  mesh.nx, layup.n_plies] in Pa, the largest transverse ply stress sigma_2 over the
  element's stress points (2 x 2 Gauss points) at the output time -- its maximum is the
  scalar ``max_sigma2``; ``centroid_x`` and ``centroid_y`` [mesh.ny, mesh.nx] in m, the
  element centroids (from the leading edge and the root);
* **structural parameters** ``mesh.nx`` and ``mesh.ny`` (the schema's rows, UInt64) and
  ``layup.n_plies`` (must equal the number of plies of ``layup.angles_deg``) give those
  dimensions; they can be set while the FMU is instantiated (Configuration Mode; pythonfmu3
  0.3.4 does not tell the slave about that mode, so it accepts them until
  fmi3EnterInitializationMode) and are refused afterwards; the arrays always have the sizes
  the structural parameters say. The array outputs need the plate model
  (``geometry.model = "plate"``; the 2-D panel ``panel2d`` runs in the FMI 2.0 FMU);
* **units with display units**: mm for lengths, MPa for stresses and moduli, kPa for
  q_inf, q_flutter and gust_pressure, deg for tip_twist;
* ``time``, the independent variable FMI 3.0 requires.

Statuses (see ``fmi3_support``): an input that is NaN, infinite or outside its range makes
fmi3DoStep return fmi3Discard with the state unchanged (retry with a valid input); a
failure beyond flutter returns fmi3Discard with ``failed = true``, finite outputs and
``terminateSimulation``; an illegal call returns fmi3Error; an invalid parameter makes
fmi3ExitInitializationMode return fmi3Error after a message naming it and its range (with
the patched pythonfmu3 wrapper the FMU carries, see build_fmu.py; the stock wrapper would
return fmi3OK there), and every fmi3DoStep then returns fmi3Error naming it too.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pythonfmu3 import DefaultExperiment

from aerodamage.analysis.simulator import Simulator
from aerodamage.case import schema
from fmi3_support import Fmi3Status
from fmi3_support import GuardedSlave as Fmi3Slave
from fmu_common import ParameterError
from plate_core import INPUTS, OUTPUTS, OutputsLost, PlateCore, init_dependencies

#: the schema rows that are structural parameters here (they size the array outputs)
STRUCTURAL = ("mesh.nx", "mesh.ny")
#: the ply count, the third dimension of the per-ply arrays (not a case key: checked
#: against layup.angles_deg)
N_PLIES = "layup.n_plies"
#: FMI 3.0 type of each FMI 2.0 / OUTPUTS type
_TYPES = {"Real": "Float64", "Integer": "Int32", "Boolean": "Boolean", "String": "String"}
#: display units of the Pa variables read as pressures (the others as stresses, MPa)
_KPA = frozenset({"q_inf", "q_flutter", "gust_pressure"})
#: array outputs: name -> (unit, dimensions, field of Simulator.field_arrays, description)
ARRAYS: dict[str, tuple[str, tuple[str, ...], str, str]] = {
    "xi": ("1", ("mesh.ny", "mesh.nx", N_PLIES), "xi",
           "damage parameter xi per element and ply [mesh.ny, mesh.nx, layup.n_plies] "
           "(element e = j nx + i)"),
    "peak_sigma2": ("Pa", ("mesh.ny", "mesh.nx", N_PLIES), "peak_sigma2",
                    "largest transverse ply stress sigma_2 over each element's stress "
                    "points (2 x 2 Gauss points) at the output time, per element and ply "
                    "[mesh.ny, mesh.nx, layup.n_plies]; its maximum is max_sigma2"),
    "centroid_x": ("m", ("mesh.ny", "mesh.nx"), "centroids",
                   "chordwise position of each element's centroid from the leading edge "
                   "[mesh.ny, mesh.nx]"),
    "centroid_y": ("m", ("mesh.ny", "mesh.nx"), "centroids",
                   "spanwise position of each element's centroid from the root "
                   "[mesh.ny, mesh.nx]"),
}


def display_unit(name: str, unit: str | None) -> str | None:
    """The display unit of variable ``name`` in ``unit`` (mm, MPa, kPa, deg) or None."""
    if unit == "m":
        return "mm"
    if unit == "rad":
        return "deg"
    if unit == "Pa":
        return "kPa" if name in _KPA else "MPa"
    return None


class DamagedCompositePlate(Fmi3Slave):
    """Composite plate flutter with damage growth (Strganac & Kim) as an FMI 3.0 slave."""

    description = ("Cantilevered composite laminate in supersonic flow (piston theory) with "
                   "matrix-cracking damage growth and an evolving flutter boundary "
                   "(Strganac & Kim); FMI 3.0, with the damage and stress fields as arrays")
    version = "0.1.0"
    default_experiment = DefaultExperiment(start_time=0.0, stop_time=1.0, step_size=0.002)
    #: the modules this FMU bundles in resources/
    bundled_modules = (Fmi3Slave.__module__, PlateCore.__module__, ParameterError.__module__,
                       Simulator.__module__.partition(".")[0])

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.core = PlateCore(self.resources, self.log_error)
        self._fields: dict[str, list[float]] | None = None

        # ---------------------------------------------------------------- parameters
        starts = self.core.parameter_starts()
        for row in schema.FMU_PARAMETERS:
            kind = _TYPES[row.fmi_type or "String"]
            if row.path in STRUCTURAL:
                self.declare(row.path, starts[row.path], causality="structuralParameter",
                             type="UInt64", min=row.fmi_min, max=row.fmi_max,
                             description=row.fmu_description + "; a structural parameter: "
                             "it sizes the array outputs")
            else:
                self.declare(row.path, starts[row.path], causality="parameter", type=kind,
                             unit=row.fmi_unit, display_unit=display_unit(row.path,
                                                                          row.fmi_unit),
                             min=row.fmi_min, max=row.fmi_max,
                             description=row.fmu_description, choices=row.choices or None)
        plies = self.core.base.layup.n_ply
        self.declare(N_PLIES, plies, causality="structuralParameter", type="UInt64", min=1,
                     description="number of plies: the third dimension of the per-ply array "
                     "outputs; must equal the number of plies of layup.angles_deg")

        # ---------------------------------------------------------------- inputs
        for name, (unit, lo, hi, text) in INPUTS.items():
            self.declare(name, self.core.input_start(name), causality="input",
                         unit=unit, display_unit=display_unit(name, unit), min=lo, max=hi,
                         description=text)

        # ---------------------------------------------------------------- outputs
        params = [row.path for row in schema.FMU_PARAMETERS if row.path not in STRUCTURAL]
        for name, (kind, unit, text) in OUTPUTS.items():
            start = {"Real": 0.0, "Integer": 0, "Boolean": False}[kind]
            self.declare(name, start, causality="output", type=_TYPES[kind],
                         unit=unit or None, display_unit=display_unit(name, unit or None),
                         description=text, init_deps=init_dependencies(name, params))
        for name, (unit, dims, _, text) in ARRAYS.items():
            self.declare(name, None, causality="output", unit=unit,
                         display_unit=display_unit(name, unit), dimensions=dims,
                         description=text, getter=self._array_getter(name))

    # ------------------------------------------------------------------ array outputs
    def _array_getter(self, name: str) -> Any:
        def getter() -> list[float]:
            return self.fields()[name]
        return getter

    def fields(self) -> dict[str, list[float]]:
        """The array outputs now, flat (row-major): computed once per model state."""
        if self._fields is None:
            sim = self.core.sim
            ny, nx = int(self.values["mesh.ny"]), int(self.values["mesh.nx"])
            plies = int(self.values[N_PLIES])
            if sim is None:  # before initialisation: zeros of the declared sizes
                zeros = {name: [0.0] * (ny * nx * (plies if len(dims) == 3 else 1))
                         for name, (_, dims, _, _) in ARRAYS.items()}
                return zeros
            arrays = sim.field_arrays()
            xy = arrays["centroids"]
            self._fields = {"xi": arrays["xi"].ravel().tolist(),
                            "peak_sigma2": arrays["peak_sigma2"].ravel().tolist(),
                            "centroid_x": np.ascontiguousarray(xy[:, 0]).tolist(),
                            "centroid_y": np.ascontiguousarray(xy[:, 1]).tolist()}
        return self._fields

    def model_changed(self) -> None:
        """The model state may have changed: the array outputs are recomputed when read."""
        self._fields = None

    # ------------------------------------------------------------------ FMI hooks
    def initialize(self) -> None:
        """Build the simulator (validates every parameter, and the array dimensions) and
        set the initial outputs."""
        if self.values["geometry.model"] != "plate":
            raise ParameterError(f"geometry.model: 'plate' (the FMI 3.0 FMU's array outputs "
                                 f"are laid out on the mesh.ny x mesh.nx plate mesh; use the "
                                 f"FMI 2.0 FMU for panel2d), got "
                                 f"{self.values['geometry.model']!r}")
        outputs, unused = self.core.initialize(self.values)
        plies = self.core.sim.case.layup.n_ply
        if self.values[N_PLIES] != plies:
            self.core.sim = None
            raise ParameterError(f"{N_PLIES}: the number of plies of layup.angles_deg "
                                 f"({plies}), got {self.values[N_PLIES]}")
        if unused:
            self.log_warning(f"fmi3ExitInitializationMode: {unused}")
        moved = [f"{n} = {self.values[n]} (start value {self.var_info[n].start})"
                 for n in (*STRUCTURAL, N_PLIES) if self.values[n] != self.var_info[n].start]
        if moved:
            self.log_warning(f"fmi3ExitInitializationMode: the array outputs have the sizes "
                             f"of {', '.join(moved)}: read them with the current dimensions "
                             f"(fmi3GetUInt64 of the structural parameters); a host that "
                             f"sizes arrays from the model description's start values "
                             f"(FMPy's simulate_fmu) must not record them")
        self.values.update(outputs)

    def blas_free_step(self, step_size: float) -> bool:
        """A step with the held inputs that the compiled kernels take whole calls no
        threadable BLAS routine (:meth:`PlateCore.blas_free_step`)."""
        return self.core.blas_free_step(self.values, step_size)

    def step(self, current_time: float, step_size: float) -> Fmi3Status:
        """Advance the simulator by ``step_size`` (:meth:`PlateCore.advance`,
        transactional); a failure beyond flutter commits the outputs with ``failed = true``,
        returns fmi3Discard and stops the FMU."""
        try:
            ok, new = self.core.advance(self.values, step_size)
        except OutputsLost as exc:
            self.enter_error(f"fmi3DoStep at t={current_time!r}: {exc}")
            return Fmi3Status.error
        self.values.update(new)
        if ok:
            return Fmi3Status.ok
        self.stopped = self.core.failure_message(self.values, current_time + step_size)
        self.log_error(f"fmi3DoStep at t={current_time!r}: {self.stopped}")
        return Fmi3Status.discard

    def get_model_state(self) -> Any:
        """The simulator's state (and the parameter set it belongs to)."""
        return self.core.get_state()

    def set_model_state(self, state: Any) -> None:
        """Restore the simulator's state, rebuilding it if the parameters differ."""
        self.core.set_state(state, self.values)
