"""Coupled damage–aeroelastic evolution: response -> ply stresses -> damage -> stiffness ->
flutter boundary, repeated until saturation, failure or a cycle limit (paper Eqs. 3, 21-25,
Figs. 4-9).

Two drivers share the reduced plant of ``reduced.py``:

* :func:`evolve` — the service-life loop at a fixed operating λ̄ under a periodic gust
  (harmonic, or one period of any sampled history). Each evaluation computes the periodic
  steady-state response of one gust period exactly (exact first-order-hold discretisation,
  periodic initial state x0 = (I − A_dᴺ)⁻¹ x_forced), the transverse ply stresses σ2 in
  every element, Gauss point and ply, and their rainflow damage sum (ASTM E1049, tension
  only, ``damage.py``). ``method="cycle-jump"`` (default) extrapolates the damage over many
  cycles with the cycle-jump method of Cojocaru & Karlsson (2006, Int. J. Fatigue 28:1677):
  a jump ΔN bounded by the allowed change of the state variables (max Δξ), a trapezoidal
  corrector with the rates at both ends, and step halving when the predictor and corrector
  disagree by more than the tolerance. ``method="direct"`` integrates the response
  continuously, cycle by cycle, and updates the damage after every cycle.
* :class:`Simulator` — the time-domain component behind the FMU: arbitrary inputs (dynamic
  pressure, gust velocity, gust pressure) and communication steps, damage counted from the
  buffered stress history at a fixed interval and scaled by a time-scale factor (fatigue
  cycles per response cycle), the flutter boundary of the current damage state re-evaluated
  at the same interval.

Failure is detected honestly: the operating λ̄ reaches the current λ̄_FL (the reduced
system has a root with Re s ≥ 0: the response grows without bound).

Gust loading. A gust is either a vertical gust velocity w_g, entering piston theory's
downwash (p = (2q/β)(M²−2)/(M²−1) w_g/U∞, ``aero.gust_pressure``), or a direct uniform
pressure [Pa]. The paper's G_A = 0.004 sin(120 τ) is read as a downwash angle
w_g/U∞ = 0.004 (nondimensional, so that the load grows with q, as the paper's Fig. 4 says of
the stresses) at 120 rad/s of physical time: the paper's τ = t U∞/a would put the forcing at
~10⁵ rad/s, far above every mode, whereas 120 rad/s sits just below the bending–torsion
coalescence frequency of the 6 in chord preset (ω0 √κ_CR ≈ 128 rad/s). Both are parameters.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from ..case.loader import Case
from ..kernels import aero, damage, dynamics, flutter
from ..kernels.damage import DamageLaw
from ..kernels.gust import Gust
from ..kernels.materials import xi_limit
from ..model.assembly import damage_field
from ..model.plant import (
    Plant,
    StressOperators,
    build_plant,
    rebase,
    reduced_stiffness,
    reduced_system,
    stress_operators,
    transfer,
)

FloatArray = NDArray[np.float64]

# ------------------------------------------------------------------------------ gusts
def gust_pressure_per_unit(case: Case, lam: float, kind: str) -> float:
    """Pressure [Pa] per unit gust value at λ̄: 1 for "pressure"; for "downwash" the
    piston-theory gust pressure (2q/β)(M²−2)/(M²−1) per unit w_g/U∞ (``aero.gust_pressure``),
    which with 2q/β = λ̄ D_R/a³ (Eq. 5) is λ̄ (D_R/a³)(M²−2)/(M²−1). Plain float arithmetic:
    the FMU calls this every step."""
    if kind == "pressure":
        return 1.0
    m2 = case.aero.mach**2
    d_r = case.material.E2 * case.layup.thickness**3
    return lam * d_r / case.geometry.chord**3 * (m2 - 2.0) / (m2 - 1.0)


# --------------------------------------------------------------------- one gust period
@dataclass(frozen=True)
class PeriodResponse:
    """Periodic steady state over one gust period at one damage state.

    t : (N+1,) physical time [s]; eta : (N+1, n) modal amplitudes [m];
    sigma2 : (N, n_elem, n_gp, n_ply) transverse ply stress [Pa] (the N distinct samples);
    damage_sum : (n_elem, n_ply) rainflow Σ w σ̄^m, averaged over each element's Gauss points;
    stable : whether the aeroelastic system is stable (λ̄ < λ̄_FL); growth_rate : max Re s̄.
    """

    t: FloatArray
    eta: FloatArray
    sigma2: FloatArray
    damage_sum: FloatArray
    stable: bool
    growth_rate: float
    ops: StressOperators


def _grows(disc: dynamics.Discretisation) -> bool:
    """Whether the discretised system has a growing root (Re s > 0 beyond round-off; an
    undamped system at q = 0 is neutrally stable, not failed)."""
    return bool(np.max(disc.s.real) > 1e-9 * max(float(np.max(np.abs(disc.s))), 1.0))


def _operating_system(plant: Plant, kr: FloatArray, lam: float) -> dynamics.ModalSystem:
    """η'' + ḡ η' + (K_r + λ̄ K_Ar) η = f in t̄ = ω0 t (Eq. 3 on the modal basis), for the
    reduced structural stiffness K_r = ``reduced_stiffness(plant, ξ)``."""
    g = math.sqrt(max(lam, 0.0) * plant.damping_per_lambda)
    return dynamics.ModalSystem(kr + lam * plant.KAr, g * np.eye(plant.n))


def periodic_response(plant: Plant, xi: FloatArray, lam: float, gust: Gust,
                      law: DamageLaw, x0: FloatArray | None = None) -> PeriodResponse:
    """Response over one gust period: the periodic steady state (``x0=None``) or the
    continuation from the state ``x0`` (2n,) (direct method)."""
    sys_ = _operating_system(plant, reduced_stiffness(plant, xi), lam)
    g = gust.samples()
    n_t = g.size - 1
    dt_phys = gust.period / n_t
    disc = dynamics.discretise(sys_, plant.model.omega0 * dt_phys, "foh")
    p = g * gust_pressure_per_unit(plant.case, lam, gust.kind)
    u = p[:, None] * plant.load[None, :]
    rate_ = float(np.max(disc.s.real))
    stable = not _grows(disc)
    if x0 is None:
        forced = dynamics.simulate(disc, np.zeros(2 * plant.n), u)[-1]
        ad_n = np.linalg.matrix_power(disc.Ad, n_t)
        x0 = np.linalg.solve(np.eye(2 * plant.n) - ad_n, forced)
    x = dynamics.simulate(disc, x0, u)
    eta = x[:, : plant.n]
    ops = stress_operators(plant, xi)
    s2 = np.einsum("egkm,tm->tegk", ops.sigma2, eta[:-1], optimize=True)
    dsum = damage.block_damage_sum(law, s2, periodic=True).mean(axis=1)
    return PeriodResponse(t=np.arange(n_t + 1) * dt_phys, eta=x, sigma2=s2,
                          damage_sum=dsum, stable=stable, growth_rate=rate_, ops=ops)


#: the modal basis is re-computed when any ξ has moved this much from the basis' state
REBASE_DXI = 0.02
#: the Simulator refreshes its stiffness, stress operators and λ̄_FL when any ξ has moved
#: this much since they were built (ξ itself is always integrated exactly)
OPERATOR_DXI = 1.0e-4


def current_plant(plant: Plant, xi: FloatArray) -> Plant:
    """``plant`` itself, or re-based on ξ when the damage has moved more than REBASE_DXI
    from the state of its basis (see ``reduced.rebase``)."""
    if float(np.max(np.abs(xi - plant.xi_basis))) > REBASE_DXI:
        return rebase(plant, xi)
    return plant


def flutter_boundary(plant: Plant, xi: FloatArray) -> float:
    """λ̄_FL of the damage state ξ (Eqs. 12-13) on a basis within REBASE_DXI of ξ."""
    p = current_plant(plant, xi)
    return flutter.flutter_lambda(reduced_system(p, xi), p.damping_per_lambda).lam_fl


# ----------------------------------------------------------------------------- evolve
@dataclass(frozen=True)
class EvolutionResult:
    """Outcome of :func:`evolve`.

    cycles_to_failure : cycles at which λ̄_FL fell to the operating λ̄ (None: no failure).
    failed : whether it failed; saturated : damage stopped growing (no failure possible).
    cycles : cycles simulated; xi : (n_elem, n_ply) final damage (at failure if failed).
    lambda_fl_history : ((N, λ̄_FL), ...); xi_history : ((N, ξ_max, ξ_mean), ...).
    snapshots : ((N, ξ field), ...) damage fields at N spaced by √10, and at the end;
    n_evaluations : gust periods solved.
    """

    lam: float
    method: str
    failed: bool
    saturated: bool
    cycles_to_failure: float | None
    cycles: float
    xi: FloatArray
    lambda_fl_history: tuple[tuple[float, float], ...]
    xi_history: tuple[tuple[float, float, float], ...]
    snapshots: tuple[tuple[float, FloatArray], ...]
    n_evaluations: int
    stress_history: tuple[tuple[float, FloatArray], ...] = ()

    def as_dict(self) -> dict[str, Any]:
        """The CLI's JSON keys."""
        return {
            "lambda": self.lam, "method": self.method, "failed": self.failed,
            "saturated": self.saturated, "cycles_to_failure": self.cycles_to_failure,
            "cycles": self.cycles, "xi_max": float(self.xi.max()),
            "xi_mean": float(self.xi.mean()),
            "lambda_fl_history": [list(p) for p in self.lambda_fl_history],
            "n_evaluations": self.n_evaluations,
        }


