"""Time-domain aeroelastic response with damage growth: the physics behind the FMU.

:class:`Simulator` takes arbitrary inputs (dynamic pressure, gust velocity, gust pressure) and
communication steps. Its response is the exact zero-order-hold solution of the reduced Eq. 3
on the plant's ``mesh.n_modes_dynamics`` modes (``model/plant.py``). Every
``flutter_update_interval`` of simulated time it rainflow-counts the buffered ply stresses
(``kernels/rainflow.py``), grows the damage (Eqs. 21-25, ``kernels/damage.py``) with the
counted cycles scaled by ``time_scale`` (fatigue cycles per response cycle), and, once the
damage has moved by ``OPERATOR_DXI``, refreshes the stiffness, the stress operators and the
flutter boundary.

The flutter boundary λ̄_FL is the case's flutter analysis, on the case's ``mesh.n_modes``
modes as ``aerodamage flutter`` does (:func:`.stability.flutter_estimate`): at the start it is
the CLI's ``lambda_fl`` of the initial damage state, bit for bit; as the damage grows the
flutter basis is carried along by one subspace iteration per refresh instead of a new
eigensolution. The plate fails when the operating λ̄ reaches λ̄_FL, or when the response
itself grows without bound (a growing root of the time-response system).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..case.loader import Case
from ..checks import check_number
from ..kernels import aero, damage, dynamics, rainflow
from ..kernels.damage import DamageLaw
from ..kernels.materials import xi_limit
from ..model.assembly import damage_field
from ..model.plant import (
    Plant,
    StressOperators,
    build_plant,
    current_plant,
    grows,
    operating_system,
    reduced_stiffness,
    stress_operators,
    transfer,
)
from .stability import FlutterEstimate, flutter_estimate

__all__ = ["OPERATOR_DXI", "Simulator", "SimulatorSettings", "SimulatorState"]

FloatArray = NDArray[np.float64]

#: the Simulator refreshes its stiffness, stress operators and λ̄_FL when any ξ has moved
#: this much since they were built (ξ itself is always integrated exactly)
OPERATOR_DXI = 1.0e-4
#: the buffered response is counted early when it holds more samples than this
MAX_BUFFER = 8192


@dataclass(frozen=True)
class SimulatorSettings:
    """Settings of the time-domain :class:`Simulator` (the FMU's non-case parameters).

    time_scale : fatigue cycles represented by each counted response cycle (> 0), so that
        a short co-simulation can stand for a long service life.
    flutter_update_interval : simulated time [s] between damage updates (rainflow count of
        the buffered stresses, stiffness update) and λ̄_FL re-evaluations (> 0).
    damage : the growth law (``damage.DamageLaw``); None -> the case's ``damage_law``.
    max_substep : largest internal step [s]; None -> 1/32 of the period of the 6th mode.
    n_modes : size of the modal basis of the time response; None -> the case's
        ``mesh.n_modes_dynamics``. (λ̄_FL always uses the case's ``mesh.n_modes``.)
    """

    time_scale: float = 1.0
    flutter_update_interval: float = 0.05
    damage: DamageLaw | None = None
    max_substep: float | None = None
    n_modes: int | None = None

    def __post_init__(self) -> None:
        check_number("time_scale", self.time_scale, 0.0, lo_open=True)
        check_number("flutter_update_interval", self.flutter_update_interval, 0.0,
                     lo_open=True, unit="s")
        if self.max_substep is not None:
            check_number("max_substep", self.max_substep, 0.0, lo_open=True, unit="s")


@dataclass
class SimulatorState:
    """Everything of a :class:`Simulator` that changes in time (copied by get_state).

    plant : the reduced plant on the current modal basis (immutable, shared by copies).
    flutter : λ̄_FL of ``xi_ops`` and its flutter basis (immutable, shared by copies).
    time [s]; x : (2n,) modal state (η [m], dη/dt̄); xi : (n_elem, n_ply) damage;
    cycles : fatigue cycles counted (times time_scale); failed : flutter reached;
    q [Pa], gust_velocity [m/s], gust_pressure [Pa] : the inputs held;
    last_update : time of the last damage update [s]; buffer : modal amplitudes (n_t, n)
    since then; max_sigma2 : largest transverse ply stress at the last step [Pa];
    damage_version : counter of operator refreshes; xi_ops : the damage of the operators.
    """

    plant: Plant
    flutter: FlutterEstimate
    time: float = 0.0
    x: FloatArray = field(default_factory=lambda: np.zeros(0))
    xi: FloatArray = field(default_factory=lambda: np.zeros(0))
    cycles: float = 0.0
    failed: bool = False
    q: float = 0.0
    gust_velocity: float = 0.0
    gust_pressure: float = 0.0
    last_update: float = 0.0
    buffer: list[FloatArray] = field(default_factory=list)
    max_sigma2: float = 0.0
    damage_version: int = 0
    xi_ops: FloatArray = field(default_factory=lambda: np.zeros(0))


def _copy_state(st: SimulatorState) -> SimulatorState:
    """A deep copy of ``st`` that shares its immutable plant and flutter estimate."""
    memo: dict[int, Any] = {id(st.plant): st.plant, id(st.flutter): st.flutter}
    return copy.deepcopy(st, memo)


class Simulator:
    """Time-domain aeroelastic response with damage growth (the FMU's physics).

    Inputs (SI): dynamic pressure q∞ [Pa] (>= 0), vertical gust velocity w_g [m/s] (enters
    piston theory's downwash, Eq. 2), direct gust pressure [Pa] (uniform, +z). Time is
    physical [s]. The response is the exact zero-order-hold solution of the reduced Eq. 3 for
    inputs held over each communication step, at internal sub-steps of at most
    ``max_substep`` (``round(dt/h)`` of them, as FMI masters pass steps like 0.010000000000000009).

    The free-stream density follows from the case's μ (ρ∞ = μ ρ h / a, μ = (μ/M) M) and
    the speed from q (U∞ = √(2q/ρ∞)), as in the paper's nondimensional groups.
    """

    def __init__(self, case: Case, settings: SimulatorSettings | None = None,
                 plant: Plant | None = None) -> None:
        self.settings = SimulatorSettings() if settings is None else settings
        self.law = case.damage_law if self.settings.damage is None else self.settings.damage
        damage.check_saturation(self.law, xi_limit(case.material))
        self.case = case
        n_modes = self.settings.n_modes or case.mesh.n_modes_dynamics
        self._plant0 = build_plant(case, n_modes) if plant is None else plant
        kappa = self._plant0.basis.kappa0
        omega = case.omega0 * math.sqrt(max(kappa[min(5, kappa.size - 1)], 1e-12))
        self.max_substep = (self.settings.max_substep if self.settings.max_substep is not None
                            else 2.0 * math.pi / omega / 32.0)
        # ρ∞ (Eq. 6), λ̄ = q · lam_per_q (Eq. 5) and the gust pressure (2q/β)(M²-2)/(M²-1)
        # w_g/U∞ per unit q w_g/U∞: fixed for the case, so the time step does plain float
        # arithmetic
        self._rho_inf = case.air_density
        self._lam_per_q = case.lambda_of_q(1.0)
        self._gust_per_q = float(aero.gust_pressure(1.0, case.aero.mach, 1.0, 1.0))
        self._xi0 = damage_field(self._plant0.model, case.xi_uniform)
        self._flutter0 = flutter_estimate(self._plant0.model, self._xi0)
        self._cache: dict[tuple[Any, ...], Any] = {}
        self.reset()

    @property
    def plant(self) -> Plant:
        """The reduced plant on the current modal basis (re-based as damage grows)."""
        return self._s.plant

    # ------------------------------------------------------------------ state handling
    def reset(self) -> None:
        """Back to the initial state: at rest, the case's initial damage, zero inputs,
        time 0."""
        xi0 = self._xi0.copy()
        p = current_plant(self._plant0, xi0)
        self._s = SimulatorState(plant=p, flutter=self._flutter0, x=np.zeros(2 * p.n), xi=xi0,
                                 xi_ops=xi0.copy())
        self._cache.clear()

    def get_state(self) -> dict[str, Any]:
        """A copy of the whole internal state: response, damage field, counters, buffered
        stresses and the current reduced basis (picklable)."""
        return {"case": self.case, "settings": self.settings, "state": _copy_state(self._s)}

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a state from :meth:`get_state` (continuing is bit-identical)."""
        if not isinstance(state, dict) or not isinstance(state.get("state"), SimulatorState):
            raise ValueError("state: not a Simulator state")
        if state.get("case") != self.case or state.get("settings") != self.settings:
            raise ValueError("state: belongs to a simulator of another case or settings")
        self._s = _copy_state(state["state"])
        self._cache.clear()

    # ------------------------------------------------------------------------ inputs
    def set_inputs(self, q_pa: float | None = None, gust_velocity: float | None = None,
                   gust_pressure: float | None = None) -> None:
        """Set the inputs held over the next steps (InvalidValueError for NaN, inf, q < 0;
        ``q_pa`` is named ``q_inf`` as the FMU input)."""
        if q_pa is not None:
            check_number("q_inf", q_pa, 0.0, unit="Pa")
        if gust_velocity is not None:
            check_number("gust_velocity", gust_velocity)
        if gust_pressure is not None:
            check_number("gust_pressure", gust_pressure)
        if q_pa is not None:
            self._s.q = float(q_pa)
        if gust_velocity is not None:
            self._s.gust_velocity = float(gust_velocity)
        if gust_pressure is not None:
            self._s.gust_pressure = float(gust_pressure)

    # ------------------------------------------------------------------- quantities
    @property
    def lambda_bar(self) -> float:
        """λ̄ of the current input q∞ (Eq. 5)."""
        return self._s.q * self._lam_per_q

    def _pressure(self) -> float:
        s = self._s
        p = s.gust_pressure
        if s.gust_velocity != 0.0 and s.q > 0.0 and self._rho_inf > 0.0:  # else U∞ = inf
            u = math.sqrt(2.0 * s.q / self._rho_inf)
            p += self._gust_per_q * s.q * s.gust_velocity / u
        return p

    def _step_operator(self, n_sub: int, h: float) -> tuple[FloatArray, FloatArray, bool]:
        """(P, H, stable): x_k = P[k] x0 + H[k] f for k = 1..n_sub, constant modal force f."""
        key = ("step", self._s.q, self._s.damage_version, n_sub, h)
        hit = self._cache.get(key)
        if hit is not None:
            return hit
        if len(self._cache) > 64:
            self._cache.clear()
        kr = self._cache.get(("kr", self._s.damage_version))
        if kr is None:
            kr = reduced_stiffness(self.plant, self._s.xi_ops)
            self._cache[("kr", self._s.damage_version)] = kr
        sys_ = operating_system(self.plant, kr, self.lambda_bar)
        disc = dynamics.discretise(sys_, self.case.omega0 * h, "zoh", eigenvectors=False)
        m = 2 * self.plant.n
        P = np.empty((n_sub, m, m))
        H = np.empty((n_sub, m, self.plant.n))
        a_k, b_k = np.eye(m), np.zeros((m, self.plant.n))
        for k in range(n_sub):  # precomputation only, cached per (q, damage, n_sub)
            a_k = disc.Ad @ a_k
            b_k = disc.Ad @ b_k + disc.Bd0
            P[k], H[k] = a_k, b_k
        stable = not grows(disc)
        self._cache[key] = (P, H, stable)
        return P, H, stable

    def _ops(self) -> tuple[StressOperators, FloatArray]:
        """Stress operators of the operators' damage state and σ2 as an (n_sig, n) matrix."""
        key = ("ops", self._s.damage_version)
        hit = self._cache.get(key)
        if hit is None:
            ops = stress_operators(self.plant, self._s.xi_ops)
            hit = (ops, np.ascontiguousarray(ops.sigma2.reshape(-1, self.plant.n)))
            self._cache[key] = hit
        return hit

    # --------------------------------------------------------------------- stepping
    def advance(self, dt: float) -> bool:
        """Advance the simulated time by ``dt`` [s]. Returns False when the plate has failed
        (flutter: λ̄ >= λ̄_FL of the current damage state); the state then stays frozen
        at the failure point and the outputs stay finite."""
        check_number("dt", dt, 0.0, lo_open=True, unit="s")
        s = self._s
        if s.failed:
            return False
        n_sub = max(1, round(dt / self.max_substep))
        h = dt / n_sub
        P, H, stable = self._step_operator(n_sub, h)
        f = self._pressure() * self.plant.load
        xs = P @ s.x + H @ f  # (n_sub, 2n)
        n = self.plant.n
        s.buffer.append(xs[:, :n])  # modal amplitudes; stresses are recovered at the update
        s.max_sigma2 = float((self._ops()[1] @ xs[-1, :n]).max())
        s.x = xs[-1].copy()
        s.time += dt
        if s.time - s.last_update >= self.settings.flutter_update_interval * (1 - 1e-9) or \
                sum(b.shape[0] for b in s.buffer) > MAX_BUFFER:
            self._update_damage()
        if not stable or self.lambda_bar >= s.flutter.lam_fl:
            s.failed = True
            return False
        return True

    def _update_damage(self) -> None:
        """Rainflow-count the buffered response and grow ξ; refresh the operators (stiffness,
        stresses, λ̄_FL; the basis when ξ moved by REBASE_DXI) once ξ has moved by more than
        OPERATOR_DXI from the state they were built for."""
        s = self._s
        eta = np.concatenate(s.buffer, axis=0)
        s.buffer = [eta[-1:]]  # keep the last sample: no reversal lost between blocks
        s.last_update = s.time
        if eta.shape[0] < 3 or not self._grow_damage(eta):
            return
        if float(np.max(np.abs(s.xi - s.xi_ops))) > OPERATOR_DXI:
            self._refresh_operators()

    def _grow_damage(self, eta: FloatArray) -> bool:
        """Grow ξ by the rainflow damage of the modal history ``eta`` (n_t, n) and count the
        cycles of its most damaging point; False when nothing grows."""
        s = self._s
        pm = self.plant.model
        shape = (eta.shape[0], pm.n_elem, self.plant.n_gp, pm.n_ply)
        hist = (eta @ self._ops()[1].T).reshape(shape)
        dsum_gp = damage.block_damage_sum(self.law, hist)
        dsum = dsum_gp.mean(axis=1)
        if not np.any(dsum > 0.0):
            return False
        e, g, k = (int(i) for i in np.unravel_index(np.argmax(dsum_gp), dsum_gp.shape))
        _, _, counts = rainflow.rainflow_cycles(hist[:, e, g, k])
        s.cycles += self.settings.time_scale * float(counts.sum())
        s.xi = damage.grow(self.law, s.xi, dsum, self.settings.time_scale)
        return True

    def _refresh_operators(self) -> None:
        """Operators of the current ξ: a new version (stiffness and stress caches), the plant
        re-based when ξ moved by REBASE_DXI from its basis (the state carried over), and
        λ̄_FL on the flutter basis carried over from the previous estimate."""
        s = self._s
        s.xi_ops = s.xi.copy()
        s.damage_version += 1
        new = current_plant(s.plant, s.xi)
        if new is not s.plant:
            t = transfer(s.plant, new)
            n = s.plant.n
            s.x = np.concatenate([t @ s.x[:n], t @ s.x[n:]])
            s.buffer = [s.buffer[0] @ t.T]
            s.plant = new
            self._cache.clear()
        s.flutter = flutter_estimate(new.model, s.xi, s.flutter)

    # ---------------------------------------------------------------------- outputs
    @property
    def outputs(self) -> dict[str, float | bool]:
        """Current outputs (SI): see the module docstring of the FMU for descriptions."""
        s = self._s
        n = self.plant.n
        eta = s.x[:n]
        lam = self.lambda_bar
        w_te = float(self.plant.tip_te @ eta)
        w_le = float(self.plant.tip_le @ eta)
        ops = self._ops()[0]
        lam_fl = s.flutter.lam_fl
        return {
            "time": s.time,
            "tip_displacement": w_te,
            "tip_twist": (w_le - w_te) / self.case.geometry.chord,
            "midpoint_stress": float(ops.mid_sigma_y @ eta),
            "max_sigma2": s.max_sigma2,
            "xi_max": float(s.xi.max()),
            "xi_mean": float(s.xi.mean()),
            "lambda_bar": lam,
            "lambda_fl": lam_fl,
            "q_flutter": s.flutter.q_flutter,
            "flutter_margin": 1.0 - lam / lam_fl,
            "cycles": s.cycles,
            "failed": s.failed,
        }

    @property
    def xi(self) -> FloatArray:
        """Current damage field (n_elem, n_ply) (a copy)."""
        return self._s.xi.copy()