def _check_lambda(lam: float) -> float:
    if not (isinstance(lam, (int, float)) and math.isfinite(lam) and lam >= 0):
        raise ValueError(f"lambda = {lam!r} is out of range: need a finite λ̄ >= 0")
    return float(lam)


def evolve(plant: Plant, lam: float, *, law: DamageLaw | None = None, gust: Gust | None = None,
           method: Literal["cycle-jump", "direct"] = "cycle-jump", max_cycles: float = 1e8,
           max_dxi: float = 0.01, rtol: float = 0.02,
           progress: Callable[[float, float], None] | None = None,
           stop_xi_mean: float | None = None) -> EvolutionResult:
    """Grow damage at the operating λ̄ under a periodic gust until failure, saturation or
    ``max_cycles`` (see the module docstring for the two methods).

    max_dxi : cycle-jump bound on the change of any ξ over one jump.
    rtol : cycle-jump error control: the trapezoidal corrector may differ from the predictor
        by at most rtol · max_dxi (else the jump is halved); failure is located to rtol/10
        relative in N by bisection of the last jump.
    progress : optional callback progress(N, max_cycles).
    stop_xi_mean : cycle-jump only: stop (without failure) when the mean ξ over all
        elements and plies reaches this value, located by bisection of the last jump.
    """
    lam = _check_lambda(lam)
    law = plant.case.damage_law if law is None else law
    gust = plant.case.gust if gust is None else gust
    damage.check_saturation(law, xi_limit(plant.case.material))
    if method not in ("cycle-jump", "direct"):
        raise ValueError(f"method = {method!r}: must be 'cycle-jump' or 'direct'")
    if not (max_cycles >= 1 and math.isfinite(max_cycles)):
        raise ValueError(f"max_cycles = {max_cycles!r}: must be a finite number >= 1")
    xi = damage_field(plant.model, plant.case.xi_uniform)
    if method == "direct" and stop_xi_mean is not None:
        raise ValueError("stop_xi_mean: only supported by method='cycle-jump'")
    lam_fl = flutter_boundary(plant, xi)
    hist = _History([(0.0, lam_fl)], [(0.0, float(xi.max()), float(xi.mean()))],
                    [(0.0, xi.copy())], [])
    if lam >= lam_fl:  # beyond the boundary of the initial state: fails at once
        return hist.result(lam, method, True, False, 0.0, 0.0, xi, 0)
    resp = periodic_response(plant, xi, lam, gust, law)
    hist.stresses.append((0.0, resp.sigma2))
    if method == "direct":
        return _evolve_direct(plant, lam, law, gust, xi, resp, hist, int(max_cycles), progress)
    return _evolve_jump(plant, lam, law, gust, xi, resp, hist, float(max_cycles), max_dxi,
                        rtol, progress, stop_xi_mean)


@dataclass
class _History:
    """What an evolution records as it goes (see :class:`EvolutionResult`)."""

    lfl: list[tuple[float, float]]
    xi: list[tuple[float, float, float]]
    snaps: list[tuple[float, FloatArray]]
    stresses: list[tuple[float, FloatArray]]

    def record(self, n: float, lam_fl: float, xi: FloatArray) -> None:
        self.lfl.append((n, lam_fl))
        self.xi.append((n, float(xi.max()), float(xi.mean())))

    def snapshot(self, n: float, xi: FloatArray, sigma2: FloatArray) -> None:
        self.snaps.append((n, xi.copy()))
        self.stresses.append((n, sigma2))

    def result(self, lam: float, method: str, failed: bool, saturated: bool,
               n_fail: float | None, cycles: float, xi: FloatArray,
               n_eval: int) -> EvolutionResult:
        return EvolutionResult(lam, method, failed, saturated, n_fail, cycles, xi,
                               tuple(self.lfl), tuple(self.xi), tuple(self.snaps), n_eval,
                               tuple(self.stresses))


def _snapshot_due(n: float, snaps: list[tuple[float, FloatArray]]) -> bool:
    """Snapshots of the damage field at cycle counts spaced by a factor √10 (from N = 10)."""
    return n >= max(10.0, snaps[-1][0] * math.sqrt(10.0))


def _evolve_jump(plant: Plant, lam: float, law: DamageLaw, gust: Gust, xi: FloatArray,
                 resp: PeriodResponse, hist: _History, max_cycles: float, max_dxi: float,
                 rtol: float, progress: Callable[[float, float], None] | None,
                 stop_xi_mean: float | None) -> EvolutionResult:
    n_cyc = 0.0
    n_eval = 1
    failed = saturated = False
    n_fail: float | None = None
    while n_cyc < max_cycles:
        r = damage.rate(law, xi, resp.damage_sum)
        r_max = float(r.max())
        remaining = max_cycles - n_cyc
        if r_max <= 0.0 or r_max * remaining < 1e-6 * law.xi_sat:
            saturated = r_max * remaining < 1e-6 * law.xi_sat
            n_cyc = max_cycles if not saturated else n_cyc
            break
        dn = min(max(max_dxi / r_max, 1.0), remaining)
        while True:
            xi_p = damage.grow(law, xi, resp.damage_sum, dn)
            plant_p = current_plant(plant, xi_p)
            resp_p = periodic_response(plant_p, xi_p, lam, gust, law)
            n_eval += 1
            d_avg = 0.5 * (resp.damage_sum + resp_p.damage_sum)
            xi_c = damage.grow(law, xi, d_avg, dn)
            err = float(np.max(np.abs(xi_c - xi_p)))
            if err <= rtol * max_dxi or dn <= 1.0:
                break
            dn = max(dn / 2.0, 1.0)
        # the corrector is within rtol·max_dxi of the predictor: one basis serves both
        plant_c = current_plant(plant_p, xi_c)
        lam_fl_c = flutter_boundary(plant_c, xi_c)
        fails = lam >= lam_fl_c
        stops = stop_xi_mean is not None and float(xi_c.mean()) >= stop_xi_mean
        if fails or stops:
            # the event lies inside this jump: bisect N in (0, dn] on the monotone event
            def event(nn: float, xi0: FloatArray = xi, d: FloatArray = d_avg,
                      fl: bool = fails, pl: Plant = plant_c) -> bool:
                x = damage.grow(law, xi0, d, nn)
                if fl:
                    return lam >= flutter_boundary(pl, x)
                return float(x.mean()) >= stop_xi_mean

            lo, hi = 0.0, dn
            while hi - lo > max(1.0, 0.1 * rtol * (n_cyc + hi)) * (1e-3 if stops else 1.0):
                mid = 0.5 * (lo + hi)
                lo, hi = (lo, mid) if event(mid) else (mid, hi)
            xi = damage.grow(law, xi, d_avg, hi)
            n_cyc += hi
            failed = fails
            n_fail = n_cyc if fails else None
            plant = current_plant(plant_c, xi)
            hist.record(n_cyc, flutter_boundary(plant, xi), xi)
            hist.snapshot(n_cyc, xi, periodic_response(plant, xi, lam, gust, law).sigma2)
            break
        xi = xi_c
        n_cyc += dn
        plant = plant_c
        resp = periodic_response(plant, xi, lam, gust, law)
        n_eval += 1
        hist.record(n_cyc, lam_fl_c, xi)
        if _snapshot_due(n_cyc, hist.snaps):
            hist.snapshot(n_cyc, xi, resp.sigma2)
        if progress is not None:
            progress(n_cyc, max_cycles)
    if not failed and hist.snaps[-1][0] != n_cyc:
        hist.snapshot(n_cyc, xi, resp.sigma2)
    return hist.result(lam, "cycle-jump", failed, saturated and not failed, n_fail, n_cyc, xi,
                       n_eval)


def _evolve_direct(plant: Plant, lam: float, law: DamageLaw, gust: Gust, xi: FloatArray,
                   resp: PeriodResponse, hist: _History, max_cycles: int,
                   progress: Callable[[float, float], None] | None) -> EvolutionResult:
    x = resp.eta[-1]
    failed = saturated = False
    n_fail = None
    n = 0
    every = max(1, max_cycles // 200)
    while n < max_cycles:
        xi_new = damage.grow(law, xi, resp.damage_sum, 1.0)
        n += 1
        if np.array_equal(xi_new, xi):
            saturated = True
            xi = xi_new
            break
        xi = xi_new
        new = current_plant(plant, xi)
        if new is not plant:
            t = transfer(plant, new)
            x = np.concatenate([t @ x[: plant.n], t @ x[plant.n:]])
            plant = new
        resp = periodic_response(plant, xi, lam, gust, law, x0=x)
        x = resp.eta[-1]
        if not resp.stable:
            failed = True
            n_fail = float(n)
        if failed or n % every == 0:
            hist.record(float(n), flutter_boundary(plant, xi), xi)
        if failed or _snapshot_due(float(n), hist.snaps):
            hist.snapshot(float(n), xi, resp.sigma2)
        if failed:
            break
        if progress is not None and n % every == 0:
            progress(float(n), float(max_cycles))
    return hist.result(lam, "direct", failed, saturated, n_fail, float(n), xi, n + 1)


# -------------------------------------------------------------------------- simulator
@dataclass(frozen=True)
class SimulatorSettings:
    """Settings of the time-domain :class:`Simulator` (the FMU's non-case parameters).

    time_scale : fatigue cycles represented by each counted response cycle (> 0), so that
        a short co-simulation can stand for a long service life.
    flutter_update_interval : simulated time [s] between damage updates (rainflow count of
        the buffered stresses, stiffness update) and λ̄_FL re-evaluations (> 0).
    damage : the growth law (``damage.DamageLaw``); None -> the case's ``damage_law``.
    max_substep : largest internal step [s]; None -> 1/32 of the period of the 6th mode.
    n_modes : size of the modal basis; None -> the case's mesh.n_modes_dynamics.
    """

    time_scale: float = 1.0
    flutter_update_interval: float = 0.05
    damage: DamageLaw | None = None
    max_substep: float | None = None
    n_modes: int | None = None

    def __post_init__(self) -> None:
        for name in ("time_scale", "flutter_update_interval"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (
                    math.isfinite(v) and v > 0):
                raise ValueError(f"{name} = {v!r} is out of range: must be a finite number > 0")
        if self.max_substep is not None and not (
                math.isfinite(self.max_substep) and self.max_substep > 0):
            raise ValueError(f"max_substep = {self.max_substep!r}: must be > 0 s")


@dataclass
class _State:
    """Everything that changes in time (deep-copied by get_state)."""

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
    lambda_fl: float = math.inf
    max_sigma2: float = 0.0
    damage_version: int = 0
    xi_ops: FloatArray = field(default_factory=lambda: np.zeros(0))
    plant: Plant | None = None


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
        omega = self._plant0.model.omega0 * math.sqrt(max(kappa[min(5, kappa.size - 1)], 1e-12))
        self.max_substep = (self.settings.max_substep if self.settings.max_substep is not None
                            else 2.0 * math.pi / omega / 32.0)
        mach = case.aero.mach
        self._rho_inf = case.aero.mu_over_mach * mach * case.material.rho * \
            case.layup.thickness / case.geometry.chord
        # λ̄ = q · lam_per_q (Eq. 5) and the gust pressure (2q/β)(M²-2)/(M²-1) w_g/U∞ per
        # unit q w_g/U∞: fixed for the case, so the time step does plain float arithmetic
        self._lam_per_q = float(aero.lambda_bar(1.0, mach, case.geometry.chord,
                                                self._plant0.model.D_R))
        self._gust_per_q = float(aero.gust_pressure(1.0, mach, 1.0, 1.0))
        self._cache: dict[tuple[Any, ...], Any] = {}
        self.reset()

    @property
    def plant(self) -> Plant:
        """The reduced plant on the current modal basis (re-based as damage grows)."""
        return self._s.plant

    # ------------------------------------------------------------------ state handling
    def reset(self) -> None:
        """Back to the initial state: at rest, undamaged, zero inputs, time 0."""
        p = self._plant0
        xi0 = damage_field(p.model, self.case.xi_uniform)
        p = current_plant(p, xi0)
        self._s = _State(x=np.zeros(2 * p.n), xi=xi0, xi_ops=xi0.copy(), plant=p)
        self._cache.clear()
        self._s.lambda_fl = flutter_boundary(p, self._s.xi)

    def _copy_state(self, st: _State) -> _State:
        plant, st.plant = st.plant, None  # the plant is immutable: share, don't copy
        try:
            out = copy.deepcopy(st)
        finally:
            st.plant = plant
        out.plant = plant
        return out

    def get_state(self) -> dict[str, Any]:
        """A copy of the whole internal state: response, damage field, counters, buffered
        stresses and the current reduced basis (picklable)."""
        return {"case": self.case, "settings": self.settings, "state": self._copy_state(self._s)}

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore a state from :meth:`get_state` (continuing is bit-identical)."""
        if not isinstance(state, dict) or not isinstance(state.get("state"), _State):
            raise ValueError("state: not a Simulator state")
        if state.get("case") != self.case or state.get("settings") != self.settings:
            raise ValueError("state: belongs to a simulator of another case or settings")
        self._s = self._copy_state(state["state"])
        self._cache.clear()

    # ------------------------------------------------------------------------ inputs
    def set_inputs(self, q_pa: float | None = None, gust_velocity: float | None = None,
                   gust_pressure: float | None = None) -> None:
        """Set the inputs held over the next steps (ValueError for NaN, inf, q < 0)."""
        checks = (("q_inf", q_pa, 0.0), ("gust_velocity", gust_velocity, None),
                  ("gust_pressure", gust_pressure, None))
        for name, v, lo in checks:
            if v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"{name} = {v!r} is out of range: must be a finite number")
            if lo is not None and v < lo:
                raise ValueError(f"{name} = {v!r} is out of range: must be >= {lo:g}")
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
        if s.gust_velocity != 0.0 and s.q > 0.0:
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
        sys_ = _operating_system(self.plant, kr, self.lambda_bar)
        disc = dynamics.discretise(sys_, self.plant.model.omega0 * h, "zoh",
                                   eigenvectors=False)
        m = 2 * self.plant.n
        P = np.empty((n_sub, m, m))
        H = np.empty((n_sub, m, self.plant.n))
        a_k, b_k = np.eye(m), np.zeros((m, self.plant.n))
        for k in range(n_sub):  # precomputation only, cached per (q, damage, n_sub)
            a_k = disc.Ad @ a_k
            b_k = disc.Ad @ b_k + disc.Bd0
            P[k], H[k] = a_k, b_k
        stable = not _grows(disc)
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
        if isinstance(dt, bool) or not isinstance(dt, (int, float)) or not (
                math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt = {dt!r} is out of range: must be a finite step > 0 s")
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
                sum(b.shape[0] for b in s.buffer) > 8192:
            self._update_damage()
        if not stable or self.lambda_bar >= s.lambda_fl:
            s.failed = True
            return False
        return True

    def _update_damage(self) -> None:
        """Rainflow-count the buffered response, grow ξ, and refresh the operators (stiffness,
        stresses, λ̄_FL; the basis when ξ moved by REBASE_DXI) once ξ has moved by more than
        OPERATOR_DXI from the state they were built for."""
        s = self._s
        eta = np.concatenate(s.buffer, axis=0)
        s.buffer = [eta[-1:]]  # keep the last sample: no reversal lost between blocks
        s.last_update = s.time
        if eta.shape[0] < 3:
            return
        pm = self.plant.model
        shape = (eta.shape[0], pm.n_elem, self.plant.n_gp, pm.n_ply)
        hist = (eta @ self._ops()[1].T).reshape(shape)
        dsum_gp = damage.block_damage_sum(self.law, hist)
        dsum = dsum_gp.mean(axis=1)
        if not np.any(dsum > 0.0):
            return
        crit = np.unravel_index(np.argmax(dsum_gp), dsum_gp.shape)
        _, _, counts = damage.rainflow_cycles(hist[(slice(None), *crit)])
        s.cycles += self.settings.time_scale * float(counts.sum())
        s.xi = damage.grow(self.law, s.xi, dsum, self.settings.time_scale)
        if float(np.max(np.abs(s.xi - s.xi_ops))) <= OPERATOR_DXI:
            return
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
        s.lambda_fl = flutter_boundary(s.plant, s.xi)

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
        c = self.case
        lam_fl = s.lambda_fl
        return {
            "time": s.time,
            "tip_displacement": w_te,
            "tip_twist": (w_le - w_te) / c.geometry.chord,
            "midpoint_stress": float(ops.mid_sigma_y @ eta),
            "max_sigma2": s.max_sigma2,
            "xi_max": float(s.xi.max()),
            "xi_mean": float(s.xi.mean()),
            "lambda_bar": lam,
            "lambda_fl": lam_fl,
            "q_flutter": lam_fl / self._lam_per_q,
            "flutter_margin": 1.0 - lam / lam_fl,
            "cycles": s.cycles,
            "failed": s.failed,
        }

    @property
    def xi(self) -> FloatArray:
        """Current damage field (n_elem, n_ply) (a copy)."""
        return self._s.xi.copy()
